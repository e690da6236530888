"""``monostereo reconstruct``: from two frames of one camera and S1, D, S2 to a cloud and a DEM.

Eight numbered stages; each writes its record atomically to ``OUT/stages/NN_name/``
(:mod:`monostereo.pipeline.stages`), so ``reconstruct(job, out, start=N)`` resumes from
stage N with the records of the stages before it:

====  ==============  ===========================================================================
 N    name            what
====  ==============  ===========================================================================
 1    load            the job and the frames (sizes must agree with the camera)
 2    tilt            the tilt alpha by every curve method; the conventional frame; the poses
 3    tiepoints       SIFT tie points, filtered by the epipolar geometry of those poses
 4    refine          the tilt (or frame 2's orientation) refined from the tie points + prior
 5    dense           dense matching (SGBM + Lucas-Kanade), disparity range from the heights
 6    intersect       rigorous (or optimal) intersection, per-point covariance, flags; the
                      paper's model on the same matches for comparison (in point chunks)
 7    products        LAS + PLY cloud (streamed), DEM + sigma + count COGs (per-cell sums over
                      point chunks; + a lon/lat DEM of a planet-centred job), ortho, hillshade, CSV
 8    report          HTML report with the error budget, and the truth comparison if given
====  ==============  ===========================================================================

The poses (paper §1): frame 1 at S1 with its camera axes equal to the conventional axes
(``R = Tilt.frame.T``: camera X along the motion, camera Z the vertical, looking down
along -Z), frame 2 at S2 turned by the tilt alpha about Y (``R = Tilt.frame.T @ Ry(alpha)``) for the
attitude law "follow"; for any other law (``[attitude]``: velocity, nadir, inertial, table)
the law at S1 and S2 (:func:`monostereo.orbit.attitude.law_poses`), refined in mode "eo" (paper §2.4).

The job is turned into typed SI inputs once (:func:`monostereo.io.reconstruct_inputs.reconstruct_inputs`);
the stages receive those and call the domain code: the tilt readings
(``budget.readings.choose_tilt``), the poses (``orbit.attitude.follow_poses`` / ``law_poses``), the
product frame (``planet.product_frame``), the depth range (``match.rectify.depth_range_from_heights``),
the refinement's priors (``refine.priors``), the paper model (``geometry.intersection.paper_points``),
the point covariance (``budget.points``), the DEM sigmas (``products.dem.axis_sigmas``), the
budget (``budget.points.pair_budget``) and the truth figures (``evaluate.reconstruction``).

Convention: object frame = the trajectory's frame (body-fixed planet-centred, or the user's
conventional frame); products in the product frame (x east, y north, z up for a planet,
or the conventional X, Y, Z of S1). R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa).
"""

from __future__ import annotations

import contextlib
import functools
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from monostereo.budget.points import dense_point_precision, pair_budget, pose_unknowns
from monostereo.errors import ConfigError, DataError, DegenerateGeometryError, MonostereoError
from monostereo.geometry.intersection import paper_points
from monostereo.geometry.angles import median_angle_deg
from monostereo.geometry.pose import base_to_depth, ground_pixel, poses_from_arrays, project, residuals_px
from monostereo.geometry.rows import fixed_subset
from monostereo.io.reconstruct_inputs import (ReconstructInputs, check_station_order, product_frame_of, read_frames,
                                              reconstruct_inputs)
from monostereo.io.reconstruct_job import ReconstructJob, load_reconstruct_job
from monostereo.match.rectify import depth_range_from_heights
from monostereo.pipeline.stages import (ItemRecords, Progress, RecordArrays, StageRunner, array_dir, chained_digests,
                                        check_start, chunked_median, file_digest, gather, inputs_digest, release,
                                        released_chunks, report, rows)
from monostereo.planet.product_frame import ProductFrame
from monostereo.products.dem import axis_sigmas

__all__ = [
    "STAGES",
    "ReconstructionResult",
    "RunOptions",
    "reconstruct",
    "LoadStage",
    "TiltStage",
    "TieStage",
    "RefineStage",
    "DenseStage",
    "IntersectStage",
    "ProductsStage",
    "ReportStage",
]

#: (number, name) of every stage, in order.
STAGES = (
    (1, "load"),
    (2, "tilt"),
    (3, "tiepoints"),
    (4, "refine"),
    (5, "dense"),
    (6, "intersect"),
    (7, "products"),
    (8, "report"),
)

METHODS = ("parabola", "circle", "kepler")

#: Largest number of matches the paper's model is compared on (a fixed random subset).
_PAPER_POINTS = 200_000


# ----------------------------------------------------------------------------------------
# stage records
# ----------------------------------------------------------------------------------------
@dataclass
class LoadStage:
    """Stage 1: what was loaded (the frames themselves are re-read on resume)."""

    digest: str
    frame_names: list
    image_paths: list
    image_shapes: list
    dtypes: list


@dataclass
class TiltStage:
    """Stage 2: the tilt by every curve method and the poses of the chosen one.

    ``frame`` rows = conventional X, Y, Z axes in the object frame; ``positions`` (2, 3) m,
    ``rotations`` (2, 3, 3) R_object_from_camera. ``sigmas`` include each reading's model error
    (``model_sigmas``); ``method`` is the chosen reading, ``reason`` says why.
    """

    method: str
    alpha: float
    alpha_sigma: float
    alphas: dict
    sigmas: dict
    errors: dict
    frame: np.ndarray
    vertical: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray
    reason: str = ""  # why this method (``method = "auto"``: the most precise reading)
    warnings: list = field(default_factory=list)  # readings that disagree, D off its arc
    model_sigmas: dict = field(default_factory=dict)  # the model-error part of each sigma (rad)


@dataclass
class TieStage:
    """Stage 3: tie points (pixels, original frames)."""

    colrow1: np.ndarray
    colrow2: np.ndarray
    epipolar_residual_px: np.ndarray
    depth_range_m: list


@dataclass
class RefineStage:
    """Stage 4: refined poses, alpha with its sigma, tie-point residuals (px).

    ``used``: indices of the tie points the adjustment kept (of at most
    ``options.refine_max_points``, a uniform random subset of all tie points).

    ``pose_covariance``: ``{"names": [...], "covariance": k x k}`` of the pose unknowns the
    refinement estimated (``Refinement.parameter_names`` / ``.covariance``: sigma0^2-scaled
    (J^T W J)^-1, m and rad). Refinement off: ``["frame2.dtheta_y"]`` with the trajectory
    tilt's sigma^2. Stage 6 propagates it into the point covariance.

    Convention: the unknowns are corrections in the conventional frame ``TiltStage.frame``
    (rows X, Y, Z): ``frame2.dS_j`` moves S2 by ``frame[j]`` (m), ``frame2.dtheta_j`` turns
    camera 2 about ``frame[j]`` (rad, active, ``R -> Exp(frame[j] t) R``), ``common.dtheta_y``
    turns every camera about ``frame[1]``; see ``monostereo.refine.adjust``.
    """

    refined: bool
    alpha: float
    alpha_sigma: float
    positions: np.ndarray
    rotations: np.ndarray
    summary: dict
    used: np.ndarray
    residuals_px: np.ndarray
    residuals_before_px: np.ndarray
    residual_colrow: np.ndarray
    pose_covariance: dict  # no default: a record without it is refused ("rerun with --from 4")


@dataclass
class DenseStage:
    """Stage 5: dense matches (pixels, original frames)."""

    colrow1: np.ndarray
    colrow2: np.ndarray
    fraction_valid: float
    depth_range_m: list
    depth_range_source: str
    n_rejected_lr: int
    confidence: np.ndarray | None = None  # (N,) in [0, 1] per match (match.dense); None in old records
    diagnostics: list | None = None  # the dense matcher's warnings (match.dense.DenseMatchWarning)
    tiles: dict | None = None  # the tile plan and how it ran (count, core, margin, run here / reused, executor)


@dataclass
class IntersectStage:
    """Stage 6: object points (m, object frame) with covariance, miss, angle, flags.

    ``covariance`` (N, 6) float32 m^2, the upper triangles (xx, xy, xz, yy, yz, zz;
    ``products.dem.covariance_full`` gives the (N, 3, 3); a record of an earlier version holds
    them whole, which the products stage reads too) of the image part (``options.dense_sigma_px``) plus the pose
    part ``S C S^T``, S = dP/d(pose unknowns) (N, 3, k), C = ``RefineStage.pose_covariance``:
    mode "eo" all the refinement estimated (frame 2's position and three angles, the common
    pitch); mode "tilt" or refinement off the tilt alone, ``alpha_sigma^2 s s^T``.
    ``alpha_sensitivity`` s = dP/dalpha (N, 3) m/rad. Model "rigorous": analytic, first order
    (``geometry.point_covariance.rigorous_covariance`` / ``pose_covariance``); "optimal": s by a
    forward difference of 1e-6 rad (tilt), central differences (eo).

    ``xyz_paper``: the matches ``paper_index`` (a fixed random subset of at most
    ``_PAPER_POINTS``, seed 0, sorted; all of them when there are fewer) with the paper's
    model (eqs. 9, 10, 13, 14) in the conventional frame of S1, turned back into the object
    frame; NaN if it does not apply. Only statistics of ``xyz_paper - xyz[paper_index]`` are
    reported (the RMS difference is a smooth systematic field: 200 000 points give it to
    ~0.1 %: 75.15 m from all 2.7 M points, 75.08 m from the subset, default 2048 px scene).
    """

    xyz: np.ndarray
    covariance: np.ndarray
    miss: np.ndarray
    angle: np.ndarray
    flags: np.ndarray
    xyz_paper: np.ndarray
    paper_index: np.ndarray
    tie_xyz: np.ndarray
    flag_counts: dict
    median_angle_deg: float
    alpha_sensitivity: np.ndarray
    alpha_sigma: float
    # mode "eo": the pose part of each point's height variance (m^2, product up; float32) and the
    # sigma of the points' mean height from it (budget.shared); None: the tilt alone (alpha_sensitivity)
    shared_variance_up: np.ndarray | None = None
    shared_bias_sigma: float = float("nan")
    notes: list = field(default_factory=list)  # warnings (a height range the terrain does not keep)


