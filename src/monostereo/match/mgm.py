"""More Global Matching (MGM) on a census cost, in numba: a matcher for any rectified pair or tile.

Facciolo, de Franchis & Meinhardt (2015), "MGM: A Significantly More Global Matching for
Stereovision", BMVC. Semi-global matching (Hirschmüller 2008) aggregates the matching cost
``C(p, d)`` along 1-D scan lines; each path ``L_r`` sees only the pixels on its line, which
leaves the streaks SGM is known for. MGM conditions each path on TWO neighbouring
predecessors, ``p - r`` and ``p - r_perp`` (the direction turned by 90 degrees):

    L_r(p, d) = C(p, d) + 1/2 sum_{x in {r, r_perp}} [ min_d' ( L_r(p - x, d') + V(d, d') ) - min_k L_r(p - x, k) ]

with the SGM penalty ``V = 0`` for ``d' = d``, ``P1`` for ``|d - d'| = 1`` and ``P2`` beyond,
and ``S(p, d) = sum_r L_r(p, d)`` over 8 directions. Each recursion is a 2-D scan (every
predecessor computed before its successor), so information reaches a pixel from a quarter
plane rather than a line.

The cost is the Hamming distance of census codes (Zabih & Woodfill 1994), which is invariant
to any monotonic change of the grey values (gain, offset, gamma) between the frames.

:func:`match_rectified` is the whole matcher on plain arrays (a tile of a rectified pair):
census -> cost volume -> MGM -> winner-take-all with a uniqueness test -> the right-to-left
map from the SAME aggregated volume (no second aggregation) -> left-right check with a
tolerance -> sub-pixel refinement by the V-shaped (equiangular) fit where the cost curve is
well-conditioned -> a confidence in [0, 1] per match.

Convention: disparity ``d = col_left - col_right`` (pixels) on the same row; pixels (col,
row), row down, origin at the centre of the top-left pixel. Arrays are indexed ``[row, col]``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from monostereo.errors import InputError

__all__ = ["RectifiedDisparity", "diagnose", "searchable_pixels", "census_transform", "match_rectified", "mgm_aggregate",
           "cost_volume"]


@dataclass(frozen=True)
class RectifiedDisparity:
    """Result of a matcher on one rectified pair (or tile).

    Attributes
    ----------
    disparity : (H, W) float32 ndarray
        ``col_left - col_right`` (px), NaN where there is no valid match.
    confidence : (H, W) float32 ndarray
        In [0, 1] where valid (0 elsewhere): the product of the left-right agreement
        ``1 - |d_l - d_r| / (tol + 1)``, the uniqueness ``(1 - S_1 / S_2) / 0.1`` clipped to [0, 1]
        and the cost curvature scaled to [0, 1] (see :func:`match_rectified`).
    n_rejected_lr : int
        Pixels with a winner that the left-right check rejected.
    n_rejected_unique : int
        Pixels whose best and second-best aggregated costs were too close.
    at_range_edge : float
        Fraction of the valid matches at the first or last disparity of the search range
        (a wrong offset or range piles matches up there).
    fraction_valid : float
        Valid matches / usable left pixels whose search range meets the right image.
    diagnostics : tuple of str
        Warnings about the result (see :func:`diagnose`), empty when it looks sound.
    winner_cost : float
        MGM: the median census cost of the winners as a share of the census bits (0.1-0.2
        when the pair matches; near 0.5, what unrelated pixels cost, when it does not). NaN
        for SGBM.
    range_edge : (H, W) bool ndarray or None
        The pixels whose winner sat at the first or last disparity searched: rejected (the
        cost minimum may lie outside the range), and counted in ``at_range_edge``.
    """

    disparity: np.ndarray
    confidence: np.ndarray
    n_rejected_lr: int
    n_rejected_unique: int
    at_range_edge: float
    fraction_valid: float = float("nan")
    diagnostics: tuple = ()
    winner_cost: float = float("nan")
    range_edge: np.ndarray | None = None


@numba.njit(cache=True, inline="always")
def _popcount64(x):  # pragma: no cover - compiled
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return (x * np.uint64(0x0101010101010101)) >> np.uint64(56)


@numba.njit(cache=True)
def _census_kernel(img, hw, hh, out):  # pragma: no cover - compiled
    """Census codes: one bit per neighbour of a (2 hw + 1) x (2 hh + 1) window, set where the
    neighbour is darker than the centre; the window is clamped at the image border (edge
    replication). ``img`` is the image padded by (hh, hw) replicated pixels; the loop over
    columns is innermost and branch-free (vectorised)."""
    h, w = out.shape
    for r in range(h):
        row = out[r]
        row[:] = 0
        centre = img[r + hh, hw : hw + w]
        for dr in range(-hh, hh + 1):
            src = img[r + hh + dr]
            for dc in range(-hw, hw + 1):
                if dr == 0 and dc == 0:
                    continue
                for c in range(w):
                    row[c] = (row[c] << np.uint64(1)) | np.uint64(src[hw + dc + c] < centre[c])


def census_transform(image, *, window=(7, 7)) -> np.ndarray:
    """Census transform (uint64 codes) of a grey image, window ``(cols, rows)`` (odd, <= 63 bits).

    The code depends only on the ORDER of the grey values: any strictly increasing change of
    the grey values (gain, offset, gamma) leaves it unchanged.

    >>> img = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]])
    >>> int(census_transform(img, window=(3, 3))[1, 1]) == 0b11110000
    True
    """
    wc, wr = (int(v) for v in window)
    if wc % 2 == 0 or wr % 2 == 0 or wc < 3 or wr < 3 or wc * wr - 1 > 63:
        raise InputError(f"window = {window!r}: expected odd (cols, rows) >= 3 with cols * rows - 1 <= 63, e.g. (7, 7)")
    a = np.nan_to_num(np.asarray(image, dtype=np.float32), nan=0.0)
    padded = np.ascontiguousarray(np.pad(a, ((wr // 2, wr // 2), (wc // 2, wc // 2)), mode="edge"))
    out = np.empty(a.shape, np.uint64)
    _census_kernel(padded, wc // 2, wr // 2, out)
    return out


@numba.njit(cache=True)
def _cost_kernel(cl, cr, ml, mr, lo, num, outside, out):  # pragma: no cover - compiled
    """``out[r, c, i]`` = popcount(cl[r, c] ^ cr[r, c - lo - i]) where both pixels are usable,
    ``outside`` elsewhere. The right row is copied into a padded buffer (codes and usability),
    so the loop over disparities has no branch."""
    h, w = cl.shape
    pad = abs(lo) + num + 1
    codes = np.zeros(w + 2 * pad, np.uint64)
    usable = np.zeros(w + 2 * pad, np.uint8)
    for r in range(h):
        usable[:] = 0
        for x in range(w):
            codes[pad + x] = cr[r, x]
            usable[pad + x] = np.uint8(mr[r, x])
        for c in range(w):
            o = out[r, c]
            if not ml[r, c]:
                o[:] = outside
                continue
            a = cl[r, c]
            base = pad + c - lo
            for i in range(num):
                k = base - i
                v = np.uint8(_popcount64(a ^ codes[k]))
                o[i] = v if usable[k] else outside


def cost_volume(census_left, census_right, *, min_disparity: int, num_disparities: int, bits: int,
                mask_left=None, mask_right=None) -> np.ndarray:
    """Census matching cost ``C[row, col, i]`` (uint8, disparity innermost) of disparity ``min_disparity + i``.

    Where the right pixel ``col - d`` leaves the image, or either pixel is outside its mask,
    the cost is ``bits // 2`` (what a random code pair costs on average): neutral, so the
    aggregation carries the neighbours' disparity in and nothing is matched to the filled
    (made-up) grey values outside a footprint.
    """
    h, w = census_left.shape
    ml = np.ones((h, w), np.bool_) if mask_left is None else np.ascontiguousarray(mask_left, dtype=np.bool_)
    mr = np.ones((h, w), np.bool_) if mask_right is None else np.ascontiguousarray(mask_right, dtype=np.bool_)
    out = np.empty((h, w, int(num_disparities)), np.uint8)
    _cost_kernel(np.ascontiguousarray(census_left), np.ascontiguousarray(census_right), ml, mr, int(min_disparity),
                 int(num_disparities), np.uint8(int(bits) // 2), out)
    return out


#: Sentinel of the padded path buffers (index 0 and nd + 1): larger than any path cost.
_BIG = 16000
#: Fixed-point scale of the path costs: ``L`` is stored as the integer ``_SCALE * L`` (int16),
#: the halving of MGM's two messages rounded down to 1 / _SCALE of a cost unit.
_SCALE = 4


_I32 = np.int32


@numba.njit(cache=True, inline="always")
def _update2(La, ma, Lb, mb, Cx, Sx, Lo, P1, P2, nd):  # pragma: no cover - compiled
    """Two predecessors: ``Lo[1 + d] = s C[d] + (m_a(d) + m_b(d)) / 2`` (s = _SCALE, the halving
    rounded down), ``Sx += Lo``; returns min Lo.

    ``m_q(d) = min(L_q[d], L_q[d -+ 1] + P1, min L_q + P2) - min L_q`` (the SGM message); the
    buffers ``L`` (int32) hold ``nd + 2`` values with ``_BIG`` at both ends, so the loop is
    branch-free. Every intermediate is cast to int32: numba widens integer arithmetic to
    int64, which LLVM vectorises at 4 lanes instead of 8 (3x slower, measured)."""
    capa = _I32(ma + P2)
    capb = _I32(mb + P2)
    mab = _I32(ma + mb)
    mn = _I32(_BIG)
    for d in range(nd):
        ta = _I32(min(_I32(min(_I32(La[d]), _I32(La[d + 2])) + P1), _I32(La[d + 1])))
        tb = _I32(min(_I32(min(_I32(Lb[d]), _I32(Lb[d + 2])) + P1), _I32(Lb[d + 1])))
        t = _I32(_I32(_I32(min(ta, capa)) + _I32(min(tb, capb))) - mab)
        v = _I32(_I32(_SCALE * _I32(Cx[d])) + _I32(t >> 1))
        Lo[d + 1] = v
        Sx[d] = np.int16(_I32(Sx[d]) + v)
        mn = _I32(min(mn, v))
    return mn


@numba.njit(cache=True, inline="always")
def _update1(La, ma, Cx, Sx, Lo, P1, P2, nd):  # pragma: no cover - compiled
    """One predecessor (at the image border): ``Lo = s C + m_a``."""
    capa = _I32(ma + P2)
    mn = _I32(_BIG)
    for d in range(nd):
        ta = _I32(min(_I32(min(_I32(La[d]), _I32(La[d + 2])) + P1), _I32(La[d + 1])))
        v = _I32(_I32(_SCALE * _I32(Cx[d])) + _I32(_I32(min(ta, capa)) - ma))
        Lo[d + 1] = v
        Sx[d] = np.int16(_I32(Sx[d]) + v)
        mn = _I32(min(mn, v))
    return mn


@numba.njit(cache=True, inline="always")
def _update0(Cx, Sx, Lo, nd):  # pragma: no cover - compiled
    """No predecessor (the first pixel of a path): ``Lo = s C``."""
    mn = _I32(_BIG)
    for d in range(nd):
        v = _I32(_SCALE * _I32(Cx[d]))
        Lo[d + 1] = v
        Sx[d] = np.int16(_I32(Sx[d]) + v)
        mn = _I32(min(mn, v))
    return mn


@numba.njit(cache=True, nogil=True)
def _sweep_along(C, S, down, forward, P1, P2):  # pragma: no cover - compiled
    """One MGM recursion sweeping the rows (``down``: s = +1, top to bottom, else -1) and
    each row (``forward``: left to right, t = +1, else -1): predecessors (x - t, y) and
    (x, y - s) (r = (t, 0) with r_perp = (0, s), or the pair the other way round).

    Serial along the row (each pixel needs its neighbour's minimum). The same-row
    predecessor is read from a small int32 ping-pong buffer, then copied into the row
    buffer: read back from the row buffer it was just written to, LLVM's vectorised loop
    falls back to its scalar version (4x slower, measured); two such recursions interleaved
    in one loop were slower than one after the other (measured)."""
    h, w, nd = C.shape
    Lp = np.full((w, nd + 2), _BIG, np.int32)
    Lc = np.full((w, nd + 2), _BIG, np.int32)
    t0 = np.full(nd + 2, _BIG, np.int32)
    t1 = np.full(nd + 2, _BIG, np.int32)
    mp = np.zeros(w, np.int32)
    mc = np.zeros(w, np.int32)
    for iy in range(h):
        y = iy if down else h - 1 - iy
        Cy = C[y]
        Sy = S[y]
        m0 = _I32(0)
        for ix in range(w):
            x = ix if forward else w - 1 - ix
            if iy == 0:
                if ix == 0:
                    m1 = _update0(Cy[x], Sy[x], t1, nd)
                else:
                    m1 = _update1(t0, m0, Cy[x], Sy[x], t1, P1, P2, nd)
            elif ix == 0:
                m1 = _update1(Lp[x], mp[x], Cy[x], Sy[x], t1, P1, P2, nd)
            else:
                m1 = _update2(t0, m0, Lp[x], mp[x], Cy[x], Sy[x], t1, P1, P2, nd)
            Lc[x, :] = t1
            mc[x] = m1
            m0 = m1
            t0, t1 = t1, t0
        Lp, Lc = Lc, Lp
        mp, mc = mc, mp


@numba.njit(cache=True, nogil=True)
def _sweep_diagonal(C, S, down, P1, P2):  # pragma: no cover - compiled
    """One MGM recursion sweeping the rows (``down``: s = +1, else -1): r = (1, s) with
    r_perp = (-1, s), predecessors (x - 1, y - s) and (x + 1, y - s), both in the previous row
    (every pixel of a row is independent of the others)."""
    h, w, nd = C.shape
    Lp = np.full((w, nd + 2), _BIG, np.int16)
    Lc = np.full((w, nd + 2), _BIG, np.int16)
    mp = np.zeros(w, np.int32)
    mc = np.zeros(w, np.int32)
    for iy in range(h):
        y = iy if down else h - 1 - iy
        Cy = C[y]
        Sy = S[y]
        for x in range(w):
            if iy == 0 or w == 1:
                mc[x] = _update0(Cy[x], Sy[x], Lc[x], nd)
            elif x == 0:
                mc[x] = _update1(Lp[x + 1], mp[x + 1], Cy[x], Sy[x], Lc[x], P1, P2, nd)
            elif x == w - 1:
                mc[x] = _update1(Lp[x - 1], mp[x - 1], Cy[x], Sy[x], Lc[x], P1, P2, nd)
            else:
                mc[x] = _update2(Lp[x - 1], mp[x - 1], Lp[x + 1], mp[x + 1], Cy[x], Sy[x], Lc[x], P1, P2, nd)
        Lp, Lc = Lc, Lp
        mp, mc = mc, mp


@numba.njit(cache=True, nogil=True)
def _transpose_copy(C, out):  # pragma: no cover - compiled
    """``out[x, y, :] = C[y, x, :]`` in 32 x 32 pixel blocks (the disparities stay contiguous)."""
    h, w, nd = C.shape
    for y0 in range(0, h, 32):
        for x0 in range(0, w, 32):
            for y in range(y0, min(y0 + 32, h)):
                for x in range(x0, min(x0 + 32, w)):
                    out[x, y, :] = C[y, x, :]


@numba.njit(cache=True, nogil=True)
def _add_transposed(S, ST):  # pragma: no cover - compiled
    """``S[y, x, :] += ST[x, y, :]`` in 32 x 32 pixel blocks."""
    h, w, nd = S.shape
    for y0 in range(0, h, 32):
        for x0 in range(0, w, 32):
            for y in range(y0, min(y0 + 32, h)):
                for x in range(x0, min(x0 + 32, w)):
                    a = S[y, x]
                    b = ST[x, y]
                    for d in range(nd):
                        a[d] = np.int16(_I32(a[d]) + _I32(b[d]))


def _aggregate_int(C, P1: int, P2: int, n_paths: int, threads: int) -> np.ndarray:
    """``_SCALE S`` (int16) of the integer cost volume ``C`` (uint8), penalties in cost units.

    One sweep per recursion (8: along the rows 4, the row diagonals 2, the columns 2 as the
    row diagonals of the transposed volume: swept column by column in place, every step
    touches a new memory page, 3-4x slower, measured; 4: along the rows); with 2 threads
    each half of the sweeps adds into its own volume (the kernels release the GIL). A sweep keeps only its two row buffers (``nd + 2`` values per pixel),
    which stay in the processor's L2 cache (three recursions' buffers in one sweep did not:
    2-5x slower, measured)."""
    h, w, nd = C.shape
    p1, p2 = np.int32(_SCALE * P1), np.int32(_SCALE * P2)
    jobs = [lambda S: _sweep_along(C, S, True, True, p1, p2), lambda S: _sweep_along(C, S, True, False, p1, p2),
            lambda S: _sweep_along(C, S, False, True, p1, p2), lambda S: _sweep_along(C, S, False, False, p1, p2)]
    if n_paths == 8:
        def columns(S):
            CT = np.empty((w, h, nd), C.dtype)
            _transpose_copy(C, CT)
            ST = np.zeros((w, h, nd), np.int16)
            _sweep_diagonal(CT, ST, True, p1, p2)
            _sweep_diagonal(CT, ST, False, p1, p2)
            _add_transposed(S, ST)

        jobs = jobs[:2] + [lambda S: _sweep_diagonal(C, S, True, p1, p2), lambda S: _sweep_diagonal(C, S, False, p1, p2)] \
            + jobs[2:] + [columns]
    if threads <= 1:
        S = np.zeros((h, w, nd), np.int16)
        for job in jobs:
            job(S)
        return S
    from concurrent.futures import ThreadPoolExecutor

    half = (len(jobs) + 1) // 2
    groups = [jobs[:half], jobs[half:]]

    def run(group):
        S = np.zeros((h, w, nd), np.int16)
        for job in group:
            job(S)
        return S

    with ThreadPoolExecutor(2) as pool:
        a, b = pool.map(run, groups)
    a += b
    return a


def _check_penalties(P1, P2, bits):
    if not (0 <= P1 <= P2):
        raise InputError(f"P1 = {P1!r}, P2 = {P2!r}: expected 0 <= P1 <= P2")
    # _SCALE S <= 8 _SCALE (max cost + P2) must fit in int16
    if 8 * _SCALE * (int(bits) + P2) > 32000:
        raise InputError(f"P2 = {P2!r}: expected at most {32000 // (8 * _SCALE) - int(bits)} (the aggregated cost "
                         "is int16)")


def mgm_aggregate(cost, *, P1: float, P2: float, n_paths: int = 8, threads: int | None = None) -> np.ndarray:
    """MGM aggregation ``S = sum_r L_r`` (float32, the shape of ``cost``) over 4 or 8 recursions.

    ``cost[row, col, i]``: the matching cost of disparity index i, an integer from 0 to 255
    (a census cost; other values are rounded), P1 and P2 rounded to integers. The sum is
    computed in int16 fixed point, to 1/4 of a cost unit per step of a path (the halving of
    the two messages rounded down; at most 32 (max cost + P2) < 32000). ``threads``
    (default: 2 if the machine has 2 or more cores, else 1): the sweeps run in that many
    threads, each adding into its own volume.
    """
    if n_paths not in (4, 8):
        raise InputError(f"n_paths = {n_paths!r}: expected 4 or 8")
    c = np.asarray(cost)
    C = np.ascontiguousarray(np.clip(np.rint(c), 0, 255).astype(np.uint8))
    p1, p2 = int(round(P1)), int(round(P2))
    _check_penalties(p1, p2, int(C.max()) if C.size else 0)
    n_threads = min(2, os.cpu_count() or 1) if threads is None else max(1, int(threads))
    return _aggregate_int(C, p1, p2, n_paths, n_threads).astype(np.float32) * np.float32(1.0 / _SCALE)


@numba.njit(cache=True)
def _select(S, C, max_cost, lo, uniq, tol, min_curv, ok_l, ok_r, ext_r, use_ext, disp, conf, at_edge):  # pragma: no cover
    """Winner-take-all, left-right check, sub-pixel and confidence.

    The right-to-left winners are ``ext_r`` (disparity indices per right pixel, from the
    mirrored pair) if ``use_ext``, else from the same volume. A winner at the first or last
    disparity is marked in ``at_edge``, counted (``n_at_edge``) and rejected: the minimum may
    lie outside the range.
    Returns (n_rejected_lr, n_rejected_unique, n_at_edge)."""
    h, w, nd = S.shape
    best_r = np.full((h, w), -1, np.int64)
    n_lr = 0
    n_un = 0
    n_edge = 0
    for r in range(h):
        if use_ext:
            for xr in range(w):
                best_r[r, xr] = ext_r[r, xr]
        # right-to-left winners from the same volume: for right pixel xr, min_i S[r, xr + lo + i, i]
        for xr in range(w if not use_ext else 0):
            bv = _I32(1 << 30)
            bi = -1
            for i in range(max(0, -(xr + lo)), min(nd, w - xr - lo)):
                v = _I32(S[r, xr + lo + i, i])
                if v < bv:
                    bv = v
                    bi = i
            best_r[r, xr] = bi
        for c in range(w):
            disp[r, c] = np.nan
            conf[r, c] = 0.0
            at_edge[r, c] = False
            if not ok_l[r, c]:
                continue
            s = S[r, c]
            # the winner: a vectorised minimum, then its first index
            m = _I32(1 << 30)
            for i in range(nd):
                m = _I32(min(m, _I32(s[i])))
            bi = 0
            while _I32(s[bi]) != m:
                bi += 1
            bv = np.float32(m)
            # second best outside the winner's neighbourhood (+-1): two vectorised minima
            m2 = _I32(1 << 30)
            for i in range(0, max(bi - 1, 0)):
                m2 = _I32(min(m2, _I32(s[i])))
            for i in range(min(bi + 2, nd), nd):
                m2 = _I32(min(m2, _I32(s[i])))
            sv = np.float32(m2) if m2 < (1 << 30) else np.float32(np.inf)
            if sv < np.inf and bv > uniq * sv:  # best not clearly below the second
                n_un += 1
                continue
            d = lo + bi
            xr = c - d
            if not (0 <= xr < w) or not ok_r[r, xr]:
                continue
            if C[r, c, bi] > max_cost:  # the winner's own cost is what unrelated pixels cost
                n_un += 1
                continue
            if bi == 0 or bi == nd - 1:
                n_edge += 1
                at_edge[r, c] = True
                continue
            br = best_r[r, xr]
            diff = abs(br - bi)
            if br < 0 or diff > tol:
                n_lr += 1
                continue
            # sub-pixel: the equiangular (V-shaped) fit, only where the curve is well-conditioned
            off = 0.0
            curv = 0.0
            cm, cp = np.float32(s[bi - 1]), np.float32(s[bi + 1])
            slope = max(cm - bv, cp - bv)
            curv = slope
            if slope > min_curv:
                off = 0.5 * (cm - cp) / slope
            disp[r, c] = np.float32(d + off)
            # confidence: left-right agreement x uniqueness x curvature, each in [0, 1]
            a = 1.0 - diff / (tol + 1.0)
            u = 1.0 - bv / sv if sv < np.inf and sv > 0 else 1.0
            u = min(max(u / 0.1, 0.0), 1.0)  # a 10 % gap to the second best: fully unique
            k = min(curv / (4.0 * min_curv), 1.0) if min_curv > 0 else 1.0
            conf[r, c] = np.float32(a * (0.5 + 0.5 * u) * (0.5 + 0.5 * k))
    return n_lr, n_un, n_edge


def match_rectified(
    left,
    right,
    *,
    min_disparity: int,
    num_disparities: int,
    mask_left=None,
    mask_right=None,
    census_window=(7, 7),
    P1: float = 8.0,
    P2: float = 64.0,
    n_paths: int = 8,
    uniqueness: float = 1.0,
    lr_max_diff_px: int = 2,
    min_curvature: float = 2.0,
    median_size: int = 5,
    max_cost: float = 0.5,
    lr_check: str = "full",
) -> RectifiedDisparity:
    """MGM disparities of a rectified pair (or tile): plain arrays in, disparity + confidence out.

    Parameters
    ----------
    left, right : (H, W) array
        Rectified grey images, any numeric dtype (only the order of grey values within each
        frame matters: the census cost needs no normalisation).
    min_disparity, num_disparities : int
        Search ``[min_disparity, min_disparity + num_disparities)`` px, ``d = col_l - col_r``.
    mask_left, mask_right : (H, W) bool array, optional
        True where the pixel is usable; a left pixel is matched only if it and its right
        match are usable. Outside the masks the census sees the nearest usable grey value
        of the row (no blanket erosion of the footprints).
    census_window : (int, int)
        Census window (cols, rows), odd, at most 63 bits.
    P1, P2 : float
        Smoothness penalties (census bits) for a 1 px step and a larger jump.
    n_paths : {8, 4}
        MGM recursions.
    uniqueness : float
        A winner is kept when its aggregated cost is below ``uniqueness`` times the best cost
        outside its +-1 px neighbourhood (1 = off, the default: with the mirrored left-right
        check the test only removes correct matches; on the motorcycle 0.97 costs 0.4 % of
        the visible pixels and raises bad-1 with holes from 0.069 to 0.071).
    lr_max_diff_px : int
        Largest difference (px) between the left and the right winner.
    min_curvature : float
        Sub-pixel refinement only where the cost rises by more than this (aggregated cost
        units) to the steeper neighbour; elsewhere the whole-pixel winner is kept.
    max_cost : float
        Reject a winner whose own census cost exceeds this share of the census bits (two
        unrelated pixels differ in half the bits): it was chosen by the smoothness alone,
        e.g. a pixel whose match lies outside the other frame.
    lr_check : {"full", "volume"}
        ``"full"`` (default): the right-to-left winners from MGM on the mirrored pair (twice
        the time; the only check that catches pixels whose match lies just outside the other
        frame's footprint, where one volume's two winners agree); ``"volume"``: from the same
        aggregated volume (Hirschmüller 2008, no extra aggregation). On Middlebury's
        motorcycle (no footprint edges) both give the same figures to within 0.002; on the
        rendered scenes of ``benchmarks/dense_quality.py`` ``"volume"`` lets through gross
        mismatches at the footprint edges (DEM RMSE 48 -> 330 m on the demo scene, NMAD
        unchanged).
    median_size : int
        Odd window (px) of the NaN-aware median filter applied to the valid disparities
        (1 = none): it removes the noise of the V-shaped fit without moving depth edges
        (on Middlebury's motorcycle: bad-0.5 on matched visible pixels 0.141 -> 0.096).

    Returns
    -------
    RectifiedDisparity

    Convention: ``d = col_left - col_right`` (px), rows shared.
    """
    a = np.asarray(left)
    b = np.asarray(right)
    if a.ndim != 2 or a.shape != b.shape:
        raise InputError(f"left {a.shape} and right {b.shape}: expected two 2-D images of the same shape")
    num = int(num_disparities)
    if num < 3:
        raise InputError(f"num_disparities = {num_disparities!r}: expected >= 3")
    if not (0 < uniqueness <= 1):
        raise InputError(f"uniqueness = {uniqueness!r}: expected a ratio in (0, 1], e.g. 0.97")
    h, w = a.shape
    ml = np.isfinite(a) if mask_left is None else (np.asarray(mask_left, bool) & np.isfinite(a))
    mr = np.isfinite(b) if mask_right is None else (np.asarray(mask_right, bool) & np.isfinite(b))
    fa, fb = _fill_rows(a, ml), _fill_rows(b, mr)
    bits = int(census_window[0]) * int(census_window[1]) - 1
    p1, p2 = int(round(P1)), int(round(P2))
    _check_penalties(p1, p2, bits)
    if n_paths not in (4, 8):
        raise InputError(f"n_paths = {n_paths!r}: expected 4 or 8")
    n_threads = min(2, os.cpu_count() or 1)
    cl = census_transform(fa, window=census_window)
    cr = census_transform(fb, window=census_window)
    C = cost_volume(cl, cr, min_disparity=int(min_disparity), num_disparities=num, bits=bits, mask_left=ml,
                    mask_right=mr)
    if lr_check == "full":  # the right-to-left winners of the mirrored pair (same disparity range)
        Cm = cost_volume(np.ascontiguousarray(cr[:, ::-1]), np.ascontiguousarray(cl[:, ::-1]), min_disparity=int(min_disparity),
                         num_disparities=num, bits=bits, mask_left=mr[:, ::-1], mask_right=ml[:, ::-1])
        ext = np.ascontiguousarray(np.argmin(_aggregate_int(Cm, p1, p2, n_paths, n_threads), axis=2)[:, ::-1])
        del Cm
    elif lr_check == "volume":
        ext = np.zeros((1, 1), np.int64)
    else:
        raise InputError(f"lr_check = {lr_check!r}: expected 'full' (the mirrored pair, 2x the time) or 'volume'")
    S = _aggregate_int(C, p1, p2, n_paths, n_threads)  # _SCALE S, int16
    disp = np.empty((h, w), np.float32)
    conf = np.empty((h, w), np.float32)
    at_edge = np.empty((h, w), np.bool_)
    n_lr, n_un, n_edge = _select(S, C, np.float32(max_cost * bits), int(min_disparity), np.float32(uniqueness),
                                 int(lr_max_diff_px), np.float32(_SCALE * min_curvature * n_paths), ml, mr,
                                 ext.astype(np.int64), lr_check == "full", disp, conf, at_edge)
    rr, cc = np.nonzero(np.isfinite(disp))
    idx = np.clip(np.rint(disp[rr, cc]).astype(np.int64) - int(min_disparity), 0, num - 1)
    winner_cost = float(np.median(C[rr, cc, idx]) / bits) if len(rr) else 1.0
    del C, S
    if median_size > 1:
        if median_size % 2 == 0:
            raise InputError(f"median_size = {median_size!r}: expected an odd window (px), e.g. 5, or 1 for none")
        disp = _nan_median_filter(disp, median_size)
    n_valid = int(np.isfinite(disp).sum())
    edge = n_edge / (n_valid + n_edge) if n_valid + n_edge else 0.0
    frac = n_valid / max(searchable_pixels(ml, mr, int(min_disparity), num), 1)
    return RectifiedDisparity(disp, conf, int(n_lr), int(n_un), edge, frac,
                              diagnose(edge, frac, int(min_disparity), num, winner_cost=winner_cost), winner_cost,
                              at_edge)


@numba.njit(cache=True)
def _fill_rows_kernel(a, m, out):  # pragma: no cover - compiled
    h, w = a.shape
    for r in range(h):
        last = np.nan
        for c in range(w):
            if m[r, c]:
                last = a[r, c]
            out[r, c] = last
        nxt = np.nan
        for c in range(w - 1, -1, -1):
            if m[r, c]:
                nxt = a[r, c]
            elif np.isnan(out[r, c]):
                out[r, c] = nxt
        for c in range(w):
            if np.isnan(out[r, c]):
                out[r, c] = 0.0


def _fill_rows(image, mask) -> np.ndarray:
    """float32 copy with every unusable pixel set to the nearest usable value of its row (left
    neighbour first): windows that straddle a footprint edge see a continued image, not a step."""
    a = np.asarray(image, dtype=np.float32)
    out = np.empty(a.shape, np.float32)
    _fill_rows_kernel(a, np.asarray(mask, bool), out)
    return out


@numba.njit(cache=True)
def _nan_median(d, half, out):  # pragma: no cover - compiled
    """Median of the finite values in the (2 half + 1)^2 window of every finite pixel."""
    h, w = d.shape
    buf = np.empty((2 * half + 1) ** 2, np.float32)
    for r in range(h):
        for c in range(w):
            if not np.isfinite(d[r, c]):
                out[r, c] = np.nan
                continue
            n = 0
            for rr in range(max(r - half, 0), min(r + half + 1, h)):
                for cc in range(max(c - half, 0), min(c + half + 1, w)):
                    v = d[rr, cc]
                    if np.isfinite(v):  # insertion sort into buf[:n] (no allocation)
                        j = n
                        while j > 0 and buf[j - 1] > v:
                            buf[j] = buf[j - 1]
                            j -= 1
                        buf[j] = v
                        n += 1
            out[r, c] = buf[n // 2] if n % 2 == 1 else np.float32(0.5 * (buf[n // 2 - 1] + buf[n // 2]))


@numba.njit(cache=True)
def _nan_median_at(d, half, rows, cols, out):  # pragma: no cover - compiled
    """:func:`_nan_median` at the listed pixels only."""
    h, w = d.shape
    buf = np.empty((2 * half + 1) ** 2, np.float32)
    for k in range(rows.shape[0]):
        r, c = rows[k], cols[k]
        n = 0
        for rr in range(max(r - half, 0), min(r + half + 1, h)):
            for cc in range(max(c - half, 0), min(c + half + 1, w)):
                v = d[rr, cc]
                if np.isfinite(v):
                    j = n
                    while j > 0 and buf[j - 1] > v:
                        buf[j] = buf[j - 1]
                        j -= 1
                    buf[j] = v
                    n += 1
        out[r, c] = buf[n // 2] if n % 2 == 1 else np.float32(0.5 * (buf[n // 2 - 1] + buf[n // 2]))


def _nan_median_filter(disp, size: int) -> np.ndarray:
    """The NaN-aware median (:func:`_nan_median`), 4-5x faster: OpenCV's median (float32, 3 or
    5 px) where the window is all finite and inside the image, the compiled insertion sort
    at the other finite pixels (near holes and the image border); identical results."""
    half = size // 2
    if size not in (3, 5):
        out = np.empty_like(disp)
        _nan_median(disp, half, out)
        return out
    fin = np.isfinite(disp)
    out = cv2.medianBlur(np.where(fin, disp, np.float32(0.0)).astype(np.float32), size)
    holes = cv2.copyMakeBorder((~fin).astype(np.uint8), half, half, half, half, cv2.BORDER_CONSTANT, value=1)
    near = cv2.dilate(holes, np.ones((size, size), np.uint8))[half:-half, half:-half].astype(bool)
    rr, cc = np.nonzero(near & fin)
    _nan_median_at(disp, half, rr.astype(np.int64), cc.astype(np.int64), out)
    out[~fin] = np.nan
    return out


#: Diagnostic thresholds: share of matches at the ends of the search range (measured on
#: Middlebury's motorcycle: 0.01 % when the range is right, 8.9 % with the disparity offset
#: left out) and the match fraction (about 90 % when right, 6 % with the base reversed).
EDGE_FRACTION_WARN = 0.01
MATCH_FRACTION_WARN = 0.25
WINNER_COST_WARN = 0.3


def searchable_pixels(mask_left, mask_right, min_disparity: int, num_disparities: int) -> int:
    """Usable left pixels whose search range ``col - d`` reaches at least one usable right pixel."""
    ml = np.asarray(mask_left, bool)
    mr = np.asarray(mask_right, bool)
    h, w = ml.shape
    # cumulative count of usable right pixels per row: any in [col - hi, col - lo]?
    cs = np.concatenate([np.zeros((h, 1), np.int64), np.cumsum(mr, axis=1)], axis=1)
    cols = np.arange(w)
    a = np.clip(cols - (min_disparity + num_disparities - 1), 0, w)
    b = np.clip(cols - min_disparity + 1, 0, w)
    reach = (cs[:, b] - cs[:, a]) > 0
    return int((ml & reach).sum())


def diagnose(at_range_edge: float, fraction_valid: float, min_disparity: int, num_disparities: int, *,
             winner_cost: float = float("nan")) -> tuple:
    """Messages for the two silent mistakes of a dense match (empty tuple: none seen).

    * many matches at the first or last disparity searched: the search range misses the
      terrain, most often because a constant disparity offset (the difference of the
      principal points of the rectified frames, Middlebury's ``doffs``) was left out, or
      because the base is reversed (MGM's smoothness keeps many such matches consistent:
      on the motorcycle 48 % pass, 4.6 % at the range's edge);
    * very few valid matches, or winners that cost what unrelated pixels cost (census:
      ``winner_cost`` > 0.3 of the bits): the base is reversed (left and right swapped, or
      the poses of the two frames exchanged), or a pose is wrong.
    """
    out = []
    hi = min_disparity + num_disparities - 1
    if at_range_edge > EDGE_FRACTION_WARN:
        out.append(
            f"{100 * at_range_edge:.1f} % of the dense matches sit at the edge of the disparity search range "
            f"[{min_disparity}, {hi}] px (expected < {100 * EDGE_FRACTION_WARN:g} %): the range misses the "
            "terrain; the likely cause is a disparity offset (the difference of the principal points) left "
            "out, a reversed base (left and right, or the poses of frames 1 and 2, swapped: disparities of the "
            "other sign), or a wrong depth/height range: add the offset to min_disparity, swap the frames "
            "back, or widen the range"
        )
    if fraction_valid < MATCH_FRACTION_WARN or winner_cost > WINNER_COST_WARN:
        out.append(
            f"only {100 * fraction_valid:.1f} % of the searchable pixels found a consistent match (expected "
            f"> {100 * MATCH_FRACTION_WARN:g} %)"
            + (f", at a median cost of {winner_cost:.2f} of the census bits (expected < {WINNER_COST_WARN:g})"
               if np.isfinite(winner_cost) else "")
            + ": the likely cause is a reversed base (left and right images, "
            "or the poses of frames 1 and 2, swapped) or a wrong pose: swap them back or check the poses"
        )
    return tuple(out)
