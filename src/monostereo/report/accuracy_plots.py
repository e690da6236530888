"""PNG plots of the error budget (matplotlib, Agg backend, written atomically).

Five figures, from the sweeps of :func:`monostereo.budget.study.plot_data`:

``sigma_vs_base.png``
    sigma_Z and sigma_XY (m) of the point under the middle of the base against the base
    (km), with the image-only part and the normal-case formula (H/B)(H/f) sqrt(2) sigma_x.
``sigma_vs_d_sigma.png``
    sigma_Z, sigma_XY (m) against the position sigma of D (m), log-log.
``paper_error_vs_tilt.png``
    The error (m) of the paper's model (simplified cosines) on exact data against the
    tilt between the frames (deg): at the middle point and the worst over the overlap.
``tilt_error_vs_arc.png``
    |alpha - theta| (rad) of the three curve methods against the arc length (km), with the
    closed form of the parabola, theta^3 / 16.
``overlap_map.png``
    Maps over the overlap of the two frames (along / cross track, km): sigma_Z (m) of all
    sources, and the paper model's error (m).

Convention: sigmas in the local frame of the point (x along track, y cross track, z up).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # noqa: E402  (no display, no warnings)
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from monostereo.errors import InputError  # noqa: E402
from monostereo.io.atomic import atomic_path  # noqa: E402

__all__ = ["PLOT_NAMES", "write_accuracy_plots"]

#: File names of the figures, in order.
PLOT_NAMES = ("sigma_vs_base.png", "sigma_vs_d_sigma.png", "paper_error_vs_tilt.png", "tilt_error_vs_arc.png",
              "overlap_map.png")

_FLOOR = 1e-16  # rad: rounding floor for log axes


def _save(fig: Figure, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    return path


def _line_axes():
    """A (7 x 4.5 in) figure with one axes, for the line plots."""
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    return fig, fig.add_subplot()


def _finish(fig: Figure, ax, *, xlabel: str, ylabel: str, title: str) -> Figure:
    """Labels, title, grid and legend of a line plot."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)  # a fixed place: "best" can be slow
    return fig


def _base(data: dict, title: str) -> Figure:
    fig, ax = _line_axes()
    b = data["base_km"]
    ax.plot(b, data["sigma_z_m"], label="sigma_Z (all sources)", lw=2)
    ax.plot(b, data["sigma_xy_m"], label="sigma_XY (all sources)", lw=2)
    ax.plot(b, data["sigma_z_by_source_m"]["image"], "--", label="sigma_Z, image only")
    ax.plot(b, data["normal_case_sigma_z_m"], ":", color="k", label="normal case (H/B)(H/f)sqrt(2) sigma_x")
    ax.plot(b, data["sigma_z_by_source_m"]["d"], "-.", label="sigma_Z, D only")
    ax.axvline(data["plan_base_km"], color="grey", lw=0.8)
    ax.set_yscale("log")
    return _finish(fig, ax, xlabel="base B (km)", ylabel="sigma (m)", title=title)


def _d_sigma(data: dict, title: str) -> Figure:
    fig, ax = _line_axes()
    s = data["d_sigma_m"]
    ax.loglog(s, data["sigma_z_m"], label="sigma_Z", lw=2)
    ax.loglog(s, data["sigma_xy_m"], label="sigma_XY", lw=2)
    ax.axvline(data["plan_d_sigma_m"], color="grey", lw=0.8, label="plan")
    return _finish(fig, ax, xlabel="position sigma of D per axis (m)", ylabel="sigma at the middle point (m)", title=title)


def _paper(data: dict, title: str) -> Figure:
    fig, ax = _line_axes()
    t = np.degrees(data["tilt_rad"])
    ax.loglog(t, np.maximum(data["error_max_m"], 1e-9), label="worst point of the overlap", lw=2)
    ax.loglog(t, np.maximum(data["error_middle_m"], 1e-9), label="point under the middle of the base", lw=2)
    ax.axvline(np.degrees(data["plan_tilt_rad"]), color="grey", lw=0.8, label="plan")
    return _finish(fig, ax, xlabel="tilt between the frames (deg)", ylabel="|paper model - truth| (m)", title=title)


def _methods(data: dict, title: str) -> Figure:
    fig, ax = _line_axes()
    s = data["arc_km"]
    for name, err in data["error_rad"].items():
        ax.loglog(s, np.maximum(err, _FLOOR), "o-" if name == "parabola" else ".-", ms=3, label=name)
    ax.loglog(s, np.maximum(data["parabola_closed_form_rad"], _FLOOR), "k:", label="2 atan(2 tan(theta/4)) - theta")
    ax.axvline(data["plan_arc_km"], color="grey", lw=0.8, label="plan")
    return _finish(fig, ax, xlabel="arc length S1-S2 (km)", ylabel="|alpha - true tilt| (rad)", title=title)


def _map(data: dict, title: str) -> Figure:
    fig = Figure(figsize=(10, 4.2), layout="constrained")
    for k, (key, name) in enumerate((("sigma_z_m", "sigma_Z, all sources (m)"),
                                     ("paper_error_m", "|paper model - truth| (m)"))):
        ax = fig.add_subplot(1, 2, k + 1)
        sc = ax.scatter(data["along_km"], data["cross_km"], c=data[key], s=40, cmap="viridis")
        fig.colorbar(sc, ax=ax, label=name)
        ax.plot([0], [0], "r+", ms=10)
        ax.set_aspect("equal")
        ax.set_xlabel("along track (km)")
        ax.set_ylabel("cross track (km)")
        ax.set_title(name)
    fig.suptitle(title)
    return fig


def write_accuracy_plots(data: dict, out_dir: str | Path, *, label: str = "") -> list[Path]:
    """Write the PNGs of :data:`PLOT_NAMES` into ``out_dir`` (created if needed).

    Parameters
    ----------
    data : dict
        :func:`monostereo.budget.study.plot_data` of a plan.
    out_dir : path
    label : str
        Appended to each title (e.g. "Moon, H = 100 km, f = 100 mm").

    Returns
    -------
    list of Path
        The files written (each atomically).
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"plots directory {str(out)!r} is an existing file: give a directory path")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"plots directory {str(out)!r} cannot be created ({exc.strerror}): give a writable path") from None
    sfx = f"\n{label}" if label else ""
    figs = (
        _base(data["base"], "Precision of the point under the middle of the base" + sfx),
        _d_sigma(data["d_sigma"], "Precision against the position sigma of D" + sfx),
        _paper(data["paper"], "Error of the paper's simplified cosines (exact data)" + sfx),
        _methods(data["methods"], "Tilt error of the curve methods on a circular orbit" + sfx),
        _map(data["map"], f"Over the overlap (base {data['map']['base_km']:.3g} km; + = under the middle of the base)" + sfx),
    )
    return [_save(fig, out / name) for fig, name in zip(figs, PLOT_NAMES)]
