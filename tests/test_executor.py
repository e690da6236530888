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
from monostereo.pipeline.executor import DaskExecutor, InProcessExecutor, make_executor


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


@pytest.fixture(scope="module")
def cluster():
    with DaskExecutor(workers=2, retries=2) as ex:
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
    with pytest.raises(InputError, match="give one of them"):
        DaskExecutor(workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(InputError, match="not started"):
        DaskExecutor(workers=1).map(_work, ITEMS)
    assert isinstance(make_executor(), InProcessExecutor)
    assert isinstance(make_executor(workers=2), DaskExecutor)
