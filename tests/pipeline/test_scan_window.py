"""Sources are not thread-safe (a bag's cursor, an open pcap): with the thread executor every read of a
conversion's source, the frames' window and the writer's own (live recorder, kept frames), is one at a
time."""

from __future__ import annotations

import threading
import time

import numpy as np

from occ_ingest.pipeline.voxelize import FrameWorker, StageTimer, VoxelizeConfig
from occ_ingest.scan_source import Scan


class CursorSource:
    """A source whose reads must not overlap (as PointCloud2BagSource's cursor); records overlaps."""

    name = "cursor"

    def __init__(self, n: int = 12) -> None:
        self.n = n
        self.lock = threading.Lock()
        self.reading = self.most_at_once = 0

    def __len__(self) -> int:
        return self.n

    def scan(self, index: int) -> Scan:
        with self.lock:
            self.reading += 1
            self.most_at_once = max(self.most_at_once, self.reading)
        time.sleep(0.01)  # the GIL is released here, as in a file read
        with self.lock:
            self.reading -= 1
        points = np.full((50, 3), 5.0 + index, dtype=np.float32)
        return Scan(points=points, intensity=np.zeros(50, np.float32), labels=None, time_s=0.1 * index)

    def describe(self) -> dict[str, object]:
        return {"kind": "cursor"}


def test_the_writers_reads_wait_for_the_window_and_the_other_way_round() -> None:
    source = CursorSource()
    worker = FrameWorker(source, np.tile(np.eye(4), (source.n, 1, 1)), VoxelizeConfig(poses="file"))
    errors: list[BaseException] = []

    def frames() -> None:
        try:
            for first in range(0, source.n - 3, 2):
                with worker._window.hold(first):
                    for index in range(first, first + 4):
                        worker._window.get(index, StageTimer())
        except BaseException as error:  # handed to the test
            errors.append(error)

    def writer() -> None:
        try:
            for index in range(source.n):
                assert worker.source_scan(index).time_s == 0.1 * index
        except BaseException as error:  # handed to the test
            errors.append(error)

    threads = [
        threading.Thread(target=frames),
        threading.Thread(target=frames),
        threading.Thread(target=writer),
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    assert not errors
    assert source.most_at_once == 1
