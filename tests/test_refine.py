"""Tests of the tilt / pose refinement (monostereo.refine.adjust).

The synthetic scene is the geometry of the default simulation (docs/simulation.md):
the Moon (R = 1737.4 km), a circular orbit 50 km up, f = 14 mm, 1024 x 1024 pixels of 10 um
(40 deg field of view), two frames 12.5 km apart (B/H = 0.25) in velocity attitude, so the
true relative tilt is the orbit arc between them (0.4007 deg). Tie points are made with
``project`` (no images) and carry 0.3 px of Gaussian noise.
"""

from __future__ import annotations

import numpy as np
import pytest

from monostereo.errors import DataError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, project
from monostereo.geometry.rotation import ry
from monostereo.refine import refine_poses, relative_tilt, tilt_prior
from monostereo.units import DEGREE, KILOMETRE, METRE, MICROMETRE

R_MOON = 1737.4 * KILOMETRE  # IAU mean radius of the Moon
H = 50 * KILOMETRE
B = 12.5 * KILOMETRE
PITCH = 10 * MICROMETRE
SIGMA_PX = 0.3
CAMERA = Camera(0.014, pixel_pitch=PITCH, image_size=(1024, 1024))
CENTRE = np.array([0.0, 0.0, -R_MOON])  # planet centre in the local object frame (z up at D)


def _station(theta: float) -> np.ndarray:
    """Orbit point at arc angle theta (rad) from D, circular orbit of radius R + H in the x-z plane."""
    return CENTRE + (R_MOON + H) * np.array([np.sin(theta), 0.0, np.cos(theta)])


def _scene(n_points: int = 600, seed: int = 0, d_error=(0.0, 0.0, 1.0)):
    """True poses, noisy tie points, the three trajectory points with D off by ``d_error`` (m)."""
    rng = np.random.default_rng(seed)
    half = np.arcsin(B / 2 / (R_MOON + H))
    th1, th2 = -half, half
    # velocity attitude of a circular orbit: camera X along v, Z radial (up) -> R = Ry(theta)
    truth = [Pose(_station(th1), ry(th1)), Pose(_station(th2), ry(th2))]
    d_true = _station(0.0)
    # ground points on the sphere with +-1.5 km of relief, seen by both frames
    x = rng.uniform(-9e3, 9e3, 4 * n_points)
    y = rng.uniform(-17e3, 17e3, 4 * n_points)
    h = rng.uniform(-1500, 1500, 4 * n_points)
    n = np.stack([x, y, np.full_like(x, R_MOON)], -1)
    pts = CENTRE + (R_MOON + h)[:, None] * n / np.linalg.norm(n, axis=1, keepdims=True)
    xy = project(pts, truth, CAMERA)
    half_w = 512 * PITCH
    inside = np.all(np.abs(xy) < half_w, axis=(0, 2))
    pts, xy = pts[inside][:n_points], xy[:, inside][:, :n_points]
    xy = xy + rng.normal(0, SIGMA_PX * PITCH, xy.shape)
    d_meas = d_true + np.asarray(d_error, float)
    return truth, pts, xy, (truth[0].position, d_meas, truth[1].position)


def _start_poses(prior):
    """The poses a user has: conventional frame from the (wrong) three-point tilt, frame 2 turned by it."""
    F = prior.tilt.frame
    s1, s2 = prior.tilt.origin, prior.tilt.origin + F.T @ prior.tilt.s2_conventional
    return [Pose(s1, F.T), Pose(s2, F.T @ ry(prior.alpha))], F


def test_tilt_prior_sigma_is_8_dD_over_c_spec_2_6():
    """paper §2.6: a position error dD of D perpendicular to the chord c moves alpha by ~8 dD / c."""
    _, _, _, (s1, d, s2) = _scene(n_points=50, d_error=(0, 0, 0))
    prior = tilt_prior(s1, d, s2, method="circle", sigma_d=(0.0, 0.0, 1.0 * METRE))
    c = np.linalg.norm(s2 - s1)
    assert prior.sigma == pytest.approx(8 * 1.0 / c, rel=0.01)
    # the true arc angle between the stations (0.4007 deg for the default scene)
    assert prior.alpha == pytest.approx(2 * np.arcsin(B / 2 / (R_MOON + H)), abs=1e-9)
    assert prior.alpha / DEGREE == pytest.approx(0.4007, abs=1e-4)


