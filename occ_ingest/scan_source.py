"""The LiDAR scan record and the protocol every LiDAR source implements.

A source is a random-access sequence of scans (one module per recording format: a SemanticKITTI/STU
folder, an Ouster pcap or OSF file, a PointCloud2 or raw ``ouster_ros`` bag). The voxelization
pipeline only sees this protocol, so a new recording format is one module and its test.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, eq=False)
class Scan:
    """One LiDAR sweep in its own sensor frame.

    Attributes:
        points: (N, 3) float32 x, y, z in metres, LiDAR frame (x forward, y left, z up). May hold
            NaN/inf rows; the pipeline drops and counts them.
        intensity: (N,) float32, the source's documented scale (STU/KITTI: reflectivity / 255).
        labels: (N,) uint16 raw semantic ids, or None for an unlabelled recording.
        time_s: start time of the sweep in seconds (sensor or recording clock).
        point_times: (N,) float64 per-point time offsets in [0, 1] of the sweep (kiss-icp's deskew
            convention), or None when the source has no per-point time.
    """

    points: NDArray[np.float32]
    intensity: NDArray[np.float32]
    labels: NDArray[np.uint16] | None
    time_s: float
    point_times: NDArray[np.float64] | None = None

    def __len__(self) -> int:
        return int(self.points.shape[0])


@runtime_checkable
class ScanSource(Protocol):
    """A recording as a random-access sequence of :class:`Scan`.

    ``name`` is a short label for messages (the file or folder). ``describe()`` returns what the
    manifest records about the input (paths, counts, checksums): a JSON-able dict.
    """

    name: str

    def __len__(self) -> int: ...

    def scan(self, index: int) -> Scan: ...

    def describe(self) -> dict[str, object]: ...
