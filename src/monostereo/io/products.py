"""Product files: DEM, sigma, count, orthoimage and hillshade rasters; the one DEM reader.

The products layer computes grids and images as arrays (:mod:`monostereo.products`); this
module is where they become files (tiled, DEFLATE-compressed Cloud-Optimized GeoTIFFs with
overviews, written atomically by windows through :func:`monostereo.io.raster.write_cog`; PNGs)
and where a DEM file becomes a grid.

Convention: north-up rasters (row 0 north, x east), heights z up (m), geotransform
``Affine(s, 0, x_min, 0, -s, y_max)``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from monostereo.errors import ConfigError, DataError, InputError
from monostereo.io.atomic import atomic_path
from monostereo.io.raster import DEFAULT_NODATA, read_raster, write_cog
from monostereo.products.dem import Dem, GridSpec, LonLatDem
from monostereo.products.hillshade import _check, hillshade, hillshade_figure

__all__ = [
    "DemRaster",
    "read_dem",
    "write_dem",
    "write_dem_products",
    "write_lonlat_dem_products",
    "write_orthoimage",
    "write_hillshade_png",
]


@dataclass(frozen=True, eq=False)
class DemRaster:
    """A DEM read from a file.

    Attributes
    ----------
    z : ndarray (H, W) float64
        Heights (m), north-up (row 0 north), NaN where the file has no data.
    grid : GridSpec or None
        The cell grid of a georeferenced raster (None for a ``.npz`` or a raster without
        geotransform).
    crs : rasterio CRS or None
        The raster's CRS.
    spacing_m : float or None
        The cell size in metres when the file says it (a projected CRS in metres with square
        cells, or a ``spacing_m`` key of a ``.npz``); None otherwise.
    """

    z: np.ndarray
    grid: GridSpec | None
    crs: object
    spacing_m: float | None


def read_dem(path: str | os.PathLike, *, bounds=None, georeferenced: bool = False) -> DemRaster:
    """Read a DEM: any raster GDAL reads (band 1), or a ``.npz`` with an ``elevation`` array.

    Parameters
    ----------
    path : str or PathLike
        A GeoTIFF (or any GDAL raster), or ``.npz`` in matplotlib's ``jacksboro_fault_dem.npz``
        layout (``elevation``, row 0 north; optional ``spacing_m``).
    bounds : tuple, optional, keyword-only
        (x_min, y_min, x_max, y_max) in the raster's CRS: only the part covering them, 2 cells
        wider (enough to resample onto a grid inside them).
    georeferenced : bool, keyword-only
        Require a geotransform (a DEM to compare against); a DataError otherwise.

    Returns
    -------
    DemRaster
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"DEM file {str(path)!r} does not exist: give an existing GeoTIFF or .npz")
    if path.suffix.lower() == ".npz":
        if georeferenced or bounds is not None:
            raise DataError(f"{str(path)!r} is a .npz without georeference: give a GeoTIFF DEM")
        with np.load(path) as data:
            if "elevation" not in data:
                raise ConfigError(f"DEM {str(path)!r} has no 'elevation' array (keys: {sorted(data.keys())}): "
                                  "store the heights under 'elevation'")
            z = np.asarray(data["elevation"], dtype=float)
            spacing = float(data["spacing_m"]) if "spacing_m" in data else None
        return DemRaster(z=z, grid=None, crs=None, spacing_m=spacing)
    try:
        r = read_raster(path, band=1, bounds=bounds)
    except DataError as exc:
        raise ConfigError(f"cannot read DEM {str(path)!r}: {exc}; give a GeoTIFF or .npz") from exc
    z = r.data.astype(np.float64)
    z[~r.valid] = np.nan
    t = r.transform
    if t is None:
        if georeferenced:
            raise DataError(f"{str(path)!r} has no geotransform: a DEM must be georeferenced (write it with write_dem)")
        return DemRaster(z=z, grid=None, crs=r.crs, spacing_m=None)
    if t.e > 0:  # south-up raster: make it north-up
        z = z[::-1]
        from affine import Affine

        t = Affine(t.a, t.b, t.c, t.d, -t.e, t.f + t.e * z.shape[0])
    spacing = None
    crs = r.crs
    if crs is not None and crs.is_projected and abs(abs(t.a) - abs(t.e)) < 1e-9 * abs(t.a):
        axes = crs.axis_info
        spacing = abs(t.a) * (axes[0].unit_conversion_factor if axes else 1.0)
    return DemRaster(z=z, grid=GridSpec.from_transform(t, z.shape), crs=crs, spacing_m=spacing)


