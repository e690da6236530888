"""A strip job turned into typed SI inputs, once, at the io boundary.

:func:`strip_inputs` reads a validated :class:`~monostereo.io.strip_job.StripJob` (keys with
units in their names) and returns plain dataclasses of SI values (m, s, rad, rotation
matrices, a :class:`~monostereo.geometry.camera.Camera`, a loaded ephemeris evaluated at the
frames' times, a loaded :class:`~monostereo.orbit.AttitudeTable`, the inertial unit's points,
true :class:`~monostereo.geometry.pose.Pose` objects): the stages of
:mod:`monostereo.pipeline.strip` receive these, never the job. The attitude is the pair's
:class:`~monostereo.io.reconstruct_inputs.AttitudeInputs`, the truth its
:class:`~monostereo.io.reconstruct_inputs.TruthInputs`.

:func:`read_strip_images` reads the frames (single-band, the camera's size).

Convention: body-fixed object frame of ``[planet]``; R_object_from_camera = Rx(omega)
Ry(phi) Rz(kappa); the mount is R_body_from_camera (``attitude.mount_opk_deg``); a frame's
attitude sigma is one angle per camera axis (rad), its position sigma per object axis (m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from monostereo.errors import ConfigError, DataError, MonostereoError
from monostereo.geometry.camera import Camera
from monostereo.io.reconstruct_inputs import AttitudeInputs, TruthInputs
from monostereo.io.reconstruct_inputs import _truth as truth_inputs  # the pair's: one pose of every frame
from monostereo.io.reconstruct_job import OptionsConfig, read_job_ephemeris
from monostereo.io.strip_job import StripConfig, StripJob
from monostereo.planet.product_frame import ProductFrame, local_tangent_product_frame

__all__ = ["StripTrajectoryInputs", "FramePriorInputs", "BlockSettings", "StripInputs", "strip_inputs",
           "read_strip_images", "read_truth_on_grid", "write_inertial_points"]


@dataclass(frozen=True, eq=False)
class StripTrajectoryInputs:
    """The trajectory at the frames' times: positions (n, 3) m, velocities (n, 3) m/s or None,
    the position sigma (3,) m per object axis; ``epoch_s`` (s after J2000 of time 0); the
    inertial unit's points (the paper's D): times (K,) s, positions (K, 3) m, sigmas (K, 3) m."""

    positions: np.ndarray
    velocities: np.ndarray | None
    position_sigma: np.ndarray
    epoch_s: float
    point_times: np.ndarray
    point_positions: np.ndarray
    point_sigma: np.ndarray


@dataclass(frozen=True, eq=False)
class FramePriorInputs:
    """The frames' own a-priori poses (NaN where a frame gives none): positions (n, 3) m and
    their sigmas (n, 3) m, rotations (n, 3, 3) R_object_from_camera and their sigmas (n,) rad."""

    positions: np.ndarray
    position_sigma: np.ndarray
    rotations: np.ndarray
    attitude_sigma: np.ndarray


@dataclass(frozen=True)
class BlockSettings:
    """The block adjustment's settings of ``[strip]`` in SI (``drift_sigma`` in rad)."""

    drift_degree: int
    drift_sigma: float
    observation_threshold: float
    frame_threshold: float
    min_frame_points: int
    on_unrescued: str


@dataclass(frozen=True, eq=False)
class StripInputs:
    """Everything the strip's stages read, in SI (see the module docstring).

    ``times``: (n,) s (NaN for a frame without ``time_s``); ``trajectory`` / ``attitude``: None
    when the job has no ``[trajectory]`` / ``[attitude]``; ``attitude_sigma``: the law's sigma
    per frame (rad); ``frames``: the frames' own poses; ``body``: the planet;
    ``product_frame``: its local tangent frame at the job's origin; ``image_paths``: None for a
    frame without ``image``. ``options`` / ``strip``: the job's validated settings (units in the
    key names); ``block``: the block adjustment's settings in SI.
    """

    camera: Camera
    frame_names: list
    frame_images: list
    image_paths: list
    times: np.ndarray
    trajectory: StripTrajectoryInputs | None
    attitude: AttitudeInputs | None
    attitude_sigma: float
    frames: FramePriorInputs
    body: object
    product_frame: ProductFrame
    options: OptionsConfig
    strip: StripConfig
    block: BlockSettings
    truth: TruthInputs | None
    digest: str


def _sigma3(v) -> np.ndarray:
    return np.broadcast_to(np.asarray(v, float), (3,)).astype(float)


