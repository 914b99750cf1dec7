"""Template: a wind field of your own. Copy this file, rename the class, change ``sample``.

The protocol (:class:`fwavsim.wind.base.WindField`): ``sample(points, t) -> (N, 3)`` wind
velocities [m/s] in the world frame (z up) at ``points`` (N, 3) [m] and time ``t`` [s], and
``uniform``. Declare what the field is, so the simulator samples it as seldom as it may:

- ``uniform = True``: the same everywhere in space; sampled once per physics step (and
  ``sample_times`` lets it sample many steps at once), not at every blade element;
- ``constant = True`` as well: also the same at all times; sampled once per episode;
- ``turbulence_sigma_m_s``: the turbulence intensity [m/s] that studies and the LiDAR's
  return model read (0 if absent);
- ``mean``: the mean wind [m/s] (3,), which :func:`fwavsim.wind.base.mean_wind` reports;
- a random field takes a ``numpy.random.Generator`` in its constructor and never uses
  global state; one with a time state offers ``rewind()``, called by ``Simulator.reset``.

Pass an instance as ``build_episode(cfg, wind=SineGust(...))`` (``fwavsim.pipeline``).
"""

from __future__ import annotations

import numpy as np


class SineGust:
    """A periodic gust, the same everywhere: ``u(t) = mean + amplitude sin(2 pi f t)`` along
    the unit vector ``direction`` (world frame)."""

    uniform = True

    def __init__(
        self,
        mean_m_s: float = 0.5,
        amplitude_m_s: float = 0.3,
        frequency_hz: float = 0.5,
        direction: tuple[float, float, float] = (1.0, 0.0, 0.0),
    ):
        unit = np.asarray(direction, dtype=float)
        self.direction = unit / np.linalg.norm(unit)
        self.mean_m_s, self.amplitude_m_s, self.frequency_hz = mean_m_s, amplitude_m_s, frequency_hz
        self.mean = self.mean_m_s * self.direction

    def sample_times(self, times: np.ndarray) -> np.ndarray:
        """Wind [m/s] (n, 3) at ``times`` [s] (n,)."""
        speed = self.mean_m_s + self.amplitude_m_s * np.sin(2 * np.pi * self.frequency_hz * times)
        return speed[:, None] * self.direction

    def sample(self, points: np.ndarray, t: float) -> np.ndarray:
        """Wind [m/s] (N, 3) at ``points`` (N, 3) [m], time ``t`` [s]: the same at each."""
        return np.repeat(self.sample_times(np.array([t])), len(points), axis=0)
