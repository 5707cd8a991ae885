"""The LiDAR scan record and the protocol every LiDAR source implements (and the camera streams
beside the scans: :class:`CameraStream`).

A source is a random-access sequence of scans (one module per recording format: a SemanticKITTI/STU
folder, an Ouster pcap or OSF file, a PointCloud2 or raw ``ouster_ros`` bag). The voxelization
pipeline only sees this protocol, so a new recording format is one module and its test.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, TypeVar, runtime_checkable

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from occ_ingest.calib.camera import CameraModel
    from occ_ingest.calib.kitti import KittiCalib

_S = TypeVar("_S", bound="ClosingSource")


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


class ClosingSource:
    """What every source class inherits: ``with source:`` releases the recording's files at the
    end, and a source left open releases them when it is garbage-collected, without noise."""

    def close(self) -> None:
        """Release the recording's open files (idempotent; a source without any has nothing to do)."""

    def __enter__(self: _S) -> _S:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # At interpreter exit the modules close() needs may already be gone: nothing left to report.
        with contextlib.suppress(Exception):
            self.close()


@runtime_checkable
class ScanSource(Protocol):
    """A recording as a random-access sequence of :class:`Scan`.

    ``name`` is a short label for messages (the file or folder). ``describe()`` returns what the
    manifest records about the input (paths, counts, checksums): a JSON-able dict.
    """

    @property
    def name(self) -> str: ...

    def __len__(self) -> int: ...

    def scan(self, index: int) -> Scan: ...

    def describe(self) -> dict[str, object]: ...


# Optional capabilities: a source implements those its recordings carry; the pipeline tests for
# them with isinstance (each is a separate small protocol, so a source states exactly what it has).


class OpenSource(ScanSource, Protocol):
    """A :class:`ScanSource` holding its recording open, as every source class does
    (:class:`ClosingSource`): ``with source:`` or :meth:`close` releases it."""

    def close(self) -> None: ...

    def __enter__(self) -> OpenSource: ...

    def __exit__(self, *exc: object) -> None: ...


@runtime_checkable
class NamesScans(Protocol):
    """Sources whose scans have their own names (files) for messages."""

    def scan_origin(self, index: int) -> str:
        """The file (or packet range) scan ``index`` was read from."""
        ...


@runtime_checkable
class HasPoses(Protocol):
    """Poses recorded with the scans (e.g. a ``poses.txt``)."""

    def poses(self) -> NDArray[np.float64] | None:
        """(N, 4, 4) ``T_world_lidar`` (world = LiDAR frame of scan 0), one per scan, or None."""
        ...

    def poses_origin(self) -> str:
        """Where the poses are read from (a file path), for messages."""
        ...


@dataclass(frozen=True, eq=False)
class Trajectory:
    """The LiDAR's motion recorded beside the scans (a bag's ``/tf`` from a fixed frame).

    Attributes:
        knots_ns: (K,) int64 strictly increasing stamps of the recorded samples (the scans' clock).
        T_fixed_lidar: (K, 4, 4) the LiDAR's pose in the fixed frame at each knot, metres.
        scan_stamps_ns: (N,) int64 the instant of each scan's pose (its message's ``header.stamp``),
            one per scan.
        origin: where it comes from, for messages and the manifest (``TF odom -> os_sensor``).
    """

    knots_ns: NDArray[np.int64]
    T_fixed_lidar: NDArray[np.float64]
    scan_stamps_ns: NDArray[np.int64]
    origin: str


@runtime_checkable
class HasTrajectory(Protocol):
    """A LiDAR trajectory recorded with the scans (a bag's ``/tf`` odometry)."""

    def trajectory(self, *, required: bool = False) -> Trajectory | None:
        """The trajectory, or None when the recording has none (``required``: raise instead,
        naming what is missing; a frame the user named and that is missing always raises)."""
        ...


@runtime_checkable
class HasCalib(Protocol):
    """A KITTI ``calib.txt`` of the recording."""

    def calib(self) -> KittiCalib | None: ...

    def calib_origin(self) -> str:
        """Where the calibration is read from (a file path), for messages."""
        ...


@runtime_checkable
class HasTimes(Protocol):
    """Scan times known without reading the scans (e.g. a ``times.txt``)."""

    def times(self) -> NDArray[np.float64] | None:
        """(N,) scan start times in seconds, or None."""
        ...


@runtime_checkable
class HasCamera(Protocol):
    """STU front-camera images and the ``camera_config`` folder that calibrates them."""

    def camera_config(self) -> Path | None: ...

    def image(self, index: int) -> Path | None:
        """The raw (distorted) image file of scan ``index``, or None."""
        ...


@dataclass(frozen=True)
class SourceOptions:
    """Options a source may use when it is opened (each source ignores what it has no use for).

    Attributes:
        topic: bag topic to read (None: the only candidate, else an error listing them).
        meta: Ouster sensor metadata JSON (None: the file beside the recording).
        labels: folder of ``NNNNNN.label`` files for a labelled recording (one per scan).
        sequence: sequence name inside a dataset folder (SemanticKITTI/STU layout).
        tf_lidar_frame: a bag's TF frame of the LiDAR (None: its messages' ``header.frame_id``).
        pose_frame: a bag's fixed TF frame its trajectory is read in (None: odom, map or world).
    """

    topic: str | None = None
    meta: Path | None = None
    labels: Path | None = None
    sequence: str | None = None
    tf_lidar_frame: str | None = None
    pose_frame: str | None = None


@runtime_checkable
class CameraStream(Protocol):
    """A camera's stamped frames beside the scans (a bag image topic, an ``image_2/`` folder, STU's
    ``port_a_cam_0``): the pipeline pairs each output frame with one of them.

    ``camera`` holds the intrinsics and distortion of the images as stored (an already rectified
    stream has no distortion and ``rectified`` True); ``frame_id`` is the camera's optical frame
    (z forward, x right, y down) in the recording's TF, or None. ``stamps_ns()`` are the frames'
    capture times, integer nanoseconds on the scans' clock (``Scan.time_s``), increasing.
    """

    @property
    def name(self) -> str: ...

    @property
    def frame_id(self) -> str | None: ...

    @property
    def camera(self) -> CameraModel: ...

    @property
    def rectified(self) -> bool: ...

    def __len__(self) -> int: ...

    def stamps_ns(self) -> NDArray[np.int64]: ...

    def image(self, index: int) -> NDArray[np.uint8]:
        """Frame ``index`` decoded: (H, W, 3) BGR or (H, W) grey, uint8."""
        ...

    def image_origin(self, index: int) -> str:
        """The message (topic, index, stamp) or file of frame ``index``, for messages."""
        ...

    def describe(self) -> dict[str, object]: ...
