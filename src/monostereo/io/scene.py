"""The scene file of ``monostereo simulate``: TOML validated by pydantic (unknown keys refused).

Units are in the key names (``altitude_km``, ``focal_length_mm``, ``sun_elevation_deg``);
:func:`load_scene` turns every validation problem into one :class:`~monostereo.errors.ConfigError`
naming the key and the fix. :func:`default_scene_toml` is the default scene as TOML text
(what ``monostereo simulate --default`` runs and writes beside its output).

Convention:
    * Object frame: the body-fixed frame of ``planet.name``; the product frame is the
      :class:`~monostereo.planet.LocalTangentFrame` at ``planet.lat_deg, lon_deg``.
    * Times ``time_s`` are seconds after the scene epoch ``orbit.epoch_s`` (s after J2000
      TDB); the orbit's state is given AT the epoch (t = 0).
    * ``orbit.heading_deg``: direction of the inertial velocity at t = 0 over the product
      frame origin, clockwise from north.
    * ``attitude.mount_opk_deg``: the camera's fixed rotation R_body_from_camera in the
      spacecraft, Rx(omega) Ry(phi) Rz(kappa), applied on the right of the attitude law.

The ``[camera]``, ``[planet]`` and ``[attitude]`` tables are those of every file
(:mod:`monostereo.io.config_models`); a scene's camera adds ``exposure_ms``.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError, model_validator

from monostereo.errors import ConfigError
from monostereo.io.config_models import (
    AttitudeConfig,
    DistortionConfig,
    PlanetConfig,
    SceneCameraConfig,
)
from monostereo.io.jobfile import config_error
from monostereo.strict import StrictModel

__all__ = [
    "SceneConfig",
    "PlanetConfig",
    "TerrainConfig",
    "OrbitConfig",
    "ElementsConfig",
    "StateConfig",
    "AttitudeConfig",
    "SceneCameraConfig",
    "DistortionConfig",
    "FramesConfig",
    "InertialUnitConfig",
    "NoiseConfig",
    "RenderConfig",
    "CheckPointsConfig",
    "load_scene",
    "parse_scene",
    "default_scene_toml",
    "scene_to_toml",
]


class TerrainConfig(StrictModel):
    """The height field: a DEM placed on the body, its scales, albedo and sun."""

    dem: str = "default"
    dem_spacing_m: float | None = Field(None, gt=0)
    grid_spacing_m: float | None = Field(None, gt=0)
    relief_scale: float = Field(1.0, ge=0)
    albedo: str | float = "moon"
    sun_elevation_deg: float = Field(45.0, gt=0, le=90)
    sun_azimuth_deg: float = Field(135.0, ge=-360, le=360)
    shadows: bool = False
    footprint_margin: float = Field(0.15, ge=0, le=2)


class ElementsConfig(StrictModel):
    """Keplerian elements at the epoch (inertial, body-centred)."""

    a_km: float = Field(gt=0)
    e: float = Field(0.0, ge=0, lt=1)
    i_deg: float = 90.0
    raan_deg: float = 0.0
    argp_deg: float = 0.0
    nu_deg: float = 0.0


class StateConfig(StrictModel):
    """A state vector at the epoch."""

    position_km: tuple[float, float, float]
    velocity_km_s: tuple[float, float, float]
    frame: Literal["inertial", "fixed"] = "inertial"


class OrbitConfig(StrictModel):
    """Exactly one of a circular orbit over the product frame (``altitude_km``), elements, or a state."""

    altitude_km: float | None = None
    heading_deg: float = 0.0
    elements: ElementsConfig | None = None
    state: StateConfig | None = None
    epoch_s: float = 0.0

    @model_validator(mode="after")
    def _one_orbit(self):
        given = [k for k in ("altitude_km", "elements", "state") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                f"give exactly one of orbit.altitude_km, [orbit.elements] or [orbit.state]; got {given or 'none'}"
            )
        return self


class FramesConfig(StrictModel):
    """Frame times: ``count`` frames spread over the base, or explicit ``times_s``."""

    count: int = Field(2, ge=2, le=16)
    base_to_height: float | None = Field(None, gt=0, le=2)
    times_s: list[float] | None = None

    @model_validator(mode="after")
    def _one(self):
        if (self.base_to_height is None) == (self.times_s is None):
            raise ValueError("give exactly one of frames.base_to_height or frames.times_s")
        if self.times_s is not None:
            if len(self.times_s) < 2 or sorted(self.times_s) != list(self.times_s) or len(set(self.times_s)) != len(self.times_s):
                raise ValueError(f"frames.times_s = {self.times_s}: give at least 2 strictly increasing times (s)")
        return self


class InertialUnitConfig(StrictModel):
    """Error model of the inertial unit's position of D."""

    bias_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    bias_frame: Literal["fixed", "local"] = "fixed"
    noise_sigma_m: float = Field(0.0, ge=0)


class NoiseConfig(StrictModel):
    """Sensor noise (see :class:`monostereo.simulate.render.NoiseModel`)."""

    enabled: bool = True
    signal_e: float = Field(15000.0, gt=0)
    full_well_e: float = Field(20000.0, gt=0)
    read_noise_e: float = Field(15.0, ge=0)
    photon_noise: bool = True


