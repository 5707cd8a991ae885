"""STU LiDAR sequences -> VAA-STU: SemanticKITTI scene-completion voxels with anomaly labels.

Input (SemanticKITTI layout): ``ROOT/<seq>/velodyne/NNNNNN.bin``, optional ``labels/NNNNNN.label``
(0 unlabeled, 1 inlier, 2 anomaly), ``poses.txt``, ``calib.txt``, ``times.txt``, front-camera images
``port_a_cam_0/NNNNNN.png`` and the STU ``camera_config``. Output: see the README (``OUT/<seq>/voxels``,
``OUT/labels/<seq>``, calib, poses, images, manifest). Behaviour follows jbehley/voxelizer's
``gen_data`` with its release config unless an option says otherwise.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from calib.kitti import KittiCalib, read_calib, write_calib
from occ_ingest import atomic, imagecodec
from occ_ingest.aggregation import ScanFilter, VoxelVote
from occ_ingest.errors import ConfigError, FormatError, InputError, OutputExistsError
from occ_ingest.formats.poses import read_poses, write_poses
from occ_ingest.formats.scan import read_labels, read_scan, scan_point_count, semantic_ids
from occ_ingest.formats.times import read_times, write_times
from occ_ingest.formats.voxels import read_voxel_bits, read_voxel_labels, write_voxel_bits, write_voxel_labels
from occ_ingest.grid import SEMANTIC_KITTI_GRID, VoxelGridSpec
from occ_ingest.labelmap import LabelMap, downsample_labels, load_label_map, remap_completion
from occ_ingest.manifest import config_digest, file_sha256, read_manifest, write_manifest
from occ_ingest.odometry import LidarOdometry, OdometryConfig, PoseJump, implausible_steps
from occ_ingest.visibility import VISIBILITY_MODES, VisibilityMode, occluded_and_invalid

FRAME_NAME = re.compile(r"^(\d{6})\.bin$")
IMAGE_FOLDER = "port_a_cam_0"
CAMERA_CONFIG = "camera_config"
DOWNSAMPLE_SCALES = {"1_2": 2, "1_8": 8}
ANOMALY_RAW_ID = 2
OPEN_END = 2**31 - 1  # the end of a frame range given without one (``--frames 10:``)
PoseSource = Literal["auto", "kiss-icp", "file"]
BinOccupancy = Literal["label", "any"]
# .bin (current scan), .label (majority raw ids), .occluded, .invalid: (X, Y, Z) grids of one frame
FrameGrids = tuple[NDArray[np.bool_], NDArray[np.uint16], NDArray[np.bool_], NDArray[np.bool_]]


@dataclass(frozen=True, kw_only=True)
class StuConfig:
    """Resolved options of ``occ-ingest stu`` (defaults: the reference release config).

    Attributes:
        future: scans after the current one aggregated into each frame (reference: 70).
        stride: an output frame every ``stride`` scans (reference: 5).
        scan_filter: per-scan range gate and ego box.
        poses: ``file`` (input poses.txt, camera convention with the input calib Tr), ``kiss-icp``,
            or ``auto`` (file when the input has poses.txt, else kiss-icp).
        odometry: kiss-icp settings.
        frames: (start, end) scan-index range of the output frames, end exclusive; None = all.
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
    frames: tuple[int, int] | None = None
    label_map: str = "occood"
    camera: str = "port_a_camera_0"
    visibility: VisibilityMode = "reference"
    bin_occupancy: BinOccupancy = "label"
    grid: VoxelGridSpec = SEMANTIC_KITTI_GRID

    def __post_init__(self) -> None:
        if self.future < 0:
            raise ConfigError(f"--future must be >= 0, got {self.future}")
        if self.stride < 1:
            raise ConfigError(f"--stride must be >= 1, got {self.stride}")
        if self.poses not in ("auto", "kiss-icp", "file"):
            raise ConfigError(f"--poses must be kiss-icp or file, got {self.poses!r}")
        if self.visibility not in VISIBILITY_MODES:
            raise ConfigError(f"--visibility must be one of {', '.join(VISIBILITY_MODES)}")
        if self.bin_occupancy not in ("label", "any"):
            raise ConfigError(f"--bin-occupancy must be label or any, got {self.bin_occupancy!r}")
        if self.frames is not None and not 0 <= self.frames[0] < self.frames[1]:
            raise ConfigError(f"--frames must be START:END with 0 <= START < END, got {self.frames}")


