"""ouster-sdk adapter: the only module importing ``ouster.sdk`` (an optional extra).

Turns Ouster recordings (pcap + metadata JSON, OSF) and raw lidar packets into
:class:`FrameReturns`: the returns of one frame with range > 0, in the *sensor frame* of the
Ouster documentation (x forward, y left, z up, origin at the sensor's base; the SDK's ``XYZLut``
without extrinsics), in row-major (beam, column) order of the staggered range image.

Only the public ``ouster.sdk.open_source`` / ``ouster.sdk.core`` API of ouster-sdk 1.x is used.
``ouster.sdk.bag`` is not: importing it patches ``rosbags.highlevel.AnyReader`` for ``.mcap``
files, so raw ``ouster_ros`` bags are read by converters/ros/bag.py and only their packet
buffers come here.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from occ_ingest.errors import DependencyError, FormatError, InputError
from occ_ingest.io.textio import read_text

INSTALL_HINT = "pip install 'occ-ingest[ouster]' (ouster-sdk>=1.0,<2)"
_COLUMN_VALID = 0x1  # bit 0 of a column's status: the column was received


_LOGGER_SET = False


def _core() -> Any:
    global _LOGGER_SET  # noqa: PLW0603 - the SDK's logger is process-wide; configure it once
    try:
        from ouster.sdk import core
    except ImportError as err:
        raise DependencyError(f"ouster-sdk is not installed ({err}); {INSTALL_HINT}") from err
    if not _LOGGER_SET:
        # The SDK logs warnings (e.g. "Incomplete chunk") to the console; library code never
        # prints, and what matters reaches the caller as an error from this module.
        core.init_logger("off")
        _LOGGER_SET = True
    return core


@dataclass(frozen=True, eq=False)
class FrameReturns:
    """The returns (range > 0) of one Ouster frame.

    Attributes:
        points: (N, 3) float32 metres, sensor frame.
        reflectivity: (N,) float32 calibrated reflectivity as the sensor reports it (0-255 in the
            8-bit profiles).
        column_time_ns: (N,) int64 sensor timestamp of each point's column, nanoseconds.
        frame_id: the sensor's frame counter.
        complete: every column of the frame was received.
    """

    points: NDArray[np.float32]
    reflectivity: NDArray[np.float32]
    column_time_ns: NDArray[np.int64]
    frame_id: int
    complete: bool


def parse_metadata(text: str, origin: str) -> Any:
    """The ``SensorInfo`` of metadata JSON (``origin`` names the file or topic in errors).

    Raises:
        FormatError: not JSON, or not Ouster sensor metadata.
    """
    core = _core()
    try:
        json.loads(text)
        return core.SensorInfo(text)
    except (ValueError, RuntimeError) as err:
        detail = " ".join(str(err).split())
        raise FormatError(f"{origin}: not valid Ouster sensor metadata ({detail})") from err


class SensorModel:
    """Sensor metadata (``SensorInfo``) with its XYZ look-up table."""

    def __init__(self, info: Any, origin: str) -> None:
        core = _core()
        self.info = info
        self.origin = origin
        self._lut = core.XYZLut(info, use_extrinsics=False)

    @classmethod
    def from_json(cls, text: str, origin: str) -> SensorModel:
        """Parse metadata JSON (``origin`` names the file or topic in errors)."""
        return cls(parse_metadata(text, origin), origin)

    @property
    def packet_size(self) -> int:
        """Bytes of one lidar packet of this sensor mode and UDP profile."""
        return int(_core().PacketFormat(self.info).lidar_packet_size)

    def summary(self) -> str:
        """``OS-1-128 122201000998 1024x10 RNG15_RFL8_NIR8``: what the metadata describes."""
        return (
            f"{self.info.prod_line} {self.info.sn} {self.info.config.lidar_mode} "
            f"{self.info.format.udp_profile_lidar}"
        )

    def describe(self) -> dict[str, object]:
        return {
            "product": str(self.info.prod_line),
            "serial": str(self.info.sn),
            "firmware": str(self.info.fw_rev),
            "lidar_mode": str(self.info.config.lidar_mode),
            "udp_profile_lidar": str(self.info.format.udp_profile_lidar),
            "timestamp_mode": str(self.info.config.timestamp_mode),
        }

    def returns(self, frame: Any) -> FrameReturns:
        """The returns of a ``LidarFrame`` (zero ranges and columns never received dropped)."""
        if "REFLECTIVITY" not in frame.fields:
            raise FormatError(
                f"{self.origin}: frames have no REFLECTIVITY field (fields: {', '.join(frame.fields)})"
            )
        valid_columns = (np.asarray(frame.status) & _COLUMN_VALID).astype(bool)
        keep = (np.asarray(frame.field("RANGE")) > 0) & valid_columns[np.newaxis, :]
        xyz = np.asarray(self._lut(frame))[keep]
        reflectivity = np.asarray(frame.field("REFLECTIVITY"))[keep]
        column_times = np.broadcast_to(np.asarray(frame.timestamp, dtype=np.int64), keep.shape)[keep]
        return FrameReturns(
            points=xyz.astype(np.float32),
            reflectivity=reflectivity.astype(np.float32),
            column_time_ns=column_times,
            frame_id=int(frame.frame_id),
            complete=bool(frame.complete()),
        )


class Recording:
    """An OSF file (or a pcap with its metadata JSON, indexed by the SDK) of one sensor, random
    access; occ-ingest reads pcaps through its own index (ouster.PcapRecording)."""

    def __init__(self, path: Path, meta: Path | None) -> None:
        _core()
        from ouster.sdk import SourceURLException, open_source

        kwargs: dict[str, Any] = {"index": True}
        if meta is not None:
            parse_metadata(read_text(meta, "Ouster sensor metadata JSON"), str(meta))  # clearer than the SDK
            kwargs["meta"] = [str(meta)]
        try:
            source = open_source(str(path), **kwargs)
        except (SourceURLException, RuntimeError, ValueError, OSError) as err:
            detail = " ".join(str(err).split())
            raise FormatError(f"{path}: ouster-sdk cannot open it ({detail})") from err
        infos = list(source.sensor_info)
        if not infos:
            raise FormatError(f"{path}: no sensor metadata in it (a truncated or incomplete recording?)")
        if len(infos) != 1:
            raise InputError(f"{path}: holds {len(infos)} sensors; only single-sensor recordings are read")
        self.path = path
        self._source = source
        self.sensor = SensorModel(infos[0], str(meta or path))

    def __len__(self) -> int:
        return len(self._source)

    def close(self) -> None:
        self._source.close()

    def returns(self, index: int) -> FrameReturns:
        frame_set = self._source[index]
        frames = [frame for frame in frame_set if frame is not None]
        if not frames:
            raise FormatError(f"{self.path}: frame {index} holds no lidar data")
        return self.sensor.returns(frames[0])


class PacketAssembler:
    """Batches raw lidar packet buffers (as ``ouster_ros`` records them) into frames."""

    def __init__(self, sensor: SensorModel) -> None:
        core = _core()
        self.sensor = sensor
        self._core = core
        self._format = core.PacketFormat(sensor.info)
        self._size = int(self._format.lidar_packet_size)

    def packet(self, buf: bytes | NDArray[np.uint8]) -> Any | None:
        """The ``LidarPacket`` of a buffer, or None when it is not one of this sensor's (another
        size, or ids that do not match the metadata): what the SDK's pcap reader skips."""
        data = np.frombuffer(buf, dtype=np.uint8) if isinstance(buf, bytes) else np.asarray(buf, np.uint8)
        if data.size != self._size:
            return None
        packet = self._core.LidarPacket(self._format)
        packet.buf[:] = data
        if packet.validate(self.sensor.info) != self._core.PacketValidationFailure.NONE:
            return None
        return packet

    def _packet(self, buf: bytes | NDArray[np.uint8], where: str) -> Any:
        data = np.frombuffer(buf, dtype=np.uint8) if isinstance(buf, bytes) else np.asarray(buf, np.uint8)
        # ouster_ros < 0.10 recorded one byte more than the packet.
        if data.size == self._size + 1:
            data = data[: self._size]
        if data.size != self._size:
            raise FormatError(
                f"{where}: a lidar packet of {data.size} bytes, but the metadata "
                f"({self.sensor.summary()}) expects {self._size}: metadata of another sensor mode?"
            )
        packet = self.packet(data)
        if packet is None:
            raise FormatError(
                f"{where}: lidar packets do not match the metadata ({self.sensor.summary()}, "
                f"init_id {self.sensor.info.init_id}): metadata of another sensor or session?"
            )
        return packet

    def packet_frame_id(self, packet: Any) -> int:
        """The frame counter of a ``LidarPacket``."""
        return int(self._format.frame_id(packet.buf))

    def frame_id(self, buf: bytes | NDArray[np.uint8], where: str) -> int:
        """The frame counter of one packet (checks its size and init_id against the metadata)."""
        return self.packet_frame_id(self._packet(buf, where))

    def assemble(self, buffers: Iterable[bytes | NDArray[np.uint8]], where: str) -> FrameReturns:
        """One frame from the packet buffers of that frame (missing columns stay invalid)."""
        return self.assemble_packets(self._packet(buf, where) for buf in buffers)

    def assemble_packets(self, packets: Iterable[Any]) -> FrameReturns:
        """One frame from the ``LidarPacket`` s of that frame (missing columns stay invalid)."""
        batcher = self._core.FrameBatcher(self.sensor.info)
        frame = self._core.LidarFrame(self.sensor.info)
        for packet in packets:
            batcher.batch(packet, frame)
        return self.sensor.returns(frame)