@pytest.mark.parametrize("mode", ["tilt", "eo"])
def test_refined_alpha_within_3_sigma_when_D_off_by_1_m(mode):
    """paper §2.6 / issue 4: with D 1 m off (alpha off by 6.4e-4 rad) the images recover alpha.

    The information is the y-parallax ``x y dalpha / f`` a wrong tilt leaves: with 1500 tie
    points at 0.3 px in a 40 deg field the refined sigma is ~3e-4 rad, half the prior's
    6.4e-4 rad (the images and the prior combined; measured over seeds 0-2: errors 0.2-2 sigma).
    """
    truth, _, xy, (s1, d, s2) = _scene(n_points=1500, seed=1)
    prior = tilt_prior(s1, d, s2, method="circle", sigma_d=1.0 * METRE)
    start, F = _start_poses(prior)
    alpha_true = relative_tilt(truth[0], truth[1], F)
    assert abs(prior.alpha - alpha_true) > 5e-4  # the prior really is off (1 m on a 12.5 km chord)
    ref = refine_poses(
        xy, start, CAMERA, frame=F, sigma_image=SIGMA_PX * PITCH, alpha_sigma=prior.sigma,
        mode=mode, position_sigma=5.0 * METRE, attitude_sigma=1e-3,
    )
    err = ref.alpha - alpha_true
    assert abs(err) < 3 * ref.alpha_sigma
    assert ref.alpha_sigma < 0.6 * prior.sigma  # the images carry more than the prior
    assert 0.8 < ref.sigma0 < 1.2
    assert ref.rms_after_px.max() < 0.2  # px: 0.3 px noise, half the degrees of freedom used
    assert ref.n_outliers == 0 and ref.n_points == 1500


def test_refined_alpha_when_D_off_by_10_m():
    """D 10 m off (alpha off by 6.4e-3 rad) -> recovered to < 1e-3 rad."""
    truth, _, xy, (s1, d, s2) = _scene(n_points=800, seed=4, d_error=(0.0, 0.0, 10.0))
    prior = tilt_prior(s1, d, s2, method="circle", sigma_d=10.0 * METRE)
    start, F = _start_poses(prior)
    alpha_true = relative_tilt(truth[0], truth[1], F)
    assert abs(prior.alpha - alpha_true) > 5e-3
    ref = refine_poses(xy, start, CAMERA, frame=F, sigma_image=SIGMA_PX * PITCH, alpha_sigma=prior.sigma)
    assert abs(ref.alpha - alpha_true) < 3 * ref.alpha_sigma
    assert abs(ref.alpha - alpha_true) < 1e-3
    assert ref.alpha_sigma < prior.sigma / 10
    # the poor D also pitched frame 1 (tangent at S1 off by ~4 dD / c = 3.2e-3 rad): the
    # common pitch unknown recovers it from the base line S1-S2 seen in the images
    k = ref.parameter_names.index("common.dtheta_y")
    pitch_true = relative_tilt(start[0], truth[0], F)
    assert abs(pitch_true) > 2e-3
    assert abs(ref.parameters[k] - pitch_true) < 3 * np.sqrt(ref.covariance[k, k])


def test_outliers_are_removed_and_do_not_bias_alpha():
    """Gross matching errors (10 points 30 px off) are rejected before the final solve."""
    truth, _, xy, (s1, d, s2) = _scene(n_points=300, seed=2)
    xy = xy.copy()
    xy[1, :10] += 30 * PITCH
    prior = tilt_prior(s1, d, s2, method="circle", sigma_d=1.0 * METRE)
    start, F = _start_poses(prior)
    ref = refine_poses(xy, start, CAMERA, frame=F, sigma_image=SIGMA_PX * PITCH, alpha_sigma=prior.sigma)
    assert ref.n_outliers >= 10
    assert not ref.inliers[:10].any()
    assert abs(ref.alpha - relative_tilt(truth[0], truth[1], F)) < 3 * ref.alpha_sigma


def test_frame_1_is_held_fixed_and_poses_stay_proper():
    """With pitch_sigma = 0 frame 1 is the datum, returned unchanged; frame 2 stays a proper rotation."""
    _, _, xy, (s1, d, s2) = _scene(n_points=100, seed=3)
    prior = tilt_prior(s1, d, s2, method="circle", sigma_d=1.0)
    start, F = _start_poses(prior)
    ref = refine_poses(xy, start, CAMERA, frame=F, sigma_image=SIGMA_PX * PITCH, alpha_sigma=prior.sigma, mode="eo",
                       pitch_sigma=0.0)
    np.testing.assert_array_equal(ref.poses[0].position, start[0].position)
    np.testing.assert_allclose(ref.poses[0].rotation, start[0].rotation, atol=1e-15)
    assert ref.parameter_names[4] == "frame2.dtheta_y" and len(ref.parameter_names) == 6
    assert np.linalg.det(ref.poses[1].rotation) == pytest.approx(1.0, abs=1e-12)
    summary = ref.summary()
    assert summary["mode"] == "eo" and summary["n_points"] == 100


def test_too_few_tie_points_is_a_data_error():
    """No tie points -> a DataError that says what to do, never a silent result."""
    _, _, xy, (s1, d, s2) = _scene(n_points=100)
    prior = tilt_prior(s1, d, s2, method="circle", sigma_d=1.0)
    start, F = _start_poses(prior)
    with pytest.raises(DataError, match="tie points"):
        refine_poses(xy[:, :3], start, CAMERA, frame=F, sigma_image=3e-6, alpha_sigma=prior.sigma)
    with pytest.raises(InputError, match="refine mode"):
        refine_poses(xy, start, CAMERA, frame=F, sigma_image=3e-6, alpha_sigma=prior.sigma, mode="full")
    with pytest.raises(InputError, match="sigma_image"):
        refine_poses(xy, start, CAMERA, frame=F, sigma_image=0.0, alpha_sigma=prior.sigma)


