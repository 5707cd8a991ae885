"""The ``occ-ingest`` command line: a Typer app; each capability registers its own subcommand.

Library code raises :class:`OccIngestError`; only this module prints it (``error: ...`` on one
line on stderr) and chooses the exit code 1. ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import Annotated

import typer
from rich.console import Console

from occ_ingest import __version__
from occ_ingest.errors import OccIngestError

# The application chooses numba's threading layer (a library import must not): numba would try TBB
# first and warn that the TBB bundled with other wheels is too old; OpenMP is thread-safe and always
# present with the compiler runtime numba ships against. Set before any command imports numba.
os.environ.setdefault("NUMBA_THREADING_LAYER", "omp")

# Each module defines ``register(app)``; a command is listed here once it works end to end.
COMMAND_MODULES = (
    "check",
    "stu",
    "voxelize",
    "extract",
    "simulate",
    "view",
    "render",
    "bag2kitti",
    "zed2kitti",
    "calib",
    "eval",
    "augment",
    "depth2lidar",
    "export",
)

app = typer.Typer(
    name="occ-ingest",
    help="Turn sensor recordings into 3D semantic-occupancy datasets (VAA-STU, KITTI-like stereo).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
    add_completion=False,
)
console = Console(stderr=True)
_state = {"debug": False}


def _version(value: bool) -> None:
    if value:
        typer.echo(f"occ-ingest {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks of expected errors too.")] = False,
) -> None:
    """occ-ingest: sensor recordings to OoD semantic-occupancy datasets."""
    _state["debug"] = debug


for _name in COMMAND_MODULES:
    importlib.import_module(f"occ_ingest.commands.{_name}").register(app)


def _is_usage_error(err: Exception) -> bool:
    """Click's (or Typer's vendored click's) usage and parameter errors: they know how to show themselves."""
    return callable(getattr(err, "show", None)) and isinstance(getattr(err, "exit_code", None), int)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns (and exits with) the process exit code."""
    try:
        result = app(args=argv, prog_name="occ-ingest", standalone_mode=False)
    except OccIngestError as err:
        if _state["debug"]:
            raise
        message = " ".join(str(err).split())
        print(f"error: {message}", file=sys.stderr)
        code = 1
    except (typer.Abort, KeyboardInterrupt):
        print("error: interrupted", file=sys.stderr)
        code = 130
    except Exception as err:
        if not _is_usage_error(err):
            raise
        err.show()  # type: ignore[attr-defined]
        code = err.exit_code  # type: ignore[attr-defined]
    else:
        code = result if isinstance(result, int) else 0
        if code == 130:  # Typer turns a KeyboardInterrupt inside a command into a silent exit 130
            print("error: interrupted", file=sys.stderr)
    if argv is None:
        sys.exit(code)
    return code
