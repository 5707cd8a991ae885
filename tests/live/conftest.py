"""Fixtures of the live-camera tests: the real EuRoC stereo pairs and bags made from them."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import fixture_path
from tests.live.bagfixtures import EUROC_MAV0, EurocCam, load_euroc


@pytest.fixture(scope="session")
def euroc() -> tuple[EurocCam, EurocCam]:
    """(cam0, cam1) of EuRoC V1_01_easy: 5 raw 752x480 mono8 pairs with their Kalibr calibration."""
    return load_euroc(fixture_path(EUROC_MAV0))


def row_alignment(left: np.ndarray, right: np.ndarray) -> tuple[int, float]:
    """(matches, median |dy| px) of cross-checked ORB matches between a stereo pair."""
    orb = cv2.ORB.create(2000)
    kl, dl = orb.detectAndCompute(left, None)
    kr, dr = orb.detectAndCompute(right, None)
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(dl, dr)
    pl = np.array([kl[m.queryIdx].pt for m in matches])
    pr = np.array([kr[m.trainIdx].pt for m in matches])
    d = pl - pr
    good = (np.abs(d[:, 1]) < 30) & (d[:, 0] > -2)  # drop gross outliers, keep rows as they are
    return int(good.sum()), float(np.median(np.abs(d[good, 1])))


def read_gray(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    assert image is not None, path
    return image
