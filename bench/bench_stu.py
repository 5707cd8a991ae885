"""Benchmark of ``occ-ingest stu``: seconds per output frame, CPU, peak memory, against gen_data.

Input: a simulated Ouster OS-1-128 street sequence (~118k points per scan, the density of the
HDL-64-like sequences the reference was timed on; ``--columns 512`` halves it) with ground-truth
poses, converted with the release config (70 future scans, stride 5; ``--future`` changes the
window). Each conversion runs in its own process so peak RSS is its own: the default executor
(threads, one job per core) and ``--jobs 1`` (inline), interleaved, ``--repeat`` runs each.

With ``GEN_DATA=path/to/gen_data`` set (jbehley/voxelizer, built by hand outside the repository:
see bench/README.md) the reference runs on the same sequence in the same minutes (release config
with ``past scans`` = ``--future``; ``--gen-data-repeat`` runs, 1 by default: it takes minutes)
and the ratios of the medians (wall and CPU seconds) are printed. Also measured, on the first
frame of the same data: the visibility of the reference algorithm (shared walk cache) against the
naive one (every voxel walked from its own centre).

``--visibility reference,exact`` times the default executor of each listed mode (``--jobs 1`` for
the first only); with gen_data, every mode's ``.invalid`` / ``.occluded`` / ``.label`` files are
compared with gen_data's (worst frame: agreement of the bits, IoU of label > 0), the held-out
agreement a new mode must meet (>= 99.9 %, IoU >= 0.999) before it can be the default.

Usage: [GEN_DATA=...] python bench/bench_stu.py [--scans 80] [--data DIR] [--repeat 3]
       [--future 70] [--columns 1024] [--gen-data-repeat 1] [--visibility reference] [--no-naive]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def simulate(data: Path, scans: int, columns: int = 1024) -> Path:
    from occ_ingest.simulation import SimulationConfig, simulate_sequence
    from occ_ingest.simulation.lidar import LidarConfig

    lidar = LidarConfig(columns=columns)
    config = SimulationConfig(scans=scans, seed=7, images=False, ground_truth=False, lidar=lidar)
    simulate_sequence(data, "bench", config=config)
    return data


def prefix_sequence(root: Path, scans: int, target: Path) -> Path:
    """A copy of the first ``scans`` scans (symlinks) with a matching poses.txt."""
    src, dst = root / "bench", target / "bench"
    for sub in ("velodyne", "labels"):
        (dst / sub).mkdir(parents=True, exist_ok=True)
        for path in sorted((src / sub).iterdir())[:scans]:
            (dst / sub / path.name).symlink_to(path)
    lines = (src / "poses.txt").read_text().splitlines()[:scans]
    (dst / "poses.txt").write_text("\n".join(lines) + "\n")
    shutil.copy(src / "calib.txt", dst / "calib.txt")
    return target


def child(root: str, out: str, future: int, jobs: int, visibility: str) -> None:
    """Convert once and print timings as JSON (run in a fresh process); ``jobs`` 0: the default
    executor."""
    from occ_ingest.converters.lidar.folder import open_sequence
    from occ_ingest.execution.config import ExecutionConfig, make_executor
    from occ_ingest.pipeline.batch import convert_sequence
    from occ_ingest.pipeline.voxelize import VoxelizeConfig

    sequence = open_sequence(Path(root), "bench")
    executor = make_executor(ExecutionConfig(jobs=jobs)) if jobs else None
    started, cpu = time.perf_counter(), time.process_time()  # process time: every thread's
    config = VoxelizeConfig(poses="file", future=future, visibility=visibility)  # type: ignore[arg-type]
    result = convert_sequence(sequence, Path(out), config, executor, force=True)
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        json.dumps(
            {
                "wall": wall,
                "cpu": cpu,
                "frames": result.written,
                "seconds": result.seconds,
                "peak_mb": peak_mb,
            }
        )
    )


def run_child(root: Path, out: Path, future: int, jobs: int, visibility: str = "reference") -> dict:
    command = [sys.executable, __file__, "--child", str(root), str(out), str(future), str(jobs), visibility]
    proc = subprocess.run(command, capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


GEN_DATA_CONFIG = """min range: 2.5
max range: 70
prior scans: 0
past scans: {future}
min extent: [0, -25.6, -2]
max extent: [51.2, 25.6, 4.4]
voxel size: 0.2
join: [{{0: [1]}}]
stride num: 5
stride distance: 0.0
"""
"""jbehley/voxelizer's ``assets/semantic_kitti.cfg`` (the release config) with its window."""


