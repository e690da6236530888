"""Tiles of a rectified pair: dense matching of frames of any size in bounded memory.

A rectified pair is cut into tiles; each tile is matched on its own, as an independent work
item, on a window of both images that holds the tile's core, a margin for the matcher's
aggregation and window, and the whole disparity search range; only the core of each tile's
disparity map is kept, and the cores tile the image exactly (no overlap, no gap).

Convention: rectified images, rows aligned; disparity ``d = col_left - col_right`` (px,
OpenCV's sign); tiles in (row, col) of the left image, row down, origin at the top-left
pixel. A disparity search range ``[d_min, d_max]`` means the right image is read from
``d_max`` columns left of the core to ``-d_min`` columns right of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from monostereo.errors import InputError
from monostereo.match.tiepoints import stretch_limits

__all__ = ["Tile", "plan_tiles", "tile_size_for_memory", "crop_pair", "rectify_tile", "stitch", "TileSearch",
           "TileMatches", "match_tile", "merge_tile_matches", "merge_tile_counts", "dense_bytes_per_pixel",
           "RECTIFIED_WINDOW_BYTES_PER_PIXEL", "RECTIFY_STRIP_PX", "warm_up"]


@dataclass(frozen=True)
class Tile:
    """One tile: its core (kept) and its read window (matched), both as (start, stop) pixels.

    Attributes
    ----------
    index : int
        Position in the plan (row-major).
    core_rows, core_cols : (int, int)
        The part of the left image whose disparities this tile gives.
    read_rows, read_cols : (int, int)
        The window of both images the matcher sees (core + margins, clipped to the image).
    """

    index: int
    core_rows: tuple[int, int]
    core_cols: tuple[int, int]
    read_rows: tuple[int, int]
    read_cols: tuple[int, int]

    @property
    def read_shape(self) -> tuple[int, int]:
        return self.read_rows[1] - self.read_rows[0], self.read_cols[1] - self.read_cols[0]

    @property
    def core_in_read(self) -> tuple[slice, slice]:
        """The core as slices of the read window."""
        r0, c0 = self.read_rows[0], self.read_cols[0]
        return (slice(self.core_rows[0] - r0, self.core_rows[1] - r0),
                slice(self.core_cols[0] - c0, self.core_cols[1] - c0))


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"{name} = {value!r}: give a positive whole number of pixels")
    return int(value)


def tile_size_for_memory(memory_bytes: float, *, bytes_per_pixel: float, margin_px: int,
                         disparity_span_px: int) -> int:
    """The largest square tile core (px) whose read window fits ``memory_bytes``.

    ``bytes_per_pixel`` is the matcher's working memory per pixel of its window (both images,
    costs, disparities); the window of a core of side ``s`` is
    ``(s + 2 m) x (s + 2 m + span)`` pixels.
    """
    if not (math.isfinite(memory_bytes) and memory_bytes > 0):
        raise InputError(f"memory_bytes = {memory_bytes!r}: give a positive budget in bytes")
    if not (math.isfinite(bytes_per_pixel) and bytes_per_pixel > 0):
        raise InputError(f"bytes_per_pixel = {bytes_per_pixel!r}: give the matcher's bytes per pixel (> 0)")
    pixels = memory_bytes / bytes_per_pixel
    m, span = int(margin_px), int(disparity_span_px)
    # (s + 2m) (s + 2m + span) = pixels  ->  s = (-(4m + span) + sqrt(span^2 + 4 pixels)) / 2
    s = (-(4 * m + span) + math.sqrt(span * span + 4 * pixels)) / 2
    return max(int(s), 0)


def plan_tiles(shape, *, tile_px: int, margin_px: int, disparity_range: tuple[int, int]) -> list[Tile]:
    """Cut an image of ``shape`` (rows, cols) into tiles with cores of at most ``tile_px``.

    Parameters
    ----------
    shape : (int, int)
        Rows and columns of the rectified left image.
    tile_px : int, keyword-only
        Side of a tile's core (px); the last row/column of tiles takes the rest.
    margin_px : int, keyword-only
        Context on every side of the core (px): at least the matcher's half window, and
        more for a path-aggregating matcher (SGM's paths carry costs across the image;
        64 px or more keeps the core's disparities those of the whole image to a small
        tolerance).
    disparity_range : (int, int), keyword-only
        ``(d_min, d_max)`` of the search (px): the read window also reaches ``d_max``
        columns to the left of the core and ``-d_min`` to its right.

    Returns
    -------
    list of Tile
        Row-major; the cores partition the image.
    """
    if len(shape) != 2:
        raise InputError(f"shape = {shape!r}: give (rows, cols) of the rectified image")
    h, w = (_positive_int("shape[0]", shape[0]), _positive_int("shape[1]", shape[1]))
    tile = _positive_int("tile_px", tile_px)
    if isinstance(margin_px, bool) or not isinstance(margin_px, (int, np.integer)) or margin_px < 0:
        raise InputError(f"margin_px = {margin_px!r}: give 0 or more pixels")
    d_min, d_max = (int(v) for v in disparity_range)
    if d_min > d_max:
        raise InputError(f"disparity_range = {disparity_range!r}: d_min must not exceed d_max")
    left, right = int(margin_px) + max(d_max, 0), int(margin_px) + max(-d_min, 0)
    tiles = []
    for r0 in range(0, h, tile):
        r1 = min(r0 + tile, h)
        for c0 in range(0, w, tile):
            c1 = min(c0 + tile, w)
            tiles.append(Tile(len(tiles), (r0, r1), (c0, c1),
                              (max(r0 - margin_px, 0), min(r1 + margin_px, h)),
                              (max(c0 - left, 0), min(c1 + right, w))))
    return tiles


def crop_pair(left: np.ndarray, right: np.ndarray, tile: Tile) -> tuple[np.ndarray, np.ndarray]:
    """The read window of both rectified images (copies: a work item owns its inputs)."""
    rows, cols = slice(*tile.read_rows), slice(*tile.read_cols)
    return np.array(left[rows, cols]), np.array(right[rows, cols])


#: Pixels per strip of rows when a whole rectified image is read in pieces
#: (:meth:`TileSearch.of_frames`): ~30 B each while a strip is made (its maps, the cut of the
#: frame, the remapped image and mask), 60 MB.
RECTIFY_STRIP_PX = 1 << 21

#: Bytes per pixel of a tile's read window that its rectified windows take while it is matched
#: (two float32 images and two bool masks, :func:`rectify_tile`), on top of the matcher's
#: :func:`dense_bytes_per_pixel`; making them takes ~30 B per pixel of one frame's window at a
#: time (the maps, the cut of the frame, the remapped image), freed before the matcher runs.
RECTIFIED_WINDOW_BYTES_PER_PIXEL = 10.0


def rectify_tile(geometry, image1, image2, tile: Tile, *, mask1=None, mask2=None):
    """The read window of both rectified images of a tile, made from the ORIGINAL frames
    (:func:`~monostereo.match.rectify.rectified_window` of each: the maps of the window and the
    part of the frame it reads): :func:`crop_pair` of the whole rectified pair and of its masks,
    bit for bit, without it. ``geometry``: the pair's
    :func:`~monostereo.match.rectify.rectified_geometry`.

    Returns
    -------
    left, right : float32 ndarray
        The tile's read window of rectified image 1 and 2.
    mask_left, mask_right : bool ndarray
        Their footprints.

    Convention: rectified pixels (col, row), row down; ``tile``'s windows in them.
    """
    from monostereo.match.rectify import rectified_window

    a, ma = rectified_window(geometry, image1, which=1, rows=tile.read_rows, cols=tile.read_cols, mask=mask1)
    b, mb = rectified_window(geometry, image2, which=2, rows=tile.read_rows, cols=tile.read_cols, mask=mask2)
    return a, b, ma, mb


def stitch(shape, tiles: list[Tile], cores: list[np.ndarray], *, fill=np.nan, dtype=np.float32) -> np.ndarray:
    """Assemble the tiles' core results (each the core's shape, or its read window's) into one map."""
    out = np.full(tuple(shape), fill, dtype=dtype)
    for tile, part in zip(tiles, cores, strict=True):
        part = np.asarray(part)
        core = (tile.core_rows[1] - tile.core_rows[0], tile.core_cols[1] - tile.core_cols[0])
        if part.shape == tile.read_shape:
            part = part[tile.core_in_read]
        if part.shape != core:
            raise InputError(f"tile {tile.index}: result of shape {part.shape}, expected its core {core} "
                             f"or its read window {tile.read_shape}")
        out[slice(*tile.core_rows), slice(*tile.core_cols)] = part
    return out


