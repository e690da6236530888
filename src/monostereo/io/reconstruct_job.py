"""The reconstruction job file (TOML, validated by pydantic): what ``monostereo reconstruct`` reads.

Units are in the key names; unknown or missing keys are a :class:`ConfigError` that names
them (``extra="forbid"``); relative paths are relative to the job file. A job that runs on
the frames of ``monostereo simulate --default --out sim`` (``monostereo job-from-manifest
sim --out sim/job.toml`` writes it)::

    [camera]
    focal_length_mm = 14.0
    pixel_pitch_um = 10.0
    image_size_px = [1024, 1024]

    [[frames]]
    name = "S1"
    image = "frame_01.png"
    time_s = -3.7845916

    [[frames]]
    name = "S2"
    image = "frame_02.png"
    time_s = 3.7845916

    [trajectory]                        # what the navigation gives
    frame = "body_fixed"                # planet-centred body-fixed Cartesian (or "conventional")
    s1_m = [1787389.1, -6250.0, 0.0]
    d_m = [1787400.0, 0.0024, -0.0146]  # D as the inertial unit measured it
    s2_m = [1787389.1, 6250.0, 0.0]
    times_s = [-3.7845916, 0.0, 3.7845916]
    s1_sigma_m = 0.0
    d_sigma_m = 0.01
    s2_sigma_m = 0.0
    method = "circle"                   # parabola | circle | kepler

    [planet]
    name = "moon"
    lat_deg = 0.0                       # origin of the product frame (x east, y north, z up)
    lon_deg = 0.0

    [options]
    height_range_m = [-4000.0, 4000.0]  # product-frame z of the terrain (sets the disparity search)
    refine = true

Convention: positions are projection centres S in the trajectory's frame (m); the camera's
axes are the conventional axes at S1 (camera X along the motion, camera Z the vertical, the
camera looks along -Z), and frame 2 is turned by the tilt alpha about Y (SPEC §1).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from monostereo.errors import ConfigError
from monostereo.io.jobfile import CameraConfig, load_toml, validation_message

__all__ = [
    "ReconstructJob",
    "JobFrame",
    "TrajectoryConfig",
    "PlanetConfig",
    "OptionsConfig",
    "OutputsConfig",
    "TruthConfig",
    "load_reconstruct_job",
    "parse_reconstruct_job",
]

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = tuple[FiniteFloat, FiniteFloat, FiniteFloat]
Sigma = Annotated[float, Field(ge=0, allow_inf_nan=False)] | tuple[FiniteFloat, FiniteFloat, FiniteFloat]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class JobFrame(_Strict):
    """One frame: its name, image file (relative to the job file) and time (s)."""

    name: str = Field(min_length=1)
    image: str = Field(min_length=1)
    time_s: FiniteFloat | None = None


class TrajectoryConfig(_Strict):
    """S1, D, S2 as the navigation gives them, their sigmas and the curve method.

    ``frame = "body_fixed"``: planet-centred, body-fixed Cartesian (m); the conventional
    vertical defaults to the radial direction at S1. ``"conventional"``: any Cartesian frame
    with the vertical (up) given by ``vertical`` (default +Z); no planet needed, the
    products are then in the conventional frame of S1.
    """

    frame: Literal["body_fixed", "conventional"] = "body_fixed"
    s1_m: Vec3
    d_m: Vec3
    s2_m: Vec3
    s1_sigma_m: Sigma = 0.0
    d_sigma_m: Sigma = 0.0
    s2_sigma_m: Sigma = 0.0
    times_s: tuple[FiniteFloat, FiniteFloat, FiniteFloat] | None = None
    method: Literal["parabola", "circle", "kepler"] = "circle"
    vertical: Vec3 | None = None

    @field_validator("s1_sigma_m", "d_sigma_m", "s2_sigma_m")
    @classmethod
    def _non_negative(cls, v):
        values = v if isinstance(v, tuple) else (v,)
        if any(x < 0 for x in values):
            raise ValueError(f"a sigma must be >= 0 m, got {v}")
        return v

    @field_validator("times_s")
    @classmethod
    def _increasing(cls, v):
        if v is not None and not (v[0] < v[1] < v[2]):
            raise ValueError(f"times of S1, D, S2 must increase strictly, got {list(v)}")
        return v


class PlanetConfig(_Strict):
    """The body and the origin of the product frame (planetocentric latitude/longitude, deg)."""

    name: str = "moon"
    lat_deg: FiniteFloat = Field(default=0.0, ge=-90, le=90)
    lon_deg: FiniteFloat = 0.0
    h_m: FiniteFloat = 0.0


class OptionsConfig(_Strict):
    """Processing options (units in the key names)."""

    height_range_m: tuple[FiniteFloat, FiniteFloat] | None = None
    depth_range_m: tuple[FiniteFloat, FiniteFloat] | None = None
    dem_spacing_m: FiniteFloat | None = Field(default=None, gt=0)
    refine: bool = True
    refine_mode: Literal["tilt", "eo"] = "tilt"
    refine_max_points: int = Field(default=5000, ge=6)
    model: Literal["rigorous", "optimal"] = "rigorous"
    tie_sigma_px: FiniteFloat = Field(default=0.3, gt=0)
    dense_sigma_px: FiniteFloat = Field(default=0.15, gt=0)
    dense_step_px: int = Field(default=1, ge=1)
    dense_block_px: int = Field(default=5, ge=1)
    max_features: int = Field(default=8000, ge=0)
    min_angle_deg: FiniteFloat = Field(default=0.1, ge=0)
    fill_holes_cells: int = Field(default=16, ge=0)

    @model_validator(mode="after")
    def _ranges(self):
        if self.height_range_m is not None and self.depth_range_m is not None:
            raise ValueError("give options.height_range_m or options.depth_range_m, not both")
        for name in ("height_range_m", "depth_range_m"):
            r = getattr(self, name)
            if r is not None and not r[0] < r[1]:
                raise ValueError(f"options.{name} = {list(r)}: give [low, high] with low < high")
        if self.depth_range_m is not None and self.depth_range_m[0] <= 0:
            raise ValueError(f"options.depth_range_m = {list(self.depth_range_m)}: depths are > 0 m in front of camera 1")
        if self.dense_block_px % 2 == 0:
            raise ValueError(f"options.dense_block_px = {self.dense_block_px}: give an odd block size, e.g. 5")
        return self


class OutputsConfig(_Strict):
    """Which products to write (all on by default)."""

    cloud: bool = True
    dem: bool = True
    ortho: bool = True
    hillshade: bool = True
    observations: bool = True
    report: bool = True


class TruthPose(_Strict):
    """A true pose (evaluation only): projection centre (m) and R_object_from_camera."""

    name: str
    position_m: Vec3
    R_object_from_camera: tuple[Vec3, Vec3, Vec3]


class TruthConfig(_Strict):
    """The truth, used only to evaluate (never to reconstruct)."""

    dem: str | None = None
    tilt_rad: FiniteFloat | None = None
    poses: list[TruthPose] | None = None


class ReconstructJob(_Strict):
    """A whole reconstruction job (see the module docstring)."""

    camera: CameraConfig
    frames: list[JobFrame] = Field(min_length=2, max_length=2)
    trajectory: TrajectoryConfig
    planet: PlanetConfig | None = None
    options: OptionsConfig = OptionsConfig()
    outputs: OutputsConfig = OutputsConfig()
    truth: TruthConfig | None = None
    #: Folder relative paths are resolved against (the job file's); not a TOML key.
    base_dir: str = "."
    #: SHA-256 of the job's content (for resuming); not a TOML key.
    digest: str = ""

    @model_validator(mode="after")
    def _checks(self):
        names = [f.name for f in self.frames]
        if len(set(names)) != len(names):
            raise ValueError(f"frame names must be unique, repeated: {names[0]}")
        t = self.trajectory.times_s
        if t is not None:
            for k, fr in zip((0, 2), self.frames):
                if fr.time_s is not None and abs(fr.time_s - t[k]) > 1e-6 * max(1.0, abs(t[k])):
                    raise ValueError(
                        f"frame {fr.name!r} has time_s = {fr.time_s} but trajectory.times_s[{k}] = {t[k]}: "
                        "the frames are taken at S1 and S2, give the same times"
                    )
        if self.trajectory.frame == "body_fixed" and self.planet is None:
            raise ValueError("trajectory.frame = 'body_fixed' needs a [planet] table (name, lat_deg, lon_deg)")
        return self

    def resolve(self, path: str) -> Path:
        """A path of the job, relative to the job file's folder."""
        p = Path(path)
        return p if p.is_absolute() else Path(self.base_dir) / p

    @property
    def image_paths(self) -> list[Path]:
        return [self.resolve(f.image) for f in self.frames]

    @property
    def frame_names(self) -> list[str]:
        return [f.name for f in self.frames]


