"""The LiDAR scan record and the protocol every LiDAR source implements.

A source is a random-access sequence of scans (one module per recording format: a SemanticKITTI/STU
folder, an Ouster pcap or OSF file, a PointCloud2 or raw ``ouster_ros`` bag). The voxelization
pipeline only sees this protocol, so a new recording format is one module and its test.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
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
        point_times: (N,) float64 per-point time offsets in seconds after ``time_s``, or None when the
            source has no per-point time (the odometry adapter converts them for kiss-icp's deskew).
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


@dataclass(frozen=True)
class SourceOptions:
    """Options a source may use when it is opened (each source ignores what it has no use for).

    Attributes:
        topic: bag topic to read (None: the only candidate, else an error listing them).
        meta: Ouster sensor metadata JSON (None: the file beside the recording).
        labels: folder of ``NNNNNN.label`` files for a labelled recording (one per scan).
        sequence: sequence name inside a dataset folder (SemanticKITTI/STU layout).
    """

    topic: str | None = None
    meta: Path | None = None
    labels: Path | None = None
    sequence: str | None = None
