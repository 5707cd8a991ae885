"""Ouster recordings as a :class:`~occ_ingest.scan_source.ScanSource`: pcap (+ metadata JSON), OSF,
and raw ``ouster_ros`` bags (``lidar_packets`` + ``metadata`` topics).

Every scan holds the returns of one frame with range > 0, in the Ouster *sensor frame* (x forward,
y left, z up, metres; origin at the sensor's base, as the SDK's XYZ look-up table without
extrinsics gives it: the frame of STU's and of ``derived_kitti``'s ``velodyne/*.bin``).
``intensity`` is reflectivity / 255 (STU's loader). ``time_s`` is the sensor timestamp of the
earliest point's column in seconds (the sensor clock: since boot for TIME_FROM_INTERNAL_OSC, else
PTP/GPS time); ``point_times`` are the column timestamps of the points in seconds after it.
The SDK is imported only by converters/lidar/_ouster_sdk.py (the ``ouster`` extra).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from itertools import takewhile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from occ_ingest.converters.lidar._ouster_sdk import FrameReturns, PacketAssembler, Recording, SensorModel
from occ_ingest.converters.lidar.pcap import udp_datagrams
from occ_ingest.converters.ros.bag import BagSource, TopicSummary
from occ_ingest.errors import FormatError, InputError
from occ_ingest.formats.scan import read_labels, semantic_ids
from occ_ingest.io.textio import read_text
from occ_ingest.scan_source import ClosingSource, Scan, SourceOptions

PACKET_TYPE = "ouster_ros/msg/PacketMsg"
METADATA_TYPE = "std_msgs/msg/String"
RECORDING_SUFFIXES = (".pcap", ".osf")


def scan_labels(folder: Path | None, index: int, count: int) -> NDArray[np.uint16] | None:
    """Raw semantic ids of scan ``index`` from ``folder/NNNNNN.label`` (None without a folder).

    Raises:
        InputError: the label file is missing; FormatError: it holds another number of points.
    """
    if folder is None:
        return None
    path = folder / f"{index:06d}.label"
    if not path.is_file():
        raise InputError(f"{path}: label file of scan {index} not found")
    return semantic_ids(read_labels(path, expected_count=count))


def check_labels_folder(folder: Path | None) -> None:
    if folder is not None and not folder.is_dir():
        raise InputError(f"{folder}: labels folder not found")


def find_metadata(recording: Path) -> Path:
    """The sensor metadata JSON beside a pcap: ``<stem>.json``, else the ``.json`` in its folder whose
    name shares the longest prefix with the pcap's (the Ouster SDK's rule), at least 4 characters.

    Raises:
        InputError: no such file, or two equally good ones.
    """
    exact = recording.with_suffix(".json")
    if exact.is_file():
        return exact
    scored: dict[int, list[Path]] = {}
    for candidate in sorted(recording.parent.glob("*.json")):
        shared = sum(
            1
            for _ in takewhile(
                lambda pair: pair[0] == pair[1], zip(candidate.stem, recording.stem, strict=False)
            )
        )
        scored.setdefault(shared, []).append(candidate)
    best = max(scored, default=0)
    if best < 4:
        raise InputError(
            f"{recording}: no sensor metadata JSON beside it (looked for {exact.name} or a .json "
            "sharing its name's prefix); name the metadata file explicitly"
        )
    if len(scored[best]) > 1:
        names = ", ".join(p.name for p in scored[best])
        raise InputError(f"{recording}: several metadata files match equally ({names}); name one explicitly")
    return scored[best][0]


def frame_to_scan(returns: FrameReturns, labels: NDArray[np.uint16] | None, where: str) -> Scan:
    """A :class:`Scan` from one frame's returns (times from the column timestamps)."""
    if returns.points.shape[0] == 0:
        raise FormatError(f"{where}: the frame has no return with range > 0")
    times_ns = returns.column_time_ns
    start_ns = int(times_ns.min())
    return Scan(
        points=returns.points,
        intensity=(returns.reflectivity / np.float32(255.0)).astype(np.float32),
        labels=labels,
        time_s=start_ns * 1e-9,
        point_times=(times_ns - start_ns).astype(np.float64) * 1e-9,
    )


