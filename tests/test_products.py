"""Products: DEM gridding, GeoTIFF DEMs, orthoimages, hillshades, DEM error statistics.

Tolerances are physical (metres). The gridding references are analytic surfaces (a plane,
a paraboloid) whose cell-centre heights are known in closed form, and the inverse-variance
weighted mean (e.g. Taylor, "An Introduction to Error Analysis", 2nd ed., section 7.2:
mean = sum(w z) / sum(w), sigma = 1 / sqrt(sum w), w = 1 / sigma^2).
"""

from __future__ import annotations

import matplotlib.image as mimage
import numpy as np
import pytest
import rasterio
from hypothesis import given, settings
from hypothesis import strategies as st
from pyproj import CRS

from monostereo.errors import InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, project
from monostereo.io.products import read_dem, write_dem, write_dem_products, write_hillshade_png, write_orthoimage
from monostereo.io.raster import DEFAULT_NODATA, local_engineering_crs, read_geotiff
from monostereo.products.dem import (
    NMAD_FACTOR,
    GridSpec,
    bilinear_sample,
    dem_error_stats,
    grid_points,
    resample_to_grid,
    sample_grid,
)
from monostereo.products.hillshade import hillshade
from monostereo.products.ortho import orthoimage
from monostereo.units import METRE, MILLIMETRE

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _points(f, n, extent=(0.0, 0.0, 4000.0, 3000.0), seed=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(extent[0], extent[2], n)
    y = rng.uniform(extent[1], extent[3], n)
    return np.column_stack([x, y, f(x, y)])


# ----------------------------------------------------------------------------------------
# GridSpec
# ----------------------------------------------------------------------------------------
def test_gridspec_geometry_and_transform_round_trip():
    g = GridSpec.from_bounds(-12.0, 3.0, 88.0, 41.0, 10.0)
    assert (g.x_min, g.y_max, g.width, g.height) == (-20.0, 50.0, 11, 5)
    assert g.bounds == (-20.0, 0.0, 90.0, 50.0)
    assert tuple(g.transform)[:6] == (10.0, 0.0, -20.0, 0.0, -10.0, 50.0)
    assert GridSpec.from_transform(g.transform, g.shape) == g
    X, Y = g.cell_centres()
    assert X[0, 0] == -15.0 and Y[0, 0] == 45.0 and Y[-1, 0] == 5.0
    col, row = g.colrow_from_xy(X, Y)
    np.testing.assert_allclose(col, np.arange(11)[None, :].repeat(5, 0))
    np.testing.assert_allclose(row, np.arange(5)[:, None].repeat(11, 1))


def test_gridspec_derived_spacing_is_nice():
    xyz = _points(lambda x, y: 0 * x, 10_000)
    g = GridSpec.from_points(xyz)
    # sqrt(4000*3000*4/1e4) = 69.3 m -> 100 m
    assert g.spacing == 100.0 and g.width == 40 and g.height == 30


def test_gridspec_rejects_bad_values():
    with pytest.raises(InputError, match="spacing"):
        GridSpec(0, 0, -1.0, 3, 3)
    with pytest.raises(InputError, match="width"):
        GridSpec(0, 0, 1.0, 0, 3)
    with pytest.raises(InputError, match="north-up"):
        GridSpec.from_transform((1, 0.1, 0, 0, -1, 0), (3, 3))


# ----------------------------------------------------------------------------------------
# gridding
# ----------------------------------------------------------------------------------------
def test_plane_is_reproduced():
    """A tilted plane (slopes 0.3 and -0.2) gridded from scattered points: exact at cell centres."""

    def plane(x, y):
        return 100.0 + 0.3 * x - 0.2 * y

    xyz = _points(plane, 200_000)
    dem = grid_points(xyz, spacing=50.0)
    X, Y = dem.grid.cell_centres()
    err = dem.z - plane(X, Y)
    assert dem.valid.all()
    assert np.abs(err).max() < 1 * MILLIMETRE
    # without the slope correction the plain cell mean is biased by up to slope x offset
    raw = grid_points(xyz, spacing=50.0, slope_correction=False)
    assert np.abs(raw.z - plane(X, Y)).max() > 0.1 * METRE


def test_paraboloid_is_reproduced_within_the_curvature_bias():
    """z = a (x-x0)^2 + b (y-y0)^2: a cell mean is biased by (a + b) s^2 / 12 (mean of a square)."""
    a, b = 2e-5, 1e-5

    def para(x, y):
        return a * (x - 1500.0) ** 2 + b * (y - 1200.0) ** 2

    s = 25.0
    xyz = _points(para, 400_000)
    dem = grid_points(xyz, spacing=s)
    X, Y = dem.grid.cell_centres()
    err = dem.z - para(X, Y)
    bias = (a + b) * s**2 / 12  # 1.6 mm
    inner = err[1:-1, 1:-1]
    assert abs(np.median(inner) - bias) < 0.5 * MILLIMETRE
    assert np.abs(inner).max() < 5 * bias + 5 * MILLIMETRE
    assert np.abs(err).max() < 0.1 * METRE  # edge cells: one-sided gradients


def test_inverse_variance_weights_and_propagated_sigma():
    """Two points in one cell: z = 0 (sigma 1 m) and z = 10 m (sigma 0.1 m)."""
    g = GridSpec(0.0, 10.0, 10.0, 1, 1)
    xyz = np.array([[5.0, 5.0, 0.0], [5.0, 5.0, 10.0]])
    dem = grid_points(xyz, sigma_z=np.array([1.0, 0.1]), grid=g)
    assert dem.weighted and dem.count[0, 0] == 2
    np.testing.assert_allclose(dem.z[0, 0], 1000.0 / 101.0, rtol=1e-12)
    np.testing.assert_allclose(dem.sigma[0, 0], 1.0 / np.sqrt(101.0), rtol=1e-12)
    plain = grid_points(xyz, grid=g)
    assert not plain.weighted
    np.testing.assert_allclose(plain.z[0, 0], 5.0)
    np.testing.assert_allclose(plain.scatter[0, 0], np.sqrt(50.0))
    np.testing.assert_allclose(plain.sigma[0, 0], np.sqrt(50.0) / np.sqrt(2.0))


def test_sigma_raster_matches_the_actual_error():
    """Noisy flat ground, per-point sigmas 0.2..2 m: (z_cell / sigma_cell) has unit spread."""
    rng = np.random.default_rng(3)
    n = 200_000
    xyz = _points(lambda x, y: 0 * x, n, seed=4)
    sz = rng.uniform(0.2, 2.0, n)
    xyz[:, 2] = rng.normal(size=n) * sz
    dem = grid_points(xyz, sigma_z=sz, spacing=100.0, slope_correction=False)
    ratio = dem.z / dem.sigma
    assert abs(np.std(ratio) - 1.0) < 0.05
    # the weighted mean is more precise than the plain one
    plain = grid_points(xyz, spacing=100.0, slope_correction=False)
    assert np.sqrt(np.mean(dem.z**2)) < 0.8 * np.sqrt(np.mean(plain.z**2))


def test_nodata_holes_and_filling():
    g = GridSpec(0.0, 100.0, 10.0, 10, 10)
    X, Y = g.cell_centres()
    keep = np.ones(g.shape, bool)
    keep[4:6, 4:6] = False  # an interior hole of 4 cells
    keep[0, :3] = False  # a gap on the border
    xyz = np.column_stack([X[keep], Y[keep], (X + Y)[keep]])
    dem = grid_points(xyz, grid=g)
    assert not dem.valid[4:6, 4:6].any() and not dem.valid[0, :3].any()
    assert (dem.count[~keep] == 0).all() and (dem.count[keep] == 1).all()
    filled = grid_points(xyz, grid=g, fill_holes=4)
    assert filled.filled[4:6, 4:6].all() and filled.filled.sum() == 4
    assert not filled.valid[0, :3].any(), "holes touching the border are left"
    np.testing.assert_allclose(filled.z[4:6, 4:6], (X + Y)[4:6, 4:6], atol=1e-9)  # harmonic fill of a plane
    assert np.isnan(filled.sigma[4:6, 4:6]).all()
    assert not grid_points(xyz, grid=g, fill_holes=3).filled.any(), "a 4-cell hole exceeds fill_holes=3"


def test_points_outside_the_grid_and_on_its_edges():
    g = GridSpec(0.0, 10.0, 5.0, 2, 2)
    xyz = np.array([[10.0, 0.0, 1.0], [0.0, 10.0, 2.0], [10.1, 5.0, 3.0], [-0.1, 5.0, 4.0]])
    dem = grid_points(xyz, grid=g)
    assert dem.n_outside == 2 and dem.n_points == 2
    assert dem.z[1, 1] == 1.0 and dem.z[0, 0] == 2.0


def test_gridding_rejects_bad_input():
    xyz = _points(lambda x, y: x, 100)
    bad = xyz.copy()
    bad[0, 2] = np.inf
    with pytest.raises(InputError, match="NaN or inf"):
        grid_points(bad, spacing=10.0)
    with pytest.raises(InputError, match="sigma_z"):
        grid_points(xyz, sigma_z=np.zeros(100), spacing=10.0)
    with pytest.raises(InputError, match="without spacing"):
        grid_points(xyz, bounds=(0, 0, 1, 1))


# ----------------------------------------------------------------------------------------
# GeoTIFF DEMs
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["local", "iau"])
def test_dem_geotiff_readable_by_rasterio(tmp_path, kind):
    crs = local_engineering_crs("Moon product frame at 10N 20E") if kind == "local" else CRS.from_user_input(
        "IAU_2015:30100"
    )
    xyz = _points(lambda x, y: 0.01 * x + 1000.0, 20_000)
    xyz = xyz[(xyz[:, 0] > 500) | (xyz[:, 1] > 500)]  # leave a nodata corner
    dem = grid_points(xyz, spacing=100.0)
    paths = write_dem_products(tmp_path, dem, crs=crs.to_wkt())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dem.tif", "dem_count.tif", "dem_sigma.tif"]
    with rasterio.open(paths["dem"]) as ds:
        assert ds.transform == dem.grid.transform and ds.shape == dem.grid.shape
        assert ds.nodata == DEFAULT_NODATA and ds.dtypes == ("float32",)
        assert ds.profile["tiled"] and ds.profile["compress"] == "deflate"
        assert ds.descriptions == ("height z up (m)",)
        z = ds.read(1, masked=True)
    assert z.mask[-1, 0] and not z.mask[0, -1]
    np.testing.assert_allclose(z.filled(np.nan), dem.z, atol=1e-4, equal_nan=True)
    d = read_dem(paths["dem"], georeferenced=True)
    grid, z2, crs2 = d.grid, d.z, d.crs
    assert grid == dem.grid and crs2.is_exact_same(crs)
    np.testing.assert_allclose(z2, dem.z, atol=1e-4, equal_nan=True)
    with rasterio.open(paths["count"]) as ds:
        np.testing.assert_array_equal(ds.read(1), dem.count)
    s = read_geotiff(paths["sigma"])
    np.testing.assert_allclose(s.data, dem.sigma, rtol=1e-6, equal_nan=True)


