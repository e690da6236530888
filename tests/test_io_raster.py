"""Raster I/O through real GDAL drivers (rasterio): PNG, GeoTIFF, ISIS3, PDS4, PDS3; atomic writes.

The planetary files are really written by GDAL's ISIS3 and PDS4 drivers (GDAL 3.10) and, for
PDS3 (read-only in GDAL), by hand from the PDS3 Standards Reference (JPL D-7669, chapter 5:
attached and detached labels, IMAGE object with LINES, LINE_SAMPLES, SAMPLE_TYPE, SAMPLE_BITS).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import rasterio
from affine import Affine
from pyproj import CRS
from rasterio.errors import NotGeoreferencedWarning

from monostereo.errors import DataError, InputError
from monostereo.io.atomic import atomic_path, atomic_write_text
from monostereo.io.raster import (
    CRS_WKT_TAG,
    DEFAULT_NODATA,
    as_pyproj_crs,
    local_engineering_crs,
    read_geotiff,
    read_image,
    read_raster,
    write_geotiff,
    write_image,
)

DTYPES = ["uint8", "uint16", "float32"]


def _pattern(dtype: str, shape=(37, 53)) -> np.ndarray:
    """A test image avoiding the ISIS3 special pixels (8-bit 0, 255; 16-bit 0, 1, 2, 65534, 65535)."""
    r, c = np.indices(shape)
    if dtype == "uint8":
        return (1 + (r * 7 + c * 3) % 254).astype(np.uint8)
    if dtype == "uint16":
        return (3 + (r * 1013 + c * 97) % 65000).astype(np.uint16)
    return (np.sin(r / 5.0) * 1e3 + c * 0.125).astype(np.float32)


def _write_gdal(path, driver: str, a: np.ndarray) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with rasterio.open(path, "w", driver=driver, width=a.shape[1], height=a.shape[0], count=1, dtype=a.dtype) as ds:
            ds.write(a, 1)


@pytest.mark.parametrize("dtype", DTYPES)
def test_isis3_cube_written_by_gdal_reads_back(tmp_path, dtype):
    """GDAL's ISIS3 driver writes a cube; read_raster returns the same pixels and dtype."""
    a = _pattern(dtype)
    p = tmp_path / f"frame_{dtype}.cub"
    _write_gdal(p, "ISIS3", a)
    r = read_raster(p)
    assert r.driver == "ISIS3" and r.dtype == dtype and r.data.dtype == np.dtype(dtype)
    assert r.size == (53, 37) and r.band_count == 1
    np.testing.assert_array_equal(r.data, a)
    assert r.valid.all()
    f = read_image(p, as_float=True)
    assert f.dtype == np.float32
    np.testing.assert_array_equal(f, a.astype(np.float32))


def test_isis3_null_pixel_is_masked(tmp_path):
    """An ISIS3 8-bit NULL (0) is GDAL nodata: valid False, NaN when read as float.

    ISIS special pixels (ISIS3 documentation, "Special Pixel Values"): 8-bit NULL = 0.
    """
    a = _pattern("uint8")
    a[3, 4] = 0
    p = tmp_path / "null.cub"
    _write_gdal(p, "ISIS3", a)
    r = read_raster(p, as_float=True)
    assert r.nodata == 0.0
    assert not r.valid[3, 4] and r.valid.sum() == a.size - 1
    assert np.isnan(r.data[3, 4]) and np.isfinite(np.delete(r.data.ravel(), 3 * 53 + 4)).all()


@pytest.mark.parametrize("dtype", DTYPES)
def test_pds4_written_by_gdal_reads_back(tmp_path, dtype):
    """GDAL's PDS4 driver writes an XML label + raw image; reading the label gives the pixels."""
    a = _pattern(dtype)
    p = tmp_path / f"frame_{dtype}.xml"
    _write_gdal(p, "PDS4", a)
    r = read_raster(p)
    assert r.driver == "PDS4" and r.dtype == dtype
    np.testing.assert_array_equal(r.data, a)


