"""Renderer and terrain of monostereo.simulate: geometry of the rendered image, exact intersection.

References: the collinearity projection of the geometry core (``monostereo.project``) is the
reference for where a surface point appears; a brute-force fine ray march (0.25 m steps +
bisection, scipy's RegularGridInterpolator for the bilinear surface) is the reference for
the exact ray-bilinear-patch intersection.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from scipy.interpolate import RegularGridInterpolator

from monostereo import Camera, Distortion, Pose, project
from monostereo.errors import InputError
from monostereo.planet import MOON, LocalTangentFrame
from monostereo.simulate import (
    NoiseModel,
    Terrain,
    cast_rays,
    jacksboro_dem,
    moon_albedo,
    render,
    sun_direction,
    terrain_from_dem,
)
from monostereo.units import DEGREE, METRE, MILLIMETRE

FRAME = LocalTangentFrame(MOON, 0.0, 0.0)
H = 50e3 * METRE


def plane_terrain(spacing=20.0, n=401, albedo=0.2, slope=(0.05, -0.03)):
    """A tilted plane (exactly bilinear) on the Moon's curvature, centred on the origin."""
    x = (np.arange(n) - (n - 1) / 2) * spacing
    y = x[::-1]  # north-up rows
    dem = slope[0] * x[None, :] + slope[1] * y[:, None]
    return terrain_from_dem(FRAME, dem, spacing=spacing, albedo=np.full(dem.shape, albedo))


def dem_terrain(spacing=30.0, relief=3.0, crop=slice(100, 220)):
    dem = jacksboro_dem()[crop, crop]
    dem = (dem - np.median(dem)) * relief
    return terrain_from_dem(FRAME, dem, spacing=spacing, albedo=moon_albedo(dem.shape))


def nadir_pose(height=H, opk=(0.0, 0.0, 0.0), offset=(0.0, 0.0)):
    s = FRAME.fixed_from_local([offset[0], offset[1], height])
    return Pose(s, FRAME.R_fixed_from_local @ Pose.from_opk([0, 0, 0], *opk).rotation)


def centroid(diff, guess, half=6):
    c, r = int(round(guess[0])), int(round(guess[1]))
    win = diff[r - half:r + half + 1, c - half:c + half + 1]
    rows, cols = np.mgrid[r - half:r + half + 1, c - half:c + half + 1]
    return np.array([(win * cols).sum() / win.sum(), (win * rows).sum() / win.sum()])


def marker_offset(terrain, camera, pose, ground_xy, samples=64):
    """Rendered centroid of a bright albedo marker minus its projection (pixels)."""
    gx = int(round((ground_xy[0] - terrain.x0) / terrain.spacing))
    gy = int(round((ground_xy[1] - terrain.y0) / terrain.spacing))
    xy = (terrain.x0 + gx * terrain.spacing, terrain.y0 + gy * terrain.spacing)
    alb = terrain.albedo.copy()
    alb[gy - 1:gy + 2, gx - 1:gx + 2] = 0.9  # a 3x3-sample bright square, symmetric about (gx, gy)
    marked = terrain.with_albedo(alb)
    sun = sun_direction(60 * DEGREE, 30 * DEGREE)
    base = render(terrain, camera, pose, samples=samples, sun_dir=sun).radiance
    spot = render(marked, camera, pose, samples=samples, sun_dir=sun).radiance
    point = terrain.fixed_from_local(terrain.surface_points(*xy))
    expected = camera.pixel_from_photo(project(point[None], pose, camera))[0]
    return centroid(spot - base, expected) - expected


def test_marker_at_nadir_lands_where_project_says():
    """A bright albedo square on a tilted plane appears where collinearity puts it (< 0.1 px)."""
    terrain = plane_terrain()
    cam = Camera(20 * MILLIMETRE, pixel_pitch=10e-6, image_size=(96, 96))  # GSD 25 m, marker ~ 4 px
    err = marker_offset(terrain, cam, nadir_pose(), (130.0, -70.0))
    assert np.hypot(*err) < 0.1


