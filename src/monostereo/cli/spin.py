"""``monostereo spin``: axis, rate and shape of a spinning body from frames of one fixed camera."""

from __future__ import annotations

from pathlib import Path

import typer

from monostereo.cli.common import fail, print_json, progress_display, user_errors


def register(app: typer.Typer) -> None:
    @app.command("spin")
    @user_errors
    def spin(
        job: Path = typer.Argument(None, help="Spin job (TOML): camera, camera_pose, frames, optional scale/known/truth."),
        out: Path = typer.Option(..., "--out", "-o", help="Output directory (stages 01..04 and summary.json)."),
        demo: bool = typer.Option(False, "--demo", help="Simulate the demo body into --out first, then run its job."),
        frames: int = typer.Option(12, "--frames", help="Demo: number of frames (8 deg apart; 12 keeps the rate error < 0.1 % by > 3 sigma)."),
        size: int = typer.Option(320, "--size", help="Demo: frame width = height (px); the focal length scales with it."),
        samples: int = typer.Option(4, "--samples", help="Demo: samples per pixel (perfect square)."),
        seed: int = typer.Option(0, "--seed", min=0, help="Demo: seed of the sensor noise."),
        exposure: float = typer.Option(1.5, "--exposure", help="Demo: exposure, a factor on the default signal (15000 electrons at unit radiance)."),
        report: bool = typer.Option(True, "--report/--no-report", help="Write 05_report.png (4 panels)."),
        json_: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace files of the products' names that spin did not write."),
        from_: int = typer.Option(None, "--from", help="Resume: 1 reruns every stage; 2 reuses the tracks of OUT/stages "
                                                       "(inputs unchanged). Default: 2 when the record is there."),
    ) -> None:
        """Estimate the spin axis and rate from SIFT tracks, intersect the body points, score.

        The body turns right-handed about +axis; points are in the body frame (= the lab
        frame at the first frame), m. The scale comes from
        [scale] distance_to_axis_m (L, the camera-to-axis distance) or from
        [scale] known_length_m between two body points
        (a_px, b_px in one frame); with both, L scales and the length is checked; with
        neither everything is in units of L.
        """
        from monostereo.pipeline.spin import run_spin, spin_demo
        from monostereo.pipeline.stages import ProgressEvent


        if demo == (job is not None):
            fail("give either a JOB file or --demo (not both, not neither)")
        if demo and seed < 0:
            fail(f"--seed {seed}: give a seed >= 0")
        written: list = []

        def finish(run_dir: Path) -> None:
            if not report:
                return
            from monostereo.io.raster import read_image
            from monostereo.io.spin_job import load_spin_job
            from monostereo.report.spin import write_spin_report

            spin_job = load_spin_job(run_dir / "spin_job.toml" if demo else job)
            first = spin_job.resolve(spin_job.frames[0].image)
            written.append(write_spin_report(run_dir, frame0=read_image(first) if first.exists() else None))

        with progress_display(not json_) as progress:
            if demo:
                summary = spin_demo(out, n_frames=frames, size_px=size, samples=samples, seed=seed, exposure=exposure,
                                    progress=progress, finish=finish, overwrite=overwrite)
            else:
                summary = run_spin(job, out, progress=progress, finish=finish, overwrite=overwrite, start=from_)
            if written and progress is not None:
                progress(ProgressEvent("spin", "report", message=str(out / written[0].name)))
        if json_:
            print_json(summary)
            return
        rate = summary["spin_rate_deg_s"]
        unit = "m" if summary["scale_known"] else "L"
        typer.echo(f"frames / tracks / points   {summary['frames']} / {summary['tracks']} / {summary['points']}")
        typer.echo("spin rate                  " + ("n/a (no frame times)" if rate is None else f"{rate:.6g} deg/s"))
        typer.echo("axis direction (lab)       (" + ", ".join(f"{v:.6f}" for v in summary["axis_direction"]) + ")")
        point = summary["axis_point_m"] if summary["scale_known"] else summary["axis_point_units_of_L"]
        typer.echo("axis point (lab)           (" + ", ".join(f"{v:.6g}" for v in point) + f") {unit}")
        src = summary.get("scale_source")
        if src is None:
            typer.echo("scale                      unknown: lengths in units of L (give [scale] distance_to_axis_m or known_length_m)")
        else:
            sig = summary.get("L_sigma_m")
            extra = f" +- {sig:.3g} m" if src == "known_length" and sig is not None else ""
            typer.echo(f"{'scale (' + src + ')':<27s}L = {summary['L_m']:.6g} m{extra}")
        kl = summary.get("known_length")
        if kl is not None and not kl["applied"]:
            typer.echo(f"known length check         measured {kl['measured_m']:.6g} m for {kl['length_m']:.6g} m "
                       f"({kl['difference_percent']:+.3g} %)")
        if summary["rms_px"] is not None:
            typer.echo(f"reprojection RMS           {summary['rms_px']:.3f} px")
        if summary.get("rate_sigma_rad_s") is not None and rate is not None:
            typer.echo(f"spin rate 1-sigma          {100 * summary['rate_sigma_rad_s'] / summary['rate_rad_s']:.3g} %")
        chk = summary.get("fixed_axis_check")
        if chk is not None:
            verdict = "consistent" if chk["consistent"] else "NOT a fixed axis (precession or nutation?)"
            sig = chk["axis_drift_sigma_deg"]
            typer.echo(f"fixed-axis check           halves {chk['axis_drift_deg']:.3g} deg apart"
                       + (f" (sigma {sig:.2g} deg)" if sig is not None else "") + f": {verdict}")
        if summary["median_sigma_m"] is not None:
            typer.echo(f"median point sigma         {summary['median_sigma_m']:.4g} {unit}")
        if summary["paper_base_scale_error"] is not None:
            typer.echo(f"paper base 2L tan(a/2)     {100 * summary['paper_base_scale_error']:.4f} % too long (first pair)")
        acc = summary.get("accuracy")
        if acc:
            typer.echo(f"axis direction error       {acc['axis_direction_error_deg']:.4f} deg")
            typer.echo(f"axis offset                {acc['axis_offset_m']:.4g} m")
            if acc["spin_rate_error_deg_s"] is not None:
                typer.echo(f"spin rate error            {acc['spin_rate_error_deg_s']:.4g} deg/s ({acc['spin_rate_error_percent']:.3f} %)")
            typer.echo(f"point error median / RMS   {acc['point_error_median_m']:.4g} / {acc['point_error_rms_m']:.4g} m")
            pb = summary["paper_base_check"]
            typer.echo(f"pair 0-1 median error      exact {pb['exact_error_median_m']:.4g} m, paper base {pb['paper_error_median_m']:.4g} m")
        typer.echo(f"written to {out}")
