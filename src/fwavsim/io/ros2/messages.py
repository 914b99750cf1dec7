"""The ROS 2 side of an episode, in one place: the topic table, the QoS each topic is
offered with, and the builders of every message from an episode's rows.

The bag export (:mod:`fwavsim.io.rosbag`) and the live bridge (:mod:`fwavsim.bridge.live`)
both call these builders and serialise with the same typestore (ROS 2 Kilted's message
definitions, from ``rosbags``; CDR little-endian, XCDR1), so a recorded bag and the live
topics carry the same types, frames and values byte for byte.

Frames (REP-103/105): ``map`` is the world (z up; ENU-like), ``odom`` coincides with it (the
ground truth does not drift; a static identity ``map -> odom``), ``base_link`` the fuselage
(FLU), ``cog`` the vehicle's centre of mass with the world's axes (the wing wrenches are
about it), ``imu``, ``lidar`` and ``camera_optical`` (OpenCV axes) the nominal sensor mounts.

Stamps are ``start_epoch_s`` plus the episode's simulated time (``[bridge]`` table;
default 2026-01-01T00:00:00Z): a stamp of 0 means "latest" to tf2, and 1970 confuses
tools that take the stamp as a date.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
from numba import njit
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from fwavsim.config.schema import BridgeConfig
from fwavsim.io.export import sensor_mounts
from fwavsim.world.semantics import CLASSES

# fwavsim_msgs: a ROS 2 interface package (package.xml, CMakeLists.txt, .msg and the .idl
# that rosidl_adapter generates from them) to copy into a colcon workspace.
MSGS_PACKAGE = Path(__file__).parent / "fwavsim_msgs"
DEFAULT_START_EPOCH_S = int(BridgeConfig.model_fields["start_epoch_s"].default)  # 2026-01-01


@cache
def typestore():
    """ROS 2 Kilted's message definitions plus fwavsim_msgs."""
    store = get_typestore(Stores.ROS2_KILTED)
    types = {}
    for path in sorted((MSGS_PACKAGE / "msg").glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"fwavsim_msgs/msg/{path.stem}"))
    store.register(types)
    return store


T = typestore().types
_MARKER = T["visualization_msgs/msg/Marker"]

# ------------------------------------------------------------------ QoS
# Each topic's QoS by kind: (reliability, durability, history depth). "sensor" is rclcpp's
# SensorDataQoS (best effort, keep last 5), "reliable" the default QoS (keep last 10; /tf
# keeps 100 as tf2's broadcaster does), "static" tf2's static broadcaster (reliable,
# transient local, keep last 1), "command" the bridge's subscriptions (reliable, keep last
# 10: a subscription that asks for best effort still matches).
QOS_KINDS = {
    "sensor": ("best_effort", "volatile", 5),
    "reliable": ("reliable", "volatile", 10),
    "tf": ("reliable", "volatile", 100),
    "static": ("reliable", "transient_local", 1),
    "command": ("reliable", "volatile", 10),
}
_INFINITE = QosTime(sec=2147483647, nsec=4294967295)


def bag_qos(kind: str) -> Qos:
    """The QoS of ``kind`` as rosbag2 records an offered profile."""
    reliability, durability, depth = QOS_KINDS[kind]
    return Qos(
        QosHistory.KEEP_LAST,
        depth,
        QosReliability.RELIABLE if reliability == "reliable" else QosReliability.BEST_EFFORT,
        QosDurability.TRANSIENT_LOCAL
        if durability == "transient_local"
        else QosDurability.VOLATILE,
        _INFINITE,
        _INFINITE,
        QosLiveliness.AUTOMATIC,
        _INFINITE,
        False,
    )


# ------------------------------------------------------------------ the topic table
@dataclass(frozen=True)
class Topic:
    """One topic: ``name``, ROS type, header frame, QoS kind, and the stream (or the
    configuration) it comes from, ``needs``; docs/ros2.md describes each."""

    name: str
    msgtype: str
    frame: str
    qos: str
    needs: str
    direction: str = "out"


