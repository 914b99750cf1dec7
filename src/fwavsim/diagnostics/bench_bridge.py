"""ROS 2 bridge benchmark (``fwavsim bench --bridge``): the real-time factor of a hover
episode with a 1 kHz IMU, run without the bridge, through it (no subscriber), and through
it with an rclpy subscriber on the IMU; and the IMU's latency from the bridge's publish to
the rclpy callback, p50 and p99. Runs interleave, in one process (ratios survive a noisy
machine). Needs the ros and ros-test extras."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

DOMAIN = 61  # away from the default domain 0: nothing else joins the measurement


@dataclass
class BridgeBench:
    episode_s: float
    imu_rate_hz: float
    ground_truth_rate_hz: float
    rtf: dict[str, float] = field(default_factory=dict)  # variant -> best real-time factor
    latency_s: dict[str, float] = field(default_factory=dict)  # p50, p99, max, received
    lockstep_s: dict[str, float] = field(default_factory=dict)  # /clock -> command: p50, p99
    rounds: int = 0


def _config(duration_s: float, mode: str, gt_rate_hz: float, input: str = "none"):
    from fwavsim.config.loader import episode_from_dict, load_episode

    data = load_episode(None).model_dump(mode="json")
    data.update(
        duration_s=duration_s,
        reference={"type": "hover", "position_m": [0, 0, 1]},
        wind={"type": "constant"},
        sensors={"imu": {"rate_hz": 1000.0}},
        bridge={
            "mode": mode,
            "loopback": True,
            "domain_id": DOMAIN,
            "discovery_s": 1.5,
            "ground_truth_rate_hz": gt_rate_hz,
            "input": input,
        },
    )
    return episode_from_dict(data)


def ros_environment() -> dict[str, str]:
    """The environment of a ROS 2 node that talks to the bridge on this machine
    (docs/ros2.md): localhost discovery, the shipped Fast DDS profile."""
    from fwavsim.io.ros2.messages import MSGS_PACKAGE

    return {
        **os.environ,
        "ROS_DOMAIN_ID": str(DOMAIN),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "FASTDDS_DEFAULT_PROFILES_FILE": str(MSGS_PACKAGE.parent / "fastdds_loopback.xml"),
    }


def _timed_episode(cfg, out: Path, bridge: bool, probe=None, on_start=None) -> float:
    """The real-time factor of one episode's run: its simulated time over the runner's
    wall time (files excluded; the lockstep episode, flown open loop on the trim, may end
    early at a tilt limit)."""
    from fwavsim.sim import episode as episode_module

    spans = []
    run = episode_module.run_episode

    def timed(*args, **kwargs):
        start = time.perf_counter()
        result = run(*args, **kwargs)
        spans.append((result.duration_s, time.perf_counter() - start))
        return result

    import fwavsim.pipeline as pipeline

    pipeline.run_episode = timed
    try:
        if bridge:
            from fwavsim.bridge.live import run_bridge

            run_bridge(cfg, out, probe=probe, on_start=on_start)
        else:
            pipeline.run_episode_to(cfg, out, 0)
    finally:
        pipeline.run_episode = run
    sim_s, wall_s = spans[0]
    return sim_s / wall_s


def _node(*args: str):
    """Start a probe node (fwavsim.bridge.probe) and wait for its ``ready``."""
    node = subprocess.Popen(
        [sys.executable, "-m", "fwavsim.bridge.probe", *args],
        env=ros_environment(),
        stdout=subprocess.PIPE,
        text=True,
    )
    if node.stdout.readline().strip() != "ready":
        node.kill()
        raise RuntimeError("the rclpy probe did not start (is the ros-test extra in?)")
    return node


def bench_bridge(
    duration_s: float = 2.0, rounds: int = 3, gt_rate_hz: float = 200.0, progress=None
) -> BridgeBench:
    """Interleaved rounds of: no bridge, the bridge in fast mode without a subscriber, the
    bridge with an rclpy IMU subscriber (its latencies kept), and lockstep with an rclpy
    node answering every /clock with a wingbeat command (its round trips kept)."""
    say = progress or (lambda _text: None)
    result = BridgeBench(duration_s, 1000.0, gt_rate_hz, rounds=rounds)
    cfg = _config(duration_s, "fast", gt_rate_hz)
    lock = _config(duration_s, "lockstep", gt_rate_hz, input="wingbeat")
    round_trips: list[dict] = []
    best: dict[str, float] = {}
    latencies: list[float] = []
    received = sent = 0
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for k in range(rounds):
            say(f"round {k + 1}/{rounds}: without the bridge")
            rtf = _timed_episode(cfg, root / "off", bridge=False)
            best["off"] = max(best.get("off", 0.0), rtf)
            say(f"round {k + 1}/{rounds}: bridge, no subscriber")
            rtf = _timed_episode(cfg, root / "on", bridge=True)
            best["on"] = max(best.get("on", 0.0), rtf)
            say(f"round {k + 1}/{rounds}: bridge, rclpy IMU subscriber")
            out = root / f"probe{k}.json"
            node = _node("/imu", str(out), "--idle", "1")
            sends: dict[int, float] = {}

            def probe(topic, t_us, wall, sends=sends):
                if topic == "/imu":
                    sends[t_us] = wall

            rtf = _timed_episode(cfg, root / "sub", bridge=True, probe=probe)
            best["on, rclpy subscriber"] = max(best.get("on, rclpy subscriber", 0.0), rtf)
            node.wait(timeout=30)
            epoch_ns = round(cfg.bridge.start_epoch_s * 1e9)
            for stamp_ns, wall in json.loads(out.read_text()):
                t_us = (stamp_ns - epoch_ns) // 1000
                if t_us in sends:
                    latencies.append(wall - sends[t_us])
            received += len(json.loads(out.read_text()))
            sent += len(sends)
            say(f"round {k + 1}/{rounds}: lockstep with an rclpy node answering /clock")
            from fwavsim.pipeline import build_episode

            trim = build_episode(lock, 0).trim.command
            node = _node(
                "/clock",
                str(root / "clock.json"),
                "--idle",
                "1",
                "--answer",
                *(repr(float(v)) for v in trim.as_array()),
            )
            rtf = _timed_episode(lock, root / "lock", bridge=True)
            best["lockstep, rclpy controller"] = max(
                best.get("lockstep, rclpy controller", 0.0), rtf
            )
            node.wait(timeout=30)
            stats = json.loads((root / "lock" / "episode_0000" / "bridge.json").read_text())
            round_trips.append(stats["command_latency_s"])
    result.rtf = best
    lat = np.array(latencies)
    result.latency_s = {
        "p50": float(np.percentile(lat, 50)),
        "p99": float(np.percentile(lat, 99)),
        "max": float(lat.max()),
        "received": received / max(sent, 1),
    }
    # The median round (by p50) of the lockstep runs: each run gives only percentiles.
    mid = sorted(round_trips, key=lambda r: r["p50"])[len(round_trips) // 2]
    result.lockstep_s = {k: mid[k] for k in ("p50", "p99", "max")}
    return result
