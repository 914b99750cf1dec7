"""The episode runner: initialise, execute, log; end on the duration or a recorded reason.

Records go to sinks (anything with ``open_stream``, ``write``, ``write_sample``,
``close``; see :class:`fwavsim.io.sinks.Sink`). The runner never imports I/O: sinks are
passed in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from fwavsim.config.schema import EpisodeConfig
from fwavsim.sim.records import CONTROL_COLUMNS, CYCLE_COLUMNS, STATE_COLUMNS
from fwavsim.sim.simulator import Simulator

CHUNK_ROWS = 4096
TERMINATION_CHECK_HZ = 500.0  # minimum rate of the termination checks

TERMINATION_REASONS = (
    "duration",
    "ground_contact",
    "collision",
    "tilt_limit",
    "altitude_limit",
    "speed_limit",
    "angular_rate_limit",
    "diverged",
    "no_command",  # the ROS 2 bridge's lockstep: commands stopped (bridge.on_silence)
    "wall_limit",  # the ROS 2 bridge: bridge.wall_limit_s of wall time passed
)


@dataclass
class EpisodeSummary:
    """What happened in an episode (SI units)."""

    name: str
    index: int
    seed: int
    termination_reason: str
    termination_message: str
    ticks: int
    duration_s: float
    state_rows: int
    cycles: int
    stats: dict[str, float] = field(default_factory=dict)
    sensor_rows: dict[str, int] = field(default_factory=dict)  # rows per sensor stream
    control_rows: int = 0  # rows of the control stream (0: not logged)

    @property
    def completed(self) -> bool:
        return self.termination_reason == "duration"


class _Buffer:
    """Row buffer of one stream that the simulator fills in place; flushed to the sinks."""

    def __init__(self, name: str, n_columns: int, sinks: Sequence, live: Sequence = ()):
        self.name, self.sinks, self.live = name, sinks, live
        self.t_us = np.zeros(CHUNK_ROWS, dtype=np.int64)
        self.rows = np.zeros((CHUNK_ROWS, n_columns))
        self.n = 0  # rows in the buffer
        self.flushed = 0  # rows already handed to the sinks
        self.pushed = 0  # rows of the buffer already handed to the live sinks

    @property
    def total(self) -> int:
        return self.flushed + self.n

    def make_room(self, rows: int) -> None:
        if CHUNK_ROWS - self.n < rows:
            self.flush()

    def push(self) -> None:
        """Hand the rows made since the last push to the live sinks."""
        if self.n > self.pushed:
            for sink in self.live:
                sink.write(
                    self.name, self.t_us[self.pushed : self.n], self.rows[self.pushed : self.n]
                )
        self.pushed = self.n

    def flush(self) -> None:
        self.push()
        self.pushed = 0
        if self.n:
            for sink in self.sinks:
                sink.write(self.name, self.t_us[: self.n], self.rows[: self.n])
        self.flushed += self.n
        self.n = 0


class EpisodeStop(Exception):  # noqa: N818 (a request to end the episode, not an error)
    """Raised by a controller or reference in its update to end the episode there, as an
    early end with ``reason`` (one of :data:`TERMINATION_REASONS`) and
    ``message``: the ROS 2 bridge's lockstep ends an episode so when its commands stop
    (``bridge.on_silence = "stop"``) or its wall-clock limit passes."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason, self.message = reason, message


