"""Log a dataset to Rerun (``occ-ingest view``'s library): voxels by class, scans, trajectory, cameras
and, with predictions, their scores; :func:`view_dataset` is the whole command as one call."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from occ_ingest.errors import ConfigError
from occ_ingest.io.outputs import check_file_output

if TYPE_CHECKING:
    from occ_ingest.evaluation.ood_score import OodScoreConfig
    from occ_ingest.view.sources import ViewFrame
    from occ_ingest.view.viewer import RerunRecorder


@dataclass(frozen=True, kw_only=True)
class ViewConfig:
    """Resolved options of ``occ-ingest view`` (the same defaults)."""

    path: Path
    seq: str | None = None
    frames: str | None = None
    save: Path | None = None
    spawn: bool = False
    serve: bool = False
    voxel_style: str = "points"
    masks: str = "coarse"
    jpeg_quality: int = 85
    project: bool = True
    label_map: str | None = None
    force: bool = False
    pred: Path | None = None
    threshold: float | None = None
    from_logits: bool = False
    bind: str = "127.0.0.1"
    web_port: int = 9090
    grpc_port: int = 9876
    connect: tuple[str, ...] = ()
    score_config: OodScoreConfig | None = None
    boxes: Path | None = None
    boxes_format: str = "auto"
    boxes_calib: Path | None = None

    def __post_init__(self) -> None:
        import math

        from occ_ingest.view.live import check_serve_address, check_url
        from occ_ingest.view.viewer import MASK_STYLES, VOXEL_STYLES

        if self.threshold is not None and not math.isfinite(self.threshold):
            raise ConfigError(f"--threshold must be a finite number, got {self.threshold}")
        if (self.threshold is not None or self.from_logits) and self.pred is None:
            raise ConfigError("--threshold and --from-logits need --pred")
        for url in self.connect:
            check_url(url)
        check_serve_address(self.bind, self.web_port, self.grpc_port)

        if self.voxel_style not in VOXEL_STYLES:
            raise ConfigError(f"--voxels must be one of {', '.join(VOXEL_STYLES)}, got {self.voxel_style!r}")
        if self.masks not in MASK_STYLES:
            raise ConfigError(f"--masks must be one of {', '.join(MASK_STYLES)}, got {self.masks!r}")
        if not 0 <= self.jpeg_quality <= 100:
            raise ConfigError(
                f"--jpeg-quality must be in 0..100 (0 keeps the files' bytes), got {self.jpeg_quality}"
            )
        if self.save is not None and self.save.suffix != ".rrd":
            raise ConfigError(f"--save {self.save}: a Rerun recording must end in .rrd")


def default_rrd_path(path: Path, seq: str) -> Path:
    """``./<folder>_<seq>.rrd`` in the current directory (inputs are never written to)."""
    name = Path(path).resolve().name or "dataset"
    return Path.cwd() / (f"{name}.rrd" if name == seq else f"{name}_{seq}.rrd")


def log_frame(recorder: RerunRecorder, frame: ViewFrame, layout: str, calib: object) -> None:
    """Send one loaded frame to the recorder with the call its layout needs."""
    from occ_ingest.calib.kitti import KittiCalib

    cal = calib if isinstance(calib, KittiCalib) else None
    if layout == "stereo":
        assert cal is not None
        if frame.image is None:
            return
        recorder.log_stereo_frame(
            frame.index,
            frame.image,
            cal,
            depth=frame.depth,
            T_world_cam=frame.T_world_cam,
            right_png_bytes=frame.right_image,
            points=frame.points,
            time_s=frame.time_s,
        )
        return
    image_used = False
    if frame.voxel_labels is not None:
        recorder.log_voxel_frame(
            frame.index,
            frame.voxel_labels,
            frame.invalid,
            frame.occluded,
            frame.T_world_lidar,
            image=frame.image,
            calib=cal,
            time_s=frame.time_s,
            labels_are_classes=frame.labels_are_classes,
        )
        image_used = True
    if frame.points is not None:
        recorder.log_scan(
            frame.index,
            frame.points,
            frame.point_labels,
            frame.T_world_lidar,
            time_s=frame.time_s,
            image=None if image_used else frame.image,
            calib=None if image_used else cal,
        )


@dataclass(frozen=True)
class ViewResult:
    """What :func:`view_dataset` logged: the .rrd written (None when only spawned/served), the
    number of frames, the layout and sequence shown."""

    path: Path | None
    frames: int
    layout: str
    seq: str
    notes: tuple[str, ...] = field(default=())


ViewProgress = Callable[[str, int, int], None]
"""Called as (stage, done, total): stage ``predictions`` (reading them), then ``frames``."""


def view_dataset(
    config: ViewConfig,
    *,
    progress: ViewProgress | None = None,
    notes: Callable[[str], None] | None = None,
    serving: Callable[[str], None] | None = None,
) -> ViewResult:
    """Log the dataset of ``config`` to its Rerun targets (the .rrd, by default
    ``./<folder>_<seq>.rrd`` when nothing else is asked for).

    ``notes`` gets the source's notes before any work; with ``config.serve``, ``serving(url)`` is
    called once everything is logged, while the web viewer still serves (it returns to stop it;
    without ``serving``, :func:`serve_until_stopped` waits for Ctrl-C).
    """
    from occ_ingest.view.live import serve_until_stopped
    from occ_ingest.view.predictions import ShownPredictions
    from occ_ingest.view.sources import iter_frames, open_source
    from occ_ingest.view.viewer import CAM, CAM_RIGHT, RerunRecorder

    source = open_source(config.path, seq=config.seq, frames=config.frames, label_map=config.label_map)
    for note in source.notes:
        if notes is not None:
            notes(note)
    target = config.save
    if target is None and not (config.spawn or config.serve or config.connect):
        target = default_rrd_path(config.path, source.seq)
    if target is not None:
        check_file_output(target, force=config.force, what="the Rerun recording")
    box_set = None
    if config.boxes is not None:  # read and checked before anything is written
        from occ_ingest.view.boxes import read_shown_boxes

        box_set = read_shown_boxes(config.boxes, config.boxes_format, config.boxes_calib)
    shown = None
    description = source.describe()
    n_frames = len(source.frames)
    if config.pred is not None:
        # Every prediction is read and checked before anything is written.
        shown = ShownPredictions.open(
            config.pred,
            source,
            from_logits=config.from_logits,
            threshold=config.threshold,
            progress=progress,
            score_config=config.score_config,
        )
        description += shown.describe()
    recorder = RerunRecorder(
        target,
        source.label_map,
        grid=source.grid,
        voxel_style=config.voxel_style,
        masks=config.masks,
        jpeg_quality=config.jpeg_quality or None,
        project=config.project,
        spawn=config.spawn,
        serve=config.serve,
        force=config.force,
        description=description,
        app_id=f"occ_ingest_{source.layout}_{source.seq}",
        web_port=config.web_port,
        grpc_port=config.grpc_port,
        bind=config.bind,
        connect=config.connect,
        cameras=(CAM, CAM_RIGHT) if source.right_dir is not None else (CAM,),
    )
    with recorder:
        if source.poses_lidar is not None:
            recorder.log_trajectory(source.poses_lidar)
        for done, frame in enumerate(iter_frames(source), start=1):
            log_frame(recorder, frame, source.layout, source.calib)
            if box_set is not None:
                from occ_ingest.view.boxes import boxes_in_frame

                recorder.log_boxes(
                    frame.index, boxes_in_frame(box_set, frame.index, frame.T_world_lidar, frame.time_s)
                )
            if shown is not None:
                recorder.log_prediction_frame(frame.index, shown.frame(frame.index), shown.summary)
            if progress is not None:
                progress("frames", done, n_frames)
        recorder.finish()
        if config.serve:
            assert recorder.web_url is not None
            (serving or (lambda url: serve_until_stopped()))(recorder.web_url)
    return ViewResult(
        path=recorder.path, frames=n_frames, layout=source.layout, seq=source.seq, notes=tuple(source.notes)
    )
