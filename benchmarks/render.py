"""Render speed: rays per second of the default scene at 1024 x 1024 x 4 samples per pixel.

Run:  .venv/bin/python benchmarks/render.py [--size 1024] [--samples 4]

Measures, in the same run:
  * the numba renderer (exact ray x bilinear-patch intersection, two-level 2-D DDA, Lambertian
    shading, as in the default scene): first frame (camera rays built by Camera.ray_from_photo)
    and next frame (camera rays cached: they do not depend on the pose); then the next frame
    with cast shadows (a second, exact ray to the sun per lit sample);
  * the share of pixels whose rays walked more than twice the median number of grid cells
    (rays that graze or pass behind relief: occlusions);
  * the PEER: a plain vectorised numpy fixed-step ray march of the same rays (step = half a
    grid cell, first sign change refined by one secant step), on a random subset of rays.
    It is the obvious way to ray-cast a height field without a compiled kernel; it is
    slower AND approximate, so its error against the exact hit is printed too.
"""

from __future__ import annotations

import argparse
import os
import time
import tomllib

import numpy as np

from monostereo.pipeline.simulate import build_scene
from monostereo.simulate.render import _camera_rays_cached, camera_rays, cast_rays, render
from monostereo.io.scene import default_scene_toml, parse_scene


def numpy_march(terrain, origin, dirs, step):
    """Vectorised fixed-step ray march: t of the first crossing (NaN = miss), product frame."""
    h = terrain.heights
    rows, cols = h.shape
    zmax, zmin = h.max(), h.min()
    t0 = (zmax - origin[2]) / dirs[:, 2]
    t1 = (zmin - origin[2]) / dirs[:, 2]
    n = int(np.ceil(np.max(t1 - t0) / step)) + 1
    out = np.full(len(dirs), np.nan)
    prev_t = t0.copy()
    prev_g = np.full(len(dirs), np.inf)
    active = np.ones(len(dirs), bool)
    for k in range(n):
        t = t0 + k * step
        p = origin + t[:, None] * dirs
        gx = (p[:, 0] - terrain.x0) / terrain.spacing
        gy = (p[:, 1] - terrain.y0) / terrain.spacing
        inside = (gx >= 0) & (gx <= cols - 1) & (gy >= 0) & (gy <= rows - 1) & active
        j = np.clip(np.floor(gx).astype(int), 0, cols - 2)
        i = np.clip(np.floor(gy).astype(int), 0, rows - 2)
        u, v = gx - j, gy - i
        z = h[i, j] * (1 - u) * (1 - v) + h[i, j + 1] * u * (1 - v) + h[i + 1, j] * (1 - u) * v + h[i + 1, j + 1] * u * v
        g = np.where(inside, p[:, 2] - z, np.inf)
        hit = inside & (g <= 0) & np.isfinite(prev_g)
        out[hit] = prev_t[hit] + (t[hit] - prev_t[hit]) * prev_g[hit] / (prev_g[hit] - g[hit])
        active &= ~hit
        prev_t, prev_g = t, g
        if not active.any():
            break
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--peer-rays", type=int, default=1 << 16)
    args = ap.parse_args()

    cfg = parse_scene(tomllib.loads(default_scene_toml(size=args.size)), source="(default scene)")
    geom = build_scene(cfg)
    terrain, camera, pose = geom.terrain, geom.camera, geom.poses[0]
    kw = dict(samples=args.samples, shadows=cfg.terrain.shadows, sun_dir=geom.sun_local)

    render(terrain, camera, pose, samples=1)  # JIT warm-up (loads the numba cache)
    _camera_rays_cached.cache_clear()  # the first frame below builds its camera rays
    first = render(terrain, camera, pose, **kw)
    second = render(terrain, camera, geom.poses[-1], **kw)
    shadowed = render(terrain, camera, geom.poses[-1], **{**kw, "shadows": True})
    steps = first.steps
    med = float(np.median(steps))
    share = float((steps > 2 * med).mean())

    # the peer, on a random subset of the same primary rays
    rng = np.random.default_rng(0)
    dirs_cam = camera_rays(camera, args.samples)
    idx = rng.choice(len(dirs_cam), size=min(args.peer_rays, len(dirs_cam)), replace=False)
    R_fl = terrain.R_fixed_from_local
    d = dirs_cam[idx] @ (R_fl.T @ pose.rotation).T
    o = R_fl.T @ (pose.position - terrain.origin_fixed)
    tic = time.perf_counter()
    t_peer = numpy_march(terrain, o, d, terrain.spacing / 2)
    peer_s = time.perf_counter() - tic
    tic = time.perf_counter()
    t_exact, _ = cast_rays(terrain, o, d)
    exact_s = time.perf_counter() - tic
    err = np.abs(t_peer - t_exact)
    peer_rate = len(idx) / peer_s
    print(f"default scene {args.size} x {args.size} x {args.samples} spp, terrain {terrain.shape[0]} x "
          f"{terrain.shape[1]} samples at {terrain.spacing:.1f} m, shadows {cfg.terrain.shadows}, {os.cpu_count()} cpus, load average {os.getloadavg()[0]:.1f}")
    print(f"numba renderer, first frame (camera rays built): {first.rays / first.seconds / 1e6:6.2f} M rays/s "
          f"({first.seconds:.2f} s)")
    print(f"numba renderer, next frame (camera rays cached): {second.rays / second.seconds / 1e6:6.2f} M rays/s "
          f"({second.seconds:.2f} s)")
    print(f"numba renderer, next frame with cast shadows:    {shadowed.rays / shadowed.seconds / 1e6:6.2f} M primary "
          f"rays/s ({shadowed.seconds:.2f} s)")
    print(f"cell steps per pixel: median {med:.0f}, max {steps.max()}; pixels with > 2x median "
          f"(grazing/occluded rays): {100 * share:.2f} %")
    print(f"peer: numpy fixed-step ray march (half-cell steps), {len(idx)} rays: {peer_rate / 1e6:6.3f} M rays/s; "
          f"its error vs the exact hit: median {np.nanmedian(err):.3f} m, max {np.nanmax(err):.2f} m, "
          f"misses disagree on {int(np.sum(np.isnan(t_peer) != np.isnan(t_exact)))} rays")
    print(f"exact numba cast_rays on the same subset: {len(idx) / exact_s / 1e6:6.2f} M rays/s")
    print(f"ratio numba renderer (next frame, with shading) / numpy peer (intersection only): "
          f"{second.rays / second.seconds / peer_rate:.1f}x")


if __name__ == "__main__":
    main()
