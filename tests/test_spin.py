"""Spinning body: simulation (ray caster, renderer) and the spin estimation from tracks.

References: the analytic ray-sphere intersection and Lambert's law for the renderer; the
relativity of motion of Gospodinov (2021, §1) for the equivalent poses; the derivation in
:mod:`monostereo.spin.motion` (p_j = R_ji p_i + t_ji) for the closed-form spin.
"""

from __future__ import annotations

import math

import numpy as np

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from monostereo.errors import DataError, DegenerateGeometryError, InputError
from monostereo.geometry.angles import angle_between
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, project
from monostereo.geometry.rotating_body import SpinAxis, equivalent_poses, lab_from_body
from monostereo.spin import (
    SpinningBody,
    adjust_spin,
    cast_body_rays,
    initial_motion,
    pair_motions,
    potato_body,
    reconstruct_spin,
    render_body,
)
from monostereo.spin.motion import SpinMotion
from monostereo.units import DEGREE, METRE, MILLIMETRE

CAM = Camera(0.008, pixel_pitch=10e-6, image_size=(160, 160))
POSE0 = Pose(np.zeros(3), np.eye(3))
TILT = 25 * DEGREE
AXIS = SpinAxis([0.03, 0.0, -4.0], [0.0, math.cos(TILT), math.sin(TILT)])
RATE = 8 * DEGREE
TIMES = np.arange(6) * 1.0


@pytest.fixture(scope="module")
def body():
    return potato_body(centre=(0.0, 0.0, -4.0), n_lat=91, n_lon=180, albedo_shape=(91, 180))


def sphere(radius=0.5, centre=(0.0, 0.0, -4.0), albedo=0.5):
    return SpinningBody(centre, np.eye(3), np.full((19, 36), radius), np.full((19, 36), albedo))


# ----------------------------------------------------------------------------- ray caster
@settings(max_examples=30, deadline=None)
@given(
    x=st.floats(-0.45, 0.45), y=st.floats(-0.45, 0.45),
    ox=st.floats(-1.0, 1.0), oy=st.floats(-1.0, 1.0),
)
@example(x=0.0, y=0.4298525238221989, ox=0.90625, oy=0.0)  # a 13 mm grazing chord (CI, 2026-12-17)
def test_cast_constant_radius_body_equals_analytic_ray_sphere_intersection(x, y, ox, oy):
    """A body of constant radius is a sphere: the cast distance is the smaller root of
    |o + t d - c|^2 = r^2 (analytic), to 1e-9 m. A grazing ray whose chord through the sphere
    is shorter than the caster's minimum step may miss (the documented limit of
    monostereo.spin.body: the march never steps less than ``SpinningBody.step``)."""
    b = sphere()
    o = np.array([ox, oy, 0.0])
    target = np.array([x, y, -3.5])
    d = (target - o) / np.linalg.norm(target - o)
    w = o - b.centre
    bb = d @ w
    disc = bb * bb - (w @ w - 0.25)
    t = cast_body_rays(b, o, d[None])[0]
    if disc <= 0:
        assert np.isnan(t)
    elif 2.0 * math.sqrt(disc) < b.step and np.isnan(t):
        pass  # grazing: within one minimum step of the tangent
    else:
        assert abs(t - (-bb - math.sqrt(disc))) < 1e-9 * METRE


def test_cast_misses_give_nan_and_hits_lie_on_the_surface(body):
    """Hits of random rays lie on the surface (radial offset < 1e-9 m); rays past the
    bounding sphere miss (NaN)."""
    rng = np.random.default_rng(3)
    d = np.column_stack([rng.uniform(-0.2, 0.2, (500, 2)), -np.ones(500)])
    t = cast_body_rays(body, np.zeros(3), d)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    hit = np.isfinite(t)
    assert 0.2 < hit.mean() < 0.9
    p = t[hit, None] * d[hit]
    assert np.abs(body.surface_distance(p)).max() < 1e-9 * METRE
    far = cast_body_rays(body, np.zeros(3), [[1.0, 0.0, -1.0]])
    assert np.isnan(far[0])


