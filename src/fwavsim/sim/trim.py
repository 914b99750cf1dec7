"""Hover trim: wingbeat parameters whose cycle-averaged aerodynamic force balances the
weight with near-zero cycle-averaged moments, within the joint limits.

The vehicle is tethered (fuselage welded to the world, level) and simulated with its
servos and full aerodynamics until the wingbeat is periodic; cycle means are exact
averages over whole wingbeats. Over a periodic wingbeat the wings' inertial forces
average to zero, so the tethered cycle-mean aerodynamic force is what a free vehicle
gets at hover. Unknowns: stroke amplitude (vertical force) and stroke bias (pitch
moment) at the nominal frequency; if the amplitude saturates, the frequency rises up to
``max_frequency_hz``. Roll and yaw moments and side force vanish by symmetry and are
reported as residuals. Control derivatives at the trim point feed the hover controller.

At the trim point the result also gives the wings' motion (:class:`WingMotion`: the
pitch, an outcome for a passive pitch joint), the power (:class:`HoverPower`: servo and
aerodynamic power, and the actuator-disc induced power for scale) and the cycle-mean
added-mass force (zero for the impulse model; the bias of the ``normal-only`` one).

Forward-flight trim (:func:`trim_forward`, :func:`trim_sweep`): the vehicle flies at airspeed
``V`` along world +x in still air. On the rig that is a uniform wind of ``-V`` along x
(:class:`fwavsim.wind.ConstantWind`) with the welded fuselage pitched by the tilt
``theta`` about body y; FLU, so ``theta > 0`` is nose-down (forward-leaning): the body z
axis is ``(sin theta, 0, cos theta)`` in the world. Unknowns: amplitude, bias and
``theta`` (the frequency rises as in hover if the amplitude saturates); equations on the
cycle-mean total aerodynamic force (wings and body drag, world frame) ``F`` and pitch moment
``M_y`` about the CoM: ``F_x = 0``, ``F_z = W``, ``M_y = 0``. At ``V = 0`` it is the hover
trim with the tilt free; ``V < 0`` is flight backwards (nose-up tilt).

With a trim tilt ``tilt_target_deg``, a trim that needs more tilt holds the tilt there and
solves for the wings' pitch bias instead (both wings' pitch offset: it lowers the angle
of attack on the half-stroke that meets the air, raises it on the other, and so turns
part of the wing force forward, as insects do in fast flight). The pitch bias is bounded
by :func:`max_pitch_bias_rad`; at the bound it is held there and the tilt is free again.

Sideways (``sideways``): the rig is yawed so that the flight is along body +y; the tilt
is then a roll (left side down) and the differential amplitude balances the roll moment
in place of the bias.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace

import mujoco
import numpy as np

from fwavsim.config.schema import VehicleConfig
from fwavsim.sim.records import CYCLE_COLUMNS, POWER_COLUMNS, STATE_COLUMNS
from fwavsim.sim.simulator import Simulator, nominal_command
from fwavsim.vehicle.builder import build_vehicle
from fwavsim.vehicle.kinematics import WingbeatCommand
from fwavsim.wind.base import ConstantWind

STROKE_MARGIN_RAD = math.radians(1.0)  # keep the reference this far inside the joint limit
MAX_TILT_DEG = 60.0  # forward-flight trims beyond this body tilt are reported as failed


_FORCE = [CYCLE_COLUMNS.index(f"aero_force_{a}") for a in "xyz"]
_TORQUE = [CYCLE_COLUMNS.index(f"aero_torque_{a}") for a in "xyz"]
_BODY_DRAG = [CYCLE_COLUMNS.index(f"body_drag_{a}") for a in "xyz"]
_ADDED_MASS = [[CYCLE_COLUMNS.index(f"added_mass_{w}_{a}") for a in "xyz"] for w in "lr"]


@dataclass
class CycleMean:
    """Cycle-averaged aerodynamic force [N] and torque about the CoM [N m] (world frame,
    which is the body frame of the level tethered vehicle) and the whole cycle row
    (:data:`fwavsim.sim.records.CYCLE_COLUMNS`)."""

    force_n: np.ndarray
    torque_nm: np.ndarray
    row: np.ndarray


def run_wingbeats(sim: Simulator, wingbeats: int, frequency_hz: float) -> np.ndarray:
    """Advance ``sim`` until ``wingbeats`` wingbeats at ``frequency_hz`` [Hz] completed;
    their cycle rows (:data:`fwavsim.sim.records.CYCLE_COLUMNS`), shape (wingbeats, n)."""
    cyc_t = np.zeros(wingbeats + 2, dtype=np.int64)
    cyc_rows = np.zeros((wingbeats + 2, len(CYCLE_COLUMNS)))
    steps = int(np.ceil(wingbeats / (frequency_hz * sim.dt))) + 2
    _, _, n_cycles = sim.advance(steps, cyc_t=cyc_t, cyc_rows=cyc_rows)
    if n_cycles < wingbeats:
        raise RuntimeError(f"only {n_cycles} of {wingbeats} wingbeats completed")
    return cyc_rows[:wingbeats]


class TetheredRig:
    """A tethered (fixed-base) copy of a vehicle for cycle-averaged force measurements:
    level in still air, or in forward flight (:meth:`set_flight`)."""

    def __init__(
        self,
        vehicle: VehicleConfig,
        *,
        dt_s: float = 1e-4,
        air_density_kg_m3: float = 1.225,
        gravity_m_s2: float = 9.81,
    ):
        self.vehicle = build_vehicle(
            vehicle, dt_s=dt_s, gravity_m_s2=gravity_m_s2, fixed_base=True, ground=False
        )
        self.air_density_kg_m3 = air_density_kg_m3
        self.sim = Simulator(self.vehicle, air_density_kg_m3=air_density_kg_m3)
        self.airspeed_m_s = 0.0
        self.tilt_rad = 0.0
        self.sideways = False  # set_flight's flight direction: body x, or body y
        self.evaluations = 0

        # A passive pitch joint needs more wingbeats to settle from rest than the servos.
        self.settle_cycles = 6 if vehicle.joints.pitch == "passive" else 3

    def set_flight(self, airspeed_m_s: float, tilt_rad: float) -> None:
        """Fly at ``airspeed_m_s`` [m/s] along world +x (a wind of ``-airspeed_m_s`` along x)
        with the fuselage pitched by ``tilt_rad`` [rad] about body y (positive nose-down),
        or, with :attr:`sideways`, yawed so that body +y points along +x and tilted by
        ``tilt_rad`` about world y (positive: left side down, leaning into the flight)."""
        # The welded fuselage's pose is its body_quat, read by every kinematics pass.
        c, s = math.cos(0.5 * tilt_rad), math.sin(0.5 * tilt_rad)
        if self.sideways:  # q_y(tilt) * q_z(-90 deg)
            h = math.sqrt(0.5)
            quat = (c * h, -s * h, s * h, -c * h)
        else:
            quat = (c, 0.0, s, 0.0)
        self.vehicle.model.body_quat[self.vehicle.body_fuselage] = quat
        self.tilt_rad = tilt_rad
        if airspeed_m_s != self.airspeed_m_s:  # a constant wind is sampled when built
            wind = ConstantWind((-airspeed_m_s, 0.0, 0.0))
            self.sim = Simulator(self.vehicle, wind, air_density_kg_m3=self.air_density_kg_m3)
            self.airspeed_m_s = airspeed_m_s

    def cycle_mean(
        self,
        command: WingbeatCommand,
        *,
        settle_cycles: int | None = None,
        average_cycles: int = 2,
    ) -> CycleMean:
        """Mean loads over ``average_cycles`` wingbeats after ``settle_cycles`` transients
        (default :attr:`settle_cycles`)."""
        sim = self.sim
        settle = self.settle_cycles if settle_cycles is None else settle_cycles
        sim.reset(command=command)
        rows = run_wingbeats(sim, settle + average_cycles, command.frequency_hz)
        self.evaluations += 1
        mean = rows[settle:].mean(axis=0)
        return CycleMean(force_n=mean[_FORCE], torque_nm=mean[_TORQUE], row=mean)

    def settled(self, command: WingbeatCommand) -> Simulator:
        """The rig's simulator reset to ``command`` and run through :attr:`settle_cycles`
        wingbeats of transients, for measurements stepped from there."""
        self.sim.reset(command=command)
        run_wingbeats(self.sim, self.settle_cycles, command.frequency_hz)
        return self.sim

    def wingbeat_rows(self, command: WingbeatCommand):
        """State rows (:data:`fwavsim.sim.records.STATE_COLUMNS`) of every step of one
        wingbeat after the transients."""
        sim = self.settled(command)
        n = int(math.ceil(1.0 / (command.frequency_hz * sim.dt)))
        rec_t = np.zeros(n, dtype=np.int64)
        rows = np.zeros((n, len(STATE_COLUMNS)))
        sim.advance(n, record_every=1, rec_t=rec_t, rec_rows=rows)
        return rows


@dataclass
class WingMotion:
    """The left wing's pitch over a wingbeat at the trim point [deg]: at mid-stroke (where
    the stroke angle crosses its mean; the mean of the two half-strokes' |psi|, so the
    geometric angle of attack there is 90 - this), its peak |psi|, and the mean. For a
    passive pitch joint these are outcomes of the wing's dynamics."""

    pitch_midstroke_deg: float
    pitch_peak_deg: float
    pitch_mean_deg: float
    stroke_peak_to_peak_deg: float


