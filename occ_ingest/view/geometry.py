"""Geometry for inspection: voxel centres, mask surfaces, KITTI poses and camera projection.

Frames: the LiDAR frame (x forward, y left, z up, metres) carries the voxel grid and scans;
camera frames follow KITTI/OpenCV (z forward, x right, y down). ``T_a_b`` maps points of frame b
into frame a. All functions are pure and vectorised.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from occ_ingest.errors import CalibrationError, FormatError
from occ_ingest.grid import SEMANTIC_KITTI_GRID, VoxelGridSpec


@dataclass(frozen=True)
class VoxelSet:
    """Some voxels of a grid: (N, 3) float32 centres in metres (grid/LiDAR frame) and their values."""

    centers: NDArray[np.float32]
    values: NDArray[np.uint16]

    def __len__(self) -> int:
        return int(self.centers.shape[0])


def voxel_set(
    mask: NDArray[np.bool_],
    values: NDArray[np.integer] | None = None,
    grid: VoxelGridSpec = SEMANTIC_KITTI_GRID,
) -> VoxelSet:
    """Centres (and values, e.g. class ids) of the voxels where ``mask`` is set, in C order.

    Args:
        mask: (X, Y, Z) bool grid.
        values: (X, Y, Z) integer grid read at the selected voxels; zeros when None.
        grid: geometry of the grid.
    """
    if mask.shape != grid.dims:
        raise FormatError(f"voxel grid shape {mask.shape}, expected {grid.dims}")
    flat = np.flatnonzero(mask)
    if values is None:
        vals = np.zeros(flat.size, dtype=np.uint16)
    else:
        vals = np.asarray(values).reshape(-1)[flat].astype(np.uint16)
    return VoxelSet(centers=flat_voxel_centers(flat, grid), values=vals)


@functools.lru_cache(maxsize=8)
def _axis_centers(grid: VoxelGridSpec) -> tuple[NDArray[np.float32], ...]:
    low = np.asarray(grid.min_corner, dtype=np.float64)
    return tuple(
        (low[axis] + (np.arange(n, dtype=np.float64) + 0.5) * grid.voxel_size).astype(np.float32)
        for axis, n in enumerate(grid.dims)
    )


def flat_voxel_centers(
    flat: NDArray[np.integer], grid: VoxelGridSpec = SEMANTIC_KITTI_GRID
) -> NDArray[np.float32]:
    """(N, 3) float32 centres (metres, grid frame) of the voxels of C-order linear ids ``flat``: the
    values of ``grid.voxel_centers`` read from a per-axis lattice (no float64 (N, 3) arrays)."""
    _, ny, nz = grid.dims
    cx, cy, cz = _axis_centers(grid)
    ix, rest = np.divmod(np.asarray(flat, dtype=np.int64), ny * nz)
    iy, iz = np.divmod(rest, nz)
    centers = np.empty((ix.size, 3), dtype=np.float32)
    centers[:, 0] = cx[ix]
    centers[:, 1] = cy[iy]
    centers[:, 2] = cz[iz]
    return centers


def mask_surface(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Voxels of an (X, Y, Z) ``mask`` with at least one 6-neighbour outside it or off the grid.

    Drawn as cubes, the surface of a solid region looks the same as the region from outside
    and holds far fewer voxels (O(n^2) instead of O(n^3)).
    """
    m = np.asarray(mask, dtype=bool)
    p = np.pad(m, 1)
    interior = (
        p[:-2, 1:-1, 1:-1]
        & p[2:, 1:-1, 1:-1]
        & p[1:-1, :-2, 1:-1]
        & p[1:-1, 2:, 1:-1]
        & p[1:-1, 1:-1, :-2]
        & p[1:-1, 1:-1, 2:]
    )
    return m & ~interior


def block_any(mask: NDArray[np.bool_], factor: int) -> NDArray[np.bool_]:
    """(X/f, Y/f, Z/f) mask of the factor^3 blocks holding at least one set voxel (dims must divide)."""
    m = np.asarray(mask, dtype=bool)
    if factor < 1 or any(n % factor for n in m.shape):
        raise FormatError(f"block factor {factor} does not divide mask shape {m.shape}")
    if factor == 1:
        return m.copy()
    out = m
    for axis in range(3):  # one axis at a time: each pass shrinks what the next one reads
        parts = [out[(slice(None),) * axis + (slice(k, None, factor),)] for k in range(factor)]
        out = functools.reduce(np.logical_or, parts[1:], parts[0])
    return out


