"""Template: a reference of your own. Copy this file, rename the class, change ``sample``.

The protocol (:class:`fwavsim.control.base.Reference`): ``sample(t_s) ->
ReferenceSample`` with the desired position [m], velocity [m/s], acceleration [m/s^2]
(world frame, z up) and yaw [rad] at time ``t_s`` [s]; ``jerk`` [m/s^3] where you have it
(the feed-forward of some controllers uses it). Give the derivatives exactly: the
controllers feed them forward. Pass an instance to ``fwavsim.sim.episode.run_episode``.
"""

from __future__ import annotations

import numpy as np

from fwavsim.control.base import ReferenceSample


class CircleReference:
    """A horizontal circle of ``radius_m`` [m] about ``centre_m`` [m] at ``speed_m_s``
    [m/s], counter-clockwise seen from above, starting on its +x side, nose along the path."""

    def __init__(
        self,
        centre_m: tuple[float, float, float] = (0.0, 0.0, 1.0),
        radius_m: float = 0.5,
        speed_m_s: float = 0.3,
    ):
        self.centre = np.asarray(centre_m, dtype=float)
        self.radius_m, self.omega = radius_m, speed_m_s / radius_m  # [rad/s]

    def sample(self, t_s: float) -> ReferenceSample:
        """The point on the circle at ``t_s`` [s] and its derivatives."""
        r, w = self.radius_m, self.omega
        c, s = np.cos(w * t_s), np.sin(w * t_s)
        return ReferenceSample(
            position=self.centre + r * np.array([c, s, 0.0]),
            velocity=r * w * np.array([-s, c, 0.0]),
            acceleration=-r * w**2 * np.array([c, s, 0.0]),
            yaw_rad=float(np.arctan2(c, -s)),
            jerk=r * w**3 * np.array([s, -c, 0.0]),
        )
