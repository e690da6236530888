"""Plain data for JSON files: numpy arrays and scalars, paths, tuples -> lists, floats, str.

One home for the conversion used by stage records, summaries and the CLI's ``--json``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plain_data", "json_ready"]


def plain_data(value: Any) -> Any:
    """Arrays -> lists, numpy scalars -> Python scalars, paths -> str; NaN/inf are kept.

    >>> plain_data({"a": np.arange(2), "b": np.float32(0.5), 3: (Path("x"),)})
    {'a': [0, 1], 'b': 0.5, '3': ['x']}
    """
    if isinstance(value, dict):
        return {str(k): plain_data(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_data(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain_data(value.tolist())
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, Path):
        return str(value)
    return value


def json_ready(value: Any) -> Any:
    """Like :func:`plain_data`, with NaN/inf -> None, so the result is strict JSON.

    >>> json_ready([1.0, float("nan"), np.inf])
    [1.0, None, None]
    """
    v = plain_data(value)
    if isinstance(v, dict):
        return {k: json_ready(x) for k, x in v.items()}
    if isinstance(v, list):
        return [json_ready(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
