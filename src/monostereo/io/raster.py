"""Rasters through GDAL (rasterio): read frames in any format, write GeoTIFF products.

Reading works for every format GDAL reads: PNG, TIFF/GeoTIFF, JPEG, and the planetary
formats PDS3 (``.lbl`` or an attached label ``.img``), PDS4 (the ``.xml`` label) and ISIS3
cubes (``.cub``/``.lbl``), 8-bit, 16-bit, 32-bit integer and floating point.

Writing is atomic (:mod:`monostereo.io.atomic`): a failed write leaves nothing behind.

Convention:
    * Arrays are ``(rows, cols)``, row 0 at the top of the image (north for a north-up
      grid); pixel ``(col, row)`` has its origin at the centre of the top-left pixel, as
      everywhere in monostereo.
    * A geotransform (``affine.Affine``) maps ``(col, row)`` of a pixel's *corner* to map
      coordinates (GDAL's "pixel is area"): the centre of pixel (col, row) is at
      ``transform * (col + 0.5, row + 0.5)``.
    * A north-up product grid of spacing ``s`` whose upper-left corner is ``(x_min, y_max)``
      has ``Affine(s, 0, x_min, 0, -s, y_max)``.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from monostereo.errors import DataError, InputError
from monostereo.io.atomic import atomic_path

__all__ = [
    "Raster",
    "GeoRaster",
    "read_raster",
    "read_image",
    "write_image",
    "write_geotiff",
    "write_cog",
    "GeoTiffStream",
    "read_geotiff",
    "as_pyproj_crs",
    "as_rasterio_crs",
    "local_engineering_crs",
    "conventional_frame_crs",
    "CRS_WKT_TAG",
    "DEFAULT_NODATA",
]

#: GeoTIFF metadata tag holding the full WKT2 of the CRS (GeoTIFF keys cannot hold every CRS,
#: e.g. a local engineering frame keeps only its name and units there).
CRS_WKT_TAG = "MONOSTEREO_CRS_WKT"

#: The nodata value of floating-point products (heights, sigmas, orthoimages).
DEFAULT_NODATA = -32768.0


# ----------------------------------------------------------------------------------------
# CRS helpers
# ----------------------------------------------------------------------------------------
def as_pyproj_crs(crs: Any):
    """A ``pyproj.CRS`` from a pyproj CRS, a rasterio CRS, a WKT string or a code.

    Parameters
    ----------
    crs : pyproj.CRS, rasterio.crs.CRS, str or None
        Anything ``pyproj.CRS.from_user_input`` understands: ``"IAU_2015:30100"``,
        ``"EPSG:4326"``, WKT1/WKT2, PROJ strings, or an object with ``to_wkt()``.

    Returns
    -------
    pyproj.CRS or None
        ``None`` when ``crs`` is ``None``.

    >>> as_pyproj_crs("IAU_2015:30100").name
    'Moon (2015) - Sphere / Ocentric'
    """
    if crs is None:
        return None
    import pyproj

    if isinstance(crs, pyproj.CRS):
        return crs
    try:
        if hasattr(crs, "to_wkt") and not isinstance(crs, str):
            return pyproj.CRS.from_wkt(crs.to_wkt())
        return pyproj.CRS.from_user_input(crs)
    except pyproj.exceptions.CRSError as exc:
        shown = crs if not isinstance(crs, str) or len(crs) < 120 else crs[:117] + "..."
        raise InputError(
            f"crs = {shown!r} is not a coordinate reference system PROJ understands ({exc}): "
            "give a pyproj.CRS, a WKT string or a code such as 'IAU_2015:30100'"
        ) from exc


def as_rasterio_crs(crs: Any):
    """A ``rasterio.crs.CRS`` from anything :func:`as_pyproj_crs` accepts (``None`` -> ``None``)."""
    p = as_pyproj_crs(crs)
    if p is None:
        return None
    from rasterio.crs import CRS

    return CRS.from_wkt(p.to_wkt())


def local_engineering_crs(
    name: str = "monostereo local frame",
    *,
    datum: str = "origin and axes as documented by the product",
    axis_names: tuple[str, str] = ("x", "y"),
    axis_directions: tuple[str, str] = ("east", "north"),
):
    """A 2D Cartesian engineering CRS in metres, for grids in a frame that is not a map CRS.

    Use it for a DEM gridded in the paper's conventional frame (origin at S1, X along the
    motion, Z up along the vertical at S1) or any other local frame. Describe the frame in
    ``name`` and ``datum``; the full WKT2 travels with the GeoTIFF in the
    :data:`CRS_WKT_TAG` metadata tag (the GeoTIFF keys themselves keep only the name).

    Convention: axes ``axis_names`` pointing ``axis_directions`` (WKT2 direction words such
    as ``east``, ``north``, ``forward``, ``starboard``, ``unspecified``), metres.

    >>> crs = local_engineering_crs("conventional frame of job A", axis_directions=("forward", "port"))
    >>> crs.type_name, crs.axis_info[0].unit_name
    ('Engineering CRS', 'metre')
    """
    import pyproj

    def q(s: str) -> str:
        return str(s).replace('"', "'")

    wkt = (
        f'ENGCRS["{q(name)}",EDATUM["{q(datum)}"],CS[Cartesian,2],'
        f'AXIS["{q(axis_names[0])}",{axis_directions[0]},ORDER[1],LENGTHUNIT["metre",1]],'
        f'AXIS["{q(axis_names[1])}",{axis_directions[1]},ORDER[2],LENGTHUNIT["metre",1]]]'
    )
    try:
        return pyproj.CRS.from_wkt(wkt)
    except pyproj.exceptions.CRSError as exc:
        raise InputError(
            f"axis_directions = {axis_directions!r} are not WKT2 axis directions ({exc}): "
            "use e.g. ('east', 'north') or ('forward', 'port')"
        ) from exc


def conventional_frame_crs(description: str = "origin at station S1"):
    """The engineering CRS of the paper's conventional frame, for grids made in that frame.

    Convention (paper §1): origin at the first station S1, X along the direction of motion,
    Z along the vertical at S1 (up, towards the camera), Y completing a right-handed frame
    (to the left of the motion: WKT2 direction ``port``); metres. A grid in it is "north-up"
    in Y: row 0 at the largest Y.

    >>> crs = conventional_frame_crs("job A")
    >>> [a.direction for a in crs.axis_info]
    ['forward', 'port']
    """
    return local_engineering_crs(
        f"monostereo conventional frame ({description})",
        datum="Gospodinov (2021) conventional frame: origin S1, X along the motion, Z up along the vertical at S1",
        axis_names=("X (along the motion)", "Y (left of the motion)"),
        axis_directions=("forward", "port"),
    )


# ----------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Raster:
    """One band of a raster file and what GDAL knows about it.

    Attributes
    ----------
    data : (H, W) ndarray
        The pixel values: the file's native dtype (``uint8``, ``uint16``, ``int16``,
        ``float32`` ...) as stored, or ``float32`` with NaN at nodata and the file's
        scale/offset applied when read with ``as_float=True``.
    valid : (H, W) bool ndarray
        True where the pixel holds data (GDAL's mask: not the nodata value, e.g. an ISIS3
        NULL; also not NaN for float data).
    path, driver : str
        The file and the GDAL driver that read it (``"PNG"``, ``"GTiff"``, ``"PDS"`` for
        PDS3, ``"PDS4"``, ``"ISIS3"``, ...).
    dtype : str
        The file's native data type (``"uint8"``, ``"uint16"``, ``"float32"``...), also when
        ``data`` was converted to float.
    nodata : float or None
        The file's nodata value, if any.
    band, band_count : int
        The band read (1-based) and the number of bands of the file.
    scale, offset : float
        The file's scaling: physical value = ``raw * scale + offset`` (1 and 0 for most).
    crs : pyproj.CRS or None
        The CRS, if the file is georeferenced.
    transform : affine.Affine or None
        The geotransform (pixel corner -> map), if the file is georeferenced.
    """

    data: np.ndarray = field(repr=False)
    valid: np.ndarray = field(repr=False)
    path: str
    driver: str
    dtype: str
    nodata: float | None
    band: int
    band_count: int
    scale: float = 1.0
    offset: float = 0.0
    crs: Any = None
    transform: Any = None
    tags: dict = field(default_factory=dict, repr=False)
    description: str | None = None

    @property
    def width(self) -> int:
        """Number of columns (pixels)."""
        return int(self.data.shape[1])

    @property
    def height(self) -> int:
        """Number of rows (pixels)."""
        return int(self.data.shape[0])

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels, as :class:`monostereo.geometry.camera.Camera` wants."""
        return self.width, self.height


