"""Validate two Apollo 15 reconstructions without a truth DEM: their heights over common ground.

    python examples/apollo15/compare_pairs.py OUT_A OUT_B [--out DIR]

reads ``dem_lonlat.tif`` and ``dem_lonlat_sigma.tif`` (the Moon's IAU lon/lat CRS, heights
above the 1737.4 km sphere) of two ``monostereo reconstruct`` outputs, resamples B onto A's
grid, and prints (JSON) the statistics of the difference A - B over the cells both measured
(their own points, not hole-filled), the predicted sigma of the difference
sqrt(sigma_A^2 + sigma_B^2) (median and RMS over the cells: the RMS is the peer of the
difference's RMS), the same after removing the best-fitting plane (the two pairs'
datum tilts: each pair keeps its first frame's archived attitude), and each DEM's mean radius.
With ``--out`` it writes ``difference.png`` (the difference map) and ``compare.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from monostereo.planet import get_body
from monostereo.io.products import read_dem
from monostereo.products.dem import dem_error_stats, resample_to_grid


def compare(out_a: Path, out_b: Path) -> tuple[dict, np.ndarray, object]:
    a, b = read_dem(out_a / "dem_lonlat.tif", georeferenced=True), read_dem(out_b / "dem_lonlat.tif", georeferenced=True)
    ga, za, gb, zb = a.grid, a.z, b.grid, b.z
    sa = read_dem(out_a / "dem_lonlat_sigma.tif", georeferenced=True).z
    sb = read_dem(out_b / "dem_lonlat_sigma.tif", georeferenced=True).z
    zb_a = resample_to_grid(gb, zb, ga)
    sb_a = resample_to_grid(gb, sb, ga)
    d = za - zb_a
    sig = np.sqrt(sa**2 + sb_a**2)  # sigma rasters are NaN on hole-filled cells: own cells only
    ok = np.isfinite(d) & np.isfinite(sig)
    X, Y = ga.cell_centres()
    A = np.stack([np.ones(ok.sum()), X[ok], Y[ok]], -1)
    coef = np.linalg.lstsq(A, d[ok], rcond=None)[0]
    d_plane = np.full_like(d, np.nan)
    d_plane[ok] = d[ok] - A @ coef
    raw = dem_error_stats(za, zb_a)
    z = d[ok] / sig[ok]
    zp = d_plane[ok] / sig[ok]
    R = float(get_body("moon").mean_radius_m) if hasattr(get_body("moon"), "mean_radius_m") else 1737.4e3
    res = {
        "cells_compared": int(ok.sum()),
        "difference_m": {k: raw[k] for k in ("mean", "median", "rmse", "nmad")},
        "predicted_sigma_difference_m_median": float(np.median(sig[ok])),
        "predicted_sigma_difference_m_rms": float(np.sqrt(np.mean(sig[ok] ** 2))),  # the peer of an RMS
        "fraction_within_2_sigma": float(np.mean(np.abs(z) < 2)),
        "plane_removed": {
            "tilt_m_per_deg_lon": float(coef[1]), "tilt_m_per_deg_lat": float(coef[2]),
            "rms_m": float(np.sqrt(np.mean(d_plane[ok] ** 2))),
            "nmad_m": float(1.4826 * np.median(np.abs(d_plane[ok] - np.median(d_plane[ok])))),
            "fraction_within_2_sigma": float(np.mean(np.abs(zp) < 2)),
        },
        "mean_height_a_m": float(np.nanmean(za)),
        "mean_height_b_m": float(np.nanmean(zb)),
        "mean_radius_a_km": (R + float(np.nanmean(za))) / 1e3,
        "mean_radius_b_km": (R + float(np.nanmean(zb))) / 1e3,
    }
    return res, d, ga


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_a", type=Path)
    ap.add_argument("out_b", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    res, d, grid = compare(a.out_a, a.out_b)
    print(json.dumps(res, indent=2))
    if a.out is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "compare.json").write_text(json.dumps(res, indent=2))
        x0, y0, x1, y1 = grid.bounds
        fig, ax = plt.subplots(figsize=(6, 5))
        lim = np.nanpercentile(np.abs(d), 98) if np.isfinite(d).any() else 1.0
        im = ax.imshow(d, extent=(x0, x1, y0, y1), cmap="RdBu_r", vmin=-lim, vmax=lim)
        ax.set_xlabel("longitude (deg E)")
        ax.set_ylabel("latitude (deg)")
        ax.set_title("height difference A - B (m)")
        fig.colorbar(im, ax=ax, label="m")
        fig.savefig(a.out / "difference.png", dpi=100, bbox_inches="tight")
        plt.close(fig)
    return 0


if __name__ == "__main__":
    sys.exit(main())
