"""The strip pipeline: N frames -> tracks -> one block adjustment -> a DEM per pair -> one fused DEM.

Stages (records in ``OUT/stages/NN_name/``, :mod:`monostereo.pipeline.stages`):

1. ``load``: the frames, the a-priori poses (ephemeris at every ``time_s``, the attitude law
   or table) and their sigmas;
2. ``layout``: the footprints on the reference sphere, the overlapping pairs, the sub-strips
   (a gap splits the strip: both parts are processed, the summary says so);
3. ``tracks``: SIFT tie points of every overlapping pair, linked into tracks across the strip
   (:func:`monostereo.match.strip.match_strip`);
4. ``adjust``: the block adjustment of each sub-strip (:func:`monostereo.refine.block.
   adjust_block`: trajectory and attitude priors, drift model, per-frame blunder test), the
   tracks that contradict the adjusted epipolar geometry removed, adjusted again;
5. ``dense``: every pair (consecutive, and ``strip.max_pair_span`` apart) densely matched and
   intersected into a DEM on the strip's common grid: each pair an independent work item
   (:class:`PairWork` -> :func:`pair_dem` -> :class:`PairResult`, picklable, no shared state);
6. ``fuse``: one DEM (:func:`monostereo.products.fusion.fuse_dems`) with its sigma and count, the
   pair-difference check, one orthomosaic; the truth comparison when the job has ``[truth]``;
7. ``report``: ``summary.json``, ``poses.csv`` and the figures (``report/strip.py``).

Convention: body-fixed object frame of ``[planet]``; products in the planet's local tangent
frame at ``planet.lat_deg, lon_deg`` (x east, y north, z up, m); R_object_from_camera.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from monostereo.errors import ConfigError, DataError, MonostereoError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, project
from monostereo.io.strip_job import StripJob, load_strip_job
from monostereo.pipeline.executor import InProcessExecutor
from monostereo.pipeline.stages import Progress, file_digest, json_ready, report, save_stage

__all__ = ["STRIP_STAGES", "StripPriors", "PairWork", "PairResult", "pair_dem", "strip_priors", "reconstruct_strip",
           "StripResult", "block_priors", "adjust_observations", "run_adjust"]

STRIP_STAGES = ((1, "load"), (2, "layout"), (3, "tracks"), (4, "adjust"), (5, "dense"), (6, "fuse"), (7, "report"))


# ----------------------------------------------------------------------------------------
# stage 1: the a-priori poses
# ----------------------------------------------------------------------------------------
@dataclass
class StripPriors:
    """The a-priori poses of the frames and their sigmas (stage 1 record).

    Convention: body-fixed positions (m) and R_object_from_camera; sigmas per object axis (m)
    and per camera angle (rad).
    """

    names: list
    times: np.ndarray
    positions: np.ndarray
    position_sigma: np.ndarray
    rotations: np.ndarray
    attitude_sigma: np.ndarray
    point_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    point_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    point_sigma: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def _sigma3(v) -> np.ndarray:
    return np.broadcast_to(np.asarray(v, float), (3,)).astype(float)


def _inertial_points(job: StripJob) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The job's inertial-unit points (t_s, body-fixed position, sigma) from ``trajectory.inertial_points``."""
    tr = job.trajectory
    if tr is None or tr.inertial_points is None:
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
    path = job.resolve(tr.inertial_points)
    if not path.is_file():
        raise ConfigError(f"trajectory.inertial_points = {tr.inertial_points!r}: {str(path)!r} does not exist")
    lines = [ln.strip() for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip() and not ln.startswith("#")]
    if not lines or [c.strip() for c in lines[0].split(",")][:4] != ["t_s", "x_m", "y_m", "z_m"]:
        raise ConfigError(f"{path}: the header must be t_s,x_m,y_m,z_m")
    try:
        a = np.array([[float(c) for c in ln.split(",")[:4]] for ln in lines[1:]], float).reshape(-1, 4)
    except ValueError:
        raise ConfigError(f"{path}: a row holds a non-number") from None
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{path}: a row holds NaN or inf")
    return a[:, 0], a[:, 1:], np.tile(_sigma3(tr.inertial_sigma_m), (len(a), 1))