@dataclass
class HoverPower:
    """Cycle-mean power at the trim point [W]: servo power (all joints, and per joint:
    l/r stroke, elevation, pitch), the wings' aerodynamic power (the rate of work on the
    air, :mod:`fwavsim.aero.blade_element`), the ideal induced power of an actuator disc
    ``W^1.5 / sqrt(2 rho A)`` over the swept area ``A = 2 Phi R^2`` (``Phi`` the stroke
    amplitude, both wings), their ratio (figure of merit, aerodynamic), the servo power
    per unit mass [W/kg] and the relative mismatch ``(servo - aero) / servo``: over a
    periodic wingbeat the wings' kinetic energy returns, so it is 0 up to the step."""

    servo_w: float
    servo_by_joint_w: dict[str, float]
    aero_w: float
    induced_w: float
    figure_of_merit: float
    specific_power_w_kg: float
    balance_rel: float


@dataclass
class TrimResult:
    """Outcome of :func:`trim`. Angles in rad in ``command``; JSON gives degrees too."""

    vehicle: str
    hover_possible: bool
    command: WingbeatCommand
    weight_n: float
    mean_force_n: list[float]
    mean_torque_nm: list[float]
    lift_to_weight: float
    message: str
    derivatives: dict[str, float] = field(default_factory=dict)
    evaluations: int = 0
    added_mass_model: str = "impulse"
    added_mass_mean_force_n: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    wing: WingMotion | None = None
    power: HoverPower | None = None

    def to_dict(self) -> dict:
        cmd = asdict(self.command)
        return {
            "vehicle": self.vehicle,
            "hover_possible": self.hover_possible,
            "message": self.message,
            "command": cmd,
            "command_deg": {
                "stroke_amplitude_deg": math.degrees(self.command.amplitude_rad),
                "stroke_bias_deg": math.degrees(self.command.bias_rad),
            },
            "weight_n": self.weight_n,
            "mean_force_n": self.mean_force_n,
            "mean_torque_nm": self.mean_torque_nm,
            "lift_to_weight": self.lift_to_weight,
            "residuals": {
                "vertical_force_rel": self.lift_to_weight - 1.0,
                "side_force_n": self.mean_force_n[1],
                "forward_force_n": self.mean_force_n[0],
                "roll_moment_nm": self.mean_torque_nm[0],
                "pitch_moment_nm": self.mean_torque_nm[1],
                "yaw_moment_nm": self.mean_torque_nm[2],
            },
            "derivatives": self.derivatives,
            "evaluations": self.evaluations,
            "added_mass_model": self.added_mass_model,
            "added_mass_mean_force_n": self.added_mass_mean_force_n,
            "wing": asdict(self.wing) if self.wing is not None else None,
            "power": asdict(self.power) if self.power is not None else None,
        }


