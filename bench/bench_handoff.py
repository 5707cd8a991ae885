"""Benchmark of handing a full frame's result from a process worker to the parent: through
concurrent.futures' result pipe (the design before issue 28: it can hang when the worker is killed
during the send) or through a file (``occ_ingest.execution.handoff``, what ``ProcessExecutor`` does).

The result is a ``FrameOutcome`` with the grids of the SemanticKITTI grid (256 x 256 x 32: occupancy,
labels, invalid and occluded, 10 MiB), made once per worker and returned by every job (so the
figures are the handover's alone). ``--jobs`` results per design through one 2-worker spawned pool,
the designs interleaved ``--repeat`` times; per design, the medians of wall seconds per result and
of CPU seconds per result (parent + workers, from /proc via psutil).

``--no-shm``: the files in the temporary folder (what happens where /dev/shm is missing or small).

Usage: python bench/bench_handoff.py [--jobs 40] [--repeat 5] [--no-shm]
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing
import os
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import psutil

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from occ_ingest.execution.handoff import ResultFolder  # noqa: E402
from occ_ingest.grid import SEMANTIC_KITTI_GRID  # noqa: E402
from occ_ingest.pipeline.voxelize import FrameOutcome  # noqa: E402


@functools.cache
def made_frame() -> FrameOutcome:
    """A full-grid outcome (made once per worker)."""
    shape = SEMANTIC_KITTI_GRID.dims
    rng = np.random.default_rng(0)
    return FrameOutcome(
        frame=0,
        grids=(
            rng.random(shape) < 0.1,
            rng.integers(0, 20, shape, dtype=np.uint16),
            rng.random(shape) < 0.5,
            rng.random(shape) < 0.3,
        ),
        points=120_000,
        nonfinite={},
        seconds={},
    )


def full_frame(job: int) -> FrameOutcome:
    """The same full-grid outcome for every job."""
    return made_frame()


def cpu_seconds(pool: ProcessPoolExecutor) -> float:
    procs = [psutil.Process()] + [psutil.Process(pid) for pid in getattr(pool, "_processes", {})]
    return sum(sum(p.cpu_times()[:2]) for p in procs)


def run(pool: ProcessPoolExecutor, folder: ResultFolder | None, jobs: int) -> tuple[float, float]:
    cpu, start = cpu_seconds(pool), time.perf_counter()
    futures = [
        pool.submit(full_frame, j) if folder is None else folder.submit(pool, full_frame, j)
        for j in range(jobs)
    ]
    for future in futures:
        assert future.result().grids is not None
    return (time.perf_counter() - start) / jobs, (cpu_seconds(pool) - cpu) / jobs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=40)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--no-shm", action="store_true", help="files in the temporary folder")
    args = parser.parse_args()
    folder = ResultFolder(Path(tempfile.gettempdir()) if args.no_shm else None)
    print(f"load {os.getloadavg()[0]:.1f}; results folder {folder.path.parent}")
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        run(pool, None, 4)  # start the workers, make their outcome
        run(pool, folder, 4)
        figures: dict[str, list[tuple[float, float]]] = {"pipe": [], "file": []}
        for r in range(args.repeat):
            for name in ("pipe", "file") if r % 2 == 0 else ("file", "pipe"):
                figures[name].append(run(pool, folder if name == "file" else None, args.jobs))
    leftovers = list(folder.path.iterdir())
    folder.close()
    for name, runs in figures.items():
        wall = statistics.median(w for w, _ in runs) * 1e3
        cpu = statistics.median(c for _, c in runs) * 1e3
        print(f"{name}: {wall:.1f} ms wall, {cpu:.1f} ms CPU per full-frame result")
    print(f"files left in the results folder: {len(leftovers)}; load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
