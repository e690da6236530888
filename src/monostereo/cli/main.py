"""The ``monostereo`` command. Each sub-command lives in the module of the same name."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="monostereo",
    help="3D coordinates of a planet's surface, or of a spinning body, from ONE camera.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)



@app.callback()
def _root() -> None:
    """3D coordinates of a planet's surface, or of a spinning body, from ONE camera."""


# One line per command module; each module defines `register(app)`.
from monostereo.cli import spin_geometry as _spin_geometry  # noqa: E402
from monostereo.cli import tilt as _tilt  # noqa: E402
from monostereo.cli import simulate as _simulate  # noqa: E402
from monostereo.cli import version as _version  # noqa: E402
from monostereo.cli import intersect as _intersect  # noqa: E402
from monostereo.cli import accuracy as _accuracy  # noqa: E402
from monostereo.cli import spin as _spin  # noqa: E402
from monostereo.cli import reconstruct as _reconstruct, demo as _demo, job_from_manifest as _job_from_manifest  # noqa: E402
from monostereo.cli import adjust as _adjust  # noqa: E402

for _module in (_version, _tilt, _spin_geometry, _simulate, _accuracy, _intersect, _spin, _reconstruct, _demo, _job_from_manifest,
                _adjust):
    _module.register(app)


def main() -> None:
    """Entry point of the console script and of ``python -m monostereo``."""
    app()
