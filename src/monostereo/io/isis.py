"""ISIS3 cubes after ``spiceinit``: pixels, label, attached SPICE tables, camera, AlphaCube.

* Pixels through GDAL's ISIS3 driver (rasterio); the label through ``pvl``.
* The attached binary tables (``InstrumentPosition``, ``InstrumentPointing``,
  ``BodyRotation``, ``SunPosition``) are decoded from the label's field list: each
  ``Object = Table`` gives ``StartByte`` (1-based), ``Records``, ``ByteOrder`` (Lsb/Msb)
  and its ``Field`` groups (Name, Type Double/Real/Integer/Text, Size) in record order.
* ``NaifKeywords``: ``INS<code>_FOCAL_LENGTH`` (mm), ``_PIXEL_PITCH`` (mm), ``_TRANSX`` /
  ``_TRANSY`` (detector px -> focal plane mm), ``_ITRANSS`` / ``_ITRANSL`` (the inverse), the
  CCD centre (``_CCD_CENTER`` or the instrument kernel's 11450.5, 11450.5 for the Apollo Metric
  scan), ``_PP`` (principal point, mm) and the Apollo Metric distortion ``_OD_K`` /
  ``_DECENTER`` (ISIS ``ApolloMetricDistortionMap``: undistorted = (1 + k1 r^2 + k2 r^4 + k3 r^6)
  (d - pp) + decentering). Other distortion keywords are refused (:class:`ConfigError`).
* ``AlphaCube``: the cube is a crop / reduction of the original detector grid ("alpha"):
  ``alpha = AlphaStarting + (beta - 0.5) (AlphaEnding - AlphaStarting) / BetaSamples``
  (1-based pixel centres, ISIS ``AlphaCube::AlphaSample``).

Interpolation to the exposure time (ISIS does this; read in ISIS3's ``SpicePosition`` and
``SpiceRotation``): a table of one record is that record (ISIS returns it at any time; here
the exposure must be within :data:`ONE_RECORD_TOLERANCE_S` of it, else a DataError); with
more records positions are interpolated linearly between the neighbours (``CacheType =
Linear``, ISIS ``SetEphemerisTimeMemcache`` / ale ``LINEAR``) or by cubic Hermite with the
table's velocities (``CacheType = HermiteSpline``); rotations by slerp of the quaternions
(ale ``SLERP``, what ISIS's memory cache uses); no extrapolation (a time outside a table is a
DataError naming the table).

Convention:
    * Times are SPICE ET (TDB seconds after J2000). Table positions are km in J2000,
      relative to the target (``InstrumentPosition``: light time and stellar aberration
      corrected, ``LT+S``, as spiceinit writes them); SI here.
    * Quaternions are SPICE's (scalar first), ``q2m(q) = R_to_from_J2000`` (the C-matrix);
      ``ConstantRotation`` (row-major) turns the last time-dependent frame into
      ``ConstantFrames[0]`` (the camera, or for BodyRotation the body-fixed frame).
    * The result (:class:`IsisCube`) is in the body-fixed frame of ``BodyRotation`` (for the
      Moon ``ConstantFrames[0] = 310001``, the Mean Earth frame) in metres:
      ``R_object_from_camera`` is this project's camera (x right, y up, looking along -Z),
      i.e. ``R_fixed_from_J2000 @ R_J2000_from_isiscam @ R_isiscam_from_camera``
      (:func:`monostereo.geometry.focal_plane.camera_from_focal_plane`).
"""

from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from monostereo.errors import ConfigError, DataError, MonostereoError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotation import quaternion_from_rotation, rotation_from_quaternion

__all__ = [
    "IsisTable",
    "AlphaCube",
    "IsisCamera",
    "IsisCube",
    "read_isis_cube",
    "read_isis_label",
    "SPICE_TABLES",
    "ONE_RECORD_TOLERANCE_S",
]

#: The tables ``spiceinit`` attaches that a cube must have.
SPICE_TABLES = ("InstrumentPosition", "InstrumentPointing", "BodyRotation", "SunPosition")
#: A one-record table holds at a time this close to its record (s).
ONE_RECORD_TOLERANCE_S = 1e-3