def _inertial_points(job: StripJob) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The job's inertial-unit points (t_s, body-fixed position, sigma) from ``trajectory.inertial_points``."""
    tr = job.trajectory
    if tr is None or tr.inertial_points is None:
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
    path = job.resolve(tr.inertial_points)
    if not path.is_file():
        raise ConfigError(f"trajectory.inertial_points = {tr.inertial_points!r}: {str(path)!r} does not exist")
    lines = [ln.strip() for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip() and not ln.startswith("#")]
    if not lines or [c.strip() for c in lines[0].split(",")][:4] != ["t_s", "x_m", "y_m", "z_m"]:
        raise ConfigError(f"{path}: the header must be t_s,x_m,y_m,z_m")
    try:
        a = np.array([[float(c) for c in ln.split(",")[:4]] for ln in lines[1:]], float).reshape(-1, 4)
    except ValueError:
        raise ConfigError(f"{path}: a row holds a non-number") from None
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{path}: a row holds NaN or inf")
    return a[:, 0], a[:, 1:], np.tile(_sigma3(tr.inertial_sigma_m), (len(a), 1))


def _trajectory(job: StripJob, times: np.ndarray) -> StripTrajectoryInputs | None:
    tr = job.trajectory
    if tr is None:
        return None
    eph = read_job_ephemeris(job.resolve(tr.ephemeris), tr.ephemeris, times,
                             [f"frame {f.name!r} time_s" for f in job.frames])
    r, v = eph.state(times)
    if tr.ephemeris_frame == "inertial":
        from monostereo.orbit import fixed_from_inertial_state

        r, v = fixed_from_inertial_state(r, v, tr.epoch_s + times, job.planet.name)
    return StripTrajectoryInputs(np.asarray(r, float), None if v is None else np.asarray(v, float),
                                 _sigma3(tr.position_sigma_m), float(tr.epoch_s), *_inertial_points(job))


def _attitude(job: StripJob, times: np.ndarray, trajectory: StripTrajectoryInputs | None) -> AttitudeInputs | None:
    from monostereo.geometry.rotation import rotation_from_opk

    att = job.attitude
    if att is None:
        return None
    values = dict(law=att.law, mount=rotation_from_opk(*np.radians(att.mount_opk_deg)),
                  sigma=np.asarray(att.sigma_rad, float), mount_sigma=np.asarray(att.mount_sigma_rad, float))
    if att.law in ("velocity", "nadir"):
        if trajectory is None or trajectory.velocities is None or not np.all(np.isfinite(trajectory.positions)):
            raise ConfigError(f"attitude.law = {att.law!r} needs the velocities: give an ephemeris with "
                              "vx_m_s, vy_m_s, vz_m_s columns")
    elif att.law == "inertial":
        values["R_inertial"] = rotation_from_opk(*np.radians(att.inertial_opk_deg))
    elif att.law == "table":
        from monostereo.io.tables import read_attitude_table

        path = job.resolve(att.table)
        try:
            table = read_attitude_table(path, frame=att.table_frame)
        except MonostereoError as exc:
            raise ConfigError(f"attitude.table = {att.table!r}: {exc}") from None
        lo, hi = float(table.t_s[0]), float(table.t_s[-1])
        for f, t in zip(job.frames, times):
            if not lo <= t <= hi:
                raise ConfigError(f"frame {f.name!r}: time_s = {float(t)!r} s is outside the attitude table [{lo!r}, "
                                  f"{hi!r}] s of {str(path)!r}: extend the table or fix the frame's time")
        values["table"] = table
    return AttitudeInputs(**values)


def _frame_priors(job: StripJob) -> FramePriorInputs:
    """Each frame's own pose; a frame's sigma defaults to the trajectory's (1 m without one) and
    the attitude law's (0.05 deg without one)."""
    from monostereo.geometry.rotation import rotation_from_opk

    n = len(job.frames)
    tr, att = job.trajectory, job.attitude
    pos, psig = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
    rot, asig = np.full((n, 3, 3), np.nan), np.full(n, np.nan)
    for k, f in enumerate(job.frames):
        if f.position_m is not None:
            pos[k] = f.position_m
            psig[k] = _sigma3(f.position_sigma_m if f.position_sigma_m is not None else
                              (tr.position_sigma_m if tr else 1.0))
        elif f.position_sigma_m is not None:
            psig[k] = _sigma3(f.position_sigma_m)
        if f.opk_deg is not None:
            rot[k] = rotation_from_opk(*np.radians(f.opk_deg))
            asig[k] = math.radians(f.attitude_sigma_deg if f.attitude_sigma_deg is not None else
                                   (_law_sigma_deg(att) if att else 0.05))
        elif f.attitude_sigma_deg is not None:
            asig[k] = math.radians(f.attitude_sigma_deg)
    return FramePriorInputs(pos, psig, rot, asig)