class _Monotonic:
    """Remembers scan start times and refuses a scan that starts before its predecessor."""

    def __init__(self, where: str) -> None:
        self.where = where
        self._times: dict[int, float] = {}

    def check(self, index: int, time_s: float) -> None:
        times = self._times
        times[index] = time_s
        for first, second in ((index - 1, index), (index, index + 1)):
            if first in times and second in times and times[second] < times[first]:
                raise FormatError(
                    f"{self.where}: timestamps go backwards: scan {second} starts at "
                    f"{times[second]:.6f} s, before scan {first} ({times[first]:.6f} s)"
                )


@dataclass(frozen=True)
class _PcapFrame:
    """Where one frame's lidar packets are in a pcap: the records in bytes [start, end)."""

    frame_id: int
    start: int
    end: int
    packets: int


class PcapRecording:
    """An Ouster pcap and its metadata JSON, indexed by occ-ingest (not by the SDK): the byte span
    of each frame's packets, from one walk of the file. ``frames``: an index made before (a process
    worker gets the parent's, so a long recording is walked once, not once per worker).

    Packets are the UDP datagrams of the metadata's lidar packet size whose ids match the metadata
    (the SDK's pcap reader skips the others too); a frame is a run of packets with one frame id,
    batched by the SDK's ``FrameBatcher`` as its own pcap reader batches them.
    """

    def __init__(self, path: Path, meta: Path, frames: list[_PcapFrame] | None = None) -> None:
        self.path = path
        self.sensor = SensorModel.from_json(read_text(meta, "Ouster sensor metadata JSON"), str(meta))
        self._assembler = PacketAssembler(self.sensor)
        self.frames = self._index() if frames is None else frames

    def _packets(self, start: int | None = None, stop: int | None = None) -> Iterator[tuple[int, int, Any]]:
        """``(start, end, LidarPacket)`` of the sensor's packets in bytes [start, stop)."""
        for datagram in udp_datagrams(self.path, start, stop):
            packet = self._assembler.packet(datagram.payload)
            if packet is not None:
                yield datagram.start, datagram.end, packet

    def _index(self) -> list[_PcapFrame]:
        frames: list[_PcapFrame] = []
        for start, end, packet in self._packets():
            frame_id = self._assembler.packet_frame_id(packet)
            if frames and frames[-1].frame_id == frame_id:
                last = frames[-1]
                frames[-1] = _PcapFrame(
                    frame_id, min(last.start, start), max(last.end, end), last.packets + 1
                )
            else:
                frames.append(_PcapFrame(frame_id, start, end, 1))
        return frames

    def __len__(self) -> int:
        return len(self.frames)

    def returns(self, index: int) -> FrameReturns:
        frame = self.frames[index]
        packets = (
            packet
            for _, _, packet in self._packets(frame.start, frame.end)
            if self._assembler.packet_frame_id(packet) == frame.frame_id
        )
        return self._assembler.assemble_packets(packets)

    def close(self) -> None:
        """Nothing stays open (each read opens the file)."""


