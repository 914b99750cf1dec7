"""An episode as a ROS 2 bag: a rosbag2 directory (``metadata.yaml`` + MCAP, CDR
messages with their schemas embedded) that ``ros2 bag play``, Foxglove and the ``mcap``
and ``rosbags`` readers open. Written with ``rosbags`` (pure Python, no ROS install).

Topics (frames: ``world`` z-up, ``base_link`` the fuselage FLU, ``cog`` the vehicle's
centre of mass with world axes, ``imu``, ``lidar``, ``camera_optical``):

==========================  ===========================  =================================
topic                       type                         from
==========================  ===========================  =================================
/ground_truth/odometry      nav_msgs/msg/Odometry        state rows (twist in base_link)
/tf                         tf2_msgs/msg/TFMessage       world -> base_link and
                                                         world -> cog, each state row
/tf_static                  tf2_msgs/msg/TFMessage       base_link -> imu, lidar,
                                                         camera_optical (nominal mounts;
                                                         transient-local, latched)
/wing/left/wrench           geometry_msgs/msg/           the left wing's aerodynamic force
                            WrenchStamped                and torque about the CoM (frame
                                                         cog), each state row
/wing/right/wrench          geometry_msgs/msg/...        the right wing
/wind                       geometry_msgs/msg/           wind at the body (world frame)
                            Vector3Stamped
/imu                        sensor_msgs/msg/Imu          imu rows (no orientation: cov -1)
/lidar/points               sensor_msgs/msg/PointCloud2  scans: x y z intensity time ring
                                                         instance class, float32
/lidar/boxes                visualization_msgs/msg/      each scan's ground-truth boxes
                            MarkerArray                  (frame lidar; CUBE markers, ns
                                                         the class, id the instance)
/camera/image_raw           sensor_msgs/msg/Image        rgb8 frames
/camera/camera_info         sensor_msgs/msg/CameraInfo   K, P, no distortion
==========================  ===========================  =================================

Message stamps (and bag timestamps) are the episode's simulated time.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from fwavsim.io.export import sensor_mounts
from fwavsim.io.reader import Episode
from fwavsim.world.semantics import CLASSES

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
T = TYPESTORE.types
_MARKER = T["visualization_msgs/msg/Marker"]
# State columns the wing wrenches and the cog frame come from.
WRENCH_COLUMNS = [f"{q}_{w}_{a}" for q in ("force", "torque") for w in "lr" for a in "xyz"] + [
    "com_x", "com_y", "com_z"]  # fmt: skip
POINT_FIELDS = ("x", "y", "z", "intensity", "time", "ring", "instance", "class_id")
_INFINITE = QosTime(sec=2147483647, nsec=4294967295)
# /tf_static as tf2's static broadcaster offers it: reliable, transient local (latched).
STATIC_QOS = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                 _INFINITE, _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False)  # fmt: skip


def _stamp(t_us: int):
    return T["builtin_interfaces/msg/Time"](
        sec=int(t_us // 1_000_000), nanosec=int(t_us % 1_000_000) * 1000
    )


def _header(t_us: int, frame: str):
    return T["std_msgs/msg/Header"](stamp=_stamp(t_us), frame_id=frame)


def _vec(x, y, z):
    return T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))


def _quat(q_wxyz):
    w, x, y, z = (float(v) for v in q_wxyz)
    return T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)


def _tf(t_us: int, parent: str, child: str, p, q_wxyz):
    return T["geometry_msgs/msg/TransformStamped"](
        header=_header(t_us, parent),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](translation=_vec(*p), rotation=_quat(q_wxyz)),
    )


def _wxyz(rot: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(rot).as_quat()
    return np.array([w, x, y, z])


def _box_markers(t_us: int, boxes: list[dict], classes: dict[int, tuple], life_s: float):
    """Each box of a scan (boxes.csv rows, lidar frame) as a CUBE marker lasting
    ``life_s`` [s]."""
    life = T["builtin_interfaces/msg/Duration"](sec=int(life_s), nanosec=int(life_s % 1 * 1e9))
    markers = []
    for b in boxes:
        rgb = classes.get(int(b["class_id"]), (0.5, 0.5, 0.5))
        markers.append(T["visualization_msgs/msg/Marker"](
            header=_header(t_us, "lidar"), ns=b["class"], id=int(b["instance"]),
            type=_MARKER.CUBE, action=_MARKER.ADD,
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=float(b["cx"]), y=float(b["cy"]),
                                                      z=float(b["cz"])),
                orientation=_quat([b["qw"], b["qx"], b["qy"], b["qz"]])),
            scale=_vec(b["sx"], b["sy"], b["sz"]),
            color=T["std_msgs/msg/ColorRGBA"](r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]),
                                              a=0.4),
            lifetime=life, frame_locked=False, points=[], colors=[], texture_resource="",
            texture=T["sensor_msgs/msg/CompressedImage"](header=_header(t_us, "lidar"),
                                                         format="", data=np.zeros(0, np.uint8)),
            uv_coordinates=[], text="", mesh_resource="",
            mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
            mesh_use_embedded_materials=False,
        ))  # fmt: skip
    return T["visualization_msgs/msg/MarkerArray"](markers=markers)


def export_rosbag2(episode: Episode, out_dir: str | Path) -> Path:
    """Write ``episode`` as a rosbag2 (MCAP) directory ``out_dir`` (must not exist)."""
    out = Path(out_dir)
    with Writer(out, version=8, storage_plugin=StoragePlugin.MCAP) as bag:

        def conn(topic, msgtype):
            return bag.add_connection(topic, msgtype, typestore=TYPESTORE)

        def put(c, t_us, msg):
            bag.write(c, int(t_us) * 1000, TYPESTORE.serialize_cdr(msg, c.msgtype))

        s = episode.require("state", WRENCH_COLUMNS)
        odo, tf = (
            conn("/ground_truth/odometry", "nav_msgs/msg/Odometry"),
            conn("/tf", "tf2_msgs/msg/TFMessage"),
        )
        mounts = sensor_mounts(episode.meta)
        if mounts:
            static = bag.add_connection("/tf_static", "tf2_msgs/msg/TFMessage",
                                        typestore=TYPESTORE,
                                        offered_qos_profiles=[STATIC_QOS])  # fmt: skip
            t0 = int(s["t_us"][0])
            put(static, t0, T["tf2_msgs/msg/TFMessage"](transforms=[
                _tf(t0, "base_link", name, m[:3, 3], _wxyz(m[:3, :3]))
                for name, m in mounts.items()]))  # fmt: skip
        wings = {
            w: conn(f"/wing/{name}/wrench", "geometry_msgs/msg/WrenchStamped")
            for w, name in (("l", "left"), ("r", "right"))
        }
        wind = conn("/wind", "geometry_msgs/msg/Vector3Stamped")
        zero36 = np.zeros(36)
        for i, t in enumerate(s["t_us"]):
            q = T["geometry_msgs/msg/Quaternion"](
                x=float(s["qx"][i]), y=float(s["qy"][i]), z=float(s["qz"][i]), w=float(s["qw"][i])
            )
            p = T["geometry_msgs/msg/Point"](
                x=float(s["px"][i]), y=float(s["py"][i]), z=float(s["pz"][i])
            )
            # Odometry twist is in the child frame: rotate the world velocity into the body.
            qw, qx, qy, qz = s["qw"][i], s["qx"][i], s["qy"][i], s["qz"][i]
            r = np.array(
                [
                    [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
                    [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
                    [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)],
                ]
            )
            v_body = r.T @ np.array([s["vx"][i], s["vy"][i], s["vz"][i]])
            twist = T["geometry_msgs/msg/Twist"](
                linear=_vec(*v_body), angular=_vec(s["wx"][i], s["wy"][i], s["wz"][i])
            )
            put(
                odo,
                t,
                T["nav_msgs/msg/Odometry"](
                    header=_header(t, "world"),
                    child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](
                        pose=T["geometry_msgs/msg/Pose"](position=p, orientation=q),
                        covariance=zero36,
                    ),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=twist, covariance=zero36
                    ),
                ),
            )
            com = (s["com_x"][i], s["com_y"][i], s["com_z"][i])
            put(tf, t, T["tf2_msgs/msg/TFMessage"](transforms=[
                _tf(t, "world", "base_link", (p.x, p.y, p.z), (qw, qx, qy, qz)),
                _tf(t, "world", "cog", com, (1.0, 0.0, 0.0, 0.0))]))  # fmt: skip
            for w, c in wings.items():
                f = [s[f"force_{w}_{a}"][i] for a in "xyz"]
                m = [s[f"torque_{w}_{a}"][i] for a in "xyz"]
                put(
                    c,
                    t,
                    T["geometry_msgs/msg/WrenchStamped"](
                        header=_header(t, "cog"),
                        wrench=T["geometry_msgs/msg/Wrench"](force=_vec(*f), torque=_vec(*m)),
                    ),
                )
            put(
                wind,
                t,
                T["geometry_msgs/msg/Vector3Stamped"](
                    header=_header(t, "world"),
                    vector=_vec(s["wind_body_x"][i], s["wind_body_y"][i], s["wind_body_z"][i]),
                ),
            )
        rows = episode.meta.get("rows", {})
        if "imu" in rows:
            imu, c = episode.table("imu"), conn("/imu", "sensor_msgs/msg/Imu")
            cov = np.zeros(9)
            no_orientation = np.array([-1.0, 0, 0, 0, 0, 0, 0, 0, 0])
            for i, t in enumerate(imu["t_us"]):
                put(
                    c,
                    t,
                    T["sensor_msgs/msg/Imu"](
                        header=_header(t, "imu"),
                        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                        orientation_covariance=no_orientation,
                        angular_velocity=_vec(imu["gx"][i], imu["gy"][i], imu["gz"][i]),
                        angular_velocity_covariance=cov,
                        linear_acceleration=_vec(imu["ax"][i], imu["ay"][i], imu["az"][i]),
                        linear_acceleration_covariance=cov,
                    ),
                )
        if "lidar" in rows:
            index, c = episode.table("lidar"), conn("/lidar/points", "sensor_msgs/msg/PointCloud2")
            fields = [
                T["sensor_msgs/msg/PointField"](name=n, offset=4 * k, datatype=7, count=1)
                for k, n in enumerate(POINT_FIELDS)
            ]  # 7: FLOAT32
            boxes_c = conn("/lidar/boxes", "visualization_msgs/msg/MarkerArray")
            classes = {c.id: c.rgb for c in CLASSES}
            life_s = 1.0 / episode.meta["config"]["sensors"]["lidar"]["rate_hz"]
            for i, t in enumerate(index["t_us"]):
                scan = episode.scan(i)
                put(boxes_c, t, _box_markers(t, scan["boxes"], classes, life_s))
                cloud = np.column_stack(
                    [
                        scan["points"],
                        scan["time_offset_s"],
                        scan["ring"],
                        scan["instance"],
                        scan["class_id"],
                    ]
                ).astype("<f4")
                put(
                    c,
                    t,
                    T["sensor_msgs/msg/PointCloud2"](
                        header=_header(t, "lidar"),
                        height=1,
                        width=len(cloud),
                        fields=fields,
                        is_bigendian=False,
                        point_step=32,
                        row_step=32 * len(cloud),
                        data=np.frombuffer(cloud.tobytes(), np.uint8),
                        is_dense=True,
                    ),
                )
        if "camera" in rows:
            index = episode.table("camera")
            img_c = conn("/camera/image_raw", "sensor_msgs/msg/Image")
            info_c = conn("/camera/camera_info", "sensor_msgs/msg/CameraInfo")
            info = json.loads((episode.path / "camera" / "camera_info.json").read_text())
            k = np.array(info["K"])
            p_mat = np.hstack([k, np.zeros((3, 1))]).reshape(-1)
            for i, t in enumerate(index["t_us"]):
                rgb = episode.frame(i)["rgb"]
                h, w = rgb.shape[:2]
                put(
                    img_c,
                    t,
                    T["sensor_msgs/msg/Image"](
                        header=_header(t, "camera_optical"),
                        height=h,
                        width=w,
                        encoding="rgb8",
                        is_bigendian=0,
                        step=3 * w,
                        data=rgb.reshape(-1),
                    ),
                )
                put(
                    info_c,
                    t,
                    T["sensor_msgs/msg/CameraInfo"](
                        header=_header(t, "camera_optical"),
                        height=h,
                        width=w,
                        distortion_model="plumb_bob",
                        d=np.zeros(5),
                        k=k.reshape(-1),
                        r=np.eye(3).reshape(-1),
                        p=p_mat,
                        binning_x=0,
                        binning_y=0,
                        roi=T["sensor_msgs/msg/RegionOfInterest"](
                            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                        ),
                    ),
                )
    return out
