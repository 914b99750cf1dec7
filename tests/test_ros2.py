"""The live ROS 2 bridge against real ROS 2: rclpy nodes (Kilted wheels over Fast DDS, in
their own processes) subscribe to the bridge's topics and close the loop in lockstep.

The environment is the loopback setup of docs/ros2.md: Cyclone on 127.0.0.1 without
multicast (``bridge.loopback``), ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the
shipped Fast DDS profile for ROS. tf2_msgs has no wheel on PyPI, so /tf and /tf_static are
read by a Cyclone reader of the same wire type."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from fwavsim.io import open_episode
from fwavsim.io.ros2.messages import MSGS_PACKAGE, TOPIC, Messages, topics_for, typestore
from fwavsim.pipeline import run_episode_to
from tests.conftest import episode_with

# The tests of live runs (wall-clock timing: paced rates, lockstep, signals, kills) are
# marked serial: they run alone, after the parallel tests (Makefile). The message, IDL and
# configuration checks run beside others.

pytest.importorskip("cyclonedds")
NODES = Path(__file__).parent / "ros2"
DOMAIN = 57  # apart from the default 0, so that nothing else on the machine joins in
HOVER = {
    "duration_s": 1.0,
    "reference": {"type": "hover", "position_m": [0.0, 0.0, 1.0]},
    "wind": {"type": "constant"},
}


def _cfg(**bridge):
    sensors = bridge.pop("sensors", {"imu": {"rate_hz": 1000.0}})
    layer = {**HOVER, **bridge.pop("episode", {})}
    return episode_with(
        layer,
        {
            "sensors": sensors,
            "bridge": {"loopback": True, "domain_id": DOMAIN, "discovery_s": 2.0, **bridge},
        },
    )


def ros_env() -> dict:
    return {
        **os.environ,
        "ROS_DOMAIN_ID": str(DOMAIN),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "FASTDDS_DEFAULT_PROFILES_FILE": str(MSGS_PACKAGE.parent / "fastdds_loopback.xml"),
    }


def _node(script: str, *args: str) -> subprocess.Popen:
    """Start a node of tests/ros2 and wait for its ``ready``."""
    pytest.importorskip("rclpy")
    proc = subprocess.Popen(
        [sys.executable, str(NODES / script), *args],
        env=ros_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline()
    if line.strip() != "ready":
        proc.kill()
        raise AssertionError(f"{script} did not start: {line!r} {proc.stderr.read()[-2000:]}")
    return proc


def _bridge(cfg, out: Path, on_start=None):
    from fwavsim.bridge.live import run_bridge

    ((summary, stats),) = run_bridge(cfg, out, on_start=on_start)
    return summary, stats


def _stamps(recs) -> np.ndarray:
    return np.array([r["stamp"] for r in recs], dtype=np.int64)


@pytest.mark.serial
def test_rclpy_receives_every_topic_equal_to_the_files(tmp_path):
    """Every topic reaches an rclpy subscriber with the QoS a ROS user picks; stamps,
    frames and values equal the episode's CSVs and sensor files, every message of every
    topic arrives, and each topic's rate is the configured one, in stamps and in wall
    time (paced)."""
    sensors = {
        "imu": {"rate_hz": 200.0},
        "lidar": {"columns": 180},
        "camera": {"preset": "ov7251", "rate_hz": 10.0, "width": 80, "height": 60},
    }
    cfg = _cfg(
        sensors=sensors,
        mode="fast",
        ground_truth_rate_hz=200.0,
        episode={"duration_s": 0.6, "scene": {"type": "room"}},
    )
    listener = _node("listener.py", str(tmp_path / "got.json"), "--idle", "3")
    from cyclonedds.core import Policy, Qos
    from cyclonedds.sub import DataReader

    from fwavsim.bridge.dds import Transport

    # /tf and /tf_static through Cyclone (see the module docstring); the static transforms
    # are latched, so this reader may join late.
    tf_side = Transport(DOMAIN, loopback=True)
    keep_all = Qos(Policy.Reliability.Reliable(0), Policy.History.KeepAll)
    tf = DataReader(tf_side.participant, tf_side.topic("/tf"), qos=keep_all)
    late_join = {}

    def join_later(_bridge):  # after /tf_static went out with the first rows
        def join():
            time.sleep(0.5)
            late_join["reader"] = tf_side.reader("/tf_static")

        threading.Thread(target=join, daemon=True).start()

    summary, stats = _bridge(cfg, tmp_path / "run", on_start=join_later)
    listener.wait(timeout=60)
    static = late_join["reader"]
    got = json.loads((tmp_path / "got.json").read_text())
    ep = open_episode(tmp_path / "run" / "episode_0000")
    assert summary.completed and ep.meta["rows"]["state"] == summary.state_rows
    build = Messages(ep.meta)
    epoch_ns = build.epoch_us * 1000
    state, imu = ep.table("state"), ep.table("imu")
    gt = {k: v[::10] for k, v in state.items()}  # 2 kHz rows, 200 Hz topics
    # Every message of every topic, in order, stamped with the episode's times.
    expect = {
        "/ground_truth/odometry": gt["t_us"],
        "/wind": gt["t_us"],
        "/wing/left/wrench": gt["t_us"],
        "/wing/right/wrench": gt["t_us"],
        "/imu": imu["t_us"],
        "/lidar/points": ep.table("lidar")["t_us"],
        "/lidar/boxes": ep.table("lidar")["t_us"],
    }
    camera = ep.table("camera")
    for topic in (
        "/camera/image_raw",
        "/camera/camera_info",
        "/camera/depth/image_raw",
        "/camera/segmentation/class",
        "/camera/segmentation/instance",
    ):
        expect[topic] = camera["t_mid_us"].astype(np.int64)  # mid-exposure, as the bag, EuRoC
    assert np.all(camera["t_mid_us"] > camera["t_us"])  # not the exposure's start
    clock_us = np.arange(0, summary.ticks * 100, 2000)  # 500 Hz controller, dt 0.1 ms
    expect["/clock"] = clock_us
    received = {}
    for topic, t_us in expect.items():
        assert stats["published"][topic] == len(t_us), topic
        stamps = _stamps(got[topic])
        if TOPIC[topic].qos == "sensor":
            # Best effort (qos_profile_sensor_data): a busy subscriber may miss a sample;
            # those it has are the episode's, in order.
            assert len(stamps) >= 0.8 * len(t_us) and np.all(np.diff(stamps) > 0), topic
            assert np.isin(stamps, epoch_ns + t_us * 1000).all(), topic
        else:
            np.testing.assert_array_equal(stamps, epoch_ns + t_us * 1000, topic)
        received[topic] = np.searchsorted(epoch_ns + t_us * 1000, stamps)
        frame = TOPIC[topic].frame
        if frame:
            assert {r["frame"] for r in got[topic]} == {frame}, topic
    # The rates: each topic's stamp step is its configured period exactly ...
    for topic, period_us in (
        ("/ground_truth/odometry", 5000),
        ("/imu", 5000),
        ("/clock", 2000),
        ("/lidar/points", 100_000),
    ):
        steps = np.diff(epoch_ns + expect[topic] * 1000)
        assert set(steps) == {period_us * 1000}, topic
    # ... and the frames' exposures start at the camera's period (their mid-exposure
    # stamps move with the auto-exposure).
    assert set(np.diff(camera["t_us"])) == {100_000}
    # Values, as in the CSVs.
    odo = got["/ground_truth/odometry"]
    np.testing.assert_array_equal(
        [r["p"] for r in odo], np.column_stack([gt["px"], gt["py"], gt["pz"]])
    )
    np.testing.assert_array_equal(
        [r["q"] for r in odo], np.column_stack([gt["qw"], gt["qx"], gt["qy"], gt["qz"]])
    )
    np.testing.assert_array_equal(
        [r["w"] for r in odo], np.column_stack([gt["wx"], gt["wy"], gt["wz"]])
    )
    assert {r["child"] for r in odo} == {"base_link"}
    np.testing.assert_array_equal(
        [r["gyro"] for r in got["/imu"]],
        np.column_stack([imu["gx"], imu["gy"], imu["gz"]])[received["/imu"]],
    )
    assert got["/imu"][0]["gyro_cov"][0] > 0  # from the noise model
    np.testing.assert_array_equal([r["t"][2] for r in got["/wing/right/wrench"]], gt["torque_r_z"])
    np.testing.assert_array_equal([r["v"][0] for r in got["/wind"]], gt["wind_body_x"])
    # Sensor payloads: the very bytes the bag export builds from the files.
    for i, rec in zip(received["/lidar/points"], got["/lidar/points"]):
        scan = ep.scan(i)
        assert rec["width"] == len(scan["points"]) and rec["point_step"] == 28
        (_, _, cloud), _ = build.serialized(0, build.scan(int(ep.table("lidar")["t_us"][i]), scan))
        msg = typestore().deserialize_cdr(cloud, "sensor_msgs/msg/PointCloud2")
        assert rec["sha"] == hashlib.sha256(bytes(msg.data)).hexdigest()
        assert [b["instance"] for b in scan["boxes"]] == [
            str(x) for x in got["/lidar/boxes"][i]["ids"]
        ]
    k = int(np.searchsorted(received["/camera/image_raw"], 1))
    i = received["/camera/image_raw"][k]
    frame = ep.frame(i)
    image = got["/camera/image_raw"][k]
    assert image["encoding"] == "rgb8" and image["size"] == [80, 60]
    assert image["sha"] == hashlib.sha256(frame["rgb"].tobytes()).hexdigest()
    assert {r["encoding"] for r in got["/camera/depth/image_raw"]} == {"32FC1"}
    classes = dict(zip(received["/camera/segmentation/class"], got["/camera/segmentation/class"]))
    if i in classes:
        assert (
            classes[i]["sha"]
            == hashlib.sha256(frame["class_id"].astype(np.uint8).tobytes()).hexdigest()
        )
    # /tf: odom -> base_link at each ground-truth row, the pose of the odometry.
    samples = tf.take(N=100000)
    assert len(samples) == len(gt["t_us"])
    first = samples[3].transforms
    assert [(x.header.frame_id, x.child_frame_id) for x in first] == [
        ("odom", "base_link"),
        ("odom", "cog"),
    ]
    assert first[0].transform.translation.z == gt["pz"][3]
    (latched,) = static.take(N=10)
    assert {x.child_frame_id for x in latched.transforms} == {
        "odom",
        "imu",
        "lidar",
        "camera_optical",
    }
    tf_side.close()


@pytest.mark.serial
def test_paced_rates_follow_the_wall_clock(tmp_path):
    """Paced at half real time (headroom on two shared cores), the topics arrive at their
    configured rates x 0.5 in wall time (within 5 %), and the run keeps its schedule to the
    end (the real-time factor within 2 %: the last update less than 60 ms late). How late
    the updates in between are depends on how busy the machine is (CI measured medians of
    0.1 to 20 ms, and one 142 ms stall), so it is reported, not asserted; the schedule's
    logic, on time and catching up after a stall, is tested on a virtual clock
    (tests/test_bridge_pacing.py)."""
    cfg = _cfg(
        mode="paced", real_time_factor=0.5, ground_truth_rate_hz=200.0, episode={"duration_s": 1.5}
    )
    listener = _node(
        "listener.py",
        str(tmp_path / "got.json"),
        "--idle",
        "1",
        "--topics",
        "/clock",
        "/imu",
        "/ground_truth/odometry",
    )
    summary, stats = _bridge(cfg, tmp_path / "run")
    listener.wait(timeout=60)
    assert summary.completed
    got = json.loads((tmp_path / "got.json").read_text())
    for topic, rate in (("/clock", 500.0), ("/imu", 1000.0), ("/ground_truth/odometry", 200.0)):
        wall = np.array([r["wall"] for r in got[topic]])
        stamps = _stamps(got[topic])
        # Over the second half: messages sent per wall second, counted by their stamps (a
        # best-effort subscriber may miss one), and per simulated second.
        half = len(wall) // 2
        sent = round((stamps[-1] - stamps[half]) * 1e-9 * rate)
        assert sent / (wall[-1] - wall[half]) == pytest.approx(0.5 * rate, rel=0.05), topic
        if TOPIC[topic].qos == "sensor":
            assert len(stamps) - half - 1 >= 0.8 * sent, topic
        else:
            assert len(stamps) - half - 1 == sent, topic
    assert stats["real_time_factor"] == pytest.approx(0.5, rel=0.02), stats
    assert stats["lateness_s"]["n"] == 750  # every update of 1.5 s at 500 Hz was paced


def _onboard(cfg, out: Path):
    summary, _ = run_episode_to(cfg, out, 0)
    return summary


@pytest.mark.serial
def test_lockstep_hover_through_wingbeat_commands(tmp_path):
    """An rclpy node running fwavsim's hover PID on /ground_truth/odometry closes the loop
    through JointState wingbeat commands, in lockstep: every tick but the first waits for
    its command, and the vehicle holds its point as well as the onboard controller (it sees
    the state half a millisecond older: the last state row before the tick)."""
    cfg = _cfg(mode="lockstep", input="wingbeat")
    (tmp_path / "cfg.json").write_text(json.dumps(cfg.model_dump(mode="json")))
    node = _node("hover_controller.py", "wingbeat", str(tmp_path / "cfg.json"))
    summary, stats = _bridge(cfg, tmp_path / "run")
    node.terminate()
    node.wait(timeout=30)
    onboard = _onboard(cfg, tmp_path / "onboard")
    ticks = stats["input_ticks"]
    # The first tick has no state published yet: it times out, and the onboard controller
    # flies it.
    assert summary.completed and stats["timeouts"] <= 1, stats
    assert ticks["external"] >= sum(ticks.values()) - 1, ticks
    assert stats["command_latency_s"]["n"] == ticks["external"]
    rms, ref = (summary.stats["position_error_rms_m"], onboard.stats["position_error_rms_m"])
    print("wingbeat lockstep: rms", rms, "onboard", ref, stats["command_latency_s"])
    assert rms <= 1.2 * ref + 1e-3, (rms, ref)
    # The commands the node sent are the ones the vehicle flew.
    control = open_episode(tmp_path / "run" / "episode_0000").table("control")
    assert np.ptp(control["cmd_amplitude"]) > 0  # a closed loop, not a constant


@pytest.mark.serial
def test_lockstep_hover_through_setpoints(tmp_path):
    """An rclpy node sends PoseStamped setpoints at 50 Hz to a point 10 cm aside and 5 cm
    up; the onboard controller flies there, in lockstep, as close as it flies to the same
    point given as its own reference."""
    target = [0.1, 0.0, 1.05]
    cfg = _cfg(mode="lockstep", input="setpoint", input_rate_hz=50.0, episode={"duration_s": 2.0})
    (tmp_path / "cfg.json").write_text(json.dumps(cfg.model_dump(mode="json")))
    node = _node(
        "hover_controller.py",
        "setpoint",
        str(tmp_path / "cfg.json"),
        "--target",
        *map(str, target),
        "--every",
        "10",
    )
    summary, stats = _bridge(cfg, tmp_path / "run")
    node.terminate()
    node.wait(timeout=30)
    assert summary.completed and stats["timeouts"] == 0, stats
    assert stats["input_ticks"]["external"] >= 99, stats["input_ticks"]
    data = cfg.model_dump(mode="json")
    data["reference"] = {"type": "hover", "position_m": target}
    from fwavsim.config.loader import episode_from_dict

    onboard = _onboard(episode_from_dict(data), tmp_path / "onboard")
    final = np.array(summary.stats["final_position_m"])
    ref_final = np.array(onboard.stats["final_position_m"])
    err, ref_err = np.linalg.norm(final - target), np.linalg.norm(ref_final - target)
    assert err <= 1.5 * ref_err + 5e-3, (err, ref_err)
    control = open_episode(tmp_path / "run" / "episode_0000").table("control")
    assert control["ref_px"][-1] == target[0]  # the setpoint was the reference


@pytest.mark.serial
def test_killed_subscriber_neither_stops_nor_slows_the_run(tmp_path):
    """SIGKILL the rclpy subscriber mid-run (its reliable subscriptions matched, never to
    acknowledge again): the paced run keeps its schedule to the end, publishes every row,
    and writes complete files."""
    cfg = _cfg(
        mode="paced", real_time_factor=0.5, ground_truth_rate_hz=200.0, episode={"duration_s": 1.5}
    )
    listener = _node(
        "listener.py",
        str(tmp_path / "got.json"),
        "--topics",
        "/clock",
        "/imu",
        "/ground_truth/odometry",
        "/wing/left/wrench",
    )
    killed = {}

    def kill_soon(_bridge):
        def kill():
            time.sleep(0.8)
            listener.kill()
            killed["t"] = time.perf_counter()

        threading.Thread(target=kill, daemon=True).start()

    summary, stats = _bridge(cfg, tmp_path / "run", on_start=kill_soon)
    assert "t" in killed and listener.wait(timeout=10) == -9
    ep = open_episode(tmp_path / "run" / "episode_0000")
    ep.check()
    assert summary.completed and ep.meta["rows"]["imu"] == 1499  # the first at 1 ms
    assert stats["published"]["/imu"] == 1499 and stats["published"]["/clock"] == 750
    # The schedule holds through the kill (at about 0.4 s of sim time) to the end: a
    # writer that waited for the dead reader would block up to its 100 ms reliability
    # limit on every write, and the run would end seconds late.
    assert stats["real_time_factor"] == pytest.approx(0.5, rel=0.02)
    assert stats["lateness_s"]["n"] == 750  # every update of 1.5 s at 500 Hz was paced


def _answering(cfg, topic: str, make, out: Path):
    """Run ``cfg`` through the bridge with a Cyclone node of our own IDL types answering
    each /clock (stamp t_us) with ``make(t_us)`` on ``topic`` (None: stay silent)."""
    from cyclonedds.sub import InvalidSample

    from fwavsim.bridge.dds import Transport

    ext = Transport(DOMAIN, loopback=True)
    build = Messages({"config": cfg.model_dump(mode="json")})
    clock = ext.reader("/clock")
    stop = threading.Event()

    def answer():
        while not stop.is_set():
            for c in clock.take(N=100):
                if isinstance(c, InvalidSample):  # the bridge's writer has gone
                    continue
                msg = make(build.stamp_us(c.clock))
                if msg is not None:
                    ext.publish(topic, msg)
            time.sleep(0.0002)

    thread = threading.Thread(target=answer, daemon=True)

    def start(_bridge):
        ext.writer(topic)
        thread.start()

    try:
        return _bridge(cfg, out, on_start=start)
    finally:
        stop.set()
        thread.join(timeout=10)
        ext.close()


def _wingbeat_msg(build: Messages, t_us: int, command):
    from fwavsim.io.ros2.messages import WINGBEAT_FIELDS, T

    return T["fwavsim_msgs/msg/WingbeatCommand"](
        header=build.header(t_us, ""), **dict(zip(WINGBEAT_FIELDS, command.as_array().tolist()))
    )


@pytest.mark.serial
def test_custom_wingbeat_message_and_the_failsafe(tmp_path):
    """fwavsim_msgs/WingbeatCommand over the wire (a Cyclone node of our own IDL type)
    drives the vehicle; when it falls silent, lockstep times out, holds the last command
    for hold_s and then hovers on the onboard controller where the vehicle is."""
    from fwavsim.pipeline import build_episode

    cfg = _cfg(mode="lockstep", input="wingbeat", timeout_s=0.02, hold_s=0.05)
    build = Messages({"config": cfg.model_dump(mode="json")})
    trim = build_episode(cfg, 0).trim.command

    def make(t_us):  # the trim until 0.3 s, then silence
        return _wingbeat_msg(build, t_us, trim) if t_us < 300_000 else None

    summary, stats = _answering(cfg, "/fwavsim/wingbeat_command", make, tmp_path / "run")
    ticks = stats["input_ticks"]
    assert summary.completed, summary.termination_message
    assert ticks["external"] >= 140 and stats["failsafe_engaged"] == 1, stats
    assert ticks["hold"] == 25  # 0.05 s at 500 Hz
    # Silent ticks are waited for until silence_ticks (10) in a row have timed out; then
    # the bridge says so once and goes on at full speed (on_silence = failsafe).
    (silence,) = stats["silences"]
    assert silence["ticks"] == 10 and "sent none" in silence["why"], silence
    assert stats["timeouts"] + stats["silent_ticks"] >= ticks["hold"] + ticks["failsafe"] - 1
    assert stats["silent_ticks"] > ticks["failsafe"] - 10
    control = open_episode(tmp_path / "run" / "episode_0000").table("control")
    held = control["t_us"] < 300_000
    np.testing.assert_array_equal(control["cmd_amplitude"][held][1:], trim.amplitude_rad)
    # The last command is stamped 0.298 s; held through 0.348 s, the failsafe engages at
    # 0.350 s, and the onboard controller holds the point where it was then.
    ((t_failsafe, point),) = stats["failsafe_at"]
    assert t_failsafe == pytest.approx(0.350, abs=1e-9)
    assert np.linalg.norm(np.subtract(summary.stats["final_position_m"], point)) < 0.03


@pytest.mark.serial
def test_injected_latency_delays_each_command_by_its_amount(tmp_path):
    """With latency_s = 20 ms, the command stamped t is the one applied at t + 20 ms:
    each answer carries its own stamp in its amplitude, and control.csv shows it 10
    ticks later; before the first command is due, the onboard controller flies."""
    from fwavsim.pipeline import build_episode

    cfg = _cfg(mode="lockstep", input="wingbeat", latency_s=0.02, episode={"duration_s": 0.3})
    build = Messages({"config": cfg.model_dump(mode="json")})
    trim = build_episode(cfg, 0).trim.command
    from dataclasses import replace

    def make(t_us):  # amplitude = trim + 1e-6 rad per ms of the stamp: traceable
        return _wingbeat_msg(
            build, t_us, replace(trim, amplitude_rad=trim.amplitude_rad + 1e-6 * t_us / 1000)
        )

    summary, stats = _answering(cfg, "/fwavsim/wingbeat_command", make, tmp_path / "run")
    assert summary.completed and stats["timeouts"] == 0, stats
    control = open_episode(tmp_path / "run" / "episode_0000").table("control")
    late = control["t_us"] >= 20_000
    expected = trim.amplitude_rad + 1e-6 * (control["t_us"][late] - 20_000) / 1000
    np.testing.assert_allclose(control["cmd_amplitude"][late], expected, rtol=0, atol=1e-12)
    assert stats["input_ticks"]["onboard"] == 10  # 0, 2, ..., 18 ms: nothing due yet


@pytest.mark.serial
def test_trajectory_setpoint_message_is_the_reference(tmp_path):
    """fwavsim_msgs/TrajectorySetpoint (position, velocity, acceleration, yaw) becomes the
    onboard controller's reference, as control.csv records it."""
    from fwavsim.io.ros2.messages import T

    cfg = _cfg(mode="lockstep", input="setpoint", input_rate_hz=100.0, episode={"duration_s": 0.3})
    build = Messages({"config": cfg.model_dump(mode="json")})

    def make(t_us):
        s = t_us / 1e6
        return T["fwavsim_msgs/msg/TrajectorySetpoint"](
            header=build.header(t_us, "map"),
            position=T["geometry_msgs/msg/Point"](x=0.1 * s, y=0.0, z=1.0),
            velocity=T["geometry_msgs/msg/Vector3"](x=0.1, y=0.0, z=0.0),
            acceleration=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.01),
            yaw_rad=0.05,
        )

    summary, stats = _answering(cfg, "/fwavsim/setpoint", make, tmp_path / "run")
    assert summary.completed and stats["timeouts"] == 0, stats
    assert stats["input_ticks"]["external"] == 30  # 100 Hz for 0.3 s
    control = open_episode(tmp_path / "run" / "episode_0000").table("control")
    # Between input ticks (10 ms) the setpoint of the last tick holds.
    tick_s = control["t_us"] // 10_000 * 10_000 / 1e6
    np.testing.assert_allclose(control["ref_px"], 0.1 * tick_s, atol=1e-15)
    assert set(control["ref_vx"]) == {0.1} and set(control["ref_az"]) == {0.01}
    assert set(control["ref_yaw"]) == {0.05}


