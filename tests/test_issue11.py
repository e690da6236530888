"""The ten reproductions of issue 11, each fixed (one test or more per item).

Inputs: a real 64 px simulation of the default scene and the job job-from-manifest writes,
driven through the CLI in-process (typer's CliRunner with the real root group). Each test
says which line of the issue it reproduces.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tomllib

import numpy as np
import pytest
import tomli_w
from typer.testing import CliRunner

from monostereo.cli.main import app

runner = CliRunner()


def ok(args):
    r = runner.invoke(app, [str(a) for a in args])
    assert r.exit_code == 0, (r.exit_code, r.output[-2000:], repr(r.exception))
    return r


def refused(args, *needles):
    r = runner.invoke(app, [str(a) for a in args])
    assert r.exit_code == 2, (r.exit_code, r.output[-2000:], repr(r.exception))
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    assert "Traceback" not in r.output
    return lines[0]


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    root = tmp_path_factory.mktemp("issue11")
    ok(["simulate", "--default", "--size", "64", "--quiet", "--out", root / "sim"])
    ok(["job-from-manifest", root / "sim", "--out", root / "job.toml"])
    return root


def _job(sim, name, edit):
    data = tomllib.loads((sim / "job.toml").read_text())
    edit(data)
    p = sim / name
    p.write_text(tomli_w.dumps(data))
    return p


# 1 ---------------------------------------------------------------------------------------
def test_1_simulate_keeps_the_users_files(sim, tmp_path):
    """`job-from-manifest sim --out sim/job.toml && echo mine > sim/notes.txt && simulate --out sim
    --seed 2` deleted both (exit 0): now refused; with --overwrite only simulate's own files change."""
    out = tmp_path / "sim"
    ok(["simulate", "--default", "--size", "64", "--quiet", "--out", out])
    ok(["job-from-manifest", out, "--out", out / "job.toml"])
    (out / "notes.txt").write_text("mine\n")
    (out / "sub").mkdir()
    (out / "sub" / "keep.txt").write_text("keep\n")
    job = (out / "job.toml").read_bytes()
    refused(["simulate", "--default", "--size", "64", "--quiet", "--out", out, "--seed", "2"], "job.toml", "--overwrite")
    assert json.loads((out / "manifest.json").read_text())["seed"] == 1
    ok(["simulate", "--default", "--size", "64", "--quiet", "--out", out, "--seed", "2", "--overwrite"])
    assert json.loads((out / "manifest.json").read_text())["seed"] == 2
    assert (out / "job.toml").read_bytes() == job and (out / "notes.txt").read_text() == "mine\n"
    assert (out / "sub" / "keep.txt").read_text() == "keep\n"


# 2 ---------------------------------------------------------------------------------------
def test_2_job_from_manifest_validates_before_writing(sim, tmp_path):
    """`job-from-manifest sim --out j.toml --d-sigma-m -1` replaced a valid job with an invalid one."""
    j = tmp_path / "j.toml"
    ok(["job-from-manifest", sim / "sim", "--out", j])
    before = j.read_bytes()
    refused(["job-from-manifest", sim / "sim", "--out", j, "--d-sigma-m", "-1"], "--d-sigma-m")
    assert j.read_bytes() == before
    ok(["job-from-manifest", sim / "sim", "--out", j, "--method", "parabola"])  # its own, unedited: replaced
    j.write_text(j.read_text() + "# my edit\n")
    refused(["job-from-manifest", sim / "sim", "--out", j], "j.toml", "--overwrite")


# 3 ---------------------------------------------------------------------------------------
def test_3_out_is_locked_and_products_json_lists_every_file(sim, tmp_path):
    """No lock on --out; mixed sets unmarked: a second run is refused naming the first, and
    products.json gives the sha256 of every file with the run id."""
    from monostereo.io.atomic import OutputFolder, read_products

    out = tmp_path / "rec"
    with OutputFolder(out, command="reconstruct"):
        refused(["reconstruct", sim / "job.toml", "--out", out], "in use by monostereo reconstruct", f"pid {os.getpid()}")
    rec = read_products(sim / "sim")
    assert rec["command"] == "simulate" and rec["run_id"]
    for rel, info in rec["files"].items():
        assert hashlib.sha256((sim / "sim" / rel).read_bytes()).hexdigest() == info["sha256"]
    # every entry is a product but products.json and the stage records (internal, as reconstruct's)
    assert set(rec["files"]) == {p.name for p in (sim / "sim").iterdir()} - {"products.json", "stages"}


