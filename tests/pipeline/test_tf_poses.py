"""Poses from a recording's trajectory (a bag's /tf) and scans deskewed along recorded poses: the
trajectory read from TF, SE(3) interpolation with golden values, ``voxelize --poses tf`` (the
default for a bag with a /tf trajectory of its LiDAR) and its bad input."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from occ_ingest.converters.ros.tf import TfBuffer, dynamic_edges_on_path, lidar_trajectory
from occ_ingest.errors import CalibrationError, InputError
from occ_ingest.kernel.odometry import OdometryConfig
from occ_ingest.kernel.se3 import deskew_along, poses_along
from occ_ingest.pipeline.voxelize import TrajectoryDeskew, VoxelizeConfig, load_or_estimate_poses
from occ_ingest.scan_source import Scan
from tests.pipeline.test_voxelize_sources import _Scans

RunCli = Callable[..., tuple[int, str, str]]
MS = 1_000_000


def _pose(yaw_deg: float, x: float, y: float = 0.0) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = [x, y]
    return T


# A LiDAR driving at 10 m/s along x while it yaws at 90 deg/s: poses at 0 and 100 ms.
KNOTS = np.array([0, 100 * MS], np.int64)
POSES = np.stack([_pose(0.0, 0.0), _pose(9.0, 1.0)])


def test_poses_along_interpolates_and_continues_the_end_motion() -> None:
    query = np.array([-50 * MS, 50 * MS, 150 * MS, 50 * MS], np.int64)
    expected = [_pose(-4.5, -0.5), _pose(4.5, 0.5), _pose(13.5, 1.5), _pose(4.5, 0.5)]
    np.testing.assert_allclose(poses_along(KNOTS, POSES, query), np.stack(expected), atol=1e-12)


def test_deskew_along_golden_values() -> None:
    """(10, 0, 0) measured at 50 ms (LiDAR yawed 4.5 deg, 0.5 m along x) is (10 cos 4.5 + 0.5,
    10 sin 4.5, 0) in the frame at 0; measured at 150 ms (beyond the last pose: the motion goes on)
    it is R(4.5) (10, 0, 0) + R(9)^T (0.5, 0, 0) in the frame at 100 ms."""
    points = np.array([[10.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 5.0, 1.0]], np.float32)
    at_0 = deskew_along(points, np.array([50, 50, 0]) * MS, KNOTS, POSES, 0)
    np.testing.assert_allclose(at_0, [[10.469173, 0.784591, 0.0]] * 2 + [[0.0, 5.0, 1.0]], atol=1e-5)
    at_100 = deskew_along(points[:1], np.array([150 * MS]), KNOTS, POSES, 100 * MS)
    np.testing.assert_allclose(at_100, [[9.969173 + 0.493844, 0.784591 - 0.078217, 0.0]], atol=1e-5)


class _PosedScans(_Scans):
    """Scans with per-point times, recorded poses and times (as a folder with poses.txt)."""

    def __init__(self, scans: list[Scan], poses: np.ndarray, times: np.ndarray) -> None:
        super().__init__(scans)
        self._poses, self._times = poses, times

    def poses(self) -> np.ndarray:
        return self._poses

    def poses_origin(self) -> str:
        return "memory poses"

    def times(self) -> np.ndarray:
        return self._times


def test_recorded_poses_deskew_scans_with_point_times() -> None:
    """File poses of scans with per-point times: each point is moved along the poses to its scan's
    pose instant (not the whole scan rigidly), golden values as above."""
    points = np.array([[10.0, 0.0, 0.0], [0.0, 5.0, 1.0]], np.float32)
    scans = [
        Scan(points, np.zeros(2, np.float32), None, time_s=t, point_times=np.array([0.05, 0.0]))
        for t in (0.0, 0.1)
    ]
    source = _PosedScans(scans, POSES, np.array([0.0, 0.1]))
    poses, pose_source, deskewing = load_or_estimate_poses(source, VoxelizeConfig(), 2)
    assert pose_source == "file" and isinstance(deskewing, TrajectoryDeskew)
    np.testing.assert_array_equal(poses, POSES)
    np.testing.assert_allclose(
        deskewing.points(0, scans[0], "scan 0"), [[10.469173, 0.784591, 0.0], [0.0, 5.0, 1.0]], atol=1e-5
    )
    np.testing.assert_allclose(
        deskewing.points(1, scans[1], "scan 1")[0], [10.463017, 0.706374, 0.0], atol=1e-5
    )
    no_deskew = VoxelizeConfig(odometry=OdometryConfig(deskew=False))
    assert load_or_estimate_poses(source, no_deskew, 2)[2] is None
    with pytest.raises(
        InputError, match=r"^memory: --poses tf reads the /tf of a PointCloud2 bag, this source has none"
    ):
        load_or_estimate_poses(source, VoxelizeConfig(poses="tf"), 2)


def _buffer() -> TfBuffer:
    """odom -> base_link at 100 Hz (10 m/s along x), base_link -> lidar static (turned 180 deg)."""
    buffer = TfBuffer()
    for k in range(0, 31):
        buffer.add(k * 10 * MS, "odom", "base_link", _pose(0.0, 0.1 * k))
    buffer.add_static("base_link", "lidar", _pose(180.0, 1.0))
    buffer.add_static("base_link", "camera", _pose(0.0, 2.0))
    return buffer


def test_lidar_trajectory_from_tf() -> None:
    buffer = _buffer()
    trajectory = lidar_trajectory(buffer, "lidar", [50 * MS, 150 * MS, 250 * MS])
    assert trajectory is not None and trajectory.origin == "TF odom -> lidar"
    np.testing.assert_array_equal(trajectory.scan_stamps_ns, [50 * MS, 150 * MS, 250 * MS])
    # the samples from 0 (a sweep margin before the first scan, clipped to the samples) to 300 ms
    np.testing.assert_array_equal(trajectory.knots_ns, np.arange(0, 31) * 10 * MS)
    at = {int(t): T for t, T in zip(trajectory.knots_ns, trajectory.T_fixed_lidar, strict=True)}
    np.testing.assert_allclose(at[150 * MS], _pose(180.0, 2.5), atol=1e-12)
    assert lidar_trajectory(buffer, "camera", [0, 10 * MS], "odom") is not None
    static = TfBuffer()
    static.add_static("base_link", "lidar", np.eye(4))
    assert lidar_trajectory(static, "lidar", [0]) is None  # no dynamic edge: no trajectory
    assert lidar_trajectory(buffer, "velodyne", [0]) is None  # the LiDAR is not in TF
    with pytest.raises(CalibrationError, match=r"frame 'map' is not in .*--pose-frame\); TF tree: T"):
        lidar_trajectory(buffer, "lidar", [0], "map", tree="T")
    with pytest.raises(CalibrationError, match=r"frame 'velodyne' is not .*--tf-lidar-frame\); TF tree"):
        lidar_trajectory(buffer, "velodyne", [0], lidar_named=True)
    standing = lidar_trajectory(buffer, "lidar", [0, 10 * MS], "base_link")  # named, static: no motion
    assert standing is not None
    np.testing.assert_allclose(standing.T_fixed_lidar, [_pose(180.0, 1.0)] * 2, atol=1e-12)
    with pytest.raises(
        CalibrationError, match=r"covers 0.30 s .* of the scans \(--poses kiss-icp does without TF\)"
    ):
        lidar_trajectory(buffer, "lidar", [0, 900 * MS])


def _small_config():  # type: ignore[no-untyped-def]
    from occ_ingest.simulation.bag import BagSimulationConfig
    from occ_ingest.simulation.lidar import LidarConfig

    lidar = LidarConfig(columns=128, range_noise=(0.0, 0.0))
    return BagSimulationConfig(scans=4, speed=(10.0, 10.0), image_scale=0.05, lidar=lidar)


def test_dynamic_edges_on_path_tell_a_moving_transform() -> None:
    buffer = _buffer()
    assert dynamic_edges_on_path(buffer, "camera", "lidar") == []  # static: Tr holds for the drive
    assert dynamic_edges_on_path(buffer, "odom", "lidar") == [("odom", "base_link")]


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4-sweep simulated bag (128 columns, tiny images): /tf odom -> base_link at 100 Hz."""
    from occ_ingest.simulation.bag import simulate_bag

    return simulate_bag(tmp_path_factory.mktemp("tfbag") / "drive.mcap", _small_config())