def test_shipped_idl_is_what_rosidl_generates(tmp_path):
    """The .idl files of fwavsim_msgs are rosidl_adapter's output for its .msg files, and
    both parse with rosidl_parser as a ROS 2 build would."""
    adapter = pytest.importorskip("rosidl_adapter.msg")
    from rosidl_parser.definition import IdlLocator
    from rosidl_parser.parser import parse_idl_file

    for msg in sorted((MSGS_PACKAGE / "msg").glob("*.msg")):
        out = adapter.convert_msg_to_idl(
            MSGS_PACKAGE.resolve(), "fwavsim_msgs", Path("msg") / msg.name, tmp_path
        )
        assert out.read_text() == msg.with_suffix(".idl").read_text(), msg.name
        parse_idl_file(IdlLocator(MSGS_PACKAGE, Path("msg") / f"{msg.stem}.idl"))


@pytest.mark.serial
def test_foxglove_view_serves_the_bag_bytes(tmp_path):
    """With bridge.foxglove_port, a Foxglove WebSocket client (subprotocol
    foxglove.sdk.v1) sees every topic advertised with its ros2msg schema, and the IMU
    messages it subscribes to are the bag's bytes, logged at their stamps."""
    pytest.importorskip("foxglove")
    from rosbags.rosbag2 import Reader
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    from fwavsim.io.rosbag import export_rosbag2

    cfg = _cfg(mode="paced", foxglove_port=0, discovery_s=0.5, episode={"duration_s": 0.3})
    got: dict = {"imu": []}
    subscribed = threading.Event()

    def client(port: int) -> None:
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            channels: dict = {}
            while "/imu" not in channels:
                msg = json.loads(ws.recv(timeout=5))
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            got["channels"] = channels
            ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [{"id": 7, "channelId": channels["/imu"]["id"]}],
                    }
                )
            )
            subscribed.set()
            try:
                while True:
                    data = ws.recv(timeout=3)
                    if isinstance(data, bytes) and data[0] == 1:  # message data
                        sub = int.from_bytes(data[1:5], "little")
                        log_time = int.from_bytes(data[5:13], "little")
                        got["imu"].append((sub, log_time, data[13:]))
            except (TimeoutError, ConnectionClosed):  # the server stops with the run
                return

    threads = []

    def on_start(bridge):
        threads.append(threading.Thread(target=client, args=(bridge.view.port,), daemon=True))
        threads[0].start()
        assert subscribed.wait(10)

    summary, _ = _bridge(cfg, tmp_path / "run", on_start=on_start)
    threads[0].join(timeout=10)
    assert summary.completed
    ep = open_episode(tmp_path / "run" / "episode_0000")
    channels = got["channels"]
    assert set(channels) == {t.name for t in topics_for(ep.meta)}
    assert {c["encoding"] for c in channels.values()} == {"cdr"}
    assert {c["schemaEncoding"] for c in channels.values()} == {"ros2msg"}
    assert channels["/imu"]["schemaName"] == "sensor_msgs/msg/Imu"
    bag = export_rosbag2(ep, tmp_path / "bag")
    with Reader(bag) as reader:
        imu = [(t, bytes(raw)) for c, t, raw in reader.messages() if c.topic == "/imu"]
    assert len(got["imu"]) == len(imu) == ep.meta["rows"]["imu"]
    assert [(7, t, raw) for t, raw in imu] == got["imu"]


