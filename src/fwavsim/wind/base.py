"""The wind-field protocol and the constant field.

Adding a field: write a class with ``sample(points, t)`` returning an ``(N, 3)`` array of
wind velocities [m/s] (world frame, z up) at ``points`` ``(N, 3)`` [m] and time ``t`` [s],
and ``uniform = False`` unless the field is the same everywhere in space (then the
simulator samples it once per step instead of at every blade element; a uniform field may
offer ``sample_times(times) -> (n, 3)`` to be sampled for many steps at once). A field that
is also the same at all times may set ``constant = True``: it is sampled once per episode.
A turbulent field gives its turbulence intensity (the standard deviation of one velocity
component, [m/s]) as ``turbulence_sigma_m_s``; fields without it count as 0
(:func:`turbulence_sigma`). Random fields
take a ``numpy.random.Generator`` in their constructor; they never use global state. A
field with a time state (a filtered time series) offers ``rewind()``, back to t = 0 and
the same series, which ``Simulator.reset`` calls.
See :class:`ConstantWind` for the smallest complete example, and
:mod:`fwavsim.wind.wind_template` for a template to copy.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class WindField(Protocol):
    """Anything that gives the wind velocity at points in space and time."""

    uniform: bool

    def sample(self, points: np.ndarray, t: float) -> np.ndarray:
        """Wind velocity [m/s], shape ``(N, 3)``, at ``points`` ``(N, 3)`` [m], time ``t`` [s]."""
        ...


def turbulence_sigma(field) -> float:
    """Turbulence intensity [m/s] of ``field`` (RMS over components; 0 if it has none).
    The fields here are statistically homogeneous, so it is also the local intensity."""
    return float(getattr(field, "turbulence_sigma_m_s", 0.0))


def mean_wind(field) -> np.ndarray:
    """The mean wind [m/s] of ``field``: a constant field's velocity, a turbulent field's
    mean, a sum's total; zero for fields that declare neither (gusts, user fields)."""
    if hasattr(field, "fields"):
        return sum((mean_wind(f) for f in field.fields), np.zeros(3))
    for name in ("mean", "velocity"):
        if hasattr(field, name):
            return np.asarray(getattr(field, name), dtype=float).reshape(3)
    return np.zeros(3)


def uniform_series(field, times: np.ndarray) -> np.ndarray:
    """Wind [m/s] (n, 3) of the spatially uniform ``field`` at ``times`` [s]: its
    ``sample_times`` where it has one, else one ``sample`` per time (at the origin: a
    uniform field is the same everywhere)."""
    sample_times = getattr(field, "sample_times", None)
    if sample_times is not None:
        return np.asarray(sample_times(times), dtype=float).reshape(-1, 3)
    point = np.zeros((1, 3))
    return np.array([field.sample(point, t)[0] for t in times], dtype=float).reshape(-1, 3)


class ConstantWind:
    """The same wind velocity [m/s] everywhere and always (zero by default: still air)."""

    uniform = True
    constant = True

    def __init__(self, velocity: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0)):
        self.velocity = np.asarray(velocity, dtype=float).reshape(3)

    def sample(self, points: np.ndarray, t: float) -> np.ndarray:
        out = np.empty((len(points), 3))
        out[:] = self.velocity  # (np.broadcast_to + copy is several times slower)
        return out

    def sample_times(self, times: np.ndarray) -> np.ndarray:
        """Wind [m/s] (n, 3) at ``times`` [s]: the same velocity."""
        out = np.empty((len(times), 3))
        out[:] = self.velocity
        return out
