"""Step-rate benchmark: bare ``mj_step`` of the compiled vehicle model against the full
fwavsim step (blade-element aerodynamics, body drag, wind sampling, servo references),
measured in the same process, interleaved, so that the ratio survives a noisy machine.

The full step is measured as episodes run it: ``Simulator.advance`` over one control
period (20 steps) with a state row every 5 steps. The benchmark models have no ground
plane: uncontrolled vehicles tumble, and contacts would make ``mj_step`` cost depend on
where each variant happens to fall."""

from __future__ import annotations

import time
from dataclasses import dataclass

import mujoco
import numpy as np

from fwavsim.config.loader import load_vehicle
from fwavsim.sim.records import STATE_COLUMNS
from fwavsim.sim.simulator import Simulator
from fwavsim.vehicle.builder import build_vehicle
from fwavsim.wind.base import ConstantWind
from fwavsim.wind.fractal import FractalNoiseWind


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
    fractal_strips_steps_per_s: float
    fractal_quadratic_steps_per_s: float
    fractal_cp_steps_per_s: float
    fractal_points_per_s: float

    @property
    def ratio(self) -> float:
        return self.full_steps_per_s / self.bare_steps_per_s

    @property
    def ratio_sampled_wind(self) -> float:
        return self.full_sampled_wind_steps_per_s / self.bare_steps_per_s

    def wind_share(self, steps_per_s: float) -> float:
        """Share of a full step spent on wind, against the constant-wind step."""
        return 1.0 - steps_per_s / self.full_steps_per_s

    @property
    def real_time_factor(self) -> float:
        return self.full_steps_per_s * self.dt_s


CHUNK = 20  # steps per call, one control period at 500 Hz and dt = 1e-4 s, as in episodes
RECORD_EVERY = 5  # a state row every 5 steps (2 kHz), as in the default episode


def _rate(fn, steps_per_call: int, seconds: float) -> float:
    n, start = 0, time.perf_counter()
    while True:
        for _ in range(25):
            fn()
        n += 25 * steps_per_call
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return n / elapsed


def _episode_like(sim: Simulator):
    """A call that advances one control period with state recording, like the runner."""
    rec_t = np.zeros(CHUNK // RECORD_EVERY + 1, dtype=np.int64)
    rec_rows = np.zeros((rec_t.size, len(STATE_COLUMNS)))

    def call():
        sim.advance(CHUNK, record_every=RECORD_EVERY, rec_t=rec_t, rec_rows=rec_rows)

    return call


def bench_step(
    vehicle: str = "fwavsim-default", seconds: float = 1.0, rounds: int = 3
) -> BenchResult:
    """Best of ``rounds`` interleaved measurements of ``seconds`` each, per variant."""
    cfg = load_vehicle(vehicle)
    sim = Simulator(build_vehicle(cfg, ground=False))
    sampled = Simulator(build_vehicle(cfg, ground=False), _SampledConstantWind((1.0, 0.0, 0.0)))

    def fractal(sampling: str) -> Simulator:
        field = FractalNoiseWind(np.random.default_rng(0), mean_m_s=(1.0, 0.0, 0.0),
                                 sigma_m_s=0.5)  # fmt: skip
        return Simulator(build_vehicle(cfg, ground=False), field, wind_sampling=sampling)

    turbulent = fractal("strips")
    turbulent_q = fractal("span_quadratic")
    turbulent_cp = fractal("centre_of_pressure")
    bare_model, bare_data = sim.model, mujoco.MjData(sim.model)
    bare_data.qpos[:] = sim.data.qpos
    bare_data.ctrl[:] = sim.data.ctrl
    sims = (sim, sampled, turbulent, turbulent_q, turbulent_cp)
    for s_ in sims:
        s_.run(100)
    best = [0.0] * 6
    variants = (
        (lambda: mujoco.mj_step(bare_model, bare_data), 1),
        (_episode_like(sim), CHUNK),
        (_episode_like(sampled), CHUNK),
        (_episode_like(turbulent), CHUNK),
        (_episode_like(turbulent_q), CHUNK),
        (_episode_like(turbulent_cp), CHUNK),
    )
    for _ in range(rounds):
        for i, (fn, steps) in enumerate(variants):
            best[i] = max(best[i], _rate(fn, steps, seconds))
        # Keep the free bodies from falling far: reset between rounds.
        for s_ in sims:
            s_.reset()
        mujoco.mj_resetData(bare_model, bare_data)
        bare_data.qpos[:] = sim.data.qpos
    # Raw sampling rate of the default fractal field, in batches of 10,000 points.
    field = FractalNoiseWind(np.random.default_rng(0), mean_m_s=(1.0, 0.0, 0.0), sigma_m_s=0.5)
    points = np.random.default_rng(1).uniform(0.0, 50.0, (10_000, 3))
    field.sample(points, 0.0)
    points_rate = 0.0
    for _ in range(rounds):
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            field.sample(points, 0.37)
            n += len(points)
        points_rate = max(points_rate, n / (time.perf_counter() - start))
    return BenchResult(vehicle, sim.dt, cfg.aero.n_strips, *best, points_rate)