def test_bridge_config_errors_name_the_field(tmp_path):
    """Bad [bridge] values fail at load time, naming the field and what is allowed; the
    CLI says so in one line with exit status 2."""
    from fwavsim.config.loader import ConfigError, episode_from_dict
    from tests.conftest import default_episode_dict

    def load(**bridge):
        return episode_from_dict({**default_episode_dict(), "bridge": bridge})

    with pytest.raises(
        ConfigError,
        match=r"bridge.input_rate_hz=300.0 must divide "
        r"controller.rate_hz \(500 Hz\)",
    ):
        load(input_rate_hz=300.0)
    with pytest.raises(ConfigError, match=r"bridge.ground_truth_rate_hz=3000.0 must divide"):
        load(ground_truth_rate_hz=3000.0)
    with pytest.raises(ConfigError, match=r"bridge.mode"):
        load(mode="realtime")
    with pytest.raises(ConfigError, match=r"bridge.domain_id"):
        load(domain_id=300)
    proc = subprocess.run(
        [sys.executable, "-m", "fwavsim.cli", "bridge", "--rtf", "-1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and "bridge.real_time_factor" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = subprocess.run(
        [sys.executable, "-m", "fwavsim.cli", "bridge", "--topics", "--input", "setpoint"],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "COLUMNS": "160"},
    )
    assert proc.returncode == 0, proc.stderr
    for topic in ("/clock", "/tf_static", "/ground_truth/odometry", "/fwavsim/setpoint/pose"):
        assert topic in proc.stdout
    assert "/imu" not in proc.stdout  # the default episode has no IMU


