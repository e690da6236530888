"""Tests of the strip: job checks, layout, the pipeline on a simulated 12-frame strip, ``monostereo adjust``.

The simulated strip is :func:`monostereo.pipeline.strip_sim.simulate_strip` at 256 px: the
default scene's Moon (50 km, 40 deg field of view), 12 frames at 70 % overlap, the true attitude
drifting from the velocity law (0.12 deg at the ends), frame F07's archived attitude 1 deg off.
The truth is the simulator's (its DEM and poses); the block adjustment's own check is its
covariance (attitudes within 2 sigma of the true ones).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from monostereo.cli.main import app
from monostereo.errors import ConfigError
from monostereo.io.strip_job import is_strip_job, load_strip_job, parse_strip_job

RUNNER = CliRunner()


@pytest.fixture(scope="module")
def strip_sim(tmp_path_factory):
    from monostereo.pipeline.strip_sim import simulate_strip

    d = tmp_path_factory.mktemp("strip") / "sim"
    return simulate_strip(d, size=256)


@pytest.fixture(scope="module")
def strip_run(strip_sim, tmp_path_factory):
    out = tmp_path_factory.mktemp("strip_out") / "out"
    res = RUNNER.invoke(app, ["reconstruct", str(strip_sim), "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    return out, json.loads(res.output)


def _job_dict(path: Path) -> dict:
    return tomllib.loads(path.read_text(encoding="utf-8"))


def _write(path: Path, data: dict) -> Path:
    import tomli_w

    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path


# ---------------------------------------------------------------------------------------
# the job: bad input, one message each
# ---------------------------------------------------------------------------------------
BASE = {"camera": {"focal_length_mm": 14.0, "pixel_pitch_um": 40.0, "image_size_px": [256, 256]},
        "planet": {"name": "moon"}, "trajectory": {"ephemeris": "orbit.csv"},
        "attitude": {"law": "velocity"}}


def _frames(times, names=None):
    names = names or [f"F{k + 1:02d}" for k in range(len(times))]
    return [{"name": n, "image": f"{n}.png", "time_s": t} for n, t in zip(names, times)]


def test_strip_job_routing():
    """Two frames without [strip] keep the two-frame job; 3+ frames or a [strip] table go to the strip;
    one frame stays with the two-frame job, whose message names ``frames`` (the catalogue's case)."""
    assert not is_strip_job({"frames": [{}, {}]})
    assert is_strip_job({"frames": [{}, {}, {}]})
    assert not is_strip_job({"frames": [{}]})
    assert is_strip_job({"frames": [{}, {}], "strip": {}})


@pytest.mark.parametrize("frames, message", [
    (_frames([0.0]), "at least 2 frames"),
    (_frames([0.0, 1.0, 2.0], ["A", "B", "A"]), "frame name 'A' is used twice"),
    (_frames([0.0, 2.0, 1.0]), "frame 'F03' .* is not later than frame 'F02'"),
])
def test_bad_strip_jobs_name_the_frame(frames, message):
    with pytest.raises(ConfigError, match=message):
        parse_strip_job(dict(BASE, frames=frames))


def test_follow_law_is_refused_for_a_strip():
    with pytest.raises(ConfigError, match="follow"):
        parse_strip_job(dict(BASE, attitude={"law": "follow"}, frames=_frames([0.0, 1.0, 2.0])))


def test_reconstruct_cli_one_line_for_fewer_than_two_frames(tmp_path):
    job = _write(tmp_path / "job.toml", dict(BASE, frames=_frames([0.0])))
    res = RUNNER.invoke(app, ["reconstruct", str(job), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2
    assert "at least 2 frames" in res.output
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------------------------------
# the simulated strip
# ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_strip_pipeline_blunder_attitudes_fusion(strip_sim, strip_run, tmp_path):
    """The 12-frame strip: F07 (1 deg archived blunder) flagged and corrected by ~1 deg; every adjusted
    attitude within 2 sigma of the simulator's truth; the fused DEM's RMSE at most the best single
    pair's over its cells; every product written; and ``monostereo adjust`` on the exported tie points
    reproduces the adjusted poses (below). The bias: 0.18 NMAD measured at 256 px (+8.3 m; 0.05-0.38
    over seeds 1-5, see docs/strips.md), 0.09 NMAD at 512 px; asserted below the issue's 0.25 here.
    The largest attitude error: 1.42 sigma measured. No seam: the consecutive pairs' neighbours
    differ by less than 0.1 NMAD (0.087 measured) and every neighbouring couple's mean difference is
    within 3 of its standard errors (1.5 measured, the span-2 couples at their noise floor:
    docs/strips.md)."""
    out, s = strip_run
    assert [f["name"] for f in s["flagged"]] == ["F07"]
    fl = s["flagged"][0]
    assert fl["action"] == "corrected" and abs(fl["correction_deg"] - 1.0) < 0.05
    ev = s["evaluation"]
    assert ev["attitude_error_over_sigma_max"] < 2.0
    assert ev["attitude_error_prior_deg"][6] > 0.99 and ev["attitude_error_deg"][6] < 0.1
    assert ev["fused_rmse_on_best_pair_cells_m"] <= ev["best_pair_rmse_m"]
    assert ev["dem_bias_over_nmad"] < 0.25
    # the sigmas are the tie observations' own (variance components): the ties fit to ~0.7 of their
    # 0.3 px (0.695 measured), the simulator's exact priors far better than their sigmas (0.16)
    assert 0.6 < s["sigma0"][0] < 0.8 and 0.0 < s["sigma0_priors"][0] < 0.5
    # every pair's points went through the intersect stage's height-range check: a few false matches
    # beyond [-3000, 3000] m left out (111 measured), no note (the bound holds)
    assert 0 < s["dense_points_outside_height_range"] < 1000 and s["notes"] == []
    assert s["seam_max_abs_mean_over_nmad_by_span"]["1"] < 0.1
    assert s["seam_max_abs_mean_over_se"] < 3.0
    assert s["ray_miss_adjusted_median_m"] < s["ray_miss_prior_median_m"]
    for name in ("dem.tif", "dem_sigma.tif", "dem_count.tif", "ortho.tif", "pair_differences.csv", "poses.csv",
                 "adjusted_job.toml", "adjusted_intersect.toml", "tiepoints.csv", "summary.json",
                 "report/footprints.png", "report/residuals.png", "report/fused_dem.png", "report/pair_difference.png"):
        assert (out / name).is_file(), name
    # consecutive and wider pairs were both matched and fused
    spans = {int(b[1:]) - int(a[1:]) for a, b in s["dense_pairs"]}
    assert spans == {1, 2}
    # one module fixture per xdist worker: the adjust check runs here, on the same run
    _adjust_reproduces_the_pipeline_poses(strip_sim, strip_run, tmp_path)


@pytest.mark.slow
def test_strip_resume_from_reuses_unchanged_stages(strip_sim, strip_run, tmp_path):
    """``--from 6`` on the strip's output folder with a fusion-only change (strip.coregister) reuses
    load, tracks, adjust and dense (same poses, same pair DEMs); with strip.max_pair_span = 1 (the
    dense stage's input) dense is rerun (consecutive pairs only), tracks and adjust still reused."""
    import shutil

    out, s0 = strip_run
    work = tmp_path / "out"
    shutil.copytree(out, work)
    data = _job_dict(strip_sim)
    data.setdefault("strip", {})["coregister"] = "offset"
    job = _write(strip_sim.parent / "job_resume.toml", data)
    res = RUNNER.invoke(app, ["reconstruct", str(job), "--out", str(work), "--from", "6", "--json"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.output)
    assert s["stages_reused"] == ["load", "tracks", "adjust", "dense"]
    assert s["dense_pairs"] == s0["dense_pairs"] and s["flagged"] == s0["flagged"]
    assert (work / "poses.csv").read_text() == (out / "poses.csv").read_text()
    data["strip"]["max_pair_span"] = 1
    job = _write(strip_sim.parent / "job_resume.toml", data)
    res = RUNNER.invoke(app, ["reconstruct", str(job), "--out", str(work), "--from", "6", "--json"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.output)
    assert s["stages_reused"] == ["load", "tracks", "adjust"] and "dense" in s["stages_rerun"]
    assert {int(b[1:]) - int(a[1:]) for a, b in s["dense_pairs"]} == {1}
    res = RUNNER.invoke(app, ["reconstruct", str(job), "--out", str(work), "--from", "9"])
    assert res.exit_code == 2 and "--from 9" in res.output


def _tree(d: Path) -> dict:
    """Every file under ``d`` (relative path -> bytes), the lock file aside."""
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*"))
            if p.is_file() and p.name != ".monostereo.lock"}


@pytest.mark.slow
def test_strip_output_folder_is_an_output_folder(strip_sim, strip_run, tmp_path):
    """The strip's OUT is an :class:`monostereo.io.atomic.OutputFolder`, as the two-frame reconstruct's:
    products.json lists the products (not the stage records, kept in OUT/stages); a folder holding a
    file reconstruct did not write is refused (exit 2, the fix named, nothing written) unless
    --overwrite, which leaves that file alone; a run that fails (F12 overlapping nothing, stage 2) in
    an output folder leaves its products and stage records as they were, and no run folder."""
    import shutil

    out, s0 = strip_run
    prod = json.loads((out / "products.json").read_text())
    assert prod["command"] == "reconstruct" and prod["run_id"] == s0["run_id"]
    assert {"dem.tif", "summary.json", "adjusted_job.toml", "report/fused_dem.png"} <= set(prod["files"])
    assert not any(f.startswith("stages/") for f in prod["files"])
    assert sorted(p.name for p in (out / "stages").iterdir()) == ["01_load", "02_layout", "03_tracks", "04_adjust",
                                                                 "05_dense"]
    assert not [p.name for p in out.iterdir() if p.name.startswith(".monostereo-run-")]
    # a folder with someone else's file: refused, untouched
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine\n")
    res = RUNNER.invoke(app, ["reconstruct", str(strip_sim), "--out", str(other), "--from", "6"])
    assert res.exit_code == 2 and "--overwrite" in res.output and "notes.txt" in res.output
    assert _tree(other) == {"notes.txt": b"mine\n"}
    # a failing run in the strip's own folder: products and records unchanged
    work = tmp_path / "out"
    shutil.copytree(out, work)
    before = _tree(work)
    from monostereo.io.strip_inputs import strip_inputs
    from monostereo.pipeline.strip import priors_of

    data = _job_dict(strip_sim)
    pri = priors_of(strip_inputs(load_strip_job(strip_sim)))
    step = pri.positions[-1] - pri.positions[-2]
    data["frames"][-1]["position_m"] = [float(v) for v in pri.positions[-1] + 100e3 * step / np.linalg.norm(step)]
    bad = _write(strip_sim.parent / "job_far_out.toml", data)
    res = RUNNER.invoke(app, ["reconstruct", str(bad), "--out", str(work)])
    assert res.exit_code == 2 and "'F12' overlaps no other frame" in res.output
    assert _tree(work) == before
    # --overwrite with a foreign file in the strip's folder: the file stays, the products are replaced
    (work / "notes.txt").write_text("mine\n")
    res = RUNNER.invoke(app, ["reconstruct", str(strip_sim), "--out", str(work), "--from", "6", "--json"])
    assert res.exit_code == 2 and "notes.txt" in res.output
    res = RUNNER.invoke(app, ["reconstruct", str(strip_sim), "--out", str(work), "--from", "6", "--json", "--overwrite"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.output)
    assert s["stages_reused"] == ["load", "tracks", "adjust", "dense"]
    assert (work / "notes.txt").read_text() == "mine\n"
    prod = json.loads((work / "products.json").read_text())
    assert prod["run_id"] == s["run_id"] != s0["run_id"] and "notes.txt" not in prod["files"]
    assert (work / "dem.tif").read_bytes() == (out / "dem.tif").read_bytes()  # same records, same fusion
    assert (work / "stages" / "05_dense" / "meta.json").read_bytes() == (out / "stages" / "05_dense" / "meta.json").read_bytes()


def _adjust_reproduces_the_pipeline_poses(strip_sim, strip_run, tmp_path):
    """``monostereo adjust`` on the pipeline's exported tie points (tiepoints.csv) and the same job gives
    the pipeline's adjusted poses to 1e-6 of their sigma."""
    out, s = strip_run
    res = RUNNER.invoke(app, ["adjust", str(strip_sim), "--observations", str(out / "tiepoints.csv"),
                              "--out", str(tmp_path / "adj"), "--json"])
    assert res.exit_code == 0, res.output
    import csv

    def rows(p):
        with open(p, newline="") as f:
            return list(csv.DictReader(f))

    a, b = rows(out / "poses.csv"), rows(tmp_path / "adj" / "poses.csv")
    assert [r["frame"] for r in a] == [r["frame"] for r in b]
    for ra, rb in zip(a, b):
        for ax in "xyz":
            d = abs(float(ra[f"{ax}_m"]) - float(rb[f"{ax}_m"]))
            assert d <= 1e-6 * float(ra[f"sigma_{ax}_m"]), (ra["frame"], ax, d)
    from monostereo.geometry.rotation import rotation_from_opk
    from monostereo.refine.block import attitude_errors

    def rot(r):
        return rotation_from_opk(*np.radians([float(r["omega_deg"]), float(r["phi_deg"]), float(r["kappa_deg"])]))

    for ra, rb in zip(a, b):
        e = attitude_errors(rot(rb)[None], rot(ra)[None])[0]
        sig = np.radians([float(ra[f"sigma_r{c}_deg"]) for c in "xyz"])
        assert np.all(np.abs(e) <= 1e-6 * sig), (ra["frame"], e, sig)
    summary = json.loads(res.output)
    assert [f["name"] for f in summary["flagged"]] == ["F07"]
    # the adjusted job is accepted by intersect (its frames) and by adjust again
    job2 = load_strip_job(tmp_path / "adj" / "adjusted_job.toml")
    assert job2.frames[6].opk_deg is not None
    # its image paths (relative to the folder it is read from, not to the run folder it was written in)
    assert all(job2.resolve(fr.image).is_file() for fr in job2.frames)
    assert all(load_strip_job(out / "adjusted_job.toml").resolve(fr.image).is_file() for fr in job2.frames)
    res = RUNNER.invoke(app, ["intersect", str(tmp_path / "adj" / "adjusted_intersect.toml"), "--observations",
                              str(out / "tiepoints.csv"), "--out", str(tmp_path / "pts.csv")])
    assert res.exit_code == 0, res.output


@pytest.mark.slow
def test_unrescuable_blunder_one_message_nothing_written(strip_sim, tmp_path):
    """A blunder frame that the settings do not let the adjustment rescue: exit 2, one line naming F07 and
    the fix, no output folder."""
    data = _job_dict(strip_sim)
    data["strip"]["min_frame_points"] = 100000
    job = _write(strip_sim.parent / "job_unrescued.toml", data)
    res = RUNNER.invoke(app, ["reconstruct", str(job), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2
    assert "F07" in res.output and "remove the frame" in res.output
    assert not (tmp_path / "out").exists()


def test_frame_that_overlaps_nothing(strip_sim, tmp_path):
    """A frame whose (own) position puts it 100 km further down the orbit overlaps nothing: one message
    naming it."""
    from monostereo.io.strip_inputs import strip_inputs
    from monostereo.pipeline.strip import priors_of

    data = _job_dict(strip_sim)
    pri = priors_of(strip_inputs(load_strip_job(strip_sim)))
    step = pri.positions[-1] - pri.positions[-2]
    data["frames"][-1]["position_m"] = [float(v) for v in pri.positions[-1] + 100e3 * step / np.linalg.norm(step)]
    job = _write(strip_sim.parent / "job_far.toml", data)
    res = RUNNER.invoke(app, ["reconstruct", str(job), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2
    assert "'F12' overlaps no other frame" in res.output
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_gap_gives_two_substrips_processed_both(strip_sim, tmp_path):
    """Frames F05, F06 left out: F04 and F07 do not overlap (30 % + 30 % + 30 % apart), so the strip is two
    sub-strips; the summary says so and the DEM covers both."""
    data = _job_dict(strip_sim)
    data["frames"] = [f for f in data["frames"] if f["name"] not in ("F05", "F06")]
    data["truth"]["poses"] = [p for p in data["truth"]["poses"] if p["name"] not in ("F05", "F06")]
    job = _write(strip_sim.parent / "job_gap.toml", data)
    res = RUNNER.invoke(app, ["reconstruct", str(job), "--out", str(tmp_path / "out"), "--json"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.output)
    assert s["substrips"] == [["F01", "F02", "F03", "F04"], ["F07", "F08", "F09", "F10", "F11", "F12"]]
    assert any("sub-strips" in n for n in s["notes"])
    assert [f["name"] for f in s["flagged"]] == ["F07"]


# ---------------------------------------------------------------------------------------
# monostereo adjust on a synthetic network with outliers
# ---------------------------------------------------------------------------------------
def test_adjust_cli_network_with_outliers(tmp_path):
    """The synthetic 12-frame network of tests/test_refine_block.py (projected tracks, 0.3 px noise,
    40 outlier observations of 5-20 px, F07 1 deg off) as a CSV and a job with per-frame a-priori
    poses: ``adjust`` flags F07, rejects the outliers, and writes every file."""
    from monostereo.geometry.rotation import opk_from_rotation
    from test_refine_block import ATT_SIGMA, PITCH, POS_SIGMA, strip

    truth, pts, obs, priors, start, bad = strip(outliers=40)
    names = [f"F{k + 1:02d}" for k in range(12)]
    lines = ["point_id,frame,x_mm,y_mm,sigma_px"]
    for m in range(len(obs)):
        lines.append(f"P{obs.point[m]},{names[obs.frame[m]]},{float(obs.xy[m, 0]) * 1e3!r},{float(obs.xy[m, 1]) * 1e3!r},0.3")
    (tmp_path / "obs.csv").write_text("\n".join(lines) + "\n")
    frames = [{"name": n, "time_s": float(t), "position_m": [float(v) for v in priors.positions[k]],
               "opk_deg": [float(v) for v in np.degrees(opk_from_rotation(priors.rotations[k]))],
               "position_sigma_m": POS_SIGMA, "attitude_sigma_deg": math.degrees(ATT_SIGMA)}
              for k, (n, t) in enumerate(zip(names, priors.times))]
    job = _write(tmp_path / "net.toml", {"camera": {"focal_length_mm": 14.0, "pixel_pitch_um": PITCH * 1e6,
                                                    "image_size_px": [256, 256]}, "planet": {"name": "moon"},
                                         "strip": {"drift_degree": 2}, "frames": frames})
    res = RUNNER.invoke(app, ["adjust", str(job), "--observations", str(tmp_path / "obs.csv"), "--out",
                              str(tmp_path / "adj"), "--json"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.output)
    assert [f["name"] for f in s["flagged"]] == ["F07"]
    outl = (tmp_path / "adj" / "outliers.csv").read_text().splitlines()[1:]
    assert len(outl) == s["outliers"]
    bad_keys = {(f"P{obs.point[m]}", names[obs.frame[m]]) for m in bad}
    found = {tuple(r.split(",")[:2]) for r in outl}
    assert len(found & bad_keys) >= 38
    # every other rejection is the partner of a planted outlier on a point seen twice (two rays cannot
    # tell which one is wrong)
    bad_points = {f"P{obs.point[m]}" for m in bad}
    assert all(pid in bad_points for pid, _ in found - bad_keys)
    for f in ("poses.csv", "points.csv", "residuals.csv", "frames.csv", "adjusted_job.toml", "adjusted_intersect.toml"):
        assert (tmp_path / "adj" / f).is_file()
    pts_csv = (tmp_path / "adj" / "points.csv").read_text().splitlines()
    assert pts_csv[0].startswith("point_id,X_m,Y_m,Z_m,sigma_X_m")
    # OUT is an OutputFolder (products.json): a rerun into it replaces its own products; a folder with
    # another file is refused (named, untouched) unless --overwrite
    assert json.loads((tmp_path / "adj" / "products.json").read_text())["command"] == "adjust"
    args = ["adjust", str(job), "--observations", str(tmp_path / "obs.csv"), "--out", str(tmp_path / "adj")]
    assert RUNNER.invoke(app, args).exit_code == 0
    (tmp_path / "adj" / "mine.txt").write_text("x")
    res = RUNNER.invoke(app, args)
    assert res.exit_code == 2 and "mine.txt" in res.output and "--overwrite" in res.output
    assert RUNNER.invoke(app, args + ["--overwrite"]).exit_code == 0
    assert (tmp_path / "adj" / "mine.txt").read_text() == "x" and (tmp_path / "adj" / "poses.csv").is_file()


def test_adjust_cli_bad_observations(tmp_path):
    """A frame of the job with no observation: one line naming it."""
    frames = [{"name": n, "time_s": float(k), "position_m": [0.0, 1e4 * k, 1.8e6], "opk_deg": [0.0, 0.0, 0.0]}
              for k, n in enumerate(["A", "B", "C"])]
    job = _write(tmp_path / "j.toml", {"camera": {"focal_length_mm": 14.0, "pixel_pitch_um": 40.0,
                                                  "image_size_px": [256, 256]}, "planet": {"name": "moon"},
                                       "frames": frames})
    (tmp_path / "o.csv").write_text("point_id,frame,col,row\n1,A,10,10\n1,B,20,10\n")
    res = RUNNER.invoke(app, ["adjust", str(job), "--observations", str(tmp_path / "o.csv"), "--out",
                              str(tmp_path / "adj")])
    assert res.exit_code == 2
    assert "frame 'C' has no observation" in res.output
    assert not (tmp_path / "adj").exists()


def test_pair_work_item_is_picklable_and_pure(strip_sim):
    """A pair's dense matching is an independent work item: its input survives pickling (what a process
    pool or dask sends) and gives the same DEM as the original."""
    import pickle

    from monostereo.geometry.pose import Pose
    from monostereo.io.strip_inputs import read_strip_images, strip_inputs
    from monostereo.pipeline.strip import pair_dem, priors_of
    from monostereo.products.pair_dem import PairWork

    inputs = strip_inputs(load_strip_job(strip_sim))
    cam = inputs.camera
    pri = priors_of(inputs)
    imgs = read_strip_images(inputs)
    pf = inputs.product_frame
    p0, p1 = (Pose(pri.positions[k], pri.rotations[k]) for k in (0, 1))
    d = float(np.dot(pf.origin - p0.position, p0.optical_axis))
    work = PairWork(0, 1, imgs[0], imgs[1], cam, p0, p1, (d - 6000.0, d + 6000.0), pf.R_object_from_local,
                    pf.origin, (-80e3, 20e3, 1000.0, 40, 60), 0.15, 5, 0.1, (-3000.0, 3000.0), pf.sphere_radius)
    a = pair_dem(work)
    b = pair_dem(pickle.loads(pickle.dumps(work)))
    assert a.error is None and a.n_points > 1000
    assert np.array_equal(a.z, b.z, equal_nan=True) and np.array_equal(a.sigma, b.sigma, equal_nan=True)
    pickle.loads(pickle.dumps(a))


def test_pair_work_item_flags_heights_as_the_intersect_stage(strip_sim):
    """The pair's points go through the two-frame intersect stage's own height-range check
    (``ProductFrame.outside_heights`` then ``height_range_note``): a bound the terrain keeps flags
    the few false matches beyond it and leaves them out; a bound the terrain crosses (here
    everything above 0 m of a scene that reaches ~+1.5 km) flags nothing, keeps every point and
    the pair's note names options.height_range_m and the fix. Cell sigmas come from
    ``dense_point_precision`` with the match confidence: never below the flat-ground sigma's."""
    import dataclasses

    from monostereo.geometry.pose import Pose
    from monostereo.io.strip_inputs import read_strip_images, strip_inputs
    from monostereo.pipeline.strip import pair_dem, priors_of
    from monostereo.products.pair_dem import PairWork

    inputs = strip_inputs(load_strip_job(strip_sim))
    cam, pf = inputs.camera, inputs.product_frame
    pri = priors_of(inputs)
    imgs = read_strip_images(inputs)
    p0, p1 = (Pose(pri.positions[k], pri.rotations[k]) for k in (2, 3))
    d = float(np.dot(pf.origin - p0.position, p0.optical_axis))
    base = PairWork(2, 3, imgs[2], imgs[3], cam, p0, p1, (d - 6000.0, d + 6000.0), pf.R_object_from_local,
                    pf.origin, (-60e3, 30e3, 1000.0, 60, 60), 0.09, 5, 0.1, None, pf.sphere_radius)
    free = pair_dem(base)
    kept = pair_dem(dataclasses.replace(base, height_range_m=(-3000.0, 3000.0)))
    cut = pair_dem(dataclasses.replace(base, height_range_m=(-3000.0, 0.0)))
    assert free.error is None and free.n_outside_height_range == 0 and free.notes == ()
    # the job's bound holds: at most 1 % flagged (false matches), no note
    assert kept.notes == () and kept.n_points + kept.n_outside_height_range == free.n_points
    assert kept.n_outside_height_range <= 0.01 * free.n_points
    # a bound the terrain crosses: kept, and said so
    assert cut.n_outside_height_range == 0 and cut.n_points == free.n_points
    assert len(cut.notes) == 1 and "options.height_range_m" in cut.notes[0] and "widen" in cut.notes[0]
    assert np.array_equal(cut.z, free.z, equal_nan=True)
    # the confidence only grows a match's sigma: 0.09 px on a 50 km, B/H ~0.2 pair is > 20 m of height
    ok = np.isfinite(free.sigma)
    assert ok.sum() > 500 and np.nanmin(free.sigma) > 0.0


# ---------------------------------------------------------------------------------------
# frames from a glob
# ---------------------------------------------------------------------------------------
def test_frames_from_a_glob_with_a_times_csv(strip_sim):
    """``frames = "frame_*.png"`` with ``frame_times`` (a CSV name,time_s written in reverse order) lists
    the simulated strip's 12 frames by file stem, in time order, with the times of the job."""
    data = _job_dict(strip_sim)
    times = {Path(f["image"]).stem: f["time_s"] for f in data["frames"]}
    rows = ["name,time_s"] + [f"{n},{t!r}" for n, t in sorted(times.items(), reverse=True)]
    (strip_sim.parent / "times.csv").write_text("\n".join(rows) + "\n")
    g = {k: v for k, v in data.items() if k != "truth"}
    g["frames"], g["frame_times"] = "frame_*.png", "times.csv"
    job = load_strip_job(_write(strip_sim.parent / "job_glob.toml", g))
    assert [f.name for f in job.frames] == sorted(times)
    assert [f.time_s for f in job.frames] == [times[n] for n in sorted(times)]
    assert [p.name for p in job.image_paths] == [Path(f["image"]).name for f in data["frames"]]


def test_frames_from_a_glob_times_from_the_label_or_one_message(tmp_path):
    """Frame times from a GeoTIFF's TIME_S tag (written by rasterio: GDAL metadata); a file without a tag
    and without frame_times is named, with the fix; a glob that matches nothing is named."""
    import warnings

    import rasterio
    from rasterio.errors import NotGeoreferencedWarning

    geo = dict(driver="GTiff", width=8, height=8, count=1, dtype="uint8")

    def write(name, t=None):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)  # a plain frame, no map
            with rasterio.open(tmp_path / name, "w", **geo) as ds:
                ds.write(np.zeros((1, 8, 8), np.uint8))
                if t is not None:
                    ds.update_tags(TIME_S=repr(t))

    for k, t in enumerate((12.5, 2.5, 7.5)):
        write(f"img_{k}.tif", t)
    job = parse_strip_job({**BASE, "frames": "img_*.tif"}, base_dir=tmp_path)
    assert [(f.name, f.time_s) for f in job.frames] == [("img_1", 2.5), ("img_2", 7.5), ("img_0", 12.5)]
    write("img_3.tif")
    with pytest.raises(ConfigError, match=r"frame 'img_3' \(img_3.tif\) has no time: give frame_times"):
        parse_strip_job({**BASE, "frames": "img_*.tif"}, base_dir=tmp_path)
    with pytest.raises(ConfigError, match="matches no file"):
        parse_strip_job({**BASE, "frames": "none_*.tif"}, base_dir=tmp_path)
    with pytest.raises(ConfigError, match="frame_times goes with frames"):
        parse_strip_job({**BASE, "frames": _frames([0.0, 1.0, 2.0]), "frame_times": "t.csv"}, base_dir=tmp_path)


def test_strip_of_cubes_from_the_cubes_spice_tables():
    """Frames with ``cube`` and the whole SML frames as ``image``, ``trajectory.from_frames`` and
    ``attitude.law = "source"``: four frames AS15-M-0297 .. 0300, their times the cubes' ET (25.2 s
    apart, the shared data's README), positions and attitudes from the cubes' SPICE tables (ISIS3,
    read by io.isis), the camera the cubes' on the 1012 px grid (76.054 mm, 5 um x 22900 / 1012).
    A glob over the crops themselves (``*.cub``: four windows of the scan, four principal points) is
    refused in one message: a strip takes one camera."""
    from monostereo.geometry.rotation import rotation_from_opk
    from monostereo.io.isis import AlphaCube, read_isis_cube

    root = Path(__file__).resolve().parents[1] / "data" / "apollo15"
    src = {"trajectory": {"from_frames": True, "position_sigma_m": 10.0}, "attitude": {"law": "source", "sigma_deg": 0.1},
           "planet": {"name": "moon"}}
    frames = [{"name": f"AS15-M-{n:04d}", "image": f"AS15-M-{n:04d}_SML.png", "cube": f"AS15-M-{n:04d}_crop.cub"}
              for n in range(297, 301)]
    job = parse_strip_job({**src, "frames": frames}, base_dir=root)
    assert [f.name for f in job.frames] == [f"AS15-M-{n:04d}" for n in range(297, 301)]
    assert np.diff([f.time_s for f in job.frames]) == pytest.approx([25.2] * 3, abs=0.1)
    assert job.camera.focal_length_mm == pytest.approx(76.054, abs=1e-6)
    assert job.camera.pixel_pitch_um[0] == pytest.approx(5.0 * 22900 / 1012, rel=1e-9)
    c = read_isis_cube(root / "AS15-M-0299_crop.cub")
    whole = c.for_grid(AlphaCube.reduced(22900, 22900, 1012, 1012))
    assert np.allclose(job.frames[2].position_m, c.pose.position, atol=1e-6, rtol=0)
    R = rotation_from_opk(*np.radians(job.frames[2].opk_deg))
    assert np.allclose(R, whole.pose.rotation, atol=1e-12)
    assert job.frames[2].position_sigma_m == 10.0 and job.frames[2].attitude_sigma_deg == 0.1
    with pytest.raises(ConfigError, match="camera differs from frame 1's"):
        parse_strip_job({**src, "frames": "*.cub"}, base_dir=root)
    with pytest.raises(ConfigError, match="remove \\[camera\\]"):
        parse_strip_job({**src, "frames": frames, "camera": {"focal_length_mm": 76.0}}, base_dir=root)