def _file_crs(crs):
    """The CRS of a file as pyproj, or None when absent or not understood by PROJ."""
    if crs is None:
        return None
    try:
        return as_pyproj_crs(crs)
    except InputError:
        return None


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def check_png(path: str | os.PathLike) -> None:
    """Refuse a truncated or corrupted PNG: every chunk's length and CRC-32, up to IEND.

    GDAL (libpng) reads a PNG that lost its end without an error, filling the missing rows
    with noise; the chunk structure tells. A file that does not start with the PNG
    signature is left to GDAL.

    Raises
    ------
    DataError
        Naming the file, the byte offset and what is wrong.
    """
    import zlib

    p = Path(path)
    with open(p, "rb") as f:
        data = f.read()
    if not data.startswith(_PNG_SIGNATURE):
        return
    pos, n = len(_PNG_SIGNATURE), len(data)
    while True:
        if pos + 8 > n:
            raise DataError(f"PNG {str(p)!r} is truncated at byte {n} (no IEND chunk): copy the file again")
        length = int.from_bytes(data[pos:pos + 4], "big")
        kind = data[pos + 4:pos + 8]
        end = pos + 8 + length + 4
        if end > n:
            raise DataError(f"PNG {str(p)!r} is truncated: chunk {kind.decode('latin-1')!r} at byte {pos} needs {end} bytes, the file "
                            f"has {n}: copy the file again")
        crc = int.from_bytes(data[end - 4:end], "big")
        if zlib.crc32(data[pos + 4:end - 4]) != crc:
            raise DataError(f"PNG {str(p)!r} is corrupted: chunk {kind.decode('latin-1')!r} at byte {pos} fails its CRC-32: "
                            "copy the file again")
        if kind == b"IEND":
            return
        pos = end