def test_render_lambert_sphere_centre_pixel_is_albedo_times_cos_incidence():
    """Lambert's law: with the sun behind the camera, the sphere's nearest point (normal
    towards the camera) has radiance albedo * 1; with the sun 60 deg off, albedo * cos 60."""
    cam = Camera(0.0008, pixel_pitch=10e-6, image_size=(41, 41))
    b = sphere(albedo=0.4)
    axis = SpinAxis([0.0, 0.0, -4.0], [0.0, 1.0, 0.0])
    r = render_body(b, cam, POSE0, 0.3, axis, samples=1, sun_dir=[0, 0, 1], shadows=True)
    assert r.radiance[20, 20] == pytest.approx(0.4, abs=1e-6)
    assert r.hit_fraction[0, 0] == 0.0 and r.hit_fraction[20, 20] == 1.0
    sun = [math.sin(math.radians(60)), 0.0, math.cos(math.radians(60))]
    r = render_body(b, cam, POSE0, 0.0, axis, samples=1, sun_dir=sun, shadows=True)
    assert r.radiance[20, 20] == pytest.approx(0.2, abs=1e-6)


def test_render_turned_body_shows_the_lab_point_of_relativity_of_motion(body):
    """Gospodinov (2021, §1): the fixed camera seeing the body turned by a = the unturned
    body seen from the equivalent pose. A body point X_b, turned into the lab
    (lab_from_body) and projected by the FIXED camera, lands on a pixel whose rendered
    ray (cast from the equivalent pose) hits X_b again (to 1e-6 m)."""
    a = 20 * DEGREE
    pose_a = equivalent_poses(POSE0, [a], AXIS)[0]
    # surface points visible at angle a: cast pixel-centre rays from the equivalent pose
    colrow = np.array([[80.0, 80.0], [60.0, 90.0], [100.0, 70.0], [85.0, 40.0]])
    d_cam = CAM.ray_from_photo(CAM.photo_from_pixel(colrow))
    d_body = d_cam @ pose_a.rotation.T
    t = cast_body_rays(body, pose_a.position, d_body)
    assert np.all(np.isfinite(t))
    X_b = pose_a.position + t[:, None] * d_body
    X_lab = lab_from_body(X_b, a, AXIS)
    back = CAM.pixel_from_photo(project(X_lab, POSE0, CAM))
    assert np.abs(back - colrow).max() < 1e-6  # pixels
    img = render_body(body, CAM, POSE0, a, AXIS, samples=1, noise=None)
    assert np.all(img.hit_fraction[colrow[:, 1].astype(int), colrow[:, 0].astype(int)] == 1.0)


def test_body_rejects_bad_grids_with_the_value():
    with pytest.raises(InputError, match="radius min"):
        SpinningBody((0, 0, 0), np.eye(3), -np.ones((5, 8)), np.ones((5, 8)) * 0.5)
    with pytest.raises(InputError, match="albedo spans"):
        SpinningBody((0, 0, 0), np.eye(3), np.ones((5, 8)), np.ones((5, 8)) * 2)


# ----------------------------------------------------------------------------- estimation
def exact_tracks(body, *, noise_px=0.0, n=400, seed=1, times=TIMES, axis=AXIS, pose=POSE0):
    """Tracks of true surface points, projected through the equivalent poses, occlusion
    checked by casting, optionally with Gaussian image noise (pixels)."""
    rng = np.random.default_rng(seed)
    px = rng.uniform(30, 130, (n, 2))
    d = CAM.ray_from_photo(CAM.photo_from_pixel(px)) @ pose.rotation.T
    t = cast_body_rays(body, pose.position, d)
    X = pose.position + d[np.isfinite(t)] * t[np.isfinite(t), None]
    poses = equivalent_poses(pose, RATE * (times - times[0]), axis)
    xy = project(X, poses, CAM)
    for i, p in enumerate(poses):
        v = X - p.position
        tt = cast_body_rays(body, p.position, v)
        xy[i, ~(np.abs(tt - np.linalg.norm(v, axis=1)) < 1e-6)] = np.nan
    xy = xy + rng.normal(0.0, noise_px * 10e-6, xy.shape)
    return xy, X


def test_closed_form_spin_from_noise_free_tracks_is_exact(body):
    """Noise-free tracks: the essential matrices and the closed form of initial_motion give
    the axis to 1e-6 rad, the rate to 1e-6 rad/s and the axis point to 1 mm (L given)."""
    xy, _ = exact_tracks(body)
    L = float(AXIS.distance(POSE0.position))
    m = initial_motion(pair_motions(xy, CAM), len(TIMES), POSE0, times=TIMES, L=L)
    assert angle_between(m.axis.direction, AXIS.direction) < 1e-6
    assert abs(m.spin_rate - RATE) < 1e-6
    assert AXIS.distance(m.axis.point) < 1 * MILLIMETRE
    assert abs(np.linalg.norm(m.axis.point - POSE0.position) - L) < 1e-9 * METRE


