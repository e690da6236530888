"""Ray-casting renderer of a :class:`~monostereo.simulate.terrain.Terrain` for the project camera.

Every sample ray comes from :meth:`Camera.ray_from_photo` (lens distortion removed exactly)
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

import numba
import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.simulate.terrain import Terrain

__all__ = ["render", "Rendering", "NoiseModel", "NOISELESS", "cast_rays", "camera_rays", "digitise"]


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


# --------------------------------------------------------------------------- kernels
#: Cells per side of the coarse blocks of the two-level DDA (their min/max heights let rays
#: skip whole blocks they pass above or below).
BLOCK = 8


def _block_bounds(hts: np.ndarray, block: int = BLOCK) -> tuple[np.ndarray, np.ndarray]:
    """Min and max sample height of every block of ``block`` x ``block`` cells (shared edges included)."""
    rows, cols = hts.shape
    nby = -(-(rows - 1) // block)
    nbx = -(-(cols - 1) // block)
    pad = np.pad(hts, ((0, nby * block + 1 - rows), (0, nbx * block + 1 - cols)), mode="edge")
    core = pad[:-1, :-1].reshape(nby, block, nbx, block)
    # a block's samples: its cells' corners, i.e. rows/cols [b*block, (b+1)*block] inclusive
    edge_r = pad[block::block, :-1].reshape(nby, 1, nbx, block)
    edge_c = pad[:-1, block::block].reshape(nby, block, nbx, 1)
    corner = pad[block::block, block::block].reshape(nby, 1, nbx, 1)
    bmax = np.maximum.reduce([core.max(axis=(1, 3)), edge_r.max(axis=(1, 3)), edge_c.max(axis=(1, 3)),
                              corner.max(axis=(1, 3))])
    bmin = np.minimum.reduce([core.min(axis=(1, 3)), edge_r.min(axis=(1, 3)), edge_c.min(axis=(1, 3)),
                              corner.min(axis=(1, 3))])
    return np.ascontiguousarray(bmin), np.ascontiguousarray(bmax)


#: Height slack (m) of the z-range tests, so that a ray touching a sample exactly is tested.
_Z_SLACK = 1e-6


@numba.njit(cache=True, nogil=True)
def _height(hts, gx, gy):
    """Bilinear height at grid coordinates (gx, gy) (cell units), clamped to the grid."""
    rows, cols = hts.shape
    ci = min(max(int(math.floor(gx)), 0), cols - 2)
    cj = min(max(int(math.floor(gy)), 0), rows - 2)
    u = min(max(gx - ci, 0.0), 1.0)
    v = min(max(gy - cj, 0.0), 1.0)
    return (hts[cj, ci] * (1.0 - u) * (1.0 - v) + hts[cj, ci + 1] * u * (1.0 - v)
            + hts[cj + 1, ci] * (1.0 - u) * v + hts[cj + 1, ci + 1] * u * v)


@numba.njit(cache=True, nogil=True)
def _patch_root(hts, ci, cj, gox, goy, gdx, gdy, oz, dz, tin, tout):
    """First t in [tin, tout] where the ray meets the bilinear patch of cell (ci, cj); -1 if none.

    Returns (t, below) with below True when the ray is already under the patch at tin (it
    crossed the surface within a rounding error of the cell boundary; the hit is tin); -2
    when the ray's z span misses the cell's height range (the cell was not tested).
    """
    h00 = hts[cj, ci]
    h10 = hts[cj, ci + 1]
    h01 = hts[cj + 1, ci]
    h11 = hts[cj + 1, ci + 1]
    zin = oz + dz * tin
    zout = oz + dz * tout
    cmin = min(min(h00, h10), min(h01, h11)) - _Z_SLACK
    cmax = max(max(h00, h10), max(h01, h11)) + _Z_SLACK
    if min(zin, zout) > cmax or max(zin, zout) < cmin:
        return -2.0, False  # no overlap in z: not tested
    # bilinear patch h00 + b u + c v + e u v in cell units, ray from the entry point
    u0 = gox + gdx * tin - ci
    v0 = goy + gdy * tin - cj
    b = h10 - h00
    c = h01 - h00
    e = h00 - h10 - h01 + h11
    k0 = h00 + b * u0 + c * v0 + e * u0 * v0
    k1 = b * gdx + c * gdy + e * (u0 * gdy + v0 * gdx)
    cc = zin - k0
    bb = dz - k1
    aa = -e * gdx * gdy
    length = tout - tin
    if cc < 0.0:
        return tin, True
    if cc == 0.0:
        return tin, False
    # a root a rounding error past the cell's exit still counts: a ray that only touches the
    # surface on a cell edge (a crease of the bilinear surface) must not slip through it
    lim = length + 1e-9 * (abs(tin) + length) + 1e-12
    if abs(aa) * length * length <= 1e-12 * (abs(bb) * length + cc):
        if bb < 0.0:
            r = -cc / bb
            if r <= lim:
                return tin + r, False
        return -1.0, False
    disc = bb * bb - 4.0 * aa * cc
    if disc < 0.0:
        return -1.0, False
    sq = math.sqrt(disc)
    q = -0.5 * (bb + sq) if bb >= 0.0 else -0.5 * (bb - sq)
    r1 = q / aa
    r2 = cc / q if q != 0.0 else -1.0
    if r1 > r2:
        r1, r2 = r2, r1
    if 0.0 <= r1 <= lim:
        return tin + r1, False
    if 0.0 <= r2 <= lim:
        return tin + r2, False
    return -1.0, False


@numba.njit(cache=True, nogil=True)
def _dda_setup(g0, gd, cell):
    """Step, next boundary t and boundary spacing in t of a 1-D DDA (cell units)."""
    if gd > 0.0:
        return 1, (cell + 1 - g0) / gd, 1.0 / gd
    if gd < 0.0:
        return -1, (cell - g0) / gd, -1.0 / gd
    return 0, 1e300, 1e300


@numba.njit(cache=True, nogil=True)
def _intersect(ox, oy, oz, dx, dy, dz, hts, bmin, bmax, block, x0, y0, spacing, zmin, zmax, tmin):
    """First hit of the ray o + t d (t >= tmin, m) with the bilinear surface (two-level DDA).

    Returns (t, steps); t = -1 when the ray misses, or enters the grid box under the surface
    (through a side wall, or from a start under the terrain). ``steps`` counts the fine
    cells visited.
    """
    rows, cols = hts.shape
    inv = 1.0 / spacing
    gox = (ox - x0) * inv
    goy = (oy - y0) * inv
    gdx = dx * inv
    gdy = dy * inv
    t0 = tmin
    t1 = 1e300
    if dz < 0.0:
        ta = (zmax - oz) / dz
        tb = (zmin - oz) / dz
    elif dz > 0.0:
        ta = (zmin - oz) / dz
        tb = (zmax - oz) / dz
    else:
        if oz < zmin or oz > zmax:
            return -1.0, 0
        ta = -1e300
        tb = 1e300
    t0 = max(t0, ta)
    t1 = min(t1, tb)
    xmax = cols - 1.0
    ymax = rows - 1.0
    if gdx != 0.0:
        ta = (0.0 - gox) / gdx
        tb = (xmax - gox) / gdx
        if ta > tb:
            ta, tb = tb, ta
        t0 = max(t0, ta)
        t1 = min(t1, tb)
    elif gox < 0.0 or gox > xmax:
        return -1.0, 0
    if gdy != 0.0:
        ta = (0.0 - goy) / gdy
        tb = (ymax - goy) / gdy
        if ta > tb:
            ta, tb = tb, ta
        t0 = max(t0, ta)
        t1 = min(t1, tb)
    elif goy < 0.0 or goy > ymax:
        return -1.0, 0
    if t0 > t1:
        # a ray through the very edge or corner of the grid box: t0 and t1 agree to rounding
        if t0 - t1 > 1e-12 * (abs(t0) + abs(t1)) + 1e-12:
            return -1.0, 0
        t1 = t0
    # a ray that enters the grid box under the surface comes through a side wall (or starts
    # under the terrain): a miss
    z0 = oz + dz * t0
    if z0 < _height(hts, gox + gdx * t0, goy + gdy * t0) - _Z_SLACK:
        return -1.0, 0
    nby, nbx = bmax.shape
    fb = float(block)
    # coarse walk over blocks (block units)
    bi = min(max(int(math.floor((gox + gdx * t0) / fb)), 0), nbx - 1)
    bj = min(max(int(math.floor((goy + gdy * t0) / fb)), 0), nby - 1)
    sbx, tbx, dbx = _dda_setup(gox / fb, gdx / fb, bi)
    sby, tby, dby = _dda_setup(goy / fb, gdy / fb, bj)
    tb_in = t0
    steps = 0
    while True:
        tb_out = min(tbx, tby, t1)
        zin = oz + dz * tb_in
        zout = oz + dz * tb_out
        if min(zin, zout) <= bmax[bj, bi] + _Z_SLACK and max(zin, zout) >= bmin[bj, bi] - _Z_SLACK:
            # fine walk over the block's cells from tb_in to tb_out
            lo_i = bi * block
            hi_i = min(lo_i + block, cols - 1) - 1
            lo_j = bj * block
            hi_j = min(lo_j + block, rows - 1) - 1
            ci = min(max(int(math.floor(gox + gdx * tb_in)), lo_i), hi_i)
            cj = min(max(int(math.floor(goy + gdy * tb_in)), lo_j), hi_j)
            sx, tnx, tdx = _dda_setup(gox, gdx, ci)
            sy, tny, tdy = _dda_setup(goy, gdy, cj)
            tin = tb_in
            while True:
                steps += 1
                tout = min(tnx, tny, tb_out)
                t, _below = _patch_root(hts, ci, cj, gox, goy, gdx, gdy, oz, dz, tin, tout)
                if t >= 0.0:
                    return t, steps
                if tout >= tb_out:
                    break
                if tnx <= tny:
                    ci += sx
                    tin = tnx
                    tnx += tdx
                    if ci < lo_i or ci > hi_i:
                        break
                else:
                    cj += sy
                    tin = tny
                    tny += tdy
                    if cj < lo_j or cj > hi_j:
                        break
        if tb_out >= t1:
            return -1.0, steps
        if tbx <= tby:
            bi += sbx
            tb_in = tbx
            tbx += dbx
            if bi < 0 or bi > nbx - 1:
                return -1.0, steps
        else:
            bj += sby
            tb_in = tby
            tby += dby
            if bj < 0 or bj > nby - 1:
                return -1.0, steps


@numba.njit(cache=True, nogil=True)
def _shade(px, py, pz, hts, bmin, bmax, block, alb, x0, y0, spacing, zmin, zmax, sun, shadows):
    """Radiance albedo * max(0, n . sun) at a surface point (local m), with cast shadows."""
    rows, cols = hts.shape
    gx = (px - x0) / spacing
    gy = (py - y0) / spacing
    ci = min(max(int(math.floor(gx)), 0), cols - 2)
    cj = min(max(int(math.floor(gy)), 0), rows - 2)
    u = min(max(gx - ci, 0.0), 1.0)
    v = min(max(gy - cj, 0.0), 1.0)
    h00 = hts[cj, ci]
    h10 = hts[cj, ci + 1]
    h01 = hts[cj + 1, ci]
    h11 = hts[cj + 1, ci + 1]
    e = h00 - h10 - h01 + h11
    hx = (h10 - h00 + e * v) / spacing
    hy = (h01 - h00 + e * u) / spacing
    norm = math.sqrt(hx * hx + hy * hy + 1.0)
    cosi = (-hx * sun[0] - hy * sun[1] + sun[2]) / norm
    if cosi <= 0.0:
        return 0.0
    a = (
        alb[cj, ci] * (1.0 - u) * (1.0 - v)
        + alb[cj, ci + 1] * u * (1.0 - v)
        + alb[cj + 1, ci] * (1.0 - u) * v
        + alb[cj + 1, ci + 1] * u * v
    )
    if shadows:
        eps = 1e-4 * spacing
        t, _ = _intersect(px, py, pz + eps, sun[0], sun[1], sun[2], hts, bmin, bmax, block, x0, y0, spacing,
                          zmin, zmax, eps)
        if t >= 0.0:
            return 0.0
    return a * cosi


@numba.njit(parallel=True, cache=True)
def _render_kernel(dirs_cam, nsamp, R, origin, hts, bmin, bmax, block, alb, x0, y0, spacing, zmin, zmax, sun, shadows,
                   out_rad, out_hit, out_steps):
    npix = out_rad.shape[0]
    ox = origin[0]
    oy = origin[1]
    oz = origin[2]
    for p in numba.prange(npix):
        acc = 0.0
        hits = 0
        smax = 0
        for s in range(nsamp):
            k = p * nsamp + s
            cx = dirs_cam[k, 0]
            cy = dirs_cam[k, 1]
            cz = dirs_cam[k, 2]
            dx = R[0, 0] * cx + R[0, 1] * cy + R[0, 2] * cz
            dy = R[1, 0] * cx + R[1, 1] * cy + R[1, 2] * cz
            dz = R[2, 0] * cx + R[2, 1] * cy + R[2, 2] * cz
            t, st = _intersect(ox, oy, oz, dx, dy, dz, hts, bmin, bmax, block, x0, y0, spacing, zmin, zmax, 0.0)
            if st > smax:
                smax = st
            if t >= 0.0:
                hits += 1
                acc += _shade(ox + t * dx, oy + t * dy, oz + t * dz, hts, bmin, bmax, block, alb, x0, y0,
                              spacing, zmin, zmax, sun, shadows)
        out_rad[p] = acc / nsamp
        out_hit[p] = hits / nsamp
        out_steps[p] = smax


@numba.njit(parallel=True, cache=True)
def _cast_kernel(origins, dirs, hts, bmin, bmax, block, x0, y0, spacing, zmin, zmax, out_t, out_steps):
    for k in numba.prange(origins.shape[0]):
        t, st = _intersect(origins[k, 0], origins[k, 1], origins[k, 2], dirs[k, 0], dirs[k, 1], dirs[k, 2],
                           hts, bmin, bmax, block, x0, y0, spacing, zmin, zmax, 0.0)
        out_t[k] = t
        out_steps[k] = st


# --------------------------------------------------------------------------- python API
_BOUNDS_CACHE: dict = {}


def _bounds(terrain: Terrain):
    """Block min/max heights of a terrain, cached for the last few terrains (heights are read-only)."""
    key = id(terrain.heights)
    hit = _BOUNDS_CACHE.get(key)
    if hit is not None and hit[0] is terrain.heights:
        return hit[1], hit[2]
    bmin, bmax = _block_bounds(terrain.heights)
    if len(_BOUNDS_CACHE) >= 4:
        _BOUNDS_CACHE.pop(next(iter(_BOUNDS_CACHE)))
    _BOUNDS_CACHE[key] = (terrain.heights, bmin, bmax)
    return bmin, bmax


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
    d = np.asarray(directions_local, dtype=float).reshape(-1, 3)
    o = np.broadcast_to(np.asarray(origins_local, dtype=float), d.shape)
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(o))):
        raise InputError("ray origins/directions contain NaN or inf")
    n = np.linalg.norm(d, axis=1, keepdims=True)
    if np.any(n == 0):
        raise InputError("a ray direction is zero: give non-zero directions")
    d = np.ascontiguousarray(d / n)
    o = np.ascontiguousarray(o)
    t = np.empty(len(d))
    steps = np.empty(len(d), dtype=np.int32)
    h = terrain.heights
    bmin, bmax = _bounds(terrain)
    _cast_kernel(o, d, h, bmin, bmax, BLOCK, terrain.x0, terrain.y0, terrain.spacing, float(h.min()), float(h.max()),
                 t, steps)
    t[t < 0] = np.nan
    return t, steps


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
    if not isinstance(pose, Pose):
        raise InputError(f"pose is a {type(pose).__name__}: give a monostereo.Pose")
    if bit_depth not in (8, 16):
        raise InputError(f"bit_depth = {bit_depth!r}: give 8 or 16")
    sun = np.asarray(sun_dir, dtype=float)
    if sun.shape != (3,) or not np.all(np.isfinite(sun)) or np.linalg.norm(sun) == 0:
        raise InputError(f"sun_dir = {sun_dir!r}: give a non-zero 3-vector in the product frame")
    sun = sun / np.linalg.norm(sun)
    start = time.perf_counter()
    dirs = camera_rays(camera, samples)
    w, h = camera.image_size
    R_fl = terrain.R_fixed_from_local
    R_local_from_camera = np.ascontiguousarray(R_fl.T @ pose.rotation)
    origin = R_fl.T @ (pose.position - terrain.origin_fixed)
    hts = terrain.heights
    rad = np.empty(w * h)
    hit = np.empty(w * h)
    steps = np.empty(w * h, dtype=np.int32)
    bmin, bmax = _bounds(terrain)
    _render_kernel(dirs, int(samples), R_local_from_camera, origin, hts, bmin, bmax, BLOCK, terrain.albedo,
                   terrain.x0, terrain.y0,
                   terrain.spacing, float(hts.min()), float(hts.max()), sun, bool(shadows), rad, hit, steps)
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
