"""The dense stage on tiles: a memory budget sets the tile size, tiles run in process or on a
real dask.distributed LocalCluster (2 worker processes) with the same products bit for bit,
a run killed (SIGKILL) inside the dense stage resumes with only its unfinished tiles, and a
budget that cannot hold one tile is refused before any stage.

References: the untiled run of the same job (the DEM of a tiled run is compared with it cell by
cell, in metres against the cells' predicted sigma); OpenCV's StereoSGBM inside both; the
default simulated scene (docs/simulation.md) at 320 px.
"""

from __future__ import annotations

import hashlib
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rasterio

from monostereo.errors import ConfigError
from monostereo.pipeline.demo import write_job_from_manifest
from monostereo.pipeline.reconstruct import reconstruct
from monostereo.pipeline.simulate import simulate_default

SIZE = 320
#: 3 x 3 tiles of the 320 px pair on a 2-core machine (2 x 2 on one core)
TILED_GB = 0.055
PRODUCTS = ("dem.tif", "dem_sigma.tif", "dem_count.tif", "cloud.las", "cloud.ply")


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _dem(path: Path) -> np.ndarray:
    with rasterio.open(path) as ds:
        return ds.read(1, masked=True).filled(np.nan).astype(float)


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiles")
    m = simulate_default(root / "sim", size=SIZE, seed=3)
    return write_job_from_manifest(m, root / "job.toml")


@pytest.fixture(scope="module")
def untiled(job, tmp_path_factory):
    out = tmp_path_factory.mktemp("untiled") / "out"
    return out, reconstruct(job, out)


@pytest.fixture(scope="module")
def tiled(job, tmp_path_factory):
    out = tmp_path_factory.mktemp("tiled") / "out"
    return out, reconstruct(job, out, memory_gb=TILED_GB)


def test_the_default_budget_matches_the_pair_as_one_tile(untiled):
    tiles = untiled[1].records["dense"].tiles
    assert tiles["count"] == 1 and tiles["run"] == 1 and tiles["executor"] == "in process"
    assert set(untiled[1].summary["dense_tiles"]) == {"count", "core_px", "margin_px", "memory_gb"}


@pytest.mark.slow
def test_a_tiled_dem_equals_the_untiled_one_within_its_seams(untiled, tiled):
    """Tiles see the whole pair's grey stretch and 96 px of context; what differs at the seams
    is SGBM's path aggregation and the left-right check's narrowed range. The DEM cells then
    agree to a small fraction of their own predicted sigma: the median difference is 0 to
    1e-3 m, 99 % of the cells agree within 0.5 sigma, and the RMSE against the truth moves by
    less than 2 %."""
    t = tiled[1].summary
    assert t["dense_tiles"]["count"] >= 4
    a, b = _dem(untiled[0] / "dem.tif"), _dem(tiled[0] / "dem.tif")
    sig = _dem(untiled[0] / "dem_sigma.tif")
    assert a.shape == b.shape
    both = np.isfinite(a) & np.isfinite(b) & np.isfinite(sig)
    assert both.sum() > 0.95 * np.isfinite(a).sum()
    d = np.abs(a - b)[both]
    assert np.median(d) < 1e-3
    assert np.mean(d > 0.5 * sig[both]) < 0.01
    ru, rt = untiled[1].summary["evaluation"]["dem"]["rmse"], t["evaluation"]["dem"]["rmse"]
    assert abs(rt - ru) < 0.02 * ru
    n_u, n_t = untiled[1].summary["dense_matches"], t["dense_matches"]
    assert abs(n_t - n_u) < 0.002 * n_u


@pytest.mark.slow
def test_two_dask_workers_give_the_in_process_products_bit_for_bit(job, tiled, tmp_path):
    """A real LocalCluster of 2 worker processes runs the same tiles: every product file has
    the same SHA-256 as the in-process tiled run's."""
    out = tmp_path / "dask"
    seen = []
    res = reconstruct(job, out, memory_gb=TILED_GB, workers=2, progress=seen.append)
    info = res.records["dense"].tiles
    assert info["executor"].startswith("dask.distributed") and info["count"] == tiled[1].summary["dense_tiles"]["count"]
    items = [e for e in seen if e.stage == "dense" and e.kind == "item"]  # the one progress protocol
    assert items[-1].done == items[-1].items == info["count"]
    assert any(e.kind == "message" and "dask dashboard: http" in e.message for e in seen)
    for f in PRODUCTS:
        assert _sha(out / f) == _sha(tiled[0] / f), f
    assert res.summary["dense_tiles"] == tiled[1].summary["dense_tiles"]


