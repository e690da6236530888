"""Dense matching quality and speed: monostereo's matchers against OpenCV StereoSGBM and StereoBM.

Part 1, real pairs with ground truth that ship inside the dependencies: Middlebury 2014's
"motorcycle" (scikit-image's ``data/motorcycle_left.png``, ``motorcycle_right.png``,
``motorcycle_disp.npz``; 741 x 500 px, true disparities 7-60 px; the only stereo pair with
truth found in the installed packages). Search range [0, 64) px for everyone, both images
padded by 65 px of zeros on the left and right (so that every column is searched). Measured
in the same run, each best of ``--repeat``:

* the PEERS: ``cv2.StereoSGBM`` (MODE_SGBM_3WAY, block 5, P1 = 8 b^2, P2 = 32 b^2,
  uniqueness 10, speckle 100 / 2) and ``cv2.StereoBM`` (block 15), one call each;
* ours: ``match_rectified_pair(matcher="sgbm")`` (SGBM both ways + left-right check +
  Lucas-Kanade sub-pixel where continuous) and ``matcher="mgm"`` (census + MGM, 8 paths,
  the left-right check from MGM on the mirrored pair), and MGM with ``lr_check="volume"``
  (the right-to-left winners from the one aggregated volume: half the work).

Per region (all pixels with a true disparity; visible = not occluded, by the truth's
z-buffer; occluded): coverage, bad-0.5/1/2/4 on matched pixels and with holes counted as bad,
MAE, RMS, median; the left-right check's precision / recall against the truth; time / SGBM
(wall, best of ``--repeat``) and CPU time / SGBM's (process time of all threads, best of
``--repeat``: steadier than the wall time on a loaded machine).

Part 2, rendered scenes with exact truth (``monostereo.pipeline.simulate``): the demo scene
(the Moon, 50 km, B/H 0.25), a Mars scene (120 km, B/H 0.15, 16-bit) and a low-sun lunar
scene (B/H 0.4, sun 20 deg, shadows): simulate -> ``write_job_from_manifest`` ->
``reconstruct`` with ``matcher = "sgbm"`` and ``"mgm"``; the DEM NMAD / RMSE / fill against
the true DEM and the dense stage's time / one SGBM call on the same rectified pair. With
``--baseline-src DIR`` (a checkout's ``src`` of an earlier version), the same jobs are also
run by that version in a subprocess (without the ``matcher`` key): "today's" figures.

Part 3 (``--exposure``), issue 12: the demo scene with frame 2 at 100, 80, 65 and 40 % of
frame 1's exposure (the 8-bit frame scaled and re-quantised): the DEM RMSE of each run.

Run: ``.venv/bin/python benchmarks/dense_quality.py [--size 768] [--repeat 5] [--exposure]
[--baseline-src /path/to/old/src] [--json out.json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from monostereo.evaluate import disparity_metrics, lr_check_precision_recall, region_masks
from monostereo.match.dense import match_rectified_pair

LO, NUM, PAD = 0, 64, 65


def motorcycle():
    import skimage.data
    import skimage.io

    d = os.path.dirname(skimage.data.__file__)
    left, right = (cv2.cvtColor(skimage.io.imread(f"{d}/motorcycle_{s}.png"), cv2.COLOR_RGB2GRAY) for s in ("left", "right"))
    return left, right, np.load(f"{d}/motorcycle_disp.npz")["arr_0"]


def best_of(fn, n, cpu=False):
    """Best wall time (s) of n runs, or with ``cpu`` the best process CPU time (all threads):
    on a loaded machine the CPU time is the steadier measure of the work done."""
    clock = time.process_time if cpu else time.perf_counter
    best, out = np.inf, None
    for _ in range(n):
        t = clock()
        out = fn()
        best = min(best, clock() - t)
    return best, out


def padded(fn, left, right):
    a = cv2.copyMakeBorder(left, 0, 0, PAD, PAD, cv2.BORDER_CONSTANT, value=0)
    b = cv2.copyMakeBorder(right, 0, 0, PAD, PAD, cv2.BORDER_CONSTANT, value=0)
    raw = fn(a, b)[:, PAD : PAD + left.shape[1]]
    return np.where(raw > (LO - 1) * 16, raw / 16.0, np.nan)


def real_pairs(repeat: int) -> dict:
    left, right, gt = motorcycle()
    b = 5
    sgbm = cv2.StereoSGBM_create(minDisparity=LO, numDisparities=NUM, blockSize=b, P1=8 * b * b, P2=32 * b * b,
                                 uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    bm = cv2.StereoBM_create(numDisparities=NUM, blockSize=15)
    bm.setMinDisparity(LO)
    runs = {
        "opencv StereoSGBM 3way": lambda: padded(sgbm.compute, left, right),
        "opencv StereoBM": lambda: padded(bm.compute, left, right),
        "ours sgbm": lambda: match_rectified_pair(left, right, min_disparity=LO, num_disparities=NUM,
                                                  matcher="sgbm").disparity,
        "ours mgm": lambda: match_rectified_pair(left, right, min_disparity=LO, num_disparities=NUM,
                                                 matcher="mgm").disparity,
        "ours mgm, lr volume": lambda: match_rectified_pair(left, right, min_disparity=LO, num_disparities=NUM,
                                                            matcher="mgm", mgm_options={"lr_check": "volume"}).disparity,
        # the reconstruction's dense stage (terrain): the refinement's false-match rule
        "ours sgbm, reject_unrefined": lambda: match_rectified_pair(left, right, min_disparity=LO, num_disparities=NUM,
                                                                    matcher="sgbm", reject_unrefined=True).disparity,
        "ours mgm, reject_unrefined": lambda: match_rectified_pair(left, right, min_disparity=LO, num_disparities=NUM,
                                                                   matcher="mgm", reject_unrefined=True).disparity,
    }
    runs["ours mgm"]()  # compile
    regions = region_masks(gt)
    out = {"pair": "middlebury motorcycle (skimage)", "shape": list(left.shape), "range": [LO, LO + NUM],
           "region_share": {k: float(v.mean()) for k, v in regions.items()}, "matchers": {}}
    t_ref = c_ref = None
    for name, fn in runs.items():
        t, d = best_of(fn, repeat)
        c, _ = best_of(fn, repeat, cpu=True)
        t_ref = t if t_ref is None else t_ref
        c_ref = c if c_ref is None else c_ref
        out["matchers"][name] = {"time_s": t, "time_vs_sgbm": t / t_ref, "cpu_s": c, "cpu_vs_sgbm": c / c_ref,
                                 **{k: disparity_metrics(d, gt, region=m) for k, m in regions.items()}}
    # the left-right checks against the truth: ours with and without the check
    no_lr = match_rectified_pair(left, right, min_disparity=LO, num_disparities=NUM, matcher="sgbm", lr_check="none",
                                 subpixel="none").disparity
    with_lr = match_rectified_pair(left, right, min_disparity=LO, num_disparities=NUM, matcher="sgbm",
                                   subpixel="none").disparity
    out["lr_check_sgbm"] = lr_check_precision_recall(no_lr, with_lr, gt, region=regions["all"])
    from monostereo.match.mgm import match_rectified

    a = match_rectified(left, right, min_disparity=LO, num_disparities=NUM, lr_max_diff_px=10**6).disparity
    b_ = match_rectified(left, right, min_disparity=LO, num_disparities=NUM).disparity
    out["lr_check_mgm"] = lr_check_precision_recall(a, b_, gt, region=regions["all"])
    return out


def print_real(r: dict) -> None:
    print(f"== {r['pair']}, {r['shape'][1]} x {r['shape'][0]} px, disparities [{r['range'][0]}, {r['range'][1]}), "
          f"regions {', '.join(f'{k} {100 * v:.1f} %' for k, v in r['region_share'].items())}")
    cols = ["coverage", "bad_0.5_matched", "bad_1_matched", "bad_2_matched", "bad_4_matched", "bad_0.5_holes",
            "bad_1_holes", "bad_2_holes", "bad_4_holes", "mae_px", "rms_px", "median_px"]
    short = ["cov", "b.5m", "b1m", "b2m", "b4m", "b.5h", "b1h", "b2h", "b4h", "mae", "rms", "med"]
    for region in ("all", "visible", "occluded"):
        print(f"-- region {region}")
        print(f"{'matcher':<24s} {'time s':>7s} {'x sgbm':>6s} {'cpu x':>6s} " + " ".join(f"{s:>6s}" for s in short))
        for name, m in r["matchers"].items():
            v = m[region]
            print(f"{name:<24s} {m['time_s']:7.3f} {m['time_vs_sgbm']:6.2f} {m.get('cpu_vs_sgbm', np.nan):6.2f} "
                  + " ".join(f"{v[c]:6.3f}" for c in cols))
    for k in ("lr_check_sgbm", "lr_check_mgm"):
        p = r[k]
        print(f"{k}: rejected {p['rejected']}, precision {p['precision']:.3f} (share of the rejected that were "
              f"wrong by > 1 px), recall {p['recall']:.3f}, correct kept {p['kept_correct']:.4f}")


SCENES = {
    "demo (moon 50 km, B/H 0.25)": {},
    "mars 120 km, B/H 0.15, 16-bit": {"planet": {"name": "mars"}, "orbit": {"altitude_km": 120.0},
                                      "frames": {"base_to_height": 0.15}, "render": {"bit_depth": 16}, "seed": 5},
    "moon low sun, B/H 0.4, shadows": {"terrain": {"sun_elevation_deg": 20.0, "shadows": True,
                                                   "relief_scale": 1.5}, "frames": {"base_to_height": 0.4},
                                       "seed": 7},
}


def _job_with(job_path: Path, matcher: str | None) -> Path:
    text = job_path.read_text()
    if matcher is not None:
        text = text.replace("[options]\n", f'[options]\nmatcher = "{matcher}"\n', 1)
    p = job_path.with_name(f"{job_path.stem}_{matcher or 'baseline'}.toml")
    p.write_text(text)
    return p


_RUN = r"""
import json, sys, time
from pathlib import Path
from monostereo.io.reconstruct_job import load_reconstruct_job
from monostereo.pipeline.reconstruct import reconstruct
job = load_reconstruct_job(sys.argv[1])
res = reconstruct(job, Path(sys.argv[2]))
s = res.summary
ev = s["evaluation"]
print(json.dumps({"nmad_m": ev["dem"]["nmad"], "rmse_m": ev["dem"]["rmse"], "fill": ev["dem_fill_fraction"],
                  "dense_s": s["timings_s"]["dense"], "matches": s["dense_matches"],
                  "fraction_valid": s["dense_fraction_valid"], "predicted_sigma_z_m": ev.get("predicted_sigma_z_m")}))
