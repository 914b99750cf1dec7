"""The live bridge: an episode run as ``fwavsim run`` runs it (the same files), with every
row published as it is made, and the controller's input taken from ROS 2.

Pieces, each small and given to :func:`fwavsim.pipeline.run_episode_to`:

- :class:`LivePublisher`, a live sink (:class:`fwavsim.io.sinks.Sink`): each state and
  IMU row, LiDAR scan and camera frame goes out on its topics as soon as the runner
  makes it;
- :class:`BridgeReference`, wrapping the episode's reference: it paces simulated time
  (``paced``), publishes ``/clock`` at each controller update and, with
  ``bridge.input = "setpoint"``, returns the external setpoint;
- :class:`BridgeController`, wrapping the onboard controller: with ``bridge.input =
  "wingbeat"`` it returns the external wingbeat command.

Input ticks (``bridge.input_rate_hz``) and the failsafe (docs/ros2.md):

- ``lockstep``: at each input tick the bridge has published every row up to it and
  ``/clock``; it then waits up to ``timeout_s`` of wall time for a command stamped at
  that tick or later. The wall time from ``/clock`` to that command is the measured
  latency.
- A command applies ``latency_s`` of sim time after its stamp (the injected latency).
- Without a new command the last one is held for ``hold_s``; then the onboard controller
  hovers where the vehicle is (failsafe), until commands come again. Before the first
  command the onboard controller flies the episode's reference.

A subscriber that disappears costs nothing: sensor topics are best effort, and the
reliable ones keep only their last samples, so a writer never waits for a reader.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.sub import InvalidSample
from cyclonedds.util import duration

from fwavsim.control.base import ReferenceSample
from fwavsim.control.reference import HoverReference
from fwavsim.io.encode import box_records, camera_info_record, stored_depth_m
from fwavsim.io.ros2.messages import (
    IMU_NEEDS,
    STATE_NEEDS,
    WINGBEAT_FIELDS,
    Messages,
    ground_truth_every,
    topics_for,
)
from fwavsim.sensors.samples import CameraFrame, CameraInfo, LidarScan, Sample
from fwavsim.sim.episode import EpisodeStop
from fwavsim.vehicle.kinematics import WingbeatCommand

LATE_S = 1e-3  # paced: a controller update this far behind the wall clock is late
MAX_LATE_TICKS = 1000  # bridge.json lists at most this many late updates, failsafe events
WAIT_SLICE_S = 0.05  # lockstep: how often a wait checks that the command nodes are there


def yaw_of(w: float, x: float, y: float, z: float) -> float:
    """The heading [rad] about world z of attitude quaternion (w, x, y, z)."""
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@dataclass
class BridgeStats:
    """What the bridge measured (wall times [s]; counts of input ticks)."""

    mode: str
    input: str
    published: dict[str, int] = field(default_factory=dict)
    lateness_s: list[float] = field(default_factory=list)  # paced: wall behind schedule
    late_ticks: list[tuple[float, float]] = field(default_factory=list)  # (sim s, late s)
    latency_s: list[float] = field(default_factory=list)  # lockstep: /clock -> command
    ticks: dict[str, int] = field(
        default_factory=lambda: {"external": 0, "hold": 0, "failsafe": 0, "onboard": 0}
    )
    timeouts: int = 0
    silent_ticks: int = 0  # lockstep, on_silence failsafe: input ticks not waited for
    silences: list = field(default_factory=list)  # lockstep: when commands stopped, and why
    failsafe_engaged: int = 0
    failsafe_at: list = field(default_factory=list)  # (sim time [s], hover point [m])
    wall_s: float = 0.0
    sim_s: float = 0.0

    def summary(self) -> dict:
        """The measurements as ``bridge.json``'s dict: counts, wall and sim time [s], real-time
        factor, lateness and command latency [s] as n, p50, p99 and max, failsafe events."""

        def pct(values: list[float]) -> dict:
            if not values:
                return {"n": 0}
            v = np.asarray(values)
            return {
                "n": len(v),
                "p50": float(np.percentile(v, 50)),
                "p99": float(np.percentile(v, 99)),
                "max": float(v.max()),
            }

        late = self.lateness_s
        return {
            "mode": self.mode,
            "input": self.input,
            "published": dict(self.published),
            "wall_s": self.wall_s,
            "sim_s": self.sim_s,
            "real_time_factor": self.sim_s / self.wall_s if self.wall_s > 0 else None,
            "lateness_s": {
                **pct(late),
                "last": late[-1] if late else None,
                "late_over_1ms": int(sum(x > LATE_S for x in late)),
                "late_ticks": [list(x) for x in self.late_ticks],
            },
            "command_latency_s": pct(self.latency_s),
            "input_ticks": dict(self.ticks),
            "timeouts": self.timeouts,
            "silent_ticks": self.silent_ticks,
            "silences": self.silences[:MAX_LATE_TICKS],
            "failsafe_engaged": self.failsafe_engaged,
            "failsafe_at": [[t, p] for t, p in self.failsafe_at[:MAX_LATE_TICKS]],
        }


class LivePublisher:
    """A live sink: publishes the episode's rows and sensor samples on their topics."""

    def __init__(
        self, transport, build: Messages, meta: dict, stats: BridgeStats, gt_every: int = 1
    ):
        self.t, self.build, self.stats = transport, build, stats
        self.gt_every = gt_every
        cam = meta["config"]["sensors"].get("camera") or {}
        self._depth_format = cam.get("depth_format")
        self.columns: dict[str, list[str]] = {}
        self._state_rows = 0
        self._static_sent = False
        self._pending: dict[str, list] = {"state": [], "imu": []}
        self._picks: dict[str, np.ndarray] = {}
        self.probe = None  # probe(topic, t_us, wall time [s]) after each publish (the bench)
        self.view = None  # a FoxgloveView, where bridge.foxglove_port is set

    def send(self, rows: list) -> None:
        """Publish [(t_us, topic, CDR bytes)]."""
        for t_us, topic, data in rows:
            self.t.publish_raw(topic, data)
            self.stats.published[topic] = self.stats.published.get(topic, 0) + 1
            if self.view is not None:
                self.view.log(topic, self.build.bag_time_ns(t_us), data)
            if self.probe is not None:
                self.probe(topic, t_us, time.time())

    # ---------------------------------------------------------------- the Sink protocol
    def open_stream(self, name: str, columns: list[str]) -> None:
        """Note stream ``name``'s ``columns``."""
        self.columns[name] = list(columns)

    def write(self, name: str, t_us: np.ndarray, rows: np.ndarray) -> None:
        """Queue the state and IMU rows stamped ``t_us`` [us] for the next :meth:`flush`
        (the LiDAR and camera index rows go out with their samples)."""
        if name in ("state", "imu"):
            self._pending[name].append((t_us.copy(), rows.copy()))

    def flush(self) -> None:
        """Publish the state and IMU rows made since the last flush (each controller update:
        one batch costs about as much as one row)."""
        for name, chunks in self._pending.items():
            if not chunks:
                continue
            if len(chunks) == 1:
                t_us, rows = chunks[0]
            else:
                t_us = np.concatenate([c[0] for c in chunks])
                rows = np.concatenate([c[1] for c in chunks])
            chunks.clear()
            if name == "imu":
                self.send(self.build.imu_rows(t_us, self._columns(name, rows, IMU_NEEDS)))
                continue
            if not self._static_sent:
                self.send(self.build.serialized(t_us[0], self.build.static_tf(int(t_us[0]))))
                self._static_sent = True
            # Every gt_every-th row of the episode, counted across flushes.
            keep = (self._state_rows + np.arange(len(t_us))) % self.gt_every == 0
            self._state_rows += len(t_us)
            if keep.any():
                self.send(
                    self.build.state_rows(t_us[keep], self._columns(name, rows[keep], STATE_NEEDS))
                )

    def _columns(self, name: str, rows: np.ndarray, needs: list[str]) -> np.ndarray:
        """The columns ``needs`` of a stream's rows, in that order."""
        if name not in self._picks:
            self._picks[name] = np.array([self.columns[name].index(c) - 1 for c in needs])
        return rows[:, self._picks[name]]

    def write_sample(self, sample: Sample) -> None:
        """Publish a LiDAR scan or a camera frame now (a camera's info is kept for its
        frames' camera_info). Their arrays are published as the episode's files hold
        them, as the bag export gives them: depth in whole millimetres where its format
        is png16, boxes to 9 significant digits."""
        if isinstance(sample, CameraInfo):
            self.build.camera_info = camera_info_record(sample)
        elif isinstance(sample, LidarScan):
            scan = {
                "points": sample.points,
                "time_offset_s": sample.time_offset_s,
                "ring": sample.ring,
                "instance": sample.instance,
                "class_id": sample.class_id,
                "boxes": box_records(sample.boxes),
            }
            self.send(self.build.serialized(sample.t_us, self.build.scan(sample.t_us, scan)))
        elif isinstance(sample, CameraFrame):
            # Stamped at its mid-exposure (of its middle band), the time of the pose its
            # depth and segmentation were rendered at.
            images = {"rgb": sample.rgb}
            if sample.depth_m is not None:
                images["depth_m"] = stored_depth_m(sample.depth_m, self._depth_format)
            if sample.class_id is not None:
                images["class_id"], images["instance"] = sample.class_id, sample.instance
            t_us = sample.t_mid_us
            self.send(self.build.serialized(t_us, self.build.frame(t_us, images)))

    def close(self, meta: dict) -> None:
        """The Sink protocol's end (a live sink gets ``flush()`` from the runner instead)."""
        self.flush()

    def abort(self) -> None:
        """Nothing to undo: what went out is out."""


