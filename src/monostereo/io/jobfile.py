"""Job files (TOML, validated by pydantic): the camera, the frames, the intersection job.

Units are in the key names (``focal_length_mm``, ``position_m``, ``opk_deg``); everything
is converted to SI by :func:`camera_from_config` and :func:`pose_from_config`. Unknown keys
are errors that name the key (``extra="forbid"``), so a typo never passes silently.

An intersection job::

    [camera]
    focal_length_mm = 100.0
    principal_point_mm = [0.0, 0.0]     # (x0, y0), default [0, 0]
    pixel_pitch_um = 10.0               # or [px, py]; needed for pixel observations
    image_size_px = [1001, 1001]        # [width, height]
    # focal_length_y_mm = 100.2         # anamorphic camera
    # [camera.distortion]               # OpenCV convention (see geometry.camera)
    # k1 = -1e-3

    [[frames]]
    name = "f1"
    position_m = [0.0, 0.0, 0.0]
    opk_deg = [0.0, 0.0, 0.0]           # omega, phi, kappa

    [[frames]]
    name = "f2"
    position_m = [10000.0, 0.0, 0.0]
    opk_deg = [0.0, 1.0, 0.0]

Convention: ``opk_deg`` are omega, phi, kappa in degrees of
``R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa)`` (active; phi is the paper's tilt
alpha); ``position_m`` is the projection centre S in the object frame.
"""

from __future__ import annotations

import math
import os
import tomllib
from pathlib import Path

from pydantic import Field, ValidationError, model_validator

from monostereo.errors import ConfigError, InputError
from monostereo.io.config_models import CameraConfig, DistortionConfig, FiniteFloat, renamed_key_error
from monostereo.strict import StrictModel
from monostereo.geometry.camera import Camera, Distortion
from monostereo.geometry.pose import Pose

__all__ = [
    "DistortionConfig",
    "CameraConfig",
    "FrameConfig",
    "IntersectJob",
    "load_intersect_job",
    "load_toml",
    "camera_from_config",
    "pose_from_config",
    "validation_message",
    "config_error",
]

class FrameConfig(StrictModel):
    """One frame: its name, projection centre (m) and attitude omega, phi, kappa (deg).

    ``image`` (a path) and ``time_s`` are optional, for jobs that need them.

    Convention: R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa), active, degrees here.
    """

    name: str = Field(min_length=1)
    position_m: tuple[FiniteFloat, FiniteFloat, FiniteFloat]
    opk_deg: tuple[FiniteFloat, FiniteFloat, FiniteFloat]
    image: str | None = None
    time_s: FiniteFloat | None = None


class IntersectJob(StrictModel):
    """``monostereo intersect`` job: one camera, two or more frames with unique names."""

    camera: CameraConfig
    frames: list[FrameConfig] = Field(min_length=2)

    @model_validator(mode="after")
    def _unique_names(self):
        names = [f.name for f in self.frames]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"frame names must be unique, repeated: {', '.join(dup)}")
        return self

    @property
    def frame_names(self) -> list[str]:
        return [f.name for f in self.frames]


def _loc(loc) -> str:
    return ".".join(str(p) if not isinstance(p, int) else f"[{p}]" for p in loc).replace(".[", "[")


def validation_message(exc: ValidationError, source: str) -> str:
    """One line naming every bad key of a pydantic error, for a ConfigError (every file format's).

    Unknown keys read ``unknown key 'camera.focal_mm'``, missing ones ``missing key
    'frames[0].position_m'``, bad values ``'camera.focal_length_mm' must be ... (got -1)``.
    """
    parts = []
    for err in exc.errors():
        where = _loc(err["loc"])
        kind = err["type"]
        if kind == "extra_forbidden":
            parts.append(f"unknown key {where!r} (check its spelling and unit suffix)")
        elif kind == "missing":
            parts.append(f"missing key {where!r}")
        else:
            msg = err["msg"].removeprefix("Value error, ")
            got = err.get("input")
            shown = "" if isinstance(got, dict) else f" (got {got!r})"  # a table's own check names its keys
            parts.append(f"{where}: {msg}{shown}" if where else f"{msg}")
    return f"{source}: " + "; ".join(parts)


def config_error(exc: ValidationError, source: str) -> ConfigError:
    """The one ConfigError of a file's validation error: a
    :class:`~monostereo.errors.RenamedKeyError` for an old spelling (naming the new key), else
    :func:`validation_message`."""
    return renamed_key_error(exc, source) or ConfigError(validation_message(exc, source))


def load_toml(path: str | os.PathLike, *, what: str = "job file") -> dict:
    """Read a TOML file into a dict; ConfigError naming the file (``what`` it is) and line if it cannot."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{what} {str(p)!r} not found: check the path") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not UTF-8 text: save the file as UTF-8") from None
    except IsADirectoryError:
        raise ConfigError(f"{str(p)!r} is a directory: give the {what} (.toml)") from None


def load_intersect_job(path: str | os.PathLike) -> IntersectJob:
    """Load and validate an intersection job file (TOML).

    Raises
    ------
    ConfigError
        File missing, not TOML, unknown/missing keys or bad values (all named).
    """
    data = load_toml(path)
    try:
        return IntersectJob.model_validate(data)
    except ValidationError as exc:
        raise config_error(exc, str(path)) from None


def camera_from_config(cfg: CameraConfig) -> Camera:
    """The :class:`~monostereo.geometry.camera.Camera` (SI) of a camera configuration.

    >>> camera_from_config(CameraConfig(focal_length_mm=100, pixel_pitch_um=10, image_size_px=(1001, 1001))).fx
    0.1
    """
    pitch = None
    if cfg.pixel_pitch_um is not None:
        raw = cfg.pixel_pitch_um if isinstance(cfg.pixel_pitch_um, tuple) else (cfg.pixel_pitch_um,) * 2
        pitch = (raw[0] * 1e-6, raw[1] * 1e-6)
    d = cfg.distortion
    try:
        return Camera(
            focal_length=cfg.focal_length_mm * 1e-3,
            principal_point=(cfg.principal_point_mm[0] * 1e-3, cfg.principal_point_mm[1] * 1e-3),
            pixel_pitch=pitch,
            image_size=cfg.image_size_px,
            focal_length_y=None if cfg.focal_length_y_mm is None else cfg.focal_length_y_mm * 1e-3,
            distortion=Distortion(**d.model_dump()),
        )
    except InputError as exc:
        raise ConfigError(f"camera: {exc}") from None


def pose_from_config(cfg: FrameConfig) -> Pose:
    """The :class:`~monostereo.geometry.pose.Pose` (SI) of a frame configuration.

    Convention: opk_deg -> radians -> R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa).

    >>> pose_from_config(FrameConfig(name="a", position_m=(0, 0, 1), opk_deg=(0, 90, 0))).rotation.round(12)[0].tolist()
    [0.0, 0.0, 1.0]
    """
    om, ph, ka = (math.radians(a) for a in cfg.opk_deg)
    return Pose.from_opk(list(cfg.position_m), om, ph, ka)
