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
from concurrent.futures import Executor as _PoolExecutor
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal, Protocol, TypeVar

from occ_ingest.errors import ConfigError

J = TypeVar("J")
R = TypeVar("R")
ExecutorName = Literal["auto", "inline", "threads", "processes"]
EXECUTORS: tuple[ExecutorName, ...] = ("auto", "inline", "threads", "processes")
MAX_AUTO_WORKERS = 8  # each in-flight frame holds its own grids (~50-150 MB)


class Executor(Protocol):
    """Runs ``fn`` over ``jobs`` and yields ``fn(job)`` in the order of ``jobs``."""

    name: str
    workers: int

    def map_ordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Generator[R, None, None]: ...


def available_cores() -> int:
    """CPU cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


@dataclass(frozen=True)
class ExecutionConfig:
    """How the frames of a run are computed (not part of any output's config digest: the bytes
    written do not depend on it).

    Attributes:
        executor: ``inline``, ``threads``, ``processes``, or ``auto`` (threads when more than one
            worker, else inline).
        jobs: workers; None = one per core (at most 8 for ``auto``/``threads``).
    """

    executor: ExecutorName = "auto"
    jobs: int | None = None

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ConfigError(f"executor must be one of {', '.join(EXECUTORS)}, got {self.executor!r}")
        if self.jobs is not None and self.jobs < 1:
            raise ConfigError(f"jobs must be >= 1, got {self.jobs}")


class InlineExecutor:
    """Every job in the calling thread, in order."""

    name = "inline"
    workers = 1

    def map_ordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Generator[R, None, None]:
        for job in jobs:
            yield fn(job)


def _ordered_window(
    pool: _PoolExecutor, submit: Callable[[J], Future[R]], jobs: Iterable[J], workers: int
) -> Generator[R, None, None]:
    """Keep ``2 * workers`` jobs submitted; yield their results in submission order."""
    pending: deque[Future[R]] = deque()
    todo = iter(jobs)  # consumed lazily: a job is made only when a slot frees
    try:
        for job in todo:
            pending.append(submit(job))
            if len(pending) >= 2 * workers:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
    finally:
        for future in pending:
            future.cancel()
        pool.shutdown(wait=True, cancel_futures=True)


class ThreadExecutor:
    """A pool of ``workers`` threads."""

    name = "threads"

    def __init__(self, workers: int) -> None:
        self.workers = workers

    def map_ordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Generator[R, None, None]:
        pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="occ-ingest")
        yield from _ordered_window(pool, lambda job: pool.submit(fn, job), jobs, self.workers)


_installed: dict[str, Callable[[object], object]] = {}


def _install(fn: Callable[[object], object]) -> None:
    """Worker initializer: keep the (unpickled once) job function for this process."""
    _installed["fn"] = fn


def _call_installed(job: object) -> object:
    return _installed["fn"](job)


class ProcessExecutor:
    """A pool of ``workers`` spawned processes (``fn`` and the jobs must be picklable).

    Spawned rather than forked: the parent may run threads (progress display, numba's OpenMP pool),
    which a fork would copy in an undefined state.
    """

    name = "processes"

    def __init__(self, workers: int) -> None:
        self.workers = workers

    def map_ordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Generator[R, None, None]:
        initializer: Callable[..., None] = _install
        pool = ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=initializer,
            initargs=(fn,),
        )

        def submit(job: J) -> Future[R]:
            return pool.submit(_call_installed, job)  # type: ignore[arg-type]

        yield from _ordered_window(pool, submit, jobs, self.workers)


def make_executor(config: ExecutionConfig, n_jobs: int | None = None) -> Executor:
    """The executor of ``config`` (``n_jobs``: how many jobs there are, to not start idle workers)."""
    if config.executor == "inline":
        return InlineExecutor()
    workers = config.jobs or available_cores()
    if config.executor == "auto" and config.jobs is None:
        workers = min(workers, MAX_AUTO_WORKERS)
    if n_jobs is not None:
        workers = max(1, min(workers, n_jobs))
    if config.executor == "processes":
        return ProcessExecutor(workers)
    if config.executor == "auto" and workers == 1:
        return InlineExecutor()
    return ThreadExecutor(workers)
