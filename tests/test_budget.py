"""The error budget: closed forms, the core's estimators, and the Monte Carlo against the analytic sigmas.

References: paper §2.1 (paper model 236 m), §2.3 (parabola on a circle), §2.6 (d alpha / dD = 8 / c);
Kraus, Photogrammetry vol. 1, normal case precision sigma_Z = (H/B)(H/f) sqrt(2) sigma_x.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from monostereo import Camera, Pose, project
from monostereo.budget.analytic import (
    SOURCES,
    ErrorSources,
    _alpha_jacobian,
    d_sigma_to_halve,
    paper_model_error,
    point_budget,
    reconstruction_budget,
    tilt_gradient,
    tilt_method_bias,
    tilt_sigma,
)
from monostereo.budget.montecarlo import intersect_batch, monte_carlo, tilt_batch
from monostereo.budget.plan import build_geometry, local_frames
from monostereo.budget.study import analytic_at, plan_study, sweep_base, tilt_error_vs_arc
from monostereo.io.plan_file import PlanFile, load_plan, plan_from_dict, validate_plan_file
from monostereo.errors import ConfigError, InputError
from monostereo.geometry.intersection import intersect
from monostereo.geometry.jacobians import projection_jacobians
from monostereo.geometry.rotation import ry
from monostereo.geometry.trajectory import tilt_from_three_points
from monostereo.units import DEGREE, KILOMETRE, METRE, MICROMETRE

RADIAN = 1.0
R_MOON_ORBIT = 1837.4 * KILOMETRE
MU_MOON = 4.902800118e12


def _arc(r, theta):
    """S1, D, S2 on a planet-centred circle of radius r, D at the middle, moving along +X at D."""
    return [r * np.array([math.sin(a), 0.0, math.cos(a)]) for a in (-theta / 2, 0.0, theta / 2)]


@pytest.fixture(scope="module")
def plan_geometry():
    return build_geometry(plan_from_dict({}))


@pytest.fixture(scope="module")
def sources():
    return plan_from_dict({}).sources


# ---------------------------------------------------------------------------------------------
# closed forms of the tilt
# ---------------------------------------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(theta=st.floats(1e-4, 1.0))
def test_parabola_tilt_on_circle_is_2_atan_2_tan_theta_over_4(theta):
    """paper §2.3: the chord-axis parabola through a circular arc with D at the middle turns by
    2 atan(2 tan(theta/4)); the circle is exact. Core and batched versions, to 1e-11 rad."""
    s1, d, s2 = _arc(R_MOON_ORBIT, theta)
    expected = 2 * math.atan(2 * math.tan(theta / 4))
    tol = 1e-11 * RADIAN  # rounding: eps |S| / c reaches 2e-12 rad for the shortest chords (184 m)
    assert abs(tilt_from_three_points(s1, d, s2, "parabola").alpha - expected) < tol
    assert abs(tilt_batch(s1[None], d[None], s2[None], method="parabola")[0] - expected) < tol
    assert abs(tilt_batch(s1[None], d[None], s2[None], method="circle")[0] - theta) < tol
    assert abs(tilt_method_bias(s1, d, s2, theta, method="parabola") - (expected - theta)) < tol


@pytest.mark.parametrize("method", ["parabola", "circle", "kepler"])
def test_spec_2_6_d_sensitivity_is_8_over_c(method):
    """paper §2.6: with chord c = 10 km and D at the middle, d alpha / dD (perpendicular to the chord)
    = 8 / c, so 1 cm in D gives 8e-6 rad (to 1e-9 rad); along the chord and the normal: zero."""
    c = 10 * KILOMETRE
    theta = 2 * math.asin(c / (2 * R_MOON_ORBIT))
    s1, d, s2 = _arc(R_MOON_ORBIT, theta)
    _, g = tilt_gradient(s1, d, s2, method=method, mu=MU_MOON)
    assert g[1, 2] == pytest.approx(8 / c, rel=1e-4)
    assert abs(g[1, 0]) < 1e-9 and abs(g[1, 1]) < 1e-9
    budget = tilt_sigma(s1, d, s2, ErrorSources(d=0.01 * METRE), method=method, mu=MU_MOON)
    assert abs(budget.sigma - 8e-6) < 1e-9 * RADIAN
    # S1 and S2 perpendicular to the chord: -4 / c each (the sagitta is D - (S1 + S2) / 2)
    assert g[0, 2] == pytest.approx(-4 / c, rel=1e-4) and g[2, 2] == pytest.approx(-4 / c, rel=1e-4)


def test_spec_2_6_d_sensitivity_at_laboratory_scale():
    """The default finite-difference step follows the chord: a 1 m chord on a 100 m circle still
    gives d alpha / dD = 8 / c (1e-4 relative)."""
    c = 1.0 * METRE
    theta = 2 * math.asin(c / (2 * 100.0))
    _, g = tilt_gradient(*_arc(100.0, theta), method="circle")
    assert g[1, 2] == pytest.approx(8 / c, rel=1e-4)


@pytest.mark.parametrize("method", ["parabola", "circle", "kepler"])
def test_batched_tilt_equals_core_tilt_from_three_points(method):
    """montecarlo.tilt_batch reproduces geometry.trajectory.tilt_from_three_points (to 1e-11 rad)."""
    rng = np.random.default_rng(3)
    s1, d, s2 = _arc(R_MOON_ORBIT, 0.006)
    p1, pd, p2 = (p + rng.normal(0, 0.05, (20, 3)) for p in (s1, d, s2))
    core = [tilt_from_three_points(p1[i], pd[i], p2[i], method, mu=MU_MOON).alpha for i in range(20)]
    np.testing.assert_allclose(tilt_batch(p1, pd, p2, method=method), core, atol=1e-11 * RADIAN, rtol=0)


# ---------------------------------------------------------------------------------------------
# points: the normal case, the core's intersection, the Jacobians
# ---------------------------------------------------------------------------------------------
def test_kraus_normal_case_sigma_z_flat():
    """Kraus (normal case precision): two vertical frames at height H, base B, point under the middle
    of the base: sigma_Z = (H/B)(H/f) sqrt(2) sigma_x exactly at first order (1e-9 relative)."""
    H, B, f, sx = 100 * KILOMETRE, 10 * KILOMETRE, 0.1, 2.1 * MICROMETRE
    cam = Camera(f)
    poses = [Pose.from_opk([-B / 2, 0, H], 0, 0, 0), Pose.from_opk([B / 2, 0, H], 0, 0, 0)]
    pb = point_budget([[0.0, 0.0, 0.0]], cam, poses, ErrorSources(image=sx), tilt_coupled=False)
    assert pb.sigma_local[0, 2] == pytest.approx((H / B) * (H / f) * math.sqrt(2) * sx, rel=1e-9)
    # and sigma_X = (H/f) sigma_x / sqrt(2), sigma_Y = (H/f) sigma_x / sqrt(2)
    assert pb.sigma_local[0, 0] == pytest.approx(H / f * sx / math.sqrt(2), rel=1e-9)


@pytest.mark.parametrize("attitude", ["inertial", "velocity"])
def test_kraus_normal_case_on_the_lunar_orbit(attitude):
    """The plan's pair (Moon, H = 100 km, B = 10 km): image-only sigma_Z within 2 % of the normal
    case formula, for the parallel (inertial) and the velocity-following attitude."""
    plan = plan_from_dict({"attitude": {"law": attitude}})
    g = build_geometry(plan)
    src = plan.sources
    pb = analytic_at(g, src.only("image"), g.point)
    expected = (g.altitude / g.base) * (g.altitude / g.camera.focal_length) * math.sqrt(2) * src.image
    assert pb.sigma_local[0, 2] == pytest.approx(expected, rel=0.02)


def test_image_covariance_equals_intersect_optimal_covariance(plan_geometry, sources):
    """The analytic image covariance (J^T J)^-1 sigma^2 equals geometry.intersection's optimal
    covariance (its own Gauss-Newton normal matrix) to 1e-6 relative."""
    g = plan_geometry
    pts = g.grid[:10]
    pb = analytic_at(g, sources, pts)
    xy = project(pts, list(g.poses), g.camera)
    res = intersect(xy, list(g.poses), g.camera, model="optimal", sigma=sources.image)
    np.testing.assert_allclose(pb.by_source["image"], res.covariance, rtol=1e-6, atol=1e-9 * METRE**2)


def test_batched_intersection_equals_core_optimal(plan_geometry):
    """montecarlo.intersect_batch = intersect(model="optimal") on noisy coordinates (to 1 mm)."""
    g = plan_geometry
    pts = g.grid[:6]
    rng = np.random.default_rng(5)
    xy = project(pts, list(g.poses), g.camera) + rng.normal(0, 5e-6, (2, 6, 2))
    core = intersect(xy, list(g.poses), g.camera, model="optimal").xyz
    S = np.stack([p.position for p in g.poses])[None]
    R = np.stack([p.rotation for p in g.poses])[None]
    ours = intersect_batch(xy[None], S, R, np.array([g.camera.fx]), np.zeros((1, 2)))[0]
    np.testing.assert_allclose(ours, core, atol=1e-3 * METRE, rtol=0)


def test_alpha_jacobian_matches_finite_difference_of_project(plan_geometry):
    """d(photo)/d(alpha) for R2 -> R2 Ry(alpha) from the core's Jacobian = central difference of
    project (to 1e-9 m/rad relative)."""
    g = plan_geometry
    pts = g.grid[:5]
    pose = g.poses[1]
    J, _ = projection_jacobians(pts, pose, g.camera)
    h = 1e-7
    plus = project(pts, Pose(pose.position, pose.rotation @ ry(h)), g.camera)
    minus = project(pts, Pose(pose.position, pose.rotation @ ry(-h)), g.camera)
    np.testing.assert_allclose(_alpha_jacobian(pts, pose, J), (plus - minus) / (2 * h), rtol=1e-6, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# systematic errors
# ---------------------------------------------------------------------------------------------
def test_spec_2_1_paper_model_error_is_236_m():
    """paper §2.1: H = 400 km, f = 0.1 m, a point 20 km off nadir, alpha = 1 deg, B = 10 km: the
    paper's simplified cosines are off by about 236 m, mostly in Z (to 1 m)."""
    cam = Camera(0.1)
    poses = [Pose.from_opk([0, 0, 400 * KILOMETRE], 0, 0, 0),
             Pose.from_opk([10 * KILOMETRE, 0, 400 * KILOMETRE], 0, 1 * DEGREE, 0)]
    e = paper_model_error([[20 * KILOMETRE, 0, 0]], cam, poses)[0]
    assert np.linalg.norm(e) == pytest.approx(236 * METRE, abs=1 * METRE)
    assert abs(e[2]) > 0.99 * np.linalg.norm(e)


