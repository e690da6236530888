"""The reconstruction report: one HTML page with matplotlib figures (PNG).

:func:`write_report` writes ``<out_dir>/report.html`` and the figures as PNG files in
``<out_dir>/figures/``. By default the PNGs are also embedded in the page as base64
``data:`` URIs, so that the HTML file alone is complete (mail it, attach it);
``embed_figures=False`` references them relatively (``figures/dem_hillshade.png``) instead,
for a smaller page that must travel with its ``figures/`` folder.

Every input is optional (:class:`ReportInputs`): a section whose data are missing is
replaced by a one-line note saying what to supply, and a section whose data are
inconsistent (wrong shapes) by a note with the reason; the report is always written.

Sections, in order: summary, input frames, tilt by each curve method (table, and a bar
chart of the error when the truth is known), tie-point residuals (histogram, quiver on the
frame), DEM (shaded relief), precision (sigma map), accuracy against the truth DEM (error
map, histogram, RMSE / NMAD / p99), error budget (table of contributions per source).

Convention: DEM rasters are north-up grids in the product frame (x east, y north, z up,
m); residual vectors are ``(d col, d row)`` in pixels (row down) as the caller computed
them (observed - predicted).
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from monostereo.errors import InputError, MonostereoError
from monostereo.io.atomic import atomic_path, atomic_write_text
from monostereo.products.dem import NMAD_FACTOR, Dem, dem_error_stats

__all__ = ["ReportInputs", "Report", "write_report", "dem_error_stats", "NMAD_FACTOR", "pair_notes", "pair_summary"]

MICRORADIAN = 1e-6


@dataclass
class ReportInputs:
    """Everything the reconstruction report can show; every field is optional.

    Attributes
    ----------
    title : str
        Page title.
    summary : mapping, optional
        Key -> value lines of the summary table (job name, number of points, run time...).
    notes : sequence of str
        Free-text remarks shown under the summary.
    frames : sequence of (H, W) arrays or image paths, optional
        The input frames (thumbnails are shown).
    frame_names : sequence of str, optional
        Their names (default ``frame 1``, ``frame 2``...).
    tilt_rad : mapping, optional
        Curve method (``"parabola"``, ``"circle"``, ``"kepler"``, ``"refined"``...) -> tilt
        alpha (rad).
    tilt_truth_rad : float, optional
        The true tilt (rad): adds the error column and the bar chart.
    tilt_sigma_rad : mapping, optional
        Method -> 1-sigma of alpha (rad), when known.
    residuals_px : (N, 2) array, optional
        Tie-point image residuals ``(d col, d row)`` in pixels (after refinement).
    residuals_before_px : (N, 2) array, optional
        The same before refinement (overlaid on the histogram).
    residual_colrow : (N, 2) array, optional
        Pixel positions of the tie points on frame ``residual_frame`` (for the quiver).
    residual_frame : int
        Index into ``frames`` of the frame the residuals are drawn on (default 0).
    dem : Dem, optional
        The gridded DEM (:func:`monostereo.products.dem.grid_points`): shaded relief and
        precision map.
    truth_dem : (H, W) array, optional
        The true heights on the DEM's grid (m, NaN nodata): error map and statistics.
    budget : mapping, optional
        Error budget: source -> contribution (a number, in ``budget_unit``) or source ->
        mapping of named contributions (``{"sigma_z_m": 1.2, "sigma_xy_m": 0.4}``).
    budget_unit : str
        Unit of plain-number contributions (default ``"m"``).
    """

    title: str = "monostereo reconstruction"
    summary: Mapping[str, Any] | None = None
    notes: Sequence[str] = ()
    frames: Sequence[Any] | None = None
    frame_names: Sequence[str] | None = None
    tilt_rad: Mapping[str, float] | None = None
    tilt_truth_rad: float | None = None
    tilt_sigma_rad: Mapping[str, float] | None = None
    residuals_px: Any = None
    residuals_before_px: Any = None
    residual_colrow: Any = None
    residual_frame: int = 0
    dem: Dem | None = None
    truth_dem: Any = None
    budget: Mapping[str, Any] | None = None
    budget_unit: str = "m"


@dataclass(frozen=True)
class Report:
    """What :func:`write_report` wrote.

    Attributes
    ----------
    html : Path
        The page.
    figures : dict of str -> Path
        Figure name -> PNG file.
    omitted : dict of str -> str
        Section -> why it was left out.
    stats : dict
        The accuracy statistics (:func:`dem_error_stats`) when a truth DEM was given.
    """

    html: Path
    figures: dict = field(default_factory=dict)
    omitted: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)


class _Omit(Exception):
    """A section has no data: the message says what to supply."""


# ----------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------
def _esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _fmt(value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return f"{int(value):,}"
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if not math.isfinite(v):
            return "n/a"
        return f"{v:.6g}"
    return str(value)


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    head = "".join(f"<th>{_esc(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{_esc(_fmt(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _figure(n_cols: int = 1, n_rows: int = 1, *, width: float = 8.0, height: float = 4.0,
            margins: tuple[float, float, float, float] = (0.95, 0.25, 0.6, 0.4), space: float = 0.9):
    """A Figure (Agg, no pyplot) with a fixed layout: ``margins`` (left, right, bottom, top)
    and ``space`` between panels in inches.

    A fixed layout, not matplotlib's constrained layout: that measures every text's extent
    for every figure (1.2 s of the report's 2.1 s on the default 2048 px scene, measured);
    the margins here hold the labels the sections draw (ticks, axis labels, one title line).
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout=None)
    left, right, bottom, top = margins
    fig.subplots_adjust(left=left / width, right=1 - right / width, bottom=bottom / height, top=1 - top / height,
                        wspace=space * n_cols / max(width - left - right, 1e-3),
                        hspace=space * n_rows / max(height - bottom - top, 1e-3))
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    return fig, axes