def _pds3_label(
    lines: int, samples: int, sample_type: str, bits: int, pointer: str, extra: str = "", image_extra: str = ""
) -> str:
    return (
        "PDS_VERSION_ID = PDS3\r\n"
        "RECORD_TYPE = FIXED_LENGTH\r\n"
        f"RECORD_BYTES = {samples * bits // 8}\r\n"
        f"{extra}"
        f"^IMAGE = {pointer}\r\n"
        "OBJECT = IMAGE\r\n"
        f"  LINES = {lines}\r\n"
        f"  LINE_SAMPLES = {samples}\r\n"
        f"  SAMPLE_TYPE = {sample_type}\r\n"
        f"  SAMPLE_BITS = {bits}\r\n"
        "  BANDS = 1\r\n"
        f"{image_extra}"
        "END_OBJECT = IMAGE\r\n"
        "END\r\n"
    )


@pytest.mark.parametrize(
    "dtype, sample_type, byteorder",
    [("uint8", "MSB_UNSIGNED_INTEGER", ">"), ("uint16", "MSB_UNSIGNED_INTEGER", ">"), ("float32", "PC_REAL", "<")],
)
def test_pds3_detached_label(tmp_path, dtype, sample_type, byteorder):
    """A hand-written detached PDS3 label (.lbl) pointing at a raw image file."""
    a = _pattern(dtype)
    bits = a.dtype.itemsize * 8
    (tmp_path / "frame.img").write_bytes(a.astype(a.dtype.newbyteorder(byteorder)).tobytes())
    (tmp_path / "frame.lbl").write_text(
        _pds3_label(a.shape[0], a.shape[1], sample_type, bits, '"frame.img"', f"FILE_RECORDS = {a.shape[0]}\r\n"),
        newline="",
    )
    r = read_raster(tmp_path / "frame.lbl")
    assert r.driver == "PDS" and r.dtype == dtype
    np.testing.assert_array_equal(r.data, a)


def test_pds3_scaling_factor_and_offset(tmp_path):
    """PDS3 SCALING_FACTOR / OFFSET of the IMAGE object: raw DN natively, physical values as float."""
    a = _pattern("uint16")
    (tmp_path / "dn.img").write_bytes(a.astype(">u2").tobytes())
    (tmp_path / "dn.lbl").write_text(
        _pds3_label(
            37, 53, "MSB_UNSIGNED_INTEGER", 16, '"dn.img"', image_extra="  SCALING_FACTOR = 0.25\r\n  OFFSET = -7.5\r\n"
        ),
        newline="",
    )
    r = read_raster(tmp_path / "dn.lbl", as_float=True)
    assert (r.scale, r.offset) == (0.25, -7.5)
    np.testing.assert_allclose(r.data, a * 0.25 - 7.5, rtol=1e-6)
    np.testing.assert_array_equal(read_image(tmp_path / "dn.lbl"), a)


def test_pds3_attached_label_float32(tmp_path):
    """A hand-written attached PDS3 label: label records padded to RECORD_BYTES, then the image."""
    a = _pattern("float32")
    rec = a.shape[1] * 4
    n_label = 1
    while True:
        extra = f"FILE_RECORDS = {n_label + a.shape[0]}\r\nLABEL_RECORDS = {n_label}\r\n"
        label = _pds3_label(a.shape[0], a.shape[1], "PC_REAL", 32, str(n_label + 1), extra).encode()
        if len(label) <= n_label * rec:
            break
        n_label += 1
    p = tmp_path / "attached.img"
    p.write_bytes(label.ljust(n_label * rec, b" ") + a.astype("<f4").tobytes())
    r = read_raster(p)
    assert r.driver == "PDS" and r.dtype == "float32"
    np.testing.assert_array_equal(r.data, a)