@dataclass
class ProductsStage:
    """Stage 7: the DEM (arrays) and the paths of every product."""

    x_min: float
    y_max: float
    spacing: float
    z: np.ndarray
    sigma: np.ndarray
    count: np.ndarray
    paths: dict
    n_points: int
    predicted_sigma_z_m: float  # random, per cell (median): averaging + window correlation, no shared part
    predicted_systematic_sigma_z_m: float = float("nan")  # the pose/tilt part, RMS over the points
    predicted_bias_sigma_m: float = float("nan")  # sigma of the DEM's mean error from that part
    predicted_sigma_z_rms_m: float = float("nan")  # RMS over the cells of the random per-cell sigma


@dataclass
class ReportStage:
    """Stage 8: the evaluation (truth comparisons) and the budget summary."""

    evaluation: dict
    budget: dict
    report: str


# ----------------------------------------------------------------------------------------
# the stages
# ----------------------------------------------------------------------------------------
def _photo(camera, colrow1, colrow2) -> np.ndarray:
    """(2, N, 2) photo coordinates (m) of matched pixels in the two frames."""
    return np.stack([camera.photo_from_pixel(colrow1), camera.photo_from_pixel(colrow2)])


def _stage_load(inputs: ReconstructInputs) -> tuple[LoadStage, list]:
    images = read_frames(inputs)
    rec = LoadStage(inputs.digest, inputs.frame_names, [str(p) for p in inputs.image_paths],
                    [list(i.shape) for i in images], [str(i.dtype) for i in images])
    return rec, images


def _stage_tilt(inputs: ReconstructInputs) -> TiltStage:
    """The tilt readings, the chosen one (``trajectory.method``, default "auto": the most precise
    by the budget's figures, :func:`monostereo.budget.readings.choose_tilt`) and its poses."""
    from monostereo.budget.readings import choose_tilt
    from monostereo.orbit.attitude import follow_poses, law_poses

    tr, att = inputs.trajectory, inputs.attitude
    try:
        choice = choose_tilt(tr.s1, tr.d, tr.s2, method=tr.method, sigma_s1=tr.sigma_s1, sigma_d=tr.sigma_d,
                             sigma_s2=tr.sigma_s2, times=tr.times, mu=tr.mu, vertical=tr.vertical,
                             frame_rotation=tr.frame_rotation, body_radius=tr.body_radius, body_name=tr.body_name)
    except MonostereoError as exc:
        raise type(exc)(f"trajectory (method {tr.method!r}): {exc}") from None
    p = choice.reading
    if att.law == "follow":
        poses = follow_poses(p.tilt.frame, p.alpha, tr.s1, tr.s2)
    else:  # paper §2.4: the law at S1 and S2; alpha stays the paper's quantity (reported, the refinement's prior)
        try:
            poses = law_poses(att.law, tr.s1, tr.s2, tilt=p.tilt, mount=att.mount, R_inertial=att.R_inertial,
                              velocities=None if tr.velocities is None else tr.velocities[[0, 2]], body=inputs.body,
                              times=None if tr.frame_times is None else tr.epoch_s + tr.frame_times,
                              table=att.table, rotations=att.source_rotations)
        except MonostereoError as exc:
            raise ConfigError(f"attitude.law = {att.law!r}: {exc}") from None
    readings = choice.readings.items()
    return TiltStage(choice.method, p.alpha, p.sigma, {m: r.alpha for m, r in readings}, {m: r.sigma for m, r in readings},
                     dict(choice.errors), np.asarray(p.tilt.frame, float), tr.vertical,
                     np.stack([q.position for q in poses]), np.stack([q.rotation for q in poses]),
                     choice.reason, list(choice.warnings), {m: r.sigma_model for m, r in readings})


def _depth_range_option(inputs: ReconstructInputs, pose1, pf) -> tuple[tuple[float, float] | None, str]:
    o = inputs.options
    if o.depth_range_m is not None:
        return (float(o.depth_range_m[0]), float(o.depth_range_m[1])), "options.depth_range_m"
    if o.height_range_m is not None:
        return depth_range_from_heights(inputs.camera, pose1, pf, o.height_range_m), "options.height_range_m"
    return None, ""


def _stage_tiepoints(inputs: ReconstructInputs, images, tilt: TiltStage, pf) -> TieStage:
    from monostereo.match import match_tie_points
    from monostereo.match.tiepoints import diagnose_pair

    camera, n_max = inputs.camera, inputs.options.max_features
    p1, p2 = poses_from_arrays(tilt.positions, tilt.rotations)
    rng, key = _depth_range_option(inputs, p1, pf)
    try:
        tp = match_tie_points(images[0], images[1], camera=camera, pose1=p1, pose2=p2, depth_range_m=rng,
                              max_features=n_max)
    except DataError as exc:  # name the cause and a fix in job keys (the matcher's words name its parameters)
        why = diagnose_pair(images[0], images[1], camera=camera, pose1=p1, pose2=p2, depth_range_m=rng,
                            range_key=key or "options.height_range_m", names=tuple(inputs.frame_names),
                            max_features=n_max)
        raise DataError(f"stage 3 (tie points): {why or str(exc)}") from None
    return TieStage(np.asarray(tp.colrow1, float), np.asarray(tp.colrow2, float),
                    np.asarray(tp.epipolar_residual_px, float), [] if rng is None else list(rng))


def _stage_refine(inputs: ReconstructInputs, tilt: TiltStage, tie: TieStage) -> RefineStage:
    from monostereo.geometry.intersection import intersect
    from monostereo.refine import refine_poses

    camera, o = inputs.camera, inputs.options
    poses = poses_from_arrays(tilt.positions, tilt.rotations)
    # a uniform random subset (fixed seed): the adjustment's cost grows faster than linearly
    sel = fixed_subset(len(tie.colrow1), o.refine_max_points)
    c2 = tie.colrow2[sel]
    xy = _photo(camera, tie.colrow1[sel], c2)
    before = intersect(xy, poses, camera, model="optimal")
    if not o.refine:
        from monostereo.refine.priors import tilt_covariance

        ok = before.ok
        res = residuals_px(before.xyz[ok], poses[1], camera, xy[1, ok]) if ok.any() else np.zeros((0, 2))
        return RefineStage(False, tilt.alpha, tilt.alpha_sigma, tilt.positions, tilt.rotations, {"mode": "off"}, sel,
                           res, res, c2[ok], tilt_covariance(tilt.alpha_sigma))
    mode, extra, notes = _refine_setup(inputs, tilt)
    ref = refine_poses(xy, poses, camera, frame=tilt.frame, sigma_image=o.tie_sigma_px * camera.pitch_m,
                       alpha_sigma=tilt.alpha_sigma if tilt.alpha_sigma > 0 else math.inf, mode=mode, **extra)
    inl = np.asarray(ref.inliers, bool)
    both = before.ok & inl
    summary = ref.summary()
    summary["notes"] = notes + summary.get("notes", [])
    return RefineStage(True, float(ref.alpha), float(ref.alpha_sigma),
                       np.stack([q.position for q in ref.poses]), np.stack([q.rotation for q in ref.poses]),
                       {**summary, "attitude_law": inputs.attitude.law, "tie_points_used": int(len(sel))}, sel[inl],
                       residuals_px(ref.points, ref.poses[1], camera, xy[1, inl]),
                       residuals_px(before.xyz[both], poses[1], camera, xy[1, both]), c2[inl],
                       {"names": list(ref.parameter_names), "covariance": np.asarray(ref.covariance, float).tolist()})


def _refine_setup(inputs: ReconstructInputs, tilt: TiltStage) -> tuple[str, dict, list]:
    """The refinement mode, the extra keywords of ``refine_poses`` (:func:`monostereo.refine.priors.law_priors`)
    and notes for the summary.

    "follow": ``options.refine_mode`` as given, the tilt's prior the chosen reading's sigma.
    Any other law (paper §2.4): mode "eo" (switched automatically when the job leaves
    ``refine_mode`` out; an explicit "tilt" is refused when the job is loaded), the law's priors.
    """
    from monostereo.refine.priors import law_priors

    att, tr = inputs.attitude, inputs.trajectory
    notes = []
    if att.law != "follow" and not inputs.refine_mode_given:
        notes.append(f"attitude.law = {att.law!r}: the refinement adjusts frame 2's full exterior orientation "
                     "(mode 'eo'; one angle is enough only for the 'follow' law, paper §2.4)")
    return inputs.refine_mode, law_priors(att.law, tilt.frame, attitude_sigma=att.sigma, mount_sigma=att.mount_sigma,
                                          s1_sigma=tr.sigma_s1, s2_sigma=tr.sigma_s2), notes


#: Context (px) on every side of a dense tile's core: SGBM's paths carry costs across the
#: image; at 96 px a tiled SGBM equals the untiled one on all but 2e-5 of the pixels (> 0.25 px;
#: tests/test_match_tiles.py, and the DEM comparison of docs/scale.md).
DENSE_TILE_MARGIN_PX = 96

#: Smallest tile core (px) the dense stage accepts before it refuses the memory budget.
DENSE_MIN_TILE_PX = 128


@dataclass
class RunOptions:
    """How a run executes (not what it computes: the products do not depend on these, except
    through the tile size that ``memory_gb`` sets).

    ``memory_gb``: the budget of the run: the dense stage's (frames, one tile per worker with its
    rectified windows) and, from the intersect stage on, one point chunk (the records are on disk); ``workers``: a dask LocalCluster of that many worker processes (None: in this
    process); ``scheduler``: an existing dask cluster; ``progress``: the run's progress callable,
    which gets an item event per finished tile and a message with the dask dashboard's link.
    """

    memory_gb: float = 4.0
    workers: int | None = None
    scheduler: str | None = None
    progress: Progress | None = None


