"""Real data through the bag route: the 6 real KITTI 05 scans, their left images and calibration
(``../shared/fixtures/mini-kitti-05``) wrapped into one ROS 2 bag (PointCloud2, Image + CameraInfo from
P2, /tf_static from Tr), converted by ``voxelize``, and checked against the source and the folder route."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from occ_ingest.calib.kitti import read_calib
from occ_ingest.formats.scan import read_scan
from occ_ingest.formats.times import read_times
from occ_ingest.formats.voxels import read_voxel_bits
from occ_ingest.io.rosbag_writer import CAMERA_INFO, IMAGE, POINTCLOUD2, TF, BagWriter
from tests.conftest import fixture_path
from tests.pipeline.camerabags import link_kitti_sequence

RunCli = Callable[..., tuple[int, str, str]]
MINI_KITTI = "mini-kitti-05"
STAMP0_NS = 1_317_000_000_000_000_000
CURRENT_SCAN = ("--future", "0", "--stride", "5")  # frames 0 and 5, the official voxels' frames
LIDAR_FRAME, CAMERA_FRAME = "velodyne", "camera_2_optical"


def T_cam2_velo(kitti: Path) -> np.ndarray:
    """LiDAR -> camera 2 (the image_2 camera): KITTI's Tr maps into camera 0; P2's last column is
    camera 2's offset from it (P2 = K [I | t]), so T = [I | K^-1 P2[:, 3]] Tr."""
    calib = read_calib(kitti / "calib.txt")
    P2 = calib.projections["P2"]
    offset = np.eye(4)
    offset[:3, 3] = np.linalg.solve(P2[:, :3], P2[:, 3])
    return offset @ calib.T_cam_lidar


def write_kitti_bag(path: Path, kitti: Path) -> Path:
    """The sequence as a bag: one PointCloud2 (x, y, z, intensity; KITTI scans are motion-compensated,
    so no per-point time) and one bgr8 Image + CameraInfo (K of P2, no distortion) per scan, all at
    the scan's time of times.txt, and /tf_static velodyne -> camera_2_optical from Tr and P2."""
    times = read_times(kitti / "times.txt")
    K = read_calib(kitti / "calib.txt").projections["P2"][:, :3]
    with BagWriter(path) as bag:
        T_velo_cam = np.linalg.inv(T_cam2_velo(kitti))
        bag.write(
            "/tf_static", TF, STAMP0_NS, bag.transforms(STAMP0_NS, [(LIDAR_FRAME, CAMERA_FRAME, T_velo_cam)])
        )
        for index, seconds in enumerate(times):
            stamp = STAMP0_NS + round(float(seconds) * 1e9)
            scan = read_scan(kitti / "velodyne" / f"{index:06d}.bin")
            cloud = bag.pointcloud(stamp, LIDAR_FRAME, scan[:, :3], scan[:, 3] * 255.0)
            bag.write("/kitti/velo/pointcloud", POINTCLOUD2, stamp + 1000, cloud)
            bgr = cv2.imread(str(kitti / "image_2" / f"{index:06d}.png"), cv2.IMREAD_COLOR)
            image = bag.image(stamp, CAMERA_FRAME, bgr[:, :, ::-1])
            bag.write("/kitti/camera_color_left/image_raw", IMAGE, stamp + 2000, image)
            info = bag.camera_info(stamp, CAMERA_FRAME, (bgr.shape[1], bgr.shape[0]), K, np.zeros(5))
            bag.write("/kitti/camera_color_left/camera_info", CAMERA_INFO, stamp + 3000, info)
    return path