@pytest.mark.parametrize("dtype", ["uint8", "uint16"])
def test_png_round_trip(tmp_path, dtype):
    """write_image -> read_image keeps 8- and 16-bit PNG pixels and dtype; nothing else is left."""
    a = _pattern(dtype)
    p = write_image(tmp_path / "f.png", a)
    b = read_image(p)
    assert b.dtype == np.dtype(dtype)
    np.testing.assert_array_equal(a, b)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["f.png"]
    r = read_raster(p)
    assert r.crs is None and r.transform is None and r.nodata is None


def test_tiff_float_round_trip_and_png_rejects_float(tmp_path):
    a = _pattern("float32")
    np.testing.assert_array_equal(read_image(write_image(tmp_path / "f.tif", a)), a)
    with pytest.raises(InputError, match="PNG holds only uint8 or uint16"):
        write_image(tmp_path / "f.png", a)


def test_scale_offset_applied_when_read_as_float(tmp_path):
    """as_float gives physical values raw * scale + offset (GDAL band scaling)."""
    a = _pattern("uint16")
    p = tmp_path / "scaled.tif"
    with rasterio.open(p, "w", driver="GTiff", width=53, height=37, count=1, dtype="uint16",
                       crs="EPSG:4326", transform=Affine(0.1, 0, 10, 0, -0.1, 50)) as ds:  # fmt: skip
        ds.write(a, 1)
        ds.scales = (0.5,)
        ds.offsets = (-100.0,)
    r = read_raster(p, as_float=True)
    assert r.scale == 0.5 and r.offset == -100.0
    np.testing.assert_allclose(r.data, a * 0.5 - 100.0, rtol=1e-6)
    np.testing.assert_array_equal(read_image(p), a)


def test_multiband_needs_a_band(tmp_path):
    rgb = np.stack([_pattern("uint8")] * 3) + np.arange(3, dtype=np.uint8)[:, None, None]
    p = write_image(tmp_path / "rgb.png", rgb)
    with pytest.raises(DataError, match=r"has 3 bands .* band=1\.\.3"):
        read_image(p)
    np.testing.assert_array_equal(read_image(p, band=2), rgb[1])
    with pytest.raises(InputError, match="band = 4"):
        read_image(p, band=4)


def test_unreadable_files_raise_data_error_with_path_and_reason(tmp_path):
    missing = tmp_path / "nope.cub"
    with pytest.raises(DataError, match="nope.cub.*does not exist"):
        read_image(missing)
    bad = tmp_path / "garbage.tif"
    bad.write_bytes(b"this is not an image")
    with pytest.raises(DataError, match="garbage.tif.*not recognized"):
        read_image(bad)
    with pytest.raises(DataError, match="is a directory"):
        read_image(tmp_path)


def _dem_array():
    z = _pattern("float32", (70, 90)).astype(np.float32)
    z[5, 6] = np.nan
    return z


@pytest.mark.parametrize("kind", ["iau", "local"])
def test_geotiff_round_trip_crs_transform_nodata(tmp_path, kind):
    """A product GeoTIFF read by plain rasterio has the CRS, geotransform, nodata, tiling, DEFLATE."""
    if kind == "iau":
        crs = CRS.from_user_input("IAU_2015:30100")
    else:
        crs = CRS.from_wkt(local_engineering_crs("Moon product frame at 10N 20E").to_wkt())
    z = _dem_array()
    t = Affine(2.5, 0.0, -100.0, 0.0, -2.5, 400.0)
    p = write_geotiff(tmp_path / "dem.tif", z, t, crs.to_wkt())
    with rasterio.open(p) as ds:
        assert ds.transform == t
        assert ds.nodata == DEFAULT_NODATA and ds.dtypes == ("float32",)
        prof = ds.profile
        assert prof["tiled"] and prof["compress"] == "deflate" and prof["blockxsize"] == 256
        assert ds.tags(ns="IMAGE_STRUCTURE").get("PREDICTOR") in (None, "3")
        gt_crs = CRS.from_wkt(ds.crs.to_wkt())  # what the GeoTIFF keys alone carry
        band = ds.read(1)
    assert band[5, 6] == DEFAULT_NODATA
    if kind == "iau":
        assert gt_crs.equals(crs)
    else:
        assert gt_crs.name == crs.name and gt_crs.axis_info[0].unit_name == "metre"
    g = read_geotiff(p)
    assert g.crs.is_exact_same(crs), "the full CRS travels in the metadata tag"
    assert CRS_WKT_TAG in g.tags and g.transform == t and g.spacing == 2.5
    assert np.isnan(g.data[5, 6]) and not g.valid[5, 6]
    np.testing.assert_array_equal(g.data[g.valid], z[np.isfinite(z)])


