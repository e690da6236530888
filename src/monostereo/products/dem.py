"""DEM gridding: scattered 3D points -> a regular height grid with precision and counts.

Convention:
    * Points are in the PRODUCT FRAME (:class:`monostereo.planet.LocalTangentFrame`):
      x east, y north, z up, metres. Any other Cartesian frame with z "up" works the same
      (e.g. the paper's conventional frame); the CRS given to :func:`monostereo.io.products.write_dem` says which.
    * A grid is north-up: row 0 is the northern edge, column 0 the western edge. Cell
      (row, col) covers ``x_min + col*s <= x < x_min + (col+1)*s`` and
      ``y_max - (row+1)*s < y <= y_max - row*s``; its value is the height at its centre
      ``(x_min + (col + 0.5) s, y_max - (row + 0.5) s)`` ("pixel is area", as GDAL).
    * The geotransform is ``Affine(s, 0, x_min, 0, -s, y_max)``.
    * Nodata is NaN in memory and :data:`monostereo.io.raster.DEFAULT_NODATA` in files.

Estimator (per cell, points i in the cell, weights ``w_i = 1/sigma_z,i^2`` when sigmas are
given, else 1)::

    z_cell     = sum(w_i z_i) / sum(w_i)                      (weighted mean)
    sigma_cell = 1 / sqrt(sum(w_i))                           (with sigmas: propagated)
               = scatter / sqrt(n)                            (without: standard error, n >= 2)
    scatter    = sqrt(sum((z_i - mean)^2) / (n - 1))          (n >= 2, else NaN)

With ``slope_correction`` (default) the mean is moved from the (weighted) mean position of
the cell's points to the cell centre along the local gradient of the gridded surface
(central differences of neighbouring cells): ``z_cell -= grad z . (mean_xy - centre)``.
This removes the first-order bias of a plain cell mean on slopes (up to half the spacing
times the slope) without moving anything on flat ground. Where a neighbour is missing (the
DEM's edge, a hole) the gradient is the one-sided difference of the two next cells inward,
not of the cell and its neighbour: the edge cell's own error, the largest of the DEM (it holds
the matches nearest the frames' edges, and fewer of them), stays out of the gradient that
moves it; planes are still exact. On 21 of the 22 scenes of ``benchmarks/calibration.py`` this
lowered the RMSE of the outermost ring of cells by 2-21 % (Mars 300 km 808 -> 638 m, Earth
velocity 150 km 280 -> 222 m) and the DEM's RMSE with it; on the held-out Moon inertial 250 km
it rose by 2 % (806 -> 826 m; ``benchmarks/calibration_edges.py KEEP/* --regrid``,
docs/calibration.md, "The frames' edges").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numba
import numpy as np

from monostereo.errors import InputError

__all__ = [
    "without_outlier_cells",
    "nice_spacing",
    "dem_random_sigma",
    "dem_precision_figures",
    "lonlat_random_sigma",
    "axis_sigmas",
    "slope_match_factor",
    "window_correlation",
    "cell_random_sigma",
    "CellSigmaAccumulator",
    "DemAccumulator",
    "point_random_sigma",
    "dem_slope",
    "covariance_upper",
    "covariance_full",
    "GridSpec",
    "Dem",
    "grid_points",
    "bilinear_sample",
    "sample_grid",
    "resample_to_grid",
    "dem_error_stats",
    "NMAD_FACTOR",
    "LonLatDem",
    "lonlat_spacing_deg",
    "lonlat_points",
    "grid_lonlat",
    "grid_points_lonlat",
    "grid_lonlat_chunks",
]

#: NMAD = NMAD_FACTOR * median(|e - median(e)|); 1.4826 = 1 / Phi^-1(3/4) makes it equal
#: the standard deviation for normally distributed errors.
NMAD_FACTOR = 1.4826

#: Largest number of fixed-point iterations of the slope correction (each costs a few
#: operations per cell, not per point; it stops earlier once changes are below 1e-7 spacing).
_SLOPE_ITERATIONS = 12


def nice_spacing(value: float) -> float:
    """The smallest of 1, 2, 2.5, 5 x 10^k that is >= value (a round DEM cell size, m).

    >>> nice_spacing(37.0), nice_spacing(200.0), nice_spacing(0.013)
    (50.0, 200.0, 0.02)
    """
    k = math.floor(math.log10(value))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * 10.0**k >= value * (1 - 1e-12):
            return m * 10.0**k
    return 10.0 ** (k + 1)  # pragma: no cover


@dataclass(frozen=True)
class GridSpec:
    """A north-up regular grid: upper-left corner, square cell size, size in cells.

    Parameters
    ----------
    x_min : float
        Western edge (m).
    y_max : float
        Northern edge (m).
    spacing : float
        Cell size (m), square cells.
    width, height : int
        Columns and rows.

    Convention: see the module (row 0 north, pixel is area, centres at half cells).

    >>> g = GridSpec.from_bounds(0.0, 0.0, 95.0, 40.0, 10.0)
    >>> g.width, g.height, g.bounds
    (10, 4, (0.0, 0.0, 100.0, 40.0))
    >>> g.x_centres[:2].tolist(), g.y_centres[:2].tolist()
    ([5.0, 15.0], [35.0, 25.0])
    """

    x_min: float
    y_max: float
    spacing: float
    width: int
    height: int

    def __post_init__(self):
        for name in ("x_min", "y_max", "spacing"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise InputError(f"grid {name} = {v!r} is not finite: give metres")
        if not self.spacing > 0:
            raise InputError(f"grid spacing = {self.spacing!r} m: must be positive (e.g. 10.0)")
        for name in ("width", "height"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise InputError(f"grid {name} = {v!r}: must be a whole number of cells >= 1")
        if self.width * self.height > 2**31:
            raise InputError(
                f"grid of {self.width} x {self.height} cells is too large: use a coarser spacing than {self.spacing} m"
            )
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        for name in ("x_min", "y_max", "spacing"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @classmethod
    def from_bounds(
        cls, x_min: float, y_min: float, x_max: float, y_max: float, spacing: float, *, snap: bool = True
    ) -> "GridSpec":
        """The grid covering the bounds (m); with ``snap`` its edges are multiples of ``spacing``.

        Snapping widens the bounds outwards, so that grids of different runs align cell for cell.
        """
        vals = np.array([x_min, y_min, x_max, y_max, spacing], dtype=float)
        if not np.all(np.isfinite(vals)) or spacing <= 0:
            raise InputError(f"bounds {vals[:4].tolist()} and spacing {spacing!r}: give finite metres, spacing > 0")
        if x_max < x_min or y_max < y_min:
            raise InputError(f"bounds ({x_min}, {y_min}, {x_max}, {y_max}): give (x_min, y_min, x_max, y_max)")
        if snap:
            x0, y1 = math.floor(x_min / spacing) * spacing, math.ceil(y_max / spacing) * spacing
            x1, y0 = math.ceil(x_max / spacing) * spacing, math.floor(y_min / spacing) * spacing
        else:
            x0, y0, x1, y1 = x_min, y_min, x_max, y_max
        width = max(1, math.ceil(round((x1 - x0) / spacing, 9)))
        height = max(1, math.ceil(round((y1 - y0) / spacing, 9)))
        return cls(x0, y1, spacing, width, height)

    @classmethod
    def from_points(cls, xy, spacing: float | None = None, *, points_per_cell: float = 4.0) -> "GridSpec":
        """The snapped grid covering points ``xy`` (N, 2+) in metres.

        Without ``spacing`` it is derived from the point density: the "nice" number
        (1, 2, 2.5, 5 x 10^k m) at or above ``sqrt(area * points_per_cell / N)``, so that a
        cell holds about ``points_per_cell`` points on average.
        """
        a = np.asarray(xy, dtype=float)
        if a.ndim != 2 or a.shape[1] < 2 or len(a) == 0:
            raise InputError(f"points have shape {a.shape}: expected (N, 2) or (N, 3) with N >= 1, metres")
        # column by column: numpy's axis-0 reduction of an (N, 3) array is ~10x slower
        lo = np.array([a[:, 0].min(), a[:, 1].min()])
        hi = np.array([a[:, 0].max(), a[:, 1].max()])
        if spacing is None:
            area = float(np.prod(np.maximum(hi - lo, 1e-9)))
            if len(a) < 2 or area <= 1e-12:
                raise InputError("cannot derive a grid spacing from coincident or collinear points: give spacing=")
            spacing = nice_spacing(math.sqrt(area * points_per_cell / len(a)))
        return cls.from_bounds(lo[0], lo[1], hi[0], hi[1], spacing)

    @classmethod
    def from_transform(cls, transform, shape: tuple[int, int]) -> "GridSpec":
        """The grid of a north-up geotransform (``Affine(s, 0, x_min, 0, -s, y_max)``) and ``(H, W)``."""
        a, b, c, d, e, f = (float(v) for v in tuple(transform)[:6])
        if b != 0 or d != 0 or not math.isclose(a, -e, rel_tol=1e-9) or a <= 0:
            raise InputError(
                f"geotransform {(a, b, c, d, e, f)} is not north-up with square cells: resample it first (gdalwarp)"
            )
        return cls(c, f, a, int(shape[1]), int(shape[0]))

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)``, the array shape."""
        return self.height, self.width

    @property
    def transform(self):
        """The GDAL geotransform ``Affine(s, 0, x_min, 0, -s, y_max)`` (pixel corner -> map)."""
        from affine import Affine

        return Affine(self.spacing, 0.0, self.x_min, 0.0, -self.spacing, self.y_max)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the outer cell edges (m)."""
        return (
            self.x_min,
            self.y_max - self.height * self.spacing,
            self.x_min + self.width * self.spacing,
            self.y_max,
        )

    @property
    def x_centres(self) -> np.ndarray:
        """x of the cell centres of each column (W,), increasing (m)."""
        return self.x_min + (np.arange(self.width) + 0.5) * self.spacing

    @property
    def y_centres(self) -> np.ndarray:
        """y of the cell centres of each row (H,), decreasing: row 0 is north (m)."""
        return self.y_max - (np.arange(self.height) + 0.5) * self.spacing

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """``(X, Y)`` of every cell centre, each (H, W) (m)."""
        return np.meshgrid(self.x_centres, self.y_centres)

    def colrow_from_xy(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Fractional ``(col, row)`` of map points, 0 at the centre of the top-left cell."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        return (x - self.x_min) / self.spacing - 0.5, (self.y_max - y) / self.spacing - 0.5


@dataclass(frozen=True)
class Dem:
    """A gridded DEM with its precision, point counts and fill mask.

    Attributes
    ----------
    grid : GridSpec
    z : (H, W) float64
        Height (m, z up), NaN where no point fell (and the hole was not filled).
    sigma : (H, W) float64
        1-sigma of each cell's height (m): propagated from the points' ``sigma_z`` when
        given, else the standard error from the scatter (NaN where n < 2). NaN in filled
        cells.
    count : (H, W) int32
        Number of points in each cell.
    scatter : (H, W) float64
        Sample standard deviation of the points' heights about the cell mean (m), n >= 2.
    filled : (H, W) bool
        Cells filled by hole filling (no point of their own).
    removed : (H, W) bool or None
        Cells whose height was removed as an outlier (:func:`without_outlier_cells`); None
        when the DEM was not cleaned.
    weighted : bool
        True when inverse-variance weights were used.
    n_points, n_outside : int
        Points gridded, and points that fell outside the grid (ignored).

    Convention: as the module (row 0 north, centres at half cells, product frame).
    """

    grid: GridSpec
    z: np.ndarray = field(repr=False)
    sigma: np.ndarray = field(repr=False)
    count: np.ndarray = field(repr=False)
    scatter: np.ndarray = field(repr=False)
    filled: np.ndarray = field(repr=False)
    weighted: bool = False
    n_points: int = 0
    n_outside: int = 0
    removed: np.ndarray | None = field(default=None, repr=False)

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool: cells with a height."""
        return np.isfinite(self.z)

    @property
    def spacing(self) -> float:
        """Cell size (m)."""
        return self.grid.spacing


