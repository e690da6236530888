"""The figures of a strip run (PNG, matplotlib Agg, written atomically into ``OUT/report/``).

* ``footprints.png``: every frame's footprint on the ground (product frame, km), a-priori
  (dashed) and adjusted (solid); flagged frames in red;
* ``residuals.png``: per frame the rms of the normalised tie residuals before and after the
  block adjustment (log scale);
* ``fused_dem.png``: the fused DEM (height, hillshade under) and its sigma;
* ``pair_difference.png``: height differences between neighbouring pairs (the same span, one
  frame apart) over their common ground (each cell: the later pair minus the earlier, the first
  such couple that covers it).

Convention: product frame x east, y north (km in the axes), heights m.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from monostereo.io.atomic import atomic_path  # noqa: E402

__all__ = ["strip_figures", "FIGURES"]

FIGURES = ("footprints.png", "residuals.png", "fused_dem.png", "pair_difference.png")


def _save(fig: Figure, path: Path, dpi: int) -> str:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return str(path)


def strip_figures(out_dir, *, camera, names, layout, prior_poses, poses, observations, radius, product_frame,
                  summary, dpi: int = 100) -> dict:
    """Write the four figures (see the module docstring); returns ``{name: path}``.

    ``observations`` is the adjust record's (M, 8) array: point, frame, x, y, sigma,
    normalised residual before and after, kept.
    """
    from monostereo.match.strip import footprint_outline
    from monostereo.io.products import read_dem

    out = Path(out_dir) / "report"
    out.mkdir(parents=True, exist_ok=True)
    pf = product_frame
    flagged = {f["frame"] for f in summary.get("flagged", [])}
    paths = {}
    # 1 footprints
    fig = Figure(figsize=(9, 3.6), layout="constrained")
    ax = fig.add_subplot()
    for k, (p0, p1) in enumerate(zip(prior_poses, poses)):
        c = "tab:red" if k in flagged else f"C{k % 10}"
        for p, ls in ((p0, "--"), (p1, "-")):
            g = footprint_outline(p, camera, centre=np.zeros(3), radius=radius)
            if not np.all(np.isfinite(g)):
                continue
            xy = pf.local_from_object(g)[:, :2] / 1e3
            xy = np.vstack([xy, xy[:1]])
            ax.plot(xy[:, 0], xy[:, 1], ls, color=c, lw=1.6 if k in flagged else 0.9)
        cx = pf.local_from_object(p1.position[None])[0] / 1e3
        ax.text(cx[0], cx[1], names[k], ha="center", va="center", fontsize=7, color=c)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (km)")
    ax.set_ylabel("y north (km)")
    ax.set_title(f"{len(names)} footprints, {len(layout.pairs)} overlapping pairs (dashed: a priori, solid: adjusted"
                 + (", red: flagged" if flagged else "") + ")", fontsize=9)
    paths["footprints"] = _save(fig, out / "footprints.png", dpi)
    # 2 residuals
    obs = np.asarray(observations, float)
    fig = Figure(figsize=(8, 3.2), layout="constrained")
    ax = fig.add_subplot()
    n = len(names)
    before, after = np.full(n, np.nan), np.full(n, np.nan)
    for k in range(n):
        m = obs[:, 1] == k
        if m.any():
            before[k] = np.sqrt(np.mean(obs[m, 5] ** 2))
            ka = m & (obs[:, 7] > 0)
            after[k] = np.sqrt(np.mean(obs[ka, 6] ** 2)) if ka.any() else np.nan
    x = np.arange(n)
    ax.bar(x - 0.2, before, 0.4, label="before (a-priori poses)", color="tab:orange")
    ax.bar(x + 0.2, after, 0.4, label="after the block adjustment", color="tab:blue")
    ax.set_yscale("log")
    ax.axhline(1.0, color="k", lw=0.6, ls=":")
    ax.set_xticks(x, names, fontsize=7, rotation=45)
    ax.set_ylabel("rms residual / sigma")
    ax.legend(loc="upper right", fontsize=8)
    paths["residuals"] = _save(fig, out / "residuals.png", dpi)
    # 3 fused DEM
    dem = read_dem(Path(out_dir) / "dem.tif", georeferenced=True)
    grid, z = dem.grid, dem.z
    s = read_dem(Path(out_dir) / "dem_sigma.tif", georeferenced=True).z
    ext = np.array(grid.bounds)[[0, 2, 1, 3]] / 1e3
    wide = grid.height < 0.5 * grid.width  # a long strip: the DEM over its sigma; a block: side by side
    fig = Figure(figsize=(9, 5) if wide else (10, 4.6), layout="constrained")
    a1, a2 = fig.subplots(2, 1) if wide else fig.subplots(1, 2)
    from monostereo.products.hillshade import hillshade

    hs = hillshade(z, grid.spacing)
    a1.imshow(hs, cmap="gray", extent=ext, interpolation="nearest")
    im = a1.imshow(z, cmap="terrain", alpha=0.55, extent=ext, interpolation="nearest")
    fig.colorbar(im, ax=a1, label="height (m)", shrink=0.8)
    a1.set_title("fused DEM", fontsize=9)
    im = a2.imshow(s, cmap="viridis", extent=ext, interpolation="nearest",
                   vmax=float(np.nanpercentile(s, 98)) if np.isfinite(s).any() else None)
    fig.colorbar(im, ax=a2, label="sigma (m)", shrink=0.8)
    a2.set_title("its 1-sigma", fontsize=9)
    for a in (a1, a2):
        a.set_xlabel("x east (km)")
        a.set_ylabel("y north (km)")
    paths["fused_dem"] = _save(fig, out / "fused_dem.png", dpi)
    # 4 pair differences
    Z = np.load(Path(out_dir) / "pair_dems.npy").astype(float)
    idx = {nm: k for k, nm in enumerate(names)}
    pairs = [(idx[a], idx[b]) for a, b in summary.get("dense_pairs", [])]
    diff = np.full(Z.shape[1:], np.nan)
    for a, pa in enumerate(pairs):  # neighbours: the same span, one frame apart (where one pair's ground ends)
        for b, pb in enumerate(pairs):
            if pb[0] == pa[0] + 1 and pb[1] - pb[0] == pa[1] - pa[0]:
                d = Z[b] - Z[a]
                put = np.isfinite(d) & ~np.isfinite(diff)
                diff[put] = d[put]
    fig = Figure(figsize=(9, 3.2) if wide else (6.5, 5), layout="constrained")
    ax = fig.add_subplot()
    lim = float(np.nanpercentile(np.abs(diff), 98)) if np.isfinite(diff).any() else 1.0
    im = ax.imshow(diff, cmap="RdBu_r", vmin=-lim, vmax=lim, extent=ext, interpolation="nearest")
    fig.colorbar(im, ax=ax, label="height difference (m)", shrink=0.8)
    seam = summary.get("seam_max_abs_mean_over_nmad")
    ax.set_title("neighbouring pairs: later minus earlier" + (f" (largest |mean| / NMAD = {seam:.3f})" if seam else ""),
                 fontsize=9)
    ax.set_xlabel("x east (km)")
    ax.set_ylabel("y north (km)")
    paths["pair_difference"] = _save(fig, out / "pair_difference.png", dpi)
    return paths
