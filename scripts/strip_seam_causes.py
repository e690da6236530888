"""The candidate causes of a strip's span-2 seam, each measured on a reconstructed simulated strip.

Usage::

    .venv/bin/python scripts/strip_seam_causes.py STRIP_JOB.toml OUT [--drop 4 6 8 10 12]

``OUT`` is the output folder of ``monostereo reconstruct STRIP_JOB.toml --out OUT`` of a job with
``[truth]`` (``monostereo simulate --default --strip 12``): its stage records (``OUT/stages``)
and ``truth_on_grid.npy``. It prints, for each test, the largest mean difference of neighbouring
couples over their NMAD per pair span (the strip's seam check, :func:`monostereo.products.fusion.
seam_statistics`) and the fused DEM's RMSE / mean / bias over NMAD against the truth:

* the pipeline's fusion (``fuse_pair_dems``), without co-registration, with a per-pair offset;
* each pair's plane (and quadratic) fitted to the TRUTH instead of to the other pairs (what a
  perfect co-registration of that model leaves);
* each pair fitted to the fusion of ALL pairs, itself included (the co-registration before it
  left each pair out);
* the least squares of all couples' planes at once (datum: their precision-weighted mean);
* 1, 2, 3 rings of cells cleaned off each pair's DEM;
* ``--parts``: the pairs made again by the pipeline's own work item with and without the match
  confidence and the height-range flag, fused as the pipeline fuses;
* ``--drop``: the pairs matched again (``monostereo.match.dense_match``), the matches within N px
  of either frame's edge along the strip dropped (the pipeline's own pair work item,
  ``pipeline.strip.pair_points``), gridded as the pipeline does, fused.

docs/strips.md ("Why the span-2 couples disagree") quotes its output for the 256 px and 512 px
strips.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from monostereo.evaluate.strip import strip_dem_evaluation
from monostereo.pipeline.stages import load_stage
from monostereo.pipeline.strip import DenseRecord
from monostereo.products.fusion import (clean_pair_dem, fuse_dems, fuse_pair_dems, nmad, pair_differences,
                                        seam_statistics)


def _show(tag, corrected, sigma, pairs, truth, cleaned):
    st = seam_statistics(pair_differences(corrected, pairs))
    fz = fuse_dems(corrected, np.where(np.isfinite(corrected), sigma, np.nan)).z
    ev = strip_dem_evaluation(cleaned, fz, truth, [list(p) for p in pairs])
    by = {k: round(v, 3) for k, v in st["seam_max_abs_mean_over_nmad_by_span"].items()}
    print(f"{tag:34s} seam by span {by}  fused RMSE {ev['dem_rmse_m']:.1f} m, mean {ev['dem_mean_error_m']:+.1f} m, "
          f"bias/NMAD {ev['dem_bias_over_nmad']:.3f}, on the best pair's cells {ev['fused_rmse_on_best_pair_cells_m']:.1f} "
          f"(best pair {ev['best_pair_rmse_m']:.1f})")


def _basis(H, W, quadratic=False):
    yy, xx = np.mgrid[0:H, 0:W]
    xs, ys = (xx - W / 2) / W, (yy - H / 2) / H
    cols = [np.ones((H, W)), xs, ys] + ([xs * xs, xs * ys, ys * ys] if quadratic else [])
    return np.stack(cols, axis=-1)


def _to_truth(Z, truth, quadratic=False):
    G = _basis(*truth.shape, quadratic)
    out = Z.copy()
    for p in range(len(Z)):
        m = np.isfinite(Z[p]) & np.isfinite(truth)
        d = (Z[p] - truth)[m]
        ok = np.abs(d - np.median(d)) <= 3 * nmad(d)
        out[p] -= G @ np.linalg.lstsq(G[m][ok], d[ok], rcond=None)[0]
    return out


def _self_included(Z, S, iterations=10, k=3.0, min_cells=50):
    """The co-registration before it left each pair out: every pair fitted to the fusion of ALL
    pairs (itself included), the corrections' common part in a cell taken out."""
    P, H, W = Z.shape
    G = _basis(H, W)
    have = np.isfinite(Z)
    w = np.where(have, 1.0 / np.where(have, S, 1.0) ** 2, 0.0)
    wsum = w.sum(axis=0)
    corr = np.zeros_like(Z)
    for _ in range(iterations):
        f = fuse_dems(Z - corr, S, k=k)
        common = np.isfinite(f.z) & (f.count >= 2)
        for p in range(P):
            m = common & have[p]
            if m.sum() < min_cells:
                continue
            d = (Z[p] - corr[p] - f.z)[m]
            ok = np.abs(d - np.median(d)) <= k * max(nmad(d), 1e-9)
            corr[p] += G @ np.linalg.lstsq(G[m][ok], d[ok], rcond=None)[0]
        corr -= np.where(wsum > 0, (w * corr).sum(axis=0) / np.where(wsum > 0, wsum, 1.0), 0.0)[None]
    return Z - corr


