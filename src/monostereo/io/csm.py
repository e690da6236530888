"""USGS Community Sensor Model frame ISDs (the JSON that ALE writes and usgscsm reads).

Keys read (``name_model = "USGS_ASTRO_FRAME_SENSOR_MODEL"`` only; a line scanner or any other
model is refused with the key named): ``instrument_position`` (km, J2000, relative to the
target), ``instrument_pointing`` (scalar-first quaternions J2000 -> the first time-dependent
frame, then ``constant_rotation``, row-major, to the sensor frame ``constant_frames[0]``),
``body_rotation`` (the same, J2000 -> body-fixed), ``center_ephemeris_time``,
``focal_length_model.focal_length`` (mm; a value that gives a field of view wider than
:data:`MAX_HALF_FOV_RAD` from the detector's size is read as metres -- Hayabusa AMICA's ISD gives
0.1208 for 120.8 mm -- and the note says so), ``focal2pixel_samples`` / ``focal2pixel_lines``
(``[offset, d/dx, d/dy]`` px per mm: some missions take samples from y, some have a negative
line scale), ``detector_center`` (``{line, sample}``; null -> the image's own centre),
``detector_sample_summing`` / ``detector_line_summing``, ``starting_detector_sample`` /
``starting_detector_line``, ``image_samples`` / ``image_lines``, ``optical_distortion``
(``radial``: usgscsm's undistorted = distorted (1 - (k0 + k1 r^2 + k2 r^4)); ``transverse``:
usgscsm's 10-term polynomials distorted = f(undistorted); ``dawnfc``: distorted = undistorted
(1 + k r^2); each fitted with OpenCV's Brown model and refused when the fit misses by more
than 0.05 px; ``lunarorbiter`` and any other model are refused) and ``radii`` (km).

Pixels as usgscsm (``computePixel``): ``detector sample = sample * summing + starting sample``,
then ``focal2pixel``; image coordinates with the centre of the top-left pixel at (0.5, 0.5)
(CSM), so this project's ``col = sample - 0.5``, ``row = line - 0.5``.

Convention: usgscsm's frame model projects with ``x = f p_x / p_z`` (the sign of p_z is not
looked at): the scene is on the side of the focal plane the target is on, so the look sign is
that of the target centre's z in the sensor frame (Apollo Metric, Lunar Orbiter, New Horizons
LORRI: -1; the others +1). R_object_from_camera is body-fixed (``body_rotation``'s frame) and
this project's camera (x right, y up, looking along -Z), via
:func:`monostereo.geometry.focal_plane.camera_from_focal_plane`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from monostereo.errors import ConfigError, DataError, MonostereoError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotation import quaternion_from_rotation, rotation_from_quaternion

__all__ = ["CsmFrame", "read_csm_isd", "FRAME_MODEL", "MAX_HALF_FOV_RAD", "ONE_RECORD_TOLERANCE_S"]

FRAME_MODEL = "USGS_ASTRO_FRAME_SENSOR_MODEL"
#: Half the widest field of view (rad) a focal length in mm may give before it is read as metres.
MAX_HALF_FOV_RAD = 1.4
#: A one-record table holds at a time this close to its record (s).
ONE_RECORD_TOLERANCE_S = 1e-3


@dataclass(frozen=True)
class CsmFrame:
    """A frame ISD as this project's camera and body-fixed pose (SI).

    Attributes: ``path``, ``et`` (s, the ISD's ``center_ephemeris_time``), ``camera``,
    ``pose``, ``velocity_m_s`` (body-fixed, (3,) or NaN), ``look_sign``,
    ``R_sensor_from_camera``, ``R_fixed_from_j2000``, ``radii_m`` (a, a, c), ``misfit_px``
    (distortion fit), ``notes`` (unit fixes), ``platform``, ``sensor``, ``isd`` (the JSON).
    """

    path: Path
    et: float
    camera: Camera
    pose: Pose
    velocity_m_s: np.ndarray
    look_sign: float
    R_sensor_from_camera: np.ndarray
    R_fixed_from_j2000: np.ndarray
    radii_m: np.ndarray
    misfit_px: float
    notes: tuple
    platform: str
    sensor: str
    isd: dict = field(repr=False)

    def pixels(self) -> None:
        """An ISD holds no pixels: give the frame's image in the job (``image = ...``)."""
        return None


def _get(d: dict, key: str, path: Path, *, parent: str = ""):
    if not isinstance(d, dict) or key not in d:
        raise DataError(f"{str(path)!r}: the ISD has no key {parent + key!r}: it is not a complete frame ISD (write it "
                        "with ALE's isd_generate)")
    return d[key]


def _floats(v, n, key, path):
    try:
        a = np.asarray(v, float)
    except (TypeError, ValueError):
        raise DataError(f"{str(path)!r}: ISD key {key!r} = {v!r} is not numbers") from None
    if a.size != n or not np.all(np.isfinite(a)):
        raise DataError(f"{str(path)!r}: ISD key {key!r} has {a.size} values (or NaN): expected {n}")
    return a.reshape(-1)


def _at(times, t, key, path):
    times = np.asarray(times, float)
    if times.size == 1:
        if abs(t - times[0]) > ONE_RECORD_TOLERANCE_S:
            raise DataError(f"{str(path)!r}: {key} holds one record at ET {times[0]!r} s, not at the image time "
                            f"{t!r} s: regenerate the ISD")
        return 0, 0, 0.0
    if not times[0] <= t <= times[-1]:
        raise DataError(f"{str(path)!r}: the image time ET {t!r} s is outside {key} [{times[0]!r}, {times[-1]!r}] s: "
                        "regenerate the ISD with a wider span")
    k = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.size - 2))
    return k, k + 1, (t - times[k]) / (times[k + 1] - times[k])


