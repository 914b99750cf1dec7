"""Discrete gusts and sums of wind fields.

A 1-cos gust (MIL-F-8785C discrete gust shape) starting at ``start_s`` and lasting
``duration_s`` adds ``amplitude * direction * (1 - cos(2 pi (t - start) / duration)) / 2``:
zero with zero slope at both ends, the full amplitude at ``start + duration / 2``. A gust
given by its length ``L`` [m] (distance from start to end) and the speed ``V`` at which it
sweeps over the vehicle lasts ``L / V``. The gust is the same everywhere in space at a time
(``uniform``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fwavsim.wind.base import turbulence_sigma


@dataclass(frozen=True)
class Gust:
    """One 1-cos gust: start [s], duration [s], peak speed [m/s], direction (normalised)."""

    start_s: float
    duration_s: float
    amplitude_m_s: float
    direction: tuple[float, float, float] = (1.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not self.duration_s > 0.0:
            raise ValueError(f"gust duration_s must be > 0, got {self.duration_s}")
        if not np.linalg.norm(self.direction) > 0.0:
            raise ValueError("gust direction must be a non-zero vector")

    @classmethod
    def from_length(cls, start_s, length_m, speed_m_s, amplitude_m_s, direction=(1.0, 0.0, 0.0)):
        """A gust of length ``length_m`` [m] swept over the vehicle at ``speed_m_s`` [m/s]."""
        if not (length_m > 0.0 and speed_m_s > 0.0):
            raise ValueError("gust length_m and speed_m_s must be > 0")
        return cls(start_s, length_m / speed_m_s, amplitude_m_s, direction)

    def velocity(self, t: float) -> np.ndarray:
        """Gust velocity [m/s] at time ``t`` [s]."""
        return self.velocities(np.array([t]))[0]

    def velocities(self, times: np.ndarray) -> np.ndarray:
        """Gust velocity [m/s] (n, 3) at ``times`` [s] (n,)."""
        x = (np.asarray(times, dtype=float) - self.start_s) / self.duration_s
        shape = np.where((x >= 0.0) & (x <= 1.0), 0.5 * (1.0 - np.cos(2.0 * math.pi * x)), 0.0)
        d = np.asarray(self.direction, dtype=float)
        return (self.amplitude_m_s * shape)[:, None] * (d / np.linalg.norm(d))


class GustWind:
    """A sequence of 1-cos gusts (they may overlap: their velocities add)."""

    uniform = True

    def __init__(self, gusts: list[Gust]):
        self.gusts = list(gusts)

    def sample_times(self, times: np.ndarray) -> np.ndarray:
        """Wind [m/s] (n, 3) at ``times`` [s] (it is the same everywhere)."""
        out = np.zeros((len(times), 3))
        for gust in self.gusts:
            out += gust.velocities(times)
        return out

    def sample(self, points: np.ndarray, t: float) -> np.ndarray:
        out = np.empty((len(points), 3))
        out[:] = self.sample_times(np.array([t]))[0]
        return out


class MeanOnset:
    """Takes a mean wind ``mean_m_s`` [m/s] away at first and gives it back over
    ``onset_s`` [s]: ``-mean (1 + cos(pi t / onset)) / 2`` up to ``onset_s``, zero after.
    Added to a field whose mean is ``mean_m_s``, the sum's mean rises from zero with zero
    slope at both ends (the field's turbulence, and its drift, are there from the start)."""

    uniform = True

    def __init__(self, mean_m_s, onset_s: float):
        if not onset_s > 0.0:
            raise ValueError(f"onset_s must be > 0, got {onset_s}")
        self.mean_m_s = np.asarray(mean_m_s, dtype=float).reshape(3)
        self.onset_s = float(onset_s)

    def sample_times(self, times: np.ndarray) -> np.ndarray:
        """Wind [m/s] (n, 3) at ``times`` [s] (it is the same everywhere)."""
        x = np.clip(np.asarray(times, dtype=float) / self.onset_s, 0.0, 1.0)
        return (-0.5 * (1.0 + np.cos(math.pi * x)))[:, None] * self.mean_m_s

    def sample(self, points: np.ndarray, t: float) -> np.ndarray:
        out = np.empty((len(points), 3))
        out[:] = self.sample_times(np.array([t]))[0]
        return out


class SumWind:
    """The sum of any wind fields (e.g. mean wind + turbulence + gusts).

    Nested sums are flattened (same terms, same order), so that the simulator's compiled
    step loop finds a fractal field among them (``split_compiled_wind``).
    """

    def __init__(self, fields: list):
        if not fields:
            raise ValueError("SumWind needs at least one field")
        self.fields = [g for f in fields for g in (f.fields if isinstance(f, SumWind) else [f])]
        self.uniform = all(f.uniform for f in self.fields)
        self.constant = all(getattr(f, "constant", False) for f in self.fields)

    def rewind(self) -> None:
        """Rewind the parts that keep a time state (:meth:`DrydenWind.rewind`)."""
        for field in self.fields:
            if hasattr(field, "rewind"):
                field.rewind()

    @property
    def turbulence_sigma_m_s(self) -> float:
        """Independent turbulent parts add in variance."""
        return float(np.sqrt(sum(turbulence_sigma(f) ** 2 for f in self.fields)))

    def sample_times(self, times: np.ndarray) -> np.ndarray:
        """For a sum of uniform fields: wind [m/s] (n, 3) at ``times`` [s]."""
        if not self.uniform:
            raise ValueError("sample_times needs spatially uniform fields")
        point = np.zeros((1, 3))
        out = np.zeros((len(times), 3))
        for field in self.fields:
            own = getattr(field, "sample_times", None)
            if own is not None:
                out += own(times)
            else:
                out += np.array([field.sample(point, t)[0] for t in times]).reshape(-1, 3)
        return out

    def sample(self, points: np.ndarray, t: float) -> np.ndarray:
        out = self.fields[0].sample(points, t).copy()
        for field in self.fields[1:]:
            out += field.sample(points, t)
        return out
