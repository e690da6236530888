"""The showcase: simulate the built-in scene, write its job, reconstruct, compare with the truth.

:func:`job_toml_from_manifest` turns a simulation into the job a user would have: the
camera, the frames with their times, S1, the MEASURED D, S2 and their sigmas; everything
true (the truth DEM, the true poses) goes to ``[truth]``, which the reconstruction uses
only to evaluate. :func:`run_demo` does the whole walk and returns the figures of the demo
table (:data:`DEMO_KEYS`).
"""

from __future__ import annotations

import math

import os
from pathlib import Path

import numpy as np

from monostereo.errors import InputError
from monostereo.io.reconstruct_job import OptionsConfig
from monostereo.io.tables import write_ephemeris
from monostereo.pipeline.stages import Progress, timed

__all__ = ["DEMO_KEYS", "DEFAULT_DEMO_SIZE", "job_toml_from_manifest", "write_job_from_manifest", "run_demo",
           "demo_figures", "manifest_ephemeris"]

#: Keys of ``monostereo demo --json``.
DEMO_KEYS = (
    "tilt_error_rad",
    "dem_rmse_m",
    "dem_nmad_m",
    "dem_p99_m",
    "dem_fill_fraction",
    "predicted_sigma_z_m",
    "predicted_sigma_z_rms_m",
    "paper_model_error_m",
)

#: Frame size of the demo (px): the default scene's own size; the whole demo takes ~16 s on 2 cores.
DEFAULT_DEMO_SIZE = 1024

#: The relief bound written into jobs made from a simulation (m, product-frame z): what a
#: user knows beforehand (lunar highlands reach a few km), not the simulated terrain's range.
DEFAULT_HEIGHT_RANGE_M = (-4000.0, 4000.0)


#: The attitude sigma a job from a simulation claims (deg per axis): the simulated camera flies its
#: law exactly, so the law's knowledge is limited only by the trajectory (0.1 arcsec).
SIMULATED_ATTITUDE_SIGMA_DEG = 3e-5


def _f(v: float) -> str:
    return repr(float(v))


def _vec(v) -> str:
    return "[" + ", ".join(_f(x) for x in v) + "]"


def _s(text: str) -> str:
    return '"' + str(text).replace("\\", "\\\\").replace('"', '\\"') + '"'


def manifest_ephemeris(manifest, *, step_s: float = 1.0, margin_s: float = 10.0):
    """The simulated trajectory as an :class:`~monostereo.orbit.Ephemeris` (body-fixed, with velocities).

    The simulator's own model: frame 1's body-fixed state turned into the inertial frame at
    ``epoch_s + time_s``, propagated two-body and turned back
    (:func:`monostereo.orbit.relative.fixed_trajectory_kepler`), sampled every ``step_s`` from
    ``margin_s`` before the first frame to ``margin_s`` after the last.

    Convention: object frame = the manifest's body-fixed frame (m, m/s); table times on the
    frames' time scale (s after the scene epoch).
    """
    from monostereo.orbit import inertial_from_fixed_state
    from monostereo.orbit.relative import fixed_trajectory_kepler
    from monostereo.pipeline.simulate import Manifest, load_manifest
    from monostereo.planet import get_body

    m = manifest if isinstance(manifest, Manifest) else load_manifest(manifest)
    if not (step_s > 0 and margin_s >= 0):
        raise InputError(f"step_s = {step_s!r}, margin_s = {margin_s!r}: give step_s > 0 and margin_s >= 0 (s)")
    from monostereo.orbit import Ephemeris

    body = get_body(m.data["body"]["name"])
    epoch = float(m.data["trajectory"].get("epoch_s", 0.0))
    f1 = m.frames[0]
    t0 = float(f1["time_s"])
    t = np.arange(t0 - margin_s, float(m.frames[-1]["time_s"]) + margin_s + step_s / 2, step_s)
    r0, v0 = inertial_from_fixed_state(np.asarray(f1["position_m"], float), np.asarray(f1["velocity_m_s"], float),
                                       epoch + t0, body)
    rf, vf = fixed_trajectory_kepler(r0, v0, t, body, t0=t0, epoch=epoch)
    return Ephemeris(t, rf, vf)


