"""Rerun logging for inspection: the only module that imports ``rerun`` (rerun-sdk 0.46).

Entity tree (``T_a_b`` maps frame b into frame a, metres):

- ``world``: static ViewCoordinates (z up for a LiDAR world, RDF when the world is a camera frame)
  and the label map's AnnotationContext (class ids -> names, colours); ``world/trajectory``: static
  LineStrips3D of the ego positions.
- ``world/ego``: Transform3D per frame, T_world_lidar (the world is the LiDAR frame of the first
  scan); ``world/ego/lidar``: static axes (the LiDAR sensor of the rig);
  ``world/ego/lidar/points``: the scan, Points3D with class ids.
- ``world/ego/voxels/{semantic,anomaly,invalid,occluded}``: occupied voxels by class (Points3D of
  voxel-sized radii, or VoxelGridMap cubes), anomaly voxels again as bright Boxes3D, and the
  invalid / occluded masks (their surface by default) as separate toggleable entities.
- ``world/ego/cam`` (and ``world/ego/cam_right``): static Transform3D (camera from LiDAR) and
  Pinhole; ``.../image`` the encoded image, ``.../projected`` voxels or points projected into it
  (Points2D with class ids), ``.../depth`` a DepthImage.
- ``world/ego/inserted`` (augment): a labelled box around each inserted object (how it was placed),
  ``.../voxels`` its voxels; ``world/ego/cam/inserted`` them projected into the image.
- ``metrics/<name>``: per-frame Scalars (occupied, anomaly, invalid, occluded, points).

Timelines: ``frame`` (sequence: the frame number of the file names) and ``time`` (seconds from
times.txt: a duration, or a timestamp when the values look like Unix epoch seconds).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import socket
import subprocess
import tempfile
import threading
import time
import urllib.parse
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np

# The SDK's Rust side logs to stderr (a lost viewer gives several ERROR lines); the recorder
# reports what matters once, as a warning, so it stays quiet unless the user asks (RUST_LOG).
os.environ.setdefault("RUST_LOG", "off")
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray

from occ_ingest.calib.kitti import KittiCalib
from occ_ingest.errors import ConfigError, DependencyError, FormatError, OccIngestError
from occ_ingest.formats.scan import semantic_ids
from occ_ingest.grid import SEMANTIC_KITTI_GRID, VoxelGridSpec
from occ_ingest.io import imagecodec
from occ_ingest.io.outputs import check_file_output
from occ_ingest.kernel.labelmap import EMPTY_LABEL, LabelMap
from occ_ingest.view.colormaps import (
    class_height_table,
    class_palette,
    display_colors,
    grid_colors,
    plain_classes,
    score_colors,
)
from occ_ingest.view.geometry import (
    block_any,
    flat_voxel_centers,
    lidar_poses_from_kitti,
    mask_surface,
    project_points,
    split_projection,
    voxel_set,
)
from occ_ingest.view.predictions import PredictionFrame, ScoreSummary
from occ_ingest.view.render import birds_eye, birds_eye_columns, column_tops, score_legend

if TYPE_CHECKING:
    from occ_ingest.view.boxes import ShownBox
    from occ_ingest.view.live import RerunTargets

WORLD = "world"
TRAJECTORY = "world/trajectory"
EGO = "world/ego"
LIDAR = "world/ego/lidar"
SCAN = "world/ego/lidar/points"
VOXELS = "world/ego/voxels"
CAM = "world/ego/cam"
CAM_RIGHT = "world/ego/cam_right"
PRED = "world/ego/pred"
BOXES = "world/ego/boxes"
INSERTED = "world/ego/inserted"
BEV = "bev"
LEGEND = "legend"
LOOK_TARGET = "world/ego/look_target"
SCORES = "scores"
METRICS = "metrics"
DESCRIPTION = "description"

VOXEL_STYLES = ("points", "cubes")
MASK_STYLES = ("coarse", "surface", "all", "off")
MASK_BLOCK = 2
"""``coarse`` masks are drawn at this many voxels per block edge (0.4 m for the default grid)."""
INVALID_COLOR = (150, 90, 220)
OCCLUDED_COLOR = (60, 140, 170)
ANOMALY_BOX_COLOR = (255, 40, 40)
FALSE_POSITIVE_COLOR = (255, 170, 0)
FALSE_NEGATIVE_COLOR = (170, 0, 255)
INSERTED_COLOR = (255, 140, 0)
UNIX_EPOCH_THRESHOLD_S = 1e8
"""times.txt values above this (1973) are taken as Unix timestamps, below as durations."""


def annotation_context(label_map: LabelMap) -> rr.AnnotationContext:
    """AnnotationContext of a label map: one (id, name, colour) per class, 255 'ignored' included."""
    names = label_map.class_names()
    colors = display_colors(label_map)
    ids = sorted(set(names) | set(colors))
    return rr.AnnotationContext(
        [(i, names.get(i, f"class {i}"), colors.get(i, (128, 128, 128))) for i in ids]
    )


def new_recording(app_id: str = "occ_ingest") -> rr.RecordingStream:
    """A fresh RecordingStream (no global state), without wall-clock log time (reproducible files)."""
    rec = rr.RecordingStream(app_id, recording_id=uuid.uuid4())
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    return rec


def set_frame_time(rec: rr.RecordingStream, frame_index: int, time_s: float | None = None) -> None:
    """Stamp following logs with ``frame`` = frame_index and, when known, ``time`` (seconds)."""
    rec.set_time("frame", sequence=int(frame_index))
    if time_s is not None and np.isfinite(time_s):
        if time_s > UNIX_EPOCH_THRESHOLD_S:
            rec.set_time("time", timestamp=float(time_s))
        else:
            rec.set_time("time", duration=float(time_s))


def log_world(rec: rr.RecordingStream, *, z_up: bool = True) -> None:
    """Static world axes: RIGHT_HAND_Z_UP (LiDAR world) or RDF (a camera frame used as world)."""
    coords = rr.ViewCoordinates.RIGHT_HAND_Z_UP if z_up else rr.ViewCoordinates.RDF
    rec.log(WORLD, coords, static=True)


def log_annotation_context(rec: rr.RecordingStream, label_map: LabelMap) -> None:
    """Static class names and colours of ``label_map`` at ``world`` (applies to every entity below)."""
    rec.log(WORLD, annotation_context(label_map), static=True)


def log_description(rec: rr.RecordingStream, markdown: str) -> None:
    """Static markdown text describing the recording (source, config, class table)."""
    rec.log(DESCRIPTION, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN), static=True)


def log_ego_transform(rec: rr.RecordingStream, T_world_lidar: NDArray[np.floating]) -> None:
    """Ego pose of the current frame: (4, 4) T_world_lidar on ``world/ego``."""
    T = np.asarray(T_world_lidar, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise FormatError(f"T_world_lidar must be a finite 4 x 4 matrix, got shape {T.shape}")
    rec.log(EGO, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))


def log_trajectory(rec: rr.RecordingStream, T_world_lidar: NDArray[np.floating]) -> None:
    """Static trajectory: one line through the (N, 4, 4) poses' positions at ``world/trajectory``."""
    poses = np.asarray(T_world_lidar, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or poses.shape[0] < 1:
        raise FormatError(f"trajectory must be (N, 4, 4) poses, got shape {poses.shape}")
    positions = poses[:, :3, 3].astype(np.float32)
    rec.log(TRAJECTORY, rr.LineStrips3D([positions], colors=[(255, 200, 0)], radii=[0.05]), static=True)


def log_lidar_rig(rec: rr.RecordingStream, axis_length: float = 1.0) -> None:
    """Static axes of the ego frame and of the LiDAR sensor (identity: the ego frame is the LiDAR frame)."""
    rec.log(EGO, rr.TransformAxes3D(axis_length * 2.0), static=True)
    rec.log(LIDAR, rr.TransformAxes3D(axis_length), static=True)


def camera_from_lidar(P: NDArray[np.floating], T_cam0_lidar: NDArray[np.floating]) -> NDArray[np.float64]:
    """(4, 4) T_cam_lidar of the camera of projection P = K [I | t] (KITTI rectified), given Tr."""
    _, T_cam_cam0 = split_projection(P)
    return T_cam_cam0 @ np.asarray(T_cam0_lidar, dtype=np.float64)


def log_camera(
    rec: rr.RecordingStream,
    entity: str,
    *,
    P: NDArray[np.floating],
    T_cam0_lidar: NDArray[np.floating],
    width: int,
    height: int,
) -> None:
    """Static camera of the rig: Transform3D (camera from LiDAR) and Pinhole (K, RDF, width x height)."""
    K, _ = split_projection(P)
    T = camera_from_lidar(P, T_cam0_lidar)
    rec.log(
        entity,
        rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3], relation=rr.TransformRelation.ChildFromParent),
        static=True,
    )
    rec.log(
        entity,
        rr.Pinhole(
            image_from_camera=K,
            width=int(width),
            height=int(height),
            camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=2.0,
        ),
        static=True,
    )