def run_gen_data(gen_data: Path, root: Path, out: Path, future: int) -> dict:
    """One gen_data run: wall and CPU seconds (user + sys), frames written, peak RSS."""
    config = out.parent / f"gen_data-{future}.cfg"
    config.write_text(GEN_DATA_CONFIG.format(future=future))
    out.mkdir(parents=True)
    started = time.perf_counter()
    proc = subprocess.Popen(
        [str(gen_data), str(config), str(root / "bench"), str(out)], stdout=subprocess.DEVNULL
    )
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - started
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"{gen_data} failed with exit code {proc.returncode}")
    frames = len(list(out.glob("*.label")))
    return {
        "wall": wall,
        "cpu": usage.ru_utime + usage.ru_stime,
        "frames": frames,
        "peak_mb": usage.ru_maxrss / 1024,
    }


def agreement(ours: Path, theirs: Path) -> dict[str, float]:
    """Worst frame of ``ours`` (a voxels folder) against gen_data's output folder: share of equal
    ``.invalid`` and ``.occluded`` bits, IoU of ``.label`` > 0 (occupancy)."""
    import numpy as np

    def bits(path: Path) -> np.ndarray:
        return np.unpackbits(np.fromfile(path, dtype=np.uint8)).astype(bool)

    worst = {"frames": 0.0, "invalid": 1.0, "occluded": 1.0, "iou": 1.0}
    for label in sorted(theirs.glob("*.label")):
        mine = ours / label.name
        if not mine.exists():
            raise SystemExit(f"{mine}: gen_data wrote this frame, occ-ingest did not")
        worst["frames"] += 1
        for ext in ("invalid", "occluded"):
            same = np.mean(bits(mine.with_suffix(f".{ext}")) == bits(label.with_suffix(f".{ext}")))
            worst[ext] = min(worst[ext], float(same))
        a, b = np.fromfile(mine, dtype=np.uint16) > 0, np.fromfile(label, dtype=np.uint16) > 0
        worst["iou"] = min(worst["iou"], float((a & b).sum() / max((a | b).sum(), 1)))
    return worst


