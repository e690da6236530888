"""Outputs that cannot be lost or mixed (issue 11): the output folder, stage records, seals.

References: the behaviour docs/robustness.md promises; flock(2) semantics (a lock is held
by an open file description, released when the process dies); SHA-256 from hashlib
(FIPS 180-4) checked against ``sha256sum``-style recomputation in the test.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from monostereo.errors import DataError, InputError
from monostereo.io.atomic import (LOCK_NAME, PRODUCTS_NAME, SWITCH_NAME, OutputFolder, check_output_file, is_sealed,
                                  read_products, seal_text)
from monostereo.pipeline.stages import inputs_digest, load_stage, recorded_inputs, save_stage


def _write(folder: OutputFolder, **files) -> None:
    for name, text in files.items():
        p = folder.run_dir / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)


def _listing(d) -> list[str]:
    return sorted(os.listdir(d))


def test_products_appear_together_with_their_sha256_and_run_id(tmp_path):
    """After commit: the files, products.json with each file's SHA-256 and bytes, the run id;
    no run folder, journal or lock left."""
    out = tmp_path / "out"
    with OutputFolder(out, command="simulate") as f:
        _write(f, **{"a.txt": "alpha", "sub/b.txt": "beta"})
        assert not (out / "a.txt").exists()  # nothing appears before the switch
        f.commit()
    assert _listing(out) == ["a.txt", PRODUCTS_NAME, "sub"]
    rec = read_products(out)
    assert rec["command"] == "simulate" and rec["run_id"] == f.run_id
    for rel, text in (("a.txt", "alpha"), ("sub/b.txt", "beta")):
        assert rec["files"][rel]["sha256"] == hashlib.sha256(text.encode()).hexdigest()
        assert rec["files"][rel]["bytes"] == len(text)


def test_a_digest_taken_when_written_is_reused_only_while_the_file_is_unchanged(tmp_path):
    """``OutputFolder.digest`` (a writer thread hashes its file once written): the commit takes
    that SHA-256 while the file's size and mtime are the same, and hashes a file again whose
    size or mtime moved since (hashlib recomputation of what is on disk)."""
    out = tmp_path / "out"
    with OutputFolder(out, command="reconstruct") as f:
        _write(f, **{"kept.txt": "alpha", "changed.txt": "one"})
        kept, changed = f.run_dir / "kept.txt", f.run_dir / "changed.txt"
        f.digest(kept)
        f.digest(changed)
        st = kept.stat()
        kept.write_text("ALPHA")  # same size; the mtime put back: the commit trusts the digest taken
        os.utime(kept, ns=(st.st_atime_ns, st.st_mtime_ns))
        changed.write_text("three")  # another size: hashed again
        f.commit()
    files = read_products(out)["files"]
    assert files["kept.txt"]["sha256"] == hashlib.sha256(b"alpha").hexdigest()
    assert files["changed.txt"]["sha256"] == hashlib.sha256(b"three").hexdigest()


def test_a_failed_run_leaves_the_previous_products_and_nothing_else(tmp_path):
    out = tmp_path / "out"
    with OutputFolder(out, command="simulate") as f:
        _write(f, **{"a.txt": "one"})
        f.commit()
    with pytest.raises(RuntimeError):
        with OutputFolder(out, command="simulate") as f:
            _write(f, **{"a.txt": "two"})
            raise RuntimeError("killed")
    assert _listing(out) == ["a.txt", PRODUCTS_NAME] and (out / "a.txt").read_text() == "one"


def test_a_failed_first_run_leaves_no_folder(tmp_path):
    with pytest.raises(RuntimeError):
        with OutputFolder(tmp_path / "new", command="simulate"):
            raise RuntimeError("bad input found late")
    assert not (tmp_path / "new").exists()


def test_a_rerun_replaces_its_own_products_and_removes_those_it_no_longer_writes(tmp_path):
    """No mixed set: a product of the previous run that this run does not write goes."""
    out = tmp_path / "out"
    with OutputFolder(out, command="reconstruct") as f:
        _write(f, **{"dem.tif": "100 m", "dem_lonlat.tif": "old"})
        f.commit()
    with OutputFolder(out, command="reconstruct") as f:
        _write(f, **{"dem.tif": "50 m"})
        f.commit()
    assert _listing(out) == ["dem.tif", PRODUCTS_NAME] and (out / "dem.tif").read_text() == "50 m"


def test_foreign_files_are_refused_and_overwrite_leaves_them_alone(tmp_path):
    """Issue 11 item 1: simulate deleted the user's job.toml, notes and subfolders."""
    out = tmp_path / "sim"
    with OutputFolder(out, command="simulate") as f:
        _write(f, **{"frame.png": "v1"})
        f.commit()
    (out / "job.toml").write_text("mine")
    (out / "notes").mkdir()
    (out / "notes" / "n.txt").write_text("mine too")
    with pytest.raises(InputError, match=r"job\.toml.*--overwrite"):
        OutputFolder(out, command="simulate").__enter__()
    assert (out / LOCK_NAME).exists() is False
    with OutputFolder(out, command="simulate", overwrite=True) as f:
        _write(f, **{"frame.png": "v2"})
        f.commit()
    assert (out / "job.toml").read_text() == "mine" and (out / "notes" / "n.txt").read_text() == "mine too"
    assert (out / "frame.png").read_text() == "v2"


