"""Entry point: builds the typer app from the stage modules and maps user errors to exit code 2."""

from __future__ import annotations

import importlib
import os
import sys

import typer

from carmnav.errors import InputError

# Each module defines ``register(app)`` adding its commands. Keep one line per stage.
COMMAND_MODULES = (
    "carmnav.cli._info",
    "carmnav.cli._phantom",
    "carmnav.cli._drr",
    "carmnav.cli._xray",
    "carmnav.cli._register",
    "carmnav.cli._reconstruct",
    "carmnav.cli._kinematics",
    "carmnav.cli._plan",
    "carmnav.cli._guide",
    "carmnav.cli._motion",
    "carmnav.cli._view",
    "carmnav.cli._experiment",
    "carmnav.cli._demo",
)

app = typer.Typer(
    name="carmnav",
    help="Plan and guide a mobile C-arm so that one X-ray exposure gives the desired view.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def package_version() -> str:
    """The installed package's version (importlib.metadata), else ``carmnav.__version__`` (a source tree)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("carmnav")
    except PackageNotFoundError:
        from carmnav import __version__

        return __version__


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"carmnav {package_version()}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", is_eager=True, callback=_print_version,
                                 help="Print the carmnav version and exit."),
) -> None:
    """Plan and guide a mobile C-arm so that one X-ray exposure gives the desired view."""


for _name in COMMAND_MODULES:
    importlib.import_module(_name).register(app)


def fail(message: str) -> None:
    """Print a one-line error and exit with code 2."""
    typer.echo(f"carmnav: error: {message}", err=True)
    raise typer.Exit(2)


def main(argv: list[str] | None = None) -> None:
    """Run the CLI; an :class:`InputError` becomes ``carmnav: error: ...`` on stderr and exit code 2."""
    if "NUMPY_MADVISE_HUGEPAGE" not in os.environ:  # the user's own choice of NumPy's switch wins
        from carmnav._memory import numpy_hugepages

        numpy_hugepages(False)  # large CT arrays fill several times faster without it (carmnav._memory)
    try:
        app(args=argv, standalone_mode=True)
    except InputError as e:
        typer.echo(f"carmnav: error: {e}", err=True)
        sys.exit(2)
    except FileNotFoundError as e:
        typer.echo(f"carmnav: error: {e.filename or e}: no such file", err=True)
        sys.exit(2)
