"""The lon/lat DEM of a planet-centred job: ``dem_lonlat.tif`` in the body's IAU geographic CRS.

References: issue 4 item 6 (a DEM in planetocentric latitude/longitude/height with the
body's IAU CRS, nodata, a sigma raster); the IAU 2015 CRSs of PROJ (``IAU_2015:30100``
Moon, ``IAU_2015:49900`` Mars, Archinal et al. 2018) and PROJ's ``cart`` conversion
(geodetic <-> geocentric) as the independent implementation the values are checked against;
docs/simulation.md (the default scene: Moon, 50 km, B/H 0.25; its truth DEM is a
height field in the local tangent frame of the manifest).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyproj
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pyproj.crs import GeocentricCRS

from monostereo.errors import InputError
from monostereo.pipeline.demo import write_job_from_manifest
from monostereo.pipeline.reconstruct import reconstruct
from monostereo.pipeline.simulate import simulate_default
from monostereo.planet import EARTH, MARS, MOON, body_crs, ecef_from_lla, geographic_from_fixed, lla_from_ecef
from monostereo.io.products import write_lonlat_dem_products
from monostereo.products.dem import grid_points_lonlat, lonlat_spacing_deg
from monostereo.units import DEGREE, METRE

from test_reconstruct import write_conventional_job

SIZE = 256


@pytest.fixture(scope="module")
def recon(tmp_path_factory):
    """The default scene at 256 px, its job (planet-centred), its reconstruction: (manifest, job, result)."""
    root = tmp_path_factory.mktemp("lonlat")
    m = simulate_default(root / "sim", size=SIZE, seed=3)
    job = write_job_from_manifest(m, root / "job.toml")
    return m, job, reconstruct(job, root / "out")


def _geocentric(geo: pyproj.CRS) -> GeocentricCRS:
    return GeocentricCRS(name=f"{geo.datum.name} geocentric", datum=geo.datum)


def _truth_heights_at(manifest_dir: Path, lon_deg, lat_deg, crs: pyproj.CRS) -> np.ndarray:
    """Heights (m) of the simulator's truth surface above ``crs``'s reference at (lon, lat) (deg).

    Independent of monostereo's geodesy: the truth DEM read with rasterio (a height field
    z(x, y) in the manifest's local frame, bilinear between samples, scipy), the local frame
    from the manifest's origin and axes, and PROJ for lon/lat/h <-> body-fixed. The height
    h along the reference normal with (lon, lat, h) on the surface: Newton on
    f(h) = z_local(P(h)) - z_truth(x, y of P(h)), whose derivative is ~1 (normal ~ up).
    """
    import rasterio
    from scipy.ndimage import map_coordinates

    m = json.loads((manifest_dir / "manifest.json").read_text())
    pf = m["product_frame"]
    origin, R = np.asarray(pf["origin_fixed_m"]), np.asarray(pf["R_fixed_from_local"])
    with rasterio.open(manifest_dir / m["truth_dem"]) as ds:
        z = ds.read(1).astype(float)
        t = ds.transform
    assert t.b == 0 and t.d == 0  # north-up
    to_fixed = pyproj.Transformer.from_crs(crs.to_3d(), _geocentric(crs), always_xy=True)
    h = np.zeros(np.shape(lon_deg))
    for _ in range(8):
        x, y, zz = to_fixed.transform(lon_deg, lat_deg, h)
        loc = (np.stack([x, y, zz], -1) - origin) @ R
        col, row = (loc[..., 0] - t.c) / t.a, (loc[..., 1] - t.f) / t.e
        zt = map_coordinates(z, [row - 0.5, col - 0.5], order=1, mode="constant", cval=np.nan)
        h = h - (loc[..., 2] - zt)
    return h


def _read(path):
    import rasterio

    with rasterio.open(path) as ds:
        return ds.read(1, masked=True).filled(np.nan).astype(float), ds.transform, ds.crs, ds.nodata, ds.profile


@pytest.mark.slow
def test_lonlat_dem_has_the_moon_iau_crs_degrees_and_nodata(recon):
    """rasterio reads dem_lonlat.tif and its sigma with a geographic CRS equal to
    IAU_2015:30100 (Moon 2015 sphere, planetocentric), a north-up geotransform in degrees at
    the scene (lat 0, lon 0), tiled + compressed, nodata -32768; the summary lists both."""
    from pyproj import CRS

    _, _, result = recon
    out = result.out_dir
    moon = CRS.from_user_input("IAU_2015:30100")
    assert result.summary["products"]["dem_lonlat"] == str(out / "dem_lonlat.tif")
    assert result.summary["products"]["dem_lonlat_sigma"] == str(out / "dem_lonlat_sigma.tif")
    local_spacing = result.summary["dem_spacing_m"]
    for name in ("dem_lonlat.tif", "dem_lonlat_sigma.tif"):
        z, t, crs, nodata, profile = _read(out / name)
        assert crs.is_geographic
        assert CRS.from_wkt(crs.to_wkt()).equals(moon)
        assert profile["tiled"] and profile["compress"] == "deflate"
        assert nodata == -32768.0
        assert t.b == 0 and t.d == 0 and t.a == pytest.approx(-t.e) and t.a > 0
        # degrees: the cell is the local DEM's spacing as a meridian arc (0-10 % larger)
        arc_m = np.radians(t.a) * MOON.sphere_radius_m
        assert local_spacing <= arc_m < 1.1 * local_spacing
        lon_c, lat_c = t.c + t.a * z.shape[1] / 2, t.f + t.e * z.shape[0] / 2
        assert abs(lon_c) < 1.0 and abs(lat_c) < 1.0  # the scene spans about +-0.9 deg
        assert np.isnan(z).any() and np.isfinite(z).mean() > 0.5  # nodata where no point fell


@pytest.mark.slow
def test_lonlat_heights_against_the_truth_converted_by_proj(recon):
    """Heights above the IAU sphere at the cell centres against the truth surface converted
    with PROJ: RMSE within 1.5 x the predicted sigma (the RMS over the cells, the RMSE's peer,
    docs/calibration.md; the median until the refitted precision model of the calibration's
    third fit, whose median at this 256 px scene is 1.50 x below the RMSE), as the local DEM,
    and a mean bias below 0.3 sigma (the median). (The local DEM's z above the tangent plane would be 42 m lower on
    average over the reconstructed cells, (x^2 + y^2) / 2R, and fail the bias test.)"""
    m, _, result = recon
    out = result.out_dir
    d, t, crs, _, _ = _read(out / "dem_lonlat.tif")
    s, _, _, _, _ = _read(out / "dem_lonlat_sigma.tif")
    cols, rows = np.meshgrid(np.arange(d.shape[1]) + 0.5, np.arange(d.shape[0]) + 0.5)
    lon, lat = t.c + t.a * cols, t.f + t.e * rows  # north-up (checked in the test above)
    truth = _truth_heights_at(Path(m.out_dir), lon, lat, pyproj.CRS.from_wkt(crs.to_wkt()))
    e = d - truth
    ok = np.isfinite(e)
    assert ok.sum() > 0.9 * np.isfinite(d).sum()
    rmse, bias, pred = float(np.sqrt(np.mean(e[ok] ** 2))), float(np.mean(e[ok])), float(np.nanmedian(s))
    assert np.isfinite(pred) and pred > 0
    pred_rms = float(np.sqrt(np.nanmean(s**2)))
    assert rmse < 1.5 * pred_rms, (rmse, pred_rms)
    assert abs(bias) < 0.3 * pred, (bias, pred)
    # the same statistics as the local DEM: its RMSE and predicted sigma agree within 10 %
    ev = result.summary["evaluation"]
    assert rmse == pytest.approx(ev["dem"]["rmse"], rel=0.1)
    assert pred == pytest.approx(ev["predicted_sigma_z_m"], rel=0.1)


@pytest.mark.slow
def test_conventional_frame_job_and_the_switch_write_no_lonlat_dem(recon, tmp_path):
    """A job in the paper's conventional frame (no planet) has no lon/lat grid to give, and
    ``[outputs] dem_lonlat = false`` turns it off for a planet-centred job (resumed at
    stage 7, the products)."""
    m, job, result = recon
    write_conventional_job(m, job, tmp_path / "conv.toml", outputs={"report": False, "cloud": False, "ortho": False})
    res = reconstruct(tmp_path / "conv.toml", tmp_path / "conv")
    assert (tmp_path / "conv" / "dem.tif").exists()
    assert not list((tmp_path / "conv").glob("dem_lonlat*"))
    assert not any(k.startswith("dem_lonlat") for k in res.summary["products"])

    # the switch: a copy of the planet-centred run, its products stage again
    shutil.copytree(result.out_dir / "stages", tmp_path / "off" / "stages")
    text = Path(job).read_text(encoding="utf-8").replace("\n[truth]", "\n[outputs]\ndem_lonlat = false\n\n[truth]", 1)
    (Path(job).parent / "job_off.toml").write_text(text)
    res = reconstruct(Path(job).parent / "job_off.toml", tmp_path / "off", start=7)
    assert (tmp_path / "off" / "dem.tif").exists()
    assert not list((tmp_path / "off").glob("dem_lonlat*"))


# ----------------------------------------------------------------------------------------
# the conversion against PROJ
# ----------------------------------------------------------------------------------------
_MOON_GEO = body_crs(MOON)
_MOON_TO_FIXED = pyproj.Transformer.from_crs(_MOON_GEO.to_3d(), _geocentric(_MOON_GEO), always_xy=True)
_MARS_GEO = body_crs(MARS)  # IAU_2015:49900, the sphere of 3396190 m
_MARS_SPHERE_TO_FIXED = pyproj.Transformer.from_crs(_MARS_GEO.to_3d(), _geocentric(_MARS_GEO), always_xy=True)
#: PROJ's geodetic -> geocentric on the Mars IAU 2015 ellipsoid (a, c of Archinal et al. 2018)
_MARS_ELLIPSOID_TO_FIXED = pyproj.Transformer.from_pipeline(
    "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step +proj=cart +a=3396190 +b=3376200"
)
_EARTH_TO_FIXED = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)


def _angle_m(lat1, lon1, lat2, lon2, radius):
    """Horizontal distance (m) of two nearby (lat, lon) in degrees on a sphere of ``radius``."""
    dlon = (np.asarray(lon2) - lon1 + 180.0) % 360.0 - 180.0
    return radius * np.radians(np.hypot(np.asarray(lat2) - lat1, dlon * np.cos(np.radians(lat1))))


@settings(max_examples=150, deadline=None)
@given(
    lat=st.floats(-89.99, 89.99),
    lon=st.floats(-180.0, 180.0),
    h=st.floats(-20e3, 500e3),
    which=st.sampled_from(["moon sphere", "mars sphere", "mars ellipsoid", "earth"]),
)
def test_fixed_to_lonlat_h_against_proj_hypothesis(lat, lon, h, which):
    """PROJ turns (lon, lat, h) into body-fixed x, y, z; ours turns it back to < 1 mm (and
    ours forward agrees with PROJ to < 1 mm): the Moon and Mars IAU 2015 spheres
    (planetocentric, what dem_lonlat uses), the Mars IAU 2015 ellipsoid (planetographic,
    ``lla_from_ecef(shape="ellipsoid")``) and WGS 84 (EPSG:4979 -> EPSG:4978)."""
    body, tr, shape = {
        "moon sphere": (MOON, _MOON_TO_FIXED, "sphere"),
        "mars sphere": (MARS, _MARS_SPHERE_TO_FIXED, "sphere"),
        "mars ellipsoid": (MARS, _MARS_ELLIPSOID_TO_FIXED, "ellipsoid"),
        "earth": (EARTH, _EARTH_TO_FIXED, "ellipsoid"),
    }[which]
    xyz = np.array(tr.transform(lon, lat, h), dtype=float)
    lat2, lon2, h2 = lla_from_ecef(xyz, body, shape=shape)
    assert abs(h2 - h) < 1e-3 * METRE
    assert _angle_m(lat, lon, np.degrees(lat2), np.degrees(lon2), body.equatorial_radius_m + h) < 1e-3 * METRE
    ours = ecef_from_lla(lat * DEGREE, lon * DEGREE, h, body, shape=shape)
    assert np.linalg.norm(ours - xyz) < 1e-3 * METRE
    if which != "mars ellipsoid":  # the DEM's conversion: the reference of the body's own CRS
        glon, glat, gh = geographic_from_fixed(xyz, body)
        assert abs(gh - h) < 1e-3 * METRE
        assert _angle_m(lat, lon, glat, glon, body.equatorial_radius_m + h) < 1e-3 * METRE


def test_fixed_to_lonlat_h_against_proj_fixed_set():
    """The same as the hypothesis test on 2000 fixed random points per body, vectorised."""
    rng = np.random.default_rng(7)
    lat, lon, h = rng.uniform(-89.9, 89.9, 2000), rng.uniform(-180, 180, 2000), rng.uniform(-10e3, 200e3, 2000)
    for body, tr in ((MOON, _MOON_TO_FIXED), (MARS, _MARS_SPHERE_TO_FIXED), (EARTH, _EARTH_TO_FIXED)):
        xyz = np.stack(tr.transform(lon, lat, h), -1)
        glon, glat, gh = geographic_from_fixed(xyz, body)
        assert np.max(np.abs(gh - h)) < 1e-3 * METRE
        assert np.max(_angle_m(lat, lon, glat, glon, body.equatorial_radius_m)) < 1e-3 * METRE


# ----------------------------------------------------------------------------------------
# gridding
# ----------------------------------------------------------------------------------------
def test_lonlat_grid_across_the_antimeridian_is_contiguous(tmp_path):
    """A patch of the Mars sphere centred on lon 180 deg: one grid of ~0.4 deg (not 360 deg)
    whose heights are the points' heights above the IAU_2015:49900 sphere, written with that
    CRS; the tilted plane h = 100 m + 500 m/deg x (lon - 180) comes back at the cell centres."""
    import rasterio

    rng = np.random.default_rng(3)
    lon = rng.uniform(179.8, 180.2, 40_000)
    lat = rng.uniform(-0.2, 0.2, 40_000)
    h = 100.0 + 500.0 * (lon - 180.0)
    xyz = ecef_from_lla(lat * DEGREE, lon * DEGREE, h, MARS, shape="sphere")
    ll = grid_points_lonlat(xyz, MARS, spacing_m=2000.0, sigma_h=np.full(len(h), 2.0))
    g = ll.dem.grid
    centre = ll.lon_centre_deg  # the circular mean: 180 or just below (-180, 180]
    assert -180.0 < centre <= 180.0 and abs((centre + 180.0) % 360.0 - 180.0) > 179.99
    assert g.width * g.spacing < 0.5 and g.x_min < centre < g.x_min + g.width * g.spacing
    X, _ = g.cell_centres()
    v = ll.dem.valid
    assert v.mean() > 0.9
    np.testing.assert_allclose(ll.dem.z[v], 100.0 + 500.0 * ((X[v] % 360.0) - 180.0), atol=0.05 * METRE)
    assert np.nanmax(ll.dem.sigma) < 2.0  # propagated: several points per cell
    paths = write_lonlat_dem_products(tmp_path, ll)
    with rasterio.open(paths["dem_lonlat"]) as ds:
        assert pyproj.CRS.from_wkt(ds.crs.to_wkt()).equals(body_crs(MARS))
        assert ds.tags()["MONOSTEREO_LATITUDE"] == "planetocentric"
        assert ds.transform.c == pytest.approx(g.x_min)


def test_lonlat_spacing_is_the_meridian_arc_in_whole_cells_per_degree():
    """500 m on the Moon (R = 1737.4 km) is 1/60.65 deg -> 60 cells/deg; 30 m on WGS 84 at
    45 deg (meridian radius 6367.4 km) is 1/3704.3 deg -> 3700 cells/deg; bad input names itself."""
    assert 1 / lonlat_spacing_deg(500.0, MOON) == pytest.approx(60.0)
    assert 1 / lonlat_spacing_deg(30.0, EARTH, 45.0, shape="ellipsoid") == pytest.approx(3700.0)
    with pytest.raises(InputError, match="spacing_m"):
        lonlat_spacing_deg(-1.0, MOON)
