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
    method = "auto"                     # auto (default) | parabola | circle | kepler

    [planet]
    name = "moon"
    lat_deg = 0.0                       # origin of the product frame (x east, y north, z up)
    lon_deg = 0.0

    [options]
    height_range_m = [-4000.0, 4000.0]  # heights of the terrain (sets the disparity search, flags points beyond it)
    refine = true

``method = "auto"`` (the default) takes the most precise reading by the error budget's own
figures (:func:`monostereo.budget.readings.choose_tilt`): with times and GM ``kepler`` (the
Lambert conic in inertial space, turned with the planet), else ``circle``; each reading's
sigma includes its model error, and the pipeline warns when readings disagree.

The trajectory has exactly one source (a :class:`~monostereo.errors.ConfigError` names
the keys when there are none or two):

* ``s1_m, d_m, s2_m`` with ``s1_sigma_m, d_sigma_m, s2_sigma_m`` and ``times_s`` (above);
  ``velocities_m_s`` (at S1, D, S2, optional) feed the attitude laws ``velocity``/``nadir``.
* ``ephemeris = "orbit.csv"``: a table ``t_s,x_m,y_m,z_m[,vx_m_s,vy_m_s,vz_m_s]``
  (:class:`monostereo.orbit.Ephemeris`: cubic Hermite with velocities, else 8-point
  Lagrange; no extrapolation) in the trajectory's frame (``ephemeris_frame = "inertial"``:
  planet-centred ICRF axes, turned into the body-fixed frame at ``epoch_s + t``). S1 and
  S2 are its states at the frames' ``time_s`` (same time scale), D at ``d_time_s``
  (default the middle); ``position_sigma_m`` (a number or per axis, default 0) is the
  sigma of all three::

      [trajectory]
      ephemeris = "orbit.csv"
      d_time_s = 0.0
      position_sigma_m = 0.01
      method = "auto"

* ``tle = ["1 ...", "2 ..."]`` with ``epoch_utc = "2026-12-14T20:00:00Z"`` (the UTC time
  of ``time_s = 0``; frame time = epoch + time_s): SGP4 (:class:`monostereo.orbit.Sgp4Orbit`,
  WGS 72) in TEME turned into the Earth's pseudo-body-fixed frame by GMST; Earth only
  (``planet.name = "earth"``), ``frame = "body_fixed"``; ``d_time_s``, ``position_sigma_m``
  as for an ephemeris.

After loading, ``trajectory.s1_m, d_m, s2_m, times_s``, the three sigmas and
``velocities_m_s`` hold the resolved values whatever the source (``trajectory.source``
says which), and ``trajectory.epoch_s`` the TLE epoch in s after J2000 (TT).

The attitude law (``[attitude]``, paper §2.4)::

    [attitude]
    law = "nadir"                 # follow (default) | velocity | nadir | inertial | table
    mount_opk_deg = [1.0, 3.0, 0.0]   # R_body_from_camera (the same key as in a scene)
    sigma_deg = 0.002             # prior sigma of each angle the law gives (per axis X, Y, Z: [sx, sy, sz])
    # mount_sigma_deg = 0.01      # optional: sigma of the mount's angles, shared by both frames
    # inertial_opk_deg = [...]    # law "inertial": R_inertial_from_camera (omega, phi, kappa)
    # table = "attitude.csv"      # law "table": t_s,qw,qx,qy,qz of R_object_from_camera
    # table_frame = "fixed"       #   "fixed" or "inertial" (then at epoch_s + t)