FAST = ("--future", "1", "--stride", "2", "--camera", "none")


def _one_error_line(code: int, err: str, *expected: str) -> str:
    assert code == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for text in expected:
        assert text in lines[0], err
    return lines[0]


def test_bag_with_tf_takes_its_poses_and_says_so(run_cli: RunCli, small_bag: Path, tmp_path: Path) -> None:
    code, _, err = run_cli("voxelize", small_bag, "--out", tmp_path / "auto", *FAST)
    assert code == 0, err
    assert "note: poses: TF odom -> os_sensor (the recording's TF)" in " ".join(err.split())
    seq = tmp_path / "auto" / "drive"
    manifest = json.loads((seq / "manifest.json").read_text())
    assert manifest["pose_source"] == "tf" and manifest["deskewed"] is True
    # poses.txt (KITTI camera convention with the identity Tr of a LiDAR-only run): the true motion
    from occ_ingest.formats.poses import read_poses
    from occ_ingest.simulation.bag import ground_truth_dir, odometry_sampler, rig

    truth = json.loads((ground_truth_dir(small_bag) / "manifest.json").read_text())
    _, base_poses = odometry_sampler(_small_config())
    T = base_poses(np.asarray(truth["scan_stamps_ns"], np.int64)) @ rig(_small_config())["lidar"]
    np.testing.assert_allclose(read_poses(seq / "poses.txt"), np.linalg.inv(T[0]) @ T, atol=1e-5)
    # the same with --poses tf; kiss-icp on request
    code, _, err = run_cli("voxelize", small_bag, "--out", tmp_path / "tf", "--poses", "tf", *FAST)
    assert code == 0, err
    assert (seq / "voxels" / "000000.bin").read_bytes() == (
        tmp_path / "tf" / "drive" / "voxels" / "000000.bin"
    ).read_bytes()
    code, _, err = run_cli("voxelize", small_bag, "--out", tmp_path / "kiss", "--poses", "kiss-icp", *FAST)
    assert code == 0, err
    assert (
        json.loads((tmp_path / "kiss" / "drive" / "manifest.json").read_text())["pose_source"] == "kiss-icp"
    )


