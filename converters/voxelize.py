"""LiDAR scans -> VAA-STU / SemanticKITTI scene-completion voxels: source -> plan -> executor -> sink.

Any :class:`ScanSource` (``converters.sources``) is voxelized into a :class:`VaaStuLayout`
(``OUT/<seq>/voxels``, ``OUT/labels/<seq>``, calib, poses, images, manifest; see the README).
Behaviour follows jbehley/voxelizer's ``gen_data`` with its release config unless an option says
otherwise.

- :func:`plan` (pure): the output frames, each with its window of scans, and which frames an
  earlier run already wrote completely.
- :func:`compute` (pure): one frame's grids from its gated scans and the poses.
- :class:`FrameWorker`: what an executor runs per frame (reads and gates the window's scans,
  keeping a sliding window of them from frame to frame, then :func:`compute`).
- :func:`run`: the named steps of a conversion; the executor (``occ_ingest.executors``) decides
  where frames are computed, the results come back in frame order and are written here, so the
  bytes written never depend on it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
from collections.abc import Callable, Collection, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import NDArray

from calib.kitti import KittiCalib, write_calib
from occ_ingest import atomic, imagecodec
from occ_ingest.aggregation import ScanFilter, VoxelVote
from occ_ingest.errors import ConfigError, FormatError, InputError
from occ_ingest.executors import Executor
from occ_ingest.formats.poses import write_poses
from occ_ingest.formats.times import write_times
from occ_ingest.grid import SEMANTIC_KITTI_GRID, VoxelGridSpec
from occ_ingest.labelmap import load_label_map
from occ_ingest.manifest import config_digest, read_manifest, write_manifest
from occ_ingest.odometry import LidarOdometry, OdometryConfig, PoseJump, deskew, implausible_steps
from occ_ingest.scan_source import HasCalib, HasCamera, HasPoses, HasTimes, NamesScans, Scan, ScanSource
from occ_ingest.vaa_stu import FrameGrids, VaaStuLayout
from occ_ingest.visibility import VISIBILITY_MODES, VisibilityMode, occluded_and_invalid

if TYPE_CHECKING:
    from occ_ingest.viewer import RerunRecorder

ANOMALY_RAW_ID = 2
PoseSource = Literal["auto", "kiss-icp", "file"]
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
        poses: ``file`` (the source's recorded poses), ``kiss-icp``, or ``auto`` (file when the
            source has poses, else kiss-icp).
        odometry: kiss-icp settings. ``odometry.deskew`` deskews scans that carry per-point times
            when the poses come from kiss-icp: kiss-icp then estimates each scan's pose at its last
            point, and the aggregated points are moved into that pose's frame (:func:`gate_scan`).
        frames: (start, end) scan-index range of the output frames, end exclusive (None: to the
            last scan); None = all.
        label_map: built-in name or YAML path for the ``*_1_X.npy`` targets.
        camera: STU camera for calib.txt and images.
        visibility: ``reference`` (gen_data's walk cache) or ``exact`` (every voxel walked).
        bin_occupancy: ``label`` (reference: a voxel of ``.bin`` is set when its majority label of
            the current scan is non-zero) or ``any`` (set when it holds any point).
        grid: voxel grid geometry.
    """

    future: int = 70
    stride: int = 5
    scan_filter: ScanFilter = field(default_factory=ScanFilter)
    poses: PoseSource = "auto"
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    frames: tuple[int, int | None] | None = None
    label_map: str = "occood"
    camera: str = "port_a_camera_0"
    visibility: VisibilityMode = "reference"
    bin_occupancy: BinOccupancy = "label"
    grid: VoxelGridSpec = SEMANTIC_KITTI_GRID

    def __post_init__(self) -> None:
        if self.future < 0:
            raise ConfigError(f"future must be >= 0, got {self.future}")
        if self.stride < 1:
            raise ConfigError(f"stride must be >= 1, got {self.stride}")
        if self.poses not in ("auto", "kiss-icp", "file"):
            raise ConfigError(f"poses must be kiss-icp or file, got {self.poses!r}")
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
    has_labels: bool  # the source gives labels (else all 0)
    labelled: bool  # any raw point with a label > 0 (the reference's frame test)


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