def _max_amplitude(vehicle: VehicleConfig, bias: float) -> float:
    return math.radians(vehicle.joints.stroke_limit_deg) - STROKE_MARGIN_RAD - abs(bias)


def max_pitch_bias_rad(vehicle: VehicleConfig) -> float:
    """The largest wing-pitch bias [rad] that keeps a driven pitch joint's reference 1 deg
    inside its limit at the nominal pitch amplitude; 0 for a passive pitch joint."""
    if vehicle.joints.pitch == "passive":
        return 0.0
    spare = vehicle.joints.pitch_limit_deg - vehicle.wingbeat.pitch_amplitude_deg - 1.0
    return math.radians(max(spare, 0.0))


def trim(
    vehicle: VehicleConfig,
    *,
    dt_s: float = 1e-4,
    air_density_kg_m3: float = 1.225,
    gravity_m_s2: float = 9.81,
    tolerance: float = 2e-3,
    max_iterations: int = 25,
    derivatives: bool = True,
) -> TrimResult:
    """Find the hover wingbeat of ``vehicle`` (see the module docstring).

    ``tolerance`` is on ``|Fz/W - 1|`` and on the pitch moment relative to ``W * R``.
    """
    rig = TetheredRig(
        vehicle, dt_s=dt_s, air_density_kg_m3=air_density_kg_m3, gravity_m_s2=gravity_m_s2
    )
    weight = vehicle.total_mass_kg * gravity_m_s2
    moment_scale = weight * vehicle.wing.length_m
    command = nominal_command(rig.vehicle)
    f_max = vehicle.wingbeat.max_frequency_hz

    def residual(cmd: WingbeatCommand) -> tuple[np.ndarray, CycleMean]:
        mean = rig.cycle_mean(cmd)
        return np.array([mean.force_n[2] / weight - 1.0, mean.torque_nm[1] / moment_scale]), mean

    def solve(cmd: WingbeatCommand) -> tuple[WingbeatCommand, np.ndarray, CycleMean, bool]:
        """Newton iteration on (amplitude, bias) at the command's frequency."""
        x = np.array([cmd.amplitude_rad, cmd.bias_rad])
        r, mean = residual(cmd)
        saturated = False
        for _ in range(max_iterations):
            if np.all(np.abs(r) < tolerance):
                break
            jac = np.empty((2, 2))
            steps = (math.radians(0.5), math.radians(0.5))
            for k in range(2):
                xk = x.copy()
                xk[k] -= steps[k] if k == 0 else 0.0
                xk[k] += 0.0 if k == 0 else steps[k]
                rk, _ = residual(replace(cmd, amplitude_rad=xk[0], bias_rad=xk[1]))
                jac[:, k] = (rk - r) / (xk[k] - x[k])
            dx = -np.linalg.solve(jac, r)
            dx = np.clip(dx, -math.radians(10.0), math.radians(10.0))
            x = x + dx
            x[1] = float(np.clip(x[1], -math.radians(30.0), math.radians(30.0)))
            limit = _max_amplitude(vehicle, x[1])
            saturated = x[0] >= limit
            x[0] = float(np.clip(x[0], math.radians(5.0), limit))
            cmd = replace(cmd, amplitude_rad=x[0], bias_rad=x[1])
            r, mean = residual(cmd)
            if saturated and r[0] < 0.0:
                break
        return cmd, r, mean, saturated

    command, r, mean, saturated = solve(command)
    # Amplitude saturated short of the weight: raise the frequency (lift ~ f^2).
    while saturated and r[0] < -tolerance and command.frequency_hz < f_max - 1e-9:
        new_f = min(f_max, command.frequency_hz * math.sqrt(1.0 / max(r[0] + 1.0, 0.25)))
        command, r, mean, saturated = solve(replace(command, frequency_hz=new_f))

    ok = bool(np.all(np.abs(r) < tolerance))
    ratio = float(mean.force_n[2] / weight)
    if ok:
        message = "trimmed for hover"
    elif r[0] < -tolerance:
        message = (
            f"cannot hover: at most {ratio:.3f} of the weight with the stroke at its limit "
            f"and {command.frequency_hz:.2f} Hz (max_frequency_hz)"
        )
    else:
        message = f"trim did not converge: residuals {r.tolist()}"

    result = TrimResult(
        vehicle=vehicle.name,
        hover_possible=ok,
        command=command,
        weight_n=weight,
        mean_force_n=mean.force_n.tolist(),
        mean_torque_nm=mean.torque_nm.tolist(),
        lift_to_weight=ratio,
        message=message,
        added_mass_model=vehicle.aero.added_mass_model if vehicle.aero.added_mass else "off",
        added_mass_mean_force_n=[
            float(mean.row[_ADDED_MASS[0][i]] + mean.row[_ADDED_MASS[1][i]]) for i in range(3)
        ],
        wing=wing_motion(rig.wingbeat_rows(command)),
        power=hover_power(vehicle, mean, command, weight, air_density_kg_m3),
    )
    if derivatives and ok:
        result.derivatives = control_derivatives(rig, command, mean)
    result.evaluations = rig.evaluations
    return result


