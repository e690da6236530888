"""How the whole reconstruction grows with the frame size: wall time, peak memory, products.

For each square size (default 1024 and 2048; ``--sizes 1024,2048,4096,8192``) the default
simulated scene is rendered and turned into a job (``write_job_from_manifest``) in one
process, and reconstructed in another, FRESH process, whose peak resident memory is measured by the kernel
(``resource.getrusage(RUSAGE_SELF).ru_maxrss`` at its end; measured, not estimated). The
peer, in the same process: one ``cv2.StereoSGBM.compute`` on the same rectified pair
(``benchmarks/pipeline.py``'s ``peer_sgbm``). Printed per size: wall time of the
reconstruction, the ratio to the SGBM call, peak RSS, bytes per frame pixel, the products'
size on disk; then the growth exponents of time and memory fitted in log-log over the sizes
(1.0 = linear in the pixel count).

With ``--memory-gb G`` the run gets that budget (the dense stage's tile size follows from it;
default 4) and ``--workers N`` runs the dense tiles on a LocalCluster of N worker processes
(their peak RSS is the children's, ``RUSAGE_CHILDREN``: the largest one, printed apart).
``--compare-workers GB`` then reruns the dense stage onwards (``start=5``) with that budget (so
that it has tiles) on 1 and on 2 workers of a LocalCluster, same tiles: the wall time of the
tile loop of each (the peer of the 2-worker figure is the 1-worker one, in the same process),
whether their DEM and LAS are identical, and the tiled DEM against the first run's (seams);
with ``--turns N`` that pair of runs N times by turns (1, 2, 1, 2, ...: a shared machine's load
moves), each turn's speed-up printed. Each run also gives the items' CPU time (in the workers)
and this process's CPU time during the tile loop (receiving the tiles, writing their records).

``--dense-step N`` sets ``options.dense_step_px`` (a match every N-th pixel: N^2 fewer
matches and records) and ``--spp N`` the render's samples per pixel (1: a cheap scene). The
rows also give the RSS of the process before the run (the interpreter and the simulation),
the number of matches, the size of each stage's record on disk, and the simulating process's
own time and peak RSS (the scene is rendered in a process of its own, outside the budget).

``--upsample K`` renders each scene at size/K px and enlarges its frames K times, the job's
camera with K times the pixels at 1/K the pitch (the simulator's own memory at 16384 px is
beyond this 23 GB machine: 20.4 GB and rising after 5.7 min); ``--no-peer`` skips the SGBM
call on the whole rectified pair (at 16384 px two calls of ~8 min each).

Files: every size in a fresh ``tempfile.mkdtemp`` folder (``$TMPDIR``, default /tmp), removed
at the end.

Run: ``.venv/bin/python benchmarks/scale.py [--sizes 1024,2048] [--memory-gb 4] [--workers N]
[--compare-workers GB [--turns N]] [--dense-step N] [--spp N] [--upsample K] [--no-peer] [--json]``.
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


def _sha(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def one_size(size: int, root: Path, memory_gb: float = 4.0, workers: int | None = None,
             compare_workers: float = 0.0, dense_step: int = 1, spp: int | None = None, turns: int = 1,
             peer: bool = True) -> dict:
    """Simulate, build the job and reconstruct at ``size`` px, in this process; the figures."""
    sys.path.insert(0, str(HERE))
    from pipeline import peer_sgbm

    from monostereo.errors import MonostereoError
    from monostereo.io.reconstruct_job import load_reconstruct_job
    from monostereo.pipeline.reconstruct import reconstruct

    path = root / "job.toml"
    if not path.is_file():  # else simulated by an earlier process (so that its memory is not this one's)
        simulate(size, root, dense_step, spp)
    job = load_reconstruct_job(path)
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    peak_after: dict = {}  # the peak RSS (ru_maxrss, monotone) when each stage ended: where the peak was reached

    def trace(event) -> None:
        if event.kind == "end":
            peak_after[event.stage] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024

    t0 = time.perf_counter()
    try:
        result = reconstruct(job, root / "recon", memory_gb=memory_gb, workers=workers, progress=trace)
    except MonostereoError as exc:
        return {"size": size, "refused": str(exc), "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t_peer, shape = peer_sgbm(result, job) if peer else (None, (0, 0))
    products = sum(p.stat().st_size for p in (root / "recon").rglob("*") if p.is_file() and "stages" not in p.parts)
    records = sum(p.stat().st_size for p in (root / "recon" / "stages").rglob("*") if p.is_file())
    record_sizes = {d.name: sum(p.stat().st_size for p in d.rglob("*") if p.is_file())
                    for d in sorted((root / "recon" / "stages").iterdir()) if d.is_dir()}
    rmse = (result.summary.get("evaluation") or {}).get("dem", {}).get("rmse")
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
    tiles = dict(getattr(result.records.get("dense"), "tiles", None) or {})
    compare = {}
    if compare_workers:
        import numpy as np

        from monostereo.io.products import read_dem

        untiled = read_dem(root / "recon" / "dem.tif").z
        sigma = read_dem(root / "recon" / "dem_sigma.tif").z
        shas = {}
        runs = []
        for turn in range(turns):  # by turns: 1 worker, 2 workers, 1 worker, ...
            for w in (1, 2):
                load = os.getloadavg()[0]  # the machine is shared: the load next to each figure
                r = reconstruct(job, root / "recon", start=5, memory_gb=compare_workers, workers=w)
                t = r.records["dense"].tiles
                sha = {f: _sha(root / "recon" / f) for f in ("dem.tif", "cloud.las")}
                shas.setdefault(w, sha)
                runs.append({"workers": w, "turn": turn, "tile_loop_s": t["map_s"], "startup_s": t["startup_s"],
                             "items_s": t["items_s"], "items_cpu_s": t.get("items_cpu_s", float("nan")),
                             "parent_cpu_s": t.get("parent_cpu_s", float("nan")), "executor": t["executor"],
                             "tiles": t["count"], "core_px": t["core_px"], "dense_stage_s": r.summary["timings_s"]["dense"],
                             "identical_to_1_worker": sha == shas[1], "load_before": load,
                             "load_after": os.getloadavg()[0]})
        compare["runs"] = runs
        tiled = read_dem(root / "recon" / "dem.tif").z
        both = np.isfinite(untiled) & np.isfinite(tiled) & np.isfinite(sigma)
        d = np.abs(tiled - untiled)[both]
        compare["seams"] = {"cells": int(both.sum()), "median_m": float(np.median(d)), "p99_m": float(np.percentile(d, 99)),
                            "max_m": float(d.max()), "over_half_sigma": float(np.mean(d > 0.5 * sigma[both])),
                            "median_sigma_m": float(np.median(sigma[both]))}
    return {"size": size, "stage_s": result.summary["timings_s"], "tiles": tiles, "children_peak_rss_bytes": children,
            "compare_workers": compare, "seconds": seconds, "sgbm_seconds": t_peer,
            "ratio_to_sgbm": seconds / t_peer if t_peer else None,
            "rectified_shape": list(shape), "peak_rss_bytes": peak, "rss_before_bytes": rss_before,
            "peak_rss_after_stage_bytes": peak_after,
            "bytes_per_frame_pixel": peak / (size * size), "products_bytes": products, "records_bytes": records,
            "dem_rmse_m": rmse, "record_bytes": record_sizes, "dense_step_px": dense_step,
            "matches": result.summary["dense_matches"]}


def simulate(size: int, root: Path, dense_step: int = 1, spp: int | None = None, upsample: int = 1) -> Path:
    """The default scene at ``size`` px in ``root/sim`` and its job ``root/job.toml``.

    ``upsample`` K > 1: the scene is rendered at ``size / K`` px and its frames enlarged K times
    (``cv2.resize``, bicubic, pixel centres kept: OpenCV maps pixel ``i`` to ``(i + 0.5) / K -
    0.5``), the job's camera given K times the pixels at 1/K the pitch (the same field of view):
    a ``size`` px pair of the same scene whose texture is the smaller render's (for sizes whose
    render does not fit this machine's memory)."""
    from monostereo.pipeline.demo import write_job_from_manifest
    from monostereo.pipeline.simulate import simulate_default

    if size % upsample:
        raise SystemExit(f"--upsample {upsample} must divide the size {size}")
    small = size // upsample
    manifest = simulate_default(root / "sim", size=small, **({"render": {"samples_per_pixel": spp}} if spp else {}))
    path = write_job_from_manifest(manifest, root / "job.toml")
    if upsample != 1:
        import re

        import cv2

        text = path.read_text()
        for name in re.findall(r'^image = "([^"]+)"', text, flags=re.M):
            frame = cv2.imread(str(root / name), cv2.IMREAD_UNCHANGED)
            big = cv2.resize(frame, (frame.shape[1] * upsample, frame.shape[0] * upsample), interpolation=cv2.INTER_CUBIC)
            new = str(Path(name).with_name(Path(name).stem + f"_x{upsample}.png"))
            if not cv2.imwrite(str(root / new), big):
                raise SystemExit(f"cannot write {root / new}")
            (root / name).unlink()
            text = text.replace(f'image = "{name}"', f'image = "{new}"')
        pitch = float(re.search(r"^pixel_pitch_um = ([0-9.eE+-]+)", text, flags=re.M).group(1))
        text = re.sub(r"^pixel_pitch_um = .*$", f"pixel_pitch_um = {pitch / upsample!r}", text, count=1, flags=re.M)
        text = re.sub(r"^image_size_px = .*$", f"image_size_px = [{size}, {size}]", text, count=1, flags=re.M)
        path.write_text(text)
    if dense_step != 1:  # a match every dense_step-th pixel (options.dense_step_px)
        path.write_text(path.read_text().replace("[options]\n", f"[options]\ndense_step_px = {dense_step}\n", 1))
    return path


