"""The ``[camera]``, ``[planet]`` and ``[attitude]`` tables: one model each, shared by every file.

A scene (:mod:`monostereo.io.scene`), a two-frame job (:mod:`monostereo.io.reconstruct_job`),
a strip job (:mod:`monostereo.io.strip_job`), an intersection job
(:mod:`monostereo.io.jobfile`) and a spin job read these tables with the same keys and the
same checks. Every model derives from :class:`monostereo.strict.StrictModel` directly (no
unknown keys, frozen, no boolean as a number, no NaN/inf).

=====================  ===============================================================
table.key              meaning (units in the name; the one spelling)
=====================  ===============================================================
camera.*               the Camera of :mod:`monostereo.geometry.camera`: focal_length_mm,
                       principal_point_mm, pixel_pitch_um, image_size_px,
                       focal_length_y_mm, [camera.distortion] k1 k2 k3 p1 p2; a scene adds
                       exposure_ms
planet.name            the body (``get_body`` name: "moon", "mars", "earth", ...)
planet.lat_deg/lon_deg origin of the product frame (planetocentric, east longitude)
planet.h_m             its height (jobs; a scene's comes from the terrain)
attitude.law           velocity | nadir | inertial | table (a job adds follow, source)
attitude.mount_opk_deg R_body_from_camera (R = R_law @ R_mount)
attitude.inertial_opk_deg, table, table_frame   the law's own keys
attitude.sigma_deg, mount_sigma_deg             a job's prior knowledge of the law and the mount
=====================  ===============================================================

Old spellings are refused with a :class:`~monostereo.errors.RenamedKeyError` naming the new
key (``camera.mount_opk_deg`` -> ``attitude.mount_opk_deg``, ``planet.body`` ->
``planet.name``):

>>> from pydantic import ValidationError
>>> class File(StrictModel):
...     planet: PlanetConfig = PlanetConfig()
...     camera: SceneCameraConfig | None = None
>>> try:
...     File.model_validate({"planet": {"body": "mars"}})
... except ValidationError as exc:
...     print(renamed_key_error(exc, "scene.toml"))
scene.toml: 'planet.body' is now 'planet.name': rename the key
>>> try:
...     File.model_validate({"camera": {"focal_length_mm": 14, "mount_opk_deg": [0, 3, 0]}})
... except ValidationError as exc:
...     print(renamed_key_error(exc, "scene.toml"))
scene.toml: 'camera.mount_opk_deg' is now 'attitude.mount_opk_deg': move it to the [attitude] table

Convention: ``mount_opk_deg`` and ``inertial_opk_deg`` are omega, phi, kappa (deg) of
Rx(omega) Ry(phi) Rz(kappa), active; R_object_from_camera = R_law @ R_mount; the camera
looks along its -Z; photo coordinates x right, y up, ``principal_point_mm`` from the image
centre.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated, Literal

from pydantic import Field, ValidationError, create_model, field_validator, model_validator

from monostereo.errors import RenamedKeyError
from monostereo.geometry.camera import Distortion
from monostereo.orbit.attitude import law_key_error
from monostereo.strict import StrictModel

__all__ = [
    "FiniteFloat",
    "Vec3",
    "Sigma",
    "DistortionConfig",
    "CameraConfig",
    "SceneCameraConfig",
    "PlanetConfig",
    "AttitudeConfig",
    "JobAttitudeConfig",
    "FLOWN_LAWS",
    "ATTITUDE_LAWS",
    "renamed_key_error",
]

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = tuple[FiniteFloat, FiniteFloat, FiniteFloat]
Sigma = Annotated[float, Field(ge=0, allow_inf_nan=False)] | tuple[FiniteFloat, FiniteFloat, FiniteFloat]

#: The laws a spacecraft flies (:func:`monostereo.orbit.attitude`): what a scene may give.
FLOWN_LAWS = ("velocity", "nadir", "inertial", "table")
#: The laws of a job: "follow" is the paper's one-angle model, "source" the frames' own
#: attitude (cubes, ISDs, SPICE), the others the flown laws.
ATTITUDE_LAWS = ("follow", "velocity", "nadir", "inertial", "table", "source")


#: ``[camera.distortion]``: the coefficients of :class:`monostereo.geometry.camera.Distortion` (their one
#: home: the names and defaults come from it), Brown-Conrady in OpenCV's convention (dimensionless).
DistortionConfig = create_model(
    "DistortionConfig",
    __base__=StrictModel,
    __doc__="Brown-Conrady coefficients in OpenCV's convention (dimensionless): the fields of geometry.camera.Distortion.",
    __module__=__name__,
    **{f.name: (FiniteFloat, f.default) for f in dataclasses.fields(Distortion)},
)


class CameraConfig(StrictModel):
    """``[camera]``: the frame camera (lengths in the unit of the key name).

    Exactly the :class:`~monostereo.geometry.camera.Camera` (``io.jobfile.camera_from_config``
    converts); its mount in the spacecraft is ``attitude.mount_opk_deg``.

    Convention: photo coordinates x right, y up; ``principal_point_mm`` relative to the
    image centre; the camera looks along its -Z.
    """

    focal_length_mm: FiniteFloat = Field(gt=0)
    principal_point_mm: tuple[FiniteFloat, FiniteFloat] = (0.0, 0.0)
    pixel_pitch_um: FiniteFloat | tuple[FiniteFloat, FiniteFloat] | None = None
    image_size_px: tuple[int, int] | None = None
    focal_length_y_mm: FiniteFloat | None = Field(default=None, gt=0)
    distortion: DistortionConfig = DistortionConfig()

    @field_validator("pixel_pitch_um")
    @classmethod
    def _positive_pitch(cls, v):
        values = v if isinstance(v, tuple) else (v,)
        if v is not None and any(x <= 0 for x in values):
            raise ValueError(f"pixel pitch must be positive (um), got {v}")
        return v

    @field_validator("image_size_px")
    @classmethod
    def _positive_size(cls, v):
        if v is not None and (v[0] < 1 or v[1] < 1):
            raise ValueError(f"image size must be [width, height] >= 1 pixel, got {list(v)}")
        return v


class SceneCameraConfig(CameraConfig):
    """A scene's ``[camera]``: the same keys and checks, plus the exposure; the pixel grid
    (one square ``pixel_pitch_um``, ``image_size_px`` of at least 8 x 8) is required."""

    renamed_keys = {"mount_opk_deg": "attitude.mount_opk_deg"}  # where a scene had it

    exposure_ms: FiniteFloat = Field(1.0, gt=0)

    @model_validator(mode="after")
    def _grid(self):
        if self.pixel_pitch_um is None or self.image_size_px is None:
            missing = [k for k in ("pixel_pitch_um", "image_size_px") if getattr(self, k) is None]
            raise ValueError(f"a scene's camera needs {' and '.join('camera.' + k for k in missing)}: add it")
        if isinstance(self.pixel_pitch_um, tuple):
            raise ValueError(f"camera.pixel_pitch_um = {list(self.pixel_pitch_um)}: a scene renders square pixels, "
                             "give one number (um)")
        if min(self.image_size_px) < 8:
            raise ValueError(f"camera.image_size_px = {list(self.image_size_px)}: give at least 8 x 8 pixels")
        return self


class PlanetConfig(StrictModel):
    """``[planet]``: the body and the origin of the product frame (x east, y north, z up).

    ``lat_deg``, ``lon_deg`` planetocentric, east longitude (deg); both or neither (a scene
    then puts the origin under D, a job at 0, 0). ``h_m`` the origin's height (m).
    """

    renamed_keys = {"body": "planet.name"}

    name: str = Field("moon", min_length=1)
    lat_deg: FiniteFloat | None = Field(None, ge=-90, le=90)
    lon_deg: FiniteFloat | None = Field(None, ge=-360, le=360)
    h_m: FiniteFloat = 0.0

    def with_origin(self) -> "PlanetConfig":
        """The table with the job's default origin (lat 0, lon 0) where it gives none."""
        update = {k: 0.0 for k in ("lat_deg", "lon_deg") if getattr(self, k) is None}
        return self.model_copy(update=update) if update else self


