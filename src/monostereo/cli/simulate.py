"""``monostereo simulate``: render a scene (frames + manifest + truth) into a folder."""

from __future__ import annotations

from pathlib import Path

import typer

from monostereo.cli.common import fail, print_json, progress_display, user_errors


def register(app: typer.Typer) -> None:
    @app.command()
    @user_errors
    def simulate(
        scene: Path = typer.Argument(None, help="Scene file (TOML). Omit with --default."),
        out: Path = typer.Option(..., "--out", help="Output folder (created; a previous simulation's products there are replaced; a folder holding other files is refused without --overwrite)."),
        default: bool = typer.Option(False, "--default", help="Run the default scene (the Moon, 50 km, 2 frames)."),
        size: int = typer.Option(None, "--size", help="Frame width in pixels (field of view kept)."),
        seed: int = typer.Option(None, "--seed", min=0, help="Override the scene's seed (noise, inertial unit, check points)."),
        json_: bool = typer.Option(False, "--json", help="Print a JSON summary."),
        quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
        strip: int = typer.Option(None, "--strip", help="With --default: a strip of N frames (2-16; drifting attitude, "
                                                         "frame 7's archived attitude 1 deg off) and its strip_job.toml."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Accept an --out holding other files: replace only simulate's own products, leave the rest."),
        from_: int = typer.Option(1, "--from", help="Resume: 2 reuses the frames of OUT/stages when the scene is unchanged "
                                                    "(else they are rendered again); 1 renders everything."),
    ) -> None:
        """Render the frames of one camera on a moving spacecraft, with the truth.

        Writes OUT/frame_NN.png (or .tif), manifest.json (true poses, S1, D, S2, the
        measured D), truth_dem.tif, check_points.csv and scene.toml (the scene that ran;
        with --default, a commented scene file to start from).
        """
        from monostereo.pipeline.simulate import run_scene, simulate_default, with_image_size
        from monostereo.io.scene import load_scene

        if default == (scene is not None):
            fail("give a scene file or --default (not both)")
        if strip is not None:
            if not default:
                fail("--strip goes with --default (the default strip scene)")
            from monostereo.pipeline.strip_sim import simulate_strip

            job = simulate_strip(out, n_frames=strip, size=256 if size is None else size, seed=1 if seed is None else seed,
                                 blunder_frame=7 if strip >= 7 else None)
            if json_:
                print_json({"out_dir": str(out), "job": str(job), "frames": strip})
                return
            typer.echo(f"wrote a strip of {strip} frames to {out}; its job: {job}")
            return
        with progress_display(not (quiet or json_)) as progress:
            if default:
                manifest = simulate_default(out, size=1024 if size is None else size, seed=seed, progress=progress,
                                            overwrite=overwrite, start=from_)
            else:
                cfg = load_scene(scene)
                if size is not None:
                    cfg = with_image_size(cfg, size)
                manifest = run_scene(cfg, out, seed=seed, progress=progress, overwrite=overwrite, start=from_)
        summary = manifest.summary()
        if json_:
            print_json(summary)
            return
        typer.echo(f"wrote {len(summary['frames'])} frames to {summary['out_dir']}")
        typer.echo(
            f"base {summary['base_m'] / 1e3:.3f} km, height {summary['height_m'] / 1e3:.3f} km, "
            f"B/H {summary['base_to_height']:.3f}, tilt {summary['tilt_deg']:.4f} deg, "
            f"overlap {100 * summary['footprint_overlap']:.0f} %"
        )
        typer.echo(f"{summary['rays_per_second'] / 1e6:.2f} M rays/s ({summary['render_seconds']:.2f} s of ray casting)")