def log_image(rec: rr.RecordingStream, entity: str, data: bytes) -> None:
    """Encoded PNG/JPEG bytes, passed through undecoded, at ``<entity>/image``."""
    rec.log(f"{entity}/image", rr.EncodedImage(contents=data, media_type=imagecodec.media_type(data)))


def log_depth(rec: rr.RecordingStream, entity: str, depth_mm: NDArray[np.integer]) -> None:
    """(H, W) uint16 depth in millimetres (0 = no depth) at ``<entity>/depth``."""
    depth = np.asarray(depth_mm)
    if depth.ndim != 2:
        raise FormatError(f"depth must be an (H, W) image, got shape {depth.shape}")
    rec.log(f"{entity}/depth", rr.DepthImage(depth.astype(np.uint16), meter=1000.0))


def log_projected(
    rec: rr.RecordingStream,
    entity: str,
    points_lidar: NDArray[np.floating],
    class_ids: NDArray[np.integer] | None,
    *,
    P: NDArray[np.floating],
    T_cam0_lidar: NDArray[np.floating],
    width: int,
    height: int,
    cell_px: int = 4,
    colors: NDArray[np.uint8] | None = None,
    name: str = "projected",
) -> int:
    """Project LiDAR-frame points (voxel centres, a scan) into the camera: Points2D at ``<entity>/<name>``
    with their class ids or (N, 3) RGB ``colors``.

    Only the nearest point per ``cell_px`` pixel cell is kept. Returns the number logged.
    """
    proj = project_points(points_lidar, P, T_cam0_lidar, width, height, cell_px=cell_px)
    ids = None if class_ids is None else np.asarray(class_ids, dtype=np.uint16)[proj.index]
    rgb = None if colors is None else np.asarray(colors, dtype=np.uint8)[proj.index]
    rec.log(
        f"{entity}/{name}",
        rr.Points2D(proj.uv, radii=rr.Radius.ui_points(2.0), class_ids=ids, colors=rgb, draw_order=10.0),
    )
    return int(proj.index.size)


@dataclass(frozen=True)
class VoxelStats:
    """Counts of one voxel frame (full masks, not their drawn surface)."""

    occupied: int
    anomaly: int
    invalid: int
    occluded: int

    def as_dict(self) -> dict[str, float]:
        """Name -> value, as logged under ``metrics/``."""
        return {
            "occupied": self.occupied,
            "anomaly": self.anomaly,
            "invalid": self.invalid,
            "occluded": self.occluded,
        }


@dataclass(frozen=True)
class VoxelTables:
    """Colour and class lookups of one label map on one grid, built once (a recorder's frames then
    only index them): ``display`` (65536, 3) display colours (grey for unknown ids; cubes),
    ``by_height`` (256, Z, 3) :func:`~occ_ingest.view.colormaps.class_height_table`, ``palette``
    (256, 3) :func:`~occ_ingest.view.colormaps.class_palette`, the anomaly and plain class ids."""

    display: NDArray[np.uint8]
    by_height: NDArray[np.uint8]
    palette: NDArray[np.uint8]
    anomaly: NDArray[np.uint16]
    plain: NDArray[np.int64]

    @classmethod
    def of(cls, label_map: LabelMap, grid: VoxelGridSpec = SEMANTIC_KITTI_GRID) -> VoxelTables:
        display = np.full((0x10000, 3), 128, dtype=np.uint8)
        for cid, rgb in display_colors(label_map).items():
            display[cid] = rgb
        return cls(
            display=display,
            by_height=class_height_table(label_map, grid.dims[2]),
            palette=class_palette(label_map),
            anomaly=np.asarray(label_map.anomaly_classes, dtype=np.uint16),
            plain=np.asarray(plain_classes(label_map), dtype=np.int64),
        )

    def mostly_plain(self, class_ids: NDArray[np.integer]) -> bool:
        """:func:`~occ_ingest.view.colormaps.mostly_plain` of the (N,) class ids of occupied voxels."""
        return bool(class_ids.size and np.count_nonzero(np.isin(class_ids, self.plain)) * 2 > class_ids.size)

    def colors(
        self, class_ids: NDArray[np.integer], z: NDArray[np.integer], *, by_height: bool
    ) -> NDArray[np.uint8]:
        """(N, 3) RGB of voxels of (N,) ``class_ids`` in layers (N,) ``z`` (``voxel_colors``)."""
        cls = np.asarray(class_ids).astype(np.uint8, copy=False)
        if not by_height:
            return self.palette[cls]
        n_z = self.by_height.shape[1]  # one flat gather: ~4x faster than indexing two axes
        return np.take(self.by_height.reshape(-1, 3), cls.astype(np.intp) * n_z + z, axis=0)


def _log_voxels(
    rec: rr.RecordingStream,
    entity: str,
    centers: NDArray[np.float32],
    class_ids: NDArray[np.uint16] | None,
    *,
    color: tuple[int, int, int] | NDArray[np.uint8] | None,
    grid: VoxelGridSpec,
    style: str,
    radius_scale: float,
    palette: NDArray[np.uint8],
) -> None:
    if style == "points":
        rec.log(
            entity,
            rr.Points3D(
                centers, radii=grid.voxel_size * 0.5 * radius_scale, class_ids=class_ids, colors=color
            ),
        )
        return
    index = np.floor((centers - np.asarray(grid.min_corner)) / grid.voxel_size).astype(np.int32)
    if color is not None:
        colors = np.asarray(color, dtype=np.uint8).reshape(-1, 3)
    else:
        colors = palette[np.asarray(class_ids)]
    rec.log(
        entity,
        rr.VoxelGridMap(
            index,
            [grid.voxel_size] * 3,
            colors=colors,
            translation=grid.min_corner,
        ),
    )


def _check_styles(style: str, masks: str) -> None:
    if style not in VOXEL_STYLES:
        raise ConfigError(f"voxel style must be one of {', '.join(VOXEL_STYLES)}, got {style!r}")
    if masks not in MASK_STYLES:
        raise ConfigError(f"mask style must be one of {', '.join(MASK_STYLES)}, got {masks!r}")


