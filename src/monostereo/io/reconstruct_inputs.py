"""A reconstruction job turned into typed SI inputs, once, at the io boundary.

:func:`reconstruct_inputs` reads a validated :class:`~monostereo.io.reconstruct_job.ReconstructJob`
(keys with units in their names) and returns plain dataclasses of SI values (m, s, rad,
rotation matrices, a :class:`~monostereo.geometry.camera.Camera`, a
:class:`~monostereo.planet.bodies.Body`, a loaded :class:`~monostereo.orbit.AttitudeTable`, true
:class:`~monostereo.geometry.pose.Pose` objects): the stages of
:mod:`monostereo.pipeline.reconstruct` receive these, never the job.

Convention: positions in the trajectory's frame (body-fixed planet-centred, or the user's
conventional frame), m; R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa); the mount is
R_body_from_camera (``attitude.mount_opk_deg``); sigmas of angles per conventional axis X, Y, Z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from monostereo.errors import ConfigError, DataError, MonostereoError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.io.reconstruct_job import OptionsConfig, OutputsConfig, ReconstructJob, frame_times
from monostereo.planet.product_frame import ProductFrame, conventional_product_frame, local_tangent_product_frame

__all__ = ["TrajectoryInputs", "AttitudeInputs", "TruthInputs", "ReconstructInputs", "reconstruct_inputs",
           "product_frame_of", "check_station_order", "read_frames"]


@dataclass(frozen=True, eq=False)
class TrajectoryInputs:
    """S1, D, S2 (m) with their sigmas (m, a number or per axis), times (s) and velocities (m/s).

    ``frame``: "body_fixed" or "conventional"; ``vertical``: the unit up vector at S1
    (``trajectory.vertical``, else the radial at S1 for a body-fixed frame, else +Z);
    ``frame_times``: the two frames' times (s) or None; ``epoch_s``: s after J2000 of time 0.
    A body-fixed frame also gives the planet's ``mu`` (GM, m^3/s^2), ``frame_rotation`` (its
    angular velocity, rad/s, body-fixed: the conic is fitted in inertial space), ``body_radius``
    (mean, m) and ``body_name``; None (and "the body") otherwise.
    """

    frame: str
    s1: np.ndarray | None  # None only in a job whose trajectory is not resolved yet
    d: np.ndarray | None
    s2: np.ndarray | None
    sigma_s1: object
    sigma_d: object
    sigma_s2: object
    times: tuple | None
    velocities: np.ndarray | None
    epoch_s: float
    method: str
    vertical: np.ndarray | None
    frame_times: np.ndarray | None
    mu: float | None = None
    frame_rotation: np.ndarray | None = None
    body_radius: float | None = None
    body_name: str = "the body"


@dataclass(frozen=True, eq=False)
class AttitudeInputs:
    """The attitude law with its SI values.

    ``mount``: R_body_from_camera (3, 3); ``sigma`` / ``mount_sigma``: (3,) rad per
    conventional axis; ``R_inertial``: R_inertial_from_camera of law "inertial"; ``table``:
    the loaded table of law "table"; ``source_rotations``: (2, 3, 3) R_object_from_camera of
    law "source" (the frames' own attitude, mount applied).
    """

    law: str
    mount: np.ndarray
    sigma: np.ndarray
    mount_sigma: np.ndarray
    R_inertial: np.ndarray | None = None
    table: object = None
    source_rotations: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class TruthInputs:
    """The truth (evaluation only): the tilt (rad), the true poses of the frames, the DEM file."""

    tilt: float | None
    poses: list | None
    dem_path: Path | None


@dataclass(frozen=True, eq=False)
class ReconstructInputs:
    """Everything the reconstruction stages read, in SI (see the module docstring).

    ``body``: the planet (None for a conventional frame); ``origin_lat``, ``origin_lon`` (rad),
    ``origin_h`` (m): the product frame's origin on it. ``refine_mode``: the mode that runs
    (:attr:`ReconstructJob.refine_mode`); ``refine_mode_given``: the job names it.
    ``options`` / ``outputs``: the job's validated options (units in the key names).
    """

    camera: Camera
    frame_names: list
    frame_images: list  # each frame's ``image`` key (None for a cube's own pixels), for messages
    image_paths: list
    trajectory: TrajectoryInputs
    attitude: AttitudeInputs
    body: object
    origin_lat: float
    origin_lon: float
    origin_h: float
    options: OptionsConfig
    outputs: OutputsConfig
    refine_mode: str
    refine_mode_given: bool
    truth: TruthInputs | None
    digest: str


def _vertical(tr) -> np.ndarray | None:
    if tr.vertical is None and tr.frame == "body_fixed" and tr.s1_m is None:
        return None  # an unresolved trajectory (no S1 yet)
    if tr.vertical is not None:
        v = np.asarray(tr.vertical, float)
    elif tr.frame == "body_fixed":
        v = np.asarray(tr.s1_m, float)  # radial at S1: the camera Z of the velocity attitude
    else:
        v = np.array([0.0, 0.0, 1.0])
    n = np.linalg.norm(v)
    if not n > 0:
        raise ConfigError(f"trajectory.vertical = {list(v)}: give a non-zero up vector at S1")
    return v / n


def _body(job: ReconstructJob):
    if job.planet is None:
        return None
    from monostereo.planet import get_body

    try:
        return get_body(job.planet.name)
    except MonostereoError as exc:
        raise ConfigError(f"planet.name = {job.planet.name!r}: {exc}") from None


def _attitude(job: ReconstructJob) -> AttitudeInputs:
    from monostereo.geometry.rotation import rotation_from_opk

    att, tr = job.attitude, job.trajectory
    values = dict(law=att.law, mount=rotation_from_opk(*np.radians(att.mount_opk_deg)),
                  sigma=np.asarray(att.sigma_rad, float), mount_sigma=np.asarray(att.mount_sigma_rad, float))
    if att.law == "source":
        values["source_rotations"] = np.stack([np.asarray(f.R_object_from_camera, float) for f in job.frames])
    elif att.law == "inertial":
        values["R_inertial"] = rotation_from_opk(*np.radians(att.inertial_opk_deg))
    elif att.law == "table":
        from monostereo.io.tables import read_attitude_table

        try:
            values["table"] = read_attitude_table(job.resolve(att.table), frame=att.table_frame,
                                                  time_offset_s=tr.epoch_s)
        except MonostereoError as exc:
            raise ConfigError(f"attitude.law = {att.law!r}: {exc}") from None
    return AttitudeInputs(**values)


def _truth(job: ReconstructJob) -> TruthInputs | None:
    t = job.truth
    if t is None:
        return None
    poses = None
    if t.poses:
        by = {p.name: p for p in t.poses}
        missing = [n for n in job.frame_names if n not in by]
        if missing:
            raise ConfigError(f"truth.poses lacks frame(s) {missing}: give one pose per [[frames]] name")
        poses = [Pose(by[n].position_m, np.asarray(by[n].R_object_from_camera, float)) for n in job.frame_names]
    return TruthInputs(None if t.tilt_rad is None else float(t.tilt_rad), poses,
                       None if t.dem is None else job.resolve(t.dem))


def reconstruct_inputs(job: ReconstructJob, camera: Camera | None = None) -> ReconstructInputs:
    """The typed SI inputs of a job (see the module docstring); ``camera``: the job's, if built.

    Raises
    ------
    ConfigError
        Naming the key: an unknown planet, a zero vertical, an unreadable attitude table, a
        truth without a pose of every frame.
    """
    from monostereo.io.jobfile import camera_from_config

    tr = job.trajectory
    ft = frame_times(job)
    body = _body(job)
    planet = {}
    if tr.frame == "body_fixed":
        from monostereo.planet import angular_velocity_fixed

        planet = dict(mu=float(body.gm_m3_s2), frame_rotation=angular_velocity_fixed(body),
                      body_radius=float(body.mean_radius_m), body_name=body.name)
    trajectory = TrajectoryInputs(
        tr.frame, *(None if v is None else np.asarray(v, float) for v in (tr.s1_m, tr.d_m, tr.s2_m)),
        tr.s1_sigma_m, tr.d_sigma_m, tr.s2_sigma_m, tr.times_s,
        None if tr.velocities_m_s is None else np.asarray(tr.velocities_m_s, float), float(tr.epoch_s), tr.method,
        _vertical(tr), None if ft is None else np.asarray(ft, float), **planet)
    p = job.planet
    return ReconstructInputs(
        camera=camera_from_config(job.camera) if camera is None else camera,
        frame_names=job.frame_names, frame_images=[f.image for f in job.frames],
        image_paths=job.image_paths, trajectory=trajectory, attitude=_attitude(job),
        body=body, origin_lat=0.0 if p is None else math.radians(p.lat_deg),
        origin_lon=0.0 if p is None else math.radians(p.lon_deg), origin_h=0.0 if p is None else p.h_m,
        options=job.options, outputs=job.outputs, refine_mode=job.refine_mode,
        refine_mode_given="refine_mode" in job.options.model_fields_set, truth=_truth(job), digest=job.digest)


def product_frame_of(inputs: ReconstructInputs | ReconstructJob, tilt_frame=None) -> ProductFrame:
    """The product frame: the planet's local tangent frame, or the conventional frame of S1.

    Convention: body-fixed jobs -> ``LocalTangentFrame(planet, lat, lon, h)`` (x east, y
    north, z up, sphere); conventional jobs -> origin S1, axes the rows of ``tilt_frame``
    (:mod:`monostereo.planet.product_frame`).
    """
    if isinstance(inputs, ReconstructJob):
        inputs = reconstruct_inputs(inputs)
    if inputs.trajectory.frame == "body_fixed":
        return local_tangent_product_frame(inputs.body, inputs.origin_lat, inputs.origin_lon, inputs.origin_h)
    from monostereo.io.raster import conventional_frame_crs

    if tilt_frame is None:
        raise ConfigError("a conventional-frame job needs the tilt frame (stage 2) for its products")
    return conventional_product_frame(tilt_frame, inputs.trajectory.s1, crs=conventional_frame_crs("origin at S1"))


def check_station_order(job: ReconstructJob) -> None:
    """S1 and S2 exchanged in the trajectory give a consistent pair (with an attitude that
    follows the trajectory the two views are congruent) and a DEM turned by 180 deg, so the
    images cannot tell. The velocities of the trajectory (an ephemeris, the inertial unit), when
    given, can: the chord S1 -> S2 points along the motion; so can the true poses of [truth].

    Raises
    ------
    ConfigError
        S1 and S2 look exchanged (naming the keys and the fix).
    """
    tr = job.trajectory
    if tr.velocities_m_s is not None and tr.s1_m is not None and tr.s2_m is not None:
        chord = np.asarray(tr.s2_m, float) - np.asarray(tr.s1_m, float)
        v1, _, v2 = (np.asarray(v, float) for v in tr.velocities_m_s)
        if float(chord @ v1) < 0 and float(chord @ v2) < 0:
            raise ConfigError(
                "trajectory.s1_m and s2_m look exchanged: the chord S1 -> S2 points against the velocity at both "
                "stations (trajectory.velocities_m_s); give S1 as the position of the first frame, S2 of the second")
    t = job.truth
    if t is None or not t.poses or job.trajectory.s1_m is None or job.trajectory.s2_m is None:
        return
    by = {p.name: np.asarray(p.position_m, float) for p in t.poses}
    n1, n2 = job.frame_names
    if n1 not in by or n2 not in by:
        return
    s1, s2 = np.asarray(job.trajectory.s1_m, float), np.asarray(job.trajectory.s2_m, float)
    same = np.linalg.norm(s1 - by[n1]) + np.linalg.norm(s2 - by[n2])
    swapped = np.linalg.norm(s1 - by[n2]) + np.linalg.norm(s2 - by[n1])
    if swapped < 0.1 * same:
        raise ConfigError(
            f"trajectory.s1_m and s2_m are exchanged: [truth] puts frame {n1!r} at s2_m and frame {n2!r} at s1_m "
            f"({same:.4g} m off as given, {swapped:.4g} m exchanged); give S1 as the position of the first frame")


def read_frames(inputs: ReconstructInputs) -> list[np.ndarray]:
    """The frames of the job (grey, 2-D, of the camera's size): any image GDAL reads, or an ISIS3
    cube's own pixels (its special pixels set to the lowest valid value).

    Raises
    ------
    DataError
        A missing or unreadable file, a multi-band image, a size other than the camera's.
    """
    from monostereo.io.raster import read_image

    images = []
    for name, key, path in zip(inputs.frame_names, inputs.frame_images, inputs.image_paths):
        if not path.is_file():
            raise DataError(f"frames[{name}].image = {key!r}: file {str(path)!r} does not exist; check the path "
                            "(relative to the job file)")
        try:
            if path.suffix.lower() == ".cub":  # an ISIS3 cube's own pixels (special pixels -> the lowest value)
                from monostereo.io.isis import read_isis_pixels

                img = read_isis_pixels(path)
                img[~np.isfinite(img)] = np.nanmin(img) if np.isfinite(img).any() else 0.0
            else:
                img = read_image(path)
        except MonostereoError as exc:
            raise DataError(f"frame {name!r}: cannot read {str(path)!r}: {exc}") from None
        if img.ndim != 2:
            raise DataError(f"frame {name!r}: {str(path)!r} has shape {img.shape}; give single-band grey images")
        w, h = inputs.camera.image_size
        if img.shape != (h, w):
            raise DataError(
                f"frame {name!r}: {str(path)!r} is {img.shape[1]} x {img.shape[0]} px but camera.image_size_px = "
                f"[{w}, {h}]: give frames of the camera's size (or fix image_size_px)"
            )
        images.append(img)
    return images
