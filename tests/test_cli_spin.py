"""CLI and pipeline: ``monostereo spin`` (real rendering, real OpenCV SIFT, typer CliRunner).

References: the stage files and JSON keys of docs/spin.md; docs/developing.md (one-line
errors, exit code 2); the truth is the simulated scene (io.spin_job.SpinScene).
"""

from __future__ import annotations

import json
import math

import pytest
from typer.testing import CliRunner

from monostereo.cli.main import app
from monostereo.errors import ConfigError, DataError
from monostereo.io.spin_job import load_spin_job

runner = CliRunner()


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("spin")
    res = runner.invoke(app, ["spin", "--demo", "--out", str(out), "--frames", "12", "--size", "320",
                              "--samples", "1", "--json"])
    assert res.exit_code == 0, res.output
    return out, json.loads(res.stdout)


BODY_SIZE_M = 1.0  # the demo body: mean radius 0.5 m
ONE_ROUND = "\n[matching]\nrefine_rounds = 1\n"  # jobs derived from the demo's: one re-measurement (time)


def _assert_issue_6_accuracy(s):
    """Issue 6: rate within 0.1 %, axis within 0.1 deg, shape RMSE below 0.5 % of the body
    size (scale given); the rate error within 4 of its own sigma (an honest sigma); the
    fixed-axis check passes."""
    acc = s["accuracy"]
    assert abs(acc["spin_rate_error_percent"]) < 0.1
    assert acc["axis_direction_error_deg"] < 0.1
    assert acc["point_error_rms_m"] < 0.005 * BODY_SIZE_M
    rate_err = abs(acc["spin_rate_error_deg_s"])
    assert rate_err < 4 * math.degrees(s["rate_sigma_rad_s"])
    assert s["fixed_axis_consistent"] is True


@pytest.mark.slow
def test_spin_demo_twelve_frames_meets_issue_6_accuracy(demo):
    """The demo body, twelve 320 px frames 8 deg apart, L = 3.6 m, L given: issue 6's numbers
    (rate 0.1 %, axis 0.1 deg, shape RMSE 0.5 % of the 1 m body), scored against the
    simulated truth (evaluate.spin.spin_accuracy); every point re-measured in most frames."""
    out, s = demo
    for name in ("01_tracks.npz", "02_spin.json", "03_points.ply", "04_accuracy.json", "summary.json",
                 "spin_job.toml", "truth.json", "frames/frame_011.png", "05_report.png"):
        assert (out / name).exists(), name
    _assert_issue_6_accuracy(s)
    assert s["points"] >= 200 and s["scale_known"]
    spin = json.loads((out / "02_spin.json").read_text())
    assert spin["refine"]["rounds"][-1]["observations_per_point_mean"] > 6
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


def _simulated_run(tmp_path, **scene):
    from monostereo.io.jobfile import CameraConfig
    from monostereo.io.spin_job import SpinScene
    from monostereo.pipeline.spin import run_spin, simulate_spin

    size = scene.pop("size_px")
    sc = SpinScene(camera=CameraConfig(focal_length_mm=8.0 * size / 320, pixel_pitch_um=10.0,
                                       image_size_px=(size, size)), **scene)
    return run_spin(simulate_spin(sc, tmp_path), tmp_path)


@pytest.mark.slow
def test_spin_other_body_axis_and_size_meets_issue_6_accuracy(tmp_path):
    """Another body (seed 3), the axis tilted 35 deg away from the camera instead of 25 deg
    towards it, 8 deg/s, twelve 320 px frames, one sample per pixel: issue 6's numbers."""
    s = _simulated_run(tmp_path, size_px=320, n_frames=12, samples=1, body_seed=3, seed=0,
                       axis_direction=(0.0, math.cos(math.radians(35)), -math.sin(math.radians(35))))
    _assert_issue_6_accuracy(s)


@pytest.mark.slow
def test_spin_precession_option_recovers_the_rates_and_axis_within_their_sigmas(tmp_path):
    """[adjust] precession = true on a rendered body whose axis cones at 3 deg/s about the lab
    vertical (12 frames of 256 px, one sample per pixel, 33 deg of the cone;
    geometry.rotating_body.precessing_body_rotation is the truth): spin.precession.
    adjust_precession fits the frames to less than half the fixed-axis RMS, and omega, Omega
    and the precession axis lie within 3 of its own sigmas of the truth."""
    from monostereo.io.jobfile import CameraConfig
    from monostereo.io.spin_job import SpinScene
    from monostereo.pipeline.spin import run_spin, simulate_spin

    sc = SpinScene(camera=CameraConfig(focal_length_mm=6.4, pixel_pitch_um=10.0, image_size_px=(256, 256)),
                   n_frames=12, samples=1, precession_rate_deg_s=3.0)
    job = simulate_spin(sc, tmp_path)
    job.write_text(job.read_text() + "\n[adjust]\nprecession = true\n")
    s = run_spin(job, tmp_path)
    p = s["precession"]
    assert json.loads((tmp_path / "02_spin.json").read_text())["precession"] == p
    assert p["rms_px"] < 0.5 * s["rms_px"]
    assert abs(p["spin_rate_deg_s"] - 8.0) < 3 * p["spin_rate_sigma_deg_s"]
    assert abs(p["precession_rate_deg_s"] - 3.0) < 3 * p["precession_rate_sigma_deg_s"]
    err = math.degrees(math.acos(min(1.0, abs(p["precession_axis"][1]))))  # truth: (0, 1, 0)
    assert err < 3 * p["precession_axis_sigma_deg"]
    assert p["precession_rate_sigma_deg_s"] < 1.5  # it does tell 3 deg/s from none