def gate_scan(
    scan: Scan, scan_filter: ScanFilter, origin: str, motion: NDArray[np.float64] | None = None
) -> GatedScan:
    """Drop non-finite points and those the range gate and ego box reject; index the raw ids.

    ``motion``: the kept points are taken deskewed (:func:`deskewed_points`); the gates apply to
    the raw points, where the ego vehicle stays inside its box.
    """
    xyz = scan.points
    n_raw = len(scan)
    labels = scan.labels if scan.labels is not None else np.zeros(n_raw, dtype=np.uint16)
    n_finite = int(np.count_nonzero(finite_rows(xyz)))
    if n_finite == 0:
        raise InputError(f"{origin}: no finite points")
    keep = scan_filter.keep(xyz)  # non-finite rows fail the gates
    if motion is not None:
        xyz = deskewed_points(scan, motion, origin)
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
) -> FrameGrids:
    """Voxel grids of one output frame.

    Args:
        job: the frame t and its window (t, then the future scans; the reference's last frame
            holds t alone: its future list is t itself).
        scans: gated scans of (at least) the window, by scan index.
        poses: (N, 4, 4) LiDAR poses, world = scan 0.

    Returns:
        ``.bin`` (X, Y, Z) bool of the current scan, ``.label`` majority raw ids, ``.occluded`` and
        ``.invalid`` bool grids.
    """
    grid = config.grid
    timer = timer or StageTimer()
    frame, window = job.frame, job.window
    T_frame_world = np.linalg.inv(poses[frame])
    current = scans[frame]
    with timer("aggregate"):
        current_vote = VoxelVote(grid, current.label_values)
        current_vote.add(current.xyz_rows, current.label_values, current.label_index, np.eye(4))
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
        future = window[1:] or (frame,)
        origins = np.stack([(T_frame_world @ poses[s])[:3, 3] for s in (frame, *future)])
    with timer("visibility"):
        occluded, invalid = occluded_and_invalid(occupied, origins, grid, mode=config.visibility)
    return bin_grid, labels, occluded, invalid


class ScanWindow:
    """Gated scans of the frames in progress: each scan is read and gated once per process.

    Thread-safe (the thread executor shares one). Frames start in increasing order, so once no
    frame in progress starts below scan k, no later one needs k: it is dropped. ``motions``:
    (N, 4, 4) kiss-icp deskew motion of each scan, or None (not deskewed).
    """

    def __init__(
        self, source: ScanSource, scan_filter: ScanFilter, motions: NDArray[np.float64] | None = None
    ) -> None:
        self.source = source
        self.scan_filter = scan_filter
        self.motions = motions
        self._lock = threading.Lock()
        self._scans: dict[int, GatedScan] = {}
        self._active: list[int] = []
        self._highest_started = -1

    def get(self, index: int, timer: StageTimer) -> GatedScan:
        with self._lock:
            if index not in self._scans:
                motion = None if self.motions is None else self.motions[index]
                with timer("read"):
                    self._scans[index] = gate_scan(
                        self.source.scan(index), self.scan_filter, scan_origin(self.source, index), motion
                    )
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


WorkerState = tuple[ScanSource, NDArray[np.float64], VoxelizeConfig, NDArray[np.float64] | None]


class FrameWorker:
    """What an executor runs per frame. Picklable: a process gets (source, poses, config, deskew
    motions) once and builds its own :class:`ScanWindow`."""

    def __init__(
        self,
        source: ScanSource,
        poses: NDArray[np.float64],
        config: VoxelizeConfig,
        motions: NDArray[np.float64] | None = None,
    ) -> None:
        self.source = source
        self.poses = poses
        self.config = config
        self.motions = motions
        self._window = ScanWindow(source, config.scan_filter, motions)

    def __getstate__(self) -> WorkerState:
        return self.source, self.poses, self.config, self.motions

    def __setstate__(self, state: WorkerState) -> None:
        self.__init__(*state)  # type: ignore[misc]

    def __call__(self, job: FrameJob) -> FrameOutcome:
        timer = StageTimer()
        with self._window.hold(job.frame):
            scans = {s: self._window.get(s, timer) for s in job.window}
        current = scans[job.frame]
        # The reference skips a labelled recording's frame whose future holds no labelled point.
        future = job.window[1:] or job.window
        unlabelled = current.has_labels and not any(scans[s].labelled for s in future)
        grids = None if unlabelled else compute(job, scans, self.poses, self.config, timer)
        return FrameOutcome(
            frame=job.frame,
            grids=grids,
            points=current.n_raw,
            nonfinite={s: scans[s].nonfinite for s in job.window},
            seconds=timer.seconds,
        )