@pytest.mark.slow
def test_refinement_on_rendered_frames_with_D_biased_10_m(tmp_path):
    """The refinement on real SIFT tie points of the simulator's default scene (512 px frames).

    The inertial unit's D carries a 10 m radial bias (alpha off by 6.4e-3 rad, i.e. ~800 m of
    height error); the tie points of the rendered frames bring alpha back within 3 sigma.
    """
    from monostereo.match import match_tie_points
    from monostereo.pipeline.simulate import simulate_default

    m = simulate_default(tmp_path / "sim", size=512, inertial_unit={"bias_m": [10.0, 0.0, 0.0], "noise_sigma_m": 0.01})
    tr = m.data["trajectory"]
    s1, d, s2 = (np.asarray(tr[k], float) for k in ("S1_m", "D_measured_m", "S2_m"))
    prior = tilt_prior(s1, d, s2, method="circle", sigma_d=10.0, vertical=s1 / np.linalg.norm(s1))
    start, F = _start_poses(prior)
    truth = m.poses()
    alpha_true = relative_tilt(truth[0], truth[1], F)
    assert abs(prior.alpha - alpha_true) > 5e-3
    cam = m.camera()
    img1, img2 = m.read_images()
    tie = match_tie_points(img1, img2, camera=cam, pose1=start[0], pose2=start[1], max_epipolar_px=4.0)
    assert len(tie.colrow1) > 200
    xy = np.stack([cam.photo_from_pixel(tie.colrow1), cam.photo_from_pixel(tie.colrow2)])
    pitch = cam.pixel_pitch[0]
    ref = refine_poses(xy, start, cam, frame=F, sigma_image=0.3 * pitch, alpha_sigma=prior.sigma)
    err = ref.alpha - alpha_true
    assert abs(err) < 3 * ref.alpha_sigma
    assert abs(err) < abs(prior.alpha - alpha_true) / 5
    assert ref.rms_after_px.max() < 1.0


def test_sigma_zero_holds_and_inf_frees_a_parameter():
    """position_sigma = 0 holds S2 (mode eo); alpha_sigma = inf: no prior, the images alone."""
    truth, _, xy, (s1, d, s2) = _scene(n_points=800, seed=5, d_error=(0.0, 0.0, 10.0))
    prior = tilt_prior(s1, d, s2, method="circle", sigma_d=10.0)
    start, F = _start_poses(prior)
    ref = refine_poses(xy, start, CAMERA, frame=F, sigma_image=SIGMA_PX * PITCH, alpha_sigma=np.inf,
                       mode="eo", position_sigma=0.0, pitch_sigma=np.inf)
    assert ref.parameter_names == ["common.dtheta_y", "frame2.dtheta_x", "frame2.dtheta_y", "frame2.dtheta_z"]
    np.testing.assert_array_equal(ref.poses[1].position, start[1].position)
    assert abs(ref.alpha - relative_tilt(truth[0], truth[1], F)) < 3 * ref.alpha_sigma


@pytest.mark.parametrize("mode", ["tilt", "eo"])
def test_returned_pose_covariance_is_the_named_unknowns_sigma0_scaled(mode):
    """Förstner & Wrobel 2016 §4.2: the covariance of the pose unknowns is sigma0^2 times the
    pose block of (J^T W J)^-1; ``alpha_sigma`` is the square root of its
    ``frame2.dtheta_y`` diagonal, the matrix is symmetric positive definite, and every
    unknown (mode eo: 3 positions, 3 angles, the common pitch) appears by name."""
    truth, _, xy, (s1, d, s2) = _scene(n_points=200, seed=2)
    prior = tilt_prior(s1, d, s2, method="circle", sigma_d=1.0 * METRE)
    start, F = _start_poses(prior)
    ref = refine_poses(xy, start, CAMERA, frame=F, sigma_image=SIGMA_PX * PITCH, alpha_sigma=prior.sigma,
                       mode=mode, position_sigma=5.0 * METRE, attitude_sigma=1e-3)
    expected = ["common.dtheta_y", "frame2.dtheta_y"] if mode == "tilt" else [
        "common.dtheta_y", *(f"frame2.dS_{a}" for a in "xyz"), *(f"frame2.dtheta_{a}" for a in "xyz")]
    assert ref.parameter_names == expected
    C = ref.covariance
    np.testing.assert_allclose(C, C.T, rtol=0, atol=1e-12 * np.abs(C).max())
    assert np.all(np.linalg.eigvalsh(C) > 0)
    k = ref.parameter_names.index("frame2.dtheta_y")
    assert ref.alpha_sigma == pytest.approx(float(np.sqrt(C[k, k])), rel=1e-12)
    assert ref.alpha_sigma < prior.sigma  # the images add information to the prior
