"""Typed exceptions of monostereo.

Every exception names the bad value and says how to fix it. The library never calls
``sys.exit`` or prints; only the CLI turns these into one line and exit code 2.
"""

from __future__ import annotations


class MonostereoError(Exception):
    """Base class of every error monostereo raises on purpose."""


class InputError(MonostereoError, ValueError):
    """A value given by the user is malformed: wrong shape, NaN/inf, out of range."""


class DegenerateGeometryError(MonostereoError, ValueError):
    """The geometry admits no (unique) answer: coincident or collinear points, parallel rays."""


class ConfigError(MonostereoError, ValueError):
    """A job, scene or plan file is invalid: unknown or missing keys, bad values, missing files."""


class ConvergenceError(MonostereoError, RuntimeError):
    """An iterative solver did not converge."""


class DataError(MonostereoError, RuntimeError):
    """Input data (images, DEMs, matches) cannot support the requested product."""


class RenamedKeyError(ConfigError):
    """A file uses a key's old spelling; ``old`` and ``new`` are the dotted keys (the message names both)."""

    def __init__(self, message: str, *, old: str, new: str):
        super().__init__(message)
        self.old = old
        self.new = new
