"""Frames of a reconstruction job from real sensor data: ISIS3 cubes, CSM ISDs, SPICE kernels.

A job's frame may be ``cube = "x.cub"`` or ``isd = "x_isd.json"`` (with ``image``); the
trajectory ``from_frames = true`` (S1, S2 and their velocities from the frames, D from
``d_frame`` -- a third cube / ISD -- or, by default, the two-body arc from S1's state to the
middle time) or ``spice = {...}`` (states at the frames' ``time_s``, SPICE ET); the attitude law
``"source"`` takes each frame's own attitude (the cube's InstrumentPointing, the ISD's
instrument_pointing, or the SPICE instrument frame), turned by ``attitude.mount_opk_deg``.
:func:`resolve_sensor_frames` fills the job's ``camera``, the frames' ``time_s`` (ET) and
``R_object_from_camera``, and the trajectory's S1, D, S2, times, velocities and sigmas, so the
pipeline runs unchanged.

Convention: body-fixed frame of the source (the cube's BodyRotation frame: the Moon's Mean
Earth frame for the Apollo cubes; IAU_<BODY> or ``spice.body_frame`` for SPICE), metres,
SPICE ET; R_object_from_camera = R_source @ R_mount, this project's camera (x right, y up,
looking along -Z).
"""

from __future__ import annotations

import hashlib
import warnings

import numpy as np

from monostereo.errors import ConfigError, MonostereoError

__all__ = ["check_sensor_sources", "resolve_sensor_frames", "read_frame_source"]


def check_sensor_sources(job) -> None:
    """Keys that go with ``trajectory.from_frames`` / ``trajectory.spice`` (ValueError)."""
    tr = job.trajectory
    given = tr.model_fields_set
    for key in ("ephemeris_frame", "epoch_utc", "d_time_s" if tr.from_frames else "", "s1_sigma_m", "d_sigma_m",
                "s2_sigma_m", "times_s", "velocities_m_s"):
        if key and key in given:
            raise ValueError(f"trajectory.{key} does not go with trajectory.{tr.source} (the frames' sources give "
                             "positions, times and velocities; the sigma of all three is position_sigma_m): remove it")
    if tr.from_frames:
        lacking = [f.name for f in job.frames if f.cube is None and f.isd is None]
        if lacking:
            raise ValueError(f"trajectory.from_frames needs every frame's cube or isd: frame(s) {lacking} have none")
    else:
        if tr.d_frame is not None:
            raise ValueError("trajectory.d_frame goes with trajectory.from_frames = true: remove it")
        lacking = [f.name for f in job.frames if f.time_s is None]
        if lacking:
            raise ValueError(f"trajectory.spice needs every frame's time_s (SPICE ET, s): frame(s) {lacking} have none")
        if job.attitude.law == "source" and tr.spice.instrument is None:
            raise ValueError("attitude.law = 'source' with trajectory.spice needs trajectory.spice.instrument "
                             "(the camera's frame name, e.g. \"A15_METRIC\")")
    if tr.frame != "body_fixed":
        raise ValueError(f"trajectory.{tr.source} gives planet-centred body-fixed positions: trajectory.frame = "
                         f"{tr.frame!r} must be 'body_fixed'")


def _image_size(path) -> tuple[int, int]:
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning, RasterioIOError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            with rasterio.open(path) as ds:
                return int(ds.width), int(ds.height)
    except RasterioIOError as exc:
        raise ConfigError(f"image {str(path)!r} cannot be opened ({exc}): check the path") from None


def read_frame_source(job, frame, *, source: str = "job"):
    """The cube / ISD of a frame on the grid of its image (IsisCube or CsmFrame)."""
    from monostereo.io.csm import read_csm_isd
    from monostereo.io.isis import AlphaCube, read_isis_cube

    key = "cube" if frame.cube is not None else "isd"
    path = job.resolve(getattr(frame, key))
    try:
        src = read_isis_cube(path) if key == "cube" else read_csm_isd(path)
    except MonostereoError as exc:
        raise type(exc)(f"{source}: frame {frame.name!r} {key} = {getattr(frame, key)!r}: {exc}") from None
    if frame.image is None:
        if key == "isd":
            raise ConfigError(f"{source}: frame {frame.name!r}: an ISD holds no pixels: give image = \"frame.png\"")
        return src
    size = _image_size(job.resolve(frame.image))
    if size == tuple(src.camera.image_size):
        return src
    if key == "isd":
        raise ConfigError(f"{source}: frame {frame.name!r}: image {frame.image!r} is {size[0]} x {size[1]} px but the ISD "
                          f"describes {src.camera.image_size[0]} x {src.camera.image_size[1]}: give the ISD's image")
    a = src.alpha
    return src.for_grid(AlphaCube.reduced(a.alpha_samples, a.alpha_lines, size[0], size[1]))


