"""Robust statistics of residuals and height differences (pure numpy).

:func:`nmad`: the normalised median absolute deviation, a robust standard deviation: for a
normal sample it tends to the standard deviation (1.4826 = 1 / Phi^-1(3/4); Hoehle & Hoehle
2009, "Accuracy assessment of digital elevation models by means of robust statistical methods").
"""

from __future__ import annotations

import numpy as np

__all__ = ["nmad"]


def nmad(values) -> float:
    """Normalised median absolute deviation, 1.4826 median |v - median v| (NaN for no values).

    >>> round(nmad([1.0, 2.0, 3.0, np.nan]), 4)
    1.4826
    """
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if not v.size:
        return float("nan")
    return float(1.4826 * np.median(np.abs(v - np.median(v))))
