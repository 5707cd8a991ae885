"""SGBM depth, depth -> pseudo-LiDAR geometry, depth PNG round trip and the staged writer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calib.rectify import virtual_velodyne_T
from converters.kitti_stereo import KittiStereoWriter, depth_to_png_mm, read_depth_png
from occ_ingest.errors import ConfigError, FormatError
from occ_ingest.grid import SEMANTIC_KITTI_GRID
from occ_ingest.stereo_depth import SgbmConfig, depth_to_points, disparity_to_depth, sgbm_depth

P = np.array([[500.0, 0, 320, 0], [0, 500.0, 240, 0], [0, 0, 1, 0]])


def test_depth_to_points_golden_values() -> None:
    depth = np.full((480, 640), np.nan)
    depth[240, 320] = 10.0  # principal point: straight ahead
    depth[240, 420] = 5.0  # 100 px right: x_cam = 1 m
    depth[140, 320] = 5.0  # 100 px up: y_cam = -1 m
    points = depth_to_points(depth, P, virtual_velodyne_T())
    expected = {(10.0, 0.0, 0.0), (5.0, -1.0, 0.0), (5.0, 0.0, 1.0)}  # velodyne x fwd, y left, z up
    assert {tuple(np.round(p, 6)) for p in points.tolist()} == expected
    assert points.dtype == np.float32


def test_points_honour_tr_translation_offset_and_volume() -> None:
    depth = np.full((480, 640), np.nan)
    depth[240, 320] = 10.0
    depth[240, 321] = 60.0  # beyond x = 51.2 m: cropped
    Tr = virtual_velodyne_T(1.0)  # velodyne 1 m above the camera
    points = depth_to_points(depth, P, Tr)
    np.testing.assert_allclose(points, [[10.0, 0.0, -1.0]], atol=1e-6)
    assert len(depth_to_points(depth, P, Tr, grid=None)) == 2
    # a right camera (P[0,3] = -fx B) is shifted back to camera 0, as SGN's kitti_util does
    P3 = P.copy()
    P3[0, 3] = -500.0 * 0.5
    np.testing.assert_allclose(
        depth_to_points(depth, P3, virtual_velodyne_T())[0], [10.0, -0.5, 0.0], atol=1e-6
    )
    assert SEMANTIC_KITTI_GRID.max_corner[0] == pytest.approx(51.2)


def test_sgbm_recovers_a_known_disparity() -> None:
    rng = np.random.default_rng(3)
    texture = (rng.random((240, 400)) * 255).astype(np.uint8)
    shift = 20  # disparity in pixels
    left = texture[:, :-shift]  # a point at left column u is at u - shift on the right
    right = texture[:, shift:]
    depth = sgbm_depth(left, right, fx=400.0, baseline_m=0.1)
    inner = depth[20:-20, 80:-20]
    assert np.isfinite(inner).mean() > 0.9
    assert float(np.nanmedian(inner)) == pytest.approx(400.0 * 0.1 / shift, rel=0.02)


def test_depth_helpers_and_errors() -> None:
    np.testing.assert_allclose(
        disparity_to_depth(np.array([10.0, 0.0, np.nan]), 100.0, 0.5), [5.0, np.nan, np.nan]
    )
    with pytest.raises(ConfigError, match="multiple of 16"):
        SgbmConfig(num_disparities=20)
    with pytest.raises(ConfigError, match="positive"):
        disparity_to_depth(np.ones(2), 100.0, 0.0)
    with pytest.raises(FormatError, match="stereo images differ in size"):
        sgbm_depth(np.zeros((10, 20), np.uint8), np.zeros((10, 22), np.uint8), 1.0, 1.0)


def test_depth_png_round_trip(tmp_path: Path) -> None:
    depth = np.array([[1.2344, 0.0, np.nan], [65.535, 70.0, 0.001]], dtype=np.float32)
    mm = depth_to_png_mm(depth)
    np.testing.assert_array_equal(mm, [[1234, 0, 0], [65535, 0, 1]])
    path = tmp_path / "d.png"
    import cv2

    cv2.imwrite(str(path), mm)
    back = read_depth_png(path)
    np.testing.assert_allclose(back, [[1.234, np.nan, np.nan], [65.535, np.nan, 0.001]], rtol=1e-6)


def test_writer_abort_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "out"
    image = np.zeros((4, 6, 3), np.uint8)
    with pytest.raises(RuntimeError), KittiStereoWriter(out, "00", lidar_name="sgbm") as writer:
        writer.write_frame(0, image, image, depth_m=np.ones((4, 6)), points=np.ones((3, 3)))
        raise RuntimeError("interrupted")
    assert not out.exists()