def test_docs_topic_table_lists_every_topic():
    """docs/ros2.md's topic table names every topic of the table in code."""
    text = (Path(__file__).parents[1] / "docs" / "ros2.md").read_text()
    for t in TOPIC.values():
        assert f"`{t.name}`" in text, t.name


def test_packed_rows_are_rosbags_bytes():
    """The batch packer's state, IMU and clock messages are byte for byte rosbags'
    serialisation of the one-row builders, for random rows, at t = 0 and late in a long
    episode, with another start epoch too."""
    from fwavsim.io.ros2.messages import IMU_NEEDS, STATE_NEEDS, serialize

    rng = np.random.default_rng(3)
    meta = {"config": _cfg().model_dump(mode="json")}
    for epoch in (None, 12.5):
        build = Messages(meta, start_epoch_s=epoch)
        t_us = np.array([0, 500, 1_234_567, 3_599_999_999], np.int64)
        x = rng.normal(size=(4, len(STATE_NEEDS)))
        q = x[:, 3:7] / np.linalg.norm(x[:, 3:7], axis=1, keepdims=True)
        x[:, 3:7] = q  # qw qx qy qz
        cols = {c: x[:, j] for j, c in enumerate(STATE_NEEDS)}
        packed = build.state_rows(t_us, x)
        one = [
            (int(t), topic, serialize(topic, msg))
            for i, t in enumerate(t_us)
            for topic, msg in build.state(int(t), cols, i)
        ]
        assert packed == one
        imu = rng.normal(size=(4, 6))
        imu_cols = {c: imu[:, j] for j, c in enumerate(IMU_NEEDS)}
        assert build.imu_rows(t_us, imu) == [
            (int(t), "/imu", serialize("/imu", build.imu(int(t), imu_cols, i)[0][1]))
            for i, t in enumerate(t_us)
        ]
        assert build.clock_rows(t_us) == [
            (int(t), "/clock", serialize("/clock", build.clock(int(t))[0][1])) for t in t_us
        ]


