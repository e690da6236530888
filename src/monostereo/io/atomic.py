"""Atomic file writes: write a temporary file beside the target, then ``os.replace`` it.

A reader never sees a half-written file, and a failed write (an exception anywhere in the
``with`` block) leaves the target as it was (absent, or the previous version) and removes
the temporary file. The temporary file lives in the target's directory (``os.replace`` is
atomic only within one file system) and is named ``.<name>.<pid>.<random>.tmp``, hidden
and unique, so concurrent writers never collide.

>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> with atomic_open(d / "a.txt", "w") as f:
...     _ = f.write("hello")
>>> (d / "a.txt").read_text()
'hello'
>>> try:
...     with atomic_open(d / "a.txt", "w") as f:
...         _ = f.write("half")
...         raise RuntimeError("disk on fire")
... except RuntimeError:
...     pass
>>> (d / "a.txt").read_text(), sorted(p.name for p in d.iterdir())
('hello', ['a.txt'])
>>> import shutil; shutil.rmtree(d)
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from monostereo.errors import InputError

__all__ = ["temporary_path_for", "atomic_path", "atomic_open", "atomic_write_bytes", "atomic_write_text"]


def temporary_path_for(path: str | os.PathLike) -> Path:
    """A fresh, unused temporary path in the directory of ``path`` (the file is not created).

    The name ends in ``.tmp`` and starts with a dot, so that globbing ``*.tif`` never picks
    it up.
    """
    target = Path(path)
    if target.name in ("", ".", ".."):
        raise InputError(f"output path {str(path)!r} names no file: give a file name such as 'dem.tif'")
    return target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def _remove_quietly(p: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        p.unlink()


def _fsync(p: Path) -> None:
    fd = os.open(p, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, make_parents: bool = True) -> Iterator[Path]:
    """Context manager yielding a temporary path to write; on success it replaces ``path``.

    Use it with libraries that want a file name (GDAL, laspy, matplotlib)::

        with atomic_path("dem.tif") as tmp:
            with rasterio.open(tmp, "w", driver="GTiff", ...) as ds:
                ...

    Parameters
    ----------
    path : str or PathLike
        The final file.
    make_parents : bool
        Create missing parent directories (default True).

    Notes
    -----
    If the block raises, or if it returns without creating the temporary file, the
    temporary file is removed, ``path`` is untouched and the exception propagates (a
    missing temporary file raises ``FileNotFoundError`` naming it). The written file is
    flushed to disk (``fsync``) before the rename.
    """
    target = Path(path)
    if make_parents:
        target.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path_for(target)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"the writer did not create the temporary file {tmp} for {target}")
        _fsync(tmp)
        os.replace(tmp, target)
    except BaseException:
        _remove_quietly(tmp)
        raise


@contextlib.contextmanager
def atomic_open(
    path: str | os.PathLike, mode: str = "wb", *, encoding: str | None = None, make_parents: bool = True
) -> Iterator[IO]:
    """Context manager yielding an open file whose content replaces ``path`` on success.

    Parameters
    ----------
    path : str or PathLike
        The final file.
    mode : {"wb", "w"}
        Binary or text mode. Text mode defaults to UTF-8.
    encoding : str, optional
        Text encoding (text mode only).
    make_parents : bool
        Create missing parent directories (default True).
    """
    if mode not in ("w", "wb"):
        raise InputError(f"atomic_open mode = {mode!r}: use 'w' (text) or 'wb' (binary)")
    if mode == "w" and encoding is None:
        encoding = "utf-8"
    with atomic_path(path, make_parents=make_parents) as tmp:
        # "x": exclusive creation, so a (vanishingly unlikely) name clash fails loudly.
        with open(tmp, mode.replace("w", "x"), encoding=encoding) as f:
            yield f
            f.flush()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_open(path, "wb") as f:
        f.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (UTF-8 by default); returns the path."""
    with atomic_open(path, "w", encoding=encoding) as f:
        f.write(text)
    return Path(path)