def _stretch(img: np.ndarray) -> tuple[float, float]:
    finite = img[np.isfinite(img)]
    if finite.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(finite, [1, 99])
    return float(lo), float(hi if hi > lo else lo + 1)


def _thumbnail(img: np.ndarray, max_px: int = 400) -> np.ndarray:
    step = max(1, int(math.ceil(max(img.shape[:2]) / max_px)))
    return np.asarray(img[::step, ::step], dtype=np.float64)


def _nice_factor(value: float) -> float:
    """The largest of 1, 2, 5 x 10^k at or below ``value`` (a magnification)."""
    k = math.floor(math.log10(value))
    for m in (5.0, 2.0, 1.0):
        if m * 10.0**k <= value:
            return m * 10.0**k
    return 10.0**k


def _as_image(frame) -> np.ndarray:
    """A frame (array or image path) as a 2D array, not copied (thumbnails convert to float)."""
    if isinstance(frame, (str, os.PathLike)):
        from monostereo.io.raster import read_image

        return read_image(frame, as_float=True)
    a = np.asarray(frame)
    if a.ndim != 2 or a.dtype.kind not in "biuf":
        raise InputError(f"a frame has shape {a.shape}, dtype {a.dtype}: give single-band (H, W) numeric frames")
    return a


def _vectors(name: str, value) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2:
        raise InputError(f"{name} has shape {a.shape}: expected (N, 2) pixels (d col, d row)")
    return a


# ----------------------------------------------------------------------------------------
# sections: each returns (html, {figure name: Figure}) or raises _Omit
# ----------------------------------------------------------------------------------------
def _section_summary(inp: ReportInputs):
    rows = [(k, v) for k, v in (inp.summary or {}).items()]
    parts = []
    if rows:
        parts.append(_table(["quantity", "value"], rows))
    if inp.notes:
        parts.append("<ul>" + "".join(f"<li>{_esc(n)}</li>" for n in inp.notes) + "</ul>")
    if not parts:
        raise _Omit("no summary given (ReportInputs.summary, ReportInputs.notes)")
    return "".join(parts), {}


