"""The geometry of a simulated scene once built: poses, trajectory, terrain; what each frame sees.

:class:`SceneGeometry` is what :func:`monostereo.simulate.build.build_scene_geometry` makes of a
scene file (camera, body-fixed poses, the trajectory points, the terrain); the functions here
answer geometric questions about it with the project's one ray caster
(:func:`monostereo.simulate.render.cast_rays`): the footprint on the sphere, the overlap of
the first and last frames, the true pixels of surface points (visibility), check points.

Convention:
    * Object frame = body-fixed frame of the scene's body (m); poses store the projection
      centre and R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa), the camera looks along -Z.
    * Product frame = :class:`~monostereo.planet.LocalTangentFrame` (x east, y north, z up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from monostereo.geometry.angles import angle_between
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, project
from monostereo.simulate.render import cast_rays
from monostereo.simulate.terrain import Terrain

__all__ = ["SceneGeometry", "footprint_overlap", "visible_pixels", "check_points", "sphere_footprint",
           "height_above_frame", "terrain_coverage"]

#: A check point is visible when the ray to it first hits the surface within this (m).
_VISIBILITY_TOLERANCE_M = 0.05


@dataclass(frozen=True, eq=False)
class SceneGeometry:
    """Everything of a scene except the images: camera, poses, trajectory, terrain.

    Attributes
    ----------
    scene : monostereo.io.scene.SceneConfig
    body : Body
    frame : LocalTangentFrame
        The product frame.
    camera : Camera
    times : (n,) array
        Frame times (s after the scene epoch).
    positions, velocities : (n, 3) arrays
        Body-fixed projection centres (m) and velocities (m/s).
    poses : list of Pose
        Body-fixed poses (Convention: R_object_from_camera, camera looks along -Z).
    t_d : float
        Time of D, the middle of the first and last frame times (s).
    d_true, d_measured : (3,) arrays
        D on the trajectory and as the inertial unit reports it (body-fixed, m).
    d_velocity : (3,) array
        Body-fixed velocity at D (m/s).
    terrain : Terrain
    sun_local : (3,) array
        Unit vector to the sun in the product frame.
    dem_spacing : float
        Horizontal spacing of the DEM's samples on the body (m).
    rng_seed : int
        The seed in effect.
    """

    scene: object
    body: object
    frame: object
    camera: Camera
    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    poses: list
    t_d: float
    d_true: np.ndarray
    d_velocity: np.ndarray
    d_measured: np.ndarray
    terrain: Terrain
    sun_local: np.ndarray
    dem_spacing: float
    rng_seed: int

    @property
    def base(self) -> float:
        """|S_last - S_first| (m)."""
        return float(np.linalg.norm(self.positions[-1] - self.positions[0]))

    @property
    def height(self) -> float:
        """Height of D above the product-frame origin along its vertical (m)."""
        up = self.frame.R_fixed_from_local[:, 2]
        return float(np.dot(self.d_true - self.frame.origin_fixed, up))

    @property
    def tilt(self) -> float:
        """Angle between the first and last optical axes (rad)."""
        a, b = self.poses[0].optical_axis, self.poses[-1].optical_axis
        return angle_between(a, b)


def sphere_footprint(terrain_frame, rc, pose: Pose, camera: Camera, n: int = 9):
    """Local (x, y) where an n x n grid of pixel rays meets the sphere of radius rc; None if any misses."""
    w, h = camera.image_size
    cols, rows = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    xy = camera.photo_from_pixel(np.stack([cols.ravel(), rows.ravel()], -1))
    d = camera.ray_from_photo(xy) @ pose.rotation.T
    s = pose.position
    # |s + t d|^2 = rc^2, nearest root
    b = d @ s
    c = s @ s - rc * rc
    disc = b * b - c
    if np.any(disc < 0) or np.any(-b - np.sqrt(np.maximum(disc, 0)) <= 0):
        return None
    t = -b - np.sqrt(disc)
    p = s + t[:, None] * d
    return terrain_frame.local_from_fixed(p)[:, :2]


def height_above_frame(pose: Pose, frame) -> float:
    """Height (m) of a projection centre above the product-frame origin along its vertical."""
    return float(np.dot(pose.position - frame.origin_fixed, frame.R_fixed_from_local[:, 2]))


def _local_rays(terrain: Terrain, camera: Camera, pose: Pose, colrow):
    d = camera.ray_from_photo(camera.photo_from_pixel(colrow)) @ pose.rotation.T @ terrain.R_fixed_from_local
    o = terrain.local_from_fixed(pose.position)
    return o, d


def terrain_coverage(terrain: Terrain, camera: Camera, pose: Pose, n: int) -> float:
    """Share of an n x n grid of the frame's pixel rays that hit the terrain."""
    w, h = camera.image_size
    cols, rows = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    o, d = _local_rays(terrain, camera, pose, np.stack([cols.ravel(), rows.ravel()], -1))
    t, _ = cast_rays(terrain, o, d)
    return float(np.isfinite(t).mean())