# ----------------------------------------------------------------------------------------
# dense matching of one tile of a rectified pair (a work item of the pipeline's dense stage)
# ----------------------------------------------------------------------------------------
def dense_bytes_per_pixel(matcher: str, num_disparities: int) -> float:
    """Working memory (bytes) of :func:`monostereo.match.dense.match_rectified_pair` per pixel
    of its window: measured for SGBM (peak RSS growth, 1024 and 2048 px windows, 64
    disparities: 158 and 121 B/px; rounded up to 200), MGM adds its two float32 cost volumes
    (8 B per pixel and disparity)."""
    return 200.0 + (8.0 * num_disparities if matcher == "mgm" else 0.0)


@dataclass(frozen=True)
class TileSearch:
    """What every tile of one rectified pair shares (small and picklable: a work item's context).

    Attributes
    ----------
    shape : (int, int)
        Rows and columns of the whole rectified pair.
    min_disparity, num_disparities : int
        The search range of the whole pair (``d = col_left - col_right``, px).
    mid_disparity : int
        The middle of the geometric disparity bounds: a pixel can have a match when it is in
        both footprints at this disparity (the denominator of ``fraction_valid``).
    limits : ((float, float), (float, float))
        The 8-bit stretch of the left and the right image, from the WHOLE pair.
    back1, back2 : (M (3, 3), par (13,)) arrays
        Rectified -> original pixel parameters of frame 1 and 2
        (``RectifiedPair._kernel_parameters``).
    original_size : (int, int)
        ``(width, height)`` of the original frames (px).
    step_px : int
        Keep the matches whose rectified column and row are multiples of it.
    options : dict
        Keywords of ``match_rectified_pair`` (matcher, block_size, lr_check, ...).
    """

    shape: tuple
    min_disparity: int
    num_disparities: int
    mid_disparity: int
    limits: tuple
    back1: tuple
    back2: tuple
    original_size: tuple
    step_px: int = 1
    options: dict | None = None

    @classmethod
    def of_pair(cls, rp, *, step_px: int = 1, options: dict | None = None) -> "TileSearch":
        """The search of a whole :class:`~monostereo.match.rectify.RectifiedPair` ``rp``: its
        range, the middle of its geometric bounds, the 8-bit stretch of each whole image
        (:func:`monostereo.match.tiepoints.stretch_limits`) and its back-mapping parameters."""
        lims = tuple(stretch_limits([img], [m & np.isfinite(img)]) for img, m in ((rp.image1, rp.mask1),
                                                                                   (rp.image2, rp.mask2)))
        return cls._of(rp, lims, step_px, options)

    @classmethod
    def of_frames(cls, geometry, image1, image2, *, mask1=None, mask2=None, step_px: int = 1,
                  options: dict | None = None, strip_px: int = RECTIFY_STRIP_PX) -> "TileSearch":
        """:meth:`of_pair` of the pair that ``geometry``
        (:func:`~monostereo.match.rectify.rectified_geometry`) makes of the ORIGINAL frames
        ``image1``, ``image2`` (and their ``mask1``, ``mask2``), without the rectified pair:
        the 8-bit stretch of each rectified image by
        :func:`~monostereo.match.tiepoints.stretch_limits_of_pieces` over its strips of rows
        (:func:`~monostereo.match.rectify.rectified_window`, about ``strip_px`` pixels each,
        made twice), so the same limits as :meth:`of_pair` exactly, in the memory of one strip."""
        from monostereo.match.rectify import rectified_window
        from monostereo.match.tiepoints import stretch_limits_of_pieces

        H, W = geometry.shape
        rows = max(1, int(strip_px) // max(W, 1))

        def strips(which, image, mask):
            return lambda: (rectified_window(geometry, image, which=which, rows=(r, min(r + rows, H)), mask=mask)
                            for r in range(0, H, rows))

        lims = tuple(stretch_limits_of_pieces(strips(k, img, m))
                     for k, img, m in ((1, image1, mask1), (2, image2, mask2)))
        return cls._of(geometry, lims, step_px, options)

    @classmethod
    def _of(cls, rp, lims, step_px, options) -> "TileSearch":
        mid = int(round(0.5 * (rp.disparity_bounds[0] + rp.disparity_bounds[1])))
        return cls(tuple(rp.shape), int(rp.min_disparity), int(rp.num_disparities), mid, lims,
                   rp._kernel_parameters(1), rp._kernel_parameters(2), tuple(int(v) for v in rp.camera.image_size),
                   int(step_px), options)


@dataclass
class TileMatches:
    """The matches of one tile's core, in the ORIGINAL frames' pixels (row-major in the core).

    ``n_valid`` / ``n_overlap``: valid matches inside the overlap / overlap pixels of the core
    (before the step); ``n_at_edge``: winners at the first or last disparity searched in the
    core (rejected by the matcher, :attr:`RectifiedDisparity.range_edge`);
    ``n_rejected_lr``: left-right rejections counted on the tile's whole read window.
    """

    index: int
    colrow1: np.ndarray
    colrow2: np.ndarray
    confidence: np.ndarray
    n_valid: int
    n_overlap: int
    n_at_edge: int
    n_matched: int
    n_rejected_lr: int


def _empty_matches(index: int) -> TileMatches:
    z = np.empty((0, 2))
    return TileMatches(index, z, z.copy(), np.empty(0, np.float32), 0, 0, 0, 0, 0)


def match_tile(search: TileSearch, tile: Tile, left, right, mask_left, mask_right) -> TileMatches:
    """Dense matches of one tile: the matcher on its read window (the whole pair's grey
    stretch), then only its core, mapped back to the original frames.

    ``left``, ``right``, ``mask_left``, ``mask_right``: the tile's read window of the rectified
    images and their footprints (:func:`crop_pair`). Deterministic: the same inputs give the
    same matches in any process.

    Convention: rectified pixels (col, row), row down; ``d = col_left - col_right``; output
    pixels of the original (distorted) frames.
    """
    from monostereo.match.dense import _inside_both, match_rectified_pair
    from monostereo.match.rectify import _original_kernel

    ml, mr = np.asarray(mask_left, bool), np.asarray(mask_right, bool)
    core = tile.core_in_read
    if ml.shape != tile.read_shape or mr.shape != tile.read_shape:
        raise InputError(f"tile {tile.index}: masks of shape {ml.shape}, {mr.shape}; expected its read window "
                         f"{tile.read_shape}")
    lo, num = int(search.min_disparity), int(search.num_disparities)
    H, W = (int(v) for v in search.shape)
    r0, c0 = tile.core_rows[0], tile.core_cols[0]
    rc0 = tile.read_cols[0]
    # the overlap of the core (untiled: dense_match's ``overlap``): in both footprints at mid
    cr = np.arange(tile.core_cols[0], tile.core_cols[1])
    xm = cr - int(search.mid_disparity)
    inside_w = (xm >= 0) & (xm < W)
    xm_read = np.clip(xm - rc0, 0, tile.read_shape[1] - 1)
    overlap = ml[core] & inside_w[None, :] & mr[core[0]][:, xm_read]
    if not ml[core].any() or not mr.any():
        out = _empty_matches(tile.index)
        out.n_overlap = int(overlap.sum())
        return out
    res = match_rectified_pair(left, right, min_disparity=lo, num_disparities=num, mask_left=ml, mask_right=mr,
                               limits=search.limits, warn=False, **(search.options or {}))
    d = res.disparity[core]
    conf = res.confidence[core]
    rr, cc = np.nonzero(np.isfinite(d))
    dv = d[rr, cc].astype(float)
    rows, cols = (rr + r0).astype(float), (cc + c0).astype(float)
    n_at_edge = int(res.range_edge[core].sum())
    out1 = np.empty((len(rr), 2))
    out2 = np.empty((len(rr), 2))
    cols2 = cols - dv
    _original_kernel(cols, rows, search.back1[0], search.back1[1], out1[:, 0], out1[:, 1])
    _original_kernel(cols2, rows, search.back2[0], search.back2[1], out2[:, 0], out2[:, 1])
    wo, ho = search.original_size
    inside = _inside_both(out1, out2, float(wo), float(ho))
    n_valid = int((inside & overlap[rr, cc]).sum())
    keep = inside
    step = int(search.step_px)
    if step > 1:
        keep = keep & (np.rint(cols).astype(np.int64) % step == 0) & (np.rint(rows).astype(np.int64) % step == 0)
    return TileMatches(tile.index, out1[keep], out2[keep], conf[rr, cc][keep].astype(np.float32), n_valid,
                       int(overlap.sum()), n_at_edge, int(inside.sum()), int(res.n_rejected_lr))


def warm_up() -> None:
    """Load in this process what :func:`match_tile` runs: the matcher on a small synthetic pair
    (96 x 160 px of seeded noise, shifted 4 px; OpenCV's SGBM and the compiled kernels of the
    refinement and the confidence, from numba's cache) and the back-mapping kernels on no pixel.

    A dask worker calls it as it starts (:func:`monostereo.pipeline.reconstruct._dense_worker_setup`):
    without it the 16 tiles of a 2048 px pair take 0.4-1.1 s more CPU in the workers
    (``benchmarks/workers.py --no-setup``), each worker's first tile importing and loading
    them. Computes nothing that is kept.
    """
    from monostereo.match.dense import _inside_both, match_rectified_pair
    from monostereo.match.rectify import _original_kernel

    rng = np.random.default_rng(0)
    left = (255.0 * rng.random((96, 160))).astype(np.float32)
    right = np.roll(left, -4, axis=1)
    inside = np.zeros(left.shape, bool)
    inside[8:-8, 8:-8] = True
    for ml, mr in ((None, None), (inside, inside), (None, inside), (inside, None)):  # footprints that fill the
        match_rectified_pair(left, right, min_disparity=0, num_disparities=16, mask_left=ml, mask_right=mr,
                             warn=False)  # window or not: the kernels' other array layouts
    none, out = np.empty(0), np.empty((2, 2))  # the types match_tile passes (the outputs: strided column views)
    _original_kernel(none, none, np.eye(3), np.zeros(13), out[:, 0], out[:, 1])
    _inside_both(out[:0], out[:0], 1.0, 1.0)


def merge_tile_counts(parts: list[TileMatches]) -> dict:
    """The pair's statistics from its tiles' counts: ``n_matches`` (the matches of all tiles;
    a part's ``colrow1`` may be its number of matches instead of the array),
    ``fraction_valid`` (valid in the overlap / overlap), ``at_range_edge`` (share of the
    winners at the first or last disparity searched, which the matcher rejected) and
    ``n_rejected_lr``."""
    n_overlap = sum(p.n_overlap for p in parts)
    n_matched = sum(p.n_matched for p in parts)
    n_at_edge = sum(p.n_at_edge for p in parts)
    return {
        "n_matches": int(sum(p.colrow1 if isinstance(p.colrow1, int) else len(p.colrow1) for p in parts)),
        "fraction_valid": float(sum(p.n_valid for p in parts) / n_overlap) if n_overlap else 0.0,
        "at_range_edge": float(n_at_edge / max(n_matched + n_at_edge, 1)),
        "n_rejected_lr": int(sum(p.n_rejected_lr for p in parts)),
    }


def merge_tile_matches(parts: list[TileMatches]) -> dict:
    """The tiles' matches concatenated in tile order, and the pair's statistics
    (:func:`merge_tile_counts`)."""
    parts = sorted(parts, key=lambda p: p.index)
    return {
        "colrow1": np.concatenate([p.colrow1 for p in parts]) if parts else np.empty((0, 2)),
        "colrow2": np.concatenate([p.colrow2 for p in parts]) if parts else np.empty((0, 2)),
        "confidence": np.concatenate([p.confidence for p in parts]).astype(np.float32) if parts else np.empty(0, np.float32),
        **merge_tile_counts(parts),
    }
