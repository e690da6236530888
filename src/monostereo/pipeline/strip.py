"""The strip pipeline: N frames -> tracks -> one block adjustment -> a DEM per pair -> one fused DEM.

The job becomes typed SI inputs once (:func:`monostereo.io.strip_inputs.strip_inputs`); each
stage body below is a short call of its domain code with what it needs (records in
``OUT/stages/NN_name/``, :mod:`monostereo.pipeline.stages`):

1. ``load``: the a-priori poses (ephemeris at every ``time_s``, the attitude law or table, the
   frames' own poses) and their sigmas (:func:`monostereo.refine.strip.strip_priors`); the frames
   (:func:`monostereo.io.strip_inputs.read_strip_images`);
2. ``layout``: the footprints on the reference sphere, the overlapping pairs, the sub-strips
   (a gap splits the strip: both parts are processed, the summary says so;
   :func:`monostereo.match.strip.strip_layout`);
3. ``tracks``: SIFT tie points of every overlapping pair, linked into tracks across each
   sub-strip (:func:`monostereo.match.strip.match_substrips`);
4. ``adjust``: the block adjustment of each sub-strip (:func:`monostereo.refine.strip.adjust_strip`
   over :func:`monostereo.refine.block.adjust_block`: trajectory and attitude priors, drift model,
   per-frame blunder test), the tracks that contradict the adjusted epipolar geometry, or whose
   adjusted point lies outside ``options.height_range_m`` (:func:`monostereo.refine.strip.
   tie_points_outside_heights`), removed, adjusted again;
5. ``dense``: every pair (consecutive, and ``strip.max_pair_span`` apart) densely matched and
   intersected into a DEM on the strip's common grid: each pair an independent work item
   (:class:`~monostereo.products.pair_dem.PairWork` -> :func:`pair_dem` ->
   :class:`~monostereo.products.pair_dem.PairResult`, picklable, no shared state) that makes
   the two-frame pipeline's own domain calls: the dense match and its confidence, the rigorous
   intersection, the points' precision (:func:`monostereo.budget.points.dense_point_precision`),
   the height-range flag (:meth:`monostereo.planet.product_frame.ProductFrame.outside_heights`,
   :func:`~monostereo.planet.product_frame.height_range_note`);
6. ``fuse``: one DEM (:func:`monostereo.products.fusion.fuse_pair_dems`) with its sigma and
   count, the pair-difference check, one orthomosaic (:func:`monostereo.products.ortho.
   orthomosaic`); the truth comparison when the job has ``[truth]``
   (:mod:`monostereo.evaluate.strip`);
7. ``report``: ``summary.json``, ``poses.csv``, ``tiepoints.csv`` and the figures
   (``report/strip.py``).

:func:`run_adjust` (``monostereo adjust``) is the block adjustment alone
(:func:`monostereo.refine.strip.adjust_components`).

Convention: body-fixed object frame of ``[planet]``; products in the planet's local tangent
frame at ``planet.lat_deg, lon_deg`` (x east, y north, z up, m); R_object_from_camera.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from monostereo.errors import ConfigError, DataError
from monostereo.geometry.camera import Camera
from monostereo.io.strip_inputs import StripInputs, read_strip_images, strip_inputs
from monostereo.io.strip_job import StripJob, load_strip_job
from monostereo.match.strip import StripLayout
from monostereo.match.tracks import Tracks
from monostereo.pipeline.executor import InProcessExecutor
from monostereo.pipeline.stages import Progress, file_digest, json_ready, report, save_stage
from monostereo.products.pair_dem import PairResult, PairWork
from monostereo.refine.strip import StripAdjustment, StripPriors, prior_poses, strip_priors as _strip_priors

__all__ = ["STRIP_STAGES", "StripPriors", "PairWork", "PairResult", "PairPoints", "pair_points", "pair_works", "pair_dem", "priors_of", "reconstruct_strip",
           "StripResult", "run_adjust", "stage_inputs"]

STRIP_STAGES = ((1, "load"), (2, "layout"), (3, "tracks"), (4, "adjust"), (5, "dense"), (6, "fuse"), (7, "report"))


# ----------------------------------------------------------------------------------------
# stage records (OUT/stages/NN_name) and the inputs each stage reads (for --from)
# ----------------------------------------------------------------------------------------
@dataclass
class LayoutRecord:
    overlap: np.ndarray
    pairs: list
    substrips: list
    gaps: list


@dataclass
class TracksRecord:
    colrow: np.ndarray
    pairs: list


AdjustRecord = StripAdjustment  # the stage 4 record: :class:`monostereo.refine.strip.StripAdjustment`


@dataclass
class DenseRecord:
    z: np.ndarray
    sigma: np.ndarray
    count: np.ndarray
    pairs: list
    stats: list


def stage_inputs(job: StripJob) -> dict[int, str]:
    """The digest of the inputs of the strip's stages 1, 3, 4 and 5 (each includes its upstream's):
    the job keys each reads and the SHA-256 of the files (images, ephemeris, tables) it reads.
    Stages 2 (layout, milliseconds), 6 (fuse) and 7 (report) always run."""
    from monostereo.pipeline.stages import inputs_digest

    jd = job.model_dump(mode="json")
    files = [f.image for f in job.frames if f.image]
    tr, att = job.trajectory, job.attitude
    files += [x for x in (tr.ephemeris if tr else None, tr.inertial_points if tr else None,
                          att.table if att else None) if x]
    d1 = inputs_digest("strip-load", {k: jd.get(k) for k in ("camera", "planet", "trajectory", "attitude", "frames")},
                       {f: file_digest(job.resolve(f)) for f in files})
    st, o = jd["strip"], jd["options"]
    d3 = inputs_digest(d1, st["min_overlap"], o.get("max_features"))
    d4 = inputs_digest(d3, {k: st[k] for k in ("drift_degree", "drift_sigma_deg", "frame_threshold",
                                               "observation_threshold", "min_frame_points", "on_unrescued")},
                       o.get("tie_sigma_px"), o.get("height_range_m"))
    d5 = inputs_digest(d4, st["max_pair_span"], st["dense_pairs"],
                       {k: o.get(k) for k in ("dense_step_px", "dem_spacing_m", "dense_sigma_px", "dense_block_px",
                                              "min_angle_deg", "height_range_m")})
    return {1: d1, 3: d3, 4: d4, 5: d5}


# ----------------------------------------------------------------------------------------
# the stage bodies: each calls domain code with what it needs
# ----------------------------------------------------------------------------------------
def priors_of(inputs: StripInputs) -> StripPriors:
    """Stage 1: the a-priori poses (:func:`monostereo.refine.strip.strip_priors`)."""
    return _strip_priors(inputs.frame_names, inputs.times, trajectory=inputs.trajectory, attitude=inputs.attitude,
                         attitude_sigma=inputs.attitude_sigma, frames=inputs.frames, body=inputs.body)


def _stage_layout(pri: StripPriors, camera: Camera, radius: float, min_overlap: float) -> StripLayout:
    from monostereo.match.strip import strip_layout

    return strip_layout(prior_poses(pri), camera, names=pri.names, centre=np.zeros(3), radius=radius,
                        min_overlap=min_overlap)


def _stage_tracks(images, camera: Camera, layout: StripLayout, max_features: int) -> Tracks:
    from monostereo.match.strip import match_substrips

    return match_substrips(images, camera=camera, layout=layout, max_features=max_features)


def _stage_adjust(inputs: StripInputs, pri: StripPriors, layout: StripLayout, tracks: Tracks) -> StripAdjustment:
    from monostereo.refine.strip import adjust_strip

    o, camera = inputs.options, inputs.camera
    return adjust_strip(camera, pri, layout.substrips, tracks.colrow, o.tie_sigma_px * camera.pitch_m, inputs.block,
                        max_epipolar_px=max(3.0, 4 * o.tie_sigma_px), product_frame=inputs.product_frame,
                        height_range_m=o.height_range_m)


@dataclass
class PairPoints:
    """One pair's intersected dense matches (what :func:`pair_dem` grids): product-frame points
    (m), their height sigmas (m), the matches' pixels in both frames, intersection angles (deg),
    the matched share, the points flagged outside the height range and the bound's notes."""

    local: np.ndarray
    sigma_z: np.ndarray
    colrow_i: np.ndarray
    colrow_j: np.ndarray
    angle_deg: np.ndarray
    fraction_valid: float
    n_outside_height_range: int = 0
    notes: tuple = ()