def log_voxel_grid(
    rec: rr.RecordingStream,
    classes: NDArray[np.integer],
    invalid: NDArray[np.bool_] | None,
    occluded: NDArray[np.bool_] | None,
    label_map: LabelMap,
    *,
    grid: VoxelGridSpec = SEMANTIC_KITTI_GRID,
    style: str = "points",
    masks: str = "coarse",
) -> tuple[VoxelStats, NDArray[np.float32], NDArray[np.uint16]]:
    """Log one voxel frame under ``world/ego/voxels``.

    Args:
        classes: (X, Y, Z) class ids (0 empty, not logged; 255 ignored, logged as class 255).
        invalid, occluded: (X, Y, Z) bool masks or None.
        label_map: gives the anomaly classes (also drawn as bright boxes).
        grid: geometry (voxel centres in the LiDAR frame, metres).
        style: ``points`` (spheres of voxel size, class ids) or ``cubes`` (VoxelGridMap, palette colours).
        masks: ``coarse`` (the surface of the mask in 2 x 2 x 2 blocks, drawn as 0.4 m voxels),
            ``surface`` (mask voxels with a face outside the mask), ``all`` or ``off``.

    Returns:
        The counts and the occupied voxels' (N, 3) centres and (N,) class ids (for projection).
    """
    _check_styles(style, masks)
    cls = np.asarray(classes)
    if cls.shape != grid.dims:
        raise FormatError(f"voxel grid shape {cls.shape}, expected {grid.dims}")
    flat = np.flatnonzero(cls != EMPTY_LABEL)
    class_ids = cls.reshape(-1)[flat].astype(np.uint16)
    tables = VoxelTables.of(label_map, grid)
    return log_occupied_voxels(
        rec, flat, class_ids, invalid, occluded, tables, grid=grid, style=style, masks=masks
    )


def log_occupied_voxels(
    rec: rr.RecordingStream,
    flat: NDArray[np.integer],
    class_ids: NDArray[np.uint16],
    invalid: NDArray[np.bool_] | None,
    occluded: NDArray[np.bool_] | None,
    tables: VoxelTables,
    *,
    grid: VoxelGridSpec = SEMANTIC_KITTI_GRID,
    style: str = "points",
    masks: str = "coarse",
) -> tuple[VoxelStats, NDArray[np.float32], NDArray[np.uint16]]:
    """:func:`log_voxel_grid` of the occupied voxels only: their sorted (N,) C-order linear ids
    ``flat`` and (N,) ``class_ids`` (non-zero), with the label map's ``tables`` (built once)."""
    _check_styles(style, masks)
    centers = flat_voxel_centers(flat, grid)
    # STU/OccOoD maps: most voxels are "inlier"/ignored; colour those by height so the scene reads.
    height_rgb = None
    if tables.mostly_plain(class_ids):
        height_rgb = tables.colors(class_ids, np.asarray(flat) % grid.dims[2], by_height=True)
    _log_voxels(
        rec,
        f"{VOXELS}/semantic",
        centers,
        class_ids,
        color=height_rgb,
        grid=grid,
        style=style,
        radius_scale=1.0,
        palette=tables.display,
    )

    anomaly = np.isin(class_ids, tables.anomaly)
    half = grid.voxel_size * 0.5 * 1.08
    rec.log(
        f"{VOXELS}/anomaly",
        rr.Boxes3D(
            centers=centers[anomaly],
            half_sizes=[(half, half, half)],
            class_ids=class_ids[anomaly],
            colors=[ANOMALY_BOX_COLOR],
            fill_mode="solid",
            show_labels=False,  # the label box would hide the few voxels it names
        ),
    )
    counts = {"invalid": 0, "occluded": 0}
    for name, mask, color in (("invalid", invalid, INVALID_COLOR), ("occluded", occluded, OCCLUDED_COLOR)):
        if mask is None:
            continue
        mask_b = np.asarray(mask, dtype=bool)
        counts[name] = int(np.count_nonzero(mask_b))
        if masks == "off":
            continue
        draw_grid = grid
        if masks == "coarse" and all(n % MASK_BLOCK == 0 for n in grid.dims):
            draw_grid = grid.downsampled(MASK_BLOCK)
            drawn = mask_surface(block_any(mask_b, MASK_BLOCK))
        elif masks == "all":
            drawn = mask_b
        else:
            drawn = mask_surface(mask_b)
        vs = voxel_set(drawn, None, draw_grid)
        _log_voxels(
            rec,
            f"{VOXELS}/{name}",
            vs.centers,
            None,
            color=color,
            grid=draw_grid,
            style=style,
            radius_scale=0.6,
            palette=tables.display,
        )
    stats = VoxelStats(
        occupied=int(class_ids.size),
        anomaly=int(np.count_nonzero(anomaly)),
        invalid=counts["invalid"],
        occluded=counts["occluded"],
    )
    return stats, centers, class_ids


def log_dataset_bev(
    rec: rr.RecordingStream,
    flat: NDArray[np.integer],
    class_ids: NDArray[np.integer],
    tables: VoxelTables,
    grid: VoxelGridSpec = SEMANTIC_KITTI_GRID,
) -> None:
    """The bird's-eye view of the occupied voxels (sorted (N,) linear ids ``flat``, (N,) class ids)
    at ``bev/dataset``: each column's top voxel in its :func:`voxel_colors` colour, shaded by height."""
    _, ny, nz = grid.dims
    tops = column_tops(flat, grid.dims)
    column, z = np.divmod(np.asarray(flat)[tops], nz)
    xs, ys = np.divmod(column, ny)
    rgb = tables.colors(np.asarray(class_ids)[tops], z, by_height=tables.mostly_plain(class_ids))
    log_bev(rec, "dataset", birds_eye_columns(grid.dims, xs, ys, z, rgb, scale=1))


def log_scan_points(
    rec: rr.RecordingStream, points: NDArray[np.floating], class_ids: NDArray[np.integer] | None
) -> None:
    """A scan at ``world/ego/lidar/points``: (N, >=3) LiDAR-frame metres, optional (N,) class ids."""
    xyz = np.asarray(points, dtype=np.float32)
    if xyz.ndim != 2 or xyz.shape[1] < 3:
        raise FormatError(f"scan points must be (N, >=3), got shape {xyz.shape}")
    ids = None
    color = None
    if class_ids is not None:
        ids = np.asarray(class_ids, dtype=np.uint16)
        if ids.shape != (xyz.shape[0],):
            raise FormatError(f"{ids.shape[0]} point labels for {xyz.shape[0]} points")
    else:
        color = (200, 200, 255)
    rec.log(SCAN, rr.Points3D(xyz[:, :3], radii=rr.Radius.ui_points(1.5), class_ids=ids, colors=color))


def log_frame_scalars(rec: rr.RecordingStream, stats: Mapping[str, float], root: str = METRICS) -> None:
    """Per-frame statistics as Scalars at ``<root>/<name>`` (``metrics/`` by default)."""
    for name, value in stats.items():
        rec.log(f"{root}/{name}", rr.Scalars([float(value)]))


def log_series_style(rec: rr.RecordingStream, names: Sequence[str], root: str = METRICS) -> None:
    """Static SeriesLines naming each ``<root>/<name>`` series (with markers: a few frames read too)."""
    for name in names:
        rec.log(f"{root}/{name}", rr.SeriesLines(names=[name]), static=True)
        rec.log(f"{root}/{name}", rr.SeriesPoints(names=[name], marker_sizes=[3.0]), static=True)


def eye_controls(grid: VoxelGridSpec = SEMANTIC_KITTI_GRID) -> rrb.EyeControls3D:
    """The 3D views' start camera: behind and above the ego vehicle, looking forward over the grid
    (the offline renderer's :func:`occ_ingest.view.render.chase_camera`), following the ego pose."""
    from occ_ingest.view.render import chase_camera

    cam = chase_camera(grid)
    return rrb.EyeControls3D(
        position=cam.position, look_target=cam.look_at, eye_up=cam.up, tracking_entity=LOOK_TARGET
    )