# fmt: off
TOPICS: tuple[Topic, ...] = (
    Topic("/clock", "rosgraph_msgs/msg/Clock", "", "reliable", "state"),
    Topic("/tf_static", "tf2_msgs/msg/TFMessage", "map, base_link", "static", "state"),
    Topic("/tf", "tf2_msgs/msg/TFMessage", "odom", "tf", "state"),
    Topic("/ground_truth/odometry", "nav_msgs/msg/Odometry", "odom", "reliable", "state"),
    Topic("/wind", "geometry_msgs/msg/Vector3Stamped", "odom", "reliable", "state"),
    Topic("/wing/left/wrench", "geometry_msgs/msg/WrenchStamped", "cog", "reliable", "state"),
    Topic("/wing/right/wrench", "geometry_msgs/msg/WrenchStamped", "cog", "reliable", "state"),
    Topic("/imu", "sensor_msgs/msg/Imu", "imu", "sensor", "imu"),
    Topic("/lidar/points", "sensor_msgs/msg/PointCloud2", "lidar", "sensor", "lidar"),
    Topic("/lidar/boxes", "visualization_msgs/msg/MarkerArray", "lidar", "reliable", "lidar"),
    Topic("/camera/image_raw", "sensor_msgs/msg/Image", "camera_optical", "sensor", "camera"),
    Topic("/camera/camera_info", "sensor_msgs/msg/CameraInfo", "camera_optical", "sensor",
          "camera"),
    Topic("/camera/depth/image_raw", "sensor_msgs/msg/Image", "camera_optical", "sensor",
          "camera.depth"),
    Topic("/camera/segmentation/class", "sensor_msgs/msg/Image", "camera_optical", "sensor",
          "camera.segmentation"),
    Topic("/camera/segmentation/instance", "sensor_msgs/msg/Image", "camera_optical",
          "sensor", "camera.segmentation"),
    Topic("/fwavsim/wingbeat_command", "fwavsim_msgs/msg/WingbeatCommand", "", "command",
          "bridge.input wingbeat", "in"),
    Topic("/fwavsim/wingbeat_command/joint_state", "sensor_msgs/msg/JointState", "", "command",
          "bridge.input wingbeat", "in"),
    Topic("/fwavsim/setpoint", "fwavsim_msgs/msg/TrajectorySetpoint", "map", "command",
          "bridge.input setpoint", "in"),
    Topic("/fwavsim/setpoint/pose", "geometry_msgs/msg/PoseStamped", "map", "command",
          "bridge.input setpoint", "in"),
)
# fmt: on
TOPIC = {t.name: t for t in TOPICS}
# The wingbeat command's fields, in WingbeatCommand order (the joint-state names).
WINGBEAT_FIELDS = (
    "frequency_hz",
    "amplitude_rad",
    "differential_amplitude_rad",
    "bias_rad",
    "split_cycle",
    "differential_split_cycle",
    "pitch_bias_rad",
    "differential_pitch_bias_rad",
)

# State columns the state-derived topics read.
STATE_NEEDS = [
    "px",
    "py",
    "pz",
    "qw",
    "qx",
    "qy",
    "qz",
    "vx",
    "vy",
    "vz",
    "wx",
    "wy",
    "wz",
    "wind_body_x",
    "wind_body_y",
    "wind_body_z",
    "com_x",
    "com_y",
    "com_z",
    *(f"{q}_{w}_{a}" for q in ("force", "torque") for w in "lr" for a in "xyz"),
]
IMU_NEEDS = ["gx", "gy", "gz", "ax", "ay", "az"]


def _xyz(path: str, columns: str) -> list[tuple[str, str]]:
    return [(f"{path}.{a}", c) for a, c in zip("xyz", columns.split())]


# The float64 fields of the state topics and the state columns they hold ("@k": the body
# velocity's component k); _STATE_STAMPS their header stamps.
_STATE_FIELDS = [
    *_xyz("/tf:transforms.0.transform.translation", "px py pz"),
    *[(f"/tf:transforms.0.transform.rotation.{a}", f"q{a}") for a in "xyzw"],
    *_xyz("/tf:transforms.1.transform.translation", "com_x com_y com_z"),
    *_xyz("/ground_truth/odometry:pose.pose.position", "px py pz"),
    *[(f"/ground_truth/odometry:pose.pose.orientation.{a}", f"q{a}") for a in "xyzw"],
    *_xyz("/ground_truth/odometry:twist.twist.linear", "@0 @1 @2"),
    *_xyz("/ground_truth/odometry:twist.twist.angular", "wx wy wz"),
    *_xyz("/wind:vector", "wind_body_x wind_body_y wind_body_z"),
    *[
        item
        for w, side in (("l", "left"), ("r", "right"))
        for item in (
            *_xyz(f"/wing/{side}/wrench:wrench.force", f"force_{w}_x force_{w}_y force_{w}_z"),
            *_xyz(f"/wing/{side}/wrench:wrench.torque", f"torque_{w}_x torque_{w}_y torque_{w}_z"),
        )
    ],
]
_LINEAR = "/ground_truth/odometry:twist.twist.linear"
_STATE_PATHS = [p for p, c in _STATE_FIELDS if not c.startswith("@")] + [
    f"{_LINEAR}.{a}" for a in "xyz"
]
_STATE_SOURCES = np.array([STATE_NEEDS.index(c) for _, c in _STATE_FIELDS if not c.startswith("@")])
_Q_V = np.array([STATE_NEEDS.index(c) for c in ("qw", "qx", "qy", "qz", "vx", "vy", "vz")])
_IMU_PATHS = [f"/imu:angular_velocity.{a}" for a in "xyz"] + [
    f"/imu:linear_acceleration.{a}" for a in "xyz"
]