def footprint_overlap(geom: SceneGeometry, *, n: int = 64) -> float:
    """Share of the first frame's terrain pixels (n x n grid) whose ground point lies in the last frame."""
    cam, terrain = geom.camera, geom.terrain
    w, h = cam.image_size
    cols, rows = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    o, d = _local_rays(terrain, cam, geom.poses[0], np.stack([cols.ravel(), rows.ravel()], -1))
    t, _ = cast_rays(terrain, o, d)
    ok = np.isfinite(t)
    if not ok.any():
        return 0.0
    pts = terrain.fixed_from_local(o + t[ok, None] * d[ok] / np.linalg.norm(d[ok], axis=1, keepdims=True))
    cr = cam.pixel_from_photo(project(pts, geom.poses[-1], cam))
    inside = (cr[:, 0] >= -0.5) & (cr[:, 0] <= w - 0.5) & (cr[:, 1] >= -0.5) & (cr[:, 1] <= h - 0.5)
    return float(inside.mean())


def visible_pixels(geom: SceneGeometry, xyz_fixed) -> np.ndarray:
    """True pixel (col, row) of body-fixed surface points in every frame, NaN where not visible.

    A point is visible in a frame when it projects inside the frame, lies in front of the
    camera and the ray from the projection centre first meets the terrain at the point
    (within 5 cm). Returns (n_frames, N, 2).
    """
    xyz = np.asarray(xyz_fixed, float)
    cam, terrain = geom.camera, geom.terrain
    w, h = cam.image_size
    out = np.full((len(geom.poses), len(xyz), 2), np.nan)
    local = terrain.local_from_fixed(xyz)
    for k, pose in enumerate(geom.poses):
        pc = pose.camera_from_object(xyz)
        front = pc[:, 2] < 0
        cr = np.full((len(xyz), 2), np.nan)
        cr[front] = cam.pixel_from_photo(project(xyz[front], pose, cam))
        inside = front & (cr[:, 0] >= 0) & (cr[:, 0] <= w - 1) & (cr[:, 1] >= 0) & (cr[:, 1] <= h - 1)
        if not inside.any():
            continue
        o = terrain.local_from_fixed(pose.position)
        d = local[inside] - o
        dist = np.linalg.norm(d, axis=1)
        t, _ = cast_rays(terrain, o, d)
        vis = np.zeros(len(xyz), bool)
        vis[np.flatnonzero(inside)] = np.isfinite(t) & (np.abs(t - dist) <= _VISIBILITY_TOLERANCE_M)
        out[k, vis] = cr[vis]
    return out


def check_points(geom: SceneGeometry, count: int):
    """``count`` random terrain points seen in >= 2 frames: (count, 6) body-fixed and product-frame
    xyz (m), and their true pixels (n_frames, count, 2) (NaN: not visible); seeded by the scene."""
    rng = np.random.default_rng(np.random.SeedSequence([geom.rng_seed, 202]))
    terrain = geom.terrain
    keep_xyz, keep_px = [], []
    got = 0
    for _ in range(20):
        if got >= count:
            break
        m = max(4 * count, 256)
        x0, x1 = terrain.x_range
        y0, y1 = terrain.y_range
        x = rng.uniform(x0, x1, m)
        y = rng.uniform(y0, y1, m)
        local = terrain.surface_points(x, y)
        fixed = terrain.fixed_from_local(local)
        px = visible_pixels(geom, fixed)
        seen = np.isfinite(px[..., 0]).sum(axis=0) >= 2
        keep_xyz.append(np.concatenate([fixed[seen], local[seen]], axis=1))
        keep_px.append(px[:, seen])
        got += int(seen.sum())
    if count == 0:
        return np.zeros((0, 6)), np.zeros((len(geom.poses), 0, 2))
    xyz = np.concatenate(keep_xyz)[:count]
    px = np.concatenate(keep_px, axis=1)[:, :count]
    return xyz, px