# The named steps of a run -------------------------------------------------------------------------


def output_calib(source: ScanSource, config: VoxelizeConfig, notes: list[str]) -> KittiCalib:
    """calib.txt of the output: the STU camera's, else the recording's, else identity (noted)."""
    camera_config = source.camera_config() if isinstance(source, HasCamera) else None
    if camera_config is not None:
        from calib.stu import stu_kitti_calib

        return stu_kitti_calib(camera_config, config.camera)
    recorded = source.calib() if isinstance(source, HasCalib) else None
    if recorded is not None and isinstance(source, HasCalib):
        notes.append(f"no camera configuration: calib.txt copied from {source.calib_origin()}")
        return recorded
    notes.append("no camera configuration and no calib.txt: identity P0..P3 and Tr written")
    return KittiCalib.from_camera(np.eye(3, 4), np.eye(4))


def load_or_estimate_poses(
    source: ScanSource,
    config: VoxelizeConfig,
    n_needed: int,
    on_scan: Callable[[int], None] | None = None,
) -> tuple[NDArray[np.float64], str, NDArray[np.float64] | None]:
    """(N, 4, 4) LiDAR poses (world = scan 0) for the first ``n_needed`` scans, their source
    (``file``: every scan's recorded pose; ``kiss-icp``) and, when kiss-icp deskewed the scans
    (``config.odometry.deskew`` and scan 0 has per-point times), the (N, 4, 4) motion it deskewed
    each scan with (else None): those poses are of each scan's last point."""
    recorded = source.poses() if isinstance(source, HasPoses) and config.poses != "kiss-icp" else None
    if config.poses == "file" and recorded is None:
        where = source.poses_origin() if isinstance(source, HasPoses) else source.name
        raise InputError(f"{where}: missing (--poses file needs it; or use --poses kiss-icp)")
    if recorded is not None:
        return recorded, "file", None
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
        if on_scan is not None:
            on_scan(index)
    return np.stack(poses), "kiss-icp", np.stack(motions) if deskewing else None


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
                from calib.stu import load_stu_camera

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


