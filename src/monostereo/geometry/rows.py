"""Rows times a small matrix, fast: ``(a - before) @ M + after`` for (N, k) points.

The one home of this product (points into a frame, e.g. object -> product frame,
:class:`monostereo.planet.product_frame.ProductFrame`). A numba loop, not ``@`` or
``np.dot``: for (N, 3) x (3, 3) numpy's matmul takes a slow path (~10x), BLAS's threads make
``np.dot`` 0.1-1 s for 2.7 M points on a busy 2-core machine, einsum and the origin's
subtraction take 0.1-0.3 s; the loop ~0.02 s.

Convention: rows are points (or vectors) ``a[i]``; ``M`` acts on the right, so a rotation
``R_target_from_source`` maps source rows into target rows as ``rows_dot(a, R.T)``.
"""

from __future__ import annotations

import numba
import numpy as np

from monostereo.errors import DataError

__all__ = ["rows_dot", "fixed_subset"]


def rows_dot(a, M, *, before=None, after=None) -> np.ndarray:
    """``(a - before) @ M + after`` for (N, k) rows and a small (k, m) matrix.

    Float32 rows with a float32 matrix stay float32 (as einsum); otherwise float64.

    Raises
    ------
    DataError
        The rows do not have k columns.

    >>> rows_dot(np.array([[1.0, 2.0, 3.0]]), np.eye(3)[:, ::-1], before=[1.0, 0.0, 0.0]).tolist()
    [[3.0, 2.0, 0.0]]
    """
    a = np.asarray(a)
    dt = np.float32 if (a.dtype == np.float32 and np.asarray(M).dtype == np.float32) else np.float64
    a = np.ascontiguousarray(a, dtype=dt)
    M = np.ascontiguousarray(M, dtype=dt)
    k, m = M.shape
    if a.ndim != 2 or a.shape[1] != k:
        raise DataError(f"rows of shape {a.shape} do not fit a ({k}, {m}) matrix: give (N, {k}) rows")
    b = np.zeros(k, dt) if before is None else np.asarray(before, dt)
    c = np.zeros(m, dt) if after is None else np.asarray(after, dt)
    return _rows_dot_kernel(a, M, b, c)


@numba.njit(cache=True)
def _rows_dot_kernel(a, M, before, after):  # pragma: no cover - compiled
    n, k = a.shape
    m = M.shape[1]
    out = np.empty((n, m), a.dtype)
    zero = M[0, 0] - M[0, 0]  # 0 in the rows' precision (float32 stays float32)
    for i in range(n):
        for j in range(m):
            s = zero
            for q in range(k):
                s += (a[i, q] - before[q]) * M[q, j]
            out[i, j] = s + after[j]
    return out


def fixed_subset(n: int, n_max: int) -> np.ndarray:
    """All of ``range(n)``, or a sorted uniform random subset of ``n_max`` of them (seed 0: the
    same rows on every run).

    >>> fixed_subset(3, 5).tolist(), len(fixed_subset(10, 4)), bool(np.all(np.diff(fixed_subset(10, 4)) > 0))
    ([0, 1, 2], 4, True)
    """
    if n <= n_max:
        return np.arange(n)
    return np.sort(np.random.default_rng(0).choice(n, n_max, replace=False))
