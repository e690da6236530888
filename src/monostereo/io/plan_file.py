"""Plan files (``monostereo accuracy --plan``): the TOML model, its defaults, and the SI plan it gives.

A plan file uses the tables and key names of scene and job files: the one ``[planet]``,
``[camera]`` and ``[attitude]`` models of :mod:`monostereo.io.config_models`, the scene's
``orbit.altitude_km``, the job's ``trajectory.method`` and ``trajectory.*_sigma_m``. Every table
is optional (its defaults: a lunar mapping camera)::

    [planet]
    name = "moon"
    [orbit]
    altitude_km = 100.0
    base_km = 10.0                 # or time_between_frames_s (neither: 10 km)
    [camera]
    focal_length_mm = 100.0
    pixel_pitch_um = 7.0
    image_size_px = [4096, 4096]
    [attitude]
    law = "velocity"               # velocity | nadir | inertial
    [trajectory]
    method = "auto"                # auto | parabola | circle | kepler
    s1_sigma_m = 0.01
    d_sigma_m = 0.01
    s2_sigma_m = 0.01
    timing_sigma_s = 1e-5
    [errors]
    image_sigma_px = 0.3
    focal_sigma_um = 2.0
    principal_point_sigma_um = 1.0
    [study]
    trials = 100000                # 0 = analytic only
    seed = 0
    grid = 9

Defaults and why: ``altitude_km = 100`` is the mapping orbit of SELENE/Kaguya and
Chandrayaan-2. ``focal_length_mm = 100``, ``pixel_pitch_um = 7``, ``image_size_px = 4096``: a
28.7 mm square frame, 16.3 deg field of view, 28.7 km footprint and 7 m ground sample distance
at 100 km (a 500 mm lens gives 1.4 m pixels but a 5.7 km frame: 60 % overlap then allows only
B/H = 0.023, and since sigma_Z ~ sqrt(2) H sigma_px / (q N) for an overlap fraction 1 - q, the
height error in metres is the same; the shorter lens keeps B/H = 0.1 and a 10 km base, the
chord of paper §2.6). ``base_km = 10``: 65 % overlap, B/H = 0.1, about 6 s between frames.
Position sigmas 1 cm per axis: the relative accuracy an inertial unit keeps over a few seconds
(paper §2.6's example). ``timing_sigma_s = 1e-5``: 10 us time tags (1.6 cm along track at
1.6 km/s). ``focal_sigma_um = 2`` (2e-5 of f, a stellar in-flight calibration),
``principal_point_sigma_um = 1`` (0.14 px), ``image_sigma_px = 0.3`` (image matching).
``trials = 100000`` Monte Carlo trials, ``seed = 0``, ``grid = 9`` points per side of the
overlap grid.

The flat keys of older plan files (``altitude_km``, ``focal_length_mm``, ``attitude = "..."``,
...) are refused with a :class:`~monostereo.errors.RenamedKeyError` naming the new key:

>>> try:
...     plan_from_dict({"altitude_km": 120.0}, source="plan.toml")
... except Exception as exc:
...     print(exc)
plan.toml: 'altitude_km' is now 'orbit.altitude_km': move it to the [orbit] table
>>> plan_from_dict({"orbit": {"altitude_km": 120.0}}).altitude
120000.0
"""

from __future__ import annotations

import os
from typing import Any, Literal

from pydantic import Field, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from monostereo.budget.analytic import ErrorSources
from monostereo.budget.plan import Plan
from monostereo.errors import ConfigError, InputError
from monostereo.io.config_models import AttitudeConfig, CameraConfig, FiniteFloat, PlanetConfig, renamed_key_error
from monostereo.io.jobfile import camera_from_config, load_toml, validation_message
from monostereo.strict import StrictModel
from monostereo.units import KILOMETRE, MICROMETRE

__all__ = [
    "PlanFile",
    "PlanOrbitConfig",
    "PlanAttitudeConfig",
    "PlanTrajectoryConfig",
    "PlanErrorsConfig",
    "PlanStudyConfig",
    "DEFAULT_BASE_KM",
    "load_plan_file",
    "validate_plan_file",
    "plan_from_file",
    "plan_from_dict",
    "load_plan",
]

#: The base (km) when a plan gives neither ``orbit.base_km`` nor ``orbit.time_between_frames_s``.
DEFAULT_BASE_KM = 10.0

#: The flat keys of the old plan files -> their table and key now.
_FLAT_KEYS = {
    "planet": "planet.name",
    "altitude_km": "orbit.altitude_km",
    "base_km": "orbit.base_km",
    "time_between_frames_s": "orbit.time_between_frames_s",
    "focal_length_mm": "camera.focal_length_mm",
    "pixel_pitch_um": "camera.pixel_pitch_um",
    "image_size_px": "camera.image_size_px",
    "attitude": "attitude.law",
    "method": "trajectory.method",
    "d_sigma_m": "trajectory.d_sigma_m",
    "s1_sigma_m": "trajectory.s1_sigma_m",
    "s2_sigma_m": "trajectory.s2_sigma_m",
    "timing_sigma_s": "trajectory.timing_sigma_s",
    "focal_sigma_um": "errors.focal_sigma_um",
    "principal_point_sigma_um": "errors.principal_point_sigma_um",
    "image_sigma_px": "errors.image_sigma_px",
    "trials": "study.trials",
    "seed": "study.seed",
    "grid": "study.grid",
}

