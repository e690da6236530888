"""One pair of a strip as a DEM on the strip's common grid: an independent, picklable work item.

:class:`PairWork` holds everything one pair's dense matching needs (arrays, a Camera, Poses,
floats: it pickles, so a process pool or dask can run it); :func:`pair_dem` matches the pair
densely (:func:`monostereo.match.dense_match`), intersects the matches
(:func:`monostereo.geometry.intersection.intersect`, rigorous, with covariances) and grids the
points on the common grid (:func:`monostereo.products.dem.grid_points`) into a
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

from monostereo.errors import MonostereoError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.products.dem import GridSpec

__all__ = ["PairWork", "PairResult", "pair_dem", "grid_spec", "strip_grid", "dem_spacing", "pair_depth_range",
           "dense_pairs"]


@dataclass(frozen=True)
class PairWork:
    """Everything one pair's dense matching needs (picklable: arrays, a Camera, Poses, floats).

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


@dataclass(frozen=True)
class PairResult:
    """One pair's DEM on the common grid: height (m), cell sigma (m), point count; diagnostics."""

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


def grid_spec(g) -> GridSpec:
    """The :class:`~monostereo.products.dem.GridSpec` of a grid tuple (x_min, y_max, spacing, height, width)."""
    x_min, y_max, spacing, H, W = g
    return GridSpec(float(x_min), float(y_max), float(spacing), int(W), int(H))


def pair_dem(work: PairWork) -> PairResult:
    """Dense matching, intersection and gridding of one pair (a pure function of its input).

    The cell height is the inverse-variance mean of the points in the cell; the cell sigma is
    the rms of their height sigmas (neighbouring dense matches share their correlation window,
    so their errors are not independent: averaging them does not shrink the sigma). A pair
    whose matching fails, or with fewer than 3 points, gives an empty DEM and its ``error``.
    """
    from monostereo.geometry.intersection import intersect
    from monostereo.match import dense_match
    from monostereo.products.dem import grid_points

    H, W = int(work.grid[3]), int(work.grid[4])
    grid = grid_spec(work.grid)
    base = float(np.linalg.norm(work.pose_j.position - work.pose_i.position))
    empty = np.full((int(H), int(W)), np.nan)
    try:
        dm = dense_match(work.image_i, work.image_j, camera=work.camera, pose1=work.pose_i, pose2=work.pose_j,
                         depth_range_m=tuple(work.depth_range_m), block_size=work.block_px)
    except MonostereoError as exc:
        return PairResult(work.i, work.j, empty, empty.copy(), np.zeros_like(empty, np.int32), 0, 0.0, float("nan"),
                          base, str(exc))
    pitch = work.camera.pitch_m
    xy = dm.photo_xy(work.camera)
    res = intersect(xy, [work.pose_i, work.pose_j], work.camera, "rigorous", sigma=work.sigma_px * pitch,
                    min_angle_rad=math.radians(work.min_angle_deg))
    ok = (res.flags == 0) & np.all(np.isfinite(res.xyz), axis=1)
    Rl = np.asarray(work.R_object_from_local, float)
    local = (res.xyz[ok] - work.origin) @ Rl
    ez = Rl[:, 2]
    sz = np.sqrt(np.maximum(np.einsum("i,nij,j->n", ez, res.covariance[ok], ez), 1e-12))
    if local.shape[0] < 3:
        return PairResult(work.i, work.j, empty, empty.copy(), np.zeros_like(empty, np.int32), int(ok.sum()),
                          float(dm.fraction_valid), float("nan"), base, "fewer than 3 points intersect")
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
    ang = np.degrees(res.angle[ok])
    return PairResult(work.i, work.j, z, cell_sigma, dem.count.astype(np.int32), int(ok.sum()),
                      float(dm.fraction_valid), float(np.median(ang)) if ang.size else float("nan"), base)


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
