"""Shared CLI plumbing: JSON output, one-line errors with exit code 2, vector parsing."""

from __future__ import annotations

import contextlib
import functools
import json
import math
import sys
from typing import Callable

import numpy as np
import typer

from monostereo.errors import MonostereoError
from monostereo.io.jsonable import json_ready as to_jsonable

#: Exit code of every user error (bad input, bad file, degenerate geometry).
EXIT_USAGE = 2


def print_json(payload: dict) -> None:
    """Print ``payload`` as indented JSON on stdout."""
    typer.echo(json.dumps(to_jsonable(payload), indent=2, allow_nan=False))


def fail(message: str) -> None:
    """Print one line on stderr and exit with code 2."""
    typer.echo(f"error: {' '.join(str(message).splitlines())}", err=True)
    raise typer.Exit(EXIT_USAGE)


def user_errors(func: Callable) -> Callable:
    """Decorator for commands: MonostereoError/OSError -> one line on stderr, exit code 2."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except MonostereoError as exc:
            fail(str(exc))
        except FileNotFoundError as exc:
            fail(f"file not found: {exc.filename}: check the path")
        except OSError as exc:  # unwritable, a file where a folder should be, disk full, ...
            fail(os_error_message(exc))
        except UnicodeDecodeError as exc:
            fail(f"a file is not UTF-8 text ({exc.reason} at byte {exc.start}): save it as UTF-8")
        except RecursionError:  # pragma: no cover - pathological nesting in a file
            fail("an input file is nested too deeply to read")
        except KeyboardInterrupt:  # pragma: no cover - interactive only
            typer.echo("interrupted", err=True)
            sys.exit(130)

    return wrapper


def os_error_message(exc: OSError) -> str:
    """One line for an operating-system error: what failed on which path, and a fix."""
    import errno

    path = exc.filename if exc.filename is not None else "?"
    what = exc.strerror or type(exc).__name__
    hint = {
        errno.EACCES: "give a path you can write (or read)",
        errno.EPERM: "give a path you can write (or read)",
        errno.EROFS: "the file system is read-only: give a path on a writable one",
        errno.ENOSPC: "free some space or give another --out",
        errno.EISDIR: "it is a folder: give a file name",
        errno.ENOTDIR: "a part of the path is a file, not a folder: check the path",
        errno.EEXIST: "it exists: give another name",
        errno.ENAMETOOLONG: "give a shorter path",
    }.get(exc.errno, "check the path")
    return f"{path}: {what}: {hint}"


def parse_vector(text: str, *, name: str, length: int = 3) -> np.ndarray:
    """``"1,2,3"`` -> array([1., 2., 3.]); a clear error naming the option otherwise."""
    try:
        values = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
    except ValueError:
        fail(f"{name} = {text!r}: expected {length} comma-separated numbers, e.g. 0,0,1000")
    if len(values) != length or not all(math.isfinite(v) for v in values):
        fail(f"{name} = {text!r}: expected {length} finite comma-separated numbers, e.g. 0,0,1000")
    return np.array(values)


def progress_line(event) -> str | None:
    """The plain line of a :class:`monostereo.pipeline.stages.ProgressEvent` (None: a stage start).

    >>> from monostereo.pipeline.stages import ProgressEvent
    >>> progress_line(ProgressEvent("reconstruct", "tilt", 2, 8, seconds=0.25))
    '[2/8] tilt          0.25 s'
    >>> progress_line(ProgressEvent("spin", "tracks", 1, 4, message="reused"))
    '[1/4] tracks: reused'
    """
    head = f"[{event.index}/{event.total}] " if event.index and event.total else ""
    kind = event.kind
    if kind == "message":
        return f"{head}{event.stage}: {event.message}"
    if kind == "end":
        return f"{head}{event.stage:<10} {event.seconds:7.2f} s"
    if kind == "item":
        return f"{head}{event.stage} {event.done}/{event.items}" if event.items else f"{head}{event.stage} {event.done}"
    return None


@contextlib.contextmanager
def progress_display(enabled: bool = True):
    """The one progress display of the commands: yields a ``progress(event)`` callable (or None
    when disabled) for every pipeline (:data:`monostereo.pipeline.stages.Progress`).

    On a terminal, a rich bar per stage with work items (frames, ...) and one line per stage
    end or message; in logs and pipes, the same lines as plain text (no bar, no control codes).
    Everything goes to stderr.
    """
    if not enabled:
        yield None
        return
    from rich.console import Console

    console = Console(stderr=True, highlight=False)
    if not console.is_terminal:
        def plain(event) -> None:
            if event.kind != "item":  # a log gets the stage ends and the messages
                line = progress_line(event)
                if line is not None:
                    console.print(line, markup=False)

        yield plain
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, transient=True) as bar:
        tasks: dict = {}

        def live(event) -> None:
            kind = event.kind
            if kind == "item":
                key = (event.command, event.stage)
                if key not in tasks:
                    tasks[key] = bar.add_task(event.stage, total=event.items)
                bar.update(tasks[key], completed=event.done, total=event.items)
                return
            if kind == "end" and (event.command, event.stage) in tasks:
                bar.remove_task(tasks.pop((event.command, event.stage)))
            line = progress_line(event)
            if line is not None:
                bar.console.print(line, markup=False)

        yield live