def test_bundle_adjustment_of_noisy_tracks_is_within_its_own_sigma(body):
    """0.3 px Gaussian noise: the adjusted axis and rate are within 4 of their a-posteriori
    sigmas of the truth, the points within 1 cm RMS (at 4 m), the RMS residual ~0.3 px."""
    xy, X = exact_tracks(body, noise_px=0.3)
    L = float(AXIS.distance(POSE0.position))
    sol = reconstruct_spin(xy, CAM, times=TIMES, L=L)
    a = sol.adjustment
    err_axis = angle_between(sol.motion.axis.direction, AXIS.direction)
    assert err_axis < 4 * a.sigma_axis_rad + 1e-5
    assert abs(sol.motion.spin_rate - RATE) < 4 * a.sigma_rate + 1e-6
    assert 0.2 < a.rms_px < 0.45
    e = np.linalg.norm(sol.intersection.xyz - X[sol.track_index], axis=1)
    assert np.sqrt(np.mean(e**2)) < 10 * MILLIMETRE


def test_scale_is_the_only_unknown_without_L(body):
    """Without L the solution is the metric one divided by L (relative units), to 1e-6 L."""
    xy, X = exact_tracks(body)
    L = float(AXIS.distance(POSE0.position))
    rel = reconstruct_spin(xy, CAM, times=TIMES, L=None)
    assert not rel.motion.scale_known and rel.motion.L == 1.0
    e = np.linalg.norm(rel.intersection.xyz * L - X[rel.track_index], axis=1)
    assert e.max() < 1e-5 * L


def test_known_axis_and_rate_intersect_exactly_the_papers_case(body):
    """The paper's case (axis, rate and L known): noise-free tracks intersect on the true
    points to 1e-6 m without any estimation."""
    xy, X = exact_tracks(body)
    sol = reconstruct_spin(xy, CAM, times=TIMES, axis=AXIS, spin_rate=RATE, adjust=False)
    assert sol.initial is None and sol.pairs == []
    e = np.linalg.norm(sol.intersection.xyz - X[sol.track_index], axis=1)
    assert e.max() < 1e-6 * METRE
    assert sol.paper_base[0]["ratio"] == pytest.approx(1 / math.cos(RATE / 2), rel=1e-12)


def test_free_angle_model_recovers_an_irregular_shutter(body):
    """Irregular shutter: frame times jittered; the angles model (one angle per frame)
    recovers every angle within 4 of its a-posteriori sigma (0.2 px noise). The sigma is
    large through this narrow field of view (0.2 rad): the bas-relief ambiguity trades the
    turn against the depth of the relief."""
    times = TIMES + np.array([0.0, 0.13, -0.08, 0.2, -0.1, 0.05])
    xy, _ = exact_tracks(body, noise_px=0.2, times=times)
    L = float(AXIS.distance(POSE0.position))
    sol = reconstruct_spin(xy, CAM, times=None, L=L, model="angles")
    true = RATE * (times - times[0])
    sig = sol.adjustment.sigma_angles
    assert np.all(np.abs(sol.motion.angles - true) <= 4 * sig + 1e-6)
    assert sig[-1] < 0.5 * DEGREE


def test_camera_on_the_axis_has_no_base():
    """L = 0 (camera on the axis): turning the body gives no base - a typed error."""
    xy = np.zeros((2, 5, 2))
    on_axis = SpinAxis([0.0, 0.0, -4.0], [0.0, 0.0, 1.0])
    with pytest.raises(DegenerateGeometryError, match="on the given axis"):
        reconstruct_spin(xy, CAM, times=[0.0, 1.0], axis=on_axis, spin_rate=0.1)


def test_input_errors_name_the_value():
    with pytest.raises(InputError, match="shape"):
        reconstruct_spin(np.zeros((1, 5, 2)), CAM)
    with pytest.raises(InputError, match="increase"):
        reconstruct_spin(np.zeros((2, 5, 2)), CAM, times=[1.0, 0.0])
    with pytest.raises(InputError, match="L = -1"):
        reconstruct_spin(np.full((2, 30, 2), 1e-4), CAM, L=-1.0)
    with pytest.raises(DataError, match="no frame pair"):
        pair_motions(np.full((2, 3, 2), np.nan), CAM)
    with pytest.raises(InputError, match="model"):
        adjust_spin(np.zeros((2, 3, 2)), CAM, POSE0, None, model="wobble")  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- known length