def _dense_range(inputs: ReconstructInputs, camera, refine: RefineStage, tie: TieStage, pf):
    """The refined poses and the dense search's depth range: the job's, or the tie points'."""
    from monostereo.match.rectify import depth_range_from_tie_points

    poses = poses_from_arrays(refine.positions, refine.rotations)
    rng, source = _depth_range_option(inputs, poses[0], pf)
    if rng is None:
        rng, source = depth_range_from_tie_points(tie.colrow1, tie.colrow2, camera, poses), "tie points"
    return poses, rng, source


class _TileCrops:
    """The work items of the dense stage, made on demand: ``(tile, left, right, mask_l, mask_r)``,
    the tile's read window of both rectified images, rectified from the original frames for
    that window alone (``match.tiles.rectify_tile``): the whole rectified pair is never made.
    With ``whole`` (the :class:`~monostereo.match.rectify.RectifiedPair` of a one-tile plan) the
    window is cut from it instead (``match.tiles.crop_pair``): the same bytes."""

    def __init__(self, geometry, images, tiles, whole=None):
        self.geometry, self.images, self.tiles, self.whole = geometry, images, tiles, whole

    def __len__(self) -> int:
        return len(self.tiles)

    def __getitem__(self, k):
        from monostereo.match.tiles import crop_pair, rectify_tile

        t = self.tiles[k]
        if self.whole is not None:
            w = self.whole
            return (t, *crop_pair(w.image1, w.image2, t), *crop_pair(w.mask1, w.mask2, t))
        return (t, *rectify_tile(self.geometry, self.images[0], self.images[1], t))


def _dense_tile_item(search, item):
    """One work item of the dense stage (top level: picklable for the dask workers)."""
    from monostereo.match.tiles import match_tile

    return match_tile(search, *item)


def _dense_worker_setup() -> None:
    """What a dask worker does once as it starts, before its first tile: the matcher's modules
    and compiled kernels (:func:`monostereo.match.tiles.warm_up`)."""
    from monostereo.match.tiles import warm_up

    warm_up()


def _stage_dense(inputs: ReconstructInputs, camera, images, refine: RefineStage, tie: TieStage, pf, *,
                 out: Path | None = None,
                 digest: str = "", run: RunOptions | None = None) -> DenseStage:
    """Dense matching on tiles of the rectified pair (each tile a work item of the executor).

    A pair of several tiles is never rectified whole: its geometry
    (``match.rectify.rectified_geometry``) sets the canvas and the search range, the grey stretch
    of each rectified image is taken over its strips (``match.tiles.TileSearch.of_frames``), and
    each tile rectifies its own read window from the original frames (:class:`_TileCrops`): the
    same windows, stretch and matches as the whole rectified pair gives. A one-tile pair is
    rectified once, whole (``match.rectify.rectify_pair``; the same bytes, at a third of the
    rectification's work). The tile core follows from ``run.memory_gb``
    (:func:`_dense_tile_plan`); a pair that fits is one tile (the untiled match). Each finished
    tile is written to ``OUT/stages/dense_tiles`` (with the digest of its inputs), so a run
    killed in this stage reruns only the tiles that had not finished.
    """
    import warnings

    from monostereo.match.dense import TERRAIN_MATCH_OPTIONS, DenseMatchWarning
    from monostereo.match.mgm import diagnose
    from monostereo.match.rectify import rectified_geometry, rectify_pair
    from monostereo.match.tiles import TileSearch, merge_tile_counts, plan_tiles
    from monostereo.pipeline.executor import InProcessExecutor, make_executor

    run = run or RunOptions()
    poses, rng, source = _dense_range(inputs, camera, refine, tie, pf)
    o = inputs.options
    rp = rectified_geometry(camera=camera, pose1=poses[0], pose2=poses[1], depth_range_m=rng)
    h, w = rp.shape
    lo, num = rp.min_disparity, rp.num_disparities
    w_frame = int(rp.camera.image_size[0])
    if num >= min(w, w_frame):
        raise DataError(
            f"the disparity search range [{lo}, {lo + num}) px ({num} disparities, from the depth range "
            f"{rng[0]:.0f}-{rng[1]:.0f} m, {source}) must be narrower than the image ({min(w, w_frame)} px): "
            "narrow options.height_range_m to "
            "the terrain actually expected"
        )
    tile_px = _dense_tile_plan(inputs, images, rp, run)
    tiles = plan_tiles((h, w), tile_px=tile_px, margin_px=DENSE_TILE_MARGIN_PX,
                       disparity_range=(lo, lo + num - 1))
    options = {"matcher": o.matcher, "block_size": int(o.dense_block_px), **TERRAIN_MATCH_OPTIONS}
    whole = None
    if len(tiles) == 1:  # one tile: rectify the pair once (per tile, every pixel is rectified three times)
        whole = rectify_pair(images[0], images[1], camera=camera, pose1=poses[0], pose2=poses[1], depth_range_m=rng)
        search = TileSearch.of_pair(whole, step_px=o.dense_step_px, options=options)
    else:
        search = TileSearch.of_frames(rp, images[0], images[1], step_px=o.dense_step_px, options=options)
    # resume at tile granularity: the tiles finished by an earlier run of the same inputs
    from monostereo.match.tiles import TileMatches

    kept = ItemRecords(out, "dense_tiles", inputs_digest("dense tiles", digest, refine.positions, refine.rotations,
                                                         list(rng), tile_px, DENSE_TILE_MARGIN_PX, o.matcher,
                                                         o.dense_block_px, o.dense_step_px), item="tile")
    total = len(tiles)
    on_disk = total > 1 and out is not None  # each finished tile is kept on disk, only its counts in memory
    done: dict[int, TileMatches] = {k: _tile_counts(v) if on_disk else v
                                    for k, v in kept.finished([t.index for t in tiles], TileMatches).items()}
    pending = [t for t in tiles if t.index not in done]

    work = [0.0, 0.0]  # the items' wall and CPU seconds

    def finished(item) -> None:
        res = item.result
        work[0] += item.seconds
        work[1] += item.cpu_seconds
        if total > 1:
            kept.save(res.index, res)
        done[res.index] = _tile_counts(res) if on_disk else res
        if on_disk:  # the executor keeps every result to return them: drop this one's matches (on disk now)
            res.colrow1 = res.colrow2 = res.confidence = None
        report(run.progress, "reconstruct", "dense", 5, len(STAGES), done=len(done), items=total)

    ex = InProcessExecutor()
    if pending and (run.workers is not None or run.scheduler is not None):
        ex = make_executor(workers=run.workers, scheduler=run.scheduler, setup=_dense_worker_setup)
    t_wall = time.perf_counter()
    with ex:
        t_map, cpu_map = time.perf_counter(), time.process_time()
        link = getattr(ex, "dashboard_link", None)
        if link:
            report(run.progress, "reconstruct", "dense", 5, len(STAGES), message=f"dask dashboard: {link}")
        if total > 1:
            report(run.progress, "reconstruct", "dense", 5, len(STAGES), done=len(done), items=total)
        ex.map(functools.partial(_dense_tile_item, search), _TileCrops(rp, images, pending, whole), on_result=finished,
               costs=[t.read_shape[0] * t.read_shape[1] for t in pending])  # the largest tiles first
        executor = ex.description
        t_end, cpu_end = time.perf_counter(), time.process_time()
    del rp, whole
    merged = merge_tile_counts([done[t.index] for t in tiles])
    if merged["n_matches"] == 0:
        raise DataError(
            f"dense matching found no valid match in the overlap (depth range {rng[0]:.0f}-{rng[1]:.0f} m from "
            f"{source}): check the frames overlap, the poses, and options.height_range_m"
        )
    diags = diagnose(merged["at_range_edge"], merged["fraction_valid"], lo, num)
    for msg in diags:
        warnings.warn(msg, DenseMatchWarning, stacklevel=2)
    info = {"count": total, "core_px": int(tile_px), "margin_px": DENSE_TILE_MARGIN_PX, "run": len(pending),
            "reused": total - len(pending), "executor": executor, "memory_gb": float(run.memory_gb),
            "items_s": work[0], "items_cpu_s": work[1], "parent_cpu_s": cpu_end - cpu_map, "map_s": t_end - t_map,
            "startup_s": t_map - t_wall}
    c1, c2, conf = _merge_tiles(tiles, done, kept, merged["n_matches"], RecordArrays(out, 5, "dense"))
    return DenseStage(c1, c2, merged["fraction_valid"], [float(rng[0]), float(rng[1])], source,
                      merged["n_rejected_lr"], conf, list(diags), info)


def _tile_counts(t):
    """A tile's record without its matches (kept on disk by ``ItemRecords``): its counts, and
    its number of matches in ``colrow1``'s place (an int)."""
    import dataclasses

    return dataclasses.replace(t, colrow1=len(t.colrow1), colrow2=None, confidence=None)


def _merge_tiles(tiles, done: dict, kept: ItemRecords, n: int, arrays: RecordArrays):
    """The tiles' matches concatenated in tile order (``match.tiles.merge_tile_matches``'s
    arrays) into the dense record's arrays, made on disk (:class:`RecordArrays`): one tile in
    memory at a time (a tile kept on disk is read back from ``kept``)."""
    from monostereo.match.tiles import TileMatches

    c1, c2 = arrays.empty("colrow1", (n, 2)), arrays.empty("colrow2", (n, 2))
    conf = arrays.empty("confidence", (n,), np.float32)
    at = 0
    for t in tiles:
        part = done[t.index]
        if isinstance(part.colrow1, int):
            part = kept.load(t.index, TileMatches)
        k = len(part.colrow1)
        c1[at:at + k], c2[at:at + k], conf[at:at + k] = part.colrow1, part.colrow2, part.confidence
        at += k
        release(part.colrow1, part.colrow2, part.confidence)
        arrays.release()
        del part
    return c1, c2, conf