def test_an_edited_product_counts_as_foreign(tmp_path):
    out = tmp_path / "out"
    with OutputFolder(out, command="simulate") as f:
        _write(f, **{"a.txt": "ours"})
        f.commit()
    (out / "a.txt").write_text("edited by the user")
    with pytest.raises(InputError, match="a.txt"):
        OutputFolder(out, command="simulate").__enter__()


def test_another_commands_folder_is_refused(tmp_path):
    out = tmp_path / "out"
    with OutputFolder(out, command="simulate") as f:
        _write(f, **{"a.txt": "ours"})
        f.commit()
    with pytest.raises(InputError, match="monostereo reconstruct did not write"):
        OutputFolder(out, command="reconstruct").__enter__()


def test_the_lock_refuses_a_second_run_naming_the_holder(tmp_path):
    """Issue 11 item 3: a second run on the same --out gets a refusal naming the first
    (pid, command); the lock goes with the holder even when it is killed (flock)."""
    out = tmp_path / "out"
    with OutputFolder(out, command="reconstruct"):
        with pytest.raises(InputError, match=rf"in use by monostereo reconstruct \(pid {os.getpid()}"):
            OutputFolder(out, command="reconstruct").__enter__()
    # a holder killed with -9 leaves its lock file, not its lock
    code = textwrap.dedent(f"""
        import os, signal
        from monostereo.io.atomic import OutputFolder
        f = OutputFolder({str(out)!r}, command="simulate").__enter__()
        (f.run_dir / "half.txt").write_text("half")
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    subprocess.run([sys.executable, "-c", code], check=False)
    assert (out / LOCK_NAME).exists() and any(p.startswith(".monostereo-run-") for p in os.listdir(out))
    with OutputFolder(out, command="simulate") as f:  # the rerun takes it and cleans up
        f.commit()
    assert _listing(out) == [PRODUCTS_NAME]


def test_a_switch_killed_halfway_is_finished_by_the_next_run(tmp_path):
    """The journal lists the entries; the next command on the folder moves the rest in."""
    out = tmp_path / "out"
    with OutputFolder(out, command="simulate") as f:
        _write(f, **{"a.txt": "1", "b.txt": "1"})
        f.commit()
    f = OutputFolder(out, command="simulate").__enter__()
    _write(f, **{"a.txt": "2", "b.txt": "2"})
    # what commit does up to the journal, then one move, then "kill -9"
    from monostereo.io.atomic import atomic_write_text

    files = {n: {"sha256": hashlib.sha256(b"2").hexdigest(), "bytes": 1} for n in ("a.txt", "b.txt")}
    atomic_write_text(f.run_dir / PRODUCTS_NAME, json.dumps({"command": "simulate", "run_id": f.run_id, "files": files}))
    atomic_write_text(out / SWITCH_NAME, json.dumps({"run": f.run_dir.name, "entries": ["a.txt", "b.txt"], "remove": []}))
    os.replace(f.run_dir / "a.txt", out / "a.txt")
    os.close(f._lock_fd)  # the process dies: the kernel drops the lock
    with OutputFolder(out, command="simulate") as g:
        assert (out / "b.txt").read_text() == "2" and read_products(out)["run_id"] == f.run_id
        g.commit()
    assert _listing(out) == [PRODUCTS_NAME]  # g wrote nothing: the finished set is now empty


def test_the_current_folder_and_files_are_refused(tmp_path, monkeypatch):
    (tmp_path / "x.txt").write_text("x")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match="current folder"):
        OutputFolder(".", command="simulate").__enter__()
    with pytest.raises(InputError, match="existing file"):
        OutputFolder("x.txt", command="simulate").__enter__()
    with pytest.raises(InputError, match="is a file, not a folder"):
        check_output_file("x.txt/y.csv")
    with pytest.raises(InputError, match="is a folder"):
        check_output_file(tmp_path)
    with pytest.raises(InputError, match="was not written by monostereo"):
        check_output_file("x.txt")
    assert check_output_file("x.txt", overwrite=True).name == "x.txt"
    assert not (tmp_path / "new").exists() and check_output_file("new/y.csv").name == "y.csv"
    assert not (tmp_path / "new").exists()  # nothing is created by the check


def test_a_sealed_file_is_ours_until_edited(tmp_path):
    p = tmp_path / "job.toml"
    p.write_text(seal_text("[camera]\nfocal_length_mm = 1.0\n", "job-from-manifest"))
    assert is_sealed(p, "job-from-manifest") and not is_sealed(p, "simulate")
    p.write_text(p.read_text().replace("1.0", "2.0"))
    assert not is_sealed(p, "job-from-manifest")


@dataclasses.dataclass
class _Rec:
    a: np.ndarray
    n: int
    note: str


def test_stage_records_refuse_an_edited_meta_and_keep_their_inputs_digest(tmp_path):
    """Issue 11 item 4: meta.json is checksummed (SHA-256) and carries the inputs' digest."""
    d = inputs_digest("tilt", {"trajectory": [1, 2, 3]}, "upstream")
    assert d == inputs_digest("tilt", {"trajectory": [1, 2, 3]}, "upstream")
    assert d != inputs_digest("tilt", {"trajectory": [1, 2, 4]}, "upstream")
    save_stage(tmp_path, 2, "tilt", _Rec(np.arange(3.0), 5, "x"), inputs=d)
    assert recorded_inputs(tmp_path, 2, "tilt") == d
    assert load_stage(tmp_path, 2, "tilt", _Rec).n == 5
    meta = tmp_path / "stages" / "02_tilt" / "meta.json"
    meta.write_text(meta.read_text().replace('"n": 5', '"n": 6'))
    with pytest.raises(DataError, match="SHA-256"):
        load_stage(tmp_path, 2, "tilt", _Rec)
    assert recorded_inputs(tmp_path, 2, "tilt") is None


def test_a_truncated_or_flipped_png_is_refused_at_load(tmp_path):
    """Issue 11 item 7: libpng reads a PNG without its last 52 bytes as noise; the chunk
    CRCs (PNG spec, ISO/IEC 15948 section 5.3) tell."""
    from monostereo.io.raster import read_image, write_image

    img = (np.random.default_rng(0).random((40, 50)) * 255).astype(np.uint8)
    write_image(tmp_path / "f.png", img)
    data = (tmp_path / "f.png").read_bytes()
    assert np.array_equal(read_image(tmp_path / "f.png"), img)
    (tmp_path / "t.png").write_bytes(data[:-52])
    with pytest.raises(DataError, match="truncated"):
        read_image(tmp_path / "t.png")
    flipped = bytearray(data)
    flipped[60] ^= 0x10
    (tmp_path / "c.png").write_bytes(bytes(flipped))
    with pytest.raises(DataError, match="CRC"):
        read_image(tmp_path / "c.png")


def test_strict_models_refuse_bool_as_number_and_number_as_bool():
    """Issue 11 item 9: focal_length_mm = true became f = 1 mm."""
    from monostereo.io.jobfile import CameraConfig
    from monostereo.io.plan_file import PlanStudyConfig
    from pydantic import ValidationError

    for bad in ({"focal_length_mm": True}, {"focal_length_mm": float("nan")}, {"focal_length_mm": float("inf")}):
        with pytest.raises(ValidationError):
            CameraConfig(**bad)
    with pytest.raises(ValidationError):
        PlanStudyConfig(seed=-1)
    assert PlanStudyConfig(trials=0).trials == 0
    with pytest.raises(ValidationError):
        PlanStudyConfig(trials=50)
    with pytest.raises(ValidationError):
        PlanStudyConfig(trials=True)
