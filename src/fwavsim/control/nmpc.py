"""Nonlinear MPC on a cycle-averaged rigid-body model, solved by real-time iteration,
offset-free and scheduled on the airspeed.

Model (:class:`CycleAveragedModel`): the 12-state rigid body ``x = (p, v, eta, w)``,
position and velocity in the world (z-up), ZYX Euler angles ``eta = (roll, pitch, yaw)``
and body (FLU) rates ``w``, driven by cycle-mean loads. The inputs ``u`` are the wingbeat
channels as deviations from the current trim wingbeat: amplitude, differential amplitude,
bias [rad] and differential split-cycle [-]. With the parameters ``P`` (held over the
horizon, set each update) the body-frame force and moment are::

    F = (dFx_dbias u3, 0, T0 + dT_dA u1) + A_v R^T (v - v0)
    M = (dMx u2, dMy u3, dMz u4) + B_v R^T (v - v0) + C_w w + d_M

and ``m dv/dt = R F + f_ext - m g z``, ``I dw/dt = M - w x I w``. ``P`` holds the trim's
collective ``T0`` and control derivatives, the external force ``f_ext`` [N] (world), the
disturbance moment ``d_M`` [N m] (body) and the velocity ``v0`` [m/s] about which the
airspeed terms are linearised. :func:`identify_model` measures ``A_v``, ``B_v`` (force
and moment per m/s of airspeed) on the tethered rig in uniform winds of +-``speed_m_s``
along each body axis at the hover trim, and ``C_w`` (the flapping counter-torque, per
rad/s of body rate) from the first wingbeat's mean aerodynamic torque of a free vehicle
started at the trim with a body rate about each axis, against one started at rest.
At hover ``P`` is the hover trim's (``T0 = W``, no external load, ``v0 = 0``).

Scheduling and offset-free estimation (:class:`NmpcController` with an ``estimator``, a
:class:`~fwavsim.control.pid_gs.PidGs`): each update the estimator's wind observer gives
the airspeed along and across the heading, and its trim schedule the trim wingbeat at
that airspeed (amplitude, bias, frequency, wing-pitch bias), its collective and control
derivatives, and the modelled drag ``D`` [N] (world). So the model is linearised about
the forward-flight trim of the current airspeed rather than hover's. A disturbance
observer estimates what that model leaves unexplained: each update, the residual
``sigma = (z - z_pred) / Ts`` of the wingbeat-mean velocity and rate ``z`` against the
model's one-step prediction ``z_pred`` from the last update (with the input applied,
without the disturbance terms), low-passed (first order, ``disturbance_cutoff_hz``), gives
``d_F = m sigma_v`` and (with ``disturbance_moment``) ``d_M = I sigma_w``; ``f_ext = D +
d_F``. It is the L1 augmentation's predictor (:mod:`fwavsim.control.l1`) with ``a = 0``:
any ``a > 0`` leaves a steady estimate short by ``e^{-a Ts}`` of a constant disturbance,
where offset-free control needs all of it. The reference attitude
over the horizon tilts the thrust against ``f_ext`` too (differential flatness of
``m a = T b3 + f_ext - m g z``), so the steady tilt a wind needs is asked for, not fought.

Controller: multiple shooting with one RK4 step per interval, a least-squares cost on the
state, input and input-change errors (a constant Gauss-Newton Hessian), box bounds on the
inputs and four linear rows per stage keeping ``amplitude + |bias| + |differential| / 2``
inside the stroke limit. Each update is one SQP iteration (real-time iteration):
linearise at the warm start (the last solution shifted by one control period, its inputs
moved with the trim), solve one QP with a structure-exploiting solver, take the full
step. Velocity and rate are fed back as their mean over the last wingbeat, as in
:class:`fwavsim.control.hover.HoverPID`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from fwavsim.config.schema import NmpcControllerConfig
from fwavsim.control.base import ReferenceSample
from fwavsim.control.pid_gs import COLUMNS as SCHEDULE_COLUMNS
from fwavsim.sim.trim import STROKE_MARGIN_RAD, TrimResult

if TYPE_CHECKING:
    from fwavsim.config.schema import VehicleConfig
    from fwavsim.control.pid_gs import PidGs
    from fwavsim.sim.simulator import VehicleState

NX, NU = 12, 4
NZ = NX + NU
# The model's parameters P (module docstring): trim collective [N] and control
# derivatives, external force [N] (world), disturbance moment [N m] (body), v0 [m/s].
P_COLLECTIVE, P_DT_DA, P_DMX, P_DMY, P_DMZ, P_FORCE, P_MOMENT, P_V0 = 0, 1, 2, 3, 4, 5, 8, 11
P_SIZE = 14
# Where a pid-gs schedule row (SCHEDULE_COLUMNS) holds the trim point (amplitude, bias,
# frequency, pitch bias) and the parameters P_COLLECTIVE .. P_DMZ.
_POINT = [
    SCHEDULE_COLUMNS.index(c)
    for c in ("amplitude_rad", "bias_rad", "frequency_hz", "pitch_bias_rad")
]
_DERIVATIVES = [
    SCHEDULE_COLUMNS.index(c)
    for c in (
        "collective_n",
        "dT_damplitude",
        "dMx_ddiff_amplitude",
        "dMy_dbias",
        "dMz_ddiff_split_cycle",
    )
]


@dataclass(frozen=True)
class CycleAveragedModel:
    """The identified cycle-averaged model (see the module docstring); SI units, body axes.

    ``force_per_airspeed`` ``A_v`` [N s/m], ``moment_per_airspeed`` ``B_v`` [N s] and
    ``moment_per_rate`` ``C_w`` [N m s/rad] are 3x3 (row: load axis, column: airspeed or
    rate axis); ``control`` holds the trim's control derivatives used.
    """

    mass_kg: float
    inertia_kgm2: tuple[float, float, float]
    gravity_m_s2: float
    trim: TrimResult
    force_per_airspeed: np.ndarray
    moment_per_airspeed: np.ndarray
    moment_per_rate: np.ndarray

    @property
    def control(self) -> dict[str, float]:
        d = self.trim.derivatives
        keys = (
            "dFz_damplitude",
            "dFx_dbias",
            "dMx_ddiff_amplitude",
            "dMy_dbias",
            "dMz_ddiff_split_cycle",
        )
        return {k: d[k] for k in keys}

    def to_dict(self) -> dict:
        return {
            "mass_kg": self.mass_kg,
            "inertia_kgm2": list(self.inertia_kgm2),
            "control": self.control,
            "force_per_airspeed": self.force_per_airspeed.tolist(),
            "moment_per_airspeed": self.moment_per_airspeed.tolist(),
            "moment_per_rate": self.moment_per_rate.tolist(),
        }

    def hover_parameters(self) -> np.ndarray:
        """The parameters ``P`` (:data:`P_SIZE`) of the hover trim: no external load."""
        c = self.control
        out = np.zeros(P_SIZE)
        out[P_COLLECTIVE], out[P_DT_DA] = self.trim.weight_n, c["dFz_damplitude"]
        out[P_DMX], out[P_DMY] = c["dMx_ddiff_amplitude"], c["dMy_dbias"]
        out[P_DMZ] = c["dMz_ddiff_split_cycle"]
        return out

    def dynamics(self):
        """``f(x, u, P) -> dx/dt`` as a casadi Function (SX; module docstring)."""
        import casadi as ca

        x, u, p = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("P", P_SIZE)
        v, eta, w = x[3:6], x[6:9], x[9:12]
        rot = _rotation(ca, eta)
        v_air = rot.T @ (v - p[P_V0 : P_V0 + 3])
        force = ca.vertcat(
            self.control["dFx_dbias"] * u[2], 0.0, p[P_COLLECTIVE] + p[P_DT_DA] * u[0]
        )
        force += ca.DM(self.force_per_airspeed) @ v_air
        moment = ca.vertcat(p[P_DMX] * u[1], p[P_DMY] * u[2], p[P_DMZ] * u[3])
        moment += ca.DM(self.moment_per_airspeed) @ v_air + ca.DM(self.moment_per_rate) @ w
        moment += p[P_MOMENT : P_MOMENT + 3]
        inertia = ca.DM(self.inertia_kgm2)
        acc = (rot @ force + p[P_FORCE : P_FORCE + 3]) / self.mass_kg
        acc -= ca.vertcat(0.0, 0.0, self.gravity_m_s2)
        w_dot = (moment - ca.cross(w, inertia * w)) / inertia
        xdot = ca.vertcat(v, acc, _euler_rates(ca, eta, w), w_dot)
        return ca.Function("f", [x, u, p], [xdot], ["x", "u", "P"], ["xdot"])

    def discrete(self, dt_s: float):
        """One RK4 step of ``dt_s`` [s]: ``F(x, u, P) -> x+`` as a casadi Function."""
        import casadi as ca

        f = self.dynamics()
        x, u, p = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("P", P_SIZE)
        k1 = f(x, u, p)
        k2 = f(x + 0.5 * dt_s * k1, u, p)
        k3 = f(x + 0.5 * dt_s * k2, u, p)
        k4 = f(x + dt_s * k3, u, p)
        x_next = x + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return ca.Function("F", [x, u, p], [x_next], ["x", "u", "P"], ["x_next"])


def _rotation(ca, eta):
    """Body-to-world rotation of ZYX Euler angles ``eta = (roll, pitch, yaw)``."""
    cr, sr = ca.cos(eta[0]), ca.sin(eta[0])
    cp, sp = ca.cos(eta[1]), ca.sin(eta[1])
    cy, sy = ca.cos(eta[2]), ca.sin(eta[2])
    return ca.vertcat(
        ca.horzcat(cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        ca.horzcat(sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        ca.horzcat(-sp, cp * sr, cp * cr),
    )


def _euler_rates(ca, eta, w):
    """ZYX Euler angle rates [rad/s] from body rates ``w`` [rad/s]."""
    cr, sr = ca.cos(eta[0]), ca.sin(eta[0])
    cp, tp = ca.cos(eta[1]), ca.tan(eta[1])
    return ca.vertcat(
        w[0] + (sr * w[1] + cr * w[2]) * tp, cr * w[1] - sr * w[2], (sr * w[1] + cr * w[2]) / cp
    )


def euler_zyx(rotation: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) [rad] of a body-to-world rotation matrix (ZYX convention)."""
    r = rotation
    return np.array(
        [
            math.atan2(r[2, 1], r[2, 2]),
            -math.asin(max(-1.0, min(1.0, r[2, 0]))),
            math.atan2(r[1, 0], r[0, 0]),
        ]
    )


