"""``monostereo intersect``: 3D points from a job (camera + frame poses) and observations."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import typer

from monostereo.cli.common import fail, print_json, user_errors
from monostereo.errors import DegenerateGeometryError, InputError
from monostereo.geometry.intersection import FLAG_NAMES, MODELS, Intersection, intersect
from monostereo.io.atomic import atomic_open
from monostereo.io.jobfile import camera_from_config, load_intersect_job, pose_from_config
from monostereo.io.observations import read_observations

#: Columns of OUT.csv, in order.
OUT_COLUMNS = ("point_id", "X_m", "Y_m", "Z_m", "sigma_X_m", "sigma_Y_m", "sigma_Z_m", "miss_m", "angle_deg", "flags")


def _num(v: float) -> str:
    return repr(float(v)) if math.isfinite(v) else "nan"


def write_points_csv(path: Path, point_ids, res: Intersection) -> None:
    """Write OUT.csv atomically. Sigma columns are empty without sigma; undefined values are ``nan``."""
    sig = res.sigma_xyz
    with atomic_open(path, "w") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(OUT_COLUMNS)
        for k, pid in enumerate(point_ids):
            x, y, z = res.xyz[k]
            s = ["", "", ""] if sig is None else [_num(v) for v in sig[k]]
            w.writerow(
                [pid, _num(x), _num(y), _num(z), *s, _num(res.miss_distance[k]), _num(math.degrees(res.angle[k])), int(res.flags[k])]
            )


def _is_points_csv(path: Path) -> bool:
    """An OUT.csv this command wrote: its header is :data:`OUT_COLUMNS`."""
    try:
        with open(path, encoding="utf-8") as f:
            return f.readline().rstrip("\r\n") == ",".join(OUT_COLUMNS)
    except (OSError, UnicodeDecodeError):
        return False


def check_inside_frame(xy: np.ndarray, point_ids, frame_names, camera, *, margin: float = 0.05) -> None:
    """Refuse a photo coordinate outside the camera's frame (+ ``margin`` of its size), when the
    job gives the frame size (pixel_pitch_um and image_size_px): a wrong unit or column."""
    if camera.pixel_pitch is None or camera.image_size is None:
        return
    half = 0.5 * np.asarray(camera.image_size, float) * np.asarray(camera.pixel_pitch, float) * (1 + 2 * margin)
    off = np.abs(xy) > half  # photo coordinates: origin at the image centre
    bad = np.argwhere(np.any(off, axis=-1) & np.all(np.isfinite(xy), axis=-1))
    if bad.size:
        k, i = bad[0]
        x, y = xy[k, i] * 1e3
        raise InputError(f"point {point_ids[i]!r} in frame {frame_names[k]!r}: photo coordinate ({x:.6g}, {y:.6g}) mm "
                         f"lies outside the {2 * half[0] * 1e3 / (1 + 2 * margin):.4g} x "
                         f"{2 * half[1] * 1e3 / (1 + 2 * margin):.4g} mm frame: check the units (mm, or col,row px)")


def check_stations(poses, frame_names, *, min_base_m: float = 1e-6) -> None:
    """Refuse two frames with the same projection centre: no base, no intersection."""
    for a in range(len(poses)):
        for b in range(a + 1, len(poses)):
            d = float(np.linalg.norm(np.asarray(poses[a].position) - np.asarray(poses[b].position)))
            if not d > min_base_m:
                raise DegenerateGeometryError(
                    f"frames {frame_names[a]!r} and {frame_names[b]!r} have the same position_m "
                    f"({', '.join(f'{v:g}' for v in poses[a].position)}): two stations a base apart are needed")


def register(app: typer.Typer) -> None:
    @app.command("intersect")
    @user_errors
    def intersect_(
        job: Path = typer.Argument(..., help="Job file (TOML): the camera table and the frames (name, position_m, opk_deg)."),
        observations: Path = typer.Option(..., "--observations", help="CSV point_id,frame,x_mm,y_mm (or col,row in pixels)."),
        out: Path = typer.Option(..., "--out", help="Output CSV of the points."),
        model: str = typer.Option("rigorous", "--model", help=f"Intersection model: {'|'.join(MODELS)}."),
        sigma_px: float = typer.Option(None, "--sigma-px", help="Image measurement sigma (pixels): adds sigma_X/Y/Z_m."),
        min_angle_deg: float = typer.Option(0.1, "--min-angle-deg", help="Flag points whose intersection angle is below this (deg)."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing OUT that intersect did not write."),
        json_: bool = typer.Option(False, "--json", help="Print a JSON summary."),
    ) -> None:
        """Intersect the rays of every observed point: X, Y, Z (m) in the frames' object frame.

        OUT.csv columns: point_id, X_m, Y_m, Z_m, sigma_X_m, sigma_Y_m, sigma_Z_m (empty
        without --sigma-px), miss_m, angle_deg, flags (1 behind, 2 near-parallel,
        4 not converged, 8 too few rays, 16 singular; nan coordinates only with 8 or 16).
        """
        if model not in MODELS:
            fail(f"--model {model!r}: choose one of {', '.join(MODELS)}")
        if not (math.isfinite(min_angle_deg) and min_angle_deg >= 0):
            fail(f"--min-angle-deg {min_angle_deg!r}: give an angle >= 0 in degrees")
        from monostereo.io.atomic import check_output_file

        check_output_file(out, overwrite=overwrite, ours=_is_points_csv)
        cfg = load_intersect_job(job)
        camera = camera_from_config(cfg.camera)
        poses = [pose_from_config(f) for f in cfg.frames]
        xy, point_ids, frame_names = read_observations(observations, camera, frames=cfg.frame_names)
        check_inside_frame(xy, point_ids, frame_names, camera)
        check_stations(poses, frame_names)
        sigma = None
        if sigma_px is not None:
            if not (math.isfinite(sigma_px) and sigma_px > 0):
                fail(f"--sigma-px {sigma_px!r}: give a positive number of pixels, e.g. 0.3")
            if camera.pixel_pitch is None:
                fail("--sigma-px needs camera.pixel_pitch_um in the job to convert pixels to metres")
            sigma = sigma_px * camera.pitch_m
        res = intersect(xy, poses, camera, model=model, sigma=sigma, min_angle_rad=math.radians(min_angle_deg))
        write_points_csv(out, point_ids, res)
        ok = np.isfinite(res.miss_distance)
        summary = {
            "points": len(point_ids),
            "frames": frame_names,
            "model": model,
            "flagged": int(np.count_nonzero(res.flags)),
            "flags": res.flag_counts(),
            "median_miss_m": float(np.median(res.miss_distance[ok])) if ok.any() else None,
            "median_angle_deg": float(np.degrees(np.median(res.angle[ok]))) if ok.any() else None,
            "median_sigma_xyz_m": None if res.sigma_xyz is None or not ok.any() else np.nanmedian(res.sigma_xyz[ok], axis=0),
            "out": str(out),
        }
        if json_:
            print_json(summary)
            return
        typer.echo(f"{summary['points']} points, {summary['flagged']} flagged, model {model} -> {out}")
        for name, count in summary["flags"].items():
            if count:
                typer.echo(f"  {name:<14} {count}")
        if ok.any():
            typer.echo(f"median miss {summary['median_miss_m']:.4g} m, median angle {summary['median_angle_deg']:.4g} deg")


__all__ = ["register", "write_points_csv", "OUT_COLUMNS", "FLAG_NAMES"]
