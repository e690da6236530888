"""Point clouds: LAS 1.4 (laspy) and PLY (plyfile), with per-point precision fields.

Every point carries, besides x, y, z, the fields the intersection gives it:

==================  =======  ====================================================
field               unit     meaning
==================  =======  ====================================================
``sigma_x``         m        1-sigma of x (square root of the covariance diagonal)
``sigma_y``         m        1-sigma of y
``sigma_z``         m        1-sigma of z
``miss_distance``   m        closest distance between the rays (the ray miss)
``angle``           rad      intersection (convergence) angle of the rays
==================  =======  ====================================================

plus any further 1-D per-point arrays given by keyword (``flags=...``,
``reprojection_rms=...``). Fields that were not given are not written.

LAS: point format 6 (LAS 1.4), coordinates as scaled 32-bit integers with scale 0.001 m
(quantisation <= 0.5 mm) unless the extent of the cloud needs a coarser one (more than
about 4000 km across: then the smallest power of ten that fits, e.g. 0.01 m for a whole
Mars); offsets at the centre of the cloud rounded to a metre; the fields as float32 "extra
bytes"; the CRS as an OGC WKT VLR (``laspy.LasHeader.parse_crs`` reads it back).

PLY: binary little-endian (or ASCII), vertex element with float64 x, y, z and the fields
(float32 for the precision fields, the given dtype for the others); the CRS as a one-line
WKT2 in a ``comment crs_wkt ...`` header line.

Convention: x, y, z in the frame of the given ``crs`` (metres), normally the product frame
(x east, y north, z up) of :class:`monostereo.planet.LocalTangentFrame`; the sigmas are in
the same frame.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numba
import numpy as np

from monostereo.errors import DataError, InputError
from monostereo.io.atomic import atomic_open
from monostereo.io.raster import as_pyproj_crs

__all__ = ["PointCloud", "point_fields", "write_las", "read_las", "write_ply", "read_ply", "LasStream", "PlyStream",
           "write_cloud_chunks", "las_scale_offset", "LAS_SCALE_M"]

#: The LAS coordinate resolution used whenever the extent allows it (m).
LAS_SCALE_M = 0.001

_FIELD_DOC = {
    "sigma_x": "1-sigma x (m)",
    "sigma_y": "1-sigma y (m)",
    "sigma_z": "1-sigma z (m)",
    "miss_distance": "ray miss distance (m)",
    "angle": "intersection angle (rad)",
}
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,31}$")
_LAS_STANDARD = {
    "x", "y", "z", "intensity", "return_number", "number_of_returns", "classification", "scan_angle",
    "user_data", "point_source_id", "gps_time", "red", "green", "blue", "nir", "synthetic", "key_point",
    "withheld", "overlap", "scanner_channel", "scan_direction_flag", "edge_of_flight_line",
    "classification_flags", "scan_angle_rank", "bit_fields",
}  # fmt: skip


@dataclass(frozen=True)
class PointCloud:
    """A point cloud read back from LAS or PLY.

    Attributes
    ----------
    xyz : (N, 3) float64
        Coordinates (m) in the frame of ``crs``.
    fields : dict of str -> (N,) ndarray
        The per-point fields (``sigma_z``, ``miss_distance``, ...).
    crs : pyproj.CRS or None
        The CRS stored in the file.
    """

    xyz: np.ndarray = field(repr=False)
    fields: dict = field(repr=False)
    crs: Any = None

    def __len__(self) -> int:
        return int(self.xyz.shape[0])


def _xyz(xyz) -> np.ndarray:
    a = np.asarray(xyz, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"points have shape {np.shape(xyz)}: expected (N, 3) x, y, z in metres")
    if np.isfinite(a).all():  # the usual case, ~15x faster than the per-row test below
        return a
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        raise InputError(
            f"{int(bad.sum())} of {len(a)} points (first: index {int(np.flatnonzero(bad)[0])}) are NaN or inf: "
            "keep only finite points (e.g. xyz[intersection.ok])"
        )
    return a


def point_fields(
    n: int,
    *,
    sigma=None,
    miss=None,
    angle=None,
    **fields,
) -> dict[str, np.ndarray]:
    """Validate and name the per-point fields of ``n`` points (the columns LAS/PLY get).

    Parameters
    ----------
    n : int
        Number of points.
    sigma : (N, 3) or (N, 3, 3) array, optional
        Per-point 1-sigma ``(sigma_x, sigma_y, sigma_z)`` in metres, or the covariance
        (m^2), whose diagonal gives them (e.g. ``Intersection.covariance``).
    miss : (N,) array, optional
        Ray miss distance (m) -> ``miss_distance``.
    angle : (N,) array, optional
        Intersection angle (rad) -> ``angle``.
    **fields : (N,) arrays
        Further fields, named by identifiers of at most 32 characters.

    Returns
    -------
    dict
        name -> (N,) array, in writing order.
    """
    out: dict[str, np.ndarray] = {}
    if sigma is not None:
        s = np.asarray(sigma, dtype=np.float64)
        if s.shape == (n, 3, 3):
            d = np.diagonal(s, axis1=1, axis2=2)
            with np.errstate(invalid="ignore"):
                s = np.where(d >= 0, np.sqrt(np.abs(d)), np.nan)
        elif s.shape != (n, 3):
            raise InputError(
                f"sigma has shape {s.shape} for {n} points: give (N, 3) 1-sigma x, y, z in metres "
                "or the (N, 3, 3) covariance"
            )
        for i, name in enumerate(("sigma_x", "sigma_y", "sigma_z")):
            out[name] = s[:, i].astype(np.float32)
    for name, value in (("miss_distance", miss), ("angle", angle)):
        if value is not None:
            v = np.asarray(value, dtype=np.float64)
            if v.shape != (n,):
                raise InputError(f"{name} has shape {v.shape} for {n} points: expected ({n},)")
            out[name] = v.astype(np.float32)
    for name, value in fields.items():
        if not _NAME.match(name) or name.lower() in _LAS_STANDARD or name in out:
            raise InputError(
                f"point field name {name!r} is not allowed: use an identifier of at most 32 characters that "
                "is not x, y, z, a LAS standard dimension or a field already given"
            )
        v = np.asarray(value)
        if v.shape != (n,) or v.dtype.kind not in "biuf":
            raise InputError(f"point field {name!r} has shape {v.shape}, dtype {v.dtype}: expected ({n},) numbers")
        out[name] = v.astype(np.uint8) if v.dtype == np.bool_ else v
    return out


def _las_scale_offset(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # column by column: numpy's axis-0 reduction of an (N, 3) array is ~10x slower
    lo = np.array([a[:, i].min() for i in range(3)])
    hi = np.array([a[:, i].max() for i in range(3)])
    return las_scale_offset(lo, hi)


def las_scale_offset(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """LAS ``(scales, offsets)`` (3,) m of a cloud with the box ``lo``..``hi`` (3,) m: offsets at the
    box centre rounded to a metre, scale :data:`LAS_SCALE_M` unless an axis needs a coarser one.

    >>> las_scale_offset([0.0, 0.0, -10.0], [100.0, 50.0, 10.0])
    (array([0.001, 0.001, 0.001]), array([50., 25.,  0.]))
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    offsets = np.round((lo + hi) / 2)
    half = np.maximum(np.abs(hi - offsets), np.abs(lo - offsets))
    limit = 2.0e9  # below 2**31 - 1 with margin
    scales = np.full(3, LAS_SCALE_M)
    for i in range(3):
        if half[i] / LAS_SCALE_M > limit:
            scales[i] = 10.0 ** math.ceil(math.log10(half[i] / limit))
    return scales, offsets


