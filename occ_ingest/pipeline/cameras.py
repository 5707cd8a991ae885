"""Cameras in the LiDAR pipeline: each output frame paired with a camera frame, its grid built in
the LiDAR frame at the camera's stamp, the images and calibration the networks read.

- :class:`CameraConfig`: the options (``voxelize --camera ...``).
- :class:`CameraRig`: the camera(s) of a run, opened and calibrated by a converter
  (``occ_ingest.converters.stereo.rig``): their frames' stamps, the output images of a frame (undistorted or
  rectified, ``image_2`` and for a stereo pair ``image_3``), and the ``calib.txt`` (``P2 = [K | 0]``:
  ``Tr`` maps the LiDAR frame into image_2's own camera, the baseline only in ``P3``).
- :func:`pair_frames` (pure): the nearest camera frame of each output frame within the tolerance,
  frames without one skipped with the reason; clocks apart are an error.
- :func:`pose_at` (pure): the LiDAR pose at the camera's stamp, interpolated on SE(3) between scan
  poses (:func:`occ_ingest.kernel.se3.interpolate_poses`).
- :func:`grid_rotation` and :class:`GridFrameSource`: ``--grid-frame camera``, the grid's x axis
  along the camera's optical axis projected onto the LiDAR's horizontal plane.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from occ_ingest.calib.kitti import KittiCalib
from occ_ingest.errors import ConfigError, InputError
from occ_ingest.kernel.se3 import interpolate_poses, poses_along
from occ_ingest.scan_source import HasPoses, HasTimes, HasTrajectory, NamesScans, Scan, ScanSource, Trajectory

F64 = NDArray[np.float64]
GridFrame = Literal["lidar", "camera"]
GRID_FRAMES = ("lidar", "camera")
CLOCKS_APART_S = 1.0  # a median camera-LiDAR offset above this: the clocks disagree
OFF_AXIS_WARNING_DEG = 45.0


@dataclass(frozen=True, kw_only=True)
class CameraConfig:
    """Camera options of a voxelization (the CLI's names in parentheses).

    Attributes:
        cameras: image topics or folder names (``--camera``): the first becomes ``image_2``, a second
            one ``image_3`` (a stereo pair); empty: the recording's only camera (or left/right pair);
            ``("none",)``: no camera.
        max_offset_s: largest camera-LiDAR offset a frame is paired across (``--max-camera-offset``);
            None: half the camera's period.
        calib: calibration file overriding the recording's (``--calib``, any ``calib convert`` format).
        tf_lidar_frame, tf_camera_frame: TF frames of the LiDAR and of image_2's camera
            (``--tf-lidar-frame`` / ``--tf-camera-frame``); None: the messages' ``header.frame_id``.
        grid_frame: ``lidar`` (the grid along the LiDAR's x axis, SemanticKITTI's convention) or
            ``camera`` (x along the camera's optical axis on the LiDAR's horizontal plane, z up).
        kitti_size: resize uniformly to KITTI's focal length and cut a 1220 x 370 window
            (``--kitti-size``, as ``bag2kitti``).
    """

    cameras: tuple[str, ...] = ()
    max_offset_s: float | None = None
    calib: Path | None = None
    tf_lidar_frame: str | None = None
    tf_camera_frame: str | None = None
    grid_frame: GridFrame = "lidar"
    kitti_size: bool = False

    def __post_init__(self) -> None:
        if len(self.cameras) > 2:
            raise ConfigError(f"camera takes one or two streams (a stereo pair), got {len(self.cameras)}")
        if self.max_offset_s is not None and not (
            math.isfinite(self.max_offset_s) and self.max_offset_s >= 0
        ):
            raise ConfigError(f"max_camera_offset must be a duration >= 0 s, got {self.max_offset_s}")
        if self.grid_frame not in GRID_FRAMES:
            raise ConfigError(f"grid_frame must be lidar or camera, got {self.grid_frame!r}")


@dataclass(eq=False)
class CameraRig:
    """The camera(s) of a run, calibrated (built by ``occ_ingest.converters.stereo.rig.build_rig``).

    Attributes:
        names: the streams of image_2 (and image_3).
        stamps_ns: (F,) int64 capture stamp of each rig frame (image_2's; a stereo pair's frames are
            paired left/right first), increasing, on the scans' clock.
        load: rig frame k -> its output images ([image_2] or [image_2, image_3]), uint8.
        origin: rig frame k -> the message or file it comes from, for messages.
        calib: ``P0 = P2 = [K | 0]`` of image_2, ``P1 = P3`` (``P3[0, 3] = -fx B`` for a pair), ``Tr``
            LiDAR -> image_2's camera (the LiDAR's own frame; :func:`in_grid_frame` moves it).
        sections: what the manifest records (streams, geometry, where Tr comes from).
    """

    names: tuple[str, ...]
    stamps_ns: NDArray[np.int64]
    load: Callable[[int], list[NDArray[np.uint8]]]
    origin: Callable[[int], str]
    calib: KittiCalib
    sections: dict[str, Any] = field(default_factory=dict)

    @property
    def image_folders(self) -> tuple[str, ...]:
        return ("image_2", "image_3")[: len(self.names)]

    def period_s(self) -> float:
        """Median time between consecutive frames (seconds; inf for a single frame)."""
        if len(self.stamps_ns) < 2:
            return math.inf
        return float(np.median(np.diff(self.stamps_ns))) * 1e-9


@dataclass(frozen=True)
class FramePairing:
    """Output frames paired with rig frames.

    Attributes:
        camera_of: output frame -> rig frame index.
        offsets_s: output frame -> camera stamp - LiDAR stamp of the frame (seconds).
        skipped: (output frame, reason) of the frames without a camera frame in tolerance.
        max_offset_s: the tolerance used.
        median_offset_s: median offset of the paired frames (0 when none).
    """

    camera_of: dict[int, int]
    offsets_s: dict[int, float]
    skipped: list[tuple[int, str]]
    max_offset_s: float
    median_offset_s: float


def pair_frames(
    frame_stamps_ns: dict[int, int],
    camera_stamps_ns: NDArray[np.int64],
    max_offset_s: float | None,
    *,
    stride_period_s: float | None = None,
    where: str = "camera",
) -> FramePairing:
    """Pair every output frame (LiDAR stamp, ns) with its nearest camera frame within the tolerance.

    ``max_offset_s`` None: half the camera's median period. A camera frame serves one output frame
    at most (the nearest one); a frame without a camera frame in tolerance is skipped, never given
    a neighbour's image. ``stride_period_s``: time between output frames; a camera slower than that
    is an error.

    Raises:
        InputError: no camera frame, camera slower than the output frames, or clocks apart (median
            nearest offset over :data:`CLOCKS_APART_S`).
    """
    stamps = np.asarray(camera_stamps_ns, np.int64)
    if stamps.size == 0:
        raise InputError(f"{where}: no camera frames")
    period = float(np.median(np.diff(stamps))) * 1e-9 if stamps.size > 1 else math.inf
    if stride_period_s is not None and stamps.size > 1 and period > stride_period_s * 1.5:
        raise InputError(
            f"{where}: camera rate {1 / period:.2f} Hz is below the output frame rate "
            f"{1 / stride_period_s:.2f} Hz (one frame every {stride_period_s:.3f} s): most frames would "
            "have no image; raise --stride"
        )
    tolerance = period / 2 if max_offset_s is None else max_offset_s
    frames = sorted(frame_stamps_ns)
    lidar = np.asarray([frame_stamps_ns[f] for f in frames], np.int64)
    nearest = np.clip(np.searchsorted(stamps, lidar), 1, max(len(stamps) - 1, 1))
    left = np.maximum(nearest - 1, 0)
    right = np.minimum(nearest, len(stamps) - 1)
    pick = np.where(np.abs(stamps[left] - lidar) <= np.abs(stamps[right] - lidar), left, right)
    offsets = (stamps[pick] - lidar) * 1e-9
    if frames and float(np.median(np.abs(offsets))) > CLOCKS_APART_S:
        raise InputError(
            f"{where}: camera and LiDAR clocks are apart: the median offset between an output frame and "
            f"its nearest camera frame is {float(np.median(offsets)):+.3f} s (over {CLOCKS_APART_S:g} s); "
            "are the camera stamps on another clock (e.g. not header.stamp of the same host)?"
        )
    camera_of: dict[int, int] = {}
    offsets_s: dict[int, float] = {}
    skipped: list[tuple[int, str]] = []
    claimed: dict[int, int] = {}  # rig frame -> output frame holding it
    for frame, k, offset in zip(frames, pick.tolist(), offsets.tolist(), strict=True):
        if abs(offset) > tolerance + 1e-9:
            skipped.append(
                (frame, f"no camera frame within {tolerance * 1e3:.1f} ms (nearest {offset * 1e3:+.1f} ms)")
            )
            continue
        if k in claimed:  # two output frames nearest to one camera frame: the nearer keeps it
            other = claimed[k]
            if abs(offsets_s[other]) <= abs(offset):
                skipped.append(
                    (frame, f"its nearest camera frame ({offset * 1e3:+.1f} ms) belongs to frame {other}")
                )
                continue
            del camera_of[other], offsets_s[other]
            skipped.append((other, f"its nearest camera frame belongs to frame {frame}"))
        claimed[k] = frame
        camera_of[frame] = k
        offsets_s[frame] = offset
    skipped.sort()
    paired = list(offsets_s.values())
    return FramePairing(
        camera_of=camera_of,
        offsets_s=offsets_s,
        skipped=skipped,
        max_offset_s=tolerance,
        median_offset_s=float(np.median(paired)) if paired else 0.0,
    )


def pose_at(scan_stamps_ns: NDArray[np.int64], poses: F64, frame: int, stamp_ns: int) -> F64:
    """``T_world_lidar`` (4, 4) at ``stamp_ns``: interpolated on SE(3) between the poses of scan
    ``frame`` and its neighbour on the stamp's side (held at the first / last scan)."""
    n = len(poses)
    neighbour = frame + 1 if stamp_ns >= scan_stamps_ns[frame] else frame - 1
    if not 0 <= neighbour < n or scan_stamps_ns[neighbour] == scan_stamps_ns[frame]:
        return np.asarray(poses[frame], np.float64).copy()
    pair = sorted((frame, neighbour))
    knots = np.asarray([scan_stamps_ns[i] for i in pair], np.int64)
    out: F64 = interpolate_poses(knots, poses[pair], np.asarray([stamp_ns], np.int64))[0]
    return out


