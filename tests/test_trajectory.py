"""The tilt from three trajectory points: Gibbs, Herrick-Gibbs, parabola, circle, conventions.

References: Vallado, *Fundamentals of Astrodynamics and Applications* (4th ed., 2013),
Examples 7-3 and 7-4; Curtis, *Orbital Mechanics for Engineering Students* (3rd ed.),
Example 5.1; analytic two-body motion (perifocal state from the true anomaly, time from
Kepler's equation - independent of the code under test); paper §2.3, §2.6, §3.
"""

import math

import numpy as np

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from monostereo import Tilt, tilt_from_three_points
from monostereo.errors import DegenerateGeometryError, InputError
from monostereo.geometry.angles import angle_between
from monostereo.geometry.kepler import propagate_kepler
from monostereo.geometry.rotation import rotation_from_opk, ry
from monostereo.geometry.trajectory import (
    gibbs,
    herrick_gibbs,
    parabola_turn_on_circle,
    tilt_all_methods,
)
from monostereo.units import KILOMETRE, METRE, SECOND

MPS = METRE / SECOND
RAD = 1.0
KM3_S2 = KILOMETRE**3
#: Moon: GM (m^3/s^2) and mean radius (m), NASA Moon fact sheet / IAU 2015.
MU_MOON = 4.9028e12
R_MOON = 1737.4e3


# --------------------------------------------------------------------------------------------
# an analytic two-body orbit (independent of the code under test)
# --------------------------------------------------------------------------------------------
def kepler_states(a, e, nus, mu, opk=(0.0, 0.0, 0.0)):
    """Positions (m), velocities (m/s) and times since periapsis (s) at true anomalies nus.

    Perifocal state r = p/(1+e cos nu) (cos nu, sin nu, 0), v = sqrt(mu/p)(-sin nu, e+cos nu, 0),
    rotated by an arbitrary orientation; t from Kepler's equation M = E - e sin E.
    """
    R = rotation_from_opk(*opk)
    p = a * (1 - e * e)
    n = math.sqrt(mu / a**3)
    rs, vs, ts = [], [], []
    for nu in nus:
        r = p / (1 + e * math.cos(nu))
        rs.append(R @ [r * math.cos(nu), r * math.sin(nu), 0.0])
        vs.append(R @ (math.sqrt(mu / p) * np.array([-math.sin(nu), e + math.cos(nu), 0.0])))
        E = 2 * math.atan(math.sqrt((1 - e) / (1 + e)) * math.tan(nu / 2))
        ts.append((E - e * math.sin(E)) / n)
    return np.array(rs), np.array(vs), np.array(ts)


def true_tilt(v1, v2, h):
    """Signed angle (rad) from v1 to v2 about the orbit normal h."""
    h = h / np.linalg.norm(h)
    return math.atan2(np.dot(h, np.cross(v1, v2)), np.dot(v1, v2))


def lunar_arc(chord, e=0.0, nu0=0.7, opk=(0.3, -0.2, 1.1)):
    """Three states (S1, D at mid-anomaly, S2) on a low lunar orbit with about this chord."""
    if e == 0.0:
        a = R_MOON + 100 * KILOMETRE
    else:  # 30 km x 200 km above the mean radius
        a = R_MOON + (30 + 200) / 2 * KILOMETRE
        e = (200 - 30) * KILOMETRE / (2 * a)
    p = a * (1 - e * e)
    r0 = p / (1 + e * math.cos(nu0))
    dnu = chord / r0
    return kepler_states(a, e, [nu0, nu0 + dnu / 2, nu0 + dnu], MU_MOON, opk)


# --------------------------------------------------------------------------------------------
# Gibbs and Herrick-Gibbs against published examples
# --------------------------------------------------------------------------------------------
def test_vallado_example_7_3_gibbs():
    """Vallado (2013) Example 7-3: v2 = (0, 5.5311472050, -5.1918064135) km/s, to the printed digits."""
    r1 = np.array([0.0, 0.0, 6378.1363]) * KILOMETRE
    r2 = np.array([0.0, -4464.696, -5102.509]) * KILOMETRE
    r3 = np.array([0.0, 5740.323, 3189.068]) * KILOMETRE
    v2 = gibbs(r1, r2, r3, 398600.4415 * KM3_S2)
    expected = np.array([0.0, 5.5311472050, -5.1918064135]) * KILOMETRE / SECOND
    np.testing.assert_allclose(v2, expected, rtol=0, atol=0.5e-10 * KILOMETRE / SECOND)