BODY_SIZE = 1.0 * METRE  # potato_body: mean radius 0.5 m


def _far_pair_in_frame0(sol, xy, X):
    """Two well-separated true body points seen in frame 0 and reconstructed: their true
    pixels (projected by the fixed camera = frame 0) and their true distance."""
    from monostereo.geometry.pose import project

    ok_tracks = sol.track_index[sol.intersection.ok]
    idx = ok_tracks[np.all(np.isfinite(xy[0, ok_tracks]), axis=1)]
    D = np.linalg.norm(X[idx, None] - X[None, idx], axis=2)
    i, j = np.unravel_index(np.argmax(D), D.shape)
    px = CAM.pixel_from_photo(project(X[[idx[i], idx[j]]], POSE0, CAM))
    return px[0], px[1], float(D[i, j])


@pytest.fixture(scope="module")
def noisy_relative(body):
    """0.3 px Gaussian noise, no L: the up-to-scale solution, its tracks and the true points."""
    xy, X = exact_tracks(body, noise_px=0.3)
    return xy, X, reconstruct_spin(xy, CAM, times=TIMES, L=None)


def test_known_length_on_the_body_recovers_the_metric_shape(noisy_relative):
    """Issue 6: two well-separated body points seen in frame 0, given by their true pixels
    and their true distance, scale the up-to-scale solution: the points match the truth to
    an RMSE below 0.5 % of the body size (as with L given), L itself to 0.5 %, and the
    scale's sigma (from the two points' covariances) is reported and small."""
    from monostereo.spin import apply_known_length

    xy, X, rel = noisy_relative
    assert not rel.motion.scale_known
    a_px, b_px, length = _far_pair_in_frame0(rel, xy, X)
    assert length > 0.4 * BODY_SIZE
    sol, kl = apply_known_length(rel, xy, CAM, POSE0, length=length, frame=0, a_px=a_px, b_px=b_px)
    assert kl.applied and sol.motion.scale_known
    ok = sol.intersection.ok
    e = np.linalg.norm(sol.intersection.xyz[ok] - X[sol.track_index[ok]], axis=1)
    assert np.sqrt(np.mean(e**2)) < 0.005 * BODY_SIZE
    L = float(AXIS.distance(POSE0.position))
    assert abs(sol.motion.L - L) < 0.005 * L
    assert abs(np.linalg.norm(sol.motion.axis.point - POSE0.position) - sol.motion.L) < 1e-9 * METRE
    assert 0 < kl.scale_sigma_rel < 0.01
    # the two picked points are now |A - B| = length apart, and the covariance scaled too
    A, B = sol.intersection.xyz[kl.points]
    assert np.linalg.norm(A - B) == pytest.approx(length, rel=1e-12)
    f2 = kl.factor**2
    assert np.allclose(sol.intersection.covariance, rel.intersection.covariance * f2)


def test_known_length_with_L_is_a_consistency_check(body):
    """L given and a known length: L keeps the scale (the solution is unchanged) and the
    length is reported with its disagreement, here within 4 sigma of zero (noisy tracks)."""
    from monostereo.spin import apply_known_length

    xy, X = exact_tracks(body, noise_px=0.3)
    L = float(AXIS.distance(POSE0.position))
    sol = reconstruct_spin(xy, CAM, times=TIMES, L=L)
    a_px, b_px, length = _far_pair_in_frame0(sol, xy, X)
    same, kl = apply_known_length(sol, xy, CAM, POSE0, length=length, frame=0, a_px=a_px, b_px=b_px)
    assert same is sol and not kl.applied and kl.factor == 1.0
    c = kl.summary()
    assert c["measured_m"] == pytest.approx(length, rel=0.01)
    assert abs(c["difference_sigmas"]) < 4
    # a wrong length is flagged by its disagreement
    _, bad = apply_known_length(sol, xy, CAM, POSE0, length=1.1 * length, frame=0, a_px=a_px, b_px=b_px)
    assert bad.summary()["difference_percent"] == pytest.approx(100 * (1 / 1.1 - 1), abs=1.0)


