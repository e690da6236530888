"""Resumable stage records: dataclasses of arrays written atomically to ``OUT/stages/NN_name/``.

A stage record is a dataclass whose numpy-array fields go to ``NAME.npy`` files (their CRC-32
checked on reading) and whose other fields (numbers, strings, lists, dicts) go to ``meta.json``. The stage folder is written
under a temporary name and renamed when complete, so a failed run never leaves a
half-written stage that a later ``--from`` would pick up.

Large records stay on disk: a stage makes its per-point arrays as memory-mapped ``.npy``
files while it computes them (:class:`RecordArrays`), :func:`save_stage` moves them into the
record (their CRC-32 read back block by block), :func:`load_stage` opens arrays of
:data:`MMAP_MIN_BYTES` or more memory-mapped, and the stages read them chunk by chunk
(:func:`rows`, :func:`gather`, :func:`released_chunks`, :func:`chunked_median`), releasing the
pages of the maps after each chunk (:func:`release`): the resident memory of a pass is one
chunk's, whatever the record's size.

``meta.json`` carries its own SHA-256 (``_meta_sha256``, of the canonical JSON of the other
keys) and the digest of the inputs the stage read (``_inputs``, :func:`inputs_digest`): an
edited record is refused on reading, and a driver compares ``_inputs`` with the digest of
the current inputs (:func:`recorded_inputs`) to rerun every stage whose inputs changed.

Progress: every pipeline (reconstruct, the strip, simulate, spin, the demo) reports through one
protocol, a callable taking a :class:`ProgressEvent` (:data:`Progress`): a stage starts, a work
item of it is done, a stage ends (with its wall time), or a line of information. The CLI shows
the events (``monostereo.cli.common.progress_display``: a rich bar on a terminal, plain lines
in logs); the library never prints.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import mmap
import os
import shutil
import time
import zlib
from pathlib import Path
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from monostereo.errors import DataError
from monostereo.io.jsonable import json_ready, plain_data

__all__ = ["ProgressEvent", "Progress", "report", "timed", "json_ready", "stage_dir", "save_stage", "load_stage", "clear_stages_from", "inputs_digest",
           "recorded_inputs", "file_digest", "chained_digests", "check_start", "StageRunner", "ItemRecords",
           "RecordArrays", "release", "rows", "gather", "released_chunks", "chunked_median", "MMAP_MIN_BYTES"]

T = TypeVar("T")


# --------------------------------------------------------------------------- progress
@dataclass(frozen=True)
class ProgressEvent:
    """One progress report of a pipeline (the one protocol: ``progress(event)``).

    Attributes
    ----------
    command : str
        The pipeline: ``"reconstruct"``, ``"strip"``, ``"simulate"``, ``"spin"``, ``"demo"``.
    stage : str
        The stage (or step) name, e.g. ``"tilt"``, ``"render"``, ``"tracks"``.
    index, total : int
        1-based stage number and number of stages (0 when not numbered / not known).
    done, items : int or None
        Work items of the stage done so far, and their number (frames rendered, ...).
    seconds : float or None
        Set when the stage ends: its wall time (s).
    message : str or None
        A line of information about the stage.

    >>> e = ProgressEvent("simulate", "render", 2, 3, done=1, items=2)
    >>> e.kind, ProgressEvent("spin", "tracks", 1, 4, message="reused").kind
    ('item', 'message')
    """

    command: str
    stage: str
    index: int = 0
    total: int = 0
    done: int | None = None
    items: int | None = None
    seconds: float | None = None
    message: str | None = None

    @property
    def kind(self) -> str:
        """``"message"``, ``"end"`` (seconds set), ``"item"`` (done set) or ``"start"``."""
        if self.message is not None:
            return "message"
        if self.seconds is not None:
            return "end"
        if self.done is not None:
            return "item"
        return "start"


#: The progress callable every pipeline takes (``None``: silent).
Progress = Callable[[ProgressEvent], None]


def report(progress: Progress | None, command: str, stage: str, index: int = 0, total: int = 0, **fields) -> None:
    """Send ``ProgressEvent(command, stage, index, total, **fields)`` to ``progress`` (if any)."""
    if progress is not None:
        progress(ProgressEvent(command, stage, index, total, **fields))


def timed(progress: Progress | None, command: str, stage: str, index: int, total: int, fn, timings: dict):
    """``fn()`` between a start and an end event of ``stage`` (the end with its wall time, also
    put in ``timings[stage]``); returns what ``fn`` returns.

    >>> seen, times = [], {}
    >>> timed(seen.append, "demo", "job", 2, 3, lambda: 42, times), [e.kind for e in seen], list(times)
    (42, ['start', 'end'], ['job'])
    """
    report(progress, command, stage, index, total)
    t0 = time.perf_counter()
    value = fn()
    timings[stage] = time.perf_counter() - t0
    report(progress, command, stage, index, total, seconds=timings[stage])
    return value


def stage_dir(out_dir: str | os.PathLike, number: int, name: str) -> Path:
    """``OUT/stages/NN_name``."""
    return Path(out_dir) / "stages" / f"{number:02d}_{name}"


#: Arrays of a stage record of at least this size are read memory-mapped (``np.load(mmap_mode="r")``)
#: and used chunk by chunk (:func:`rows`, :func:`gather`); smaller ones are read whole.
MMAP_MIN_BYTES = 1 << 24

#: Bytes per block when an array is written, checked or gathered whole.
_IO_BLOCK_BYTES = 1 << 26


def release(*arrays) -> None:
    """Drop the pages of memory-mapped arrays (``np.memmap``; others are ignored) from this
    process's resident set. The pages stay in the kernel's page cache (a later read faults them
    back in); pages written through a mapping are kept too (the mappings are shared, not
    private), so this only bounds the resident memory of a pass over a large record."""
    for a in arrays:
        mm = getattr(a, "_mmap", None)
        if mm is not None:
            try:
                mm.madvise(mmap.MADV_DONTNEED)
            except (AttributeError, OSError, ValueError):  # pragma: no cover - closed, or no madvise here
                pass


def rows(a, s) -> np.ndarray:
    """``a[s]`` in memory: for a memory-mapped ``a`` a copy, its pages released (:func:`release`);
    else the slice itself (a view).

    >>> rows(np.arange(5), slice(1, 3)).tolist()
    [1, 2]
    """
    if isinstance(a, np.memmap):
        out = np.array(a[s])
        release(a)
        return out
    return a[s]


def gather(a, index) -> np.ndarray:
    """``a[index]`` in memory; a memory-mapped ``a`` is read block by block over the sorted
    indices, its pages released after each block (bounded resident memory for a random subset
    of a large record).

    >>> gather(np.arange(10) * 2, np.array([7, 1, 3])).tolist()
    [14, 2, 6]
    """
    index = np.asarray(index, np.int64)
    if not isinstance(a, np.memmap):
        return a[index]
    order = None
    if len(index) > 1 and np.any(index[1:] < index[:-1]):
        order = np.argsort(index, kind="stable")
        index = index[order]
    out = np.empty((len(index),) + a.shape[1:], a.dtype)
    per = max(1, _IO_BLOCK_BYTES // max(1, a.dtype.itemsize * int(np.prod(a.shape[1:], dtype=np.int64))))
    cuts = np.searchsorted(index, np.arange(0, len(a) + per, per))
    for i0, i1 in zip(cuts[:-1], cuts[1:]):
        if i1 > i0:
            out[i0:i1] = a[index[i0:i1]]
            release(a)
    if order is not None:
        back = np.empty_like(out)
        back[order] = out
        out = back
    return out


def released_chunks(n: int, size: int, *holders):
    """Slices of ``size`` rows covering ``0..n``; after each slice's work (the loop body) the
    pages of the memory-mapped arrays ``holders`` (arrays, or :class:`RecordArrays`, or None)
    are released, so a pass over large records keeps one chunk resident.

    >>> [(s.start, s.stop) for s in released_chunks(5, 2)]
    [(0, 2), (2, 4), (4, 5)]
    """
    for a in range(0, n, size):
        yield slice(a, min(a + size, n))
        for h in holders:
            if isinstance(h, RecordArrays):
                h.release()
            else:
                release(h)


def chunked_median(a, chunk: int = 1 << 22) -> float:
    """The median of the finite values of a 1-D array (NaN when none is finite), read ``chunk``
    at a time: ``np.median(a[np.isfinite(a)])`` exactly (the same order statistics, the mean of
    the two middle ones for an even count), in memory bounded by the chunk (a large record is
    memory-mapped). Passes: the count, then histograms narrowing to the middle values.

    >>> chunked_median(np.array([4.0, np.nan, 1.0, 3.0, 2.0]), chunk=2), chunked_median(np.array([np.nan]))
    (2.5, nan)
    """
    n = len(a)

    def chunks():
        for s in released_chunks(n, chunk, a):
            v = np.asarray(rows(a, s), dtype=np.float64)
            yield v[np.isfinite(v)]

    count, lo, hi = 0, np.inf, -np.inf
    for v in chunks():
        if len(v):
            count += len(v)
            lo, hi = min(lo, float(v.min())), max(hi, float(v.max()))
    if count == 0:
        return float("nan")
    if count <= chunk:  # small: at once
        return float(np.median(np.concatenate(list(chunks()))))
    ranks = [(count - 1) // 2, count // 2]  # 0-based order statistics (np.median's middle pair)
    values = [_order_statistic(chunks, r, lo, hi, chunk) for r in sorted(set(ranks))]
    got = dict(zip(sorted(set(ranks)), values))
    return float(np.mean(np.array([got[ranks[0]], got[ranks[1]]])))


def _order_statistic(chunks, rank: int, lo: float, hi: float, chunk: int, bins: int = 1 << 16) -> float:
    """The ``rank``-th smallest (0-based) of the values ``chunks()`` yields, all within
    ``[lo, hi]``: histograms over a range that narrows to the bin holding the rank, until the
    values of that bin fit in one chunk (then sorted)."""
    below = 0  # values < lo (already passed)
    while True:
        if lo == hi:
            return lo
        edges = np.linspace(lo, hi, bins + 1)
        counts = np.zeros(bins + 1, np.int64)
        for v in chunks():
            v = v[(v >= lo) & (v <= hi)]
            counts += np.bincount(np.searchsorted(edges, v, side="right") - 1, minlength=bins + 1)[: bins + 1]
        counts[bins - 1] += counts[bins]  # hi itself: the last bin
        counts = counts[:bins]
        cum = np.cumsum(counts)
        b = int(np.searchsorted(cum, rank - below, side="right"))
        before = below + (int(cum[b - 1]) if b else 0)
        b_lo, b_hi = float(edges[b]), float(edges[b + 1])
        if int(counts[b]) <= chunk or not (b_lo < b_hi):
            last = b == bins - 1
            sel = [v[(v >= b_lo) & ((v <= b_hi) if last else (v < b_hi))] for v in chunks()]
            vals = np.sort(np.concatenate(sel))
            return float(vals[rank - before])
        below, lo, hi = before, b_lo, b_hi
        if b < bins - 1:  # the bin is [b_lo, b_hi): the next histogram excludes b_hi
            hi = float(np.nextafter(b_hi, -np.inf))


def array_dir(out_dir, number: int, name: str) -> Path:
    """``OUT/stages/.NN_name.arrays``: where a stage creates its record's arrays on disk
    (:class:`RecordArrays`) before :func:`save_stage` moves them into the record."""
    return Path(out_dir) / "stages" / f".{number:02d}_{name}.arrays"


class RecordArrays:
    """The arrays of a stage record, created on disk as the stage computes them.

    :meth:`empty` makes a ``.npy`` file in ``OUT/stages/.NN_name.arrays/`` memory-mapped for
    writing (``np.lib.format.open_memmap``): the stage fills it chunk by chunk, and
    :meth:`release` (or :func:`released_chunks`) drops the written pages from the resident
    set. :func:`save_stage` moves the files into the record's folder (no copy; their CRC-32
    read back from the files, block by block), and the later stages read the same mappings.
    ``out_dir`` None: in-memory arrays (nothing on disk).
    """

    def __init__(self, out_dir, number: int, name: str):
        self.dir = None if out_dir is None else array_dir(out_dir, number, name)
        self.arrays: list = []
        if self.dir is not None:
            shutil.rmtree(self.dir, ignore_errors=True)
            self.dir.mkdir(parents=True)

    def empty(self, key: str, shape, dtype=np.float64) -> np.ndarray:
        """A new array ``key`` of ``shape`` (uninitialised; on disk unless it is empty)."""
        shape = tuple(int(v) for v in np.atleast_1d(shape))
        if self.dir is None or int(np.prod(shape, dtype=np.int64)) == 0:
            return np.empty(shape, dtype)
        a = np.lib.format.open_memmap(self.dir / f"{key}.npy", mode="w+", dtype=np.dtype(dtype), shape=shape)
        self.arrays.append(a)
        return a

    def release(self) -> None:
        """Drop the pages of every array made here from the resident set (:func:`release`)."""
        release(*self.arrays)


def _npy_data_offset(fh) -> tuple[int, tuple, np.dtype]:
    """Read a ``.npy`` header from ``fh``: the data's offset, the shape and the dtype."""
    version = np.lib.format.read_magic(fh)
    shape, fortran, dtype = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                             else np.lib.format.read_array_header_2_0)(fh)
    if fortran:
        raise ValueError("Fortran-ordered array (records are C-ordered)")
    return fh.tell(), shape, dtype