class OusterRecordingSource(ClosingSource):
    """An Ouster pcap (with its metadata JSON) or OSF file; see the module docstring for conventions.

    A pcap is indexed once (:class:`PcapRecording`) and pickled with its index: an unpickled copy
    (a process worker) reads its frames from the offsets without walking the file again. An OSF
    (which holds its own chunk index) is pickled as its path and reopened by the SDK.
    """

    def __init__(
        self,
        path: Path,
        meta: Path | None,
        labels: Path | None = None,
        pcap_frames: list[_PcapFrame] | None = None,
    ) -> None:
        self.path = path
        self.meta = meta
        self.name = path.stem
        self._labels = labels
        self._recording: PcapRecording | Recording = (
            PcapRecording(path, meta, pcap_frames)
            if path.suffix == ".pcap" and meta is not None
            else Recording(path, meta)
        )
        self._order = _Monotonic(str(path))
        if len(self._recording) == 0:
            sensor = self._recording.sensor
            raise FormatError(
                f"{path}: no lidar packet matches the metadata {sensor.origin} ({sensor.summary()}, "
                f"{sensor.packet_size}-byte packets, init_id {sensor.info.init_id}): metadata of "
                "another sensor, mode or session?"
            )

    def __reduce__(self) -> tuple[type[OusterRecordingSource], tuple[object, ...]]:
        frames = self._recording.frames if isinstance(self._recording, PcapRecording) else None
        return OusterRecordingSource, (self.path, self.meta, self._labels, frames)

    def __len__(self) -> int:
        return len(self._recording)

    def scan(self, index: int) -> Scan:
        where = f"{self.path} frame {index}"
        returns = self._recording.returns(index)
        scan = frame_to_scan(returns, scan_labels(self._labels, index, len(returns.points)), where)
        self._order.check(index, scan.time_s)
        return scan

    def describe(self) -> dict[str, object]:
        return {
            "kind": "ouster-osf" if self.path.suffix == ".osf" else "ouster-pcap",
            "path": str(self.path),
            "metadata": None if self.meta is None else str(self.meta),
            "scans": len(self),
            "sensor": self._recording.sensor.describe(),
            "labels": None if self._labels is None else str(self._labels),
        }

    def close(self) -> None:
        self._recording.close()


