"""Resumable stage records: dataclasses of arrays written atomically to ``OUT/stages/NN_name/``.

A stage record is a dataclass whose numpy-array fields go to ``arrays.npz`` and whose other
fields (numbers, strings, lists, dicts) go to ``meta.json``. The stage folder is written
under a temporary name and renamed when complete, so a failed run never leaves a
half-written stage that a later ``--from`` would pick up.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from monostereo.errors import DataError

__all__ = ["json_ready", "stage_dir", "save_stage", "load_stage", "clear_stages_from"]

T = TypeVar("T")


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, Path):
        return str(value)
    return value


def json_ready(value: Any) -> Any:
    """Like the stage JSON, with NaN/inf -> None (strict JSON)."""
    v = _jsonable(value)
    if isinstance(v, dict):
        return {k: json_ready(x) for k, x in v.items()}
    if isinstance(v, list):
        return [json_ready(x) for x in v]
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def stage_dir(out_dir: str | os.PathLike, number: int, name: str) -> Path:
    """``OUT/stages/NN_name``."""
    return Path(out_dir) / "stages" / f"{number:02d}_{name}"


def save_stage(out_dir, number: int, name: str, record) -> Path:
    """Write a stage record atomically (temporary folder, then rename)."""
    final = stage_dir(out_dir, number, name)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.{os.getpid()}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    arrays, meta = {}, {}
    for f in dataclasses.fields(record):
        v = getattr(record, f.name)
        if isinstance(v, np.ndarray):
            arrays[f.name] = v
        else:
            meta[f.name] = _jsonable(v)
    with open(tmp / "arrays.npz", "wb") as fh:
        np.savez(fh, **arrays)
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1), encoding="utf-8")
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    return final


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
        with np.load(d / "arrays.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise DataError(
            f"stage {number} ({name}) has no complete record in {str(d)!r} ({type(exc).__name__}): "
            f"resume from an earlier stage, e.g. --from {number}"
        ) from None
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {k: v for k, v in {**meta, **arrays}.items() if k in names}
    missing = names - set(kwargs)
    if missing:
        raise DataError(
            f"stage {number} ({name}) record in {str(d)!r} lacks {sorted(missing)} (written by another version): "
            f"rerun with --from {number}"
        )
    return cls(**kwargs)


def clear_stages_from(out_dir, number: int) -> None:
    """Remove the records of stages >= ``number`` (they are about to be recomputed)."""
    root = Path(out_dir) / "stages"
    if not root.is_dir():
        return
    for d in root.iterdir():
        head = d.name.split("_", 1)[0]
        if d.is_dir() and head.isdigit() and int(head) >= number:
            shutil.rmtree(d)
