"""A basic stabilising hover controller: cascaded PID on position and attitude acting
through the :class:`~fwavsim.vehicle.kinematics.WingbeatCommand`.

Outer loop (world frame): ``a_des = a_ref + Kp e_p + Kd e_v + Ki int(e_p)``; the thrust
vector ``m (a_des + g z)`` is limited to ``max_tilt`` from vertical and gives the desired
body z axis, with the reference yaw completing the desired attitude ``R_d``.
Inner loop (body frame): the geometric attitude error ``e_R = vee(R_d^T R - R^T R_d)/2``
(Lee, Leok & McClamroch 2010), its integral and the rate give moments
``M = -I (K_R e_R + K_I int(e_R) + K_w w)``; the integral carries steady moments such as
the nose-up moment a head wind puts on flapping wings. Thrust and moments map to the
wingbeat through the control derivatives of the trim (``fwavsim.sim.trim``): amplitude
for thrust, differential amplitude for roll, stroke bias for pitch and differential
split-cycle for yaw.

The body rate and velocity oscillate at the wingbeat frequency (the wings' inertial and
aerodynamic loads rock the body every stroke). Fed back raw, that oscillation drives the
wingbeat command at the wingbeat frequency; the controller therefore feeds back their
mean over the last wingbeat (a moving average, which notches the wingbeat frequency and
its harmonics), as flapping-wing controllers do with their gyro signals. That mean lags
by about half a wingbeat, so the attitude gains are for a wingbeat frequency
(``attitude_reference_hz``, 25 Hz) and a vehicle that flaps slower gets them scaled to
its own: the attitude loop's bandwidth in proportion to the frequency.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from fwavsim.config.schema import HoverControllerConfig
from fwavsim.control.base import ReferenceSample
from fwavsim.sim.simulator import VehicleState
from fwavsim.sim.trim import STROKE_MARGIN_RAD, TrimResult
from fwavsim.vehicle.kinematics import WingbeatCommand


class OpenLoop:
    """Always the same wingbeat (e.g. the trim): no feedback."""

    def __init__(self, command: WingbeatCommand, rate_hz: float = 100.0):
        self.command = command
        self.rate_hz = rate_hz

    def update(self, t_s: float, state: VehicleState, reference: ReferenceSample):
        return self.command


def _vee(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


def _clamp(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of one number (as a float), without numpy's per-call cost."""
    return float(min(max(x, lo), hi))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of 3-vectors, the same arithmetic as ``np.cross`` at a tenth of its overhead
    (it took 40 % of a control update)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


