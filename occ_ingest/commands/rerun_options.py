"""``--rerun TARGET`` (and where ``serve`` listens), declared once for every command that logs to Rerun,
and the live session around a command's one library call: the web viewer started for ``serve``, its
URL printed, kept serving after the work until Ctrl-C, a lost viewer reported once."""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    from occ_ingest.view.live import RerunTargets

PANEL_RERUN = "Rerun"

RerunOption = Annotated[
    list[str] | None,
    typer.Option(
        "--rerun",
        metavar="TARGET",
        help="Log the frames to Rerun while working; repeat for several: FILE.rrd (written when the run "
        "ends), spawn (the native viewer; needs a display), serve (web viewer on --bind, prints the URL "
        "to open and keeps serving until Ctrl-C), or rerun+http://HOST:PORT/proxy (a viewer already "
        "running, e.g. through an SSH tunnel).",
        rich_help_panel=PANEL_RERUN,
    ),
]
BindOption = Annotated[
    str,
    typer.Option(
        "--bind",
        help="Address --rerun serve listens on (web viewer and gRPC); 0.0.0.0 opens it to the network.",
        rich_help_panel=PANEL_RERUN,
    ),
]
WebPortOption = Annotated[
    int, typer.Option("--web-port", help="Port of the web viewer (serve).", rich_help_panel=PANEL_RERUN)
]
GrpcPortOption = Annotated[
    int, typer.Option("--grpc-port", help="Port of the gRPC server (serve).", rich_help_panel=PANEL_RERUN)
]


def rerun_targets(
    values: Sequence[str] | None, bind: str = "127.0.0.1", web_port: int = 9090, grpc_port: int = 9876
) -> RerunTargets | None:
    """The validated targets of the ``--rerun`` values (None without any)."""
    from occ_ingest.view.live import parse_targets

    return parse_targets(values or (), bind=bind, web_port=web_port, grpc_port=grpc_port)


@contextlib.contextmanager
def live_session(targets: RerunTargets | None, *, force: bool = False) -> Iterator[RerunTargets | None]:
    """Run a command's work inside: checks the targets first (an existing .rrd, spawn without a
    display, a URL nobody answers), starts the web viewer of ``serve`` and prints its URL, yields the
    targets to log to (``serve`` replaced by the running server's URL); after the work, prints one
    warning per lost live view and, with ``serve``, keeps serving until Ctrl-C (exit 0)."""
    from rich.console import Console

    from occ_ingest.view.live import LiveViewLost, serve_until_stopped, serving

    if targets is None:
        yield None
        return
    out = Console(soft_wrap=True)
    err = Console(stderr=True, soft_wrap=True)
    targets.check(force)
    with serving(targets) as (streamed, viewer):
        if viewer is not None:
            out.print(
                f"serving the web viewer at {viewer.url} (Ctrl-C to stop)", markup=False, highlight=False
            )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", LiveViewLost)
            yield streamed
        lost = [w for w in caught if issubclass(w.category, LiveViewLost)]
        for w in caught:
            if w not in lost:  # anything else is shown as it would have been
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        for message in dict.fromkeys(str(w.message) for w in lost):
            err.print(f"warning: {message}", markup=False, highlight=False)
        if viewer is not None:
            url = viewer.url
            serve_until_stopped(
                lambda: out.print(
                    f"done; still serving the web viewer at {url} (Ctrl-C to stop)",
                    markup=False,
                    highlight=False,
                )
            )