def test_curtis_example_5_1_gibbs():
    """Curtis Example 5.1: v2 = (-6.2174, -4.0122, 1.5990) km/s, e = 0.1001, i = 60.000 deg."""
    r1 = np.array([-294.32, 4265.1, 5986.7]) * KILOMETRE
    r2 = np.array([-1365.5, 3637.6, 6346.8]) * KILOMETRE
    r3 = np.array([-2940.3, 2473.7, 6555.8]) * KILOMETRE
    mu = 398600.0 * KM3_S2
    v2 = gibbs(r1, r2, r3, mu)
    np.testing.assert_allclose(v2, np.array([-6.2174, -4.0122, 1.5990]) * KILOMETRE, atol=0.05 * MPS)
    h = np.cross(r2, v2)
    e = np.cross(v2, h) / mu - r2 / np.linalg.norm(r2)
    assert abs(np.linalg.norm(e) - 0.1001) < 0.5e-4
    assert abs(math.degrees(angle_between(h, [0.0, 0.0, 1.0])) - 60.000) < 0.5e-3


def test_vallado_example_7_4_herrick_gibbs():
    """Vallado (2013) Example 7-4 inputs; expected v2 from Vallado's reference software.

    The printed answer of the book is not at hand, so the expected value is the output of
    Vallado's own reference implementation (valladopy ``hgibbs`` test, mu = 398600.4415):
    v2 = (-6.441557227511062, 3.777559606719521, -1.7205675602414345) km/s.
    """
    r1 = np.array([3419.85564, 6019.82602, 2784.60022]) * KILOMETRE
    r2 = np.array([2935.91195, 6326.18324, 2660.59584]) * KILOMETRE
    r3 = np.array([2434.95202, 6597.38674, 2521.52311]) * KILOMETRE
    v2 = herrick_gibbs(r1, r2, r3, 0.0, 76.48, 153.04, 398600.4415 * KM3_S2)
    expected = np.array([-6.441557227511062, 3.777559606719521, -1.7205675602414345]) * KILOMETRE
    np.testing.assert_allclose(v2, expected, rtol=0, atol=1e-9 * MPS)


@pytest.mark.parametrize("chord", [10 * KILOMETRE, 100 * KILOMETRE])
def test_herrick_gibbs_and_gibbs_vs_analytic_two_body(chord):
    """Short lunar arcs (0.3 and 3 deg): both methods against the analytic velocity.

    Herrick-Gibbs truncation grows like dt^4: < 1e-7 m/s at 10 km, < 1e-4 m/s at 100 km.
    Gibbs is exact but loses digits in its cross products on short arcs: < 1e-5 m/s at 10 km,
    < 1e-6 m/s at 100 km (why kepler switches to Herrick-Gibbs below 1 deg).
    """
    r, v, t = lunar_arc(chord, e=0.05)
    hg = herrick_gibbs(*r, *t, MU_MOON)
    gb = gibbs(*r, MU_MOON)
    assert np.linalg.norm(hg - v[1]) < (1e-7 if chord < 50 * KILOMETRE else 1e-4) * MPS
    assert np.linalg.norm(gb - v[1]) < (1e-5 if chord < 50 * KILOMETRE else 1e-6) * MPS


def test_propagate_kepler_vs_kepler_equation():
    """The one propagator (geometry.kepler, universal variables) over 0.3 period of an e = 0.3 orbit vs the analytic state: < 1 mm, 1 um/s."""
    a, e = R_MOON * 1.5, 0.3
    r, v, t = kepler_states(a, e, [0.2, 2.5, -2.0], MU_MOON, (0.4, 0.9, -0.3))
    for j in (1, 2):
        rr, vv = propagate_kepler(r[0], v[0], t[j] - t[0], MU_MOON)
        assert np.linalg.norm(rr - r[j]) < 1e-3 * METRE
        assert np.linalg.norm(vv - v[j]) < 1e-6 * MPS


