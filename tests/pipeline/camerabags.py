"""Multi-sensor test bags for ``voxelize --camera``: real LiDAR points (the 6 KITTI HDL-64 scans
of ``mini-kitti-05``, every 4th point, through :mod:`tests.sources.cloudbags`), a camera whose
images hold Gaussian dots at the distorted projections of known camera-frame points, its
CameraInfo, and ``/tf_static``.

The camera runs at the LiDAR's 10 Hz, ``offset_ns`` after each sweep start; ``drop`` leaves out
camera frames. The rig: base_link -> lidar (1.8 m up, yawed by ``lidar_yaw_deg``) and
base_link -> camera_optical (forward, 1.5 m up).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from occ_ingest.calib.camera import CameraModel

from ..sources.cloudbags import LAYOUTS, PERIOD_NS, Messages, cloud_records, real_clouds, write_bag

MINI_KITTI = "mini-kitti-05/velodyne"
LIDAR_TOPIC = "/ouster/points"
CAMERA_TOPIC = "/camera/image_raw"
INFO_TOPIC = "/camera/camera_info"
RIGHT_TOPIC = "/camera/right/image_raw"
RIGHT_INFO_TOPIC = "/camera/right/camera_info"
BASELINE_M = 0.5
COMPRESSED = "sensor_msgs/msg/CompressedImage"
SIZE = (640, 480)
K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
D = np.array([-0.12, 0.03, 0.001, -0.0005, 0.0])
# Dots: camera-frame points (x right, y down, z forward), metres.
DOTS = np.array([[x, y, z] for x in (-3.0, 0.0, 3.0) for y in (-1.0, 0.5) for z in (8.0,)])
R_BASE_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical axes in base_link


def T_base_lidar(yaw_deg: float = 0.0) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[2, 3] = 1.8
    return T


def T_base_cam(right: bool = False) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R_BASE_CAM
    T[:3, 3] = [0.3, -BASELINE_M if right else 0.0, 1.5]
    return T


def dot_image(camera: CameraModel, sigma: float = 1.5) -> np.ndarray:
    """(H, W, 3) uint8: grey background, a Gaussian dot at each of DOTS' (distorted) pixels."""
    uv = camera.project(DOTS)
    v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float64)
    image = np.full((camera.height, camera.width), 30.0)
    for cu, cv in uv:
        image += 200.0 * np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * sigma**2))
    grey = np.clip(np.rint(image), 0, 255).astype(np.uint8)
    return np.repeat(grey[:, :, None], 3, axis=2)


@dataclass
class RigBag:
    """Options of :func:`write_rig_bag` (defaults: a good recording)."""

    scans: int = 6  # mini-kitti-05 holds 6
    offset_ns: int = 30_000_000
    drop: Sequence[int] = ()
    camera_period_ns: int = PERIOD_NS
    clock_shift_ns: int = 0
    encoding: str = "bgr8"
    compressed: str | None = None  # "jpg" / "png": a CompressedImage topic instead
    corrupt: Sequence[int] = ()  # camera frames whose compressed bytes are cut
    K: np.ndarray = field(default_factory=K.copy)
    D: np.ndarray = field(default_factory=D.copy)
    info: bool = True
    tf: bool = True
    lidar_yaw_deg: float = 0.0
    stereo: bool = False  # a right camera too (RIGHT_TOPIC), BASELINE_M to the right
    stride: int = 4  # every stride-th LiDAR point


def camera_model(options: RigBag) -> CameraModel:
    return CameraModel(width=SIZE[0], height=SIZE[1], K=options.K, D=options.D)