def _camera_config(cam, source: str):
    from monostereo.io.jobfile import CameraConfig

    if cam.pixel_affine is not None:
        raise ConfigError(f"{source}: the frames' sensor has a mirrored or skewed pixel grid (Camera.pixel_affine) that the "
                          "matcher cannot use: flip the image so that columns run along +x and rows along -y")
    d = cam.distortion
    return CameraConfig(focal_length_mm=cam.focal_length * 1e3,
                        principal_point_mm=(cam.principal_point[0] * 1e3, cam.principal_point[1] * 1e3),
                        pixel_pitch_um=(cam.pixel_pitch[0] * 1e6, cam.pixel_pitch[1] * 1e6),
                        image_size_px=cam.image_size,
                        distortion={"k1": d.k1, "k2": d.k2, "k3": d.k3, "p1": d.p1, "p2": d.p2})


def _same_camera(a, b) -> bool:
    pitch = a.pitch_m
    return (a.image_size == b.image_size and abs(a.focal_length - b.focal_length) < 1e-9
            and np.allclose(a.principal_point, b.principal_point, atol=0.01 * pitch, rtol=0)
            and np.allclose(a.pixel_pitch, b.pixel_pitch, rtol=1e-9, atol=0)
            and np.allclose(a.distortion.opencv_coefficients(), b.distortion.opencv_coefficients(), atol=1e-3, rtol=0))


def _vec(a):
    return tuple(float(x) for x in a)


def _mid_point(job, src1, src2):
    """D at the middle time: the two-body arc from frame 1's inertial state (J2000)."""
    from monostereo.geometry.rotation import quaternion_from_rotation, rotation_from_quaternion
    from monostereo.orbit import propagate_kepler, slerp
    from monostereo.planet import angular_velocity_fixed, get_body

    body = get_body(job.planet.name)
    w = angular_velocity_fixed(job.planet.name)
    R1, R2 = src1.R_fixed_from_j2000, src2.R_fixed_from_j2000
    s1, v1 = src1.pose.position, src1.velocity_m_s
    if not np.all(np.isfinite(v1)):
        raise ConfigError("trajectory.from_frames: frame 1's source has no velocity, so D cannot be propagated: give "
                          "trajectory.d_frame (a cube or ISD between the two frames)")
    r_j, v_j = R1.T @ s1, R1.T @ (v1 + np.cross(w, s1))
    dt = 0.5 * (src2.et - src1.et)
    d_j, _ = propagate_kepler(r_j, v_j, dt, float(body.gm_m3_s2))
    q = slerp(quaternion_from_rotation(R1), quaternion_from_rotation(R2), 0.5)
    return rotation_from_quaternion(q) @ np.asarray(d_j, float), src1.et + dt