def lidar_poses_from_kitti(
    poses_cam: NDArray[np.floating], T_cam_lidar: NDArray[np.floating]
) -> NDArray[np.float64]:
    """LiDAR poses T_k = Tr^-1 P_k Tr from KITTI camera-0 poses P_k (N, 4, 4); world: LiDAR of scan 0."""
    tr = np.asarray(T_cam_lidar, dtype=np.float64)
    return np.linalg.inv(tr) @ np.asarray(poses_cam, dtype=np.float64) @ tr


def split_projection(P: NDArray[np.floating]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """KITTI rectified projection P = K [I | t] -> (K (3, 3), T_cam_cam0 (4, 4) translation by t, metres)."""
    proj = np.asarray(P, dtype=np.float64)
    K = proj[:, :3].copy()
    if abs(np.linalg.det(K)) < 1e-12 or abs(K[2, 2]) < 1e-12:
        raise CalibrationError("projection matrix has a singular 3 x 3 part (not K [I | t])")
    if np.abs(K[2, :2]).max() > 1e-9 or np.abs(K[1, 0]) > 1e-9:
        raise CalibrationError(
            "projection matrix is not of the rectified form K [I | t] (upper-triangular K)"
        )
    T = np.eye(4)
    T[:3, 3] = np.linalg.solve(K, proj[:, 3])
    return K, T


@dataclass(frozen=True)
class Projection:
    """Points projected into an image: (M, 2) float32 pixels, (M,) depth (metres), (M,) source rows."""

    uv: NDArray[np.float32]
    depth: NDArray[np.float32]
    index: NDArray[np.int64]


def project_points(
    points: NDArray[np.floating],
    P: NDArray[np.floating],
    T_cam_lidar: NDArray[np.floating],
    width: int,
    height: int,
    *,
    min_depth: float = 0.5,
    cell_px: int = 0,
) -> Projection:
    """Project LiDAR-frame points into a KITTI camera: uv ~ P @ T_cam_lidar @ [p; 1].

    Args:
        points: (N, >=3) positions in metres, LiDAR frame.
        P: (3, 4) projection of the camera (applies to camera-0 rectified coordinates).
        T_cam_lidar: (4, 4) LiDAR -> camera 0 (calib ``Tr``).
        width, height: image size in pixels; points outside are dropped.
        min_depth: points closer than this (metres along the optical axis) are dropped.
        cell_px: when > 0, keep only the nearest point (to 1 cm) per cell_px x cell_px pixel cell
            (a cheap z-buffer: what the camera actually sees, and far fewer points).

    Returns:
        The kept points: in input order, or in pixel-cell order when ``cell_px`` > 0.
    """
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    M = np.asarray(P, dtype=np.float64) @ np.asarray(T_cam_lidar, dtype=np.float64)
    # A contiguous right operand keeps numpy on its fast matmul path.
    h = xyz @ np.ascontiguousarray(M[:, :3].T) + M[:, 3]
    index = np.flatnonzero(h[:, 2] > min_depth)
    depth = h[index, 2]
    uv = h[index, :2] / depth[:, None]
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    index, depth, uv = index[inside], depth[inside], uv[inside]
    if cell_px > 0 and index.size:
        # One int64 sort key: pixel cell in the high bits, depth in centimetres in the low 24 bits.
        cells_x = (width + cell_px - 1) // cell_px
        cell = (uv[:, 1] // cell_px).astype(np.int64) * cells_x + (uv[:, 0] // cell_px).astype(np.int64)
        key = (cell << 24) | np.minimum(depth * 100.0, (1 << 24) - 1).astype(np.int64)
        order = np.argsort(key)
        sorted_cell = cell[order]
        first = np.ones(order.size, dtype=bool)
        first[1:] = sorted_cell[1:] != sorted_cell[:-1]
        keep = order[first]
        index, depth, uv = index[keep], depth[keep], uv[keep]
    return Projection(uv=uv.astype(np.float32), depth=depth.astype(np.float32), index=index.astype(np.int64))
