"""The paced bridge's schedule on a virtual clock: what it does when on time, and after a
stall, decided by the pacing logic alone and not by how busy the machine is (the wall-clock
tests of tests/test_ros2.py measure the same run on the real clock)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from tests.conftest import episode_with

pytest.importorskip("cyclonedds")
DOMAIN = 58  # not tests/test_ros2.py's, which may run beside this file
WORK_S = 20e-6  # virtual work between two reads of the clock
STALL_AT_US, STALL_S = 400_000, 0.15  # the process stalls once, 150 ms, at 0.4 s of sim time


class VirtualTime:
    """``time`` for fwavsim.bridge.live: every read of the clock costs WORK_S, a sleep
    advances it by its argument, and a stall at STALL_AT_US jumps it by STALL_S."""

    def __init__(self):
        self.now = 1000.0
        self.sleeps: list[float] = []

    def perf_counter(self) -> float:
        self.now += WORK_S
        return self.now

    def time(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now += s

    def probe(self, topic: str, t_us: int, _wall: float) -> None:
        if topic == "/clock" and t_us == STALL_AT_US:
            self.now += STALL_S


def test_paced_schedule_is_kept_and_caught_up_after_a_stall(tmp_path, monkeypatch):
    """At half real time each 500 Hz update is due 4 ms of wall time after the previous:
    the bridge sleeps until it is due, so every update before the stall is on time. After
    a 150 ms stall it sleeps no more until it has caught up, then is on time again: the
    lateness falls by one period less the work at each update, and nothing is lost, so
    the run takes exactly 1.5 s / 0.5 of wall time (no drift)."""
    import fwavsim.bridge.live as live

    clock = VirtualTime()
    monkeypatch.setattr(
        live,
        "time",
        SimpleNamespace(perf_counter=clock.perf_counter, sleep=clock.sleep, time=clock.time),
    )
    cfg = episode_with(
        {
            "duration_s": 1.5,
            "reference": {"type": "hover", "position_m": [0.0, 0.0, 1.0]},
            "wind": {"type": "constant"},
        },
        {
            "sensors": {"imu": {"rate_hz": 1000.0}},
            "bridge": {
                "mode": "paced",
                "real_time_factor": 0.5,
                "loopback": True,
                "domain_id": DOMAIN,
                "discovery_s": 0.0,
            },
        },
    )
    ((summary, stats),) = live.run_bridge(cfg, tmp_path, probe=clock.probe)
    assert summary.completed
    late = stats["lateness_s"]
    assert late["n"] == 750  # 1.5 s at 500 Hz
    ticks = np.array(late["late_ticks"])  # (sim s, late s) of every update > 1 ms late
    period = 2e-3 / 0.5  # wall time between two updates
    # Late only from the stall until caught up: each late update is the first after it,
    # one period later than the one before, and less late by one period less its work.
    assert ticks[0, 0] == pytest.approx(STALL_AT_US * 1e-6 + 2e-3)
    assert np.allclose(np.diff(ticks[:, 0]), 2e-3)
    drop = -np.diff(ticks[:, 1])
    assert np.all(drop > 0.5 * period) and np.all(drop < period), drop
    assert len(ticks) <= STALL_S / (0.5 * period) + 1
    assert ticks[0, 1] == pytest.approx(STALL_S, abs=period)
    assert late["last"] < 1e-3 and late["p50"] < 1e-3
    # It slept at every update but the stalled ones, never longer than a period.
    assert len(clock.sleeps) >= 750 - len(ticks) - 2 and max(clock.sleeps) <= period
    assert stats["real_time_factor"] == pytest.approx(0.5, rel=1e-3)