def _first(x: np.ndarray, names: list[str]) -> dict[str, np.ndarray]:
    """The first row of ``x`` as columns by name (for a template message)."""
    return {c: x[:1, j] for j, c in enumerate(names)}


_STATE_STAMPS = [
    "/tf:transforms.0.header.stamp",
    "/tf:transforms.1.header.stamp",
    *(
        f"{t}:header.stamp"
        for t in ("/ground_truth/odometry", "/wind", "/wing/left/wrench", "/wing/right/wrench")
    ),
]

# PointCloud2 layout: each field in its natural type (a Velodyne-style ring is uint16).
POINT_DTYPE = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "time", "ring", "label", "instance"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<f4", "<u2", "<u2", "<u2"],
        "offsets": [0, 4, 8, 12, 16, 20, 22, 24],
        "itemsize": 28,
    }
)
_POINTFIELD_TYPE = {"<f4": 7, "<u2": 4}  # sensor_msgs/PointField FLOAT32, UINT16


@njit(cache=True)
def body_velocity(x: np.ndarray) -> np.ndarray:
    """Rows (qw, qx, qy, qz, vx, vy, vz) to the world velocity in the body frame of the
    attitude q, R(q)^T v, (n, 3) [m/s]. Compiled: numpy took ~60 us for a few rows, and
    the one-row builder and the batch both call it, so their bits agree."""
    out = np.empty((x.shape[0], 3))
    for i in range(x.shape[0]):
        qw, qx, qy, qz, vx, vy, vz = x[i, 0], x[i, 1], x[i, 2], x[i, 3], x[i, 4], x[i, 5], x[i, 6]
        out[i, 0] = (
            (1 - 2 * (qy * qy + qz * qz)) * vx
            + 2 * (qx * qy + qw * qz) * vy
            + 2 * (qx * qz - qw * qy) * vz
        )
        out[i, 1] = (
            2 * (qx * qy - qw * qz) * vx
            + (1 - 2 * (qx * qx + qz * qz)) * vy
            + 2 * (qy * qz + qw * qx) * vz
        )
        out[i, 2] = (
            2 * (qx * qz + qw * qy) * vx
            + 2 * (qy * qz - qw * qx) * vy
            + (1 - 2 * (qx * qx + qy * qy)) * vz
        )
    return out


def _wxyz(rot: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(rot).as_quat()
    return float(w), float(x), float(y), float(z)


def _vec(x, y, z):
    return T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))


