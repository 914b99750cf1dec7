"""An episode as a ROS 2 bag: a rosbag2 directory (``metadata.yaml`` + MCAP, CDR
messages with their schemas embedded) that ``ros2 bag play``, Foxglove and the ``mcap``
and ``rosbags`` readers open. Written with ``rosbags`` (pure Python, no ROS install).

The topics, their types, frames and QoS are those of the live bridge: the table and the
message builders are :mod:`fwavsim.io.ros2.messages` (docs/ros2.md lists them). Each
connection records the QoS the bridge offers; bag timestamps are the message stamps
(``start_epoch_s`` plus simulated time), and ``/clock`` is recorded at each controller
update, so ``ros2 bag play --clock`` is not needed for ``use_sim_time``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from fwavsim.io.reader import Episode
from fwavsim.io.ros2.messages import (
    IMU_NEEDS,
    STATE_NEEDS,
    Messages,
    bag_qos,
    ground_truth_every,
    topics_for,
    typestore,
)


def clock_ticks_us(meta: dict) -> range:
    """The controller's update times [us] of an episode (the /clock stamps)."""
    dt_us = round(meta["dt_s"] * 1e6)
    every = max(1, round(1.0 / (meta["config"]["controller"]["rate_hz"] * meta["dt_s"])))
    return range(0, meta["ticks"] * dt_us, every * dt_us)


def export_rosbag2(
    episode: Episode, out_dir: str | Path, *, start_epoch_s: float | None = None
) -> Path:
    """Write ``episode`` as a rosbag2 (MCAP) directory ``out_dir`` (must not exist).
    ``start_epoch_s`` [s since 1970] overrides the episode's ``bridge.start_epoch_s``."""
    out = Path(out_dir)
    meta = episode.meta
    rows = meta.get("rows", {})
    info = None
    if "camera" in rows:
        info = json.loads((episode.path / "camera" / "camera_info.json").read_text())
    build = Messages(meta, start_epoch_s=start_epoch_s, camera_info=info)
    with Writer(out, version=8, storage_plugin=StoragePlugin.MCAP) as bag:
        conns = {
            t.name: bag.add_connection(
                t.name, t.msgtype, typestore=typestore(), offered_qos_profiles=[bag_qos(t.qos)]
            )
            for t in topics_for(meta)
        }

        def put(rows: list) -> None:
            for t_us, topic, data in rows:
                bag.write(conns[topic], build.bag_time_ns(t_us), data)

        s = episode.require("state", STATE_NEEDS)
        every = ground_truth_every(meta["config"])
        t0 = int(s["t_us"][0]) if len(s["t_us"]) else 0
        put(build.serialized(t0, build.static_tf(t0)))
        put(build.clock_rows(np.asarray(clock_ticks_us(meta), np.int64)))
        put(
            build.state_rows(
                s["t_us"][::every], np.column_stack([s[c][::every] for c in STATE_NEEDS])
            )
        )
        if "imu" in rows:
            imu = episode.require("imu", IMU_NEEDS)
            put(build.imu_rows(imu["t_us"], np.column_stack([imu[c] for c in IMU_NEEDS])))
        if "lidar" in rows:
            for i, t in enumerate(episode.table("lidar")["t_us"]):
                put(build.serialized(t, build.scan(int(t), episode.scan(i))))
        if "camera" in rows:  # stamped at mid-exposure, as the bridge and EuRoC do
            for i, t in enumerate(episode.require("camera", ["t_mid_us"])["t_mid_us"]):
                put(build.serialized(t, build.frame(int(t), episode.frame(i))))
    return out
