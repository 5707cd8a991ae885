"""Ground-truth occupancy: the compressed .npz format, and the fast binning against brute force."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
import trimesh

from occ_ingest.errors import FormatError, InputError
from occ_ingest.grid import SEMANTIC_KITTI_GRID
from occ_ingest.simulation import read_ground_truth_occupancy
from occ_ingest.simulation.groundtruth import (
    SurfaceOccupancy,
    occupancy_path,
    read_occupancy,
    sample_surface,
    write_occupancy,
)
from occ_ingest.simulation.mesh import SceneMesh
from occ_ingest.simulation.scene import build_scene
from occ_ingest.simulation.street import make_street
from occ_ingest.simulation.trajectory import vehicle_poses


def _grid(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    grid = np.zeros(SEMANTIC_KITTI_GRID.dims, dtype=np.uint8)
    grid[:, :, :2] = 1
    grid[rng.integers(0, 256, 500), rng.integers(0, 256, 500), rng.integers(0, 32, 500)] = 2
    return grid


def test_occupancy_npz_round_trip_and_determinism(tmp_path: Path) -> None:
    grid = _grid()
    path = occupancy_path(tmp_path, 7)
    assert path == tmp_path / "ground_truth/occupancy/000007.npz"
    write_occupancy(path, grid)
    back = read_ground_truth_occupancy(tmp_path, 7)
    assert back.dtype == np.uint16 and back.shape == (256, 256, 32)
    np.testing.assert_array_equal(back, grid)
    assert path.stat().st_size < 100_000  # compressed (a .label file would be 4 MB)
    with zipfile.ZipFile(path) as archive:
        (member,) = archive.infolist()
        assert member.filename == "occupancy.npy"
        assert member.date_time == (1980, 1, 1, 0, 0, 0)  # no wall-clock time: byte-identical reruns
    again = tmp_path / "again.npz"
    write_occupancy(again, grid)
    assert again.read_bytes() == path.read_bytes()
    assert not any(p.name.startswith(".") for p in path.parent.iterdir())  # atomic: no temp files left


def test_occupancy_writer_rejects_bad_grids(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match=r"occupancy shape \(4, 4, 4\), expected \(256, 256, 32\)"):
        write_occupancy(tmp_path / "a.npz", np.zeros((4, 4, 4), np.uint8))
    with pytest.raises(FormatError, match="occupancy values must be 0, 1 or 2"):
        write_occupancy(tmp_path / "a.npz", np.full(SEMANTIC_KITTI_GRID.dims, 3, np.uint8))
    assert not (tmp_path / "a.npz").exists()


def test_occupancy_reader_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"000003\.npz: file not found"):
        read_ground_truth_occupancy(tmp_path, 3)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip at all")
    with pytest.raises(FormatError, match=r"garbage\.npz: not a ground-truth occupancy \.npz"):
        read_occupancy(garbage)
    other = tmp_path / "other.npz"
    np.savez_compressed(other, labels=np.zeros(3))
    with pytest.raises(FormatError, match=r"other\.npz: no 'occupancy' array \(has \['labels'\]\)"):
        read_occupancy(other)
    wrong = tmp_path / "wrong.npz"
    np.savez_compressed(wrong, occupancy=np.zeros((256, 256, 32), np.uint16))
    with pytest.raises(
        FormatError, match=r"wrong\.npz: occupancy is uint16 \(256, 256, 32\), expected uint8"
    ):
        read_occupancy(wrong)


def test_fast_occupancy_matches_brute_force_binning() -> None:
    """The tiled, pre-filtered sampler gives the grids of binning every surface sample."""
    rng = np.random.default_rng(4)
    street = make_street(rng, 100.0)
    scene = build_scene(rng, street, (45.0, 60.0))
    poses = vehicle_poses(street, np.array([25.0, 41.2]))
    poses[:, 2, 3] += 1.8
    fast = SurfaceOccupancy(scene.mesh, poses)
    mesh = scene.mesh
    verts, faces, source = trimesh.remesh.subdivide_to_size(
        mesh.vertices.astype(np.float64), mesh.triangles.astype(np.int64), max_edge=2.0, return_index=True
    )
    everything = SceneMesh(
        vertices=verts.astype(np.float32),
        triangles=faces.astype(np.uint32),
        triangle_class=mesh.triangle_class[source],
        triangle_label=mesh.triangle_label[source],
        triangle_reflectivity=mesh.triangle_reflectivity[source],
    )
    points, labels = sample_surface(everything)
    assert fast.num_samples < 0.8 * len(points)  # the far / behind parts were skipped
    for pose in poses:
        near = np.flatnonzero(np.all(np.abs(points[:, :2] - pose[:2, 3].astype(np.float32)) < 60.0, axis=1))
        local = np.einsum("ki,ij->kj", points[near].astype(np.float64) - pose[:3, 3], pose[:3, :3])
        index, inside = SEMANTIC_KITTI_GRID.point_to_index(local)
        index, value = index[inside], labels[near[inside]]
        flat = np.ravel_multi_index(index.T, SEMANTIC_KITTI_GRID.dims)
        size = int(np.prod(SEMANTIC_KITTI_GRID.dims))
        anomaly = np.bincount(flat[value == 2], minlength=size)
        inlier = np.bincount(flat[value != 2], minlength=size)
        # Majority of the surface samples per voxel, a tie to the smaller id (1).
        expected = np.where(anomaly > inlier, 2, np.where(inlier > 0, 1, 0)).astype(np.uint8)
        expected = expected.reshape(SEMANTIC_KITTI_GRID.dims)
        assert np.count_nonzero((anomaly > 0) & (inlier >= anomaly)) > 0  # the rule matters here
        got = fast.occupancy(pose)
        assert got.dtype == np.uint8
        occupied = np.count_nonzero(expected)
        assert occupied > 50_000
        # Only rounding at voxel faces may differ (float32 samples, a differently ordered product).
        assert np.count_nonzero(got != expected) <= 1e-4 * occupied
        assert np.count_nonzero(expected == 2) > 100  # an anomaly is in view
        assert np.count_nonzero(got == 2) == pytest.approx(np.count_nonzero(expected == 2), abs=3)
