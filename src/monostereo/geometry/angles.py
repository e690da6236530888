"""Angles between vectors, well conditioned everywhere.

``arccos`` of a dot product loses half the digits near 0 and pi and returns NaN when rounding
lifts the cosine past 1 (it does, on some processors, for parallel unit vectors); ``atan2`` of
the sine and the cosine does neither. This module is the one home of that angle.
"""

from __future__ import annotations

import numpy as np

__all__ = ["angle_between", "median_angle_deg"]


def angle_between(a, b, *, axis: int = -1) -> np.ndarray | float:
    """Angle (rad, in [0, pi]) between vectors ``a`` and ``b``, as ``atan2(|a x b|, a . b)``.

    Parameters
    ----------
    a, b : array_like, shape (..., 3)
        Vectors in any common length unit; they need not be unit vectors. Broadcast together.
    axis : int, keyword-only
        The axis that holds the three components.

    Returns
    -------
    float or ndarray
        The angle in radians; a Python float for two single vectors.

    Examples
    --------
    >>> round(float(angle_between([1.0, 0, 0], [1.0, 1e-9, 0])), 18)
    1e-09
    >>> float(angle_between([1.0, 0, 0], [-2.0, 0, 0])) == float(np.pi)
    True
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    sine = np.linalg.norm(np.cross(a, b, axis=axis), axis=axis)
    cosine = np.sum(a * b, axis=axis)
    angle = np.arctan2(sine, cosine)
    return float(angle) if np.ndim(angle) == 0 else angle


def median_angle_deg(angles) -> float:
    """The median (deg) of the finite ``angles`` (rad); NaN when none is finite.

    >>> median_angle_deg(np.radians([10.0, 20.0, np.nan, 40.0]))
    20.0
    """
    a = np.asarray(angles)
    fin = np.isfinite(a)
    return float(np.degrees(np.median(a[fin]))) if fin.any() else float("nan")
