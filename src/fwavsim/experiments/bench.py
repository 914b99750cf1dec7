"""Step-rate benchmark: bare ``mj_step`` of the compiled vehicle model against the full
fwavsim step (blade-element aerodynamics, body drag, wind sampling, servo references),
measured in the same process, interleaved, so that the ratio survives a noisy machine."""

from __future__ import annotations

import time
from dataclasses import dataclass

import mujoco

from fwavsim.config.loader import load_vehicle
from fwavsim.sim.simulator import Simulator
from fwavsim.vehicle.builder import build_vehicle
from fwavsim.wind.base import ConstantWind


class _SampledConstantWind(ConstantWind):
    """A constant field that the simulator must sample at every point each step (as a
    spatially varying field would be), to include the wind-sampling cost."""

    uniform = False
    constant = False


@dataclass
class BenchResult:
    vehicle: str
    dt_s: float
    n_strips: int
    bare_steps_per_s: float
    full_steps_per_s: float
    full_sampled_wind_steps_per_s: float

    @property
    def ratio(self) -> float:
        return self.full_steps_per_s / self.bare_steps_per_s

    @property
    def ratio_sampled_wind(self) -> float:
        return self.full_sampled_wind_steps_per_s / self.bare_steps_per_s

    @property
    def real_time_factor(self) -> float:
        return self.full_steps_per_s * self.dt_s


def _rate(fn, seconds: float) -> float:
    n, start = 0, time.perf_counter()
    while True:
        for _ in range(500):
            fn()
        n += 500
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return n / elapsed


def bench_step(
    vehicle: str = "fwavsim-default", seconds: float = 1.0, rounds: int = 3
) -> BenchResult:
    """Best of ``rounds`` interleaved measurements of ``seconds`` each, per variant."""
    cfg = load_vehicle(vehicle)
    model = build_vehicle(cfg)
    sim = Simulator(model)
    sampled = Simulator(build_vehicle(cfg), _SampledConstantWind((1.0, 0.0, 0.0)))
    bare_model, bare_data = sim.model, mujoco.MjData(sim.model)
    bare_data.qpos[:] = sim.data.qpos
    sim.run(100)
    sampled.run(100)
    best = [0.0, 0.0, 0.0]
    for _ in range(rounds):
        for i, fn in enumerate(
            (lambda: mujoco.mj_step(bare_model, bare_data), sim.step, sampled.step)
        ):
            best[i] = max(best[i], _rate(fn, seconds))
        # Keep the free bodies from falling far: reset between rounds.
        mujoco.mj_resetData(bare_model, bare_data)
        bare_data.qpos[:] = sim.data.qpos
        sim.reset()
        sampled.reset()
    return BenchResult(vehicle, sim.dt, cfg.aero.n_strips, *best)
