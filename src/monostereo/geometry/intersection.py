"""Space intersection: 3D points from their photo coordinates in two or more frames.

Three models (``model=``):

``"paper"``
    Gospodinov (2021) eqs. (9), (10), (13), (14), literally: two frames, frame 1 untilted
    (omega = phi = kappa = 0), frame 2 tilted by alpha = phi about Y, with the paper's
    simplified cosines (cZ = -f in frame 2). Four linear equations, least squares.
    It is wrong by hundreds of metres at orbital ranges (paper §2.1); it exists to show it.
``"rigorous"`` (default)
    Linear least squares of the exact collinearity constraints for every frame, in the
    rotation-invariant form ``d x (P - S) = 0`` (d the unit object-space ray of the
    measured image point). Two of its three components are the paper §2.1 equations
    ``(X - Xs) cZ - (Z - Zs) cX = 0`` and ``(Y - Ys) cZ - (Z - Zs) cY = 0`` (up to sign and
    the scale of c); the third, dependent when cZ != 0, keeps the system valid for rays
    with cZ = 0 (a horizontal ray of a laboratory camera). With unit d the normal matrix
    is ``sum(I - d d^T)``: the solution minimises the sum of squared perpendicular
    distances from P to the rays. Batched 3x3 normal equations solved in closed form
    (adjugate) by a parallel numba kernel, centred on the first projection centre.
``"optimal"``
    Gauss-Newton on the reprojection error (photo coordinates, m), started from
    ``rigorous``, independently per point, with the covariance ``(J^T W J)^-1`` for the
    image sigma (``W = I / sigma^2`` per frame).

Convention:
    Poses are :class:`~monostereo.geometry.pose.Pose` (projection centre S in object
    coordinates, ``R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa)``); the ray of a
    measured photo point (x, y) is ``R @ (u, v, -1)`` with ``u = x̄/fx``, ``v = ȳ/fy``
    after removing the lens distortion (``x̄ = x - x0``). Photo x right, y up, metres.
    All outputs are in the object frame of the poses.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numba
import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.camera_kernels import distort_jacobian_kernel
from monostereo.geometry.pose import Pose

__all__ = [
    "paper_points",
    "FLAG_BEHIND",
    "FLAG_NEAR_PARALLEL",
    "FLAG_NOT_CONVERGED",
    "FLAG_TOO_FEW_RAYS",
    "FLAG_SINGULAR",
    "FLAG_NAMES",
    "MODELS",
    "DEFAULT_MIN_ANGLE_RAD",
    "Intersection",
    "intersect",
    "projection_jacobians",
    "rigorous_covariance",
    "pose_covariance",
    "flag_names",
]

FLAG_BEHIND = 1  #: the point is behind at least one camera that observes it
FLAG_NEAR_PARALLEL = 2  #: intersection angle below ``min_angle_rad``
FLAG_NOT_CONVERGED = 4  #: optimal: Gauss-Newton did not converge
FLAG_TOO_FEW_RAYS = 8  #: fewer than 2 finite observations
FLAG_SINGULAR = 16  #: normal equations singular (rays (almost) exactly parallel)

#: Flag bit -> name, in bit order.
FLAG_NAMES = {
    FLAG_BEHIND: "behind",
    FLAG_NEAR_PARALLEL: "near_parallel",
    FLAG_NOT_CONVERGED: "not_converged",
    FLAG_TOO_FEW_RAYS: "too_few_rays",
    FLAG_SINGULAR: "singular",
}

MODELS = ("paper", "rigorous", "optimal")

#: Default ``min_angle_rad``: 0.1 degree (a 10 km base at 400 km gives 25 mrad).
DEFAULT_MIN_ANGLE_RAD = math.radians(0.1)

# det(A) <= _SINGULAR_REL * trace(A)^3 -> singular. For two rays at angle t,
# det / trace^3 = sin(t)^2 / 32: singular below t ~ 2e-7 rad.
_SINGULAR_REL = 1e-15


def flag_names(flags: int) -> list[str]:
    """Names of the bits set in ``flags``.

    >>> flag_names(FLAG_BEHIND | FLAG_SINGULAR)
    ['behind', 'singular']
    """
    return [name for bit, name in FLAG_NAMES.items() if int(flags) & bit]


@dataclass
class Intersection:
    """Result of :func:`intersect` for N points.

    Attributes
    ----------
    xyz : (N, 3) ndarray
        Object coordinates (m). NaN only where ``flags`` has FLAG_TOO_FEW_RAYS or
        FLAG_SINGULAR (a Gauss-Newton that fails keeps the rigorous start and sets
        FLAG_NOT_CONVERGED).
    covariance : (N, 3, 3) ndarray or None
        Covariance of xyz (m^2) for the given image sigma; None without sigma.
    miss_distance : (N,) ndarray
        Ray miss distance (m): for points seen by exactly 2 frames the shortest distance
        between the two rays; for 3 or more rays the RMS perpendicular distance of the
        solution from the rays.
    angle : (N,) ndarray
        Intersection (convergence) angle (rad): the largest angle between any two rays.
    flags : (N,) ndarray of int
        Bitmask of FLAG_* (0 = good).
    reprojection_rms : (N,) ndarray
        RMS over the observing frames of the 2D reprojection error (m, photo coordinates,
        distortion included); NaN when the point is behind a camera (FLAG_BEHIND) or
        has no coordinates.
    model : str
        The model used.

    Convention: coordinates in the object frame of the poses.
    """

    xyz: np.ndarray
    covariance: np.ndarray | None
    miss_distance: np.ndarray
    angle: np.ndarray
    flags: np.ndarray
    reprojection_rms: np.ndarray
    model: str

    @property
    def ok(self) -> np.ndarray:
        """Boolean (N,): no flag set."""
        return self.flags == 0

    @property
    def sigma_xyz(self) -> np.ndarray | None:
        """Standard deviations (N, 3) (m) from the covariance diagonal, or None."""
        if self.covariance is None:
            return None
        return np.sqrt(np.diagonal(self.covariance, axis1=1, axis2=2))

    def flag_counts(self) -> dict[str, int]:
        """Number of points with each flag set, by flag name."""
        return {name: int(np.count_nonzero(self.flags & bit)) for bit, name in FLAG_NAMES.items()}


# ----------------------------------------------------------------------------------------
# numba kernels (one point per iteration of a parallel loop; a loop over frames inside)
# ----------------------------------------------------------------------------------------
@numba.njit(cache=True, inline="always", error_model="numpy")
def _unit_ray(R, i, uu, vv):
    dx = R[i, 0, 0] * uu + R[i, 0, 1] * vv - R[i, 0, 2]
    dy = R[i, 1, 0] * uu + R[i, 1, 1] * vv - R[i, 1, 2]
    dz = R[i, 2, 0] * uu + R[i, 2, 1] * vv - R[i, 2, 2]
    inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
    return dx * inv, dy * inv, dz * inv


@numba.njit(cache=True, inline="always", error_model="numpy")
def _solve_sym3(a00, a01, a02, a11, a12, a22, b0, b1, b2):
    """Closed-form solve of a symmetric 3x3 system; ok=False when (near) singular."""
    c00, c01, c02, c11, c12, c22, det = _adjugate(a00, a01, a02, a11, a12, a22)
    tr = a00 + a11 + a22
    if not (det > _SINGULAR_REL * tr * tr * tr) or not math.isfinite(det):
        return False, 0.0, 0.0, 0.0, det, c00, c01, c02, c11, c12, c22
    x0 = (c00 * b0 + c01 * b1 + c02 * b2) / det
    x1 = (c01 * b0 + c11 * b1 + c12 * b2) / det
    x2 = (c02 * b0 + c12 * b1 + c22 * b2) / det
    return True, x0, x1, x2, det, c00, c01, c02, c11, c12, c22


# helpers of the covariance kernels (_rigorous_cov_kernel, _pose_cov_kernel): inlined, so the
# float operations and their order are those of the code written out in place
@numba.njit(cache=True, inline="always", error_model="numpy")
def _normal_matrix(obs, k, x0, y0, ifx, ify, R, d, im, seen):
    """Unit rays d[i], 1/|m_i| im[i] and seen[i] of point k; the upper A = sum_i (I - d_i d_i^T)."""
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    for i in range(obs.shape[0]):
        uu = (obs[i, k, 0] - x0) * ifx
        vv = (obs[i, k, 1] - y0) * ify
        if not (math.isfinite(uu) and math.isfinite(vv)):
            seen[i] = False
            continue
        seen[i] = True
        dx, dy, dz = _unit_ray(R, i, uu, vv)
        d[i, 0] = dx
        d[i, 1] = dy
        d[i, 2] = dz
        im[i] = 1.0 / math.sqrt(uu * uu + vv * vv + 1.0)
        a00 += 1.0 - dx * dx
        a01 -= dx * dy
        a02 -= dx * dz
        a11 += 1.0 - dy * dy
        a12 -= dy * dz
        a22 += 1.0 - dz * dz
    return a00, a01, a02, a11, a12, a22


@numba.njit(cache=True, inline="always", error_model="numpy")
def _adjugate(a00, a01, a02, a11, a12, a22):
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
def _point_system(obs, xyz, k, x0, y0, ifx, ify, R, d, im, seen):
    """Point k's rays (as _normal_matrix) and ok, x, the adjugate of A and 1/det A; ok=False
    (nothing else meaningful) where x is not finite or A is singular."""
    px = xyz[k, 0]
    py = xyz[k, 1]
    pz = xyz[k, 2]
    if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
        return False, px, py, pz, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    a00, a01, a02, a11, a12, a22 = _normal_matrix(obs, k, x0, y0, ifx, ify, R, d, im, seen)
    c00, c01, c02, c11, c12, c22, det = _adjugate(a00, a01, a02, a11, a12, a22)
    if not (det > 0.0) or not math.isfinite(det):
        return False, px, py, pz, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return True, px, py, pz, c00, c01, c02, c11, c12, c22, 1.0 / det


@numba.njit(cache=True, inline="always", error_model="numpy")
def _no_point(cov, sens, k):
    """Point k has no covariance: cov NaN, sens zero."""
    for p in range(3):
        sens[k, p] = 0.0
        for q in range(3):
            cov[k, p, q] = np.nan


@numba.njit(cache=True, inline="always", error_model="numpy")
def _ray_lever(d, S, i, px, py, pz):
    """Unit ray d_i, r_i = S_i - x and d_i . r_i."""
    dx = d[i, 0]
    dy = d[i, 1]
    dz = d[i, 2]
    rx = S[i, 0] - px
    ry = S[i, 1] - py
    rz = S[i, 2] - pz
    return dx, dy, dz, rx, ry, rz, dx * rx + dy * ry + dz * rz


@numba.njit(cache=True, inline="always", error_model="numpy")
def _photo_ray_change(R, i, c, sc, dx, dy, dz):
    """dd/d(photo coordinate c) = (I - d d^T) R[:, c] sc, sc = 1 / (f_c |m|)."""
    qx = R[i, 0, c]
    qy = R[i, 1, c]
    qz = R[i, 2, c]
    qd = qx * dx + qy * dy + qz * dz
    return (qx - qd * dx) * sc, (qy - qd * dy) * sc, (qz - qd * dz) * sc


@numba.njit(cache=True, inline="always", error_model="numpy")
def _cross(ax, ay, az, dx, dy, dz):
    """a x d: the change of the ray d turned about the axis a."""
    return ay * dz - az * dy, az * dx - ax * dz, ax * dy - ay * dx


@numba.njit(cache=True, inline="always", error_model="numpy")
def _ray_rhs(ex, ey, ez, dx, dy, dz, rx, ry, rz, dr):
    """dd (d . r) + d (dd . r): the right-hand side of a ray change dd = e."""
    er = ex * rx + ey * ry + ez * rz
    return ex * dr + dx * er, ey * dr + dy * er, ez * dr + dz * er


@numba.njit(cache=True, inline="always", error_model="numpy")
def _neg_solve(c00, c01, c02, c11, c12, c22, idet, h0, h1, h2):
    """-A^-1 h with A^-1 = adjugate * idet."""
    return (-(c00 * h0 + c01 * h1 + c02 * h2) * idet,
            -(c01 * h0 + c11 * h1 + c12 * h2) * idet,
            -(c02 * h0 + c12 * h1 + c22 * h2) * idet)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _add_outer(s00, s01, s02, s11, s12, s22, w, g0, g1, g2):
    """Upper s + w g g^T."""
    return (s00 + w * g0 * g0, s01 + w * g0 * g1, s02 + w * g0 * g2,
            s11 + w * g1 * g1, s12 + w * g1 * g2, s22 + w * g2 * g2)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _store_sym(cov, k, s00, s01, s02, s11, s12, s22):
    cov[k, 0, 0] = s00
    cov[k, 0, 1] = cov[k, 1, 0] = s01
    cov[k, 0, 2] = cov[k, 2, 0] = s02
    cov[k, 1, 1] = s11
    cov[k, 1, 2] = cov[k, 2, 1] = s12
    cov[k, 2, 2] = s22


_CHUNK = 2048  # points per parallel task (one scratch array of rays per task)


@numba.njit(parallel=True, cache=True, error_model="numpy")
def _rigorous_kernel(obs, x0, y0, fx, fy, R, S, min_angle, solve, xyz, flags, miss, angle, rms):  # pragma: no cover
    """solve=True: rigorous solution + diagnostics; solve=False: diagnostics of the given xyz."""
    n, N = obs.shape[0], obs.shape[1]
    ifx = 1.0 / fx
    ify = 1.0 / fy
    n_chunks = (N + _CHUNK - 1) // _CHUNK
    for c in numba.prange(n_chunks):
        d = np.empty((n, 3))
        seen = np.empty(n, dtype=np.bool_)
        for k in range(c * _CHUNK, min(N, (c + 1) * _CHUNK)):
            a00 = a01 = a02 = a11 = a12 = a22 = 0.0
            b0 = b1 = b2 = 0.0
            m = 0
            for i in range(n):
                uu = (obs[i, k, 0] - x0) * ifx
                vv = (obs[i, k, 1] - y0) * ify
                if not (math.isfinite(uu) and math.isfinite(vv)):
                    seen[i] = False
                    continue
                seen[i] = True
                dx, dy, dz = _unit_ray(R, i, uu, vv)
                d[i, 0] = dx
                d[i, 1] = dy
                d[i, 2] = dz
                m += 1
                if solve:
                    p00 = 1.0 - dx * dx
                    p01 = -dx * dy
                    p02 = -dx * dz
                    p11 = 1.0 - dy * dy
                    p12 = -dy * dz
                    p22 = 1.0 - dz * dz
                    sx = S[i, 0]
                    sy = S[i, 1]
                    sz = S[i, 2]
                    a00 += p00
                    a01 += p01
                    a02 += p02
                    a11 += p11
                    a12 += p12
                    a22 += p22
                    b0 += p00 * sx + p01 * sy + p02 * sz
                    b1 += p01 * sx + p11 * sy + p12 * sz
                    b2 += p02 * sx + p12 * sy + p22 * sz
            if solve:
                if m < 2:
                    flags[k] = 8
                else:
                    ok, q0, q1, q2, det, c00, c01, c02, c11, c12, c22 = _solve_sym3(
                        a00, a01, a02, a11, a12, a22, b0, b1, b2
                    )
                    if ok:
                        flags[k] = 0
                        xyz[k, 0] = q0
                        xyz[k, 1] = q1
                        xyz[k, 2] = q2
                    else:
                        flags[k] = 16
            px = xyz[k, 0]
            py = xyz[k, 1]
            pz = xyz[k, 2]
            if (flags[k] & (8 | 16)) or not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
                xyz[k, 0] = xyz[k, 1] = xyz[k, 2] = np.nan
                miss[k] = np.nan
                angle[k] = np.nan
                rms[k] = np.nan
                continue
            dist2 = 0.0
            res2 = 0.0
            behind = False
            best = 0.0
            cross_best = 0.0
            i_best = -1
            j_best = -1
            for i in range(n):
                if not seen[i]:
                    continue
                dx = d[i, 0]
                dy = d[i, 1]
                dz = d[i, 2]
                rx = px - S[i, 0]
                ry = py - S[i, 1]
                rz = pz - S[i, 2]
                t = rx * dx + ry * dy + rz * dz
                d2 = rx * rx + ry * ry + rz * rz - t * t
                dist2 += d2 if d2 > 0.0 else 0.0
                cz = R[i, 0, 2] * rx + R[i, 1, 2] * ry + R[i, 2, 2] * rz
                if not (cz < 0.0):
                    behind = True
                else:
                    cx = R[i, 0, 0] * rx + R[i, 1, 0] * ry + R[i, 2, 0] * rz
                    cy = R[i, 0, 1] * rx + R[i, 1, 1] * ry + R[i, 2, 1] * rz
                    eu = obs[i, k, 0] - x0 + fx * cx / cz
                    ev = obs[i, k, 1] - y0 + fy * cy / cz
                    res2 += eu * eu + ev * ev
                for j in range(i + 1, n):
                    if not seen[j]:
                        continue
                    c0 = dy * d[j, 2] - dz * d[j, 1]
                    c1 = dz * d[j, 0] - dx * d[j, 2]
                    c2 = dx * d[j, 1] - dy * d[j, 0]
                    cn = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
                    dot = dx * d[j, 0] + dy * d[j, 1] + dz * d[j, 2]
                    # the largest angle has the smallest cos; compare cos(a) = dot (rays are unit)
                    if i_best < 0 or dot < best:
                        best = dot
                        cross_best = cn
                        i_best = i
                        j_best = j
            best = math.atan2(cross_best, best) if i_best >= 0 else 0.0
            angle[k] = best
            if m == 2 and cross_best > 0.0:
                c0 = d[i_best, 1] * d[j_best, 2] - d[i_best, 2] * d[j_best, 1]
                c1 = d[i_best, 2] * d[j_best, 0] - d[i_best, 0] * d[j_best, 2]
                c2 = d[i_best, 0] * d[j_best, 1] - d[i_best, 1] * d[j_best, 0]
                bx = S[j_best, 0] - S[i_best, 0]
                by = S[j_best, 1] - S[i_best, 1]
                bz = S[j_best, 2] - S[i_best, 2]
                miss[k] = abs(bx * c0 + by * c1 + bz * c2) / cross_best
            else:
                miss[k] = math.sqrt(dist2 / m)
            rms[k] = np.nan if behind else math.sqrt(res2 / m)
            f = flags[k]
            if behind:
                f |= 1
            if best < min_angle:
                f |= 2
            flags[k] = f


@numba.njit(parallel=True, cache=True, error_model="numpy")
def _rigorous2_kernel(obs, x0, y0, fx, fy, R, S, min_angle, xyz, flags, miss, angle, rms):  # pragma: no cover
    """Two frames: the least-squares point of two rays is the midpoint of their common
    perpendicular (the same solution as the normal equations of the n-frame kernel)."""
    N = obs.shape[1]
    ifx = 1.0 / fx
    ify = 1.0 / fy
    r00, r01, r02 = R[0, 0, 0], R[0, 0, 1], R[0, 0, 2]
    r10, r11, r12 = R[0, 1, 0], R[0, 1, 1], R[0, 1, 2]
    r20, r21, r22 = R[0, 2, 0], R[0, 2, 1], R[0, 2, 2]
    q00, q01, q02 = R[1, 0, 0], R[1, 0, 1], R[1, 0, 2]
    q10, q11, q12 = R[1, 1, 0], R[1, 1, 1], R[1, 1, 2]
    q20, q21, q22 = R[1, 2, 0], R[1, 2, 1], R[1, 2, 2]
    s0x, s0y, s0z = S[0, 0], S[0, 1], S[0, 2]
    bx, by, bz = S[1, 0] - s0x, S[1, 1] - s0y, S[1, 2] - s0z
    singular = 32.0 * _SINGULAR_REL  # |a x c|^2 threshold, = det/trace^3 < _SINGULAR_REL
    for k in numba.prange(N):
        u0 = (obs[0, k, 0] - x0) * ifx
        v0 = (obs[0, k, 1] - y0) * ify
        u1 = (obs[1, k, 0] - x0) * ifx
        v1 = (obs[1, k, 1] - y0) * ify
        if not (math.isfinite(u0) and math.isfinite(v0) and math.isfinite(u1) and math.isfinite(v1)):
            flags[k] = 8
            xyz[k, 0] = xyz[k, 1] = xyz[k, 2] = np.nan
            miss[k] = angle[k] = rms[k] = np.nan
            continue
        ax = r00 * u0 + r01 * v0 - r02
        ay = r10 * u0 + r11 * v0 - r12
        az = r20 * u0 + r21 * v0 - r22
        cx = q00 * u1 + q01 * v1 - q02
        cy = q10 * u1 + q11 * v1 - q12
        cz = q20 * u1 + q21 * v1 - q22
        ia = 1.0 / math.sqrt(ax * ax + ay * ay + az * az)
        ic = 1.0 / math.sqrt(cx * cx + cy * cy + cz * cz)
        ax *= ia
        ay *= ia
        az *= ia
        cx *= ic
        cy *= ic
        cz *= ic
        w = ax * cx + ay * cy + az * cz
        nx = ay * cz - az * cy
        ny = az * cx - ax * cz
        nz = ax * cy - ay * cx
        n2 = nx * nx + ny * ny + nz * nz
        if not (n2 > singular):
            flags[k] = 16
            xyz[k, 0] = xyz[k, 1] = xyz[k, 2] = np.nan
            miss[k] = angle[k] = rms[k] = np.nan
            continue
        ba = bx * ax + by * ay + bz * az
        bc = bx * cx + by * cy + bz * cz
        inv_n2 = 1.0 / n2
        t = (ba - w * bc) * inv_n2  # along ray 1 from S1
        s = (w * ba - bc) * inv_n2  # along ray 2 from S2
        px = 0.5 * (t * ax + bx + s * cx)
        py = 0.5 * (t * ay + by + s * cy)
        pz = 0.5 * (t * az + bz + s * cz)
        xyz[k, 0] = px + s0x
        xyz[k, 1] = py + s0y
        xyz[k, 2] = pz + s0z
        cn = math.sqrt(n2)
        miss[k] = abs(bx * nx + by * ny + bz * nz) * (cn * inv_n2)
        ang = math.atan2(cn, w)
        angle[k] = ang
        f = 0
        # camera coordinates of P (relative to each centre): p = R^T r
        e0 = r02 * px + r12 * py + r22 * pz
        gx, gy, gz = px - bx, py - by, pz - bz
        e1 = q02 * gx + q12 * gy + q22 * gz
        if not (e0 < 0.0 and e1 < 0.0):
            f |= 1
            rms[k] = np.nan
        else:
            d0 = r00 * px + r10 * py + r20 * pz
            d1 = r01 * px + r11 * py + r21 * pz
            g0 = q00 * gx + q10 * gy + q20 * gz
            g1 = q01 * gx + q11 * gy + q21 * gz
            ie0 = 1.0 / e0
            ie1 = 1.0 / e1
            ex0 = (obs[0, k, 0] - x0) + fx * d0 * ie0
            ey0 = (obs[0, k, 1] - y0) + fy * d1 * ie0
            ex1 = (obs[1, k, 0] - x0) + fx * g0 * ie1
            ey1 = (obs[1, k, 1] - y0) + fy * g1 * ie1
            rms[k] = math.sqrt(0.5 * (ex0 * ex0 + ey0 * ey0 + ex1 * ex1 + ey1 * ey1))
        if ang < min_angle:
            f |= 2
        flags[k] = f


@numba.njit(parallel=True, cache=True, error_model="numpy")
def _rigorous_cov_kernel(obs, x0, y0, fx, fy, R, S, sig2, xyz, rot_frame, ax, ay, az, rot_var, cov, sens):  # pragma: no cover
    """Analytic first-order covariance of the rigorous point (and its sensitivity to a rotation).

    For x = A^-1 b, A = sum P_i, P_i = I - d_i d_i^T, b = sum P_i S_i, a change dd_i of the unit
    ray i moves x by dx = -A^-1 [dd_i (d_i . r_i) + d_i (dd_i . r_i)], r_i = S_i - x. With
    d = R m / |m|, m = (u, v, -1): dd/du = (I - d d^T) R e_0 / |m|, so d(photo x) = fx du
    gives dd = (I - d d^T) R[:, 0] / (fx |m|) (y: column 1, fy). cov = sum_i sig2_i sum_c g g^T.
    rot_frame >= 0: sens = dx/dtheta for frame rot_frame turned about the unit axis a in the
    object frame (dd = a x d), and cov += rot_var sens sens^T. xyz relative to S[0].
    """
    n, N = obs.shape[0], obs.shape[1]
    ifx = 1.0 / fx
    ify = 1.0 / fy
    n_chunks = (N + _CHUNK - 1) // _CHUNK
    for ch in numba.prange(n_chunks):
        d = np.empty((n, 3))
        im = np.empty(n)
        seen = np.empty(n, dtype=np.bool_)
        for k in range(ch * _CHUNK, min(N, (ch + 1) * _CHUNK)):
            ok, px, py, pz, c00, c01, c02, c11, c12, c22, idet = _point_system(obs, xyz, k, x0, y0, ifx, ify,
                                                                                R, d, im, seen)
            if not ok:
                _no_point(cov, sens, k)
                continue
            s00 = s01 = s02 = s11 = s12 = s22 = 0.0
            t0 = t1 = t2 = 0.0
            for i in range(n):
                if not seen[i]:
                    continue
                dx, dy, dz, rx, ry, rz, dr = _ray_lever(d, S, i, px, py, pz)
                for c in range(3):
                    if c < 2:
                        ex, ey, ez = _photo_ray_change(R, i, c, im[i] * (ifx if c == 0 else ify), dx, dy, dz)
                    else:
                        if i != rot_frame:
                            continue
                        ex, ey, ez = _cross(ax, ay, az, dx, dy, dz)
                    h0, h1, h2 = _ray_rhs(ex, ey, ez, dx, dy, dz, rx, ry, rz, dr)
                    g0, g1, g2 = _neg_solve(c00, c01, c02, c11, c12, c22, idet, h0, h1, h2)
                    if c < 2:
                        w = sig2[i]
                    else:
                        t0 = g0
                        t1 = g1
                        t2 = g2
                        w = rot_var
                    s00, s01, s02, s11, s12, s22 = _add_outer(s00, s01, s02, s11, s12, s22, w, g0, g1, g2)
            sens[k, 0] = t0
            sens[k, 1] = t1
            sens[k, 2] = t2
            _store_sym(cov, k, s00, s01, s02, s11, s12, s22)


@numba.njit(parallel=True, cache=True, error_model="numpy")
def _optimal_kernel(obs, x0, y0, fx, fy, R, S, w, max_iter, tol, xyz, flags, info):  # pragma: no cover
    """Gauss-Newton per point; info (N, 6) receives the upper triangle of J^T W J."""
    n, N = obs.shape[0], obs.shape[1]
    ifx = 1.0 / fx
    ify = 1.0 / fy
    for k in numba.prange(N):
        if flags[k] & (8 | 16):
            for q in range(6):
                info[k, q] = np.nan
            continue
        px = xyz[k, 0]
        py = xyz[k, 1]
        pz = xyz[k, 2]
        converged = False
        failed = False
        for it in range(max_iter + 1):
            a00 = a01 = a02 = a11 = a12 = a22 = 0.0
            g0 = g1 = g2 = 0.0
            scale = 0.0
            for i in range(n):
                uu = (obs[i, k, 0] - x0) * ifx
                vv = (obs[i, k, 1] - y0) * ify
                if not (math.isfinite(uu) and math.isfinite(vv)):
                    continue
                rx = px - S[i, 0]
                ry = py - S[i, 1]
                rz = pz - S[i, 2]
                cx = R[i, 0, 0] * rx + R[i, 1, 0] * ry + R[i, 2, 0] * rz
                cy = R[i, 0, 1] * rx + R[i, 1, 1] * ry + R[i, 2, 1] * rz
                cz = R[i, 0, 2] * rx + R[i, 1, 2] * ry + R[i, 2, 2] * rz
                if not (cz < 0.0):
                    failed = True
                    break
                iz = -1.0 / cz
                uh = cx * iz
                vh = cy * iz
                ru = fx * (uu - uh)
                rv = fy * (vv - vh)
                ju0 = fx * iz * (R[i, 0, 0] + uh * R[i, 0, 2])
                ju1 = fx * iz * (R[i, 1, 0] + uh * R[i, 1, 2])
                ju2 = fx * iz * (R[i, 2, 0] + uh * R[i, 2, 2])
                jv0 = fy * iz * (R[i, 0, 1] + vh * R[i, 0, 2])
                jv1 = fy * iz * (R[i, 1, 1] + vh * R[i, 1, 2])
                jv2 = fy * iz * (R[i, 2, 1] + vh * R[i, 2, 2])
                wi = w[i]
                a00 += wi * (ju0 * ju0 + jv0 * jv0)
                a01 += wi * (ju0 * ju1 + jv0 * jv1)
                a02 += wi * (ju0 * ju2 + jv0 * jv2)
                a11 += wi * (ju1 * ju1 + jv1 * jv1)
                a12 += wi * (ju1 * ju2 + jv1 * jv2)
                a22 += wi * (ju2 * ju2 + jv2 * jv2)
                g0 += wi * (ju0 * ru + jv0 * rv)
                g1 += wi * (ju1 * ru + jv1 * rv)
                g2 += wi * (ju2 * ru + jv2 * rv)
                rr = math.sqrt(rx * rx + ry * ry + rz * rz)
                if scale == 0.0 or rr < scale:
                    scale = rr
            if failed:
                break
            info[k, 0] = a00
            info[k, 1] = a01
            info[k, 2] = a02
            info[k, 3] = a11
            info[k, 4] = a12
            info[k, 5] = a22
            if converged or it == max_iter:
                break
            ok, d0, d1, d2, det, c00, c01, c02, c11, c12, c22 = _solve_sym3(a00, a01, a02, a11, a12, a22, g0, g1, g2)
            if not ok:
                failed = True
                break
            px += d0
            py += d1
            pz += d2
            if math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) <= tol * scale:
                converged = True  # one more pass evaluates J at the final point
        if failed or not converged or not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
            flags[k] |= 4
            if failed:
                for q in range(6):
                    info[k, q] = np.nan
        if math.isfinite(px) and math.isfinite(py) and math.isfinite(pz):
            xyz[k, 0] = px
            xyz[k, 1] = py
            xyz[k, 2] = pz


# ----------------------------------------------------------------------------------------
# input checking and preparation
# ----------------------------------------------------------------------------------------
def _check_poses(poses, n_frames: int | None = None) -> list[Pose]:
    if isinstance(poses, Pose) or not hasattr(poses, "__len__"):
        raise InputError(
            f"poses = {type(poses).__name__}: give a sequence of at least 2 Pose objects, one per frame"
        )
    poses = list(poses)
    for i, p in enumerate(poses):
        if not isinstance(p, Pose):
            raise InputError(f"poses[{i}] is a {type(p).__name__}, not a Pose: build it with Pose.from_opk(position_m, omega, phi, kappa)")
        if not (np.all(np.isfinite(p.position)) and np.all(np.isfinite(p.rotation))):
            raise InputError(f"poses[{i}] contains NaN or inf: give finite positions (m) and rotations")
    if len(poses) < 2:
        raise InputError(f"{len(poses)} pose(s) given: intersection needs at least 2 frames")
    if n_frames is not None and len(poses) != n_frames:
        raise InputError(
            f"xy has {n_frames} frames but {len(poses)} poses were given: give one pose per frame (xy axis 0)"
        )
    return poses


def _check_xy(xy) -> np.ndarray:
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


def _check_camera(camera) -> Camera:
    if not isinstance(camera, Camera):
        raise InputError(f"camera is a {type(camera).__name__}, not a Camera: build it with Camera(focal_length_m, ...)")
    return camera


def _check_sigma(sigma, n: int) -> np.ndarray | None:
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


def _undistorted(xy: np.ndarray, camera: Camera) -> np.ndarray:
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


def _cam(camera: Camera) -> tuple[float, float, float, float]:
    x0, y0 = camera.principal_point
    return float(x0), float(y0), camera.fx, camera.fy


def _paper_solve(obs, camera, R, S, poses) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. (9), (10), (13), (14) divided by f (u = x̄/f): least squares, closed form."""
    if len(poses) != 2:
        raise InputError(f"model 'paper' takes exactly 2 frames, got {len(poses)}: use model='rigorous' for more")
    names = ("omega", "phi", "kappa")
    tol = 1e-9
    for name, value in zip(names, poses[0].opk):
        if abs(value) > tol:
            raise InputError(
                f"model 'paper' needs frame 1 untilted, but its {name} = {value:.6g} rad: "
                "express the poses in the conventional frame of S1 or use model='rigorous'"
            )
    opk2 = poses[1].opk
    for name, value in zip(names, opk2):
        if name != "phi" and abs(value) > tol:
            raise InputError(
                f"model 'paper' allows frame 2 only a tilt phi (alpha) about Y, but its {name} = "
                f"{value:.6g} rad: use model='rigorous' for a general attitude"
            )
    x0, y0, fx, fy = _cam(camera)
    u = (obs[..., 0] - x0) / fx
    v = (obs[..., 1] - y0) / fy
    a = float(opk2[1])
    ca, sa = math.cos(a), math.sin(a)
    u1, v1, u2, v2 = u[0], v[0], u[1], v[1]
    N = u1.shape[0]
    xyz = np.empty((N, 3))
    flags = np.empty(N, dtype=np.int64)
    with _KERNEL_LOCK, numba.parallel_chunksize(_SCHEDULE_CHUNK):
        _paper_kernel(u1, v1, u2, v2, ca, sa, np.ascontiguousarray(S, dtype=float), xyz, flags)
    return xyz, flags