def wing_motion(rows: np.ndarray) -> WingMotion:
    """:class:`WingMotion` from the state rows of one whole wingbeat."""
    phi = rows[:, STATE_COLUMNS.index("phi_l")]
    psi = np.degrees(rows[:, STATE_COLUMNS.index("psi_l")])
    centred = phi - phi.mean()
    # Mid-strokes: sign changes of the centred stroke angle, psi interpolated there.
    k = np.flatnonzero(np.sign(centred[:-1]) != np.sign(centred[1:]))
    frac = centred[k] / (centred[k] - centred[k + 1])
    at_mid = np.abs(psi[k] + frac * (psi[k + 1] - psi[k]))
    return WingMotion(
        pitch_midstroke_deg=float(at_mid.mean()) if at_mid.size else float("nan"),
        pitch_peak_deg=float(np.abs(psi).max()),
        pitch_mean_deg=float(psi.mean()),
        stroke_peak_to_peak_deg=float(np.degrees(np.ptp(phi))),
    )


def hover_power(
    vehicle: VehicleConfig,
    mean: CycleMean,
    command: WingbeatCommand,
    weight_n: float,
    air_density_kg_m3: float,
) -> HoverPower:
    """:class:`HoverPower` from the cycle means at the trim ``command``."""
    p = {c: float(mean.row[CYCLE_COLUMNS.index(c)]) for c in POWER_COLUMNS}
    aero = p["power_aero_l"] + p["power_aero_r"]
    joints = {k.removeprefix("power_"): v for k, v in p.items() if not k.startswith("power_aero")}
    servo = sum(joints.values())
    area = 2.0 * command.amplitude_rad * vehicle.wing.length_m**2
    induced = weight_n**1.5 / math.sqrt(2.0 * air_density_kg_m3 * area)
    return HoverPower(
        servo_w=servo,
        servo_by_joint_w=joints,
        aero_w=aero,
        induced_w=induced,
        figure_of_merit=induced / aero,
        specific_power_w_kg=servo / vehicle.total_mass_kg,
        balance_rel=(servo - aero) / servo,
    )


