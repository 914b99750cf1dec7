"""References: hold a hover point, or fly timed waypoints along minimum-jerk segments."""

from __future__ import annotations

import math

import numpy as np

from fwavsim.control.base import ReferenceSample


class HoverReference:
    """Hold ``position`` [m] with heading ``yaw_rad``."""

    def __init__(self, position, yaw_rad: float = 0.0):
        self._sample = ReferenceSample(
            np.asarray(position, dtype=float), np.zeros(3), np.zeros(3), float(yaw_rad)
        )

    def sample(self, t_s: float) -> ReferenceSample:
        return self._sample


class WaypointReference:
    """Pass through ``(t_s, position, yaw_rad)`` waypoints; minimum-jerk quintic between
    consecutive ones (rest-to-rest), hold the first before and the last after."""

    def __init__(self, waypoints: list[tuple[float, np.ndarray, float]]):
        self.times = np.array([w[0] for w in waypoints], dtype=float)
        self.points = np.array([w[1] for w in waypoints], dtype=float)
        self.yaws = np.array([w[2] for w in waypoints], dtype=float)

    def sample(self, t_s: float) -> ReferenceSample:
        if t_s <= self.times[0] or len(self.times) == 1:
            return ReferenceSample(self.points[0].copy(), np.zeros(3), np.zeros(3), self.yaws[0])
        if t_s >= self.times[-1]:
            return ReferenceSample(self.points[-1].copy(), np.zeros(3), np.zeros(3), self.yaws[-1])
        i = int(np.searchsorted(self.times, t_s, side="right")) - 1
        duration = self.times[i + 1] - self.times[i]
        s = (t_s - self.times[i]) / duration
        blend = 10 * s**3 - 15 * s**4 + 6 * s**5
        d_blend = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
        dd_blend = (60 * s - 180 * s**2 + 120 * s**3) / duration**2
        delta = self.points[i + 1] - self.points[i]
        yaw_delta = math.remainder(self.yaws[i + 1] - self.yaws[i], 2 * math.pi)
        return ReferenceSample(
            self.points[i] + blend * delta,
            d_blend * delta,
            dd_blend * delta,
            self.yaws[i] + blend * yaw_delta,
        )