@numba.njit(parallel=True, cache=True, error_model="numpy")
def _paper_kernel(u1, v1, u2, v2, ca, sa, S, xyz, flags):  # pragma: no cover
    """Normal equations of eqs. (9), (10), (13), (14) per point, solved in closed form (adjugate)."""
    s10, s11, s12 = S[0, 0], S[0, 1], S[0, 2]
    s20, s21, s22 = S[1, 0], S[1, 1], S[1, 2]
    for k in numba.prange(u1.shape[0]):
        a1, b1, a2, b2 = u1[k], v1[k], u2[k], v2[k]
        if not (math.isfinite(a1) and math.isfinite(b1) and math.isfinite(a2) and math.isfinite(b2)):
            flags[k] = 8
            xyz[k, 0] = xyz[k, 1] = xyz[k, 2] = np.nan
            continue
        k2 = a2 * ca - sa  # [x2 cos a - f sin a] / f
        # rows: (9) [1, 0, u1] . P = Xs1 + Zs1 u1   (10) [0, 1, v1] . P = Ys1 + Zs1 v1
        #       (13) [1, 0, k2] . P = Xs2 + Zs2 k2  (14) [0, 1, v2] . P = Ys2 + Zs2 v2
        r9 = s10 + s12 * a1
        r10 = s11 + s12 * b1
        r13 = s20 + s22 * k2
        r14 = s21 + s22 * b2
        ok, q0, q1, q2, det, c00, c01, c02, c11, c12, c22 = _solve_sym3(
            2.0, 0.0, a1 + k2, 2.0, b1 + b2, a1 * a1 + k2 * k2 + b1 * b1 + b2 * b2,
            r9 + r13, r10 + r14, a1 * r9 + k2 * r13 + b1 * r10 + b2 * r14,
        )
        if ok:
            flags[k] = 0
            xyz[k, 0] = q0
            xyz[k, 1] = q1
            xyz[k, 2] = q2
        else:
            flags[k] = 16
            xyz[k, 0] = xyz[k, 1] = xyz[k, 2] = np.nan


