import numpy as np
import pytest

from occ_ingest.errors import ConfigError
from occ_ingest.grid import SEMANTIC_KITTI_GRID, VoxelGridSpec


def test_default_grid_geometry() -> None:
    grid = SEMANTIC_KITTI_GRID
    assert grid.dims == (256, 256, 32) and grid.num_voxels == 2_097_152
    assert np.allclose(grid.max_corner, (51.2, 25.6, 4.4))
    assert grid.origin_voxel() == (0, 128, 10)


def test_point_to_index_golden_values() -> None:
    points = np.array(
        [
            [0.0, -25.6, -2.0],
            [0.1, 0.0, 0.0],
            [51.19, 25.59, 4.39],
            [51.2, 0, 0],
            [-0.01, 0, 0],
            [1.0, 0.3, -1.9],
        ]
    )
    index, inside = SEMANTIC_KITTI_GRID.point_to_index(points)
    assert inside.tolist() == [True, True, True, False, False, True]
    assert index[inside].tolist() == [[0, 0, 0], [0, 128, 10], [255, 255, 31], [5, 129, 0]]


def test_flat_index_is_c_order_z_fastest() -> None:
    grid = SEMANTIC_KITTI_GRID
    idx = np.array([[0, 0, 1], [0, 1, 0], [1, 0, 0], [3, 7, 5]])
    assert grid.flat_index(idx).tolist() == [1, 32, 8192, (3 * 256 + 7) * 32 + 5]
    dense = np.zeros(grid.dims, dtype=bool)
    dense[3, 7, 5] = True
    assert np.flatnonzero(dense).tolist() == [(3 * 256 + 7) * 32 + 5]


def test_voxel_centers() -> None:
    grid = SEMANTIC_KITTI_GRID
    assert np.allclose(grid.voxel_centers(np.array([[0, 128, 10]])), [[0.1, 0.1, 0.1]])
    centers = grid.voxel_centers()
    assert centers.shape == (256, 256, 32, 3)
    assert np.allclose(centers[255, 0, 31], [51.1, -25.5, 4.3])


def test_other_grid_and_downsampling() -> None:
    grid = VoxelGridSpec(dims=(100, 80, 10), voxel_size=0.5, min_corner=(-25, -20, -3))
    assert grid.origin_voxel() == (50, 40, 6)
    assert SEMANTIC_KITTI_GRID.downsampled(8).dims == (32, 32, 4)
    with pytest.raises(ConfigError, match="does not divide"):
        SEMANTIC_KITTI_GRID.downsampled(3)
    with pytest.raises(ConfigError, match="voxel size"):
        VoxelGridSpec(voxel_size=0)
