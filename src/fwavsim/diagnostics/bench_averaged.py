"""Averaged-model benchmark (``fwavsim bench --averaged``): env-steps/s of one flight env
on the blade-element model and on the wingbeat-averaged model (``fidelity``), in the same
run and on the same episodes, and the averaged fleet's compiled step for N vehicles at
once as env-steps/s it could feed (the ratios, not the absolute figures, survive a noisy
machine)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from fwavsim.diagnostics.bench import call_rate

MODES = {
    # The policy alone, zero action, in a 3 m/s turbulent wind with a gust: the vehicle
    # falls within about a second, so resets are part of the figure (as early in training).
    "alone, 3 m/s": {"baseline": "none", "wind_speed_m_s": (3.0, 3.0)},
    # A residual on pid-gs, zero action: flies throughout; pid-gs runs in Python at 500 Hz.
    "residual, 3 m/s": {"baseline": "pid-gs", "wind_speed_m_s": (3.0, 3.0)},
}


@dataclass
class EnvRow:
    mode: str
    blade_element: float  # env-steps/s, resets included
    averaged: float
    averaged_without_resets: float  # env-steps/s of the steps alone

    @property
    def ratio(self) -> float:
        return self.averaged / self.blade_element


@dataclass
class FleetRow:
    n: int
    vehicle_steps_per_s: float  # RK4 steps of the fleet's step size x vehicles, per s
    env_steps_per_s: float  # the same as policy steps of 1 / control_rate_hz


@dataclass
class AveragedBench:
    vehicle: str
    control_rate_hz: float
    fleet_step_s: float
    envs: list[EnvRow] = field(default_factory=list)
    fleet: list[FleetRow] = field(default_factory=list)


def _env_rates(env, seconds: float) -> tuple[float, float]:
    """(env-steps/s with resets, env-steps/s of the steps alone) of zero actions."""
    action = np.zeros(env.action_space.shape, np.float32)
    env.reset(seed=0)
    steps, reset_s = 0, 0.0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(10):
            _, _, terminated, truncated, _ = env.step(action)
            steps += 1
            if terminated or truncated:
                t = time.perf_counter()
                env.reset()
                reset_s += time.perf_counter() - t
    elapsed = time.perf_counter() - start
    return steps / elapsed, steps / (elapsed - reset_s)


def bench_averaged(
    env_id: str = "fwavsim/FigureEight-v0",
    seconds: float = 3.0,
    ns=(1, 64, 1024),
    modes=tuple(MODES),
    averaged_samples: int = 1600,
    progress=None,
) -> AveragedBench:
    """The tables of the module docstring. The first run fits the averaged model (about
    3 min on one core; cached afterwards)."""
    import gymnasium as gym

    import fwavsim.envs  # noqa: F401  (registers the ids)
    from fwavsim.sim.averaged import AveragedFleet

    result = None
    for mode in modes:
        if progress is not None:
            progress(f"env, {mode}")
        kwargs = {**MODES[mode], "duration_s": 8.0}
        full = gym.make(env_id, **kwargs)
        avg = gym.make(env_id, **kwargs, fidelity="averaged", averaged_samples=averaged_samples)
        rate_full, _ = _env_rates(full, seconds)
        rate_avg, rate_steps = _env_rates(avg, seconds)
        if result is None:
            one = avg.unwrapped
            result = AveragedBench(
                one.episode_config.vehicle.name,
                one.config.control_rate_hz,
                one._setup.sim.ticks_per_step * one._setup.sim.dt,
            )
            model = one.averaged_model
        result.envs.append(EnvRow(mode, rate_full, rate_avg, rate_steps))
    steps_per_env_step = round(1.0 / (result.control_rate_hz * result.fleet_step_s))
    for n in ns:
        if progress is not None:
            progress(f"fleet, N = {n}")
        fleet = AveragedFleet(model, n, dt_s=result.fleet_step_s)
        fleet.set_state(slice(None), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), (0, 0, 0), (0, 0, 0))
        wind = np.tile([3.0, 0.0, 0.0], (n, 1))
        steps = max(1, 20_000 // n)
        fleet.run(steps, wind)  # compiled before the clock starts
        rate = call_rate(lambda f=fleet, s=steps, w=wind: f.run(s, w), steps * n, seconds, batch=1)
        result.fleet.append(FleetRow(n, rate, rate / steps_per_env_step))
    return result