def _bridge_cli(cfg, out: Path, timeout: float = 120):
    """``fwavsim bridge`` on ``cfg`` (written as JSON-in-TOML) as a user runs it."""
    toml = out.parent / f"{out.name}.toml"
    toml.write_text(_as_toml(cfg.model_dump(mode="json")))
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "fwavsim.cli", "bridge", str(toml), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return done, time.perf_counter() - start


def _as_toml(data: dict) -> str:
    """``data`` as TOML: each top-level table a [section], values as inline TOML."""

    def value(v):
        if v is None:
            raise ValueError("TOML has no null")
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            items = {k: x for k, x in v.items() if x is not None}
            return "{" + ", ".join(f"{json.dumps(k)} = {value(x)}" for k, x in items.items()) + "}"
        return repr(v)

    return "".join(f"{json.dumps(k)} = {value(v)}\n" for k, v in data.items() if v is not None)


@pytest.mark.serial
@pytest.mark.parametrize("policy", ["failsafe", "stop", "wait"])
def test_lockstep_with_no_client_says_so_and_applies_its_policy(policy, tmp_path):
    """Lockstep with no command node at all (it hung silently, 0.5 s at every tick): after
    silence_ticks timeouts in a row the bridge says which topics are silent and why, then
    goes on at full speed (failsafe), ends the episode (stop), or keeps waiting until the
    wall-clock limit ends it (wait)."""
    bridge = {"silence_ticks": 5, "on_silence": policy, "timeout_s": 0.2, "discovery_s": 0.5}
    if policy == "wait":
        bridge["wall_limit_s"] = 2.0
    cfg = _cfg(mode="lockstep", input="wingbeat", episode={"duration_s": 1.0}, **bridge)
    out = tmp_path / "run"
    done, wall = _bridge_cli(cfg, out)
    said = " ".join((done.stdout + done.stderr).split())  # stop: in the early end's line
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    assert "/fwavsim/wingbeat_command" in said and "no node publishes them" in said, said
    episode = open_episode(out / "episode_0000")
    stats = json.loads((out / "episode_0000" / "bridge.json").read_text())
    reason = episode.meta["termination"]["reason"]
    if policy == "failsafe":  # 500 input ticks: 5 waited for, the rest not
        assert reason == "duration" and stats["timeouts"] == 5, stats
        assert stats["silent_ticks"] == 495 and wall < 30, (stats, wall)
    elif policy == "stop":
        assert reason == "no_command" and stats["timeouts"] == 5 and wall < 30
    else:
        assert reason == "wall_limit" and 9 <= stats["timeouts"] <= 11, stats