@dataclass(frozen=True)
class StuSequence:
    """The files of one input sequence, validated (names, numbering, sizes, label counts)."""

    root: Path
    name: str
    path: Path
    scans: tuple[Path, ...]
    labels: tuple[Path, ...] | None
    poses_file: Path | None
    calib_file: Path | None
    times_file: Path | None
    images: tuple[Path | None, ...]
    camera_config: Path | None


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
class StuResult:
    """What a conversion did (``seconds``: wall time per stage)."""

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

    def add(self, other: StageTimer) -> None:
        """Add another timer's seconds (a frame computed on a worker thread)."""
        for stage, seconds in other.seconds.items():
            self.seconds[stage] = self.seconds.get(stage, 0.0) + seconds


def find_sequences(root: Path) -> dict[str, Path]:
    """Sequence folders (holding ``velodyne/``) under ``root`` or ``root/sequences``, by name."""
    found: dict[str, Path] = {}
    for base in (root, root / "sequences"):
        if base.is_dir():
            for child in sorted(base.iterdir()):
                if (child / "velodyne").is_dir():
                    found.setdefault(child.name, child)
    return found


def _numbered(folder: Path, suffix: str) -> dict[int, Path]:
    files = {}
    for path in folder.glob(f"*{suffix}"):
        stem = path.name[: -len(suffix)]
        if not re.fullmatch(r"\d{6}", stem):
            raise InputError(f"{path}: name is not a 6-digit frame number + {suffix}")
        files[int(stem)] = path
    return files


