"""Imported by process workers (``ProcessExecutor(preload=...)``) in tests: the first worker to hand a
frame's result over SIGKILLs itself at a chosen moment of the handover, as the OOM killer would.

``OCC_INGEST_TEST_DIE=<marker>:<moment>``; the worker that creates ``<marker>`` dies, the others
(and the restarted pool's workers) behave. Moments:

- ``file``: halfway through writing the result file;
- ``pipe``: holding the result pipe's lock, before sending the result file's name through it
  (the other workers then wait for that lock forever).
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
from multiprocessing import connection
from typing import Any

from occ_ingest.execution import handoff

ENV = "OCC_INGEST_TEST_DIE"


def _chosen(moment: str) -> bool:
    """True once, in the one worker that is to die at ``moment``."""
    marker, _, wanted = os.environ.get(ENV, "").rpartition(":")
    if not marker or wanted != moment:
        return False
    try:
        os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return False
    return True


def _die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


_run_to_file = handoff.run_to_file


def run_to_file(path: str, fn: Any, *args: Any) -> str:
    outcome = fn(*args)
    if getattr(outcome, "grids", None) is not None and _chosen("file"):
        data = pickle.dumps((True, outcome, ""), protocol=pickle.HIGHEST_PROTOCOL)
        with open(path, "wb") as file:
            file.write(data[: len(data) // 2])
            file.flush()
        _die()
    return _run_to_file(path, lambda: outcome)


_send_bytes = connection.Connection._send_bytes


def send_bytes(self: connection.Connection, buf: Any) -> None:
    if handoff.FOLDER_PREFIX.encode() in bytes(buf) and _chosen("pipe"):
        _die()  # inside SimpleQueue.put's ``with self._wlock``
    _send_bytes(self, buf)


if multiprocessing.parent_process() is not None:  # in a worker (the test imports this module too)
    handoff.run_to_file = run_to_file  # type: ignore[assignment]
    connection.Connection._send_bytes = send_bytes  # type: ignore[method-assign]
