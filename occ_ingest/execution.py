"""Which executor runs a conversion's frames: the options and the factory (``--executor``, ``--jobs``).

The executors themselves: ``occ_ingest.executors`` (inline, threads, processes) and
``occ_ingest.executor_ray`` (the only module that imports Ray, an optional extra).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from occ_ingest.errors import ConfigError
from occ_ingest.executors import (
    MAX_AUTO_WORKERS,
    Executor,
    InlineExecutor,
    ProcessExecutor,
    ThreadExecutor,
    available_cores,
)

ExecutorName = Literal["auto", "inline", "threads", "processes", "ray"]
EXECUTORS: tuple[ExecutorName, ...] = ("auto", "inline", "threads", "processes", "ray")


@dataclass(frozen=True)
class ExecutionConfig:
    """How the frames of a run are computed (not part of any output's config digest: the bytes
    written do not depend on it).

    Attributes:
        executor: ``inline``, ``threads``, ``processes``, ``ray``, or ``auto`` (threads when more
            than one worker, else inline).
        jobs: workers; None = one per core (at most 8 for ``auto``/``threads``; ray: the frames in
            flight are twice the cluster's CPUs).
        address: ray only: the cluster (``auto``, ``ray://host:10001``); None starts a local Ray.
    """

    executor: ExecutorName = "auto"
    jobs: int | None = None
    address: str | None = None

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ConfigError(f"executor must be one of {', '.join(EXECUTORS)}, got {self.executor!r}")
        if self.jobs is not None and self.jobs < 1:
            raise ConfigError(f"jobs must be >= 1, got {self.jobs}")
        if self.address is not None and self.executor != "ray":
            raise ConfigError(f"address is for the ray executor, not {self.executor}")


def make_executor(
    config: ExecutionConfig, n_jobs: int | None = None, preload: tuple[str, ...] = ()
) -> Executor:
    """The executor of ``config`` (``n_jobs``: how many jobs there are, to not start idle workers;
    ``preload``: modules process and Ray workers import as they start, while the caller prepares
    the jobs: the workers are started now)."""
    if config.executor == "inline":
        return InlineExecutor()
    if config.executor == "ray":
        from occ_ingest.executor_ray import RayExecutor

        return RayExecutor(config.jobs, config.address, preload)
    workers = config.jobs or available_cores()
    if config.executor == "auto" and config.jobs is None:
        workers = min(workers, MAX_AUTO_WORKERS)
    if n_jobs is not None:
        workers = max(1, min(workers, n_jobs))
    if config.executor == "processes":
        return ProcessExecutor(workers, preload)
    if config.executor == "auto" and workers == 1:
        return InlineExecutor()
    return ThreadExecutor(workers)
