"""Ground-truth surface occupancy of the scene in the SemanticKITTI grid of each scan's LiDAR frame.

A voxel is occupied when a scene surface passes through it. The surfaces are sampled once on a
regular lattice per triangle (``spacing`` metres, default 0.05 = a quarter voxel), the samples
near the trajectory are kept, and per scan they are moved into the LiDAR frame and binned.
Values: 0 empty, 1 inlier surface, 2 anomaly surface (anomaly wins in a shared voxel).
A surface that only grazes a voxel corner by less than about the spacing can be missed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from occ_ingest.formats.voxels import read_voxel_labels
from occ_ingest.grid import SEMANTIC_KITTI_GRID, VoxelGridSpec
from occ_ingest.simulation.mesh import ANOMALY, SceneMesh

GROUND_TRUTH_DIR = "ground_truth"
OCCUPANCY_DIR = "occupancy"
POSES_LIDAR = "poses_lidar.txt"
_TILE = 8.0


def sample_surface(
    mesh: SceneMesh, spacing: float = 0.05, chunk: int = 4096
) -> tuple[NDArray[np.float32], NDArray[np.uint8]]:
    """Lattice samples of every triangle: points (N, 3) float32 (world) and their labels (N,) uint8.

    Each triangle is sampled as v0 + a*e1 + b*e2 (a + b <= 1) with steps of at most ``spacing``
    along both edges from v0, the vertex opposite the longest edge (so the lattice cells are not
    slivers). Deterministic.
    """
    verts = mesh.vertices.astype(np.float64)
    tris = verts[mesh.triangles.astype(np.int64)]  # (T, 3, 3)
    edge_len = np.stack(
        [np.linalg.norm(tris[:, 2] - tris[:, 1], axis=1), np.linalg.norm(tris[:, 0] - tris[:, 2], axis=1),
         np.linalg.norm(tris[:, 1] - tris[:, 0], axis=1)], axis=1
    )
    apex = np.argmax(edge_len, axis=1)  # vertex opposite the longest edge
    order = (apex[:, None] + np.arange(3)[None, :]) % 3
    tris = np.take_along_axis(tris, order[:, :, None], axis=1)
    e1 = tris[:, 1] - tris[:, 0]
    e2 = tris[:, 2] - tris[:, 0]
    n1 = np.maximum(1, np.ceil(np.linalg.norm(e1, axis=1) / spacing)).astype(np.int64)
    n2 = np.maximum(1, np.ceil(np.linalg.norm(e2, axis=1) / spacing)).astype(np.int64)
    points: list[NDArray[np.float32]] = []
    labels: list[NDArray[np.uint8]] = []
    for start in range(0, len(tris), chunk):
        sl = slice(start, start + chunk)
        c1, c2 = n1[sl], n2[sl]
        counts = (c1 + 1) * (c2 + 1)
        tri = np.repeat(np.arange(len(counts)), counts)
        offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
        local = np.arange(int(counts.sum())) - offsets[tri]
        a = (local // (c2[tri] + 1)) / c1[tri]
        b = (local % (c2[tri] + 1)) / c2[tri]
        keep = a + b <= 1.0 + 1e-9
        tri, a, b = tri[keep], a[keep], b[keep]
        p = tris[sl][tri, 0] + a[:, None] * e1[sl][tri] + b[:, None] * e2[sl][tri]
        points.append(p.astype(np.float32))
        labels.append(mesh.triangle_label[sl][tri])
    return np.concatenate(points), np.concatenate(labels)


class SurfaceOccupancy:
    """Surface samples of a scene, tiled in world xy, for fast per-scan occupancy grids."""

    def __init__(
        self,
        mesh: SceneMesh,
        sensor_poses: NDArray[np.floating],
        grid: VoxelGridSpec = SEMANTIC_KITTI_GRID,
        spacing: float = 0.05,
    ) -> None:
        """Sample ``mesh`` and keep samples that can fall in the grid of any of the (N, 4, 4) poses."""
        from scipy.spatial import cKDTree

        self.grid = grid
        poses = np.asarray(sensor_poses, dtype=np.float64)
        points, labels = sample_surface(mesh, spacing)
        corner = np.abs(np.array([grid.min_corner, grid.max_corner]))
        reach = float(np.hypot(corner[:, 0].max(), corner[:, 1].max())) + 1.0
        dist, nearest = cKDTree(poses[:, :2, 3]).query(points[:, :2].astype(np.float64))
        z_rel = points[:, 2] - poses[nearest, 2, 3]
        zr = 2.0 + max(abs(grid.min_corner[2]), abs(grid.max_corner[2]))
        keep = (dist <= reach) & (np.abs(z_rel) <= zr)
        points, labels = points[keep], labels[keep]
        tiles = np.floor(points[:, :2] / _TILE).astype(np.int64)
        self._t0 = tiles.min(axis=0) if len(tiles) else np.zeros(2, np.int64)
        tiles -= self._t0
        self._ny = int(tiles[:, 1].max()) + 1 if len(tiles) else 1
        key = tiles[:, 0] * self._ny + tiles[:, 1]
        order = np.argsort(key, kind="stable")
        self.points = points[order]
        self.labels = labels[order]
        self._key = key[order]
        self._reach = reach

    @property
    def num_samples(self) -> int:
        """Number of kept surface samples."""
        return len(self.points)

    def occupancy(self, T_world_lidar: NDArray[np.floating]) -> NDArray[np.uint16]:
        """uint16 (X, Y, Z) grid in the LiDAR frame of the 4x4 pose: 0 empty, 1 inlier, 2 anomaly."""
        pose = np.asarray(T_world_lidar, dtype=np.float64)
        centre = pose[:2, 3]
        lo = np.floor((centre - self._reach) / _TILE).astype(np.int64) - self._t0
        hi = np.floor((centre + self._reach) / _TILE).astype(np.int64) - self._t0
        pieces = []
        for tx in range(max(lo[0], 0), hi[0] + 1):
            k0 = tx * self._ny + max(lo[1], 0)
            k1 = tx * self._ny + min(hi[1], self._ny - 1)
            if k1 < k0:
                continue
            i0, i1 = np.searchsorted(self._key, [k0, k1 + 1])
            if i1 > i0:
                pieces.append(np.arange(i0, i1))
        out = np.zeros(self.grid.dims, dtype=np.uint16)
        if not pieces:
            return out
        index = np.concatenate(pieces)
        rot = pose[:3, :3].astype(np.float32)
        local = (self.points[index] - pose[:3, 3].astype(np.float32)) @ rot
        vox, inside = self.grid.point_to_index(local)
        flat = self.grid.flat_index(vox[inside])
        lab = self.labels[index][inside]
        view = out.reshape(-1)
        view[flat[lab != ANOMALY]] = 1
        view[flat[lab == ANOMALY]] = 2
        return out


def occupancy_path(seq_dir: Path, frame: int) -> Path:
    """``<seq>/ground_truth/occupancy/NNNNNN.label``."""
    return Path(seq_dir) / GROUND_TRUTH_DIR / OCCUPANCY_DIR / f"{frame:06d}.label"


def read_ground_truth_occupancy(seq_dir: Path, frame: int) -> NDArray[np.uint16]:
    """Ground-truth occupancy of scan ``frame``: uint16 (256, 256, 32), 0 empty, 1 inlier, 2 anomaly."""
    return read_voxel_labels(occupancy_path(seq_dir, frame))
