"""The sensor protocol and sensor clocks.

A sensor has a stream ``name``, ``columns`` (after ``t_us``) and a :class:`SensorClock`;
the episode runner calls ``sample(sim)`` at each of the clock's ticks, with the simulator
at that tick (before the step that starts there), and writes the returned row to the
stream. ``reset()`` is called before an episode. Sensors draw noise from their own
``numpy.random.Generator`` (one stream per sensor, from the episode seed), so adding a
sensor changes nothing else.

A sensor may return None from ``sample`` (no row at this tick, e.g. in the middle of a
scan or an exposure), stamp its row with an earlier tick through ``row_tick``, and hand
samples to the sinks (:mod:`fwavsim.sensors.samples`: plain arrays, which the sinks
encode into files or publish) through ``pop_samples() -> [sample]``, called after
``reset()`` and after every ``sample``.

Adding a sensor: implement ``name``, ``columns``, ``clock``, ``reset()`` and
``sample(sim) -> (len(columns),) float64``; :class:`fwavsim.sensors.imu.ImuSensor` is a
complete example, ``examples/extend.py`` a small one,
:mod:`fwavsim.sensors.sensor_template` a template to copy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class SensorClock:
    """Samples at ticks ``offset_ticks + j * period_ticks`` for ``j >= 1``: each sample
    closes a whole period of physics steps (its averaging window)."""

    period_ticks: int
    offset_ticks: int = 0

    def __post_init__(self) -> None:
        if self.period_ticks < 1 or self.offset_ticks < 0:
            raise ValueError("period_ticks must be >= 1 and offset_ticks >= 0")

    @classmethod
    def from_rate(cls, rate_hz: float, offset_s: float, dt_s: float) -> SensorClock:
        """The clock of a sensor at ``rate_hz`` [Hz] with ``offset_s`` [s] on physics steps of
        ``dt_s`` [s]; the rate must divide the physics rate and the offset be whole steps."""
        period = 1.0 / (rate_hz * dt_s)
        offset = offset_s / dt_s
        if period < 1.0 - 1e-9 or abs(period - round(period)) > 1e-6 * period:
            raise ValueError(
                f"rate {rate_hz} Hz must divide the physics rate {1.0 / dt_s:g} Hz into a whole "
                "number of steps"
            )
        if abs(offset - round(offset)) > 1e-6:
            raise ValueError(f"offset {offset_s} s must be a whole number of steps of {dt_s} s")
        return cls(round(period), round(offset))

    def due(self, tick: int) -> bool:
        """Whether a sample is taken at ``tick``."""
        k = tick - self.offset_ticks
        return k > 0 and k % self.period_ticks == 0

    def next_after(self, tick: int) -> int:
        """The first sample tick after ``tick``."""
        k = tick - self.offset_ticks
        if k < 0:
            return self.offset_ticks + self.period_ticks
        return self.offset_ticks + (k // self.period_ticks + 1) * self.period_ticks


@runtime_checkable
class Sensor(Protocol):
    """Anything sampled on a clock that gives one row per sample."""

    name: str
    columns: list[str]
    clock: SensorClock

    def reset(self) -> None:
        """Back to the state at the episode's start (its random stream included)."""

    def sample(self, sim) -> np.ndarray:
        """The row (len(columns),) float64, SI units, of ``sim`` at this tick (or None)."""