# numba's fallback "workqueue" threading layer must not be entered by two threads at once;
# the kernels use every core anyway, so concurrent calls are serialised.
_KERNEL_LOCK = threading.RLock()
_SCHEDULE_CHUNK = 16384


def _solve(model, obs, R, S, poses, camera, w, max_iterations, tolerance, min_angle=0.0, diagnostics=False):
    """Solve; returns (xyz, flags, info or None, miss, angle, rms)."""
    # dynamic scheduling in chunks: a thread slowed by another process does not hold up the rest
    with _KERNEL_LOCK, numba.parallel_chunksize(_SCHEDULE_CHUNK):
        return _solve_unlocked(model, obs, R, S, poses, camera, w, max_iterations, tolerance, min_angle, diagnostics)


def _solve_unlocked(model, obs, R, S, poses, camera, w, max_iterations, tolerance, min_angle, diagnostics):
    N = obs.shape[1]
    cam = _cam(camera)
    miss = np.empty(N)
    angle = np.empty(N)
    rms = np.empty(N)
    info = None
    if model == "paper":
        xyz, flags = _paper_solve(obs, camera, R, S, poses)
        if diagnostics:
            _rigorous_kernel(obs, *cam, R, S, min_angle, False, xyz, flags, miss, angle, rms)
    else:
        xyz = np.empty((N, 3))
        flags = np.zeros(N, dtype=np.int64)
        if obs.shape[0] == 2:
            _rigorous2_kernel(obs, *cam, R, S, min_angle, xyz, flags, miss, angle, rms)
        else:
            _rigorous_kernel(obs, *cam, R, S, min_angle, True, xyz, flags, miss, angle, rms)
        if model == "optimal":
            # diagnostics flags (behind, near-parallel) of the start are recomputed below
            flags &= 8 | 16
            info = np.empty((N, 6))
            _optimal_kernel(obs, *cam, R, S, w, max_iterations, tolerance, xyz, flags, info)
            if diagnostics:
                _rigorous_kernel(obs, *cam, R, S, min_angle, False, xyz, flags, miss, angle, rms)
    return xyz, flags, info, miss, angle, rms


