"""The strip job (TOML): N frames of one camera along the orbit, for ``monostereo reconstruct`` and ``adjust``.

It reuses the two-frame job's tables (:mod:`monostereo.io.reconstruct_job`): ``[camera]``,
``[planet]``, ``[attitude]`` (any law but the paper's one-angle ``follow``), ``[options]`` and
``[truth]``; the trajectory is an ephemeris (``[trajectory] ephemeris = "orbit.csv"`` with
``position_sigma_m``, read by :class:`monostereo.orbit.Ephemeris` at every frame's ``time_s``),
or each frame carries its a-priori pose (``position_m``, ``opk_deg``, with
``position_sigma_m`` and ``attitude_sigma_deg``; what ``monostereo adjust`` writes)::

    [camera]
    focal_length_mm = 14.0
    pixel_pitch_um = 40.0
    image_size_px = [256, 256]

    [planet]
    name = "moon"

    [trajectory]
    ephemeris = "orbit.csv"
    position_sigma_m = 1.0
    # inertial_points = "d.csv"  # t_s,x_m,y_m,z_m: the inertial unit's D between the frames
    # inertial_sigma_m = 0.01

    [attitude]
    law = "table"
    table = "attitude_archived.csv"
    sigma_deg = 0.05

    [strip]                      # the block adjustment and the pairs (all optional)
    drift_degree = 2             # smooth attitude model: rate + acceleration per angle
    drift_sigma_deg = 0.5

    [[frames]]                   # two or more, in time order, unique names
    name = "F01"
    image = "frame_01.png"
    time_s = -37.9

Real sensor data: every frame may be ``cube = "x.cub"`` (an ISIS3 cube with its SPICE tables)
or ``isd = "x_isd.json"`` (a CSM ISD, with its ``image``) instead: the camera (on the grid of the
frame's ``image``: the SML frames are the whole scan reduced), the exposure time (SPICE ET) and,
with ``[trajectory] from_frames = true`` (and its ``position_sigma_m``), the position, with
``[attitude] law = "source"`` (and its ``sigma_deg``, ``mount_opk_deg``), the attitude come from
it (:func:`resolve_strip_sources`): the SPICE-derived trajectory and pointing are the a-priori
poses of the block adjustment.

Frames from a folder: ``frames = "images/*.tif"`` (a glob, relative to the job file; each frame
named by its file's stem) with ``frame_times = "times.csv"`` (``name,time_s`` or
``image,time_s``), or without it the time from each file's label: a cube's exposure (``*.cub``:
the frames are then cubes) or a raster's ``TIME_S`` metadata tag (``gdal_edit -mo TIME_S=...``);
the frames are taken in time order (:func:`expand_frame_glob`).

A job whose ``[[frames]]`` count is not 2, or that has a ``[strip]`` table, is a strip job
(:func:`is_strip_job`); ``monostereo reconstruct`` routes it to
:func:`monostereo.pipeline.strip.reconstruct_strip`.

Convention: body-fixed object frame of ``planet``; ``opk_deg`` = omega, phi, kappa of
R_object_from_camera = Rx Ry Rz (active, deg); attitude tables of R_object_from_camera.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError, model_validator

from monostereo.errors import ConfigError
from monostereo.io.config_models import CameraConfig, FiniteFloat, JobAttitudeConfig, PlanetConfig, Sigma, Vec3
from monostereo.io.jobfile import config_error, load_toml
from monostereo.io.reconstruct_job import JobFileModel, OptionsConfig, TruthConfig
from monostereo.strict import StrictModel

__all__ = ["StripJob", "StripFrame", "StripTrajectory", "StripConfig", "is_strip_job", "load_strip_job",
           "parse_strip_job", "resolve_strip_sources", "expand_frame_glob", "write_simulated_strip_job"]


class StripFrame(StrictModel):
    """One frame: name, image, time (s), and optionally its a-priori pose with sigmas."""

    name: str = Field(min_length=1)
    image: str | None = Field(default=None, min_length=1)
    time_s: FiniteFloat | None = None
    position_m: Vec3 | None = None
    opk_deg: Vec3 | None = None
    position_sigma_m: Sigma | None = None
    attitude_sigma_deg: FiniteFloat | None = Field(default=None, gt=0)


class StripTrajectory(StrictModel):
    """The positions of the frames: an ephemeris CSV, read at every frame's ``time_s``."""

    ephemeris: str = Field(min_length=1)
    ephemeris_frame: Literal["body_fixed", "inertial"] = "body_fixed"
    epoch_s: FiniteFloat = 0.0
    position_sigma_m: Sigma = 1.0
    #: The inertial unit's points between the frames (the paper's D): a CSV ``t_s,x_m,y_m,z_m``
    #: (body-fixed, the frames' time scale), each a prior on the trajectory through the frames.
    inertial_points: str | None = Field(default=None, min_length=1)
    inertial_sigma_m: Sigma = 0.01


