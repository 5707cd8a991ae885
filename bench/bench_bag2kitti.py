"""Benchmark of ``bag2kitti`` on a ROS 1 bag of 1280 x 720 bgra8 stereo pairs (a ZED HD720 rectified
stream), against a naive single-threaded loop (rosbags read, decode, ``cv2.imwrite``) in the same run.

Each variant runs in its own process (peak RSS = that process's ``ru_maxrss``), interleaved and
repeated; medians are printed. The pixels are the real EuRoC frames resized to 1280 x 720 and tinted.

    PYTHONPATH=$PWD python bench/bench_bag2kitti.py [--pairs 40] [--repeats 3] [--long 120]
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

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

LEFT = "/zedm/zed_node/left/image_rect_color"
RIGHT = "/zedm/zed_node/right/image_rect_color"


def make_bag(path: Path, pairs: int) -> None:
    from dataclasses import replace

    import cv2
    import numpy as np

    from tests.live.bagfixtures import EUROC_MAV0, BagSpec, load_euroc, write_stereo_bag

    left, right = load_euroc(REPO.parent / "shared" / "fixtures" / EUROC_MAV0)
    size = (1280, 720)
    K = np.array([[700.0, 0, 639.5], [0, 700.0, 359.5], [0, 0, 1]])
    P0 = np.hstack([K, np.zeros((3, 1))])
    P1 = P0.copy()
    P1[0, 3] = -700.0 * 0.063
    cams = []
    for cam in (left, right):
        images = [cv2.resize(im, size, interpolation=cv2.INTER_CUBIC) for im in cam.images]
        cams.append(replace(cam, width=size[0], height=size[1], K=K, D=np.zeros(5), images=images))
    spec = BagSpec(
        left_topic=LEFT, right_topic=RIGHT, encoding="bgra8", rectified_infos=(P0, P1), with_tf=False,
        repeat=max(1, pairs // len(left.images)),
    )  # fmt: skip
    write_stereo_bag(path, cams[0], cams[1], spec)


def run_naive(bag: Path, out: Path) -> int:
    """What a user would write first: read every image message, decode, cv2.imwrite, one thread."""
    import cv2
    import numpy as np
    from rosbags.highlevel import AnyReader

    out.mkdir(parents=True)
    count = 0
    with AnyReader([bag]) as reader:
        connections = [c for c in reader.connections if c.topic in (LEFT, RIGHT)]
        for connection, _, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, connection.msgtype)
            image = np.asarray(msg.data).reshape(msg.height, msg.width, 4)
            bgr = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
            side = "2" if connection.topic == LEFT else "3"
            cv2.imwrite(str(out / f"{side}_{count:06d}.png"), bgr)
            count += 1
    return count // 2


def run_ours(bag: Path, out: Path, workers: int) -> int:
    from converters.bag2kitti import Bag2KittiConfig, convert_bag

    return convert_bag([bag], out, Bag2KittiConfig(workers=workers)).frames


def child(mode: str, bag: Path, out: Path) -> None:
    start = time.perf_counter()
    pairs = run_naive(bag, out) if mode == "naive" else run_ours(bag, out, int(mode.split("-")[1]))
    elapsed = time.perf_counter() - start
    usage = resource.getrusage(resource.RUSAGE_SELF)
    cpu = usage.ru_utime + usage.ru_stime
    # VmHWM is this process image's peak RSS (ru_maxrss would include the parent's, kept across exec)
    status = Path("/proc/self/status").read_text()
    peak_kb = next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmHWM:"))
    print(json.dumps({"pairs": pairs, "seconds": elapsed, "cpu_s": cpu, "peak_mb": peak_kb / 1024}))


def measure(mode: str, bag: Path, work: Path) -> dict[str, float]:
    out = work / f"out-{mode}"
    shutil.rmtree(out, ignore_errors=True)
    proc = subprocess.run(
        [sys.executable, __file__, "--child", mode, "--bag", str(bag), "--out", str(out)],
        capture_output=True, text=True, check=True, cwd=REPO,
    )  # fmt: skip
    shutil.rmtree(out, ignore_errors=True)
    result: dict[str, float] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--pairs", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--long", type=int, default=120, help="pairs of the long bag (memory check); 0 skips")
    parser.add_argument("--child")
    parser.add_argument("--bag", type=Path)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.bag, args.out)
        return
    with tempfile.TemporaryDirectory(prefix="bench-bag2kitti-") as tmp:
        work = Path(tmp)
        bag = work / "hd720.bag"
        make_bag(bag, args.pairs)
        print(f"bag: {bag.stat().st_size / 1e6:.0f} MB, {args.pairs} pairs of 1280x720 bgra8")
        modes = ["naive", "ours-2", "ours-0"]
        runs: dict[str, list[dict[str, float]]] = {m: [] for m in modes}
        for _ in range(args.repeats):
            for mode in modes:
                runs[mode].append(measure(mode, bag, work))
        rate = {m: statistics.median(r["pairs"] / r["seconds"] for r in runs[m]) for m in modes}
        peak = {m: max(r["peak_mb"] for r in runs[m]) for m in modes}
        cpu = {m: statistics.median(r["cpu_s"] / r["pairs"] for r in runs[m]) for m in modes}
        labels = {
            "naive": "naive loop (1 thread)",
            "ours-2": "bag2kitti (2 workers)",
            "ours-0": "bag2kitti (inline)",
        }
        for mode in modes:
            median = f"{rate[mode]:6.2f} pairs/s (median of {args.repeats})"
            print(
                f"{labels[mode]:24s} {median}  {1000 * cpu[mode]:5.0f} ms CPU/pair  peak {peak[mode]:5.0f} MB"
            )
        print(f"speed-up bag2kitti / naive: {rate['ours-2'] / rate['naive']:.2f}x")
        print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        if args.long:
            long_bag = work / "long.bag"
            bag.unlink()
            make_bag(long_bag, args.long)
            result = measure("ours-2", long_bag, work)
            print(
                f"long bag {long_bag.stat().st_size / 1e6:.0f} MB, {args.long} pairs: "
                f"{result['pairs'] / result['seconds']:.2f} pairs/s, peak {result['peak_mb']:.0f} MB"
            )


if __name__ == "__main__":
    main()
