"""The :class:`Simulator`: a vehicle in MuJoCo advanced in fixed physics steps, with
blade-element aerodynamics, body drag and wind applied every step.

One step:

1. ``mj_step1``: positions and velocities of the state at ``t``.
2. Wind at every blade-element point, the wing probes and the body: a constant field is
   sampled once per episode, a spatially uniform one once per step, any other at every
   point every step.
3. :func:`fwavsim.sim.kernels.pre_step`: aerodynamic forces and torques into
   ``xfrc_applied``; servo commands from the reference kinematics into ``ctrl``.
4. Optionally the state and loads at ``t`` are written as a state row.
5. ``mj_step2``: actuation, constraint forces, integration to ``t + dt``.

:meth:`Simulator.advance` runs any number of such steps in compiled code
(:func:`fwavsim.sim.kernels.advance`, MuJoCo called through its C API) when the wind is
constant, fractal noise (sampled by the same numba kernel its ``sample`` uses) or
spatially uniform (sampled ahead over the steps' times, ``sample_times`` if the field has
it); otherwise Python samples the field between steps 1 and 3 of each step.

Time is the integer tick count; ``time_s = tick * dt``; ``dt`` is a whole number of
microseconds so that file timestamps ``t_us = tick * dt_us`` are exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from fwavsim.aero import blade_element as B
from fwavsim.aero.coefficients import COEFFICIENT_MODELS
from fwavsim.sim import kernels as K
from fwavsim.sim.mjcall import MJ_STEP1, MJ_STEP2
from fwavsim.sim.records import CYCLE_CHANNELS, CYCLE_COLUMNS, STATE_CHANNELS, STATE_COLUMNS
from fwavsim.vehicle.builder import WING_SIDES, VehicleModel
from fwavsim.vehicle.kinematics import (
    SHAPE_SIZE,
    WAVEFORMS,
    WingbeatCommand,
    held_to_limits,
    wing_references,
)
from fwavsim.wind.base import ConstantWind, WindField, turbulence_sigma, uniform_series
from fwavsim.wind.fractal import FractalNoiseWind
from fwavsim.wind.gust import SumWind

MAX_QVEL = 1e4  # |generalised velocity| beyond which the state counts as diverged
# The added-mass loads are applied explicitly (from the last steps' impulse), which is
# stable while the air's added inertia is below the wing's own; refused above this share.
MAX_ADDED_INERTIA_RATIO = 0.8
MOVER_STEPS = 20  # moving scene objects are re-posed at least this often [steps]
# Where a spatially varying wind is sampled (see kernels.spread_wind).
WIND_SAMPLING = {"strips": 0, "centre_of_pressure": 1, "span_quadratic": 2}


AUTO_QUADRATIC_SCALES = 1.5  # smallest fractal scale / wing length for "auto" quadratic


def split_compiled_wind(wind: WindField) -> tuple[FractalNoiseWind | None, WindField | None]:
    """(fractal part, uniform rest) of a field the compiled step loop can sample: a fractal
    field alone (rest None) or a :class:`SumWind` of one fractal field and uniform fields
    (their sum as the rest); (None, None) for any other field."""
    if isinstance(wind, FractalNoiseWind):
        return wind, None
    if isinstance(wind, SumWind):
        fractal = [f for f in wind.fields if isinstance(f, FractalNoiseWind)]
        rest = [f for f in wind.fields if not isinstance(f, FractalNoiseWind)]
        if len(fractal) == 1 and rest and all(f.uniform for f in rest):
            return fractal[0], SumWind(rest)
    return None, None


def auto_wind_sampling(wind: WindField, wing_length_m: float) -> str:
    """The scheme ``wind_sampling="auto"`` uses for ``wind`` on wings of ``wing_length_m``:
    ``"span_quadratic"`` where the only spatially varying part is a fractal field whose
    smallest scale is at least :data:`AUTO_QUADRATIC_SCALES` wing lengths."""
    fractal, _ = split_compiled_wind(wind)
    fine = fractal is not None and (fractal.scales_m.min() >= AUTO_QUADRATIC_SCALES * wing_length_m)
    return "span_quadratic" if fine else "strips"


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


@dataclass(frozen=True)
class WingLoads:
    """Aerodynamic outputs of one wing at a step (world frame, SI units)."""

    lift_n: np.ndarray
    drag_n: np.ndarray
    rotational_n: np.ndarray
    added_mass_n: np.ndarray
    force_n: np.ndarray
    torque_nm: np.ndarray  # about the wing's centre of mass
    added_mass_torque_nm: np.ndarray  # added-mass moment about the wing's hinge
    power_w: float  # aerodynamic power: the rate of work of the wing on the air
    signed_lift_n: float  # lift projected on the body z axis
    angle_of_attack_rad: float  # at the centre of pressure (radius R r2_hat)
    airspeed_m_s: float  # normal to the span, there
    wind_m_s: np.ndarray  # local wind at the centre of pressure


@dataclass(frozen=True)
class Loads:
    """What the simulator computed for the last step (world frame, SI units)."""

    left: WingLoads
    right: WingLoads
    body_drag_n: np.ndarray
    force_n: np.ndarray  # total aerodynamic force on the vehicle
    torque_nm: np.ndarray  # total aerodynamic torque about the vehicle CoM
    wind_body_m_s: np.ndarray
    reference_angles_rad: np.ndarray  # l phi, theta, psi, r phi, theta, psi
    joint_power_w: np.ndarray  # servo power per joint, same order (0: passive joint)


def _wing_loads(ch: np.ndarray, w: int) -> WingLoads:
    o = w * B.WING_OUT_SIZE
    return WingLoads(
        lift_n=ch[o + B.OUT_LIFT : o + B.OUT_LIFT + 3].copy(),
        drag_n=ch[o + B.OUT_DRAG : o + B.OUT_DRAG + 3].copy(),
        rotational_n=ch[o + B.OUT_ROT : o + B.OUT_ROT + 3].copy(),
        added_mass_n=ch[o + B.OUT_ADDED_MASS : o + B.OUT_ADDED_MASS + 3].copy(),
        force_n=ch[o + B.OUT_FORCE : o + B.OUT_FORCE + 3].copy(),
        torque_nm=ch[o + B.OUT_TORQUE : o + B.OUT_TORQUE + 3].copy(),
        added_mass_torque_nm=ch[o + B.OUT_AM_TORQUE : o + B.OUT_AM_TORQUE + 3].copy(),
        power_w=float(ch[o + B.OUT_POWER]),
        signed_lift_n=float(ch[K.CH_SIGNED_LIFT + w]),
        angle_of_attack_rad=float(ch[o + B.OUT_AOA]),
        airspeed_m_s=float(ch[o + B.OUT_AIRSPEED]),
        wind_m_s=ch[K.CH_WIND + 3 * w : K.CH_WIND + 3 * w + 3].copy(),
    )


def _check_buffer(kind: str, t: np.ndarray, rows, n_columns: int, start: int) -> None:
    ok = (
        isinstance(t, np.ndarray)
        and t.dtype == np.int64
        and t.ndim == 1
        and t.flags.c_contiguous
        and isinstance(rows, np.ndarray)
        and rows.dtype == np.float64
        and rows.shape == (t.size, n_columns)
        and rows.flags.c_contiguous
        and 0 <= start <= t.size
    )
    if not ok:
        raise ValueError(
            f"{kind} buffer: need int64 t of shape (n,), C-contiguous float64 rows of shape "
            f"(n, {n_columns}) and 0 <= start <= n; got t {getattr(t, 'dtype', type(t))} "
            f"{getattr(t, 'shape', '')}, rows {getattr(rows, 'dtype', type(rows))} "
            f"{getattr(rows, 'shape', '')}, start {start}"
        )


def added_inertia_ratios(vehicle: VehicleModel, air_density_kg_m3: float) -> dict[str, float]:
    """The air's added inertia over the wing's own, about the stroke axis (the normal added
    mass ``rho pi/4 c^2 dr`` at radius r, the wing at rest, its normal horizontal) and
    about the pitch axis (``rho pi c^4 dr (1/128 + (1/2 - x0)^2/4)``), per strip summed."""
    strips = vehicle.strips
    x0 = vehicle.config.wing.pitch_axis_chord_fraction
    rho = air_density_kg_m3
    c, area, r = strips.chord, strips.area, strips.r
    stroke = float(np.sum(rho * math.pi / 4 * c * area * r**2))
    pitch = float(np.sum(rho * math.pi * c**3 * area * (1 / 128 + (0.5 - x0) ** 2 / 4)))
    inertia = vehicle.joint_inertia
    return {"stroke": stroke / inertia[0], "pitch": pitch / inertia[2]}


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

    ``wind`` is any :class:`~fwavsim.wind.WindField` (still air by default), sampled at
    every blade element (``wind_sampling="strips"``), once per wing at its centre of
    pressure (``"centre_of_pressure"``; the wing's strips share that wind), or at each
    wing's first strip, probe and last strip with the others interpolated quadratically in
    radius (``"span_quadratic"``), and always at the body; ``"auto"`` picks
    ``"span_quadratic"`` for a fractal field whose smallest scale is at least
    :data:`AUTO_QUADRATIC_SCALES` wing lengths (its error is then < 0.5 % of the weight,
    docs/wind.md), else ``"strips"``; :attr:`wind_sampling` is the scheme in use;
    ``imu`` accumulates the IMU truth at the ``imu`` site every step (:meth:`read_imu`);
    ``air_density_kg_m3`` is the air density used by all aerodynamic terms.
    """

    def __init__(
        self,
        vehicle: VehicleModel,
        wind: WindField | None = None,
        *,
        air_density_kg_m3: float = 1.225,
        command: WingbeatCommand | None = None,
        wind_sampling: str = "auto",
        imu: bool = False,
    ) -> None:
        if wind_sampling != "auto" and wind_sampling not in WIND_SAMPLING:
            allowed = ["auto", *WIND_SAMPLING]
            raise ValueError(f"wind_sampling {wind_sampling!r}; allowed: {allowed}")
        self.vehicle = vehicle
        self.model = vehicle.model
        self.data = mujoco.MjData(self.model)
        self.wind = wind if wind is not None else ConstantWind()
        if wind_sampling == "auto":
            wind_sampling = auto_wind_sampling(self.wind, vehicle.config.wing.length_m)
        self.wind_sampling = wind_sampling
        self.dt = float(self.model.opt.timestep)
        self.dt_us = round(self.dt * 1e6)
        if self.dt_us < 1 or abs(self.dt * 1e6 - self.dt_us) > 1e-6:
            raise ValueError(f"timestep {self.dt} s is not a whole number of microseconds")
        cfg = vehicle.config
        aero = cfg.aero
        if aero.enabled and aero.added_mass:
            for axis, ratio in added_inertia_ratios(vehicle, air_density_kg_m3).items():
                if ratio > MAX_ADDED_INERTIA_RATIO:
                    raise ValueError(
                        f"vehicle.wing: the air's added inertia about the {axis} axis is "
                        f"{ratio:.2f} of the wing's own; the added-mass loads are applied one "
                        "step late, stable only below 1, and ratios above "
                        f"{MAX_ADDED_INERTIA_RATIO} are refused: raise wing.mass_kg, "
                        "or set aero.added_mass = false"
                    )

        geoms = [vehicle.wings[s] for s in WING_SIDES]
        self._axes = np.ascontiguousarray(np.stack([g.axes for g in geoms]))
        self._cp = np.ascontiguousarray(np.stack([g.cp for g in geoms]))
        self._mid = np.ascontiguousarray(np.stack([g.mid for g in geoms]))
        self._chord = np.ascontiguousarray(np.stack([g.chord for g in geoms]))
        self._area = np.ascontiguousarray(np.stack([g.area for g in geoms]))
        n_points = 2 * self._cp.shape[1] + 1
        self._points = np.zeros((n_points, 3))
        self._wind = np.zeros((n_points, 3))
        self._prev_am = np.zeros((2, B.history_size(self._chord.shape[1])))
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
            B.ADDED_MASS_MODELS[aero.added_mass_model] if aero.added_mass else B.AM_OFF,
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
        p[K.P_MAX_TORQUE] = cfg.servo.max_torque_nm or 0.0
        p[K.P_PITCH_REST] = math.radians(cfg.joints.pitch_rest_deg)
        self._joints = np.ascontiguousarray(
            np.stack([vehicle.joint_qpos, vehicle.joint_dof, vehicle.joint_actuator]),
            dtype=np.int64,
        )
        self._params = p
        # Each wing's strip table (constants for the vectorised strip loops, and scratch).
        self._tables = np.zeros((2, B.strip_table_size(self._chord.shape[1])))
        for w in range(2):
            B.fill_strip_table(
                self._axes[w],
                self._cp[w],
                self._mid[w],
                self._chord[w],
                self._area[w],
                air_density_kg_m3,
                self._tables[w],
            )
        self._shape = shape_vector(vehicle)
        self._cmd = np.zeros((3, 8))
        self._state = np.zeros(K.S_SIZE)
        self.channels = np.zeros(K.CH_SIZE)
        self._cycle = np.zeros((2, K.CH_SIZE))

        # MjData views, fetched once: the buffers live as long as ``self.data``.
        d = self.data
        self._body_point = np.zeros((1, 3))
        # A field that declares itself constant (same everywhere, always) is sampled once.
        self._wind_constant = bool(getattr(self.wind, "constant", False))
        if self._wind_constant:
            self._wind[:] = self.wind.sample(self._body_point, 0.0)[0]
        self._iargs = np.zeros(K.I_SIZE, dtype=np.int64)
        self._iargs[K.I_FREE_BASE] = 0 if vehicle.fixed_base else 1
        self._iargs[K.I_DT_US] = self.dt_us
        self._iout = np.zeros(3, dtype=np.int64)
        self._checked: list[tuple | None] = [None, None]  # the buffers last checked
        # A fractal field, alone or summed with uniform fields, is sampled inside the
        # compiled step loop (no Python per step); the uniform parts are sampled ahead.
        fractal, self._series_field = split_compiled_wind(self.wind)
        self._wind_compiled = fractal is not None
        if self._wind_compiled:
            wind_arrays = fractal.kernel_arrays()
            self._iargs[K.I_WIND_KIND] = 1 if self._series_field is None else 3
        else:
            wind_arrays = (
                np.zeros((3, 512), np.uint8),
                np.zeros((3, 512, 3), np.float64),
                np.zeros(0),
                np.zeros(0),
                np.zeros((0, 3)),
                np.zeros((0, 3)),
                np.zeros(K.W_SIZE),
            )
        self._iargs[K.I_WIND_CP] = WIND_SAMPLING[wind_sampling]
        m = self._cp.shape[1]
        self._sample_rows = np.array(
            [j for j in range(2 * m + 1) if K.sampled_rows(m, WIND_SAMPLING[wind_sampling], j)]
        )
        self._no_t = np.zeros(0, dtype=np.int64)
        self._no_rows = np.zeros((0, 1))
        # IMU truth at the "imu" site, accumulated every step if asked for (read_imu).
        self._iargs[K.I_IMU] = 1 if imu else 0
        site = self.model.site("imu")
        self._imu_cfg = np.zeros(K.IMUC_SIZE)
        self._imu_cfg[K.IMUC_POS : K.IMUC_POS + 3] = site.pos
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, site.quat)
        self._imu_cfg[K.IMUC_ROT : K.IMUC_ROT + 9] = rot
        self._imu_cfg[K.IMUC_GRAVITY : K.IMUC_GRAVITY + 3] = self.model.opt.gravity
        self._imu = np.zeros(K.IMU_SIZE)
        self._prof = np.zeros(K.PR_SIZE, dtype=np.int64)
        # A uniform, time-varying field is sampled once per advance() over the coming steps.
        if self.wind.uniform and not self._wind_constant:
            self._series_field = self.wind
            self._iargs[K.I_WIND_KIND] = 2
        self._wind_series = self._series_field is not None
        # The kernel's long-lived arrays, by address (kernels.address_table): every one is
        # held here and only ever written in place.
        names = ("wperm", "wgrad", "wscales", "wamps", "wdrift", "woffsets", "wpar")
        self._kernel_arrays = {
            "xpos": d.xpos,
            "xmat": d.xmat,
            "xipos": d.xipos,
            "xquat": d.xquat,
            "cvel": d.cvel,
            "subtree_com": d.subtree_com,
            "qpos": d.qpos,
            "qvel": d.qvel,
            "ctrl": d.ctrl,
            "xfrc": d.xfrc_applied,
            "ids": self._ids,
            "joints": self._joints,
            "axes": self._axes,
            "cp": self._cp,
            "tables": self._tables,
            "wind": self._wind,
            "params": self._params,
            "shape": self._shape,
            "cmd": self._cmd,
            "state": self._state,
            "prev_am": self._prev_am,
            "ch": self.channels,
            "cycle": self._cycle,
            "state_channels": STATE_CHANNELS.astype(np.int64),
            "cycle_channels": CYCLE_CHANNELS.astype(np.int64),
            "wpoints": self._points,
            **dict(zip(names, wind_arrays)),
            "imu_cfg": self._imu_cfg,
            "imu": self._imu,
            "prof": self._prof,
        }
        self._head = (
            MJ_STEP1,
            MJ_STEP2,
            self.model._address,
            d._address,
            self._iargs,
            self._iout,
            *K.address_table(self._kernel_arrays),
        )
        self._movers = vehicle.scene is not None and bool(vehicle.scene.scene.dynamic)
        self._no_series = np.zeros((0, 3))
        self._series = self._no_series  # sampled ahead, rows for ticks from _series_tick
        self._series_tick = 0
        self.tick = 0
        self.commands_clipped = 0  # commands held to the vehicle's limits since the reset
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
        """Reset to tick 0 with the wings on their reference kinematics at phase 0; a wind
        field with a time state (``rewind()``, e.g. Dryden) starts its series again. The
        command is held to the vehicle's limits as in :meth:`set_command`, and
        :attr:`commands_clipped` starts again from it.

        Base state arguments apply to a free-flying vehicle; ``None`` keeps the model's
        initial pose and zero velocity.
        """
        mujoco.mj_resetData(self.model, self.data)
        if hasattr(self.wind, "rewind"):
            self.wind.rewind()
        self._series, self._series_tick = self._no_series, 0
        if command is None:
            command = nominal_command(self.vehicle)
        limited, clipped = held_to_limits(command.as_array(), self.vehicle.config)
        self.commands_clipped = int(clipped)
        self._cmd[:] = 0.0
        self._cmd[0] = limited
        self._cmd[2] = limited
        self._state[:] = 0.0
        self._cycle[:] = 0.0
        self._prev_am[:] = 0.0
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
        q = np.empty(6)  # left wing's (phi, theta, psi), then the right's
        qd = np.empty(6)
        wing_references(0.0, self._cmd[0], self._cmd[1], self._shape, q, qd)
        for w in range(2):
            if self.vehicle.joint_actuator[3 * w + 2] < 0:  # passive pitch: at rest
                q[3 * w + 2], qd[3 * w + 2] = self._params[K.P_PITCH_REST], 0.0
        self.data.qpos[self.vehicle.joint_qpos[:6]] = q
        self.data.qvel[self.vehicle.joint_dof[:6]] = qd
        mujoco.mj_forward(self.model, self.data)
        d = self.data
        K.imu_start(
            d.qpos,
            d.qvel,
            d.xmat,
            self.vehicle.body_fuselage,
            not self.vehicle.fixed_base,
            self._imu_cfg,
            self._imu,
        )

    def perturb(
        self,
        *,
        mass_factor: float = 1.0,
        inertia_factor: float = 1.0,
        servo_bandwidth_factor: float = 1.0,
    ) -> None:
        """Scale the fuselage's mass and rotational inertia and the wing servos' bandwidth
        (their stiffness by the factor squared, damping by the factor) in this simulator's
        model, for domain randomisation: the vehicle config keeps its nominal values. The
        model's derived constants and the current state's quantities are recomputed."""
        m, fus = self.model, self.vehicle.body_fuselage
        m.body_mass[fus] *= mass_factor
        m.body_inertia[fus] *= inertia_factor
        kp = self.vehicle.kp * servo_bandwidth_factor**2
        kd = self.vehicle.kd * servo_bandwidth_factor
        for j, a in enumerate(self.vehicle.joint_actuator):
            if a >= 0:
                m.actuator_biasprm[a, 1], m.actuator_biasprm[a, 2] = -kp[j], -kd[j]
        self._params[K.P_KP : K.P_KP + 6] = kp
        self._params[K.P_KD : K.P_KD + 6] = kd
        if mass_factor == inertia_factor == 1.0:
            return  # the model's constants stand (mj_setConst would re-derive them anew)
        d = self.data
        qpos, qvel = d.qpos.copy(), d.qvel.copy()  # mj_setConst works at qpos0 in d
        mujoco.mj_setConst(m, d)
        d.qpos[:], d.qvel[:] = qpos, qvel
        mujoco.mj_forward(m, d)

    @property
    def time_s(self) -> float:
        return self.tick * self.dt

    @property
    def command(self) -> WingbeatCommand:
        """The target wingbeat command (the applied one follows it smoothly)."""
        return WingbeatCommand.from_array(self._cmd[2])

    def set_command(self, command: WingbeatCommand) -> None:
        """Set the target wingbeat; phase, joint angles and rates stay continuous. The
        vehicle enforces its limits (:func:`~fwavsim.vehicle.kinematics.vehicle_limits`:
        the frequency at most the band's top, each wing's stroke and pitch within its
        joint's range, each wing's split cycle in 0.3-0.7): a command beyond them is
        clipped to them and counted in :attr:`commands_clipped`; a non-finite one raises
        ValueError."""
        self._cmd[2], clipped = held_to_limits(command.as_array(), self.vehicle.config)
        self.commands_clipped += clipped

    @property
    def applied_command(self) -> np.ndarray:
        """The filtered command now driving the wings (layout ``CMD_*``)."""
        return self._cmd[0].copy()

    @property
    def phase_rad(self) -> float:
        """Wingbeat phase [rad] in [0, 2 pi) of the next step (0 = start of the downstroke)."""
        return float(self._state[K.S_PHASE])

    def loads(self) -> Loads:
        """Aerodynamic loads, angles of attack and local winds of the last step."""
        ch = self.channels
        return Loads(
            left=_wing_loads(ch, 0),
            right=_wing_loads(ch, 1),
            body_drag_n=ch[K.CH_BODY_DRAG : K.CH_BODY_DRAG + 3].copy(),
            force_n=ch[K.CH_AERO_FORCE : K.CH_AERO_FORCE + 3].copy(),
            torque_nm=ch[K.CH_AERO_TORQUE : K.CH_AERO_TORQUE + 3].copy(),
            wind_body_m_s=ch[K.CH_WIND + 6 : K.CH_WIND + 9].copy(),
            reference_angles_rad=ch[K.CH_QREF : K.CH_QREF + 6].copy(),
            joint_power_w=ch[K.CH_JOINT_POWER : K.CH_JOINT_POWER + 6].copy(),
        )

    @property
    def turbulence_intensity_m_s(self) -> float:
        """Turbulence intensity of the wind around the vehicle [m/s] (std of one component;
        the fields are homogeneous, so the local value is the field's)."""
        return turbulence_sigma(self.wind)

    def read_imu(self, average: bool = True) -> np.ndarray:
        """True IMU output at the ``imu`` site over the physics steps since the last read,
        IMU frame: specific force [m/s^2] then angular rate [rad/s] (6,), their mean
        (``average``: the integrate-and-dump filter of a MEMS part's decimation; the force
        is then the delta-velocity over the window / its length) or the last step's
        values (:func:`fwavsim.sim.kernels.imu_accumulate`). Clears the window."""
        if self._iargs[K.I_IMU] != 1:
            raise RuntimeError("IMU truth is off: create the Simulator with imu=True")
        imu = self._imu
        count = imu[K.IMU_COUNT]
        if count == 0:
            raise RuntimeError("no physics step since the last IMU read")
        window = imu[K.IMU_SUM : K.IMU_SUM + 6] / count
        out = window if average else imu[K.IMU_LAST : K.IMU_LAST + 6].copy()
        imu[: K.IMU_V] = 0.0
        return out

    @property
    def diverged(self) -> bool:
        return bool(self._state[K.S_DIVERGED])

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
        """Whether any contact touches the vehicle (scene objects touch only the vehicle)."""
        return self.data.ncon > 0

    def contact_object(self) -> str | None:
        """The name of a scene object in contact with the vehicle, or None."""
        scene = self.vehicle.scene
        if scene is None:
            return None
        for c in self.data.contact[: self.data.ncon]:
            for g in c.geom:
                inst = scene.geom_instance[g]
                if inst > 0:
                    return scene.scene.objects[inst - 1].name
        return None

    # ------------------------------------------------------------------ stepping
    def _uniform_series(self, n_steps: int) -> np.ndarray:
        """Wind [m/s] of a spatially uniform field at the next ``n_steps`` step times.

        Rows sampled ahead but not used (an advance that stopped early) are kept for the
        next call: a time-series field cannot be sampled at earlier times again.
        """
        have = self._series[self.tick - self._series_tick :]
        if len(have) < n_steps:
            times = (self.tick + len(have) + np.arange(n_steps - len(have))) * self.dt
            have = np.vstack([have, uniform_series(self._series_field, times)])
        self._series, self._series_tick = have, self.tick
        return np.ascontiguousarray(have[:n_steps])

    def _sample_wind(self) -> None:
        """Sample a spatially varying field from Python (fields without a compiled path)."""
        t = self.time_s
        K.strip_points(
            self.data.xpos, self.data.xmat, self.data.xipos, self._ids, self._cp, self._points
        )
        if self.wind_sampling == "strips":
            self._wind[:] = self.wind.sample(self._points, t)
        else:
            rows = self._sample_rows
            self._wind[rows] = self.wind.sample(self._points[rows], t)
            K.spread_wind(self._wind, self._cp, self._axes, WIND_SAMPLING[self.wind_sampling])

    def step(self) -> None:
        """Advance one physics step."""
        self.advance(1)

    def advance(
        self,
        n_steps: int,
        *,
        record_every: int = 0,
        rec_t: np.ndarray | None = None,
        rec_rows: np.ndarray | None = None,
        rec_start: int = 0,
        cyc_t: np.ndarray | None = None,
        cyc_rows: np.ndarray | None = None,
        cyc_start: int = 0,
    ) -> tuple[int, int, int]:
        """Advance up to ``n_steps`` physics steps (fewer if the state diverged or a
        buffer filled up; nothing recorded is ever dropped).

        State rows (:data:`fwavsim.sim.records.STATE_COLUMNS`, the state at each recorded
        step's start) go to ``rec_t``/``rec_rows`` from ``rec_start`` at ticks that are
        multiples of ``record_every``; completed wingbeats
        (:data:`~fwavsim.sim.records.CYCLE_COLUMNS`) to ``cyc_t``/``cyc_rows`` from
        ``cyc_start``. Without a cycle buffer, completed wingbeats are not kept.
        Returns (steps run, next free state row, next free cycle row).

        Moving scene objects are posed from their paths every :data:`MOVER_STEPS` steps
        at most (a long call is split).
        """
        if self._movers and n_steps > MOVER_STEPS:
            done, r, c = 0, rec_start, cyc_start
            while done < n_steps:
                n = min(MOVER_STEPS, n_steps - done)
                k, r, c = self.advance(
                    n,
                    record_every=record_every,
                    rec_t=rec_t,
                    rec_rows=rec_rows,
                    rec_start=r,
                    cyc_t=cyc_t,
                    cyc_rows=cyc_rows,
                    cyc_start=c,
                )
                done += k
                if k < n:  # a buffer is full or the state diverged
                    break
            return done, r, c
        # Compiled code has no bounds checks: the buffers are checked here.
        rec = (self._no_t, self._no_rows) if rec_t is None else (rec_t, rec_rows)
        cyc = (self._no_t, self._no_rows) if cyc_t is None else (cyc_t, cyc_rows)
        if rec_t is not None:
            self._check(0, "state", rec_t, rec_rows, len(STATE_COLUMNS), rec_start)
        if cyc_t is not None:
            self._check(1, "cycle", cyc_t, cyc_rows, len(CYCLE_COLUMNS), cyc_start)
        if self._movers:  # kinematic scene objects: their pose at the call's start time
            self.vehicle.scene.move(self.data, self.time_s)
        ia = self._iargs
        ia[K.I_RECORD_EVERY] = record_every if rec_t is not None else 0
        ia[K.I_REC_START] = rec_start
        ia[K.I_CYC_START] = cyc_start
        if self._wind_constant or self._wind_compiled or self._wind_series:
            ia[K.I_STEPS] = n_steps
            ia[K.I_TICK0] = self.tick
            ia[K.I_SKIP_STEP1] = 0
            series = self._uniform_series(n_steps) if self._wind_series else self._no_series
            K.advance(*self._head, *rec, *cyc, series)
            done, r, c = self._iout.tolist()
            self.tick += done
            return done, r, c
        done, r, c = 0, rec_start, cyc_start
        ia[K.I_STEPS] = 1
        ia[K.I_SKIP_STEP1] = 1
        for _ in range(n_steps):
            mujoco.mj_step1(self.model, self.data)  # idempotent if the kernel declines
            self._sample_wind()
            ia[K.I_TICK0] = self.tick
            K.advance(*self._head, *rec, *cyc, self._no_series)
            k, r, c = self._iout.tolist()
            ia[K.I_REC_START], ia[K.I_CYC_START] = r, c
            if k == 0:  # a buffer is full
                break
            self.tick += 1
            done += 1
            if self.diverged:
                break
        return done, r, c

    def _check(self, slot: int, kind: str, t, rows, n_columns: int, start: int) -> None:
        """:func:`_check_buffer`, once per buffer: a buffer seen in the last call with the
        same shapes and strides needs only its start checked (~0.1 us, not 1.7)."""
        seen = self._checked[slot]
        if (
            seen is None
            or seen[0] is not t
            or seen[1] is not rows
            or seen[2] != (t.shape, rows.shape, t.strides, rows.strides)
        ):
            _check_buffer(kind, t, rows, n_columns, start)
            self._checked[slot] = (t, rows, (t.shape, rows.shape, t.strides, rows.strides))
        elif not 0 <= start <= t.size:
            _check_buffer(kind, t, rows, n_columns, start)

    def profile(self, on: bool = True) -> None:
        """Start (counters zeroed) or stop timing the parts of each compiled step;
        :meth:`profile_cycles` reads them. The timing adds ~10 cycle-counter reads a step."""
        self._prof[:] = 0
        self._iargs[K.I_PROFILE] = 1 if on else 0

    def profile_cycles(self) -> tuple[dict[str, int], int]:
        """CPU cycles per part (:data:`fwavsim.sim.kernels.PROFILE_PARTS`) summed over the
        steps profiled since :meth:`profile`, and the number of those steps."""
        parts = dict(zip(K.PROFILE_PARTS, (int(v) for v in self._prof[: K.PR_STEPS])))
        return parts, int(self._prof[K.PR_STEPS])

    def run(self, n_steps: int) -> None:
        """Advance ``n_steps`` physics steps without recording."""
        self.advance(n_steps)