class AttitudeConfig(StrictModel):
    """``[attitude]``: the law a spacecraft flies and the camera's mount (:func:`monostereo.orbit.attitude`).

    ``velocity`` (the paper's case: camera X along the velocity), ``nadir``, ``inertial``
    (held fixed in inertial space: ``inertial_opk_deg`` = omega, phi, kappa of
    R_inertial_from_camera, before the mount), or ``table`` (a CSV ``t_s,qw,qx,qy,qz`` of
    R_object_from_camera against the frame time scale, path relative to the file;
    ``table_frame = "fixed"`` or ``"inertial"``). ``mount_opk_deg``: R_body_from_camera
    (R_instrument_from_camera for law "source").

    Convention: R_object_from_camera = R_law @ R_mount, R_mount = Rx(omega) Ry(phi) Rz(kappa)
    of ``mount_opk_deg``, active; the camera looks along -Z.
    """

    law: Literal["velocity", "nadir", "inertial", "table"] = "velocity"
    mount_opk_deg: Vec3 = (0.0, 0.0, 0.0)
    inertial_opk_deg: Vec3 | None = None
    table: str | None = Field(default=None, min_length=1)
    table_frame: Literal["fixed", "inertial"] = "fixed"

    @model_validator(mode="after")
    def _law_keys(self):
        error = law_key_error(self.law, inertial_opk_deg=self.inertial_opk_deg, table=self.table)
        if error:
            raise ValueError(error)
        return self


