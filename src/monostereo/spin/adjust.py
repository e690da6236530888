"""The bundle adjustment of a spin about a fixed axis: axis, azimuth, rate (or angles) and body points.

:func:`adjust_spin` minimises the reprojection error (pixels) through the equivalent poses
:func:`~monostereo.geometry.rotating_body.equivalent_pose` over the axis direction (2), the
azimuth of O about it (1), the rate (1) or the angles (n - 1) and the body points (3 N).
Gauge: ``a_0 = 0``, O is the foot of the perpendicular from S0 to the axis, ``|O - S0| = L``.
The numerics (Levenberg-Marquardt on the Schur complement over the points, the robust loss,
the covariances) are the project's one bundle solver, :mod:`monostereo.geometry.lsq`.

Convention: :mod:`monostereo.spin.motion` (lab frame, body frame = lab frame at frame 0).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from monostereo.errors import ConvergenceError, DataError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.intersection import intersect
from monostereo.geometry.lsq import (LOSSES, clustered_covariance, fit_points_and_globals, reduced_covariance,
                                     robust_sigma_2d)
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
        Levenberg-Marquardt iterations of the final solve.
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
        self._poses_key, self._poses = None, None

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

    def frame_poses(self, g) -> tuple[np.ndarray, np.ndarray]:
        """The equivalent poses of the frames for the globals ``g``: R (n, 3, 3), S (n, 3)
        (the last ones are kept: moving only the points does not recompute them)."""
        key = np.asarray(g, float).tobytes()
        if self._poses_key != key:
            m = self.motion(g)
            R = np.empty((self.n, 3, 3))
            S = np.empty((self.n, 3))
            for i in range(self.n):
                Rm = m.axis.rotation(-float(m.angles[i]))
                R[i] = Rm @ self.R0
                S[i] = m.axis.point + Rm @ (self.S0 - m.axis.point)
            self._poses_key, self._poses = key, (R, S)
        return self._poses

    def residuals(self, g, X, obs_frame, obs_point, obs_xy) -> np.ndarray:
        """Reprojection errors (M, 2) in pixels of the observations (frame, point, photo xy)."""
        R, S = self.frame_poses(g)
        p = np.einsum("mi,mij->mj", X[obs_point] - S[obs_frame], R[obs_frame])
        return (self.camera.photo_from_camera(p) - obs_xy) / self.pitch

    def global_steps(self) -> np.ndarray:
        """Central-difference steps: 1e-6 rad for the tilts, the azimuth and the angles, 1e-6 of the rate."""
        h = np.full(self.n_global, 1e-6)
        if self.model == "rate":
            h[3] = 1e-6 * max(abs(float(self.g0[3])), 1e-3)
        return h


def _sigmas_of_globals(fit, obs_point: np.ndarray, n_points: int, obs_frame: np.ndarray, obs_px: np.ndarray,
                       neighbour_px: float) -> np.ndarray | None:
    """The covariance of the global unknowns (least squares' scaled by the residual variance, its
    diagonal raised to the sandwich's where that is larger; :mod:`monostereo.geometry.lsq`)."""
    n_global = fit.g.size
    dof = max(fit.r.size - n_global - 3 * n_points, 1)
    variance = float((fit.r**2).sum() / dof)
    cov = reduced_covariance(fit.J_global, fit.J_point, obs_point, n_points, variance)
    if cov is None:
        return None
    # the errors of one point's measurements are correlated (one template, one piece of
    # surface): the covariance robust to that (clustered by point) when it is larger
    # ... and across neighbouring points of one frame (their patches overlap and see the
    # same shading): a spatial kernel over the points within neighbour_px of each other
    cl = clustered_covariance(fit.J_global, fit.J_point, fit.r, obs_point, n_points, obs_frame, obs_px, neighbour_px)
    if cl is not None:
        cov = np.where(np.eye(n_global, dtype=bool), np.maximum(np.diag(cov), np.diag(cl)), cov)
    return cov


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
    loss : {"soft_l1", "huber", "linear"}
        The loss of each residual divided by ``f_scale_px`` (as ``scipy.optimize.least_squares``
        names them; :func:`monostereo.geometry.lsq.fit_points_and_globals`).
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
        At most this many Levenberg-Marquardt iterations per solve.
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
    if loss not in LOSSES:
        raise InputError(f"loss = {loss!r}: expected one of {', '.join(LOSSES)}")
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

    point_step = 1e-6 * float(np.median(np.linalg.norm(xyz0[usable] - camera_pose.position, axis=1)))

    def solve(inl, g, X_all, loss=loss):
        pts = np.flatnonzero(inl.any(axis=0))
        remap = -np.ones(N, dtype=int)
        remap[pts] = np.arange(len(pts))
        fr, pt = np.nonzero(inl)
        obs_xy = xy[fr, pt]
        obs_point = remap[pt]
        try:
            fit = fit_points_and_globals(lambda gg, XX: mdl.residuals(gg, XX, fr, obs_point, obs_xy), g,
                                         X_all[pts], obs_point, global_steps=mdl.global_steps(), point_step=point_step,
                                         loss=loss, f_scale=f_scale_px, max_iterations=max_nfev)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise ConvergenceError(f"the spin bundle adjustment failed ({exc}): check the tracks and the start values") from exc
        if not (np.all(np.isfinite(fit.g)) and np.all(np.isfinite(fit.X))):
            raise ConvergenceError("the spin bundle adjustment diverged (non-finite parameters): give better start values")
        full = np.full((N, 3), np.nan)
        full[pts] = fit.X
        return fit, fr, pt, full, pts

    res, fr, pt, X, pts = solve(inlier, mdl.g0, np.where(np.isfinite(xyz0), xyz0, 0.0))
    if progress is not None:
        progress(f"first solve: {res.iterations} iterations, cost {res.cost:.4g}")
    for rnd in range(4):
        r = res.r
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
        res, fr, pt, X, pts = solve(inlier, res.g, np.where(np.isfinite(X), X, 0.0))
        if progress is not None:
            progress(f"after dropping {int(bad.sum())} outliers (> {thr:.3g} px): {res.iterations} iterations, "
                     f"cost {res.cost:.4g}")
    if loss != "linear":
        # least squares on the kept observations: the covariance below is its own
        res, fr, pt, X, pts = solve(inlier, res.g, np.where(np.isfinite(X), X, 0.0), loss="linear")
    r = res.r
    e2 = (r**2).sum(axis=1)
    rms = float(math.sqrt(e2.mean()))
    per = np.array([math.sqrt(e2[fr == i].mean()) if np.any(fr == i) else math.nan for i in range(n)])
    cov = _sigmas_of_globals(res, np.searchsorted(pts, pt), len(pts), fr, xy[fr, pt] / mdl.pitch, neighbour_px)
    sig_axis = sig_rate = sig_angles = None
    if cov is not None:
        sig_axis = float(math.sqrt(max(cov[0, 0], cov[1, 1])))
        if model == "rate":
            sig_rate = float(math.sqrt(cov[3, 3]))
            sig_angles = sig_rate * np.abs(motion.times - motion.times[0])
        else:
            sig_angles = np.concatenate([[0.0], np.sqrt(np.diag(cov)[3:])])
    X[~inlier.any(axis=0)] = np.nan
    return SpinAdjustment(mdl.motion(res.g), X, inlier, rms, per, sig_axis, sig_rate, int(res.iterations),
                          model, sig_angles)
