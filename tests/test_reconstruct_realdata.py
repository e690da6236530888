"""Reconstruction jobs on real sensor data: frames from ISIS3 cubes, CSM ISDs, SPICE kernels.

References: the Apollo 15 Metric frames and their archived SPICE (data/apollo15, public domain
USGS); the README of the shared data (ray misses of 330-410 m with the archived pointing,
frames 25.2 s and 40.9 km apart); the NAIF toolkit (spiceypy) reading kernels we wrote.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from monostereo.cli.main import app
from monostereo.errors import ConfigError
from monostereo.geometry.intersection import intersect
from monostereo.geometry.pose import Pose
from monostereo.io.isis import read_isis_cube
from monostereo.io.reconstruct_job import load_reconstruct_job, parse_reconstruct_job
from monostereo.io.spice import write_truth_kernels
from monostereo.pipeline.reconstruct import reconstruct

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"
A15 = DATA / "apollo15"


def _job_text(n1="0297", n2="0298", *, image_px=None, extra_frame="", extra="", folder=None):
    img = (lambda n: f'image = "{folder}/AS15-M-{n}_small.png"\n') if image_px else (
        lambda n: f'image = "{A15}/AS15-M-{n}_SML.png"\n')
    return f"""
[[frames]]
name = "A"
{img(n1)}cube = "{A15}/AS15-M-{n1}_crop.cub"
{extra_frame}
[[frames]]
name = "B"
{img(n2)}cube = "{A15}/AS15-M-{n2}_crop.cub"

[trajectory]
from_frames = true
position_sigma_m = 10.0

[attitude]
law = "source"
sigma_deg = 0.5

[planet]
name = "moon"
lat_deg = -20.2
lon_deg = 144.5

[options]
height_range_m = [-6000.0, 6000.0]
refine_mode = "eo"
{extra}
"""


def _small_frames(folder: Path, size: int, names=("0297", "0298")):
    for n in names:
        img = cv2.imread(str(A15 / f"AS15-M-{n}_SML.png"), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(folder / f"AS15-M-{n}_small.png"), cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA))


def test_apollo_job_loads_camera_times_and_poses():
    """The example job: the camera of the whole 1012 px SML frame (76.054 mm, 5 um x 22900/1012),
    the frames' ET 25.2 s apart, S1-S2 40.9 km (README), D on the arc between them, and the
    cubes' attitudes (law 'source') changing by 1.31 deg (README: 1.311 deg)."""
    job = load_reconstruct_job(ROOT / "examples" / "apollo15" / "job_0297_0298.toml")
    assert job.camera.image_size_px == (1012, 1012)
    assert abs(job.camera.focal_length_mm - 76.054) < 1e-9
    assert abs(job.camera.pixel_pitch_um[0] - 5.0 * 22900 / 1012) < 1e-9
    t = job.trajectory.times_s
    assert abs(t[2] - t[0] - 25.212) < 0.01 and t[0] < t[1] < t[2]
    s1, d, s2 = (np.asarray(v) for v in (job.trajectory.s1_m, job.trajectory.d_m, job.trajectory.s2_m))
    assert abs(np.linalg.norm(s2 - s1) - 40.97e3) < 0.1e3
    assert np.linalg.norm(d - 0.5 * (s1 + s2)) < 200.0  # the arc's sagitta over 41 km at 1856 km is ~110 m
    R1, R2 = (np.asarray(f.R_object_from_camera) for f in job.frames)
    from monostereo.geometry.rotation import axis_angle_from_rotation

    assert abs(np.degrees(axis_angle_from_rotation(R1.T @ R2)[1]) - 1.311) < 0.01