def strip_priors(job: StripJob) -> StripPriors:
    """The a-priori poses of a strip job: per-frame poses, or the ephemeris and the attitude law.

    Raises
    ------
    ConfigError
        An unreadable ephemeris or table, a frame time outside them (the frame is named).
    """
    from monostereo.geometry.rotation import rotation_from_opk
    from monostereo.planet import get_body

    n = len(job.frames)
    times = np.array([np.nan if f.time_s is None else f.time_s for f in job.frames], float)
    pos = np.full((n, 3), np.nan)
    vel = None
    psig = np.zeros((n, 3))
    tr = job.trajectory
    try:
        body = get_body(job.planet.name)
    except MonostereoError as exc:
        raise ConfigError(f"planet.name = {job.planet.name!r}: {exc}") from None
    if tr is not None:
        from monostereo.io.tables import read_ephemeris

        path = job.resolve(tr.ephemeris)
        try:
            eph = read_ephemeris(path)
        except MonostereoError as exc:
            raise ConfigError(f"trajectory.ephemeris = {tr.ephemeris!r}: {exc}") from None
        lo, hi = eph.span
        for f, t in zip(job.frames, times):
            if not lo <= t <= hi:
                raise ConfigError(f"frame {f.name!r}: time_s = {float(t)!r} s is outside the ephemeris span [{lo!r}, {hi!r}] "
                                  f"s of {str(path)!r}: extend the table or fix the frame's time")
        r, v = eph.state(times)
        if tr.ephemeris_frame == "inertial":
            from monostereo.orbit import fixed_from_inertial_state

            r, v = fixed_from_inertial_state(r, v, tr.epoch_s + times, job.planet.name)
        pos[:] = r
        vel = None if v is None else np.asarray(v, float)
        psig[:] = _sigma3(tr.position_sigma_m)
    rot = np.full((n, 3, 3), np.nan)
    asig = np.full(n, np.nan)
    att = job.attitude
    if att is not None:
        from monostereo.io.tables import read_attitude_table
        from monostereo.orbit.attitude import attitude

        mount = rotation_from_opk(*np.radians(att.mount_opk_deg))
        kw: dict = {"mount": mount}
        if att.law in ("velocity", "nadir"):
            if vel is None or not np.all(np.isfinite(pos)):
                raise ConfigError(f"attitude.law = {att.law!r} needs the velocities: give an ephemeris with "
                                  "vx_m_s, vy_m_s, vz_m_s columns")
            rot[:] = attitude(att.law, pos, vel, **kw)
        elif att.law == "inertial":
            R_in = rotation_from_opk(*np.radians(att.inertial_opk_deg))
            rot[:] = attitude("inertial", t=(tr.epoch_s if tr else 0.0) + times, R_inertial=R_in, body=body, **kw)
        else:
            path = job.resolve(att.table)
            try:
                table = read_attitude_table(path, frame=att.table_frame)
            except MonostereoError as exc:
                raise ConfigError(f"attitude.table = {att.table!r}: {exc}") from None
            lo, hi = float(table.t_s[0]), float(table.t_s[-1])
            for f, t in zip(job.frames, times):
                if not lo <= t <= hi:
                    raise ConfigError(f"frame {f.name!r}: time_s = {float(t)!r} s is outside the attitude table [{lo!r}, "
                                      f"{hi!r}] s of {str(path)!r}: extend the table or fix the frame's time")
            tt = times + (tr.epoch_s if (tr and att.table_frame == "inertial") else 0.0)
            rot[:] = attitude("table", t=tt, table=table, body=body, **kw)
        asig[:] = math.radians(att.sigma_deg)
    for k, f in enumerate(job.frames):  # a frame's own pose wins
        if f.position_m is not None:
            pos[k] = f.position_m
            psig[k] = _sigma3(f.position_sigma_m if f.position_sigma_m is not None else
                              (tr.position_sigma_m if tr else 1.0))
        elif f.position_sigma_m is not None:
            psig[k] = _sigma3(f.position_sigma_m)
        if f.opk_deg is not None:
            rot[k] = rotation_from_opk(*np.radians(f.opk_deg))
            asig[k] = math.radians(f.attitude_sigma_deg if f.attitude_sigma_deg is not None else
                                   (att.sigma_deg if att else 0.05))
        elif f.attitude_sigma_deg is not None:
            asig[k] = math.radians(f.attitude_sigma_deg)
    psig = np.where(psig > 0, psig, 1e-3)  # a held position: 1 mm
    return StripPriors(job.frame_names, times, pos, psig, rot, asig, *_inertial_points(job))


def _read_images(job: StripJob, camera: Camera) -> list[np.ndarray]:
    from monostereo.io.raster import read_image

    images = []
    w, h = camera.image_size
    for fr, path in zip(job.frames, job.image_paths):
        if not path.is_file():
            raise DataError(f"frame {fr.name!r}: image {fr.image!r} ({str(path)!r}) does not exist; check the path "
                            "(relative to the job file)")
        try:
            img = read_image(path)
        except MonostereoError as exc:
            raise DataError(f"frame {fr.name!r}: cannot read {str(path)!r}: {exc}") from None
        if img.ndim != 2 or img.shape != (h, w):
            raise DataError(f"frame {fr.name!r}: {str(path)!r} has shape {img.shape}, the camera is {w} x {h} px: "
                            "give single-band frames of the camera's size")
        images.append(img)
    return images


# ----------------------------------------------------------------------------------------
# stage 5: one pair, an independent work item
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PairWork:
    """Everything one pair's dense matching needs (picklable: arrays, a Camera, Poses, floats).

    Convention: object frame body-fixed; ``R_object_from_local`` columns are the product axes;
    grid in the product frame (x_min, y_max, spacing, shape).
    """

    i: int
    j: int
    image_i: np.ndarray
    image_j: np.ndarray
    camera: Camera
    pose_i: Pose
    pose_j: Pose
    depth_range_m: tuple
    R_object_from_local: np.ndarray
    origin: np.ndarray
    grid: tuple  # (x_min, y_max, spacing, height, width)
    sigma_px: float
    block_px: int
    min_angle_deg: float


@dataclass(frozen=True)
class PairResult:
    """One pair's DEM on the common grid: height (m), cell sigma (m), point count; diagnostics."""

    i: int
    j: int
    z: np.ndarray
    sigma: np.ndarray
    count: np.ndarray
    n_points: int
    fraction_valid: float
    median_angle_deg: float
    base_m: float
    error: str | None = None