def _nan_gradient(z: np.ndarray, spacing: float, *, one_sided: str = "own") -> tuple[np.ndarray, np.ndarray]:
    """dz/dx (east) and dz/dy (north) by central differences; next to NaN/edges one-sided:
    ``one_sided="own"`` the difference of the cell and its neighbour, ``"inner"`` that of its
    two next neighbours on the side that has them (the cell's own height left out; exact for
    planes all the same), NaN where neither exists."""
    h, w = z.shape
    pad = np.pad(z, 2, constant_values=np.nan)
    c = pad[2:-2, 2:-2]
    east, west = pad[2:-2, 3:-1], pad[2:-2, 1:-3]
    north, south = pad[1:-3, 2:-2], pad[3:-1, 2:-2]  # row 0 is north
    with np.errstate(invalid="ignore"):
        gx = np.where(np.isfinite(east) & np.isfinite(west), (east - west) / (2 * spacing), np.nan)
        gy = np.where(np.isfinite(north) & np.isfinite(south), (north - south) / (2 * spacing), np.nan)
        if one_sided == "inner":
            c_e, c_w, c_n, c_s = east, west, north, south
            east, west = pad[2:-2, 4:], pad[2:-2, :-4]
            north, south = pad[:-4, 2:-2], pad[4:, 2:-2]
        else:
            c_e = c_w = c_n = c_s = c
        gx = np.where(np.isnan(gx), (east - c_e) / spacing, gx)
        gx = np.where(np.isnan(gx), (c_w - west) / spacing, gx)
        gy = np.where(np.isnan(gy), (north - c_n) / spacing, gy)
        gy = np.where(np.isnan(gy), (c_s - south) / spacing, gy)
    return gx, gy


def _fill_small_holes(z: np.ndarray, max_cells: int) -> np.ndarray:
    """Fill NaN regions (8-connected, not touching the border, <= max_cells) in place.

    The filled surface is discrete-harmonic: every filled cell equals the mean of its 8
    neighbours (a sparse linear solve), which reproduces planes exactly and joins the
    rim smoothly. Returns the mask of filled cells.
    """
    from scipy import ndimage, sparse
    from scipy.sparse.linalg import spsolve

    holes = ~np.isfinite(z)
    labels, n = ndimage.label(holes, structure=np.ones((3, 3), bool))
    if n == 0:
        return np.zeros(z.shape, bool)
    sizes = np.bincount(labels.ravel())
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    ok = sizes <= max_cells
    ok[0] = False
    ok[border] = False
    todo = ok[labels]
    if not todo.any():
        return todo
    h, w = z.shape
    rr, cc = np.nonzero(todo)  # interior cells only: every neighbour is inside the grid
    m = len(rr)
    index = np.full(z.shape, -1, dtype=np.int64)
    index[rr, cc] = np.arange(m)
    rows_a, cols_a, vals_a = [np.arange(m)], [np.arange(m)], [np.full(m, 8.0)]
    b = np.zeros(m)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr == 0 and dc == 0:
                continue
            nr, nc = rr + dr, cc + dc
            j = index[nr, nc]
            unknown = j >= 0
            rows_a.append(np.flatnonzero(unknown))
            cols_a.append(j[unknown])
            vals_a.append(np.full(int(unknown.sum()), -1.0))
            b[~unknown] += z[nr[~unknown], nc[~unknown]]
    a = sparse.csr_matrix(
        (np.concatenate(vals_a), (np.concatenate(rows_a), np.concatenate(cols_a))), shape=(m, m)
    )
    z[rr, cc] = spsolve(a.tocsc(), b)
    return todo


def without_outlier_cells(dem: Dem, *, fill_holes: int = 0) -> Dem:
    """The DEM without its edge ring, its islands and its spikes, then its small holes filled.

    The cells a pair's matches cover only in part (the outermost ring of the ground), the
    islands of matches outside the common footprint and the cells far from their
    neighbourhood's median are gross matching errors more often than not (their errors are
    not in the points' covariance): :func:`monostereo.products.fusion.clean_pair_dem` removes
    them, as the strip does for each of its pairs. Removed cells have no height, sigma or
    count, and ``removed`` True; holes of at most ``fill_holes`` cells are then filled
    (``filled``), as in :func:`grid_points`.

    Not the pair's default (``options.clean_dem = false``), by the figures of
    ``benchmarks/calibration.py`` (15 scenes): it brings the scenes with gross errors within
    the ratio target (RMSE / predicted 1.69 -> 1.36 Earth nadir 200 km, 2.52 -> 1.27 Earth
    inertial 120 km; the demo's RMSE 24.7 -> 23.6 m at 1.4 % fewer cells), but the predicted
    precision is calibrated on DEMs with their tails, so other scenes fall below 0.8 (Mars
    20 km 0.79, Earth 300 km 0.76) and 9 of 15 scenes met every target against 12 without.

    Parameters
    ----------
    dem : Dem
        A DEM from :func:`grid_points` without hole filling (``fill_holes=0``).
    fill_holes : int
        The largest hole to fill afterwards (cells; 0: none).

    Returns
    -------
    Dem
    """
    from monostereo.products.fusion import clean_pair_dem

    if dem.filled.any():
        raise InputError("the DEM was hole-filled before its outliers were removed: grid it with fill_holes=0 first")
    z = clean_pair_dem(dem.z)
    removed = np.isfinite(dem.z) & ~np.isfinite(z)
    filled = _fill_small_holes(z, int(fill_holes)) if fill_holes else np.zeros(z.shape, bool)
    gone = removed & ~filled
    return replace(
        dem, z=z, sigma=np.where(removed, np.nan, dem.sigma), count=np.where(removed, 0, dem.count).astype(np.int32),
        scatter=np.where(removed, np.nan, dem.scatter), filled=filled, removed=gone)


