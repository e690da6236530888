"""Tests of a strip's a-priori poses and block set-up (monostereo.refine.strip) on small hand-made inputs.

References: hand computation (which frames share points; which pose and sigma a frame gets from the
job's rules: its own pose wins, a held position is 1 mm); the velocity law of
:func:`monostereo.orbit.attitude.attitude`, called directly, for the law-implied rotations.
"""

from __future__ import annotations

import math

import numpy as np

from monostereo.geometry.rotation import rotation_from_opk
from monostereo.io.reconstruct_inputs import AttitudeInputs
from monostereo.io.strip_inputs import FramePriorInputs, StripTrajectoryInputs
from monostereo.orbit.attitude import attitude
from monostereo.planet import get_body
from monostereo.refine.block import BlockObservations
from monostereo.refine.strip import block_priors, observation_components, strip_priors


def _trajectory(n):
    moon = get_body("moon")
    r = moon.mean_radius_m + 50e3
    ang = np.linspace(-0.01, 0.01, n)
    pos = np.column_stack([r * np.cos(ang), r * np.sin(ang), np.zeros(n)])
    vel = np.column_stack([-np.sin(ang), np.cos(ang), np.zeros(n)]) * 1600.0
    pts_t = np.array([0.5, 1.5])
    return moon, StripTrajectoryInputs(pos, vel, np.array([1.0, 2.0, 3.0]), 0.0, pts_t, np.zeros((2, 3)),
                                       np.full((2, 3), 0.01))


def test_observation_components_are_the_frames_joined_by_shared_points():
    """Frames 0-1 share point 0, frames 1-2 point 1, frames 3-4 point 2, frame 5 sees point 3 alone:
    three blocks, [0, 1, 2], [3, 4], [5] (by hand)."""
    frame = np.array([0, 1, 1, 2, 3, 4, 5])
    point = np.array([0, 0, 1, 1, 2, 2, 3])
    obs = BlockObservations(frame, point, np.zeros((7, 2)), np.full(7, 1e-5))
    assert observation_components(obs, 6) == [[0, 1, 2], [3, 4], [5]]


def test_strip_priors_law_and_the_frames_own_poses():
    """The velocity law gives every frame its rotation (the same as the law called directly) and the
    trajectory its position and sigma; frame 1's own position (sigma 0: held, 1 mm) and frame 2's own
    attitude (0.2 deg) win; the inertial unit's points pass through."""
    n = 4
    moon, tr = _trajectory(n)
    att = AttitudeInputs("velocity", np.eye(3), np.full(3, math.radians(0.05)), np.zeros(3))
    own_pos = np.full((n, 3), np.nan)
    own_pos[1] = [1.0, 2.0, 3.0]
    own_psig = np.full((n, 3), np.nan)
    own_psig[1] = 0.0
    own_rot = np.full((n, 3, 3), np.nan)
    own_rot[2] = rotation_from_opk(0.1, 0.2, 0.3)
    own_asig = np.full(n, np.nan)
    own_asig[2] = math.radians(0.2)
    pri = strip_priors([f"F{k}" for k in range(n)], np.arange(n, dtype=float), trajectory=tr, attitude=att,
                       attitude_sigma=math.radians(0.05), frames=FramePriorInputs(own_pos, own_psig, own_rot, own_asig),
                       body=moon)
    law = attitude("velocity", tr.positions, tr.velocities, mount=np.eye(3))
    for k in (0, 1, 3):
        assert np.allclose(pri.rotations[k], law[k], atol=1e-15)
    assert np.allclose(pri.rotations[2], rotation_from_opk(0.1, 0.2, 0.3))
    assert np.array_equal(pri.positions[1], [1.0, 2.0, 3.0])
    assert np.array_equal(pri.positions[[0, 2, 3]], tr.positions[[0, 2, 3]])
    assert np.array_equal(pri.position_sigma[1], [1e-3] * 3)
    assert np.array_equal(pri.position_sigma[0], [1.0, 2.0, 3.0])
    assert np.allclose(pri.attitude_sigma, np.radians([0.05, 0.05, 0.2, 0.05]))
    assert np.array_equal(pri.point_times, [0.5, 1.5])


