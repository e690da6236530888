"""Where the dense stage's tile loop spends its time on 1 and 2 dask workers (the breakdown).

The default simulated scene at ``--size`` px (2048) is reconstructed once in this process with
the budget ``--memory-gb`` (0.4: tiles), which gives the tile plan and the PEER: the in-process
run's dense matches. Then, by turns (``--turns``, 3), the same tiles of the same rectified pair
(the refined poses and depth range of that run's records) go through the stage's own loop
(``match.tiles.match_tile`` on a ``pipeline.executor.DaskExecutor``, the costliest tiles
first, each finished tile written to disk by this process as the stage does) on:

- ``1 worker``: a LocalCluster of 1 worker process (its items' thread pools: all cores);
- ``2 workers``: 2 worker processes (each item's pools: cores // 2);
- ``1 worker, 1 thread`` (``--one-thread``): the peer of pure process scaling;
- with ``--oversubscribe``, also 2 workers whose items use all cores' threads each (as before
  the executor sized them);
- with ``--dask-malloc``, also 1 and 2 workers with dask's own ``MALLOC_TRIM_THRESHOLD_=65536``
  (what the workers had before the executor dropped it), and with ``--no-setup`` without the
  workers' start-up (``match.tiles.warm_up``).

Printed per run: the tile loop's wall time and the cluster start; per worker its items, their
wall and CPU time (user and system) and minor page faults, its idle time at the end of the
loop; this process's CPU time in the loop (sending tiles, receiving and writing matches); the
load average before and after; whether the matches equal the in-process run's (SHA-256).
``--profile``: first the tiles in this process on 1 thread under ``cProfile`` with the process's
CPU clock: the share of an item's CPU in OpenCV's SGBM (which runs its 4 fixed stripes on its
thread pool: the part of an item a second thread can share).

Then each turn's speed-up of 2 workers over 1 and the single worker's use of the cores (CPU
over wall time of its items), which bounds it: with 2 cores, at most 2 / that (a figure of an
otherwise idle machine: under load the single worker gets less than it would use).

Run: ``.venv/bin/python benchmarks/workers.py [--size 2048] [--memory-gb 0.4] [--turns 3]
[--one-thread] [--oversubscribe] [--dask-malloc] [--no-setup] [--profile] [--keep DIR] [--json]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def probe(fn, item):
    """``fn(item)`` with what it cost this worker process: CPU (user, system), page faults."""
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.time()
    value = fn(item)
    t1 = time.time()
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    return value, {"pid": os.getpid(), "t0": t0, "t1": t1, "user": r1.ru_utime - r0.ru_utime,
                   "sys": r1.ru_stime - r0.ru_stime, "minflt": r1.ru_minflt - r0.ru_minflt}


def _match(search, item):
    from monostereo.match.tiles import match_tile

    return match_tile(search, *item)


def _digest(parts) -> str:
    """SHA-256 of the matches in tile order (as the dense record concatenates them)."""
    h = hashlib.sha256()
    for key in ("colrow1", "colrow2", "confidence"):
        for p in parts:
            h.update(np.ascontiguousarray(getattr(p, key)).tobytes())
    return h.hexdigest()


def prepare(size: int, root: Path, memory_gb: float):
    """Simulate (unless ``root`` holds the job), reconstruct in process with the budget: the
    tile plan, the rectified pair, the tiles' search and the in-process matches' digest."""
    from monostereo.geometry.pose import Pose
    from monostereo.io.jobfile import camera_from_config
    from monostereo.io.raster import read_image
    from monostereo.io.reconstruct_job import load_reconstruct_job
    from monostereo.match import rectify_pair
    from monostereo.match.tiles import TileSearch, plan_tiles
    from monostereo.pipeline.demo import write_job_from_manifest
    from monostereo.pipeline.reconstruct import reconstruct
    from monostereo.pipeline.simulate import simulate_default

    if not (root / "job.toml").is_file():
        write_job_from_manifest(simulate_default(root / "sim", size=size), root / "job.toml")
    job = load_reconstruct_job(root / "job.toml")
    res = reconstruct(job, root / "recon", memory_gb=memory_gb, overwrite=True)
    ref, dense = res.records["refine"], res.records["dense"]
    h = hashlib.sha256()
    for a in (dense.colrow1, dense.colrow2, dense.confidence):
        h.update(np.ascontiguousarray(a).tobytes())
    camera = camera_from_config(job.camera)
    p1, p2 = (Pose(s, r) for s, r in zip(ref.positions, ref.rotations))
    images = [read_image(p) for p in job.image_paths]
    rp = rectify_pair(images[0], images[1], camera=camera, pose1=p1, pose2=p2, depth_range_m=tuple(dense.depth_range_m))
    t = dense.tiles
    lo, num = rp.min_disparity, rp.num_disparities
    tiles = plan_tiles(rp.shape, tile_px=t["core_px"], margin_px=t["margin_px"], disparity_range=(lo, lo + num - 1))
    o = job.options
    search = TileSearch.of_pair(rp, step_px=o.dense_step_px, options={"matcher": o.matcher, "block_size": int(o.dense_block_px)})
    return rp, tiles, search, h.hexdigest(), t


def run_loop(rp, tiles, search, scratch: Path, *, workers: int, item_threads: int | None, dask_malloc: bool,
             setup: bool) -> dict:
    """The tile loop on a fresh LocalCluster: its figures (see the module's docstring)."""
    import functools

    from monostereo.match.tiles import TileMatches, crop_pair, warm_up
    from monostereo.pipeline.executor import DaskExecutor
    from monostereo.pipeline.stages import ItemRecords

    class Crops:  # cut on demand, as the stage does
        def __len__(self):
            return len(tiles)

        def __getitem__(self, k):
            t = tiles[k]
            return (t, *crop_pair(rp.image1, rp.image2, t), *crop_pair(rp.mask1, rp.mask2, t))

    kept = ItemRecords(scratch, "dense_tiles", "bench", item="tile")
    kept.clear()
    had = os.environ.get("MALLOC_TRIM_THRESHOLD_")
    if dask_malloc:
        os.environ["MALLOC_TRIM_THRESHOLD_"] = "65536"  # inherited by the workers (the executor drops only dask's own)
    load0 = os.getloadavg()[0]
    stats: list[dict] = []
    parts: dict[int, TileMatches] = {}

    def finished(done) -> None:
        value, st = done.result
        stats.append(st)
        parts[done.index] = value
        kept.save(value.index, value)

    t_start = time.perf_counter()
    try:
        with DaskExecutor(workers=workers, item_threads=item_threads, setup=warm_up if setup else None) as ex:
            t0, c0 = time.perf_counter(), time.process_time()
            ex.map(functools.partial(probe, functools.partial(_match, search)), Crops(), on_result=finished,
                   costs=[t.read_shape[0] * t.read_shape[1] for t in tiles])
            t1, c1 = time.perf_counter(), time.process_time()
            description = ex.description
    finally:
        if dask_malloc:
            if had is None:
                os.environ.pop("MALLOC_TRIM_THRESHOLD_", None)
            else:
                os.environ["MALLOC_TRIM_THRESHOLD_"] = had
    kept.clear()
    end = max(s["t1"] for s in stats)
    per = {}
    for s in stats:
        w = per.setdefault(s["pid"], {"items": 0, "wall_s": 0.0, "user_s": 0.0, "sys_s": 0.0, "minflt": 0, "last": 0.0})
        w["items"] += 1
        w["wall_s"] += s["t1"] - s["t0"]
        w["user_s"] += s["user"]
        w["sys_s"] += s["sys"]
        w["minflt"] += s["minflt"]
        w["last"] = max(w["last"], s["t1"])
    for w in per.values():
        w["idle_at_end_s"] = end - w.pop("last")
    return {"workers": workers, "item_threads": item_threads, "executor": description, "dask_malloc": dask_malloc,
            "setup": setup,
            "tile_loop_s": t1 - t0, "cluster_start_s": t0 - t_start, "parent_cpu_s": c1 - c0,
            "items_wall_s": sum(w["wall_s"] for w in per.values()),
            "items_cpu_s": sum(w["user_s"] + w["sys_s"] for w in per.values()),
            "per_worker": list(per.values()), "load_before": load0, "load_after": os.getloadavg()[0],
            "digest": _digest([parts[k] for k in range(len(tiles))])}


def profile_items(rp, tiles, search) -> dict:
    """The tiles in this process on 1 thread, under cProfile with the process's CPU clock: the
    CPU (s) of all, of OpenCV's SGBM calls and of its box filters."""
    import cProfile
    import pstats

    from monostereo.match.tiles import crop_pair, match_tile, warm_up
    from monostereo.pipeline.executor import limit_threads

    items = [(t, *crop_pair(rp.image1, rp.image2, t), *crop_pair(rp.mask1, rp.mask2, t)) for t in tiles]
    warm_up()
    limit_threads(1)
    try:
        prof = cProfile.Profile(time.process_time)
        prof.enable()
        for it in items:
            match_tile(search, *it)
        prof.disable()
    finally:
        limit_threads(os.cpu_count() or 1)
    st = pstats.Stats(prof).stats
    own = {}
    for (_, _, name), (_, _, tottime, _, _) in st.items():
        own[name] = own.get(name, 0.0) + tottime
    total = sum(own.values())
    sgbm = sum(v for k, v in own.items() if "StereoMatcher" in k)
    box = sum(v for k, v in own.items() if "boxFilter" in k)
    return {"cpu_s": total, "sgbm_s": sgbm, "box_filter_s": box}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=2048, help="square frame size (px, default 2048)")
    ap.add_argument("--memory-gb", type=float, default=0.4, help="the run's budget: sets the tiles (default 0.4)")
    ap.add_argument("--turns", type=int, default=3, help="turns of the configurations (default 3)")
    ap.add_argument("--one-thread", action="store_true", help="also 1 worker with 1 thread per item")
    ap.add_argument("--oversubscribe", action="store_true", help="also 2 workers with all cores' threads per item")
    ap.add_argument("--dask-malloc", action="store_true", help="also 1 and 2 workers with dask's MALLOC_TRIM_THRESHOLD_")
    ap.add_argument("--no-setup", action="store_true", help="also 1 and 2 workers without the workers' start-up")
    ap.add_argument("--profile", action="store_true", help="first profile the tiles in process on 1 thread")
    ap.add_argument("--keep", type=Path, default=None, help="keep (or reuse) the scene and records in DIR")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="monostereo-workers-"))
    root.mkdir(parents=True, exist_ok=True)
    configs = [dict(workers=1, item_threads=None, dask_malloc=False, setup=True),
               dict(workers=2, item_threads=None, dask_malloc=False, setup=True)]
    if args.one_thread:
        configs.append(dict(workers=1, item_threads=1, dask_malloc=False, setup=True))
    if args.oversubscribe:
        configs.append(dict(workers=2, item_threads=os.cpu_count() or 1, dask_malloc=False, setup=True))
    if args.dask_malloc:
        configs += [dict(workers=w, item_threads=None, dask_malloc=True, setup=True) for w in (1, 2)]
    if args.no_setup:
        configs += [dict(workers=w, item_threads=None, dask_malloc=False, setup=False) for w in (1, 2)]
    try:
        rp, tiles, search, peer, plan = prepare(args.size, root, args.memory_gb)
        prof = profile_items(rp, tiles, search) if args.profile else None
        if prof and not args.json:
            s = prof["sgbm_s"] / prof["cpu_s"]
            print(f"in process, 1 thread: {prof['cpu_s']:.2f} s of CPU for the {len(tiles)} tiles, OpenCV's SGBM "
                  f"{prof['sgbm_s']:.2f} s ({100 * s:.0f} %), box filters {prof['box_filter_s']:.2f} s: an item on 2 "
                  f"threads uses up to {1 / (1 - s / 2):.2f} cores (SGBM on both); against a single worker that does, "
                  f"2 workers give at most {2 * (1 - s / 2):.2f}x")
        runs = []
        for turn in range(args.turns):
            for c in configs:
                r = run_loop(rp, tiles, search, root / "scratch", **c)
                r["turn"] = turn
                r["identical_to_in_process"] = r["digest"] == peer
                runs.append(r)
                if not args.json:
                    _print_run(r)
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    if args.json:
        print(json.dumps({"size": args.size, "tiles": len(tiles), "core_px": plan["core_px"], "runs": runs, "profile": prof,
                          "load_average": os.getloadavg()[0]}, indent=2))
        return
    print(f"{len(tiles)} tiles of {plan['core_px']} px ({args.size} px frames, --memory-gb {args.memory_gb})")
    for turn in range(args.turns):
        this = [r for r in runs if r["turn"] == turn]
        one, two = (next(r for r in this if r["workers"] == w and r["item_threads"] is None and not r["dask_malloc"]
                         and r["setup"]) for w in (1, 2))
        use = one["items_cpu_s"] / one["items_wall_s"]
        print(f"turn {turn + 1}: 2 workers / 1 worker {one['tile_loop_s'] / two['tile_loop_s']:.2f}x; the single worker's "
              f"items use {use:.2f} cores (bound 2 / {use:.2f} = {2 / use:.2f}x)")
    print(f"load average {os.getloadavg()[0]:.2f}")


def _print_run(r: dict) -> None:
    flags = (", dask's malloc" if r["dask_malloc"] else "") + ("" if r["setup"] else ", no worker start-up")
    print(f"{r['executor']}{flags}: tile loop {r['tile_loop_s']:.2f} s (cluster start {r['cluster_start_s']:.1f} s); "
          f"items' wall {r['items_wall_s']:.1f} s, CPU {r['items_cpu_s']:.2f} s; this process's CPU in the loop "
          f"{r['parent_cpu_s']:.2f} s; identical to in process: {r['identical_to_in_process']}; load average "
          f"{r['load_before']:.1f} -> {r['load_after']:.1f}")
    for w in r["per_worker"]:
        print(f"    worker: {w['items']} items, wall {w['wall_s']:.2f} s, CPU user {w['user_s']:.2f} + system "
              f"{w['sys_s']:.2f} s, {w['minflt']} page faults, idle at the end {w['idle_at_end_s']:.2f} s")


if __name__ == "__main__":
    main()