def check_termination(cfg: EpisodeConfig, sim) -> tuple[str, str] | None:
    """Why the episode of ``cfg`` stops now, (reason, message), or None; ``sim`` a
    :class:`Simulator` or anything with its flight interface (the averaged model's
    :class:`~fwavsim.sim.averaged_sim.AveragedSimulator`)."""
    term = cfg.termination
    # MuJoCo resets the state when qacc blows up; its warning counter says it happened.
    bad_qacc = (
        isinstance(sim, Simulator)
        and sim.data.warning[int(mujoco.mjtWarning.mjWARN_BADQACC)].number > 0
    )
    if sim.diverged or bad_qacc:
        return "diverged", "non-finite or exploding state (|qvel| or qacc out of range)"
    state = sim.base_state()
    if not np.all(np.isfinite(state.position_m)):
        return "diverged", "non-finite position"
    if term.on_ground_contact and sim.in_ground_contact():
        hit = sim.contact_object()
        if hit is not None:
            return "collision", f"hit {hit} at {np.round(state.position_m, 3).tolist()} m"
        return "ground_contact", f"contact at z = {state.position_m[2]:.3f} m"
    z_body = state.rotation[:, 2]
    tilt = math.degrees(math.acos(float(np.clip(z_body[2], -1.0, 1.0))))
    if tilt > term.max_tilt_deg:
        return "tilt_limit", f"tilt {tilt:.1f} deg > {term.max_tilt_deg} deg"
    if not term.min_altitude_m <= state.position_m[2] <= term.max_altitude_m:
        return "altitude_limit", (
            f"z = {state.position_m[2]:.3f} m outside [{term.min_altitude_m}, "
            f"{term.max_altitude_m}]"
        )
    speed = float(np.linalg.norm(state.velocity_m_s))
    if speed > term.max_speed_m_s:
        return "speed_limit", f"speed {speed:.2f} m/s > {term.max_speed_m_s}"
    rate = float(np.linalg.norm(state.angular_velocity_rad_s))
    if rate > term.max_angular_rate_rad_s:
        return (
            "angular_rate_limit",
            f"angular rate {rate:.1f} rad/s > {term.max_angular_rate_rad_s}",
        )
    return None


def _estimate_error(estimate, truth) -> tuple[float, float, float]:
    """Position [m], velocity [m/s] and attitude [rad] error of ``estimate``."""
    dq = np.zeros(4)
    mujoco.mju_mulQuat(
        dq, np.array([1.0, -1.0, -1.0, -1.0]) * truth.quaternion_wxyz, estimate.quaternion_wxyz
    )
    return (
        float(np.linalg.norm(estimate.position_m - truth.position_m)),
        float(np.linalg.norm(estimate.velocity_m_s - truth.velocity_m_s)),
        2.0 * math.atan2(float(np.linalg.norm(dq[1:])), abs(float(dq[0]))),
    )