def pair_points(work: PairWork) -> PairPoints:
    """One pair's dense points: the calls of the two-frame pipeline's dense and intersect stages.

    The dense match (:func:`monostereo.match.dense_match`) with its per-match confidence (the
    left-right agreement, the distance from the footprints' edges, the disparity's curvature:
    :func:`monostereo.match.dense.curvature_factor`); the rigorous intersection; each point's
    covariance from the image sigma ``work.sigma_px`` grown as 1 / confidence^2
    (:func:`monostereo.budget.points.dense_point_precision`: the image part; the poses' part is
    the block adjustment's, shared by the pair's points); the points outside
    ``work.height_range_m`` by more than 3 of their sigmas flagged and left out
    (:meth:`monostereo.planet.product_frame.ProductFrame.outside_heights`), unless so many are
    that the bound is wrong: then they are kept and ``notes`` says so
    (:func:`monostereo.planet.product_frame.height_range_note`).

    Raises
    ------
    MonostereoError
        The dense matching failed (its message).

    Convention: object frame body-fixed; ``work.R_object_from_local`` columns = the product axes.
    """
    import math

    from monostereo.budget.points import TILT_UNKNOWN, dense_point_precision
    from monostereo.geometry.intersection import intersect
    from monostereo.match import dense_match
    from monostereo.match.dense import TERRAIN_MATCH_OPTIONS
    from monostereo.planet.product_frame import ProductFrame, height_range_note
    from monostereo.products.dem import axis_sigmas

    cam, poses = work.camera, [work.pose_i, work.pose_j]
    dm = dense_match(work.image_i, work.image_j, camera=cam, pose1=work.pose_i, pose2=work.pose_j,
                     depth_range_m=tuple(work.depth_range_m), block_size=work.block_px,
                     **TERRAIN_MATCH_OPTIONS)
    xy = dm.photo_xy(cam)
    res = intersect(xy, poses, cam, "rigorous", min_angle_rad=math.radians(work.min_angle_deg))
    R = np.asarray(work.R_object_from_local, float)
    # the image part of every point's covariance (a_sig = 0: no pose unknown is propagated here)
    cov, _, _ = dense_point_precision(xy, poses, cam, res, model="rigorous", sigma=work.sigma_px * cam.pitch_m, F=R.T,
                                      names=[TILT_UNKNOWN], C=np.zeros((1, 1)), a_sig=0.0, up=R[:, 2],
                                      confidence=dm.confidence)
    sz = axis_sigmas(cov, R)[1]
    ok = (res.flags == 0) & np.all(np.isfinite(res.xyz), axis=1)
    n_out, notes = 0, ()
    if work.height_range_m is not None and ok.any():
        pf = ProductFrame(R, np.asarray(work.origin, float), None, work.sphere_radius, "strip product frame")
        outside = ok & pf.outside_heights(res.xyz, work.height_range_m, sz)
        h = pf.heights(res.xyz[outside]) if outside.any() else np.zeros(1)
        note = height_range_note(int(outside.sum()), int(ok.sum()), work.height_range_m, (float(h.min()), float(h.max())))
        if note is None:
            n_out = int(outside.sum())
            ok &= ~outside
        else:
            notes = (note,)
    return PairPoints((res.xyz[ok] - work.origin) @ R, np.maximum(sz[ok], 1e-6), dm.colrow1[ok], dm.colrow2[ok],
                      np.degrees(res.angle[ok]), float(dm.fraction_valid), n_out, notes)