def test_dem_in_the_product_frame_crs_of_the_planet_module(tmp_path):
    """The CRS of monostereo.planet.LocalTangentFrame survives GeoTIFF and LAS intact."""
    planet = pytest.importorskip("monostereo.planet")
    from monostereo.io.cloud import read_las, write_las

    crs = planet.local_tangent_crs(planet.LocalTangentFrame(planet.get_body("moon"), np.radians(10.0), np.radians(20.0)))
    xyz = _points(lambda x, y: 0.01 * x, 5000)
    dem = grid_points(xyz, spacing=100.0)
    back = read_dem(write_dem(tmp_path / "dem.tif", dem, crs=crs)).crs
    assert back.is_exact_same(crs)
    with rasterio.open(tmp_path / "dem.tif") as ds:
        assert CRS.from_wkt(ds.crs.to_wkt()).equals(crs)  # also through the GeoTIFF keys alone
    assert read_las(write_las(tmp_path / "p.las", xyz, crs=crs)).crs.equals(crs)


def test_write_dem_float64(tmp_path):
    dem = grid_points(_points(lambda x, y: 1.7e6 + 0 * x, 1000), spacing=500.0)
    p = write_dem(tmp_path / "d.tif", dem, crs=None, dtype="float64")
    g = read_geotiff(p)
    assert g.data.dtype == np.float64 and g.crs is None
    np.testing.assert_allclose(g.data, dem.z, equal_nan=True)