def _quat(w, x, y, z):
    return T["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w))


_SIZES = {
    "bool": 1,
    "byte": 1,
    "char": 1,
    "int8": 1,
    "uint8": 1,
    "int16": 2,
    "uint16": 2,
    "int32": 4,
    "uint32": 4,
    "int64": 8,
    "uint64": 8,
    "float32": 4,
    "float64": 8,
}
_DTYPES = {
    "bool": "u1",
    "byte": "u1",
    "char": "u1",
    "int8": "i1",
    "uint8": "u1",
    "int16": "<i2",
    "uint16": "<u2",
    "int32": "<i4",
    "uint32": "<u4",
    "int64": "<i8",
    "uint64": "<u8",
    "float32": "<f4",
    "float64": "<f8",
}


class FixedLayout:
    """The CDR bytes of messages whose strings and sequence lengths stay those of their
    templates (a topic's frame ids, its two transforms), written for many rows at once.

    rosbags serialises one message in some 60-100 us; a state row's five topics at 2 kHz
    took longer than the physics. Here the templates' bytes (``[(topic, message)]``, side
    by side) are copied per row and each numeric field is written as a column at its CDR
    offset (XCDR1: each primitive aligned to its size from its payload's start), one
    scatter per dtype for all the topics. ``pack`` gives bytes equal to rosbags' (tested).
    """

    def __init__(self, templates: list):
        self.topics, self.spans, parts = [], [], []
        self.fields: dict[str, tuple[int, str, int]] = {}  # "topic:path" -> (byte, dtype, n)
        start = 0
        for topic, msg in templates:
            data = np.frombuffer(serialize(topic, msg), np.uint8)
            end = self._walk(TOPIC[topic].msgtype, msg, 0, f"{topic}:", start + 4)
            if end + 4 != len(data):
                raise AssertionError(f"{topic}: layout {end + 4} B, rosbags {len(data)} B")
            self.topics.append(topic)
            self.spans.append((start, start + len(data)))
            parts.append(data)
            start += len(data)
        self.template = np.concatenate(parts)
        self._plans: dict[tuple, tuple] = {}

    def _walk(self, msgtype: str, obj, pos: int, prefix: str, base_byte: int) -> int:
        """Record the numeric fields of ``obj`` from payload offset ``pos`` (its payload
        starts at byte ``base_byte`` of the row); returns the offset after it."""
        from rosbags.typesys.base import Nodetype

        for name, (kind, spec) in typestore().fielddefs[msgtype][1]:
            value, path = getattr(obj, name), prefix + name
            if kind == Nodetype.NAME:
                pos = self._walk(spec, value, pos, path + ".", base_byte)
                continue
            count, inner = 1, (kind, spec)
            if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
                inner = spec[0]
                count = spec[1] if kind == Nodetype.ARRAY else len(value)
                if kind == Nodetype.SEQUENCE:
                    pos = (pos + 3) & ~3
                    pos += 4
                if inner[0] == Nodetype.NAME:
                    for k in range(count):
                        pos = self._walk(inner[1], value[k], pos, f"{path}.{k}.", base_byte)
                    continue
            base = inner[1][0]
            if base == "string":
                for text in value if kind != Nodetype.BASE else [value]:
                    pos = ((pos + 3) & ~3) + 4 + len(text.encode()) + 1
                continue
            size = _SIZES[base]
            if count:
                pos = (pos + size - 1) & ~(size - 1)
            self.fields[path] = (base_byte + pos, _DTYPES[base], count)
            pos += size * count
        return pos

    def pack(
        self,
        t_us: np.ndarray,
        epoch_us: int,
        stamps: list[str],
        floats: list[str],
        values: np.ndarray | None,
    ) -> list:
        """Rows ``t_us`` written into the templates: each builtin_interfaces/Time of
        ``stamps`` ("topic:path") the time ``epoch_us + t_us``, each float64 field of
        ``floats`` the column of ``values`` (n, len(floats)) at its place. Returns
        [(t_us, topic, CDR bytes)], row by row."""
        key = (tuple(stamps), tuple(floats))
        plan = self._plans.get(key)
        if plan is None:
            for path in floats:
                if self.fields[path][1:] != ("<f8", 1):
                    raise ValueError(f"{path}: not one float64")
            plan = self._plans[key] = (
                np.array([self.fields[f"{p}.sec"][0] for p in stamps], np.int64),
                np.array([self.fields[f"{p}.nanosec"][0] for p in stamps], np.int64),
                np.array([self.fields[p][0] for p in floats], np.int64),
            )
        t_us = np.asarray(t_us, np.int64)
        if values is None:
            values = np.zeros((len(t_us), 0))
        out = _fill(
            self.template,
            t_us,
            epoch_us,
            *plan[:2],
            np.ascontiguousarray(values, np.float64),
            plan[2],
        )
        times = t_us.tolist()
        return [
            (times[i], topic, row[a:b].tobytes())
            for i, row in enumerate(out)
            for topic, (a, b) in zip(self.topics, self.spans)
        ]


@njit(cache=True)
def _fill(template, t_us, epoch_us, sec_at, ns_at, values, float_at):
    """The rows of :meth:`FixedLayout.pack` (n, len(template)) uint8: compiled, since
    numpy's per-call overhead made a few rows cost as much as a thousand."""
    n, m = t_us.size, template.size
    out = np.empty((n, m), np.uint8)
    word = np.empty(1, np.int64)
    half = word.view(np.int32)
    bits = word.view(np.uint8)
    real = word.view(np.float64)
    for i in range(n):
        out[i, :] = template
        t = epoch_us + t_us[i]
        word[0] = 0
        half[0] = t // 1_000_000
        for off in sec_at:
            out[i, off : off + 4] = bits[:4]
        half[0] = (t % 1_000_000) * 1000  # < 2^31: int32 and uint32 bits agree
        for off in ns_at:
            out[i, off : off + 4] = bits[:4]
        for j in range(float_at.size):
            real[0] = values[i, j]
            off = float_at[j]
            out[i, off : off + 8] = bits
    return out


def imu_covariances(meta: dict) -> tuple[np.ndarray, np.ndarray]:
    """(angular velocity, linear acceleration) covariance diagonals (3 x 3 row-major) of
    one IMU sample: the white noise's per-sample variance (density^2 x rate, or the
    preset's per-sample sigma^2), as ROS IMU drivers fill them; biases are not in them."""
    from fwavsim.config.schema import ImuConfig
    from fwavsim.sensors.imu import imu_noise

    imu = ImuConfig.model_validate(meta["config"]["sensors"]["imu"])
    n = imu_noise(imu)
    gyro = n.gyro_sigma if n.gyro_sigma is not None else n.gyro_noise_density * imu.rate_hz**0.5
    acc = n.accel_sigma if n.accel_sigma is not None else n.accel_noise_density * imu.rate_hz**0.5
    return np.diag([gyro**2] * 3).reshape(-1), np.diag([acc**2] * 3).reshape(-1)


class Messages:
    """Builds every topic's messages for the episode of ``meta`` (its ``meta.json``
    content; :func:`fwavsim.pipeline.episode_meta`): each builder returns
    ``[(topic, message), ...]`` for one row or file of a stream."""

    def __init__(
        self, meta: dict, *, start_epoch_s: float | None = None, camera_info: dict | None = None
    ):
        cfg = meta["config"]
        if start_epoch_s is None:
            start_epoch_s = (cfg.get("bridge") or {}).get("start_epoch_s", DEFAULT_START_EPOCH_S)
        self.epoch_us = round(start_epoch_s * 1e6)
        self.meta = meta
        sensors = cfg["sensors"]
        self.mounts = sensor_mounts(meta)
        self.imu_cov = imu_covariances(meta) if sensors.get("imu") is not None else None
        lidar = sensors.get("lidar")
        self.lidar_period_s = 1.0 / lidar["rate_hz"] if lidar is not None else 0.0
        self.classes = {c.id: c.rgb for c in CLASSES}
        self.camera_info = camera_info
        self._layouts: dict[str, FixedLayout] = {}

    # ---------------------------------------------------------------- basics
    def stamp(self, t_us: int):
        """The ``builtin_interfaces/Time`` of sim time ``t_us`` [us]: ``start_epoch_s`` plus it."""
        t = self.epoch_us + int(t_us)
        return T["builtin_interfaces/msg/Time"](sec=t // 1_000_000, nanosec=t % 1_000_000 * 1000)

    def header(self, t_us: int, frame: str):
        """A ``std_msgs/Header`` stamped at sim time ``t_us`` [us] (:meth:`stamp`) in ``frame``."""
        return T["std_msgs/msg/Header"](stamp=self.stamp(t_us), frame_id=frame)

    def stamp_us(self, stamp) -> int:
        """Sim time [us] of a message stamp (inverse of :meth:`stamp`, to the microsecond)."""
        return stamp.sec * 1_000_000 + round(stamp.nanosec / 1000) - self.epoch_us

    def bag_time_ns(self, t_us: int) -> int:
        """A message's bag (and DDS source) timestamp [ns]: its stamp."""
        return (self.epoch_us + int(t_us)) * 1000

    def _tf(self, t_us: int, parent: str, child: str, p, q_wxyz):
        return T["geometry_msgs/msg/TransformStamped"](
            header=self.header(t_us, parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=_vec(*p), rotation=_quat(*q_wxyz)
            ),
        )

    # ---------------------------------------------------------------- builders
    def clock(self, t_us: int) -> list:
        """/clock at sim time ``t_us`` [us]: [(topic, message)]."""
        return [("/clock", T["rosgraph_msgs/msg/Clock"](clock=self.stamp(t_us)))]

    def static_tf(self, t_us: int) -> list:
        """/tf_static stamped at ``t_us`` [us]: the identity ``map -> odom`` and each sensor
        mount in ``base_link`` (FLU) [m] (:func:`fwavsim.io.export.sensor_mounts`)."""
        transforms = [self._tf(t_us, "map", "odom", (0, 0, 0), (1, 0, 0, 0))]
        transforms += [
            self._tf(t_us, "base_link", name, m[:3, 3], _wxyz(m[:3, :3]))
            for name, m in self.mounts.items()
        ]
        return [("/tf_static", T["tf2_msgs/msg/TFMessage"](transforms=transforms))]

    def state(self, t_us: int, s: dict[str, np.ndarray], i: int) -> list:
        """The ground-truth topics of state row ``i`` of columns ``s``."""
        qw, qx, qy, qz = (float(s[c][i]) for c in ("qw", "qx", "qy", "qz"))
        p = (float(s["px"][i]), float(s["py"][i]), float(s["pz"][i]))
        # Odometry's twist is in the child frame: the world velocity rotated into the body;
        # the angular velocity is already the body's.
        v_body = body_velocity(np.array([[qw, qx, qy, qz, s["vx"][i], s["vy"][i], s["vz"][i]]]))[0]
        zero36 = np.zeros(36)
        odom = T["nav_msgs/msg/Odometry"](
            header=self.header(t_us, "odom"),
            child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                    orientation=_quat(qw, qx, qy, qz),
                ),
                covariance=zero36,
            ),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](
                    linear=_vec(*v_body), angular=_vec(s["wx"][i], s["wy"][i], s["wz"][i])
                ),
                covariance=zero36,
            ),
        )
        com = (s["com_x"][i], s["com_y"][i], s["com_z"][i])
        out = [
            (
                "/tf",
                T["tf2_msgs/msg/TFMessage"](
                    transforms=[
                        self._tf(t_us, "odom", "base_link", p, (qw, qx, qy, qz)),
                        self._tf(t_us, "odom", "cog", com, (1.0, 0.0, 0.0, 0.0)),
                    ]
                ),
            ),
            ("/ground_truth/odometry", odom),
            (
                "/wind",
                T["geometry_msgs/msg/Vector3Stamped"](
                    header=self.header(t_us, "odom"),
                    vector=_vec(s["wind_body_x"][i], s["wind_body_y"][i], s["wind_body_z"][i]),
                ),
            ),
        ]
        for w, side in (("l", "left"), ("r", "right")):
            out.append(
                (
                    f"/wing/{side}/wrench",
                    T["geometry_msgs/msg/WrenchStamped"](
                        header=self.header(t_us, "cog"),
                        wrench=T["geometry_msgs/msg/Wrench"](
                            force=_vec(*(s[f"force_{w}_{a}"][i] for a in "xyz")),
                            torque=_vec(*(s[f"torque_{w}_{a}"][i] for a in "xyz")),
                        ),
                    ),
                )
            )
        return out

    # ---------------------------------------------------------------- batches
    def _rows(
        self, kind: str, t_us, templates, stamps: list[str], floats: list[str], values
    ) -> list:
        """Rows of ``kind`` packed into the layout of ``templates()`` [(topic, message of
        the first row)], made once (:meth:`FixedLayout.pack`)."""
        if kind not in self._layouts:
            self._layouts[kind] = FixedLayout(templates())
        return self._layouts[kind].pack(t_us, self.epoch_us, stamps, floats, values)

    def clock_rows(self, t_us: np.ndarray) -> list:
        """/clock at each of ``t_us``: [(t_us, topic, CDR bytes)]."""
        if not len(t_us):
            return []
        return self._rows(
            "clock", t_us, lambda: self.clock(int(t_us[0])), ["/clock:clock"], [], None
        )

    def state_rows(self, t_us: np.ndarray, x: np.ndarray) -> list:
        """The ground-truth topics of the state rows ``t_us``, ``x`` (n, len(STATE_NEEDS))
        their columns in :data:`STATE_NEEDS` order, row by row: [(t_us, topic, CDR
        bytes)]; the bytes of :meth:`state`, serialised."""
        if not len(t_us):
            return []
        values = np.concatenate([x[:, _STATE_SOURCES], body_velocity(x[:, _Q_V])], axis=1)
        return self._rows(
            "state",
            t_us,
            lambda: self.state(int(t_us[0]), _first(x, STATE_NEEDS), 0),
            _STATE_STAMPS,
            _STATE_PATHS,
            values,
        )

    def imu_rows(self, t_us: np.ndarray, x: np.ndarray) -> list:
        """/imu for the IMU rows ``t_us``, ``x`` (n, 6) their columns in
        :data:`IMU_NEEDS` order: [(t_us, topic, CDR bytes)]."""
        if not len(t_us):
            return []
        return self._rows(
            "imu",
            t_us,
            lambda: self.imu(int(t_us[0]), _first(x, IMU_NEEDS), 0),
            ["/imu:header.stamp"],
            _IMU_PATHS,
            x,
        )

    def serialized(self, t_us: int, messages: list) -> list:
        """[(topic, message)] of one time as [(t_us, topic, CDR bytes)]."""
        return [(int(t_us), topic, serialize(topic, msg)) for topic, msg in messages]

    # ---------------------------------------------------------------- one message
    def imu(self, t_us: int, s: dict[str, np.ndarray], i: int) -> list:
        """/imu of IMU row ``i`` of columns ``s``: rate [rad/s] and specific force [m/s^2] in
        the ``imu`` frame, no orientation (REP-145), white-noise covariances."""
        gyro_cov, acc_cov = self.imu_cov
        return [
            (
                "/imu",
                T["sensor_msgs/msg/Imu"](
                    header=self.header(t_us, "imu"),
                    orientation=_quat(1.0, 0.0, 0.0, 0.0),
                    orientation_covariance=np.array(
                        [-1.0, 0, 0, 0, 0, 0, 0, 0, 0]
                    ),  # none (REP-145)
                    angular_velocity=_vec(s["gx"][i], s["gy"][i], s["gz"][i]),
                    angular_velocity_covariance=gyro_cov,
                    linear_acceleration=_vec(s["ax"][i], s["ay"][i], s["az"][i]),
                    linear_acceleration_covariance=acc_cov,
                ),
            )
        ]

    def scan(self, t_us: int, scan: dict) -> list:
        """A LiDAR scan (:meth:`fwavsim.io.reader.Episode.scan`'s dict) as its cloud and its
        box markers."""
        pts = scan["points"]
        cloud = np.zeros(len(pts), POINT_DTYPE)
        for k, name in enumerate(("x", "y", "z", "intensity")):
            cloud[name] = pts[:, k]
        cloud["time"] = scan["time_offset_s"]
        cloud["ring"], cloud["label"] = scan["ring"], scan["class_id"]
        cloud["instance"] = scan["instance"]
        fields = [
            T["sensor_msgs/msg/PointField"](
                name=n,
                offset=POINT_DTYPE.fields[n][1],
                datatype=_POINTFIELD_TYPE[POINT_DTYPE.fields[n][0].str],
                count=1,
            )
            for n in POINT_DTYPE.names
        ]
        msg = T["sensor_msgs/msg/PointCloud2"](
            header=self.header(t_us, "lidar"),
            height=1,
            width=len(cloud),
            fields=fields,
            is_bigendian=False,
            point_step=POINT_DTYPE.itemsize,
            row_step=POINT_DTYPE.itemsize * len(cloud),
            data=np.frombuffer(cloud.tobytes(), np.uint8),
            is_dense=True,
        )
        return [("/lidar/points", msg), ("/lidar/boxes", self._boxes(t_us, scan["boxes"]))]

    def _boxes(self, t_us: int, boxes: list[dict]):
        """Each box of a scan (boxes.csv rows, lidar frame) as a CUBE marker lasting one
        scan period."""
        life_s = self.lidar_period_s
        life = T["builtin_interfaces/msg/Duration"](sec=int(life_s), nanosec=int(life_s % 1 * 1e9))
        empty = np.zeros(0, np.uint8)
        markers = []
        for b in boxes:
            rgb = self.classes.get(int(b["class_id"]), (0.5, 0.5, 0.5))
            markers.append(
                _MARKER(
                    header=self.header(t_us, "lidar"),
                    ns=b["class"],
                    id=int(b["instance"]),
                    type=_MARKER.CUBE,
                    action=_MARKER.ADD,
                    pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](
                            x=float(b["cx"]), y=float(b["cy"]), z=float(b["cz"])
                        ),
                        orientation=_quat(b["qw"], b["qx"], b["qy"], b["qz"]),
                    ),
                    scale=_vec(b["sx"], b["sy"], b["sz"]),
                    color=T["std_msgs/msg/ColorRGBA"](
                        r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=0.4
                    ),
                    lifetime=life,
                    frame_locked=False,
                    points=[],
                    colors=[],
                    texture_resource="",
                    texture=T["sensor_msgs/msg/CompressedImage"](
                        header=self.header(t_us, "lidar"), format="", data=empty
                    ),
                    uv_coordinates=[],
                    text="",
                    mesh_resource="",
                    mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=empty),
                    mesh_use_embedded_materials=False,
                )
            )
        return T["visualization_msgs/msg/MarkerArray"](markers=markers)

    def _image(self, t_us: int, img: np.ndarray, encoding: str):
        h, w = img.shape[:2]
        data = np.ascontiguousarray(img)
        return T["sensor_msgs/msg/Image"](
            header=self.header(t_us, "camera_optical"),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=data.strides[0],
            data=np.frombuffer(data.tobytes(), np.uint8),
        )

    def frame(self, t_us: int, frame: dict) -> list:
        """A camera frame (:meth:`fwavsim.io.reader.Episode.frame`'s dict) as its image,
        camera_info and, where present, depth and segmentation images."""
        rgb = frame["rgb"]
        h, w = rgb.shape[:2]
        k = np.array(self.camera_info["K"], float)
        out = [
            ("/camera/image_raw", self._image(t_us, rgb, "rgb8")),
            (
                "/camera/camera_info",
                T["sensor_msgs/msg/CameraInfo"](
                    header=self.header(t_us, "camera_optical"),
                    height=h,
                    width=w,
                    distortion_model="plumb_bob",
                    d=np.zeros(5),
                    k=k.reshape(-1),
                    r=np.eye(3).reshape(-1),
                    p=np.hstack([k, np.zeros((3, 1))]).reshape(-1),
                    binning_x=0,
                    binning_y=0,
                    roi=T["sensor_msgs/msg/RegionOfInterest"](
                        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                    ),
                ),
            ),
        ]
        if "depth_m" in frame:
            depth = frame["depth_m"].astype("<f4")
            depth = np.where(depth > 0, depth, np.float32(np.nan))  # REP-118: NaN = no return
            out.append(("/camera/depth/image_raw", self._image(t_us, depth, "32FC1")))
        if "class_id" in frame:
            out.append(
                (
                    "/camera/segmentation/class",
                    self._image(t_us, frame["class_id"].astype(np.uint8), "mono8"),
                )
            )
            out.append(
                (
                    "/camera/segmentation/instance",
                    self._image(t_us, frame["instance"].astype("<u2"), "mono16"),
                )
            )
        return out