def pair_dem(work: PairWork) -> PairResult:
    """One pair of the strip as a DEM on the common grid (a pure function of its input: the work
    item): :func:`pair_points`, gridded (:func:`monostereo.products.pair_dem.grid_pair_points`). A
    pair whose matching fails, or with fewer than 3 points, gives an empty DEM and its ``error``."""
    from monostereo.errors import MonostereoError
    from monostereo.products.pair_dem import empty_pair_result, grid_pair_points

    try:
        pts = pair_points(work)
    except MonostereoError as exc:
        return empty_pair_result(work, str(exc))
    if len(pts.local) < 3:
        return empty_pair_result(work, "fewer than 3 points intersect", n_points=len(pts.local),
                                 fraction_valid=pts.fraction_valid)
    z, cell_sigma, count = grid_pair_points(pts.local, pts.sigma_z, work.grid)
    base = float(np.linalg.norm(work.pose_j.position - work.pose_i.position))
    return PairResult(work.i, work.j, z, cell_sigma, count, len(pts.local), pts.fraction_valid,
                      float(np.median(pts.angle_deg)), base, None, pts.n_outside_height_range, pts.notes)


def _stage_dense(works: list, map_pairs) -> DenseRecord:
    results = list(map_pairs(pair_dem, works))
    failed = [r for r in results if r.error]
    good = [r for r in results if not r.error]
    if not good:
        raise DataError(f"dense matching failed for every pair ({failed[0].error}): check the frames and the poses")
    return DenseRecord(np.stack([r.z for r in good]), np.stack([r.sigma for r in good]),
                       np.stack([r.count for r in good]), [[r.i, r.j] for r in good],
                       [dict(pair=[r.i, r.j], points=r.n_points, fraction_valid=r.fraction_valid,
                             median_angle_deg=r.median_angle_deg, base_m=r.base_m,
                             outside_height_range=r.n_outside_height_range, notes=list(r.notes)) for r in good]
                       + [dict(pair=[r.i, r.j], error=r.error) for r in failed])


