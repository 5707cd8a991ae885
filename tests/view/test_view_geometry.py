"""Golden values for the inspection geometry: projection, z-buffer, mask surface, KITTI poses."""

from __future__ import annotations

import numpy as np
import pytest

from occ_ingest.errors import CalibrationError, FormatError
from occ_ingest.grid import SEMANTIC_KITTI_GRID
from occ_ingest.view.geometry import (
    block_any,
    flat_voxel_centers,
    lidar_poses_from_kitti,
    mask_surface,
    project_points,
    split_projection,
    voxel_set,
)
from tests.view.conftest import BASELINE, HEIGHT, TR, WIDTH, K, calib_stereo, poses_cam


def test_project_point_golden() -> None:
    # LiDAR (10, 0, 0) -> camera (0, -0.1, 9.7): u = 621, v = 187.5 - 70 / 9.7.
    P = np.hstack([K, np.zeros((3, 1))])
    proj = project_points(
        np.array([[10.0, 0.0, 0.0], [-5.0, 0.0, 0.0], [10.0, 40.0, 0.0]]), P, TR, WIDTH, HEIGHT
    )
    assert proj.index.tolist() == [0]  # behind the camera and outside the image are dropped
    np.testing.assert_allclose(proj.uv[0], [621.0, 187.5 - 70.0 / 9.7], atol=1e-3)
    np.testing.assert_allclose(proj.depth, [9.7], atol=1e-5)


def test_project_keeps_nearest_per_cell() -> None:
    P = np.hstack([K, np.zeros((3, 1))])
    pts = np.array([[20.0, 0.0, 0.0], [10.0, 0.0, 0.0], [30.0, 0.0, 0.0], [10.0, -3.0, 0.0]])
    proj = project_points(pts, P, TR, WIDTH, HEIGHT, cell_px=16)
    # Points 0, 1, 2 fall in one 16 px cell: only the nearest (1) is kept, then point 3.
    assert sorted(proj.index.tolist()) == [1, 3]


def test_split_projection_stereo_baseline() -> None:
    K2, T = split_projection(calib_stereo().projections["P1"])
    np.testing.assert_allclose(K2, K)
    np.testing.assert_allclose(T[:3, 3], [-BASELINE, 0.0, 0.0], atol=1e-12)
    with pytest.raises(CalibrationError, match="singular"):
        split_projection(np.zeros((3, 4)))


def test_lidar_poses_from_kitti_recovers_motion() -> None:
    T = lidar_poses_from_kitti(poses_cam(3, step=2.0), TR)
    np.testing.assert_allclose(T[:, :3, 3], [[0, 0, 0], [2, 0, 0], [4, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(T[:, :3, :3], np.tile(np.eye(3), (3, 1, 1)), atol=1e-12)


def test_mask_surface_of_a_cube() -> None:
    mask = np.zeros((10, 10, 10), bool)
    mask[2:6, 2:6, 2:6] = True
    assert int(mask_surface(mask).sum()) == 64 - 8
    border = np.zeros((10, 10, 10), bool)
    border[:, :, :3] = True  # touches the grid border: border voxels count as surface
    assert (
        int(mask_surface(border).sum()) == 10 * 10 * 3 - 8 * 8 * 1
    )  # only z = 1 has all six neighbours inside


def test_block_any() -> None:
    mask = np.zeros((4, 4, 4), bool)
    mask[3, 0, 1] = True
    out = block_any(mask, 2)
    assert out.shape == (2, 2, 2)
    assert np.argwhere(out).tolist() == [[1, 0, 0]]
    with pytest.raises(FormatError, match="does not divide"):
        block_any(np.zeros((3, 4, 4), bool), 2)


@pytest.mark.parametrize("factor", [1, 2, 3])
def test_block_any_matches_every_block(factor: int) -> None:
    mask = np.random.default_rng(factor).random((6, 12, 18)) > 0.97
    blocks = mask.reshape(6 // factor, factor, 12 // factor, factor, 18 // factor, factor)
    out = block_any(mask, factor)
    assert (out == blocks.any(axis=(1, 3, 5))).all()
    assert out is not mask


def test_flat_voxel_centers_are_the_grids() -> None:
    grid = SEMANTIC_KITTI_GRID
    flat = np.array([0, 31, 32, 8191, 2_097_151, 1_234_567])
    index = np.stack(np.unravel_index(flat, grid.dims), axis=1)
    centers = flat_voxel_centers(flat, grid)
    assert centers.dtype == np.float32 and centers.shape == (6, 3)
    assert (centers == grid.voxel_centers(index).astype(np.float32)).all()  # the same bits
    assert flat_voxel_centers(np.zeros(0, np.int64), grid).shape == (0, 3)


def test_voxel_set_centres_and_values() -> None:
    mask = np.zeros(SEMANTIC_KITTI_GRID.dims, bool)
    mask[0, 128, 10] = True
    values = np.zeros(SEMANTIC_KITTI_GRID.dims, np.uint16)
    values[0, 128, 10] = 20
    vs = voxel_set(mask, values)
    np.testing.assert_allclose(vs.centers, [[0.1, 0.1, 0.1]], atol=1e-6)
    assert vs.values.tolist() == [20]
    with pytest.raises(FormatError, match="expected"):
        voxel_set(np.zeros((2, 2, 2), bool))
