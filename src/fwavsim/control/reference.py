"""References: hold a hover point, fly timed waypoints along minimum-jerk segments, or
fly a figure-eight (Gerono lemniscate) started smoothly from hover."""

from __future__ import annotations

import math
from typing import Literal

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


def ramped_phase(t_s: float, rate_rad_s: float, ramp_s: float) -> tuple[float, ...]:
    """A phase [rad] that starts at rest at ``t_s = 0`` and reaches ``rate_rad_s`` at
    ``ramp_s`` [s], and its first three time derivatives.

    The phase rate is ``rate_rad_s * s(t / ramp_s)`` with the quintic smoothstep
    ``s = 10 u^3 - 15 u^4 + 6 u^5`` (s' and s'' vanish at both ends), so the phase is
    ``rate (t - ramp_s / 2)`` after the ramp and zero before ``t = 0``; ``ramp_s = 0``
    starts at full rate.
    """
    w = rate_rad_s
    if t_s <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if t_s >= ramp_s:
        return w * (t_s - 0.5 * ramp_s), w, 0.0, 0.0
    u = t_s / ramp_s
    return (
        w * ramp_s * u**4 * (2.5 - 3.0 * u + u**2),
        w * u**3 * (10.0 - 15.0 * u + 6.0 * u**2),
        w / ramp_s * 30.0 * u**2 * (1.0 - u) ** 2,
        w / ramp_s**2 * 60.0 * u * (1.0 - 3.0 * u + 2.0 * u**2),
    )


class FigureEightReference:
    """A figure-eight: the Gerono lemniscate ``(a sin p, b sin 2p, 0)`` in the figure's
    plane, half-extents ``a`` (long axis) and ``b`` [m], one lap per ``period_s`` [s].

    The plane is tilted by ``tilt_rad`` about the long axis (its +y side up), the long
    axis turned to ``axis_yaw_rad`` about world z, and the figure centred at ``centre_m``
    [m], which is also its start (``p = 0``: the crossing point). The phase ``p`` ramps
    up from rest over ``ramp_s`` [s] (:func:`ramped_phase`); after ``laps`` laps (None:
    never) it ramps down the same way and holds the start, at rest, so that ``p`` goes
    from 0 to ``2 pi laps``. Position, velocity, acceleration and jerk are closed-form.

    ``heading="fixed"`` holds ``yaw_rad``; ``"path"`` points the nose along the path's
    horizontal tangent (the velocity's direction while it moves, and the direction it
    will move in at rest) plus ``yaw_rad``, continuously (unwrapped), with an analytic
    rate. The horizontal tangent never vanishes for ``|tilt| < 90 deg``.
    """

    def __init__(
        self,
        centre_m,
        half_extents_m: tuple[float, float],
        period_s: float,
        *,
        axis_yaw_rad: float = 0.0,
        tilt_rad: float = 0.0,
        heading: Literal["fixed", "path"] = "fixed",
        yaw_rad: float = 0.0,
        ramp_s: float = 0.0,
        laps: int | None = None,
    ):
        self.centre = np.asarray(centre_m, dtype=float)
        self.a, self.b = (float(h) for h in half_extents_m)
        self.rate = 2.0 * math.pi / period_s
        self.period_s = float(period_s)
        self.ramp_s = float(ramp_s)
        self.laps = laps
        self.heading = heading
        self.yaw_rad = float(yaw_rad)
        self.axis_yaw = float(axis_yaw_rad)
        self.cos_tilt = math.cos(tilt_rad)
        c, s = math.cos(axis_yaw_rad), math.sin(axis_yaw_rad)
        yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        ct, st = self.cos_tilt, math.sin(tilt_rad)
        tilt = np.array([[1.0, 0.0, 0.0], [0.0, ct, -st], [0.0, st, ct]])
        self.rotation = yaw @ tilt  # figure plane -> world

    @property
    def end_s(self) -> float | None:
        """When the figure is back at rest at its start [s] (None: it never ends)."""
        return None if self.laps is None else self.laps * self.period_s + self.ramp_s

    def phase(self, t_s: float) -> tuple[float, ...]:
        """The phase [rad] at ``t_s`` [s] and its first three time derivatives."""
        up = ramped_phase(t_s, self.rate, self.ramp_s)
        if self.laps is None:
            return up
        down = ramped_phase(t_s - self.laps * self.period_s, self.rate, self.ramp_s)
        return tuple(u - d for u, d in zip(up, down, strict=True))

    def _shape(self, p: float) -> np.ndarray:
        """The figure-plane point and its first three derivatives by phase (rows)."""
        a, b = self.a, self.b
        s1, c1, s2, c2 = math.sin(p), math.cos(p), math.sin(2 * p), math.cos(2 * p)
        return np.array(
            [
                [a * s1, b * s2, 0.0],
                [a * c1, 2 * b * c2, 0.0],
                [-a * s1, -4 * b * s2, 0.0],
                [-a * c1, -8 * b * c2, 0.0],
            ]
        )

    def path_points(self, n: int) -> np.ndarray:
        """``n`` points [m] evenly spaced in phase along one lap of the figure, (n, 3)."""
        return np.array(
            [
                self.centre + self._shape(p)[0] @ self.rotation.T
                for p in np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
            ]
        )

    def sample(self, t_s: float) -> ReferenceSample:
        p, dp, ddp, dddp = self.phase(t_s)
        q0, q1, q2, q3 = self._shape(p) @ self.rotation.T
        return ReferenceSample(
            self.centre + q0,
            q1 * dp,
            q2 * dp**2 + q1 * ddp,
            self._yaw(p),
            q3 * dp**3 + 3.0 * q2 * dp * ddp + q1 * dddp,
        )

    def _yaw(self, p: float) -> float:
        """The reference yaw [rad] at phase ``p`` [rad]."""
        if self.heading == "fixed":
            return self.yaw_rad
        # The horizontal tangent, in the frame of the long axis: its +x component is zero
        # only where its y component is -2 b cos(tilt) < 0, so its angle from that frame's
        # -y axis stays inside (-pi, pi) and the heading is continuous.
        tx = self.a * math.cos(p)
        ty = 2.0 * self.b * math.cos(2 * p) * self.cos_tilt
        return self.yaw_rad + self.axis_yaw - 0.5 * math.pi + math.atan2(tx, -ty)

    def yaw_rate(self, t_s: float) -> float:
        """The reference yaw rate [rad/s] at ``t_s`` [s] (zero for a fixed heading)."""
        if self.heading == "fixed":
            return 0.0
        p, dp = self.phase(t_s)[:2]
        a, b, c = self.a, self.b, self.cos_tilt
        tx, ty = a * math.cos(p), 2.0 * b * math.cos(2 * p) * c
        dtx, dty = -a * math.sin(p), -4.0 * b * math.sin(2 * p) * c
        return dp * (tx * dty - ty * dtx) / (tx**2 + ty**2)
