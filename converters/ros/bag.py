"""ROS bag input (the only module importing rosbags): ROS 1 ``.bag`` (split bags), ROS 2 folders,
bare ``.db3`` and ``.mcap`` files, read through ``rosbags.highlevel.AnyReader``, streaming.

Also finds the stereo topics of a recording (ZED wrapper names of ROS 1, ROS 2 < 5.1 and >= 5.1,
and generic ``left``/``right`` names) and raises one clear error listing the image topics, types
and message counts when no (or more than one) pair matches.
"""

from __future__ import annotations

import functools
import io
import os
import re
from collections.abc import Generator, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path, PosixPath
from typing import Any

import numpy as np

from occ_ingest.errors import FormatError, InputError

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
_HEADER_STAMP_OFFSET = 4  # ROS 1: after the uint32 seq; CDR: after the 4-byte encapsulation header


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag: name, message type (ROS 2 style) and message count."""

    topic: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class StereoTopics:
    """The topics a stereo conversion reads (``None`` when absent)."""

    left: str
    right: str
    left_info: str | None = None
    right_info: str | None = None
    depth: str | None = None
    odometry: str | None = None


def _bag_errors() -> tuple[type[BaseException], ...]:
    """What rosbags and its storage back ends raise on a damaged bag: reader errors of each bag
    format, SQLite (``sqlite3`` or ``apsw``, by rosbags version) for ``.db3``, and the low-level
    errors of a record whose bytes were overwritten."""
    import sqlite3
    import struct

    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Ros1ReaderError
    from rosbags.rosbag2 import ReaderError as Ros2ReaderError

    errors: list[type[BaseException]] = [
        AnyReaderError,
        Ros1ReaderError,
        Ros2ReaderError,
        sqlite3.Error,
        struct.error,
        OSError,
        ValueError,  # UnicodeDecodeError of a damaged string too
        TypeError,  # a damaged .db3 row whose data is NULL
        OverflowError,  # a damaged .mcap record length
        MemoryError,  # ... or one claiming gigabytes
        KeyError,
        IndexError,
        AssertionError,
        EOFError,
    ]
    try:
        import apsw

        errors.append(apsw.Error)
    except ImportError:
        pass
    return tuple(errors)


def _detail(err: BaseException) -> str:
    return " ".join(str(err).split())[:200] or type(err).__name__


class _BoundedReader(io.BufferedReader):
    """A bag file whose ``read(n)`` never asks for more than the bytes left in it.

    rosbags reads a record by its claimed length (``read(n)``, and ``BufferedReader.read``
    allocates ``n`` bytes before reading): a damaged length field of a few bytes would allocate up
    to 4 GiB before rosbags sees the short read and raises its own error. Capped at the file's
    size, the read comes back short at once and rosbags raises that error without the allocation.
    """

    def __init__(self, path: Path) -> None:
        super().__init__(io.FileIO(path, "rb"))
        self._size = os.fstat(self.fileno()).st_size

    def read(self, size: int | None = -1, /) -> bytes:
        if size is not None and size > 0:
            size = min(size, max(self._size - self.tell(), 0))
        return super().read(size)


class _BoundedPath(PosixPath):  # Path itself cannot be subclassed in 3.11 (fcntl: Linux only anyway)
    """A bag path whose binary ``open`` is a :class:`_BoundedReader` (rosbags opens its files with
    ``path.open("rb")`` and keeps the path objects it is given, and the children of a ROS 2 bag
    folder are of the same class)."""

    def open(
        self,
        mode: str = "r",
        buffering: int = -1,
        encoding: str | None = None,
        errors: str | None = None,
        newline: str | None = None,
    ) -> Any:
        if mode == "rb":
            return _BoundedReader(self)
        return super().open(mode, buffering, encoding, errors, newline)


MAX_CHUNK_BYTES = 1 << 30  # what one MCAP chunk may hold uncompressed (one message of a few hundred MB fits)
# The most each codec's format can make of n compressed bytes: an LZ4 sequence grows by at most
# 255 bytes per input byte; a zstd block (at most 128 KiB out) can be a 4-byte RLE block.
_CODEC_RATIOS = {"lz4": 256, "zstd": 32768}
_CODEC_SLACK_BYTES = 1 << 17  # frame headers, one block


def _at_most(new_decompressor: Any, data: bytes, limit: int) -> bytes:
    """The frames of ``data`` decompressed, stopping at ``limit`` bytes of output."""
    out = bytearray()
    view = memoryview(data)
    while view.nbytes and len(out) < limit:
        decompressor = new_decompressor()
        out += decompressor.decompress(view, max_length=limit - len(out))
        if not decompressor.eof:  # the limit reached, or the data cut short
            break
        view = memoryview(decompressor.unused_data or b"")
    return bytes(out)


@functools.cache
def _bounded_chunks() -> None:
    """Make rosbags decompress an MCAP chunk without trusting its claimed uncompressed size.

    rosbags decompresses a chunk whole and only then compares the result with the size its header
    claims: a damaged chunk (or a decompression bomb) can make it allocate far more than the file
    holds. Here the claim must be one the compressed bytes can yield (the codec's largest ratio,
    and at most :data:`MAX_CHUNK_BYTES`), and decompression stops one byte past it (rosbags then
    raises its size mismatch). Valid chunks decompress to the same bytes. Idempotent; rosbags
    versions without ``DECOMPRESSORS`` are left as they are.
    """
    try:
        import lz4.frame  # rosbags' own dependency, as zstd is
        from rosbags.rosbag2 import ReaderError, storage_mcap
    except ImportError:
        return
    table = getattr(storage_mcap, "DECOMPRESSORS", None)
    if not isinstance(table, dict):
        return
    makers: dict[str, Any] = {"lz4": lz4.frame.LZ4FrameDecompressor}
    zstd = getattr(storage_mcap, "zstd", None)
    if zstd is not None:
        makers["zstd"] = zstd.ZstdDecompressor

    def bounded(codec: str) -> Any:
        def decompress(data: bytes, size: int) -> bytes:
            limit = min(_CODEC_RATIOS[codec] * len(data) + _CODEC_SLACK_BYTES, MAX_CHUNK_BYTES)
            if size > limit:
                raise ReaderError(
                    f"a {codec} chunk of {len(data)} bytes claims {size} bytes uncompressed "
                    f"(at most {limit} can come from it): a damaged chunk header"
                )
            try:
                return _at_most(makers[codec], data, size + 1)
            except Exception as err:  # the codec's own error on damaged data
                raise ReaderError(f"a damaged {codec} chunk ({_detail(err)})") from err

        return decompress

    storage_mcap.DECOMPRESSORS = {**table, **{codec: bounded(codec) for codec in makers}}


def _expand_paths(paths: Sequence[Path]) -> list[Path]:
    if not paths:
        raise InputError("no bag given")
    out: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise InputError(f"{path}: bag not found")
        if path.is_dir() and not (path / "metadata.yaml").exists():
            bags = sorted(path.glob("*.bag"))
            if not bags:
                raise InputError(f"{path}: folder has neither a ROS 2 metadata.yaml nor ROS 1 .bag files")
            out.extend(bags)
            continue
        if path.is_file() and path.suffix not in (".bag", ".db3", ".mcap"):
            raise InputError(f"{path}: expected a ROS 1 .bag, a ROS 2 bag folder, a .db3 or a .mcap file")
        out.append(path)
    kinds = {p.suffix == ".bag" for p in out}
    if len(kinds) > 1:
        raise InputError("cannot mix ROS 1 .bag files and ROS 2 bags: " + ", ".join(map(str, out)))
    return out


class BagSource:
    """An open recording. Use as a context manager::

    with BagSource([Path("run.bag")]) as bag:
        topics = bag.find_stereo_topics()
        for topic, t_ns, msg in bag.messages([topics.left, topics.right]):
            ...
    """

    def __init__(self, paths: Sequence[Path]) -> None:
        self.paths = _expand_paths(paths)
        self._reader: Any = None
        self._msgtypes: dict[str, str] = {}
        self.label = ", ".join(str(p) for p in self.paths)

    def __enter__(self) -> BagSource:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        # ROS 1 bags always carry their message definitions: building the noetic store (~0.1 s)
        # is only needed for ROS 2 bags, which may lack them.
        is_ros1 = all(p.suffix == ".bag" for p in self.paths)
        store = None if is_ros1 else get_typestore(Stores.ROS2_HUMBLE)
        _bounded_chunks()
        try:
            reader = AnyReader([_BoundedPath(p) for p in self.paths], default_typestore=store)
            reader.open()
        except _bag_errors() as err:
            raise FormatError(
                f"{self.label}: cannot read the bag ({_detail(err)}); truncated or unindexed bags must be "
                "repaired first (ROS 1: rosbag reindex; ROS 2: ros2 bag reindex)"
            ) from err
        self._reader = reader
        self._msgtypes = {c.topic: c.msgtype for c in reader.connections}
        return self

    def __exit__(self, *exc: object) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    @property
    def reader(self) -> Any:
        if self._reader is None:
            raise RuntimeError("BagSource is not open")
        return self._reader

    @property
    def name(self) -> str:
        """Short name of the recording: a bag file's stem, a ROS 2 bag folder's name, or the folder
        of a split bag."""
        if len(self.paths) > 1:
            return self.paths[0].parent.name
        path = self.paths[0]
        return path.stem if path.is_file() else path.name

    @property
    def is_ros1(self) -> bool:
        return not self.reader.is2

    @property
    def start_time_ns(self) -> int:
        return int(self.reader.start_time)

    def topics(self) -> list[TopicSummary]:
        """All topics with type and message count, sorted by name."""
        return sorted(
            (
                TopicSummary(name, info.msgtype or "?", int(info.msgcount))
                for name, info in self.reader.topics.items()
            ),
            key=lambda t: t.topic,
        )

    def topic_type(self, topic: str) -> str:
        for summary in self.topics():
            if summary.topic == topic:
                return summary.msgtype
        raise InputError(f"{self.label}: topic {topic!r} not found; {describe_topics(self.topics())}")

    def messages(self, topics: Sequence[str]) -> Iterator[tuple[str, int, Any]]:
        """Stream ``(topic, bag_time_ns, message)`` of ``topics`` in bag-time order.

        Raises:
            FormatError: the bag is corrupt or truncated part-way.
        """
        for topic, timestamp, raw in self.raw_messages(topics):
            yield topic, timestamp, self.deserialize(raw, topic)

    def raw_messages(
        self, topics: Sequence[str], start_ns: int | None = None, stop_ns: int | None = None
    ) -> Generator[tuple[str, int, bytes], None, None]:
        """Stream ``(topic, bag_time_ns, serialized message)`` with ``start_ns <= bag time < stop_ns``.

        The bytes are ROS 1 serialization or CDR (ROS 2), as :attr:`is_ros1` says.

        Raises:
            FormatError: the bag is corrupt or truncated part-way.
        """
        wanted = set(topics)
        connections = [c for c in self.reader.connections if c.topic in wanted]
        # Resolved before reading: a generator finalized at interpreter exit must not import.
        bag_errors = _bag_errors()
        try:
            for connection, timestamp, raw in self.reader.messages(
                connections=connections, start=start_ns, stop=stop_ns
            ):
                yield connection.topic, int(timestamp), raw
        except bag_errors as err:
            raise FormatError(
                f"{self.label}: bag is corrupt or truncated while reading ({_detail(err)})"
            ) from err

    def deserialize(self, raw: bytes, topic: str) -> Any:
        """The message object of one serialized message of ``topic``."""
        try:
            return self.reader.deserialize(raw, self._msgtypes[topic])
        except _bag_errors() as err:
            raise FormatError(f"{self.label}: a {topic} message cannot be decoded ({_detail(err)})") from err

    def first_message(self, topic: str) -> Any | None:
        """The first message of ``topic`` (None when it has none)."""
        for _, _, msg in self.messages([topic]):
            return msg
        return None

    def find_stereo_topics(
        self, left: str | None = None, right: str | None = None, depth: str | None = None
    ) -> StereoTopics:
        """Discover (or check the given) stereo topics; see :func:`find_stereo_topics`."""
        return find_stereo_topics(self.topics(), left=left, right=right, depth=depth, source=self.label)


def header_stamp_ns(raw: bytes, is_ros1: bool) -> int:
    """``header.stamp`` of a serialized stamped message, without deserializing it."""
    order = "<" if is_ros1 or raw[1] == 1 else ">"  # CDR encapsulation 0x0001: little-endian
    sec, nanosec = np.frombuffer(raw, dtype=order + "u4", count=2, offset=_HEADER_STAMP_OFFSET)
    return int(sec) * 1_000_000_000 + int(nanosec)


def describe_topics(topics: Sequence[TopicSummary]) -> str:
    """One-line listing of image topics (or, when there are none, of all topics)."""
    images = [t for t in topics if t.msgtype in IMAGE_TYPES]
    if images:
        return f"image topics found: {list_topics(images)}"
    return f"no image topics; topics found: {list_topics(topics)}"


def list_topics(topics: Sequence[TopicSummary]) -> str:
    """``/a (type, N msgs); /b (...)``, or ``none``."""
    return "; ".join(f"{t.topic} ({t.msgtype}, {t.count} msgs)" for t in topics) or "none"


# Ordered by preference: rectified colour first, then raw, then gray; compressed last.
_ZED_PAIRS = (
    ("left/image_rect_color", "right/image_rect_color"),
    ("left/color/rect/image", "right/color/rect/image"),
    ("left_raw/image_raw_color", "right_raw/image_raw_color"),
    ("left/color/raw/image", "right/color/raw/image"),
    ("left/image_rect_gray", "right/image_rect_gray"),
    ("left_gray/image_rect_gray", "right_gray/image_rect_gray"),
    ("left/gray/rect/image", "right/gray/rect/image"),
    ("left_raw/image_raw_gray", "right_raw/image_raw_gray"),
    ("left/gray/raw/image", "right/gray/raw/image"),
)


def _swap_side(topic: str) -> str | None:
    """The right-hand twin of a left topic name (``left`` -> ``right`` as a path word), if any."""
    swapped, count = re.subn(r"(?<![A-Za-z])left(?![a-z])", "right", topic)
    if count == 0:
        swapped, count = re.subn(r"(?<![A-Za-z])Left(?![a-z])", "Right", topic)
    return swapped if count else None


def camera_info_topic(image_topic: str, topics: Sequence[TopicSummary]) -> str | None:
    """The CameraInfo topic belonging to an image topic (image_transport sibling ``camera_info``)."""
    infos = {t.topic for t in topics if t.msgtype == CAMERA_INFO_TYPE}
    base = image_topic.removesuffix("/compressed").removesuffix("/compressedDepth")
    candidates = [
        base + "/camera_info",
        base.rsplit("/", 1)[0] + "/camera_info",
        base.rsplit("/", 2)[0] + "/camera_info",
    ]
    for candidate in candidates:
        if candidate in infos:
            return candidate
    return None


def find_stereo_topics(
    topics: Sequence[TopicSummary],
    *,
    left: str | None = None,
    right: str | None = None,
    depth: str | None = None,
    source: str = "bag",
) -> StereoTopics:
    """Pick the left/right image topics (plus camera_info, depth and odometry siblings).

    ``left``/``right`` override the search (both or neither; ``right`` is derived from ``left`` by
    swapping the word left). ``depth`` is a depth image topic or ``None`` (a ZED depth topic in the
    same namespace is reported but only used when asked for).

    Raises:
        InputError: no or several candidate pairs, or given topics missing / not images.
    """
    by_name = {t.topic: t for t in topics}
    images = {t.topic for t in topics if t.msgtype in IMAGE_TYPES}
    if left is not None or right is not None:
        if left is None:
            raise InputError("--right needs --left too")
        right = right or _swap_side(left)
        for name in (left, right):
            if name is None or name not in images:
                raise InputError(
                    f"{source}: {name!r} is not an image topic of the bag; {describe_topics(topics)}"
                )
        assert right is not None
        pairs: list[tuple[str, str]] = [(left, right)]
    else:
        pairs = _candidate_pairs(images)
        if len(pairs) != 1:
            what = "no stereo image pair found" if not pairs else "several stereo pairs match"
            listed = "" if not pairs else " (candidates: " + ", ".join(f"{a} + {b}" for a, b in pairs) + ")"
            raise InputError(f"{source}: {what}{listed}; pass --left and --right; {describe_topics(topics)}")
    left_topic, right_topic = pairs[0]
    if depth is not None and (depth not in by_name or by_name[depth].msgtype not in IMAGE_TYPES):
        raise InputError(f"{source}: depth topic {depth!r} is not an image topic; {describe_topics(topics)}")
    odometry = [t.topic for t in topics if t.msgtype == ODOMETRY_TYPE]
    return StereoTopics(
        left=left_topic,
        right=right_topic,
        left_info=camera_info_topic(left_topic, topics),
        right_info=camera_info_topic(right_topic, topics),
        depth=depth,
        odometry=odometry[0] if len(odometry) == 1 else None,
    )


def _candidate_pairs(images: set[str]) -> list[tuple[str, str]]:
    """Stereo pairs among image topics: ZED names first (best kind only), else generic left/right."""
    raw_only = {t for t in images if not t.endswith(("/compressed", "/compressedDepth"))}
    for pool in (raw_only, images):
        for left_suffix, right_suffix in _ZED_PAIRS:
            found = []
            for topic in sorted(pool):
                for tail in ("", "/compressed"):
                    if topic.endswith("/" + left_suffix + tail):
                        twin = topic[: -len(left_suffix + tail)] + right_suffix + tail
                        if twin in pool:
                            found.append((topic, twin))
            if found:
                return found
        generic: list[tuple[str, str]] = []
        for topic in sorted(pool):
            other = _swap_side(topic)
            if other is not None and other != topic and other in pool and "depth" not in topic.lower():
                generic.append((topic, other))
        if generic:
            return generic
    return []