# --------------------------------------------------------------------------------------------
# the three curves on known trajectories
# --------------------------------------------------------------------------------------------
def _circle_points(R, theta, frac=0.5, opk=(0.0, 0.0, 0.0), shift=(0.0, 0.0, 0.0)):
    """S1, D, S2 on a circle of radius R curving down (centre below S1), moving along +X."""
    M = rotation_from_opk(*opk)
    pts = [np.array([R * math.sin(a), 0.0, R * math.cos(a) - R]) for a in (0.0, frac * theta, theta)]
    return [M @ p + np.asarray(shift) for p in pts], M


@settings(max_examples=60, deadline=None)
@given(
    R=st.floats(1e5, 1e7),
    theta=st.floats(1e-4, 0.5),
    opk=st.tuples(*[st.floats(-3.0, 3.0)] * 3),
)
def test_parabola_on_circular_arc_gives_2_atan_2_tan_theta_over_4(R, theta, opk):
    """paper §2.3: chord-axis parabola, D at mid-arc: alpha = 2 atan(2 tan(theta/4)); circle: theta."""
    pts, _ = _circle_points(R, theta, opk=opk, shift=(1e5, -2e5, 3e4))
    par = tilt_from_three_points(*pts, method="parabola")
    cir = tilt_from_three_points(*pts, method="circle")
    assert abs(par.alpha - parabola_turn_on_circle(theta)) < 1e-9 * RAD
    assert abs(cir.alpha - theta) < 1e-9 * RAD


@pytest.mark.parametrize("e", [0.0, 0.05])
@pytest.mark.parametrize("chord", [10 * KILOMETRE, 100 * KILOMETRE])
def test_kepler_gives_the_true_tilt_on_a_lunar_orbit(e, chord):
    """Gibbs conic: alpha equals the analytic turn of the velocity (< 1e-10 rad), any orientation."""
    r, v, t = lunar_arc(chord, e=e)
    truth = true_tilt(v[0], v[2], np.cross(r[0], v[0]))
    k = tilt_from_three_points(*r, method="kepler", mu=MU_MOON)
    assert abs(k.alpha - truth) < 1e-10 * RAD
    kt = tilt_from_three_points(*r, method="kepler", mu=MU_MOON, times=t)
    assert abs(kt.alpha - truth) < 1e-10 * RAD
    c = tilt_from_three_points(*r, method="circle")
    if e == 0.0:
        assert abs(c.alpha - truth) < 1e-10 * RAD
    elif chord > 50 * KILOMETRE:  # the circle is wrong on an ellipse (docs/tilt.md table)
        assert abs(c.alpha - truth) > 1e-9 * RAD


@pytest.mark.parametrize("chord", [10 * KILOMETRE, 100 * KILOMETRE])
def test_time_fit_velocities_vs_analytic_two_body(chord):
    """Velocities at S1, D, S2 on an elliptical lunar orbit against the analytic ones.

    kepler with times (Lambert through S1, S2 and their time of flight, then universal-variable
    propagation): < 1e-4 m/s; its tangents: < 1e-9 rad. The quadratic in t (parabola, circle):
    error ~ jerk dt^2: < 0.02 m/s at 10 km, < 2 m/s at 100 km (the middle one 2x better).
    """
    r, v, t = lunar_arc(chord, e=0.05)
    k = tilt_from_three_points(*r, method="kepler", mu=MU_MOON, times=t)
    assert k.velocity_source == "lambert"  # S1, S2 and the time of flight fix the conic (paper §2.7)
    for got, want in zip((k.velocity_s1, k.velocity_d, k.velocity_s2), v):
        assert np.linalg.norm(got - want) < 1e-4 * MPS
    assert np.linalg.norm(k.tangent_s1 - v[0] / np.linalg.norm(v[0])) < 1e-9
    assert np.linalg.norm(k.tangent_s2 - v[2] / np.linalg.norm(v[2])) < 1e-9
    q = tilt_from_three_points(*r, method="parabola", times=t)
    assert q.velocity_source == "quadratic-in-time"
    bound = (0.02 if chord < 50 * KILOMETRE else 2.0) * MPS
    assert np.linalg.norm(q.velocity_s1 - v[0]) < bound
    assert np.linalg.norm(q.velocity_d - v[1]) < bound / 2
    assert np.linalg.norm(q.velocity_s2 - v[2]) < bound


