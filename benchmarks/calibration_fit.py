"""The precision model's constants fitted on the kept calibration scenes (docs/calibration.md).

For every scene kept by ``benchmarks/calibration.py --keep DIR``, the pipeline's own dense
stage (``pipeline.reconstruct._stage_dense`` on the kept records of stages 1-4) is run twice
more: once with ``match.dense.curvature_factor`` replaced by 1 (each match's confidence without
the curvature term, c0) and once by ``1 + |lap d|`` (so ``|lap d| = c0 / c - 1`` per match); the
matches must be the kept record's, in its order (checked). From the kept intersect record
(each point's sigma_z, its shared pose variance, its B / depth) and these two arrays, any
values of the model's four constants give every point's random sigma and DEM weight through
the library's own functions (``match.dense.sigma_factor_of_curvature``,
``budget.points.CONFIDENCE_FLOOR``, ``products.dem.point_random_sigma``, ``DemAccumulator``,
``CellSigmaAccumulator``, ``dem_precision_figures``): the DEM again, its RMSE over the cells with
their own points against the truth (``sim/truth_dem.tif`` resampled onto its grid) and the
predicted sigma hypot(RMS of the cells' random sigma, the run's systematic sigma), as
``calibration.py``'s ``rmse/pred`` (the kept run's ``outside_height_range`` flags are kept: they
use each point's sigma, so a run with other values can flag other points). Also printed: the
same ratio over the DEM's outermost ring of cells, rings 2-3, the cells further in and, of
those, the third on the flattest and the third on the steepest true ground, and the NMAD of
the outermost ring's errors over their predicted sigma.

The four constants: ``dense_sigma_px`` (the flat-ground sigma, with ``match.dense.SIGMA_REF_PX``
equal to it), ``match.dense.CURVATURE_GAIN`` and ``CURVATURE_NOISE``, and
``products.dem.SLOPE_MATCH_GAIN``. The fit minimises ``sum over the fitted scenes of
log(rmse / pred)^2`` (Nelder-Mead from the current values, in log space) on the scenes that
are not ``holdout-`` (``calibration.HOLDOUT``) unless ``--scenes`` names others; the held-out
scenes are only printed (``--all``), never fitted on.

``--ring`` fits a fifth factor too, on the sigma of the DEM's outermost cells (not adopted).

Run: ``.venv/bin/python benchmarks/calibration_fit.py KEEP [--fit] [--all] [--ring] [--params s g f k]``
(the per-point arrays are cached in ``KEEP/<scene>/fit_points.npz``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

#: The names of the four constants, in the order of ``--params``.
PARAMS = ("dense_sigma_px", "curvature_gain", "curvature_noise", "slope_gain")


def current_params() -> tuple[float, float, float, float]:
    """The values in the library now."""
    import monostereo.match.dense as md
    import monostereo.products.dem as pd
    from monostereo.io.reconstruct_job import OptionsConfig

    return (float(OptionsConfig().dense_sigma_px), float(md.CURVATURE_GAIN), float(md.CURVATURE_NOISE),
            float(pd.SLOPE_MATCH_GAIN))


@contextmanager
def patched(sigma_px: float, gain: float, noise: float, slope_gain: float):
    """The library's module constants set to these values (restored afterwards)."""
    import monostereo.match.dense as md
    import monostereo.products.dem as pd

    keep = (md.SIGMA_REF_PX, md.CURVATURE_GAIN, md.CURVATURE_NOISE, pd.SLOPE_MATCH_GAIN)
    md.SIGMA_REF_PX, md.CURVATURE_GAIN, md.CURVATURE_NOISE, pd.SLOPE_MATCH_GAIN = sigma_px, gain, noise, slope_gain
    try:
        yield
    finally:
        md.SIGMA_REF_PX, md.CURVATURE_GAIN, md.CURVATURE_NOISE, pd.SLOPE_MATCH_GAIN = keep