_TYPES = {"Double": 8, "Real": 4, "Integer": 4, "Text": 1}


@dataclass(frozen=True)
class IsisTable:
    """One attached table: its label keywords and its columns (``fields[name]`` (n, size)).

    ``et`` (n,) is the ``ET`` column when present.
    """

    name: str
    keywords: dict
    fields: dict

    @property
    def et(self) -> np.ndarray:
        return np.asarray(self.fields["ET"], float)[:, 0]

    def columns(self, names, *, source: str) -> np.ndarray:
        """The columns ``names`` side by side (n, k), a DataError naming a missing one."""
        missing = [n for n in names if n not in self.fields]
        if missing:
            raise DataError(f"{source}: table {self.name!r} has no field {missing[0]!r} (its fields: "
                            f"{', '.join(self.fields)}): the cube's SPICE tables are incomplete; rerun spiceinit")
        return np.concatenate([np.asarray(self.fields[n], float) for n in names], axis=1)


@dataclass(frozen=True)
class AlphaCube:
    """Cube ("beta") pixels -> original detector ("alpha") pixels, 1-based centres (ISIS)."""

    alpha_samples: int
    alpha_lines: int
    start_sample: float
    start_line: float
    end_sample: float
    end_line: float
    beta_samples: int
    beta_lines: int

    @classmethod
    def identity(cls, samples: int, lines: int) -> "AlphaCube":
        return cls(samples, lines, 0.5, 0.5, samples + 0.5, lines + 0.5, samples, lines)

    @classmethod
    def reduced(cls, alpha_samples: int, alpha_lines: int, beta_samples: int, beta_lines: int) -> "AlphaCube":
        """The whole detector reduced to ``beta`` pixels (the SML frames: 22900 -> 1012)."""
        return cls(alpha_samples, alpha_lines, 0.5, 0.5, alpha_samples + 0.5, alpha_lines + 0.5, beta_samples,
                   beta_lines)

    @property
    def scale(self) -> tuple[float, float]:
        """Alpha pixels per beta pixel along samples and lines."""
        return ((self.end_sample - self.start_sample) / self.beta_samples,
                (self.end_line - self.start_line) / self.beta_lines)

    def alpha_from_beta(self, sample, line):
        """Alpha (sample, line) of beta (sample, line), both 1-based pixel centres."""
        ks, kl = self.scale
        return (self.start_sample + (np.asarray(sample, float) - 0.5) * ks,
                self.start_line + (np.asarray(line, float) - 0.5) * kl)

    def focal_from_colrow(self, camera: "IsisCamera") -> np.ndarray:
        """The 2 x 3 affine ``focal (m) = M @ (col, row, 1)`` of 0-based beta pixel centres."""
        ks, kl = self.scale
        # 0-based col -> beta sample col + 1 -> alpha S = start + (col + 0.5) ks; detector px -> focal mm
        s0, l0 = self.start_sample + 0.5 * ks, self.start_line + 0.5 * kl
        tx, ty = np.asarray(camera.transx, float), np.asarray(camera.transy, float)
        cs, cl = camera.ccd_center
        M = np.array([[tx[1] * ks, tx[2] * kl, tx[0] + tx[1] * (s0 - cs) + tx[2] * (l0 - cl)],
                      [ty[1] * ks, ty[2] * kl, ty[0] + ty[1] * (s0 - cs) + ty[2] * (l0 - cl)]])
        return M * 1e-3


@dataclass(frozen=True)
class IsisCamera:
    """The ``NaifKeywords`` camera (raw ISIS units: mm and detector pixels).

    ``distortion``: ``{"model": "apollo_metric", "k": (k1, k2, k3) mm^-2.., "decenter": (j1, j2,
    t0)}`` or ``{"model": "none"}``.
    """

    naif_code: int
    focal_length_mm: float
    pixel_pitch_mm: float
    transx: tuple
    transy: tuple
    itranss: tuple
    itransl: tuple
    ccd_center: tuple
    principal_point_mm: tuple
    distortion: dict

    def undistort_mm(self, xd, yd):
        """ISIS's undistorted focal plane (mm, principal point kept) of distorted (mm)."""
        x0, y0 = self.principal_point_mm
        x, y = np.asarray(xd, float) - x0, np.asarray(yd, float) - y0
        if self.distortion.get("model") != "apollo_metric":
            return x + x0, y + y0
        k1, k2, k3 = self.distortion["k"]
        j1, j2, t0 = self.distortion["decenter"]
        rr = x * x + y * y
        dr = 1 + k1 * rr + k2 * rr**2 + k3 * rr**3
        dt = j1 * rr + j2 * rr**2
        # ISIS returns them relative to the principal point; add it back (removed again by the camera)
        return dr * x - dt * np.sin(t0) + x0, dr * y + dt * np.cos(t0) + y0