def test_known_length_bad_inputs_are_typed_errors_naming_the_value(noisy_relative):
    """Pixel outside the image, no track near the pixel, non-positive length, both ends on
    one point: typed errors naming the value (and the distance to the nearest track)."""
    from monostereo.spin import apply_known_length

    xy, X, rel = noisy_relative
    a_px, b_px, length = _far_pair_in_frame0(rel, xy, X)
    kw = dict(frame=0, a_px=a_px, b_px=b_px)
    with pytest.raises(InputError, match=r"known length = -0.25 m"):
        apply_known_length(rel, xy, CAM, POSE0, length=-0.25, frame=0, a_px=a_px, b_px=b_px)
    with pytest.raises(InputError, match=r"known length = 0"):
        apply_known_length(rel, xy, CAM, POSE0, length=0.0, **kw)
    with pytest.raises(InputError, match=r"a_px = \[170.0, 20.0\] px is outside the 160 x 160 px image"):
        apply_known_length(rel, xy, CAM, POSE0, length=length, frame=0, a_px=[170.0, 20.0], b_px=b_px)
    # the tracks start inside 30..130 px: the corner is far from every track
    with pytest.raises(DataError, match=r"b_px = \[2.0, 2.0\] in frame 0: the nearest reconstructed point .* is "
                                        r"[0-9.]+ px away, more than the tolerance 3 px"):
        apply_known_length(rel, xy, CAM, POSE0, length=length, frame=0, a_px=a_px, b_px=[2.0, 2.0])
    with pytest.raises(DataError, match="both nearest to track"):
        apply_known_length(rel, xy, CAM, POSE0, length=length, frame=0, a_px=a_px, b_px=a_px + 0.5)
    with pytest.raises(InputError, match="frame = 9"):
        apply_known_length(rel, xy, CAM, POSE0, length=length, frame=9, a_px=a_px, b_px=b_px)


def _correlated_noise(px, rng, *, scale_px, fraction):
    """Unit-variance image noise of one frame: a share ``fraction`` of its variance is a
    Gaussian-kernel field of width ``scale_px`` over the points (neighbours err together),
    the rest independent."""
    D = np.linalg.norm(px[:, None] - px[None], axis=2)
    W = np.exp(-0.5 * (D / scale_px) ** 2)
    W /= np.sqrt((W**2).sum(axis=1, keepdims=True))
    n = len(px)
    return math.sqrt(1 - fraction) * rng.normal(0, 1, (n, 2)) + math.sqrt(fraction) * W @ rng.normal(0, 1, (n, 2))


@pytest.mark.slow
def test_rate_sigma_is_honest_when_neighbouring_points_err_together(body):
    """The reported rate sigma must match the scatter of the rate over noise seeds when the
    errors of neighbouring points of a frame are correlated (the re-measured tracks of the
    rendered demo: correlation 0.2 within 5 px, 0.1 at 5-10 px). Reference: the
    spatial-HAC sandwich (Conley 1999, J. Econometrics 92, 1) behind adjust_spin's
    ``neighbour_px``. 30 seeds of 0.1 px noise, half of its variance a 6 px wide field: the
    z-scores' std must lie in [0.7, 1.4] (clustering by point alone gives 1.7; the std of 30
    z-scores itself scatters by ~13 %)."""
    xy0, _ = exact_tracks(body, n=100, seed=1)
    L = float(AXIS.distance(POSE0.position))
    O = AXIS.point + ((POSE0.position - AXIS.point) @ AXIS.direction) * AXIS.direction
    start = SpinMotion(SpinAxis(O, AXIS.direction), RATE * TIMES, RATE, TIMES, L, True)
    seen = np.all(np.isfinite(xy0), axis=2)
    px = np.where(seen[..., None], xy0, 0.0) / 10e-6  # pixel units (any origin)
    z = []
    for s in range(30):
        rng = np.random.default_rng(100 + s)
        e = np.stack([_correlated_noise(px[i], rng, scale_px=6.0, fraction=0.5) for i in range(len(TIMES))])
        a = adjust_spin(xy0 + 0.1 * 10e-6 * e, CAM, POSE0, start, model="rate")
        z.append((a.motion.spin_rate - RATE) / a.sigma_rate)
    assert 0.7 <= np.std(z, ddof=1) <= 1.4
    assert abs(np.mean(z)) < 3 * 1.4 / math.sqrt(len(z))