def pair_dem(work: PairWork) -> PairResult:
    """Dense matching, intersection and gridding of one pair (a pure function of its input).

    The cell height is the inverse-variance mean of the points in the cell; the cell sigma is
    the rms of their height sigmas (neighbouring dense matches share their correlation window,
    so their errors are not independent: averaging them does not shrink the sigma).
    """
    from monostereo.geometry.intersection import intersect
    from monostereo.match import dense_match
    from monostereo.products.dem import grid_points

    H, W = int(work.grid[3]), int(work.grid[4])
    grid = _grid_from(work.grid)
    base = float(np.linalg.norm(work.pose_j.position - work.pose_i.position))
    empty = np.full((int(H), int(W)), np.nan)
    try:
        dm = dense_match(work.image_i, work.image_j, camera=work.camera, pose1=work.pose_i, pose2=work.pose_j,
                         depth_range_m=tuple(work.depth_range_m), block_size=work.block_px)
    except MonostereoError as exc:
        return PairResult(work.i, work.j, empty, empty.copy(), np.zeros_like(empty, np.int32), 0, 0.0, float("nan"),
                          base, str(exc))
    pitch = work.camera.pitch_m
    xy = dm.photo_xy(work.camera)
    res = intersect(xy, [work.pose_i, work.pose_j], work.camera, "rigorous", sigma=work.sigma_px * pitch,
                    min_angle_rad=math.radians(work.min_angle_deg))
    ok = (res.flags == 0) & np.all(np.isfinite(res.xyz), axis=1)
    Rl = np.asarray(work.R_object_from_local, float)
    local = (res.xyz[ok] - work.origin) @ Rl
    ez = Rl[:, 2]
    sz = np.sqrt(np.maximum(np.einsum("i,nij,j->n", ez, res.covariance[ok], ez), 1e-12))
    if local.shape[0] < 3:
        return PairResult(work.i, work.j, empty, empty.copy(), np.zeros_like(empty, np.int32), int(ok.sum()),
                          float(dm.fraction_valid), float("nan"), base, "fewer than 3 points intersect")
    dem = grid_points(local, sigma_z=sz, grid=grid, min_count=2)
    col, row = grid.colrow_from_xy(local[:, 0], local[:, 1])
    c, r = np.rint(col).astype(int), np.rint(row).astype(int)
    inside = (c >= 0) & (c < grid.width) & (r >= 0) & (r < grid.height)
    flat = r[inside] * grid.width + c[inside]
    s2 = np.bincount(flat, sz[inside] ** 2, minlength=grid.height * grid.width)
    n = np.bincount(flat, minlength=grid.height * grid.width)
    with np.errstate(invalid="ignore", divide="ignore"):
        cell_sigma = np.sqrt(s2 / n).reshape(grid.height, grid.width)
    z = np.where(dem.count >= 2, dem.z, np.nan)
    cell_sigma = np.where(np.isfinite(z), cell_sigma, np.nan)
    ang = np.degrees(res.angle[ok])
    return PairResult(work.i, work.j, z, cell_sigma, dem.count.astype(np.int32), int(ok.sum()),
                      float(dm.fraction_valid), float(np.median(ang)) if ang.size else float("nan"), base)


def _grid_from(g):
    from monostereo.products.dem import GridSpec

    x_min, y_max, spacing, H, W = g
    return GridSpec(float(x_min), float(y_max), float(spacing), int(W), int(H))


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


@dataclass
class AdjustRecord:
    positions: np.ndarray
    rotations: np.ndarray
    position_covariance: np.ndarray
    attitude_covariance: np.ndarray
    observations: np.ndarray  # point, frame, x, y, sigma, z_before, z_after, ok
    flagged: list
    frame_stats: list
    sigma0: list
    epipolar_outlier_tracks: list
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # the adjusted track points (m)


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
                       o.get("tie_sigma_px"))
    d5 = inputs_digest(d4, st["max_pair_span"], st["dense_pairs"],
                       {k: o.get(k) for k in ("dense_step_px", "dem_spacing_m", "dense_sigma_px", "dense_block_px",
                                              "min_angle_deg", "height_range_m")})
    return {1: d1, 3: d3, 4: d4, 5: d5}


# ----------------------------------------------------------------------------------------
# the run
# ----------------------------------------------------------------------------------------
@dataclass
class StripResult:
    """What :func:`reconstruct_strip` returns: the output folder and the summary (summary.json)."""

    out_dir: Path
    summary: dict = field(default_factory=dict)


ProgressFn = Progress  # progress(ProgressEvent): pipeline.stages


def _product_frame(job: StripJob):
    from monostereo.planet import get_body
    from monostereo.planet.product_frame import local_tangent_product_frame

    p = job.planet
    body = get_body(p.name)
    return local_tangent_product_frame(body, math.radians(p.lat_deg), math.radians(p.lon_deg), p.h_m), body


def _observations(tracks_xy: np.ndarray, sigma: float, frames: list[int]):
    """BlockObservations of the tracks restricted to ``frames`` (re-indexed 0..)."""
    from monostereo.refine.block import BlockObservations

    sub = tracks_xy[frames]
    seen = np.all(np.isfinite(sub), axis=-1)
    keep = seen.sum(axis=0) >= 2
    sub = sub[:, keep]
    return BlockObservations.from_tracks(sub, sigma), np.flatnonzero(keep)


def block_priors(job: StripJob, pri: StripPriors, frames: list[int]):
    """The :class:`~monostereo.refine.block.BlockPriors` of the frames ``frames`` of a strip job."""
    from monostereo.refine.block import BlockPriors

    st = job.strip
    t = pri.times[frames]
    deg = st.drift_degree if (np.all(np.isfinite(t)) and len(frames) > st.drift_degree + 1) else 0
    ip = np.zeros(0, bool)
    if pri.point_times.size and np.all(np.isfinite(t)) and len(frames) >= 3:
        ip = (pri.point_times >= t.min()) & (pri.point_times <= t.max())  # the points inside this (sub-)strip
    return BlockPriors(pri.positions[frames], pri.position_sigma[frames], pri.rotations[frames],
                       pri.attitude_sigma[frames], t if np.all(np.isfinite(t)) else None, deg,
                       math.radians(st.drift_sigma_deg), pri.point_times[ip] if ip.size else None,
                       pri.point_positions[ip] if ip.size else None, pri.point_sigma[ip] if ip.size else None)


def adjust_observations(job: StripJob, camera: Camera, pri: StripPriors, frames: list[int], obs):
    """One block adjustment of the frames ``frames`` (indices into the job) from their a-priori
    poses, with the job's ``[strip]`` settings: what the pipeline's stage 4 and ``monostereo
    adjust`` both run (``obs.frame`` indexes ``frames``)."""
    from monostereo.refine.block import adjust_block

    st = job.strip
    start = [Pose(pri.positions[k], pri.rotations[k]) for k in frames]
    return adjust_block(start, camera, obs, priors=block_priors(job, pri, frames), names=[pri.names[k] for k in frames],
                        observation_threshold=st.observation_threshold, frame_threshold=st.frame_threshold,
                        min_frame_points=st.min_frame_points, on_unrescued=st.on_unrescued)


