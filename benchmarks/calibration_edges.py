"""The dense matcher's error by distance from the frames' edges, against the ray-cast truth.

For a reconstructed calibration scene (``benchmarks/calibration.py --keep DIR``), the dense
matches are matched again (``match.dense.dense_match`` with the pipeline's refined poses and
defaults, or the options given) and each match's first pixel is cast through the TRUE pose 1
onto the TRUE terrain, then projected into the TRUE pose 2 (the true correspondence, as in
``benchmarks/calibration_stages.py``). The matcher's error along the parallax (px, frame 2)
is binned by the distance (px) of the match to the nearest edge of frame 1 (``c1``) and of
frame 2 (``c2``), edge by edge (left, right, top, bottom of the ORIGINAL frame), and printed
as the median error, its NMAD, the share of gross errors (> 1 px) and the count per bin.

Run: ``.venv/bin/python benchmarks/calibration_edges.py DIR [DIR ...] [--opt key=value ...]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

#: Distance bins (px from the edge of the original frame).
BINS = ((0, 2), (2, 4), (4, 6), (6, 8), (8, 10), (10, 16), (16, 32), (32, 1e9))
EDGES = ("left", "right", "top", "bottom")


def true_correspondence(geom, poses_true, c1):
    """(c2t, visible, parallax-per-10-m) of frame-1 pixels ``c1`` on the TRUE terrain."""
    from monostereo.geometry.pose import project
    from monostereo.simulate.render import cast_rays
    from monostereo.simulate.scene import _local_rays

    terrain, cam = geom.terrain, geom.camera
    o, d = _local_rays(terrain, cam, poses_true[0], c1)
    t, _ = cast_rays(terrain, o, d)
    dn = d / np.linalg.norm(d, axis=1, keepdims=True)
    P_loc = o + t[:, None] * dn
    ok = np.isfinite(t)
    P_fix = terrain.fixed_from_local(np.where(ok[:, None], P_loc, 0.0))
    c2t = cam.pixel_from_photo(project(P_fix, poses_true[1], cam))
    o2, d2 = _local_rays(terrain, cam, poses_true[1], c2t)
    t2, _ = cast_rays(terrain, o2, d2)
    vis = ok & np.isfinite(t2) & (np.abs(t2 - np.linalg.norm(P_loc - o2, axis=1)) < 1.0 + 0.05 * terrain.spacing)
    up = terrain.R_fixed_from_local[:, 2]
    c2u = cam.pixel_from_photo(project(P_fix + 10.0 * up, poses_true[1], cam))
    c1u = cam.pixel_from_photo(project(P_fix + 10.0 * up, poses_true[0], cam))
    par = (c2u - c2t) - (c1u - c1)
    return c2t, vis, par


def edge_distances(colrow, size):
    """(N, 4) distance (px) of pixels to the left, right, top and bottom edge of a frame."""
    w, h = size
    c, r = colrow[:, 0], colrow[:, 1]
    return np.column_stack([c + 0.5, w - 0.5 - c, r + 0.5, h - 0.5 - r])


def _row(e):
    e = e[np.isfinite(e)]
    if e.size < 5:
        return {"n": int(e.size)}
    med = float(np.median(e))
    return {"n": int(e.size), "median": round(med, 3), "nmad": round(float(1.4826 * np.median(np.abs(e - med))), 3),
            "gross": round(float(np.mean(np.abs(e) > 1.0)), 4), "rms": round(float(np.sqrt(np.mean(e ** 2))), 3)}


def profile(c1, c2, along, good, size) -> dict:
    """The errors ``along`` (px) binned by the distance of ``c1`` / ``c2`` to each frame edge
    (each match counted at the edge nearest to it in that frame)."""
    out = {}
    for name, c in (("frame1", c1), ("frame2", c2)):
        dist = edge_distances(c, size)
        which = np.argmin(dist, axis=1)
        dmin = dist[np.arange(len(dist)), which]
        for k, edge in enumerate(EDGES):
            sel = good & (which == k)
            out[f"{name}.{edge}"] = {f"{a:g}-{b:g}": _row(along[sel & (dmin >= a) & (dmin < b)]) for a, b in BINS}
    return out


def rematch(folder: Path, options: dict | None = None):
    """The scene's dense match again (refined poses, the pipeline's block size, ``options``):
    ``(geom, true poses, DenseMatches)``."""
    from monostereo.geometry.pose import poses_from_arrays
    from monostereo.io.reconstruct_job import load_reconstruct_job as load_job
    from monostereo.io.scene import load_scene
    from monostereo.io.simulation import load_manifest
    from monostereo.match import dense_match
    from monostereo.match.rectify import depth_range_of_points
    from monostereo.pipeline import reconstruct as rc
    from monostereo.pipeline.simulate import build_scene
    from monostereo.pipeline.stages import load_stage

    m = load_manifest(folder / "sim")
    geom = build_scene(load_scene(m.out_dir / "scene.toml"), seed=m.data.get("seed"))
    job = load_job(folder / "job.toml")
    refine = load_stage(folder / "recon", 4, "refine", rc.RefineStage)
    inter = load_stage(folder / "recon", 6, "intersect", rc.IntersectStage)
    poses = poses_from_arrays(refine.positions, refine.rotations)
    xyz = inter.xyz[np.all(np.isfinite(inter.xyz), axis=1)]
    near, far = depth_range_of_points(np.percentile(xyz, [0, 100], axis=0) if len(xyz) < 10 else xyz[::7], poses[0])
    pad = 0.25 * (far - near)
    imgs = m.read_images()
    opts = {"block_size": int(job.options.dense_block_px), "matcher": job.options.matcher, **(options or {})}
    dm = dense_match(imgs[0], imgs[1], camera=geom.camera, pose1=poses[0], pose2=poses[1],
                     depth_range_m=(near - pad, far + pad), **opts)
    return geom, m.poses(), dm


def analyse(folder: Path, options: dict | None = None, n_points: int = 200000) -> dict:
    geom, tp, dm = rematch(folder, options)
    cam = geom.camera
    n = len(dm.colrow1)
    idx = np.sort(np.random.default_rng(0).choice(n, min(n, n_points), replace=False))
    c1, c2 = dm.colrow1[idx], dm.colrow2[idx]
    c2t, vis, par = true_correspondence(geom, tp, c1)
    pdir = par / np.linalg.norm(par, axis=1, keepdims=True)
    along = np.sum((c2 - c2t) * pdir, axis=1)
    hpp = float(np.median(10.0 / np.linalg.norm(par[vis], axis=1)))
    res = {"scene": folder.name, "n": int(n), "height_per_px_m": hpp, "all": _row(along[vis]),
           "by_edge": profile(c1, c2, along, vis, cam.image_size)}
    conf = dm.confidence[idx] if dm.confidence is not None else np.ones(len(idx))
    res["_arrays"] = dict(c1=c1, c2=c2, along=along, vis=vis, conf=conf)
    return res


def _table(res: dict) -> str:
    lines = [f"{res['scene']}: {res['n']} matches, {res['height_per_px_m']:.1f} m per px; all: {res['all']}"]
    head = "edge".ljust(16) + "".join(f"{a:g}-{b:g}".rjust(16) for a, b in BINS)
    lines.append(head)
    for key, bins in res["by_edge"].items():
        cells = []
        for v in bins.values():
            cells.append((f"{v['median']:+.2f}/{100 * v['gross']:.0f}%/{v['n']}" if "median" in v else f"n={v['n']}").rjust(16))
        lines.append(key.ljust(16) + "".join(cells))
    return "\n".join(lines)


def _parse(opts):
    out = {}
    for kv in opts or []:
        k, v = kv.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--opt", nargs="*", help="dense_match options, key=value (JSON values)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    for f in args.folders:
        res = analyse(f, _parse(args.opt))
        res.pop("_arrays")
        print(json.dumps(res, indent=1) if args.json else _table(res), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