def grid_rotation(T_cam_lidar: F64) -> tuple[F64, float]:
    """``T_grid_lidar`` (4, 4) of ``--grid-frame camera`` (a rotation about the LiDAR's z axis:
    grid x = the camera's optical axis projected onto the LiDAR's xy plane, z up, origin at the
    LiDAR) and the camera's yaw in the LiDAR frame (degrees, 0 = along the LiDAR's x axis).

    Raises:
        InputError: the camera looks straight up or down (no horizontal direction).
    """
    axis = np.linalg.inv(np.asarray(T_cam_lidar, np.float64))[:3, 2]  # optical z in the LiDAR frame
    if math.hypot(axis[0], axis[1]) < 1e-6:
        raise InputError(
            "the camera looks straight up or down: no horizontal direction for --grid-frame camera"
        )
    yaw = math.atan2(axis[1], axis[0])
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, s], [-s, c]]  # rotate by -yaw: the optical axis onto +x
    return T, math.degrees(yaw)


def camera_yaw_deg(T_cam_lidar: F64) -> float:
    """The camera's optical axis yaw in the frame ``T_cam_lidar`` maps from (degrees)."""
    return grid_rotation(T_cam_lidar)[1]


def in_grid_frame(calib: KittiCalib, T_grid_lidar: F64) -> KittiCalib:
    """The calibration with ``Tr`` mapping the grid frame (``T_grid_lidar``) into the camera."""
    return KittiCalib(
        projections=calib.projections,
        T_cam_lidar=calib.T_cam_lidar @ np.linalg.inv(T_grid_lidar),
        extra=calib.extra,
    )