def _adjust_substrip(job, camera, pri: StripPriors, frames: list[int], tracks_colrow: np.ndarray, sigma: float):
    """Block adjustment of one sub-strip, epipolar track check with the adjusted poses, re-adjustment."""
    from monostereo.match.strip import epipolar_outlier_tracks
    from monostereo.match.tracks import photo_xy_of_tracks

    colrow = tracks_colrow[frames]
    obs, cols = _observations(photo_xy_of_tracks(colrow, camera), sigma, list(range(len(frames))))
    adj = adjust_observations(job, camera, pri, frames, obs)
    bad = epipolar_outlier_tracks(colrow[:, cols], adj.poses, camera, max_px=max(3.0, 4 * job.options.tie_sigma_px))
    n_epi = int(bad.sum())
    if n_epi:
        keep_cols = cols[~bad]
        sub = np.full_like(colrow, np.nan)
        sub[:, keep_cols] = colrow[:, keep_cols]
        obs, cols = _observations(photo_xy_of_tracks(sub, camera), sigma, list(range(len(frames))))
        adj = adjust_observations(job, camera, pri, frames, obs)
    return adj, obs, cols, n_epi


def reconstruct_strip(job, out_dir, *, progress: ProgressFn | None = None, map_pairs=None, start: int = 1
                      ) -> StripResult:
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

    Raises
    ------
    ConfigError, DataError
        Each naming the frame and the fix (see :mod:`monostereo.io.strip_job`,
        :func:`monostereo.match.strip.strip_layout`, :func:`monostereo.refine.block.adjust_block`).
        Products are written into a temporary folder and moved into ``out_dir`` only when every
        stage has succeeded: a failed run leaves nothing half-written.
    """
    if not isinstance(job, StripJob):
        job = load_strip_job(job)
    from monostereo.io.jobfile import camera_from_config

    if not (isinstance(start, int) and 1 <= start <= len(STRIP_STAGES)):
        raise ConfigError(f"--from {start!r}: a strip has stages 1 (load) .. {len(STRIP_STAGES)} (report)")
    camera = camera_from_config(job.camera)
    if camera.pixel_pitch is None or camera.image_size is None:
        raise ConfigError("camera: a strip needs pixel_pitch_um and image_size_px")
    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    timings: dict = {}
    n_st = len(STRIP_STAGES)

    def run(k, name, fn):
        report(progress, "strip", name, k, n_st)
        t0 = time.perf_counter()
        r = fn()
        timings[name] = time.perf_counter() - t0
        report(progress, "strip", name, k, n_st, seconds=timings[name])
        return r

    try:
        summary = _run(job, camera, tmp, run, map_pairs or InProcessExecutor().map, start=start, previous=out)
        summary["timings_s"] = timings
        (tmp / "summary.json").write_text(json.dumps(json_ready(summary), indent=1), encoding="utf-8")
        _install(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return StripResult(out, summary)


def _install(tmp: Path, out: Path) -> None:
    """Move the finished products into ``out`` (files replaced one by one, atomically each)."""
    out.mkdir(parents=True, exist_ok=True)
    for p in sorted(tmp.rglob("*")):
        rel = p.relative_to(tmp)
        dst = out / rel
        if p.is_dir():
            dst.mkdir(parents=True, exist_ok=True)
        else:
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(p, dst)
    shutil.rmtree(tmp, ignore_errors=True)


def _run(job: StripJob, camera: Camera, out: Path, run, map_pairs, *, start: int = 1, previous: Path | None = None
         ) -> dict:
    from monostereo.match.strip import match_strip, strip_layout
    from monostereo.pipeline.stages import load_stage, recorded_inputs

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

    pri = staged(1, "load", StripPriors, lambda: strip_priors(job))
    images = _read_images(job, camera)
    pf, body = _product_frame(job)
    o = job.options
    h_mean = 0.5 * sum(o.height_range_m) if o.height_range_m else 0.0
    radius = float(np.linalg.norm(pf.origin)) + h_mean
    st = job.strip
    prior_poses = [Pose(pri.positions[k], pri.rotations[k]) for k in range(len(pri.names))]
    layout = run(2, "layout", lambda: strip_layout(prior_poses, camera, names=pri.names, centre=np.zeros(3),
                                                   radius=radius, min_overlap=st.min_overlap))
    rerun.append("layout")
    notes = []
    if len(layout.substrips) > 1:
        parts = "; ".join(f"{pri.names[s[0]]}..{pri.names[s[-1]]}" for s in layout.substrips)
        notes.append(f"the strip has {len(layout.gaps)} gap(s) ({', '.join(f'{pri.names[a]}|{pri.names[b]}' for a, b in layout.gaps)}): "
                     f"processed as {len(layout.substrips)} sub-strips ({parts}), adjusted separately")

    save_stage(out, 2, "layout", LayoutRecord(layout.overlap, [list(p) for p in layout.pairs],
                                              layout.substrips, [list(g) for g in layout.gaps]))
    # ---- 3 tracks
    def tracks():
        from monostereo.match.tracks import Tracks

        cols, pairs_info = [], []
        for sub in layout.substrips:
            idx = {f: a for a, f in enumerate(sub)}
            pairs = [(idx[i], idx[j]) for i, j in layout.pairs if i in idx and j in idx]
            sublayout = type(layout)([pri.names[f] for f in sub], layout.overlap[np.ix_(sub, sub)], pairs, [list(range(len(sub)))])
            tr = match_strip([images[f] for f in sub], camera=camera, layout=sublayout,
                             max_features=o.max_features or 4000)
            full = np.full((len(pri.names), tr.colrow.shape[1], 2), np.nan)
            full[sub] = tr.colrow
            cols.append(full)
            pairs_info += [dict(p, i=sub[p["i"]], j=sub[p["j"]]) for p in tr.pairs]
        return Tracks(np.concatenate(cols, axis=1), pairs_info)

    from monostereo.match.tracks import Tracks

    tr = staged(3, "tracks", TracksRecord, tracks, lambda t: TracksRecord(t.colrow, t.pairs),
                lambda r: Tracks(r.colrow, r.pairs))
    # ---- 4 adjust
    sigma = o.tie_sigma_px * camera.pitch_m

    def adjust():
        res = []
        for sub in layout.substrips:
            res.append((sub, *_adjust_substrip(job, camera, pri, sub, tr.colrow, sigma)))
        return res

    def adjust_record():
        adjs = adjust()
        n = len(pri.names)
        adj_pos = pri.positions.copy()
        adj_rot = pri.rotations.copy()
        pos_cov = np.full((n, 3, 3), np.nan)
        att_cov = np.full((n, 3, 3), np.nan)
        flagged, frame_stats = [], [None] * n
        obs_rows = []
        points_all = []
        for sub, adj, obs, cols, n_epi in adjs:
            for a, f in enumerate(sub):
                adj_pos[f] = adj.poses[a].position
                adj_rot[f] = adj.poses[a].rotation
                pos_cov[f] = adj.position_covariance[a]
                att_cov[f] = adj.attitude_covariance[a]
                frame_stats[f] = dict(adj.frame_stats[a], frame=f)
            flagged += [dict(fl, frame=sub[fl["frame"]]) for fl in adj.flagged]
            points_all.append(adj.points[adj.point_ok])
            for m in range(len(obs)):
                obs_rows.append((int(cols[obs.point[m]]), sub[int(obs.frame[m])], *obs.xy[m], float(obs.sigma[m]),
                                 float(adj.normalised_residuals_before[m]), float(adj.normalised_residuals[m]),
                                 bool(adj.observation_ok[m])))
        obs_arr = np.array(obs_rows, float).reshape(-1, 8)
        return AdjustRecord(adj_pos, adj_rot, pos_cov, att_cov, obs_arr, flagged, frame_stats,
                            [a[1].sigma0 for a in adjs], [a[4] for a in adjs], np.concatenate(points_all))

    ar = staged(4, "adjust", AdjustRecord, adjust_record)
    n = len(pri.names)
    adj_pos, adj_rot, pos_cov, att_cov = ar.positions, ar.rotations, ar.position_covariance, ar.attitude_covariance
    flagged, frame_stats, obs_arr = ar.flagged, ar.frame_stats, ar.observations
    adjusted = [Pose(adj_pos[k], adj_rot[k]) for k in range(n)]
    # ---- 5 dense: the pairs, independent work items
    from monostereo.products.dem import nice_spacing

    pts = ar.points
    gsd = float(np.median([np.linalg.norm(p.position) - radius for p in adjusted])) * camera.pitch_m / camera.fx
    spacing = float(o.dem_spacing_m) if o.dem_spacing_m else nice_spacing(2.0 * o.dense_step_px * gsd)
    from monostereo.match.strip import footprint_outline

    outl = np.concatenate([pf.local_from_object(np.nan_to_num(footprint_outline(p, camera, centre=np.zeros(3), radius=radius)))
                           for p in adjusted])
    x0, x1 = math.floor(outl[:, 0].min() / spacing) * spacing, math.ceil(outl[:, 0].max() / spacing) * spacing
    y0, y1 = math.floor(outl[:, 1].min() / spacing) * spacing, math.ceil(outl[:, 1].max() / spacing) * spacing
    Wg, Hg = int(round((x1 - x0) / spacing)), int(round((y1 - y0) / spacing))
    grid_t = (x0, y1, spacing, Hg, Wg)
    dense_pairs = [p for p in layout.pairs if (p[1] - p[0] <= st.max_pair_span)
                   and (st.dense_pairs == "all" or p[1] == p[0] + 1)]
    works = []
    for i, j in dense_pairs:
        # the adjusted points of the strip bound the depth (their depth along frame i's axis)
        d = np.einsum("ni,i->n", pts - adjusted[i].position, adjusted[i].optical_axis)
        d = d[np.isfinite(d) & (d > 0)]
        near, far = float(np.percentile(d, 1)), float(np.percentile(d, 99))
        widen = 0.25 * (far - near) + 2 * spacing
        works.append(PairWork(i, j, images[i], images[j], camera, adjusted[i], adjusted[j], (max(near - widen, 1.0),
                              far + widen), pf.R_object_from_local, pf.origin, grid_t, o.dense_sigma_px,
                              o.dense_block_px, o.min_angle_deg))
    def dense():
        results = list(map_pairs(pair_dem, works))
        failed = [r for r in results if r.error]
        good = [r for r in results if not r.error]
        if not good:
            raise DataError(f"dense matching failed for every pair ({failed[0].error}): check the frames and the poses")
        return DenseRecord(np.stack([r.z for r in good]), np.stack([r.sigma for r in good]),
                           np.stack([r.count for r in good]), [[r.i, r.j] for r in good],
                           [dict(pair=[r.i, r.j], points=r.n_points, fraction_valid=r.fraction_valid,
                                 median_angle_deg=r.median_angle_deg, base_m=r.base_m) for r in good]
                           + [dict(pair=[r.i, r.j], error=r.error) for r in failed])

    dr = staged(5, "dense", DenseRecord, dense)
    good = [PairResult(int(st_["pair"][0]), int(st_["pair"][1]), dr.z[k], dr.sigma[k], dr.count[k], int(st_["points"]),
                       float(st_["fraction_valid"]), float(st_["median_angle_deg"]), float(st_["base_m"]))
            for k, st_ in enumerate(x for x in dr.stats if "error" not in x)]
    for x in dr.stats:
        if "error" in x:
            notes.append(f"pair {pri.names[x['pair'][0]]}-{pri.names[x['pair'][1]]}: dense matching failed "
                         f"({x['error']}); left out of the DEM")
    # ---- 6 fuse
    fused_info = run(6, "fuse", lambda: _fuse(job, camera, images, adjusted, good, grid_t, pf, out, pri))
    # ---- 7 report
    summary = dict(
        frames=pri.names, n_frames=n, pairs=[[pri.names[i], pri.names[j]] for i, j in layout.pairs],
        substrips=[[pri.names[k] for k in s] for s in layout.substrips], gaps=[[pri.names[a], pri.names[b]]
                                                                              for a, b in layout.gaps],
        tracks=int(tr.colrow.shape[1]), observations=int(obs_arr.shape[0]),
        observations_rejected=int((obs_arr[:, 7] == 0).sum()) if obs_arr.size else 0,
        epipolar_outlier_tracks=ar.epipolar_outlier_tracks, sigma0=ar.sigma0,
        flagged=[dict(fl, name=pri.names[fl["frame"]]) for fl in flagged], frame_stats=frame_stats,
        dense_pairs=[[pri.names[r.i], pri.names[r.j]] for r in good], dem_spacing_m=spacing,
        dem_shape=[Hg, Wg], notes=notes, **fused_info,
    )
    summary.update(_ray_misses(camera, prior_poses, adjusted, obs_arr))
    ev = _evaluate_poses(job, pri, adjusted, att_cov)
    if ev:
        summary.setdefault("evaluation", {}).update(ev)
    rerun += ["fuse", "report"]
    summary["stages_reused"], summary["stages_rerun"] = reused, rerun
    run(7, "report", lambda: _report(out, camera, pri, layout, adjusted, obs_arr, summary, radius, pf))
    _write_poses(out, job, camera, pri, adjusted, pos_cov, att_cov)
    _write_tiepoints(out, camera, pri, obs_arr)
    return summary


def _fuse(job, camera, images, poses, good, grid_t, pf, out: Path, pri) -> dict:
    from monostereo.io.products import write_dem_products
    from monostereo.products.dem import Dem
    from monostereo.products.fusion import (clean_pair_dem, coregister_offsets, coregister_planes, fuse_dems, mosaic, nmad,
                                             pair_differences)
    from monostereo.io.products import write_orthoimage
    from monostereo.products.ortho import orthoimage

    grid = _grid_from(grid_t)
    Z = np.stack([r.z for r in good])
    if job.strip.clean_pairs:  # each pair without its edge ring, islands and spikes (products.fusion)
        Z = np.stack([clean_pair_dem(z) for z in Z])
    S = np.where(np.isfinite(Z), np.stack([r.sigma for r in good]), np.nan)
    pairs = [(r.i, r.j) for r in good]
    raw_diffs = pair_differences(Z, pairs)
    corr = np.zeros_like(Z)
    if job.strip.coregister == "offset":
        corr += coregister_offsets(Z, S)[0][:, None, None]
    elif job.strip.coregister == "plane":
        corr = coregister_planes(Z, S, iterations=10)
    offsets = np.array([float(corr[p][np.isfinite(Z[p])].mean()) if np.isfinite(Z[p]).any() else 0.0
                        for p in range(len(Z))])
    Zc = Z - corr
    fused = fuse_dems(Zc, S)
    diffs = pair_differences(Zc, pairs)
    dem = Dem(grid, fused.z, fused.sigma, fused.count, np.full_like(fused.z, np.nan), np.zeros(fused.z.shape, bool),
              True, int(sum(r.n_points for r in good)), 0)
    write_dem_products(out, dem, crs=pf.crs)
    np.save(out / "pair_dems.npy", Zc.astype(np.float32))
    # orthomosaic: every frame on the fused DEM, the frame nearest its footprint centre wins
    X, Y = grid.cell_centres()
    orthos, dist = [], []
    for k, p in enumerate(poses):
        def to_px(xyz, p=p):
            return camera.pixel_from_photo(project(pf.object_from_local(xyz), p, camera))

        orthos.append(orthoimage(images[k], dem, None, to_px))
        c = pf.local_from_object(p.position[None])[0]
        dist.append(np.hypot(X - c[0], Y - c[1]))
    ortho, src = mosaic(np.stack(orthos), np.stack(dist))
    write_orthoimage(out / "ortho.tif", ortho, grid, crs=pf.crs)
    with open(out / "pair_differences.csv", "w", encoding="utf-8") as f:
        f.write("pair_a,pair_b,cells,mean_m,mean_se_m,median_m,nmad_m,rmse_m,neighbours,raw_mean_m,raw_nmad_m\n")
        for d, d0 in zip(diffs, raw_diffs):
            f.write(f"{pri.names[d['pair_a'][0]]}-{pri.names[d['pair_a'][1]]},{pri.names[d['pair_b'][0]]}-"
                    f"{pri.names[d['pair_b'][1]]},{d['cells']},{d['mean_m']:.4f},{d['mean_se_m']:.4f},{d['median_m']:.4f},"
                    f"{d['nmad_m']:.4f},{d['rmse_m']:.4f},{int(d['neighbours'])},{d0['mean_m']:.4f},{d0['nmad_m']:.4f}\n")
    info = dict(dem_cells=int(np.isfinite(fused.z).sum()), dem_sigma_median_m=float(np.nanmedian(fused.sigma)),
                dem_pairs_per_cell_median=float(np.median(fused.count[fused.count > 0])) if (fused.count > 0).any() else 0.0,
                pair_differences=[dict(d, pair_a=[pri.names[x] for x in d["pair_a"]],
                                       pair_b=[pri.names[x] for x in d["pair_b"]]) for d in diffs])
    info["pair_offsets_m"] = {f"{pri.names[i]}-{pri.names[j]}": float(o) for (i, j), o in zip(pairs, offsets)}
    for key, dd in (("seam", diffs), ("seam_raw", raw_diffs)):
        nb = [d for d in dd if d["neighbours"] and d["nmad_m"] > 0]
        if nb:
            info[f"{key}_max_abs_mean_m"] = float(max(abs(d["mean_m"]) for d in nb))
            info[f"{key}_max_abs_mean_over_nmad"] = float(max(abs(d["mean_m"]) / d["nmad_m"] for d in nb))
            for span in sorted({d["pair_a"][1] - d["pair_a"][0] for d in nb}):
                sp = [abs(d["mean_m"]) / d["nmad_m"] for d in nb if d["pair_a"][1] - d["pair_a"][0] == span]
                info.setdefault(f"{key}_max_abs_mean_over_nmad_by_span", {})[str(span)] = float(max(sp))
            se = [abs(d["mean_m"]) / d["mean_se_m"] for d in nb if d["mean_se_m"] > 0]
            if se:  # how many of its standard errors the largest mean difference is (about 2: noise)
                info[f"{key}_max_abs_mean_over_se"] = float(max(se))
    if job.truth is not None and job.truth.dem is not None:
        from monostereo.io.products import read_dem
        from monostereo.products.dem import resample_to_grid

        path = job.resolve(job.truth.dem)
        if not path.is_file():
            raise ConfigError(f"truth.dem = {job.truth.dem!r}: file {str(path)!r} does not exist; check the path")
        t = read_dem(path, bounds=grid.bounds, georeferenced=True)
        tgrid, tz = t.grid, t.z
        truth = resample_to_grid(tgrid, tz, grid)
        e_f = fused.z - truth
        per_pair = []
        for p, r in enumerate(good):  # each pair's own DEM (cleaned like the fusion's input, not co-registered)
            cells = np.isfinite(Z[p]) & np.isfinite(truth) & np.isfinite(fused.z)
            if cells.sum() < 10:
                continue
            ep, ef = (Z[p] - truth)[cells], e_f[cells]
            per_pair.append(dict(pair=[pri.names[r.i], pri.names[r.j]], cells=int(cells.sum()),
                                 rmse_m=float(np.sqrt(np.mean(ep**2))), fused_rmse_m=float(np.sqrt(np.mean(ef**2))),
                                 mean_m=float(ep.mean()), nmad_m=nmad(ep)))
        ok = np.isfinite(e_f)
        ev = dict(dem_rmse_m=float(np.sqrt(np.mean(e_f[ok] ** 2))), dem_mean_error_m=float(e_f[ok].mean()),
                  dem_nmad_m=nmad(e_f[ok]), per_pair=per_pair)
        ev["dem_bias_over_nmad"] = abs(ev["dem_mean_error_m"]) / ev["dem_nmad_m"]
        if per_pair:
            best = min(per_pair, key=lambda d: d["rmse_m"])
            ev["best_pair"] = best["pair"]
            ev["best_pair_rmse_m"] = best["rmse_m"]
            ev["fused_rmse_on_best_pair_cells_m"] = best["fused_rmse_m"]
        np.save(out / "truth_on_grid.npy", truth.astype(np.float32))
        info["evaluation"] = ev
    return info


def _ray_misses(camera, prior_poses, adjusted, obs_arr) -> dict:
    """The tracks' ray miss distances (m) with the a-priori and the adjusted poses, over the
    observations the adjustment kept (:func:`monostereo.geometry.intersection.intersect`: for two
    rays their shortest distance, for more the RMS distance of the point from its rays)."""
    from monostereo.geometry.intersection import intersect

    ok = obs_arr[:, 7] > 0 if obs_arr.size else np.zeros(0, bool)
    if not ok.any():
        return {}
    pts, p_idx = np.unique(obs_arr[ok, 0].astype(int), return_inverse=True)
    xy = np.full((len(adjusted), len(pts), 2), np.nan)
    xy[obs_arr[ok, 1].astype(int), p_idx] = obs_arr[ok, 2:4]
    seen = np.isfinite(xy[..., 0]).sum(axis=0) >= 2
    xy = xy[:, seen]
    out = {}
    for key, poses in (("prior", prior_poses), ("adjusted", adjusted)):
        m = intersect(xy, list(poses), camera, "rigorous").miss_distance
        m = m[np.isfinite(m)]
        if m.size:
            out[f"ray_miss_{key}_median_m"] = float(np.median(m))
            out[f"ray_miss_{key}_p90_m"] = float(np.percentile(m, 90))
    return out


def _evaluate_poses(job, pri, adjusted, att_cov) -> dict:
    """Adjusted attitudes against [truth] poses: errors over their sigmas (camera axes)."""
    from monostereo.refine.block import attitude_errors

    t = job.truth
    if t is None or not t.poses:
        return {}
    by = {p.name: p for p in t.poses}
    if any(nm not in by for nm in pri.names):
        return {}
    truth = [Pose(by[nm].position_m, np.asarray(by[nm].R_object_from_camera, float)) for nm in pri.names]
    err = attitude_errors(adjusted, truth)
    err0 = attitude_errors(pri.rotations, np.stack([p.rotation for p in truth]))
    sig = np.sqrt(np.abs(np.diagonal(att_cov, axis1=1, axis2=2)))
    z = err / sig
    md = np.einsum("ni,nij,nj->n", err, np.linalg.inv(att_cov), err)
    return dict(attitude_error_deg=np.degrees(np.linalg.norm(err, axis=1)).tolist(),
                attitude_error_prior_deg=np.degrees(np.linalg.norm(err0, axis=1)).tolist(),
                attitude_error_over_sigma_max=float(np.abs(z).max()), attitude_error_over_sigma=z.tolist(),
                attitude_mahalanobis=md.tolist(),
                position_error_m=[float(np.linalg.norm(a.position - b.position)) for a, b in zip(adjusted, truth)])


def _write_poses(out: Path, job, camera, pri, poses, pos_cov, att_cov) -> None:
    from monostereo.io.strip_adjusted import write_adjusted_poses

    write_adjusted_poses(out, job, pri.names, pri.times, poses, pos_cov, att_cov)


def _write_tiepoints(out: Path, camera, pri, obs_arr) -> None:
    """tiepoints.csv: the tracks the adjustment used (point_id, frame, x_mm, y_mm, sigma_px): what
    ``monostereo adjust`` reads."""
    pitch = camera.pitch_m
    with open(out / "tiepoints.csv", "w", encoding="utf-8") as f:
        f.write("point_id,frame,x_mm,y_mm,sigma_px\n")
        for row in obs_arr:
            f.write(f"{int(row[0])},{pri.names[int(row[1])]},{float(row[2]) * 1e3!r},{float(row[3]) * 1e3!r},"
                    f"{float(row[4]) / pitch!r}\n")


def _report(out, camera, pri, layout, poses, obs_arr, summary, radius, pf):
    from monostereo.report.strip import strip_figures

    figs = strip_figures(out, camera=camera, names=pri.names, layout=layout, prior_poses=[
        Pose(pri.positions[k], pri.rotations[k]) for k in range(len(pri.names))], poses=poses, observations=obs_arr,
        radius=radius, product_frame=pf, summary=summary)
    summary["figures"] = figs


# ----------------------------------------------------------------------------------------
# monostereo adjust: the block adjustment alone
# ----------------------------------------------------------------------------------------
def _components(obs, n_frames: int) -> list[list[int]]:
    """Frames joined by shared points (union-find over the observations)."""
    parent = list(range(n_frames))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    order = np.argsort(obs.point, kind="stable")
    p, f = obs.point[order], obs.frame[order]
    for k in range(1, len(p)):
        if p[k] == p[k - 1]:
            ra, rb = find(int(f[k])), find(int(f[k - 1]))
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    groups: dict = {}
    for k in range(n_frames):
        groups.setdefault(find(k), []).append(k)
    return sorted(groups.values(), key=lambda g: g[0])


def run_adjust(job, observations, out_dir) -> dict:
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
        residuals.csv, frames.csv, outliers.csv, summary.json (all or nothing).

    Returns
    -------
    dict
        The summary (flagged frames, sigma0, per-frame statistics, files).

    Raises
    ------
    ConfigError, DataError
        Bad job or observations (named); a frame without observations; a blunder that
        cannot be rescued (the frame named).
    """
    from monostereo.io.jobfile import camera_from_config
    from monostereo.io.observations import read_observations
    from monostereo.io.strip_adjusted import read_observation_sigmas, write_adjust_tables, write_adjusted_poses
    from monostereo.refine.block import BlockObservations

    if not isinstance(job, StripJob):
        job = load_strip_job(job)
    camera = camera_from_config(job.camera)
    pri = strip_priors(job)
    bad = [pri.names[k] for k in range(len(pri.names))
           if not (np.all(np.isfinite(pri.positions[k])) and np.all(np.isfinite(pri.rotations[k])))]
    if bad:
        raise ConfigError(f"frame {bad[0]!r} has no a-priori pose: give the job a [trajectory] and an [attitude], "
                          "or the frame's position_m and opk_deg")
    xy, point_ids, frame_names = read_observations(observations, camera, frames=pri.names)
    pitch = camera.pitch_m if camera.pixel_pitch is not None else None
    default_sigma = job.options.tie_sigma_px * pitch if pitch else None
    sig = read_observation_sigmas(observations, point_ids, frame_names, pitch)
    seen = np.all(np.isfinite(xy), axis=-1)
    if sig is None:
        sig = np.full(seen.shape, np.nan)
    if np.any(seen & ~np.isfinite(sig)):
        if default_sigma is None:
            raise ConfigError(f"{observations}: no sigma_mm column and the camera has no pixel pitch: give sigma_mm")
        sig = np.where(np.isfinite(sig), sig, default_sigma)
    f_idx, p_idx = np.nonzero(seen)
    lonely = [pri.names[k] for k in range(len(pri.names)) if not seen[k].any()]
    if lonely:
        raise DataError(f"frame {lonely[0]!r} has no observation in {str(observations)!r}: give its tie points, or "
                        "remove the frame from the job")
    all_obs = BlockObservations(f_idx, p_idx, xy[f_idx, p_idx], sig[f_idx, p_idx])
    comps = _components(all_obs, len(pri.names))
    single = [pri.names[c[0]] for c in comps if len(c) == 1]
    if single:
        raise DataError(f"frame {single[0]!r} shares no point with any other frame: give tie points it shares with "
                        "its neighbours, or remove it from the job")
    n = len(pri.names)
    poses = [Pose(pri.positions[k], pri.rotations[k]) for k in range(n)]
    pos_cov = np.full((n, 3, 3), np.nan)
    att_cov = np.full((n, 3, 3), np.nan)
    N = len(point_ids)
    pts = np.full((N, 3), np.nan)
    pcov = np.full((N, 3, 3), np.nan)
    pok = np.zeros(N, bool)
    M = len(all_obs)
    resid = np.full((M, 2), np.nan)
    zb, za = np.full(M, np.nan), np.full(M, np.nan)
    kept = np.zeros(M, bool)
    outlier = np.zeros(M, bool)
    stats: list = [None] * n
    flagged, sigma0 = [], []
    for comp in comps:
        cidx = {f: a for a, f in enumerate(comp)}
        rows = np.flatnonzero(np.isin(all_obs.frame, comp))
        pts_c, p_local = np.unique(all_obs.point[rows], return_inverse=True)
        obs = BlockObservations(np.array([cidx[int(f)] for f in all_obs.frame[rows]], np.int64), p_local,
                                all_obs.xy[rows], all_obs.sigma[rows])
        adj = adjust_observations(job, camera, pri, comp, obs)
        for a, f in enumerate(comp):
            poses[f] = adj.poses[a]
            pos_cov[f] = adj.position_covariance[a]
            att_cov[f] = adj.attitude_covariance[a]
            stats[f] = dict(adj.frame_stats[a], frame=f)
        pts[pts_c] = adj.points
        pcov[pts_c] = adj.point_covariance
        pok[pts_c] = adj.point_ok
        resid[rows] = adj.residuals
        zb[rows], za[rows] = adj.normalised_residuals_before, adj.normalised_residuals
        kept[rows] = adj.observation_ok
        outlier[rows] = adj.observation_outlier
        flagged += [dict(fl, frame=comp[fl["frame"]]) for fl in adj.flagged]
        sigma0.append(adj.sigma0)
    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        files = write_adjusted_poses(tmp, job, pri.names, pri.times, poses, pos_cov, att_cov)
        files.update(write_adjust_tables(tmp, names=pri.names, point_ids=point_ids, obs=all_obs, adj_points=pts,
                                         point_cov=pcov, point_ok=pok, residuals=resid, z_before=zb, z_after=za,
                                         kept=kept, outlier=outlier, frame_stats=stats, pixel_pitch=pitch))
        summary = dict(frames=pri.names, substrips=[[pri.names[k] for k in c] for c in comps], points=int(pok.sum()),
                       observations=M, outliers=int(outlier.sum()), not_used=int((~kept).sum()), sigma0=sigma0, flagged=flagged,
                       frame_stats=stats, files=sorted(p.name for p in files.values()) + ["summary.json"])
        if len(comps) > 1:
            summary["notes"] = [f"the observations form {len(comps)} separate blocks (a gap): adjusted separately"]
        (tmp / "summary.json").write_text(json.dumps(json_ready(summary), indent=1), encoding="utf-8")
        _install(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return summary
