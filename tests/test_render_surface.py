"""The one renderer over a surface protocol (monostereo.simulate.raycast / render_surface).

References: the closed-form ray-sphere intersection (smaller root of |o + t d - c|^2 = r^2)
and the closed-form ray-plane intersection, both cast through the SAME kernel (the two kinds
of monostereo.simulate.raycast); numba's own record of compiled signatures for the claim that
one cached specialisation serves every surface.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from monostereo import Camera, Pose
from monostereo.errors import InputError
from monostereo.geometry.rotating_body import SpinAxis
from monostereo.planet import MOON, LocalTangentFrame
from monostereo.simulate import RaySurface, cast_surface_rays, render, render_surface, terrain_from_dem
from monostereo.simulate.raycast import HEIGHT_FIELD, STAR_SHAPED, cast_kernel, render_kernel
from monostereo.spin import SpinningBody, render_body
from monostereo.units import METRE


def test_star_surface_of_constant_radius_is_the_analytic_sphere():
    """A STAR_SHAPED RaySurface of radius 0.5 m about c: t is the smaller analytic root (1e-9 m)."""
    c = np.array([0.1, -0.2, -4.0])
    r = 0.5
    body = SpinningBody(c, np.eye(3), np.full((19, 36), r), np.full((19, 36), 0.3))
    rng = np.random.default_rng(5)
    d = np.column_stack([rng.uniform(-0.15, 0.15, (300, 2)), -np.ones(300)])
    t, steps = cast_surface_rays(body.ray_surface, np.zeros(3), d)
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    b = u @ (-c)
    disc = b * b - (c @ c - r * r)
    hit = disc > 0
    assert 0.2 < hit.mean() < 0.95
    assert np.all(np.isnan(t[~hit]))
    assert np.abs(t[hit] - (-b[hit] - np.sqrt(disc[hit]))).max() < 1e-9 * METRE
    assert np.all(steps == 0)


def test_height_field_plane_is_the_analytic_plane():
    """A HEIGHT_FIELD RaySurface of the plane z = 0.05 x - 0.03 y: t = (h(o) - o_z) / (d_z - grad . d_xy)."""
    x = np.arange(101) * 10.0 - 500.0
    X, Y = np.meshgrid(x, x)
    z = 0.05 * X - 0.03 * Y
    surf = RaySurface(HEIGHT_FIELD, [-500.0, -500.0, 10.0, z.min(), z.max()],
                      (z, np.full(z.shape, 0.2), *_blocks(z)))
    o = np.array([20.0, -30.0, 800.0])
    rng = np.random.default_rng(2)
    d = np.column_stack([rng.uniform(-0.3, 0.3, (200, 2)), -np.ones(200)])
    t, _ = cast_surface_rays(surf, o, d)
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    h0 = 0.05 * o[0] - 0.03 * o[1]
    want = (h0 - o[2]) / (u[:, 2] - 0.05 * u[:, 0] + 0.03 * u[:, 1])
    assert np.abs(t - want).max() < 1e-6 * METRE


def _blocks(z):
    from monostereo.simulate.raycast import block_bounds

    return block_bounds(z)


def test_terrain_and_body_share_one_compiled_kernel():
    """The terrain and the spinning body reach render_kernel / cast_kernel with the same
    argument types (read-only grid views), so numba compiles, and caches, ONE specialisation."""
    frame = LocalTangentFrame(MOON, 0.0, 0.0)
    xs = (np.arange(41) - 20) * 20.0
    ter = terrain_from_dem(frame, 0.02 * xs[None, :] + 0 * xs[:, None], spacing=20.0, albedo=np.full((41, 41), 0.2))
    cam = Camera(0.1, pixel_pitch=20e-6, image_size=(16, 16))
    pose = Pose(frame.fixed_from_local([0, 0, 3000.0]), frame.R_fixed_from_local)
    a = render(ter, cam, pose, samples=1)
    body = SpinningBody([0, 0, -4.0], np.eye(3), np.full((19, 36), 0.5), np.full((19, 36), 0.3))
    b = render_body(body, cam, Pose([0, 0, 0.0], np.eye(3)), 0.2, SpinAxis([0, 0, -4.0], [0, 1.0, 0]), samples=1)
    assert a.hit.all() and b.hit_fraction.max() == 1.0
    cast_surface_rays(ter.ray_surface, [0, 0, 3000.0], [[0, 0, -1.0]])
    cast_surface_rays(body.ray_surface, [0, 0, 0.0], [[0, 0, -1.0]])
    assert len(render_kernel.signatures) == 1
    assert len(cast_kernel.signatures) == 1
    # render_surface over the body's RaySurface in the body frame is render_body's image
    sun = np.array([0.0, 0.0, 1.0])
    c = render_surface(body.ray_surface, cam, np.eye(3), np.zeros(3), sun, samples=1, shadows=True)
    d = render_body(body, cam, Pose([0, 0, 0.0], np.eye(3)), 0.0, SpinAxis([0, 0, -4.0], [0, 1.0, 0]), samples=1,
                    sun_dir=sun)
    assert np.array_equal(c.radiance, d.radiance)


@pytest.mark.parametrize("kind, params, grids, match", [
    (7, [0.0] * 5, (np.zeros((2, 2)),) * 4, "surface kind = 7"),
    (STAR_SHAPED, [0.0] * 5, (np.zeros((2, 2)),) * 4, "expected 6 finite numbers"),
    (HEIGHT_FIELD, [0.0] * 5, (np.zeros((2, 2)),) * 3, "expected 4"),
    (HEIGHT_FIELD, [0.0, 0.0, math.nan, 0.0, 0.0], (np.zeros((2, 2)),) * 4, "finite"),
])
def test_bad_surfaces_name_the_fault(kind, params, grids, match):
    with pytest.raises(InputError, match=match):
        RaySurface(kind, params, grids)
