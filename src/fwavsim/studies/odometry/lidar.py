"""The odometry study's LiDAR pipelines, fed from an episode's own scan files.

* ``kiss-icp`` 1.3.0 (LiDAR only, point-to-point ICP against a voxel map);
* ``genz-icp`` 0.3.2 (LiDAR only, point-to-plane and point-to-point ICP weighted by
  planarity);
* ``rko-lio`` 0.4.0 (LiDAR-inertial: the IMU predicts the motion between scans and
  deskews them), the study's stand-in for FAST-LIO2, which has no Python binding.

Each reads ``Episode.scan(i)``: the points in the sensor frame at each ray's time, and
each point's time (``t_us + time_offset_s``, docs/sensors.md), which the deskewing of
sweep scans needs; an instantaneous scan (all offsets 0) is registered without deskewing.
Every pipeline estimates the pose of the LiDAR in the frame of its first scan, at a time
of its own, which :class:`LidarEstimate` records so that the ground truth is taken then:

* KISS-ICP deskews each scan to its last point (``Preprocessor``: ``exp((s - 1) omega)``
  with ``s`` the time normalised over the scan);
* GenZ-ICP deskews to the middle of the scan (``DeSkewScan``: ``timestamps - 0.5``, with
  the times normalised by us to the scan period, as it expects);
* RKO-LIO reports the time of each pose (``poses_with_timestamps``).

Every run is one process of its own (:func:`run_lidar` is what the study's pool calls):
GenZ-ICP keeps its adaptive voxel size in a C++ ``static`` shared by every instance in a
process, and KISS-ICP sets TBB's thread limit once per process, so two runs in one
process would not be independent. The runtime is the wall time of each scan's
registration on one thread.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from fwavsim.io.export import sensor_mounts
from fwavsim.io.reader import Episode

LIDAR_PIPELINES = ("kiss-icp", "genz-icp", "rko-lio")


@dataclass(frozen=True)
class LidarSettings:
    """What the pipelines are told of the scene: ``voxel_size_m`` (KISS-ICP's map voxel,
    RKO-LIO's), GenZ-ICP's starting voxel ``genz_voxel_m``, which it adapts towards
    ``genz_points`` points a scan, the ranges used [m], and KISS-ICP's and GenZ-ICP's adaptive threshold:
    ``initial_threshold_m`` and the least motion a scan [m] that updates it (their
    defaults, 2 m and 0.1 m, are for a car; the vehicle moves 2-25 cm between scans)."""

    voxel_size_m: float
    min_range_m: float
    max_range_m: float
    genz_voxel_m: float
    genz_points: int
    initial_threshold_m: float = 0.5
    min_motion_m: float = 0.02


# Per scene: indoors a 0.2 m voxel (KISS-ICP's range-based default, 1 m, sees no room; on
# a 6 s room flight 0.1 m cut its ATE from 4.6 to 3.1 cm for 5x the time a scan), outdoors
# 0.5 m. GenZ-ICP starts from its pretuned indoor and outdoor voxels, which it adapts.
SCENE_SETTINGS = {
    "room": LidarSettings(
        voxel_size_m=0.2, min_range_m=0.2, max_range_m=20.0, genz_voxel_m=0.3, genz_points=2000
    ),
    "outdoor": LidarSettings(
        voxel_size_m=0.5, min_range_m=0.3, max_range_m=80.0, genz_voxel_m=0.6, genz_points=3000
    ),
}


@dataclass
class LidarEstimate:
    """A pipeline's output: per scan, the time its pose refers to [us], the LiDAR's pose
    (4 x 4) in the frame of the first estimate, and the registration's wall time [ms];
    ``error`` where the pipeline raised (the poses up to then are kept)."""

    t_us: np.ndarray
    poses: np.ndarray
    ms: np.ndarray
    error: str | None = None
    deskew: bool = False


def _scans(ep: Episode):
    """Each scan as (start [us], xyz (n, 3) float64 [m], time offsets (n,) [s])."""
    index = ep.table("lidar")
    for i in range(len(index["t_us"])):
        s = ep.scan(i)
        yield (
            int(index["t_us"][i]),
            s["points"][:, :3].astype(np.float64),
            s["time_offset_s"].astype(np.float64),
        )


def _lidar_period_s(ep: Episode) -> float:
    return 1.0 / float(ep.meta["config"]["sensors"]["lidar"]["rate_hz"])


def is_sweep(ep: Episode) -> bool:
    """Whether the episode's scans are motion-distorted sweeps (per-point times)."""
    return ep.meta["config"]["sensors"]["lidar"]["mode"] == "sweep"


def run_lidar(
    name: str, episode_dir: str | Path, settings: LidarSettings, imu: dict | None = None
) -> LidarEstimate:
    """Run pipeline ``name`` (LIDAR_PIPELINES) over every scan of the episode at
    ``episode_dir`` (RKO-LIO on ``imu``, an IMU table, instead of the recorded one where
    given); a pipeline that raises ends the run with its error recorded."""
    ep = Episode(episode_dir)
    if name not in LIDAR_PIPELINES:
        raise ValueError(f"unknown LiDAR pipeline {name!r}: choose from {LIDAR_PIPELINES}")
    if name == "rko-lio":
        return _rko(ep, settings, is_sweep(ep), imu)
    if imu is not None:
        raise ValueError(f"{name} reads no IMU")
    return {"kiss-icp": _kiss, "genz-icp": _genz}[name](ep, settings, is_sweep(ep))


def _finish(times: list, poses: list, ms: list, error: str | None, deskew: bool) -> LidarEstimate:
    p = np.array(poses).reshape(-1, 4, 4)
    if len(p):  # in the frame of the first estimate
        p = np.linalg.inv(p[0]) @ p
    return LidarEstimate(np.asarray(times, dtype=np.int64), p, np.asarray(ms), error, deskew)


def _kiss(ep: Episode, s: LidarSettings, deskew: bool) -> LidarEstimate:
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.data.deskew, cfg.data.min_range, cfg.data.max_range = deskew, s.min_range_m, s.max_range_m
    cfg.mapping.voxel_size = s.voxel_size_m
    cfg.registration.max_num_threads = 1
    cfg.adaptive_threshold.initial_threshold = s.initial_threshold_m
    cfg.adaptive_threshold.min_motion_th = s.min_motion_m
    return _register_scans(
        ep,
        KissICP(cfg),
        deskew,
        lambda offsets: offsets if deskew else np.zeros(0),
        lambda t_us, offsets: (
            t_us + round(1e6 * offsets.max()) if deskew and len(offsets) else t_us
        ),
    )


def _genz(ep: Episode, s: LidarSettings, deskew: bool) -> LidarEstimate:
    from genz_icp.config import GenZConfig
    from genz_icp.genz_icp import GenZICP

    cfg = GenZConfig()
    cfg.data.deskew, cfg.data.min_range, cfg.data.max_range = deskew, s.min_range_m, s.max_range_m
    cfg.mapping.voxel_size = s.genz_voxel_m
    cfg.mapping.desired_num_voxelized_points = s.genz_points
    # One thread, as for the other pipelines (its default, 0, is TBB's choice): the runtime
    # is of one thread. Its poses still differ between two runs of one seed by ~5e-15 m
    # (measured with one thread and with TBB's choice alike): GenZ-ICP's own, not ours.
    cfg.registration.max_num_threads = 1
    cfg.adaptive_threshold.initial_threshold = s.initial_threshold_m
    cfg.adaptive_threshold.min_motion_th = s.min_motion_m
    odometry = GenZICP(cfg)
    period = _lidar_period_s(ep)
    return _register_scans(
        ep,
        odometry,
        deskew,
        lambda offsets: offsets / period if deskew else None,
        lambda t_us, offsets: t_us + round(0.5e6 * period) if deskew else t_us,
    )


def _register_scans(
    ep: Episode,
    odometry,
    deskew: bool,
    timing: Callable[[np.ndarray], object],
    stamp: Callable[[int, np.ndarray], int],
) -> LidarEstimate:
    """Every scan of ``ep`` through ``odometry.register_frame(xyz, timing(offsets))``
    (KISS-ICP, GenZ-ICP), timed [ms]; each pose ``odometry.last_pose`` at ``stamp(t_us,
    offsets)`` [us]."""
    times, poses, ms = [], [], []
    try:
        for t_us, xyz, offsets in _scans(ep):
            start = time.perf_counter()
            odometry.register_frame(xyz, timing(offsets))
            ms.append(1e3 * (time.perf_counter() - start))
            times.append(stamp(t_us, offsets))
            poses.append(np.array(odometry.last_pose))
    except Exception as exc:  # a pipeline failure is a result, not a crash of the study
        return _finish(times, poses, ms, f"{type(exc).__name__}: {exc}", deskew)
    return _finish(times, poses, ms, None, deskew)


def _rko(ep: Episode, s: LidarSettings, deskew: bool, imu: dict | None = None) -> LidarEstimate:
    from rko_lio.config import LIOConfig
    from rko_lio.lio import LIO

    cfg = LIOConfig(
        deskew=deskew,
        voxel_size=s.voxel_size_m,
        min_range=s.min_range_m,
        max_range=s.max_range_m,
        max_num_threads=1,
        max_correspondence_distance=max(0.5, 5 * s.voxel_size_m),
    )
    lio = LIO(cfg)
    mounts = sensor_mounts(ep.meta)
    # The base frame is the LiDAR's, so that every pipeline estimates the same frame.
    imu_to_lidar = np.linalg.inv(mounts["lidar"]) @ mounts["imu"]
    imu = imu if imu is not None else ep.table("imu")
    imu_ns = imu["t_us"].astype(np.int64) * 1000
    acc = np.column_stack([imu["ax"], imu["ay"], imu["az"]])
    gyro = np.column_stack([imu["gx"], imu["gy"], imu["gz"]])
    ms, k = [], 0
    error = None
    try:
        for t_us, xyz, offsets in _scans(ep):
            stamps = t_us * 1000 + np.round(1e9 * offsets).astype(np.int64)
            start_ns = t_us * 1000
            end_ns = int(stamps.max()) if deskew and len(stamps) else start_ns
            while k < len(imu_ns) and imu_ns[k] <= end_ns:  # the IMU up to the scan's end
                lio.add_imu_measurement(acc[k], gyro[k], int(imu_ns[k]), imu_to_lidar)
                k += 1
            start = time.perf_counter()
            lio.register_scan(xyz, stamps, np.eye(4), start_ns, end_ns)
            ms.append(1e3 * (time.perf_counter() - start))
    except Exception as exc:  # a pipeline failure is a result, not a crash of the study
        error = f"{type(exc).__name__}: {exc}"
    stamps_ns, xyz_quat = lio.poses_with_timestamps()  # rows x, y, z, qx, qy, qz, qw
    xyz_quat = np.asarray(xyz_quat).reshape(-1, 7)
    poses = np.tile(np.eye(4), (len(xyz_quat), 1, 1))
    poses[:, :3, :3] = Rotation.from_quat(xyz_quat[:, 3:]).as_matrix() if len(xyz_quat) else 0
    poses[:, :3, 3] = xyz_quat[:, :3]
    times = np.asarray(stamps_ns, dtype=np.int64) // 1000
    return _finish(list(times), list(poses), ms, error, deskew)
