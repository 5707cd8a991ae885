"""``occluded_and_invalid`` on simple scenes: walls, free space, later viewpoints, both modes."""

from __future__ import annotations

import numpy as np
import pytest

from occ_ingest.errors import ConfigError
from occ_ingest.grid import SEMANTIC_KITTI_GRID, VoxelGridSpec
from occ_ingest.kernel.visibility import occluded_and_invalid

# 40 x 40 x 8 voxels of 1 m; the sensor (0, 0, 0) sits at the centre of voxel (4, 20, 4).
GRID = VoxelGridSpec(dims=(40, 40, 8), voxel_size=1.0, min_corner=(-4.5, -20.5, -4.5))
ORIGIN = np.zeros((1, 3))
BEYOND_WALL_END = np.array([[0.0, 0.0, 0.0], [21.0, 14.0, 0.0]])  # past the wall and beyond its y end
MODES = ("reference", "exact")


def wall_with_end() -> np.ndarray:
    """A wall 10 m ahead (x index 14), 21 voxels wide (y -10..10 m), floor to ceiling."""
    occ = np.zeros(GRID.dims, dtype=bool)
    occ[14, 10:31, :] = True
    return occ


def check_invariants(occ: np.ndarray, occluded: np.ndarray, invalid: np.ndarray) -> None:
    assert occluded[occ].all()  # an occupied voxel occludes itself
    assert not invalid[occ].any()  # and is never invalid
    assert not (invalid & ~occluded).any()  # invalid is a subset of occluded


@pytest.mark.parametrize("mode", MODES)
def test_wall_hides_what_is_behind_it_from_the_current_origin(mode: str) -> None:
    occ = wall_with_end()
    occluded, invalid = occluded_and_invalid(occ, ORIGIN, GRID, mode=mode)  # type: ignore[arg-type]
    check_invariants(occ, occluded, invalid)
    behind = (slice(15, 40), 20, 4)  # straight ahead, beyond the wall
    assert occluded[behind].all() and invalid[behind].all()
    assert occluded[15:, 15:26, :].all() and invalid[15:, 15:26, :].all()
    # The shadow's edge runs from the sensor over the wall's end (10 m, 10 m): y = x.
    assert occluded[25:, 36, 4].all()  # (21.. m, 16 m): in the shadow
    # Free space between the sensor and the wall, behind the sensor and past the wall's end is visible.
    free = np.zeros(GRID.dims, dtype=bool)
    free[5:14, 20, 4] = free[0:4, 20, 4] = free[15:18, 36, 4] = free[10, :, 4] = True
    assert not occluded[free].any() and not invalid[free].any()
    assert occluded.sum() == invalid.sum() + occ.sum()  # one origin: invalid = occluded and free


@pytest.mark.parametrize("mode", MODES)
def test_a_later_origin_beyond_the_wall_end_makes_hidden_voxels_valid(mode: str) -> None:
    occ = wall_with_end()
    occluded_1, invalid_1 = occluded_and_invalid(occ, ORIGIN, GRID, mode=mode)  # type: ignore[arg-type]
    occluded_2, invalid_2 = occluded_and_invalid(occ, BEYOND_WALL_END, GRID, mode=mode)  # type: ignore[arg-type]
    check_invariants(occ, occluded_2, invalid_2)
    np.testing.assert_array_equal(occluded_2, occluded_1)  # .occluded uses the current origin only
    behind = (slice(15, 40), 20, 4)
    assert occluded_2[behind].all() and not invalid_2[behind].any()  # seen from (21, 14, 0)
    assert not (invalid_2 & ~invalid_1).any()  # another viewpoint only removes invalid voxels
    assert invalid_2.sum() < 0.01 * invalid_1.sum()
    # The voxel beside the wall's other end (10 m, -11 m) is hidden by the wall's edge from both.
    assert invalid_2[14, 9, 4] and invalid_1[14, 9, 4]


def test_full_width_wall_reference_and_exact_agree_voxel_for_voxel() -> None:
    occ = np.zeros(GRID.dims, dtype=bool)
    occ[14] = True
    x = np.arange(GRID.dims[0])[:, None, None] * np.ones(GRID.dims, dtype=bool)
    for mode in MODES:
        occluded, invalid = occluded_and_invalid(occ, ORIGIN, GRID, mode=mode)  # type: ignore[arg-type]
        np.testing.assert_array_equal(occluded, x >= 14)
        np.testing.assert_array_equal(invalid, x >= 15)


