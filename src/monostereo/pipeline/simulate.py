"""Pipeline stage ``simulate``: run a scene file -> frames, manifest.json, truth DEM, check points.

The stage builds the body, the product frame and the terrain, propagates the orbit in the
inertial frame (two-body, :func:`monostereo.orbit.propagate_kepler`), turns it into the
body-fixed frame with the planet's rotation (the paper's "one relative motion"), orients the
camera by the attitude law, renders every frame with :func:`monostereo.simulate.render`
and writes the output folder through a run folder switched in at the end
(:class:`monostereo.io.atomic.OutputFolder`: locked, foreign files refused, products.json).

Convention:
    * Object frame = body-fixed frame of the scene's body (m); poses store the projection
      centre and R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa).
    * Product frame = :class:`~monostereo.planet.LocalTangentFrame` at the scene's
      (lat, lon) on the body's sphere: x east, y north, z up.
    * Scene times are seconds after the scene epoch (``orbit.epoch_s`` s after J2000 TDB).
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from monostereo.errors import ConfigError, DataError, InputError, MonostereoError
from monostereo.geometry.angles import angle_between
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, project
from monostereo.geometry.rotation import quaternion_from_rotation, rotation_from_opk
from monostereo.io.jobfile import CameraConfig, camera_from_config
from monostereo.io.products import read_dem
from monostereo.simulate.render import NoiseModel, cast_rays, render
from monostereo.io.scene import SceneConfig, default_scene_toml, load_scene, parse_scene, scene_to_toml
from monostereo.pipeline.stages import Progress, StageRunner, chained_digests, file_digest, report
from monostereo.planet import local_tangent_crs
from monostereo.simulate.terrain import (
    Terrain,
    jacksboro_dem,
    moon_albedo,
    fill_nodata,
    sun_direction,
    terrain_from_dem,
)
from monostereo.units import DEGREE, KILOMETRE

__all__ = [
    "SCHEMA",
    "SceneGeometry",
    "Manifest",
    "build_scene",
    "run_scene",
    "simulate_default",
    "load_manifest",
    "with_image_size",
    "visible_pixels",
    "footprint_overlap",
]

#: The manifest schema identifier (docs/simulation.md).
SCHEMA = "monostereo.simulation/1"

#: Largest terrain grid the automatic grid spacing produces (samples).
_MAX_GRID_SAMPLES = 16_000_000

#: A check point is visible when the ray to it first hits the surface within this (m).
_VISIBILITY_TOLERANCE_M = 0.05


# --------------------------------------------------------------------------- geometry
@dataclass(frozen=True, eq=False)
class SceneGeometry:
    """Everything of a scene except the images: camera, poses, trajectory, terrain.

    Attributes
    ----------
    scene : SceneConfig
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

    scene: SceneConfig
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


def _camera(cfg) -> Camera:
    return camera_from_config(cfg.camera)


def _read_attitude_table(path: Path, frame: str, epoch_s: float):
    """An AttitudeTable from a CSV ``t_s,qw,qx,qy,qz`` (times after the scene epoch, s)."""
    from monostereo.orbit import AttitudeTable

    if not path.is_file():
        raise ConfigError(f"attitude.table = {str(path)!r} does not exist: give the CSV path relative to the scene file")
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header = [h.strip() for h in rows[0]] if rows else []
    if header != ["t_s", "qw", "qx", "qy", "qz"]:
        raise ConfigError(f"attitude.table {str(path)!r}: the header is {header}, expected t_s,qw,qx,qy,qz")
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:] if r], dtype=float)
    except ValueError as exc:
        raise ConfigError(f"attitude.table {str(path)!r}: {exc}") from None
    if data.ndim != 2 or data.shape[1] != 5:
        raise ConfigError(f"attitude.table {str(path)!r}: expected rows of 5 numbers t_s,qw,qx,qy,qz")
    return AttitudeTable(data[:, 0] + epoch_s, data[:, 1:], frame)


def _frame_attitudes(cfg, positions, velocities, times, body, mount) -> np.ndarray:
    """R_object_from_camera (n, 3, 3), body-fixed, of every frame by the scene's attitude law.

    Convention: R = R_law @ mount; ``inertial`` and ``table`` take the time since J2000 as
    ``orbit.epoch_s + time_s``.
    """
    from monostereo.orbit import attitude

    att = cfg.attitude
    t = cfg.orbit.epoch_s + np.asarray(times, dtype=float)
    if att.law == "inertial":
        R_inertial = rotation_from_opk(*(np.asarray(att.inertial_opk_deg) * DEGREE))
        return attitude("inertial", t=t, R_inertial=R_inertial, body=body, mount=mount)
    if att.law == "table":
        table = _read_attitude_table(cfg.resolve(att.table), att.table_frame, cfg.orbit.epoch_s)
        return attitude("table", t=t, table=table, body=body, mount=mount)
    return attitude(att.law, positions, velocities, mount=mount)


