"""Benchmark of what a process worker pays to read one scan of a long Ouster pcap: before issue 28
each worker reopened the pcap with the SDK, which indexes the whole file (``open_source(...,
index=True)``); now the parent indexes it once (occ-ingest's own walk, ``PcapRecording``) and a
worker gets the index with the source (unpickled, no walk).

The recording: the real OS-1-128 fixture's 3 frames (1024x10, 64 lidar packets of 8448 bytes and
10 IMU packets each) repeated ``--frames`` times over, each lidar packet's frame id and column
timestamps continued (the SDK's ``PacketFormat`` setters), its pcap records otherwise copied: a
long drive of valid packets, written to a temporary folder.

Per design, ``--repeat`` times, interleaved, in a fresh spawned process each time (a worker's
start): the seconds (wall and CPU) to open the recording and read scan N (the middle one). Also
the parent's one-off index (occ-ingest's walk against the SDK's index), and that both read the same
scan byte for byte.

Usage: python bench/bench_ouster_index.py [--frames 600] [--repeat 3]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import pickle
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from occ_ingest.converters.lidar._ouster_sdk import Recording, _core  # noqa: E402
from occ_ingest.converters.lidar.ouster import OusterRecordingSource  # noqa: E402
from occ_ingest.converters.lidar.pcap import GLOBAL_HEADER_BYTES  # noqa: E402

FIXTURE = REPO.parent / "shared" / "fixtures" / "ouster-sdk" / "tests" / "pcaps"
PCAP = FIXTURE / "OS-1-128_v2.3.0_1024x10_lb_n3.pcap"
META = FIXTURE / "OS-1-128_v2.3.0_1024x10.json"
UDP_PAYLOAD_AT = 14 + 20 + 8  # Ethernet, IPv4 without options, UDP


def long_pcap(frames: int, out: Path) -> Path:
    """The fixture's frames repeated to ``frames`` frames (see the module docstring)."""
    core = _core()
    info = core.SensorInfo(META.read_text())
    packet_format = core.PacketFormat(info)
    size = packet_format.lidar_packet_size
    data = PCAP.read_bytes()
    records, offset = [], GLOBAL_HEADER_BYTES
    while offset < len(data):
        included = struct.unpack_from("<I", data, offset + 8)[0]
        records.append(data[offset : offset + 16 + included])
        offset += 16 + included
    lidar_ids = sorted(
        {
            packet_format.frame_id(np.frombuffer(r[16 + UDP_PAYLOAD_AT :], np.uint8))
            for r in records
            if len(r) == 16 + UDP_PAYLOAD_AT + size
        }
    )
    with out.open("wb") as stream:
        stream.write(data[:GLOBAL_HEADER_BYTES])
        for lap in range(-(-frames // len(lidar_ids))):
            shift = lap * len(lidar_ids) * 100_000_000  # ns: 10 Hz frames continued
            for record in records:
                if len(record) != 16 + UDP_PAYLOAD_AT + size:
                    stream.write(record)
                    continue
                packet = core.LidarPacket(packet_format)
                packet.buf[:] = np.frombuffer(record[16 + UDP_PAYLOAD_AT :], np.uint8)
                k = lap * len(lidar_ids) + lidar_ids.index(packet_format.frame_id(packet.buf))
                if k >= frames:
                    continue
                packet_format.set_frame_id(packet, (lidar_ids[0] + k) % (packet_format.max_frame_id + 1))
                times = packet_format.packet_header(core.ColHeader.TIMESTAMP, packet.buf)
                for column, stamp in enumerate(np.asarray(times)):
                    packet_format.set_col_timestamp(packet, column, int(stamp) + shift)
                stream.write(record[: 16 + UDP_PAYLOAD_AT] + packet.buf.tobytes())
    return out


def sdk_worker(args: tuple[Path, int]) -> tuple[float, float, bytes]:
    """Before: the worker reopens the pcap with the SDK's index and reads scan N."""
    path, n = args
    _core()  # the SDK imported before the clock starts (a worker imports it once)
    wall, cpu = time.perf_counter(), time.process_time()
    recording = Recording(path, META)
    points = recording.returns(n).points.tobytes()
    return time.perf_counter() - wall, time.process_time() - cpu, points


def indexed_worker(args: tuple[bytes, int]) -> tuple[float, float, bytes]:
    """Now: the worker unpickles the source with the parent's index and reads scan N."""
    payload, n = args
    _core()
    wall, cpu = time.perf_counter(), time.process_time()
    source = pickle.loads(payload)
    points = source._recording.returns(n).points.tobytes()
    return time.perf_counter() - wall, time.process_time() - cpu, points


def in_fresh_process(fn, args):  # type: ignore[no-untyped-def]
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(fn, (args,))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-ouster-index-") as folder:
        path = long_pcap(args.frames, Path(folder) / "long.pcap")
        print(
            f"{path.stat().st_size / 2**20:.0f} MiB pcap, {args.frames} frames; load {os.getloadavg()[0]:.1f}"
        )
        cpu, wall = time.process_time(), time.perf_counter()
        source = OusterRecordingSource(path, META)
        ours = time.perf_counter() - wall, time.process_time() - cpu
        cpu, wall = time.process_time(), time.perf_counter()
        sdk = Recording(path, META)
        theirs = time.perf_counter() - wall, time.process_time() - cpu
        assert len(source) == len(sdk) == args.frames, (len(source), len(sdk))
        n = args.frames // 2
        payload = pickle.dumps(source)
        print(
            f"parent's index: occ-ingest {ours[0]:.2f} s wall / {ours[1]:.2f} s CPU, "
            f"SDK {theirs[0]:.2f} s / {theirs[1]:.2f} s; the index pickles to {len(payload)} bytes"
        )
        runs: dict[str, list[tuple[float, float]]] = {"before (SDK reindexes)": [], "now (index shared)": []}
        points = set()
        for r in range(args.repeat):
            order = [
                ("before (SDK reindexes)", sdk_worker, (path, n)),
                ("now (index shared)", indexed_worker, (payload, n)),
            ]
            for name, fn, fn_args in order if r % 2 == 0 else order[::-1]:
                seconds, cpu_s, scan = in_fresh_process(fn, fn_args)
                runs[name].append((seconds, cpu_s))
                points.add(scan)
        for name, figures in runs.items():
            wall_s = statistics.median(w for w, _ in figures)
            cpu_s = statistics.median(c for _, c in figures)
            print(f"{name}: open + read scan {n} in a worker {wall_s:.3f} s wall, {cpu_s:.3f} s CPU")
        print(f"same scan bytes: {len(points) == 1}; load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