class StripConfig(StrictModel):
    """The block adjustment and the pairs of a strip (units in the key names)."""

    drift_degree: int = Field(default=0, ge=0, le=4)
    drift_sigma_deg: FiniteFloat = Field(default=0.5, gt=0)
    min_overlap: FiniteFloat = Field(default=0.15, gt=0, le=1)
    max_pair_span: int = Field(default=2, ge=1)
    frame_threshold: FiniteFloat = Field(default=5.0, gt=0)
    observation_threshold: FiniteFloat = Field(default=4.0, gt=0)
    min_frame_points: int = Field(default=12, ge=3)
    on_unrescued: Literal["raise", "drop"] = "raise"
    dense_pairs: Literal["consecutive", "all"] = "all"
    coregister: Literal["none", "offset", "plane"] = "plane"
    #: Each pair's DEM without its edge ring, islands and spikes before the fusion
    #: (:func:`monostereo.products.fusion.clean_pair_dem`).
    clean_pairs: bool = True


class StripJob(JobFileModel):
    """A whole strip job (see the module docstring)."""

    camera: CameraConfig
    frames: list[StripFrame]
    planet: PlanetConfig
    trajectory: StripTrajectory | None = None
    attitude: JobAttitudeConfig | None = None
    strip: StripConfig = StripConfig()
    options: OptionsConfig = OptionsConfig()
    truth: TruthConfig | None = None

    @model_validator(mode="after")
    def _checks(self):
        fr = self.frames
        if len(fr) < 2:
            raise ValueError(f"a strip needs at least 2 frames, the job has {len(fr)}: add [[frames]] tables "
                             "(name, image, time_s) for the overlapping frames")
        seen: dict = {}
        for k, f in enumerate(fr):
            if f.name in seen:
                raise ValueError(f"frame name {f.name!r} is used twice (frames {seen[f.name] + 1} and {k + 1}): "
                                 "give every frame a unique name")
            seen[f.name] = k
        own = [f.position_m is not None for f in fr]
        if self.trajectory is None and not all(own):
            missing = [f.name for f in fr if f.position_m is None]
            raise ValueError(f"frame(s) {missing} have no position_m and the job has no [trajectory]: give "
                             "[trajectory] ephemeris = \"orbit.csv\" or every frame's position_m")
        if self.attitude is None and not all(f.opk_deg is not None for f in fr):
            missing = [f.name for f in fr if f.opk_deg is None]
            raise ValueError(f"frame(s) {missing} have no opk_deg and the job has no [attitude]: give an [attitude] "
                             "law or every frame's opk_deg")
        if self.attitude is not None and self.attitude.law == "follow":
            raise ValueError("attitude.law = 'follow' (the paper's one-angle model) is a two-frame model: give a strip "
                             "the law it flies ('velocity', 'nadir', 'inertial' or 'table')")
        needs_time = self.trajectory is not None or self.strip.drift_degree > 0 or (
            self.attitude is not None and self.attitude.law in ("inertial", "table"))
        if needs_time:
            lacking = [f.name for f in fr if f.time_s is None]
            if lacking:
                raise ValueError(f"frame {lacking[0]!r} has no time_s: every frame of this strip needs its time "
                                 "(s, on the ephemeris' time scale)")
        times = [f.time_s for f in fr]
        if all(t is not None for t in times):
            for k in range(1, len(fr)):
                if not times[k] > times[k - 1]:
                    raise ValueError(
                        f"frame {fr[k].name!r} (time_s = {times[k]}) is not later than frame {fr[k - 1].name!r} "
                        f"(time_s = {times[k - 1]}): list the frames in time order (sort [[frames]] by time_s)"
                    )
        return self

    @property
    def image_paths(self) -> list[Path]:
        missing = [f.name for f in self.frames if f.image is None]
        if missing:
            raise ConfigError(f"frame {missing[0]!r} has no image: give image = \"...\" for every frame to reconstruct")
        return [self.resolve(f.image) for f in self.frames]