def _inertial_state_at_epoch(cfg: SceneConfig, body, frame_lat_lon):
    """(r, v) inertial at t = 0 (the epoch), and a description for messages."""
    from monostereo.orbit import state_from_elements
    from monostereo.planet import R_fixed_from_enu, R_inertial_from_fixed, ecef_from_lla

    o = cfg.orbit
    mu = body.gm_m3_s2
    R_if = R_inertial_from_fixed(o.epoch_s, body)
    if o.altitude_km is not None:
        lat, lon = frame_lat_lon
        r_f = ecef_from_lla(lat, lon, o.altitude_km * KILOMETRE, body, shape="sphere")
        enu = R_fixed_from_enu(lat, lon)
        h = o.heading_deg * DEGREE
        direction = enu[:, 0] * math.sin(h) + enu[:, 1] * math.cos(h)
        r_i = R_if @ r_f
        v_i = R_if @ direction * math.sqrt(mu / np.linalg.norm(r_f))
        return r_i, v_i, "orbit.altitude_km"
    if o.elements is not None:
        e = o.elements
        r_i, v_i = state_from_elements(e.a_km * KILOMETRE, e.e, e.i_deg * DEGREE, e.raan_deg * DEGREE,
                                       e.argp_deg * DEGREE, e.nu_deg * DEGREE, mu)
        return np.asarray(r_i, float), np.asarray(v_i, float), "orbit.elements"
    s = o.state
    r = np.asarray(s.position_km, float) * KILOMETRE
    v = np.asarray(s.velocity_km_s, float) * KILOMETRE
    if s.frame == "fixed":
        from monostereo.orbit.relative import inertial_from_fixed_state

        r, v = inertial_from_fixed_state(r, v, o.epoch_s, body)
    return r, v, "orbit.state"


def _fixed_states(r0, v0, t, cfg: SceneConfig, body):
    """Body-fixed (r, v) at scene times t (s after the epoch)."""
    from monostereo.orbit import propagate_kepler
    from monostereo.orbit.relative import fixed_from_inertial_state

    t = np.atleast_1d(np.asarray(t, dtype=float))
    r_i, v_i = propagate_kepler(r0, v0, t, body.gm_m3_s2)
    r_i = np.asarray(r_i).reshape(len(t), 3)
    v_i = np.asarray(v_i).reshape(len(t), 3)
    r_f, v_f = fixed_from_inertial_state(r_i, v_i, cfg.orbit.epoch_s + t, body)
    return np.asarray(r_f).reshape(len(t), 3), np.asarray(v_f).reshape(len(t), 3)


def _frame_times(cfg: SceneConfig, r0, v0, body, frame_up_origin) -> np.ndarray:
    fr = cfg.frames
    if fr.times_s is not None:
        return np.asarray(fr.times_s, dtype=float)
    r_d, v_d = _fixed_states(r0, v0, [0.0], cfg, body)
    if frame_up_origin is None:
        height = float(np.linalg.norm(r_d[0]) - body.sphere_radius_m)
    else:
        up, origin = frame_up_origin
        height = float(np.dot(r_d[0] - origin, up))
    if not height > 0:
        raise ConfigError(
            f"the trajectory at t = 0 is {height:.0f} m below the product frame: raise the orbit "
            "(orbit.altitude_km / elements / state) or move planet.lat_deg/lon_deg under it"
        )
    base = fr.base_to_height * height
    dt = base / np.linalg.norm(v_d[0])
    for _ in range(6):
        r, _v = _fixed_states(r0, v0, [-dt / 2, dt / 2], cfg, body)
        chord = np.linalg.norm(r[1] - r[0])
        if not chord > 0:
            raise ConfigError("the spacecraft does not move relative to the body: check the orbit")
        dt *= base / chord
    return np.linspace(-dt / 2, dt / 2, fr.count)


def _sphere_footprint(terrain_frame, rc, pose: Pose, camera: Camera, n: int = 9):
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


def _albedo(cfg: SceneConfig, shape):
    a = cfg.terrain.albedo
    if isinstance(a, (int, float)):
        if not a >= 0:
            raise ConfigError(f"terrain.albedo = {a!r}: give a number >= 0, \"moon\" or an image path")
        return np.full(shape, float(a))
    if a == "moon":
        return moon_albedo(shape)
    path = cfg.resolve(a)
    if not path.is_file():
        raise ConfigError(f"terrain.albedo = {a!r}: file {str(path)!r} does not exist; give \"moon\", a number or an image path")
    img = fill_nodata(read_dem(path).z, path)  # any GDAL raster, north-up
    from scipy import ndimage

    rows, cols = shape
    ii = np.linspace(0, img.shape[0] - 1, rows)
    jj = np.linspace(0, img.shape[1] - 1, cols)
    g = ndimage.map_coordinates(img, np.meshgrid(ii, jj, indexing="ij"), order=1, mode="nearest")
    return moon_albedo(shape, source=g)


