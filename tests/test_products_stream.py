"""Products from points that come in chunks: the DEM by per-cell accumulators
(products.dem.DemAccumulator, CellSigmaAccumulator) and the clouds by streams
(io.cloud.PlyStream, write_cloud_chunks).

References: an independent per-cell weighted mean (``np.bincount`` over all the points at once,
the cell of a point by ``floor``) for the DEM, within 1e-9 m; the one-shot ``grid_points`` /
``cell_random_sigma`` of the concatenated points, bit for bit (the sums are added in the same
order); plyfile (an independent PLY reader) and laspy (LAS) for the clouds, against the one-shot
``write_ply`` / ``write_las`` of the same points.
"""

from __future__ import annotations

import laspy
import numpy as np
import pytest
from plyfile import PlyData

from monostereo.errors import InputError
from monostereo.io.cloud import PlyStream, write_cloud_chunks, write_las, write_ply
from monostereo.io.raster import local_engineering_crs
from monostereo.products.dem import (CellSigmaAccumulator, DemAccumulator, GridSpec, cell_random_sigma,
                                     covariance_full, covariance_upper, grid_points)


def _points(n=20_000, seed=1):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0, 1000, n), rng.uniform(0, 800, n)
    z = 0.05 * x + 20 * np.sin(y / 90) + rng.normal(0, 0.5, n)
    return np.stack([x, y, z], 1), rng.uniform(0.2, 2.0, n)


@pytest.mark.parametrize("chunk", [1, 997, 20_000])
def test_a_dem_of_chunks_is_the_dem_of_all_the_points_bit_for_bit(chunk):
    xyz, s = _points()
    grid = GridSpec.from_points(xyz, 25.0)
    want = grid_points(xyz, sigma_z=s, grid=grid, fill_holes=4)
    acc = DemAccumulator(grid, weighted=True)
    for a in range(0, len(xyz), chunk):
        acc.add(xyz[a:a + chunk], s[a:a + chunk])
    got = acc.dem(fill_holes=4)
    for name in ("z", "sigma", "count", "filled"):
        assert np.array_equal(getattr(got, name), getattr(want, name), equal_nan=True), name
    assert got.n_points == want.n_points == len(xyz)


def test_the_accumulated_cell_means_equal_an_independent_weighted_mean():
    xyz, s = _points(seed=2)
    grid = GridSpec.from_points(xyz, 50.0)
    acc = DemAccumulator(grid, weighted=True)
    for a in range(0, len(xyz), 3000):
        acc.add(xyz[a:a + 3000], s[a:a + 3000])
    dem = acc.dem(slope_correction=False)
    col = np.floor((xyz[:, 0] - grid.x_min) / grid.spacing).astype(int)
    row = np.floor((grid.y_max - xyz[:, 1]) / grid.spacing).astype(int)
    idx = row * grid.width + col
    w = 1 / s**2
    sw = np.bincount(idx, w, grid.width * grid.height)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = (np.bincount(idx, w * xyz[:, 2], grid.width * grid.height) / sw).reshape(grid.shape)
    assert np.allclose(dem.z, z, atol=1e-9, rtol=0, equal_nan=True)
    assert np.allclose(dem.sigma[np.isfinite(z)], (1 / np.sqrt(sw)).reshape(grid.shape)[np.isfinite(z)], rtol=1e-12)


def test_cell_sigma_of_chunks_is_cell_random_sigma_bit_for_bit():
    xyz, s = _points(seed=3)
    grid = GridSpec.from_points(xyz, 40.0)
    want = cell_random_sigma(grid, xyz, s, grid.shape, step_px=1.0, window_px=5.0)
    acc = CellSigmaAccumulator(grid, grid.shape)
    for a in range(0, len(xyz), 1234):
        acc.add(xyz[a:a + 1234], s[a:a + 1234])
    assert np.array_equal(acc.sigma(step_px=1.0, window_px=5.0), want, equal_nan=True)


def test_upper_triangles_give_the_covariances_back():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(50, 3, 3)).astype(np.float32)
    c = a @ a.transpose(0, 2, 1)
    c = 0.5 * (c + c.transpose(0, 2, 1))  # exactly symmetric
    u = covariance_upper(c)
    assert u.shape == (50, 6) and u.dtype == np.float32
    assert np.array_equal(covariance_full(u), c)
    with pytest.raises(InputError, match="upper triangles"):
        covariance_full(np.zeros((3, 4)))


def _cloud_chunks(xyz, s, size):
    for a in range(0, len(xyz), size):
        b = slice(a, a + size)
        yield xyz[b], {"sigma": np.stack([s[b], s[b], 2 * s[b]], 1), "miss": s[b] / 10, "angle": s[b] / 100}


