"""KITTI odometry ``calib.txt``: ``P0``..``P3`` (3 x 4 projections) and ``Tr`` (3 x 4, LiDAR -> camera 0).

Each line is ``KEY: v1 ... v12`` in row-major order. The writer emits no blank lines, because
OccOoD and others read the file only until the first blank line. The reader keeps extra keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from occ_ingest import atomic
from occ_ingest.errors import CalibrationError, FormatError, InputError

PROJECTION_KEYS = ("P0", "P1", "P2", "P3")


@dataclass(frozen=True)
class KittiCalib:
    """KITTI odometry calibration.

    Attributes:
        projections: ``P0``..``P3`` as float64 (3, 4) camera projection matrices (pixels).
        T_cam_lidar: (4, 4) transform from the LiDAR frame to camera 0 (the ``Tr`` line), metres.
        extra: any other keys of the file, as flat float64 arrays, kept for round trips.
    """

    projections: dict[str, NDArray[np.float64]]
    T_cam_lidar: NDArray[np.float64]
    extra: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key, matrix in self.projections.items():
            if np.asarray(matrix).shape != (3, 4):
                raise CalibrationError(f"calib {key} must be 3 x 4, got {np.asarray(matrix).shape}")
        if np.asarray(self.T_cam_lidar).shape != (4, 4):
            raise CalibrationError(f"calib Tr must be 4 x 4, got {np.asarray(self.T_cam_lidar).shape}")

    @property
    def P0(self) -> NDArray[np.float64]:
        """Projection of camera 0 (3, 4)."""
        return self.projections["P0"]

    @classmethod
    def from_camera(
        cls,
        P0: NDArray[np.floating],
        T_cam_lidar: NDArray[np.floating],
        P1: NDArray[np.floating] | None = None,
    ) -> KittiCalib:
        """Calib for one camera (P0 = P2) or a stereo pair (P1 = P3 given), KITTI style."""
        p0 = np.asarray(P0, dtype=np.float64)
        p1 = p0 if P1 is None else np.asarray(P1, dtype=np.float64)
        projections = {"P0": p0, "P1": p1, "P2": p0.copy(), "P3": p1.copy()}
        return cls(projections=projections, T_cam_lidar=np.asarray(T_cam_lidar, dtype=np.float64))


def _homogeneous(matrix_3x4: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.eye(4)
    out[:3, :4] = matrix_3x4
    return out


def parse_calib_text(text: str, source: str = "calib.txt") -> KittiCalib:
    """Parse the text of a KITTI odometry calib file (``Tr`` required, ``Tr_velo_to_cam`` accepted)."""
    values: dict[str, NDArray[np.float64]] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise FormatError(f"{source}:{number}: expected 'KEY: numbers'")
        try:
            values[key.strip()] = np.asarray([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError as err:
            raise FormatError(f"{source}:{number}: values of {key.strip()} are not numbers") from err
    tr_key = "Tr" if "Tr" in values else "Tr_velo_to_cam" if "Tr_velo_to_cam" in values else None
    if tr_key is None:
        raise CalibrationError(f"{source}: no 'Tr' line (3 x 4 LiDAR -> camera 0 transform)")
    projections = {}
    for key in [*PROJECTION_KEYS, tr_key]:
        if key in values and values[key].size != 12:
            raise FormatError(f"{source}: {key} has {values[key].size} values, expected 12 (3 x 4)")
    for key in PROJECTION_KEYS:
        if key in values:
            projections[key] = values.pop(key).reshape(3, 4)
    T_cam_lidar = _homogeneous(values.pop(tr_key).reshape(3, 4))
    if not all(np.all(np.isfinite(m)) for m in [*projections.values(), T_cam_lidar]):
        raise CalibrationError(f"{source}: calibration contains NaN or inf")
    return KittiCalib(projections=projections, T_cam_lidar=T_cam_lidar, extra=values)


def read_calib(path: Path) -> KittiCalib:
    """Read a KITTI odometry ``calib.txt``."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError as err:
        raise InputError(f"{path}: file not found") from err
    return parse_calib_text(text, str(path))


def format_calib(calib: KittiCalib) -> str:
    """KITTI calib text: P0..P3 present, then Tr, then extra keys; no blank lines."""

    def line(key: str, values: NDArray[np.float64]) -> str:
        return f"{key}: " + " ".join(f"{v:.12e}" for v in np.asarray(values).reshape(-1)) + "\n"

    text = "".join(line(k, calib.projections[k]) for k in PROJECTION_KEYS if k in calib.projections)
    text += line("Tr", calib.T_cam_lidar[:3, :4])
    text += "".join(line(k, v) for k, v in calib.extra.items())
    return text


def write_calib(path: Path, calib: KittiCalib) -> None:
    """Write a KITTI odometry ``calib.txt`` atomically."""
    atomic.write_text(Path(path), format_calib(calib))
