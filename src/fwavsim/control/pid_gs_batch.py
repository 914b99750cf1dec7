"""``pid-gs`` for many vehicles at once: :class:`~fwavsim.control.pid_gs.PidGs`'s update
(its wingbeat filter, wind observer, schedule, cascaded loops and allocation) on arrays
of N states, so that a batched env (``fwavsim.envs.batched``) runs a residual policy's
baseline without a Python call per vehicle. The arithmetic is PidGs's, step for step
(tested against it); each vehicle keeps its own filter, integrals and wind estimate.
"""

from __future__ import annotations

import numpy as np

from fwavsim.control.pid_gs import (
    _AMP,
    _BIAS,
    _COLL,
    _DMX,
    _DMY,
    _DMZ,
    _DRAG,
    _DT_DA,
    _FREQ,
    _PB,
    _SLOPE,
    PidGs,
    TrimSchedule,
)
from fwavsim.vehicle.kinematics import (
    CMD_AMPLITUDE,
    CMD_BIAS,
    CMD_DIFF_AMPLITUDE,
    CMD_DIFF_SPLIT,
    CMD_FREQUENCY,
    CMD_PITCH_BIAS,
)


def _at(schedule: TrimSchedule, airspeed: np.ndarray) -> np.ndarray:
    """:meth:`TrimSchedule.at` for (n,) airspeeds [m/s]: rows (n, columns)."""
    return np.column_stack(
        [np.interp(airspeed, schedule.speeds_m_s, col) for col in schedule.values.T]
    )