def is_strip_job(data: dict) -> bool:
    """True for a parsed job TOML that is a strip (more than 2 frames, frames given as a glob, or a [strip] table).

    A job with fewer than two frames (or no frames list) is not a strip: the two-frame job's
    validation names ``frames`` and the fix.
    """
    frames = data.get("frames")
    return "strip" in data or isinstance(frames, str) or (isinstance(frames, list) and len(frames) > 2)


def _label_time(path: Path) -> float | None:
    """A raster's ``TIME_S`` metadata tag (s), or None."""
    import warnings

    import rasterio
    from rasterio.errors import NotGeoreferencedWarning, RasterioIOError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            with rasterio.open(path) as ds:
                tags = {k.upper(): v for k, v in ds.tags().items()}
    except RasterioIOError as exc:
        raise ConfigError(f"frame file {str(path)!r} cannot be opened ({exc}): check the glob") from None
    if "TIME_S" not in tags:
        return None
    try:
        return float(tags["TIME_S"])
    except ValueError:
        raise ConfigError(f"frame file {str(path)!r}: its TIME_S tag {tags['TIME_S']!r} is not a number (s)") from None


def _times_csv(path: Path, source: str) -> dict:
    import csv

    if not path.is_file():
        raise ConfigError(f"{source}: frame_times = {str(path)!r} does not exist: give a CSV name,time_s (or image,time_s)")
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(ln for ln in f if ln.strip() and not ln.startswith("#")))
    if not rows or "time_s" not in rows[0] or not ({"name", "image"} & set(rows[0])):
        raise ConfigError(f"{source}: {str(path)!r}: the header must be name,time_s or image,time_s")
    key = "name" if "name" in rows[0] else "image"
    out = {}
    for k, r in enumerate(rows, start=2):
        try:
            t = float(r["time_s"])
        except (TypeError, ValueError):
            raise ConfigError(f"{source}: {str(path)!r} line {k}: time_s {r['time_s']!r} is not a number") from None
        nm = Path(r[key]).stem if key == "image" else r[key]
        if nm in out:
            raise ConfigError(f"{source}: {str(path)!r} line {k}: frame {nm!r} is listed twice: give one time per frame")
        out[nm] = t
    return out


def expand_frame_glob(data: dict, *, source: str = "job", base_dir: str | os.PathLike = ".") -> dict:
    """A job dict whose ``frames`` is a glob, with the frames listed (see the module docstring);
    any other job is returned unchanged.

    Raises
    ------
    ConfigError
        A glob that matches nothing, a file without a time (named, with the fix), a CSV without
        the file's frame.
    """
    frames = data.get("frames")
    if not isinstance(frames, str):
        if "frame_times" in data:
            raise ConfigError(f"{source}: frame_times goes with frames = \"folder/*.ext\" (a glob): remove it, or give "
                              "each [[frames]] its time_s")
        return data
    base = Path(base_dir)
    pattern = frames if Path(frames).is_absolute() else str(base / frames)
    import glob as _glob

    files = sorted(Path(p) for p in _glob.glob(pattern) if Path(p).is_file())
    if not files:
        raise ConfigError(f"{source}: frames = {frames!r} matches no file (relative to {str(base)!r}): check the pattern")
    times = _times_csv(base / data["frame_times"], source) if data.get("frame_times") else None
    out_frames = []
    for path in files:
        name = path.stem
        rel = os.path.relpath(path, base)
        cube = path.suffix.lower() == ".cub"
        fr: dict = {"name": name, ("cube" if cube else "image"): rel}
        if times is not None:
            if name not in times:
                raise ConfigError(f"{source}: frame {name!r} ({rel}) has no row in frame_times = {data['frame_times']!r}: "
                                  "add its time_s, or move the file out of the folder")
            fr["time_s"] = times[name]
        elif not cube:
            t = _label_time(path)
            if t is None:
                raise ConfigError(f"{source}: frame {name!r} ({rel}) has no time: give frame_times = \"times.csv\" "
                                  "(name,time_s), or a TIME_S tag in the file")
            fr["time_s"] = t
        out_frames.append(fr)
    if all("time_s" in f for f in out_frames):
        out_frames.sort(key=lambda f: f["time_s"])
    out = {k: v for k, v in data.items() if k not in ("frames", "frame_times")}
    out["frames"] = out_frames
    return out