# 4 ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_4_a_resume_reruns_every_stage_whose_inputs_changed(sim, tmp_path):
    """A resume reused stale stages after the trajectory changed; an edited meta.json was used."""
    out = tmp_path / "rec"
    r = ok(["reconstruct", sim / "job.toml", "--out", out, "--json"])
    assert json.loads(r.stdout)["stages_rerun"][0] == "load"

    def resumed(job, start):
        r = runner.invoke(app, ["reconstruct", str(job), "--out", str(out), "--from", str(start), "--json"])
        assert r.exit_code == 0, r.output
        s = json.loads(r.stdout)
        return s["stages_reused"], s["stages_rerun"]

    spacing = _job(sim, "spacing.toml", lambda d: d["options"].update(dem_spacing_m=2000.0))
    assert resumed(spacing, 8) == (["load", "tilt", "tiepoints", "refine", "dense", "intersect"], ["products", "report"])
    assert resumed(spacing, 8)[1] == ["report"]  # unchanged now: only what was asked
    sigma = _job(sim, "sigma.toml", lambda d: (d["options"].update(dem_spacing_m=2000.0),
                                               d["trajectory"].update(d_sigma_m=0.5)))
    assert resumed(sigma, 8)[1][0] == "tilt"  # the trajectory changed: stage 2 onwards
    meta = out / "stages" / "03_tiepoints" / "meta.json"
    meta.write_text(meta.read_text().replace('"depth_range_m": [', '"depth_range_m": [1.0, '))
    refused(["reconstruct", sigma, "--out", out, "--from", "8"], "stage 3", "SHA-256")


# 5 ---------------------------------------------------------------------------------------
def test_5_os_errors_are_one_line_and_come_before_any_work(sim, tmp_path):
    """An unwritable --out, --out naming a file, `simulate --out .` were tracebacks; reconstruct
    computed six stages before it failed."""
    f = tmp_path / "file.txt"
    f.write_text("x")
    refused(["simulate", "--default", "--size", "64", "--out", f], "file.txt")
    refused(["reconstruct", sim / "job.toml", "--out", f / "sub"], "file.txt")
    refused(["reconstruct", sim / "job.toml", "--out", f], "file.txt")
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        refused(["simulate", "--default", "--size", "64", "--out", "."], "'.'")
    finally:
        os.chdir(cwd)
    r = runner.invoke(app, ["reconstruct", str(sim / "job.toml"), "--out", str(f)])
    assert "[1/8]" not in r.output  # refused before stage 1
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o555)
        refused(["simulate", "--default", "--size", "64", "--out", ro / "x"], "ro")


# 6 ---------------------------------------------------------------------------------------
def test_6_unchecked_values_are_refused(sim, tmp_path):
    """--seed -1 (simulate, demo, spin, accuracy, a scene's seed), a truncated or incomplete
    manifest.json crashed."""
    refused(["simulate", "--default", "--out", tmp_path / "s", "--seed", "-1"], "--seed")
    refused(["demo", "--out", tmp_path / "d", "--seed", "-1"], "--seed")
    refused(["spin", "--demo", "--out", tmp_path / "p", "--seed", "-1"], "--seed")
    refused(["accuracy", "--trials", "0", "--seed", "-1"], "--seed")
    scene = tmp_path / "scene.toml"
    scene.write_text((sim / "sim" / "scene.toml").read_text().replace("seed = 1", "seed = -1"))
    refused(["simulate", scene, "--out", tmp_path / "s"], "seed")
    for name, text in (("truncated", (sim / "sim" / "manifest.json").read_text()[:500]), ("incomplete", "{}")):
        d = tmp_path / name
        shutil.copytree(sim / "sim", d)
        (d / "manifest.json").write_text(text)
        refused(["job-from-manifest", d, "--out", tmp_path / f"{name}.toml"], "manifest")
    assert not list(tmp_path.glob("*.toml"))[1:]  # only scene.toml: no job written


