"""The Ray executor: each output frame a Ray task, on a local Ray or a cluster.

The only module that imports ``ray`` (an optional extra: ``pip install "occ-ingest[ray]"``). The
frame function (source paths, poses, config) goes to the object store once; each Ray worker process
fetches it on its first task and keeps it (with its window of read scans) for the run's later tasks,
so a worker reads the scans of its frames from the paths it is given (a shared filesystem on a
cluster). Tasks are retried when their worker dies (``max_retries``): a lost node costs its frames
only; results come back in frame order and are written by the caller.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Generator, Iterable
from concurrent.futures import Future
from pathlib import Path
from typing import Any, TypeVar

from occ_ingest.errors import DependencyError
from occ_ingest.executors import _ordered_window

J = TypeVar("J")
R = TypeVar("R")
TASK_RETRIES = 3
INSTALL_HINT = 'the ray executor needs Ray: pip install "occ-ingest[ray]"'

_current: dict[str, Any] = {}  # in a Ray worker: the frame function of the run in progress, by run key


def _ray() -> Any:
    try:
        import ray
    except ImportError as err:
        raise DependencyError(INSTALL_HINT) from err
    return ray


def _call(key: str, fn_holder: list[Any], job: Any) -> Any:
    """Run ``job`` with the run's frame function (fetched once per worker process and run)."""
    if key not in _current:
        _current.clear()  # the previous run's function and scans
        _current[key] = _ray().get(fn_holder[0])
    return _current[key](job)


class RayExecutor:
    """Frames as Ray tasks (``workers``: None = twice the cluster's CPUs in flight)."""

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        self.address = address
        self._workers = workers
        self.ray = _ray()

    @property
    def workers(self) -> int:
        if self._workers is not None:
            return self._workers
        self._connect()
        return max(1, int(self.ray.cluster_resources().get("CPU", 1)))

    def _connect(self) -> None:
        if self.ray.is_initialized():
            return
        if self.address is None:  # a local Ray: its workers import this very copy of the package
            package_root = str(Path(__file__).resolve().parents[1])
            local = {"num_cpus": self._workers, "runtime_env": {"env_vars": {"PYTHONPATH": package_root}}}
        else:  # a cluster: occ-ingest is installed on every node
            local = {}
        self.ray.init(address=self.address, include_dashboard=False, log_to_driver=False, **local)

    def map_ordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Generator[R, None, None]:
        self._connect()
        remote = self.ray.remote(num_cpus=1, max_retries=TASK_RETRIES)(_call)
        key, holder = uuid.uuid4().hex, [self.ray.put(fn)]  # in a list: passed as a reference

        def submit(job: J) -> Future[R]:
            future: Future[R] = remote.remote(key, holder, job).future()
            return future

        try:
            yield from _ordered_window(submit, jobs, self.workers)
        except self.ray.exceptions.RayTaskError as err:  # the task's own error, not Ray's wrapper
            cause = err.cause
            if isinstance(cause, Exception):
                raise cause from None
            raise

    def close(self) -> None:
        """Nothing to release: Ray stays up for later runs (``ray.shutdown()`` stops a local one)."""
