"""An rclpy node subscribed to the bridge's topics as a ROS user would subscribe
(``qos_profile_sensor_data`` for sensors, the default reliable QoS otherwise). It prints
``ready`` once subscribed, and on SIGTERM, or ``--idle`` seconds after the last message,
writes what it received to OUT (JSON): per topic, each message's stamp [ns], frame, receive
time [s] and the values the test compares with the episode's files.

Run by tests/test_ros2.py in its own process, with the environment of ``ros_env``."""

from __future__ import annotations

import argparse
import hashlib
import time

import rclpy
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, Imu, PointCloud2
from visualization_msgs.msg import MarkerArray

from fwavsim.bridge.probe import spin_until_idle


def _ns(stamp) -> int:
    return stamp.sec * 10**9 + stamp.nanosec


def _xyz(v) -> list[float]:
    return [v.x, v.y, v.z]


def record(msg) -> dict:
    """The values of ``msg`` the test checks."""
    if isinstance(msg, Clock):
        return {"stamp": _ns(msg.clock)}
    out = {"stamp": _ns(msg.header.stamp) if hasattr(msg, "header") else None}
    if isinstance(msg, MarkerArray):
        m = msg.markers
        out.update(
            stamp=_ns(m[0].header.stamp) if m else None,
            ids=[x.id for x in m],
            frame=m[0].header.frame_id if m else None,
            centres=[_xyz(x.pose.position) for x in m],
        )
        return out
    out["frame"] = msg.header.frame_id
    if isinstance(msg, Odometry):
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        out.update(
            child=msg.child_frame_id,
            p=_xyz(p),
            q=[q.w, q.x, q.y, q.z],
            v=_xyz(msg.twist.twist.linear),
            w=_xyz(msg.twist.twist.angular),
        )
    elif isinstance(msg, Imu):
        out.update(
            gyro=_xyz(msg.angular_velocity),
            acc=_xyz(msg.linear_acceleration),
            gyro_cov=list(msg.angular_velocity_covariance),
            acc_cov=list(msg.linear_acceleration_covariance),
        )
    elif isinstance(msg, Vector3Stamped):
        out["v"] = _xyz(msg.vector)
    elif isinstance(msg, WrenchStamped):
        out.update(f=_xyz(msg.wrench.force), t=_xyz(msg.wrench.torque))
    elif isinstance(msg, PointCloud2):
        out.update(
            width=msg.width,
            point_step=msg.point_step,
            fields=[(f.name, f.offset, f.datatype) for f in msg.fields],
            sha=hashlib.sha256(bytes(msg.data)).hexdigest(),
        )
    elif isinstance(msg, Image):
        out.update(
            encoding=msg.encoding,
            size=[msg.width, msg.height],
            step=msg.step,
            sha=hashlib.sha256(bytes(msg.data)).hexdigest(),
        )
    elif isinstance(msg, CameraInfo):
        out.update(k=list(msg.k), size=[msg.width, msg.height])
    return out


TYPES = {
    "/clock": Clock,
    "/ground_truth/odometry": Odometry,
    "/wind": Vector3Stamped,
    "/wing/left/wrench": WrenchStamped,
    "/wing/right/wrench": WrenchStamped,
    "/imu": Imu,
    "/lidar/points": PointCloud2,
    "/lidar/boxes": MarkerArray,
    "/camera/image_raw": Image,
    "/camera/camera_info": CameraInfo,
    "/camera/depth/image_raw": Image,
    "/camera/segmentation/class": Image,
    "/camera/segmentation/instance": Image,
}
SENSORS = {
    "/imu",
    "/lidar/points",
    "/camera/image_raw",
    "/camera/camera_info",
    "/camera/depth/image_raw",
    "/camera/segmentation/class",
    "/camera/segmentation/instance",
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--topics", nargs="+", default=list(TYPES))
    ap.add_argument("--idle", type=float, default=2.0)
    args = ap.parse_args()
    rclpy.init()
    # rclpy's EventsExecutor: the default executor's spin_once took ~0.5 ms a message here,
    # too slow for a 1 kHz IMU beside the simulation on two cores.
    executor = EventsExecutor()
    node = rclpy.create_node("fwavsim_test_listener")
    got: dict[str, list] = {t: [] for t in args.topics}
    last = [None]

    def callback(topic):
        def take(msg):
            rec = record(msg)
            rec["wall"] = time.time()
            got[topic].append(rec)
            last[0] = time.monotonic()

        return take

    for topic in args.topics:
        qos = qos_profile_sensor_data if topic in SENSORS else QoSProfile(depth=1000)
        node.create_subscription(TYPES[topic], topic, callback(topic), qos)
    spin_until_idle(node, executor, last, args.idle, args.out, got)


if __name__ == "__main__":
    main()