def log_look_target(rec: rr.RecordingStream, grid: VoxelGridSpec = SEMANTIC_KITTI_GRID) -> None:
    """Static ``world/ego/look_target``: the point ahead of the ego the 3D views look at and follow
    (tracking the ego itself would centre it and leave half the view empty)."""
    from occ_ingest.view.render import chase_camera

    rec.log(LOOK_TARGET, rr.Transform3D(translation=chase_camera(grid).look_at), static=True)


def _hidden(*entities: str) -> Any:
    return {e: rrb.EntityBehavior(visible=False) for e in entities}


def default_blueprint(
    cameras: Sequence[str] = (CAM,),
    *,
    show_masks: bool = False,
    prediction: bool = False,
    grid: VoxelGridSpec = SEMANTIC_KITTI_GRID,
) -> rrb.Blueprint:
    """The default layout: the 3D view beside the camera view(s), bird's-eye views and metrics.

    Invalid/occluded voxel entities start hidden unless ``show_masks``. With ``prediction``: three
    3D views side by side with the same start camera (semantic prediction, anomaly score with the
    hidden FP/FN error voxels, ground truth), the camera with the score projected, the bird's-eye
    views, the score legend and the per-frame metrics. Toggle entities in the blueprint panel.
    """
    masks = () if show_masks else (f"{VOXELS}/invalid", f"{VOXELS}/occluded")
    eye = eye_controls(grid)
    bev = rrb.Spatial2DView(origin=BEV, name="bird's-eye")
    metrics = rrb.TimeSeriesView(origin=METRICS, name="metrics")
    description = rrb.TextDocumentView(origin=DESCRIPTION, name="description")
    if not prediction:
        view3d = rrb.Spatial3DView(origin=WORLD, name="3D", overrides=_hidden(*masks), eye_controls=eye)
        side: list[Any] = [
            rrb.Spatial2DView(origin=cam, name=cam.rsplit("/", 1)[-1], contents=["$origin/**"])
            for cam in cameras
        ]
        side += [bev, metrics, description]
        return rrb.Blueprint(
            rrb.Horizontal(view3d, rrb.Vertical(*side), column_shares=[3, 2]),
            rrb.TimePanel(state="collapsed"),
            collapse_panels=False,
        )
    others = ["+ $origin/**", f"- {VOXELS}/**", f"- {PRED}/**", f"- {SCAN}"]
    views3d = [
        rrb.Spatial3DView(
            origin=WORLD,
            name="semantic prediction",
            contents=[*others, f"+ {PRED}/semantic"],
            eye_controls=eye,
        ),
        rrb.Spatial3DView(
            origin=WORLD,
            name="anomaly score",
            contents=[*others, f"+ {PRED}/score", f"+ {PRED}/errors/**"],
            overrides=_hidden(f"{PRED}/errors/false_positive", f"{PRED}/errors/false_negative"),
            eye_controls=eye,
        ),
        rrb.Spatial3DView(
            origin=WORLD,
            name="ground truth",
            contents=["+ $origin/**", f"- {PRED}/**"],
            overrides=_hidden(*masks),
            eye_controls=eye,
        ),
    ]
    camera = rrb.Spatial2DView(
        origin=CAM,
        name="camera: anomaly score",
        contents=["$origin/**"],
        overrides=_hidden(f"{CAM}/projected"),
    )
    legend = rrb.Spatial2DView(origin=LEGEND, name="score legend")
    scores = rrb.TimeSeriesView(
        origin=SCORES, name="frame AuROC / AP", axis_y=rrb.ScalarAxis(range=(0.0, 1.0), zoom_lock=True)
    )
    bevs = rrb.Tabs(
        *(
            rrb.Spatial2DView(origin=f"{BEV}/{n}", name=f"bird's-eye: {n}")
            for n in ("score", "prediction", "dataset")
        )
    )
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(*views3d),
            rrb.Horizontal(
                camera, bevs, rrb.Vertical(legend, scores, metrics, row_shares=[1, 3, 3]), description
            ),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=False,
    )


def log_prediction(
    rec: rr.RecordingStream,
    frame: PredictionFrame,
    summary: ScoreSummary,
    label_map: LabelMap,
    grid: VoxelGridSpec = SEMANTIC_KITTI_GRID,
) -> tuple[NDArray[np.float32], NDArray[np.uint8]]:
    """Log one frame's prediction under ``world/ego/pred``: ``semantic`` (class ids), ``score``
    (blue-to-red colours of the displayed score on the shown voxels), ``errors/false_positive`` and
    ``errors/false_negative`` at the threshold; ``metrics/frame_auroc``, ``metrics/frame_ap`` are
    logged by the caller. Returns the shown voxels' (N, 3) centres and (N, 3) score colours."""
    radius = grid.voxel_size * 0.5
    if frame.semantics is not None:
        occupied = frame.semantics != EMPTY_LABEL
        sem = voxel_set(occupied, frame.semantics, grid)
        rec.log(f"{PRED}/semantic", rr.Points3D(sem.centers, radii=radius, class_ids=sem.values))
    shown = voxel_set(frame.shown, None, grid)
    rgb = score_colors(frame.display_score[frame.shown], summary.lo, summary.hi)
    rec.log(f"{PRED}/score", rr.Points3D(shown.centers, radii=radius, colors=rgb))
    for name, mask, color in (
        ("false_positive", frame.false_positive, FALSE_POSITIVE_COLOR),
        ("false_negative", frame.false_negative, FALSE_NEGATIVE_COLOR),
    ):
        vs = voxel_set(mask, None, grid)
        rec.log(f"{PRED}/errors/{name}", rr.Points3D(vs.centers, radii=radius * 0.8, colors=[color]))
    return shown.centers, rgb


def log_bev(rec: rr.RecordingStream, name: str, image: NDArray[np.uint8]) -> None:
    """A bird's-eye (top-down) RGB image of the grid as PNG at ``bev/<name>``."""
    rec.log(
        f"{BEV}/{name}",
        rr.EncodedImage(
            contents=imagecodec.encode_png(np.ascontiguousarray(image[:, :, ::-1])), media_type="image/png"
        ),
    )


@dataclass
class _CameraState:
    width: int
    height: int
    P: NDArray[np.float64]
    T_cam0_lidar: NDArray[np.float64]


@dataclass
class _RecorderState:
    z_up_logged: bool = False
    cameras: dict[str, _CameraState] = field(default_factory=dict)
    poses: dict[int, NDArray[np.float64]] = field(default_factory=dict)
    trajectory_logged: bool = False
    series: set[str] = field(default_factory=set)
    prediction: bool = False
    legend: tuple[float, float, float] | None = None


SERVER_START_TIMEOUT_S = 20.0
LIVE_FLUSH_TIMEOUT_S = 30.0
"""At most this long at the end for a live viewer to take the rest (a slow link never holds a run)."""
TRAJECTORY_SO_FAR_POINTS = 1000
"""The live "trajectory so far" line keeps at most this many positions (evenly spaced, and the last)."""


def log_trajectory_so_far(rec: rr.RecordingStream, poses: Mapping[int, NDArray[np.floating]]) -> None:
    """The ego positions up to the current frame as a line at ``world/trajectory_so_far`` (per frame,
    thinned to :data:`TRAJECTORY_SO_FAR_POINTS`: a long run never makes the recording quadratic)."""
    frames = sorted(poses)
    if len(frames) > TRAJECTORY_SO_FAR_POINTS:
        keep = np.linspace(0, len(frames) - 1, TRAJECTORY_SO_FAR_POINTS).round().astype(int)
        frames = [frames[i] for i in keep]
    positions = np.asarray([np.asarray(poses[f])[:3, 3] for f in frames], dtype=np.float32)
    rec.log(f"{TRAJECTORY}_so_far", rr.LineStrips3D([positions], colors=[(255, 200, 0)], radii=[0.05]))