def identify_model(
    vehicle: VehicleConfig,
    trim: TrimResult,
    *,
    dt_s: float = 1e-4,
    air_density_kg_m3: float = 1.225,
    gravity_m_s2: float = 9.81,
    speed_m_s: float = 0.5,
    rate_rad_s: float = 1.0,
) -> CycleAveragedModel:
    """Identify :class:`CycleAveragedModel` of ``vehicle`` at its hover ``trim`` (see the
    module docstring): airspeed derivatives by central differences of ``speed_m_s`` [m/s]
    on the tethered rig, rate damping from free flights started at ``rate_rad_s`` [rad/s]."""
    import mujoco

    from fwavsim.sim.records import CYCLE_COLUMNS, STATE_COLUMNS
    from fwavsim.sim.simulator import Simulator
    from fwavsim.sim.trim import TetheredRig
    from fwavsim.vehicle.builder import build_vehicle
    from fwavsim.wind.base import ConstantWind

    if not trim.hover_possible:
        raise ValueError(f"cannot identify a hover model: {trim.message}")
    command = trim.command
    rig = TetheredRig(
        vehicle, dt_s=dt_s, air_density_kg_m3=air_density_kg_m3, gravity_m_s2=gravity_m_s2
    )
    loads = np.zeros((6, 3))  # d(force, moment)/d(wind) by column
    for k in range(3):
        sides = []
        for sign in (1.0, -1.0):
            wind = np.zeros(3)
            wind[k] = sign * speed_m_s
            rig.sim = Simulator(
                rig.vehicle, ConstantWind(tuple(wind)), air_density_kg_m3=air_density_kg_m3
            )
            mean = rig.cycle_mean(command)
            sides.append(np.concatenate([mean.force_n, mean.torque_nm]))
        loads[:, k] = (sides[0] - sides[1]) / (2.0 * speed_m_s)
    # The rig is level: body = world; the airspeed is minus the wind.
    force_per_airspeed, moment_per_airspeed = -loads[:3], -loads[3:]

    free = build_vehicle(vehicle, dt_s=dt_s, gravity_m_s2=gravity_m_s2, ground=False)
    sim = Simulator(free, air_density_kg_m3=air_density_kg_m3)
    mass_matrix = np.zeros((sim.model.nv, sim.model.nv))
    mujoco.mj_fullM(sim.model, sim.data, mass_matrix)
    inertia = np.diag(mass_matrix)[3:6].copy()
    n = int(math.ceil(1.0 / (command.frequency_hz * sim.dt)))
    rate_cols = [STATE_COLUMNS.index(f"w{a}") for a in "xyz"]
    torque_cols = [CYCLE_COLUMNS.index(f"aero_torque_{a}") for a in "xyz"]

    def first_wingbeat(rate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean body rate and aerodynamic torque over the first wingbeat from ``rate``."""
        sim.reset(command=command, angular_velocity_rad_s=rate)
        rec_t, rows = np.zeros(n + 2, dtype=np.int64), np.zeros((n + 2, len(STATE_COLUMNS)))
        cyc_t, cyc = np.zeros(3, dtype=np.int64), np.zeros((3, len(CYCLE_COLUMNS)))
        _, _, n_cycles = sim.advance(
            n + 1, record_every=1, rec_t=rec_t, rec_rows=rows, cyc_t=cyc_t, cyc_rows=cyc
        )
        if n_cycles < 1:
            raise RuntimeError("no wingbeat completed in the rate-damping run")
        return rows[:n, rate_cols].mean(axis=0), cyc[0, torque_cols]

    rate0, torque0 = first_wingbeat(np.zeros(3))
    rates, torques = np.zeros((3, 3)), np.zeros((3, 3))
    for k in range(3):
        start = np.zeros(3)
        start[k] = rate_rad_s
        rate, torque = first_wingbeat(start)
        rates[:, k], torques[:, k] = rate - rate0, torque - torque0
    # The attitude barely changes over one wingbeat: world torque = body torque.
    moment_per_rate = torques @ np.linalg.inv(rates)
    return CycleAveragedModel(
        mass_kg=vehicle.total_mass_kg,
        inertia_kgm2=tuple(float(i) for i in inertia),
        gravity_m_s2=gravity_m_s2,
        trim=trim,
        force_per_airspeed=force_per_airspeed,
        moment_per_airspeed=moment_per_airspeed,
        moment_per_rate=moment_per_rate,
    )


def _wrap(angle: float) -> float:
    """``angle`` [rad] wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class NmpcController:
    """SQP-RTI nonlinear MPC (see the module docstring) on ``model``; ``stroke_limit_rad``
    bounds amplitude + |bias| + |differential| / 2 (less :data:`STROKE_MARGIN_RAD`);
    rate, horizon, weights, bounds, solver and disturbance cut-off from ``config`` (the
    ``nmpc`` configuration). With ``estimator`` (a
    :class:`~fwavsim.control.pid_gs.PidGs` at the same rate, used for its wingbeat-mean
    filter, wind observer and trim schedule only) the model and the trim are scheduled
    on the estimated airspeed; without it they are the hover trim's.

    Each update's wall time [s] is appended to :attr:`solve_times_s`; :meth:`timing` sums
    them up. After each update :attr:`force_disturbance_n` (world) and
    :attr:`moment_disturbance_nm` (body) hold the low-passed disturbance estimate. Build
    it from a trim with :meth:`from_trim`.
    """

    def __init__(
        self,
        model: CycleAveragedModel,
        *,
        stroke_limit_rad: float,
        config: NmpcControllerConfig | None = None,
        estimator: PidGs | None = None,
    ):
        import casadi as ca

        cfg = config if config is not None else NmpcControllerConfig()
        self.config, self.model, self.rate_hz = cfg, model, cfg.rate_hz
        self.estimator = estimator
        if estimator is not None and estimator.rate_hz != cfg.rate_hz:
            raise ValueError("nmpc: the estimator must run at the controller's rate")
        n = self.steps = cfg.steps
        self.dt = cfg.horizon_s / n
        self.trim_command = model.trim.command
        self.stroke_limit = stroke_limit_rad - STROKE_MARGIN_RAD
        step = model.discrete(self.dt)
        self._f = model.dynamics()

        # The stage state z = (x, previous input) keeps the input-change cost stage-wise
        # (the structure the QP solvers exploit); z0 is fixed to the measurement.
        zs = [ca.SX.sym(f"z{k}", NZ) for k in range(n + 1)]
        us = [ca.SX.sym(f"u{k}", NU) for k in range(n)]
        x_ref = ca.SX.sym("x_ref", NX, n + 1)
        model_p = ca.SX.sym("P", P_SIZE)
        q = ca.DM(
            [*cfg.position_weight, *cfg.velocity_weight, *cfg.attitude_weight, *cfg.rate_weight]
        )
        r, rd = ca.DM(cfg.input_weight), ca.DM(cfg.input_rate_weight)
        # Stroke limit on each stage: da + sb db + sd dd / 2 <= limit - A0 - sb b0.
        self._signs = [(sb, sd) for sb in (1.0, -1.0) for sd in (1.0, -1.0)]
        amp_rows = ca.DM([[1.0, 0.5 * sd, sb, 0.0] for sb, sd in self._signs])
        cost, g = 0.0, []
        w = []
        for k in range(n):
            e = zs[k][:NX] - x_ref[:, k]
            du = us[k] - zs[k][NX:]
            cost += ca.sum1(q * e**2) + ca.sum1(r * us[k] ** 2) + ca.sum1(rd * du**2)
            w += [zs[k], us[k]]
            g += [zs[k + 1] - ca.vertcat(step(zs[k][:NX], us[k], model_p), us[k])]
            g += [amp_rows @ us[k]]
        e = zs[n][:NX] - x_ref[:, n]
        cost += cfg.terminal_factor * ca.sum1(q * e**2)
        w.append(zs[n])
        w, g = ca.vertcat(*w), ca.vertcat(*g)
        p = ca.vertcat(ca.vec(x_ref), model_p)
        self._dynamic_rows = np.array([i % (NZ + 4) < NZ for i in range(g.numel())])
        self.lbg = np.where(self._dynamic_rows, 0.0, -np.inf)
        hessian, gradient = ca.hessian(cost, w)
        self.hessian = ca.Function("H", [w, p], [hessian])(np.zeros(w.numel()), np.zeros(p.numel()))
        self.qp_data = ca.Function("qp_data", [w, p], [gradient, g, ca.jacobian(g, w)])
        options = {"error_on_fail": False}
        if cfg.solver == "hpipm":
            options.update(
                N=n,
                nx=[NZ] * (n + 1),
                nu=[NU] * n + [0],
                ng=[4] * n + [0],
                hpipm={"iter_max": 30, "mode": "speed_abs"},
            )
        elif cfg.solver == "fatrop":
            options.update(structure_detection="auto", print_time=False, fatrop={"print_level": 0})
        else:
            options.update(print_iter=False, print_header=False, print_info=False)
        self.qp = ca.conic(
            "qp",
            cfg.solver,
            {"h": self.hessian.sparsity(), "a": ca.jacobian(g, w).sparsity()},
            options,
        )
        self.nw = w.numel()

        window = max(1, round(self.rate_hz / self.trim_command.frequency_hz))
        self._history = np.zeros((window, 6))
        self._filled = 0
        self._yaw = 0.0
        self.states = self.inputs = None  # the last solution, (n+1, NZ) and (n, NU)
        self.u_prev = np.zeros(NU)
        self.solve_times_s: list[float] = []
        self.qp_failures = 0

        # The trim point the inputs are deviations from, and the model's parameters.
        self.parameters = model.hover_parameters()
        self._trim_point = self._hover_point()
        self._set_bounds(self._trim_point)
        # Disturbance observer (module docstring); off with a cut-off of 0.
        self._alpha = -math.expm1(-2.0 * math.pi * cfg.disturbance_cutoff_hz / self.rate_hz)
        self._predicted: np.ndarray | None = None  # (v, w) the model expects next
        self.force_disturbance_n = np.zeros(3)
        self.moment_disturbance_nm = np.zeros(3)

    @classmethod
    def from_trim(
        cls,
        trim: TrimResult,
        vehicle: VehicleConfig,
        *,
        dt_s: float = 1e-4,
        air_density_kg_m3: float = 1.225,
        gravity_m_s2: float = 9.81,
        config: NmpcControllerConfig | None = None,
        estimator: PidGs | None = None,
    ) -> NmpcController:
        """Identify the model of ``vehicle`` at ``trim`` (:func:`identify_model`) and build
        the controller with the vehicle's stroke limit (and ``estimator``, see the class)."""
        model = identify_model(
            vehicle, trim, dt_s=dt_s, air_density_kg_m3=air_density_kg_m3, gravity_m_s2=gravity_m_s2
        )
        return cls(
            model,
            stroke_limit_rad=math.radians(vehicle.joints.stroke_limit_deg),
            config=config,
            estimator=estimator,
        )

    def _hover_point(self) -> np.ndarray:
        """The hover trim as (amplitude, bias, frequency, pitch bias)."""
        t = self.trim_command
        return np.array([t.amplitude_rad, t.bias_rad, t.frequency_hz, t.pitch_bias_rad])

    def _set_bounds(self, point: np.ndarray) -> None:
        """Input boxes and stroke rows about the trim ``point`` (:meth:`_hover_point`'s
        order); the bias and differential bounds are those of hover-pid."""
        cfg, limit, n = self.config, self.stroke_limit, self.steps
        amplitude, bias = point[0], point[1]
        max_bias = cfg.max_bias_fraction * limit
        diff = cfg.max_diff_fraction * amplitude
        self.u_lo = np.array([0.1 - amplitude, -diff, -max_bias - bias, -cfg.max_diff_split])
        self.u_hi = np.array([limit - amplitude, diff, max_bias - bias, cfg.max_diff_split])
        stage_lo = np.concatenate([np.full(NZ, -np.inf), self.u_lo])
        stage_hi = np.concatenate([np.full(NZ, np.inf), self.u_hi])
        self.lbw = np.concatenate([np.tile(stage_lo, n), np.full(NZ, -np.inf)])
        self.ubw = np.concatenate([np.tile(stage_hi, n), np.full(NZ, np.inf)])
        amp_ub = [limit - amplitude - sb * bias for sb, _ in self._signs]
        self.ubg = np.zeros(len(self._dynamic_rows))
        self.ubg[~self._dynamic_rows] = np.tile(amp_ub, n)

    def timing(self) -> dict[str, float]:
        """Update wall times so far: count, median, p99 and max [s]."""
        t = np.asarray(self.solve_times_s)
        if t.size == 0:
            return {"count": 0, "median_s": math.nan, "p99_s": math.nan, "max_s": math.nan}
        return {
            "count": int(t.size),
            "median_s": float(np.median(t)),
            "p99_s": float(np.percentile(t, 99)),
            "max_s": float(t.max()),
        }

    def measured_state(self, state: VehicleState) -> np.ndarray:
        """The model state of ``state``: velocity and rate averaged over the last wingbeat
        (by the estimator, which also advances its wind observer, where there is one), yaw
        unwrapped against the previous update's."""
        if self.estimator is not None:
            velocity, rate = self.estimator.filtered(state)
        else:
            self._history[self._filled % len(self._history)] = np.concatenate(
                [state.velocity_m_s, state.angular_velocity_rad_s]
            )
            self._filled += 1
            mean = self._history[: min(self._filled, len(self._history))].mean(axis=0)
            velocity, rate = mean[:3], mean[3:]
        eta = euler_zyx(state.rotation)
        eta[2] = self._yaw = self._yaw + _wrap(eta[2] - self._yaw)
        return np.concatenate([state.position_m, velocity, eta, rate])

    def _schedule(self, x0: np.ndarray) -> np.ndarray:
        """Set the model's parameters for this update (the scheduled trim, the external
        force and disturbance estimates, ``v0``); return the trim point."""
        params = self.parameters
        if self.estimator is not None:
            row = self.estimator.point
            point = row[_POINT]
            params[[P_COLLECTIVE, P_DT_DA, P_DMX, P_DMY, P_DMZ]] = row[_DERIVATIVES]
            drag = self.estimator.drag_force_n
        else:
            point, drag = self._trim_point, np.zeros(3)
        params[P_FORCE : P_FORCE + 3] = drag + self.force_disturbance_n
        params[P_MOMENT : P_MOMENT + 3] = self.moment_disturbance_nm
        params[P_V0 : P_V0 + 3] = x0[3:6]
        return point

    def _observe(self, x0: np.ndarray) -> None:
        """Low-pass the residual of the last period (module docstring) into the
        disturbance estimate: the measured wingbeat-mean velocity and rate of ``x0``
        against the model's one-step prediction from the last update."""
        if self._predicted is None:
            return
        z = np.concatenate([x0[3:6], x0[9:12]])
        sigma = (z - self._predicted) * self.rate_hz
        m, inertia = self.model.mass_kg, np.asarray(self.model.inertia_kgm2)
        self.force_disturbance_n += self._alpha * (m * sigma[:3] - self.force_disturbance_n)
        if self.config.disturbance_moment:
            self.moment_disturbance_nm += self._alpha * (
                inertia * sigma[3:] - self.moment_disturbance_nm
            )

    def _predict(self, x0: np.ndarray, u: np.ndarray) -> None:
        """The model's (velocity, rate) one control period after ``x0`` with input ``u``
        applied, without its disturbance terms (Euler: the period is short against the
        wingbeat-mean dynamics)."""
        if self.config.disturbance_cutoff_hz <= 0.0:
            return
        p = self.parameters.copy()
        p[P_FORCE : P_FORCE + 3] -= self.force_disturbance_n
        p[P_MOMENT : P_MOMENT + 3] = 0.0
        xdot = np.asarray(self._f(x0, u, p)).ravel()
        z = np.concatenate([x0[3:6], x0[9:12]])
        self._predicted = z + np.concatenate([xdot[3:6], xdot[9:12]]) / self.rate_hz

    def reference_trajectory(self, reference: ReferenceSample, yaw_rad: float) -> np.ndarray:
        """States to track over the horizon, (NX, steps + 1): the reference extrapolated
        with its velocity, acceleration (and jerk), the tilt its acceleration needs against
        the model's external force (differential flatness) and its yaw unwrapped near
        ``yaw_rad``."""
        tau = np.arange(self.steps + 1) * self.dt
        jerk = reference.jerk if reference.jerk is not None else np.zeros(3)
        a = reference.acceleration[:, None] + jerk[:, None] * tau
        v = (
            reference.velocity[:, None]
            + (reference.acceleration[:, None] + 0.5 * jerk[:, None] * tau) * tau
        )
        p = (
            reference.position[:, None]
            + (
                reference.velocity[:, None]
                + (0.5 * reference.acceleration[:, None] + jerk[:, None] * tau / 6.0) * tau
            )
            * tau
        )
        yaw = yaw_rad + _wrap(reference.yaw_rad - yaw_rad)
        external = self.parameters[P_FORCE : P_FORCE + 3] / self.model.mass_kg
        thrust = a + (np.array([0.0, 0.0, self.model.gravity_m_s2]) - external)[:, None]
        c, s = math.cos(yaw), math.sin(yaw)
        forward, left = c * thrust[0] + s * thrust[1], -s * thrust[0] + c * thrust[1]
        roll = np.arctan2(-left, np.hypot(forward, thrust[2]))
        pitch = np.arctan2(forward, thrust[2])
        out = np.zeros((NX, self.steps + 1))
        out[0:3], out[3:6], out[6], out[7], out[8] = p, v, roll, pitch, yaw
        return out

    def _shift(self, x0: np.ndarray, offset: np.ndarray) -> None:
        """Warm start: the last solution moved on by one control period (or ``x0`` held,
        the first time), its inputs moved by ``offset`` (the old trim less the new one)."""
        n = self.steps
        self.u_prev = self.u_prev + offset
        if self.states is None:
            z0 = np.concatenate([x0, self.u_prev])
            self.states, self.inputs = np.tile(z0, (n + 1, 1)), np.zeros((n, NU))
            return
        grid = np.arange(n + 1) * self.dt
        later = grid + 1.0 / self.rate_hz
        self.states = np.column_stack(
            [np.interp(later, grid, self.states[:, j]) for j in range(NZ)]
        )
        self.states[:, NX:] += offset
        index = np.minimum((later[:n] / self.dt + 1e-9).astype(int), n - 1)
        self.inputs = self.inputs[index] + offset

    def update(self, t_s: float, state: VehicleState, reference: ReferenceSample):
        """The wingbeat command for ``state`` at ``t_s`` [s]: one (or ``sqp_iterations``)
        SQP iterations; called every 1/rate_hz."""
        start = time.perf_counter()
        x0 = self.measured_state(state)
        self._observe(x0)
        point = self._schedule(x0)
        offset = np.zeros(NU)
        offset[0], offset[2] = self._trim_point[0] - point[0], self._trim_point[1] - point[1]
        if np.any(point != self._trim_point):
            self._set_bounds(point)
            self._trim_point = point
        self._shift(x0, offset)
        params = np.concatenate(
            [self.reference_trajectory(reference, x0[8]).ravel(order="F"), self.parameters]
        )
        n = self.steps
        lbw, ubw = self.lbw.copy(), self.ubw.copy()
        lbw[:NZ] = ubw[:NZ] = np.concatenate([x0, self.u_prev])
        for _ in range(self.config.sqp_iterations):
            w = np.concatenate([np.hstack([self.states[:n], self.inputs]).ravel(), self.states[n]])
            grad, g, jac = self.qp_data(w, params)
            g = np.asarray(g).ravel()
            try:
                sol = self.qp(
                    h=self.hessian,
                    g=grad,
                    a=jac,
                    lba=self.lbg - g,
                    uba=self.ubg - g,
                    lbx=lbw - w,
                    ubx=ubw - w,
                )
            except RuntimeError:
                # HPIPM raises when it cannot solve (seen far from the model's envelope, in
                # 3-5 m/s wind): keep the shifted plan of the last solve, count the failure.
                self.qp_failures += 1
                break
            if not self.qp.stats()["success"]:
                self.qp_failures += 1
            w = w + np.asarray(sol["x"]).ravel()
            stages = w[: n * (NZ + NU)].reshape(n, NZ + NU)
            self.states = np.vstack([stages[:, :NZ], w[n * (NZ + NU) :]])
            self.inputs = stages[:, NZ:]
        if not (np.all(np.isfinite(self.inputs)) and np.all(np.isfinite(self.states))):
            # A failed QP left a non-finite plan: fall back to the trim and start afresh.
            self.qp_failures += 1
            self.inputs = np.zeros_like(self.inputs)
            self.states = None  # the next update's warm start begins from its state
        u = np.clip(self.inputs[0], self.u_lo, self.u_hi)
        self.u_prev = u
        bias = point[1] + u[2]
        amplitude = min(point[0] + u[0], self.stroke_limit - abs(bias) - abs(u[1]) / 2)
        command = replace(
            self.trim_command,
            frequency_hz=float(point[2]),
            amplitude_rad=float(amplitude),
            differential_amplitude_rad=float(u[1]),
            bias_rad=float(bias),
            differential_split_cycle=float(u[3]),
            pitch_bias_rad=float(point[3]),
        )
        self._predict(x0, np.array([amplitude - point[0], u[1], u[2], u[3]]))
        if self.estimator is not None:
            self.estimator.record_applied(command, state.rotation)
        self.solve_times_s.append(time.perf_counter() - start)
        return command
