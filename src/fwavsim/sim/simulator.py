"""The :class:`Simulator`: a vehicle in MuJoCo advanced in fixed physics steps, with
blade-element aerodynamics, body drag and wind applied every step.

One step (``Simulator.step``):

1. ``mj_step1``: positions and velocities of the state at ``t``.
2. Wind sampled at every blade-element point, the wing probes and the body (once, if the
   field is spatially uniform).
3. :func:`fwavsim.sim.kernels.pre_step`: aerodynamic forces and torques into
   ``xfrc_applied``; servo commands from the reference kinematics into ``ctrl``.
4. Optionally the state and loads at ``t`` are copied out for logging.
5. ``mj_step2``: actuation, constraint forces, integration to ``t + dt``.

Time is the integer tick count; ``time_s = tick * dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from fwavsim.aero.coefficients import COEFFICIENT_MODELS
from fwavsim.sim import kernels as K
from fwavsim.vehicle.builder import WING_SIDES, VehicleModel
from fwavsim.vehicle.kinematics import (
    SHAPE_SIZE,
    WAVEFORMS,
    WingbeatCommand,
    wing_reference,
)
from fwavsim.wind.base import ConstantWind, WindField

MAX_QVEL = 1e4  # |generalised velocity| beyond which the state counts as diverged


@dataclass(frozen=True)
class VehicleState:
    """Fuselage state, world frame z-up; angular velocity in the body (FLU) frame."""

    position_m: np.ndarray
    quaternion_wxyz: np.ndarray
    velocity_m_s: np.ndarray
    angular_velocity_rad_s: np.ndarray

    @property
    def rotation(self) -> np.ndarray:
        """Body-to-world rotation matrix."""
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, self.quaternion_wxyz)
        return mat.reshape(3, 3)


def nominal_command(vehicle: VehicleModel) -> WingbeatCommand:
    """The vehicle's nominal wingbeat from its configuration."""
    wb = vehicle.config.wingbeat
    return WingbeatCommand(
        frequency_hz=wb.frequency_hz,
        amplitude_rad=math.radians(wb.stroke_amplitude_deg),
        bias_rad=math.radians(wb.stroke_bias_deg),
        split_cycle=wb.split_cycle,
    )


def shape_vector(vehicle: VehicleModel) -> np.ndarray:
    """The kernel's wingbeat shape vector of the vehicle."""
    wb = vehicle.config.wingbeat
    shape = np.zeros(SHAPE_SIZE)
    shape[:] = (
        WAVEFORMS[wb.stroke_waveform],
        wb.stroke_shape,
        math.radians(wb.pitch_amplitude_deg),
        wb.pitch_shape,
        math.radians(wb.rotation_phase_deg),
        math.radians(wb.elevation_amplitude_deg),
        math.radians(wb.elevation_phase_deg),
        wb.elevation_harmonic,
    )
    return shape


