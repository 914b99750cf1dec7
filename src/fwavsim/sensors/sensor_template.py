"""Template: a sensor of your own. Copy this file, rename the class, change ``sample``.

The protocol (:class:`fwavsim.sensors.base.Sensor`): a stream ``name``, its ``columns``
(written after ``t_us``), a :class:`~fwavsim.sensors.base.SensorClock`, ``reset()`` (called
before an episode) and ``sample(sim) -> (len(columns),) float64``, called at each of the
clock's ticks with the simulator at that tick. Draw noise only from the generator you are
given (``fwavsim.sim.seeding.component_rng(root, name)`` spawns one per component from the
episode seed), so adding your sensor changes no other stream. Keep the truth beside the
measurement in the row: ground truth is part of the sensor model.

Pass an instance to ``fwavsim.sim.episode.run_episode(..., sensors=[...])``.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from fwavsim.sensors.base import SensorClock


class Barometer:
    """Pressure altitude [m] at ``rate_hz``: the true height above the world origin plus
    white noise of ``sigma_m`` [m] and a bias that random-walks at ``bias_walk_m_sqrt_s``
    [m/sqrt(s)] from zero."""

    name = "baro"
    columns: ClassVar[list[str]] = ["altitude_m", "true_altitude_m"]

    def __init__(
        self,
        dt_s: float,
        rng: np.random.Generator,
        rate_hz: float = 50.0,
        sigma_m: float = 0.05,
        bias_walk_m_sqrt_s: float = 0.01,
    ):
        self.clock = SensorClock.from_rate(rate_hz, 0.0, dt_s)
        self.sigma_m = sigma_m
        self.bias_step_m = bias_walk_m_sqrt_s * np.sqrt(1.0 / rate_hz)  # per sample
        self.rng = rng
        self._rng_state = rng.bit_generator.state
        self.bias_m = 0.0

    def reset(self) -> None:
        """Back to the episode start: a zero bias and the same draws as before."""
        self.rng.bit_generator.state = self._rng_state
        self.bias_m = 0.0

    def sample(self, sim) -> np.ndarray:
        """The row [altitude_m, true_altitude_m] at the simulator's present tick."""
        z = float(sim.base_state().position_m[2])
        self.bias_m += self.bias_step_m * self.rng.standard_normal()
        return np.array([z + self.bias_m + self.sigma_m * self.rng.standard_normal(), z])
