"""Scene files, the simulate pipeline stage and the ``monostereo simulate`` command.

References: the project's collinearity (``monostereo.project``) for the check points, the
scene file itself for the manifest, rasterio for the truth DEM read back, and the geometry
of the paper's velocity attitude (Gospodinov 2021, §2: between two frames the camera turns
only about Y, by the angle between the velocities).
"""

from __future__ import annotations

import csv
import json
import os

import numpy as np

import pytest
import rasterio
from affine import Affine
from typer.testing import CliRunner

from monostereo import project
from monostereo.cli.main import app
from monostereo.errors import ConfigError, InputError
from monostereo.geometry.angles import angle_between
from monostereo.io.raster import read_geotiff, read_image
from monostereo.geometry.rotation import axis_angle_from_rotation
from monostereo.io.scene_inputs import scene_spec
from monostereo.pipeline.simulate import (
    build_scene,
    load_manifest,
    run_scene,
    simulate_default,
)
from monostereo.io.scene import default_scene_toml, load_scene, parse_scene
from monostereo.simulate.terrain import jacksboro_dem
from monostereo.planet import local_tangent_crs
from monostereo.simulate.build import fixed_states, inertial_state_at_epoch
from monostereo.units import METRE

SMALL = 64


def small_scene(tmp_path, text=None, **replace):
    """The default scene at 64 px, 1 sample per pixel, 20 check points, edited by ``replace``."""
    text = default_scene_toml(size=SMALL) if text is None else text
    text = text.replace("samples_per_pixel = 4", "samples_per_pixel = 1").replace("count = 200", "count = 20")
    for old, new in replace.items():
        assert old.replace("__", " ") in text or old in text, old
        text = text.replace(old, new)
    path = tmp_path / "scene.toml"
    path.write_text(text)
    return path


def listing(folder):
    return sorted(os.listdir(folder))


def test_default_manifest_matches_the_truth(tmp_path):
    """The manifest's poses project the check points onto their recorded pixels; the truth DEM reads back."""
    m = simulate_default(tmp_path / "sim", size=96, render={"samples_per_pixel": 1}, check_points={"count": 20})
    assert listing(tmp_path) == ["sim"]  # no temporary folder left behind
    assert listing(tmp_path / "sim") == ["check_points.csv", "frame_01.png", "frame_02.png", "manifest.json", "products.json",
                                         "scene.toml", "stages", "truth_dem.tif"]  # stages: the records (--from)
    data = json.loads((tmp_path / "sim" / "manifest.json").read_text())
    assert data["schema"] == "monostereo.simulation/1" and data["product_frame"]["body"] == "Moon"
    tr = data["trajectory"]
    assert tr["base_to_height"] == pytest.approx(0.25, abs=1e-9)
    assert np.linalg.norm(np.subtract(tr["D_measured_m"], tr["D_m"])) < 0.1 * METRE
    assert data["footprint_overlap"] > 0.6
    cam, poses = m.camera(), m.poses()
    with open(m.check_points_path) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 20
    for k, pose in enumerate(poses):
        pts = [r for r in rows if r[f"col_{k + 1}"]]
        xyz = np.array([[float(r["X_m"]), float(r["Y_m"]), float(r["Z_m"])] for r in pts])
        cr = np.array([[float(r[f"col_{k + 1}"]), float(r[f"row_{k + 1}"])] for r in pts])
        assert np.abs(cam.pixel_from_photo(project(xyz, pose, cam)) - cr).max() < 1e-6
    # the same through Manifest.check_points() / read_images()
    cp = m.check_points()
    assert cp["xyz_fixed"].shape == (20, 3) and cp["colrow"].shape == (2, 20, 2)
    seen = np.isfinite(cp["colrow"][0, :, 0])
    assert np.abs(cam.pixel_from_photo(project(cp["xyz_fixed"][seen], poses[0], cam)) - cp["colrow"][0, seen]).max() < 1e-6
    assert [im.shape for im in m.read_images()] == [(96, 96), (96, 96)]
    # the truth DEM holds the rendered surface at the check points' (x, y)
    frame = m.product_frame()
    with rasterio.open(m.truth_dem_path) as ds:
        z = ds.read(1)
        tf = ds.transform
    for r in rows[:5]:
        x, y, zt = float(r["x_m"]), float(r["y_m"]), float(r["z_m"])
        c, rr = (x - tf.c) / tf.a - 0.5, (y - tf.f) / tf.e - 0.5
        j, i = int(np.floor(c)), int(np.floor(rr))
        u, v = c - j, rr - i
        zb = (z[i, j] * (1 - u) * (1 - v) + z[i, j + 1] * u * (1 - v) + z[i + 1, j] * (1 - u) * v
              + z[i + 1, j + 1] * u * v)
        assert zb == pytest.approx(zt, abs=1e-6)
        assert np.allclose(frame.local_from_fixed([float(r["X_m"]), float(r["Y_m"]), float(r["Z_m"])]),
                           [x, y, zt], atol=1e-6)
    # its CRS is the product frame's (monostereo.planet.local_tangent_crs)
    assert read_geotiff(m.truth_dem_path).crs == local_tangent_crs(frame)
    # the scene file written beside the output runs again
    again = load_scene(tmp_path / "sim" / "scene.toml")
    assert again.camera.image_size_px == (96, 96)