@pytest.fixture(scope="module")
def converted(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Sequence folders of the bag route and of the folder route (current scan only, frames 0, 5)."""
    from occ_ingest.cli import main

    kitti = fixture_path(MINI_KITTI)
    root = tmp_path_factory.mktemp("minikitti")
    folder = link_kitti_sequence(root / "in" / "05", kitti)  # the official voxels stay out of the input
    bag = write_kitti_bag(root / "kitti05.mcap", kitti)
    labels = ("--labels", str(kitti / "labels"))
    assert main(["voxelize", str(bag), "--out", str(root / "bag"), *CURRENT_SCAN, *labels]) == 0
    assert main(["voxelize", str(folder), "--out", str(root / "folder"), *CURRENT_SCAN]) == 0
    return {"kitti": kitti, "bag": root / "bag" / "kitti05", "folder": root / "folder" / "05"}


def test_image_2_is_pixel_identical_to_the_source(converted: dict[str, Path]) -> None:
    written = sorted(p.name for p in (converted["bag"] / "image_2").iterdir())
    assert written == ["000000.png", "000005.png"]
    for name in written:
        source = cv2.imread(str(converted["kitti"] / "image_2" / name), cv2.IMREAD_UNCHANGED)
        image = cv2.imread(str(converted["bag"] / "image_2" / name), cv2.IMREAD_UNCHANGED)
        assert image.shape == source.shape and np.array_equal(image, source)


def test_written_calib_projects_every_point_as_the_source_calib(converted: dict[str, Path]) -> None:
    """The written Tr and P2 in the networks' convention (Tr, then P2[:3, :3]) put every LiDAR point
    on the pixel the source calibration's full KITTI projection (P2 [Tr p; 1]) gives: <= 0.01 px."""
    source = read_calib(converted["kitti"] / "calib.txt")
    written = read_calib(converted["bag"] / "calib.txt")
    np.testing.assert_allclose(written.projections["P2"][:, 3], 0.0, atol=1e-9)  # P2 = [K | 0]
    for frame in (0, 5):
        points = read_scan(converted["kitti"] / "velodyne" / f"{frame:06d}.bin")[:, :3].astype(np.float64)
        homogeneous = np.c_[points, np.ones(len(points))]
        cam_source = homogeneous @ source.T_cam_lidar.T
        front = cam_source[:, 2] > 0.5
        expected = cam_source[front] @ source.projections["P2"].T
        cam = (homogeneous[front] @ written.T_cam_lidar.T)[:, :3]
        got = cam @ written.projections["P2"][:, :3].T
        error = np.linalg.norm(got[:, :2] / got[:, 2:] - expected[:, :2] / expected[:, 2:], axis=1)
        assert front.sum() > 30000 and error.max() <= 0.01


def test_current_scan_bin_equals_the_official_voxels(converted: dict[str, Path]) -> None:
    """The official .bin predates the 2020-08 fix of the voxelizer and sits one voxel higher in z."""
    for frame in (0, 5):
        official = read_voxel_bits(converted["kitti"] / "voxels" / f"{frame:06d}.bin")
        ours = read_voxel_bits(converted["bag"] / "voxels" / f"{frame:06d}.bin")
        shifted = np.zeros_like(ours)
        shifted[:, :, 1:] = ours[:, :, :-1]
        assert official.sum() > 10000 and not official[:, :, 0].any()
        np.testing.assert_array_equal(shifted, official)
        assert not ours[:, :, -1].any()  # nothing lost by the shift


def test_bag_route_gives_the_folder_routes_output(converted: dict[str, Path]) -> None:
    """Voxels, targets, images and calib.txt are the same from the bag and from the folder (the
    poses differ: kiss-icp from the bag, poses.txt from the folder; with --future 0 no grid uses them)."""

    def files(seq: Path) -> dict[str, bytes]:
        found = {
            str(p.relative_to(seq)): p.read_bytes()
            for folder in ("voxels", "image_2")
            for p in sorted((seq / folder).iterdir())
        }
        labels = seq.parent / "labels" / seq.name
        found.update({f"labels/{p.name}": p.read_bytes() for p in sorted(labels.iterdir())})
        return found

    bag, folder = files(converted["bag"]), files(converted["folder"])
    assert sorted(bag) == sorted(folder) and len(bag) > 10
    for name in bag:
        if name.startswith("image_2/"):
            a = cv2.imdecode(np.frombuffer(bag[name], np.uint8), cv2.IMREAD_UNCHANGED)
            b = cv2.imdecode(np.frombuffer(folder[name], np.uint8), cv2.IMREAD_UNCHANGED)
            assert np.array_equal(a, b), name
        else:
            assert bag[name] == folder[name], name
    a, b = read_calib(converted["bag"] / "calib.txt"), read_calib(converted["folder"] / "calib.txt")
    np.testing.assert_allclose(a.T_cam_lidar, b.T_cam_lidar, atol=1e-9)
    for key in ("P0", "P1", "P2", "P3"):
        np.testing.assert_allclose(a.projections[key], b.projections[key], atol=1e-9)