def _las_header(scales, offsets, fields: dict, crs):
    """A LAS 1.4 point-format-6 header: scales and offsets (m), extra-bytes fields (name -> dtype), CRS VLR."""
    import laspy

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales, header.offsets = scales, offsets
    header.add_extra_dims([laspy.ExtraBytesParams(name=name, type=dt, description=_FIELD_DOC.get(name, name)[:31])
                           for name, dt in fields.items()])
    pcrs = as_pyproj_crs(crs)
    if pcrs is not None:
        header.add_crs(pcrs)
    return header


def write_las(path: str | os.PathLike, xyz, *, sigma=None, miss=None, angle=None, crs=None, **fields) -> Path:
    """Write points and their precision as a LAS 1.4 file (point format 6), atomically.

    Parameters
    ----------
    path : str or PathLike
        The ``.las`` file (uncompressed; LAZ is not written).
    xyz : (N, 3) array
        Finite coordinates (m) in the frame of ``crs``.
    sigma, miss, angle, **fields
        Per-point fields, see :func:`point_fields`; written as extra bytes.
    crs : pyproj.CRS, rasterio CRS, WKT or code, optional
        Written as an OGC WKT VLR.

    Returns
    -------
    Path

    Convention: x, y, z and the sigmas in the frame of ``crs`` (product frame: x east,
    y north, z up). Coordinates are quantised to the LAS scale (0.001 m, see the module).
    """
    import laspy

    a = _xyz(xyz)
    cols = point_fields(len(a), sigma=sigma, miss=miss, angle=angle, **fields)
    scales, offsets = _las_scale_offset(a) if len(a) else (np.full(3, LAS_SCALE_M), np.zeros(3))
    header = _las_header(scales, offsets, {name: v.dtype for name, v in cols.items()}, crs)
    # the record allocated at its final size: assigning to an empty LasData grows it by
    # np.append (a copy of every dimension, ~0.3 s for 2.7 M points)
    las = laspy.LasData(header, points=laspy.ScaleAwarePointRecord.zeros(len(a), header=header))
    rec = las.points.array  # the packed record: X, Y, Z scaled integers, then the extra bytes
    # X = round((x - offset) / scale) as laspy's setter does, in one compiled pass over the
    # points (laspy: three float64 temporaries per axis and a range check, ~0.15 s for 2.7 M)
    if len(a) and not _scaled_ints(a, np.asarray(header.offsets, float), np.asarray(header.scales, float),
                                   rec["X"], rec["Y"], rec["Z"]):
        raise InputError(f"points span {np.ptp(a, axis=0)} m: too wide for LAS 32-bit coordinates")
    for name, v in cols.items():
        rec[name] = v
    with atomic_open(path, "wb") as f:
        las.write(f)
    return Path(path)