``follow`` is the paper's one-angle model (below). The other laws are those of a scene
file (:func:`monostereo.orbit.attitude`, the same spelling, so ``job-from-manifest``
carries them): the initial poses are the law at S1 and S2, with the velocities of the
source or of the curve fit. One angle is then not enough: the refinement runs in mode
``"eo"`` (frame 2's full exterior orientation). A job that leaves ``options.refine_mode``
out is switched to ``"eo"`` automatically (:attr:`ReconstructJob.refine_mode`; the
refinement's notes in ``summary.json`` say so); an explicit ``refine_mode = "tilt"`` with
such a law is a ConfigError naming the fix. The tilt stage still reports alpha by every
curve method (the paper's quantity).

Convention: positions are projection centres S in the trajectory's frame (m). Law
"follow": the camera's axes are the conventional axes at S1 (camera X along the motion,
camera Z the vertical, the camera looks along -Z), and frame 2 is turned by the tilt alpha
about Y (paper §1). Other laws: R_object_from_camera = R_law @ R_mount, body-fixed.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from monostereo.errors import ConfigError
from monostereo.io.config_models import (
    ATTITUDE_LAWS,
    CameraConfig,
    FiniteFloat,
    JobAttitudeConfig,
    PlanetConfig,
    Sigma,
    Vec3,
)
from monostereo.io.jobfile import config_error, load_toml
from monostereo.strict import StrictModel

__all__ = [
    "ReconstructJob",
    "JobFileModel",
    "JobFrame",
    "TrajectoryConfig",
    "ATTITUDE_LAWS",
    "frame_times",
    "read_job_ephemeris",
    "PlanetConfig",
    "OptionsConfig",
    "OutputsConfig",
    "TruthConfig",
    "load_reconstruct_job",
    "parse_reconstruct_job",
]

class JobFrame(StrictModel):
    """One frame: its name, image file (relative to the job file) and time (s).

    Real sensor data (:mod:`monostereo.io.sensor_job`): ``cube = "x.cub"`` (an ISIS3 cube
    after spiceinit) or ``isd = "x_isd.json"`` (a CSM frame ISD) gives the camera, the
    exposure time (SPICE ET), the body-fixed position and the attitude; ``image`` is then
    optional for a cube (its own pixels) and required for an ISD. An ``image`` of another size
    than the cube is the whole detector reduced to it (the Apollo SML frames).
    ``R_object_from_camera`` holds the frame's attitude after loading (attitude law "source").
    """

    name: str = Field(min_length=1)
    image: str | None = Field(default=None, min_length=1)
    time_s: FiniteFloat | None = None
    cube: str | None = Field(default=None, min_length=1)
    isd: str | None = Field(default=None, min_length=1)
    R_object_from_camera: tuple[Vec3, Vec3, Vec3] | None = None

    @model_validator(mode="after")
    def _one_source(self):
        if self.cube is not None and self.isd is not None:
            raise ValueError(f"frame {self.name!r}: give cube or isd, not both")
        if self.image is None and self.cube is None:
            raise ValueError(f"frame {self.name!r} has no image: give image = \"frame.png\" (or cube = \"x.cub\")")
        return self


class SpiceConfig(StrictModel):
    """``[trajectory] spice = {...}``: states (and with ``instrument`` the pointing) through SPICE.

    ``kernels`` (paths, relative to the job file) or ``meta_kernel``; ``spacecraft``, ``body``
    and ``instrument`` (a frame name) as SPICE knows them; ``abcorr`` the aberration
    correction of the states (default ``"LT+S"``, as ISIS's spiceinit tables). The frames'
    ``time_s`` are SPICE ET (s). The body-fixed frame is ``body_frame`` (default
    ``IAU_<BODY>``). Attitude law "source" then takes the instrument's pointing, turned by
    ``attitude.mount_opk_deg`` (R_instrument_from_camera).
    """

    kernels: list[str] | None = None
    meta_kernel: str | None = Field(default=None, min_length=1)
    spacecraft: str = Field(min_length=1)
    body: str = Field(min_length=1)
    instrument: str | None = Field(default=None, min_length=1)
    body_frame: str | None = Field(default=None, min_length=1)
    abcorr: Literal["NONE", "LT", "LT+S", "CN", "CN+S"] = "LT+S"

    @model_validator(mode="after")
    def _kernels(self):
        if (self.kernels is None) == (self.meta_kernel is None):
            raise ValueError("trajectory.spice: give kernels = [...] or meta_kernel = \"x.tm\" (one of them)")
        return self


class TrajectoryConfig(StrictModel):
    """Where S1, D, S2 come from, their sigmas and the curve method.

    Exactly one source: ``s1_m, d_m, s2_m`` (what the navigation gives), ``ephemeris`` (a
    CSV ``t_s,x_m,y_m,z_m[,vx_m_s,vy_m_s,vz_m_s]`` read by
    :class:`monostereo.orbit.Ephemeris`, interpolated at the frames' ``time_s`` and at
    ``d_time_s``), or ``tle`` (two lines, propagated by SGP4 to ``epoch_utc + time_s`` and
    turned into the Earth-fixed frame, :class:`monostereo.orbit.Sgp4Orbit`). After loading,
    ``s1_m, d_m, s2_m, times_s``, the sigmas and ``velocities_m_s`` hold the resolved values
    whatever the source (:attr:`source` says which it was).

    ``frame = "body_fixed"``: planet-centred, body-fixed Cartesian (m); the conventional
    vertical defaults to the radial direction at S1. ``"conventional"``: any Cartesian frame
    with the vertical (up) given by ``vertical`` (default +Z); no planet needed, the
    products are then in the conventional frame of S1.
    """

    frame: Literal["body_fixed", "conventional"] = "body_fixed"
    s1_m: Vec3 | None = None
    d_m: Vec3 | None = None
    s2_m: Vec3 | None = None
    s1_sigma_m: Sigma = 0.0
    d_sigma_m: Sigma = 0.0
    s2_sigma_m: Sigma = 0.0
    times_s: tuple[FiniteFloat, FiniteFloat, FiniteFloat] | None = None
    velocities_m_s: tuple[Vec3, Vec3, Vec3] | None = None
    ephemeris: str | None = Field(default=None, min_length=1)
    ephemeris_frame: Literal["body_fixed", "inertial"] = "body_fixed"
    tle: tuple[str, str] | None = None
    epoch_utc: str | None = None
    epoch_s: FiniteFloat = 0.0
    d_time_s: FiniteFloat | None = None
    position_sigma_m: Sigma | None = None
    method: Literal["auto", "parabola", "circle", "kepler"] = "auto"
    vertical: Vec3 | None = None
    from_frames: bool = False  # S1, S2 (and velocities) from the frames' cubes / ISDs
    d_frame: str | None = Field(default=None, min_length=1)  # a cube / ISD whose position is D
    spice: SpiceConfig | None = None

    @field_validator("s1_sigma_m", "d_sigma_m", "s2_sigma_m", "position_sigma_m")
    @classmethod
    def _non_negative(cls, v):
        values = v if isinstance(v, tuple) else (v,)
        if any(x is not None and x < 0 for x in values):
            raise ValueError(f"a sigma must be >= 0 m, got {v}")
        return v

    @field_validator("times_s")
    @classmethod
    def _increasing(cls, v):
        if v is not None and not (v[0] < v[1] < v[2]):
            raise ValueError(f"times of S1, D, S2 must increase strictly, got {list(v)}")
        return v

    @field_validator("epoch_utc")
    @classmethod
    def _utc(cls, v):
        if v is not None:
            _parse_utc(v)
        return v

    @property
    def source(self) -> str:
        """``"points"`` (s1_m, d_m, s2_m), ``"ephemeris"``, ``"tle"``, ``"frames"`` or ``"spice"``."""
        if self.from_frames:
            return "frames"
        if self.spice is not None:
            return "spice"
        return "ephemeris" if self.ephemeris is not None else "tle" if self.tle is not None else "points"


def _parse_utc(text: str):
    """An ISO 8601 UTC time (``2026-12-14T20:00:00Z``) as a timezone-aware datetime."""
    import datetime as dt

    try:
        t = dt.datetime.fromisoformat(text)
    except ValueError:
        raise ValueError(f"trajectory.epoch_utc = {text!r} is not an ISO 8601 time: write e.g. "
                         "\"2026-12-14T20:00:00Z\"") from None
    if t.tzinfo is None:
        raise ValueError(f"trajectory.epoch_utc = {text!r} has no time zone: add Z (UTC), e.g. \"{text}Z\"")
    return t.astimezone(dt.timezone.utc)


class OptionsConfig(StrictModel):
    """Processing options (units in the key names)."""

    height_range_m: tuple[FiniteFloat, FiniteFloat] | None = None
    depth_range_m: tuple[FiniteFloat, FiniteFloat] | None = None
    dem_spacing_m: FiniteFloat | None = Field(default=None, gt=0)
    refine: bool = True
    refine_mode: Literal["tilt", "eo"] = "tilt"
    refine_max_points: int = Field(default=5000, ge=6)
    model: Literal["rigorous", "optimal"] = "rigorous"
    tie_sigma_px: FiniteFloat = Field(default=0.3, gt=0)
    dense_sigma_px: FiniteFloat = Field(default=0.067, gt=0)  # flat, smooth ground (match.dense.SIGMA_REF_PX); / confidence
    dense_step_px: int = Field(default=1, ge=1)
    dense_block_px: int = Field(default=5, ge=1)
    matcher: Literal["sgbm", "mgm"] = "sgbm"  # dense matcher (match.dense.MATCHERS); see docs/dense-matching.md
    max_features: int = Field(default=8000, ge=0)
    min_angle_deg: FiniteFloat = Field(default=0.1, ge=0)
    fill_holes_cells: int = Field(default=16, ge=0)
    clean_dem: bool = False  # remove the DEM's edge ring, islands and spikes (products.dem.without_outlier_cells)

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


class OutputsConfig(StrictModel):
    """Which products to write (all on by default)."""

    cloud: bool = True
    # the cloud's files: cloud.las (LAS 1.4), cloud.laz (the same, compressed by laspy's lazrs backend), cloud.ply
    cloud_formats: list[Literal["las", "laz", "ply"]] = Field(default_factory=lambda: ["las", "ply"])
    dem: bool = True
    dem_lonlat: bool = True  # planet-centred jobs: dem_lonlat(_sigma).tif, lon/lat (deg) in the body's IAU CRS
    ortho: bool = True
    hillshade: bool = True
    observations: bool = True
    report: bool = True

    @field_validator("cloud_formats")
    @classmethod
    def _cloud_formats(cls, v):
        if not v or len(set(v)) != len(v):
            raise ValueError(f"outputs.cloud_formats = {list(v)}: name each of the cloud's formats once, e.g. "
                             '["laz"] or ["las", "ply"] (outputs.cloud = false writes no cloud)')
        return v


class TruthPose(StrictModel):
    """A true pose (evaluation only): projection centre (m) and R_object_from_camera."""

    name: str
    position_m: Vec3
    R_object_from_camera: tuple[Vec3, Vec3, Vec3]


class TruthConfig(StrictModel):
    """The truth, used only to evaluate (never to reconstruct)."""

    dem: str | None = None
    tilt_rad: FiniteFloat | None = None
    poses: list[TruthPose] | None = None


class JobFileModel(StrictModel):
    """What the pair's and the strip's job models share beside their tables: the folder relative
    paths are resolved against (the job file's) and the SHA-256 of the job's content (for
    resuming), neither a TOML key; the product frame origin's default (lat 0, lon 0)."""

    base_dir: str = "."
    digest: str = ""

    @field_validator("planet", check_fields=False)
    @classmethod
    def _origin(cls, v):
        return None if v is None else v.with_origin()  # a job's product frame origin defaults to lat 0, lon 0

    def resolve(self, path: str) -> Path:
        """A path of the job, relative to the job file's folder."""
        p = Path(path)
        return p if p.is_absolute() else Path(self.base_dir) / p

    @property
    def frame_names(self) -> list[str]:
        return [f.name for f in self.frames]


class ReconstructJob(JobFileModel):
    """A whole reconstruction job (see the module docstring)."""

    camera: CameraConfig | None = None  # required unless every frame has a cube or an ISD
    frames: list[JobFrame] = Field(min_length=2, max_length=2)
    trajectory: TrajectoryConfig
    attitude: JobAttitudeConfig = JobAttitudeConfig()
    planet: PlanetConfig | None = None
    options: OptionsConfig = OptionsConfig()
    outputs: OutputsConfig = OutputsConfig()
    truth: TruthConfig | None = None

    @model_validator(mode="after")
    def _checks(self):
        names = [f.name for f in self.frames]
        if len(set(names)) != len(names):
            raise ValueError(f"frame names must be unique, repeated: {names[0]}")
        if self.trajectory.frame == "body_fixed" and self.planet is None:
            raise ValueError("trajectory.frame = 'body_fixed' needs a [planet] table (name, lat_deg, lon_deg)")
        _check_sources(self)
        t = self.trajectory.times_s
        if t is not None:
            for k, fr in zip((0, 2), self.frames):
                if fr.time_s is not None and abs(fr.time_s - t[k]) > 1e-6 * max(1.0, abs(t[k])):
                    raise ValueError(
                        f"frame {fr.name!r} has time_s = {fr.time_s} but trajectory.times_s[{k}] = {t[k]}: "
                        "the frames are taken at S1 and S2, give the same times"
                    )
        _check_attitude(self)
        return self

    @property
    def refine_mode(self) -> str:
        """The refinement mode that runs: ``options.refine_mode``, or ``"eo"`` for an attitude
        law other than "follow" when the job does not say (paper §2.4: one angle is not enough)."""
        if self.attitude.law != "follow" and "refine_mode" not in self.options.model_fields_set:
            return "eo"
        return self.options.refine_mode

    @property
    def image_paths(self) -> list[Path]:
        return [self.resolve(f.image if f.image is not None else f.cube) for f in self.frames]


def _check_sources(job: "ReconstructJob") -> None:
    """Exactly one trajectory source, with only the keys that go with it (ValueError)."""
    if job.camera is None and any(f.cube is None and f.isd is None for f in job.frames):
        raise ValueError("[camera] is missing: give focal_length_mm, pixel_pitch_um and image_size_px, "
                         "or a cube / isd on every frame (the camera then comes from it)")
    tr = job.trajectory
    given = tr.model_fields_set
    points = [k for k in ("s1_m", "d_m", "s2_m") if getattr(tr, k) is not None]
    sources = (["s1_m/d_m/s2_m"] if points else []) + [k for k in ("ephemeris", "tle", "spice") if getattr(tr, k) is not None]
    sources += ["from_frames"] if tr.from_frames else []
    if not sources:
        raise ValueError("[trajectory] has no source: give s1_m, d_m, s2_m (m), or ephemeris = \"orbit.csv\", "
                         "or tle = [\"1 ...\", \"2 ...\"] with epoch_utc")
    if len(sources) > 1:
        both = " and ".join(points[:1] + sources[1:] if points else sources)
        raise ValueError(f"trajectory: both {both} given: give one trajectory source (s1_m/d_m/s2_m, ephemeris or tle)")
    src = tr.source
    if src in ("frames", "spice"):
        from monostereo.io.sensor_job import check_sensor_sources

        check_sensor_sources(job)
        return

    def only_with(keys, owner):
        bad = [k for k in keys if k in given]
        if bad:
            raise ValueError(f"trajectory.{bad[0]} does not go with {owner}: remove it")

    if src == "points":
        missing = [k for k in ("s1_m", "d_m", "s2_m") if getattr(tr, k) is None]
        if missing:
            raise ValueError(f"missing key {', '.join(repr('trajectory.' + k) for k in missing)} "
                             "(s1_m, d_m and s2_m go together)")
        only_with(("position_sigma_m", "d_time_s", "epoch_utc", "ephemeris_frame"),
                  "s1_m/d_m/s2_m (those belong to an ephemeris or a TLE)")
        return
    only_with(("s1_sigma_m", "d_sigma_m", "s2_sigma_m"), f"trajectory.{src} (give position_sigma_m for all three)")
    only_with(("times_s",), f"trajectory.{src} (the times are the frames' time_s and d_time_s)")
    only_with(("velocities_m_s",), f"trajectory.{src} (the velocities come from it)")
    lacking = [f.name for f in job.frames if f.time_s is None]
    if lacking:
        raise ValueError(f"trajectory.{src} needs every frame's time_s: frame(s) {lacking} have none; add time_s (s)")
    t1, t2 = job.frames[0].time_s, job.frames[1].time_s
    if not t1 < t2:
        raise ValueError(f"frames' time_s = {t1}, {t2}: the second frame must come later")
    if tr.d_time_s is not None and not t1 < tr.d_time_s < t2:
        raise ValueError(f"trajectory.d_time_s = {tr.d_time_s} s is not between the frames' times {t1} and {t2} s: "
                         "give a time inside (default: the middle)")
    if src == "ephemeris":
        only_with(("epoch_utc",), "trajectory.ephemeris (epoch_utc anchors a TLE; use epoch_s)")
        if tr.ephemeris_frame == "inertial" and tr.frame != "body_fixed":
            raise ValueError("trajectory.ephemeris_frame = 'inertial' needs trajectory.frame = 'body_fixed' "
                             "(it is turned into the planet's body-fixed frame)")
        return
    only_with(("ephemeris_frame",), "trajectory.tle")
    only_with(("epoch_s",), "trajectory.tle (its epoch is epoch_utc)")
    if tr.epoch_utc is None:
        raise ValueError("trajectory.tle needs trajectory.epoch_utc (the UTC time of frame time_s = 0), "
                         "e.g. epoch_utc = \"2026-12-14T20:00:00Z\"")
    if tr.frame != "body_fixed":
        raise ValueError(f"trajectory.tle gives Earth-fixed positions: trajectory.frame = {tr.frame!r} must be 'body_fixed'")
    from monostereo.errors import MonostereoError
    from monostereo.planet import get_body

    name = job.planet.name
    try:
        body = get_body(name)
    except MonostereoError as exc:
        raise ValueError(f"planet.name = {name!r}: {exc}") from None
    if body.name != "Earth":
        raise ValueError(f"trajectory.tle is an Earth orbit (SGP4) but planet.name = {name!r}: give planet.name = "
                         "\"earth\", or the trajectory as s1_m/d_m/s2_m or an ephemeris CSV")


def _check_attitude(job: "ReconstructJob") -> None:
    """The attitude law's needs (ValueError)."""
    att, tr = job.attitude, job.trajectory
    if att.law == "follow":
        return
    if att.law == "source" and tr.spice is None and not all(f.cube or f.isd for f in job.frames):
        raise ValueError("attitude.law = 'source' takes the frames' own attitude: give every frame a cube or an isd, "
                         "or trajectory.spice with an instrument")
    if job.options.refine and "refine_mode" in job.options.model_fields_set and job.options.refine_mode == "tilt":
        raise ValueError(f"options.refine_mode = 'tilt' cannot refine attitude.law = {att.law!r}: one angle is enough "
                         "only for the 'follow' law (paper §2.4); give refine_mode = \"eo\" (or leave it out: "
                         "it then switches to 'eo' by itself)")
    fixed_table = att.law == "table" and att.table_frame == "fixed"
    if tr.frame != "body_fixed" and not fixed_table:
        raise ValueError(f"attitude.law = {att.law!r} needs trajectory.frame = 'body_fixed' (planet-centred "
                         "positions); in a conventional frame use 'follow' or a table with table_frame = 'fixed'")
    if att.law in ("inertial", "table"):
        times = tr.times_s
        lacking = [f.name for f in job.frames if f.time_s is None]
        if lacking and times is None:
            raise ValueError(f"attitude.law = {att.law!r} needs the frames' time_s: frame(s) {lacking} have none")


def frame_times(job: "ReconstructJob") -> tuple[float, float] | None:
    """The times (s) of the two frames: their ``time_s``, else ``trajectory.times_s[0, 2]``, else None."""
    t = [f.time_s for f in job.frames]
    if all(v is not None for v in t):
        return float(t[0]), float(t[1])
    tt = job.trajectory.times_s
    return None if tt is None else (float(tt[0]), float(tt[2]))


def read_job_ephemeris(path: Path, key: str, times, labels, *, source: str = ""):
    """The ephemeris of ``trajectory.ephemeris = key`` (read from ``path``), checked to cover
    ``times`` (s; ``labels`` name them in the message, in that order): the pair's and the strip's.

    Raises
    ------
    ConfigError
        An unreadable table; a time outside its span (the first such label named).
    """
    from monostereo.errors import MonostereoError
    from monostereo.io.tables import read_ephemeris

    pre = f"{source}: " if source else ""
    try:
        eph = read_ephemeris(path)
    except MonostereoError as exc:
        raise ConfigError(f"{pre}trajectory.ephemeris = {key!r}: {exc}") from None
    lo, hi = eph.span
    for label, t in zip(labels, times):
        if not lo <= float(t) <= hi:
            raise ConfigError(
                f"{pre}{label} = {float(t)!r} s is outside the ephemeris span [{lo!r}, {hi!r}] s of "
                f"{str(path)!r}: extend the table or give times inside it (the frames' time_s are on the "
                "table's time scale)"
            )
    return eph


def _resolve_trajectory(job: ReconstructJob, source: str) -> ReconstructJob:
    """The job with S1, D, S2, their times, sigmas and velocities filled in from the
    ephemeris or the TLE (unchanged for s1_m/d_m/s2_m).

    Raises
    ------
    ConfigError
        Naming the key: an unreadable ephemeris, a time outside its span, a bad TLE or an
        SGP4 error code.
    """
    import numpy as np

    from monostereo.errors import MonostereoError

    tr = job.trajectory
    if tr.source == "points":
        return job
    t1, t2 = frame_times(job)
    td = 0.5 * (t1 + t2) if tr.d_time_s is None else float(tr.d_time_s)
    times = np.array([t1, td, t2])
    labels = (f"frame {job.frames[0].name!r} time_s", "trajectory.d_time_s" + (" (the middle)" if tr.d_time_s is None
                                                                                else ""),
              f"frame {job.frames[1].name!r} time_s")
    update: dict = {}
    if tr.source == "ephemeris":
        eph = read_job_ephemeris(job.resolve(tr.ephemeris), tr.ephemeris, times[[0, 2, 1]],  # the frames first
                                 [labels[k] for k in (0, 2, 1)], source=source)
        r, v = eph.state(times)
        if tr.ephemeris_frame == "inertial":
            from monostereo.orbit import fixed_from_inertial_state

            r, v = fixed_from_inertial_state(r, v, tr.epoch_s + times, job.planet.name)
    else:
        import datetime as dt

        from monostereo.orbit import Sgp4Orbit, seconds_since_j2000

        try:
            orbit = Sgp4Orbit(*tr.tle)
        except MonostereoError as exc:
            raise ConfigError(f"{source}: trajectory.tle: {exc}") from None
        epoch = _parse_utc(tr.epoch_utc)
        when = [epoch + dt.timedelta(seconds=float(t)) for t in times]
        try:
            r, v = orbit.fixed(when)
        except MonostereoError as exc:
            raise ConfigError(f"{source}: trajectory.tle propagated to epoch_utc {tr.epoch_utc} + time_s: {exc} "
                              f"(the TLE epoch is {orbit.epoch_utc.isoformat()})") from None
        update["epoch_s"] = seconds_since_j2000(epoch)
    sigma = 0.0 if tr.position_sigma_m is None else tr.position_sigma_m
    vec = lambda a: tuple(float(x) for x in a)  # noqa: E731
    update.update(s1_m=vec(r[0]), d_m=vec(r[1]), s2_m=vec(r[2]), times_s=vec(times),
                  velocities_m_s=(vec(v[0]), vec(v[1]), vec(v[2])), s1_sigma_m=sigma, d_sigma_m=sigma,
                  s2_sigma_m=sigma)
    digest = hashlib.sha256((job.digest + repr(sorted(update.items()))).encode()).hexdigest()
    return job.model_copy(update={"trajectory": tr.model_copy(update=update), "digest": digest})


_INTERNAL = ("base_dir", "digest")


def parse_reconstruct_job(data: dict, *, source: str = "job", base_dir: str | os.PathLike = ".") -> ReconstructJob:
    """Validate a job given as a dict (a parsed TOML file) and resolve its trajectory source.

    An ephemeris (read from ``base_dir``) or a TLE is evaluated here: the returned job's
    ``trajectory`` holds S1, D, S2, their times, sigmas and velocities.

    Raises
    ------
    ConfigError
        Naming every unknown, missing or bad key; an unreadable ephemeris or a time outside
        its span; a bad TLE or an SGP4 error code.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a job is a TOML table, got {type(data).__name__}")
    bad = [k for k in _INTERNAL if k in data]
    if bad:
        raise ConfigError(f"{source}: unknown key {bad[0]!r} (check its spelling and unit suffix)")
    frames = data.get("frames")
    if isinstance(frames, list) and len(frames) < 2:
        raise ConfigError(f"{source}: frames: a reconstruction needs at least 2 frames of one camera, the job has "
                          f"{len(frames)}: add [[frames]] tables (name, image, time_s)")
    digest = hashlib.sha256(repr(sorted(data.items(), key=lambda kv: kv[0])).encode()).hexdigest()
    try:
        job = ReconstructJob.model_validate({**data, "base_dir": str(base_dir), "digest": digest})
    except ValidationError as exc:
        raise config_error(exc, source) from None
    if job.trajectory.source in ("frames", "spice") or any(f.cube or f.isd for f in job.frames):
        from monostereo.io.sensor_job import resolve_sensor_frames

        return resolve_sensor_frames(job, source)
    return _resolve_trajectory(job, source)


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
