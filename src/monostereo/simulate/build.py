"""A scene's geometry built from its typed SI inputs: orbit, frame times, poses, terrain, inertial unit.

:class:`SceneSpec` is a scene file turned into SI values once, at the io boundary
(:func:`monostereo.io.scene_inputs.scene_spec`: the body, the camera, the mount, the orbit's
state at the epoch as given, the attitude law's rotations or table, the terrain's heights and
albedo as arrays); :func:`build_scene_geometry` makes the :class:`~monostereo.simulate.scene.SceneGeometry`
of it: it propagates the orbit in the inertial frame (two-body,
:func:`monostereo.orbit.propagate_kepler`), turns it into the body-fixed frame with the
planet's rotation (the paper's "one relative motion"), spaces the frames for the asked
base-to-height ratio, orients the camera by the attitude law, builds the terrain in the
product frame and checks that every frame sees it.

Convention:
    * Object frame = body-fixed frame of the scene's body (m); poses store the projection
      centre and R_object_from_camera = R_law @ mount (mount = R_body_from_camera).
    * Product frame = :class:`~monostereo.planet.LocalTangentFrame` at (lat, lon) on the
      body's sphere (x east, y north, z up), or under D when no (lat, lon) is given.
    * Times are seconds after the scene epoch (``epoch_s`` s after J2000 TDB); the inertial
      and table laws take ``epoch_s + t``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from monostereo.errors import ConfigError, MonostereoError
from monostereo.geometry.angles import angle_between
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.simulate.scene import SceneGeometry, height_above_frame, sphere_footprint, terrain_coverage
from monostereo.simulate.terrain import moon_albedo, sun_direction, terrain_from_dem

__all__ = ["OrbitSpec", "SceneSpec", "build_scene_geometry", "inertial_state_at_epoch", "fixed_states"]

#: Largest terrain grid the automatic grid spacing produces (samples).
MAX_GRID_SAMPLES = 16_000_000


@dataclass(frozen=True, eq=False)
class OrbitSpec:
    """The orbit's state at the epoch, as the scene gives it (SI).

    ``key`` names the way (for messages): ``"orbit.altitude_km"`` (a circular orbit of
    ``altitude`` m over the product frame's origin, flying towards ``heading`` rad from north),
    ``"orbit.elements"`` (``elements`` = a m, e, i, raan, argp, nu rad) or ``"orbit.state"``
    (``position`` m, ``velocity`` m/s in the ``state_frame`` "inertial" or "fixed").
    ``epoch_s``: time 0 of the scene in s after J2000 TDB.
    """

    key: str
    epoch_s: float = 0.0
    altitude: float | None = None
    heading: float = 0.0
    elements: tuple | None = None
    position: np.ndarray | None = None
    velocity: np.ndarray | None = None
    state_frame: str = "inertial"


@dataclass(frozen=True, eq=False)
class SceneSpec:
    """A scene in SI values (made once from the scene file at the io boundary).

    Attributes
    ----------
    scene : object
        The validated scene file (kept in :attr:`SceneGeometry.scene` for the manifest).
    body : Body
    camera : Camera
    mount : (3, 3) array
        R_body_from_camera.
    lat, lon : float or None
        The product frame's origin (rad); None: under D.
    orbit : OrbitSpec
    law : str
        The attitude law: "velocity", "nadir", "inertial" (``R_inertial``: R_inertial_from_camera
        before the mount) or "table" (``table``: an :class:`~monostereo.orbit.AttitudeTable`
        whose times are s after J2000).
    times : (n,) array or None
        The frame times (s); None: ``count`` frames spaced for ``base_to_height``.
    dem : (H, W) array
        The terrain's heights as read (m, row 0 north; no nodata left).
    relief_scale : float
    dem_spacing, grid_spacing : float or None
        The DEM's sample spacing on the body and the terrain grid's (m); None: automatic.
    albedo : float, "moon" or (h, w) array
        A constant, scikit-image's moon, or an image resampled onto the terrain grid.
    footprint_margin : float
        The terrain's extent beyond the frames' footprints (fraction).
    sun_elevation, sun_azimuth : float
        rad (azimuth from north towards east).
    bias : (3,) array
        The inertial unit's bias (m) in ``bias_frame`` ("fixed" or "local"); ``noise_sigma`` (m).
    seed : int
        The seed in effect.
    """

    scene: object
    body: object
    camera: Camera
    mount: np.ndarray
    lat: float | None
    lon: float | None
    orbit: OrbitSpec
    law: str
    R_inertial: np.ndarray | None
    table: object
    times: np.ndarray | None
    base_to_height: float | None
    count: int
    dem: np.ndarray
    relief_scale: float
    dem_spacing: float | None
    grid_spacing: float | None
    albedo: object
    footprint_margin: float
    sun_elevation: float
    sun_azimuth: float
    bias: np.ndarray
    bias_frame: str
    noise_sigma: float
    seed: int


def inertial_state_at_epoch(body, orbit: OrbitSpec, frame_lat_lon):
    """(r, v) inertial (m, m/s) at t = 0 (the epoch), and ``orbit.key`` for messages.

    ``frame_lat_lon``: the product frame's origin (rad), over which a circular orbit
    (``orbit.altitude``) starts.
    """
    from monostereo.orbit import state_from_elements
    from monostereo.planet import R_fixed_from_enu, R_inertial_from_fixed, ecef_from_lla

    mu = body.gm_m3_s2
    R_if = R_inertial_from_fixed(orbit.epoch_s, body)
    if orbit.altitude is not None:
        lat, lon = frame_lat_lon
        r_f = ecef_from_lla(lat, lon, orbit.altitude, body, shape="sphere")
        enu = R_fixed_from_enu(lat, lon)
        h = orbit.heading
        direction = enu[:, 0] * math.sin(h) + enu[:, 1] * math.cos(h)
        r_i = R_if @ r_f
        v_i = R_if @ direction * math.sqrt(mu / np.linalg.norm(r_f))
        return r_i, v_i, orbit.key
    if orbit.elements is not None:
        r_i, v_i = state_from_elements(*orbit.elements, mu)
        return np.asarray(r_i, float), np.asarray(v_i, float), orbit.key
    r, v = orbit.position, orbit.velocity
    if orbit.state_frame == "fixed":
        from monostereo.orbit.relative import inertial_from_fixed_state

        r, v = inertial_from_fixed_state(r, v, orbit.epoch_s, body)
    return r, v, orbit.key


def fixed_states(r0, v0, t, epoch_s: float, body):
    """Body-fixed (r, v) (n, 3) at scene times t (s after the epoch) of the inertial state (r0, v0) at t = 0."""
    from monostereo.orbit.relative import fixed_trajectory_kepler

    t = np.atleast_1d(np.asarray(t, dtype=float))
    r_f, v_f = fixed_trajectory_kepler(r0, v0, t, body, epoch=epoch_s)
    return np.asarray(r_f).reshape(len(t), 3), np.asarray(v_f).reshape(len(t), 3)


def _frame_times(spec: SceneSpec, r0, v0, frame_up_origin) -> np.ndarray:
    """The given frame times, or ``count`` frames centred on t = 0 whose first-to-last chord is
    ``base_to_height`` times D's height (the chord refined by a few secant steps)."""
    if spec.times is not None:
        return np.asarray(spec.times, dtype=float)
    body, epoch = spec.body, spec.orbit.epoch_s
    r_d, v_d = fixed_states(r0, v0, [0.0], epoch, body)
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
    base = spec.base_to_height * height
    dt = base / np.linalg.norm(v_d[0])
    for _ in range(6):
        r, _v = fixed_states(r0, v0, [-dt / 2, dt / 2], epoch, body)
        chord = np.linalg.norm(r[1] - r[0])
        if not chord > 0:
            raise ConfigError("the spacecraft does not move relative to the body: check the orbit")
        dt *= base / chord
    return np.linspace(-dt / 2, dt / 2, spec.count)


def _frame_attitudes(spec: SceneSpec, positions, velocities, times) -> np.ndarray:
    """R_object_from_camera (n, 3, 3), body-fixed, of every frame by the scene's attitude law.

    Convention: R = R_law @ mount; ``inertial`` and ``table`` take the time since J2000 as
    ``epoch_s + time_s``.
    """
    from monostereo.orbit import attitude

    t = spec.orbit.epoch_s + np.asarray(times, dtype=float)
    if spec.law == "inertial":
        return attitude("inertial", t=t, R_inertial=spec.R_inertial, body=spec.body, mount=spec.mount)
    if spec.law == "table":
        return attitude("table", t=t, table=spec.table, body=spec.body, mount=spec.mount)
    return attitude(spec.law, positions, velocities, mount=spec.mount)


def _albedo_grid(albedo, shape) -> np.ndarray:
    """The terrain's albedo on a grid of ``shape``: a constant, the moon, or an image resampled (bilinear)."""
    if isinstance(albedo, (int, float)):
        return np.full(shape, float(albedo))
    if isinstance(albedo, str):  # "moon"
        return moon_albedo(shape)
    from scipy import ndimage

    img = np.asarray(albedo)
    rows, cols = shape
    ii = np.linspace(0, img.shape[0] - 1, rows)
    jj = np.linspace(0, img.shape[1] - 1, cols)
    g = ndimage.map_coordinates(img, np.meshgrid(ii, jj, indexing="ij"), order=1, mode="nearest")
    return moon_albedo(shape, source=g)


def _terrain_grid(spec: SceneSpec, half_x: float, half_y: float, gsd: float):
    """The terrain's heights (m, median removed, relief scaled) on its grid, the grid spacing
    and the DEM's sample spacing (m); resampled (cubic) when the grid differs from the DEM's."""
    dem = (spec.dem - np.median(spec.dem)) * spec.relief_scale
    rows_d, cols_d = dem.shape
    if spec.dem_spacing is not None:
        dem_spacing = float(spec.dem_spacing)
    else:
        dem_spacing = max(2 * half_x / (cols_d - 1), 2 * half_y / (rows_d - 1))
    if spec.grid_spacing is not None:
        grid = float(spec.grid_spacing)
    else:
        grid = min(gsd, dem_spacing)
        area = (cols_d - 1) * (rows_d - 1) * dem_spacing ** 2
        grid = max(grid, math.sqrt(area / MAX_GRID_SAMPLES))
    ncols = int(math.floor((cols_d - 1) * dem_spacing / grid + 1e-9)) + 1
    nrows = int(math.floor((rows_d - 1) * dem_spacing / grid + 1e-9)) + 1
    if ncols < 2 or nrows < 2 or ncols * nrows > 4 * MAX_GRID_SAMPLES:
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
    return dem, grid, dem_spacing


def build_scene_geometry(spec: SceneSpec) -> SceneGeometry:
    """Validate a scene's geometry and build its terrain, camera and poses (no rendering).

    Raises
    ------
    ConfigError
        Naming the key: a trajectory below the surface, a camera looking away from the
        terrain or beyond the limb, a frame that sees no terrain.
    """
    from monostereo.planet import LocalTangentFrame, lla_from_ecef

    body, camera, lat, lon = spec.body, spec.camera, spec.lat, spec.lon
    orbit_key = spec.orbit.key
    epoch = spec.orbit.epoch_s
    r0, v0, _ = inertial_state_at_epoch(body, spec.orbit, (lat, lon))
    up_origin = None
    if lat is not None:
        frame = LocalTangentFrame(body, lat, lon)
        up_origin = (frame.R_fixed_from_local[:, 2], frame.origin_fixed)
    times = _frame_times(spec, r0, v0, up_origin)
    t_d = 0.5 * (times[0] + times[-1])
    r_all, v_all = fixed_states(r0, v0, np.concatenate([times, [t_d]]), epoch, body)
    positions, velocities = r_all[:-1], v_all[:-1]
    d_true, d_vel = r_all[-1], v_all[-1]
    if lat is None:
        la, lo, _ = lla_from_ecef(d_true, body, shape="sphere")
        frame = LocalTangentFrame(body, float(la), float(lo))
    rc = float(np.linalg.norm(frame.origin_fixed))
    # the trajectory must stay above the surface: sample the arc between the frames
    t_arc = np.linspace(times[0], times[-1], 64)
    r_arc, _ = fixed_states(r0, v0, t_arc, epoch, body)
    alt_arc = np.linalg.norm(r_arc, axis=1) - body.sphere_radius_m
    if alt_arc.min() <= 0:
        k = int(np.argmin(alt_arc))
        raise ConfigError(
            f"{orbit_key}: the trajectory is {alt_arc[k]:.0f} m from the reference surface at t = {t_arc[k]:.2f} s, "
            "below the surface: raise the orbit"
        )
    try:
        R = _frame_attitudes(spec, positions, velocities, times)
    except MonostereoError as exc:
        raise ConfigError(f"attitude.law = {spec.law!r}: {exc}") from None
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
                "attitude.law and attitude.mount_opk_deg"
            )
        fp = sphere_footprint(frame, rc, pose, camera)
        if fp is None:
            raise ConfigError(
                f"frame {k + 1} (t = {times[k]:.3f} s) sees beyond the limb of {body.name} (some pixels see "
                "sky): point the camera closer to nadir (attitude.mount_opk_deg) or narrow the field of view"
            )
        footprints.append(fp)
    fp = np.concatenate(footprints)
    margin = 1.0 + spec.footprint_margin
    half_x = float(np.abs(fp[:, 0]).max()) * margin
    half_y = float(np.abs(fp[:, 1]).max()) * margin

    # ---- terrain
    gsd = camera.pitch_m * height_above_frame(poses[0], frame) / camera.fx
    dem, grid, dem_spacing = _terrain_grid(spec, half_x, half_y, gsd)
    terrain = terrain_from_dem(frame, dem, spacing=grid, albedo=_albedo_grid(spec.albedo, dem.shape))
    zmax = float(terrain.heights.max())
    for k, pose in enumerate(poses):
        if float(terrain.local_from_fixed(pose.position)[2]) <= zmax:
            raise ConfigError(
                f"{orbit_key}: frame {k + 1} (t = {times[k]:.3f} s) is below the top of the terrain "
                f"({zmax:.0f} m): raise the orbit or lower terrain.relief_scale"
            )
    # every frame must see terrain
    for k, pose in enumerate(poses):
        cover = terrain_coverage(terrain, camera, pose, 24)
        if cover == 0:
            raise ConfigError(
                f"frame {k + 1} (t = {times[k]:.3f} s) sees no terrain: the terrain covers x "
                f"{terrain.x_range} m, y {terrain.y_range} m of the product frame; enlarge terrain.dem_spacing_m "
                "(or omit it), or point the camera at the terrain (attitude.mount_opk_deg, planet.lat_deg/lon_deg)"
            )
    # inertial unit
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 101]))
    bias = spec.bias
    if spec.bias_frame == "local":
        bias = frame.R_fixed_from_local @ bias
    d_meas = d_true + bias + rng.normal(0.0, spec.noise_sigma, 3) if spec.noise_sigma > 0 else d_true + bias
    sun = sun_direction(spec.sun_elevation, spec.sun_azimuth)
    return SceneGeometry(spec.scene, body, frame, camera, times, positions, velocities, poses, float(t_d), d_true,
                         d_vel, d_meas, terrain, sun, dem_spacing, spec.seed)