def open_ouster(path: Path, options: SourceOptions) -> OusterRecordingSource:
    """Open an Ouster ``.pcap`` (metadata JSON: ``options.meta`` or the file beside it) or ``.osf``.

    Raises:
        InputError / FormatError: missing file or metadata, truncated pcap, packets that do not match
        the metadata; DependencyError: ouster-sdk is not installed.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: recording not found")
    if path.suffix not in RECORDING_SUFFIXES:
        raise InputError(f"{path}: expected an Ouster .pcap or .osf file")
    check_labels_folder(options.labels)
    meta: Path | None = None
    if path.suffix == ".pcap":
        meta = options.meta if options.meta is not None else find_metadata(path)
        if not meta.is_file():
            raise InputError(f"{meta}: sensor metadata file not found")
    return OusterRecordingSource(path, meta, options.labels)


@dataclass(frozen=True)
class _PacketFrame:
    frame_id: int
    first_ns: int
    last_ns: int
    packets: int


def packet_topics(topics: list[TopicSummary]) -> list[TopicSummary]:
    """The ``ouster_ros`` lidar packet topics of a bag."""
    return [t for t in topics if t.msgtype == PACKET_TYPE and t.topic.endswith("lidar_packets")]


class OusterPacketBagSource(ClosingSource):
    """A raw ``ouster_ros`` recording: lidar packets of one topic, batched into frames.

    The bag is indexed once when opened (frame id of every packet); ``scan(i)`` reads the packets of
    frame ``i`` only. A frame with packets missing keeps the columns it has. Pickled as the bag's
    paths, the metadata JSON and the index: an unpickled copy (a process worker) reopens the bag.
    """

    def __init__(
        self,
        bag: BagSource,
        topic: str,
        sensor: SensorModel,
        labels: Path | None = None,
        frames: list[_PacketFrame] | None = None,
    ) -> None:
        self.name = bag.name
        self.topic = topic
        self._bag = bag
        self._sensor = sensor
        self._labels = labels
        self._assembler = PacketAssembler(sensor)
        self._where = f"{bag.label} {topic}"
        self._order = _Monotonic(self._where)
        self._frames = self._index() if frames is None else frames
        if not self._frames:
            raise FormatError(f"{self._where}: no lidar packets")

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        sensor = self._sensor
        state = (self._bag.paths, self.topic, sensor.info.to_json_string(), sensor.origin, self._labels)
        return _reopen_packet_bag, (*state, self._frames)

    def _buffers(self, start_ns: int | None, stop_ns: int | None) -> Iterator[tuple[int, NDArray[np.uint8]]]:
        for _, stamp, raw in self._bag.raw_messages([self.topic], start_ns, stop_ns):
            yield stamp, np.asarray(self._bag.deserialize(raw, self.topic).buf, dtype=np.uint8)

    def _index(self) -> list[_PacketFrame]:
        frames: list[_PacketFrame] = []
        for stamp, buf in self._buffers(None, None):
            frame_id = self._assembler.frame_id(buf, self._where)
            if frames and frames[-1].frame_id == frame_id:
                last = frames[-1]
                frames[-1] = _PacketFrame(frame_id, last.first_ns, stamp, last.packets + 1)
            else:
                frames.append(_PacketFrame(frame_id, stamp, stamp, 1))
        return frames

    def __len__(self) -> int:
        return len(self._frames)

    def scan(self, index: int) -> Scan:
        frame = self._frames[index]
        where = f"{self._where} frame {index}"
        buffers = (
            buf
            for _, buf in self._buffers(frame.first_ns, frame.last_ns + 1)
            if self._assembler.frame_id(buf, where) == frame.frame_id
        )
        returns = self._assembler.assemble(buffers, where)
        scan = frame_to_scan(returns, scan_labels(self._labels, index, len(returns.points)), where)
        self._order.check(index, scan.time_s)
        return scan

    def describe(self) -> dict[str, object]:
        return {
            "kind": "ouster-packets-bag",
            "path": [str(p) for p in self._bag.paths],
            "topic": self.topic,
            "metadata": self._sensor.origin,
            "scans": len(self),
            "incomplete_frames": sum(
                1 for f in self._frames if f.packets < self._sensor.info.format.lidar_packets_per_frame()
            ),
            "sensor": self._sensor.describe(),
            "labels": None if self._labels is None else str(self._labels),
        }

    def close(self) -> None:
        self._bag.__exit__()


def _reopen_packet_bag(
    paths: list[Path],
    topic: str,
    meta_json: str,
    origin: str,
    labels: Path | None,
    frames: list[_PacketFrame],
) -> OusterPacketBagSource:
    bag = BagSource(paths).__enter__()
    return OusterPacketBagSource(bag, topic, SensorModel.from_json(meta_json, origin), labels, frames)


def open_ouster_bag(bag: BagSource, topic: str, options: SourceOptions) -> OusterPacketBagSource:
    """A raw ``ouster_ros`` source on the open ``bag``: packets of ``topic``; metadata from
    ``options.meta`` or the ``metadata`` topic beside it (``/ns/lidar_packets`` -> ``/ns/metadata``).

    Raises:
        InputError: no metadata; FormatError: packets that do not match it.
    """
    check_labels_folder(options.labels)
    if options.meta is not None:
        if not options.meta.is_file():
            raise InputError(f"{options.meta}: sensor metadata file not found")
        sensor = SensorModel.from_json(
            read_text(options.meta, "Ouster sensor metadata JSON"), str(options.meta)
        )
    else:
        meta_topic = topic.removesuffix("lidar_packets") + "metadata"
        known = {t.topic: t.msgtype for t in bag.topics()}
        message = bag.first_message(meta_topic) if known.get(meta_topic) == METADATA_TYPE else None
        if message is None:
            raise InputError(
                f"{bag.label}: no sensor metadata for {topic} (expected a {METADATA_TYPE} message on "
                f"{meta_topic}); name a metadata JSON file explicitly"
            )
        sensor = SensorModel.from_json(message.data, f"{bag.label} {meta_topic}")
    return OusterPacketBagSource(bag, topic, sensor, options.labels)