def visibility_ratio(root: Path) -> tuple[float, float]:
    """Seconds of reference vs naive (exact) visibility on frame 0's aggregated grid."""
    import numpy as np

    from occ_ingest.converters.lidar.folder import open_sequence
    from occ_ingest.kernel.aggregation import VoxelVote
    from occ_ingest.kernel.visibility import occluded_and_invalid
    from occ_ingest.pipeline.voxelize import VoxelizeConfig, gate_scan, load_or_estimate_poses

    sequence = open_sequence(root, "bench")
    config = VoxelizeConfig(poses="file")
    poses, _, _ = load_or_estimate_poses(sequence, config, len(sequence.scans))
    window = list(range(min(71, len(sequence.scans))))
    scans = {s: gate_scan(sequence.scan(s), config.scan_filter, str(sequence.scans[s])) for s in window}
    vote = VoxelVote(config.grid, np.unique(np.concatenate([scans[s].label_values for s in window])))
    for s in window:
        scan = scans[s]
        vote.add(scan.xyz_rows, scan.label_values, scan.label_index, poses[s])
    origins = poses[window, :3, 3]
    occupied, _ = vote.result()
    occluded_and_invalid(occupied, origins[:2], config.grid)  # compile
    occluded_and_invalid(occupied, origins[:2], config.grid, mode="exact")
    started = time.perf_counter()
    occluded_and_invalid(occupied, origins, config.grid)
    reference = time.perf_counter() - started
    started = time.perf_counter()
    occluded_and_invalid(occupied, origins, config.grid, mode="exact")
    return reference, time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scans", type=int, default=80)
    parser.add_argument("--data", type=Path, default=None, help="reuse a simulated sequence here")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--future", type=int, default=70, help="future scans per frame (window size)")
    parser.add_argument("--columns", type=int, default=1024, help="simulated columns per scan")
    parser.add_argument("--gen-data-repeat", type=int, default=1)
    parser.add_argument(
        "--visibility", default="reference", help="comma-separated --visibility modes (default executor each)"
    )
    parser.add_argument("--no-naive", action="store_true", help="skip the slow naive visibility baseline")
    parser.add_argument(
        "--child", nargs=5, metavar=("ROOT", "OUT", "FUTURE", "JOBS", "MODE"), help=argparse.SUPPRESS
    )
    args = parser.parse_args()
    if args.child:
        child(args.child[0], args.child[1], int(args.child[2]), int(args.child[3]), args.child[4])
        return
    modes = args.visibility.split(",")
    work = Path(tempfile.mkdtemp(prefix="bench-stu-"))
    data = args.data or work / "data"
    if not (data / "bench" / "poses.txt").exists():
        print(f"simulating {args.scans} scans ({args.columns} columns) into {data} ...", flush=True)
        simulate(data, args.scans, args.columns)
    gen_data = Path(os.environ["GEN_DATA"]) if os.environ.get("GEN_DATA") else None
    print(f"load average before: {', '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores")
    run_child(prefix_sequence(data, 10, work / "warm"), work / "warm-up", args.future, 1)  # numba's cache
    # name -> (jobs, visibility mode); the first mode also at --jobs 1
    variants = {"occ-ingest (default executor)": (0, modes[0]), "occ-ingest --jobs 1": (1, modes[0])}
    variants |= {f"occ-ingest --visibility {mode} (default executor)": (0, mode) for mode in modes[1:]}
    runs: dict[str, list[dict]] = {name: [] for name in variants}
    if gen_data is not None:
        runs["gen_data"] = []
    # Interleaved, the machine is shared. Each run writes a new folder, as a first conversion (and the
    # reference's runs) do: on ext4 renaming over a file written moments before waits for its flush
    # (auto_da_alloc; 60-76 ms per 8 MB file here, against ~3 ms for a new file or an older one).
    for run in range(max(args.repeat, args.gen_data_repeat if gen_data else 0)):
        if run < args.repeat:
            for name, (jobs, mode) in variants.items():
                out = work / f"out-{jobs}-{mode}-{run}"
                runs[name].append(run_child(data, out, args.future, jobs, mode) | {"out": out})
        if gen_data is not None and run < args.gen_data_repeat:
            runs["gen_data"].append(run_gen_data(gen_data, data, work / f"gen-data-{run}", args.future))
        print(f"  round {run + 1} done, load {os.getloadavg()[0]:.2f}", flush=True)
    print(f"load average after: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    medians = {}
    for name, results in runs.items():
        per_frame = [r["wall"] / r["frames"] for r in results]
        cpu_per_frame = [r["cpu"] / r["frames"] for r in results]
        medians[name] = statistics.median(per_frame), statistics.median(cpu_per_frame)
        shares = ""
        if "seconds" in results[0]:
            best = results[per_frame.index(statistics.median_low(per_frame))]
            total = sum(best["seconds"].values())
            shares = "; stages: " + ", ".join(
                f"{k} {100 * v / total:.0f}%"
                for k, v in sorted(best["seconds"].items())
                if v >= 0.005 * total
            )
        print(
            f"{name}: {results[0]['frames']} frames, median {medians[name][0]:.2f} s/frame "
            f"(runs: {', '.join(f'{p:.2f}' for p in per_frame)}), CPU {medians[name][1]:.2f} s/frame "
            f"(runs: {', '.join(f'{c:.2f}' for c in cpu_per_frame)}), "
            f"peak RSS {max(r['peak_mb'] for r in results):.0f} MB{shares}"
        )
    if gen_data is not None:
        for name in variants:
            print(
                f"gen_data / {name}: {medians['gen_data'][0] / medians[name][0]:.1f}x wall, "
                f"{medians['gen_data'][1] / medians[name][1]:.1f}x CPU (ratios of the medians)"
            )
        for name in variants:
            worst = agreement(runs[name][0]["out"] / "bench" / "voxels", work / "gen-data-0")
            print(
                f"{name} against gen_data, worst of {worst['frames']:.0f} frames: .invalid equal on "
                f"{100 * worst['invalid']:.3f} % of the voxels, .occluded on "
                f"{100 * worst['occluded']:.3f} %, occupancy IoU {worst['iou']:.4f}"
            )
    if not args.no_naive:
        reference, naive = visibility_ratio(data)
        print(
            f"visibility of frame 0 (71 origins): reference walk cache {reference:.2f} s, "
            f"naive per-voxel walks {naive:.2f} s, ratio {naive / reference:.1f}x"
        )
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    main()
