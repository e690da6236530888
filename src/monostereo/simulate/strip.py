"""A simulated strip's geometry and truth: frame times along the orbit, the attitude drift, the
archived attitude's blunder, the inertial unit's points.

:func:`strip_frame_times`: frames ``overlap`` of a footprint apart at the ground speed of a
circular orbit; :func:`strip_drift`: the true attitude's slow drift from the law (a rate and an
acceleration per camera angle, what an attitude propagated by gyros between star-tracker fixes
does); :func:`drifted` and :func:`with_blunder` apply a drift and a blunder (on the right: camera
axes); :func:`padded_nodes`: attitude table nodes with one node beyond each end;
:func:`inertial_unit_points`: the trajectory midway between the frames with the unit's noise.

Convention: body-fixed object frame; R_object_from_camera; ``R_true = R_law Exp(drift(t))``,
``R_archived[k] = R_law[k] Exp(axis x angle)`` (rotation vectors in camera axes, rad).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["DRIFT_RATE_DEG", "DRIFT_ACCEL_DEG", "BLUNDER_AXIS", "strip_frame_times", "strip_drift", "drifted",
           "with_blunder", "padded_nodes", "inertial_unit_points"]

#: Drift per camera angle at the ends of the strip (deg): rate x tau + accel x tau^2, tau in [-1, 1].
DRIFT_RATE_DEG = (0.06, -0.10, 0.05)
DRIFT_ACCEL_DEG = (0.03, 0.0, -0.02)
#: The axis (camera axes) of a simulated strip's attitude blunder.
BLUNDER_AXIS = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)


def strip_frame_times(n_frames: int, *, overlap: float, altitude_m: float, body, fov_rad: float) -> list[float]:
    """``n_frames`` times (s), centred on 0, ``(1 - overlap)`` of the nadir footprint
    (``2 H tan(fov / 2)``) apart at the ground speed of a circular orbit ``altitude_m`` above the
    body's mean sphere (``sqrt(GM / r) R / r``)."""
    h = float(altitude_m)
    r = body.mean_radius_m + h
    v_ground = np.sqrt(body.gm_m3_s2 / r) * body.mean_radius_m / r
    step = (1 - overlap) * 2 * h * np.tan(fov_rad / 2) / v_ground
    return [float(x) for x in (np.arange(n_frames) - (n_frames - 1) / 2) * step]


def strip_drift(times, *, rate_deg=DRIFT_RATE_DEG, accel_deg=DRIFT_ACCEL_DEG) -> np.ndarray:
    """The true attitude drift (camera axes, rad) at ``times`` (s), (n, 3)."""
    t = np.asarray(times, float)
    mid, half = 0.5 * (t.max() + t.min()), max(0.5 * (t.max() - t.min()), 1e-9)
    tau = ((t - mid) / half)[:, None]
    return np.radians(np.asarray(rate_deg) * tau + np.asarray(accel_deg) * tau**2)


def drifted(R_law: np.ndarray, drift: np.ndarray) -> np.ndarray:
    """``R_law Exp(drift)``: the law turned by the drift's rotation vectors (camera axes, rad)."""
    return R_law @ Rotation.from_rotvec(drift).as_matrix()


def with_blunder(R: np.ndarray, frame: int | None, angle_deg: float, axis=BLUNDER_AXIS) -> np.ndarray:
    """A copy of ``R`` (n, 3, 3) with frame ``frame`` (0-based; None: none) turned by ``angle_deg``
    about ``axis`` (camera axes)."""
    out = np.array(R, float, copy=True)
    if frame is not None:
        out[frame] = out[frame] @ Rotation.from_rotvec(np.asarray(axis) * np.radians(angle_deg)).as_matrix()
    return out


def padded_nodes(t, R) -> tuple[np.ndarray, np.ndarray]:
    """Table nodes at the frame times plus one node 1 s beyond each end (same rotation: the
    exposure is 1 ms, so the frames never read the padding)."""
    t = np.asarray(t, float)
    return np.r_[t[0] - 1.0, t, t[-1] + 1.0], np.concatenate([R[:1], R, R[-1:]])


def inertial_unit_points(ephemeris, times, *, sigma_m: float = 0.01, seed: int = 1001) -> tuple[np.ndarray, np.ndarray]:
    """The inertial unit's points midway between the frames (the paper's D): times (K,) s and
    positions (K, 3) m, the ephemeris' position plus ``sigma_m`` of normal noise per axis."""
    t = np.asarray(times, float)
    t_mid = 0.5 * (t[1:] + t[:-1])
    return t_mid, ephemeris.state(t_mid)[0] + np.random.default_rng(seed).normal(0.0, sigma_m, (len(t_mid), 3))
