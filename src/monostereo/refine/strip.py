"""The a-priori poses of a strip and its block adjustment set-up: priors, sub-strips, tracks.

:func:`strip_priors` turns the strip's trajectory (the ephemeris at the frames' times, the
inertial unit's points), its attitude law (velocity, nadir, inertial or a table, with the
mount) and the frames' own poses into :class:`StripPriors`: a frame's own pose wins.
:func:`block_priors` and :func:`adjust_observations` set up and run one
:func:`~monostereo.refine.block.adjust_block` over some frames of the strip;
:func:`adjust_substrip` adds the checks of the tracks with the adjusted poses (epipolar, and
the tie points' height range: :func:`tie_points_outside_heights`) and the re-adjustment;
:func:`adjust_strip` runs every sub-strip of a layout (the pipeline's stage 4) and
:func:`adjust_components` every block of frames joined by tie observations (``monostereo
adjust``). :func:`ray_miss_statistics` measures how well the tracks' rays meet, before and after.

The trajectory, the attitude and the frames' own poses are the io boundary's typed inputs
(:mod:`monostereo.io.strip_inputs`: their attributes are read, SI throughout).

Convention: body-fixed object frame; R_object_from_camera; position sigmas per object axis (m),
attitude sigmas per camera angle (rad); ``obs.frame`` indexes the frames it is given.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from monostereo.errors import DataError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.refine.block import BlockObservations, BlockPriors, adjust_block

__all__ = ["StripPriors", "strip_priors", "prior_poses", "block_priors", "unique_observations", "track_observations", "adjust_observations",
           "tie_points_outside_heights", "adjust_substrip", "StripAdjustment", "adjust_strip", "ComponentAdjustment", "observation_components",
           "adjust_components",
           "ray_miss_statistics"]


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


def strip_priors(names, times, *, trajectory, attitude, attitude_sigma: float, frames, body) -> StripPriors:
    """The a-priori poses of a strip: the trajectory and the attitude law, or the frames' own poses.

    Parameters
    ----------
    names : list of str
    times : (n,) s
    trajectory : StripTrajectoryInputs or None
        Positions (and velocities) at ``times``, position sigma, epoch, inertial unit points.
    attitude : AttitudeInputs or None
        The law (``velocity``, ``nadir``, ``inertial`` or ``table``), the mount, ``R_inertial``
        or the loaded table.
    attitude_sigma : float
        The law's sigma of each camera angle (rad).
    frames : FramePriorInputs
        The frames' own poses and sigmas (NaN where none): they win.
    body : Body
        The planet (the inertial law and inertial tables turn into its body-fixed frame).
    """
    from monostereo.orbit.attitude import attitude as attitude_law

    n = len(names)
    times = np.asarray(times, float)
    pos = np.full((n, 3), np.nan)
    psig = np.zeros((n, 3))
    epoch = 0.0
    if trajectory is not None:
        pos[:] = trajectory.positions
        psig[:] = trajectory.position_sigma
        epoch = trajectory.epoch_s
    rot = np.full((n, 3, 3), np.nan)
    asig = np.full(n, np.nan)
    if attitude is not None:
        kw: dict = {"mount": attitude.mount}
        if attitude.law in ("velocity", "nadir"):
            rot[:] = attitude_law(attitude.law, pos, trajectory.velocities, **kw)
        elif attitude.law == "inertial":
            rot[:] = attitude_law("inertial", t=epoch + times, R_inertial=attitude.R_inertial, body=body, **kw)
        else:
            tt = times + (epoch if (trajectory is not None and attitude.table.frame == "inertial") else 0.0)
            rot[:] = attitude_law("table", t=tt, table=attitude.table, body=body, **kw)
        asig[:] = attitude_sigma
    own_p = np.all(np.isfinite(frames.positions), axis=1)
    pos[own_p] = frames.positions[own_p]
    own_ps = np.all(np.isfinite(frames.position_sigma), axis=1)
    psig[own_ps] = frames.position_sigma[own_ps]
    own_r = np.all(np.isfinite(frames.rotations), axis=(1, 2))
    rot[own_r] = frames.rotations[own_r]
    own_as = np.isfinite(frames.attitude_sigma)
    asig[own_as] = frames.attitude_sigma[own_as]
    psig = np.where(psig > 0, psig, 1e-3)  # a held position: 1 mm
    if trajectory is not None:
        pts = (trajectory.point_times, trajectory.point_positions, trajectory.point_sigma)
    else:
        pts = (np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
    return StripPriors(list(names), times, pos, psig, rot, asig, *pts)


def prior_poses(pri: StripPriors, frames=None) -> list[Pose]:
    """The a-priori poses of ``frames`` (all by default)."""
    idx = range(len(pri.names)) if frames is None else frames
    return [Pose(pri.positions[k], pri.rotations[k]) for k in idx]


def unique_observations(tracks_xy: np.ndarray) -> np.ndarray:
    """(F, N) bool: the track observations that are not a repeat of an earlier track's in the same
    frame (the very same photo coordinates).

    SIFT gives one keypoint two or more orientations (Lowe 2004, sec. 5: about 15 % of the
    keypoints), each matched on its own, so one measurement can sit in two tracks; counted twice
    it would be taken for two independent ones (on the simulated 256 px strip 8-10 % of each
    frame's observations). The first track keeps it; a track left with one observation is no
    tie point.

    >>> xy = np.array([[[0.0, 0.0], [0.0, 0.0], [1.0, 2.0]]])
    >>> unique_observations(xy).tolist()
    [[True, False, True]]
    """
    xy = np.asarray(tracks_xy, float)
    keep = np.all(np.isfinite(xy), axis=-1)
    for k in range(xy.shape[0]):
        idx = np.flatnonzero(keep[k])
        if idx.size < 2:
            continue
        _, first = np.unique(xy[k, idx], axis=0, return_index=True)
        dup = np.ones(idx.size, bool)
        dup[first] = False
        keep[k, idx[dup]] = False
    return keep


def track_observations(tracks_xy: np.ndarray, sigma: float, frames: list[int]):
    """BlockObservations of the tracks (photo xy, (F, N, 2), m) seen twice or more among ``frames``
    (re-indexed 0..), and the track columns they keep; an observation repeated by a later track
    in the same frame counts once (:func:`unique_observations`)."""
    sub = np.where(unique_observations(tracks_xy[frames])[..., None], tracks_xy[frames], np.nan)
    seen = np.all(np.isfinite(sub), axis=-1)
    keep = seen.sum(axis=0) >= 2
    sub = sub[:, keep]
    return BlockObservations.from_tracks(sub, sigma), np.flatnonzero(keep)


def block_priors(pri: StripPriors, frames: list[int], *, drift_degree: int, drift_sigma: float) -> BlockPriors:
    """The :class:`~monostereo.refine.block.BlockPriors` of the frames ``frames`` of a strip: the
    drift model only when every frame has a time and there are more frames than its degree + 1;
    the inertial unit's points inside the frames' time span (3 frames or more)."""
    t = pri.times[frames]
    deg = drift_degree if (np.all(np.isfinite(t)) and len(frames) > drift_degree + 1) else 0
    ip = np.zeros(0, bool)
    if pri.point_times.size and np.all(np.isfinite(t)) and len(frames) >= 3:
        ip = (pri.point_times >= t.min()) & (pri.point_times <= t.max())  # the points inside this (sub-)strip
    return BlockPriors(pri.positions[frames], pri.position_sigma[frames], pri.rotations[frames],
                       pri.attitude_sigma[frames], t if np.all(np.isfinite(t)) else None, deg,
                       drift_sigma, pri.point_times[ip] if ip.size else None,
                       pri.point_positions[ip] if ip.size else None, pri.point_sigma[ip] if ip.size else None)


def adjust_observations(camera: Camera, pri: StripPriors, frames: list[int], obs, settings):
    """One block adjustment of the frames ``frames`` (indices into the strip) from their a-priori
    poses, with the strip's ``settings`` (:class:`~monostereo.io.strip_inputs.BlockSettings`):
    what the pipeline's stage 4 and ``monostereo adjust`` both run (``obs.frame`` indexes ``frames``)."""
    return adjust_block(prior_poses(pri, frames), camera, obs,
                        priors=block_priors(pri, frames, drift_degree=settings.drift_degree,
                                            drift_sigma=settings.drift_sigma),
                        names=[pri.names[k] for k in frames], observation_threshold=settings.observation_threshold,
                        frame_threshold=settings.frame_threshold, min_frame_points=settings.min_frame_points,
                        on_unrescued=settings.on_unrescued)


def tie_points_outside_heights(adj, product_frame, height_range_m) -> tuple[np.ndarray, str | None]:
    """(N,) bool: the adjusted tie points of ``adj`` (a :class:`~monostereo.refine.block.BlockAdjustment`)
    that lie outside ``height_range_m`` (lo, hi) m by more than
    :data:`~monostereo.planet.product_frame.HEIGHT_RANGE_K` of their height sigmas (the product
    frame's z of each point's covariance: :meth:`~monostereo.planet.product_frame.ProductFrame.outside_heights`),
    and a note when over :data:`~monostereo.planet.product_frame.MAX_OUTSIDE_SHARE` of them do
    (None otherwise).

    The dense stage's height-range check, applied to the tie points: a track that links the
    images of two different ground points can still meet in one point when its rays differ only
    along their epipolar lines (a texture repeated along the strip: the rays of frames four apart
    meet hundreds of km below the surface, nearly parallel, and pull the frames' attitudes as a
    star would); no terrain is there. Unlike the dense points, the tie points outside are flagged
    however many they are: a wrong bound then costs the block some tie points (the note says so),
    phantom points kept would bend it.
    """
    from monostereo.planet.product_frame import MAX_OUTSIDE_SHARE

    X = np.asarray(adj.points, float)
    ok = np.asarray(adj.point_ok, bool) & np.all(np.isfinite(X), axis=1)
    out = np.zeros(len(X), bool)
    if not ok.any():
        return out, None
    up = np.asarray(product_frame.R_object_from_local, float)[:, 2]
    sz = np.sqrt(np.maximum(np.einsum("i,nij,j->n", up, adj.point_covariance[ok], up), 0.0))
    out[ok] = product_frame.outside_heights(X[ok], height_range_m, sz)
    n_out, n_ok = int(out.sum()), int(ok.sum())
    if n_out <= MAX_OUTSIDE_SHARE * n_ok:
        return out, None
    h = product_frame.heights(X[out])
    lo, hi = (float(v) for v in height_range_m)
    return out, (f"{n_out} of the {n_ok} tie points ({100.0 * n_out / n_ok:.1f} %) lie outside options.height_range_m "
                 f"= [{lo:.0f}, {hi:.0f}] m (heights {float(h.min()):.0f} to {float(h.max()):.0f} m): their tracks were "
                 "removed from the block adjustment; if the terrain reaches beyond the bound, widen options.height_range_m")


#: At most so many re-adjustments for the tie points' height check: a re-adjustment can keep
#: another subset of a track that links a repeated texture (see :func:`adjust_substrip`).
MAX_HEIGHT_ROUNDS = 5


def adjust_substrip(camera: Camera, pri: StripPriors, frames: list[int], tracks_colrow: np.ndarray, sigma: float,
                    settings, *, max_epipolar_px: float, product_frame=None, height_range_m=None):
    """Block adjustment of one sub-strip, then with the adjusted poses the track checks: the tracks
    more than ``max_epipolar_px`` off their epipolar lines, and (with ``product_frame`` and
    ``height_range_m``, (lo, hi) m) the tracks whose adjusted point lies outside the height range
    (:func:`tie_points_outside_heights`), removed; re-adjustment. The height check is made again
    on every re-adjustment until no tie point is outside (at most :data:`MAX_HEIGHT_ROUNDS`
    times): a track that links a repeated texture holds two consistent sets of rays (the true
    one, and one that meets far below the surface), and which set the per-observation test keeps
    can change with the solve. Returns (adjustment, observations, their track columns, the number
    of tracks removed by the epipolar check, by the height check, and the height check's note or
    None)."""
    from monostereo.match.strip import epipolar_outlier_tracks
    from monostereo.match.tracks import photo_xy_of_tracks

    colrow = tracks_colrow[frames]
    alive = np.ones(colrow.shape[1], bool)  # after the first solve: the tracks it used, less those removed
    here = list(range(len(frames)))

    def solve():
        sub = colrow if alive.all() else np.where(alive[None, :, None], colrow, np.nan)
        obs, cols = track_observations(photo_xy_of_tracks(sub, camera), sigma, here)
        return obs, cols, adjust_observations(camera, pri, frames, obs, settings)

    obs, cols, adj = solve()
    epi = epipolar_outlier_tracks(colrow[:, cols], adj.poses, camera, max_px=max_epipolar_px)
    alive[:] = False
    alive[cols[~epi]] = True
    n_epi, n_high, notes = int(epi.sum()), 0, []
    check = product_frame is not None and height_range_m is not None
    for rnd in range(MAX_HEIGHT_ROUNDS + 1):
        high = np.zeros(len(cols), bool)
        if check:
            out, note = tie_points_outside_heights(adj, product_frame, height_range_m)
            high[: len(out)] = out[: len(cols)]
            high &= alive[cols]
            if note is not None and not notes:
                notes.append(note)
        if not high.any() and not (rnd == 0 and n_epi):
            break
        if rnd == MAX_HEIGHT_ROUNDS:
            notes.append(f"{int(high.sum())} tie points still lie outside options.height_range_m after "
                         f"{MAX_HEIGHT_ROUNDS} re-adjustments: kept")
            break
        alive[cols[high]] = False
        n_high += int(high.sum())
        obs, cols, adj = solve()
    return adj, obs, cols, n_epi, n_high, "; ".join(notes) if notes else None


@dataclass
class StripAdjustment:
    """The block adjustment of a strip's sub-strips (the stage 4 record).

    ``observations``: one row per observation, columns track, frame, x (m), y (m), sigma (m),
    normalised residual before, after, kept (1/0); ``points``: the adjusted track points (m).
    Frames of no sub-strip keep their a-priori pose (NaN covariances). Per sub-strip:
    ``epipolar_outlier_tracks`` and ``height_outlier_tracks``, the tracks the checks of
    :func:`adjust_substrip` removed; ``notes``: the height check's notes.
    """

    positions: np.ndarray
    rotations: np.ndarray
    position_covariance: np.ndarray
    attitude_covariance: np.ndarray
    observations: np.ndarray  # point, frame, x, y, sigma, z_before, z_after, ok
    flagged: list
    frame_stats: list
    sigma0: list
    epipolar_outlier_tracks: list
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    sigma0_priors: list = field(default_factory=list)
    height_outlier_tracks: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    @property
    def poses(self) -> list[Pose]:
        return [Pose(self.positions[k], self.rotations[k]) for k in range(len(self.positions))]


def adjust_strip(camera: Camera, pri: StripPriors, substrips, tracks_colrow: np.ndarray, sigma: float, settings, *,
                 max_epipolar_px: float, product_frame=None, height_range_m=None) -> StripAdjustment:
    """:func:`adjust_substrip` of every sub-strip (frame index lists) of a strip, gathered
    (``product_frame``, ``height_range_m``: the tie points' height check, see there)."""
    n = len(pri.names)
    adj_pos, adj_rot = pri.positions.copy(), pri.rotations.copy()
    pos_cov, att_cov = np.full((n, 3, 3), np.nan), np.full((n, 3, 3), np.nan)
    flagged, frame_stats, obs_rows, points_all, sigma0, n_epis, s0_pri = [], [None] * n, [], [], [], [], []
    n_highs, notes = [], []
    for sub in substrips:
        adj, obs, cols, n_epi, n_high, note = adjust_substrip(
            camera, pri, sub, tracks_colrow, sigma, settings, max_epipolar_px=max_epipolar_px,
            product_frame=product_frame, height_range_m=height_range_m)
        n_highs.append(n_high)
        if note is not None:
            notes.append(f"tie points of the sub-strip {pri.names[sub[0]]}-{pri.names[sub[-1]]}: {note}")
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
        sigma0.append(adj.sigma0)
        s0_pri.append(adj.sigma0_priors)
        n_epis.append(n_epi)
    obs_arr = np.array(obs_rows, float).reshape(-1, 8)
    return StripAdjustment(adj_pos, adj_rot, pos_cov, att_cov, obs_arr, flagged, frame_stats, sigma0, n_epis,
                           np.concatenate(points_all), s0_pri, n_highs, notes)


@dataclass
class ComponentAdjustment:
    """:func:`adjust_components`' result: per frame its pose and covariances, per point (of the
    observations' point indices) its position, covariance and whether it was kept, per
    observation its residual (m), normalised residuals before / after, kept and outlier flags;
    per frame its statistics; the flagged frames; sigma0 and the frames of each block."""

    poses: list
    position_covariance: np.ndarray
    attitude_covariance: np.ndarray
    points: np.ndarray
    point_covariance: np.ndarray
    point_ok: np.ndarray
    residuals: np.ndarray
    z_before: np.ndarray
    z_after: np.ndarray
    kept: np.ndarray
    outlier: np.ndarray
    frame_stats: list
    flagged: list
    sigma0: list
    components: list
    sigma0_priors: list = field(default_factory=list)


def observation_components(obs: BlockObservations, n_frames: int) -> list[list[int]]:
    """The blocks of frames joined by shared points (connected components over the observations)."""
    from monostereo.match.strip import frame_components

    order = np.argsort(obs.point, kind="stable")
    p, f = obs.point[order], obs.frame[order]
    same = np.flatnonzero(p[1:] == p[:-1]) + 1
    return frame_components(zip(f[same], f[same - 1]), n_frames)


def adjust_components(camera: Camera, pri: StripPriors, all_obs: BlockObservations, n_points: int, settings
                      ) -> ComponentAdjustment:
    """The block adjustment of every block of frames joined by tie observations, each on its own.

    Raises
    ------
    DataError
        A frame that shares no point with any other frame (named).
    """
    comps = observation_components(all_obs, len(pri.names))
    single = [pri.names[c[0]] for c in comps if len(c) == 1]
    if single:
        raise DataError(f"frame {single[0]!r} shares no point with any other frame: give tie points it shares with "
                        "its neighbours, or remove it from the job")
    n, N, M = len(pri.names), n_points, len(all_obs)
    r = ComponentAdjustment(prior_poses(pri), np.full((n, 3, 3), np.nan), np.full((n, 3, 3), np.nan),
                            np.full((N, 3), np.nan), np.full((N, 3, 3), np.nan), np.zeros(N, bool),
                            np.full((M, 2), np.nan), np.full(M, np.nan), np.full(M, np.nan), np.zeros(M, bool),
                            np.zeros(M, bool), [None] * n, [], [], comps)
    for comp in comps:
        cidx = {f: a for a, f in enumerate(comp)}
        rows = np.flatnonzero(np.isin(all_obs.frame, comp))
        pts_c, p_local = np.unique(all_obs.point[rows], return_inverse=True)
        obs = BlockObservations(np.array([cidx[int(f)] for f in all_obs.frame[rows]], np.int64), p_local,
                                all_obs.xy[rows], all_obs.sigma[rows])
        adj = adjust_observations(camera, pri, comp, obs, settings)
        for a, f in enumerate(comp):
            r.poses[f] = adj.poses[a]
            r.position_covariance[f] = adj.position_covariance[a]
            r.attitude_covariance[f] = adj.attitude_covariance[a]
            r.frame_stats[f] = dict(adj.frame_stats[a], frame=f)
        r.points[pts_c] = adj.points
        r.point_covariance[pts_c] = adj.point_covariance
        r.point_ok[pts_c] = adj.point_ok
        r.residuals[rows] = adj.residuals
        r.z_before[rows], r.z_after[rows] = adj.normalised_residuals_before, adj.normalised_residuals
        r.kept[rows] = adj.observation_ok
        r.outlier[rows] = adj.observation_outlier
        r.flagged += [dict(fl, frame=comp[fl["frame"]]) for fl in adj.flagged]
        r.sigma0.append(adj.sigma0)
        r.sigma0_priors.append(adj.sigma0_priors)
    return r


def ray_miss_statistics(camera: Camera, prior: list, adjusted: list, obs_arr: np.ndarray) -> dict:
    """The tracks' ray miss distances (m) with the a-priori and the adjusted poses, over the
    observations the adjustment kept (:func:`monostereo.geometry.intersection.intersect`: for two
    rays their shortest distance, for more the RMS distance of the point from its rays):
    ``ray_miss_{prior,adjusted}_{median,p90}_m``."""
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
    for key, poses in (("prior", prior), ("adjusted", adjusted)):
        m = intersect(xy, list(poses), camera, "rigorous").miss_distance
        m = m[np.isfinite(m)]
        if m.size:
            out[f"ray_miss_{key}_median_m"] = float(np.median(m))
            out[f"ray_miss_{key}_p90_m"] = float(np.percentile(m, 90))
    return out
