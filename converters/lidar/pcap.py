"""Classic pcap files (libpcap's format, not pcapng) read as the UDP datagrams they carry.

A pcap is a 24-byte global header (magic number: byte order and time resolution; link type) and
records, each a 16-byte header (seconds, fraction, captured length, original length) and the
captured bytes of one link-layer frame. Read here: Ethernet (with 802.1Q / 802.1ad VLAN tags),
Linux cooked captures (SLL, SLL2) and raw IP; IPv4 (fragments reassembled, as a capture on a link
with a 1500-byte MTU splits an Ouster lidar packet) and IPv6; UDP. Everything else (TCP, ARP, a
datagram cut short by the capture's snap length or missing a fragment) is skipped, as libpcap
readers skip it.

:func:`udp_datagrams` yields each datagram with the byte span of the records that carried it, so
a caller can index a recording once and later read a part of it from those offsets alone.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from occ_ingest.errors import FormatError

GLOBAL_HEADER_BYTES = 24
RECORD_HEADER_BYTES = 16
_MAGICS = {
    b"\xd4\xc3\xb2\xa1": "<",  # microseconds
    b"\x4d\x3c\xb2\xa1": "<",  # nanoseconds
    b"\xa1\xb2\xc3\xd4": ">",
    b"\xa1\xb2\x3c\x4d": ">",
}
_READ_CHUNK_BYTES = 1 << 20
_LINK_ETHERNET, _LINK_RAW, _LINK_SLL, _LINK_SLL2 = 1, 101, 113, 276
_ETHERTYPE_IPV4, _ETHERTYPE_IPV6 = 0x0800, 0x86DD
_VLAN_TAGS = (0x8100, 0x88A8, 0x9100)
_UDP = 17
_IPV6_FRAGMENT = 44
_MAX_PENDING_FRAGMENTS = 4096  # datagrams being reassembled at once (older ones were lost)


@dataclass(frozen=True)
class Datagram:
    """One UDP datagram of a pcap.

    Attributes:
        start: byte offset of the first record that carried it (its first fragment's).
        end: byte offset after the last record that carried it.
        dst_port: UDP destination port.
        payload: the UDP payload.
    """

    start: int
    end: int
    dst_port: int
    payload: bytes


def read_header(stream: BinaryIO, path: Path, any_link: bool = False) -> tuple[str, int]:
    """Byte order (``<`` / ``>``) and link type of the pcap open in ``stream`` (at its start).

    Raises:
        FormatError: not a classic pcap, or (unless ``any_link``) a link type not read here.
    """
    header = stream.read(GLOBAL_HEADER_BYTES)
    order = _MAGICS.get(header[:4])
    if order is None or len(header) < GLOBAL_HEADER_BYTES:
        raise FormatError(f"{path}: not a pcap file (expected the libpcap magic number; pcapng is not read)")
    link = struct.unpack_from(order + "I", header, 20)[0] & 0x0FFFFFFF
    if not any_link and link not in (_LINK_ETHERNET, _LINK_RAW, _LINK_SLL, _LINK_SLL2):
        raise FormatError(
            f"{path}: link type {link} is not read (expected Ethernet, Linux cooked capture or raw IP)"
        )
    return order, link


def records(
    stream: BinaryIO, path: Path, order: str, start: int, stop: int | None = None
) -> Iterator[tuple[int, int, memoryview]]:
    """``(offset, end, captured bytes)`` of each record from byte ``start`` (a record's start) to
    ``stop``, or to the end of the file (``None``: then a file that ends inside a record raises).

    Raises:
        FormatError: the walk to the end of the file found it cut inside a record (libpcap, and so
            the SDK, silently drops a last record cut short: a truncated copy would read as a
            shorter recording).
    """
    size = os.fstat(stream.fileno()).st_size
    header = struct.Struct(order + "IIII")
    buffer, base = b"", start  # file bytes [base, base + len(buffer))
    offset, count = start, 0
    while offset + RECORD_HEADER_BYTES <= (size if stop is None else stop):
        if offset + RECORD_HEADER_BYTES > base + len(buffer):
            stream.seek(offset)
            buffer, base = stream.read(_READ_CHUNK_BYTES), offset
        end = offset + RECORD_HEADER_BYTES + header.unpack_from(buffer, offset - base)[2]
        if end > size:  # a damaged length, or a cut file: never read what it claims
            break
        if end > base + len(buffer):  # the record runs past the buffer: read from its start
            stream.seek(offset)
            buffer, base = stream.read(max(_READ_CHUNK_BYTES, end - offset)), offset
        yield offset, end, memoryview(buffer)[offset - base + RECORD_HEADER_BYTES : end - base]
        offset, count = end, count + 1
    if stop is None and offset != size:
        raise FormatError(
            f"{path}: truncated: the file ends inside packet record {count + 1} "
            f"(byte {offset} of {size}); copy the recording again"
        )


def check_records(path: Path) -> int:
    """Walk the records of a classic pcap to its end; returns the record count.

    Raises:
        FormatError: not a classic pcap, or the file ends inside a record.
    """
    with path.open("rb") as stream:
        order, _ = read_header(stream, path, any_link=True)
        return sum(1 for _ in records(stream, path, order, GLOBAL_HEADER_BYTES))


def _network(link: int, frame: memoryview) -> tuple[int, memoryview] | None:
    """``(ethertype, network-layer bytes)`` of a link-layer frame."""
    if link == _LINK_ETHERNET:
        if len(frame) < 14:
            return None
        ethertype, at = int.from_bytes(frame[12:14], "big"), 14
        while ethertype in _VLAN_TAGS and len(frame) >= at + 4:
            ethertype, at = int.from_bytes(frame[at + 2 : at + 4], "big"), at + 4
        return ethertype, frame[at:]
    if link == _LINK_SLL:
        return (int.from_bytes(frame[14:16], "big"), frame[16:]) if len(frame) >= 16 else None
    if link == _LINK_SLL2:
        return (int.from_bytes(frame[0:2], "big"), frame[20:]) if len(frame) >= 20 else None
    version = frame[0] >> 4 if len(frame) else 0  # raw IP
    return (_ETHERTYPE_IPV4 if version == 4 else _ETHERTYPE_IPV6, frame)


@dataclass
class _Fragments:
    start: int
    end: int
    parts: dict[int, bytes]  # offset in the IP payload -> bytes
    total: int | None = None  # the IP payload's length, known from the last fragment


class _Reassembler:
    """IP payloads of UDP, their fragments put together."""

    def __init__(self) -> None:
        self._pending: dict[tuple[object, ...], _Fragments] = {}

    def payload(self, start: int, end: int, packet: memoryview) -> tuple[int, int, bytes] | None:
        """``(start, end, UDP segment)`` once the datagram of this IP packet is complete."""
        parsed = self._ip(packet)
        if parsed is None:
            return None
        key, offset, more, data = parsed
        if key is None:  # not a fragment
            return start, end, bytes(data)
        entry = self._pending.get(key)
        if entry is None:
            if len(self._pending) >= _MAX_PENDING_FRAGMENTS:
                self._pending.pop(next(iter(self._pending)))
            entry = self._pending[key] = _Fragments(start, end, {})
        entry.start, entry.end = min(entry.start, start), max(entry.end, end)
        entry.parts[offset] = bytes(data)
        if not more:
            entry.total = offset + len(data)
        if entry.total is None or sum(len(p) for p in entry.parts.values()) < entry.total:
            return None
        del self._pending[key]
        joined, at = bytearray(), 0
        for part_offset in sorted(entry.parts):
            if part_offset != at:  # overlapping or missing pieces: not a datagram to trust
                return None
            joined += entry.parts[part_offset]
            at += len(entry.parts[part_offset])
        return entry.start, entry.end, bytes(joined)

    @staticmethod
    def _ip(packet: memoryview) -> tuple[tuple[object, ...] | None, int, bool, memoryview] | None:
        """``(fragment key or None, offset, more fragments, payload)`` of an IPv4/IPv6 packet of UDP."""
        if len(packet) >= 20 and packet[0] >> 4 == 4:
            header = (packet[0] & 0x0F) * 4
            total = int.from_bytes(packet[2:4], "big")
            if packet[9] != _UDP or header < 20 or total < header or total > len(packet):
                return None
            flags = int.from_bytes(packet[6:8], "big")
            offset, more = (flags & 0x1FFF) * 8, bool(flags & 0x2000)
            data = packet[header:total]
            if offset == 0 and not more:
                return None, 0, False, data
            return (4, bytes(packet[12:20]), bytes(packet[4:6])), offset, more, data
        if len(packet) >= 40 and packet[0] >> 4 == 6:
            length = int.from_bytes(packet[4:6], "big")
            data = packet[40 : 40 + length]
            if len(data) < length:
                return None
            if packet[6] == _UDP:
                return None, 0, False, data
            if packet[6] == _IPV6_FRAGMENT and len(data) >= 8 and data[0] == _UDP:
                field = int.from_bytes(data[2:4], "big")
                key = (6, bytes(packet[8:40]), bytes(data[4:8]))
                return key, field & 0xFFF8, bool(field & 1), data[8:]
        return None


def udp_datagrams(path: Path, start: int | None = None, stop: int | None = None) -> Iterator[Datagram]:
    """The UDP datagrams of the pcap ``path`` whose records start in bytes [start, stop) (the
    whole file by default; ``start``: a record's offset, as :attr:`Datagram.start` gives it).

    Raises:
        FormatError: not a classic pcap, a link type not read here, or (reading to the end of the
            file) a file that ends inside a record.
    """
    with path.open("rb") as stream:
        order, link = read_header(stream, path)
        first = GLOBAL_HEADER_BYTES if start is None else start
        reassembler = _Reassembler()
        for offset, end, frame in records(stream, path, order, first, stop):
            network = _network(link, frame)
            if network is None or network[0] not in (_ETHERTYPE_IPV4, _ETHERTYPE_IPV6):
                continue
            datagram = reassembler.payload(offset, end, network[1])
            if datagram is None or len(datagram[2]) < 8:
                continue
            begin, finish, segment = datagram
            length = int.from_bytes(segment[4:6], "big")
            if length < 8 or length > len(segment):
                continue  # cut short by the capture's snap length
            yield Datagram(begin, finish, int.from_bytes(segment[2:4], "big"), segment[8:length])