def build_scene(scene: SceneConfig, *, seed: int | None = None) -> SceneGeometry:
    """Validate a scene's geometry and build its terrain, camera and poses (no rendering).

    Raises
    ------
    ConfigError
        Naming the key: a trajectory below the surface, a camera looking away from the
        terrain or beyond the limb, a frame that sees no terrain, a missing DEM.
    """
    from monostereo.planet import LocalTangentFrame, get_body, lla_from_ecef

    cfg = scene
    try:
        body = get_body(cfg.planet.body)
    except MonostereoError as exc:
        raise ConfigError(f"planet.body = {cfg.planet.body!r}: {exc}") from None
    camera = _camera(cfg)
    mount = rotation_from_opk(*(np.asarray(cfg.camera.mount_opk_deg) * DEGREE))
    lat = cfg.planet.lat_deg
    lon = cfg.planet.lon_deg
    if (lat is None) != (lon is None):
        raise ConfigError("give both planet.lat_deg and planet.lon_deg, or neither (then: under D)")
    if cfg.orbit.altitude_km is not None:
        if cfg.orbit.altitude_km <= 0:
            raise ConfigError(f"orbit.altitude_km = {cfg.orbit.altitude_km}: the trajectory is below the surface; give a positive altitude")
        lat = 0.0 if lat is None else lat
        lon = 0.0 if lon is None else lon
    r0, v0, orbit_key = _inertial_state_at_epoch(cfg, body, (None if lat is None else lat * DEGREE,
                                                             None if lon is None else lon * DEGREE))
    up_origin = None
    if lat is not None:
        frame = LocalTangentFrame(body, lat * DEGREE, lon * DEGREE)
        up_origin = (frame.R_fixed_from_local[:, 2], frame.origin_fixed)
    times = _frame_times(cfg, r0, v0, body, up_origin)
    t_d = 0.5 * (times[0] + times[-1])
    r_all, v_all = _fixed_states(r0, v0, np.concatenate([times, [t_d]]), cfg, body)
    positions, velocities = r_all[:-1], v_all[:-1]
    d_true, d_vel = r_all[-1], v_all[-1]
    if lat is None:
        la, lo, _ = lla_from_ecef(d_true, body, shape="sphere")
        frame = LocalTangentFrame(body, float(la), float(lo))
    rc = float(np.linalg.norm(frame.origin_fixed))
    # the trajectory must stay above the surface: sample the arc between the frames
    t_arc = np.linspace(times[0], times[-1], 64)
    r_arc, _ = _fixed_states(r0, v0, t_arc, cfg, body)
    alt_arc = np.linalg.norm(r_arc, axis=1) - body.sphere_radius_m
    if alt_arc.min() <= 0:
        k = int(np.argmin(alt_arc))
        raise ConfigError(
            f"{orbit_key}: the trajectory is {alt_arc[k]:.0f} m from the reference surface at t = {t_arc[k]:.2f} s, "
            "below the surface: raise the orbit"
        )
    try:
        R = _frame_attitudes(cfg, positions, velocities, times, body, mount)
    except MonostereoError as exc:
        raise ConfigError(f"attitude.law = {cfg.attitude.law!r}: {exc}") from None
    poses = [Pose(positions[k], R[k]) for k in range(len(times))]
    # camera pointing: every frame must look at the terrain, inside the limb
    footprints = []
    for k, pose in enumerate(poses):
        to_origin = frame.origin_fixed - pose.position
        cosang = float(np.dot(pose.optical_axis, to_origin) / np.linalg.norm(to_origin))
        if cosang <= 0:
            raise ConfigError(
                f"frame {k + 1} (t = {times[k]:.3f} s): the camera looks away from the terrain (optical axis "
                f"{math.degrees(angle_between(pose.optical_axis, to_origin)):.1f} deg from the direction to it): check "
                "attitude.law and camera.mount_opk_deg"
            )
        fp = _sphere_footprint(frame, rc, pose, camera)
        if fp is None:
            raise ConfigError(
                f"frame {k + 1} (t = {times[k]:.3f} s) sees beyond the limb of {body.name} (some pixels see "
                "sky): point the camera closer to nadir (camera.mount_opk_deg) or narrow the field of view"
            )
        footprints.append(fp)
    fp = np.concatenate(footprints)
    margin = 1.0 + cfg.terrain.footprint_margin
    half_x = float(np.abs(fp[:, 0]).max()) * margin
    half_y = float(np.abs(fp[:, 1]).max()) * margin

    # ---- terrain
    t = cfg.terrain
    if t.dem == "default":
        dem = jacksboro_dem()
    else:
        path = cfg.resolve(t.dem)
        if not path.is_file():
            raise ConfigError(f"terrain.dem = {t.dem!r}: file {str(path)!r} does not exist; give an existing "
                              "GeoTIFF or .npz (relative to the scene file) or \"default\"")
        dem = fill_nodata(read_dem(path).z, path)
    dem = (dem - np.median(dem)) * t.relief_scale
    rows_d, cols_d = dem.shape
    if t.dem_spacing_m is not None:
        dem_spacing = float(t.dem_spacing_m)
    else:
        dem_spacing = max(2 * half_x / (cols_d - 1), 2 * half_y / (rows_d - 1))
    gsd = camera.pitch_m * _height_above_frame(poses[0], frame) / camera.fx
    if t.grid_spacing_m is not None:
        grid = float(t.grid_spacing_m)
    else:
        grid = min(gsd, dem_spacing)
        area = (cols_d - 1) * (rows_d - 1) * dem_spacing ** 2
        grid = max(grid, math.sqrt(area / _MAX_GRID_SAMPLES))
    ncols = int(math.floor((cols_d - 1) * dem_spacing / grid + 1e-9)) + 1
    nrows = int(math.floor((rows_d - 1) * dem_spacing / grid + 1e-9)) + 1
    if ncols < 2 or nrows < 2 or ncols * nrows > 4 * _MAX_GRID_SAMPLES:
        raise ConfigError(
            f"terrain.grid_spacing_m = {grid:g} m gives a {nrows} x {ncols} grid: choose a spacing between "
            f"{dem_spacing * max(cols_d, rows_d) / 4000:.3g} and {dem_spacing * (min(cols_d, rows_d) - 1):.3g} m"
        )
    if (ncols, nrows) != (cols_d, rows_d) or abs(grid - dem_spacing) > 1e-12 * dem_spacing:
        from scipy import ndimage

        # both grids are centred on the product frame origin
        jj = (np.arange(ncols) - (ncols - 1) / 2) * grid / dem_spacing + (cols_d - 1) / 2
        ii = (np.arange(nrows) - (nrows - 1) / 2) * grid / dem_spacing + (rows_d - 1) / 2
        dem = ndimage.map_coordinates(dem, np.meshgrid(ii, jj, indexing="ij"), order=3, mode="nearest")
    albedo = _albedo(cfg, dem.shape)
    terrain = terrain_from_dem(frame, dem, spacing=grid, albedo=albedo)
    zmax = float(terrain.heights.max())
    for k, pose in enumerate(poses):
        if float(terrain.local_from_fixed(pose.position)[2]) <= zmax:
            raise ConfigError(
                f"{orbit_key}: frame {k + 1} (t = {times[k]:.3f} s) is below the top of the terrain "
                f"({zmax:.0f} m): raise the orbit or lower terrain.relief_scale"
            )
    # every frame must see terrain
    for k, pose in enumerate(poses):
        cover = _coverage(terrain, camera, pose, 24)
        if cover == 0:
            raise ConfigError(
                f"frame {k + 1} (t = {times[k]:.3f} s) sees no terrain: the terrain covers x "
                f"{terrain.x_range} m, y {terrain.y_range} m of the product frame; enlarge terrain.dem_spacing_m "
                "(or omit it), or point the camera at the terrain (camera.mount_opk_deg, planet.lat_deg/lon_deg)"
            )
    # inertial unit
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise InputError(f"seed = {seed!r}: give an integer >= 0")
    s = int(cfg.seed if seed is None else seed)
    rng = np.random.default_rng(np.random.SeedSequence([s, 101]))
    iu = cfg.inertial_unit
    bias = np.asarray(iu.bias_m, float)
    if iu.bias_frame == "local":
        bias = frame.R_fixed_from_local @ bias
    d_meas = d_true + bias + rng.normal(0.0, iu.noise_sigma_m, 3) if iu.noise_sigma_m > 0 else d_true + bias
    sun = sun_direction(t.sun_elevation_deg * DEGREE, t.sun_azimuth_deg * DEGREE)
    return SceneGeometry(cfg, body, frame, camera, times, positions, velocities, poses, float(t_d), d_true,
                         d_vel, d_meas, terrain, sun, dem_spacing, s)