def test_kepler_without_times_gives_gibbs_velocities():
    """No times: velocities from the Gibbs conic (v = mu/h h x (r_hat + e)) are still exact."""
    r, v, _ = lunar_arc(100 * KILOMETRE, e=0.05)
    k = tilt_from_three_points(*r, method="kepler", mu=MU_MOON)
    assert k.velocity_source == "gibbs"
    for got, want in zip((k.velocity_s1, k.velocity_d, k.velocity_s2), v):
        assert np.linalg.norm(got - want) < 1e-5 * MPS


def test_spec_2_6_tilt_sensitivity_to_d():
    """paper §2.6: 1 cm of D perpendicular to a 10 km chord changes the parabola's alpha by ~8e-6 rad.

    The arc bulges away from the centre of curvature (up, +Z), so raising D turns the path more.
    """
    pts, _ = _circle_points(R_MOON + 100 * KILOMETRE, 10 * KILOMETRE / (R_MOON + 100 * KILOMETRE))
    a0 = tilt_from_three_points(*pts).alpha
    moved = [pts[0], pts[1] + np.array([0.0, 0.0, 0.01]), pts[2]]
    da = tilt_from_three_points(*moved).alpha - a0
    assert abs(da - 8 * 0.01 / 10e3) < 0.05 * 8e-6 * RAD