def _section_inputs(inp: ReportInputs):
    if inp.frames is None or len(inp.frames) == 0:
        raise _Omit("no frames given (ReportInputs.frames)")
    thumbs, shapes = [], []
    for f in inp.frames:  # one full-size frame in memory at a time
        a = _as_image(f)
        thumbs.append(_thumbnail(a, 300))
        shapes.append(a.shape)
        del a
    names = list(inp.frame_names or [])
    n = len(thumbs)
    names += [f"frame {i + 1}" for i in range(len(names), n)]
    cols = min(n, 4)
    rows = int(math.ceil(n / cols))
    fig, axes = _figure(cols, rows, width=3.0 * cols, height=3.0 * rows, margins=(0.1, 0.1, 0.1, 0.35), space=0.3)
    for i, ax in enumerate(axes.ravel()):
        ax.set_axis_off()
        if i < n:
            lo, hi = _stretch(thumbs[i])
            ax.imshow(thumbs[i], cmap="gray", vmin=lo, vmax=hi, interpolation="nearest")
            h, w = shapes[i]
            ax.set_title(f"{names[i]} ({w} x {h} px)", fontsize=9)
    rows_t = [(names[i], f"{shapes[i][1]} x {shapes[i][0]}") for i in range(n)]
    return _table(["frame", "size (px)"], rows_t), {"inputs_frames": fig}


def _section_tilt(inp: ReportInputs):
    if not inp.tilt_rad:
        raise _Omit("no tilt estimates given (ReportInputs.tilt_rad: method -> alpha in rad)")
    truth = inp.tilt_truth_rad
    sig = inp.tilt_sigma_rad or {}
    header = ["method", "alpha (deg)", "alpha (µrad)"]
    if sig:
        header.append("1-sigma (µrad)")
    if truth is not None:
        header.append("error (µrad)")
    rows = []
    errors = {}
    for method, alpha in inp.tilt_rad.items():
        a = float(alpha)
        r = [method, f"{math.degrees(a):.9f}", f"{a / MICRORADIAN:.4f}"]
        if sig:
            r.append(f"{float(sig[method]) / MICRORADIAN:.4g}" if method in sig else "n/a")
        if truth is not None:
            errors[method] = (a - float(truth)) / MICRORADIAN
            r.append(f"{errors[method]:+.4g}")
        rows.append(r)
    text = _table(header, rows)
    if truth is not None:
        text = f"<p>True tilt: {math.degrees(float(truth)):.8f} deg ({float(truth) / MICRORADIAN:.3f} µrad).</p>" + text
    figs = {}
    errors = {m: e for m, e in errors.items() if math.isfinite(e)}
    if truth is not None and errors:
        fig, axes = _figure(width=7.0, height=3.6)
        ax = axes[0, 0]
        names = list(errors)
        vals = np.array([abs(errors[m]) for m in names])
        colours = ["tab:green" if m.lower().startswith("refine") else "tab:blue" for m in names]
        ax.bar(names, np.maximum(vals, 1e-12), color=colours)
        positive = vals[vals > 0]
        if positive.size and positive.max() / max(positive.min(), 1e-30) > 100:
            from matplotlib.ticker import FuncFormatter, NullLocator

            ax.set_yscale("log")
            # plain-text labels (0.001, 10) and no minor ticks: the default mathtext labels
            # ($10^{-3}$) and the minor ticks take ~0.2 s to lay out
            ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            ax.yaxis.set_minor_locator(NullLocator())
        for i, m in enumerate(names):
            ax.annotate(f"{errors[m]:+.3g}", (i, max(vals[i], 1e-12)), ha="center", va="bottom", fontsize=8)
        ax.set_ylabel("|alpha - alpha_true| (µrad)")
        ax.set_title("Tilt error by curve method (green: after refinement)", fontsize=10)
        figs["tilt_error"] = fig
    return text, figs