def test_a_ply_of_chunks_is_write_plys_file_byte_for_byte(tmp_path):
    xyz, s = _points(5000)
    crs = local_engineering_crs("test")
    write_ply(tmp_path / "one.ply", xyz, sigma=np.stack([s, s, 2 * s], 1), miss=s / 10, angle=s / 100, crs=crs)
    write_cloud_chunks(tmp_path / "two.ply", _cloud_chunks(xyz, s, 777), lo=xyz.min(0), hi=xyz.max(0),
                       count=len(xyz), crs=crs)
    assert (tmp_path / "two.ply").read_bytes() == (tmp_path / "one.ply").read_bytes()
    v = PlyData.read(str(tmp_path / "two.ply"))["vertex"].data
    assert np.array_equal(v["z"], xyz[:, 2]) and np.array_equal(v["sigma_z"], (2 * s).astype(np.float32))


def test_a_ply_stream_with_the_wrong_count_leaves_no_file(tmp_path):
    with pytest.raises(InputError, match="1 points written, 2 declared"):
        with PlyStream(tmp_path / "c.ply", count=2, fields={}) as out:
            out.write(np.zeros((1, 3)))
    assert list(tmp_path.iterdir()) == []


def test_a_las_of_chunks_holds_write_lass_points(tmp_path):
    xyz, s = _points(5000)
    crs = local_engineering_crs("test")
    write_las(tmp_path / "one.las", xyz, sigma=np.stack([s, s, 2 * s], 1), miss=s / 10, angle=s / 100, crs=crs)
    write_cloud_chunks(tmp_path / "two.las", _cloud_chunks(xyz, s, 777), lo=xyz.min(0), hi=xyz.max(0),
                       count=len(xyz), crs=crs)
    a, b = laspy.read(tmp_path / "one.las"), laspy.read(tmp_path / "two.las")
    assert np.array_equal(a.header.offsets, b.header.offsets) and np.array_equal(a.header.scales, b.header.scales)
    for name in ("X", "Y", "Z", "sigma_x", "sigma_z", "miss_distance", "angle"):
        assert np.array_equal(np.asarray(a[name]), np.asarray(b[name])), name
    assert np.allclose(b.header.mins, xyz.min(0), atol=1e-3)


def test_a_lonlat_dem_of_chunks_is_the_one_shot_lonlat_dem():
    """Points on the Moon around lon 180 (the antimeridian: the wrap about the mean longitude
    matters): the chunked lon/lat DEM has the one-shot grid (to 1e-12 deg), the same counts, and
    heights and sigmas within 1e-9 m (the centre longitude is summed chunk by chunk)."""
    from monostereo.planet import MOON, ecef_from_lla
    from monostereo.products.dem import grid_lonlat, grid_lonlat_chunks, lonlat_points, lonlat_random_sigma

    rng = np.random.default_rng(5)
    n = 30_000
    lat, lon = rng.uniform(-0.3, 0.3, n), rng.uniform(179.6, 180.4, n)
    h = 300 * np.sin(np.radians(lat) * 900) + rng.normal(0, 2, n)
    xyz = ecef_from_lla(np.radians(lat), np.radians(lon), h, MOON, shape="sphere")
    sig = rng.uniform(1.0, 5.0, n)
    llh, c = lonlat_points(xyz, MOON)
    want = lonlat_random_sigma(grid_lonlat(llh, MOON, lon_centre_deg=c, sigma_h=np.maximum(sig, 1e-6), spacing_m=500.0,
                                           fill_holes=4), llh, sig, step_px=1.0, window_px=5.0)

    def chunks():
        return ((xyz[a:a + 4000], sig[a:a + 4000]) for a in range(0, n, 4000))

    got = grid_lonlat_chunks(chunks, MOON, count=n, spacing_m=500.0, fill_holes=4, step_px=1.0, window_px=5.0)
    gw, gg = want.dem.grid, got.dem.grid
    assert gg.shape == gw.shape and abs(gg.x_min - gw.x_min) < 1e-12 and gg.spacing == gw.spacing
    assert abs(got.lon_centre_deg - want.lon_centre_deg) < 1e-12
    assert np.array_equal(got.dem.count, want.dem.count)
    assert np.allclose(got.dem.z, want.dem.z, atol=1e-9, rtol=0, equal_nan=True)
    assert np.allclose(got.dem.sigma, want.dem.sigma, atol=1e-9, rtol=0, equal_nan=True)
    with pytest.raises(InputError, match="count"):
        grid_lonlat_chunks(chunks, MOON, count=n + 1, spacing_m=500.0, step_px=1.0, window_px=5.0)
