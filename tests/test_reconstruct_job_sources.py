"""The reconstruction job's trajectory sources (S1/D/S2, ephemeris CSV, TLE) and attitude laws.

References: paper §1 (S1, D, S2 and the tilt), §2.4 (one angle is enough only for the
"follow" attitude: other laws need the full exterior orientation), §5 (the ``sgp4``
package's ``SGP4-VER.TLE``); Vallado, Crawford, Hujsak & Kelso (2006), "Revisiting
Spacetrack Report #3", AIAA 2006-6753, Appendix C (TEME -> pseudo-Earth-fixed by GMST,
``sgp4.propagation.gstime``), the independent reference of the TLE source.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

from monostereo.geometry.rotation import axis_angle_from_rotation
import pytest

from monostereo.errors import ConfigError
from monostereo.io.reconstruct_job import load_reconstruct_job, parse_reconstruct_job
from monostereo.io.tables import write_ephemeris
from monostereo.pipeline.demo import manifest_ephemeris, write_job_from_manifest
from monostereo.io.reconstruct_inputs import reconstruct_inputs
from monostereo.pipeline.reconstruct import _refine_setup, _stage_tilt, reconstruct
from monostereo.pipeline.simulate import simulate_default
from monostereo.units import METRE, MILLIMETRE

SGP4_DIR = Path(__import__("sgp4").__file__).parent


def _tle(satnum: int) -> tuple[str, str]:
    """Both lines of one element set of SGP4-VER.TLE (line 2 cut to its 69 columns)."""
    lines = (SGP4_DIR / "SGP4-VER.TLE").read_text().splitlines()
    for k, line in enumerate(lines):
        if line.startswith("1 ") and int(line[2:7]) == satnum:
            return line[:69], lines[k + 1][:69]
    raise AssertionError(satnum)


def _base_job(**trajectory) -> dict:
    return {
        "camera": {"focal_length_mm": 14.0, "pixel_pitch_um": 10.0, "image_size_px": [256, 256]},
        "frames": [{"name": "S1", "image": "a.png", "time_s": 0.0}, {"name": "S2", "image": "b.png", "time_s": 10.0}],
        "trajectory": trajectory,
        "planet": {"name": "earth"},
    }


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """The default scene (tiny frames: only its trajectory matters here)."""
    root = tmp_path_factory.mktemp("sources")
    return root, simulate_default(root / "sim", size=64, seed=3, render={"samples_per_pixel": 1})


# ----------------------------------------------------------------------------- ephemeris
def test_ephemeris_job_gives_the_s1_d_s2_job_points_and_tilt(sim):
    """An ephemeris CSV of the simulated trajectory (two-body + the Moon's rotation, the
    simulator's own model, Hermite-interpolated) gives the simulator's S1, D, S2 to 1 mm and
    the tilt of the S1/D/S2 job with the true D by every curve method to 1e-9 rad."""
    root, m = sim
    tr = m.data["trajectory"]
    eph_job = load_reconstruct_job(write_job_from_manifest(m, root / "eph.toml", trajectory="ephemeris"))
    assert eph_job.trajectory.source == "ephemeris"
    data = tomllib.loads(write_job_from_manifest(m, root / "pts.toml").read_text())
    data["trajectory"]["d_m"] = tr["D_m"]  # the ephemeris knows the true D
    pts_job = parse_reconstruct_job(data, base_dir=root)
    for key, ref in (("s1_m", "S1_m"), ("d_m", "D_m"), ("s2_m", "S2_m")):
        assert np.linalg.norm(np.subtract(getattr(eph_job.trajectory, key), tr[ref])) < 1 * MILLIMETRE, key
    assert eph_job.trajectory.times_s == pytest.approx([tr["t_S1_s"], tr["t_D_s"], tr["t_S2_s"]], abs=1e-9)
    assert eph_job.trajectory.velocities_m_s[0] == pytest.approx(m.frames[0]["velocity_m_s"], abs=1e-6)
    a, b = _stage_tilt(reconstruct_inputs(eph_job)), _stage_tilt(reconstruct_inputs(pts_job))
    assert set(a.alphas) == {"parabola", "circle", "kepler"}
    for method in a.alphas:
        assert abs(a.alphas[method] - b.alphas[method]) < 1e-9, method
    assert abs(a.alpha - math.radians(tr["tilt_deg"])) < 1e-9  # circle, exact for the circular orbit
    assert np.abs(a.rotations - b.rotations).max() < 1e-9


def test_inertial_ephemeris_is_turned_into_the_body_fixed_frame(sim, tmp_path):
    """The same orbit tabulated in the Moon-centred inertial frame (``ephemeris_frame =
    "inertial"``, ``epoch_s``) gives the body-fixed S1, D, S2 of the simulator to 1 mm; and
    ``job-from-manifest --trajectory ephemeris`` writes a job that loads."""
    from typer.testing import CliRunner

    from monostereo.cli.main import app
    from monostereo.orbit import Ephemeris, inertial_from_fixed_state

    root, m = sim
    eph = manifest_ephemeris(m)
    epoch = 1.0e8  # s after J2000: any epoch, as long as the job says the same
    r, v = inertial_from_fixed_state(eph.r_m, eph.v_m_s, epoch + eph.t_s, "moon")
    write_ephemeris(Ephemeris(eph.t_s, r, v), tmp_path / "inertial.csv")
    data = tomllib.loads(write_job_from_manifest(m, root / "eph2.toml", trajectory="ephemeris").read_text())
    data["trajectory"].update(ephemeris=str(tmp_path / "inertial.csv"), ephemeris_frame="inertial", epoch_s=epoch)
    job = parse_reconstruct_job(data, base_dir=root)
    tr = m.data["trajectory"]
    # the simulator's frame positions at its own epoch (0): the fixed frame at epoch + t turns with it
    for key, ref in (("s1_m", "S1_m"), ("d_m", "D_m"), ("s2_m", "S2_m")):
        assert np.linalg.norm(np.subtract(getattr(job.trajectory, key), tr[ref])) < 1 * MILLIMETRE, key
    r = CliRunner().invoke(app, ["job-from-manifest", str(root / "sim"), "--out", str(tmp_path / "j.toml"),
                                 "--trajectory", "ephemeris", "--json"])
    assert r.exit_code == 0, r.output
    assert load_reconstruct_job(tmp_path / "j.toml").trajectory.source == "ephemeris"
    assert (tmp_path / "j_ephemeris.csv").is_file()


def test_ephemeris_time_outside_the_span_names_the_time_and_the_span(sim, tmp_path):
    """A frame time outside the table: ConfigError naming the frame, its time and the span."""
    _, m = sim
    write_ephemeris(manifest_ephemeris(m, margin_s=1.0), tmp_path / "orbit.csv")
    job = _base_job(ephemeris="orbit.csv")
    job["planet"] = {"name": "moon"}
    job["frames"][1]["time_s"] = 60.0
    with pytest.raises(ConfigError, match=r"frame 'S2' time_s = 60\.0 s is outside the ephemeris span \[-4\.78"):
        parse_reconstruct_job(job, base_dir=tmp_path)
    job["frames"][1]["time_s"] = 3.0
    job["trajectory"]["d_time_s"] = 5.0
    with pytest.raises(ConfigError, match=r"d_time_s = 5\.0 s is not between"):
        parse_reconstruct_job(job, base_dir=tmp_path)
    del job["trajectory"]["d_time_s"]
    job["trajectory"]["position_sigma_m"] = [0.01, 0.01, 0.02]
    ok = parse_reconstruct_job(job, base_dir=tmp_path)
    assert ok.trajectory.d_sigma_m == (0.01, 0.01, 0.02)
    assert ok.trajectory.times_s == pytest.approx((0.0, 1.5, 3.0))  # D in the middle by default
    job["trajectory"]["ephemeris"] = "missing.csv"
    with pytest.raises(ConfigError, match=r"trajectory.ephemeris = 'missing.csv'.*does not exist"):
        parse_reconstruct_job(job, base_dir=tmp_path)


# ----------------------------------------------------------------------------- TLE
def test_tle_job_equals_sgp4_teme_turned_to_pef():
    """S1, D, S2 of a TLE job (satellite 00005 of SGP4-VER.TLE, 10 min after its epoch) equal
    sgp4's own ``Satrec.sgp4`` TEME states turned by GMST (``sgp4.propagation.gstime``) into
    the pseudo-Earth-fixed frame (Vallado et al. 2006, App. C) to < 1 m."""
    from sgp4.api import WGS72, Satrec, jday
    from sgp4.propagation import gstime

    l1, l2 = _tle(5)
    job = parse_reconstruct_job(_base_job(tle=[l1, l2], epoch_utc="2000-06-27T19:00:00Z", d_time_s=4.0))
    tr = job.trajectory
    assert tr.source == "tle" and tr.times_s == (0.0, 4.0, 10.0)
    sat = Satrec.twoline2rv(l1, l2, WGS72)
    for got, t in zip((tr.s1_m, tr.d_m, tr.s2_m), (0.0, 4.0, 10.0)):
        jd, fr = jday(2000, 6, 27, 19, 0, t)
        err, r, _ = sat.sgp4(jd, fr)
        assert err == 0
        g = gstime(jd + fr)
        ref = 1e3 * np.array([math.cos(g) * r[0] + math.sin(g) * r[1], -math.sin(g) * r[0] + math.cos(g) * r[1], r[2]])
        assert np.linalg.norm(np.asarray(got) - ref) < 1 * METRE
    # frame time 0 in s after J2000 TT: 2000-06-27T19:00Z is 177.5 d + 19 h after 2000-01-01T12:00Z (+ 64.184 s TT - UTC)
    assert tr.epoch_s == pytest.approx((177.5 + 19 / 24) * 86400 + 64.184, abs=1e-3)
    tilt = _stage_tilt(reconstruct_inputs(job))
    assert set(tilt.alphas) >= {"parabola", "circle"} and np.isfinite(tilt.alpha)


def test_tle_errors_name_the_value_and_the_fix():
    """A TLE on the Moon, a broken line, a missing epoch, an epoch without time zone and an
    SGP4 error code (satellite 28872 of SGP4-VER.TLE has decayed 60 min after its epoch)."""
    l1, l2 = _tle(5)
    moon = _base_job(tle=[l1, l2], epoch_utc="2000-06-27T19:00:00Z")
    moon["planet"] = {"name": "moon"}
    with pytest.raises(ConfigError, match=r"Earth orbit.*planet.name = 'moon'.*\"earth\""):
        parse_reconstruct_job(moon)
    with pytest.raises(ConfigError, match=r"trajectory.tle: TLE line 2 = '2 00005 34'.*69 columns"):
        parse_reconstruct_job(_base_job(tle=[l1, "2 00005 34"], epoch_utc="2000-06-27T19:00:00Z"))
    with pytest.raises(ConfigError, match=r"needs trajectory.epoch_utc"):
        parse_reconstruct_job(_base_job(tle=[l1, l2]))
    with pytest.raises(ConfigError, match=r"no time zone: add Z"):
        parse_reconstruct_job(_base_job(tle=[l1, l2], epoch_utc="2000-06-27T19:00:00"))
    d1, d2 = _tle(28872)
    import datetime

    from sgp4.api import WGS72, Satrec

    from monostereo.orbit import Sgp4Orbit

    sat = Satrec.twoline2rv(d1, d2, WGS72)
    late = (Sgp4Orbit(d1, d2).epoch_utc + datetime.timedelta(minutes=60)).isoformat()
    assert sat.sgp4_tsince(60.0)[0] == 6  # the reference says: decayed
    with pytest.raises(ConfigError, match=r"SGP4 failed for satellite 28872.*decayed.*TLE epoch is"):
        parse_reconstruct_job(_base_job(tle=[d1, d2], epoch_utc=late))


# ----------------------------------------------------------------------------- keys
@pytest.mark.parametrize("trajectory, message", [
    ({}, r"\[trajectory\] has no source: give s1_m, d_m, s2_m"),
    ({"s1_m": [7e6, 0, 0], "d_m": [7e6, 1e3, 0], "s2_m": [7e6, 2e3, 0], "ephemeris": "o.csv"},
     r"both s1_m and ephemeris given"),
    ({"ephemeris": "o.csv", "tle": ["1", "2"]}, r"both ephemeris and tle given"),
    ({"s1_m": [7e6, 0, 0], "s2_m": [7e6, 2e3, 0]}, r"missing key 'trajectory.d_m'"),
    ({"ephemeris": "o.csv", "d_sigma_m": 0.1}, r"trajectory.d_sigma_m does not go with trajectory.ephemeris "
                                               r"\(give position_sigma_m"),
    ({"ephemeris": "o.csv", "times_s": [0, 1, 2]}, r"trajectory.times_s does not go with"),
    ({"s1_m": [7e6, 0, 0], "d_m": [7e6, 1e3, 0], "s2_m": [7e6, 2e3, 0], "position_sigma_m": 1.0},
     r"trajectory.position_sigma_m does not go with s1_m/d_m/s2_m"),
    ({"ephemeris": "o.csv", "ephemeris_file": "o.csv"}, r"unknown key 'trajectory.ephemeris_file'"),
])
def test_trajectory_key_errors_name_the_keys(trajectory, message):
    """Exclusive sources, keys of the wrong source, unknown keys: one ConfigError naming them."""
    with pytest.raises(ConfigError, match=message):
        parse_reconstruct_job(_base_job(**trajectory))


def test_attitude_keys_and_the_refinement_mode():
    """A non-follow law switches the refinement to 'eo' (and says so) when the job leaves
    refine_mode out, and refuses an explicit 'tilt' naming the fix (paper §2.4)."""
    pts = {"s1_m": [7e6, -6e3, 0], "d_m": [7.0000026e6, 0, 0], "s2_m": [7e6, 6e3, 0]}
    job = parse_reconstruct_job({**_base_job(**pts), "attitude": {"law": "nadir"}})
    assert job.refine_mode == "eo" and job.options.refine_mode == "tilt"
    tilt = _stage_tilt(reconstruct_inputs(job))
    mode, extra, notes = _refine_setup(reconstruct_inputs(job), tilt)
    assert mode == "eo" and "mode 'eo'" in notes[0]
    # every frame's law-implied attitude is a prior (issue 12): attitude.sigma_deg per axis
    np.testing.assert_allclose(extra["frame_attitude_sigma"], np.radians([0.002] * 3))
    # the nadir poses: optical axis (-Z) to the centre, X along the motion
    for k, s in enumerate((pts["s1_m"], pts["s2_m"])):
        assert tilt.rotations[k][:, 2] == pytest.approx(np.asarray(s) / np.linalg.norm(s), abs=1e-12)
    assert parse_reconstruct_job(_base_job(**pts)).refine_mode == "tilt"
    with pytest.raises(ConfigError, match=r"refine_mode = 'tilt' cannot refine attitude.law = 'nadir'.*refine_mode = \"eo\""):
        parse_reconstruct_job({**_base_job(**pts), "attitude": {"law": "nadir"}, "options": {"refine_mode": "tilt"}})
    with pytest.raises(ConfigError, match=r"inertial_opk_deg goes with attitude.law = 'inertial'"):
        parse_reconstruct_job({**_base_job(**pts), "attitude": {"law": "inertial"}})
    with pytest.raises(ConfigError, match=r"mount_opk_deg needs a law other than 'follow'"):
        parse_reconstruct_job({**_base_job(**pts), "attitude": {"mount_opk_deg": [0, 3, 0]}})
    with pytest.raises(ConfigError, match=r"unknown key 'attitude.mode'"):
        parse_reconstruct_job({**_base_job(**pts), "attitude": {"mode": "nadir"}})
    table = parse_reconstruct_job({**_base_job(**pts), "attitude": {"law": "table", "table": "nowhere.csv"}})
    with pytest.raises(ConfigError, match=r"attitude.law = 'table': attitude table '.*nowhere.csv' does not exist"):
        _stage_tilt(reconstruct_inputs(table))


def test_inertial_and_table_laws_carried_by_job_from_manifest(tmp_path):
    """A scene held inertially (its inertial attitude = the nadir attitude at t = 0) and a
    scene with an attitude table: job-from-manifest carries the law, and the job's initial
    poses are the simulator's true poses (to 1e-9 rad)."""
    from monostereo.geometry.rotation import opk_from_rotation, rotation_from_quaternion
    from monostereo.orbit import nadir_attitude
    from monostereo.planet import R_inertial_from_fixed

    tiny = {"render": {"samples_per_pixel": 1}}
    ref = simulate_default(tmp_path / "ref", size=64, **tiny)
    f = ref.data["trajectory"]
    R_i = R_inertial_from_fixed(0.0, "moon") @ nadir_attitude(f["D_m"], f["D_velocity_m_s"])
    opk = np.degrees(opk_from_rotation(R_i)).tolist()
    table = tmp_path / "att.csv"
    rows = ["t_s,qw,qx,qy,qz"] + [f"{t},0.5,0.5,0.5,0.5" for t in (-10.0, 10.0)]
    table.write_text("\n".join(rows) + "\n")
    for name, att in (("inertial", {"law": "inertial", "inertial_opk_deg": opk}),
                      ("table", {"law": "table", "table": str(table)})):
        m = simulate_default(tmp_path / name, size=64, attitude=att, **tiny)
        job = load_reconstruct_job(write_job_from_manifest(m, tmp_path / f"{name}.toml"))
        assert job.attitude.law == name and job.options.refine_mode == "eo"
        tilt = _stage_tilt(reconstruct_inputs(job))
        for k, pose in enumerate(m.poses()):
            assert np.abs(tilt.rotations[k] - pose.rotation).max() < 1e-9, (name, k)
    assert np.abs(m.poses()[0].rotation - rotation_from_quaternion([0.5, 0.5, 0.5, 0.5])).max() < 1e-12


# ----------------------------------------------------------------------------- end to end
def test_nadir_attitude_with_a_mount_reconstructs_within_the_predicted_precision(tmp_path):
    """A nadir-pointing camera mounted 3 deg forward and 1 deg to the side (256 px, the
    default scene otherwise): the job from its manifest carries the law and the mount, the
    initial poses are the true ones to the curve's velocity error, the refinement runs in
    mode 'eo', and the DEM RMSE is within 1.5 x the predicted sigma_z (about 2.5 s)."""
    m = simulate_default(tmp_path / "sim", size=256, seed=3,
                         attitude={"law": "nadir", "mount_opk_deg": [1.0, 3.0, 0.0]})
    job = write_job_from_manifest(m, tmp_path / "job.toml")
    res = reconstruct(job, tmp_path / "out")
    tilt = res.records["tilt"]
    for k, pose in enumerate(m.poses()):
        dR = tilt.rotations[k].T @ pose.rotation
        assert axis_angle_from_rotation(dR)[1] < 1e-5
    assert res.summary["refinement"]["mode"] == "eo" and res.summary["refinement"]["attitude_law"] == "nadir"
    assert set(res.summary["tilt_rad"]) == {"parabola", "circle", "kepler"}
    ev = res.summary["evaluation"]
    s = res.summary  # the RMSE's peer: the RMS over the cells of the sigma (benchmarks/calibration.py)
    pred = math.hypot(s["predicted_sigma_z_rms_m"], s["predicted_systematic_sigma_z_m"])
    assert ev["dem"]["rmse"] < 1.5 * pred, (ev["dem"]["rmse"], pred)
    assert ev["dem_fill_fraction"] > 0.85
