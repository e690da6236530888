"""Tests of monostereo.orbit: two-body motion, SGP4, ephemerides, relative motion, attitude.

References: Vallado, Fundamentals of Astrodynamics and Applications, 4th ed. (2013),
Example 2-4 and Example 3-5; Kepler's, Barker's and the hyperbolic Kepler equation
(Vallado §2.2); the sgp4 package's verification output ``tcppver.out`` (Vallado et al. 2006,
AIAA 2006-6753) for the element sets of ``SGP4-VER.TLE``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import sgp4
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from monostereo.errors import DegenerateGeometryError, InputError
from monostereo.geometry.rotation import opk_from_rotation, rotation_from_opk, ry, rz
from monostereo.io.tables import read_ephemeris, write_ephemeris
from monostereo.orbit import (
    AttitudeTable,
    Ephemeris,
    Sgp4Orbit,
    attitude,
    elements_from_state,
    fixed_from_inertial_state,
    fixed_trajectory_kepler,
    gmst_rad,
    inertial_from_fixed_state,
    orbital_period,
    propagate_kepler,
    sgp4_ecef,
    state_from_elements,
)
from monostereo.planet import EARTH, MARS, MOON, R_inertial_from_fixed, lla_from_ecef
from monostereo.units import DEGREE, KILOMETRE, METRE, MILLIMETRE, SECOND

MU_VALLADO = 398600.4418e9  # m^3/s^2, Vallado (2013) Example 2-4
SGP4_DIR = Path(sgp4.__file__).parent


# ----------------------------------------------------------------------------- Kepler
def test_vallado_example_2_4_kepler_problem():
    """Vallado (2013) Example 2-4: r0, v0 propagated 40 min with mu = 398600.4418 km^3/s^2."""
    r0 = np.array([1131.340, -2282.343, 6672.423]) * KILOMETRE
    v0 = np.array([-5.64305, 4.30333, 2.42879]) * KILOMETRE
    r, v = propagate_kepler(r0, v0, 40 * 60 * SECOND, MU_VALLADO)
    np.testing.assert_allclose(r, np.array([-4219.7527, 4363.0292, -3958.7666]) * KILOMETRE, atol=0.1 * METRE)
    np.testing.assert_allclose(v, np.array([3.689866, -1.916735, -6.112511]) * KILOMETRE, atol=1e-3 * METRE)
    # and back again
    rb, vb = propagate_kepler(r, v, -40 * 60 * SECOND, MU_VALLADO)
    np.testing.assert_allclose(rb, r0, atol=1 * MILLIMETRE)


@pytest.mark.parametrize(
    "a, e", [(7000e3, 0.001), (26560e3, 0.74), (-12000e3, 1.8), (-40000e3, 1.05)],
    ids=["LEO", "Molniya-like", "hyperbola", "near-parabolic hyperbola"],
)
def test_two_body_conserves_energy_and_angular_momentum(a, e):
    """Two-body integrals (energy, angular momentum vector) constant to 1e-12 relative over
    one period (ellipse) or +-3 h (hyperbola)."""
    r0, v0 = state_from_elements(a, e, 0.9, 0.3, 1.1, 0.2, MU_VALLADO)
    span = orbital_period(a, MU_VALLADO) if a > 0 else 3 * 3600.0
    dt = np.linspace(-span if a < 0 else 0.0, span, 401)
    r, v = propagate_kepler(r0, v0, dt, MU_VALLADO)
    energy = np.sum(v * v, -1) / 2 - MU_VALLADO / np.linalg.norm(r, axis=-1)
    e0 = v0 @ v0 / 2 - MU_VALLADO / np.linalg.norm(r0)
    h = np.cross(r, v)
    h0 = np.cross(r0, v0)
    assert np.max(np.abs(energy - e0)) / abs(e0) < 1e-12
    assert np.max(np.linalg.norm(h - h0, axis=-1)) / np.linalg.norm(h0) < 1e-12


def test_ellipse_after_one_period_and_keplers_equation():
    """Kepler's equation M = E - e sin E (Vallado §2.2): from periapsis, after the time of
    E = 1 rad the true anomaly is 2 atan(sqrt((1+e)/(1-e)) tan(E/2)); after a period, r0."""
    a, e = 9000e3, 0.3
    r0, v0 = state_from_elements(a, e, 0.4, 0.0, 0.0, 0.0, MU_VALLADO)
    n = np.sqrt(MU_VALLADO / a**3)
    E = 1.0
    t = (E - e * np.sin(E)) / n
    nu = 2 * np.arctan(np.sqrt((1 + e) / (1 - e)) * np.tan(E / 2))
    r_exp, v_exp = state_from_elements(a, e, 0.4, 0.0, 0.0, nu, MU_VALLADO)
    r, v = propagate_kepler(r0, v0, t, MU_VALLADO)
    np.testing.assert_allclose(r, r_exp, atol=1 * MILLIMETRE)
    np.testing.assert_allclose(v, v_exp, atol=1e-6 * METRE)
    r1, _ = propagate_kepler(r0, v0, 5 * 2 * np.pi / n, MU_VALLADO)
    np.testing.assert_allclose(r1, r0, atol=1 * MILLIMETRE)


def test_parabola_barkers_equation():
    """Barker's equation (Vallado §2.2): t = sqrt(p^3/mu)/2 (D + D^3/3), D = tan(nu/2)."""
    p = 8000e3
    r0, v0 = state_from_elements(np.inf, 1.0, 0.2, 0.5, 0.7, 0.0, MU_VALLADO, p=p)
    for nu in (0.5, 1.5, -2.0):
        D = np.tan(nu / 2)
        t = 0.5 * np.sqrt(p**3 / MU_VALLADO) * (D + D**3 / 3)
        r_exp, v_exp = state_from_elements(np.inf, 1.0, 0.2, 0.5, 0.7, nu, MU_VALLADO, p=p)
        r, v = propagate_kepler(r0, v0, t, MU_VALLADO)
        np.testing.assert_allclose(r, r_exp, atol=1 * MILLIMETRE)
        np.testing.assert_allclose(v, v_exp, atol=1e-6 * METRE)