def _rotation(block: dict, t: float, key: str, path: Path) -> np.ndarray:
    """R_to_from_J2000 of an orientation block at t (slerp, then the constant rotation)."""
    from monostereo.orbit.attitude import slerp

    q = np.asarray(_get(block, "quaternions", path, parent=key + "."), float).reshape(-1, 4)
    i, j, u = _at(_get(block, "ephemeris_times", path, parent=key + "."), t, key, path)
    qq = q[i] if i == j else slerp(q[i], q[j], u)
    R = rotation_from_quaternion(qq)  # SPICE q2m
    cr = block.get("constant_rotation")
    if cr is not None:
        R = _floats(cr, 9, key + ".constant_rotation", path).reshape(3, 3) @ R
    return R


def _state(block: dict, t: float, key: str, path: Path):
    r = np.asarray(_get(block, "positions", path, parent=key + "."), float).reshape(-1, 3) * 1e3
    v = block.get("velocities")
    v = None if v is None else np.asarray(v, float).reshape(-1, 3) * 1e3
    i, j, u = _at(_get(block, "ephemeris_times", path, parent=key + "."), t, key, path)
    rr = (1 - u) * r[i] + u * r[j]
    vv = None if v is None else (1 - u) * v[i] + u * v[j]
    return rr, vv


def _distortion(od, path: Path, k0_out: list | None = None):
    """(undistort, distort) callables in the focal plane (m) of the ISD's distortion, or (None, None).

    The radial model's constant term k0 is returned in ``k0_out`` (folded into the focal
    length by the caller); the callables then hold k1, k2 divided by (1 - k0).
    """
    if od is None:
        return None, None
    if not isinstance(od, dict) or len(od) != 1:
        raise ConfigError(f"{str(path)!r}: ISD optical_distortion = {od!r}: expected one model (radial, transverse, dawnfc)")
    (model, params), = od.items()
    if model == "radial":
        k = list(_get(params, "coefficients", path, parent="optical_distortion.radial."))
        k = np.asarray(k + [0.0] * (3 - len(k)), float)[:3]
        if k0_out is not None:
            k0_out.append(float(k[0]))
        if not np.any(k[1:]):
            return None, None
        k1, k2 = k[1:] / (1 - k[0])

        def undistort(x, y):  # usgscsm Distortion.cpp RADIAL (mm), without the scale k0
            xm, ym = x * 1e3, y * 1e3
            rr = xm * xm + ym * ym
            dr = rr * (k1 + rr * k2)
            return xm * (1 - dr) * 1e-3, ym * (1 - dr) * 1e-3

        return undistort, None
    if model == "dawnfc":
        k = float(_floats(_get(params, "coefficients", path, parent="optical_distortion.dawnfc."), 1,
                          "optical_distortion.dawnfc.coefficients", path)[0])

        def distort(x, y):  # usgscsm DAWNFC: distorted = undistorted (1 + k r^2), mm
            xm, ym = x * 1e3, y * 1e3
            g = 1 + k * (xm * xm + ym * ym)
            return xm * g * 1e-3, ym * g * 1e-3

        return None, distort
    if model == "transverse":
        cx = _floats(_get(params, "x", path, parent="optical_distortion.transverse."), 10, "optical_distortion.transverse.x", path)
        cy = _floats(_get(params, "y", path, parent="optical_distortion.transverse."), 10, "optical_distortion.transverse.y", path)

        def distort(x, y):  # usgscsm distortionFunction (mm)
            u, v = x * 1e3, y * 1e3
            terms = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v, u**3, u * u * v, u * v * v, v**3])
            return np.tensordot(cx, terms, 1) * 1e-3, np.tensordot(cy, terms, 1) * 1e-3

        return None, distort
    raise ConfigError(f"{str(path)!r}: ISD optical_distortion.{model} is a distortion model monostereo does not model "
                      "(it reads radial, transverse and dawnfc): use the frame without distortion")


