"""Pipeline stage ``simulate``: run a scene file -> frames, manifest.json, truth DEM, check points.

The scene's geometry once built (:class:`~monostereo.simulate.scene.SceneGeometry`, overlap,
visibility, check points) lives in :mod:`monostereo.simulate.scene`; the manifest and the
check-point file in :mod:`monostereo.io.simulation` (both re-exported here). The two stages
(``render``, ``truth``) run on :class:`monostereo.pipeline.stages.StageRunner`.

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

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from monostereo.errors import ConfigError, InputError, MonostereoError
from monostereo.geometry.angles import angle_between
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotation import rotation_from_opk
from monostereo.io.jobfile import camera_from_config
from monostereo.io.products import read_dem
from monostereo.simulate.render import NoiseModel, render
from monostereo.io.scene import SceneConfig, default_scene_toml, load_scene, parse_scene, scene_to_toml
from monostereo.pipeline.stages import Progress, StageRunner, chained_digests, file_digest, report
from monostereo.planet import local_tangent_crs
from monostereo.io.simulation import SCHEMA, Manifest, load_manifest, manifest_dict, write_check_points
from monostereo.simulate.scene import (
    SceneGeometry,
    check_points,
    footprint_overlap,
    height_above_frame,
    sphere_footprint,
    terrain_coverage,
    visible_pixels,
)
from monostereo.simulate.terrain import (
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

#: Largest terrain grid the automatic grid spacing produces (samples).
_MAX_GRID_SAMPLES = 16_000_000


# --------------------------------------------------------------------------- geometry
def _camera(cfg) -> Camera:
    return camera_from_config(cfg.camera)


def _read_attitude_table(path: Path, frame: str, epoch_s: float):
    """An AttitudeTable from a CSV ``t_s,qw,qx,qy,qz`` (times after the scene epoch, s): :func:`monostereo.io.tables.read_attitude_table`."""
    from monostereo.io.tables import read_attitude_table

    if not path.is_file():
        raise ConfigError(f"attitude.table = {str(path)!r} does not exist: give the CSV path relative to the scene file")
    try:
        return read_attitude_table(path, frame=frame, time_offset_s=epoch_s)
    except MonostereoError as exc:
        raise ConfigError(f"attitude.table {str(path)!r}: {exc}") from None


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
        body = get_body(cfg.planet.name)
    except MonostereoError as exc:
        raise ConfigError(f"planet.name = {cfg.planet.name!r}: {exc}") from None
    camera = _camera(cfg)
    mount = rotation_from_opk(*(np.asarray(cfg.attitude.mount_opk_deg) * DEGREE))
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
    gsd = camera.pitch_m * height_above_frame(poses[0], frame) / camera.fx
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
        cover = terrain_coverage(terrain, camera, pose, 24)
        if cover == 0:
            raise ConfigError(
                f"frame {k + 1} (t = {times[k]:.3f} s) sees no terrain: the terrain covers x "
                f"{terrain.x_range} m, y {terrain.y_range} m of the product frame; enlarge terrain.dem_spacing_m "
                "(or omit it), or point the camera at the terrain (attitude.mount_opk_deg, planet.lat_deg/lon_deg)"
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
    xyz, px = check_points(geom, cfg.check_points.count)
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
    geom = build_scene(cfg, seed=seed)
    scene_seconds = time.perf_counter() - t0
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
        # reported once the output folder is accepted: a refused folder is one line of error, nothing else
        report(progress, "simulate", "scene", seconds=scene_seconds)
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
        write_check_points(tmp / "check_points.csv", truth.xyz, truth.px)
        heights, transform = geom.terrain.north_up()
        write_geotiff(tmp / "truth_dem.tif", heights, transform, local_tangent_crs(geom.frame), nodata=None, dtype="float64",
                      units="metre", band_descriptions=["z_up (m) in the product frame"],
                      tags={"MONOSTEREO_SCHEMA": SCHEMA})
        atomic_write_text(tmp / "scene.toml", scene_text)
        data = manifest_dict(geom, names, rend, truth.overlap)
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