def write_rig_bag(path: Path, fixtures: Path, options: RigBag | None = None) -> Path:
    """An MCAP bag at ``path`` (a ROS 2 folder) with the LiDAR, camera and TF of ``options``."""
    options = options or RigBag()
    m = Messages(ros1=False)
    clouds = real_clouds(fixtures, count=options.scans, stride=options.stride, folder=MINI_KITTI)
    rotation = T_base_lidar(options.lidar_yaw_deg)[:3, :3].T  # the same scene seen by a yawed LiDAR
    clouds = [
        type(c)(
            points=(c.points @ rotation.T).astype(np.float32),
            intensity=c.intensity,
            seconds=c.seconds,
            start_ns=c.start_ns,
        )
        for c in clouds
    ]
    records: list[tuple[str, int, Any, str]] = cloud_records(clouds, LAYOUTS["ouster"], False, LIDAR_TOPIC)
    camera = CameraModel(width=SIZE[0], height=SIZE[1], K=K, D=D)  # the images' true camera
    image = dot_image(camera)
    first = clouds[0].start_ns
    n_frames = (
        clouds[-1].start_ns + PERIOD_NS - first
    ) // options.camera_period_ns + 1  # past the last sweep
    for k in range(int(n_frames)):
        if k in options.drop:
            continue
        stamp = first + k * options.camera_period_ns + options.offset_ns + options.clock_shift_ns
        header = m.header(stamp, "camera_optical")
        if options.compressed is not None:
            msg = m.compressed(header, image, options.compressed)
            if k in options.corrupt:
                msg = m.T["sensor_msgs/msg/CompressedImage"](
                    header=header, format=msg.format, data=msg.data[:40]
                )
            records.append(
                (CAMERA_TOPIC + "/compressed", stamp + 1_000_000, msg, "sensor_msgs/msg/CompressedImage")
            )
        else:
            msg = m.image(header, image, "bgr8")
            msg.encoding = options.encoding
            records.append((CAMERA_TOPIC, stamp + 1_000_000, msg, "sensor_msgs/msg/Image"))
        if options.info:
            P = np.hstack([options.K, np.zeros((3, 1))])
            info = m.camera_info(m.header(stamp, "camera_optical"), SIZE, options.K, options.D, P)
            records.append((INFO_TOPIC, stamp + 1_000_000, info, "sensor_msgs/msg/CameraInfo"))
        if options.stereo:
            right = m.image(m.header(stamp, "camera_right_optical"), image, "bgr8")
            records.append((RIGHT_TOPIC, stamp + 2_000_000, right, "sensor_msgs/msg/Image"))
            P = np.hstack([options.K, np.zeros((3, 1))])
            info = m.camera_info(m.header(stamp, "camera_right_optical"), SIZE, options.K, options.D, P)
            records.append((RIGHT_INFO_TOPIC, stamp + 2_000_000, info, "sensor_msgs/msg/CameraInfo"))
    if options.tf:
        tf = m.tf(
            [
                m.transform(first, "base_link", "lidar", T_base_lidar(options.lidar_yaw_deg)),
                m.transform(first, "base_link", "camera_optical", T_base_cam()),
                *(
                    [m.transform(first, "base_link", "camera_right_optical", T_base_cam(True))]
                    if options.stereo
                    else []
                ),
            ]
        )
        records.append(("/tf_static", first, tf, "tf2_msgs/msg/TFMessage"))
    return write_bag(path, "mcap", records)


def T_cam_lidar(options: RigBag | None = None) -> np.ndarray:
    """The LiDAR -> camera transform the bag's TF holds."""
    options = options or RigBag()
    return np.linalg.inv(T_base_cam()) @ T_base_lidar(options.lidar_yaw_deg)


def link_kitti_sequence(target: Path, source: Path) -> Path:
    """``target`` as a KITTI sequence folder of symbolic links to ``source``'s (mini-kitti-05's)
    scans, labels, image_2 and calib/poses/times (its official voxels stay out)."""
    for name in ("velodyne", "labels", "image_2"):
        (target / name).mkdir(parents=True)
        for file in (source / name).iterdir():
            (target / name / file.name).symlink_to(file)
    for name in ("calib.txt", "poses.txt", "times.txt"):
        (target / name).symlink_to(source / name)
    return target