# ----------------------------------------------------------------------------------------
# interpolation
# ----------------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(
    st.floats(-3, 3),
    st.floats(-3, 3),
    st.floats(-100, 100),
    st.lists(st.tuples(st.floats(0, 6), st.floats(0, 4)), min_size=1, max_size=20),
)
def test_bilinear_reproduces_linear_functions(a, b, c, pts):
    rows, cols = np.indices((5, 7))
    img = a * cols + b * rows + c
    p = np.array(pts)
    v = bilinear_sample(img, p[:, 0], p[:, 1])
    np.testing.assert_allclose(v, a * p[:, 0] + b * p[:, 1] + c, atol=1e-9)


def test_bilinear_nodata_and_outside():
    img = np.arange(12.0).reshape(3, 4)
    img[1, 1] = np.nan
    v = bilinear_sample(img, np.array([1.0, 0.5, 2.0, 3.0, -0.01, 3.01]), np.array([1.0, 0.5, 1.0, 2.0, 1.0, 1.0]))
    assert np.isnan(v[0]) and np.isnan(v[1]) and v[2] == 6.0 and v[3] == 11.0
    assert np.isnan(v[4]) and np.isnan(v[5])


def test_sample_grid_at_cell_centres():
    g = GridSpec(0.0, 30.0, 10.0, 4, 3)
    X, Y = g.cell_centres()
    z = X - 2 * Y
    np.testing.assert_allclose(sample_grid(g, z, np.array([15.0, 20.0]), np.array([25.0, 20.0])), [-35.0, -20.0])


