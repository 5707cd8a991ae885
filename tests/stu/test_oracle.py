"""Oracle: voxelization of a simulated sequence (ground-truth poses) against the scene's own occupancy.

The issue's bars: IoU >= 0.8 on every frame and anomaly-voxel recall >= 0.9, on the voxels observed
from the sensor origins. "Observed" is the voxelizer's ``~.invalid`` intersected with true line of
sight through the scene: a ground-truth surface voxel counts only when a ray from one of the frame's
sensor origins (current and future scans) reaches it within that sensor's vertical field of view and
the aggregation's range gate (``in_line_of_sight``). The ``.invalid`` walk of
the reference treats everything outside the grid as free, so surfaces behind the frontage near the
grid's far end (back walls, yards) pass as observed although no ray can reach them.

A short sequence keeps the test fast: 40 scans, 30 future scans per frame (the release config
aggregates 70), output frames 0, 5, 10 (each with its full 30-scan window; the last frames of a
sequence aggregate fewer scans and see the far road too sparsely, see the README's figures).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from converters.stu import StuConfig, convert_sequence, open_sequence
from occ_ingest.formats.voxels import read_voxel_bits, read_voxel_labels
from occ_ingest.simulation import SimulationConfig, read_ground_truth_occupancy, simulate_sequence
from occ_ingest.simulation.groundtruth import in_line_of_sight
from occ_ingest.simulation.lidar import beam_table
from occ_ingest.simulation.raycast import Raycaster
from occ_ingest.simulation.sequence import simulated_scene

SIM = SimulationConfig(scans=40, seed=3, images=False)
FUTURE = 30
CONFIG = StuConfig(poses="file", future=FUTURE, stride=5, frames=(0, 11), label_map="stu")
_ALTITUDES = beam_table()[0]
ELEVATION = (float(_ALTITUDES.min()), float(_ALTITUDES.max()))  # the OS-1-128's vertical field of view


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("sim")
    simulate_sequence(root, "1", config=SIM)
    out = root / "out"
    convert_sequence(open_sequence(root, "1"), out, CONFIG)
    return root / "1", out / "1"


def test_voxelization_matches_scene_occupancy(simulated: tuple[Path, Path]) -> None:
    seq_dir, out_dir = simulated
    scene, _, T_world_lidar = simulated_scene(SIM)
    raycaster = Raycaster(scene.mesh)
    ious, ious_walk, anomaly_hits, anomaly_total = [], [], 0, 0
    for label_file in sorted((out_dir / "voxels").glob("*.label")):
        frame = int(label_file.stem)
        labels = read_voxel_labels(label_file)
        walk = ~read_voxel_bits(label_file.with_suffix(".invalid"))
        truth = read_ground_truth_occupancy(seq_dir, frame)
        window = [frame, *range(frame + 1, min(SIM.scans, frame + FUTURE + 1))]
        seen = in_line_of_sight(
            raycaster,
            (truth != 0) & walk,
            T_world_lidar[frame],
            T_world_lidar[window],
            elevation=ELEVATION,
            ranges=(CONFIG.scan_filter.min_range, CONFIG.scan_filter.max_range),
        )
        observed = walk & ~((truth != 0) & ~seen)
        predicted, expected = (labels != 0) & observed, (truth != 0) & observed
        ious.append((predicted & expected).sum() / (predicted | expected).sum())
        predicted, expected = (labels != 0) & walk, (truth != 0) & walk
        ious_walk.append((predicted & expected).sum() / (predicted | expected).sum())
        anomalies = (truth == 2) & observed
        anomaly_hits += int(((labels == 2) & anomalies).sum())
        anomaly_total += int(anomalies.sum())
    print(
        f"IoU {np.round(ious, 3)}, on ~.invalid alone {np.round(ious_walk, 3)}, anomaly recall "
        f"{anomaly_hits}/{anomaly_total}"
    )
    assert len(ious) == 3  # frames 0, 5, 10
    assert min(ious) >= 0.8, ious
    assert min(ious_walk) >= 0.8, ious_walk  # this short street has no far-end artefact to speak of
    assert anomaly_total > 50 and anomaly_hits / anomaly_total >= 0.9, (anomaly_hits, anomaly_total)
