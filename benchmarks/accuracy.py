"""Benchmark of the batched Monte Carlo against a per-trial loop over the geometry core.

The default plan (Moon, H = 100 km, f = 100 mm, B = 10 km, every error source on). Measured
in the same run:

* ``monostereo.budget.monte_carlo``: batched tilt and optimal intersection, 10^5 trials;
* the PEER: the obvious loop, one trial at a time, through the core's own functions
  (``tilt_from_three_points`` then ``intersect(model="optimal")`` with the trial's poses and
  camera), on 500 trials.

Prints trials/s of both, the ratio, and the sigma_Z of both against the analytic value.
Run: ``.venv/bin/python benchmarks/accuracy.py``.
"""

from __future__ import annotations

import time

import numpy as np

from monostereo import Camera, Pose, intersect, project
from monostereo.budget import build_geometry, local_frames, monte_carlo
from monostereo.budget.study import analytic_at
from monostereo.geometry.rotation import ry
from monostereo.geometry.trajectory import tilt_from_three_points
from monostereo.io.plan_file import plan_from_dict

TRIALS = 100_000
PEER_TRIALS = 500


def peer(g, src, trials: int, seed: int = 0) -> np.ndarray:
    """Per-trial loop through the core: returns the local z errors (m)."""
    rng = np.random.default_rng(seed)
    cam = g.camera
    xy_true = project(g.point[None], list(g.poses), cam)
    alpha0 = g.theta
    frame = local_frames(g.point)[0]
    v1, v2 = g.velocities[0], g.velocities[2]
    out = np.empty(trials)
    for k in range(trials):
        xy = xy_true + src.image * rng.standard_normal(xy_true.shape)
        s1 = g.s1 + src.s1 * rng.standard_normal(3) + v1 * src.timing * rng.standard_normal()
        s2 = g.s2 + src.s2 * rng.standard_normal(3) + v2 * src.timing * rng.standard_normal()
        d = g.d + src.d * rng.standard_normal(3)
        alpha = tilt_from_three_points(s1, d, s2, "parabola").alpha
        c = Camera(cam.fx + src.focal_length * rng.standard_normal(),
                   principal_point=tuple(src.principal_point * rng.standard_normal(2)))
        poses = [Pose(s1, g.poses[0].rotation), Pose(s2, g.poses[1].rotation @ ry(alpha - alpha0))]
        out[k] = frame[2] @ (intersect(xy, poses, c, model="optimal").xyz[0] - g.point)
    return out


def main() -> None:
    plan = plan_from_dict({})  # the default plan
    g = build_geometry(plan)
    src = plan.sources
    analytic = analytic_at(g, src, g.point).sigma_local[0, 2]
    kw = dict(d=g.d, velocities=g.velocities[[0, 2]], frame=local_frames(g.point), true_tilt=g.theta)
    monte_carlo(g.point, g.camera, g.poses, src, trials=1000, **kw)  # warm-up
    t0 = time.perf_counter()
    mc = monte_carlo(g.point, g.camera, g.poses, src, trials=TRIALS, **kw)
    t_ours = time.perf_counter() - t0
    peer(g, src, 10)  # warm-up (numba compilation of intersect)
    t0 = time.perf_counter()
    z = peer(g, src, PEER_TRIALS)
    t_peer = time.perf_counter() - t0
    ours_rate, peer_rate = TRIALS / t_ours, PEER_TRIALS / t_peer
    print(f"analytic sigma_Z                      {analytic:10.3f} m")
    print(f"monte_carlo (batched), {TRIALS} trials  {mc.sigma_local[0, 2]:10.3f} m   {ours_rate:12.0f} trials/s")
    print(f"peer: per-trial core loop, {PEER_TRIALS} trials {z.std(ddof=1):10.3f} m   {peer_rate:12.0f} trials/s")
    print(f"ratio batched / per-trial loop: {ours_rate / peer_rate:.1f}x")


if __name__ == "__main__":
    main()
