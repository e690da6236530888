"""Fusion of the pairs' DEMs of a strip into one DEM, the pair-difference check, one orthomosaic.

Every overlapping pair of a strip (consecutive frames, and the wider pairs that give a longer
base) yields a DEM on the strip's common grid with a height sigma per cell. :func:`fuse_dems`
combines them per cell: the inverse-variance weighted median is the robust centre; a pair
whose height is more than ``k`` of its sigmas (its own and the median's, combined) away is
rejected in that cell; the rest are averaged with weights ``1 / sigma^2``. The precision of a
cell is ``1 / sqrt(sum w)``, inflated by the Birge ratio ``sqrt(chi2 / (n - 1))`` when the
pairs scatter more than their sigmas say (pairs that share a frame are not independent: the
internal sigma alone is optimistic). :func:`pair_differences` measures the pairs against each
other over their common cells (the seam check); :func:`mosaic` picks per cell the frame seen
closest to its centre.

Convention: grids are :class:`monostereo.products.dem.GridSpec` (product frame, row 0 north);
heights z up (m); NaN = no data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from monostereo.errors import InputError

__all__ = ["FusedDem", "fuse_dems", "pair_differences", "mosaic", "nmad"]


def nmad(values) -> float:
    """Normalised median absolute deviation, 1.4826 median |v - median v| (NaN for no values)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if not v.size:
        return float("nan")
    return float(1.4826 * np.median(np.abs(v - np.median(v))))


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


def pair_differences(z, pairs, *, min_cells: int = 50) -> list[dict]:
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
        ``cells``, ``mean_m`` (b - a), ``median_m``, ``nmad_m``, ``rmse_m``, ``neighbours``
        (True when the pairs share a frame or are consecutive along the strip).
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
                            median_m=float(np.median(d)), nmad_m=nmad(d), rmse_m=float(np.sqrt(np.mean(d**2))),
                            neighbours=bool(set(pa) & set(pb)) or abs(pa[0] - pb[0]) <= 1))
    return out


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