def _sym_from_upper(info: np.ndarray) -> np.ndarray:
    a00, a01, a02, a11, a12, a22 = info.T
    return np.stack([np.stack([a00, a01, a02], -1), np.stack([a01, a11, a12], -1), np.stack([a02, a12, a22], -1)], -2)


def _inverse_or_nan(A: np.ndarray) -> np.ndarray:
    out = np.full(A.shape, np.nan)
    good = np.all(np.isfinite(A), axis=(1, 2))
    if np.any(good):
        Ag = A[good]
        det = np.linalg.det(Ag)
        ok = det > _SINGULAR_REL * np.trace(Ag, axis1=1, axis2=2) ** 3
        inv = np.full(Ag.shape, np.nan)
        if np.any(ok):
            inv[ok] = np.linalg.inv(Ag[ok])
        out[good] = inv
    return out


def _rigorous_covariance(obs, R, S, camera, sigma, xyz_rel, rot_frame=-1, rot_axis=None, rot_sigma=0.0,
                         dtype=np.float64):
    """Analytic first-order covariance (N, 3, 3) of the rigorous points and the sensitivity (N, 3).

    ``xyz_rel``: the rigorous solution relative to ``S[0]`` (NaN = no point). ``rot_frame`` >= 0:
    the sensitivity dP/dtheta (m/rad) of frame ``rot_frame`` turned about the unit object-frame
    ``rot_axis``, and its share ``rot_sigma^2 s s^T`` added to the covariance; else zeros.
    """
    N = obs.shape[1]
    cov = np.empty((N, 3, 3), dtype=dtype)
    sens = np.empty((N, 3), dtype=dtype)
    a = np.zeros(3) if rot_axis is None else np.asarray(rot_axis, float)
    sig2 = np.ascontiguousarray(np.asarray(sigma, float) ** 2)
    with _KERNEL_LOCK, numba.parallel_chunksize(1):
        _rigorous_cov_kernel(obs, *_cam(camera), R, S, sig2, np.ascontiguousarray(xyz_rel, dtype=float),
                             int(rot_frame), float(a[0]), float(a[1]), float(a[2]), float(rot_sigma) ** 2, cov, sens)
    return cov, sens