def open_sequence(root: Path, name: str, camera_config: Path | None = None) -> StuSequence:
    """Find and validate sequence ``name`` under ``root``; raise InputError/FormatError when broken."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: dataset root not found")
    sequences = find_sequences(root)
    if name not in sequences:
        listed = ", ".join(sequences) or "none"
        raise InputError(f"{root}: no sequence {name!r} (sequences with velodyne/ found: {listed})")
    path = sequences[name]
    scans = _numbered(path / "velodyne", ".bin")
    if not scans:
        raise InputError(f"{path / 'velodyne'}: no NNNNNN.bin scans")
    numbers = sorted(scans)
    missing = sorted(set(range(numbers[-1] + 1)) - set(numbers))
    if missing:
        raise InputError(
            f"{path / 'velodyne'}: scan numbering has gaps "
            f"(missing {', '.join(f'{m:06d}' for m in missing[:5])}"
            f"{' ...' if len(missing) > 5 else ''}); expected 000000..{numbers[-1]:06d}"
        )
    scan_paths = tuple(scans[i] for i in numbers)
    for scan in scan_paths:
        if scan_point_count(scan) == 0:
            raise InputError(f"{scan}: empty scan (0 points)")
    labels: tuple[Path, ...] | None = None
    if (path / "labels").is_dir() and any((path / "labels").glob("*.label")):
        label_files = _numbered(path / "labels", ".label")
        for index, scan in enumerate(scan_paths):
            label = label_files.get(index)
            if label is None:
                raise InputError(
                    f"{path / 'labels' / f'{index:06d}.label'}: missing (one label file per scan)"
                )
            size, n_points = label.stat().st_size, scan_point_count(scan)
            if size % 4:
                raise FormatError(f"{label}: size {size} bytes is not a multiple of 4 (one uint32 per point)")
            if size // 4 != n_points:
                raise FormatError(f"{label}: {size // 4} labels, expected {n_points} (one uint32 per point)")
        labels = tuple(label_files[i] for i in range(len(scan_paths)))
    images = tuple(
        p if (p := path / IMAGE_FOLDER / f"{i:06d}.png").is_file() else None for i in range(len(scan_paths))
    )
    if camera_config is None:
        for candidate in (path / CAMERA_CONFIG, root / CAMERA_CONFIG):
            if candidate.is_dir():
                camera_config = candidate
                break
    elif not Path(camera_config).is_dir():
        raise InputError(f"{camera_config}: camera configuration folder not found")

    def optional(file: str) -> Path | None:
        return path / file if (path / file).is_file() else None

    return StuSequence(
        root=root,
        name=name,
        path=path,
        scans=scan_paths,
        labels=labels,
        poses_file=optional("poses.txt"),
        calib_file=optional("calib.txt"),
        times_file=optional("times.txt"),
        images=images,
        camera_config=Path(camera_config) if camera_config is not None else None,
    )


def output_frames(n_scans: int, stride: int, frames: tuple[int, int] | None) -> list[int]:
    """Output frame numbers: every ``stride``-th scan from 0 (the last one the stride reaches too)."""
    start, end = frames if frames is not None else (0, n_scans)
    return [t for t in range(0, n_scans, stride) if start <= t < min(end, n_scans)]


@dataclass
class _Scan:
    xyz_rows: NDArray[np.float32]  # (3, M) gated points, LiDAR frame, rows x, y, z (the vote's layout)
    label_values: NDArray[np.int64]  # (L,) distinct raw semantic ids of the gated points, sorted
    label_index: NDArray[np.int8] | NDArray[np.int16]  # (M,) index of each point's raw id in label_values
    n_raw: int
    labelled: bool  # any raw point with a label > 0 (the reference's frame test)


def _finite_rows(points: NDArray[np.floating]) -> NDArray[np.bool_]:
    """(N,) rows of an (N, >=3) scan whose x, y and z are finite (column by column:
    ``np.isfinite(points[:, :3]).all(axis=1)`` on the strided view is ~10x slower)."""
    return np.isfinite(points[:, 0]) & np.isfinite(points[:, 1]) & np.isfinite(points[:, 2])


class _ScanCache:
    """Sliding window of gated scans: each scan is read and filtered once."""

    def __init__(
        self, sequence: StuSequence, scan_filter: ScanFilter, timer: StageTimer | None = None
    ) -> None:
        self.sequence = sequence
        self.scan_filter = scan_filter
        self.timer = timer or StageTimer()
        self._cache: dict[int, _Scan] = {}
        self._nonfinite: dict[int, int] = {}

    def get(self, index: int) -> _Scan:
        if index not in self._cache:
            with self.timer("read"):
                self._cache[index] = self._load(index)
        return self._cache[index]

    def evict_before(self, index: int) -> None:
        for key in [k for k in self._cache if k < index]:
            del self._cache[key]

    def nonfinite_points(self, n_scans: int) -> int:
        """NaN/inf points dropped from scans 0..n_scans-1 (scans not loaded yet are counted now)."""
        for index in range(n_scans):
            if index not in self._nonfinite:
                raw = read_scan(self.sequence.scans[index])
                self._nonfinite[index] = len(raw) - int(np.count_nonzero(_finite_rows(raw)))
        return sum(self._nonfinite[i] for i in range(n_scans))

    def _load(self, index: int) -> _Scan:
        path = self.sequence.scans[index]
        raw = read_scan(path)
        if self.sequence.labels is not None:
            labels = semantic_ids(read_labels(self.sequence.labels[index], expected_count=len(raw)))
        else:
            labels = np.zeros(len(raw), dtype=np.uint16)
        xyz = raw[:, :3]
        n_finite = int(np.count_nonzero(_finite_rows(xyz)))
        if n_finite == 0:
            raise InputError(f"{path}: no finite points")
        self._nonfinite[index] = len(raw) - n_finite
        keep = self.scan_filter.keep(xyz)  # non-finite rows fail the gates
        kept_labels = labels[keep]
        # The distinct raw ids and each point's index among them (np.unique without its sort).
        values = np.flatnonzero(np.bincount(kept_labels))
        index_of = np.zeros(
            values[-1] + 1 if values.size else 0,
            dtype=np.int8 if values.size < 128 else np.int16 if values.size < 32768 else np.int32,
        )
        index_of[values] = np.arange(values.size)
        return _Scan(
            xyz_rows=np.stack([np.compress(keep, xyz[:, axis]) for axis in range(3)]),
            label_values=values.astype(np.int64),
            label_index=index_of[kept_labels],
            n_raw=len(raw),
            labelled=bool(np.any(labels > 0)),
        )


def _T_lidar_from_camera_poses(
    poses_cam: NDArray[np.float64], Tr: NDArray[np.float64]
) -> NDArray[np.float64]:
    """LiDAR poses T = Tr^-1 P Tr from KITTI camera-convention poses P (N, 4, 4), world = scan 0."""
    T = np.linalg.inv(Tr) @ poses_cam @ Tr
    return np.linalg.inv(T[0]) @ T


def _resolve_calib(sequence: StuSequence, config: StuConfig, notes: list[str]) -> KittiCalib:
    if sequence.camera_config is not None:
        from calib.stu import stu_kitti_calib

        return stu_kitti_calib(sequence.camera_config, config.camera)
    if sequence.calib_file is not None:
        notes.append(f"no camera configuration: calib.txt copied from {sequence.calib_file}")
        return read_calib(sequence.calib_file)
    notes.append("no camera configuration and no calib.txt: identity P0..P3 and Tr written")
    return KittiCalib.from_camera(np.eye(3, 4), np.eye(4))


def _input_Tr(sequence: StuSequence) -> NDArray[np.float64]:
    return read_calib(sequence.calib_file).T_cam_lidar if sequence.calib_file is not None else np.eye(4)


def load_or_estimate_poses(
    sequence: StuSequence,
    config: StuConfig,
    n_needed: int,
    on_scan: Callable[[int], None] | None = None,
) -> tuple[NDArray[np.float64], str]:
    """(N, 4, 4) LiDAR poses (world = scan 0) for the first ``n_needed`` scans, and their source."""
    source = config.poses
    if source == "auto":
        source = "file" if sequence.poses_file is not None else "kiss-icp"
    if source == "file":
        if sequence.poses_file is None:
            raise InputError(
                f"{sequence.path / 'poses.txt'}: missing (--poses file needs it; or use --poses kiss-icp)"
            )
        poses_cam = read_poses(sequence.poses_file)
        if len(poses_cam) != len(sequence.scans):
            raise FormatError(
                f"{sequence.poses_file}: {len(poses_cam)} poses, "
                f"expected {len(sequence.scans)} (one per scan)"
            )
        return _T_lidar_from_camera_poses(poses_cam, _input_Tr(sequence)), "file"
    odometry = LidarOdometry(config.odometry)
    poses = []
    for index in range(n_needed):
        raw = read_scan(sequence.scans[index])
        try:
            poses.append(odometry.register(raw[_finite_rows(raw)]))
        except InputError as err:  # name the scan file in the one-line message
            raise InputError(f"{sequence.scans[index]}: {err}") from err
        if on_scan is not None:
            on_scan(index)
    return np.stack(poses), "kiss-icp"


def _frame_paths(out_seq: Path, labels_dir: Path, frame: int) -> dict[str, Path]:
    stem = f"{frame:06d}"
    paths = {
        suffix: out_seq / "voxels" / f"{stem}{suffix}"
        for suffix in (".bin", ".label", ".invalid", ".occluded")
    }
    paths["1_1"] = labels_dir / f"{stem}_1_1.npy"
    for scale in DOWNSAMPLE_SCALES:
        paths[scale] = labels_dir / f"{stem}_{scale}.npy"
    return paths


def voxelize_frame(
    frame: int,
    window: list[int],
    cache: _ScanCache,
    poses: NDArray[np.float64],
    config: StuConfig,
    timer: StageTimer | None = None,
) -> FrameGrids:
    """Voxel grids of one output frame.

    Args:
        frame: the current scan index t.
        window: scan indices aggregated: t, then the future scans (the reference's last frame holds
            t alone: its future list is t itself).
        cache: gated scans.
        poses: (N, 4, 4) LiDAR poses, world = scan 0.

    Returns:
        ``.bin`` (X, Y, Z) bool of the current scan, ``.label`` majority raw ids, ``.occluded`` and
        ``.invalid`` bool grids.
    """
    grid = config.grid
    timer = timer or StageTimer()
    T_frame_world = np.linalg.inv(poses[frame])
    for scan_index in window:
        cache.get(scan_index)
    current = cache.get(frame)
    with timer("aggregate"):
        current_vote = VoxelVote(grid, current.label_values)
        current_vote.add(current.xyz_rows, current.label_values, current.label_index, np.eye(4))
        current_occupied, current_labels = current_vote.result()
        bin_grid = current_labels != 0 if config.bin_occupancy == "label" else current_occupied
        del current_vote
        aggregated = VoxelVote(grid, np.unique(np.concatenate([cache.get(s).label_values for s in window])))
        for scan_index in window:
            scan = cache.get(scan_index)
            aggregated.add(
                scan.xyz_rows, scan.label_values, scan.label_index, T_frame_world @ poses[scan_index]
            )
        occupied, labels = aggregated.result()
        future = window[1:] or [frame]
        origins = np.stack([(T_frame_world @ poses[s])[:3, 3] for s in [frame, *future]])
    with timer("visibility"):
        occluded, invalid = occluded_and_invalid(occupied, origins, grid, mode=config.visibility)
    return bin_grid, labels, occluded, invalid


def _frame_jobs(n_frames: int) -> int:
    """Frames computed at once: one per core (at most 8; each holds its own grids, ~50-150 MB). A
    frame's visibility walks are sequential (the reference's order), so frames are the parallel unit."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(8, cores, n_frames))


