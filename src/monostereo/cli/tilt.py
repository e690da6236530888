"""``monostereo tilt``: the tilt alpha between two stations from S1, D, S2 (the ballistic method)."""

from __future__ import annotations

import math

import numpy as np
import typer

from monostereo.cli.common import fail, parse_vector, print_json, user_errors
from monostereo.geometry.trajectory import Tilt


def _payload(tilt: Tilt, table: dict, choice) -> dict:
    return {
        "method": tilt.method,
        "reason": choice.reason,
        "warnings": list(choice.warnings),
        "alpha_sigma_rad": choice.sigma,
        "d_residual_m": tilt.d_residual,
        "alpha_rad": tilt.alpha,
        "alpha_deg": math.degrees(tilt.alpha),
        "tangent_s1": tilt.tangent_s1,
        "tangent_s2": tilt.tangent_s2,
        "frame": tilt.frame,
        "origin": tilt.origin,
        "s2_conventional": tilt.s2_conventional,
        "d_conventional": tilt.d_conventional,
        "chord_m": tilt.chord,
        "radius_of_curvature_m": tilt.radius_of_curvature,
        "velocity_s1": tilt.velocity_s1,
        "velocity_d": tilt.velocity_d,
        "velocity_s2": tilt.velocity_s2,
        "velocity_source": tilt.velocity_source,
        "methods": table,
    }


def _fmt(v) -> str:
    return "(" + ", ".join(f"{x + 0.0:.10g}" for x in np.asarray(v, dtype=float)) + ")"


def register(app: typer.Typer) -> None:
    @app.command()
    @user_errors
    def tilt(
        s1: str = typer.Option(..., "--s1", help="First station X,Y,Z (m)."),
        d: str = typer.Option(..., "--d", help="Auxiliary point D between the stations X,Y,Z (m)."),
        s2: str = typer.Option(..., "--s2", help="Second station X,Y,Z (m)."),
        times: str = typer.Option(None, "--times", help="Times T1,TD,T2 (s) of S1, D, S2: adds velocities."),
        method: str = typer.Option("auto", "--method",
                                   help="Curve: auto (the most precise reading by its sigma) | parabola | circle | kepler."),
        mu: float = typer.Option(None, "--mu", help="GM of the planet (m^3/s^2), for kepler (Moon 4.9028e12)."),
        body: str = typer.Option(None, "--body", help="The planet (moon, mars, earth...): its GM, its radius (checks the "
                                 "positions are planet-centred metres) and, with --times, its rotation (body-fixed positions)."),
        d_sigma_m: float = typer.Option(0.0, "--d-sigma-m", help="Sigma of D per axis (m)."),
        s_sigma_m: float = typer.Option(0.0, "--s-sigma-m", help="Sigma of S1 and S2 per axis (m)."),
        vertical: str = typer.Option(None, "--vertical", help="The vertical (up) at S1 X,Y,Z."),
        frame_rotation: str = typer.Option(
            None, "--frame-rotation",
            help="Angular velocity WX,WY,WZ (rad/s) of a rotating input frame, e.g. 0,0,2.6617e-6 for "
            "Moon-fixed positions; kepler with --times fits the conic in inertial space.",
        ),
        json_: bool = typer.Option(False, "--json", help="Print JSON."),
    ) -> None:
        """Tilt alpha between S1 and S2 from three trajectory points, and the conventional frame.

        Positive alpha turns +X towards -Z about +Y (a path curving down to the planet).
        All three curve readings are shown when possible (kepler needs --mu or --body and
        planet-centred positions), each with its sigma (propagated from --d-sigma-m /
        --s-sigma-m, plus its model error). --method auto (default) takes the most precise;
        implausible inputs (a vertical along the motion, km typed as m, D off its arc) are
        refused with one line naming the value, disagreeing readings warned on stderr.
        """
        from monostereo.budget.readings import choose_tilt

        p1 = parse_vector(s1, name="--s1")
        pd = parse_vector(d, name="--d")
        p2 = parse_vector(s2, name="--s2")
        t = None if times is None else parse_vector(times, name="--times")
        vert = None if vertical is None else parse_vector(vertical, name="--vertical")
        omega = None if frame_rotation is None else parse_vector(frame_rotation, name="--frame-rotation")
        extra = {}
        if body is not None:
            from monostereo.planet import angular_velocity_fixed, get_body

            b = get_body(body)
            mu = float(b.gm_m3_s2) if mu is None else mu
            extra = {"body_radius": float(b.mean_radius_m), "body_name": b.name}
            if omega is None and t is not None:
                omega = angular_velocity_fixed(body)
        if omega is not None and (mu is None or t is None):
            fail("--frame-rotation is used by kepler with --times: give --mu and --times too, or leave it out")
        choice = choose_tilt(p1, pd, p2, method=method, sigma_d=d_sigma_m, sigma_s1=s_sigma_m, sigma_s2=s_sigma_m,
                             times=t, mu=mu, vertical=vert, frame_rotation=omega, **extra)
        for w in choice.warnings:
            typer.echo(f"warning: {w}", err=True)
        result = choice.reading.tilt
        table = {}
        for name, r in choice.readings.items():
            table[name] = {"alpha_rad": r.alpha, "alpha_deg": math.degrees(r.alpha), "sigma_rad": r.sigma,
                           "sigma_model_rad": r.sigma_model}
        for name, e in choice.errors.items():
            if name != "kepler" or mu is not None:  # kepler is not tried without GM
                table[name] = {"error": e}
        if json_:
            print_json(_payload(result, table, choice))
            return
        typer.echo(f"method          {result.method}  ({choice.reason})")
        typer.echo(f"alpha           {result.alpha:.12g} rad = {math.degrees(result.alpha):.10g} deg  "
                   f"(sigma {choice.sigma:.3g} rad)")
        typer.echo(f"chord S1-S2     {result.chord:.6f} m")
        typer.echo(f"tangent at S1   {_fmt(result.tangent_s1)}")
        typer.echo(f"tangent at S2   {_fmt(result.tangent_s2)}")
        for axis, row in zip("XYZ", result.frame):
            typer.echo(f"conventional {axis}  {_fmt(row)}")
        typer.echo(f"S2 conventional {_fmt(result.s2_conventional)} m")
        if result.velocity_d is not None:
            typer.echo(f"velocity at S1  {_fmt(result.velocity_s1)} m/s")
            typer.echo(f"velocity at D   {_fmt(result.velocity_d)} m/s  ({result.velocity_source})")
            typer.echo(f"velocity at S2  {_fmt(result.velocity_s2)} m/s")
        typer.echo("")
        typer.echo(f"{'method':10s} {'alpha (rad)':>20s} {'alpha (deg)':>16s} {'sigma (rad)':>12s}")
        for name, row in table.items():
            if "error" in row:
                typer.echo(f"{name:10s} {'-':>20s} {'-':>16s}  ({row['error'].split(':')[0]})")
            else:
                typer.echo(f"{name:10s} {row['alpha_rad']:20.12g} {row['alpha_deg']:16.10g} {row['sigma_rad']:12.3g}")
