"""Pictures and a video of voxel grids without a display (``occ-ingest render``'s library): a PNG per
frame, optionally an MP4, with a model's prediction in the OccOoD paper's panel when ``pred`` is
given; :func:`render_dataset` is the whole command as one call."""

from __future__ import annotations

import contextlib
import math
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from occ_ingest.errors import ConfigError, DependencyError, InputError
from occ_ingest.io import atomic

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from occ_ingest.evaluation.ood_score import OodScoreConfig
    from occ_ingest.view.boxes import ShownBox
    from occ_ingest.view.predictions import ShownPredictions
    from occ_ingest.view.sources import ViewFrame, ViewSource

OOD_GT_OTHER = (205, 205, 205)
"""Colour of non-anomaly voxels in the OoD ground-truth panel."""


@dataclass(frozen=True, kw_only=True)
class RenderConfig:
    """Resolved options of ``occ-ingest render`` (the same defaults)."""

    path: Path
    out: Path
    seq: str | None = None
    frames: str | None = None
    pred: Path | None = None
    from_logits: bool = False
    video: Path | None = None
    fps: float = 10.0
    width: int = 640
    height: int = 360
    label_map: str | None = None
    force: bool = False
    score_config: OodScoreConfig | None = None
    boxes: Path | None = None
    boxes_format: str = "auto"
    boxes_calib: Path | None = None

    def __post_init__(self) -> None:
        if not (64 <= self.width <= 4096 and 64 <= self.height <= 4096):
            raise ConfigError(
                f"--width/--height must be in 64..4096 pixels, got {self.width} x {self.height}"
            )
        if not (math.isfinite(self.fps) and 0 < self.fps <= 120):
            raise ConfigError(f"--fps must be in (0, 120], got {self.fps}")
        if self.video is not None and self.video.suffix.lower() != ".mp4":
            raise ConfigError(f"--video {self.video}: must be an .mp4 file")
        if self.from_logits and self.pred is None:
            raise ConfigError("--from-logits needs --pred")


def frame_classes(frame: ViewFrame, source: ViewSource) -> NDArray[np.uint8]:
    """(X, Y, Z) class ids of a VAA-STU frame (0 empty, 255 ignored), as ``view`` shows them."""
    if frame.voxel_labels is None:
        raise InputError(f"{source.seq_dir / 'voxels'}: frame {frame.index:06d} has no voxel grid")
    labels = np.asarray(frame.voxel_labels)
    if frame.labels_are_classes:
        return labels.astype(np.uint8)
    return np.take(source.label_map.completion_lut(), labels.astype(np.uint16)).astype(np.uint8)


def camera_tile(frame: ViewFrame, width: int, height: int) -> NDArray[np.uint8]:
    """The frame's camera image fitted to a tile (a grey tile saying so when there is none)."""
    from occ_ingest.io import imagecodec
    from occ_ingest.view.render import caption, fit_tile

    if frame.image is None:
        return caption(np.full((height, width, 3), 230, dtype=np.uint8), "no camera image")
    return fit_tile(np.asarray(imagecodec.decode(frame.image), dtype=np.uint8)[:, :, ::-1], width, height)