def rigorous_covariance(xy, poses, camera: Camera, xyz, sigma, *, rotation_frame: int | None = None,
                        rotation_axis=None, rotation_sigma: float = 0.0, dtype=np.float64):
    """Analytic first-order covariance of ``rigorous`` points, optionally with a rotation's share.

    The same propagation as ``intersect(..., model="rigorous", sigma=...)`` (which calls it), for
    points already intersected: for x = A^-1 b (A = sum P_i, P_i = I - d_i d_i^T, b = sum P_i S_i)
    a change dd_i of the unit ray i gives dx = -A^-1 [dd_i (d_i . r_i) + d_i (dd_i . r_i)],
    r_i = S_i - x; dd_i / d(photo coordinate) from d = R m / |m|, m = (x̄/fx, ȳ/fy, -1) (the lens
    distortion's Jacobian neglected). Cov = sum_i sigma_i^2 sum_c g_ic g_ic^T.

    Parameters
    ----------
    xy : (n_frames, N, 2) array_like
        Measured photo coordinates (m), as for :func:`intersect`.
    poses : sequence of Pose
    camera : Camera
    xyz : (N, 3) array_like
        The rigorous points (m, object frame), e.g. ``intersect(xy, poses, camera).xyz``.
    sigma : float or (n_frames,) array_like
        Image sigma (m, photo coordinates, per axis).
    rotation_frame : int, optional, keyword-only
        Also the sensitivity s = dP/dtheta (m/rad) of the points to frame ``rotation_frame``
        turned by theta about ``rotation_axis``; ``rotation_sigma^2 s s^T`` is added to the
        covariance.
    rotation_axis : (3,) array_like, keyword-only
        Unit axis in the object frame (active rotation ``R -> Rot(axis, theta) R``).
    rotation_sigma : float, keyword-only
        Sigma of theta (rad).
    dtype : numpy dtype, keyword-only
        Of the outputs (float32 halves the memory of a large cloud).

    Returns
    -------
    covariance : (N, 3, 3) ndarray
        m^2; NaN where xyz is not finite.
    sensitivity : (N, 3) ndarray
        m/rad; zeros without ``rotation_frame`` and where xyz is not finite.

    Convention: R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa); object-frame results.

    >>> cam = Camera(0.1)
    >>> poses = [Pose.from_opk([0, 0, 0], 0, 0, 0), Pose.from_opk([1000.0, 0, 0], 0, 0, 0)]
    >>> xy = np.array([[[0.0, 0.0]], [[-0.01, 0.0]]])
    >>> cov, _ = rigorous_covariance(xy, poses, cam, intersect(xy, poses, cam).xyz, 1e-6)
    >>> round(float(np.sqrt(cov[0, 2, 2])), 3)  # sigma_Z = sqrt(2) Z^2 sigma / (B f)
    1.414
    """
    camera = _check_camera(camera)
    xy = _check_xy(xy)
    poses = _check_poses(poses, xy.shape[0])
    sig = _check_sigma(sigma, xy.shape[0])
    if sig is None:
        raise InputError("sigma = None: give the image-measurement sigma in metres")
    P = np.asarray(xyz, dtype=float)
    if P.shape != (xy.shape[1], 3):
        raise InputError(f"xyz has shape {P.shape}: expected ({xy.shape[1]}, 3), one point per column of xy")
    if rotation_frame is not None:
        if not (isinstance(rotation_frame, (int, np.integer)) and 0 <= rotation_frame < len(poses)):
            raise InputError(f"rotation_frame = {rotation_frame!r}: give a frame index 0-{len(poses) - 1}")
        ax = np.asarray(rotation_axis, dtype=float)
        if ax.shape != (3,) or not abs(np.linalg.norm(ax) - 1.0) < 1e-9:
            raise InputError(f"rotation_axis = {rotation_axis!r}: give a unit 3-vector in the object frame")
    origin = poses[0].position
    R = np.ascontiguousarray(np.stack([p.rotation for p in poses]))
    S = np.ascontiguousarray(np.stack([p.position - origin for p in poses]))
    obs = _undistorted(xy, camera)
    return _rigorous_covariance(obs, R, S, camera, sig, P - origin,
                                -1 if rotation_frame is None else int(rotation_frame), rotation_axis,
                                float(rotation_sigma), dtype)


