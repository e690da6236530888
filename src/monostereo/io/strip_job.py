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

from pydantic import Field, ValidationError, field_validator, model_validator

from monostereo.errors import ConfigError
from monostereo.io.config_models import CameraConfig, FiniteFloat, JobAttitudeConfig, PlanetConfig, Sigma, Vec3
from monostereo.io.jobfile import config_error, load_toml
from monostereo.io.reconstruct_job import OptionsConfig, TruthConfig
from monostereo.strict import StrictModel

__all__ = ["StripJob", "StripFrame", "StripTrajectory", "StripConfig", "is_strip_job", "load_strip_job",
           "parse_strip_job"]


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


class StripJob(StrictModel):
    """A whole strip job (see the module docstring)."""

    camera: CameraConfig
    frames: list[StripFrame]
    planet: PlanetConfig
    trajectory: StripTrajectory | None = None
    attitude: JobAttitudeConfig | None = None
    strip: StripConfig = StripConfig()
    options: OptionsConfig = OptionsConfig()
    truth: TruthConfig | None = None
    base_dir: str = "."
    digest: str = ""

    @field_validator("planet")
    @classmethod
    def _origin(cls, v):
        return v.with_origin()  # a job's product frame origin defaults to lat 0, lon 0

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

    def resolve(self, path: str) -> Path:
        p = Path(path)
        return p if p.is_absolute() else Path(self.base_dir) / p

    @property
    def frame_names(self) -> list[str]:
        return [f.name for f in self.frames]

    @property
    def image_paths(self) -> list[Path]:
        missing = [f.name for f in self.frames if f.image is None]
        if missing:
            raise ConfigError(f"frame {missing[0]!r} has no image: give image = \"...\" for every frame to reconstruct")
        return [self.resolve(f.image) for f in self.frames]


def is_strip_job(data: dict) -> bool:
    """True for a parsed job TOML that is a strip (more than 2 frames, or a [strip] table).

    A job with fewer than two frames (or no frames list) is not a strip: the two-frame job's
    validation names ``frames`` and the fix.
    """
    frames = data.get("frames")
    return "strip" in data or (isinstance(frames, list) and len(frames) > 2)


def parse_strip_job(data: dict, *, source: str = "job", base_dir: str | os.PathLike = ".") -> StripJob:
    """Validate a strip job given as a dict (a parsed TOML file). Raises ConfigError naming the key."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a job is a TOML table, got {type(data).__name__}")
    for k in ("base_dir", "digest"):
        if k in data:
            raise ConfigError(f"{source}: unknown key {k!r} (check its spelling and unit suffix)")
    digest = hashlib.sha256(repr(sorted(data.items(), key=lambda kv: kv[0])).encode()).hexdigest()
    try:
        return StripJob.model_validate({**data, "base_dir": str(base_dir), "digest": digest})
    except ValidationError as exc:
        raise config_error(exc, source) from None


def load_strip_job(path: str | os.PathLike) -> StripJob:
    """Load and validate a strip job file (TOML); paths relative to its folder."""
    p = Path(path)
    return parse_strip_job(load_toml(p), source=str(p), base_dir=p.resolve().parent)
