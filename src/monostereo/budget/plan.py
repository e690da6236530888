"""The planning study: a plan (SI) and the geometry it describes.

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
from dataclasses import dataclass, replace

import numpy as np

from monostereo.budget.analytic import ErrorSources
from monostereo.errors import DegenerateGeometryError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, project
from monostereo.geometry.rotation import ry
from monostereo.units import KILOMETRE

__all__ = ["Plan", "PlanGeometry", "build_geometry", "local_frames", "ATTITUDE_LAWS", "METHODS"]

#: Attitude laws a plan may use.
ATTITUDE_LAWS = ("velocity", "nadir", "inertial")
#: Curve methods for the tilt (paper §2.3).
METHODS = ("parabola", "circle", "kepler")


@dataclass(frozen=True)
class Plan:
    """A planning study in SI units: what :func:`build_geometry` and
    :func:`~monostereo.budget.study.plan_study` take.

    A plan file (``[planet]``, ``[orbit]``, ``[camera]``, ``[attitude]``, ``[trajectory]``,
    ``[errors]``, ``[study]``; units in the key names) is read into one by
    :func:`monostereo.io.plan_file.load_plan`, which also holds the defaults and why.

    Attributes
    ----------
    body : monostereo.planet.Body
    altitude : float
        Orbit altitude H over the body's mean sphere (m).
    camera : Camera
        The frame camera (with its pixel grid).
    base, time_between_frames : float or None
        Exactly one: the chord |S2 - S1| (m) or the time between the frames (s).
    attitude : {"velocity", "nadir", "inertial"}
    method : {"auto", "parabola", "circle", "kepler"}
        The tilt curve (``"auto"``: the most precise reading for the plan's sigmas).
    sources : ErrorSources
        One-sigma errors of every input (SI).
    trials : int
        Monte Carlo trials (0 = analytic only, else >= 100).
    seed : int
        Seed of the Monte Carlo.
    grid : int
        Points per side of the overlap grid (1..101).
    """

    body: object
    altitude: float
    camera: Camera
    base: float | None
    time_between_frames: float | None
    attitude: str
    method: str
    sources: ErrorSources
    trials: int
    seed: int
    grid: int

    def __post_init__(self):
        if (self.base is None) == (self.time_between_frames is None):
            raise InputError(f"base = {self.base!r} m, time_between_frames = {self.time_between_frames!r} s: "
                             "give exactly one of them")
        for name in ("altitude", "base", "time_between_frames"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise InputError(f"{name} = {v!r}: give a finite positive value (SI)")
        if self.attitude not in ATTITUDE_LAWS:
            raise InputError(f"attitude = {self.attitude!r}: choose one of {', '.join(ATTITUDE_LAWS)}")
        if self.method not in ("auto",) + METHODS:
            raise InputError(f"method = {self.method!r}: choose auto or one of {', '.join(METHODS)}")
        if not isinstance(self.sources, ErrorSources):
            raise InputError(f"sources is a {type(self.sources).__name__}: give an ErrorSources")
        if not (self.trials == 0 or 100 <= self.trials <= 10_000_000):
            raise InputError(f"trials = {self.trials}: give 0 (analytic only) or 100 to 10000000 trials")
        if not 1 <= self.grid <= 101:
            raise InputError(f"grid = {self.grid}: give 1 to 101 points per side")

    def with_(self, **changes) -> "Plan":
        """A copy with some fields changed; giving ``base`` clears ``time_between_frames`` and vice versa."""
        if changes.get("base") is not None:
            changes.setdefault("time_between_frames", None)
        if changes.get("time_between_frames") is not None:
            changes.setdefault("base", None)
        return replace(self, **changes)

    def summary(self) -> dict:
        """JSON-ready: the plan in SI units (``sources`` in m and s)."""
        cam = self.camera
        return {
            "planet": self.body.name,
            "altitude_m": self.altitude,
            "focal_length_m": cam.focal_length,
            "pixel_pitch_m": cam.pitch_m,
            "image_size_px": list(cam.image_size),
            "base_m": self.base,
            "time_between_frames_s": self.time_between_frames,
            "attitude": self.attitude,
            "method": self.method,
            "sources": self.sources.as_dict(),
            "trials": self.trials,
            "seed": self.seed,
            "grid": self.grid,
        }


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


def build_geometry(plan: Plan) -> PlanGeometry:
    """The stereo pair of ``plan`` (see the module docstring).

    Raises
    ------
    InputError
        If the base does not fit the orbit or the frames do not overlap.

    Convention: planet-centred object frame, orbit in XZ, motion along +X at the middle
    station, ``R_object_from_camera = Ry(psi)`` under the velocity law.
    """
    body = plan.body
    radius = float(body.mean_radius_m)
    r = radius + plan.altitude
    n = math.sqrt(body.gm_m3_s2 / r**3)
    if plan.base is not None:
        base = plan.base
        if base >= 2 * r:
            raise InputError(f"base {base / KILOMETRE:g} km: longer than the orbit's diameter {2 * r / KILOMETRE:.1f} km")
        theta = 2 * math.asin(base / (2 * r))
    else:
        theta = n * plan.time_between_frames
        if theta >= math.pi:
            raise InputError(
                f"time between the frames {plan.time_between_frames:g} s: the stations are more than half an "
                f"orbit apart (period {2 * math.pi / n:.0f} s); use a shorter time"
            )
        base = 2 * r * math.sin(theta / 2)
    dt = theta / n
    psi = np.array([-theta / 2, 0.0, theta / 2])
    positions = r * np.stack([np.sin(psi), np.zeros(3), np.cos(psi)], axis=-1)
    velocities = r * n * np.stack([np.cos(psi), np.zeros(3), -np.sin(psi)], axis=-1)
    camera = plan.camera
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
            f"(footprint about {2 * camera.frame_half_size[0] * plan.altitude / camera.focal_length / KILOMETRE:.1f} km); "
            "shorten the base or the focal length"
        )
    # overlap extent along the two axes, then a regular grid inside it
    # (in the order of the original km form: the probe, and so the grid, to the last bit)
    span = 4 * camera.frame_half_size[0] / camera.focal_length * (plan.altitude / KILOMETRE) * KILOMETRE / radius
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

        method = choose_tilt(positions[0], positions[1], positions[2], sigma_s1=plan.sources.s1, sigma_d=plan.sources.d,
                             sigma_s2=plan.sources.s2).method
    return PlanGeometry(
        body=body, radius=radius, orbit_radius=r, mean_motion=n, theta=theta, base=base,
        times=np.array([-dt / 2, 0.0, dt / 2]), s1=positions[0], d=positions[1], s2=positions[2],
        velocities=velocities, camera=camera, poses=poses, tilt=tilt, point=point, grid=grid,
        grid_shape=(k, k), grid_index=grid_index, attitude=plan.attitude, method=method,
    )