def _propagated_covariance(model, obs, R, S, poses, camera, sigma, max_iterations, tolerance, xyz0):
    """First-order propagation of the image sigma through the estimator (central differences).

    Used for ``paper``; ``rigorous`` uses the analytic :func:`_rigorous_covariance` (this is
    its test oracle)."""
    n, N = obs.shape[0], obs.shape[1]
    cov = np.zeros((N, 3, 3))
    # step 1e-6 f in the image: truncation O(h^2), rounding O(eps |P - S1| f / h): both far
    # below the propagated sigma.
    w = np.ones(n)
    for i in range(n):
        for c, f in enumerate((camera.fx, camera.fy)):
            h = 1e-6 * f
            plus, minus = obs.copy(), obs.copy()
            plus[i, :, c] += h
            minus[i, :, c] -= h
            xp = _solve(model, plus, R, S, poses, camera, w, max_iterations, tolerance)[0]
            xm = _solve(model, minus, R, S, poses, camera, w, max_iterations, tolerance)[0]
            g = (xp - xm) / (2 * h)  # dP / d(photo coordinate), m/m
            g = np.where(np.isfinite(obs[i, :, c])[:, None], g, 0.0)
            cov += (sigma[i] ** 2) * g[:, :, None] * g[:, None, :]
    bad = ~np.all(np.isfinite(xyz0), axis=1)
    cov[bad] = np.nan
    return cov


def intersect(
    xy,
    poses,
    camera: Camera,
    model: str = "rigorous",
    sigma=None,
    *,
    min_angle_rad: float = DEFAULT_MIN_ANGLE_RAD,
    max_iterations: int = 10,
    tolerance: float = 1e-12,
) -> Intersection:
    """Intersect the rays of N points measured in n >= 2 frames.

    Parameters
    ----------
    xy : (n_frames, N, 2) array_like
        Measured photo coordinates (m; principal point included, lens distortion present:
        it is removed with ``camera``). NaN in a row = the point is not observed in that
        frame (multi-frame tracks).
    poses : sequence of n_frames Pose
        Exterior orientation of each frame.
    camera : Camera
        The (one) camera of all frames.
    model : {"rigorous", "optimal", "paper"}
        See the module docstring. ``paper`` needs exactly 2 frames, frame 1 with
        omega = phi = kappa = 0 and frame 2 with omega = kappa = 0 (tilt alpha = phi).
    sigma : float or (n_frames,) array_like, optional
        Image-measurement standard deviation (m, photo coordinates, per axis). Given ->
        ``covariance`` is computed. For ``optimal`` it is ``(J^T W J)^-1`` at the solution
        (W = I / sigma_i^2), the Cramer-Rao bound; for ``rigorous`` and ``paper`` it is the
        first-order propagation of the image sigma through that estimator (``rigorous``: its
        analytic Jacobian, :func:`rigorous_covariance`; ``paper``: its numerical Jacobian at
        the measured coordinates, central differences), i.e. the covariance of that
        (sub-optimal) estimate. Sigma applies to the undistorted photo coordinates;
        the lens distortion's Jacobian (close to identity) is neglected.
    min_angle_rad : float, keyword-only
        Points whose intersection angle is below this get FLAG_NEAR_PARALLEL (rad).
    max_iterations : int, keyword-only
        Gauss-Newton iterations of ``optimal``.
    tolerance : float, keyword-only
        ``optimal`` has converged when its step is below ``tolerance`` times the distance
        to the nearest observing camera (dimensionless).

    Returns
    -------
    Intersection
        Coordinates (m), optional covariance (m^2), miss distance (m), intersection angle
        (rad), flags, reprojection RMS (m).

    Raises
    ------
    InputError
        Wrong shapes, inf in xy, fewer than 2 frames, non-Pose poses, unknown model, bad
        sigma; for ``paper``, poses that do not fit the one-tilt model.

    Convention: poses give S in object coordinates and R_object_from_camera =
    Rx(omega) Ry(phi) Rz(kappa); a point is in front of a camera when its camera-frame z
    is negative (the camera looks along -Z). Results are in the object frame.

    Examples
    --------
    >>> import numpy as np
    >>> from monostereo import Camera, Pose, project
    >>> cam = Camera(0.1)
    >>> poses = [Pose.from_opk([0, 0, 0], 0, 0, 0), Pose.from_opk([1000.0, 0, 0], 0, 0, 0)]
    >>> pts = np.array([[300.0, 200.0, -10000.0]])
    >>> res = intersect(project(pts, poses, cam), poses, cam)
    >>> np.round(res.xyz, 6).tolist(), res.flags.tolist()
    ([[300.0, 200.0, -10000.0]], [0])
    """
    if model not in MODELS:
        raise InputError(f"model = {model!r}: choose one of {', '.join(MODELS)}")
    camera = _check_camera(camera)
    xy = _check_xy(xy)
    poses = _check_poses(poses, xy.shape[0])
    n, N = xy.shape[0], xy.shape[1]
    sig = _check_sigma(sigma, n)
    if not (isinstance(min_angle_rad, (int, float, np.floating, np.integer)) and math.isfinite(min_angle_rad) and min_angle_rad >= 0):
        raise InputError(f"min_angle_rad = {min_angle_rad!r}: give a finite angle >= 0 in radians")
    if not (isinstance(max_iterations, (int, np.integer)) and max_iterations >= 1):
        raise InputError(f"max_iterations = {max_iterations!r}: give an integer >= 1")
    if not (isinstance(tolerance, (int, float, np.floating)) and math.isfinite(tolerance) and tolerance > 0):
        raise InputError(f"tolerance = {tolerance!r}: give a small positive number, e.g. 1e-12")

    origin = poses[0].position.copy()
    R = np.ascontiguousarray(np.stack([p.rotation for p in poses]))
    S = np.ascontiguousarray(np.stack([p.position - origin for p in poses]))
    obs = _undistorted(xy, camera)
    w = np.ones(n) if sig is None else 1.0 / (sig / sig.min()) ** 2

    xyz, flags, info, miss, angle, rms = _solve(
        model, obs, R, S, poses, camera, w, int(max_iterations), float(tolerance), float(min_angle_rad), True
    )

    covariance = None
    if sig is not None:
        if model == "optimal":
            info = _sym_from_upper(info) / sig.min() ** 2
            covariance = _inverse_or_nan(info)
        elif model == "rigorous":
            covariance = _rigorous_covariance(obs, R, S, camera, sig, xyz)[0]
        else:
            covariance = _propagated_covariance(model, obs, R, S, poses, camera, sig, max_iterations, tolerance, xyz)

    xyz += origin
    if not camera.distortion.is_zero:
        rms = _reprojection_rms(xy, xyz, poses, camera, flags)
    return Intersection(
        xyz=xyz,
        covariance=covariance,
        miss_distance=miss,
        angle=angle,
        flags=flags,
        reprojection_rms=rms,
        model=model,
    )


