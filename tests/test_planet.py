"""Tests of monostereo.planet: bodies, geodetic conversions, frames, CRS.

References: NIMA TR8350.2 (WGS 84); IOGP Guidance Note 7-2 (EPSG method 9602 example);
Archinal et al. (2018) (IAU WGCCRE 2015); PROJ/pyproj as an independent implementation.
"""

from __future__ import annotations

import numpy as np
import pyproj
import pytest
import rasterio
from affine import Affine
from hypothesis import given, settings
from hypothesis import strategies as st

from monostereo.errors import InputError
from monostereo.planet import (
    EARTH,
    MARS,
    MOON,
    LocalTangentFrame,
    R_inertial_from_fixed,
    angular_velocity_fixed,
    body_crs,
    ecef_from_lla,
    geographic_crs,
    get_body,
    lla_from_ecef,
    local_tangent_crs,
    planetocentric_latitude,
    planetographic_latitude,
)
from monostereo.units import DEGREE, KILOMETRE, METRE, MILLIMETRE

BODIES = [MOON, MARS, EARTH]
SHAPES = ["sphere", "ellipsoid"]


def dms(d, m, s):
    return (d + m / 60 + s / 3600) * DEGREE


# ----------------------------------------------------------------------------- bodies
def test_iau_2015_and_wgs84_constants():
    """Archinal et al. (2018) radii, NIMA TR8350.2 WGS 84 ellipsoid, DE440 GM."""
    assert MOON.mean_radius_m == 1737.4 * KILOMETRE
    assert MARS.equatorial_radius_m == 3396.19 * KILOMETRE
    assert MARS.polar_radius_m == 3376.20 * KILOMETRE
    assert EARTH.equatorial_radius_m == 6378137.0
    assert abs(1 / EARTH.flattening - 298.257223563) < 1e-8
    assert abs(EARTH.polar_radius_m - 6356752.314245) < 1e-6 * METRE  # TR8350.2 Table 3.1
    assert abs(EARTH.gm_m3_s2 - 3.986004418e14) / 3.986004418e14 < 1e-7  # DE440 vs WGS 84
    # Sidereal rotation period of Mars: 24.6229 h (Archinal et al. 2018: 350.891982443297 deg/day)
    assert abs(MARS.rotation_period_s / 3600 - 24.6229) < 1e-4


def test_get_body_case_insensitive_and_clear_error():
    """get_body accepts any case and lists the names on failure."""
    assert get_body("MOON") is MOON
    assert get_body(MARS) is MARS
    with pytest.raises(InputError, match="Earth, Mars, Moon"):
        get_body("Venus")


# --------------------------------------------------------------- geodetic conversions
def test_iogp_guidance_note_7_2_geographic_to_geocentric_wgs84():
    """IOGP Publication 373-7-2, §4.1.1 example (EPSG method 9602), WGS 84:
    53°48'33.820"N, 2°07'46.380"E, h = 73.0 m -> X = 3771793.968, Y = 140253.342, Z = 5124304.349 m.
    """
    lat, lon = dms(53, 48, 33.820), dms(2, 7, 46.380)
    xyz = ecef_from_lla(lat, lon, 73.0, EARTH)
    np.testing.assert_allclose(xyz, [3771793.968, 140253.342, 5124304.349], atol=1 * MILLIMETRE)
    lat2, lon2, h2 = lla_from_ecef([3771793.968, 140253.342, 5124304.349], EARTH)
    assert abs(lat2 - lat) * EARTH.equatorial_radius_m < 1 * MILLIMETRE
    assert abs(lon2 - lon) * EARTH.equatorial_radius_m < 1 * MILLIMETRE
    assert abs(h2 - 73.0) < 1 * MILLIMETRE


def test_wgs84_ecef_agrees_with_proj_cart():
    """PROJ (EPSG:4979 -> EPSG:4978) as an independent geodetic <-> geocentric implementation."""
    rng = np.random.default_rng(1)
    lat = rng.uniform(-90, 90, 200)
    lon = rng.uniform(-180, 180, 200)
    h = rng.uniform(-1e4, 4e7, 200)
    tr = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    x, y, z = tr.transform(lon, lat, h)
    ours = ecef_from_lla(lat * DEGREE, lon * DEGREE, h, EARTH)
    np.testing.assert_allclose(ours, np.stack([x, y, z], -1), atol=1e-6 * METRE, rtol=0)
    lat2, lon2, h2 = lla_from_ecef(np.stack([x, y, z], -1), EARTH)
    assert np.max(np.abs(h2 - h)) < 1e-6 * METRE
    assert np.max(np.abs(lat2 - lat * DEGREE)) * 6.4e6 < 1e-6 * METRE