def _dense_confidence(folder: Path, factor) -> tuple[np.ndarray, np.ndarray]:
    """(colrow1, confidence) of the pipeline's dense stage on the kept records, with
    ``match.dense.curvature_factor`` replaced by ``factor(d, valid, window_px)``."""
    import monostereo.match.dense as md
    from monostereo.io.jobfile import camera_from_config
    from monostereo.io.reconstruct_inputs import product_frame_of, read_frames, reconstruct_inputs
    from monostereo.io.reconstruct_job import load_reconstruct_job
    from monostereo.pipeline import reconstruct as rc
    from monostereo.pipeline.stages import load_stage

    job = load_reconstruct_job(folder / "job.toml")
    camera = camera_from_config(job.camera)
    inputs = reconstruct_inputs(job, camera)
    rec = folder / "recon"
    tilt = load_stage(rec, 2, "tilt", rc.TiltStage)
    tie = load_stage(rec, 3, "tiepoints", rc.TieStage)
    ref = load_stage(rec, 4, "refine", rc.RefineStage)
    pf = product_frame_of(inputs, tilt.frame)
    keep = md.curvature_factor
    md.curvature_factor = factor
    try:
        dense = rc._stage_dense(inputs, camera, read_frames(inputs), ref, tie, pf, out=None)
    finally:
        md.curvature_factor = keep
    return np.asarray(dense.colrow1), np.asarray(dense.confidence, float)


def extract(folder: Path) -> dict:
    """The per-point arrays of one kept scene (cached in ``fit_points.npz``)."""
    cache = folder / "fit_points.npz"
    if cache.is_file():
        with np.load(cache) as z:
            return dict(z)
    import monostereo.match.dense as md
    import monostereo.products.dem as pd
    from monostereo.budget.points import CONFIDENCE_FLOOR
    from monostereo.budget.shared import SharedSums
    from monostereo.geometry.pose import base_to_depth, poses_from_arrays
    from monostereo.io.products import read_dem
    from monostereo.io.reconstruct_inputs import product_frame_of
    from monostereo.io.reconstruct_job import load_reconstruct_job
    from monostereo.pipeline import reconstruct as rc
    from monostereo.pipeline.stages import load_stage

    rec = folder / "recon"
    dense = load_stage(rec, 5, "dense", rc.DenseStage)
    inter = load_stage(rec, 6, "intersect", rc.IntersectStage)
    tilt = load_stage(rec, 2, "tilt", rc.TiltStage)
    ref = load_stage(rec, 4, "refine", rc.RefineStage)
    job = load_reconstruct_job(folder / "job.toml")
    pf = product_frame_of(job, tilt.frame)
    c1a, c0 = _dense_confidence(folder, lambda d, valid, *, window_px: np.ones(d.shape, np.float32))
    c1b, cb = _dense_confidence(folder, lambda d, valid, *, window_px: np.where(
        valid, 1.0 + md.disparity_curvature(d, valid), 1.0).astype(np.float32))
    c1 = np.asarray(dense.colrow1)
    if not (c1a.shape == c1.shape == c1b.shape and np.array_equal(c1a, c1) and np.array_equal(c1b, c1)):
        raise RuntimeError(f"{folder.name}: the dense stage run again did not give the kept matches")
    lap = np.maximum(c0 / np.maximum(cb, 1e-12) - 1.0, 0.0)
    conf = np.asarray(dense.confidence, float)
    ok = (np.asarray(inter.flags) == 0) & np.all(np.isfinite(inter.xyz), axis=1)
    xyz = np.asarray(inter.xyz)[ok]
    x = pf.local_from_object(xyz)
    _, sz = pd.axis_sigmas(np.asarray(inter.covariance)[ok], pf.R_object_from_local)
    shared = SharedSums(inter.alpha_sigma, pf.R_object_from_local[:, 2])
    eo = getattr(inter, "shared_variance_up", None) is not None
    var = shared.add(np.asarray(inter.shared_variance_up)[ok]) if eo else \
        shared.add_tilt(np.asarray(inter.alpha_sensitivity)[ok])
    o = job.options
    # the image part at confidence 1 and dense_sigma_px: the record's, times its confidence (floored as the budget)
    image1 = np.sqrt(np.maximum(sz**2 - var, 0.0)) * np.clip(conf[ok], CONFIDENCE_FLOOR, 1.0) / o.dense_sigma_px
    poses = poses_from_arrays(ref.positions, ref.rotations)
    dem0 = read_dem(rec / "dem.tif", georeferenced=True)
    truth = read_dem(folder / "sim" / "truth_dem.tif", georeferenced=True)
    g = dem0.grid
    out = dict(x=x, var=np.asarray(var, float), image1=image1, conf0=c0[ok], lap=lap[ok],
               bh=base_to_depth(xyz, *poses), truth_z=pd.resample_to_grid(truth.grid, truth.z, g),
               grid=np.array([g.x_min, g.y_max, g.spacing, g.width, g.height], float),
               sys=float(json.loads((rec / "summary.json").read_text(encoding="utf-8"))["predicted_systematic_sigma_z_m"]),
               opts=np.array([o.dense_step_px, o.dense_block_px, o.fill_holes_cells, float(o.clean_dem), 9.0]))
    np.savez(cache, **out)
    return out


