"""Is the axis fixed? The two halves of the sequence; and the adjustment of a steady precession.

Convention: :mod:`monostereo.spin.motion`; a precessing body ``X_lab = C + B(t - t_0) (X_b - C)``
with ``B(t) = R_p(Omega t) R_k0(omega t)``
(:func:`~monostereo.geometry.rotating_body.precessing_body_rotation`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from monostereo.errors import ConvergenceError, DataError, InputError
from monostereo.geometry.angles import angle_between
from monostereo.geometry.camera import Camera
from monostereo.geometry.lsq import fit_points_and_globals
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotating_body import SpinAxis
from monostereo.geometry.rotation import rotation_from_axis_angle
from monostereo.spin.adjust import SpinAdjustment, _Model, _sigmas_of_globals, adjust_spin
from monostereo.spin.motion import SpinMotion, _check_camera_pose, _check_xy, _perp_basis

__all__ = ["fixed_axis_check", "PrecessionAdjustment", "adjust_precession"]


def fixed_axis_check(xy, camera: Camera, camera_pose: Pose, adjustment: SpinAdjustment, *,
                     max_sigmas: float = 4.0, _halves: bool = False) -> dict | None:
    """Is the axis the same in the first and the second half of the sequence?

    The spin is adjusted again on frames ``0..m`` and ``m..n-1`` (``m = n // 2``, the
    observations the full adjustment kept, the rate model when it has times), starting from
    the full solution. A body whose axis precesses, or that nutates, shows two axes further
    apart than their sigmas allow: ``consistent`` is False when the angle between them, or
    the difference of the two rates, exceeds ``max_sigmas`` combined sigmas.

    Returns None with fewer than 6 frames (two halves of 3). Angles in degrees, rates deg/s.

    Convention: module docstring; the axes are lab directions.
    """
    xy = _check_xy(xy)
    n = xy.shape[0]
    if n < 6:
        return None
    m0 = adjustment.motion
    model = adjustment.model
    obs = np.where(adjustment.inlier[..., None], xy, np.nan)
    halves = []
    for frames in (np.arange(0, n // 2 + 1), np.arange(n // 2, n)):
        sub = obs[frames]
        keep = np.sum(np.all(np.isfinite(sub), axis=2), axis=0) >= 2
        t = None if m0.times is None else m0.times[frames]
        a = m0.angles[frames] - m0.angles[frames[0]]
        # the body frame of the half is the lab frame at its first frame: the same axis line
        start = SpinMotion(m0.axis, a, m0.spin_rate, t, m0.L, m0.scale_known)
        try:
            adj = adjust_spin(sub[:, keep], camera, camera_pose, start, model=model if t is not None else "angles",
                              max_nfev=100)
        except (DataError, ConvergenceError):
            return None
        halves.append(adj)
    (h1, h2) = halves
    k1, k2 = h1.motion.axis.direction, h2.motion.axis.direction
    if _halves:  # for adjust_precession's start: the two axes and the time between the halves' middles
        mid = [float(np.mean(m0.times[f])) if m0.times is not None else float(np.mean(f))
               for f in (np.arange(0, n // 2 + 1), np.arange(n // 2, n))]
        return k1, k2, mid[1] - mid[0]
    drift = angle_between(k1, k2)
    s_axis = None if h1.sigma_axis_rad is None or h2.sigma_axis_rad is None else math.hypot(h1.sigma_axis_rad,
                                                                                             h2.sigma_axis_rad)
    r1, r2 = h1.motion.spin_rate, h2.motion.spin_rate
    s_rate = None if h1.sigma_rate is None or h2.sigma_rate is None else math.hypot(h1.sigma_rate, h2.sigma_rate)
    axis_ok = s_axis is None or drift <= max_sigmas * s_axis
    rate_ok = s_rate is None or r1 is None or r2 is None or abs(r2 - r1) <= max_sigmas * s_rate
    return {
        "frames": [[0, n // 2], [n // 2, n - 1]],
        "axis_drift_deg": math.degrees(drift),
        "axis_drift_sigma_deg": None if s_axis is None else math.degrees(s_axis),
        "rate_halves_deg_s": [None if r is None else math.degrees(r) for r in (r1, r2)],
        "rate_difference_sigma_deg_s": None if s_rate is None else math.degrees(s_rate),
        "rms_px_halves": [h1.rms_px, h2.rms_px],
        "max_sigmas": max_sigmas,
        "consistent": bool(axis_ok and rate_ok),
    }


# --------------------------------------------------------------------------- steady precession
@dataclass
class PrecessionAdjustment:
    """The result of :func:`adjust_precession`: ``B(t) = R_p(Omega t) R_k0(omega t)`` about
    the fixed point ``spin_axis.point`` (the body frame is the lab frame at t = t_0).

    Attributes
    ----------
    spin_axis : SpinAxis
        k0 (lab direction at t_0) through the fixed point C of the motion (m).
    spin_rate, precession_rate : float
        omega and Omega (rad/s).
    precession_axis : (3,) ndarray
        p (unit, lab frame).
    sigma_spin_rate, sigma_precession_rate : float or None
        1-sigma (rad/s), as :attr:`SpinAdjustment.sigma_rate` (the larger of least squares'
        and the sandwich clustered by point and neighbours).
    sigma_spin_axis_rad, sigma_precession_axis_rad : float or None
        1-sigma of the directions (rad, the larger of the two tilts).
    xyz : (N, 3) ndarray
        Body points (body frame, m); NaN where not used.
    rms_px : float
        RMS reprojection error of the observations (pixels, as :attr:`SpinAdjustment.rms_px`).
    n_iterations : int
        Levenberg-Marquardt iterations.
    times : (n,) ndarray
        Frame times (s).

    Convention: lab frame; ``X_lab = C + B(t - t_0) (X_b - C)``
    (:func:`~monostereo.geometry.rotating_body.precessing_body_rotation`).
    """

    spin_axis: SpinAxis
    spin_rate: float
    precession_axis: np.ndarray
    precession_rate: float
    sigma_spin_rate: float | None
    sigma_precession_rate: float | None
    sigma_spin_axis_rad: float | None
    sigma_precession_axis_rad: float | None
    xyz: np.ndarray
    rms_px: float
    n_iterations: int
    times: np.ndarray

    def body_rotations(self) -> np.ndarray:
        """B of every frame (n, 3, 3), lab from body."""
        from monostereo.geometry.rotating_body import precessing_body_rotation

        return precessing_body_rotation(self.spin_axis.direction, self.spin_rate, self.precession_axis,
                                        self.precession_rate, self.times - self.times[0])

    def poses(self, camera_pose: Pose) -> list[Pose]:
        """The equivalent poses of the frames in the body frame."""
        from monostereo.geometry.rotating_body import equivalent_pose_from_body_rotation

        return [equivalent_pose_from_body_rotation(camera_pose, b, self.spin_axis.point) for b in self.body_rotations()]

    def summary(self) -> dict:
        """Plain numbers for JSON (degrees at the edge)."""
        deg = (lambda v: None if v is None else math.degrees(v))
        return {"spin_axis_point_m": self.spin_axis.point.tolist(), "spin_axis_direction": self.spin_axis.direction.tolist(),
                "spin_rate_deg_s": math.degrees(self.spin_rate), "spin_rate_sigma_deg_s": deg(self.sigma_spin_rate),
                "precession_axis": self.precession_axis.tolist(),
                "precession_axis_sigma_deg": deg(self.sigma_precession_axis_rad),
                "precession_rate_deg_s": math.degrees(self.precession_rate),
                "precession_rate_sigma_deg_s": deg(self.sigma_precession_rate), "rms_px": self.rms_px}


def adjust_precession(xy, camera: Camera, camera_pose: Pose, adjustment: SpinAdjustment, *,
                      precession_axis=None, precession_rate: float | None = None, neighbour_px: float = 20.0,
                      max_nfev: int = 200) -> PrecessionAdjustment:
    """Bundle adjustment of a steadily precessing spin from a fixed-axis adjustment.

    Parameters (8 global): the spin axis k0 (2 tilts), the azimuth of the axis line about
    the camera (1, gauge ``|O - S0| = L`` as :func:`adjust_spin`), the fixed point's offset
    along it (1, m), omega (1), the precession axis p (2 tilts) and Omega (1); and the body
    points. The observations are those ``adjustment`` kept (``inlier``), linear loss.

    Parameters
    ----------
    xy : (n_frames, N, 2) array_like
        Track photo coordinates (m), as given to :func:`adjust_spin`.
    camera, camera_pose
        As :func:`adjust_spin`.
    adjustment : SpinAdjustment
        A fixed-axis adjustment with times (its axis, rate and points are the start).
    precession_axis : (3,) array_like, optional
        Start of p (lab frame). Default: ``(cos b) k + (sin b) k1 x k2 / |k1 x k2|`` with
        b = 45 deg and k1, k2 the axes of the two halves (:func:`fixed_axis_check`): the
        spin axis cones about p, so it moves normal to the plane of p and k.
    precession_rate : float, optional
        Start of Omega (rad/s). Default: the halves' axis drift per unit time / sin(b).
    neighbour_px, max_nfev
        As :func:`adjust_spin`.

    Raises
    ------
    InputError
        Without times, or a start axis of zero length.
    ConvergenceError
        When the solver fails.

    Notes
    -----
    A short arc of the cone (Omega times the sequence's length, a few degrees) determines p
    and Omega only weakly: read their sigmas.

    Convention: module docstring; :class:`PrecessionAdjustment`.
    """
    xy = _check_xy(xy)
    _check_camera_pose(camera, camera_pose)
    m0 = adjustment.motion
    if m0.times is None or m0.spin_rate is None:
        raise InputError("adjust_precession needs frame times (an adjustment with times)")
    n, N, _ = xy.shape
    t = m0.times - m0.times[0]
    k_start = m0.axis.direction
    if precession_axis is None or precession_rate is None:
        chk = fixed_axis_check(xy, camera, camera_pose, adjustment, max_sigmas=math.inf, _halves=True)
        if chk is None:
            raise DataError("adjust_precession needs >= 6 frames (two halves of 3) to start without precession_axis and "
                            "precession_rate")
        k1, k2, dt = chk
        c = np.cross(k1, k2)
        b = math.radians(45.0)
        if precession_axis is None:
            perp = c / np.linalg.norm(c) if np.linalg.norm(c) > 1e-12 else _perp_basis(k_start)[0]
            precession_axis = math.cos(b) * k_start + math.sin(b) * perp
        if precession_rate is None:
            precession_rate = math.asin(min(1.0, float(np.linalg.norm(c)))) / dt / math.sin(b)
    p0 = np.asarray(precession_axis, dtype=float)
    if p0.shape != (3,) or not np.all(np.isfinite(p0)) or np.linalg.norm(p0) == 0:
        raise InputError(f"precession_axis = {p0.tolist()}: expected a finite non-zero 3-vector (lab frame)")
    p0 = p0 / np.linalg.norm(p0)
    q1, q2 = _perp_basis(p0)
    mdl = _Model(m0, camera_pose, camera, "rate")
    S0, R0 = mdl.S0, mdl.R0
    inl = adjustment.inlier & np.all(np.isfinite(adjustment.xyz), axis=1)[None, :]
    pts = np.flatnonzero(inl.any(axis=0))
    fr, pt = np.nonzero(inl[:, pts])
    obs_xy = xy[fr, pts[pt]]

    def unpack(g):
        mo = mdl.motion(np.array([g[0], g[1], g[2], g[4]]))
        k = mo.axis.direction
        C = mo.axis.point + g[3] * k
        p = p0 + g[5] * q1 + g[6] * q2
        return k, C, float(g[4]), p / np.linalg.norm(p), float(g[7])

    def raw(g, X):
        k, C, w, p, W = unpack(g)
        out = np.empty((len(fr), 2))
        for i in range(n):
            sel = fr == i
            if not np.any(sel):
                continue
            B = rotation_from_axis_angle(p, W * t[i]) @ rotation_from_axis_angle(k, w * t[i])
            S = C + B.T @ (S0 - C)
            out[sel] = camera.photo_from_camera((X[pt[sel]] - S) @ (B.T @ R0)) - obs_xy[sel]
        return out / mdl.pitch

    g0 = np.array([0.0, 0.0, 0.0, 0.0, m0.spin_rate, 0.0, 0.0, float(precession_rate)])
    steps = 1e-6 * np.array([1.0, 1.0, 1.0, mdl.L, max(abs(m0.spin_rate), 1e-3), 1.0, 1.0,
                             max(abs(float(precession_rate)), 1e-3)])
    X0 = adjustment.xyz[pts]
    point_step = 1e-6 * float(np.median(np.linalg.norm(X0 - S0, axis=1)))
    try:
        res = fit_points_and_globals(raw, g0, X0, pt, global_steps=steps, point_step=point_step,
                                     max_iterations=max_nfev)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise ConvergenceError(f"the precession bundle adjustment failed ({exc}): check the start values") from exc
    if not (np.all(np.isfinite(res.g)) and np.all(np.isfinite(res.X))):
        raise ConvergenceError("the precession bundle adjustment diverged: give precession_axis and precession_rate")
    k, C, w, p, W = unpack(res.g)
    cov = _sigmas_of_globals(res, pt, len(pts), fr, obs_xy / mdl.pitch, neighbour_px)
    sd = None if cov is None else np.sqrt(np.abs(np.diag(cov)))
    X = np.full((N, 3), np.nan)
    X[pts] = res.X
    return PrecessionAdjustment(
        SpinAxis(C, k), w, p, W,
        None if sd is None else float(sd[4]), None if sd is None else float(sd[7]),
        None if sd is None else float(max(sd[0], sd[1])),
        None if sd is None else float(max(sd[5], sd[6]) / np.linalg.norm(p0 + res.g[5] * q1 + res.g[6] * q2)),
        X, float(math.sqrt(np.mean(res.r**2) * 2)), int(res.iterations), m0.times.copy())
