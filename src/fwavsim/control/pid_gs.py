"""Gain-scheduled cascaded PID (``pid-gs``): :class:`~fwavsim.control.hover.HoverPID` with
its trim, allocation and drag feed-forward scheduled on the estimated airspeed.

Schedule (:class:`TrimSchedule`): a forward-flight trim sweep (:func:`fwavsim.sim.trim.
trim_sweep`) gives, per airspeed ``V`` along the body heading, the tilt ``theta(V)``
(nose-down positive), the trimmed wingbeat (amplitude, bias, frequency) and the control
derivatives. In the cascaded loop's model the aerodynamic force is a thrust ``T`` along
body z plus a horizontal drag ``D``; the trim (``T b3 + D = W z``) makes them
``T_trim = W / cos theta`` and ``D(V) = -W tan theta(V)`` along the heading. The rig's
derivatives are in the world frame at the trim tilt: the allocation uses their body
components, ``dT/dA = sin theta dFx/dA + cos theta dFz/dA`` for the amplitude and the
lateral moments over ``cos theta`` (each channel's moment taken along its own body axis).
Everything is linear in ``V`` between the nodes and clamped beyond the last trimmed speed
(the sweep's first failure ends the schedule); below 0 (flight backwards) the hover node's
values are used except the drag, taken odd, ``D(-V) = -D(V)``. The observer's drag model
alone extrapolates beyond the end with the last segment's slope.

Wind observer: the cycle-averaged translational model ``m dv/dt = T b3 - m g z + D(V) h +
f``, with ``h`` the body heading (horizontal unit vector of body x) and ``V = (v - w_hat)
. h``. Along ``h`` the unexplained force ``r = (m dv/dt - T b3 + m g z) . h - D(V)`` is
``c (w - w_hat) . h`` to first order, ``c = -dD/dV > 0`` the drag slope; the update
``w_hat += a r / c h`` with ``a = 1 - exp(-2 pi f_o dt)`` makes the estimate's heading
component a first-order lag (cut-off ``f_o``, ``observer_cutoff_hz``) of the wind's.
``v`` is the ground velocity averaged over the last wingbeat (as HoverPID feeds back: it
stands for a state estimate), ``dv/dt`` its difference over one control period and
``T`` the collective the last command applies through the scheduled derivatives; the
true wind is never read. Assumptions: all unexplained horizontal force along the heading
is drag (a thrust or derivative error reads as wind), the wind is slow against ``f_o``,
and the component across the heading is not observable (the trim covers flight along
the heading only): it keeps what was estimated when that direction was the heading.

Control: the outer loop adds the scheduled drag ``-D(V) h`` to the thrust vector (so at
zero error the thrust vector tilts by ``theta(V)``, the trim's), the tilt limit is
``max(max_tilt, |theta(V)| + tilt_margin)``, and the allocation maps deviations from
``(T_trim, 0)`` to deviations from the scheduled trim wingbeat through the scheduled
derivatives: the loop gains, set in acceleration units, stay what they are at hover.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass, replace

import numpy as np

from fwavsim.config.schema import PidGsControllerConfig, SimConfig, VehicleConfig
from fwavsim.control.base import ReferenceSample
from fwavsim.control.hover import HoverPID, _clamp
from fwavsim.sim.simulator import VehicleState
from fwavsim.sim.trim import ForwardTrimResult, TrimResult, trim_sweep
from fwavsim.vehicle.kinematics import WingbeatCommand

# Columns of TrimSchedule.values.
COLUMNS = ("tilt_rad", "amplitude_rad", "bias_rad", "frequency_hz", "collective_n", "drag_n",
           "dT_damplitude", "dMx_ddiff_amplitude", "dMy_dbias", "dMz_ddiff_split_cycle")  # fmt: skip
_TILT, _AMP, _BIAS, _FREQ, _COLL, _DRAG, _DT_DA, _DMX, _DMY, _DMZ = range(len(COLUMNS))


@dataclass
class TrimSchedule:
    """Trim quantities (:data:`COLUMNS`, SI units) at the trimmed airspeeds
    ``speeds_m_s`` [m/s] (rows of ``values``); ``drag_n`` is the magnitude of ``D`` [N].
    ``limit_message`` says why the schedule stops short of the sweep (None if it does
    not); beyond its last speed it clamps."""

    speeds_m_s: np.ndarray
    values: np.ndarray
    weight_n: float
    limit_message: str | None = None

    @classmethod
    def from_sweep(cls, sweep: list[ForwardTrimResult]) -> TrimSchedule:
        """The schedule of ``sweep`` (ascending speeds from 0) up to its first failed trim."""
        rows, speeds = [], []
        limit = None
        for r in sweep:
            if not r.trimmed:
                limit = f"schedule stops at {speeds[-1]:g} m/s: {r.message}" if speeds else None
                break
            c, s = math.cos(r.tilt_rad), math.sin(r.tilt_rad)
            d = r.derivatives
            rows.append([
                r.tilt_rad, r.command.amplitude_rad, r.command.bias_rad, r.command.frequency_hz,
                r.weight_n / c, r.weight_n * math.tan(r.tilt_rad),
                s * d["dFx_damplitude"] + c * d["dFz_damplitude"],
                d["dMx_ddiff_amplitude"] / c, d["dMy_dbias"], d["dMz_ddiff_split_cycle"] / c,
            ])  # fmt: skip
            speeds.append(r.airspeed_m_s)
        if not speeds or speeds[0] != 0.0:
            raise ValueError("a pid-gs schedule needs a trimmed sweep starting at 0 m/s")
        return cls(np.array(speeds), np.array(rows), sweep[0].weight_n, limit)

    def at(self, airspeed_m_s: float) -> np.ndarray:
        """The row of :data:`COLUMNS` at ``airspeed_m_s`` [m/s] along the heading: linear
        between nodes, clamped beyond the last, the hover node's below 0 with the drag
        taken odd (its sign is then negative)."""
        v = abs(airspeed_m_s)
        speeds = self.speeds_m_s
        if v >= speeds[-1]:
            row = self.values[-1].copy()
        else:
            i = int(np.searchsorted(speeds, v, side="right")) - 1
            u = (v - speeds[i]) / (speeds[i + 1] - speeds[i])
            row = (1.0 - u) * self.values[i] + u * self.values[i + 1]
        if airspeed_m_s < 0.0:
            drag = -row[_DRAG]
            row = self.values[0].copy()
            row[_DRAG] = drag
        return row

    def drag_model(self, airspeed_m_s: float) -> tuple[float, float]:
        """The observer's drag model at ``airspeed_m_s`` [m/s]: the drag magnitude ``|D|``
        [N] (signed as the airspeed) and its slope ``c = d|D|/dV`` [N s/m], linear on each
        segment and extrapolated with the last one beyond the end (so that a wind beyond
        the schedule is still estimated, while the schedule itself clamps)."""
        speeds, drag = self.speeds_m_s, self.values[:, _DRAG]
        v = abs(airspeed_m_s)
        i = int(np.clip(np.searchsorted(speeds, v, side="right") - 1, 0, len(speeds) - 2))
        slope = float((drag[i + 1] - drag[i]) / (speeds[i + 1] - speeds[i]))
        return math.copysign(float(drag[i]) + slope * (v - speeds[i]), airspeed_m_s), slope


class PidGs(HoverPID):
    """Cascaded PID with a trim schedule and a wind observer (see the module docstring).

    ``trim`` (the hover trim) and the keyword arguments as :class:`HoverPID`'s; ``gains``
    adds the observer cut-off [Hz], the wind-estimate bound [m/s] and the tilt margin
    [deg]. State after each update: ``wind_m_s`` (world estimate), ``airspeed_m_s`` (the
    schedule variable) and ``point`` (the scheduled row of :data:`COLUMNS`).
    """

    def __init__(
        self,
        trim: TrimResult,
        schedule: TrimSchedule,
        *,
        mass_kg: float,
        inertia_kgm2: np.ndarray,
        stroke_limit_rad: float,
        gravity_m_s2: float = 9.81,
        gains: PidGsControllerConfig | None = None,
    ):
        gains = gains if gains is not None else PidGsControllerConfig()
        super().__init__(trim, mass_kg=mass_kg, inertia_kgm2=inertia_kgm2,
                         stroke_limit_rad=stroke_limit_rad, gravity_m_s2=gravity_m_s2,
                         gains=gains)  # fmt: skip
        self.schedule = schedule
        self.base_max_tilt = self.max_tilt
        self.tilt_margin = math.radians(gains.tilt_margin_deg)
        self.observer_gain = -math.expm1(-2.0 * math.pi * gains.observer_cutoff_hz / self.rate_hz)
        self.max_wind = gains.max_wind_m_s
        self.wind_m_s = np.zeros(3)
        self.airspeed_m_s = 0.0
        self.point = schedule.at(0.0)
        self._heading = np.array([1.0, 0.0, 0.0])
        self._velocity: np.ndarray | None = None  # the last update's filtered velocity
        self._force = np.zeros(3)  # thrust vector the last command applies [N], world

    def filtered(self, state: VehicleState) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`HoverPID.filtered`; also advances the wind observer by one period and
        sets the schedule point at the new airspeed estimate."""
        velocity, rate = super().filtered(state)
        if self._velocity is not None:
            # r = (m dv/dt - T b3 + m g z) . h - D along the (horizontal) heading, D = -|D|
            h = self._heading
            accel_force = self.mass * self.rate_hz * (velocity - self._velocity)
            drag, slope = self.schedule.drag_model(self.airspeed_m_s)
            residual = float((accel_force - self._force) @ h) + drag
            slope = max(slope, 1e-6)
            self.wind_m_s += (self.observer_gain * residual / slope) * h
            norm = float(np.linalg.norm(self.wind_m_s))
            if norm > self.max_wind:
                self.wind_m_s *= self.max_wind / norm
        rot = state.rotation
        heading = np.array([rot[0, 0], rot[1, 0], 0.0])
        self._heading = heading / max(float(np.linalg.norm(heading)), 1e-9)
        self.airspeed_m_s = float((velocity - self.wind_m_s) @ self._heading)
        self.point = self.schedule.at(self.airspeed_m_s)
        self.max_tilt = max(self.base_max_tilt, abs(self.point[_TILT]) + self.tilt_margin)
        self._velocity = velocity
        return velocity, rate

    @property
    def drag_force_n(self) -> np.ndarray:
        """The scheduled drag ``D(V) h`` [N] (world) that the thrust vector's feed-forward
        cancels: a model force for an augmentation's predictor (L1)."""
        return -self.point[_DRAG] * self._heading

    def wrench(self, state: VehicleState, reference: ReferenceSample, velocity: np.ndarray,
               rate: np.ndarray, force_offset: np.ndarray | None = None,
               moment_offset: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """:meth:`HoverPID.wrench` with the scheduled drag's opposite ``|D(V)| h`` [N] added
        to the thrust vector (with ``force_offset``, before the tilt limit)."""
        feed_forward = -self.drag_force_n
        if force_offset is not None:
            feed_forward = feed_forward + force_offset
        return super().wrench(state, reference, velocity, rate, feed_forward, moment_offset)

    def command(self, thrust: np.ndarray, moment: np.ndarray, rot: np.ndarray) -> WingbeatCommand:
        """As :meth:`HoverPID.command` about the scheduled trim wingbeat, through the
        scheduled derivatives; records the applied thrust for the observer."""
        p = self.point
        collective = float(thrust @ rot[:, 2])
        amplitude = p[_AMP] + (collective - p[_COLL]) / p[_DT_DA]
        bias = p[_BIAS] + moment[1] / p[_DMY]
        bias = _clamp(bias, -0.3 * self.stroke_limit, 0.3 * self.stroke_limit)
        diff_limit = 0.5 * p[_AMP]
        diff = _clamp(moment[0] / p[_DMX], -diff_limit, diff_limit)
        amplitude = _clamp(amplitude, 0.1, self.stroke_limit - abs(bias) - abs(diff) / 2)
        split = _clamp(moment[2] / p[_DMZ], -0.1, 0.1)
        command = replace(
            self.trim.command,
            frequency_hz=float(p[_FREQ]),
            amplitude_rad=amplitude,
            differential_amplitude_rad=diff,
            bias_rad=bias,
            differential_split_cycle=split,
        )
        self._force = self.applied(command)[0] * rot[:, 2]
        return command

    def applied(self, command: WingbeatCommand) -> tuple[float, np.ndarray]:
        """The collective [N] and body moment [N m] that ``command`` gives through the
        scheduled derivatives."""
        p = self.point
        collective = p[_COLL] + (command.amplitude_rad - p[_AMP]) * p[_DT_DA]
        moment = np.array([
            command.differential_amplitude_rad * p[_DMX],
            (command.bias_rad - p[_BIAS]) * p[_DMY],
            command.differential_split_cycle * p[_DMZ],
        ])  # fmt: skip
        return float(collective), moment


@functools.lru_cache(maxsize=32)
def _sweep(vehicle_json: str, speeds: tuple[float, ...], dt_s: float, air_density_kg_m3: float,
           gravity_m_s2: float) -> list[ForwardTrimResult]:  # fmt: skip
    return trim_sweep(VehicleConfig.model_validate_json(vehicle_json), speeds, dt_s=dt_s,
                      air_density_kg_m3=air_density_kg_m3, gravity_m_s2=gravity_m_s2)  # fmt: skip


def cached_sweep(vehicle: VehicleConfig, sim: SimConfig, speeds_m_s) -> list[ForwardTrimResult]:
    """:func:`~fwavsim.sim.trim.trim_sweep` of ``vehicle`` over ``speeds_m_s`` [m/s] at the
    step, air density and gravity of ``sim``, computed once per process for each
    (vehicle JSON, those settings, speeds); the results are shared: do not modify them."""
    return _sweep(vehicle.model_dump_json(), tuple(float(s) for s in speeds_m_s), sim.dt_s,
                  sim.air_density_kg_m3, sim.gravity_m_s2)  # fmt: skip


def build_pid_gs(
    config: PidGsControllerConfig,
    vehicle: VehicleConfig,
    sim: SimConfig,
    trim: TrimResult,
    inertia_kgm2: np.ndarray,
) -> PidGs:
    """The ``pid-gs`` controller of an episode: the schedule from the (cached) sweep over
    ``config.schedule_speeds_m_s``, ``trim`` the hover trim, ``inertia_kgm2`` [kg m^2] the
    vehicle's principal inertia. Warns when the schedule stops short of the sweep."""
    schedule = TrimSchedule.from_sweep(cached_sweep(vehicle, sim, config.schedule_speeds_m_s))
    if schedule.limit_message is not None:
        warnings.warn(f"pid-gs: {schedule.limit_message}; clamped beyond", stacklevel=2)
    return PidGs(
        trim,
        schedule,
        mass_kg=vehicle.total_mass_kg,
        inertia_kgm2=inertia_kgm2,
        stroke_limit_rad=math.radians(vehicle.joints.stroke_limit_deg),
        gravity_m_s2=sim.gravity_m_s2,
        gains=config,
    )
