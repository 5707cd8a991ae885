"""Executors: run a function over jobs and yield the results in job order.

The pipeline hands every output frame to ``executor.map_ordered(fn, jobs)``. Results come back in
the order of ``jobs`` whatever the order they finish in, so outputs never depend on the executor.
At most ``2 * workers`` jobs are in flight: frames differ in cost (fewer future scans near the end),
and with twice as many started as workers a worker that finishes early takes the next frame while
an older one still runs; the bound also bounds memory (one frame's window and grids per job).

- ``inline``: in the calling thread, one after the other.
- ``threads``: a thread pool (the kernels release the GIL: numba ``nogil`` loops, numpy I/O).
- ``processes``: a pool of spawned processes; ``fn`` is pickled once per worker (not per job), so
  a worker keeps its own state (a window of scans) from job to job.
"""

from __future__ import annotations

import multiprocessing
import os
from collections import deque
from collections.abc import Callable, Generator, Iterable
from concurrent.futures import BrokenExecutor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from typing import Protocol, TypeVar

from occ_ingest.errors import WorkerError

J = TypeVar("J")
R = TypeVar("R")
MAX_AUTO_WORKERS = 8  # each in-flight frame holds its own grids (~50-150 MB)
MAX_RESTARTS = 3  # pools restarted after a worker died, per map_ordered call


class Executor(Protocol):
    """Runs ``fn`` over ``jobs`` and yields ``fn(job)`` in the order of ``jobs``."""

    name: str

    @property
    def workers(self) -> int:
        """Jobs computed at once (twice as many are in flight)."""
        ...

    def map_ordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Generator[R, None, None]: ...


def available_cores() -> int:
    """CPU cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


class InlineExecutor:
    """Every job in the calling thread, in order."""

    name = "inline"
    workers = 1

    def map_ordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Generator[R, None, None]:
        for job in jobs:
            yield fn(job)


Submit = Callable[[J], "Future[R]"]


def _ordered_window(
    submit: Submit[J, R],
    jobs: Iterable[J],
    workers: int,
    restart: Callable[[], Submit[J, R]] | None = None,
) -> Generator[R, None, None]:
    """Keep ``2 * workers`` jobs submitted; yield their results in submission order.

    ``restart``: when a worker dies (the pool is broken), a new pool's submit; every job not yet
    returned is submitted again, in order (jobs are pure: a rerun gives the same result). After
    :data:`MAX_RESTARTS` restarts the failure is raised."""
    pending: deque[tuple[J, Future[R]]] = deque()
    restarts = 0

    def next_result() -> R:
        nonlocal submit, restarts
        while True:
            job, future = pending[0]
            try:
                result = future.result()
            except BrokenExecutor as err:
                if restart is None or restarts >= MAX_RESTARTS:
                    raise WorkerError(f"a worker process died while computing a frame ({err})") from err
                restarts += 1
                submit = restart()
                for _ in range(len(pending)):
                    job, _ = pending.popleft()
                    pending.append((job, submit(job)))
                continue
            pending.popleft()
            return result

    try:
        for job in jobs:  # consumed lazily: a job is made only when a slot frees
            pending.append((job, submit(job)))
            if len(pending) >= 2 * workers:
                yield next_result()
        while pending:
            yield next_result()
    finally:
        for _, future in pending:
            future.cancel()


class ThreadExecutor:
    """A pool of ``workers`` threads."""

    name = "threads"

    def __init__(self, workers: int) -> None:
        self.workers = workers

    def map_ordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Generator[R, None, None]:
        with ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="occ-ingest") as pool:
            try:
                yield from _ordered_window(lambda job: pool.submit(fn, job), jobs, self.workers)
            finally:
                pool.shutdown(wait=True, cancel_futures=True)


_installed: dict[str, Callable[[object], object]] = {}


def _install(fn: Callable[[object], object]) -> None:
    """Worker initializer: keep the (unpickled once) job function for this process."""
    _installed["fn"] = fn


def _call_installed(job: object) -> object:
    return _installed["fn"](job)


class ProcessExecutor:
    """A pool of ``workers`` spawned processes (``fn`` and the jobs must be picklable).

    Spawned rather than forked: the parent may run threads (progress display, numba's OpenMP pool),
    which a fork would copy in an undefined state. A worker that dies (killed, out of memory)
    breaks the pool: a new one is started and the unfinished jobs are submitted again.
    """

    name = "processes"

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.restarts = 0  # pools started again after a worker died (all runs of this executor)

    def map_ordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Generator[R, None, None]:
        pools: list[ProcessPoolExecutor] = []

        def start() -> Submit[J, R]:
            if pools:
                pools[-1].shutdown(wait=False, cancel_futures=True)
                self.restarts += 1
            initializer: Callable[..., None] = _install
            pool = ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=initializer,
                initargs=(fn,),
            )
            pools.append(pool)
            return lambda job: pool.submit(_call_installed, job)  # type: ignore[arg-type]

        try:
            yield from _ordered_window(start(), jobs, self.workers, restart=start)
        finally:
            pools[-1].shutdown(wait=True, cancel_futures=True)

    def worker_pids(self) -> list[int]:
        """Process ids of the running workers (for tests that kill one)."""
        return [child.pid for child in multiprocessing.active_children() if child.pid is not None]
