"""``monostereo accuracy``: the error budget of a one-camera stereo plan, analytic + Monte Carlo."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import typer

from monostereo.cli.common import fail, print_json, user_errors

#: Flag of each plan key (error messages name the flag the user typed).
_FLAGS = {
    "planet.name": "--planet",
    "orbit.altitude_km": "--altitude-km",
    "camera.focal_length_mm": "--focal-mm",
    "camera.pixel_pitch_um": "--pixel-um",
    "camera.image_size_px": "--image-px",
    "orbit.base_km": "--base-km",
    "orbit.time_between_frames_s": "--time-s",
    "attitude.law": "--attitude",
    "trajectory.method": "--method",
    "trajectory.d_sigma_m": "--d-sigma-m",
    "trajectory.s1_sigma_m": "--s-sigma-m",
    "trajectory.s2_sigma_m": "--s-sigma-m",
    "trajectory.timing_sigma_s": "--timing-sigma-s",
    "errors.focal_sigma_um": "--focal-sigma-um",
    "errors.principal_point_sigma_um": "--pp-sigma-um",
    "errors.image_sigma_px": "--image-sigma-px",
    "study.trials": "--trials",
    "study.seed": "--seed",
}


def _number(text: str | None, flag: str, *, integer: bool = False):
    """Parse a numeric flag given as text; one-line error naming the flag otherwise."""
    if text is None:
        return None
    try:
        value = int(text) if integer else float(text)
    except ValueError:
        kind = "an integer" if integer else "a number"
        fail(f"{flag} = {text!r}: expected {kind}")
    if not integer and not math.isfinite(value):
        fail(f"{flag} = {text!r}: expected a finite number")
    return value


def _fmt(v, unit: str = "") -> str:
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    return f"{v:.4g}{(' ' + unit) if unit else ''}"


def _print_tables(study: dict, plots: list[Path]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    g, plan, mc = study["geometry"], study["plan"], study["monte_carlo"]
    size = plan["image_size_px"]
    console.print(
        f"[bold]{plan['planet']}[/bold]: H = {g['altitude_m'] / 1e3:g} km, f = {plan['focal_length_m'] * 1e3:g} mm, "
        f"{size[0]} x {size[1]} px of {plan['pixel_pitch_m'] * 1e6:g} um (GSD {g['gsd_m']:.3g} m, footprint "
        f"{g['footprint_m'] / 1e3:.3g} km); B = {g['base_m'] / 1e3:.4g} km (B/H = {g['b_over_h']:.3g}, "
        f"{g['time_between_frames_s']:.3g} s, overlap {100 * g['overlap_fraction']:.0f} %); tilt "
        f"{math.degrees(g['true_tilt_rad']):.4g} deg; attitude {plan['attitude']}, method {plan['method']}"
    )
    t = Table(title="Precision of the point under the middle of the base (local: x along track, z up)")
    t.add_column("quantity")
    t.add_column("analytic", justify="right")
    t.add_column("Monte Carlo", justify="right")
    t.add_column("MC / analytic", justify="right")
    for key, name, unit in (("sigma_alpha_rad", "sigma alpha", "rad"), ("sigma_x_m", "sigma X", "m"),
                            ("sigma_y_m", "sigma Y", "m"), ("sigma_z_m", "sigma Z", "m")):
        ratio = None if mc is None else mc["ratio_to_analytic"][key]
        t.add_row(name, _fmt(study[key], unit), _fmt(None if mc is None else mc[key], unit),
                  "-" if ratio is None else f"{ratio:.3f}")
    console.print(t)
    s = Table(title="sigma Z by source (each alone)")
    s.add_column("source")
    s.add_column("sigma Z (m)", justify="right")
    s.add_column("sigma XY (m)", justify="right")
    for k, v in study["sigma_z_by_source_m"].items():
        s.add_row(k, f"{v:.4g}", f"{study['sigma_xy_by_source_m'][k]:.4g}")
    console.print(s)
    half = study["d_sigma_to_halve_sigma_z_m"]
    sysd = Table(title="Dominant source and systematic errors")
    sysd.add_column("item")
    sysd.add_column("value", justify="right")
    sysd.add_row("dominant source of sigma Z", study["dominant_source"])
    sysd.add_row("D sigma that halves sigma Z",
                 "not possible (other sources exceed half)" if half is None else f"{half:.3g} m")
    sysd.add_row("normal-case formula (H/B)(H/f)sqrt(2) sigma_x", f"{study['normal_case_sigma_z_m']:.4g} m")
    sysd.add_row("paper model error, middle point", f"{study['paper_model_error_m']:.4g} m")
    sysd.add_row("paper model error, worst of the overlap", f"{study['paper_model_error_max_m']:.4g} m")
    for m, b in study["tilt_method_bias_rad"].items():
        sysd.add_row(f"tilt bias of {m}", f"{b:.3g} rad")
    sysd.add_row(f"point error from the {plan['method']} bias", f"{study['tilt_method_point_error_m']:.3g} m")
    console.print(sysd)
    if mc is not None:
        console.print(f"Monte Carlo: {mc['trials']} trials, seed {mc['seed']}, {mc['elapsed_s']:.2f} s")
    for p in plots:
        console.print(f"wrote {p}")


def register(app: typer.Typer) -> None:
    @app.command()
    @user_errors
    def accuracy(
        plan_file: Path = typer.Option(None, "--plan", help="Plan TOML file (tables planet, orbit, camera, attitude, trajectory, errors, study: the manual's Error budget page); flags override it."),
        planet: str = typer.Option(None, "--planet", metavar="BODY", help="Body: moon, mars, earth (default moon)."),
        altitude_km: str = typer.Option(None, "--altitude-km", metavar="NUMBER", help="Orbit altitude H (km; default 100)."),
        focal_mm: str = typer.Option(None, "--focal-mm", metavar="NUMBER", help="Focal length (mm; default 100)."),
        pixel_um: str = typer.Option(None, "--pixel-um", metavar="NUMBER", help="Pixel pitch (um; default 7)."),
        image_px: str = typer.Option(None, "--image-px", metavar="INTEGER", help="Image size, square (px; default 4096)."),
        base_km: str = typer.Option(None, "--base-km", metavar="NUMBER", help="Base B = chord S1-S2 (km; default 10)."),
        time_s: str = typer.Option(None, "--time-s", metavar="NUMBER", help="Time between the frames (s), instead of --base-km."),
        attitude: str = typer.Option(None, "--attitude", metavar="LAW", help="Attitude law: velocity (default), nadir, inertial."),
        method: str = typer.Option(None, "--method", metavar="METHOD", help="Tilt curve: parabola (default), circle, kepler."),
        d_sigma_m: str = typer.Option(None, "--d-sigma-m", metavar="NUMBER", help="Position sigma of D per axis (m; default 0.01)."),
        s_sigma_m: str = typer.Option(None, "--s-sigma-m", metavar="NUMBER", help="Position sigma of S1 and S2 per axis (m; default 0.01)."),
        timing_sigma_s: str = typer.Option(None, "--timing-sigma-s", metavar="NUMBER", help="Time-tag sigma per frame (s; default 1e-5)."),
        focal_sigma_um: str = typer.Option(None, "--focal-sigma-um", metavar="NUMBER", help="Focal-length sigma (um; default 2)."),
        pp_sigma_um: str = typer.Option(None, "--pp-sigma-um", metavar="NUMBER", help="Principal-point sigma per axis (um; default 1)."),
        image_sigma_px: str = typer.Option(None, "--image-sigma-px", metavar="NUMBER", help="Image-measurement sigma (px; default 0.3)."),
        trials: str = typer.Option(None, "--trials", metavar="INTEGER", help="Monte Carlo trials (default 100000; 0 = analytic only)."),
        seed: str = typer.Option(None, "--seed", metavar="INTEGER", help="Seed of the Monte Carlo (default 0)."),
        plots: Path = typer.Option(None, "--plots", help="Directory for the PNG plots (locked; other files there refused without --overwrite)."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Accept a --plots folder holding other files (they are left alone)."),
        json_: bool = typer.Option(False, "--json", help="Print JSON."),
    ) -> None:
        """Error budget of a one-camera stereo plan: sigma of the tilt and of the point under the
        middle of the base, analytic (first order) and by Monte Carlo; sources, systematic
        errors, plots.
        """
        from monostereo.budget.study import plan_study, plot_data
        from monostereo.io.plan_file import PlanFile, load_plan_file, plan_from_file

        plan_cfg = load_plan_file(plan_file) if plan_file is not None else PlanFile()
        n_trials = _number(trials, "--trials", integer=True)
        if n_trials is not None and n_trials != 0 and n_trials < 100:
            fail(f"--trials = {n_trials}: give 0 (analytic only) or at least 100 trials")
        if n_trials is not None and n_trials > 10_000_000:
            fail(f"--trials = {n_trials}: at most 10000000 trials")
        n_seed = _number(seed, "--seed", integer=True)
        if n_seed is not None and n_seed < 0:
            fail(f"--seed = {n_seed}: give a seed >= 0")
        s_sigma = _number(s_sigma_m, "--s-sigma-m")
        image_size = _number(image_px, "--image-px", integer=True)
        changes = {
            "planet.name": planet,
            "orbit.altitude_km": _number(altitude_km, "--altitude-km"),
            "camera.focal_length_mm": _number(focal_mm, "--focal-mm"),
            "camera.pixel_pitch_um": _number(pixel_um, "--pixel-um"),
            "camera.image_size_px": None if image_size is None else (image_size, image_size),
            "orbit.base_km": _number(base_km, "--base-km"),
            "orbit.time_between_frames_s": _number(time_s, "--time-s"),
            "attitude.law": attitude,
            "trajectory.method": method,
            "trajectory.d_sigma_m": _number(d_sigma_m, "--d-sigma-m"),
            "trajectory.s1_sigma_m": s_sigma,
            "trajectory.s2_sigma_m": s_sigma,
            "trajectory.timing_sigma_s": _number(timing_sigma_s, "--timing-sigma-s"),
            "errors.focal_sigma_um": _number(focal_sigma_um, "--focal-sigma-um"),
            "errors.principal_point_sigma_um": _number(pp_sigma_um, "--pp-sigma-um"),
            "errors.image_sigma_px": _number(image_sigma_px, "--image-sigma-px"),
            "study.trials": n_trials,
            "study.seed": n_seed,
        }
        if base_km is not None and time_s is not None:
            fail(f"--base-km = {base_km} and --time-s = {time_s}: give one of them")
        if image_size is not None and image_size < 16:
            fail(f"--image-px = {image_size}: give at least 16 pixels")
        plan = plan_from_file(plan_cfg.updated(changes, labels=_FLAGS))
        progress = None
        bar = None
        if plan.trials and not json_ and sys.stderr.isatty():
            from tqdm import tqdm

            bar = tqdm(total=plan.trials, desc="Monte Carlo", unit="trial", file=sys.stderr, leave=False)

            def update_bar(done, total):
                bar.update(done - bar.n)

            progress = update_bar

        import contextlib

        with contextlib.ExitStack() as stack:
            folder = None
            if plots is not None:  # checked and locked before the Monte Carlo runs
                from monostereo.io.atomic import OutputFolder

                folder = stack.enter_context(OutputFolder(plots, command="accuracy", option="--plots",
                                                          overwrite=overwrite))
            t0 = time.perf_counter()
            try:
                study = plan_study(plan, progress=progress)
            finally:
                if bar is not None:
                    bar.close()
            written: list[Path] = []
            if folder is not None:
                from monostereo.report.accuracy_plots import write_accuracy_plots

                w, h = plan.camera.image_size
                label = (f"{plan.body.name}, H = {plan.altitude / 1e3:g} km, f = {plan.camera.focal_length * 1e3:g} mm, "
                         f"{w} x {h} px x {plan.camera.pitch_m * 1e6:g} um")
                written = write_accuracy_plots(plot_data(plan), folder.run_dir, label=label)
                folder.commit()
                written = [folder.final_path(p) for p in written]
        study["plots"] = [str(p) for p in written]
        study["elapsed_s"] = time.perf_counter() - t0
        if json_:
            print_json(study)
        else:
            _print_tables(study, written)