class Inputs:
    """The bridge's subscriptions and the lockstep wait: commands of ``kind``
    (``wingbeat`` or ``setpoint``) as (stamp [us of sim time], value), in stamp order."""

    def __init__(self, transport, build: Messages, kind: str):
        self.build, self.kind = build, kind
        names = (
            ["/fwavsim/wingbeat_command", "/fwavsim/wingbeat_command/joint_state"]
            if kind == "wingbeat"
            else ["/fwavsim/setpoint", "/fwavsim/setpoint/pose"]
        )
        self.readers = {n: transport.reader(n) for n in names}
        self.waitset = WaitSet(transport.participant)
        mask = SampleState.NotRead | ViewState.Any | InstanceState.Any
        self._conditions = [ReadCondition(r, mask) for r in self.readers.values()]
        for c in self._conditions:
            self.waitset.attach(c)
        self.queue: list[tuple[int, object]] = []
        self.newest_us = -1
        self.had_writer = False  # a command node was matched once

    def writers(self) -> int:
        """How many DDS writers (command nodes) the input topics match now."""
        n = sum(r.get_subscription_matched_status().current_count for r in self.readers.values())
        self.had_writer |= n > 0
        return n

    def gone(self) -> bool:
        """Whether the command nodes that were matched have all left DDS (a controller
        that exited or was killed: DDS drops it at once or when its lease expires)."""
        return self.writers() == 0 and self.had_writer

    def poll(self) -> None:
        """Take everything that has arrived."""
        for name, reader in self.readers.items():
            for sample in reader.take(N=256):
                if isinstance(sample, InvalidSample):  # a writer left (its instance state)
                    continue
                parsed = self._parse(name, sample)
                if parsed is not None:
                    self.queue.append(parsed)
                    self.newest_us = max(self.newest_us, parsed[0])
        self.queue.sort(key=lambda c: c[0])

    def drain(self) -> None:
        """Drop everything that has arrived."""
        self.poll()
        self.queue.clear()
        self.newest_us = -1

    def wait(self, t_us: int, timeout_s: float) -> bool:
        """Wait until a command stamped ``t_us`` or later has arrived (True), or
        ``timeout_s`` of wall time has passed or the command nodes have gone (False)."""
        deadline = time.perf_counter() + timeout_s
        self.poll()
        while self.newest_us < t_us:
            left = deadline - time.perf_counter()
            if left <= 0 or self.gone():
                return False
            # In slices, so that a node leaving ends the wait within one.
            self.waitset.wait(duration(seconds=min(left, WAIT_SLICE_S)))
            self.poll()
        return True

    def due(self, t_us: int):
        """(stamp, value) of the newest command stamped at or before ``t_us`` (None if
        none); older ones are dropped."""
        k = 0
        while k < len(self.queue) and self.queue[k][0] <= t_us:
            k += 1
        if k == 0:
            return None
        newest = self.queue[k - 1]
        del self.queue[:k]
        return newest

    def _parse(self, name: str, s):
        stamp = self.build.stamp_us(s.header.stamp)
        if name == "/fwavsim/wingbeat_command":
            return stamp, WingbeatCommand(*(float(getattr(s, f)) for f in WINGBEAT_FIELDS))
        if name == "/fwavsim/wingbeat_command/joint_state":
            values = dict(zip(s.name, s.position))
            if set(values) != set(WINGBEAT_FIELDS):
                return None  # not a wingbeat command: ignored (docs/ros2.md)
            return stamp, WingbeatCommand(*(float(values[f]) for f in WINGBEAT_FIELDS))
        if name == "/fwavsim/setpoint":
            return stamp, ReferenceSample(
                np.array([s.position.x, s.position.y, s.position.z]),
                np.array([s.velocity.x, s.velocity.y, s.velocity.z]),
                np.array([s.acceleration.x, s.acceleration.y, s.acceleration.z]),
                float(s.yaw_rad),
            )
        q = s.pose.orientation
        yaw = yaw_of(q.w, q.x, q.y, q.z)
        p = s.pose.position
        return stamp, ReferenceSample(np.array([p.x, p.y, p.z]), np.zeros(3), np.zeros(3), yaw)


