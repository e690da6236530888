"""Benchmark of monostereo.intersect against cv2.triangulatePoints (same points, same run).

Two frames of an orbital stereo pair (H = 400 km, B = 10 km, f = 0.1 m, tilt 1 deg),
10^6 points on the ground with 0.5 um image noise. Prints points/s of ``rigorous`` and
``optimal``, the ratio to ``cv2.triangulatePoints`` (linear DLT, SVD per point) and the
largest coordinate difference between them. Run: ``.venv/bin/python benchmarks/intersect.py``.
"""

from __future__ import annotations

import math
import os
import time

import cv2
import numba
import numpy as np

from monostereo import Camera, Pose, intersect, project

N = int(os.environ.get("MONOSTEREO_BENCH_N", 1_000_000))
REPEATS = 5


def best_time(fn, repeats=REPEATS):
    best = math.inf
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def opencv_projection(pose: Pose, origin: np.ndarray) -> np.ndarray:
    """3x4 projection matrix for normalised OpenCV coordinates (u, -v), object centred on origin.

    Convention: OpenCV's camera frame is ours with y and z flipped: p_cv = diag(1,-1,-1) p.
    """
    D = np.diag([1.0, -1.0, -1.0])
    Rt = D @ pose.rotation.T
    return np.hstack([Rt, -Rt @ (pose.position - origin)[:, None]])


def main() -> None:
    cam = Camera(0.1)
    H, B, alpha = 400e3, 10e3, math.radians(1.0)
    poses = [Pose.from_opk([0, 0, 0], 0, 0, 0), Pose.from_opk([B, 0, 0], 0, alpha, 0)]
    rng = np.random.default_rng(42)
    pts = np.column_stack(
        [rng.uniform(-10e3, 20e3, N), rng.uniform(-15e3, 15e3, N), -H + rng.uniform(-3e3, 3e3, N)]
    )
    xy = project(pts, poses, cam) + rng.normal(0, 0.5e-6, (2, N, 2))

    intersect(xy[:, :1000], poses, cam)  # compile / load the numba cache outside the timing
    intersect(xy[:, :1000], poses, cam, model="optimal")

    t_rig, res = best_time(lambda: intersect(xy, poses, cam))
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    t_rig1, _ = best_time(lambda: intersect(xy, poses, cam))
    numba.set_num_threads(threads)
    t_opt, res_opt = best_time(lambda: intersect(xy, poses, cam, model="optimal"))

    origin = poses[0].position
    P1, P2 = (opencv_projection(p, origin) for p in poses)
    n1 = np.vstack([(xy[0, :, 0] - 0) / cam.fx, -(xy[0, :, 1]) / cam.fy])
    n2 = np.vstack([(xy[1, :, 0] - 0) / cam.fx, -(xy[1, :, 1]) / cam.fy])

    def opencv():
        h = cv2.triangulatePoints(P1, P2, n1, n2)
        return (h[:3] / h[3]).T + origin

    t_cv, xyz_cv = best_time(opencv)
    diff = np.abs(res.xyz - xyz_cv).max()
    rms_rig = np.sqrt(np.mean((res.xyz - pts) ** 2, axis=0))
    rms_opt = np.sqrt(np.mean((res_opt.xyz - pts) ** 2, axis=0))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"N = {N} points, 2 frames, {os.cpu_count()} cores, numba threads = {threads}, load average {load:.2f}")
    print("cv2.triangulatePoints is single-threaded; best of", REPEATS, "runs each")
    print(f"{'method':<28}{'time s':>10}{'points/s':>14}{'vs cv2':>9}")
    for name, t in (
        ("cv2.triangulatePoints", t_cv),
        ("intersect rigorous", t_rig),
        ("intersect rigorous 1 thread", t_rig1),
        ("intersect optimal", t_opt),
    ):
        print(f"{name:<28}{t:>10.3f}{N / t:>14.3e}{t_cv / t:>8.1f}x")
    print(f"largest |rigorous - cv2| coordinate difference: {diff:.3e} m")
    print("RMS error vs truth (X, Y, Z) at 0.5 um image noise, m: "
          f"rigorous {np.round(rms_rig, 2).tolist()}, optimal {np.round(rms_opt, 2).tolist()}")


if __name__ == "__main__":
    main()
