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

import numba
import numpy as np

from monostereo.errors import InputError

__all__ = ["RectifiedDisparity", "diagnose", "searchable_pixels", "census_transform", "match_rectified", "mgm_aggregate", "cost_volume"]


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
    """

    disparity: np.ndarray
    confidence: np.ndarray
    n_rejected_lr: int
    n_rejected_unique: int
    at_range_edge: float
    fraction_valid: float = float("nan")
    diagnostics: tuple = ()
    winner_cost: float = float("nan")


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
    replication)."""
    h, w = img.shape
    for r in range(h):
        for c in range(w):
            v = img[r, c]
            code = np.uint64(0)
            for dr in range(-hh, hh + 1):
                rr = min(max(r + dr, 0), h - 1)
                for dc in range(-hw, hw + 1):
                    if dr == 0 and dc == 0:
                        continue
                    cc = min(max(c + dc, 0), w - 1)
                    code = (code << np.uint64(1)) | np.uint64(img[rr, cc] < v)
            out[r, c] = code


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
    a = np.ascontiguousarray(np.nan_to_num(np.asarray(image, dtype=np.float32), nan=0.0))
    out = np.empty(a.shape, np.uint64)
    _census_kernel(a, wc // 2, wr // 2, out)
    return out


@numba.njit(cache=True)
def _cost_kernel(cl, cr, ml, mr, lo, num, outside, out):  # pragma: no cover - compiled
    h, w = cl.shape
    for r in range(h):
        for c in range(w):
            a = cl[r, c]
            for i in range(num):
                xr = c - (lo + i)
                if 0 <= xr < w and ml[r, c] and mr[r, xr]:
                    out[r, c, i] = np.float32(_popcount64(a ^ cr[r, xr]))
                else:
                    out[r, c, i] = outside


def cost_volume(census_left, census_right, *, min_disparity: int, num_disparities: int, bits: int,
                mask_left=None, mask_right=None) -> np.ndarray:
    """Census matching cost ``C[row, col, i]`` (float32) of disparity ``min_disparity + i``.

    Where the right pixel ``col - d`` leaves the image, or either pixel is outside its mask,
    the cost is ``bits / 2`` (what a random code pair costs on average): neutral, so the
    aggregation carries the neighbours' disparity in and nothing is matched to the filled
    (made-up) grey values outside a footprint.
    """
    h, w = census_left.shape
    ml = np.ones((h, w), np.bool_) if mask_left is None else np.ascontiguousarray(mask_left, dtype=np.bool_)
    mr = np.ones((h, w), np.bool_) if mask_right is None else np.ascontiguousarray(mask_right, dtype=np.bool_)
    out = np.empty((h, w, int(num_disparities)), np.float32)
    _cost_kernel(census_left, census_right, ml, mr, int(min_disparity), int(num_disparities), np.float32(0.5 * bits),
                 out)
    return out


@numba.njit(cache=True, inline="always")
def _message(Lq, mq, acc, P1, P2):  # pragma: no cover - compiled
    """acc[d] += min(Lq[d], Lq[d -+ 1] + P1, min Lq + P2) - min Lq."""
    n = Lq.shape[0]  # >= 3
    cap = mq + P2
    acc[0] += min(min(Lq[0], Lq[1] + P1), cap) - mq
    for d in range(1, n - 1):  # branch-free: vectorised by LLVM
        acc[d] += min(min(Lq[d], min(Lq[d - 1], Lq[d + 1]) + P1), cap) - mq
    acc[n - 1] += min(min(Lq[n - 1], Lq[n - 2] + P1), cap) - mq


@numba.njit(cache=True, fastmath=True, nogil=True)
def _mgm_pass(C, S, sy, sx, oax, oay, obx, oby, P1, P2):  # pragma: no cover - compiled
    """One MGM recursion on a row-major scan (rows in the order ``sy``, columns ``sx``).

    The predecessors of p = (col, row) are p + (oax, oay) and p + (obx, oby); each offset is
    either in the previous row (``oy = -sy``) or the previous column of the same row
    (``oy = 0, ox = -sx``), so both are already computed. Adds ``L_r`` into ``S``.
    """
    h, w, nd = C.shape
    Lprev = np.zeros((w, nd), np.float32)
    Lcur = np.zeros((w, nd), np.float32)
    mprev = np.zeros(w, np.float32)
    mcur = np.zeros(w, np.float32)
    acc = np.empty(nd, np.float32)
    y0 = 0 if sy > 0 else h - 1
    x0 = 0 if sx > 0 else w - 1
    for iy in range(h):
        y = y0 + sy * iy
        for ix in range(w):
            x = x0 + sx * ix
            acc[:] = 0.0
            n = 0
            qx, qy = x + oax, y + oay
            if 0 <= qx < w and 0 <= qy < h:
                if oay == 0:
                    _message(Lcur[qx], mcur[qx], acc, P1, P2)
                else:
                    _message(Lprev[qx], mprev[qx], acc, P1, P2)
                n += 1
            qx, qy = x + obx, y + oby
            if 0 <= qx < w and 0 <= qy < h:
                if oby == 0:
                    _message(Lcur[qx], mcur[qx], acc, P1, P2)
                else:
                    _message(Lprev[qx], mprev[qx], acc, P1, P2)
                n += 1
            scale = np.float32(1.0 / n) if n > 0 else np.float32(0.0)
            mn = np.float32(np.inf)
            Lc = Lcur[x]
            for d in range(nd):
                v = C[y, x, d] + acc[d] * scale
                Lc[d] = v
                S[y, x, d] += v
                mn = min(mn, v)
            mcur[x] = mn
        Lprev, Lcur = Lcur, Lprev
        mprev, mcur = mcur, mprev


#: The 8 MGM recursions: (transposed, sy, sx, predecessor a (dx, dy), predecessor b (dx, dy)).
#: Directions r (with image y down) and r_perp: (1,0)+(0,1), (0,1)+(-1,0), (-1,0)+(0,-1),
#: (0,-1)+(1,0) (raster scans from the four corners); (1,1)+(-1,1), (-1,-1)+(1,-1) (row scans);
#: (-1,1)+(-1,-1), (1,-1)+(1,1) (column scans, run on the transposed volume).
_PASSES = (
    (False, 1, 1, (-1, 0), (0, -1)),
    (False, 1, -1, (0, -1), (1, 0)),
    (False, -1, -1, (1, 0), (0, 1)),
    (False, -1, 1, (0, 1), (-1, 0)),
    (False, 1, 1, (-1, -1), (1, -1)),
    (False, -1, 1, (1, 1), (-1, 1)),
    (True, -1, 1, (-1, 1), (1, 1)),
    (True, 1, 1, (1, -1), (-1, -1)),
)


def mgm_aggregate(cost, *, P1: float, P2: float, n_paths: int = 8, threads: int | None = None) -> np.ndarray:
    """MGM aggregation ``S = sum_r L_r`` (float32, the shape of ``cost``) over 4 or 8 recursions.

    ``cost[row, col, i]``: the matching cost of disparity index i. ``threads`` (default: 2 if
    the machine has 2 or more cores, else 1): the recursions run in that many threads (the
    kernels release the GIL), each adding into its own volume (one more volume per thread).
    """
    if n_paths not in (4, 8):
        raise InputError(f"n_paths = {n_paths!r}: expected 4 or 8")
    if not (0 <= P1 <= P2):
        raise InputError(f"P1 = {P1!r}, P2 = {P2!r}: expected 0 <= P1 <= P2")
    C = np.ascontiguousarray(cost, dtype=np.float32)
    passes = _PASSES if n_paths == 8 else _PASSES[:4]
    n_threads = min(2, os.cpu_count() or 1) if threads is None else max(1, int(threads))

    def run(group, S):
        for transposed, sy, sx, (ax, ay), (bx, by) in group:
            if transposed:  # rows <-> cols: the offsets' (dx, dy) swap too
                _mgm_pass(C.transpose(1, 0, 2), S.transpose(1, 0, 2), sy, sx, ay, ax, by, bx, np.float32(P1),
                          np.float32(P2))
            else:
                _mgm_pass(C, S, sy, sx, ax, ay, bx, by, np.float32(P1), np.float32(P2))
        return S

    if n_threads == 1:
        return run(passes, np.zeros_like(C))
    from concurrent.futures import ThreadPoolExecutor

    groups = [passes[k::n_threads] for k in range(n_threads)]
    with ThreadPoolExecutor(n_threads) as pool:
        parts = list(pool.map(lambda g: run(g, np.zeros_like(C)), groups))
    S = parts[0]
    for part in parts[1:]:
        S += part
    return S


@numba.njit(cache=True)
def _select(S, C, max_cost, lo, uniq, tol, min_curv, ok_l, ok_r, ext_r, use_ext, disp, conf):  # pragma: no cover
    """Winner-take-all, left-right check, sub-pixel and confidence.

    The right-to-left winners are ``ext_r`` (disparity indices per right pixel, from the
    mirrored pair) if ``use_ext``, else from the same volume. A winner at the first or last
    disparity is counted (``n_at_edge``) and rejected: the minimum may lie outside the range.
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
            bv = np.float32(np.inf)
            bi = -1
            for i in range(nd):
                c = xr + lo + i
                if 0 <= c < w:
                    v = S[r, c, i]
                    if v < bv:
                        bv = v
                        bi = i
            best_r[r, xr] = bi
        for c in range(w):
            disp[r, c] = np.nan
            conf[r, c] = 0.0
            if not ok_l[r, c]:
                continue
            s = S[r, c]
            bi = 0
            bv = s[0]
            for i in range(1, nd):
                if s[i] < bv:
                    bv = s[i]
                    bi = i
            # second best outside the winner's neighbourhood (+-1)
            sv = np.float32(np.inf)
            for i in range(nd):
                if abs(i - bi) > 1 and s[i] < sv:
                    sv = s[i]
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
                continue
            br = best_r[r, xr]
            diff = abs(br - bi)
            if br < 0 or diff > tol:
                n_lr += 1
                continue
            # sub-pixel: the equiangular (V-shaped) fit, only where the curve is well-conditioned
            off = 0.0
            curv = 0.0
            cm, cp = s[bi - 1], s[bi + 1]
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
        ``"full"``: the right-to-left winners from MGM on the mirrored pair (twice the time;
        the only check that catches pixels whose match lies just outside the other frame's
        footprint, where one volume's two winners agree); ``"volume"``: from the same
        aggregated volume (Hirschmüller 2008, free).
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
    cl = census_transform(fa, window=census_window)
    cr = census_transform(fb, window=census_window)
    C = cost_volume(cl, cr, min_disparity=int(min_disparity), num_disparities=num, bits=bits, mask_left=ml,
                    mask_right=mr)
    if lr_check == "full":  # the right-to-left winners of the mirrored pair (same disparity range)
        Cm = cost_volume(np.ascontiguousarray(cr[:, ::-1]), np.ascontiguousarray(cl[:, ::-1]), min_disparity=int(min_disparity),
                         num_disparities=num, bits=bits, mask_left=mr[:, ::-1], mask_right=ml[:, ::-1])
        ext = np.ascontiguousarray(np.argmin(mgm_aggregate(Cm, P1=P1, P2=P2, n_paths=n_paths), axis=2)[:, ::-1])
        del Cm
    elif lr_check == "volume":
        ext = np.zeros((1, 1), np.int64)
    else:
        raise InputError(f"lr_check = {lr_check!r}: expected 'full' (the mirrored pair, 2x the time) or 'volume'")
    S = mgm_aggregate(C, P1=P1, P2=P2, n_paths=n_paths)
    disp = np.empty((h, w), np.float32)
    conf = np.empty((h, w), np.float32)
    n_lr, n_un, n_edge = _select(S, C, np.float32(max_cost * bits), int(min_disparity), np.float32(uniqueness),
                                 int(lr_max_diff_px), np.float32(min_curvature * n_paths), ml, mr,
                                 ext.astype(np.int64), lr_check == "full", disp, conf)
    rr, cc = np.nonzero(np.isfinite(disp))
    idx = np.clip(np.rint(disp[rr, cc]).astype(np.int64) - int(min_disparity), 0, num - 1)
    winner_cost = float(np.median(C[rr, cc, idx]) / bits) if len(rr) else 1.0
    del C, S
    if median_size > 1:
        if median_size % 2 == 0:
            raise InputError(f"median_size = {median_size!r}: expected an odd window (px), e.g. 5, or 1 for none")
        out = np.empty_like(disp)
        _nan_median(disp, median_size // 2, out)
        disp = out
    n_valid = int(np.isfinite(disp).sum())
    edge = n_edge / (n_valid + n_edge) if n_valid + n_edge else 0.0
    frac = n_valid / max(searchable_pixels(ml, mr, int(min_disparity), num), 1)
    return RectifiedDisparity(disp, conf, int(n_lr), int(n_un), edge, frac,
                              diagnose(edge, frac, int(min_disparity), num, winner_cost=winner_cost), winner_cost)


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