def _dense_memory(frames_bytes: float, w: int, h: int, step_px, matcher: str, span: int, workers):
    """The dense stage's memory model (B): what it keeps (``frames_bytes``: the original frames;
    not the rectified pair, whose ``w`` x ``h`` canvas each tile rectifies for its own window,
    nor the matches: each finished tile's go to disk, and the record's arrays are made there,
    :func:`_merge_tiles`), the tiles in flight at once (the cores of this machine, or more
    workers if asked: the plan does not depend on how the tiles run, so 1 process or N <= cores
    workers give the same tiles and the same products bit for bit; a remote cluster's workers
    each hold one tile), the bytes per pixel of a tile's read window (the matcher's,
    :func:`monostereo.match.tiles.dense_bytes_per_pixel` for ``span`` disparities, and its two
    rectified windows, ``RECTIFIED_WINDOW_BYTES_PER_PIXEL``) and the bytes of one smallest tile
    (a ``DENSE_MIN_TILE_PX`` core, its margins and the span). Nothing grows with the canvas but
    the frames: the tiles do not shrink as the frame grows.
    Returns ``(resident, per_worker, bytes_per_pixel, smallest_tile)``."""
    import os

    from monostereo.match.tiles import RECTIFIED_WINDOW_BYTES_PER_PIXEL, dense_bytes_per_pixel

    resident = float(frames_bytes)
    per_worker = max(int(workers or 1), os.cpu_count() or 1)
    bpp = dense_bytes_per_pixel(matcher, span) + RECTIFIED_WINDOW_BYTES_PER_PIXEL
    m = DENSE_TILE_MARGIN_PX
    return resident, per_worker, bpp, bpp * (DENSE_MIN_TILE_PX + 2 * m) * (DENSE_MIN_TILE_PX + 2 * m + span)


def _dense_tile_plan(inputs: ReconstructInputs, images, rp, run: RunOptions) -> int:
    """The tile core (px) of the dense stage from the memory budget ``run.memory_gb``.

    The budget holds what the stage keeps (the frames; each tile rectifies its own window, the
    matches are on disk) and one tile per core of this machine (or per worker, when more workers
    are asked; :func:`_dense_memory`'s bytes per pixel of its read window: the core plus
    ``DENSE_TILE_MARGIN_PX`` on every side and the disparity span).

    Raises
    ------
    ConfigError
        Not even a ``DENSE_MIN_TILE_PX`` core fits: the message gives the figure needed.
    """
    from monostereo.match.tiles import tile_size_for_memory

    h, w = rp.shape
    o = inputs.options
    if not (isinstance(run.memory_gb, (int, float)) and math.isfinite(run.memory_gb) and run.memory_gb > 0):
        raise ConfigError(f"--memory-gb {run.memory_gb!r}: give a positive budget in GB, e.g. 4")
    budget = float(run.memory_gb) * 1e9
    m, span = DENSE_TILE_MARGIN_PX, rp.num_disparities
    resident, per_worker, bpp, need_tile = _dense_memory(sum(int(i.nbytes) for i in images), w, h, o.dense_step_px,
                                                         o.matcher, span, run.workers)
    item_budget = (budget - resident) / per_worker
    if item_budget < need_tile:
        need = (resident + per_worker * need_tile) / 1e9
        raise ConfigError(
            f"--memory-gb {run.memory_gb:g}: the dense stage needs at least {need:.2f} GB here (frames "
            f"{resident / 1e9:.2f} GB, and {per_worker} tile(s) of a "
            f"{DENSE_MIN_TILE_PX} px core with {m} px margins and {span} disparities at {bpp:.0f} B/px, "
            f"{need_tile / 1e9:.2f} GB each): raise --memory-gb to {math.ceil(need * 10) / 10:g} or more"
        )
    tile = tile_size_for_memory(item_budget, bytes_per_pixel=bpp, margin_px=m, disparity_span_px=span)
    return int(min(tile, max(h, w)))


#: Bytes per point of the intersect and products stages' work on one chunk (the intersection, the
#: covariance and its sensitivities, the cloud rows, float64 temporaries; measured ~1.2 kB at the
#: default options): the chunk holds ``POINT_CHUNK_SHARE`` of the budget.
POINT_CHUNK_BYTES = 2000
POINT_CHUNK_SHARE = 0.05
#: Bytes per match of the dense and intersect records on disk (dense 36, intersect 80: xyz, the
#: float32 upper-triangle covariance and sensitivity, miss, angle, flags, the shared variance):
#: made there as they are computed and read chunk by chunk, memory-mapped (not resident).
RECORD_BYTES_PER_MATCH = 116


def point_chunk(memory_gb: float) -> int:
    """Points per chunk of the intersect and products stages for a budget of ``memory_gb``:
    ``POINT_CHUNK_SHARE`` of it at ``POINT_CHUNK_BYTES`` per point, 16 384 to 4 194 304.
    The products do not depend on it (every per-point result is computed point by point, every
    per-cell sum in the order of the points).

    >>> point_chunk(4.0), point_chunk(1.0), point_chunk(0.001)
    (100000, 25000, 16384)
    """
    return int(min(max(POINT_CHUNK_SHARE * float(memory_gb) * 1e9 / POINT_CHUNK_BYTES, 16384), 4_194_304))


def _chunks(n: int, size: int):
    """Slices of ``size`` points covering ``0..n``."""
    return [slice(a, min(a + size, n)) for a in range(0, n, size)]


def _stage_intersect(inputs: ReconstructInputs, camera, refine: RefineStage, dense: DenseStage, tie: TieStage,
                     tilt_frame, chunk: int = 1 << 20, *, out: Path | None = None) -> IntersectStage:
    """Intersection and precision of the dense matches, ``chunk`` matches at a time (the same
    values as all at once: point by point; the eo bias from its fixed subset, afterwards).
    The record's per-point arrays are made on disk in ``out``'s stage folder
    (:class:`~monostereo.pipeline.stages.RecordArrays`) and the dense record read chunk by
    chunk: one chunk resident (``out`` None: in memory)."""
    from monostereo.budget.points import dense_shared_bias
    from monostereo.budget.shared import bias_subset
    from monostereo.geometry.intersection import intersect
    from monostereo.products.dem import axis_sigmas, covariance_upper

    poses = poses_from_arrays(refine.positions, refine.rotations)
    pitch = camera.pitch_m
    o = inputs.options
    F = np.asarray(tilt_frame, float)
    a_sig = refine.alpha_sigma if math.isfinite(refine.alpha_sigma) else 0.0
    sigma = o.dense_sigma_px * pitch
    min_angle = math.radians(o.min_angle_deg)
    names, C = pose_unknowns(refine.pose_covariance, refine.summary.get("mode"), a_sig)
    pf = product_frame_of(inputs, F)
    up = pf.R_object_from_local[:, 2]
    conf = getattr(dense, "confidence", None)
    n = len(dense.colrow1)
    arrays = RecordArrays(out, 6, "intersect")
    xyz, miss, angle = arrays.empty("xyz", (n, 3)), arrays.empty("miss", n), arrays.empty("angle", n)
    cov, sens = arrays.empty("covariance", (n, 6), np.float32), arrays.empty("alpha_sensitivity", (n, 3), np.float32)
    flags = arrays.empty("flags", n, np.int32)
    shared_up, counts = None, {}
    outside = None if o.height_range_m is None else np.zeros(n, bool)
    for s in released_chunks(n, chunk, arrays, dense.colrow1, dense.colrow2, conf):
        xy = _photo(camera, dense.colrow1[s], dense.colrow2[s])
        kw = {} if o.model == "rigorous" else {"sigma": sigma}
        res = intersect(xy, poses, camera, model=o.model, min_angle_rad=min_angle, **kw)
        c, sn, shared = dense_point_precision(xy, poses, camera, res, model=o.model, sigma=sigma, F=F, names=names,
                                              C=C, a_sig=a_sig, up=up, confidence=None if conf is None else conf[s])
        xyz[s], miss[s], angle[s], flags[s] = res.xyz, res.miss_distance, res.angle, res.flags
        if outside is not None:
            outside[s] = pf.outside_heights(res.xyz, o.height_range_m, axis_sigmas(c, pf.R_object_from_local)[1])
        cov[s], sens[s] = covariance_upper(c), sn
        if shared is not None:
            if shared_up is None:
                shared_up = arrays.empty("shared_variance_up", n, np.float32)
            shared_up[s] = shared.variance_up
        for k, v in res.flag_counts().items():
            counts[k] = counts.get(k, 0) + v
        del xy, res, c, sn, shared
    notes = _flag_outside_height_range(pf, xyz, outside, o.height_range_m, flags, counts)
    arrays.release()
    med = float(np.degrees(chunked_median(angle))) if isinstance(angle, np.memmap) else median_angle_deg(angle)
    if not (med >= o.min_angle_deg):
        raise DegenerateGeometryError(
            f"median intersection angle {med:.4g} deg is below options.min_angle_deg = {o.min_angle_deg:g} deg: "
            "too little parallax for heights; use frames further apart (a longer base S1-S2)"
        )
    bias = float("nan")
    if shared_up is not None:  # the sigma of the mean height: over a fixed subset of all the points
        sub = bias_subset(n)
        bias = dense_shared_bias(_photo(camera, gather(dense.colrow1, sub), gather(dense.colrow2, sub)), poses, camera,
                                 gather(xyz, sub), names=names, F=F, C=C, up=up)
    paper_index = fixed_subset(n, _PAPER_POINTS)  # only statistics are reported (IntersectStage)
    try:
        xyz_paper = paper_points(_photo(camera, gather(dense.colrow1, paper_index), gather(dense.colrow2, paper_index)),
                                 poses, camera)
    except MonostereoError:
        xyz_paper = np.full((len(paper_index), 3), np.nan)
    txy = _photo(camera, tie.colrow1, tie.colrow2)
    tie_xyz = intersect(txy, poses, camera, model=o.model).xyz
    # float32 for the covariance (upper triangle) and the sensitivity: 7 digits are plenty for sigmas
    return IntersectStage(xyz, cov, miss, angle, flags, xyz_paper, paper_index, tie_xyz, counts, med, sens, a_sig,
                          shared_up, bias, notes)