def _drag_model(schedule: TrimSchedule, airspeed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`TrimSchedule.drag_model` for (n,) airspeeds: drag [N] and slope [N s/m]."""
    speeds = schedule.speeds_m_s
    row = _at(schedule, airspeed)
    end = np.where(airspeed >= speeds[-1], len(speeds) - 1, 0)
    values = schedule.values[end]
    inside = (speeds[0] < airspeed) & (airspeed < speeds[-1])
    drag = np.where(
        inside, row[:, _DRAG], values[:, _DRAG] + values[:, _SLOPE] * (airspeed - speeds[end])
    )
    slope = np.where(inside, row[:, _SLOPE], values[:, _SLOPE])
    return drag, slope


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


class BatchPidGs:
    """N copies of ``template`` (a :class:`PidGs`, its gains, trim and schedule), each
    from its own fresh state (:meth:`reset`)."""

    def __init__(self, template: PidGs, n: int):
        self.t, self.n = template, n
        self.rate_hz = template.rate_hz
        self._trim = template.trim.command.as_array()
        self._window = len(template._history)
        lateral = template.schedule.lateral
        self._lateral = lateral if lateral is not None else template.schedule
        self.reset(np.arange(n))

    def reset(self, idx) -> None:
        """Vehicles ``idx`` from a fresh controller's state."""
        n = self.n
        if not hasattr(self, "integral"):
            self.integral = np.zeros((n, 3))
            self.attitude_integral = np.zeros((n, 3))
            self._history = np.zeros((n, self._window, 6))
            self._filled = np.zeros(n, dtype=np.int64)
            self.wind_m_s = np.zeros((n, 3))
            self._axes = np.zeros((n, 2, 3))
            self._airspeeds = np.zeros((n, 2))
            self._lateral_drag = np.zeros(n)
            self._velocity = np.zeros((n, 3))
            self._has_velocity = np.zeros(n, dtype=bool)
            self._force = np.zeros((n, 3))
            self.point = np.zeros((n, len(self.t.point)))
            self.max_tilt = np.zeros(n)
        self.integral[idx] = 0.0
        self.attitude_integral[idx] = 0.0
        self._history[idx] = 0.0
        self._filled[idx] = 0
        self.wind_m_s[idx] = 0.0
        self._axes[idx] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
        self._airspeeds[idx] = 0.0
        self._lateral_drag[idx] = 0.0
        self._has_velocity[idx] = False
        self._force[idx] = 0.0
        self.point[idx] = self.t.schedule.at(0.0)
        self.max_tilt[idx] = self.t.base_max_tilt

    def _filtered(self, rot, velocity_m_s, rate_rad_s):
        """PidGs.filtered for all: the one-wingbeat means, the wind observer's step, the
        schedule point at the new airspeed estimate."""
        t, rows = self.t, np.arange(self.n)
        slot = self._filled % self._window
        self._history[rows, slot, :3] = velocity_m_s
        self._history[rows, slot, 3:] = rate_rad_s
        self._filled += 1
        mean = self._history.sum(axis=1) / np.minimum(self._filled, self._window)[:, None]
        velocity, rate = mean[:, :3], mean[:, 3:]
        accel_force = t.mass * t.rate_hz * (velocity - self._velocity)
        for k, schedule in enumerate((t.schedule, self._lateral)):
            axis = self._axes[:, k]
            drag, slope = _drag_model(schedule, self._airspeeds[:, k])
            residual = np.sum((accel_force - self._force) * axis, axis=1) + drag
            step = t.observer_gain * residual / np.maximum(slope, 1e-6)
            self.wind_m_s += np.where(self._has_velocity, step, 0.0)[:, None] * axis
        norm = np.linalg.norm(self.wind_m_s, axis=1)
        over = norm > t.max_wind
        self.wind_m_s[over] *= (t.max_wind / norm[over])[:, None]
        heading = np.column_stack([rot[:, 0, 0], rot[:, 1, 0], np.zeros(self.n)])
        heading /= np.maximum(np.linalg.norm(heading, axis=1), 1e-9)[:, None]
        self._axes[:, 0] = heading
        self._axes[:, 1] = np.column_stack([-heading[:, 1], heading[:, 0], np.zeros(self.n)])
        air = velocity - self.wind_m_s
        self._airspeeds = np.einsum("nkj,nj->nk", self._axes, air)
        self.point = _at(t.schedule, self._airspeeds[:, 0])
        self._lateral_drag = _drag_model(self._lateral, self._airspeeds[:, 1])[0]
        drag = np.hypot(self.point[:, _DRAG], self._lateral_drag)
        self.max_tilt = np.maximum(
            t.base_max_tilt, np.arctan2(drag, t.schedule.weight_n) + t.tilt_margin
        )
        self._velocity = velocity
        self._has_velocity[:] = True
        return velocity, rate

    def update(self, rot, position_m, velocity_m_s, rate_rad_s, reference) -> np.ndarray:
        """The wingbeat commands (n, 8) for the fuselage states (rotations (n, 3, 3),
        positions [m], world velocities [m/s], body rates [rad/s]) and the references
        (position, velocity, acceleration (n, 3), yaw (n,)); called every 1/rate_hz."""
        t = self.t
        velocity, rate = self._filtered(rot, velocity_m_s, rate_rad_s)
        ref_p, ref_v, ref_a, ref_yaw = reference
        dt = 1.0 / t.rate_hz
        # HoverPID.wrench with pid-gs's drag feed-forward.
        e_p = ref_p - position_m
        e_v = ref_v - velocity
        self.integral = np.clip(self.integral + e_p * dt, -t.integral_limit, t.integral_limit)
        a_des = ref_a + t.kp * e_p + t.kd * e_v + t.ki * self.integral
        feed_forward = (
            self.point[:, _DRAG, None] * self._axes[:, 0]
            + self._lateral_drag[:, None] * self._axes[:, 1]
        )
        thrust = t.mass * (a_des + np.array([0.0, 0.0, t.g])) + feed_forward
        thrust[:, 2] = np.maximum(thrust[:, 2], 0.2 * t.mass * t.g)
        horizontal = np.hypot(thrust[:, 0], thrust[:, 1])
        max_horizontal = thrust[:, 2] * np.tan(self.max_tilt)
        over = horizontal > max_horizontal
        thrust[over, :2] *= (max_horizontal[over] / horizontal[over])[:, None]
        b3 = thrust / np.linalg.norm(thrust, axis=1, keepdims=True)
        heading = np.column_stack([np.cos(ref_yaw), np.sin(ref_yaw), np.zeros(self.n)])
        b2 = _cross(b3, heading)
        b2 /= np.linalg.norm(b2, axis=1, keepdims=True)
        rot_des = np.stack([_cross(b2, b3), b2, b3], axis=2)
        m = np.swapaxes(rot_des, 1, 2) @ rot - np.swapaxes(rot, 1, 2) @ rot_des
        e_rot = 0.5 * np.column_stack([m[:, 2, 1], m[:, 0, 2], m[:, 1, 0]])
        lim = t.attitude_integral_limit
        self.attitude_integral = np.clip(self.attitude_integral + e_rot * dt, -lim, lim)
        moment = -t.inertia * (
            t.k_att * e_rot + t.k_att_i * self.attitude_integral + t.k_rate * rate
        )
        # PidGs.command: the allocation about the scheduled trim.
        p = self.point
        collective = np.sum(thrust * rot[:, :, 2], axis=1)
        amplitude = p[:, _AMP] + (collective - p[:, _COLL]) / p[:, _DT_DA]
        bias = p[:, _BIAS] + moment[:, 1] / p[:, _DMY]
        limit = t.stroke_limit
        bias = np.minimum(np.maximum(bias, -0.3 * limit), 0.3 * limit)
        diff_limit = 0.5 * p[:, _AMP]
        diff = np.minimum(np.maximum(moment[:, 0] / p[:, _DMX], -diff_limit), diff_limit)
        amplitude = np.minimum(np.maximum(amplitude, 0.1), limit - np.abs(bias) - np.abs(diff) / 2)
        split = np.minimum(np.maximum(moment[:, 2] / p[:, _DMZ], -0.1), 0.1)
        command = np.tile(self._trim, (self.n, 1))
        command[:, CMD_FREQUENCY] = p[:, _FREQ]
        command[:, CMD_AMPLITUDE] = amplitude
        command[:, CMD_DIFF_AMPLITUDE] = diff
        command[:, CMD_BIAS] = bias
        command[:, CMD_DIFF_SPLIT] = split
        command[:, CMD_PITCH_BIAS] = p[:, _PB]
        applied = p[:, _COLL] + (amplitude - p[:, _AMP]) * p[:, _DT_DA]
        self._force = applied[:, None] * rot[:, :, 2]
        return command