def read_csm_isd(path: str | os.PathLike, *, distortion: str = "fit") -> CsmFrame:
    """Read a CSM frame ISD into this project's camera and body-fixed pose.

    ``distortion = "fit"`` (default) carries the ISD's distortion into the Brown model (or
    refuses it); ``"ignore"`` leaves it out (a note says so): the geometry without the lens.

    Raises
    ------
    ConfigError
        Not a frame model (``name_model``, e.g. a line scanner), a distortion model that is not
        modelled or that the Brown model cannot follow to 0.05 px (the key is named).
    DataError
        Not JSON, a missing or malformed key, a time outside a table.
    """
    p = Path(path)
    if not p.is_file():
        raise DataError(f"ISD {str(p)!r} does not exist: check the path (relative to the job file)")
    try:
        isd = json.loads(p.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{str(p)!r} is not a JSON ISD ({exc})") from None
    if not isinstance(isd, dict):
        raise DataError(f"{str(p)!r}: an ISD is a JSON object, got {type(isd).__name__}")
    model = _get(isd, "name_model", p)
    if model != FRAME_MODEL:
        raise ConfigError(f"{str(p)!r}: ISD name_model = {model!r} is not supported: monostereo reads frame cameras "
                          f"({FRAME_MODEL!r}); a line scanner or SAR needs another tool")
    notes = []
    t = float(_get(isd, "center_ephemeris_time", p))
    w, h = int(_get(isd, "image_samples", p)), int(_get(isd, "image_lines", p))
    fs = _floats(_get(isd, "focal2pixel_samples", p), 3, "focal2pixel_samples", p)
    fl = _floats(_get(isd, "focal2pixel_lines", p), 3, "focal2pixel_lines", p)
    Ait = np.array([[fs[1], fs[2]], [fl[1], fl[2]]])  # (det sample, det line) per mm of (x, y)
    if abs(np.linalg.det(Ait)) < 1e-12:
        raise DataError(f"{str(p)!r}: focal2pixel_samples/lines {fs.tolist()} / {fl.tolist()} are singular")
    ss = float(isd.get("detector_sample_summing", 1) or 1)
    ls = float(isd.get("detector_line_summing", 1) or 1)
    s0 = float(isd.get("starting_detector_sample", 0) or 0)
    l0 = float(isd.get("starting_detector_line", 0) or 0)
    dc = isd.get("detector_center")
    if dc is None:
        cs, cl = w / 2 * ss + s0, h / 2 * ls + l0
        notes.append("detector_center is null: the image's own centre is used")
    else:
        cs = float(_get(dc, "sample", p, parent="detector_center."))
        cl = float(_get(dc, "line", p, parent="detector_center."))
    # (det sample - cs - fs0, det line - cl - fl0) = Ait (x, y); det = (col + 0.5) summing + start
    inv = np.linalg.inv(Ait)
    D = np.array([[ss, 0.0, 0.5 * ss + s0 - cs - fs[0]], [0.0, ls, 0.5 * ls + l0 - cl - fl[0]]])
    M = inv @ D * 1e-3  # focal (m) = M (col, row, 1)
    f_mm = float(_get(_get(isd, "focal_length_model", p), "focal_length", p, parent="focal_length_model."))
    half = np.max(np.abs(M[:, :2] @ np.array([[0, w, 0, w], [0, 0, h, h]]) + M[:, 2:] - 0)) * 1e3  # mm, a corner
    if not f_mm > 0:
        raise DataError(f"{str(p)!r}: focal_length_model.focal_length = {f_mm!r}: must be positive (mm)")
    if np.arctan2(half, f_mm) > MAX_HALF_FOV_RAD and np.arctan2(half, f_mm * 1e3) <= MAX_HALF_FOV_RAD:
        notes.append(f"focal_length_model.focal_length = {f_mm:g} gives a {2 * np.degrees(np.arctan2(half, f_mm)):.0f} deg "
                     f"field of view in mm: read as metres ({f_mm * 1e3:g} mm)")
        f_mm *= 1e3
    if distortion not in ("fit", "ignore"):
        raise ConfigError(f"distortion = {distortion!r}: give 'fit' or 'ignore'")
    if distortion == "ignore":
        undistort = distort = None
        notes.append("optical_distortion ignored (distortion = 'ignore')")
    else:
        undistort, distort = _distortion(isd.get("optical_distortion"), p, k0_out := [])
        if k0_out and k0_out[0]:
            # usgscsm's radial k0 is a scale: (1 - k0) x = (x / f') f with f' = f / (1 - k0) (exact)
            f_mm /= 1 - k0_out[0]
            notes.append(f"optical_distortion.radial.coefficients[0] = {k0_out[0]:g} (a scale) folded into the focal "
                         f"length: {f_mm:.6g} mm")
    R_fix_j = _rotation(_get(isd, "body_rotation", p), t, "body_rotation", p)
    R_sen_j = _rotation(_get(isd, "instrument_pointing", p), t, "instrument_pointing", p)
    r, v = _state(_get(isd, "instrument_position", p), t, "instrument_position", p)
    pos = R_fix_j @ r
    R_fix_sen = R_fix_j @ R_sen_j.T
    zc = (R_fix_sen.T @ (-pos))[2]
    if abs(zc) < 1e-6 * np.linalg.norm(pos):
        raise DataError(f"{str(p)!r}: the target centre is 90 deg off the boresight: the look sign is undefined")
    sign = 1.0 if zc > 0 else -1.0
    from monostereo.geometry.focal_plane import camera_from_focal_plane

    if sign < 0:
        # usgscsm: x = f p_x / p_z with p_z < 0, i.e. the scene along -(x, y, f) = (-x, -y, -f): in the
        # point-reflected focal plane x' = -x the look is (x', y', -f)
        M = -M
        undistort = None if undistort is None else (lambda x, y, g=undistort: tuple(-a for a in g(-x, -y)))
        distort = None if distort is None else (lambda x, y, g=distort: tuple(-a for a in g(-x, -y)))
    try:
        camera, R_sc, misfit = camera_from_focal_plane(focal_length=f_mm * 1e-3, focal_from_pixel=M, image_size=(w, h),
                                                       look_sign=sign, undistort=undistort, distort=distort,
                                                       what=f"{str(p)!r} optical_distortion"
                                                       + "".join(f".{k}" for k in (isd.get("optical_distortion") or {})))
    except MonostereoError as exc:
        raise ConfigError(str(exc)) from None
    vel = np.full(3, np.nan)
    if v is not None:
        ab = _get(isd, "body_rotation", p).get("angular_velocities")
        wv = np.zeros(3) if ab is None else R_fix_j @ np.asarray(ab, float).reshape(-1, 3)[0]
        vel = R_fix_j @ v - np.cross(wv, pos)
    radii = _get(isd, "radii", p)
    unit = str(radii.get("unit", "km")).lower()
    scale = {"km": 1e3, "m": 1.0}.get(unit)
    if scale is None:
        raise DataError(f"{str(p)!r}: radii.unit = {unit!r}: expected km or m")
    a, c = float(_get(radii, "semimajor", p, parent="radii.")), float(_get(radii, "semiminor", p, parent="radii."))
    R = rotation_from_quaternion(quaternion_from_rotation(R_fix_sen @ R_sc))
    return CsmFrame(p, t, camera, Pose(pos, R), vel, sign, R_sc, R_fix_j, np.array([a, a, c]) * scale, misfit,
                    tuple(notes), str(isd.get("name_platform", "")), str(isd.get("name_sensor", "")), isd)