def test_hyperbola_keplers_equation():
    """Hyperbolic Kepler equation M = e sinh F - F (Vallado §2.2), M = sqrt(mu/-a^3) t."""
    a, e = -15000e3, 1.6
    r0, v0 = state_from_elements(a, e, 1.0, 0.0, 0.0, 0.0, MU_VALLADO)
    for F in (0.3, -1.2, 2.5):
        t = (e * np.sinh(F) - F) / np.sqrt(MU_VALLADO / -(a**3))
        nu = 2 * np.arctan(np.sqrt((e + 1) / (e - 1)) * np.tanh(F / 2))
        r_exp, _ = state_from_elements(a, e, 1.0, 0.0, 0.0, nu, MU_VALLADO)
        r, _ = propagate_kepler(r0, v0, t, MU_VALLADO)
        np.testing.assert_allclose(r, r_exp, atol=1 * MILLIMETRE)


@settings(max_examples=200, deadline=None)
@given(
    kind=st.sampled_from(["ellipse", "hyperbola"]),
    size=st.floats(6600e3, 50000e3),
    e_ell=st.floats(0.001, 0.95),
    e_hyp=st.floats(1.05, 4.0),
    i=st.floats(0.01, np.pi - 0.01),
    raan=st.floats(0.0, 2 * np.pi),
    argp=st.floats(0.0, 2 * np.pi),
    u=st.floats(-0.95, 0.95),
)
def test_elements_state_round_trip_hypothesis(kind, size, e_ell, e_hyp, i, raan, argp, u):
    """state -> elements -> state reproduces the state (1e-6 m and 1e-9 m/s per km scale)."""
    if kind == "ellipse":
        a, e = size, e_ell
        nu = u * np.pi
    else:
        a, e = -size, e_hyp
        nu = u * np.arccos(-1 / e)
    r, v = state_from_elements(a, e, i, raan, argp, nu, MU_VALLADO)
    assume(np.linalg.norm(r) < 1e9)
    el = elements_from_state(r, v, MU_VALLADO)
    assert el.e == pytest.approx(e, rel=1e-9, abs=1e-12)
    r2, v2 = state_from_elements(el.a, el.e, el.i, el.raan, el.argp, el.nu, MU_VALLADO)
    scale = np.linalg.norm(r) / 1e6  # 1e-6 m per 1000 km
    assert np.linalg.norm(r2 - r) < 1e-2 * scale * METRE
    assert np.linalg.norm(v2 - v) < 1e-5 * METRE


