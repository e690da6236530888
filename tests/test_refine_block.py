"""Tests of the strip block adjustment (monostereo.refine.block).

The synthetic strip has the geometry of the default simulation (docs/sections/simulate.md):
the Moon (IAU mean radius 1737.4 km), a circular orbit 50 km up, f = 14 mm, 256 x 256 pixels
of 40 um (40 deg field of view), 12 frames 11 km apart (~70 % overlap) in velocity attitude
(``R = Ry(theta)`` on the orbit arc, as in tests/test_refine.py). The true attitude drifts
from the law by a rate and an acceleration (0.12 deg at the strip's ends); the a-priori
attitude is the law, with a 1 deg blunder on frame 7. Tie tracks are made with ``project``
(no images), 0.3 px of Gaussian noise.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from monostereo.errors import DataError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, project
from monostereo.geometry.rotation import ry
from monostereo.refine.block import BlockObservations, BlockPriors, adjust_block, attitude_errors
from monostereo.units import DEGREE, KILOMETRE, MICROMETRE

R_MOON = 1737.4 * KILOMETRE
H = 50 * KILOMETRE
PITCH = 40 * MICROMETRE
SIZE = 256
CAMERA = Camera(0.014, pixel_pitch=PITCH, image_size=(SIZE, SIZE))
CENTRE = np.array([0.0, 0.0, -R_MOON])
SIGMA_PX = 0.3
ATT_SIGMA = 0.05 * DEGREE
POS_SIGMA = 2.0


def _drift(tau):
    """True attitude drift (camera axes, rad) at scaled time tau in [-1, 1]."""
    tau = np.asarray(tau, float)[:, None]
    return np.radians(np.array([0.06, -0.10, 0.05]) * tau + np.array([0.03, 0.0, -0.02]) * tau**2)


def strip(n_frames=12, *, spacing=11 * KILOMETRE, blunder=6, blunder_deg=1.0, n_points=1500, seed=0,
          outliers=0, noise_px=SIGMA_PX, attitude_noise=False):
    rng = np.random.default_rng(seed)
    th = (np.arange(n_frames) - (n_frames - 1) / 2) * spacing / (R_MOON + H)
    law = [Pose(CENTRE + (R_MOON + H) * np.array([np.sin(t), 0, np.cos(t)]), ry(t)) for t in th]
    tau = np.linspace(-1, 1, n_frames)
    d = _drift(tau)
    truth = [Pose(p.position, p.rotation @ Rotation.from_rotvec(dk).as_matrix()) for p, dk in zip(law, d)]
    # ground points on the sphere with +-1.5 km relief under the strip
    half = (n_frames - 1) / 2 * spacing + 20e3
    x = rng.uniform(-half, half, n_points)
    y = rng.uniform(-17e3, 17e3, n_points)
    h = rng.uniform(-1500, 1500, n_points)
    u = np.stack([x, y, np.full_like(x, R_MOON)], -1)
    pts = CENTRE + (R_MOON + h)[:, None] * u / np.linalg.norm(u, axis=1, keepdims=True)
    xy = project(pts, truth, CAMERA)
    inside = np.all(np.abs(xy) < SIZE / 2 * PITCH, axis=-1)
    xy[~inside] = np.nan
    xy = xy + rng.normal(0, noise_px * PITCH, xy.shape)
    seen = inside.sum(axis=0) >= 2
    pts, xy = pts[seen], xy[:, seen]
    obs = BlockObservations.from_tracks(xy, SIGMA_PX * PITCH)
    if outliers:
        bad = rng.choice(len(obs), outliers, replace=False)
        xy_o = obs.xy.copy()
        xy_o[bad] += rng.choice([-1, 1], (outliers, 2)) * rng.uniform(5, 20, (outliers, 2)) * PITCH
        obs = BlockObservations(obs.frame, obs.point, xy_o, obs.sigma)
    else:
        bad = np.zeros(0, int)
    prior_R = np.stack([p.rotation for p in law])
    if attitude_noise:  # the law holds to its sigma, not exactly
        prior_R = prior_R @ Rotation.from_rotvec(rng.normal(0, ATT_SIGMA, (n_frames, 3))).as_matrix()
    if blunder is not None:
        axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
        prior_R[blunder] = prior_R[blunder] @ Rotation.from_rotvec(axis * np.radians(blunder_deg)).as_matrix()
    prior_S = np.stack([p.position for p in truth]) + rng.normal(0, POS_SIGMA, (n_frames, 3))
    times = np.linspace(-40.0, 40.0, n_frames)
    priors = BlockPriors(prior_S, np.full((n_frames, 3), POS_SIGMA), prior_R, np.full(n_frames, ATT_SIGMA), times,
                         2, 0.5 * DEGREE)
    start = [Pose(s, r) for s, r in zip(prior_S, prior_R)]
    return truth, pts, obs, priors, start, bad


def _z(adj, truth):
    """Attitude errors over their sigmas, per camera axis (n, 3)."""
    err = attitude_errors(adj.poses, truth)
    return err / adj.attitude_sigma


def test_blunder_frame_is_flagged_and_corrected_attitudes_within_two_sigma():
    """Strip of 12 frames, 1 deg blunder on frame 7, drifting attitude: the frame is flagged and
    corrected, every adjusted attitude is within 2 sigma (per axis, and 3-D Mahalanobis < chi2_3
    at 99 %) of the truth, sigma0 ~ 1 (the simulated 0.3 px)."""
    truth, pts, obs, priors, start, _ = strip()
    adj = adjust_block(start, CAMERA, obs, priors=priors, names=[f"F{k + 1:02d}" for k in range(12)])
    assert [f["name"] for f in adj.flagged] == ["F07"]
    f = adj.flagged[0]
    assert f["kind"] == "attitude" and f["action"] == "corrected"
    assert 0.9 < f["correction_deg"] < 1.1
    err = attitude_errors(adj.poses, truth)
    md = np.einsum("ni,nij,nj->n", err, np.linalg.inv(adj.attitude_covariance), err)
    assert np.all(np.abs(_z(adj, truth)) < 2.0), _z(adj, truth)
    assert np.all(md < 11.34)  # chi2(3) 99 %
    assert 0.8 < adj.sigma0 < 1.25
    # the points: consistent with their covariance (3-D), and a height sigma of the order of the
    # two-ray estimate sqrt(2) sigma_px GSD / (B/H) = 1.41 x 0.3 x 143 m / 0.22 = 276 m (more rays: less)
    ok = adj.point_ok
    dp = adj.points[ok] - pts[ok]
    mp = np.einsum("ni,nij,nj->n", dp, np.linalg.inv(adj.point_covariance[ok]), dp)
    assert np.median(mp) < 2.37 * 1.5  # chi2(3) median 2.37
    assert 50.0 < np.median(adj.point_sigma[ok][:, 2]) < 276.0


def test_drift_model_absorbs_the_drift():
    """The strip without the blunder: with the drift model (degree 2) no frame is flagged, the drift
    is recovered within two prior sigmas and every attitude is within 2 sigma of the truth;
    without it the ends of the strip (0.1 deg off the law, 2-3 prior sigmas) are worse."""
    truth, pts, obs, priors, start, _ = strip(blunder=None)
    adj = adjust_block(start, CAMERA, obs, priors=priors)
    assert adj.flagged == []
    tau = np.linspace(-1, 1, 12)
    est = np.stack([tau, tau**2], axis=1) @ adj.drift.T
    assert np.abs(np.degrees(est - _drift(tau))).max() < 0.1  # within 2 prior sigmas (0.05 deg) everywhere
    assert np.all(np.abs(_z(adj, truth)) < 2.0)
    no_drift = BlockPriors(priors.positions, priors.position_sigma, priors.rotations, priors.attitude_sigma)
    adj0 = adjust_block(start, CAMERA, obs, priors=no_drift)
    err0 = np.degrees(np.linalg.norm(attitude_errors(adj0.poses, truth), axis=1))
    err = np.degrees(np.linalg.norm(attitude_errors(adj.poses, truth), axis=1))
    assert err.max() < err0.max()


def test_outlier_observations_are_rejected_not_absorbed():
    """40 observations moved by 5-20 px: the per-observation test finds (almost) all of them and the
    poses stay within 2 sigma of the truth."""
    truth, pts, obs, priors, start, bad = strip(outliers=40)
    adj = adjust_block(start, CAMERA, obs, priors=priors)
    rejected = np.flatnonzero(~adj.observation_ok)
    assert len(np.intersect1d(rejected, bad)) >= 38
    assert np.all(np.abs(_z(adj, truth)) < 2.0)


def test_unrescuable_blunder_names_the_frame():
    """A blunder frame that shares too few points with its neighbours cannot be corrected: a
    DataError naming it (or, with on_unrescued='drop', the frame is dropped with the reason)."""
    truth, pts, obs, priors, start, _ = strip()
    keep = (obs.frame != 6) | (obs.point % 60 == 0)  # frame 7 keeps ~ 1 in 60 of its points
    few = BlockObservations(obs.frame[keep], obs.point[keep], obs.xy[keep], obs.sigma[keep])
    with pytest.raises(DataError, match="F07"):
        adjust_block(start, CAMERA, few, priors=priors, names=[f"F{k + 1:02d}" for k in range(12)], min_frame_points=10)
    adj = adjust_block(start, CAMERA, few, priors=priors, names=[f"F{k + 1:02d}" for k in range(12)],
                       min_frame_points=10, on_unrescued="drop")
    assert adj.flagged[0]["name"] == "F07" and adj.flagged[0]["action"] == "dropped"
    assert "F07" in adj.flagged[0]["reason"]
    others = np.r_[0:6, 7:12]
    assert np.all(np.abs(_z(adj, truth)[others]) < 2.0)


@pytest.mark.slow
def test_covariance_matches_monte_carlo_scatter():
    """The a-posteriori attitude sigmas agree with the scatter of 30 noisy repetitions (within 35 %)."""
    errs = []
    for seed in range(30):
        truth, pts, obs, priors, start, _ = strip(n_frames=6, blunder=None, n_points=400, seed=seed)
        adj = adjust_block(start, CAMERA, obs, priors=priors)
        errs.append(attitude_errors(adj.poses, truth))
    scatter = np.std(np.array(errs), axis=0)
    ratio = scatter / adj.attitude_sigma
    assert 0.65 < np.median(ratio) < 1.35


@pytest.mark.slow
def test_covariance_when_the_tie_sigma_is_overstated():
    """Ties of 0.15 px stated as 0.3 px, attitude priors that scatter by their stated sigma:
    the ties' own variance factor is estimated (0.5) and only they are re-weighted, so the
    attitude sigmas still agree with the scatter of 30 repetitions on every axis (within 35 %;
    one global factor sigma0^2 of all residuals would have scaled the attitude priors' part by
    0.5^2 as well), and the priors' factor reads ~1 (their sigmas were right). Reference: the
    Monte Carlo scatter itself (Helmert's variance components, Förstner 1979)."""
    errs, s0, s0p = [], [], []
    for seed in range(30):
        truth, pts, obs, priors, start, _ = strip(n_frames=6, blunder=None, n_points=400, seed=100 + seed,
                                                  noise_px=0.15, attitude_noise=True)
        adj = adjust_block(start, CAMERA, obs, priors=priors)
        errs.append(attitude_errors(adj.poses, truth))
        s0.append(adj.sigma0)
        s0p.append(adj.sigma0_priors)
    assert abs(np.median(s0) - 0.5) < 0.03
    assert 0.6 < np.median(s0p) < 1.4
    ratio = np.std(np.array(errs), axis=0) / adj.attitude_sigma
    assert np.all((0.65 < np.median(ratio, axis=0)) & (np.median(ratio, axis=0) < 1.35)), np.median(ratio, axis=0)


def test_bad_inputs():
    truth, pts, obs, priors, start, _ = strip(n_frames=4, blunder=None, n_points=200)
    with pytest.raises(InputError, match="at least 2 frames"):
        adjust_block(start[:1], CAMERA, obs, priors=priors)
    with pytest.raises(InputError, match="priors do not fit"):
        adjust_block(start[:3], CAMERA, BlockObservations(obs.frame[obs.frame < 3], obs.point[obs.frame < 3],
                                                           obs.xy[obs.frame < 3], obs.sigma[obs.frame < 3]),
                     priors=priors)
    with pytest.raises(InputError, match="sigma"):
        BlockObservations(obs.frame, obs.point, obs.xy, 0.0)


def test_blunder_at_the_end_of_the_strip_is_not_absorbed_by_the_drift():
    """The blunder on the FIRST frame, where the quadratic drift model could bend to it: the
    standardised prior residual (Baarda's w-test) still names frame 1, not its neighbour."""
    truth, pts, obs, priors, start, _ = strip(n_frames=6, blunder=0)
    adj = adjust_block(start, CAMERA, obs, priors=priors, names=[f"F{k + 1:02d}" for k in range(6)])
    assert [f["name"] for f in adj.flagged] == ["F01"]
    assert np.all(np.abs(_z(adj, truth)) < 2.0)


def test_inertial_unit_points_pin_poor_positions():
    """Positions known to 50 m only, plus the inertial unit's points midway between the frames at 1 cm
    (the true orbit, circular and uniform in time; the quadratic interpolation of the three nearest
    frames is good to ~3 cm here): the largest position error falls by more than 3x and stays within
    3.5 sigma of the truth. Midpoints do not see a frame-to-frame alternating component of the
    positions (the interpolation weights cancel on it), so along and across the track some metres
    remain, and the covariance says so."""
    truth, pts, obs, priors, start, _ = strip(blunder=None, n_points=800)
    rng = np.random.default_rng(5)
    n = len(truth)
    S0 = np.stack([p.position for p in truth]) + rng.normal(0, 50.0, (n, 3))
    poor = BlockPriors(S0, np.full((n, 3), 50.0), priors.rotations, priors.attitude_sigma, priors.times, 2,
                       priors.drift_sigma)
    start_poor = [Pose(s, p.rotation) for s, p in zip(S0, start)]
    adj0 = adjust_block(start_poor, CAMERA, obs, priors=poor)
    th = (np.arange(n) - (n - 1) / 2) * 11 * KILOMETRE / (R_MOON + H)
    th_mid = 0.5 * (th[1:] + th[:-1])
    D = CENTRE + (R_MOON + H) * np.stack([np.sin(th_mid), np.zeros_like(th_mid), np.cos(th_mid)], -1)
    with_d = BlockPriors(S0, np.full((n, 3), 50.0), priors.rotations, priors.attitude_sigma, priors.times, 2,
                         priors.drift_sigma, 0.5 * (priors.times[1:] + priors.times[:-1]), D, np.full((n - 1, 3), 0.01))
    adj = adjust_block(start_poor, CAMERA, obs, priors=with_d)
    err0 = np.linalg.norm([a.position - t.position for a, t in zip(adj0.poses, truth)], axis=1)
    err = np.linalg.norm([a.position - t.position for a, t in zip(adj.poses, truth)], axis=1)
    assert err.max() < err0.max() / 3
    assert adj.position_sigma[:, 2].max() < 10.0 < 50.0  # the vertical is pinned best
    z = np.abs(np.stack([a.position - t.position for a, t in zip(adj.poses, truth)])) / adj.position_sigma
    assert z.max() < 3.5


def test_a_step_that_would_put_a_point_behind_a_camera_is_refused():
    """Start points 50 m in front of a camera that sees them (50 km too high): the first
    Gauss-Newton step takes some of them behind a camera, where the projection has no Jacobian.
    The damped iteration must refuse that step (before the fix the adjustment stopped with
    "point(s) are not in front of the camera", as the 12-frame 1024 px default strip did) and
    converge to the same solution as from the true points."""
    truth, pts, obs, priors, start, _ = strip(blunder=None)
    rng = np.random.default_rng(1)
    X = pts.copy()
    for i in rng.choice(len(pts), 20, replace=False):
        k = obs.frame[obs.point == i][0]
        X[i] = start[k].position + start[k].rotation @ np.array([0.0, 0.0, -50.0])
    adj = adjust_block(start, CAMERA, obs, priors=priors, points=X)
    ref = adjust_block(start, CAMERA, obs, priors=priors, points=pts)
    assert abs(adj.sigma0 - ref.sigma0) < 1e-6
    assert np.max(np.abs(np.degrees(attitude_errors(adj.poses, ref.poses)))) < 1e-6  # deg
    assert np.max(np.abs(adj.points[adj.point_ok] - ref.points[adj.point_ok])) < 1e-3  # m
