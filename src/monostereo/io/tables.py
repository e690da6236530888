"""The trajectory tables (CSV): the ephemeris and the attitude table, one reader and one writer each.

Both formats: one header line, comma-separated, ``#`` comment lines and blank lines allowed,
a UTF-8 byte-order mark ignored; every value a finite number; at least 2 rows::

    t_s,x_m,y_m,z_m[,vx_m_s,vy_m_s,vz_m_s]      ephemeris -> monostereo.orbit.Ephemeris
    t_s,qw,qx,qy,qz                             attitude  -> monostereo.orbit.AttitudeTable

The readers return the orbit objects built from arrays (``orbit`` reads no files); an
unreadable file is an :class:`~monostereo.errors.InputError` naming the file, the line and
the fix. The writers are atomic and keep full precision (``repr`` of every float), so
write -> read gives the same arrays.

>>> import tempfile, os
>>> from monostereo.orbit import AttitudeTable
>>> path = os.path.join(tempfile.mkdtemp(), "att.csv")
>>> write_attitude_table(AttitudeTable([0.0, 1.0], [[1, 0, 0, 0], [0, 0, 1, 0]]), path)
>>> read_attitude_table(path, time_offset_s=10.0).t_s.tolist()
[10.0, 11.0]

Convention: SI (s, m, m/s); the table's frame is the file's (ephemeris: the trajectory's
frame; attitude: R_object_from_camera of the object frame ``frame``, scalar-first Hamilton
quaternions of an active rotation).
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

import numpy as np

from monostereo.errors import InputError
from monostereo.orbit.attitude import AttitudeTable
from monostereo.orbit.ephemeris import POSITION_COLUMNS, VELOCITY_COLUMNS, Ephemeris

__all__ = [
    "ATTITUDE_COLUMNS",
    "read_ephemeris",
    "write_ephemeris",
    "read_attitude_table",
    "write_attitude_table",
    "write_attitude_nodes",
]

#: The columns of an attitude table.
ATTITUDE_COLUMNS = ("t_s", "qw", "qx", "qy", "qz")


def _read_numbers(path: Path, what: str, headers: tuple[tuple[str, ...], ...]) -> tuple[tuple[str, ...], np.ndarray]:
    """The header (one of ``headers``) and the rows (n >= 2) of a numeric CSV; InputError naming the line."""
    if not path.is_file():
        raise InputError(f"{what} {str(path)!r} does not exist: check the path")
    try:
        text = path.read_bytes().decode("utf-8-sig")  # a BOM is not part of the header
    except UnicodeDecodeError as exc:
        raise InputError(f"{what} {str(path)!r} is not UTF-8 text (byte {exc.start}): save it as UTF-8") from None
    header, rows = None, []
    expected = " or ".join(repr(",".join(h)) for h in headers)
    with io.StringIO(text, newline="") as fh:
        for lineno, row in enumerate(csv.reader(fh), start=1):
            if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
                continue
            cells = [c.strip() for c in row]
            if header is None:
                header = tuple(cells)
                if header not in headers:
                    raise InputError(f"{path}:{lineno}: header {','.join(header)!r} is not {expected}")
                continue
            if len(cells) != len(header):
                raise InputError(f"{path}:{lineno}: {len(cells)} values, expected {len(header)} ({','.join(header)})")
            try:
                rows.append([float(c) for c in cells])
            except ValueError:
                raise InputError(f"{path}:{lineno}: {row!r} contains a non-number") from None
    if header is None or len(rows) < 2:
        raise InputError(f"{path}: needs the header {expected} and at least 2 rows")
    return header, np.asarray(rows, dtype=float)


def _write_numbers(path, columns, data) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        fh.write(",".join(columns) + "\n")
        for row in data:
            fh.write(",".join(repr(float(x)) for x in row) + "\n")
    os.replace(tmp, path)


def read_ephemeris(path, *, method: str | None = None) -> Ephemeris:
    """An :class:`~monostereo.orbit.Ephemeris` from a CSV ``t_s,x_m,y_m,z_m[,vx_m_s,vy_m_s,vz_m_s]``.

    ``method``: ``"hermite"`` (default with velocities) or ``"lagrange"``.

    Raises
    ------
    InputError
        Missing file, bad header, a non-number, fewer than 2 rows, unsorted times (naming
        the file and the line).
    """
    p = Path(path)
    _, a = _read_numbers(p, "ephemeris file", (POSITION_COLUMNS, POSITION_COLUMNS + VELOCITY_COLUMNS))
    v = a[:, 4:7] if a.shape[1] == 7 else None
    try:
        return Ephemeris(a[:, 0], a[:, 1:4], v, method)
    except InputError as exc:
        raise InputError(f"{p}: {exc}") from None


def write_ephemeris(eph: Ephemeris, path) -> None:
    """Write ``eph`` in the format :func:`read_ephemeris` reads (atomically; full precision)."""
    cols = POSITION_COLUMNS + (VELOCITY_COLUMNS if eph.v_m_s is not None else ())
    data = np.column_stack([eph.t_s, eph.r_m] + ([eph.v_m_s] if eph.v_m_s is not None else []))
    _write_numbers(path, cols, data)


def read_attitude_table(path, *, frame: str = "fixed", time_offset_s: float = 0.0) -> AttitudeTable:
    """An :class:`~monostereo.orbit.AttitudeTable` from a CSV ``t_s,qw,qx,qy,qz``.

    ``frame``: ``"fixed"`` (body-fixed) or ``"inertial"``; ``time_offset_s`` is added to the
    file's times (e.g. the epoch, s after J2000 TDB, when the file's times are seconds after
    it and the table is inertial).

    Raises
    ------
    InputError
        Missing file, bad header, a non-number, fewer than 2 rows, unsorted times or a zero
        quaternion (naming the file and the line).
    """
    p = Path(path)
    _, a = _read_numbers(p, "attitude table", (ATTITUDE_COLUMNS,))
    try:
        return AttitudeTable(a[:, 0] + float(time_offset_s), a[:, 1:], frame)
    except InputError as exc:
        raise InputError(f"{p}: {exc}") from None


def write_attitude_table(table: AttitudeTable, path, *, time_offset_s: float = 0.0) -> None:
    """Write ``table`` as ``t_s,qw,qx,qy,qz`` (times minus ``time_offset_s``; atomically, full precision)."""
    write_attitude_nodes(path, table.t_s - float(time_offset_s), table.quaternions_wxyz)


def write_attitude_nodes(path, t_s, quaternions_wxyz) -> None:
    """Write times (s) and quaternions (w, x, y, z) as given as an attitude table ``t_s,qw,qx,qy,qz``
    (atomically, full precision; what :func:`read_attitude_table` reads)."""
    _write_numbers(path, ATTITUDE_COLUMNS, np.column_stack([np.asarray(t_s, float), np.asarray(quaternions_wxyz, float)]))