def _height_above_frame(pose: Pose, frame) -> float:
    """Height (m) of a projection centre above the product-frame origin along its vertical."""
    return float(np.dot(pose.position - frame.origin_fixed, frame.R_fixed_from_local[:, 2]))


def _local_rays(terrain: Terrain, camera: Camera, pose: Pose, colrow):
    d = camera.ray_from_photo(camera.photo_from_pixel(colrow)) @ pose.rotation.T @ terrain.R_fixed_from_local
    o = terrain.local_from_fixed(pose.position)
    return o, d


def _coverage(terrain: Terrain, camera: Camera, pose: Pose, n: int) -> float:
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


def _check_points(geom: SceneGeometry, count: int):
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


# --------------------------------------------------------------------------- manifest
@dataclass(frozen=True, eq=False)
class Manifest:
    """A simulation's manifest.json, read back, with helpers to rebuild the truth objects.

    Attributes
    ----------
    path : Path
        The manifest.json file.
    data : dict
        Its content (schema in docs/simulation.md).
    """

    path: Path
    data: dict = field(repr=False)

    @property
    def out_dir(self) -> Path:
        """The simulation folder."""
        return self.path.parent

    @property
    def frames(self) -> list[dict]:
        """The frame records."""
        return self.data["frames"]

    @property
    def image_paths(self) -> list[Path]:
        """Absolute paths of the frames, in order."""
        return [self.out_dir / f["image"] for f in self.frames]

    @property
    def truth_dem_path(self) -> Path:
        """Path of truth_dem.tif."""
        return self.out_dir / self.data["truth_dem"]

    @property
    def check_points_path(self) -> Path:
        """Path of check_points.csv."""
        return self.out_dir / self.data["check_points"]

    def camera(self) -> Camera:
        """The :class:`Camera` of the frames (SI units)."""
        return camera_from_config(CameraConfig.model_validate(self.data["camera"]))

    def poses(self) -> list[Pose]:
        """True body-fixed poses of the frames. Convention: R_object_from_camera."""
        return [Pose(f["position_m"], np.asarray(f["R_object_from_camera"], float)) for f in self.frames]

    def product_frame(self):
        """The :class:`~monostereo.planet.LocalTangentFrame` of the truth DEM."""
        from monostereo.planet import LocalTangentFrame, get_body

        p = self.data["product_frame"]
        return LocalTangentFrame(get_body(p["body"]), p["lat_deg"] * DEGREE, p["lon_deg"] * DEGREE,
                                 p["h_m"], p["shape"])

    def check_points(self) -> dict:
        """The truth correspondences of check_points.csv as arrays.

        Returns
        -------
        dict
            ``point_id`` (N,) int; ``xyz_fixed`` (N, 3) body-fixed (m); ``xyz_local`` (N, 3)
            product frame (m); ``colrow`` (n_frames, N, 2) true pixels, NaN where the point
            is outside the frame or occluded.
        """
        with open(self.check_points_path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        n = len(self.frames)
        num = lambda v: float(v) if v != "" else np.nan  # noqa: E731
        colrow = np.array([[[num(r[f"col_{k + 1}"]), num(r[f"row_{k + 1}"])] for r in rows] for k in range(n)])
        return {
            "point_id": np.array([int(r["point_id"]) for r in rows], dtype=int),
            "xyz_fixed": np.array([[float(r[k]) for k in ("X_m", "Y_m", "Z_m")] for r in rows]).reshape(-1, 3),
            "xyz_local": np.array([[float(r[k]) for k in ("x_m", "y_m", "z_m")] for r in rows]).reshape(-1, 3),
            "colrow": colrow.reshape(n, len(rows), 2),
        }

    def read_images(self) -> list[np.ndarray]:
        """The frames as arrays (uint8 or uint16, row 0 at the top)."""
        from monostereo.io.raster import read_image

        return [read_image(p) for p in self.image_paths]

    def summary(self) -> dict:
        """Frames, base, height, B/H, overlap and ray rate (what ``--json`` prints)."""
        tr = self.data["trajectory"]
        return {
            "out_dir": str(self.out_dir),
            "frames": [f["image"] for f in self.frames],
            "base_m": tr["base_m"],
            "height_m": tr["height_m"],
            "base_to_height": tr["base_to_height"],
            "tilt_deg": tr["tilt_deg"],
            "footprint_overlap": self.data["footprint_overlap"],
            "terrain_coverage": [f["terrain_coverage"] for f in self.frames],
            "rays_per_second": self.data["render"]["rays_per_second"],
            "render_seconds": self.data["render"]["seconds"],
        }


def load_manifest(path) -> Manifest:
    """Read a manifest.json (or the folder holding one)."""
    p = Path(path)
    if p.is_dir():
        p = p / "manifest.json"
    if not p.is_file():
        raise InputError(f"no simulation manifest at {str(p)!r}: give a folder written by `monostereo simulate`")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"manifest {str(p)!r} is not UTF-8 text: give the manifest.json simulate wrote") from None
    except ValueError as exc:
        raise ConfigError(f"manifest {str(p)!r} is not valid JSON ({exc}): truncated or edited? rerun "
                          "`monostereo simulate`") from None
    if not isinstance(data, dict):
        raise ConfigError(f"manifest {str(p)!r} is a JSON {type(data).__name__}, not an object: give the "
                          "manifest.json simulate wrote")
    if data.get("schema") != SCHEMA:
        raise DataError(f"{str(p)!r} has schema {data.get('schema')!r}, expected {SCHEMA!r}")
    _check_manifest(p, data)
    return Manifest(p, data)


