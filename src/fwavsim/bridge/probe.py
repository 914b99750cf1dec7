"""A ROS 2 node (rclpy) for ``fwavsim bench --bridge``, in one of two roles:

- ``python -m fwavsim.bridge.probe TOPIC OUT.json`` times TOPIC's messages as a user's
  subscriber sees them, and on SIGTERM (or ``--idle`` s after the last message) writes
  ``[[stamp_ns, receive time (time.time(), s)], ...]``; sensor topics are taken best
  effort, as a ROS user would (qos_profile_sensor_data);
- ``--answer V1 ... V8`` (TOPIC /clock) answers each /clock with that wingbeat command
  as a JointState stamped with it: the quickest possible lockstep controller, whose round
  trip is the bridge's and the middleware's latency.

It prints ``ready`` once subscribed. Needs the ros-test extra (rclpy)."""

from __future__ import annotations

import argparse
import json
import signal
import time

TYPES = {
    "/imu": ("sensor_msgs.msg", "Imu"),
    "/clock": ("rosgraph_msgs.msg", "Clock"),
    "/ground_truth/odometry": ("nav_msgs.msg", "Odometry"),
}


def main() -> None:
    """Command line entry (see the module docstring): subscribe to TOPIC, record each
    message's stamp [ns] and receive time [s], optionally answer /clock, write OUT.json."""
    import importlib

    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile, qos_profile_sensor_data

    ap = argparse.ArgumentParser()
    ap.add_argument("topic", choices=sorted(TYPES))
    ap.add_argument("out")
    ap.add_argument("--idle", type=float, default=2.0)
    ap.add_argument("--answer", type=float, nargs=8, default=None)
    args = ap.parse_args()
    module, name = TYPES[args.topic]
    msg_type = getattr(importlib.import_module(module), name)
    rclpy.init()
    executor = EventsExecutor()  # the default executor is ~0.5 ms a message on 2 cores
    node = rclpy.create_node("fwavsim_probe")
    got: list[list] = []
    last = [None]

    answer = None
    if args.answer is not None:
        from sensor_msgs.msg import JointState

        from fwavsim.io.ros2.messages import WINGBEAT_FIELDS

        answer = node.create_publisher(
            JointState, "/fwavsim/wingbeat_command/joint_state", QoSProfile(depth=10)
        )

    def take(msg) -> None:
        now = time.time()
        stamp = msg.clock if args.topic == "/clock" else msg.header.stamp
        if answer is not None:
            out = JointState()
            out.header.stamp = stamp
            out.name = list(WINGBEAT_FIELDS)
            out.position = list(args.answer)
            answer.publish(out)
        got.append([stamp.sec * 10**9 + stamp.nanosec, now])
        last[0] = time.monotonic()

    qos = qos_profile_sensor_data if args.topic == "/imu" else QoSProfile(depth=100)
    node.create_subscription(msg_type, args.topic, take, qos)
    spin_until_idle(node, executor, last, args.idle, args.out, got)


def spin_until_idle(node, executor, last: list, idle_s: float, out: str, got) -> None:
    """Print ``ready``, spin ``node`` until SIGTERM or ``idle_s`` after the last message
    (``last[0]``, a monotonic time the callbacks set), write ``got`` as JSON to ``out``,
    and shut rclpy down. The test listener (tests/ros2) shares it."""
    import rclpy

    executor.add_node(node)
    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    print("ready", flush=True)
    while not stop[0] and (last[0] is None or time.monotonic() - last[0] < idle_s):
        executor.spin_once(timeout_sec=0.05)
    with open(out, "w") as fh:
        json.dump(got, fh)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