def _attitude_lines(m, attitude_table: str | None) -> list[str]:
    """The job's [attitude] for the simulation's law (none for the paper's case)."""
    import tomllib

    tr = m.data["trajectory"]
    law = tr.get("attitude_law", "velocity")
    mount = [float(x) for x in tr.get("mount_opk_deg", [0.0, 0.0, 0.0])]
    if law == "velocity" and not any(mount):
        return []  # the paper's case: the one-angle model ("follow") is exact for it
    lines = ["", "[attitude]                            # the simulation's attitude law (paper §2.4: refined as 'eo')"]
    if law == "table":
        # the table's attitude at the frame times (mount included): what the user's table gives there
        if attitude_table is None:
            raise InputError("the simulation uses an attitude table: write the job with write_job_from_manifest "
                             "(it writes the table beside the job), or give attitude_table")
        return lines + ['law = "table"', f"table = {_s(attitude_table)}", 'table_frame = "fixed"',
                        f"sigma_deg = {_f(SIMULATED_ATTITUDE_SIGMA_DEG)}"]
    lines.append(f"law = {_s(law)}")
    lines.append(f"sigma_deg = {_f(SIMULATED_ATTITUDE_SIGMA_DEG)}   # the law's knowledge: the simulation flies it exactly")
    if any(mount):
        lines.append(f"mount_opk_deg = {_vec(mount)}   # the scene's attitude.mount_opk_deg")
    if law == "inertial":
        scene = tomllib.loads((m.out_dir / m.data.get("scene_file", "scene.toml")).read_text(encoding="utf-8"))
        lines.append(f"inertial_opk_deg = {_vec(scene['attitude']['inertial_opk_deg'])}")
    return lines


def _attitude_table_csv(m) -> str:
    rows = ["t_s,qw,qx,qy,qz"]
    for fr in m.frames:
        rows.append(",".join(_f(x) for x in [fr["time_s"], *fr["quaternion_wxyz"]]))
    return "\n".join(rows) + "\n"