def resolve_strip_sources(data: dict, *, source: str = "job", base_dir: str | os.PathLike = ".") -> dict:
    """A strip job dict whose frames have a ``cube`` / ``isd``, with the camera, the frames' times,
    positions and attitudes (and their sigmas) written out from the sources (see the module
    docstring); a job without sources is returned unchanged.

    Raises
    ------
    ConfigError
        Some frames with a source and some without, a frame time that contradicts its source,
        cameras that differ, [camera] given as well, keys that do not go with the sources.
    """
    from types import SimpleNamespace

    import numpy as np

    from monostereo.geometry.rotation import opk_from_rotation, rotation_from_opk
    from monostereo.io.sensor_job import _camera_config, _same_camera, read_frame_source

    frames = data.get("frames")
    if not isinstance(frames, list) or not any(isinstance(f, dict) and ("cube" in f or "isd" in f) for f in frames):
        return data
    lacking = [f.get("name") for f in frames if not isinstance(f, dict) or ("cube" not in f and "isd" not in f)]
    if lacking:
        raise ConfigError(f"{source}: frame(s) {lacking} have no cube or isd but others have: give every frame of the "
                          "strip its cube / isd, or none (and [camera], [trajectory], [attitude])")
    if "camera" in data:
        raise ConfigError(f"{source}: [camera] and the frames' cube/isd both give the camera: remove [camera]")
    base = Path(base_dir)
    shim = SimpleNamespace(resolve=lambda p: Path(p) if Path(p).is_absolute() else base / p)
    tr = dict(data.get("trajectory") or {})
    att = dict(data.get("attitude") or {})
    from_frames = bool(tr.pop("from_frames", False))
    if tr.get("ephemeris") is None and not from_frames and "trajectory" in data:
        raise ConfigError(f"{source}: [trajectory] of a strip of cubes: give from_frames = true (the positions of "
                          "the cubes) or an ephemeris")
    if from_frames and ("ephemeris" in tr or "inertial_points" in tr):
        raise ConfigError(f"{source}: trajectory.from_frames = true takes the positions from the frames: remove "
                          "trajectory.ephemeris / inertial_points")
    pos_sigma = tr.pop("position_sigma_m", 1.0)
    source_att = att.get("law") == "source"
    mount = rotation_from_opk(*np.radians(att.get("mount_opk_deg", (0.0, 0.0, 0.0))))
    out_frames, cam0 = [], None
    for k, f in enumerate(frames):
        fr = SimpleNamespace(name=f.get("name", f"#{k + 1}"), cube=f.get("cube"), isd=f.get("isd"), image=f.get("image"))
        src = read_frame_source(shim, fr, source=source)
        if cam0 is None:
            cam0 = src.camera
        elif not _same_camera(cam0, src.camera):
            raise ConfigError(f"{source}: frame {fr.name!r}: its camera differs from frame 1's (size "
                              f"{src.camera.image_size} vs {cam0.image_size}, principal point "
                              f"{np.round(np.asarray(src.camera.principal_point) * 1e3, 4)} vs "
                              f"{np.round(np.asarray(cam0.principal_point) * 1e3, 4)} mm): a strip takes one camera; "
                              "give the whole frames (image = the full scan, e.g. the SML PNGs) or crops of one window")
        g = {k2: v for k2, v in f.items() if k2 not in ("cube", "isd")}
        if g.get("image") is None:
            g["image"] = f.get("cube")
        if g.get("time_s") is not None and abs(float(g["time_s"]) - src.et) > 1e-3:
            raise ConfigError(f"{source}: frame {fr.name!r} time_s = {g['time_s']} but its source is exposed at ET "
                              f"{src.et!r} s: remove time_s (it comes from the source)")
        g["time_s"] = float(src.et)
        if from_frames:
            g.setdefault("position_m", [float(x) for x in src.pose.position])
            g.setdefault("position_sigma_m", pos_sigma)
        if source_att:
            g.setdefault("opk_deg", [float(x) for x in np.degrees(opk_from_rotation(src.pose.rotation @ mount))])
            sd = att.get("sigma_deg", 0.05)
            g.setdefault("attitude_sigma_deg", float(np.max(sd)) if isinstance(sd, (list, tuple)) else float(sd))
        out_frames.append(g)
    out = {k: v for k, v in data.items() if k not in ("frames", "trajectory", "attitude")}
    out["camera"] = _camera_config(cam0, source).model_dump(exclude_none=True)
    out["frames"] = out_frames
    if not from_frames and "trajectory" in data:
        out["trajectory"] = data["trajectory"]
    if not source_att and "attitude" in data:
        out["attitude"] = data["attitude"]
    return out


