"""Space intersection (monostereo.geometry.intersection): references, peers, round trips, flags."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pycolmap
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from monostereo import (
    FLAG_BEHIND,
    FLAG_NEAR_PARALLEL,
    FLAG_SINGULAR,
    FLAG_TOO_FEW_RAYS,
    Camera,
    Distortion,
    InputError,
    Pose,
    intersect,
    opk_from_rotation,
    project,
    projection_jacobians,
    rotation_from_opk,
)
from monostereo.units import DEGREE, KILOMETRE, METRE, MICROMETRE, MILLIMETRE

FOOT = 0.3048 * METRE


def opencv_projection(pose: Pose, origin) -> np.ndarray:
    """3x4 cam_from_world of a pose for OpenCV/COLMAP (camera x right, y down, looking along +Z).

    Convention: p_cv = diag(1, -1, -1) R_object_from_camera^T (X - S); world centred on origin.
    """
    Rt = np.diag([1.0, -1.0, -1.0]) @ pose.rotation.T
    return np.hstack([Rt, -Rt @ (pose.position - origin)[:, None]])


def opencv_normalised(xy, camera: Camera) -> np.ndarray:
    """(N, 2) photo coordinates (no distortion) -> OpenCV normalised (u, -v)."""
    x0, y0 = camera.principal_point
    return np.column_stack([(xy[:, 0] - x0) / camera.fx, -(xy[:, 1] - y0) / camera.fy])


def orbital_pair(alpha_deg=1.0, base=10 * KILOMETRE, height=400 * KILOMETRE):
    cam = Camera(0.1, pixel_pitch=10 * MICROMETRE, image_size=(2001, 2001))
    poses = [Pose.from_opk([0, 0, 0], 0, 0, 0), Pose.from_opk([base, 0, 0], 0, alpha_deg * DEGREE, 0)]
    return cam, poses, height


# ----------------------------------------------------------------------------------------
# Mahun, "Photogrammetry" course notes, Chapter E (vertical photographs, parallax), Example 1
# ----------------------------------------------------------------------------------------
MAHUN_F = 152.4 * MILLIMETRE  # standard 6-inch camera
MAHUN_T34 = dict(h=882.53 * FOOT, x=60.922 * MILLIMETRE, x2=-35.909 * MILLIMETRE)
MAHUN_M60 = dict(h=849.93 * FOOT, x=29.538 * MILLIMETRE, x2=-66.379 * MILLIMETRE)


def mahun_flying_height_and_base():
    """Solve h = H - B f / p for H and B from the two control points (p = x - x')."""
    p1 = MAHUN_T34["x"] - MAHUN_T34["x2"]
    p2 = MAHUN_M60["x"] - MAHUN_M60["x2"]
    # H - h1 = Bf/p1, H - h2 = Bf/p2  ->  H (p1 - p2) = h1 p1 - h2 p2
    H = (MAHUN_T34["h"] * p1 - MAHUN_M60["h"] * p2) / (p1 - p2)
    B = (H - MAHUN_T34["h"]) * p1 / MAHUN_F
    return H, B


def test_mahun_chapter_e_example_1_flying_height():
    """Mahun, Photogrammetry notes Ch. E, Example 1: H = 4303.6 ft ("4.30e3") from T34 and M60."""
    H, B = mahun_flying_height_and_base()
    assert round(H / FOOT, 1) == 4303.6
    assert B / FOOT == pytest.approx(2173.7, abs=0.05)


def test_mahun_chapter_e_example_1_rigorous_equals_parallax_equations():
    """Mahun Ch. E Example 1: on a vertical pair (H, B from the example) the rigorous
    intersection equals the parallax equations X = B x / p, Y = B y / p, h = H - B f / p
    to < 1 mm, and returns the published elevations of T34 and M60."""
    H, B = mahun_flying_height_and_base()
    cam = Camera(MAHUN_F)
    poses = [Pose.from_opk([0, 0, H], 0, 0, 0), Pose.from_opk([B, 0, H], 0, 0, 0)]
    ys = np.array([41.2, -23.7]) * MILLIMETRE  # any y, equal on both photos of a vertical pair
    x1 = np.array([MAHUN_T34["x"], MAHUN_M60["x"]])
    x2 = np.array([MAHUN_T34["x2"], MAHUN_M60["x2"]])
    xy = np.stack([np.column_stack([x1, ys]), np.column_stack([x2, ys])])
    res = intersect(xy, poses, cam)
    p = x1 - x2
    expected = np.column_stack([B * x1 / p, B * ys / p, H - B * MAHUN_F / p])
    assert np.abs(res.xyz - expected).max() < 1 * MILLIMETRE
    assert res.xyz[:, 2] / FOOT == pytest.approx([882.53, 849.93], abs=1e-6)
    assert np.all(res.flags == 0)
    assert np.all(res.miss_distance < 1e-6 * METRE)


# ----------------------------------------------------------------------------------------
# Gospodinov (2021) eqs. (9), (10), (13), (14) vs the rigorous model (paper §2.1)
# ----------------------------------------------------------------------------------------
def test_gospodinov_2021_paper_model_error_236_m():
    """paper §2.1: H = 400 km, f = 0.1 m, B = 10 km, alpha = 1 deg, a point 20 km off nadir.

    Configuration (conventional frame of S1): S1 = (0, 0, 0) untilted, S2 = (10 km, 0, 0)
    with phi = +1 deg (turning +X towards -Z, i.e. the nadir of S2 leaning back towards S1
    as on an orbit curving down), point M = (20 km, 0, -400 km) (20 km off the nadir of S1
    along the track). Images by the rigorous projection, no noise.
    Result: the paper's model is off by (dX, dY, dZ) = (+11.79, 0, -235.72) m, |e| = 236.02 m;
    |dZ| is 99.88 % of |e| (99.75 % of |e|^2). The rigorous model recovers M to < 1 mm.
    """
    cam, poses, H = orbital_pair()
    M = np.array([[20 * KILOMETRE, 0.0, -H]])
    xy = project(M, poses, cam)
    paper = intersect(xy, poses, cam, model="paper")
    rig = intersect(xy, poses, cam, model="rigorous")
    e = paper.xyz[0] - M[0]
    assert np.linalg.norm(e) == pytest.approx(236.0, abs=0.1)
    assert e == pytest.approx([11.79, 0.0, -235.72], abs=0.01)
    assert abs(e[2]) / np.linalg.norm(e) > 0.98
    assert np.abs(rig.xyz - M).max() < 1 * MILLIMETRE
    # the paper's model is exact when the tilt is zero (its cosines are then right)
    cam0, poses0, _ = orbital_pair(alpha_deg=0.0)
    xy0 = project(M, poses0, cam0)
    assert np.abs(intersect(xy0, poses0, cam0, model="paper").xyz - M).max() < 1 * MILLIMETRE


@pytest.mark.parametrize(
    "opk1, opk2, name",
    [((0.01, 0, 0), (0, 0.01, 0), "omega"), ((0, 0, 0.02), (0, 0.01, 0), "kappa"), ((0, 0, 0), (0, 0.01, 0.03), "kappa"),
     ((0, 0.01, 0), (0, 0.01, 0), "phi"), ((0, 0, 0), (0.2, 0.01, 0), "omega")],
)
def test_gospodinov_2021_paper_model_rejects_other_attitudes(opk1, opk2, name):
    """The paper's model (eqs. 9-14) allows only frame 2 tilted about Y: the error names the angle."""
    cam = Camera(0.1)
    poses = [Pose.from_opk([0, 0, 0], *opk1), Pose.from_opk([1000, 0, 0], *opk2)]
    xy = project([[0.0, 0.0, -1e4]], poses, cam)[:, :, :]
    with pytest.raises(InputError, match=name):
        intersect(xy, poses, cam, model="paper")


def test_paper_model_needs_two_frames():
    cam = Camera(0.1)
    poses = [Pose.from_opk([i * 100.0, 0, 0], 0, 0, 0) for i in range(3)]
    xy = project([[0.0, 0.0, -1e4]], poses, cam)
    with pytest.raises(InputError, match="exactly 2 frames"):
        intersect(xy, poses, cam, model="paper")


# ----------------------------------------------------------------------------------------
# Peers: OpenCV and COLMAP on the same rays
# ----------------------------------------------------------------------------------------
def orbital_scene(n_points=2000, noise=0.5e-6, seed=3, n_frames=2):
    """Lunar-like orbit: 100 km up, 3 frames 8 km apart, general attitudes, 0.5 um image noise."""
    rng = np.random.default_rng(seed)
    cam = Camera(0.1)
    poses = [
        Pose.from_opk([0, 0, 100e3], 0.002, -0.001, 0.01),
        Pose.from_opk([8e3, 150.0, 99.7e3], -0.003, 4 * DEGREE, 0.012),
        Pose.from_opk([16e3, 310.0, 98.8e3], 0.001, 8 * DEGREE, 0.008),
    ][:n_frames]
    pts = np.column_stack([rng.uniform(2e3, 8e3, n_points), rng.uniform(-3e3, 3e3, n_points), rng.uniform(-500, 500, n_points)])
    xy = project(pts, poses, cam) + rng.normal(0, noise, (n_frames, n_points, 2)) if noise else project(pts, poses, cam)
    return cam, poses, pts, xy


def test_opencv_triangulatepoints_orbital_noise():
    """cv2.triangulatePoints (linear DLT) on the same rays: equal to < 1 mm without noise;
    with 0.5 um image noise (sigma_Z ~ 9 m here) the two linear estimators (midpoint and
    DLT weight the rays slightly differently) differ by < 0.1 m, 1 % of sigma_Z."""
    for noise, tol in ((0.0, 1 * MILLIMETRE), (0.5e-6, 0.1 * METRE)):
        cam, poses, pts, xy = orbital_scene(noise=noise)
        res = intersect(xy, poses, cam)
        origin = poses[0].position
        h = cv2.triangulatePoints(
            opencv_projection(poses[0], origin), opencv_projection(poses[1], origin),
            opencv_normalised(xy[0], cam).T, opencv_normalised(xy[1], cam).T,
        )
        xyz_cv = (h[:3] / h[3]).T + origin
        assert np.abs(res.xyz - xyz_cv).max() < tol
        if noise:
            assert np.abs(res.xyz - pts).max() > 1 * METRE  # the noise is really there


def classic_midpoint(o1, d1, o2, d2):
    """Midpoint of the common perpendicular of two rays (unit directions)."""
    b, w = o2 - o1, d1 @ d2
    t = (b @ d1 - w * (b @ d2)) / (1 - w * w)
    s = (w * (b @ d1) - b @ d2) / (1 - w * w)
    return (o1 + t * d1 + o2 + s * d2) / 2


def test_pycolmap_triangulation_orbital_noise():
    """COLMAP 4.2 on the same rays at 0.5 um image noise (sigma_Z ~ 9 m): triangulate_point
    (DLT), triangulate_mid_point and triangulate_multi_view_point (3 frames) agree with
    'rigorous' to < 0.1 m (1 % of sigma_Z). For two rays 'rigorous' is the classic midpoint
    of the common perpendicular (checked to < 1e-6 m); COLMAP's mid point is not weighted
    the same way and differs from it by up to ~1 mm here."""
    cam, poses, pts, xy = orbital_scene(n_points=200, n_frames=3)
    origin = poses[0].position
    two = intersect(xy[:2], poses[:2], cam)
    three = intersect(xy, poses, cam)
    P = [opencv_projection(p, origin) for p in poses]
    T = [pycolmap.Rigid3d(p) for p in P]
    cam2_from_cam1 = T[1] * T[0].inverse()
    for k in range(len(pts)):
        n = [opencv_normalised(xy[i, k : k + 1], cam)[0] for i in range(3)]
        rays = np.array([[a, b, 1.0] / np.linalg.norm([a, b, 1.0]) for a, b in n])
        d = [cam.ray_from_photo(xy[i, k]) @ poses[i].rotation.T for i in range(2)]
        mid = classic_midpoint(poses[0].position, d[0], poses[1].position, d[1])
        assert np.abs(two.xyz[k] - mid).max() < 1e-6 * METRE
        colmap_mid = T[0].inverse() * pycolmap.triangulate_mid_point(cam2_from_cam1, rays[0], rays[1]).ravel() + origin
        assert np.abs(two.xyz[k] - colmap_mid).max() < 0.1 * METRE
        dlt = pycolmap.triangulate_point(P[0], P[1], n[0], n[1]).ravel() + origin
        assert np.abs(two.xyz[k] - dlt).max() < 0.1 * METRE
        multi = pycolmap.triangulate_multi_view_point(P, rays).ravel() + origin
        assert np.abs(three.xyz[k] - multi).max() < 0.1 * METRE


# ----------------------------------------------------------------------------------------
# Round trips (hypothesis)
# ----------------------------------------------------------------------------------------
angles = st.floats(-0.3, 0.3)


@settings(max_examples=40, deadline=None)
@given(
    opk=st.lists(angles, min_size=9, max_size=9),
    seed=st.integers(0, 2**31 - 1),
    model=st.sampled_from(["rigorous", "optimal"]),
)
def test_project_intersect_round_trip(opk, seed, model):
    """project -> intersect recovers random points seen by 3 random cameras to < 1 mm at ~10 km."""
    rng = np.random.default_rng(seed)
    cam = Camera(0.05, principal_point=(1e-4, -2e-4), distortion=Distortion(k1=-0.05, p1=1e-4))
    centres = rng.uniform(-1500, 1500, (3, 3)) + [0, 0, 10e3]
    poses = [Pose.from_opk(c, *opk[3 * i : 3 * i + 3]) for i, c in enumerate(centres)]
    pts = np.column_stack([rng.uniform(-600, 600, 50), rng.uniform(-600, 600, 50), rng.uniform(-300, 300, 50)])
    res = intersect(project(pts, poses, cam), poses, cam, model=model)
    good = res.flags == 0
    assert good.mean() > 0.9  # a few points may be (correctly) behind a tilted camera
    assert np.abs(res.xyz[good] - pts[good]).max() < 1 * MILLIMETRE
    assert np.all(res.reprojection_rms[good] < 1e-9 * METRE)


@settings(max_examples=60, deadline=None)
@given(st.floats(-math.pi + 1e-6, math.pi), st.floats(-math.pi / 2 + 1e-6, math.pi / 2 - 1e-6), st.floats(-math.pi + 1e-6, math.pi))
def test_opk_matrix_opk_round_trip(omega, phi, kappa):
    """omega, phi, kappa -> R -> omega, phi, kappa (away from gimbal lock) to 1e-9 rad."""
    back = opk_from_rotation(rotation_from_opk(omega, phi, kappa))
    assert np.allclose(back, [omega, phi, kappa], atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.floats(-0.5, 3999.5), st.floats(-0.5, 2999.5), st.floats(-1e-3, 1e-3), st.floats(-1e-3, 1e-3))
def test_pixel_photo_pixel_round_trip(col, row, x0, y0):
    """pixel -> photo -> pixel (the only conversion pair) to 1e-9 px."""
    cam = Camera(0.035, principal_point=(x0, y0), pixel_pitch=(4e-6, 4.2e-6), image_size=(4000, 3000))
    back = cam.pixel_from_photo(cam.photo_from_pixel([[col, row]]))
    assert np.allclose(back, [[col, row]], atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    k=st.tuples(st.floats(-0.2, 0.2), st.floats(-0.05, 0.05), st.floats(-0.01, 0.01), st.floats(-1e-3, 1e-3), st.floats(-1e-3, 1e-3)),
    seed=st.integers(0, 2**31 - 1),
)
def test_distort_undistort_round_trip_and_opencv(k, seed):
    """distort -> undistort to 1e-6 px; projection = cv2.projectPoints and undistortion =
    cv2.undistortPoints to 1e-6 px (OpenCV frame: y down, looking along +Z)."""
    rng = np.random.default_rng(seed)
    k1, k2, k3, p1, p2 = k
    cam = Camera(0.02, principal_point=(5e-5, -3e-5), pixel_pitch=5e-6, image_size=(2000, 1500),
                 distortion=Distortion(k1=k1, k2=k2, k3=k3, p1=p1, p2=p2))
    # points in our camera frame (looking along -Z), within a 0.4 rad half field
    p_cam = np.column_stack([rng.uniform(-0.35, 0.35, 30), rng.uniform(-0.25, 0.25, 30), -np.ones(30)]) * rng.uniform(5, 50, (30, 1))
    xy = cam.photo_from_camera(p_cam)
    px = cam.pixel_from_photo(xy)
    K = cam.camera_matrix_px()
    dist = cam.distortion.opencv_coefficients()
    p_cv = p_cam * [1.0, -1.0, -1.0]
    px_cv, _ = cv2.projectPoints(p_cv, np.zeros(3), np.zeros(3), K, dist)
    assert np.abs(px_cv[:, 0] - px).max() < 1e-6
    und = cam.undistort_photo(xy)
    assert np.abs(cam.pixel_from_photo(und) - cam.pixel_from_photo(cam.without_distortion().photo_from_camera(p_cam))).max() < 1e-6
    und_cv = cv2.undistortPoints(px.reshape(-1, 1, 2), K, dist, P=K, criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15))
    assert np.abs(und_cv[:, 0] - cam.pixel_from_photo(und)).max() < 1e-6