# The longitudinal loads: (name, torque?, world axis).
_LONGITUDINAL = (("Fx", False, 0), ("Fz", False, 2), ("My", True, 1))


def _slopes(new: CycleMean, ref: CycleMean, delta: float, name: str) -> dict[str, float]:
    """``dFx_d<name>``, ``dFz_d<name>``, ``dMy_d<name>``: (new - ref) / delta."""
    return {
        f"d{load}_d{name}": float(
            (
                (new.torque_nm if torque else new.force_n)[axis]
                - (ref.torque_nm if torque else ref.force_n)[axis]
            )
            / delta
        )
        for load, torque, axis in _LONGITUDINAL
    }


def control_derivatives(rig: TetheredRig, command: WingbeatCommand, at: CycleMean) -> dict:
    """Finite-difference control derivatives of the cycle-mean loads at ``command`` (world
    frame, the rig's flight state).

    Longitudinal: ``dFx_d*``, ``dFz_d*`` [N per unit], ``dMy_d*`` [N m per unit] for
    ``amplitude`` and ``bias`` [rad] and ``frequency`` [Hz]; lateral:
    ``dMx_ddiff_amplitude``, ``dMz_ddiff_pitch_bias`` [N m/rad], ``dMz_ddiff_split_cycle``
    [N m per unit split].
    """
    h = math.radians(1.0)
    df = 0.02 * command.frequency_hz
    out = {}
    for name, cmd, delta in (
        ("amplitude", replace(command, amplitude_rad=command.amplitude_rad - h), -h),
        ("bias", replace(command, bias_rad=command.bias_rad + h), h),
        ("frequency", replace(command, frequency_hz=command.frequency_hz - df), -df),
    ):
        out.update(_slopes(rig.cycle_mean(cmd), at, delta, name))
    lateral = {
        "dMx_ddiff_amplitude": (replace(command, differential_amplitude_rad=h), h, 0),
        "dMz_ddiff_pitch_bias": (replace(command, differential_pitch_bias_rad=h), h, 2),
        "dMz_ddiff_split_cycle": (replace(command, differential_split_cycle=0.02), 0.02, 2),
    }
    for name, (cmd, delta, axis) in lateral.items():
        mean = rig.cycle_mean(cmd)
        out[name] = float((mean.torque_nm[axis] - at.torque_nm[axis]) / delta)
    return out


@dataclass
class FlightPower:
    """Cycle-mean power at a forward-flight trim [W]: servo power (all joints, and per
    joint), the wings' aerodynamic power on the rig (rate of work on the air moving past
    it), the induced power of an actuator disc in edgewise flow (Glauert:
    ``T v_i`` with ``v_i^2 = (sqrt(V^4 + 4 v_h^4) - V^2) / 2``, ``v_h^2 = T / (2 rho A)``,
    ``T`` the wings' mean force magnitude, ``A = 2 Phi R^2``; the hover value at V = 0), the
    parasite power of the body drag ``|D_x| V`` and the servo power per unit mass [W/kg]."""

    servo_w: float
    servo_by_joint_w: dict[str, float]
    aero_w: float
    induced_w: float
    parasite_w: float
    specific_power_w_kg: float


@dataclass
class ForwardTrimResult:
    """Outcome of :func:`trim_forward` at ``airspeed_m_s`` along world +x. ``tilt_rad``:
    body pitch, positive nose-down (FLU). Loads are cycle means in the world frame (wings
    and body drag), torques about the CoM; ``mean_force_body_n`` is the force in the body
    frame. ``status``: ``trimmed``, ``lift-limited`` (stroke at its limit and frequency at
    ``max_frequency_hz``), ``tilt-limited`` (the tilt needed is beyond ``max_tilt_deg``) or
    ``not-converged``; a failed trim keeps the numbers where it stopped."""

    vehicle: str
    airspeed_m_s: float
    trimmed: bool
    status: str
    message: str
    tilt_rad: float
    command: WingbeatCommand
    weight_n: float
    mean_force_n: list[float]
    mean_force_body_n: list[float]
    mean_torque_nm: list[float]
    body_drag_n: list[float]
    residuals: dict[str, float]
    derivatives: dict[str, float] = field(default_factory=dict)
    evaluations: int = 0
    wall_s: float = 0.0
    wing: WingMotion | None = None
    power: FlightPower | None = None
    sideways: bool = False

    def to_dict(self) -> dict:
        return {
            "vehicle": self.vehicle,
            "airspeed_m_s": self.airspeed_m_s,
            "sideways": self.sideways,
            "trimmed": self.trimmed,
            "status": self.status,
            "message": self.message,
            "tilt_rad": self.tilt_rad,
            "tilt_deg": math.degrees(self.tilt_rad),
            "command": asdict(self.command),
            "command_deg": {
                "stroke_amplitude_deg": math.degrees(self.command.amplitude_rad),
                "stroke_bias_deg": math.degrees(self.command.bias_rad),
                "pitch_bias_deg": math.degrees(self.command.pitch_bias_rad),
            },
            "weight_n": self.weight_n,
            "mean_force_n": self.mean_force_n,
            "mean_force_body_n": self.mean_force_body_n,
            "mean_torque_nm": self.mean_torque_nm,
            "body_drag_n": self.body_drag_n,
            "residuals": self.residuals,
            "derivatives": self.derivatives,
            "evaluations": self.evaluations,
            "wall_s": self.wall_s,
            "wing": asdict(self.wing) if self.wing is not None else None,
            "power": asdict(self.power) if self.power is not None else None,
        }