def _section_residuals(inp: ReportInputs, frames_cache: dict):
    if inp.residuals_px is None:
        raise _Omit("no tie-point residuals given (ReportInputs.residuals_px, (N, 2) pixels)")
    r = _vectors("residuals_px", inp.residuals_px)
    r = r[np.isfinite(r).all(axis=1)]
    if len(r) == 0:
        raise _Omit("the tie-point residuals are all NaN")
    mag = np.hypot(r[:, 0], r[:, 1])
    rows = [
        ("tie points", len(r)),
        ("RMS |r| (px)", float(np.sqrt(np.mean(mag**2)))),
        ("median |r| (px)", float(np.median(mag))),
        ("95th percentile |r| (px)", float(np.percentile(mag, 95))),
        ("max |r| (px)", float(mag.max())),
    ]
    before = None
    if inp.residuals_before_px is not None:
        b = _vectors("residuals_before_px", inp.residuals_before_px)
        b = b[np.isfinite(b).all(axis=1)]
        if len(b):
            before = np.hypot(b[:, 0], b[:, 1])
            rows.append(("RMS |r| before refinement (px)", float(np.sqrt(np.mean(before**2)))))
    figs = {}
    fig, axes = _figure(width=7.0, height=3.6)
    ax = axes[0, 0]
    top = float(np.percentile(np.concatenate([mag, before]) if before is not None else mag, 99.5)) or 1.0
    bins = np.linspace(0, top, 41)
    if before is not None:
        ax.hist(np.clip(before, 0, top), bins=bins, alpha=0.5, color="tab:orange", label="before refinement")
    ax.hist(np.clip(mag, 0, top), bins=bins, alpha=0.7, color="tab:blue", label="after" if before is not None else None)
    if before is not None:
        ax.legend(loc="upper right", fontsize=8)  # a fixed place: "best" is slow on 10^5 bins
    ax.set_xlabel("|residual| (px)")
    ax.set_ylabel("tie points")
    ax.set_title("Tie-point residuals", fontsize=10)
    figs["residuals_histogram"] = fig
    if inp.residual_colrow is not None:
        cr_all = _vectors("residual_colrow", inp.residual_colrow)
        r_all = _vectors("residuals_px", inp.residuals_px)
        if cr_all.shape != r_all.shape:
            raise InputError(
                f"residual_colrow has shape {cr_all.shape}, residuals_px {r_all.shape}: give one position per residual"
            )
        ok = np.isfinite(cr_all).all(axis=1) & np.isfinite(r_all).all(axis=1)
        cr, rr = cr_all[ok], r_all[ok]
        if len(cr) == 0:
            return _table(["statistic", "value"], rows), figs
        frame = frames_cache.get(inp.residual_frame)
        fig, axes = _figure(width=6.4, height=5.6)
        ax = axes[0, 0]
        if frame is not None:
            h, w = frame.shape
            thumb = _thumbnail(frame, 600)
            lo, hi = _stretch(thumb)
            ax.imshow(thumb, cmap="gray", vmin=lo, vmax=hi, alpha=0.55, extent=(-0.5, w - 0.5, h - 0.5, -0.5))
        else:
            w = float(cr[:, 0].max() - min(cr[:, 0].min(), 0)) + 1
            ax.set_xlim(min(cr[:, 0].min(), 0) - 1, cr[:, 0].max() + 1)
            ax.set_ylim(cr[:, 1].max() + 1, min(cr[:, 1].min(), 0) - 1)
        p95 = float(np.percentile(np.hypot(rr[:, 0], rr[:, 1]), 95)) if len(rr) else 1.0
        k = _nice_factor(0.06 * w / p95) if p95 > 0 else 1.0
        ax.quiver(cr[:, 0], cr[:, 1], rr[:, 0] * k, rr[:, 1] * k, angles="xy", scale_units="xy", scale=1,
                  color="red", width=0.004, headwidth=3.5)  # fmt: skip
        ax.set_xlabel("col (px)")
        ax.set_ylabel("row (px)")
        ax.set_title(f"Residual vectors on frame {inp.residual_frame + 1} (magnified x{k:g})", fontsize=10)
        figs["residuals_quiver"] = fig
    return _table(["statistic", "value"], rows), figs