@pytest.mark.slow
def test_adjust_precession_recovers_a_steady_precession_within_its_sigmas(body):
    """monostereo.spin.adjust_precession on exact tracks (0.1 px noise) of a body whose axis
    cones at 3 deg/s about the lab's +Y (B(t) = R_p(Omega t) R_k0(omega t), geometry.
    rotating_body.precessing_body_rotation; 12 frames, 33 deg of the cone): the fixed-axis
    fit is flagged (fixed_axis_check) and leaves 0.29 px RMS; the precession model fits to the
    noise and gives omega, Omega and p within 3 of its own sigmas, starting from the halves."""
    from monostereo.geometry.rotating_body import equivalent_pose_from_body_rotation, precessing_body_rotation
    from monostereo.spin.precession import adjust_precession, fixed_axis_check

    times = np.arange(12) * 1.0
    P, W = np.array([0.0, 1.0, 0.0]), 3 * DEGREE
    B = precessing_body_rotation(AXIS.direction, RATE, P, W, times)
    poses = [equivalent_pose_from_body_rotation(POSE0, b, AXIS.point) for b in B]
    rng = np.random.default_rng(1)
    d = CAM.ray_from_photo(CAM.photo_from_pixel(rng.uniform(20, 140, (300, 2))))
    t = cast_body_rays(body, POSE0.position, d)
    X = d[np.isfinite(t)] * t[np.isfinite(t), None]
    xy = project(X, poses, CAM)
    for i, p in enumerate(poses):
        v = X - p.position
        xy[i, ~(np.abs(cast_body_rays(body, p.position, v) - np.linalg.norm(v, axis=1)) < 1e-6)] = np.nan
    xy += rng.normal(0.0, 0.1 * 10e-6, xy.shape)
    sol = reconstruct_spin(xy, CAM, times=times, L=float(AXIS.distance(POSE0.position)))
    assert not fixed_axis_check(xy, CAM, POSE0, sol.adjustment)["consistent"]
    pa = adjust_precession(xy, CAM, POSE0, sol.adjustment, max_nfev=120)
    assert pa.rms_px < 0.6 * sol.adjustment.rms_px
    assert abs(pa.spin_rate - RATE) < 3 * pa.sigma_spin_rate
    assert abs(pa.precession_rate - W) < 3 * pa.sigma_precession_rate
    assert min(angle_between(pa.precession_axis, P), angle_between(-pa.precession_axis, P)) < 3 * pa.sigma_precession_axis_rad + 0.5 * DEGREE
    assert pa.sigma_precession_rate < 0.5 * DEGREE


# ----------------------------------------------------------------------------- re-measurement
def test_refine_tracks_on_rendered_frames_measures_true_pixels_without_lag(body):
    """monostereo.spin.refine: three noise-free rendered frames 8 deg apart, points defined by
    their true pixel in the middle frame, true poses: the re-measured pixels in the outer
    frames match the true projections (cast on the true body) to a median of 0.1 px, and
    the mean error along the image motion is below 0.006 px; mapped by the tangent plane
    alone (curvature=False) the patch lags behind the turn by more than 0.01 px."""
    from monostereo.spin.refine import refine_tracks

    angles = RATE * np.arange(3.0)
    poses = equivalent_poses(POSE0, angles, AXIS)
    images = [render_body(body, CAM, POSE0, a, AXIS, samples=4, noise=None).radiance * 255 for a in angles]
    rng = np.random.default_rng(5)
    px = rng.uniform(30, 130, (300, 2))
    d = CAM.ray_from_photo(CAM.photo_from_pixel(px)) @ poses[1].rotation.T
    t = cast_body_rays(body, poses[1].position, d)
    ok = np.isfinite(t)
    X, px = poses[1].position + t[ok, None] * d[ok], px[ok]
    colrow = np.full((3, len(X), 2), np.nan)
    colrow[1] = px
    def lag(curvature):
        rt = refine_tracks(images, None, CAM, poses, X, colrow, merge_px=0.0, curvature=curvature)
        assert len(rt.source) > 200 and np.all(rt.reference == 1)
        true = np.stack([CAM.pixel_from_photo(project(X[rt.source], p, CAM)) for p in poses])
        along = []
        for i in (0, 2):
            got = np.all(np.isfinite(rt.colrow[i]), axis=1)
            assert got.mean() > 0.8
            e = rt.colrow[i, got] - true[i, got]
            assert np.median(np.hypot(e[:, 0], e[:, 1])) < 0.1
            motion = true[i, got] - true[1, got]
            along.append(np.sum(e * motion, axis=1) / np.linalg.norm(motion, axis=1))
        # a lag shrinks the motion both ways: negative errors along the motion away from frame 1
        return float(np.mean(np.concatenate(along)))

    assert abs(lag(True)) < 0.006
    assert lag(False) < -0.01  # the tangent plane alone: the rim of the convex patch lags