def _flag_outside_height_range(pf, xyz, outside, height_range, flags, counts) -> list[str]:
    """In place: ``FLAG_OUTSIDE_HEIGHT_RANGE`` on the points ``outside`` the job's bound when
    they are few (false matches); when they are many the bound is wrong: they are kept and the
    returned note says so (``planet.product_frame.height_range_note``)."""
    from monostereo.geometry.intersection import FLAG_OUTSIDE_HEIGHT_RANGE
    from monostereo.planet.product_frame import height_range_note

    if outside is None:
        return []
    n_out = int(outside.sum())
    h = pf.heights(xyz[outside]) if n_out else np.zeros(1)
    note = height_range_note(n_out, len(outside), height_range, (float(h.min()), float(h.max())))
    if note is not None:
        counts["outside_height_range"] = 0
        return [note]
    flags[outside] |= np.int32(FLAG_OUTSIDE_HEIGHT_RANGE)
    counts["outside_height_range"] = n_out
    return []


def _write_lonlat_dem(inputs: ReconstructInputs, chunks, count: int, spacing: float, out: Path) -> dict:
    """``dem_lonlat.tif`` + ``_sigma.tif`` of a planet-centred job: the points, spacing (as the
    meridian arc), statistics and hole filling of ``dem.tif``, on the body's IAU lon/lat grid,
    heights above its reference (sigma: the points' random sigma along the product frame's up,
    per cell as ``dem.tif``'s). ``chunks()``: a new iterator over (object points, random sigma)."""
    from monostereo.io.products import write_lonlat_dem_products
    from monostereo.products.dem import grid_lonlat_chunks

    o = inputs.options
    return write_lonlat_dem_products(out, grid_lonlat_chunks(chunks, inputs.body, count=count, spacing_m=spacing,
                                                             fill_holes=o.fill_holes_cells, step_px=o.dense_step_px,
                                                             window_px=o.dense_block_px))


