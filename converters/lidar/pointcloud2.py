"""``sensor_msgs/PointCloud2`` topics of ROS 1 / ROS 2 / MCAP bags as a
:class:`~occ_ingest.scan_source.ScanSource`, and :func:`open_rosbag_lidar`, which picks a
PointCloud2 topic or a raw ``ouster_ros`` packet topic by the bag's topic types.

A cloud is decoded without per-point Python: a numpy structured dtype is built from its ``fields``
(names, offsets, datatypes), ``point_step`` and ``is_bigendian`` and laid over ``data`` with the
strides ``(row_step, point_step)``, so organised (height > 1, padded rows) and unorganised clouds
read the same way.

Conventions of the returned :class:`Scan`:

- ``points``: x, y, z as float32 in the cloud's own frame (``header.frame_id``). Rows with
  x = y = z = 0 are dropped (the no-return encoding of ouster_ros organised clouds); NaN rows are
  kept for the pipeline to count and drop (velodyne/hesai organised clouds write NaN).
- ``intensity``: ``reflectivity`` / 255 when the cloud has that field (ouster_ros: the calibrated
  reflectivity STU uses), else ``intensity`` / 255 (velodyne, hesai, robosense, livox: 0-255),
  else zeros.
- per-point times: the first of these fields that the cloud has, taken relative to
  ``header.stamp`` unless absolute. Integer types count nanoseconds, floating types seconds.

  ====================  ==================  =================================================
  field                 written by          meaning
  ====================  ==================  =================================================
  ``t``                 ouster_ros          uint32 ns after the stamp (the first column)
  ``offset_time``       livox CustomMsg     uint32 ns after the stamp (the timebase)
                        converters
  ``time``              velodyne_pointcloud float32 s after the stamp; negative by default,
                                            the stamp being the *last* packet's time
  ``timestamp``         hesai, rslidar_sdk  float64 absolute s (livox_ros_driver2: float64
                                            absolute ns: values above 1e12 are read as ns)
  ====================  ==================  =================================================

  ``time_s`` is the time of the earliest point (the stamp when there is no time field) and
  ``point_times`` are seconds after it.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from occ_ingest.converters.lidar.ouster import (
    PACKET_TYPE,
    OusterPacketBagSource,
    check_labels_folder,
    open_ouster_bag,
    packet_topics,
    scan_labels,
)
from occ_ingest.converters.ros.bag import BagSource, header_stamp_ns, list_topics
from occ_ingest.errors import CalibrationError, FormatError, InputError
from occ_ingest.scan_source import ClosingSource, Scan, SourceOptions, Trajectory

POINTCLOUD2_TYPE = "sensor_msgs/msg/PointCloud2"
# sensor_msgs/PointField datatypes INT8 .. FLOAT64.
DATATYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
# Per-point time fields by preference, and whether they are absolute (else after header.stamp).
TIME_FIELDS = (("t", False), ("offset_time", False), ("time", False), ("timestamp", True))
_ABSOLUTE_NS_ABOVE = 1e12  # an absolute float time this large is ns (1e12 s is 31,700 years)


def cloud_dtype(
    fields: list[Any], point_step: int, is_bigendian: bool, names: list[str], where: str
) -> np.dtype:
    """Structured dtype of one point holding the ``names`` fields (each must exist).

    Raises:
        FormatError: a datatype that is not a PointField type, or a field outside ``point_step``.
    """
    by_name = {f.name: f for f in fields}
    order = ">" if is_bigendian else "<"
    formats, offsets = [], []
    for name in names:
        field = by_name[name]
        code = DATATYPES.get(int(field.datatype))
        if code is None:
            raise FormatError(
                f"{where}: field {name!r} has datatype {field.datatype}, not a PointField type "
                "(1-8: INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64)"
            )
        dtype = np.dtype(order + code)
        if int(field.offset) + dtype.itemsize > point_step:
            raise FormatError(
                f"{where}: field {name!r} at offset {field.offset} does not fit in point_step {point_step}"
            )
        formats.append(dtype)
        offsets.append(int(field.offset))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})


def _time_field(fields: dict[str, Any]) -> tuple[str, bool] | None:
    for name, absolute in TIME_FIELDS:
        if name in fields:
            return name, absolute
    return None


def _relative_seconds(values: NDArray[Any], absolute: bool, stamp_ns: int) -> NDArray[np.float64]:
    """Per-point times in seconds after ``stamp_ns`` (see the module's table)."""
    if np.issubdtype(values.dtype, np.integer):
        ns = values.astype(np.int64)
        return ((ns - stamp_ns) if absolute else ns).astype(np.float64) * 1e-9
    seconds = values.astype(np.float64)
    if not absolute:
        return seconds
    if seconds.size and float(np.nanmax(np.abs(seconds))) > _ABSOLUTE_NS_ABOVE:
        return (seconds - stamp_ns) * 1e-9
    return seconds - stamp_ns * 1e-9


def decode_cloud(msg: Any, where: str, labels: Path | None = None, index: int = 0) -> Scan:
    """A :class:`Scan` from one deserialized PointCloud2 (``labels``: folder of NNNNNN.label files).

    Raises:
        FormatError: no x/y/z, an unreadable datatype, a buffer shorter than its layout, an empty
        cloud, or non-finite per-point times.
    """
    fields = {f.name: f for f in msg.fields}
    if not {"x", "y", "z"} <= fields.keys():
        raise FormatError(
            f"{where}: PointCloud2 without x/y/z fields (fields: {', '.join(fields) or 'none'})"
        )
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    if height * width == 0:
        raise FormatError(f"{where}: empty cloud ({height} x {width} points)")
    intensity_name = next((n for n in ("reflectivity", "intensity") if n in fields), None)
    time = _time_field(fields)
    names = ["x", "y", "z"] + [n for n in (intensity_name, time and time[0]) if n]
    dtype = cloud_dtype(list(msg.fields), point_step, bool(msg.is_bigendian), names, where)
    data = np.asarray(msg.data, dtype=np.uint8)
    needed = (height - 1) * row_step + width * point_step
    if row_step < width * point_step or data.size < needed:
        raise FormatError(
            f"{where}: data holds {data.size} bytes, the layout needs {needed} "
            f"({height} rows of {row_step} bytes, {width} points of {point_step} bytes)"
        )
    cloud = np.ndarray(shape=(height, width), dtype=dtype, buffer=data, strides=(row_step, point_step))
    # Per-column work on contiguous copies: reductions along the rows of an (N, 3) array are slow.
    x, y, z = (cloud[axis].astype(np.float32).reshape(-1) for axis in "xyz")
    keep = (x != 0) | (y != 0) | (z != 0)
    count = int(np.count_nonzero(keep))
    if count == 0:
        raise FormatError(f"{where}: empty cloud (every point is at the origin)")
    points = np.empty((count, 3), dtype=np.float32)
    for axis, values in enumerate((x, y, z)):
        points[:, axis] = values[keep]
    if intensity_name is None:
        intensity = np.zeros(count, dtype=np.float32)
    else:
        raw_intensity = cloud[intensity_name].reshape(-1)[keep]
        intensity = (raw_intensity.astype(np.float64) / 255.0).astype(np.float32)
    stamp_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    time_s, point_times = stamp_ns * 1e-9, None
    if time is not None:
        relative = _relative_seconds(cloud[time[0]].reshape(-1)[keep], time[1], stamp_ns)
        finite_points = np.isfinite(points[:, 0]) & np.isfinite(points[:, 1]) & np.isfinite(points[:, 2])
        finite_times = relative[finite_points]
        if not np.all(np.isfinite(finite_times)):
            raise FormatError(f"{where}: per-point time field {time[0]!r} holds non-finite values")
        start = float(finite_times.min()) if finite_times.size else 0.0
        # NaN points carry whatever time the driver left in them: 0 keeps every offset >= 0.
        time_s, point_times = time_s + start, np.where(finite_points, relative - start, 0.0)
    return Scan(
        points=points,
        intensity=intensity,
        labels=scan_labels(labels, index, count),
        time_s=time_s,
        point_times=point_times,
    )


@dataclass(frozen=True)
class _Message:
    bag_ns: int
    rank: int  # messages of the topic before this one with the same bag time
    stamp_ns: int


class PointCloud2BagSource(ClosingSource):
    """One PointCloud2 topic of an open bag; one message is one scan.

    Nothing is read when opened (the count is the bag's); reading in order streams the topic, and
    every message read is remembered (bag time, header stamp) so that going back seeks by bag time.
    A header stamp earlier than the one before raises when that message is first reached. Pickled
    as the bag's paths and the messages seen: an unpickled copy (a process worker) reopens the bag.
    """

    def __init__(
        self,
        bag: BagSource,
        topic: str,
        count: int,
        labels: Path | None = None,
        seen: list[_Message] | None = None,
        tf_frames: tuple[str | None, str | None] = (None, None),
    ) -> None:
        self.name = bag.name
        self.topic = topic
        self._bag = bag
        self._labels = labels
        self._tf_frames = (
            tf_frames  # (LiDAR frame, fixed frame) named by the user (--tf-lidar-frame, --pose-frame)
        )
        self._trajectory: Trajectory | None = None
        self._where = f"{bag.label} {topic}"
        self._count = count
        self._seen: list[_Message] = [] if seen is None else seen
        self._cursor: Generator[tuple[str, int, bytes], None, None] | None = None
        self._next = 0  # index of the message the cursor yields next
        if count == 0:
            raise InputError(f"{self._where}: topic has no messages")

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        state = (self._bag.paths, self.topic, self._count, self._labels, list(self._seen), self._tf_frames)
        return _reopen_cloud_bag, state

    def __len__(self) -> int:
        return self._count

    def _seek(self, index: int) -> None:
        """Place the cursor on message ``index``, or on the last one seen when it lies beyond."""
        if not self._seen:
            self._cursor, self._next = self._bag.raw_messages([self.topic]), 0
            return
        self._next = min(index, len(self._seen) - 1)
        target = self._seen[self._next]
        self._cursor = self._bag.raw_messages([self.topic], target.bag_ns, None)
        for _ in range(target.rank):
            next(self._cursor)

    def _remember(self, index: int, bag_ns: int, raw: bytes) -> None:
        stamp = header_stamp_ns(raw, self._bag.is_ros1)
        previous = self._seen[-1] if self._seen else None
        if previous is not None and stamp < previous.stamp_ns:
            raise FormatError(
                f"{self._where}: timestamps go backwards: message {index} is stamped "
                f"{stamp * 1e-9:.6f} s, before message {index - 1} ({previous.stamp_ns * 1e-9:.6f} s)"
            )
        rank = previous.rank + 1 if previous is not None and previous.bag_ns == bag_ns else 0
        self._seen.append(_Message(bag_ns, rank, stamp))

    def _raw(self, index: int) -> bytes:
        if self._cursor is None or self._next > index or (self._next < index < len(self._seen)):
            self._seek(index)
        assert self._cursor is not None
        while True:
            try:
                _, bag_ns, raw = next(self._cursor)
            except StopIteration:
                raise FormatError(
                    f"{self._where}: the bag holds {self._next} messages, its index says {self._count}"
                ) from None
            if self._next == len(self._seen):
                self._remember(self._next, bag_ns, raw)
            self._next += 1
            if self._next > index:
                return raw

    def scan(self, index: int) -> Scan:
        if not 0 <= index < len(self):
            raise IndexError(f"scan {index} out of range 0..{len(self) - 1}")
        msg = self._bag.deserialize(self._raw(index), self.topic)
        return decode_cloud(msg, f"{self._where} message {index}", self._labels, index)

    def describe(self) -> dict[str, object]:
        named = dict(zip(("tf_lidar_frame", "pose_frame"), self._tf_frames, strict=True))
        return {
            "kind": "pointcloud2-bag",
            "path": [str(p) for p in self._bag.paths],
            "topic": self.topic,
            "scans": len(self),
            "labels": None if self._labels is None else str(self._labels),
            **{key: value for key, value in named.items() if value is not None},
        }

    def trajectory(self, *, required: bool = False) -> Trajectory | None:
        """The LiDAR's trajectory in the bag's TF (:func:`occ_ingest.converters.ros.tf.lidar_trajectory`:
        the LiDAR frame is ``header.frame_id`` unless named, the fixed frame odom, map or world unless
        named), at the messages' ``header.stamp``; read once.

        Raises:
            CalibrationError: a named frame missing, or ``required`` and no trajectory (the TF tree
                is listed).
        """
        if self._trajectory is None:
            self._trajectory = self._read_trajectory(required)
        return self._trajectory

    def _read_trajectory(self, required: bool) -> Trajectory | None:
        from occ_ingest.converters.ros.camera import lidar_frame_id, read_tf, tf_tree
        from occ_ingest.converters.ros.tf import LIDAR_FIXED_FRAMES, lidar_trajectory

        named_lidar, named_fixed = self._tf_frames
        lidar_frame = named_lidar or lidar_frame_id(self._bag, self.topic) or ""
        buffer = read_tf(self._bag)
        if not buffer.frames() and not (required or named_lidar or named_fixed):
            return None  # no TF at all: nothing else to read
        messages = self._bag.raw_messages([self.topic])
        try:
            stamps = [header_stamp_ns(raw, self._bag.is_ros1) for _, _, raw in messages]
        finally:
            messages.close()
        tree = tf_tree(buffer)
        try:
            found = lidar_trajectory(
                buffer, lidar_frame, stamps, named_fixed, lidar_named=named_lidar is not None, tree=tree
            )
        except CalibrationError as err:
            raise CalibrationError(f"{self._where}: {err}") from err
        if found is None and required:
            raise CalibrationError(
                f"{self._where}: no TF path from {' / '.join(LIDAR_FIXED_FRAMES)} to the LiDAR frame "
                f"{lidar_frame!r} through /tf (name them with --pose-frame / --tf-lidar-frame); "
                f"TF tree: {tree}"
            )
        return found

    def close(self) -> None:
        if self._cursor is not None:  # finish rosbags' reading generator while its reader is open
            self._cursor.close()
            self._cursor = None
        self._bag.__exit__()


def _reopen_cloud_bag(
    paths: list[Path],
    topic: str,
    count: int,
    labels: Path | None,
    seen: list[_Message],
    tf_frames: tuple[str | None, str | None],
) -> PointCloud2BagSource:
    return PointCloud2BagSource(BagSource(paths).__enter__(), topic, count, labels, seen, tf_frames)


def open_rosbag_lidar(path: Path, options: SourceOptions) -> PointCloud2BagSource | OusterPacketBagSource:
    """Open the LiDAR topic of a bag: ROS 1 ``.bag`` (a folder of them: a split bag), ROS 2 folder,
    ``.db3`` or ``.mcap``. The topic is ``options.topic`` or the only ``sensor_msgs/PointCloud2`` /
    ``ouster_ros`` ``lidar_packets`` topic; raw packets need ouster-sdk (``options.meta`` or the
    bag's ``metadata`` topic).

    Raises:
        InputError: no or several candidate topics (listed with types and counts), a topic that is
        not a candidate; FormatError: see :func:`decode_cloud` and the Ouster source.
    """
    bag = BagSource([Path(path)]).__enter__()
    try:
        check_labels_folder(options.labels)
        topics = bag.topics()
        candidates = [t for t in topics if t.msgtype == POINTCLOUD2_TYPE] + packet_topics(topics)
        if options.topic is not None:
            chosen = [t for t in candidates if t.topic == options.topic]
            if not chosen:
                raise InputError(
                    f"{bag.label}: {options.topic!r} is not a {POINTCLOUD2_TYPE} or ouster_ros "
                    f"lidar_packets topic; topics found: {list_topics(topics)}"
                )
        elif not candidates:
            raise InputError(
                f"{bag.label}: no point-cloud topic ({POINTCLOUD2_TYPE} or ouster_ros lidar_packets); "
                f"topics found: {list_topics(topics)}"
            )
        elif len(candidates) > 1:
            raise InputError(
                f"{bag.label}: several point-cloud topics, choose one as the topic: {list_topics(candidates)}"
            )
        else:
            chosen = candidates
        topic = chosen[0]
        if topic.msgtype == PACKET_TYPE:
            return open_ouster_bag(bag, topic.topic, options)
        tf_frames = (options.tf_lidar_frame, options.pose_frame)
        return PointCloud2BagSource(bag, topic.topic, topic.count, options.labels, tf_frames=tf_frames)
    except BaseException:
        bag.__exit__()
        raise
