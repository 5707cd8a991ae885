"""Issue 22's proof on the simulator's bag: ``simulate --bag`` -> ``voxelize BAG`` (camera, TF, time
sync) against the ground truth at the camera instants.

The reference of a frame is what a perfect pipeline makes of the same sweep: every point moved with
the simulator's true pose at its own firing time into the grid frame at the paired camera's stamp
(noise-free LiDAR, voxelize's default gates). The pipeline's poses come from the bag's /tf odometry
(voxelize's default for a bag with a /tf trajectory of the LiDAR), each sweep deskewed along it.
Only the last ten sweeps are voxelized (test time).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from occ_ingest.calib.kitti import read_calib
from occ_ingest.converters.lidar.registry import open_source
from occ_ingest.formats.voxels import read_voxel_bits
from occ_ingest.grid import SEMANTIC_KITTI_GRID as GRID
from occ_ingest.kernel.aggregation import ScanFilter
from occ_ingest.simulation.bag import (
    BagSimulationConfig,
    default_camera,
    ground_truth_dir,
    odometry_sampler,
    rig,
    simulate_bag,
)
from occ_ingest.simulation.groundtruth import read_occupancy
from occ_ingest.simulation.lidar import LidarConfig

RunCli = Callable[..., tuple[int, str, str]]
SCANS = 20
WARM_UP = 10  # the sweeps before are not voxelized (test time)
DROPPED = 13
EXACT = LidarConfig(range_noise=(0.0, 0.0))
FAST = ("--future", "0", "--stride", "1", "--frames", f"{WARM_UP}:")
CONFIGS = {
    "offset0": BagSimulationConfig(scans=SCANS, speed=(10.0, 10.0), lidar=EXACT, image_scale=0.25),
    "offset50": BagSimulationConfig(
        scans=SCANS,
        speed=(10.0, 10.0),
        lidar=EXACT,
        image_scale=0.25,
        camera_offset_s=0.05,
        dropped_frames=(DROPPED,),
    ),
    "turned": BagSimulationConfig(
        scans=SCANS,
        speed=(10.0, 10.0),
        lidar=EXACT,
        image_scale=0.25,
        camera_offset_s=0.05,
        lidar_yaw_deg=180.0,
    ),
}
RUNS = {  # run name: (bag, extra voxelize options)
    "offset0": ("offset0", ()),
    "offset50": ("offset50", ()),
    "scan-time": ("offset50", ("--camera", "none")),
    "turned": ("turned", ("--grid-frame", "camera")),
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Sequence folder of each run (bags simulated and voxelized once for the module)."""
    from occ_ingest.cli import main

    root = tmp_path_factory.mktemp("simbag")
    bags = {name: simulate_bag(root / name / "drive.mcap", config) for name, config in CONFIGS.items()}
    out = {}
    for run, (bag, extra) in RUNS.items():
        assert main(["voxelize", str(bags[bag]), "--out", str(root / "out" / run), *FAST, *extra]) == 0
        out[run] = root / "out" / run / "drive"
    return out


def _manifest(seq: Path) -> dict:  # type: ignore[type-arg]
    return json.loads((seq / "manifest.json").read_text())


def _reference(bag: Path, config: BagSimulationConfig, frame: int, stamp_ns: int) -> np.ndarray:
    """(X, Y, Z) bool: sweep ``frame`` of ``bag`` moved with the true motion to ``stamp_ns``'s grid frame."""
    scan = open_source(bag).scan(frame)
    assert scan.point_times is not None
    keep = ScanFilter().keep(scan.points)
    mounts = rig(config)
    _, base_poses = odometry_sampler(config)
    stamps = np.round((scan.time_s + scan.point_times[keep]) * 1e9).astype(np.int64)
    T = base_poses(stamps) @ mounts["lidar"]
    world = np.einsum("nij,nj->ni", T[:, :3, :3], scan.points[keep].astype(np.float64)) + T[:, :3, 3]
    T_grid = base_poses(np.array([stamp_ns]))[0] @ mounts["grid"]
    index, inside = GRID.point_to_index((world - T_grid[:3, 3]) @ T_grid[:3, :3])
    grid = np.zeros(GRID.dims, dtype=bool)
    grid[tuple(index[inside].T)] = True
    return grid


def _mean_iou(seq: Path, bag_name: str, pairing: Path) -> float:
    """Mean IoU of the run's ``.bin`` against the reference at the camera stamps ``pairing`` chose."""
    bag = seq.parents[2] / bag_name / "drive.mcap"
    ious = []
    for frame in _manifest(pairing)["frames"]:
        if frame["frame"] < WARM_UP:
            continue
        ref = _reference(bag, CONFIGS[bag_name], frame["frame"], frame["camera_stamp_ns"])
        bins = read_voxel_bits(seq / "voxels" / f"{frame['frame']:06d}.bin")
        ious.append(np.count_nonzero(bins & ref) / np.count_nonzero(bins | ref))
    assert len(ious) >= 8
    return float(np.mean(ious))