# ----------------------------------------------------------------------------------------
# Jacobians and covariance
# ----------------------------------------------------------------------------------------
def test_projection_jacobians_match_central_differences():
    """Analytic d(photo)/d(point) and d(photo)/d(S, omega, phi, kappa), distortion included,
    against central differences (step 1 mm, 1e-7 rad): agree to 1e-9 relative."""
    cam = Camera(0.05, principal_point=(1e-4, -2e-4), focal_length_y=0.0502,
                 distortion=Distortion(k1=-0.08, k2=0.01, k3=-0.001, p1=2e-4, p2=-1e-4))
    opk = np.array([0.05, -0.12, 0.3])
    S = np.array([120.0, -40.0, 3000.0])
    pose = Pose.from_opk(S, *opk)
    rng = np.random.default_rng(7)
    pts = np.column_stack([rng.uniform(-400, 400, 20), rng.uniform(-400, 400, 20), rng.uniform(-50, 50, 20)])
    Jp, Jq = projection_jacobians(pts, pose, cam)
    assert Jp.shape == (20, 2, 3) and Jq.shape == (20, 2, 6)
    for c in range(3):
        h = 1e-3
        dp = np.zeros(3)
        dp[c] = h
        num = (project(pts + dp, pose, cam) - project(pts - dp, pose, cam)) / (2 * h)
        assert np.allclose(Jp[:, :, c], num, rtol=1e-7, atol=1e-14)
        numS = (project(pts, Pose.from_opk(S + dp, *opk), cam) - project(pts, Pose.from_opk(S - dp, *opk), cam)) / (2 * h)
        assert np.allclose(Jq[:, :, c], numS, rtol=1e-7, atol=1e-14)
        ha = 1e-7
        da = np.zeros(3)
        da[c] = ha
        numA = (project(pts, Pose.from_opk(S, *(opk + da)), cam) - project(pts, Pose.from_opk(S, *(opk - da)), cam)) / (2 * ha)
        assert np.allclose(Jq[:, :, 3 + c], numA, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("model", ["optimal", "rigorous"])
def test_covariance_matches_monte_carlo(model):
    """Monte Carlo, 4000 trials of 1 um image noise on a 3-frame orbital point: the sample
    covariance matches the predicted one (optimal: (J^T J)^-1 sigma^2; rigorous: first-order
    propagation) within 10 % on the standard deviations and the X-Z correlation within 0.05."""
    cam, poses, _, _ = orbital_scene(n_points=1, noise=0.0, n_frames=3)
    point = np.array([[5e3, 400.0, 120.0]])
    sigma = 1e-6
    trials = 4000
    rng = np.random.default_rng(11)
    clean = project(point, poses, cam)  # (3, 1, 2)
    xy = np.repeat(clean, trials, axis=1) + rng.normal(0, sigma, (3, trials, 2))
    res = intersect(xy, poses, cam, model=model, sigma=sigma)
    assert np.all(res.flags == 0)
    sample = np.cov(res.xyz.T)
    predicted = intersect(clean, poses, cam, model=model, sigma=sigma).covariance[0]
    s_sample, s_pred = np.sqrt(np.diag(sample)), np.sqrt(np.diag(predicted))
    assert np.allclose(s_sample, s_pred, rtol=0.10)
    corr = lambda C: C[0, 2] / math.sqrt(C[0, 0] * C[2, 2])  # noqa: E731
    assert abs(corr(sample) - corr(predicted)) < 0.05
    assert s_pred[2] > 1 * METRE  # a real depth uncertainty (B/H ~ 0.16 at 100 km)


def central_difference_covariance(xy, poses, cam, sigma, h_rel=1e-6):
    """Test oracle: first-order propagation through ``intersect(model="rigorous")`` by central
    differences of every photo coordinate (step 1e-6 f); unobserved coordinates add nothing."""
    n, N = xy.shape[0], xy.shape[1]
    sigma = np.broadcast_to(np.asarray(sigma, float), (n,))
    cov = np.zeros((N, 3, 3))
    for i in range(n):
        for c, f in enumerate((cam.fx, cam.fy)):
            h = h_rel * f
            plus, minus = xy.copy(), xy.copy()
            plus[i, :, c] += h
            minus[i, :, c] -= h
            g = (intersect(plus, poses, cam).xyz - intersect(minus, poses, cam).xyz) / (2 * h)
            g = np.where(np.isfinite(xy[i, :, c])[:, None], g, 0.0)
            cov += sigma[i] ** 2 * g[:, :, None] * g[:, None, :]
    return cov


def random_geometry(rng, n_frames, n_points=300):
    """Random orbital-like frames (general attitudes, bases 5-15 km at 40-60 km) and points."""
    cam = Camera(rng.uniform(0.03, 0.1))
    centre = rng.uniform(-1e6, 1e6, 3)
    poses = [Pose.from_opk(centre + [k * rng.uniform(5e3, 15e3), rng.normal(0, 500), rng.normal(0, 500)],
                           *rng.normal(0, 0.05, 3)) for k in range(n_frames)]
    pts = centre + np.column_stack([rng.uniform(-4e3, 12e3, n_points), rng.uniform(-5e3, 5e3, n_points),
                                    -rng.uniform(4e4, 6e4, n_points)])
    xy = project(pts, poses, cam) + rng.normal(0, 2e-6, (n_frames, n_points, 2))
    return cam, poses, xy


@pytest.mark.parametrize("n_frames", [2, 3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rigorous_analytic_covariance_matches_central_differences(n_frames, seed):
    """The analytic first-order covariance of 'rigorous' (dx = -A^-1 [dd (d.r) + d (dd.r)])
    equals the central-difference propagation through the estimator to 1e-6 relative, on
    random geometries with per-frame sigmas (3 frames: some points seen by only 2)."""
    rng = np.random.default_rng(seed)
    cam, poses, xy = random_geometry(rng, n_frames)
    if n_frames == 3:
        xy[rng.integers(0, 3, 100), np.arange(100)] = np.nan
    sigma = rng.uniform(0.5e-6, 3e-6, n_frames)
    res = intersect(xy, poses, cam, sigma=sigma)
    assert np.all(res.ok)
    want = central_difference_covariance(xy, poses, cam, sigma)
    scale = np.abs(want).max(axis=(1, 2))
    assert np.all(np.abs(res.covariance - want).max(axis=(1, 2)) <= 1e-6 * scale)
    assert np.allclose(res.covariance, np.swapaxes(res.covariance, 1, 2), rtol=0, atol=0)


def test_rigorous_covariance_rotation_sensitivity_matches_central_differences():
    """rigorous_covariance's dP/dtheta for frame 2 turned about an axis equals central
    differences of the intersection with the turned pose (1e-6 relative), and its share
    sigma^2 s s^T is added to the image covariance."""
    from monostereo.geometry.point_covariance import rigorous_covariance
    from monostereo.geometry.rotation import rotation_from_opk

    rng = np.random.default_rng(5)
    cam, poses, xy = random_geometry(rng, 2)
    res = intersect(xy, poses, cam)
    axis = rotation_from_opk(*rng.normal(0, 0.5, 3))[:, 1]
    cov, sens = rigorous_covariance(xy, poses, cam, res.xyz, 1e-6, rotation_frame=1, rotation_axis=axis,
                                    rotation_sigma=3e-6)
    h = 1e-6
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    turned = [[poses[0], Pose(poses[1].position, rotation_from_axis(K, t) @ poses[1].rotation)] for t in (h, -h)]
    num = (intersect(xy, turned[0], cam).xyz - intersect(xy, turned[1], cam).xyz) / (2 * h)
    assert np.all(np.abs(sens - num).max(axis=1) <= 1e-6 * np.abs(num).max(axis=1))
    image_only, zero = rigorous_covariance(xy, poses, cam, res.xyz, 1e-6)
    assert np.all(zero == 0)
    assert np.allclose(cov, image_only + 9e-12 * sens[:, :, None] * sens[:, None, :], rtol=1e-12, atol=0)


def rotation_from_axis(K, t):
    """Rodrigues: the rotation by t (rad) about the unit axis of the skew matrix K."""
    return np.eye(3) + math.sin(t) * K + (1 - math.cos(t)) * K @ K


def test_sigma_per_frame_weights_the_optimal_estimate():
    """A frame with a 10x worse sigma gets 100x less weight: the optimal covariance shrinks
    compared with equal sigmas set to the worse value."""
    cam, poses, _, xy = orbital_scene(n_points=5, noise=0.0, n_frames=3)
    worst = intersect(xy, poses, cam, model="optimal", sigma=1e-5).sigma_xyz
    mixed = intersect(xy, poses, cam, model="optimal", sigma=[1e-6, 1e-6, 1e-5]).sigma_xyz
    assert np.all(mixed < worst)


# ----------------------------------------------------------------------------------------
# Flags, multi-frame tracks, odd geometry
# ----------------------------------------------------------------------------------------
def test_flags_behind_parallel_too_few_singular():
    """Behind, near-parallel, too few rays and singular each set their flag; NaN xyz only with
    too-few-rays or singular."""
    cam = Camera(0.1)
    poses = [Pose.from_opk([0, 0, 0], 0, 0, 0), Pose.from_opk([1000.0, 0, 0], 0, 0, 0)]
    pts = np.array([[200.0, 100.0, -5e3], [200.0, 100.0, -5e7], [200.0, 0.0, -5e3], [500.0, 0.0, -5e3]])
    xy = project(pts, poses, cam)
    xy[1, 2] = np.nan  # point 2 seen once
    # point 3: identical photo coordinates in both frames looking along the base -> use a ray
    # direction along +X from both centres: rays coincide (collinear with the base)
    xy[:, 3] = [1.0, 0.0]  # 1 m off-axis at f = 0.1 m: rays at 84 deg off nadir, parallel
    res = intersect(xy, poses, cam, min_angle_rad=1e-3)
    assert res.flags[0] == 0
    assert res.flags[1] & FLAG_NEAR_PARALLEL  # 1 km base at 50 000 km: 2e-5 rad
    assert res.flags[2] == FLAG_TOO_FEW_RAYS and np.all(np.isnan(res.xyz[2]))
    assert res.flags[3] & FLAG_SINGULAR and np.all(np.isnan(res.xyz[3]))
    # rays that diverge downwards meet above the cameras -> behind
    xy_div = np.array([[[-0.01, 0.0]], [[0.01, 0.0]]])
    res_div = intersect(xy_div, poses, cam)
    assert res_div.flags[0] & FLAG_BEHIND and res_div.xyz[0, 2] > 0
    for r in (res, res_div):
        nan_rows = np.any(np.isnan(r.xyz), axis=1)
        assert np.all(r.flags[nan_rows] & (FLAG_TOO_FEW_RAYS | FLAG_SINGULAR))


def test_multi_frame_tracks_with_gaps():
    """Five frames, each point seen in 2-5 of them (NaN elsewhere): exact points, and the
    miss distance is the 2-ray distance for 2 rays, the RMS ray distance for more."""
    rng = np.random.default_rng(5)
    cam = Camera(0.1)
    poses = [Pose.from_opk([i * 2000.0, 30.0 * i, 50e3], 0.001 * i, 0.01 * (i - 2), 0.0) for i in range(5)]
    pts = np.column_stack([rng.uniform(0, 8000, 300), rng.uniform(-2000, 2000, 300), rng.uniform(-100, 100, 300)])
    xy = project(pts, poses, cam)
    seen = rng.random((5, 300)) < 0.6
    seen[:2, :] |= seen.sum(axis=0) < 2  # at least 2 rays
    xy[~seen] = np.nan
    res = intersect(xy, poses, cam)
    assert np.all(res.flags == 0)
    assert np.abs(res.xyz - pts).max() < 1 * MILLIMETRE
    # now offset one observation of a 2-ray point by 10 um: the miss distance is the line distance
    k = int(np.flatnonzero(seen.sum(axis=0) == 2)[0])
    i, j = np.flatnonzero(seen[:, k])
    xy2 = xy.copy()
    xy2[j, k, 1] += 10e-6
    r2 = intersect(xy2[:, k : k + 1], poses, cam)
    o_i, d_i = poses[i].position, cam.ray_from_photo(xy2[i, k]) @ poses[i].rotation.T
    o_j, d_j = poses[j].position, cam.ray_from_photo(xy2[j, k]) @ poses[j].rotation.T
    n = np.cross(d_i, d_j)
    assert r2.miss_distance[0] == pytest.approx(abs(np.dot(o_j - o_i, n)) / np.linalg.norm(n), rel=1e-9)


def test_horizontal_rays_of_a_laboratory_camera():
    """A camera looking horizontally (cZ = 0 for its central ray) - the case where the two
    SPEC equations alone degenerate - intersects exactly (rigorous and optimal)."""
    cam = Camera(0.025)
    # both cameras look along +Y (omega = +90 deg turns the -Z axis to +Y), 0.5 m apart
    poses = [Pose.from_opk([0, 0, 0], 90 * DEGREE, 0, 0), Pose.from_opk([0.5, 0, 0], 90 * DEGREE, 0, 0)]
    pts = np.array([[0.25, 3.0, 0.0], [0.1, 2.5, 0.2], [0.4, 4.0, -0.3]])
    xy = project(pts, poses, cam)
    for model in ("rigorous", "optimal"):
        res = intersect(xy, poses, cam, model=model)
        assert np.all(res.flags == 0)
        assert np.abs(res.xyz - pts).max() < 1e-9 * METRE


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(xy=np.zeros((2, 3))), "shape"),
        (dict(xy=np.full((2, 1, 2), np.inf)), "inf"),
        (dict(poses="poses"), "Pose"),
        (dict(poses=[Pose.from_opk([0, 0, 0], 0, 0, 0)], xy=np.zeros((1, 1, 2))), "at least 2"),
        (dict(poses=[Pose.from_opk([0, 0, 0], 0, 0, 0), (0, 0, 0)]), "poses\\[1\\]"),
        (dict(poses=[Pose.from_opk([0, 0, 0], 0, 0, 0)] * 3), "3 poses"),
        (dict(model="bundle"), "bundle"),
        (dict(camera=0.1), "Camera"),
        (dict(sigma=-1.0), "sigma"),
        (dict(sigma=[1e-6, 1e-6, 1e-6]), "sigma"),
        (dict(min_angle_rad=float("nan")), "min_angle_rad"),
        (dict(max_iterations=0), "max_iterations"),
    ],
)
def test_bad_inputs_raise_input_error_naming_the_value(kwargs, match):
    args = dict(
        xy=np.zeros((2, 1, 2)),
        poses=[Pose.from_opk([0, 0, 0], 0, 0, 0), Pose.from_opk([1, 0, 0], 0, 0, 0)],
        camera=Camera(0.1),
        model="rigorous",
    )
    args.update(kwargs)
    with pytest.raises(InputError, match=match):
        intersect(args.pop("xy"), args.pop("poses"), args.pop("camera"), **args)


