"""Fusion of the pairs' DEMs of a strip into one DEM, the pair-difference check, one orthomosaic.

Every overlapping pair of a strip (consecutive frames, and the wider pairs that give a longer
base) yields a DEM on the strip's common grid with a height sigma per cell. :func:`fuse_dems`
combines them per cell: the inverse-variance weighted median is the robust centre; a pair
whose height is more than ``k`` of its sigmas (its own and the median's, combined) away is
rejected in that cell; the rest are averaged with weights ``1 / sigma^2``. The precision of a
cell is ``1 / sqrt(sum w)``, inflated by the Birge ratio ``sqrt(chi2 / (n - 1))`` when the
pairs scatter more than their sigmas say (pairs that share a frame are not independent: the
internal sigma alone is optimistic). :func:`pair_differences` measures the pairs against each
other over their common cells (the seam check); :func:`coregister_offsets` removes the
vertical offset of each pair's DEM against the others (what a pair's residual relative
orientation error and its matcher's bias leave) before the fusion, so that the fused DEM has no
steps where a pair's ground ends (on the simulated 12-frame strip, 256 px, offsets alone chained a
drift through the network and raised the fused RMSE on the best pair's cells from 33 m to 52 m: a
pair's residual error is a tilt, not only an offset); :func:`coregister_planes` fits a plane per
pair against the consensus of the other pairs instead, without a common part in any cell (the
strip pipeline's default: at 512 px it cuts the largest neighbouring-pair mean difference from
0.42 to 0.089 NMAD while the fused DEM keeps its pairs' own heights);
:func:`mosaic` picks per cell the frame seen
closest to its centre.

Before the fusion :func:`clean_pair_dem` removes what a pair's own DEM cannot know: its outermost
ring of cells (cells that its points cover only in part, on the edge of its matches: on the
simulated 12-frame strip at 256 px their height NMAD against the truth is 2-3 times that of the
interior and their mean off by up to 150 m), islands of cells cut off from the pair's ground
(blunders of the matcher, kilometres off), and spikes against the pair's own local median. Their
tails, not a bias of the pairs, made the seam check fail (the mean difference of two pairs is
not robust; the median was within 0.17 NMAD).

Convention: grids are :class:`monostereo.products.dem.GridSpec` (product frame, row 0 north);
heights z up (m); NaN = no data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.statistics import nmad

__all__ = ["FusedDem", "fuse_dems", "clean_pair_dem", "pair_differences", "coregister_offsets", "coregister_planes", "mosaic", "nmad",
           "PairFusion", "fuse_pair_dems", "seam_statistics", "seam_noise_floor", "seam_noise_floor_by_span"]


@dataclass(frozen=True)
class FusedDem:
    """Result of :func:`fuse_dems`.

    Attributes
    ----------
    z : (H, W)
        Fused height (m), NaN where no pair has data.
    sigma : (H, W)
        Its 1-sigma (m): inverse-variance combination, inflated by the Birge ratio (n >= 2).
    count : (H, W) int
        Pairs combined in the cell (after rejection).
    rejected : (H, W) int
        Pairs rejected in the cell.
    used : (P, H, W) bool
        Which pair contributed to which cell.
    """

    z: np.ndarray
    sigma: np.ndarray
    count: np.ndarray
    rejected: np.ndarray
    used: np.ndarray


def _weighted_median(z: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Per column of (P, M) values with weights (0 = absent): the weighted median (NaN if none)."""
    order = np.argsort(np.where(w > 0, z, np.inf), axis=0)
    zs = np.take_along_axis(z, order, axis=0)
    ws = np.take_along_axis(w, order, axis=0)
    cw = np.cumsum(ws, axis=0)
    total = cw[-1]
    k = np.argmax(cw >= 0.5 * total[None, :], axis=0)
    out = np.take_along_axis(zs, k[None, :], axis=0)[0]
    return np.where(total > 0, out, np.nan)


