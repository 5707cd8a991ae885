"""Stereo depth with OpenCV semi-global block matching, and depth -> pseudo-LiDAR points.

Images are a rectified pair (rows aligned, camera 2 = left). Depth is metres along the optical
axis of the left rectified camera, NaN where unknown. Pseudo-LiDAR points are expressed in the
frame of the calib ``Tr`` (LiDAR or virtual velodyne: x forward, y left, z up, metres) and cropped
to the occupancy volume, as SGN / OccOoD read them.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from occ_ingest.errors import ConfigError, FormatError
from occ_ingest.grid import SEMANTIC_KITTI_GRID, VoxelGridSpec


@dataclass(frozen=True, kw_only=True)
class SgbmConfig:
    """SGBM parameters. ``num_disparities`` 0 picks width / 8 rounded up to a multiple of 16."""

    num_disparities: int = 0
    block_size: int = 5
    uniqueness_ratio: int = 10
    speckle_window: int = 100
    speckle_range: int = 2

    def __post_init__(self) -> None:
        if self.num_disparities < 0 or self.num_disparities % 16:
            raise ConfigError(f"SGBM num_disparities must be a multiple of 16, got {self.num_disparities}")
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise ConfigError(f"SGBM block size must be odd and positive, got {self.block_size}")


def _gray(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    if image.ndim == 3:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), dtype=np.uint8)
    return image


def sgbm_disparity(
    left: NDArray[np.uint8], right: NDArray[np.uint8], config: SgbmConfig | None = None
) -> NDArray[np.float32]:
    """Disparity of the left image in pixels, float32 (H, W), NaN where no match.

    Args:
        left, right: rectified 8-bit images (H, W) or (H, W, 3) BGR of the same size.
    """
    cfg = config or SgbmConfig()
    if left.shape[:2] != right.shape[:2]:
        raise FormatError(f"stereo images differ in size: {left.shape[:2]} vs {right.shape[:2]}")
    width = left.shape[1]
    num = cfg.num_disparities or max(16, int(np.ceil(width / 8 / 16)) * 16)
    block = cfg.block_size
    matcher = cv2.StereoSGBM.create(
        minDisparity=0,
        numDisparities=num,
        blockSize=block,
        P1=8 * block * block,
        P2=32 * block * block,
        disp12MaxDiff=1,
        uniquenessRatio=cfg.uniqueness_ratio,
        speckleWindowSize=cfg.speckle_window,
        speckleRange=cfg.speckle_range,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    raw = matcher.compute(_gray(left), _gray(right))
    disparity = raw.astype(np.float32) / 16.0
    disparity[raw <= 0] = np.nan
    return disparity


def disparity_to_depth(
    disparity: NDArray[np.floating], fx: float, baseline_m: float, max_depth_m: float = 80.0
) -> NDArray[np.float32]:
    """Depth z = fx * B / d in metres (H, W); NaN for invalid disparity or depth beyond ``max_depth_m``."""
    if fx <= 0 or baseline_m <= 0:
        raise ConfigError(f"focal length and baseline must be positive, got fx={fx}, B={baseline_m}")
    disp = np.asarray(disparity, dtype=np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.float32(fx * baseline_m) / disp
    depth[~np.isfinite(depth) | (depth <= 0) | (depth > max_depth_m)] = np.nan
    return depth


def sgbm_depth(
    left: NDArray[np.uint8],
    right: NDArray[np.uint8],
    fx: float,
    baseline_m: float,
    *,
    config: SgbmConfig | None = None,
    max_depth_m: float = 80.0,
) -> NDArray[np.float32]:
    """Depth in metres (H, W) of the left rectified image from SGBM (see :func:`sgbm_disparity`)."""
    return disparity_to_depth(sgbm_disparity(left, right, config), fx, baseline_m, max_depth_m)


def depth_to_points(
    depth_m: NDArray[np.floating],
    P: NDArray[np.floating],
    T_cam_lidar: NDArray[np.floating],
    grid: VoxelGridSpec | None = SEMANTIC_KITTI_GRID,
    stride: int = 1,
) -> NDArray[np.float32]:
    """Back-project a depth image into points of the ``Tr`` frame.

    Args:
        depth_m: (H, W) depth in metres of the camera with projection ``P``; NaN/<=0 ignored.
        P: (3, 4) rectified projection of that camera w.r.t. camera 0 (KITTI ``P2``); its 4th
            column is the camera's offset, handled like SGN's ``kitti_util`` (b = -P[:, 3] / f).
        T_cam_lidar: (4, 4) ``Tr``: LiDAR (or virtual velodyne) -> camera 0, metres.
        grid: keep only points inside this volume (None keeps all).
        stride: use every ``stride``-th pixel in both directions.

    Returns:
        float32 (N, 3) x, y, z in metres in the Tr frame.
    """
    depth = np.asarray(depth_m, dtype=np.float64)[::stride, ::stride]
    proj = np.asarray(P, dtype=np.float64)
    fx, fy, cx, cy = proj[0, 0], proj[1, 1], proj[0, 2], proj[1, 2]
    rows, cols = np.nonzero(np.isfinite(depth) & (depth > 0))
    z = depth[rows, cols]
    u = cols.astype(np.float64) * stride
    v = rows.astype(np.float64) * stride
    x_cam = (u - cx) * z / fx - proj[0, 3] / fx
    y_cam = (v - cy) * z / fy - proj[1, 3] / fy
    cam = np.stack([x_cam, y_cam, z], axis=1)
    T_lidar_cam = np.linalg.inv(np.asarray(T_cam_lidar, dtype=np.float64))
    points = cam @ T_lidar_cam[:3, :3].T + T_lidar_cam[:3, 3]
    if grid is not None:
        _, inside = grid.point_to_index(points)
        points = points[inside]
    return points.astype(np.float32)
