from pathlib import Path

import numpy as np
import pytest

from occ_ingest.errors import FormatError
from occ_ingest.formats.voxels import (
    read_voxel_bits,
    read_voxel_labels,
    write_voxel_bits,
    write_voxel_labels,
)
from occ_ingest.grid import SEMANTIC_KITTI_GRID, VoxelGridSpec


def test_bit_file_golden_bytes(tmp_path: Path) -> None:
    grid = np.zeros((256, 256, 32), dtype=bool)
    grid[0, 0, 0] = True  # first voxel -> most significant bit of byte 0
    grid[0, 0, 15] = True  # voxel 15 -> least significant bit of byte 1
    grid[0, 1, 0] = True  # voxel 32 (y step = 32 voxels) -> MSB of byte 4
    path = tmp_path / "000000.bin"
    write_voxel_bits(path, grid)
    data = path.read_bytes()
    assert len(data) == 262_144
    assert data[:5] == bytes([0x80, 0x01, 0, 0, 0x80])
    np.testing.assert_array_equal(read_voxel_bits(path), grid)


def test_label_file_golden_bytes_and_round_trip(tmp_path: Path) -> None:
    labels = np.zeros((256, 256, 32), dtype=np.uint16)
    labels[0, 0, 1] = 2
    labels[1, 0, 0] = 0x0102
    path = tmp_path / "000000.label"
    write_voxel_labels(path, labels)
    data = path.read_bytes()
    assert len(data) == 4_194_304
    assert data[2:4] == b"\x02\x00"
    offset = (1 * 256 * 32) * 2  # voxel (1, 0, 0) is voxel 8192
    assert data[offset : offset + 2] == b"\x02\x01"
    np.testing.assert_array_equal(read_voxel_labels(path), labels)


def test_random_round_trip_other_grid(tmp_path: Path) -> None:
    grid = VoxelGridSpec(dims=(16, 8, 4))
    rng = np.random.default_rng(1)
    bits = rng.random(grid.dims) > 0.5
    labels = rng.integers(0, 300, grid.dims).astype(np.uint16)
    write_voxel_bits(tmp_path / "a.invalid", bits, grid)
    write_voxel_labels(tmp_path / "a.label", labels, grid)
    np.testing.assert_array_equal(read_voxel_bits(tmp_path / "a.invalid", grid), bits)
    np.testing.assert_array_equal(read_voxel_labels(tmp_path / "a.label", grid), labels)


def test_wrong_size_voxel_file_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "000005.invalid"
    path.write_bytes(b"\0" * 1000)
    with pytest.raises(FormatError, match=r"000005.invalid: 1000 bytes, expected 262144"):
        read_voxel_bits(path)
    label = tmp_path / "000005.label"
    label.write_bytes(b"\0" * 262_144)
    with pytest.raises(FormatError, match=r"000005.label: 262144 bytes, expected 4194304"):
        read_voxel_labels(label, SEMANTIC_KITTI_GRID)
    with pytest.raises(FormatError, match="shape"):
        write_voxel_bits(tmp_path / "x.bin", np.zeros((2, 2, 2)))
