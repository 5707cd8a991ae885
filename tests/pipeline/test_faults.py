"""A worker process killed during a run: the pool is restarted, its frames are computed again, and
the output is byte-identical to an undisturbed run's; no partial file is left."""

from __future__ import annotations

import dataclasses
import os
import signal
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import pytest

from occ_ingest.converters.lidar.folder import open_sequence
from occ_ingest.execution.local import InlineExecutor, ProcessExecutor
from occ_ingest.grid import SEMANTIC_KITTI_GRID
from occ_ingest.pipeline.batch import convert_sequence
from occ_ingest.pipeline.voxelize import VoxelizeResult
from tests.pipeline import dying_worker
from tests.stu.test_resume import CONFIG, N_SCANS, make_sequence, no_temporary_files

T = TypeVar("T")

# The full grid, so that a frame takes long enough (~0.3 s of visibility) for the kill to land while
# workers compute (with the small grid the other worker could finish every job first: no restart).
FULL_GRID = dataclasses.replace(CONFIG, grid=SEMANTIC_KITTI_GRID)


def within(seconds: float, executor: ProcessExecutor, call: Callable[[], T]) -> T:
    """``call()``, failed (its workers killed) when it has not returned after ``seconds``: a hang."""
    result: list[T] = []
    thread = threading.Thread(target=lambda: result.append(call()), daemon=True)
    thread.start()
    thread.join(seconds)
    if thread.is_alive():
        for pid in executor.worker_pids():
            os.kill(pid, signal.SIGKILL)
        pytest.fail(f"the run hung (still running after {seconds} s)")
    assert result, "the run failed (see the thread's exception above)"
    return result[0]


def assert_same_frames(tmp_path: Path) -> None:
    calm = sorted(p.relative_to(tmp_path / "calm") for p in (tmp_path / "calm").rglob("*") if p.is_file())
    for relative in calm:
        if relative.name != "manifest.json":
            assert (tmp_path / "killed" / relative).read_bytes() == (
                tmp_path / "calm" / relative
            ).read_bytes()
    no_temporary_files(tmp_path / "killed")


def calm_run(tmp_path: Path) -> None:
    make_sequence(tmp_path / "in")
    convert_sequence(open_sequence(tmp_path / "in", "5"), tmp_path / "calm", FULL_GRID, InlineExecutor())


def test_a_killed_worker_loses_only_its_frame(tmp_path: Path) -> None:
    calm_run(tmp_path)
    source = open_sequence(tmp_path / "in", "5")
    executor = ProcessExecutor(2)
    killed: list[int] = []

    def kill_a_worker(stage: str, done: int, total: int) -> None:
        # After the first frame is written, frames 1-3 are in flight and 4-5 not yet submitted.
        if stage == "voxelize" and done == 1 and not killed:
            pids = executor.worker_pids()
            assert pids, "no worker process to kill"
            os.kill(pids[0], signal.SIGKILL)
            killed.append(pids[0])

    def run() -> VoxelizeResult:
        return convert_sequence(source, tmp_path / "killed", FULL_GRID, executor, progress=kill_a_worker)

    result = within(300, executor, run)
    assert killed and executor.restarts == 1 and result.written == N_SCANS
    assert_same_frames(tmp_path)
    assert list(executor.results.path.iterdir()) == []
    executor.close()
    assert not executor.results.path.exists()


@pytest.mark.parametrize("moment", ["file", "pipe"])
def test_a_worker_killed_while_it_hands_its_result_over(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, moment: str
) -> None:
    """The OOM kill that hung the pool when results went through its pipe (10 MB of grids, the
    pipe's lock held by the dead worker): now the pool breaks, is restarted, and nothing is left."""
    calm_run(tmp_path)
    source = open_sequence(tmp_path / "in", "5")
    monkeypatch.setenv(dying_worker.ENV, f"{tmp_path / 'died'}:{moment}")
    executor = ProcessExecutor(2, preload=(dying_worker.__name__,))
    try:
        result = within(
            300, executor, lambda: convert_sequence(source, tmp_path / "killed", FULL_GRID, executor)
        )
        assert (tmp_path / "died").exists() and executor.restarts == 1 and result.written == N_SCANS
        assert_same_frames(tmp_path)
        assert list(executor.results.path.iterdir()) == []  # the half-written file too
    finally:
        executor.close()
    assert not executor.results.path.exists()