@pytest.mark.slow
def test_spin_precessing_body_is_flagged_not_a_fixed_axis(tmp_path):
    """A spin axis that cones at 0.5 deg/s about the lab vertical (geometry.rotating_body.
    precessing_body_rotation; 25 deg from the spin axis, so the axis moves ~1.5 deg over the
    eight frames): the fixed-axis fit cannot know, but its two halves give axes many sigmas
    apart, which the summary and 02_spin.json report (fixed_axis_consistent false)."""
    s = _simulated_run(tmp_path, size_px=256, n_frames=8, samples=1, precession_rate_deg_s=0.5)
    assert s["fixed_axis_consistent"] is False
    c = s["fixed_axis_check"]
    assert c["axis_drift_deg"] > 4 * c["axis_drift_sigma_deg"]
    assert json.loads((tmp_path / "02_spin.json").read_text())["fixed_axis_check"]["consistent"] is False
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert truth["precession_rate_deg_s"] == 0.5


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
    job.write_text(text + ONE_ROUND)
    res = runner.invoke(app, ["spin", str(job), "--out", str(out / "relative"), "--no-report", "--json"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    assert s["spin_rate_deg_s"] is None and not s["scale_known"] and s["L_m"] == 1.0
    # honest up to scale: no metric axis point, no scale source, the axis point in units of L
    assert s["axis_point_m"] is None and s["scale_source"] is None and s["known_length"] is None
    assert len(s["axis_point_units_of_L"]) == 3 and s["rate_rad_s"] is None and s["points"] >= 50
    assert s["accuracy"]["axis_direction_error_deg"] < 1.0
    assert s["accuracy"]["point_error_median_m"] < 0.015
    assert not (out / "relative" / "05_report.png").exists()


# ----------------------------------------------------------------------------- known length
def _demo_far_pair(out):
    """Two well-separated, well-determined reconstructed tracks seen in frame 0 of the demo:
    their observed pixels there, and the true distance of the surface points those pixels show (rays of
    the fixed camera cast on the true body, as evaluate.spin.spin_accuracy scores)."""
    import numpy as np

    from monostereo.io.cloud import read_ply
    from monostereo.io.jobfile import camera_from_config
    from monostereo.io.spin_job import SpinScene
    from monostereo.spin import cast_body_rays

    truth = json.loads((out / "truth.json").read_text())
    scene = SpinScene.model_validate(truth["scene"])
    cam, pose = camera_from_config(scene.camera), scene.camera_pose.pose()
    with np.load(out / "01_tracks.npz") as z:
        colrow = z["colrow"]
    fields = read_ply(out / "03_points.ply").fields
    track = np.asarray(fields["track"], dtype=int)
    miss = np.asarray(fields["miss_distance"])
    # as a user would: well-determined points (seen in >= 5 frames, rays meeting closely)
    n_obs = np.all(np.isfinite(colrow[:, track]), axis=2).sum(axis=0)
    px = colrow[0, track]
    px = px[np.all(np.isfinite(px), axis=1) & (n_obs >= 5) & (miss < np.median(miss))]
    d = cam.ray_from_photo(cam.photo_from_pixel(px)) @ pose.rotation.T
    t = cast_body_rays(scene.body(), pose.position, d)
    P = pose.position + t[:, None] * d
    ok = np.isfinite(t)
    px, P = px[ok], P[ok]
    D = np.linalg.norm(P[:, None] - P[None], axis=2)
    i, j = np.unravel_index(np.argmax(D), D.shape)
    return px[i].tolist(), px[j].tolist(), float(D[i, j])


def _scaled_job(out, name, scale_toml):
    import re

    text = (out / "spin_job.toml").read_text()
    text = re.sub(r"\[scale\]\ndistance_to_axis_m = [0-9.]+\n", "", text)
    job = out / name
    job.write_text(text + ONE_ROUND + "\n[scale]\n" + scale_toml)
    return job


@pytest.mark.slow
def test_spin_job_known_length_on_the_body_sets_the_scale(demo):
    """Issue 6: no L, a known length between two body points picked in frame 0: the result
    is metric (scale_known, source known_length, L within 2 % of the truth, its sigma
    reported), scored without the true L; then L and the length together: L scales and the
    length is a consistency check."""
    out, _ = demo
    a_px, b_px, length = _demo_far_pair(out)
    assert length > 0.4  # m, on a body 1 m across
    job = _scaled_job(out, "length_job.toml", f'known_length_m = {length}\nframe = "frames/frame_000.png"\n'
                      f"a_px = {a_px}\nb_px = {b_px}\n")
    res = runner.invoke(app, ["spin", str(job), "--out", str(out), "--no-report", "--json"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    truth = json.loads((out / "truth.json").read_text())
    assert s["scale_known"] and s["scale_source"] == "known_length"
    assert abs(s["L_m"] / truth["L_m"] - 1) < 0.02
    assert 0 < s["L_sigma_m"] < 0.05 * s["L_m"]
    assert s["known_length"]["applied"] and s["known_length"]["length_m"] == pytest.approx(length)
    assert s["accuracy"]["point_error_median_m"] < 0.015
    for key in ("rate_rad_s", "rate_sigma_rad_s", "axis_direction", "axis_point_m", "scale_known", "points"):
        assert s[key] is not None, key
    assert s["rate_rad_s"] == pytest.approx(math.radians(s["spin_rate_deg_s"]))
    assert json.loads((out / "02_spin.json").read_text())["scale"]["source"] == "known_length"

    # L and the length
    both = _scaled_job(out, "both_job.toml", f"distance_to_axis_m = {truth['L_m']}\nknown_length_m = {length}\n"
                       f"frame = 0\na_px = {a_px}\nb_px = {b_px}\n")
    res = runner.invoke(app, ["spin", str(both), "--out", str(out), "--no-report"])
    assert res.exit_code == 0, res.output
    assert "known length check" in res.stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["scale_source"] == "L" and s["L_m"] == pytest.approx(truth["L_m"])
    c = s["known_length"]
    assert not c["applied"] and abs(c["difference_percent"]) < 2.0 and c["sigma_m"] > 0


@pytest.mark.slow
def test_spin_job_known_length_far_from_every_track_names_the_pixel(demo):
    """A pixel on the background (no track within the tolerance): one-line error naming the
    pixel and the distance to the nearest track, exit code 2 (found from the stage-01 tracks,
    before the estimation)."""
    out, _ = demo
    a_px, _, length = _demo_far_pair(out)
    job = _scaled_job(out, "far_job.toml", f"known_length_m = {length}\nframe = 0\na_px = {a_px}\nb_px = [3.0, 3.0]\n")
    res = runner.invoke(app, ["spin", str(job), "--out", str(out), "--no-report"])
    assert res.exit_code == 2
    assert "scale.b_px (frame 0) = [3.0, 3.0] in frame 0: the nearest track is" in res.stderr
    assert "px away, more than the tolerance 3 px" in res.stderr


def _tiny_job(tmp_path, scale_toml):
    job = tmp_path / "job.toml"
    job.write_text('[camera]\nfocal_length_mm = 8.0\npixel_pitch_um = 10.0\nimage_size_px = [64, 64]\n'
                   '[[frames]]\nimage = "f0.png"\n[[frames]]\nimage = "f1.png"\n[scale]\n' + scale_toml)
    return job


def test_spin_job_known_length_bad_values_are_config_errors_naming_them(tmp_path):
    """Non-positive length, a pixel outside the frame, an unknown frame, missing ends: one-line
    ConfigErrors naming the key and the value, before any image is read."""
    ends = 'frame = "f0.png"\na_px = [10.0, 10.0]\nb_px = [50.0, 40.0]\n'
    with pytest.raises(ConfigError, match=r"scale.known_length_m.*greater than 0.*got -0.25"):
        load_spin_job(_tiny_job(tmp_path, "known_length_m = -0.25\n" + ends))
    with pytest.raises(ConfigError, match=r"known_length_m needs scale.a_px, scale.b_px"):
        load_spin_job(_tiny_job(tmp_path, 'known_length_m = 0.25\nframe = 0\n'))
    with pytest.raises(ConfigError, match=r"scale.a_px given without scale.known_length_m"):
        load_spin_job(_tiny_job(tmp_path, 'a_px = [1.0, 2.0]\n'))
    job = _tiny_job(tmp_path, 'known_length_m = 0.25\nframe = "f0.png"\na_px = [70.0, 10.0]\nb_px = [50.0, 40.0]\n')
    res = runner.invoke(app, ["spin", str(job), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "scale.a_px = [70, 10] px is outside the 64 x 64 px frame" in res.stderr
    job = _tiny_job(tmp_path, 'known_length_m = 0.25\nframe = "f9.png"\na_px = [7.0, 10.0]\nb_px = [50.0, 40.0]\n')
    res = runner.invoke(app, ["spin", str(job), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "scale.frame = 'f9.png' is none of the frames" in res.stderr


def test_spin_truth_file_not_written_by_the_demo_is_a_config_error_naming_it(tmp_path):
    """io.spin_job.load_spin_truth reads only what simulate_spin writes: anything else is a
    ConfigError that names the file (no KeyError traceback)."""
    import numpy as np

    from monostereo.geometry.pose import Pose
    from monostereo.io.spin_job import load_spin_truth

    path = tmp_path / "truth.json"
    path.write_text(json.dumps({"L_m": 4.0}))
    with pytest.raises(ConfigError, match="truth.json: not a spin truth file"):
        load_spin_truth(path, Pose(np.zeros(3), np.eye(3)))