def _network_planes(Z, S, k=3.0, min_cells=50, passes=3):
    P, H, W = Z.shape
    G = _basis(H, W)
    have = np.isfinite(Z)
    couples = [(a, b, have[a] & have[b]) for a in range(P) for b in range(a + 1, P)
               if (have[a] & have[b]).sum() >= min_cells]
    v = np.array([1.0 / float(np.nanmedian(S[p])) ** 2 for p in range(P)])
    coef = np.zeros((P, 3))
    for _ in range(passes):
        N, r = np.zeros((3 * P, 3 * P)), np.zeros(3 * P)
        for a, b, both in couples:
            g, dz = G[both], (Z[b] - Z[a])[both]
            d = dz - g @ (coef[b] - coef[a])
            s = max(nmad(d), 1e-6)
            ok = np.abs(d - np.median(d)) <= k * s
            M, m = g[ok].T @ g[ok] / s**2, g[ok].T @ dz[ok] / s**2
            ia, ib = slice(3 * a, 3 * a + 3), slice(3 * b, 3 * b + 3)
            N[ib, ib] += M
            N[ia, ia] += M
            N[ia, ib] -= M
            N[ib, ia] -= M
            r[ib] += m
            r[ia] -= m
        C = np.hstack([v[p] * G[have[p]].T @ G[have[p]] / have[p].sum() for p in range(P)])
        big = 1e3 * np.abs(N).max() / np.abs(C).max()
        coef = np.linalg.solve(N + big * C.T @ C, r).reshape(P, 3)
    return Z - np.einsum("hwk,pk->phw", G, coef)


def _pair_works(job, out):
    """The camera, the common grid and the pairs' work items of the pipeline's stage 5
    (``pipeline.strip.pair_works``) from the adjusted poses kept in ``out``."""
    from monostereo.io.strip_inputs import read_strip_images, strip_inputs
    from monostereo.io.strip_job import load_strip_job
    from monostereo.pipeline.strip import AdjustRecord, LayoutRecord, common_grid, pair_works, reference_radius

    inputs = strip_inputs(load_strip_job(job))
    adj = load_stage(out, 4, "adjust", AdjustRecord)
    layout = load_stage(out, 2, "layout", LayoutRecord)
    layout.pairs = [tuple(p) for p in layout.pairs]
    _, grid_t = common_grid(inputs, adj.poses, reference_radius(inputs))
    works = pair_works(inputs, read_strip_images(inputs), layout, adj.poses, adj.points, grid_t)
    return inputs.camera, grid_t, works


def _dropped(job, out, pairs, grid_z_shape, margins):
    """The pairs matched again by the pipeline's own work item (``pipeline.strip.pair_points``,
    ``pair_works``), the matches within ``m`` px of either frame's edge along the strip dropped,
    gridded by ``products.pair_dem.grid_pair_points``."""
    from monostereo.pipeline.strip import pair_points
    from monostereo.products.pair_dem import grid_pair_points

    cam, grid_t, works = _pair_works(job, out)
    assert (grid_t[3], grid_t[4]) == grid_z_shape
    works = {(w.i, w.j): w for w in works}
    matches = []
    n = cam.image_size[0]
    for i, j in pairs:
        pts = pair_points(works[(i, j)])
        c1, c2 = pts.colrow_i[:, 0], pts.colrow_j[:, 0]
        matches.append((pts.local, pts.sigma_z, np.minimum.reduce([c1 + 0.5, n - 0.5 - c1, c2 + 0.5, n - 0.5 - c2])))
    result = {}
    for m in margins:
        Z, S = [], []
        for local, sz, dist in matches:
            keep = dist >= m
            z, cs, _ = grid_pair_points(local[keep], sz[keep], grid_t)
            Z.append(z)
            S.append(cs)
        result[m] = (np.stack(Z), np.stack(S))
    return result