def fuse_dems(z, sigma, *, k: float = 3.0) -> FusedDem:
    """Fuse P DEMs on one grid (see the module docstring).

    Parameters
    ----------
    z, sigma : (P, H, W) arrays
        Heights and their sigmas (m) of each pair; NaN = no data. Sigmas must be > 0 where z is finite.
    k : float
        Rejection threshold (sigmas).

    Returns
    -------
    FusedDem

    >>> z = np.array([[[10.0]], [[11.0]], [[40.0]]]); s = np.ones_like(z)
    >>> f = fuse_dems(z, s)
    >>> float(f.z[0, 0]), int(f.count[0, 0]), int(f.rejected[0, 0])
    (10.5, 2, 1)
    """
    z = np.asarray(z, float)
    s = np.asarray(sigma, float)
    if z.ndim != 3 or s.shape != z.shape:
        raise InputError(f"z {z.shape} and sigma {s.shape}: expected two (P, H, W) arrays of the same shape")
    if not k > 0:
        raise InputError(f"k = {k!r}: give a rejection threshold > 0 (sigmas), e.g. 3")
    P, H, W = z.shape
    have = np.isfinite(z) & np.isfinite(s) & (s > 0)
    zf = np.where(have, z, 0.0).reshape(P, -1)
    sf = np.where(have, s, 1.0).reshape(P, -1)
    w = np.where(have.reshape(P, -1), 1.0 / sf**2, 0.0)
    med = _weighted_median(zf, w)
    sig_med = 1.0 / np.sqrt(np.maximum(w.sum(axis=0), 1e-300))
    keep = (w > 0) & (np.abs(zf - med[None]) <= k * np.sqrt(sf**2 + sig_med[None] ** 2))
    wk = np.where(keep, w, 0.0)
    sw = wk.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        zm = (wk * zf).sum(axis=0) / sw
        n = keep.sum(axis=0)
        chi2 = (wk * (zf - zm[None]) ** 2).sum(axis=0)
        birge = np.where(n >= 2, np.sqrt(chi2 / np.maximum(n - 1, 1)), 1.0)
        sig = np.maximum(birge, 1.0) / np.sqrt(sw)
    zm = np.where(sw > 0, zm, np.nan)
    sig = np.where(sw > 0, sig, np.nan)
    rejected = (have.reshape(P, -1) & ~keep).sum(axis=0)
    return FusedDem(zm.reshape(H, W), sig.reshape(H, W), n.reshape(H, W).astype(np.int32),
                    rejected.reshape(H, W).astype(np.int32), keep.reshape(P, H, W))


def clean_pair_dem(z, *, edge_cells: int = 1, min_island: float = 0.05, spike_k: float = 4.0,
                   window: int = 7) -> np.ndarray:
    """One pair's DEM without its edge ring, its islands and its spikes (NaN where removed).

    Parameters
    ----------
    z : (H, W)
        The pair's heights (m), NaN = no data.
    edge_cells : int
        Rings of cells removed along the border of the pair's ground (cells its matches cover
        only in part).
    min_island : float
        Connected parts of the pair's ground smaller than this share of its cells are removed.
    spike_k : float
        Cells further than ``spike_k`` NMAD (of all the cells' residuals) from the median of
        their ``window`` x ``window`` neighbourhood are removed (0: no spike test).
    window : int

    Returns
    -------
    (H, W) array, a copy.

    >>> z = np.zeros((12, 12)); z[5, 5] = 500.0; z[0, :] = np.nan
    >>> c = clean_pair_dem(z, spike_k=4.0)
    >>> bool(np.isnan(c[5, 5])), bool(np.isnan(c[1, 5])), int(np.isfinite(c).sum())
    (True, True, 89)
    """
    from scipy import ndimage

    z = np.array(z, float)
    if z.ndim != 2:
        raise InputError(f"z has shape {z.shape}: expected one (H, W) DEM")
    keep = np.isfinite(z)
    if edge_cells > 0 and keep.any():
        keep = ndimage.binary_erosion(keep, iterations=int(edge_cells), border_value=0)
    if min_island > 0 and keep.any():
        lab, n = ndimage.label(keep)
        sizes = ndimage.sum(keep, lab, np.arange(1, n + 1))
        keep = np.r_[False, sizes >= min_island * keep.sum()][lab]
    if spike_k > 0 and keep.sum() > window * window:
        # the local median over the pair's bounding box, the cells off its ground filled by their
        # nearest ground cell (ndimage's median filter in C; windows at the ground's edge see the
        # edge's heights repeated)
        rows, cols = np.flatnonzero(keep.any(axis=1)), np.flatnonzero(keep.any(axis=0))
        box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        k_box, z_box = keep[box], z[box]
        near = ndimage.distance_transform_edt(~k_box, return_distances=False, return_indices=True)
        filled = z_box[near[0], near[1]]
        med = ndimage.median_filter(filled, size=int(window), mode="nearest")
        r = np.where(k_box, z_box - med, np.nan)
        k_box &= ~(np.abs(r) > spike_k * max(nmad(r), 1e-9))
        keep[box] = k_box
    return np.where(keep, z, np.nan)


