"""Benchmark of the simulator: seconds per scan for ray casting, ground truth, images, and the whole
sequence; kiss-icp drift on the default sample. Baseline: ray casting one ray per call batch of
1024 (one column at a time, as a naive per-column loop would), measured in the same run.

    PYTHONPATH=$PWD python bench/bench_simulate.py [--scans 100]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scans", type=int, default=100)
    parser.add_argument("--no-kiss", action="store_true")
    args = parser.parse_args()

    from occ_ingest.formats.poses import read_poses
    from occ_ingest.formats.scan import read_scan
    from occ_ingest.simulation import SimulationConfig, drift, simulate_sequence
    from occ_ingest.simulation.lidar import LidarSimulator
    from occ_ingest.simulation.scene import build_scene
    from occ_ingest.simulation.street import make_street
    from occ_ingest.simulation.trajectory import vehicle_poses

    rng = np.random.default_rng(0)
    street = make_street(rng, 250.0)
    scene = build_scene(rng, street, (45.0, 200.0))
    sim = LidarSimulator(scene.mesh)
    poses = vehicle_poses(street, np.linspace(30.0, 130.0, 20))
    poses[:, 2, 3] += 1.8
    cast, full, naive = [], [], []
    for pose in poses:
        dirs = sim.directions @ pose[:3, :3].T
        t0 = time.perf_counter()
        sim.raycaster.cast(pose[:3, 3], dirs)
        cast.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        sim.scan(pose, np.random.default_rng(1))
        full.append(time.perf_counter() - t0)
    for pose in poses[:3]:
        dirs = (sim.directions @ pose[:3, :3].T).reshape(128, 1024, 3)
        t0 = time.perf_counter()
        for col in range(1024):
            sim.raycaster.cast(pose[:3, 3], dirs[:, col])
        naive.append(time.perf_counter() - t0)
    print(f"scene: {len(scene.mesh.triangles)} triangles, {len(scene.anomalies)} anomalies")
    print(f"ray casting (131072 rays): median {statistics.median(cast):.4f} s/scan")
    print(f"full LiDAR scan (cast + noise, intensity, dropouts): median {statistics.median(full):.4f} s/scan")
    print(
        f"naive per-column casting: median {statistics.median(naive):.4f} s/scan "
        f"(ratio {statistics.median(naive) / statistics.median(cast):.1f}x)"
    )

    with tempfile.TemporaryDirectory() as tmp:
        stamps: list[float] = []
        t0 = time.perf_counter()
        seq = simulate_sequence(
            Path(tmp),
            "1",
            config=SimulationConfig(scans=args.scans),
            progress=lambda *_: stamps.append(time.perf_counter()),
        )
        total = time.perf_counter() - t0
        per_scan = np.diff(stamps)
        print(
            f"simulate_sequence, {args.scans} scans with images and ground truth: {total:.1f} s total, "
            f"setup {stamps[0] - t0:.1f} s, median {np.median(per_scan):.3f} s/scan"
        )
        size = sum(p.stat().st_size for p in seq.rglob("*") if p.is_file()) / 1e6
        print(f"output size: {size:.0f} MB")
        if not args.no_kiss:
            from occ_ingest.odometry import OdometryConfig, estimate_poses

            scans = [read_scan(seq / f"velodyne/{k:06d}.bin") for k in range(args.scans)]
            t0 = time.perf_counter()
            estimate = estimate_poses(scans, OdometryConfig())
            elapsed = time.perf_counter() - t0
            report = drift(estimate, read_poses(seq / "ground_truth/poses_lidar.txt"))
            print(
                f"kiss-icp ({elapsed / args.scans:.3f} s/scan) over {report.path_length:.1f} m: "
                f"translation drift "
                f"{100 * report.translation:.3f} %, rotation {report.rotation_deg_per_m:.5f} deg/m, "
                f"final error {report.final_translation_error:.3f} m"
            )


if __name__ == "__main__":
    main()
