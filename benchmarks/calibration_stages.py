"""Stage-by-stage error decomposition of calibration scenes (issue 12): which term dominates?

For a reconstructed calibration scene (``benchmarks/calibration.py --keep DIR``), every dense
match's first pixel is cast through the TRUE pose 1 onto the TRUE terrain (the simulator's
exact ray caster, ``simulate.render.cast_rays``) and the hit projected into the TRUE pose 2:
the true correspondence. Then, against the truth height of each point:

* ``total``: the pipeline's point (refined poses, dense matches), as in ``cloud.las``;
* ``pose``: the true correspondence intersected with the refined poses (pose/tilt part alone);
* ``match``: the dense match intersected with the true poses (matcher part alone);
* ``grid``: the DEM's mean error minus the points' mean error (gridding part).

And the matcher's error itself in px (frame 2, along the base and across), its mean in bins of
distance from the image centre and of terrain slope.

Run: ``.venv/bin/python benchmarks/calibration_stages.py DIR [DIR ...]`` where each DIR holds
``sim/`` and ``recon/`` (``calibration.py --keep``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _stats(e) -> dict:
    e = np.asarray(e, float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"n": 0}
    med = float(np.median(e))
    return {"n": int(e.size), "mean": float(e.mean()), "median": med,
            "nmad": float(1.4826 * np.median(np.abs(e - med))), "rmse": float(np.sqrt(np.mean(e**2)))}


def match_errors(folder: Path, n_points: int = 60000) -> dict:
    """Per dense match (a fixed random subset of ``n_points``): its pixels ``c1``, ``c2``, the
    true ``c2t``, the matcher's error ``along`` the parallax (px), ``good`` (seen by both, not
    flagged), the height errors ``e_tot`` / ``e_pose`` / ``e_match`` (m), the radius ``r`` from
    the image centre (half widths), the true ``slope``, ``height_per_px`` (m) and ``idx``."""
    from monostereo.geometry.intersection import intersect
    from monostereo.geometry.pose import poses_from_arrays
    from monostereo.io.reconstruct_inputs import product_frame_of
    from monostereo.io.reconstruct_job import load_reconstruct_job as load_job
    from monostereo.io.scene import load_scene
    from monostereo.io.simulation import load_manifest
    from monostereo.pipeline import reconstruct as rc
    from monostereo.pipeline.simulate import build_scene
    from monostereo.pipeline.stages import load_stage

    m = load_manifest(folder / "sim")
    geom = build_scene(load_scene(m.out_dir / "scene.toml"), seed=m.data.get("seed"))
    terrain, cam = geom.terrain, geom.camera
    tp = m.poses()
    out = folder / "recon"
    job = load_job(folder / "job.toml")
    dense = load_stage(out, 5, "dense", rc.DenseStage)
    refine = load_stage(out, 4, "refine", rc.RefineStage)
    inter = load_stage(out, 6, "intersect", rc.IntersectStage)
    tilt = load_stage(out, 2, "tilt", rc.TiltStage)
    pf = product_frame_of(job, tilt.frame)
    poses = poses_from_arrays(refine.positions, refine.rotations)
    n = len(dense.colrow1)
    idx = np.sort(np.random.default_rng(0).choice(n, min(n, n_points), replace=False))
    c1, c2 = dense.colrow1[idx], dense.colrow2[idx]
    # the true correspondence of c1, visible from camera 2, and its parallax per 10 m of height
    sys.path.insert(0, str(Path(__file__).parent))
    from calibration_edges import true_correspondence

    c2t, vis, par, P_loc = true_correspondence(geom, tp, c1, with_points=True)

    def z_err(xyz_obj):  # height above the truth terrain at the point's x, y (product frame)
        loc_pf = pf.local_from_object(xyz_obj)
        loc_t = terrain.local_from_fixed(xyz_obj)
        xr, yr = terrain.x_range, terrain.y_range
        inside = (loc_t[:, 0] > xr[0]) & (loc_t[:, 0] < xr[1]) & (loc_t[:, 1] > yr[0]) & (loc_t[:, 1] < yr[1])
        zt = np.full(len(loc_t), np.nan)
        zt[inside] = terrain.height_at(loc_t[inside, 0], loc_t[inside, 1])
        return loc_t[:, 2] - zt, loc_pf, loc_t

    xy1 = cam.photo_from_pixel(c1)
    tot = inter.xyz[idx]
    e_tot, loc_pf, loc_t = z_err(tot)
    pose_res = intersect(np.stack([xy1, cam.photo_from_pixel(c2t)]), poses, cam, model="rigorous")
    e_pose, _, _ = z_err(pose_res.xyz)
    match_res = intersect(np.stack([xy1, cam.photo_from_pixel(c2)]), tp, cam, model="rigorous")
    e_match, _, _ = z_err(match_res.xyz)
    good = vis & (inter.flags[idx] == 0)
    # matcher error in px, frame 2: along the parallax direction in the image and across
    dc = c2 - c2t
    pdir = par / np.linalg.norm(par, axis=1, keepdims=True)
    along = np.sum(dc * pdir, axis=1)
    across = dc[:, 0] * (-pdir[:, 1]) + dc[:, 1] * pdir[:, 0]
    w, h = cam.image_size
    r = np.hypot(c1[:, 0] - (w - 1) / 2, c1[:, 1] - (h - 1) / 2) / (0.5 * w)
    # slope of the truth at P
    gs = terrain.spacing
    xx, yy = P_loc[:, 0], P_loc[:, 1]
    inside = good & (xx > terrain.x_range[0] + gs) & (xx < terrain.x_range[1] - gs) & (yy > terrain.y_range[0] + gs) \
        & (yy < terrain.y_range[1] - gs)
    slope = np.full(len(xx), np.nan)
    zx = (terrain.height_at(xx[inside] + gs, yy[inside]) - terrain.height_at(xx[inside] - gs, yy[inside])) / (2 * gs)
    zy = (terrain.height_at(xx[inside], yy[inside] + gs) - terrain.height_at(xx[inside], yy[inside] - gs)) / (2 * gs)
    slope[inside] = np.hypot(zx, zy)
    return dict(idx=idx, c1=c1, c2=c2, c2t=c2t, along=along, across=across, good=good, e_tot=e_tot, e_pose=e_pose,
                e_match=e_match, r=r, slope=slope, par=par, loc_pf=loc_pf, loc_t=loc_t)


def decompose(folder: Path, n_points: int = 60000) -> dict:
    a = match_errors(folder, n_points)
    good, along, across, r, slope, par = a["good"], a["along"], a["across"], a["r"], a["slope"], a["par"]
    e_tot, e_pose, e_match, loc_pf, loc_t = a["e_tot"], a["e_pose"], a["e_match"], a["loc_pf"], a["loc_t"]
    res = {
        "scene": folder.name,
        "n": int(good.sum()),
        "z_total": _stats(e_tot[good]),
        "z_pose": _stats(e_pose[good]),
        "z_match": _stats(e_match[good]),
        "match_along_px": _stats(along[good]),
        "match_across_px": _stats(across[good]),
        "pf_vs_truth_frame_dz": _stats(loc_pf[:, 2] - loc_t[:, 2]),
        "height_per_px": float(np.median(10.0 / np.linalg.norm(par[good], axis=1))),
    }
    bins = [0, 0.25, 0.5, 0.75, 1.0, 1.5]
    res["by_radius"] = [{"r": f"{a}-{b}", **{k: v for k, v in _stats(along[good & (r >= a) & (r < b)]).items() if k in ("n", "mean", "nmad")},
                         "z_match_mean": _stats(e_match[good & (r >= a) & (r < b)]).get("mean"),
                         "z_pose_mean": _stats(e_pose[good & (r >= a) & (r < b)]).get("mean")}
                        for a, b in zip(bins[:-1], bins[1:])]
    sb = [0, 0.02, 0.05, 0.1, 0.2, 0.4, 10]
    res["by_slope"] = [{"slope": f"{a}-{b}", **{k: v for k, v in _stats(along[good & (slope >= a) & (slope < b)]).items() if k in ("n", "mean", "nmad")},
                        "z_match_mean": _stats(e_match[good & (slope >= a) & (slope < b)]).get("mean"),
                        "z_match_nmad": _stats(e_match[good & (slope >= a) & (slope < b)]).get("nmad")}
                       for a, b in zip(sb[:-1], sb[1:])]
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--points", type=int, default=60000)
    args = ap.parse_args(argv)
    for f in args.folders:
        print(json.dumps(decompose(f, args.points), indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