def _block_mean_se(d: np.ndarray, block: int) -> float:
    """Standard error of the mean of a spatially correlated (H, W) field (NaN = none): the scatter
    of its ``block`` x ``block`` block means over sqrt(their number) (blocks at least a quarter full)."""
    H, W = d.shape
    means = []
    for i in range(0, H, block):
        for j in range(0, W, block):
            b = d[i:i + block, j:j + block]
            b = b[np.isfinite(b)]
            if b.size >= max(block * block // 4, 1):
                means.append(b.mean())
    if len(means) < 3:
        return float("nan")
    return float(np.std(means, ddof=1) / np.sqrt(len(means)))


def pair_differences(z, pairs, *, min_cells: int = 50, block: int = 8) -> list[dict]:
    """Height differences between the pairs' DEMs over their common cells (the seam check).

    Parameters
    ----------
    z : (P, H, W)
        Heights of each pair (m).
    pairs : list of (i, j)
        Frame pairs, one per DEM (for the names in the result).
    min_cells : int
        DEMs sharing fewer cells are not compared.

    Returns
    -------
    list of dict
        One per compared couple ``a``, ``b`` (indices into z) with ``pair_a``, ``pair_b``,
        ``cells``, ``mean_m`` (b - a), ``mean_se_m`` (its standard error from the scatter of
        ``block`` x ``block``-cell block means: a matcher's errors are correlated over many cells,
        so the mean of thousands of cells is only as certain as that of its blocks),
        ``median_m``, ``nmad_m``, ``rmse_m``, ``neighbours``
        (True for neighbours along the strip: pairs of the same span one frame apart,
        ``(i, i + s)`` and ``(i + 1, i + 1 + s)``, where one pair's ground ends and the next
        one's begins: the seam).
    """
    z = np.asarray(z, float)
    out = []
    for a in range(len(z)):
        for b in range(a + 1, len(z)):
            both = np.isfinite(z[a]) & np.isfinite(z[b])
            n = int(both.sum())
            if n < min_cells:
                continue
            d = z[b][both] - z[a][both]
            pa, pb = tuple(pairs[a]), tuple(pairs[b])
            out.append(dict(a=a, b=b, pair_a=list(pa), pair_b=list(pb), cells=n, mean_m=float(d.mean()),
                            mean_se_m=_block_mean_se(np.where(both, z[b] - z[a], np.nan), block),
                            median_m=float(np.median(d)), nmad_m=nmad(d), rmse_m=float(np.sqrt(np.mean(d**2))),
                            neighbours=(pb[1] - pb[0] == pa[1] - pa[0]) and abs(pb[0] - pa[0]) == 1))
    return out


def coregister_offsets(z, sigma, *, min_cells: int = 50) -> tuple[np.ndarray, list[dict]]:
    """Vertical offsets of the pairs' DEMs that make them agree over their common ground.

    Every couple of DEMs (a, b) that share at least ``min_cells`` cells gives one observation
    ``o_b - o_a = median(z_b - z_a)`` with the weight ``cells / NMAD^2``; the datum is the
    precision-weighted mean offset ``sum v_p o_p = 0`` (``v_p = 1 / median(sigma_p)^2``: the
    pairs with the longer base weigh most). Least squares over the network of couples; a DEM
    that shares no ground with another keeps offset 0. Subtract the offsets before fusing:
    ``z_p - o_p``.

    Parameters
    ----------
    z, sigma : (P, H, W)
        Heights and sigmas (m).
    min_cells : int

    Returns
    -------
    offsets : (P,) m
    couples : list of dict
        ``a``, ``b``, ``cells``, ``median_m``, and ``residual_m`` (median - (o_b - o_a)).

    >>> z = np.stack([np.zeros((10, 10)), np.full((10, 10), 4.0)]); s = np.ones_like(z)
    >>> coregister_offsets(z, s)[0].round(6).tolist()
    [-2.0, 2.0]
    """
    z = np.asarray(z, float)
    s = np.asarray(sigma, float)
    P = len(z)
    rows, rhs, wts, couples = [], [], [], []
    for a in range(P):
        for b in range(a + 1, P):
            both = np.isfinite(z[a]) & np.isfinite(z[b])
            n = int(both.sum())
            if n < min_cells:
                continue
            d = z[b][both] - z[a][both]
            med = float(np.median(d))
            spread = max(nmad(d), 1e-6)
            r = np.zeros(P)
            r[a], r[b] = -1.0, 1.0
            rows.append(r)
            rhs.append(med)
            wts.append(n / spread**2)
            couples.append(dict(a=a, b=b, cells=n, median_m=med))
    offsets = np.zeros(P)
    if not rows:
        return offsets, couples
    v = np.array([1.0 / max(float(np.nanmedian(s[p])), 1e-6) ** 2 if np.isfinite(s[p]).any() else 0.0
                  for p in range(P)])
    connected = np.zeros(P, bool)
    for c in couples:
        connected[c["a"]] = connected[c["b"]] = True
    v = np.where(connected, v, 0.0)
    A = np.array(rows) * np.sqrt(wts)[:, None]
    y = np.array(rhs) * np.sqrt(wts)
    big = 1e3 * np.sqrt(max(wts))
    A = np.vstack([A, big * v / v.sum(), np.diag(np.where(connected, 0.0, big))])
    y = np.concatenate([y, [0.0], np.zeros(P)])
    offsets = np.linalg.lstsq(A, y, rcond=None)[0]
    for c in couples:
        c["residual_m"] = c["median_m"] - (offsets[c["b"]] - offsets[c["a"]])
    return offsets, couples


def coregister_planes(z, sigma, *, iterations: int = 4, k: float = 3.0, min_cells: int = 50) -> np.ndarray:
    """Per pair a plane ``a + b x + c y`` (m) that brings its DEM onto the consensus of the other
    pairs, without a common part in any cell.

    Iterated: for one pair after the other, fuse (:func:`fuse_dems`) the other pairs' corrected
    DEMs over its ground, fit its difference from that fusion (least squares on the cell
    centres, residuals beyond ``k`` NMAD left out), add it to the pair's correction (a
    Gauss-Seidel sweep: the next pair sees it); after each sweep take from every pair's
    correction, cell by cell, the inverse-variance weighted mean correction of the pairs there.

    The consensus leaves the pair out: a fusion that includes it is pulled towards it by its own
    weight, most for the pairs with the longer base (a span-2 pair weighs four times a
    consecutive one), which were then hardly moved against each other. On the simulated 12-frame
    strip (seeds 1, 2, 3) this lowered the span-2 seam at 512 px from 0.115 / 0.123 / 0.080 to
    0.098 / 0.085 / 0.078 NMAD, at 256 px from 0.305 / 0.222 / 0.367 to 0.316 / 0.159 / 0.343.

    The pair differences, so the seam check, do not see a part common to the pairs of a cell; the
    fused DEM does: without taking it out the datum and the shape of the fused DEM drifted with
    the number of iterations (a common tilt the consensus cannot see: at 256 px, 10 / 40 / 80
    iterations gave a fused RMSE of 63.6 / 64.9 / 67.0 m and 28.4 / 36.1 / 52.0 m on the best
    pair's cells). Taken out, the fused height of a cell stays the weighted mean of its pairs' own
    heights (the co-registration moves the pairs only against each other: which of them the
    fusion rejects in a cell, what the seam check compares), whatever ``iterations``.

    Parameters
    ----------
    z, sigma : (P, H, W)
    iterations, k, min_cells

    Returns
    -------
    (P, H, W) corrections to subtract from ``z`` (NaN-free; where a pair has no data, its plane).

    >>> z = np.stack([np.zeros((20, 20)), np.full((20, 20), 4.0)]); s = np.full_like(z, 2.0)
    >>> c = coregister_planes(z, s)
    >>> float(np.abs((z - c)[1] - (z - c)[0]).max()) < 1e-9, float(np.abs(c[0] + c[1]).max()) < 1e-9
    (True, True)
    """
    z = np.asarray(z, float)
    s = np.asarray(sigma, float)
    P, H, W = z.shape
    yy, xx = np.mgrid[0:H, 0:W]
    xs, ys = (xx - W / 2) / max(W, 1), (yy - H / 2) / max(H, 1)
    have = np.isfinite(z) & np.isfinite(s) & (s > 0)
    wts = np.where(have, 1.0 / np.where(have, s, 1.0) ** 2, 0.0)
    wsum = wts.sum(axis=0)
    boxes = []  # each pair's bounding box: the others are fused there only
    for p in range(P):
        r, c = np.flatnonzero(have[p].any(axis=1)), np.flatnonzero(have[p].any(axis=0))
        boxes.append((slice(r[0], r[-1] + 1), slice(c[0], c[-1] + 1)) if r.size else None)
    corr = np.zeros_like(z)
    zc = z.copy()
    for _ in range(iterations):
        for p, box in enumerate(boxes):  # one pair after the other, each against the others as they are now
            if box is None:
                continue
            others = [q for q in range(P) if q != p and have[q][box].any()]
            if not others:
                continue
            f = fuse_dems(zc[others][:, box[0], box[1]], s[others][:, box[0], box[1]], k=k)
            m = np.isfinite(f.z) & have[p][box]
            if m.sum() < min_cells:
                continue
            d = (zc[p][box] - f.z)[m]
            A = np.column_stack([np.ones(m.sum()), xs[box][m], ys[box][m]])
            good = np.abs(d - np.median(d)) <= k * max(nmad(d), 1e-9)
            coef = np.linalg.lstsq(A[good], d[good], rcond=None)[0]
            corr[p] += coef[0] + coef[1] * xs + coef[2] * ys
            zc[p] = z[p] - corr[p]
        # no common part: the weighted mean correction of every cell is zero
        corr -= np.where(wsum > 0, (wts * corr).sum(axis=0) / np.where(wsum > 0, wsum, 1.0), 0.0)[None]
        zc = z - corr
    return corr


def mosaic(orthos, distances) -> tuple[np.ndarray, np.ndarray]:
    """One orthomosaic of F orthoimages on one grid: per cell the frame whose nadir is nearest.

    Parameters
    ----------
    orthos : (F, H, W)
        Orthoimages (NaN = no data).
    distances : (F, H, W)
        A per-cell preference (smaller wins), e.g. the distance of the cell from the frame's
        footprint centre (m).

    Returns
    -------
    image : (H, W), source : (H, W) int (-1 where no frame sees the cell)
    """
    o = np.asarray(orthos, float)
    d = np.where(np.isfinite(o), np.asarray(distances, float), np.inf)
    src = np.argmin(d, axis=0)
    img = np.take_along_axis(o, src[None], axis=0)[0]
    none = ~np.isfinite(np.min(d, axis=0))
    src = np.where(none, -1, src)
    return np.where(none, np.nan, img), src.astype(np.int32)


@dataclass(frozen=True)
class PairFusion:
    """:func:`fuse_pair_dems`' result: the fused DEM, each pair's DEM after cleaning (``cleaned``)
    and after cleaning and co-registration (``corrected``; (P, H, W), m), each pair's mean
    correction (m), the pair differences after (``differences``) and before
    (``raw_differences``) the co-registration."""

    fused: FusedDem
    cleaned: np.ndarray
    corrected: np.ndarray
    offsets: np.ndarray
    differences: list
    raw_differences: list


def fuse_pair_dems(z, sigma, pairs, *, clean: bool = True, coregister: str = "plane") -> PairFusion:
    """The strip's fusion of its pairs' DEMs (each (H, W) on the common grid, m).

    Each pair's DEM is cleaned (:func:`clean_pair_dem`, ``clean``), the pair differences
    measured (:func:`pair_differences`), each pair co-registered to the others
    (``coregister``: ``"none"``, ``"offset"`` (:func:`coregister_offsets`) or ``"plane"``
    (:func:`coregister_planes`, 10 iterations)), fused (:func:`fuse_dems`) and measured again.
    ``pairs``: the frames (i, j) of each DEM.
    """
    Z = np.asarray(z, float)
    if clean:  # each pair without its edge ring, islands and spikes
        Z = np.stack([clean_pair_dem(zz) for zz in Z])
    S = np.where(np.isfinite(Z), np.asarray(sigma, float), np.nan)
    pairs = [tuple(p) for p in pairs]
    raw_diffs = pair_differences(Z, pairs)
    corr = np.zeros_like(Z)
    if coregister == "offset":
        corr += coregister_offsets(Z, S)[0][:, None, None]
    elif coregister == "plane":
        corr = coregister_planes(Z, S, iterations=10)
    elif coregister != "none":
        raise InputError(f"coregister = {coregister!r}: give 'none', 'offset' or 'plane'")
    offsets = np.array([float(corr[p][np.isfinite(Z[p])].mean()) if np.isfinite(Z[p]).any() else 0.0
                        for p in range(len(Z))])
    Zc = Z - corr
    return PairFusion(fuse_dems(Zc, S), Z, Zc, offsets, pair_differences(Zc, pairs), raw_diffs)


def seam_statistics(differences: list, prefix: str = "seam") -> dict:
    """The seam check of a strip's pair differences (:func:`pair_differences`): over the
    neighbouring couples, the largest absolute mean difference (``{prefix}_max_abs_mean_m``), the
    largest over its NMAD (``_over_nmad``, overall and ``_by_span`` of pair a, the frames it
    spans) and over its standard error (``_over_se``: about 2 is noise; ``_over_se_by_span``), and
    per span the median of the couples' standard error over their NMAD (``{prefix}_se_over_nmad_by_span``:
    a mean difference below about twice it cannot be told from noise)."""
    info: dict = {}
    nb = [d for d in differences if d["neighbours"] and d["nmad_m"] > 0]
    if not nb:
        return info
    info[f"{prefix}_max_abs_mean_m"] = float(max(abs(d["mean_m"]) for d in nb))
    info[f"{prefix}_max_abs_mean_over_nmad"] = float(max(abs(d["mean_m"]) / d["nmad_m"] for d in nb))
    for span in sorted({d["pair_a"][1] - d["pair_a"][0] for d in nb}):
        sp = [abs(d["mean_m"]) / d["nmad_m"] for d in nb if d["pair_a"][1] - d["pair_a"][0] == span]
        info.setdefault(f"{prefix}_max_abs_mean_over_nmad_by_span", {})[str(span)] = float(max(sp))
    se = [abs(d["mean_m"]) / d["mean_se_m"] for d in nb if d["mean_se_m"] > 0]
    if se:  # how many of its standard errors the largest mean difference is (about 2: noise)
        info[f"{prefix}_max_abs_mean_over_se"] = float(max(se))
    for span in sorted({d["pair_a"][1] - d["pair_a"][0] for d in nb}):
        sp = [d for d in nb if d["pair_a"][1] - d["pair_a"][0] == span and d["mean_se_m"] > 0]
        if sp:  # the largest in its standard errors, and the median standard error over the NMAD: the
            # smallest mean difference the check resolves on those couples (in units of their NMAD)
            info.setdefault(f"{prefix}_max_abs_mean_over_se_by_span", {})[str(span)] = float(
                max(abs(d["mean_m"]) / d["mean_se_m"] for d in sp))
            info.setdefault(f"{prefix}_se_over_nmad_by_span", {})[str(span)] = float(
                np.median([d["mean_se_m"] / d["nmad_m"] for d in sp]))
    return info


def seam_noise_floor_by_span(z, pairs, differences: list) -> dict:
    """:func:`seam_noise_floor` for every span of neighbouring couples above 1 in ``differences``
    (:func:`pair_differences` of ``z``): the consecutive couples' |mean| / NMAD over bands of the
    median number of cells the couples of that span share. ``{span: floor}`` (str keys)."""
    out = {}
    nb = [d for d in differences if d["neighbours"]]
    for span in sorted({d["pair_a"][1] - d["pair_a"][0] for d in nb}):
        if span < 2:
            continue
        cells = int(np.median([d["cells"] for d in nb if d["pair_a"][1] - d["pair_a"][0] == span]))
        out[str(span)] = seam_noise_floor(z, pairs, cells=max(cells, 2))
    return out


def seam_noise_floor(z, pairs, *, cells: int, span: int = 1, min_cells: int = 50) -> dict:
    """The seam check's own noise: |mean| / NMAD of the height differences of the neighbouring
    couples of ``span`` (default the consecutive pairs, ``(i, i + span)`` against ``(i + 1, i + 1 +
    span)``) over bands of ``cells`` of their common cells, thin along the strip and across it
    (as the common ground of wider couples is: ``F_i`` to ``F_{i+3}`` for span 2), half-overlapping.

    The matcher's errors are correlated over many cells, so the mean difference of two pairs over
    a band does not shrink as ``1 / sqrt(cells)``: the share of bands above a threshold (e.g. the
    issue's 0.1 NMAD) is what the check on couples that share only such a band can pass by chance.
    The along-strip direction of a couple is that from the centroid of one pair's ground to the
    other's.

    Parameters
    ----------
    z : (P, H, W)
        The pairs' DEMs (m, NaN = no data), e.g. after the co-registration.
    pairs : list of (i, j)
        The frames of each DEM.
    cells : int
        Cells per band (e.g. the median number the couples of span 2 share).

    Returns
    -------
    dict
        ``cells``, ``bands`` (their number), ``median``, ``p90``, ``max`` of |mean| / NMAD over the
        bands, ``share_above_0_1``; the figures NaN when no couple has ``cells`` common cells.

    >>> rng = np.random.default_rng(0)
    >>> z = np.stack([np.zeros((40, 60)), rng.normal(0.0, 1.0, (40, 60))])
    >>> z[0, :, :10] = z[1, :, 50:] = np.nan
    >>> r = seam_noise_floor(z, [(0, 1), (1, 2)], cells=400)
    >>> r["bands"], bool(r["median"] < 0.1)
    (7, True)
    """
    z = np.asarray(z, float)
    pairs = [tuple(int(v) for v in p) for p in pairs]
    if cells < 2:
        raise InputError(f"cells = {cells!r}: give a band of 2 cells or more")
    H, W = z.shape[1:]
    rr, cc = np.mgrid[0:H, 0:W]
    vals = []
    for a, pa in enumerate(pairs):
        for b, pb in enumerate(pairs):
            if not (pa[1] - pa[0] == span and pb[1] - pb[0] == span and pb[0] == pa[0] + 1):
                continue
            both = np.isfinite(z[a]) & np.isfinite(z[b])
            if both.sum() < max(cells, min_cells):
                continue
            ga, gb = np.isfinite(z[a]), np.isfinite(z[b])
            u = np.array([rr[gb].mean() - rr[ga].mean(), cc[gb].mean() - cc[ga].mean()])
            if not np.linalg.norm(u) > 0:
                continue
            u /= np.linalg.norm(u)
            order = np.argsort(rr[both] * u[0] + cc[both] * u[1], kind="stable")
            d = (z[b] - z[a])[both][order]
            for k in range(0, len(d) - cells + 1, max(cells // 2, 1)):
                band = d[k:k + cells]
                s = nmad(band)
                if s > 0:
                    vals.append(abs(float(band.mean())) / s)
    v = np.array(vals)
    if not v.size:
        nan = float("nan")
        return dict(cells=int(cells), bands=0, median=nan, p90=nan, max=nan, share_above_0_1=nan)
    return dict(cells=int(cells), bands=int(v.size), median=float(np.median(v)), p90=float(np.percentile(v, 90)),
                max=float(v.max()), share_above_0_1=float(np.mean(v > 0.1)))