@pytest.mark.slow
def test_apollo_small_job_end_to_end(tmp_path):
    """The pair 0297/0298 at 253 px (the SML frames reduced 4x, 700 m pixels): the archived
    pointing's rays miss by a median of a few hundred metres (README: 330-410 m at full size),
    the refined ones by under 100 m (0.15 px; at full size 17 m, docs/real-data-apollo15.md);
    the median height is 2-6 km above the 1737.4 km sphere (far-side highlands)."""
    _small_frames(tmp_path, 253)
    (tmp_path / "job.toml").write_text(_job_text(image_px=253, folder=tmp_path, extra="[outputs]\nreport = false\n"))
    res = reconstruct(load_reconstruct_job(tmp_path / "job.toml"), tmp_path / "out")
    rec = res.records
    job = load_reconstruct_job(tmp_path / "job.toml")
    from monostereo.io.jobfile import camera_from_config

    cam = camera_from_config(job.camera)
    tie = rec["tiepoints"]
    xy = np.stack([cam.photo_from_pixel(tie.colrow1), cam.photo_from_pixel(tie.colrow2)])
    miss = {}
    for name, r in (("before", rec["tilt"]), ("after", rec["refine"])):
        out = intersect(xy, [Pose(r.positions[k], r.rotations[k]) for k in (0, 1)], cam, model="rigorous")
        miss[name] = float(np.median(out.miss_distance[out.ok]))
    assert 200.0 < miss["before"] < 600.0
    assert miss["after"] < 100.0
    h = np.linalg.norm(rec["intersect"].xyz[rec["intersect"].flags == 0], axis=1) - 1737.4e3
    assert 2000.0 < np.median(h) < 6000.0


def _run(args):
    return CliRunner().invoke(app, args)


def _assert_refused(tmp_path, text, pattern):
    job = tmp_path / "job.toml"
    job.write_text(text)
    out = tmp_path / "out"
    r = _run(["reconstruct", str(job), "--out", str(out)])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.output
    import re

    assert re.search(pattern, lines[0]), lines[0]
    assert not out.exists()


def test_cli_cube_without_spice_tables(tmp_path):
    """A cube that was not spiceinit-ed: exit 2, one line naming the file, the table and the fix."""
    src = (A15 / "AS15-M-0297_crop.cub").read_bytes()
    (tmp_path / "bad.cub").write_bytes(src.replace(b"Name                = InstrumentPointing",
                                                   b"Name                = InstrumentPointinX"))
    text = _job_text().replace(f"{A15}/AS15-M-0297_crop.cub", str(tmp_path / "bad.cub"))
    _assert_refused(tmp_path, text, r"bad\.cub.*no InstrumentPointing table.*spiceinit")


def test_cli_table_missing_field(tmp_path):
    """A table whose field list lacks J2000Z: exit 2, naming the table and the field."""
    src = (A15 / "AS15-M-0298_crop.cub").read_bytes()
    i = src.index(b"Name                 = InstrumentPosition")
    j = src.index(b"Name = J2000Z", i)
    (tmp_path / "bad.cub").write_bytes(src[:j] + b"Name = J2000W" + src[j + 13:])
    text = _job_text().replace(f"{A15}/AS15-M-0298_crop.cub", str(tmp_path / "bad.cub"))
    _assert_refused(tmp_path, text, r"InstrumentPosition.*no field 'J2000Z'")


def test_cli_time_outside_table(tmp_path):
    """A frame time_s 10 s off the cube's one-record tables: exit 2 (time_s comes from the cube)."""
    et = read_isis_cube(A15 / "AS15-M-0297_crop.cub").et
    _assert_refused(tmp_path, _job_text(extra_frame=f"time_s = {et + 10.0!r}\n"), r"time_s.*ET.*remove time_s")


def test_cli_line_scanner_isd(tmp_path):
    """An ISD of a line scanner as a frame: exit 2 naming name_model and the file."""
    import json

    isd = json.loads((DATA / "csm-frame-isds" / "apollometric_isd.json").read_text())
    isd["name_model"] = "USGS_ASTRO_LINE_SCANNER_SENSOR_MODEL"
    (tmp_path / "ls_isd.json").write_text(json.dumps(isd))
    text = _job_text().replace(f'cube = "{A15}/AS15-M-0297_crop.cub"', f'isd = "{tmp_path / "ls_isd.json"}"')
    _assert_refused(tmp_path, text, r"ls_isd\.json.*name_model.*LINE_SCANNER")


