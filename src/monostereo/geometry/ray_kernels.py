"""The numba building blocks of the intersection and point-covariance kernels, and their inputs.

One home for what the solvers (:mod:`monostereo.geometry.intersection`) and the covariance
propagation (:mod:`monostereo.geometry.point_covariance`) share: the unit ray of a measured
photo point, the normal matrix ``A = sum_i (I - d_i d_i^T)`` of a point's rays, the closed-form
solve of a symmetric 3x3 system (adjugate), the camera coordinates of a point, the right-hand
sides of a ray change; and, on the Python side, the undistorted photo coordinates, the stacked
poses relative to the first projection centre and the lock that serialises the parallel kernels.

The kernels here are ``inline="always"``: the float operations and their order are those of
the code written out in the calling kernel.

Convention:
    ``R`` (n, 3, 3) stacks R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa) of the frames,
    ``S`` (n, 3) their projection centres relative to the first one (object frame, m). The ray
    of a measured photo point (x, y) is ``R @ (u, v, -1)`` with ``u = (x - x0)/fx``,
    ``v = (y - y0)/fy`` (distortion removed); a point is in front of a camera when its
    camera-frame z is negative.
"""

from __future__ import annotations

import math
import threading

import numba
import numpy as np

from monostereo.geometry.camera import Camera

__all__ = [
    "SINGULAR_REL",
    "CHUNK",
    "SCHEDULE_CHUNK",
    "KERNEL_LOCK",
    "unit_ray",
    "observed_ray",
    "store_ray",
    "ray_scratch",
    "n_chunks",
    "add_projector",
    "solve_sym3",
    "adjugate",
    "normal_matrix",
    "point_system",
    "camera_coords",
    "no_point",
    "ray_lever",
    "photo_ray_change",
    "cross",
    "ray_rhs",
    "neg_solve",
    "add_outer",
    "store_sym",
    "undistorted",
    "camera_constants",
    "stacked_poses",
]

# det(A) <= SINGULAR_REL * trace(A)^3 -> singular. For two rays at angle t,
# det / trace^3 = sin(t)^2 / 32: singular below t ~ 2e-7 rad.
SINGULAR_REL = 1e-15

CHUNK = 2048  # points per parallel task (one scratch array of rays per task)

# numba's fallback "workqueue" threading layer must not be entered by two threads at once;
# the kernels use every core anyway, so concurrent calls are serialised.
KERNEL_LOCK = threading.RLock()
SCHEDULE_CHUNK = 16384


# ----------------------------------------------------------------------------------------
# numba helpers (inlined into the kernels)
# ----------------------------------------------------------------------------------------
@numba.njit(cache=True, inline="always", error_model="numpy")
def unit_ray(R, i, uu, vv):
    """Unit object-space ray ``R[i] (uu, vv, -1) / |.|``."""
    dx = R[i, 0, 0] * uu + R[i, 0, 1] * vv - R[i, 0, 2]
    dy = R[i, 1, 0] * uu + R[i, 1, 1] * vv - R[i, 1, 2]
    dz = R[i, 2, 0] * uu + R[i, 2, 1] * vv - R[i, 2, 2]
    inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
    return dx * inv, dy * inv, dz * inv


@numba.njit(cache=True, inline="always", error_model="numpy")
def observed_ray(obs, i, k, x0, y0, ifx, ify, R):
    """Point k in frame i: (seen, u, v, unit ray); seen=False (ray zero) where not observed."""
    uu = (obs[i, k, 0] - x0) * ifx
    vv = (obs[i, k, 1] - y0) * ify
    if not (math.isfinite(uu) and math.isfinite(vv)):
        return False, uu, vv, 0.0, 0.0, 0.0
    dx, dy, dz = unit_ray(R, i, uu, vv)
    return True, uu, vv, dx, dy, dz


@numba.njit(cache=True, inline="always", error_model="numpy")
def store_ray(obs, i, k, x0, y0, ifx, ify, R, d, seen):
    """observed_ray, with seen[i] set and the unit ray stored in d[i] where seen."""
    ok, uu, vv, dx, dy, dz = observed_ray(obs, i, k, x0, y0, ifx, ify, R)
    seen[i] = ok
    if ok:
        d[i, 0] = dx
        d[i, 1] = dy
        d[i, 2] = dz
    return ok, uu, vv, dx, dy, dz


@numba.njit(cache=True, inline="always", error_model="numpy")
def n_chunks(N):
    """Number of parallel tasks of CHUNK points for N points."""
    return (N + CHUNK - 1) // CHUNK