class RenderConfig(StrictModel):
    """Ray casting and digitisation."""

    samples_per_pixel: int = Field(4, ge=1, le=64)
    bit_depth: Literal[8, 16] = 8
    noise: NoiseConfig = NoiseConfig()

    @model_validator(mode="after")
    def _square(self):
        k = round(self.samples_per_pixel ** 0.5)
        if k * k != self.samples_per_pixel:
            raise ValueError(f"render.samples_per_pixel = {self.samples_per_pixel}: give a perfect square (1, 4, 9, 16)")
        return self


class CheckPointsConfig(StrictModel):
    """Truth correspondences."""

    count: int = Field(200, ge=0, le=100000)


class SceneConfig(StrictModel):
    """A whole scene. ``base_dir`` (not in the file) resolves relative DEM/albedo paths."""

    seed: int = Field(1, ge=0)
    planet: PlanetConfig = PlanetConfig()
    terrain: TerrainConfig = TerrainConfig()
    orbit: OrbitConfig
    attitude: AttitudeConfig = AttitudeConfig()
    camera: SceneCameraConfig
    frames: FramesConfig
    inertial_unit: InertialUnitConfig = InertialUnitConfig()
    render: RenderConfig = RenderConfig()
    check_points: CheckPointsConfig = CheckPointsConfig()
    base_dir: str | None = Field(None, exclude=True)

    @model_validator(mode="after")
    def _scene_planet(self):
        if self.planet.h_m != 0.0:
            raise ValueError(f"planet.h_m = {self.planet.h_m}: a scene's product frame sits on the terrain's "
                             "reference surface; remove planet.h_m")
        return self

    def resolve(self, relative: str) -> Path:
        """A path of the scene file, relative to the scene file's folder."""
        p = Path(relative).expanduser()
        if not p.is_absolute() and self.base_dir is not None:
            p = Path(self.base_dir) / p
        return p


def parse_scene(data: dict, *, base_dir=None, source: str = "<dict>") -> SceneConfig:
    """Validate a scene given as a dict (the parsed TOML). Raises ConfigError."""
    if "base_dir" in data:
        raise ConfigError(f"scene {source}: unknown key 'base_dir': remove it")
    try:
        return SceneConfig(**data, base_dir=None if base_dir is None else str(base_dir))
    except ValidationError as exc:
        raise config_error(exc, f"scene {source}") from None
    except TypeError as exc:
        raise ConfigError(f"scene {source}: {exc}") from None


def load_scene(path) -> SceneConfig:
    """Read and validate a scene TOML file; relative paths in it are relative to the file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"scene file {str(path)!r} does not exist: give the path of a .toml scene")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"scene file {str(path)!r} is not valid TOML: {exc}") from None
    return parse_scene(data, base_dir=path.resolve().parent, source=repr(str(path)))


def scene_to_toml(scene: SceneConfig) -> str:
    """The scene as TOML text (every value explicit, None values omitted)."""
    import tomli_w

    data = scene.model_dump(exclude_none=True, mode="json")
    return tomli_w.dumps(data)


#: The default scene (see docs/simulation.md for the reasoning behind each number).
_DEFAULT_SCENE = """\
# monostereo default scene: the Moon, 50 km altitude, velocity attitude (the paper's case).
seed = 1

[planet]
name = "moon"
lat_deg = 0.0            # product frame origin: under the middle of the base
lon_deg = 0.0

[terrain]
dem = "default"          # matplotlib's jacksboro_fault_dem.npz (real SRTM 3"), or a path (.tif/.npz)
relief_scale = 3.0       # 840 m of relief -> 2.5 km, lunar highland-like
albedo = "moon"          # scikit-image's moon.png, mirrored-tiled; or an image path; or a number
sun_elevation_deg = 45.0
sun_azimuth_deg = 135.0
shadows = false          # true: cast shadows (at this sun ~0.1 % of the pixels; about 2x the render time)
# dem_spacing_m and grid_spacing_m omitted: the DEM is scaled to cover every footprint
# (+ footprint_margin) and resampled to about the ground pixel size.

[orbit]
altitude_km = 50.0       # circular orbit passing over the product frame origin at t = 0
heading_deg = 90.0       # moving east (an equatorial orbit: the relative motion is planar)

[attitude]
law = "velocity"         # camera X along the velocity, looking down along the radius

[camera]
focal_length_mm = 14.0   # 40 deg field of view
pixel_pitch_um = 10.0
image_size_px = [1024, 1024]
exposure_ms = 1.0

[frames]
count = 2
base_to_height = 0.25    # footprints overlap ~ 65 %

[inertial_unit]
bias_m = [0.0, 0.0, 0.0]
noise_sigma_m = 0.01     # 1 cm per axis on D

[render]
samples_per_pixel = 4
bit_depth = 8

[check_points]
count = 200
"""


def default_scene_toml(*, size: int | None = None) -> str:
    """The default scene as TOML text; ``size`` sets a square frame of ``size`` pixels.

    The field of view is kept when the size changes (the pixel pitch scales as 1024 / size),
    so footprints, base and overlap are those of the full-size scene.
    """
    text = _DEFAULT_SCENE
    if size is not None:
        if not (isinstance(size, int) and 8 <= size <= 16384):
            raise ConfigError(f"size = {size!r}: give a frame size between 8 and 16384 pixels")
        pitch = 10.0 * 1024 / size
        text = text.replace("pixel_pitch_um = 10.0", f"pixel_pitch_um = {pitch!r}")
        text = text.replace("image_size_px = [1024, 1024]", f"image_size_px = [{size}, {size}]")
    return text