def test_voxels_at_the_camera_instant(runs: dict[str, Path]) -> None:
    """A 50 ms camera offset at 10 m/s gives voxels that match the scene at the camera instant about as
    well as a zero offset does; pairing at the scan time (LiDAR-only voxels) is clearly worse."""
    zero = _mean_iou(runs["offset0"], "offset0", runs["offset0"])
    offset = _mean_iou(runs["offset50"], "offset50", runs["offset50"])
    scan_time = _mean_iou(runs["scan-time"], "offset50", runs["offset50"])
    print(f"IoU at the camera instant: offset 0 {zero:.4f}, 50 ms {offset:.4f}, scan time {scan_time:.4f}")
    assert zero > 0.99 and offset > 0.99  # measured 1.000 and 1.000 (kiss-icp's poses: 0.964 and 0.952)
    assert abs(offset - zero) <= 0.01  # issue 22: within 0.01 (measured < 0.0005)
    assert scan_time < zero - 0.3  # measured 0.38: 0.5 m of motion
    assert {_manifest(runs[run])["pose_source"] for run in ("offset0", "offset50")} == {"tf"}


def test_dropped_camera_frame_is_skipped_and_reported(runs: dict[str, Path]) -> None:
    seq = runs["offset50"]
    skipped = _manifest(seq)["cameras"]["frames_skipped_no_camera"]
    assert [s["frame"] for s in skipped] == [DROPPED]
    assert not (seq / "voxels" / f"{DROPPED:06d}.bin").exists()
    assert not (seq / "image_2" / f"{DROPPED:06d}.png").exists()
    assert len(list((seq / "image_2").glob("*.png"))) == SCANS - WARM_UP - 1
    from occ_ingest.dataset.check import check_path

    report = check_path(seq.parent)
    assert report.problems == []
    assert report.sequences[0].counts["frames without camera (skipped)"] == 1


def test_anomaly_voxels_project_onto_the_rendered_anomaly(runs: dict[str, Path]) -> None:
    """Ground-truth anomaly voxels at the camera instant, projected with the written calib.txt as the
    networks project (Tr, then P2[:3, :3]), land on the anomaly pixels of the image written as image_2
    (the rendered mask undistorted the same way): median distance <= 1 px."""
    import cv2
    from scipy.ndimage import distance_transform_edt

    seq = runs["offset50"]
    gt = ground_truth_dir(seq.parents[2] / "offset50" / "drive.mcap")
    by_stamp = {
        v: int(k) for k, v in json.loads((gt / "manifest.json").read_text())["camera_stamps_ns"].items()
    }
    calib = read_calib(seq / "calib.txt")
    K, Tr = calib.projections["P2"][:, :3], calib.T_cam_lidar
    raw = default_camera()
    size = (raw.width, raw.height)
    maps = cv2.initUndistortRectifyMap(raw.K, raw.D, np.eye(3), K, size, cv2.CV_32FC1)
    errors = []
    for frame in _manifest(seq)["frames"]:
        camera_frame = by_stamp[frame["camera_stamp_ns"]]
        anomaly = np.argwhere(read_occupancy(gt / "occupancy" / f"{camera_frame:06d}.npz") == 2)
        mask = cv2.imread(str(gt / "anomaly_mask" / f"{camera_frame:06d}.png"), cv2.IMREAD_GRAYSCALE)
        mask = cv2.remap(mask, *maps, cv2.INTER_NEAREST)
        if not len(anomaly) or not mask.any():
            continue
        cam = GRID.voxel_centers(anomaly) @ Tr[:3, :3].T + Tr[:3, 3]
        uvw = cam[cam[:, 2] > 1.0] @ K.T
        uv = np.round(uvw[:, :2] / uvw[:, 2:]).astype(int)
        uv = uv[(uv[:, 0] >= 0) & (uv[:, 0] < size[0]) & (uv[:, 1] >= 0) & (uv[:, 1] < size[1])]
        errors.extend(distance_transform_edt(mask == 0)[uv[:, 1], uv[:, 0]])
    assert len(errors) > 20
    assert np.median(errors) <= 1.0


def test_turned_lidar_with_grid_frame_camera_gives_the_forward_grid(runs: dict[str, Path]) -> None:
    """A LiDAR mounted turned by 180 degrees, voxelized with --grid-frame camera, gives the grid in
    the forward frame: it matches the forward reference as well as the forward-mounted run does."""
    turned = _mean_iou(runs["turned"], "turned", runs["turned"])
    forward = _mean_iou(runs["offset50"], "offset50", runs["offset50"])
    print(f"IoU: turned LiDAR with --grid-frame camera {turned:.4f}, forward LiDAR {forward:.4f}")
    assert turned > 0.99 and abs(turned - forward) <= 0.01  # measured 1.000 and 1.000
    assert _manifest(runs["turned"])["cameras"]["grid_frame"] == "camera"
