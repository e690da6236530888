"""``monostereo demo`` and ``monostereo job-from-manifest`` (typer CliRunner, real files).

References: the demo contract of issue 4 (the JSON keys, fill > 90 %, DEM RMSE within
1.5 x the predicted precision) and docs/reconstruction.md.
"""

from __future__ import annotations

import json
import math

import pytest
from typer.testing import CliRunner

from monostereo.cli.main import app
from monostereo.io.reconstruct_job import load_reconstruct_job
from monostereo.pipeline.demo import DEMO_KEYS

runner = CliRunner()


@pytest.mark.slow
def test_demo_json_keys_and_figures(tmp_path):
    """A small demo (256 px): exactly the documented keys, every tilt method and the
    refinement, DEM error within 1.5 x the prediction, > 90 % of the seen cells filled,
    and the paper's model worse than the rigorous one."""
    out = tmp_path / "demo"
    r = runner.invoke(app, ["demo", "--out", str(out), "--size", "256", "--json"])
    assert r.exit_code == 0, r.output
    fig = json.loads(r.stdout)
    assert tuple(fig) == DEMO_KEYS
    assert set(fig["tilt_error_rad"]) == {"parabola", "circle", "kepler", "refined"}
    assert all(math.isfinite(v) for v in fig["tilt_error_rad"].values())
    assert fig["dem_rmse_m"] < 1.5 * fig["predicted_sigma_z_rms_m"]  # the RMS over the cells: the RMSE's peer
    assert math.isfinite(fig["predicted_sigma_z_m"]) and fig["predicted_sigma_z_m"] > 0
    assert fig["dem_fill_fraction"] > 0.90
    assert fig["dem_nmad_m"] <= fig["dem_p99_m"]
    assert fig["paper_model_error_m"] > 10.0  # paper §2.1: the simplified cosines cost tens of metres here
    for name in ("sim/manifest.json", "job.toml", "recon/dem.tif", "recon/cloud.las", "recon/report.html"):
        assert (out / name).is_file(), name
    # the table form
    r = runner.invoke(app, ["reconstruct", str(out / "job.toml"), "--out", str(out / "recon"), "--from", "8"])
    assert r.exit_code == 0, r.output
    assert "DEM RMSE vs truth" in r.stdout and "refined" in r.stdout


@pytest.mark.slow
def test_job_from_manifest_writes_what_a_user_has(tmp_path):
    """The job carries the MEASURED D, not the true one; the truth only under [truth]."""
    from monostereo.pipeline.simulate import simulate_default

    m = simulate_default(tmp_path / "sim", size=128, render={"samples_per_pixel": 1})
    r = runner.invoke(app, ["job-from-manifest", str(tmp_path / "sim"), "--out", str(tmp_path / "job.toml"),
                            "--method", "parabola", "--json"])
    assert r.exit_code == 0, r.output
    job = load_reconstruct_job(tmp_path / "job.toml")
    tr = m.data["trajectory"]
    assert list(job.trajectory.d_m) == pytest.approx(tr["D_measured_m"])
    assert list(job.trajectory.d_m) != pytest.approx(tr["D_m"], abs=1e-6)
    assert job.trajectory.method == "parabola"
    assert job.trajectory.d_sigma_m == m.data["trajectory"]["inertial_unit"]["noise_sigma_m"]
    assert all(p.is_file() for p in job.image_paths)
    assert job.resolve(job.truth.dem).is_file() and len(job.truth.poses) == 2
    r = runner.invoke(app, ["job-from-manifest", str(tmp_path / "nowhere"), "--out", str(tmp_path / "j.toml")])
    assert r.exit_code == 2 and "nowhere" in r.output