def _grid(a):
    from monostereo.products.dem import GridSpec

    x0, y0, sp, w, h = a["grid"]
    return GridSpec(x_min=float(x0), y_max=float(y0), spacing=float(sp), width=int(w), height=int(h))


def evaluate(a: dict, params) -> dict:
    """rmse_own, pred, ratio, and by ring (1, 2-3, >= 4) of one scene under ``params``."""
    import scipy.ndimage as ndi

    import monostereo.match.dense as md
    import monostereo.products.dem as pd
    from monostereo.budget.points import CONFIDENCE_FLOOR

    s0, gain, noise, k = (float(v) for v in params[:4])
    ring = float(params[4]) if len(params) > 4 else 1.0
    step, block, fill, clean, refine_block = a["opts"]
    with patched(s0, gain, noise, k):
        conf = a["conf0"] / md.sigma_factor_of_curvature(a["lap"], window_px=int(refine_block))
        image = s0 * a["image1"] / np.clip(conf, CONFIDENCE_FLOOR, 1.0)
        sz = np.sqrt(a["var"] + image**2)
        acc = pd.DemAccumulator(_grid(a), weighted=True)
        acc.add(a["x"], np.maximum(sz, 1e-6))
        dem = acc.dem(fill_holes=0 if clean else int(fill))
        if clean:
            dem = pd.without_outlier_cells(dem, fill_holes=int(fill))
        sr = pd.point_random_sigma(dem, a["x"], sz, a["var"], a["bh"], sigma_px=s0, window_px=float(block),
                                   slope=pd.dem_slope(dem))
        cells = pd.CellSigmaAccumulator(dem.grid, dem.z.shape)
        cells.add(a["x"], sr, 1.0 / np.maximum(sz, 1e-6) ** 2)
        dem = cells.dem(dem, step_px=float(step), window_px=float(block))
    if ring != 1.0:
        from dataclasses import replace

        d1 = ndi.distance_transform_cdt(np.pad(np.isfinite(dem.z), 1), metric="chessboard")[1:-1, 1:-1] == 1
        dem = replace(dem, sigma=np.where(d1, ring * dem.sigma, dem.sigma))
    e = dem.z - a["truth_z"]
    own = np.isfinite(e) & (dem.count > 0) & ~dem.filled
    fig = pd.dem_precision_figures(dem.sigma, a["var"])
    pred = math.hypot(fig["predicted_sigma_z_rms_m"], float(a["sys"]))
    rmse = float(np.sqrt(np.mean(e[own] ** 2)))
    res = {"rmse": rmse, "pred": pred, "ratio": rmse / pred}
    dist = ndi.distance_transform_cdt(np.pad(np.isfinite(dem.z), 1), metric="chessboard")[1:-1, 1:-1]
    ok = own & np.isfinite(dem.sigma)
    pred_cell = np.sqrt(dem.sigma**2 + float(a["sys"]) ** 2)

    def ratio(m):
        return float(np.sqrt(np.mean(e[m] ** 2)) / np.sqrt(np.mean(pred_cell[m] ** 2))) if m.sum() >= 10 else float("nan")

    for name, sel in (("ring1", dist == 1), ("ring2-3", (dist >= 2) & (dist <= 3)), ("inner", dist >= 4)):
        res[name] = ratio(ok & sel)
    z = e[ok & (dist == 1)] / pred_cell[ok & (dist == 1)]
    res["ring1_nmad"] = float(1.4826 * np.median(np.abs(z - np.median(z)))) if z.size >= 10 else float("nan")
    # the cells four and more inside, by the true slope: its flattest and its steepest third
    gy, gx = np.gradient(a["truth_z"], float(a["grid"][2]))
    slope = np.hypot(gx, gy)
    inner = ok & (dist >= 4) & np.isfinite(slope)
    if inner.sum() >= 30:
        lo, hi = np.percentile(slope[inner], [100 / 3, 200 / 3])
        res["flat"], res["steep"] = ratio(inner & (slope < lo)), ratio(inner & (slope >= hi))
    return res


