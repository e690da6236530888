"""Terrain of a simulated scene: a height field on a body, in a local tangent frame.

The surface is a regular grid of heights ``z_up`` in the product frame (a
:class:`monostereo.planet.LocalTangentFrame`: x east, y north, z up, origin on the reference
surface), bilinear between samples, with the curvature of the body baked into the samples.
The rendered surface is therefore exactly the truth DEM.

Convention:
    * Product (local) frame: x east, y north, z up (m); ``fixed = origin_fixed +
      R_fixed_from_local @ local``.
    * Grid: sample ``heights[i, j]`` is at ``x = x0 + j * spacing``, ``y = y0 + i * spacing``:
      rows run SOUTH to NORTH (row index grows with y). Rasters on disk (GeoTIFF, .npz DEMs,
      images) are north-up (row 0 is the northern edge); :func:`monostereo.io.products.read_dem` returns them as on
      disk and :func:`terrain_from_dem` flips them.
    * Curvature: a DEM height ``h`` (m above a sphere of radius ``Rc = |origin_fixed|``,
      measured along the radius) at local ``(x, y)`` becomes
      ``z_up = sqrt((Rc + h)^2 - x^2 - y^2) - Rc``.
    * Sun direction: unit vector towards the sun in the product frame, from elevation above
      the local horizontal and azimuth clockwise from north (radians).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from monostereo.errors import ConfigError, DataError, InputError
from monostereo.simulate.raycast import HEIGHT_FIELD, RaySurface, block_bounds

__all__ = [
    "Terrain",
    "terrain_from_dem",
    "fill_nodata",
    "jacksboro_dem",
    "moon_albedo",
    "sun_direction",
]

@dataclass(frozen=True, eq=False)
class Terrain:
    """A bilinear height field ``z_up(x, y)`` with an albedo map, in a local tangent frame.

    Parameters
    ----------
    frame : LocalTangentFrame
        The product frame; only ``R_fixed_from_local`` (3, 3) and ``origin_fixed`` (3,) (m)
        are used here.
    x0, y0 : float
        Local coordinates (m) of sample ``[0, 0]`` (the south-west corner).
    spacing : float
        Grid spacing (m), the same along x and y.
    heights : (H, W) array
        ``z_up`` (m) of the samples in the product frame, curvature included.
    albedo : (H, W) array
        Lambertian albedo (dimensionless, >= 0) at the samples, bilinear in between.

    Convention: product frame x east, y north, z up; ``heights[i, j]`` at
    ``(x0 + j spacing, y0 + i spacing)``, rows south to north.
    """

    frame: object
    x0: float
    y0: float
    spacing: float
    heights: np.ndarray
    albedo: np.ndarray

    def __post_init__(self):
        h = np.ascontiguousarray(self.heights, dtype=np.float64)
        a = np.ascontiguousarray(self.albedo, dtype=np.float64)
        if h.ndim != 2 or h.shape[0] < 2 or h.shape[1] < 2:
            raise InputError(f"terrain heights have shape {h.shape}: expected (H, W) with H, W >= 2")
        if a.shape != h.shape:
            raise InputError(f"albedo shape {a.shape} differs from heights shape {h.shape}: resample it to the grid")
        if not np.all(np.isfinite(h)):
            raise DataError("terrain heights contain NaN or inf (DEM voids): fill them before building the terrain")
        if not np.all(np.isfinite(a)) or np.any(a < 0):
            raise InputError("albedo contains NaN, inf or negative values: give albedo >= 0")
        if not (np.isfinite(self.spacing) and self.spacing > 0):
            raise InputError(f"terrain spacing = {self.spacing!r} m: expected a positive number of metres")
        for name in ("x0", "y0"):
            if not np.isfinite(getattr(self, name)):
                raise InputError(f"terrain {name} = {getattr(self, name)!r}: expected a finite number (m)")
        for attr in ("R_fixed_from_local", "origin_fixed"):
            if not hasattr(self.frame, attr):
                raise InputError(f"terrain frame {self.frame!r} has no {attr}: give a LocalTangentFrame")
        h.setflags(write=False)
        a.setflags(write=False)
        object.__setattr__(self, "heights", h)
        object.__setattr__(self, "albedo", a)
        object.__setattr__(self, "spacing", float(self.spacing))
        object.__setattr__(self, "x0", float(self.x0))
        object.__setattr__(self, "y0", float(self.y0))

    # ------------------------------------------------------------------ geometry
    @functools.cached_property
    def ray_surface(self) -> RaySurface:
        """The height field as the ray caster takes it (:data:`~monostereo.simulate.raycast.HEIGHT_FIELD`;
        block min/max heights computed once per terrain). Convention: product frame."""
        h = self.heights
        bmin, bmax = block_bounds(h)
        return RaySurface(HEIGHT_FIELD, np.array([self.x0, self.y0, self.spacing, float(h.min()), float(h.max())]),
                          (h, self.albedo, bmin, bmax))

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the sample grid."""
        return self.heights.shape

    @property
    def x_range(self) -> tuple[float, float]:
        """Local x (m) of the first and last column."""
        return self.x0, self.x0 + (self.shape[1] - 1) * self.spacing

    @property
    def y_range(self) -> tuple[float, float]:
        """Local y (m) of the first (southern) and last (northern) row."""
        return self.y0, self.y0 + (self.shape[0] - 1) * self.spacing

    @property
    def R_fixed_from_local(self) -> np.ndarray:
        """Rotation body-fixed <- product frame. Convention: active, v_fixed = R v_local."""
        return np.asarray(self.frame.R_fixed_from_local, dtype=float)

    @property
    def origin_fixed(self) -> np.ndarray:
        """Origin of the product frame in the body-fixed frame (m)."""
        return np.asarray(self.frame.origin_fixed, dtype=float)

    def local_from_fixed(self, xyz) -> np.ndarray:
        """Body-fixed points (..., 3) (m) -> product frame (m)."""
        return (np.asarray(xyz, dtype=float) - self.origin_fixed) @ self.R_fixed_from_local

    def fixed_from_local(self, xyz) -> np.ndarray:
        """Product-frame points (..., 3) (m) -> body-fixed (m)."""
        return np.asarray(xyz, dtype=float) @ self.R_fixed_from_local.T + self.origin_fixed

    def _grid_coords(self, x, y):
        gx = (np.asarray(x, dtype=float) - self.x0) / self.spacing
        gy = (np.asarray(y, dtype=float) - self.y0) / self.spacing
        rows, cols = self.shape
        if np.any((gx < -1e-9) | (gx > cols - 1 + 1e-9) | (gy < -1e-9) | (gy > rows - 1 + 1e-9)):
            raise InputError(
                f"points outside the terrain grid x {self.x_range} m, y {self.y_range} m: "
                "sample only inside the terrain"
            )
        return np.clip(gx, 0, cols - 1), np.clip(gy, 0, rows - 1)

    def _bilinear(self, grid, x, y):
        gx, gy = self._grid_coords(x, y)
        rows, cols = self.shape
        j = np.minimum(np.floor(gx).astype(int), cols - 2)
        i = np.minimum(np.floor(gy).astype(int), rows - 2)
        u, v = gx - j, gy - i
        return (
            grid[i, j] * (1 - u) * (1 - v)
            + grid[i, j + 1] * u * (1 - v)
            + grid[i + 1, j] * (1 - u) * v
            + grid[i + 1, j + 1] * u * v
        )

    def height_at(self, x, y) -> np.ndarray:
        """``z_up`` (m) of the surface at local ``(x, y)`` (m), bilinear between samples."""
        return self._bilinear(self.heights, x, y)

    def albedo_at(self, x, y) -> np.ndarray:
        """Albedo at local ``(x, y)`` (m), bilinear between samples."""
        return self._bilinear(self.albedo, x, y)

    def surface_points(self, x, y) -> np.ndarray:
        """Local points ``(x, y, z_up(x, y))`` (..., 3) on the surface (m)."""
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        return np.stack([x, y, self.height_at(x, y)], axis=-1)

    def with_albedo(self, albedo) -> "Terrain":
        """The same surface with another albedo map."""
        return Terrain(self.frame, self.x0, self.y0, self.spacing, self.heights, albedo)

    def north_up(self) -> tuple[np.ndarray, tuple[float, float, float, float, float, float]]:
        """Heights as a north-up raster and its affine transform (GDAL order).

        Returns ``(array, (a, b, c, d, e, f))`` with ``x = c + a (col + 0.5)``,
        ``y = f + e (row + 0.5)`` at pixel centres (PixelIsArea), so that pixel centres are
        exactly the samples. Convention: product frame x east, y north (m).
        """
        s = self.spacing
        top = self.y_range[1]
        return self.heights[::-1].copy(), (s, 0.0, self.x0 - s / 2, 0.0, -s, top + s / 2)