def _done(value: Any) -> Future[Any]:
    """A completed future holding ``value`` (the sequential path of the frame pipeline)."""
    future: Future[Any] = Future()
    future.set_result(value)
    return future


def _write_frame(
    paths: dict[str, Path],
    grids: FrameGrids,
    label_map: LabelMap,
    grid: VoxelGridSpec,
) -> None:
    bin_grid, labels, occluded, invalid = grids
    target = remap_completion(labels, invalid, label_map)
    for scale, factor in DOWNSAMPLE_SCALES.items():
        atomic.save_npy(paths[scale], downsample_labels(target, factor))
    atomic.save_npy(paths["1_1"], target)
    write_voxel_bits(paths[".bin"], bin_grid, grid)
    write_voxel_bits(paths[".occluded"], occluded, grid)
    write_voxel_bits(paths[".invalid"], invalid, grid)
    # The .label file last: downstream tools list frames by globbing voxels/*.label.
    write_voxel_labels(paths[".label"], labels, grid)


def _stats_from_files(
    frame: int, paths: dict[str, Path], n_points: int, n_scans: int, grid: VoxelGridSpec
) -> FrameStats:
    labels = read_voxel_labels(paths[".label"], grid)
    invalid = read_voxel_bits(paths[".invalid"], grid)
    return FrameStats(
        frame=frame,
        scans=n_scans,
        points=n_points,
        occupied=int(np.count_nonzero(labels)),
        anomaly=int(np.count_nonzero(labels == ANOMALY_RAW_ID)),
        invalid=int(np.count_nonzero(invalid)),
        skipped=True,
    )


