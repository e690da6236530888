"""monostereo: 3D coordinates of a planet's surface, or of a spinning body, from ONE camera.

The public API (see the README for a walk-through)::

    Camera, Distortion, Pose, rotation_from_opk, opk_from_rotation, project,
    intersect, tilt_from_three_points
"""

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
    projection_jacobians,
)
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

__all__ = [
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