def job_toml_from_manifest(manifest, job_path, *, height_range_m=DEFAULT_HEIGHT_RANGE_M, method: str = "auto",
                           refine: bool = True, d_sigma_m: float | None = None, ephemeris: str | None = None,
                           attitude_table: str | None = None) -> str:
    """The TOML text of a reconstruction job for a simulation (paths relative to ``job_path``).

    Parameters
    ----------
    manifest : Manifest or path
        A simulation (:func:`monostereo.pipeline.simulate.load_manifest`).
    job_path : path
        Where the job will be written (image and truth paths are made relative to its folder).
    height_range_m : (float, float) or None
        ``options.height_range_m``; None leaves it out (the depth range then comes from the
        tie points).
    method : {"auto", "parabola", "circle", "kepler"}
        ``"auto"`` (default): the most precise reading by the budget's figures.
    refine : bool
    d_sigma_m : float, optional
        The sigma of D (m) the user claims; default the inertial unit's noise sigma of the
        scene (a bias is unknown to the user and not included). With ``ephemeris`` it is
        ``position_sigma_m``.
    ephemeris : str, optional
        Write ``trajectory.ephemeris = EPHEMERIS`` (a CSV path relative to the job, see
        :func:`manifest_ephemeris`) instead of S1, D, S2: the TRUE trajectory.
    attitude_table : str, optional
        The CSV path (relative to the job) of the attitude table, for a simulation whose
        law is "table".

    A simulation whose attitude law is not the paper's case ("velocity" without a mount)
    gets an ``[attitude]`` with that law (and mount) and ``refine_mode = "eo"``.

    Convention: positions are body-fixed (the manifest's object frame); ``d_m`` is the
    inertial unit's ``D_measured_m``; the sigmas are the inertial unit's noise (D) and 0
    (S1, S2: the frames' positions are the navigation's reference).
    """
    from monostereo.pipeline.simulate import Manifest, load_manifest

    m = manifest if isinstance(manifest, Manifest) else load_manifest(manifest)
    if len(m.frames) < 2:
        raise InputError(f"the simulation {str(m.out_dir)!r} has {len(m.frames)} frame(s): a job needs 2")
    base = Path(job_path).resolve().parent
    rel = lambda p: os.path.relpath(Path(p).resolve(), base)  # noqa: E731
    d = m.data
    cam = d["camera"]
    tr = d["trajectory"]
    pf = d["product_frame"]
    first, last = m.frames[0], m.frames[-1]
    iu = tr.get("inertial_unit", {})
    d_sigma = float(iu.get("noise_sigma_m", 0.0) or 0.0) if d_sigma_m is None else float(d_sigma_m)
    lines = [
        "# monostereo reconstruction job, written by `monostereo job-from-manifest` from",
        f"# {m.path}. Only what a user has: the camera, the frames, S1, D as the inertial",
        "# unit MEASURED it, S2, their times and sigmas. [truth] is used only to evaluate.",
        "",
        "[camera]",
        f"focal_length_mm = {_f(cam['focal_length_mm'])}",
        f"pixel_pitch_um = {_f(cam['pixel_pitch_um'])}",
        f"image_size_px = [{int(cam['image_size_px'][0])}, {int(cam['image_size_px'][1])}]",
        f"principal_point_mm = {_vec(cam['principal_point_mm'])}",
        *([f"focal_length_y_mm = {_f(cam['focal_length_y_mm'])}"] if cam.get("focal_length_y_mm") else []),
        "",
        "[camera.distortion]",
        *(f"{k} = {_f(cam['distortion'][k])}" for k in ("k1", "k2", "k3", "p1", "p2")),
    ]
    for fr in (first, last):
        lines += ["", "[[frames]]", f"name = {_s(fr['name'])}", f"image = {_s(rel(m.out_dir / fr['image']))}",
                  f"time_s = {_f(fr['time_s'])}"]
    lines += ["", "[trajectory]", 'frame = "body_fixed"                 # planet-centred body-fixed Cartesian (m)']
    if ephemeris is None:
        lines += [
            f"s1_m = {_vec(tr['S1_m'])}",
            f"d_m = {_vec(tr['D_measured_m'])}   # as the inertial unit measured it",
            f"s2_m = {_vec(tr['S2_m'])}",
            f"times_s = [{_f(tr['t_S1_s'])}, {_f(tr['t_D_s'])}, {_f(tr['t_S2_s'])}]",
            "s1_sigma_m = 0.0",
            f"d_sigma_m = {_f(d_sigma)}",
            "s2_sigma_m = 0.0",
        ]
    else:
        lines += [
            f"ephemeris = {_s(ephemeris)}   # t_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s (body-fixed)",
            f"d_time_s = {_f(tr['t_D_s'])}",
            f"position_sigma_m = {_f(d_sigma)}",
        ]
    if float(tr.get("epoch_s", 0.0) or 0.0) != 0.0:
        lines.append(f"epoch_s = {_f(tr['epoch_s'])}                # frame time 0 in s after J2000 TDB")
    att = _attitude_lines(m, attitude_table)
    lines += [
        f"method = {_s(method)}                   # auto | parabola | circle | kepler",
        *att,
        "",
        "[planet]",
        f"name = {_s(pf['body'].lower())}",
        f"lat_deg = {_f(pf['lat_deg'])}              # origin of the product frame (x east, y north, z up)",
        f"lon_deg = {_f(pf['lon_deg'])}",
        "",
        "[options]",
    ]
    if height_range_m is not None:
        lines.append(f"height_range_m = {_vec(height_range_m)}   # product-frame z of the terrain (a bound)")
    lines += [
        f"refine = {'true' if refine else 'false'}",
        f"refine_mode = {_s('eo' if att else 'tilt')}",
        'model = "rigorous"',
        "tie_sigma_px = 0.3",
        f"dense_sigma_px = {OptionsConfig().dense_sigma_px:g}",   # the default (docs/calibration.md)
        "",
        "[truth]                               # evaluation only",
        f"dem = {_s(rel(m.truth_dem_path))}",
    ]
    for fr in (first, last):
        R = np.asarray(fr["R_object_from_camera"], float)
        lines += ["", "[[truth.poses]]", f"name = {_s(fr['name'])}", f"position_m = {_vec(fr['position_m'])}",
                  "R_object_from_camera = [" + ", ".join(_vec(row) for row in R) + "]"]
    return "\n".join(lines) + "\n"


