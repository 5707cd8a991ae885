"""Camera poses from a recording's TF tree: time-stamped transforms (``/tf``) and constant ones
(``/tf_static``), interpolated at image stamps (translation linearly, rotation by slerp).

A transform ``parent -> child`` is ``T_parent_child`` (4, 4), mapping points in ``child`` to
``parent``, metres; stamps are integer nanoseconds. Dynamic samples are stored compactly (one
int64 stamp and 12 float64 per sample, ~100 bytes), so a long bag's TF fits in a few tens of MB.
"""

from __future__ import annotations

from array import array
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from occ_ingest.errors import CalibrationError
from occ_ingest.kernel.se3 import interpolate_poses
from occ_ingest.scan_source import Trajectory

F64 = NDArray[np.float64]
FIXED_FRAMES = ("odom", "map")  # default fixed frames, in order of preference
LIDAR_FIXED_FRAMES = ("odom", "map", "world")  # those a LiDAR trajectory is looked for in
SWEEP_MARGIN_NS = 200_000_000  # trajectory samples kept beyond the first / last scan stamp (2 sweeps)
COVER_TOLERANCE_NS = 50_000_000  # query stamps may lie this far outside the samples (held constant)


def kitti_camera_poses(T_fixed_cam: F64, T_rect_cam: F64) -> F64:
    """KITTI poses (N, 4, 4) of the rectified camera 0 relative to its first pose, from the raw left
    camera's poses ``T_fixed_cam`` (N, 4, 4) in a fixed frame and ``T_rect_cam`` (raw left camera ->
    rectified camera 0)."""
    T_fixed_rect = np.asarray(T_fixed_cam, np.float64) @ np.linalg.inv(np.asarray(T_rect_cam, np.float64))
    first_inv = np.linalg.inv(T_fixed_rect[0])
    out: F64 = np.einsum("ij,njk->nik", first_inv, T_fixed_rect)
    return out


class TfBuffer:
    """The TF tree of a recording: static edges plus time-stamped samples of dynamic edges."""

    def __init__(self) -> None:
        self.static: dict[tuple[str, str], F64] = {}
        self._stamps: dict[tuple[str, str], array[int]] = {}
        self._values: dict[tuple[str, str], array[float]] = {}

    def add_static(self, parent: str, child: str, T_parent_child: F64) -> None:
        self.static[(parent.lstrip("/"), child.lstrip("/"))] = np.asarray(T_parent_child, np.float64)

    def add(self, stamp_ns: int, parent: str, child: str, T_parent_child: F64) -> None:
        """One sample of a dynamic edge."""
        key = (parent.lstrip("/"), child.lstrip("/"))
        if key not in self._stamps:
            self._stamps[key] = array("q")
            self._values[key] = array("d")
        self._stamps[key].append(int(stamp_ns))
        self._values[key].extend(np.asarray(T_parent_child, np.float64)[:3, :4].reshape(12).tolist())

    def add_message(self, msg: Any, *, static: bool, source: str) -> None:
        """Add every transform of a rosbags ``TFMessage`` (``header.stamp`` per transform)."""
        from occ_ingest.calib.ros import transforms_from_msg

        for item, tf in zip(msg.transforms, transforms_from_msg(msg, source), strict=True):
            if static:
                self.add_static(tf.parent, tf.child, tf.T_parent_child)
            else:
                stamp_ns = int(item.header.stamp.sec) * 1_000_000_000 + int(item.header.stamp.nanosec)
                self.add(stamp_ns, tf.parent, tf.child, tf.T_parent_child)

    @property
    def dynamic_edges(self) -> list[tuple[str, str]]:
        return sorted(self._stamps)

    def frames(self) -> set[str]:
        return {f for edge in [*self.static, *self._stamps] for f in edge}

    def samples(self, parent: str, child: str) -> tuple[NDArray[np.int64], F64]:
        """(stamps (K,), poses (K, 4, 4)) of a dynamic edge, sorted by stamp, repeated stamps dropped
        (the last sample of a stamp wins)."""
        key = (parent, child)
        stamps = np.frombuffer(self._stamps[key], dtype=np.int64).copy()
        values = np.frombuffer(self._values[key], dtype=np.float64).reshape(-1, 3, 4)
        order = np.argsort(stamps, kind="stable")
        stamps, values = stamps[order], values[order]
        keep = np.append(stamps[1:] != stamps[:-1], True)
        poses = np.tile(np.eye(4), (int(keep.sum()), 1, 1))
        poses[:, :3, :] = values[keep]
        return stamps[keep], poses

    def path(self, target: str, source: str) -> list[tuple[str, str, bool]]:
        """Edges ``(parent, child, forward)`` from ``target`` to ``source``: their product (forward
        edges as ``T_parent_child``, backward ones inverted) is ``T_target_source``.

        Raises:
            CalibrationError: no path (message lists the known frames).
        """
        neighbours: dict[str, list[tuple[str, str, str, bool]]] = {}
        for parent, child in [*self.static, *self._stamps]:
            neighbours.setdefault(parent, []).append((child, parent, child, True))
            neighbours.setdefault(child, []).append((parent, parent, child, False))
        reached: dict[str, list[tuple[str, str, bool]]] = {target: []}
        queue = deque([target])
        while queue:
            frame = queue.popleft()
            if frame == source:
                return reached[frame]
            for nxt, parent, child, forward in neighbours.get(frame, []):
                if nxt not in reached:
                    reached[nxt] = [*reached[frame], (parent, child, forward)]
                    queue.append(nxt)
        known = ", ".join(sorted(self.frames())) or "none"
        raise CalibrationError(f"no TF path from {source!r} to {target!r}; known frames: {known}")

    def chain_at(self, target: str, source: str, query_ns: Sequence[int]) -> F64:
        """``T_target_source`` (N, 4, 4) at each query stamp, dynamic edges interpolated.

        Raises:
            CalibrationError: no path, or a dynamic edge's samples miss a query stamp by more than
                :data:`COVER_TOLERANCE_NS`.
        """
        query = np.asarray(query_ns, dtype=np.int64)
        out = np.tile(np.eye(4), (len(query), 1, 1))
        for parent, child, forward in self.path(target, source):
            if (parent, child) in self._stamps:
                stamps, poses = self.samples(parent, child)
                early = query.min() < stamps[0] - COVER_TOLERANCE_NS
                if len(stamps) > 1 and (early or query.max() > stamps[-1] + COVER_TOLERANCE_NS):
                    raise CalibrationError(
                        f"TF {parent} -> {child} covers {(stamps[-1] - stamps[0]) / 1e9:.2f} s from stamp "
                        f"{stamps[0]} ns, not the stamps {query.min()}..{query.max()} ns"
                    )
                T = interpolate_poses(stamps, poses, query)
            else:
                T = np.broadcast_to(self.static[(parent, child)], (len(query), 4, 4))
            out = out @ (T if forward else np.linalg.inv(T))
        return out


