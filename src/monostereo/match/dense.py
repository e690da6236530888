"""Dense matching of a rectified pair: OpenCV StereoSGBM, left-right check, sub-pixel refinement.

Pipeline (:func:`dense_match`):

1. :func:`~monostereo.match.rectify.rectify_pair` from the KNOWN poses, with the disparity
   search range derived from the geometry and the expected depth range;
2. both rectified images stretched to 8 bits with COMMON limits (percentiles);
3. a memory guard on the search volume (``max_memory_bytes``);
4. ``cv2.StereoSGBM`` (``MODE_SGBM_3WAY`` by default; ``P1 = 8 b^2``, ``P2 = 32 b^2`` for
   block size b, disparities at 1/16 px, ``minDisparity`` = the start of the derived range),
   run in both directions (the right-to-left map from the mirrored pair);
5. left-right consistency (``lr_max_diff_px``), OpenCV speckle filtering, and the footprint
   masks (eroded by half a block plus 2 px);
6. sub-pixel refinement of SGBM's 1/16 px (pixel-locked) result: Lucas-Kanade steps
   (default) or the parabola through the zero-mean normalised cross-correlation (ZNCC) at
   ``d - 1, d, d + 1`` px, both on bicubically warped float images;
7. every valid rectified pixel mapped back to the ORIGINAL images (inverse rectifying
   rotation, then the camera's distortion re-applied).

Convention: disparity ``d = col1_rect - col2_rect`` (pixels), the same row in both
rectified images; pixels (col, row) with row down, origin at the centre of the top-left pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np

from monostereo.errors import DataError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.match.rectify import RectifiedPair, rectify_pair
from monostereo.match.tiepoints import is_flat, normalize_to_uint8, stretch_limits

__all__ = ["DenseMatches", "dense_match", "dense_points", "sgbm_memory_bytes", "SGBM_MODES", "SUBPIXEL"]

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


def _zncc(left, warped, block):
    ml, mw = _box_mean(left, block), _box_mean(warped, block)
    cov = _box_mean(left * warped, block) - ml * mw
    vl = _box_mean(left * left, block) - ml * ml
    vw = _box_mean(warped * warped, block) - mw * mw
    with np.errstate(divide="ignore", invalid="ignore"):
        return cov / np.sqrt(np.maximum(vl, 1e-6) * np.maximum(vw, 1e-6))


def _refine(left, right, disparity, block, method, iterations=3):
    """Sub-pixel refinement of a disparity map (px) by ``"parabola"`` or ``"lk"``.

    ``"parabola"``: the vertex of the parabola through the ZNCC of the left window with the
    right image warped (bicubic) by ``d - 1, d, d + 1`` px. ``"lk"``: Lucas-Kanade steps
    ``delta = sum(g e) / sum(g^2)`` with g the x-gradient of the warped right image and e the
    zero-mean difference to the left window. A step belongs to the window: it is added to
    the window-mean disparity (over valid pixels). Each step is clipped to 0.5 px, the total
    change to 0.5 px (beyond that the SGBM value is kept: SGBM's own bias is < 0.25 px).
    """
    h, w = left.shape
    cols, rows = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    d0 = np.nan_to_num(disparity, nan=0.0).astype(np.float32)
    d = d0.copy()
    valid = np.isfinite(disparity).astype(np.float32)
    is_valid = valid > 0
    ml = _box_mean(left, block)
    left_c = left - ml  # the zero-mean left window (the same every iteration)
    n_valid = _box_mean(valid, block)
    for _ in range(iterations):
        if method == "parabola":
            c = []
            for k in (-1.0, 0.0, 1.0):
                warped = cv2.remap(right, cols - d - k, rows, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
                c.append(_zncc(left, warped, block))
            cm, c0, cp = c
            den = cm - 2 * c0 + cp
            with np.errstate(divide="ignore", invalid="ignore"):
                step = np.where(den < -1e-6, 0.5 * (cm - cp) / den, 0.0)
        else:
            warped = cv2.remap(right, cols - d, rows, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
            gx = cv2.Sobel(warped, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
            e = warped - _box_mean(warped, block)
            e -= left_c
            e *= gx
            num, den = _box_mean(e, block), _box_mean(gx * gx, block)
            with np.errstate(divide="ignore", invalid="ignore"):
                num /= den
            step = np.where(den > 1e-6, num, np.float32(0.0))
        # the step is the window's: it corrects the window-mean disparity (updating the
        # pixel's own value instead amplifies high-frequency errors from one iteration to
        # the next, as 1 - box filter exceeds 1 at some frequencies)
        with np.errstate(divide="ignore", invalid="ignore"):
            d_mean = _box_mean(d * valid, block)
            d_mean /= n_valid
        d = np.where(is_valid, np.nan_to_num(d_mean, copy=False), d)
        d += np.clip(np.nan_to_num(step, copy=False), -0.5, 0.5)
    d = np.where(np.abs(d - d0) <= 0.5, d, d0)
    return np.where(np.isfinite(disparity), d, np.nan).astype(np.float32)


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
    block_size: int = 5,
    mode: str = "3way",
    uniqueness_ratio: int = 10,
    speckle_window: int = 100,
    speckle_range_px: int = 2,
    lr_max_diff_px: float = 1.0,
    lr_check: str = "full",
    subpixel: str = "lk",
    refine_block_size: int = 9,
    margin_px: float = 2.0,
    percentiles=(0.5, 99.5),
    max_memory_bytes: int = 2 * 1024**3,
    interpolation: str = "cubic",
) -> DenseMatches:
    """Dense correspondences of two frames with known poses (rectify + SGBM + checks).

    Parameters
    ----------
    image1, image2 : (rows, cols) array
        Original frames (8/16-bit or float; NaN = no data).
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
        rejects nothing here (OpenCV 5.1, measured) and is not used.
    subpixel : {"lk", "parabola", "sgbm"}
        Refinement of SGBM's 1/16-px result, which is biased towards whole pixels ("pixel
        locking", up to 0.25 px): ``"lk"`` Lucas-Kanade steps on the bicubically warped
        right image, ``"parabola"`` the vertex of the ZNCC parabola at ``d - 1, d, d + 1``;
        ``"sgbm"`` keeps SGBM's value.
    refine_block_size : int
        Window (odd, px) of the refinement.
    margin_px : float
        Widening of the derived disparity range (px).
    percentiles : (float, float)
        Common 8-bit stretch of both rectified images.
    max_memory_bytes : int
        Refuse search volumes larger than this (:func:`sgbm_memory_bytes`).
    interpolation : {"linear", "cubic", "nearest"}
        Resampling used by the rectification.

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

    Convention: disparity ``d = col1_rect - col2_rect`` (pixels); poses R_object_from_camera
    with the camera looking along -Z, y up.
    """
    block = _odd_block(block_size)
    if mode not in SGBM_MODES:
        raise InputError(f"mode = {mode!r}: expected one of {', '.join(map(repr, SGBM_MODES))}")
    if subpixel not in SUBPIXEL:
        raise InputError(f"subpixel = {subpixel!r}: expected one of {', '.join(map(repr, SUBPIXEL))}")
    refine_block = _odd_block(refine_block_size)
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
    need = sgbm_memory_bytes(w, h, num)
    near, far = rp.depth_range_m
    if need > max_memory_bytes or num >= w:
        raise DataError(
            f"the disparity search range [{lo}, {lo + num}) px ({num} disparities, from depth_range_m "
            f"= ({near:g}, {far:g}) m) on a {w} x {h} px rectified pair would need "
            f"{need / 1024**2:.0f} MiB (limit {max_memory_bytes / 1024**2:.0f} MiB) and must be "
            f"narrower than the image ({w} px): narrow depth_range_m to the terrain actually "
            "expected, tile the images, or raise max_memory_bytes"
        )
    limits = stretch_limits([rp.image1, rp.image2], [rp.mask1, rp.mask2], percentiles=percentiles)
    if is_flat(*limits):
        raise DataError(
            f"the rectified images are flat (grey values {limits[0]:g}..{limits[1]:g} in the "
            "overlap): no texture to match; give textured images"
        )
    left = normalize_to_uint8(rp.image1, limits=limits)
    right = normalize_to_uint8(rp.image2, limits=limits)
    opts = dict(
        min_disparity=lo, num_disparities=num, block_size=block, mode=mode, uniqueness_ratio=uniqueness_ratio,
        speckle_window=speckle_window, speckle_range_px=speckle_range_px,
    )
    # SGBM leaves the first max(d) and last -min(d) columns unmatched (the search would leave
    # the image): pad both images so that every column is searched, then crop.
    def padded_sgbm(a, b, lo_=lo, num_=num):
        pad = max(abs(lo_), abs(lo_ + num_ - 1)) + 1
        a = cv2.copyMakeBorder(a, 0, 0, pad, pad, cv2.BORDER_CONSTANT, value=0)
        b = cv2.copyMakeBorder(b, 0, 0, pad, pad, cv2.BORDER_CONSTANT, value=0)
        return _sgbm(a, b, **{**opts, "min_disparity": lo_, "num_disparities": num_})[:, pad : pad + w]

    # SGBM's window (and its 3x3 Sobel pre-filter) must not reach past a footprint's edge
    erode = np.ones((block + 4, block + 4), np.uint8)
    m1 = cv2.erode(rp.mask1.astype(np.uint8), erode, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    m2 = cv2.erode(rp.mask2.astype(np.uint8), erode, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)

    disp_l = padded_sgbm(left, right)
    lr_tol = float(lr_max_diff_px)
    if lr_check == "full":
        lo_r, num_r = _check_range(disp_l, m1, lo, num, lr_tol)
        disp_r = np.fliplr(padded_sgbm(np.ascontiguousarray(np.fliplr(right)), np.ascontiguousarray(np.fliplr(left)),
                                       lo_r, num_r))
    elif lr_check == "half":
        disp_r = _half_right_map(left, right, lo, num, block, opts)
        lr_tol += 1.0  # the half-resolution map is quantised to 2 px steps
    else:
        disp_r = np.where(np.isfinite(disp_l), 0.0, np.nan)  # placeholder: every match passes

    # the left-right check and both footprints, in one compiled pass (see _lr_check)
    valid, d, n_rejected_lr = _lr_check(disp_l, disp_r, m1, m2, np.float32(lr_tol), lr_check != "none")
    if subpixel != "sgbm" and valid.any():
        scale = np.float32(255.0 / (limits[1] - limits[0]))
        fl = ((rp.image1 - np.float32(limits[0])) * scale).astype(np.float32)
        fr = ((rp.image2 - np.float32(limits[0])) * scale).astype(np.float32)
        refined = _refine(fl, fr, d, refine_block, subpixel)
        k = np.ones((refine_block, refine_block), np.uint8)
        inner = cv2.erode(rp.mask1.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
        _take_refined(d, refined, inner, valid)

    # pixels that could have a match: inside both footprints at the middle of the range
    mid = int(round(0.5 * (rp.disparity_bounds[0] + rp.disparity_bounds[1])))
    xm = np.arange(w) - mid
    overlap = m1 & (xm >= 0) & (xm < w)
    overlap &= m2[:, np.clip(xm, 0, w - 1)]
    n_overlap = int(overlap.sum())
    if not valid.any():
        raise DataError(
            f"dense matching found no valid disparity in {n_overlap} overlapping pixels: the images "
            "have no usable texture, or depth_range_m / the poses are wrong; check them, or lower "
            "uniqueness_ratio and raise lr_max_diff_px"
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
    return DenseMatches(
        colrow1=c1[inside],
        colrow2=c2[inside],
        rect_colrow1=rect1[inside],
        disparity=d,
        valid=valid,
        overlap=overlap,
        rectified=rp,
        fraction_valid=float((valid & overlap).sum() / n_overlap) if n_overlap else 0.0,
        n_rejected_lr=n_rejected_lr,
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
        )
    return intersect(dm.photo_xy(camera), [pose1, pose2], camera, model=model, sigma=sigma), dm