"""


def run_job(job: Path, out: Path, src: str | None = None) -> dict:
    env = dict(os.environ)
    if src:
        env["PYTHONPATH"] = src
    p = subprocess.run([sys.executable, "-c", _RUN, str(job), str(out)], capture_output=True, text=True, env=env,
                       check=False)
    if p.returncode:
        return {"error": p.stderr.strip().splitlines()[-1] if p.stderr.strip() else f"exit {p.returncode}"}
    return json.loads(p.stdout.strip().splitlines()[-1])


def sgbm_peer_time(job_path: Path, out: Path, repeat: int) -> float:
    """One StereoSGBM.compute (3way) on the rectified 8-bit pair of the refined poses (s, best of repeat)."""
    from monostereo.geometry.pose import Pose
    from monostereo.io.jobfile import camera_from_config
    from monostereo.io.raster import read_image
    from monostereo.io.reconstruct_job import load_reconstruct_job
    from monostereo.match import normalize_to_uint8, rectify_pair
    from monostereo.pipeline.reconstruct import DenseStage, RefineStage
    from monostereo.pipeline.stages import load_stage

    job = load_reconstruct_job(job_path)
    ref = load_stage(out, 4, "refine", RefineStage)
    dense = load_stage(out, 5, "dense", DenseStage)
    cam = camera_from_config(job.camera)
    p1, p2 = (Pose(s, r) for s, r in zip(ref.positions, ref.rotations))
    imgs = [read_image(p) for p in job.image_paths]
    rp = rectify_pair(imgs[0], imgs[1], camera=cam, pose1=p1, pose2=p2, depth_range_m=tuple(dense.depth_range_m))
    left, right = normalize_to_uint8(rp.image1, mask=rp.mask1), normalize_to_uint8(rp.image2, mask=rp.mask2)
    b = job.options.dense_block_px
    sg = cv2.StereoSGBM_create(minDisparity=int(rp.min_disparity), numDisparities=int(rp.num_disparities),
                               blockSize=b, P1=8 * b * b, P2=32 * b * b, uniquenessRatio=10, speckleWindowSize=100,
                               speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    return best_of(lambda: sg.compute(left, right), repeat)[0]


def rendered(size: int, repeat: int, baseline_src: str | None, root: Path) -> dict:
    from monostereo.pipeline.demo import write_job_from_manifest
    from monostereo.pipeline.simulate import simulate_default

    out = {}
    for k, (name, over) in enumerate(SCENES.items()):
        over = dict(over)
        seed = over.pop("seed", None)
        sim = simulate_default(root / f"sim{k}", size=size, seed=seed, **over)
        job = write_job_from_manifest(sim, root / f"sim{k}" / "job.toml")
        row = {}
        for matcher in ("sgbm", "mgm"):
            rdir = root / f"rec{k}_{matcher}"
            row[matcher] = run_job(_job_with(job, matcher), rdir)
            if "error" not in row[matcher]:
                row[matcher]["sgbm_call_s"] = sgbm_peer_time(job, rdir, repeat)
                row[matcher]["dense_vs_sgbm"] = row[matcher]["dense_s"] / row[matcher]["sgbm_call_s"]
        if baseline_src:
            row["baseline"] = run_job(_job_with(job, None), root / f"rec{k}_base", baseline_src)
        out[name] = row
    return out


def print_rendered(r: dict, size: int) -> None:
    print(f"== rendered scenes, {size} x {size} px: simulate -> job-from-manifest -> reconstruct")
    print(f"{'scene':<34s} {'matcher':<9s} {'NMAD m':>8s} {'RMSE m':>8s} {'fill':>7s} {'matches':>9s} "
          f"{'dense s':>8s} {'x sgbm':>7s}")
    for scene, row in r.items():
        for m, v in row.items():
            if "error" in v:
                print(f"{scene:<34s} {m:<9s} error: {v['error']}")
                continue
            ratio = v.get("dense_vs_sgbm")
            print(f"{scene:<34s} {m:<9s} {v['nmad_m']:8.3f} {v['rmse_m']:8.3f} {v['fill']:7.4f} {v['matches']:9d} "
                  f"{v['dense_s']:8.3f} {'' if ratio is None else f'{ratio:7.2f}'}")


def exposure(size: int, root: Path) -> dict:
    from monostereo.io.raster import read_image
    from monostereo.pipeline.demo import write_job_from_manifest
    from monostereo.pipeline.simulate import simulate_default

    sim = simulate_default(root / "exp", size=size)
    job = write_job_from_manifest(sim, root / "exp" / "job.toml")
    frame2 = sim.image_paths[1]
    original = read_image(frame2)
    out = {}
    for k in (1.0, 0.8, 0.65, 0.4):
        img = np.rint(np.clip(k * original.astype(float), 0, 255)).astype(np.uint8)
        cv2.imwrite(str(frame2), img)
        out[f"{k:g}"] = run_job(job, root / f"exp_rec_{k:g}")
    cv2.imwrite(str(frame2), original.astype(np.uint8))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=768, help="rendered frame width in pixels (default 768)")
    ap.add_argument("--repeat", type=int, default=5, help="timings: best of this many runs (default 5)")
    ap.add_argument("--skip-rendered", action="store_true", help="only the real pairs")
    ap.add_argument("--exposure", action="store_true", help="also the exposure sweep of issue 12")
    ap.add_argument("--baseline-src", default=None, help="src folder of an earlier version to compare with")
    ap.add_argument("--json", type=Path, default=None, help="also write every figure to this JSON file")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    res = {"real": real_pairs(args.repeat)}
    print_real(res["real"])
    root = Path(tempfile.mkdtemp(prefix="monostereo-dense-quality-"))
    try:
        if not args.skip_rendered:
            res["rendered"] = rendered(args.size, args.repeat, args.baseline_src, root)
            print_rendered(res["rendered"], args.size)
        if args.exposure:
            res["exposure"] = exposure(args.size, root)
            ref = res["exposure"]["1"]
            print("== exposure of frame 2 (issue 12), demo scene: DEM RMSE / equal-exposure RMSE")
            for k, v in res["exposure"].items():
                if "error" in v:
                    print(f"  {float(k):4.0%}  error: {v['error']}")
                    continue
                print(f"  {float(k):4.0%}  RMSE {v['rmse_m']:.3f} m  NMAD {v['nmad_m']:.3f} m  ratio "
                      f"{v['rmse_m'] / ref['rmse_m']:.3f}  fill {v['fill']:.4f}")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(f"load average {os.getloadavg()[0]:.2f}")
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
