"""The planning study: a validated plan (pydantic) and the geometry it describes.

A plan is what a mission engineer knows before launch: the body, the orbit altitude, the
camera (focal length, pixel pitch, image size), the base between two frames (or the time
between them), the attitude law and the one-sigma errors of every measurement. From it
:func:`build_geometry` makes the stereo pair the error budget analyses:

* a circular orbit of radius ``r = R + H`` over a spherical body of radius R,
* two stations S1, S2 on the orbit whose chord is the base B (or ``n * dt`` apart in
  angle, ``n = sqrt(GM / r^3)``), the auxiliary point D at the middle time,
* the attitude (``velocity``: camera X along the velocity, camera Z away from the planet,
  so the tilt between the frames is the true turn of the velocity, the paper's case;
  ``nadir``: the same on a circular orbit; ``inertial``: both frames keep the attitude
  of the middle time, the normal case of photogrammetry),
* the point on the surface under the middle of the base and a regular grid of surface
  points over the overlap of the two frames.

Convention: the object frame is planet-centred, the orbit lies in its XZ plane, the
middle station is on +Z and the spacecraft moves along +X there. A station at orbit
angle psi (rad, from +Z towards +X) is ``r (sin psi, 0, cos psi)`` and, under the velocity
law, has ``R_object_from_camera = Ry(psi)`` (``Rx(omega) Ry(phi) Rz(kappa)`` with omega =
kappa = 0): a positive tilt psi2 - psi1 turns +X towards -Z as docs/conventions.md requires. The
*local frame* of a surface point is x along track, y cross track, z up (radial).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import ConfigDict, Field, ValidationError, model_validator

from monostereo.strict import StrictModel

from monostereo.errors import ConfigError, DegenerateGeometryError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, project
from monostereo.geometry.rotation import ry
from monostereo.units import KILOMETRE, MICROMETRE, MILLIMETRE

__all__ = ["PlanConfig", "PlanGeometry", "build_geometry", "load_plan", "local_frames", "ATTITUDE_LAWS", "METHODS"]

#: Attitude laws a plan may use.
ATTITUDE_LAWS = ("velocity", "nadir", "inertial")
#: Curve methods for the tilt (paper §2.3).
METHODS = ("parabola", "circle", "kepler")


class PlanConfig(StrictModel):
    """A planning study (units in the key names; defaults: a lunar mapping camera).

    Defaults and why
    ----------------
    * ``altitude_km = 100``: the mapping orbit of SELENE/Kaguya and Chandrayaan-2.
    * ``focal_length_mm = 100``, ``pixel_pitch_um = 7``, ``image_size_px = 4096``: a
      28.7 mm square frame, 16.3 deg field of view, 28.7 km footprint and 7 m ground
      sample distance at 100 km. (A 500 mm lens gives 1.4 m pixels but a 5.7 km frame:
      60 % overlap then allows only B/H = 0.023, and since sigma_Z ~ sqrt(2) H sigma_px /
      (q N) for an overlap fraction 1 - q, the height error in metres is the same; the
      shorter lens keeps B/H = 0.1 and a 10 km base, the chord of paper §2.6.)
    * ``base_km = 10``: 65 % overlap, B/H = 0.1, about 6 s between frames.
    * ``d_sigma_m = s1_sigma_m = s2_sigma_m = 0.01``: 1 cm per axis, the relative
      accuracy an inertial unit keeps over a few seconds (paper §2.6's example).
    * ``timing_sigma_s = 1e-5``: 10 us exposure time tags (1.6 cm along track at 1.6 km/s).
    * ``focal_sigma_um = 2`` (2e-5 of f, a stellar in-flight calibration),
      ``principal_point_sigma_um = 1`` (0.14 px), ``image_sigma_px = 0.3`` (image matching).
    * ``trials = 100000`` Monte Carlo trials, ``seed = 0``, ``grid = 9`` points per side of
      the overlap grid.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    planet: str = "moon"
    altitude_km: float = Field(100.0, gt=0)
    focal_length_mm: float = Field(100.0, gt=0)
    pixel_pitch_um: float = Field(7.0, gt=0)
    image_size_px: int = Field(4096, ge=16)
    base_km: float | None = Field(None, gt=0)
    time_between_frames_s: float | None = Field(None, gt=0)
    attitude: Literal["velocity", "nadir", "inertial"] = "velocity"
    method: Literal["auto", "parabola", "circle", "kepler"] = "auto"
    d_sigma_m: float = Field(0.01, ge=0)
    s1_sigma_m: float = Field(0.01, ge=0)
    s2_sigma_m: float = Field(0.01, ge=0)
    timing_sigma_s: float = Field(1e-5, ge=0)
    focal_sigma_um: float = Field(2.0, ge=0)
    principal_point_sigma_um: float = Field(1.0, ge=0)
    image_sigma_px: float = Field(0.3, ge=0)
    trials: int = Field(100_000, ge=0, le=10_000_000)  # 0 = analytic only; else >= 100 (checked below)
    seed: int = Field(0, ge=0)
    grid: int = Field(9, ge=1, le=101)

    @model_validator(mode="after")
    def _one_base(self):
        if 0 < self.trials < 100:
            raise ValueError(f"trials = {self.trials}: give 0 (analytic only) or at least 100 trials")
        if self.base_km is not None and self.time_between_frames_s is not None:
            raise ValueError(
                f"give base_km ({self.base_km}) or time_between_frames_s ({self.time_between_frames_s}), not both"
            )
        return self

    @property
    def effective_base_km(self) -> float | None:
        """``base_km``, or the default 10 km when neither base nor time is given."""
        if self.base_km is None and self.time_between_frames_s is None:
            return 10.0
        return self.base_km

    def updated(self, labels: dict | None = None, **changes) -> "PlanConfig":
        """A copy with ``changes`` applied and validated (None values are ignored).

        Giving ``base_km`` clears ``time_between_frames_s`` and vice versa. ``labels`` maps
        keys to the names shown in error messages (the CLI's flags).
        """
        changes = {k: v for k, v in changes.items() if v is not None}
        data = self.model_dump()
        if "base_km" in changes:
            data["time_between_frames_s"] = None
        if "time_between_frames_s" in changes:
            data["base_km"] = None
        data.update(changes)
        return validate_plan(data, source="options", labels=labels)


def validate_plan(data: dict, *, source: str = "plan", labels: dict | None = None) -> PlanConfig:
    """``PlanConfig`` from a dict; pydantic errors become one-line :class:`ConfigError`.

    ``labels`` maps keys to the names used in the message (e.g. ``--altitude-km``).
    """
    try:
        return PlanConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(p) for p in err["loc"]) or "plan"
        value = err.get("input")
        if labels and key in labels:
            key = labels[key]
        if not err["loc"]:  # a model-level check: its message names the values
            raise ConfigError(f"{source}: {err['msg'].removeprefix('Value error, ')}") from None
        if err["type"] == "extra_forbidden":
            known = ", ".join(PlanConfig.model_fields)
            raise ConfigError(f"{source}: unknown key {key!r}: the plan keys are {known}") from None
        raise ConfigError(f"{source}: {key} = {value!r}: {err['msg']}") from None