def _finite_numbers(v, shape: tuple) -> bool:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return False
    flat = v if not isinstance(v, list) else sum((x if isinstance(x, list) else [x] for x in v), [])
    if any(isinstance(x, (bool, str)) for x in (flat if isinstance(flat, list) else [flat])):
        return False
    return a.shape == shape and bool(np.all(np.isfinite(a)))


def _check_manifest(p: Path, data: dict) -> None:
    """The keys and types the readers of a manifest use (a truncated or edited file is named)."""
    where = f"manifest {str(p)!r}"
    for key, kind in (("camera", dict), ("frames", list), ("trajectory", dict), ("product_frame", dict),
                      ("truth_dem", str), ("check_points", str), ("render", dict)):
        if key not in data:
            raise ConfigError(f"{where} lacks {key!r}: truncated or edited? rerun `monostereo simulate`")
        if not isinstance(data[key], kind):
            raise ConfigError(f"{where}: {key!r} is a {type(data[key]).__name__}, expected a JSON "
                              f"{'object' if kind is dict else 'array' if kind is list else 'string'}")
    frames = data["frames"]
    if len(frames) < 2:
        raise ConfigError(f"{where}: 'frames' has {len(frames)} entries, a stereo pair needs 2")
    for k, fr in enumerate(frames):
        if not isinstance(fr, dict):
            raise ConfigError(f"{where}: frames[{k}] is not a JSON object")
        if not isinstance(fr.get("image"), str) or not fr["image"]:
            raise ConfigError(f"{where}: frames[{k}].image is missing or not a file name")
        for key, shape in (("position_m", (3,)), ("R_object_from_camera", (3, 3)), ("time_s", ())):
            if key in fr and not _finite_numbers(fr[key], shape):
                raise ConfigError(f"{where}: frames[{k}].{key} = {fr[key]!r}: expected finite numbers of shape {shape}")
        if "position_m" not in fr:
            raise ConfigError(f"{where}: frames[{k}] lacks 'position_m'")


