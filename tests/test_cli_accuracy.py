"""CLI: ``monostereo accuracy`` (typer CliRunner, real commands).

References: the JSON contract of docs/budget.md and docs/interfaces.md (keys
sigma_alpha_rad, sigma_x_m, sigma_y_m, sigma_z_m and monte_carlo with the same keys);
docs/developing.md (one-line errors naming the value, exit code 2).
"""

import json

import pytest
from typer.testing import CliRunner

from monostereo.budget.study import plan_study
from monostereo.io.plan_file import plan_from_dict
from monostereo.cli.main import app
from monostereo.report.accuracy_plots import PLOT_NAMES

runner = CliRunner()
KEYS = ("sigma_alpha_rad", "sigma_x_m", "sigma_y_m", "sigma_z_m")


def test_accuracy_json_keys_and_values():
    """--json: the four keys, monte_carlo with the same keys; numbers equal the library's plan_study
    (analytic to 1e-12 relative; the seeded Monte Carlo exactly)."""
    res = runner.invoke(app, ["accuracy", "--trials", "2000", "--seed", "3", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    lib = plan_study(plan_from_dict({"study": {"trials": 2000, "seed": 3}}))
    for key in KEYS:
        assert key in out and key in out["monte_carlo"]
        assert out[key] == pytest.approx(lib[key], rel=1e-12)
        assert out["monte_carlo"][key] == pytest.approx(lib["monte_carlo"][key], rel=1e-12)
    for key in ("dominant_source", "paper_model_error_m", "d_sigma_to_halve_sigma_z_m", "sigma_z_by_source_m"):
        assert key in out
    assert out["monte_carlo"]["trials"] == 2000


def test_accuracy_flags_override_the_plan_file(tmp_path):
    """A plan TOML sets H = 50 km and D sigma 0.2 m; --altitude-km 80 overrides H, D sigma stays."""
    plan = tmp_path / "plan.toml"
    plan.write_text('[planet]\nname = "moon"\n[orbit]\naltitude_km = 50.0\nbase_km = 8.0\n[trajectory]\nd_sigma_m = 0.2\n')
    res = runner.invoke(app, ["accuracy", "--plan", str(plan), "--altitude-km", "80", "--trials", "0", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["geometry"]["altitude_m"] == pytest.approx(80e3)
    assert out["plan"]["sources"]["d"] == 0.2 and out["geometry"]["base_m"] == pytest.approx(8e3)
    assert out["monte_carlo"] is None
    assert out["dominant_source"] == "d"  # 20 cm on D dominates the height


def test_accuracy_time_between_frames_and_mars(tmp_path):
    res = runner.invoke(app, ["accuracy", "--planet", "mars", "--altitude-km", "300", "--time-s", "3",
                              "--method", "circle", "--trials", "0", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["geometry"]["time_between_frames_s"] == pytest.approx(3.0, rel=1e-12)


def test_accuracy_table_and_plots(tmp_path):
    """Without --json: the rich table; --plots writes the four PNGs."""
    res = runner.invoke(app, ["accuracy", "--trials", "1000", "--plots", str(tmp_path / "plots")])
    assert res.exit_code == 0, res.output
    assert "sigma Z" in res.stdout and "Monte Carlo" in res.stdout
    for name in PLOT_NAMES:
        data = (tmp_path / "plots" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--altitude-km", "abc"], "--altitude-km = 'abc'"),
        (["--altitude-km", "-5"], "--altitude-km = -5"),
        (["--focal-mm", "nan"], "--focal-mm = 'nan'"),
        (["--method", "spline"], "--method = 'spline'"),
        (["--attitude", "sideways"], "--attitude = 'sideways'"),
        (["--planet", "pluto"], "pluto"),
        (["--trials", "5"], "--trials = 5"),
        (["--trials", "1.5"], "--trials = '1.5'"),
        (["--base-km", "5000"], "base 5000 km"),
        (["--base-km", "5", "--time-s", "3"], "--base-km = 5 and --time-s = 3"),
        (["--image-sigma-px", "-1"], "--image-sigma-px = -1"),
        (["--plan", "no-such-plan.toml"], "no-such-plan.toml"),
    ],
)
def test_accuracy_bad_flags_are_one_line_exit_2(args, needle):
    res = runner.invoke(app, ["accuracy", "--trials", "0", *args] if "--trials" not in args else ["accuracy", *args])
    assert res.exit_code == 2, res.output
    assert res.stderr.strip().count("\n") == 0, res.stderr
    assert needle in res.stderr


def test_accuracy_unknown_plan_key_is_one_line_exit_2(tmp_path):
    plan = tmp_path / "bad.toml"
    plan.write_text("[orbit]\naltitude = 100\n")
    res = runner.invoke(app, ["accuracy", "--plan", str(plan), "--trials", "0"])
    assert res.exit_code == 2
    assert res.stderr.strip().count("\n") == 0 and "unknown key 'orbit.altitude'" in res.stderr


def test_accuracy_without_errors_gives_zero_sigmas_and_no_warning():
    """Every sigma 0: all outputs 0 (rounding clipped, no RuntimeWarning under strict pytest)."""
    res = runner.invoke(app, ["accuracy", "--trials", "500", "--image-sigma-px", "0", "--d-sigma-m", "0",
                              "--s-sigma-m", "0", "--timing-sigma-s", "0", "--focal-sigma-um", "0",
                              "--pp-sigma-um", "0", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["sigma_z_m"] == 0.0 and out["monte_carlo"]["sigma_z_m"] < 1e-6


def test_accuracy_plots_into_a_file_is_one_line_exit_2(tmp_path):
    target = tmp_path / "not-a-dir"
    target.write_text("x")
    res = runner.invoke(app, ["accuracy", "--trials", "0", "--plots", str(target)])
    assert res.exit_code == 2 and res.stderr.strip().count("\n") == 0 and "not-a-dir" in res.stderr