def _check_dem(inp: ReportInputs) -> Dem:
    if inp.dem is None:
        raise _Omit("no DEM given (ReportInputs.dem, from monostereo.products.dem.grid_points)")
    if not isinstance(inp.dem, Dem):
        raise InputError(f"ReportInputs.dem is a {type(inp.dem).__name__}: give a monostereo.products.dem.Dem")
    return inp.dem


def _section_dem(inp: ReportInputs):
    from monostereo.products.hillshade import hillshade_figure

    dem = _check_dem(inp)
    if not dem.valid.any():
        raise _Omit("the DEM has no valid cell")
    g = dem.grid
    x0, y0, x1, y1 = g.bounds
    rows = [
        ("grid (cols x rows)", f"{g.width} x {g.height}"),
        ("spacing (m)", g.spacing),
        ("bounds x (m)", f"{x0:.3f} .. {x1:.3f}"),
        ("bounds y (m)", f"{y0:.3f} .. {y1:.3f}"),
        ("cells with a height", f"{dem.valid.mean() * 100:.1f} %"),
        ("cells filled (no point)", int(dem.filled.sum())),
        ("points gridded", dem.n_points),
        ("points outside the grid", dem.n_outside),
        ("height range (m)", f"{np.nanmin(dem.z):.3f} .. {np.nanmax(dem.z):.3f}"),
        ("weights", "inverse variance (sigma_z)" if dem.weighted else "equal"),
    ]
    fig = hillshade_figure(dem.z, g.spacing, grid=g, colour_bar=True, scale_bar=True, title="Shaded relief")
    return _table(["DEM", "value"], rows), {"dem_hillshade": fig}


def _map_extent(dem: Dem):
    x0, y0, x1, y1 = dem.grid.bounds
    return (x0 / 1000, x1 / 1000, y0 / 1000, y1 / 1000)


def _section_precision(inp: ReportInputs):
    dem = _check_dem(inp)
    s = dem.sigma
    if not np.isfinite(s).any():
        raise _Omit("the DEM has no sigma (cells need point sigmas or at least 2 points each)")
    fig, axes = _figure(width=6.4, height=5.2, margins=(0.85, 0.95, 0.6, 0.4))  # right: the colour bar's label
    ax = axes[0, 0]
    hi = float(np.nanpercentile(s, 99))
    im = ax.imshow(s, cmap="viridis", vmin=0, vmax=hi if hi > 0 else None, extent=_map_extent(dem),
                   interpolation="nearest")  # fmt: skip
    fig.colorbar(im, ax=ax, label="1-sigma of the cell height (m)", shrink=0.85)
    ax.set_xlabel("x east (km)")
    ax.set_ylabel("y north (km)")
    ax.set_title("Precision map", fontsize=10)
    f = np.isfinite(s)
    rows = [
        ("median sigma (m)", float(np.median(s[f]))),
        ("95th percentile sigma (m)", float(np.percentile(s[f], 95))),
        ("cells with a sigma", int(f.sum())),
        ("sigma from", "propagated point sigma_z" if dem.weighted else "scatter / sqrt(n) (n >= 2)"),
    ]
    return _table(["precision", "value"], rows), {"dem_sigma": fig}