def frame_picture(
    frame: ViewFrame,
    source: ViewSource,
    shown: ShownPredictions | None,
    width: int,
    height: int,
    boxes: Sequence[ShownBox] = (),
) -> NDArray[np.uint8]:
    """One frame's picture (RGB): [3D | bird's-eye] of the dataset; with a prediction, the paper's
    row [input image | semantic prediction | anomaly score | OoD ground truth] above the bird's-eye
    views [ground truth | prediction | score | legend]. Label ``boxes`` (in the frame's LiDAR frame)
    are drawn on the dataset's 3D and bird's-eye views."""
    from occ_ingest.kernel.labelmap import EMPTY_LABEL
    from occ_ingest.view.colormaps import anomaly_color, grid_colors, score_colors
    from occ_ingest.view.render import birds_eye, caption, chase_camera, fit_tile, render_voxels, score_legend

    camera = chase_camera(source.grid, width, height)
    lm = source.label_map
    classes = frame_classes(frame, source)
    occupied = classes != EMPTY_LABEL
    gt_rgb = grid_colors(classes, lm)
    bev = birds_eye(occupied, gt_rgb)
    if boxes:
        from occ_ingest.view.boxes import draw_boxes_bev, draw_boxes_render

        bev = draw_boxes_bev(bev, boxes, source.grid, scale=2)
    bev_gt = caption(fit_tile(bev, width, height), "bird's-eye: dataset")

    def dataset_view(colors: NDArray[np.uint8]) -> NDArray[np.uint8]:
        view = render_voxels(occupied, colors, camera, source.grid)
        return draw_boxes_render(view, boxes, camera.project) if boxes else view

    if shown is None:
        view = caption(dataset_view(gt_rgb), f"frame {frame.index:06d}")
        return np.concatenate([view, bev_gt], axis=1)
    pf = shown.frame(frame.index)
    summary = shown.summary
    score_rgb = score_colors(pf.display_score, summary.lo, summary.hi)
    ood_rgb = np.empty_like(gt_rgb)
    ood_rgb[:] = OOD_GT_OTHER
    ood_rgb[np.isin(classes, lm.anomaly_classes)] = anomaly_color(lm)
    top = [caption(camera_tile(frame, width, height), f"input image {frame.index:06d}")]
    bottom = [bev_gt]
    if pf.semantics is not None:
        sem_occ = pf.semantics != EMPTY_LABEL
        sem_rgb = grid_colors(pf.semantics, lm)
        top.append(caption(render_voxels(sem_occ, sem_rgb, camera, source.grid), "semantic prediction"))
        bottom.append(caption(fit_tile(birds_eye(sem_occ, sem_rgb), width, height), "bird's-eye: prediction"))
    top.append(caption(render_voxels(pf.shown, score_rgb, camera, source.grid), "anomaly score"))
    top.append(caption(dataset_view(ood_rgb), "OoD ground truth"))
    bottom.append(caption(fit_tile(birds_eye(pf.shown, score_rgb), width, height), "bird's-eye: score"))
    legend = score_legend(summary.lo, summary.hi, summary.threshold, width=min(width, 480))
    bottom.append(caption(fit_tile(legend, width, height), f"score (threshold {summary.threshold:.3g})"))
    while len(bottom) < len(top):
        bottom.append(np.full((height, width, 3), 255, dtype=np.uint8))
    return np.concatenate([np.concatenate(top, axis=1), np.concatenate(bottom[: len(top)], axis=1)], axis=0)


class VideoFile:
    """An MP4 written through OpenCV's VideoWriter to a temporary name, renamed on :meth:`commit`."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path = Path(path)
        self.fps = fps
        self.tmp = self.path.with_name(f".{self.path.stem}.{os.getpid()}.tmp.mp4")
        self._writer: Any = None
        self.frames = 0

    def write(self, rgb: NDArray[np.uint8]) -> None:
        """Append one RGB frame (all frames must have the size of the first)."""
        import cv2

        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fourcc = cv2.VideoWriter.fourcc(*"mp4v")
            self._writer = cv2.VideoWriter(str(self.tmp), fourcc, self.fps, (rgb.shape[1], rgb.shape[0]))
            if not self._writer.isOpened():
                raise DependencyError(f"{self.path}: OpenCV cannot write MP4 (mp4v) video here")
        self._writer.write(np.ascontiguousarray(rgb[:, :, ::-1]))
        self.frames += 1

    def commit(self) -> None:
        """Close the file and move it into place."""
        if self._writer is not None:
            self._writer.release()
            os.replace(self.tmp, self.path)

    def discard(self) -> None:
        """Close and delete the temporary file."""
        if self._writer is not None:
            self._writer.release()
        with contextlib.suppress(FileNotFoundError):
            self.tmp.unlink()


def check_outputs(config: RenderConfig, frames: tuple[int, ...]) -> None:
    """Check the pictures folder and the video path (:mod:`occ_ingest.io.outputs`) and refuse
    existing pictures or video unless ``force`` (before any work)."""
    from occ_ingest.io.outputs import check_file_output, check_folder_output

    check_folder_output(config.out, what="the pictures folder")
    if config.video is not None:
        check_file_output(config.video, force=True, what="the video")
    if config.force:
        return
    if config.video is not None:
        atomic.refuse_existing(config.video, force=False)
    for f in frames:
        atomic.refuse_existing(config.out / f"{f:06d}.png", force=False)


@dataclass(frozen=True)
class RenderResult:
    """What :func:`render_dataset` wrote: the pictures' folder, their frames, the video (or None)."""

    out: Path
    frames: tuple[int, ...]
    video: Path | None


