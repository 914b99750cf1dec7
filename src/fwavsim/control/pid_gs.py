"""Gain-scheduled cascaded PID (``pid-gs``): :class:`~fwavsim.control.hover.HoverPID` with
its trim, allocation and drag feed-forward scheduled on the estimated airspeed.

Schedule (:class:`TrimSchedule`): forward-flight trim sweeps (:func:`fwavsim.sim.trim.
trim_sweep`) forwards and backwards at the trim tilt ``trim_tilt_deg`` give, per airspeed
``V`` along the body heading (negative backwards), the tilt ``theta(V)`` (nose-down
positive), the trimmed wingbeat (amplitude, bias, frequency, wing-pitch bias), the
control derivatives and the slope ``c = -dF_x/dV`` of the force at that wingbeat. In
the cascaded loop's model the aerodynamic force is a thrust ``T`` along body z plus a
horizontal drag ``D``; the trim (``T b3 + D = W z``) makes them ``T_trim = W / cos theta``
and ``D(V) = W tan theta(V)`` against the airspeed along the heading. The rig's
derivatives are in the world frame at the trim tilt: the allocation uses their body
components, ``dT/dA = sin theta dFx/dA + cos theta dFz/dA`` for the amplitude and the
lateral moments over ``cos theta`` (each channel's moment taken along its own body axis).
Everything is linear in ``V`` between the nodes and clamped beyond the ends (each
sweep's first failure ends it). Across the heading the model has only the drag
``D_s(V) = W tan phi(V)`` and its slope, from a sweep sideways (roll ``phi``, left-right
mirrored); without it (a schedule built without ``sideways``) the heading's drag model
stands in.

Wind observer: the cycle-averaged translational model ``m dv/dt = T b3 - m g z - D(V_h) h
- D_s(V_s) s + f``, with ``h`` the body heading (horizontal unit vector of body x), ``s =
z x h`` and ``V_e = (v - w_hat) . e``. Along each axis ``e`` the unexplained force ``r =
(m dv/dt - T b3 + m g z) . e + D(V_e)`` is ``c (w - w_hat) . e`` to first order; the
update ``w_hat += a r / c e`` with ``a = 1 - exp(-2 pi f_o dt)`` makes the estimate a
first-order lag (cut-off ``f_o``, ``observer_cutoff_hz``) of the wind. ``c`` is the force
slope at the scheduled wingbeat, not the slope of ``D(V)`` along the schedule: where
the pitch bias holds the tilt, ``D`` is flat and its slope would be no gain at all.
Beyond the ends the drag model goes on with the end's ``c``. ``v`` is the ground
velocity averaged over the last wingbeat (as HoverPID feeds back: it stands for a state
estimate), ``dv/dt`` its difference over one control period and ``T`` the collective the
last command applies through the scheduled derivatives; the true wind is never read.
Assumptions: all unexplained horizontal force is drag (a thrust or derivative error
reads as wind), the wind is slow against ``f_o``, and the drags along and across the
heading add (the trims are along one axis each).

Control: the outer loop adds the modelled drag's opposite ``D(V_h) h + D_s(V_s) s`` to the
thrust vector (so at zero error along the heading the thrust vector tilts by
``theta(V)``, the trim's), the tilt limit is ``max(max_tilt, atan(|D| / W) +
tilt_margin)``, and the allocation maps deviations from ``(T_trim, 0)`` to deviations
from the scheduled trim wingbeat through the scheduled derivatives: the loop gains, set
in acceleration units, stay what they are at hover.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass, replace

import numpy as np

from fwavsim._cache import cached
from fwavsim.config.schema import PidGsControllerConfig, SimConfig, VehicleConfig
from fwavsim.control.base import ReferenceSample
from fwavsim.control.hover import HoverPID, _clamp
from fwavsim.sim.simulator import VehicleState
from fwavsim.sim.trim import ForwardTrimResult, TrimResult, trim_sweep
from fwavsim.vehicle.kinematics import WingbeatCommand

# Columns of TrimSchedule.values.
COLUMNS = (
    "tilt_rad",
    "amplitude_rad",
    "bias_rad",
    "frequency_hz",
    "collective_n",
    "drag_n",
    "dT_damplitude",
    "dMx_ddiff_amplitude",
    "dMy_dbias",
    "dMz_ddiff_split_cycle",
    "pitch_bias_rad",
    "drag_slope_n_s_m",
)
_TILT, _AMP, _BIAS, _FREQ, _COLL, _DRAG, _DT_DA, _DMX, _DMY, _DMZ, _PB, _SLOPE = range(len(COLUMNS))


@dataclass
class TrimSchedule:
    """Trim quantities (:data:`COLUMNS`, SI units) at the trimmed airspeeds
    ``speeds_m_s`` [m/s] along the heading, ascending, negative backwards (rows of
    ``values``); ``drag_n`` is the signed drag ``W tan theta`` [N], positive against
    forward flight; ``drag_slope_n_s_m`` is ``c = -dF_x/dV`` [N s/m] at the trim's
    wingbeat and tilt held (the rig's ``dFx_dairspeed``). ``limit_message`` says why the
    schedule stops short of the sweeps (None if it does not); beyond its ends it clamps.
    ``lateral``: the schedule of flight sideways, for its drag model."""

    speeds_m_s: np.ndarray
    values: np.ndarray
    weight_n: float
    limit_message: str | None = None
    lateral: TrimSchedule | None = None

    @staticmethod
    def _trimmed(sweep: list[ForwardTrimResult]) -> tuple[list[ForwardTrimResult], str | None]:
        """The results of ``sweep`` (from 0 outwards) before its first failure, and why."""
        for i, r in enumerate(sweep):
            if not r.trimmed:
                if i == 0:
                    break
                why = f"schedule stops at {sweep[i - 1].airspeed_m_s:g} m/s: {r.message}"
                return sweep[:i], why
        if not sweep or not sweep[0].trimmed or sweep[0].airspeed_m_s != 0.0:
            raise ValueError("a pid-gs schedule needs a trimmed sweep starting at 0 m/s")
        return sweep, None

    @staticmethod
    def _rows(results: list[ForwardTrimResult]) -> np.ndarray:
        rows = []
        for r in results:
            c, s = math.cos(r.tilt_rad), math.sin(r.tilt_rad)
            d = r.derivatives
            rows.append(
                [
                    r.tilt_rad,
                    r.command.amplitude_rad,
                    r.command.bias_rad,
                    r.command.frequency_hz,
                    r.weight_n / c,
                    r.weight_n * math.tan(r.tilt_rad),
                    s * d["dFx_damplitude"] + c * d["dFz_damplitude"],
                    d["dMx_ddiff_amplitude"] / c,
                    d["dMy_dbias"],
                    d["dMz_ddiff_split_cycle"] / c,
                    r.command.pitch_bias_rad,
                    -d["dFx_dairspeed"],
                ]
            )
        return np.array(rows)

    @classmethod
    def from_sweep(
        cls,
        forward: list[ForwardTrimResult],
        backward: list[ForwardTrimResult],
        sideways: list[ForwardTrimResult] | None = None,
    ) -> TrimSchedule:
        """The schedule of the sweeps ``forward`` (ascending speeds from 0) and ``backward``
        (descending from 0), each up to its first failed trim; ``sideways`` (ascending from
        0, :func:`~fwavsim.sim.trim.trim_sweep` with ``sideways``), mirrored to the other
        side, gives :attr:`lateral` (only its drag model is used)."""
        forward, limit = cls._trimmed(forward)
        back, back_limit = cls._trimmed(backward)
        results = back[:0:-1] + forward
        limit = "; ".join(m for m in (limit, back_limit) if m) or None
        speeds = np.array([r.airspeed_m_s for r in results])
        lateral = None
        if sideways is not None:
            side, side_limit = cls._trimmed(sideways)
            if side_limit:
                limit = "; ".join(m for m in (limit, f"sideways: {side_limit}") if m)
            rows = cls._rows(side)
            mirror = rows[:0:-1].copy()
            mirror[:, [_TILT, _BIAS, _DRAG, _PB]] *= -1.0  # left-right symmetric
            side_speeds = np.array([r.airspeed_m_s for r in side])
            lateral = cls(
                np.concatenate([-side_speeds[:0:-1], side_speeds]),
                np.vstack([mirror, rows]),
                side[0].weight_n,
            )
        return cls(speeds, cls._rows(results), forward[0].weight_n, limit, lateral)

    def at(self, airspeed_m_s: float) -> np.ndarray:
        """The row of :data:`COLUMNS` at ``airspeed_m_s`` [m/s] along the heading: linear
        between nodes, clamped beyond the ends."""
        speeds = self.speeds_m_s
        if airspeed_m_s >= speeds[-1]:
            return self.values[-1].copy()
        if airspeed_m_s <= speeds[0]:
            return self.values[0].copy()
        i = int(np.searchsorted(speeds, airspeed_m_s, side="right")) - 1
        u = (airspeed_m_s - speeds[i]) / (speeds[i + 1] - speeds[i])
        return (1.0 - u) * self.values[i] + u * self.values[i + 1]

    def drag_model(self, airspeed_m_s: float) -> tuple[float, float]:
        """The observer's drag model at ``airspeed_m_s`` [m/s]: the signed drag [N] and the
        slope ``c`` [N s/m] of the force at the scheduled wingbeat, both linear between
        nodes; beyond either end the drag goes on with the end node's ``c`` (so that a
        wind beyond the schedule is still estimated, while the schedule itself clamps)."""
        speeds = self.speeds_m_s
        if speeds[0] < airspeed_m_s < speeds[-1]:
            row = self.at(airspeed_m_s)
            return float(row[_DRAG]), float(row[_SLOPE])
        i = -1 if airspeed_m_s >= speeds[-1] else 0
        end = self.values[i]
        return float(end[_DRAG] + end[_SLOPE] * (airspeed_m_s - speeds[i])), float(end[_SLOPE])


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
        super().__init__(
            trim,
            mass_kg=mass_kg,
            inertia_kgm2=inertia_kgm2,
            stroke_limit_rad=stroke_limit_rad,
            gravity_m_s2=gravity_m_s2,
            gains=gains,
        )
        self.schedule = schedule
        self.base_max_tilt = self.max_tilt
        self.tilt_margin = math.radians(gains.tilt_margin_deg)
        self.observer_gain = -math.expm1(-2.0 * math.pi * gains.observer_cutoff_hz / self.rate_hz)
        self.max_wind = gains.max_wind_m_s
        self.wind_m_s = np.zeros(3)
        self.airspeed_m_s = 0.0
        self.point = schedule.at(0.0)
        self._axes = (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
        self._airspeeds = (0.0, 0.0)  # along and across the heading [m/s]
        self._lateral_drag_n = 0.0
        lateral = schedule.lateral if schedule.lateral is not None else schedule
        self._lateral_model = lateral.drag_model
        self._velocity: np.ndarray | None = None  # the last update's filtered velocity
        self._force = np.zeros(3)  # thrust vector the last command applies [N], world

    def filtered(self, state: VehicleState) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`HoverPID.filtered`; also advances the wind observer by one period and
        sets the schedule point at the new airspeed estimate."""
        velocity, rate = super().filtered(state)
        if self._velocity is not None:
            # Along each horizontal axis e of the heading frame: r = (m dv/dt - T b3 +
            # m g z) . e + D(V_e), the model drag's force being -D e.
            accel_force = self.mass * self.rate_hz * (velocity - self._velocity)
            models = (self.schedule.drag_model, self._lateral_model)
            for axis, airspeed, model in zip(self._axes, self._airspeeds, models, strict=True):
                drag, slope = model(airspeed)
                residual = float((accel_force - self._force) @ axis) + drag
                self.wind_m_s += (self.observer_gain * residual / max(slope, 1e-6)) * axis
            norm = float(np.linalg.norm(self.wind_m_s))
            if norm > self.max_wind:
                self.wind_m_s *= self.max_wind / norm
        rot = state.rotation
        heading = np.array([rot[0, 0], rot[1, 0], 0.0])
        heading /= max(float(np.linalg.norm(heading)), 1e-9)
        self._axes = (heading, np.array([-heading[1], heading[0], 0.0]))
        air = velocity - self.wind_m_s
        self._airspeeds = (float(air @ self._axes[0]), float(air @ self._axes[1]))
        self.airspeed_m_s = self._airspeeds[0]
        self.point = self.schedule.at(self.airspeed_m_s)
        self._lateral_drag_n = self._lateral_model(self._airspeeds[1])[0]
        drag = math.hypot(self.point[_DRAG], self._lateral_drag_n)
        self.max_tilt = max(
            self.base_max_tilt, math.atan2(drag, self.schedule.weight_n) + self.tilt_margin
        )
        self._velocity = velocity
        return velocity, rate

    @property
    def airspeeds_m_s(self) -> tuple[float, float]:
        """The estimated airspeed [m/s] along and across the heading (last update)."""
        return self._airspeeds

    @property
    def drag_force_n(self) -> np.ndarray:
        """The modelled drag [N] (world) that the thrust vector's feed-forward cancels:
        ``-D(V_h) h - D_s(V_s) s`` along the heading ``h`` and across it ``s`` (a model force
        for an augmentation's predictor, L1)."""
        return -self.point[_DRAG] * self._axes[0] - self._lateral_drag_n * self._axes[1]

    def wrench(
        self,
        state: VehicleState,
        reference: ReferenceSample,
        velocity: np.ndarray,
        rate: np.ndarray,
        force_offset: np.ndarray | None = None,
        moment_offset: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`HoverPID.wrench` with the modelled drag's opposite [N] added to the thrust
        vector (with ``force_offset``, before the tilt limit)."""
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
            pitch_bias_rad=float(p[_PB]),
        )
        self.record_applied(command, rot)
        return command

    def record_applied(self, command: WingbeatCommand, rot: np.ndarray) -> None:
        """Note the thrust vector [N] (world) that ``command`` applies at attitude ``rot``
        for the next update's wind observer (a controller that uses this one as its
        estimator, nmpc, calls it with its own command)."""
        self._force = self.applied(command)[0] * rot[:, 2]

    def applied(self, command: WingbeatCommand) -> tuple[float, np.ndarray]:
        """The collective [N] and body moment [N m] that ``command`` gives through the
        scheduled derivatives."""
        p = self.point
        collective = p[_COLL] + (command.amplitude_rad - p[_AMP]) * p[_DT_DA]
        moment = np.array(
            [
                command.differential_amplitude_rad * p[_DMX],
                (command.bias_rad - p[_BIAS]) * p[_DMY],
                command.differential_split_cycle * p[_DMZ],
            ]
        )
        return float(collective), moment


@functools.lru_cache(maxsize=32)
def _sweep(
    vehicle_json: str,
    speeds: tuple[float, ...],
    dt_s: float,
    air_density_kg_m3: float,
    gravity_m_s2: float,
    tilt_target_deg: float | None,
    sideways: bool,
) -> list[ForwardTrimResult]:
    key = [vehicle_json, speeds, dt_s, air_density_kg_m3, gravity_m_s2, tilt_target_deg, sideways]
    return cached(
        "trim-sweep",
        key,
        lambda: trim_sweep(
            VehicleConfig.model_validate_json(vehicle_json),
            speeds,
            dt_s=dt_s,
            air_density_kg_m3=air_density_kg_m3,
            gravity_m_s2=gravity_m_s2,
            tilt_target_deg=tilt_target_deg,
            sideways=sideways,
        ),
    )


def cached_sweep(
    vehicle: VehicleConfig,
    sim: SimConfig,
    speeds_m_s,
    tilt_target_deg: float | None = None,
    sideways: bool = False,
) -> list[ForwardTrimResult]:
    """:func:`~fwavsim.sim.trim.trim_sweep` of ``vehicle`` over ``speeds_m_s`` [m/s] at the
    step, air density and gravity of ``sim``, computed once for each (vehicle JSON, those
    settings, speeds, ``tilt_target_deg``, ``sideways``): kept per process and on disk
    (:mod:`fwavsim._cache`); the results are shared: do not modify them."""
    return _sweep(
        vehicle.model_dump_json(),
        tuple(float(s) for s in speeds_m_s),
        sim.dt_s,
        sim.air_density_kg_m3,
        sim.gravity_m_s2,
        tilt_target_deg,
        sideways,
    )


def schedule_for(
    config: PidGsControllerConfig, vehicle: VehicleConfig, sim: SimConfig
) -> TrimSchedule:
    """The trim schedule of ``config``: (cached) sweeps over ``schedule_speeds_m_s``
    forwards and backwards at ``trim_tilt_deg``, and sideways."""
    speeds = config.schedule_speeds_m_s
    return TrimSchedule.from_sweep(
        cached_sweep(vehicle, sim, speeds, config.trim_tilt_deg),
        cached_sweep(vehicle, sim, [-v for v in speeds], config.trim_tilt_deg),
        cached_sweep(vehicle, sim, speeds, sideways=True),
    )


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
    schedule = schedule_for(config, vehicle, sim)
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
