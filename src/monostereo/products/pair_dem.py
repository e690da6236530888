"""One pair of a strip as a DEM on the strip's common grid: an independent, picklable work item.

:class:`PairWork` holds everything one pair's dense matching needs (arrays, a Camera, Poses,
floats: it pickles, so a process pool or dask can run it); the work item itself
(:func:`monostereo.pipeline.strip.pair_dem`) makes the two-frame pipeline's domain calls on the
pair (dense matching with its confidence, the intersection, the points' precision, the
height-range flag) and grids the points with :func:`grid_pair_points` into a
:class:`PairResult`. :func:`strip_grid` is the common grid (the adjusted footprints' bounding
box), :func:`dem_spacing` its cell size, :func:`pair_depth_range` the depth search range of a
pair from the adjusted track points, :func:`dense_pairs` the pairs that are matched densely.

Convention: object frame body-fixed; ``R_object_from_local`` columns are the product axes
(x east, y north, z up); grid tuples ``(x_min, y_max, spacing, height, width)`` in the product
frame (m; row 0 north).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.products.dem import GridSpec

__all__ = ["PairWork", "PairResult", "empty_pair_result", "grid_pair_points", "grid_spec", "strip_grid", "dem_spacing", "pair_depth_range",
           "dense_pairs"]


@dataclass(frozen=True)
class PairWork:
    """Everything one pair's dense matching needs (picklable: arrays, a Camera, Poses, floats).

    ``sigma_px``: the dense matches' image sigma on flat, smooth ground (``options.dense_sigma_px``,
    divided by each match's confidence); ``height_range_m`` (lo, hi) m: the job's bound on the
    heights above the product frame's reference (the sphere of ``sphere_radius`` about the
    body's centre; None: the plane z = 0), None for none.

    Convention: object frame body-fixed; ``R_object_from_local`` columns are the product axes;
    grid in the product frame (x_min, y_max, spacing, shape).
    """

    i: int
    j: int
    image_i: np.ndarray
    image_j: np.ndarray
    camera: Camera
    pose_i: Pose
    pose_j: Pose
    depth_range_m: tuple
    R_object_from_local: np.ndarray
    origin: np.ndarray
    grid: tuple  # (x_min, y_max, spacing, height, width)
    sigma_px: float
    block_px: int
    min_angle_deg: float
    height_range_m: tuple | None = None
    sphere_radius: float | None = None


@dataclass(frozen=True)
class PairResult:
    """One pair's DEM on the common grid: height (m), cell sigma (m), point count; diagnostics
    (``n_outside_height_range``: the points flagged outside ``height_range_m``, ``notes``: the
    bound's warning when too many are, kept)."""

    i: int
    j: int
    z: np.ndarray
    sigma: np.ndarray
    count: np.ndarray
    n_points: int
    fraction_valid: float
    median_angle_deg: float
    base_m: float
    error: str | None = None
    n_outside_height_range: int = 0
    notes: tuple = ()


def grid_spec(g) -> GridSpec:
    """The :class:`~monostereo.products.dem.GridSpec` of a grid tuple (x_min, y_max, spacing, height, width)."""
    x_min, y_max, spacing, H, W = g
    return GridSpec(float(x_min), float(y_max), float(spacing), int(W), int(H))


def empty_pair_result(work: PairWork, error: str, *, n_points: int = 0, fraction_valid: float = 0.0) -> PairResult:
    """The empty DEM of a pair whose matching or intersection failed, with its ``error``."""
    H, W = int(work.grid[3]), int(work.grid[4])
    empty = np.full((H, W), np.nan)
    base = float(np.linalg.norm(work.pose_j.position - work.pose_i.position))
    return PairResult(work.i, work.j, empty, empty.copy(), np.zeros((H, W), np.int32), int(n_points),
                      float(fraction_valid), float("nan"), base, error)


def grid_pair_points(local: np.ndarray, sigma_z: np.ndarray, grid_t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One pair's points (product frame, m) on the strip's grid: ``(z, cell_sigma, count)``.

    The cell height is the inverse-variance mean of the points in the cell
    (:func:`monostereo.products.dem.grid_points`, cells with 2 points or more); the cell sigma is
    the rms of their height sigmas ``sigma_z`` (m): neighbouring dense matches share their
    correlation window, so their errors are not independent and averaging them does not shrink
    the sigma.

    Convention: ``local`` in the product frame (x east, y north, z up); grid tuple
    ``(x_min, y_max, spacing, height, width)``.
    """
    from monostereo.products.dem import grid_points

    grid = grid_spec(grid_t)
    sz = np.asarray(sigma_z, float)
    dem = grid_points(local, sigma_z=sz, grid=grid, min_count=2)
    col, row = grid.colrow_from_xy(local[:, 0], local[:, 1])
    c, r = np.rint(col).astype(int), np.rint(row).astype(int)
    inside = (c >= 0) & (c < grid.width) & (r >= 0) & (r < grid.height)
    flat = r[inside] * grid.width + c[inside]
    s2 = np.bincount(flat, sz[inside] ** 2, minlength=grid.height * grid.width)
    n = np.bincount(flat, minlength=grid.height * grid.width)
    with np.errstate(invalid="ignore", divide="ignore"):
        cell_sigma = np.sqrt(s2 / n).reshape(grid.height, grid.width)
    z = np.where(dem.count >= 2, dem.z, np.nan)
    cell_sigma = np.where(np.isfinite(z), cell_sigma, np.nan)
    return z, cell_sigma, dem.count.astype(np.int32)


def dem_spacing(poses, camera: Camera, *, radius: float, dense_step_px: float, spacing_m: float | None = None) -> float:
    """The DEM cell (m): ``spacing_m`` if given, else a round number near two dense steps of the
    median ground sample distance (height above the sphere of ``radius`` x pitch / focal length)."""
    from monostereo.products.dem import nice_spacing

    if spacing_m:
        return float(spacing_m)
    gsd = float(np.median([np.linalg.norm(p.position) - radius for p in poses])) * camera.pitch_m / camera.fx
    return nice_spacing(2.0 * dense_step_px * gsd)


def strip_grid(poses, camera: Camera, product_frame, *, radius: float, spacing: float) -> tuple:
    """The strip's common grid tuple: the product-frame bounding box of every frame's footprint
    on the sphere of ``radius`` about the body's centre, on whole multiples of ``spacing``."""
    from monostereo.match.strip import footprint_outline

    pf = product_frame
    outl = np.concatenate([pf.local_from_object(np.nan_to_num(footprint_outline(p, camera, centre=np.zeros(3),
                                                                                radius=radius)))
                           for p in poses])
    x0, x1 = math.floor(outl[:, 0].min() / spacing) * spacing, math.ceil(outl[:, 0].max() / spacing) * spacing
    y0, y1 = math.floor(outl[:, 1].min() / spacing) * spacing, math.ceil(outl[:, 1].max() / spacing) * spacing
    Wg, Hg = int(round((x1 - x0) / spacing)), int(round((y1 - y0) / spacing))
    return (x0, y1, spacing, Hg, Wg)


def pair_depth_range(points: np.ndarray, pose: Pose, spacing: float) -> tuple[float, float]:
    """The depth search range (m, along ``pose``'s optical axis) of a pair: the 1st to 99th
    percentile of the adjusted points' depths, widened by a quarter of that span and two cells
    (at least 1 m)."""
    d = np.einsum("ni,i->n", points - pose.position, pose.optical_axis)
    d = d[np.isfinite(d) & (d > 0)]
    near, far = float(np.percentile(d, 1)), float(np.percentile(d, 99))
    widen = 0.25 * (far - near) + 2 * spacing
    return (max(near - widen, 1.0), far + widen)


def dense_pairs(pairs, *, max_span: int, which: str = "all") -> list:
    """The overlapping pairs matched densely: at most ``max_span`` frames apart, and only the
    consecutive ones for ``which = "consecutive"``."""
    return [p for p in pairs if (p[1] - p[0] <= max_span) and (which == "all" or p[1] == p[0] + 1)]