@dataclass(frozen=True)
class IsisCube:
    """An ISIS3 cube with its pose at the exposure (SI, body-fixed; see the module docstring).

    Attributes
    ----------
    path : Path
    et : float
        Exposure time, SPICE ET (s).
    camera : Camera
        This project's camera of the cube's pixel grid (distortion fitted, see ``misfit_px``).
    pose : Pose
        Projection centre (m) and R_object_from_camera, body-fixed.
    velocity_m_s : (3,) array
        Body-fixed velocity (m/s) including the frame's rotation (d/dt of the fixed position).
    R_fixed_from_j2000 : (3, 3) array
    R_j2000_from_isiscam : (3, 3) array
        The ISIS camera frame (the frame of ``InstrumentPointing``) in J2000.
    R_isiscam_from_camera : (3, 3) array
    sun_position_m : (3,) array
        Body-fixed position of the Sun (m).
    radii_m : (3,) array
    target, spacecraft, instrument : str
    alpha : AlphaCube
    isis_camera : IsisCamera
    tables : dict
        name -> IsisTable.
    misfit_px : float
        The Brown fit's largest misfit to ISIS's distortion over the frame (px).
    """

    path: Path
    et: float
    camera: Camera
    pose: Pose
    velocity_m_s: np.ndarray
    R_fixed_from_j2000: np.ndarray
    R_j2000_from_isiscam: np.ndarray
    R_isiscam_from_camera: np.ndarray
    sun_position_m: np.ndarray
    radii_m: np.ndarray
    target: str
    spacecraft: str
    instrument: str
    alpha: AlphaCube
    isis_camera: IsisCamera
    tables: dict = field(repr=False)
    misfit_px: float = 0.0
    label: object = field(default=None, repr=False)

    def pixels(self) -> np.ndarray:
        """The cube's first band as float32 (ISIS special pixels -> NaN)."""
        return read_isis_pixels(self.path)

    def for_grid(self, alpha: AlphaCube, *, image_size: tuple[int, int] | None = None) -> "IsisCube":
        """The same exposure seen through another grid of the same detector (e.g. the whole
        frame reduced: ``AlphaCube.reduced(22900, 22900, 1012, 1012)``)."""
        size = image_size or (alpha.beta_samples, alpha.beta_lines)
        camera, R_ic, misfit = _camera_of(self.isis_camera, alpha, size, str(self.path))
        R = self.R_fixed_from_j2000 @ self.R_j2000_from_isiscam @ R_ic
        return IsisCube(self.path, self.et, camera, Pose(self.pose.position, R), self.velocity_m_s,
                        self.R_fixed_from_j2000, self.R_j2000_from_isiscam, R_ic, self.sun_position_m, self.radii_m,
                        self.target, self.spacecraft, self.instrument, alpha, self.isis_camera, self.tables, misfit,
                        self.label)


