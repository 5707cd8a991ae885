"""Benchmark of live Rerun logging: ``voxelize`` on the simulated drive with no Rerun, with
``--rerun FILE.rrd`` and with ``--rerun serve`` (target: live logging adds <= 15 %), at two
aggregation windows: the release config (the defaults, 70 future scans, stride 5) and a short one
(8 future scans, stride 2: cheap frames, the worst case for the ratio).

Each variant runs as the CLI in a subprocess, interleaved (A B C A B C ...) so that the machine's
load hits them alike; reported: the median wall time until the conversion is done (for serve: until
it prints "done; still serving", then it is stopped), the median CPU seconds (user + sys of the
command and its children, the rerun server included), the ratios to the run without Rerun, the
load average before and after, and the fixed cost of importing the recorder (rerun-sdk).

Run: PYTHONPATH=$PWD python bench/bench_live.py [--scans 120] [--repeats 2] [--window release]
"""

from __future__ import annotations

import argparse
import os
import resource
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


WINDOWS = {
    "release": [],  # the defaults of voxelize / stu: --future 70 --stride 5
    "short": ["--future", "8", "--stride", "2"],
}


def run(drive: Path, out: Path, extra: list[str]) -> tuple[float, float]:
    """(wall seconds until done, CPU seconds) of one ``voxelize`` run."""
    cmd = [sys.executable, "-m", "occ_ingest", "voxelize", str(drive), "--seq", "1", "--out", str(out)]
    cmd += ["--jobs", "1", "--force", *extra]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cpu0 = _children_cpu()
    started = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    assert proc.stdout is not None
    wall = None
    for line in proc.stdout:
        if line.startswith("done; still serving"):
            wall = time.perf_counter() - started
            proc.send_signal(signal.SIGTERM)
    code = proc.wait()
    wall = wall if wall is not None else time.perf_counter() - started
    if code != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {code}")
    return wall, _children_cpu() - cpu0


def import_cost() -> float:
    """CPU seconds of importing the recorder (rerun-sdk) in a fresh process, paid once per run."""
    code = (
        "import time; t = time.process_time(); import occ_ingest.view.viewer; print(time.process_time() - t)"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return float(done.stdout.strip())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=120)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--window", choices=[*WINDOWS, "both"], default="both")
    args = parser.parse_args()
    from occ_ingest.simulation import SimulationConfig, simulate_sequence

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        simulate_sequence(root / "drive", "1", config=SimulationConfig(scans=args.scans, seed=0))
        variants = {
            "no rerun": lambda: [],
            "--rerun FILE.rrd": lambda: ["--rerun", str(root / "live.rrd")],
            "--rerun serve": lambda: [
                "--rerun",
                "serve",
                "--web-port",
                str(_free_port()),
                "--grpc-port",
                str(_free_port()),
            ],
        }
        imports = [import_cost() for _ in range(3)]
        print(f"importing the recorder (rerun-sdk), once per run: {statistics.median(imports):.2f} CPU s")
        windows = list(WINDOWS) if args.window == "both" else [args.window]
        for window in windows:
            load_before = os.getloadavg()[0]
            walls: dict[str, list[float]] = {k: [] for k in variants}
            cpus: dict[str, list[float]] = {k: [] for k in variants}
            for _ in range(args.repeats):
                for name, extra in variants.items():
                    out = root / f"out_{len(walls[name])}"
                    wall, cpu = run(root / "drive", out, [*WINDOWS[window], *extra()])
                    walls[name].append(wall)
                    cpus[name].append(cpu)
            frames = len(list((out / "1" / "voxels").glob("*.label")))
            base_wall = statistics.median(walls["no rerun"])
            base_cpu = statistics.median(cpus["no rerun"])
            print(
                f"voxelize {' '.join(WINDOWS[window]) or '(defaults: --future 70 --stride 5)'}, "
                f"simulated drive: {args.scans} scans -> {frames} frames, {args.repeats} runs each, "
                f"load average (1 min) {load_before:.2f} before, {os.getloadavg()[0]:.2f} after"
            )
            for name in variants:
                wall, cpu = statistics.median(walls[name]), statistics.median(cpus[name])
                print(
                    f"  {name:18s} wall {wall:7.2f} s ({wall / base_wall:5.2f} x)   "
                    f"CPU {cpu:7.2f} s ({cpu / base_cpu:5.2f} x, "
                    f"{(cpu - base_cpu) / frames:+.3f} s per frame, import included)"
                )


if __name__ == "__main__":
    main()
