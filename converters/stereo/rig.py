"""The :class:`~occ_ingest.pipeline.cameras.CameraRig` of ``voxelize --camera``: one camera
undistorted to a pinhole camera (or taken as it is when already rectified), or a left/right pair
paired by stamp and rectified as ``bag2kitti`` does (:mod:`occ_ingest.converters.stereo.pairing`,
:func:`occ_ingest.converters.stereo.geometry.build_geometry`), optionally in KITTI's size.

The calibration is written so that the networks' projection (``Tr`` and ``P2[:3, :3]`` only) is
exact: ``Tr`` maps the LiDAR frame into image_2's own (rectified) camera and ``P2 = [K | 0]``; a
pair's baseline is only in ``P3``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import NDArray

from occ_ingest.calib.camera import CameraModel
from occ_ingest.calib.kitti import KittiCalib
from occ_ingest.calib.rectify import KittiWindow, kitti_window
from occ_ingest.converters.stereo.geometry import build_geometry
from occ_ingest.converters.stereo.pairing import pair_stamps
from occ_ingest.errors import CalibrationError, ConfigError, InputError
from occ_ingest.pipeline.cameras import CameraConfig, CameraRig
from occ_ingest.scan_source import CameraStream, ScanSource

if TYPE_CHECKING:
    from occ_ingest.converters.lidar.folder import FolderSource
    from occ_ingest.pipeline.cameras import CameraRun

F64 = NDArray[np.float64]
STEREO_MAX_DT_NS = 5_000_000  # left/right frames of one pair: stamps within 5 ms (as bag2kitti)


@dataclass(eq=False)
class MonoGeometry:
    """What is done to every image of one camera: undistorted to ``P0`` (``maps``; None when the
    stream is already rectified), then optionally the KITTI-size window.

    Attributes:
        P0: (3, 4) ``[K | 0]`` of the written images.
        size: (w, h) of the written images.
    """

    P0: F64
    size: tuple[int, int]
    maps: tuple[NDArray[Any], NDArray[Any]] | None
    window: KittiWindow | None

    def apply(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        out = image if self.maps is None else cv2.remap(image, *self.maps, cv2.INTER_LINEAR)
        if self.window is not None:
            out = cv2.warpAffine(
                out, self.window.affine(), self.window.size, flags=cv2.INTER_LINEAR, borderValue=0.0
            )
        return np.asarray(out, np.uint8)

    def describe(self) -> dict[str, Any]:
        return {
            "mode": "passthrough" if self.maps is None else "undistort",
            "size": list(self.size),
            "P2": self.P0,
            "kitti_size": None
            if self.window is None
            else {"scale": self.window.scale, "x0": self.window.x0, "y0": self.window.y0},
        }


def mono_geometry(camera: CameraModel, rectified: bool, kitti_size: bool = False) -> MonoGeometry:
    """The geometry of one camera: a rectified stream keeps its pixels (``K`` = its CameraInfo's
    ``P[:3, :3]`` when it has one, as image_rect topics do), a distorted one is undistorted with
    its model (plumb_bob, rational_polynomial or equidistant) to ``undistorted_K(alpha=0)``."""
    if rectified:
        K = camera.P[:, :3] if camera.P is not None else camera.K
        maps = None
    else:
        K = camera.undistorted_K(0.0)
        maps = camera.undistortion_maps(new_K=K)
    P0 = np.hstack([K, np.zeros((3, 1))])
    if not kitti_size:
        return MonoGeometry(P0=P0, size=camera.size, maps=maps, window=None)
    window = kitti_window(P0, camera.size)
    return MonoGeometry(P0=window.projection(P0), size=window.size, maps=maps, window=window)


def build_rig(
    streams: list[CameraStream],
    T_cam_lidar: F64,
    *,
    T_right_left: F64 | None = None,
    kitti_size: bool = False,
    tr_source: str,
) -> CameraRig:
    """The rig of one camera (image_2) or a stereo pair (image_2 left, image_3 right).

    Args:
        streams: [left] or [left, right].
        T_cam_lidar: (4, 4) LiDAR -> the left camera's optical frame as recorded (raw, before
            rectification), metres.
        T_right_left: (4, 4) left -> right camera (TF); None derives it from the CameraInfos.
        tr_source: where ``T_cam_lidar`` comes from (manifest).

    Raises:
        InputError: the pair has no left/right frames within 5 ms of each other.
        CalibrationError: see :func:`occ_ingest.converters.stereo.geometry.build_geometry`.
    """
    left = streams[0]
    sections: dict[str, Any] = {"streams": [s.describe() for s in streams], "tr_source": tr_source}
    if len(streams) == 1:
        mono = mono_geometry(left.camera, left.rectified, kitti_size)
        stamps = left.stamps_ns()
        sections["geometry"] = mono.describe()
        return CameraRig(
            names=(left.name,),
            stamps_ns=stamps,
            load=lambda k: [mono.apply(left.image(k))],
            origin=left.image_origin,
            calib=KittiCalib.from_camera(mono.P0, T_cam_lidar),
            sections=sections,
        )
    right = streams[1]
    left_cam, right_cam = left.camera, right.camera
    if left.rectified and right.rectified and (left_cam.P is None or right_cam.P is None):
        raise CalibrationError(
            f"{left.name} + {right.name}: a rectified pair needs CameraInfo P of both cameras (the right "
            "P[0, 3] = -fx B holds the baseline)"
        )
    geometry = build_geometry(left_cam, right_cam, T_right_left, rectify="auto", kitti_size=kitti_size)
    pairs, stats = pair_stamps(list(left.stamps_ns()), list(right.stamps_ns()), STEREO_MAX_DT_NS)
    if not pairs:
        raise InputError(f"{left.name} + {right.name}: no left/right frames within 5 ms ({stats.summary()})")
    left_index = {int(s): i for i, s in enumerate(left.stamps_ns())}
    right_index = {int(s): i for i, s in enumerate(right.stamps_ns())}
    frames = [(left_index[a], right_index[b]) for a, b in pairs]
    sections["geometry"] = geometry.describe()
    sections["stereo_pairing"] = stats

    def load(k: int) -> list[NDArray[np.uint8]]:
        i, j = frames[k]
        image_2, image_3 = geometry.apply(left.image(i), right.image(j))
        return [np.asarray(image_2, np.uint8), np.asarray(image_3, np.uint8)]

    return CameraRig(
        names=(left.name, right.name),
        stamps_ns=np.asarray([a for a, _ in pairs], np.int64),
        load=load,
        origin=lambda k: f"{left.image_origin(frames[k][0])} + {right.image_origin(frames[k][1])}",
        calib=geometry.kitti_calib(geometry.T_rect_left @ np.asarray(T_cam_lidar, np.float64)),
        sections=sections,
    )


@dataclass(frozen=True, eq=False)
class Recalibrated:
    """A stream with the intrinsics of a calibration file (``--calib``) instead of its own."""

    inner: CameraStream
    camera: CameraModel
    rectified: bool
    name: str = field(init=False)
    frame_id: str | None = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "name", self.inner.name)
        object.__setattr__(self, "frame_id", self.inner.frame_id)

    def __len__(self) -> int:
        return len(self.inner)

    def stamps_ns(self) -> NDArray[np.int64]:
        return self.inner.stamps_ns()

    def image(self, index: int) -> NDArray[np.uint8]:
        image = self.inner.image(index)
        if image.shape[1::-1] != self.camera.size:
            raise InputError(
                f"{self.inner.image_origin(index)}: image is {image.shape[1]}x{image.shape[0]}, --calib is "
                f"for {self.camera.width}x{self.camera.height}"
            )
        return image

    def image_origin(self, index: int) -> str:
        return self.inner.image_origin(index)

    def describe(self) -> dict[str, object]:
        return {**self.inner.describe(), "intrinsics": "--calib"}


@dataclass(frozen=True)
class CalibOverride:
    """What a ``--calib`` file gives: the cameras' intrinsics and, from a KITTI calib, ``Tr``."""

    cameras: tuple[CameraModel, ...]
    rectified: bool
    T_cam_lidar: F64 | None
    origin: str


