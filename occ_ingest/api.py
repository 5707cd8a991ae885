"""The Python API: one call per command, with the command's defaults, and a dataset frame read back.

Every call here does what the command of the same name does (the same library call, the same
defaults, the same output lock and manifest), without the progress display::

    import occ_ingest as oi

    with oi.open_source("drive.mcap") as source:           # any LiDAR recording
        result = oi.voxelize(source, "out")                # = occ-ingest voxelize drive.mcap --out out
    frame = oi.load_frame("out", "drive", 0)               # voxels, labels, masks, targets, calib, pose

Frames and units: points are (N, 3) float32 metres in the LiDAR frame; voxel grids are
(256, 256, 32) arrays in (X, Y, Z) C order of the 0.2 m SemanticKITTI grid in front of the
LiDAR (``SEMANTIC_KITTI_GRID``); poses are (4, 4) float64 in the KITTI camera convention of
``poses.txt``. Errors are :class:`~occ_ingest.errors.OccIngestError` and its subclasses.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np
from numpy.typing import NDArray

from occ_ingest.calib.kitti import KittiCalib, read_calib
from occ_ingest.dataset.vaa_stu import VaaStuLayout, read_gt_labels
from occ_ingest.errors import InputError
from occ_ingest.execution.config import ExecutionConfig
from occ_ingest.formats.poses import read_poses
from occ_ingest.grid import SEMANTIC_KITTI_GRID, VoxelGridSpec
from occ_ingest.pipeline.voxelize import VoxelizeConfig, VoxelizeResult
from occ_ingest.scan_source import OpenSource, ScanSource, SourceOptions

if TYPE_CHECKING:
    from typing import Any

    from occ_ingest.augment.config import AugmentConfig, AugmentRow
    from occ_ingest.converters.datasets.extract import ExtractConfig, ExtractResult
    from occ_ingest.converters.stereo.bag2kitti import Bag2KittiConfig, Bag2KittiResult
    from occ_ingest.converters.stereo.zed_video import Zed2KittiConfig, Zed2KittiResult
    from occ_ingest.evaluation.evaluate import EvalConfig
    from occ_ingest.pipeline.cameras import CameraConfig
    from occ_ingest.view.live import RerunTargets
    from occ_ingest.view.viewer import RerunRecorder

# (stage, done, total), as the commands' progress bars show it.
Progress = Callable[[str, int, int], None]


def open_source(
    path: str | Path,
    *,
    source: str | None = None,
    seq: str | None = None,
    topic: str | None = None,
    meta: str | Path | None = None,
    labels: str | Path | None = None,
    tf_lidar_frame: str | None = None,
    pose_frame: str | None = None,
) -> OpenSource:
    """Open a LiDAR recording as ``voxelize`` / ``extract`` do: a SemanticKITTI/STU folder, an Ouster
    ``.pcap``/``.osf``, or a ROS 1/2 bag (``source`` None: recognised from the path).

    ``seq`` picks a sequence of a dataset folder, ``topic`` a bag's LiDAR topic, ``meta`` the Ouster
    metadata JSON, ``labels`` a folder of ``NNNNNN.label`` files; ``tf_lidar_frame`` and
    ``pose_frame`` name a bag's TF frames of the LiDAR and of its trajectory (``--tf-lidar-frame``,
    ``--pose-frame``: ``VoxelizeConfig(poses="tf")``). The source is a context manager:
    ``with open_source(...) as s:`` closes its files at the end (a source left open closes itself
    when garbage-collected).
    """
    from occ_ingest.converters.lidar.registry import open_source as open_registered

    options = SourceOptions(
        topic=topic,
        meta=None if meta is None else Path(meta),
        labels=None if labels is None else Path(labels),
        sequence=seq,
        tf_lidar_frame=tf_lidar_frame,
        pose_frame=pose_frame,
    )
    return cast(OpenSource, open_registered(Path(path), options, source))


def voxelize(
    source: ScanSource | str | Path,
    out: str | Path = "vaa-stu",
    *,
    seq: str | None = None,
    config: VoxelizeConfig | None = None,
    cameras: CameraConfig | str | Sequence[str] | None = None,
    execution: ExecutionConfig | None = None,
    force: bool = False,
    rerun: str | Path | RerunTargets | None = None,
    recorder: RerunRecorder | None = None,
    progress: Progress | None = None,
) -> VoxelizeResult:
    """``occ-ingest voxelize``: voxelize one sequence into ``out/<seq>`` and ``out/labels/<seq>``.

    ``source``: an open :class:`ScanSource` or a path (:func:`open_source`; closed again here).
    ``seq``: the output sequence name (default: the source's). ``config`` (default: the command's
    defaults, the reference release config with deskewing), ``execution`` (default: threads, one
    per core up to 8). ``rerun``: also log the frames to this ``.rrd``; ``recorder``: to a
    :class:`~occ_ingest.view.viewer.RerunRecorder` of your own. Reruns resume as the command does.

    ``cameras`` (``--camera`` and the other camera options): None, the command's default, uses the
    recording's only image topic or left/right pair (bags) or its ``image_2/`` (+ ``image_3/``,
    KITTI folders); a topic or folder name, or two (a stereo pair: ``image_2``, ``image_3``);
    ``"none"``: no camera; or a :class:`~occ_ingest.pipeline.cameras.CameraConfig` with the other
    options (``calib``, ``tf_lidar_frame``, ``tf_camera_frame``, ``max_offset_s``, ``grid_frame``,
    ``kitti_size``). With a camera each output frame is paired with a camera frame and its grid built
    at the camera's stamp; ``image_2`` (+ ``image_3``), ``calib.txt`` and ``times.txt`` follow.
    """
    from occ_ingest.converters.stereo.rig import open_camera_run
    from occ_ingest.execution.config import make_executor
    from occ_ingest.pipeline.batch import PRELOAD, convert_sequence
    from occ_ingest.pipeline.voxelize import output_frames

    config = config or VoxelizeConfig()
    camera_config = _camera_config(cameras)
    if isinstance(source, str | Path):
        with open_source(source, seq=seq, tf_lidar_frame=camera_config.tf_lidar_frame) as opened:
            return voxelize(
                opened,
                out,
                seq=seq,
                config=config,
                cameras=camera_config,
                execution=execution,
                force=force,
                rerun=rerun,
                recorder=recorder,
                progress=progress,
            )
    camera_run, _ = open_camera_run(source, camera_config)  # (the manifest's cameras section says which)
    n_frames = len(output_frames(len(source), config.stride, config.frames))
    executor = make_executor(execution or ExecutionConfig(), n_jobs=n_frames, preload=PRELOAD)
    try:
        return convert_sequence(
            source,
            Path(out),
            config,
            executor,
            name=seq,
            force=force,
            rerun=_targets(rerun),
            recorder=recorder,
            progress=progress,
            cameras=camera_run,
        )
    finally:
        executor.close()


def _camera_config(cameras: CameraConfig | str | Sequence[str] | None) -> CameraConfig:
    """``voxelize(cameras=...)`` as a config (None: the recording's own camera, as the command)."""
    from occ_ingest.pipeline.cameras import CameraConfig

    if isinstance(cameras, CameraConfig):
        return cameras
    if cameras is None:
        return CameraConfig()
    return CameraConfig(cameras=(cameras,) if isinstance(cameras, str) else tuple(cameras))


def _targets(rerun: str | Path | RerunTargets | None) -> RerunTargets | None:
    """``rerun=`` as ``--rerun`` takes it: an ``.rrd`` path or a viewer's URL, or parsed targets."""
    from occ_ingest.view.live import RerunTargets, parse_targets

    if rerun is None or isinstance(rerun, RerunTargets):
        return rerun
    return parse_targets([str(rerun)])


def extract(
    source: ScanSource | str | Path,
    out: str | Path,
    *,
    seq: str | None = None,
    config: ExtractConfig | None = None,
    force: bool = False,
    progress: Progress | None = None,
) -> ExtractResult:
    """``occ-ingest extract``: write a LiDAR recording as a SemanticKITTI/STU sequence folder
    ``out/<seq>`` (``velodyne/*.bin``, labels, ``times.txt``, with poses ``poses.txt`` and
    ``calib.txt``). ``config`` default: the command's (no poses)."""
    from occ_ingest.converters.datasets.extract import ExtractConfig
    from occ_ingest.converters.datasets.extract import extract as extract_source

    if isinstance(source, str | Path):
        with open_source(source, seq=seq) as opened:
            return extract(opened, out, seq=seq, config=config, force=force, progress=progress)
    return extract_source(
        source, Path(out), seq or source.name, config or ExtractConfig(), force=force, progress=progress
    )


def bag_to_kitti(
    bags: str | Path | Sequence[str | Path],
    out: str | Path,
    config: Bag2KittiConfig | None = None,
    *,
    force: bool = False,
    rerun: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Bag2KittiResult:
    """``occ-ingest bag2kitti``: a stereo ROS bag (a ``.bag``, several for a split bag, a ROS 2
    folder, ``.db3`` or ``.mcap``) to ``out/sequences/<seq>`` (rectified ``image_2``/``image_3``,
    ``calib.txt``, ``times.txt``, ``poses.txt``). ``config`` default: the command's."""
    from occ_ingest.converters.stereo.bag2kitti import Bag2KittiConfig, convert_bag

    paths = [Path(bags)] if isinstance(bags, str | Path) else [Path(b) for b in bags]
    return convert_bag(
        paths,
        Path(out),
        config or Bag2KittiConfig(),
        force=force,
        progress=progress,
        rerun=None if rerun is None else Path(rerun),
    )


def zed_to_kitti(
    video: str | Path,
    conf: str | Path,
    out: str | Path,
    config: Zed2KittiConfig | None = None,
    *,
    force: bool = False,
    rerun: str | Path | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> Zed2KittiResult:
    """``occ-ingest zed2kitti``: a ZED side-by-side video (or a camera index such as ``"0"``)
    rectified with the factory ``.conf`` to ``out/sequences/<seq>``. ``config`` default: the
    command's."""
    from occ_ingest.converters.stereo.zed_video import Zed2KittiConfig, convert_zed

    return convert_zed(
        str(video),
        Path(conf),
        Path(out),
        config or Zed2KittiConfig(),
        force=force,
        progress=progress,
        rerun=None if rerun is None else Path(rerun),
    )


def evaluate(
    config: EvalConfig, *, force: bool = False, progress: Callable[[int, int], None] | None = None
) -> dict[str, Any]:
    """``occ-ingest eval``: score the predictions ``config.pred`` against the dataset ``config.gt``
    (``EvalConfig(gt, pred)`` holds the command's defaults); writes ``config.json_path`` and
    ``config.plot_path`` when set (refusing other-config files without ``force``) and returns the
    metrics (AuROC, AuPRC, FPR95, regional AuPRC_r, IoU, mIoU) as the JSON holds them."""
    from occ_ingest.evaluation.evaluate import evaluate as run_evaluation
    from occ_ingest.evaluation.report import check_outputs, write_json, write_plot

    check_outputs(config, force)
    result = run_evaluation(config, progress)
    if config.json_path is not None:
        write_json(config, result)
    if config.plot_path is not None:
        write_plot(config, result)
    return result


def augment_dataset(
    dataset: str | Path,
    out: str | Path,
    rows: Sequence[AugmentRow] | str | Path,
    config: AugmentConfig | None = None,
    *,
    force: bool = False,
    progress: Callable[[int, int], None] | None = None,
    rerun: str | Path | RerunTargets | None = None,
) -> list[dict[str, Any]]:
    """``occ-ingest augment``: insert painted objects into a VAA-STU dataset, writing a new one at
    ``out``. ``rows``: the objects (``AugmentRow``: seq, frame, edited image, mask, depth maps) or a
    ``--batch`` CSV/JSON file; ``config`` default: the command's; ``rerun``: also log each frame to
    this ``.rrd`` or viewer URL (or parsed targets). Returns the inserted objects' records (as the
    manifest holds them)."""
    from occ_ingest.augment.config import AugmentConfig
    from occ_ingest.augment.run import run_augment

    batch: Sequence[AugmentRow] | Path = Path(rows) if isinstance(rows, str | Path) else rows
    return run_augment(
        Path(dataset),
        Path(out),
        batch,
        config or AugmentConfig(),
        force=force,
        progress=progress,
        rerun=_targets(rerun),
    )


@dataclass(frozen=True)
class DatasetFrame:
    """One frame of a VAA-STU / SemanticKITTI dataset, read back (:func:`load_frame`).

    Attributes:
        seq, frame: where it was read.
        voxels: (X, Y, Z) bool, ``voxels/NNNNNN.bin`` (occupancy of the current scan).
        labels: (X, Y, Z) uint16, ``voxels/NNNNNN.label`` (aggregated raw labels), or None.
        invalid, occluded: (X, Y, Z) bool masks, or None when the dataset has none.
        target: (X, Y, Z) uint8 ``labels/<seq>/NNNNNN_1_1.npy`` (255 = invalid), or None.
        image: (H, W, 3) uint8 RGB camera image of the frame (``image_2/`` or STU's front
            camera), or None.
        calib: the sequence's ``calib.txt``, or None.
        pose: (4, 4) float64 row ``frame`` of ``poses.txt`` (KITTI camera convention), or None.
        grid: the voxel grid.
    """

    seq: str
    frame: int
    voxels: NDArray[np.bool_]
    labels: NDArray[np.uint16] | None
    invalid: NDArray[np.bool_] | None
    occluded: NDArray[np.bool_] | None
    target: NDArray[np.uint8] | None
    image: NDArray[np.uint8] | None
    calib: KittiCalib | None
    pose: NDArray[np.float64] | None
    grid: VoxelGridSpec = SEMANTIC_KITTI_GRID


def load_frame(
    dataset: str | Path, seq: str, frame: int, grid: VoxelGridSpec = SEMANTIC_KITTI_GRID
) -> DatasetFrame:
    """Read frame ``frame`` of sequence ``seq`` of a dataset written by ``stu`` / ``voxelize`` (or
    the semantic-kitti-api layout ``DATASET/sequences/<seq>``): voxels, labels, masks, the
    ``1_1`` target, the camera image, calibration and pose (see :class:`DatasetFrame`).

    Raises:
        InputError: no such sequence or frame (the ``.bin`` is missing).
        FormatError: a file of the frame has the wrong size.
    """
    from occ_ingest.io import imagecodec

    layout = VaaStuLayout.find(Path(dataset), seq, grid)
    if layout is None:
        raise InputError(f"{dataset}: no sequence {seq!r} (expected {seq}/voxels or sequences/{seq}/voxels)")
    if not layout.voxel_path(frame, ".bin").is_file():
        raise InputError(f"{layout.voxel_path(frame, '.bin')}: no such frame")

    def bits(suffix: str) -> NDArray[np.bool_] | None:
        return layout.read_bits(frame, suffix) if layout.voxel_path(frame, suffix).is_file() else None

    target_path = layout.target_path(frame)
    image_path = next(
        (
            p
            for folder in (layout.seq_dir / "image_2", layout.image_dir)
            for p in sorted(folder.glob(f"{frame:06d}.*"))
        ),
        None,
    )
    image = None
    if image_path is not None:
        decoded = imagecodec.decode(image_path.read_bytes())
        image = np.ascontiguousarray(decoded[..., ::-1])  # BGR -> RGB
    calib_path, poses_path = layout.seq_dir / "calib.txt", layout.seq_dir / "poses.txt"
    poses = read_poses(poses_path) if poses_path.is_file() else None
    voxels = bits(".bin")
    assert voxels is not None
    return DatasetFrame(
        seq=seq,
        frame=frame,
        voxels=voxels,
        labels=layout.read_labels(frame) if layout.voxel_path(frame, ".label").is_file() else None,
        invalid=bits(".invalid"),
        occluded=bits(".occluded"),
        target=read_gt_labels(target_path, grid)
        if target_path is not None and target_path.is_file()
        else None,
        image=image,
        calib=read_calib(calib_path) if calib_path.is_file() else None,
        pose=poses[frame] if poses is not None and frame < len(poses) else None,
        grid=grid,
    )