@pytest.mark.serial
def test_lockstep_goes_on_when_its_controller_is_killed(tmp_path):
    """The rclpy controller killed (-9) mid-episode: the bridge says so within
    silence_ticks timeouts, and the episode ends on the failsafe at full speed instead of
    waiting the timeout at every tick for the rest of it (about 250 s of wall time per
    simulated second with the defaults)."""
    cfg = _cfg(
        mode="lockstep",
        input="wingbeat",
        timeout_s=0.2,
        silence_ticks=5,
        episode={"duration_s": 2.0},
    )
    (tmp_path / "cfg.json").write_text(json.dumps(cfg.model_dump(mode="json")))
    node = _node("hover_controller.py", "wingbeat", str(tmp_path / "cfg.json"))

    def kill_soon(_bridge):
        threading.Timer(1.0, node.kill).start()  # about 0.5 s of sim time in

    start = time.perf_counter()
    summary, stats = _bridge(cfg, tmp_path / "run", on_start=kill_soon)
    wall = time.perf_counter() - start
    assert node.wait(timeout=10) == -9
    assert summary.completed and stats["input_ticks"]["external"] > 50, stats
    (silence,) = stats["silences"]
    assert silence["ticks"] <= 5 and stats["silent_ticks"] > 100, stats
    assert stats["failsafe_engaged"] == 1 and wall < 30, (stats, wall)