def read_calib_override(path: Path, sizes: list[tuple[int, int]]) -> CalibOverride:
    """Read ``--calib`` (any format ``calib convert`` reads). A KITTI calib gives image_2's (and
    image_3's) rectified projection and ``Tr`` into image_2's camera
    (:func:`occ_ingest.calib.kitti.image_2_camera`);
    the others the raw camera (pair) only. ``sizes``: the streams' image sizes (KITTI calibs hold none)."""
    from occ_ingest.calib.convert import load_calibration
    from occ_ingest.calib.kitti import image_2_camera

    loaded = load_calibration(path)
    if loaded.kitti is not None:
        K, Tr, P3 = image_2_camera(loaded.kitti)
        P2 = np.hstack([K, np.zeros((3, 1))])
        projections = [P2] if P3 is None else [P2, P3]
        cameras = tuple(
            CameraModel(width=w, height=h, K=K, D=np.zeros(5), P=P)
            for (w, h), P in zip(sizes, projections, strict=False)
        )
        return CalibOverride(cameras, True, Tr, f"{path} (Tr, P2 moved to image_2's camera)")
    cameras = tuple(c for c in (loaded.left, loaded.right) if c is not None)
    return CalibOverride(cameras, False, None, f"{path} (intrinsics)")


def _override(streams: list[CameraStream], override: CalibOverride) -> list[CameraStream]:
    if len(override.cameras) < len(streams):
        raise CalibrationError(
            f"--calib {override.origin}: holds {len(override.cameras)} camera(s), the run has {len(streams)}"
        )
    return [Recalibrated(s, c, override.rectified) for s, c in zip(streams, override.cameras, strict=False)]


