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
        overwrite: bool = typer.Option(False, "--overwrite",
                                       help="Replace an existing file that job-from-manifest did not write (or that was edited)."),
        json_: bool = typer.Option(False, "--json", help="Print a JSON summary."),
    ) -> None:
        """Write the job a user would have for a simulation: camera, frames, S1, the MEASURED D, S2.

        The truth (truth DEM, true poses) goes to [truth], used only for evaluation. Every
        value is checked before anything is written; an existing OUT is replaced only when
        job-from-manifest wrote it and it was not edited since (else --overwrite).
        """
        import math

        from monostereo.errors import ConfigError, MonostereoError

        if method not in ("auto", "parabola", "circle", "kepler"):
            raise ConfigError(f"--method {method!r}: choose auto, parabola, circle or kepler")
        if trajectory not in ("points", "ephemeris"):
            raise ConfigError(f"--trajectory {trajectory!r}: choose points or ephemeris")
        if d_sigma_m is not None and not (math.isfinite(d_sigma_m) and 0 <= d_sigma_m <= 1e6):
            raise ConfigError(f"--d-sigma-m {d_sigma_m!r}: give a sigma >= 0 in metres, e.g. 0.01")
        try:
            path, job = write_checked_job(manifest, out, method=method, refine=not no_refine, d_sigma_m=d_sigma_m,
                                          trajectory=trajectory, overwrite=overwrite)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            if isinstance(exc, MonostereoError):
                raise
            raise ConfigError(f"manifest {str(manifest)!r} is incomplete or malformed ({type(exc).__name__}: {exc}): "
                              "rerun `monostereo simulate`") from None
        if json_:
            print_json({"job": str(path), "frames": job.frame_names, "method": method, "trajectory": trajectory,
                        "attitude_law": job.attitude.law})
            return
        typer.echo(f"wrote {path} (frames {', '.join(job.frame_names)}, method {method}, trajectory {trajectory}, "
                   f"attitude {job.attitude.law})")


def write_checked_job(manifest, out: Path, *, trajectory: str, overwrite: bool = False, **options):
    """Validate, then write the job (sealed: a rerun may replace it while it is unedited) and
    its companion CSVs; returns (path, job). Nothing is written when a check fails."""
    import tomllib

    from monostereo.io.atomic import atomic_write_text, check_output_file, is_sealed, seal_text
    from monostereo.io.reconstruct_job import parse_reconstruct_job
    from monostereo.io.tables import write_ephemeris
    from monostereo.pipeline.demo import _attitude_table_csv, job_toml_from_manifest, manifest_ephemeris
    from monostereo.pipeline.simulate import load_manifest

    m = load_manifest(manifest)
    p = check_output_file(out, overwrite=overwrite, ours=lambda q: is_sealed(q, "job-from-manifest"))
    companions = {}
    if trajectory == "ephemeris":
        companions["ephemeris"] = p.with_name(f"{p.stem}_ephemeris.csv")
    if m.data["trajectory"].get("attitude_law") == "table":
        companions["attitude_table"] = p.with_name(f"{p.stem}_attitude.csv")
    for q in companions.values():
        check_output_file(q, overwrite=overwrite, ours=lambda f: _is_companion(f))
    if "ephemeris" in companions:
        write_ephemeris(manifest_ephemeris(m), companions["ephemeris"])
    if "attitude_table" in companions:
        atomic_write_text(companions["attitude_table"], _attitude_table_csv(m))
    text = job_toml_from_manifest(m, p, **options, **{k: v.name for k, v in companions.items()})
    job = parse_reconstruct_job(tomllib.loads(text), source=str(p), base_dir=p.parent)  # before writing
    atomic_write_text(p, seal_text(text, "job-from-manifest"))
    return p, job


def _is_companion(path: Path) -> bool:
    """A companion CSV of job-from-manifest: its header is one we write."""
    try:
        with open(path, encoding="utf-8") as f:
            head = f.readline()
    except (OSError, UnicodeDecodeError):
        return False
    return head.startswith(("t_s,qw,qx,qy,qz", "t_s,x_m,y_m,z_m"))


__all__ = ["register", "write_checked_job"]