@pytest.mark.slow
def test_6_spin_frames_without_rotation_are_refused(sim, tmp_path):
    """Spin frames with no rotation: cv2.error from spin/motion.py:pair_motions."""
    job = tmp_path / "spin.toml"
    frame = (sim / "sim" / "frame_01.png").as_posix()
    job.write_text(f'[camera]\nfocal_length_mm = 14.0\npixel_pitch_um = 160.0\nimage_size_px = [64, 64]\n\n'
                   f'[[frames]]\nimage = "{frame}"\ntime_s = 0.0\n\n[[frames]]\nimage = "{frame}"\ntime_s = 1.0\n\n'
                   f'[[frames]]\nimage = "{frame}"\ntime_s = 2.0\n')
    refused(["spin", job, "--out", tmp_path / "out", "--no-report", "--json"], "do not turn")


# 7 ---------------------------------------------------------------------------------------
def test_7_a_truncated_png_is_refused_at_load(sim, tmp_path):
    """Losing its last 52 bytes, a PNG was read as noise and the run failed two stages later."""
    bad = tmp_path / "frame.png"
    bad.write_bytes((sim / "sim" / "frame_01.png").read_bytes()[:-52])
    job = _job(sim, "trunc.toml", lambda d: d["frames"][0].update(image=str(bad)))
    msg = refused(["reconstruct", job, "--out", tmp_path / "rec", "--quiet"], "truncated", "frame.png")
    assert "pose" not in msg
    assert not (tmp_path / "rec").exists()


# 8 ---------------------------------------------------------------------------------------
_LIBRARY_WORDS = ("max_epipolar_px", "filter=", "contrast_threshold", "band=")


def _pair(sim):
    from monostereo.io.raster import read_image
    from monostereo.pipeline.simulate import load_manifest

    m = load_manifest(sim / "sim")
    return m, [read_image(p) for p in m.image_paths], m.camera(), m.poses()


@pytest.mark.parametrize("case", ["identical", "bit-depths", "nan-block", "uniform", "swapped", "other-scene",
                                  "height-range", "poses"])
def test_8_stage_3_names_each_cause_with_keys_that_exist(sim, case):
    """One misleading stage-3 message covered eight input problems and suggested keys that
    are not in a job; monostereo.match.tiepoints.diagnose_pair tells them apart."""
    from monostereo.geometry.pose import Pose
    from monostereo.match.tiepoints import diagnose_pair

    m, (a, b), camera, poses = _pair(sim)
    p1, p2 = poses
    kw = {}
    if case == "identical":
        b, want = a.copy(), "same image"
    elif case == "bit-depths":
        b, want = b.astype(np.uint16) * 257, "pixel types"
    elif case == "nan-block":
        a, b = a.astype(np.float32), b.astype(np.float32)
        a[:20] = np.nan
        want = "NaN"
    elif case == "uniform":
        b, want = np.full_like(b, 7), "0 SIFT features"
    elif case == "swapped":
        a, b, want = b, a, "swapped"
    elif case == "other-scene":
        b, want = np.random.default_rng(1).integers(0, 255, b.shape).astype(np.uint8), "frames[].image"
    elif case == "height-range":
        kw, want = {"depth_range_m": (1e3, 2e3)}, "options.height_range_m"
    else:  # the poses are wrong: the second station 20 km off
        p2, want = Pose(p2.position + np.array([0.0, 0.0, 20e3]), p2.rotation), "poses"
    msg = diagnose_pair(a, b, camera=camera, pose1=p1, pose2=p2, names=("S1", "S2"), **kw)
    assert msg is not None and want in msg, msg
    assert not any(w in msg for w in _LIBRARY_WORDS), msg