def run_episode(
    cfg: EpisodeConfig,
    sim: Simulator,
    controller,
    reference,
    sinks: Sequence = (),
    *,
    sensors: Sequence = (),
    index: int = 0,
    seed: int = 0,
    progress: Callable[[float], None] | None = None,
    estimator=None,
    live: Sequence = (),
) -> EpisodeSummary:
    """Run ``sim`` (already reset to its initial state) for ``cfg.duration_s``.

    ``controller`` is called at its ``rate_hz`` (each call's reference and command go to
    the ``control`` stream); states are recorded at ``cfg.logging.state_rate_hz`` (every
    step if None); completed wingbeats go to the ``cycles`` stream. Each of ``sensors``
    (:class:`fwavsim.sensors.Sensor`) is sampled at its clock's ticks into a stream of its
    name, and the samples it hands over (``pop_samples()``, after its reset and after each
    of its samples: a camera's calibration and frames, LiDAR scans) go to every sink's
    ``write_sample``. ``progress`` receives the fraction done now and then.

    ``estimator`` (:class:`fwavsim.control.estimator.ImuPropagator` or ``MocapEkf``,
    required when ``cfg.controller_input`` is not ``"true-state"``) starts from the true
    state now, is handed every sensor row (``observe(sensor, tick, row)``) and gives the
    controller its estimate instead of the true state; the state stream and the tracking
    error stay true.

    ``live`` sinks (the ROS 2 bridge) get each row as soon as it is made, before the
    controller update of its tick, instead of in chunks (samples as the others), and
    ``flush()`` once the last rows are in; rows a divergence drops from the files have
    been sent to them already.
    """
    if (estimator is not None) != (cfg.controller_input != "true-state"):
        raise ValueError(
            f"controller_input={cfg.controller_input!r} "
            + ("needs an estimator" if estimator is None else "takes no estimator")
        )
    dt = sim.dt
    n_steps = int(round(cfg.duration_s / dt))
    control_every = max(1, int(round(1.0 / (controller.rate_hz * dt))))
    rate = cfg.logging.state_rate_hz
    log_every = 1 if rate is None else max(1, int(round(1.0 / (rate * dt))))
    for sink in (*sinks, *live):
        sink.open_stream("state", ["t_us", *STATE_COLUMNS])
        if cfg.logging.cycle_averages:
            sink.open_stream("cycles", ["t_us", *CYCLE_COLUMNS])
        if cfg.logging.control:
            sink.open_stream("control", ["t_us", *CONTROL_COLUMNS])
    state_buf = _Buffer("state", len(STATE_COLUMNS), sinks, live)
    cycle_buf = _Buffer("cycles", len(CYCLE_COLUMNS), sinks)
    control_buf = _Buffer("control", len(CONTROL_COLUMNS), sinks)
    log_control = cfg.logging.control

    def hand_over(sensor) -> None:
        """The samples ``sensor`` has made since the last call, to every sink."""
        for sample in getattr(sensor, "pop_samples", list)():
            for sink in (*sinks, *live):
                sink.write_sample(sample)

    sensor_bufs = []
    for sensor in sensors:
        for sink in (*sinks, *live):
            sink.open_stream(sensor.name, ["t_us", *sensor.columns])
        sensor.reset()
        hand_over(sensor)  # what a reset makes (a camera's calibration)
        sensor_bufs.append(_Buffer(sensor.name, len(sensor.columns), sinks, live))
    live_bufs = [state_buf, *sensor_bufs] if live else []
    dt_us = sim.dt_us
    if estimator is not None:
        estimator.reset(sim.base_state(), 0)
    estimate_errors = []  # position [m], velocity [m/s], attitude [rad] at controller ticks

    def sample_sensors(tick: int) -> None:
        for sensor, buf in zip(sensors, sensor_bufs):
            if not sensor.clock.due(tick):
                continue
            row = sensor.sample(sim)
            if row is not None:  # a sensor may emit a row only now and then (a sweep)
                # A row may describe an earlier tick (a sweep scan: its first slice's).
                buf.t_us[buf.n] = getattr(sensor, "row_tick", tick) * dt_us
                buf.rows[buf.n] = row
                buf.n += 1
                if estimator is not None:
                    estimator.observe(sensor, tick, row)
            hand_over(sensor)

    errors = []
    reason, message = "duration", f"ran the full {cfg.duration_s} s"
    # Termination is checked at the controller's rate or at 500 Hz, whichever is faster.
    check_every = min(control_every, max(1, round(1.0 / (TERMINATION_CHECK_HZ * dt))))
    steps_per_cycle = 1.0 / (cfg.vehicle.wingbeat.max_frequency_hz * dt)
    cycles = cfg.logging.cycle_averages
    # State, cycle, control and sensor rows up to the last check that found a sound state.
    healthy = (0, 0, 0, [0] * len(sensors))
    progress_every = max(1, n_steps // 200)
    tick = 0
    while tick < n_steps:
        if tick % check_every == 0:
            stop = check_termination(cfg, sim)
            if stop is not None:
                reason, message = stop
                break
            # Flush only here, right after a sound check: rows after it stay droppable.
            state_buf.make_room(check_every // log_every + 2)
            if cycles:
                cycle_buf.make_room(int(check_every / steps_per_cycle) + 2)
            if log_control:
                control_buf.make_room(check_every // control_every + 2)
            for buf in sensor_bufs:
                buf.make_room(check_every + 2)
            healthy = (
                state_buf.total,
                cycle_buf.total,
                control_buf.total,
                [b.total for b in sensor_bufs],
            )
        sample_sensors(tick)
        for buf in live_bufs:
            buf.push()
        if tick % control_every == 0:
            t = sim.time_s
            try:  # the reference and the controller may end the episode (EpisodeStop)
                ref = reference.sample(t)
                state = sim.base_state()
                errors.append(float(np.linalg.norm(ref.position - state.position_m)))
                if estimator is not None:
                    estimate = estimator.state(tick)
                    estimate_errors.append(_estimate_error(estimate, state))
                    state = estimate
                command = controller.update(t, state, ref)
            except EpisodeStop as stop:
                reason, message = stop.reason, stop.message
                break
            sim.set_command(command)
            if log_control:
                row = control_buf.rows[control_buf.n]
                row[:9] = (*ref.position, *ref.velocity, *ref.acceleration)
                row[9] = ref.yaw_rad
                row[10:] = command.as_array()
                control_buf.t_us[control_buf.n] = sim.tick * dt_us
                control_buf.n += 1
        if progress is not None and tick % progress_every < check_every:
            progress(tick / n_steps)
        n = min(
            check_every - tick % check_every,
            control_every - tick % control_every,
            n_steps - tick,
            *(sensor.clock.next_after(tick) - tick for sensor in sensors),
        )
        done, state_buf.n, n_cycles = sim.advance(
            n,
            record_every=log_every,
            rec_t=state_buf.t_us,
            rec_rows=state_buf.rows,
            rec_start=state_buf.n,
            cyc_t=cycle_buf.t_us if cycles else None,
            cyc_rows=cycle_buf.rows if cycles else None,
            cyc_start=cycle_buf.n,
        )
        if cycles:
            cycle_buf.n = n_cycles
        tick += done
        if sim.diverged:
            break
        if done == 0:  # the buffers always have room for a check interval
            raise RuntimeError(
                f"no step advanced at tick {tick}: wingbeat faster than the buffers allow "
                f"(command frequency {sim.applied_command[0]:.1f} Hz)"
            )
    stop = check_termination(cfg, sim)
    if stop is not None and reason == "duration":
        reason, message = stop
    if reason == "diverged":
        # Rows since the last sound check may hold an exploding (or MuJoCo-reset) state.
        state_buf.n -= min(state_buf.total - healthy[0], state_buf.n)
        cycle_buf.n -= min(cycle_buf.total - healthy[1], cycle_buf.n)
        control_buf.n -= min(control_buf.total - healthy[2], control_buf.n)
        for buf, total in zip(sensor_bufs, healthy[3]):
            buf.n -= min(buf.total - total, buf.n)
        for buf in live_bufs:
            buf.pushed = min(buf.pushed, buf.n)
    for buf in live_bufs:  # the live sinks first: the files take a while
        buf.push()
    for sink in live:
        sink.flush()
    state_buf.flush()
    if cycles:
        cycle_buf.flush()
    if log_control:
        control_buf.flush()
    for buf in sensor_bufs:
        buf.flush()
    if progress is not None:
        progress(1.0)
    err = np.array(errors) if errors else np.zeros(1)
    final = sim.base_state()
    stats = {
        "position_error_rms_m": float(np.sqrt(np.mean(err**2))),
        "position_error_max_m": float(err.max()),
        "final_position_m": final.position_m.tolist(),
        "final_speed_m_s": float(np.linalg.norm(final.velocity_m_s)),
        "turbulence_sigma_m_s": sim.turbulence_intensity_m_s,
        # Controller commands the vehicle held to its limits (Simulator.set_command).
        "commands_clipped": sim.commands_clipped,
    }
    if estimate_errors:
        e = np.array(estimate_errors)
        rms = np.sqrt(np.mean(e**2, axis=0))
        stats.update(
            estimate_position_error_rms_m=float(rms[0]),
            estimate_position_error_max_m=float(e[:, 0].max()),
            estimate_velocity_error_rms_m_s=float(rms[1]),
            estimate_attitude_error_rms_deg=float(np.degrees(rms[2])),
        )
    return EpisodeSummary(
        name=cfg.name,
        index=index,
        seed=seed,
        termination_reason=reason,
        termination_message=message,
        ticks=sim.tick,
        duration_s=sim.time_s,
        state_rows=state_buf.total,
        cycles=cycle_buf.total,
        control_rows=control_buf.total,
        stats=stats,
        sensor_rows={s.name: b.total for s, b in zip(sensors, sensor_bufs)},
    )