def test_modes_agree_on_the_wall_scenes() -> None:
    occ = wall_with_end()
    for origins in (ORIGIN, BEYOND_WALL_END):
        ref = occluded_and_invalid(occ, origins, GRID, mode="reference")
        exact = occluded_and_invalid(occ, origins, GRID, mode="exact")
        for a, b in zip(ref, exact, strict=True):
            # The reference's walk cache only differs on voxels grazing the shadow's edges.
            assert np.count_nonzero(a != b) <= 0.001 * a.size
            assert np.count_nonzero(a != b) <= 0.01 * np.count_nonzero(b)


@pytest.mark.parametrize("mode", MODES)
def test_empty_grid_is_all_visible_and_a_lone_voxel_occludes_itself(mode: str) -> None:
    occ = np.zeros(GRID.dims, dtype=bool)
    occluded, invalid = occluded_and_invalid(occ, BEYOND_WALL_END, GRID, mode=mode)  # type: ignore[arg-type]
    assert not occluded.any() and not invalid.any()
    occ[30, 30, 6] = True
    occluded, invalid = occluded_and_invalid(occ, ORIGIN, GRID, mode=mode)  # type: ignore[arg-type]
    check_invariants(occ, occluded, invalid)
    assert occluded[30, 30, 6] and not invalid[30, 30, 6]
    assert occluded.sum() < 0.01 * occ.size


def test_release_grid_wall_and_later_origin() -> None:
    """The release grid, sensor on the corner of voxel (0, 128, 10): a wall 10 m ahead."""
    grid = SEMANTIC_KITTI_GRID
    occ = np.zeros(grid.dims, dtype=bool)
    occ[50, 100:157, :] = True  # x 10..10.2 m, y -5.6..5.8 m
    probe = (100, 128, 10)  # (20.1, 0.1, 0.1) m
    occluded, invalid = occluded_and_invalid(occ, np.zeros((1, 3)), grid)
    check_invariants(occ, occluded, invalid)
    assert occluded[probe] and invalid[probe]
    assert not occluded[20, 128, 10] and not occluded[100, 200, 10]
    origins = np.array([[0.0, 0.0, 0.0], [15.0, 8.0, 0.0]])
    occluded_2, invalid_2 = occluded_and_invalid(occ, origins, grid)
    check_invariants(occ, occluded_2, invalid_2)
    np.testing.assert_array_equal(occluded_2, occluded)
    assert occluded_2[probe] and not invalid_2[probe]


def test_reference_exit_at_index_zero_quirk() -> None:
    """Walking towards negative indices, the reference stops at index 0: that slab never blocks."""
    occ = np.zeros(GRID.dims, dtype=bool)
    occ[0] = True  # a full wall on the x = 0 slab (-4.5..-3.5 m)
    origin = np.array([[-10.0, 0.0, 0.0]])  # outside the grid, behind that wall
    probe = (20, 20, 4)
    occluded, _ = occluded_and_invalid(occ, origin, GRID)
    assert not occluded[probe]
    occluded, _ = occluded_and_invalid(occ, origin, GRID, exit_at_zero=False)
    assert occluded[probe]


def test_bad_arguments() -> None:
    occ = np.zeros(GRID.dims, dtype=bool)
    with pytest.raises(ConfigError, match="visibility mode must be one of reference, exact, got 'fast'"):
        occluded_and_invalid(occ, ORIGIN, GRID, mode="fast")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"occupancy shape \(40, 40, 4\) does not match the grid"):
        occluded_and_invalid(occ[:, :, :4], ORIGIN, GRID)


def test_reference_visit_order_outer_shells_first() -> None:
    """Per shell o: the slab x = nx-1-o, then the side slabs y = o and y = ny-1-o below it (the
    reference's order, duplicates included), as brick offsets of the padded grid."""
    from occ_ingest.kernel.visibility import _padded_bricks, _shell_visits, _voxel

    dims = (3, 4, 1)
    visits = _shell_visits(*dims)
    nby, nbz = _padded_bricks(dims[1]), _padded_bricks(dims[2])
    order = [_voxel(int(v), nby, nbz) for v in visits]
    shell_0 = [(2, 0, 0), (2, 1, 0), (2, 2, 0), (2, 3, 0), (0, 0, 0), (1, 0, 0), (0, 3, 0), (1, 3, 0)]
    shell_1 = [(1, 0, 0), (1, 1, 0), (1, 2, 0), (1, 3, 0), (0, 1, 0), (0, 2, 0)]
    assert order == shell_0 + shell_1
    assert not visits.flags.writeable