def _section_accuracy(inp: ReportInputs, stats_out: dict):
    dem = _check_dem(inp)
    if inp.truth_dem is None:
        raise _Omit("no truth DEM given (ReportInputs.truth_dem, on the DEM's grid)")
    truth = np.asarray(inp.truth_dem, dtype=np.float64)
    stats = dem_error_stats(dem.z, truth)
    stats_out.update(stats)
    if stats["n"] == 0:
        raise _Omit("the DEM and the truth DEM have no valid cell in common")
    e = dem.z - truth
    fig, axes = _figure(2, 1, width=11.0, height=4.6, space=1.8)  # space: the colour bar between the panels
    ax = axes[0, 0]
    lim = stats["p99"] if stats["p99"] > 0 else 1.0
    im = ax.imshow(e, cmap="RdBu_r", vmin=-lim, vmax=lim, extent=_map_extent(dem), interpolation="nearest")
    fig.colorbar(im, ax=ax, label="DEM - truth (m)", shrink=0.85)
    ax.set_xlabel("x east (km)")
    ax.set_ylabel("y north (km)")
    ax.set_title("Height error", fontsize=10)
    ax = axes[0, 1]
    ev = e[np.isfinite(e)]
    ax.hist(np.clip(ev, -1.5 * lim, 1.5 * lim), bins=60, color="tab:blue")
    ax.set_xlabel("DEM - truth (m)")
    ax.set_ylabel("cells")
    ax.set_title(
        f"RMSE {stats['rmse']:.3g} m, NMAD {stats['nmad']:.3g} m, p99 {stats['p99']:.3g} m", fontsize=10
    )
    rows = [
        ("RMSE (m)", stats["rmse"]),
        ("NMAD (m)", stats["nmad"]),
        ("p99 of |error| (m)", stats["p99"]),
        ("mean error (m)", stats["mean"]),
        ("median error (m)", stats["median"]),
        ("max |error| (m)", stats["max_abs"]),
        ("fill fraction", stats["fill_fraction"]),
        ("cells compared", stats["n"]),
    ]
    note = (
        f"<p>NMAD = {NMAD_FACTOR} median(|e - median(e)|), a robust standard deviation; p99 is the "
        "99th percentile of |e|; the fill fraction is the share of truth cells the DEM covers.</p>"
    )
    return _table(["accuracy", "value"], rows) + note, {"dem_error": fig}


def _section_budget(inp: ReportInputs):
    if not inp.budget:
        raise _Omit("no error budget given (ReportInputs.budget: source -> contribution)")
    items = list(inp.budget.items())
    if all(isinstance(v, Mapping) for _, v in items):
        cols: list[str] = []
        for _, v in items:
            cols += [k for k in v if k not in cols]
        rows = [[src] + [v.get(c, float("nan")) for c in cols] for src, v in items]
        header = ["source"] + cols
        values = {src: v.get(cols[0]) for src, v in items} if cols else {}
        label = cols[0] if cols else ""
    elif all(isinstance(v, (int, float, np.floating, np.integer)) for _, v in items):
        unit = inp.budget_unit
        total = math.sqrt(sum(float(v) ** 2 for _, v in items))
        rows = [[src, float(v)] for src, v in items] + [["root sum of squares (independent sources)", total]]
        header = ["source", f"contribution ({unit})"]
        values = {src: float(v) for src, v in items}
        label = f"contribution ({unit})"
    else:
        raise InputError(
            "ReportInputs.budget mixes numbers and mappings: give source -> number, or source -> {name: number}"
        )
    figs = {}
    numeric = {k: float(v) for k, v in values.items() if isinstance(v, (int, float, np.floating, np.integer))}
    if numeric:
        # the left margin holds the longest source name (~0.075 in per character at 10 pt)
        longest = max(len(str(n)) for n in numeric)
        fig, axes = _figure(width=7.0, height=0.4 * len(numeric) + 1.4,
                            margins=(0.3 + 0.075 * longest, 0.25, 0.6, 0.4))
        ax = axes[0, 0]
        names = list(numeric)[::-1]
        ax.barh(names, [abs(numeric[n]) for n in names], color="tab:purple")
        ax.set_xlabel(label)
        ax.set_title("Error budget", fontsize=10)
        figs["error_budget"] = fig
    return _table(header, rows), figs