def _vec(a) -> list:
    return [float(v) for v in np.asarray(a, float).ravel()]


def _manifest_dict(geom: SceneGeometry, images: list[str], rend, overlap: float) -> dict:
    from monostereo import __version__

    cfg = geom.scene
    n = len(geom.times)
    names = ["S1"] + (["Sm"] if n == 3 else [f"M{k}" for k in range(1, n - 1)]) + ["S2"]
    frames = []
    for k, pose in enumerate(geom.poses):
        frames.append({
            "index": k + 1,
            "name": names[k],
            "image": images[k],
            "time_s": float(geom.times[k]),
            "exposure_ms": cfg.camera.exposure_ms,
            "bit_depth": cfg.render.bit_depth,
            "position_m": _vec(pose.position),
            "velocity_m_s": _vec(geom.velocities[k]),
            "opk_deg": _vec(np.degrees(pose.opk)),
            "quaternion_wxyz": _vec(quaternion_from_rotation(pose.rotation)),
            "R_object_from_camera": pose.rotation.tolist(),
            "terrain_coverage": float(rend.coverage[k]),
        })
    body = geom.body
    c = cfg.camera
    nz = cfg.render.noise
    rays, secs = int(rend.rays), float(rend.seconds)
    t = geom.terrain
    return {
        "schema": SCHEMA,
        "software": f"monostereo {__version__}",
        "seed": geom.rng_seed,
        "scene_file": "scene.toml",
        "body": {"name": body.name, "equatorial_radius_m": body.equatorial_radius_m,
                 "polar_radius_m": body.polar_radius_m, "gm_m3_s2": body.gm_m3_s2,
                 "rotation_rate_rad_s": body.rotation_rate_rad_s},
        "object_frame": "body-fixed",
        "product_frame": {"body": body.name, "lat_deg": math.degrees(geom.frame.lat),
                          "lon_deg": math.degrees(geom.frame.lon), "h_m": geom.frame.h, "shape": geom.frame.shape,
                          "origin_fixed_m": _vec(geom.frame.origin_fixed),
                          "R_fixed_from_local": np.asarray(geom.frame.R_fixed_from_local).tolist()},
        "camera": {"focal_length_mm": c.focal_length_mm, "pixel_pitch_um": c.pixel_pitch_um,
                   "image_size_px": list(c.image_size_px), "principal_point_mm": list(c.principal_point_mm),
                   "focal_length_y_mm": c.focal_length_y_mm, "distortion": c.distortion.model_dump()},
        "frames": frames,
        "trajectory": {
            "S1_m": _vec(geom.positions[0]), "D_m": _vec(geom.d_true), "S2_m": _vec(geom.positions[-1]),
            "t_S1_s": float(geom.times[0]), "t_D_s": geom.t_d, "t_S2_s": float(geom.times[-1]),
            "D_velocity_m_s": _vec(geom.d_velocity),
            "D_measured_m": _vec(geom.d_measured),
            "inertial_unit": {"bias_m": list(cfg.inertial_unit.bias_m), "bias_frame": cfg.inertial_unit.bias_frame,
                              "noise_sigma_m": cfg.inertial_unit.noise_sigma_m},
            "epoch_s": cfg.orbit.epoch_s,
            "base_m": geom.base, "height_m": geom.height, "base_to_height": geom.base / geom.height,
            "tilt_deg": math.degrees(geom.tilt), "attitude_law": cfg.attitude.law,
            "mount_opk_deg": list(c.mount_opk_deg),
        },
        "terrain": {"dem": cfg.terrain.dem, "dem_spacing_m": geom.dem_spacing, "grid_spacing_m": t.spacing,
                    "relief_scale": cfg.terrain.relief_scale,
                    "shape_rows_cols": list(t.shape), "x_range_m": list(t.x_range), "y_range_m": list(t.y_range),
                    "z_range_m": [float(t.heights.min()), float(t.heights.max())],
                    "sun_elevation_deg": cfg.terrain.sun_elevation_deg, "sun_azimuth_deg": cfg.terrain.sun_azimuth_deg,
                    "sun_direction_local": _vec(geom.sun_local), "shadows": cfg.terrain.shadows},
        "render": {"samples_per_pixel": cfg.render.samples_per_pixel,
                   "noise": nz.model_dump() if nz.enabled else None,
                   "rays": rays, "seconds": secs, "rays_per_second": rays / secs if secs > 0 else None},
        "footprint_overlap": overlap,
        "truth_dem": "truth_dem.tif",
        "check_points": "check_points.csv",
    }


