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

The kernels' building blocks (rays, normal matrix, closed-form 3x3 solve) are
:mod:`monostereo.geometry.ray_kernels`; the analytic covariance of the rigorous points and the
poses' share of it are :mod:`monostereo.geometry.point_covariance`; the projection Jacobians
:mod:`monostereo.geometry.jacobians`; the argument checks :mod:`monostereo.geometry.checks`.
"""


from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.checks import check_camera, check_image_sigma, check_photo_xy, check_poses
from monostereo.geometry.point_covariance import propagate_rigorous
from monostereo.geometry.pose import Pose
from monostereo.geometry.ray_kernels import (
    CHUNK,
    KERNEL_LOCK,
    SCHEDULE_CHUNK,
    SINGULAR_REL,
    add_projector,
    camera_coords,
    camera_constants,
    n_chunks,
    ray_scratch,
    solve_sym3,
    store_ray,
    stacked_poses,
    undistorted,
)

__all__ = [
    "paper_points",
    "FLAG_BEHIND",
    "FLAG_NEAR_PARALLEL",
    "FLAG_NOT_CONVERGED",
    "FLAG_TOO_FEW_RAYS",
    "FLAG_SINGULAR",
    "FLAG_OUTSIDE_HEIGHT_RANGE",
    "FLAG_NAMES",
    "MODELS",
    "DEFAULT_MIN_ANGLE_RAD",
    "Intersection",
    "intersect",
    "flag_names",
]

FLAG_BEHIND = 1  #: the point is behind at least one camera that observes it
FLAG_NEAR_PARALLEL = 2  #: intersection angle below ``min_angle_rad``
FLAG_NOT_CONVERGED = 4  #: optimal: Gauss-Newton did not converge
FLAG_TOO_FEW_RAYS = 8  #: fewer than 2 finite observations
FLAG_SINGULAR = 16  #: normal equations singular (rays (almost) exactly parallel)
#: the point's height is outside the terrain's bound (``options.height_range_m``) by more than
#: its own sigma allows: a false dense match (set by the pipeline, not by :func:`intersect`)
FLAG_OUTSIDE_HEIGHT_RANGE = 32

#: Flag bit -> name, in bit order.
FLAG_NAMES = {
    FLAG_BEHIND: "behind",
    FLAG_NEAR_PARALLEL: "near_parallel",
    FLAG_NOT_CONVERGED: "not_converged",
    FLAG_TOO_FEW_RAYS: "too_few_rays",
    FLAG_SINGULAR: "singular",
    FLAG_OUTSIDE_HEIGHT_RANGE: "outside_height_range",
}

MODELS = ("paper", "rigorous", "optimal")

#: Default ``min_angle_rad``: 0.1 degree (a 10 km base at 400 km gives 25 mrad).
DEFAULT_MIN_ANGLE_RAD = math.radians(0.1)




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
def _no_solution(k, flag, xyz, flags, miss, angle, rms):
    """Point k has no coordinates: flags[k] = flag, xyz and the diagnostics NaN."""
    flags[k] = flag
    xyz[k, 0] = xyz[k, 1] = xyz[k, 2] = np.nan
    miss[k] = angle[k] = rms[k] = np.nan


@numba.njit(cache=True, inline="always", error_model="numpy")
def _store_solved(k, ok, q0, q1, q2, xyz, flags):
    """Solved (ok): flags[k] = 0 and xyz[k] = q; else flags[k] = FLAG_SINGULAR (xyz untouched)."""
    if ok:
        flags[k] = 0
        xyz[k, 0] = q0
        xyz[k, 1] = q1
        xyz[k, 2] = q2
    else:
        flags[k] = 16


@numba.njit(parallel=True, cache=True, error_model="numpy")
def _rigorous_kernel(obs, x0, y0, fx, fy, R, S, min_angle, solve, xyz, flags, miss, angle, rms):  # pragma: no cover
    """solve=True: rigorous solution + diagnostics; solve=False: diagnostics of the given xyz."""
    n, N = obs.shape[0], obs.shape[1]
    ifx = 1.0 / fx
    ify = 1.0 / fy
    for c in numba.prange(n_chunks(N)):
        d, _, seen = ray_scratch(n)
        for k in range(c * CHUNK, min(N, (c + 1) * CHUNK)):
            a00 = a01 = a02 = a11 = a12 = a22 = 0.0
            b0 = b1 = b2 = 0.0
            m = 0
            for i in range(n):
                ok, uu, vv, dx, dy, dz = store_ray(obs, i, k, x0, y0, ifx, ify, R, d, seen)
                if not ok:
                    continue
                m += 1
                if solve:
                    # b += (I - d d^T) S_i, A += I - d d^T
                    sx = S[i, 0]
                    sy = S[i, 1]
                    sz = S[i, 2]
                    b0 += (1.0 - dx * dx) * sx + (-dx * dy) * sy + (-dx * dz) * sz
                    b1 += (-dx * dy) * sx + (1.0 - dy * dy) * sy + (-dy * dz) * sz
                    b2 += (-dx * dz) * sx + (-dy * dz) * sy + (1.0 - dz * dz) * sz
                    a00, a01, a02, a11, a12, a22 = add_projector(a00, a01, a02, a11, a12, a22, dx, dy, dz)
            if solve:
                if m < 2:
                    flags[k] = 8
                else:
                    ok, q0, q1, q2, det, c00, c01, c02, c11, c12, c22 = solve_sym3(
                        a00, a01, a02, a11, a12, a22, b0, b1, b2
                    )
                    _store_solved(k, ok, q0, q1, q2, xyz, flags)
            px = xyz[k, 0]
            py = xyz[k, 1]
            pz = xyz[k, 2]
            if (flags[k] & (8 | 16)) or not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
                _no_solution(k, flags[k], xyz, flags, miss, angle, rms)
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
                rx, ry, rz, cx, cy, cz = camera_coords(R, S, i, px, py, pz)
                t = rx * dx + ry * dy + rz * dz
                d2 = rx * rx + ry * ry + rz * rz - t * t
                dist2 += d2 if d2 > 0.0 else 0.0
                if not (cz < 0.0):
                    behind = True
                else:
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
    singular = 32.0 * SINGULAR_REL  # |a x c|^2 threshold, = det/trace^3 < SINGULAR_REL
    for k in numba.prange(N):
        u0 = (obs[0, k, 0] - x0) * ifx
        v0 = (obs[0, k, 1] - y0) * ify
        u1 = (obs[1, k, 0] - x0) * ifx
        v1 = (obs[1, k, 1] - y0) * ify
        if not (math.isfinite(u0) and math.isfinite(v0) and math.isfinite(u1) and math.isfinite(v1)):
            _no_solution(k, 8, xyz, flags, miss, angle, rms)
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
            _no_solution(k, 16, xyz, flags, miss, angle, rms)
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
                rx, ry, rz, cx, cy, cz = camera_coords(R, S, i, px, py, pz)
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
            ok, d0, d1, d2, det, c00, c01, c02, c11, c12, c22 = solve_sym3(a00, a01, a02, a11, a12, a22, g0, g1, g2)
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
# the solvers
# ----------------------------------------------------------------------------------------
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
    x0, y0, fx, fy = camera_constants(camera)
    u = (obs[..., 0] - x0) / fx
    v = (obs[..., 1] - y0) / fy
    a = float(opk2[1])
    ca, sa = math.cos(a), math.sin(a)
    u1, v1, u2, v2 = u[0], v[0], u[1], v[1]
    N = u1.shape[0]
    xyz = np.empty((N, 3))
    flags = np.empty(N, dtype=np.int64)
    with KERNEL_LOCK, numba.parallel_chunksize(SCHEDULE_CHUNK):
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
        ok, q0, q1, q2, det, c00, c01, c02, c11, c12, c22 = solve_sym3(
            2.0, 0.0, a1 + k2, 2.0, b1 + b2, a1 * a1 + k2 * k2 + b1 * b1 + b2 * b2,
            r9 + r13, r10 + r14, a1 * r9 + k2 * r13 + b1 * r10 + b2 * r14,
        )
        _store_solved(k, ok, q0, q1, q2, xyz, flags)
        if not ok:
            xyz[k, 0] = xyz[k, 1] = xyz[k, 2] = np.nan



def _solve(model, obs, R, S, poses, camera, w, max_iterations, tolerance, min_angle=0.0, diagnostics=False):
    """Solve; returns (xyz, flags, info or None, miss, angle, rms)."""
    # dynamic scheduling in chunks: a thread slowed by another process does not hold up the rest
    with KERNEL_LOCK, numba.parallel_chunksize(SCHEDULE_CHUNK):
        return _solve_unlocked(model, obs, R, S, poses, camera, w, max_iterations, tolerance, min_angle, diagnostics)


def _solve_unlocked(model, obs, R, S, poses, camera, w, max_iterations, tolerance, min_angle, diagnostics):
    N = obs.shape[1]
    cam = camera_constants(camera)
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
        ok = det > SINGULAR_REL * np.trace(Ag, axis1=1, axis2=2) ** 3
        inv = np.full(Ag.shape, np.nan)
        if np.any(ok):
            inv[ok] = np.linalg.inv(Ag[ok])
        out[good] = inv
    return out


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
    camera = check_camera(camera)
    xy = check_photo_xy(xy)
    poses = check_poses(poses, xy.shape[0])
    n = xy.shape[0]
    sig = check_image_sigma(sigma, n)
    if not (isinstance(min_angle_rad, (int, float, np.floating, np.integer)) and math.isfinite(min_angle_rad) and min_angle_rad >= 0):
        raise InputError(f"min_angle_rad = {min_angle_rad!r}: give a finite angle >= 0 in radians")
    if not (isinstance(max_iterations, (int, np.integer)) and max_iterations >= 1):
        raise InputError(f"max_iterations = {max_iterations!r}: give an integer >= 1")
    if not (isinstance(tolerance, (int, float, np.floating)) and math.isfinite(tolerance) and tolerance > 0):
        raise InputError(f"tolerance = {tolerance!r}: give a small positive number, e.g. 1e-12")

    origin, R, S = stacked_poses(poses)
    obs = undistorted(xy, camera)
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
            covariance = propagate_rigorous(obs, R, S, camera, sig, xyz)[0]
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
