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
from monostereo.geometry.rotation import (
    opk_from_rotation,
    quaternion_from_rotation,
    rotation_from_opk,
    rotation_from_quaternion,
)

__version__ = "0.1.0"

__all__ = [
    "Camera",
    "Distortion",
    "Pose",
    "project",
    "depth",
    "ray",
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