def render_dataset(
    config: RenderConfig, *, progress: Callable[[str, int, int], None] | None = None
) -> RenderResult:
    """Render every selected frame of ``config.path`` to ``config.out/NNNNNN.png`` (and the video),
    staged in a temporary folder and moved into place when all frames are done, with a
    ``manifest.json``. ``progress(stage, done, total)``: stage ``predictions``, then ``frames``.

    Raises:
        InputError: the dataset has no voxel grids (not VAA-STU), or a prediction is bad.
        OutputExistsError: a picture or the video exists and ``config.force`` is False.
    """
    from occ_ingest.io import imagecodec
    from occ_ingest.io.manifest import write_manifest
    from occ_ingest.view.boxes import boxes_in_frame
    from occ_ingest.view.predictions import ShownPredictions
    from occ_ingest.view.sources import iter_frames, open_source

    source = open_source(config.path, seq=config.seq, frames=config.frames, label_map=config.label_map)
    if source.layout != "vaa-stu":
        raise InputError(
            f"{source.seq_dir}: render needs voxel grids (a VAA-STU dataset from occ-ingest stu)"
        )
    check_outputs(config, source.frames)
    box_set = None
    if config.boxes is not None:  # read and checked before anything is written
        from occ_ingest.view.boxes import read_shown_boxes

        box_set = read_shown_boxes(config.boxes, config.boxes_format, config.boxes_calib)
    shown = None
    if config.pred is not None:
        shown = ShownPredictions.open(
            config.pred,
            source,
            from_logits=config.from_logits,
            progress=progress,
            score_config=config.score_config,
        )
    stage = config.out.parent / f".{config.out.name}.{os.getpid()}.tmp"
    movie = VideoFile(config.video, config.fps) if config.video is not None else None
    try:
        stage.mkdir(parents=True)
        size = None
        for done, frame in enumerate(iter_frames(source), start=1):
            boxes = (
                ()
                if box_set is None
                else boxes_in_frame(box_set, frame.index, frame.T_world_lidar, frame.time_s)
            )
            picture = frame_picture(frame, source, shown, config.width, config.height, boxes)
            size = picture.shape
            atomic.write_bytes(
                stage / f"{frame.index:06d}.png", imagecodec.encode_png(picture[:, :, ::-1].copy())
            )
            if movie is not None:
                movie.write(picture)
            if progress is not None:
                progress("frames", done, len(source.frames))
        write_manifest(
            stage / "manifest.json",
            command="render",
            config=config,
            inputs={"dataset": source.seq_dir, "pred": config.pred},
            outputs={"frames": list(source.frames), "size": list(size or ()), "video": config.video},
        )
        config.out.mkdir(parents=True, exist_ok=True)
        for item in sorted(stage.iterdir()):
            os.replace(item, config.out / item.name)
        if movie is not None:
            movie.commit()
    except BaseException:
        if movie is not None:
            movie.discard()
        raise
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return RenderResult(out=config.out, frames=tuple(source.frames), video=config.video)