def test_geotiff_accepts_rasterio_crs_and_codes(tmp_path):
    """Any CRS form is accepted; a 1 m grid with its corner at the origin keeps its transform."""
    z = _dem_array()
    t = Affine(1, 0, 0, 0, -1, 0)
    for crs in (rasterio.crs.CRS.from_epsg(4326), "EPSG:4326", CRS.from_epsg(4326)):
        g = read_geotiff(write_geotiff(tmp_path / "a.tif", z, t, crs))
        assert g.crs.equals(CRS.from_epsg(4326)) and g.transform == t
    with pytest.raises(InputError, match="not a coordinate reference system"):
        write_geotiff(tmp_path / "b.tif", z, t, "IAU_2015:99999999")
    assert not (tmp_path / "b.tif").exists()


def test_as_pyproj_crs_passes_none_and_objects():
    assert as_pyproj_crs(None) is None
    moon = as_pyproj_crs("IAU_2015:30100")
    assert as_pyproj_crs(moon) is moon
    assert as_pyproj_crs(rasterio.crs.CRS.from_wkt(moon.to_wkt())).equals(moon)


def test_failed_geotiff_write_leaves_nothing(tmp_path):
    """An exception mid-write (after the pixels, while setting band descriptions) leaves no file."""
    p = tmp_path / "dem.tif"
    with pytest.raises(AttributeError):  # raised by rasterio inside the open dataset
        write_geotiff(p, _dem_array(), Affine(1, 0, 0, 0, -1, 0), None, band_descriptions=[object()])
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_the_previous_version(tmp_path):
    p = atomic_write_text(tmp_path / "a.txt", "old")
    with pytest.raises(ZeroDivisionError):
        with atomic_path(p) as tmp:
            tmp.write_text("new, half written")
            1 / 0
    assert p.read_text() == "old" and [x.name for x in tmp_path.iterdir()] == ["a.txt"]


def test_atomic_path_requires_the_writer_to_create_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="did not create"):
        with atomic_path(tmp_path / "x.bin"):
            pass
    assert list(tmp_path.iterdir()) == []


def test_conventional_frame_crs_round_trip(tmp_path):
    from monostereo.io.raster import conventional_frame_crs

    crs = conventional_frame_crs("test job")
    g = read_geotiff(write_geotiff(tmp_path / "c.tif", _dem_array(), Affine(5, 0, -100, 0, -5, 100), crs))
    assert g.crs.is_exact_same(crs) and "conventional frame" in g.crs.name


def test_local_engineering_crs_rejects_bad_direction():
    with pytest.raises(InputError, match="axis_directions"):
        local_engineering_crs(axis_directions=("sideways", "north"))


def test_integer_geotiff_nodata_must_fit(tmp_path):
    t = Affine(1, 0, 0, 0, -1, 5)
    with pytest.raises(InputError, match="does not fit uint8"):
        write_geotiff(tmp_path / "u8.tif", np.zeros((3, 3), np.uint8), t, None)
    g = read_geotiff(write_geotiff(tmp_path / "u8.tif", np.full((3, 3), 7, np.uint8), t, None, nodata=255))
    assert g.nodata == 255 and g.data.dtype == np.uint8 and g.valid.all()
