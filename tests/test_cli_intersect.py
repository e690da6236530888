"""CLI: ``monostereo intersect`` (typer CliRunner, real job files and CSVs).

References: the OUT.csv contract of docs/intersection.md; docs/developing.md (one-line
errors naming the bad value, exit code 2); the geometry of paper §2.1 (H = 400 km,
B = 10 km, alpha = 1 deg, f = 0.1 m) for the numbers.
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from monostereo import ConfigError, project
from monostereo.cli.intersect import OUT_COLUMNS
from monostereo.cli.main import app
from monostereo.io.jobfile import camera_from_config, load_intersect_job, pose_from_config
from monostereo.io.observations import read_observations, write_observations
from monostereo.units import MILLIMETRE

runner = CliRunner()

JOB = """\
[camera]
focal_length_mm = 100.0
pixel_pitch_um = 10.0
image_size_px = [2001, 2001]

[[frames]]
name = "f1"
position_m = [0.0, 0.0, 0.0]
opk_deg = [0.0, 0.0, 0.0]

[[frames]]
name = "f2"
position_m = [10000.0, 0.0, 0.0]
opk_deg = [0.0, 1.0, 0.0]
"""

POINTS = np.array([[20e3, 0.0, -400e3], [5e3, 3e3, -401e3], [0.0, -4e3, -399.5e3]])


@pytest.fixture
def job_and_obs(tmp_path):
    job = tmp_path / "job.toml"
    job.write_text(JOB)
    cfg = load_intersect_job(job)
    cam = camera_from_config(cfg.camera)
    poses = [pose_from_config(f) for f in cfg.frames]
    xy = project(POINTS, poses, cam)
    xy[1, 2] = np.nan  # T3 seen in f1 only
    obs = write_observations(tmp_path / "obs.csv", xy, ["T1", "T2", "T3"], cfg.frame_names)
    return job, obs, cam, xy


def read_out(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def test_intersect_writes_the_documented_columns(job_and_obs, tmp_path):
    """job + CSV -> OUT.csv with exactly the documented columns; exact points; T3 flagged 8."""
    job, obs, _, _ = job_and_obs
    out = tmp_path / "out.csv"
    res = runner.invoke(app, ["intersect", str(job), "--observations", str(obs), "--out", str(out)])
    assert res.exit_code == 0, res.output
    header, rows = read_out(out)
    assert tuple(header) == OUT_COLUMNS
    assert [r[0] for r in rows] == ["T1", "T2", "T3"]
    xyz = np.array([[float(v) for v in r[1:4]] for r in rows])
    assert np.abs(xyz[:2] - POINTS[:2]).max() < 1 * MILLIMETRE
    assert all(r[4:7] == ["", "", ""] for r in rows)  # no sigma -> empty sigma columns
    assert [int(r[9]) for r in rows] == [0, 0, 8]
    assert rows[2][1:4] == ["nan", "nan", "nan"]
    assert float(rows[0][8]) == pytest.approx(math.degrees(math.atan2(10e3 - 0, 400e3)) + 0.0, abs=0.2)


def test_intersect_json_summary_sigma_and_paper_model(job_and_obs, tmp_path):
    """--json summary keys; --sigma-px fills the sigma columns; --model paper is ~236 m off
    for the paper §2.1 point T1 (20 km off nadir)."""
    job, obs, _, _ = job_and_obs
    out = tmp_path / "o.csv"
    res = runner.invoke(app, ["intersect", str(job), "--observations", str(obs), "--out", str(out), "--sigma-px", "0.5", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["points"] == 3 and summary["flagged"] == 1 and summary["flags"]["too_few_rays"] == 1
    assert summary["out"] == str(out)
    assert summary["median_angle_deg"] == pytest.approx(1.43, abs=0.01)
    _, rows = read_out(out)
    sz = float(rows[0][6])
    assert 1000 < sz < 1300  # 5 um at 400 km, B/H = 1/40: ~1.13 km
    res = runner.invoke(app, ["intersect", str(job), "--observations", str(obs), "--out", str(out), "--model", "paper"])
    assert res.exit_code == 0, res.output
    _, rows = read_out(out)
    err = np.array([float(v) for v in rows[0][1:4]]) - POINTS[0]
    assert np.linalg.norm(err) == pytest.approx(236.0, abs=0.1)


def test_intersect_reads_pixel_observations(job_and_obs, tmp_path):
    """The col,row layout gives the same points as the x_mm,y_mm layout."""
    job, _, cam, xy = job_and_obs
    cfg = load_intersect_job(job)
    obs_px = write_observations(tmp_path / "px.csv", xy, ["T1", "T2", "T3"], cfg.frame_names, camera=cam, units="px")
    assert obs_px.read_text().splitlines()[0] == "point_id,frame,col,row"
    back, ids, frames = read_observations(obs_px, cam, frames=cfg.frame_names)
    assert np.allclose(back, xy, atol=1e-12, equal_nan=True)
    out = tmp_path / "out.csv"
    res = runner.invoke(app, ["intersect", str(job), "--observations", str(obs_px), "--out", str(out)])
    assert res.exit_code == 0, res.output
    _, rows = read_out(out)
    assert abs(float(rows[1][3]) - POINTS[1, 2]) < 1 * MILLIMETRE


def test_bad_job_key_exits_2_with_one_line_naming_it(job_and_obs, tmp_path):
    """An unknown key (a typo) -> exit 2, one line on stderr naming the key; no OUT.csv."""
    job, obs, _, _ = job_and_obs
    job.write_text(JOB.replace("focal_length_mm", "focal_mm"))
    out = tmp_path / "out.csv"
    res = runner.invoke(app, ["intersect", str(job), "--observations", str(obs), "--out", str(out)])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "camera.focal_mm" in lines[0] and "camera.focal_length_mm" in lines[0]
    assert not out.exists()


@pytest.mark.parametrize(
    "csv_text, words",
    [
        ("point_id,frame,x_mm,y_mm\nA,f1,1,2\nA,f9,1,2\n", ["'f9'", "f1", "f2"]),
        ("point_id,frame,x\nA,f1,1\n", ["missing column", "x_mm", "y_mm"]),
        ("point_id,frame,x_mm,y_mm\nA,f1,one,2\n", ["line 2", "one"]),
        ("point_id,frame,x_mm,y_mm\nA,f1,1,2\nA,f1,1,3\n", ["'A'", "more than once"]),
    ],
)
def test_bad_observations_exit_2_naming_the_problem(job_and_obs, tmp_path, csv_text, words):
    job, _, _, _ = job_and_obs
    obs = tmp_path / "bad.csv"
    obs.write_text(csv_text)
    res = runner.invoke(app, ["intersect", str(job), "--observations", str(obs), "--out", str(tmp_path / "o.csv")])
    assert res.exit_code == 2
    assert len(res.stderr.strip().splitlines()) == 1
    for w in words:
        assert w in res.stderr


def test_job_validation_names_every_problem(tmp_path):
    """Missing keys, bad values and duplicate frame names are ConfigErrors naming them."""
    bad = JOB.replace('position_m = [10000.0, 0.0, 0.0]\n', "").replace("focal_length_mm = 100.0", "focal_length_mm = -5")
    p = tmp_path / "j.toml"
    p.write_text(bad)
    with pytest.raises(ConfigError) as exc:
        load_intersect_job(p)
    msg = str(exc.value)
    assert "frames[1].position_m" in msg and "camera.focal_length_mm" in msg
    p.write_text(JOB.replace('name = "f2"', 'name = "f1"'))
    with pytest.raises(ConfigError, match="f1"):
        load_intersect_job(p)
    p.write_text("[camera\n")
    with pytest.raises(ConfigError, match="TOML"):
        load_intersect_job(p)
    with pytest.raises(ConfigError, match="not found"):
        load_intersect_job(tmp_path / "nope.toml")


def test_pixel_observations_without_pixel_grid_is_a_config_error(tmp_path):
    job = tmp_path / "job.toml"
    job.write_text(JOB.replace("pixel_pitch_um = 10.0\n", ""))
    obs = tmp_path / "px.csv"
    obs.write_text("point_id,frame,col,row\nA,f1,1000,1000\nA,f2,1000,1000\n")
    res = runner.invoke(app, ["intersect", str(job), "--observations", str(obs), "--out", str(tmp_path / "o.csv")])
    assert res.exit_code == 2
    assert "pixel_pitch_um" in res.stderr


def test_round_trip_photo_layout_is_exact(tmp_path):
    """write_observations -> read_observations keeps NaN gaps and values to 1e-15 m."""
    from monostereo import Camera

    rng = np.random.default_rng(0)
    xy = rng.normal(0, 0.01, (3, 7, 2))
    xy[1, 3] = np.nan
    xy[2, 0] = np.nan
    path = write_observations(tmp_path / "o.csv", xy, list(range(7)), ["a", "b", "c"])
    back, ids, frames = read_observations(path, Camera(0.1), frames=["a", "b", "c"])
    assert ids == [str(i) for i in range(7)] and frames == ["a", "b", "c"]
    assert np.allclose(back, xy, atol=1e-15, equal_nan=True)
