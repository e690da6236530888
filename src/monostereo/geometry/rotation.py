"""Rotations: elementary matrices, omega-phi-kappa, quaternions, axis-angle.

Convention (binding for the whole project, docs/conventions.md):
    * Active rotations of vectors, right-handed, angles in radians.
    * ``R_object_from_camera = Rx(omega) @ Ry(phi) @ Rz(kappa)`` ("Kraus" order; applied
      right to left: first kappa about Z, then phi about Y, then omega about X).
      A vector in camera coordinates maps to object coordinates as ``v_obj = R @ v_cam``.
    * The entries ``c_ij = R[i-1, j-1]`` are the paper's "photogrammetric direction
      cosines" (Gospodinov 2021, eqs. 4-6). Wolf's ``M`` is ``R.T``.
    * phi is the paper's tilt alpha, kappa its chi. A positive phi turns +X towards -Z.
    * Quaternions are scalar-first ``(w, x, y, z)``, Hamilton product, unit norm, and
      represent the same active rotation as the matrix (``w >= 0`` on output).

Every function accepts stacked inputs (leading axes broadcast) and returns stacked outputs.
"""

from __future__ import annotations

import numpy as np

from monostereo.errors import InputError

__all__ = [
    "rx",
    "ry",
    "rz",
    "rotation_from_opk",
    "opk_from_rotation",
    "rotation_from_quaternion",
    "quaternion_from_rotation",
    "rotation_from_axis_angle",
    "axis_angle_from_rotation",
    "attitude_errors",
    "GIMBAL_LOCK_TOLERANCE",
]

#: cos(phi) below this is treated as gimbal lock by :func:`opk_from_rotation`.
GIMBAL_LOCK_TOLERANCE = 1e-12


