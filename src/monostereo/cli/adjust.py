"""``monostereo adjust``: the block adjustment of a strip alone, from tie observations of any source."""

from __future__ import annotations

from pathlib import Path

import typer

from monostereo.cli.common import print_json, user_errors


def register(app: typer.Typer) -> None:
    @app.command("adjust")
    @user_errors
    def adjust_(
        job: Path = typer.Argument(..., help="Strip job (TOML): camera, planet, frames with time_s, trajectory and attitude (or per-frame poses)."),
        observations: Path = typer.Option(..., "--observations", help="CSV point_id,frame,x_mm,y_mm (or col,row), optional sigma_px or sigma_mm."),
        out: Path = typer.Option(..., "--out", help="Output folder."),
        json_: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Accept an --out holding other files: replace only adjust's own products, leave the rest."),
    ) -> None:
        """Adjust every frame's pose and every point at once (block adjustment with the trajectory and
        attitude priors, blunder test per frame and per observation).

        Writes OUT/poses.csv, adjusted_job.toml (for reconstruct/adjust), adjusted_intersect.toml
        (for intersect), points.csv (with sigmas), residuals.csv, frames.csv, outliers.csv, summary.json,
        products.json. They appear together when the run ends; OUT is locked meanwhile.
        """
        from monostereo.pipeline.strip import run_adjust

        s = run_adjust(job, observations, out, overwrite=overwrite)
        if json_:
            print_json(s)
            return
        from monostereo.cli.reconstruct import print_table

        rows = [("frames", str(len(s["frames"]))), ("points", str(s["points"])),
                ("observations", str(s["observations"])), ("outliers", str(s["outliers"])),
                ("sigma0", ", ".join(f"{v:.3f}" for v in s["sigma0"]))]
        for fl in s["flagged"]:
            rows.append((f"flagged {fl['name']}", f"{fl['kind']} {fl['prior_residual_sigma']:.1f} sigma off: {fl['action']}"
                         + (f" ({fl['correction_deg']:.3f} deg)" if "correction_deg" in fl else "")))
        for note in s.get("notes", []):
            rows.append(("note", note))
        print_table(f"monostereo adjust -> {out}", rows)


__all__ = ["register"]
