"""A spinning body seen by one fixed camera, as a fixed body seen by a moving camera.

Gospodinov (2021, §1) films a body turning about a fixed axis with one fixed camera; by
relativity of motion two frames are a stereo pair of the body taken from two stations on a
circle of radius L about the axis. The paper gives the base as ``B = 2 L tan(a/2)`` (its
eq. 1); the distance between the two stations is the chord ``2 L sin(a/2)``, shorter by the
factor ``cos(a/2)`` (paper §2.2). This module gives the exact equivalent poses.

Convention:
    * Lab frame: the fixed (object) frame in which the camera pose ``(S0, R0)`` and the axis
      (point O, unit direction k) are given (m).
    * Body frame: the lab frame at t = 0, attached to the body (it turns with it).
    * The body turns by the angle ``a`` (rad), right-handed about +k (an *active* rotation):
      a body point X_b is at ``X_lab(a) = O + R_k(a) (X_b - O)`` with
      ``R_k = rotation.rotation_from_axis_angle(k, a)``.
    * The frame taken at angle a equals the frame of the unrotated body taken by the
      equivalent camera ``S(a) = O + R_k(-a) (S0 - O)``, ``R_object_from_camera(a) =
      R_k(-a) R0``. Derivation: ``p_cam = R0^T (X_lab - S0) = R0^T (O + R_k(a)(X_b - O) - S0)
      = (R_k(-a) R0)^T (X_b - O - R_k(-a)(S0 - O))`` since ``R_k(a)^T = R_k(-a)``.
    * Spin: ``a(t) = spin_rate * (t - t0)`` (rad/s, s).
    * Precessing axis (steady precession, :func:`precessing_body_rotation`): the body attitude
      is ``B(t) = R_p(Omega t) R_k0(omega t)`` about lines through O - spin about the body's
      axis k0 (its direction at t = 0), then the whole body turned about the precession axis p;
      the spin axis in the lab is ``R_p(Omega t) k0``. Any body attitude B gives the equivalent
      camera ``S = O + B^T (S0 - O)``, ``R = B^T R0`` (:func:`equivalent_pose_from_body_rotation`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.checks import check_pose, check_vector3
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotation import opk_from_rotation, rotation_from_axis_angle

__all__ = [
    "SpinAxis",
    "SpinGeometry",
    "angles_from_spin",
    "equivalent_pose",
    "equivalent_poses",
    "lab_from_body",
    "body_from_lab",
    "spin_geometry",
    "chord_base",
    "paper_base",
    "precessing_body_rotation",
    "equivalent_pose_from_body_rotation",
]




def _angle(name: str, value) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r} is not numeric: give the angle in radians") from None
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} = {value!r} is not finite: give the angle in radians")
    return a


@dataclass(frozen=True)
class SpinAxis:
    """A fixed rotation axis: a point on it (m) and its direction (normalised on creation).

    Convention: the body turns right-handed about +direction for a positive angle.

    >>> SpinAxis([0, 0, 0], [0, 0, 2]).direction.tolist()
    [0.0, 0.0, 1.0]
    """

    point: np.ndarray
    direction: np.ndarray

    def __post_init__(self):
        p = check_vector3("axis point", self.point)
        d = check_vector3("axis direction", self.direction, "any length")
        n = float(np.linalg.norm(d))
        if n == 0.0:
            raise InputError("axis direction = [0, 0, 0] has no direction: give a non-zero 3-vector")
        object.__setattr__(self, "point", p)
        object.__setattr__(self, "direction", d / n)

    def rotation(self, angle) -> np.ndarray:
        """``R_k(angle)`` (..., 3, 3): active rotation about +direction by ``angle`` (rad)."""
        return rotation_from_axis_angle(self.direction, _angle("angle", angle))

    def distance(self, xyz) -> np.ndarray:
        """Distance (m) of points (..., 3) from the axis line."""
        rel = np.asarray(xyz, dtype=float) - self.point
        along = rel @ self.direction
        return np.linalg.norm(rel - along[..., None] * self.direction, axis=-1)


def _axis(axis_point, axis_direction) -> SpinAxis:
    if isinstance(axis_point, SpinAxis):
        return axis_point
    return SpinAxis(axis_point, axis_direction)


def angles_from_spin(spin_rate: float, times, t0: float = 0.0) -> np.ndarray:
    """Body angles (rad) ``spin_rate * (times - t0)`` for spin rate (rad/s) and times (s).

    >>> angles_from_spin(0.5, [0.0, 1.0, 2.0]).tolist()
    [0.0, 0.5, 1.0]
    """
    w = _angle("spin_rate", spin_rate)
    if w.shape != ():
        raise InputError(f"spin_rate = {spin_rate!r}: expected one number (rad/s)")
    t = _angle("times", times)
    return float(w) * (t - float(t0))


def lab_from_body(xyz, angle, axis_point, axis_direction=None) -> np.ndarray:
    """Where body points (..., 3) are (lab frame, m) after the body turned by ``angle`` (rad).

    Convention: ``X_lab = O + R_k(angle) (X_b - O)`` (active, right-handed about +k).
    ``axis_point`` may be a :class:`SpinAxis` (then ``axis_direction`` is omitted).
    """
    ax = _axis(axis_point, axis_direction)
    xyz = np.asarray(xyz, dtype=float)
    R = ax.rotation(float(_angle("angle", angle)))
    return (xyz - ax.point) @ R.T + ax.point


def body_from_lab(xyz, angle, axis_point, axis_direction=None) -> np.ndarray:
    """Inverse of :func:`lab_from_body`: lab points (m) at body angle ``angle`` -> body frame.

    Convention: ``X_b = O + R_k(-angle) (X_lab - O)``.
    """
    return lab_from_body(xyz, -float(_angle("angle", angle)), axis_point, axis_direction)


def equivalent_pose(camera_pose: Pose, angle: float, axis_point, axis_direction=None) -> Pose:
    """The pose in the body frame that sees the body at angle ``angle`` as the fixed camera does.

    Parameters
    ----------
    camera_pose : Pose
        The fixed camera in the lab frame (m; R_object_from_camera).
    angle : float
        The body's rotation since t = 0 (rad), right-handed about +axis direction.
    axis_point, axis_direction : (3,) array_like, or a SpinAxis and None
        The rotation axis (m; direction any length).

    Returns
    -------
    Pose
        ``S = O + R_k(-a) (S0 - O)``, ``R_object_from_camera = R_k(-a) R0``.

    Convention: module docstring (lab frame = body frame at t = 0; active rotations).

    >>> p = equivalent_pose(Pose.from_opk([10.0, 0, 0], 0, 0, 0), np.pi / 2, [0, 0, 0], [0, 0, 1])
    >>> np.round(p.position, 12).tolist()
    [0.0, -10.0, 0.0]
    """
    check_pose(camera_pose, "camera_pose")
    ax = _axis(axis_point, axis_direction)
    a = _angle("angle", angle)
    if a.shape != ():
        raise InputError(f"angle = {angle!r}: expected one angle (rad); use equivalent_poses for many")
    Rm = ax.rotation(-float(a))
    return Pose(ax.point + Rm @ (camera_pose.position - ax.point), Rm @ camera_pose.rotation)


def equivalent_poses(camera_pose: Pose, angles, axis_point, axis_direction=None) -> list[Pose]:
    """:func:`equivalent_pose` for each of ``angles`` (rad). Convention: as there.

    Use :func:`angles_from_spin` to turn a spin rate (rad/s) and frame times (s) into angles.
    """
    a = np.atleast_1d(_angle("angles", angles))
    if a.ndim != 1:
        raise InputError(f"angles have shape {a.shape}: expected a 1-D sequence of angles (rad)")
    ax = _axis(axis_point, axis_direction)
    return [equivalent_pose(camera_pose, float(v), ax) for v in a]


def chord_base(L, angle):
    """The exact base (m) between two stations on a circle of radius L (m) an angle a apart.

    ``2 L sin(a/2)``.

    >>> round(float(chord_base(10.0, np.pi / 3)), 12)
    10.0
    """
    return 2.0 * np.asarray(L, dtype=float) * np.sin(np.asarray(angle, dtype=float) / 2.0)


def paper_base(L, angle):
    """The paper's base ``2 L tan(a/2)`` (m) (Gospodinov 2021, eq. 1): too long by sec(a/2).

    >>> round(float(paper_base(10.0, np.pi / 2)), 12)
    20.0
    """
    return 2.0 * np.asarray(L, dtype=float) * np.tan(np.asarray(angle, dtype=float) / 2.0)


@dataclass(frozen=True)
class SpinGeometry:
    """Stereo geometry of two frames of a spinning body: fixed camera at t = 0 and angle a.

    Attributes
    ----------
    angle : float
        Body rotation between the frames (rad).
    L : float
        Distance (m) of the camera centre from the axis.
    chord_base : float
        ``|S2 - S1| = 2 L sin(a/2)`` (m), the true base.
    paper_base : float
        ``2 L tan(a/2)`` (m), the paper's eq. 1.
    base_difference : float
        ``paper_base - chord_base`` (m).
    base_ratio : float
        ``paper_base / chord_base = sec(a/2)``.
    pose1, pose2 : Pose
        The equivalent poses in the body frame (pose1 is the fixed camera itself).

    Convention: module docstring; positions in the body frame = lab frame at t = 0.
    """

    angle: float
    L: float
    chord_base: float
    paper_base: float
    base_difference: float
    base_ratio: float
    pose1: Pose
    pose2: Pose

    @property
    def opk2(self) -> np.ndarray:
        """(omega, phi, kappa) of pose2 (rad)."""
        return opk_from_rotation(self.pose2.rotation)


def spin_geometry(camera_pose: Pose, angle: float, axis_point, axis_direction=None) -> SpinGeometry:
    """L, the exact and the paper's base, and the second pose for a body angle ``angle`` (rad).

    Raises :class:`InputError` for a camera on the axis (L = 0: no base) or a zero angle
    modulo 2 pi (no stereo), and for |angle| >= pi (the paper's tan(a/2) diverges at pi;
    the chord is the same for a and 2 pi - a, so give the smaller turn).

    Convention: module docstring.

    >>> g = spin_geometry(Pose.from_opk([0, -5.0, 0], np.pi / 2, 0, 0), np.radians(10), [0, 0, 0], [0, 0, 1])
    >>> round(g.L, 12), round(g.base_ratio, 9)
    (5.0, 1.003819838)
    """
    check_pose(camera_pose, "camera_pose")
    ax = _axis(axis_point, axis_direction)
    a = float(_angle("angle", angle))
    if not 0.0 < abs(a) < math.pi:
        raise InputError(
            f"angle = {a!r} rad: the body must turn by 0 < |a| < pi between the frames (no stereo at "
            "0; the paper's 2 L tan(a/2) diverges at pi)"
        )
    L = float(ax.distance(camera_pose.position))
    if L <= 1e-12 * max(1.0, float(np.linalg.norm(camera_pose.position))):
        raise InputError(
            f"the camera centre {camera_pose.position.tolist()} is on the rotation axis (L = {L:.3g} m): "
            "turning the body does not move the equivalent camera, so there is no base"
        )
    pose2 = equivalent_pose(camera_pose, a, ax)
    chord = float(chord_base(L, abs(a)))
    paper = float(paper_base(L, abs(a)))
    return SpinGeometry(
        angle=a,
        L=L,
        chord_base=chord,
        paper_base=paper,
        base_difference=paper - chord,
        base_ratio=paper / chord,
        pose1=camera_pose,
        pose2=pose2,
    )


def precessing_body_rotation(spin_axis, spin_rate: float, precession_axis, precession_rate: float, times) -> np.ndarray:
    """Body attitudes ``B(t) = R_p(Omega t) R_k0(omega t)`` (T, 3, 3) of a steadily precessing spin.

    Parameters
    ----------
    spin_axis : (3,) array_like
        The body's spin axis k0 at t = 0 (lab frame; any length).
    spin_rate : float
        omega (rad/s) about the body's own axis.
    precession_axis : (3,) array_like
        p, the axis the spin axis cones about (any length).
    precession_rate : float
        Omega (rad/s).
    times : array_like
        Times (s) since t = 0.

    Convention: active rotations about lines through the axis point O (given separately to
    :func:`equivalent_pose_from_body_rotation`); ``X_lab = O + B (X_b - O)``. With
    ``precession_rate = 0`` this is the fixed-axis spin ``R_k0(omega t)``.
    """
    t = np.atleast_1d(_angle("times", times))
    w = float(_angle("spin_rate", spin_rate))
    W = float(_angle("precession_rate", precession_rate))
    k0 = SpinAxis(np.zeros(3), spin_axis).direction
    p = SpinAxis(np.zeros(3), precession_axis).direction
    return rotation_from_axis_angle(p, W * t) @ rotation_from_axis_angle(k0, w * t)


def equivalent_pose_from_body_rotation(camera_pose: Pose, body_rotation, axis_point) -> Pose:
    """The equivalent camera in the body frame for a body attitude B about the point O.

    ``S = O + B^T (S0 - O)``, ``R_object_from_camera = B^T R0``: the fixed camera sees
    ``X_lab = O + B (X_b - O)`` exactly as this camera sees X_b.

    Convention: module docstring; ``body_rotation`` is a (3, 3) rotation (lab from body).
    """
    check_pose(camera_pose, "camera_pose")
    o = check_vector3("axis point", axis_point)
    B = np.asarray(body_rotation, dtype=float)
    if B.shape != (3, 3) or not np.all(np.isfinite(B)) or np.abs(B.T @ B - np.eye(3)).max() > 1e-9 or np.linalg.det(B) < 0:
        raise InputError(f"body_rotation must be a finite 3x3 rotation matrix, got shape {B.shape}")
    return Pose(o + B.T @ (camera_pose.position - o), B.T @ camera_pose.rotation)