def terrain_from_dem(
    frame,
    dem_h,
    *,
    spacing: float,
    albedo,
    x0: float | None = None,
    y0: float | None = None,
) -> Terrain:
    """Build a :class:`Terrain` from a north-up DEM of heights above the reference sphere.

    Parameters
    ----------
    frame : LocalTangentFrame
        The product frame.
    dem_h : (H, W) array
        Heights (m) above the sphere of radius ``|origin_fixed|`` along the radius, north-up
        (row 0 is the northern edge), on a regular grid of ``spacing``.
    spacing : float
        Horizontal sample spacing on the body (m).
    albedo : (H, W) array
        North-up albedo, same grid.
    x0, y0 : float, optional
        Local coordinates (m) of the south-west sample; default: the grid is centred on the
        origin of the frame.

    Convention: the curvature is baked in as ``z_up = sqrt((Rc + h)^2 - x^2 - y^2) - Rc``;
    rows are flipped to run south to north (see the module docstring).
    """
    dem_h = np.asarray(dem_h, dtype=float)
    albedo = np.asarray(albedo, dtype=float)
    if dem_h.ndim != 2:
        raise InputError(f"DEM has shape {dem_h.shape}: expected a 2-D array")
    rows, cols = dem_h.shape
    if x0 is None:
        x0 = -(cols - 1) * spacing / 2
    if y0 is None:
        y0 = -(rows - 1) * spacing / 2
    rc = float(np.linalg.norm(np.asarray(frame.origin_fixed, dtype=float)))
    if not rc > 0:
        raise InputError("the frame origin is at the body centre: the curvature needs a radius > 0")
    x = x0 + spacing * np.arange(cols)
    y = y0 + spacing * np.arange(rows)
    rho2 = x[None, :] ** 2 + y[:, None] ** 2
    h = dem_h[::-1]
    r = rc + h
    if np.any(r * r <= rho2):
        raise ConfigError(
            f"terrain of {cols * spacing / 1e3:.1f} x {rows * spacing / 1e3:.1f} km does not fit on a body "
            f"of radius {rc / 1e3:.1f} km as a height field: reduce terrain.dem_spacing_m"
        )
    # sqrt((rc+h)^2 - rho2) - rc, written to avoid cancellation: (2 rc h + h^2 - rho2) / (sqrt(..) + rc)
    z = (2 * rc * h + h * h - rho2) / (np.sqrt(r * r - rho2) + rc)
    return Terrain(frame, x0, y0, spacing, z, albedo[::-1])


