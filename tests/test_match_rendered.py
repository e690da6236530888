"""End to end: matching on a pair rendered by ``monostereo.simulate`` (ray-cast real DEM).

Scene: matplotlib's jacksboro SRTM DEM (90 m samples placed 20 m apart: relief 750 m,
mean slope 45 deg) on the Moon's curvature, with moon.png
as albedo, Lambertian shading with the sun at 40 deg elevation, photon and read noise,
8-bit frames. The truth of a pixel of frame 1 is its exact ray-terrain intersection
(``simulate.cast_rays``) projected into frame 2 with the core's ``project``.
"""

from __future__ import annotations

import numpy as np
import pytest

from monostereo import Camera, Pose, project
from monostereo.match import dense_match, dense_points, depth_range_of_points, match_tie_points
from monostereo.planet import MOON, LocalTangentFrame
from monostereo.simulate import NoiseModel, cast_rays, jacksboro_dem, moon_albedo, render, sun_direction, terrain_from_dem
from monostereo.units import DEGREE

FRAME = LocalTangentFrame(MOON, 0.0, 0.0)
H = 25e3  # m above the frame origin
BASE = 0.15 * H


def _scene():
    dem = jacksboro_dem()[60:260, 80:280]
    dem = dem - np.median(dem)
    terrain = terrain_from_dem(FRAME, dem, spacing=20.0, albedo=moon_albedo(dem.shape))
    cam = Camera(0.016, pixel_pitch=10e-6, image_size=(192, 192))  # ground pixel ~16 m

    def pose(x_local, phi):
        return Pose(FRAME.fixed_from_local([x_local, 0.0, H]), FRAME.R_fixed_from_local @ Pose.from_opk([0, 0, 0], 0.0, phi, 0.0).rotation)

    p1, p2 = pose(0.0, 0.0), pose(BASE, float(np.arctan2(BASE, H)))
    sun = sun_direction(40 * DEGREE, 120 * DEGREE)
    noise = NoiseModel()
    imgs = [render(terrain, cam, p, samples=4, sun_dir=sun, noise=noise, seed=i).image for i, p in enumerate((p1, p2))]
    return terrain, cam, p1, p2, imgs


@pytest.fixture(scope="module")
def scene():
    return _scene()


def _truth(terrain, cam, p1, p2, colrow1):
    """Exact frame-2 pixels of frame-1 pixels, and the local surface points."""
    origin = FRAME.local_from_fixed(p1.position[None])[0]
    dirs = cam.ray_from_photo(cam.photo_from_pixel(colrow1)) @ p1.rotation.T @ FRAME.R_fixed_from_local
    t, _ = cast_rays(terrain, origin, dirs)
    local = origin + t[:, None] * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    ok = np.isfinite(t)
    c2 = np.full_like(colrow1, np.nan)
    c2[ok] = cam.pixel_from_photo(project(FRAME.fixed_from_local(local[ok]), p2, cam))
    return c2, local


def _depths(terrain, p1):
    z0, z1 = float(terrain.heights.min()), float(terrain.heights.max())
    (x0, x1), (y0, y1) = terrain.x_range, terrain.y_range
    box = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)])
    return depth_range_of_points(FRAME.fixed_from_local(box), p1)


def test_rendered_pair_tie_points_are_subpixel(scene):
    """SIFT tie points filtered by the true poses: median error < 0.5 px against the
    ray-cast truth (measured 0.28 px: the renderer's box-filtered, shaded frames are
    smoother than the bicubic synthetic ones, so SIFT localises less well)."""
    terrain, cam, p1, p2, (i1, i2) = scene
    tp = match_tie_points(i1, i2, camera=cam, pose1=p1, pose2=p2)
    c2, _ = _truth(terrain, cam, p1, p2, tp.colrow1)
    err = np.linalg.norm(tp.colrow2 - c2, axis=1)
    assert len(tp) >= 20 and np.nanmedian(err) < 0.5


def test_rendered_pair_dense_matching_and_heights(scene):
    """Dense matching of the rendered pair: median error < 0.3 px against the ray-cast truth
    (measured 0.14 px; 0.16 px with SGBM's own sub-pixel), > 90 % of the overlap valid;
    heights from dense_points agree with the terrain to a median of 1/3 of the height a
    1-px disparity error makes (H^2 / (f_px B), 104 m here; measured 15 m)."""
    terrain, cam, p1, p2, (i1, i2) = scene
    depths = _depths(terrain, p1)
    dm = dense_match(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=depths)
    c2, _ = _truth(terrain, cam, p1, p2, dm.colrow1)
    err = np.linalg.norm(dm.colrow2 - c2, axis=1)
    assert np.nanmedian(err) < 0.3
    assert dm.fraction_valid > 0.9
    inter, _ = dense_points(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=depths, step=7)
    ok = inter.flags == 0
    local = FRAME.local_from_fixed(inter.xyz[ok])
    dz = local[:, 2] - terrain.height_at(local[:, 0], local[:, 1])
    dz_per_px = H**2 / (cam.camera_matrix_px()[0, 0] * BASE)
    assert np.median(np.abs(dz)) < dz_per_px / 3
