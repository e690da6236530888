"""``monostereo demo``: simulate the built-in scene, reconstruct it, and compare with the truth."""

from __future__ import annotations

import math
from pathlib import Path

import typer

from monostereo.cli.common import print_json, progress_display, user_errors


def demo_rows(fig: dict) -> list[tuple[str, str]]:
    """Rows (name, value) of the demo table."""
    f = lambda v, spec=".3g": "-" if v is None or not math.isfinite(v) else format(v, spec)  # noqa: E731
    rows = [(f"tilt error, {m} (rad)", f"{e:+.3g}") for m, e in fig["tilt_error_rad"].items()]
    rows += [
        ("DEM RMSE vs truth (m)", f(fig["dem_rmse_m"])),
        ("DEM NMAD (m)", f(fig["dem_nmad_m"])),
        ("DEM p99 |error| (m)", f(fig["dem_p99_m"])),
        ("DEM fill, cells both frames see", "-" if not math.isfinite(fig["dem_fill_fraction"])
         else f"{100 * fig['dem_fill_fraction']:.1f} %"),
        ("predicted sigma_z, median (m)", f(fig["predicted_sigma_z_m"])),
        ("predicted sigma_z, RMS (m)", f(fig["predicted_sigma_z_rms_m"])),
        ("RMSE / predicted RMS", f(fig["dem_rmse_m"] / fig["predicted_sigma_z_rms_m"], ".2f")),
        ("paper's model error, RMS (m)", f(fig["paper_model_error_m"])),
    ]
    t = fig.get("timings_s", {})
    for k in ("simulate", "reconstruct"):
        if k in t:
            rows.append((f"time {k} (s)", f"{t[k]:.1f}"))
    return rows


def register(app: typer.Typer) -> None:
    @app.command("demo")
    @user_errors
    def demo(
        out: Path = typer.Option(Path("demo-out"), "--out", help="Output folder (sim/, job.toml, recon/)."),
        size: int = typer.Option(None, "--size", help="Frame width in pixels (default 1024, the scene's own; field of view kept)."),
        seed: int = typer.Option(None, "--seed", min=0, help="Scene seed (sensor noise, the inertial unit's error)."),
        json_: bool = typer.Option(False, "--json", help="Print the demo figures as JSON."),
        quiet: bool = typer.Option(False, "--quiet", help="No progress lines."),
    ) -> None:
        """Simulate the Moon scene, write its job, reconstruct, and print the errors against the truth.

        Writes OUT/sim (frames + truth), OUT/job.toml (what a user has: S1, the MEASURED D,
        S2), OUT/recon (cloud, DEM, ortho, hillshade, report.html).
        """
        from monostereo.cli.reconstruct import print_table
        from monostereo.io.atomic import check_output_file
        from monostereo.pipeline.demo import DEFAULT_DEMO_SIZE, DEMO_KEYS, run_demo

        if out.exists() and not out.is_dir():
            from monostereo.errors import InputError

            raise InputError(f"--out {str(out)!r} is an existing file: give a folder")
        # OUT/sim and OUT/recon are checked by simulate and reconstruct; OUT/job.toml is
        # replaced only when it is a job monostereo wrote
        check_output_file(out / "job.toml", ours=_is_monostereo_job)

        with progress_display(not (quiet or json_)) as progress:
            fig, result = run_demo(out, size=DEFAULT_DEMO_SIZE if size is None else size, seed=seed, progress=progress)
        if json_:
            print_json({k: fig[k] for k in DEMO_KEYS})
            return
        print_table(f"monostereo demo -> {out} (report: {result.summary['report']})", demo_rows(fig))


def _is_monostereo_job(path: Path) -> bool:
    try:
        with open(path, encoding="utf-8") as f:
            return f.readline().startswith("# monostereo reconstruction job, written by")
    except (OSError, UnicodeDecodeError):
        return False


__all__ = ["register", "demo_rows"]
