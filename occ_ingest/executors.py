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
import uuid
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

    def close(self) -> None:
        """Release the workers (an executor serves several runs until closed)."""
        ...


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

    def close(self) -> None:
        """Nothing to release."""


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

    def restart_pool(err: BrokenExecutor) -> None:
        """A new pool, and every job not yet returned submitted to it again, in order."""
        nonlocal submit, restarts
        if restart is None or restarts >= MAX_RESTARTS:
            raise WorkerError(f"a worker process died while computing a frame ({err})") from err
        restarts += 1
        submit = restart()
        for _ in range(len(pending)):
            job, _ = pending.popleft()
            pending.append((job, submit(job)))

    def submit_job(job: J) -> Future[R]:
        # A worker that died between jobs breaks the pool before the next submit.
        try:
            return submit(job)
        except BrokenExecutor as err:
            restart_pool(err)
            return submit(job)

    def next_result() -> R:
        while True:
            _, future = pending[0]
            try:
                result = future.result()
            except BrokenExecutor as err:
                restart_pool(err)
                continue
            pending.popleft()
            return result

    try:
        for job in jobs:  # consumed lazily: a job is made only when a slot frees
            pending.append((job, submit_job(job)))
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

    def close(self) -> None:
        """Nothing to release (a pool lives for one run)."""


_current: dict[str, Callable[[object], object]] = {}  # in a worker: the frame function of the run


def _call(key: str, fn: Callable[[object], object], job: object) -> object:
    """Run ``job`` with the run's function: the first one this worker received for ``key`` (it
    keeps its state, a window of read scans, from job to job; an earlier run's is dropped)."""
    if key not in _current:
        _current.clear()
        _current[key] = fn
    return _current[key](job)


class ProcessExecutor:
    """A pool of ``workers`` spawned processes (``fn`` and the jobs must be picklable), started on
    first use and kept for every later run (sequence) until :meth:`close`.

    Spawned rather than forked: the parent may run threads (progress display, numba's OpenMP pool),
    which a fork would copy in an undefined state. ``fn`` travels with each job (a frame function is
    paths, poses and the config: small next to the grids that come back); a worker keeps the first
    copy of each run. A worker that dies (killed, out of memory) breaks the pool: a new one is
    started and the unfinished jobs are submitted again.
    """

    name = "processes"

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.restarts = 0  # pools started again after a worker died
        self._pool: ProcessPoolExecutor | None = None

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"))

    def map_ordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Generator[R, None, None]:
        key = uuid.uuid4().hex
        if self._pool is None:
            self._pool = self._new_pool()

        def submit_to(pool: ProcessPoolExecutor) -> Submit[J, R]:
            return lambda job: pool.submit(_call, key, fn, job)  # type: ignore[arg-type]

        def restart() -> Submit[J, R]:
            if self._pool is not None:
                self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new_pool()
            self.restarts += 1
            return submit_to(self._pool)

        yield from _ordered_window(submit_to(self._pool), jobs, self.workers, restart=restart)

    def close(self) -> None:
        """Stop the worker processes."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def worker_pids(self) -> list[int]:
        """Process ids of this pool's workers (for tests that kill one)."""
        # concurrent.futures keeps them in ``_processes`` (pid -> Process) since Python 3.3.
        processes: dict[int, object] = getattr(self._pool, "_processes", None) or {}
        return list(processes)
