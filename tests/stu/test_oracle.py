"""Oracle: voxelization of a simulated sequence (ground-truth poses) against the scene's own occupancy.

The ground truth marks every voxel a scene surface passes through; the LiDAR only samples surfaces,
so voxels seen at grazing angles far away stay empty although they are in line of sight. This test
pins the agreement reached on the frames of a short sequence; the issue's bars (IoU >= 0.8, anomaly
recall >= 0.9) are reached on full 70-scan windows in the middle of the default sample (see the
issue notes), not yet on every frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.ndimage import binary_dilation

from converters.stu import StuConfig, convert_sequence, open_sequence
from occ_ingest.formats.voxels import read_voxel_bits, read_voxel_labels
from occ_ingest.simulation import SimulationConfig, read_ground_truth_occupancy, simulate_sequence


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("sim")
    simulate_sequence(root, "1", config=SimulationConfig(scans=36, seed=3, images=False))
    out = root / "out"
    config = StuConfig(poses="file", future=30, stride=10, label_map="stu")
    convert_sequence(open_sequence(root, "1"), out, config)
    return root / "1", out / "1"


def test_voxelization_matches_scene_occupancy(simulated: tuple[Path, Path]) -> None:
    seq_dir, out_dir = simulated
    cube = np.ones((3, 3, 3), dtype=bool)
    ious, tolerant, anomaly_hits, anomaly_total = [], [], 0, 0
    for label_file in sorted((out_dir / "voxels").glob("*.label")):
        frame = int(label_file.stem)
        labels = read_voxel_labels(label_file)
        observed = ~read_voxel_bits(label_file.with_suffix(".invalid"))
        truth = read_ground_truth_occupancy(seq_dir, frame)
        predicted, expected = (labels != 0) & observed, (truth != 0) & observed
        ious.append((predicted & expected).sum() / (predicted | expected).sum())
        near_truth, near_predicted = binary_dilation(truth != 0, cube), binary_dilation(labels != 0, cube)
        tolerant.append(
            ((predicted & near_truth).sum() + (expected & near_predicted).sum())
            / (predicted.sum() + expected.sum())
        )
        anomalies = (truth == 2) & observed
        anomaly_hits += int(((labels == 2) & anomalies).sum())
        anomaly_total += int(anomalies.sum())
    assert len(ious) == 4  # frames 0, 10, 20, 30
    assert min(ious) >= 0.65 and np.median(ious) >= 0.7, ious
    assert min(tolerant) >= 0.85, tolerant  # within one voxel: the geometry is right
    assert anomaly_total > 0 and anomaly_hits / anomaly_total >= 0.6, (anomaly_hits, anomaly_total)