@numba.njit(cache=True, inline="always", error_model="numpy")
def ray_scratch(n):
    """One task's scratch arrays for n frames: unit rays d (n, 3), 1/|m| im (n,), seen (n,)."""
    return np.empty((n, 3)), np.empty(n), np.empty(n, dtype=np.bool_)


@numba.njit(cache=True, inline="always", error_model="numpy")
def add_projector(a00, a01, a02, a11, a12, a22, dx, dy, dz):
    """Upper a + (I - d d^T): one ray's share of the normal matrix."""
    return (a00 + (1.0 - dx * dx), a01 + (-dx * dy), a02 + (-dx * dz),
            a11 + (1.0 - dy * dy), a12 + (-dy * dz), a22 + (1.0 - dz * dz))


@numba.njit(cache=True, inline="always", error_model="numpy")
def adjugate(a00, a01, a02, a11, a12, a22):
    """Upper adjugate (cofactors) and determinant of a symmetric 3x3 matrix."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    return c00, c01, c02, c11, c12, c22, det


@numba.njit(cache=True, inline="always", error_model="numpy")
def solve_sym3(a00, a01, a02, a11, a12, a22, b0, b1, b2):
    """Closed-form solve of a symmetric 3x3 system; ok=False when (near) singular."""
    c00, c01, c02, c11, c12, c22, det = adjugate(a00, a01, a02, a11, a12, a22)
    tr = a00 + a11 + a22
    if not (det > SINGULAR_REL * tr * tr * tr) or not math.isfinite(det):
        return False, 0.0, 0.0, 0.0, det, c00, c01, c02, c11, c12, c22
    x0 = (c00 * b0 + c01 * b1 + c02 * b2) / det
    x1 = (c01 * b0 + c11 * b1 + c12 * b2) / det
    x2 = (c02 * b0 + c12 * b1 + c22 * b2) / det
    return True, x0, x1, x2, det, c00, c01, c02, c11, c12, c22


@numba.njit(cache=True, inline="always", error_model="numpy")
def normal_matrix(obs, k, x0, y0, ifx, ify, R, d, im, seen):
    """Unit rays d[i], 1/|m_i| im[i] and seen[i] of point k; the upper A = sum_i (I - d_i d_i^T)."""
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    for i in range(obs.shape[0]):
        ok, uu, vv, dx, dy, dz = store_ray(obs, i, k, x0, y0, ifx, ify, R, d, seen)
        if not ok:
            continue
        im[i] = 1.0 / math.sqrt(uu * uu + vv * vv + 1.0)
        a00, a01, a02, a11, a12, a22 = add_projector(a00, a01, a02, a11, a12, a22, dx, dy, dz)
    return a00, a01, a02, a11, a12, a22


@numba.njit(cache=True, inline="always", error_model="numpy")
def point_system(obs, xyz, k, x0, y0, ifx, ify, R, d, im, seen):
    """Point k's rays (as normal_matrix) and ok, x, the adjugate of A and 1/det A; ok=False
    (nothing else meaningful) where x is not finite or A is singular."""
    px = xyz[k, 0]
    py = xyz[k, 1]
    pz = xyz[k, 2]
    if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
        return False, px, py, pz, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    a00, a01, a02, a11, a12, a22 = normal_matrix(obs, k, x0, y0, ifx, ify, R, d, im, seen)
    c00, c01, c02, c11, c12, c22, det = adjugate(a00, a01, a02, a11, a12, a22)
    if not (det > 0.0) or not math.isfinite(det):
        return False, px, py, pz, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return True, px, py, pz, c00, c01, c02, c11, c12, c22, 1.0 / det


@numba.njit(cache=True, inline="always", error_model="numpy")
def camera_coords(R, S, i, px, py, pz):
    """r = P - S_i and the camera coordinates c = R_i^T r of the point P in frame i."""
    rx = px - S[i, 0]
    ry = py - S[i, 1]
    rz = pz - S[i, 2]
    cx = R[i, 0, 0] * rx + R[i, 1, 0] * ry + R[i, 2, 0] * rz
    cy = R[i, 0, 1] * rx + R[i, 1, 1] * ry + R[i, 2, 1] * rz
    cz = R[i, 0, 2] * rx + R[i, 1, 2] * ry + R[i, 2, 2] * rz
    return rx, ry, rz, cx, cy, cz


@numba.njit(cache=True, inline="always", error_model="numpy")
def no_point(cov, sens, k):
    """Point k has no covariance: cov NaN, sens zero."""
    for p in range(3):
        sens[k, p] = 0.0
        for q in range(3):
            cov[k, p, q] = np.nan


@numba.njit(cache=True, inline="always", error_model="numpy")
def ray_lever(d, S, i, px, py, pz):
    """Unit ray d_i, r_i = S_i - x and d_i . r_i."""
    dx = d[i, 0]
    dy = d[i, 1]
    dz = d[i, 2]
    rx = S[i, 0] - px
    ry = S[i, 1] - py
    rz = S[i, 2] - pz
    return dx, dy, dz, rx, ry, rz, dx * rx + dy * ry + dz * rz


@numba.njit(cache=True, inline="always", error_model="numpy")
def photo_ray_change(R, i, c, sc, dx, dy, dz):
    """dd/d(photo coordinate c) = (I - d d^T) R[:, c] sc, sc = 1 / (f_c |m|)."""
    qx = R[i, 0, c]
    qy = R[i, 1, c]
    qz = R[i, 2, c]
    qd = qx * dx + qy * dy + qz * dz
    return (qx - qd * dx) * sc, (qy - qd * dy) * sc, (qz - qd * dz) * sc


@numba.njit(cache=True, inline="always", error_model="numpy")
def cross(ax, ay, az, dx, dy, dz):
    """a x d: the change of the ray d turned about the axis a."""
    return ay * dz - az * dy, az * dx - ax * dz, ax * dy - ay * dx


@numba.njit(cache=True, inline="always", error_model="numpy")
def ray_rhs(ex, ey, ez, dx, dy, dz, rx, ry, rz, dr):
    """dd (d . r) + d (dd . r): the right-hand side of a ray change dd = e."""
    er = ex * rx + ey * ry + ez * rz
    return ex * dr + dx * er, ey * dr + dy * er, ez * dr + dz * er


@numba.njit(cache=True, inline="always", error_model="numpy")
def neg_solve(c00, c01, c02, c11, c12, c22, idet, h0, h1, h2):
    """-A^-1 h with A^-1 = adjugate * idet."""
    return (-(c00 * h0 + c01 * h1 + c02 * h2) * idet,
            -(c01 * h0 + c11 * h1 + c12 * h2) * idet,
            -(c02 * h0 + c12 * h1 + c22 * h2) * idet)


@numba.njit(cache=True, inline="always", error_model="numpy")
def add_outer(s00, s01, s02, s11, s12, s22, w, g0, g1, g2):
    """Upper s + w g g^T."""
    return (s00 + w * g0 * g0, s01 + w * g0 * g1, s02 + w * g0 * g2,
            s11 + w * g1 * g1, s12 + w * g1 * g2, s22 + w * g2 * g2)


@numba.njit(cache=True, inline="always", error_model="numpy")
def store_sym(cov, k, s00, s01, s02, s11, s12, s22):
    """cov[k] = the symmetric matrix of the upper triangle s."""
    cov[k, 0, 0] = s00
    cov[k, 0, 1] = cov[k, 1, 0] = s01
    cov[k, 0, 2] = cov[k, 2, 0] = s02
    cov[k, 1, 1] = s11
    cov[k, 1, 2] = cov[k, 2, 1] = s12
    cov[k, 2, 2] = s22


# ----------------------------------------------------------------------------------------
# the kernels' inputs
# ----------------------------------------------------------------------------------------
def undistorted(xy: np.ndarray, camera: Camera) -> np.ndarray:
    """Measured photo coordinates (m) with the lens distortion removed; NaN kept, no copy without distortion."""
    if camera.distortion.is_zero:
        return np.ascontiguousarray(xy)
    x0, y0 = camera.principal_point
    mask = np.all(np.isfinite(xy), axis=-1)
    u = np.where(mask, (xy[..., 0] - x0) / camera.fx, 0.0)
    v = np.where(mask, (xy[..., 1] - y0) / camera.fy, 0.0)
    uu, vv = camera.distortion.remove(u, v)
    out = np.stack([x0 + camera.fx * uu, y0 + camera.fy * vv], axis=-1)
    out[~mask] = np.nan
    return out


def camera_constants(camera: Camera) -> tuple[float, float, float, float]:
    """(x0, y0, fx, fy) of the camera (m), the kernels' camera arguments."""
    x0, y0 = camera.principal_point
    return float(x0), float(y0), camera.fx, camera.fy


def stacked_poses(poses) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(origin (3,), R (n, 3, 3), S (n, 3)): the first projection centre, the rotations and the
    centres relative to it, contiguous, as the kernels take them."""
    origin = poses[0].position.copy()
    R = np.ascontiguousarray(np.stack([p.rotation for p in poses]))
    S = np.ascontiguousarray(np.stack([p.position - origin for p in poses]))
    return origin, R, S
