"""The automatic tilt reading, its model error and the plausibility checks (issue 12 items 1, 5).

References: two-body orbits computed here in closed form (circular: r = R (cos nt, sin nt, 0);
elliptical: the conic from the orbital elements, as tests/test_trajectory.py); Mars GM
4.282837e13 m^3/s^2 and rotation 7.088218e-5 rad/s (IAU WGCCRE 2015, the planet table of
monostereo.planet); the Moon's mean radius 1737.4 km. The truth of the body-fixed tilt is the
angle between the true body-fixed velocities at S1 and S2 (the velocity attitude's tilt).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from typer.testing import CliRunner

from monostereo.budget.readings import check_positions, choose_tilt
from monostereo.cli.main import app
from monostereo.errors import InputError
from monostereo.geometry.angles import angle_between
from monostereo.geometry.rotation import rotation_from_axis_angle
from monostereo.units import KILOMETRE, METRE

MU_MARS, R_MARS, W_MARS = 4.282837e13, 3389.5e3, 7.088218e-5
MU_MOON, R_MOON = 4.9028e12, 1737.4e3
runner = CliRunner()


def mars_arc(chord=12 * KILOMETRE, altitude=120 * KILOMETRE):
    """Body-fixed S1, D, S2, times and the true body-fixed tilt of a circular equatorial Mars orbit."""
    R = R_MARS + altitude
    n = math.sqrt(MU_MARS / R**3)
    T = chord / (R * n) / 2
    times = np.array([-T, 0.0, T])
    omega = np.array([0.0, 0.0, W_MARS])
    r_f, v_f = [], []
    for t in times:
        r_i = R * np.array([math.cos(n * t), math.sin(n * t), 0.0])
        v_i = R * n * np.array([-math.sin(n * t), math.cos(n * t), 0.0])
        Rt = rotation_from_axis_angle([0, 0, 1], -W_MARS * t)
        r_f.append(Rt @ r_i)
        v_f.append(Rt @ v_i - np.cross(omega, Rt @ r_i))
    return r_f, times, omega, angle_between(v_f[0], v_f[2])


def test_auto_chooses_kepler_on_a_rotating_planet_and_d_only_checks_it():
    """Mars, 120 km, 12 km chord, D with 2 cm noise, times known (the issue's scene): auto takes
    kepler in the inertial frame with the planet's rotation; its error is < 1e-10 rad while the
    circle inherits 8 dD / c ~ 1.3e-5 rad; the circle's sigma says so."""
    r, times, omega, truth = mars_arc()
    d = r[1] + 0.02 * r[1] / np.linalg.norm(r[1])  # 2 cm radial error of D
    c = choose_tilt(r[0], d, r[2], sigma_d=0.02 * METRE, times=times, mu=MU_MARS, vertical=r[0], frame_rotation=omega,
                    body_radius=R_MARS, body_name="Mars")
    assert c.method == "kepler" and "kepler" in c.reason and "D only checks it" in c.reason
    assert abs(c.alpha - truth) < 1e-10
    circle = c.readings["circle"]
    assert abs(circle.alpha - truth) > 5e-6
    assert circle.sigma_random == pytest.approx(8 * 0.02 / 12e3, rel=0.15)  # paper §2.6
    assert c.sigma < 1e-3 * circle.sigma
    assert c.warnings == []


def test_auto_without_gm_takes_the_circle():
    """A conventional-frame arc (no GM, no planet): the circle, exact for a circular path."""
    R, th = 1.0e6, 0.01
    pts = [np.array([R * np.sin(a), 0.0, R * np.cos(a) - R]) for a in (0.0, th / 2, th)]
    c = choose_tilt(*pts, sigma_d=0.01)
    assert c.method == "circle" and abs(c.alpha - th) < 1e-12
    assert c.readings["parabola"].sigma_model == pytest.approx(abs(c.readings["parabola"].alpha - th), rel=1e-6)


def test_the_model_error_of_the_circle_on_an_ellipse_is_its_difference_to_kepler():
    """Lunar orbit, e = 0.05, 100 km chord, exact points with times: the circle's model sigma
    equals its true error (the difference to the exact Lambert conic) to 1e-11 rad (of 1.6e-8)."""
    a, e = R_MOON + 100 * KILOMETRE, 0.05
    p = a * (1 - e * e)
    nus = [0.3, 0.3 + 0.0263, 0.3 + 0.0526]
    r = [np.array([p / (1 + e * math.cos(nu)) * math.cos(nu), p / (1 + e * math.cos(nu)) * math.sin(nu), 0.0])
         for nu in nus]
    v = [math.sqrt(MU_MOON / p) * np.array([-math.sin(nu), e + math.cos(nu), 0.0]) for nu in nus]

    def time_of(nu):
        E = 2 * math.atan(math.sqrt((1 - e) / (1 + e)) * math.tan(nu / 2))
        return (E - e * math.sin(E)) / math.sqrt(MU_MOON / a**3)

    times = [time_of(nu) for nu in nus]
    truth = angle_between(v[0], v[2])
    c = choose_tilt(*r, times=times, mu=MU_MOON)
    circle = c.readings["circle"]
    assert abs(c.alpha - truth) < 1e-10
    assert circle.sigma_model == pytest.approx(abs(circle.alpha - truth), abs=1e-11)
    assert circle.sigma_model > 1e-9


def test_refuses_a_vertical_along_the_motion():
    r, times, omega, _ = mars_arc()
    along = (r[2] - r[0]) + 0.02 * (r[0] / np.linalg.norm(r[0])) * 12e3  # ~1 deg from the motion
    with pytest.raises(InputError, match=r"deg from the direction of motion S1->S2 .* give the local up"):
        choose_tilt(r[0], r[1], r[2], vertical=along)


def test_refuses_positions_typed_in_km():
    r, times, omega, _ = mars_arc()
    km = [p / 1000 for p in r]
    with pytest.raises(InputError, match=r"0.00\d+ Mars radii.*typed in km\? give metres"):
        choose_tilt(*km, body_radius=R_MARS, body_name="Mars")
    with pytest.raises(InputError, match=r"positions in km or times in ms"):
        check_positions(*km, mu=MU_MARS, times=times)


def test_refuses_d_far_from_the_lambert_arc_and_warns_beyond_three_sigma():
    r, times, omega, _ = mars_arc()
    up = r[1] / np.linalg.norm(r[1])
    kw = dict(sigma_d=0.02, times=times, mu=MU_MARS, vertical=r[0], frame_rotation=omega)
    with pytest.raises(InputError, match=r"D is 1e\+04 m from the Lambert arc .* check D"):
        choose_tilt(r[0], r[1] + 1e4 * up, r[2], **kw)
    c = choose_tilt(r[0], r[1] + 0.2 * up, r[2], **kw)  # 10 sigma: a warning
    assert any("D is 0.2 m from the Lambert arc" in w for w in c.warnings)
    # the circle through that D turns by 8 x 0.2 m / 12 km more: 10 x their combined sigma
    assert any("tilt readings kepler and circle differ" in w and "combined sigma" in w for w in c.warnings)


def test_refuses_d_far_from_a_planet_centred_arc_without_times():
    r, _, _, _ = mars_arc()
    up = r[1] / np.linalg.norm(r[1])
    with pytest.raises(InputError, match=r"from a planet-centred arc \(sagitta"):
        choose_tilt(r[0], r[1] + 1e3 * up, r[2], sigma_d=0.02, mu=MU_MARS)


def test_refuses_a_parabola_turning_by_150_deg():
    """The issue's 152 deg parabola: D 10 km off a 12 km chord in a conventional frame."""
    with pytest.raises(InputError, match=r"parabola reading turns by .* deg between S1 and S2"):
        choose_tilt([0.0, 0, 0], [6e3, 0, -1e4], [12e3, 0, 0], method="parabola", vertical=[0, 0, 1])


def test_cli_tilt_auto_with_body_and_one_line_refusals():
    r, times, omega, truth = mars_arc()
    fmt = lambda p: ",".join(f"{x:.9f}" for x in p)  # noqa: E731
    args = ["tilt", "--s1", fmt(r[0]), "--d", fmt(r[1]), "--s2", fmt(r[2]), "--times", fmt(times), "--body", "mars",
            "--vertical", fmt(r[0]), "--d-sigma-m", "0.02", "--json"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.stderr
    import json

    out = json.loads(res.stdout)
    assert out["method"] == "kepler" and abs(out["alpha_rad"] - truth) < 1e-9
    res = runner.invoke(app, ["tilt", "--s1", fmt(r[0] / 1000), "--d", fmt(r[1] / 1000), "--s2", fmt(r[2] / 1000),
                              "--body", "mars"])
    assert res.exit_code == 2 and res.stderr.strip().count("\n") == 0 and "typed in km" in res.stderr