def test_resample_truth_onto_a_dem_grid():
    """A truth DEM on a finer, shifted grid compared with a coarse DEM of the same plane: zero error."""
    truth_grid = GridSpec(-3.0, 103.0, 2.0, 53, 53)
    X, Y = truth_grid.cell_centres()
    truth = 5.0 + 0.1 * X - 0.3 * Y
    dem = grid_points(_points(lambda x, y: 5.0 + 0.1 * x - 0.3 * y, 50_000, extent=(0, 0, 100, 100)), spacing=10.0)
    s = dem_error_stats(dem, resample_to_grid(truth_grid, truth, dem.grid))
    assert s["n"] == 100 and s["rmse"] < 1 * MILLIMETRE


def test_read_dem_window_resamples_as_the_whole_file(tmp_path):
    """read_dem(bounds=) reads only the part under a DEM (+2 cells): the truth resampled from it
    equals the truth resampled from the whole file (the pipeline's truth comparison), and an
    irregular surface makes any off-by-one-cell window show."""
    from monostereo.products.dem import Dem

    g = GridSpec(-500.0, 800.0, 7.5, 180, 150)
    X, Y = g.cell_centres()
    z = 100.0 * np.sin(X / 37.0) * np.cos(Y / 23.0) + 0.01 * X * Y
    dem = Dem(g, z, np.full(z.shape, np.nan), np.ones(z.shape, np.int32), np.full(z.shape, np.nan),
              np.zeros(z.shape, bool), weighted=False, n_points=z.size)
    path = write_dem(tmp_path / "truth.tif", dem, crs=local_engineering_crs("test"), dtype="float64")
    target = GridSpec(-123.0, 411.0, 20.0, 30, 25)  # inside, not aligned with the file's cells
    whole = read_dem(path)
    g_all, z_all = whole.grid, whole.z
    part = read_dem(path, bounds=target.bounds)
    g_win, z_win = part.grid, part.z
    assert z_win.size < 0.3 * z_all.size  # 600 x 500 m of 1350 x 1125 m, + 2 cells
    a, b = resample_to_grid(g_all, z_all, target), resample_to_grid(g_win, z_win, target)
    assert np.isfinite(a).all()
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9 * METRE)
    edge = GridSpec(-700.0, 900.0, 20.0, 20, 20)  # half outside the file: NaN there in both
    a, b = resample_to_grid(g_all, z_all, edge), resample_to_grid(read_dem(path, bounds=edge.bounds).grid, read_dem(path, bounds=edge.bounds).z, edge)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_allclose(b[np.isfinite(b)], a[np.isfinite(a)], rtol=0, atol=1e-9 * METRE)


