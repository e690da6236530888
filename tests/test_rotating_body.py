"""Rotating body seen by a fixed camera = fixed body seen by the equivalent moving camera.

References: Gospodinov (2021) §1 and eq. 1 (B = 2 L tan(a/2)); paper §2.2 (the chord
2 L sin(a/2) is the base; the paper's value is too long by sec(a/2)); relativity of motion
(the projection identity below, independent of how the equivalent pose is built).
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from monostereo import Camera, Pose, project
from monostereo.errors import InputError
from monostereo.geometry.rotating_body import (
    SpinAxis,
    angles_from_spin,
    body_from_lab,
    chord_base,
    equivalent_pose,
    equivalent_pose_from_body_rotation,
    equivalent_poses,
    lab_from_body,
    paper_base,
    precessing_body_rotation,
    spin_geometry,
)
from monostereo.geometry.rotation import rotation_from_axis_angle, ry, rz
from monostereo.geometry.trajectory import tilt_from_three_points
from monostereo.units import DEGREE, METRE


vec = st.tuples(*[st.floats(-10.0, 10.0)] * 3)
nonzero_dir = vec.filter(lambda v: np.linalg.norm(v) > 1e-2)
angle = st.floats(-3.0, 3.0).filter(lambda a: abs(a) > 1e-3)
opk = st.tuples(*[st.floats(-3.1, 3.1)] * 3)


@settings(max_examples=80, deadline=None)
@given(o=vec, k=nonzero_dir, s=vec, att=opk, a=angle, x=vec)
def test_rotated_point_in_fixed_camera_equals_point_in_equivalent_camera(o, k, s, att, a, x):
    """Relativity of motion: R0^T (O + R_k(a)(X - O) - S0) == R2^T (X - S2) to 1e-9 m."""
    cam = Pose.from_opk(s, *att)
    lab = lab_from_body([x], a, o, k)
    eq = equivalent_pose(cam, a, o, k)
    np.testing.assert_allclose(cam.camera_from_object(lab), eq.camera_from_object([x]), atol=1e-9 * METRE)


def test_projection_of_a_spinning_body_matches_the_moving_camera():
    """Photo coordinates: a body 10 m in front of the camera, 30 deg spin, 0.1 m focal length."""
    camera = Camera(0.1)
    fixed = Pose.from_opk([0.0, -10.0, 0.0], math.pi / 2, 0.0, 0.0)  # looks along +Y
    rng = np.random.default_rng(3)
    body = rng.uniform(-1.0, 1.0, (50, 3))
    axis = SpinAxis([0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    a = 30 * DEGREE
    xy_fixed = project(lab_from_body(body, a, axis), fixed, camera)
    xy_moved = project(body, equivalent_pose(fixed, a, axis), camera)
    np.testing.assert_allclose(xy_fixed, xy_moved, atol=1e-15 * METRE)


@settings(max_examples=80, deadline=None)
@given(o=vec, k=nonzero_dir, s=vec, a=st.floats(1e-3, 3.1))
def test_chord_base_is_the_distance_of_the_equivalent_stations(o, k, s, a):
    """paper §2.2: |S2 - S1| = 2 L sin(a/2) (to 1e-9 m); the paper's 2 L tan(a/2) is sec(a/2) longer."""
    ax = SpinAxis(o, k)
    L = float(ax.distance(s))
    if L < 1e-3:
        return
    cam = Pose.from_opk(s, 0.1, 0.2, 0.3)
    g = spin_geometry(cam, a, ax)
    assert g.L == pytest.approx(L, abs=1e-12)
    assert np.linalg.norm(g.pose2.position - g.pose1.position) == pytest.approx(2 * L * math.sin(a / 2), abs=1e-9)
    assert g.chord_base == pytest.approx(2 * L * math.sin(a / 2), abs=1e-12)
    assert g.base_ratio == pytest.approx(1 / math.cos(a / 2), rel=1e-12)
    assert g.base_difference == pytest.approx(2 * L * (math.tan(a / 2) - math.sin(a / 2)), abs=1e-9)
    # the station stays at distance L from the axis and at the same height along it
    assert float(ax.distance(g.pose2.position)) == pytest.approx(L, abs=1e-9)


def test_gospodinov_eq_1_numbers():
    """L = 5 m, a = 10 deg: chord 0.871557 m, paper 0.874887 m (3.33 mm, 0.38 % too long)."""
    assert float(chord_base(5.0, 10 * DEGREE)) == pytest.approx(0.8715574274765817, abs=1e-12)
    assert float(paper_base(5.0, 10 * DEGREE)) == pytest.approx(10 * math.tan(5 * DEGREE), abs=1e-12)
    assert float(paper_base(5.0, 10 * DEGREE) - chord_base(5.0, 10 * DEGREE)) == pytest.approx(3.329e-3, abs=1e-6)