def flight_power(
    vehicle: VehicleConfig,
    mean: CycleMean,
    command: WingbeatCommand,
    airspeed_m_s: float,
    air_density_kg_m3: float,
) -> FlightPower:
    """:class:`FlightPower` from the cycle means at the forward-flight trim ``command``."""
    p = {c: float(mean.row[CYCLE_COLUMNS.index(c)]) for c in POWER_COLUMNS}
    joints = {k.removeprefix("power_"): v for k, v in p.items() if not k.startswith("power_aero")}
    servo = sum(joints.values())
    drag = mean.row[_BODY_DRAG]
    thrust = float(np.linalg.norm(mean.force_n - drag))
    area = 2.0 * command.amplitude_rad * vehicle.wing.length_m**2
    vh2 = thrust / (2.0 * air_density_kg_m3 * area)
    v2 = airspeed_m_s**2
    induced = thrust * math.sqrt(0.5 * (math.sqrt(v2 * v2 + 4.0 * vh2 * vh2) - v2))
    return FlightPower(
        servo_w=servo,
        servo_by_joint_w=joints,
        aero_w=p["power_aero_l"] + p["power_aero_r"],
        induced_w=induced,
        parasite_w=abs(float(drag[0])) * airspeed_m_s,
        specific_power_w_kg=servo / vehicle.total_mass_kg,
    )


def trim_forward(
    vehicle: VehicleConfig,
    speed_m_s: float,
    *,
    start: ForwardTrimResult | None = None,
    dt_s: float = 1e-4,
    air_density_kg_m3: float = 1.225,
    gravity_m_s2: float = 9.81,
    tolerance: float = 2e-3,
    max_iterations: int = 25,
    max_tilt_deg: float = MAX_TILT_DEG,
    derivatives: bool = True,
    tilt_target_deg: float | None = None,
    sideways: bool = False,
) -> ForwardTrimResult:
    """Trim ``vehicle`` in level forward flight at ``speed_m_s`` [m/s] in still air (see
    the module docstring); ``start`` (a neighbouring speed's result) warm-starts the
    amplitude, bias, tilt and, with ``tilt_target_deg``, pitch bias.

    ``tolerance`` is on ``|F_x| / W``, ``|F_z / W - 1|`` and ``|M_y| / (W R)``; the tilt
    is bounded by ``max_tilt_deg`` [deg]; ``tilt_target_deg`` [deg] (None: the tilt
    alone) is where the pitch bias takes over. ``sideways``: flight along body +y instead
    (the tilt a roll, the differential amplitude in place of the bias, no pitch bias). A
    vehicle that cannot trim is reported (``trimmed`` false, ``status``, the numbers where
    it stopped), not raised.
    """
    return trim_sweep(
        vehicle,
        [speed_m_s],
        start=start,
        dt_s=dt_s,
        air_density_kg_m3=air_density_kg_m3,
        gravity_m_s2=gravity_m_s2,
        tolerance=tolerance,
        max_iterations=max_iterations,
        max_tilt_deg=max_tilt_deg,
        derivatives=derivatives,
        tilt_target_deg=tilt_target_deg,
        sideways=sideways,
    )[0]


def trim_sweep(
    vehicle: VehicleConfig,
    speeds_m_s,
    *,
    start: ForwardTrimResult | None = None,
    dt_s: float = 1e-4,
    air_density_kg_m3: float = 1.225,
    gravity_m_s2: float = 9.81,
    tolerance: float = 2e-3,
    max_iterations: int = 25,
    max_tilt_deg: float = MAX_TILT_DEG,
    derivatives: bool = True,
    tilt_target_deg: float | None = None,
    sideways: bool = False,
) -> list[ForwardTrimResult]:
    """:func:`trim_forward` at each of ``speeds_m_s`` [m/s] in order, on one rig, each
    warm-started from the previous result, the first from ``start`` (options as there)."""
    rig = TetheredRig(
        vehicle, dt_s=dt_s, air_density_kg_m3=air_density_kg_m3, gravity_m_s2=gravity_m_s2
    )
    target = None if tilt_target_deg is None else math.radians(tilt_target_deg)
    results: list[ForwardTrimResult] = []
    for speed in speeds_m_s:
        start = results[-1] if results else start
        result = _trim_forward(
            rig,
            vehicle,
            float(speed),
            start,
            gravity_m_s2,
            tolerance,
            max_iterations,
            math.radians(max_tilt_deg),
            derivatives,
            target,
            sideways,
        )
        results.append(result)
    return results


