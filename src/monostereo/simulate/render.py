"""Ray-casting renderer for the project camera: a :class:`~monostereo.simulate.terrain.Terrain`,
or any :class:`Surface` (a spinning body: :func:`monostereo.spin.body.render_body`).

The one sample loop of the project is :func:`render_surface` over the kernels of
:mod:`monostereo.simulate.raycast` (the surface passed as arrays, so the kernels are cached).
For a terrain, every sample ray comes from :meth:`Camera.ray_from_photo` (lens distortion removed exactly)
and ``pose.rotation``; it is intersected EXACTLY with the bilinear height field: a 2-D DDA
walks the grid cells the ray crosses inside the terrain's height range, and in each cell
whose height bounds the ray's z span overlaps, the quadratic of the ray against the bilinear
patch is solved. Shading is Lambertian with the patch normal, optionally with cast shadows
(a second ray towards the sun); the image sensor adds photon (Poisson) and read noise and
saturates at its full well.

Convention:
    * Object frame of the pose = body-fixed frame of the terrain's product frame;
      ``local = R_fixed_from_local.T @ (fixed - origin_fixed)``.
    * Rays: ``d_object = R_object_from_camera @ ray_from_photo(xy)``; the camera looks along -Z.
    * Pixel (col, row) from :meth:`Camera.photo_from_pixel`; the ``k x k`` samples of a pixel
      sit at offsets ``(s + 0.5) / k - 0.5`` pixel (s = 0..k-1) from its centre.
    * Radiance of a sample: ``albedo * max(0, n . sun)`` (0 when shadowed or when the ray
      misses the terrain); the pixel value is the mean over its samples.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from monostereo.geometry.checks import check_pose
from monostereo.errors import InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.simulate.raycast import RaySurface, cast_kernel, render_kernel
from monostereo.simulate.terrain import Terrain

__all__ = ["render", "render_surface", "Surface", "Rendering", "NoiseModel", "NOISELESS", "cast_rays",
           "cast_surface_rays", "camera_rays", "digitise"]


@dataclass(frozen=True)
class NoiseModel:
    """Image sensor: electrons per unit radiance, full well, read noise (all in electrons).

    Parameters
    ----------
    signal_e : float
        Mean electrons collected from a sample of radiance 1 (albedo 1, sun at normal
        incidence) during the exposure.
    full_well_e : float
        Saturation (electrons); it maps to the top digital number ``2**bit_depth - 1``.
    read_noise_e : float
        Standard deviation of the Gaussian read noise (electrons).
    photon_noise : bool
        Draw the electrons from a Poisson law (shot noise); ``False`` uses the mean.
    """

    signal_e: float = 15000.0
    full_well_e: float = 20000.0
    read_noise_e: float = 15.0
    photon_noise: bool = True

    def __post_init__(self):
        for name in ("signal_e", "full_well_e"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"noise {name} = {v!r}: expected a positive number of electrons")
        if not (np.isfinite(self.read_noise_e) and self.read_noise_e >= 0):
            raise InputError(f"noise read_noise_e = {self.read_noise_e!r}: expected >= 0 electrons")


#: A sensor without noise: same gain as the default :class:`NoiseModel`.
NOISELESS = NoiseModel(photon_noise=False, read_noise_e=0.0)


@dataclass(frozen=True, eq=False)
class Rendering:
    """The output of :func:`render`.

    Attributes
    ----------
    image : (H, W) uint8 or uint16
        Digital numbers, row 0 at the top.
    radiance : (H, W) float64
        Noise-free mean radiance of the pixel samples (albedo x cos incidence).
    hit_fraction : (H, W) float64
        Share of the pixel's samples whose ray hit the terrain.
    steps : (H, W) int32
        Most grid cells one of the pixel's primary rays walked (a cost and occlusion measure).
    rays : int
        Primary rays cast.
    seconds : float
        Wall time of the ray casting (s), ray generation included.
    """

    image: np.ndarray
    radiance: np.ndarray
    hit_fraction: np.ndarray
    steps: np.ndarray
    rays: int
    seconds: float

    @property
    def hit(self) -> np.ndarray:
        """Pixels whose every sample hit the terrain (bool (H, W))."""
        return self.hit_fraction >= 1.0

    @property
    def rays_per_second(self) -> float:
        """Primary rays per second of wall time."""
        return self.rays / self.seconds if self.seconds > 0 else math.inf


# --------------------------------------------------------------------------- the surface protocol
@runtime_checkable
class Surface(Protocol):
    """What the renderer needs of a surface: its :class:`~monostereo.simulate.raycast.RaySurface`.

    Implemented by :class:`~monostereo.simulate.terrain.Terrain` (a height field in its product
    frame) and :class:`monostereo.spin.body.SpinningBody` (a star-shaped body in its body frame).
    """

    @property
    def ray_surface(self) -> RaySurface: ...


def _ray_surface(surface) -> RaySurface:
    rs = getattr(surface, "ray_surface", None) if not isinstance(surface, RaySurface) else surface
    if not isinstance(rs, RaySurface):
        raise InputError(f"surface is a {type(surface).__name__}: give a Terrain, a SpinningBody or a RaySurface")
    return rs


def cast_surface_rays(surface, origins, directions) -> tuple[np.ndarray, np.ndarray]:
    """Exact first intersections of rays with a surface, in the surface's frame.

    Parameters
    ----------
    surface : Surface or RaySurface
    origins : (N, 3) or (3,) array
        Ray origins (m, surface frame).
    directions : (N, 3) array
        Directions (surface frame), normalised here; ``t`` is then a distance (m).

    Returns
    -------
    t : (N,) float
        Distance (m) from the origin to the first hit; NaN when the ray misses.
    steps : (N,) int32
        Grid cells walked (height field; 0 for a star-shaped surface).

    Convention: the surface's frame (:mod:`monostereo.simulate.raycast`).
    """
    rs = _ray_surface(surface)
    d = np.asarray(directions, dtype=float)
    if d.ndim not in (1, 2) or d.shape[-1] != 3:
        raise InputError(f"directions have shape {d.shape}: expected finite (N, 3)")
    d = d.reshape(-1, 3)
    o = np.broadcast_to(np.asarray(origins, dtype=float), d.shape)
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(o))):
        raise InputError("ray origins/directions contain NaN or inf")
    n = np.linalg.norm(d, axis=1, keepdims=True)
    if np.any(n == 0):
        raise InputError("a ray direction is zero: give non-zero directions")
    d = np.ascontiguousarray(d / n)
    o = np.array(o, dtype=float, order="C")  # writable copies: one kernel specialisation for every caller
    t = np.empty(len(d))
    steps = np.empty(len(d), dtype=np.int32)
    cast_kernel(o, d, rs.kind, rs.params, *rs.grids, t, steps)
    t[t < 0] = np.nan
    return t, steps


def cast_rays(terrain: Terrain, origins_local, directions_local) -> tuple[np.ndarray, np.ndarray]:
    """Exact first intersections of rays with the terrain, in the product frame.

    Parameters
    ----------
    terrain : Terrain
    origins_local : (N, 3) or (3,) array
        Ray origins (m, product frame).
    directions_local : (N, 3) array
        Directions (product frame), normalised here; ``t`` is then a distance (m).

    Returns
    -------
    t : (N,) float
        Distance (m) from the origin to the first hit; NaN when the ray misses the terrain
        (or enters the grid below the surface, through a side wall).
    steps : (N,) int32
        Grid cells walked.

    Convention: product frame x east, y north, z up.
    """
    if not isinstance(terrain, Terrain):
        raise InputError(f"terrain is a {type(terrain).__name__}: give a monostereo.simulate.Terrain")
    return cast_surface_rays(terrain, origins_local, directions_local)


def _check_samples(samples: int) -> int:
    k = int(round(math.sqrt(samples))) if samples >= 1 else 0
    if not isinstance(samples, (int, np.integer)) or k * k != samples:
        raise InputError(f"samples = {samples!r} per pixel: give a perfect square (1, 4, 9, 16) for a k x k grid")
    return k


@functools.lru_cache(maxsize=2)
def _camera_rays_cached(camera: Camera, k: int) -> np.ndarray:
    w, h = camera.image_size
    off = (np.arange(k) + 0.5) / k - 0.5
    rows = np.arange(h, dtype=float)
    cols = np.arange(w, dtype=float)
    # order: row, col, sub-row, sub-col -> each pixel's k*k samples are contiguous
    rr = rows[:, None, None, None] + off[None, None, :, None]
    cc = cols[None, :, None, None] + off[None, None, None, :]
    rr, cc = np.broadcast_arrays(rr, cc)
    out = np.empty((h * w * k * k, 3))
    colrow = np.stack([cc.reshape(-1), rr.reshape(-1)], axis=-1)
    chunk = 1 << 20
    for a in range(0, len(colrow), chunk):
        out[a:a + chunk] = camera.ray_from_photo(camera.photo_from_pixel(colrow[a:a + chunk]))
    out.setflags(write=False)
    return out


def camera_rays(camera: Camera, samples: int = 1) -> np.ndarray:
    """Unit sample-ray directions in the camera frame, ``(H * W * samples, 3)``.

    Pixel-major (row, col, sub-row, sub-col). Built with :meth:`Camera.photo_from_pixel`
    and :meth:`Camera.ray_from_photo` (distortion removed) and cached for the last two
    (camera, samples) pairs, since they do not depend on the pose.

    Convention: camera frame x right, y up, looking along -Z.
    """
    if camera.image_size is None or camera.pixel_pitch is None:
        raise InputError("rendering needs Camera(..., pixel_pitch=..., image_size=(width, height))")
    return _camera_rays_cached(camera, _check_samples(samples))


def render(
    terrain: Terrain,
    camera: Camera,
    pose: Pose,
    *,
    samples: int = 4,
    shadows: bool = False,
    sun_dir=(0.0, 0.0, 1.0),
    noise: NoiseModel | None = None,
    bit_depth: int = 8,
    seed: int | None = 0,
) -> Rendering:
    """Render one frame of the terrain seen by ``camera`` at ``pose``.

    Parameters
    ----------
    terrain : Terrain
    camera : Camera
        Needs ``pixel_pitch`` and ``image_size``; distortion is honoured.
    pose : Pose
        Projection centre (m) and R_object_from_camera in the body-fixed frame.
    samples : int
        Samples per pixel, a perfect square (k x k regular grid, box-filter anti-aliasing).
    shadows : bool
        Cast a second ray to the sun from every lit sample.
    sun_dir : (3,) array
        Direction towards the sun in the product frame (see :func:`sun_direction`).
    noise : NoiseModel, optional
        Sensor model; ``None`` renders noise-free with the default gain.
    bit_depth : {8, 16}
        Output ``uint8`` or ``uint16``.
    seed : int or None
        Seed of the noise generator.

    Returns
    -------
    Rendering

    Convention: pose in the body-fixed frame; rays d = R_object_from_camera @ ray_from_photo.
    """
    if not isinstance(terrain, Terrain):
        raise InputError(f"terrain is a {type(terrain).__name__}: give a monostereo.simulate.Terrain")
    check_pose(pose)
    if bit_depth not in (8, 16):
        raise InputError(f"bit_depth = {bit_depth!r}: give 8 or 16")
    sun = np.asarray(sun_dir, dtype=float)
    if sun.shape != (3,) or not np.all(np.isfinite(sun)) or np.linalg.norm(sun) == 0:
        raise InputError(f"sun_dir = {sun_dir!r}: give a non-zero 3-vector in the product frame")
    sun = sun / np.linalg.norm(sun)
    R_fl = terrain.R_fixed_from_local
    return render_surface(terrain, camera, R_fl.T @ pose.rotation, R_fl.T @ (pose.position - terrain.origin_fixed), sun,
                          samples=samples, shadows=shadows, noise=noise, bit_depth=bit_depth, seed=seed)


def render_surface(
    surface,
    camera: Camera,
    R_surface_from_camera,
    centre,
    sun_dir,
    *,
    samples: int = 4,
    shadows: bool = False,
    noise: NoiseModel | None = None,
    bit_depth: int = 8,
    seed: int | None = 0,
) -> Rendering:
    """Render any :class:`Surface` seen by ``camera``: the one sample loop of the project.

    Parameters
    ----------
    surface : Surface or RaySurface
        A Terrain, a SpinningBody, or their :class:`~monostereo.simulate.raycast.RaySurface`.
    camera : Camera
        Needs ``pixel_pitch`` and ``image_size``; distortion is honoured.
    R_surface_from_camera : (3, 3) array
        The camera's attitude in the surface's frame.
    centre : (3,) array
        Projection centre in the surface's frame (m).
    sun_dir : (3,) array
        Unit vector towards the sun in the surface's frame (not normalised here).
    samples, shadows, noise, bit_depth, seed
        As in :func:`render`.

    Returns
    -------
    Rendering

    Convention: rays ``d = R_surface_from_camera @ ray_from_photo(xy)`` in the surface's frame.
    """
    rs = _ray_surface(surface)
    if bit_depth not in (8, 16):
        raise InputError(f"bit_depth = {bit_depth!r}: give 8 or 16")
    start = time.perf_counter()
    dirs = camera_rays(camera, samples)
    w, h = camera.image_size
    rad = np.empty(w * h)
    hit = np.empty(w * h)
    steps = np.empty(w * h, dtype=np.int32)
    # writable C copies of the small arrays (a read-only pose array would compile a second specialisation)
    render_kernel(dirs, int(samples), np.array(R_surface_from_camera, dtype=float, order="C"),
                  np.array(centre, dtype=float, order="C"), rs.kind, rs.params, *rs.grids,
                  np.array(sun_dir, dtype=float, order="C"), bool(shadows), rad, hit, steps)
    seconds = time.perf_counter() - start
    rad = rad.reshape(h, w)
    image = digitise(rad, noise=noise, bit_depth=bit_depth, seed=seed)
    return Rendering(image, rad, hit.reshape(h, w), steps.reshape(h, w), w * h * int(samples), seconds)


def digitise(radiance, *, noise: NoiseModel | None, bit_depth: int = 8, seed: int | None = 0) -> np.ndarray:
    """Radiance -> digital numbers through the sensor model.

    ``electrons = radiance * signal_e`` (Poisson if ``photon_noise``) + N(0, read_noise_e),
    clipped to [0, full_well_e]; ``DN = round(electrons / full_well_e * (2**bit_depth - 1))``.
    """
    model = NOISELESS if noise is None else noise
    rng = np.random.default_rng(seed)
    mean = np.asarray(radiance, dtype=float) * model.signal_e
    e = rng.poisson(mean).astype(float) if (noise is not None and model.photon_noise) else mean
    if noise is not None and model.read_noise_e > 0:
        e = e + rng.normal(0.0, model.read_noise_e, size=e.shape)
    top = (1 << bit_depth) - 1
    dn = np.rint(np.clip(e, 0.0, model.full_well_e) / model.full_well_e * top)
    return dn.astype(np.uint8 if bit_depth == 8 else np.uint16)