def open_camera_rig(
    path: Path, source: ScanSource, config: CameraConfig
) -> tuple[CameraRig | None, list[str]]:
    """The cameras of the recording at ``path`` (whose LiDAR is ``source``) as the run uses them,
    and notes saying which were chosen for the user; (None, []) when it has none (or
    ``--camera none``).

    Bags: image topics with CameraInfo, ``Tr`` from TF (LiDAR ``header.frame_id`` -> the image's,
    at the first image stamp) unless ``--calib`` gives one. Sequence folders: ``image_2/``
    (+ ``image_3/``) with calib.txt, or STU's ``port_a_cam_0/`` with camera_config (only when
    asked for: ``occ-ingest stu`` output stays as it is).

    Raises:
        InputError: unknown camera, or a recording kind without cameras given ``--camera``.
        CalibrationError: CameraInfo missing or zero K, no TF path (the tree is listed), a camera
            frame that is not an optical frame.
    """
    from occ_ingest.converters.lidar.folder import FolderSource
    from occ_ingest.converters.lidar.registry import detect_source
    from occ_ingest.converters.ros.camera import NO_CAMERA

    if config.cameras == (NO_CAMERA,):
        return None, []
    kind = detect_source(path)
    if kind == "rosbag":
        return _bag_rig(Path(path), source, config)
    if isinstance(source, FolderSource):
        return _folder_rig(source, config)
    if config.cameras:
        raise ConfigError(
            f"--camera: {path} is a {kind} recording, which holds no camera (bags and sequence folders do)"
        )
    return None, []


def open_camera_run(
    source: ScanSource, config: CameraConfig, path: Path | None = None
) -> tuple[CameraRun | None, list[str]]:
    """The cameras of ``source``'s recording as a run uses them (``SequenceRun(cameras=...)``) and
    the notes saying which were chosen (:func:`open_camera_rig`); (None, []) without a camera.
    ``path``: the recording (default: the source's own file or folder).

    Raises:
        ConfigError: camera options (``--calib``, ``--tf-camera-frame``, ``--max-camera-offset``,
            ``--grid-frame camera``, ``--kitti-size``) on a recording without a camera; see
            :func:`open_camera_rig`.
    """
    from occ_ingest.pipeline.cameras import CameraRun

    path = path if path is not None else recording_path(source)
    rig: CameraRig | None = None
    notes: list[str] = []
    if path is not None:
        rig, notes = open_camera_rig(path, source, config)
    elif config.cameras and config.cameras != ("none",):
        raise ConfigError(f"--camera: {source.name} is not a recording that holds cameras")
    lidar_only = CameraConfig(cameras=config.cameras, tf_lidar_frame=config.tf_lidar_frame)
    if rig is None and config != lidar_only:
        raise ConfigError(
            "--calib, --tf-camera-frame, --max-camera-offset, --grid-frame camera and --kitti-size "
            "need a camera (the recording has none, or --camera none)"
        )
    return (None if rig is None else CameraRun(rig, config)), notes


def recording_path(source: ScanSource) -> Path | None:
    """The file or folder ``source`` reads (a sequence folder, a bag), from what it describes."""
    from occ_ingest.converters.lidar.folder import FolderSource

    if isinstance(source, FolderSource):
        return source.path
    described = source.describe().get("path")
    if isinstance(described, list) and described:
        return Path(described[0])
    return Path(described) if isinstance(described, str) else None