def reference_radius(inputs: StripInputs) -> float:
    """The radius (m) of the strip's reference sphere: the product frame's origin raised to the
    middle of ``options.height_range_m`` (not raised without one)."""
    o = inputs.options
    h_mean = 0.5 * sum(o.height_range_m) if o.height_range_m else 0.0
    return float(np.linalg.norm(inputs.product_frame.origin)) + h_mean


def common_grid(inputs: StripInputs, poses, radius: float):
    """The DEM spacing (m) and the strip's common grid (``products.pair_dem.strip_grid``) of the
    frames at ``poses`` on the reference sphere of ``radius`` (m), as stage 5 makes them."""
    from monostereo.products.pair_dem import dem_spacing, strip_grid

    o, camera = inputs.options, inputs.camera
    spacing = dem_spacing(poses, camera, radius=radius, dense_step_px=o.dense_step_px, spacing_m=o.dem_spacing_m)
    return spacing, strip_grid(poses, camera, inputs.product_frame, radius=radius, spacing=spacing)


def pair_works(inputs: StripInputs, images, layout: StripLayout, adjusted, points, grid_t) -> list[PairWork]:
    """The dense stage's work items: one :class:`PairWork` per pair of ``layout.pairs`` that
    ``strip.max_pair_span`` and ``strip.dense_pairs`` select, with the ``adjusted`` poses, the
    depth range from the adjusted track ``points`` and the job's options."""
    from monostereo.products.pair_dem import dense_pairs, pair_depth_range

    o, st, pf = inputs.options, inputs.strip, inputs.product_frame
    return [PairWork(i, j, images[i], images[j], inputs.camera, adjusted[i], adjusted[j],
                     pair_depth_range(points, adjusted[i], grid_t[2]), pf.R_object_from_local, pf.origin, grid_t,
                     o.dense_sigma_px, o.dense_block_px, o.min_angle_deg,
                     None if o.height_range_m is None else tuple(float(v) for v in o.height_range_m), pf.sphere_radius)
            for i, j in dense_pairs(layout.pairs, max_span=st.max_pair_span, which=st.dense_pairs)]