@numba.njit(cache=True)
def _scaled_ints(a, offsets, scales, X, Y, Z):  # pragma: no cover - compiled
    """``X = rint((x - offset) / scale)`` (round half to even, as numpy's round) into the int32
    columns; False if a value does not fit an int32."""
    lo, hi = -2147483648.0, 2147483647.0
    for i in range(a.shape[0]):
        for j, out in enumerate((X, Y, Z)):
            v = np.rint((a[i, j] - offsets[j]) / scales[j])
            if not (lo <= v <= hi):
                return False
            out[i] = np.int32(v)
    return True


def read_las(path: str | os.PathLike) -> PointCloud:
    """Read a LAS/LAZ file: coordinates (float64, m), the extra-bytes fields and the CRS."""
    import laspy
    from laspy.errors import LaspyException

    p = Path(path)
    if not p.exists():
        raise DataError(f"point cloud {str(p)!r} does not exist: check the path")
    try:
        las = laspy.read(p)
    except (LaspyException, OSError, ValueError) as exc:
        raise DataError(f"laspy cannot read {str(p)!r}: {exc}. Give a LAS 1.0-1.4 file") from exc
    xyz = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)]).astype(np.float64)
    fields = {name: np.asarray(las[name]) for name in las.point_format.extra_dimension_names}
    return PointCloud(xyz=xyz, fields=fields, crs=las.header.parse_crs())