def write_dem(path: str | os.PathLike, dem: Dem, *, crs, nodata: float | None = None, dtype: str = "float32") -> Path:
    """Write the heights of a DEM as a tiled, DEFLATE-compressed Cloud-Optimized GeoTIFF with overviews, atomically.

    Parameters
    ----------
    path : str or PathLike
    dem : Dem
    crs : pyproj.CRS, rasterio CRS, WKT or code
        The CRS of the grid: ``monostereo.planet.local_tangent_crs(frame)`` for the product frame, or
        :func:`monostereo.io.raster.local_engineering_crs` for another local frame.
    nodata : float, optional
        Default :data:`monostereo.io.raster.DEFAULT_NODATA` (-32768).
    dtype : {"float32", "float64"}
        float32 (default) resolves 1 mm up to heights of about 16 km.

    Convention: heights z up (m); geotransform ``Affine(s, 0, x_min, 0, -s, y_max)``.
    """
    return write_cog(
        path,
        dem.z,
        dem.grid.transform,
        crs,
        DEFAULT_NODATA if nodata is None else nodata,
        dtype=dtype,
        band_descriptions=["height z up (m)"],
        units="metre",
        tags={"MONOSTEREO_PRODUCT": "dem", "MONOSTEREO_WEIGHTED": str(dem.weighted)},
    )


def write_dem_products(
    out_dir: str | os.PathLike, dem: Dem, *, crs, stem: str = "dem", nodata: float | None = None
) -> dict[str, Path]:
    """Write ``<stem>.tif`` (height), ``<stem>_sigma.tif`` (1-sigma, m) and ``<stem>_count.tif``.

    Returns ``{"dem": path, "sigma": path, "count": path}``. All share grid, CRS and
    nodata (the count raster, int32, has no nodata: 0 means no point).
    """
    out = Path(out_dir)
    nd = DEFAULT_NODATA if nodata is None else nodata
    paths = {"dem": write_dem(out / f"{stem}.tif", dem, crs=crs, nodata=nd)}
    paths["sigma"] = write_cog(
        out / f"{stem}_sigma.tif",
        dem.sigma,
        dem.grid.transform,
        crs,
        nd,
        dtype="float32",
        band_descriptions=["1-sigma of the cell height (m)"],
        units="metre",
        tags={"MONOSTEREO_PRODUCT": "dem_sigma"},
    )
    paths["count"] = write_cog(
        out / f"{stem}_count.tif",
        dem.count,
        dem.grid.transform,
        crs,
        None,
        dtype="int32",
        band_descriptions=["points per cell"],
        tags={"MONOSTEREO_PRODUCT": "dem_count"},
    )
    return paths


