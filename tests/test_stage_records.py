"""Stage records on disk (``pipeline.stages``): arrays made on disk as a stage computes them
(``RecordArrays``), moved into the record with their CRC-32, read back memory-mapped, and
read chunk by chunk with their pages released, so that a pass over a record larger than the
chunk keeps one chunk resident.

References: ``zlib.crc32`` over the arrays' bytes (the record format's checksum); numpy's own
indexing and ``np.median`` for the chunked reads and the chunked median; the kernel's count of
this process's resident file pages (``RssFile`` in ``/proc/self/status``) for the memory.
"""

from __future__ import annotations

import json
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from monostereo.errors import DataError
from monostereo.pipeline import stages
from monostereo.pipeline.stages import (RecordArrays, chunked_median, gather, load_stage, release, released_chunks,
                                        rows, save_stage)


@dataclass
class _Rec:
    xyz: np.ndarray
    flags: np.ndarray
    small: np.ndarray
    note: str = ""


def _rss_file_kib() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("RssFile:"):
            return int(line.split()[1])
    raise AssertionError("no RssFile in /proc/self/status")


def test_arrays_made_on_disk_are_moved_into_the_record_with_their_crc(tmp_path, monkeypatch):
    monkeypatch.setattr(stages, "MMAP_MIN_BYTES", 1024)  # so that the test's arrays are read memory-mapped
    arrays = RecordArrays(tmp_path, 6, "intersect")
    xyz, flags = arrays.empty("xyz", (5000, 3)), arrays.empty("flags", 5000, np.int32)
    want = np.random.default_rng(0).normal(size=(5000, 3))
    for s in released_chunks(5000, 777, arrays):
        xyz[s], flags[s] = want[s], np.arange(s.start, s.stop) % 3
    rec = _Rec(xyz, flags, np.arange(4.0), "n")
    d = save_stage(tmp_path, 6, "intersect", rec, inputs="d")
    assert not (tmp_path / "stages" / ".06_intersect.arrays").exists()  # moved in, scratch removed
    meta = json.loads((d / "meta.json").read_text())
    assert meta["_crc32"]["xyz"] == zlib.crc32(want.tobytes())
    assert meta["_crc32"]["flags"] == zlib.crc32((np.arange(5000) % 3).astype(np.int32).tobytes())
    got = load_stage(tmp_path, 6, "intersect", _Rec)
    assert isinstance(got.xyz, np.memmap) and not isinstance(got.small, np.memmap)
    np.testing.assert_array_equal(got.xyz, want)
    np.testing.assert_array_equal(rec.xyz, want)  # the stage's own map still reads the moved file
    # one flipped byte in a memory-mapped array is refused, naming --from
    raw = bytearray((d / "xyz.npy").read_bytes())
    raw[-5] ^= 0xFF
    (d / "xyz.npy").write_bytes(bytes(raw))
    with pytest.raises(DataError, match=r"CRC-32.*--from 6"):
        load_stage(tmp_path, 6, "intersect", _Rec)
    # a truncated one too
    (d / "xyz.npy").write_bytes(bytes(raw[:-800]))
    with pytest.raises(DataError, match=r"--from 6"):
        load_stage(tmp_path, 6, "intersect", _Rec)


def test_without_a_folder_the_arrays_are_in_memory():
    a = RecordArrays(None, 5, "dense").empty("colrow1", (3, 2))
    assert type(a) is np.ndarray and a.shape == (3, 2)
    assert type(RecordArrays(None, 5, "dense").empty("c", 0)) is np.ndarray


