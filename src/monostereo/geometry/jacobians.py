"""Analytic Jacobians of the projection: measured photo coordinates by point and by pose.

Used by the error budget (:mod:`monostereo.budget.analytic`) and the bundle adjustment
(:mod:`monostereo.refine.block`); the lens distortion's Jacobian is the camera kernel's
(:func:`monostereo.geometry.camera_kernels.distort_jacobian_kernel`).

Convention: R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa) (active); photo coordinates
x right, y up (m), principal point and OpenCV-convention distortion included, as
:func:`monostereo.geometry.pose.project`.
"""

from __future__ import annotations

import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.camera_kernels import distort_jacobian_kernel
from monostereo.geometry.checks import check_camera, check_pose
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotation import rx, ry, rz

__all__ = ["projection_jacobians"]


def _skew(axis: int) -> np.ndarray:
    e = np.zeros(3)
    e[axis] = 1.0
    return np.array([[0, -e[2], e[1]], [e[2], 0, -e[0]], [-e[1], e[0], 0]])


def projection_jacobians(xyz, pose: Pose, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Analytic Jacobians of the measured photo coordinates of points (lens distortion included).

    Parameters
    ----------
    xyz : (N, 3) array_like
        Object points (m), in front of the camera.
    pose : Pose
    camera : Camera

    Returns
    -------
    J_point : (N, 2, 3) ndarray
        d(x, y)/d(X, Y, Z) (m/m, dimensionless).
    J_pose : (N, 2, 6) ndarray
        d(x, y)/d(Sx, Sy, Sz, omega, phi, kappa): columns 0-2 in m/m, columns 3-5 in m/rad.

    Convention: R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa) (active); the photo
    coordinates are those of :func:`monostereo.geometry.pose.project` (x right, y up, m,
    principal point and OpenCV-convention distortion included).

    >>> J_point, J_pose = projection_jacobians([[0.0, 0.0, -1000.0]], Pose.from_opk([0, 0, 0], 0, 0, 0), Camera(0.1))
    >>> np.round(J_point[0] * 1e4, 9).tolist()
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    """
    pose = check_pose(pose)
    camera = check_camera(camera)
    P = np.asarray(xyz, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
        raise InputError(f"xyz has shape {P.shape} or non-finite values: expected finite (N, 3) object points in metres")
    R = pose.rotation
    r = P - pose.position  # (N, 3)
    p = r @ R  # camera coordinates (N, 3)
    pz = p[:, 2]
    if np.any(pz >= 0):
        raise InputError(
            f"{int(np.count_nonzero(pz >= 0))} point(s) are not in front of the camera (camera z >= 0): "
            "the projection has no Jacobian there"
        )
    uu = -p[:, 0] / pz
    vv = -p[:, 1] / pz
    # d(u, v)/d(p): u = -px/pz, v = -py/pz
    N = P.shape[0]
    duv_dp = np.zeros((N, 2, 3))
    duv_dp[:, 0, 0] = -1.0 / pz
    duv_dp[:, 0, 2] = p[:, 0] / pz**2
    duv_dp[:, 1, 1] = -1.0 / pz
    duv_dp[:, 1, 2] = p[:, 1] / pz**2
    # distortion Jacobian d(ud, vd)/d(u, v) (OpenCV frame x = u, y = -v)
    D = _distortion_jacobian(uu, vv, camera)
    F = np.array([[camera.fx, 0.0], [0.0, camera.fy]])
    A = F @ D @ duv_dp  # d(photo)/d(p_cam), (N, 2, 3)
    J_point = A @ R.T  # dp/dP = R^T
    om, ph, ka = pose.opk
    Rx, Ry, Rz = rx(om), ry(ph), rz(ka)
    dR = [
        _skew(0) @ R,  # dR/domega = [ex]x Rx Ry Rz
        Rx @ _skew(1) @ Ry @ Rz,  # dR/dphi
        R @ _skew(2),  # dR/dkappa
    ]
    J_pose = np.empty((N, 2, 6))
    J_pose[:, :, :3] = -J_point
    for c, dRc in enumerate(dR):
        dp = r @ dRc  # (dR^T r) as rows
        J_pose[:, :, 3 + c] = np.einsum("nij,nj->ni", A, dp)
    return J_point, J_pose


def _distortion_jacobian(u: np.ndarray, v: np.ndarray, camera: Camera) -> np.ndarray:
    """d(u_d, v_d)/d(u, v) of :meth:`Distortion.apply` (normalised, y up), (N, 2, 2): the camera kernel's."""
    d = camera.distortion
    N = u.shape[0]
    J = np.zeros((N, 2, 2))
    if d.is_zero:
        J[:, 0, 0] = J[:, 1, 1] = 1.0
        return J
    distort_jacobian_kernel(np.ascontiguousarray(u, float), np.ascontiguousarray(v, float), *d.coefficients(), J)
    return J