# ----------------------------------------------------------------------------------------
# orthoimage
# ----------------------------------------------------------------------------------------
def test_orthoimage_through_a_real_camera(tmp_path):
    """A nadir frame from 5 km; image = 2 col + 3 row (bilinear-exact), terrain z = 0.01 x."""
    cam = Camera(0.05, pixel_pitch=10e-6, image_size=(300, 200))
    pose = Pose.from_opk([0.0, 0.0, 5000.0], 0.0, 0.0, 0.0)
    rows, cols = np.indices((200, 300))
    image = (2.0 * cols + 3.0 * rows).astype(np.float32)
    g = GridSpec.from_bounds(-400.0, -300.0, 400.0, 300.0, 20.0)
    X, Y = g.cell_centres()
    z = 0.01 * X
    z[0, 0] = np.nan

    def to_pixel(xyz):
        return cam.pixel_from_photo(project(xyz, pose, cam))

    ortho = orthoimage(image, g, z, to_pixel)
    cr = to_pixel(np.column_stack([X.ravel(), Y.ravel(), np.nan_to_num(z).ravel()])).reshape(*g.shape, 2)
    inside = (cr[..., 0] >= 0) & (cr[..., 0] <= 299) & (cr[..., 1] >= 0) & (cr[..., 1] <= 199) & np.isfinite(z)
    assert inside.any() and (~inside).any()  # the frame covers 300 m x 200 m of the 800 m x 600 m grid
    np.testing.assert_allclose(ortho[inside], (2 * cr[..., 0] + 3 * cr[..., 1])[inside], rtol=1e-5, atol=1e-3)
    assert np.isnan(ortho[~inside]).all()
    # the image mask is honoured and small blocks give the same result
    valid = np.ones(image.shape, bool)
    valid[:, :150] = False
    masked = orthoimage(image, g, z, to_pixel, valid=valid, block_rows=3)
    assert np.isnan(masked[inside & (cr[..., 0] < 149)]).all()
    np.testing.assert_array_equal(masked[inside & (cr[..., 0] > 151)], ortho[inside & (cr[..., 0] > 151)])
    p = write_orthoimage(tmp_path / "ortho.tif", ortho, g, crs=local_engineering_crs("test"))
    back = read_geotiff(p)
    assert back.transform == g.transform
    np.testing.assert_allclose(back.data, ortho, equal_nan=True)


def test_orthoimage_checks_the_projection_output():
    g = GridSpec(0.0, 2.0, 1.0, 2, 2)
    with pytest.raises(InputError, match="project returned shape"):
        orthoimage(np.zeros((4, 4)), g, np.zeros((2, 2)), lambda p: p)