def run(
    source: ScanSource,
    sink: VaaStuLayout,
    config: VoxelizeConfig,
    executor: Executor,
    *,
    force: bool = False,
    progress: ProgressCallback | None = None,
    recorder: RerunRecorder | None = None,
    command: str = "occ-ingest stu",
) -> VoxelizeResult:
    """Voxelize ``source`` into ``sink``.

    Args:
        source: the scans (``converters.sources``).
        sink: the output sequence's layout (:meth:`VaaStuLayout.create`).
        config: resolved options.
        executor: where frames are computed (``occ_ingest.executors``).
        force: redo frames that exist, and overwrite output made with another config.
        progress: called as (stage, done, total) while working.
        recorder: optional viewer recorder with ``log_voxel_frame`` (``--rerun``).
        command: the command recorded in the manifest.
    """
    if sink.grid != config.grid:
        raise ConfigError(f"{sink.seq_dir}: the output layout's grid {sink.grid} differs from the config's")

    def report(stage: str, done: int, total: int) -> None:
        if progress is not None:
            progress(stage, done, total)

    # 1. The input and whether an earlier run of the same config is resumed.
    label_map = load_label_map(config.label_map)
    n_scans = len(source)
    jobs = plan(source, config)  # a --frames range selecting nothing fails before anything is read
    inputs = source.describe()
    manifest_config = {"config": config, "inputs": inputs}
    resume = sink.resume_check(config_digest(manifest_config), force) and not force
    # 2. The frames and their windows; resuming, those an interrupted run wrote completely are kept.
    if resume:
        jobs = plan(source, config, kept={job.frame for job in jobs if sink.is_complete(job.frame)})
    n_needed = min(n_scans, jobs[-1].frame + config.future + 1)
    # 3. Calibration, poses and times.
    notes: list[str] = []
    calib = output_calib(source, config, notes)
    timer = StageTimer()
    with timer("odometry"):
        poses, pose_source, motions = load_or_estimate_poses(
            source, config, n_needed, lambda i: report("odometry", i + 1, n_needed)
        )
    if motions is not None:
        notes.append(
            "deskewed: each kiss-icp pose is the sensor's at its scan's last point, and the scan's "
            "points were moved to that instant with kiss-icp's motion"
        )
    times = source.times() if isinstance(source, HasTimes) else None
    jumps = implausible_steps(
        poses, None if times is None else times[: len(poses)], config.odometry.max_speed
    )
    images = _FrontImages(source, sink, config.camera)
    if not resume:
        # Record the config before the first frame, so that an interrupted run resumes (not refused).
        # Its config_digest is that of {"config", "inputs"}: the digest resumes compare against.
        write_manifest(
            sink.manifest_path, command=command, config=manifest_config, inputs=inputs, complete=False
        )
    # 4. The frames: computed by the executor, written here in frame order.
    stats: list[FrameStats] = []
    skipped_unlabelled: list[int] = []
    nonfinite: dict[int, int] = {}
    written = reused = 0
    worker = FrameWorker(source, poses, config, motions)
    outcomes = executor.map_ordered(worker, [job for job in jobs if not job.kept])
    with contextlib.closing(outcomes):
        for done, job in enumerate(jobs):
            if job.kept:
                stats.append(_stats_from_files(sink, job, len(source.scan(job.frame))))
                images.write(job.frame, False)  # an interrupted run may have stopped before the image
                reused += 1
                report("voxelize", done + 1, len(jobs))
                continue
            outcome = next(outcomes)
            timer.add(outcome.seconds)
            nonfinite.update(outcome.nonfinite)
            if outcome.grids is None:
                skipped_unlabelled.append(job.frame)
                report("voxelize", done + 1, len(jobs))
                continue
            with timer("write"):
                sink.write_frame(job.frame, outcome.grids, label_map)
            written += 1
            _, labels, occluded, invalid = outcome.grids
            stats.append(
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
                image = images.write(job.frame, force)
            if recorder is not None:
                time_s = None if times is None else float(times[job.frame] - times[0])
                recorder.log_voxel_frame(
                    job.frame,
                    labels,
                    invalid,
                    occluded,
                    poses[job.frame],
                    image=image,
                    calib=calib,
                    time_s=time_s,
                )
            report("voxelize", done + 1, len(jobs))
    # 5. Sequence files and the complete manifest.
    nonfinite_total = sum(
        nonfinite[i] if i in nonfinite else _count_nonfinite(source, i) for i in range(n_needed)
    )
    if written or not resume or (read_manifest(sink.manifest_path) or {}).get("complete") is False:
        write_calib(sink.seq_dir / "calib.txt", calib)
        Tr = calib.T_cam_lidar
        write_poses(sink.seq_dir / "poses.txt", Tr @ poses @ np.linalg.inv(Tr))
        if times is not None:
            write_times(sink.seq_dir / "times.txt", times[: len(poses)])
        write_manifest(
            sink.manifest_path,
            command=command,
            config=manifest_config,
            inputs=inputs,
            complete=True,
            label_map=label_map.name,
            pose_source=pose_source,
            deskewed=motions is not None,
            poses_written=len(poses),
            notes=notes,
            pose_jumps=[dataclasses.asdict(j) for j in jumps],
            nonfinite_points_dropped=nonfinite_total,
            frames_skipped_unlabelled=skipped_unlabelled,
            frames=[dataclasses.asdict(s) for s in stats],
            seconds_per_stage={k: round(v, 3) for k, v in timer.seconds.items()},
        )
    return VoxelizeResult(
        out_dir=sink.seq_dir,
        frames=stats,
        written=written,
        reused=reused,
        skipped_unlabelled=skipped_unlabelled,
        pose_jumps=jumps,
        nonfinite_points=nonfinite_total,
        notes=notes,
        seconds=dict(timer.seconds),
    )


def convert_sequence(
    source: ScanSource,
    out_root: Path,
    config: VoxelizeConfig,
    executor: Executor | None = None,
    *,
    force: bool = False,
    progress: ProgressCallback | None = None,
    recorder: RerunRecorder | None = None,
) -> VoxelizeResult:
    """:func:`run` into ``out_root/<source.name>`` and ``out_root/labels/<source.name>``
    (``executor`` None: the default of ``occ_ingest.execution.make_executor``)."""
    from occ_ingest.execution import ExecutionConfig, make_executor

    sink = VaaStuLayout.create(out_root, source.name, config.grid)
    if executor is not None:
        return run(source, sink, config, executor, force=force, progress=progress, recorder=recorder)
    n_frames = len(output_frames(len(source), config.stride, config.frames))
    with contextlib.closing(make_executor(ExecutionConfig(), n_jobs=n_frames)) as default:
        return run(source, sink, config, default, force=force, progress=progress, recorder=recorder)