def topics_for(meta: dict) -> list[Topic]:
    """The topics an episode of ``meta`` publishes (its outgoing topics with their
    streams present)."""
    sensors = meta["config"]["sensors"]
    cam = sensors.get("camera")
    have = {
        "state": True,
        "imu": sensors.get("imu") is not None,
        "lidar": sensors.get("lidar") is not None,
        "camera": cam is not None,
        "camera.depth": bool(cam and cam.get("depth")),
        "camera.segmentation": bool(cam and cam.get("segmentation")),
    }
    return [t for t in TOPICS if t.direction == "out" and have[t.needs]]


def _state_rate_hz(cfg: dict) -> float:
    return cfg["logging"]["state_rate_hz"] or 1.0 / cfg["sim"]["dt_s"]


def ground_truth_every(cfg: dict) -> int:
    """Every how many state rows the ground-truth topics go out, for episode
    configuration ``cfg`` (its JSON form; ``bridge.ground_truth_rate_hz``)."""
    rate = (cfg.get("bridge") or {}).get("ground_truth_rate_hz")
    return round(_state_rate_hz(cfg) / rate) if rate else 1


def topic_rates(cfg: dict) -> dict[str, float | None]:
    """Each outgoing topic's rate [Hz] for episode configuration ``cfg`` (its JSON form;
    None: once, latched)."""
    sensors = cfg["sensors"]
    by_stream = {
        "state": _state_rate_hz(cfg) / ground_truth_every(cfg),
        "imu": (sensors.get("imu") or {}).get("rate_hz"),
        "lidar": (sensors.get("lidar") or {}).get("rate_hz"),
        "camera": (sensors.get("camera") or {}).get("rate_hz"),
    }
    rates = {}
    for t in TOPICS:
        if t.direction == "out":
            rates[t.name] = by_stream[t.needs.split(".")[0]]
    rates["/clock"] = cfg["controller"]["rate_hz"]
    rates["/tf_static"] = None
    return rates


QOS_WORDS = {
    "sensor": "best effort",
    "reliable": "reliable",
    "tf": "reliable (100)",
    "static": "reliable, latched",
    "command": "reliable",
}


def serialize(topic: str, msg) -> bytes:
    """``msg`` of ``topic`` as CDR (little endian, with its 4-byte encapsulation header)."""
    return bytes(typestore().serialize_cdr(msg, TOPIC[topic].msgtype))