def grid_points(
    xyz,
    *,
    sigma_z=None,
    grid: GridSpec | None = None,
    spacing: float | None = None,
    bounds: tuple[float, float, float, float] | None = None,
    fill_holes: int = 0,
    min_count: int = 1,
    slope_correction: bool = True,
) -> Dem:
    """Grid scattered points (product frame, m) into a DEM by a (weighted) mean per cell.

    Parameters
    ----------
    xyz : (N, 3) array
        Points (m): x east, y north, z up. Must be finite (filter with ``Intersection.ok``).
    sigma_z : (N,) array, optional
        1-sigma of each point's z (m), > 0. Given: inverse-variance weights and a
        propagated sigma raster; absent: equal weights and the standard error.
    grid : GridSpec, optional
        The grid. Otherwise built from ``bounds`` (x_min, y_min, x_max, y_max) and
        ``spacing`` (snapped, see :meth:`GridSpec.from_bounds`), or from the points
        (:meth:`GridSpec.from_points`, spacing derived when not given).
    fill_holes : int
        Fill nodata regions of at most this many cells that do not touch the grid border
        (0, the default, fills nothing) with the discrete-harmonic surface through their rim
        (each filled cell the mean of its 8 neighbours; exact for planes). Filled cells
        have a height, no sigma, count 0, and ``filled`` True.
    min_count : int
        Cells with fewer points are nodata (default 1).
    slope_correction : bool
        Move each cell mean to the cell centre along the local gradient (module docstring).

    Returns
    -------
    Dem

    Convention: x east, y north, z up (m); row 0 north; see the module.

    Notes
    -----
    Vectorised with ``np.bincount``: about a second per 10^7 points on one core.
    """
    a = np.asarray(xyz, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
        raise InputError(f"points have shape {np.shape(xyz)}: expected (N, 3), N >= 1, x y z in metres")
    finite = np.isfinite(a).all() or np.isfinite(a).all(axis=1)  # the first: ~15x faster when all are
    if not np.all(finite):
        raise InputError(
            f"{int((~finite).sum())} of {len(a)} points are NaN or inf: grid only finite points (xyz[intersection.ok])"
        )
    w = None
    if sigma_z is not None:
        s = np.asarray(sigma_z, dtype=np.float64)
        if s.shape != (len(a),):
            raise InputError(f"sigma_z has shape {s.shape} for {len(a)} points: expected ({len(a)},) metres")
        if not (np.isfinite(s).all() and (s > 0).all()):
            raise InputError("sigma_z has values that are not finite and > 0: give each point's 1-sigma in metres")
        w = 1.0 / (s * s)
    if min_count < 1 or int(min_count) != min_count:
        raise InputError(f"min_count = {min_count!r}: must be a whole number >= 1")
    if fill_holes < 0 or int(fill_holes) != fill_holes:
        raise InputError(f"fill_holes = {fill_holes!r}: give the largest hole to fill in cells (0 = none)")
    if grid is None:
        if bounds is not None:
            if spacing is None:
                raise InputError("bounds given without spacing: give spacing= (m) too, or a GridSpec")
            grid = GridSpec.from_bounds(*bounds, spacing)
        else:
            grid = GridSpec.from_points(a, spacing)
    elif not isinstance(grid, GridSpec):
        raise InputError(f"grid is a {type(grid).__name__}: give a monostereo.products.dem.GridSpec")

    acc = DemAccumulator(grid, weighted=w is not None)
    flat = acc.add(a, None if w is None else sigma_z, _weights=w)
    with np.errstate(invalid="ignore", divide="ignore"):
        ss = _cell_scatter(flat, a, acc.mean())
    return acc.dem(fill_holes=fill_holes, min_count=min_count, slope_correction=slope_correction, scatter_sums=ss)


class DemAccumulator:
    """The per-cell sums of :func:`grid_points`, added chunk by chunk: a DEM of any number of
    points in the memory of its grid (5 float64/int64 arrays of the grid's size) and one chunk.

    The sums are the same, added in the same order, as :func:`grid_points` over all the points
    at once (one compiled loop over the points, chunk after chunk): the DEM of the chunks is
    bit for bit the DEM of the concatenated points. The cell assignment is the same code.

    The scatter (and with it the unweighted sigma) needs the cell means before it can be
    summed: :func:`grid_points` does it from the points; a chunked DEM has it only if
    ``scatter_sums`` are given to :meth:`dem` (else NaN). The weighted sigma needs no scatter.

    Convention: as :func:`grid_points` (product frame, m; row 0 north).

    >>> g = GridSpec.from_bounds(0.0, 0.0, 20.0, 10.0, 10.0)
    >>> pts = np.array([[1.0, 1.0, 5.0], [2.0, 2.0, 7.0], [15.0, 5.0, 1.0]])
    >>> acc = DemAccumulator(g, weighted=True)
    >>> _ = acc.add(pts[:2], np.ones(2)); _ = acc.add(pts[2:], np.ones(1))
    >>> acc.dem(slope_correction=False).z.tolist() == grid_points(pts, sigma_z=np.ones(3), grid=g,
    ...                                                            slope_correction=False).z.tolist()
    True
    """

    def __init__(self, grid: GridSpec, *, weighted: bool = True):
        if not isinstance(grid, GridSpec):
            raise InputError(f"grid is a {type(grid).__name__}: give a monostereo.products.dem.GridSpec")
        self.grid, self.weighted = grid, bool(weighted)
        size = grid.height * grid.width
        self.count = np.zeros(size, np.int64)
        self.sw, self.swz, self.sdx, self.sdy = (np.zeros(size) for _ in range(4))
        self.n_points = self.n_outside = 0

    def add(self, xyz, sigma_z=None, *, _weights=None) -> np.ndarray:
        """Add the points ``xyz`` (n, 3) m (finite) with their ``sigma_z`` (n,) m (> 0; required
        when weighted). Returns each point's flat cell index (-1 outside the grid)."""
        a = np.asarray(xyz, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != 3:
            raise InputError(f"points have shape {np.shape(xyz)}: expected (N, 3) x y z in metres")
        w = _weights
        if self.weighted and w is None:
            if sigma_z is None:
                raise InputError("a weighted DEM needs each point's sigma_z (m): give sigma_z=")
            s = np.asarray(sigma_z, dtype=np.float64)
            if s.shape != (len(a),) or not (np.isfinite(s).all() and (s > 0).all()):
                raise InputError(f"sigma_z (shape {s.shape}) for {len(a)} points: give each point's 1-sigma > 0 in m")
            w = 1.0 / (s * s)
        g = self.grid
        flat, n_out = _cell_sums_into(a, w if self.weighted else np.empty(0), self.weighted, float(g.x_min),
                                      float(g.y_max), float(g.spacing), g.height, g.width, self.count, self.sw,
                                      self.swz, self.sdx, self.sdy)
        self.n_points += len(a) - n_out
        self.n_outside += n_out
        return flat

    def _sw(self) -> np.ndarray:
        return self.sw if self.weighted else self.count.astype(np.float64)

    def mean(self, min_count: int = 1) -> np.ndarray:
        """(H*W,) the (weighted) mean height of each cell with at least ``min_count`` points (NaN elsewhere)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.count >= min_count, self.swz / self._sw(), np.nan)

    def dem(self, *, fill_holes: int = 0, min_count: int = 1, slope_correction: bool = True,
            scatter_sums=None) -> "Dem":
        """The DEM of the points added so far: as :func:`grid_points` (same estimator, same
        slope correction and hole filling). ``scatter_sums``: per cell sum((z - mean)^2)
        (``_cell_scatter``), for the scatter raster and the unweighted sigma."""
        if min_count < 1 or int(min_count) != min_count:
            raise InputError(f"min_count = {min_count!r}: must be a whole number >= 1")
        if fill_holes < 0 or int(fill_holes) != fill_holes:
            raise InputError(f"fill_holes = {fill_holes!r}: give the largest hole to fill in cells (0 = none)")
        grid, count = self.grid, self.count
        h, wd, sp = grid.height, grid.width, grid.spacing
        sw = self._sw()
        keep = count >= min_count
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(keep, self.swz / sw, np.nan)
            if scatter_sums is None:
                scatter = np.full(h * wd, np.nan)
            else:
                scatter = np.where(keep & (count >= 2), np.sqrt(scatter_sums / (count - 1)), np.nan)
            if self.weighted:
                sigma = np.where(keep, 1.0 / np.sqrt(sw), np.nan)
            else:
                sigma = scatter / np.sqrt(count)
        zg = mean.reshape(h, wd)
        if slope_correction and np.isfinite(zg).any():
            # (weighted) mean position of the points in the cell, relative to its centre, in m
            # (sums from _cell_sums: dx = (fc - col - 0.5) s, dy = -(fr - row - 0.5) s, north positive)
            with np.errstate(invalid="ignore", divide="ignore"):
                mdx = self.sdx / sw
                mdy = self.sdy / sw
            mdx, mdy = mdx.reshape(h, wd), mdy.reshape(h, wd)
            z_mean = zg
            last = np.inf
            for _ in range(_SLOPE_ITERATIONS):  # fixed point: the gradient of the corrected surface
                # at the DEM's edge (and beside a hole) the one-sided difference of the two next
                # cells inward: the cell's own error, the largest there, is kept out of the
                # gradient that moves it (the module docstring)
                gx, gy = _nan_gradient(zg, sp, one_sided="inner")
                # a component without neighbours on either side (isolated in x or y) is left out
                corr = np.where(np.isfinite(gx), gx * mdx, 0.0) + np.where(np.isfinite(gy), gy * mdy, 0.0)
                z_new = z_mean - corr
                change = float(np.nanmax(np.abs(z_new - zg)))
                if change > last:  # not contracting (sparse, isolated cells): keep the last iterate
                    break
                zg, last = z_new, change
                if change <= 1e-7 * sp:
                    break
        filled = np.zeros((h, wd), bool)
        if fill_holes:
            filled = _fill_small_holes(zg, int(fill_holes))
        return Dem(
            grid=grid,
            z=zg,
            sigma=sigma.reshape(h, wd),
            count=count.reshape(h, wd).astype(np.int32),
            scatter=scatter.reshape(h, wd),
            filled=filled,
            weighted=self.weighted,
            n_points=self.n_points,
            n_outside=self.n_outside,
        )


@numba.njit(cache=True)
def _cell_sums_into(a, w, weighted, x_min, y_max, sp, h, wd, count, sw, swz, sdx, sdy):  # pragma: no cover - compiled
    """Add to the per-cell sums (row-major, row 0 north) of count, sum w, sum w z, sum w dx, sum w dy (w = 1
    unweighted: ``sw`` is left alone) the points ``a`` (N, 3), in order; each point's cell (-1 outside)
    and the number outside. Points exactly on the eastern / southern outer edge belong to the last cell."""
    n = a.shape[0]
    flat = np.empty(n, np.int64)
    n_out = 0
    for i in range(n):
        fc = (a[i, 0] - x_min) / sp
        fr = (y_max - a[i, 1]) / sp
        col = np.int64(np.floor(fc))
        row = np.int64(np.floor(fr))
        if col == wd and fc <= wd:
            col = wd - 1
        if row == h and fr <= h:
            row = h - 1
        if col < 0 or col >= wd or row < 0 or row >= h:
            flat[i] = -1
            n_out += 1
            continue
        k = row * wd + col
        flat[i] = k
        count[k] += 1
        dx = (fc - col - 0.5) * sp
        dy = -(fr - row - 0.5) * sp
        if weighted:
            wi = w[i]
            sw[k] += wi
            swz[k] += wi * a[i, 2]
            sdx[k] += wi * dx
            sdy[k] += wi * dy
        else:
            swz[k] += a[i, 2]
            sdx[k] += dx
            sdy[k] += dy
    return flat, n_out


@numba.njit(cache=True)
def _cell_scatter(flat, a, mean):  # pragma: no cover - compiled
    """Per cell: sum of (z - cell mean)^2 over its points (z = ``a[:, 2]``)."""
    ss = np.zeros(len(mean))
    for i in range(len(flat)):
        k = flat[i]
        if k >= 0:
            r = a[i, 2] - mean[k]
            ss[k] += r * r
    return ss


# ----------------------------------------------------------------------------------------
# Interpolation
# ----------------------------------------------------------------------------------------
def bilinear_sample(array: np.ndarray, col, row) -> np.ndarray:
    """Bilinear interpolation of a 2D array at fractional pixel positions.

    Parameters
    ----------
    array : (H, W) array
        Values; NaN marks nodata.
    col, row : arrays of one shape
        Positions, 0 at the centre of the top-left pixel.

    Returns
    -------
    float64 array of the shape of ``col``: NaN outside ``[0, W-1] x [0, H-1]``, at
    non-finite positions, and wherever a neighbour with non-zero weight is NaN.

    Convention: pixel (col, row), row down, origin at the centre of the top-left pixel.

    >>> a = np.array([[0.0, 1.0], [2.0, 3.0]])
    >>> bilinear_sample(a, np.array([0.5, 1.0, 1.5]), np.array([0.5, 1.0, 0.0])).tolist()
    [1.5, 3.0, nan]
    """
    img = np.asarray(array)
    if img.ndim != 2 or img.shape[0] < 2 or img.shape[1] < 2:
        raise InputError(f"array has shape {img.shape}: bilinear sampling needs a 2D array of at least 2 x 2")
    c = np.asarray(col, dtype=np.float64)
    r = np.asarray(row, dtype=np.float64)
    h, w = img.shape
    with np.errstate(invalid="ignore"):
        inside = (c >= 0) & (c <= w - 1) & (r >= 0) & (r <= h - 1)
    cc = np.where(inside, c, 0.0)
    rr = np.where(inside, r, 0.0)
    c0 = np.minimum(np.floor(cc).astype(np.intp), w - 2)
    r0 = np.minimum(np.floor(rr).astype(np.intp), h - 2)
    fc = cc - c0
    fr = rr - r0
    out = np.zeros(c.shape, dtype=np.float64)
    bad = ~inside
    for dr, dc, wt in ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 0, fr * (1 - fc)), (1, 1, fr * fc)):
        v = img[r0 + dr, c0 + dc].astype(np.float64)
        nan = ~np.isfinite(v)
        bad |= nan & (wt > 0)
        out += np.where(nan, 0.0, v) * wt
    out[bad] = np.nan
    return out


def sample_grid(grid: GridSpec, z: np.ndarray, x, y) -> np.ndarray:
    """Bilinear heights of a gridded surface at map points ``(x, y)`` (m); NaN outside.

    Values are known at cell centres; points in the outer half cell are outside.
    """
    z = np.asarray(z)
    if z.shape != grid.shape:
        raise InputError(f"z has shape {z.shape}, the grid {grid.shape}: give the array of this grid")
    col, row = grid.colrow_from_xy(x, y)
    return bilinear_sample(z, col, row)


def resample_to_grid(src_grid: GridSpec, src_z: np.ndarray, dst_grid: GridSpec) -> np.ndarray:
    """Heights of one grid (e.g. a truth DEM) bilinearly at the cell centres of another (m).

    Use it to compare a DEM with a truth DEM on a different grid
    (``dem_error_stats(dem, resample_to_grid(truth_grid, truth_z, dem.grid))``). Both grids
    must be in the same frame; cells outside the source's centres are NaN.

    >>> src = GridSpec(0.0, 4.0, 1.0, 4, 4)
    >>> X, Y = src.cell_centres()
    >>> resample_to_grid(src, X + 10 * Y, GridSpec(1.0, 3.0, 2.0, 1, 1)).tolist()
    [[22.0]]
    """
    X, Y = dst_grid.cell_centres()
    return sample_grid(src_grid, src_z, X, Y)


# ----------------------------------------------------------------------------------------
# Files
# ----------------------------------------------------------------------------------------
# ----------------------------------------------------------------------------------------
# Accuracy against a truth DEM
# ----------------------------------------------------------------------------------------
def dem_error_stats(dem, truth, nodata: float | None = None) -> dict[str, float]:
    """Error statistics of a DEM against a truth DEM on the same grid.

    Parameters
    ----------
    dem : (H, W) array or Dem
        The measured heights (m). NaN and ``nodata`` cells are nodata.
    truth : (H, W) array
        The true heights on the same grid (m); NaN and ``nodata`` cells are nodata.
    nodata : float, optional
        The nodata value of both arrays, besides NaN.

    Returns
    -------
    dict
        ``rmse``: sqrt(mean(e^2)) of e = dem - truth over cells valid in both (m);
        ``nmad``: 1.4826 * median(|e - median(e)|), a robust standard deviation (m);
        ``p99``: 99th percentile of |e| (m);
        ``mean``, ``median``, ``max_abs`` of e (m);
        ``fill_fraction``: cells valid in both / cells valid in the truth (0..1);
        ``n``: number of cells compared. With no common cell, n = 0 and the rest NaN.

    >>> truth = np.zeros((2, 3))
    >>> dem = np.array([[1.0, -1.0, 1.0], [-1.0, 3.0, np.nan]])
    >>> s = dem_error_stats(dem, truth)
    >>> round(s["rmse"], 4), round(s["nmad"], 4), s["median"], s["n"], round(s["fill_fraction"], 4)
    (1.6125, 2.9652, 1.0, 5, 0.8333)
    """
    d = np.asarray(dem.z if isinstance(dem, Dem) else dem, dtype=np.float64)
    t = np.asarray(truth, dtype=np.float64)
    if d.shape != t.shape:
        raise InputError(
            f"DEM shape {d.shape} differs from the truth's {t.shape}: resample the truth onto the DEM grid "
            "(monostereo.products.dem.sample_grid)"
        )
    dv = np.isfinite(d)
    tv = np.isfinite(t)
    if nodata is not None:
        dv &= d != nodata
        tv &= t != nodata
    both = dv & tv
    n = int(both.sum())
    n_truth = int(tv.sum())
    out = {"fill_fraction": (n / n_truth) if n_truth else float("nan"), "n": n}
    if n == 0:
        out.update({k: float("nan") for k in ("rmse", "nmad", "p99", "mean", "median", "max_abs")})
        return out
    e = d[both] - t[both]
    med = float(np.median(e))
    out.update(
        rmse=float(np.sqrt(np.mean(e * e))),
        nmad=float(NMAD_FACTOR * np.median(np.abs(e - med))),
        p99=float(np.percentile(np.abs(e), 99)),
        mean=float(np.mean(e)),
        median=med,
        max_abs=float(np.max(np.abs(e))),
    )
    return out



# ----------------------------------------------------------------------------------------
# Geographic DEMs: planetocentric longitude / latitude in degrees, heights above the reference
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LonLatDem:
    """A DEM on a regular longitude/latitude grid of a body, heights above its reference surface.

    Attributes
    ----------
    dem : Dem
        Its grid is in DEGREES: ``x`` = east longitude, ``y`` = latitude (``GridSpec`` with
        ``x_min`` the western edge, ``y_max`` the northern edge, ``spacing`` in degrees);
        ``z`` the height (m) above :attr:`reference`'s surface, ``sigma`` its 1-sigma (m).
    reference : monostereo.planet.GeographicReference
        The 2D geographic CRS (``IAU_2015:30100`` Moon, ``IAU_2015:49900`` Mars,
        ``EPSG:4326`` Earth), its shape and latitude kind.
    body : monostereo.planet.Body
    lon_centre_deg : float
        Longitudes are in ``[lon_centre_deg - 180, lon_centre_deg + 180)``: a scene across
        the antimeridian keeps one contiguous grid (its edges may pass +-180).

    Convention: north-up, row 0 north, pixel is area (the module's), in degrees;
    geotransform ``Affine(s, 0, lon_min, 0, -s, lat_max)``.
    """

    dem: Dem
    reference: object
    body: object
    lon_centre_deg: float

    @property
    def crs(self):
        """The pyproj CRS of the grid (2D geographic, degrees)."""
        return self.reference.crs


def lonlat_spacing_deg(spacing_m: float, body, lat_deg: float = 0.0, *, shape: str = "sphere") -> float:
    """A square lon/lat cell size (deg) whose north-south side is about ``spacing_m`` at ``lat_deg``.

    The meridian arc of ``spacing_m`` (on the ``shape`` of ``body``, radius of curvature
    ``M = a (1 - e^2) / (1 - e^2 sin^2 lat)^1.5``) in degrees, rounded to a whole number of
    cells per degree with two significant digits, rounded down (PDS's MAP_RESOLUTION in
    pixels/degree): the cells are 0-10 % larger than ``spacing_m`` north-south, and
    ``cos(lat)`` times that east-west.

    Convention: ``lat_deg`` planetographic on the ellipsoid, planetocentric on the sphere.

    >>> from monostereo.planet import MOON
    >>> round(1 / lonlat_spacing_deg(500.0, MOON), 9)     # 500 m on the Moon = 60.6 cells/deg
    60.0
    """
    from monostereo.planet import get_body

    body = get_body(body)
    if not (np.isfinite(spacing_m) and spacing_m > 0):
        raise InputError(f"spacing_m = {spacing_m!r}: give the metric DEM spacing (m), > 0")
    if not (np.isfinite(lat_deg) and abs(lat_deg) <= 90):
        raise InputError(f"lat_deg = {lat_deg!r}: give a latitude in degrees in [-90, 90]")
    if shape == "sphere":
        m = body.sphere_radius_m
    elif shape == "ellipsoid":
        a, e2 = body.equatorial_radius_m, body.eccentricity_squared
        m = a * (1 - e2) / (1 - e2 * math.sin(math.radians(lat_deg)) ** 2) ** 1.5
    else:
        raise InputError(f"shape = {shape!r}: choose 'sphere' or 'ellipsoid'")
    per_degree = 1.0 / math.degrees(spacing_m / m)
    unit = 10.0 ** (math.floor(math.log10(per_degree)) - 1)
    per_degree = max(1, math.floor(per_degree / unit + 1e-9)) * unit
    return 1.0 / per_degree


def lonlat_points(xyz_fixed, body, *, lon_centre_deg: float | None = None) -> tuple[np.ndarray, float]:
    """Body-fixed points -> ``(N, 3)`` [east longitude (deg), latitude (deg), height (m)] and the centre.

    Latitude and height in the body's :func:`monostereo.planet.geographic_reference`
    (planetocentric, ``h = |r| - R`` on the IAU spheres of the Moon and Mars; geodetic on
    WGS 84 for the Earth). Longitudes are put into ``[centre - 180, centre + 180)``;
    the centre defaults to the points' circular mean longitude.

    Convention: body-fixed frame +Z north pole, +X prime meridian, metres.

    >>> from monostereo.planet import MOON
    >>> llh, c = lonlat_points([[-1737410.0, 1.0, 0.0], [-1737410.0, -1.0, 0.0]], MOON)
    >>> round(c, 6), llh[:, 0].round(6).tolist(), llh[:, 2].round(6).tolist()
    (180.0, [179.999967, 180.000033], [10.0, 10.0])
    """
    from monostereo.planet import geographic_from_fixed, get_body

    a = np.asarray(xyz_fixed, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
        raise InputError(f"points have shape {np.shape(xyz_fixed)}: expected (N, 3) body-fixed x y z in metres")
    lon, lat, h = geographic_from_fixed(a, get_body(body))
    if lon_centre_deg is None:
        r = np.radians(lon)
        lon_centre_deg = float(np.degrees(np.arctan2(np.mean(np.sin(r)), np.mean(np.cos(r)))))
    elif not np.isfinite(lon_centre_deg):
        raise InputError(f"lon_centre_deg = {lon_centre_deg!r}: give the scene's east longitude in degrees")
    c = 180.0 - float(np.mod(180.0 - float(lon_centre_deg), 360.0))  # in (-180, 180]
    lon = c + np.mod(lon - c + 180.0, 360.0) - 180.0
    return np.stack([lon, lat, h], axis=1), c


def grid_lonlat(
    lon_lat_h,
    body,
    *,
    lon_centre_deg: float,
    sigma_h=None,
    spacing_m: float | None = None,
    spacing_deg: float | None = None,
    lat_deg: float | None = None,
    fill_holes: int = 0,
    min_count: int = 1,
    slope_correction: bool = True,
) -> LonLatDem:
    """Grid points already in [lon (deg), lat (deg), h (m)] (from :func:`lonlat_points`) on a lon/lat grid.

    The same estimator as :func:`grid_points` (it is called on the degree coordinates):
    (weighted) mean height per cell, slope correction, counts, sigma, nodata, hole filling.

    Parameters
    ----------
    lon_lat_h : (N, 3) array
    body : Body or str
    lon_centre_deg : float
        The centre the longitudes were wrapped about (recorded in the result).
    sigma_h : (N,) array, optional
        1-sigma of each height (m).
    spacing_m, spacing_deg : float, optional
        The cell: ``spacing_deg`` as given, or :func:`lonlat_spacing_deg` of ``spacing_m``
        at ``lat_deg`` (default the points' median latitude), or (neither) derived from
        the point density as :meth:`GridSpec.from_points` does.
    fill_holes, min_count, slope_correction
        As :func:`grid_points`.

    Returns
    -------
    LonLatDem

    Convention: east longitude, latitude and grid in degrees, heights in m; row 0 north.
    """
    from monostereo.planet import geographic_reference, get_body

    body = get_body(body)
    ref = geographic_reference(body)
    llh = np.asarray(lon_lat_h, dtype=np.float64)
    if llh.ndim != 2 or llh.shape[1] != 3 or len(llh) == 0:
        raise InputError(f"points have shape {np.shape(lon_lat_h)}: expected (N, 3) lon (deg), lat (deg), h (m)")
    if spacing_deg is None and spacing_m is not None:
        lat = float(np.median(llh[:, 1])) if lat_deg is None else float(lat_deg)
        spacing_deg = lonlat_spacing_deg(spacing_m, body, lat, shape=ref.shape)
    elif spacing_deg is not None and not (np.isfinite(spacing_deg) and 0 < spacing_deg < 90):
        raise InputError(f"spacing_deg = {spacing_deg!r}: give a cell size in degrees, 0 < spacing < 90")
    grid = GridSpec.from_points(llh[:, :2], spacing_deg)
    dem = grid_points(llh, sigma_z=sigma_h, grid=grid, fill_holes=fill_holes, min_count=min_count,
                      slope_correction=slope_correction)
    return LonLatDem(dem, ref, body, float(lon_centre_deg))


def grid_lonlat_chunks(chunks, body, *, count: int, spacing_m: float, fill_holes: int = 0, step_px: float,
                       window_px: float) -> LonLatDem:
    """The lon/lat DEM of body-fixed points that come in chunks, with its random per-cell sigma:
    what :func:`lonlat_points`, :func:`grid_lonlat` (``sigma_h`` = the points' random sigma,
    floored at 1e-6 m) and :func:`lonlat_random_sigma` give for all the points at once, in the
    memory of the grid, one chunk and one float64 latitude per point (the exact median latitude
    that sets the spacing).

    ``chunks()`` returns a new iterator over ``(xyz_fixed (n, 3) m, sigma (n,) m)`` on every call
    (four passes: the mean longitude, the box, the DEM's sums, the sigma's sums); ``count``: the
    number of points. The longitudes' centre is the circular mean of sums chunk by chunk (the
    one-shot ``np.mean`` sums pairwise: the centre agrees to ~1e-14 deg); the per-cell sums are
    the one-shot ones, in the same order.

    Convention: as :func:`grid_points_lonlat` (body-fixed in, degrees of the body's
    :func:`monostereo.planet.geographic_reference` out, heights in m above its surface).
    """
    from monostereo.planet import geographic_from_fixed, geographic_reference, get_body

    body = get_body(body)
    ref = geographic_reference(body)
    lat = np.empty(int(count))
    ssin = scos = 0.0
    k = 0
    for xyz, _ in chunks():  # pass 1: the circular mean longitude, every latitude
        lon, la, _h = geographic_from_fixed(np.asarray(xyz, np.float64), body)
        r = np.radians(lon)
        ssin, scos = ssin + float(np.sum(np.sin(r))), scos + float(np.sum(np.cos(r)))
        lat[k:k + len(la)] = la
        k += len(la)
    if k != count or count == 0:
        raise InputError(f"{k} points in the chunks for count = {count}: give the number of points the chunks hold")
    c = 180.0 - float(np.mod(180.0 - float(np.degrees(np.arctan2(ssin / k, scos / k))), 360.0))  # in (-180, 180]
    spacing_deg = lonlat_spacing_deg(spacing_m, body, float(np.median(lat)), shape=ref.shape)
    del lat

    def llh_chunks():
        for xyz, sig in chunks():
            llh, _c = lonlat_points(xyz, body, lon_centre_deg=c)
            yield llh, np.asarray(sig, float)

    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for llh, _s in llh_chunks():  # pass 2: the box
        lo = np.minimum(lo, [llh[:, 0].min(), llh[:, 1].min()])
        hi = np.maximum(hi, [llh[:, 0].max(), llh[:, 1].max()])
    grid = GridSpec.from_bounds(lo[0], lo[1], hi[0], hi[1], spacing_deg)
    acc = DemAccumulator(grid, weighted=True)
    for llh, sig in llh_chunks():  # pass 3: the DEM's sums
        acc.add(llh, np.maximum(sig, 1e-6))
    dem = acc.dem(fill_holes=fill_holes)
    del acc
    cells = CellSigmaAccumulator(grid, dem.z.shape)
    for llh, sig in llh_chunks():  # pass 4: the random sigma's sums (weighted as the DEM)
        sig = np.asarray(sig, float)
        cells.add(llh, sig, 1.0 / np.maximum(sig, 1e-6) ** 2)
    return LonLatDem(cells.dem(dem, step_px=step_px, window_px=window_px), ref, body, c)


def grid_points_lonlat(
    xyz_fixed,
    body,
    *,
    sigma_h=None,
    spacing_m: float | None = None,
    spacing_deg: float | None = None,
    lon_centre_deg: float | None = None,
    lat_deg: float | None = None,
    fill_holes: int = 0,
    min_count: int = 1,
    slope_correction: bool = True,
) -> LonLatDem:
    """Grid body-fixed points (m) into a planetocentric lon/lat DEM of heights above the reference.

    :func:`lonlat_points` (longitude wrapped about ``lon_centre_deg``, default the points'
    mean) then :func:`grid_lonlat` (which uses :func:`grid_points`); see both.

    Convention: body-fixed input (m); output grid in degrees of the body's
    :func:`monostereo.planet.geographic_reference`, heights in m above its surface.

    >>> from monostereo.planet import MOON, ecef_from_lla
    >>> lat, lon = np.meshgrid(np.radians(np.linspace(-0.2, 0.2, 60)), np.radians(np.linspace(179.8, 180.2, 60)))
    >>> xyz = ecef_from_lla(lat.ravel(), lon.ravel(), 100.0, MOON, shape="sphere")
    >>> ll = grid_points_lonlat(xyz, MOON, spacing_m=1000.0)
    >>> ll.dem.grid.spacing == 1 / 30, ll.dem.grid.x_min, ll.crs.to_authority()
    (True, 179.8, ('IAU_2015', '30100'))
    >>> bool(np.allclose(ll.dem.z[ll.dem.valid], 100.0))
    True
    """
    llh, centre = lonlat_points(xyz_fixed, body, lon_centre_deg=lon_centre_deg)
    return grid_lonlat(llh, body, lon_centre_deg=centre, sigma_h=sigma_h, spacing_m=spacing_m,
                       spacing_deg=spacing_deg, lat_deg=lat_deg, fill_holes=fill_holes, min_count=min_count,
                       slope_correction=slope_correction)


def window_correlation(k: int, step_px: float, window_px: float) -> float:
    """Mean correlation of the errors of k x k matches ``step_px`` apart whose matching windows
    are ``window_px`` wide: ``(mean_ij max(0, 1 - |i - j| step / window))^2`` (two square windows
    share the fraction ``(1 - du/b)(1 - dv/b)`` of their pixels; the sub-pixel step of a window is
    its own, so errors of matches closer than a window are correlated by that overlap).

    The variance of the mean of the k^2 heights is ``sigma^2`` times this (1 for one match;
    ``1 / k^2`` for independent ones, ``step >= window``).

    >>> round(window_correlation(2, 1.0, 5.0), 4)   # 4 neighbouring matches, 5 px windows
    0.81
    >>> window_correlation(3, 5.0, 5.0) == 1 / 9
    True
    """
    k = max(int(k), 1)
    i = np.arange(k)
    lag = np.abs(i[:, None] - i[None, :]) * float(step_px) / float(window_px)
    return float(np.mean(np.maximum(0.0, 1.0 - lag)) ** 2)


def cell_random_sigma(grid: GridSpec, xy, sigma_z, shape, *, step_px: float, window_px: float,
                      weights=None) -> np.ndarray:
    """Per cell: the random sigma (m) of the (weighted) mean height of its points.

    ``sqrt(n sum(w^2 sigma_z^2) / sum(w)^2 * window_correlation(sqrt(n), step, window))`` for
    the n points in the cell with the ``weights`` w the DEM gave them (default equal: the mean
    of sigma_z^2): the averaging of the points in the cell, with the correlation of neighbouring
    dense matches through their shared matching window (:func:`window_correlation`). NaN for
    empty cells. The part every point shares (the pose / tilt) is not in it: it is a common
    bias, reported on its own. Chunk by chunk: :class:`CellSigmaAccumulator` (the same sums).

    Convention: ``xy`` (N, 2) product-frame x, y (m); cells as :class:`GridSpec`.
    """
    acc = CellSigmaAccumulator(grid, shape)
    acc.add(xy, sigma_z, weights)
    return acc.sigma(step_px=step_px, window_px=window_px)


class CellSigmaAccumulator:
    """The sums of :func:`cell_random_sigma` (per cell: the points, the sum of their weights and
    of weight^2 x sigma_z^2), added chunk by chunk in the order of the points: the same float64
    sums as one pass over all of them.

    A cell's height is the weighted mean of its points (:class:`DemAccumulator`, weights 1 /
    sigma_z^2 of their total sigma); its random variance is that of the weighted mean,
    ``n sum(w^2 sigma^2) / sum(w)^2`` times the window correlation of n neighbouring matches
    (:func:`window_correlation`): the mean of sigma^2 for equal weights, the harmonic mean for
    weights 1 / sigma^2, so matches the DEM weights down (a curved disparity map, a frame's edge,
    a poor left-right agreement) are not counted as if they weighed as much as the others.

    Convention: cells as :class:`GridSpec` (the cell of a point: its nearest cell centre).
    """

    def __init__(self, grid: GridSpec, shape):
        self.grid, self.shape = grid, (int(shape[0]), int(shape[1]))
        size = self.shape[0] * self.shape[1]
        self.n = np.zeros(size, np.int64)
        self.sw = np.zeros(size)
        self.sw2s2 = np.zeros(size)

    def add(self, xy, sigma_z, weights=None) -> None:
        """Add points ``xy`` (n, >=2) m with their random sigma ``sigma_z`` (n,) m and the weights
        (n,) the DEM gave them (default: equal)."""
        xy = np.asarray(xy, float)
        sz = np.asarray(sigma_z, float)
        w = np.ones(len(sz)) if weights is None else np.asarray(weights, float)
        col, row = self.grid.colrow_from_xy(xy[:, 0], xy[:, 1])
        col = np.floor(np.asarray(col) + 0.5).astype(np.int64)
        row = np.floor(np.asarray(row) + 0.5).astype(np.int64)
        h, wd = self.shape
        inside = (col >= 0) & (col < wd) & (row >= 0) & (row < h)
        wi = w[inside]
        _add_weighted_at(row[inside] * wd + col[inside], wi, wi * wi * sz[inside] ** 2, self.n, self.sw, self.sw2s2)

    def sigma(self, *, step_px: float, window_px: float) -> np.ndarray:
        """(H, W) the per-cell random sigma (m) of :func:`cell_random_sigma`; NaN for empty cells."""
        n = self.n
        k = np.rint(np.sqrt(np.maximum(n, 1))).astype(int)
        table = np.array([window_correlation(j, step_px, window_px) for j in range(int(k.max()) + 1)])
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.sqrt(n * self.sw2s2 / (self.sw * self.sw) * table[k])
        out[n == 0] = np.nan
        return out.reshape(self.shape)

    def dem(self, dem: "Dem", *, step_px: float, window_px: float) -> "Dem":
        """``dem`` with this per-cell random sigma, NaN where it has no height or was filled
        (as :func:`dem_random_sigma`)."""
        cell = self.sigma(step_px=step_px, window_px=window_px)
        cell[~np.isfinite(dem.z) | dem.filled] = np.nan
        return replace(dem, sigma=cell)


@numba.njit(cache=True)
def _add_weighted_at(idx, w, v, n, sw, sv):  # pragma: no cover - compiled
    """``n[idx] += 1; sw[idx] += w; sv[idx] += v`` point by point, in order (as ``np.bincount`` sums)."""
    for i in range(len(idx)):
        n[idx[i]] += 1
        sw[idx[i]] += w[i]
        sv[idx[i]] += v[i]


#: The matcher's extra sigma on slopes, in px per (px of parallax change per px) x window / 5:
#: fitted with ``match.dense.CURVATURE_GAIN`` on the fifteen fitted scenes of benchmarks/calibration.py
#: (SGBM + Lucas-Kanade, 5 px windows; ``benchmarks/calibration_fit.py``, docs/calibration.md; 1.0
#: before the curvature term, 0.4 before the refinement's false-match rule).
SLOPE_MATCH_GAIN = 0.26


def dem_slope(dem: "Dem") -> np.ndarray | None:
    """(H, W) the slope magnitude of the DEM (central differences, ``np.gradient``); None below 2 x 2 cells."""
    z = np.asarray(dem.z, float)
    if z.shape[0] < 2 or z.shape[1] < 2:
        return None
    gy, gx = np.gradient(z, dem.grid.spacing)
    return np.sqrt(gx**2 + gy**2)


def slope_match_factor(dem: "Dem", xy, base_to_depth, *, sigma_px: float, window_px: float,
                       slope=None) -> np.ndarray:
    """Per point: the factor by which slopes raise a dense match's sigma.

    A matching window of ``window_px`` on terrain of slope s seen with base/depth B/H has a
    parallax that changes by ``gamma = (B/H) s`` px per px across it; the windows of the two
    frames then differ by a shear the matcher does not model, which adds ``k gamma b / 5`` px
    (k = ``SLOPE_MATCH_GAIN``, 0.26) to the flat-ground sigma ``sigma_px``:
    ``factor = sqrt(1 + (k gamma b / 5 / sigma_px)^2)`` (1 on flat ground). The slope is that
    of the gridded DEM (central differences) at the point's cell.

    Convention: ``xy`` (N, >=2) product-frame x, y (m); ``base_to_depth`` (N,) = |S2 - S1| / depth.

    >>> x, y = np.meshgrid(np.arange(0.0, 100.0, 2.0), np.arange(0.0, 100.0, 2.0))
    >>> ramp = grid_points(np.stack([x.ravel(), y.ravel(), 0.2 * x.ravel()], -1), spacing=10.0)
    >>> slope_match_factor(ramp, np.array([[50.0, 50.0]]), np.array([0.5]), sigma_px=0.1, window_px=5).round(3).tolist()
    [1.033]
    """
    z = np.asarray(dem.z, float)
    xy = np.asarray(xy, float)
    slope = dem_slope(dem) if slope is None else slope
    if slope is None:
        return np.ones(len(xy))
    col, row = dem.grid.colrow_from_xy(xy[:, 0], xy[:, 1])
    col = np.clip(np.floor(np.asarray(col) + 0.5).astype(np.int64), 0, z.shape[1] - 1)
    row = np.clip(np.floor(np.asarray(row) + 0.5).astype(np.int64), 0, z.shape[0] - 1)
    s = slope[row, col]
    s = np.where(np.isfinite(s), s, 0.0)
    extra = SLOPE_MATCH_GAIN * np.asarray(base_to_depth, float) * s * float(window_px) / 5.0
    return np.sqrt(1.0 + (extra / float(sigma_px)) ** 2)


#: The (row, col) of the 6 stored elements of a symmetric 3 x 3 covariance: xx, xy, xz, yy, yz, zz.
_UPPER = (np.array([0, 0, 0, 1, 1, 2]), np.array([0, 1, 2, 1, 2, 2]))


def covariance_upper(covariance) -> np.ndarray:
    """(N, 6) the upper triangles (xx, xy, xz, yy, yz, zz) of (N, 3, 3) symmetric covariances, in
    their dtype: 2/3 of the bytes, the same values (:func:`covariance_full` gives them back).

    >>> c = np.array([[[1.0, 2, 3], [2, 4, 5], [3, 5, 6]]])
    >>> covariance_upper(c).tolist(), bool((covariance_full(covariance_upper(c)) == c).all())
    ([[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]], True)
    """
    c = np.asarray(covariance)
    if c.ndim != 3 or c.shape[1:] != (3, 3):
        raise InputError(f"covariance has shape {c.shape}: expected (N, 3, 3)")
    return np.ascontiguousarray(c[:, _UPPER[0], _UPPER[1]])


def covariance_full(covariance) -> np.ndarray:
    """(N, 3, 3) symmetric covariances from their (N, 6) upper triangles (:func:`covariance_upper`);
    (N, 3, 3) input is returned as it is."""
    c = np.asarray(covariance)
    if c.ndim == 3 and c.shape[1:] == (3, 3):
        return c
    if c.ndim != 2 or c.shape[1] != 6:
        raise InputError(f"covariance has shape {c.shape}: expected (N, 6) upper triangles or (N, 3, 3)")
    full = np.empty((len(c), 3, 3), c.dtype)
    full[:, _UPPER[0], _UPPER[1]] = c
    full[:, _UPPER[1], _UPPER[0]] = c
    return full


def axis_sigmas(covariance, R_object_from_local) -> tuple[np.ndarray, np.ndarray]:
    """``(sigma_xyz (N, 3), sigma_z (N,))`` m of (N, 3, 3) (or (N, 6) upper-triangle,
    :func:`covariance_upper`) object-frame point covariances along
    the product axes: the diagonal of ``R^T C R`` (nothing uses the rest).

    ``var_i = sum_jk R_ji R_ki C_jk``, one (N, 9) x (9, 3) product in float32 (7 digits are
    plenty for sigmas), then in float64 ``sigma_xyz = sqrt(|v|)`` where ``v >= 0`` (NaN
    elsewhere) and ``sigma_z = sqrt(max(v_z, 0))``.

    Convention: columns of ``R_object_from_local`` = the product axes (x, y, z up) in object
    coordinates (:class:`monostereo.planet.product_frame.ProductFrame`).

    >>> s, sz = axis_sigmas(np.diag([4.0, 9.0, 16.0])[None], np.eye(3))
    >>> s.tolist(), sz.tolist()
    ([[2.0, 3.0, 4.0]], [4.0])
    """
    R = np.asarray(R_object_from_local, float)
    weights = (R[:, None, :] * R[None, :, :]).reshape(9, 3)
    return _axis_sigmas_kernel(np.ascontiguousarray(covariance_full(covariance).reshape(-1, 9), np.float32),
                               np.ascontiguousarray(weights, np.float32))


@numba.njit(cache=True)
def _axis_sigmas_kernel(cov9, weights):  # pragma: no cover - compiled
    """The loop of :func:`axis_sigmas`: one pass instead of four array operations (0.5 s ->
    0.03 s for 2.7 M points)."""
    n = cov9.shape[0]
    sig = np.empty((n, 3))
    sz = np.empty(n)
    zero = np.float32(0.0)
    for i in range(n):
        for j in range(3):
            s = zero
            for q in range(9):
                s += cov9[i, q] * weights[q, j]
            v = np.float64(s + zero)
            sig[i, j] = np.sqrt(abs(v)) if v >= 0 else np.nan
            if j == 2:
                sz[i] = np.sqrt(v) if v > 0 else (0.0 if v <= 0 else np.nan)
    return sig, sz


def point_random_sigma(dem: "Dem", xyz, sigma_z, shared_variance, base_to_depth, *, sigma_px: float,
                       window_px: float, slope=None) -> np.ndarray:
    """The points' random height sigma (m) of :func:`dem_random_sigma`: ``sigma_z`` (m, the
    total) without the ``shared_variance`` (m^2), raised on slopes (:func:`slope_match_factor`).
    Point by point: chunks of the points give the same values. ``slope``: :func:`dem_slope` of
    ``dem``, computed once for many chunks (default: here)."""
    sigma_z = np.asarray(sigma_z, dtype=float)
    sigma_random = np.sqrt(np.maximum(sigma_z**2 - np.asarray(shared_variance, dtype=float), 0.0))
    # slopes: a window of b px on terrain whose parallax changes by gamma px per px (gamma = B/H x
    # slope) is matched with an extra error of ~ gamma b / 5 px
    return sigma_random * slope_match_factor(dem, xyz, base_to_depth, sigma_px=sigma_px, window_px=window_px,
                                             slope=slope)


def dem_random_sigma(dem: "Dem", xyz, sigma_z, shared_variance, base_to_depth, *, sigma_px: float,
                     window_px: float, step_px: float) -> tuple["Dem", np.ndarray]:
    """The DEM with its per-cell random sigma, and the points' random sigma (m).

    A point's random height sigma is what is left of ``sigma_z`` (m, its total) once the
    ``shared_variance`` (m^2, the pose part common to all points) is taken out, raised on slopes
    (:func:`slope_match_factor`, with ``base_to_depth`` B / depth per point); a cell's sigma is
    that of the mean of its points (:func:`cell_random_sigma`), NaN where the DEM has no height
    or was filled. ``xyz`` (N, 3) are the points in the product frame (m).
    """
    sigma_random = point_random_sigma(dem, xyz, sigma_z, shared_variance, base_to_depth, sigma_px=sigma_px,
                                      window_px=window_px)
    acc = CellSigmaAccumulator(dem.grid, dem.z.shape)
    acc.add(xyz, sigma_random, 1.0 / np.maximum(np.asarray(sigma_z, float), 1e-6) ** 2)  # the DEM's weights
    return acc.dem(dem, step_px=step_px, window_px=window_px), sigma_random


def dem_precision_figures(sigma, shared_variance, *, shared_rms: float | None = None) -> dict[str, float]:
    """The predicted precision of a DEM (m): ``predicted_sigma_z_m`` (median over the cells of
    the random per-cell ``sigma``), ``predicted_sigma_z_rms_m`` (their RMS) and
    ``predicted_systematic_sigma_z_m`` (RMS over the points of the shared part, the square
    root of the mean ``shared_variance``, m^2, or ``shared_rms`` (m) when the points came in
    chunks, :class:`monostereo.budget.shared.SharedSums`); NaN where there is nothing to average.

    >>> f = dem_precision_figures(np.array([[1.0, 3.0], [np.nan, 2.0]]), np.array([4.0, 4.0]))
    >>> f["predicted_sigma_z_m"], round(f["predicted_sigma_z_rms_m"], 6), f["predicted_systematic_sigma_z_m"]
    (2.0, 2.160247, 2.0)
    """
    shared_var = np.asarray(shared_variance, float)
    valid = np.asarray(sigma)[np.isfinite(sigma)]
    nan = float("nan")
    systematic = float(np.sqrt(np.mean(shared_var))) if len(shared_var) else nan
    return {"predicted_sigma_z_m": float(np.median(valid)) if valid.size else nan,
            "predicted_systematic_sigma_z_m": systematic if shared_rms is None else float(shared_rms),
            "predicted_sigma_z_rms_m": float(np.sqrt(np.mean(valid**2))) if valid.size else nan}


def lonlat_random_sigma(ll: "LonLatDem", llh, sigma_z, *, step_px: float, window_px: float) -> "LonLatDem":
    """The lon/lat DEM ``ll`` of the points ``llh`` (:func:`lonlat_points`) with the random
    per-cell sigma of :func:`cell_random_sigma` (as a product-frame DEM's, from the points'
    random ``sigma_z``, m), NaN where the DEM has no height or was filled."""
    sigma_z = np.asarray(sigma_z, float)
    corr = cell_random_sigma(ll.dem.grid, llh, sigma_z, ll.dem.z.shape, step_px=step_px, window_px=window_px,
                             weights=1.0 / np.maximum(sigma_z, 1e-6) ** 2)  # the weights of grid_lonlat's DEM
    corr[~np.isfinite(ll.dem.z) | ll.dem.filled] = np.nan
    return replace(ll, dem=replace(ll.dem, sigma=corr))
