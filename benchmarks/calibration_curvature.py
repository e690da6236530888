"""The dense matcher's error against the curvature of its own disparity map (issue 12).

For kept calibration scenes (``benchmarks/calibration.py --keep DIR``): every dense match's
error along the parallax (px, against the simulator's true correspondence,
:func:`calibration_stages.match_errors`), binned by the curvature ``|lap d|`` (px / px^2) of
the scene's disparity map at the match, as the matcher computes it
(``match.dense.disparity_curvature``: the matches' parallax on frame 1's pixel grid, smoothed,
then the 5-point Laplacian). Prints the NMAD and RMS of the error per bin (all scenes pooled,
then per scene) and what ``match.dense.curvature_factor`` predicts for the bin's median
curvature (``SIGMA_REF_PX`` x ``sigma_factor_of_curvature``, the refinement window of 9 px): the evidence for the curvature term of the
precision model (docs/calibration.md, "A curvature term").

Run: ``.venv/bin/python benchmarks/calibration_curvature.py DIR/*`` (each DIR holds ``sim/``,
``job.toml`` and ``recon/``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

BINS = (0.0, 0.01, 0.02, 0.03, 0.05, 0.08, 0.12, np.inf)


def _nmad(x) -> float:
    x = np.asarray(x, float)
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if x.size > 30 else float("nan")


def curvature_at_matches(folder: Path, c1) -> np.ndarray:
    """``|lap d|`` (px / px^2) of the scene's disparity map at the frame-1 pixels ``c1``."""
    from monostereo.match.dense import disparity_curvature
    from monostereo.pipeline import reconstruct as rc
    from monostereo.pipeline.stages import load_stage

    dense = load_stage(folder / "recon", 5, "dense", rc.DenseStage)
    a1, a2 = np.asarray(dense.colrow1, float), np.asarray(dense.colrow2, float)
    u = np.median(a2 - a1, axis=0)
    u /= np.linalg.norm(u)
    ij = np.rint(a1).astype(np.int64)
    h, w = int(ij[:, 1].max()) + 2, int(ij[:, 0].max()) + 2
    field = np.zeros((h, w), np.float32)
    valid = np.zeros((h, w), bool)
    field[ij[:, 1], ij[:, 0]] = (a2 - a1) @ u
    valid[ij[:, 1], ij[:, 0]] = True
    lap = disparity_curvature(field, valid)
    q = np.clip(np.rint(np.asarray(c1, float)).astype(np.int64), 0, [w - 1, h - 1])
    return lap[q[:, 1], q[:, 0]]


def table(err, lap) -> list[dict]:
    from monostereo.match.dense import SIGMA_REF_PX, sigma_factor_of_curvature

    rows = []
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        m = (lap >= lo) & (lap < hi)
        if m.sum() < 30:
            continue
        f = float(sigma_factor_of_curvature(float(np.median(lap[m])), window_px=9))
        rows.append({"lap": f"{lo:g}-{hi:g}", "n": int(m.sum()), "nmad_px": _nmad(err[m]),
                     "rms_px": float(np.sqrt(np.mean(err[m] ** 2))), "model_px": SIGMA_REF_PX * f})
    return rows


def main(argv=None) -> int:
    sys.path.insert(0, str(Path(__file__).parent))
    from calibration_stages import match_errors

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--points", type=int, default=30000)
    args = ap.parse_args(argv)
    pooled_e, pooled_k = [], []
    per_scene = []
    for folder in args.folders:
        a = match_errors(folder, args.points)
        g = a["good"]
        lap = curvature_at_matches(folder, a["c1"][g])
        pooled_e.append(a["along"][g])
        pooled_k.append(lap)
        q = np.quantile(lap, [0.5, 0.9])
        lo, hi = lap <= q[0], lap >= q[1]
        per_scene.append((folder.name, _nmad(a["along"][g][lo]), _nmad(a["along"][g][hi]), float(q[0]), float(q[1])))
    print("| |lap d| (px/px^2) | matches | error NMAD (px) | error RMS (px) | model (px) |")
    print("|---|---|---|---|---|")
    for r in table(np.concatenate(pooled_e), np.concatenate(pooled_k)):
        print(f"| {r['lap']} | {r['n']} | {r['nmad_px']:.3f} | {r['rms_px']:.3f} | {r['model_px']:.3f} |")
    print()
    print("| scene | NMAD, curvature below its median (px) | NMAD, top 10 % (px) | median / p90 curvature |")
    print("|---|---|---|---|")
    for name, a, b, m, p in per_scene:
        print(f"| {name} | {a:.3f} | {b:.3f} | {m:.4f} / {p:.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