def _exponent(xs, ys) -> float:
    lx = [math.log(x) for x in xs]
    ly = [math.log(y) for y in ys]
    mx, my = sum(lx) / len(lx), sum(ly) / len(ly)
    return sum((a - mx) * (b - my) for a, b in zip(lx, ly)) / sum((a - mx) ** 2 for a in lx)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1024,2048", help="comma-separated square frame sizes (px)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--memory-gb", type=float, default=4.0, help="memory budget of the run (GB, default 4)")
    ap.add_argument("--workers", type=int, default=None, help="dense tiles on a LocalCluster of N workers")
    ap.add_argument("--compare-workers", type=float, default=0.0, metavar="GB",
                    help="then the dense stage onwards on 1 and on 2 workers with this budget (tiles), against the first run")
    ap.add_argument("--turns", type=int, default=1,
                    help="with --compare-workers: that many turns of 1 worker then 2 (a shared machine: default 1)")
    ap.add_argument("--dense-step", type=int, default=1, help="options.dense_step_px of the jobs (default 1)")
    ap.add_argument("--spp", type=int, default=None, help="render samples per pixel (default: the scene's)")
    ap.add_argument("--upsample", type=int, default=1, metavar="K",
                    help="render at size/K and enlarge the frames K times (sizes whose render does not fit in memory)")
    ap.add_argument("--no-peer", action="store_true", help="skip the SGBM call on the whole rectified pair")
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)  # the child process
    ap.add_argument("--root", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--simulate", type=int, default=None, help=argparse.SUPPRESS)  # the simulating child
    args = ap.parse_args()
    if args.simulate is not None:
        t0 = time.perf_counter()
        simulate(args.simulate, args.root, args.dense_step, args.spp, args.upsample)
        print(json.dumps({"simulate_peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                          "simulate_s": time.perf_counter() - t0}))
        return
    if args.one is not None:
        print(json.dumps(one_size(args.one, args.root, args.memory_gb, args.workers, args.compare_workers,
                                  args.dense_step, args.spp, args.turns, not args.no_peer)))
        return
    rows = []
    for size in (int(s) for s in args.sizes.split(",")):
        root = Path(tempfile.mkdtemp(prefix=f"monostereo-scale-{size}-"))
        try:
            extra = ["--memory-gb", str(args.memory_gb)] + (["--workers", str(args.workers)] if args.workers else [])
            extra += ["--compare-workers", str(args.compare_workers), "--turns", str(args.turns)] if args.compare_workers else []
            extra += ["--dense-step", str(args.dense_step)] + (["--spp", str(args.spp)] if args.spp else [])
            extra += (["--upsample", str(args.upsample)] if args.upsample != 1 else []) + (["--no-peer"] if args.no_peer else [])
            sim = subprocess.run([sys.executable, __file__, "--simulate", str(size), "--root", str(root), *extra],
                                 capture_output=True, text=True, check=False)
            if sim.returncode != 0:
                print(sim.stderr[-2000:], file=sys.stderr)
                raise SystemExit(f"size {size}: the simulation failed (exit {sim.returncode})")
            out = subprocess.run([sys.executable, __file__, "--one", str(size), "--root", str(root), *extra],
                                 capture_output=True, text=True, check=False)
            if out.returncode != 0:
                print(out.stderr[-2000:], file=sys.stderr)
                raise SystemExit(f"size {size}: the run failed (exit {out.returncode})")
            rows.append({**json.loads(out.stdout.strip().splitlines()[-1]),
                         **json.loads(sim.stdout.strip().splitlines()[-1])})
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
          f"{'products':>10s} {'records':>10s} {'RMSE m':>7s} {'tiles':>6s} {'core':>5s}")
    for r in rows:
        if "refused" in r:
            print(f"{r['size']:>6d} refused: {r['refused'][:100]}")
            continue
        print(f"{r['size']:>6d} {r['seconds']:8.2f} {r['sgbm_seconds'] or float('nan'):7.2f} {r['ratio_to_sgbm'] or float('nan'):6.1f} "
              f"{r['peak_rss_bytes'] / 2**30:8.2f} G {r['bytes_per_frame_pixel']:6.0f} "
              f"{r['products_bytes'] / 2**20:8.1f} M {r['records_bytes'] / 2**20:8.1f} M {r['dem_rmse_m'] or float('nan'):7.2f}"
              f" {r['tiles'].get('count', 0):6d} {r['tiles'].get('core_px', 0):5d}")
        print("        stages (s): " + ", ".join(f"{k} {v:.1f}" for k, v in r["stage_s"].items())
              + f"; largest child process {r['children_peak_rss_bytes'] / 2**30:.2f} G")
        print("        peak RSS when each stage ended (G): " + ", ".join(
            f"{k} {v / 2**30:.2f}" for k, v in r.get("peak_rss_after_stage_bytes", {}).items()))
        print(f"        {r.get('matches', 0)} matches (step {r.get('dense_step_px', 1)} px); RSS before the run "
              f"{r['rss_before_bytes'] / 2**30:.2f} G; the simulation (its own process) "
              f"{r.get('simulate_s', float('nan')):.1f} s, peak RSS {r.get('simulate_peak_rss_bytes', 0) / 2**30:.2f} G; records: "
              + ", ".join(f"{k} {v / 2**20:.0f} M" for k, v in r.get("record_bytes", {}).items()))
        cw = r["compare_workers"]
        runs = cw.get("runs", [])
        for c in runs:
            print(f"        {c['tiles']} tiles of {c['core_px']} px on {c['workers']} worker(s): tile loop {c['tile_loop_s']:.2f} s "
                  f"(cluster start {c['startup_s']:.1f} s, dense stage {c['dense_stage_s']:.1f} s; items: wall "
                  f"{c['items_s']:.1f} s, CPU {c['items_cpu_s']:.1f} s; this process's CPU in the loop "
                  f"{c['parent_cpu_s']:.1f} s); DEM and LAS identical to 1 worker's: {c['identical_to_1_worker']}; "
                  f"load average {c['load_before']:.1f} -> {c['load_after']:.1f}")
        if runs:
            print(f"        executor: {runs[-1]['executor']}")
            ups = []
            for turn in sorted({c["turn"] for c in runs}):
                one, two = ([c for c in runs if c["turn"] == turn and c["workers"] == w] for w in (1, 2))
                ups.append(one[0]["tile_loop_s"] / two[0]["tile_loop_s"])
                stage = one[0]["dense_stage_s"] / two[0]["dense_stage_s"]
                print(f"        turn {turn + 1}: speed-up 2 workers / 1 worker: tile loop {ups[-1]:.2f}x, dense stage {stage:.2f}x")
            sm = cw["seams"]
            print(f"        tiled DEM - untiled DEM over {sm['cells']} cells: median {sm['median_m']:.4f} m, p99 "
                  f"{sm['p99_m']:.3f} m, max {sm['max_m']:.2f} m; {100 * sm['over_half_sigma']:.2f} % of the cells "
                  f"beyond 0.5 sigma (median sigma {sm['median_sigma_m']:.3f} m)")
    if fit:
        print(f"growth in pixel count: time ^{fit['time_exponent']:.2f}, peak memory ^{fit['memory_exponent']:.2f} "
              "(target: time <= 1.1, memory flat)")
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
