"""Tie points between two frames: OpenCV SIFT, Lowe's ratio test, mutual check, epipolar filter.

The filter uses the epipolar geometry that the KNOWN poses imply (Sampson distance to the
fundamental matrix built from camera + pose1 + pose2, distortion removed first), or, when
poses are absent or poor, a robust estimate of the fundamental matrix
(``cv2.findFundamentalMat`` with ``cv2.USAC_MAGSAC``).

Convention: pixels ``(col, row)``, row down, origin at the centre of the top-left pixel
(OpenCV's keypoint convention with ``enable_precise_upscale``, and ours); the camera and
pose conventions are those of :mod:`monostereo.match.epipolar`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from monostereo.geometry.checks import check_camera, check_pose
from monostereo.errors import DataError, InputError, MonostereoError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, ray
from monostereo.match.epipolar import fundamental_from_poses, sampson_distance, undistort_pixels

__all__ = [
    "TiePoints",
    "Features",
    "match_tie_points",
    "match_features",
    "detect_features",
    "normalize_to_uint8",
    "stretch_limits",
    "stretch_limits_of_pieces",
    "is_flat",
    "check_image_size",
    "FILTERS",
    "MATCHERS",
    "DETECT_SIZE_PX",
]

#: Accepted values of ``filter``.
FILTERS = ("auto", "poses", "ransac", "none")

#: Accepted values of ``matcher``: exact nearest neighbours by float32 matrix products
#: (deterministic, the default), FLANN randomised k-d trees (approximate, NOT reproducible
#: from one call to the next: the trees are random), OpenCV's brute force (exact, slower).
MATCHERS = ("exact", "flann", "bf")

#: Default longest image side (px) SIFT detects on (larger frames are reduced first).
DETECT_SIZE_PX = 1024
NORMALIZE_CHUNK_PX = 1 << 22  # pixels per chunk of normalize_to_uint8 (32 MiB of float64)


# ----- image normalisation -----------------------------------------------------------------
def _gray(name: str, image) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] in (1, 3, 4):
        a = a[..., :3].astype(float).mean(axis=2) if a.shape[2] > 1 else a[..., 0]
    if a.ndim != 2 or min(a.shape) < 1:
        raise InputError(f"{name} has shape {np.asarray(image).shape}: expected a (rows, cols) image")
    if not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        raise InputError(f"{name} has dtype {a.dtype}: expected an integer or float image")
    return a


def _mask(name: str, mask, shape) -> np.ndarray | None:
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.shape != tuple(shape):
        raise InputError(f"{name} has shape {m.shape}: expected the image shape {tuple(shape)}")
    return m.astype(bool)


def stretch_limits(images: Sequence[np.ndarray], masks=None, *, percentiles=(0.5, 99.5)) -> tuple[float, float]:
    """Common grey-value limits ``(lo, hi)`` of the finite, unmasked pixels of ``images``.

    Parameters
    ----------
    images : sequence of (rows, cols) arrays
        8-bit, 16-bit or float images (any finite values; NaN/inf are ignored).
    masks : sequence of bool arrays or None, optional
        True where a pixel may be used.
    percentiles : (float, float)
        Lower and upper percentile (0-100) of the stretch.

    Returns
    -------
    (float, float)
        The grey values mapped to 0 and 255; equal when the images are flat.
    """
    lo_p, hi_p = percentiles
    if not (0 <= lo_p < hi_p <= 100):
        raise InputError(f"percentiles = {percentiles!r}: expected 0 <= low < high <= 100, e.g. (0.5, 99.5)")
    masks = [None] * len(images) if masks is None else masks
    values = [_usable_values(img, m) for img, m in zip(images, masks)]
    v = np.concatenate(values) if values else np.empty(0)
    if v.size == 0:
        return 0.0, 0.0
    lo, hi = np.percentile(v, [lo_p, hi_p], overwrite_input=True)
    return float(lo), float(hi)


def stretch_limits_of_pieces(pieces, *, percentiles=(0.5, 99.5)) -> tuple[float, float]:
    """:func:`stretch_limits` of ONE float32 image given in pieces, in memory of one piece.

    ``pieces()`` yields ``(image, mask)`` pieces (float32 arrays, bool masks or None) that
    together hold every pixel of the image once (e.g. its strips of rows, made on demand); it is
    called twice. The result is ``stretch_limits`` of the whole image with its mask exactly
    (``np.percentile``'s linear interpolation between the same order statistics, with its
    arithmetic, :func:`_percentile_from_order`): the order statistics are found in two passes,
    a histogram of the high 16 bits of the values' order-preserving integer keys, then one of
    the low 16 bits inside the bins that hold the ranks wanted (float32 has 2^32 keys, so two
    16-bit histograms single out one value).

    Parameters
    ----------
    pieces : callable
        No arguments; returns an iterable of ``(image, mask)``.
    percentiles : (float, float)
        Lower and upper percentile (0-100) of the stretch.

    Returns
    -------
    (float, float)
        The grey values mapped to 0 and 255; ``(0.0, 0.0)`` without a usable pixel.

    >>> a = np.arange(12, dtype=np.float32).reshape(3, 4)
    >>> stretch_limits_of_pieces(lambda: ((a[r:r + 1], None) for r in range(3))) == stretch_limits([a])
    True
    """
    lo_p, hi_p = percentiles
    if not (0 <= lo_p < hi_p <= 100):
        raise InputError(f"percentiles = {percentiles!r}: expected 0 <= low < high <= 100, e.g. (0.5, 99.5)")

    def keys():
        for img, m in pieces():
            a = np.asarray(img)
            if a.dtype != np.float32:
                raise InputError(f"a piece has dtype {a.dtype}: stretch_limits_of_pieces takes float32 images "
                                 "(use stretch_limits for others)")
            ok = np.isfinite(a) if m is None else (np.isfinite(a) & np.asarray(m, bool))
            yield _float32_keys(a[ok])

    hist = np.zeros(1 << 16, np.int64)
    for k in keys():
        hist += np.bincount(k >> 16, minlength=1 << 16)
    n = int(hist.sum())
    if n == 0:
        return 0.0, 0.0
    q = np.true_divide(np.asanyarray([lo_p, hi_p], float), 100)  # np.percentile's quantiles
    ranks = sorted({r for v in (n - 1) * q for r in _order_ranks(float(v), n)})
    cum = np.cumsum(hist)
    bins = {r: int(np.searchsorted(cum, r, side="right")) for r in ranks}
    low = {b: np.zeros(1 << 16, np.int64) for b in set(bins.values())}
    for k in keys():
        high = k >> 16
        for b, h in low.items():
            h += np.bincount(k[high == b] & 0xFFFF, minlength=1 << 16)
    value = {}
    for r, b in bins.items():
        within = r - (int(cum[b - 1]) if b else 0)
        lo16 = int(np.searchsorted(np.cumsum(low[b]), within, side="right"))
        value[r] = _float32_of_key((b << 16) | lo16)
    lo, hi = (_percentile_from_order(float(v), n, value) for v in (n - 1) * q)
    return float(lo), float(hi)


def _float32_keys(v: np.ndarray) -> np.ndarray:
    """Order-preserving uint32 keys of float32 values (negatives' bits flipped, positives'
    sign bit set): ``a < b`` exactly when ``key(a) < key(b)`` (and -0.0 just below 0.0)."""
    u = np.ascontiguousarray(v, np.float32).view(np.uint32)
    return np.where(u >> 31 == 1, ~u, u | np.uint32(0x80000000))


def _float32_of_key(key: int) -> float:
    """The float32 value (as a float) of a key of :func:`_float32_keys`."""
    u = key ^ 0x80000000 if key & 0x80000000 else ~key & 0xFFFFFFFF
    return float(np.array([u], np.uint32).view(np.float32)[0])


def _order_ranks(virtual: float, n: int) -> tuple[int, ...]:
    """The 0-based order statistics ``np.percentile`` (linear) reads at virtual index ``virtual``."""
    if virtual >= n - 1:
        return (n - 1,)
    if virtual < 0:
        return (0,)
    k = int(np.floor(virtual))
    return k, k + 1


def _percentile_from_order(virtual: float, n: int, value: dict) -> float:
    """``np.percentile``'s linear interpolation (its ``_lerp``, in float64) at virtual index
    ``virtual`` of ``n`` sorted values, from the order statistics ``value[rank]`` it reads."""
    ranks = _order_ranks(virtual, n)
    if len(ranks) == 1:
        return float(value[ranks[0]])
    a, b = np.float64(value[ranks[0]]), np.float64(value[ranks[1]])
    gamma = np.float64(virtual) - np.float64(ranks[0])
    diff = b - a
    return float(b - diff * (1 - gamma)) if gamma >= 0.5 else float(a + diff * gamma)


def _usable_values(image, mask) -> np.ndarray:
    """The finite, unmasked grey values of one image, as a new 1-D array.

    Integer images keep their dtype (1-2 B per pixel instead of 8: a 8192 px frame's stretch then
    costs 0.13 GB, not 0.5 GB); ``np.percentile`` interpolates integers in float64, so the limits
    are those of the float64 values exactly.
    """
    a = np.asarray(image)
    if np.issubdtype(a.dtype, np.integer) or a.dtype == bool:
        return (a.ravel() if mask is None else a[np.asarray(mask, bool)]).astype(np.int64 if a.dtype == bool else a.dtype, copy=True)
    ok = np.isfinite(a) if mask is None else (np.isfinite(a) & np.asarray(mask, bool))
    return a[ok].astype(float)


def is_flat(lo: float, hi: float, *, rtol: float = 1e-5) -> bool:
    """True when grey limits ``(lo, hi)`` span (almost) nothing: ``hi - lo <= rtol max(|lo|, |hi|)``.

    The relative tolerance absorbs interpolation round-off of a constant image (float32).

    >>> is_flat(90.0, 90.00002), is_flat(0.0, 1e-3)
    (True, False)
    """
    return not (hi - lo > rtol * max(abs(lo), abs(hi)))


def normalize_to_uint8(image, *, mask=None, percentiles=(0.5, 99.5), limits=None) -> np.ndarray:
    """An 8-bit copy of an 8/16-bit or float image by a robust percentile stretch.

    Parameters
    ----------
    image : (rows, cols) array
        Grey image of any numeric dtype; NaN/inf pixels become 0.
    mask : bool array, optional
        Pixels used to compute the percentiles (True = use).
    percentiles : (float, float)
        Lower and upper percentile mapped to 0 and 255 (clipped outside).
    limits : (float, float), optional
        Explicit grey values mapped to 0 and 255 (overrides ``percentiles``); use
        :func:`stretch_limits` to give two images of a pair the same stretch.

    Returns
    -------
    (rows, cols) uint8 ndarray
        A flat image (all values equal) gives all zeros.

    >>> normalize_to_uint8(np.array([[0.0, 0.5], [1.0, np.nan]]), percentiles=(0, 100)).tolist()
    [[0, 128], [255, 0]]
    """
    a = _gray("image", image)
    m = _mask("mask", mask, a.shape)
    lo, hi = limits if limits is not None else stretch_limits([a], None if m is None else [m], percentiles=percentiles)
    out = np.zeros(a.shape, dtype=np.uint8)
    if is_flat(lo, hi):
        return out
    rows = max(1, NORMALIZE_CHUNK_PX // max(1, a.shape[1]))  # bounded float64 temporaries on any frame size
    for r0 in range(0, a.shape[0], rows):
        chunk = a[r0:r0 + rows].astype(float)
        finite = np.isfinite(chunk)
        scaled = np.clip((chunk[finite] - lo) * (255.0 / (hi - lo)), 0, 255)
        out[r0:r0 + rows][finite] = np.round(scaled).astype(np.uint8)
    return out


# ----- features ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Features:
    """SIFT keypoints of one image.

    Attributes
    ----------
    colrow : (n, 2) ndarray
        Keypoint positions, pixels (col, row) in the ORIGINAL (distorted) image.
    descriptors : (n, 128) float32 ndarray
        SIFT descriptors.
    size : (n,) ndarray
        Keypoint diameter (pixels).
    shape : (int, int)
        ``(rows, cols)`` of the image.
    """

    colrow: np.ndarray
    descriptors: np.ndarray
    size: np.ndarray
    shape: tuple[int, int]

    def __len__(self) -> int:
        return len(self.colrow)


def detect_features(
    image,
    *,
    mask=None,
    max_features: int = 8000,
    contrast_threshold: float = 0.04,
    edge_threshold: float = 10.0,
    percentiles=(0.5, 99.5),
    detect_size_px: int | None = DETECT_SIZE_PX,
) -> Features:
    """SIFT keypoints and descriptors (OpenCV, precise upscale) of one image.

    Parameters
    ----------
    image : (rows, cols) array
        8-bit, 16-bit or float image; normalised with :func:`normalize_to_uint8`.
    mask : bool array, optional
        True where features may be detected.
    max_features : int
        Keep at most this many (strongest) features; 0 keeps all.
    contrast_threshold : float
        OpenCV SIFT ``contrastThreshold`` (0.04; lower finds more in faint texture).
    edge_threshold : float
        OpenCV SIFT ``edgeThreshold``.
    percentiles : (float, float)
        Stretch of the 8-bit normalisation.
    detect_size_px : int or None
        Images whose longer side exceeds this are first reduced by the smallest integer
        factor k that brings them within it (pixel-area averaging), and the keypoints are
        scaled back (``col = k col_small + (k - 1) / 2``, sizes times k). OpenCV's SIFT
        doubles the image internally, so a 2048 px frame costs about 4x a 1024 px one while
        the tie points (which only feed the pose refinement) gain nothing from it.
        None detects at full resolution.

    Returns
    -------
    Features

    Convention: pixel (col, row), row down, origin at the centre of the top-left pixel
    (``enable_precise_upscale=True`` removes OpenCV's quarter-pixel upscaling bias).
    """
    if not (isinstance(max_features, (int, np.integer)) and max_features >= 0):
        raise InputError(f"max_features = {max_features!r}: expected an integer >= 0 (0 = no limit)")
    if not contrast_threshold > 0:
        raise InputError(f"contrast_threshold = {contrast_threshold!r}: expected > 0 (OpenCV's default is 0.04)")
    if detect_size_px is not None and not (isinstance(detect_size_px, (int, np.integer)) and detect_size_px >= 16):
        raise InputError(f"detect_size_px = {detect_size_px!r}: expected an integer >= 16 (px) or None (full resolution)")
    gray = _gray("image", image)
    m = _mask("mask", mask, gray.shape)
    u8 = normalize_to_uint8(gray, mask=m, percentiles=percentiles)
    k = 1 if detect_size_px is None else max(1, -(-max(gray.shape) // int(detect_size_px)))
    if k > 1:
        small = (gray.shape[1] // k, gray.shape[0] // k)  # cv2 size = (width, height)
        u8 = cv2.resize(u8[: small[1] * k, : small[0] * k], small, interpolation=cv2.INTER_AREA)
        if m is not None:
            frac = cv2.resize(m[: small[1] * k, : small[0] * k].astype(np.float32), small, interpolation=cv2.INTER_AREA)
            m = frac > 0.999  # every original pixel of the small one usable
    sift = cv2.SIFT_create(
        nfeatures=int(max_features),
        contrastThreshold=float(contrast_threshold),
        edgeThreshold=float(edge_threshold),
        enable_precise_upscale=True,
    )
    kps, desc = sift.detectAndCompute(u8, None if m is None else m.astype(np.uint8) * 255)
    if not kps:
        return Features(np.empty((0, 2)), np.empty((0, 128), np.float32), np.empty(0), gray.shape)
    colrow = np.array([kp.pt for kp in kps], dtype=float) * k + 0.5 * (k - 1)
    size = np.array([kp.size for kp in kps], dtype=float) * k
    return Features(colrow, np.asarray(desc, np.float32), size, gray.shape)


def _matcher(kind: str):
    if kind == "flann":
        # 4 randomised k-d trees, 32 leaf checks: ~2-4x faster than brute force on 5000 SIFT
        # descriptors, and (measured on the default scene) as many ratio-test survivors
        return cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 32})
    return cv2.BFMatcher(cv2.NORM_L2)


def _match_exact(d1: np.ndarray, d2: np.ndarray, *, ratio: float, mutual: bool, chunk: int = 2048):
    """Exact nearest neighbours by squared distances ``|a|^2 + |b|^2 - 2 a.b`` (one float32
    matrix product per chunk of ``d1``): the two nearest in ``d2`` of every row of ``d1`` and
    the nearest in ``d1`` of every row of ``d2``, in one pass. Deterministic."""
    n1 = len(d1)
    sq1, sq2 = np.einsum("ij,ij->i", d1, d1), np.einsum("ij,ij->i", d2, d2)
    first = np.empty(n1, np.intp)
    a2, b2 = np.empty(n1), np.empty(n1)
    back, back_d = np.full(len(d2), -1, np.intp), np.full(len(d2), np.inf)
    for s0 in range(0, n1, chunk):
        D = np.dot(d1[s0 : s0 + chunk], d2.T)
        D *= -2.0
        D += sq2[None, :]
        D += sq1[s0 : s0 + chunk, None]
        carg = D.argmin(axis=0)  # nearest of each d2 row in this chunk (before D is changed)
        cmin = D[carg, np.arange(D.shape[1])]
        better = cmin < back_d
        back_d[better], back[better] = cmin[better], carg[better] + s0
        r = np.arange(len(D))
        j = D.argmin(axis=1)  # argmin twice: np.argpartition is ~10x slower on these rows
        rows = slice(s0, s0 + len(D))
        first[rows], a2[rows] = j, D[r, j]
        D[r, j] = np.inf
        b2[rows] = D.min(axis=1)
    a, b = np.sqrt(np.maximum(a2, 0.0)), np.sqrt(np.maximum(b2, 0.0))
    keep = a < ratio * b
    i1 = np.flatnonzero(keep)
    i2, dist = first[keep], a[keep]
    if mutual and len(i1):
        ok = back[i2] == i1
        i1, i2, dist = i1[ok], i2[ok], dist[ok]
    return i1.astype(int), i2.astype(int), dist


def _match_descriptors(d1: np.ndarray, d2: np.ndarray, *, ratio: float, mutual: bool, matcher: str = "exact"):
    """Indices (i1, i2) and L2 distances of matches passing Lowe's ratio (and mutual) test."""
    if len(d1) < 2 or len(d2) < 2:
        return np.empty(0, int), np.empty(0, int), np.empty(0)
    if matcher == "exact":
        return _match_exact(np.ascontiguousarray(d1, np.float32), np.ascontiguousarray(d2, np.float32), ratio=ratio,
                            mutual=mutual)
    mt = _matcher(matcher)
    d1, d2 = np.ascontiguousarray(d1, np.float32), np.ascontiguousarray(d2, np.float32)
    knn = [p for p in mt.knnMatch(d1, d2, k=2) if len(p) == 2]
    q = np.array([p[0].queryIdx for p in knn], int)
    t = np.array([p[0].trainIdx for p in knn], int)
    a = np.array([p[0].distance for p in knn], float)
    b = np.array([p[1].distance for p in knn], float)
    keep = a < ratio * b
    i1, i2, dist = q[keep], t[keep], a[keep]
    if mutual and len(i1):
        back = mt.match(d2, d1)
        best = np.full(len(d2), -1)
        best[np.array([m.queryIdx for m in back], int)] = np.array([m.trainIdx for m in back], int)
        keep = best[i2] == i1
        i1, i2, dist = i1[keep], i2[keep], dist[keep]
    return i1, i2, dist


# ----- tie points ----------------------------------------------------------------------------
@dataclass(frozen=True)
class TiePoints:
    """Matched points of two frames.

    Attributes
    ----------
    colrow1, colrow2 : (N, 2) ndarray
        Pixel (col, row) in the ORIGINAL (distorted) image 1 and image 2.
    distance : (N,) ndarray
        L2 distance of the SIFT descriptors (dimensionless, OpenCV scale 0..~700).
    epipolar_residual_px : (N,) ndarray
        Sampson distance (pixels, undistorted) to the fundamental matrix that was used;
        NaN when no epipolar geometry was available (``filter="none"`` without poses).
    method : str
        ``"poses"`` (F from the known poses), ``"ransac"`` (F from USAC_MAGSAC) or ``"none"``.
    fundamental : (3, 3) ndarray or None
        The F used (undistorted pixels, ``x2' F x1 = 0``).
    n_features : (int, int)
        SIFT features detected in image 1 and image 2.
    n_candidates : int
        Matches passing the ratio (and mutual) test, before the epipolar filter.
    inlier_fraction : float
        ``N / n_candidates``: the fraction kept by the epipolar filter.
    indices1, indices2 : (N,) int ndarray
        Indices of the matched features (into the detector's output).

    Convention: pixel (col, row), row down, origin at the centre of the top-left pixel.
    """

    colrow1: np.ndarray
    colrow2: np.ndarray
    distance: np.ndarray
    epipolar_residual_px: np.ndarray
    method: str = "none"
    fundamental: np.ndarray | None = None
    n_features: tuple[int, int] = (0, 0)
    n_candidates: int = 0
    inlier_fraction: float = float("nan")
    indices1: np.ndarray = field(default_factory=lambda: np.empty(0, int))
    indices2: np.ndarray = field(default_factory=lambda: np.empty(0, int))

    def __len__(self) -> int:
        return len(self.colrow1)

    def photo_xy(self, camera: Camera) -> np.ndarray:
        """Photo coordinates (m) of both images, shape (2, N, 2): the ``xy`` of ``intersect``.

        Convention: photo x right, y up (m), principal point included, distortion kept
        (``intersect`` removes it through the camera model).
        """
        return np.stack([camera.photo_from_pixel(self.colrow1), camera.photo_from_pixel(self.colrow2)])


def check_image_size(camera: Camera, image: np.ndarray, name: str = "image") -> None:
    """InputError unless ``image`` is ``(rows, cols) = camera.image_size[::-1]``."""
    w, h = camera.image_size
    if image.shape[:2] != (h, w):
        raise InputError(
            f"{name} has shape {image.shape[:2]} (rows, cols) but the camera's image_size is "
            f"{camera.image_size} (width, height): give frames of this camera, or fix image_size"
        )


def _check_choice(name, value, choices):
    if value not in choices:
        raise InputError(f"{name} = {value!r}: expected one of {', '.join(map(repr, choices))}")


def _check_camera_poses(camera, pose1, pose2):
    check_camera(camera).camera_matrix_px()  # InputError if pixel_pitch / image_size are missing
    for name, p in (("pose1", pose1), ("pose2", pose2)):
        if p is not None:
            check_pose(p, name)


def _find_fundamental(und1, und2, threshold_px, confidence, max_iterations):
    """cv2.findFundamentalMat with USAC_MAGSAC, falling back to plain RANSAC.

    OpenCV 5.1's MAGSAC sometimes fails an internal assertion (``!model.empty()``) on
    near-degenerate (nearly planar, small-base) match sets; plain RANSAC then still
    answers. Returns ``(F, inliers)``, both None when neither finds a model.
    """
    args = (und1.astype(np.float64), und2.astype(np.float64))
    for method in (cv2.USAC_MAGSAC, cv2.FM_RANSAC):
        try:
            F, inl = cv2.findFundamentalMat(*args, method, float(threshold_px), float(confidence), int(max_iterations))
        except cv2.error:
            continue
        if F is not None and F.shape == (3, 3) and inl is not None:
            return F, inl
    return None, None


def _epipolar_filter(
    colrow1, colrow2, *, camera, pose1, pose2, filter, max_epipolar_px, ransac_confidence, ransac_max_iterations
):
    """Apply the epipolar filter. Returns (keep mask, residual px, F or None, method)."""
    n = len(colrow1)
    method = filter
    if method == "auto":
        method = "poses" if (pose1 is not None and pose2 is not None) else "ransac"
    if method == "poses" and (pose1 is None or pose2 is None):
        raise InputError(
            "filter='poses' needs pose1 and pose2: give both known poses, or use filter='ransac' "
            "to estimate the epipolar geometry from the matches"
        )
    und1, und2 = undistort_pixels(camera, colrow1), undistort_pixels(camera, colrow2)
    if method == "poses":
        F = fundamental_from_poses(camera, pose1, pose2)
        res = sampson_distance(F, und1, und2)
        return res <= max_epipolar_px, res, F, method
    if method == "ransac":
        if n < 8:
            raise DataError(
                f"only {n} candidate matches: RANSAC on the fundamental matrix needs >= 8; give "
                "images with more texture or overlap, a lower contrast_threshold, or known poses "
                "(filter='poses')"
            )
        F, inl = _find_fundamental(und1, und2, max_epipolar_px, ransac_confidence, ransac_max_iterations)
        if F is None or F.shape != (3, 3) or inl is None:
            raise DataError(
                f"USAC_MAGSAC and RANSAC found no fundamental matrix from {n} candidate matches: the matches "
                "may be mostly wrong or the scene planar with no base; give known poses "
                "(filter='poses') or images with more overlap"
            )
        F = F / np.linalg.norm(F)
        res = sampson_distance(F, und1, und2)
        return inl.ravel().astype(bool) & (res <= max_epipolar_px), res, F, method
    # "none"
    if pose1 is not None and pose2 is not None:
        F = fundamental_from_poses(camera, pose1, pose2)
        return np.ones(n, bool), sampson_distance(F, und1, und2), F, method
    return np.ones(n, bool), np.full(n, np.nan), None, method


def _depth_gate(colrow1, colrow2, *, camera, pose1, pose2, depth_range_m) -> np.ndarray:
    """True where the two rays meet (closest approach) in front of both cameras at a depth
    (m, along camera 1's axis) inside ``depth_range_m``: rejects matches that slide along
    their epipolar line (repeated texture) beyond the terrain's possible depths."""
    dr = np.asarray(depth_range_m, float)
    if dr.shape != (2,) or not np.all(np.isfinite(dr)) or not 0 < dr[0] < dr[1]:
        raise InputError(f"depth_range_m = {depth_range_m!r}: expected (near, far) in metres with 0 < near < far")
    if len(colrow1) == 0:
        return np.zeros(0, bool)
    s1, d1 = ray(camera.photo_from_pixel(colrow1), pose1, camera)
    s2, d2 = ray(camera.photo_from_pixel(colrow2), pose2, camera)
    w0 = s1 - s2
    b = np.sum(d1 * d2, axis=1)
    d, e = d1 @ w0, d2 @ w0
    den = 1.0 - b * b  # unit directions
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (b * e - d) / den
        t2 = (e - b * d) / den
    depth1 = t1 * (d1 @ pose1.optical_axis)
    return (den > 1e-12) & (t1 > 0) & (t2 > 0) & (depth1 >= dr[0]) & (depth1 <= dr[1])


def _too_few_features_message(which, n, need, contrast_threshold):
    return (
        f"image {which} has {n} SIFT features (need >= {need}): it has too little texture or "
        f"contrast; give images with more texture, lower contrast_threshold (now "
        f"{contrast_threshold}), use larger images, or widen the mask"
    )


def match_features(
    f1: Features,
    f2: Features,
    *,
    camera: Camera,
    pose1: Pose | None = None,
    pose2: Pose | None = None,
    filter: str = "auto",
    ratio: float = 0.8,
    mutual: bool = True,
    max_epipolar_px: float = 2.0,
    depth_range_m: tuple[float, float] | None = None,
    min_matches: int = 8,
    ransac_confidence: float = 0.999,
    ransac_max_iterations: int = 10000,
    matcher: str = "exact",
) -> TiePoints:
    """Match two sets of :class:`Features` (see :func:`match_tie_points` for the options)."""
    _check_choice("filter", filter, FILTERS)
    _check_choice("matcher", matcher, MATCHERS)
    if not 0 < ratio <= 1:
        raise InputError(f"ratio = {ratio!r}: Lowe's ratio must be in (0, 1], typically 0.7-0.8")
    if not max_epipolar_px > 0:
        raise InputError(f"max_epipolar_px = {max_epipolar_px!r}: expected a positive distance in pixels, e.g. 2.0")
    i1, i2, dist = _match_descriptors(f1.descriptors, f2.descriptors, ratio=ratio, mutual=mutual, matcher=matcher)
    n_cand = len(i1)
    if n_cand < min_matches:
        raise DataError(
            f"only {n_cand} matches pass the ratio test (ratio={ratio}) between {len(f1)} and "
            f"{len(f2)} features (need >= {min_matches}): the frames may not overlap or have too "
            "little texture; give overlapping images with more texture, a lower "
            "contrast_threshold, or a higher ratio (e.g. 0.85)"
        )
    c1, c2 = f1.colrow[i1], f2.colrow[i2]
    keep, res, F, method = _epipolar_filter(
        c1,
        c2,
        camera=camera,
        pose1=pose1,
        pose2=pose2,
        filter=filter,
        max_epipolar_px=max_epipolar_px,
        ransac_confidence=ransac_confidence,
        ransac_max_iterations=ransac_max_iterations,
    )
    gate = ""
    if depth_range_m is not None:
        if pose1 is None or pose2 is None:
            raise InputError("depth_range_m needs pose1 and pose2: the depth of a match comes from the known poses")
        keep &= _depth_gate(c1, c2, camera=camera, pose1=pose1, pose2=pose2, depth_range_m=depth_range_m)
        gate = f" and at depths {depth_range_m[0]:g}..{depth_range_m[1]:g} m"
    n_keep = int(keep.sum())
    if n_keep < min_matches:
        raise DataError(
            f"only {n_keep} of {n_cand} matches are within {max_epipolar_px} px of the epipolar "
            f"lines ({method}){gate} (need >= {min_matches}): the poses may be poor or the matches "
            "wrong; check the poses, the camera and depth_range_m, raise max_epipolar_px, or use "
            "filter='ransac'"
        )
    return TiePoints(
        colrow1=c1[keep],
        colrow2=c2[keep],
        distance=dist[keep],
        epipolar_residual_px=res[keep],
        method=method,
        fundamental=F,
        n_features=(len(f1), len(f2)),
        n_candidates=n_cand,
        inlier_fraction=n_keep / n_cand,
        indices1=i1[keep],
        indices2=i2[keep],
    )


def match_tie_points(
    image1,
    image2,
    *,
    camera: Camera,
    pose1: Pose | None = None,
    pose2: Pose | None = None,
    mask1=None,
    mask2=None,
    filter: str = "auto",
    ratio: float = 0.8,
    mutual: bool = True,
    max_epipolar_px: float = 2.0,
    depth_range_m: tuple[float, float] | None = None,
    max_features: int = 8000,
    contrast_threshold: float = 0.04,
    min_features: int = 8,
    min_matches: int = 8,
    percentiles=(0.5, 99.5),
    ransac_confidence: float = 0.999,
    ransac_max_iterations: int = 10000,
    matcher: str = "exact",
    detect_size_px: int | None = DETECT_SIZE_PX,
) -> TiePoints:
    """SIFT tie points of two frames, filtered by the epipolar geometry.

    Parameters
    ----------
    image1, image2 : (rows, cols) array
        8-bit, 16-bit or float grey images (normalised to 8 bits by a percentile stretch).
    camera : Camera
        The camera of both frames (needs ``pixel_pitch`` and ``image_size``); its
        distortion is removed before the epipolar test.
    pose1, pose2 : Pose, optional
        Known exterior orientations. With both, ``filter="auto"`` uses the fundamental
        matrix they imply; otherwise USAC_MAGSAC estimates one.
    mask1, mask2 : bool array, optional
        True where features may be detected.
    filter : {"auto", "poses", "ransac", "none"}
        Epipolar filter; ``"ransac"`` when the poses are absent or poor.
    ratio : float
        Lowe's ratio (best / second-best descriptor distance must be below it).
    mutual : bool
        Keep only matches that are also the best match from image 2 to image 1.
    max_epipolar_px : float
        Largest Sampson distance (pixels) kept; also the MAGSAC threshold.
    depth_range_m : (float, float), optional
        With the poses: also reject matches whose rays meet outside ``(near, far)`` (m, in
        front of camera 1 along its axis) or behind a camera: the epipolar test cannot see a
        wrong match that slides along its epipolar line (repeated craters), this can.
    max_features : int
        SIFT features kept per image (strongest first; 0 = all).
    contrast_threshold : float
        OpenCV SIFT contrast threshold (lower = more features in faint texture).
    min_features, min_matches : int
        Below these counts a :class:`~monostereo.errors.DataError` is raised.
    percentiles : (float, float)
        8-bit stretch.
    ransac_confidence, ransac_max_iterations
        USAC_MAGSAC options.
    matcher : {"exact", "flann", "bf"}
        Nearest-neighbour search of the descriptors: ``"exact"`` squared distances by float32
        matrix products (deterministic; ~0.1 s for 5000 x 5000 features), FLANN k-d trees
        (approximate, random trees: results vary between calls) or OpenCV's brute force.
    detect_size_px : int or None
        Longest side (px) SIFT detects on: larger frames are reduced by an integer factor
        first (see :func:`detect_features`); None = full resolution.

    Returns
    -------
    TiePoints
        ``inlier_fraction`` reports the share of candidates the filter kept.

    Raises
    ------
    DataError
        Too few features or matches (the message gives the counts and the fixes).

    Convention: pixel (col, row), row down; poses R_object_from_camera with the camera
    looking along -Z, y up (converted to OpenCV's y-down/+Z frame internally).
    """
    _check_camera_poses(camera, pose1, pose2)
    _check_choice("filter", filter, FILTERS)
    a1, a2 = _gray("image1", image1), _gray("image2", image2)
    check_image_size(camera, a1, "image1")
    check_image_size(camera, a2, "image2")
    _check_choice("matcher", matcher, MATCHERS)
    opts = dict(max_features=max_features, contrast_threshold=contrast_threshold, percentiles=percentiles,
                detect_size_px=detect_size_px)
    f1 = detect_features(a1, mask=mask1, **opts)
    f2 = detect_features(a2, mask=mask2, **opts)
    for which, f in ((1, f1), (2, f2)):
        if len(f) < min_features:
            raise DataError(_too_few_features_message(which, len(f), min_features, contrast_threshold))
    return match_features(
        f1,
        f2,
        camera=camera,
        pose1=pose1,
        pose2=pose2,
        filter=filter,
        ratio=ratio,
        mutual=mutual,
        max_epipolar_px=max_epipolar_px,
        depth_range_m=depth_range_m,
        min_matches=min_matches,
        ransac_confidence=ransac_confidence,
        ransac_max_iterations=ransac_max_iterations,
        matcher=matcher,
    )


# ----------------------------------------------------------------------------------------
# why a pair gives no tie points (the reconstruction's stage 3 names the cause and a fix)
# ----------------------------------------------------------------------------------------
def _ray_depths(colrow1, colrow2, *, camera, pose1, pose2) -> tuple[np.ndarray, np.ndarray]:
    """Depth (m, along camera 1's axis) of the closest approach of each pair of rays, and
    True where it lies in front of both cameras."""
    s1, d1 = ray(camera.photo_from_pixel(colrow1), pose1, camera)
    s2, d2 = ray(camera.photo_from_pixel(colrow2), pose2, camera)
    w0 = s1 - s2
    b = np.sum(d1 * d2, axis=1)
    d, e = d1 @ w0, d2 @ w0
    den = 1.0 - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (b * e - d) / den
        t2 = (e - b * d) / den
    return t1 * (d1 @ pose1.optical_axis), (den > 1e-12) & (t1 > 0) & (t2 > 0)


def diagnose_pair(image1, image2, *, camera: Camera, pose1: Pose, pose2: Pose, depth_range_m=None,
                  range_key: str = "options.height_range_m", names=("1", "2"), max_features: int = 8000,
                  min_matches: int = 8) -> str | None:
    """Why two frames with known poses give (almost) no tie points, as one sentence naming
    the cause and a fix a user of a reconstruction job can apply; None when no cause is found.

    Checked in order: a frame without texture; identical frames; different bit depths; NaN
    blocks; too few features; frames that do not overlap (few matches by descriptor alone);
    swapped frames (the matches fit the poses only with the frames exchanged); matches that
    agree with each other (RANSAC) but not with the poses; matches that fit the poses but lie
    outside the depth search range.

    The fixes name job keys (``frames[].image``, ``options.height_range_m``,
    ``options.depth_range_m``, ``options.max_features``, ``trajectory``, ``attitude``,
    ``camera``), not the matcher's library parameters.
    """
    a1, a2 = np.asarray(image1), np.asarray(image2)
    n1, n2 = names
    for n, a in ((n1, a1), (n2, a2)):
        finite = a[np.isfinite(a)] if np.issubdtype(a.dtype, np.floating) else a
        if finite.size == 0 or float(np.ptp(finite)) == 0:
            return (f"frame {n} has 0 SIFT features (it is uniform): too little texture; check the file in "
                    "frames[].image")
    if a1.shape == a2.shape and a1.dtype == a2.dtype and np.array_equal(a1, a2, equal_nan=True):
        return (f"frames {n1} and {n2} are the same image: give the two different frames of the pair in "
                "frames[].image")
    if a1.dtype != a2.dtype:
        return (f"frames {n1} and {n2} have different pixel types ({a1.dtype}, {a2.dtype}): give both frames at "
                "the same bit depth, as the camera wrote them")
    for n, a in ((n1, a1), (n2, a2)):
        if np.issubdtype(a.dtype, np.floating):
            bad = float(np.mean(~np.isfinite(a)))
            if bad > 0.005:
                return (f"frame {n} has {100 * bad:.1f} % NaN/inf pixels (a block without data): give a complete "
                        "frame, or fill the block")
    try:
        f1 = detect_features(a1, max_features=max_features)
        f2 = detect_features(a2, max_features=max_features)
    except MonostereoError:
        return None
    for n, f in ((n1, f1), (n2, f2)):
        if len(f) < min_matches:
            return (f"frame {n} has only {len(f)} SIFT features: too little texture or contrast; give a sharper "
                    "or better exposed frame, or raise options.max_features (now "
                    f"{max_features}; 0 = no limit)")
    i1, i2, _ = _match_descriptors(f1.descriptors, f2.descriptors, ratio=0.8, mutual=True)
    c1, c2 = f1.colrow[i1], f2.colrow[i2]
    n_cand = len(c1)
    if n_cand < min_matches:
        return (f"only {n_cand} of {len(f1)} and {len(f2)} features pass the ratio test (match by their descriptors): "
                f"frames {n1} and {n2} do not overlap or show different scenes; check frames[].image (and that the "
                "trajectory's times belong to these frames)")
    und1, und2 = undistort_pixels(camera, c1), undistort_pixels(camera, c2)
    F = fundamental_from_poses(camera, pose1, pose2)
    on_line = sampson_distance(F, und1, und2) <= 2.0
    depth, front = _ray_depths(c1, c2, camera=camera, pose1=pose1, pose2=pose2)
    sw_line = sampson_distance(F, und2, und1) <= 2.0
    sw_depth, sw_front = _ray_depths(c2, c1, camera=camera, pose1=pose1, pose2=pose2)
    good = int(np.sum(on_line & front))
    good_swapped = int(np.sum(sw_line & sw_front))
    if good_swapped >= max(min_matches, 3 * good):
        return (f"the frames look swapped: {good_swapped} matches fit the poses with frames {n1} and {n2} exchanged, "
                f"{good} as given; exchange the two frames[].image (or S1 and S2 with their times)")
    Fr, inl = _find_fundamental(und1, und2, 2.0, 0.999, 10000)
    n_ransac = 0 if inl is None else int(inl.sum())
    if good < min_matches:
        if n_ransac >= max(min_matches, 0.3 * n_cand):
            return (f"{n_ransac} of {n_cand} matches agree with each other (RANSAC) but only {good} with the poses: "
                    "the poses are wrong; check trajectory (S1, D, S2 and their times), attitude and camera "
                    "(focal_length_mm, pixel_pitch_um)")
        return (f"only {n_ransac} of {n_cand} candidate matches agree with each other: the frames hardly overlap "
                f"or show different scenes; check frames[].image")
    if depth_range_m is not None:
        lo, hi = float(depth_range_m[0]), float(depth_range_m[1])
        d = depth[on_line & front]
        inside = int(np.sum((d >= lo) & (d <= hi)))
        if inside < min_matches:
            q = np.percentile(d, [5, 95])
            return (f"{good} matches fit the poses at depths {q[0]:.6g}..{q[1]:.6g} m (5-95 %) but only {inside} "
                    f"inside the search range {lo:.6g}..{hi:.6g} m from {range_key}: widen {range_key} (or remove "
                    "it: the range then comes from the tie points)")
    return None