def test_a_budget_that_cannot_hold_one_tile_is_refused_before_any_stage(job, tmp_path):
    out = tmp_path / "small"
    with pytest.raises(ConfigError, match=r"--memory-gb 0.001: .* needs at least [\d.]+ GB.*raise --memory-gb to"):
        reconstruct(job, out, memory_gb=0.001)
    assert not (out / "stages").exists()
    with pytest.raises(ConfigError, match="--workers 0"):
        reconstruct(job, tmp_path / "w0", workers=0)
    with pytest.raises(ConfigError, match="--scheduler"):
        reconstruct(job, tmp_path / "s0", scheduler="localhost")


@pytest.mark.slow
def test_kill9_in_the_dense_stage_then_from_5_reruns_only_the_unfinished_tiles(job, tiled, tmp_path):
    """The CLI is killed (SIGKILL) once some tiles are on disk; ``--from 5`` reuses them, runs the
    rest, and writes the products of an uninterrupted tiled run, bit for bit."""
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "monostereo", "reconstruct", str(job), "--out", str(out), "--quiet",
            "--memory-gb", str(TILED_GB)]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    tiles = out / "stages" / "dense_tiles" / "stages"
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 240:
            if tiles.is_dir() and sum(1 for d in tiles.iterdir() if d.name.endswith("_tile")) >= 2:
                break
            if proc.poll() is not None:
                pytest.fail(f"the run ended (exit {proc.returncode}) before two tiles were written")
            time.sleep(0.01)
        else:
            pytest.fail("no tile written in 240 s")
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    n_done = sum(1 for d in tiles.iterdir() if d.name.endswith("_tile"))
    total = tiled[1].summary["dense_tiles"]["count"]
    assert 2 <= n_done < total
    res = reconstruct(job, out, start=5, memory_gb=TILED_GB)
    info = res.records["dense"].tiles
    assert info["reused"] == n_done and info["run"] == total - n_done
    assert res.summary["stages_reused"] == ["load", "tilt", "tiepoints", "refine"]
    for f in PRODUCTS:
        assert _sha(out / f) == _sha(tiled[0] / f), f
    assert not (out / "stages" / "dense_tiles").exists()  # removed once the dense record is on disk


@pytest.mark.slow
def test_the_products_do_not_depend_on_the_point_chunk(job, untiled, tmp_path, monkeypatch):
    """The intersect and products stages read the matches 5 000 at a time (the run's default
    chunk holds the whole 320 px pair): every per-point value is computed point by point and
    every per-cell sum in the order of the points, so every product file has the SHA-256 of the
    one-chunk run's (the LAS: the same point records), and the intersect records are equal."""
    import monostereo.pipeline.reconstruct as rec

    monkeypatch.setattr(rec, "point_chunk", lambda memory_gb: 5000)
    out = tmp_path / "chunks"
    res = reconstruct(job, out)
    assert res.summary["points"] > 3 * 5000
    for f in PRODUCTS:
        if f != "cloud.las":
            assert _sha(out / f) == _sha(untiled[0] / f), f
    # LAS: the same points and fields (laspy keeps running per-field min/max statistics in the
    # extra-bytes VLR as chunks are written, so the header bytes depend on the chunks)
    import laspy

    la, lb = laspy.read(out / "cloud.las"), laspy.read(untiled[0] / "cloud.las")
    assert np.array_equal(la.points.array, lb.points.array)
    assert np.array_equal(la.header.offsets, lb.header.offsets) and np.array_equal(la.header.mins, lb.header.mins)
    a, b = res.records["intersect"], untiled[1].records["intersect"]
    for name in ("xyz", "covariance", "alpha_sensitivity", "flags"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert a.covariance.shape == (len(a.xyz), 6)  # float32 upper triangles
    assert res.summary["predicted_sigma_z_m"] == untiled[1].summary["predicted_sigma_z_m"]