def test_nan_in_pose_is_rejected():
    """A Pose cannot hold NaN (its constructor raises), so intersect never sees one."""
    with pytest.raises(InputError, match="finite"):
        Pose.from_opk([0, np.nan, 0], 0, 0, 0)


def test_optimal_not_converged_flag_and_counts():
    """One Gauss-Newton step cannot meet a 1e-12 relative tolerance from a noisy start:
    FLAG_NOT_CONVERGED is set (coordinates kept); the default 10 iterations converge."""
    from monostereo import FLAG_NOT_CONVERGED

    cam, poses, pts, xy = orbital_scene(n_points=100, noise=2e-6, n_frames=3)
    short = intersect(xy, poses, cam, model="optimal", max_iterations=1)
    assert np.all(short.flags & FLAG_NOT_CONVERGED)
    assert np.all(np.isfinite(short.xyz))
    assert short.flag_counts()["not_converged"] == 100
    full = intersect(xy, poses, cam, model="optimal")
    assert np.all(full.ok)
    # the optimal estimate has a reprojection RMS no larger than the rigorous one
    rig = intersect(xy, poses, cam)
    assert np.all(full.reprojection_rms <= rig.reprojection_rms * (1 + 1e-9))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    model=st.sampled_from(["paper", "rigorous", "optimal"]),
    nan_fraction=st.floats(0.0, 0.7),
)
def test_never_a_silent_nan(seed, model, nan_fraction):
    """Random (often absurd) photo coordinates with random gaps: every NaN coordinate, miss
    distance or angle carries FLAG_TOO_FEW_RAYS or FLAG_SINGULAR; every point with fewer
    than 2 observations is flagged FLAG_TOO_FEW_RAYS."""
    rng = np.random.default_rng(seed)
    cam = Camera(0.05)
    n = 2 if model == "paper" else 3
    poses = [Pose.from_opk([0, 0, 0], 0, 0, 0), Pose.from_opk([300.0, 0, 0], 0, 0.02, 0), Pose.from_opk([600.0, 50, 0], 0.01, 0.04, 0)][:n]
    xy = rng.uniform(-0.05, 0.05, (n, 64, 2))
    xy[rng.random((n, 64)) < nan_fraction] = np.nan
    res = intersect(xy, poses, cam, model=model, sigma=1e-6)
    bad = np.any(np.isnan(res.xyz), axis=1) | np.isnan(res.miss_distance) | np.isnan(res.angle)
    assert np.all(res.flags[bad] & (FLAG_TOO_FEW_RAYS | FLAG_SINGULAR))
    few = np.sum(np.all(np.isfinite(xy), axis=2), axis=0) < 2
    assert np.all(res.flags[few] & FLAG_TOO_FEW_RAYS)
    assert np.all(np.isfinite(res.xyz[~few & ((res.flags & FLAG_SINGULAR) == 0)]))