def _bag_rig(path: Path, source: ScanSource, config: CameraConfig) -> tuple[CameraRig | None, list[str]]:
    from occ_ingest.calib.stu import check_optical_frame
    from occ_ingest.converters.ros.bag import BagSource
    from occ_ingest.converters.ros.camera import (
        choose_camera_topics,
        lidar_frame_id,
        open_bag_cameras,
        read_tf,
        tf_transform,
    )
    from occ_ingest.converters.ros.tf import dynamic_edges_on_path

    bag = BagSource([path]).__enter__()
    notes: list[str] = []
    try:
        topics, choice = choose_camera_topics(bag, config.cameras)
        if not topics:
            bag.__exit__()
            return None, []
        streams: list[CameraStream] = list(open_bag_cameras(bag, topics))
        override = None
        if config.calib is not None:
            override = read_calib_override(config.calib, [s.camera.size for s in streams])
            streams = _override(streams, override)
        stamp = int(streams[0].stamps_ns()[0])
        T_right_left = None
        if override is not None and override.T_cam_lidar is not None:
            T_cam_lidar, tr_source, camera_frame = override.T_cam_lidar, override.origin, "image_2"
        else:
            buffer = read_tf(bag)
            topic = getattr(source, "topic", None)
            lidar_frame = config.tf_lidar_frame or (lidar_frame_id(bag, topic) if topic else None)
            camera_frame = config.tf_camera_frame or streams[0].frame_id or ""
            if not lidar_frame or not camera_frame:
                what = "LiDAR" if not lidar_frame else "camera"
                raise CalibrationError(
                    f"{bag.label}: the {what} messages name no frame_id; pass --tf-{what.lower()}-frame "
                    "(or --calib FILE with Tr)"
                )
            T_cam_lidar = tf_transform(buffer, camera_frame, lidar_frame, stamp, where=bag.label)
            tr_source = f"TF {lidar_frame} -> {camera_frame} at stamp {stamp} ns"
            moving = dynamic_edges_on_path(buffer, camera_frame, lidar_frame)
            if moving:  # e.g. a camera on a pan unit: one Tr per sequence is all calib.txt holds
                edges = ", ".join(f"{p} -> {c}" for p, c in moving)
                notes.append(
                    f"Tr: the TF path {lidar_frame} -> {camera_frame} passes /tf edges ({edges}); it is "
                    "read at the first image's stamp and held for the whole sequence"
                )
            right_frame = streams[1].frame_id if len(streams) == 2 else None
            if right_frame and right_frame != camera_frame:
                try:
                    T_right_left = tf_transform(buffer, right_frame, camera_frame, stamp, where=bag.label)
                except CalibrationError:
                    T_right_left = None  # the CameraInfos' P may still hold the baseline
        try:
            check_optical_frame(np.linalg.inv(T_cam_lidar)[:3, :3], camera_frame)
        except CalibrationError as err:
            raise CalibrationError(f"{bag.label}: TF {err}") from err
        rig = build_rig(
            streams, T_cam_lidar, T_right_left=T_right_left, kitti_size=config.kitti_size, tr_source=tr_source
        )
    except BaseException:
        bag.__exit__()
        raise
    return rig, ([choice] if choice else []) + notes


def _folder_rig(source: FolderSource, config: CameraConfig) -> tuple[CameraRig | None, list[str]]:
    from occ_ingest.converters.lidar.folder_cameras import KITTI_FOLDERS, folder_camera_streams

    found = folder_camera_streams(source)
    names = list(config.cameras) or [name for name in KITTI_FOLDERS if name in found]
    if not names:
        return None, []
    for name in names:
        if name not in found:
            raise InputError(
                f"{source.path}: --camera {name!r}: no such camera folder with images (camera folders: "
                f"{', '.join(found) or 'none'})"
            )
    streams: list[CameraStream] = [found[name] for name in names]
    T_cam_lidar = found[names[0]].T_cam_lidar
    tr_source = f"{source.calib_origin()}" if names[0] in KITTI_FOLDERS else "STU camera_config"
    if config.calib is not None:
        override = read_calib_override(config.calib, [s.camera.size for s in streams])
        streams = _override(streams, override)
        if override.T_cam_lidar is not None:
            T_cam_lidar, tr_source = override.T_cam_lidar, override.origin
    if T_cam_lidar is None:
        raise CalibrationError(
            f"{source.path}: no LiDAR -> {names[0]} calibration; pass --calib FILE with Tr"
        )
    rig = build_rig(streams, T_cam_lidar, kitti_size=config.kitti_size, tr_source=tr_source)
    notes = [] if config.cameras else [f"cameras: {' + '.join(source.path.name + '/' + n for n in names)}"]
    return rig, notes
