"""Executors: run functions over jobs and yield the results in job order.

The pipeline hands its output frames to ``executor.map_tasks(tasks)``, each task a ``(fn, job)``
pair: the frames of several sequences (each its own ``fn``) stream through one pool side by side.
Results come back in the order of the tasks whatever the order they finish in, so outputs never
depend on the executor. At most ``2 * workers`` tasks are in flight: frames differ in cost (fewer
future scans near the end), and with twice as many started as workers a worker that finishes early
takes the next frame while an older one still runs; the bound also bounds memory (one frame's
window and grids per task). ``map_ordered(fn, jobs)`` is the one-function case.

- ``inline``: in the calling thread, one after the other.
- ``threads``: a thread pool (the kernels release the GIL: numba ``nogil`` loops, numpy I/O).
- ``processes``: a pool of spawned processes; each ``fn`` is pickled once (not per job) and
  unpickled once per worker, which keeps it (and its state, a window of read scans) from job to job
  until a task of another function comes (:class:`LatestFunction`). Results come back through
  files (:mod:`occ_ingest.execution.handoff`), so a worker killed while it hands one over breaks
  the pool (which is restarted) instead of hanging it.
"""

from __future__ import annotations

import abc
import importlib
import multiprocessing
import os
import pickle
import uuid
from collections import deque
from collections.abc import Callable, Generator, Iterable, Mapping, Sequence
from concurrent.futures import BrokenExecutor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from typing import Any, Protocol, TypeVar, runtime_checkable

from occ_ingest.errors import WorkerError
from occ_ingest.execution.handoff import ResultFolder

J = TypeVar("J")
R = TypeVar("R")
T = TypeVar("T")
MAX_AUTO_WORKERS = 8  # each in-flight frame holds its own grids (~50-150 MB)
MAX_RESTARTS = 3  # pools restarted after a worker died, per map_tasks call


class Executor(Protocol):
    """Runs tasks ``(fn, job)`` and yields each ``fn(job)`` in the order of the tasks."""

    name: str

    @property
    def workers(self) -> int:
        """Jobs computed at once (twice as many are in flight)."""
        ...

    def map_tasks(self, tasks: Iterable[tuple[Callable[[J], R], J]]) -> Generator[R, None, None]:
        """``fn(job)`` of every task, in task order (``tasks`` is consumed lazily, as slots free)."""
        ...

    def map_ordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Generator[R, None, None]:
        """``fn(job)`` of every job, in job order."""
        ...

    def close(self) -> None:
        """Release the workers (an executor serves several runs until closed)."""
        ...


@runtime_checkable
class SharedInputs(Protocol):
    """A task function whose jobs share inputs (a frame's window of scans): an executor may load
    each input once, where it likes, and hand every job its inputs (Ray's object store).

    Jobs come in increasing order of their first input, so once a job starts at input i no later
    job needs an input below i."""

    def inputs_of(self, job: Any) -> Sequence[int]:
        """The inputs ``job`` needs, increasing."""
        ...

    def load_input(self, index: int) -> Any:
        """Input ``index`` (read and prepared)."""
        ...

    def run_with(self, job: Any, inputs: Mapping[int, Any]) -> Any:
        """``fn(job)`` from the loaded inputs (``inputs``: at least :meth:`inputs_of` job's)."""
        ...


class _OneFunction(abc.ABC):
    """``map_ordered`` as the one-function case of ``map_tasks``."""

    @abc.abstractmethod
    def map_tasks(self, tasks: Iterable[tuple[Callable[[J], R], J]]) -> Generator[R, None, None]:
        """``fn(job)`` of every task, in task order."""

    def map_ordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Generator[R, None, None]:
        return self.map_tasks((fn, job) for job in jobs)