def parse_strip_job(data: dict, *, source: str = "job", base_dir: str | os.PathLike = ".") -> StripJob:
    """Validate a strip job given as a dict (a parsed TOML file). Raises ConfigError naming the key."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a job is a TOML table, got {type(data).__name__}")
    for k in ("base_dir", "digest"):
        if k in data:
            raise ConfigError(f"{source}: unknown key {k!r} (check its spelling and unit suffix)")
    digest = hashlib.sha256(repr(sorted(data.items(), key=lambda kv: kv[0])).encode()).hexdigest()
    data = expand_frame_glob(data, source=source, base_dir=base_dir)
    data = resolve_strip_sources(data, source=source, base_dir=base_dir)
    try:
        return StripJob.model_validate({**data, "base_dir": str(base_dir), "digest": digest})
    except ValidationError as exc:
        raise config_error(exc, source) from None


def load_strip_job(path: str | os.PathLike) -> StripJob:
    """Load and validate a strip job file (TOML); paths relative to its folder."""
    p = Path(path)
    return parse_strip_job(load_toml(p), source=str(p), base_dir=p.resolve().parent)


def write_simulated_strip_job(path, *, camera: dict, planet: dict, position_sigma_m: float, attitude_sigma_deg: float,
                              blunder_frame: int | None, blunder_deg: float, truth_poses, frames) -> Path:
    """The job of a simulated strip (:func:`monostereo.pipeline.strip_sim.simulate_strip`): the
    trajectory ``orbit.csv`` with ``position_sigma_m`` and the inertial unit's points
    ``inertial_unit.csv`` (1 cm), the archived attitude table ``attitude_archived.csv`` with
    ``attitude_sigma_deg``, a drift model of degree 2, the truth (``truth_dem.tif`` and
    ``truth_poses``: (position, R_object_from_camera) per frame) and the frames ``F01`` ...
    (``frames``: (image, time_s) each). ``camera`` / ``planet``: the scene's tables."""
    n_frames = len(frames)
    lines = [
        f"# A simulated strip of {n_frames} frames (monostereo.pipeline.strip_sim.simulate_strip): the archived",
        "# attitude is the velocity law (the true one drifts from it)"
        + (f"; frame F{blunder_frame:02d}'s is off by {blunder_deg:g} deg." if blunder_frame else "."),
        "",
        "[camera]",
        f"focal_length_mm = {camera['focal_length_mm']!r}",
        f"pixel_pitch_um = {camera['pixel_pitch_um']!r}",
        f"image_size_px = {list(camera['image_size_px'])}",
        "",
        "[planet]",
        f'name = "{planet["name"]}"',
        f"lat_deg = {planet['lat_deg']!r}",
        f"lon_deg = {planet['lon_deg']!r}",
        "",
        "[trajectory]",
        'ephemeris = "orbit.csv"',
        f"position_sigma_m = {position_sigma_m!r}",
        'inertial_points = "inertial_unit.csv"   # D midway between the frames',
        "inertial_sigma_m = 0.01",
        "",
        "[attitude]",
        'law = "table"',
        'table = "attitude_archived.csv"',
        f"sigma_deg = {attitude_sigma_deg!r}",
        "",
        "[strip]",
        "drift_degree = 2",
        "drift_sigma_deg = 0.5",
        "",
        "[options]",
        "height_range_m = [-3000.0, 3000.0]",
        "",
        "[truth]",
        'dem = "truth_dem.tif"',
    ]
    for k, (position, rotation) in enumerate(truth_poses):
        lines += ["", "[[truth.poses]]", f'name = "F{k + 1:02d}"', f"position_m = {[float(x) for x in position]}",
                  f"R_object_from_camera = {[[float(x) for x in row] for row in rotation]}"]
    for k, (image, time_s) in enumerate(frames):
        lines += ["", "[[frames]]", f'name = "F{k + 1:02d}"', f'image = "{image}"', f"time_s = {float(time_s)!r}"]
    path = Path(path)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