def test_equivalent_pose_of_a_spin_about_z():
    """Body turning +90 deg about +Z: the camera at +X moves to -Y and turns by Rz(-90 deg)."""
    cam = Pose.from_opk([10.0, 0, 0], 0.0, 0.0, 0.0)
    p = equivalent_pose(cam, math.pi / 2, [0, 0, 0], [0, 0, 1])
    np.testing.assert_allclose(p.position, [0.0, -10.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(p.rotation, rz(-math.pi / 2), atol=1e-15)


def test_spin_rate_and_frame_times():
    """a(t) = w t; poses compose: the pose at a1 + a2 is the pose at a1 moved by a2."""
    angles = angles_from_spin(2 * math.pi / 8.0, [0.0, 0.5, 1.0])  # one turn in 8 s
    np.testing.assert_allclose(angles, [0.0, math.pi / 8, math.pi / 4])
    cam = Pose.from_opk([3.0, -4.0, 1.0], 0.4, -0.2, 0.1)
    axis = SpinAxis([0.5, 0.5, 0.0], [0.2, 0.1, 1.0])
    poses = equivalent_poses(cam, angles, axis)
    np.testing.assert_allclose(poses[0].position, cam.position, atol=1e-15)
    twice = equivalent_pose(poses[1], math.pi / 8, axis)
    np.testing.assert_allclose(twice.position, poses[2].position, atol=1e-12)
    np.testing.assert_allclose(twice.rotation, poses[2].rotation, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(o=vec, k=nonzero_dir, a=angle, x=vec)
def test_lab_body_round_trip(o, k, a, x):
    """body_from_lab(lab_from_body(x)) == x (1e-12 m); lab_from_body is Rodrigues about (O, k)."""
    lab = lab_from_body([x], a, o, k)
    np.testing.assert_allclose(body_from_lab(lab, a, o, k), [x], atol=1e-12 * METRE)
    R = rotation_from_axis_angle(k, a)
    np.testing.assert_allclose(lab[0], np.asarray(o) + R @ (np.asarray(x) - o), atol=1e-12 * METRE)


@settings(max_examples=40, deadline=None)
@given(o=vec, k=nonzero_dir, s=vec, a=st.floats(1e-2, 2.0))
def test_equivalent_stations_are_the_papers_one_camera_stereo_pair(o, k, s, a):
    """Gospodinov §1 <-> §2: the equivalent stations at 0, a/2, a lie on a circle whose tilt is a,
    and the camera turns by ry(a) in the conventional frame (1e-9 rad)."""
    ax = SpinAxis(o, k)
    if float(ax.distance(s)) < 0.1:
        return
    cam = Pose.from_opk(s, 0.3, -0.1, 0.2)
    p0, pd, p2 = equivalent_poses(cam, [0.0, a / 2, a], ax)
    tl = tilt_from_three_points(p0.position, pd.position, p2.position, method="circle")
    assert abs(tl.alpha - a) < 1e-9
    relative = tl.frame @ (p2.rotation @ p0.rotation.T) @ tl.frame.T
    np.testing.assert_allclose(relative, ry(a), atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(o=vec, k=nonzero_dir, p=nonzero_dir, w=st.floats(-2.0, 2.0), W=st.floats(-1.0, 1.0),
       t=st.floats(0.0, 5.0), x=vec, s=vec)
def test_precessing_axis_projection_identity(o, k, p, w, W, t, x, s):
    """Steady precession B = R_p(W t) R_k(w t): the fixed camera sees O + B (X - O) as the
    equivalent camera sees X (1e-9 m); the spin axis in the lab is R_p(W t) k."""
    B = precessing_body_rotation(k, w, p, W, [t])[0]
    cam = Pose.from_opk(s, 0.2, 0.1, -0.4)
    lab = np.asarray(o) + B @ (np.asarray(x) - o)
    eq = equivalent_pose_from_body_rotation(cam, B, o)
    np.testing.assert_allclose(cam.camera_from_object([lab]), eq.camera_from_object([x]), atol=1e-9 * METRE)
    k_hat = np.asarray(k) / np.linalg.norm(k)
    np.testing.assert_allclose(B @ k_hat, rotation_from_axis_angle(p, W * t) @ k_hat, atol=1e-12)


def test_precession_rate_zero_is_the_fixed_axis_spin():
    cam = Pose.from_opk([3.0, -4.0, 1.0], 0.4, -0.2, 0.1)
    B = precessing_body_rotation([0, 0, 1], 0.7, [1, 0, 0], 0.0, [2.0])[0]
    a = equivalent_pose_from_body_rotation(cam, B, [0.5, 0.5, 0])
    b = equivalent_pose(cam, 1.4, [0.5, 0.5, 0], [0, 0, 1])
    np.testing.assert_allclose(a.position, b.position, atol=1e-12)
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-12)


def test_bad_inputs_are_typed_errors():
    cam = Pose.from_opk([0.0, 0, 5.0], 0, 0, 0)
    with pytest.raises(InputError, match="on the rotation axis"):
        spin_geometry(cam, 0.1, [0, 0, 0], [0, 0, 1])
    with pytest.raises(InputError, match="no direction"):
        SpinAxis([0, 0, 0], [0, 0, 0])
    with pytest.raises(InputError, match=r"0 < \|a\| < pi"):
        spin_geometry(Pose.from_opk([1.0, 0, 0], 0, 0, 0), 0.0, [0, 0, 0], [0, 0, 1])
    with pytest.raises(InputError, match="finite"):
        equivalent_pose(cam, float("nan"), [0, 0, 0], [0, 0, 1])
    with pytest.raises(InputError, match="3 finite"):
        equivalent_pose(cam, 0.1, [0, 0], [0, 0, 1])
    with pytest.raises(InputError, match="camera_pose is a list, not a Pose"):
        equivalent_pose([0, 0, 5.0], 0.1, [0, 0, 0], [0, 0, 1])
    with pytest.raises(InputError, match="1-D"):
        equivalent_poses(cam, [[0.1, 0.2]], [0, 0, 0], [0, 0, 1])
    with pytest.raises(InputError, match="rotation matrix"):
        equivalent_pose_from_body_rotation(cam, 2 * np.eye(3), [0, 0, 0])
