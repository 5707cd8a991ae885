"""Where a Rerun recording goes: the targets of ``--rerun TARGET`` (one option of every command that
logs to Rerun), checked before any work, and the web viewer that ``serve`` hosts for a conversion.

A target is ``FILE.rrd`` (written atomically), ``spawn`` (the native viewer, which needs a display),
``serve`` (rerun's web viewer and gRPC server on ``bind``, 127.0.0.1 by default) or the URL of a
viewer or server already running (``rerun+http://HOST:PORT/proxy``, e.g. a laptop's viewer through
an SSH tunnel). Several targets at once are one recording with several of rerun's own sinks
(:class:`occ_ingest.view.viewer.RerunRecorder`).
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
import signal
import socket
import time
import urllib.parse
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from occ_ingest.errors import ConfigError, DependencyError

if TYPE_CHECKING:
    import subprocess

URL_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")
TARGET_FORMS = "FILE.rrd, spawn, serve or rerun+http://HOST:PORT/proxy"
CONNECT_TIMEOUT_S = 3.0


class LiveViewLost(UserWarning):
    """A live viewer went away during a run (the run went on; the ``.rrd``, if any, is complete)."""


def check_serve_address(bind: str, web_port: int, grpc_port: int) -> None:
    """ConfigError unless ``bind`` is an IP address and the two ports are distinct valid ports."""
    try:
        ipaddress.ip_address(bind)
    except ValueError as err:
        raise ConfigError(f"--bind must be an IP address (e.g. 127.0.0.1 or 0.0.0.0), got {bind!r}") from err
    for name, port in (("--web-port", web_port), ("--grpc-port", grpc_port)):
        if not 1 <= port <= 65535:
            raise ConfigError(f"{name} must be in 1..65535, got {port}")
    if web_port == grpc_port:
        raise ConfigError(f"--web-port and --grpc-port must differ, both are {web_port}")


def check_url(url: str) -> tuple[str, int]:
    """(host, port) of a viewer URL ``rerun+http://HOST:PORT/proxy``; ConfigError otherwise."""
    parts = urllib.parse.urlsplit(url)
    if not url.startswith(URL_SCHEMES) or parts.path != "/proxy" or not parts.hostname:
        raise ConfigError(f"--rerun {url}: a viewer URL looks like rerun+http://HOST:PORT/proxy")
    try:
        port = parts.port or (443 if parts.scheme == "rerun+https" else 9876)
    except ValueError as err:
        raise ConfigError(f"--rerun {url}: bad port ({err})") from err
    return parts.hostname, port


@dataclass(frozen=True, kw_only=True)
class RerunTargets:
    """The sinks of one recording: at most one ``.rrd`` and any live targets.

    Attributes:
        path: the ``.rrd`` to write, or None.
        spawn: start the native viewer and stream to it (needs DISPLAY or WAYLAND_DISPLAY).
        serve: host the web viewer and a gRPC server on ``bind`` (``web_port``, ``grpc_port``).
        urls: viewers or servers already running, ``rerun+http://HOST:PORT/proxy``.
        bind: the address ``serve`` listens on (0.0.0.0 opens it to the network).
    """

    path: Path | None = None
    spawn: bool = False
    serve: bool = False
    urls: tuple[str, ...] = ()
    bind: str = "127.0.0.1"
    web_port: int = 9090
    grpc_port: int = 9876

    def __post_init__(self) -> None:
        check_serve_address(self.bind, self.web_port, self.grpc_port)
        if self.path is not None and Path(self.path).suffix != ".rrd":
            raise ConfigError(f"--rerun {self.path}: a Rerun recording must end in .rrd")
        for url in self.urls:
            check_url(url)

    @property
    def live(self) -> bool:
        """Whether a viewer watches while the recording is made."""
        return self.spawn or self.serve or bool(self.urls)

    def check(self, force: bool = False) -> None:
        """Fail before any work: an existing ``.rrd`` (without ``force``), ``spawn`` without a
        display, a URL where nothing listens.

        Raises:
            OutputExistsError, DependencyError.
        """
        from occ_ingest.io.outputs import check_file_output

        if self.path is not None:
            check_file_output(self.path, force=force, what="the Rerun recording")
        if self.spawn:
            check_display()
        for url in self.urls:
            host, port = check_url(url)
            try:
                with socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S):
                    pass
            except OSError as err:
                raise DependencyError(
                    f"--rerun {url}: no Rerun viewer or server answers there ({err.strerror or err}); "
                    "start one (`rerun`, or `rerun --serve-grpc`) or use --rerun serve"
                ) from None


def check_display() -> None:
    """DependencyError unless there is a display to open the native viewer on."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise DependencyError(
            "--rerun spawn: no display to open the Rerun viewer on (DISPLAY and WAYLAND_DISPLAY are "
            "unset); use --rerun serve and open the printed URL in a browser"
        )


def parse_targets(
    values: Sequence[str], *, bind: str = "127.0.0.1", web_port: int = 9090, grpc_port: int = 9876
) -> RerunTargets | None:
    """The targets of repeated ``--rerun`` values (None when there are none).

    Raises:
        ConfigError: a value is none of FILE.rrd, spawn, serve, a viewer URL; or two files.
    """
    if not values:
        return None
    path: Path | None = None
    spawn = serve = False
    urls: list[str] = []
    for value in values:
        text = str(value).strip()
        if text == "spawn":
            spawn = True
        elif text == "serve":
            serve = True
        elif text.startswith(URL_SCHEMES):
            urls.append(text)
        elif text.endswith(".rrd"):
            if path is not None:
                raise ConfigError(f"--rerun {text}: one .rrd per run (already {path})")
            path = Path(text)
        else:
            raise ConfigError(f"--rerun {text}: expected {TARGET_FORMS}")
    return RerunTargets(
        path=path,
        spawn=spawn,
        serve=serve,
        urls=tuple(dict.fromkeys(urls)),
        bind=bind,
        web_port=web_port,
        grpc_port=grpc_port,
    )


@dataclass
class WebViewer:
    """rerun's web viewer and gRPC server (the rerun CLI of the installed rerun-sdk), running."""

    process: subprocess.Popen[bytes]
    url: str
    """The page to open in a browser."""
    grpc_url: str
    """Where recordings are sent (``rerun+http://HOST:PORT/proxy``)."""


@contextlib.contextmanager
def serving(targets: RerunTargets | None) -> Iterator[tuple[RerunTargets | None, WebViewer | None]]:
    """With ``serve`` among ``targets``: start the web viewer for as long as the block runs (and
    yield the targets that stream to it instead of serving themselves); otherwise yield them as
    they are. The server keeps what it received for browsers that connect later."""
    if targets is None or not targets.serve:
        yield targets, None
        return
    from occ_ingest.view.viewer import start_web_server, stop_web_server

    process, url, grpc_url = start_web_server(targets.bind, targets.web_port, targets.grpc_port)
    try:
        yield replace(targets, serve=False, urls=(*targets.urls, grpc_url)), WebViewer(process, url, grpc_url)
    finally:
        stop_web_server(process)


def serve_until_stopped(ready: Callable[[], None] | None = None) -> None:
    """Sleep until Ctrl-C or SIGTERM (both end the wait normally; the caller stops the server).
    ``ready`` (e.g. printing "still serving") is called once SIGTERM is handled, so a SIGTERM sent
    as soon as it printed ends the wait normally too."""

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        if ready is not None:
            ready()
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