def _web_host(bind: str) -> str:
    return "localhost" if bind in ("0.0.0.0", "::", "") else bind


def _die_with_parent() -> Any:
    """A preexec function asking Linux to end the child when this process dies, however it dies
    (None elsewhere). libc is looked up here, in the parent: the child only makes the one call."""
    import ctypes
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return None
    prctl = ctypes.CDLL(None, use_errno=True).prctl
    pr_set_pdeathsig = 1
    return lambda: prctl(pr_set_pdeathsig, signal.SIGTERM)


def rerun_cli_path(needed_by: str) -> Path:
    """The ``rerun`` executable that rerun-sdk ships (its ``rerun_cli`` package).

    Raises:
        DependencyError: it is missing (naming ``needed_by``, what wanted it).
    """
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / "rerun"
    if not exe.is_file():
        raise DependencyError(f"{exe}: the rerun CLI of rerun-sdk is missing (needed by {needed_by})")
    return exe


def start_web_server(bind: str, web_port: int, grpc_port: int) -> tuple[subprocess.Popen[bytes], str, str]:
    """Start the rerun CLI of the installed rerun-sdk as a web viewer + gRPC proxy, both listening on
    ``bind`` (the SDK's own web server always binds 0.0.0.0). Returns the process, the web viewer URL
    and the gRPC URL to log to.

    Raises:
        DependencyError: the CLI is missing or does not start listening in time.
    """
    exe = rerun_cli_path("--serve")
    host = _web_host(bind)
    grpc_url = f"rerun+http://{host}:{grpc_port}/proxy"
    cmd = [
        str(exe),
        "--serve-web",
        "--bind",
        bind,
        "--port",
        str(grpc_port),
        "--web-viewer-port",
        str(web_port),
    ]
    # The server logs for as long as it serves: a file, never a pipe that fills up.
    with tempfile.TemporaryFile() as log:
        # The preexec function makes one prctl call (no Python-level locking), safe despite threads.
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=log,
            preexec_fn=_die_with_parent(),  # noqa: PLW1509
        )
        deadline = time.monotonic() + SERVER_START_TIMEOUT_S
        pending = {web_port, grpc_port}
        while pending:
            if proc.poll() is not None:
                log.seek(0)
                lines = log.read().decode(errors="replace").strip().splitlines()
                raise DependencyError(f"rerun --serve-web exited: {lines[-1] if lines else proc.returncode}")
            if time.monotonic() > deadline:
                stop_web_server(proc)
                raise DependencyError(f"rerun --serve-web did not listen on {bind}:{sorted(pending)} in time")
            for port in list(pending):
                with contextlib.suppress(OSError), socket.create_connection((host, port), timeout=0.2):
                    pending.discard(port)
            time.sleep(0.1)
    web_url = f"http://{host}:{web_port}/?url={urllib.parse.quote(grpc_url, safe='')}"
    return proc, web_url, grpc_url


