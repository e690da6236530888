"""Benchmark of the whole reconstruction pipeline against the StereoSGBM call alone (same run).

The default simulated scene (``simulate_default``: the Moon, 50 km up, B/H = 0.25, f = 14 mm,
40 deg field of view) at 2048 x 2048 pixels (``--size``), turned into a job with
``write_job_from_manifest`` (camera, frames, S1, the MEASURED D, S2, times: no true pose) and
reconstructed by ``monostereo.pipeline.reconstruct.reconstruct``. Measured in the same run:

* every stage of the pipeline (load, tilt, tie points, refinement, dense, intersection,
  products, report), from the pipeline's own timings (the stage records are written by a
  background thread and the product files alongside the report: "products" counts until its
  files are complete, the total until every record is on disk);
* the PEER: one ``cv2.StereoSGBM.compute`` (MODE_SGBM_3WAY, the pipeline's block size,
  uniqueness and speckle settings and disparity range) on the same rectified 8-bit pair,
  rectified from the refined poses: what one would call by hand.

Prints the stage table, the total, the ratio total / SGBM (target <= 8, issue 15), and the DEM's
RMSE / NMAD / p99 against the truth (the accuracy the speed must not cost).
``--keep DIR`` keeps the simulation and the products in DIR; a DIR that already holds the
simulation (``job.toml``, from an earlier ``--keep DIR``) is reused, not simulated again (runs of
two trees taken in turn on the same scene). Run: ``.venv/bin/python benchmarks/pipeline.py
[--size 2048] [--keep DIR]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from monostereo.geometry.pose import Pose
from monostereo.io.reconstruct_job import load_reconstruct_job
from monostereo.match import normalize_to_uint8, rectify_pair, stretch_limits
from monostereo.pipeline.demo import write_job_from_manifest
from monostereo.pipeline.reconstruct import reconstruct
from monostereo.pipeline.simulate import simulate_default


def peer_sgbm(result, job) -> tuple[float, tuple[int, int]]:
    """Time one StereoSGBM.compute on the rectified pair of the refined poses (s, best of 2)."""
    from monostereo.io.jobfile import camera_from_config
    from monostereo.io.raster import read_image

    camera = camera_from_config(job.camera)
    ref, dense = result.records["refine"], result.records["dense"]
    p1, p2 = (Pose(s, r) for s, r in zip(ref.positions, ref.rotations))
    images = [read_image(p) for p in job.image_paths]
    rp = rectify_pair(images[0], images[1], camera=camera, pose1=p1, pose2=p2, depth_range_m=tuple(dense.depth_range_m))
    lim = stretch_limits([rp.image1, rp.image2], [rp.mask1, rp.mask2])
    left, right = normalize_to_uint8(rp.image1, limits=lim), normalize_to_uint8(rp.image2, limits=lim)
    b = job.options.dense_block_px
    sgbm = cv2.StereoSGBM_create(
        minDisparity=int(rp.min_disparity), numDisparities=int(rp.num_disparities), blockSize=b,
        P1=8 * b * b, P2=32 * b * b, disp12MaxDiff=-1, preFilterCap=63, uniquenessRatio=10,
        speckleWindowSize=100, speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    best = np.inf
    for _ in range(2):
        t0 = time.perf_counter()
        sgbm.compute(left, right)
        best = min(best, time.perf_counter() - t0)
    return best, left.shape


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=2048, help="frame width in pixels (default 2048)")
    ap.add_argument("--keep", type=Path, default=None,
                    help="keep the simulation and products in this folder (its simulation reused if there)")
    args = ap.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="monostereo-bench-"))
    try:
        t0 = time.perf_counter()
        job_path = root / "job.toml"
        if not job_path.is_file():
            manifest = simulate_default(root / "sim", size=args.size)
            job_path = write_job_from_manifest(manifest, job_path)
        t_sim = time.perf_counter() - t0
        job = load_reconstruct_job(job_path)
        load_before = os.getloadavg()[0]
        t0 = time.perf_counter()
        result = reconstruct(job, root / "recon")
        t_total = time.perf_counter() - t0
        t_peer, rect_shape = peer_sgbm(result, job)
        timings = result.summary["timings_s"]
        load = os.getloadavg()[0]
        print(f"default scene, {args.size} x {args.size} frames (simulation {t_sim:.1f} s, not counted); "
              f"load average {load_before:.2f} before, {load:.2f} after")
        print(f"{'stage':<12s} {'seconds':>8s} {'share':>6s}")
        for name, sec in timings.items():
            print(f"{name:<12s} {sec:8.2f} {100 * sec / t_total:5.1f}%")
        print(f"{'total':<12s} {t_total:8.2f}")
        print(f"peer: one StereoSGBM.compute on the rectified {rect_shape[1]} x {rect_shape[0]} pair: {t_peer:.2f} s")
        ratio = t_total / t_peer
        print(f"ratio pipeline / SGBM = {ratio:.2f} (target <= 8): {'OK' if ratio <= 8 else 'ABOVE TARGET'}")
        s = result.summary
        print(f"tie points {s['tie_points']}, dense matches {s['dense_matches']}, points {s['points']}, "
              f"alpha {s['alpha_rad']:.6e} +- {s['alpha_sigma_rad']:.2e} rad")
        dem = s["evaluation"].get("dem")
        if dem:  # the accuracy of the same run: a speed change must not cost it
            print(f"DEM against the truth: RMSE {dem['rmse']:.3f} m, NMAD {dem['nmad']:.3f} m, p99 {dem['p99']:.3f} m, "
                  f"fill {s['evaluation']['dem_fill_fraction']:.4f}")
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
