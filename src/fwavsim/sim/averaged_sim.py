"""A vehicle's wingbeat-averaged model behind the simulator interface the flight envs and
the controllers use, and the model fitted once per vehicle (cached on disk).

:class:`AveragedSimulator` has the :class:`~fwavsim.sim.simulator.Simulator` methods an
env steps through (``reset``, ``set_command``, ``advance`` with state rows, ``base_state``,
``perturb``, the time, divergence and ground contact), so the same env, baseline
controller and termination run on either model. What it does not have: wing states,
per-wing loads, the IMU (the averaged body does not vibrate) and scene contact; its state
rows hold the base state (columns ``px`` .. ``wz``) and zeros elsewhere.
"""

from __future__ import annotations

import dataclasses
import functools
import json

import numpy as np

from fwavsim._cache import cached
from fwavsim.config.schema import VehicleConfig
from fwavsim.sim.averaged import AveragedFleet, AveragedModel, FitSettings, fit_averaged
from fwavsim.sim.simulator import VehicleState, split_compiled_wind
from fwavsim.sim.trim import trim, trim_sweep
from fwavsim.vehicle.builder import VehicleModel
from fwavsim.vehicle.kinematics import WingbeatCommand, held_to_limits
from fwavsim.wind.base import WindField, uniform_series

SWEEP_SPEEDS_M_S = tuple(0.5 * k for k in range(15))  # 0 to 7 m/s
MAX_SPEED_M_S = 100.0  # beyond this (or a non-finite state) the averaged state diverged


@functools.lru_cache(maxsize=8)
def _model(vehicle_json: str, dt_s: float, rho: float, g: float, settings_json: str):
    settings = FitSettings(**_settings_from_json(settings_json))
    key = [vehicle_json, dt_s, rho, g, settings_json, SWEEP_SPEEDS_M_S]

    def fit() -> AveragedModel:
        vehicle = VehicleConfig.model_validate_json(vehicle_json)
        hover = trim(vehicle, dt_s=dt_s, air_density_kg_m3=rho, gravity_m_s2=g, derivatives=False)
        if not hover.hover_possible:
            raise ValueError(f"{vehicle.name}: no averaged model: {hover.message}")
        sweep = trim_sweep(
            vehicle, SWEEP_SPEEDS_M_S, dt_s=dt_s, air_density_kg_m3=rho, gravity_m_s2=g
        )
        return fit_averaged(
            vehicle, sweep, hover.command, settings, dt_s=dt_s, air_density_kg_m3=rho,
            gravity_m_s2=g,
        )  # fmt: skip

    return cached("averaged-model-3", key, fit)


def _settings_from_json(text: str) -> dict:
    values = json.loads(text)
    values["command_spread"] = tuple(values["command_spread"])
    return values


def averaged_model(
    vehicle: VehicleConfig,
    *,
    dt_s: float = 1e-4,
    air_density_kg_m3: float = 1.225,
    gravity_m_s2: float = 9.81,
    settings: FitSettings | None = None,
) -> AveragedModel:
    """``vehicle``'s averaged model (:func:`~fwavsim.sim.averaged.fit_averaged` about its
    hover trim and a forward sweep over :data:`SWEEP_SPEEDS_M_S`), computed once for each
    (vehicle JSON, step [s], air density [kg/m^3], gravity [m/s^2], settings): kept per
    process and on disk (:mod:`fwavsim._cache`; about 3 min on one core for the default
    settings, default :class:`FitSettings`). Shared: do not modify it."""
    settings = FitSettings() if settings is None else settings
    return _model(
        vehicle.model_dump_json(),
        float(dt_s),
        float(air_density_kg_m3),
        float(gravity_m_s2),
        json.dumps(dataclasses.asdict(settings), sort_keys=True),
    )