@pytest.mark.parametrize("corner", [(1, 1), (-1, 1), (1, -1), (-1, -1)])
def test_marker_at_frame_corners_with_distortion(corner):
    """At the frame corners of a distorted, tilted camera the marker still lands on project (< 0.1 px)."""
    terrain = plane_terrain(spacing=40.0, n=551)
    # corner radius 0.25 f: the distortion moves the corners by ~ 4 px
    cam = Camera(10 * MILLIMETRE, principal_point=(0.05 * MILLIMETRE, -0.03 * MILLIMETRE), pixel_pitch=20e-6,
                 image_size=(200, 150), distortion=Distortion(k1=-0.2, k2=0.05, p1=5e-4, p2=-3e-4))
    pose = nadir_pose(height=25e3, opk=(2 * DEGREE, -3 * DEGREE, 10 * DEGREE))
    # ground point seen ~ 10 px inside the requested corner
    w, h = cam.image_size
    cr = np.array([w / 2 + corner[0] * (w / 2 - 12), h / 2 - corner[1] * (h / 2 - 12)])
    o = terrain.local_from_fixed(pose.position)
    d = cam.ray_from_photo(cam.photo_from_pixel(cr[None])) @ pose.rotation.T @ terrain.R_fixed_from_local
    t, _ = cast_rays(terrain, o, d)
    ground = o + t[0] * d[0]
    err = marker_offset(terrain, cam, pose, ground[:2], samples=36)
    assert np.hypot(*err) < 0.1
    # the test discriminates: ignoring the distortion would put the marker > 0.5 px away
    plain = cam.without_distortion()
    off = plain.pixel_from_photo(project(terrain.fixed_from_local(ground)[None], pose, plain))[0] - cr
    assert np.hypot(*off) > 0.5


def _march(terrain, o, d, step=0.25):
    rows, cols = terrain.shape
    xs = terrain.x0 + terrain.spacing * np.arange(cols)
    ys = terrain.y0 + terrain.spacing * np.arange(rows)
    f = RegularGridInterpolator((ys, xs), terrain.heights, method="linear", bounds_error=False, fill_value=np.nan)
    zmax, zmin = terrain.heights.max(), terrain.heights.min()
    t0, t1 = (zmax - o[2]) / d[2], (zmin - o[2]) / d[2]
    t = np.arange(t0, t1 + step, step)
    p = o + t[:, None] * d
    g = p[:, 2] - f(p[:, [1, 0]])
    below = np.flatnonzero(g <= 0)
    if len(below) == 0:
        return np.nan
    k = below[0]
    a, b = t[k - 1], t[k]

    def gap(tt):
        q = o + tt * d
        return q[2] - f([[q[1], q[0]]])[0]

    for _ in range(60):
        m = 0.5 * (a + b)
        a, b = (m, b) if gap(m) > 0 else (a, m)
    return 0.5 * (a + b)


def test_exact_intersection_matches_fine_ray_march():
    """Exact ray x bilinear-patch hits agree with a 0.25 m ray march + bisection to < 1 mm."""
    terrain = dem_terrain()
    rng = np.random.default_rng(3)
    o = np.array([0.0, 0.0, 5e3])
    errs = []
    for _ in range(16):
        target = np.array([*rng.uniform(-1200, 1200, 2), 0.0])
        target[2] = terrain.height_at(target[0], target[1])
        # include steep views (60-75 deg off nadir): hits behind ridges, many cells walked
        elev = rng.uniform(15, 80) * DEGREE
        az = rng.uniform(0, 2 * np.pi)
        start = target + 4e3 * np.array([np.cos(elev) * np.sin(az), np.cos(elev) * np.cos(az), np.sin(elev)])
        d = (target - start) / np.linalg.norm(target - start)
        t, _ = cast_rays(terrain, start, d[None])
        ref = _march(terrain, start, d)
        errs.append(abs(t[0] - ref))
    assert max(errs) < 1e-3 * METRE


@settings(max_examples=40, deadline=None)
@given(st.floats(-800, 800), st.floats(-800, 800), st.floats(20, 89), st.floats(0, 360))
@example(192.0, 45.0, 28.0, 5.0)  # touches a crease (a cell edge, y = 45 m) where the surface drops away
@example(15.0, 15.0, 35.0, 45.0)  # through a grid node
def test_ray_to_a_surface_point_never_passes_it(x, y, elev_deg, az_deg):
    """Property: a ray from above the terrain aimed at a surface point hits at that point or before it."""
    terrain = dem_terrain()
    p = terrain.surface_points(x, y)
    e, a = np.radians(elev_deg), np.radians(az_deg)
    start = p + 900.0 * np.array([np.sin(a), np.cos(a), np.tan(e)])  # stays over the grid
    assume(start[2] > terrain.height_at(start[0], start[1]) + 1.0)
    t, _ = cast_rays(terrain, start, (p - start)[None])
    dist = np.linalg.norm(p - start)
    assert np.isfinite(t[0]) and t[0] <= dist + 1e-6


