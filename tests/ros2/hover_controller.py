"""An external controller as an rclpy node, for the lockstep tests: on each /clock it
answers the bridge with a command stamped with that tick.

- ``wingbeat``: fwavsim's own hover PID (built from CONFIG as the onboard one is) run on
  /ground_truth/odometry, sent as a sensor_msgs/JointState wingbeat command;
- ``setpoint``: a geometry_msgs/PoseStamped hover setpoint at ``--target`` at each input
  tick (``--every`` clock ticks).

Prints ``ready`` once subscribed; stops on SIGTERM or ``--idle`` seconds without /clock."""

from __future__ import annotations

import argparse
import json
import signal
import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from fwavsim.config.loader import episode_from_dict
from fwavsim.control.reference import HoverReference
from fwavsim.io.ros2.messages import WINGBEAT_FIELDS
from fwavsim.pipeline import build_episode
from fwavsim.sim.simulator import VehicleState


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=["wingbeat", "setpoint"])
    ap.add_argument("config")
    ap.add_argument("--target", type=float, nargs=3, default=None)
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--idle", type=float, default=3.0)
    args = ap.parse_args()
    cfg = episode_from_dict(json.loads(Path(args.config).read_text()))
    epoch_ns = round(cfg.bridge.start_epoch_s * 1e9)
    rclpy.init()
    # rclpy's EventsExecutor: the default executor's spin_once took ~0.5 ms a message here,
    # too slow for a 1 kHz IMU beside the simulation on two cores.
    executor = EventsExecutor()
    node = rclpy.create_node("fwavsim_test_controller")
    qos = QoSProfile(depth=10)
    odom: list = [None]
    ticks = [0]
    last = [time.monotonic()]
    if args.mode == "wingbeat":
        setup = build_episode(cfg, 0)
        controller = setup.controller  # the onboard controller's twin, with its trim
        hover = HoverReference(cfg.reference.position_m)
        pub = node.create_publisher(JointState, "/fwavsim/wingbeat_command/joint_state", qos)
    else:
        pub = node.create_publisher(PoseStamped, "/fwavsim/setpoint/pose", qos)

    def on_odom(msg: Odometry) -> None:
        odom[0] = msg

    def on_clock(msg: Clock) -> None:
        last[0] = time.monotonic()
        k = ticks[0]
        ticks[0] += 1
        # Sim time, as the bridge's own controller sees it: the stamp less the start epoch.
        t_s = (msg.clock.sec * 10**9 + msg.clock.nanosec - epoch_ns) / 1e9
        if args.mode == "setpoint":
            if k % args.every:
                return
            out = PoseStamped()
            out.header.stamp = msg.clock
            out.header.frame_id = "map"
            out.pose.position.x, out.pose.position.y, out.pose.position.z = args.target
            out.pose.orientation.w = 1.0
            pub.publish(out)
            return
        o = odom[0]
        if o is None:
            return  # no state yet: the bridge's onboard controller flies
        q = o.pose.pose.orientation
        qv = np.array([q.w, q.x, q.y, q.z])
        w, x, y, z = qv
        rot = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        lin, ang, p = o.twist.twist.linear, o.twist.twist.angular, o.pose.pose.position
        state = VehicleState(
            np.array([p.x, p.y, p.z]),
            qv,
            rot @ np.array([lin.x, lin.y, lin.z]),  # twist is in base_link
            np.array([ang.x, ang.y, ang.z]),
        )
        command = controller.update(t_s, state, hover.sample(t_s))
        out = JointState()
        out.header.stamp = msg.clock
        out.name = list(WINGBEAT_FIELDS)
        out.position = [float(v) for v in command.as_array()]
        pub.publish(out)

    node.create_subscription(Odometry, "/ground_truth/odometry", on_odom, qos)
    node.create_subscription(Clock, "/clock", on_clock, qos)
    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    executor.add_node(node)
    print("ready", flush=True)
    while not stop[0] and time.monotonic() - last[0] < args.idle + 30 * (ticks[0] == 0):
        executor.spin_once(timeout_sec=0.05)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
