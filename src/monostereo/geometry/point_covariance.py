"""The covariance of intersected points: the image sigma's share and the poses' share (analytic).

For the ``rigorous`` point x = A^-1 b (A = sum P_i, P_i = I - d_i d_i^T, b = sum P_i S_i; see
:mod:`monostereo.geometry.intersection`) a change dd_i of the unit ray i and t_i of the projection
centre i move the point, to first order, by dx = A^-1 sum_i [P_i t_i - dd_i (d_i . r_i) -
d_i (dd_i . r_i)], r_i = S_i - x. :func:`rigorous_covariance` propagates the image sigma (and
optionally one frame's rotation sigma) this way; :func:`pose_covariance` the covariance of K pose
unknowns (a refinement's). Both run one parallel numba pass over the points (memory O(N)).

Convention:
    Poses are :class:`~monostereo.geometry.pose.Pose` (S in object coordinates,
    ``R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa)``); rotation generators turn a camera
    actively about an object-frame axis through its projection centre. Covariances in m^2,
    object frame.
"""

from __future__ import annotations

import numba
import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.checks import check_camera, check_image_sigma, check_photo_xy, check_poses
from monostereo.geometry.ray_kernels import (
    CHUNK,
    KERNEL_LOCK,
    add_outer,
    camera_constants,
    cross,
    neg_solve,
    no_point,
    n_chunks,
    photo_ray_change,
    point_system,
    ray_lever,
    ray_rhs,
    ray_scratch,
    stacked_poses,
    store_sym,
    undistorted,
)

__all__ = ["rigorous_covariance", "pose_covariance", "propagate_rigorous"]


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
    for ch in numba.prange(n_chunks(N)):
        d, im, seen = ray_scratch(n)
        for k in range(ch * CHUNK, min(N, (ch + 1) * CHUNK)):
            ok, px, py, pz, c00, c01, c02, c11, c12, c22, idet = point_system(obs, xyz, k, x0, y0, ifx, ify,
                                                                                R, d, im, seen)
            if not ok:
                no_point(cov, sens, k)
                continue
            s00 = s01 = s02 = s11 = s12 = s22 = 0.0
            t0 = t1 = t2 = 0.0
            for i in range(n):
                if not seen[i]:
                    continue
                dx, dy, dz, rx, ry, rz, dr = ray_lever(d, S, i, px, py, pz)
                for c in range(3):
                    if c < 2:
                        ex, ey, ez = photo_ray_change(R, i, c, im[i] * (ifx if c == 0 else ify), dx, dy, dz)
                    else:
                        if i != rot_frame:
                            continue
                        ex, ey, ez = cross(ax, ay, az, dx, dy, dz)
                    h0, h1, h2 = ray_rhs(ex, ey, ez, dx, dy, dz, rx, ry, rz, dr)
                    g0, g1, g2 = neg_solve(c00, c01, c02, c11, c12, c22, idet, h0, h1, h2)
                    if c < 2:
                        w = sig2[i]
                    else:
                        t0 = g0
                        t1 = g1
                        t2 = g2
                        w = rot_var
                    s00, s01, s02, s11, s12, s22 = add_outer(s00, s01, s02, s11, s12, s22, w, g0, g1, g2)
            sens[k, 0] = t0
            sens[k, 1] = t1
            sens[k, 2] = t2
            store_sym(cov, k, s00, s01, s02, s11, s12, s22)


def _points(xyz, n: int) -> np.ndarray:
    """The (n, 3) points (m) as floats, one per column of xy (NaN = no point)."""
    P = np.asarray(xyz, dtype=float)
    if P.shape != (n, 3):
        raise InputError(f"xyz has shape {P.shape}: expected ({n}, 3), one point per column of xy")
    return P


