"""The one adapter between ``calib`` and OpenCV (``cv2``): thin, typed wrappers that fix shapes and dtypes.

OpenCV 5 wants translation vectors as 3 x 1 columns and distortion as float64 columns; every call
here converts its inputs so callers can pass plain numpy arrays.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from occ_ingest.errors import CalibrationError

F64 = NDArray[np.float64]
Maps = tuple[NDArray[Any], NDArray[Any]]

INTER_LINEAR = cv2.INTER_LINEAR


def _col(values: NDArray[np.floating] | None, length: int | None = None) -> F64:
    arr = np.zeros(0 if length is None else length) if values is None else np.asarray(values, np.float64)
    return arr.reshape(-1, 1).astype(np.float64)


def _k(K: NDArray[np.floating]) -> F64:
    return np.ascontiguousarray(np.asarray(K, np.float64).reshape(3, 3))


def _err(what: str, err: cv2.error) -> CalibrationError:
    first = str(err).strip().splitlines()[-1] if str(err).strip() else "OpenCV error"
    return CalibrationError(f"{what} failed in OpenCV: {first}")


def optimal_new_K(
    K: F64, D: F64, size: tuple[int, int], *, alpha: float, new_size: tuple[int, int] | None, fisheye: bool
) -> F64:
    """New camera matrix after undistortion: alpha 0 keeps only valid pixels, 1 keeps all source pixels."""
    out_size = size if new_size is None else new_size
    try:
        if fisheye:
            return np.asarray(
                cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(
                    _k(K), _col(D, 4), size, np.eye(3), balance=float(alpha), new_size=out_size
                ),
                np.float64,
            )
        new_K, _roi = cv2.getOptimalNewCameraMatrix(_k(K), _col(D), size, float(alpha), out_size)
        return np.asarray(new_K, np.float64)
    except cv2.error as err:
        raise _err("new camera matrix", err) from err


def undistort_rectify_maps(
    K: F64, D: F64, *, R: F64, new_P: F64, size: tuple[int, int], fisheye: bool, fixed_point: bool = True
) -> Maps:
    """Maps for :func:`remap` from output pixels (``size`` = (w, h)) to source pixels."""
    m1type = cv2.CV_16SC2 if fixed_point else cv2.CV_32FC1
    try:
        if fisheye:
            return cv2.fisheye.initUndistortRectifyMap(
                _k(K), _col(D, 4), np.asarray(R, np.float64), np.asarray(new_P, np.float64), size, m1type
            )
        return cv2.initUndistortRectifyMap(
            _k(K), _col(D), np.asarray(R, np.float64), np.asarray(new_P, np.float64), size, m1type
        )
    except cv2.error as err:
        raise _err("undistortion maps", err) from err


def remap(image: NDArray[Any], maps: Maps, interpolation: int = INTER_LINEAR) -> NDArray[Any]:
    """``cv2.remap`` with constant black border."""
    return cv2.remap(image, maps[0], maps[1], interpolation, borderMode=cv2.BORDER_CONSTANT)


def project_points(points_cam: F64, K: F64, D: F64, fisheye: bool) -> F64:
    """Pixels (N, 2) of camera-frame points (N, 3) with distortion (no validity masking)."""
    pts = np.ascontiguousarray(np.asarray(points_cam, np.float64).reshape(-1, 1, 3))
    if pts.shape[0] == 0:
        return np.zeros((0, 2))
    zero = np.zeros((3, 1))
    if fisheye:
        out, _ = cv2.fisheye.projectPoints(pts, zero, zero, _k(K), _col(D, 4))
    else:
        out, _ = cv2.projectPoints(pts, zero, zero, _k(K), _col(D))
    return np.asarray(out, np.float64).reshape(-1, 2)


def stereo_rectify(
    *,
    K1: F64,
    D1: F64,
    K2: F64,
    D2: F64,
    size: tuple[int, int],
    R: F64,
    T: F64,
    new_size: tuple[int, int],
    alpha: float,
    fisheye: bool,
) -> tuple[F64, F64, F64, F64, F64]:
    """R1, R2, P1, P2, Q of a stereo pair with zero disparity at infinity (R, T: right from left)."""
    R = np.asarray(R, np.float64).reshape(3, 3)
    T = _col(T)
    try:
        if fisheye:
            R1, R2, P1, P2, Q = cv2.fisheye.stereoRectify(
                _k(K1),
                _col(D1, 4),
                _k(K2),
                _col(D2, 4),
                size,
                R,
                T,
                flags=cv2.fisheye.CALIB_ZERO_DISPARITY,
                newImageSize=new_size,
                balance=float(alpha),
                fov_scale=1.0,
            )
        else:
            R1, R2, P1, P2, Q, _r1, _r2 = cv2.stereoRectify(
                _k(K1),
                _col(D1),
                _k(K2),
                _col(D2),
                size,
                R,
                T,
                flags=cv2.CALIB_ZERO_DISPARITY,
                alpha=float(alpha),
                newImageSize=new_size,
            )
    except cv2.error as err:
        raise _err("stereo rectification", err) from err
    return tuple(np.asarray(m, np.float64) for m in (R1, R2, P1, P2, Q))  # type: ignore[return-value]


def rodrigues_to_matrix(rvec: NDArray[np.floating]) -> F64:
    """Rotation matrix (3, 3) of a Rodrigues vector (3,) in radians."""
    return np.asarray(cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))[0], np.float64)


def matrix_to_rodrigues(R: NDArray[np.floating]) -> F64:
    """Rodrigues vector (3,) in radians of a rotation matrix (3, 3)."""
    return np.asarray(cv2.Rodrigues(np.asarray(R, np.float64).reshape(3, 3))[0], np.float64).reshape(3)


def imread_gray(path: str) -> NDArray[np.uint8] | None:
    """A grey 8-bit image, or None when OpenCV cannot read the file."""
    return cv2.imread(path, cv2.IMREAD_GRAYSCALE)  # type: ignore[return-value]
