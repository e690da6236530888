"""The spin and the body points from the tracks of one fixed camera: all the steps, then the intersection.

:func:`reconstruct_spin` runs :func:`~monostereo.spin.motion.pair_motions` and
:func:`~monostereo.spin.motion.initial_motion` (or takes a known or a previous spin),
:func:`~monostereo.spin.adjust.adjust_spin`, and intersects the tracks with the adjusted
equivalent poses (:func:`monostereo.geometry.intersection.intersect`, ``optimal``: points,
covariance and diagnostics). :func:`paper_base_effect` compares the chord base with the
paper's ``2 L tan(a/2)``.

Convention: :mod:`monostereo.spin.motion`; points in the body frame (= lab frame at frame 0).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from monostereo.errors import DataError, DegenerateGeometryError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.intersection import Intersection, intersect
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotating_body import SpinAxis, chord_base, paper_base
from monostereo.spin.adjust import SpinAdjustment, adjust_spin
from monostereo.spin.motion import (SpinMotion, _check_camera_pose, _check_L, _check_times, _check_xy, initial_motion,
                                    pair_motions)

__all__ = ["SpinSolution", "paper_base_effect", "reconstruct_spin"]


@dataclass
class SpinSolution:
    """Everything :func:`reconstruct_spin` found.

    Attributes
    ----------
    motion : SpinMotion
        The spin (lab frame).
    initial : SpinMotion or None
        The closed-form start from the essential matrices (None when the spin was given).
    pairs : list of PairMotion
        The essential-matrix pairs used.
    adjustment : SpinAdjustment or None
        The bundle adjustment (None when switched off).
    poses : list of Pose
        Equivalent poses in the body frame.
    intersection : Intersection
        Points (body frame, m) with covariance (m^2), miss distance, angle, flags.
    track_index : (M,) ndarray of int
        Which input track each intersected point is.
    paper_base : list of dict
        Per consecutive pair: the turn, the chord and the paper's base and their ratio.
    """

    motion: SpinMotion
    initial: SpinMotion | None
    pairs: list
    adjustment: SpinAdjustment | None
    poses: list
    intersection: Intersection
    track_index: np.ndarray
    paper_base: list = field(default_factory=list)

    def median_sigma_m(self) -> float | None:
        """The median length (m) of the 1-sigma vectors of the points without flags (None
        without a covariance)."""
        inter = self.intersection
        if inter.covariance is None:
            return None
        return float(np.median(np.linalg.norm(inter.sigma_xyz[inter.ok], axis=1)))


def paper_base_effect(motion: SpinMotion) -> list[dict]:
    """For each consecutive frame pair: the turn, the chord ``2 L sin(a/2)`` and the paper's
    ``2 L tan(a/2)`` (Gospodinov 2021, eq. 1) and their ratio ``sec(a/2)``, which is the
    factor by which a pair reconstruction scaled with the paper's base is too large.

    >>> from monostereo.geometry.rotating_body import SpinAxis
    >>> m = SpinMotion(SpinAxis([0, 0, -4.0], [0, 1, 0]), np.radians([0.0, 20.0]), None, None, 4.0, True)
    >>> round(paper_base_effect(m)[0]["scale_error"], 6)
    0.015427
    """
    out = []
    for i in range(len(motion.angles) - 1):
        a = abs(float(motion.angles[i + 1] - motion.angles[i]))
        if a <= 0 or a >= math.pi:
            continue
        c = float(chord_base(motion.L, a))
        p = float(paper_base(motion.L, a))
        out.append({"i": i, "j": i + 1, "turn_deg": math.degrees(a), "chord_base_m": c, "paper_base_m": p,
                    "ratio": p / c, "scale_error": p / c - 1.0})
    return out


# --------------------------------------------------------------------------- step 4
def reconstruct_spin(
    xy,
    camera: Camera,
    *,
    camera_pose: Pose | None = None,
    times=None,
    L: float | None = None,
    axis: SpinAxis | None = None,
    spin_rate: float | None = None,
    angles=None,
    adjust: bool = True,
    model: str | None = None,
    max_gap: int = 2,
    threshold_px: float = 1.0,
    sigma_px: float = 0.3,
    outlier_px: float = 2.0,
    min_angle_rad: float = math.radians(1.0),
    min_observations: int = 2,
    start: SpinMotion | None = None,
    max_nfev: int = 400,
    progress: Callable[[str], None] | None = None,
) -> SpinSolution:
    """The spin and the body points from tracks of one fixed camera.

    Parameters
    ----------
    xy : (n_frames, N, 2) array_like
        Track photo coordinates (m, distortion present; NaN = not observed), e.g.
        ``match_tracks(...).photo_xy(camera)``.
    camera : Camera
        Calibrated camera (needs ``pixel_pitch``).
    camera_pose : Pose, optional
        The fixed camera in the lab (default: at the origin, axes of the lab).
    times : (n_frames,) array_like, optional
        Frame times (s): the rate, and the regular-shutter model.
    L : float, optional
        Distance (m) from the camera centre to the spin axis: the scale. None -> relative
        units (L = 1); with a known ``axis`` L is taken from it.
    axis : SpinAxis, optional
        A known axis (lab frame). With ``spin_rate`` (and times) or ``angles`` the spin is
        known and the points are intersected directly (the paper's case); the bundle
        adjustment still refines it when ``adjust`` is true.
    spin_rate : float, optional
        Known rate (rad/s); needs ``times``.
    angles : (n_frames,) array_like, optional
        Known body angles since frame 0 (rad).
    adjust : bool
        Run :func:`adjust_spin`.
    model : {"rate", "angles"}, optional
        Bundle-adjustment model; default ``rate`` with times, else ``angles``.
    max_gap, threshold_px
        As :func:`pair_motions`.
    sigma_px : float
        Image-measurement sigma (pixels) for the point covariance.
    outlier_px : float
        As :func:`adjust_spin`.
    min_angle_rad : float
        Points with a smaller intersection angle are flagged near-parallel.
    min_observations : int
        Tracks seen (after outlier rejection) in fewer frames are not intersected. With 2
        frames a mismatch along the epipolar line cannot be detected; 3 removes most of
        the gross errors of SIFT tracks (docs/spin.md).
    start : SpinMotion, optional
        Start the bundle adjustment from this spin (e.g. a previous solution, with tracks
        re-measured by :func:`monostereo.spin.refine.refine_tracks`) instead of the closed
        form; its L and scale flag are kept. Not with ``axis``.
    max_nfev : int
        As :func:`adjust_spin` (a first pass before a re-measurement needs fewer).
    progress : callable(str), optional

    Returns
    -------
    SpinSolution

    Raises
    ------
    DataError, DegenerateGeometryError, ConvergenceError, InputError
        See the steps; a DegenerateGeometryError also when fewer than 10 % of the points
        intersect at ``min_angle_rad`` or more (the body turns too little between frames).

    Convention: module docstring; points in the body frame (= lab frame at frame 0).
    """
    xy = _check_xy(xy)
    if not (isinstance(min_observations, (int, np.integer)) and 2 <= min_observations <= xy.shape[0]):
        raise InputError(f"min_observations = {min_observations!r}: expected an integer in 2..{xy.shape[0]} (the frames)")
    if camera_pose is None:
        camera_pose = Pose(np.zeros(3), np.eye(3))
    _check_camera_pose(camera, camera_pose)
    n = xy.shape[0]
    t = _check_times(times, n)
    _check_L(L)
    say = progress or (lambda _msg: None)
    pairs: list = []
    initial = None
    if start is not None:
        if not isinstance(start, SpinMotion) or len(start.angles) != n:
            raise InputError(f"start must be a SpinMotion with {n} angles (one per frame), got {type(start).__name__}")
        if axis is not None or spin_rate is not None or angles is not None:
            raise InputError("start is a whole spin: give it without axis, spin_rate or angles")
        motion = start
    elif axis is not None:
        if not isinstance(axis, SpinAxis):
            raise InputError(f"axis is a {type(axis).__name__}: give a SpinAxis (lab frame)")
        if angles is not None:
            a = np.asarray(angles, dtype=float)
            if a.shape != (n,) or not np.all(np.isfinite(a)):
                raise InputError(f"angles have shape {a.shape}: expected {n} finite angles (rad)")
            a = a - a[0]
            rate = None if t is None else float((t - t[0]) @ a / ((t - t[0]) @ (t - t[0])))
        elif spin_rate is not None:
            if t is None:
                raise InputError("a known spin_rate needs the frame times (times=...)")
            rate = float(spin_rate)
            a = rate * (t - t[0])
        else:
            raise InputError("a known axis needs spin_rate (with times) or angles; or give neither to estimate the spin")
        k = axis.direction
        rel = camera_pose.position - axis.point
        O = axis.point + (rel @ k) * k
        L_axis = float(np.linalg.norm(camera_pose.position - O))
        if L_axis <= 0:
            raise DegenerateGeometryError("the camera centre is on the given axis (L = 0): there is no base")
        motion = SpinMotion(SpinAxis(O, k), a, rate, t, L_axis, True)
    else:
        if spin_rate is not None or angles is not None:
            raise InputError("spin_rate/angles without an axis: give the axis too, or give neither to estimate the spin")
        pairs = pair_motions(xy, camera, max_gap=max_gap, threshold_px=threshold_px)
        say(f"{len(pairs)} essential matrices")
        initial = motion = initial_motion(pairs, n, camera_pose, times=t, L=L)
    adjustment = None
    if adjust:
        mdl = model or ("rate" if motion.spin_rate is not None and t is not None else "angles")
        adjustment = adjust_spin(xy, camera, camera_pose, motion, model=mdl, outlier_px=outlier_px, max_nfev=max_nfev,
                                 progress=progress)
        motion = adjustment.motion
        obs = np.where(adjustment.inlier[..., None], xy, np.nan)
    else:
        obs = xy
    poses = motion.poses(camera_pose)
    keep = np.flatnonzero(np.sum(np.all(np.isfinite(obs), axis=2), axis=0) >= min_observations)
    if len(keep) == 0:
        raise DataError(
            f"no track is observed in {min_observations} or more frames: nothing to intersect; lower "
            "min_observations or match more frames (max_gap)"
        )
    sigma = float(sigma_px) * camera.pitch_m if camera.pixel_pitch is not None else None
    inter = intersect(obs[:, keep], poses, camera, model="optimal", sigma=sigma, min_angle_rad=min_angle_rad)
    good = np.mean(inter.angle >= min_angle_rad)
    if good < 0.1:
        raise DegenerateGeometryError(
            f"only {100 * good:.0f} % of the points intersect at >= {math.degrees(min_angle_rad):.2g} deg: the body "
            "turns too little between the frames (or the camera is near the axis); use frames further apart in angle"
        )
    return SpinSolution(motion, initial, pairs, adjustment, poses, inter, keep, paper_base_effect(motion))
