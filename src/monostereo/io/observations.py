"""Image observations (tie points / tracks) as CSV: one row per point per frame.

Two layouts, chosen by the header:

* ``point_id,frame,x_mm,y_mm``: measured photo coordinates in millimetres (x right, y up,
  origin at the image centre, principal point included, lens distortion present);
* ``point_id,frame,col,row``: pixel positions (col right, row down, origin at the centre
  of the top-left pixel), converted by :meth:`Camera.photo_from_pixel`.

Extra columns are ignored. A point that is not seen in a frame simply has no row there;
:func:`read_observations` returns NaN for it.

Convention: photo coordinates as in :mod:`monostereo.geometry.camera` (x right, y up).
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from monostereo.errors import ConfigError, InputError
from monostereo.geometry.camera import Camera
from monostereo.io.atomic import atomic_open

__all__ = ["read_observations", "write_observations", "PHOTO_COLUMNS", "PIXEL_COLUMNS"]

PHOTO_COLUMNS = ("point_id", "frame", "x_mm", "y_mm")
PIXEL_COLUMNS = ("point_id", "frame", "col", "row")


def read_observations(
    path: str | os.PathLike, camera: Camera, *, frames: Sequence[str] | None = None
) -> tuple[np.ndarray, list[str], list[str]]:
    """Read an observations CSV.

    Parameters
    ----------
    path : str or PathLike
        The CSV file (header ``point_id,frame,x_mm,y_mm`` or ``point_id,frame,col,row``).
    camera : Camera
        Converts pixels to photo coordinates (needs pixel_pitch and image_size then).
    frames : sequence of str, optional
        The frame names in the order wanted on axis 0 (e.g. the job's frames); a frame
        in the file that is not among them is an error. Default: order of first appearance.

    Returns
    -------
    xy : (n_frames, N, 2) ndarray
        Measured photo coordinates (m); NaN where the point is not observed.
    point_ids : list of str
        Point identifiers in order of first appearance (axis 1 of xy).
    frame_names : list of str
        Frame names (axis 0 of xy).

    Raises
    ------
    ConfigError
        Missing file or columns, unknown frame names, duplicate (point, frame) rows,
        values that are not finite numbers (named with their line).
    """
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8-sig")  # a BOM (spreadsheet export) is not part of the header
    except FileNotFoundError:
        raise ConfigError(f"observations file {str(p)!r} not found: check the path") from None
    except IsADirectoryError:
        raise ConfigError(f"observations file {str(p)!r} is a folder: give the CSV file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"observations file {str(p)!r} is not UTF-8 text (byte {exc.start}): save it as UTF-8") from None
    with io.StringIO(text, newline="") as f:
        reader = csv.reader(f)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise ConfigError(f"{p}: empty file, expected a header {','.join(PHOTO_COLUMNS)}") from None
        if all(c in header for c in PHOTO_COLUMNS):
            cols, pixels = PHOTO_COLUMNS, False
        elif all(c in header for c in PIXEL_COLUMNS):
            cols, pixels = PIXEL_COLUMNS, True
        else:
            have = set(header)
            missing_photo = [c for c in PHOTO_COLUMNS if c not in have]
            missing_pixel = [c for c in PIXEL_COLUMNS if c not in have]
            raise ConfigError(
                f"{p}: missing column(s) {', '.join(missing_photo)} (photo layout "
                f"{','.join(PHOTO_COLUMNS)}) or {', '.join(missing_pixel)} (pixel layout "
                f"{','.join(PIXEL_COLUMNS)}); header is {','.join(header)}"
            )
        idx = [header.index(c) for c in cols]
        ids: list[str] = []
        fr: list[str] = []
        a: list[float] = []
        b: list[float] = []
        for line, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) < len(header):
                raise ConfigError(f"{p}: line {line} has {len(row)} fields, the header has {len(header)}")
            pid, frame, va, vb = (row[i].strip() for i in idx)
            try:
                fa, fb = float(va), float(vb)
            except ValueError:
                raise ConfigError(f"{p}: line {line}: {cols[2]}={va!r}, {cols[3]}={vb!r} are not numbers") from None
            if not (np.isfinite(fa) and np.isfinite(fb)):
                raise ConfigError(f"{p}: line {line}: {cols[2]}={va}, {cols[3]}={vb} must be finite (leave the row out instead)")
            if not pid or not frame:
                raise ConfigError(f"{p}: line {line}: empty point_id or frame")
            ids.append(pid)
            fr.append(frame)
            a.append(fa)
            b.append(fb)
    if not ids:
        raise ConfigError(f"{p}: no observations (only a header)")
    point_ids = list(dict.fromkeys(ids))
    seen_frames = list(dict.fromkeys(fr))
    if frames is None:
        frame_names = seen_frames
    else:
        frame_names = list(frames)
        unknown = [name for name in seen_frames if name not in set(frame_names)]
        if unknown:
            raise ConfigError(
                f"{p}: unknown frame name(s) {', '.join(repr(u) for u in unknown)}: the job has "
                f"{', '.join(repr(n) for n in frame_names)}"
            )
    pidx = {k: i for i, k in enumerate(point_ids)}
    fidx = {k: i for i, k in enumerate(frame_names)}
    pi = np.fromiter((pidx[k] for k in ids), dtype=np.int64, count=len(ids))
    fi = np.fromiter((fidx[k] for k in fr), dtype=np.int64, count=len(fr))
    values = np.column_stack([np.asarray(a), np.asarray(b)])
    if pixels:
        try:
            values = camera.photo_from_pixel(values)
        except InputError as exc:
            raise ConfigError(
                f"{p}: observations are in pixels (col,row) but the camera cannot convert them ({exc}); "
                "give camera.pixel_pitch_um and camera.image_size_px in the job"
            ) from None
    else:
        values = values * 1e-3
    xy = np.full((len(frame_names), len(point_ids), 2), np.nan)
    flat = fi * len(point_ids) + pi
    if np.unique(flat).size != flat.size:
        _, first, counts = np.unique(flat, return_index=True, return_counts=True)
        k = first[np.argmax(counts > 1)]
        raise ConfigError(f"{p}: point {ids[k]!r} appears more than once in frame {fr[k]!r}: keep one row per point and frame")
    xy[fi, pi] = values
    return xy, point_ids, frame_names


def write_observations(
    path: str | os.PathLike,
    xy,
    point_ids: Sequence,
    frame_names: Sequence[str],
    *,
    camera: Camera | None = None,
    units: str = "mm",
) -> Path:
    """Write observations (atomically) in the layout :func:`read_observations` reads.

    Parameters
    ----------
    path : str or PathLike
    xy : (n_frames, N, 2) array_like
        Photo coordinates (m), NaN = not observed (no row is written).
    point_ids : sequence, length N
    frame_names : sequence of str, length n_frames
    camera : Camera, optional
        Needed for ``units="px"`` (pixel layout).
    units : {"mm", "px"}
        ``mm``: columns x_mm, y_mm; ``px``: columns col, row.

    Returns
    -------
    Path
        The written file.
    """
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 3 or xy.shape[2] != 2:
        raise InputError(f"xy has shape {xy.shape}: expected (n_frames, N, 2) photo coordinates (m)")
    if len(frame_names) != xy.shape[0] or len(point_ids) != xy.shape[1]:
        raise InputError(
            f"{len(frame_names)} frame names and {len(point_ids)} point ids do not match xy of shape {xy.shape}"
        )
    if units == "mm":
        header, values = PHOTO_COLUMNS, xy * 1e3
    elif units == "px":
        if camera is None:
            raise InputError("units='px' needs the camera (pixel_pitch and image_size) to convert")
        header, values = PIXEL_COLUMNS, camera.pixel_from_photo(xy)
    else:
        raise InputError(f"units = {units!r}: use 'mm' or 'px'")
    seen = np.all(np.isfinite(xy), axis=2)
    with atomic_open(path, "w") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        for j, pid in enumerate(point_ids):
            for i, name in enumerate(frame_names):
                if seen[i, j]:
                    w.writerow([pid, name, repr(float(values[i, j, 0])), repr(float(values[i, j, 1]))])
    return Path(path)