def write_lonlat_dem_products(
    out_dir: str | os.PathLike, ll: LonLatDem, *, stem: str = "dem_lonlat", nodata: float | None = None
) -> dict[str, Path]:
    """Write ``<stem>.tif`` (height above the reference, m) and ``<stem>_sigma.tif`` (1-sigma, m).

    Tiled, DEFLATE-compressed float32 COGs with overviews (:func:`monostereo.io.raster.write_cog`),
    atomically, with the body's geographic CRS (WKT, also in the tag ``MONOSTEREO_CRS_WKT``),
    the geotransform in degrees and nodata (default -32768). Returns
    ``{"dem_lonlat": path, "dem_lonlat_sigma": path}`` (keys follow ``stem``).

    Convention: ``Affine(s, 0, lon_min, 0, -s, lat_max)``, s in degrees; east longitude.
    """
    if not isinstance(ll, LonLatDem):
        raise InputError(f"ll is a {type(ll).__name__}: give the LonLatDem of grid_points_lonlat")
    out = Path(out_dir)
    nd = DEFAULT_NODATA if nodata is None else nodata
    ref = ll.reference
    tags = {
        "MONOSTEREO_BODY": ll.body.name,
        "MONOSTEREO_REFERENCE": ref.description,
        "MONOSTEREO_LATITUDE": ref.latitude,
        "MONOSTEREO_LON_CENTRE_DEG": repr(ll.lon_centre_deg),
    }
    d = ll.dem
    paths = {
        stem: write_cog(
            out / f"{stem}.tif", d.z, d.grid.transform, ref.crs, nd, dtype="float32",
            band_descriptions=[ref.description], units="metre",
            tags={"MONOSTEREO_PRODUCT": "dem_lonlat", "MONOSTEREO_WEIGHTED": str(d.weighted), **tags},
        )
    }
    paths[f"{stem}_sigma"] = write_cog(
        out / f"{stem}_sigma.tif", d.sigma, d.grid.transform, ref.crs, nd, dtype="float32",
        band_descriptions=["1-sigma of the cell height (m)"], units="metre",
        tags={"MONOSTEREO_PRODUCT": "dem_lonlat_sigma", **tags},
    )
    return paths


def write_orthoimage(
    path: str | os.PathLike, ortho: np.ndarray, grid: GridSpec, *, crs, nodata: float | None = None
) -> Path:
    """Write an orthoimage (float32, NaN -> nodata) as a tiled, compressed COG with overviews, atomically."""
    return write_cog(
        path,
        ortho,
        grid.transform,
        crs,
        DEFAULT_NODATA if nodata is None else nodata,
        dtype="float32",
        band_descriptions=["orthoimage (frame grey values)"],
        tags={"MONOSTEREO_PRODUCT": "orthoimage"},
    )


def write_hillshade_png(
    path: str | os.PathLike,
    z,
    spacing: float,
    *,
    azimuth_deg: float = 315.0,
    altitude_deg: float = 45.0,
    vertical_exaggeration: float = 1.0,
    colour_bar: bool = False,
    scale_bar: bool = False,
    title: str | None = None,
    grid=None,
    dpi: int = 100,
) -> Path:
    """Write a hillshade PNG atomically.

    Without ``colour_bar`` and ``scale_bar``: a pixel-exact RGBA PNG, one pixel per DEM cell,
    grey shading, nodata transparent. With either: a matplotlib figure of the shading
    blended with a terrain colour map of height, a colour bar of height (m) and/or a scale
    bar, axes in km of the grid.

    Parameters
    ----------
    path : str or PathLike
        The ``.png``.
    z, spacing, azimuth_deg, altitude_deg, vertical_exaggeration
        As :func:`hillshade`.
    colour_bar, scale_bar : bool
        Draw a colour bar of height / a scale bar.
    title : str, optional
        Figure title (figure mode).
    grid : GridSpec, optional
        Label the axes with the grid's coordinates (figure mode).
    dpi : int
        Figure resolution (figure mode).

    Returns
    -------
    Path
    """
    import matplotlib.image as mimage  # matplotlib loads only when a hillshade is written

    z = _check(z, spacing)
    shade = hillshade(
        z, spacing, azimuth_deg=azimuth_deg, altitude_deg=altitude_deg, vertical_exaggeration=vertical_exaggeration
    )
    p = Path(path)
    if not (colour_bar or scale_bar or title):
        rgba = np.empty(z.shape + (4,), dtype=np.uint8)
        g = np.clip(np.nan_to_num(shade, nan=0.0) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        rgba[..., 0] = rgba[..., 1] = rgba[..., 2] = g
        rgba[..., 3] = np.where(np.isfinite(shade), 255, 0)
        with atomic_path(p) as tmp:
            # zlib level 1: ~4x faster than matplotlib's default (6) for a ~10 % larger file
            mimage.imsave(tmp, rgba, format="png", pil_kwargs={"compress_level": 1})
        return p
    fig = hillshade_figure(
        z,
        spacing,
        shade=shade,
        colour_bar=colour_bar,
        scale_bar=scale_bar,
        title=title,
        grid=grid,
    )
    with atomic_path(p) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return p