def _trim_forward(
    rig: TetheredRig,
    vehicle: VehicleConfig,
    speed: float,
    start: ForwardTrimResult | None,
    gravity_m_s2: float,
    tolerance: float,
    max_iterations: int,
    max_tilt: float,
    derivatives: bool,
    tilt_target: float | None = None,
    sideways: bool = False,
) -> ForwardTrimResult:
    """:func:`trim_forward` on ``rig``; ``max_tilt`` and ``tilt_target`` [rad]."""
    t0 = time.perf_counter()
    rig.sideways = sideways
    # The moment about the tilt axis: pitch (stroke bias), or sideways roll (differential).
    channel = "differential_amplitude_rad" if sideways else "bias_rad"
    evaluations0 = rig.evaluations
    weight = vehicle.total_mass_kg * gravity_m_s2
    moment_scale = weight * vehicle.wing.length_m
    nominal = nominal_command(rig.vehicle)
    f_max = vehicle.wingbeat.max_frequency_hz
    max_pitch_bias = max_pitch_bias_rad(vehicle)
    # The frequency starts at the nominal one (as in hover) whatever the start's.
    command = (
        nominal if start is None else replace(start.command, frequency_hz=nominal.frequency_hz)
    )
    if tilt_target is None or max_pitch_bias == 0.0 or sideways:
        tilt_target = None
        command = replace(command, pitch_bias_rad=0.0)
    tilt = 0.0 if start is None else start.tilt_rad

    def residual(cmd: WingbeatCommand, theta: float) -> tuple[np.ndarray, CycleMean]:
        rig.set_flight(speed, theta)
        mean = rig.cycle_mean(cmd)
        f, m = mean.force_n, mean.torque_nm
        return np.array([f[0] / weight, f[2] / weight - 1.0, m[1] / moment_scale]), mean

    def solve(cmd: WingbeatCommand, theta: float, free: int):
        """Newton iteration on amplitude, bias and unknown ``free`` (2: the tilt, 3: the
        pitch bias, the other held) at the command's frequency."""
        x = np.array([cmd.amplitude_rad, getattr(cmd, channel), theta, cmd.pitch_bias_rad])
        bound = max_tilt if free == 2 else max_pitch_bias
        unknowns = [0, 1, free]
        r, mean = residual(cmd, theta)
        saturated = bound_limited = False
        clipped = 0
        steps = np.radians([-0.5, 0.5, 0.5, 0.5])  # amplitude probed downwards: off the limit
        for _ in range(max_iterations):
            if np.all(np.abs(r) < tolerance):
                break
            jac = np.empty((3, 3))
            for j, k in enumerate(unknowns):
                xk = x.copy()
                xk[k] += steps[k]
                rk, _ = residual(
                    replace(cmd, amplitude_rad=xk[0], pitch_bias_rad=xk[3], **{channel: xk[1]}),
                    xk[2],
                )
                jac[:, j] = (rk - r) / steps[k]
            dx = np.clip(-np.linalg.solve(jac, r), -math.radians(10.0), math.radians(10.0))
            x[unknowns] += dx
            x[1] = float(np.clip(x[1], -math.radians(30.0), math.radians(30.0)))
            clipped = clipped + 1 if abs(x[free]) > bound else 0
            x[free] = float(np.clip(x[free], -bound, bound))
            limit = _max_amplitude(vehicle, x[1] / 2.0 if sideways else x[1])
            saturated = x[0] >= limit
            x[0] = float(np.clip(x[0], math.radians(5.0), limit))
            cmd = replace(cmd, amplitude_rad=x[0], pitch_bias_rad=x[3], **{channel: x[1]})
            r, mean = residual(cmd, x[2])
            if saturated and r[1] < 0.0:
                break
            bound_limited = clipped >= 2  # twice pushed past the bound: not an overshoot
            if bound_limited:
                break
        return cmd, float(x[2]), r, mean, saturated, bound_limited

    def trim_at(cmd: WingbeatCommand, theta: float, free: int):
        cmd, theta, r, mean, saturated, bound_limited = solve(cmd, theta, free)
        # Amplitude saturated short of the weight: raise the frequency (lift ~ f^2).
        while saturated and r[1] < -tolerance and cmd.frequency_hz < f_max - 1e-9:
            new_f = min(f_max, cmd.frequency_hz * math.sqrt(1.0 / max(r[1] + 1.0, 0.25)))
            cmd, theta, r, mean, saturated, bound_limited = solve(
                replace(cmd, frequency_hz=new_f), theta, free
            )
        return cmd, theta, r, mean, saturated, bound_limited

    if tilt_target is not None and command.pitch_bias_rad != 0.0:
        # Warm start on the pitch-bias branch: hold the tilt, solve for the pitch bias.
        trimmed = trim_at(command, math.copysign(tilt_target, speed), 3)
    else:
        trimmed = trim_at(command, tilt, 2)
        if tilt_target is not None and (trimmed[5] or abs(trimmed[1]) > tilt_target + 1e-9):
            trimmed = trim_at(trimmed[0], math.copysign(tilt_target, speed), 3)
    command, tilt, r, mean, saturated, tilt_limited = trimmed
    if command.pitch_bias_rad != 0.0 and tilt_limited:
        # The pitch bias is at its bound: hold it there and let the tilt grow again.
        command, tilt, r, mean, saturated, tilt_limited = trim_at(command, tilt, 2)

    ok = bool(np.all(np.abs(r) < tolerance))
    ratio = float(mean.force_n[2] / weight)
    tilt_deg = math.degrees(tilt)
    if ok:
        status = "trimmed"
        message = f"trimmed at {speed:g} m/s: tilt {tilt_deg:.2f} deg nose-down"
        if sideways:
            message = f"trimmed at {speed:g} m/s sideways: tilt {tilt_deg:.2f} deg left side down"
        if command.pitch_bias_rad != 0.0:
            message += f", pitch bias {math.degrees(command.pitch_bias_rad):.2f} deg"
    elif saturated and r[1] < -tolerance:
        status = "lift-limited"
        message = (
            f"cannot trim at {speed:g} m/s: at most {ratio:.3f} of the weight with the stroke "
            f"at its limit and {command.frequency_hz:.2f} Hz (max_frequency_hz), tilt "
            f"{tilt_deg:.2f} deg"
        )
    elif tilt_limited:
        status = "tilt-limited"
        message = (
            f"cannot trim at {speed:g} m/s: the tilt needed exceeds {math.degrees(max_tilt):g} "
            f"deg (F_x/W = {r[0]:.3f} there)"
        )
    else:
        status = "not-converged"
        message = f"trim did not converge at {speed:g} m/s: residuals {r.tolist()}"

    rig.set_flight(speed, tilt)
    world_from_body = np.empty(9)
    mujoco.mju_quat2Mat(world_from_body, rig.vehicle.model.body_quat[rig.vehicle.body_fuselage])
    body_from_world = world_from_body.reshape(3, 3).T
    result = ForwardTrimResult(
        vehicle=vehicle.name,
        airspeed_m_s=speed,
        sideways=sideways,
        trimmed=ok,
        status=status,
        message=message,
        tilt_rad=tilt,
        command=command,
        weight_n=weight,
        mean_force_n=mean.force_n.tolist(),
        mean_force_body_n=(body_from_world @ mean.force_n).tolist(),
        mean_torque_nm=mean.torque_nm.tolist(),
        body_drag_n=mean.row[_BODY_DRAG].tolist(),
        residuals={
            "forward_force_rel": float(r[0]),
            "vertical_force_rel": float(r[1]),
            "pitch_moment_rel": float(r[2]),
            "side_force_n": float(mean.force_n[1]),
            "roll_moment_nm": float(mean.torque_nm[0]),
            "yaw_moment_nm": float(mean.torque_nm[2]),
        },
        wing=wing_motion(rig.wingbeat_rows(command)),
        power=flight_power(vehicle, mean, command, speed, rig.air_density_kg_m3),
    )
    if derivatives and ok:
        result.derivatives = flight_derivatives(rig, command, mean, speed, tilt)
    result.evaluations = rig.evaluations - evaluations0
    result.wall_s = time.perf_counter() - t0
    return result


def flight_derivatives(
    rig: TetheredRig,
    command: WingbeatCommand,
    at: CycleMean,
    airspeed_m_s: float,
    tilt_rad: float,
) -> dict[str, float]:
    """:func:`control_derivatives` at the forward-flight state, plus central differences in
    tilt (``d*_dtilt``, per rad nose-down) and airspeed (``d*_dairspeed``, per m/s of flight
    speed along +x: the drag, lift and pitch-moment slopes) of ``Fx``, ``Fz``, ``My``."""
    rig.set_flight(airspeed_m_s, tilt_rad)
    out = control_derivatives(rig, command, at)
    h, dv = math.radians(0.5), 0.25
    for name, lo, hi, delta in (
        ("tilt", (airspeed_m_s, tilt_rad - h), (airspeed_m_s, tilt_rad + h), 2.0 * h),
        ("airspeed", (airspeed_m_s - dv, tilt_rad), (airspeed_m_s + dv, tilt_rad), 2.0 * dv),
    ):
        rig.set_flight(*lo)
        below = rig.cycle_mean(command)
        rig.set_flight(*hi)
        out.update(_slopes(rig.cycle_mean(command), below, delta, name))
    rig.set_flight(airspeed_m_s, tilt_rad)
    return out
