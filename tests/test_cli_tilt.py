"""CLI: ``monostereo tilt`` and ``monostereo spin-geometry`` (typer CliRunner, real commands).

References: the JSON contract of docs/tilt.md; docs/developing.md (one-line errors, exit 2);
the expected numbers come from the library tests (Gospodinov 2021 eq. 1, paper §2.2, §2.3).
"""

import json
import math

import numpy as np
from typer.testing import CliRunner

from monostereo.cli.main import app
from monostereo.units import KILOMETRE

runner = CliRunner()
MU_MOON = 4.9028e12


def _arc(R, theta, centre=(0.0, 0.0, 0.0)):
    """S1, D, S2 on a circle of radius R about centre in the XZ plane, starting at the top."""
    c = np.asarray(centre)
    return [c + [R * math.sin(a), 0.0, R * math.cos(a)] for a in (0.0, theta / 2, theta)]


def _opt(p):
    return ",".join(repr(float(v)) for v in p)


def test_tilt_json_keys_and_values():
    """Circular lunar orbit, 10 km chord: circle = true turn; JSON has the documented keys."""
    R = 1837.4 * KILOMETRE
    theta = 10 * KILOMETRE / R
    s1, d, s2 = _arc(R, theta, centre=(0.0, 0.0, -R))  # local frame: S1 at the origin
    res = runner.invoke(app, ["tilt", "--s1", _opt(s1), "--d", _opt(d), "--s2", _opt(s2), "--method", "circle", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    for key in ("alpha_rad", "alpha_deg", "tangent_s1", "tangent_s2", "frame", "s2_conventional", "methods"):
        assert key in out
    assert abs(out["alpha_rad"] - theta) < 1e-12
    assert abs(out["alpha_deg"] - math.degrees(theta)) < 1e-10
    assert np.asarray(out["frame"]).shape == (3, 3)
    assert set(out["methods"]) == {"parabola", "circle"}
    assert out["velocity_d"] is None


def test_tilt_kepler_with_times_gives_velocity_d():
    """Planet-centred circular orbit with times: velocity_d = the circular speed sqrt(mu/R), 1 mm/s."""
    R = 1837.4 * KILOMETRE
    theta = 10 * KILOMETRE / R
    n = math.sqrt(MU_MOON / R**3)
    s1, d, s2 = _arc(R, theta)
    times = f"0,{theta / 2 / n!r},{theta / n!r}"
    res = runner.invoke(
        app,
        ["tilt", "--s1", _opt(s1), "--d", _opt(d), "--s2", _opt(s2), "--method", "kepler",
         "--mu", "4.9028e12", "--times", times, "--json"],
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert abs(np.linalg.norm(out["velocity_d"]) - math.sqrt(MU_MOON / R)) < 1e-3
    assert abs(out["alpha_rad"] - theta) < 1e-10
    assert set(out["methods"]) == {"parabola", "circle", "kepler"}


def test_tilt_human_output_has_the_table():
    res = runner.invoke(app, ["tilt", "--s1", "0,0,0", "--d", "4999.9,0,-12.5", "--s2", "9999.6,0,-50"])
    assert res.exit_code == 0, res.output
    assert "alpha" in res.stdout and "parabola" in res.stdout and "circle" in res.stdout


def test_tilt_bad_vector_is_one_line_exit_2():
    res = runner.invoke(app, ["tilt", "--s1", "0,0", "--d", "1,0,0", "--s2", "2,0,0"])
    assert res.exit_code == 2
    assert res.stderr.strip().count("\n") == 0 and "--s1" in res.stderr


def test_tilt_degenerate_geometry_is_one_line_exit_2():
    res = runner.invoke(app, ["tilt", "--s1", "0,0,0", "--d", "0,0,0", "--s2", "2,0,0"])
    assert res.exit_code == 2
    assert res.stderr.strip().count("\n") == 0 and "S1 and D coincide" in res.stderr
    res = runner.invoke(app, ["tilt", "--s1", "0,0,0", "--d", "1,0,1", "--s2", "2,0,0", "--method", "kepler"])
    assert res.exit_code == 2 and "needs mu" in res.stderr


def test_spin_geometry_json():
    """L = 5 m, a = 10 deg: chord 2 L sin 5 deg, paper 2 L tan 5 deg, ratio sec 5 deg, pose2."""
    res = runner.invoke(
        app,
        ["spin-geometry", "--axis-point", "0,0,0", "--axis-dir", "0,0,1", "--camera", "0,-5,0",
         "--camera-opk-deg", "90,0,0", "--angle-deg", "10", "--json"],
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    a = math.radians(10)
    assert abs(out["L_m"] - 5.0) < 1e-12
    assert abs(out["chord_base_m"] - 10 * math.sin(a / 2)) < 1e-12
    assert abs(out["paper_base_m"] - 10 * math.tan(a / 2)) < 1e-12
    assert abs(out["base_ratio"] - 1 / math.cos(a / 2)) < 1e-12
    assert abs(out["base_difference_m"] - (out["paper_base_m"] - out["chord_base_m"])) < 1e-15
    np.testing.assert_allclose(out["pose2"]["position_m"], [-5 * math.sin(a), -5 * math.cos(a), 0.0], atol=1e-12)
    np.testing.assert_allclose(out["pose2"]["opk_deg"], [90.0, -10.0, 0.0], atol=1e-9)


def test_spin_geometry_errors_exit_2():
    res = runner.invoke(app, ["spin-geometry", "--axis-point", "0,0,0", "--axis-dir", "0,0,1",
                              "--camera", "0,0,5", "--angle-deg", "10"])
    assert res.exit_code == 2 and "on the rotation axis" in res.stderr
    res = runner.invoke(app, ["spin-geometry", "--axis-point", "0,0,nan", "--axis-dir", "0,0,1",
                              "--camera", "0,1,5", "--angle-deg", "10"])
    assert res.exit_code == 2 and res.stderr.strip().count("\n") == 0 and "--axis-point" in res.stderr


def test_tilt_frame_rotation_option_reaches_kepler():
    """--frame-rotation changes only the kepler tilt (Moon-fixed positions, 2.6617e-6 rad/s; the
    circle's model error, its difference to kepler, changes with it)."""
    import json as _json
    import math as _math

    R, mu = 1787.4e3, 4.9028e12
    n = _math.sqrt(mu / R**3)
    pts = [",".join(f"{v:.6f}" for v in (R * _math.cos(n * t), R * _math.sin(n * t), 0.0)) for t in (-3.8, 0.0, 3.8)]
    args = ["tilt", "--s1", pts[0], "--d", pts[1], "--s2", pts[2], "--method", "kepler", "--mu", str(mu),
            "--times", "-3.8,0,3.8", "--json"]
    plain = _json.loads(CliRunner().invoke(app, args).stdout)
    turned = _json.loads(CliRunner().invoke(app, args + ["--frame-rotation", "0,0,2.6617e-6"]).stdout)
    assert turned["methods"]["circle"]["alpha_rad"] == plain["methods"]["circle"]["alpha_rad"]
    assert abs(turned["alpha_rad"] - plain["alpha_rad"]) > 1e-5
