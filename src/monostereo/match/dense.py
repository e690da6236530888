"""Dense matching of a rectified pair: OpenCV StereoSGBM or MGM, left-right check, sub-pixel refinement.

Pipeline (:func:`dense_match`):

1. :func:`~monostereo.match.rectify.rectify_pair` from the KNOWN poses, with the disparity
   search range derived from the geometry and the expected depth range;
2. each rectified image stretched to 8 bits on its OWN robust percentiles (of its own valid
   pixels), so a gain, an offset or an exposure difference between the frames does not bias
   the match; outside its footprint each image is continued by the nearest valid pixel of its
   row, so windows at a footprint's edge see texture, not a step (no blanket erosion);
3. a memory guard on the search volume (``max_memory_bytes``);
4. the matcher on the rectified pair (:func:`match_rectified_pair`, callable on any tile):
   ``"sgbm"``: ``cv2.StereoSGBM`` (``MODE_SGBM_3WAY``; ``P1 = 8 b^2``, ``P2 = 32 b^2`` for
   block size b), run in both directions (the right-to-left map from the mirrored pair);
   ``"mgm"``: More Global Matching on a census cost (:mod:`monostereo.match.mgm`);
5. left-right consistency (``lr_max_diff_px``), OpenCV speckle filtering, and the footprint
   masks (not eroded);
6. sub-pixel refinement of SGBM's 1/16 px (pixel-locked) result: Lucas-Kanade steps
   (default) or the parabola through the zero-mean normalised cross-correlation (ZNCC) at
   ``d - 1, d, d + 1`` px, both on bicubically warped float images, kept only where the
   disparities in the refinement window are continuous (no depth edge inside);
7. a confidence in [0, 1] per match (the left-right agreement, the window's continuity, the
   distance to a footprint edge, the curvature of the disparity map: :func:`curvature_factor`;
   the point covariance divides the image sigma by it), and diagnostics (warnings) for the two silent mistakes:
   matches piling up at the edge of the search range (a disparity offset left out) and a
   tiny match fraction (a reversed base);
8. every valid rectified pixel mapped back to the ORIGINAL images (inverse rectifying
   rotation, then the camera's distortion re-applied).

Convention: disparity ``d = col1_rect - col2_rect`` (pixels), the same row in both
rectified images; pixels (col, row) with row down, origin at the centre of the top-left pixel.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numba
import numpy as np
import scipy.ndimage

from monostereo.errors import DataError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.match.mgm import RectifiedDisparity, _fill_rows, diagnose, match_rectified, searchable_pixels
from monostereo.match.rectify import RectifiedPair, rectify_pair
from monostereo.match.tiepoints import is_flat, normalize_to_uint8, stretch_limits

__all__ = ["DenseMatches", "DenseMatchWarning", "dense_match", "dense_points", "match_rectified_pair",
           "sgbm_memory_bytes", "SGBM_MODES", "SUBPIXEL", "MATCHERS"]

#: Dense matchers by name (see :func:`match_rectified_pair`).
MATCHERS = ("sgbm", "mgm")


class DenseMatchWarning(UserWarning):
    """A dense match that ran but looks wrong (the message names the likely cause and the fix)."""

#: StereoSGBM modes by name.
SGBM_MODES = {"3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY, "hh": cv2.STEREO_SGBM_MODE_HH, "sgbm": cv2.STEREO_SGBM_MODE_SGBM}

#: Sub-pixel refinements by name.
SUBPIXEL = ("lk", "parabola", "sgbm")

#: Left-right checks by name (see :func:`dense_match`).
LR_CHECKS = ("full", "half", "none")


def sgbm_memory_bytes(width: int, height: int, num_disparities: int) -> int:
    """Size (bytes) of one direction's cost volume: 2 bytes per pixel and disparity.

    This is what StereoSGBM's full modes allocate (``MODE_HH`` about twice this); the
    3-way mode keeps only a few rows of it but its run time scales with the same product.

    >>> sgbm_memory_bytes(1000, 1000, 64)
    128000000
    """
    return int(2 * width * height * num_disparities)


@dataclass(frozen=True)
class DenseMatches:
    """Dense correspondences of two frames.

    Attributes
    ----------
    colrow1, colrow2 : (M, 2) ndarray
        Pixel (col, row) in the ORIGINAL (distorted) image 1 and image 2.
    rect_colrow1 : (M, 2) ndarray
        The same points as rectified pixels of image 1 (their row is also the row in image 2).
    disparity : (H_r, W_r) float32 ndarray
        Rectified disparity ``col1_rect - col2_rect`` (px); NaN where not valid.
    valid : (H_r, W_r) bool ndarray
        True where ``disparity`` passed every check.
    overlap : (H_r, W_r) bool ndarray
        Rectified pixels of image 1 that can have a match (inside both footprints, eroded by
        half a block plus 2 px, for the middle of the depth range): the denominator of
        ``fraction_valid``.
    rectified : RectifiedPair
        The rectified pair, cameras and poses (for reports and back-mapping).
    fraction_valid : float
        ``(valid & overlap).sum() / overlap.sum()``.
    n_rejected_lr : int
        Pixels SGBM matched that failed the left-right check.
    confidence : (M,) float32 ndarray
        Confidence in [0, 1] of each match (left-right agreement, uniqueness, cost curvature
        or continuity; see :func:`match_rectified_pair`).
    diagnostics : tuple of str
        The warnings issued for this match (empty when it looks sound).
    matcher : str
        The matcher used (``"sgbm"`` or ``"mgm"``).

    Convention: disparity in rectified pixels, ``d = col1_rect - col2_rect``; pixels (col,
    row), row down.
    """

    colrow1: np.ndarray
    colrow2: np.ndarray
    rect_colrow1: np.ndarray
    disparity: np.ndarray
    valid: np.ndarray
    overlap: np.ndarray
    rectified: RectifiedPair
    fraction_valid: float
    n_rejected_lr: int
    confidence: np.ndarray | None = None
    diagnostics: tuple = ()
    matcher: str = "sgbm"

    def __len__(self) -> int:
        return len(self.colrow1)

    def photo_xy(self, camera: Camera) -> np.ndarray:
        """Photo coordinates (m), shape (2, M, 2): the ``xy`` argument of ``intersect``.

        Convention: photo x right, y up (m), principal point included, distortion kept.
        """
        return np.stack([camera.photo_from_pixel(self.colrow1), camera.photo_from_pixel(self.colrow2)])


def _odd_block(block_size):
    if not (isinstance(block_size, (int, np.integer)) and block_size >= 1 and block_size % 2 == 1):
        raise InputError(f"block_size = {block_size!r}: expected an odd integer >= 1 (3, 5, 7, ...)")
    return int(block_size)


def _sgbm(left, right, *, min_disparity, num_disparities, block_size, mode, uniqueness_ratio, speckle_window, speckle_range_px):
    matcher = cv2.StereoSGBM_create(
        minDisparity=int(min_disparity),
        numDisparities=int(num_disparities),
        blockSize=block_size,
        P1=8 * block_size * block_size,
        P2=32 * block_size * block_size,
        disp12MaxDiff=-1,
        preFilterCap=63,
        uniquenessRatio=int(uniqueness_ratio),
        speckleWindowSize=int(speckle_window),
        speckleRange=int(speckle_range_px),
        mode=SGBM_MODES[mode],
    )
    raw = matcher.compute(left, right)
    disp = raw.astype(np.float32) / 16.0
    return np.where(raw > (min_disparity - 1) * 16, disp, np.nan).astype(np.float32)


def _half_right_map(left, right, lo, num, block, opts):
    """Right-to-left disparity (px, full-resolution units and grid) from the pair at half size."""
    h, w = left.shape
    size = (w // 2, h // 2)
    lh = cv2.resize(left[: 2 * size[1], : 2 * size[0]], size, interpolation=cv2.INTER_AREA)
    rh = cv2.resize(right[: 2 * size[1], : 2 * size[0]], size, interpolation=cv2.INTER_AREA)
    lo_h = int(np.floor(lo / 2.0)) - 1
    num_h = 16 * int(np.ceil((np.ceil((lo + num) / 2.0) + 1 - lo_h) / 16))
    pad = max(abs(lo_h), abs(lo_h + num_h - 1)) + 1
    o = {**opts, "min_disparity": lo_h, "num_disparities": num_h, "block_size": max(3, block - 2)}
    a = cv2.copyMakeBorder(np.ascontiguousarray(rh[:, ::-1]), 0, 0, pad, pad, cv2.BORDER_CONSTANT, value=0)
    b = cv2.copyMakeBorder(np.ascontiguousarray(lh[:, ::-1]), 0, 0, pad, pad, cv2.BORDER_CONSTANT, value=0)
    dh = _sgbm(a, b, **o)[:, pad : pad + size[0]][:, ::-1] * 2.0
    full = np.full((h, w), np.nan, np.float32)
    full[: 2 * size[1], : 2 * size[0]] = cv2.resize(dh, (2 * size[0], 2 * size[1]), interpolation=cv2.INTER_NEAREST)
    return full


@numba.njit(cache=True)
def _lr_check(disp_l, disp_r, m1, m2, tol, check):  # pragma: no cover - compiled
    """``(valid, d, n_rejected)``: a left disparity is valid if its right pixel
    ``xr = rint(col - d)`` is inside the image, both footprints hold (``m1`` at the pixel,
    ``m2`` at xr) and, with ``check``, the right map agrees there within ``tol`` px; ``d`` is
    ``disp_l`` where valid, NaN elsewhere; ``n_rejected`` counts the matched pixels inside
    ``m1`` that the check (or the image edge) rejects."""
    h, w = disp_l.shape
    valid = np.zeros((h, w), np.bool_)
    d = np.full((h, w), np.nan, np.float32)
    n_rej = 0
    for r in range(h):
        for c in range(w):
            v = disp_l[r, c]
            if not np.isfinite(v):
                continue
            xr = np.int64(np.rint(np.float32(c) - v))
            ok = 0 <= xr < w
            if ok and check:
                b = disp_r[r, xr]
                ok = np.isfinite(b) and abs(b - v) <= tol
            if not ok:
                if m1[r, c]:
                    n_rej += 1
                continue
            if m1[r, c] and m2[r, xr]:
                valid[r, c] = True
                d[r, c] = v
    return valid, d, n_rej


@numba.njit(cache=True)
def _take_refined(d, refined, inner, valid):  # pragma: no cover - compiled
    """In place: ``d`` = ``refined`` where ``inner``; a match whose right column leaves
    ``[0, w - 1]`` becomes invalid (NaN)."""
    h, w = d.shape
    for r in range(h):
        for c in range(w):
            if inner[r, c]:
                d[r, c] = refined[r, c]
            if valid[r, c]:
                x2 = np.float32(c) - d[r, c]
                if not (x2 >= 0 and x2 <= w - 1):
                    valid[r, c] = False
                    d[r, c] = np.nan
            else:
                d[r, c] = np.nan


@numba.njit(cache=True)
def _inside_both(c1, c2, wo, ho):  # pragma: no cover - compiled
    """Rows whose pixels in both frames are finite and inside ``[-0.5, size - 0.5]``."""
    n = c1.shape[0]
    out = np.empty(n, np.bool_)
    for i in range(n):
        ok = True
        for c in (c1, c2):
            x, y = c[i, 0], c[i, 1]
            ok = ok and x >= -0.5 and x <= wo - 0.5 and y >= -0.5 and y <= ho - 0.5
        out[i] = ok  # NaN fails every comparison
    return out


def _check_range(disp_l, mask, lo, num, tol):
    """``(min_disparity, num_disparities)`` of the right-to-left SGBM of the left-right check.

    Only disparities the left map found (inside ``mask``) can pass the check: its 0.01 and
    99.99 percentiles, widened by a quarter of their spread plus ``tol`` + 2 px, rounded out
    to SGBM's multiple of 16 and kept inside ``[lo, lo + num)``. On the default 2048 px scene
    the search shrinks from 128 to 64 disparities (the range derived from the height range is
    conservative; the matches span 35 px) and the check's SGBM costs ~60 % of the first; a
    left disparity outside the narrowed range finds no agreeing right disparity and is
    rejected. Measured there: 200 valid matches more and 59 fewer (of 2.75 M) than with the
    full range, DEM RMSE 13.561 -> 13.566 m, p99 45.28 -> 45.32 m; the demo unchanged.
    """
    d = disp_l[mask]
    d = d[np.isfinite(d)]
    if d.size < 100:
        return lo, num
    a, b = np.percentile(d, [0.01, 99.99])
    widen = 0.25 * (b - a) + tol + 2.0
    lo2 = max(lo, int(np.floor(a - widen)))
    hi2 = min(lo + num, int(np.ceil(b + widen)) + 1)  # exclusive
    num2 = 16 * int(np.ceil((hi2 - lo2) / 16))
    if num2 >= num:
        return lo, num
    lo2 = min(lo2, lo + num - num2)  # the rounding stays inside the full range
    return lo2, num2


def _box_mean(a, block):
    return cv2.boxFilter(a, cv2.CV_32F, (block, block), normalize=True, borderType=cv2.BORDER_REFLECT)


@numba.njit(cache=True, parallel=True)
def _bspline_rows_kernel(coef, cols, out):  # pragma: no cover - compiled
    h, w = coef.shape
    for r in numba.prange(h):
        for c in range(w):
            x = cols[r, c]
            i = int(np.floor(x))
            t = x - i
            t2 = t * t
            t3 = t2 * t
            wts = ((1 - t) ** 3 / 6, (3 * t3 - 6 * t2 + 4) / 6, (-3 * t3 + 3 * t2 + 3 * t + 1) / 6, t3 / 6)
            acc = 0.0
            for k in range(4):
                j = i - 1 + k  # mirrored at the ends, as the prefilter assumes; clamped beyond
                j = -j if j < 0 else j
                j = 2 * (w - 1) - j if j > w - 1 else j
                j = min(max(j, 0), w - 1)
                acc += wts[k] * coef[r, j]
            out[r, c] = acc


def _row_spline(image) -> np.ndarray:
    """Cubic B-spline coefficients of every row (the prefilter of :func:`_sample_rows`)."""
    return scipy.ndimage.spline_filter1d(np.asarray(image, np.float64), order=3, axis=1, mode="mirror").astype(np.float32)


def _sample_rows(coef, cols) -> np.ndarray:
    """The rows' cubic B-spline at columns ``cols`` (px, same shape; each row in its own row).

    The sub-pixel refinement reads the right image at ``col - d``; the interpolating cubic
    B-spline (Unser 1999, IEEE Signal Proc. Mag. 16(6)) has a far smaller phase-dependent
    shift than the Keys kernel of ``cv2.INTER_CUBIC``, whose bias of a few hundredths of a
    pixel (Schreier, Braasch & Sutton 2000, Opt. Eng. 39(11)) does not average out when the
    scene's disparities share their fractional part (flat terrain, a small B/H).
    """
    out = np.empty(coef.shape, np.float32)
    _bspline_rows_kernel(coef, np.ascontiguousarray(cols, np.float32), out)
    return out


def _zncc_weighted(left, warped, v, block):
    """ZNCC of the ``block`` windows over the pixels of weight ``v`` (0/1) only."""
    n = _box_mean(v, block)
    with np.errstate(divide="ignore", invalid="ignore"):
        ml, mw = _box_mean(v * left, block) / n, _box_mean(v * warped, block) / n
        cov = _box_mean(v * left * warped, block) / n - ml * mw
        vl = _box_mean(v * left * left, block) / n - ml * ml
        vw = _box_mean(v * warped * warped, block) / n - mw * mw
        return cov / np.sqrt(np.maximum(vl, 1e-6) * np.maximum(vw, 1e-6))


def refinement_support(disparity, mask_left, mask_right) -> np.ndarray:
    """(H, W) float32 0/1: the left pixels whose data the sub-pixel refinement may use.

    A pixel counts if its disparity is valid, it is inside the left footprint with its 3 x 3
    neighbours (the x-gradient's stencil), and the right image is read at ``col - d`` inside
    the right footprint with 2 px to spare on either side along the row and its rows above
    and below (the cubic B-spline's four coefficients and the gradient's stencil); then the
    set is eroded by the 3 x 3 gradient stencil once more (the warped right image of an
    invalid neighbour is read at the wrong disparity). Every other pixel (a hole, the made-up
    grey values outside a footprint, a neighbour whose match left the other frame) has
    weight 0: a window clipped by a footprint edge is refined on its valid part alone.
    """
    h, w = disparity.shape
    k3 = np.ones((3, 3), np.uint8)
    ml = cv2.erode(np.asarray(mask_left, np.uint8), k3, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    mr = cv2.erode(np.asarray(mask_right, np.uint8), np.ones((3, 5), np.uint8), borderType=cv2.BORDER_CONSTANT,
                   borderValue=0)
    v = np.zeros((h, w), np.uint8)
    _support_kernel(np.ascontiguousarray(disparity, np.float32), ml, mr, v)
    return cv2.erode(v, k3, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(np.float32)


@numba.njit(cache=True)
def _support_kernel(d, ml, mr, out):  # pragma: no cover - compiled
    """``out[r, c] = mr[r, rint(c - d)]`` where ``d`` is finite, ``ml`` holds and the column is inside."""
    h, w = d.shape
    for r in range(h):
        for c in range(w):
            v = d[r, c]
            if ml[r, c] and np.isfinite(v):
                xr = np.int64(np.rint(np.float32(c) - v))
                if 0 <= xr < w:
                    out[r, c] = mr[r, xr]


#: The least share of a refinement window's pixels that must be usable
#: (:func:`refinement_support`) for a match to be refined (a 9 x 9 window: 27 of 81 pixels).
MIN_SUPPORT = 1.0 / 3.0
#: The largest change (px) the sub-pixel refinement may make to the matcher's whole-pixel
#: disparity: a refinement that converges further away says the winner is not the pixel of
#: the cost minimum, and the match is rejected (:func:`_refine`).
MAX_REFINE_CHANGE_PX = 0.5
#: The options with which the reconstruction pipelines' dense stages (two frames,
#: ``pipeline.reconstruct``, and each pair of a strip, ``pipeline.strip``) match terrain: a
#: match the refinement does not converge to is dropped (``reject_unrefined`` of
#: :func:`match_rectified_pair`; not the library's default, which also serves scenes with depth edges).
TERRAIN_MATCH_OPTIONS = {"reject_unrefined": True}


def _refine(left, right, disparity, block, method, iterations=3, support=None, reject=False):
    """Sub-pixel refinement of a disparity map (px) by ``"parabola"`` or ``"lk"``.

    ``"parabola"``: the vertex of the parabola through the ZNCC of the left window with the
    right image read (cubic B-spline along the row, :func:`_sample_rows`) at ``d - 1, d,
    d + 1`` px. ``"lk"``: Lucas-Kanade steps
    ``delta = sum(g e) / sum(g^2)`` with g the x-gradient of the warped right image and e the
    zero-mean difference to the left window. A step belongs to the window: it is added to
    the window-mean disparity (over valid pixels). Each step is clipped to 0.5 px, the total
    change to :data:`MAX_REFINE_CHANGE_PX` (0.5 px): beyond it the matcher's whole-pixel value
    is kept, or, with ``reject``, the match is returned as NaN: the refinement converged to a
    disparity the whole-pixel winner does not round to, so on terrain the winner is a false match (SGBM on the Mars inertial 80 km scene of
    ``benchmarks/calibration.py``: 88 % of the matches whose refinement moved more than 1 px and
    5 % of those that moved 0.5-1 px were off by more than 1 px, against 0.4-1.6 % below 0.5 px;
    ``benchmarks/calibration_edges.py --refinement --before``, docs/calibration.md, "The third
    fit").

    Every sum runs over the pixels of ``support`` (0/1, :func:`refinement_support`; default:
    the valid disparities) only: a window clipped by a footprint edge or a hole is refined
    on its valid part, never on filled grey values or on the right image read at a made-up
    disparity. Pixels whose window holds less than :data:`MIN_SUPPORT` of usable pixels keep
    the matcher's value (and are never rejected).
    """
    h, w = left.shape
    cols = np.broadcast_to(np.arange(w, dtype=np.float32), (h, w))
    d0 = np.nan_to_num(disparity, nan=0.0).astype(np.float32)
    d = d0.copy()
    valid = np.isfinite(disparity).astype(np.float32)
    is_valid = valid > 0
    v = valid if support is None else np.asarray(support, np.float32)
    n_v = _box_mean(v, block)
    inv_n = np.where(n_v > 1e-6, 1.0 / np.maximum(n_v, 1e-6), 0.0).astype(np.float32)  # 0 where no pixel is usable
    mean_l = _box_mean(v * left, block) * inv_n
    left_c = left - mean_l  # the zero-mean left window (the same every iteration)
    var_l = np.maximum(_box_mean(v * left * left, block) * inv_n - mean_l * mean_l, 0.0)
    n_valid = _box_mean(valid, block)
    coef = _row_spline(right)
    for _ in range(iterations):
        if method == "parabola":
            c = []
            for k in (-1.0, 0.0, 1.0):
                warped = _sample_rows(coef, cols - d - k)
                c.append(_zncc_weighted(left, warped, v, block))
            cm, c0, cp = c
            den = cm - 2 * c0 + cp
            with np.errstate(divide="ignore", invalid="ignore"):
                step = np.where(den < -1e-6, 0.5 * (cm - cp) / den, 0.0).astype(np.float32)
        else:
            warped = _sample_rows(coef, cols - d)
            gx = cv2.Sobel(warped, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
            # the window's contrast ratio (gain): the frames are stretched each on its own, so
            # their contrasts differ; an unmatched gain leaves a term (k - 1)(l - mean l) in the
            # residual that the gradient does not average out where the window is clipped
            moments = _box_mean(_lk_moments(warped, v), block)
            sums = _box_mean(_lk_terms(warped, gx, moments, inv_n, var_l, left_c, v), block)
            step = _lk_step(sums)
        # the step is the window's: it corrects the window-mean disparity (updating the
        # pixel's own value instead amplifies high-frequency errors from one iteration to
        # the next, as 1 - box filter exceeds 1 at some frequencies), the mean over the same
        # usable pixels the step was measured on
        means = _box_mean(_lk_moments(d, v, valid), block)
        _lk_update(d, means, step, inv_n, n_v, n_valid, is_valid)
    refined = n_v >= MIN_SUPPORT
    d = np.where(refined, d, d0)
    d = np.where(refined & ~(np.abs(d - d0) <= MAX_REFINE_CHANGE_PX), np.nan if reject else d0, d)
    return np.where(np.isfinite(disparity), d, np.nan).astype(np.float32)


@numba.njit(cache=True)
def _lk_moments(a, v, v2=None):  # pragma: no cover - compiled
    """(H, W, 2) float32: ``v a`` and ``v a^2`` (or, with ``v2``, ``v a`` and ``v2 a``), to box-filter."""
    h, w = a.shape
    out = np.empty((h, w, 2), np.float32)
    for r in range(h):
        for c in range(w):
            x = a[r, c]
            out[r, c, 0] = v[r, c] * x
            out[r, c, 1] = v[r, c] * x * x if v2 is None else v2[r, c] * x
    return out


@numba.njit(cache=True, error_model="numpy")
def _lk_terms(warped, gx, moments, inv_n, var_l, left_c, v):  # pragma: no cover - compiled
    """(H, W, 2) float32: ``v g e`` and ``v g^2`` of the Lucas-Kanade step, with the residual
    ``e = (w - mean w) - k (l - mean l)``, ``k = sqrt(var w / var l)`` over the usable pixels."""
    h, w = warped.shape
    out = np.empty((h, w, 2), np.float32)
    for r in range(h):
        for c in range(w):
            mw = moments[r, c, 0] * inv_n[r, c]
            vw = max(moments[r, c, 1] * inv_n[r, c] - mw * mw, np.float32(0.0))
            vl = var_l[r, c]
            k = np.float32(np.sqrt(vw / max(vl, np.float32(1e-6)))) if vl > 1e-6 else np.float32(1.0)
            g = gx[r, c]
            e = (warped[r, c] - mw) - k * left_c[r, c]
            out[r, c, 0] = v[r, c] * g * e
            out[r, c, 1] = v[r, c] * g * g
    return out


@numba.njit(cache=True, error_model="numpy")
def _lk_step(sums):  # pragma: no cover - compiled
    """``sum(v g e) / sum(v g^2)`` where the gradient energy is > 1e-6, else 0."""
    h, w, _ = sums.shape
    out = np.zeros((h, w), np.float32)
    for r in range(h):
        for c in range(w):
            den = sums[r, c, 1]
            if den > 1e-6:
                out[r, c] = sums[r, c, 0] / den
    return out


@numba.njit(cache=True)
def _lk_update(d, means, step, inv_n, n_v, n_valid, is_valid):  # pragma: no cover - compiled
    """In place: ``d`` = the window-mean disparity (over the usable pixels, else the valid ones)
    where valid, plus the step clipped to 0.5 px (NaN counts as 0)."""
    h, w = d.shape
    for r in range(h):
        for c in range(w):
            x = d[r, c]
            if is_valid[r, c]:
                if n_v[r, c] > 1e-6:
                    m = means[r, c, 0] * inv_n[r, c]
                elif n_valid[r, c] > 0:
                    m = means[r, c, 1] / n_valid[r, c]
                else:
                    m = np.float32(0.0)
                x = m if np.isfinite(m) else np.float32(0.0)
            s = step[r, c]
            if not np.isfinite(s):
                s = np.float32(0.0)
            d[r, c] = x + min(max(s, np.float32(-0.5)), np.float32(0.5))


def _continuous(d, block, max_step_px=2.0):
    """True where the valid disparities of the ``block`` x ``block`` window span <= ``max_step_px``
    (no depth edge inside the window); NaN pixels do not count."""
    big = np.float32(1e6)
    k = np.ones((block, block), np.uint8)
    fin = np.isfinite(d)
    dmax = cv2.dilate(np.where(fin, d, -big).astype(np.float32), k)
    dmin = cv2.erode(np.where(fin, d, big).astype(np.float32), k)
    return fin & ((dmax - dmin) <= max_step_px)


#: The Gaussian (sigma, px) that smooths a disparity map before its Laplacian (:func:`curvature_factor`).
CURVATURE_SMOOTH_PX = 1.5
#: A match's extra error (px) per px of disparity curvature over its window, ``|lap d| b^2``,
#: and the curvature (px / px^2) below which none is counted: fitted with
#: ``products.dem.SLOPE_MATCH_GAIN`` and ``options.dense_sigma_px`` on the fifteen fitted scenes
#: of benchmarks/calibration.py (``benchmarks/calibration_fit.py``; the fit puts the floor at
#: 3e-5, i.e. none: 0.10 and 0.02 before the refinement's false-match rule), validated on its
#: ten held-out ones (docs/calibration.md, "The third fit").
CURVATURE_GAIN = 0.05
CURVATURE_NOISE = 0.0
#: The flat-ground sigma (px) a confidence is relative to (``options.dense_sigma_px``'s default).
SIGMA_REF_PX = 0.067


def disparity_curvature(d, valid) -> np.ndarray:
    """(H, W) float32 ``|lap d|`` (px / px^2): the 5-point Laplacian of the valid disparities
    ``d`` (px) smoothed by a Gaussian of ``CURVATURE_SMOOTH_PX`` (normalised by the valid
    pixels' weight, so holes do not pull it to 0)."""
    num = cv2.GaussianBlur(np.where(valid, d, 0.0).astype(np.float32), (0, 0), CURVATURE_SMOOTH_PX)
    den = cv2.GaussianBlur(valid.astype(np.float32), (0, 0), CURVATURE_SMOOTH_PX)
    with np.errstate(invalid="ignore", divide="ignore"):
        smooth = np.where(den > 1e-3, num / den, 0.0).astype(np.float32)
    return np.abs(cv2.Laplacian(smooth, cv2.CV_32F, ksize=1))


def curvature_factor(d, valid, *, window_px: int) -> np.ndarray:
    """(H, W) >= 1: by how much the local curvature of the disparity map raises a match's sigma.

    ``sqrt(1 + (CURVATURE_GAIN max(|lap d| - CURVATURE_NOISE, 0) b^2 / SIGMA_REF_PX)^2)`` with
    ``|lap d|`` of :func:`disparity_curvature` and b = ``window_px``:
    a window on a curved disparity surface matches its mean, not its centre, and a rough map
    is a noisy one. Measured against the ray-cast truth of the nineteen calibration scenes
    (``benchmarks/calibration_curvature.py``, SGBM + Lucas-Kanade): the matches' error NMAD
    0.099 px below |lap d| = 0.01, then 0.135, 0.187, 0.257, 0.366, 0.521 and 0.716 px in the
    bins 0.01-0.02-0.03-0.05-0.08-0.12-inf. 1 where there is no valid disparity.

    >>> y, x = np.mgrid[0:32, 0:32].astype(np.float32)
    >>> f = curvature_factor(0.0 * x, np.ones((32, 32), bool), window_px=9)
    >>> round(float(f[16, 16]), 2)   # a plane: no curvature
    1.0
    >>> f = curvature_factor(0.01 * (x - 16) ** 2, np.ones((32, 32), bool), window_px=9)
    >>> round(float(f[16, 16]), 2)   # |lap d| = 0.02: 0.05 x 0.02 x 81 = 0.081 px on 0.067 px
    1.57
    >>> f = curvature_factor(0.05 * (x - 16) ** 2, np.ones((32, 32), bool), window_px=9)
    >>> round(float(f[16, 16]), 1)   # |lap d| = 0.1: 0.05 x 0.1 x 81 = 0.41 px, 6.1 x 0.067 px
    6.1
    """
    return np.where(valid, sigma_factor_of_curvature(disparity_curvature(d, valid), window_px=window_px),
                    1.0).astype(np.float32)


def sigma_factor_of_curvature(lap, *, window_px: int) -> np.ndarray:
    """The factor of :func:`curvature_factor` for curvatures ``lap`` (px / px^2, array_like)."""
    excess = np.maximum(np.asarray(lap, np.float32) - np.float32(CURVATURE_NOISE), np.float32(0.0))
    extra = np.float32(CURVATURE_GAIN * float(window_px) ** 2 / SIGMA_REF_PX) * excess
    return np.sqrt(1.0 + extra * extra)


def _footprint_distance(mask) -> np.ndarray:
    """Distance (px) of every pixel inside ``mask`` to its nearest pixel outside (the image's
    own border does not count: only footprint edges inside the canvas)."""
    m = cv2.copyMakeBorder(mask.astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=1)
    if m.all():
        return np.full(mask.shape, np.inf, np.float32)
    return cv2.distanceTransform(m, cv2.DIST_L2, 3)[1:-1, 1:-1]


def _edge_distance_weighting(d, conf, valid, mask_left, mask_right, *, window_px: int = 9, support=None) -> None:
    """In place: matches on the outermost pixel ring of either footprint (distance <= 1.5 px:
    the 3 x 3 pre-filter already reaches outside) are dropped; every other match's confidence
    is scaled by ``sqrt(n / b^2)``, n the usable pixels (:func:`refinement_support`) of its
    ``b`` x ``b`` refinement window (``window_px``): a window clipped by a footprint edge (or
    a hole) measures the match on fewer pixels, so with a sigma larger by ``sqrt(b^2 / n)``.

    Measured on the scenes of ``benchmarks/calibration.py`` (the RMS of each match's error
    against the ray-cast truth over its sigma ``dense_sigma_px / confidence``, by its distance
    to the nearer edge of the two frames; the median over the scenes of its ratio to that of
    the matches more than 20 px inside): with the earlier ramp ``clip((dist - 0.5) / 3, 0.5,
    1)`` within 3.5 px (nineteen scenes), 0.84 at 0-3 px, 0.99 at 3-4, 1.19 at 4-5, 1.18 at
    5-6, 1.10 at 6-8, 1.01 at 8-12 px: the windows are clipped to about 7 px from the edge, and
    the ramp over-weighted their errors where it acted and under-weighted them beyond it; with
    this factor (twenty-two scenes) 1.04, 1.01, 1.00, 0.96, 1.01 and 1.01 (docs/calibration.md,
    "The frames' edges"). ``support``: the refinement's own (:func:`refinement_support` of the
    disparities it refined), reused for the matches still valid.
    """
    if not valid.any():
        return
    _edge_weight_kernel(d, conf, valid, _footprint_distance(mask_left), _footprint_distance(mask_right))
    if support is None:
        sup = refinement_support(np.where(valid, d, np.nan).astype(np.float32), mask_left, mask_right)
    else:
        sup = np.where(valid, support, np.float32(0.0)).astype(np.float32)
    frac = np.clip(_box_mean(sup, int(window_px)), 1.0 / (window_px * window_px), 1.0)
    conf *= np.where(valid, np.sqrt(frac), 1.0).astype(np.float32)


@numba.njit(cache=True)
def _edge_weight_kernel(d, conf, valid, d1, d2):  # pragma: no cover - compiled
    h, w = d.shape
    for r in range(h):
        for c in range(w):
            if not valid[r, c]:
                continue
            xr = min(max(np.int64(np.rint(c - d[r, c])), 0), w - 1)
            if min(d1[r, c], d2[r, xr]) <= 1.5:
                valid[r, c] = False


def match_rectified_pair(
    left,
    right,
    *,
    min_disparity: int,
    num_disparities: int,
    mask_left=None,
    mask_right=None,
    matcher: str = "sgbm",
    block_size: int = 5,
    mode: str = "3way",
    uniqueness_ratio: int = 10,
    speckle_window: int = 100,
    speckle_range_px: int = 2,
    lr_max_diff_px: float = 1.0,
    lr_check: str = "full",
    subpixel: str = "auto",
    refine_block_size: int = 9,
    percentiles=(0.5, 99.5),
    mgm_options: dict | None = None,
    warn: bool = True,
    limits=None,
    reject_unrefined: bool = False,
) -> RectifiedDisparity:
    """Disparity and confidence of a rectified pair or tile: plain arrays in, plain arrays out.

    Parameters
    ----------
    left, right : (H, W) array
        Rectified images (8/16-bit, integer or float, each with its own grey scale; NaN = no data).
    min_disparity, num_disparities : int
        Search ``[min_disparity, min_disparity + num_disparities)`` px (``d = col_l - col_r``);
        ``num_disparities`` a multiple of 16 for ``"sgbm"``.
    mask_left, mask_right : (H, W) bool array, optional
        True where the pixel is usable (the footprints).
    matcher : {"sgbm", "mgm"}
        OpenCV StereoSGBM (both directions, left-right check, Lucas-Kanade sub-pixel), or
        More Global Matching on a census cost (:func:`monostereo.match.mgm.match_rectified`,
        options in ``mgm_options``).
    block_size, mode, uniqueness_ratio, speckle_window, speckle_range_px, lr_check
        SGBM's options (see :func:`dense_match`).
    lr_max_diff_px : float
        Left-right tolerance (px) of SGBM (MGM: ``mgm_options["lr_max_diff_px"]``, 2 px).
    subpixel : {"auto", "lk", "parabola", "sgbm", "none"}
        ``"auto"`` = ``"lk"`` for both matchers (on the rendered demo scene MGM's own
        V-shaped fit + median gives a DEM NMAD of 49.6 m, with LK 44.5 m; on the
        motorcycle LK raises MGM's bad-0.5 from 0.094 to 0.109); ``"sgbm"``/``"none"`` keep
        the matcher's value. A refinement is kept only where the window's disparities are
        continuous (span <= 2 px) and it moves the value by <= 0.5 px.
    refine_block_size : int
        Window (odd, px) of the refinement.
    percentiles : (float, float)
        Per-frame 8-bit stretch (each frame on its own valid pixels).
    warn : bool
        Issue a :class:`DenseMatchWarning` for each diagnostic.
    limits : ((float, float), (float, float)), optional
        The 8-bit stretch limits of the left and the right image, instead of ``percentiles``
        of the images given (a tile of a pair passes those of the whole pair, so that every
        tile sees the grey scale of the untiled run: :mod:`monostereo.match.tiles`).
    reject_unrefined : bool
        Drop a match the sub-pixel refinement would move by more than
        :data:`MAX_REFINE_CHANGE_PX` (:func:`_refine`), also in a window whose disparities are
        not continuous, instead of keeping its whole-pixel value. Right for terrain, where a
        disparity step inside the 9 px window is a false plateau: the reconstruction's dense
        stage sets it (on the calibration scenes the DEM's RMSE fell on 18 of 22, by up to 26 %,
        the filled share by at most 1.5 points; docs/calibration.md, "The third fit"). Not for
        scenes with depth edges: on the Middlebury motorcycle (visible pixels, MGM) the
        coverage falls from 0.980 to 0.861, bad-2 with holes rises from 0.048 to 0.152 while
        bad-1 on the matched pixels falls from 0.047 to 0.028 (``benchmarks/dense_quality.py
        --skip-rendered``). Default False.

    Returns
    -------
    RectifiedDisparity
        ``disparity`` (NaN = none), ``confidence`` in [0, 1] (SGBM: the left-right agreement
        ``1 - |d_l - d_r| / (tol + 1)``, halved where the window is not continuous; either
        matcher: lowered within 3.5 px of a footprint edge and divided by
        :func:`curvature_factor`), counts, ``at_range_edge`` (winners at the search range's
        ends, rejected, and their map ``range_edge``), ``fraction_valid`` and ``diagnostics``.

    Convention: ``d = col_left - col_right`` (px) on the same row.
    """
    if matcher not in MATCHERS:
        raise InputError(f"matcher = {matcher!r}: expected one of {', '.join(map(repr, MATCHERS))}")
    if subpixel not in SUBPIXEL + ("auto", "none"):
        raise InputError(f"subpixel = {subpixel!r}: expected 'auto', 'none' or one of {', '.join(map(repr, SUBPIXEL))}")
    if lr_check not in LR_CHECKS:
        raise InputError(f"lr_check = {lr_check!r}: expected one of {', '.join(map(repr, LR_CHECKS))}")
    if not lr_max_diff_px >= 0:
        raise InputError(f"lr_max_diff_px = {lr_max_diff_px!r}: expected a distance >= 0 in pixels, e.g. 1.0")
    block = _odd_block(block_size)
    refine_block = _odd_block(refine_block_size)
    a = np.asarray(left, dtype=np.float32)
    b = np.asarray(right, dtype=np.float32)
    if a.ndim != 2 or a.shape != b.shape:
        raise InputError(f"left {a.shape} and right {b.shape}: expected two 2-D images of the same shape")
    ml = np.isfinite(a) if mask_left is None else (np.asarray(mask_left, bool) & np.isfinite(a))
    mr = np.isfinite(b) if mask_right is None else (np.asarray(mask_right, bool) & np.isfinite(b))
    lo, num = int(min_disparity), int(num_disparities)
    h, w = a.shape
    if limits is None:
        lims = [stretch_limits([img], [m], percentiles=percentiles) for img, m in ((a, ml), (b, mr))]
    else:
        lims = [(float(lim[0]), float(lim[1])) for lim in limits]
    for which, lim in zip(("left", "right"), lims):
        if is_flat(*lim):
            raise DataError(
                f"the {which} rectified image is flat (grey values {lim[0]:g}..{lim[1]:g} in its footprint): "
                "no texture to match; give textured images"
            )
    fa, fb = _fill_rows(a, ml), _fill_rows(b, mr)  # windows at a footprint edge see texture
    if subpixel == "auto":
        subpixel = "lk"
    cont = None  # the continuity map of the matcher's disparities (SGBM computes it for its confidence)
    if matcher == "mgm":
        res = match_rectified(fa, fb, min_disparity=lo, num_disparities=num, mask_left=ml, mask_right=mr,
                              **(mgm_options or {}))
        d, conf, n_rej, edge = res.disparity, res.confidence, res.n_rejected_lr, res.at_range_edge
        at_edge = res.range_edge
        valid = np.isfinite(d)
    else:
        if mode not in SGBM_MODES:
            raise InputError(f"mode = {mode!r}: expected one of {', '.join(map(repr, SGBM_MODES))}")
        left8 = normalize_to_uint8(fa, limits=lims[0])
        right8 = normalize_to_uint8(fb, limits=lims[1])
        opts = dict(
            min_disparity=lo, num_disparities=num, block_size=block, mode=mode, uniqueness_ratio=uniqueness_ratio,
            speckle_window=speckle_window, speckle_range_px=speckle_range_px,
        )

        # SGBM leaves the first max(d) and last -min(d) columns unmatched (the search would leave
        # the image): pad both images so that every column is searched, then crop.
        def padded_sgbm(x, y, lo_=lo, num_=num):
            pad = max(abs(lo_), abs(lo_ + num_ - 1)) + 1
            x = cv2.copyMakeBorder(x, 0, 0, pad, pad, cv2.BORDER_CONSTANT, value=0)
            y = cv2.copyMakeBorder(y, 0, 0, pad, pad, cv2.BORDER_CONSTANT, value=0)
            return _sgbm(x, y, **{**opts, "min_disparity": lo_, "num_disparities": num_})[:, pad : pad + w]

        disp_l = padded_sgbm(left8, right8)
        lr_tol = float(lr_max_diff_px)
        if lr_check == "full":
            lo_r, num_r = _check_range(disp_l, ml, lo, num, lr_tol)
            disp_r = np.fliplr(padded_sgbm(np.ascontiguousarray(np.fliplr(right8)),
                                           np.ascontiguousarray(np.fliplr(left8)), lo_r, num_r))
        elif lr_check == "half":
            disp_r = _half_right_map(left8, right8, lo, num, block, opts)
            lr_tol += 1.0  # the half-resolution map is quantised to 2 px steps
        else:
            disp_r = np.where(np.isfinite(disp_l), disp_l, np.nan)  # the left map itself: every match passes
        # the left-right check and both footprints (not eroded), in one compiled pass (see _lr_check)
        valid, d, n_rej = _lr_check(disp_l, disp_r, ml, mr, np.float32(lr_tol), lr_check != "none")
        rr, cc = np.nonzero(valid)
        conf = np.zeros((h, w), np.float32)
        if lr_check == "none":
            conf[rr, cc] = 1.0
        else:
            xr = np.clip(np.rint(cc - d[rr, cc]).astype(np.int64), 0, w - 1)
            conf[rr, cc] = 1.0 - np.abs(disp_r[rr, xr] - d[rr, cc]) / (lr_tol + 1.0)
        # a winner at the first or last disparity searched: the cost minimum may lie outside
        # the range (a peak beyond it, or the range too narrow), so the match is rejected
        at_edge = valid & ((np.abs(d - lo) < 1.0) | (np.abs(d - (lo + num - 1)) < 1.0))
        edge = float(at_edge.sum() / max(int(valid.sum()), 1))
        valid &= ~at_edge
        cont = _continuous(d, refine_block)
        conf = np.where(valid & ~cont, 0.5 * conf, conf).astype(np.float32)
    support = None  # the refinement's usable pixels (refinement_support), reused by the confidence
    if subpixel in ("lk", "parabola") and valid.any():
        scales = [np.float32(255.0 / (lim[1] - lim[0])) for lim in lims]
        fl = ((fa - np.float32(lims[0][0])) * scales[0]).astype(np.float32)
        fr = ((fb - np.float32(lims[1][0])) * scales[1]).astype(np.float32)
        d = np.where(valid, d, np.nan).astype(np.float32)
        # on the usable pixels of each window only (refinement_support: inside both footprints,
        # not a hole), and only where the window's disparities are continuous
        support = refinement_support(d, ml, mr)
        refined = _refine(fl, fr, d, refine_block, subpixel, support=support, reject=reject_unrefined)
        # a match the refinement rejects (NaN) is dropped also where the window's disparities
        # are not continuous and the matcher's value would be kept: on terrain it is a false match there too
        rejected = np.isnan(refined) & valid
        _take_refined(d, refined, _continuous(d, refine_block) if cont is None else cont, valid)
        d[rejected] = np.nan
    valid &= np.isfinite(d)
    _edge_distance_weighting(d, conf, valid, ml, mr, window_px=refine_block, support=support)
    conf = conf / curvature_factor(d, valid, window_px=refine_block)
    d = np.where(valid, d, np.nan).astype(np.float32)
    conf = np.where(valid, conf, 0.0).astype(np.float32)
    frac = float(valid.sum() / max(searchable_pixels(ml, mr, lo, num), 1))
    diags = diagnose(edge, frac, lo, num)
    if warn:
        for msg in diags:
            warnings.warn(msg, DenseMatchWarning, stacklevel=2)
    return RectifiedDisparity(d, conf, int(n_rej), 0 if matcher == "sgbm" else int(res.n_rejected_unique),
                              edge, frac, diags, range_edge=at_edge)


def dense_match(
    image1,
    image2,
    *,
    camera: Camera,
    pose1: Pose,
    pose2: Pose,
    depth_range_m: tuple[float, float],
    mask1=None,
    mask2=None,
    rectified: RectifiedPair | None = None,
    matcher: str = "sgbm",
    block_size: int = 5,
    mode: str = "3way",
    uniqueness_ratio: int = 10,
    speckle_window: int = 100,
    speckle_range_px: int = 2,
    lr_max_diff_px: float = 1.0,
    lr_check: str = "full",
    subpixel: str = "auto",
    refine_block_size: int = 9,
    margin_px: float = 2.0,
    percentiles=(0.5, 99.5),
    max_memory_bytes: int = 2 * 1024**3,
    interpolation: str = "cubic",
    mgm_options: dict | None = None,
    reject_unrefined: bool = False,
) -> DenseMatches:
    """Dense correspondences of two frames with known poses (rectify + SGBM or MGM + checks).

    Parameters
    ----------
    image1, image2 : (rows, cols) array
        Original frames (8/16-bit, integer or float, each on its own grey scale; NaN = no data).
    camera : Camera
        The camera of both frames (pixel grid and distortion).
    pose1, pose2 : Pose
        Known exterior orientations.
    depth_range_m : (float, float)
        ``(near, far)`` distance (m) of the terrain in front of camera 1 along its axis;
        sets the disparity search range (see
        :func:`~monostereo.match.rectify.depth_range_of_points`).
    mask1, mask2 : bool array, optional
        True where the original pixels are usable.
    rectified : RectifiedPair, optional
        A pair already rectified with :func:`~monostereo.match.rectify.rectify_pair`
        (then the images, masks, depth range and interpolation are taken from it).
    matcher : {"sgbm", "mgm"}
        The dense matcher (see :func:`match_rectified_pair`).
    block_size : int
        SGBM block size (odd, px); the smoothness penalties scale with its square.
    mode : {"3way", "hh", "sgbm"}
        StereoSGBM mode.
    uniqueness_ratio : int
        SGBM uniqueness margin (%).
    speckle_window : int
        Largest connected blob (px) removed as a speckle (0 = no speckle filter).
    speckle_range_px : int
        Largest disparity step (px) inside one connected region.
    lr_max_diff_px : float
        Largest difference (px) between the left and right disparity maps.
    lr_check : {"full", "half", "none"}
        The left-right consistency check: ``"full"`` a second SGBM from right to left at full
        size, searching only the disparities the first found (:func:`_check_range`; ~60 % of
        the first's cost on the default scene); ``"half"`` that second SGBM on the pair reduced to
        half size (1/8 of the cost, tolerance ``lr_max_diff_px + 1``; measured on the default
        2048 px scene it lets through outliers that raise the DEM RMSE by a quarter, on the
        1024 px demo by 1 %); ``"none"`` no check (a few hundred gross mismatches at occlusions
        and frame edges remain: the demo's DEM RMSE triples). OpenCV's own ``disp12MaxDiff``
        rejects nothing here (OpenCV 5.1, measured) and is not used. MGM always checks, from
        its one aggregated volume.
    subpixel : {"auto", "lk", "parabola", "sgbm", "none"}
        Refinement of SGBM's 1/16-px result, which is biased towards whole pixels ("pixel
        locking", up to 0.25 px): ``"lk"`` Lucas-Kanade steps on the bicubically warped
        right image, ``"parabola"`` the vertex of the ZNCC parabola at ``d - 1, d, d + 1``;
        ``"sgbm"``/``"none"`` keep the matcher's value; ``"auto"`` = ``"lk"``. Applied only
        where the window's disparities are continuous (span <= 2 px: no depth edge inside).
    refine_block_size : int
        Window (odd, px) of the refinement.
    margin_px : float
        Widening of the derived disparity range (px).
    percentiles : (float, float)
        Per-frame 8-bit stretch (each rectified image on its own valid pixels).
    max_memory_bytes : int
        Refuse search volumes larger than this (:func:`sgbm_memory_bytes`; MGM keeps a uint8
        cost volume, its transposed copy and up to three int16 sums: 4 times that).
    interpolation : {"linear", "cubic", "nearest"}
        Resampling used by the rectification.
    mgm_options : dict, optional
        Keywords of :func:`monostereo.match.mgm.match_rectified` (``P1``, ``P2``, ...).
    reject_unrefined : bool
        As :func:`match_rectified_pair` (the reconstruction's dense stage sets it: terrain).

    Returns
    -------
    DenseMatches

    Raises
    ------
    DataError
        The search range would take more than ``max_memory_bytes`` or is wider than the
        image, or there is no valid match (no texture).
    DegenerateGeometryError
        See :func:`~monostereo.match.rectify.rectify_pair`.

    Warns
    -----
    DenseMatchWarning
        Matches piled up at the edge of the search range, or a tiny match fraction (see
        :func:`monostereo.match.mgm.diagnose`).

    Convention: disparity ``d = col1_rect - col2_rect`` (pixels); poses R_object_from_camera
    with the camera looking along -Z, y up.
    """
    _odd_block(block_size)
    if matcher not in MATCHERS:
        raise InputError(f"matcher = {matcher!r}: expected one of {', '.join(map(repr, MATCHERS))}")
    if mode not in SGBM_MODES:
        raise InputError(f"mode = {mode!r}: expected one of {', '.join(map(repr, SGBM_MODES))}")
    if subpixel not in SUBPIXEL + ("auto", "none"):
        raise InputError(f"subpixel = {subpixel!r}: expected 'auto', 'none' or one of {', '.join(map(repr, SUBPIXEL))}")
    _odd_block(refine_block_size)
    if lr_check not in LR_CHECKS:
        raise InputError(f"lr_check = {lr_check!r}: expected one of {', '.join(map(repr, LR_CHECKS))}")
    if not lr_max_diff_px >= 0:
        raise InputError(f"lr_max_diff_px = {lr_max_diff_px!r}: expected a distance >= 0 in pixels, e.g. 1.0")
    if rectified is None:
        rectified = rectify_pair(
            image1, image2, camera=camera, pose1=pose1, pose2=pose2, depth_range_m=depth_range_m,
            mask1=mask1, mask2=mask2, margin_px=margin_px, interpolation=interpolation,
        )
    rp = rectified
    h, w = rp.shape
    lo, num = rp.min_disparity, rp.num_disparities
    need = sgbm_memory_bytes(w, h, num) * (4 if matcher == "mgm" else 1)
    near, far = rp.depth_range_m
    w_frame = int(rp.camera.image_size[0])  # the canvas may be wider than a frame (it holds both)
    if need > max_memory_bytes or num >= min(w, w_frame):
        raise DataError(
            f"the disparity search range [{lo}, {lo + num}) px ({num} disparities, from depth_range_m "
            f"= ({near:g}, {far:g}) m) on a {w} x {h} px rectified pair would need "
            f"{need / 1024**2:.0f} MiB (limit {max_memory_bytes / 1024**2:.0f} MiB) and must be "
            f"narrower than the image ({min(w, w_frame)} px): narrow depth_range_m to the terrain actually "
            "expected, tile the images, or raise max_memory_bytes"
        )
    res = match_rectified_pair(
        rp.image1, rp.image2, min_disparity=lo, num_disparities=num, mask_left=rp.mask1, mask_right=rp.mask2,
        matcher=matcher, block_size=block_size, mode=mode, uniqueness_ratio=uniqueness_ratio,
        speckle_window=speckle_window, speckle_range_px=speckle_range_px, lr_max_diff_px=lr_max_diff_px,
        lr_check=lr_check, subpixel=subpixel, refine_block_size=refine_block_size, percentiles=percentiles,
        mgm_options=mgm_options, warn=False, reject_unrefined=reject_unrefined,
    )
    d = res.disparity
    valid = np.isfinite(d)
    # pixels that could have a match: inside both footprints at the middle of the range
    mid = int(round(0.5 * (rp.disparity_bounds[0] + rp.disparity_bounds[1])))
    xm = np.arange(w) - mid
    overlap = rp.mask1 & (xm >= 0) & (xm < w)
    overlap &= rp.mask2[:, np.clip(xm, 0, w - 1)]
    n_overlap = int(overlap.sum())
    if not valid.any():
        raise DataError(
            f"dense matching found no valid disparity in {n_overlap} overlapping pixels: the images "
            "have no usable texture, or depth_range_m / the poses are wrong (a reversed base?); check "
            "them, or lower uniqueness_ratio and raise lr_max_diff_px"
        )
    rr, cc = np.nonzero(valid)
    rect1 = np.column_stack([cc, rr]).astype(float)
    rect2 = np.column_stack([cc - d[rr, cc].astype(float), rr.astype(float)])
    c1 = rp.original_from_rectified(rect1, 1)
    c2 = rp.original_from_rectified(rect2, 2)
    wo, ho = rp.camera.image_size
    inside = _inside_both(c1, c2, float(wo), float(ho))
    if not inside.all():
        valid[rr[~inside], cc[~inside]] = False
        d = np.where(valid, d, np.nan).astype(np.float32)
    conf = res.confidence[rr, cc][inside]
    frac = float((valid & overlap).sum() / n_overlap) if n_overlap else 0.0
    # the low-fraction diagnostic is judged on the overlap (the searchable pixels of the pair)
    diags = diagnose(res.at_range_edge, min(frac, res.fraction_valid), lo, num)
    for msg in diags:
        warnings.warn(msg, DenseMatchWarning, stacklevel=2)
    return DenseMatches(
        colrow1=c1[inside],
        colrow2=c2[inside],
        rect_colrow1=rect1[inside],
        disparity=d,
        valid=valid,
        overlap=overlap,
        rectified=rp,
        fraction_valid=frac,
        n_rejected_lr=res.n_rejected_lr,
        confidence=conf.astype(np.float32),
        diagnostics=diags,
        matcher=matcher,
    )


def dense_points(
    image1,
    image2,
    *,
    camera: Camera,
    pose1: Pose,
    pose2: Pose,
    depth_range_m: tuple[float, float],
    model: str = "rigorous",
    sigma=None,
    step: int = 1,
    **options,
):
    """Dense matching followed by the core's ray intersection: object points of every match.

    Parameters
    ----------
    image1, image2, camera, pose1, pose2, depth_range_m
        As for :func:`dense_match`.
    model : str
        Intersection model of :func:`monostereo.geometry.intersection.intersect`.
    sigma : float, optional
        Image-measurement sigma (m, photo coordinates) for the covariance.
    step : int
        Keep every ``step``-th match (1 = all), to thin large clouds before intersecting.
    **options
        Passed to :func:`dense_match`.

    Returns
    -------
    (Intersection, DenseMatches)
        ``Intersection.xyz`` (M, 3) in the object frame of the poses (m), flags, angles...

    Convention: object frame of the poses; photo coordinates x right, y up (m).
    """
    from monostereo.geometry.intersection import intersect

    if not (isinstance(step, (int, np.integer)) and step >= 1):
        raise InputError(f"step = {step!r}: expected an integer >= 1")
    dm = dense_match(image1, image2, camera=camera, pose1=pose1, pose2=pose2, depth_range_m=depth_range_m, **options)
    if step > 1:
        keep = slice(None, None, step)
        dm = DenseMatches(
            colrow1=dm.colrow1[keep], colrow2=dm.colrow2[keep], rect_colrow1=dm.rect_colrow1[keep],
            disparity=dm.disparity, valid=dm.valid, overlap=dm.overlap, rectified=dm.rectified,
            fraction_valid=dm.fraction_valid, n_rejected_lr=dm.n_rejected_lr,
            confidence=None if dm.confidence is None else dm.confidence[keep], diagnostics=dm.diagnostics,
            matcher=dm.matcher,
        )
    return intersect(dm.photo_xy(camera), [pose1, pose2], camera, model=model, sigma=sigma), dm
