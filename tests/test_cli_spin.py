"""CLI and pipeline: ``monostereo spin`` (real rendering, real OpenCV SIFT, typer CliRunner).

References: the stage files and JSON keys of docs/sections/spin.md; DEVELOPING.md (one-line
errors, exit code 2); the truth is the simulated scene (pipeline.spin.SpinScene).
"""

from __future__ import annotations

import json
import math

import pytest
from typer.testing import CliRunner

from monostereo.cli.main import app
from monostereo.errors import ConfigError, DataError
from monostereo.pipeline.spin import load_spin_job

runner = CliRunner()


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("spin")
    res = runner.invoke(app, ["spin", "--demo", "--out", str(out), "--frames", "8", "--size", "256",
                              "--samples", "1", "--json"])
    assert res.exit_code == 0, res.output
    return out, json.loads(res.stdout)


@pytest.mark.slow
def test_spin_demo_small_frames_recover_axis_rate_and_shape(demo):
    """Eight 256 px frames, 8 deg apart, L = 3.6 m: axis within 1 deg, rate within 2 %,
    median point error below 1.5 cm (the body is 1 m across, 4 m away)."""
    out, s = demo
    for name in ("01_tracks.npz", "02_spin.json", "03_points.ply", "04_accuracy.json", "summary.json",
                 "spin_job.toml", "truth.json", "frames/frame_007.png", "05_report.png"):
        assert (out / name).exists(), name
    acc = s["accuracy"]
    assert acc["axis_direction_error_deg"] < 1.0
    assert abs(acc["spin_rate_error_percent"]) < 2.0
    assert acc["point_error_median_m"] < 0.015
    assert s["points"] >= 50 and s["scale_known"]
    # the paper's base 2 L tan(a/2) is sec(a/2) too long
    assert s["paper_base_scale_error"] == pytest.approx(1 / math.cos(math.radians(4.0)) - 1, rel=0.05)


@pytest.mark.slow
def test_spin_job_rerun_reuses_tracks_and_known_spin_mode(demo, tmp_path):
    """Re-running the job reuses stage 01 (same job hash); a [known] axis and rate (the
    paper's case) intersects directly and reports no closed-form start."""
    out, _ = demo
    tracks = out / "01_tracks.npz"
    before = tracks.stat().st_mtime_ns
    truth = json.loads((out / "truth.json").read_text())
    text = (out / "spin_job.toml").read_text()
    text += (
        "\n[known]\n"
        f"axis_point_m = {truth['axis_point_m']}\n"
        f"axis_direction = {truth['axis_direction']}\n"
        f"spin_rate_deg_s = {truth['spin_rate_deg_s']}\n"
    )
    job = out / "known_job.toml"
    job.write_text(text)
    res = runner.invoke(app, ["spin", str(job), "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    assert tracks.stat().st_mtime_ns == before
    spin = json.loads((out / "02_spin.json").read_text())
    assert spin["initial"] is None
    s = json.loads(res.stdout)
    assert s["accuracy"]["axis_direction_error_deg"] < 2.0
    assert s["accuracy"]["point_error_median_m"] < 0.02


def test_spin_job_unknown_key_is_a_config_error_naming_it(tmp_path):
    job = tmp_path / "job.toml"
    job.write_text('[camera]\nfocal_length_mm = 8.0\nfocal_mm = 3\n[[frames]]\nimage = "a.png"\n[[frames]]\nimage = "b.png"\n')
    with pytest.raises(ConfigError, match="camera.focal_mm"):
        load_spin_job(job)
    res = runner.invoke(app, ["spin", str(job), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "camera.focal_mm" in res.stderr


def test_spin_needs_a_job_or_demo(tmp_path):
    res = runner.invoke(app, ["spin", "--out", str(tmp_path)])
    assert res.exit_code == 2
    assert "either a JOB file or --demo" in res.stderr


def test_spin_missing_frame_names_the_path(tmp_path):
    job = tmp_path / "job.toml"
    job.write_text('[camera]\nfocal_length_mm = 8.0\npixel_pitch_um = 10.0\nimage_size_px = [64, 64]\n'
                   '[[frames]]\nimage = "missing0.png"\n[[frames]]\nimage = "missing1.png"\n')
    res = runner.invoke(app, ["spin", str(job), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "missing0.png" in res.stderr


def test_spin_report_without_stage_files_names_them(tmp_path):
    from monostereo.report.spin import write_spin_report

    with pytest.raises(DataError, match="01_tracks.npz"):
        write_spin_report(tmp_path)


@pytest.mark.slow
def test_spin_job_without_times_or_scale_gives_angles_in_units_of_L(demo):
    """No frame times and no [scale]: the angles model, rate n/a, lengths in units of L;
    scored after scaling by the true L, the median point error stays below 1.5 cm."""
    import re

    out, _ = demo
    text = (out / "spin_job.toml").read_text()
    text = re.sub(r", time_s = [0-9.]+", "", text)
    text = re.sub(r"\[scale\]\ndistance_to_axis_m = [0-9.]+\n", "", text)
    job = out / "relative_job.toml"
    job.write_text(text)
    res = runner.invoke(app, ["spin", str(job), "--out", str(out / "relative"), "--no-report", "--json"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    assert s["spin_rate_deg_s"] is None and not s["scale_known"] and s["L_m"] == 1.0
    assert s["accuracy"]["axis_direction_error_deg"] < 1.0
    assert s["accuracy"]["point_error_median_m"] < 0.015
    assert not (out / "relative" / "05_report.png").exists()