def resolve_sensor_frames(job, source: str = "job"):
    """The job with the camera, the frames' times and attitudes, and S1, D, S2 from the sensor data.

    Raises
    ------
    ConfigError, DataError
        Naming the file, the key and the fix (a cube without SPICE tables, a time outside a
        table or a kernel, an unsupported ISD model, missing kernels, an unknown name, two
        frames whose cameras differ).
    """
    from monostereo.geometry.rotation import rotation_from_opk

    tr, att = job.trajectory, job.attitude
    mount = rotation_from_opk(*np.radians(att.mount_opk_deg))
    srcs = [read_frame_source(job, f, source=source) if (f.cube or f.isd) else None for f in job.frames]
    frames = list(job.frames)
    update: dict = {}
    if all(s is not None for s in srcs):
        c1, c2 = srcs[0].camera, srcs[1].camera
        if not _same_camera(c1, c2):
            raise ConfigError(f"{source}: the two frames' cameras differ (principal point {np.round(c1.principal_point, 7)} "
                              f"vs {np.round(c2.principal_point, 7)} m, size {c1.image_size} vs {c2.image_size}): the "
                              "reconstruction takes one camera; give the whole frames (image = the full scan, e.g. the "
                              "SML PNGs) or crops of the same window")
        if job.camera is not None:
            raise ConfigError(f"{source}: [camera] and the frames' cube/isd both give the camera: remove [camera]")
        update["camera"] = _camera_config(c1, source)
    elif job.camera is None:
        raise ConfigError(f"{source}: [camera] is missing: give it (focal_length_mm, pixel_pitch_um, image_size_px) or "
                          "a cube / isd for every frame")
    for k, (f, s) in enumerate(zip(frames, srcs)):
        if s is None:
            continue
        if f.time_s is not None and abs(f.time_s - s.et) > 1e-3:
            raise ConfigError(f"{source}: frame {f.name!r} time_s = {f.time_s} but its {'cube' if f.cube else 'isd'} is "
                              f"exposed at ET {s.et!r} s: remove time_s (it comes from the source)")
        fields = {"time_s": float(s.et)}
        if att.law == "source":
            fields["R_object_from_camera"] = tuple(_vec(r) for r in s.pose.rotation @ mount)
        frames[k] = f.model_copy(update=fields)
    sigma = 0.0 if tr.position_sigma_m is None else tr.position_sigma_m
    tru: dict = {}
    if tr.from_frames:
        if tr.d_frame is not None:
            frame_model = type(frames[0])  # the job's frame model (this module sits below the job file)
            fd = frame_model(name="D", cube=tr.d_frame) if tr.d_frame.endswith(".cub") else None
            if fd is None:
                from monostereo.io.csm import read_csm_isd

                try:
                    d_src = read_csm_isd(job.resolve(tr.d_frame))
                except MonostereoError as exc:
                    raise type(exc)(f"{source}: trajectory.d_frame = {tr.d_frame!r}: {exc}") from None
            else:
                d_src = read_frame_source(job, fd, source=source)
            d, td = d_src.pose.position, d_src.et
            if not srcs[0].et < td < srcs[1].et:
                raise ConfigError(f"{source}: trajectory.d_frame = {tr.d_frame!r} is exposed at ET {td!r} s, not between "
                                  f"the frames ({srcs[0].et!r}, {srcs[1].et!r}): give the cube between them (or leave "
                                  "d_frame out: D is then the two-body arc's middle)")
            vd = d_src.velocity_m_s
        else:
            d, td = _mid_point(job, srcs[0], srcs[1])
            vd = 0.5 * (srcs[0].velocity_m_s + srcs[1].velocity_m_s)
        r = [srcs[0].pose.position, d, srcs[1].pose.position]
        v = [srcs[0].velocity_m_s, vd, srcs[1].velocity_m_s]
        times = [srcs[0].et, td, srcs[1].et]
    else:
        from monostereo.io.spice import spice_states

        sp = tr.spice
        kernels = [job.resolve(k) for k in (sp.kernels or [])] + ([job.resolve(sp.meta_kernel)] if sp.meta_kernel else [])
        t1, t2 = frames[0].time_s, frames[1].time_s
        td = 0.5 * (t1 + t2) if tr.d_time_s is None else float(tr.d_time_s)
        try:
            st = spice_states(kernels, spacecraft=sp.spacecraft, body=sp.body, times_et=[t1, td, t2],
                              instrument=sp.instrument if att.law == "source" else None, body_frame=sp.body_frame,
                              abcorr=sp.abcorr)
        except MonostereoError as exc:
            raise type(exc)(f"{source}: {exc}") from None
        r, v, times = list(st.position_m), list(st.velocity_m_s), [t1, td, t2]
        if att.law == "source":
            for k in (0, 1):
                R = st.R_fixed_from_instrument[2 * k] @ mount
                frames[k] = frames[k].model_copy(update={"R_object_from_camera": tuple(_vec(x) for x in R)})
    tru.update(s1_m=_vec(r[0]), d_m=_vec(r[1]), s2_m=_vec(r[2]), times_s=_vec(times), s1_sigma_m=sigma, d_sigma_m=sigma,
               s2_sigma_m=sigma)
    if all(np.all(np.isfinite(x)) for x in v):
        tru["velocities_m_s"] = tuple(_vec(x) for x in v)
    update["frames"] = frames
    update["trajectory"] = tr.model_copy(update=tru)
    update["digest"] = hashlib.sha256((job.digest + repr(sorted((k, repr(v)) for k, v in update.items()))).encode()).hexdigest()
    return job.model_copy(update=update)