# ----------------------------------------------------------------------------------------
# hillshade
# ----------------------------------------------------------------------------------------
def test_hillshade_lambert_values():
    """Flat: sin(altitude); a 45-degree slope facing the sun at 45 degrees: fully lit (1)."""
    rows, cols = np.indices((6, 6)).astype(float)
    s = 10.0
    x, y = cols * s, -rows * s
    np.testing.assert_allclose(hillshade(np.zeros((6, 6)), s, altitude_deg=30.0), 0.5, atol=1e-12)
    facing_west = x * 1.0  # rises to the east: normal tilted 45 deg to the west
    np.testing.assert_allclose(hillshade(facing_west, s, azimuth_deg=270.0, altitude_deg=45.0), 1.0, atol=1e-12)
    np.testing.assert_allclose(hillshade(facing_west, s, azimuth_deg=90.0, altitude_deg=45.0), 0.0, atol=1e-12)
    facing_north = -y * 1.0
    np.testing.assert_allclose(hillshade(facing_north, s, azimuth_deg=0.0, altitude_deg=45.0), 1.0, atol=1e-12)


def test_hillshade_pngs(tmp_path):
    data = jacksboro_sample()
    z = data["elevation"].astype(float)[:120, :150]
    z[50:60, 70:80] = np.nan
    p = write_hillshade_png(tmp_path / "hs.png", z, 90.0)
    assert p.read_bytes()[:8] == PNG_SIGNATURE
    img = mimage.imread(p)
    assert img.shape == (120, 150, 4)
    assert img[55, 75, 3] == 0 and img[10, 10, 3] == 1.0
    q = write_hillshade_png(tmp_path / "hs_fig.png", z, 90.0, colour_bar=True, scale_bar=True, title="Jacksboro")
    assert q.read_bytes()[:8] == PNG_SIGNATURE and mimage.imread(q).shape[0] > 200
    assert sorted(x.name for x in tmp_path.iterdir()) == ["hs.png", "hs_fig.png"]


def jacksboro_sample():
    """matplotlib's real DEM sample (SRTM 3 arc-second, Jacksboro fault), SPEC section 5."""
    import matplotlib.cbook

    return matplotlib.cbook.get_sample_data("jacksboro_fault_dem.npz")


# ----------------------------------------------------------------------------------------
# error statistics
# ----------------------------------------------------------------------------------------
def test_dem_error_stats_known_values():
    truth = np.zeros((2, 5))
    dem = np.array([[1.0, -1.0, 2.0, -2.0, 0.0], [DEFAULT_NODATA, np.nan, 0.0, 0.0, 0.0]])
    truth[1, 4] = np.nan
    s = dem_error_stats(dem, truth, nodata=DEFAULT_NODATA)
    e = np.array([1.0, -1.0, 2.0, -2.0, 0.0, 0.0, 0.0])
    assert s["n"] == 7
    assert s["fill_fraction"] == pytest.approx(7 / 9)
    assert s["rmse"] == pytest.approx(np.sqrt(np.mean(e**2)))
    assert s["nmad"] == pytest.approx(NMAD_FACTOR * 1.0)  # median |e - 0| = 1
    assert s["p99"] == pytest.approx(np.percentile(np.abs(e), 99))
    assert s["mean"] == 0.0 and s["median"] == 0.0 and s["max_abs"] == 2.0


def test_nmad_equals_sigma_for_normal_errors():
    rng = np.random.default_rng(7)
    e = rng.normal(0.0, 2.0, (400, 500))
    e[0, :50] = 1e4  # outliers: the RMSE explodes, the NMAD does not
    s = dem_error_stats(e + 100.0, np.full(e.shape, 100.0))
    assert s["nmad"] == pytest.approx(2.0, rel=0.02)
    assert s["rmse"] > 10