def dynamic_edges_on_path(buffer: TfBuffer, target: str, source: str) -> list[tuple[str, str]]:
    """The ``/tf`` (time-stamped) edges ``(parent, child)`` of the chain from ``source`` to ``target``
    (empty: the transform is static)."""
    dynamic = set(buffer.dynamic_edges)
    return [(p, c) for p, c, _ in buffer.path(target, source) if (p, c) in dynamic]


def fixed_frame(
    buffer: TfBuffer, camera_frame: str, wanted: str | None = None, candidates: Sequence[str] = FIXED_FRAMES
) -> str | None:
    """The fixed frame whose chain to ``camera_frame`` gives the camera motion: ``wanted``, else the
    first of ``candidates`` present in TF with a chain through at least one dynamic edge."""
    frames = buffer.frames()
    for name in [wanted] if wanted else candidates:
        if name not in frames:
            continue
        try:
            moving = dynamic_edges_on_path(buffer, name, camera_frame)
        except CalibrationError:
            continue
        if wanted or moving:
            return name
    return None


def lidar_trajectory(
    buffer: TfBuffer,
    lidar_frame: str,
    scan_stamps_ns: Sequence[int],
    wanted: str | None = None,
    *,
    lidar_named: bool = False,
    tree: str = "",
) -> Trajectory | None:
    """The LiDAR's trajectory from TF: ``T_fixed_lidar`` at the scan stamps and at every sample of
    the chain's dynamic edges from a sweep before the first scan to a sweep after the last, in the
    fixed frame ``wanted`` or the first of :data:`LIDAR_FIXED_FRAMES` with a chain through a
    dynamic edge; None when there is none (and nothing was named).

    Raises:
        CalibrationError: ``wanted`` (or ``lidar_frame`` when ``lidar_named``) missing from TF,
            ``wanted`` without a chain to the LiDAR, or samples that do not cover the scan stamps
            (``tree``, the TF tree, is appended to the message).
    """
    frames = buffer.frames()
    if wanted is not None and wanted not in frames:
        raise CalibrationError(
            f"frame {wanted!r} is not in the recording's TF (name the fixed frame with --pose-frame); "
            f"TF tree: {tree}"
        )
    if lidar_frame not in frames:
        if wanted is None and not lidar_named:
            return None
        raise CalibrationError(
            f"frame {lidar_frame!r} is not in the recording's TF (name the LiDAR's with --tf-lidar-frame); "
            f"TF tree: {tree}"
        )
    fixed = fixed_frame(buffer, lidar_frame, wanted, LIDAR_FIXED_FRAMES)
    if fixed is None:
        if wanted is None:
            return None
        raise CalibrationError(
            f"no TF path from {wanted!r} to the LiDAR frame {lidar_frame!r}; TF tree: {tree}"
        )
    stamps = np.asarray(scan_stamps_ns, np.int64)
    edges = [buffer.samples(p, c)[0] for p, c in dynamic_edges_on_path(buffer, fixed, lidar_frame)]
    lo = max([int(stamps.min()) - SWEEP_MARGIN_NS, *(int(e[0]) for e in edges)])
    hi = min([int(stamps.max()) + SWEEP_MARGIN_NS, *(int(e[-1]) for e in edges)])
    samples = np.concatenate(edges) if edges else stamps  # (a static chain: the LiDAR stands still)
    knots = np.unique(np.concatenate([samples[(samples >= lo) & (samples <= hi)], stamps]))
    try:
        T = buffer.chain_at(fixed, lidar_frame, knots.tolist())
    except CalibrationError as err:
        raise CalibrationError(f"{err} of the scans (--poses kiss-icp does without TF)") from err
    return Trajectory(
        knots_ns=knots, T_fixed_lidar=T, scan_stamps_ns=stamps, origin=f"TF {fixed} -> {lidar_frame}"
    )