def _parts(job, out, truth, clean, coregister):
    """The pairs made again by the pipeline's work item (``pipeline.strip.pair_dem``) with and without
    the match confidence (``confidence = None``: every match at the flat-ground sigma) and the
    height-range flag (``height_range_m = None``), each fused as the pipeline fuses."""
    import dataclasses

    import monostereo.match as match
    from monostereo.pipeline.strip import pair_dem

    _, _, works = _pair_works(job, out)
    matcher = match.dense_match
    for tag, flag, conf in (("with both (the pipeline)", True, True), ("without the height-range flag", False, True),
                            ("without the confidence", True, False), ("without either", False, False)):
        match.dense_match = matcher if conf else (lambda *a, **k: dataclasses.replace(matcher(*a, **k), confidence=None))
        try:
            rs = [pair_dem(w if flag else dataclasses.replace(w, height_range_m=None)) for w in works]
        finally:
            match.dense_match = matcher
        pairs = [(r.i, r.j) for r in rs]
        fu = fuse_pair_dems(np.stack([r.z for r in rs]), np.stack([r.sigma for r in rs]), pairs, clean=clean,
                            coregister=coregister)
        _show(f"pairs {tag}", fu.corrected, np.stack([r.sigma for r in rs]), pairs, truth, fu.cleaned)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("job", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--drop", type=float, nargs="*", default=[], help="px from a frame's edge (e.g. 4 6 8 10 12)")
    ap.add_argument("--parts", action="store_true", help="the pairs again without the confidence / the height flag")
    a = ap.parse_args(argv)
    dense = load_stage(a.out, 5, "dense", DenseRecord)
    pairs = [tuple(p) for p in dense.pairs]
    truth = np.load(a.out / "truth_on_grid.npy").astype(float)
    Z = np.stack([clean_pair_dem(z) for z in dense.z])
    S = np.where(np.isfinite(Z), dense.sigma, np.nan)
    for co in ("plane", "none", "offset"):
        fu = fuse_pair_dems(dense.z, dense.sigma, pairs, coregister=co)
        _show(f"pipeline, coregister = {co!r}", fu.corrected, S, pairs, truth, Z)
    _show("planes fitted to the truth", _to_truth(Z, truth), S, pairs, truth, Z)
    _show("quadratics fitted to the truth", _to_truth(Z, truth, quadratic=True), S, pairs, truth, Z)
    _show("planes fitted to all, itself included", _self_included(Z, S), S, pairs, truth, Z)
    _show("least squares of all couples' planes", _network_planes(Z, S), S, pairs, truth, Z)
    for rings in (1, 2, 3):
        Zr = np.stack([clean_pair_dem(z, edge_cells=rings) for z in dense.z])
        fu = fuse_pair_dems(Zr, np.where(np.isfinite(Zr), dense.sigma, np.nan), pairs, clean=False)
        _show(f"{rings} ring(s) cleaned off", fu.corrected, dense.sigma, pairs, truth, Zr)
    if a.parts:
        from monostereo.io.strip_inputs import strip_inputs
        from monostereo.io.strip_job import load_strip_job

        st = strip_inputs(load_strip_job(a.job)).strip
        _parts(a.job, a.out, truth, st.clean_pairs, st.coregister)
    if a.drop:
        for m, (Zd, Sd) in _dropped(a.job, a.out, pairs, truth.shape, a.drop).items():
            Zd = np.stack([clean_pair_dem(z) for z in Zd])
            fu = fuse_pair_dems(Zd, np.where(np.isfinite(Zd), Sd, np.nan), pairs, clean=False)
            _show(f"matches within {m:g} px of an edge dropped", fu.corrected, Sd, pairs, truth, Zd)


if __name__ == "__main__":
    main()