def propagate_rigorous(obs, R, S, camera, sigma, xyz_rel, rot_frame=-1, rot_axis=None, rot_sigma=0.0,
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
    with KERNEL_LOCK, numba.parallel_chunksize(1):
        _rigorous_cov_kernel(obs, *camera_constants(camera), R, S, sig2, np.ascontiguousarray(xyz_rel, dtype=float),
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

    >>> from monostereo.geometry.intersection import intersect
    >>> from monostereo.geometry.pose import Pose
    >>> cam = Camera(0.1)
    >>> poses = [Pose.from_opk([0, 0, 0], 0, 0, 0), Pose.from_opk([1000.0, 0, 0], 0, 0, 0)]
    >>> xy = np.array([[[0.0, 0.0]], [[-0.01, 0.0]]])
    >>> cov, _ = rigorous_covariance(xy, poses, cam, intersect(xy, poses, cam).xyz, 1e-6)
    >>> round(float(np.sqrt(cov[0, 2, 2])), 3)  # sigma_Z = sqrt(2) Z^2 sigma / (B f)
    1.414
    """
    camera = check_camera(camera)
    xy = check_photo_xy(xy)
    poses = check_poses(poses, xy.shape[0])
    sig = check_image_sigma(sigma, xy.shape[0])
    if sig is None:
        raise InputError("sigma = None: give the image-measurement sigma in metres")
    P = _points(xyz, xy.shape[1])
    if rotation_frame is not None:
        if not (isinstance(rotation_frame, (int, np.integer)) and 0 <= rotation_frame < len(poses)):
            raise InputError(f"rotation_frame = {rotation_frame!r}: give a frame index 0-{len(poses) - 1}")
        ax = np.asarray(rotation_axis, dtype=float)
        if ax.shape != (3,) or not abs(np.linalg.norm(ax) - 1.0) < 1e-9:
            raise InputError(f"rotation_axis = {rotation_axis!r}: give a unit 3-vector in the object frame")
    origin, R, S = stacked_poses(poses)
    obs = undistorted(xy, camera)
    return propagate_rigorous(obs, R, S, camera, sig, P - origin,
                                -1 if rotation_frame is None else int(rotation_frame), rotation_axis,
                                float(rotation_sigma), dtype)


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
    for ch in numba.prange(n_chunks(N)):
        d, im, seen = ray_scratch(n)
        h = np.empty((K, 3))
        for k in range(ch * CHUNK, min(N, (ch + 1) * CHUNK)):
            ok, px, py, pz, c00, c01, c02, c11, c12, c22, idet = point_system(obs, xyz, k, x0, y0, ifx, ify,
                                                                                R, d, im, seen)
            if not ok:
                no_point(cov, sens, k)
                continue
            s00 = s01 = s02 = s11 = s12 = s22 = 0.0
            for j in range(K):
                h[j, 0] = 0.0
                h[j, 1] = 0.0
                h[j, 2] = 0.0
            for i in range(n):
                if not seen[i]:
                    continue
                dx, dy, dz, rx, ry, rz, dr = ray_lever(d, S, i, px, py, pz)
                # image part (as _rigorous_cov_kernel)
                w = sig2[i]
                for c in range(2):
                    ex, ey, ez = photo_ray_change(R, i, c, im[i] * (ifx if c == 0 else ify), dx, dy, dz)
                    e0, e1, e2 = ray_rhs(ex, ey, ez, dx, dy, dz, rx, ry, rz, dr)
                    s00, s01, s02, s11, s12, s22 = add_outer(s00, s01, s02, s11, s12, s22, w, e0, e1, e2)
                for j in range(K):
                    if not active[j, i]:
                        continue
                    ex, ey, ez = cross(gw[j, i, 0], gw[j, i, 1], gw[j, i, 2], dx, dy, dz)
                    e0, e1, e2 = ray_rhs(ex, ey, ez, dx, dy, dz, rx, ry, rz, dr)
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
                s00, s01, s02, s11, s12, s22 = add_outer(s00, s01, s02, s11, s12, s22, 1.0, v0, v1, v2)
            if col >= 0:
                sens[k, 0], sens[k, 1], sens[k, 2] = neg_solve(c00, c01, c02, c11, c12, c22, idet,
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
            store_sym(cov, k, (t00 * c00 + t01 * c01 + t02 * c02) * i2, (t00 * c01 + t01 * c11 + t02 * c12) * i2,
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

    >>> from monostereo.geometry.intersection import intersect
    >>> from monostereo.geometry.pose import Pose
    >>> cam = Camera(0.1)
    >>> poses = [Pose.from_opk([0, 0, 0], 0, 0, 0), Pose.from_opk([1000.0, 0, 0], 0, 0, 0)]
    >>> xy = np.array([[[0.0, 0.0]], [[-0.01, 0.0]]])
    >>> t = np.array([[[0, 0, 0], [1.0, 0, 0]]])  # frame 2 moved along the base
    >>> cov, s = pose_covariance(xy, poses, cam, intersect(xy, poses, cam).xyz, t, np.zeros((1, 2, 3)),
    ...                          [[1.0]], sensitivity_index=0)
    >>> (np.round(s[0], 6) + 0.0).tolist()  # a longer base: the point scales with it (Z = -B f / px)
    [0.0, 0.0, -10.0]
    """
    camera = check_camera(camera)
    xy = check_photo_xy(xy)
    poses = check_poses(poses, xy.shape[0])
    n = len(poses)
    P = _points(xyz, xy.shape[1])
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
    sig = check_image_sigma(sigma, n) if sigma is not None else np.zeros(n)
    lam, V = np.linalg.eigh(0.5 * (C + C.T))
    if lam.min() < -1e-9 * max(lam.max(), 0.0):
        raise InputError(f"covariance has a negative eigenvalue {lam.min():.3g}: it must be positive semi-definite")
    L = np.ascontiguousarray((V * np.sqrt(np.clip(lam, 0.0, None)))[:, lam > 0])  # C = L L^T
    active = np.ascontiguousarray(np.any(gt != 0, axis=2) | np.any(gw != 0, axis=2))  # (K, n_frames)
    origin, R, S = stacked_poses(poses)
    obs = undistorted(xy, camera)
    N = xy.shape[1]
    cov = np.empty((N, 3, 3), dtype=dtype)
    sens = np.empty((N, 3), dtype=dtype)
    with KERNEL_LOCK, numba.parallel_chunksize(1):
        _pose_cov_kernel(obs, *camera_constants(camera), R, S, np.ascontiguousarray(P - origin),
                         np.ascontiguousarray(np.asarray(sig, float) ** 2), gt, gw, active, L, col, cov, sens)
    return cov, sens