def test_paper_model_error_vanishes_for_the_inertial_pair():
    """Without a tilt the paper's cosines are exact: error below 1 um."""
    g = build_geometry(plan_from_dict({"attitude": {"law": "inertial"}, "study": {"grid": 3}}))
    assert np.abs(paper_model_error(g.grid, g.camera, g.poses)).max() < 1e-6 * METRE


def test_curve_methods_against_the_true_tilt():
    """Circle and kepler are exact on a circular orbit (1e-11 rad); the parabola follows
    theta^3 / 16 (5 % at a 1000 km arc)."""
    data = tilt_error_vs_arc(plan_from_dict({}), arcs_km=[10.0, 100.0, 1000.0])
    assert np.all(data["error_rad"]["circle"] < 1e-11) and np.all(data["error_rad"]["kepler"] < 1e-11)
    np.testing.assert_allclose(data["error_rad"]["parabola"], data["theta_rad"] ** 3 / 16, rtol=0.05)


# ---------------------------------------------------------------------------------------------
# Monte Carlo against the analytic sigmas
# ---------------------------------------------------------------------------------------------
def test_monte_carlo_agrees_with_analytic_all_sources_10_percent(plan_geometry, sources):
    """10^4 trials, every source at the plan's sigma: sigma_alpha and sigma_x, y, z of three points
    (middle, inside, corner of the overlap) within 10 % of the analytic ones."""
    g = plan_geometry
    pts = g.grid[[0, len(g.grid) // 3, -1]]
    pb = analytic_at(g, sources, pts)
    mc = monte_carlo(pts, g.camera, g.poses, sources, d=g.d, method="parabola", velocities=g.velocities[[0, 2]],
                     frame=local_frames(pts), trials=10_000, seed=1)
    np.testing.assert_allclose(mc.sigma_local, pb.sigma_local, rtol=0.10)
    assert mc.sigma_alpha == pytest.approx(pb.tilt.sigma, rel=0.10)


@pytest.mark.parametrize("source", [s for s in SOURCES])
def test_monte_carlo_agrees_with_analytic_per_source(plan_geometry, sources, source):
    """Each source alone, 10^4 trials: sigma_Z (or sigma_XY for the principal point, which moves the
    point sideways only) within 10 % of the analytic value."""
    g = plan_geometry
    src = sources.only(source)
    pb = analytic_at(g, src, g.point)
    mc = monte_carlo(g.point, g.camera, g.poses, src, d=g.d, velocities=g.velocities[[0, 2]],
                     frame=local_frames(g.point), trials=10_000, seed=2)
    axis = 0 if source == "principal_point" else 2
    assert mc.sigma_local[0, axis] == pytest.approx(pb.sigma_local[0, axis], rel=0.10)


def test_monte_carlo_is_reproducible_and_chunked(plan_geometry, sources):
    """Same seed and chunk -> identical numbers; a different chunk size -> statistically equal."""
    g = plan_geometry
    kw = dict(d=g.d, velocities=g.velocities[[0, 2]], frame=local_frames(g.point), trials=3000, seed=7)
    a = monte_carlo(g.point, g.camera, g.poses, sources, chunk=1000, **kw)
    b = monte_carlo(g.point, g.camera, g.poses, sources, chunk=1000, **kw)
    c = monte_carlo(g.point, g.camera, g.poses, sources, chunk=3000, **kw)
    assert a.sigma_local.tolist() == b.sigma_local.tolist()
    np.testing.assert_allclose(c.sigma_local, a.sigma_local, rtol=0.15)


# ---------------------------------------------------------------------------------------------
# plan, study, reconstruction budget
# ---------------------------------------------------------------------------------------------
def test_plan_defaults_study_matches_analytic_and_monte_carlo():
    """The default plan (Moon, 100 km, f = 100 mm, 10 km base): MC (10^4) within 10 % of analytic,
    B/H = 0.1, about 6.1 s between frames; D does not dominate with 1 cm."""
    out = plan_study(plan_from_dict({}), monte_carlo_trials=10_000)
    for key in ("sigma_alpha_rad", "sigma_x_m", "sigma_y_m", "sigma_z_m"):
        assert out["monte_carlo"][key] == pytest.approx(out[key], rel=0.10)
    assert out["geometry"]["b_over_h"] == pytest.approx(0.1, rel=1e-9)
    assert out["geometry"]["time_between_frames_s"] == pytest.approx(6.12, abs=0.01)
    assert out["dominant_source"] == "image"


def test_time_between_frames_gives_the_same_pair_as_its_base():
    """time_between_frames_s = theta / n and base_km = 2 r sin(theta / 2) describe the same pair (1 um)."""
    g = build_geometry(plan_from_dict({"orbit": {"base_km": 10.0}, "study": {"grid": 1}}))
    dt = g.times[2] - g.times[0]
    h = build_geometry(plan_from_dict({"orbit": {"time_between_frames_s": float(dt)}, "study": {"grid": 1}}))
    assert abs(h.base - g.base) < 1e-6 * METRE


def test_d_sigma_to_halve_halves_sigma_z(plan_geometry, sources):
    """With D dominant (0.1 m), re-running with the returned D sigma halves sigma_Z (1e-9 relative)."""
    g = plan_geometry
    src = sources.with_(d=0.1)
    rb = reconstruction_budget(g.camera, g.poses, g.s1, g.d, g.s2, sources=src, points=g.grid[:1],
                               frame=local_frames(g.grid[:1]), velocities=g.velocities[[0, 2]])
    assert rb.dominant_source == "d"
    half = rb.d_sigma_to_halve_sigma_z_m
    rb2 = reconstruction_budget(g.camera, g.poses, g.s1, g.d, g.s2, sources=src.with_(d=half), points=g.grid[:1],
                                frame=local_frames(g.grid[:1]), velocities=g.velocities[[0, 2]])
    assert rb2.sigma_z[0] == pytest.approx(rb.sigma_z[0] / 2, rel=1e-9)
    assert d_sigma_to_halve(10.0, 1.0, 0.01) is None


def test_reconstruction_budget_summary_and_defaults(plan_geometry):
    """Image sigma in pixels, radial (east/north/up) frame, times for velocities; the sources add in
    quadrature to the total (1e-9 relative); the radial frame's z at the middle point is the plan's."""
    g = plan_geometry
    rb = reconstruction_budget(g.camera, g.poses, g.s1, g.d, g.s2, image_sigma_px=0.3, points=g.grid,
                               sources=ErrorSources(d=0.01, timing=1e-5), times=g.times)
    s = rb.summary()
    for key in ("sigma_alpha_rad", "sigma_x_m", "sigma_y_m", "sigma_z_m", "sigma_z_by_source_m", "dominant_source",
                "d_sigma_to_halve_sigma_z_m", "sigma_z_rms_m"):
        assert key in s
    assert s["sources"]["image"] == pytest.approx(0.3 * 7e-6)
    total = math.sqrt(sum(v**2 for v in s["sigma_z_by_source_m"].values()))
    assert total == pytest.approx(s["sigma_z_m"], rel=1e-9)
    plan_frame = reconstruction_budget(g.camera, g.poses, g.s1, g.d, g.s2, image_sigma_px=0.3, points=g.grid[:1],
                                       sources=ErrorSources(d=0.01, timing=1e-5), times=g.times,
                                       frame=local_frames(g.grid[:1]))
    assert plan_frame.sigma_z[0] == pytest.approx(rb.sigma_z[0], rel=1e-9)
    assert rb.sigma_z.shape == (len(g.grid),)
    table = rb.report_table()  # the shape monostereo.report.reconstruction's ReportInputs.budget takes
    assert set(table) == set(SOURCES) and table["d"]["sigma_z_m"] == pytest.approx(s["sigma_z_by_source_m"]["d"])
    with pytest.raises(InputError, match="points"):
        reconstruction_budget(g.camera, g.poses, g.s1, g.d, g.s2)


def test_reconstruction_budget_rejects_stations_off_the_poses(plan_geometry):
    g = plan_geometry
    with pytest.raises(InputError, match="s1 = .* from the projection centre"):
        reconstruction_budget(g.camera, g.poses, g.s1 + 10.0, g.d, g.s2)


def test_sweep_base_sigma_z_falls_with_the_base():
    data = sweep_base(plan_from_dict({}), bases_km=[2.0, 5.0, 10.0, 20.0])
    assert np.all(np.diff(data["sigma_z_m"]) < 0)


def test_plan_errors_name_the_value(tmp_path):
    with pytest.raises(ConfigError, match="unknown key 'orbit.altitude'"):
        p = tmp_path / "p.toml"
        p.write_text("[orbit]\naltitude = 100\n")
        load_plan(p)
    with pytest.raises(ConfigError, match="not both"):
        validate_plan_file({"orbit": {"base_km": 5, "time_between_frames_s": 3}})
    with pytest.raises(InputError, match="base 4000 km: longer than"):
        build_geometry(plan_from_dict({"orbit": {"base_km": 4000.0}}))
    with pytest.raises(ConfigError, match="--altitude-km = -1"):
        PlanFile().updated({"orbit.altitude_km": -1.0}, labels={"orbit.altitude_km": "--altitude-km"})
    with pytest.raises(InputError, match="error source d = -1"):
        ErrorSources(d=-1)


def test_monte_carlo_models_the_distorted_camera_like_the_analytic_budget(plan_geometry, sources):
    """A strongly distorted lens (k1 = -0.2, p1 = 1e-3): the Monte Carlo projects with the
    distortion and undistorts with the same model, so its sigmas match the analytic budget's
    (which differentiates through the distortion) within 10 %, at the corner of the overlap,
    where the distortion is largest. Reference: the analytic first-order budget."""
    from dataclasses import replace as dc_replace

    from monostereo.geometry.camera import Distortion

    g = plan_geometry
    cam = dc_replace(g.camera, distortion=Distortion(k1=-0.2, p1=1e-3))
    src = sources.only("image")
    pts = g.grid[[-1]]
    g2 = dc_replace(g, camera=cam)
    pb = analytic_at(g2, src, pts)
    mc = monte_carlo(pts, cam, g.poses, src, d=g.d, velocities=g.velocities[[0, 2]], frame=local_frames(pts),
                     trials=10_000, seed=3)
    np.testing.assert_allclose(mc.sigma_local, pb.sigma_local, rtol=0.10)
    assert np.all(np.abs(mc.mean_error) < 4 * mc.sigma_local / np.sqrt(mc.trials))
    shift_px = np.abs(project(pts, g.poses[0], cam) - project(pts, g.poses[0], cam.without_distortion())).max() / 7e-6
    assert shift_px > 3  # the lens matters here (7 um pixels)


@pytest.mark.parametrize("flat, value, new", [
    ("altitude_km", 120.0, "orbit.altitude_km"),
    ("planet", "mars", "planet.name"),
    ("attitude", "inertial", "attitude.law"),
    ("focal_length_mm", 50.0, "camera.focal_length_mm"),
    ("d_sigma_m", 0.1, "trajectory.d_sigma_m"),
    ("image_sigma_px", 0.5, "errors.image_sigma_px"),
    ("trials", 0, "study.trials"),
])
def test_old_flat_plan_keys_name_the_new_key(tmp_path, flat, value, new):
    """Plan files use the [planet], [camera], [attitude] tables of scene and job files (issue 10):
    every flat key of the old plan files is refused with a RenamedKeyError naming its new place,
    also inside the old [plan] table."""
    import tomli_w

    from monostereo.errors import RenamedKeyError

    for data in ({flat: value}, {"plan": {flat: value}}):
        p = tmp_path / "old.toml"
        p.write_text(tomli_w.dumps(data))
        with pytest.raises(RenamedKeyError, match=f"'{flat}' is now '{new}'") as info:
            load_plan(p)
        assert info.value.old == flat and info.value.new == new


def test_plan_file_tables_are_the_scene_and_job_models(tmp_path):
    """The plan's [camera] is the one CameraConfig (a job's keys: image_size_px [w, h], a pitch per
    axis), its [planet] the one PlanetConfig (planet.body is refused naming planet.name); the SI
    plan equals the default's where the file repeats the defaults."""
    from monostereo.errors import RenamedKeyError
    from monostereo.io.config_models import CameraConfig, PlanetConfig

    assert PlanFile.model_fields["camera"].annotation is CameraConfig
    assert PlanFile.model_fields["planet"].annotation is PlanetConfig
    p = tmp_path / "plan.toml"
    p.write_text('[planet]\nname = "moon"\n[orbit]\naltitude_km = 100.0\nbase_km = 10.0\n'
                 '[camera]\nfocal_length_mm = 100.0\npixel_pitch_um = 7.0\nimage_size_px = [4096, 4096]\n'
                 '[attitude]\nlaw = "velocity"\n')
    a, b = load_plan(p), plan_from_dict({})
    assert a.camera == b.camera and a.altitude == b.altitude == 100e3 and a.base == b.base == 10e3
    with pytest.raises(RenamedKeyError, match="'planet.body' is now 'planet.name'"):
        plan_from_dict({"planet": {"body": "mars"}})
    with pytest.raises(ConfigError, match="camera.pixel_pitch_um"):
        plan_from_dict({"camera": {"focal_length_mm": 50.0, "image_size_px": [100, 100]}})
    with pytest.raises(ConfigError, match="attitude.mount_opk_deg"):
        plan_from_dict({"attitude": {"law": "nadir", "mount_opk_deg": [0, 1, 0]}})