def test_rows_and_gather_read_what_numpy_indexing_reads(tmp_path):
    a = np.lib.format.open_memmap(tmp_path / "a.npy", mode="w+", dtype=np.float64, shape=(10_000, 2))
    a[:] = np.arange(20_000.0).reshape(10_000, 2)
    ref = np.array(a)
    idx = np.sort(np.random.default_rng(1).choice(10_000, 300, replace=False))
    np.testing.assert_array_equal(rows(a, slice(17, 9000)), ref[17:9000])
    assert type(rows(a, slice(0, 3))) is np.ndarray
    np.testing.assert_array_equal(gather(a, idx), ref[idx])
    shuffled = np.random.default_rng(2).permutation(idx)
    np.testing.assert_array_equal(gather(a, shuffled), ref[shuffled])
    np.testing.assert_array_equal(gather(a[:, 1], idx), ref[idx, 1])  # a column (a view of the map)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RssFile is Linux's")
def test_a_pass_in_released_chunks_keeps_one_chunk_of_a_mapped_record_resident(tmp_path):
    """A 256 MiB record read whole through its map adds ~256 MiB of file pages to the resident
    set (the control); read in chunks of 8 MiB with their pages released, at most a few chunks."""
    n = 32 * 2**20  # float64: 256 MiB
    path = tmp_path / "big.npy"
    w = np.lib.format.open_memmap(path, mode="w+", dtype=np.float64, shape=(n,))
    for s in released_chunks(n, 2**20, w):
        w[s] = 1.0
    del w
    a = np.load(path, mmap_mode="r")
    base = _rss_file_kib()
    total = 0.0
    for s in released_chunks(n, 2**20, a):
        total += float(rows(a, s).sum())
    assert total == n
    assert _rss_file_kib() - base < 32 * 1024  # KiB: well under the record's 256 MiB
    assert float(a.sum()) == n  # the control: the whole map resident
    assert _rss_file_kib() - base > 200 * 1024
    release(a)
    assert _rss_file_kib() - base < 32 * 1024


def test_the_chunked_median_is_numpys():
    rng = np.random.default_rng(3)
    cases = [rng.normal(size=10_001), rng.normal(size=10_000), rng.integers(0, 4, 5000).astype(float),
             np.full(3000, 0.25), np.r_[rng.exponential(size=4000) * 1e-12 + 1.0, [np.nan] * 7, -np.inf, np.inf],
             np.r_[[np.nan] * 5, 2.0]]
    for a in cases:
        for chunk in (1, 7, 100, 1 << 20):
            assert chunked_median(a, chunk=chunk) == float(np.median(a[np.isfinite(a)]))
    assert np.isnan(chunked_median(np.array([np.nan, np.inf])))


def test_the_budget_sample_chunk_by_chunk_is_budget_samples(tmp_path):
    """``pipeline.reconstruct._budget_sample`` (the report stage's, on memory-mapped records)
    gives the points of ``budget.points.budget_sample`` exactly, for chunks that do not divide
    the points, with bad points (flags, NaN) among them."""
    from monostereo.budget.points import budget_sample
    from monostereo.pipeline.reconstruct import _budget_sample
    from monostereo.planet.product_frame import ProductFrame

    rng = np.random.default_rng(4)
    n = 20_011
    xyz = rng.normal(size=(n, 3)) * [500.0, 800.0, 50.0] + [1.0e6, 2.0e5, 1.7e6]
    xyz[rng.choice(n, 50, replace=False)] = np.nan
    flags = np.where(rng.random(n) < 0.1, 4, 0).astype(np.int32)
    arrays = RecordArrays(tmp_path, 6, "intersect")
    mx, mf = arrays.empty("xyz", (n, 3)), arrays.empty("flags", n, np.int32)
    mx[:], mf[:] = xyz, flags
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    pf = ProductFrame.__new__(ProductFrame)
    object.__setattr__(pf, "origin", np.array([1.0e6, 2.0e5, 1.7e6]))
    object.__setattr__(pf, "R_object_from_local", R)

    @dataclass
    class Inter:
        xyz: np.ndarray
        flags: np.ndarray

    want = budget_sample(xyz, flags, pf.origin, R)
    for chunk in (997, 1 << 20):
        got = _budget_sample(Inter(mx, mf), pf, tmp_path, chunk=chunk)
        np.testing.assert_array_equal(got, want)