_INTERNAL = ("base_dir", "digest")


def parse_reconstruct_job(data: dict, *, source: str = "job", base_dir: str | os.PathLike = ".") -> ReconstructJob:
    """Validate a job given as a dict (a parsed TOML file).

    Raises
    ------
    ConfigError
        Naming every unknown, missing or bad key.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a job is a TOML table, got {type(data).__name__}")
    bad = [k for k in _INTERNAL if k in data]
    if bad:
        raise ConfigError(f"{source}: unknown key {bad[0]!r} (check its spelling and unit suffix)")
    digest = hashlib.sha256(repr(sorted(data.items(), key=lambda kv: kv[0])).encode()).hexdigest()
    try:
        return ReconstructJob.model_validate({**data, "base_dir": str(base_dir), "digest": digest})
    except ValidationError as exc:
        raise ConfigError(validation_message(exc, source)) from None


def load_reconstruct_job(path: str | os.PathLike) -> ReconstructJob:
    """Load and validate a reconstruction job file (TOML); paths relative to its folder.

    Raises
    ------
    ConfigError
        File missing, not TOML, unknown/missing keys or bad values (all named).
    """
    p = Path(path)
    data = load_toml(p)
    return parse_reconstruct_job(data, source=str(p), base_dir=p.resolve().parent)