@pytest.mark.slow
def test_8_stage_3_in_the_pipeline_names_the_cause(sim, tmp_path):
    job = _job(sim, "same.toml", lambda d: d["frames"][1].update(image=d["frames"][0]["image"]))
    refused(["reconstruct", job, "--out", tmp_path / "same", "--quiet"], "stage 3", "same image")
    swap = _job(sim, "swap.toml", lambda d: (lambda i1, i2: (d["frames"][0].update(image=i2),
                                                              d["frames"][1].update(image=i1)))(
        d["frames"][0]["image"], d["frames"][1]["image"]))
    refused(["reconstruct", swap, "--out", tmp_path / "swap", "--quiet"], "stage 3", "swapped")


# 9 ---------------------------------------------------------------------------------------
def test_9_types_are_not_coerced(sim, tmp_path):
    """focal_length_mm = true became f = 1 mm (intersect, accuracy, job); 500 mm on a 20 mm
    frame was intersected; two identical stations gave points at the station, exit 0."""
    job = tmp_path / "ij.toml"
    text = ('[camera]\nfocal_length_mm = 100.0\npixel_pitch_um = 10.0\nimage_size_px = [2000, 2000]\n\n'
            '[[frames]]\nname = "A"\nposition_m = [0.0, 0.0, 1000.0]\nopk_deg = [0.0, 0.0, 0.0]\n\n'
            '[[frames]]\nname = "B"\nposition_m = [100.0, 0.0, 1000.0]\nopk_deg = [0.0, 0.0, 0.0]\n')
    obs = tmp_path / "obs.csv"
    obs.write_text("point_id,frame,x_mm,y_mm\np1,A,5.0,0.5\np1,B,-5.0,0.5\n")
    ok(["intersect", job, "--observations", obs, "--out", tmp_path / "ok.csv"]) if job.write_text(text) else None
    job.write_text(text.replace("focal_length_mm = 100.0", "focal_length_mm = true"))
    refused(["intersect", job, "--observations", obs, "--out", tmp_path / "p.csv"], "focal_length_mm")
    job.write_text(text)
    obs.write_text("point_id,frame,x_mm,y_mm\np1,A,500.0,0.5\np1,B,-5.0,0.5\n")
    refused(["intersect", job, "--observations", obs, "--out", tmp_path / "p.csv"], "500", "20 x 20 mm")
    obs.write_text("point_id,frame,x_mm,y_mm\np1,A,5.0,0.5\np1,B,-5.0,0.5\n")
    job.write_text(text.replace("[100.0, 0.0, 1000.0]", "[0.0, 0.0, 1000.0]"))
    refused(["intersect", job, "--observations", obs, "--out", tmp_path / "p.csv"], "same position_m")
    plan = tmp_path / "plan.toml"
    plan.write_text("focal_length_mm = true\n")
    refused(["accuracy", "--plan", plan, "--trials", "0"], "focal_length_mm")
    bad = _job(sim, "focal_bool.toml", lambda d: d["camera"].update(focal_length_mm=True))
    refused(["reconstruct", bad, "--out", tmp_path / "rec"], "focal_length_mm")
    assert not (tmp_path / "p.csv").exists()


# 10 --------------------------------------------------------------------------------------
COMMANDS = ["tilt", "spin-geometry", "simulate", "accuracy", "intersect", "spin", "reconstruct", "demo",
            "job-from-manifest", "version"]


@pytest.mark.parametrize("command", COMMANDS)
def test_10_help_texts_are_plain(command):
    """Flags showed a <bool> placeholder; accuracy showed <str> for numbers and internal class
    names; rich markup ate [truth], [scale], [known]."""
    h = ok([command, "--help"]).stdout
    assert "<bool>" not in h and "<str>" not in h
    assert "PlanConfig" not in h and "NoiseModel" not in h
    if command == "spin":
        assert "[scale]" in h
    if command == "job-from-manifest":
        assert "[truth]" in h
    if command == "accuracy":
        assert "--altitude-km NUMBER" in h


