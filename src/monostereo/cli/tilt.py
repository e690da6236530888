"""``monostereo tilt``: the tilt alpha between two stations from S1, D, S2 (the ballistic method)."""

from __future__ import annotations

import math

import numpy as np
import typer

from monostereo.cli.common import fail, parse_vector, print_json, user_errors
from monostereo.geometry.trajectory import METHODS, Tilt, tilt_all_methods, tilt_from_three_points


def _payload(tilt: Tilt, table: dict) -> dict:
    return {
        "method": tilt.method,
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
        method: str = typer.Option("parabola", "--method", help=f"Curve: {'|'.join(METHODS)}."),
        mu: float = typer.Option(None, "--mu", help="GM of the planet (m^3/s^2), for kepler (Moon 4.9028e12)."),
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
        All three curve readings are shown when possible (kepler needs --mu and
        planet-centred positions).
        """
        p1 = parse_vector(s1, name="--s1")
        pd = parse_vector(d, name="--d")
        p2 = parse_vector(s2, name="--s2")
        t = None if times is None else parse_vector(times, name="--times")
        vert = None if vertical is None else parse_vector(vertical, name="--vertical")
        omega = None if frame_rotation is None else parse_vector(frame_rotation, name="--frame-rotation")
        if omega is not None and (mu is None or t is None):
            fail("--frame-rotation is used by kepler with --times: give --mu and --times too, or leave it out")
        extra = {"frame_rotation": omega} if omega is not None and method == "kepler" else {}
        result = tilt_from_three_points(p1, pd, p2, method, times=t, mu=mu, vertical=vert, **extra)
        table = {}
        for name, other in tilt_all_methods(p1, pd, p2, times=t, mu=mu, vertical=vert, frame_rotation=omega).items():
            if isinstance(other, Tilt):
                table[name] = {"alpha_rad": other.alpha, "alpha_deg": math.degrees(other.alpha)}
            else:
                table[name] = {"error": other}
        if json_:
            print_json(_payload(result, table))
            return
        typer.echo(f"method          {result.method}")
        typer.echo(f"alpha           {result.alpha:.12g} rad = {math.degrees(result.alpha):.10g} deg")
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
        typer.echo(f"{'method':10s} {'alpha (rad)':>20s} {'alpha (deg)':>16s}")
        for name, row in table.items():
            if "error" in row:
                typer.echo(f"{name:10s} {'-':>20s} {'-':>16s}  ({row['error'].split(':')[0]})")
            else:
                typer.echo(f"{name:10s} {row['alpha_rad']:20.12g} {row['alpha_deg']:16.10g}")