def _law_sigma_deg(att) -> float:
    """One attitude sigma per frame (deg): ``sigma_deg``, or the largest of its three axes."""
    s = att.sigma_deg
    return float(max(s)) if isinstance(s, tuple) else float(s)


def strip_inputs(job: StripJob, camera: Camera | None = None) -> StripInputs:
    """The typed SI inputs of a strip job (see the module docstring); ``camera``: the job's, if built.

    Raises
    ------
    ConfigError
        Naming the key: an unknown planet, an unreadable ephemeris, attitude table or inertial
        unit table, a frame time outside them (the frame named), a law that needs velocities
        the ephemeris lacks, a ``[truth]`` without a pose of every frame.
    """
    from monostereo.io.jobfile import camera_from_config
    from monostereo.planet import get_body

    times = np.array([np.nan if f.time_s is None else f.time_s for f in job.frames], float)
    p = job.planet
    try:
        body = get_body(p.name)
    except MonostereoError as exc:
        raise ConfigError(f"planet.name = {p.name!r}: {exc}") from None
    trajectory = _trajectory(job, times)
    att, st = job.attitude, job.strip
    return StripInputs(
        camera=camera_from_config(job.camera) if camera is None else camera, frame_names=job.frame_names,
        frame_images=[f.image for f in job.frames],
        image_paths=[None if f.image is None else job.resolve(f.image) for f in job.frames], times=times,
        trajectory=trajectory, attitude=_attitude(job, times, trajectory),
        attitude_sigma=math.radians(_law_sigma_deg(att)) if att is not None else float("nan"),
        frames=_frame_priors(job), body=body,
        product_frame=local_tangent_product_frame(body, math.radians(p.lat_deg), math.radians(p.lon_deg), p.h_m),
        options=job.options, strip=st,
        block=BlockSettings(st.drift_degree, math.radians(st.drift_sigma_deg), st.observation_threshold,
                            st.frame_threshold, st.min_frame_points, st.on_unrescued),
        truth=truth_inputs(job), digest=job.digest)


def read_strip_images(inputs: StripInputs) -> list[np.ndarray]:
    """The frames' images (single-band, the camera's size).

    Raises
    ------
    ConfigError
        A frame without ``image``.
    DataError
        A missing or unreadable file, or one of another shape (the frame named).
    """
    from monostereo.io.raster import read_image

    missing = [nm for nm, p in zip(inputs.frame_names, inputs.image_paths) if p is None]
    if missing:
        raise ConfigError(f"frame {missing[0]!r} has no image: give image = \"...\" for every frame to reconstruct")
    images = []
    w, h = inputs.camera.image_size
    for name, key, path in zip(inputs.frame_names, inputs.frame_images, inputs.image_paths):
        if not path.is_file():
            raise DataError(f"frame {name!r}: image {key!r} ({str(path)!r}) does not exist; check the path "
                            "(relative to the job file)")
        try:
            img = read_image(path)
        except MonostereoError as exc:
            raise DataError(f"frame {name!r}: cannot read {str(path)!r}: {exc}") from None
        if img.ndim != 2 or img.shape != (h, w):
            raise DataError(f"frame {name!r}: {str(path)!r} has shape {img.shape}, the camera is {w} x {h} px: "
                            "give single-band frames of the camera's size")
        images.append(img)
    return images


def read_truth_on_grid(path: Path, grid) -> np.ndarray:
    """The truth DEM (``truth.dem``, georeferenced) resampled onto ``grid`` (a products.dem.GridSpec), m.

    Raises
    ------
    ConfigError
        The file does not exist.
    """
    from monostereo.io.products import read_dem
    from monostereo.products.dem import resample_to_grid

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"truth.dem = {str(path)!r}: file {str(path)!r} does not exist; check the path")
    t = read_dem(path, bounds=grid.bounds, georeferenced=True)
    return resample_to_grid(t.grid, t.z, grid)


def write_inertial_points(path, times, positions) -> Path:
    """The inertial unit's points as ``t_s,x_m,y_m,z_m`` (s, body-fixed m; full precision): what
    ``trajectory.inertial_points`` reads."""
    path = Path(path)
    path.write_text("t_s,x_m,y_m,z_m\n" + "".join(
        f"{float(t)!r},{float(p[0])!r},{float(p[1])!r},{float(p[2])!r}\n" for t, p in zip(times, positions)),
        encoding="utf-8")
    return path