def write_ply(
    path: str | os.PathLike, xyz, *, sigma=None, miss=None, angle=None, crs=None, binary: bool = True, **fields
) -> Path:
    """Write points and their precision as a PLY file (float64 x, y, z), atomically.

    Parameters
    ----------
    path : str or PathLike
        The ``.ply`` file.
    xyz : (N, 3) array
        Finite coordinates (m).
    sigma, miss, angle, **fields
        Per-point fields, see :func:`point_fields`; vertex properties after x, y, z.
    crs : optional
        Stored as ``comment crs_wkt <one-line WKT2>``.
    binary : bool
        Binary little-endian (default) or ASCII.

    Returns
    -------
    Path

    Convention: as :func:`write_las` (frame of ``crs``, metres).
    """
    from plyfile import PlyData, PlyElement

    a = _xyz(xyz)
    cols = point_fields(len(a), sigma=sigma, miss=miss, angle=angle, **fields)
    dtype = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")] + [(k, v.dtype.newbyteorder("<").str) for k, v in cols.items()]
    vertex = np.empty(len(a), dtype=dtype)
    vertex["x"], vertex["y"], vertex["z"] = a[:, 0], a[:, 1], a[:, 2]
    for k, v in cols.items():
        vertex[k] = v
    comments = ["monostereo point cloud; x y z in metres"]
    comments += [f"{k}: {_FIELD_DOC[k]}" for k in cols if k in _FIELD_DOC]
    pcrs = as_pyproj_crs(crs)
    if pcrs is not None:
        comments.append("crs_wkt " + pcrs.to_wkt(pretty=False))
    ply = PlyData([PlyElement.describe(vertex, "vertex")], text=not binary, byte_order="<", comments=comments)
    with atomic_open(path, "wb") as f:
        ply.write(f)
    return Path(path)


def read_ply(path: str | os.PathLike) -> PointCloud:
    """Read a PLY vertex element: x, y, z (float64), the other vertex properties, the CRS comment."""
    from plyfile import PlyData, PlyParseError

    p = Path(path)
    if not p.exists():
        raise DataError(f"point cloud {str(p)!r} does not exist: check the path")
    try:
        ply = PlyData.read(str(p))
        v = ply["vertex"].data
    except (PlyParseError, KeyError, ValueError, OSError) as exc:
        raise DataError(
            f"plyfile cannot read the vertices of {str(p)!r}: {exc}. Give a PLY with a 'vertex' element"
        ) from exc
    names = v.dtype.names
    if not {"x", "y", "z"} <= set(names):
        raise DataError(f"PLY {str(p)!r} vertices have properties {names}: x, y, z are required")
    xyz = np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float64)
    fields = {k: np.asarray(v[k]) for k in names if k not in ("x", "y", "z")}
    crs = None
    for c in ply.comments:
        if c.startswith("crs_wkt "):
            crs = as_pyproj_crs(c[len("crs_wkt ") :])
    return PointCloud(xyz=xyz, fields=fields, crs=crs)