class Bridge:
    """The bridge of one episode: ``reference(ref)`` and ``controller(ctrl)`` wrap the
    episode's, ``publisher`` is its live sink, ``stats`` what it measured."""

    def __init__(self, cfg, meta: dict, transport, notice=None):
        b = cfg.bridge
        self.notice = notice or (lambda text: None)  # a line for the user
        self.cfg, self.b, self.t = cfg, b, transport
        self.build = Messages(meta)
        self.stats = BridgeStats(b.mode, b.input)
        self.publisher = LivePublisher(
            transport, self.build, meta, self.stats, ground_truth_every(meta["config"])
        )
        for topic in topics_for(meta):
            transport.writer(topic.name)
        self.inputs = Inputs(transport, self.build, b.input) if b.input != "none" else None
        rate = b.input_rate_hz or cfg.controller.rate_hz
        self.input_every_us = round(1e6 / rate)
        self.latency_us = round(b.latency_s * 1e6)
        self.hold_us = round(b.hold_s * 1e6)
        self._wall0: float | None = None
        self._started: float | None = None  # the wall time of the first update [s]
        self._missed = 0  # lockstep: input ticks in a row without a command
        self._silent = False  # lockstep, on_silence: stopped waiting (failsafe) or said so
        self._last_tick: tuple[float, float] | None = None  # (sim [s], wall [s])
        self._last: tuple[int, object] | None = None  # the command in force
        self._failsafe: HoverReference | None = None
        self.view = None  # the Foxglove view, set by run_bridge
        self.mode_now = "onboard"
        self.current: object | None = None  # this update's input (Bridge.tick's result)

    def start(self) -> None:
        """Load the compiled packers, and wait ``discovery_s`` for DDS discovery; the wall
        clock of ``paced`` starts at the first controller update."""
        zero = np.zeros(1, np.int64)
        self.build.clock_rows(zero)
        self.build.state_rows(zero, np.zeros((1, len(STATE_NEEDS))))
        if self.build.imu_cov is not None:
            self.build.imu_rows(zero, np.zeros((1, len(IMU_NEEDS))))
        time.sleep(self.b.discovery_s)
        if self.inputs is not None:  # commands left from an earlier episode of the run
            self.inputs.drain()

    def finish(self) -> dict:
        """Publish the last rows; what the bridge measured (:meth:`BridgeStats.summary`)."""
        self.publisher.flush()
        # From the first controller update to the last (the files written after it are not
        # part of the flight).
        t_s, wall = self._last_tick or (0.0, self._wall0)
        self.stats.wall_s = wall - self._wall0 if self._wall0 is not None else 0.0
        self.stats.sim_s = t_s
        return self.stats.summary()

    # ---------------------------------------------------------------- each update
    def tick(self, t_s: float, state_now) -> object | None:
        """Called at each controller update (time ``t_s``): pace, publish /clock, take the
        input. Returns the input in force (a WingbeatCommand or a ReferenceSample), or
        None where the onboard controller flies its own reference; ``state_now`` gives
        the failsafe's hover point."""
        t_us = round(t_s * 1e6)
        if self._wall0 is None:  # the first update is on time by definition
            self._wall0 = time.perf_counter() - t_s / self.b.real_time_factor
            self._started = time.perf_counter()
        limit = self.b.wall_limit_s
        if limit is not None and time.perf_counter() - self._started > limit:
            raise EpisodeStop(
                "wall_limit",
                f"bridge.wall_limit_s = {limit:g} s of wall time passed at t = {t_s:.3f} s",
            )
        if self.b.mode == "paced":
            target = self._wall0 + t_s / self.b.real_time_factor
            ahead = target - time.perf_counter()
            if ahead > 0:
                time.sleep(ahead)
            late = max(0.0, time.perf_counter() - target)
            self.stats.lateness_s.append(late)
            if late > LATE_S and len(self.stats.late_ticks) < MAX_LATE_TICKS:
                self.stats.late_ticks.append((t_s, late))
        self._last_tick = (t_s, time.perf_counter())  # after pacing: the update's wall time
        self.publisher.flush()  # the rows before this update, never before their wall time
        sent = time.perf_counter()
        self.publisher.send(self.build.clock_rows(np.array([t_us])))
        if self.inputs is None:
            return None
        if t_us % self.input_every_us:
            return self._in_force(t_us, state_now, count=False)
        if self.b.mode == "lockstep":
            self._lockstep(t_us, sent)
        else:
            self.inputs.poll()
        newest = self.inputs.due(t_us - self.latency_us)
        if newest is not None and (self._last is None or newest[0] >= self._last[0]):
            self._last = newest  # a command stamped before the one in force is ignored
        return self._in_force(t_us, state_now, count=True)

    def _lockstep(self, t_us: int, sent: float) -> None:
        """Wait for this input tick's command; once commands stop, say so and apply
        ``bridge.on_silence`` (the module docstring)."""
        b = self.b
        if self._silent and b.on_silence == "failsafe":
            self.inputs.poll()
            if not self.inputs.queue:
                self.stats.silent_ticks += 1
                return
            self.notice(
                f"lockstep: commands again at t = {t_us / 1e6:.3f} s; waiting at every tick"
            )
            self._silent, self._missed = False, 0
            return
        if self.inputs.wait(t_us, b.timeout_s):
            self.stats.latency_s.append(time.perf_counter() - sent)
            if self._silent:
                self.notice(f"lockstep: commands again at t = {t_us / 1e6:.3f} s")
            self._silent, self._missed = False, 0
            return
        self.stats.timeouts += 1
        self._missed += 1
        gone = self.inputs.gone()
        if self._silent or (self._missed < b.silence_ticks and not gone):
            return
        if gone:
            why = "the node that published them has left DDS"
        elif self.inputs.writers() == 0:
            why = "no node publishes them"
        else:
            why = "a node publishes them but sent none stamped at the tick"
        text = (
            f"lockstep: no command on {' or '.join(self.inputs.readers)} for {self._missed} "
            f"input tick(s) by t = {t_us / 1e6:.3f} s ({b.timeout_s:g} s timeout each): {why}"
        )
        self.stats.silences.append({"t_s": t_us / 1e6, "ticks": self._missed, "why": why})
        if b.on_silence == "stop":
            raise EpisodeStop("no_command", f"{text}; bridge.on_silence = stop ended the episode")
        self._silent = True
        self.notice(
            text
            + (
                "; going on at full speed, the onboard controller flying, until commands "
                "come again (bridge.on_silence = failsafe)"
                if b.on_silence == "failsafe"
                else "; still waiting at every tick (bridge.on_silence = wait)"
            )
        )

    def _in_force(self, t_us: int, state_now, count: bool):
        last = self._last
        if last is None:
            mode, value = "onboard", None
        elif t_us - self.latency_us - last[0] < self.input_every_us:  # this tick's command
            mode, value = "external", last[1]
        elif t_us - self.latency_us - last[0] < self.hold_us + self.input_every_us:
            mode, value = "hold", last[1]
        else:
            mode, value = "failsafe", None
        if mode == "failsafe" and self.mode_now != "failsafe":
            self.stats.failsafe_engaged += 1
            state = state_now()
            self.stats.failsafe_at.append((t_us / 1e6, state.position_m.tolist()))
            self._failsafe = HoverReference(state.position_m, yaw_of(*state.quaternion_wxyz))
        self.mode_now = mode
        if count:
            self.stats.ticks[mode] += 1
        if mode == "failsafe":
            return self._failsafe.sample(0.0)
        return value

    # ---------------------------------------------------------------- the wrappers
    def reference(self, reference, sim) -> BridgeReference:
        """The episode's ``reference`` wrapped so that each sample ticks the bridge
        (:class:`BridgeReference`); ``sim`` gives the failsafe its state."""
        return BridgeReference(self, reference, sim)

    def controller(self, controller) -> BridgeController:
        """The onboard ``controller`` wrapped to fly the external wingbeat command where one
        is in force (:class:`BridgeController`)."""
        return BridgeController(self, controller)


