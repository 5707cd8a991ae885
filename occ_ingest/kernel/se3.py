"""Rigid motions (4, 4) in time: SE(3) interpolation between stamped poses.

A pose is ``T_a_b`` (4, 4), metres; stamps are integer nanoseconds. Between two samples the
rotation is interpolated by spherical linear interpolation (``scipy.spatial.transform.Slerp``),
the translation linearly, as ROS's tf2 does.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def interpolate_poses(knots_ns: NDArray[np.int64], poses: F64, query_ns: NDArray[np.int64]) -> F64:
    """Poses (N, 4, 4) at ``query_ns`` from samples ``poses`` (K, 4, 4) at increasing ``knots_ns``
    (K,): linear translation, slerp rotation; queries outside the knots take the nearest sample."""
    from scipy.spatial.transform import Rotation, Slerp

    knots = np.asarray(knots_ns, dtype=np.int64)
    samples = np.asarray(poses, dtype=np.float64)
    query = np.asarray(query_ns, dtype=np.int64)
    out = np.tile(np.eye(4), (len(query), 1, 1))
    if len(knots) == 1:
        out[:] = samples[0]
        return out
    rel = ((np.clip(query, knots[0], knots[-1]) - knots[0]) / 1e9).astype(np.float64)
    rel_knots = ((knots - knots[0]) / 1e9).astype(np.float64)
    out[:, :3, :3] = Slerp(rel_knots, Rotation.from_matrix(samples[:, :3, :3]))(rel).as_matrix()
    for axis in range(3):
        out[:, axis, 3] = np.interp(rel, rel_knots, samples[:, axis, 3])
    return out


def poses_along(knots_ns: NDArray[np.int64], poses: F64, query_ns: NDArray[np.int64]) -> F64:
    """Poses (N, 4, 4) at ``query_ns`` on the trajectory through ``poses`` (K, 4, 4) at strictly
    increasing ``knots_ns`` (K,): between two samples as :func:`interpolate_poses` (slerp rotation,
    linear translation); before the first and after the last sample the end interval's motion is
    continued (constant velocity), so a sweep's last points after the last pose still move.
    Distinct query stamps are computed once (a sweep's points share their columns' stamps)."""
    from scipy.spatial.transform import Rotation

    knots = np.asarray(knots_ns, dtype=np.int64)
    samples = np.asarray(poses, dtype=np.float64)
    stamps, inverse = np.unique(np.asarray(query_ns, dtype=np.int64), return_inverse=True)
    out = np.tile(np.eye(4), (len(stamps), 1, 1))
    if len(knots) == 1:
        out[:] = samples[0]
        return out[inverse]
    left = np.clip(np.searchsorted(knots, stamps, side="right") - 1, 0, len(knots) - 2)
    span = (knots[left + 1] - knots[left]).astype(np.float64)
    u = ((stamps - knots[left]).astype(np.float64) / span)[:, np.newaxis]
    R0, R1 = samples[left, :3, :3], samples[left + 1, :3, :3]
    delta = Rotation.from_matrix(np.einsum("nji,njk->nik", R0, R1)).as_rotvec()
    out[:, :3, :3] = R0 @ Rotation.from_rotvec(u * delta).as_matrix()
    out[:, :3, 3] = samples[left, :3, 3] + u * (samples[left + 1, :3, 3] - samples[left, :3, 3])
    return out[inverse]


def deskew_along(
    points: NDArray[np.floating],
    point_stamps_ns: NDArray[np.int64],
    knots_ns: NDArray[np.int64],
    poses: F64,
    target_ns: int,
) -> NDArray[np.float32]:
    """Motion-compensate a sweep with a known trajectory: point i, measured in the LiDAR frame at
    its own stamp, is moved into the LiDAR frame at ``target_ns``.

    Args:
        points: (N, >=3) raw sweep, LiDAR frame at each point's stamp, metres.
        point_stamps_ns: (N,) each point's stamp (integer ns, the trajectory's clock).
        knots_ns, poses: the trajectory ``T_world_lidar`` (K, 4, 4) at strictly increasing stamps
            (:func:`poses_along`: interpolated between them, continued beyond the ends).
        target_ns: the instant whose LiDAR frame the points are moved into.

    Returns:
        (N, 3) float32 points, ``T(target)^-1 T(t_i) p_i``.
    """
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    T_target = poses_along(knots_ns, poses, np.asarray([target_ns], np.int64))[0]
    stamps, inverse = np.unique(np.asarray(point_stamps_ns, np.int64), return_inverse=True)
    T = np.linalg.inv(T_target) @ poses_along(knots_ns, poses, stamps)  # (U, 4, 4)
    R, t = T[inverse, :3, :3], T[inverse, :3, 3]
    return (np.einsum("nij,nj->ni", R, xyz) + t).astype(np.float32)