class LasStream:
    """Write a LAS 1.4 (or LAZ) cloud chunk by chunk, in bounded memory, atomically.

    The points of a tiled reconstruction arrive tile by tile; each :meth:`write` appends one
    chunk and frees it, so the memory held is one chunk's, whatever the cloud's size. The
    file appears at ``path`` only when the stream is closed without error (a temporary file
    until then, removed on an exception).

    Parameters
    ----------
    path : str or PathLike
        ``.las``, or ``.laz`` (compressed by laspy's ``lazrs`` backend).
    fields : dict
        The per-point fields every chunk will carry: name -> numpy dtype (the names that
        :func:`point_fields` gives, e.g. ``{"sigma_z": np.float32}``).
    offsets : (3,) array_like
        LAS offsets (m), e.g. the centre of the product frame's box; with ``scale`` they fix
        the representable extent (about +-2000 km at 1 mm), which chunks must not leave.
    scale : float or (3,) array_like
        Coordinate resolution (m), :data:`LAS_SCALE_M` by default (per axis: :func:`las_scale_offset`).
    crs : optional
        As :func:`write_las`.

    Convention: as :func:`write_las` (x, y, z and sigmas in the frame of ``crs``).
    """

    def __init__(self, path: str | os.PathLike, *, fields: dict, offsets, scale: float = LAS_SCALE_M, crs=None):
        self.path = Path(path)
        suffix = self.path.suffix.lower()
        if suffix not in (".las", ".laz"):
            raise InputError(f"cloud file {str(self.path)!r}: give a .las or .laz name")
        off = np.asarray(offsets, dtype=float)
        if off.shape != (3,) or not np.all(np.isfinite(off)):
            raise InputError(f"offsets = {offsets!r}: give 3 finite numbers (m)")
        sc = np.broadcast_to(np.asarray(scale, dtype=float), (3,)).copy()
        if not (np.all(np.isfinite(sc)) and np.all(sc > 0)):
            raise InputError(f"scale = {scale!r} m: give a positive resolution, e.g. 0.001")
        self.fields = {name: np.dtype(dt) for name, dt in fields.items()}
        self.header = _las_header(sc, np.round(off), self.fields, crs)
        self.count = 0
        self._compress = suffix == ".laz"
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self._writer = None

    def __enter__(self) -> "LasStream":
        import laspy

        self.path.parent.mkdir(parents=True, exist_ok=True)
        backend = laspy.LazBackend.Lazrs if self._compress else None
        self._writer = laspy.open(self._tmp, mode="w", header=self.header, do_compress=self._compress,
                                  laz_backend=backend)
        return self

    def write(self, xyz, **fields) -> None:
        """Append one chunk: ``xyz`` (n, 3) m and the declared fields, (n,) each."""
        import laspy

        if self._writer is None:
            raise InputError("LasStream is not open: use it as `with LasStream(...) as cloud:`")
        a = _xyz(xyz)
        if set(fields) != set(self.fields):
            raise InputError(f"chunk fields {sorted(fields)} differ from the stream's {sorted(self.fields)}")
        rec = laspy.ScaleAwarePointRecord.zeros(len(a), header=self.header)
        arr = rec.array
        if len(a) and not _scaled_ints(a, np.asarray(self.header.offsets, float), np.asarray(self.header.scales, float),
                                       arr["X"], arr["Y"], arr["Z"]):
            raise InputError(f"a chunk reaches {np.abs(a - self.header.offsets).max():.0f} m from the offsets "
                             f"{self.header.offsets.tolist()}: choose offsets nearer the cloud, or a coarser scale")
        for name, v in fields.items():
            v = np.asarray(v)
            if v.shape != (len(a),):
                raise InputError(f"chunk field {name!r} has shape {v.shape} for {len(a)} points")
            arr[name] = v.astype(self.fields[name])
        self._writer.write_points(rec)
        self.count += len(a)

    def __exit__(self, exc_type, exc, tb):
        writer, self._writer = self._writer, None
        try:
            if writer is not None:
                writer.close()
        finally:
            if exc_type is None:
                os.replace(self._tmp, self.path)
            else:
                self._tmp.unlink(missing_ok=True)
        return False


_PLY_TYPES = {"f8": "double", "f4": "float", "i4": "int", "u4": "uint", "i2": "short", "u2": "ushort", "i1": "char",
              "u1": "uchar"}