class BridgeReference:
    """The episode's reference, or the external setpoint (``bridge.input = "setpoint"``);
    each sample is a controller update's tick of the bridge."""

    def __init__(self, bridge: Bridge, reference, sim):
        self.bridge, self.reference, self.sim = bridge, reference, sim

    def sample(self, t_s: float) -> ReferenceSample:
        """Tick the bridge at ``t_s`` [s] and return the reference in force: the external
        setpoint or the failsafe's hover point (world z-up), else the episode's at ``t_s``."""
        got = self.bridge.current = self.bridge.tick(t_s, self.sim.base_state)
        # A setpoint, or a failsafe's hover point.
        return got if isinstance(got, ReferenceSample) else self.reference.sample(t_s)


class BridgeController:
    """The onboard controller, or the external wingbeat (``bridge.input = "wingbeat"``)."""

    def __init__(self, bridge: Bridge, controller):
        self.bridge, self.onboard = bridge, controller
        self.rate_hz = controller.rate_hz

    def update(self, t_s: float, state, reference: ReferenceSample) -> WingbeatCommand:
        """The external wingbeat command in force at this tick (set by
        :meth:`BridgeReference.sample`), else the onboard controller's update at ``t_s`` [s]."""
        got = self.bridge.current
        if isinstance(got, WingbeatCommand):
            return got
        return self.onboard.update(t_s, state, reference)


