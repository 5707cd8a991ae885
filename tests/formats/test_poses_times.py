from pathlib import Path

import numpy as np
import pytest

from occ_ingest.errors import FormatError
from occ_ingest.formats.poses import read_poses, write_poses
from occ_ingest.formats.times import read_times, write_times

from ..conftest import fixture_path


def test_poses_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    poses = np.tile(np.eye(4), (5, 1, 1))
    rotations, _ = np.linalg.qr(rng.normal(size=(5, 3, 3)))
    poses[:, :3, :3] = rotations * np.sign(np.linalg.det(rotations))[:, None, None]  # proper rotations
    poses[:, :3, 3] = rng.normal(size=(5, 3)) * 100
    write_poses(tmp_path / "poses.txt", poses)
    np.testing.assert_allclose(read_poses(tmp_path / "poses.txt"), poses, rtol=1e-9)


def test_times_round_trip(tmp_path: Path) -> None:
    times = np.array([0.0, 0.1, 0.2034567, 1234.5])
    write_times(tmp_path / "times.txt", times)
    np.testing.assert_allclose(read_times(tmp_path / "times.txt"), times, rtol=1e-6)


def test_bad_pose_rows(tmp_path: Path) -> None:
    path = tmp_path / "poses.txt"
    path.write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(FormatError, match=r"poses.txt:1: 11 values, expected 12"):
        read_poses(path)
    path.write_text("1 0 0 nan 0 1 0 0 0 0 1 0\n")
    with pytest.raises(FormatError, match="NaN"):
        read_poses(path)


def test_real_kitti_00_poses() -> None:
    poses = read_poses(fixture_path("evo/test/data/KITTI_00_gt.txt"))
    assert poses.shape == (4541, 4, 4)
    step = poses[1, :3, 3] - poses[0, :3, 3]
    # Camera frame: z is forward, so the first step is ~0.8587 m straight ahead.
    assert step[2] == pytest.approx(0.8587, abs=1e-4)
    assert np.linalg.norm(step) == pytest.approx(0.8604, abs=1e-4)
    times = read_times(fixture_path("evo/test/data/KITTI_00_gt_times.txt"))
    assert len(times) == 4541 and np.all(np.diff(times) > 0)