def fit(data: dict, start) -> np.ndarray:
    """The four constants minimising sum(log ratio)^2 over ``data`` (Nelder-Mead in log space)."""
    from scipy.optimize import minimize

    def cost(logp):
        p = np.exp(logp)
        return float(sum(math.log(evaluate(a, p)["ratio"]) ** 2 for a in data.values()))

    r = minimize(cost, np.log(np.asarray(start, float)), method="Nelder-Mead",
                 options={"xatol": 0.01, "fatol": 1e-4, "maxfev": 400, "initial_simplex": None})
    return np.exp(r.x), float(r.fun), int(r.nfev)


def _table(data: dict, params, title: str) -> str:
    lines = [f"{title}: dense_sigma_px {params[0]:.4g}, CURVATURE_GAIN {params[1]:.4g}, CURVATURE_NOISE "
             f"{params[2]:.4g}, SLOPE_MATCH_GAIN {params[3]:.4g}"
             + (f", outer ring factor {params[4]:.4g}" if len(params) > 4 else ""),
             "| scene | rmse_m | pred_m | rmse/pred | ring1 | ring2-3 | inner | inner flat | inner steep | ring1 NMAD(z) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    inside = 0
    for name, a in data.items():
        r = evaluate(a, params)
        inside += 0.8 <= r["ratio"] <= 1.25
        lines.append(f"| {name} | {r['rmse']:.4g} | {r['pred']:.4g} | {r['ratio']:.3f} | "
                     + " | ".join(f"{r.get(k, float('nan')):.2f}"
                                  for k in ("ring1", "ring2-3", "inner", "flat", "steep", "ring1_nmad")) + " |")
    lines.append(f"{inside} / {len(data)} with rmse/pred in [0.8, 1.25]")
    return "\n".join(lines)


def main(argv=None) -> int:
    from calibration import HOLDOUT, SCENES

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("keep", type=Path, help="the --keep folder of benchmarks/calibration.py")
    ap.add_argument("--fit", action="store_true", help="fit the four constants on the fitted scenes")
    ap.add_argument("--all", action="store_true", help="also print the held-out scenes (never fitted on)")
    ap.add_argument("--ring", action="store_true", help="fit a fifth factor: the sigma of the DEM's outermost cells")
    ap.add_argument("--params", nargs="+", type=float, metavar="V",
                    help="evaluate these values (default: the library's)")
    ap.add_argument("--scenes", nargs="*", help="fit on these scenes instead of the non-holdout ones")
    args = ap.parse_args(argv)
    names = [n for n in SCENES if (args.keep / n / "recon" / "summary.json").is_file()]
    fitted = args.scenes or [n for n in names if n not in HOLDOUT]
    data = {n: extract(args.keep / n) for n in fitted}
    params = np.asarray(args.params if args.params else current_params(), float)
    if args.ring and len(params) == 4:
        params = np.append(params, 1.2)
    print(_table(data, params, "start" if args.fit else "values"))
    if args.fit:
        params, cost, nfev = fit(data, params)
        print(f"\nfit ({nfev} evaluations, sum log(ratio)^2 = {cost:.4f})")
        print(_table(data, params, "fitted"))
    if args.all:
        held = {n: extract(args.keep / n) for n in names if n in HOLDOUT or n not in fitted}
        if held:
            print()
            print(_table(held, params, "held out (not fitted on)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
