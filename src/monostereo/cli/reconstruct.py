"""``monostereo reconstruct``: a point cloud, a DEM and a report from a reconstruction job."""

from __future__ import annotations

import math
from pathlib import Path

import typer

from monostereo.cli.common import print_json, progress_display, user_errors


def _fmt(v, spec: str = ".4g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec) if isinstance(v, (int, float)) else str(v)


def summary_rows(s: dict) -> list[tuple[str, str]]:
    """Rows (name, value) of the reconstruction summary table."""
    rows = [("tilt method", s["tilt_method"])]
    if s.get("tilt_choice"):
        rows.append(("tilt choice", s["tilt_choice"]))
    rows += [("warning", w) for w in s.get("warnings", [])]
    for m, a in s["tilt_rad"].items():
        rows.append((f"tilt alpha, {m} (rad)", f"{a:.9f} +- {s['tilt_sigma_rad'].get(m, float('nan')):.2g}"))
    if s["refined"]:
        rows.append(("tilt alpha, refined (rad)", f"{s['alpha_rad']:.9f} +- {s['alpha_sigma_rad']:.2g}"))
    rows += [
        ("tie points", _fmt(s["tie_points"], "d")),
        ("dense matches", f"{s['dense_matches']} ({100 * s['dense_fraction_valid']:.1f} % of the overlap)"),
        ("points in the cloud", _fmt(s["points"], "d")),
        ("median intersection angle (deg)", _fmt(s["median_angle_deg"])),
        ("DEM", f"{s['dem_shape'][1]} x {s['dem_shape'][0]} cells of {s['dem_spacing_m']:g} m"),
        ("predicted sigma_z, median (m)", _fmt(s["predicted_sigma_z_m"])),
        ("predicted systematic sigma_z (m)", _fmt(s.get("predicted_systematic_sigma_z_m"))),
    ]
    ev = s.get("evaluation") or {}
    if "tilt_error_rad" in ev:
        for m, e in ev["tilt_error_rad"].items():
            rows.append((f"tilt error, {m} (rad)", f"{e:+.3g}"))
    if "dem" in ev:
        d = ev["dem"]
        rows += [
            ("DEM RMSE vs truth (m)", _fmt(d["rmse"])),
            ("DEM NMAD (m)", _fmt(d["nmad"])),
            ("DEM p99 |error| (m)", _fmt(d["p99"])),
            ("DEM fill (cells both frames see)", f"{100 * ev['dem_fill_fraction']:.1f} %"),
        ]
    if "paper_model_error_m" in ev:
        rows.append(("paper's model vs rigorous, RMS (m)", _fmt(ev["paper_model_error_m"])))
    rows.append(("total time (s)", f"{sum(s['timings_s'].values()):.1f}"))
    rows.append(("report", s["report"] or "-"))
    return rows


def print_table(title: str, rows) -> None:
    """A two-column rich table on stdout."""
    from rich.console import Console
    from rich.table import Table

    t = Table(title=title, show_header=False)
    t.add_column("what")
    t.add_column("value", justify="right")
    for k, v in rows:
        t.add_row(k, v)
    Console(highlight=False).print(t)


def register(app: typer.Typer) -> None:
    @app.command("reconstruct")
    @user_errors
    def reconstruct_(
        job: Path = typer.Argument(..., help="Reconstruction job (TOML): camera, frames, trajectory, planet, options."),
        out: Path = typer.Option(..., "--out", help="Output folder: cloud, DEM, ortho, hillshade, report, stages/."),
        from_: int = typer.Option(1, "--from", help="First stage to run (1 load .. 8 report); earlier stages are read from OUT/stages."),
        json_: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
        quiet: bool = typer.Option(False, "--quiet", help="No progress lines."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Accept an --out holding other files: replace only reconstruct's own products, leave the rest."),
        memory_gb: float = typer.Option(4.0, "--memory-gb", help="Memory budget (GB) of the run: sets the dense tile size and the point chunk; refused up front, with the figure, when one tile or the per-point records cannot fit."),
        workers: int = typer.Option(None, "--workers", help="Run the dense tiles on a dask LocalCluster of N worker processes (default: in this process; same products bit for bit)."),
        scheduler: str = typer.Option(None, "--scheduler", help="Run the dense tiles on an existing dask cluster (tcp://host:port; workers that see the same files)."),
    ) -> None:
        """Reconstruct the surface from two frames of one camera and its trajectory
        (S1, D, S2, an ephemeris CSV or a TLE).

        Stages: 1 load, 2 tilt, 3 tiepoints, 4 refine, 5 dense, 6 intersect, 7 products,
        8 report. Products in OUT: cloud.las, cloud.ply, dem.tif, dem_sigma.tif,
        dem_count.tif, dem_lonlat.tif and dem_lonlat_sigma.tif (planet-centred jobs),
        ortho.tif, hillshade.png, tiepoints.csv, report.html, summary.json, products.json
        (sha256 of every file, run id). The products appear together when the run ends; OUT
        is locked meanwhile. With --from N, a stage before N whose inputs changed is rerun.
        """
        from monostereo.io.jobfile import load_toml
        from monostereo.io.strip_job import is_strip_job

        if is_strip_job(load_toml(job)):  # N != 2 frames or a [strip] table: the strip pipeline
            from monostereo.cli.strip import strip_rows
            from monostereo.pipeline.strip import reconstruct_strip

            with progress_display(not (quiet or json_)) as progress:
                res = reconstruct_strip(job, out, progress=progress, start=from_, overwrite=overwrite)
            _show(res.summary, f"monostereo reconstruct (strip) -> {out}", strip_rows, quiet=quiet, json_=json_)
            return
        from monostereo.pipeline.reconstruct import reconstruct

        with progress_display(not (quiet or json_)) as progress:
            result = reconstruct(job, out, start=from_, progress=progress, overwrite=overwrite,
                                 memory_gb=memory_gb, workers=workers, scheduler=scheduler)
        _show(result.summary, f"monostereo reconstruct -> {out}", summary_rows, quiet=quiet, json_=json_)


def _show(summary: dict, title: str, rows, *, quiet: bool, json_: bool) -> None:
    """The stages reused and rerun (stderr), then the summary as JSON or as a table."""
    if not (quiet or json_):
        typer.echo(f"stages reused: {', '.join(summary['stages_reused']) or 'none'}; "
                   f"rerun: {', '.join(summary['stages_rerun'])}", err=True)
    if json_:
        print_json(summary)
        return
    print_table(title, rows(summary))


__all__ = ["register", "summary_rows", "print_table"]