def test_rays_missing_the_terrain_are_masked():
    """Pixels looking past the terrain's edge are marked as misses and rendered black."""
    terrain = plane_terrain(n=41)  # 800 m square, much smaller than the 4 km footprint
    cam = Camera(0.002, pixel_pitch=10e-6, image_size=(80, 80))  # 2 km footprint
    r = render(terrain, cam, nadir_pose(height=5e3), samples=1)
    assert 0 < r.hit.mean() < 1
    assert np.all(r.image[r.hit_fraction == 0] == 0)
    assert r.hit[40, 40] and not r.hit[0, 0]


def test_noise_is_seeded_and_16_bit_output():
    """Same seed -> same noisy frame; 16-bit output spans the 16-bit range."""
    terrain = dem_terrain()
    cam = Camera(0.05, pixel_pitch=10e-6, image_size=(64, 64))
    noise = NoiseModel(read_noise_e=20.0)
    a = render(terrain, cam, nadir_pose(height=8e3), noise=noise, seed=5, bit_depth=16)
    b = render(terrain, cam, nadir_pose(height=8e3), noise=noise, seed=5, bit_depth=16)
    c = render(terrain, cam, nadir_pose(height=8e3), noise=noise, seed=6, bit_depth=16)
    assert a.image.dtype == np.uint16 and np.array_equal(a.image, b.image) and not np.array_equal(a.image, c.image)
    assert a.image.max() > 255
    # photon noise: the DN scatter of the noisy minus the clean frame is about sqrt(signal)
    clean = a.radiance * noise.signal_e / noise.full_well_e * 65535
    resid = a.image - clean
    expected = np.sqrt(a.radiance * noise.signal_e + noise.read_noise_e ** 2) / noise.full_well_e * 65535
    assert 0.9 < np.std(resid / expected) < 1.1


def test_shadows_darken_only():
    """Cast shadows at a low sun only ever remove light, and do remove some on real relief."""
    terrain = dem_terrain()
    cam = Camera(0.004, pixel_pitch=10e-6, image_size=(64, 64))  # 1.3 km footprint
    sun = sun_direction(15 * DEGREE, 120 * DEGREE)
    lit = render(terrain, cam, nadir_pose(height=8e3), sun_dir=sun, shadows=False).radiance
    shaded = render(terrain, cam, nadir_pose(height=8e3), sun_dir=sun, shadows=True).radiance
    assert np.all(shaded <= lit + 1e-12) and (shaded < lit - 1e-6).mean() > 0.02


def test_bad_inputs_raise_input_error():
    """Non-square sample counts, bad bit depths and bad albedo are refused with the value named."""
    terrain = plane_terrain(n=11)
    cam = Camera(0.1, pixel_pitch=10e-6, image_size=(8, 8))
    with pytest.raises(InputError, match="samples = 3"):
        render(terrain, cam, nadir_pose(), samples=3)
    with pytest.raises(InputError, match="bit_depth = 12"):
        render(terrain, cam, nadir_pose(), bit_depth=12)
    with pytest.raises(InputError, match="albedo"):
        Terrain(FRAME, 0.0, 0.0, 1.0, np.zeros((3, 3)), -np.ones((3, 3)))


def test_truth_heights_include_the_curvature_drop():
    """z_up of a flat DEM is the drop of the Moon's sphere below the tangent plane, sqrt(R^2 - rho^2) - R."""
    terrain = terrain_from_dem(FRAME, np.zeros((3, 3)), spacing=10e3, albedo=np.ones((3, 3)))
    r = MOON.sphere_radius_m
    assert terrain.heights[0, 0] == pytest.approx(np.sqrt(r * r - 2e8) - r, abs=1e-6)
    assert terrain.heights[1, 1] == 0.0
