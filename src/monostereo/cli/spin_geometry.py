"""``monostereo spin-geometry``: the stereo base of a spinning body seen by one fixed camera."""

from __future__ import annotations

import math

import numpy as np
import typer

from monostereo.cli.common import fail, parse_vector, print_json, user_errors
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotating_body import spin_geometry as _spin_geometry


def register(app: typer.Typer) -> None:
    @app.command("spin-geometry")
    @user_errors
    def spin_geometry(
        axis_point: str = typer.Option(..., "--axis-point", help="A point O on the rotation axis X,Y,Z (m)."),
        axis_dir: str = typer.Option(..., "--axis-dir", help="Direction of the rotation axis X,Y,Z."),
        camera: str = typer.Option(..., "--camera", help="Projection centre of the fixed camera X,Y,Z (m)."),
        angle_deg: float = typer.Option(..., "--angle-deg", help="Body rotation between the frames (deg)."),
        camera_opk_deg: str = typer.Option(
            "0,0,0", "--camera-opk-deg", help="Attitude of the fixed camera omega,phi,kappa (deg)."
        ),
        json_: bool = typer.Option(False, "--json", help="Print JSON."),
    ) -> None:
        """L, the exact base 2 L sin(a/2), the paper's 2 L tan(a/2), and the second pose.

        The body turns right-handed about +axis-dir by the angle; the second pose is the
        equivalent camera in the body frame (= the lab frame at the first frame):
        S2 - O = R_axis(-a) (S1 - O), R2 = R_axis(-a) R1.
        """
        if not (math.isfinite(angle_deg) and 0 < abs(angle_deg) < 360):
            fail(f"--angle-deg {angle_deg!r}: give the body's turn between the frames in degrees, 0 < |a| < 360")
        o = parse_vector(axis_point, name="--axis-point")
        k = parse_vector(axis_dir, name="--axis-dir")
        s = parse_vector(camera, name="--camera")
        opk = np.radians(parse_vector(camera_opk_deg, name="--camera-opk-deg"))
        g = _spin_geometry(Pose.from_opk(s, *opk), math.radians(angle_deg), o, k)
        opk2_deg = np.degrees(g.opk2)
        opk2_deg = np.where(np.abs(opk2_deg) < 1e-9, 0.0, opk2_deg)  # rounding noise of atan2
        payload = {
            "angle_deg": angle_deg,
            "L_m": g.L,
            "chord_base_m": g.chord_base,
            "paper_base_m": g.paper_base,
            "base_difference_m": g.base_difference,
            "base_ratio": g.base_ratio,
            "pose1": {"position_m": g.pose1.position, "opk_deg": np.where(np.abs(np.degrees(g.pose1.opk)) < 1e-9, 0.0, np.degrees(g.pose1.opk))},
            "pose2": {"position_m": g.pose2.position, "opk_deg": opk2_deg},
        }
        if json_:
            print_json(payload)
            return
        typer.echo(f"L (camera to axis)        {g.L:.9g} m")
        typer.echo(f"chord base 2 L sin(a/2)   {g.chord_base:.9g} m")
        typer.echo(f"paper base 2 L tan(a/2)   {g.paper_base:.9g} m")
        typer.echo(f"difference (paper-chord)  {g.base_difference:.6g} m")
        typer.echo(f"ratio = sec(a/2)          {g.base_ratio:.12g}")
        typer.echo("second pose (body frame):")
        typer.echo("  position  (" + ", ".join(f"{v:.9g}" for v in g.pose2.position) + ") m")
        typer.echo("  opk       (" + ", ".join(f"{v:.9g}" for v in opk2_deg) + ") deg")
