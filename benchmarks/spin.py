"""Benchmark of the spinning-body ray caster against the analytic ray-sphere formula (numpy).

The general caster (sphere tracing a star-shaped radius grid, then bisection) is run on a
body whose radius grid is constant - a sphere - and compared with the closed-form smaller
root of |o + t d - c|^2 = r^2 evaluated by numpy on the same rays in the same run; then on
the demo's potato body. Prints rays/s, the ratio to numpy, the largest difference in t (m).
Run: ``.venv/bin/python benchmarks/spin.py`` (``MONOSTEREO_BENCH_N`` rays, default 10^6).
"""

from __future__ import annotations

import math
import os
import time

import numba
import numpy as np

from monostereo.spin import SpinningBody, cast_body_rays, potato_body

N = int(os.environ.get("MONOSTEREO_BENCH_N", 1_000_000))
REPEATS = 3


def best_time(fn, repeats=REPEATS):
    best, out = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    centre = np.array([0.0, 0.0, -4.0])
    sphere = SpinningBody(centre, np.eye(3), np.full((181, 360), 0.5), np.full((181, 360), 0.5))
    potato = potato_body(centre=tuple(centre))
    rng = np.random.default_rng(1)
    d = np.column_stack([rng.uniform(-0.15, 0.15, (N, 2)), -np.ones(N)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.zeros(3)

    def analytic():
        w = o - centre
        b = d @ w
        disc = b * b - (w @ w - 0.25)
        t = -b - np.sqrt(np.where(disc > 0, disc, np.nan))
        return t

    cast_body_rays(sphere, o, d[:1000])  # compile / load the numba cache outside the timing
    t_np, ref = best_time(analytic)
    t_sph, got = best_time(lambda: cast_body_rays(sphere, o, d))
    t_pot, hit = best_time(lambda: cast_body_rays(potato, o, d))
    both = np.isfinite(ref) & np.isfinite(got)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"N = {N} rays, {os.cpu_count()} cores, numba threads = {numba.get_num_threads()}, load average {load:.2f}")
    print(f"numpy analytic ray-sphere      {N / t_np:12.4g} rays/s")
    print(f"cast_body_rays on the sphere   {N / t_sph:12.4g} rays/s   ratio to numpy {t_np / t_sph:.3g}"
          f"   max |dt| {np.abs(got[both] - ref[both]).max():.2g} m   hit/miss agree: {bool(np.all(np.isfinite(ref) == np.isfinite(got)))}")
    print(f"cast_body_rays on the potato   {N / t_pot:12.4g} rays/s   ratio to numpy {t_np / t_pot:.3g}"
          f"   {100 * np.isfinite(hit).mean():.1f} % hits")


if __name__ == "__main__":
    main()