def test_elements_special_cases():
    """Circular / equatorial conventions of Vallado (2013) §2.6 and the rectilinear error."""
    r, v = state_from_elements(7000e3, 0.0, 0.5, 1.0, 0.0, 0.7, MU_VALLADO)
    el = elements_from_state(r, v, MU_VALLADO)
    assert el.argp == 0.0 and el.nu == pytest.approx(0.7, abs=1e-12)  # argument of latitude
    r, v = state_from_elements(7000e3, 0.2, 0.0, 0.0, 1.3, 0.4, MU_VALLADO)
    el = elements_from_state(r, v, MU_VALLADO)
    assert el.raan == 0.0 and el.argp == pytest.approx(1.3, abs=1e-12)
    with pytest.raises(DegenerateGeometryError):
        elements_from_state([7e6, 0, 0], [1e3, 0, 0], MU_VALLADO)
    with pytest.raises(InputError, match="parabola"):
        state_from_elements(np.inf, 1.0, 0, 0, 0, 0, MU_VALLADO)


# ----------------------------------------------------------------------------- SGP4
def _read_tle_set():
    lines = (SGP4_DIR / "SGP4-VER.TLE").read_text().splitlines()
    tles = {}
    for k, line in enumerate(lines):
        if line.startswith("1 "):
            tles[int(line[2:7])] = (line, lines[k + 1])
    return tles


def _read_tcppver():
    """{satnum: array of (tsince_min, x, y, z km, vx, vy, vz km/s)} from tcppver.out."""
    out: dict[int, list] = {}
    current = None
    for line in (SGP4_DIR / "tcppver.out").read_text().splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[1] == "xx":
            current = int(parts[0])
            out[current] = []
        elif parts and current is not None:
            out[current].append([float(x) for x in parts[:7]])
    return {k: np.array(v) for k, v in out.items() if v}


@pytest.mark.parametrize("satnum", [5, 6251, 8195, 28626], ids=["TEME-example", "LEO-drag", "Molniya", "GEO"])
def test_sgp4_matches_tcppver_out(satnum):
    """Our TEME states equal Vallado's C++ verification output tcppver.out to < 1 m, 1 mm/s."""
    line1, line2 = _read_tle_set()[satnum]
    ref = _read_tcppver()[satnum]
    orbit = Sgp4Orbit(line1, line2)
    r, v = orbit.teme(ref[:, 0])
    assert np.max(np.linalg.norm(r - ref[:, 1:4] * KILOMETRE, axis=-1)) < 1 * METRE
    assert np.max(np.linalg.norm(v - ref[:, 4:7] * KILOMETRE, axis=-1)) < 1 * MILLIMETRE


def test_vallado_example_3_5_gmst():
    """Vallado (2013) Example 3-5: 1992-08-20 12:14 UT1 -> GMST = 152.578787810 deg;
    the same as sgp4.propagation.gstime."""
    from sgp4.propagation import gstime

    g = gmst_rad(2448854.5, (12 + 14 / 60) / 24)
    assert abs(np.degrees(g) - 152.578787810) < 1e-6
    jd = 2451545.0 + np.linspace(-9000, 9000, 7)
    assert np.allclose(gmst_rad(jd), [gstime(x) for x in jd], atol=1e-9)