def fill_nodata(z: np.ndarray, path) -> np.ndarray:
    """Check a DEM array read from ``path`` (2-D, some valid heights) and fill NaN by the nearest valid sample."""
    if z.ndim != 2 or min(z.shape) < 2:
        raise ConfigError(f"DEM {str(path)!r} has shape {z.shape}: expected a 2-D grid of at least 2 x 2")
    bad = ~np.isfinite(z)
    if bad.all():
        raise ConfigError(f"DEM {str(path)!r} has no valid heights")
    if bad.any():
        from scipy import ndimage

        idx = ndimage.distance_transform_edt(bad, return_distances=False, return_indices=True)
        z = z[tuple(idx)]
    return z


def jacksboro_dem() -> np.ndarray:
    """The real SRTM 3" DEM shipped with matplotlib (344 x 403, m, north-up)."""
    from matplotlib import cbook

    with cbook.get_sample_data("jacksboro_fault_dem.npz") as data:  # an NpzFile: closed, not left to the GC
        return np.asarray(data["elevation"], dtype=float)


def moon_albedo(shape: tuple[int, int], *, source=None) -> np.ndarray:
    """An albedo map of ``shape`` from a real lunar image, mirrored-tiled at native resolution.

    Parameters
    ----------
    shape : (rows, cols)
    source : 2-D array, optional
        The image to tile (default scikit-image's ``moon.png``, 512 x 512, 8-bit); values are
        scaled to [0, 1] by its 8-bit range and stretched to the 1st-99th percentiles so the
        albedo spans 0.1-0.9.

    Tiling alternates mirrored copies, so the map has no seams.
    """
    if source is None:
        import skimage.data

        source = skimage.data.moon()
    img = np.asarray(source, dtype=float)
    if img.ndim == 3:
        img = img[..., :3].mean(axis=-1)
    lo, hi = np.percentile(img, [1, 99])
    if not hi > lo:
        raise DataError("the albedo image is constant: give an image with texture")
    img = 0.1 + 0.8 * np.clip((img - lo) / (hi - lo), 0, 1)
    rows, cols = shape
    tile = np.block([[img, img[:, ::-1]], [img[::-1], img[::-1, ::-1]]])
    reps = (-(-rows // tile.shape[0]), -(-cols // tile.shape[1]))
    return np.tile(tile, reps)[:rows, :cols].copy()


def sun_direction(elevation: float, azimuth: float) -> np.ndarray:
    """Unit vector towards the sun in the product frame (x east, y north, z up).

    Parameters
    ----------
    elevation : float
        Above the local horizontal (rad).
    azimuth : float
        Clockwise from north (rad): 0 north, pi/2 east.

    Convention: product frame ENU.

    >>> np.round(sun_direction(0.0, np.pi / 2), 12) + 0.0
    array([1., 0., 0.])
    """
    if not (np.isfinite(elevation) and np.isfinite(azimuth)):
        raise InputError(f"sun elevation {elevation!r} / azimuth {azimuth!r} must be finite (rad)")
    ce = np.cos(elevation)
    return np.array([ce * np.sin(azimuth), ce * np.cos(azimuth), np.sin(elevation)])