@dataclass(frozen=True)
class GridFrameSource:
    """A source whose scans (and recorded poses) are expressed in the grid frame
    ``T_grid_lidar`` (:func:`grid_rotation`) instead of the LiDAR's own frame: every later stage
    (gates, odometry, aggregation) then works as for a LiDAR mounted along the grid's x axis."""

    inner: ScanSource
    T_grid_lidar: F64

    @property
    def name(self) -> str:
        return self.inner.name

    def __len__(self) -> int:
        return len(self.inner)

    def scan(self, index: int) -> Scan:
        scan = self.inner.scan(index)
        R = self.T_grid_lidar[:3, :3].astype(np.float32)
        return Scan(
            points=scan.points @ R.T,
            intensity=scan.intensity,
            labels=scan.labels,
            time_s=scan.time_s,
            point_times=scan.point_times,
        )

    def scan_origin(self, index: int) -> str:
        inner = self.inner
        return inner.scan_origin(index) if isinstance(inner, NamesScans) else f"{inner.name} scan {index}"

    def poses(self) -> F64 | None:
        recorded = self.inner.poses() if isinstance(self.inner, HasPoses) else None
        if recorded is None:
            return None
        G = self.T_grid_lidar
        out: F64 = G @ recorded @ np.linalg.inv(G)
        return out

    def poses_origin(self) -> str:
        return self.inner.poses_origin() if isinstance(self.inner, HasPoses) else self.inner.name

    def trajectory(self, *, required: bool = False) -> Trajectory | None:
        if not isinstance(self.inner, HasTrajectory):
            return None
        recorded = self.inner.trajectory(required=required)
        if recorded is None:
            return None
        T_fixed_grid = recorded.T_fixed_lidar @ np.linalg.inv(self.T_grid_lidar)
        return dataclasses.replace(recorded, T_fixed_lidar=T_fixed_grid)

    def times(self) -> F64 | None:
        return self.inner.times() if isinstance(self.inner, HasTimes) else None

    def describe(self) -> dict[str, object]:
        return {**self.inner.describe(), "grid_frame": "camera", "T_grid_lidar": self.T_grid_lidar}