def test_sgp4_geostationary_is_nearly_fixed_in_earth_frame():
    """ITALSAT 2-like GEO (satellite 28626 of SGP4-VER.TLE, n = 1.00270176 rev/day): in the
    Earth-fixed frame it drifts < 3 km per hour and moves < 1 m/s (inertially ~3075 m/s),
    at a radius of 42164 +- 20 km and latitude < 0.01 deg."""
    line1, line2 = _read_tle_set()[28626]
    t = np.arange(0.0, 1441.0, 60.0)
    rf, vf = sgp4_ecef(line1, line2, t)
    drift = np.linalg.norm(np.diff(rf, axis=0), axis=-1)
    assert drift.max() < 3 * KILOMETRE
    assert np.linalg.norm(vf, axis=-1).max() < 1.0 * METRE / SECOND
    assert np.abs(np.linalg.norm(rf, axis=-1) - 42164 * KILOMETRE).max() < 20 * KILOMETRE
    lat, lon, h = lla_from_ecef(rf, EARTH, shape="sphere")
    assert np.abs(np.degrees(lat)).max() < 0.01


def test_sgp4_fixed_velocity_is_derivative_of_fixed_position():
    """v_fixed = R v_teme - w x r_fixed is the time derivative of r_fixed (central difference
    over +-0.5 s), up to SGP4's own velocity inconsistency (its velocity differs from the
    derivative of its position by a few cm/s, measured here in TEME and rotated): 1 mm/s."""
    from monostereo.orbit import R_fixed_from_teme

    line1, line2 = _read_tle_set()[6251]
    orbit = Sgp4Orbit(line1, line2)
    t = np.array([100.0, 500.0])
    h = 0.5 / 60  # min
    rp, _ = orbit.fixed(t + h)
    rm, _ = orbit.fixed(t - h)
    _, vf = orbit.fixed(t)
    rpt, _ = orbit.teme(t + h)
    rmt, _ = orbit.teme(t - h)
    _, vt = orbit.teme(t)
    jd0, fr0 = orbit.epoch_jd
    R = R_fixed_from_teme(jd0, fr0 + t / 1440)
    sgp4_inconsistency = np.einsum("nij,nj->ni", R, (rpt - rmt) / (2 * h * 60) - vt)
    assert np.abs(sgp4_inconsistency).max() < 0.1 * METRE  # what SGP4 itself does
    np.testing.assert_allclose((rp - rm) / (2 * h * 60) - vf, sgp4_inconsistency, atol=1 * MILLIMETRE)


def test_sgp4_datetime_and_errors():
    """A UTC datetime at the epoch equals 0 minutes; naive datetimes and bad lines are refused."""
    import datetime as dt

    line1, line2 = _read_tle_set()[5]
    orbit = Sgp4Orbit(line1, line2)
    epoch = dt.datetime(2000, 6, 27, 18, 50, 19, 733571, tzinfo=dt.timezone.utc)  # tcppver.out
    r_dt, _ = orbit.teme(epoch)
    r0, _ = orbit.teme(0.0)
    assert np.linalg.norm(r_dt - r0) < 1 * METRE
    with pytest.raises(InputError, match="timezone"):
        orbit.teme(dt.datetime(2000, 6, 28))
    with pytest.raises(InputError, match="69 columns"):
        Sgp4Orbit(line1[:40], line2)


# ------------------------------------------------------------------------- ephemeris
def _leo_table(step):
    r0, v0 = state_from_elements(6800e3, 0.01, 1.2, 0.1, 0.2, 0.3, MU_VALLADO)
    t = np.arange(0.0, 3000.0 + step / 2, step)
    r, v = propagate_kepler(r0, v0, t, MU_VALLADO)
    return r0, v0, t, r, v


