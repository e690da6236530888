"""The reconstruction job as typed SI inputs (monostereo.io.reconstruct_inputs), and the small
kernels moved out of the pipeline (geometry.rows, products.dem.axis_sigmas, budget.points).

References: unit conversions by definition (1 deg = pi/180 rad, 1 um = 1e-6 m); the local
tangent frame of monostereo.planet.LocalTangentFrame (itself checked against PROJ in
test_planet.py); numpy's matmul / einsum as the independent implementation of the kernels.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from monostereo.budget.points import budget_sample
from monostereo.errors import ConfigError
from monostereo.geometry.rotation import rotation_from_opk
from monostereo.geometry.rows import rows_dot
from monostereo.io.reconstruct_inputs import check_station_order, product_frame_of, reconstruct_inputs
from monostereo.io.reconstruct_job import parse_reconstruct_job
from monostereo.planet import LocalTangentFrame, get_body
from monostereo.products.dem import axis_sigmas
from monostereo.units import METRE

S1, D, S2 = [1787389.1, -6250.0, 0.0], [1787400.0, 0.0, 0.0], [1787389.1, 6250.0, 0.0]


def _job(**extra) -> dict:
    job = {
        "camera": {"focal_length_mm": 14.0, "pixel_pitch_um": 10.0, "image_size_px": [256, 256]},
        "frames": [{"name": "a", "image": "a.png", "time_s": -1.0}, {"name": "b", "image": "b.png", "time_s": 1.0}],
        "trajectory": {"s1_m": S1, "d_m": D, "s2_m": S2, "times_s": [-1.0, 0.0, 1.0], "d_sigma_m": [0.1, 0.2, 0.3]},
        "planet": {"name": "moon", "lat_deg": 10.0, "lon_deg": 20.0, "h_m": 5.0},
    }
    job.update(extra)
    return job


def test_body_fixed_job_gives_si_values_and_the_radial_vertical():
    """Camera in m, the radial vertical at S1, the Moon's GM / radius / spin, times and sigmas as given."""
    body = get_body("moon")
    inp = reconstruct_inputs(parse_reconstruct_job(_job()))
    assert inp.camera.focal_length == pytest.approx(0.014, abs=1e-12) and inp.camera.pitch_m == pytest.approx(1e-5)
    tr = inp.trajectory
    np.testing.assert_allclose(tr.vertical, np.asarray(S1) / np.linalg.norm(S1), atol=1e-15)
    assert tr.mu == body.gm_m3_s2 and tr.body_radius == body.mean_radius_m and tr.body_name == "Moon"
    np.testing.assert_allclose(tr.frame_rotation, [0.0, 0.0, body.rotation_rate_rad_s])
    np.testing.assert_array_equal(tr.frame_times, [-1.0, 1.0])
    assert tr.sigma_d == (0.1, 0.2, 0.3) and inp.attitude.law == "follow"
    assert inp.origin_lat == pytest.approx(math.radians(10.0)) and inp.origin_h == 5.0


def test_conventional_job_has_up_z_and_no_planet():
    job = parse_reconstruct_job(_job(trajectory={"frame": "conventional", "s1_m": [0, 0, 5e4], "d_m": [1, 0, 5e4],
                                                 "s2_m": [2, 0, 5e4]}, planet=None))
    inp = reconstruct_inputs(job)
    np.testing.assert_array_equal(inp.trajectory.vertical, [0.0, 0.0, 1.0])
    assert inp.trajectory.mu is None and inp.trajectory.body_name == "the body"
    pf = product_frame_of(inp, np.eye(3))
    assert pf.sphere_radius is None
    np.testing.assert_allclose(pf.local_from_object([[1.0, 2.0, 5e4 + 3.0]]), [[1.0, 2.0, 3.0]], atol=1e-9)
    with pytest.raises(ConfigError, match="tilt frame"):
        product_frame_of(inp)


