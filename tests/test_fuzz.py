"""Fuzzing the file readers (issue 11): job, scene and plan TOML, observation and ephemeris
CSVs, manifests, stage records.

Valid files (a real 64 px simulation, the job ``job-from-manifest`` writes for it, its
ephemeris, the default scene and plan) are mutated by hypothesis:

* *invalid* mutations (a boolean or NaN/inf for a number, a number for a boolean, an unknown
  key, a non-number in a numeric CSV cell, an edited stage record) must be refused with a
  :class:`monostereo.errors.MonostereoError` (zero silent acceptance);
* *arbitrary* mutations (any leaf replaced by any value, keys dropped, text truncated at any
  byte, re-encoded as UTF-16/Latin-1, a BOM) must either load or be refused with a
  MonostereoError (zero unhandled exceptions).

``make test`` runs a fast profile (MONOSTEREO_FUZZ_EXAMPLES, default 25 examples per
target); ``make fuzz`` runs 10 000 per target with hypothesis' statistics.
"""

from __future__ import annotations

import copy
import dataclasses
import io
import json
import math
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from monostereo.errors import MonostereoError

EXAMPLES = int(os.environ.get("MONOSTEREO_FUZZ_EXAMPLES", "25"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=EXAMPLES <= 100,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.data_too_large])


# ----------------------------------------------------------------------------------------
# valid bases
# ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def base(tmp_path_factory):
    from typer.testing import CliRunner

    from monostereo.cli.main import app
    from monostereo.pipeline.simulate import simulate_default
    from monostereo.io.scene import default_scene_toml

    root = tmp_path_factory.mktemp("fuzz")
    simulate_default(root / "sim", size=64, render={"samples_per_pixel": 1}, check_points={"count": 5})
    runner = CliRunner()
    for args in (["job-from-manifest", str(root / "sim"), "--out", str(root / "job.toml")],
                 ["job-from-manifest", str(root / "sim"), "--out", str(root / "eph.toml"), "--trajectory", "ephemeris"]):
        assert runner.invoke(app, args).exit_code == 0
    return {
        "root": root,
        "job": tomllib.loads((root / "job.toml").read_text()),
        "scene": tomllib.loads(default_scene_toml(size=64)),
        "plan": {"planet": {"name": "moon"}, "orbit": {"altitude_km": 100.0, "base_km": 10.0},
                 "camera": {"focal_length_mm": 100.0, "pixel_pitch_um": 7.0, "image_size_px": [4096, 4096]},
                 "trajectory": {"d_sigma_m": 0.01}, "study": {"trials": 0, "seed": 0}},
        "manifest": json.loads((root / "sim" / "manifest.json").read_text()),
        "ephemeris": (root / "eph_ephemeris.csv").read_text(),
        "observations": "point_id,frame,x_mm,y_mm\np1,S1,1.0,0.5\np1,S2,-2.0,0.5\np2,S1,-2.0,1.0\np2,S2,-4.0,1.0\n",
    }


