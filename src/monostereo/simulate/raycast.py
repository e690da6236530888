"""The one ray caster of the project: a surface given as arrays, one sample loop, two surface kinds.

Every renderer of monostereo (the terrain of a simulated scene,
:func:`monostereo.simulate.render.render`; the spinning body,
:func:`monostereo.spin.body.render_body`) casts its sample rays through :func:`render_kernel`
and its bare rays through :func:`cast_kernel`. The surface is passed as a :class:`RaySurface`:
a small integer ``kind``, a vector of float parameters and four 2-D float grids, NOT as a
jitted function, so that every kernel here is compiled once and cached on disk
(``cache=True``; numba cannot cache a kernel that takes a function argument, which would cost
a full compile in every process).

Surface kinds:

* :data:`HEIGHT_FIELD` - a bilinear height field ``z(x, y)`` on a regular grid (the terrain
  of a scene, :class:`monostereo.simulate.terrain.Terrain`). Intersection is exact: a
  two-level 2-D DDA walks the grid cells the ray crosses inside the height range and solves
  the quadratic of the ray against each bilinear patch whose height bounds the ray's z span
  overlaps. ``params = [x0, y0, spacing, z_min, z_max]``; ``grids = (heights, albedo,
  block_min, block_max)`` (see :func:`block_bounds`).
* :data:`STAR_SHAPED` - a surface star-shaped about a centre c: radius ``r(u)`` on a
  latitude-longitude grid, bilinear, longitude periodic (the spinning body,
  :class:`monostereo.spin.body.SpinningBody`). Intersection by sphere tracing the radial
  offset ``g = |p - c| - r(u)`` with a Lipschitz bound and a minimum step, the first sign
  change refined by regula falsi (Illinois) safeguarded by bisection.
  ``params = [c_x, c_y, c_z, r_max, step, lipschitz]``; ``grids = (radius, albedo,
  R_shape_from_body, unused)``.

Convention:
    * All positions and directions in the surface's own frame (m): the product frame (x
      east, y north, z up) of a height field; the body frame of a star-shaped body.
    * Sample rays ``d = R_surface_from_camera @ dirs_cam[k]``; the ``nsamp`` samples of pixel
      p are ``dirs_cam[p * nsamp : (p + 1) * nsamp]``.
    * Radiance of a sample: ``albedo * max(0, n . sun)``, 0 when the ray misses or the point
      is shadowed; a pixel's radiance is the mean over its samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from monostereo.errors import InputError

__all__ = ["HEIGHT_FIELD", "STAR_SHAPED", "RaySurface", "block_bounds", "render_kernel", "cast_kernel",
           "star_bilerp", "star_radius_many"]

#: Surface kind: a bilinear height field on a regular grid.
HEIGHT_FIELD = 0
#: Surface kind: a star-shaped surface, radius on a latitude-longitude grid.
STAR_SHAPED = 1
_N_PARAMS = {HEIGHT_FIELD: 5, STAR_SHAPED: 6}


@dataclass(frozen=True, eq=False)
class RaySurface:
    """A surface as the ray caster takes it: kind, float parameters, four 2-D float grids.

    Parameters
    ----------
    kind : int
        :data:`HEIGHT_FIELD` or :data:`STAR_SHAPED`.
    params : (n,) float array
        The kind's parameters (module docstring), SI.
    grids : tuple of four 2-D float64 arrays
        The kind's grids (module docstring); C-contiguous copies are made if needed.

    Convention: module docstring (each kind in its own frame).
    """

    kind: int
    params: np.ndarray
    grids: tuple

    def __post_init__(self):
        if self.kind not in _N_PARAMS:
            raise InputError(f"surface kind = {self.kind!r}: give HEIGHT_FIELD ({HEIGHT_FIELD}) or STAR_SHAPED "
                             f"({STAR_SHAPED})")
        p = np.ascontiguousarray(self.params, dtype=np.float64)
        if p.shape != (_N_PARAMS[self.kind],) or not np.all(np.isfinite(p)):
            raise InputError(f"surface params {p.tolist()!r}: expected {_N_PARAMS[self.kind]} finite numbers for "
                             f"kind {self.kind}")
        if len(self.grids) != 4:
            raise InputError(f"surface has {len(self.grids)} grids: expected 4 (pad with np.zeros((1, 1)))")
        g = tuple(_read_only(np.ascontiguousarray(a, dtype=np.float64)) for a in self.grids)
        if any(a.ndim != 2 for a in g):
            raise InputError(f"surface grids have shapes {[a.shape for a in g]}: expected four 2-D arrays")
        p = _read_only(p)
        object.__setattr__(self, "params", p)
        object.__setattr__(self, "grids", g)


def _read_only(a: np.ndarray) -> np.ndarray:
    """A read-only view: every surface reaches the kernels with the same array types (numba
    types a read-only array apart), so one compiled, cached specialisation serves all kinds."""
    v = a.view()
    v.setflags(write=False)
    return v


# --------------------------------------------------------------------------- height field
#: Cells per side of the coarse blocks of the two-level DDA (their min/max heights let rays
#: skip whole blocks they pass above or below).
BLOCK = 8


def block_bounds(hts: np.ndarray, block: int = BLOCK) -> tuple[np.ndarray, np.ndarray]:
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
def _hf_height(hts, gx, gy):
    """Bilinear height at grid coordinates (gx, gy) (cell units), clamped to the grid."""
    rows, cols = hts.shape
    ci = min(max(int(math.floor(gx)), 0), cols - 2)
    cj = min(max(int(math.floor(gy)), 0), rows - 2)
    u = min(max(gx - ci, 0.0), 1.0)
    v = min(max(gy - cj, 0.0), 1.0)
    return (hts[cj, ci] * (1.0 - u) * (1.0 - v) + hts[cj, ci + 1] * u * (1.0 - v)
            + hts[cj + 1, ci] * (1.0 - u) * v + hts[cj + 1, ci + 1] * u * v)


@numba.njit(cache=True, nogil=True)
def _hf_patch_root(hts, ci, cj, gox, goy, gdx, gdy, oz, dz, tin, tout):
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
def _hf_dda_setup(g0, gd, cell):
    """Step, next boundary t and boundary spacing in t of a 1-D DDA (cell units)."""
    if gd > 0.0:
        return 1, (cell + 1 - g0) / gd, 1.0 / gd
    if gd < 0.0:
        return -1, (cell - g0) / gd, -1.0 / gd
    return 0, 1e300, 1e300


@numba.njit(cache=True, nogil=True)
def _hf_intersect(ox, oy, oz, dx, dy, dz, hts, bmin, bmax, block, x0, y0, spacing, zmin, zmax, tmin):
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
    if z0 < _hf_height(hts, gox + gdx * t0, goy + gdy * t0) - _Z_SLACK:
        return -1.0, 0
    nby, nbx = bmax.shape
    fb = float(block)
    # coarse walk over blocks (block units)
    bi = min(max(int(math.floor((gox + gdx * t0) / fb)), 0), nbx - 1)
    bj = min(max(int(math.floor((goy + gdy * t0) / fb)), 0), nby - 1)
    sbx, tbx, dbx = _hf_dda_setup(gox / fb, gdx / fb, bi)
    sby, tby, dby = _hf_dda_setup(goy / fb, gdy / fb, bj)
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
            sx, tnx, tdx = _hf_dda_setup(gox, gdx, ci)
            sy, tny, tdy = _hf_dda_setup(goy, gdy, cj)
            tin = tb_in
            while True:
                steps += 1
                tout = min(tnx, tny, tb_out)
                t, _below = _hf_patch_root(hts, ci, cj, gox, goy, gdx, gdy, oz, dz, tin, tout)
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
def _hf_shade(px, py, pz, hts, bmin, bmax, block, alb, x0, y0, spacing, zmin, zmax, sun, shadows):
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
        t, _ = _hf_intersect(px, py, pz + eps, sun[0], sun[1], sun[2], hts, bmin, bmax, block, x0, y0, spacing,
                          zmin, zmax, eps)
        if t >= 0.0:
            return 0.0
    return a * cosi



# --------------------------------------------------------------------------- star-shaped surface
@numba.njit(cache=True, nogil=True)
def star_bilerp(grid, ux, uy, uz):
    """Bilinear value of a latitude-longitude grid (longitude periodic) in the unit direction u."""
    n_lat = grid.shape[0]
    n_lon = grid.shape[1]
    if uz > 1.0:
        uz = 1.0
    elif uz < -1.0:
        uz = -1.0
    lat = math.asin(uz)
    lon = math.atan2(uy, ux)
    fi = (lat + 0.5 * math.pi) / math.pi * (n_lat - 1)
    i0 = int(fi)
    if i0 > n_lat - 2:
        i0 = n_lat - 2
    if i0 < 0:
        i0 = 0
    fr = fi - i0
    fj = (lon + math.pi) / (2.0 * math.pi) * n_lon
    jf = math.floor(fj)
    fc = fj - jf
    j0 = int(jf) % n_lon
    j1 = (j0 + 1) % n_lon
    a = grid[i0, j0] * (1.0 - fc) + grid[i0, j1] * fc
    b = grid[i0 + 1, j0] * (1.0 - fc) + grid[i0 + 1, j1] * fc
    return a * (1.0 - fr) + b * fr


@numba.njit(cache=True)
def star_radius_many(dirs, grid, out):  # pragma: no cover - numba
    """``out[k]`` = the grid value in the direction of ``dirs[k]`` (any length, non-zero)."""
    for k in range(dirs.shape[0]):
        n = math.sqrt(dirs[k, 0] ** 2 + dirs[k, 1] ** 2 + dirs[k, 2] ** 2)
        out[k] = star_bilerp(grid, dirs[k, 0] / n, dirs[k, 1] / n, dirs[k, 2] / n)


@numba.njit(cache=True, nogil=True)
def _star_g(px, py, pz, c, Rsb, rad):
    vx = px - c[0]
    vy = py - c[1]
    vz = pz - c[2]
    rho = math.sqrt(vx * vx + vy * vy + vz * vz)
    if rho == 0.0:
        return -1.0
    sx = (Rsb[0, 0] * vx + Rsb[0, 1] * vy + Rsb[0, 2] * vz) / rho
    sy = (Rsb[1, 0] * vx + Rsb[1, 1] * vy + Rsb[1, 2] * vz) / rho
    sz = (Rsb[2, 0] * vx + Rsb[2, 1] * vy + Rsb[2, 2] * vz) / rho
    return rho - star_bilerp(rad, sx, sy, sz)


@numba.njit(cache=True, nogil=True)
def _star_cast(ox, oy, oz, dx, dy, dz, c, Rsb, rad, rmax, step, lip, tmin):
    wx = ox - c[0]
    wy = oy - c[1]
    wz = oz - c[2]
    b = dx * wx + dy * wy + dz * wz
    cc = wx * wx + wy * wy + wz * wz - rmax * rmax
    disc = b * b - cc
    if disc <= 0.0:
        return -1.0
    sq = math.sqrt(disc)
    t1 = -b + sq
    if t1 <= tmin:
        return -1.0
    t = -b - sq
    if t < tmin:
        t = tmin
    g = _star_g(ox + t * dx, oy + t * dy, oz + t * dz, c, Rsb, rad)
    if g <= 0.0:
        return t
    while t < t1:
        # g / lip is a lower bound of the distance to the surface (sphere tracing); never
        # step less than `step`, so a feature thinner than `step` along the ray may be missed
        adv = g / lip
        if adv < step:
            adv = step
        tn = t + adv
        if tn > t1:
            tn = t1
        gn = _star_g(ox + tn * dx, oy + tn * dy, oz + tn * dz, c, Rsb, rad)
        if gn <= 0.0:
            # bracket [t, tn] with g(lo) > 0 >= g(hi): regula falsi, Illinois variant, with a
            # bisection step whenever the bracket does not shrink by half
            lo = t
            hi = tn
            glo = g
            ghi = gn
            side = 0
            tol = 1e-12 * rmax
            for _ in range(100):
                width = hi - lo
                if width <= tol:
                    break
                den = glo - ghi
                mid = lo + glo * width / den if den > 0.0 else 0.5 * (lo + hi)
                if not (lo < mid < hi):
                    mid = 0.5 * (lo + hi)
                gm = _star_g(ox + mid * dx, oy + mid * dy, oz + mid * dz, c, Rsb, rad)
                if gm <= 0.0:
                    hi = mid
                    ghi = gm
                    if side == -1:
                        glo *= 0.5
                    side = -1
                else:
                    lo = mid
                    glo = gm
                    if side == 1:
                        ghi *= 0.5
                    side = 1
                if abs(gm) <= tol:
                    return mid
                if hi - lo > 0.5 * width:
                    m2 = 0.5 * (lo + hi)
                    g2 = _star_g(ox + m2 * dx, oy + m2 * dy, oz + m2 * dz, c, Rsb, rad)
                    if g2 <= 0.0:
                        hi = m2
                        ghi = g2
                    else:
                        lo = m2
                        glo = g2
            return hi
        if tn >= t1:
            break
        t = tn
        g = gn
    return -1.0


@numba.njit(cache=True, nogil=True)
def _star_shade(px, py, pz, c, Rsb, rad, alb, rmax, step, lip, sun, shadows):
    h = 1e-6 * rmax
    nx = _star_g(px + h, py, pz, c, Rsb, rad) - _star_g(px - h, py, pz, c, Rsb, rad)
    ny = _star_g(px, py + h, pz, c, Rsb, rad) - _star_g(px, py - h, pz, c, Rsb, rad)
    nz = _star_g(px, py, pz + h, c, Rsb, rad) - _star_g(px, py, pz - h, c, Rsb, rad)
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    if nn == 0.0:
        return 0.0
    nx /= nn
    ny /= nn
    nz /= nn
    cosi = nx * sun[0] + ny * sun[1] + nz * sun[2]
    if cosi <= 0.0:
        return 0.0
    if shadows:
        e = 4.0 * step
        if _star_cast(px + e * nx, py + e * ny, pz + e * nz, sun[0], sun[1], sun[2], c, Rsb, rad, rmax, step, lip, 0.0) >= 0.0:
            return 0.0
    vx = px - c[0]
    vy = py - c[1]
    vz = pz - c[2]
    rho = math.sqrt(vx * vx + vy * vy + vz * vz)
    sx = (Rsb[0, 0] * vx + Rsb[0, 1] * vy + Rsb[0, 2] * vz) / rho
    sy = (Rsb[1, 0] * vx + Rsb[1, 1] * vy + Rsb[1, 2] * vz) / rho
    sz = (Rsb[2, 0] * vx + Rsb[2, 1] * vy + Rsb[2, 2] * vz) / rho
    return star_bilerp(alb, sx, sy, sz) * cosi


# --------------------------------------------------------------------------- the one sample loop
@numba.njit(cache=True, nogil=True)
def _hit(kind, ox, oy, oz, dx, dy, dz, par, g0, g1, g2, g3, tmin):
    """First hit (t, steps) of the ray o + t d (t >= tmin) with the surface; t = -1 on a miss."""
    if kind == HEIGHT_FIELD:
        return _hf_intersect(ox, oy, oz, dx, dy, dz, g0, g2, g3, BLOCK, par[0], par[1], par[2], par[3], par[4], tmin)
    return _star_cast(ox, oy, oz, dx, dy, dz, par[0:3], g2, g0, par[3], par[4], par[5], tmin), 0


@numba.njit(cache=True, nogil=True)
def _radiance(kind, px, py, pz, par, g0, g1, g2, g3, sun, shadows):
    """albedo * max(0, n . sun) at a surface point, 0 if shadowed (with ``shadows``)."""
    if kind == HEIGHT_FIELD:
        return _hf_shade(px, py, pz, g0, g2, g3, BLOCK, g1, par[0], par[1], par[2], par[3], par[4], sun, shadows)
    return _star_shade(px, py, pz, par[0:3], g2, g0, g1, par[3], par[4], par[5], sun, shadows)


@numba.njit(parallel=True, cache=True)
def render_kernel(dirs_cam, nsamp, R, origin, kind, par, g0, g1, g2, g3, sun, shadows,
                  out_rad, out_hit, out_steps):  # pragma: no cover - numba
    """Mean radiance, hit share and most cells walked of every pixel's ``nsamp`` sample rays.

    ``dirs_cam`` (npix * nsamp, 3) camera-frame unit rays; ``R`` (3, 3) R_surface_from_camera;
    ``origin`` (3,) the projection centre in the surface frame (m); ``kind, par, g0..g3`` the
    :class:`RaySurface`; ``sun`` (3,) unit vector towards the sun (surface frame).
    """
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
            t, st = _hit(kind, ox, oy, oz, dx, dy, dz, par, g0, g1, g2, g3, 0.0)
            if st > smax:
                smax = st
            if t >= 0.0:
                hits += 1
                acc += _radiance(kind, ox + t * dx, oy + t * dy, oz + t * dz, par, g0, g1, g2, g3, sun, shadows)
        out_rad[p] = acc / nsamp
        out_hit[p] = hits / nsamp
        out_steps[p] = smax


@numba.njit(parallel=True, cache=True)
def cast_kernel(origins, dirs, kind, par, g0, g1, g2, g3, out_t, out_steps):  # pragma: no cover - numba
    """First hit distance ``out_t`` (-1: miss) and steps of each ray ``origins[k] + t dirs[k]``."""
    for k in numba.prange(origins.shape[0]):
        t, st = _hit(kind, origins[k, 0], origins[k, 1], origins[k, 2], dirs[k, 0], dirs[k, 1], dirs[k, 2],
                     par, g0, g1, g2, g3, 0.0)
        out_t[k] = t
        out_steps[k] = st
