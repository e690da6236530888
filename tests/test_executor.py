"""Work items on a real dask.distributed LocalCluster (2 worker processes) and in process.

Reference: the in-process run of the same function on the same items (results must be equal
bit for bit); dask.distributed itself is the independent engine (its retries and nanny).
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest

from monostereo.errors import InputError
from monostereo.pipeline.executor import DaskExecutor, InProcessExecutor, limit_threads, make_executor


def _work(item):
    """A picklable item: a seeded computation whose result depends only on the item."""
    seed, n = item
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, n))
    return float(np.linalg.det(a @ a.T + np.eye(n))), a.sum(axis=0)


def _die_once(item):
    """Kill this worker process (SIGKILL) the first time the item with index 1 runs."""
    k, marker = item
    if k == 1 and not Path(marker).exists():
        Path(marker).write_text("killed")
        os.kill(os.getpid(), signal.SIGKILL)
    return _work((k, 8))


def _started(item):
    """``_work``'s result and the time (s, this machine's clock) the item started."""
    import time

    t = time.time()
    return _work(item)[0], t


def _mark_setup():
    """The workers' setup of the module's cluster: leaves a mark the items can see."""
    os.environ["MONOSTEREO_TEST_SETUP"] = f"ran in {os.getpid()}"


def _worker_state(item):
    """What an item sees in its worker: its thread pools, the setup's mark, dask's malloc setting."""
    import cv2
    import numba

    return (cv2.getNumThreads(), numba.get_num_threads(), os.environ.get("MONOSTEREO_TEST_SETUP"),
            os.environ.get("MALLOC_TRIM_THRESHOLD_"), os.getpid())


@pytest.fixture(scope="module")
def cluster():
    with DaskExecutor(workers=2, retries=2, setup=_mark_setup) as ex:
        yield ex


ITEMS = [(seed, 12) for seed in range(8)]


def test_in_process_runs_items_in_order_and_reports_each():
    seen = []
    out = InProcessExecutor().map(_work, ITEMS, on_result=lambda d: seen.append(d.index))
    assert seen == list(range(len(ITEMS)))
    assert [o[0] for o in out] == [_work(i)[0] for i in ITEMS]


@pytest.mark.slow
def test_dask_results_equal_the_in_process_run(cluster):
    here = InProcessExecutor().map(_work, ITEMS)
    done = []
    there = cluster.map(_work, ITEMS, on_result=lambda d: done.append(d.index))
    assert sorted(done) == list(range(len(ITEMS)))
    for a, b in zip(here, there):
        assert a[0] == b[0]
        assert np.array_equal(a[1], b[1])
    assert cluster.dashboard_link.startswith("http")
    assert "LocalCluster of 2" in cluster.description


@pytest.mark.slow
def test_the_costliest_items_first_and_the_results_in_the_items_order(cluster):
    """``costs`` changes only the order the items start in: the results are in the items' order
    and equal the in-process run's; the costliest item is among the first two to start (one on
    each of the 2 workers)."""
    costs = [float(k) for k in range(len(ITEMS))]  # the last item the costliest
    done = []
    there = cluster.map(_started, ITEMS, on_result=lambda d: done.append(d), costs=costs)
    assert [o[0] for o in there] == [_work(i)[0] for i in ITEMS]
    first = sorted(range(len(ITEMS)), key=lambda k: there[k][1])[:2]  # the first two to start, one per worker
    assert len(ITEMS) - 1 in first
    assert all(d.seconds > 0 and d.cpu_seconds >= 0 for d in done)
    with pytest.raises(InputError, match="costs: 2 values for 8 items"):
        cluster.map(_work, ITEMS, costs=[1.0, 2.0])


@pytest.mark.slow
def test_workers_run_the_setup_and_items_get_their_share_of_the_cores(cluster):
    """Every item's numba and OpenCV pools are sized to cores // workers (at least 1), the
    setup ran in the item's worker before it, and the workers keep glibc's malloc settings
    (dask's nanny would set MALLOC_TRIM_THRESHOLD_=65536: 11x the page faults, docs/scale.md)."""
    share = max(1, (os.cpu_count() or 1) // 2)
    states = cluster.map(_worker_state, list(range(6)))
    for cv_threads, numba_threads, mark, malloc, pid in states:
        assert (cv_threads, numba_threads) == (share, min(share, _numba_pool()))
        assert mark == f"ran in {pid}"
        assert malloc == os.environ.get("MALLOC_TRIM_THRESHOLD_")  # only what this process has, if anything
    assert "1 thread(s) per item" in cluster.description or share != 1


def _numba_pool() -> int:
    import numba

    return numba.config.NUMBA_NUM_THREADS


def _pair(shape=(384, 448), seed=1):
    """A textured left image and its right view under a smooth disparity of 12..28 px (float)."""
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    tex = ndimage.gaussian_filter(rng.normal(size=(shape[0], shape[1] + 64)), 1.2)
    rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    d = 20 + 8 * np.sin(cols / 90.0) * np.cos(rows / 70.0)
    left = ndimage.map_coordinates(tex, [rows, cols + 32], order=3)
    right = ndimage.map_coordinates(tex, [rows, cols + 32 + d], order=3)
    return left.astype(np.float32), right.astype(np.float32)


def test_item_threads_do_not_change_the_matches():
    """The dense matcher with its pools limited to 1 and to 2 threads gives the same disparities
    and confidences bit for bit. Reference: OpenCV's SGBM 3WAY cuts the image into a fixed 4
    row stripes whatever its threads (``num_stripes = 4`` in ``stereosgbm.cpp``, "to make the
    results fully reproducible"); numba's ``prange`` loops of the matcher write disjoint rows.
    The pair is one where a different cut shows (its top half matched alone differs from the
    whole run's near the cut), so a thread-dependent cut would fail the comparison."""
    from monostereo.match.dense import match_rectified_pair

    left, right = _pair()
    runs = []
    try:
        for n in (1, 2):
            limit_threads(n)
            runs.append(match_rectified_pair(left, right, min_disparity=0, num_disparities=48, warn=False))
    finally:
        limit_threads(os.cpu_count() or 1)
    a, b = runs
    assert np.isfinite(a.disparity).mean() > 0.8
    assert np.array_equal(a.disparity, b.disparity, equal_nan=True)
    assert np.array_equal(a.confidence, b.confidence)
    half = match_rectified_pair(left[:205], right[:205], min_disparity=0, num_disparities=48, warn=False)
    top = slice(150, 192)  # rows near the cut at 192 (+13 rows of overlap, as OpenCV's stripes have)
    assert not np.array_equal(half.disparity[top], a.disparity[top], equal_nan=True)


@pytest.mark.slow
def test_a_killed_worker_is_replaced_and_its_item_retried(cluster, tmp_path):
    marker = tmp_path / "killed-once"
    items = [(k, str(marker)) for k in range(4)]
    out = cluster.map(_die_once, items)
    assert marker.exists()  # the worker really died once
    assert [o[0] for o in out] == [_work((k, 8))[0] for k in range(4)]


def test_bad_options_are_refused_with_the_value():
    with pytest.raises(InputError, match="workers = 0"):
        DaskExecutor(workers=0)
    with pytest.raises(InputError, match="retries = -1"):
        DaskExecutor(retries=-1)
    with pytest.raises(InputError, match="item_threads = 0"):
        DaskExecutor(workers=2, item_threads=0)
    with pytest.raises(InputError, match="setup = 3"):
        DaskExecutor(workers=2, setup=3)
    with pytest.raises(InputError, match="give one of them"):
        DaskExecutor(workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(InputError, match="not started"):
        DaskExecutor(workers=1).map(_work, ITEMS)
    assert isinstance(make_executor(), InProcessExecutor)
    assert isinstance(make_executor(workers=2), DaskExecutor)