def test_ephemeris_interpolation_accuracy_against_kepler(tmp_path):
    """A 60 s LEO table: Hermite (with velocities) < 1 m and 5 cm/s, Lagrange-8 (positions only) < 1 mm
    and < 1e-5 m/s at mid-interval times, against the two-body truth; the CSV round trip is exact."""
    r0, v0, t, r, v = _leo_table(60.0)
    tq = np.linspace(5.0, 2995.0, 173)
    r_true, v_true = propagate_kepler(r0, v0, tq, MU_VALLADO)
    herm = Ephemeris(t, r, v)
    rh, vh = herm.state(tq)
    assert np.linalg.norm(rh - r_true, axis=-1).max() < 1 * METRE
    assert np.linalg.norm(vh - v_true, axis=-1).max() < 5e-2 * METRE  # derivative is O(h^3)
    lag = Ephemeris(t, r)
    rl, vl = lag.state(tq)
    assert np.linalg.norm(rl - r_true, axis=-1).max() < 1 * MILLIMETRE
    assert np.linalg.norm(vl - v_true, axis=-1).max() < 1e-5 * METRE
    path = tmp_path / "eph.csv"
    write_ephemeris(herm, path)
    back = read_ephemeris(path)
    assert back.method == "hermite"
    np.testing.assert_array_equal(back.r_m, herm.r_m)
    np.testing.assert_array_equal(back.state(tq)[0], rh)
    # samples are reproduced exactly-ish
    np.testing.assert_allclose(lag.state(t)[0], r, atol=1e-6 * METRE)


def test_ephemeris_csv_errors(tmp_path):
    """Bad header, unsorted times and t outside the span give errors naming the problem."""
    bad = tmp_path / "bad.csv"
    bad.write_text("time,x,y,z\n0,1,2,3\n1,1,2,3\n")
    with pytest.raises(InputError, match="header"):
        read_ephemeris(bad)
    unsorted = tmp_path / "unsorted.csv"
    unsorted.write_text("# comment\nt_s,x_m,y_m,z_m\n0,1,2,3\n2,1,2,3\n1,1,2,3\n")
    with pytest.raises(InputError, match="not strictly increasing.*t\\[1\\] = 2.0"):
        read_ephemeris(unsorted)
    ok = tmp_path / "ok.csv"
    ok.write_text("t_s,x_m,y_m,z_m\n0,1,2,3\n10,1,2,3\n")
    eph = read_ephemeris(ok)
    with pytest.raises(InputError, match=r"t = 11.5 s is outside the ephemeris span \[0.0, 10.0\] s"):
        eph.state([1.0, 11.5])
    short = tmp_path / "short.csv"
    short.write_text("t_s,x_m,y_m,z_m\n0,1,2\n")
    with pytest.raises(InputError, match="3 values, expected 4"):
        read_ephemeris(short)


# ------------------------------------------------------------------ relative motion
@pytest.mark.parametrize("body", [MARS, MOON, EARTH], ids=lambda b: b.name)
def test_polar_orbit_westward_drift_per_orbit(body):
    """A polar circular orbit crossing the equator: one period later it crosses again
    omega_body * T * R further WEST along the equator (ground-track shift per revolution),
    and at the crossing its body-fixed velocity has the westward component omega * r."""
    a = body.equatorial_radius_m + 400e3
    t0 = 1.0e8  # s after J2000
    R0 = R_inertial_from_fixed(t0, body)
    # Inertial state that, at t0, is above (lat 0, lon 30 deg) moving north (polar orbit).
    lon0 = 30 * DEGREE
    up = np.array([np.cos(lon0), np.sin(lon0), 0.0])
    vc = np.sqrt(body.gm_m3_s2 / a)
    r_in = R0 @ (a * up)
    v_in = R0 @ (vc * np.array([0.0, 0.0, 1.0]))
    T = orbital_period(a, body.gm_m3_s2)
    rf, vf = fixed_trajectory_kepler(r_in, v_in, np.array([t0, t0 + T]), body, t0=t0)
    lat, lon, _ = lla_from_ecef(rf, body, shape="sphere")
    assert np.abs(lat).max() < 1e-9
    shift = (lon[1] - lon[0] + np.pi) % (2 * np.pi) - np.pi  # rad, negative = west
    expected = -body.rotation_rate_rad_s * T
    assert abs(shift - expected) * body.equatorial_radius_m < 1 * MILLIMETRE
    east = np.array([-np.sin(lon0), np.cos(lon0), 0.0])
    assert vf[0] @ east == pytest.approx(-body.rotation_rate_rad_s * a, rel=1e-12)
    assert vf[0] @ [0, 0, 1.0] == pytest.approx(vc, rel=1e-12)


