"""The dense matcher's error by distance from the frames' edges, against the ray-cast truth.

For a reconstructed calibration scene (``benchmarks/calibration.py --keep DIR``), the dense
matches are matched again (``match.dense.dense_match`` with the pipeline's refined poses and
defaults, or the options given) and each match's first pixel is cast through the TRUE pose 1
onto the TRUE terrain, then projected into the TRUE pose 2 (the true correspondence, as in
``benchmarks/calibration_stages.py``). The matcher's error along the parallax (px, frame 2)
is binned by the distance (px) of the match to the nearest edge of frame 1 (``c1``) and of
frame 2 (``c2``), edge by edge (left, right, top, bottom of the ORIGINAL frame), and printed
as the median error, its NMAD, the share of gross errors (> 1 px) and the count per bin.

``--summary`` prints one line per scene instead: the median error (px) of the matches by
their distance to the nearer FOOTPRINT edge of the rectified pair (``match.dense._footprint_distance``
of frame 1 at the match, of frame 2 at its right pixel), for the matches nearer to frame 1's
edge and for those nearer to frame 2's, and the NMAD of all matches. The figures of
docs/calibration.md, "The frames' edges", come from it, run with the code of the two
versions (``PYTHONPATH=<src of the version before>`` for the earlier one).

``--rings`` prints, per scene, the DEM's RMSE against the truth (resampled onto its grid) and
the predicted sigma (the RMS over the cells of hypot(``dem_sigma.tif``, the systematic sigma))
over its outermost ring of cells (chessboard distance 1 to an empty cell or the border), the
rings 2-3 and the cells further in, from the kept ``recon/`` (no matching).

``--confidence`` prints, per scene, the RMS of the pipeline's own matches' z-scores (error
along the parallax over ``dense_sigma_px / confidence``, clipped to +-50) by their distance to
the nearer edge of the two ORIGINAL frames, relative to the matches more than 20 px inside,
and the median over the scenes (the check of ``match.dense._edge_distance_weighting``).

``--refinement`` matches again with the sub-pixel refinement's total change recorded and prints
the share of false matches (> 1 px off the truth) by that change and by the window's
continuity; ``--before`` with the matcher before the false-match rule (the whole-pixel winner
kept where the refinement moves it by more than 0.5 px; docs/calibration.md, "The third fit").

``--regrid`` grids each scene's own points (the intersect record, the pipeline's weights)
again with both rules of the slope correction's gradient beside a missing neighbour
(``products.dem._nan_gradient``: ``"own"``, the cell and its neighbour, the rule before;
``"inner"``, the two next cells inward, the rule now) and prints the RMSE of all cells and of
the outermost ring against the truth.

Run: ``.venv/bin/python benchmarks/calibration_edges.py DIR [DIR ...] [--opt key=value ...]
[--summary | --rings | --confidence | --regrid]``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

#: Distance bins (px from the edge of the original frame).
BINS = ((0, 2), (2, 4), (4, 6), (6, 8), (8, 10), (10, 16), (16, 32), (32, 1e9))
EDGES = ("left", "right", "top", "bottom")


def true_correspondence(geom, poses_true, c1, *, with_points: bool = False):
    """(c2t, visible, parallax-per-10-m) of frame-1 pixels ``c1`` on the TRUE terrain, and with
    ``with_points`` the terrain points hit (terrain-local, m) as a fourth item."""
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
    return (c2t, vis, par, P_loc) if with_points else (c2t, vis, par)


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
    opts = {"block_size": int(job.options.dense_block_px), "matcher": job.options.matcher,
            "reject_unrefined": True, **(options or {})}  # as the pipeline's dense stage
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
    res["footprint"] = footprint_profile(dm, idx, along, vis)
    return res


#: Distance bins (px from the nearer footprint edge) of ``--summary``.
SUMMARY_BINS = ((1.5, 4), (4, 6), (6, 8), (8, 10), (10, 16), (32, 1e9))


def footprint_profile(dm, idx, along, vis) -> dict:
    """Median error (px) by distance to the nearer footprint edge, nearer frame 1's or frame 2's."""
    from monostereo.match.dense import _footprint_distance

    rp = dm.rectified
    rc = dm.rect_colrow1[idx]
    r, c = rc[:, 1].astype(int), rc[:, 0].astype(int)
    d1 = _footprint_distance(rp.mask1)[r, c]
    xr = np.clip(np.rint(c - dm.disparity[r, c]).astype(int), 0, rp.shape[1] - 1)
    d2 = _footprint_distance(rp.mask2)[r, xr]
    out = {}
    for name, dist, other in (("frame1", d1, d2), ("frame2", d2, d1)):
        row = []
        for a, b in SUMMARY_BINS:
            sel = vis & (dist >= a) & (dist < b) & (dist <= other) & np.isfinite(along)
            row.append(float(np.median(along[sel])) if sel.sum() >= 30 else float("nan"))
        out[name] = row
    return out


def rings(folder: Path) -> dict:
    """RMSE, predicted sigma and cell count of the DEM's ring 1, rings 2-3 and the cells further in."""
    import scipy.ndimage as ndi

    from monostereo.io.products import read_dem
    from monostereo.products.dem import resample_to_grid

    rec = folder / "recon"
    dem = read_dem(rec / "dem.tif", georeferenced=True)
    sig = read_dem(rec / "dem_sigma.tif", georeferenced=True).z
    truth = read_dem(folder / "sim" / "truth_dem.tif", georeferenced=True)
    e = dem.z - resample_to_grid(truth.grid, truth.z, dem.grid)
    sys_ = json.loads((rec / "summary.json").read_text(encoding="utf-8"))["predicted_systematic_sigma_z_m"]
    dist = ndi.distance_transform_cdt(np.pad(np.isfinite(dem.z), 1), metric="chessboard")[1:-1, 1:-1]
    ok = np.isfinite(e) & np.isfinite(sig)
    out = {}
    for name, sel in (("ring1", dist == 1), ("ring2-3", (dist >= 2) & (dist <= 3)), ("inner", dist >= 4), ("all", dist >= 1)):
        m = ok & sel
        rmse, pred = float(np.sqrt(np.mean(e[m] ** 2))), float(np.sqrt(np.mean(sig[m] ** 2 + sys_ ** 2)))
        out[name] = {"rmse_m": rmse, "pred_m": pred, "ratio": rmse / pred, "cells": int(m.sum())}
    return out


