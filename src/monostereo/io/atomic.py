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
import hashlib
import json
import os
import re
import secrets
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from monostereo.errors import InputError

__all__ = ["temporary_path_for", "atomic_path", "atomic_open", "atomic_write_bytes", "atomic_write_text", "OutputFolder",
           "check_output_file", "read_products", "sha256_of", "seal_text", "is_sealed"]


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


# --------------------------------------------------------------------------------------------
# Output folders: a lock, a run folder, products.json, an atomic switch.
# --------------------------------------------------------------------------------------------

#: File names inside an output folder that belong to the machinery, not to the products.
LOCK_NAME = ".monostereo.lock"
SWITCH_NAME = ".monostereo-switch.json"
PRODUCTS_NAME = "products.json"
RUN_PREFIX = ".monostereo-run-"
OLD_PREFIX = ".monostereo-old-"
_TMP_RE = re.compile(r"^\..+\.\d+(\.[0-9a-f]{8})?\.tmp$")  # temporary_path_for, stage folders


def sha256_of(path: str | os.PathLike, *, chunk: int = 1 << 20) -> str:
    """The SHA-256 of a file's bytes, hex."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def read_products(out: str | os.PathLike) -> dict | None:
    """``OUT/products.json`` as a dict, or None when absent or unreadable (not ours)."""
    p = Path(out) / PRODUCTS_NAME
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not (isinstance(data, dict) and isinstance(data.get("files"), dict) and isinstance(data.get("command"), str)):
        return None
    return data


def _holder_text(path: Path) -> str:
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
        return (f"monostereo {info.get('command', '?')} (pid {info.get('pid', '?')} on {info.get('host', '?')}, "
                f"started {info.get('started_utc', '?')})")
    except (OSError, ValueError, AttributeError):
        return "another monostereo command"


def _move_aside(src: Path, trash: Path) -> None:
    trash.mkdir(exist_ok=True)
    os.replace(src, trash / src.name)


def _switch(out: Path, journal: dict) -> None:
    """Apply (or finish) the switch a journal describes; idempotent, so a killed switch is
    finished by the next command on the folder."""
    run = out / journal["run"]
    trash = out / (OLD_PREFIX + journal["run"][len(RUN_PREFIX):])
    for name in journal["entries"]:
        src, dst = run / name, out / name
        if not os.path.lexists(src):
            continue  # moved in before the interruption
        if dst.is_dir() and not dst.is_symlink():
            _move_aside(dst, trash)  # os.replace cannot replace a non-empty folder
        os.replace(src, dst)
    for name in journal["remove"]:
        if os.path.lexists(out / name):
            _move_aside(out / name, trash)
    if os.path.lexists(run / PRODUCTS_NAME):
        os.replace(run / PRODUCTS_NAME, out / PRODUCTS_NAME)
    _fsync_dir(out)
    with contextlib.suppress(FileNotFoundError):
        (out / SWITCH_NAME).unlink()
    shutil.rmtree(trash, ignore_errors=True)
    shutil.rmtree(run, ignore_errors=True)


def _fsync_dir(d: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(d, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class OutputFolder:
    """The output folder of one command run: locked, checked, written through a run folder.

    Usage::

        with OutputFolder(out, command="simulate") as folder:
            write everything into folder.run_dir
            folder.commit()          # the products appear in OUT together, with products.json

    Rules (docs/robustness.md):

    * ``OUT`` naming a file, or a folder that cannot be created or written, is an
      :class:`~monostereo.errors.InputError`.
    * ``OUT/.monostereo.lock`` is locked (``flock``, released by the kernel when the process
      dies, even by ``kill -9``) for the whole run; a second command on the same folder is
      refused with a message naming the holder.
    * ``OUT/products.json`` lists the files the last run wrote (sha256, bytes) with the
      command and the run id. Any other entry is *foreign*: a folder holding foreign entries
      is refused, unless ``overwrite`` (then they are left alone; a foreign file with the
      name of a new product is replaced), or ``allow_foreign`` (the command's inputs live
      there, e.g. a spin job). A product whose bytes changed since it was written counts as
      foreign.
    * Everything is written into ``OUT/.monostereo-run-ID/``; :meth:`commit` writes the
      journal ``OUT/.monostereo-switch.json``, then moves the new entries in, the previous
      run's other products aside, ``products.json`` last, and deletes the old ones. A run
      killed before the journal leaves the previous products as they were; one killed
      during the switch is finished by the next command on the folder. Stale run folders
      and temporary files of killed runs are removed on entry (under the lock).

    Parameters
    ----------
    path : path
        The output folder (created).
    command : str
        The command name written to products.json and named in messages.
    overwrite : bool
        Accept a folder holding foreign entries (``--overwrite``).
    internal : tuple of str
        Entries of OUT kept across runs by the command itself (e.g. ``stages``), neither
        products nor foreign.
    allow_foreign : bool
        Do not refuse foreign entries other than those named in ``products``.
    products : tuple of str
        The entries the command may write (with ``allow_foreign``: a foreign entry of one of
        these names is refused unless ``overwrite``).
    keep : tuple of str
        Entries of the previous product set this run neither writes nor removes: they stay,
        listed in the new products.json (a spin run in the folder of a spin demo keeps the
        demo's frames and job).
    option : str
        The option that named the folder, for messages.
    """

    def __init__(self, path, *, command: str, overwrite: bool = False, internal: tuple[str, ...] = (),
                 allow_foreign: bool = False, products: tuple[str, ...] = (), keep: tuple[str, ...] = (),
                 option: str = "--out"):
        self.out = Path(path)
        self.command = command
        self.overwrite = bool(overwrite)
        self.internal = tuple(internal)
        self.allow_foreign = allow_foreign
        self.products = tuple(products)
        self.keep = tuple(keep)
        self.option = option
        self.run_id = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + "-" + secrets.token_hex(3)
        self.run_dir = self.out / (RUN_PREFIX + self.run_id)
        self.previous: dict | None = None
        self.foreign: list[str] = []
        self._lock_fd: int | None = None
        self.committed = False
        self._digests: dict[str, tuple[str, int, int]] = {}  # :meth:`digest`: relative path -> (sha256, bytes, mtime)

    # -- entry -------------------------------------------------------------------------------
    def __enter__(self) -> "OutputFolder":
        out, opt = self.out, self.option
        if out.exists() and not out.is_dir():
            raise InputError(f"{opt} {str(out)!r} is an existing file: give a folder (new or one this command wrote)")
        if str(out) in ("", ".") or out.resolve() == Path.cwd().resolve():
            if any(e for e in os.listdir(out) if not e.startswith(".monostereo")) and read_products(out) is None:
                raise InputError(f"{opt} {str(out)!r} is the current folder, which holds other files: "
                                 "give a new folder, e.g. --out run1")
        self._created = not out.exists()
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{opt} {str(out)!r}: cannot create the folder ({exc.strerror}): "
                             "give a folder you can write") from None
        if not os.access(out, os.W_OK | os.X_OK):
            raise InputError(f"{opt} {str(out)!r} is not writable: give a folder you can write") from None
        self._lock()
        try:
            self._recover()
            self._check_foreign()
            self.run_dir.mkdir()
        except BaseException:
            self._unlock()
            raise
        return self

    def _lock(self) -> None:
        import fcntl
        import socket

        path = self.out / LOCK_NAME
        for _ in range(10):
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise InputError(f"{self.option} {str(self.out)!r}: cannot create the lock file ({exc.strerror}): "
                                 "give a folder you can write") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise InputError(f"{self.option} {str(self.out)!r} is in use by {_holder_text(path)}: wait for it "
                                 "to finish or give another folder") from None
            try:  # the holder removed the file between our open and flock: lock the new one
                same = os.fstat(fd).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        else:  # pragma: no cover - a pathological race
            raise InputError(f"{self.option} {str(self.out)!r}: could not take the lock")
        info = {"command": self.command, "pid": os.getpid(), "host": socket.gethostname(),
                "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "run_id": self.run_id}
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps(info).encode())
        self._lock_fd = fd

    def _unlock(self) -> None:
        if self._lock_fd is None:
            return
        with contextlib.suppress(FileNotFoundError):
            (self.out / LOCK_NAME).unlink()  # before the unlock: a waiter re-checks the inode
        os.close(self._lock_fd)
        self._lock_fd = None

    def _recover(self) -> None:
        """Finish a killed switch; remove run folders and temporary files of killed runs."""
        out = self.out
        journal_path = out / SWITCH_NAME
        if journal_path.exists():
            try:
                journal = json.loads(journal_path.read_text(encoding="utf-8"))
                _switch(out, journal)
            except (OSError, ValueError, KeyError, TypeError):
                journal_path.unlink(missing_ok=True)  # unreadable: the run folder is removed below
        for e in os.listdir(out):
            p = out / e
            if e.startswith((RUN_PREFIX, OLD_PREFIX)) and p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            elif _TMP_RE.match(e):
                _remove_path(p)
        for sub in self.internal:
            d = out / sub
            if d.is_dir():
                for e in os.listdir(d):
                    if _TMP_RE.match(e):
                        _remove_path(d / e)

    def _check_foreign(self) -> None:
        out = self.out
        self.previous = prev = read_products(out)
        own: set[str] = set()
        changed: list[str] = []
        if prev is not None:
            for rel, info in prev["files"].items():
                top = rel.split("/", 1)[0]
                own.add(top)
                p = out / rel
                try:
                    st = p.stat()
                except OSError:
                    continue  # gone: nothing to protect
                if not isinstance(info, dict) or st.st_size != info.get("bytes") or (
                        st.st_mtime_ns != info.get("mtime_ns") and sha256_of(p) != info.get("sha256")):
                    changed.append(rel)
        skip = {LOCK_NAME, SWITCH_NAME, PRODUCTS_NAME, *self.internal}
        foreign = sorted(e for e in os.listdir(out) if e not in skip and e not in own)
        self.foreign = foreign
        if self.allow_foreign:  # only what this run may write is protected here
            changed = [c for c in changed if c.split("/", 1)[0] in self.products]
        bad = [*changed, *([e for e in foreign if e in self.products] if self.allow_foreign else foreign)]
        if prev is not None and prev.get("command") != self.command and own:
            bad = sorted(own) + bad
        if bad and not self.overwrite:
            shown = ", ".join(bad[:4]) + (f" and {len(bad) - 4} more" if len(bad) > 4 else "")
            raise InputError(
                f"{self.option} {str(out)!r} holds files that monostereo {self.command} did not write or that "
                f"changed since ({shown}): give a new or empty folder, or add --overwrite to replace only "
                f"{self.command}'s own products (the other files are left alone)")

    # -- products ----------------------------------------------------------------------------
    def carry(self, names) -> None:
        """Bring entries of the previous product set into this run unchanged (hard links,
        else copies), e.g. the products of a stage that a resume did not rerun."""
        for name in names:
            src = self.out / name
            dst = self.run_dir / name
            if not src.is_file() or dst.exists():
                continue
            dst.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(src, dst)
            except OSError:
                shutil.copy2(src, dst)

    def commit(self, **extra) -> dict:
        """Write ``products.json`` and switch the run folder's entries into OUT; returns the
        products record. ``extra`` keys go into products.json."""
        run = self.run_dir
        files = {}
        for p in sorted(run.rglob("*")):
            if p.is_file() and p.name != PRODUCTS_NAME:
                st = p.stat()
                rel = p.relative_to(run).as_posix()
                known = self._digests.get(rel)  # hashed when it was written (:meth:`digest`), unchanged since
                sha = known[0] if known is not None and known[1:] == (st.st_size, st.st_mtime_ns) else sha256_of(p)
                files[rel] = {"sha256": sha, "bytes": st.st_size, "mtime_ns": st.st_mtime_ns}
        record = {"command": self.command, "run_id": self.run_id,
                  "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **extra, "files": files}
        atomic_write_text(run / PRODUCTS_NAME, json.dumps(record, indent=1, sort_keys=False))
        entries = sorted(e for e in os.listdir(run) if e != PRODUCTS_NAME)
        old = set() if self.previous is None else {k.split("/", 1)[0] for k in self.previous["files"]}
        kept = {e for e in old if e in self.keep and e not in entries}
        if kept:
            files.update({k: v for k, v in self.previous["files"].items() if k.split("/", 1)[0] in kept})
            record["files"] = dict(sorted(files.items()))
            atomic_write_text(run / PRODUCTS_NAME, json.dumps(record, indent=1, sort_keys=False))
        old -= kept
        journal = {"run": run.name, "entries": entries, "remove": sorted(old - set(entries) - set(self.internal))}
        atomic_write_text(self.out / SWITCH_NAME, json.dumps(journal))
        _switch(self.out, journal)
        self.committed = True
        return record

    def digest(self, path) -> None:
        """Hash a finished file of the run folder now (e.g. in the thread that wrote it, while the
        run goes on): :meth:`commit` takes this SHA-256 if the file's size and mtime are still
        those it had, instead of reading the file again at the end."""
        p = Path(path)
        before = p.stat()
        sha = sha256_of(p)
        after = p.stat()
        if (before.st_size, before.st_mtime_ns) == (after.st_size, after.st_mtime_ns):
            self._digests[p.relative_to(self.run_dir).as_posix()] = (sha, after.st_size, after.st_mtime_ns)

    def final_path(self, p) -> Path:
        """The path a file of the run folder will have after the switch."""
        p = Path(p)
        try:
            return self.out / p.relative_to(self.run_dir)
        except ValueError:
            return p

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if not self.committed:
                shutil.rmtree(self.run_dir, ignore_errors=True)
        finally:
            self._unlock()
            if not self.committed and getattr(self, "_created", False):
                with contextlib.suppress(OSError):
                    self.out.rmdir()  # a failed first run leaves no empty folder (only if empty)


def _remove_path(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def check_output_file(path: str | os.PathLike, *, option: str = "--out", overwrite: bool = False,
                      ours=None) -> Path:
    """Check a single output file before anything is computed or written.

    Refuses a path naming a folder, a path under a file, an unwritable folder, and an
    existing file the command did not write (``ours(path) -> bool`` says whether it did)
    unless ``overwrite``. Nothing is created (missing folders are made when the file is
    written).
    """
    p = Path(path)
    if p.name in ("", ".", "..") or p.is_dir():
        raise InputError(f"{option} {str(path)!r} is a folder: give a file name, e.g. {option} job.toml")
    parent = p.parent
    while not parent.exists() and parent != parent.parent:  # created when the file is written
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{option} {str(path)!r}: {str(parent)!r} is a file, not a folder: check the path")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{option} {str(path)!r}: the folder {str(parent)!r} is not writable")
    if p.exists() and not overwrite and not (ours is not None and ours(p)):
        raise InputError(f"{option} {str(path)!r} exists and was not written by monostereo (or was edited since): "
                         "give another name, or add --overwrite to replace it")
    return p


_SEAL_RE = re.compile(r"\n# written by monostereo ([a-z-]+); sha256 ([0-9a-f]{64})\n\Z")


def seal_text(text: str, command: str) -> str:
    """``text`` with a last comment line naming ``command`` and the SHA-256 of the text above
    it, so that a later run can tell its own unedited file (:func:`is_sealed`) from a user's."""
    body = text if text.endswith("\n") else text + "\n"
    return body + f"# written by monostereo {command}; sha256 {hashlib.sha256(body.encode()).hexdigest()}\n"


def is_sealed(path: str | os.PathLike, command: str) -> bool:
    """True when ``path`` is a file written by ``command`` through :func:`seal_text`, unedited."""
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError):
        return False
    m = _SEAL_RE.search(text)
    if m is None or m.group(1) != command:
        return False
    body = text[: m.start() + 1]
    return hashlib.sha256(body.encode()).hexdigest() == m.group(2)
