"""Shared CLI plumbing: JSON output, one-line errors with exit code 2, vector parsing."""

from __future__ import annotations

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
    typer.echo(f"error: {message}", err=True)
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
        except KeyboardInterrupt:  # pragma: no cover - interactive only
            typer.echo("interrupted", err=True)
            sys.exit(130)

    return wrapper


def parse_vector(text: str, *, name: str, length: int = 3) -> np.ndarray:
    """``"1,2,3"`` -> array([1., 2., 3.]); a clear error naming the option otherwise."""
    try:
        values = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
    except ValueError:
        fail(f"{name} = {text!r}: expected {length} comma-separated numbers, e.g. 0,0,1000")
    if len(values) != length or not all(math.isfinite(v) for v in values):
        fail(f"{name} = {text!r}: expected {length} finite comma-separated numbers, e.g. 0,0,1000")
    return np.array(values)
