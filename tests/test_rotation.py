"""Rotation conventions against published check values and an independent implementation."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from monostereo.errors import InputError
from monostereo.geometry.rotation import (
    axis_angle_from_rotation,
    opk_from_rotation,
    quaternion_from_rotation,
    rotation_from_axis_angle,
    rotation_from_opk,
    rotation_from_quaternion,
    rx,
    ry,
    rz,
)

angles = st.floats(-np.pi, np.pi, allow_nan=False)


def test_openptv_liboptv_rotation_matrix():
    """OpenPTV liboptv ``check_calibration`` test values (docs/conventions.md check value), 7 digits."""
    R = rotation_from_opk(-0.2383291, 0.2442810, 0.0552577)
    expected = [
        [0.9688305, -0.0535899, 0.2418587],
        [-0.0033422, 0.9734041, 0.2290704],
        [-0.2477021, -0.2227387, 0.9428845],
    ]
    np.testing.assert_allclose(R, expected, atol=5e-8)


def test_positive_tilt_turns_x_towards_minus_z():
    """docs/conventions.md: a positive alpha about +Y turns +X towards -Z."""
    v = ry(0.1) @ [1.0, 0.0, 0.0]
    assert v[2] < 0 and v[0] > 0


@pytest.mark.parametrize("axis,func", [("x", rx), ("y", ry), ("z", rz)])
def test_elementary_rotations_match_scipy(axis, func):
    """scipy.spatial.transform.Rotation (independent implementation), active rotations."""
    for a in (-2.0, -0.3, 0.0, 0.7, 3.0):
        np.testing.assert_allclose(func(a), Rotation.from_euler(axis, a).as_matrix(), atol=1e-15)


@given(angles, st.floats(-1.5, 1.5), angles)
def test_opk_round_trip(omega, phi, kappa):
    R = rotation_from_opk(omega, phi, kappa)
    np.testing.assert_allclose(rotation_from_opk(*opk_from_rotation(R)), R, atol=1e-12)
    # Kraus order Rx Ry Rz is scipy's intrinsic "XYZ".
    np.testing.assert_allclose(R, Rotation.from_euler("XYZ", [omega, phi, kappa]).as_matrix(), atol=1e-14)


@pytest.mark.parametrize("phi", [np.pi / 2, -np.pi / 2])
def test_gimbal_lock_puts_the_turn_into_omega(phi):
    R = rotation_from_opk(0.4, phi, 0.3)
    opk = opk_from_rotation(R)
    assert opk[2] == 0.0
    assert opk[1] == pytest.approx(phi)
    np.testing.assert_allclose(rotation_from_opk(*opk), R, atol=1e-12)


@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1))
@settings(max_examples=200)
def test_quaternion_matches_scipy_and_round_trips(q):
    """scipy uses scalar-last (x, y, z, w); ours is scalar-first."""
    q = np.asarray(q) / np.linalg.norm(q)
    R = rotation_from_quaternion(q)
    np.testing.assert_allclose(R, Rotation.from_quat(np.roll(q, -1)).as_matrix(), atol=1e-12)
    q2 = quaternion_from_rotation(R)
    assert q2[0] >= 0
    # q and -q are the same rotation; with w = 0 both signs are valid outputs.
    assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-9


@given(st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda a: np.linalg.norm(a) > 0.1), st.floats(0, 3.1))
def test_axis_angle_round_trip(axis, angle):
    R = rotation_from_axis_angle(axis, angle)
    np.testing.assert_allclose(R, Rotation.from_rotvec(np.asarray(axis) / np.linalg.norm(axis) * angle).as_matrix(), atol=1e-12)
    ax, an = axis_angle_from_rotation(R)
    np.testing.assert_allclose(rotation_from_axis_angle(ax, an), R, atol=1e-9)


def test_stacked_inputs_broadcast():
    R = rotation_from_opk(np.zeros(5), np.linspace(-1, 1, 5), 0.0)
    assert R.shape == (5, 3, 3)
    assert opk_from_rotation(R).shape == (5, 3)


@pytest.mark.parametrize(
    "bad,match",
    [
        (np.eye(3) * 2, "not a rotation"),
        (np.diag([1.0, 1.0, -1.0]), "reflection"),
        (np.ones((2, 2)), "shape"),
        (np.full((3, 3), np.nan), "NaN"),
    ],
)
def test_bad_matrices_are_named(bad, match):
    with pytest.raises(InputError, match=match):
        opk_from_rotation(bad)


def test_non_finite_angle_is_an_error():
    with pytest.raises(InputError, match="not finite"):
        rotation_from_opk(np.inf, 0, 0)


def test_zero_quaternion_is_an_error():
    with pytest.raises(InputError, match="zero"):
        rotation_from_quaternion([0, 0, 0, 0])