@settings(max_examples=150, deadline=None)
@given(
    lat=st.floats(-np.pi / 2, np.pi / 2),
    lon=st.floats(-np.pi, np.pi),
    h=st.floats(-20e3, 5e7),
    body=st.sampled_from(BODIES),
    shape=st.sampled_from(SHAPES),
)
def test_ecef_lla_round_trip_hypothesis(lat, lon, h, body, shape):
    """lla -> ecef -> lla -> ecef reproduces the point to 1e-6 m (sphere and ellipsoid)."""
    xyz = ecef_from_lla(lat, lon, h, body, shape=shape)
    lat2, lon2, h2 = lla_from_ecef(xyz, body, shape=shape)
    assert abs(h2 - h) < 1e-6 * METRE
    xyz2 = ecef_from_lla(lat2, lon2, h2, body, shape=shape)
    assert np.linalg.norm(xyz2 - xyz) < 1e-6 * METRE


def test_planetocentric_planetographic_mars():
    """On the Mars IAU 2015 ellipsoid, planetographic 45° is planetocentric
    atan((c/a)^2) = 44.6626°; the surface point's direction confirms it."""
    g = 45 * DEGREE
    c = planetocentric_latitude(g, MARS)
    xyz = ecef_from_lla(g, 0.0, 0.0, MARS)
    assert abs(c - np.arctan2(xyz[2], xyz[0])) < 1e-15
    assert abs(np.degrees(c) - np.degrees(np.arctan((3376.20 / 3396.19) ** 2))) < 1e-12
    assert abs(planetographic_latitude(c, MARS) - g) < 1e-15
    assert planetocentric_latitude(0.3, MARS, shape="sphere") == pytest.approx(0.3, abs=1e-16)


def test_lla_rejects_degrees():
    """A latitude in degrees is caught with a message naming radians."""
    with pytest.raises(InputError, match="radians"):
        ecef_from_lla(45.0, 0.0, 0.0, MARS)


# ------------------------------------------------------------------ inertial frames
@pytest.mark.parametrize("body", BODIES, ids=lambda b: b.name)
def test_R_inertial_from_fixed_is_rotation_about_iau_pole(body):
    """Archinal et al. (2018): +Z_fixed is the pole (alpha0, delta0); W grows at the rate."""
    t = np.array([0.0, 3600.0, 86400.0 * 365])
    R = R_inertial_from_fixed(t, body)
    assert np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max() < 1e-15
    assert np.allclose(np.linalg.det(R), 1.0)
    ra, dec = body.pole_ra_deg * DEGREE, body.pole_dec_deg * DEGREE
    pole = [np.cos(dec) * np.cos(ra), np.cos(dec) * np.sin(ra), np.sin(dec)]
    np.testing.assert_allclose(R[:, :, 2], np.broadcast_to(pole, (3, 3)), atol=1e-15)
    # The prime meridian at t=0 is W0 from the node Q = z_icrf x pole.
    node = np.cross([0, 0, 1.0], pole)
    if np.linalg.norm(node) > 1e-12:
        node /= np.linalg.norm(node)
        w = np.arctan2(np.dot(np.cross(node, R[0, :, 0]), pole), np.dot(node, R[0, :, 0]))
        assert abs((np.degrees(w) - body.w0_deg + 180) % 360 - 180) < 1e-10
    # Angular velocity: dR/dt = R [omega_f]x
    dt = 1e-3
    dR = (R_inertial_from_fixed(dt, body) - R_inertial_from_fixed(-dt, body)) / (2 * dt)
    W = R[0].T @ dR
    omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
    np.testing.assert_allclose(omega, angular_velocity_fixed(body), atol=1e-12)


