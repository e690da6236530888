"""The spinning-body pipeline: simulate a body, match tracks, estimate the spin, intersect, score.

Stages run on the one stage runner (:class:`monostereo.pipeline.stages.StageRunner`, as
reconstruct and simulate): records in ``OUT/stages/NN_name`` with checksums and the digest of
their inputs; the tracks (stage 1) are reused when their inputs (camera, frames by content,
``[matching]`` but ``refine_*``) are unchanged, ``--from 1`` reruns them. Files in the output
directory:

    01_tracks.npz      SIFT tracks of the frames (pixels) and the digest of their inputs
    02_tracks.npz      the tracks re-measured in every frame that sees them (pixels; source =
                       their 01 track), when [matching] refine_rounds > 0
    02_spin.json       the spin: closed-form start, bundle adjustment, the paper's base
    03_points.ply      body points (body frame = lab at frame 0, m) with sigma, miss, angle
    04_accuracy.json   only when the job names a truth file (simulated scenes)
    summary.json       the headline numbers of all stages

The job file and the simulated scene are :mod:`monostereo.io.spin_job` (validated once,
typed); the score against the truth :mod:`monostereo.evaluate.spin`; every stage body calls
domain code (:mod:`monostereo.match`, :mod:`monostereo.spin`).

Convention: :mod:`monostereo.io.spin_job` (lab frame, body frame = lab frame at frame 0).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from monostereo.errors import ConfigError, DataError, InputError
from monostereo.evaluate.spin import spin_accuracy
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotating_body import SpinAxis
from monostereo.io.atomic import atomic_path, atomic_write_text
from monostereo.io.jobfile import CameraConfig, camera_from_config, validation_message
from monostereo.io.jsonable import json_ready
from monostereo.io.spin_job import (SpinJob, SpinScene, known_length_frame, load_spin_job, load_spin_truth,
                                    read_frames_and_masks, write_simulated_job)
from monostereo.match.tracks import photo_xy_of_tracks, pixel_colrow_of_tracks, tracks_seen_at_least
from monostereo.spin.scale import check_ends_near_tracks
from monostereo.pipeline.stages import Progress, StageRunner, chained_digests, file_digest, report

__all__ = [
    "simulate_spin",
    "run_spin",
    "spin_demo",
    "stage_digests",
]

# --------------------------------------------------------------------------- simulation
def simulate_spin(scene: SpinScene, out_dir, *, progress: Progress | None = None) -> Path:
    """Render the frames of ``scene`` into ``out_dir`` and write ``truth.json`` and ``spin_job.toml``.

    Returns the path of the job file, which :func:`run_spin` takes.

    The job gets the true L (distance of the camera from the axis) as its scale and the
    truth file, nothing else of the truth: the spin is estimated from the images.
    ``progress(ProgressEvent)``: an item per rendered frame (stage ``simulate``, number 0).
    """
    from monostereo.io.raster import write_image
    from monostereo.simulate.render import NoiseModel
    from monostereo.spin.body import render_body

    if not isinstance(scene, SpinScene):
        raise InputError(f"scene is a {type(scene).__name__}: give a SpinScene")
    out = Path(out_dir)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    body, axis, cam, pose = scene.body(), scene.axis(), camera_from_config(scene.camera), scene.camera_pose.pose()
    times = scene.times()
    rate = math.radians(scene.spin_rate_deg_s)
    B = scene.body_rotations()
    frames = []
    for i, t in enumerate(times):
        r = render_body(body, cam, pose, rate * t, axis, samples=scene.samples, shadows=scene.shadows,
                        sun_dir=scene.sun_direction,
                        noise=NoiseModel(signal_e=15000.0 * scene.exposure) if scene.noise else None,
                        seed=scene.seed + i, body_rotation=None if B is None else B[i])
        name = f"frames/frame_{i:03d}.png"
        write_image(out / name, r.image)
        frames.append({"image": name, "time_s": float(t)})
        report(progress, "spin", "simulate", 0, len(STAGES), done=i + 1, items=len(times))
    return write_simulated_job(out, scene, frames)


# --------------------------------------------------------------------------- stages
#: The numbered stages of a spin run (0: the demo's simulation), for the progress events.
_SPIN_STAGES = {"simulate": 0, "tracks": 1, "spin": 2, "points": 3, "accuracy": 4}


def _sayer(progress: Progress | None):
    """``say(stage, text)``: a message event of the spin pipeline."""
    def say(stage: str, text: str) -> None:
        report(progress, "spin", stage, _SPIN_STAGES[stage], len(STAGES), message=text)

    return say


#: The stages of a spin run on the one runner (:class:`monostereo.pipeline.stages.StageRunner`),
#: records in ``OUT/stages/NN_name``; a run resumes from stage 2 (``--from 2``, the default:
#: the tracks are reused when their inputs are unchanged) or reruns all (``--from 1``).
STAGES = ((1, "tracks"), (2, "spin"), (3, "points"), (4, "accuracy"))


@dataclass
class TracksRecord:
    """Stage 1: SIFT tracks ``colrow`` (n_frames, N, 2) px (NaN: absent), features per frame."""

    colrow: np.ndarray
    n_features: np.ndarray


@dataclass
class SpinRecord:
    """Stage 2: the spin (``02_spin.json``), the tracks of the solution (re-measured, px) and the
    01 track of each."""

    spin: dict
    colrow: np.ndarray
    track_source: np.ndarray


@dataclass
class PointsRecord:
    """Stage 3: the body points without flags (body frame, m) and the share of tracks they are."""

    xyz: np.ndarray
    points: int
    tracks: int


@dataclass
class AccuracyRecord:
    """Stage 4: the score against the truth (``04_accuracy.json``; None without a truth file)."""

    accuracy: dict | None = None


_RECORDS = {"tracks": TracksRecord, "spin": SpinRecord, "points": PointsRecord, "accuracy": AccuracyRecord}


def stage_digests(job: SpinJob) -> dict[str, str]:
    """The inputs digest of every spin stage (chained): stage 1 reads the camera, the frames
    (by content) and ``[matching]`` but its ``refine_*`` keys; stage 2 the rest of the job;
    stage 4 the truth file (by content)."""
    d = job.model_dump(mode="json", exclude={"adjust", "known", "scale", "truth", "base_dir"})
    for k in [k for k in d["matching"] if k.startswith("refine_")]:
        del d["matching"][k]  # the re-measurement comes after stage 01
    tracks = [d, [file_digest(job.resolve(fr.image)) for fr in job.frames]]
    rest = job.model_dump(mode="json", exclude={"base_dir", "truth"})
    truth = None if job.truth is None else [job.truth, file_digest(job.resolve(job.truth))]
    return chained_digests(STAGES, {"tracks": tracks, "spin": rest, "accuracy": truth})


def _tracks_stage(job: SpinJob, camera: Camera, say) -> TracksRecord:
    from monostereo.match.tracks import match_tracks

    images, masks = read_frames_and_masks(job, camera)
    mc = job.matching
    opts = dict(camera=camera, masks=masks, max_gap=mc.max_gap, min_length=2,
                contrast_threshold=mc.contrast_threshold, max_features=mc.max_features)
    try:
        tr = match_tracks(images, **opts)
    except DataError as exc:
        # Neither MAGSAC nor RANSAC found a fundamental matrix for some pair (nearly degenerate
        # pairs); the spin estimation has its own RANSAC on essential matrices and a robust
        # bundle adjustment, so match without the epipolar filter.
        say("tracks", f"the epipolar filter found no model ({exc}); matching without it (ratio + mutual test only)")
        tr = match_tracks(images, filter="none", **opts)
    say("tracks", f"{len(tr)} tracks, features per frame {list(tr.n_features)}")
    return TracksRecord(np.asarray(tr.colrow, dtype=float), np.asarray(tr.n_features, dtype=np.int64))


def _write_tracks(path: Path, rec: TracksRecord, digest: str) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, colrow=rec.colrow, n_features=rec.n_features, inputs=np.array(digest))


#: The entries a spin run writes in its output folder (the demo adds DEMO_PRODUCTS).
SPIN_PRODUCTS = ("01_tracks.npz", "02_tracks.npz", "02_spin.json", "03_points.ply", "04_accuracy.json", "summary.json",
                 "05_report.png")
DEMO_PRODUCTS = ("frames", "truth.json", "spin_job.toml")


def _spin_folder(out_dir, overwrite: bool, *, demo: bool = False):
    from monostereo.io.atomic import OutputFolder

    # the folder may hold the job and its frames (the demo writes them there): other files
    # are allowed, those of the products' names are not (unless overwrite)
    return OutputFolder(out_dir, command="spin", overwrite=overwrite, allow_foreign=True, internal=("stages",),
                        products=SPIN_PRODUCTS + (DEMO_PRODUCTS if demo else ()), keep=() if demo else DEMO_PRODUCTS)


def run_spin(job: SpinJob | str | os.PathLike, out_dir, *, progress: Progress | None = None,
             finish: Callable[[Path], None] | None = None, overwrite: bool = False, start: int | None = None) -> dict:
    """Run every stage of a spin job; returns the summary (also written to ``summary.json``).

    Parameters
    ----------
    job : SpinJob or path of a TOML job
    out_dir : path
        Output directory (created; :class:`monostereo.io.atomic.OutputFolder`: locked, the
        products switched in together with ``products.json``; the stage records in
        ``OUT/stages``).
    progress : callable, optional
        ``progress(ProgressEvent)`` (:mod:`monostereo.pipeline.stages`): a message per stage
        result (stages 1 tracks, 2 spin, 3 points, 4 accuracy).
    finish : callable(Path), optional
        Called with the run folder before the switch, to add files (the report).
    overwrite : bool
        Replace files of the products' names that spin did not write.
    start : {None, 1, 2}
        ``--from``: 1 reruns every stage; 2 reuses the tracks of the last run when their
        inputs are unchanged (an error without a record); None (default): as 2, but a missing
        record makes stage 1 run.

    Convention: module docstring; points in the body frame (= lab frame at frame 0), m.
    """
    if not isinstance(job, SpinJob):
        job = load_spin_job(job)
    with _spin_folder(out_dir, overwrite) as folder:
        summary = _run_spin_in(job, folder, progress=progress, start=start)
        if finish is not None:
            finish(folder.run_dir)
        folder.commit()
    return summary


def _run_spin_in(job: SpinJob, folder, *, progress: Progress | None = None, start: int | None = None) -> dict:
    """The stages of :func:`run_spin` on the stage runner: records in ``folder.out/stages``,
    products written into ``folder.run_dir``."""
    if not isinstance(job, SpinJob):
        job = load_spin_job(job)
    say = _sayer(progress)
    out = Path(folder.run_dir)
    out.mkdir(parents=True, exist_ok=True)
    camera = camera_from_config(job.camera)
    if camera.pixel_pitch is None or camera.image_size is None:
        raise ConfigError("camera: a spin job needs pixel_pitch_um and image_size_px (the tracks are in pixels)")
    if start not in (None, 1, 2):
        raise ConfigError(f"--from {start!r}: a spin run resumes from stage 1 (tracks) or 2 (spin; the tracks reused "
                          "when their inputs are unchanged)")
    cpose = job.camera_pose.pose()
    kl_frame = known_length_frame(job, camera)
    times = [f.time_s for f in job.frames]
    times = None if any(t is None for t in times) else np.array(times)
    digests = stage_digests(job)
    with StageRunner(folder.out, command="spin", stages=STAGES, classes=_RECORDS, digests=digests,
                     start=2 if start is None else start, missing="rerun" if start is None else "error",
                     progress=progress) as runner:
        summary = _spin_stages(job, camera, cpose, kl_frame, times, runner, folder, out, say)
    runner.announce()
    summary = {**summary, "stages": runner.summary()}
    atomic_write_text(out / "summary.json", json.dumps(json_ready(summary), indent=2))
    return json_ready(summary)


def _spin_stages(job: SpinJob, camera: Camera, cpose: Pose, kl_frame, times, runner, folder, out: Path, say) -> dict:
    from monostereo.io.cloud import write_ply

    if "tracks" in runner.reused:
        folder.carry(["01_tracks.npz"])  # the product of the reused stage, unchanged
        if not (out / "01_tracks.npz").exists():
            _write_tracks(out / "01_tracks.npz", runner.records["tracks"], runner.digests["tracks"])
    tracks = runner.run("tracks", lambda: _tracks_stage(job, camera, say))
    if "tracks" in runner.rerun:
        _write_tracks(out / "01_tracks.npz", tracks, runner.digests["tracks"])
    colrow = tracks.colrow
    if kl_frame is not None:
        sc = job.scale
        check_ends_near_tracks(colrow[kl_frame], {"scale.a_px": sc.a_px, "scale.b_px": sc.b_px}, sc.tolerance_px,
                               frame=kl_frame, label=f"(frame {sc.frame!r})")
    st: dict = {}
    runner.run("spin", lambda: _spin_stage(job, camera, cpose, kl_frame, times, colrow, say, out, st))
    sol, xy, track_source, axis_check, precession, scale = (st[k] for k in ("sol", "xy", "track_source", "axis_check",
                                                                           "precession", "scale"))
    spin, source = st["spin"], scale["source"]
    inter = sol.intersection
    good = inter.ok

    def points() -> PointsRecord:
        write_ply(out / "03_points.ply", inter.xyz[good],
                  sigma=inter.covariance[good] if inter.covariance is not None else None,
                  miss=inter.miss_distance[good], angle=inter.angle[good],
                  track=track_source[sol.track_index[good]].astype(np.int32))
        say("points", f"{int(good.sum())} of {len(good)} tracks intersected without flags")
        return PointsRecord(np.ascontiguousarray(inter.xyz[good]), int(good.sum()), int(len(good)))

    runner.run("points", points)
    a = sol.adjustment
    known = sol.motion.scale_known
    summary = {
        "frames": len(job.frames), "tracks": int(colrow.shape[1]), "points": int(good.sum()),
        "rate_rad_s": sol.motion.spin_rate, "rate_sigma_rad_s": None if a is None else a.sigma_rate,
        "spin_rate_deg_s": spin["motion"]["spin_rate_deg_s"], "axis_direction": spin["motion"]["axis_direction"],
        "axis_point_m": spin["motion"]["axis_point_m"] if known else None,
        "axis_point_units_of_L": None if known else spin["motion"]["axis_point_m"],
        "L_m": sol.motion.L, "scale_known": known, "scale_source": source,
        "scale_sigma_rel": scale["scale_sigma_rel"], "L_sigma_m": scale["L_sigma_m"],
        "known_length": scale["known_length"],
        "rms_px": None if sol.adjustment is None else sol.adjustment.rms_px,
        "median_sigma_m": sol.median_sigma_m(),
        "paper_base_scale_error": sol.paper_base[0]["scale_error"] if sol.paper_base else None,
        "fixed_axis_consistent": None if axis_check is None else axis_check["consistent"],
        "fixed_axis_check": axis_check,
        "precession": precession,
    }

    def accuracy() -> AccuracyRecord:
        if job.truth is None:
            return AccuracyRecord(None)
        acc = json_ready(spin_accuracy(sol, camera, cpose, load_spin_truth(job.resolve(job.truth), cpose), xy=xy))
        atomic_write_text(out / "04_accuracy.json", json.dumps(acc, indent=2))
        say("accuracy", "written")
        return AccuracyRecord(acc)

    acc = runner.run("accuracy", accuracy).accuracy
    if acc is not None:
        summary["accuracy"] = {k: acc[k] for k in ("axis_direction_error_deg", "axis_offset_m", "spin_rate_error_deg_s",
                                                   "spin_rate_error_percent")}
        summary["accuracy"].update({"point_error_rms_m": acc["points"]["error_rms_m"],
                                    "point_error_median_m": acc["points"]["error_median_m"],
                                    "surface_offset_median_m": acc["points"]["surface_offset_median_m"]})
        summary["paper_base_check"] = acc["paper_base_pair"]
    return summary


def _spin_stage(job: SpinJob, camera: Camera, cpose: Pose, kl_frame, times, colrow, say, out: Path, st: dict) -> SpinRecord:
    """Stage 2: the spin from the tracks (closed form, adjustment, re-measurement rounds, the
    known length); writes ``02_spin.json`` (and ``02_tracks.npz``); its objects go to ``st``."""
    from monostereo.spin.reconstruct import reconstruct_spin

    xy = photo_xy_of_tracks(colrow, camera)
    kw = {}
    if job.known is not None:
        kw = dict(axis=SpinAxis(job.known.axis_point_m, job.known.axis_direction),
                  spin_rate=math.radians(job.known.spin_rate_deg_s))
        if times is None:
            raise ConfigError("known.spin_rate_deg_s needs frames[].time_s for every frame")
    model = None if job.adjust.model == "auto" else job.adjust.model
    refining = job.matching.refine_rounds > 0 and job.adjust.enabled
    # the first pass only starts the re-measurement: tracks of >= 3 frames, fewer evaluations
    # (the 2-frame tracks are intersected with its spin and re-measured like the others)
    first = tracks_seen_at_least(xy, 3, min_tracks=20) if refining and len(job.frames) >= 3 else xy
    sol = reconstruct_spin(first, camera, camera_pose=cpose, times=times, L=job.scale.distance_to_axis_m,
                           adjust=job.adjust.enabled, model=model, max_gap=job.matching.max_gap,
                           sigma_px=job.adjust.sigma_px, outlier_px=job.adjust.outlier_px,
                           min_observations=min(job.adjust.min_observations, len(job.frames)),
                           max_nfev=100 if refining else 400, progress=lambda m: say("spin", m), **kw)
    sol, xy, track_source, refine_info = _refine_stage(job, camera, cpose, sol, colrow, times, say, out)
    axis_check = None
    if sol.adjustment is not None:
        from monostereo.spin.precession import fixed_axis_check

        axis_check = fixed_axis_check(xy, camera, cpose, sol.adjustment)
        if axis_check is not None:
            say("spin", f"fixed-axis check: the axes of the two halves differ by {axis_check['axis_drift_deg']:.3g} deg "
                f"(sigma {axis_check['axis_drift_sigma_deg'] or float('nan'):.2g} deg)"
                + ("" if axis_check["consistent"] else ": NOT a fixed axis (precession or nutation?) - the rate and "
                   "axis are those of a fixed-axis fit"))
    precession = None
    if job.adjust.precession and sol.adjustment is not None and times is not None and len(job.frames) >= 6:
        from monostereo.spin.precession import adjust_precession

        pa = adjust_precession(xy, camera, cpose, sol.adjustment)
        precession = pa.summary()
        say("spin", f"precession: omega {precession['spin_rate_deg_s']:.4g} deg/s, Omega "
            f"{precession['precession_rate_deg_s']:.3g} deg/s (sigma {precession['precession_rate_sigma_deg_s'] or math.nan:.2g}),"
            f" RMS {pa.rms_px:.3g} px (fixed axis {sol.adjustment.rms_px:.3g} px)")
    source = "L" if sol.motion.scale_known else None
    kl = None
    if kl_frame is not None:
        from monostereo.spin.scale import apply_known_length

        sc = job.scale
        sol, kl = apply_known_length(sol, xy, camera, cpose, length=sc.known_length_m, frame=kl_frame, a_px=sc.a_px,
                                     b_px=sc.b_px, tolerance_px=sc.tolerance_px,
                                     names=(f"scale.a_px (frame {sc.frame!r})", f"scale.b_px (frame {sc.frame!r})"))
        if kl.applied:
            source = "known_length"
            say("spin", f"scale from the known length: L = {sol.motion.L:.6g} m "
                f"(1-sigma {100 * (kl.scale_sigma_rel or 0.0):.3g} %)")
        else:
            c = kl.summary()
            say("spin", f"known length check: measured {c['measured_m']:.6g} m for {c['length_m']:.6g} m "
                f"({c['difference_percent']:+.3g} %)")
    # the sigma of the scale is known only when the length set it (a given L carries none)
    scale_sigma_rel = kl.scale_sigma_rel if (kl is not None and kl.applied) else None
    scale = {"scale_known": sol.motion.scale_known, "source": source, "L_m": sol.motion.L,
             "scale_sigma_rel": scale_sigma_rel,
             "L_sigma_m": None if scale_sigma_rel is None else scale_sigma_rel * sol.motion.L,
             "known_length": None if kl is None else kl.summary()}
    spin = {"motion": sol.motion.summary(),
            "initial": None if sol.initial is None else sol.initial.summary(),
            "pairs": [{"i": p.i, "j": p.j, "n_points": p.n_points, "n_inliers": p.n_inliers} for p in sol.pairs],
            "paper_base": sol.paper_base, "scale": scale, "refine": refine_info, "fixed_axis_check": axis_check,
            "precession": precession}
    if sol.adjustment is not None:
        a = sol.adjustment
        spin["adjustment"] = {"model": a.model, "rms_px": a.rms_px, "rms_px_per_frame": a.rms_px_per_frame,
                              "sigma_axis_deg": None if a.sigma_axis_rad is None else math.degrees(a.sigma_axis_rad),
                              "sigma_rate_deg_s": None if a.sigma_rate is None else math.degrees(a.sigma_rate),
                              "observations_kept": int(a.inlier.sum()), "iterations": a.n_iterations}
    atomic_write_text(out / "02_spin.json", json.dumps(json_ready(spin), indent=2))
    st.update(sol=sol, xy=xy, track_source=track_source, axis_check=axis_check, precession=precession, scale=scale,
              spin=spin)
    # the tracks of the solution (re-measured or the 01 tracks), in pixels
    return SpinRecord(json_ready(spin), pixel_colrow_of_tracks(xy, camera), np.asarray(track_source, dtype=np.int64))


def _refine_stage(job: SpinJob, camera: Camera, cpose: Pose, sol, colrow: np.ndarray, times, say, out: Path):
    """``[matching] refine_rounds`` re-measurements and adjustments
    (:func:`monostereo.spin.refine.refine_and_adjust`).

    Returns the solution, the photo coordinates of its tracks, the 01 track of each of them
    and a summary (None when there was no round: no adjustment, or ``refine_rounds = 0``).
    Writes the re-measured tracks to ``02_tracks.npz`` (``colrow``, and ``source``: the 01
    track of each), or removes a stale one when there was no round.
    """
    from monostereo.spin.refine import refine_and_adjust

    mc, ad = job.matching, job.adjust
    if mc.refine_rounds == 0 or sol.adjustment is None:
        (out / "02_tracks.npz").unlink(missing_ok=True)
        return sol, photo_xy_of_tracks(colrow, camera), np.arange(colrow.shape[1]), None
    images, masks = read_frames_and_masks(job, camera)
    sol, colrow, track_source, rounds = refine_and_adjust(
        images, masks, camera, cpose, sol, colrow, rounds=mc.refine_rounds, times=times,
        model=None if ad.model == "auto" else ad.model, sigma_px=ad.sigma_px, outlier_px=ad.outlier_px,
        min_observations=min(ad.min_observations, len(job.frames)), half_window_px=mc.refine_half_window_px,
        min_correlation=mc.refine_min_correlation, progress=lambda m: say("spin", m))
    path = out / "02_tracks.npz"
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, colrow=colrow, source=track_source)
    return sol, photo_xy_of_tracks(colrow, camera), track_source, {"rounds": rounds}


def spin_demo(out_dir, *, n_frames: int = 12, size_px: int = 320, samples: int = 4, seed: int = 0,
              exposure: float = 1.5, progress: Progress | None = None,
              finish: Callable[[Path], None] | None = None, overwrite: bool = False) -> dict:
    """Simulate the demo body (:class:`SpinScene` defaults), then run the job; returns the summary.

    ``size_px`` scales the image and the focal length together (same field of view);
    ``seed`` seeds the sensor noise; ``exposure`` multiplies the NoiseModel's electrons per
    unit radiance.
    """
    if not (isinstance(size_px, int) and 64 <= size_px <= 4096):
        raise InputError(f"size_px = {size_px!r}: expected an integer 64..4096")
    f_mm = 8.0 * size_px / 320
    try:
        scene = SpinScene(camera=CameraConfig(focal_length_mm=f_mm, pixel_pitch_um=10.0, image_size_px=(size_px, size_px)),
                          n_frames=n_frames, samples=samples, seed=seed, exposure=exposure)
    except ValidationError as exc:
        raise InputError(validation_message(exc, "demo scene")) from None
    with _spin_folder(out_dir, overwrite, demo=True) as folder:
        job = simulate_spin(scene, folder.run_dir, progress=progress)
        summary = _run_spin_in(load_spin_job(job), folder, progress=progress)
        if finish is not None:
            finish(folder.run_dir)
        folder.commit()
    return summary