def _stage_products(inputs: ReconstructInputs, camera, images, refine: RefineStage, inter: IntersectStage, pf: ProductFrame,
                    out: Path, writers, chunk: int = 1 << 20, *, scratch: Path | None = None,
                    on_grid: Callable | None = None) -> tuple[ProductsStage, dict]:
    """The DEM arrays, and every product file submitted to the executor ``writers``.

    The intersect record is read once, ``chunk`` points at a time (pass 1): its good points'
    object and product-frame coordinates, axis sigmas (``products.dem.axis_sigmas``), miss,
    angle and shared-variance inputs go to per-point arrays made on disk in ``scratch``'s
    stage folder (:class:`~monostereo.pipeline.stages.RecordArrays`, ``OUT/stages/.07_products.arrays``,
    removed when the run ends, also on a failure; ``scratch`` None: in memory), and the box and ground
    pixel (the grid, the LAS offsets) come from them. The later passes read those arrays in
    the same chunks: the DEM's per-cell sums (:class:`~monostereo.products.dem.DemAccumulator`),
    the random sigma's (:class:`~monostereo.products.dem.CellSigmaAccumulator`, its per-point
    values kept for the lon/lat DEM's four passes), each cloud writer's own pass
    (:func:`~monostereo.io.cloud.write_cloud_chunks`). Nothing per point is computed twice,
    and every function sees the arrays it saw when each pass recomputed them (the same chunks,
    values and order), so the products are the same bit for bit; every per-cell sum is added
    in the order of the points, so they do not depend on ``chunk``.

    ``on_grid(grid)`` is called once the DEM's grid is known (the report's truth DEM is read
    meanwhile: :class:`_ReportPrefetch`).

    Returns the record (its ``paths`` are filled by :func:`_finish_products`) and the futures
    of the writers: the caller joins them (before it saves the record) so that the files are
    written while the next stage works. Each file is written atomically.
    """
    from monostereo.budget.shared import SharedSums
    from monostereo.io.cloud import write_cloud_chunks
    from monostereo.io.products import write_dem_products
    from monostereo.products.dem import (CellSigmaAccumulator, DemAccumulator, GridSpec, dem_precision_figures,
                                         dem_slope, nice_spacing, point_random_sigma, without_outlier_cells)

    poses = poses_from_arrays(refine.positions, refine.rotations)
    n = len(inter.flags)
    parts = _chunks(n, chunk)
    R = pf.R_object_from_local
    outs, o = inputs.outputs, inputs.options
    eo = getattr(inter, "shared_variance_up", None) is not None  # mode "eo": every pose unknown's part

    # the good points' per-point values, in the order of the points (rows 0 .. n_ok of arrays sized for all n)
    arrays = RecordArrays(scratch, 7, "products")
    c_pts, c_x = arrays.empty("object_xyz", (n, 3)), arrays.empty("local_xyz", (n, 3))
    c_sz, c_sig = arrays.empty("sigma_z", n), arrays.empty("axis_sigmas", (n, 3), np.float32)
    c_miss, c_angle = arrays.empty("miss", n, np.float32), arrays.empty("angle", n, np.float32)
    c_var = arrays.empty("shared_variance_up", n, np.float32) if eo else arrays.empty("alpha_sensitivity", (n, 3),
                                                                                        np.float32)
    c_sr = arrays.empty("random_sigma", n)
    spans = []  # per chunk of the record: its good points' rows in those arrays

    def take(a, s, m):  # the good points (mask m) of the chunk s of a per-point array
        v = rows(a, s)
        return v if m is None else v[m]

    lo, hi, n_ok = np.full(3, np.inf), np.full(3, -np.inf), 0
    for s in parts:  # pass 1: the good points (flag 0, finite), the box (the grid, the LAS offsets)
        pts = rows(inter.xyz, s)
        m = (rows(inter.flags, s) == 0) & np.all(np.isfinite(pts), axis=1)
        m = None if m.all() else m
        if m is not None:
            pts = pts[m]
        x = pf.local_from_object(pts)
        sig, sz = axis_sigmas(take(inter.covariance, s, m), R)
        a, b = n_ok, n_ok + len(x)
        spans.append(slice(a, b))
        c_pts[a:b], c_x[a:b], c_sz[a:b], c_sig[a:b] = pts, x, sz, sig
        c_miss[a:b], c_angle[a:b] = take(inter.miss, s, m), take(inter.angle, s, m)
        c_var[a:b] = take(inter.shared_variance_up if eo else inter.alpha_sensitivity, s, m)
        n_ok = b
        if len(x):
            lo = np.minimum(lo, [x[:, k].min() for k in range(3)])
            hi = np.maximum(hi, [x[:, k].max() for k in range(3)])
        arrays.release()
        del pts, x, sig, sz
    if n_ok < 3:
        raise DataError(f"only {n_ok} points passed the intersection checks (flags {inter.flag_counts}): "
                        "no products can be made; check the poses and the matches")
    futures: dict = {}
    # the writers are independent: the clouds (the longest: LAS 0.6 s, PLY 0.5 s on the 2048 px
    # scene) start first, each with its own pass over the chunks, while this thread grids the DEM
    if outs.cloud:
        def cloud_chunks():
            for g in spans:
                yield rows(c_x, g), {"sigma": rows(c_sig, g), "miss": rows(c_miss, g), "angle": rows(c_angle, g)}

        for key in outs.cloud_formats:  # las, laz (io.cloud.LasStream compresses by the name), ply
            futures[key] = writers.submit(write_cloud_chunks, out / f"cloud.{key}", cloud_chunks(), lo=lo, hi=hi,
                                          count=n_ok, crs=pf.crs)
    if o.dem_spacing_m is not None:
        spacing = float(o.dem_spacing_m)
    else:  # two ground pixels (x the dense step), rounded up to 1, 2, 2.5, 5 x 10^k m (the points of ground_pixel's
        # own subsample of the good points: every step-th, in their order)
        step = max(1, n_ok // 100_000)
        spacing = nice_spacing(2.0 * o.dense_step_px * ground_pixel(camera, poses[0],
                                                                    rows(c_pts, slice(0, n_ok, step))))
    grid = GridSpec.from_bounds(lo[0], lo[1], hi[0], hi[1], spacing)
    if on_grid is not None:
        on_grid(grid)
    acc = DemAccumulator(grid, weighted=True)
    for g in spans:  # pass 2: the DEM's sums
        acc.add(rows(c_x, g), np.maximum(rows(c_sz, g), 1e-6))
    dem = acc.dem(fill_holes=0 if o.clean_dem else o.fill_holes_cells)
    del acc
    if o.clean_dem:
        dem = without_outlier_cells(dem, fill_holes=o.fill_holes_cells)
    # the shared part (issue 12): common to all points (a bias with a known sigma); the rest is random
    shared = SharedSums(inter.alpha_sigma, R[:, 2])
    slope, cells = dem_slope(dem), CellSigmaAccumulator(dem.grid, dem.z.shape)
    for g in spans:  # pass 3: the points' random sigma (the slopes of the DEM's heights), its per-cell sums
        x, sz, pts, v = rows(c_x, g), rows(c_sz, g), rows(c_pts, g), rows(c_var, g)
        var = shared.add(v) if eo else shared.add_tilt(v)
        sr = point_random_sigma(dem, x, sz, var, base_to_depth(pts, *poses), sigma_px=o.dense_sigma_px,
                                window_px=o.dense_block_px, slope=slope)
        c_sr[g] = sr
        cells.add(x, sr, 1.0 / np.maximum(sz, 1e-6) ** 2)  # (weighted as the DEM)
        release(c_sr)
    dem = cells.dem(dem, step_px=o.dense_step_px, window_px=o.dense_block_px)
    jobs: dict[str, Callable[[], object]] = {}
    if outs.dem_lonlat and inputs.trajectory.frame == "body_fixed":  # the longest of these first
        def lonlat_chunks():
            return ((rows(c_pts, g), rows(c_sr, g)) for g in spans)

        jobs["dem_lonlat"] = lambda: _write_lonlat_dem(inputs, lonlat_chunks, n_ok, spacing, out)
    if outs.dem:
        jobs["dem"] = lambda: write_dem_products(out, dem, crs=pf.crs)
    if outs.ortho:
        from monostereo.io.products import write_orthoimage
        from monostereo.products.ortho import orthoimage

        def to_pixels(pts):
            obj = pf.object_from_local(pts)
            return camera.pixel_from_photo(project(obj, poses[0], camera))

        jobs["ortho"] = lambda: write_orthoimage(out / "ortho.tif", orthoimage(images[0], dem, None, to_pixels),
                                                 dem.grid, crs=pf.crs)
    if outs.hillshade:
        from monostereo.io.products import write_hillshade_png

        jobs["hillshade"] = lambda: write_hillshade_png(out / "hillshade.png", dem.z, dem.spacing)
    futures.update({k: writers.submit(fn) for k, fn in jobs.items()})
    bias = float(inter.shared_bias_sigma) if eo else shared.bias_sigma()
    rec = ProductsStage(dem.grid.x_min, dem.grid.y_max, dem.grid.spacing, dem.z, dem.sigma,
                        dem.count.astype(np.int32), {}, n_ok, predicted_bias_sigma_m=bias,
                        **dem_precision_figures(dem.sigma, np.empty(0), shared_rms=shared.rms()))
    return rec, futures


class _HashingWriters:
    """The product writers' executor, each job followed (in its thread) by the SHA-256 of the files
    it returns (a path, or a dict of paths) for the output folder's commit
    (:meth:`~monostereo.io.atomic.OutputFolder.digest`): hashed while the report renders, not after it."""

    def __init__(self, writers, folder):
        self.writers, self.folder = writers, folder

    def submit(self, fn, *args, **kwargs):
        return self.writers.submit(self._then_digest, fn, args, kwargs)

    def _then_digest(self, fn, args, kwargs):
        written = fn(*args, **kwargs)
        for p in (written.values() if isinstance(written, dict) else [written]):
            try:
                self.folder.digest(p)
            except (OSError, ValueError):  # pragma: no cover - not in the run folder, or gone: the commit hashes it
                pass
        return written


def _finish_products(rec: ProductsStage, futures: dict) -> None:
    """Wait for the writers of :func:`_stage_products` (re-raising the first error, in the
    summary's order) and put their paths first in ``rec.paths``."""
    written = {k: futures[k].result() for k in ("dem", "dem_lonlat", "las", "laz", "ply", "ortho", "hillshade")
               if k in futures}
    paths: dict[str, str] = {}
    for k, w in written.items():
        if isinstance(w, dict):
            paths.update({name: str(p) for name, p in w.items()})
        else:
            paths[k] = str(w)
    for k in futures:  # the driver's (tiepoints_csv), after the stage's own
        if k not in written:
            rec.paths[k] = str(futures[k].result())
    extra = dict(rec.paths)  # e.g. tiepoints_csv, written by the driver
    rec.paths.clear()
    rec.paths.update({**paths, **extra})


def _write_tie_observations(inputs: ReconstructInputs, camera, tie: TieStage, out: Path) -> str:
    from monostereo.io.observations import write_observations

    xy = _photo(camera, tie.colrow1, tie.colrow2)
    ids = [f"t{k + 1}" for k in range(xy.shape[1])]
    return str(write_observations(out / "tiepoints.csv", xy, ids, inputs.frame_names, camera=camera, units="px"))


def _dem_of(rec: ProductsStage):
    from monostereo.products.dem import Dem, GridSpec

    h, w = rec.z.shape
    grid = GridSpec(rec.x_min, rec.y_max, rec.spacing, w, h)
    return Dem(grid, rec.z, rec.sigma, rec.count, np.full(rec.z.shape, np.nan), np.zeros(rec.z.shape, bool),
               weighted=True, n_points=rec.n_points)


def _evaluate(inputs: ReconstructInputs, tilt, refine, inter, prod, pf,
              prefetch: "_ReportPrefetch | None" = None) -> tuple[dict, np.ndarray | None]:
    """Truth comparisons (only with [truth]; :func:`monostereo.evaluate.pair.evaluate_pair`) and
    the predicted precision; the truth DEM (the part under the DEM, + 2 cells) read here, or
    taken from ``prefetch`` when it read the same part."""
    from monostereo.evaluate.pair import evaluate_pair

    truth, dem = inputs.truth, _dem_of(prod)
    t = None
    if truth is not None and truth.dem_path is not None:
        from monostereo.io.products import read_dem

        early = None if prefetch is None else prefetch.truth
        if early is not None and early[0] == dem.grid.bounds:
            t = early[1].result()
        else:
            t = read_dem(truth.dem_path, bounds=dem.grid.bounds, georeferenced=True)
    predicted = {key: getattr(prod, key) for key in ("predicted_sigma_z_m", "predicted_systematic_sigma_z_m",
                                                     "predicted_bias_sigma_m", "predicted_sigma_z_rms_m")}
    pi = np.asarray(inter.paper_index)  # the paper model's subset only (the record is not read whole)
    return evaluate_pair(alphas=tilt.alphas, refined_alpha=refine.alpha, refined_sigma=refine.alpha_sigma,
                         frame=tilt.frame, xyz=gather(inter.xyz, pi), xyz_paper=inter.xyz_paper,
                         paper_index=np.arange(len(pi)), flags=gather(inter.flags, pi), pf=pf, camera=inputs.camera,
                         poses=poses_from_arrays(refine.positions, refine.rotations), dem=dem, predicted=predicted,
                         true_tilt=None if truth is None else truth.tilt,
                         true_poses=None if truth is None else truth.poses,
                         truth_grid=None if t is None else t.grid, truth_z=None if t is None else t.z)


def _budget(inputs: ReconstructInputs, tilt: TiltStage, inter: IntersectStage, pf: ProductFrame,
            scratch: Path | None = None):
    """The error budget of the trajectory-only tilt at the reconstructed points (:func:`monostereo.budget.points.pair_budget`);
    a memory-mapped record's sample chunk by chunk (:func:`_budget_sample`, in a folder of ``scratch``)."""
    tr = inputs.trajectory
    sample = None
    if isinstance(inter.xyz, np.memmap) and scratch is not None:
        import tempfile

        with tempfile.TemporaryDirectory(prefix=".budget-", dir=scratch) as tmp:
            sample = _budget_sample(inter, pf, Path(tmp))
    return pair_budget(inputs.camera, poses_from_arrays(tilt.positions, tilt.rotations), tr.s1, tr.d, tr.s2,
                       sigma_s1=tr.sigma_s1, sigma_d=tr.sigma_d, sigma_s2=tr.sigma_s2,
                       image_sigma_px=inputs.options.dense_sigma_px, method=tilt.method, xyz=inter.xyz,
                       flags=inter.flags, origin=pf.origin, R_object_from_local=pf.R_object_from_local,
                       mu=tr.mu, times=tr.times, sample=sample)


def _budget_sample(inter: IntersectStage, pf: ProductFrame, scratch: Path, chunk: int = 1 << 20) -> np.ndarray:
    """:func:`monostereo.budget.points.budget_sample` of the intersect record, ``chunk`` points at
    a time, with its kernels (the same points bit for bit: tests/test_reconstruct_disk_records.py):
    the good points' product-frame x, y go to a file in ``scratch`` (16 B each), their medians
    by :func:`~monostereo.pipeline.stages.chunked_median` (``np.median``'s), then a pass for the
    good point nearest them (the first of equals) and one for the regular subsample."""
    from monostereo.budget.points import BUDGET_POINTS, _good_local_xy, _nearest

    xyz, flags = inter.xyz, inter.flags
    R2 = np.ascontiguousarray(np.asarray(pf.R_object_from_local, float)[:, :2])
    origin = np.asarray(pf.origin, float)
    parts = _chunks(len(flags), chunk)

    def good(s):  # the chunk's good points: their row indices (in the chunk) and x, y
        return _good_local_xy(np.ascontiguousarray(rows(xyz, s)), np.ascontiguousarray(rows(flags, s)), origin, R2)

    path, counts = scratch / "xy.f8", []
    with open(path, "wb") as fh:
        for s in parts:
            _, v = good(s)
            fh.write(v.tobytes())
            counts.append(len(v))
    m = sum(counts)
    if m == 0:
        raise DataError("no point with flag 0 for the error budget")
    xy = np.memmap(path, dtype=np.float64, mode="r", shape=(m, 2))
    cx, cy = chunked_median(xy[:, 0]), chunked_median(xy[:, 1])
    best = None  # (rank among the good points, its x, y)
    for a in range(0, m, chunk):
        v = rows(xy, slice(a, min(a + chunk, m)))
        k = _nearest(v, cx, cy)
        if best is None or _nearest(np.array([best[1], v[k]]), cx, cy) == 1:  # strictly nearer (numba's distance)
            best = (a + k, v[k].copy())
    del xy
    step, ref_rank, seen, ref, picked = max(1, m // BUDGET_POINTS), best[0], 0, None, []
    for s, c in zip(parts, counts):
        if c == 0:
            continue
        idx, _ = good(s)
        ranks = seen + np.arange(c)
        pts = rows(xyz, s)
        picked.append(pts[idx[ranks % step == 0]])
        if seen <= ref_rank < seen + c:
            ref = pts[idx[ref_rank - seen]][None, :]
        seen += c
    return np.concatenate([ref, *picked])


#: The modules of the products and report stages that the earlier stages do not import.
_LATER_MODULES = ("matplotlib.figure", "matplotlib.backends.backend_agg", "matplotlib.image", "laspy", "plyfile",
                  "monostereo.io.cloud", "monostereo.io.products", "monostereo.evaluate.pair",
                  "monostereo.report.reconstruction")


def _import_modules(names) -> None:
    import importlib

    for name in names:
        importlib.import_module(name)


@contextlib.contextmanager
def _removed_after(path: Path):
    """A context that removes the folder ``path`` when it closes (also on an error)."""
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


class _ReportPrefetch:
    """Work of the report stage started early, on two side threads, while the products stage
    runs: the error budget (:func:`_budget`: it reads only the intersect record) as soon as that
    record exists, the truth DEM's part under the DEM (:func:`~monostereo.io.products.read_dem`)
    once the DEM's grid is known. The report takes their results (the same values it would
    compute: nothing depends on when). Used as a context: closing cancels what has not started
    and waits for the rest."""

    def __init__(self):
        self._ex = None
        self.budget = None  # Future of _budget
        self.truth = None  # (bounds, Future of read_dem)

    def __enter__(self) -> "_ReportPrefetch":
        return self

    def __exit__(self, *exc) -> None:
        if self._ex is not None:
            self._ex.shutdown(wait=True, cancel_futures=True)

    def _submit(self, fn, *args, **kw):
        if self._ex is None:
            from concurrent.futures import ThreadPoolExecutor

            self._ex = ThreadPoolExecutor(max_workers=2, thread_name_prefix="reconstruct-report")
        return self._ex.submit(fn, *args, **kw)

    def warm_up(self) -> None:
        """Import the modules the products and report stages use (:data:`_LATER_MODULES`; matplotlib
        alone ~0.6 s) on a side thread, meanwhile."""
        self._submit(_import_modules, _LATER_MODULES)

    def start_budget(self, inputs: ReconstructInputs, tilt, inter, pf, scratch: Path) -> None:
        self.budget = self._submit(_budget, inputs, tilt, inter, pf, scratch)

    def start_truth(self, inputs: ReconstructInputs, grid) -> None:
        truth = inputs.truth
        if truth is not None and truth.dem_path is not None:
            from monostereo.io.products import read_dem

            bounds = grid.bounds
            self.truth = (bounds, self._submit(read_dem, truth.dem_path, bounds=bounds, georeferenced=True))


def _stage_report(inputs: ReconstructInputs, images, tilt, tie, refine, dense, inter, prod, pf, out: Path,
                  timings: dict, prefetch: "_ReportPrefetch | None" = None) -> ReportStage:
    from monostereo.report.reconstruction import ReportInputs, pair_notes, pair_summary, write_report

    ev, truth_on_grid = _evaluate(inputs, tilt, refine, inter, prod, pf, prefetch)
    try:
        early = None if prefetch is None else prefetch.budget
        budget = early.result() if early is not None else _budget(inputs, tilt, inter, pf, out)
        bsum, table = budget.summary(), budget.report_table()
        first = (f"Error budget of the trajectory-only tilt ({tilt.method}), image sigma "
                 f"{inputs.options.dense_sigma_px:g} px: dominant source {budget.dominant_source}.")
    except MonostereoError as exc:
        bsum, table, first = {"error": str(exc)}, None, f"error budget omitted: {exc}"
    if not inputs.outputs.report:
        return ReportStage(ev, bsum, "")
    tilt_rad, tilt_sigma = dict(tilt.alphas), dict(tilt.sigmas)
    if refine.refined:
        tilt_rad["refined"], tilt_sigma["refined"] = refine.alpha, refine.alpha_sigma
    rep = write_report(out, ReportInputs(
        title="monostereo reconstruction", summary=pair_summary(inputs.frame_names, tilt, tie, refine, dense, inter,
                                                                prod, timings),
        notes=[first, *pair_notes(tilt, dense, prod)], frames=images, frame_names=inputs.frame_names,
        tilt_rad=tilt_rad, tilt_truth_rad=ev.get("tilt_truth_rad"), tilt_sigma_rad=tilt_sigma,
        residuals_px=refine.residuals_px, residuals_before_px=refine.residuals_before_px,
        residual_colrow=refine.residual_colrow, residual_frame=1, dem=_dem_of(prod), truth_dem=truth_on_grid,
        budget=table))
    return ReportStage(ev, bsum, str(rep.html))


# ----------------------------------------------------------------------------------------
# what each stage reads (the resume reruns every stage whose inputs changed)
# ----------------------------------------------------------------------------------------
#: The job keys each stage reads ("section" or "section.key"); each stage's digest also
#: chains the digest of the stage before it (whose record it reads). An ``options`` key not
#: named here (a new one) counts as read by stages 3-8.
STAGE_INPUTS: dict[str, tuple[str, ...]] = {
    "load": ("camera", "frames"),
    "tilt": ("frames", "trajectory", "planet", "attitude"),
    "tiepoints": ("camera", "options.height_range_m", "options.depth_range_m", "options.max_features"),
    "refine": ("camera", "attitude", "options.refine", "options.refine_mode", "options.refine_max_points",
               "options.tie_sigma_px"),
    "dense": ("options.height_range_m", "options.depth_range_m", "options.dense_step_px", "options.dense_block_px"),
    "intersect": ("options.model", "options.min_angle_deg", "options.dense_sigma_px"),
    "products": ("outputs", "options.dem_spacing_m", "options.dense_step_px", "options.fill_holes_cells"),
    "report": ("truth", "options.dense_sigma_px"),
}


def stage_digests(job: ReconstructJob) -> dict[str, str]:
    """The digest of the inputs of every stage (:data:`STAGE_INPUTS`, chained), by name.

    Files are digested by content: the frames (stage 1), the attitude table (stage 2), the
    truth DEM (stage 8); the ephemeris/TLE enter through the resolved trajectory values."""
    dump = job.model_dump(mode="json")
    named = {k.split(".", 1)[1] for keys in STAGE_INPUTS.values() for k in keys if k.startswith("options.")}
    unnamed = sorted(set(dump.get("options", {})) - named)
    extra = {"load": [file_digest(p) for p in job.image_paths]}
    if job.attitude.table:
        extra["tilt"] = [file_digest(job.resolve(job.attitude.table))]
    if job.truth is not None and job.truth.dem:
        extra["report"] = [file_digest(job.resolve(job.truth.dem))]
    parts = {}
    for k, name in STAGES:
        keys = {}
        for key in STAGE_INPUTS[name]:
            sec, _, sub = key.partition(".")
            v = dump.get(sec)
            keys[key] = v.get(sub) if sub and isinstance(v, dict) else v
        if k >= 3:
            keys.update({f"options.{u}": dump["options"][u] for u in unnamed})
        parts[name] = [keys, extra.get(name, [])]
    return chained_digests(STAGES, parts)


#: Files the report stage writes (a resume from stage 8 carries the other products over).
_REPORT_FILES = ("report.html", "figures", "summary.json")


# ----------------------------------------------------------------------------------------
# the driver
# ----------------------------------------------------------------------------------------
@dataclass
class ReconstructionResult:
    """What :func:`reconstruct` did.

    Attributes
    ----------
    out_dir : Path
    summary : dict
        JSON-ready: tilt by method, refined alpha and sigma, counts, products, timings,
        predicted precision, and (with ``[truth]``) the evaluation.
    records : dict
        Stage name -> its record (dataclass of arrays).
    """

    out_dir: Path
    summary: dict
    records: dict = field(default_factory=dict, repr=False)


ProgressFn = Progress  # progress(ProgressEvent): pipeline.stages


def reconstruct(job, out_dir, *, start: int = 1, progress: ProgressFn | None = None, overwrite: bool = False,
                memory_gb: float = 4.0, workers: int | None = None, scheduler: str | None = None) -> ReconstructionResult:
    """Run the reconstruction stages ``start`` .. 8 (earlier stages are read from ``OUT/stages``).

    Parameters
    ----------
    job : ReconstructJob or path
        The job (:func:`monostereo.io.reconstruct_job.load_reconstruct_job`).
    out_dir : path
        Output folder (created): products, report, ``stages/``.
    start : int
        First stage to run (1-8); the records of stages ``< start`` must exist. A stage
        before ``start`` whose inputs changed since its record was written (the digests of
        :func:`stage_digests`) is rerun, with every stage after it; the summary names the
        stages reused and rerun.
    progress : callable, optional
        ``progress(ProgressEvent)`` (:mod:`monostereo.pipeline.stages`) when a stage starts
        and when it ends (``seconds``: its duration), an item event per finished dense tile
        (``done``/``items``) and a message with the dask dashboard's link.
    overwrite : bool
        Accept an output folder holding files reconstruct did not write
        (:class:`monostereo.io.atomic.OutputFolder`; they are left alone).
    memory_gb : float
        Memory budget (GB) of the run: it sets the dense stage's tile size (:class:`RunOptions`)
        and the point chunk of the intersect and products stages (:func:`point_chunk`); a budget
        that cannot hold one tile is refused before any work, with the figure needed. The
        per-point records (:data:`RECORD_BYTES_PER_MATCH` each) are on disk, read chunk by
        chunk. The interpreter and its libraries (~0.2 GB) come on top (docs/scale.md).
    workers : int, optional
        Run the dense tiles on a dask.distributed LocalCluster of this many worker processes
        (default: in this process). The results are the same bit for bit.
    scheduler : str, optional
        ``tcp://host:port`` of an existing dask cluster (workers that see the same files).

    Returns
    -------
    ReconstructionResult

    Raises
    ------
    ConfigError
        A bad job or ``start``.
    DataError
        Unreadable or mismatched frames, too few matches, missing stage records.
    DegenerateGeometryError
        Too little parallax (the intersection angle is named), bad trajectory points.
    """
    if not isinstance(job, ReconstructJob):
        job = load_reconstruct_job(job)
    check_start(start, STAGES)
    out = Path(out_dir)
    from monostereo.io.atomic import OutputFolder
    from monostereo.io.jobfile import camera_from_config

    camera = camera_from_config(job.camera)
    if camera.pixel_pitch is None or camera.image_size is None:
        raise ConfigError("camera.pixel_pitch_um and camera.image_size_px are required to match images")
    if job.truth is not None and job.truth.dem and not job.resolve(job.truth.dem).is_file():
        raise ConfigError(f"truth.dem = {job.truth.dem!r}: file {str(job.resolve(job.truth.dem))!r} does not exist; "
                          "check the path (relative to the job file) or remove the key")
    check_station_order(job)
    inputs = reconstruct_inputs(job, camera)  # the job as typed SI inputs, once: the stages read these
    run = RunOptions(memory_gb, workers, scheduler, progress)
    _check_run_options(inputs, camera, run)
    with OutputFolder(out, command="reconstruct", overwrite=overwrite, internal=("stages",)) as folder:
        return _run_stages(job, inputs, out, folder, start, progress, run)


def _check_run_options(inputs: ReconstructInputs, camera, run: RunOptions) -> None:
    """Refuse, before any stage, a budget that cannot hold the frames and one smallest tile."""
    if isinstance(run.memory_gb, bool) or not isinstance(run.memory_gb, (int, float)) or not (
            math.isfinite(run.memory_gb) and run.memory_gb > 0):
        raise ConfigError(f"--memory-gb {run.memory_gb!r}: give a positive budget in GB, e.g. 4")
    if run.workers is not None and (isinstance(run.workers, bool) or not isinstance(run.workers, int) or run.workers < 1):
        raise ConfigError(f"--workers {run.workers!r}: give a positive number of worker processes, e.g. 2")
    if run.workers is not None and run.scheduler is not None:
        raise ConfigError(f"--workers {run.workers} with --scheduler {run.scheduler}: an existing cluster brings its "
                          "own workers; give one of them")
    if run.scheduler is not None and not str(run.scheduler).startswith(("tcp://", "tls://", "inproc://", "ws://")):
        raise ConfigError(f"--scheduler {run.scheduler!r}: give the scheduler's address, e.g. tcp://10.0.0.5:8786")
    w, h = camera.image_size
    # at most 16-bit frames, 16 disparities: a lower bound of the stage's own figure
    resident, per_worker, _, tile = _dense_memory(2.0 * w * h * 2, w, h, inputs.options.dense_step_px,
                                                  inputs.options.matcher, 16, run.workers)
    need = resident + per_worker * tile
    if need > run.memory_gb * 1e9:
        raise ConfigError(
            f"--memory-gb {run.memory_gb:g}: a {w} x {h} px pair needs at least {need / 1e9:.2f} GB in the dense stage "
            f"(frames {resident / 1e9:.2f} GB, one smallest tile per worker): raise "
            f"--memory-gb to {math.ceil(need / 1e8) / 10:g} or more"
        )
    # from the intersect stage on the run holds one point chunk (point_chunk: POINT_CHUNK_SHARE of the budget) and the
    # frames: the per-point records are on disk (pipeline.stages.RecordArrays), whatever the number of matches


#: The record dataclass of every stage.
_RECORDS = {"load": LoadStage, "tilt": TiltStage, "tiepoints": TieStage, "refine": RefineStage, "dense": DenseStage,
            "intersect": IntersectStage, "products": ProductsStage, "report": ReportStage}


def _run_stages(job, inputs: ReconstructInputs, out: Path, folder, start: int, progress,
                run: RunOptions | None = None) -> ReconstructionResult:
    """The stages of :func:`reconstruct` on the one stage runner (:class:`~monostereo.pipeline.stages.StageRunner`)
    inside its locked output folder: records in ``OUT/stages``, products in the run folder,
    switched in at the end.

    The records are written by the runner's background thread, in stage order (a record is
    never on disk without those of the stages before it), while the next stage computes (the
    intersect record is 250 MB, 0.1-0.4 s). The product files are written by the runner's two
    file writers while the report renders (it reads only the records): the products record is
    saved once they are all complete (each file is atomic), just before the report's, so that a
    crash before leaves no products record (``--from 7`` redoes it).
    """
    camera = inputs.camera
    run_opts = run or RunOptions(progress=progress)
    digests = stage_digests(job)
    prod_dir = folder.run_dir
    with StageRunner(out, command="reconstruct", stages=STAGES, classes=_RECORDS, digests=digests, start=start,
                     progress=progress, writers=2) as runner, _ReportPrefetch() as prefetch, \
            _removed_after(array_dir(out, 7, "products")):  # the products stage's per-point scratch, even on failure
        if runner.start > 7:  # the products stage is reused: its files come over unchanged
            prev = folder.previous or {"files": {}}
            folder.carry(f for f in prev["files"] if f.split("/", 1)[0] not in _REPORT_FILES)
        images = None if runner.start == 1 else read_frames(inputs)

        def _load():
            nonlocal images
            rec, images = _stage_load(inputs)
            return rec

        runner.run("load", _load)
        tilt = runner.run("tilt", lambda: _stage_tilt(inputs))
        pf = product_frame_of(inputs, tilt.frame)
        tie = runner.run("tiepoints", lambda: _stage_tiepoints(inputs, images, tilt, pf))
        ref = runner.run("refine", lambda: _stage_refine(inputs, tilt, tie))
        dense = runner.run("dense", lambda: _stage_dense(inputs, camera, images, ref, tie, pf, out=out,
                                                         digest=digests["dense"], run=run_opts))
        chunk = point_chunk(run_opts.memory_gb)
        if runner.start <= 7:  # the modules of the products and report stages, imported while stage 6 intersects (after
            prefetch.warm_up()  # the dense stage: their ~30 MB do not add to its peak)
        inter = runner.run("intersect", lambda: _stage_intersect(inputs, camera, ref, dense, tie, tilt.frame, chunk,
                                                                 out=out))
        product_files: dict = {}  # writer -> future, of the products stage run here
        if "products" in runner.rerun:  # the report's budget meanwhile (it reads only the intersect record)
            prefetch.start_budget(inputs, tilt, inter, pf, prod_dir)

        hashing = _HashingWriters(runner.writers, folder)

        def _products():
            rec, files = _stage_products(inputs, camera, images, ref, inter, pf, prod_dir, hashing, chunk, scratch=out,
                                         on_grid=lambda grid: prefetch.start_truth(inputs, grid))
            product_files.update(files)
            if inputs.outputs.observations:
                product_files["tiepoints_csv"] = hashing.submit(_write_tie_observations, inputs, camera, tie, prod_dir)
            return rec

        prod = runner.run("products", _products, save=False)  # saved when its files are complete (below)
        rep = runner.run("report", lambda: _stage_report(inputs, images, tilt, tie, ref, dense, inter, prod, pf,
                                                         prod_dir, runner.timings, prefetch), save=False)
        if "products" in runner.rerun:  # join the product writers; the time waited counts for the products
            t0 = time.perf_counter()
            _finish_products(prod, product_files)
            prod.paths.update({key: str(folder.final_path(v)) for key, v in prod.paths.items()})
            runner.save("products", prod)
            runner.timings["products"] += time.perf_counter() - t0
        if rep.report:
            rep.report = str(folder.final_path(rep.report))
        runner.save("report", rep)
    if runner.start <= 5:  # the dense record is on disk: its tiles are no longer needed for a resume
        ItemRecords(out, "dense_tiles", "").clear()
    summary = _summary(job, runner.records, runner.timings, out)
    summary.update(runner.summary())
    summary["run_id"] = folder.run_id
    import json

    from monostereo.io.atomic import atomic_write_text
    from monostereo.pipeline.stages import json_ready

    atomic_write_text(prod_dir / "summary.json", json.dumps(json_ready(summary), indent=2, allow_nan=False))
    folder.commit(stages_reused=runner.reused, stages_rerun=runner.rerun)
    return ReconstructionResult(out, summary, runner.records)


def _summary(job, r: dict, timings: dict, out: Path) -> dict:
    tilt, tie, ref, dense, inter, prod, rep = (r[k] for k in ("tilt", "tiepoints", "refine", "dense", "intersect",
                                                              "products", "report"))
    return {
        "out_dir": str(out),
        "frames": job.frame_names,
        "tilt_method": tilt.method,
        "tilt_rad": dict(tilt.alphas),
        "tilt_sigma_rad": dict(tilt.sigmas),
        "tilt_unavailable": dict(tilt.errors),
        "refined": ref.refined,
        "alpha_rad": ref.alpha,
        "alpha_sigma_rad": ref.alpha_sigma,
        "refinement": ref.summary,
        "tie_points": int(len(tie.colrow1)),
        "dense_matches": int(len(dense.colrow1)),
        "dense_fraction_valid": dense.fraction_valid,
        # the tile plan only: how the tiles ran (executor, reused, seconds) is in the dense record,
        # so that a resumed or distributed run writes the same summary.json as a plain one
        "dense_tiles": {k: v for k, v in (getattr(dense, "tiles", None) or {}).items()
                        if k in ("count", "core_px", "margin_px", "memory_gb")} or None,
        "depth_range_m": dense.depth_range_m,
        "depth_range_source": dense.depth_range_source,
        "points": prod.n_points,
        "flags": inter.flag_counts,
        "median_angle_deg": inter.median_angle_deg,
        "dem_shape": list(prod.z.shape),
        "dem_spacing_m": prod.spacing,
        "predicted_sigma_z_m": prod.predicted_sigma_z_m,
        "predicted_systematic_sigma_z_m": prod.predicted_systematic_sigma_z_m,
        "predicted_bias_sigma_m": prod.predicted_bias_sigma_m,
        "predicted_sigma_z_rms_m": prod.predicted_sigma_z_rms_m,
        "tilt_choice": tilt.reason,
        "tilt_model_sigma_rad": dict(tilt.model_sigmas),
        "warnings": list(tilt.warnings) + list(getattr(inter, "notes", []) or []),
        "products": prod.paths,
        "report": rep.report,
        "budget": rep.budget,
        "evaluation": rep.evaluation,
        "timings_s": timings,
    }
