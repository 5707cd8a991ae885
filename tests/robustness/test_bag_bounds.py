"""A damaged record length in a bag cannot make rosbags allocate what it claims: reads are bounded
by the file's size (converters/ros/bag.py), so the error comes at once with a small peak."""

from __future__ import annotations

import struct
import tracemalloc
from pathlib import Path

import pytest

from occ_ingest.converters.ros.bag import BagSource
from occ_ingest.errors import FormatError

BOUND = 64 * 2**20


def _write(path: Path, ros1: bool) -> Path:
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    msg = store.types["std_msgs/msg/String"](data="x" * 100)
    if ros1:
        from rosbags.rosbag1 import Writer

        with Writer(path) as writer:
            conn = writer.add_connection("/s", "std_msgs/msg/String", typestore=store)
            for i in range(20):
                writer.write(conn, i * 1000, store.serialize_ros1(msg, "std_msgs/msg/String"))
        return path
    from rosbags.rosbag2 import StoragePlugin, Writer

    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/s", "std_msgs/msg/String", typestore=store)
        for i in range(20):
            writer.write(conn, i * 1000, store.serialize_cdr(msg, "std_msgs/msg/String"))
    return next(path.glob("*.mcap"))


@pytest.mark.parametrize(
    ("kind", "offset", "claim"),
    [
        # ROS 1: the bag header record's header length, right after "#ROSBAG V2.0\n" (4 GiB - 16)
        ("ros1", 13, struct.pack("<I", 0xFFFFFFF0)),
        # MCAP: the header record's uint64 length, after the 8-byte magic and its opcode (1.5 GiB)
        ("mcap", 9, struct.pack("<Q", 0x5FFFFFF0)),
    ],
    ids=["ros1", "mcap"],
)
def test_a_damaged_record_length_is_not_allocated(
    tmp_path: Path, kind: str, offset: int, claim: bytes
) -> None:
    bag = _write(tmp_path / ("b.bag" if kind == "ros1" else "b"), ros1=kind == "ros1")
    data = bytearray(bag.read_bytes())
    data[offset : offset + len(claim)] = claim
    bag.write_bytes(bytes(data))
    tracemalloc.start()
    try:
        with pytest.raises(FormatError, match=str(bag)), BagSource([bag]) as source:
            for _ in source.raw_messages(["/s"]):
                pass
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < BOUND, peak


def _chunk_claims(data: bytes) -> list[int]:
    """Offsets of the uncompressed-size fields of an MCAP file's Chunk and ChunkIndex records."""
    claims, at = [], 8  # after the magic
    while at + 9 <= len(data) - 8:
        op, length = data[at], struct.unpack_from("<Q", data, at + 1)[0]
        body = at + 9
        if op == 0x06:  # Chunk: start, end times, then uncompressed_size
            claims.append(body + 16)
        elif op == 0x08:  # ChunkIndex: times, offset, length, index map, index length, codec, sizes
            index_map = struct.unpack_from("<I", data, body + 32)[0]
            codec_at = body + 36 + index_map + 8
            codec = struct.unpack_from("<I", data, codec_at)[0]
            claims.append(codec_at + 4 + codec + 8)
        at = body + length
    return claims


def _zstd_bag(tmp_path: Path) -> Path:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    msg = store.types["std_msgs/msg/String"](data="x" * 100)
    writer = Writer(tmp_path / "z", version=8, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        conn = writer.add_connection("/s", "std_msgs/msg/String", typestore=store)
        for i in range(20):
            writer.write(conn, i * 1000, store.serialize_cdr(msg, "std_msgs/msg/String"))
    return next((tmp_path / "z").glob("*.mcap"))


def _messages(bag: Path) -> int:
    with BagSource([bag]) as source:
        return sum(1 for _ in source.raw_messages(["/s"]))


@pytest.mark.parametrize("claim", [1 << 40, 200 * 2**20, None], ids=["1TiB", "200MiB", "a-little-more"])
def test_a_damaged_chunk_size_is_not_decompressed_to(tmp_path: Path, claim: int | None) -> None:
    """A zstd chunk's claimed uncompressed size (header and index) beyond what its compressed
    bytes can yield is refused before decompressing; one just above the truth stops the
    decompression one byte past it. Either way: one FormatError naming the bag, a small peak."""
    bag = _zstd_bag(tmp_path)
    assert _messages(bag) == 20
    data = bytearray(bag.read_bytes())
    offsets = _chunk_claims(bytes(data))
    assert len(offsets) == 2  # one chunk: its header and its index entry
    true_size = struct.unpack_from("<Q", data, offsets[0])[0]
    for offset in offsets:
        struct.pack_into("<Q", data, offset, true_size + 1000 if claim is None else claim)
    bag.write_bytes(bytes(data))
    tracemalloc.start()
    try:
        with pytest.raises(FormatError, match=str(bag)):
            _messages(bag)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < BOUND, peak


def test_a_zstd_bomb_stops_at_the_claimed_size() -> None:
    from rosbags.rosbag2 import storage_mcap

    from occ_ingest.converters.ros import bag as bag_module

    bag_module._bounded_chunks()
    compressor = storage_mcap.zstd.ZstdCompressor()
    zeros = bytes(1 << 24)
    bomb = b"".join(compressor.compress(zeros) for _ in range(16)) + compressor.flush()  # 256 MiB of zeros
    assert len(bomb) < 64 * 1024
    tracemalloc.start()
    try:
        out = storage_mcap.DECOMPRESSORS["zstd"](bomb, 1 << 20)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(out) == (1 << 20) + 1 and peak < 8 * 2**20  # rosbags then reports the size mismatch
    with pytest.raises(storage_mcap.ReaderError, match=r"claims 2147483648 bytes uncompressed"):
        storage_mcap.DECOMPRESSORS["zstd"](bomb, 1 << 31)
    assert (
        storage_mcap.DECOMPRESSORS["zstd"](storage_mcap.zstd.compress(b"abc" * 1000), 3000) == b"abc" * 1000
    )
    import lz4.frame  # type: ignore[import-untyped]

    assert storage_mcap.DECOMPRESSORS["lz4"](lz4.frame.compress(b"abc" * 1000), 3000) == b"abc" * 1000
    with pytest.raises(storage_mcap.ReaderError, match=r"damaged lz4 chunk"):
        storage_mcap.DECOMPRESSORS["lz4"](b"\x04\x22\x4d\x18" + bytes(20), 100)