def _open_for_reading(path: Path):
    import rasterio
    from rasterio.errors import RasterioIOError

    if not path.exists():
        raise DataError(f"image {str(path)!r} does not exist: check the path (relative paths are from {os.getcwd()})")
    if path.is_dir():
        raise DataError(f"image {str(path)!r} is a directory: give the image file (for PDS4, the .xml label)")
    try:
        check_png(path)
    except OSError as exc:
        raise DataError(f"image {str(path)!r} cannot be read: {exc.strerror}") from None
    try:
        return rasterio.open(path)
    except RasterioIOError as exc:
        raise DataError(
            f"GDAL cannot read {str(path)!r}: {str(exc).rstrip('. ')}. Give an image in a format GDAL reads "
            "(PNG, TIFF, JPEG, PDS3 .lbl/.img, PDS4 .xml label, ISIS3 .cub)"
        ) from exc


def read_raster(path: str | os.PathLike, *, band: int | None = None, as_float: bool = False,
                bounds: tuple[float, float, float, float] | None = None) -> Raster:
    """Read one band of any raster GDAL reads, with its nodata mask and metadata.

    Parameters
    ----------
    path : str or PathLike
        The image: PNG, TIFF, PDS3 label (detached ``.lbl`` or attached ``.img``), PDS4
        ``.xml`` label, ISIS3 ``.cub``, ...
    band : int, optional
        1-based band number. Required for multiband files (an RGB PNG, a multispectral
        cube); single-band files need none.
    as_float : bool
        False (default): ``data`` in the file's native dtype, raw values (what OpenCV wants
        for 8/16-bit frames). True: ``float32`` physical values (``raw * scale + offset``)
        with NaN where ``valid`` is False.
    bounds : (left, bottom, right, top), optional
        Read only the window of the file that covers these map coordinates, 2 pixels wider
        on every side (for interpolation), clipped to the file; ``transform`` is then the
        window's. Default: the whole file.

    Returns
    -------
    Raster

    Raises
    ------
    DataError
        The file is missing or GDAL cannot read it (the message names the path and GDAL's
        reason), or it has several bands and no ``band`` was chosen.
    InputError
        ``band`` is out of range.
    """
    from rasterio.errors import NotGeoreferencedWarning, RasterioIOError

    p = Path(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with _open_for_reading(p) as ds:
            n = ds.count
            if band is None:
                if n != 1:
                    raise DataError(
                        f"image {str(p)!r} has {n} bands ({', '.join(ds.dtypes)}): choose one with band=1..{n}"
                    )
                band = 1
            if isinstance(band, bool) or not isinstance(band, (int, np.integer)) or not 1 <= band <= n:
                raise InputError(f"band = {band!r} for {str(p)!r}, which has {n} band(s): give 1..{n}")
            band = int(band)
            window = None if bounds is None else _window_of(ds, bounds)
            try:
                raw = ds.read(band, window=window)
                mask = ds.read_masks(band, window=window) != 0
            except RasterioIOError as exc:
                reason = str(exc).rstrip(". ")
                raise DataError(f"GDAL cannot read the pixels of {str(p)!r}: {reason}. The file may be truncated") from exc
            dtype = ds.dtypes[band - 1]
            nodata = ds.nodatavals[band - 1]
            scale = float(ds.scales[band - 1]) if ds.scales else 1.0
            offset = float(ds.offsets[band - 1]) if ds.offsets else 0.0
            georeferenced = ds.crs is not None or not ds.transform.is_identity
            crs = _file_crs(ds.crs)
            transform = ds.transform if georeferenced else None
            if window is not None and transform is not None:  # (rasterio's window_transform warns: affine's `*`)
                from affine import Affine

                transform = transform @ Affine.translation(window.col_off, window.row_off)
            tags = dict(ds.tags())
            driver = ds.driver
            description = ds.descriptions[band - 1]
    if CRS_WKT_TAG in tags:
        crs = _file_crs(tags[CRS_WKT_TAG]) or crs
    if np.issubdtype(raw.dtype, np.floating):
        mask &= np.isfinite(raw)
    if as_float:
        data = raw.astype(np.float32)
        if scale != 1.0 or offset != 0.0:
            data = (data * np.float32(scale) + np.float32(offset)).astype(np.float32)
        data[~mask] = np.nan
    else:
        data = raw
    return Raster(
        data=data,
        valid=mask,
        path=str(p),
        driver=driver,
        dtype=str(dtype),
        nodata=None if nodata is None else float(nodata),
        band=band,
        band_count=n,
        scale=scale,
        offset=offset,
        crs=crs,
        transform=transform,
        tags=tags,
        description=description,
    )


def _window_of(ds, bounds):
    """The rasterio window of ``ds`` covering ``bounds`` (map units) + 2 pixels, inside the file."""
    from rasterio.windows import Window, from_bounds

    left, bottom, right, top = (float(b) for b in bounds)
    if not (right > left and top > bottom):
        raise InputError(f"bounds = {tuple(bounds)}: give (left, bottom, right, top) with right > left, top > bottom")
    w = from_bounds(left, bottom, right, top, transform=ds.transform)
    c0, r0 = math.floor(w.col_off) - 2, math.floor(w.row_off) - 2
    c1, r1 = math.ceil(w.col_off + w.width) + 2, math.ceil(w.row_off + w.height) + 2
    c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, ds.width), min(r1, ds.height)
    if c1 <= c0 or r1 <= r0:  # no overlap: one pixel, so that the caller gets NaN everywhere
        c0, r0, c1, r1 = 0, 0, 1, 1
    return Window(c0, r0, c1 - c0, r1 - r0)