class AveragedSimulator:
    """One vehicle of ``model`` in ``wind`` (module docstring), ticking at the full
    model's step ``vehicle``'s timestep [s] and integrated in RK4 steps of at most
    ``step_s`` [s]; the wind is sampled at the CoM at the start of each. ``vehicle`` is
    the built full model the averaged one stands in for (its timestep, fuselage and
    ground)."""

    def __init__(
        self,
        model: AveragedModel,
        vehicle: VehicleModel,
        wind: WindField | None = None,
        *,
        step_s: float = 0.002,
        ground_height_m: float | None = 0.0,
    ):
        self.model, self.vehicle, self.wind = model, vehicle, wind
        self.dt = float(vehicle.model.opt.timestep)
        self.dt_us = round(self.dt * 1e6)
        self.ticks_per_step = max(1, round(step_s / self.dt))
        self.fleet = AveragedFleet(model, 1, dt_s=self.ticks_per_step * self.dt)
        self.ground_height_m = ground_height_m
        fus = vehicle.config.fuselage
        # The fuselage's lowest point below its origin, for any attitude: its largest
        # half-size (a sphere that holds the collision shape).
        self._clearance_m = max(fus.size_m)
        self.tick = 0
        self._command = model.trim_command.copy()
        self.commands_clipped = 0  # commands held to the vehicle's limits since the reset
        # The wind: held (none, or constant), a fractal field (alone or with uniform
        # fields) sampled in the compiled loop as the full model's kernel samples it, or
        # any other field sampled from Python before each RK4 step.
        self._held_wind = np.zeros((1, 3))
        self._fractal, self._series_field = split_compiled_wind(wind)
        constant = wind is None or getattr(wind, "constant", False)
        self._callable_wind = not constant and self._fractal is None
        if wind is not None and constant:
            self._held_wind[0] = wind.sample(np.zeros((1, 3)), 0.0)[0]

    @property
    def time_s(self) -> float:
        """Simulated time [s]."""
        return self.tick * self.dt

    @property
    def diverged(self) -> bool:
        """Whether the state is non-finite or faster than :data:`MAX_SPEED_M_S`."""
        s = self.fleet.states[0]
        return not np.all(np.isfinite(s)) or float(np.linalg.norm(s[7:10])) > MAX_SPEED_M_S

    @property
    def command(self) -> WingbeatCommand:
        """The command being tracked."""
        return WingbeatCommand.from_array(self._command)

    def reset(
        self,
        *,
        command: WingbeatCommand | None = None,
        position_m=(0.0, 0.0, 1.0),
        quaternion_wxyz=(1.0, 0.0, 0.0, 0.0),
        velocity_m_s=(0.0, 0.0, 0.0),
        angular_velocity_rad_s=(0.0, 0.0, 0.0),
    ) -> None:
        """Tick 0 at the fuselage state given, ``command`` (default the hover trim, held to
        the vehicle's limits) settled; a wind field with a time state starts its series
        again."""
        if self.wind is not None and hasattr(self.wind, "rewind"):
            self.wind.rewind()
        requested = self.model.trim_command if command is None else command.as_array()
        c, clipped = held_to_limits(requested, self.vehicle.config)
        self.commands_clipped = int(clipped)
        self._command = c
        self.fleet.set_state(
            0, position_m, quaternion_wxyz, velocity_m_s, angular_velocity_rad_s, command=c
        )
        self.tick = 0

    def set_command(self, command: WingbeatCommand) -> None:
        """The wingbeat command to track (through the full model's command filter), held
        to the vehicle's limits and counted as :meth:`Simulator.set_command` does."""
        self._command, clipped = held_to_limits(command.as_array(), self.vehicle.config)
        self.commands_clipped += clipped
        self.fleet.set_command(self._command)

    def perturb(
        self,
        *,
        mass_factor: float = 1.0,
        inertia_factor: float = 1.0,
        servo_bandwidth_factor: float = 1.0,
        load_gains=None,
    ) -> None:
        """As :meth:`Simulator.perturb <fwavsim.sim.simulator.Simulator.perturb>`: the
        fuselage's mass and inertia scaled (the wings' stay); the servo bandwidth is not in
        the averaged model (its loads are those of the settled wingbeat) and is ignored.
        ``load_gains``: six factors on the fitted wing loads (Fx, Fy, Fz, Mx, My, Mz), the
        model's own fit error as randomisation."""
        del servo_bandwidth_factor  # not modelled: see the docstring
        self.fleet.perturb(
            0,
            self.vehicle.config.fuselage,
            mass_factor=mass_factor,
            inertia_factor=inertia_factor,
            load_gains=load_gains,
        )

    def base_state(self) -> VehicleState:
        """The fuselage state now."""
        p, q, v, w = self.fleet.fuselage()
        return VehicleState(p[0], q[0], v[0], w[0])

    def in_ground_contact(self) -> bool:
        """Whether the fuselage reaches the ground plane (its bounding sphere)."""
        if self.ground_height_m is None:
            return False
        z = self.fleet.states[0, 2]
        return bool(z - self._clearance_m <= self.ground_height_m)

    def contact_object(self) -> str | None:
        """None: the averaged model flies without scene objects."""
        return None

    def _wind_args(self, steps: int, h: float) -> tuple:
        """(wind, fractal) for :meth:`AveragedFleet.run` over ``steps`` RK4 steps of ``h``
        [s] from now: the held wind, or the fractal field and the uniform rest sampled at
        the steps' start times."""
        if self._fractal is None:
            return self._held_wind, None
        field = self._series_field
        if field is None:
            return None, self._fractal
        times = self.time_s + h * np.arange(steps)
        return uniform_series(field, times), self._fractal

    def advance(
        self,
        n_steps: int,
        *,
        record_every: int = 0,
        rec_t: np.ndarray | None = None,
        rec_rows: np.ndarray | None = None,
        rec_start: int = 0,
    ) -> tuple[int, int, int]:
        """``n_steps`` ticks (as :meth:`Simulator.advance
        <fwavsim.sim.simulator.Simulator.advance>`: state rows at the start of each tick
        that is a multiple of ``record_every``; the base state only); returns (ticks run,
        next free state row, 0)."""
        fleet, tps = self.fleet, self.ticks_per_step
        row = rec_start
        done = 0
        record = rec_t is not None and record_every > 0
        while done < n_steps and not self.diverged:
            due = record and self.tick % record_every == 0
            if due and row >= len(rec_t):
                break
            whole = (n_steps - done) // tps
            if (
                not self._callable_wind
                and whole > 0
                and self.tick % tps == 0
                and (not record or (record_every % tps == 0 and due))
            ):
                # Whole RK4 steps in one compiled call, records at their starts.
                stride = record_every // tps if record else 0
                if record:
                    whole = min(whole, (len(rec_t) - row) * stride)
                buf = np.empty((-(-whole // stride) if record else 1, 1, 13))
                fleet.time_s = self.time_s
                k = fleet.run(
                    whole, *self._wind_args(whole, tps * self.dt), record_every=stride,
                    record=buf, max_speed_m_s=MAX_SPEED_M_S,
                )  # fmt: skip
                if record:
                    m = -(-k // stride)
                    rec_rows[row : row + m] = 0.0  # STATE_COLUMNS: the base state first
                    rec_rows[row : row + m, 0:13] = buf[:m, 0]
                    rec_t[row : row + m] = (self.tick + tps * stride * np.arange(m)) * self.dt_us
                    row += m
                self.tick += k * tps
                done += k * tps
                continue
            # One (part) step to the next RK4 step, record tick or the end.
            k = tps - self.tick % tps
            if record:
                k = min(k, record_every - self.tick % record_every)
            k = min(k, n_steps - done)
            fleet.dt_s = k * self.dt
            fleet.time_s = self.time_s
            if self._callable_wind:
                wind = (self.wind.sample(fleet.states[:, 0:3], self.time_s), None)
            else:
                wind = self._wind_args(1, k * self.dt)
            buf = np.empty((1, 1, 13))
            fleet.run(
                1, *wind, record_every=1 if due else 0, record=buf, max_speed_m_s=MAX_SPEED_M_S
            )
            fleet.dt_s = tps * self.dt
            if due:
                rec_rows[row] = 0.0
                rec_rows[row, 0:13] = buf[0, 0]
                rec_t[row] = self.tick * self.dt_us
                row += 1
            self.tick += k
            done += k
        return done, row, 0