#: The stages of a simulation on the one runner (:class:`monostereo.pipeline.stages.StageRunner`):
#: records in ``OUT/stages/NN_name``; ``--from 2`` reuses the frames when the scene is unchanged.
STAGES = ((1, "render"), (2, "truth"))


@dataclass
class RenderRecord:
    """Stage 1: the frames (n, H, W) as written, their terrain coverage, primary rays and ray-casting time (s)."""

    images: np.ndarray
    coverage: list
    rays: int
    seconds: float


@dataclass
class TruthRecord:
    """Stage 2: the footprint overlap, the check points (body-fixed m) and their pixels (n_frames, N, 2)."""

    overlap: float
    xyz: np.ndarray
    px: np.ndarray


_RECORDS = {"render": RenderRecord, "truth": TruthRecord}


def stage_digests(cfg: SceneConfig) -> dict[str, str]:
    """The inputs digest of the two stages (chained): the whole validated scene (seed included)
    and the DEM and albedo files by content; the truth stage reads nothing more."""
    t = cfg.terrain
    files = [file_digest(cfg.resolve(t.dem)) if t.dem != "default" else "default",
             file_digest(cfg.resolve(t.albedo)) if isinstance(t.albedo, str) and t.albedo != "moon" else None]
    return chained_digests(STAGES, {"render": [cfg.model_dump(mode="json"), files]})


def _render_stage(geom: SceneGeometry, cfg: SceneConfig, noise, out: Path, names: list, progress) -> RenderRecord:
    """Render every frame (seeded per frame), write it to ``out``; an item event per frame."""
    from monostereo.io.raster import write_image

    seeds = np.random.SeedSequence([geom.rng_seed, 303]).generate_state(len(geom.poses))
    images, coverage, rays, secs = [], [], 0, 0.0
    total = len(geom.poses)
    for k, pose in enumerate(geom.poses):
        r = render(geom.terrain, geom.camera, pose, samples=cfg.render.samples_per_pixel,
                   shadows=cfg.terrain.shadows, sun_dir=geom.sun_local, noise=noise,
                   bit_depth=cfg.render.bit_depth, seed=int(seeds[k]))
        write_image(out / names[k], r.image)
        images.append(r.image)
        coverage.append(float(r.hit.mean()))
        rays += r.rays
        secs += r.seconds
        report(progress, "simulate", "render", 1, len(STAGES), done=k + 1, items=total)
    return RenderRecord(np.stack(images), coverage, rays, secs)


def _truth_stage(geom: SceneGeometry, cfg: SceneConfig) -> TruthRecord:
    """The footprint overlap and the visible check points."""
    overlap = footprint_overlap(geom)
    xyz, px = _check_points(geom, cfg.check_points.count)
    return TruthRecord(overlap, np.asarray(xyz, dtype=float), np.asarray(px, dtype=float))


def run_scene(
    scene,
    out_dir,
    *,
    seed: int | None = None,
    progress: Progress | None = None,
    scene_text: str | None = None,
    overwrite: bool = False,
    start: int = 1,
) -> Manifest:
    """Run a scene: render every frame and write the output folder (atomically).

    Parameters
    ----------
    scene : SceneConfig or path of a scene TOML
    out_dir : path
        The output folder (:class:`monostereo.io.atomic.OutputFolder`: locked; a previous
        simulation's products there are replaced together; a folder holding other files is
        refused unless ``overwrite``, which leaves those files alone).
    seed : int, optional
        Overrides the scene's ``seed`` (noise, inertial unit, check points).
    progress : callable, optional
        ``progress(ProgressEvent)`` (:mod:`monostereo.pipeline.stages`): the scene's geometry,
        the stages ``render`` (an item per rendered frame) and ``truth``, each with its wall time.
    scene_text : str, optional
        The TOML to write as ``OUT/scene.toml`` (default: the validated scene, with file
        paths made absolute so that the copy runs from anywhere).
    overwrite : bool
        Accept an output folder holding files simulate did not write (``--overwrite``).
    start : int
        ``--from``: 2 reuses the rendered frames of ``OUT/stages`` when the scene (and its
        files) are unchanged (else they are rendered again); 1 renders everything.

    Returns
    -------
    Manifest

    Convention: see the module docstring (body-fixed object frame, ENU product frame).
    """
    from monostereo.io.raster import write_geotiff, write_image
    from monostereo.io.atomic import atomic_write_text

    cfg = scene if isinstance(scene, SceneConfig) else load_scene(scene)
    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    report(progress, "simulate", "scene")
    geom = build_scene(cfg, seed=seed)
    report(progress, "simulate", "scene", seconds=time.perf_counter() - t0)
    if seed is not None:
        cfg = cfg.model_copy(update={"seed": int(seed)})
    if scene_text is None:
        scene_text = scene_to_toml(_absolute_paths(cfg))
    from monostereo.io.atomic import OutputFolder

    nz = cfg.render.noise
    noise = NoiseModel(nz.signal_e, nz.full_well_e, nz.read_noise_e, nz.photon_noise) if nz.enabled else None
    ext = "png" if cfg.render.bit_depth == 8 else "tif"
    names = [f"frame_{k + 1:02d}.{ext}" for k in range(len(geom.poses))]
    with OutputFolder(out_dir, command="simulate", overwrite=overwrite, internal=("stages",)) as folder:
        tmp = folder.run_dir
        with StageRunner(out_dir, command="simulate", stages=STAGES, classes=_RECORDS, digests=stage_digests(cfg),
                         start=start, progress=progress) as runner:
            if "render" in runner.reused:  # the frames of the reused stage, unchanged
                folder.carry(names)
                for name, img in zip(names, runner.records["render"].images):
                    if not (tmp / name).exists():
                        write_image(tmp / name, img)
            rend = runner.run("render", lambda: _render_stage(geom, cfg, noise, tmp, names, progress))
            truth = runner.run("truth", lambda: _truth_stage(geom, cfg))
        runner.announce()
        _write_check_points(tmp / "check_points.csv", truth.xyz, truth.px)
        heights, transform = geom.terrain.north_up()
        write_geotiff(tmp / "truth_dem.tif", heights, transform, local_tangent_crs(geom.frame), nodata=None, dtype="float64",
                      units="metre", band_descriptions=["z_up (m) in the product frame"],
                      tags={"MONOSTEREO_SCHEMA": SCHEMA})
        atomic_write_text(tmp / "scene.toml", scene_text)
        data = _manifest_dict(geom, names, rend, truth.overlap)
        atomic_write_text(tmp / "manifest.json", json.dumps(data, indent=2, allow_nan=False))
        folder.commit(seed=geom.rng_seed, stages_reused=runner.reused, stages_rerun=runner.rerun)
    return Manifest(out_dir / "manifest.json", data)