# --------------------------------------------------------------------------------------------
# conventions
# --------------------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(
    theta=st.floats(1e-3, 0.3),
    opk=st.tuples(*[st.floats(-3.0, 3.0)] * 3),
    method=st.sampled_from(["parabola", "circle"]),
)
def test_conventional_frame_and_sign_of_alpha(theta, opk, method):
    """docs/conventions.md: frame right-handed, X = tangent at S1, Z up, alpha > 0 curving down,
    tangent at S2 = ry(alpha) (1, 0, 0) in the conventional frame."""
    pts, M = _circle_points(2e6, theta, opk=opk, shift=(5.0, 6.0, 7.0))
    tl = tilt_from_three_points(*pts, method=method)
    F = tl.frame
    np.testing.assert_allclose(F @ F.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(F) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(F[0], tl.tangent_s1, atol=1e-15)
    assert tl.alpha > 0
    np.testing.assert_allclose(F @ tl.tangent_s2, ry(tl.alpha) @ [1.0, 0, 0], atol=1e-12)
    # the circle's Z is the true local up (M @ +Z) and Y the orbit normal (M @ +Y)
    if method == "circle":
        np.testing.assert_allclose(F[2], M @ [0, 0, 1.0], atol=1e-9)
        np.testing.assert_allclose(F[1], M @ [0, 1.0, 0], atol=1e-9)
    assert tl.s2_conventional[2] < 0 and tl.s2_conventional[0] > 0
    np.testing.assert_allclose(tl.s2_conventional, tl.conventional_from_input(pts[2]), atol=1e-9 * METRE)
    np.testing.assert_allclose(tl.conventional_from_input(pts[0]), 0.0, atol=1e-9 * METRE)


@settings(max_examples=30, deadline=None)
@given(xyz=st.lists(st.floats(-1e7, 1e7), min_size=3, max_size=3))
def test_conventional_round_trip(xyz):
    """input_from_conventional(conventional_from_input(x)) == x to 1e-8 m over 1e7 m."""
    pts, _ = _circle_points(1e6, 0.01, opk=(0.1, 0.2, 0.3))
    tl = tilt_from_three_points(*pts)
    back = tl.input_from_conventional(tl.conventional_from_input(xyz))
    np.testing.assert_allclose(back, xyz, atol=1e-8 * METRE)


def test_vertical_fixes_z_and_the_sign():
    """With vertical = true up alpha is unchanged; with vertical = down the path curves 'up': alpha < 0."""
    pts, M = _circle_points(1e6, 0.02)
    up = M @ [0, 0, 1.0]
    free = tilt_from_three_points(*pts, method="circle")
    given_up = tilt_from_three_points(*pts, method="circle", vertical=up)
    down = tilt_from_three_points(*pts, method="circle", vertical=-up)
    assert given_up.alpha == pytest.approx(free.alpha, abs=1e-12)
    assert down.alpha == pytest.approx(-free.alpha, abs=1e-12)
    np.testing.assert_allclose(down.frame[2], -up, atol=1e-9)


def test_parabola_with_vertical_axis():
    """A true vertical-axis parabola z = -x^2 / (2 R): the vertical-axis reading is exact,
    alpha = atan(x2 / R) (the tangent at S1 is horizontal)."""
    Rr = 1e6
    pts = [np.array([x, 0.0, -x * x / (2 * Rr)]) for x in (0.0, 3e3, 10e3)]
    tl = tilt_from_three_points(*pts, method="parabola", vertical=[0, 0, 1.0])
    assert tl.alpha == pytest.approx(math.atan(10e3 / Rr), abs=1e-13)
    np.testing.assert_allclose(tl.tangent_s1, [1.0, 0, 0], atol=1e-15)
    assert tl.radius_of_curvature == pytest.approx(Rr, rel=1e-9)


def test_tilt_all_methods_table():
    """Every method at once; kepler skipped without mu; degenerate methods map to a message."""
    r, _, _ = lunar_arc(10 * KILOMETRE)
    table = tilt_all_methods(*r, mu=MU_MOON)
    assert set(table) == {"parabola", "circle", "kepler"}
    assert all(isinstance(v, Tilt) for v in table.values())
    assert set(tilt_all_methods(*r)) == {"parabola", "circle"}
    line = tilt_all_methods([0, 0, 0], [1.0, 1, 1], [2.0, 2, 2])
    assert isinstance(line["parabola"], Tilt) and "collinear" in line["circle"]


# --------------------------------------------------------------------------------------------
# degenerate cases and bad inputs
# --------------------------------------------------------------------------------------------
def test_coincident_points_name_the_points():
    with pytest.raises(DegenerateGeometryError, match=r"S1 and D coincide \(distance 0 m"):
        tilt_from_three_points([1.0, 2, 3], [1.0, 2, 3], [10.0, 2, 3])
    with pytest.raises(DegenerateGeometryError, match="D and S2 coincide"):
        tilt_from_three_points([0.0, 0, 0], [10.0, 2, 3], [10.0, 2, 3])


def test_collinear_points_straight_path():
    """Parabola: alpha = 0, tangents along the line; circle and kepler: typed error."""
    s1, d, s2 = np.array([0.0, 0, 0]), np.array([3.0, 4, 0]), np.array([6.0, 8, 0])
    tl = tilt_from_three_points(s1, d, s2)
    assert tl.alpha == 0.0
    np.testing.assert_allclose(tl.tangent_s1, [0.6, 0.8, 0.0])
    np.testing.assert_allclose(tl.s2_conventional, [10.0, 0, 0], atol=1e-12 * METRE)
    with pytest.raises(DegenerateGeometryError, match="no circle and no conic"):
        tilt_from_three_points(s1, d, s2, method="circle")
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        tilt_from_three_points(s1 + 2e6, d + 2e6, s2 + 2e6, method="kepler", mu=MU_MOON)
    v = tilt_from_three_points(s1, d, s2, vertical=[0, 0, 1.0])
    np.testing.assert_allclose(v.frame[2], [0, 0, 1.0])


@pytest.mark.parametrize("d", [[-1.0, -0.1, 0], [11.0, -0.1, 0], [0.0, -0.1, 0]])
def test_d_outside_the_arc_is_an_error(d):
    """Decision: D must project strictly inside the chord S1-S2, for every method."""
    for method in ("parabola", "circle"):
        with pytest.raises(DegenerateGeometryError, match="D is outside the arc"):
            tilt_from_three_points([0.0, 0, 0], d, [10.0, 0, 0], method=method)


def test_circle_arc_beyond_half_a_turn_is_an_error():
    """D on the far side of the circle (projects inside the chord, but the arc turns > 180 deg)."""
    with pytest.raises(DegenerateGeometryError, match="> 180 deg"):
        tilt_from_three_points([-0.6, 0, 0.8], [0.0, 0, -1.0], [0.6, 0, 0.8], method="circle")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"s1": [0.0, np.nan, 0]}, "not finite"),
        ({"s1": [0.0, 0.0]}, "shape"),
        ({"d": [[1.0, 2, 3]]}, "shape"),
        ({"s2": [np.inf, 0, 0]}, "not finite"),
        ({"method": "spline"}, "unknown"),
        ({"times": [0.0, 2.0, 1.0]}, "strictly increasing"),
        ({"times": [0.0, 1.0]}, "3 finite"),
        ({"method": "kepler"}, "needs mu"),
        ({"method": "kepler", "mu": -1.0}, "positive"),
        ({"vertical": [0.0, 0, 0]}, "no direction"),
    ],
)
def test_bad_inputs_are_typed_errors(kwargs, match):
    args = {"s1": [0.0, 0, 0], "d": [5e3, 0, -12.5], "s2": [1e4, 0, -50.0]}
    args.update(kwargs)
    with pytest.raises(InputError, match=match):
        tilt_from_three_points(args.pop("s1"), args.pop("d"), args.pop("s2"), **args)


