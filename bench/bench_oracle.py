"""Voxelization oracle on the full default sample: per-frame IoU and anomaly recall under both masks.

Simulates the built-in sample (sequence 1: 100 scans, seed 0; reused from the sample cache when
there, see ``ensure_sample``), converts it with the release config and the ground-truth poses
(``occ-ingest stu --poses file --label-map stu``; resumed when ``--out`` already holds it) and
scores every output frame against ``ground_truth/occupancy`` on the observed voxels of

- the sight mask (``~.invalid`` minus surfaces no sensor pose of the window can see), and
- the ray mask (Occ3D-style: voxels a LiDAR ray of the window passes through or ends in).

Then, per anomaly object and frame, what each mask misses: the object's distance, its
ground-truth voxels, how many of the window's points hit it. Timing: the ray mask per frame
against a naive baseline measured in the same run (numpy sampling of the rays every quarter voxel).

    PYTHONPATH=$PWD python bench/bench_oracle.py [--root ROOT] [--out DIR] [--kiss]

``--root`` is an STU root holding ``1/`` simulated with ``--scans``/``--seed`` (default: the sample
cache). ``--kiss`` also runs kiss-icp on the sequence and prints its drift.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray


def _load() -> str:
    return "load average " + ", ".join(f"{v:.2f}" for v in os.getloadavg())


def _naive_ray_mask(points: NDArray[np.float64], origin: NDArray[np.float64], grid: object) -> NDArray[np.bool_]:
    """Baseline: sample every ray origin -> point every quarter voxel with numpy (an approximation)."""
    from occ_ingest.grid import VoxelGridSpec

    assert isinstance(grid, VoxelGridSpec)
    mask = np.zeros(grid.dims, dtype=bool)
    step = grid.voxel_size / 4
    for chunk in np.array_split(points, max(1, len(points) // 2000)):
        ray = chunk - origin
        length = np.linalg.norm(ray, axis=1)
        n = int(np.ceil(length.max() / step)) + 1
        t = np.linspace(0.0, 1.0, n)
        samples = origin + t[None, :, None] * ray[:, None, :]
        index, inside = grid.point_to_index(samples.reshape(-1, 3))
        mask[tuple(index[inside].T)] = True
    return mask


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--root", type=Path, default=None, help="STU root with 1/ (default: sample cache)")
    parser.add_argument("--out", type=Path, default=None, help="conversion folder (default: temporary)")
    parser.add_argument("--scans", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--kiss", action="store_true", help="also run kiss-icp and print its drift")
    args = parser.parse_args()

    from converters.stu import StuConfig, convert_sequence, open_sequence
    from occ_ingest.aggregation import ScanFilter
    from occ_ingest.errors import InputError
    from occ_ingest.formats.poses import read_poses
    from occ_ingest.formats.scan import read_labels, read_scan
    from occ_ingest.formats.voxels import read_voxel_bits, read_voxel_labels
    from occ_ingest.grid import SEMANTIC_KITTI_GRID as GRID
    from occ_ingest.simulation import SimulationConfig, ensure_sample, read_ground_truth_occupancy
    from occ_ingest.simulation.lidar import beam_table
    from occ_ingest.simulation.oracle import MaskScore, lidar_ray_mask, score, sight_mask
    from occ_ingest.simulation.raycast import Raycaster
    from occ_ingest.simulation.sequence import simulated_scene

    print(_load())
    sim = SimulationConfig(scans=args.scans, seed=args.seed)
    t0 = time.perf_counter()
    root = args.root if args.root is not None else ensure_sample("1")
    seq_dir = root / "1"
    print(f"sample {seq_dir} ({time.perf_counter() - t0:.1f} s)")
    config = StuConfig(poses="file", label_map="stu")  # release config: 70 future scans, stride 5
    scene, _, T_world_lidar = simulated_scene(sim)
    written = read_poses(seq_dir / "ground_truth" / "poses_lidar.txt")
    if len(written) != len(T_world_lidar) or not np.allclose(
        written, np.linalg.inv(T_world_lidar[0]) @ T_world_lidar, atol=1e-4
    ):
        raise InputError(f"{seq_dir}: not simulated with --scans {args.scans} --seed {args.seed}")

    with tempfile.TemporaryDirectory() as tmp:
        out = args.out if args.out is not None else Path(tmp)
        t0 = time.perf_counter()
        convert_sequence(open_sequence(root, "1"), out, config)
        print(f"stu (ground-truth poses, release config): {time.perf_counter() - t0:.1f} s -> {out / '1'}")
        out_seq = out / "1"
        frames = sorted(int(p.stem) for p in (out_seq / "voxels").glob("*.label"))
        altitudes = beam_table()[0]
        elevation = (float(altitudes.min()), float(altitudes.max()))
        gate = config.scan_filter
        ranges = (gate.min_range, gate.max_range)
        raycaster = Raycaster(scene.mesh)
        n = len(T_world_lidar)
        cache: dict[int, tuple[NDArray[np.float32], NDArray[np.uint32]]] = {}

        def gated(k: int) -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
            """Scan k's points (M, 3) and labels (M,) as the aggregation gates them."""
            if k not in cache:
                raw = read_scan(seq_dir / "velodyne" / f"{k:06d}.bin")
                labels = read_labels(seq_dir / "labels" / f"{k:06d}.label", expected_count=len(raw))
                keep = ScanFilter(min_range=gate.min_range, max_range=gate.max_range, ego_box=gate.ego_box).keep(
                    raw
                )
                cache[k] = (np.ascontiguousarray(raw[keep, :3]), labels[keep] & 0xFFFF)
            return cache[k]

        totals = {"sight": MaskScore(0, 0, 0, 0, 0), "ray": MaskScore(0, 0, 0, 0, 0)}
        ray_times, sight_times, misses = [], [], []
        print(
            "frame window | sight mask: IoU  anomaly | ray mask: IoU  anomaly | observed voxels "
            "sight / ray / both"
        )
        for frame in frames:
            for k in [k for k in cache if k < frame]:
                del cache[k]
            window = [frame, *range(frame + 1, min(n, frame + config.future + 1))]
            labels = read_voxel_labels(out_seq / "voxels" / f"{frame:06d}.label")
            invalid = read_voxel_bits(out_seq / "voxels" / f"{frame:06d}.invalid")
            truth = read_ground_truth_occupancy(seq_dir, frame)
            t0 = time.perf_counter()
            sight = sight_mask(
                raycaster,
                truth,
                invalid,
                T_world_lidar[frame],
                T_world_lidar[window],
                elevation=elevation,
                ranges=ranges,
            )
            sight_times.append(time.perf_counter() - t0)
            T_grid = np.linalg.inv(T_world_lidar[frame]) @ T_world_lidar[window]
            scans = [gated(k)[0] for k in window]
            t0 = time.perf_counter()
            ray = lidar_ray_mask(scans, T_grid, GRID)
            ray_times.append(time.perf_counter() - t0)
            scores = {"sight": score(labels, truth, sight), "ray": score(labels, truth, ray)}
            for name in totals:
                totals[name] = totals[name] + scores[name]
            s, r = scores["sight"], scores["ray"]
            print(
                f"{frame:5d} {len(window):6d} | {s.iou:.3f} {s.anomaly_hits:4d}/{s.anomaly_total:<4d} | "
                f"{r.iou:.3f} {r.anomaly_hits:4d}/{r.anomaly_total:<4d} | "
                f"{s.observed} / {r.observed} / {int(np.count_nonzero(sight & ray))}"
            )
            # Per anomaly object: its ground-truth voxels (nearest object centre), what each mask
            # keeps of them, how many the prediction labels 2, and the window's points on it.
            anomaly = np.argwhere(truth == 2)
            if len(anomaly):
                world = GRID.voxel_centers(anomaly) @ T_world_lidar[frame][:3, :3].T + T_world_lidar[frame][:3, 3]
                centres = np.asarray([a.center for a in scene.anomalies])
                owner = np.argmin(np.linalg.norm(world[:, None] - centres[None], axis=2), axis=1)
                hit = labels[tuple(anomaly.T)] == 2
                for j in np.unique(owner):
                    obj = scene.anomalies[j]
                    mine = owner == j
                    in_ray, in_sight = ray[tuple(anomaly[mine].T)], sight[tuple(anomaly[mine].T)]
                    centre = np.append(np.asarray(obj.center), 1.0)
                    points_on = 0
                    for k in window:
                        pts, lab = gated(k)
                        local = (np.linalg.inv(T_world_lidar[k]) @ centre)[:3]
                        near = np.linalg.norm(pts - local, axis=1) <= 0.75 * obj.size + 0.2
                        points_on += int(np.count_nonzero(near & (lab == 2)))
                    distance = float(np.linalg.norm((np.linalg.inv(T_world_lidar[frame]) @ centre)[:3]))
                    last = float(np.linalg.norm((np.linalg.inv(T_world_lidar[window[-1]]) @ centre)[:3]))
                    misses.append(
                        (
                            frame,
                            j,
                            obj.shape,
                            obj.size,
                            distance,
                            last,
                            int(mine.sum()),
                            int(in_sight.sum()),
                            int((in_sight & hit[mine]).sum()),
                            int(in_ray.sum()),
                            int((in_ray & hit[mine]).sum()),
                            points_on,
                        )
                    )
        for name, total in totals.items():
            print(
                f"{name} mask, all {len(frames)} frames: IoU {total.iou:.3f} (pooled), anomaly recall "
                f"{total.anomaly_hits}/{total.anomaly_total} = {total.recall:.3f}"
            )
        print(
            "per anomaly object and frame (rows with a miss under either mask): frame object shape size "
            "| distance at the frame / at the window's last scan | GT voxels | sight: observed hit | "
            "ray: observed hit | window points labelled 2 on it"
        )
        for row in misses:
            frame, j, shape, size, dist, last, total_vox, ns, hs, nr, hr, pts = row
            if hs < ns or hr < nr:
                print(
                    f"  {frame:3d} #{j} {shape:7s} {size:.2f} m | {dist:5.1f} / {last:5.1f} m | {total_vox:3d} | "
                    f"{hs:3d}/{ns:<3d} | {hr:3d}/{nr:<3d} | {pts}"
                )
        print(
            f"sight mask {statistics.median(sight_times):.2f} s/frame (median), "
            f"ray mask {statistics.median(ray_times):.2f} s/frame (median, {np.mean([len(window)])} scans max)"
        )
        # Baseline: numpy sampling of one scan's rays every quarter voxel, against the DDA on the same scan.
        pts = gated(frames[-1])[0].astype(np.float64)
        t0 = time.perf_counter()
        naive = _naive_ray_mask(pts, np.zeros(3), GRID)
        naive_s = time.perf_counter() - t0
        dda_s = []
        for _ in range(5):
            t0 = time.perf_counter()
            dda = lidar_ray_mask([pts], np.eye(4)[None], GRID)
            dda_s.append(time.perf_counter() - t0)
        print(
            f"one scan ({len(pts)} rays): DDA {1000 * statistics.median(dda_s):.0f} ms, naive numpy sampling "
            f"{1000 * naive_s:.0f} ms (ratio {naive_s / statistics.median(dda_s):.0f}x; it misses "
            f"{int(np.count_nonzero(dda & ~naive))} of the DDA's {int(dda.sum())} voxels, adds "
            f"{int(np.count_nonzero(naive & ~dda))})"
        )
    if args.kiss:
        from occ_ingest.odometry import OdometryConfig, estimate_poses
        from occ_ingest.simulation import drift

        t0 = time.perf_counter()
        estimate = estimate_poses([read_scan(seq_dir / f"velodyne/{k:06d}.bin") for k in range(n)], OdometryConfig())
        report = drift(estimate, written)
        print(
            f"kiss-icp ({(time.perf_counter() - t0) / n:.3f} s/scan) over {report.path_length:.1f} m: translation "
            f"drift {100 * report.translation:.3f} %, rotation {report.rotation_deg_per_m:.5f} deg/m"
        )
    print(_load())


if __name__ == "__main__":
    main()
