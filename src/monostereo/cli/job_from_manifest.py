"""``monostereo job-from-manifest``: a reconstruction job from a simulation's manifest."""

from __future__ import annotations

from pathlib import Path

import typer

from monostereo.cli.common import print_json, user_errors


def register(app: typer.Typer) -> None:
    @app.command("job-from-manifest")
    @user_errors
    def job_from_manifest(
        manifest: Path = typer.Argument(..., help="A simulation's manifest.json (or its folder)."),
        out: Path = typer.Option(..., "--out", help="The job file to write (TOML)."),
        method: str = typer.Option("auto", "--method",
                                   help="Tilt curve: auto (the most precise reading, default) | parabola | circle | kepler."),
        no_refine: bool = typer.Option(False, "--no-refine", help="Write refine = false."),
        d_sigma_m: float = typer.Option(None, "--d-sigma-m", help="Sigma of D (m) to write; default the scene's inertial-unit noise."),
        trajectory: str = typer.Option("points", "--trajectory",
                                       help="points (S1, measured D, S2) | ephemeris (writes STEM_ephemeris.csv beside the job)."),
        json_: bool = typer.Option(False, "--json", help="Print a JSON summary."),
    ) -> None:
        """Write the job a user would have for a simulation: camera, frames, S1, the MEASURED D, S2.

        The truth (truth DEM, true poses) goes to [truth], used only for evaluation.
        """
        from monostereo.errors import ConfigError
        from monostereo.io.reconstruct_job import load_reconstruct_job
        from monostereo.pipeline.demo import write_job_from_manifest

        if method not in ("auto", "parabola", "circle", "kepler"):
            raise ConfigError(f"--method {method!r}: choose auto, parabola, circle or kepler")
        if trajectory not in ("points", "ephemeris"):
            raise ConfigError(f"--trajectory {trajectory!r}: choose points or ephemeris")
        path = write_job_from_manifest(manifest, out, method=method, refine=not no_refine, d_sigma_m=d_sigma_m,
                                       trajectory=trajectory)
        job = load_reconstruct_job(path)  # the job we wrote must validate
        if json_:
            print_json({"job": str(path), "frames": job.frame_names, "method": method, "trajectory": trajectory,
                        "attitude_law": job.attitude.law})
            return
        typer.echo(f"wrote {path} (frames {', '.join(job.frame_names)}, method {method}, trajectory {trajectory}, "
                   f"attitude {job.attitude.law})")


__all__ = ["register"]