def test_block_priors_drift_and_inertial_points_of_a_substrip():
    """A sub-strip of frames 1..3 (times 1, 2, 3 s) keeps the inertial point at 1.5 s only (the one
    inside its span) and the drift of degree 2 (3 frames > 2 + 1 is false: no drift); all four frames
    keep degree 2 and both points."""
    n = 4
    moon, tr = _trajectory(n)
    att = AttitudeInputs("velocity", np.eye(3), np.full(3, 1e-3), np.zeros(3))
    none = FramePriorInputs(np.full((n, 3), np.nan), np.full((n, 3), np.nan), np.full((n, 3, 3), np.nan),
                            np.full(n, np.nan))
    pri = strip_priors([f"F{k}" for k in range(n)], np.arange(n, dtype=float), trajectory=tr, attitude=att,
                       attitude_sigma=1e-3, frames=none, body=moon)
    sub = block_priors(pri, [1, 2, 3], drift_degree=2, drift_sigma=0.01)
    assert sub.drift_degree == 0
    assert np.array_equal(sub.point_times, [1.5])
    whole = block_priors(pri, [0, 1, 2, 3], drift_degree=2, drift_sigma=0.01)
    assert whole.drift_degree == 2 and whole.drift_sigma == 0.01
    assert np.array_equal(whole.point_times, [0.5, 1.5])


def test_a_keypoint_repeated_by_a_second_track_counts_once():
    """SIFT gives a keypoint two orientations (Lowe 2004, sec. 5), each matched on its own: the
    same photo coordinates in two tracks of one frame are one measurement. Track 1 repeats track
    0's observation in frame 0 (and its own in frame 1 is new): it keeps frame 1 and 2 only;
    track 2 repeats track 0 in both frames it has and is no tie point at all."""
    from monostereo.refine.strip import track_observations, unique_observations

    nan = np.nan
    xy = np.array([[[0.1, 0.2], [0.1, 0.2], [0.1, 0.2]],
                   [[0.3, 0.4], [0.5, 0.6], [0.3, 0.4]],
                   [[nan, nan], [0.7, 0.8], [nan, nan]]]) * 1e-3  # (frames, tracks, 2) m
    keep = unique_observations(xy)
    assert keep.tolist() == [[True, False, False], [True, True, False], [False, True, False]]
    obs, cols = track_observations(xy, 1e-5, [0, 1, 2])
    assert cols.tolist() == [0, 1] and len(obs) == 4
    assert sorted(zip(obs.frame.tolist(), obs.point.tolist())) == [(0, 0), (1, 0), (1, 1), (2, 1)]


