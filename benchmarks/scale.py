"""How the whole reconstruction grows with the frame size: wall time, peak memory, products.

For each square size (default 1024 and 2048; ``--sizes 1024,2048,4096,8192``) the default
simulated scene is rendered, turned into a job (``write_job_from_manifest``) and
reconstructed in a FRESH process, whose peak resident memory is measured by the kernel
(``resource.getrusage(RUSAGE_SELF).ru_maxrss`` at its end; measured, not estimated). The
peer, in the same process: one ``cv2.StereoSGBM.compute`` on the same rectified pair
(``benchmarks/pipeline.py``'s ``peer_sgbm``). Printed per size: wall time of the
reconstruction, the ratio to the SGBM call, peak RSS, bytes per frame pixel, the products'
size on disk; then the growth exponents of time and memory fitted in log-log over the sizes
(1.0 = linear in the pixel count).

Run: ``.venv/bin/python benchmarks/scale.py [--sizes 1024,2048] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def one_size(size: int, root: Path) -> dict:
    """Simulate, build the job and reconstruct at ``size`` px, in this process; the figures."""
    sys.path.insert(0, str(HERE))
    from pipeline import peer_sgbm

    from monostereo.errors import MonostereoError
    from monostereo.io.reconstruct_job import load_reconstruct_job
    from monostereo.pipeline.demo import write_job_from_manifest
    from monostereo.pipeline.reconstruct import reconstruct
    from monostereo.pipeline.simulate import simulate_default

    manifest = simulate_default(root / "sim", size=size)
    job = load_reconstruct_job(write_job_from_manifest(manifest, root / "job.toml"))
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t0 = time.perf_counter()
    try:
        result = reconstruct(job, root / "recon")
    except MonostereoError as exc:
        return {"size": size, "refused": str(exc), "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t_peer, shape = peer_sgbm(result, job)
    products = sum(p.stat().st_size for p in (root / "recon").rglob("*") if p.is_file() and "stages" not in p.parts)
    records = sum(p.stat().st_size for p in (root / "recon" / "stages").rglob("*") if p.is_file())
    rmse = (result.summary.get("evaluation") or {}).get("dem", {}).get("rmse")
    return {"size": size, "seconds": seconds, "sgbm_seconds": t_peer, "ratio_to_sgbm": seconds / t_peer,
            "rectified_shape": list(shape), "peak_rss_bytes": peak, "rss_before_bytes": rss_before,
            "bytes_per_frame_pixel": peak / (size * size), "products_bytes": products, "records_bytes": records,
            "dem_rmse_m": rmse}


def _exponent(xs, ys) -> float:
    lx = [math.log(x) for x in xs]
    ly = [math.log(y) for y in ys]
    mx, my = sum(lx) / len(lx), sum(ly) / len(ly)
    return sum((a - mx) * (b - my) for a, b in zip(lx, ly)) / sum((a - mx) ** 2 for a in lx)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1024,2048", help="comma-separated square frame sizes (px)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)  # the child process
    ap.add_argument("--root", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one is not None:
        print(json.dumps(one_size(args.one, args.root)))
        return
    rows = []
    for size in (int(s) for s in args.sizes.split(",")):
        root = Path(tempfile.mkdtemp(prefix=f"monostereo-scale-{size}-"))
        try:
            out = subprocess.run([sys.executable, __file__, "--one", str(size), "--root", str(root)],
                                 capture_output=True, text=True, check=False)
            if out.returncode != 0:
                print(out.stderr[-2000:], file=sys.stderr)
                raise SystemExit(f"size {size}: the run failed (exit {out.returncode})")
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        finally:
            shutil.rmtree(root, ignore_errors=True)
    done = [r for r in rows if "seconds" in r]
    fit = {}
    if len(done) >= 2:
        px = [r["size"] ** 2 for r in done]
        fit = {"time_exponent": _exponent(px, [r["seconds"] for r in done]),
               "memory_exponent": _exponent(px, [r["peak_rss_bytes"] for r in done])}
    if args.json:
        print(json.dumps({"sizes": rows, "fit": fit, "load_average": os.getloadavg()[0]}, indent=2))
        return
    print(f"{'size':>6s} {'wall s':>8s} {'SGBM s':>7s} {'ratio':>6s} {'peak RSS':>10s} {'B/px':>6s} "
          f"{'products':>10s} {'records':>10s} {'RMSE m':>7s}")
    for r in rows:
        if "refused" in r:
            print(f"{r['size']:>6d} refused: {r['refused'][:100]}")
            continue
        print(f"{r['size']:>6d} {r['seconds']:8.2f} {r['sgbm_seconds']:7.2f} {r['ratio_to_sgbm']:6.1f} "
              f"{r['peak_rss_bytes'] / 2**30:8.2f} G {r['bytes_per_frame_pixel']:6.0f} "
              f"{r['products_bytes'] / 2**20:8.1f} M {r['records_bytes'] / 2**20:8.1f} M {r['dem_rmse_m'] or float('nan'):7.2f}")
    if fit:
        print(f"growth in pixel count: time ^{fit['time_exponent']:.2f}, peak memory ^{fit['memory_exponent']:.2f} "
              "(target: time <= 1.1, memory flat)")
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