class JobAttitudeConfig(AttitudeConfig):
    """A job's ``[attitude]``: the same keys, the laws ``follow`` (default) and ``source``,
    and the prior knowledge a reconstruction needs.

    ``follow``: the paper's model, frame 1 = the conventional axes at S1, frame 2 turned by
    the tilt alpha about Y (no mount). ``source``: the frames' own attitude (cubes, ISDs,
    SPICE), turned by the mount. ``sigma_deg`` (one number, or per axis [X, Y, Z] of the
    conventional frame: what the star tracker / the law's control gives each frame,
    independently) and ``mount_sigma_deg`` (an error of the mount, common to both frames).
    Every refinement uses the law-implied attitude of each frame as its prior: with these
    sigmas for the laws other than "follow" (mode "eo", :mod:`monostereo.refine.adjust`), with
    the tilt reading's sigma for "follow".

    Convention: as :class:`AttitudeConfig`.
    """

    law: Literal["follow", "velocity", "nadir", "inertial", "table", "source"] = "follow"
    sigma_deg: Annotated[float, Field(gt=0, allow_inf_nan=False)] | Vec3 = 0.002
    mount_sigma_deg: Annotated[float, Field(ge=0, allow_inf_nan=False)] | Vec3 | None = None

    @field_validator("sigma_deg", "mount_sigma_deg")
    @classmethod
    def _positive_sigmas(cls, v):
        if isinstance(v, tuple) and any(x <= 0 for x in v):
            raise ValueError(f"attitude sigmas are > 0 deg per axis, got {list(v)}")
        return v

    @model_validator(mode="after")
    def _follow_mount(self):
        if self.law == "follow" and any(self.mount_opk_deg):
            raise ValueError("attitude.mount_opk_deg needs a law other than 'follow' (the follow law's camera axes "
                             "are the conventional axes): give attitude.law = 'velocity' with the mount")
        return self

    @property
    def sigma_rad(self) -> tuple[float, float, float]:
        """The law-knowledge sigma of each frame's angle about the conventional X, Y, Z (rad)."""
        v = self.sigma_deg if isinstance(self.sigma_deg, tuple) else (self.sigma_deg,) * 3
        return tuple(math.radians(x) for x in v)

    @property
    def mount_sigma_rad(self) -> tuple[float, float, float]:
        """The mount's sigma per axis (rad; 0 when not given): an error shared by both frames."""
        m = self.mount_sigma_deg
        if m is None:
            return (0.0, 0.0, 0.0)
        v = m if isinstance(m, tuple) else (m,) * 3
        return tuple(math.radians(x) for x in v)


def renamed_key_error(exc: ValidationError, source: str) -> RenamedKeyError | None:
    """The :class:`~monostereo.errors.RenamedKeyError` of the first old spelling in ``exc``, or None.

    One line: ``<source>: 'camera.mount_opk_deg' is now 'attitude.mount_opk_deg': move it to
    the [attitude] table`` (or ``rename the key`` within one table).
    """
    for err in exc.errors():
        if err["type"] != "renamed_key":
            continue
        where = ".".join(str(p) for p in err["loc"] if not isinstance(p, int))
        old = f"{where}.{err['ctx']['old']}" if where else err["ctx"]["old"]
        new = err["ctx"]["new"]
        old_table, new_table = old.rpartition(".")[0], new.rpartition(".")[0]
        fix = "rename the key" if old_table == new_table else f"move it to the [{new_table}] table"
        return RenamedKeyError(f"{source}: {old!r} is now {new!r}: {fix}", old=old, new=new)
    return None