# ----------------------------------------------------------------------------------------
# the page
# ----------------------------------------------------------------------------------------
_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;border-bottom:2px solid #444}h2{font-size:1.25em;margin-top:1.8em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:0.6em 0}td,th{border:1px solid #ccc;padding:0.25em 0.6em;text-align:left}
th{background:#f2f2f2}td{font-variant-numeric:tabular-nums}img{max-width:100%;height:auto;margin:0.5em 0}
p.note{color:#7a5b00;background:#fff8e0;padding:0.4em 0.8em;border-left:3px solid #e0b000}
footer{margin-top:3em;color:#888;font-size:0.85em}
"""

_SECTIONS = (
    ("summary", "Summary"),
    ("inputs", "Input frames"),
    ("tilt", "Tilt by curve method"),
    ("residuals", "Tie-point residuals"),
    ("dem", "DEM"),
    ("precision", "Precision"),
    ("accuracy", "Accuracy against the truth DEM"),
    ("budget", "Error budget"),
)


def write_report(
    out_dir: str | os.PathLike,
    inputs: ReportInputs | None = None,
    *,
    embed_figures: bool = True,
    filename: str = "report.html",
    dpi: int = 100,
    **fields,
) -> Report:
    """Write the reconstruction report (HTML + PNG figures) into ``out_dir``.

    Parameters
    ----------
    out_dir : str or PathLike
        Directory (created if needed); gets ``report.html`` and ``figures/*.png``.
    inputs : ReportInputs, optional
        What to show. Alternatively give its fields as keywords
        (``write_report(d, dem=dem, tilt_rad={...})``).
    embed_figures : bool
        True (default): PNGs embedded as base64 in the HTML (one self-contained file; the
        PNGs are written to ``figures/`` as well). False: referenced relatively.
    filename : str
        Name of the page.
    dpi : int
        Figure resolution.

    Returns
    -------
    Report
        Paths of the page and figures, omitted sections with reasons, accuracy statistics.

    Notes
    -----
    All files are written atomically. Sections without data are replaced by a note; a
    section whose data are inconsistent is replaced by a note with the reason (the
    ``Report.omitted`` dict lists both), so the pipeline always gets its report.
    """
    if inputs is None:
        try:
            inputs = ReportInputs(**fields)
        except TypeError as exc:
            known = ", ".join(ReportInputs.__dataclass_fields__)
            raise InputError(f"write_report: {exc}; the report's fields are: {known}") from exc
    elif fields:
        raise InputError(f"write_report: give either inputs= or keyword fields, not both (got {sorted(fields)})")
    if not isinstance(inputs, ReportInputs):
        raise InputError(f"inputs is a {type(inputs).__name__}: give a ReportInputs")
    out = Path(out_dir)
    fig_dir = out / "figures"
    figures: dict[str, Path] = {}
    omitted: dict[str, str] = {}
    stats: dict = {}
    frames_cache: dict[int, np.ndarray] = {}
    if inputs.frames is not None and len(inputs.frames):
        try:
            idx = int(inputs.residual_frame)
            if 0 <= idx < len(inputs.frames):
                frames_cache[idx] = _as_image(inputs.frames[idx])
        except MonostereoError:
            pass

    builders = {
        "summary": lambda: _section_summary(inputs),
        "inputs": lambda: _section_inputs(inputs),
        "tilt": lambda: _section_tilt(inputs),
        "residuals": lambda: _section_residuals(inputs, frames_cache),
        "dem": lambda: _section_dem(inputs),
        "precision": lambda: _section_precision(inputs),
        "accuracy": lambda: _section_accuracy(inputs, stats),
        "budget": lambda: _section_budget(inputs),
    }
    body = []
    for key, heading in _SECTIONS:
        try:
            text, figs = builders[key]()
        except _Omit as why:
            omitted[key] = str(why)
            body.append(
                f'<section id="{key}"><h2>{_esc(heading)}</h2><p class="note">Not shown: {_esc(why)}.</p></section>'
            )
            continue
        except (MonostereoError, ValueError, KeyError) as exc:
            omitted[key] = f"{type(exc).__name__}: {exc}"
            body.append(
                f'<section id="{key}"><h2>{_esc(heading)}</h2><p class="note">Not shown: the data for this '
                f"section are inconsistent ({_esc(type(exc).__name__)}: {_esc(exc)}).</p></section>"
            )
            continue
        imgs = []
        for name, fig in figs.items():
            buf = io.BytesIO()
            # zlib level 1: the PNG encoder at matplotlib's default level 6 is ~1/3 of the report's time
            fig.savefig(buf, format="png", dpi=dpi, pil_kwargs={"compress_level": 1})
            png = buf.getvalue()
            path = fig_dir / f"{name}.png"
            with atomic_path(path) as tmp:
                tmp.write_bytes(png)
            figures[name] = path
            alt = _esc(name.replace("_", " "))
            if embed_figures:
                src = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
            else:
                src = f"figures/{name}.png"
            imgs.append(f'<figure><img src="{src}" alt="{alt}" id="fig-{name}"></figure>')
        body.append(f'<section id="{key}"><h2>{_esc(heading)}</h2>{text}{"".join(imgs)}</section>')

    from monostereo import __version__

    page = (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        f"<title>{_esc(inputs.title)}</title><style>{_CSS}</style></head><body>"
        f"<h1>{_esc(inputs.title)}</h1>{''.join(body)}"
        f"<footer>Written by monostereo {_esc(__version__)}.</footer></body></html>\n"
    )
    html_path = atomic_write_text(out / filename, page)
    return Report(html=html_path, figures=figures, omitted=omitted, stats=stats)


def pair_notes(tilt, dense, prod) -> list[str]:
    """The notes of a pair's report from its stage records (``pipeline.reconstruct``'s TiltStage,
    DenseStage, ProductsStage): unavailable tilt methods, the dense matcher's diagnostics, the
    disparity search's source, what the DEM sigma raster holds, the tilt's warnings."""
    notes = [f"tilt method {m} not available: {e}" for m, e in tilt.errors.items()]
    notes.extend(getattr(dense, "diagnostics", None) or [])
    if dense.depth_range_source:
        notes.append(f"disparity search from {dense.depth_range_source}: depth {dense.depth_range_m[0]:.0f}-"
                     f"{dense.depth_range_m[1]:.0f} m")
    notes.append("The DEM sigma raster is the random part per cell: the mean of its matches, whose errors are "
                 "correlated through the shared matching window; the pose/tilt part is common to all cells and "
                 f"given apart (systematic sigma {prod.predicted_systematic_sigma_z_m:.3g} m).")
    notes.extend(f"warning: {w}" for w in tilt.warnings)
    return notes


def pair_summary(frame_names, tilt, tie, refine, dense, inter, prod, timings: Mapping) -> dict:
    """The summary table of a pair's report from its stage records (``pipeline.reconstruct``)
    and the stage timings (s)."""
    summary = {
        "frames": ", ".join(frame_names),
        "tilt method": tilt.method,
        "tilt alpha (rad)": refine.alpha,
        "tilt sigma (rad)": refine.alpha_sigma,
        "tie points": len(tie.colrow1),
        "dense matches": len(dense.colrow1),
        "dense fraction valid": dense.fraction_valid,
        "points in the cloud": prod.n_points,
        "median intersection angle (deg)": inter.median_angle_deg,
        "DEM spacing (m)": prod.spacing,
        "predicted sigma_z, median (m)": prod.predicted_sigma_z_m,
        "predicted systematic sigma_z (m)": prod.predicted_systematic_sigma_z_m,
        "predicted sigma of the DEM's mean error (m)": prod.predicted_bias_sigma_m,
        "tilt choice": tilt.reason,
    }
    for k, v in timings.items():
        summary[f"time {k} (s)"] = round(v, 2)
    return summary