def read_image(path: str | os.PathLike, *, band: int | None = None, as_float: bool = False) -> np.ndarray:
    """The pixels of one band of any image GDAL reads, as a ``(H, W)`` array.

    The native dtype by default (``uint8``, ``uint16``, ``float32``...), or ``float32`` with
    NaN at nodata when ``as_float=True``. See :func:`read_raster` for the nodata mask and
    metadata, the parameters and the errors.
    """
    return read_raster(path, band=band, as_float=as_float).data


# ----------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------
_EXT_DRIVER = {".png": "PNG", ".tif": "GTiff", ".tiff": "GTiff"}


def _write_env():
    import rasterio

    # No .aux.xml side files: everything a product needs is inside the one file.
    return rasterio.Env(GDAL_PAM_ENABLED="NO")


def write_image(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write a frame (no georeferencing) as PNG (8/16-bit) or TIFF (any dtype), atomically.

    Parameters
    ----------
    path : str or PathLike
        ``.png`` (``uint8`` or ``uint16`` only) or ``.tif``/``.tiff`` (any numeric dtype).
    image : (H, W) or (bands, H, W) ndarray

    Returns
    -------
    Path
        ``path``.
    """
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning

    p = Path(path)
    driver = _EXT_DRIVER.get(p.suffix.lower())
    if driver is None:
        raise InputError(f"image path {str(p)!r}: write frames as .png or .tif (other formats: use GDAL directly)")
    a = np.asarray(image)
    if a.ndim == 2:
        a = a[np.newaxis]
    if a.ndim != 3 or a.shape[1] < 1 or a.shape[2] < 1:
        raise InputError(f"image has shape {np.shape(image)}: expected (H, W) or (bands, H, W)")
    if driver == "PNG" and a.dtype not in (np.uint8, np.uint16):
        raise InputError(
            f"PNG holds only uint8 or uint16 pixels, not {a.dtype}: convert "
            "(np.clip(...).astype(np.uint16)) or write .tif"
        )
    opts = {"compress": "DEFLATE"} if driver == "GTiff" else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with _write_env(), atomic_path(p) as tmp:
            with rasterio.open(
                tmp, "w", driver=driver, width=a.shape[2], height=a.shape[1], count=a.shape[0], dtype=a.dtype, **opts
            ) as ds:
                ds.write(a)
    return p


def _as_transform(transform):
    from affine import Affine

    if hasattr(transform, "transform") and not isinstance(transform, Affine):
        transform = transform.transform  # a GridSpec
    if isinstance(transform, Affine):
        return transform
    try:
        t = tuple(np.asarray(transform, dtype=float).ravel().tolist())
    except (TypeError, ValueError):
        t = ()
    if len(t) in (6, 9) and all(np.isfinite(t)):
        return Affine(*t[:6])
    raise InputError(
        f"transform = {transform!r}: give an affine.Affine(a, b, c, d, e, f) (pixel corner -> map) or a GridSpec"
    )


def write_geotiff(
    path: str | os.PathLike,
    array: np.ndarray,
    transform,
    crs,
    nodata: float | None = DEFAULT_NODATA,
    *,
    dtype: str | None = None,
    tags: dict | None = None,
    band_descriptions: list[str] | None = None,
    units: str | None = None,
    blocksize: int = 256,
) -> Path:
    """Write a tiled, DEFLATE-compressed GeoTIFF atomically, with CRS, geotransform and nodata.

    Parameters
    ----------
    path : str or PathLike
        The ``.tif`` to write.
    array : (H, W) or (bands, H, W) ndarray
        Values; NaN in float arrays are written as ``nodata``.
    transform : affine.Affine, GridSpec or 6 numbers
        Pixel corner -> map coordinates (see the module's Convention).
    crs : pyproj.CRS, rasterio CRS, WKT string, code, or None
        The CRS; its full WKT2 is also stored in the :data:`CRS_WKT_TAG` tag, so that CRSs
        the GeoTIFF keys cannot express (local engineering frames) survive intact.
    nodata : float or None
        Nodata value (default :data:`DEFAULT_NODATA`); None for none.
    dtype : str, optional
        Output dtype (default: the array's; float64 -> float64).
    tags : dict, optional
        Extra GDAL metadata (key -> str).
    band_descriptions : list of str, optional
        One description per band (e.g. ``"height z up (m)"``).
    units : str, optional
        Band unit (e.g. ``"metre"``).
    blocksize : int
        Tile size in pixels (multiple of 16).

    Returns
    -------
    Path

    Notes
    -----
    DEFLATE at zlib level 1; predictor 2 (horizontal differencing) for integer data, 3 (floating
    point) for float.
    """
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning

    p = Path(path)
    a = np.asarray(array)
    if a.ndim == 2:
        a = a[np.newaxis]
    if a.ndim != 3 or 0 in a.shape:
        raise InputError(f"raster has shape {np.shape(array)}: expected (H, W) or (bands, H, W)")
    if blocksize % 16 or blocksize < 16:
        raise InputError(f"blocksize = {blocksize}: GeoTIFF tiles must be a multiple of 16 pixels (e.g. 256)")
    out_dtype = np.dtype(dtype) if dtype is not None else a.dtype
    if out_dtype == np.bool_:
        out_dtype = np.dtype(np.uint8)
    if nodata is not None and np.issubdtype(out_dtype, np.integer):
        info = np.iinfo(out_dtype)
        if not (np.isfinite(nodata) and info.min <= nodata <= info.max and float(nodata).is_integer()):
            raise InputError(
                f"nodata = {nodata!r} does not fit {out_dtype.name} ({info.min}..{info.max}): give nodata=None "
                f"or a value in range (e.g. {info.max})"
            )
    a = a.astype(out_dtype, copy=np.issubdtype(out_dtype, np.floating) and nodata is not None)
    if np.issubdtype(out_dtype, np.floating) and nodata is not None and not np.isnan(nodata):
        a[~np.isfinite(a)] = nodata
    profile, all_tags = _geotiff_profile(a.shape, out_dtype, transform, crs, nodata, tags, band_descriptions,
                                         blocksize)
    with warnings.catch_warnings(), _write_env(), atomic_path(p) as tmp:
        # rasterio warns for a (flipped) identity transform, e.g. a 1 m grid with its corner at
        # the origin; GTiff stores any explicit geotransform, so the warning does not apply.
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with rasterio.open(tmp, "w", **profile) as ds:
            ds.write(a)
            _describe(ds, all_tags, band_descriptions, units)
    return p


def _geotiff_profile(shape, out_dtype, transform, crs, nodata, tags, band_descriptions, blocksize):
    """The rasterio profile and the tags of a product GeoTIFF of ``shape`` (bands, H, W)."""
    pcrs = as_pyproj_crs(crs)
    all_tags = {"AREA_OR_POINT": "Area"}
    if pcrs is not None:
        all_tags[CRS_WKT_TAG] = pcrs.to_wkt(pretty=False)
    if tags:
        all_tags.update({str(k): str(v) for k, v in tags.items()})
    if band_descriptions is not None and len(band_descriptions) != shape[0]:
        raise InputError(f"{len(band_descriptions)} band descriptions for {shape[0]} bands: give one per band")
    profile = dict(
        driver="GTiff",
        width=shape[2],
        height=shape[1],
        count=shape[0],
        dtype=out_dtype.name,
        crs=as_rasterio_crs(pcrs),
        transform=_as_transform(transform),
        nodata=nodata,
        tiled=True,
        blockxsize=blocksize,
        blockysize=blocksize,
        compress="DEFLATE",
        zlevel=1,  # ~40 % faster than GDAL's default 6 for a file ~1.5 % larger (a 736 x 491 DEM)
        predictor=3 if np.issubdtype(out_dtype, np.floating) else 2,
        BIGTIFF="IF_SAFER",
    )
    return profile, all_tags


def _describe(ds, all_tags: dict, band_descriptions, units) -> None:
    ds.update_tags(**all_tags)
    for i in range(ds.count):
        if band_descriptions is not None:
            ds.set_band_description(i + 1, band_descriptions[i])
        if units:
            ds.set_band_unit(i + 1, units)


class GeoTiffStream:
    """Write a product GeoTIFF window by window, then finish it as a Cloud-Optimized GeoTIFF.

    For rasters larger than memory: each :meth:`write` puts one window (e.g. the DEM cells
    of one tile) into a tiled, DEFLATE-compressed GeoTIFF; closing builds the overviews
    (average, by factors of 2 down to one tile) and rewrites the file with GDAL's COG driver
    (tiles and overviews ordered for HTTP range reads). Memory: one window, plus GDAL's cache.
    Atomic: the file appears at ``path`` only when the stream closes without error.

    Parameters
    ----------
    path : str or PathLike
    shape : (int, int)
        Rows and columns of the whole raster.
    transform, crs, nodata, dtype, tags, band_descriptions, units, blocksize
        As :func:`write_geotiff` (one band).
    cog : bool
        Finish as a COG with overviews (default); False keeps the tiled GeoTIFF as written.
    prefill : bool
        Write nodata into every tile first (default), so that cells no window reaches are
        nodata; False when the windows will cover the whole raster (:func:`write_cog`).

    Convention: as :func:`write_geotiff`; windows in (row, col) of the raster, row 0 north.
    """

    def __init__(self, path, *, shape, transform, crs, nodata: float | None = DEFAULT_NODATA, dtype: str = "float32",
                 tags: dict | None = None, band_descriptions: list[str] | None = None, units: str | None = None,
                 blocksize: int = 256, cog: bool = True, prefill: bool = True):
        if len(shape) != 2 or min(int(shape[0]), int(shape[1])) < 1:
            raise InputError(f"shape = {shape!r}: give (rows, cols) of at least one cell")
        if blocksize % 16 or blocksize < 16:
            raise InputError(f"blocksize = {blocksize}: GeoTIFF tiles must be a multiple of 16 pixels (e.g. 256)")
        self.path = Path(path)
        self.shape = (int(shape[0]), int(shape[1]))
        self.dtype = np.dtype(dtype)
        self.nodata = nodata
        self.cog = bool(cog)
        self.prefill = bool(prefill)
        self.blocksize = blocksize
        self.profile, self._tags = _geotiff_profile((1,) + self.shape, self.dtype, transform, crs, nodata, tags,
                                                    band_descriptions, blocksize)
        if self.cog:  # the part file is only the COG's source: uncompressed (the COG driver compresses once, its
            # bytes the same; DEFLATE here, then decoded for the overviews and the copy, cost ~40 % of the write)
            for key in ("compress", "zlevel", "predictor"):
                self.profile.pop(key)
        self._describe = (band_descriptions, units)
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.part.tif")
        self._ds = None

    def __enter__(self) -> "GeoTiffStream":
        import rasterio

        from rasterio.errors import NotGeoreferencedWarning

        self.path.parent.mkdir(parents=True, exist_ok=True)
        with _write_env(), warnings.catch_warnings():
            # as write_geotiff: GTiff stores any explicit geotransform, even a (flipped) identity one
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            self._ds = rasterio.open(self._tmp, "w", **self.profile)
        if self.nodata is not None and self.prefill:  # cells no window reaches stay nodata
            fill = np.full((self.blocksize, self.blocksize), self.nodata, dtype=self.dtype)
            from rasterio.windows import Window

            for r in range(0, self.shape[0], self.blocksize):
                for c in range(0, self.shape[1], self.blocksize):
                    h, w = min(self.blocksize, self.shape[0] - r), min(self.blocksize, self.shape[1] - c)
                    self._ds.write(fill[:h, :w], 1, window=Window(c, r, w, h))
        return self

    def write(self, row0: int, col0: int, values: np.ndarray) -> None:
        """Write ``values`` (h, w) with its top-left cell at (row0, col0); NaN -> nodata."""
        from rasterio.windows import Window

        if self._ds is None:
            raise InputError("GeoTiffStream is not open: use it as `with GeoTiffStream(...) as out:`")
        v = np.asarray(values)
        if v.ndim != 2 or row0 < 0 or col0 < 0 or row0 + v.shape[0] > self.shape[0] or col0 + v.shape[1] > self.shape[1]:
            raise InputError(f"window of shape {v.shape} at ({row0}, {col0}) is outside the raster {self.shape}")
        v = v.astype(self.dtype, copy=True)
        if np.issubdtype(self.dtype, np.floating) and self.nodata is not None and not np.isnan(self.nodata):
            v[~np.isfinite(v)] = self.nodata
        self._ds.write(v, 1, window=Window(col0, row0, v.shape[1], v.shape[0]))

    def __exit__(self, exc_type, exc, tb):
        ds, self._ds = self._ds, None
        try:
            if ds is not None:
                _describe(ds, self._tags, *self._describe)
                ds.close()
            if exc_type is None:
                self._finish()
        finally:
            self._tmp.unlink(missing_ok=True)
        return False

    def _finish(self) -> None:
        import rasterio
        import rasterio.shutil
        from rasterio.enums import Resampling
        from rasterio.errors import NotGeoreferencedWarning

        if not self.cog:
            os.replace(self._tmp, self.path)
            return
        with _write_env(), warnings.catch_warnings(), rasterio.open(self._tmp, "r+") as ds:
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            factors, f = [], 2
            while max(self.shape) / f >= self.blocksize / 2:
                factors.append(f)
                f *= 2
            if factors:
                ds.build_overviews(factors, Resampling.average)
        with _write_env(), warnings.catch_warnings(), atomic_path(self.path) as final:
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            rasterio.shutil.copy(self._tmp, final, driver="COG", COMPRESS="DEFLATE", LEVEL=1,
                                 PREDICTOR="YES", BLOCKSIZE=self.blocksize, OVERVIEWS="FORCE_USE_EXISTING",
                                 BIGTIFF="IF_SAFER")


def write_cog(path: str | os.PathLike, array: np.ndarray, transform, crs, nodata: float | None = DEFAULT_NODATA, *,
              dtype: str | None = None, tags: dict | None = None, band_descriptions: list[str] | None = None,
              units: str | None = None, blocksize: int = 256, rows: int = 1024) -> Path:
    """Write a 2-D raster as a Cloud-Optimized GeoTIFF (tiled, DEFLATE, with overviews),
    atomically, ``rows`` rows at a time (:class:`GeoTiffStream`): the memory of one band of
    ``rows`` rows besides the array. The values, CRS, tags and nodata are those of
    :func:`write_geotiff` of the same array.

    Convention: as :func:`write_geotiff`.
    """
    a = np.asarray(array)
    if a.ndim != 2 or 0 in a.shape:
        raise InputError(f"raster has shape {np.shape(array)}: expected (H, W)")
    out_dtype = np.dtype(dtype) if dtype is not None else a.dtype
    if out_dtype == np.bool_:
        out_dtype = np.dtype(np.uint8)
    step = max(blocksize, (int(rows) // blocksize) * blocksize)
    with GeoTiffStream(path, shape=a.shape, transform=_as_transform(transform), crs=crs, nodata=nodata,
                       dtype=out_dtype.name, tags=tags, band_descriptions=band_descriptions, units=units,
                       blocksize=blocksize, prefill=False) as out:  # (the rows cover every cell)
        for r in range(0, a.shape[0], step):
            out.write(r, 0, a[r:r + step])
    return Path(path)


@dataclass(frozen=True)
class GeoRaster:
    """A georeferenced raster read back: values, mask, geotransform and CRS.

    ``data`` keeps the file's dtype with nodata cells set to NaN for float data; ``crs`` is
    the full CRS from the :data:`CRS_WKT_TAG` tag when present, else from the GeoTIFF keys.
    """

    data: np.ndarray = field(repr=False)
    valid: np.ndarray = field(repr=False)
    transform: Any
    crs: Any
    nodata: float | None
    tags: dict
    description: str | None = None

    @property
    def spacing(self) -> float:
        """Cell size (m or CRS units) along x; equals the y size for square cells."""
        return float(self.transform.a)


def read_geotiff(path: str | os.PathLike, *, band: int = 1, bounds=None) -> GeoRaster:
    """Read a product GeoTIFF (or any georeferenced raster) with its geotransform and CRS.

    Float data come back in their dtype with NaN at nodata; integer data unchanged (use
    ``valid``). ``bounds`` (left, bottom, right, top): only that window, see :func:`read_raster`.
    """
    r = read_raster(path, band=band, bounds=bounds)
    data = r.data
    if np.issubdtype(data.dtype, np.floating):
        data = data.copy()
        data[~r.valid] = np.nan
    return GeoRaster(
        data=data,
        valid=r.valid,
        transform=r.transform,
        crs=r.crs,
        nodata=r.nodata,
        tags=r.tags,
        description=r.description,
    )
