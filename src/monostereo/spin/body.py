"""A spinning body for simulation: a star-shaped surface, a real lunar albedo, an exact ray caster.

The surface is star-shaped about its centre c: in the direction of the unit vector u (shape
frame) it lies at the radius ``r(u)``, sampled on a regular latitude-longitude grid and
bilinear between the samples (longitude periodic); the albedo is a second grid of the same
kind. A ray is intersected with this surface by sphere tracing the signed radial offset
``g(p) = |p - c| - r(u(p))`` from the bounding sphere: each step is ``g / K`` with K a bound
of ``|grad g|`` (:attr:`SpinningBody.lipschitz`, so no step passes the surface), but never
less than a quarter of the finest radius-grid spacing (:attr:`SpinningBody.step`); the first
sign change is refined (regula falsi, Illinois, safeguarded by bisection) until the bracket or
``|g|`` is below 1e-12 of the radius. Only a grazing ray that enters and leaves the
surface within one minimum step is missed. Shading is Lambertian with the normal
``grad g / |grad g|`` (central differences), optionally with cast shadows. The body is drawn
by the project's one renderer, :func:`monostereo.simulate.render.render_surface` (the sample
rays of the project camera, distortion included; the sensor
:func:`~monostereo.simulate.render.digitise`), as the surface kind
:data:`~monostereo.simulate.raycast.STAR_SHAPED` of :mod:`monostereo.simulate.raycast`
(:attr:`SpinningBody.ray_surface`), where the tracing kernels live.

Convention:
    * Body frame = the lab frame at t = 0 (see :mod:`monostereo.geometry.rotating_body`),
      metres. The fixed camera at body angle a is rendered as the equivalent camera
      :func:`~monostereo.geometry.rotating_body.equivalent_pose` in the body frame; the sun,
      fixed in the lab, is turned into the body frame by ``R_k(-a)``.
    * Shape frame: ``u_body = R_body_from_shape @ u_shape``; latitude ``asin(u_shape_z)``
      in [-pi/2, pi/2] (rows, south to north, both poles included), longitude
      ``atan2(u_shape_y, u_shape_x)`` in [-pi, pi) (columns, periodic).
    * Radiance of a sample: ``albedo * max(0, n . sun)``; 0 where the ray misses the body
      (black sky) or the point is shadowed.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotating_body import SpinAxis, equivalent_pose
from monostereo.simulate.raycast import STAR_SHAPED, RaySurface, star_radius_many
from monostereo.simulate.render import NoiseModel, Rendering, cast_surface_rays, render_surface

__all__ = ["SpinningBody", "potato_body", "render_body", "cast_body_rays", "lunar_texture"]


@dataclass(frozen=True, eq=False)
class SpinningBody:
    """A star-shaped body: centre (m), shape-frame attitude, radius and albedo grids.

    Parameters
    ----------
    centre : (3,) array_like
        Centre c of the body in the body frame (m); every surface point is seen from c.
    R_body_from_shape : (3, 3) array_like
        Attitude of the shape frame in the body frame (active rotation).
    radius : (n_lat, n_lon) array_like
        Radius (m) at latitude ``-pi/2 + i pi / (n_lat - 1)`` and longitude
        ``-pi + j 2 pi / n_lon``; positive, finite; n_lat >= 3, n_lon >= 4.
    albedo : (m_lat, m_lon) array_like
        Albedo in [0, 1] on a grid of the same kind.

    Convention: module docstring (shape frame, latitude rows south to north).
    """

    centre: np.ndarray
    R_body_from_shape: np.ndarray
    radius: np.ndarray
    albedo: np.ndarray

    def __post_init__(self):
        c = np.asarray(self.centre, dtype=float)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise InputError(f"body centre = {self.centre!r}: expected 3 finite numbers (m)")
        R = np.asarray(self.R_body_from_shape, dtype=float)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)) or np.abs(R.T @ R - np.eye(3)).max() > 1e-9 or np.linalg.det(R) < 0:
            raise InputError("R_body_from_shape must be a finite 3x3 rotation matrix (orthonormal, det +1)")
        for name in ("radius", "albedo"):
            g = np.asarray(getattr(self, name), dtype=float)
            if g.ndim != 2 or g.shape[0] < 3 or g.shape[1] < 4 or not np.all(np.isfinite(g)):
                raise InputError(
                    f"body {name} grid has shape {g.shape}: expected a finite (n_lat >= 3, n_lon >= 4) array"
                )
            object.__setattr__(self, name, np.ascontiguousarray(g))
        if np.any(self.radius <= 0):
            raise InputError(f"body radius min = {self.radius.min():.4g} m: every radius must be positive")
        if np.any(self.albedo < 0) or np.any(self.albedo > 1):
            raise InputError(f"body albedo spans [{self.albedo.min():.3g}, {self.albedo.max():.3g}]: expected [0, 1]")
        object.__setattr__(self, "centre", c)
        object.__setattr__(self, "R_body_from_shape", np.ascontiguousarray(R))

    @property
    def max_radius(self) -> float:
        """Radius (m) of the bounding sphere about the centre."""
        return float(self.radius.max())

    @property
    def mean_radius(self) -> float:
        """Mean of the radius samples (m), weighted by cos(latitude)."""
        lat = np.linspace(-np.pi / 2, np.pi / 2, self.radius.shape[0])
        w = np.cos(lat)[:, None] * np.ones(self.radius.shape[1])
        return float((self.radius * w).sum() / w.sum())

    @property
    def step(self) -> float:
        """Marching step (m): a quarter of the finest radius-grid spacing at the smallest radius."""
        n_lat, n_lon = self.radius.shape
        return 0.25 * float(self.radius.min()) * min(math.pi / (n_lat - 1), 2 * math.pi / n_lon)

    @property
    def lipschitz(self) -> float:
        """A bound K of ``|grad g|`` (dimensionless), so that ``g / K`` never exceeds the distance
        to the surface: ``K = 1.25 sqrt(1 + (Lambda / r_min)^2)`` with Lambda the largest
        slope ``dr / d(angle)`` (m/rad) of the bilinear radius grid."""
        r = self.radius
        n_lat, n_lon = r.shape
        dlat, dlon = math.pi / (n_lat - 1), 2 * math.pi / n_lon
        coslat = np.cos(np.linspace(-np.pi / 2, np.pi / 2, n_lat))
        s_lat = np.abs(np.diff(r, axis=0)).max() / dlat
        dl = np.abs(np.roll(r, -1, axis=1) - r).max(axis=1) / dlon
        inner = coslat > 1e-12
        s_lon = float((dl[inner] / coslat[inner]).max()) if inner.any() else 0.0
        lam = math.hypot(s_lat, s_lon)
        return 1.25 * math.sqrt(1.0 + (lam / float(r.min())) ** 2)

    @functools.cached_property
    def ray_surface(self) -> RaySurface:
        """The body as the ray caster takes it (:data:`~monostereo.simulate.raycast.STAR_SHAPED`).
        Convention: body frame; the grid ``R_shape_from_body = R_body_from_shape.T``."""
        return RaySurface(STAR_SHAPED, np.array([*self.centre, self.max_radius, self.step, self.lipschitz]),
                          (self.radius, self.albedo, np.ascontiguousarray(self.R_body_from_shape.T), np.zeros((1, 1))))

    def radius_at(self, directions) -> np.ndarray:
        """Surface radius (m) in body-frame directions (..., 3) (any length, non-zero)."""
        d = np.asarray(directions, dtype=float)
        if d.shape[-1:] != (3,) or not np.all(np.isfinite(d)):
            raise InputError(f"directions have shape {d.shape}: expected finite (..., 3)")
        flat = d.reshape(-1, 3) @ self.R_body_from_shape  # shape-frame components
        out = np.empty(len(flat))
        star_radius_many(flat, self.radius, out)
        return out.reshape(d.shape[:-1])

    def surface_distance(self, xyz) -> np.ndarray:
        """Signed radial offset ``|p - c| - r(u(p))`` (m) of body-frame points (..., 3).

        Positive outside; for a point near the surface this is its height above the surface
        measured along the ray from the centre.
        """
        p = np.asarray(xyz, dtype=float)
        rel = p - self.centre
        return np.linalg.norm(rel, axis=-1) - self.radius_at(rel)


# ----------------------------------------------------------------------------- public API
def cast_body_rays(body: SpinningBody, origins, directions) -> np.ndarray:
    """Distance (m) along each ray (body frame) to its first surface point; NaN on a miss.

    Parameters
    ----------
    body : SpinningBody
    origins : (N, 3) or (3,) array_like
        Ray origins in the body frame (m).
    directions : (N, 3) array_like
        Ray directions (normalised here).

    Convention: body frame (module docstring); the hit point is ``origin + t * unit(direction)``.
    """
    if not isinstance(body, SpinningBody):
        raise InputError(f"body is a {type(body).__name__}: give a monostereo.spin.SpinningBody")
    return cast_surface_rays(body, origins, directions)[0]


def render_body(
    body: SpinningBody,
    camera: Camera,
    camera_pose: Pose,
    angle: float,
    axis: SpinAxis,
    *,
    samples: int = 4,
    sun_dir=None,
    shadows: bool = True,
    noise: NoiseModel | None = None,
    bit_depth: int = 8,
    seed: int | None = 0,
    body_rotation=None,
) -> Rendering:
    """Render the body, turned by ``angle`` (rad) about ``axis``, seen by the fixed camera.

    Parameters
    ----------
    body : SpinningBody
        The body in its body frame (= lab frame at angle 0).
    camera : Camera
        Needs ``pixel_pitch`` and ``image_size``; distortion is honoured.
    camera_pose : Pose
        The fixed camera in the lab frame (m; R_object_from_camera).
    angle : float
        The body's rotation (rad), right-handed about ``axis.direction``.
    axis : SpinAxis
        The rotation axis (lab frame, m).
    samples : int
        Samples per pixel, a perfect square (k x k box filter).
    sun_dir : (3,) array_like, optional
        Direction towards the sun in the LAB frame; default: from behind the camera, 12 deg
        above and 8 deg to the left of its optical axis (few cast shadows, so the features
        of the texture dominate those of moving shadow edges).
    shadows : bool
        Cast shadow rays.
    noise : NoiseModel, optional
        Sensor model (``None``: noise-free).
    bit_depth : {8, 16}
    seed : int or None
        Noise seed.
    body_rotation : (3, 3) array_like, optional
        A general attitude B (lab from body, about ``axis.point``) instead of the turn by
        ``angle`` about ``axis`` (then ignored), e.g. a precessing spin from
        :func:`monostereo.geometry.rotating_body.precessing_body_rotation`.

    Returns
    -------
    Rendering
        ``image``, ``radiance``, ``hit_fraction`` (share of each pixel's samples on the body).

    Convention: module docstring; the camera is rendered as
    ``equivalent_pose(camera_pose, angle, axis)`` in the body frame, the sun as
    ``R_k(-angle) sun_lab``; with ``body_rotation`` B: ``X_lab = O + B (X_b - O)``, the camera
    as ``equivalent_pose_from_body_rotation``, the sun as ``B^T sun_lab``.
    """
    if not isinstance(body, SpinningBody):
        raise InputError(f"body is a {type(body).__name__}: give a monostereo.spin.SpinningBody")
    if not isinstance(axis, SpinAxis):
        raise InputError(f"axis is a {type(axis).__name__}: give a monostereo.geometry.rotating_body.SpinAxis")
    # bit_depth is checked by render_surface, the one renderer
    if sun_dir is None:
        from monostereo.geometry.rotation import rx, ry

        sun = camera_pose.rotation @ (ry(math.radians(-8.0)) @ rx(math.radians(-12.0)) @ np.array([0.0, 0.0, 1.0]))
    else:
        sun = np.asarray(sun_dir, dtype=float)
        if sun.shape != (3,) or not np.all(np.isfinite(sun)) or np.linalg.norm(sun) == 0:
            raise InputError(f"sun_dir = {sun_dir!r}: give a non-zero 3-vector in the lab frame")
    sun = sun / np.linalg.norm(sun)
    if body_rotation is None:
        pose = equivalent_pose(camera_pose, float(angle), axis)
        sun_body = np.ascontiguousarray(axis.rotation(-float(angle)) @ sun)
    else:
        from monostereo.geometry.rotating_body import equivalent_pose_from_body_rotation

        pose = equivalent_pose_from_body_rotation(camera_pose, body_rotation, axis.point)
        sun_body = np.ascontiguousarray(np.asarray(body_rotation, dtype=float).T @ sun)
    return render_surface(body, camera, pose.rotation, pose.position, sun_body, samples=samples, shadows=shadows,
                          noise=noise, bit_depth=bit_depth, seed=seed)


def _unit_grid(n_lat: int, n_lon: int) -> np.ndarray:
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat)[:, None]
    lon = (-np.pi + 2 * np.pi * np.arange(n_lon) / n_lon)[None, :]
    return np.stack(np.broadcast_arrays(np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)), axis=-1)


def lunar_texture(n_lat: int, n_lon: int, *, source=None) -> np.ndarray:
    """An albedo grid (n_lat, n_lon) in [0.1, 0.9] from a real lunar image, tri-planar mapped.

    Each of the six faces of the cube (+-x, +-y, +-z of the shape frame) sees a different
    window of scikit-image's ``moon.png`` (or ``source``), projected along its axis; the
    faces blend with weights ``|u_axis|^4``, so the map is continuous everywhere (no seam,
    no pinching at the poles).

    >>> a = lunar_texture(19, 36)
    >>> a.shape, bool(0.1 <= a.min() and a.max() <= 0.9)
    ((19, 36), True)
    """
    from scipy.ndimage import map_coordinates

    from monostereo.simulate.terrain import moon_albedo

    if source is None:
        import skimage.data

        source = skimage.data.moon()
    img = moon_albedo(np.asarray(source).shape[:2], source=source)
    rows, cols = img.shape
    u = _unit_grid(n_lat, n_lon)
    w = np.abs(u) ** 4
    w /= w.sum(axis=-1, keepdims=True)
    out = np.zeros((n_lat, n_lon))
    # (centre col, centre row, half-size) of the window each face sees, in fractions of the image
    windows = {(0, 1): (0.30, 0.30, 0.28), (0, -1): (0.70, 0.70, 0.25), (1, 1): (0.70, 0.30, 0.27),
               (1, -1): (0.30, 0.72, 0.26), (2, 1): (0.50, 0.50, 0.30), (2, -1): (0.50, 0.25, 0.22)}
    for (ax, sign), (cx, cy, hs) in windows.items():
        a, b = [i for i in range(3) if i != ax]
        col = (cx + hs * sign * u[..., a]) * (cols - 1)
        row = (cy + hs * u[..., b]) * (rows - 1)
        val = map_coordinates(img, [row.ravel(), col.ravel()], order=1, mode="mirror").reshape(n_lat, n_lon)
        side = (np.sign(u[..., ax]) == sign) | (u[..., ax] == 0)
        out += np.where(side, w[..., ax] * val, 0.0)
    # where u_axis == 0 both faces of that axis contributed with weight 0: no double count
    return np.clip(out, 0.1, 0.9)


def potato_body(
    *,
    mean_radius: float = 0.5,
    axes=(1.0, 0.85, 0.72),
    roughness: float = 0.06,
    waves: int = 24,
    centre=(0.0, 0.0, 0.0),
    R_body_from_shape=None,
    n_lat: int = 181,
    n_lon: int = 360,
    albedo_shape=(361, 720),
    seed: int = 7,
) -> SpinningBody:
    """A potato-shaped body: a triaxial ellipsoid with smooth random relief, lunar albedo.

    ``r(u) = s * e(u) * (1 + sum_k A_k cos(f_k w_k . u + phi_k))``: e(u) the radius of the
    ellipsoid with semi-axes ``axes`` in direction u, random unit w_k, frequencies f_k in
    [2, 9] rad per unit, amplitudes ``roughness / sqrt(waves)``; s makes the cos-weighted
    mean radius ``mean_radius``. The relief is a function of the 3-D direction, so it is
    continuous at the poles.

    Parameters
    ----------
    mean_radius : float
        Mean radius (m).
    axes : (3,) floats
        Relative semi-axes of the ellipsoid (shape frame x, y, z).
    roughness : float
        RMS relative relief (dimensionless).
    waves : int
        Number of plane waves of the relief.
    centre : (3,) array_like
        Body centre in the body frame (m).
    R_body_from_shape : (3, 3) array_like, optional
        Shape frame attitude (default identity).
    n_lat, n_lon : int
        Radius grid.
    albedo_shape : (int, int)
        Albedo grid ``(m_lat, m_lon)``.
    seed : int
        Seed of the relief.

    Convention: module docstring.

    >>> b = potato_body(n_lat=31, n_lon=60, albedo_shape=(31, 60))
    >>> round(b.mean_radius, 9)
    0.5
    """
    if not (np.isfinite(mean_radius) and mean_radius > 0):
        raise InputError(f"mean_radius = {mean_radius!r} m: expected a positive length")
    ax = np.asarray(axes, dtype=float)
    if ax.shape != (3,) or np.any(~np.isfinite(ax)) or np.any(ax <= 0):
        raise InputError(f"axes = {axes!r}: expected 3 positive relative semi-axes")
    if not (0 <= roughness < 0.3):
        raise InputError(f"roughness = {roughness!r}: expected 0 <= roughness < 0.3 (relative RMS relief)")
    rng = np.random.default_rng(seed)
    u = _unit_grid(n_lat, n_lon)
    e = 1.0 / np.sqrt(((u / ax) ** 2).sum(axis=-1))
    w = rng.normal(size=(waves, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    f = rng.uniform(2.0, 9.0, waves)
    ph = rng.uniform(0, 2 * np.pi, waves)
    amp = roughness * math.sqrt(2.0 / max(waves, 1))
    relief = 1.0 + amp * np.cos(np.einsum("ijc,kc->ijk", u, w) * f + ph).sum(axis=-1)
    r = e * np.clip(relief, 0.5, None)
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat)
    wts = np.cos(lat)[:, None] * np.ones(n_lon)
    r *= mean_radius / ((r * wts).sum() / wts.sum())
    albedo = lunar_texture(*albedo_shape)
    R = np.eye(3) if R_body_from_shape is None else R_body_from_shape
    return SpinningBody(centre=centre, R_body_from_shape=R, radius=r, albedo=albedo)