#: Distance bins (px from the nearer edge of the original frames) of ``--confidence``.
CONFIDENCE_BINS = ((0, 3), (3, 4), (4, 5), (5, 6), (6, 8), (8, 12), (12, 20))


def confidence_profile(folder: Path, n_points: int = 80000) -> list:
    """RMS z-score of the pipeline's matches by edge distance, over that beyond 20 px (one per bin)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from calibration_stages import match_errors

    from monostereo.io.reconstruct_job import load_reconstruct_job as load_job
    from monostereo.pipeline import reconstruct as rc
    from monostereo.pipeline.stages import load_stage

    a = match_errors(folder, n_points)
    dense = load_stage(folder / "recon", 5, "dense", rc.DenseStage)
    o = load_job(folder / "job.toml").options
    from monostereo.io.simulation import load_manifest

    size = load_manifest(folder / "sim").camera().image_size
    dd = np.minimum(edge_distances(a["c1"], size).min(1), edge_distances(a["c2"], size).min(1))
    g = a["good"] & np.isfinite(a["along"])
    z = np.clip(a["along"] * dense.confidence[a["idx"]] / o.dense_sigma_px, -50, 50)
    ref = np.sqrt(np.mean(z[g & (dd >= 20)] ** 2))
    out = []
    for lo, hi in CONFIDENCE_BINS:
        s = g & (dd >= lo) & (dd < hi)
        out.append(float(np.sqrt(np.mean(z[s] ** 2)) / ref) if s.sum() >= 30 else float("nan"))
    return out


def regrid(folder: Path) -> dict:
    """RMSE (m) of all cells and of ring 1 with each gradient rule of the slope correction."""
    import scipy.ndimage as ndi

    import monostereo.products.dem as pd
    from monostereo.io.products import read_dem
    from monostereo.io.reconstruct_inputs import product_frame_of
    from monostereo.io.reconstruct_job import load_reconstruct_job as load_job
    from monostereo.pipeline import reconstruct as rc
    from monostereo.pipeline.stages import load_stage

    rec = folder / "recon"
    dem0 = read_dem(rec / "dem.tif", georeferenced=True)
    truth = read_dem(folder / "sim" / "truth_dem.tif", georeferenced=True)
    tz = pd.resample_to_grid(truth.grid, truth.z, dem0.grid)
    inter = load_stage(rec, 6, "intersect", rc.IntersectStage)
    tilt = load_stage(rec, 2, "tilt", rc.TiltStage)
    pf = product_frame_of(load_job(folder / "job.toml"), tilt.frame)
    ok = (inter.flags == 0) & np.all(np.isfinite(inter.xyz), axis=1)
    x = pf.local_from_object(inter.xyz[ok])
    _, sz = pd.axis_sigmas(inter.covariance[ok], pf.R_object_from_local)
    keep = pd._nan_gradient
    out = {}
    try:
        for rule in ("own", "inner"):
            pd._nan_gradient = lambda z, sp, one_sided="own", _r=rule: keep(z, sp, one_sided=_r)
            acc = pd.DemAccumulator(dem0.grid, weighted=True)
            acc.add(x, np.maximum(sz, 1e-6))
            z = acc.dem().z
            e = z - tz
            dist = ndi.distance_transform_cdt(np.pad(np.isfinite(z), 1), metric="chessboard")[1:-1, 1:-1]
            m = np.isfinite(e)
            out[rule] = {"all": float(np.sqrt(np.mean(e[m] ** 2))), "ring1": float(np.sqrt(np.mean(e[m & (dist == 1)] ** 2)))}
    finally:
        pd._nan_gradient = keep
    return out


#: Bins of ``--refinement``: the sub-pixel refinement's total change (px) of the whole-pixel winner.
CHANGE_BINS = ((0.0, 0.25), (0.25, 0.5), (0.5, 1.0), (1.0, 1e9))


def refinement_profile(folder: Path, before: bool = False, n_points: int = 100000) -> dict:
    """False matches (> 1 px off the ray-cast truth) by the refinement's total change and by the
    window's continuity (``match.dense._continuous``, the 9 px window of the refinement).

    The scene is matched again (:func:`rematch`) with ``match.dense._refine`` wrapped to record
    its change before any limit (``MAX_REFINE_CHANGE_PX`` infinite inside the call). ``before``:
    the matcher as it was before the false-match rule, the winner kept where the change exceeds
    0.5 px (and so never rejected); else the matcher as it is."""
    import monostereo.match.dense as md

    orig, rec = md._refine, {}

    def wrapped(left, right, disparity, block, method, **kw):
        keep = md.MAX_REFINE_CHANGE_PX
        md.MAX_REFINE_CHANGE_PX = np.inf
        try:
            free = orig(left, right, disparity, block, method, **kw)
        finally:
            md.MAX_REFINE_CHANGE_PX = keep
        d0 = np.nan_to_num(disparity, nan=0.0)
        change = np.abs(free - d0)
        rec["change"] = np.where(np.isfinite(change), change, np.inf)
        if before:
            return np.where(np.isfinite(disparity), np.where(rec["change"] <= 0.5, free, d0), np.nan).astype(np.float32)
        return orig(left, right, disparity, block, method, **kw)

    md._refine = wrapped
    try:
        geom, tp, dm = rematch(folder, None)
    finally:
        md._refine = orig
    n = len(dm.colrow1)
    idx = np.sort(np.random.default_rng(0).choice(n, min(n, n_points), replace=False))
    c2t, vis, par = true_correspondence(geom, tp, dm.colrow1[idx])
    pdir = par / np.linalg.norm(par, axis=1, keepdims=True)
    along = np.sum((dm.colrow2[idx] - c2t) * pdir, axis=1)
    rc = dm.rect_colrow1[idx]
    r, c = rc[:, 1].astype(int), rc[:, 0].astype(int)
    change = rec["change"][r, c]
    cont = md._continuous(dm.disparity, 9)[r, c]
    g = vis & np.isfinite(along)
    gross = np.abs(along) > 1.0
    out = {"scene": folder.name, "matches": int(n), "false_share": float(gross[g].mean()),
           "false_in_discontinuous": float((gross & ~cont)[g].sum() / max(int(gross[g].sum()), 1)),
           "discontinuous_false_share": float(gross[g & ~cont].mean()) if (g & ~cont).any() else float("nan")}
    for a, b in CHANGE_BINS:
        sel = g & (change >= a) & (change < b)
        out[f"change {a:g}-{b:g}"] = {"share": float(sel.sum() / max(int(g.sum()), 1)),
                                      "false": float(gross[sel].mean()) if sel.any() else float("nan"),
                                      "nmad_px": float(1.4826 * np.median(np.abs(along[sel] - np.median(along[sel]))))
                                      if sel.any() else float("nan")}
    return out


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
    ap.add_argument("--summary", action="store_true", help="one line per scene (footprint distance)")
    ap.add_argument("--rings", action="store_true", help="the DEM's RMSE / predicted by ring of cells (no matching)")
    ap.add_argument("--confidence", action="store_true", help="z-scores of the matches by edge distance (no matching)")
    ap.add_argument("--regrid", action="store_true", help="RMSE with each gradient rule of the slope correction")
    ap.add_argument("--refinement", action="store_true",
                    help="false matches by the refinement's change and the window's continuity (matches again)")
    ap.add_argument("--before", action="store_true", help="with --refinement: the matcher before the false-match rule")
    args = ap.parse_args(argv)
    if args.refinement:
        for f in args.folders:
            r = refinement_profile(f, before=args.before)
            bins = "; ".join(f"{k}: {v['share']:.1%} of the matches, {v['false']:.1%} false, NMAD {v['nmad_px']:.3f} px"
                             for k, v in r.items() if k.startswith("change"))
            print(f"{r['scene']}: {r['matches']} matches, {r['false_share']:.2%} off by > 1 px "
                  f"({r['false_in_discontinuous']:.0%} of them in windows not continuous, where "
                  f"{r['discontinuous_false_share']:.0%} are); by the refinement's change: {bins}", flush=True)
        return 0
    if args.confidence:
        rows = []
        print(f"{'scene':46s} " + " ".join(f"{a:g}-{b:g}".rjust(6) for a, b in CONFIDENCE_BINS))
        for f in args.folders:
            rows.append(confidence_profile(f))
            print(f"{f.name[:46]:46s} " + " ".join(f"{v:6.2f}" for v in rows[-1]), flush=True)
        print(f"{'median over the scenes':46s} " + " ".join(f"{v:6.2f}" for v in np.nanmedian(np.array(rows), axis=0)))
        return 0
    if args.regrid:
        print(f"{'scene':46s} RMSE all: own -> inner | ring 1: own -> inner (m)")
        for f in args.folders:
            r = regrid(f)
            print(f"{f.name[:46]:46s} {r['own']['all']:7.1f} -> {r['inner']['all']:7.1f} | "
                  f"{r['own']['ring1']:7.1f} -> {r['inner']['ring1']:7.1f}", flush=True)
        return 0
    if args.rings:
        print("| scene | ring 1: RMSE / pred (m) | ratio | rings 2-3 | ratio | inner | ratio |")
        print("|---|---|---|---|---|---|---|")
        for f in args.folders:
            r = rings(f)
            print(f"| {f.name} | " + " | ".join(f"{r[k]['rmse_m']:.0f} / {r[k]['pred_m']:.0f} | {r[k]['ratio']:.2f}"
                                               for k in ("ring1", "ring2-3", "inner")) + " |", flush=True)
        return 0
    if args.summary:
        bins = " ".join(f"{a:g}-{b:g}" for a, b in SUMMARY_BINS)
        print(f"{'scene':46s} nmad_px | frame 1's edge: {bins} | frame 2's edge: {bins}")
    for f in args.folders:
        res = analyse(f, _parse(args.opt))
        res.pop("_arrays")
        if args.summary:
            fp = res["footprint"]
            cells = [" ".join(f"{v:+.3f}" for v in fp[k]) for k in ("frame1", "frame2")]
            print(f"{res['scene'][:46]:46s} {res['all'].get('nmad', float('nan')):.3f} | {cells[0]} | {cells[1]}", flush=True)
        else:
            print(json.dumps(res, indent=1) if args.json else _table(res), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