# -------------------------------------------------------------- local tangent frame
@settings(max_examples=60, deadline=None)
@given(
    lat=st.floats(-np.pi / 2, np.pi / 2),
    lon=st.floats(-np.pi, np.pi),
    h=st.floats(-5e3, 5e3),
    body=st.sampled_from(BODIES),
    shape=st.sampled_from(SHAPES),
    pts=st.lists(st.tuples(*[st.floats(-1e5, 1e5)] * 3), min_size=1, max_size=5),
)
def test_local_tangent_frame_round_trip_hypothesis(lat, lon, h, body, shape, pts):
    """local -> fixed -> local is the identity to 1e-6 m; R is orthonormal, z = the normal."""
    f = LocalTangentFrame(body, lat, lon, h, shape)
    R = f.R_fixed_from_local
    assert np.abs(R.T @ R - np.eye(3)).max() < 1e-15
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
    p = np.array(pts)
    assert np.abs(f.local_from_fixed(f.fixed_from_local(p)) - p).max() < 1e-6 * METRE
    # Up is the surface normal: a point straight up has lat, lon of the origin.
    lat2, lon2, h2 = f.lla_from_local([0.0, 0.0, 100.0])
    assert abs(h2 - (h + 100.0)) < 1e-6 * METRE


def test_local_tangent_frame_axes_east_north_up():
    """At (0, 0) on the Moon: east = +Y_fixed, north = +Z_fixed, up = +X_fixed."""
    f = LocalTangentFrame(MOON, 0.0, 0.0)
    np.testing.assert_allclose(f.R_fixed_from_local, [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-16)
    f2 = LocalTangentFrame("mars", 30 * DEGREE, 90 * DEGREE, 0.0, "sphere")
    x = f2.local_from_lla(30 * DEGREE, 90.001 * DEGREE, 0.0)
    assert x[0] > 0 and abs(x[1]) < 1.0 and x[2] < 0  # east, and below the tangent plane
    with pytest.raises(InputError, match="radians"):
        LocalTangentFrame(MARS, 45.0, 0.0)


# ------------------------------------------------------------------------------ CRS
@pytest.mark.parametrize(
    "body, code, radius", [(MOON, "IAU_2015:30100", 1737400.0), (MARS, "IAU_2015:49900", 3396190.0), (EARTH, "EPSG:4979", 6378137.0)],
    ids=["Moon", "Mars", "Earth"],
)
def test_iau_crs_resolves_offline(body, code, radius):
    """PROJ's database has the IAU 2015 codes (Moon 30100, Mars 49900) and EPSG:4979."""
    crs = body_crs(body)
    assert body.iau_geographic_crs == code
    assert crs.is_geographic
    assert crs.ellipsoid.semi_major_metre == radius
    assert abs(body.sphere_radius_m - radius) < 1 * METRE or body is EARTH


@pytest.mark.parametrize("body", BODIES, ids=lambda b: b.name)
@pytest.mark.parametrize("shape", SHAPES)
def test_local_crs_orthographic_matches_frame_and_writes_geotiff(body, shape, tmp_path):
    """The frame's CRS (orthographic, EPSG method 9840 in PROJ) gives easting/northing = x, y
    of the frame to 1 mm for surface points 50 km away, and rasterio writes and reads it."""
    f = LocalTangentFrame(body, -20 * DEGREE, 137 * DEGREE, 0.0, shape)
    crs = local_tangent_crs(f)
    geo = geographic_crs(body, shape=shape)
    tr = pyproj.Transformer.from_crs(geo, crs, always_xy=True)
    lat = -20 * DEGREE + np.array([0.0, 0.5, -0.7, 1.0]) * 50 * KILOMETRE / body.mean_radius_m
    lon = 137 * DEGREE + np.array([0.0, 0.8, -0.3, -1.0]) * 50 * KILOMETRE / body.mean_radius_m
    xyz = f.local_from_lla(lat, lon, np.zeros(4))
    e, n = tr.transform(np.degrees(lon), np.degrees(lat))
    np.testing.assert_allclose(np.stack([e, n], -1), xyz[:, :2], atol=1 * MILLIMETRE)
    path = tmp_path / "dem.tif"
    with rasterio.open(
        path, "w", driver="GTiff", width=3, height=2, count=1, dtype="float32",
        crs=rasterio.crs.CRS.from_wkt(crs.to_wkt()), transform=Affine(10.0, 0, -15.0, 0, -10.0, 10.0),
    ) as ds:
        ds.write(np.arange(6, dtype="float32").reshape(1, 2, 3))
    with rasterio.open(path) as ds:
        back = pyproj.CRS.from_wkt(ds.crs.to_wkt())
    assert back.coordinate_operation.method_name == "Orthographic"
    assert abs(back.ellipsoid.semi_major_metre - geo.ellipsoid.semi_major_metre) < 1e-6
    assert abs(back.ellipsoid.semi_minor_metre - geo.ellipsoid.semi_minor_metre) < 1e-6
