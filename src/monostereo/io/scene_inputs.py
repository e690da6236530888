"""A scene file turned into typed SI inputs, once, at the io boundary.

:func:`scene_spec` reads a validated :class:`~monostereo.io.scene.SceneConfig` (keys with units
in their names) and the files it names (the DEM, an albedo image, an attitude table) and returns
the :class:`~monostereo.simulate.build.SceneSpec` of SI values (m, s, rad, rotation matrices,
a :class:`~monostereo.geometry.camera.Camera`, a :class:`~monostereo.planet.bodies.Body`,
arrays) that :func:`monostereo.simulate.build.build_scene_geometry` builds the scene from, as
:mod:`monostereo.io.reconstruct_inputs` does for a reconstruction job.

Convention: the mount is R_body_from_camera (``attitude.mount_opk_deg``), ``inertial_opk_deg``
gives R_inertial_from_camera, both Rx(omega) Ry(phi) Rz(kappa); angles in rad, lengths in m;
an attitude table's times are turned into s after J2000 (``orbit.epoch_s`` + ``t_s``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from monostereo.errors import ConfigError, InputError, MonostereoError
from monostereo.geometry.rotation import rotation_from_opk
from monostereo.io.jobfile import camera_from_config
from monostereo.io.products import read_dem
from monostereo.io.scene import SceneConfig
from monostereo.simulate.build import OrbitSpec, SceneSpec
from monostereo.simulate.terrain import fill_nodata, jacksboro_dem
from monostereo.units import DEGREE, KILOMETRE

__all__ = ["scene_spec"]


def _read_attitude_table(path: Path, frame: str, epoch_s: float):
    """An AttitudeTable from a CSV ``t_s,qw,qx,qy,qz`` (times after the scene epoch, s): :func:`monostereo.io.tables.read_attitude_table`."""
    from monostereo.io.tables import read_attitude_table

    if not path.is_file():
        raise ConfigError(f"attitude.table = {str(path)!r} does not exist: give the CSV path relative to the scene file")
    try:
        return read_attitude_table(path, frame=frame, time_offset_s=epoch_s)
    except MonostereoError as exc:
        raise ConfigError(f"attitude.table {str(path)!r}: {exc}") from None


def _orbit(cfg: SceneConfig) -> OrbitSpec:
    o = cfg.orbit
    if o.altitude_km is not None:
        if o.altitude_km <= 0:
            raise ConfigError(f"orbit.altitude_km = {o.altitude_km}: the trajectory is below the surface; give a positive altitude")
        return OrbitSpec("orbit.altitude_km", o.epoch_s, altitude=o.altitude_km * KILOMETRE, heading=o.heading_deg * DEGREE)
    if o.elements is not None:
        e = o.elements
        return OrbitSpec("orbit.elements", o.epoch_s, elements=(e.a_km * KILOMETRE, e.e, e.i_deg * DEGREE,
                                                                e.raan_deg * DEGREE, e.argp_deg * DEGREE,
                                                                e.nu_deg * DEGREE))
    s = o.state
    return OrbitSpec("orbit.state", o.epoch_s, position=np.asarray(s.position_km, float) * KILOMETRE,
                     velocity=np.asarray(s.velocity_km_s, float) * KILOMETRE, state_frame=s.frame)


def _terrain_dem(cfg: SceneConfig) -> np.ndarray:
    t = cfg.terrain
    if t.dem == "default":
        return jacksboro_dem()
    path = cfg.resolve(t.dem)
    if not path.is_file():
        raise ConfigError(f"terrain.dem = {t.dem!r}: file {str(path)!r} does not exist; give an existing "
                          "GeoTIFF or .npz (relative to the scene file) or \"default\"")
    return fill_nodata(read_dem(path).z, path)


def _albedo(cfg: SceneConfig):
    """A number, ``"moon"``, or the image (any GDAL raster, north-up) of ``terrain.albedo``."""
    a = cfg.terrain.albedo
    if isinstance(a, (int, float)):
        if not a >= 0:
            raise ConfigError(f"terrain.albedo = {a!r}: give a number >= 0, \"moon\" or an image path")
        return a
    if a == "moon":
        return "moon"
    path = cfg.resolve(a)
    if not path.is_file():
        raise ConfigError(f"terrain.albedo = {a!r}: file {str(path)!r} does not exist; give \"moon\", a number or an image path")
    return fill_nodata(read_dem(path).z, path)


def scene_spec(cfg: SceneConfig, *, seed: int | None = None) -> SceneSpec:
    """The scene's SI inputs (files read); ``seed`` overrides the scene's.

    Raises
    ------
    ConfigError
        Naming the key: an unknown body, half a (lat, lon), an orbit below the surface, a
        missing DEM, albedo image or attitude table.
    InputError
        A ``seed`` that is not an integer >= 0.
    """
    from monostereo.planet import get_body

    try:
        body = get_body(cfg.planet.name)
    except MonostereoError as exc:
        raise ConfigError(f"planet.name = {cfg.planet.name!r}: {exc}") from None
    camera = camera_from_config(cfg.camera)
    att = cfg.attitude
    mount = rotation_from_opk(*(np.asarray(att.mount_opk_deg) * DEGREE))
    lat, lon = cfg.planet.lat_deg, cfg.planet.lon_deg
    if (lat is None) != (lon is None):
        raise ConfigError("give both planet.lat_deg and planet.lon_deg, or neither (then: under D)")
    orbit = _orbit(cfg)
    if orbit.altitude is not None:
        lat = 0.0 if lat is None else lat
        lon = 0.0 if lon is None else lon
    R_inertial = table = None
    if att.law == "inertial":
        R_inertial = rotation_from_opk(*(np.asarray(att.inertial_opk_deg) * DEGREE))
    elif att.law == "table":
        try:
            table = _read_attitude_table(cfg.resolve(att.table), att.table_frame, cfg.orbit.epoch_s)
        except MonostereoError as exc:
            raise ConfigError(f"attitude.law = {att.law!r}: {exc}") from None
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise InputError(f"seed = {seed!r}: give an integer >= 0")
    t, fr, iu = cfg.terrain, cfg.frames, cfg.inertial_unit
    return SceneSpec(
        scene=cfg, body=body, camera=camera, mount=mount,
        lat=None if lat is None else lat * DEGREE, lon=None if lon is None else lon * DEGREE, orbit=orbit,
        law=att.law, R_inertial=R_inertial, table=table,
        times=None if fr.times_s is None else np.asarray(fr.times_s, dtype=float), base_to_height=fr.base_to_height,
        count=fr.count, dem=_terrain_dem(cfg), relief_scale=t.relief_scale, dem_spacing=t.dem_spacing_m,
        grid_spacing=t.grid_spacing_m, albedo=_albedo(cfg), footprint_margin=t.footprint_margin,
        sun_elevation=t.sun_elevation_deg * DEGREE, sun_azimuth=t.sun_azimuth_deg * DEGREE,
        bias=np.asarray(iu.bias_m, float), bias_frame=iu.bias_frame, noise_sigma=iu.noise_sigma_m,
        seed=int(cfg.seed if seed is None else seed))
