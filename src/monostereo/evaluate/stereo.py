"""Quality of a disparity map against ground truth.

(A DEM against a true height grid: :func:`monostereo.products.dem.dem_error_stats`, the one home
of the DEM error statistics.)

Definitions (Scharstein & Szeliski 2002, the Middlebury evaluation):

* a pixel is *evaluated* in a region if its true disparity is known (finite) there;
* *coverage* = matched evaluated pixels / evaluated pixels;
* *bad-t on matched pixels* = share of matched evaluated pixels with ``|d - d_true| > t``;
* *bad-t with holes as bad* = (matched pixels with error > t + unmatched pixels) / evaluated
  pixels: what a user who needs every pixel sees;
* MAE, RMS and median of ``|d - d_true|`` on matched pixels.

Regions: ``all`` (every pixel with a true disparity), ``visible`` (those also seen in the
right image: not occluded and inside it), ``occluded`` (the rest).

Convention: disparity ``d = col_left - col_right`` (px) on the same row; arrays ``[row, col]``.
"""

from __future__ import annotations

import numba
import numpy as np

from monostereo.errors import InputError

__all__ = ["THRESHOLDS_PX", "disparity_metrics", "occlusion_mask", "region_masks", "lr_check_precision_recall"]

#: The error thresholds (px) of the bad-t figures.
THRESHOLDS_PX = (0.5, 1.0, 2.0, 4.0)


@numba.njit(cache=True)
def _occluded_kernel(gt, tol, out):  # pragma: no cover - compiled
    h, w = gt.shape
    zbuf = np.empty(w, np.float64)
    for r in range(h):
        zbuf[:] = -np.inf  # the largest disparity landing on each right column
        for c in range(w):
            d = gt[r, c]
            if np.isfinite(d):
                xr = int(np.floor(c - d + 0.5))
                if 0 <= xr < w:
                    zbuf[xr] = max(zbuf[xr], d)
        for c in range(w):
            d = gt[r, c]
            if not np.isfinite(d):
                continue
            xr = int(np.floor(c - d + 0.5))
            out[r, c] = not (0 <= xr < w) or zbuf[xr] > d + tol


def occlusion_mask(true_disparity, *, tol_px: float = 1.0) -> np.ndarray:
    """Left pixels with a true disparity that the right image does not see.

    The true disparities are forward-warped into the right image with a z-buffer (the
    largest disparity, the nearest surface, wins each right column); a left pixel is
    occluded when its right column ``round(c - d)`` is outside the right image or is won by
    a disparity more than ``tol_px`` larger than its own.

    >>> occlusion_mask(np.array([[1.0, 1.0, 1.0, 3.0, 1.0, 1.0]])).tolist()
    [[True, True, False, False, False, False]]
    """
    gt = np.asarray(true_disparity, dtype=np.float64)
    if gt.ndim != 2:
        raise InputError(f"true_disparity has shape {gt.shape}: expected a 2-D disparity map")
    out = np.zeros(gt.shape, np.bool_)
    _occluded_kernel(gt, float(tol_px), out)
    return out


def region_masks(true_disparity, *, tol_px: float = 1.0) -> dict:
    """``{"all", "visible", "occluded"}`` bool masks of the pixels with a true disparity."""
    gt = np.asarray(true_disparity, dtype=np.float64)
    known = np.isfinite(gt)
    occ = occlusion_mask(gt, tol_px=tol_px) & known
    return {"all": known, "visible": known & ~occ, "occluded": occ}


def disparity_metrics(disparity, true_disparity, *, region=None, thresholds=THRESHOLDS_PX) -> dict:
    """Coverage, bad-t (matched and holes-as-bad), MAE, RMS, median error of a disparity map.

    Parameters
    ----------
    disparity : (H, W) array
        Estimated disparity (px); NaN (or inf) = no match.
    true_disparity : (H, W) array
        True disparity (px); NaN/inf = unknown (not evaluated).
    region : (H, W) bool array, optional
        Evaluate only these pixels (default: every pixel with a true disparity).
    thresholds : sequence of float
        Error thresholds (px).

    Returns
    -------
    dict
        ``n`` (evaluated pixels), ``coverage``, ``bad_<t>_matched``, ``bad_<t>_holes`` for each
        threshold (``bad_0.5_matched`` ...), ``mae_px``, ``rms_px``, ``median_px`` (fractions
        in [0, 1], errors in px; NaN where nothing was matched).

    >>> m = disparity_metrics(np.array([[1.0, 2.5, np.nan]]), np.array([[1.0, 2.0, 3.0]]))
    >>> m["coverage"], m["bad_0.5_matched"], m["bad_0.25_holes"] if "bad_0.25_holes" in m else None
    (0.6666666666666666, 0.0, None)
    """
    d = np.asarray(disparity, dtype=np.float64)
    gt = np.asarray(true_disparity, dtype=np.float64)
    if d.shape != gt.shape:
        raise InputError(f"disparity {d.shape} and true_disparity {gt.shape}: expected the same shape")
    ev = np.isfinite(gt)
    if region is not None:
        ev &= np.asarray(region, bool)
    n = int(ev.sum())
    matched = ev & np.isfinite(d)
    nm = int(matched.sum())
    e = np.abs(d[matched] - gt[matched])
    out = {"n": n, "coverage": nm / n if n else float("nan")}
    for t in thresholds:
        bad = int(np.sum(e > t))
        out[f"bad_{t:g}_matched"] = bad / nm if nm else float("nan")
        out[f"bad_{t:g}_holes"] = (bad + n - nm) / n if n else float("nan")
    out["mae_px"] = float(e.mean()) if nm else float("nan")
    out["rms_px"] = float(np.sqrt(np.mean(e**2))) if nm else float("nan")
    out["median_px"] = float(np.median(e)) if nm else float("nan")
    return out


def lr_check_precision_recall(before, after, true_disparity, *, tol_px: float = 1.0, region=None) -> dict:
    """How well a consistency check (or any filter) separates wrong matches from right ones.

    ``before``: disparities before the check; ``after``: the same with the rejected pixels
    NaN. A match is *wrong* when it is more than ``tol_px`` from the truth. Precision = share
    of the rejected matches that were wrong; recall = share of the wrong matches rejected;
    ``kept_correct`` = share of the correct matches the check kept.
    """
    b = np.asarray(before, float)
    a = np.asarray(after, float)
    gt = np.asarray(true_disparity, float)
    ev = np.isfinite(gt) & np.isfinite(b)
    if region is not None:
        ev &= np.asarray(region, bool)
    wrong = ev & (np.abs(b - gt) > tol_px)
    rejected = ev & ~np.isfinite(a)
    n_rej, n_wrong, n_right = int(rejected.sum()), int(wrong.sum()), int((ev & ~wrong).sum())
    return {
        "rejected": n_rej,
        "precision": float((rejected & wrong).sum() / n_rej) if n_rej else float("nan"),
        "recall": float((rejected & wrong).sum() / n_wrong) if n_wrong else float("nan"),
        "kept_correct": float((ev & ~wrong & ~rejected).sum() / n_right) if n_right else float("nan"),
    }