def _spice_job(kernels, *, instrument="MONOSTEREO_CAM", t=(-896956456.5737, -896956431.3597)):
    ks = ", ".join(f'"{k}"' for k in kernels)
    return f"""
[camera]
focal_length_mm = 76.054
pixel_pitch_um = 113.1422924901186
image_size_px = [1012, 1012]

[[frames]]
name = "A"
image = "{A15}/AS15-M-0297_SML.png"
time_s = {t[0]!r}

[[frames]]
name = "B"
image = "{A15}/AS15-M-0298_SML.png"
time_s = {t[1]!r}

[trajectory]
spice = {{ kernels = [{ks}], spacecraft = "MONOSTEREO_SC", body = "MOON", instrument = "{instrument}", abcorr = "NONE" }}

[attitude]
law = "source"

[planet]
name = "moon"
lat_deg = -20.2
lon_deg = 144.5
"""


@pytest.fixture(scope="module")
def truth_kernels(tmp_path_factory):
    """The two cubes' body-fixed states and attitudes (IAU_MOON axes taken as given) written as
    an SPK 13 / CK 3 pair over the 25 s between them (a straight constant-velocity truth)."""
    out = tmp_path_factory.mktemp("k")
    c1, c2 = (read_isis_cube(A15 / f"AS15-M-{n}_crop.cub") for n in ("0297", "0298"))
    t = np.concatenate([[c1.et - 5.0], np.linspace(c1.et, c2.et, 31), [c2.et + 5.0]])
    u = (t - c1.et) / (c2.et - c1.et)
    v = (c2.pose.position - c1.pose.position) / (c2.et - c1.et)
    r = c1.pose.position + np.outer(u * (c2.et - c1.et), v)
    from monostereo.geometry.rotation import quaternion_from_rotation, rotation_from_quaternion
    from monostereo.orbit import slerp

    q = slerp(quaternion_from_rotation(c1.pose.rotation), quaternion_from_rotation(c2.pose.rotation), u)
    paths = write_truth_kernels(out, et=t, position_m=r, velocity_m_s=np.tile(v, (len(t), 1)),
                                R_frame_from_camera=rotation_from_quaternion(q), frame="IAU_MOON")
    return paths, c1, c2


def test_spice_job_reads_states_and_pointing(truth_kernels):
    """trajectory.spice with kernels written by write_truth_kernels: the frames' positions and
    attitudes come back through SPICE (NAIF toolkit) within 1 mm and 1e-9 rad."""
    from monostereo.io.spice import default_kernels

    paths, c1, c2 = truth_kernels
    ks = [*default_kernels(), paths["meta"]]
    job = parse_reconstruct_job(__import__("tomllib").loads(_spice_job(ks, t=(c1.et, c2.et))), source="job.toml")
    assert np.abs(np.asarray(job.trajectory.s1_m) - c1.pose.position).max() < 1e-3
    assert np.abs(np.asarray(job.trajectory.s2_m) - c2.pose.position).max() < 1e-3
    from monostereo.geometry.rotation import axis_angle_from_rotation

    dR = np.asarray(job.frames[1].R_object_from_camera).T @ c2.pose.rotation
    assert axis_angle_from_rotation(dR)[1] < 1e-9


def test_cli_spice_bad_input(truth_kernels, tmp_path):
    """Missing kernels, an unknown instrument name, a time outside the kernels' coverage: exit 2,
    one line each, naming the key and the fix, nothing written."""
    from monostereo.io.spice import default_kernels

    paths, c1, c2 = truth_kernels
    ks = [*default_kernels(), paths["meta"]]
    _assert_refused(tmp_path, _spice_job([*ks, tmp_path / "nope.bsp"], t=(c1.et, c2.et)), r"nope\.bsp.*does not exist")
    _assert_refused(tmp_path, _spice_job(ks, instrument="NO_SUCH_CAM", t=(c1.et, c2.et)),
                    r"instrument = 'NO_SUCH_CAM'.*frame SPICE knows")
    _assert_refused(tmp_path, _spice_job(ks, t=(c1.et, c2.et + 3600.0)), r"outside the kernels' coverage")