def available_cores() -> int:
    """CPU cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


class InlineExecutor(_OneFunction):
    """Every job in the calling thread, in order."""

    name = "inline"
    workers = 1

    def map_tasks(self, tasks: Iterable[tuple[Callable[[J], R], J]]) -> Generator[R, None, None]:
        for fn, job in tasks:
            yield fn(job)

    def close(self) -> None:
        """Nothing to release."""


Submit = Callable[[T], "Future[R]"]


def _ordered_window(
    submit: Submit[T, R],
    tasks: Iterable[T],
    workers: int,
    restart: Callable[[], Submit[T, R]] | None = None,
) -> Generator[R, None, None]:
    """Keep ``2 * workers`` tasks submitted; yield their results in submission order.

    ``restart``: when a worker dies (the pool is broken), a new pool's submit; every task not yet
    returned is submitted again, in order (tasks are pure: a rerun gives the same result). After
    :data:`MAX_RESTARTS` restarts the failure is raised."""
    pending: deque[tuple[T, Future[R]]] = deque()
    restarts = 0

    def restart_pool(err: BrokenExecutor) -> None:
        """A new pool, and every task not yet returned submitted to it again, in order."""
        nonlocal submit, restarts
        if restart is None or restarts >= MAX_RESTARTS:
            raise WorkerError(f"a worker process died while computing a frame ({err})") from err
        restarts += 1
        submit = restart()
        for _ in range(len(pending)):
            task, _ = pending.popleft()
            pending.append((task, submit(task)))

    def submit_task(task: T) -> Future[R]:
        # A worker that died between tasks breaks the pool before the next submit.
        try:
            return submit(task)
        except BrokenExecutor as err:
            restart_pool(err)
            return submit(task)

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
        for task in tasks:  # consumed lazily: a task is made only when a slot frees
            pending.append((task, submit_task(task)))
            if len(pending) >= 2 * workers:
                yield next_result()
        while pending:
            yield next_result()
    finally:
        for _, future in pending:
            future.cancel()


class ThreadExecutor(_OneFunction):
    """A pool of ``workers`` threads (one pool per ``map_tasks`` call)."""

    name = "threads"

    def __init__(self, workers: int) -> None:
        self.workers = workers

    def map_tasks(self, tasks: Iterable[tuple[Callable[[J], R], J]]) -> Generator[R, None, None]:
        with ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="occ-ingest") as pool:
            try:
                yield from _ordered_window(lambda task: pool.submit(task[0], task[1]), tasks, self.workers)
            finally:
                pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        """Nothing to release (a pool lives for one map_tasks call)."""


class LatestFunction:
    """In a worker process: the function of the latest key it ran (a sequence's frame function,
    which keeps its window of read scans from job to job). Tasks come sequence after sequence, so a
    task of a new key means every task of the previous one was taken: its state is dropped, and a
    worker holds one window (should an older key's task come after all, it is loaded again)."""

    def __init__(self) -> None:
        self._key: str | None = None
        self._fn: Callable[[Any], Any] | None = None

    def get(self, key: str, load: Callable[[], Callable[[Any], Any]]) -> Callable[[Any], Any]:
        """The function of ``key``; ``load()`` makes it when the latest key was another."""
        if key != self._key or self._fn is None:
            self._fn = None  # the previous sequence's scans go before the next one's are read
            self._fn, self._key = load(), key
        return self._fn


worker_functions = LatestFunction()


def _call(key: str, payload: bytes, job: object) -> object:
    """In a worker process: run ``job`` with the function pickled in ``payload`` (unpickled once
    per worker: a source reopens its recording once, not per job)."""
    return worker_functions.get(key, lambda: pickle.loads(payload))(job)


def preload(modules: tuple[str, ...]) -> None:
    """Import ``modules`` (a worker's warm-up while the caller prepares the first jobs)."""
    for module in modules:
        importlib.import_module(module)


class FunctionKeys:
    """The functions of one ``map_tasks`` call, each under its own key (``payload``: pickled
    once, for executors that ship it)."""

    def __init__(self, payload: Callable[[Callable[[Any], Any]], Any]) -> None:
        self._payload = payload
        self._by_id: dict[int, tuple[str, Any, Callable[[Any], Any]]] = {}

    def __call__(self, fn: Callable[[Any], Any]) -> tuple[str, Any]:
        entry = self._by_id.get(id(fn))
        if entry is None:  # fn is kept in the entry, so its id is not reused by another object
            entry = self._by_id[id(fn)] = (uuid.uuid4().hex, self._payload(fn), fn)
        return entry[0], entry[1]


class ProcessExecutor(_OneFunction):
    """A pool of ``workers`` spawned processes (functions and jobs must be picklable), started on
    construction and kept for every later run until :meth:`close`.

    Spawned rather than forked: the parent may run threads (progress display, numba's OpenMP pool),
    which a fork would copy in an undefined state. ``preload``: modules each worker imports as it
    starts, while the caller prepares the jobs. A worker that dies (killed, out of memory) breaks
    the pool: a new one is started and the unfinished jobs are submitted again. Workers hand their
    results over through files in :attr:`results` (removed on :meth:`close`).
    """

    name = "processes"

    def __init__(self, workers: int, preload: tuple[str, ...] = ()) -> None:
        self.workers = workers
        self.preload = preload
        self.restarts = 0  # pools started again after a worker died
        self.results = ResultFolder()
        self._pool: ProcessPoolExecutor | None = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"))
        if self.preload:
            for _ in range(self.workers):  # on a new pool, each submit starts one more worker
                pool.submit(preload, self.preload)
        return pool

    def map_tasks(self, tasks: Iterable[tuple[Callable[[J], R], J]]) -> Generator[R, None, None]:
        keys = FunctionKeys(lambda fn: pickle.dumps(fn, protocol=pickle.HIGHEST_PROTOCOL))
        if self._pool is None:  # closed, used again
            self._pool, self.results = self._new_pool(), ResultFolder()

        def submit_to(pool: ProcessPoolExecutor) -> Submit[tuple[Callable[[J], R], J], R]:
            return lambda task: self.results.submit(pool, _call, *keys(task[0]), task[1])

        def restart() -> Submit[tuple[Callable[[J], R], J], R]:
            if self._pool is not None:
                self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new_pool()
            self.restarts += 1
            return submit_to(self._pool)

        yield from _ordered_window(submit_to(self._pool), tasks, self.workers, restart=restart)

    def close(self) -> None:
        """Stop the worker processes."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self.results.close()

    def worker_pids(self) -> list[int]:
        """Process ids of this pool's workers (for tests that kill one)."""
        # concurrent.futures keeps them in ``_processes`` (pid -> Process) since Python 3.3.
        processes: dict[int, object] = getattr(self._pool, "_processes", None) or {}
        return list(processes)