class Simulator:
    """Advance a compiled vehicle in fixed steps of ``vehicle.model.opt.timestep``.

    ``wind`` is any :class:`~fwavsim.wind.WindField` (still air by default);
    ``air_density_kg_m3`` is the air density used by all aerodynamic terms.
    """

    def __init__(
        self,
        vehicle: VehicleModel,
        wind: WindField | None = None,
        *,
        air_density_kg_m3: float = 1.225,
        command: WingbeatCommand | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.model = vehicle.model
        self.data = mujoco.MjData(self.model)
        self.wind = wind if wind is not None else ConstantWind()
        self.dt = float(self.model.opt.timestep)
        cfg = vehicle.config
        aero = cfg.aero

        geoms = [vehicle.wings[s] for s in WING_SIDES]
        self._axes = np.ascontiguousarray(np.stack([g.axes for g in geoms]))
        self._cp = np.ascontiguousarray(np.stack([g.cp for g in geoms]))
        self._mid = np.ascontiguousarray(np.stack([g.mid for g in geoms]))
        self._chord = np.ascontiguousarray(np.stack([g.chord for g in geoms]))
        self._area = np.ascontiguousarray(np.stack([g.area for g in geoms]))
        n_points = 2 * self._cp.shape[1] + 1
        self._points = np.zeros((n_points, 3))
        self._wind = np.zeros((n_points, 3))
        self._prev_vn = np.zeros(self._chord.shape)
        fus = vehicle.body_fuselage
        self._ids = np.array(
            [
                fus,
                vehicle.body_wing["left"],
                vehicle.body_wing["right"],
                self.model.body_rootid[fus],
            ],
            dtype=np.int64,
        )

        p = np.zeros(K.P_SIZE)
        p[K.P_AERO : K.P_AERO + 9] = (
            air_density_kg_m3,
            COEFFICIENT_MODELS[aero.model].model_id,
            aero.cl_max,
            aero.cd_min,
            aero.cd_max,
            float(aero.rotational),
            -1.0 if aero.rotational_coefficient is None else aero.rotational_coefficient,
            cfg.wing.pitch_axis_chord_fraction,
            float(aero.added_mass),
        )
        p[K.P_AERO_ON] = float(aero.enabled)
        p[K.P_BODY_DRAG_ON] = float(aero.body_drag)
        p[K.P_FRONTAL_AREA] = cfg.fuselage.frontal_area_m2
        p[K.P_BODY_CD] = cfg.fuselage.drag_coefficient
        p[K.P_DT] = self.dt
        p[K.P_TAU] = cfg.wingbeat.command_time_constant_s
        p[K.P_MAX_QVEL] = MAX_QVEL
        p[K.P_KP : K.P_KP + 6] = vehicle.kp
        p[K.P_KD : K.P_KD + 6] = vehicle.kd
        self._params = p
        self._shape = shape_vector(vehicle)
        self._cmd = np.zeros((3, 8))
        self._state = np.zeros(K.S_SIZE)
        self.channels = np.zeros(K.CH_SIZE)
        self._cycle = np.zeros((2, K.CH_SIZE))

        # MjData views, fetched once: the buffers live as long as ``self.data``.
        d = self.data
        self._views = (
            d.xpos,
            d.xmat,
            d.xipos,
            d.cvel,
            d.subtree_com,
            d.qvel,
            d.ctrl,
            d.xfrc_applied,
        )
        self._xipos_fus = d.xipos[fus]
        self._body_point = np.zeros((1, 3))
        # A field that declares itself constant (same everywhere, always) is sampled once.
        self._wind_constant = bool(getattr(self.wind, "constant", False))
        if self._wind_constant:
            self._wind[:] = self.wind.sample(self._body_point, 0.0)[0]
        self._kernel_args = (
            *self._views, self._ids, self._axes, self._cp, self._mid, self._chord,
            self._area, self._wind, self._params, self._shape, self._cmd, self._state,
            self._prev_vn, self.channels, self._cycle,
        )  # fmt: skip
        self.tick = 0
        self.reset(command=command)

    # ------------------------------------------------------------------ state
    def reset(
        self,
        *,
        command: WingbeatCommand | None = None,
        position_m=None,
        quaternion_wxyz=None,
        velocity_m_s=None,
        angular_velocity_rad_s=None,
    ) -> None:
        """Reset to tick 0 with the wings on their reference kinematics at phase 0.

        Base state arguments apply to a free-flying vehicle; ``None`` keeps the model's
        initial pose and zero velocity.
        """
        mujoco.mj_resetData(self.model, self.data)
        if command is None:
            command = nominal_command(self.vehicle)
        self._cmd[:] = 0.0
        self._cmd[0] = command.as_array()
        self._cmd[2] = command.as_array()
        self._state[:] = 0.0
        self._cycle[:] = 0.0
        self._prev_vn[:] = 0.0
        self.tick = 0
        if not self.vehicle.fixed_base:
            if position_m is not None:
                self.data.qpos[0:3] = position_m
            if quaternion_wxyz is not None:
                self.data.qpos[3:7] = np.asarray(quaternion_wxyz) / np.linalg.norm(quaternion_wxyz)
            if velocity_m_s is not None:
                self.data.qvel[0:3] = velocity_m_s
            if angular_velocity_rad_s is not None:
                self.data.qvel[3:6] = angular_velocity_rad_s
        q = np.empty(3)
        qd = np.empty(3)
        for w in range(2):
            wing_reference(0.0, self._cmd[0], self._cmd[1], self._shape, 1.0 - 2.0 * w, q, qd)
            self.data.qpos[self.vehicle.joint_qpos[3 * w : 3 * w + 3]] = q
            self.data.qvel[self.vehicle.joint_dof[3 * w : 3 * w + 3]] = qd
        mujoco.mj_forward(self.model, self.data)

    @property
    def time_s(self) -> float:
        return self.tick * self.dt

    @property
    def command(self) -> WingbeatCommand:
        """The target wingbeat command (the applied one follows it smoothly)."""
        return WingbeatCommand.from_array(self._cmd[2])

    def set_command(self, command: WingbeatCommand) -> None:
        """Set the target wingbeat; phase, joint angles and rates stay continuous."""
        self._cmd[2] = command.as_array()

    @property
    def applied_command(self) -> np.ndarray:
        """The filtered command now driving the wings (layout ``CMD_*``)."""
        return self._cmd[0].copy()

    @property
    def phase_rad(self) -> float:
        return float(self._state[K.S_PHASE])

    @property
    def diverged(self) -> bool:
        return bool(self._state[K.S_DIVERGED])

    def pop_cycle(self) -> tuple[float, float, np.ndarray] | None:
        """(start [s], end [s], mean channels) of a wingbeat completed since the last call."""
        if self._state[K.S_CYCLE_DONE] < 0.5:
            return None
        self._state[K.S_CYCLE_DONE] = 0.0
        return (
            float(self._state[K.S_DONE_START]),
            float(self._state[K.S_DONE_END]),
            self._cycle[1].copy(),
        )

    def base_state(self) -> VehicleState:
        """The fuselage state now (after the last completed step)."""
        d = self.data
        if self.vehicle.fixed_base:
            fus = self.vehicle.body_fuselage
            return VehicleState(d.xpos[fus].copy(), d.xquat[fus].copy(), np.zeros(3), np.zeros(3))
        return VehicleState(
            d.qpos[0:3].copy(), d.qpos[3:7].copy(), d.qvel[0:3].copy(), d.qvel[3:6].copy()
        )

    def wing_angles(self) -> np.ndarray:
        """Simulated joint angles (l phi, theta, psi, r phi, theta, psi) [rad] in [-pi, pi]."""
        q = self.data.qpos[self.vehicle.joint_qpos]
        return (q + np.pi) % (2.0 * np.pi) - np.pi

    def in_ground_contact(self) -> bool:
        """Whether any contact touches the vehicle."""
        return self.data.ncon > 0

    # ------------------------------------------------------------------ stepping
    def _sample_wind(self) -> None:
        t = self.time_s
        if self.wind.uniform:
            self._body_point[0] = self._xipos_fus
            self._wind[:] = self.wind.sample(self._body_point, t)[0]
        else:
            K.strip_points(
                self.data.xpos, self.data.xmat, self.data.xipos, self._ids, self._cp, self._points
            )
            self._wind[:] = self.wind.sample(self._points, t)

    def step(self, record: np.ndarray | None = None) -> None:
        """Advance one physics step. If ``record`` is given, the state and loads at the
        step's start time are written into it (layout of :mod:`fwavsim.io.records`)."""
        m, d = self.model, self.data
        mujoco.mj_step1(m, d)
        if not self._wind_constant:
            self._sample_wind()
        self._state[K.S_TIME] = self.tick * self.dt
        K.pre_step(*self._kernel_args)
        if record is not None:
            self._fill_record(record)
        mujoco.mj_step2(m, d)
        self.tick += 1

    def _fill_record(self, row: np.ndarray) -> None:
        from fwavsim.sim.records import fill_state_row

        fill_state_row(self, row)

    def run(self, n_steps: int) -> None:
        """Advance ``n_steps`` physics steps without recording."""
        for _ in range(n_steps):
            self.step()