def _stage_fuse(inputs: StripInputs, images, poses, good: list[PairResult], grid_t, out: Path) -> dict:
    """Stage 6: the fused DEM and its products, the seam check, the orthomosaic, the truth."""
    from monostereo.io.products import write_dem_products, write_orthoimage
    from monostereo.io.strip_adjusted import write_pair_differences
    from monostereo.products.dem import Dem
    from monostereo.products.fusion import fuse_pair_dems, seam_noise_floor_by_span, seam_statistics
    from monostereo.products.ortho import orthomosaic
    from monostereo.products.pair_dem import grid_spec

    names, pf, grid = inputs.frame_names, inputs.product_frame, grid_spec(grid_t)
    pairs = [(r.i, r.j) for r in good]
    fu = fuse_pair_dems(np.stack([r.z for r in good]), np.stack([r.sigma for r in good]), pairs,
                        clean=inputs.strip.clean_pairs, coregister=inputs.strip.coregister)
    fused = fu.fused
    dem = Dem(grid, fused.z, fused.sigma, fused.count, np.full_like(fused.z, np.nan), np.zeros(fused.z.shape, bool),
              True, int(sum(r.n_points for r in good)), 0)
    write_dem_products(out, dem, crs=pf.crs)
    np.save(out / "pair_dems.npy", fu.corrected.astype(np.float32))
    write_orthoimage(out / "ortho.tif", orthomosaic(images, poses, inputs.camera, dem, pf), grid, crs=pf.crs)
    write_pair_differences(out / "pair_differences.csv", names, fu.differences, fu.raw_differences)
    info = dict(dem_cells=int(np.isfinite(fused.z).sum()), dem_sigma_median_m=float(np.nanmedian(fused.sigma)),
                dem_pairs_per_cell_median=float(np.median(fused.count[fused.count > 0])) if (fused.count > 0).any() else 0.0,
                pair_differences=[dict(d, pair_a=[names[x] for x in d["pair_a"]],
                                       pair_b=[names[x] for x in d["pair_b"]]) for d in fu.differences])
    info["pair_offsets_m"] = {f"{names[i]}-{names[j]}": float(o) for (i, j), o in zip(pairs, fu.offsets)}
    info.update(seam_statistics(fu.differences, "seam"))
    info.update(seam_statistics(fu.raw_differences, "seam_raw"))
    floor = seam_noise_floor_by_span(fu.corrected, pairs, fu.differences)
    if floor:  # what the consecutive couples read over as few cells as the wider couples share
        info["seam_noise_floor_by_span"] = floor
    if inputs.truth is not None and inputs.truth.dem_path is not None:
        from monostereo.evaluate.strip import strip_dem_evaluation
        from monostereo.io.strip_inputs import read_truth_on_grid

        truth = read_truth_on_grid(inputs.truth.dem_path, grid)
        info["evaluation"] = strip_dem_evaluation(fu.cleaned, fused.z, truth, [[names[i], names[j]] for i, j in pairs])
        np.save(out / "truth_on_grid.npy", truth.astype(np.float32))
    return info


def _stage_report(out: Path, camera: Camera, pri: StripPriors, layout, poses, obs_arr, summary: dict, radius: float,
                  pf) -> None:
    from monostereo.report.strip import strip_figures

    figs = strip_figures(out, camera=camera, names=pri.names, layout=layout, prior_poses=prior_poses(pri), poses=poses,
                         observations=obs_arr, radius=radius, product_frame=pf, summary=summary)
    # relative to the output folder (``out`` is the run's temporary folder, moved into place at the end)
    summary["figures"] = {k: Path(v).relative_to(out).as_posix() for k, v in figs.items()}


# ----------------------------------------------------------------------------------------
# the run
# ----------------------------------------------------------------------------------------
@dataclass
class StripResult:
    """What :func:`reconstruct_strip` returns: the output folder and the summary (summary.json)."""

    out_dir: Path
    summary: dict = field(default_factory=dict)


ProgressFn = Progress  # progress(ProgressEvent): pipeline.stages