# ----------------------------------------------------------------------------------------
# label, tables, pixels
# ----------------------------------------------------------------------------------------
def read_isis_label(path: str | os.PathLike):
    """The PVL label of a cube (a ``pvl.PVLModule``), DataError if it is not an ISIS3 cube."""
    with warnings.catch_warnings():  # pvl warns (ImportWarning) that the optional multidict is absent
        warnings.simplefilter("ignore", ImportWarning)
        warnings.simplefilter("ignore", PendingDeprecationWarning)  # and that its Units class is deprecated
        import pvl

    p = Path(path)
    if not p.is_file():
        raise DataError(f"ISIS cube {str(p)!r} does not exist: check the path (relative to the job file)")
    with p.open("rb") as fh:
        head = fh.read(4 << 20)
    m = re.search(rb"\r?\nEnd[ \t]*(\r?\n|\x00|$)", head)
    if not head.lstrip().startswith(b"Object = IsisCube") or m is None:
        raise DataError(f"{str(p)!r} is not an ISIS3 cube (no 'Object = IsisCube' label ending in 'End'): "
                        "give a cube written by ISIS3 (e.g. after spiceinit)")
    try:
        return pvl.loads(head[: m.end()].decode("latin-1"))
    except Exception as exc:  # pvl raises its own LexerError / ParseError types
        raise DataError(f"{str(p)!r}: the ISIS label does not parse as PVL ({type(exc).__name__}: {exc})") from None


def _tables(label, path: Path) -> dict:
    out = {}
    data = None
    for key, obj in label.items():
        if key != "Table":
            continue
        name = str(obj.get("Name", ""))
        try:
            start = int(obj["StartByte"]) - 1
            n = int(obj["Records"])
            order = {"Lsb": "<", "Msb": ">"}[str(obj.get("ByteOrder", "Lsb"))]
        except (KeyError, ValueError, TypeError) as exc:
            raise DataError(f"{str(path)!r}: table {name!r} lacks a valid StartByte/Records/ByteOrder ({exc})") from None
        fields = [v for k, v in obj.items() if k == "Field"]
        dtype = []
        for fd in fields:
            ftype, size = str(fd.get("Type")), int(fd.get("Size", 1))
            if ftype not in _TYPES:
                raise DataError(f"{str(path)!r}: table {name!r} field {fd.get('Name')!r} has type {ftype!r}: "
                                f"ISIS tables hold {', '.join(_TYPES)}")
            code = {"Double": "f8", "Real": "f4", "Integer": "i4"}.get(ftype)
            dtype.append((str(fd["Name"]), f"S{size}" if ftype == "Text" else (order + code, (size,))))
        dt = np.dtype(dtype)
        if "Bytes" in obj and int(obj["Bytes"]) != dt.itemsize * n:
            raise DataError(f"{str(path)!r}: table {name!r} says Bytes = {obj['Bytes']} but its {len(fields)} fields "
                            f"x {n} records take {dt.itemsize * n}: the field list does not match the data")
        if data is None:
            data = path.read_bytes()
        if start < 0 or start + dt.itemsize * n > len(data):
            raise DataError(f"{str(path)!r}: table {name!r} (StartByte {start + 1}, {dt.itemsize * n} bytes) runs past "
                            f"the end of the file ({len(data)} bytes): the cube is truncated")
        rec = np.frombuffer(data, dtype=dt, count=n, offset=start)
        cols = {}
        for fname, *_ in dtype:
            a = rec[fname]
            cols[fname] = a if a.dtype.kind == "S" else np.asarray(a, float).reshape(n, -1)
        out[name] = IsisTable(name, {k: v for k, v in obj.items() if k != "Field"}, cols)
    return out


