"""Results of process workers handed over through files, never through the pool's result pipe.

concurrent.futures sends a worker's result through one pipe shared by every worker, under a lock.
A worker killed while it writes a large result there (a frame's grids are ~10 MB, the pipe holds
64 KiB; the kernel's OOM killer picks the process holding the most memory) leaves the message
half-written and the lock taken: the pool's manager thread then waits forever for the rest of the
message, and the other workers wait forever for the lock. The run hangs instead of restarting.

So a worker writes its result (or its error) to a file of its own and sends only the file's name:
a message shorter than ``PIPE_BUF`` is written to a pipe in one piece, so a kill can no longer
leave it half-written, and the pool sees the dead worker and breaks (then restarts) as it should.
The files live in a folder of the executor's own in ``/dev/shm`` (memory: no disk traffic) when it
has room, else in the temporary folder. Each file is removed by the parent once read, and the
file of a task that failed or was cancelled when that task ends; the folder is removed when the
executor closes, and at the next start when the process that made it was killed.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import shutil
import tempfile
import traceback
import uuid
import weakref
from collections.abc import Callable
from concurrent.futures import Future, InvalidStateError, ProcessPoolExecutor
from pathlib import Path
from typing import Any

FOLDER_PREFIX = "occ-ingest-results-"
SHM = Path("/dev/shm")
SHM_MIN_FREE = 2 << 30  # below this, /dev/shm is left alone (containers often give it 64 MiB)


class RemoteTraceback(Exception):
    """The worker's traceback of an error it raised (the ``__cause__`` of that error)."""

    def __str__(self) -> str:
        return str(self.args[0])


def run_to_file(path: str, fn: Callable[..., Any], *args: Any) -> str:
    """In a worker: ``fn(*args)``, or the error it raised, pickled into ``path``; returns ``path``."""
    try:
        outcome: tuple[bool, Any, str] = (True, fn(*args), "")
    except Exception as err:
        outcome = (False, err, "".join(traceback.format_exception(err)))
    try:
        with open(path, "wb") as file:
            pickle.dump(outcome, file, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:
        with contextlib.suppress(OSError):
            os.unlink(path)
        if outcome[0]:
            raise
        raise outcome[1] from None  # an error that cannot be pickled goes the pool's own way
    return path


def _read(path: str) -> Any:
    """The result pickled in ``path`` (an error pickled there is raised)."""
    with open(path, "rb") as file:
        ok, value, remote_traceback = pickle.load(file)
    if ok:
        return value
    raise value from RemoteTraceback(remote_traceback)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale_folders(base: Path) -> None:
    """Remove the result folders in ``base`` left by occ-ingest processes that were killed."""
    with contextlib.suppress(OSError):
        for entry in base.iterdir():
            pid = entry.name[len(FOLDER_PREFIX) :].split("-", 1)[0]
            if entry.name.startswith(FOLDER_PREFIX) and pid.isdigit() and not _alive(int(pid)):
                shutil.rmtree(entry, ignore_errors=True)


def results_base() -> Path:
    """Where result folders go: ``/dev/shm`` when it exists, is writable and has room, else the
    temporary folder (``TMPDIR``)."""
    try:
        stat = os.statvfs(SHM)
        if stat.f_bavail * stat.f_frsize >= SHM_MIN_FREE and os.access(SHM, os.W_OK | os.X_OK):
            return SHM
    except OSError:
        pass
    return Path(tempfile.gettempdir())


class ResultFolder:
    """The folder one executor's workers write their results in (made at the first task: an
    executor made but never used, e.g. at a module's import in a worker, makes none)."""

    def __init__(self, base: Path | None = None) -> None:
        self._base = base
        self._path: Path | None = None
        self._remove: weakref.finalize[Any, Any] | None = None

    @property
    def path(self) -> Path:
        """The folder (made, and stale ones of killed processes removed, on first use)."""
        if self._path is None:
            base = results_base() if self._base is None else self._base
            remove_stale_folders(base)
            self._path = Path(tempfile.mkdtemp(prefix=f"{FOLDER_PREFIX}{os.getpid()}-", dir=base))
            self._remove = weakref.finalize(self, shutil.rmtree, self._path, ignore_errors=True)
        return self._path

    def submit(self, pool: ProcessPoolExecutor, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        """``fn(*args)`` run by ``pool``, its result handed over through a file of this folder.
        Cancelling the returned future cancels the task."""
        path = str(self.path / f"{uuid.uuid4().hex}.pickle")
        task = pool.submit(run_to_file, path, fn, *args)
        result: Future[Any] = Future()
        # Weakly: a strong reference would make a cycle (task -> hand_over -> result -> task) that
        # keeps every result's arrays alive until the cyclic collector runs, which large arrays
        # do not prompt: the parent's memory would grow with every frame.
        weak_task = weakref.ref(task)

        def cancel_task(done: Future[Any]) -> None:
            running = weak_task()
            if done.cancelled() and running is not None:
                running.cancel()

        result.add_done_callback(cancel_task)

        def hand_over(task: Future[str]) -> None:
            # In the pool's manager thread (where the pool would unpickle a piped result). The file
            # goes before the caller is woken: once it has its result, nothing of the task is left.
            value: Any = None
            error: BaseException | None = None
            if not (task.cancelled() or result.cancelled()):
                error = task.exception()  # the worker died (BrokenProcessPool) or could not write
                if error is None:
                    try:
                        value = _read(path)
                    except BaseException as err:  # the job's own error, or an unreadable file
                        error = err
            with contextlib.suppress(OSError):
                os.unlink(path)
            try:
                if task.cancelled():
                    result.cancel()
                elif error is not None:
                    result.set_exception(error)
                else:
                    result.set_result(value)
            except InvalidStateError:  # the caller cancelled meanwhile
                pass

        task.add_done_callback(hand_over)
        return result

    def close(self) -> None:
        """Remove the folder and every file still in it."""
        if self._remove is not None:
            self._remove()
