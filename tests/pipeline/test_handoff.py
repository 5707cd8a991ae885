"""Process workers hand results over through files: values and errors arrive as returned or raised,
and no file outlives its task, the executor, or a killed process's executor."""

from __future__ import annotations

import gc
import multiprocessing
import os
import signal
import subprocess
import sys
import time
import weakref
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from occ_ingest.errors import InputError, WorkerError
from occ_ingest.execution import handoff
from occ_ingest.execution.handoff import FOLDER_PREFIX, RemoteTraceback, ResultFolder, remove_stale_folders
from occ_ingest.execution.local import MAX_RESTARTS, ProcessExecutor


def grid(n: int) -> np.ndarray:
    return np.full((64, 64, 32), n, dtype=np.uint16)


def refuse(n: int) -> int:
    raise InputError(f"scan {n}: truncated")


def nap(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


@pytest.fixture(scope="module")
def pool() -> ProcessPoolExecutor:
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        yield pool


def test_values_and_errors_arrive_and_no_file_stays(pool: ProcessPoolExecutor, tmp_path: Path) -> None:
    folder = ResultFolder(tmp_path)
    assert folder.path.parent == tmp_path and folder.path.name.startswith(f"{FOLDER_PREFIX}{os.getpid()}-")
    assert np.array_equal(folder.submit(pool, grid, 7).result(), grid(7))
    with pytest.raises(InputError, match="scan 3: truncated") as raised:
        folder.submit(pool, refuse, 3).result()
    assert isinstance(raised.value.__cause__, RemoteTraceback)
    assert "in refuse" in str(raised.value.__cause__)  # the worker's traceback
    assert list(folder.path.iterdir()) == []
    folder.close()
    assert not folder.path.exists()


def test_a_cancelled_task_leaves_no_file(pool: ProcessPoolExecutor, tmp_path: Path) -> None:
    folder = ResultFolder(tmp_path)
    running = folder.submit(pool, nap, 0.5)  # the one worker is busy: the next one is queued
    queued = [folder.submit(pool, grid, n) for n in range(3)]
    assert all(future.cancel() for future in queued[1:])
    abandoned = queued[0]
    abandoned.cancel()  # running or queued: either way its file goes when it ends
    assert running.result() == 0.5
    pool.submit(nap, 0).result()  # every task before it ended
    time.sleep(0.2)  # the manager thread's callbacks
    assert list(folder.path.iterdir()) == []
    folder.close()


def test_folders_of_killed_processes_are_removed(tmp_path: Path) -> None:
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True, check=True
    )
    stale = tmp_path / f"{FOLDER_PREFIX}{int(dead.stdout)}-abc"
    live = tmp_path / f"{FOLDER_PREFIX}{os.getpid()}-def"
    other = tmp_path / "someone-elses"
    for folder in (stale, live, other):
        folder.mkdir()
        (folder / "x.pickle").write_bytes(b"x")
    remove_stale_folders(tmp_path)
    assert not stale.exists() and live.exists() and other.exists()


def test_results_go_to_dev_shm_only_with_room(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(handoff, "SHM", tmp_path / "no-shm")
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(handoff.tempfile, "tempdir", None)
    assert handoff.results_base() == tmp_path


def test_the_process_executor_removes_its_folder() -> None:
    base = handoff.results_base()
    mine = f"{FOLDER_PREFIX}{os.getpid()}-*"
    before = set(base.glob(mine))
    executor = ProcessExecutor(1)
    assert set(base.glob(mine)) == before  # none until a task runs
    assert list(executor.map_ordered(grid, [1, 2]))[1][0, 0, 0] == 2
    path = executor.results.path
    assert path.is_dir() and list(path.iterdir()) == []
    executor.close()
    assert not path.exists()
    assert next(iter(executor.map_ordered(grid, [3])))[0, 0, 0] == 3  # used again after close
    executor.close()
    assert not executor.results.path.exists()


def die(n: int) -> int:
    os.kill(os.getpid(), signal.SIGKILL)
    return n


def test_workers_that_keep_dying_end_in_one_error() -> None:
    """Every pool restart loses its worker again: after MAX_RESTARTS the run ends with the
    project's WorkerError (the CLI's one error line), and no result file is left."""
    executor = ProcessExecutor(1)
    try:
        with pytest.raises(WorkerError, match="a worker process died while computing a frame"):
            list(executor.map_ordered(die, [1, 2]))
        assert executor.restarts == MAX_RESTARTS
        assert list(executor.results.path.iterdir()) == []
    finally:
        executor.close()


def test_results_are_freed_without_the_cyclic_collector() -> None:
    """A result is freed as soon as the caller drops it (no reference cycle through the futures'
    callbacks keeps its arrays until a collection that large arrays never prompt)."""
    executor = ProcessExecutor(1)
    freed: list[weakref.ref[np.ndarray]] = []
    gc.disable()
    try:
        for value in executor.map_ordered(grid, range(6)):
            freed.append(weakref.ref(value))
            del value
        assert [ref() is None for ref in freed] == [True] * 6
    finally:
        gc.enable()
        executor.close()