def _absolute_paths(cfg: SceneConfig) -> SceneConfig:
    t = cfg.terrain
    update = {}
    if t.dem != "default":
        update["dem"] = str(cfg.resolve(t.dem).resolve())
    if isinstance(t.albedo, str) and t.albedo != "moon":
        update["albedo"] = str(cfg.resolve(t.albedo).resolve())
    return cfg.model_copy(update={"terrain": t.model_copy(update=update)}) if update else cfg


def with_image_size(cfg: SceneConfig, width: int) -> SceneConfig:
    """The scene with frames ``width`` pixels wide, field of view kept (the pitch scales)."""
    c = cfg.camera
    if not (isinstance(width, int) and 8 <= width <= 16384):
        raise ConfigError(f"size = {width!r}: give a frame width between 8 and 16384 pixels")
    w, h = c.image_size_px
    factor = w / width
    cam = c.model_copy(update={"image_size_px": (width, max(8, round(h / factor))),
                               "pixel_pitch_um": c.pixel_pitch_um * factor})
    return cfg.model_copy(update={"camera": cam})


def _write_check_points(path: Path, xyz, px) -> None:
    n_frames = px.shape[0]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    header = ["point_id", "X_m", "Y_m", "Z_m", "x_m", "y_m", "z_m"]
    for k in range(n_frames):
        header += [f"col_{k + 1}", f"row_{k + 1}"]
    w.writerow(header)
    for i in range(len(xyz)):
        row = [i + 1] + [repr(float(v)) for v in xyz[i]]
        for k in range(n_frames):
            c, r = px[k, i]
            row += ["", ""] if not np.isfinite(c) else [repr(float(c)), repr(float(r))]
        w.writerow(row)
    from monostereo.io.atomic import atomic_write_text

    atomic_write_text(path, buf.getvalue())


def simulate_default(
    out_dir,
    *,
    size: int = 512,
    seed: int | None = None,
    progress: Progress | None = None,
    overwrite: bool = False,
    start: int = 1,
    **overrides,
) -> Manifest:
    """Write the default scene (the Moon, 50 km, two velocity-attitude frames) to ``out_dir``.

    Parameters
    ----------
    out_dir : path
    size : int
        Frame size in pixels (square); the field of view is kept (pixel pitch scales), so
        the geometry is the same at every size. 256-512 px renders in well under a second.
    seed : int, optional
    progress : callable, optional
        ``progress(ProgressEvent)``, as :func:`run_scene`.
    start : int
        ``--from``, as :func:`run_scene`.
    **overrides : dict
        Sections to update, e.g. ``render={"samples_per_pixel": 1}`` or
        ``frames={"count": 3, "base_to_height": 0.3}`` (merged into the default TOML).

    Returns
    -------
    Manifest
    """
    import tomllib

    text = default_scene_toml(size=size)
    data = tomllib.loads(text)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            merged = dict(data[key])
            merged.update(value)
            if key == "frames" and "times_s" in value:
                merged.pop("base_to_height", None)
            data[key] = merged
        else:
            data[key] = value
    cfg = parse_scene(data, source="(default scene)")
    if seed is not None:
        text = text.replace(f"seed = {cfg.seed}", f"seed = {int(seed)}", 1)
    return run_scene(cfg, out_dir, seed=seed, progress=progress, scene_text=None if overrides else text,
                     overwrite=overwrite, start=start)