_Sigma = Field(ge=0, allow_inf_nan=False)


class PlanOrbitConfig(StrictModel):
    """``[orbit]``: a circular orbit at ``altitude_km`` over the body's mean sphere, and the base
    between the frames (``base_km``, the chord S1-S2) or the time between them."""

    altitude_km: FiniteFloat = Field(100.0, gt=0)
    base_km: FiniteFloat | None = Field(None, gt=0)
    time_between_frames_s: FiniteFloat | None = Field(None, gt=0)

    @model_validator(mode="after")
    def _one_base(self):
        if self.base_km is not None and self.time_between_frames_s is not None:
            raise ValueError(f"give orbit.base_km ({self.base_km}) or orbit.time_between_frames_s "
                             f"({self.time_between_frames_s}), not both")
        return self


class PlanAttitudeConfig(AttitudeConfig):
    """A plan's ``[attitude]``: the laws of a circular orbit's plan (``velocity``: camera X along
    the velocity, the paper's case; ``nadir``: the same on a circular orbit; ``inertial``: both
    frames keep the attitude of the middle time). The mount and the law's own keys stay unset."""

    law: Literal["velocity", "nadir", "inertial"] = "velocity"

    @model_validator(mode="after")
    def _law_keys(self):  # replaces AttitudeConfig's: a plan's inertial law needs no angles
        given = [k for k in ("inertial_opk_deg", "table") if getattr(self, k) is not None]
        if any(self.mount_opk_deg):
            given.insert(0, "mount_opk_deg")
        if given:
            raise ValueError(f"a plan's attitude has only attitude.law: remove attitude.{given[0]} "
                             "(the plan camera looks down, X along track)")
        return self


class PlanTrajectoryConfig(StrictModel):
    """``[trajectory]``: the tilt's curve method and the one-sigma errors of S1, D, S2 (m per axis,
    as a job's) and of each frame's time tag (s)."""

    method: Literal["auto", "parabola", "circle", "kepler"] = "auto"
    s1_sigma_m: float = Field(0.01, ge=0, allow_inf_nan=False)
    d_sigma_m: float = Field(0.01, ge=0, allow_inf_nan=False)
    s2_sigma_m: float = Field(0.01, ge=0, allow_inf_nan=False)
    timing_sigma_s: float = Field(1e-5, ge=0, allow_inf_nan=False)


class PlanErrorsConfig(StrictModel):
    """``[errors]``: the image-measurement sigma (px) and the calibration sigmas (um)."""

    image_sigma_px: float = Field(0.3, ge=0, allow_inf_nan=False)
    focal_sigma_um: float = Field(2.0, ge=0, allow_inf_nan=False)
    principal_point_sigma_um: float = Field(1.0, ge=0, allow_inf_nan=False)


class PlanStudyConfig(StrictModel):
    """``[study]``: Monte Carlo trials (0 = analytic only, else >= 100), its seed, the overlap grid."""

    trials: int = Field(100_000, ge=0, le=10_000_000)
    seed: int = Field(0, ge=0)
    grid: int = Field(9, ge=1, le=101)

    @model_validator(mode="after")
    def _enough_trials(self):
        if 0 < self.trials < 100:
            raise ValueError(f"study.trials = {self.trials}: give 0 (analytic only) or at least 100 trials")
        return self


_DEFAULT_CAMERA = CameraConfig(focal_length_mm=100.0, pixel_pitch_um=7.0, image_size_px=(4096, 4096))


