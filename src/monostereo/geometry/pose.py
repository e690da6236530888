"""Exterior orientation: a pose is the projection centre S and R_object_from_camera.

Convention (docs/conventions.md):
    * ``position`` is the projection centre S in object coordinates (m); a pose never
      stores a world-to-camera translation.
    * ``rotation`` is R_object_from_camera: ``v_object = R @ v_camera`` (active; columns are
      the camera axes in object coordinates). Built from angles as Rx(omega) Ry(phi) Rz(kappa).
    * Collinearity: a point X projects through ``p_cam = R.T @ (X - S)``; it is in front
      of the camera when ``p_cam_z < 0``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.rotation import opk_from_rotation, rotation_from_opk

__all__ = ["Pose", "project", "depth", "ray", "as_pose_list", "residuals_px", "ground_pixel", "poses_from_arrays", "base_to_depth"]


@dataclass(frozen=True)
class Pose:
    """Projection centre ``position`` (m, object frame) and ``rotation`` R_object_from_camera.

    Convention: R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa), active, radians.

    >>> p = Pose.from_opk([0, 0, 1000.0], 0.0, 0.0, 0.0)
    >>> project([[10.0, 0.0, 0.0]], p, Camera(0.1)).round(6).tolist()
    [[0.001, 0.0]]
    """

    position: np.ndarray
    rotation: np.ndarray

    def __post_init__(self):
        s = np.asarray(self.position, dtype=float)
        r = np.asarray(self.rotation, dtype=float)
        if s.shape != (3,) or not np.all(np.isfinite(s)):
            raise InputError(f"pose position = {self.position!r}: expected 3 finite numbers (m)")
        if r.shape != (3, 3) or not np.all(np.isfinite(r)):
            raise InputError(f"pose rotation has shape {r.shape} or non-finite entries: expected a 3x3 rotation")
        err = np.abs(r.T @ r - np.eye(3)).max()
        if err > 1e-6 or np.linalg.det(r) < 0:
            raise InputError(
                f"pose rotation is not a proper rotation (|R^T R - I| = {err:.2g}, det = "
                f"{np.linalg.det(r):.4f}): build it with rotation_from_opk or orthonormalise it"
            )
        object.__setattr__(self, "position", s)
        object.__setattr__(self, "rotation", r)

    @classmethod
    def from_opk(cls, position, omega: float, phi: float, kappa: float) -> "Pose":
        """A pose from S (m) and omega, phi, kappa (rad). Convention: Rx Ry Rz, active."""
        return cls(position, rotation_from_opk(omega, phi, kappa))

    @property
    def opk(self) -> np.ndarray:
        """``(omega, phi, kappa)`` in rad (see :func:`opk_from_rotation`)."""
        return opk_from_rotation(self.rotation)

    @property
    def optical_axis(self) -> np.ndarray:
        """Unit viewing direction in object coordinates (the camera's -Z)."""
        return -self.rotation[:, 2]

    def camera_from_object(self, xyz) -> np.ndarray:
        """Points (..., 3) in object coordinates (m) -> camera coordinates (m)."""
        xyz = np.asarray(xyz, dtype=float)
        # einsum: several times faster than `@` for (N, 3) x (3, 3) with some BLAS builds.
        return np.einsum("...i,ij->...j", xyz - self.position, self.rotation)

    def object_from_camera(self, p_cam) -> np.ndarray:
        """Points (..., 3) in camera coordinates (m) -> object coordinates (m)."""
        return np.einsum("ij,...j->...i", self.rotation, np.asarray(p_cam, dtype=float)) + self.position


def as_pose_list(poses) -> list[Pose]:
    """A Pose or a sequence of Pose -> list of Pose (type-checked)."""
    if isinstance(poses, Pose):
        return [poses]
    if not isinstance(poses, Sequence) or not all(isinstance(p, Pose) for p in poses):
        raise InputError(f"expected a Pose or a sequence of Pose, got {type(poses).__name__}")
    return list(poses)


def _points(xyz) -> np.ndarray:
    xyz = np.asarray(xyz, dtype=float)
    if xyz.shape[-1:] != (3,):
        raise InputError(f"object points have shape {xyz.shape}: expected (N, 3) in metres")
    if not np.all(np.isfinite(xyz)):
        raise InputError("object points contain NaN or inf: remove them before projecting")
    return xyz


def project(xyz, pose, camera: Camera) -> np.ndarray:
    """Photo coordinates (m, principal point added back, distortion applied) of points.

    Parameters
    ----------
    xyz : (N, 3) array
        Object points (m).
    pose : Pose or sequence of Pose
        One pose -> output (N, 2); n poses -> (n, N, 2).
    camera : Camera

    Convention: collinearity ``p_cam = R_object_from_camera.T (X - S)``; x right, y up.
    Points behind the camera (see :func:`depth`) give meaningless coordinates.
    """
    xyz = _points(xyz)
    poses = as_pose_list(pose)
    out = np.stack([camera.photo_from_camera(p.camera_from_object(xyz)) for p in poses])
    return out[0] if isinstance(pose, Pose) else out


def depth(xyz, pose: Pose) -> np.ndarray:
    """Distance (m) of points in front of the camera along its optical axis (> 0 in front)."""
    return -pose.camera_from_object(_points(xyz))[..., 2]


def ray(xy, pose: Pose, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Back-projected rays: origin S (3,) and unit directions (N, 3) in object coordinates.

    Convention: direction = R_object_from_camera @ (x̄/fx, ȳ/fy, -1), normalised, distortion
    removed.
    """
    return pose.position.copy(), np.einsum("ij,...j->...i", pose.rotation, camera.ray_from_photo(xy))


def residuals_px(xyz, pose: Pose, camera: Camera, xy_observed) -> np.ndarray:
    """Reprojection residuals (N, 2) in pixels, ``(d col, d row)`` = observed - projected.

    ``xy_observed`` (N, 2): photo coordinates (m) of the points' observations in this frame.
    Convention: photo y is up, rows go down (so d row = -d y / pitch_y); needs
    ``camera.pixel_pitch``.
    """
    pred = project(xyz, pose, camera)
    pitch = np.asarray(camera.pixel_pitch, float)
    r = (np.asarray(xy_observed, float) - pred) / pitch
    return np.stack([r[:, 0], -r[:, 1]], -1)


def ground_pixel(camera: Camera, pose: Pose, xyz) -> float:
    """The ground size (m) of one pixel at the median depth of object points in front of ``pose``.

    ``median depth * pitch / fx``, the median over a regular subsample of at most ~100 000
    points; needs ``camera.pixel_pitch``.
    """
    xyz = np.asarray(xyz, float)
    dep = depth(xyz[:: max(1, len(xyz) // 100_000)], pose)
    return float(np.median(dep) * camera.pitch_m / camera.fx)


def poses_from_arrays(positions, rotations) -> list[Pose]:
    """Poses from stacked projection centres (n, 3) m and R_object_from_camera (n, 3, 3)."""
    return [Pose(positions[k], rotations[k]) for k in range(len(positions))]


def base_to_depth(xyz, pose1: Pose, pose2: Pose) -> np.ndarray:
    """(N,) the base |S2 - S1| over each point's depth in frame 1 (the depth floored at 1 nm).

    >>> import numpy as np
    >>> p1, p2 = Pose(np.zeros(3), np.eye(3)), Pose(np.array([100.0, 0, 0]), np.eye(3))
    >>> base_to_depth(np.array([[0.0, 0, -1000.0]]), p1, p2).tolist()
    [0.1]
    """
    base = float(np.linalg.norm(pose2.position - pose1.position))
    return base / np.maximum(depth(xyz, pose1), 1e-9)