def test_crop_pair_with_different_cameras_is_refused(tmp_path):
    """The two crops are different windows of the scan (different principal points): one camera
    cannot hold both, so the job is refused naming the fix (the whole frames)."""
    text = _job_text().replace(f'image = "{A15}/AS15-M-0297_SML.png"\n', "").replace(
        f'image = "{A15}/AS15-M-0298_SML.png"\n', "")
    with pytest.raises(ConfigError, match="cameras differ.*whole frames"):
        parse_reconstruct_job(__import__("tomllib").loads(text), source="job.toml")


def test_isd_frame_needs_an_image_and_source_law_needs_sources(tmp_path):
    """An ISD holds no pixels (a frame with isd and no image is refused naming the fix), and
    attitude.law = 'source' without cubes / ISDs / SPICE is refused."""
    isd = DATA / "csm-frame-isds" / "clem_uvvis_isd.json"
    text = _job_text().replace(f'image = "{A15}/AS15-M-0297_SML.png"\ncube = "{A15}/AS15-M-0297_crop.cub"',
                               f'isd = "{isd}"')
    with pytest.raises(ConfigError, match="image"):
        parse_reconstruct_job(__import__("tomllib").loads(text), source="job.toml")
    plain = """
[camera]
focal_length_mm = 76.0
pixel_pitch_um = 100.0
image_size_px = [100, 100]
[[frames]]
name = "A"
image = "a.png"
[[frames]]
name = "B"
image = "b.png"
[trajectory]
s1_m = [1856e3, 0, 0]
d_m = [1856e3, 20e3, 0]
s2_m = [1856e3, 40e3, 0]
[attitude]
law = "source"
[planet]
name = "moon"
"""
    with pytest.raises(ConfigError, match="law = 'source'"):
        parse_reconstruct_job(__import__("tomllib").loads(plain), source="job.toml")


def test_cube_pixels_are_read_when_a_frame_has_no_image():
    """A frame with only cube = ... reads the cube's own pixels through GDAL's ISIS3 driver
    (500 x 500 float32, ISIS special pixels replaced, finite)."""
    from monostereo.io.jobfile import camera_from_config
    from monostereo.io.reconstruct_job import ReconstructJob
    from monostereo.io.reconstruct_inputs import read_frames, reconstruct_inputs

    job = ReconstructJob.model_validate({
        "camera": {"focal_length_mm": 76.054, "pixel_pitch_um": 79.88, "image_size_px": [500, 500]},
        "frames": [{"name": "A", "cube": str(A15 / "AS15-M-0297_crop.cub")},
                   {"name": "B", "cube": str(A15 / "AS15-M-0298_crop.cub")}],
        "trajectory": {"from_frames": True}, "planet": {"name": "moon"}})
    imgs = read_frames(reconstruct_inputs(job, camera_from_config(job.camera)))
    assert [i.shape for i in imgs] == [(500, 500), (500, 500)]
    assert all(np.all(np.isfinite(i)) and i.std() > 0 for i in imgs)


def test_d_frame_is_the_middle_cube():
    """job_0297_0299 (B/H 0.69) takes D from the cube of 0298 (trajectory.d_frame): D is that
    cube's position and time, and the two-body middle of 0297/0299 lies within 100 m of it (the
    archived trajectory is a smooth orbit)."""
    job = load_reconstruct_job(ROOT / "examples" / "apollo15" / "job_0297_0299.toml")
    c = read_isis_cube(A15 / "AS15-M-0298_crop.cub")
    assert np.abs(np.asarray(job.trajectory.d_m) - c.pose.position).max() < 1e-6
    assert abs(job.trajectory.times_s[1] - c.et) < 1e-6
    text = (ROOT / "examples" / "apollo15" / "job_0297_0299.toml").read_text()
    text = "\n".join(ln for ln in text.splitlines() if not ln.startswith("d_frame"))
    text = text.replace("../../data", str(DATA))
    mid = parse_reconstruct_job(__import__("tomllib").loads(text), source="job.toml")
    assert np.linalg.norm(np.asarray(mid.trajectory.d_m) - c.pose.position) < 100.0