def run_bridge(
    cfg, out_dir, *, progress=None, on_start=None, probe=None, notice=None
) -> list[tuple]:
    """Run every episode of ``cfg`` through the bridge into ``out_dir/episode_NNNN`` (the
    files of ``fwavsim run``, plus ``bridge.json``: what the bridge measured). Returns
    ``[(summary, bridge stats), ...]``. ``on_start(bridge)`` is called once an episode's
    topics exist and discovery has had its time (``bridge.view.port``: the Foxglove
    server's); ``probe(topic, t_us, wall time)`` after each message published;
    ``notice(line)`` when lockstep's commands stop or come again."""
    from pathlib import Path

    from fwavsim import _json
    from fwavsim.bridge.dds import Transport
    from fwavsim.io.outlock import locked_output
    from fwavsim.pipeline import run_episode_to

    out_dir = Path(out_dir)
    results = []
    view = None
    with locked_output(out_dir, "fwavsim bridge"):
        transport = Transport(cfg.bridge.domain_id, loopback=cfg.bridge.loopback)
        try:
            trim_cache: dict = {}
            for index in range(cfg.episodes):
                meta = {"config": cfg.model_dump(mode="json")}
                bridge = Bridge(cfg, meta, transport, notice)
                bridge.publisher.probe = probe
                if cfg.bridge.foxglove_port is not None and view is None:
                    from fwavsim.bridge.foxglove_view import FoxgloveView

                    view = FoxgloveView(topics_for(meta), cfg.bridge.foxglove_port)
                bridge.view = bridge.publisher.view = view
                stats: dict = {}

                def wrap(setup, bridge=bridge):
                    bridge.start()
                    if on_start is not None:
                        on_start(bridge)
                    return (
                        bridge.reference(setup.reference, setup.sim),
                        bridge.controller(setup.controller),
                    )

                def extra(summary, bridge=bridge, stats=stats):
                    stats.update(bridge.finish())
                    return {
                        "bridge.json": (
                            _json.dumps(stats, indent=2, sort_keys=True) + "\n"
                        ).encode()
                    }

                on_progress = None if progress is None else (lambda f, i=index: progress(i, f))
                summary, _ = run_episode_to(
                    cfg,
                    out_dir,
                    index,
                    trim_cache,
                    on_progress,
                    live=[bridge.publisher],
                    wrap=wrap,
                    extra_files=extra,
                )
                results.append((summary, stats))
        finally:
            transport.close()
            if view is not None:
                view.close()
    return results
