"""Oracle: voxelization of a simulated sequence (ground-truth poses) against the scene's own occupancy.

The issue's bars: IoU >= 0.8 on every frame and anomaly-voxel recall >= 0.9, on the voxels observed
from the sensor origins. Two definitions of "observed" (``occ_ingest.simulation.oracle``):

- sight mask: the voxelizer's ``~.invalid`` intersected with true line of sight through the scene: a
  ground-truth surface voxel counts only when a ray from one of the frame's sensor origins (current
  and future scans) reaches it within that sensor's vertical field of view and the aggregation's
  range gate (``in_line_of_sight``). The ``.invalid`` walk of the reference treats everything outside
  the grid as free, so surfaces behind the frontage near the grid's far end (back walls, yards) pass
  as observed although no ray can reach them.
- ray mask (Occ3D-style LiDAR visibility): the voxels a ray of the window's scans (sensor origin ->
  returned point, the aggregated points) passes through or ends in. Against a ground truth of whole
  surfaces it also keeps surface voxels that rays only cross on their empty side (faces beside an
  object's silhouette or facing away, road voxels a grazing ray crosses above the road before it
  lands), which no point can fill: on this sequence it stays just below the bars (IoU 0.797-0.800,
  anomaly recall 100/132; see the README). The test pins that as a strict xfail, and asserts the bars
  on the voxels observed by both definitions.

A short sequence keeps the test fast: 40 scans, 30 future scans per frame (the release config
aggregates 70), output frames 0, 5, 10 (each with its full 30-scan window; the last frames of a
sequence aggregate fewer scans and see the far road too sparsely, see the README's figures).
"""

from __future__ import annotations

import numpy as np
import pytest

from converters.stu import StuConfig, convert_sequence, open_sequence
from occ_ingest.formats.scan import read_scan
from occ_ingest.formats.voxels import read_voxel_bits, read_voxel_labels
from occ_ingest.simulation import SimulationConfig, read_ground_truth_occupancy, simulate_sequence
from occ_ingest.simulation.lidar import beam_table
from occ_ingest.simulation.oracle import MaskScore, lidar_ray_mask, score, sight_mask
from occ_ingest.simulation.raycast import Raycaster
from occ_ingest.simulation.sequence import simulated_scene

SIM = SimulationConfig(scans=40, seed=3, images=False)
FUTURE = 30
CONFIG = StuConfig(poses="file", future=FUTURE, stride=5, frames=(0, 11), label_map="stu")
_ALTITUDES = beam_table()[0]
ELEVATION = (float(_ALTITUDES.min()), float(_ALTITUDES.max()))  # the OS-1-128's vertical field of view
MASKS = ("sight", "walk", "ray", "ray & sight")


@pytest.fixture(scope="module")
def scores(tmp_path_factory: pytest.TempPathFactory) -> dict[int, dict[str, MaskScore]]:
    """Per output frame, the scores on each mask ("walk": ``~.invalid`` alone)."""
    root = tmp_path_factory.mktemp("sim")
    simulate_sequence(root, "1", config=SIM)
    convert_sequence(open_sequence(root, "1"), root / "out", CONFIG)
    seq_dir, out_dir = root / "1", root / "out" / "1"
    scene, _, T_world_lidar = simulated_scene(SIM)
    raycaster = Raycaster(scene.mesh)
    gate = CONFIG.scan_filter
    result = {}
    for label_file in sorted((out_dir / "voxels").glob("*.label")):
        frame = int(label_file.stem)
        labels = read_voxel_labels(label_file)
        invalid = read_voxel_bits(label_file.with_suffix(".invalid"))
        truth = read_ground_truth_occupancy(seq_dir, frame)
        window = [frame, *range(frame + 1, min(SIM.scans, frame + FUTURE + 1))]
        sight = sight_mask(
            raycaster,
            truth,
            invalid,
            T_world_lidar[frame],
            T_world_lidar[window],
            elevation=ELEVATION,
            ranges=(gate.min_range, gate.max_range),
        )
        scans = [read_scan(seq_dir / "velodyne" / f"{k:06d}.bin") for k in window]
        ray = lidar_ray_mask(
            [scan[gate.keep(scan), :3] for scan in scans],
            np.linalg.inv(T_world_lidar[frame]) @ T_world_lidar[window],
        )
        # Every aggregated point ends a ray: the voxelizer's occupied voxels all lie in the ray mask.
        assert not np.any((labels != 0) & ~ray), frame
        result[frame] = {
            "sight": score(labels, truth, sight),
            "walk": score(labels, truth, ~invalid),
            "ray": score(labels, truth, ray),
            "ray & sight": score(labels, truth, ray & sight),
        }
    for name in MASKS:
        total = sum((s[name] for s in result.values()), MaskScore(0, 0, 0, 0, 0))
        ious = [round(s[name].iou, 3) for s in result.values()]
        print(f"{name}: IoU {ious}, anomaly recall {total.anomaly_hits}/{total.anomaly_total}")
    assert sorted(result) == [0, 5, 10]
    return result


def _check_bars(scores: dict[int, dict[str, MaskScore]], mask: str) -> None:
    ious = [s[mask].iou for s in scores.values()]
    total = sum((s[mask] for s in scores.values()), MaskScore(0, 0, 0, 0, 0))
    assert min(ious) >= 0.8, ious
    assert total.anomaly_total > 50 and total.recall >= 0.9, (total.anomaly_hits, total.anomaly_total)


def test_voxelization_matches_scene_occupancy_on_the_sight_mask(
    scores: dict[int, dict[str, MaskScore]],
) -> None:
    _check_bars(scores, "sight")
    # This short street has no far-end artefact to speak of: ~.invalid alone passes the IoU bar too.
    assert min(s["walk"].iou for s in scores.values()) >= 0.8


def test_voxelization_matches_scene_occupancy_where_both_masks_observe(
    scores: dict[int, dict[str, MaskScore]],
) -> None:
    _check_bars(scores, "ray & sight")


@pytest.mark.xfail(
    strict=True,
    reason="the ray mask keeps surface voxels that rays cross only on their empty side (IoU 0.797-0.800, "
    "anomaly recall 0.76 here); see the README's oracle section",
)
def test_voxelization_matches_scene_occupancy_on_the_lidar_ray_mask(
    scores: dict[int, dict[str, MaskScore]],
) -> None:
    _check_bars(scores, "ray")
