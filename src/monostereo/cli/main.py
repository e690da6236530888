"""The ``monostereo`` command. Each sub-command lives in the module of the same name."""

from __future__ import annotations

import sys

import typer
from typer.core import TyperGroup

try:  # typer >= 0.20 carries its own copy of click
    from typer._click import exceptions as _cx
    from typer._click import echo as _echo
except ImportError:  # pragma: no cover
    from click import exceptions as _cx
    from click import echo as _echo
_Abort = getattr(_cx, "Abort", None) or __import__("typer.core", fromlist=["Abort"]).Abort


class OneLineErrors(TyperGroup):
    """The root group: a usage error (unknown option, a value of the wrong type, a missing
    argument) is one line on stderr and exit code 2, like every other user error."""

    def get_command(self, ctx, cmd_name):
        cmd = super().get_command(ctx, cmd_name)
        for p in getattr(cmd, "params", ()):  # "<str>" says nothing: vectors, names and paths are TEXT
            if getattr(p, "metavar", None) is None and not getattr(p, "is_flag", False):
                try:
                    shown = p.display_type(ctx)
                except Exception:  # pragma: no cover - another typer version: leave its help as it is
                    continue
                if shown == "<str>":
                    p.metavar = "TEXT"
        return cmd

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except _cx.NoArgsIsHelpError as exc:
            _echo(exc.ctx.get_help() if exc.ctx is not None else str(exc), err=True)
            sys.exit(2)
        except _cx.UsageError as exc:
            where = exc.ctx.command_path if exc.ctx is not None else "monostereo"
            message = " ".join(exc.format_message().split())
            _echo(f"error: {where}: {message} (see {where} --help)", err=True)
            sys.exit(2)
        except _cx.ClickException as exc:
            _echo(f"error: {' '.join(exc.format_message().split())}", err=True)
            sys.exit(exc.exit_code)
        except _Abort:
            _echo("interrupted", err=True)
            sys.exit(130)
        sys.exit(rv if isinstance(rv, int) else 0)


app = typer.Typer(
    name="monostereo",
    help="3D coordinates of a planet's surface, or of a spinning body, from ONE camera.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts are plain: "[truth]" is a TOML table, not markup
    cls=OneLineErrors,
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