def test_kepler_needs_planet_centred_positions():
    """A local frame (origin at S1, not the planet's centre) is rejected with a hint."""
    with pytest.raises(DegenerateGeometryError, match="planet-centred"):
        tilt_from_three_points([0.0, 0, 0], [5e3, 0, -12.5], [1e4, 0, -50.0], method="kepler", mu=MU_MOON)
    with pytest.raises(DegenerateGeometryError, match="planet-centred"):
        tilt_from_three_points([0.0, 1e6, 1e6], [5e3, 1e6, 1e6], [1e4, 1e6, 1e6 - 1], method="kepler", mu=MU_MOON)


def test_vertical_parallel_to_the_tangent_is_an_error():
    pts, _ = _circle_points(1e6, 0.01)
    with pytest.raises(DegenerateGeometryError, match="parallel to the tangent"):
        tilt_from_three_points(*pts, method="circle", vertical=[1.0, 0, 0])
    with pytest.raises(DegenerateGeometryError, match="perpendicular to the plane"):
        tilt_from_three_points(*pts, method="parabola", vertical=[0, 1.0, 0])


def test_kepler_in_a_rotating_frame_gives_the_body_fixed_tilt():
    """Body-fixed positions of a two-body lunar orbit (Moon rotation rate 2.6617e-6 rad/s, IAU
    WGCCRE 2015): with ``frame_rotation`` the kepler tilt equals the angle between the true
    body-fixed velocities (the velocity-attitude tilt) to 1e-10 rad; without it, it is off
    by about 2 omega (t2 - t1) (the bias the reconstruction demo showed)."""
    from monostereo.geometry.rotation import rotation_from_axis_angle

    mu, R, w = 4.9028e12, 1737.4e3 + 50e3, 2.6617e-6
    omega = np.array([0.0, 0.0, w])
    n = math.sqrt(mu / R**3)
    times = np.array([-3.8, 0.0, 3.8])
    # inertial circular equatorial orbit, then body-fixed: r_f = Rz(-w t) r_i, v_f = Rz(-w t) v_i - omega x r_f
    r_f, v_f = [], []
    for t in times:
        r_i = R * np.array([math.cos(n * t), math.sin(n * t), 0.0])
        v_i = R * n * np.array([-math.sin(n * t), math.cos(n * t), 0.0])
        Rt = rotation_from_axis_angle([0, 0, 1], -w * t)
        r_f.append(Rt @ r_i)
        v_f.append(Rt @ v_i - np.cross(omega, Rt @ r_i))
    up = r_f[0] / np.linalg.norm(r_f[0])
    fixed = tilt_from_three_points(*r_f, "kepler", times=times, mu=mu, vertical=up, frame_rotation=omega)
    naive = tilt_from_three_points(*r_f, "kepler", times=times, mu=mu, vertical=up)
    truth = angle_between(v_f[0], v_f[2])
    assert fixed.alpha == pytest.approx(truth, abs=1e-10)
    np.testing.assert_allclose(fixed.velocity_s2, v_f[2], atol=1e-6)
    assert abs(naive.alpha - truth) > w * (times[2] - times[0])


def test_frame_rotation_needs_kepler_with_times():
    with pytest.raises(InputError, match="frame_rotation"):
        tilt_from_three_points([0, 0, 1e6], [1e3, 0, 1e6], [2e3, 0, 0.999e6], "circle", frame_rotation=[0, 0, 1e-6])