def _file_crc(path: Path) -> tuple[int, int]:
    """CRC-32 of a ``.npy`` file's data (after its header), read block by block; and its byte count."""
    crc, size = 0, 0
    with open(path, "rb") as fh:
        _npy_data_offset(fh)
        while block := fh.read(_IO_BLOCK_BYTES):
            crc, size = zlib.crc32(block, crc), size + len(block)
    return crc, size


def _moved_file(a: np.ndarray) -> Path | None:
    """The file of a whole-file memory map made by :class:`RecordArrays` (else None)."""
    if isinstance(a, np.memmap) and isinstance(a.base, mmap.mmap) and a.filename:
        p = Path(a.filename)
        if p.parent.name.startswith(".") and p.parent.name.endswith(".arrays") and p.is_file():
            return p
    return None


def _write_npy(path: Path, a: np.ndarray) -> int:
    """Write ``a`` as ``.npy`` (header + the array's own buffer, in blocks; a memory-mapped
    array's pages released after each); its CRC-32. An array made by :class:`RecordArrays` is
    moved (renamed), not copied."""
    src = _moved_file(a)
    if src is not None:
        os.replace(src, path)
        return _file_crc(path)[0]
    if not a.flags.c_contiguous:  # the records' arrays are (copies only views)
        a = a.copy(order="C")
    if a.dtype.hasobject:
        raise DataError(f"stage array {path.stem!r} has dtype {a.dtype}: records hold numeric arrays only")
    crc = 0
    with open(path, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, np.lib.format.header_data_from_array_1_0(a))
        if a.size:
            flat = a.reshape(-1)
            per = max(1, _IO_BLOCK_BYTES // a.dtype.itemsize)
            for i in range(0, flat.size, per):
                buf = memoryview(np.ascontiguousarray(flat[i:i + per])).cast("B")
                fh.write(buf)
                crc = zlib.crc32(buf, crc)
                release(a)
    return crc


def inputs_digest(*parts: Any) -> str:
    """SHA-256 (hex) of JSON-able parts (dicts, lists, numbers, strings; numpy converted), in
    order: the digest of the inputs a stage reads (job keys, file digests, upstream digests)."""
    text = json.dumps([plain_data(p) for p in parts], sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _meta_digest(meta: dict) -> str:
    body = {k: v for k, v in meta.items() if k != "_meta_sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode("utf-8")).hexdigest()


def save_stage(out_dir, number: int, name: str, record, *, inputs: str | None = None) -> Path:
    """Write a stage record atomically (temporary folder, then rename).

    Every array goes to its own ``NAME.npy`` (written straight from the array's buffer, in
    blocks: no zip container), its CRC-32 into ``meta.json`` (``_crc32``), checked by
    :func:`load_stage`. Measured (2048 px default scene, intersect record 248 MB): 0.3 s
    with ``np.savez`` -> ~0.1 s. The arrays a stage made on disk (:class:`RecordArrays`) are
    moved into the record, their CRC-32 read back from the files: the record is never whole
    in memory.
    """
    final = stage_dir(out_dir, number, name)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.{os.getpid()}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    crc, meta = {}, {}
    for f in dataclasses.fields(record):
        v = getattr(record, f.name)
        if isinstance(v, np.ndarray):
            crc[f.name] = _write_npy(tmp / f"{f.name}.npy", v)
        else:
            meta[f.name] = plain_data(v)
    meta["_crc32"] = crc
    if inputs is not None:
        meta["_inputs"] = inputs
    meta["_meta_sha256"] = _meta_digest(meta)
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1), encoding="utf-8")
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    shutil.rmtree(array_dir(out_dir, number, name), ignore_errors=True)  # its files were moved in: what is left
    return final


def _read_arrays(d: Path, crc: dict) -> dict:
    """The arrays of a record, their CRC-32 checked: read whole, or memory-mapped (read-only)
    from :data:`MMAP_MIN_BYTES` on (their CRC then read from the file block by block)."""
    out = {}
    for k, want in crc.items():
        path = d / f"{k}.npy"
        with open(path, "rb") as fh:
            _, shape, dtype = _npy_data_offset(fh)
        nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if nbytes >= MMAP_MIN_BYTES:
            got, size = _file_crc(path)
            if size != nbytes:
                raise ValueError(f"array {k!r}: {size} bytes of data, its header says {nbytes} (truncated)")
            a = np.load(path, mmap_mode="r", allow_pickle=False)
        else:
            a = np.load(path, allow_pickle=False)
            got = zlib.crc32(memoryview(a.reshape(-1)).cast("B") if a.size else b"")
        if got != want:
            raise ValueError(f"array {k!r}: CRC-32 {got:#010x} != {want:#010x} (corrupted)")
        out[k] = a
    return out


def load_stage(out_dir, number: int, name: str, cls: type[T]) -> T:
    """Read a stage record written by :func:`save_stage`.

    Raises
    ------
    DataError
        The stage folder is missing or unreadable (run the pipeline from an earlier stage).
    """
    d = stage_dir(out_dir, number, name)
    try:
        meta = json.loads((d / "meta.json").read_text(encoding="utf-8"))
        if not isinstance(meta, dict):
            raise ValueError("meta.json is not a JSON object")
        if "_meta_sha256" in meta:
            if meta["_meta_sha256"] != _meta_digest(meta):
                raise ValueError("meta.json does not match its SHA-256 (edited or corrupted)")
            meta.pop("_meta_sha256")
        elif "_crc32" in meta:
            raise ValueError("meta.json has no _meta_sha256 (edited, or written by an older version)")
        meta.pop("_inputs", None)
        if "_crc32" in meta:
            arrays = _read_arrays(d, meta.pop("_crc32"))
        else:  # a record of an earlier version: one arrays.npz
            with np.load(d / "arrays.npz", allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 - any failure to parse a record means it is unusable (np.load raises
        # OSError, EOFError, ValueError and even SyntaxError on damaged headers)
        raise DataError(
            f"stage {number} ({name}) has no complete record in {str(d)!r} ({type(exc).__name__}: {exc}): "
            f"resume from an earlier stage, e.g. --from {number}"
        ) from None
    fields = dataclasses.fields(cls)
    names = {f.name for f in fields}
    kwargs = {k: v for k, v in {**meta, **arrays}.items() if k in names}
    # a field with a default may be absent (added after the record was written)
    missing = {f.name for f in fields if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
               } - set(kwargs)
    if missing:
        raise DataError(
            f"stage {number} ({name}) record in {str(d)!r} lacks {sorted(missing)} (written by another version): "
            f"rerun with --from {number}"
        )
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:  # pragma: no cover - a record of another version
        raise DataError(f"stage {number} ({name}) record in {str(d)!r} does not fit ({exc}): rerun with --from {number}"
                        ) from None


def recorded_inputs(out_dir, number: int, name: str) -> str | None:
    """The ``_inputs`` digest of a stage's record, or None (absent, unreadable, edited: the
    stage must run)."""
    d = stage_dir(out_dir, number, name)
    try:
        meta = json.loads((d / "meta.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict) or meta.get("_meta_sha256") != _meta_digest(meta):
        return None
    v = meta.get("_inputs")
    return v if isinstance(v, str) else None


def clear_stages_from(out_dir, number: int) -> None:
    """Remove the records of stages >= ``number`` (they are about to be recomputed)."""
    root = Path(out_dir) / "stages"
    if not root.is_dir():
        return
    for d in root.iterdir():
        head = d.name.lstrip(".").split("_", 1)[0]  # (.NN_name.arrays: the arrays of a stage that did not finish)
        if d.is_dir() and head.isdigit() and int(head) >= number:
            shutil.rmtree(d)


# --------------------------------------------------------------------------- the runner
def file_digest(path) -> str:
    """SHA-256 (hex) of a file's bytes, ``"missing"`` when it cannot be read (an input digest part)."""
    from monostereo.io.atomic import sha256_of

    try:
        return sha256_of(Path(path))
    except OSError:
        return "missing"


def chained_digests(stages, parts: dict) -> dict[str, str]:
    """``{name: digest}``: each stage's digest covers its own input ``parts[name]`` and the
    digest of the stage before it (so a changed input reruns every later stage)."""
    out, previous = {}, ""
    for _k, name in stages:
        previous = out[name] = inputs_digest(name, parts.get(name), previous)
    return out


def check_start(start, stages) -> None:
    """Refuse a ``--from`` that is not one of the stage numbers of ``stages`` ((number, name) pairs).

    >>> check_start(3, ((1, "a"), (2, "b")))
    Traceback (most recent call last):
    ...
    monostereo.errors.ConfigError: --from 3: give a stage number 1-2 (1 a, 2 b)
    """
    from monostereo.errors import ConfigError

    n = len(stages)
    if not (isinstance(start, int) and 1 <= start <= n):
        raise ConfigError(f"--from {start!r}: give a stage number 1-{n} ({', '.join(f'{k} {s}' for k, s in stages)})")


class StageRunner:
    """Runs the declared stages of a pipeline over records in ``OUT/stages`` (one runner for
    reconstruct's semantics in every pipeline: simulate, spin).

    A stage before ``start`` is reused (its record read, CRC- and SHA-checked) only when the
    digest of its inputs is the recorded one; otherwise the run resumes from it. A missing
    record before ``start`` is an error naming ``--from`` (``missing="error"``, the semantics
    of an explicit ``--from``) or makes the stage rerun (``missing="rerun"``, a pipeline's
    implicit resume). Every stage from there on runs through :meth:`run`: progress events at
    its start and end (and a ``reused`` message for each reused stage), its wall time, and its
    record written by one background thread in stage order while the next stage computes.

    Parameters
    ----------
    out_dir : path
        The folder holding ``stages/``.
    command : str
        The pipeline, for the progress events.
    stages : sequence of (int, str)
        The stages in order: number (1-based) and name.
    classes : dict
        The record dataclass of every stage, by name.
    digests : dict
        The inputs digest of every stage, by name (:func:`chained_digests`).
    start : int
        The first stage to run (``--from``).
    missing : {"error", "rerun"}
    progress : callable, optional
        ``progress(ProgressEvent)``.
    writers : int
        Threads of a pool for a stage's output files (:attr:`writers`, None when 0): a stage
        submits its files there and the next stage computes meanwhile; the pool is joined
        when the runner closes, before the records' writer.
    """

    def __init__(self, out_dir, *, command: str, stages, classes: dict, digests: dict, start: int = 1,
                 missing: str = "error", progress: Progress | None = None, writers: int = 0):
        self.out = Path(out_dir)
        self.command = command
        self.stages = [(int(k), str(n)) for k, n in stages]
        self.numbers = {n: k for k, n in self.stages}
        self.total = len(self.stages)
        self.digests = dict(digests)
        self.progress = progress
        check_start(start, self.stages)
        self.requested = start
        for k, name in self.stages:  # a stage before --from is reused only when its inputs are the same
            if k >= start:
                break
            recorded = recorded_inputs(self.out, k, name)
            if recorded is None and missing == "rerun":
                start = k
                break
            if recorded is not None and recorded != self.digests[name]:  # (a missing record is an error below)
                start = k
                break
        self.records: dict = {}
        for k, name in self.stages:
            if k < start:
                self.records[name] = load_stage(self.out, k, name, classes[name])
        clear_stages_from(self.out, start)
        self.start = start
        self.reused = [n for k, n in self.stages if k < start]
        self.rerun = [n for k, n in self.stages if k >= start]
        self.timings: dict[str, float] = {}
        for name in self.reused:
            report(progress, command, name, self.numbers[name], self.total, message="reused (inputs unchanged)")
        from concurrent.futures import ThreadPoolExecutor

        self._recorder = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"{command}-records")
        self._saved: list = []
        self.writers = ThreadPoolExecutor(max_workers=writers, thread_name_prefix=f"{command}-files") if writers else None

    def __enter__(self) -> "StageRunner":
        return self

    def __exit__(self, *exc) -> None:
        self.close(raise_errors=exc[0] is None)

    def close(self, *, raise_errors: bool = True) -> None:
        """Wait for the files and records being written (a failed write re-raised, unless an error
        is on its way); after an error the running writers end (atomic files) first, then the
        records of the stages that completed are written."""
        if self.writers is not None:
            self.writers.shutdown(wait=True)
        self._recorder.shutdown(wait=True)
        if raise_errors:
            for f in self._saved:
                f.result()

    def reused_record(self, name: str):
        """The record of a reused stage, or None when the stage runs."""
        return self.records.get(name) if name in self.reused else None

    def save(self, name: str, record) -> None:
        """Write a stage's record (background thread, in order) with its inputs digest."""
        self._saved.append(self._recorder.submit(save_stage, self.out, self.numbers[name], name, record,
                                                 inputs=self.digests[name]))

    def item(self, name: str, done: int, items: int) -> None:
        """An item event of stage ``name``: ``done`` of its ``items`` work items are finished."""
        report(self.progress, self.command, name, self.numbers.get(name, 0), self.total, done=done, items=items)

    def say(self, name: str, message: str) -> None:
        """A message event of stage ``name``."""
        report(self.progress, self.command, name, self.numbers.get(name, 0), self.total, message=message)

    def run(self, name: str, fn, *, save: bool = True):
        """Run stage ``name`` (``fn()`` returns its record) unless it is reused; returns the record."""
        if name in self.reused:
            return self.records[name]

        def stage():
            rec = self.records[name] = fn()
            if save:
                self.save(name, rec)
            return rec

        return timed(self.progress, self.command, name, self.numbers[name], self.total, stage, self.timings)

    def announce(self) -> None:
        """A message event (stage ``stages``) naming the stages reused and those that reran."""
        report(self.progress, self.command, "stages",
               message=f"reused: {', '.join(self.reused) or 'none'}; rerun: {', '.join(self.rerun) or 'none'}")

    def summary(self) -> dict:
        """``resumed_from_stage``, ``requested_from_stage``, ``stages_reused``, ``stages_rerun``, ``timings_s``."""
        return {"resumed_from_stage": self.start, "requested_from_stage": self.requested,
                "stages_reused": list(self.reused), "stages_rerun": list(self.rerun), "timings_s": dict(self.timings)}


class ItemRecords:
    """The finished work items of a stage that fans out, each a record with the digest of the
    stage's inputs in ``OUT/stages/FOLDER/stages/NN_item`` (:func:`save_stage`): a run killed
    in the stage resumes with only the items that had not finished.

    ``out_dir`` None keeps nothing (every item runs). The records of other inputs (another
    ``digest``) and unreadable ones are not reused. :meth:`clear` removes the folder once the
    stage's own record is on disk.
    """

    def __init__(self, out_dir, folder: str, digest: str, *, item: str = "item"):
        self.root = None if out_dir is None else Path(out_dir) / "stages" / folder
        self.digest, self.item = digest, item

    def finished(self, indices, cls: type[T]) -> dict[int, T]:
        """The records of the items ``indices`` written with this digest, by index."""
        done: dict = {}
        if self.root is None or not (self.root / "stages").is_dir():
            return done
        for k in indices:
            if recorded_inputs(self.root, k, self.item) == self.digest:
                try:
                    done[k] = load_stage(self.root, k, self.item, cls)
                except DataError:
                    pass  # unreadable: rerun it
        return done

    def load(self, index: int, cls: type[T]) -> T:
        """The record of a finished item (:func:`load_stage`; its large arrays memory-mapped)."""
        return load_stage(self.root, index, self.item, cls)

    def save(self, index: int, record) -> None:
        """Keep a finished item's record (atomically)."""
        if self.root is not None:
            save_stage(self.root, index, self.item, record, inputs=self.digest)

    def clear(self) -> None:
        """Remove the item records (the stage's own record holds them all)."""
        if self.root is not None:
            shutil.rmtree(self.root, ignore_errors=True)