class HoverPID:
    """Cascaded PID hover/waypoint controller (see the module docstring).

    ``mass_kg`` and ``inertia_kgm2`` (principal, body axes) of the whole vehicle; rate,
    gains and tilt limit from ``gains`` (the ``hover-pid`` configuration, whose defaults
    are the tuned ones); ``stroke_limit_rad`` bounds amplitude + |bias|.
    """

    def __init__(
        self,
        trim: TrimResult,
        *,
        mass_kg: float,
        inertia_kgm2: np.ndarray,
        stroke_limit_rad: float,
        gravity_m_s2: float = 9.81,
        gains: HoverControllerConfig | None = None,
    ):
        gains = gains if gains is not None else HoverControllerConfig()
        if not trim.hover_possible:
            raise ValueError(f"cannot build a hover controller: {trim.message}")
        self.trim = trim
        self.rate_hz = gains.rate_hz
        self.mass = mass_kg
        self.inertia = np.asarray(inertia_kgm2, dtype=float)
        self.g = gravity_m_s2
        self.kp, self.kd, self.ki = (
            np.asarray(g) for g in (gains.position_kp, gains.position_kd, gains.position_ki)
        )
        # The fed-back rate lags by about half a wingbeat (its mean over the last one), so
        # the attitude bandwidth may not exceed a fixed fraction of the wingbeat frequency:
        # below attitude_reference_hz it scales with it (kp ~ f^2, kd ~ f, ki ~ f^3).
        s = 1.0
        if gains.attitude_reference_hz is not None:
            s = min(1.0, trim.command.frequency_hz / gains.attitude_reference_hz)
        self.k_att = s**2 * np.asarray(gains.attitude_kp)
        self.k_rate = s * np.asarray(gains.attitude_kd)
        self.k_att_i = s**3 * np.asarray(gains.attitude_ki)
        self.attitude_integral = np.zeros(3)
        # Anti-windup: the integral alone may ask for at most 0.3 rad of attitude-error
        # equivalent (about a quarter of the stroke bias range on the pitch axis).
        self.attitude_integral_limit = 0.3 * self.k_att / np.maximum(self.k_att_i, 1e-9)
        self.max_tilt = math.radians(gains.max_tilt_deg)
        self.stroke_limit = stroke_limit_rad - STROKE_MARGIN_RAD
        self.integral = np.zeros(3)
        window = max(1, round(self.rate_hz / trim.command.frequency_hz))
        self._history = np.zeros((window, 6))
        self._filled = 0
        # The position integral may supply up to 0.6 g (about 31 deg of tilt, inside the
        # default 35 deg cap): enough to hold station against the flapping counter-force
        # of a 1.5 m/s wind on the presets.
        self.integral_limit = 0.6 * self.g / np.maximum(self.ki, 1e-9)
        d = trim.derivatives
        self.dfz_da = d["dFz_damplitude"]
        self.dmx_dda = d["dMx_ddiff_amplitude"]
        self.dmy_db = d["dMy_dbias"]
        self.dmz_dds = d["dMz_ddiff_split_cycle"]

    def update(self, t_s: float, state: VehicleState, reference: ReferenceSample):
        """The wingbeat command for ``state`` at time ``t_s`` [s]; called every 1/rate_hz."""
        velocity, rate = self.filtered(state)
        thrust, moment = self.wrench(state, reference, velocity, rate)
        return self.command(thrust, moment, state.rotation)

    def filtered(self, state: VehicleState) -> tuple[np.ndarray, np.ndarray]:
        """Velocity [m/s] (world) and body rate [rad/s], averaged over the last wingbeat;
        call once per update."""
        self._history[self._filled % len(self._history)] = np.concatenate(
            [state.velocity_m_s, state.angular_velocity_rad_s]
        )
        self._filled += 1
        mean = self._history[: min(self._filled, len(self._history))].mean(axis=0)
        return mean[:3], mean[3:]

    def wrench(
        self,
        state: VehicleState,
        reference: ReferenceSample,
        velocity: np.ndarray,
        rate: np.ndarray,
        force_offset: np.ndarray | None = None,
        moment_offset: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The desired thrust vector [N] (world) and body moment [N m] for the filtered
        ``velocity`` and ``rate``; an augmentation (L1) adds ``force_offset`` [N] to the
        thrust vector before the tilt limit and ``moment_offset`` [N m] to the moment."""
        dt = 1.0 / self.rate_hz
        e_p = reference.position - state.position_m
        e_v = reference.velocity - velocity
        self.integral = np.clip(self.integral + e_p * dt, -self.integral_limit, self.integral_limit)
        a_des = reference.acceleration + self.kp * e_p + self.kd * e_v + self.ki * self.integral
        thrust = self.mass * (a_des + np.array([0.0, 0.0, self.g]))
        if force_offset is not None:
            thrust = thrust + force_offset
        thrust[2] = max(thrust[2], 0.2 * self.mass * self.g)
        horizontal = np.hypot(thrust[0], thrust[1])
        max_horizontal = thrust[2] * math.tan(self.max_tilt)
        if horizontal > max_horizontal:
            thrust[:2] *= max_horizontal / horizontal

        rot = state.rotation
        b3 = thrust / np.linalg.norm(thrust)
        heading = np.array([math.cos(reference.yaw_rad), math.sin(reference.yaw_rad), 0.0])
        b2 = _cross(b3, heading)
        b2 /= np.linalg.norm(b2)
        rot_des = np.column_stack([_cross(b2, b3), b2, b3])
        e_rot = 0.5 * _vee(rot_des.T @ rot - rot.T @ rot_des)
        self.attitude_integral = np.clip(
            self.attitude_integral + e_rot * dt,
            -self.attitude_integral_limit,
            self.attitude_integral_limit,
        )
        moment = -self.inertia * (
            self.k_att * e_rot + self.k_att_i * self.attitude_integral + self.k_rate * rate
        )
        if moment_offset is not None:
            moment = moment + moment_offset
        return thrust, moment

    def command(self, thrust: np.ndarray, moment: np.ndarray, rot: np.ndarray) -> WingbeatCommand:
        """The wingbeat for the thrust vector [N] (world) and body moment [N m] at attitude
        ``rot``: the collective (thrust along body z) through the amplitude, the moments
        through differential amplitude, bias and differential split cycle, within limits."""
        collective = float(thrust @ rot[:, 2])
        t = self.trim.command
        amplitude = t.amplitude_rad + (collective - self.trim.weight_n) / self.dfz_da
        bias = t.bias_rad + moment[1] / self.dmy_db
        bias = _clamp(bias, -0.3 * self.stroke_limit, 0.3 * self.stroke_limit)
        # Attitude has priority over thrust: the differential keeps its share of the stroke.
        diff_limit = 0.5 * t.amplitude_rad
        diff = _clamp(moment[0] / self.dmx_dda, -diff_limit, diff_limit)
        amplitude = _clamp(amplitude, 0.1, self.stroke_limit - abs(bias) - abs(diff) / 2)
        split = _clamp(moment[2] / self.dmz_dds, -0.1, 0.1)
        return replace(
            t,
            amplitude_rad=amplitude,
            differential_amplitude_rad=diff,
            bias_rad=bias,
            differential_split_cycle=split,
        )

    def applied(self, command: WingbeatCommand) -> tuple[float, np.ndarray]:
        """The collective [N] and body moment [N m] that ``command`` gives through the
        trim's derivatives (what the limits left of the wrench asked for)."""
        t = self.trim.command
        collective = self.trim.weight_n + (command.amplitude_rad - t.amplitude_rad) * self.dfz_da
        moment = np.array(
            [
                command.differential_amplitude_rad * self.dmx_dda,
                (command.bias_rad - t.bias_rad) * self.dmy_db,
                command.differential_split_cycle * self.dmz_dds,
            ]
        )
        return collective, moment