def test_velocity_frames_turn_only_about_camera_y():
    """Two velocity-attitude frames of the planar default orbit differ by a rotation about camera Y only,
    by the angle between the body-fixed velocities (the paper's tilt alpha, > 0 curving down)."""
    geom = build_scene(parse_scene(__import__("tomllib").loads(default_scene_toml(size=SMALL))))
    R1, R2 = geom.poses[0].rotation, geom.poses[1].rotation
    axis, angle = axis_angle_from_rotation(R1.T @ R2)
    v1, v2 = geom.velocities
    alpha = angle_between(v1, v2)
    assert np.allclose(axis, [0, 1, 0], atol=1e-9)
    assert angle == pytest.approx(alpha, abs=1e-12)
    assert angle == pytest.approx(geom.tilt, abs=1e-12)
    assert geom.tilt == pytest.approx(12.5e3 / (1737.4e3 + 50e3) * 0.999, rel=2e-3)  # about B / r


def test_geotiff_and_npz_dem_give_the_same_frames(tmp_path):
    """The jacksboro DEM read from a GeoTIFF and from .npz renders to the same bytes."""
    dem = jacksboro_dem().astype(np.int16)
    np.savez(tmp_path / "dem.npz", elevation=dem)
    with rasterio.open(tmp_path / "dem.tif", "w", driver="GTiff", width=dem.shape[1], height=dem.shape[0],
                       count=1, dtype="int16", crs="EPSG:4326",
                       transform=Affine(1 / 1200, 0.0, -84.41375, 0.0, -1 / 1200, 36.73291666666667)) as ds:
        ds.write(dem, 1)
    out = {}
    for ext in ("npz", "tif"):
        scene = small_scene(tmp_path, **{'dem = "default"': f'dem = "dem.{ext}"'})
        run_scene(scene, tmp_path / f"out_{ext}")
        out[ext] = [(tmp_path / f"out_{ext}" / f).read_bytes() for f in ("frame_01.png", "frame_02.png")]
    assert out["npz"] == out["tif"]


