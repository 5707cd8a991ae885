"""KITTI ``poses.txt``: one pose per line, the top 3 x 4 of a 4 x 4 matrix in row-major order."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from calib.validate import check_poses
from occ_ingest import atomic
from occ_ingest.errors import FormatError
from occ_ingest.textio import read_text


def read_poses(path: Path) -> NDArray[np.float64]:
    """Read poses as float64 (N, 4, 4); the frame convention is the file's (see README). Each must
    be a rigid transform (:func:`calib.validate.check_poses`)."""
    path = Path(path)
    lines = read_text(path, "KITTI poses.txt").splitlines()
    rows = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            values = [float(v) for v in line.split()]
        except ValueError as err:
            raise FormatError(f"{path}:{number}: not a row of numbers") from err
        if len(values) != 12:
            raise FormatError(f"{path}:{number}: {len(values)} values, expected 12 (3 x 4 pose)")
        rows.append(values)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    if rows:
        poses[:, :3, :4] = np.asarray(rows).reshape(-1, 3, 4)
    if not np.all(np.isfinite(poses)):
        raise FormatError(f"{path}: poses contain NaN or inf")
    check_poses(poses, str(path))
    return poses


def format_pose_rows(poses: NDArray[np.floating]) -> str:
    """KITTI text for (N, 4, 4) poses, one line of 12 numbers each."""
    array = np.asarray(poses, dtype=np.float64)
    if array.ndim != 3 or array.shape[1:] != (4, 4):
        raise FormatError(f"poses must be an (N, 4, 4) array, got shape {array.shape}")
    return "".join(" ".join(f"{v:.9e}" for v in pose[:3, :4].reshape(-1)) + "\n" for pose in array)


def write_poses(path: Path, poses: NDArray[np.floating]) -> None:
    """Write (N, 4, 4) poses as KITTI rows, atomically."""
    atomic.write_text(Path(path), format_pose_rows(poses))
