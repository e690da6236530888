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
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any, Callable, Protocol, Sequence

from monostereo.errors import ConfigError, InputError

__all__ = ["Executor", "InProcessExecutor", "DaskExecutor", "ItemDone", "make_executor"]


@dataclass(frozen=True)
class ItemDone:
    """One finished work item: its index in the list, its result, and how long it took (s, wall)."""

    index: int
    result: Any
    seconds: float


OnResult = Callable[[ItemDone], None]


class Executor(Protocol):
    """Runs ``fn(item)`` for every item; returns the results in the items' order."""

    def map(self, fn: Callable, items: Sequence, *, on_result: OnResult | None = None) -> list: ...


class InProcessExecutor:
    """Run the items here, one after the other (the default: no cluster, no pickling)."""

    description = "in process"

    def map(self, fn: Callable, items: Sequence, *, on_result: OnResult | None = None) -> list:
        results = []
        for k, item in enumerate(items):
            t0 = time.perf_counter()
            value = fn(item)
            results.append(value)
            if on_result is not None:
                on_result(ItemDone(k, value, time.perf_counter() - t0))
        return results

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _timed(fn: Callable, item) -> tuple[Any, float]:
    t0 = time.perf_counter()
    return fn(item), time.perf_counter() - t0


class DaskExecutor:
    """Run the items on a dask.distributed cluster (a context manager that owns its cluster).

    Parameters
    ----------
    workers : int, optional, keyword-only
        Worker processes of the ``LocalCluster`` started here (default: the machine's cores).
        Each worker runs one item at a time (one thread), so numba/OpenCV inside an item may
        use the worker's core without oversubscription.
    scheduler : str, optional, keyword-only
        Address of an existing cluster (``tcp://host:port``) instead of a LocalCluster.
    retries : int, keyword-only
        How many times an item is retried after it raised or its worker died (default 2).
    memory_limit : str or float, keyword-only
        Per-worker memory limit of the LocalCluster (dask's syntax, e.g. ``"2GiB"``; 0: none).
    """

    def __init__(self, *, workers: int | None = None, scheduler: str | None = None, retries: int = 2,
                 memory_limit: str | float = 0):
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
            raise InputError(f"workers = {workers!r}: give a positive number of worker processes, e.g. 2")
        if workers is not None and scheduler is not None:
            raise InputError(f"workers = {workers!r} with scheduler = {scheduler!r}: an existing cluster brings "
                             "its own workers; give one of them")
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise InputError(f"retries = {retries!r}: give 0 or more")
        self.workers = workers or os.cpu_count() or 1
        self.scheduler = scheduler
        self.retries = retries
        self.memory_limit = memory_limit
        self._cluster = None
        self._client = None

    @property
    def description(self) -> str:
        where = self.scheduler or f"LocalCluster of {self.workers} worker process(es)"
        return f"dask.distributed on {where}"

    @property
    def dashboard_link(self) -> str | None:
        """The dashboard of the cluster (None before it starts, or without the dashboard)."""
        return None if self._client is None else self._client.dashboard_link

    def __enter__(self):
        from distributed import Client, LocalCluster

        try:
            if self.scheduler is not None:
                self._client = Client(self.scheduler, timeout="30s")
            else:
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                             memory_limit=self.memory_limit, dashboard_address=":0",
                                             silence_logs=50)
                self._client = Client(self._cluster)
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

    def map(self, fn: Callable, items: Sequence, *, on_result: OnResult | None = None) -> list:
        from distributed import as_completed

        client = self.client
        futures = [client.submit(_timed, fn, item, retries=self.retries, pure=False) for item in items]
        index = {f.key: k for k, f in enumerate(futures)}
        results: list = [None] * len(futures)
        try:
            for future in as_completed(futures):
                value, seconds = future.result()
                k = index[future.key]
                results[k] = value
                if on_result is not None:
                    on_result(ItemDone(k, value, seconds))
        finally:
            client.cancel([f for f in futures if not f.done()])
        return results


def make_executor(*, workers: int | None = None, scheduler: str | None = None, retries: int = 2) -> Executor:
    """The executor the options ask for: in process by default, dask with ``workers`` or ``scheduler``."""
    if workers is None and scheduler is None:
        return InProcessExecutor()
    return DaskExecutor(workers=workers, scheduler=scheduler, retries=retries)
