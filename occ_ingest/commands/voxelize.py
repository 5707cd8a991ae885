"""``occ-ingest voxelize SOURCE --out OUT``: any LiDAR recording to VAA-STU scene-completion voxels."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from occ_ingest.commands.box_options import (
    BoxesCalibOption,
    BoxesFormatOption,
    BoxesOption,
    GroundMarginOption,
    open_box_labelling,
)
from occ_ingest.commands.lidar_options import (
    PANEL_AGG,
    VoxelizeOptions,
    convert_sequences,
    convert_with_progress,
    with_voxelize_options,
)
from occ_ingest.commands.source_options import (
    LabelsOption,
    MetaOption,
    SeqOption,
    SourceArgument,
    SourceNameOption,
    TopicOption,
    open_cli_source,
)
from occ_ingest.converters.lidar.folder import find_sequences
from occ_ingest.errors import ConfigError
from occ_ingest.pipeline.batch import parse_sequences
from occ_ingest.pipeline.cameras import CameraConfig

if TYPE_CHECKING:
    from occ_ingest.pipeline.cameras import CameraRun
    from occ_ingest.scan_source import ScanSource

PANEL_CAMERA = "Cameras (image_2 / image_3, calib.txt, times.txt at the camera's stamp)"
CameraOption = Annotated[
    list[str] | None,
    typer.Option(
        "--camera",
        help="Camera image topic (bag) or folder (image_2, image_3, port_a_cam_0) -> image_2; a second "
        "--camera (the right one of a stereo pair) -> image_3, rectified as bag2kitti does. Default: the "
        "recording's only image topic or left/right pair (bags; several are listed), image_2/ (+ image_3/) "
        "of a KITTI folder; none: no camera.",
        rich_help_panel=PANEL_CAMERA,
    ),
]
CalibOption = Annotated[
    Path | None,
    typer.Option(
        "--calib",
        help="Calibration overriding the recording's (any format `calib convert` reads): a KITTI calib.txt "
        "gives Tr and P2 (moved to image_2's own camera), the others the camera intrinsics.",
        rich_help_panel=PANEL_CAMERA,
    ),
]
TfLidarOption = Annotated[
    str | None,
    typer.Option(
        "--tf-lidar-frame",
        help="TF frame of the LiDAR, for Tr and the poses from /tf (default: its messages' header.frame_id).",
        rich_help_panel=PANEL_CAMERA,
    ),
]
TfCameraOption = Annotated[
    str | None,
    typer.Option(
        "--tf-camera-frame",
        help="TF optical frame of image_2's camera (default: its images' header.frame_id).",
        rich_help_panel=PANEL_CAMERA,
    ),
]
MaxOffsetOption = Annotated[
    str | None,
    typer.Option(
        "--max-camera-offset",
        help="Largest camera-LiDAR offset an output frame is paired across (50ms, 0.05s; bare numbers "
        "are ms). Frames without a camera frame within it are skipped and listed. Default: half the "
        "camera's period.",
        rich_help_panel=PANEL_CAMERA,
    ),
]
GridFrameOption = Annotated[
    str,
    typer.Option(
        "--grid-frame",
        help="lidar: the grid along the LiDAR's x axis (SemanticKITTI, VAA-STU); camera: x along the "
        "camera's optical axis on the LiDAR's horizontal plane, z up (for rotated LiDAR mounts).",
        rich_help_panel=PANEL_CAMERA,
    ),
]
KittiSizeOption = Annotated[
    bool,
    typer.Option(
        "--kitti-size",
        help="Resize images uniformly to KITTI's focal length and cut a 1220x370 window around the "
        "principal point (the calibration follows exactly), as bag2kitti.",
        rich_help_panel=PANEL_CAMERA,
    ),
]


@with_voxelize_options
def voxelize(
    options: VoxelizeOptions,
    source: SourceArgument,
    seq: SeqOption = None,
    source_name: SourceNameOption = None,
    topic: TopicOption = None,
    meta: MetaOption = None,
    labels: LabelsOption = None,
    deskew: Annotated[
        bool,
        typer.Option(
            "--deskew/--no-deskew",
            help="With per-point times (Ouster, most PointCloud2 drivers): motion-compensate each "
            "scan, with kiss-icp poses to its last point (the instant of its kiss-icp pose, for "
            "odometry and aggregation alike), with tf or file poses along the recorded trajectory. "
            "No effect on scans without per-point times.",
            rich_help_panel=PANEL_AGG,
        ),
    ] = True,
    pose_frame: Annotated[
        str | None,
        typer.Option(
            "--pose-frame",
            help="Fixed TF frame a bag's LiDAR trajectory is read in (--poses tf; default: the first "
            "of odom, map, world with a /tf path to the LiDAR frame).",
            rich_help_panel=PANEL_AGG,
        ),
    ] = None,
    boxes: BoxesOption = None,
    boxes_format: BoxesFormatOption = "auto",
    boxes_calib: BoxesCalibOption = None,
    ground_margin: GroundMarginOption = 0.03,
    camera: CameraOption = None,
    calib: CalibOption = None,
    tf_lidar_frame: TfLidarOption = None,
    tf_camera_frame: TfCameraOption = None,
    max_camera_offset: MaxOffsetOption = None,
    grid_frame: GridFrameOption = "lidar",
    kitti_size: KittiSizeOption = False,
) -> int:
    """Voxelize a LiDAR recording into VAA-STU / SemanticKITTI scene-completion voxels.

    The same pipeline and defaults as occ-ingest stu (the reference release config) for any source:
    aggregates each output scan with its future scans (the recording's poses, a bag's /tf odometry,
    else kiss-icp), votes the majority raw label per voxel, traces .occluded/.invalid from the
    sensor origins and writes OUT/<seq>/voxels, OUT/labels/<seq>/*_1_{1,2,8}.npy, calib.txt,
    poses.txt and manifest.json. SOURCE is recognised from the path: a SemanticKITTI/STU folder, an
    Ouster .pcap or .osf, a ROS 1, ROS 2 or MCAP bag.

    Reruns resume; --jobs / --executor choose where frames are computed (the bytes written do not
    depend on it). --seq all or --seq 125,144-148 converts several sequences of a dataset folder; one
    with bad input fails alone (exit 1 at the end).

    With a camera (a bag's image topic or left/right pair, a KITTI folder's image_2/), each output
    frame is paired with the nearest camera frame and its grid is built in the LiDAR frame at the
    camera's stamp; OUT/<seq>/image_2 (+ image_3), calib.txt (Tr from TF, P2 = [K | 0]) and
    times.txt (camera stamps) follow, for each sequence of a --seq list too.

    --boxes FILE labels the points with 3D boxes first (anomalies in your own drive, see
    occ-ingest boxes template).

    Examples:
      occ-ingest voxelize drive.pcap --out vaa-stu
      occ-ingest voxelize drive.mcap --camera /camera/image_raw --out dataset
      occ-ingest voxelize drive/ --boxes boxes.json --out vaa-own
    """
    options = dataclasses.replace(options, deskew=deskew)
    options.config(), options.execution()  # bad options fail before the source is read
    if pose_frame is not None and options.poses in ("kiss-icp", "file"):
        raise ConfigError(f"--pose-frame reads the poses from /tf: it needs --poses tf (not {options.poses})")
    names = None if seq is None else parse_sequences(seq, lambda: list(find_sequences(source)))
    if names is not None and boxes is not None:
        raise ConfigError("--boxes labels one recording: give one --seq")
    camera_config = _camera_config(
        camera, calib, tf_lidar_frame, tf_camera_frame, max_camera_offset, grid_frame, kitti_size
    )
    if names is not None:
        return convert_sequences(
            names,
            lambda name: open_cli_source(
                source,
                name,
                source_name,
                topic,
                meta,
                labels,
                tf_lidar_frame=tf_lidar_frame,
                pose_frame=pose_frame,
            ),
            options,
            "occ-ingest voxelize",
            open_cameras=lambda name, opened: _sequence_cameras(name, opened, camera_config),
        )
    if seq is not None:  # else the source's name, checked once it is open (before any work too)
        from occ_ingest.pipeline.batch import check_outputs

        check_outputs(options.out, [seq], rerun=options.rerun_targets(), force=options.force)
    opened = open_cli_source(
        source, seq, source_name, topic, meta, labels, tf_lidar_frame=tf_lidar_frame, pose_frame=pose_frame
    )
    from occ_ingest.converters.stereo.rig import open_camera_run

    cameras, notes = open_camera_run(opened, camera_config, source)
    for note in notes:
        typer.echo(f"note: {note}", err=True)
    labelling = open_box_labelling(boxes, opened, boxes_format, boxes_calib, ground_margin)
    options = dataclasses.replace(options, boxes=labelling)
    convert_with_progress(opened, options, "occ-ingest voxelize", seq=seq, cameras=cameras)
    return 0


def _sequence_cameras(name: str, source: ScanSource, config: CameraConfig) -> CameraRun | None:
    """The cameras of sequence ``name`` of a batch (printing which, as for one sequence)."""
    from occ_ingest.converters.stereo.rig import open_camera_run

    cameras, notes = open_camera_run(source, config)
    for note in notes:
        typer.echo(f"note: sequence {name}: {note}", err=True)
    return cameras


def _camera_config(
    camera: list[str] | None,
    calib: Path | None,
    tf_lidar_frame: str | None,
    tf_camera_frame: str | None,
    max_camera_offset: str | None,
    grid_frame: str,
    kitti_size: bool,
) -> CameraConfig:
    """The camera options as a config (a bad value fails naming its option)."""
    from occ_ingest.converters.stereo.bag2kitti import parse_duration_ns

    offset = (
        None
        if max_camera_offset is None
        else parse_duration_ns(max_camera_offset, "--max-camera-offset") * 1e-9
    )
    try:
        return CameraConfig(
            cameras=tuple(camera or ()),
            max_offset_s=offset,
            calib=calib,
            tf_lidar_frame=tf_lidar_frame,
            tf_camera_frame=tf_camera_frame,
            grid_frame=grid_frame,  # type: ignore[arg-type]  # validated by CameraConfig
            kitti_size=kitti_size,
        )
    except ConfigError as err:
        field, _, rest = str(err).partition(" ")
        raise ConfigError(f"--{field.replace('_', '-')} {rest}") from err


def register(app: typer.Typer) -> None:
    """Add ``voxelize`` to the app."""
    app.command("voxelize")(voxelize)