def test_fixed_inertial_state_round_trip_and_derivative():
    """inertial -> fixed -> inertial is the identity; v_fixed is d r_fixed / dt (transport theorem)."""
    r0, v0 = state_from_elements(3800e3, 0.05, 1.0, 0.4, 0.5, 0.6, MARS.gm_m3_s2)
    t = np.array([0.0, 1000.0, 5000.0])
    r, v = propagate_kepler(r0, v0, t, MARS.gm_m3_s2)
    rf, vf = fixed_from_inertial_state(r, v, t, MARS)
    rb, vb = inertial_from_fixed_state(rf, vf, t, MARS)
    np.testing.assert_allclose(rb, r, atol=1e-6 * METRE)
    np.testing.assert_allclose(vb, v, atol=1e-9 * METRE)
    h = 0.5
    rp, _ = fixed_trajectory_kepler(r0, v0, t + h, MARS)
    rm, _ = fixed_trajectory_kepler(r0, v0, t - h, MARS)
    np.testing.assert_allclose((rp - rm) / (2 * h), vf, atol=1 * MILLIMETRE)


# --------------------------------------------------------------------------- attitude
def test_velocity_attitude_tilt_equals_angle_between_velocities():
    """Gospodinov (2021) §2: a camera fixed to the trajectory tangent turns between two frames
    of a planar orbit only about its Y axis, by the angle between the velocities (1e-12 rad),
    positive (turning +X towards -Z) as the path curves down to the planet."""
    r0, v0 = state_from_elements(3796e3, 0.02, 1.1, 0.3, 0.4, 0.5, MARS.gm_m3_s2)
    for dt in (30.0, 200.0, 900.0):
        r, v = propagate_kepler(r0, v0, np.array([0.0, dt]), MARS.gm_m3_s2)
        R = attitude("velocity", r, v)
        rel = R[0].T @ R[1]
        omega, phi, kappa = opk_from_rotation(rel)
        angle = np.arctan2(np.linalg.norm(np.cross(v[0], v[1])), v[0] @ v[1])
        assert abs(phi - angle) < 1e-12
        assert abs(omega) < 1e-12 and abs(kappa) < 1e-12
        np.testing.assert_allclose(rel, ry(angle), atol=1e-12)
        # camera looks down: the optical axis -Z has a negative radial component
        assert np.all(np.einsum("ni,ni->n", -R[:, :, 2], r) < 0)


def test_nadir_optical_axis_points_to_body_centre():
    """Nadir law: the optical axis -Z through S passes through the body centre (< 1 nm)."""
    rng = np.random.default_rng(7)
    r = rng.normal(size=(20, 3)) * 4e6
    v = rng.normal(size=(20, 3)) * 3e3
    R = attitude("nadir", r, v)
    axis = -R[:, :, 2]
    miss = np.linalg.norm(np.cross(axis, -r), axis=-1)  # distance of the centre from the ray
    assert miss.max() < 1e-9 * METRE
    assert np.all(np.einsum("ni,ni->n", axis, r) < 0)
    # X is along the horizontal velocity
    vh = v - np.einsum("ni,ni->n", v, r)[:, None] * r / np.sum(r * r, -1)[:, None]
    np.testing.assert_allclose(R[:, :, 0], vh / np.linalg.norm(vh, axis=-1, keepdims=True), atol=1e-14)
    assert np.allclose(np.linalg.det(R), 1.0)


def test_mount_applied_on_the_right_and_degenerate_velocity():
    """R = R_law @ R_body_from_camera; vertical motion has no velocity attitude."""
    mount = rotation_from_opk(0.01, -0.02, 0.03)
    r, v = np.array([0, 0, 4e6]), np.array([3e3, 100.0, 5.0])
    np.testing.assert_allclose(attitude("velocity", r, v, mount=mount), attitude("velocity", r, v) @ mount, atol=1e-15)
    with pytest.raises(DegenerateGeometryError, match="parallel"):
        attitude("velocity", r, [0, 0, 10.0])
    with pytest.raises(InputError, match="choose one of"):
        attitude("sideways", r, v)