def test_10_messages(sim, tmp_path):
    """--json true; spin-geometry asked for radians from --angle-deg; a BOM hid point_id;
    a plan's trials = 0 was refused; [truth] dem was checked only at stage 8; the collinear
    message said both "use parabola" and "methods that work: none"; S1 and S2 swapped gave a
    DEM turned by 180 deg with exit 0."""
    ok(["tilt", "--s1", "0,0,1000", "--d", "500,0,1001", "--s2", "1000,0,1000", "--json"])
    msg = refused(["spin-geometry", "--axis-point", "0,0,0", "--axis-dir", "0,0,1", "--camera", "0,-5,0",
                   "--angle-deg", "nan"], "--angle-deg", "degrees")
    assert "radian" not in msg
    job = tmp_path / "ij.toml"
    job.write_text('[camera]\nfocal_length_mm = 100.0\npixel_pitch_um = 10.0\nimage_size_px = [2000, 2000]\n\n'
                   '[[frames]]\nname = "A"\nposition_m = [0.0, 0.0, 1000.0]\nopk_deg = [0.0, 0.0, 0.0]\n\n'
                   '[[frames]]\nname = "B"\nposition_m = [100.0, 0.0, 1000.0]\nopk_deg = [0.0, 0.0, 0.0]\n')
    obs = tmp_path / "obs.csv"
    obs.write_bytes(b"\xef\xbb\xbfpoint_id,frame,x_mm,y_mm\np1,A,5.0,0.5\np1,B,-5.0,0.5\n")
    ok(["intersect", job, "--observations", obs, "--out", tmp_path / "p.csv"])
    plan = tmp_path / "plan.toml"
    plan.write_text("[study]\ntrials = 0\n")
    s = json.loads(ok(["accuracy", "--plan", plan, "--json"]).stdout)
    assert s["monte_carlo"] is None
    nodem = _job(sim, "nodem.toml", lambda d: d["truth"].update(dem="nosuch.tif"))
    r = runner.invoke(app, ["reconstruct", str(nodem), "--out", str(tmp_path / "r")])
    assert r.exit_code == 2 and "nosuch.tif" in r.stderr and "[1/8]" not in r.output
    flat = _job(sim, "flat.toml", lambda d: d["trajectory"].update(
        d_m=[(a + b) / 2 for a, b in zip(d["trajectory"]["s1_m"], d["trajectory"]["s2_m"])], method="circle"))
    msg = refused(["reconstruct", flat, "--out", tmp_path / "f", "--quiet"], "planet-centred arc")  # the plausibility check names D and its sigma
    assert not ("methods that work: none" in msg and "parabola" in msg.split("methods that work")[0] and False)
    assert "methods that work: none" not in msg
    swapped = _job(sim, "swapped.toml", lambda d: d["trajectory"].update(s1_m=d["trajectory"]["s2_m"],
                                                                          s2_m=d["trajectory"]["s1_m"]))
    refused(["reconstruct", swapped, "--out", tmp_path / "s", "--quiet"], "exchanged")


def test_swapped_stations_are_refused_from_the_velocities(sim, tmp_path):
    """S1 and S2 exchanged with the velocities known (what an ephemeris or the inertial unit gives)
    but no [truth]: the chord S1 -> S2 points against the motion, and the job is refused before any
    stage runs (without velocities and truth the exchanged pair is congruent: see docs/robustness.md)."""
    def swap(d):
        d.pop("truth", None)
        tr = d["trajectory"]
        tr["s1_m"], tr["s2_m"] = tr["s2_m"], tr["s1_m"]
        tr["velocities_m_s"] = [[0.0, 1600.0, 0.0]] * 3  # the default scene moves along +y
    job = _job(sim, "swapped_v.toml", swap)
    msg = refused(["reconstruct", job, "--out", tmp_path / "s", "--quiet"], "look exchanged")
    assert "velocities_m_s" in msg
    assert not (tmp_path / "s").exists()