BAD = {
    "unknown key": ({"exposure_ms = 1.0": "exposure_ms = 1.0\nfocal_lenght_mm = 3.0"}, "camera.focal_lenght_mm"),
    "missing key": ({"focal_length_mm = 14.0": ""}, "camera.focal_length_mm"),
    "missing DEM": ({'dem = "default"': 'dem = "no_such_dem.tif"'}, "terrain.dem"),
    "camera looking away": ({'law = "velocity"': 'law = "velocity"\nmount_opk_deg = [180.0, 0.0, 0.0]'},
                            "looks away"),
    "frames see no terrain": ({"relief_scale = 3.0": "relief_scale = 3.0\ndem_spacing_m = 1.0"}, "sees no terrain"),
    "trajectory below the surface": ({"altitude_km = 50.0": "altitude_km = -2.0"}, "orbit.altitude_km"),
    "trajectory below the terrain": ({"altitude_km = 50.0": "altitude_km = 1.0"}, "below the top of the terrain"),
    "two orbits": ({"[attitude]": "[orbit.elements]\na_km = 1800.0\n[attitude]"}, "exactly one"),
    "bad samples": ({"samples_per_pixel = 4": "samples_per_pixel = 3"}, "samples_per_pixel"),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_bad_scene_is_one_config_error_and_writes_nothing(tmp_path, case):
    """Every bad scene raises one ConfigError naming the key or value, and leaves no output."""
    edits, expected = BAD[case]
    text = default_scene_toml(size=SMALL)
    for old, new in edits.items():
        assert old in text
        text = text.replace(old, new)
    (tmp_path / "scene.toml").write_text(text)
    with pytest.raises(ConfigError, match=expected.replace(".", r"\.").replace("[", r"\[")):
        run_scene(tmp_path / "scene.toml", tmp_path / "out")
    assert listing(tmp_path) == ["scene.toml"]


def test_cli_default_json_and_bad_scene_exit_code(tmp_path):
    """`monostereo simulate --default --json` prints the summary; a bad scene is one line and exit code 2."""
    runner = CliRunner()
    res = runner.invoke(app, ["simulate", "--default", "--out", str(tmp_path / "d"), "--size", "48", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["frames"] == ["frame_01.png", "frame_02.png"]
    assert summary["base_to_height"] == pytest.approx(0.25)
    # --default writes the commented default scene, which runs as it is
    assert "# monostereo default scene" in (tmp_path / "d" / "scene.toml").read_text()
    bad = small_scene(tmp_path, **{"[render]": "[render]\nbogus = 1"})
    res = runner.invoke(app, ["simulate", str(bad), "--out", str(tmp_path / "e")])
    assert res.exit_code == 2
    assert "render.bogus" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "e").exists()


def test_three_frames_sixteen_bit_and_seed(tmp_path):
    """Three frames (S1, Sm, S2), 16-bit TIFF output; the seed changes the noise and D's error only."""
    scene = small_scene(tmp_path, **{"count = 2": "count = 3", "bit_depth = 8": "bit_depth = 16"})
    a = run_scene(scene, tmp_path / "a", seed=1)
    b = run_scene(scene, tmp_path / "b", seed=2)
    assert [f["name"] for f in a.frames] == ["S1", "Sm", "S2"]
    assert [f["image"] for f in a.frames] == ["frame_01.tif", "frame_02.tif", "frame_03.tif"]
    assert read_image(a.image_paths[0]).dtype == np.uint16
    assert a.frames[1]["position_m"] == b.frames[1]["position_m"]
    assert a.data["trajectory"]["D_measured_m"] != b.data["trajectory"]["D_measured_m"]
    assert a.image_paths[0].read_bytes() != b.image_paths[0].read_bytes()
    # the middle frame is at the time of D
    assert a.frames[1]["position_m"] == pytest.approx(a.data["trajectory"]["D_m"], abs=1e-6)


def test_rerun_replaces_a_simulation_but_not_other_folders(tmp_path):
    """A previous simulation folder is replaced; a folder of other files is refused untouched."""
    scene = small_scene(tmp_path)
    run_scene(scene, tmp_path / "sim")
    run_scene(scene, tmp_path / "sim", seed=9)
    assert load_manifest(tmp_path / "sim").data["seed"] == 9
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("x")
    with pytest.raises(InputError, match="did not write"):
        run_scene(scene, other)
    assert listing(other) == ["keep.txt"]


def test_nadir_law_and_elements_orbit(tmp_path):
    """A Keplerian-elements orbit with nadir attitude: product frame under D, camera looking down."""
    text = default_scene_toml(size=SMALL).replace(
        "altitude_km = 50.0       # circular", "# altitude").replace("heading_deg = 90.0", "[orbit.elements]\na_km = 1787.4\ni_deg = 0.0")
    text = text.replace('law = "velocity"', 'law = "nadir"').replace("lat_deg = 0.0", "").replace("lon_deg = 0.0", "")
    geom = build_scene(parse_scene(__import__("tomllib").loads(text)))
    up = geom.frame.R_fixed_from_local[:, 2]
    assert geom.height == pytest.approx(50e3, abs=1e-3)
    d_dir = geom.d_true / np.linalg.norm(geom.d_true)
    assert np.allclose(up, d_dir, atol=1e-12)
    for pose in geom.poses:
        nadir = -pose.position / np.linalg.norm(pose.position)
        assert angle_between(pose.optical_axis, nadir) < 1e-9  # rad


def test_fixed_frame_state_on_mars_puts_the_product_frame_under_d(tmp_path):
    """A body-fixed state vector on Mars with explicit frame times: D is at the middle time and the
    product frame origin is under D (the nadir of the relative trajectory)."""
    text = """
[planet]
name = "mars"
[terrain]
albedo = 0.3
[orbit.state]
position_km = [3696.19, 0.0, 0.0]
velocity_km_s = [0.0, 0.0, 3.4]
frame = "fixed"
[camera]
focal_length_mm = 50.0
pixel_pitch_um = 20.0
image_size_px = [64, 48]
[frames]
times_s = [-2.0, 0.5, 3.0]
"""
    geom = build_scene(parse_scene(__import__("tomllib").loads(text)))
    assert geom.t_d == pytest.approx(0.5)
    up = geom.frame.R_fixed_from_local[:, 2]
    assert np.allclose(np.cross(up, geom.d_true), 0, atol=1e-6 * METRE)
    assert geom.height == pytest.approx(np.linalg.norm(geom.d_true) - 3396.19e3, abs=1e-6)
    # propagated back to t = 0 the body-fixed state is the one given
    r_i, v_i, key = inertial_state_at_epoch(geom.body, scene_spec(geom.scene).orbit, (None, None))
    r0, v0 = fixed_states(r_i, v_i, [0.0], geom.scene.orbit.epoch_s, geom.body)
    assert key == "orbit.state"
    assert np.allclose(r0[0], [3696.19e3, 0, 0], atol=1e-6 * METRE)
    assert np.allclose(v0[0], [0, 0, 3.4e3], atol=1e-9)


def test_table_law_reproduces_the_velocity_frames(tmp_path):
    """An attitude table (CSV t_s,qw,qx,qy,qz) sampled from the velocity law's own frames gives
    the same poses: the table law is wired through scene files (independent path: slerp of
    quaternions vs the velocity law's closed form)."""
    from monostereo.geometry.rotation import quaternion_from_rotation

    velocity = build_scene(load_scene(small_scene(tmp_path)))
    rows = ["t_s,qw,qx,qy,qz"] + [
        ",".join(f"{v:.17g}" for v in [t, *quaternion_from_rotation(p.rotation)])
        for t, p in zip(velocity.times, velocity.poses)
    ]
    (tmp_path / "attitude.csv").write_text("\n".join(rows) + "\n")
    table = build_scene(load_scene(small_scene(tmp_path, **{'law = "velocity"': 'law = "table"\ntable = "attitude.csv"'})))
    for a, b in zip(velocity.poses, table.poses):
        np.testing.assert_allclose(b.rotation, a.rotation, atol=1e-12)


def test_inertial_law_turns_with_the_body_rotation(tmp_path):
    """A camera held fixed in inertial space turns, in the body-fixed frame, by the body's rotation
    about its pole over the time between the frames (Moon: 2.6617e-6 rad/s, IAU WGCCRE 2015)."""
    from monostereo.planet import MOON

    path = small_scene(tmp_path, **{'law = "velocity"': 'law = "inertial"\ninertial_opk_deg = [0.0, 90.0, 0.0]'})
    text = path.read_text()
    geom = build_scene(parse_scene(__import__("tomllib").loads(text)))
    _, angle = axis_angle_from_rotation(geom.poses[0].rotation.T @ geom.poses[1].rotation)
    dt = geom.times[1] - geom.times[0]
    assert angle == pytest.approx(MOON.rotation_rate_rad_s * dt, rel=1e-9)


@pytest.mark.parametrize("replace,match", [
    ({'law = "velocity"': 'law = "inertial"'}, "inertial_opk_deg"),
    ({'law = "velocity"': 'law = "table"'}, "attitude.table"),
    ({'law = "velocity"': 'law = "table"\ntable = "missing.csv"'}, "does not exist"),
])
def test_bad_attitude_laws_name_the_key(tmp_path, replace, match):
    with pytest.raises(ConfigError, match=match):
        build_scene(load_scene(small_scene(tmp_path, **replace)))