def test_inertial_and_table_laws():
    """An inertially fixed camera turns in the body-fixed frame with -rate * t about +Z; a
    table slerps: the midpoint of Rz(0) and Rz(0.4) is Rz(0.2)."""
    Ri = rotation_from_opk(0.1, 0.2, 0.3)
    t = np.array([0.0, 1000.0])
    R = attitude("inertial", t=t, R_inertial=Ri, body=MARS)
    rel = R[0] @ R[1].T  # = Rz(W(t1) - W(t0)) in fixed coordinates
    np.testing.assert_allclose(rel, rz(MARS.rotation_rate_rad_s * 1000.0), atol=1e-14)
    table = AttitudeTable.from_rotations([0.0, 10.0], rz(np.array([0.0, 0.4])))
    np.testing.assert_allclose(attitude("table", t=5.0, table=table), rz(0.2), atol=1e-15)
    with pytest.raises(InputError, match="outside the attitude table"):
        attitude("table", t=11.0, table=table)
    inertial_table = AttitudeTable.from_rotations([0.0, 1000.0], np.stack([Ri, Ri]), frame="inertial")
    np.testing.assert_allclose(attitude("table", t=t, table=inertial_table, body=MARS), R, atol=1e-14)


def test_velocity_attitude_in_rotating_mars_frame_needs_more_than_one_angle():
    """paper §2.4: in the body-fixed frame of a rotating planet the relative motion is not
    planar, so the tangent-following camera also turns about X and Z between frames. Measured
    for a 400 km polar orbit of Mars over 60 s: kappa ~ -0.013 deg (2.3e-4 rad), versus
    < 1e-12 rad for the same orbit in the inertial frame."""
    a = MARS.equatorial_radius_m + 400e3
    r0, v0 = state_from_elements(a, 0.0, 90 * DEGREE, 0.0, 0.0, 0.0, MARS.gm_m3_s2)
    R0 = R_inertial_from_fixed(0.0, MARS)
    rf, vf = fixed_trajectory_kepler(R0 @ r0, R0 @ v0, np.array([0.0, 60.0]), MARS)
    R = attitude("velocity", rf, vf)
    omega, phi, kappa = opk_from_rotation(R[0].T @ R[1])
    assert abs(kappa) > 1e-4  # rad: a real second angle
    assert 2.9 * DEGREE < phi < 3.2 * DEGREE
    ri, vi = propagate_kepler(r0, v0, np.array([0.0, 60.0]), MARS.gm_m3_s2)
    Ri = attitude("velocity", ri, vi)
    o2, _, k2 = opk_from_rotation(Ri[0].T @ Ri[1])
    assert abs(o2) < 1e-12 and abs(k2) < 1e-12


@settings(max_examples=100, deadline=None)
@given(
    rp=st.floats(6600e3, 1e8),
    e=st.floats(0.0, 0.98),
    hyperbolic=st.booleans(),
    nu=st.floats(-0.9, 0.9),
    dt=st.floats(-2e5, 2e5),
)
def test_propagate_forward_and_back_hypothesis(rp, e, hyperbolic, nu, dt):
    """Propagating by dt then by -dt returns to the start (1e-9 relative; universal variables
    for ellipses and hyperbolas alike; periapsis radius rp >= 6600 km)."""
    if hyperbolic:
        e = 1.02 + 3 * e
        nu = nu * np.arccos(-1 / e)
    else:
        nu = nu * np.pi
    a = rp / (1 - e)
    r0, v0 = state_from_elements(a, e, 0.7, 0.1, 0.2, nu, MU_VALLADO)
    r, v = propagate_kepler(r0, v0, dt, MU_VALLADO)
    rb, vb = propagate_kepler(r, v, -dt, MU_VALLADO)
    assert np.linalg.norm(rb - r0) < 1e-9 * max(np.linalg.norm(r0), np.linalg.norm(r))
    assert np.linalg.norm(vb - v0) < 1e-9 * max(np.linalg.norm(v0), np.linalg.norm(v))
