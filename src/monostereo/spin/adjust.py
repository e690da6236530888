"""The bundle adjustment of a spin about a fixed axis: axis, azimuth, rate (or angles) and body points.

:func:`adjust_spin` minimises the reprojection error (pixels) through the equivalent poses
:func:`~monostereo.geometry.rotating_body.equivalent_pose` over the axis direction (2), the
azimuth of O about it (1), the rate (1) or the angles (n - 1) and the body points (3 N).
Gauge: ``a_0 = 0``, O is the foot of the perpendicular from S0 to the axis, ``|O - S0| = L``.

Convention: :mod:`monostereo.spin.motion` (lab frame, body frame = lab frame at frame 0).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.optimize
import scipy.sparse

from monostereo.errors import ConvergenceError, DataError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.intersection import intersect
from monostereo.geometry.lsq import robust_sigma_2d, schur_covariance
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotating_body import SpinAxis
from monostereo.spin.motion import SpinMotion, _check_camera_pose, _check_xy, _perp_basis

__all__ = ["SpinAdjustment", "adjust_spin"]


@dataclass
class SpinAdjustment:
    """The result of :func:`adjust_spin`.

    Attributes
    ----------
    motion : SpinMotion
        The adjusted spin.
    xyz : (N, 3) ndarray
        Body points (body frame, m); NaN for tracks rejected as outliers.
    inlier : (n_frames, N) bool ndarray
        Observations kept.
    rms_px : float
        RMS reprojection error of the kept observations (pixels).
    rms_px_per_frame : (n_frames,) ndarray
        The same per frame.
    sigma_axis_rad : float or None
        1-sigma of the axis direction (rad, the larger of the two), from the Schur
        complement of the normal matrix scaled by the residual variance, or from the
        sandwich covariance robust to errors correlated within a point's measurements and
        between neighbouring points of a frame (``neighbour_px``) when that is larger.
    sigma_rate : float or None
        1-sigma of the rate (rad/s) in the rate model.
    sigma_angles : (n_frames,) ndarray or None
        1-sigma of the body angles (rad; 0 for frame 0). Small turns seen through a narrow
        field of view trade the angle against the depth of the relief (the bas-relief
        ambiguity of structure from motion), so these can be much larger than the image
        noise suggests; more frames and a wider total turn shrink them.
    n_iterations : int
        Function evaluations of the final solve.
    model : str
        ``"rate"`` or ``"angles"``.
    """

    motion: SpinMotion
    xyz: np.ndarray
    inlier: np.ndarray
    rms_px: float
    rms_px_per_frame: np.ndarray
    sigma_axis_rad: float | None
    sigma_rate: float | None
    n_iterations: int
    model: str
    sigma_angles: np.ndarray | None = None


class _Model:
    """Parameter vector <-> spin, and the residuals (pixels)."""

    def __init__(self, motion: SpinMotion, camera_pose: Pose, camera: Camera, model: str):
        self.k0 = motion.axis.direction.copy()
        self.u1, self.u2 = _perp_basis(self.k0)
        self.S0 = camera_pose.position
        self.R0 = camera_pose.rotation
        self.camera = camera
        self.camera_pose = camera_pose
        self.L = motion.L
        self.ref = motion.axis.point - self.S0  # direction of O - S0 at the start
        self.ref /= np.linalg.norm(self.ref)
        self.model = model
        self.times = motion.times
        self.scale_known = motion.scale_known
        self.n = len(motion.angles)
        self.pitch = np.asarray(camera.pixel_pitch, dtype=float)
        if model == "rate":
            self.g0 = np.array([0.0, 0.0, 0.0, motion.spin_rate])
        else:
            self.g0 = np.concatenate([[0.0, 0.0, 0.0], motion.angles[1:]])
        self.n_global = len(self.g0)

    def motion(self, g: np.ndarray) -> SpinMotion:
        k = self.k0 + g[0] * self.u1 + g[1] * self.u2
        k /= np.linalg.norm(k)
        e1 = self.ref - (self.ref @ k) * k
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(k, e1)
        O = self.S0 + self.L * (math.cos(g[2]) * e1 + math.sin(g[2]) * e2)
        if self.model == "rate":
            angles = g[3] * (self.times - self.times[0])
            rate = float(g[3])
        else:
            angles = np.concatenate([[0.0], g[3:]])
            rate = None
            if self.times is not None:
                dt = self.times - self.times[0]
                rate = float(dt @ angles / (dt @ dt))
        return SpinMotion(SpinAxis(O, k), angles, rate, self.times, self.L, self.scale_known)

    def residuals(self, x, obs_frame, obs_point, obs_xy) -> np.ndarray:
        m = self.motion(x[: self.n_global])
        X = x[self.n_global:].reshape(-1, 3)
        out = np.empty((len(obs_frame), 2))
        for i in range(self.n):
            sel = obs_frame == i
            if not np.any(sel):
                continue
            Rm = m.axis.rotation(-float(m.angles[i]))
            R = Rm @ self.R0
            S = m.axis.point + Rm @ (self.S0 - m.axis.point)
            p = (X[obs_point[sel]] - S) @ R
            out[sel] = self.camera.photo_from_camera(p) - obs_xy[sel]
        return (out / self.pitch).ravel()


def _sparsity(n_global: int, n_points: int, obs_point: np.ndarray) -> scipy.sparse.csr_matrix:
    m = len(obs_point)
    rows = np.repeat(np.arange(2 * m), n_global + 3)
    pt_cols = n_global + 3 * np.repeat(obs_point, 2)[:, None] + np.arange(3)
    g_cols = np.broadcast_to(np.arange(n_global), (2 * m, n_global))
    cols = np.concatenate([g_cols, pt_cols], axis=1).ravel()
    return scipy.sparse.csr_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(2 * m, n_global + 3 * n_points))


def _global_covariance(J, n_global: int, n_points: int, variance: float) -> np.ndarray | None:
    """Covariance of the global parameters: the shared Schur complement over the points (None if singular)."""
    try:
        return schur_covariance(J, n_global, variance, skip_singular_points=True)
    except ConvergenceError:
        return None


def _clustered_covariance(J, fun, n_global: int, n_points: int, obs_point: np.ndarray,
                          obs_frame: np.ndarray | None = None,
                          obs_px: np.ndarray | None = None, neighbour_px: float = 0.0) -> np.ndarray | None:
    """Covariance of the global parameters robust to correlated errors: the sandwich
    ``S^-1 M S^-1 P / (P - 1)`` with the points profiled out (``s_a`` the score of
    observation a's reduced Jacobian, S their normal matrix) and

        M = sum_a sum_b K_ab s_a s_b^T,    K_ab = 1 for two observations of one point (any
        frames) and for two points of one frame less than ``neighbour_px`` apart,

    i.e. clustered by point and, with ``neighbour_px`` > 0, the spatial correlation between
    neighbouring points of a frame (Conley 1999, with the truncated kernel: the Bartlett
    kernel's down-weighting left the rate's sigma 10-20 % short on sequences with
    correlated errors; M need not be positive definite, so only the diagonal is used, never
    below that of least squares). ``obs_frame`` and
    ``obs_px`` (pixels, any origin) are the frame and image position of each observation
    (one per residual pair), ``obs_point`` its point (column block)."""
    J = scipy.sparse.csc_matrix(J)
    Jg = J[:, :n_global].toarray()
    Jp = J[:, n_global:].tocsc()
    S = np.zeros((n_global, n_global))
    red_all = np.zeros_like(Jg)
    for q in range(n_points):
        blk = Jp[:, 3 * q:3 * q + 3]
        rows = np.unique(blk.indices)
        if len(rows) == 0:
            continue
        Jx = blk[rows].toarray()
        G = Jg[rows]
        try:
            red = G - Jx @ np.linalg.solve(Jx.T @ Jx, Jx.T @ G)
        except np.linalg.LinAlgError:
            continue
        red_all[rows] = red
        S += red.T @ red
    if n_points < 10:
        return None
    s_obs = (red_all * fun[:, None]).reshape(-1, 2, n_global).sum(axis=1)  # (n_obs, n_global)
    s_pt = np.zeros((n_points, n_global))
    np.add.at(s_pt, obs_point, s_obs)
    M = s_pt.T @ s_pt
    if neighbour_px > 0 and obs_frame is not None and obs_px is not None:
        from scipy.spatial import cKDTree

        for f in np.unique(obs_frame):
            idx = np.flatnonzero(obs_frame == f)
            pairs = cKDTree(obs_px[idx]).query_pairs(neighbour_px, output_type="ndarray")
            if len(pairs) == 0:
                continue
            a, b = idx[pairs[:, 0]], idx[pairs[:, 1]]
            keep = obs_point[a] != obs_point[b]
            C = s_obs[a[keep]].T @ s_obs[b[keep]]
            M += C + C.T
    try:
        Si = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        return None
    return Si @ M @ Si * (n_points / (n_points - 1))


def adjust_spin(
    xy,
    camera: Camera,
    camera_pose: Pose,
    motion: SpinMotion,
    *,
    xyz0=None,
    model: str = "rate",
    loss: str = "soft_l1",
    f_scale_px: float = 1.0,
    outlier_px: float = 2.0,
    outlier_sigmas: float = 4.0,
    max_nfev: int = 400,
    neighbour_px: float = 20.0,
    progress: Callable[[str], None] | None = None,
) -> SpinAdjustment:
    """Bundle adjustment of the spin and the body points, minimising reprojection error (px).

    Parameters
    ----------
    xy : (n_frames, N, 2) array_like
        Track photo coordinates (m; NaN = not observed).
    camera : Camera
        Needs ``pixel_pitch`` (residuals are in pixels).
    camera_pose : Pose
        The fixed camera in the lab.
    motion : SpinMotion
        Start values (e.g. :func:`initial_motion`); its L and scale flag are kept.
    xyz0 : (N, 3) array_like, optional
        Start points (body frame, m); default: intersection with the start poses.
    model : {"rate", "angles"}
        ``rate``: ``a_i = spin_rate (t_i - t_0)`` (needs times; the shutter is regular);
        ``angles``: a free angle per frame (irregular shutter, or no times).
    loss : str
        ``scipy.optimize.least_squares`` loss (``"linear"``, ``"soft_l1"``, ``"huber"``, ...).
    f_scale_px : float
        Soft margin of the robust loss (pixels).
    outlier_px : float
        After a first solve, observations with a reprojection error above this (pixels)
        are dropped and the problem is solved again.
    outlier_sigmas : float
        ... and those above ``outlier_sigmas`` robust sigmas (sigma = median error / sqrt(ln 4),
        the median of a 2-D Gaussian error; errors divided by the square root of their
        point's redundancy ``(2m - 3) / 2m``), and whole points whose RMS error exceeds
        ``0.6 outlier_sigmas`` sigmas (a point measured consistently on the wrong texture);
        repeated (at most 4 times) until nothing more is dropped. The last solve has the
        linear loss, so the covariance is that of least squares on the kept observations,
        scaled by their residual variance.
    max_nfev : int
        Function evaluations per solve.
    neighbour_px : float
        The sigmas are the larger of least squares' and a sandwich robust to errors
        correlated within a point (all its frames) and between the points of a frame less
        than this far apart (pixels; 0: by point only). Re-measured tracks err together
        over about two patch widths (correlation 0.2 within 5 px, 0.1 at 5-10 px in the
        rendered demo); by point alone the rate's sigma came out ~10-20 % short over 30
        noise seeds (README, Figures).
    progress : callable(str), optional
        Told about each solve.

    Returns
    -------
    SpinAdjustment

    Raises
    ------
    DataError
        Fewer than 2 tracks observed in >= 2 frames.
    ConvergenceError
        When the solver fails.

    Convention: module docstring (gauge a_0 = 0, O the foot from S0, |O - S0| = L).
    """
    xy = _check_xy(xy)
    _check_camera_pose(camera, camera_pose)
    if camera.pixel_pitch is None:
        raise InputError("adjust_spin needs Camera(..., pixel_pitch=...): residuals are in pixels")
    if model not in ("rate", "angles"):
        raise InputError(f"model = {model!r}: expected 'rate' (regular shutter, needs times) or 'angles'")
    if not (np.isscalar(neighbour_px) and np.isfinite(neighbour_px) and neighbour_px >= 0):
        raise InputError(f"neighbour_px = {neighbour_px!r}: expected a distance >= 0 (pixels; 0 = clustered by point only)")
    if model == "rate" and (motion.times is None or motion.spin_rate is None):
        raise InputError("model = 'rate' needs frame times (give times, or use model='angles')")
    n, N, _ = xy.shape
    if len(motion.angles) != n:
        raise InputError(f"motion has {len(motion.angles)} angles for {n} frames")
    seen = np.all(np.isfinite(xy), axis=2)
    if xyz0 is None:
        xyz0 = intersect(xy, motion.poses(camera_pose), camera, model="rigorous").xyz
    xyz0 = np.asarray(xyz0, dtype=float)
    if xyz0.shape != (N, 3):
        raise InputError(f"xyz0 has shape {xyz0.shape}: expected ({N}, 3)")
    usable = (seen.sum(axis=0) >= 2) & np.all(np.isfinite(xyz0), axis=1)
    if usable.sum() < 2:
        raise DataError(f"only {int(usable.sum())} tracks are seen in >= 2 frames with a finite start point: need more tracks")
    mdl = _Model(motion, camera_pose, camera, model)
    inlier = seen & usable[None, :]

    def solve(inl, x_start, loss=loss):
        pts = np.flatnonzero(inl.any(axis=0))
        remap = -np.ones(N, dtype=int)
        remap[pts] = np.arange(len(pts))
        fr, pt = np.nonzero(inl)
        obs_xy = xy[fr, pt]
        obs_point = remap[pt]
        g = x_start[: mdl.n_global]
        X = x_start[mdl.n_global:].reshape(-1, 3)[pts]
        x0 = np.concatenate([g, X.ravel()])
        sp = _sparsity(mdl.n_global, len(pts), obs_point)
        try:
            res = scipy.optimize.least_squares(
                mdl.residuals, x0, jac_sparsity=sp, method="trf", loss=loss, f_scale=f_scale_px,
                x_scale="jac", max_nfev=max_nfev, args=(fr, obs_point, obs_xy), tr_solver="lsmr",
            )
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise ConvergenceError(f"the spin bundle adjustment failed ({exc}): check the tracks and the start values") from exc
        if not np.all(np.isfinite(res.x)):
            raise ConvergenceError("the spin bundle adjustment diverged (non-finite parameters): give better start values")
        full = np.full((N, 3), np.nan)
        full[pts] = res.x[mdl.n_global:].reshape(-1, 3)
        return res, fr, pt, full, pts

    x_start = np.concatenate([mdl.g0, np.where(np.isfinite(xyz0), xyz0, 0.0).ravel()])
    res, fr, pt, X, pts = solve(inlier, x_start)
    if progress is not None:
        progress(f"first solve: {res.nfev} evaluations, cost {res.cost:.4g}")
    for rnd in range(4):
        r = res.fun.reshape(-1, 2)
        # errors normalised by the redundancy of their point ((2m - 3) / 2m for m observations):
        # a point seen twice fits its 4 coordinates with 3 unknowns and shows little error
        m_obs = np.bincount(pt, minlength=N)[pt]
        e = np.hypot(r[:, 0], r[:, 1]) / np.sqrt(np.clip((2 * m_obs - 3) / (2 * m_obs), 0.1, 1.0))
        ref = e[m_obs >= 3] if np.any(m_obs >= 3) else e
        sigma = robust_sigma_2d(ref)
        thr = min(outlier_px, outlier_sigmas * sigma) if sigma > 0 else outlier_px
        bad = e > thr
        # whole points whose RMS error is large: measured on the wrong texture in every frame
        per_point = np.bincount(pt, weights=e**2, minlength=N) / np.maximum(np.bincount(pt, minlength=N), 1)
        bad_point = np.sqrt(per_point) > min(outlier_px, 0.6 * outlier_sigmas * sigma * math.sqrt(2.0))
        bad |= bad_point[pt]
        if not np.any(bad):
            break
        inlier = inlier.copy()
        inlier[fr[bad], pt[bad]] = False
        inlier &= (inlier.sum(axis=0) >= 2)[None, :]
        x_start = np.concatenate([res.x[: mdl.n_global], np.where(np.isfinite(X), X, 0.0).ravel()])
        res, fr, pt, X, pts = solve(inlier, x_start)
        if progress is not None:
            progress(f"after dropping {int(bad.sum())} outliers (> {thr:.3g} px): {res.nfev} evaluations, "
                     f"cost {res.cost:.4g}")
    if loss != "linear":
        # least squares on the kept observations: the covariance below is its own
        x_start = np.concatenate([res.x[: mdl.n_global], np.where(np.isfinite(X), X, 0.0).ravel()])
        res, fr, pt, X, pts = solve(inlier, x_start, loss="linear")
    r = res.fun.reshape(-1, 2)
    e2 = (r**2).sum(axis=1)
    rms = float(math.sqrt(e2.mean()))
    per = np.array([math.sqrt(e2[fr == i].mean()) if np.any(fr == i) else math.nan for i in range(n)])
    dof = max(res.fun.size - res.x.size, 1)
    variance = float((res.fun**2).sum() / dof)
    cov = _global_covariance(res.jac, mdl.n_global, len(pts), variance)
    if cov is not None:
        # the errors of one point's measurements are correlated (one template, one piece of
        # surface): the covariance robust to that (clustered by point) when it is larger
        # ... and across neighbouring points of one frame (their patches overlap and see the
        # same shading): a spatial kernel over the points within neighbour_px of each other
        cl = _clustered_covariance(res.jac, res.fun, mdl.n_global, len(pts), np.searchsorted(pts, pt), fr,
                                   xy[fr, pt] / mdl.pitch,
                                   neighbour_px)
        if cl is not None:
            cov = np.where(np.eye(len(cov), dtype=bool), np.maximum(np.diag(cov), np.diag(cl)), cov)
    sig_axis = sig_rate = sig_angles = None
    if cov is not None:
        sig_axis = float(math.sqrt(max(cov[0, 0], cov[1, 1])))
        if model == "rate":
            sig_rate = float(math.sqrt(cov[3, 3]))
            sig_angles = sig_rate * np.abs(motion.times - motion.times[0])
        else:
            sig_angles = np.concatenate([[0.0], np.sqrt(np.diag(cov)[3:])])
    X[~inlier.any(axis=0)] = np.nan
    return SpinAdjustment(mdl.motion(res.x[: mdl.n_global]), X, inlier, rms, per, sig_axis, sig_rate, int(res.nfev),
                          model, sig_angles)
