"""A LiDAR scan's points moved to one instant (de-skew), with the sensor poses it recorded.

A sweep scan is cast in slices, each from the sensor pose at the slice's end
(:mod:`fwavsim.sensors.lidar`), and each point is in the sensor frame of its own cast,
named by its time offset from the scan's ``t_us``. The scan records the pose of every cast
(``poses``, rows of :data:`POSE_COLUMNS`: time offset [s], position [m], quaternion w, x,
y, z, sensor-to-world), so moving the points to the sensor frame at ``t_us`` (the first
cast, offset 0) is exact: no interpolation, no estimate of the motion. An instantaneous
scan has one cast and is its own de-skew.

Plain numpy on plain arrays, for the exports (:mod:`fwavsim.io.kitti_object`) and for
users: :class:`~fwavsim.sensors.samples.LidarScan`'s fields and
:meth:`fwavsim.io.reader.Episode.scan`'s dict carry the same ones (``points[:, :3]``,
``time_offset_s``, ``poses``).
"""

from __future__ import annotations

import numpy as np

POSE_COLUMNS = ("time_offset_s", "px", "py", "pz", "qw", "qx", "qy", "qz")


def quaternion_matrices(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices (k, 3, 3) of unit quaternions (k, 4) w, x, y, z."""
    q = np.asarray(q_wxyz, float)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def cast_of(time_offset_s: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """The cast (row of ``poses``) of each point, (n,) int: the one whose time offset, as
    the float32 the points carry, is the point's. ValueError if ``poses`` is not a (k, 8)
    array of increasing offsets starting at 0, or a point's offset names no cast."""
    poses = np.asarray(poses)
    if poses.ndim != 2 or poses.shape[1] != len(POSE_COLUMNS) or not len(poses):
        raise ValueError(f"poses must be (k >= 1, 8) rows of {', '.join(POSE_COLUMNS)}")
    cast_t = poses[:, 0].astype(np.float32)
    if cast_t[0] != 0.0 or np.any(np.diff(cast_t) <= 0):
        raise ValueError("poses' time offsets must start at 0 and increase")
    t = np.asarray(time_offset_s, np.float32)
    k = np.minimum(np.searchsorted(cast_t, t), len(cast_t) - 1)
    bad = cast_t[k] != t
    if np.any(bad):
        raise ValueError(
            f"{int(bad.sum())} points have time offsets of no cast "
            f"(first {float(t[bad][0])!r} s; casts at {float(cast_t[0])}..{float(cast_t[-1])} s)"
        )
    return k


def deskew(xyz: np.ndarray, time_offset_s: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Points (n, 3) [m], each in the sensor frame at its own time ``t_us +
    time_offset_s`` (n,) [s], in the sensor frame at ``t_us`` (the cast of offset 0),
    (n, 3) float64: ``R_0^T (R_k p + p_k - p_0)`` with cast ``k``'s pose (``p_k``,
    ``R_k``) from ``poses`` (k, 8) (:data:`POSE_COLUMNS`). The first cast's points are
    returned as they are."""
    k = cast_of(time_offset_s, poses)
    poses = np.asarray(poses, float)
    rot = quaternion_matrices(poses[:, 4:8])
    rel = np.einsum("ji,kjl->kil", rot[0], rot)  # R_0^T R_k
    shift = (poses[:, 1:4] - poses[0, 1:4]) @ rot[0]  # R_0^T (p_k - p_0)
    rel[0], shift[0] = np.eye(3), 0.0
    p = np.asarray(xyz, float)
    return np.einsum("nij,nj->ni", rel[k], p) + shift[k]