def _reprojection_rms(xy, xyz, poses, camera, flags) -> np.ndarray:
    """RMS (m) of the measured-minus-projected photo coordinates, distortion included."""
    total = np.zeros(xyz.shape[0])
    count = np.zeros(xyz.shape[0])
    good = np.all(np.isfinite(xyz), axis=1)
    safe = np.where(good[:, None], xyz, 0.0)
    for i, p in enumerate(poses):
        pc = p.camera_from_object(safe)
        front = pc[:, 2] < 0
        pc = np.where(front[:, None], pc, [0.0, 0.0, -1.0])
        e = xy[i] - camera.photo_from_camera(pc)
        seen = np.all(np.isfinite(xy[i]), axis=1)
        e2 = np.where(seen, np.sum(np.where(seen[:, None], e, 0.0) ** 2, axis=1), 0.0)
        total += e2
        count += seen
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(total / count)
    return np.where(good & ((flags & FLAG_BEHIND) == 0), rms, np.nan)


# ----------------------------------------------------------------------------------------
# Jacobians of the projection
# ----------------------------------------------------------------------------------------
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
    if not isinstance(pose, Pose):
        raise InputError(f"pose is a {type(pose).__name__}, not a Pose")
    camera = _check_camera(camera)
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
    from monostereo.geometry.rotation import rx, ry, rz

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


# ----------------------------------------------------------------------------------------
# the poses' share of the point covariance (added for the refinement's pose covariance)
# ----------------------------------------------------------------------------------------
@numba.njit(parallel=True, cache=True, error_model="numpy")
def _pose_cov_kernel(obs, x0, y0, fx, fy, R, S, xyz, sig2, gt, gw, active, L, col, cov, sens):  # pragma: no cover
    """Per point: cov = A^-1 (H_image + H_pose) A^-1 and sens = dP/dp_col.

    A = sum P_i, r_i = S_i - x. Generator k moves frame i by gt[k, i] and turns it about
    gw[k, i] (object frame: dd = w x d), skipped where not ``active[k, i]``; its right-hand
    side is h_k = sum_i [dd_i (d_i . r_i) + d_i (dd_i . r_i) - P_i t_i], dP/dp_k = -A^-1 h_k.
    H_pose = sum_m v_m v_m^T with v_m = sum_k L[k, m] h_k (C = L L^T); H_image = sum_i sig2_i
    sum_c e_ic e_ic^T with e the same right-hand side for a photo coordinate (as in
    _rigorous_cov_kernel). xyz relative to S[0].
    """
    n, N = obs.shape[0], obs.shape[1]
    K = gt.shape[0]
    M = L.shape[1]
    ifx = 1.0 / fx
    ify = 1.0 / fy
    n_chunks = (N + _CHUNK - 1) // _CHUNK
    for ch in numba.prange(n_chunks):
        d = np.empty((n, 3))
        im = np.empty(n)
        seen = np.empty(n, dtype=np.bool_)
        h = np.empty((K, 3))
        for k in range(ch * _CHUNK, min(N, (ch + 1) * _CHUNK)):
            ok, px, py, pz, c00, c01, c02, c11, c12, c22, idet = _point_system(obs, xyz, k, x0, y0, ifx, ify,
                                                                                R, d, im, seen)
            if not ok:
                _no_point(cov, sens, k)
                continue
            s00 = s01 = s02 = s11 = s12 = s22 = 0.0
            for j in range(K):
                h[j, 0] = 0.0
                h[j, 1] = 0.0
                h[j, 2] = 0.0
            for i in range(n):
                if not seen[i]:
                    continue
                dx, dy, dz, rx, ry, rz, dr = _ray_lever(d, S, i, px, py, pz)
                # image part (as _rigorous_cov_kernel)
                w = sig2[i]
                for c in range(2):
                    ex, ey, ez = _photo_ray_change(R, i, c, im[i] * (ifx if c == 0 else ify), dx, dy, dz)
                    e0, e1, e2 = _ray_rhs(ex, ey, ez, dx, dy, dz, rx, ry, rz, dr)
                    s00, s01, s02, s11, s12, s22 = _add_outer(s00, s01, s02, s11, s12, s22, w, e0, e1, e2)
                for j in range(K):
                    if not active[j, i]:
                        continue
                    ex, ey, ez = _cross(gw[j, i, 0], gw[j, i, 1], gw[j, i, 2], dx, dy, dz)
                    e0, e1, e2 = _ray_rhs(ex, ey, ez, dx, dy, dz, rx, ry, rz, dr)
                    tx = gt[j, i, 0]
                    ty = gt[j, i, 1]
                    tz = gt[j, i, 2]
                    td = tx * dx + ty * dy + tz * dz
                    h[j, 0] += e0 - (tx - td * dx)
                    h[j, 1] += e1 - (ty - td * dy)
                    h[j, 2] += e2 - (tz - td * dz)
            for m in range(M):
                v0 = v1 = v2 = 0.0
                for j in range(K):
                    lj = L[j, m]
                    v0 += lj * h[j, 0]
                    v1 += lj * h[j, 1]
                    v2 += lj * h[j, 2]
                s00, s01, s02, s11, s12, s22 = _add_outer(s00, s01, s02, s11, s12, s22, 1.0, v0, v1, v2)
            if col >= 0:
                sens[k, 0], sens[k, 1], sens[k, 2] = _neg_solve(c00, c01, c02, c11, c12, c22, idet,
                                                                h[col, 0], h[col, 1], h[col, 2])
            else:
                sens[k, 0] = 0.0
                sens[k, 1] = 0.0
                sens[k, 2] = 0.0
            # cov = A^-1 H A^-1 (A^-1 = cofactor / det, symmetric): T = adj H, cov = T adj / det^2
            t00 = c00 * s00 + c01 * s01 + c02 * s02
            t01 = c00 * s01 + c01 * s11 + c02 * s12
            t02 = c00 * s02 + c01 * s12 + c02 * s22
            t10 = c01 * s00 + c11 * s01 + c12 * s02
            t11 = c01 * s01 + c11 * s11 + c12 * s12
            t12 = c01 * s02 + c11 * s12 + c12 * s22
            t20 = c02 * s00 + c12 * s01 + c22 * s02
            t21 = c02 * s01 + c12 * s11 + c22 * s12
            t22 = c02 * s02 + c12 * s12 + c22 * s22
            i2 = idet * idet
            _store_sym(cov, k, (t00 * c00 + t01 * c01 + t02 * c02) * i2, (t00 * c01 + t01 * c11 + t02 * c12) * i2,
                       (t00 * c02 + t01 * c12 + t02 * c22) * i2, (t10 * c01 + t11 * c11 + t12 * c12) * i2,
                       (t10 * c02 + t11 * c12 + t12 * c22) * i2, (t20 * c02 + t21 * c12 + t22 * c22) * i2)