def _leaves(d, path=()):
    """(path, value) of every scalar leaf and every list of scalars."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(d, list) and d and isinstance(d[0], dict):
        for i, v in enumerate(d):
            yield from _leaves(v, path + (i,))
    else:
        yield path, d


def _tables(d, path=()):
    if isinstance(d, dict):
        yield path
        for k, v in d.items():
            if isinstance(v, (dict, list)):
                yield from _tables(v, path + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            if isinstance(v, dict):
                yield from _tables(v, path + (i,))


def _get(d, path):
    for p in path:
        d = d[p]
    return d


def _set(d, path, value):
    d = copy.deepcopy(d)
    _get(d, path[:-1])[path[-1]] = value
    return d


def _numeric(v) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) or (
        isinstance(v, list) and v and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v))


_any_value = st.one_of(
    st.none(), st.booleans(), st.integers(-10**20, 10**20), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12), st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
    st.lists(st.integers(-5, 5), max_size=4), st.dictionaries(st.text(max_size=5), st.integers(), max_size=2))


@st.composite
def invalid_mutation(draw, data: dict, *, skip=()):
    """A change that makes a valid file invalid: bool/NaN/inf for a number, a number for a
    bool, an unknown key."""
    leaves = [(p, v) for p, v in _leaves(data) if not any(s in p for s in skip)]
    kind = draw(st.sampled_from(["number", "bool", "unknown"]))
    numbers = [(p, v) for p, v in leaves if _numeric(v)]
    bools = [(p, v) for p, v in leaves if isinstance(v, bool)]
    if kind == "number" and numbers:
        p, v = draw(st.sampled_from(numbers))
        bad = draw(st.sampled_from([True, False, math.nan, math.inf, -math.inf]))
        if isinstance(v, list):
            i = draw(st.integers(0, len(v) - 1))
            return _set(data, p, v[:i] + [bad] + v[i + 1:]), f"{'.'.join(map(str, p))}[{i}] = {bad!r}"
        return _set(data, p, bad), f"{'.'.join(map(str, p))} = {bad!r}"
    if kind == "bool" and bools:
        p, v = draw(st.sampled_from(bools))
        bad = draw(st.sampled_from([0, 1, 2, 0.5]))
        return _set(data, p, bad), f"{'.'.join(map(str, p))} = {bad!r}"
    tables = [t for t in _tables(data) if not any(s in t for s in skip)]
    t = draw(st.sampled_from(tables))
    d = copy.deepcopy(data)
    _get(d, t)["zz_no_such_key"] = 1.0
    return d, f"unknown key in {'.'.join(map(str, t)) or 'top level'}"


@st.composite
def arbitrary_mutation(draw, data: dict):
    d = copy.deepcopy(data)
    for _ in range(draw(st.integers(1, 3))):
        leaves = list(_leaves(d))
        if not leaves:
            break
        p, _ = draw(st.sampled_from(leaves))
        if not p:
            break
        if draw(st.booleans()):
            _get(d, p[:-1]).pop(p[-1]) if isinstance(_get(d, p[:-1]), dict) else None
        else:
            _get(d, p[:-1])[p[-1]] = draw(_any_value)
    return d


def _dumps(d) -> str | None:
    try:
        return tomli_w.dumps(d)
    except (TypeError, ValueError):
        return None  # not expressible in TOML (e.g. a None): not a file a user can have


@st.composite
def text_damage(draw, text: str) -> bytes:
    """Truncation at any byte, a re-encoding, a BOM, a flipped byte."""
    raw = text.encode("utf-8")
    kind = draw(st.sampled_from(["truncate", "utf16", "latin1", "bom", "flip", "nul"]))
    if kind == "truncate":
        return raw[: draw(st.integers(0, len(raw)))]
    if kind == "utf16":
        return text.encode("utf-16")
    if kind == "latin1":
        return (text + "# caf\xe9\n").encode("latin-1", errors="replace")
    if kind == "bom":
        return b"\xef\xbb\xbf" + raw
    if kind == "nul":
        i = draw(st.integers(0, len(raw)))
        return raw[:i] + b"\x00" + raw[i:]
    i = draw(st.integers(0, len(raw) - 1))
    return raw[:i] + bytes([raw[i] ^ draw(st.integers(1, 255))]) + raw[i + 1:]


def _refused(fn) -> bool:
    """True when fn() raises a MonostereoError; False when it returns; anything else fails."""
    try:
        fn()
    except MonostereoError:
        return True
    return False


# ----------------------------------------------------------------------------------------
# job TOML
# ----------------------------------------------------------------------------------------
def _parse_job(base, data):
    from monostereo.io.reconstruct_job import parse_reconstruct_job

    return parse_reconstruct_job(data, source="fuzz.toml", base_dir=base["root"])


@FUZZ
@given(data=st.data())
def test_fuzz_job_invalid_values_are_refused(base, data):
    d, what = data.draw(invalid_mutation(base["job"]))
    assert _refused(lambda: _parse_job(base, d)), f"accepted {what}"


@FUZZ
@given(data=st.data())
def test_fuzz_job_arbitrary_changes_load_or_are_refused(base, data):
    d = data.draw(arbitrary_mutation(base["job"]))
    _refused(lambda: _parse_job(base, d))


@FUZZ
@given(data=st.data())
def test_fuzz_job_file_damage_loads_or_is_refused(base, data, tmp_path_factory):
    from monostereo.io.reconstruct_job import load_reconstruct_job

    raw = data.draw(text_damage((base["root"] / "job.toml").read_text()))
    p = base["root"] / "damaged_job.toml"
    p.write_bytes(raw)
    _refused(lambda: load_reconstruct_job(p))


# ----------------------------------------------------------------------------------------
# scene and plan TOML
# ----------------------------------------------------------------------------------------
def _parse_scene(d):
    from monostereo.io.scene import parse_scene

    return parse_scene(d, source="fuzz-scene.toml")


@FUZZ
@given(data=st.data())
def test_fuzz_scene_invalid_values_are_refused(base, data):
    d, what = data.draw(invalid_mutation(base["scene"], skip=("albedo",)))
    assert _refused(lambda: _parse_scene(d)), f"accepted {what}"


@FUZZ
@given(data=st.data())
def test_fuzz_scene_arbitrary_changes_load_or_are_refused(base, data):
    _refused(lambda: _parse_scene(data.draw(arbitrary_mutation(base["scene"]))))


def _load_plan_text(base, raw: bytes):
    from monostereo.io.plan_file import load_plan

    p = base["root"] / "fuzz_plan.toml"
    p.write_bytes(raw)
    return load_plan(p)


@FUZZ
@given(data=st.data())
def test_fuzz_plan_invalid_values_are_refused(base, data):
    d, what = data.draw(invalid_mutation(base["plan"]))
    assert _refused(lambda: _load_plan_text(base, tomli_w.dumps(d).encode())), f"accepted {what}"


@FUZZ
@given(data=st.data())
def test_fuzz_plan_arbitrary_changes_and_damage_load_or_are_refused(base, data):
    text = _dumps(data.draw(arbitrary_mutation(base["plan"])))
    assume(text is not None)
    raw = data.draw(st.one_of(st.just(text.encode()), text_damage(text)))
    _refused(lambda: _load_plan_text(base, raw))


# ----------------------------------------------------------------------------------------
# observation and ephemeris CSVs
# ----------------------------------------------------------------------------------------
def _read_obs(base, raw: bytes):
    from monostereo.geometry.camera import Camera
    from monostereo.io.observations import read_observations

    p = base["root"] / "fuzz_obs.csv"
    p.write_bytes(raw)
    return read_observations(p, Camera(0.1, pixel_pitch=10e-6, image_size=(1000, 1000)), frames=["S1", "S2"])


_bad_number = st.sampled_from(["nan", "inf", "-inf", "abc", "", "0x10", "1e400", "1.0.0"])


@st.composite
def csv_invalid_cell(draw, text: str, first_numeric_col: int):
    lines = text.splitlines()
    row = draw(st.integers(1, len(lines) - 1))
    cells = lines[row].split(",")
    col = draw(st.integers(first_numeric_col, len(cells) - 1))
    cells[col] = draw(_bad_number)
    lines[row] = ",".join(cells)
    return ("\n".join(lines) + "\n").encode(), f"line {row + 1} column {col + 1} = {cells[col]!r}"


@FUZZ
@given(data=st.data())
def test_fuzz_observations_non_numbers_are_refused(base, data):
    raw, what = data.draw(csv_invalid_cell(base["observations"], 2))
    assert _refused(lambda: _read_obs(base, raw)), f"accepted {what}"


@FUZZ
@given(data=st.data())
def test_fuzz_observations_damage_loads_or_is_refused(base, data):
    _refused(lambda: _read_obs(base, data.draw(text_damage(base["observations"]))))


def _read_eph(base, raw: bytes):
    from monostereo.io.tables import read_ephemeris

    p = base["root"] / "fuzz_eph.csv"
    p.write_bytes(raw)
    return read_ephemeris(p)


@FUZZ
@given(data=st.data())
def test_fuzz_ephemeris_non_numbers_are_refused(base, data):
    raw, what = data.draw(csv_invalid_cell(base["ephemeris"], 0))
    assert _refused(lambda: _read_eph(base, raw)), f"accepted {what}"


@FUZZ
@given(data=st.data())
def test_fuzz_ephemeris_damage_loads_or_is_refused(base, data):
    _refused(lambda: _read_eph(base, data.draw(text_damage(base["ephemeris"]))))


# ----------------------------------------------------------------------------------------
# manifests (through job-from-manifest, the command that reads them)
# ----------------------------------------------------------------------------------------
@FUZZ
@given(data=st.data())
def test_fuzz_manifest_changes_and_damage_exit_0_or_2(base, data):
    from typer.testing import CliRunner

    from monostereo.cli.main import app

    man = data.draw(arbitrary_mutation(base["manifest"]))
    text = json.dumps(man)
    raw = data.draw(st.one_of(st.just(text.encode()), text_damage(text)))
    folder = base["root"] / "fuzz_sim"
    folder.mkdir(exist_ok=True)
    for f in ("frame_01.png", "frame_02.png", "truth_dem.tif", "check_points.csv"):
        if not (folder / f).exists():
            os.link(base["root"] / "sim" / f, folder / f)
    (folder / "manifest.json").write_bytes(raw)
    out = base["root"] / "fuzz_job.toml"
    r = CliRunner().invoke(app, ["job-from-manifest", str(folder), "--out", str(out), "--overwrite"])
    assert r.exit_code in (0, 2), (r.exit_code, repr(r.exception), r.output[-800:])
    assert "Traceback" not in r.output
    if r.exit_code == 2:
        assert len(r.stderr.strip().splitlines()) == 1


# ----------------------------------------------------------------------------------------
# stage records
# ----------------------------------------------------------------------------------------
@dataclasses.dataclass
class _Rec:
    xyz: np.ndarray
    flags: np.ndarray
    alpha: float
    method: str
    counts: dict


_REC = _Rec(np.linspace(0, 1, 30).reshape(10, 3), np.arange(10, dtype=np.uint8), 0.007, "circle", {"behind": 0})


def _same(a: _Rec, b: _Rec) -> bool:
    return (np.array_equal(a.xyz, b.xyz) and a.xyz.dtype == b.xyz.dtype and np.array_equal(a.flags, b.flags)
            and a.flags.dtype == b.flags.dtype and a.alpha == b.alpha and a.method == b.method and a.counts == b.counts)


@FUZZ
@given(which=st.sampled_from(["meta.json", "xyz.npy", "flags.npy"]), how=st.sampled_from(["flip", "truncate", "edit"]),
       pos=st.floats(0, 1), byte=st.integers(1, 255))
def test_fuzz_stage_records_changed_bytes_are_refused(tmp_path_factory, which, how, pos, byte):
    """A record loads only as it was written: any other bytes are refused (meta SHA-256,
    array CRC-32), or they load as the same record (a change JSON does not see)."""
    from monostereo.pipeline.stages import load_stage, save_stage

    out = tmp_path_factory.mktemp("rec")
    save_stage(out, 6, "intersect", _REC, inputs="digest")
    p = out / "stages" / "06_intersect" / which
    raw = bytearray(p.read_bytes())
    if how == "edit" and which == "meta.json":
        meta = json.loads(raw)
        meta["alpha"] = meta["alpha"] * (1 + pos) + 1e-9
        raw = bytearray(json.dumps(meta).encode())
    elif how == "truncate":
        raw = raw[: int(pos * (len(raw) - 1))]
    else:
        i = int(pos * (len(raw) - 1))
        raw[i] ^= byte
    p.write_bytes(bytes(raw))
    try:
        got = load_stage(out, 6, "intersect", _Rec)
    except MonostereoError:
        return
    assert _same(got, _REC), f"{how} of {which} at {pos:.3f} accepted as a different record"