def read_isis_pixels(path: str | os.PathLike) -> np.ndarray:
    """Band 1 of a cube through GDAL's ISIS3 driver, float32, special pixels as NaN."""
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning, RasterioIOError

    p = Path(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            with rasterio.open(p) as ds:
                a = ds.read(1).astype(np.float32)
                nodata = ds.nodata
    except RasterioIOError as exc:
        raise DataError(f"{str(p)!r}: GDAL cannot read the cube's pixels ({exc})") from None
    bad = ~np.isfinite(a) | (a <= -3.0e38) | (a >= 3.0e38)  # ISIS Null, Lrs, Lis, His, Hrs
    if nodata is not None:
        bad |= a == np.float32(nodata)
    a[bad] = np.nan
    return a


# ----------------------------------------------------------------------------------------
# interpolation (as ISIS does it, see the module docstring)
# ----------------------------------------------------------------------------------------
def _bracket(t_tab: np.ndarray, t: float, what: str):
    if t_tab.size == 1:
        if abs(t - t_tab[0]) > ONE_RECORD_TOLERANCE_S:
            raise DataError(f"{what}: the exposure time ET {t!r} s is outside the table, which holds one record at ET "
                            f"{t_tab[0]!r} s: give the cube's own exposure time (or rerun spiceinit for this time)")
        return 0, 0, 0.0
    if not t_tab[0] <= t <= t_tab[-1]:
        raise DataError(f"{what}: the exposure time ET {t!r} s is outside the table's span [{t_tab[0]!r}, "
                        f"{t_tab[-1]!r}] s: rerun spiceinit with padding, or give a time inside")
    k = int(np.clip(np.searchsorted(t_tab, t, side="right") - 1, 0, t_tab.size - 2))
    return k, k + 1, (t - t_tab[k]) / (t_tab[k + 1] - t_tab[k])


def _position(table: IsisTable, t: float, what: str):
    r = table.columns(("J2000X", "J2000Y", "J2000Z"), source=what) * 1e3
    has_v = all(k in table.fields for k in ("J2000XV", "J2000YV", "J2000ZV"))
    v = table.columns(("J2000XV", "J2000YV", "J2000ZV"), source=what) * 1e3 if has_v else None
    et = table.columns(("ET",), source=what)[:, 0]
    i, j, u = _bracket(et, t, f"{what}: table {table.name!r}")
    if i == j:
        return r[i], (None if v is None else v[i])
    cache = str(table.keywords.get("CacheType", "Linear"))
    if cache.lower().startswith("hermite") and v is not None:
        from monostereo.orbit import Ephemeris

        rr, vv = Ephemeris(et[[i, j]], r[[i, j]], v[[i, j]]).state(t)
        return np.asarray(rr, float), np.asarray(vv, float)
    rr = (1 - u) * r[i] + u * r[j]
    vv = None if v is None else (1 - u) * v[i] + u * v[j]
    return rr, vv


def _rotation(table: IsisTable, t: float, what: str):
    """R_frame_from_J2000 (ConstantRotation applied) and the angular velocity (rad/s, J2000? as tabled)."""
    from monostereo.orbit.attitude import slerp

    q = table.columns(("J2000Q0", "J2000Q1", "J2000Q2", "J2000Q3"), source=what)
    et = table.columns(("ET",), source=what)[:, 0]
    i, j, u = _bracket(et, t, f"{what}: table {table.name!r}")
    qq = q[i] if i == j else slerp(q[i], q[j], u)
    R = rotation_from_quaternion(qq)  # SPICE q2m: the matrix R_frame_from_J2000
    av = None
    if all(k in table.fields for k in ("AV1", "AV2", "AV3")):
        a = table.columns(("AV1", "AV2", "AV3"), source=what)
        av = a[i] if i == j else (1 - u) * a[i] + u * a[j]
    cr = table.keywords.get("ConstantRotation")
    if cr is not None:
        C = np.asarray(cr, float)
        if C.size != 9:
            raise DataError(f"{what}: table {table.name!r} ConstantRotation has {C.size} values: expected 9 (3 x 3)")
        R = C.reshape(3, 3) @ R
    return R, av


# ----------------------------------------------------------------------------------------
# the camera
# ----------------------------------------------------------------------------------------
def _naif_camera(label, code: int, path: Path) -> IsisCamera:
    nk = label.get("NaifKeywords")
    if nk is None:
        raise DataError(f"{str(path)!r} has no NaifKeywords object: it was not spiceinit-ed with a recent ISIS3 (the "
                        "camera keywords live there); rerun spiceinit")
    pre = f"INS{code}_"

    def get(key, default=None, *, n=None):
        v = nk.get(pre + key, default)
        if v is None:
            raise DataError(f"{str(path)!r}: NaifKeywords lacks {pre + key}: rerun spiceinit (the instrument kernel "
                            "defines it)")
        if n is not None:
            a = [float(x) for x in (v if isinstance(v, (list, tuple)) else [v])]
            if len(a) != n:
                raise DataError(f"{str(path)!r}: NaifKeywords {pre + key} = {v!r} has {len(a)} values, expected {n}")
            return tuple(a)
        return v

    supported = {"FOCAL_LENGTH", "PIXEL_PITCH", "TRANSX", "TRANSY", "ITRANSS", "ITRANSL", "PP", "OD_K", "DECENTER",
                 "CCD_CENTER", "BORESIGHT_SAMPLE", "BORESIGHT_LINE", "K", "PIXEL_SAMPLES", "PIXEL_LINES",
                 "FOCAL_LENGTH_UNCERTAINTY"}
    unknown = [k for k in nk.keys() if k.startswith(pre) and k[len(pre):] not in supported
               and any(w in k for w in ("OD_", "DISTORT", "RADIAL", "TRANSVERSE"))]
    if unknown:
        raise ConfigError(f"{str(path)!r}: NaifKeywords {unknown[0]} is a distortion model monostereo does not model "
                          "(it reads the Apollo Metric OD_K/DECENTER): use a CSM ISD of the frame or remove it")
    f = get("FOCAL_LENGTH", n=1)[0]
    pitch = get("PIXEL_PITCH", n=1)[0]
    tx, ty = get("TRANSX", n=3), get("TRANSY", n=3)
    its, itl = get("ITRANSS", n=3), get("ITRANSL", n=3)
    ccd = nk.get(pre + "CCD_CENTER")
    if ccd is None:
        bs, bl = nk.get(pre + "BORESIGHT_SAMPLE"), nk.get(pre + "BORESIGHT_LINE")
        if bs is not None and bl is not None:
            ccd = (float(bs), float(bl))
        elif code == -915240:  # the Apollo 15 Metric IK (apollo15_metric_v2.0001.ti): INS-915240_CCD_CENTER
            ccd = (11450.5, 11450.5)
        else:
            raise DataError(f"{str(path)!r}: NaifKeywords gives no {pre}CCD_CENTER or BORESIGHT_SAMPLE/LINE: the detector "
                            "centre is unknown; add it from the instrument kernel")
    ccd = tuple(float(x) for x in ccd)
    pp = tuple(float(x) for x in nk.get(pre + "PP", (0.0, 0.0)))
    dist = {"model": "none"}
    if pre + "OD_K" in nk:
        k = get("OD_K")
        k = [float(x) for x in (k if isinstance(k, (list, tuple)) else [k])]
        if len(k) != 3 or pre + "DECENTER" not in nk:
            raise ConfigError(f"{str(path)!r}: NaifKeywords {pre}OD_K = {k} is not the Apollo Metric model (three radial "
                              f"terms with {pre}DECENTER): this distortion is not supported")
        dist = {"model": "apollo_metric", "k": tuple(k), "decenter": get("DECENTER", n=3)}
    return IsisCamera(code, float(f), float(pitch), tx, ty, its, itl, ccd, pp, dist)


def _camera_of(cam: IsisCamera, alpha: AlphaCube, size, what: str):
    from monostereo.geometry.focal_plane import camera_from_focal_plane

    try:
        camera, R, misfit = camera_from_focal_plane(
            focal_length=cam.focal_length_mm * 1e-3, focal_from_pixel=alpha.focal_from_colrow(cam), image_size=size,
            principal_point=(cam.principal_point_mm[0] * 1e-3, cam.principal_point_mm[1] * 1e-3), look_sign=-1,
            undistort=None if cam.distortion["model"] == "none" else
            (lambda x, y: tuple(np.asarray(a) * 1e-3 for a in cam.undistort_mm(x * 1e3, y * 1e3))),
            what=what)
    except MonostereoError as exc:
        raise DataError(str(exc)) from None
    return camera, R, misfit


def _exposure_et(label, tables, path: Path) -> float:
    """The exposure ET: the tables' one shared record time, else StartTime (+ half the exposure)."""
    t = tables["InstrumentPointing"].et
    if t.size == 1:
        return float(t[0])
    inst = label["IsisCube"].get("Instrument", {})
    start = inst.get("StartTime")
    if start is None:
        raise DataError(f"{str(path)!r}: Instrument group has no StartTime and the tables hold {t.size} records: "
                        "the exposure time is unknown")
    from monostereo.io.spice import utc_to_et

    et = utc_to_et(str(start).replace("+00:00", ""))
    dur = inst.get("ExposureDuration")
    if dur is not None:
        value = float(dur[0] if isinstance(dur, (list, tuple)) else getattr(dur, "value", dur))
        et += 0.5 * value * 1e-3  # milliseconds in ISIS labels
    return float(et)


def read_isis_cube(path: str | os.PathLike, *, et: float | None = None) -> IsisCube:
    """Read a spiceinit-ed ISIS3 cube: camera, exposure time, body-fixed pose (SI).

    Parameters
    ----------
    path : path
    et : float, optional
        Exposure time (SPICE ET, s); default the cube's own (see :func:`_exposure_et`).

    Raises
    ------
    DataError
        Not a cube, no SPICE tables (not spiceinit-ed), a table without a needed field, a
        time outside a table, a truncated file; each names the file, the key and the fix.
    ConfigError
        A distortion model that is not modelled.
    """
    p = Path(path)
    label = read_isis_label(p)
    try:
        core = label["IsisCube"]["Core"]
        dims = core["Dimensions"]
        size = (int(dims["Samples"]), int(dims["Lines"]))
    except KeyError as exc:
        raise DataError(f"{str(p)!r}: the label lacks IsisCube/Core/Dimensions ({exc})") from None
    tables = _tables(label, p)
    missing = [t for t in SPICE_TABLES if t not in tables]
    if missing:
        raise DataError(f"{str(p)!r} has no {missing[0]} table (tables: {', '.join(tables) or 'none'}): the cube was not "
                        "spiceinit-ed with ATTACH=TRUE; run `spiceinit from=<cube> attach=true` first")
    kern = label["IsisCube"].get("Kernels")
    if kern is None or "NaifFrameCode" not in kern:
        raise DataError(f"{str(p)!r}: the label has no Kernels/NaifFrameCode: run spiceinit first")
    code = int(kern["NaifFrameCode"])
    cam = _naif_camera(label, code, p)
    a = label["IsisCube"].get("AlphaCube")
    if a is None:
        alpha = AlphaCube.identity(*size)
    else:
        alpha = AlphaCube(int(a["AlphaSamples"]), int(a["AlphaLines"]), float(a["AlphaStartingSample"]),
                          float(a["AlphaStartingLine"]), float(a["AlphaEndingSample"]), float(a["AlphaEndingLine"]),
                          int(a["BetaSamples"]), int(a["BetaLines"]))
    t = _exposure_et(label, tables, p) if et is None else float(et)
    what = str(p)
    r, v = _position(tables["InstrumentPosition"], t, what)
    R_cam_j, _ = _rotation(tables["InstrumentPointing"], t, what)
    R_fix_j, av_body = _rotation(tables["BodyRotation"], t, what)
    sun, _ = _position(tables["SunPosition"], t, what)
    camera, R_ic, misfit = _camera_of(cam, alpha, size, what)
    pos = R_fix_j @ r
    vel = np.full(3, np.nan)
    if v is not None:
        # d/dt (R r) = R v - w x (R r), w the body's angular velocity in fixed axes; ISIS tables AV in
        # J2000 axes (SPICE xf2rav of the J2000 -> body state transformation)
        w = np.zeros(3) if av_body is None else R_fix_j @ np.asarray(av_body, float)
        vel = R_fix_j @ v - np.cross(w, pos)
    R_j_ic = R_cam_j.T
    R = R_fix_j @ R_j_ic @ R_ic
    nk = label.get("NaifKeywords", {})
    body_code = None
    radii = None
    for k in nk.keys():
        if k.startswith("BODY") and k.endswith("_RADII"):
            radii = np.asarray(nk[k], float) * 1e3
            body_code = k[4:-6]
    inst = label["IsisCube"].get("Instrument", {})
    rot = quaternion_from_rotation(R)  # normalise (Pose checks orthonormality)
    return IsisCube(p, t, camera, Pose(pos, rotation_from_quaternion(rot)), vel, R_fix_j, R_j_ic, R_ic,
                    R_fix_j @ sun, np.full(3, np.nan) if radii is None else radii, str(inst.get("TargetName", body_code)),
                    str(inst.get("SpacecraftName", "")), str(inst.get("InstrumentId", "")), alpha, cam, tables, misfit,
                    label)