def pose_covariance(xy, poses, camera: Camera, xyz, translations, rotations, covariance, *, sigma=None,
                    sensitivity_index: int | None = None, dtype=np.float64):
    """The pose unknowns' share G C G^T of the covariance of ``rigorous`` points (analytic),
    optionally plus the image part of :func:`rigorous_covariance` (one pass over the points).

    For x = A^-1 b (A = sum P_i, P_i = I - d_i d_i^T, b = sum P_i S_i) a pose unknown p_k that
    moves the projection centre of frame i by ``translations[k, i] dp`` and turns its rays by
    ``rotations[k, i] dp`` (rotation vector, object frame: dd_i = w x d_i) moves the point by
    dx = A^-1 sum_i [P_i t_i - dd_i (d_i . r_i) - d_i (dd_i . r_i)], r_i = S_i - x (first
    order; the same derivation as :func:`rigorous_covariance`'s rotation sensitivity, of which
    this is the multi-parameter form). Per point the right-hand sides h_k of the generators
    (only the frames each one touches) are combined by C = L L^T (eigen-decomposition) into
    H = sum_m v_m v_m^T, v_m = sum_k L_km h_k, and cov = A^-1 (H_image + H) A^-1: memory O(N).

    Parameters
    ----------
    xy : (n_frames, N, 2) array_like
        Measured photo coordinates (m), as for :func:`intersect`.
    poses : sequence of Pose
        The poses the points were intersected with.
    camera : Camera
    xyz : (N, 3) array_like
        The rigorous points (m, object frame).
    translations : (K, n_frames, 3) array_like
        Object-frame displacement of each projection centre per unit of each unknown (m/unit).
    rotations : (K, n_frames, 3) array_like
        Object-frame rotation vector of each frame per unit of each unknown (rad/unit): the
        active rotation ``R -> Exp(w dp) R``.
    covariance : (K, K) array_like
        Covariance of the unknowns (units^2), symmetric positive semi-definite.
    sigma : float or (n_frames,) array_like, optional, keyword-only
        Image sigma (m, photo coordinates): adds the image part (as :func:`rigorous_covariance`).
    sensitivity_index : int, optional, keyword-only
        Also return the column ``G[:, :, sensitivity_index]`` (zeros without it).
    dtype : numpy dtype, keyword-only
        Of the outputs.

    Returns
    -------
    covariance : (N, 3, 3) ndarray
        m^2; NaN where xyz is not finite or the rays are parallel.
    sensitivity : (N, 3) ndarray
        m/unit.

    Convention: R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa); object-frame vectors;
    a rotation generator turns the camera (and its rays) actively about an object-frame axis
    through its projection centre.

    >>> cam = Camera(0.1)
    >>> poses = [Pose.from_opk([0, 0, 0], 0, 0, 0), Pose.from_opk([1000.0, 0, 0], 0, 0, 0)]
    >>> xy = np.array([[[0.0, 0.0]], [[-0.01, 0.0]]])
    >>> t = np.array([[[0, 0, 0], [1.0, 0, 0]]])  # frame 2 moved along the base
    >>> cov, s = pose_covariance(xy, poses, cam, intersect(xy, poses, cam).xyz, t, np.zeros((1, 2, 3)),
    ...                          [[1.0]], sensitivity_index=0)
    >>> (np.round(s[0], 6) + 0.0).tolist()  # a longer base: the point scales with it (Z = -B f / px)
    [0.0, 0.0, -10.0]
    """
    camera = _check_camera(camera)
    xy = _check_xy(xy)
    poses = _check_poses(poses, xy.shape[0])
    n = len(poses)
    P = np.asarray(xyz, dtype=float)
    if P.shape != (xy.shape[1], 3):
        raise InputError(f"xyz has shape {P.shape}: expected ({xy.shape[1]}, 3), one point per column of xy")
    gt = np.ascontiguousarray(np.asarray(translations, dtype=float))
    gw = np.ascontiguousarray(np.asarray(rotations, dtype=float))
    if gt.ndim != 3 or gt.shape[1:] != (n, 3) or gw.shape != gt.shape or gt.shape[0] < 1:
        raise InputError(f"translations {gt.shape} / rotations {gw.shape}: expected (K, {n}, 3) each, K >= 1 unknowns")
    K = gt.shape[0]
    C = np.ascontiguousarray(np.asarray(covariance, dtype=float))
    if C.shape != (K, K) or not np.all(np.isfinite(C)):
        raise InputError(f"covariance has shape {C.shape}: expected a finite ({K}, {K}) matrix, one row per unknown")
    col = -1 if sensitivity_index is None else int(sensitivity_index)
    if not -1 <= col < K:
        raise InputError(f"sensitivity_index = {sensitivity_index!r}: give 0-{K - 1}")
    sig = _check_sigma(sigma, n) if sigma is not None else np.zeros(n)
    lam, V = np.linalg.eigh(0.5 * (C + C.T))
    if lam.min() < -1e-9 * max(lam.max(), 0.0):
        raise InputError(f"covariance has a negative eigenvalue {lam.min():.3g}: it must be positive semi-definite")
    L = np.ascontiguousarray((V * np.sqrt(np.clip(lam, 0.0, None)))[:, lam > 0])  # C = L L^T
    active = np.ascontiguousarray(np.any(gt != 0, axis=2) | np.any(gw != 0, axis=2))  # (K, n_frames)
    origin = poses[0].position
    R = np.ascontiguousarray(np.stack([p.rotation for p in poses]))
    S = np.ascontiguousarray(np.stack([p.position - origin for p in poses]))
    obs = _undistorted(xy, camera)
    N = xy.shape[1]
    cov = np.empty((N, 3, 3), dtype=dtype)
    sens = np.empty((N, 3), dtype=dtype)
    with _KERNEL_LOCK, numba.parallel_chunksize(1):
        _pose_cov_kernel(obs, *_cam(camera), R, S, np.ascontiguousarray(P - origin),
                         np.ascontiguousarray(np.asarray(sig, float) ** 2), gt, gw, active, L, col, cov, sens)
    return cov, sens


def paper_points(xy, poses, camera: Camera) -> np.ndarray:
    """The paper's model (eqs. 9, 10, 13, 14) in the conventional frame of S1, back in object coordinates.

    ``xy`` (2, N, 2) photo coordinates (m) of the pair ``poses``; returns (N, 3) m, NaN where
    the model does not apply. Convention: the conventional frame of S1 = camera 1's axes with
    origin S1 (``R1.T (X - S1)``), as :func:`intersect` with ``model="paper"`` expects.
    """
    from monostereo.geometry.rows import rows_dot

    p1, p2 = poses
    R1 = p1.rotation
    conv = [Pose(np.zeros(3), np.eye(3)), Pose(R1.T @ (p2.position - p1.position), R1.T @ p2.rotation)]
    res = intersect(xy, conv, camera, model="paper")
    return p1.position + rows_dot(res.xyz, R1.T)
