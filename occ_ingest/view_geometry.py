"""Geometry for inspection: voxel centres, mask surfaces, KITTI poses and camera projection.

Frames: the LiDAR frame (x forward, y left, z up, metres) carries the voxel grid and scans;
camera frames follow KITTI/OpenCV (z forward, x right, y down). ``T_a_b`` maps points of frame b
into frame a. All functions are pure and vectorised.
"""

from __future__ import annotations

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
    index = np.stack(np.unravel_index(flat, grid.dims), axis=1)
    centers = grid.voxel_centers(index).astype(np.float32)
    if values is None:
        vals = np.zeros(flat.size, dtype=np.uint16)
    else:
        vals = np.asarray(values).reshape(-1)[flat].astype(np.uint16)
    return VoxelSet(centers=centers, values=vals)


def mask_surface(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Voxels of ``mask`` with at least one 6-neighbour outside it (or on the grid border).

    Drawn as cubes, the surface of a solid region looks the same as the region from outside
    and holds far fewer voxels (O(n^2) instead of O(n^3)).
    """
    from scipy import ndimage

    mask = np.asarray(mask, dtype=bool)
    return mask & ~ndimage.binary_erosion(mask, border_value=0)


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
        cell_px: when > 0, keep only the nearest point per cell_px x cell_px pixel cell (a cheap
            z-buffer: what the camera actually sees, and far fewer points).

    Returns:
        The kept points, nearest first when ``cell_px`` > 0, else in input order.
    """
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    M = np.asarray(P, dtype=np.float64) @ np.asarray(T_cam_lidar, dtype=np.float64)
    h = xyz @ M[:, :3].T + M[:, 3]
    depth = h[:, 2]
    front = depth > min_depth
    uv = np.full((xyz.shape[0], 2), -1.0)
    uv[front] = h[front, :2] / depth[front, None]
    keep = front & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    index = np.flatnonzero(keep)
    if cell_px > 0 and index.size:
        cells_x = (width + cell_px - 1) // cell_px
        cell = (uv[index, 1] // cell_px).astype(np.int64) * cells_x + (uv[index, 0] // cell_px).astype(
            np.int64
        )
        order = np.lexsort((depth[index], cell))
        first = np.ones(order.size, dtype=bool)
        first[1:] = cell[order[1:]] != cell[order[:-1]]
        index = index[order[first]]
        index = index[np.argsort(depth[index], kind="stable")]
    return Projection(
        uv=uv[index].astype(np.float32), depth=depth[index].astype(np.float32), index=index.astype(np.int64)
    )