def scan_stamps_ns(source: ScanSource, indices: Sequence[int], deskewed: bool) -> dict[int, int]:
    """The stamp (ns) of each scan's pose: its last point when kiss-icp deskewed it (the instant
    of the pose), else its start ``time_s``."""
    times = source.times() if isinstance(source, HasTimes) and not deskewed else None
    if times is not None:
        return {index: round(float(times[index]) * 1e9) for index in indices}
    out = {}
    for index in indices:
        scan = source.scan(index)
        end = (
            float(np.max(scan.point_times))
            if deskewed and scan.point_times is not None and len(scan)
            else 0.0
        )
        out[index] = round((scan.time_s + end) * 1e9)
    return out


class CameraRun:
    """The camera side of one sequence's conversion (``SequenceRun(cameras=...)``).

    Before the poses: :attr:`calib` (``Tr`` in the grid frame) and :meth:`grid_source` (the scans
    in the grid frame). After them, :meth:`prepare` pairs the output frames with camera frames,
    interpolates the pose of each grid at its camera's stamp and decodes every paired image once
    (a corrupt one fails the run before anything is written). Then :meth:`write_images` writes a
    frame's ``image_2`` (+ ``image_3``) and :meth:`sections` says what the manifest records.
    """

    def __init__(self, rig: CameraRig, config: CameraConfig) -> None:
        self.rig, self.config = rig, config
        self.T_grid_lidar = np.eye(4)
        self.notes: list[str] = []
        yaw = camera_yaw_deg(rig.calib.T_cam_lidar)
        if config.grid_frame == "camera":
            self.T_grid_lidar, yaw = grid_rotation(rig.calib.T_cam_lidar)
            self.notes.append(
                f"grid frame: x along the camera's optical axis ({yaw:+.1f} deg from the LiDAR's x)"
            )
        elif abs(yaw) > OFF_AXIS_WARNING_DEG:
            self.notes.append(
                f"warning: the camera looks {abs(yaw):.0f} deg away from the grid's x axis (the LiDAR's), so "
                "most of the 51.2 m grid lies outside the image; --grid-frame camera lays the grid along it"
            )
        self.calib = in_grid_frame(rig.calib, self.T_grid_lidar)
        self.pairing: FramePairing | None = None
        self.anchors: dict[int, F64] = {}
        self.stamps_ns: dict[int, int] = {}  # frame -> camera stamp
        self.scan_stamps_ns: NDArray[np.int64] = np.zeros(0, np.int64)

    def grid_source(self, source: ScanSource) -> ScanSource:
        """``source`` with its scans in the grid frame (itself for ``--grid-frame lidar``)."""
        if self.config.grid_frame == "lidar":
            return source
        return GridFrameSource(source, self.T_grid_lidar)

    def prepare(
        self,
        source: ScanSource,
        poses: F64,
        frames: Sequence[int],
        deskewed: bool,
        stride: int,
        progress: Callable[[int, int], None] | None = None,
        *,
        pose_stamps_ns: NDArray[np.int64] | None = None,
        frame_stamps_ns: Mapping[int, int] | None = None,
        trajectory: tuple[NDArray[np.int64], F64] | None = None,
    ) -> None:
        """Pair ``frames`` with camera frames, interpolate their grids' poses, check the images.
        ``deskewed``: kiss-icp deskewed the scans (each pose is at its scan's last point);
        ``pose_stamps_ns``: the instant of each scan's pose when the poses say it (a recorded
        trajectory's), else :func:`scan_stamps_ns`; ``frame_stamps_ns``: the LiDAR instant each
        output frame is paired at, when it is not its pose's (a sweep's middle); ``trajectory``:
        (knots (K,), ``T_world_lidar`` (K, 4, 4)) the grids' poses are interpolated on instead of
        the scan poses (a recorded trajectory, beyond the last scan too).

        Raises:
            InputError: see :func:`pair_frames`; an image that cannot be decoded.
        """
        if pose_stamps_ns is not None:
            stamps = {i: int(pose_stamps_ns[i]) for i in range(len(poses))}
        else:
            stamps = scan_stamps_ns(source, range(len(poses)), deskewed)
        self.scan_stamps_ns = np.asarray([stamps[i] for i in range(len(poses))], np.int64)
        scan_period = float(np.median(np.diff(self.scan_stamps_ns))) * 1e-9 if len(poses) > 1 else None
        pairing = pair_frames(
            {f: stamps[f] if frame_stamps_ns is None else frame_stamps_ns[f] for f in frames},
            self.rig.stamps_ns,
            self.config.max_offset_s,
            stride_period_s=None if scan_period is None else scan_period * stride,
            where=" + ".join(self.rig.names),
        )
        if not pairing.camera_of:
            raise InputError(
                f"{' + '.join(self.rig.names)}: no output frame has a camera frame within "
                f"{pairing.max_offset_s * 1e3:.1f} ms ({pairing.skipped[0][1] if pairing.skipped else ''})"
            )
        for done, (frame, k) in enumerate(sorted(pairing.camera_of.items())):
            self.rig.load(k)  # decoded once before anything is written: a corrupt image fails here
            stamp = int(self.rig.stamps_ns[k])
            self.stamps_ns[frame] = stamp
            if trajectory is None:
                self.anchors[frame] = pose_at(self.scan_stamps_ns, poses, frame, stamp)
            else:
                self.anchors[frame] = poses_along(*trajectory, np.asarray([stamp], np.int64))[0]
            if progress is not None:
                progress(done + 1, len(pairing.camera_of))
        self.pairing = pairing
        if pairing.skipped:
            listed = "; ".join(f"{frame}: {reason}" for frame, reason in pairing.skipped[:10])
            more = (
                f"; ... ({len(pairing.skipped)} in all, see manifest.json)"
                if len(pairing.skipped) > 10
                else ""
            )
            self.notes.append(f"{len(pairing.skipped)} frames skipped without an image: {listed}{more}")

    def write_images(self, seq_dir: Path, frame: int, force: bool) -> bytes | None:
        """Write ``image_2/NNNNNN.png`` (+ ``image_3``) of output ``frame`` unless they exist;
        return image_2's PNG bytes (None for a frame without a camera frame)."""
        from occ_ingest.io import atomic
        from occ_ingest.io.imagecodec import encode_png

        assert self.pairing is not None, "prepare() first"
        k = self.pairing.camera_of.get(frame)
        if k is None:
            return None
        targets = [seq_dir / folder / f"{frame:06d}.png" for folder in self.rig.image_folders]
        if not force and all(t.exists() for t in targets):
            return targets[0].read_bytes()
        encoded = [encode_png(image) for image in self.rig.load(k)]
        for target, data in zip(targets, encoded, strict=True):
            atomic.write_bytes(target, data)
        return encoded[0]

    def times_s(self, scan_times_rows: int) -> F64:
        """times.txt: per scan row the camera stamp of a paired frame, else the scan's stamp,
        seconds from row 0."""
        rows = self.scan_stamps_ns[:scan_times_rows].copy()
        for frame, stamp in self.stamps_ns.items():
            rows[frame] = stamp
        out: F64 = (rows - rows[0]) * 1e-9
        return out

    def poses(self, poses: F64) -> F64:
        """poses (grid frame): a paired frame's row is the pose of its grid (the camera's instant)."""
        out = np.array(poses, np.float64, copy=True)
        for frame, anchor in self.anchors.items():
            out[frame] = anchor
        return out

    def frame_fields(self, frame: int) -> dict[str, Any]:
        """``camera_stamp_ns`` and ``camera_offset_s`` of a written frame (manifest ``frames``)."""
        assert self.pairing is not None
        return {
            "camera_stamp_ns": self.stamps_ns[frame],
            "camera_offset_s": round(self.pairing.offsets_s[frame], 9),
        }

    def digest_inputs(self) -> dict[str, Any]:
        """What a resumed run must share (config and streams)."""
        return {"config": self.config, "streams": self.rig.sections.get("streams"), "names": self.rig.names}

    def sections(self) -> dict[str, Any]:
        """The manifest's ``cameras`` section."""
        assert self.pairing is not None
        return {
            **self.rig.sections,
            "image_folders": dict(zip(self.rig.image_folders, self.rig.names, strict=True)),
            "grid_frame": self.config.grid_frame,
            "T_grid_lidar": self.T_grid_lidar,
            "max_camera_offset_s": self.pairing.max_offset_s,
            "median_camera_offset_s": self.pairing.median_offset_s,
            "frames_skipped_no_camera": [{"frame": f, "reason": r} for f, r in self.pairing.skipped],
        }