def test_tf_pose_bad_input_is_one_error_line(run_cli: RunCli, small_bag: Path, tmp_path: Path) -> None:
    tree = "TF tree: base_link -> camera_optical_frame (static), base_link -> os_sensor (static), odom -> "
    code, _, err = run_cli("voxelize", small_bag, "--out", tmp_path / "a", "--pose-frame", "map", *FAST)
    line = _one_error_line(
        code, err, "drive.mcap /ouster/points: frame 'map' is not in the recording's TF", tree
    )
    assert "base_link (dynamic)" in line
    code, _, err = run_cli(
        "voxelize", small_bag, "--out", tmp_path / "b", "--tf-lidar-frame", "velodyne", *FAST
    )
    _one_error_line(code, err, "frame 'velodyne' is not in the recording's TF", "--tf-lidar-frame", tree)
    code, _, err = run_cli(
        "voxelize", small_bag, "--out", tmp_path / "c", "--poses", "kiss-icp", "--pose-frame", "odom", *FAST
    )
    _one_error_line(code, err, "--pose-frame reads the poses from /tf: it needs --poses tf (not kiss-icp)")
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]  # nothing written


def test_poses_tf_on_a_bag_without_a_tf_trajectory(run_cli: RunCli, tmp_path: Path) -> None:
    """The rig bag has /tf_static only (no odometry): --poses tf says so with the tree; the default
    takes kiss-icp."""
    from tests.conftest import FIXTURES
    from tests.pipeline.camerabags import write_rig_bag

    if not (FIXTURES / "mini-kitti-05").is_dir():
        pytest.skip("../shared/fixtures/mini-kitti-05 is absent")
    bag = write_rig_bag(tmp_path / "rig", FIXTURES)
    code, _, err = run_cli("voxelize", bag, "--out", tmp_path / "out", "--poses", "tf", *FAST)
    _one_error_line(code, err, "no TF path from odom / map / world to the LiDAR frame", "TF tree: ")
