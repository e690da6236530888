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

__all__ = ["Tile", "plan_tiles", "tile_size_for_memory", "crop_pair", "stitch"]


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
