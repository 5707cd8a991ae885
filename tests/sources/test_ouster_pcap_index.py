"""occ-ingest's own pcap index: frames read from its offsets equal the SDK's sequential read, byte
for byte, also when the capture split each lidar packet into IP fragments; a process worker gets
the index with the source and never walks the file."""

from __future__ import annotations

import pickle
import struct
from pathlib import Path

import pytest

from occ_ingest.converters.lidar import ouster
from occ_ingest.converters.lidar._ouster_sdk import FrameReturns, SensorModel
from occ_ingest.converters.lidar.ouster import OusterRecordingSource, PcapRecording, open_ouster
from occ_ingest.converters.lidar.pcap import GLOBAL_HEADER_BYTES, check_records, udp_datagrams
from occ_ingest.errors import FormatError
from occ_ingest.execution.local import ProcessExecutor
from occ_ingest.scan_source import SourceOptions

from ..conftest import fixture_path
from .test_ouster import META, PCAP

MTU = 1500


@pytest.fixture(autouse=True)
def _sdk() -> None:
    pytest.importorskip("ouster.sdk", reason="ouster-sdk is not installed (the ouster extra)")


def sdk_sequential(path: Path, meta: Path) -> list[FrameReturns]:
    """Every frame as the SDK reads the pcap from start to end (no index)."""
    from ouster.sdk import open_source

    sensor = SensorModel.from_json(meta.read_text(), str(meta))
    source = open_source(str(path), meta=[str(meta)], index=False)
    try:
        return [sensor.returns(frame) for frame_set in source for frame in frame_set if frame is not None]
    finally:
        source.close()


def assert_same(ours: FrameReturns, sdk: FrameReturns) -> None:
    for name in ("points", "reflectivity", "column_time_ns"):
        a, b = getattr(ours, name), getattr(sdk, name)
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), name
    assert (ours.frame_id, ours.complete) == (sdk.frame_id, sdk.complete)


def fragmented(source: Path, out: Path) -> Path:
    """``source`` with every IPv4 packet longer than the MTU split into fragments (as a capture on
    a 1500-byte link records an Ouster lidar packet), the second fragment of each written first."""
    data = source.read_bytes()
    records, offset = [], GLOBAL_HEADER_BYTES
    while offset < len(data):
        seconds, fraction, included, _ = struct.unpack_from("<IIII", data, offset)
        records.append((seconds, fraction, data[offset + 16 : offset + 16 + included]))
        offset += 16 + included
    chunks = [data[:GLOBAL_HEADER_BYTES]]
    for seconds, fraction, frame in records:
        ethernet, ip = frame[:14], frame[14:]
        header = (ip[0] & 0x0F) * 4
        payload = ip[header:]
        if len(ip) <= MTU:
            pieces = [frame]
        else:
            step = (MTU - header) // 8 * 8
            pieces = []
            for at in range(0, len(payload), step):
                part = payload[at : at + step]
                more = 0x2000 if at + step < len(payload) else 0
                ip_header = bytearray(ip[:header])
                struct.pack_into("!H", ip_header, 2, header + len(part))
                struct.pack_into("!H", ip_header, 6, more | at // 8)
                pieces.append(ethernet + bytes(ip_header) + part)
            pieces[0], pieces[1] = pieces[1], pieces[0]
        for piece in pieces:
            chunks.append(struct.pack("<IIII", seconds, fraction, len(piece), len(piece)) + piece)
    out.write_bytes(b"".join(chunks))
    return out


@pytest.mark.parametrize("capture", ["whole", "fragmented"])
def test_frames_through_the_index_equal_the_sdks_sequential_read(tmp_path: Path, capture: str) -> None:
    pcap = fixture_path(PCAP) if capture == "whole" else fragmented(fixture_path(PCAP), tmp_path / "f.pcap")
    if capture == "fragmented":
        assert check_records(pcap) > 3 * check_records(fixture_path(PCAP))
    meta = fixture_path(META)
    sdk = sdk_sequential(pcap, meta)
    recording = PcapRecording(pcap, meta)
    assert len(recording) == len(sdk) == 3
    assert [f.packets for f in recording.frames] == [64, 64, 64]
    for index in (2, 0, 1):  # random access
        assert_same(recording.returns(index), sdk[index])


def test_udp_datagrams_of_the_fixture() -> None:
    datagrams = list(udp_datagrams(fixture_path(PCAP)))
    assert len(datagrams) == 222
    assert {(d.dst_port, len(d.payload)) for d in datagrams} == {(7502, 8448), (7503, 48)}
    assert (
        datagrams[0].start == GLOBAL_HEADER_BYTES and datagrams[-1].end == fixture_path(PCAP).stat().st_size
    )
    later = list(udp_datagrams(fixture_path(PCAP), datagrams[5].start, datagrams[7].start))
    assert [d.payload for d in later] == [d.payload for d in datagrams[5:7]]


def test_a_damaged_record_length_is_not_read(tmp_path: Path) -> None:
    data = bytearray(fixture_path(PCAP).read_bytes())
    struct.pack_into("<I", data, GLOBAL_HEADER_BYTES + 8, 0xFFFFFFF0)  # the first record claims 4 GiB
    (tmp_path / "bad.pcap").write_bytes(bytes(data))
    with pytest.raises(FormatError, match=r"bad.pcap: truncated: the file ends inside packet record 1"):
        open_ouster(tmp_path / "bad.pcap", SourceOptions(meta=fixture_path(META)))


def scan_in_a_worker(pickled_source: bytes) -> tuple[int, bytes]:
    """In a process worker: how often the pcap was walked to index it while the source was
    unpickled and scan 2 read, and scan 2's points."""
    walks = [0]
    index = PcapRecording._index

    def counted(self: PcapRecording) -> list[ouster._PcapFrame]:
        walks[0] += 1
        return index(self)

    PcapRecording._index = counted  # type: ignore[method-assign]
    try:
        source = pickle.loads(pickled_source)
        return walks[0], source.scan(2).points.tobytes()
    finally:
        PcapRecording._index = index  # type: ignore[method-assign]


def test_a_process_worker_does_not_index_again() -> None:
    source = open_ouster(fixture_path(PCAP), SourceOptions())
    assert isinstance(source, OusterRecordingSource)
    payload = pickle.dumps(source)
    executor = ProcessExecutor(1)
    try:
        ((walks, points),) = executor.map_ordered(scan_in_a_worker, [payload])
    finally:
        executor.close()
    assert walks == 0
    assert points == source.scan(2).points.tobytes()
    assert scan_in_a_worker(pickle.dumps(Unindexed(source.path, source.meta)))[0] == 1  # the control


class Unindexed:
    """Pickled as the source without its index (as sources were before): a copy walks the file."""

    def __init__(self, path: Path, meta: Path | None) -> None:
        self.path, self.meta = path, meta

    def __reduce__(self) -> tuple[type[OusterRecordingSource], tuple[Path, Path | None]]:
        return OusterRecordingSource, (self.path, self.meta)