class _FrontImages:
    """Undistorted front-camera images of the output frames (``image/port_a_cam_0/NNNNNN.png``)."""

    def __init__(self, sequence: StuSequence, out_seq: Path, camera: str) -> None:
        self.sequence = sequence
        self.folder = out_seq / "image" / IMAGE_FOLDER
        self._camera = None
        if sequence.camera_config is not None and any(sequence.images):
            from calib.stu import load_stu_camera

            self._camera = load_stu_camera(sequence.camera_config, camera)

    def write(self, frame: int, force: bool) -> bytes | None:
        """Write frame ``frame``'s undistorted PNG (unless it exists); return its bytes, or None."""
        source = self.sequence.images[frame]
        if self._camera is None or source is None:
            return None
        import cv2

        target = self.folder / f"{frame:06d}.png"
        if target.exists() and not force:
            return target.read_bytes()
        image = cv2.imread(str(source), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise FormatError(f"{source}: not a readable PNG image")
        data = imagecodec.encode_png(self._camera.undistort(image))
        atomic.write_bytes(target, data)
        return data


def _check_existing(out_seq: Path, digest: str, force: bool) -> bool:
    """True when the output exists from the same config (resume); refuse other configs without force."""
    manifest_path = out_seq / "manifest.json"
    manifest = read_manifest(manifest_path)
    if manifest is None:
        if not force and (out_seq / "voxels").is_dir() and any((out_seq / "voxels").iterdir()):
            raise OutputExistsError(
                f"{out_seq}: voxels exist without a manifest.json; use --force to overwrite"
            )
        return False
    if manifest.get("config_digest") == digest:
        return True
    if not force:
        raise OutputExistsError(
            f"{manifest_path}: output was made with another config (digest {manifest.get('config_digest')}, "
            f"now {digest}); use --force to overwrite or choose another --out"
        )
    return False


ProgressCallback = Callable[[str, int, int], None]


def convert_sequence(
    sequence: StuSequence,
    out_root: Path,
    config: StuConfig,
    force: bool = False,
    progress: ProgressCallback | None = None,
    recorder: Any = None,
) -> StuResult:
    """Voxelize one STU sequence into ``out_root`` (see the module docstring for the layout).

    Args:
        sequence: validated input (:func:`open_sequence`).
        out_root: dataset root; writes ``<seq>/...`` and ``labels/<seq>/...`` below it.
        config: resolved options.
        force: redo frames that exist, and overwrite output made with another config.
        progress: called as (stage, done, total) while working.
        recorder: optional viewer recorder with ``log_voxel_frame`` (``--rerun``).
    """
    label_map = load_label_map(config.label_map)
    out_seq = Path(out_root) / sequence.name
    labels_dir = Path(out_root) / "labels" / sequence.name
    n_scans = len(sequence.scans)
    frames = output_frames(n_scans, config.stride, config.frames)
    if not frames:
        first, last = config.frames or (0, n_scans)
        shown = f"{first}:{last if last < OPEN_END else ''}"
        raise ConfigError(
            f"--frames {shown} selects no output frame of {n_scans} scans (stride {config.stride})"
        )
    inputs = {
        "root": sequence.root,
        "sequence": sequence.path,
        "scans": len(sequence.scans),
        "labels": sequence.labels is not None,
        "poses_file": sequence.poses_file,
        "calib_file": sequence.calib_file,
        "camera_config": sequence.camera_config,
        "checksums": {
            str(p.relative_to(sequence.path)): file_sha256(p)
            for p in (sequence.poses_file, sequence.calib_file, sequence.times_file)
            if p is not None
        },
    }
    digest = config_digest({"config": config, "inputs": inputs})
    resume = _check_existing(out_seq, digest, force) and not force
    notes: list[str] = []
    calib = _resolve_calib(sequence, config, notes)
    timer = StageTimer()
    cache = _ScanCache(sequence, config.scan_filter, timer)
    n_needed = min(n_scans, frames[-1] + config.future + 1)

    def report(stage: str, done: int, total: int) -> None:
        if progress is not None:
            progress(stage, done, total)

    with timer("odometry"):
        poses, pose_source = load_or_estimate_poses(
            sequence, config, n_needed, lambda i: report("odometry", i + 1, n_needed)
        )
    times = read_times(sequence.times_file) if sequence.times_file is not None else None
    if times is not None and len(times) != n_scans:
        raise FormatError(f"{sequence.times_file}: {len(times)} times, expected {n_scans} (one per scan)")
    jumps = implausible_steps(
        poses, None if times is None else times[: len(poses)], config.odometry.max_speed
    )

    images = _FrontImages(sequence, out_seq, config.camera)
    if not resume:
        # Record the config before the first frame, so that an interrupted run resumes (not refused).
        # Its config_digest is that of {"config", "inputs"}: the ``digest`` resumes compare against.
        write_manifest(
            out_seq / "manifest.json",
            command="occ-ingest stu",
            config={"config": config, "inputs": inputs},
            inputs=inputs,
            complete=False,
        )
    stats: list[FrameStats] = []
    skipped_unlabelled: list[int] = []
    written = reused = 0
    computing: dict[int, Future[tuple[FrameGrids, StageTimer]]] = {}
    jobs = _frame_jobs(len(frames))
    pool = ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="stu-frame") if jobs > 1 else None

    def window_of(frame: int) -> list[int]:
        return [frame, *range(frame + 1, min(n_scans, frame + config.future + 1))]

    def compute(frame: int) -> tuple[FrameGrids, StageTimer]:
        frame_timer = StageTimer()
        return voxelize_frame(frame, window_of(frame), cache, poses, config, frame_timer), frame_timer

    def start(frame: int) -> None:
        for scan_index in window_of(frame):  # read in this thread; the workers only look scans up
            cache.get(scan_index)
        computing[frame] = pool.submit(compute, frame) if pool is not None else _done(compute(frame))

    def kept(paths: dict[str, Path]) -> bool:
        """A frame an interrupted run already wrote completely (resuming)."""
        return resume and all(p.exists() for p in paths.values())

    def needs_compute(frame: int) -> bool:
        cache.evict_before(min([frame, *computing]))  # frames started earlier keep their windows
        if kept(_frame_paths(out_seq, labels_dir, frame)):
            return False
        window = window_of(frame)
        return sequence.labels is None or any(cache.get(s).labelled for s in window[1:] or window)

    todo = (f for f in frames if needs_compute(f))  # lazy: reads scans only as frames start
    try:
        # Frames differ in cost (fewer future scans near the end): with twice as many started as
        # workers, a worker that finishes early takes the next frame while an older one still runs.
        for _ in range(2 * jobs if pool is not None else 1):
            if (frame := next(todo, None)) is not None:
                start(frame)
        for done, frame in enumerate(frames):
            window = window_of(frame)
            paths = _frame_paths(out_seq, labels_dir, frame)
            if frame not in computing:
                if kept(paths):
                    current = cache.get(frame)
                    stats.append(_stats_from_files(frame, paths, current.n_raw, len(window), config.grid))
                    images.write(frame, False)  # an interrupted run may have stopped before the image
                    reused += 1
                else:
                    skipped_unlabelled.append(frame)
                report("voxelize", done + 1, len(frames))
                continue
            grids, frame_timer = computing.pop(frame).result()
            timer.add(frame_timer)
            with timer("write"):
                _write_frame(paths, grids, label_map, config.grid)
            written += 1
            _, labels, occluded, invalid = grids
            stats.append(
                FrameStats(
                    frame=frame,
                    scans=len(window),
                    points=cache.get(frame).n_raw,
                    occupied=int(np.count_nonzero(labels)),
                    anomaly=int(np.count_nonzero(labels == ANOMALY_RAW_ID)),
                    invalid=int(np.count_nonzero(invalid)),
                )
            )
            with timer("images"):
                image = images.write(frame, force)
            if recorder is not None:
                time_s = None if times is None else float(times[frame] - times[0])
                recorder.log_voxel_frame(
                    frame, labels, invalid, occluded, poses[frame], image=image, calib=calib, time_s=time_s
                )
            if (frame_next := next(todo, None)) is not None:
                start(frame_next)
            report("voxelize", done + 1, len(frames))
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)

    nonfinite = cache.nonfinite_points(n_needed)
    if written or not resume or (read_manifest(out_seq / "manifest.json") or {}).get("complete") is False:
        write_calib(out_seq / "calib.txt", calib)
        Tr = calib.T_cam_lidar
        write_poses(out_seq / "poses.txt", Tr @ poses @ np.linalg.inv(Tr))
        if times is not None:
            write_times(out_seq / "times.txt", times[: len(poses)])
        write_manifest(
            out_seq / "manifest.json",
            command="occ-ingest stu",
            config={"config": config, "inputs": inputs},
            inputs=inputs,
            complete=True,
            label_map=label_map.name,
            pose_source=pose_source,
            poses_written=len(poses),
            notes=notes,
            pose_jumps=[dataclasses.asdict(j) for j in jumps],
            nonfinite_points_dropped=nonfinite,
            frames_skipped_unlabelled=skipped_unlabelled,
            frames=[dataclasses.asdict(s) for s in stats],
            seconds_per_stage={k: round(v, 3) for k, v in timer.seconds.items()},
        )
    return StuResult(
        out_dir=out_seq,
        frames=stats,
        written=written,
        reused=reused,
        skipped_unlabelled=skipped_unlabelled,
        pose_jumps=jumps,
        nonfinite_points=nonfinite,
        notes=notes,
        seconds=dict(timer.seconds),
    )
