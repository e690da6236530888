"""The shared ``[camera]``, ``[planet]``, ``[attitude]`` models and the trajectory tables.

Reference: the file formats of docs/conventions.md ("One key table") and the CSV formats of
docs/reconstruction.md; the round trips write TOML with tomli_w and read it with the standard
library's tomllib (an independent reader), CSV with :mod:`monostereo.io.tables`.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import tomllib

import numpy as np
import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel
from typer.testing import CliRunner

import monostereo
from monostereo.cli.main import app
from monostereo.errors import ConfigError, InputError, RenamedKeyError
from monostereo.io.config_models import (
    AttitudeConfig,
    CameraConfig,
    JobAttitudeConfig,
    PlanetConfig,
    SceneCameraConfig,
)
from monostereo.io.reconstruct_job import ReconstructJob, parse_reconstruct_job
from monostereo.io.scene import SceneConfig, default_scene_toml, parse_scene
from monostereo.io.strip_job import StripJob, parse_strip_job
from monostereo.io.tables import read_attitude_table, read_ephemeris, write_attitude_table, write_ephemeris
from monostereo.orbit import AttitudeTable, Ephemeris
from monostereo.strict import StrictModel

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
positive = st.floats(1e-3, 1e4, allow_nan=False, allow_infinity=False)
angle = st.floats(-180.0, 180.0, allow_nan=False)
vec3 = st.tuples(angle, angle, angle)


def _toml_round_trip(model: StrictModel) -> StrictModel:
    """Write the model as a TOML table (None left out, as a user would) and read it back."""
    text = tomli_w.dumps({"t": model.model_dump(mode="json", exclude_none=True)})
    return type(model).model_validate(tomllib.loads(text)["t"])


cameras = st.builds(
    CameraConfig,
    focal_length_mm=positive,
    principal_point_mm=st.tuples(finite, finite),
    pixel_pitch_um=st.none() | positive | st.tuples(positive, positive),
    image_size_px=st.none() | st.tuples(st.integers(1, 20000), st.integers(1, 20000)),
    focal_length_y_mm=st.none() | positive,
    distortion=st.fixed_dictionaries({k: st.floats(-1, 1) for k in ("k1", "k2", "k3", "p1", "p2")}),
)
scene_cameras = st.builds(
    SceneCameraConfig,
    focal_length_mm=positive,
    pixel_pitch_um=positive,
    image_size_px=st.tuples(st.integers(8, 4096), st.integers(8, 4096)),
    exposure_ms=positive,
)
planets = st.builds(
    PlanetConfig,
    name=st.sampled_from(["moon", "mars", "earth"]),
    lat_deg=st.none() | st.floats(-90, 90),
    lon_deg=st.none() | st.floats(-360, 360),
    h_m=finite,
)


@st.composite
def attitudes(draw, cls):
    laws = ("follow", "velocity", "nadir", "inertial", "table", "source") if cls is JobAttitudeConfig else (
        "velocity", "nadir", "inertial", "table")
    law = draw(st.sampled_from(laws))
    keys = {"law": law}
    if law != "follow":
        keys["mount_opk_deg"] = draw(vec3)
    if law == "inertial":
        keys["inertial_opk_deg"] = draw(vec3)
    if law == "table":
        keys["table"] = draw(st.sampled_from(["attitude.csv", "a b/att.csv"]))
        keys["table_frame"] = draw(st.sampled_from(["fixed", "inertial"]))
    if cls is JobAttitudeConfig:
        keys["sigma_deg"] = draw(st.floats(1e-6, 10) | st.tuples(*[st.floats(1e-6, 10)] * 3))
        keys["mount_sigma_deg"] = draw(st.none() | st.floats(0, 10))
    return cls(**keys)


@settings(max_examples=60, deadline=None)
@given(model=cameras | scene_cameras | planets | attitudes(AttitudeConfig) | attitudes(JobAttitudeConfig))
def test_shared_models_toml_round_trip(model):
    """write -> read gives the same model, for every shared table (TOML by tomli_w / tomllib)."""
    assert _toml_round_trip(model) == model


def test_one_model_per_table_in_every_file_format():
    """A scene, a two-frame job and a strip job hold the same classes for [camera], [planet]
    and [attitude] (a scene's camera and a job's attitude only add fields to them)."""
    for model in (SceneConfig, ReconstructJob, StripJob):
        fields = model.model_fields
        cam = fields["camera"].annotation
        assert CameraConfig in (cam, *getattr(cam, "__args__", ())) or issubclass(cam, CameraConfig), model
        planet = fields["planet"].annotation
        assert PlanetConfig in (planet, *getattr(planet, "__args__", ())), model
    assert issubclass(SceneCameraConfig, CameraConfig) and issubclass(JobAttitudeConfig, AttitudeConfig)
    assert set(CameraConfig.model_fields) < set(SceneCameraConfig.model_fields)
    assert set(AttitudeConfig.model_fields) < set(JobAttitudeConfig.model_fields)
    # the default scene's tables read as a job's
    scene = tomllib.loads(default_scene_toml(size=64))
    cam = dict(scene["camera"])
    cam.pop("exposure_ms")
    assert CameraConfig.model_validate(cam).pixel_pitch_um == parse_scene(scene).camera.pixel_pitch_um
    assert PlanetConfig.model_validate(scene["planet"]).name == parse_scene(scene).planet.name == "moon"


def test_every_file_model_derives_from_strict_model_directly():
    """No private bases (_Strict, _Model) left: every pydantic model of monostereo is a StrictModel."""
    bad = []
    for info in pkgutil.walk_packages(monostereo.__path__, "monostereo."):
        if info.name.startswith("monostereo.cli"):
            continue
        mod = importlib.import_module(info.name)
        for name, obj in vars(mod).items():
            if inspect.isclass(obj) and issubclass(obj, BaseModel) and obj.__module__ == info.name:
                if not issubclass(obj, StrictModel) or name in ("_Strict", "_Model"):
                    bad.append(f"{info.name}.{name}")
    assert not bad


# --------------------------------------------------------------------------- old spellings
def _job(**over) -> dict:
    job = {
        "camera": {"focal_length_mm": 14.0, "pixel_pitch_um": 10.0, "image_size_px": [256, 256]},
        "frames": [{"name": "S1", "image": "a.png", "time_s": 0.0}, {"name": "S2", "image": "b.png", "time_s": 10.0}],
        "trajectory": {"s1_m": [0, 0, 1.8e6], "d_m": [1e3, 0, 1.8e6], "s2_m": [2e3, 0, 1.8e6]},
        "planet": {"name": "moon"},
    }
    job.update(over)
    return job


def _scene(**over) -> dict:
    data = tomllib.loads(default_scene_toml(size=64))
    for table, keys in over.items():
        data[table] = {**data[table], **keys}
    return data


OLD = {
    "scene camera.mount_opk_deg": (lambda: parse_scene(_scene(camera={"mount_opk_deg": [0.0, 3.0, 0.0]})),
                                   "camera.mount_opk_deg", "attitude.mount_opk_deg", "move it to the [attitude] table"),
    "scene planet.body": (lambda: parse_scene(_scene(planet={"body": "mars"})), "planet.body", "planet.name",
                          "rename the key"),
    "job planet.body": (lambda: parse_reconstruct_job(_job(planet={"body": "moon"})), "planet.body", "planet.name",
                        "rename the key"),
    "strip job planet.body": (
        lambda: parse_strip_job(_job(planet={"body": "moon"}, attitude={"law": "velocity"},
                                     frames=[{"name": f"F{k}", "position_m": [0, 0, 1.8e6], "time_s": float(k)}
                                             for k in range(3)])),
        "planet.body", "planet.name", "rename the key"),
}


@pytest.mark.parametrize("case", list(OLD), ids=list(OLD))
def test_old_spelling_names_the_new_key(case):
    """Each old spelling is a RenamedKeyError (a ConfigError) naming the old key, the new key and the fix."""
    load, old, new, fix = OLD[case]
    with pytest.raises(RenamedKeyError) as info:
        load()
    assert isinstance(info.value, ConfigError)
    assert (info.value.old, info.value.new) == (old, new)
    msg = str(info.value)
    assert f"'{old}' is now '{new}'" in msg and fix in msg and "\n" not in msg


def test_old_spelling_is_one_line_and_exit_2_from_the_cli(tmp_path):
    """``monostereo simulate`` of a scene with ``camera.mount_opk_deg``: exit 2, one line naming the new key."""
    text = default_scene_toml(size=64).replace("exposure_ms = 1.0", "exposure_ms = 1.0\nmount_opk_deg = [0.0, 3.0, 0.0]")
    (tmp_path / "scene.toml").write_text(text, encoding="utf-8")
    res = CliRunner().invoke(app, ["simulate", str(tmp_path / "scene.toml"), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2, res.output
    assert res.stderr.strip().count("\n") == 0
    assert "'camera.mount_opk_deg' is now 'attitude.mount_opk_deg'" in res.stderr
    assert not (tmp_path / "out").exists()


def test_a_mount_in_a_job_camera_is_an_unknown_key():
    """Only a scene ever had ``camera.mount_opk_deg``: in a job's [camera] (which is exactly the
    Camera) it is an unknown key, as in an intersection job that has no [attitude]."""
    with pytest.raises(ConfigError, match="unknown key 'camera.mount_opk_deg'") as info:
        parse_reconstruct_job(_job(camera={**_job()["camera"], "mount_opk_deg": [1.0, 0.0, 0.0]}))
    assert not isinstance(info.value, RenamedKeyError)


def test_the_mount_of_a_scene_and_a_job_is_the_same_key():
    """``attitude.mount_opk_deg`` reads in a scene and in a job; 'follow' (no mount) refuses it."""
    assert parse_scene(_scene(attitude={"mount_opk_deg": [1.0, 3.0, 0.0]})).attitude.mount_opk_deg == (1.0, 3.0, 0.0)
    job = parse_reconstruct_job(_job(attitude={"law": "nadir", "mount_opk_deg": [1.0, 3.0, 0.0]}))
    assert job.attitude.mount_opk_deg == (1.0, 3.0, 0.0)
    with pytest.raises(ConfigError, match="mount_opk_deg needs a law other than 'follow'"):
        parse_reconstruct_job(_job(attitude={"mount_opk_deg": [1.0, 3.0, 0.0]}))
    with pytest.raises(ConfigError, match="attitude.law"):  # a scene flies a law: 'follow' is a job's model
        parse_scene(_scene(attitude={"law": "follow"}))


def test_job_origin_defaults_to_zero_and_scene_origin_to_none():
    """A job's [planet] without lat/lon is the origin (0, 0) (as before); a scene's stays None (under D)."""
    job = parse_reconstruct_job(_job(planet={"name": "moon"}))
    assert (job.planet.lat_deg, job.planet.lon_deg, job.planet.h_m) == (0.0, 0.0, 0.0)
    data = _scene()
    data["planet"] = {"name": "moon"}
    assert parse_scene(data).planet.lat_deg is None
    with pytest.raises(ConfigError, match="planet.h_m"):
        parse_scene(_scene(planet={"h_m": 10.0}))


# --------------------------------------------------------------------------- the CSV tables
times = st.lists(st.floats(-1e7, 1e7, allow_nan=False), min_size=2, max_size=12, unique=True).map(sorted)


@settings(max_examples=40, deadline=None)
@given(t=times, data=st.data())
def test_ephemeris_csv_round_trip(tmp_path_factory, t, data):
    """write_ephemeris -> read_ephemeris gives the same arrays bit for bit (repr of every float)."""
    n = len(t)
    r = np.array(data.draw(st.lists(st.tuples(finite, finite, finite), min_size=n, max_size=n)))
    v = data.draw(st.none() | st.lists(st.tuples(finite, finite, finite), min_size=n, max_size=n))
    eph = Ephemeris(t, r, None if v is None else np.array(v))
    path = tmp_path_factory.mktemp("eph") / "orbit.csv"
    write_ephemeris(eph, path)
    back = read_ephemeris(path)
    np.testing.assert_array_equal(back.t_s, eph.t_s)
    np.testing.assert_array_equal(back.r_m, eph.r_m)
    assert back.method == eph.method
    if v is not None:
        np.testing.assert_array_equal(back.v_m_s, eph.v_m_s)


@settings(max_examples=40, deadline=None)
@given(t=times, data=st.data())
def test_attitude_table_csv_round_trip(tmp_path_factory, t, data):
    """write_attitude_table -> read_attitude_table gives the same unit quaternions (to 1e-15)."""
    n = len(t)
    q = np.array(data.draw(st.lists(st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda x: sum(c * c for c in x) > 1e-3),
                                    min_size=n, max_size=n)))
    table = AttitudeTable(t, q, data.draw(st.sampled_from(["fixed", "inertial"])))
    path = tmp_path_factory.mktemp("att") / "attitude.csv"
    write_attitude_table(table, path)
    back = read_attitude_table(path, frame=table.frame)
    np.testing.assert_array_equal(back.t_s, table.t_s)
    np.testing.assert_allclose(back.quaternions_wxyz, table.quaternions_wxyz, rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    "text, needle",
    [
        ("t,qw,qx,qy,qz\n0,1,0,0,0\n1,1,0,0,0\n", "header"),
        ("t_s,qw,qx,qy,qz\n0,1,0,0,0\n", "at least 2 rows"),
        ("t_s,qw,qx,qy,qz\n0,1,0,0,0\n1,1,0,0\n", "4 values, expected 5"),
        ("t_s,qw,qx,qy,qz\n0,1,0,0,0\n1,a,0,0,0\n", "non-number"),
        ("t_s,qw,qx,qy,qz\n1,1,0,0,0\n0,1,0,0,0\n", "not strictly increasing"),
        ("t_s,qw,qx,qy,qz\n0,1,0,0,0\n1,0,0,0,0\n", "zero or non-finite quaternion"),
        ("\ufeff# an attitude table\nt_s,qw,qx,qy,qz\n\n0,1,0,0,0\n1,1,0,0,0\n", None),
    ],
)
def test_attitude_table_csv_errors_name_the_file_and_line(tmp_path, text, needle):
    """Every bad table is one InputError naming the file (and the line where there is one); a
    BOM, comments and blank lines are accepted."""
    path = tmp_path / "attitude.csv"
    path.write_text(text, encoding="utf-8")
    if needle is None:
        assert read_attitude_table(path).t_s.tolist() == [0.0, 1.0]
        return
    with pytest.raises(InputError, match=needle) as info:
        read_attitude_table(path)
    assert str(path) in str(info.value)