def test_tracks_across_a_repeated_texture_are_removed_by_the_tie_points_height_check():
    """A texture repeated along the strip every P = 42.75 km (the simulator's albedo tile at 1024 px)
    lets SIFT link the images of two ground points P apart in frames four apart (44 km): the two
    rays lie in one epipolar plane, so they meet, about 2000 km below the surface (s = P / (P - B)
    times the height), nearly parallel. Neither the epipolar check nor the residual test can see
    such a track (its error lies along the epipolar line); with the 1 px across the line the
    repeated texture's matches had at 1024 px, they pull the attitudes. The height check of the
    tie points against the job's height range removes exactly those tracks (60 of 2106 here: the
    note says so), and the block's poses are then those of the network without them (to 0.02 of
    their sigma); without the check the false tracks stay in and move them by 2.0 sigma. The geometry: the default simulation's
    (docs/strips.md), 12 frames 11 km apart, 50 km up, 256 px of 40 um, f = 14 mm; tracks made with
    ``project`` (no images), 0.3 px of noise."""
    from monostereo.geometry.camera import Camera
    from monostereo.geometry.pose import Pose, project
    from monostereo.geometry.rotation import attitude_errors, ry
    from monostereo.io.strip_inputs import BlockSettings
    from monostereo.planet.product_frame import ProductFrame
    from monostereo.refine.strip import StripPriors, adjust_substrip

    R, H, pitch, n = 1737.4e3, 50e3, 40e-6, 12
    cam = Camera(0.014, pixel_pitch=pitch, image_size=(256, 256))
    centre = np.array([0.0, 0.0, -R])
    rng = np.random.default_rng(3)
    th = (np.arange(n) - (n - 1) / 2) * 11e3 / (R + H)
    truth = [Pose(centre + (R + H) * np.array([np.sin(t), 0.0, np.cos(t)]), ry(t)) for t in th]

    def ground(x, y, h):
        u = np.stack([x, y, np.full_like(x, R)], -1)
        return centre + (R + h)[:, None] * u / np.linalg.norm(u, axis=1, keepdims=True)

    m = 2500
    pts = ground(rng.uniform(-80e3, 80e3, m), rng.uniform(-17e3, 17e3, m), rng.uniform(-1500, 1500, m))
    xy = project(pts, truth, cam)
    xy[~np.all(np.abs(xy) < 128 * pitch, axis=-1)] = np.nan
    # false tracks: ground point g in frame a, its copy g + P (along the orbit) in frame a + 4
    k = 60
    a = rng.integers(0, n - 4, k)
    g = ground(R * th[a] + rng.uniform(-12e3, 12e3, k), rng.uniform(-12e3, 12e3, k), rng.uniform(-1500, 1500, k))
    copy = centre + (g - centre) @ ry(42.75e3 / R).T
    fx = np.full((n, k, 2), np.nan)
    for j in range(k):
        fx[a[j], j] = project(g[j], truth[a[j]], cam)
        fx[a[j] + 4, j] = project(copy[j], truth[a[j] + 4], cam) + [0.0, pitch * rng.choice([-1.0, 1.0])]
    ok_f = np.all(np.isfinite(fx), axis=-1).sum(axis=0) == 2
    ok_f &= np.all(np.all(np.abs(np.nan_to_num(fx)) < 128 * pitch, axis=-1), axis=0)
    fx = fx[:, ok_f]
    xy = np.concatenate([xy, fx], axis=1)
    xy = xy + rng.normal(0, 0.3 * pitch, xy.shape)
    colrow = np.full(xy.shape, np.nan)
    seen = np.all(np.isfinite(xy), axis=-1)
    colrow[seen] = cam.pixel_from_photo(xy[seen])
    false_cols = np.arange(m, m + fx.shape[1])
    pri = StripPriors([f"F{j + 1:02d}" for j in range(n)], np.linspace(-37.5, 37.5, n),
                      np.stack([p.position for p in truth]) + rng.normal(0, 1.0, (n, 3)), np.full((n, 3), 1.0),
                      np.stack([p.rotation for p in truth]), np.full(n, np.radians(0.05)))
    st = BlockSettings(2, np.radians(0.5), 4.0, 5.0, 6, "raise")
    pf = ProductFrame(np.eye(3), np.zeros(3), None, R, "test")
    kw = dict(max_epipolar_px=3.0)
    frames = list(range(n))
    adj, _, cols, n_epi, n_high, note = adjust_substrip(cam, pri, frames, colrow, 0.3 * pitch, st, product_frame=pf,
                                                        height_range_m=(-3000.0, 3000.0), **kw)
    assert fx.shape[1] >= 40 and "tie points (2." in note  # 60 of ~2100: the note says so
    assert not np.isin(false_cols, cols).any() and n_high == fx.shape[1]  # every false track, only they
    clean, *_ = adjust_substrip(cam, pri, frames, colrow[:, :m], 0.3 * pitch, st, **kw)
    before, _, cols_b, *_ = adjust_substrip(cam, pri, frames, colrow, 0.3 * pitch, st, **kw)
    assert np.isin(false_cols, cols_b).mean() > 0.9  # the other tests keep them
    d = np.abs(attitude_errors(adj.poses, clean.poses)) / clean.attitude_sigma
    d_before = np.abs(attitude_errors(before.poses, clean.poses)) / clean.attitude_sigma
    assert d.max() < 0.02 and d_before.max() > 1.0, (d.max(), d_before.max())
