"""Adjusted poses of a strip as files: ``poses.csv``, ``adjusted_job.toml`` and ``adjusted_intersect.toml``.

* ``poses.csv``: ``frame,time_s,x_m,y_m,z_m,omega_deg,phi_deg,kappa_deg`` and the sigmas
  ``sigma_x_m,sigma_y_m,sigma_z_m`` (object axes) and ``sigma_rx_deg,sigma_ry_deg,sigma_rz_deg``
  (about the camera axes);
* ``adjusted_job.toml``: the strip job with every frame's adjusted pose and sigmas as its
  a-priori pose (``monostereo reconstruct`` and ``adjust`` accept it);
* ``adjusted_intersect.toml``: ``[camera]`` and the frames' ``position_m`` / ``opk_deg`` (what
  ``monostereo intersect`` reads).

Convention: body-fixed object frame; opk = omega, phi, kappa of R_object_from_camera = Rx Ry Rz
(active, deg); files written atomically.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from monostereo.io.atomic import atomic_write_text

__all__ = ["write_adjusted_poses", "POSE_COLUMNS"]

POSE_COLUMNS = ("frame", "time_s", "x_m", "y_m", "z_m", "omega_deg", "phi_deg", "kappa_deg", "sigma_x_m", "sigma_y_m",
                "sigma_z_m", "sigma_rx_deg", "sigma_ry_deg", "sigma_rz_deg")


def _toml(data: dict) -> str:
    import tomli_w

    return tomli_w.dumps(data)


def _rel(path: Path, to: Path) -> str:
    import os

    try:
        return os.path.relpath(path, to)
    except ValueError:  # another drive
        return str(path)


def write_adjusted_poses(out_dir, job, names, times, poses, position_covariance, attitude_covariance) -> dict:
    """Write the three files into ``out_dir``; returns their paths.

    Parameters
    ----------
    out_dir : path
    job : StripJob
        The job that was adjusted (camera, planet, strip options, frames' images are copied;
        image paths are made relative to ``out_dir``).
    names, times : list, (n,) array
    poses : list of Pose
    position_covariance, attitude_covariance : (n, 3, 3)
        m^2 (object axes), rad^2 (camera axes); NaN for frames that were dropped.
    """
    from monostereo.geometry.rotation import opk_from_rotation

    out = Path(out_dir)
    ps = np.sqrt(np.abs(np.diagonal(position_covariance, axis1=1, axis2=2)))
    asg = np.degrees(np.sqrt(np.abs(np.diagonal(attitude_covariance, axis1=1, axis2=2))))
    lines = [",".join(POSE_COLUMNS)]
    frames_job, frames_int = [], []
    for k, (nm, p) in enumerate(zip(names, poses)):
        opk = np.degrees(opk_from_rotation(p.rotation))
        t = times[k]
        vals = [repr(float(v)) for v in (*p.position, *opk, *ps[k], *asg[k])]
        lines.append(",".join([nm, "" if not math.isfinite(t) else repr(float(t)), *vals]))
        fr = job.frames[k]
        pos = [float(v) for v in p.position]
        ang = [float(v) for v in opk]
        entry = {"name": nm}
        if fr.image is not None:
            entry["image"] = _rel(job.resolve(fr.image).resolve(), out.resolve())
        if math.isfinite(t):
            entry["time_s"] = float(t)
        ent_i = dict(entry, position_m=pos, opk_deg=ang)
        frames_int.append(ent_i)
        if np.all(np.isfinite(ps[k])) and np.all(np.isfinite(asg[k])) and asg[k].max() > 0:
            frames_job.append(dict(ent_i, position_sigma_m=[float(max(v, 1e-6)) for v in ps[k]],
                                   attitude_sigma_deg=float(max(float(asg[k].max()), 1e-9))))
        else:
            frames_job.append(dict(ent_i))
    camera = job.camera.model_dump(exclude_none=True, mode="json")
    planet = job.planet.model_dump(exclude_none=True, mode="json")
    strip = job.strip.model_dump(exclude_none=True, mode="json")
    strip["drift_degree"] = 0  # the adjusted attitudes have the drift in them
    jd = {"camera": camera, "planet": planet, "strip": strip}
    if job.options.model_fields_set:
        jd["options"] = job.options.model_dump(include=job.options.model_fields_set, exclude_none=True, mode="json")
    jd["frames"] = frames_job
    paths = {"poses": out / "poses.csv", "job": out / "adjusted_job.toml", "intersect": out / "adjusted_intersect.toml"}
    atomic_write_text(paths["poses"], "\n".join(lines) + "\n")
    atomic_write_text(paths["job"], "# the strip's adjusted poses (monostereo adjust / reconstruct)\n" + _toml(jd))
    atomic_write_text(paths["intersect"], "# the strip's adjusted poses (monostereo intersect)\n"
                      + _toml({"camera": camera, "frames": frames_int}))
    return paths