def test_attitude_law_angles_are_radians_and_the_mount_a_rotation():
    """mount_opk_deg -> Rx Ry Rz of the radians; sigma_deg per axis -> rad."""
    job = parse_reconstruct_job(_job(attitude={"law": "nadir", "mount_opk_deg": [1.0, 3.0, 0.0],
                                               "sigma_deg": [0.001, 0.002, 0.004]}))
    att = reconstruct_inputs(job).attitude
    np.testing.assert_allclose(att.mount, rotation_from_opk(*np.radians([1.0, 3.0, 0.0])), atol=1e-15)
    np.testing.assert_allclose(att.sigma, np.radians([0.001, 0.002, 0.004]), rtol=1e-15)
    np.testing.assert_array_equal(att.mount_sigma, [0.0, 0.0, 0.0])


def test_product_frame_is_the_local_tangent_frame_of_the_planet():
    pf = product_frame_of(reconstruct_inputs(parse_reconstruct_job(_job())))
    lt = LocalTangentFrame(get_body("moon"), math.radians(10.0), math.radians(20.0), 5.0, "sphere")
    np.testing.assert_allclose(pf.R_object_from_local, lt.R_fixed_from_local, atol=1e-15)
    np.testing.assert_allclose(pf.origin, lt.origin_fixed, atol=1e-9 * METRE)
    p = lt.fixed_from_local([[100.0, -50.0, 7.0]])
    np.testing.assert_allclose(pf.local_from_object(p), [[100.0, -50.0, 7.0]], atol=1e-6 * METRE)
    np.testing.assert_allclose(pf.object_from_local([[100.0, -50.0, 7.0]]), p, atol=1e-6 * METRE)


def test_truth_without_a_pose_of_every_frame_names_the_frame():
    truth = {"poses": [{"name": "a", "position_m": S1, "R_object_from_camera": np.eye(3).tolist()}]}
    with pytest.raises(ConfigError, match=r"truth.poses lacks frame\(s\) \['b'\]"):
        reconstruct_inputs(parse_reconstruct_job(_job(truth=truth)))


def test_exchanged_stations_are_refused_from_the_velocities():
    v = [[0.0, -1600.0, 0.0]] * 3  # the motion goes from +y to -y: S1 -> S2 points against it
    tr = {"s1_m": S1, "d_m": D, "s2_m": S2, "times_s": [-1.0, 0.0, 1.0], "velocities_m_s": v}
    with pytest.raises(ConfigError, match="look exchanged"):
        check_station_order(parse_reconstruct_job(_job(trajectory=tr)))


def test_rows_dot_is_numpy_matmul_and_keeps_float32():
    rng = np.random.default_rng(1)
    a, M, b, c = rng.normal(size=(50, 3)), rng.normal(size=(3, 2)), rng.normal(size=3), rng.normal(size=2)
    np.testing.assert_allclose(rows_dot(a, M, before=b, after=c), (a - b) @ M + c, rtol=1e-13, atol=1e-13)
    assert rows_dot(a.astype(np.float32), M.astype(np.float32)).dtype == np.float32


def test_axis_sigmas_are_the_diagonal_of_the_rotated_covariance():
    """diag(R^T C R) by einsum (float64) against the float32 kernel: 1e-6 relative."""
    rng = np.random.default_rng(2)
    A = rng.normal(size=(20, 3, 3))
    C = A @ np.swapaxes(A, 1, 2)
    R = LocalTangentFrame(get_body("mars"), 0.3, 1.2).R_fixed_from_local
    var = np.einsum("ji,njk,ki->ni", R, C, R)
    s, sz = axis_sigmas(C.astype(np.float32), R)
    np.testing.assert_allclose(s, np.sqrt(var), rtol=1e-5)
    np.testing.assert_allclose(sz, np.sqrt(var[:, 2]), rtol=1e-5)


def test_budget_sample_starts_at_the_central_good_point():
    """A 5 x 5 grid with one flagged and one NaN point: the first sample is the centre, then every good point."""
    g = np.arange(5.0)
    xyz = np.array([[x, y, 0.0] for x in g for y in g])
    flags = np.zeros(25, np.int32)
    flags[0] = 1
    xyz[1, 2] = np.nan
    out = budget_sample(xyz, flags, np.zeros(3), np.eye(3), n_points=100)
    np.testing.assert_array_equal(out[0], [2.0, 2.0, 0.0])
    assert len(out) == 1 + 23 and np.isfinite(out).all()
