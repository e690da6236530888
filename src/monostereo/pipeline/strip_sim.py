"""A simulated strip with truth: N frames along the orbit, a drifting attitude, one blunder frame.

:func:`simulate_strip` renders the default scene's Moon (50 km up, f = 14 mm, 40 deg field of
view) as a strip of ``n_frames`` (default 12) frames, consecutive frames ``overlap`` (default
70 %) apart. The TRUE attitude is the velocity law turned by a slow drift (a rate and an
acceleration per camera angle, 0.12 deg at the ends of the strip, what an attitude
propagated by gyros between star-tracker fixes does): it is rendered through an attitude table.
The job it writes (``strip_job.toml``) gives what a user has: the trajectory (the simulator's
ephemeris, ``position_sigma_m``; the inertial unit's points midway between the frames,
``inertial_unit.csv``, 1 cm of noise), and the ARCHIVED attitude (the velocity law without the
drift) with a blunder of ``blunder_deg`` on frame ``blunder_frame`` (1-based), as a table
``attitude_archived.csv``; the truth (DEM, poses) goes to ``[truth]``.

Convention: body-fixed object frame of the scene; attitude tables ``t_s,qw,qx,qy,qz`` of
R_object_from_camera; the drift and the blunder act on the right (camera axes):
``R_true = R_law Exp(drift(t))``, ``R_archived[k] = R_law[k] Exp(blunder axis x angle)``.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from monostereo.errors import InputError
from monostereo.io.tables import write_ephemeris

__all__ = ["simulate_strip", "strip_drift", "DRIFT_RATE_DEG", "DRIFT_ACCEL_DEG"]

#: Drift per camera angle at the ends of the strip (deg): rate x tau + accel x tau^2, tau in [-1, 1].
DRIFT_RATE_DEG = (0.06, -0.10, 0.05)
DRIFT_ACCEL_DEG = (0.03, 0.0, -0.02)
_BLUNDER_AXIS = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)


def strip_drift(times, *, rate_deg=DRIFT_RATE_DEG, accel_deg=DRIFT_ACCEL_DEG) -> np.ndarray:
    """The true attitude drift (camera axes, rad) at ``times`` (s), (n, 3)."""
    t = np.asarray(times, float)
    mid, half = 0.5 * (t.max() + t.min()), max(0.5 * (t.max() - t.min()), 1e-9)
    tau = ((t - mid) / half)[:, None]
    return np.radians(np.asarray(rate_deg) * tau + np.asarray(accel_deg) * tau**2)


def _table_csv(path: Path, t, R) -> None:
    from monostereo.geometry.rotation import quaternion_from_rotation

    q = quaternion_from_rotation(np.asarray(R))
    rows = ["t_s,qw,qx,qy,qz"] + [",".join(repr(float(x)) for x in (tk, *qk)) for tk, qk in zip(t, q)]
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")


def _padded(t, R):
    """Table nodes at the frame times plus one node 1 s beyond each end (same rotation: the
    exposure is 1 ms, so the frames never read the padding)."""
    t = np.asarray(t, float)
    return np.r_[t[0] - 1.0, t, t[-1] + 1.0], np.concatenate([R[:1], R, R[-1:]])


def simulate_strip(out_dir, *, n_frames: int = 12, size: int = 256, overlap: float = 0.7, blunder_frame: int | None = 7,
                   blunder_deg: float = 1.0, drift: bool = True, seed: int = 1, samples_per_pixel: int = 4,
                   position_sigma_m: float = 1.0, attitude_sigma_deg: float = 0.05, progress=None) -> Path:
    """Render a strip and write its job; returns the path of ``OUT/strip_job.toml``.

    Parameters
    ----------
    out_dir : path
        The simulation folder (replaced if it holds a previous simulation).
    n_frames : int
        2 .. 16 frames.
    size : int
        Frame width = height (pixels); the field of view is kept (40 deg).
    overlap : float
        Share of a frame's footprint the next frame sees (0.3 .. 0.9).
    blunder_frame : int or None
        1-based frame whose ARCHIVED attitude is off by ``blunder_deg`` (None: no blunder).
    drift : bool
        Render the drifting attitude (else the law itself).
    position_sigma_m, attitude_sigma_deg
        The sigmas the job declares.
    """
    from monostereo.pipeline.demo import manifest_ephemeris
    from monostereo.pipeline.simulate import build_scene, run_scene
    from monostereo.io.scene import default_scene_toml, parse_scene
    import tomllib

    if not (isinstance(n_frames, int) and 2 <= n_frames <= 16):
        raise InputError(f"n_frames = {n_frames!r}: give 2 to 16 frames (the simulator's limit)")
    if not 0.3 <= overlap <= 0.9:
        raise InputError(f"overlap = {overlap!r}: give 0.3 .. 0.9")
    if blunder_frame is not None and not 1 <= blunder_frame <= n_frames:
        raise InputError(f"blunder_frame = {blunder_frame!r}: give a frame number 1..{n_frames} or None")
    out = Path(out_dir)
    data = tomllib.loads(default_scene_toml(size=size))
    data["seed"] = int(seed)
    data["render"]["samples_per_pixel"] = int(samples_per_pixel)
    data["check_points"]["count"] = 0
    # frame spacing: (1 - overlap) of the 40 deg footprint (2 H tan 20 deg) at the ground speed
    h = data["orbit"]["altitude_km"] * 1e3
    from monostereo.planet import get_body

    body = get_body(data["planet"]["name"])
    r = body.mean_radius_m + h
    v_ground = np.sqrt(body.gm_m3_s2 / r) * body.mean_radius_m / r
    fov = 2 * np.arctan(data["camera"]["image_size_px"][0] * data["camera"]["pixel_pitch_um"] * 1e-6 / 2
                        / (data["camera"]["focal_length_mm"] * 1e-3))
    step = (1 - overlap) * 2 * h * np.tan(fov / 2) / v_ground
    times = [float(x) for x in (np.arange(n_frames) - (n_frames - 1) / 2) * step]
    data["frames"] = {"times_s": times}
    law_cfg = parse_scene(data)
    geom = build_scene(law_cfg)
    R_law = np.stack([p.rotation for p in geom.poses])
    d = strip_drift(times) if drift else np.zeros((n_frames, 3))
    R_true = R_law @ Rotation.from_rotvec(d).as_matrix()
    tmp = Path(tempfile.mkdtemp(prefix=".strip-sim-"))
    try:
        _table_csv(tmp / "attitude_truth.csv", *_padded(times, R_true))
        data["attitude"] = {"law": "table", "table": str(tmp / "attitude_truth.csv"), "table_frame": "fixed"}
        m = run_scene(parse_scene(data), out, progress=progress)
        shutil.copy(tmp / "attitude_truth.csv", out / "attitude_truth.csv")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    R_arch = R_law.copy()
    if blunder_frame is not None:
        R_arch[blunder_frame - 1] = R_arch[blunder_frame - 1] @ Rotation.from_rotvec(
            _BLUNDER_AXIS * np.radians(blunder_deg)).as_matrix()
    _table_csv(out / "attitude_archived.csv", *_padded(times, R_arch))
    eph = manifest_ephemeris(m)
    write_ephemeris(eph, out / "orbit.csv")
    # the inertial unit's points midway between the frames (the paper's D), 1 cm of noise per axis
    t_mid = 0.5 * (np.asarray(times[1:]) + np.asarray(times[:-1]))
    d = eph.state(t_mid)[0] + np.random.default_rng(seed + 1000).normal(0.0, 0.01, (len(t_mid), 3))
    (out / "inertial_unit.csv").write_text("t_s,x_m,y_m,z_m\n" + "".join(
        f"{float(t)!r},{float(p[0])!r},{float(p[1])!r},{float(p[2])!r}\n" for t, p in zip(t_mid, d)), encoding="utf-8")
    lat, lon = data["planet"]["lat_deg"], data["planet"]["lon_deg"]
    cam = data["camera"]
    lines = [
        f"# A simulated strip of {n_frames} frames (monostereo.pipeline.strip_sim.simulate_strip): the archived",
        "# attitude is the velocity law (the true one drifts from it)"
        + (f"; frame F{blunder_frame:02d}'s is off by {blunder_deg:g} deg." if blunder_frame else "."),
        "",
        "[camera]",
        f"focal_length_mm = {cam['focal_length_mm']!r}",
        f"pixel_pitch_um = {cam['pixel_pitch_um']!r}",
        f"image_size_px = {list(cam['image_size_px'])}",
        "",
        "[planet]",
        f'name = "{data["planet"]["name"]}"',
        f"lat_deg = {lat!r}",
        f"lon_deg = {lon!r}",
        "",
        "[trajectory]",
        'ephemeris = "orbit.csv"',
        f"position_sigma_m = {position_sigma_m!r}",
        'inertial_points = "inertial_unit.csv"   # D midway between the frames',
        "inertial_sigma_m = 0.01",
        "",
        "[attitude]",
        'law = "table"',
        'table = "attitude_archived.csv"',
        f"sigma_deg = {attitude_sigma_deg!r}",
        "",
        "[strip]",
        "drift_degree = 2",
        "drift_sigma_deg = 0.5",
        "",
        "[options]",
        "height_range_m = [-3000.0, 3000.0]",
        "",
        "[truth]",
        'dem = "truth_dem.tif"',
    ]
    for k, (fr, p) in enumerate(zip(m.frames, m.poses())):
        lines += ["", "[[truth.poses]]", f'name = "F{k + 1:02d}"', f"position_m = {[float(x) for x in p.position]}",
                  f"R_object_from_camera = {[[float(x) for x in row] for row in p.rotation]}"]
    for k, fr in enumerate(m.frames):
        lines += ["", "[[frames]]", f'name = "F{k + 1:02d}"', f'image = "{fr["image"]}"', f"time_s = {float(fr['time_s'])!r}"]
    path = out / "strip_job.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
