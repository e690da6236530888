"""A tabulated ephemeris (positions, optionally velocities, against time) with interpolation.

Built from arrays; the CSV file ``t_s,x_m,y_m,z_m[,vx_m_s,vy_m_s,vz_m_s]`` is read and
written by :mod:`monostereo.io.tables` (``read_ephemeris``, ``write_ephemeris``).

Interpolation: piecewise cubic Hermite when velocities are present (position and velocity
continuous; error ~ h^4 |r''''| / 384 for a step h), otherwise Lagrange polynomials on a
sliding window of 8 samples (degree 7; the window is centred on the interval of t and
clipped at the ends of the table), the velocity being the derivative of the same
polynomial. No extrapolation: a time outside the table is an error.

Convention: SI (s, m, m/s); the frame of the table is whatever frame the file is in (the
class does not rotate anything).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from monostereo.errors import InputError

__all__ = ["Ephemeris", "LAGRANGE_POINTS", "POSITION_COLUMNS", "VELOCITY_COLUMNS"]

#: Samples in the sliding Lagrange window (degree 7).
LAGRANGE_POINTS = 8
POSITION_COLUMNS = ("t_s", "x_m", "y_m", "z_m")
VELOCITY_COLUMNS = ("vx_m_s", "vy_m_s", "vz_m_s")


@dataclass(frozen=True)
class Ephemeris:
    """Tabulated states with interpolation.

    Parameters
    ----------
    t_s : (n,) array_like
        Strictly increasing times (s).
    r_m : (n, 3) array_like
        Positions (m).
    v_m_s : (n, 3) array_like, optional
        Velocities (m/s); with them the interpolation is cubic Hermite.
    method : {"hermite", "lagrange"}, optional
        Default: ``hermite`` if velocities are given, else ``lagrange``.

    Convention: SI; frame = the table's frame.

    >>> t = np.arange(10.0)
    >>> eph = Ephemeris(t, np.stack([t**2, t, 0 * t], axis=1))
    >>> r, v = eph.state(2.5)
    >>> r.round(9).tolist(), v.round(9).tolist()
    ([6.25, 2.5, 0.0], [5.0, 1.0, 0.0])
    """

    t_s: np.ndarray
    r_m: np.ndarray
    v_m_s: np.ndarray | None = None
    method: str | None = None

    def __post_init__(self):
        t = np.asarray(self.t_s, dtype=float)
        r = np.asarray(self.r_m, dtype=float)
        if t.ndim != 1 or t.size < 2:
            raise InputError(f"ephemeris times have shape {t.shape}: expected (n,) with n >= 2")
        if r.shape != (t.size, 3):
            raise InputError(f"ephemeris positions have shape {r.shape}: expected ({t.size}, 3)")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(r))):
            raise InputError("ephemeris contains NaN or inf: remove or fill those rows")
        d = np.diff(t)
        if np.any(d <= 0):
            k = int(np.argmax(d <= 0))
            raise InputError(
                f"ephemeris times are not strictly increasing: t[{k}] = {float(t[k])!r} s, t[{k + 1}] = {float(t[k + 1])!r} s; "
                "sort the table and remove duplicate times"
            )
        v = None
        if self.v_m_s is not None:
            v = np.asarray(self.v_m_s, dtype=float)
            if v.shape != (t.size, 3) or not np.all(np.isfinite(v)):
                raise InputError(f"ephemeris velocities have shape {v.shape} or non-finite values: expected ({t.size}, 3) finite")
        method = self.method or ("hermite" if v is not None else "lagrange")
        if method not in ("hermite", "lagrange"):
            raise InputError(f"ephemeris method = {method!r}: choose 'hermite' or 'lagrange'")
        if method == "hermite" and v is None:
            raise InputError("ephemeris method 'hermite' needs velocities (vx_m_s, vy_m_s, vz_m_s): use 'lagrange'")
        if method == "lagrange" and t.size < 2:
            raise InputError("Lagrange interpolation needs at least 2 samples")
        for name, a in (("t_s", t), ("r_m", r), ("v_m_s", v)):
            if a is not None:
                a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "method", method)

    # ------------------------------------------------------------ interpolation
    @property
    def span(self) -> tuple[float, float]:
        """(first, last) time of the table (s)."""
        return float(self.t_s[0]), float(self.t_s[-1])

    def state(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated position (m) and velocity (m/s), shape ``t.shape + (3,)``.

        Raises :class:`~monostereo.errors.InputError` naming t and the table span when t is
        outside it.
        """
        t_in = np.asarray(t, dtype=float)
        tq = t_in.reshape(-1)
        lo, hi = self.span
        outside = ~((tq >= lo) & (tq <= hi))
        if np.any(outside):
            bad = float(tq[outside][0])
            raise InputError(
                f"t = {bad!r} s is outside the ephemeris span [{lo!r}, {hi!r}] s: no extrapolation; "
                "extend the table or choose times inside it"
            )
        n = self.t_s.size
        k = np.clip(np.searchsorted(self.t_s, tq, side="right") - 1, 0, n - 2)
        if self.method == "hermite":
            r, v = self._hermite(tq, k)
        else:
            r, v = self._lagrange(tq, k)
        return r.reshape(t_in.shape + (3,)), v.reshape(t_in.shape + (3,))

    def _hermite(self, tq, k):
        t0, t1 = self.t_s[k], self.t_s[k + 1]
        h = (t1 - t0)[:, None]
        s = ((tq - t0) / (t1 - t0))[:, None]
        p0, p1 = self.r_m[k], self.r_m[k + 1]
        m0, m1 = self.v_m_s[k] * h, self.v_m_s[k + 1] * h
        s2, s3 = s * s, s * s * s
        r = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1
        dr = (6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * p1 + (3 * s2 - 2 * s) * m1
        return r, dr / h

    def _lagrange(self, tq, k):
        n = self.t_s.size
        m = min(LAGRANGE_POINTS, n)
        start = np.clip(k - (m // 2 - 1), 0, n - m)
        idx = start[:, None] + np.arange(m)[None, :]  # (q, m)
        tn = self.t_s[idx]
        # Centre and scale times for conditioning.
        centre = tn[:, m // 2 - 1 : m // 2].copy()
        scale = (tn[:, -1:] - tn[:, :1])
        x = (tn - centre) / scale
        xq = ((tq[:, None] - centre) / scale)  # (q, 1)
        diff = xq - x  # (q, m)
        r = np.zeros((tq.size, 3))
        dr = np.zeros((tq.size, 3))
        for j in range(m):
            others = [i for i in range(m) if i != j]
            denom = np.prod(x[:, [j]] - x[:, others], axis=1)  # (q,)
            num_terms = diff[:, others]  # (q, m-1)
            lj = np.prod(num_terms, axis=1) / denom
            # derivative: sum over l of prod over others except l
            dlj = np.zeros(tq.size)
            for a in range(m - 1):
                dlj += np.prod(np.delete(num_terms, a, axis=1), axis=1)
            dlj /= denom
            y = self.r_m[idx[:, j]]
            r += lj[:, None] * y
            dr += dlj[:, None] * y
        return r, dr / scale
