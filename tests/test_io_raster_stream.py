"""Windowed GeoTIFF writing finished as a Cloud-Optimized GeoTIFF (io.raster.GeoTiffStream).

Reference: GDAL through rasterio (an independent reader): the values equal the one-shot
:func:`write_geotiff` of the same array, the file's layout is COG (GDAL's IMAGE_STRUCTURE
``LAYOUT=COG``) with overviews, and CRS/transform/nodata survive.
"""

from __future__ import annotations

import numpy as np
import pytest
import rasterio
from affine import Affine
from hypothesis import given, settings
from hypothesis import strategies as st

from monostereo.errors import InputError
from monostereo.io.raster import GeoTiffStream, local_engineering_crs, read_geotiff, write_geotiff

T = Affine(25.0, 0.0, -5000.0, 0.0, -25.0, 4000.0)


def _windows(shape, step):
    for r in range(0, shape[0], step):
        for c in range(0, shape[1], step):
            yield r, c, (slice(r, min(r + step, shape[0])), slice(c, min(c + step, shape[1])))


def test_windows_make_the_same_raster_as_one_write_and_a_cog(tmp_path):
    rng = np.random.default_rng(0)
    z = rng.normal(size=(700, 900)).astype(np.float32) * 100
    z[100:140, 200:260] = np.nan
    crs = local_engineering_crs("test")
    write_geotiff(tmp_path / "one.tif", z, T, crs, dtype="float32")
    with GeoTiffStream(tmp_path / "two.tif", shape=z.shape, transform=T, crs=crs, band_descriptions=["h (m)"],
                       units="metre") as out:
        for r, c, win in _windows(z.shape, 300):
            out.write(r, c, z[win])
    a, b = read_geotiff(tmp_path / "one.tif"), read_geotiff(tmp_path / "two.tif")
    assert np.array_equal(a.valid, b.valid)
    assert np.array_equal(a.data[a.valid], b.data[b.valid])
    assert b.transform == T and b.crs == a.crs
    with rasterio.open(tmp_path / "two.tif") as ds:
        assert ds.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG"
        assert ds.overviews(1) == [2, 4]
        assert ds.descriptions[0] == "h (m)" and ds.units[0] == "metre"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one.tif", "two.tif"]  # no temporaries


def test_cells_no_window_reaches_are_nodata(tmp_path):
    with GeoTiffStream(tmp_path / "part.tif", shape=(50, 60), transform=T, crs=None, cog=False) as out:
        out.write(10, 20, np.ones((5, 5)))
    g = read_geotiff(tmp_path / "part.tif")
    assert g.valid.sum() == 25 and np.all(g.data[10:15, 20:25] == 1)


def test_a_failed_stream_leaves_nothing(tmp_path):
    with pytest.raises(InputError, match="outside the raster"):
        with GeoTiffStream(tmp_path / "x.tif", shape=(20, 20), transform=T, crs=None) as out:
            out.write(15, 15, np.zeros((10, 10)))
    assert list(tmp_path.iterdir()) == []


@settings(max_examples=15, deadline=None)
@given(h=st.integers(1, 120), w=st.integers(1, 120), step=st.integers(7, 64), seed=st.integers(0, 2**31))
def test_any_window_size_round_trips(tmp_path_factory, h, w, step, seed):
    z = np.random.default_rng(seed).normal(size=(h, w)).astype(np.float32)
    path = tmp_path_factory.mktemp("g") / "z.tif"
    with GeoTiffStream(path, shape=(h, w), transform=T, crs=None, blocksize=32) as out:
        for r, c, win in _windows((h, w), step):
            out.write(r, c, z[win])
    assert np.array_equal(read_geotiff(path).data, z)
