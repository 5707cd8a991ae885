"""LiDAR scans -> VAA-STU / SemanticKITTI scene-completion voxels: source -> plan -> executor -> sink.

Any :class:`ScanSource` (``occ_ingest.converters.lidar.registry``) is voxelized into a :class:`VaaStuLayout`
(``OUT/<seq>/voxels``, ``OUT/labels/<seq>``, calib, poses, images, manifest; see docs/tutorials/stu.md).
Behaviour follows jbehley/voxelizer's ``gen_data`` with its release config unless an option says
otherwise.

- :func:`plan` (pure): the output frames, each with its window of scans, and which frames an
  earlier run already wrote completely.
- :func:`compute` (pure): one frame's grids from its gated scans and the poses.
- :class:`FrameWorker`: what an executor runs per frame (reads and gates the window's scans,
  keeping a sliding window of them from frame to frame, then :func:`compute`).
- :class:`SequenceRun`: the named steps of one sequence's conversion; the executor
  (``occ_ingest.execution.local``) decides where frames are computed, the results come back in frame
  order and are written here, so the bytes written never depend on it. :func:`run` converts one
  sequence, :func:`run_sequences` several through one executor, their frames side by side.

``occ_ingest.pipeline.batch`` adds what a caller needs around it (the output lock, stale
temporaries, the Rerun recorder, several sequences with failure isolation).
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal, TypeVar

import numpy as np
from numpy.typing import NDArray

from occ_ingest.calib.kitti import KittiCalib, write_calib
from occ_ingest.dataset.vaa_stu import FrameGrids, VaaStuLayout
from occ_ingest.errors import ConfigError, FormatError, InputError, OccIngestError
from occ_ingest.execution import heap
from occ_ingest.execution.local import Executor
from occ_ingest.formats.poses import write_poses
from occ_ingest.formats.times import write_times
from occ_ingest.grid import SEMANTIC_KITTI_GRID, VoxelGridSpec
from occ_ingest.io import atomic, imagecodec
from occ_ingest.io.manifest import config_digest, read_manifest, write_manifest
from occ_ingest.kernel.aggregation import ScanFilter, VoxelVote
from occ_ingest.kernel.boxes import BoxLabeller, BoxLabelling, BoxReport, box_report
from occ_ingest.kernel.labelmap import load_label_map
from occ_ingest.kernel.odometry import LidarOdometry, OdometryConfig, PoseJump, deskew, implausible_steps
from occ_ingest.kernel.visibility import VISIBILITY_MODES, VisibilityMode, occluded_and_invalid
from occ_ingest.scan_source import (
    HasCalib,
    HasCamera,
    HasPoses,
    HasTimes,
    HasTrajectory,
    NamesScans,
    Scan,
    ScanSource,
    Trajectory,
)

if TYPE_CHECKING:
    from occ_ingest.pipeline.cameras import CameraRun
    from occ_ingest.view.viewer import RerunRecorder

T = TypeVar("T")
ANOMALY_RAW_ID = 2
OCCUPIED_RAW_ID = 1
"""Raw id of every point of an unlabelled recording: each point counts as occupied (the ``geometry``
label map's class 1), so its ``.bin``, ``.label`` and targets hold the scene's geometry."""
LABELLED_MAP, UNLABELLED_MAP = "occood", "geometry"
PoseSource = Literal["auto", "kiss-icp", "file", "tf"]
POSE_SOURCES = ("auto", "kiss-icp", "file", "tf")
BinOccupancy = Literal["label", "any"]
ProgressCallback = Callable[[str, int, int], None]


@dataclass(frozen=True, kw_only=True)
class VoxelizeConfig:
    """Resolved voxelization options (defaults: the reference release config; ``occ-ingest stu``).

    A :class:`ConfigError` names the field first (``stride must be ...``); the CLI names its option.

    Attributes:
        future: scans after the current one aggregated into each frame (reference: 70).
        stride: an output frame every ``stride`` scans (reference: 5).
        scan_filter: per-scan range gate and ego box.
        poses: ``file`` (the source's recorded poses), ``tf`` (a bag's ``/tf`` trajectory of the
            LiDAR from a fixed frame, at the scan stamps), ``kiss-icp``, or ``auto`` (file when the
            source has poses, else tf when its TF has a trajectory of the LiDAR, else kiss-icp).
        odometry: kiss-icp settings. ``odometry.deskew`` (default on, as ``occ-ingest voxelize``)
            deskews scans that carry per-point times: with kiss-icp poses, kiss-icp estimates each
            scan's pose at its last point and the points are moved into that pose's frame with its
            motion (:class:`KissIcpDeskew`); with recorded poses (file, tf) each point is moved
            along the recorded trajectory into the frame of its scan's pose (:class:`TrajectoryDeskew`).
        frames: (start, end) scan-index range of the output frames, end exclusive (None: to the
            last scan); None = all.
        label_map: built-in name or YAML path for the ``*_1_X.npy`` targets; None: ``occood`` for a
            labelled recording, ``geometry`` (0 empty, 1 occupied, 2 anomaly) for an unlabelled one.
        camera: STU camera for calib.txt and images.
        visibility: ``reference`` (gen_data's walk cache) or ``exact`` (every voxel walked).
        bin_occupancy: ``label`` (reference: a voxel of ``.bin`` is set when its majority label of
            the current scan is non-zero) or ``any`` (set when it holds any point).
        grid: voxel grid geometry.
        boxes: label boxes applied to every scan before it is gated (``--boxes``): points inside
            take the box's class, the others keep their label (inlier when the source has none).
    """

    future: int = 70
    stride: int = 5
    scan_filter: ScanFilter = field(default_factory=ScanFilter)
    poses: PoseSource = "auto"
    # Deskewing on, as `occ-ingest voxelize` (stu passes deskew=False; its scans carry no point times).
    odometry: OdometryConfig = field(default_factory=lambda: OdometryConfig(deskew=True))
    frames: tuple[int, int | None] | None = None
    label_map: str | None = None
    camera: str = "port_a_camera_0"
    visibility: VisibilityMode = "reference"
    bin_occupancy: BinOccupancy = "label"
    grid: VoxelGridSpec = SEMANTIC_KITTI_GRID
    boxes: BoxLabelling | None = None

    def __post_init__(self) -> None:
        if self.future < 0:
            raise ConfigError(f"future must be >= 0, got {self.future}")
        if self.stride < 1:
            raise ConfigError(f"stride must be >= 1, got {self.stride}")
        if self.poses not in POSE_SOURCES:
            raise ConfigError(f"poses must be kiss-icp, file or tf, got {self.poses!r}")
        if self.visibility not in VISIBILITY_MODES:
            raise ConfigError(f"visibility must be one of {', '.join(VISIBILITY_MODES)}")
        if self.bin_occupancy not in ("label", "any"):
            raise ConfigError(f"bin_occupancy must be label or any, got {self.bin_occupancy!r}")
        if self.frames is not None:
            start, end = self.frames
            if start < 0 or (end is not None and end <= start):
                raise ConfigError(f"frames must be START:END with 0 <= START < END, got {self.frames}")


@dataclass(frozen=True)
class FrameJob:
    """One output frame: its scan index, the scans aggregated into it, and whether an earlier run
    already wrote it completely (``kept``: nothing to compute)."""

    frame: int
    window: tuple[int, ...]
    kept: bool = False


@dataclass
class FrameStats:
    """Per output frame statistics written to the manifest."""

    frame: int
    scans: int
    points: int
    occupied: int
    anomaly: int
    invalid: int
    skipped: bool = False


@dataclass
class VoxelizeResult:
    """What a conversion did (``seconds``: CPU time per stage, summed over workers)."""

    out_dir: Path
    frames: list[FrameStats]
    written: int
    reused: int
    skipped_unlabelled: list[int]
    pose_jumps: list[PoseJump]
    nonfinite_points: int
    notes: list[str]
    seconds: dict[str, float] = field(default_factory=dict)
    box_warnings: list[str] = field(default_factory=list)  # boxes in view of scans without points


class StageTimer:
    """Accumulated wall time per named stage (``with timer("visibility"): ...``)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - start

    def add(self, seconds: Mapping[str, float]) -> None:
        """Add another timer's seconds (a frame computed by a worker)."""
        for stage, value in seconds.items():
            self.seconds[stage] = self.seconds.get(stage, 0.0) + value


def output_frames(n_scans: int, stride: int, frames: tuple[int, int | None] | None) -> list[int]:
    """Output frame numbers: every ``stride``-th scan from 0 (the last one the stride reaches too)."""
    start, end = frames if frames is not None else (0, None)
    stop = n_scans if end is None else min(end, n_scans)
    return [t for t in range(0, n_scans, stride) if start <= t < stop]


def window_of(frame: int, n_scans: int, future: int) -> tuple[int, ...]:
    """Scan indices aggregated into ``frame``: t, then its future scans (up to the last scan)."""
    return (frame, *range(frame + 1, min(n_scans, frame + future + 1)))


def plan(source: ScanSource, config: VoxelizeConfig, kept: Collection[int] = ()) -> list[FrameJob]:
    """The output frames of ``source`` (``kept``: frames an earlier run wrote completely)."""
    n_scans = len(source)
    frames = output_frames(n_scans, config.stride, config.frames)
    if not frames:
        first, last = config.frames or (0, None)
        raise ConfigError(
            f"frames {first}:{'' if last is None else last} selects no output frame of {n_scans} scans "
            f"(stride {config.stride})"
        )
    return [FrameJob(f, window_of(f, n_scans, config.future), f in kept) for f in frames]


@dataclass
class GatedScan:
    """A scan as the vote reads it: gated points and their raw ids as indices into the distinct ids."""

    xyz_rows: NDArray[np.float32]  # (3, M) gated points, LiDAR frame, rows x, y, z (the vote's layout)
    label_values: NDArray[np.int64]  # (L,) distinct raw semantic ids of the gated points, sorted
    label_index: (
        NDArray[np.int8] | NDArray[np.int16] | NDArray[np.int32]
    )  # (M,) index of each point's raw id in label_values
    n_raw: int
    nonfinite: int  # NaN/inf points dropped
    has_labels: bool  # the source gives labels (else every point has OCCUPIED_RAW_ID)
    labelled: bool  # any raw point with a label > 0 (the reference's frame test)
    box_points: dict[int, int] = field(default_factory=dict)  # box index -> points it labelled


def finite_rows(points: NDArray[np.floating]) -> NDArray[np.bool_]:
    """(N,) rows of an (N, >=3) scan whose x, y and z are finite (column by column:
    ``np.isfinite(points[:, :3]).all(axis=1)`` on the strided view is ~10x slower)."""
    return np.isfinite(points[:, 0]) & np.isfinite(points[:, 1]) & np.isfinite(points[:, 2])


def scan_origin(source: ScanSource, index: int) -> str:
    """The file (or recording and index) of scan ``index``, for messages."""
    return source.scan_origin(index) if isinstance(source, NamesScans) else f"{source.name} scan {index}"


def deskewed_points(scan: Scan, motion: NDArray[np.float64], origin: str) -> NDArray[np.float32]:
    """(N, 3) points of ``scan`` moved into the LiDAR frame at its last point, as kiss-icp deskewed
    it with ``motion`` (its frame-to-frame motion, (4, 4)); non-finite rows stay as they are."""
    if scan.point_times is None:
        raise InputError(f"{origin}: no per-point times to deskew the scan with")
    finite = finite_rows(scan.points)
    moved = scan.points.copy()
    # deskew() normalises the times over the points it gets: the finite ones, as kiss-icp got them.
    moved[finite] = deskew(scan.points[finite], scan.point_times[finite], motion)
    return moved


@dataclass(frozen=True, eq=False)
class KissIcpDeskew:
    """Scans deskewed as kiss-icp deskewed them: into the LiDAR frame at the last point, with the
    frame-to-frame motion (N, 4, 4) kiss-icp used for each (:func:`deskewed_points`)."""

    motions: NDArray[np.float64]

    def points(self, index: int, scan: Scan, origin: str) -> NDArray[np.float32]:
        return deskewed_points(scan, self.motions[index], origin)


@dataclass(frozen=True, eq=False)
class TrajectoryDeskew:
    """Scans deskewed along a recorded trajectory: each point, measured at its own time
    (``time_s`` + its ``point_times``), is moved into the LiDAR frame at its scan's pose instant
    (:func:`occ_ingest.kernel.se3.deskew_along`).

    Attributes:
        knots_ns: (K,) strictly increasing stamps of the trajectory's samples.
        poses: (K, 4, 4) ``T_world_lidar`` at the knots (world = scan 0, as the run's poses).
        scan_stamps_ns: (N,) the instant of each scan's pose.
    """

    knots_ns: NDArray[np.int64]
    poses: NDArray[np.float64]
    scan_stamps_ns: NDArray[np.int64]

    def points(self, index: int, scan: Scan, origin: str) -> NDArray[np.float32]:
        from occ_ingest.kernel.se3 import deskew_along

        if scan.point_times is None:
            raise InputError(f"{origin}: no per-point times to deskew the scan with (scan 0 has them)")
        stamp = int(self.scan_stamps_ns[index])
        finite = finite_rows(scan.points)
        since_stamp = (scan.time_s - stamp * 1e-9) + scan.point_times[finite]
        point_stamps = stamp + np.round(since_stamp * 1e9).astype(np.int64)
        moved = scan.points.copy()
        moved[finite] = deskew_along(scan.points[finite], point_stamps, self.knots_ns, self.poses, stamp)
        return moved


ScanDeskew = KissIcpDeskew | TrajectoryDeskew


def gate_scan(
    scan: Scan,
    scan_filter: ScanFilter,
    origin: str,
    motion: NDArray[np.float64] | None = None,
    deskewed: NDArray[np.float32] | None = None,
) -> GatedScan:
    """Drop non-finite points and those the range gate and ego box reject; index the raw ids.

    ``motion``: the kept points are taken deskewed with kiss-icp's motion (:func:`deskewed_points`);
    ``deskewed``: the kept points are taken from these (N, 3) (e.g. :class:`TrajectoryDeskew`'s).
    The gates apply to the raw points, where the ego vehicle stays inside its box.
    """
    xyz = scan.points
    n_raw = len(scan)
    # An unlabelled recording: every point is occupied (raw id 1), so its grids are not empty.
    labels = scan.labels if scan.labels is not None else np.full(n_raw, OCCUPIED_RAW_ID, dtype=np.uint16)
    n_finite = int(np.count_nonzero(finite_rows(xyz)))
    if n_finite == 0:
        raise InputError(f"{origin}: no finite points")
    keep = scan_filter.keep(xyz)  # non-finite rows fail the gates
    if motion is not None:
        xyz = deskewed_points(scan, motion, origin)
    elif deskewed is not None:
        xyz = deskewed
    kept_labels = labels[keep]
    # The distinct raw ids and each point's index among them (np.unique without its sort).
    values = np.flatnonzero(np.bincount(kept_labels))
    index_of = np.zeros(
        values[-1] + 1 if values.size else 0,
        dtype=np.int8 if values.size < 128 else np.int16 if values.size < 32768 else np.int32,
    )
    index_of[values] = np.arange(values.size)
    return GatedScan(
        xyz_rows=np.stack([np.compress(keep, xyz[:, axis]) for axis in range(3)]),
        label_values=values.astype(np.int64),
        label_index=index_of[kept_labels],
        n_raw=n_raw,
        nonfinite=n_raw - n_finite,
        has_labels=scan.labels is not None,
        labelled=bool(np.any(labels > 0)),
    )


def compute(
    job: FrameJob,
    scans: Mapping[int, GatedScan],
    poses: NDArray[np.float64],
    config: VoxelizeConfig,
    timer: StageTimer | None = None,
    T_world_frame: NDArray[np.float64] | None = None,
) -> FrameGrids:
    """Voxel grids of one output frame.

    Args:
        job: the frame t and its window (t, then the future scans; the reference's last frame
            holds t alone: its future list is t itself).
        scans: gated scans of (at least) the window, by scan index.
        poses: (N, 4, 4) LiDAR poses, world = scan 0.
        T_world_frame: (4, 4) the pose the grid is built in (a camera's instant: the current
            scan is moved into it too); None: scan t's pose.

    Returns:
        ``.bin`` (X, Y, Z) bool of the current scan, ``.label`` majority raw ids, ``.occluded`` and
        ``.invalid`` bool grids.
    """
    grid = config.grid
    timer = timer or StageTimer()
    frame, window = job.frame, job.window
    T_frame_world = np.linalg.inv(poses[frame] if T_world_frame is None else T_world_frame)
    T_frame_current = np.eye(4) if T_world_frame is None else T_frame_world @ poses[frame]
    current = scans[frame]
    with timer("aggregate"):
        current_vote = VoxelVote(grid, current.label_values)
        current_vote.add(current.xyz_rows, current.label_values, current.label_index, T_frame_current)
        current_occupied, current_labels = current_vote.result()
        bin_grid = current_labels != 0 if config.bin_occupancy == "label" else current_occupied
        del current_vote
        aggregated = VoxelVote(grid, np.unique(np.concatenate([scans[s].label_values for s in window])))
        for scan_index in window:
            scan = scans[scan_index]
            aggregated.add(
                scan.xyz_rows, scan.label_values, scan.label_index, T_frame_world @ poses[scan_index]
            )
        occupied, labels = aggregated.result()
        del aggregated  # its label counts (X, Y, Z, L) are not needed during visibility
        future = window[1:] or (frame,)
        origins = np.stack([(T_frame_world @ poses[s])[:3, 3] for s in (frame, *future)])
    with timer("visibility"):
        occluded, invalid = occluded_and_invalid(occupied, origins, grid, mode=config.visibility)
    return bin_grid, labels, occluded, invalid


class ScanWindow:
    """Gated scans of the frames in progress: each scan is read and gated once per process.

    Thread-safe (the thread executor shares one). Frames start in increasing order, so once no
    frame in progress starts below scan k, no later one needs k: it is dropped. ``read(k)``: scan
    k read and gated.
    """

    def __init__(self, read: Callable[[int], GatedScan]) -> None:
        self.read = read
        self._lock = threading.Lock()
        self._scans: dict[int, GatedScan] = {}
        self._active: list[int] = []
        self._highest_started = -1

    @contextlib.contextmanager
    def exclusive(self) -> Iterator[None]:
        """No scan is read while this is held (a source keeps a cursor or an open file: it is not
        thread-safe, and the window reads under the same lock)."""
        with self._lock:
            yield

    def get(self, index: int, timer: StageTimer) -> GatedScan:
        with self._lock:
            if index not in self._scans:
                with timer("read"):
                    self._scans[index] = self.read(index)
            return self._scans[index]

    @contextlib.contextmanager
    def hold(self, frame: int) -> Iterator[None]:
        """Keep the scans from ``frame`` on while the frame fetches its window (it then holds its
        own references to them while it is computed)."""
        with self._lock:
            self._active.append(frame)
            self._highest_started = max(self._highest_started, frame)
        try:
            yield
        finally:
            with self._lock:
                self._active.remove(frame)
                floor = min(self._active) if self._active else self._highest_started + 1
                for key in [k for k in self._scans if k < floor]:
                    del self._scans[key]


@dataclass
class FrameOutcome:
    """A computed frame (``grids`` None: skipped, no labelled point in its future window)."""

    frame: int
    grids: FrameGrids | None
    points: int  # raw points of the current scan
    nonfinite: dict[int, int]  # NaN/inf points dropped, per scan of the window
    seconds: dict[str, float]
    box_points: dict[int, dict[int, int]] = field(default_factory=dict)  # per scan: box -> points


WorkerState = tuple[
    ScanSource,
    NDArray[np.float64],
    VoxelizeConfig,
    ScanDeskew | None,
    BoxLabeller | None,
    Mapping[int, NDArray[np.float64]] | None,
]


class FrameWorker:
    """What an executor runs per frame. Picklable: a process gets (source, poses, config, how the
    scans are deskewed) once and builds its own :class:`ScanWindow`."""

    def __init__(
        self,
        source: ScanSource,
        poses: NDArray[np.float64],
        config: VoxelizeConfig,
        deskew: ScanDeskew | None = None,
        labeller: BoxLabeller | None = None,
        anchors: Mapping[int, NDArray[np.float64]] | None = None,
    ) -> None:
        self.source = source
        self.poses = poses
        self.config = config
        self.deskew = deskew
        self.labeller = labeller
        self.anchors = anchors  # frame -> the pose its grid is built in (a camera's instant)
        self._window = ScanWindow(self.load_input)
        heap.map_large_blocks()  # here and in every worker process (unpickling calls __init__)

    def __getstate__(self) -> WorkerState:
        return self.source, self.poses, self.config, self.deskew, self.labeller, self.anchors

    def __setstate__(self, state: WorkerState) -> None:
        self.__init__(*state)  # type: ignore[misc]

    def source_scan(self, index: int) -> Scan:
        """Scan ``index`` as the source gives it, read while no worker thread of this worker reads
        (for the writer's own reads while frames are computed: the live recorder, kept frames)."""
        with self._window.exclusive():
            return self.source.scan(index)

    def __call__(self, job: FrameJob) -> FrameOutcome:
        timer = StageTimer()
        with self._window.hold(job.frame):
            scans = {s: self._window.get(s, timer) for s in job.window}
        return self._outcome(job, scans, timer)

    # The frame as an executor that ships scans itself sees it (occ_ingest.execution.local.SharedInputs:
    # each scan read and gated once, e.g. into Ray's object store, and handed to its frames).

    def inputs_of(self, job: FrameJob) -> tuple[int, ...]:
        """The scans of ``job``'s window, increasing."""
        return job.window

    def load_input(self, index: int) -> GatedScan:
        """Scan ``index`` read and gated."""
        scan, origin = self.source.scan(index), scan_origin(self.source, index)
        deskewed = None if self.deskew is None else self.deskew.points(index, scan, origin)
        box_points: dict[int, int] = {}
        if self.labeller is not None:
            # Boxes label the points where the pose puts them: deskewed when the scans are.
            placed = scan.points if deskewed is None else deskewed
            labels, box_points = self.labeller.label(index, placed, scan.labels, scan.time_s)
            scan = dataclasses.replace(scan, labels=labels)
        gated = gate_scan(scan, self.config.scan_filter, origin, deskewed=deskewed)
        gated.box_points = box_points
        return gated

    def run_with(self, job: FrameJob, inputs: Mapping[int, GatedScan]) -> FrameOutcome:
        """The frame from its gated scans (their reading is not in the outcome's seconds)."""
        return self._outcome(job, inputs, StageTimer())

    def _outcome(self, job: FrameJob, scans: Mapping[int, GatedScan], timer: StageTimer) -> FrameOutcome:
        current = scans[job.frame]
        # The reference skips a labelled recording's frame whose future holds no labelled point.
        future = job.window[1:] or job.window
        unlabelled = current.has_labels and not any(scans[s].labelled for s in future)
        anchor = None if self.anchors is None else self.anchors[job.frame]
        grids = None if unlabelled else compute(job, scans, self.poses, self.config, timer, anchor)
        return FrameOutcome(
            frame=job.frame,
            grids=grids,
            points=current.n_raw,
            nonfinite={s: scans[s].nonfinite for s in job.window},
            seconds=timer.seconds,
            box_points={s: scans[s].box_points for s in job.window} if self.labeller else {},
        )


# The named steps of a run -------------------------------------------------------------------------


def output_calib(source: ScanSource, config: VoxelizeConfig, notes: list[str]) -> KittiCalib:
    """calib.txt of the output: the STU camera's, else the recording's, else identity (noted)."""
    camera_config = source.camera_config() if isinstance(source, HasCamera) else None
    if camera_config is not None:
        from occ_ingest.calib.stu import stu_kitti_calib

        return stu_kitti_calib(camera_config, config.camera)
    recorded = source.calib() if isinstance(source, HasCalib) else None
    if recorded is not None and isinstance(source, HasCalib):
        notes.append(f"no camera configuration: calib.txt copied from {source.calib_origin()}")
        return recorded
    notes.append("no camera configuration and no calib.txt: identity P0..P3 and Tr written")
    return KittiCalib.from_camera(np.eye(3, 4), np.eye(4))


def recorded_trajectory(source: ScanSource, config: VoxelizeConfig) -> Trajectory | None:
    """The source's recorded trajectory when the poses come from it: ``--poses tf``, or ``auto``
    without recorded poses on a source whose TF holds one (a bag's ``/tf`` from a fixed frame).

    Raises:
        InputError: ``tf`` on a source without TF; CalibrationError: no trajectory in its TF,
            a named frame missing (see :meth:`HasTrajectory.trajectory`).
    """
    if config.poses == "tf":
        found = source.trajectory(required=True) if isinstance(source, HasTrajectory) else None
        if found is None:
            raise InputError(
                f"{source.name}: --poses tf reads the /tf of a PointCloud2 bag, this source has none "
                "(--poses kiss-icp estimates the poses)"
            )
        return found
    if config.poses != "auto" or (isinstance(source, HasPoses) and source.poses() is not None):
        return None
    return source.trajectory() if isinstance(source, HasTrajectory) else None


def load_or_estimate_poses(
    source: ScanSource,
    config: VoxelizeConfig,
    n_needed: int,
    on_scan: Callable[[int], None] | None = None,
    stamps: list[float | None] | None = None,
    trajectory: Trajectory | None = None,
) -> tuple[NDArray[np.float64], str, ScanDeskew | None]:
    """(N, 4, 4) LiDAR poses (world = scan 0) for the first ``n_needed`` scans, their source and
    how the scans are deskewed (None: they are not).

    - ``tf``: ``trajectory`` (default: :func:`recorded_trajectory`) at the scan stamps;
    - ``file``: every scan's recorded pose;
    - ``kiss-icp``: estimated; when ``config.odometry.deskew`` and scan 0 has per-point times,
      kiss-icp deskews (:class:`KissIcpDeskew`) and the poses are of each scan's last point.

    Recorded poses (tf, file) of scans with per-point times are deskewed along the recorded
    trajectory when ``config.odometry.deskew`` (:class:`TrajectoryDeskew`). ``stamps``, when given,
    gets each scan's own ``time_s`` as kiss-icp reads it (recorded poses read no scan)."""
    trajectory = trajectory or recorded_trajectory(source, config)
    if trajectory is not None:
        return _trajectory_poses(source, config, n_needed, trajectory)
    recorded = source.poses() if isinstance(source, HasPoses) and config.poses != "kiss-icp" else None
    if config.poses == "file" and recorded is None:
        where = source.poses_origin() if isinstance(source, HasPoses) else source.name
        raise InputError(f"{where}: missing (--poses file needs it; or use --poses kiss-icp)")
    if recorded is not None:
        return recorded, "file", _file_deskew(source, config, recorded)
    first = source.scan(0)
    deskewing = config.odometry.deskew and first.point_times is not None
    odometry = LidarOdometry(dataclasses.replace(config.odometry, deskew=deskewing))
    poses, motions = [], []
    for index in range(n_needed):
        scan = first if index == 0 else source.scan(index)
        if deskewing and scan.point_times is None:
            raise InputError(f"{scan_origin(source, index)}: no per-point times (scan 0 has them)")
        finite = finite_rows(scan.points)
        times = scan.point_times[finite] if scan.point_times is not None else None
        try:
            poses.append(odometry.register(scan.points[finite], times))
        except InputError as err:  # name the scan in the one-line message
            raise InputError(f"{scan_origin(source, index)}: {err}") from err
        motions.append(odometry.last_deskew_motion)
        if stamps is not None:
            stamps.append(scan.time_s)
        if on_scan is not None:
            on_scan(index)
    return np.stack(poses), "kiss-icp", KissIcpDeskew(np.stack(motions)) if deskewing else None


def _trajectory_poses(
    source: ScanSource, config: VoxelizeConfig, n_needed: int, trajectory: Trajectory
) -> tuple[NDArray[np.float64], str, TrajectoryDeskew | None]:
    """The poses (world = scan 0) of ``trajectory`` at the scan stamps, deskewed along it."""
    from occ_ingest.kernel.se3 import interpolate_poses

    if len(trajectory.scan_stamps_ns) < len(source):
        raise InputError(
            f"{source.name}: the trajectory has {len(trajectory.scan_stamps_ns)} scan stamps, the source "
            f"{len(source)} scans"
        )
    at_scans = interpolate_poses(trajectory.knots_ns, trajectory.T_fixed_lidar, trajectory.scan_stamps_ns)
    poses = np.linalg.inv(at_scans[0]) @ at_scans[:n_needed]
    deskew = None
    if config.odometry.deskew and source.scan(0).point_times is not None:
        deskew = TrajectoryDeskew(*trajectory_in_world(trajectory), trajectory.scan_stamps_ns)
    return poses, "tf", deskew


def trajectory_in_world(trajectory: Trajectory) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """(knots (K,), ``T_world_lidar`` (K, 4, 4)) of ``trajectory`` with the run's world: the LiDAR
    frame of scan 0 (at its stamp)."""
    from occ_ingest.kernel.se3 import interpolate_poses

    first = interpolate_poses(trajectory.knots_ns, trajectory.T_fixed_lidar, trajectory.scan_stamps_ns[:1])[0]
    return trajectory.knots_ns, np.linalg.inv(first) @ trajectory.T_fixed_lidar


def _file_deskew(
    source: ScanSource, config: VoxelizeConfig, poses: NDArray[np.float64]
) -> TrajectoryDeskew | None:
    """Recorded poses of scans with per-point times: deskewed along the poses (each scan's pose
    at its ``times.txt`` time or ``time_s``), when ``config.odometry.deskew``."""
    if not config.odometry.deskew or len(poses) < 2 or source.scan(0).point_times is None:
        return None
    times = source.times() if isinstance(source, HasTimes) else None
    seconds = times[: len(poses)] if times is not None else [source.scan(i).time_s for i in range(len(poses))]
    stamps = np.round(np.asarray(seconds, np.float64) * 1e9).astype(np.int64)
    if not bool(np.all(np.diff(stamps) > 0)):
        raise InputError(
            f"{source.name}: scan times are not increasing; the recorded poses cannot deskew the scans "
            "(--no-deskew)"
        )
    return TrajectoryDeskew(stamps, np.asarray(poses, np.float64), stamps)


def _relative_stamps(stamps: list[float | None], n_poses: int) -> NDArray[np.float64] | None:
    """(N,) seconds from the first scan of the stamps odometry read (None unless every one of the
    ``n_poses`` scans has a finite stamp)."""
    if len(stamps) != n_poses or not stamps or any(t is None for t in stamps):
        return None
    times = np.asarray(stamps, dtype=np.float64)
    return times - times[0] if bool(np.all(np.isfinite(times))) else None


def _stats_from_files(sink: VaaStuLayout, job: FrameJob, n_points: int) -> FrameStats:
    labels = sink.read_labels(job.frame)
    invalid = sink.read_bits(job.frame, ".invalid")
    return FrameStats(
        frame=job.frame,
        scans=len(job.window),
        points=n_points,
        occupied=int(np.count_nonzero(labels)),
        anomaly=int(np.count_nonzero(labels == ANOMALY_RAW_ID)),
        invalid=int(np.count_nonzero(invalid)),
        skipped=True,
    )


class _FrontImages:
    """Undistorted front-camera images of the output frames (``image/port_a_cam_0/NNNNNN.png``)."""

    def __init__(self, source: ScanSource, sink: VaaStuLayout, camera: str) -> None:
        self.source = source if isinstance(source, HasCamera) else None
        self.folder = sink.image_dir
        self._camera = None
        if self.source is not None:
            camera_config = self.source.camera_config()
            if camera_config is not None and any(self.source.image(i) for i in range(len(source))):
                from occ_ingest.calib.stu import load_stu_camera

                self._camera = load_stu_camera(camera_config, camera)

    def write(self, frame: int, force: bool) -> bytes | None:
        """Write frame ``frame``'s undistorted PNG (unless it exists); return its bytes, or None."""
        if self._camera is None or self.source is None:
            return None
        image_file = self.source.image(frame)
        if image_file is None:
            return None
        import cv2

        target = self.folder / f"{frame:06d}.png"
        if target.exists() and not force:
            return target.read_bytes()
        image = cv2.imread(str(image_file), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise FormatError(f"{image_file}: not a readable PNG image")
        data = imagecodec.encode_png(self._camera.undistort(image))
        atomic.write_bytes(target, data)
        return data


def _count_nonfinite(source: ScanSource, index: int) -> int:
    points = source.scan(index).points
    return len(points) - int(np.count_nonzero(finite_rows(points)))


class SequenceRun:
    """One sequence's conversion in steps, so that an executor can compute the frames of several
    sequences side by side (:func:`run` for one, :func:`run_sequences` for several).

    Construction does the steps before the frames (the input, the resume check, calibration, poses
    and times, the first manifest). The caller then computes :attr:`worker` over
    :attr:`to_compute` and hands the outcomes, in that order, to :meth:`consume`, which writes
    every frame in frame order; :meth:`finish` writes the sequence files and the complete manifest.

    Args:
        source: the scans (``occ_ingest.converters.lidar.registry``).
        sink: the output sequence's layout (:meth:`VaaStuLayout.create`).
        config: resolved options.
        force: redo frames that exist, and overwrite output made with another config.
        progress: called as (stage, done, total) while working.
        recorder: optional viewer recorder (``--rerun``): each written frame's voxels, image, scan
            and the progress, as the frame is written.
        command: the command recorded in the manifest.
        cameras: the run's camera(s) (``occ_ingest.pipeline.cameras``): each output frame is then
            paired with a camera frame (frames without one are skipped) and its grid built at the
            camera's stamp; image_2 (+ image_3), calib.txt, poses and times follow the camera.
    """

    def __init__(
        self,
        source: ScanSource,
        sink: VaaStuLayout,
        config: VoxelizeConfig,
        *,
        force: bool = False,
        progress: ProgressCallback | None = None,
        recorder: RerunRecorder | None = None,
        command: str = "occ-ingest stu",
        cameras: CameraRun | None = None,
    ) -> None:
        if sink.grid != config.grid:
            raise ConfigError(
                f"{sink.seq_dir}: the output layout's grid {sink.grid} differs from the config's"
            )
        if cameras is not None:
            source = cameras.grid_source(source)
        self.cameras = cameras
        self.sink = sink
        self.force, self.progress, self.recorder, self.command = force, progress, recorder, command
        self.notes: list[str] = []
        self.timer = StageTimer()
        self._open_input(source, config)
        jobs = self._plan_frames()
        deskew = self._poses_and_times()
        anchors = None
        if cameras is not None:
            jobs, anchors = self._pair_cameras(cameras, jobs)
        self.jobs = jobs
        if not self.resume:
            # Record the config before the first frame, so that an interrupted run resumes (not refused).
            # Its config_digest is that of {"config", "inputs"}: the digest resumes compare against.
            write_manifest(
                sink.manifest_path,
                command=command,
                config=self.manifest_config,
                inputs=self.inputs,
                complete=False,
            )
        self.worker = FrameWorker(self.source, self.poses, self.config, deskew, self.labeller, anchors)
        self.to_compute = [job for job in jobs if not job.kept]
        self.stats: list[FrameStats] = []
        self.skipped_unlabelled: list[int] = []
        self.nonfinite: dict[int, int] = {}
        self.box_points: dict[int, dict[int, int]] = {}
        self.written = self.reused = 0

    def _open_input(self, source: ScanSource, config: VoxelizeConfig) -> None:
        """1. The input, its label map, and whether an earlier run of the same config is resumed."""
        n_scans = len(source)
        self.unlabelled = n_scans > 0 and source.scan(0).labels is None
        # Resolved before the digest, so that earlier outputs of labelled recordings resume as before.
        label_map = config.label_map or (UNLABELLED_MAP if self.unlabelled else LABELLED_MAP)
        config = dataclasses.replace(config, label_map=label_map)
        self.label_map = load_label_map(label_map)
        self.source, self.config = source, config
        self._planned = plan(source, config)  # a --frames range selecting nothing fails before reading
        if config.boxes is not None:
            config.boxes.box_set.check_frames(n_scans)  # before the odometry
        self.inputs = source.describe()
        self.manifest_config = {"config": config, "inputs": self.inputs}
        self.trajectory = recorded_trajectory(source, config)
        if self.trajectory is not None:  # (only then: other outputs keep their resume digest)
            self.manifest_config["trajectory"] = self.trajectory.origin
        if self.cameras is not None:
            self.manifest_config["cameras"] = self.cameras.digest_inputs()
        self.resume = (
            self.sink.resume_check(config_digest(self.manifest_config), self.force) and not self.force
        )

    def _plan_frames(self) -> list[FrameJob]:
        """2. The frames and their windows; resuming, those an interrupted run wrote completely are kept."""
        jobs = self._planned
        if self.resume:
            kept = {job.frame for job in jobs if self.sink.is_complete(job.frame)}
            jobs = plan(self.source, self.config, kept=kept)
        self.n_needed = min(len(self.source), jobs[-1].frame + self.config.future + 1)
        return jobs

    def _poses_and_times(self) -> ScanDeskew | None:
        """3. Calibration, poses (and how the scans are deskewed: returned), times, box labeller."""
        source, config = self.source, self.config
        if self.unlabelled:
            self.notes.append(
                f"unlabelled recording: every point counts as occupied (raw id {OCCUPIED_RAW_ID}); "
                f"targets made with the {self.label_map.name} label map"
            )
        cameras = self.cameras
        self.calib = output_calib(source, config, self.notes) if cameras is None else cameras.calib
        self.times = source.times() if isinstance(source, HasTimes) else None
        stamps: list[float | None] = []
        with self.timer("odometry"):
            self.poses, self.pose_source, deskew = load_or_estimate_poses(
                source,
                config,
                self.n_needed,
                lambda i: self._report("odometry", i + 1, self.n_needed),
                stamps=stamps,
                trajectory=self.trajectory,
            )
        # The instant of each scan's pose, when the poses say it (a trajectory's scan stamps).
        self.pose_stamps_ns = None
        if self.trajectory is not None:
            self.pose_stamps_ns = stamps_ns = self.trajectory.scan_stamps_ns
            self.notes.append(
                f"poses: {self.trajectory.origin} (the recording's TF), at each scan's header.stamp"
            )
            if self.times is None:
                self.times = (stamps_ns - stamps_ns[0]) * 1e-9
        if self.times is None:  # Ouster, bags: the scans' own stamps, seconds from the first scan
            self.times = _relative_stamps(stamps, len(self.poses))
        self.deskewed = deskew is not None
        self.kiss_icp_deskewed = isinstance(deskew, KissIcpDeskew)
        if self.kiss_icp_deskewed:
            self.notes.append(
                "deskewed: each kiss-icp pose is the sensor's at its scan's last point, and the scan's "
                "points were moved to that instant with kiss-icp's motion"
            )
        elif self.deskewed:
            self.notes.append(
                "deskewed: each point was moved along the recorded poses (SE(3) interpolation at its own "
                "time) into the LiDAR frame of its scan's pose"
            )
        self.jumps = implausible_steps(
            self.poses,
            None if self.times is None else self.times[: len(self.poses)],
            config.odometry.max_speed,
        )
        self.labeller = None
        if config.boxes is not None:
            time_origin = float(self.times[0]) if self.times is not None else source.scan(0).time_s
            self.labeller = config.boxes.labeller(len(source), self.poses, time_origin)
        self.images = _FrontImages(source, self.sink, config.camera)
        return deskew

    def _pair_cameras(
        self, cameras: CameraRun, jobs: list[FrameJob]
    ) -> tuple[list[FrameJob], Mapping[int, NDArray[np.float64]]]:
        """4. Each frame paired with a camera frame; frames without one are skipped. Returns the
        frames left and, per frame, the pose its grid is built in (the camera's instant)."""
        with self.timer("cameras"):
            cameras.prepare(
                self.source,
                self.poses,
                [job.frame for job in jobs],
                self.kiss_icp_deskewed,
                self.config.stride,
                lambda done, total: self._report("cameras", done, total),
                pose_stamps_ns=self.pose_stamps_ns,
                frame_stamps_ns=self._sweep_middles(jobs),
                trajectory=None if self.trajectory is None else trajectory_in_world(self.trajectory),
            )
        self.notes += cameras.notes
        anchors = cameras.anchors
        return [job for job in jobs if job.frame in anchors], anchors

    def _sweep_middles(self, jobs: list[FrameJob]) -> dict[int, int] | None:
        """The middle of each output frame's sweep (ns), the LiDAR instant frames are paired with a
        camera at when the poses come from a trajectory and the sweeps are deskewed along it (a pose
        at the sweep's stamp, its start for most drivers, would make a camera frame in the middle
        of the sweep as near to the next sweep as to its own); None otherwise."""
        if self.trajectory is None or not self.deskewed:
            return None
        middles = {}
        for job in jobs:
            scan = self.source.scan(job.frame)
            span = float(np.max(scan.point_times)) if scan.point_times is not None and len(scan) else 0.0
            middles[job.frame] = round((scan.time_s + span / 2) * 1e9)
        return middles

    def _report(self, stage: str, done: int, total: int) -> None:
        if self.progress is not None:
            self.progress(stage, done, total)

    def consume(self, outcomes: Iterator[FrameOutcome]) -> None:
        """4. Write every frame in frame order: the kept ones from their files, the computed ones
        from ``outcomes`` (those of :attr:`worker` over :attr:`to_compute`, in that order)."""
        sink, timer = self.sink, self.timer
        for done, job in enumerate(self.jobs):
            if job.kept:
                self.stats.append(_stats_from_files(sink, job, len(self.worker.source_scan(job.frame))))
                self._write_image(job.frame, False)  # an interrupted run may have stopped before the image
                self.reused += 1
                self._report("voxelize", done + 1, len(self.jobs))
                continue
            outcome = next(outcomes)
            timer.add(outcome.seconds)
            self.nonfinite.update(outcome.nonfinite)
            self.box_points.update(outcome.box_points)
            if outcome.grids is None:
                self.skipped_unlabelled.append(job.frame)
                self._report("voxelize", done + 1, len(self.jobs))
                continue
            with timer("write"):
                sink.write_frame(job.frame, outcome.grids, self.label_map)
            self.written += 1
            _, labels, occluded, invalid = outcome.grids
            self.stats.append(
                FrameStats(
                    frame=job.frame,
                    scans=len(job.window),
                    points=outcome.points,
                    occupied=int(np.count_nonzero(labels)),
                    anomaly=int(np.count_nonzero(labels == ANOMALY_RAW_ID)),
                    invalid=int(np.count_nonzero(invalid)),
                )
            )
            with timer("images"):
                image = self._write_image(job.frame, self.force)
            if self.recorder is not None:
                time_s = None if self.times is None else float(self.times[job.frame] - self.times[0])
                self.recorder.log_voxel_frame(
                    job.frame,
                    labels,
                    invalid,
                    occluded,
                    self.poses[job.frame] if self.cameras is None else self.cameras.anchors[job.frame],
                    image=image,
                    calib=self.calib,
                    time_s=time_s,
                )
                scan = self.worker.source_scan(job.frame)  # the frame's own scan, its finite points
                keep = finite_rows(scan.points)
                labels_kept = None if scan.labels is None else scan.labels[keep]
                pose = self.poses[job.frame]
                self.recorder.log_scan(job.frame, scan.points[keep], labels_kept, pose, time_s=time_s)
                self.recorder.log_progress(done + 1, len(self.jobs))
            self._report("voxelize", done + 1, len(self.jobs))

    def _write_image(self, frame: int, force: bool) -> bytes | None:
        if self.cameras is not None:
            return self.cameras.write_images(self.sink.seq_dir, frame, force)
        return self.images.write(frame, force)

    def finish(self) -> VoxelizeResult:
        """5. Sequence files and the complete manifest (after :meth:`consume`)."""
        sink, poses = self.sink, self.poses
        nonfinite_total = sum(
            self.nonfinite[i] if i in self.nonfinite else _count_nonfinite(self.source, i)
            for i in range(self.n_needed)
        )
        boxes = self._box_report()
        if (
            self.written
            or not self.resume
            or (read_manifest(sink.manifest_path) or {}).get("complete") is False
        ):
            write_calib(sink.seq_dir / "calib.txt", self.calib)
            Tr = self.calib.T_cam_lidar
            cameras = self.cameras
            if cameras is not None:  # the rows of the written frames: at the camera's stamp
                poses = cameras.poses(poses)
            write_poses(sink.seq_dir / "poses.txt", Tr @ poses @ np.linalg.inv(Tr))
            if cameras is not None:
                write_times(sink.seq_dir / "times.txt", cameras.times_s(len(poses)))
            elif self.times is not None:
                write_times(sink.seq_dir / "times.txt", self.times[: len(poses)])
            frames = [dataclasses.asdict(s) for s in self.stats]
            camera_sections = {}
            if cameras is not None:
                frames = [{**f, **cameras.frame_fields(f["frame"])} for f in frames]
                camera_sections = {"cameras": cameras.sections()}
            write_manifest(
                sink.manifest_path,
                command=self.command,
                config=self.manifest_config,
                inputs=self.inputs,
                complete=True,
                label_map=self.label_map.name,
                unlabelled=self.unlabelled,
                pose_source=self.pose_source,
                deskewed=self.deskewed,
                poses_written=len(poses),
                notes=self.notes,
                pose_jumps=[dataclasses.asdict(j) for j in self.jumps],
                nonfinite_points_dropped=nonfinite_total,
                frames_skipped_unlabelled=self.skipped_unlabelled,
                **({} if boxes is None else {"boxes": boxes.to_manifest()}),
                frames=frames,
                seconds_per_stage={k: round(v, 3) for k, v in self.timer.seconds.items()},
                **camera_sections,
            )
        return VoxelizeResult(
            out_dir=sink.seq_dir,
            frames=self.stats,
            written=self.written,
            reused=self.reused,
            skipped_unlabelled=self.skipped_unlabelled,
            pose_jumps=self.jumps,
            nonfinite_points=nonfinite_total,
            notes=self.notes,
            seconds=dict(self.timer.seconds),
            box_warnings=[] if boxes is None else boxes.warnings(),
        )

    def _box_report(self) -> BoxReport | None:
        """What the boxes labelled in every scan used (scans of frames kept from an earlier run are
        labelled again here)."""
        if self.labeller is None:
            return None
        for index in range(self.n_needed):
            if index not in self.box_points:
                scan = self.source.scan(index)
                self.box_points[index] = self.labeller.label(index, scan.points, scan.labels, scan.time_s)[1]
        return box_report(self.labeller, self.box_points)


def run(sequence: SequenceRun, executor: Executor) -> VoxelizeResult:
    """Compute the frames of ``sequence`` with ``executor`` (``occ_ingest.execution``), write them
    and finish the sequence (the one-sequence case of :func:`run_sequences`)."""
    outcomes = executor.map_ordered(sequence.worker, sequence.to_compute)
    with contextlib.closing(outcomes):
        sequence.consume(outcomes)
    return sequence.finish()


def _or_error(call: Callable[[], T]) -> T | OccIngestError:
    """``call()``, or the input error it raised (returned as a value)."""
    try:
        return call()
    except OccIngestError as err:
        return err


class IsolatedFrames:
    """A sequence's :class:`FrameWorker` that returns a frame's input error instead of raising it
    (in a stream of several sequences' frames, one bad sequence must not end the stream)."""

    def __init__(self, worker: FrameWorker) -> None:
        self.worker = worker

    def __call__(self, job: FrameJob) -> FrameOutcome | OccIngestError:
        return _or_error(lambda: self.worker(job))

    def inputs_of(self, job: FrameJob) -> tuple[int, ...]:
        return self.worker.inputs_of(job)

    def load_input(self, index: int) -> GatedScan | OccIngestError:
        # An unreadable scan is handed to its frames, which return it.
        return _or_error(lambda: self.worker.load_input(index))

    def run_with(
        self, job: FrameJob, inputs: Mapping[int, GatedScan | OccIngestError]
    ) -> FrameOutcome | OccIngestError:
        errors = [value for value in (inputs[s] for s in job.window) if isinstance(value, OccIngestError)]
        if errors:
            return errors[0]
        return _or_error(lambda: self.worker.run_with(job, inputs))  # type: ignore[arg-type]


def _in_background(fn: Callable[[], SequenceRun]) -> Future[SequenceRun]:
    """``fn()`` in a daemon thread (Ctrl-C does not wait for a sequence's odometry to end: the
    output lock goes with the process, and the next run removes what the thread left)."""
    future: Future[SequenceRun] = Future()

    def target() -> None:
        try:
            future.set_result(fn())
        except BaseException as err:  # handed to the caller, who raises it
            future.set_exception(err)

    threading.Thread(target=target, name="occ-ingest-prepare", daemon=True).start()
    return future


SequenceOpener = Callable[[contextlib.ExitStack], SequenceRun]


def run_sequences(
    openers: Sequence[SequenceOpener], executor: Executor
) -> Iterator[tuple[int, VoxelizeResult | OccIngestError, float]]:
    """Convert several sequences through one executor, their frames side by side.

    ``openers[k](stack)`` makes sequence k's :class:`SequenceRun` (what it holds for the
    sequence's duration, e.g. the output lock, goes on ``stack``, closed when the sequence ends).
    Sequence k+1 is prepared in the background (its poses estimated) while the frames of k compute,
    and its frames follow k's in the one stream of tasks, so workers do not idle at a sequence's
    end. A sequence that fails (bad input while preparing, computing or writing it) fails alone.
    Yields (k, result or error, seconds from its preparation to its end), in sequence order.
    """
    n = len(openers)
    stacks = [contextlib.ExitStack() for _ in range(n)]
    started: dict[int, float] = {}  # by sequence: when its preparation started
    prepared: dict[int, Future[SequenceRun]] = {}
    submitted, received = [0] * n, [0] * n
    failed: set[int] = set()
    finished: set[int] = set()

    def prepare(k: int) -> None:
        if k < n and k not in started:
            started[k] = time.perf_counter()
            prepared[k] = _in_background(lambda: openers[k](stacks[k]))

    def conversion(k: int) -> SequenceRun | OccIngestError:
        prepare(k)
        try:
            return prepared[k].result()
        except OccIngestError as err:
            return err

    def tasks() -> Iterator[tuple[IsolatedFrames, FrameJob]]:
        for k in range(n):
            if k in finished:  # nothing to compute: written (or failed) before its turn here
                continue
            sequence = conversion(k)
            prepare(k + 1)  # while the frames of k compute
            if isinstance(sequence, OccIngestError):
                continue
            frames = IsolatedFrames(sequence.worker)
            for job in sequence.to_compute:
                if k in failed:
                    break
                submitted[k] += 1
                yield frames, job

    stream = executor.map_tasks(tasks())

    executor_failure: list[OccIngestError] = []

    def outcomes(k: int) -> Iterator[FrameOutcome]:
        while True:
            try:
                outcome = next(stream)
            except OccIngestError as err:  # the executor's own (its workers kept dying): the run's end
                executor_failure.append(err)
                raise
            received[k] += 1
            if isinstance(outcome, OccIngestError):
                raise outcome
            yield outcome

    try:
        with contextlib.closing(stream):
            for k in range(n):
                sequence = conversion(k)
                try:
                    if isinstance(sequence, OccIngestError):
                        raise sequence
                    sequence.consume(outcomes(k))
                    result: VoxelizeResult | OccIngestError = sequence.finish()
                except OccIngestError as err:
                    if executor_failure:
                        raise
                    failed.add(k)
                    for _ in range(submitted[k] - received[k]):  # its frames still in flight
                        next(stream)
                    result = err
                stacks[k].close()
                finished.add(k)
                del prepared[k], sequence  # its poses and (threads) its window of scans
                yield k, result, time.perf_counter() - started[k]
    finally:
        for stack in stacks:
            stack.close()