def _angles(a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if not np.all(np.isfinite(a)):
        raise InputError(f"rotation angle {a!r} is not finite: give angles in radians as finite floats")
    return a


def _stack(rows) -> np.ndarray:
    """Build (..., 3, 3) from a nested 3x3 list of broadcastable arrays."""
    arrays = np.broadcast_arrays(*[np.asarray(v, dtype=float) for row in rows for v in row])
    return np.stack(arrays, axis=-1).reshape(arrays[0].shape + (3, 3))


def rx(angle) -> np.ndarray:
    """Active rotation about +X by ``angle`` (rad): turns +Y towards +Z.

    Convention: active, right-handed, radians; returns (..., 3, 3).

    >>> np.round(rx(np.pi / 2) @ [0, 1, 0], 12) + 0.0
    array([0., 0., 1.])
    """
    a = _angles(angle)
    c, s = np.cos(a), np.sin(a)
    o, i = np.zeros_like(a), np.ones_like(a)
    return _stack([[i, o, o], [o, c, -s], [o, s, c]])


def ry(angle) -> np.ndarray:
    """Active rotation about +Y by ``angle`` (rad): turns +Z towards +X, +X towards -Z.

    Convention: active, right-handed, radians; returns (..., 3, 3). This is the paper's
    tilt: a positive alpha turns the direction of motion (+X) down towards -Z.

    >>> np.round(ry(np.pi / 2) @ [1, 0, 0], 12) + 0.0
    array([ 0.,  0., -1.])
    """
    a = _angles(angle)
    c, s = np.cos(a), np.sin(a)
    o, i = np.zeros_like(a), np.ones_like(a)
    return _stack([[c, o, s], [o, i, o], [-s, o, c]])


def rz(angle) -> np.ndarray:
    """Active rotation about +Z by ``angle`` (rad): turns +X towards +Y.

    Convention: active, right-handed, radians; returns (..., 3, 3).
    """
    a = _angles(angle)
    c, s = np.cos(a), np.sin(a)
    o, i = np.zeros_like(a), np.ones_like(a)
    return _stack([[c, -s, o], [s, c, o], [o, o, i]])


def rotation_from_opk(omega, phi, kappa) -> np.ndarray:
    """``R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa)`` (angles in rad).

    Convention: active rotations applied right to left (kappa first); the entries are the
    paper's direction cosines c_ij (Gospodinov 2021, eqs. 4-6); Wolf's M is the transpose.

    Check value (OpenPTV liboptv ``test_rotation``):

    >>> R = rotation_from_opk(-0.2383291, 0.2442810, 0.0552577)
    >>> np.round(R[0], 7)
    array([ 0.9688305, -0.0535899,  0.2418587])
    """
    return rx(omega) @ ry(phi) @ rz(kappa)


def _check_matrix(R) -> np.ndarray:
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (3, 3):
        raise InputError(f"rotation matrix has shape {R.shape}: expected (..., 3, 3)")
    if not np.all(np.isfinite(R)):
        raise InputError("rotation matrix contains NaN or inf: give a finite orthonormal matrix")
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max()
    if err > 1e-6:
        raise InputError(
            f"matrix is not a rotation: |R^T R - I| = {err:.3g} > 1e-6; orthonormalise it "
            "(e.g. with scipy.linalg.polar) before converting"
        )
    det = np.linalg.det(R)
    if np.any(det < 0):
        raise InputError(f"matrix has determinant {np.min(det):.6f} < 0: a reflection, not a rotation")
    return R


def opk_from_rotation(R) -> np.ndarray:
    """Angles ``(omega, phi, kappa)`` in rad of ``R = Rx(omega) Ry(phi) Rz(kappa)``.

    Convention: inverse of :func:`rotation_from_opk`; phi in [-pi/2, pi/2], omega and kappa
    in (-pi, pi]. Gimbal lock (|phi| = pi/2, where only omega +/- kappa is defined) is
    resolved by setting kappa = 0 and putting the whole turn into omega.

    Returns an array of shape (..., 3).

    >>> np.round(opk_from_rotation(rotation_from_opk(0.1, -0.2, 0.3)), 12)
    array([ 0.1, -0.2,  0.3])
    """
    R = _check_matrix(R)
    s_phi = np.clip(R[..., 0, 2], -1.0, 1.0)
    c_phi = np.hypot(R[..., 0, 0], R[..., 0, 1])
    phi = np.arctan2(s_phi, c_phi)  # better conditioned than arcsin near +/- pi/2
    locked = c_phi < GIMBAL_LOCK_TOLERANCE
    omega = np.arctan2(-R[..., 1, 2], R[..., 2, 2])
    kappa = np.arctan2(-R[..., 0, 1], R[..., 0, 0])
    # With kappa = 0, R = Rx(omega) Ry(phi): R[1,0] = sin(omega) sin(phi), R[1,1] = cos(omega).
    omega_locked = np.arctan2(np.sign(s_phi) * R[..., 1, 0], R[..., 1, 1])
    omega = np.where(locked, omega_locked, omega)
    kappa = np.where(locked, 0.0, kappa)
    phi = np.where(locked, np.sign(s_phi) * np.pi / 2, phi)
    return np.stack([omega, phi, kappa], axis=-1)


def rotation_from_quaternion(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)``.

    Convention: scalar first, Hamilton, active; a non-unit quaternion is normalised, a
    zero one is an error.

    >>> np.round(rotation_from_quaternion([np.cos(0.5), 0, np.sin(0.5), 0]) - ry(1.0), 12) + 0.0
    array([[0., 0., 0.],
           [0., 0., 0.],
           [0., 0., 0.]])
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise InputError(f"quaternion has shape {q.shape}: expected (..., 4) as (w, x, y, z)")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(q)) or np.any(norm < 1e-12):
        raise InputError(f"quaternion {q!r} is zero or not finite: give a unit (w, x, y, z)")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    return _stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternion_from_rotation(R) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of a rotation matrix.

    Convention: scalar first, Hamilton, active; Shepperd's method (numerically stable for
    every angle).

    >>> np.round(quaternion_from_rotation(rz(np.pi / 2)), 12)
    array([0.70710678, 0.        , 0.        , 0.70710678])
    """
    R = _check_matrix(R)
    m = R
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = np.stack(
        [
            np.stack([1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - trace, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 + 2 * m[..., 1, 1] - trace, m[..., 1, 2] + m[..., 2, 1]], -1),
            np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 + 2 * m[..., 2, 2] - trace], -1),
        ],
        axis=-2,
    )
    diag = np.stack([trace, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def rotation_from_axis_angle(axis, angle) -> np.ndarray:
    """Active rotation by ``angle`` (rad) about the unit ``axis`` (Rodrigues' formula).

    Convention: right-handed, active; ``axis`` is normalised, a zero axis is an error.

    >>> np.allclose(rotation_from_axis_angle([0, 1, 0], 0.3), ry(0.3))
    True
    """
    axis = np.asarray(axis, dtype=float)
    norm = np.linalg.norm(axis, axis=-1, keepdims=True)
    if axis.shape[-1:] != (3,) or not np.all(np.isfinite(axis)) or np.any(norm < 1e-15):
        raise InputError(f"rotation axis {axis!r} must be a finite non-zero 3-vector")
    k = axis / norm
    a = _angles(angle)[..., None, None]
    kx, ky, kz = np.moveaxis(k, -1, 0)
    zero = np.zeros_like(kx)
    K = _stack([[zero, -kz, ky], [kz, zero, -kx], [-ky, kx, zero]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * (K @ K)


def axis_angle_from_rotation(R) -> tuple[np.ndarray, np.ndarray]:
    """Unit axis (..., 3) and angle (...) in [0, pi] rad of a rotation matrix.

    Convention: active, right-handed. For the identity the axis is +Z (undefined, angle 0).
    """
    q = quaternion_from_rotation(R)
    vec = q[..., 1:]
    s = np.linalg.norm(vec, axis=-1)
    angle = 2 * np.arctan2(s, q[..., 0])
    safe = s > 1e-300
    axis = np.where(safe[..., None], vec / np.where(safe, s, 1.0)[..., None], [0.0, 0.0, 1.0])
    return axis, angle


def attitude_errors(poses, reference) -> np.ndarray:
    """``Log(R_ref^T R)`` per frame: the attitude difference as a rotation vector in camera axes (rad), (n, 3).

    Convention: R = R_object_from_camera of ``poses`` and of ``reference`` (lists of objects with
    a ``rotation``, e.g. Pose, or (n, 3, 3) arrays).

    >>> np.round(attitude_errors(rz(0.1)[None], np.eye(3)[None]), 12).tolist()
    [[0.0, 0.0, 0.1]]
    """
    from scipy.spatial.transform import Rotation

    Ra = np.stack([p.rotation for p in poses]) if not isinstance(poses, np.ndarray) else poses
    Rb = np.stack([p.rotation for p in reference]) if not isinstance(reference, np.ndarray) else reference
    return Rotation.from_matrix(np.einsum("nji,njk->nik", Rb, Ra)).as_rotvec()
