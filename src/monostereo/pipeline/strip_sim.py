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

from monostereo.errors import InputError
from monostereo.io.tables import write_attitude_nodes, write_ephemeris
from monostereo.simulate.strip import DRIFT_ACCEL_DEG, DRIFT_RATE_DEG, strip_drift

__all__ = ["simulate_strip", "strip_drift", "DRIFT_RATE_DEG", "DRIFT_ACCEL_DEG"]


def _write_table(path: Path, t, R) -> None:
    """An attitude table (``t_s,qw,qx,qy,qz``, body-fixed) of the rotations ``R`` at ``t``,
    padded one node beyond each end (:func:`monostereo.simulate.strip.padded_nodes`)."""
    from monostereo.geometry.rotation import quaternion_from_rotation
    from monostereo.simulate.strip import padded_nodes

    tt, RR = padded_nodes(t, np.asarray(R))
    write_attitude_nodes(path, tt, quaternion_from_rotation(RR))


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
    import tomllib

    from monostereo.io.scene import default_scene_toml, parse_scene
    from monostereo.io.strip_inputs import write_inertial_points
    from monostereo.io.strip_job import write_simulated_strip_job
    from monostereo.pipeline.demo import manifest_ephemeris
    from monostereo.pipeline.simulate import build_scene, run_scene
    from monostereo.planet import get_body
    from monostereo.simulate.strip import drifted, inertial_unit_points, strip_frame_times, with_blunder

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
    cam = data["camera"]
    fov = 2 * np.arctan(cam["image_size_px"][0] * cam["pixel_pitch_um"] * 1e-6 / 2 / (cam["focal_length_mm"] * 1e-3))
    times = strip_frame_times(n_frames, overlap=overlap, altitude_m=data["orbit"]["altitude_km"] * 1e3,
                              body=get_body(data["planet"]["name"]), fov_rad=fov)
    data["frames"] = {"times_s": times}
    R_law = np.stack([p.rotation for p in build_scene(parse_scene(data)).poses])
    R_true = drifted(R_law, strip_drift(times) if drift else np.zeros((n_frames, 3)))
    tmp = Path(tempfile.mkdtemp(prefix=".strip-sim-"))
    try:
        _write_table(tmp / "attitude_truth.csv", times, R_true)
        data["attitude"] = {"law": "table", "table": str(tmp / "attitude_truth.csv"), "table_frame": "fixed"}
        m = run_scene(parse_scene(data), out, progress=progress)
        shutil.copy(tmp / "attitude_truth.csv", out / "attitude_truth.csv")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    _write_table(out / "attitude_archived.csv", times,
                 with_blunder(R_law, None if blunder_frame is None else blunder_frame - 1, blunder_deg))
    eph = manifest_ephemeris(m)
    write_ephemeris(eph, out / "orbit.csv")
    write_inertial_points(out / "inertial_unit.csv", *inertial_unit_points(eph, times, sigma_m=0.01, seed=seed + 1000))
    return write_simulated_strip_job(
        out / "strip_job.toml", camera=cam, planet=data["planet"], position_sigma_m=position_sigma_m,
        attitude_sigma_deg=attitude_sigma_deg, blunder_frame=blunder_frame, blunder_deg=blunder_deg,
        truth_poses=[(p.position, p.rotation) for p in m.poses()],
        frames=[(fr["image"], fr["time_s"]) for fr in m.frames])