def reconstruct_strip(job, out_dir, *, progress: ProgressFn | None = None, map_pairs=None, start: int = 1,
                      overwrite: bool = False) -> StripResult:
    """Run the strip stages 1-7 (see the module docstring).

    Parameters
    ----------
    job : StripJob or path
    out_dir : path
        Output folder: dem.tif, dem_sigma.tif, dem_count.tif, ortho.tif, pair_differences.csv,
        poses.csv, adjusted_job.toml, tiepoints.csv, summary.json, figures (report/), stages/.
    progress : callable, optional
        ``progress(ProgressEvent)`` (:mod:`monostereo.pipeline.stages`) at each stage's start and end.
    map_pairs : callable, optional
        ``map_pairs(pair_dem, works) -> results``: how the pairs' work items run (default in
        this process; the items are picklable, so ``DaskExecutor(workers=2).map`` of
        :mod:`monostereo.pipeline.executor` runs them on a dask.distributed cluster).
    start : int
        ``--from``: the first stage to run (1 .. 7). A stage before it (tracks, adjust, dense) is
        read from ``OUT/stages`` when its record's inputs (:func:`stage_inputs`) are those of
        this job, else rerun, and so are all after it; ``summary["stages_reused"]`` and
        ``["stages_rerun"]`` say which.
    overwrite : bool
        Accept an ``out_dir`` holding files reconstruct did not write (they are left alone).

    Raises
    ------
    ConfigError, DataError
        Each naming the frame and the fix (see :mod:`monostereo.io.strip_job`,
        :func:`monostereo.match.strip.strip_layout`, :func:`monostereo.refine.block.adjust_block`).
    InputError
        ``out_dir`` is a file, holds files reconstruct did not write (without ``overwrite``),
        or is in use by another command.

    Notes
    -----
    The output folder is a :class:`monostereo.io.atomic.OutputFolder` (as the two-frame
    ``reconstruct``'s): locked for the run; products and stage records are written into its run
    folder, the records moved into ``OUT/stages`` and the products switched in together (with
    ``products.json``) only when every stage has succeeded: a failed run leaves the folder as it
    was (a failed first run leaves no folder).
    """
    if not isinstance(job, StripJob):
        job = load_strip_job(job)
    if not (isinstance(start, int) and 1 <= start <= len(STRIP_STAGES)):
        raise ConfigError(f"--from {start!r}: a strip has stages 1 (load) .. {len(STRIP_STAGES)} (report)")
    inputs = strip_inputs(job)
    camera = inputs.camera
    if camera.pixel_pitch is None or camera.image_size is None:
        raise ConfigError("camera: a strip needs pixel_pitch_um and image_size_px")
    out = Path(out_dir)
    timings: dict = {}
    n_st = len(STRIP_STAGES)

    def run(k, name, fn):
        report(progress, "strip", name, k, n_st)
        t0 = time.perf_counter()
        r = fn()
        timings[name] = time.perf_counter() - t0
        report(progress, "strip", name, k, n_st, seconds=timings[name])
        return r

    from monostereo.io.atomic import OutputFolder, atomic_write_text

    with OutputFolder(out, command="reconstruct", overwrite=overwrite, internal=("stages",)) as folder:
        tmp = folder.run_dir
        summary = _run(job, inputs, tmp, run, map_pairs or InProcessExecutor().map, start=start, previous=out)
        summary["timings_s"] = timings
        summary["run_id"] = folder.run_id
        atomic_write_text(tmp / "summary.json", json.dumps(json_ready(summary), indent=1))
        _install_stages(tmp, out)
        folder.commit(stages_reused=summary["stages_reused"], stages_rerun=summary["stages_rerun"])
    return StripResult(out, summary)


def _install_stages(run_dir: Path, out: Path) -> None:
    """Move the stage records this run wrote (``run_dir/stages/NN_name``) into ``OUT/stages``, each
    replacing its previous record (the records of reused stages stay); ``run_dir/stages`` is removed,
    so the records are not products (``OutputFolder(internal=("stages",))``). Called under the
    folder's lock, just before the products are switched in: a run that fails before leaves
    ``OUT/stages`` as it was."""
    src = run_dir / "stages"
    if not src.is_dir():
        return
    dst = out / "stages"
    dst.mkdir(parents=True, exist_ok=True)
    for rec in sorted(src.iterdir()):
        final = dst / rec.name
        old = final.with_name(f".{rec.name}.{os.getpid()}.tmp")  # cleaned on entry by OutputFolder if left
        if final.exists():
            if old.exists():
                shutil.rmtree(old)
            os.replace(final, old)
        os.replace(rec, final)
        shutil.rmtree(old, ignore_errors=True)
    shutil.rmtree(src, ignore_errors=True)


