"""Benchmark of monostereo's full dense stage against OpenCV StereoSGBM alone (same run).

A 512 x 512 pair rendered by ``monostereo.simulate.render`` (jacksboro DEM on the Moon,
moon.png albedo, sensor noise; H = 25 km, B/H = 0.15). Measured in the same run:

* the PEER: one ``cv2.StereoSGBM.compute`` (MODE_SGBM_3WAY, same block size and search
  range) on the already rectified 8-bit pair: what one would call by hand;
* ``monostereo.match.dense_match``: rectification from the poses + SGBM in both directions
  + left-right check + Lucas-Kanade sub-pixel refinement + mapping back to the original
  images (and the same with ``subpixel="sgbm"``).

Prints the times, the ratio to the peer, and the median error (px) of the matches against
the ray-cast truth. Run: ``.venv/bin/python benchmarks/dense.py``.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from monostereo import Camera, Pose, project
from monostereo.match import dense_match, depth_range_of_points, normalize_to_uint8, rectify_pair, stretch_limits
from monostereo.planet import MOON, LocalTangentFrame
from monostereo.simulate import NoiseModel, cast_rays, jacksboro_dem, moon_albedo, render, sun_direction, terrain_from_dem
from monostereo.units import DEGREE

FRAME = LocalTangentFrame(MOON, 0.0, 0.0)
H, BASE, SIZE = 25e3, 0.15 * 25e3, 512


def scene():
    dem = jacksboro_dem()[:, :]
    dem = dem - np.median(dem)
    terrain = terrain_from_dem(FRAME, dem, spacing=20.0, albedo=moon_albedo(dem.shape))
    cam = Camera(0.016 * SIZE / 192 * 0.5, pixel_pitch=10e-6, image_size=(SIZE, SIZE))

    def pose(x, phi):
        return Pose(FRAME.fixed_from_local([x, 0.0, H]), FRAME.R_fixed_from_local @ Pose.from_opk([0, 0, 0], 0, phi, 0).rotation)

    p1, p2 = pose(0.0, 0.0), pose(BASE, float(np.arctan2(BASE, H)))
    sun = sun_direction(40 * DEGREE, 120 * DEGREE)
    imgs = [render(terrain, cam, p, samples=4, sun_dir=sun, noise=NoiseModel(), seed=i).image for i, p in enumerate((p1, p2))]
    z0, z1 = float(terrain.heights.min()), float(terrain.heights.max())
    (x0, x1), (y0, y1) = terrain.x_range, terrain.y_range
    box = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)])
    return terrain, cam, p1, p2, imgs, depth_range_of_points(FRAME.fixed_from_local(box), p1)


def truth(terrain, cam, p1, p2, colrow1):
    origin = FRAME.local_from_fixed(p1.position[None])[0]
    dirs = cam.ray_from_photo(cam.photo_from_pixel(colrow1)) @ p1.rotation.T @ FRAME.R_fixed_from_local
    t, _ = cast_rays(terrain, origin, dirs)
    local = origin + t[:, None] * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    ok = np.isfinite(t)
    out = np.full_like(colrow1, np.nan)
    out[ok] = cam.pixel_from_photo(project(FRAME.fixed_from_local(local[ok]), p2, cam))
    return out


def best_of(fn, n=3):
    times = []
    for _ in range(n):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return min(times), result


def main():
    terrain, cam, p1, p2, (i1, i2), depths = scene()
    rp = rectify_pair(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=depths)
    lim = stretch_limits([rp.image1, rp.image2], [rp.mask1, rp.mask2])
    left, right = normalize_to_uint8(rp.image1, limits=lim), normalize_to_uint8(rp.image2, limits=lim)
    b = 5
    sgbm = cv2.StereoSGBM_create(minDisparity=rp.min_disparity, numDisparities=rp.num_disparities, blockSize=b,
                                 P1=8 * b * b, P2=32 * b * b, uniquenessRatio=10, speckleWindowSize=100,
                                 speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    t_peer, _ = best_of(lambda: sgbm.compute(left, right))
    print(f"pair {SIZE} x {SIZE} px, rectified {rp.shape[1]} x {rp.shape[0]}, disparities "
          f"[{rp.min_disparity}, {rp.min_disparity + rp.num_disparities})")
    print(f"peer  cv2.StereoSGBM.compute (one direction, rectified):  {t_peer * 1e3:8.1f} ms")
    for sub in ("lk", "sgbm"):
        t_ours, dm = best_of(lambda: dense_match(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=depths, subpixel=sub))
        err = np.linalg.norm(dm.colrow2 - truth(terrain, cam, p1, p2, dm.colrow1), axis=1)
        print(f"ours  dense_match(subpixel={sub!r:6}) full stage:            {t_ours * 1e3:8.1f} ms  "
              f"ratio {t_ours / t_peer:5.2f} x peer; {len(dm)} matches, {dm.fraction_valid:.1%} valid, "
              f"median error {np.nanmedian(err):.3f} px, p90 {np.nanpercentile(err, 90):.3f} px")


if __name__ == "__main__":
    main()
