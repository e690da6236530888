"""Where a stage's independent work items run: in this process, or on a dask.distributed cluster.

A stage that fans out (pairs of a strip, tiles of a frame) hands a picklable function and a
list of picklable items to an executor and gets the results back in the items' order. The
executor owns nothing else: the stage keeps its records, and ``on_result`` tells it of each
item as it completes, so an interrupted run can persist what finished and resume with only the
unfinished items.

- :class:`InProcessExecutor` (the default) runs the items one after the other here.
- :class:`DaskExecutor` runs them on a dask.distributed cluster: a ``LocalCluster`` of worker
  processes on this machine (``workers=N``), or an existing cluster (``scheduler=
  "tcp://host:port"``, workers that see the same files). A failed item, or the items of a
  worker that died, are retried ``retries`` times; the results are those of the same function
  on the same inputs, so they equal a single-process run.

How a LocalCluster's workers are set up (docs/scale.md, "Workers"; measured on the 16 dense
tiles of a 2048 px pair, ``benchmarks/workers.py --one-thread --dask-malloc``):

- glibc's own malloc settings, not dask's ``MALLOC_TRIM_THRESHOLD_=65536`` (its nanny's
  ``pre-spawn-environ``): that setting also fixes the mmap threshold at 128 kB, so every
  array above it is a fresh mapping whose pages fault in and are zeroed on first touch: the
  16 tiles took 1.44-1.47 M page faults and 2.5-3.2 s of system CPU with it, 0.12-0.16 M and
  0.4-1.1 s without (as in one process), a quarter of the items' CPU;
- each item's numerical thread pools (numba's and OpenCV's) sized to the cores of the
  machine divided by the workers (``item_threads``), set in the thread that runs the item
  (numba's setting is per thread), so that the workers' threads do not outnumber the cores;
- ``setup``, a function run once in every worker when it starts (the dense stage imports its
  modules and loads its compiled kernels there), not in each worker's first item;
- ``costs``: the costliest items are sent first, so that no worker is left with a large item
  at the end while the others idle.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any, Callable, Protocol, Sequence

from monostereo.errors import ConfigError, InputError

__all__ = ["Executor", "InProcessExecutor", "DaskExecutor", "ItemDone", "make_executor", "limit_threads"]


@dataclass(frozen=True)
class ItemDone:
    """One finished work item: its index in the list, its result, how long it took (s, wall) and
    the CPU time of the process that ran it meanwhile (s, all its threads: ``time.process_time``)."""

    index: int
    result: Any
    seconds: float
    cpu_seconds: float = 0.0


OnResult = Callable[[ItemDone], None]


class Executor(Protocol):
    """Runs ``fn(item)`` for every item; returns the results in the items' order.

    ``costs`` (optional, one number per item, any unit): the expected cost of each item; an
    executor that runs items side by side starts the costliest first (the results and their
    order do not change), so that no worker is left with a long item at the end.
    """

    def map(self, fn: Callable, items: Sequence, *, on_result: OnResult | None = None,
            costs: Sequence[float] | None = None) -> list: ...


class InProcessExecutor:
    """Run the items here, one after the other (the default: no cluster, no pickling)."""

    description = "in process"

    def map(self, fn: Callable, items: Sequence, *, on_result: OnResult | None = None,
            costs: Sequence[float] | None = None) -> list:
        results = []
        for k, item in enumerate(items):
            value, seconds, cpu = _timed(fn, item, None)
            results.append(value)
            if on_result is not None:
                on_result(ItemDone(k, value, seconds, cpu))
        return results

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def limit_threads(threads: int) -> None:
    """Size the numerical thread pools an item may use in this thread to ``threads``: numba's
    parallel kernels (``numba.set_num_threads``: a setting of the calling thread, at most the
    pool's ``NUMBA_NUM_THREADS``) and OpenCV's (``cv2.setNumThreads``: the process's).

    The results do not depend on it: numba's ``prange`` loops here write disjoint rows, and
    OpenCV's SGBM cuts the image into a fixed 4 stripes whatever its threads
    (``tests/test_executor.py`` matches a pair on 1 and on 2 threads)."""
    import cv2
    import numba

    n = int(threads)
    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))
    cv2.setNumThreads(max(1, n))


def _timed(fn: Callable, item, threads: int | None) -> tuple[Any, float, float]:
    """``fn(item)``, its wall time and the process's CPU time meanwhile (s); the thread pools
    limited to ``threads`` first (None: left as they are)."""
    if threads is not None:
        limit_threads(threads)
    t0, c0 = time.perf_counter(), time.process_time()
    value = fn(item)
    return value, time.perf_counter() - t0, time.process_time() - c0


def _worker_setup_plugin(setup: Callable, threads: int | None):
    """A dask WorkerPlugin that limits the thread pools and runs ``setup()`` in every worker as
    it starts (also a worker that replaces a dead one)."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class _Setup(WorkerPlugin):
        name = "monostereo-worker-setup"

        def setup(self, worker) -> None:
            if threads is not None:
                limit_threads(threads)
            if setup is not None:
                setup()

    return _Setup()


class DaskExecutor:
    """Run the items on a dask.distributed cluster (a context manager that owns its cluster).

    Parameters
    ----------
    workers : int, optional, keyword-only
        Worker processes of the ``LocalCluster`` started here (default: the machine's cores).
        Each worker runs one item at a time (one dask thread); the item's own thread pools
        are sized by ``item_threads``.
    scheduler : str, optional, keyword-only
        Address of an existing cluster (``tcp://host:port``) instead of a LocalCluster.
    retries : int, keyword-only
        How many times an item is retried after it raised or its worker died (default 2).
    memory_limit : str or float, keyword-only
        Per-worker memory limit of the LocalCluster (dask's syntax, e.g. ``"2GiB"``; 0: none).
    item_threads : int, optional, keyword-only
        Threads of numba's and OpenCV's pools inside each item (:func:`limit_threads`).
        Default: on a LocalCluster the machine's cores divided by the workers (at least 1), so
        that the workers' threads do not outnumber the cores; on an existing cluster left as
        its workers have them.
    setup : callable, optional, keyword-only
        A picklable function of no argument run once in every worker as it starts (imports,
        compiled kernels: the work every worker's first item would otherwise do).
    """

    def __init__(self, *, workers: int | None = None, scheduler: str | None = None, retries: int = 2,
                 memory_limit: str | float = 0, item_threads: int | None = None, setup: Callable | None = None):
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
            raise InputError(f"workers = {workers!r}: give a positive number of worker processes, e.g. 2")
        if workers is not None and scheduler is not None:
            raise InputError(f"workers = {workers!r} with scheduler = {scheduler!r}: an existing cluster brings "
                             "its own workers; give one of them")
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise InputError(f"retries = {retries!r}: give 0 or more")
        if item_threads is not None and (isinstance(item_threads, bool) or not isinstance(item_threads, int)
                                         or item_threads < 1):
            raise InputError(f"item_threads = {item_threads!r}: give a positive number of threads per item, e.g. 1")
        if setup is not None and not callable(setup):
            raise InputError(f"setup = {setup!r}: give a function of no argument (picklable), or None")
        self.workers = workers or os.cpu_count() or 1
        if item_threads is None and scheduler is None:
            item_threads = max(1, (os.cpu_count() or 1) // self.workers)
        self.item_threads = item_threads
        self.setup = setup
        self.scheduler = scheduler
        self.retries = retries
        self.memory_limit = memory_limit
        self._cluster = None
        self._client = None

    @property
    def description(self) -> str:
        where = self.scheduler or f"LocalCluster of {self.workers} worker process(es)"
        threads = "" if self.item_threads is None else f", {self.item_threads} thread(s) per item"
        return f"dask.distributed on {where}{threads}"

    @property
    def dashboard_link(self) -> str | None:
        """The dashboard of the cluster (None before it starts, or without the dashboard)."""
        return None if self._client is None else self._client.dashboard_link

    def __enter__(self):
        import dask
        from distributed import Client, LocalCluster

        try:
            if self.scheduler is not None:
                self._client = Client(self.scheduler, timeout="30s")
            else:
                # glibc's malloc settings in the workers, as in this process (None drops dask's
                # MALLOC_TRIM_THRESHOLD_; one set in this process's environment is inherited)
                with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
                    self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                                 memory_limit=self.memory_limit, dashboard_address=":0",
                                                 silence_logs=50)
                self._client = Client(self._cluster)
            if self.setup is not None or self.item_threads is not None:
                self._client.register_plugin(_worker_setup_plugin(self.setup, self.item_threads))
        except (OSError, TimeoutError) as exc:
            self.__exit__(None, None, None)
            target = self.scheduler or "a LocalCluster on this machine"
            raise ConfigError(f"cannot reach {target}: {exc}; check the --scheduler address, or run without it") from None
        return self

    def __exit__(self, *exc):
        for part in (self._client, self._cluster):
            if part is not None:
                try:
                    part.close()
                except Exception:  # noqa: BLE001 - a cluster that is already gone is closed
                    pass
        self._client = self._cluster = None
        return False

    @property
    def client(self):
        if self._client is None:
            raise InputError("the DaskExecutor is not started: use it as `with DaskExecutor(...) as ex:`")
        return self._client

    def map(self, fn: Callable, items: Sequence, *, on_result: OnResult | None = None,
            costs: Sequence[float] | None = None) -> list:
        from distributed import as_completed

        client = self.client
        if costs is not None and len(costs) != len(items):
            raise InputError(f"costs: {len(costs)} values for {len(items)} items; give one per item, or None")
        # the costliest items first: submitted first, with dask's priorities (higher first); ties in the items' order
        n = len(items)
        order = sorted(range(n), key=lambda k: -float(costs[k])) if costs is not None else range(n)
        futures = [None] * n
        for r, k in enumerate(order):
            futures[k] = client.submit(_timed, fn, items[k], self.item_threads, retries=self.retries, pure=False,
                                       priority=n - r)
        index = {f.key: k for k, f in enumerate(futures)}
        results: list = [None] * len(futures)
        try:
            for future in as_completed(futures):
                value, seconds, cpu = future.result()
                k = index[future.key]
                results[k] = value
                if on_result is not None:
                    on_result(ItemDone(k, value, seconds, cpu))
        finally:
            client.cancel([f for f in futures if not f.done()])
        return results


def make_executor(*, workers: int | None = None, scheduler: str | None = None, retries: int = 2,
                  setup: Callable | None = None) -> Executor:
    """The executor the options ask for: in process by default, dask with ``workers`` or ``scheduler``
    (``setup``: run in every dask worker as it starts, :class:`DaskExecutor`)."""
    if workers is None and scheduler is None:
        return InProcessExecutor()
    return DaskExecutor(workers=workers, scheduler=scheduler, retries=retries, setup=setup)