def _run(job: StripJob, inputs: StripInputs, out: Path, run, map_pairs, *, start: int = 1,
         previous: Path | None = None) -> dict:
    from monostereo.io.strip_adjusted import write_adjusted_poses, write_tiepoints
    from monostereo.pipeline.stages import load_stage, recorded_inputs
    from monostereo.refine.strip import ray_miss_statistics

    digests = stage_inputs(job)
    reused: list = []
    rerun: list = []
    chain = [True]  # every stage so far reused

    def staged(k, name, cls, compute, record_of=lambda r: r, result_of=lambda r: r):
        """Stage k: its record from ``previous`` when k < start, the chain is intact and the inputs
        are unchanged; else computed (and recorded)."""
        if (k < start and chain[0] and previous is not None and k in digests
                and recorded_inputs(previous, k, name) == digests[k]):
            try:
                rec = load_stage(previous, k, name, cls)
            except DataError:
                rec = None
            if rec is not None:
                reused.append(name)
                return result_of(rec)
        chain[0] = False
        rerun.append(name)
        r = run(k, name, compute)
        save_stage(out, k, name, record_of(r), inputs=digests.get(k))
        return r

    camera, o, st, pf = inputs.camera, inputs.options, inputs.strip, inputs.product_frame
    # ---- 1 load
    pri = staged(1, "load", StripPriors, lambda: priors_of(inputs))
    images = read_strip_images(inputs)
    radius = reference_radius(inputs)
    names, n = pri.names, len(pri.names)
    # ---- 2 layout
    layout = run(2, "layout", lambda: _stage_layout(pri, camera, radius, st.min_overlap))
    rerun.append("layout")
    notes = []
    if len(layout.substrips) > 1:
        parts = "; ".join(f"{names[s[0]]}..{names[s[-1]]}" for s in layout.substrips)
        notes.append(f"the strip has {len(layout.gaps)} gap(s) ({', '.join(f'{names[a]}|{names[b]}' for a, b in layout.gaps)}): "
                     f"processed as {len(layout.substrips)} sub-strips ({parts}), adjusted separately")
    save_stage(out, 2, "layout", LayoutRecord(layout.overlap, [list(p) for p in layout.pairs],
                                              layout.substrips, [list(g) for g in layout.gaps]))
    # ---- 3 tracks
    tr = staged(3, "tracks", TracksRecord, lambda: _stage_tracks(images, camera, layout, o.max_features or 4000),
                lambda t: TracksRecord(t.colrow, t.pairs), lambda r: Tracks(r.colrow, r.pairs))
    # ---- 4 adjust
    ar = staged(4, "adjust", AdjustRecord, lambda: _stage_adjust(inputs, pri, layout, tr))
    obs_arr, adjusted = ar.observations, ar.poses
    notes += list(getattr(ar, "notes", []))
    # ---- 5 dense: the pairs, independent work items on the common grid
    spacing, grid_t = common_grid(inputs, adjusted, radius)
    works = pair_works(inputs, images, layout, adjusted, ar.points, grid_t)
    dr = staged(5, "dense", DenseRecord, lambda: _stage_dense(works, map_pairs))
    good = [PairResult(int(s["pair"][0]), int(s["pair"][1]), dr.z[k], dr.sigma[k], dr.count[k], int(s["points"]),
                       float(s["fraction_valid"]), float(s["median_angle_deg"]), float(s["base_m"]))
            for k, s in enumerate(x for x in dr.stats if "error" not in x)]
    notes += [f"pair {names[x['pair'][0]]}-{names[x['pair'][1]]}: dense matching failed ({x['error']}); left out "
              "of the DEM" for x in dr.stats if "error" in x]
    notes += [f"pair {names[x['pair'][0]]}-{names[x['pair'][1]]}: {msg}" for x in dr.stats for msg in x.get("notes", [])]
    # ---- 6 fuse
    fused_info = run(6, "fuse", lambda: _stage_fuse(inputs, images, adjusted, good, grid_t, out))
    # ---- 7 report
    summary = dict(
        frames=names, n_frames=n, pairs=[[names[i], names[j]] for i, j in layout.pairs],
        substrips=[[names[k] for k in s] for s in layout.substrips], gaps=[[names[a], names[b]] for a, b in layout.gaps],
        tracks=int(tr.colrow.shape[1]), observations=int(obs_arr.shape[0]),
        observations_rejected=int((obs_arr[:, 7] == 0).sum()) if obs_arr.size else 0,
        epipolar_outlier_tracks=ar.epipolar_outlier_tracks,
        height_outlier_tracks=getattr(ar, "height_outlier_tracks", []), sigma0=ar.sigma0, sigma0_priors=ar.sigma0_priors,
        flagged=[dict(fl, name=names[fl["frame"]]) for fl in ar.flagged], frame_stats=ar.frame_stats,
        dense_pairs=[[names[r.i], names[r.j]] for r in good], dem_spacing_m=spacing,
        dense_points_outside_height_range=int(sum(x.get("outside_height_range", 0) for x in dr.stats)),
        dem_shape=[grid_t[3], grid_t[4]], notes=notes, **fused_info,
    )
    summary.update(ray_miss_statistics(camera, prior_poses(pri), adjusted, obs_arr))
    if inputs.truth is not None and inputs.truth.poses is not None:
        from monostereo.evaluate.strip import attitude_evaluation

        summary.setdefault("evaluation", {}).update(
            attitude_evaluation(pri.rotations, adjusted, ar.attitude_covariance, inputs.truth.poses))
    rerun += ["fuse", "report"]
    summary["stages_reused"], summary["stages_rerun"] = reused, rerun
    run(7, "report", lambda: _stage_report(out, camera, pri, layout, adjusted, obs_arr, summary, radius, pf))
    write_adjusted_poses(out, job, names, pri.times, adjusted, ar.position_covariance, ar.attitude_covariance,
                         final_dir=previous)
    write_tiepoints(out / "tiepoints.csv", names, obs_arr, camera.pitch_m)
    return summary