def load_plan(path: str | Path) -> PlanConfig:
    """Read a plan TOML file (flat keys of :class:`PlanConfig`; a ``[plan]`` table also works)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"plan file {str(path)!r} not found: check the path") from None
    except UnicodeDecodeError:
        raise ConfigError(f"plan file {str(path)!r} is not UTF-8 text: save it as UTF-8") from None
    except IsADirectoryError:
        raise ConfigError(f"plan file {str(path)!r} is a folder: give the plan's .toml file") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"plan file {str(path)!r} is not valid TOML: {exc}") from None
    if set(data) == {"plan"} and isinstance(data["plan"], dict):
        data = data["plan"]
    return validate_plan(data, source=str(path))


@dataclass(frozen=True)
class PlanGeometry:
    """The stereo pair of a plan, in SI units and the planet-centred object frame.

    Attributes
    ----------
    body : monostereo.planet.Body
    radius, orbit_radius : float
        Sphere radius R and orbit radius r = R + H (m).
    mean_motion : float
        n = sqrt(GM / r^3) (rad/s).
    theta : float
        True turn of the velocity between the frames = orbit angle between S1 and S2 (rad).
    base : float
        Chord |S2 - S1| (m).
    times : (3,) array
        Times of S1, D, S2 (s), 0 at D.
    s1, d, s2 : (3,) arrays
        Stations and the auxiliary point (m).
    velocities : (3, 3) array
        Velocities at S1, D, S2 (m/s), rows.
    camera : Camera
    poses : tuple of Pose
        The two frames.
    tilt : float
        The relative turn of camera 2 with respect to camera 1 about camera Y (rad):
        ``theta`` for the velocity/nadir laws, 0 for the inertial law.
    point : (3,) array
        The surface point under the middle of the base (m).
    grid : (M, 3) array
        Surface points over the overlap of the frames (m), the point first.
    grid_shape : (int, int)
        Cross-track x along-track counts of the regular grid before points outside either
        frame were dropped; ``grid_index`` (M, 2) gives each point's (row, col).
    attitude, method : str

    Convention: object frame planet-centred, orbit in XZ, middle station on +Z, motion
    along +X; R_object_from_camera = Ry(psi) for the velocity law.
    """

    body: object
    radius: float
    orbit_radius: float
    mean_motion: float
    theta: float
    base: float
    times: np.ndarray
    s1: np.ndarray
    d: np.ndarray
    s2: np.ndarray
    velocities: np.ndarray
    camera: Camera
    poses: tuple
    tilt: float
    point: np.ndarray
    grid: np.ndarray
    grid_shape: tuple
    grid_index: np.ndarray
    attitude: str
    method: str

    @property
    def altitude(self) -> float:
        """H = r - R (m)."""
        return self.orbit_radius - self.radius

    @property
    def gm(self) -> float:
        """GM of the body (m^3/s^2)."""
        return float(self.body.gm_m3_s2)


def _get_body(name: str):
    from monostereo.planet import get_body

    return get_body(name)


def _surface(radius: float, along, cross) -> np.ndarray:
    """Surface points at along-track angle ``along`` and cross-track angle ``cross`` (rad)."""
    a, b = np.asarray(along, float), np.asarray(cross, float)
    return radius * np.stack([np.sin(a) * np.cos(b), np.sin(b), np.cos(a) * np.cos(b)], axis=-1)


def _inside(xyz, poses, camera: Camera, margin: float = 0.0) -> np.ndarray:
    hx, hy = camera.frame_half_size
    ok = np.ones(xyz.shape[0], dtype=bool)
    for pose in poses:
        p_cam = pose.camera_from_object(xyz)
        front = p_cam[:, 2] < 0
        xy = project(xyz, pose, camera)
        ok &= front & (np.abs(xy[:, 0]) <= hx * (1 - margin)) & (np.abs(xy[:, 1]) <= hy * (1 - margin))
    return ok


def local_frames(points) -> np.ndarray:
    """Rotations ``R_local_from_object`` (N, 3, 3) of surface points of the plan geometry.

    Convention: rows are the local axes in object coordinates: x along track (the object
    +X made horizontal), y cross track (z cross x), z up (radial).
    """
    p = np.atleast_2d(np.asarray(points, dtype=float))
    up = p / np.linalg.norm(p, axis=-1, keepdims=True)
    ex = np.array([1.0, 0.0, 0.0])
    along = ex - (up @ ex)[:, None] * up
    along /= np.linalg.norm(along, axis=-1, keepdims=True)
    cross = np.cross(up, along)
    return np.stack([along, cross, up], axis=-2)


def build_geometry(plan: PlanConfig) -> PlanGeometry:
    """The stereo pair of ``plan`` (see the module docstring).

    Raises
    ------
    InputError
        If the base does not fit the orbit or the frames do not overlap.

    Convention: planet-centred object frame, orbit in XZ, motion along +X at the middle
    station, ``R_object_from_camera = Ry(psi)`` under the velocity law.
    """
    body = _get_body(plan.planet)
    radius = float(body.mean_radius_m)
    r = radius + plan.altitude_km * KILOMETRE
    n = math.sqrt(body.gm_m3_s2 / r**3)
    base_km = plan.effective_base_km
    if base_km is not None:
        base = base_km * KILOMETRE
        if base >= 2 * r:
            raise InputError(f"base_km = {base_km}: longer than the orbit's diameter {2 * r / KILOMETRE:.1f} km")
        theta = 2 * math.asin(base / (2 * r))
    else:
        theta = n * plan.time_between_frames_s
        if theta >= math.pi:
            raise InputError(
                f"time_between_frames_s = {plan.time_between_frames_s}: the stations are more than half an "
                f"orbit apart (period {2 * math.pi / n:.0f} s); use a shorter time"
            )
        base = 2 * r * math.sin(theta / 2)
    dt = theta / n
    psi = np.array([-theta / 2, 0.0, theta / 2])
    positions = r * np.stack([np.sin(psi), np.zeros(3), np.cos(psi)], axis=-1)
    velocities = r * n * np.stack([np.cos(psi), np.zeros(3), -np.sin(psi)], axis=-1)
    size = plan.image_size_px
    camera = Camera(plan.focal_length_mm * MILLIMETRE, pixel_pitch=plan.pixel_pitch_um * MICROMETRE, image_size=(size, size))
    if plan.attitude == "inertial":
        rotations = (ry(0.0), ry(0.0))
        tilt = 0.0
    else:  # velocity and nadir coincide on a circular orbit
        rotations = (ry(psi[0]), ry(psi[2]))
        tilt = theta
    poses = tuple(Pose(positions[i], rot) for i, rot in zip((0, 2), rotations))
    point = np.array([0.0, 0.0, radius])
    if not _inside(point[None], poses, camera)[0]:
        raise InputError(
            f"base {base / KILOMETRE:.3f} km: the point under the middle of the base is outside a frame "
            f"(footprint about {2 * camera.frame_half_size[0] * plan.altitude_km / camera.focal_length:.1f} km); "
            "shorten the base or the focal length"
        )
    # overlap extent along the two axes, then a regular grid inside it
    span = 4 * camera.frame_half_size[0] / camera.focal_length * plan.altitude_km * KILOMETRE / radius
    probe = np.linspace(-span, span, 2001)
    along_ok = probe[_inside(_surface(radius, probe, 0 * probe), poses, camera)]
    cross_ok = probe[_inside(_surface(radius, 0 * probe, probe), poses, camera)]
    if along_ok.size < 2 or cross_ok.size < 2:
        raise DegenerateGeometryError(f"base {base / KILOMETRE:.3f} km: the two frames hardly overlap; shorten the base")
    k = plan.grid
    shrink = 0.98
    if k == 1:
        a_vals, b_vals = np.zeros(1), np.zeros(1)
    else:
        a_vals = np.linspace(along_ok.min(), along_ok.max(), k) * shrink
        b_vals = np.linspace(cross_ok.min(), cross_ok.max(), k) * shrink
    bb, aa = np.meshgrid(b_vals, a_vals, indexing="ij")
    index = np.stack(np.meshgrid(np.arange(k), np.arange(k), indexing="ij"), axis=-1).reshape(-1, 2)
    pts = _surface(radius, aa.ravel(), bb.ravel())
    keep = _inside(pts, poses, camera) & (np.linalg.norm(pts - point, axis=1) > 1e-6 * radius)
    grid = np.vstack([point, pts[keep]])
    grid_index = np.vstack([[-1, -1], index[keep]])
    method = plan.method
    if method == "auto":
        # the most precise curve through D with the plan's sigmas (budget.readings); the plan's Monte
        # Carlo draws D without times (budget.montecarlo.tilt_batch), so the curves through D compete
        from monostereo.budget.readings import choose_tilt

        method = choose_tilt(positions[0], positions[1], positions[2], sigma_s1=plan.s1_sigma_m, sigma_d=plan.d_sigma_m,
                             sigma_s2=plan.s2_sigma_m).method
    return PlanGeometry(
        body=body, radius=radius, orbit_radius=r, mean_motion=n, theta=theta, base=base,
        times=np.array([-dt / 2, 0.0, dt / 2]), s1=positions[0], d=positions[1], s2=positions[2],
        velocities=velocities, camera=camera, poses=poses, tilt=tilt, point=point, grid=grid,
        grid_shape=(k, k), grid_index=grid_index, attitude=plan.attitude, method=method,
    )