class PlanFile(StrictModel):
    """A plan file (see the module docstring): the shared ``[planet]``, ``[camera]``,
    ``[attitude]`` tables and the plan's ``[orbit]``, ``[trajectory]``, ``[errors]``, ``[study]``."""

    planet: PlanetConfig = PlanetConfig()
    orbit: PlanOrbitConfig = PlanOrbitConfig()
    camera: CameraConfig = _DEFAULT_CAMERA
    attitude: PlanAttitudeConfig = PlanAttitudeConfig()
    trajectory: PlanTrajectoryConfig = PlanTrajectoryConfig()
    errors: PlanErrorsConfig = PlanErrorsConfig()
    study: PlanStudyConfig = PlanStudyConfig()

    @model_validator(mode="before")
    @classmethod
    def _flat_keys(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for old, new in _FLAT_KEYS.items():
                table = new.partition(".")[0]
                if old in data and not (old == table and isinstance(data[old], dict)):
                    raise PydanticCustomError("renamed_key", "{old} is now {new}: rename the key",
                                              {"old": old, "new": new})
        return data

    @model_validator(mode="after")
    def _plan_checks(self):
        p = self.planet
        if p.lat_deg is not None or p.lon_deg is not None or p.h_m != 0.0:
            raise ValueError("a plan's planet has only planet.name (the plan's point lies under the middle "
                             "of the base): remove planet.lat_deg, lon_deg and h_m")
        c = self.camera
        missing = [k for k in ("pixel_pitch_um", "image_size_px") if getattr(c, k) is None]
        if missing:
            raise ValueError(f"a plan's camera needs {' and '.join('camera.' + k for k in missing)}: add it")
        if min(c.image_size_px) < 16:
            raise ValueError(f"camera.image_size_px = {list(c.image_size_px)}: give at least 16 x 16 pixels")
        return self

    def updated(self, changes: dict, *, labels: dict | None = None, source: str = "options") -> "PlanFile":
        """A copy with ``changes`` (dotted keys -> values; None ignored) applied and validated.

        Giving ``orbit.base_km`` clears ``orbit.time_between_frames_s`` and vice versa. ``labels``
        maps dotted keys to the names shown in error messages (the CLI's flags).
        """
        data = self.model_dump()
        orbit = data["orbit"]
        for key, value in changes.items():
            if value is None:
                continue
            table, _, name = key.partition(".")
            if key == "orbit.base_km":
                orbit["time_between_frames_s"] = None
            if key == "orbit.time_between_frames_s":
                orbit["base_km"] = None
            if name:
                data.setdefault(table, {})[name] = value
            else:
                data[key] = value
        return validate_plan_file(data, source=source, labels=labels)


def _plan_error(exc: ValidationError, source: str, labels: dict | None) -> ConfigError:
    """One-line ConfigError of a plan's validation error; the key named by its label (a flag) if given."""
    renamed = renamed_key_error(exc, source)
    if renamed is not None:
        return renamed
    err = exc.errors()[0]
    key = ".".join(str(p) for p in err["loc"] if not isinstance(p, int))
    if labels and key in labels:
        value = err.get("input")
        return ConfigError(f"{source}: {labels[key]} = {value!r}: {err['msg'].removeprefix('Value error, ')}")
    if err["type"] == "extra_forbidden":
        tables = ", ".join(f"[{k}]" for k in PlanFile.model_fields)
        return ConfigError(f"{source}: unknown key {key!r}: a plan has the tables {tables} (see docs/budget.md)")
    return ConfigError(validation_message(exc, source))


def validate_plan_file(data: dict, *, source: str = "plan", labels: dict | None = None) -> PlanFile:
    """``PlanFile`` from a dict; pydantic errors become one-line :class:`ConfigError` (old flat
    keys a :class:`~monostereo.errors.RenamedKeyError`)."""
    if set(data) == {"plan"} and isinstance(data["plan"], dict):  # old files wrapped the flat keys in [plan]
        data = data["plan"]
    try:
        return PlanFile.model_validate(data)
    except ValidationError as exc:
        raise _plan_error(exc, source, labels) from None


def load_plan_file(path: str | os.PathLike) -> PlanFile:
    """Read and validate a plan TOML file."""
    return validate_plan_file(load_toml(path, what="plan file"), source=str(path))


def plan_from_file(cfg: PlanFile) -> Plan:
    """The :class:`~monostereo.budget.plan.Plan` (SI) of a plan file's model.

    The body by name (:func:`monostereo.planet.get_body`), lengths to metres, the image sigma
    from pixels with the pixel pitch; the default base when neither base nor time is given.
    """
    from monostereo.planet import get_body

    try:
        body = get_body(cfg.planet.name)
    except InputError as exc:
        raise ConfigError(f"planet.name: {exc}") from None
    o, t, e = cfg.orbit, cfg.trajectory, cfg.errors
    base_km = DEFAULT_BASE_KM if o.base_km is None and o.time_between_frames_s is None else o.base_km
    camera = camera_from_config(cfg.camera)
    sources = ErrorSources(
        image=e.image_sigma_px * camera.pitch_m,  # a sigma: isotropic, the mean pitch
        s1=t.s1_sigma_m,
        d=t.d_sigma_m,
        s2=t.s2_sigma_m,
        timing=t.timing_sigma_s,
        focal_length=e.focal_sigma_um * MICROMETRE,
        principal_point=e.principal_point_sigma_um * MICROMETRE,
    )
    return Plan(
        body=body,
        altitude=o.altitude_km * KILOMETRE,
        camera=camera,
        base=None if base_km is None else base_km * KILOMETRE,
        time_between_frames=o.time_between_frames_s,
        attitude=cfg.attitude.law,
        method=t.method,
        sources=sources,
        trials=cfg.study.trials,
        seed=cfg.study.seed,
        grid=cfg.study.grid,
    )


def plan_from_dict(data: dict, *, source: str = "plan") -> Plan:
    """The SI plan of a plan file's tables given as a dict (``{"orbit": {"altitude_km": 120}}``)."""
    return plan_from_file(validate_plan_file(data, source=source))


def load_plan(path: str | os.PathLike) -> Plan:
    """The SI plan of a plan TOML file."""
    return plan_from_file(load_plan_file(path))