def stop_web_server(proc: subprocess.Popen[bytes]) -> None:
    """End the server started by :func:`start_web_server` (terminate, then kill after 5 s)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class _RrdFileWriter:
    """The bytes of a Rerun FileSink, written into ``tmp`` by our own thread through a pipe.

    rerun 0.46's own file writer blocks forever in ``flush``/``disconnect`` once a write fails (a
    full disk), so the FileSink writes into a pipe instead and this thread copies it into the file.
    Whatever stops the copy (an OSError, or any other exception) becomes :attr:`error`, raised at
    the next frame (:meth:`check`) or at :meth:`close`, and the rest of the pipe is drained and
    dropped so rerun never blocks. (A BinaryStream is no substitute: each ``read`` is a complete
    stream with its own footer, and their concatenation fails ``rerun rrd verify``.)
    """

    CHUNK_BYTES = 1 << 20

    def __init__(self, tmp: Path, name: Path) -> None:
        self.name = name
        self.error: OccIngestError | OSError | None = None
        target = open(tmp, "wb")  # noqa: SIM115 (closed by the thread)
        self._read_fd, self._write_fd = os.pipe()
        with contextlib.suppress(AttributeError, OSError):  # Linux: fewer, larger writes and reads
            fcntl.fcntl(self._write_fd, fcntl.F_SETPIPE_SZ, self.CHUNK_BYTES)
        self.sink = rr.FileSink(f"/dev/fd/{self._write_fd}")
        self._thread = threading.Thread(target=self._copy, args=(target,), name="rrd-writer", daemon=True)
        self._thread.start()

    def _copy(self, target: Any) -> None:
        with os.fdopen(self._read_fd, "rb", buffering=0) as source:
            try:
                with target:
                    while chunk := source.read(self.CHUNK_BYTES):
                        target.write(chunk)
            except OSError as err:
                self.error = OSError(err.errno, err.strerror, str(self.name))
            except BaseException as err:  # any failure must still drain the pipe
                detail = " ".join(str(err).split()) or "no detail"
                self.error = OccIngestError(
                    f"{self.name}: writing the Rerun recording failed ({type(err).__name__}: {detail})"
                )
                self.error.__cause__ = err
            if self.error is not None:
                self._drain(source)

    @staticmethod
    def _drain(source: Any) -> None:
        """Read the pipe to its end (rerun's writer closes it), dropping the bytes."""
        while True:
            try:
                if not source.read(_RrdFileWriter.CHUNK_BYTES):
                    return
            except InterruptedError:
                continue
            except OSError:
                return

    def check(self) -> None:
        """Raise the write error as soon as there is one (no use logging more frames)."""
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        """Wait for the last bytes (call after rerun closed the sink); raise a write error."""
        if self._write_fd >= 0:
            os.close(self._write_fd)
            self._write_fd = -1
        self._thread.join()
        self.check()


class RerunRecorder:
    """Log frames to a Rerun recording while converting (or viewing); one instance per output.

    Args:
        path_rrd: the ``.rrd`` to write (atomically: a temporary file renamed on :meth:`close`),
            or None to only spawn/serve.
        label_map: class names, colours and anomaly classes (a static AnnotationContext).
        grid: voxel grid geometry.
        voxel_style: ``points`` (default) or ``cubes``.
        masks: how invalid/occluded voxels are drawn: ``coarse`` (default: surface at half
            resolution), ``surface``, ``all``, ``off``. Their counts in ``metrics/`` are always exact.
        jpeg_quality: None (default) logs the images' PNG/JPEG bytes as they are (no decoding, no
            re-encoding: the cheap path while converting); 1..100 re-encodes them as JPEG of this
            quality (smaller files, ~0.02-0.09 s per frame).
        project: also project voxels / points into camera images.
        spawn: stream to a newly spawned native viewer as well.
        serve: host a web viewer and a gRPC server for it on ``bind`` (see :attr:`web_url`).
        force: overwrite an existing ``path_rrd``.
        description: markdown shown in the description view.
        connect: URLs of viewers or servers already running (``rerun+http://HOST:PORT/proxy``).
        cameras: the camera entities the layout shows (``CAM``, ``CAM_RIGHT``): the curated
            blueprint is sent at once, before any frame (a live viewer has it from the start);
            None sends it when the recording finishes (with the cameras that were logged).

    A live viewer that goes away never stops the logging: :attr:`live_lost` then says what
    happened (once), and the ``.rrd`` is complete all the same.
    """

    def __init__(
        self,
        path_rrd: str | Path | None,
        label_map: LabelMap,
        *,
        grid: VoxelGridSpec = SEMANTIC_KITTI_GRID,
        voxel_style: str = "points",
        masks: str = "coarse",
        jpeg_quality: int | None = None,
        project: bool = True,
        spawn: bool = False,
        serve: bool = False,
        force: bool = False,
        description: str | None = None,
        app_id: str = "occ_ingest",
        web_port: int = 9090,
        grpc_port: int = 9876,
        bind: str = "127.0.0.1",
        connect: Sequence[str] = (),
        cameras: Sequence[str] | None = None,
    ) -> None:
        if voxel_style not in VOXEL_STYLES:
            raise ConfigError(f"voxel style must be one of {', '.join(VOXEL_STYLES)}, got {voxel_style!r}")
        if masks not in MASK_STYLES:
            raise ConfigError(f"mask style must be one of {', '.join(MASK_STYLES)}, got {masks!r}")
        if jpeg_quality is not None and not 1 <= jpeg_quality <= 100:
            raise ConfigError(f"JPEG quality must be in 1..100, got {jpeg_quality}")
        if path_rrd is None and not (spawn or serve or connect):
            raise ConfigError("nothing to log to: give an .rrd path, spawn, serve or a viewer URL")
        if spawn:
            from occ_ingest.view.live import check_display

            check_display()
        self.path = None if path_rrd is None else Path(path_rrd)
        if self.path is not None:
            if self.path.suffix != ".rrd":
                raise ConfigError(f"{self.path}: a Rerun recording must end in .rrd")
            check_file_output(self.path, force=force, what="the Rerun recording")
        self.label_map = label_map
        self.grid = grid
        self.voxel_style = voxel_style
        self.masks = masks
        self.jpeg_quality = jpeg_quality
        self.project = project
        self.web_url: str | None = None
        self.live = bool(spawn or serve or connect)
        self.live_lost: str | None = None
        """Why the live view was lost (the first error of its sinks), or None."""
        self._state = _RecorderState()
        self._lut = label_map.completion_lut()
        self._tables = VoxelTables.of(label_map, grid)
        self._closed = False
        self._finished = False
        self._tmp: Path | None = None
        self._writer: _RrdFileWriter | None = None
        self._server: subprocess.Popen[bytes] | None = None
        self.rec = new_recording(app_id)
        sinks: list[Any] = []
        if self.path is not None:  # an OSError here names the path (no temporary file yet)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
            self._writer = _RrdFileWriter(tmp, self.path)
            self._tmp = tmp
            sinks.append(self._writer.sink)
        try:
            if spawn:
                self.rec.spawn(port=grpc_port, connect=False, default_blueprint=default_blueprint())
                sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{grpc_port}/proxy"))
            if serve:
                self._server, self.web_url, grpc_url = start_web_server(bind, web_port, grpc_port)
                sinks.append(rr.GrpcSink(grpc_url))
            sinks += [rr.GrpcSink(url) for url in connect]
            self.rec.set_sinks(*sinks)
        except (RuntimeError, OSError) as err:
            self._discard()
            raise DependencyError(f"could not start the Rerun sink: {err}") from err
        log_annotation_context(self.rec, label_map)
        log_lidar_rig(self.rec)
        log_look_target(self.rec, grid)
        if description:
            log_description(self.rec, description)
        self._blueprint_sent: tuple[tuple[str, ...], bool] | None = None
        if cameras is not None:
            self._send_blueprint(tuple(cameras), False)

    @classmethod
    def for_targets(cls, targets: RerunTargets, label_map: LabelMap, **kwargs: Any) -> RerunRecorder:
        """A recorder logging to every target of ``targets`` (``--rerun``); ``kwargs``: as the class."""
        return cls(
            targets.path,
            label_map,
            spawn=targets.spawn,
            serve=targets.serve,
            connect=targets.urls,
            bind=targets.bind,
            web_port=targets.web_port,
            grpc_port=targets.grpc_port,
            **kwargs,
        )

    def _send_blueprint(self, cameras: tuple[str, ...], prediction: bool) -> None:
        if self._blueprint_sent == (cameras, prediction):
            return
        blueprint = default_blueprint(cameras, prediction=prediction, grid=self.grid)
        self.rec.send_blueprint(blueprint, make_active=True, make_default=True)
        self._blueprint_sent = (cameras, prediction)

    def _lost(self, err: Exception) -> None:
        """A live sink failed (viewer closed, connection dropped): note it once, go on."""
        if self.live_lost is None:
            self.live_lost = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__

    # -- helpers -------------------------------------------------------------------------------
    def _frame(
        self, frame_index: int, time_s: float | None, T_world_lidar: NDArray[np.floating] | None
    ) -> None:
        if self._closed:
            raise ConfigError("the Rerun recorder is closed")
        if self._writer is not None:
            self._writer.check()
        set_frame_time(self.rec, frame_index, time_s)
        if T_world_lidar is not None:
            T = np.asarray(T_world_lidar, dtype=np.float64)
            log_ego_transform(self.rec, T)
            self._state.poses[int(frame_index)] = T
            if self.live and not self._state.trajectory_logged:
                log_trajectory_so_far(self.rec, self._state.poses)

    def _world(self, z_up: bool) -> None:
        if not self._state.z_up_logged:
            log_world(self.rec, z_up=z_up)
            self._state.z_up_logged = True

    def _scalars(self, stats: Mapping[str, float], root: str = METRICS) -> None:
        new = [n for n in stats if f"{root}/{n}" not in self._state.series]
        if new:
            log_series_style(self.rec, new, root)
            self._state.series.update(f"{root}/{n}" for n in new)
        log_frame_scalars(self.rec, stats, root)

    def _camera(
        self, entity: str, image: bytes, P: NDArray[np.floating], Tr: NDArray[np.floating]
    ) -> _CameraState:
        """Log the (possibly re-encoded) image; log the camera once (or again when it changes)."""
        data = image
        if self.jpeg_quality is not None:
            data, (width, height) = imagecodec.to_jpeg(image, self.jpeg_quality)
        else:
            width, height = imagecodec.image_size(image)
        cam = self._state.cameras.get(entity)
        P_64 = np.asarray(P, dtype=np.float64)
        Tr_64 = np.asarray(Tr, dtype=np.float64)
        if (
            cam is None
            or (cam.width, cam.height) != (width, height)
            or not np.array_equal(cam.P, P_64)
            or not np.array_equal(cam.T_cam0_lidar, Tr_64)
        ):
            log_camera(self.rec, entity, P=P_64, T_cam0_lidar=Tr_64, width=width, height=height)
            cam = _CameraState(width=width, height=height, P=P_64, T_cam0_lidar=Tr_64)
            self._state.cameras[entity] = cam
        log_image(self.rec, entity, data)
        return cam

    # -- public API ----------------------------------------------------------------------------
    def log_voxel_frame(
        self,
        frame_index: int,
        voxel_labels: NDArray[np.integer],
        invalid: NDArray[np.bool_] | None,
        occluded: NDArray[np.bool_] | None,
        T_world_lidar: NDArray[np.floating] | None,
        image: bytes | None = None,
        calib: KittiCalib | None = None,
        *,
        time_s: float | None = None,
        labels_are_classes: bool = False,
        camera: str = "P0",
    ) -> VoxelStats:
        """Log one voxel frame (and its front image, projected voxels and statistics).

        Args:
            frame_index: frame number (the ``NNNNNN`` of the file names).
            voxel_labels: (X, Y, Z) raw semantic ids (the ``.label`` voxel file), mapped through the
                label map's completion rule (raw 0 empty; class 0 -> 255 ignored); with
                ``labels_are_classes`` they are class ids already (0 empty, 255 ignored).
            invalid: (X, Y, Z) bool mask of the invalid voxels, or None.
            occluded: (X, Y, Z) bool mask of the occluded voxels, or None.
            T_world_lidar: (4, 4) LiDAR pose of this frame in the world (LiDAR frame of scan 0), or None.
            image: encoded PNG/JPEG of the camera whose projection is ``calib``'s ``camera``.
            calib: KITTI calib (the projection and Tr = LiDAR -> camera 0); needed to place the image.
            time_s: time of the frame in seconds (times.txt).
            camera: the projection of the image in ``calib`` (``P0``; ``P2`` for KITTI's image_2).
        """
        labels = np.asarray(voxel_labels)
        if labels.shape != self.grid.dims:
            raise FormatError(f"voxel labels shape {labels.shape}, expected {self.grid.dims}")
        # Only the occupied voxels are looked at (a few % of the grid): raw 0 is empty and the
        # completion rule maps every other raw id to a non-zero class.
        if labels_are_classes:
            classes = labels.astype(np.uint8, copy=False).reshape(-1)
            flat = np.flatnonzero(classes != EMPTY_LABEL)
            class_ids = classes[flat].astype(np.uint16)
        else:
            raw = labels.astype(np.uint16, copy=False).reshape(-1)
            flat = np.flatnonzero(raw != 0)
            class_ids = self._lut[raw[flat]].astype(np.uint16)
        self._world(True)
        self._frame(frame_index, time_s, T_world_lidar)
        stats, centers, class_ids = log_occupied_voxels(
            self.rec,
            flat,
            class_ids,
            invalid,
            occluded,
            self._tables,
            grid=self.grid,
            style=self.voxel_style,
            masks=self.masks,
        )
        log_dataset_bev(self.rec, flat, class_ids, self._tables, self.grid)
        values = stats.as_dict()
        if image is not None and calib is not None:
            P = calib.projections.get(camera)
            if P is None:
                raise FormatError(f"calib has no {camera} for the image of frame {frame_index}")
            cam = self._camera(CAM, image, P, calib.T_cam_lidar)
            if self.project:
                values["projected"] = self._project(cam, centers, class_ids, cell_px=4)
        self._scalars(values)
        return stats

    def _project(
        self,
        cam: _CameraState,
        points: NDArray[np.floating],
        class_ids: NDArray[np.integer] | None,
        *,
        cell_px: int,
        colors: NDArray[np.uint8] | None = None,
        name: str = "projected",
    ) -> int:
        """Project LiDAR-frame points into the main camera view (``cam/<name>``); returns how many
        were drawn."""
        return log_projected(
            self.rec,
            CAM,
            points,
            class_ids,
            P=cam.P,
            T_cam0_lidar=cam.T_cam0_lidar,
            width=cam.width,
            height=cam.height,
            cell_px=cell_px,
            colors=colors,
            name=name,
        )

    def log_boxes(self, frame_index: int, boxes: Sequence[ShownBox]) -> int:
        """Log a frame's label boxes (after the frame's :meth:`log_voxel_frame` or :meth:`log_scan`):
        wireframes coloured by class and named, in 3D at ``world/ego/boxes`` (LiDAR frame) and
        projected into the main camera's image at ``cam/boxes``. Returns the boxes drawn there."""
        from occ_ingest.view.boxes import project_box

        if self._closed:
            raise ConfigError("the Rerun recorder is closed")
        self.rec.log(
            BOXES,
            rr.Boxes3D(
                centers=[b.T_lidar_box[:3, 3] for b in boxes],
                half_sizes=[np.asarray(b.size) / 2 for b in boxes],
                quaternions=[rr.Quaternion(xyzw=b.quaternion) for b in boxes],
                colors=[b.color for b in boxes],
                labels=[b.name for b in boxes],
                radii=rr.Radius.ui_points(2.0),
            ),
        )
        cam = self._state.cameras.get(CAM)
        if cam is None:
            return 0
        strips, colors, anchors, names = [], [], [], []
        for box in boxes:
            segments = project_box(box, cam.P, cam.T_cam0_lidar)
            if not len(segments):
                continue
            strips += list(segments)
            colors += [box.color] * len(segments)
            points = segments.reshape(-1, 2)
            anchors.append(points[np.argmin(points[:, 1])])
            names.append(box.name)
        self.rec.log(f"{CAM}/boxes", rr.LineStrips2D(strips, colors=colors, draw_order=20.0))
        self.rec.log(f"{CAM}/box_names", rr.Points2D(anchors, labels=names, radii=0.5, draw_order=21.0))
        return len(names)

    def log_inserted(self, frame_index: int, objects: Sequence[tuple[NDArray[np.integer], str]]) -> None:
        """Log a frame's inserted objects (after its :meth:`log_voxel_frame`): each object's (N, 3)
        voxel indices and a caption (how it was placed). ``world/ego/inserted/voxels``: their voxels
        (Points3D); ``world/ego/inserted``: a labelled box around each object; projected into the
        main camera at ``cam/inserted``; ``metrics/inserted_voxels``."""
        self._frame(frame_index, None, None)
        indices = [np.asarray(voxels, dtype=np.int64).reshape(-1, 3) for voxels, _ in objects]
        centers = [self.grid.voxel_centers(i).astype(np.float32) for i in indices]
        every = np.concatenate(centers) if centers else np.zeros((0, 3), np.float32)
        radius = self.grid.voxel_size * 0.5
        self.rec.log(f"{INSERTED}/voxels", rr.Points3D(every, radii=radius, colors=[INSERTED_COLOR]))
        shown = [(c, name) for c, (_, name) in zip(centers, objects, strict=True) if len(c)]
        self.rec.log(
            INSERTED,
            rr.Boxes3D(
                mins=[c.min(axis=0) - radius for c, _ in shown],
                sizes=[np.ptp(c, axis=0) + 2 * radius for c, _ in shown],
                labels=[name for _, name in shown],
                colors=[INSERTED_COLOR],
                radii=rr.Radius.ui_points(2.0),
            ),
        )
        cam = self._state.cameras.get(CAM)
        if cam is not None and self.project and len(every):
            self._project(
                cam, every, None, cell_px=2, colors=np.tile(INSERTED_COLOR, (len(every), 1)), name="inserted"
            )
        self._scalars({"inserted_voxels": len(every)})

    def log_prediction_frame(self, frame_index: int, frame: PredictionFrame, summary: ScoreSummary) -> None:
        """Log one frame's prediction (after its :meth:`log_voxel_frame`, same frame index): the
        ``world/ego/pred`` voxels, the score projected into the camera, the bird's-eye views of the
        prediction, the per-frame AuROC / AP and, once, the score legend."""
        self._frame(frame_index, None, None)
        self._state.prediction = True
        if self._state.legend != (summary.lo, summary.hi, summary.threshold):
            legend = score_legend(summary.lo, summary.hi, summary.threshold)
            self.rec.log(
                LEGEND,
                rr.EncodedImage(
                    contents=imagecodec.encode_png(legend[:, :, ::-1].copy()), media_type="image/png"
                ),
                static=True,
            )
            self._state.legend = (summary.lo, summary.hi, summary.threshold)
        centers, rgb = log_prediction(self.rec, frame, summary, self.label_map, self.grid)
        if frame.semantics is not None:
            sem_rgb = grid_colors(frame.semantics, self.label_map)
            log_bev(self.rec, "prediction", birds_eye(frame.semantics != EMPTY_LABEL, sem_rgb, scale=1))
        score_rgb = score_colors(frame.display_score, summary.lo, summary.hi)
        log_bev(self.rec, "score", birds_eye(frame.shown, score_rgb, scale=1))
        cam = self._state.cameras.get(CAM)
        if cam is not None and self.project:
            self._project(cam, centers, None, cell_px=4, colors=rgb, name="score")
        self._scalars(
            {
                "false_positive": int(np.count_nonzero(frame.false_positive)),
                "false_negative": int(np.count_nonzero(frame.false_negative)),
            }
        )
        self._scalars({"frame_auroc": frame.auroc, "frame_ap": frame.ap}, root=SCORES)

    def log_scan(
        self,
        frame_index: int,
        points: NDArray[np.floating],
        labels: NDArray[np.integer] | None,
        T_world_lidar: NDArray[np.floating] | None,
        *,
        time_s: float | None = None,
        image: bytes | None = None,
        calib: KittiCalib | None = None,
    ) -> int:
        """Log a LiDAR scan: (N, >=3) points in the LiDAR frame, optional (N,) uint32 raw labels.

        Raw semantic ids (low 16 bits) are mapped through the label map's completion rule, so
        points and voxels share one set of class ids. Returns the number of points.
        """
        xyz = np.asarray(points)
        class_ids = None
        if labels is not None:
            class_ids = np.take(self._lut, semantic_ids(labels)).astype(np.uint16)
        self._world(True)
        self._frame(frame_index, time_s, T_world_lidar)
        log_scan_points(self.rec, xyz, class_ids)
        values: dict[str, float] = {"points": int(xyz.shape[0])}
        if class_ids is not None:
            anomaly = np.isin(class_ids, np.asarray(self.label_map.anomaly_classes, dtype=np.uint16))
            values["anomaly_points"] = int(np.count_nonzero(anomaly))
        if image is not None and calib is not None:
            cam = self._camera(CAM, image, calib.P0, calib.T_cam_lidar)
            if self.project:
                values["projected"] = self._project(cam, xyz, class_ids, cell_px=2)
        self._scalars(values)
        return int(xyz.shape[0])

    def log_stereo_frame(
        self,
        frame_index: int,
        left_png_bytes: bytes,
        calib: KittiCalib,
        depth: NDArray[np.integer] | None = None,
        T_world_cam: NDArray[np.floating] | None = None,
        *,
        right_png_bytes: bytes | None = None,
        points: NDArray[np.floating] | None = None,
        time_s: float | None = None,
    ) -> None:
        """Log one stereo frame of a KITTI stereo folder.

        Args:
            frame_index: frame number.
            left_png_bytes: encoded ``image_2`` (projection P2, else P0).
            calib: KITTI calib (P2/P3 or P0/P1, Tr).
            depth: (H, W) uint16 depth of the left image in millimetres, or None.
            T_world_cam: (4, 4) pose of camera 0 as a ``poses.txt`` row (camera 0 frame of frame 0);
                the ego (Tr frame) pose logged is Tr^-1 T_world_cam Tr.
            right_png_bytes: encoded ``image_3`` (projection P3, else P1), or None.
            points: (N, >=3) pseudo-LiDAR points in the Tr frame, or None.
            time_s: time of the frame in seconds.
        """
        Tr = calib.T_cam_lidar
        # A camera-frame world (Tr = identity rotation) is y-down: show it RDF.
        self._world(not np.allclose(Tr[:3, :3], np.eye(3), atol=1e-6))
        T_world_lidar = None
        if T_world_cam is not None:
            T_world_lidar = lidar_poses_from_kitti(np.asarray(T_world_cam)[None], Tr)[0]
        self._frame(frame_index, time_s, T_world_lidar)
        P_left = calib.projections.get("P2", calib.projections.get("P0"))
        P_right = calib.projections.get("P3", calib.projections.get("P1"))
        if P_left is None:
            raise FormatError("stereo calib has neither P2 nor P0")
        cam = self._camera(CAM, left_png_bytes, P_left, Tr)
        values: dict[str, float] = {}
        if right_png_bytes is not None and P_right is not None:
            self._camera(CAM_RIGHT, right_png_bytes, P_right, Tr)
        if depth is not None:
            log_depth(self.rec, CAM, depth)
            values["depth_valid_px"] = int(np.count_nonzero(np.asarray(depth)))
        if points is not None:
            xyz = np.asarray(points)
            log_scan_points(self.rec, xyz, None)
            values["points"] = int(xyz.shape[0])
            if self.project:
                values["projected"] = self._project(cam, xyz, None, cell_px=2)
        if values:
            self._scalars(values)

    def log_progress(self, done: int, total: int | None = None) -> None:
        """Progress of the conversion at the current frame: ``metrics/frames_done`` (and
        ``metrics/percent_done`` when ``total`` is known)."""
        values: dict[str, float] = {"frames_done": done}
        if total:
            values["percent_done"] = 100.0 * done / total
        self._scalars(values)

    def log_trajectory(self, T_world_lidar: NDArray[np.floating]) -> None:
        """Log the whole trajectory now (N, 4, 4); otherwise :meth:`close` logs the frames' poses."""
        log_trajectory(self.rec, T_world_lidar)
        self._state.trajectory_logged = True

    def finish(self) -> None:
        """Log trajectory and default blueprint, flush; sinks stay open (a server keeps serving)."""
        if self._finished or self._closed:
            return
        if not self._state.trajectory_logged and self._state.poses:
            poses = np.stack([self._state.poses[k] for k in sorted(self._state.poses)])
            log_trajectory(self.rec, poses)
        cameras = tuple(c for c in (CAM, CAM_RIGHT) if c in self._state.cameras) or (CAM,)
        if self._blueprint_sent is not None and set(cameras) <= set(self._blueprint_sent[0]):
            cameras = self._blueprint_sent[0]  # the layout sent at the start shows them already
        self._send_blueprint(cameras, self._state.prediction)
        self._flush()
        self._finished = True

    def _flush(self) -> None:
        if not self.live:
            self.rec.flush()
            return
        try:
            self.rec.flush(timeout_sec=LIVE_FLUSH_TIMEOUT_S)
        except RuntimeError as err:  # a gRPC sink's error; the file sink has flushed
            self._lost(err)

    def close(self) -> Path | None:
        """:meth:`finish`, close the sinks, move the .rrd into place; returns its path (None: not saved)."""
        if self._closed:
            return self.path
        try:
            self.finish()
            try:
                self.rec.disconnect()
            except RuntimeError as err:
                if not self.live:
                    raise
                self._lost(err)
            if self._writer is not None:
                self._writer.close()
        except BaseException:
            self._discard()  # e.g. a write of the .rrd failed (full disk): no .tmp stays behind
            raise
        self._closed = True
        self._stop_server()
        if self._tmp is not None and self.path is not None:
            os.replace(self._tmp, self.path)
        if self.live_lost is not None:
            import warnings

            from occ_ingest.view.live import LiveViewLost

            kept = f"; {self.path} is complete" if self.path is not None else ""
            warnings.warn(
                LiveViewLost(f"the live Rerun view was lost ({self.live_lost}); the run went on{kept}"),
                stacklevel=2,
            )
        return self.path

    def _stop_server(self) -> None:
        if self._server is not None:
            stop_web_server(self._server)
            self._server = None

    def _discard(self) -> None:
        self._closed = True
        with contextlib.suppress(Exception):
            self.rec.disconnect()
        if self._writer is not None:
            with contextlib.suppress(OSError, OccIngestError):
                self._writer.close()
        self._stop_server()
        if self._tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                self._tmp.unlink()

    def __enter__(self) -> RerunRecorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self._discard()
