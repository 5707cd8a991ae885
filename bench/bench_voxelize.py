"""Benchmark of the LiDAR pipeline: seconds per output frame per executor, against the code before.

Input: a simulated Ouster OS-1-128 street sequence (default 160 scans, ~118k points each, mostly
full 70-scan windows) with ground-truth poses, converted with the release config by
``python -m occ_ingest stu --poses file`` in a fresh process per run, each into a new folder.
``--before DIR`` also runs the same command from another checkout (e.g. a ``git worktree`` of the
commit before the pipeline change), interleaved with this one, and checks that every output file
but the manifest is byte-identical.

Usage: python bench/bench_voxelize.py [--scans 160] [--data DIR] [--repeat 3] [--before DIR]
       [--executors threads,processes,inline]
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def simulate(data: Path, scans: int) -> None:
    from occ_ingest.simulation import SimulationConfig, simulate_sequence

    simulate_sequence(
        data, "bench", config=SimulationConfig(scans=scans, seed=7, images=False, ground_truth=False)
    )


def convert(code: Path, data: Path, out: Path, args: list[str]) -> tuple[float, int, float, float]:
    """(wall seconds, frames written, peak RSS MB of the largest process, CPU seconds of the
    process tree) of one ``stu`` run with the code in ``code``."""
    command = [sys.executable, "-m", "occ_ingest", "stu", "--root", str(data), "--seq", "bench"]
    command += ["--poses", "file", "--out", str(out), *args]
    before = os.times()
    started = time.perf_counter()
    wrapped = ["/usr/bin/time", "-f", "%M", *command] if Path("/usr/bin/time").exists() else command
    proc = subprocess.run(wrapped, cwd=code, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - started
    after = os.times()
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    peak_mb = float(proc.stderr.strip().splitlines()[-1]) / 1024 if wrapped is not command else float("nan")
    manifest = json.loads((out / "bench" / "manifest.json").read_text())
    return wall, len(manifest["frames"]), peak_mb, cpu


def same_outputs(a: Path, b: Path) -> bool:
    """Every file but manifest.json byte-identical, the same file sets."""
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name != "manifest.json")
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file() and p.name != "manifest.json")
    return files_a == files_b and all(filecmp.cmp(a / f, b / f, shallow=False) for f in files_a)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scans", type=int, default=160)
    parser.add_argument("--data", type=Path, default=None, help="reuse a simulated sequence here")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--before", type=Path, default=None, help="checkout of the code to compare with")
    parser.add_argument("--executors", default="threads,processes", help="comma-separated; each --jobs 2")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench-voxelize-"))
    data = args.data or work / "data"
    if not (data / "bench" / "poses.txt").exists():
        print(f"simulating {args.scans} scans into {data} ...", flush=True)
        simulate(data, args.scans)
    variants: dict[str, tuple[Path, list[str]]] = {}
    if args.before is not None:
        variants["before (threads)"] = (args.before.resolve(), [])
    for name in args.executors.split(","):
        variants[f"after {name}"] = (REPO, ["--executor", name, "--jobs", "1" if name == "inline" else "2"])
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores", flush=True)
    for code, extra in {c: e for c, e in variants.values()}.items():  # compile numba's caches
        convert(code, data, work / "warm-up", [*extra, "--frames", "0:1", "--force"])
    runs: dict[str, list[tuple[float, int, float, float]]] = {name: [] for name in variants}
    outputs: dict[str, Path] = {}
    for run in range(args.repeat):
        order = list(variants)
        order = order[run % len(order) :] + order[: run % len(order)]  # rotate: no variant always first
        for name in order:
            code, extra = variants[name]
            out = work / f"out-{len(outputs)}"
            runs[name].append(convert(code, data, out, extra))
            if name in outputs:
                shutil.rmtree(out)
            else:
                outputs[name] = out
            print(f"  run {run + 1} {name}: {runs[name][-1][0] / runs[name][-1][1]:.2f} s/frame", flush=True)
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    reference = next(iter(outputs.values()))
    for name, results in runs.items():
        per_frame = [r[0] / r[1] for r in results]
        cpu_per_frame = [r[3] / r[1] for r in results]
        identical = same_outputs(reference, outputs[name])
        print(
            f"{name}: median {statistics.median(per_frame):.2f} s/frame over {results[0][1]} frames "
            f"(runs: {', '.join(f'{p:.2f}' for p in per_frame)}), CPU "
            f"{statistics.median(cpu_per_frame):.2f} s/frame "
            f"(runs: {', '.join(f'{c:.2f}' for c in cpu_per_frame)}), peak RSS "
            f"{max(r[2] for r in results):.0f} MB, outputs identical to {next(iter(outputs))}: {identical}"
        )
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    main()
