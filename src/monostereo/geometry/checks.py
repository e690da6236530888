"""The argument checks of the geometry core: one home, one message for each kind of bad argument.

Every function returns the checked value in the form the caller computes with (a float array,
a list of poses, a float) or raises :class:`~monostereo.errors.InputError` naming the bad value
and what to give instead. The geometry modules (intersection, point covariance, projection
Jacobians, Kepler, the three-point tilt, the rotating body) and the budget call these; a new
function that takes a camera, poses, photo coordinates, an image sigma, a 3-vector or a GM calls
them too, so the same mistake reads the same everywhere.

>>> check_vector3("s1", [1, 2, 3]).tolist()
[1.0, 2.0, 3.0]
>>> check_gm(4.9028e12)
4902800000000.0
"""

from __future__ import annotations

import math

import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose

__all__ = [
    "check_camera",
    "check_pose",
    "check_poses",
    "check_photo_xy",
    "check_image_sigma",
    "check_vector3",
    "check_vectors3",
    "check_gm",
]


def check_camera(camera, name: str = "camera") -> Camera:
    """``camera`` if it is a :class:`~monostereo.geometry.camera.Camera`."""
    if not isinstance(camera, Camera):
        raise InputError(f"{name} is a {type(camera).__name__}, not a Camera: build it with Camera(focal_length_m, ...)")
    return camera


def check_pose(pose, name: str = "pose") -> Pose:
    """``pose`` if it is a finite :class:`~monostereo.geometry.pose.Pose`."""
    if not isinstance(pose, Pose):
        raise InputError(f"{name} is a {type(pose).__name__}, not a Pose: build it with Pose.from_opk(position_m, omega, phi, kappa)")
    if not (np.all(np.isfinite(pose.position)) and np.all(np.isfinite(pose.rotation))):
        raise InputError(f"{name} contains NaN or inf: give finite positions (m) and rotations")
    return pose


def check_poses(poses, n_frames: int | None = None) -> list[Pose]:
    """A list of at least 2 finite poses, one per frame (``n_frames`` of them when given)."""
    if isinstance(poses, Pose) or not hasattr(poses, "__len__"):
        raise InputError(
            f"poses = {type(poses).__name__}: give a sequence of at least 2 Pose objects, one per frame"
        )
    poses = [check_pose(p, f"poses[{i}]") for i, p in enumerate(poses)]
    if len(poses) < 2:
        raise InputError(f"{len(poses)} pose(s) given: intersection needs at least 2 frames")
    if n_frames is not None and len(poses) != n_frames:
        raise InputError(
            f"xy has {n_frames} frames but {len(poses)} poses were given: give one pose per frame (xy axis 0)"
        )
    return poses


def check_photo_xy(xy) -> np.ndarray:
    """Photo coordinates (n_frames, N, 2) in metres as floats; NaN = not observed, inf refused."""
    try:
        a = np.asarray(xy, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"xy could not be read as a float array ({exc}): give (n_frames, N, 2) photo coordinates in metres") from None
    if a.ndim != 3 or a.shape[2] != 2:
        raise InputError(
            f"xy has shape {a.shape}: expected (n_frames, N, 2) photo coordinates (m); "
            "for one point use xy[:, None, :]"
        )
    if np.any(np.isinf(a)):
        raise InputError("xy contains inf: use NaN for 'not observed in this frame', finite metres otherwise")
    return a


def check_image_sigma(sigma, n: int) -> np.ndarray | None:
    """The image-measurement sigma (m) per frame, (n,) positive; None stays None."""
    if sigma is None:
        return None
    s = np.asarray(sigma, dtype=float)
    if s.ndim == 0:
        s = np.full(n, float(s))
    if s.shape != (n,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise InputError(
            f"sigma = {sigma!r}: give the image-measurement sigma in metres as a positive scalar "
            f"or {n} positive values (one per frame), e.g. 5e-6 for half a 10 um pixel"
        )
    return s


def check_vector3(name: str, value, unit: str = "m") -> np.ndarray:
    """Three finite numbers (x, y, z) as a float array (3,); ``unit`` names them in the message."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r} is not numeric: give 3 finite numbers ({unit})") from None
    if a.shape != (3,):
        raise InputError(f"{name} = {value!r} has shape {a.shape}: expected 3 finite numbers (x, y, z) in {unit}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} = {value!r} is not finite: give 3 finite numbers (x, y, z) in {unit}")
    return a


def check_vectors3(name: str, value) -> np.ndarray:
    """Finite 3-vectors of any leading shape (..., 3) as a float array (SI values)."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r} is not numeric: give finite (..., 3) SI values") from None
    if a.shape[-1:] != (3,):
        raise InputError(f"{name} has shape {a.shape}: expected (..., 3)")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} = {value!r} contains NaN or inf: give finite SI values")
    return a


def check_gm(mu) -> float:
    """GM (m^3/s^2) as a finite positive float."""
    try:
        m = float(mu)
    except (TypeError, ValueError):
        raise InputError(f"mu = {mu!r} is not a number: give GM as one number in m^3/s^2 (e.g. body.gm_m3_s2, Moon 4.9028e12)") from None
    if not math.isfinite(m) or m <= 0:
        raise InputError(f"mu = {mu!r} must be a finite positive GM in m^3/s^2 (e.g. body.gm_m3_s2, Moon 4.9028e12)")
    return m
