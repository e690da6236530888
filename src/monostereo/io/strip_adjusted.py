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

__all__ = ["write_adjusted_poses", "read_observation_sigmas", "write_adjust_tables", "write_tiepoints", "read_block_observations",
           "write_pair_differences", "POSE_COLUMNS"]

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


def write_adjusted_poses(out_dir, job, names, times, poses, position_covariance, attitude_covariance, *,
                         final_dir=None) -> dict:
    """Write the three files into ``out_dir``; returns their paths.

    Parameters
    ----------
    out_dir : path
    job : StripJob
        The job that was adjusted (camera, planet, strip options, frames' images are copied;
        image paths are made relative to ``final_dir``).
    names, times : list, (n,) array
    poses : list of Pose
    position_covariance, attitude_covariance : (n, 3, 3)
        m^2 (object axes), rad^2 (camera axes); NaN for frames that were dropped.
    final_dir : path, optional
        The folder the files will be read from (default ``out_dir``; an output folder's run
        folder is switched into its parent).
    """
    from monostereo.geometry.rotation import opk_from_rotation

    out = Path(out_dir)
    home = Path(final_dir) if final_dir is not None else out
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
            entry["image"] = _rel(job.resolve(fr.image).resolve(), home.resolve())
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


def read_observation_sigmas(path, point_ids, frame_names, pixel_pitch: float | None):
    """The optional per-observation sigma of an observations CSV: column ``sigma_px`` (pixels,
    needs ``pixel_pitch``) or ``sigma_mm``; returns an (n_frames, N) array in metres (NaN where
    the file gives none), or None when the file has neither column.

    Raises ConfigError naming the line of a sigma that is not a positive number.
    """
    import csv

    from monostereo.errors import ConfigError

    p = Path(path)
    with open(p, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        header = [h.strip() for h in (reader.fieldnames or [])]
        col = "sigma_px" if "sigma_px" in header else "sigma_mm" if "sigma_mm" in header else None
        if col is None:
            return None
        if col == "sigma_px" and pixel_pitch is None:
            raise ConfigError(f"{p}: sigma_px needs the camera's pixel_pitch_um in the job (or give sigma_mm)")
        scale = pixel_pitch if col == "sigma_px" else 1e-3
        pi = {k: i for i, k in enumerate(point_ids)}
        fi = {k: i for i, k in enumerate(frame_names)}
        out = np.full((len(frame_names), len(point_ids)), np.nan)
        for line, row in enumerate(reader, start=2):
            row = {(k or "").strip(): (v or "").strip() for k, v in row.items()}
            if not row.get("point_id"):
                continue
            v = row.get(col, "")
            if v == "":
                continue
            try:
                val = float(v)
            except ValueError:
                raise ConfigError(f"{p}: line {line}: {col} = {v!r} is not a number") from None
            if not (math.isfinite(val) and val > 0):
                raise ConfigError(f"{p}: line {line}: {col} = {v!r} must be a positive number")
            out[fi[row["frame"]], pi[row["point_id"]]] = val * scale
    return out


def write_adjust_tables(out_dir, *, names, point_ids, obs, adj_points, point_cov, point_ok, residuals, z_before,
                        z_after, kept, outlier, frame_stats, pixel_pitch) -> dict:
    """``points.csv`` (point_id, X/Y/Z_m, their sigmas, observations), ``residuals.csv`` (one row
    per observation: point_id, frame, residual x/y in pixels (or mm), normalised before/after,
    kept, outlier), ``frames.csv`` (per frame: observations, kept, rms before/after, pose sigmas)
    and ``outliers.csv`` (the observations the per-observation test rejected). Written atomically.
    """
    out = Path(out_dir)
    unit, scale = ("px", 1.0 / pixel_pitch) if pixel_pitch else ("mm", 1e3)
    sig = np.sqrt(np.abs(np.diagonal(point_cov, axis1=1, axis2=2)))
    nobs = np.bincount(obs.point[kept], minlength=len(point_ids))
    lines = ["point_id,X_m,Y_m,Z_m,sigma_X_m,sigma_Y_m,sigma_Z_m,observations"]
    for k, pid in enumerate(point_ids):
        if not point_ok[k]:
            continue
        lines.append(",".join([str(pid), *(repr(float(v)) for v in (*adj_points[k], *sig[k])), str(int(nobs[k]))]))
    paths = {"points": out / "points.csv", "residuals": out / "residuals.csv", "frames": out / "frames.csv",
             "outliers": out / "outliers.csv"}
    atomic_write_text(paths["points"], "\n".join(lines) + "\n")
    head = f"point_id,frame,vx_{unit},vy_{unit},normalised_before,normalised_after,kept,outlier"
    rows, outl = [head], [head]
    for m in range(len(obs)):
        r = ",".join([str(point_ids[obs.point[m]]), names[obs.frame[m]], f"{residuals[m, 0] * scale:.6g}",
                      f"{residuals[m, 1] * scale:.6g}", f"{z_before[m]:.6g}", f"{z_after[m]:.6g}", str(int(kept[m])),
                      str(int(outlier[m]))])
        rows.append(r)
        if outlier[m]:
            outl.append(r)
    atomic_write_text(paths["residuals"], "\n".join(rows) + "\n")
    atomic_write_text(paths["outliers"], "\n".join(outl) + "\n")
    fl = ["frame,observations,kept,rms_before,rms_after,sigma_x_m,sigma_y_m,sigma_z_m,sigma_rx_deg,sigma_ry_deg,"
          "sigma_rz_deg,dropped"]
    for st in frame_stats:
        fl.append(",".join([st["name"], str(st["observations"]), str(st["kept"]), f"{st['rms_before']:.6g}",
                            f"{st['rms_after']:.6g}", *(f"{v:.6g}" for v in st["position_sigma_m"]),
                            *(f"{v:.6g}" for v in st["attitude_sigma_deg"]), str(int(st["dropped"]))]))
    atomic_write_text(paths["frames"], "\n".join(fl) + "\n")
    return paths


def write_tiepoints(path, names, observations, pixel_pitch: float) -> Path:
    """``tiepoints.csv``: the tracks the adjustment used (``point_id,frame,x_mm,y_mm,sigma_px``):
    what ``monostereo adjust`` reads. ``observations``: rows track, frame index, x (m), y (m),
    sigma (m), ... (the strip's stage 4 record); ``pixel_pitch`` (m)."""
    path = Path(path)
    with open(path, "w", encoding="utf-8") as f:
        f.write("point_id,frame,x_mm,y_mm,sigma_px\n")
        for row in observations:
            f.write(f"{int(row[0])},{names[int(row[1])]},{float(row[2]) * 1e3!r},{float(row[3]) * 1e3!r},"
                    f"{float(row[4]) / pixel_pitch!r}\n")
    return path


def write_pair_differences(path, names, differences, raw_differences) -> Path:
    """``pair_differences.csv``: every couple of pairs' DEMs over their common cells, after the
    co-registration (mean, its standard error, median, NMAD, RMSE, m; neighbours 1/0) and before
    (raw mean, raw NMAD). ``names``: the frames' names (the pairs hold frame indices)."""
    path = Path(path)
    with open(path, "w", encoding="utf-8") as f:
        f.write("pair_a,pair_b,cells,mean_m,mean_se_m,median_m,nmad_m,rmse_m,neighbours,raw_mean_m,raw_nmad_m\n")
        for d, d0 in zip(differences, raw_differences):
            f.write(f"{names[d['pair_a'][0]]}-{names[d['pair_a'][1]]},{names[d['pair_b'][0]]}-"
                    f"{names[d['pair_b'][1]]},{d['cells']},{d['mean_m']:.4f},{d['mean_se_m']:.4f},{d['median_m']:.4f},"
                    f"{d['nmad_m']:.4f},{d['rmse_m']:.4f},{int(d['neighbours'])},{d0['mean_m']:.4f},{d0['nmad_m']:.4f}\n")
    return path


def read_block_observations(path, camera, names, tie_sigma_px: float):
    """The tie observations of ``monostereo adjust`` as
    :class:`~monostereo.refine.block.BlockObservations` (frames indexed as ``names``) and the
    point ids: photo coordinates (m) and sigmas (``sigma_px`` / ``sigma_mm`` columns, else
    ``tie_sigma_px`` pixels).

    Raises
    ------
    ConfigError
        No sigma column and a camera without pixel pitch.
    DataError
        A frame without any observation (named).
    """
    from monostereo.errors import ConfigError, DataError
    from monostereo.io.observations import read_observations
    from monostereo.refine.block import BlockObservations

    xy, point_ids, frame_names = read_observations(path, camera, frames=names)
    pitch = camera.pitch_m if camera.pixel_pitch is not None else None
    default_sigma = tie_sigma_px * pitch if pitch else None
    sig = read_observation_sigmas(path, point_ids, frame_names, pitch)
    seen = np.all(np.isfinite(xy), axis=-1)
    if sig is None:
        sig = np.full(seen.shape, np.nan)
    if np.any(seen & ~np.isfinite(sig)):
        if default_sigma is None:
            raise ConfigError(f"{path}: no sigma_mm column and the camera has no pixel pitch: give sigma_mm")
        sig = np.where(np.isfinite(sig), sig, default_sigma)
    f_idx, p_idx = np.nonzero(seen)
    lonely = [names[k] for k in range(len(names)) if not seen[k].any()]
    if lonely:
        raise DataError(f"frame {lonely[0]!r} has no observation in {str(path)!r}: give its tie points, or "
                        "remove the frame from the job")
    return BlockObservations(f_idx, p_idx, xy[f_idx, p_idx], sig[f_idx, p_idx]), point_ids