def test_dem_error_stats_edge_cases():
    s = dem_error_stats(np.full((2, 2), np.nan), np.zeros((2, 2)))
    assert s["n"] == 0 and s["fill_fraction"] == 0.0 and np.isnan(s["rmse"])
    with pytest.raises(InputError, match="resample the truth"):
        dem_error_stats(np.zeros((2, 2)), np.zeros((3, 2)))


def test_without_outlier_cells_removes_spikes_and_the_ring_then_fills_small_holes():
    """``products.dem.without_outlier_cells`` on a gridded noisy plane (0.5 m) with a gross error:
    the spike cell and the outer ring go (``removed``), the spike's one-cell hole is filled from
    its rim (``filled``, within 1 m of its neighbours' median), the other cells are kept to the last bit,
    and a DEM filled before cleaning is refused (the filled cells would hide the removed)."""
    from monostereo.errors import InputError
    from monostereo.products.dem import grid_points, without_outlier_cells

    x, y = np.meshgrid(np.arange(0.5, 30.0), np.arange(0.5, 30.0))
    z = 0.2 * x - 0.1 * y + np.random.default_rng(5).normal(0.0, 0.5, x.shape)  # a noisy plane (m)
    z_spiked = z.copy()
    z_spiked[15, 15] += 500.0
    pts = np.column_stack([x.ravel(), y.ravel(), z_spiked.ravel()])
    dem = grid_points(pts, spacing=1.0, bounds=(0.0, 0.0, 30.0, 30.0), slope_correction=False)
    clean = without_outlier_cells(dem, fill_holes=4)
    spike = np.unravel_index(np.nanargmax(dem.z), dem.z.shape)
    assert clean.filled[spike] and abs(clean.z[spike] - np.nanmedian(dem.z[spike[0] - 1:spike[0] + 2, spike[1] - 1:spike[1] + 2])) < 1.0
    assert clean.removed[0].all() and clean.removed[-1].all() and not clean.removed[1:-1, 1:-1].any()
    inner = np.zeros(dem.z.shape, bool)
    inner[1:-1, 1:-1] = True
    inner[spike] = False
    np.testing.assert_array_equal(clean.z[inner], dem.z[inner])
    assert np.isnan(clean.sigma[clean.removed]).all() and (clean.count[clean.removed] == 0).all()
    with pytest.raises(InputError, match="fill_holes=0"):
        without_outlier_cells(clean, fill_holes=0)


def test_slope_correction_keeps_an_edge_cell_error_out_of_its_own_gradient():
    """A plane (slope 0.3 east) whose points fill only the western 40 % of the easternmost
    column of cells, the points of that column 20 m too high: the column comes out 20 m high
    (its gradient is the one-sided difference of the two next cells inward, its points' mean
    15 m west of its centre). With the difference of the cell and its neighbour (the rule
    before) the cell's own error enters the gradient that moves it by 0.3 spacings, and the
    iterated correction settles at 20 / (1 - 0.3) = 28.6 m (measured)."""
    s = 50.0

    def plane(x, y):
        return 100.0 + 0.3 * x

    # a regular lattice, 5 x 5 points per full cell, symmetric about its centre (no slope
    # correction there); the last column of cells holds the points at x = 3955 and 3965 only
    x, y = np.meshgrid(np.arange(5.0, 3970.0, 10.0), np.arange(5.0, 1000.0, 10.0))
    xyz = np.column_stack([x.ravel(), y.ravel(), plane(x.ravel(), y.ravel())])
    last = xyz[:, 0] >= 3950.0
    xyz[last, 2] += 20.0
    dem = grid_points(xyz, grid=GridSpec(0.0, 1000.0, s, 80, 20))
    X, Y = dem.grid.cell_centres()
    err = dem.z - plane(X, Y)
    np.testing.assert_allclose(err[:, -1], 20.0, atol=1 * MILLIMETRE)
    assert np.abs(err[:, :-1]).max() < 1 * MILLIMETRE
