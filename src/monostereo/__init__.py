"""monostereo: 3D coordinates of a planet's surface, or of a spinning body, from ONE camera.

The headline tasks (``import monostereo as ms``; the manual's "Python API" page)::

    ms.reconstruct(job, out=...)   ms.simulate(scene, out=...)   ms.accuracy(plan, ...)
    ms.spin(job, out=...)          ms.tilt(s1, d, s2, ...)       ms.intersect(xy, poses, camera)

and the core they rest on: ``Camera``, ``Distortion``, ``Pose``, ``project``,
``rotation_from_opk``, ``opk_from_rotation``, the bodies ``MOON``, ``MARS``, ``EARTH``.
The task functions load their pipelines on first use, so ``import monostereo`` stays light.
"""

import importlib
import sys
import types

from monostereo.errors import (
    ConfigError,
    ConvergenceError,
    DataError,
    DegenerateGeometryError,
    InputError,
    MonostereoError,
)
from monostereo.geometry.camera import Camera, Distortion
from monostereo.geometry.pose import Pose, depth, project, ray
from monostereo.geometry.intersection import (
    FLAG_BEHIND,
    FLAG_NEAR_PARALLEL,
    FLAG_NOT_CONVERGED,
    FLAG_SINGULAR,
    FLAG_TOO_FEW_RAYS,
    Intersection,
    intersect,
)
from monostereo.geometry.jacobians import projection_jacobians
from monostereo.geometry.rotation import (
    opk_from_rotation,
    quaternion_from_rotation,
    rotation_from_opk,
    rotation_from_quaternion,
)
from monostereo.geometry.trajectory import Tilt, tilt_from_three_points
from monostereo.orbit import attitude, propagate_kepler
from monostereo.planet import EARTH, MARS, MOON, Body, LocalTangentFrame, ecef_from_lla, get_body, lla_from_ecef

__version__ = "0.1.0"

_TASKS = {"reconstruct", "accuracy", "tilt", "BudgetStudy", "SpinResult", "ReconstructionResult", "Manifest"}
#: Tasks named like a subpackage: ``ms.simulate`` and ``ms.spin`` are the subpackages, made
#: callable, so ``ms.simulate(out=...)`` runs the task and ``ms.simulate.render`` is the module.
_CALLABLE_SUBPACKAGES = {"simulate", "spin"}


class _TaskModule(types.ModuleType):
    """A subpackage that is also its headline task: calling it calls ``monostereo.api.<name>``."""

    def __call__(self, *args, **kwargs):
        task = getattr(importlib.import_module("monostereo.api"), self.__name__.rsplit(".", 1)[1])
        return task(*args, **kwargs)


class _Package(types.ModuleType):
    def __setattr__(self, name, value):
        if name in _CALLABLE_SUBPACKAGES and type(value) is types.ModuleType:
            value.__class__ = _TaskModule  # the import system binds a subpackage with setattr
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


def __getattr__(name: str):
    if name in _TASKS:  # loaded on first use: the tasks pull in every pipeline
        return getattr(importlib.import_module("monostereo.api"), name)
    if name in _CALLABLE_SUBPACKAGES:
        return importlib.import_module(f"monostereo.{name}")
    raise AttributeError(f"module 'monostereo' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | _TASKS | _CALLABLE_SUBPACKAGES)


__all__ = [
    "reconstruct",
    "simulate",
    "accuracy",
    "spin",
    "tilt",
    "Body",
    "MOON",
    "MARS",
    "EARTH",
    "get_body",
    "LocalTangentFrame",
    "ecef_from_lla",
    "lla_from_ecef",
    "propagate_kepler",
    "attitude",
    "Tilt",
    "tilt_from_three_points",
    "Camera",
    "Distortion",
    "Pose",
    "project",
    "depth",
    "ray",
    "intersect",
    "Intersection",
    "projection_jacobians",
    "FLAG_BEHIND",
    "FLAG_NEAR_PARALLEL",
    "FLAG_NOT_CONVERGED",
    "FLAG_TOO_FEW_RAYS",
    "FLAG_SINGULAR",
    "rotation_from_opk",
    "opk_from_rotation",
    "rotation_from_quaternion",
    "quaternion_from_rotation",
    "MonostereoError",
    "InputError",
    "DegenerateGeometryError",
    "ConfigError",
    "ConvergenceError",
    "DataError",
]