@pytest.mark.serial
def test_the_bridge_exits_soon_after_its_summary_under_load(tmp_path):
    """The bridge process once stayed ~185 s after printing its summary (lockstep
    wingbeat run, a JointState node still alive). Two lockstep runs with the node alive
    throughout and a background CPU hog (nice 19) on each core: each process exits within
    a few seconds of its last line (the last write to its stdout file)."""
    cfg = _cfg(mode="lockstep", input="wingbeat", episode={"duration_s": 0.5})
    (tmp_path / "cfg.json").write_text(json.dumps(cfg.model_dump(mode="json")))
    hogs = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"], preexec_fn=lambda: os.nice(19))
        for _ in range(os.cpu_count() or 2)
    ]
    node = _node("hover_controller.py", "wingbeat", str(tmp_path / "cfg.json"), "--idle", "600")
    try:
        for k in range(2):
            out, toml = tmp_path / f"run{k}", tmp_path / f"run{k}.toml"
            toml.write_text(_as_toml(cfg.model_dump(mode="json")))
            said, errors = tmp_path / f"out{k}.txt", tmp_path / f"err{k}.txt"
            with said.open("w") as stdout, errors.open("w") as stderr:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "fwavsim.cli", "bridge", str(toml), "--out", str(out)],
                    stdout=stdout,
                    stderr=stderr,
                )
                proc.wait(timeout=180)
            after = time.time() - said.stat().st_mtime
            assert proc.returncode == 0, errors.read_text()
            assert "real-time factor" in said.read_text(), said.read_text()
            assert after < 5.0, f"run {k}: exited {after:.1f} s after its last line"
    finally:
        node.kill()
        for hog in hogs:
            hog.kill()