# ----------------------------------------------------------------------------------------
# monostereo adjust: the block adjustment alone
# ----------------------------------------------------------------------------------------
def run_adjust(job, observations, out_dir, *, overwrite: bool = False) -> dict:
    """``monostereo adjust``: the block adjustment of a job's frames from tie observations.

    Parameters
    ----------
    job : StripJob or path
        Camera, planet, frames (name, time_s) and their a-priori poses (trajectory + attitude
        law, or per-frame poses) with sigmas; ``[strip]`` settings.
    observations : path
        CSV ``point_id,frame,x_mm,y_mm`` or ``point_id,frame,col,row`` (pixels), optional
        ``sigma_px`` or ``sigma_mm`` (default ``options.tie_sigma_px``).
    out_dir : path
        Receives poses.csv, adjusted_job.toml, adjusted_intersect.toml, points.csv,
        residuals.csv, frames.csv, outliers.csv, summary.json, products.json (all or nothing:
        a :class:`monostereo.io.atomic.OutputFolder`, locked, switched in when complete).
    overwrite : bool
        Accept an ``out_dir`` holding files adjust did not write (they are left alone).

    Returns
    -------
    dict
        The summary (flagged frames, sigma0, per-frame statistics, files).

    Raises
    ------
    ConfigError, DataError
        Bad job or observations (named); a frame without observations; a blunder that
        cannot be rescued (the frame named).
    InputError
        ``out_dir`` is a file, holds files adjust did not write (without ``overwrite``), or is
        in use.
    """
    from monostereo.io.strip_adjusted import read_block_observations, write_adjust_tables, write_adjusted_poses
    from monostereo.refine.strip import adjust_components

    if not isinstance(job, StripJob):
        job = load_strip_job(job)
    inputs = strip_inputs(job)
    camera = inputs.camera
    pri = priors_of(inputs)
    bad = [pri.names[k] for k in range(len(pri.names))
           if not (np.all(np.isfinite(pri.positions[k])) and np.all(np.isfinite(pri.rotations[k])))]
    if bad:
        raise ConfigError(f"frame {bad[0]!r} has no a-priori pose: give the job a [trajectory] and an [attitude], "
                          "or the frame's position_m and opk_deg")
    pitch = camera.pitch_m if camera.pixel_pitch is not None else None
    all_obs, point_ids = read_block_observations(observations, camera, pri.names, inputs.options.tie_sigma_px)
    r = adjust_components(camera, pri, all_obs, len(point_ids), inputs.block)
    from monostereo.io.atomic import OutputFolder, atomic_write_text

    with OutputFolder(out_dir, command="adjust", overwrite=overwrite) as folder:
        tmp = folder.run_dir
        files = write_adjusted_poses(tmp, job, pri.names, pri.times, r.poses, r.position_covariance,
                                     r.attitude_covariance, final_dir=folder.out)
        files.update(write_adjust_tables(tmp, names=pri.names, point_ids=point_ids, obs=all_obs, adj_points=r.points,
                                         point_cov=r.point_covariance, point_ok=r.point_ok, residuals=r.residuals,
                                         z_before=r.z_before, z_after=r.z_after, kept=r.kept, outlier=r.outlier,
                                         frame_stats=r.frame_stats, pixel_pitch=pitch))
        comps = r.components
        summary = dict(frames=pri.names, substrips=[[pri.names[k] for k in c] for c in comps],
                       points=int(r.point_ok.sum()), observations=len(all_obs), outliers=int(r.outlier.sum()),
                       not_used=int((~r.kept).sum()), sigma0=r.sigma0, sigma0_priors=r.sigma0_priors, flagged=r.flagged,
                       frame_stats=r.frame_stats,
                       files=sorted(p.name for p in files.values()) + ["summary.json"])
        if len(comps) > 1:
            summary["notes"] = [f"the observations form {len(comps)} separate blocks (a gap): adjusted separately"]
        atomic_write_text(tmp / "summary.json", json.dumps(json_ready(summary), indent=1))
        folder.commit()
    return summary