def write_job_from_manifest(manifest, job_path, *, trajectory: str = "points", **options) -> Path:
    """Write :func:`job_toml_from_manifest` to ``job_path`` atomically; returns the path.

    ``trajectory = "ephemeris"`` also writes ``STEM_ephemeris.csv`` beside the job
    (:func:`manifest_ephemeris`) and points the job at it; a simulation with an attitude
    table gets ``STEM_attitude.csv`` (the frames' attitudes, body-fixed).
    """
    from monostereo.io.atomic import atomic_write_text
    from monostereo.pipeline.simulate import Manifest, load_manifest

    if trajectory not in ("points", "ephemeris"):
        raise InputError(f"trajectory = {trajectory!r}: choose 'points' (S1, D, S2) or 'ephemeris'")
    m = manifest if isinstance(manifest, Manifest) else load_manifest(manifest)
    p = Path(job_path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if trajectory == "ephemeris":
        eph_path = p.with_name(f"{p.stem}_ephemeris.csv")
        write_ephemeris(manifest_ephemeris(m), eph_path)
        options["ephemeris"] = eph_path.name
    if m.data["trajectory"].get("attitude_law") == "table":
        table_path = p.with_name(f"{p.stem}_attitude.csv")
        atomic_write_text(table_path, _attitude_table_csv(m))
        options["attitude_table"] = table_path.name
    return atomic_write_text(p, job_toml_from_manifest(m, p, **options))


def demo_figures(result) -> dict:
    """The demo table (:data:`DEMO_KEYS`) from a :class:`ReconstructionResult` with truth."""
    ev = result.summary["evaluation"]
    dem = ev.get("dem", {})
    nan = float("nan")
    return {
        "tilt_error_rad": ev.get("tilt_error_rad", {}),
        "dem_rmse_m": dem.get("rmse", nan),
        "dem_nmad_m": dem.get("nmad", nan),
        "dem_p99_m": dem.get("p99", nan),
        "dem_fill_fraction": ev.get("dem_fill_fraction", nan),
        "predicted_sigma_z_m": ev.get("predicted_sigma_z_m", nan),
        # the RMSE's peer: the RMS over the cells of the random sigma, with the systematic part
        "predicted_sigma_z_rms_m": math.hypot(result.summary.get("predicted_sigma_z_rms_m", nan),
                                              result.summary.get("predicted_systematic_sigma_z_m", 0.0) or 0.0),
        "paper_model_error_m": ev.get("paper_model_error_m", nan),
    }


def run_demo(out_dir="demo-out", *, size: int = DEFAULT_DEMO_SIZE, seed: int | None = None,
             progress: Progress | None = None,
             job_options: dict | None = None, **scene_overrides) -> tuple[dict, object]:
    """Simulate the built-in scene into ``OUT/sim``, write ``OUT/job.toml``, reconstruct into ``OUT/recon``.

    Parameters
    ----------
    out_dir : path
    size : int
        Frame size (px); the field of view is kept.
    seed : int, optional
        Scene seed (noise, the inertial unit's error).
    progress : callable, optional
        ``progress(ProgressEvent)`` (:mod:`monostereo.pipeline.stages`): the steps "simulate",
        "job", "reconstruct" (command ``demo``), and the stages of the simulation and of the
        reconstruction (commands ``simulate``, ``reconstruct``).
    job_options : dict, optional
        Keywords of :func:`job_toml_from_manifest` (``method``, ``refine``, ``d_sigma_m``...).
    **scene_overrides
        Sections for :func:`monostereo.pipeline.simulate.simulate_default`
        (e.g. ``inertial_unit={"bias_m": [0, 0, 1]}``).

    Returns
    -------
    (figures, result)
        The demo table (:func:`demo_figures`, plus ``timings_s``) and the ReconstructionResult.
    """
    from monostereo.pipeline.reconstruct import reconstruct
    from monostereo.pipeline.simulate import simulate_default

    if not (isinstance(size, int) and size >= 64):
        raise InputError(f"--size {size!r}: give a frame width of at least 64 px (e.g. 512)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict = {}

    def step(k, name, fn):
        return timed(progress, "demo", name, k, 3, fn, timings)

    manifest = step(1, "simulate", lambda: simulate_default(out / "sim", size=size, seed=seed, progress=progress,
                                                            **scene_overrides))
    job_path = step(2, "job", lambda: write_job_from_manifest(manifest, out / "job.toml", **(job_options or {})))
    result = step(3, "reconstruct", lambda: reconstruct(job_path, out / "recon", progress=progress))
    figures = demo_figures(result)
    figures["timings_s"] = {**timings, "stages": result.summary["timings_s"]}
    return figures, result