class PlyStream:
    """Write a binary little-endian PLY cloud chunk by chunk, in bounded memory, atomically.

    The same file as :func:`write_ply` (float64 x, y, z, then the fields; the same header
    comments) for a cloud whose number of points is known before its chunks come: the header
    is written first, each :meth:`write` appends its vertices. The file appears at ``path``
    when the stream closes without error, and only if exactly ``count`` points were written.

    Convention: as :func:`write_ply`.
    """

    def __init__(self, path: str | os.PathLike, *, count: int, fields: dict, crs=None):
        self.path = Path(path)
        self.count = int(count)
        self.fields = {name: np.dtype(dt).newbyteorder("<") for name, dt in fields.items()}
        bad = [k for k, v in self.fields.items() if v.str[1:] not in _PLY_TYPES]
        if bad:
            raise InputError(f"PLY fields {bad} have no PLY type: give float32/64 or (u)int8-32 arrays")
        self.dtype = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8")] + [(k, v.str) for k, v in self.fields.items()])
        comments = ["monostereo point cloud; x y z in metres"]
        comments += [f"{k}: {_FIELD_DOC[k]}" for k in self.fields if k in _FIELD_DOC]
        pcrs = as_pyproj_crs(crs)
        if pcrs is not None:
            comments.append("crs_wkt " + pcrs.to_wkt(pretty=False))
        lines = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments),
                 f"element vertex {self.count}"]
        lines += [f"property {_PLY_TYPES[t.str[1:]]} {k}" for k, t in
                  [("x", np.dtype("<f8")), ("y", np.dtype("<f8")), ("z", np.dtype("<f8")), *self.fields.items()]]
        self._header = ("\n".join(lines + ["end_header"]) + "\n").encode("ascii")
        self.written = 0
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self._fh = None

    def __enter__(self) -> "PlyStream":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self._tmp, "wb")
        self._fh.write(self._header)
        return self

    def write(self, xyz, **fields) -> None:
        """Append one chunk: ``xyz`` (n, 3) m and the declared fields, (n,) each."""
        if self._fh is None:
            raise InputError("PlyStream is not open: use it as `with PlyStream(...) as cloud:`")
        a = _xyz(xyz)
        if set(fields) != set(self.fields):
            raise InputError(f"chunk fields {sorted(fields)} differ from the stream's {sorted(self.fields)}")
        if self.written + len(a) > self.count:
            raise InputError(f"{self.written + len(a)} points for a PLY declared with {self.count}")
        v = np.empty(len(a), dtype=self.dtype)
        v["x"], v["y"], v["z"] = a[:, 0], a[:, 1], a[:, 2]
        for k, col in fields.items():
            v[k] = col
        self._fh.write(memoryview(v).cast("B") if len(v) else b"")
        self.written += len(a)

    def __exit__(self, exc_type, exc, tb):
        fh, self._fh = self._fh, None
        ok = exc_type is None
        try:
            if fh is not None:
                fh.close()
            if ok and self.written != self.count:
                raise InputError(f"PLY {str(self.path)!r}: {self.written} points written, {self.count} declared")
        except BaseException:
            self._tmp.unlink(missing_ok=True)
            raise
        if ok:
            os.replace(self._tmp, self.path)
        else:
            self._tmp.unlink(missing_ok=True)
        return False


def write_cloud_chunks(path: str | os.PathLike, chunks, *, lo, hi, count: int, crs=None) -> Path:
    """Write a LAS (``.las``/``.laz``: :class:`LasStream`) or PLY (``.ply``: :class:`PlyStream`)
    cloud from an iterable of chunks ``(xyz (n, 3) m, {"sigma": ..., "miss": ..., "angle": ...})``
    (the keywords of :func:`point_fields`), holding one chunk at a time.

    ``lo``, ``hi`` (3,) m: the box of all the points (the LAS scales and offsets,
    :func:`las_scale_offset`, as :func:`write_las` chooses them); ``count``: their number.
    The fields of the first chunk fix the file's. Returns the path.

    Convention: as :func:`write_las` / :func:`write_ply`.
    """
    p = Path(path)
    it = iter(chunks)
    first = next(it, None)
    if first is None:
        raise InputError(f"cloud {str(p)!r}: no chunk of points to write")

    def named(chunk):
        xyz, kw = chunk
        return _xyz(xyz), point_fields(len(xyz), **kw)

    a, cols = named(first)
    dtypes = {k: v.dtype for k, v in cols.items()}
    if p.suffix.lower() == ".ply":
        stream = PlyStream(p, count=count, fields=dtypes, crs=crs)
    else:
        scales, offsets = las_scale_offset(lo, hi) if count else (np.full(3, LAS_SCALE_M), np.zeros(3))
        stream = LasStream(p, fields=dtypes, offsets=offsets, scale=scales, crs=crs)
    with stream:
        stream.write(a, **cols)
        del a, cols
        for chunk in it:
            a, cols = named(chunk)
            stream.write(a, **cols)
    return p
