"""The wingbeat-averaged flight model: a vehicle as one rigid body under the cycle-mean
loads of its own blade-element model, for experience far faster than the full step
(reinforcement learning, many vehicles at once). docs/averaged.md has its accuracy.

Derived, not written by hand. :func:`fit_averaged` measures the cycle-mean wing loads of
the free vehicle (:class:`FreeRig`: the vehicle flying free on a soft tether that holds
only its wingbeat-mean pose; a welded rig would stop the body's rocking, which changes the
mean loads by several percent of the weight) at flight conditions drawn over the envelope
around the vehicle's forward-flight trims, and fits them by least squares:

* inputs: the CoM's velocity relative to the air in the body frame ``r`` [m/s], the body
  rates ``omega`` [rad/s] and the eight wingbeat-command channels (``CMD_*`` order) as
  deviations from the hover trim, each as the free body actually flew it (its
  wingbeat-mean attitude, velocity and rates);
* outputs: the cycle-mean wing force and moment about the vehicle's CoM, body frame (the
  aerodynamic loads less the body drag, which the model computes as the full model
  does, at the fuselage);
* body rates: the air moves past the held body as past one rotating at ``omega`` about
  its CoM, ``-(v + omega x (p - c))`` at every blade element (:class:`MovingAir`), which
  is the rotation's whole effect on a blade-element model except the wings' inertial
  coupling;
* features: monomials of the scaled inputs (speed to fourth order, commands to second,
  their products, rates linear with speed and command cross terms); the vehicle's mirror
  symmetry is exact: the longitudinal loads (Fx, Fz, My) take the features even in the
  mirror-odd inputs (``r_y``, ``omega_x``, ``omega_z`` and the differential channels),
  the lateral loads (Fy, Mx, Mz) the odd ones.

The rigid body is the whole vehicle (fuselage and wings) with the wings' mass in its
inertia: mass, CoM offset and inertia about the CoM are means over the hover wingbeat.
Commands pass the same critically damped filter as in the full model
(:func:`~fwavsim.vehicle.kinematics.filter_commands`). :class:`AveragedFleet` integrates N
vehicles at once in compiled code (RK4), each with its own mass, inertia and load scale
(domain randomisation) and the wind its caller samples at its CoM.

What the model leaves out: the loads' response within a wingbeat (the body's rocking; the
IMU of an averaged vehicle sees no vibration), the wings' inertial coupling (zero on
average over a symmetric wingbeat), ground effect, contact and the servos' transient
(the rig's loads are those of the settled wingbeat). Beyond the envelope it was fitted
over, the air velocity and rates are held at its edge (``AveragedModel.input_bounds``).
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit

from fwavsim.config.schema import VehicleConfig
from fwavsim.sim.records import STATE_COLUMNS
from fwavsim.sim.simulator import Simulator
from fwavsim.sim.trim import ForwardTrimResult, TetheredRig
from fwavsim.vehicle.builder import build_vehicle
from fwavsim.vehicle.kinematics import CMD_SIZE, WingbeatCommand, clip_command, filter_commands
from fwavsim.wind.fractal import FractalNoiseWind
from fwavsim.wind.noise import fractal_noise

SPEED_SCALE_M_S = 5.0  # r / this is the speed input
RATE_SCALE_RAD_S = 10.0
N_INPUTS = 6 + CMD_SIZE
# Inputs that change sign under the left-right mirror: r_y, omega_x, omega_z and the
# differential amplitude, split cycle and pitch bias.
MIRROR_ODD = (1, 3, 5, 6 + 2, 6 + 5, 6 + 7)
LOAD_NAMES = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
LONGITUDINAL = (0, 2, 4)
LATERAL = (1, 3, 5)


def command_scales(vehicle: VehicleConfig) -> np.ndarray:
    """Each command channel's input scale (``CMD_*`` order): the frequency band [Hz], the
    stroke limit [rad] for amplitude, differential and bias, 0.2 for both split-cycle
    channels, the pitch limit [rad] for both pitch biases."""
    wb, joints = vehicle.wingbeat, vehicle.joints
    stroke = math.radians(joints.stroke_limit_deg)
    pitch = math.radians(joints.pitch_limit_deg)
    band = max(wb.max_frequency_hz - wb.min_frequency_hz, 0.1 * wb.frequency_hz)
    return np.array([band, stroke, stroke, stroke, 0.2, 0.2, pitch, pitch])


def feature_exponents() -> np.ndarray:
    """The fit's monomials as exponents of the 14 scaled inputs, shape (n, 14): speed to
    fourth order; speed to second order times each command; the commands' products; each
    rate times one, the speed, each command and a second rate."""
    speed, rates, cmds = range(3), range(3, 6), range(6, N_INPUTS)
    rows: set[tuple[int, ...]] = set()

    def add(*variables: int) -> None:
        e = [0] * N_INPUTS
        for v in variables:
            e[v] += 1
        rows.add(tuple(e))

    for degree in range(5):
        for combo in itertools.combinations_with_replacement(speed, degree):
            add(*combo)
            if degree <= 2:
                for c in cmds:
                    add(*combo, c)
    for a, b in itertools.combinations_with_replacement(cmds, 2):
        add(a, b)
        for s in speed:
            add(a, b, s)
    for w in rates:
        add(w)
        for other in (*speed, *cmds, *rates):
            add(w, other)
        for s in speed:
            for s2 in speed:
                add(w, s, s2)
    return np.array(sorted(rows), dtype=np.int64)


@njit(cache=True, nogil=True)
def _features(z, exponents, out):
    """The monomials ``prod z**exponents`` of one scaled input vector ``z`` into ``out``."""
    for k in range(exponents.shape[0]):
        v = 1.0
        for i in range(z.size):
            p = exponents[k, i]
            for _ in range(p):
                v *= z[i]
        out[k] = v


@dataclass
class AveragedModel:
    """A vehicle's wingbeat-averaged model (module docstring): rigid-body constants, the
    hover trim, the fitted load coefficients and the fit's own accuracy."""

    vehicle: str
    mass_kg: float
    inertia_kg_m2: np.ndarray  # (3, 3) about the CoM, body frame, mean over a wingbeat
    com_offset_m: np.ndarray  # (3,) CoM from the fuselage origin, body frame
    drag_offset_m: np.ndarray  # (3,) fuselage CoM (where body drag acts) from the CoM
    gravity_m_s2: float
    air_density_kg_m3: float
    frontal_area_m2: float
    body_drag_coefficient: float
    body_drag_on: bool
    command_time_constant_s: float
    trim_command: np.ndarray  # (8,) the hover trim, ``CMD_*`` order
    input_scales: np.ndarray  # (14,)
    # (2, 6) the lowest and highest scaled air velocities and rates the fit saw: held at
    # the edge beyond, as a polynomial outside its data grows without bound. Commands are
    # not held (the vehicle's limits bound them; holding them would remove the control
    # authority at the edge).
    input_bounds: np.ndarray
    exponents: np.ndarray  # (n, 14)
    coefficients: np.ndarray  # (n, 6): load = features @ coefficients, in load_scales
    load_scales: np.ndarray  # (6,) weight [N] for forces, weight x wing length [N m]
    # (6, 8) what a command change does to the mass (:func:`command_coupling`): rows 0-2
    # the CoM's shift [m per command unit], rows 3-5 the internal angular momentum of the
    # wings' mean motion [kg m^2 per command unit]; body frame, ``CMD_*`` columns.
    coupling: np.ndarray
    # (6, 8) the cycle-mean loads' change with the command's rate (:func:`rate_loads`):
    # [N, N m per command unit/s], body frame, ``CMD_*`` columns.
    rate_loads: np.ndarray
    report: dict = field(default_factory=dict)

    def loads(self, r_m_s, omega_rad_s, command) -> tuple[np.ndarray, np.ndarray]:
        """The cycle-mean wing force [N] and moment about the CoM [N m], body frame, at air
        velocity ``r_m_s`` (the CoM's velocity relative to the air, body frame), body rates
        ``omega_rad_s`` and ``command`` (``CMD_*`` vector); each (3,) or (N, 3)/(N, 8)."""
        r = np.atleast_2d(np.asarray(r_m_s, dtype=float))
        w = np.atleast_2d(np.asarray(omega_rad_s, dtype=float))
        c = np.atleast_2d(np.asarray(command, dtype=float))
        n = max(len(r), len(w), len(c))
        z = self.scaled(
            np.broadcast_to(r, (n, 3)), np.broadcast_to(w, (n, 3)), np.broadcast_to(c, (n, 8))
        )
        out = self.predict(z)
        single = np.ndim(r_m_s) == np.ndim(omega_rad_s) == np.ndim(command) == 1
        return (out[0, :3], out[0, 3:]) if single else (out[:, :3], out[:, 3:])

    def scaled(self, r, omega, command) -> np.ndarray:
        """The fit's inputs (N, 14) of air velocities, rates and commands (each (N, .))."""
        raw = np.concatenate([r, omega, np.asarray(command) - self.trim_command], axis=1)
        z = raw / self.input_scales
        z[:, :6] = np.clip(z[:, :6], self.input_bounds[0], self.input_bounds[1])
        return z

    def predict(self, z: np.ndarray) -> np.ndarray:
        """Loads (N, 6) [N, N m] at scaled inputs ``z`` (N, 14)."""
        return (design_matrix(z, self.exponents) @ self.coefficients) * self.load_scales

    def body_drag(
        self, r_m_s: np.ndarray, omega_rad_s: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The body drag [N] at the fuselage and its moment about the CoM [N m], body frame
        (the full model's bluff-body drag, :func:`fwavsim.aero.blade_element.body_drag`)."""
        if not self.body_drag_on:
            return np.zeros(3), np.zeros(3)
        v = np.asarray(r_m_s, float) + np.cross(omega_rad_s, self.drag_offset_m)
        k = -0.5 * self.air_density_kg_m3 * self.frontal_area_m2 * self.body_drag_coefficient
        f = k * np.linalg.norm(v) * v
        return f, np.cross(self.drag_offset_m, f)


def design_matrix(z: np.ndarray, exponents: np.ndarray) -> np.ndarray:
    """Monomial features (N, n) of scaled inputs ``z`` (N, 14)."""
    out = np.ones((len(z), len(exponents)))
    for i in range(z.shape[1]):
        for p in range(1, int(exponents[:, i].max(initial=0)) + 1):
            out[:, exponents[:, i] == p] *= (z[:, i] ** p)[:, None]
    return out


class MovingAir:
    """The air seen on a level rig by a body translating at ``r`` and rotating at
    ``omega`` about ``centre``: ``-(r + omega x (p - centre))`` [m/s] at world points ``p``
    (a spatially varying field: the simulator samples it at every blade element)."""

    uniform = False

    def __init__(self, centre_m: np.ndarray):
        self.centre = np.asarray(centre_m, float)
        self.r = np.zeros(3)
        self.omega = np.zeros(3)

    def sample(self, points: np.ndarray, t: float) -> np.ndarray:
        return -(self.r + np.cross(self.omega, points - self.centre))


@dataclass(frozen=True)
class MassProperties:
    """The vehicle's mass [kg], CoM from the fuselage origin [m] and inertia about the CoM
    [kg m^2] (body frame, means over a wingbeat), and the fuselage's CoM from the vehicle's."""

    mass_kg: float
    com_offset_m: np.ndarray
    inertia_kg_m2: np.ndarray
    drag_offset_m: np.ndarray


def mass_properties(rig: TetheredRig, command: WingbeatCommand) -> MassProperties:
    """Means over one settled wingbeat of ``command`` on the level ``rig`` (its world frame
    is the body frame): the composite CoM and the inertia about it (parallel axes)."""
    sim = rig.settled(command)
    model, data = sim.model, sim.data
    fus = rig.vehicle.body_fuselage
    bodies = [b for b in range(1, model.nbody) if model.body_rootid[b] == model.body_rootid[fus]]
    mass = float(sum(model.body_mass[b] for b in bodies))
    n = int(math.ceil(1.0 / (command.frequency_hz * sim.dt)))
    coms, inertias, fus_com = [], [], []
    for _ in range(n):
        sim.advance(1)
        origin = data.xpos[fus]
        com = sum(model.body_mass[b] * data.xipos[b] for b in bodies) / mass
        inertia = np.zeros((3, 3))
        for b in bodies:
            rot = data.ximat[b].reshape(3, 3)
            d = data.xipos[b] - com
            inertia += rot @ np.diag(model.body_inertia[b]) @ rot.T
            inertia += model.body_mass[b] * (d @ d * np.eye(3) - np.outer(d, d))
        coms.append(com - origin)
        inertias.append(inertia)
        fus_com.append(data.xipos[fus] - com)
    return MassProperties(
        mass, np.mean(coms, axis=0), np.mean(inertias, axis=0), np.mean(fus_com, axis=0)
    )


def command_coupling(rig: TetheredRig, command: WingbeatCommand, scales: np.ndarray) -> np.ndarray:
    """How the wingbeat's mean mass distribution follows the command, by central
    differences of ``scales`` / 100 about ``command`` on the level ``rig`` (body frame =
    world frame): (6, 8), ``CMD_*`` columns (the frequency's left zero: it moves no mass
    on average). Rows 0-2: the composite CoM's shift [m per unit]. Rows 3-5: ``A`` with
    the wings' internal angular momentum about the CoM ``A du/dt`` [kg m^2/s]; the body
    feels ``-A d2u/dt2`` when a command changes (bias moves the wings' mass fore and aft
    above the CoM). The cycle-mean loads of a settled wingbeat cannot show either; over a
    wingbeat of a steady command both are zero."""
    fus = rig.vehicle.body_fuselage
    model = rig.sim.model
    bodies = [b for b in range(1, model.nbody) if model.body_rootid[b] == model.body_rootid[fus]]
    masses = np.array([model.body_mass[b] for b in bodies])

    def positions(c: np.ndarray) -> np.ndarray:
        """Every body's CoM from the fuselage origin over one wingbeat (n, bodies, 3)."""
        sim = rig.settled(WingbeatCommand.from_array(c))
        data = sim.data
        n = int(math.ceil(1.0 / (c[0] * sim.dt)))
        out = np.empty((n, len(bodies), 3))
        for t in range(n):
            sim.advance(1)
            out[t] = data.xipos[bodies] - data.xpos[fus]
        return out

    c0 = command.as_array()
    base = positions(c0)
    com = np.einsum("b,tbi->ti", masses, base) / masses.sum()
    out = np.zeros((6, CMD_SIZE))
    for k in range(1, CMD_SIZE):
        h = 0.01 * scales[6 + k]
        up, down = c0.copy(), c0.copy()
        up[k] += h
        down[k] -= h
        dx = (positions(up) - positions(down)) / (2.0 * h)
        out[0:3, k] = np.einsum("b,tbi->i", masses, dx) / (masses.sum() * len(dx))
        arm = base - com[:, None, :]
        out[3:6, k] = np.einsum("b,tbi->i", masses, np.cross(arm, dx)) / len(dx)
    return out


def rate_loads(
    rig: TetheredRig, command: WingbeatCommand, scales: np.ndarray, props: MassProperties
) -> np.ndarray:
    """The cycle-mean wing loads' change with each command channel's rate, (6, 8) [N, N m
    per unit/s] about the CoM in the body frame (the frequency's left zero): a changing
    command moves the wings as a whole (a bias rate sweeps both wings forward, like a
    head wind on them), which a settled wingbeat cannot show. Central differences of
    ramps through ``command`` at +-``scales`` / 50 per wingbeat on the level ``rig``, each
    measured over the wingbeat where the filtered command passes ``command``."""
    c0 = command.as_array()
    f = float(c0[0])
    tau = rig.vehicle.config.wingbeat.command_time_constant_s
    sim = rig.sim
    n = int(math.ceil(1.0 / (f * sim.dt)))
    lead = 2 * n + int(round(2.0 * tau / sim.dt))  # ticks until the filtered ramp is at c0
    out = np.zeros((6, CMD_SIZE))
    for k in range(1, CMD_SIZE):
        rate = 0.02 * scales[6 + k] * f
        loads = []
        for sign in (1.0, -1.0):
            start = c0.copy()
            start[k] -= sign * rate * 2 * n * sim.dt
            rig.settled(WingbeatCommand.from_array(start))
            rows = np.zeros((n + 1, len(STATE_COLUMNS)))
            rec_t = np.zeros(n + 1, dtype=np.int64)
            first = lead - n // 2
            for t in range(first + n + 1):
                target = start.copy()
                target[k] += sign * rate * t * sim.dt
                sim.set_command(WingbeatCommand.from_array(target))
                if t >= first:
                    sim.advance(1, record_every=1, rec_t=rec_t, rec_rows=rows, rec_start=t - first)
                else:
                    sim.advance(1)
            _, _, _, force, torque = free_flight_sample(rows, sim.dt, props)
            loads.append(np.concatenate([force, torque]))
        out[:, k] = (loads[0] - loads[1]) / (2.0 * rate)
    return out


@dataclass(frozen=True)
class FitSettings:
    """Where and how densely :func:`fit_averaged` samples the rig: ``samples`` flight
    conditions in still-rotating air (``rotating`` of them with body rates), speeds up to
    ``max_speed_m_s`` [m/s] in any horizontal direction with the tilt of the trim at that
    speed +- ``tilt_spread_deg`` and a climb rate within +- ``max_climb_m_s``; commands
    around the trim at that speed within +- ``command_spread`` of each channel's scale;
    rates normal with ``rate_sigma_rad_s`` per axis; ``holdout`` of the samples kept
    out of the fit to measure it."""

    samples: int = 1600
    rotating: int = 400
    max_speed_m_s: float = 6.5
    tilt_spread_deg: float = 12.0
    max_climb_m_s: float = 1.5
    command_spread: tuple[float, ...] = (0.15, 0.12, 0.08, 0.10, 0.25, 0.25, 0.15, 0.10)
    rate_sigma_rad_s: float = 3.0
    holdout: float = 0.15
    ridge: float = 1e-8
    seed: int = 0


def fit_averaged(
    vehicle: VehicleConfig,
    forward: list[ForwardTrimResult],
    hover: WingbeatCommand,
    settings: FitSettings = FitSettings(),
    *,
    dt_s: float = 1e-4,
    air_density_kg_m3: float = 1.225,
    gravity_m_s2: float = 9.81,
    progress=None,
) -> AveragedModel:
    """Fit ``vehicle``'s averaged model (module docstring) from rig measurements around its
    forward-flight trims ``forward`` (a :func:`~fwavsim.sim.trim.trim_sweep` at increasing
    speeds from 0; the sample's tilt and base command follow it, the last beyond its end)
    and its hover trim ``hover``. The report gives the held-out samples' RMS and maximum
    error of each load, relative to the weight (forces) and weight x wing length
    (moments), the sample count and the rig time [s]."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(settings.seed)
    rig = TetheredRig(
        vehicle, dt_s=dt_s, air_density_kg_m3=air_density_kg_m3, gravity_m_s2=gravity_m_s2
    )
    props = mass_properties(rig, hover)
    weight = vehicle.total_mass_kg * gravity_m_s2
    load_scales = np.array([weight] * 3 + [weight * vehicle.wing.length_m] * 3)
    trims = [t for t in forward if t.trimmed] or forward[:1]
    speeds = np.array([t.airspeed_m_s for t in trims])
    tilts = np.array([t.tilt_rad for t in trims])
    base = np.array([t.command.as_array() for t in trims])
    scales = np.concatenate(
        [[SPEED_SCALE_M_S] * 3, [RATE_SCALE_RAD_S] * 3, command_scales(vehicle)]
    )
    spread = np.asarray(settings.command_spread) * scales[6:]
    free = FreeRig(
        vehicle,
        props,
        dt_s=dt_s,
        air_density_kg_m3=air_density_kg_m3,
        gravity_m_s2=gravity_m_s2,
    )
    hover_c = hover.as_array()
    inputs, targets = [], []
    for i in range(settings.samples):
        speed = settings.max_speed_m_s * math.sqrt(rng.uniform())
        heading = rng.uniform(0.0, 2.0 * math.pi)
        tilt = float(np.interp(speed, speeds, tilts)) + math.radians(
            rng.uniform(-settings.tilt_spread_deg, settings.tilt_spread_deg)
        )
        climb = rng.uniform(-settings.max_climb_m_s, settings.max_climb_m_s)
        # A body leaning by ``tilt`` into its flight direction (nose down when forward).
        ch, sh = math.cos(heading), math.sin(heading)
        half = 0.5 * tilt
        attitude = np.array([math.cos(half), -sh * math.sin(half), ch * math.sin(half), 0.0])
        c = np.array([np.interp(speed, speeds, base[:, k]) for k in range(CMD_SIZE)])
        c = _clip(c + rng.uniform(-1.0, 1.0, CMD_SIZE) * spread, vehicle)
        omega = np.zeros(3)
        if i < settings.rotating:
            omega = np.clip(rng.normal(0.0, settings.rate_sigma_rad_s, 3), -10.0, 10.0)
        sample = free.measure(
            WingbeatCommand.from_array(c),
            attitude,
            np.array([speed * ch, speed * sh, climb]),
            omega,
        )
        if sample is None:
            continue
        inputs.append(np.concatenate([sample[0], sample[1], c - hover_c]))
        targets.append(np.concatenate([sample[2], sample[3]]))
        if progress is not None and (i + 1) % 100 == 0:
            progress(f"averaged fit: {i + 1}/{settings.samples} rig samples")
    z = np.array(inputs) / scales
    y = np.array(targets) / load_scales
    exponents = feature_exponents()
    coefficients, report = _least_squares(z, y, exponents, settings, rng)
    report.update(
        samples=len(inputs),
        drawn=settings.samples,
        rotating=settings.rotating,
        wall_s=time.perf_counter() - t0,
    )
    return AveragedModel(
        vehicle=vehicle.name,
        mass_kg=props.mass_kg,
        inertia_kg_m2=props.inertia_kg_m2,
        com_offset_m=props.com_offset_m,
        drag_offset_m=props.drag_offset_m,
        gravity_m_s2=gravity_m_s2,
        air_density_kg_m3=air_density_kg_m3,
        frontal_area_m2=vehicle.fuselage.frontal_area_m2,
        body_drag_coefficient=vehicle.fuselage.drag_coefficient,
        body_drag_on=vehicle.aero.body_drag,
        command_time_constant_s=vehicle.wingbeat.command_time_constant_s,
        trim_command=hover_c,
        input_scales=scales,
        input_bounds=np.array([z[:, :6].min(axis=0), z[:, :6].max(axis=0)]),
        exponents=exponents,
        coefficients=coefficients,
        load_scales=load_scales,
        coupling=command_coupling(rig, hover, scales),
        rate_loads=rate_loads(rig, hover, scales, props),
        report=report,
    )


_COM = [STATE_COLUMNS.index(f"com_{a}") for a in "xyz"]
_FORCE = [STATE_COLUMNS.index(f"aero_force_{a}") for a in "xyz"]
_TORQUE = [STATE_COLUMNS.index(f"aero_torque_{a}") for a in "xyz"]
_BODY_DRAG = [STATE_COLUMNS.index(f"body_drag_{a}") for a in "xyz"]


def free_flight_sample(rows: np.ndarray, dt_s: float, props: MassProperties):
    """The means over free flight (state rows of n + 1 steps: both ends): the body-to-world
    rotation of the mean attitude, the CoM's mean world velocity [m/s], the mean body
    rates [rad/s], and the mean wing force [N] and moment about the CoM [N m] in the body
    frame of the mean attitude (the aerodynamic loads less the body drag)."""
    q = rows[:, 3:7] * np.sign(rows[:, 3:7] @ rows[0, 3:7])[:, None]
    q = q.mean(axis=0)
    rot = rotations((q / np.linalg.norm(q))[None])[0]
    mean = rows[:-1].mean(axis=0)
    v_com = (rows[-1, _COM] - rows[0, _COM]) / (dt_s * (len(rows) - 1))
    drag = mean[_BODY_DRAG]
    force = rot.T @ (mean[_FORCE] - drag)
    torque = rot.T @ mean[_TORQUE] - np.cross(props.drag_offset_m, rot.T @ drag)
    return rot, v_com, mean[10:13], force, torque


class FreeSample(NamedTuple):
    """One free-rig sample: the air velocity [m/s] and rates [rad/s] the body flew, the
    wing force [N] and moment about the CoM [N m], all in the body frame of the mean
    attitude, and that attitude as a body-to-world rotation (the body drifts a little
    within the tether, so it is not quite the pose it was put at)."""

    air_m_s: np.ndarray
    rates_rad_s: np.ndarray
    force_n: np.ndarray
    moment_nm: np.ndarray
    rotation: np.ndarray


class FreeRig:
    """A free-flying copy of a vehicle on a soft tether, for cycle-mean loads as free
    flight sees them. A welded rig holds the fuselage still, while a free body rocks at
    the wingbeat (about 6-9 deg on fwavsim-default), which changes the mean loads by
    several percent of the weight (docs/averaged.md): the fit needs the free body's.

    The tether is a critically damped spring on the free joint (``tether_hz`` [Hz],
    scaled by the mass and the principal inertia) acting on the state averaged over the
    last wingbeat, so it holds the mean pose and leaves the motion within a wingbeat
    untouched. The air moves past it as past a body flying at ``v`` and rotating at
    ``omega`` about its CoM (:class:`MovingAir`). :meth:`measure` settles ``settle_cycles``
    wingbeats and averages the next ``average_cycles``; its inputs are what the body
    actually flew (its mean attitude, velocity and rates, drift included)."""

    def __init__(
        self,
        vehicle: VehicleConfig,
        props: MassProperties,
        *,
        dt_s: float = 1e-4,
        air_density_kg_m3: float = 1.225,
        gravity_m_s2: float = 9.81,
        tether_hz: float = 4.0,
        settle_cycles: int = 5,
        average_cycles: int = 2,
    ):
        self.vehicle = build_vehicle(vehicle, dt_s=dt_s, gravity_m_s2=gravity_m_s2, ground=False)
        self.air = MovingAir(np.zeros(3))
        self.sim = Simulator(self.vehicle, self.air, air_density_kg_m3=air_density_kg_m3)
        self.props = props
        self.wn = 2.0 * math.pi * tether_hz
        self.settle_cycles, self.average_cycles = settle_cycles, average_cycles
        self._gain_f = props.mass_kg
        self._gain_t = np.diag(props.inertia_kg_m2).copy()

    def measure(
        self,
        command: WingbeatCommand,
        quaternion_wxyz: np.ndarray,
        velocity_m_s: np.ndarray,
        omega_rad_s: np.ndarray,
    ):
        """One sample at ``command`` with the body held at ``quaternion_wxyz`` in air
        moving as past a CoM flying at ``velocity_m_s`` (world) and a body rotating at
        ``omega_rad_s`` (world): a :class:`FreeSample`, or None where the body left the
        tether's hold (more than 60 deg from its pose)."""
        sim, data = self.sim, self.sim.data
        q0 = np.asarray(quaternion_wxyz, float)
        p0 = np.array([0.0, 0.0, 1.0])
        sim.reset(command=command, position_m=p0, quaternion_wxyz=q0)
        self.air.centre = np.array(data.subtree_com[self.vehicle.body_fuselage])
        self.air.r = np.asarray(velocity_m_s, float)
        self.air.omega = np.asarray(omega_rad_s, float)
        n = int(round(1.0 / (command.frequency_hz * sim.dt)))
        window = np.zeros((n, 12))
        total = np.zeros(12)
        err = np.empty(12)
        q0_conj = q0 * np.array([1.0, -1.0, -1.0, -1.0])
        settle = self.settle_cycles * n
        steps = settle + self.average_cycles * n + 1
        rec_t = np.zeros(steps - settle, dtype=np.int64)
        rows = np.zeros((steps - settle, len(STATE_COLUMNS)))
        wn = self.wn
        for k in range(steps):
            err[0:3] = data.qpos[0:3] - p0
            e = _quat_mul(q0_conj, data.qpos[3:7])
            err[3:6] = 2.0 * e[1:4] * (1.0 if e[0] >= 0.0 else -1.0)
            err[6:12] = data.qvel[0:6]
            slot = k % n
            total += err - window[slot]
            window[slot] = err
            mean = total / min(k + 1, n)
            data.qfrc_applied[0:3] = -self._gain_f * (wn * wn * mean[0:3] + 2.0 * wn * mean[6:9])
            data.qfrc_applied[3:6] = -self._gain_t * (wn * wn * mean[3:6] + 2.0 * wn * mean[9:12])
            if k < settle:
                sim.advance(1)
            else:
                sim.advance(1, record_every=1, rec_t=rec_t, rec_rows=rows, rec_start=k - settle)
            if sim.diverged or abs(e[0]) < math.cos(math.radians(30.0)):
                return None
        rot, v_com, rates, force, moment = free_flight_sample(rows, sim.dt, self.props)
        r_b = rot.T @ (v_com + self.air.r)
        omega_b = rot.T @ self.air.omega + rates
        return FreeSample(r_b, omega_b, force, moment, rot)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The wxyz quaternion product ``a b``."""
    return np.array(
        [
            a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
            a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
            a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
            a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
        ]
    )


def _least_squares(z, y, exponents, settings: FitSettings, rng) -> tuple[np.ndarray, dict]:
    """Ridge least squares of ``y`` (N, 6) on the monomials of ``z``, each load on the
    features of its mirror parity; the held-out samples' errors."""
    odd = exponents[:, list(MIRROR_ODD)].sum(axis=1) % 2 == 1
    order = rng.permutation(len(z))
    n_test = int(settings.holdout * len(z))
    test, train = order[:n_test], order[n_test:]
    a = design_matrix(z, exponents)
    coefficients = np.zeros((len(exponents), 6))
    for outputs, mask in ((LONGITUDINAL, ~odd), (LATERAL, odd)):
        at = a[train][:, mask]
        lhs = at.T @ at + settings.ridge * len(train) * np.eye(at.shape[1])
        coefficients[np.ix_(mask, outputs)] = np.linalg.solve(lhs, at.T @ y[train][:, outputs])
    error = a[test] @ coefficients - y[test]
    report = {
        "features": int(len(exponents)),
        "holdout": int(n_test),
        "rms_rel": dict(zip(LOAD_NAMES, np.sqrt(np.mean(error**2, axis=0)).tolist(), strict=True)),
        "max_rel": dict(zip(LOAD_NAMES, np.abs(error).max(axis=0).tolist(), strict=True)),
    }
    return coefficients, report


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """``v`` rotated by ``angle`` [rad] about the unit ``axis`` (Rodrigues)."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * (axis @ v) * (1.0 - c)


def _clip(c: np.ndarray, vehicle: VehicleConfig) -> np.ndarray:
    """A sampled command within the limits the controllers keep (:func:`clip_command`),
    with no pitch bias on a passive pitch joint (it has no servo to take one)."""
    out = clip_command(c, vehicle)
    if vehicle.joints.pitch == "passive":
        out[6] = out[7] = 0.0
    return out


def factor_table(exponents: np.ndarray) -> np.ndarray:
    """The monomials as a product chain, the compiled kernel's form of
    :func:`feature_exponents`: rows (k, parent, i) in an order where each parent comes
    first, meaning ``feature[k] = feature[parent] * [1, z_0, .., z_13][i]`` (the constant
    is its own parent, times the one). One multiply a monomial instead of three: every
    monomial of the set without one of its factors is in the set too (else ValueError).
    Kept per exponent table (an env builds a fleet at every reset)."""
    e = np.ascontiguousarray(exponents, dtype=np.int64)
    return _factor_table(e.tobytes(), e.shape).copy()


@functools.lru_cache(maxsize=16)
def _factor_table(data: bytes, shape: tuple[int, int]) -> np.ndarray:
    exponents = np.frombuffer(data, dtype=np.int64).reshape(shape)
    index = {tuple(e): k for k, e in enumerate(exponents)}
    rows = []
    for k in sorted(range(len(exponents)), key=lambda k: int(exponents[k].sum())):
        e = exponents[k].copy()
        if not e.any():
            rows.append((k, k, 0))
            continue
        i = int(np.flatnonzero(e)[-1])
        e[i] -= 1
        parent = index.get(tuple(e))
        if parent is None:
            raise ValueError(f"monomial {exponents[k].tolist()}: {e.tolist()} is not in the set")
        rows.append((k, parent, i + 1))
    return np.array(rows, dtype=np.int64)


# Constants of the fleet kernel's parameter vector.
_G, _RHO, _AREA, _CD, _DRAG_ON, _TAU = range(6)
_DRAG_OFFSET = 6  # (3)
_N_PARAMS = 9


@njit(cache=True, nogil=True)
def _quat_to_mat(q, out):
    w, x, y, z = q[0], q[1], q[2], q[3]
    out[0, 0] = 1 - 2 * (y * y + z * z)
    out[0, 1] = 2 * (x * y - w * z)
    out[0, 2] = 2 * (x * z + w * y)
    out[1, 0] = 2 * (x * y + w * z)
    out[1, 1] = 1 - 2 * (x * x + z * z)
    out[1, 2] = 2 * (y * z - w * x)
    out[2, 0] = 2 * (x * z - w * y)
    out[2, 1] = 2 * (y * z + w * x)
    out[2, 2] = 1 - 2 * (x * x + y * y)


# Reassociation lets the compiler vectorise the loads' sums (the step 1.7x faster); NaNs and
# infinities keep their meaning (no 'nnan'/'ninf'), so a diverged state still shows.
@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _derivative(
    s,
    cmd,
    cmd_vel,
    cmd_acc,
    wind,
    mass,
    inertia,
    inv_inertia,
    gain,
    model,
    zz,
    feat,
    rot,
    ds,
):
    """The state derivative ``ds`` (13) of one vehicle's CoM state ``s`` (position, wxyz
    quaternion, velocity, body rates) under command ``cmd`` (its first and second
    derivatives ``cmd_vel``, ``cmd_acc``) in ``wind`` [m/s]; ``model`` the fleet's
    constant arrays (``AveragedFleet._kernel_model``)."""
    params, factors, coef, scales, trim, coupling, rate_loads, _ = model
    q = s[3:7]
    _quat_to_mat(q, rot)
    w = s[10:13]
    # Scalars and the caller's scratch only: an array made here is a heap allocation at
    # every stage of every step.
    r0 = rot[0, 0] * (s[7] - wind[0]) + rot[1, 0] * (s[8] - wind[1]) + rot[2, 0] * (s[9] - wind[2])
    r1 = rot[0, 1] * (s[7] - wind[0]) + rot[1, 1] * (s[8] - wind[1]) + rot[2, 1] * (s[9] - wind[2])
    r2 = rot[0, 2] * (s[7] - wind[0]) + rot[1, 2] * (s[8] - wind[1]) + rot[2, 2] * (s[9] - wind[2])
    zz[0] = 1.0
    zz[1], zz[2], zz[3] = r0 / scales[0, 0], r1 / scales[0, 1], r2 / scales[0, 2]
    for i in range(3):
        zz[4 + i] = w[i] / scales[0, 3 + i]
    for k in range(cmd.size):
        zz[7 + k] = (cmd[k] - trim[k]) / scales[0, 6 + k]
    for i in range(6):  # air velocity and rates held inside the fitted envelope
        zz[1 + i] = min(max(zz[1 + i], scales[1, i]), scales[2, i])
    for r in range(factors.shape[0]):  # the product chain (factor_table); feat[const] is 1
        feat[factors[r, 0]] = feat[factors[r, 1]] * zz[factors[r, 2]]
    load = ds  # ds[0:6] holds the loads until the derivative is written (below)
    for j in range(6):  # coef (6, n): each sum runs along contiguous memory
        acc = 0.0
        for k in range(feat.size):
            acc += feat[k] * coef[j, k]
        for k in range(cmd.size):
            acc += rate_loads[j, k] * cmd_vel[k]
        load[j] = acc * gain[j]
    if params[_DRAG_ON] > 0.5:  # bluff-body drag at the fuselage's CoM (full model's)
        d = params[_DRAG_OFFSET : _DRAG_OFFSET + 3]
        vx = r0 + w[1] * d[2] - w[2] * d[1]
        vy = r1 + w[2] * d[0] - w[0] * d[2]
        vz = r2 + w[0] * d[1] - w[1] * d[0]
        k = (
            -0.5
            * params[_RHO]
            * params[_AREA]
            * params[_CD]
            * math.sqrt(vx * vx + vy * vy + vz * vz)
        )
        fx, fy, fz = k * vx, k * vy, k * vz
        load[0] += fx
        load[1] += fy
        load[2] += fz
        load[3] += d[1] * fz - d[2] * fy
        load[4] += d[2] * fx - d[0] * fz
        load[5] += d[0] * fy - d[1] * fx
    # The reaction to the wings' mean motion (AveragedModel.coupling). The state is the
    # CoM's and the fitted moments are about the CoM where the command puts it, so its
    # shift changes only where the fuselage is (_fuselage_rows), not the moments.
    for k in range(cmd.size):
        for j in range(3):
            load[3 + j] -= coupling[3 + j, k] * cmd_acc[k]
    f0, f1, f2 = load[0], load[1], load[2]
    # Euler: I dw/dt = M - w x (I w).
    iw0 = inertia[0, 0] * w[0] + inertia[0, 1] * w[1] + inertia[0, 2] * w[2]
    iw1 = inertia[1, 0] * w[0] + inertia[1, 1] * w[1] + inertia[1, 2] * w[2]
    iw2 = inertia[2, 0] * w[0] + inertia[2, 1] * w[1] + inertia[2, 2] * w[2]
    m0 = load[3] - (w[1] * iw2 - w[2] * iw1)
    m1 = load[4] - (w[2] * iw0 - w[0] * iw2)
    m2 = load[5] - (w[0] * iw1 - w[1] * iw0)
    for i in range(3):
        ds[7 + i] = (rot[i, 0] * f0 + rot[i, 1] * f1 + rot[i, 2] * f2) / mass
        ds[10 + i] = inv_inertia[i, 0] * m0 + inv_inertia[i, 1] * m1 + inv_inertia[i, 2] * m2
    ds[9] -= params[_G]
    for i in range(3):
        ds[i] = s[7 + i]
    # dq/dt = q (x) (0, w) / 2.
    ds[3] = -0.5 * (q[1] * w[0] + q[2] * w[1] + q[3] * w[2])
    ds[4] = 0.5 * (q[0] * w[0] + q[2] * w[2] - q[3] * w[1])
    ds[5] = 0.5 * (q[0] * w[1] + q[3] * w[0] - q[1] * w[2])
    ds[6] = 0.5 * (q[0] * w[2] + q[1] * w[1] - q[2] * w[0])


@njit(cache=True, nogil=True)
def _filter_acc(x, v, target, tau, out):
    """The command filter's second derivative: ``-(2/tau) v - (x - target)/tau^2``."""
    for k in range(x.size):
        out[k] = -2.0 * v[k] / tau - (x[k] - target[k]) / (tau * tau)


@njit(cache=True, nogil=True)
def _fleet_step(
    states,
    cmd_x,
    cmd_v,
    cmd_target,
    wind,
    masses,
    inertias,
    inv_inertias,
    gains,
    model,
    h,
):
    """One RK4 step of ``h`` [s] for every vehicle; the commands follow their filter
    exactly (its value and second derivative at each stage's time), the wind is held
    over the step."""
    params, factors = model[0], model[1]
    n_feat = factors.shape[0]
    zz = np.empty(1 + 6 + cmd_x.shape[1])
    feat = np.ones(n_feat)  # the constant monomial stays one (factor_table)
    rot = np.empty((3, 3))
    k1, k2, k3, k4 = np.empty(13), np.empty(13), np.empty(13), np.empty(13)
    tmp = np.empty(13)
    c_mid_x, c_mid_v = np.empty(cmd_x.shape[1]), np.empty(cmd_x.shape[1])
    c0, v0 = np.empty(cmd_x.shape[1]), np.empty(cmd_x.shape[1])
    acc0, acc_mid, acc1 = (
        np.empty(cmd_x.shape[1]),
        np.empty(cmd_x.shape[1]),
        np.empty(cmd_x.shape[1]),
    )
    tau = params[_TAU]
    for i in range(states.shape[0]):
        s = states[i]
        c0[:] = cmd_x[i]
        v0[:] = cmd_v[i]
        target = cmd_target[i]
        _filter_acc(c0, cmd_v[i], target, tau, acc0)
        c_mid_x[:] = cmd_x[i]
        c_mid_v[:] = cmd_v[i]
        filter_commands(c_mid_x, c_mid_v, target, 0.5 * h, tau)
        filter_commands(cmd_x[i], cmd_v[i], target, h, tau)
        _filter_acc(c_mid_x, c_mid_v, target, tau, acc_mid)
        _filter_acc(cmd_x[i], cmd_v[i], target, tau, acc1)
        a = (
            wind[i],
            masses[i],
            inertias[i],
            inv_inertias[i],
            gains[i],
            model,
            zz,
            feat,
            rot,
        )
        _derivative(s, c0, v0, acc0, *a, k1)
        for j in range(13):
            tmp[j] = s[j] + 0.5 * h * k1[j]
        _derivative(tmp, c_mid_x, c_mid_v, acc_mid, *a, k2)
        for j in range(13):
            tmp[j] = s[j] + 0.5 * h * k2[j]
        _derivative(tmp, c_mid_x, c_mid_v, acc_mid, *a, k3)
        for j in range(13):
            tmp[j] = s[j] + h * k3[j]
        _derivative(tmp, cmd_x[i], cmd_v[i], acc1, *a, k4)
        for j in range(13):
            s[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        norm = math.sqrt(s[3] ** 2 + s[4] ** 2 + s[5] ** 2 + s[6] ** 2)
        for j in range(3, 7):
            s[j] /= norm


@njit(cache=True, nogil=True)
def _fuselage_rows(states, com, coupling, cmd_x, cmd_v, trim, out):
    """The fuselage (origin) states ``out`` (n, 13) of CoM states ``states`` (n, 13): the
    CoM sits at ``c = com + J (u - trim)`` [m] from the origin in the body frame (``J``
    the first three rows of ``coupling``, ``u`` the filtered command ``cmd_x``), so the
    origin is at p - R c and moves at v - R (w x c + J du/dt)."""
    rot = np.empty((3, 3))
    c = np.empty(3)
    cd = np.empty(3)
    for i in range(states.shape[0]):
        s = states[i]
        _quat_to_mat(s[3:7], rot)
        for a in range(3):
            c[a] = com[a]
            cd[a] = 0.0
            for k in range(cmd_x.shape[1]):
                c[a] += coupling[a, k] * (cmd_x[i, k] - trim[k])
                cd[a] += coupling[a, k] * cmd_v[i, k]
        wc0 = s[11] * c[2] - s[12] * c[1] + cd[0]
        wc1 = s[12] * c[0] - s[10] * c[2] + cd[1]
        wc2 = s[10] * c[1] - s[11] * c[0] + cd[2]
        for a in range(3):
            out[i, a] = s[a] - (rot[a, 0] * c[0] + rot[a, 1] * c[1] + rot[a, 2] * c[2])
            out[i, 7 + a] = s[7 + a] - (rot[a, 0] * wc0 + rot[a, 1] * wc1 + rot[a, 2] * wc2)
        out[i, 3:7] = s[3:7]
        out[i, 10:13] = s[10:13]


@njit(cache=True, nogil=True)
def _fleet_run(
    states,
    cmd_x,
    cmd_v,
    cmd_target,
    wind,
    series,
    t0,
    fractal,
    fractal_params,
    masses,
    inertias,
    inv_inertias,
    gains,
    model,
    h,
    steps,
    record_every,
    rec,
    max_speed,
):
    """``steps`` RK4 steps of ``h`` [s] from time ``t0`` [s]; before each step that is a
    multiple of ``record_every`` (> 0), the fuselage states into the next ``rec`` slot.
    The wind: held at ``wind`` (n, 3) [m/s] when ``series`` has no rows; else, before
    step k, the fractal field (``fractal``: its kernel arrays, ``fractal_params`` its
    gain, mean x, y, z and curl flag) at each CoM plus the uniform ``series[k]``. Stops
    after a step that leaves a state non-finite or faster than ``max_speed`` [m/s];
    returns the steps run."""
    trim, coupling, com = model[4], model[5], model[7]
    perm, grad, inv_scales, amplitudes, drift, offsets = fractal
    gain, curl = fractal_params[0], fractal_params[4] > 0.5
    point, turb = np.empty((1, 3)), np.empty((1, 3))
    for k in range(steps):
        if record_every > 0 and k % record_every == 0:
            _fuselage_rows(states, com, coupling, cmd_x, cmd_v, trim, rec[k // record_every])
        if series.shape[0] > 0:
            for i in range(states.shape[0]):
                point[0] = states[i, 0:3]
                fractal_noise(
                    point, t0 + k * h, perm, grad, inv_scales, amplitudes, drift, offsets,
                    curl, turb,
                )  # fmt: skip
                for a in range(3):
                    wind[i, a] = fractal_params[1 + a] + gain * turb[0, a] + series[k, a]
        _fleet_step(
            states, cmd_x, cmd_v, cmd_target, wind, masses, inertias, inv_inertias, gains,
            model, h,
        )  # fmt: skip
        for i in range(states.shape[0]):
            s = states[i]
            v2 = s[7] * s[7] + s[8] * s[8] + s[9] * s[9]
            if not (v2 <= max_speed * max_speed) or not np.all(np.isfinite(s)):
                return k + 1
    return steps


_NO_FRACTAL = (
    np.zeros((3, 512), np.uint8),
    np.zeros((3, 512, 3)),
    np.zeros(0),
    np.zeros(0),
    np.zeros((0, 3)),
    np.zeros((0, 3)),
)


class AveragedFleet:
    """``n`` vehicles of one :class:`AveragedModel`, integrated together (RK4, step
    ``dt_s`` [s]) in compiled code. States are the fuselage's as the full model reports
    them (:meth:`set_state`, :meth:`fuselage`): origin position, wxyz quaternion, the
    origin's world velocity and body rates; inside, the CoM's. Per vehicle: ``masses``
    [kg], ``inertias`` [kg m^2] (body, about the CoM) and ``gains`` (6 factors on the fitted
    loads), for domain randomisation; commands (``CMD_*`` vectors) pass the full model's
    filter."""

    def __init__(self, model: AveragedModel, n: int, *, dt_s: float = 0.005):
        if n < 1:
            raise ValueError(f"n must be >= 1, not {n}")
        self.model, self.n, self.dt_s = model, n, dt_s
        self.states = np.zeros((n, 13))
        self.states[:, 3] = 1.0
        self.cmd_x = np.tile(model.trim_command, (n, 1))
        self.cmd_v = np.zeros((n, CMD_SIZE))
        self.cmd_target = self.cmd_x.copy()
        self.masses = np.full(n, model.mass_kg)
        self.inertias = np.tile(model.inertia_kg_m2, (n, 1, 1))
        self.gains = np.ones((n, 6))
        self._inv_of: np.ndarray | None = None
        self.time_s = 0.0
        p = np.zeros(_N_PARAMS)
        p[_G], p[_RHO] = model.gravity_m_s2, model.air_density_kg_m3
        p[_AREA], p[_CD] = model.frontal_area_m2, model.body_drag_coefficient
        p[_DRAG_ON], p[_TAU] = float(model.body_drag_on), model.command_time_constant_s
        p[_DRAG_OFFSET : _DRAG_OFFSET + 3] = model.drag_offset_m
        inputs = np.zeros((3, len(model.input_scales)))
        inputs[0] = model.input_scales
        inputs[1:, :6] = model.input_bounds
        # The model's constant arrays in the kernels' order (one tuple through them all):
        # params, factors, coefficients, input scales and bounds, trim, coupling, rate
        # loads, CoM.
        self._kernel_model = (
            p,
            factor_table(model.exponents),
            np.ascontiguousarray((model.coefficients * model.load_scales).T),
            inputs,
            np.ascontiguousarray(model.trim_command, dtype=float),
            np.ascontiguousarray(model.coupling, dtype=float),
            np.ascontiguousarray(model.rate_loads, dtype=float),
            np.asarray(model.com_offset_m, float),
        )

    def set_state(
        self, index, position_m, quaternion_wxyz, velocity_m_s, angular_velocity_rad_s, command=None
    ) -> None:
        """Vehicles ``index`` (an int, slice or index array) to the fuselage state given
        (arrays broadcast over them); ``command`` (default the hover trim) as settled."""
        q = np.atleast_2d(np.asarray(quaternion_wxyz, float))
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        rot = rotations(q)
        cmd = self.model.trim_command if command is None else np.asarray(command, float)
        # The CoM where the command puts it (as _fuselage_rows), the command settled.
        c = self.model.com_offset_m + (cmd - self.model.trim_command) @ self.model.coupling[0:3].T
        c = np.broadcast_to(c, (len(q), 3)) if c.ndim == 1 else c
        w = np.atleast_2d(np.asarray(angular_velocity_rad_s, float))
        s = np.empty((max(len(q), len(w), np.atleast_2d(position_m).shape[0]), 13))
        s[:, 0:3] = np.asarray(position_m, float) + np.einsum("nij,nj->ni", rot, c)
        s[:, 3:7] = q
        s[:, 7:10] = np.asarray(velocity_m_s, float) + np.einsum("nij,nj->ni", rot, np.cross(w, c))
        s[:, 10:13] = w
        self.states[index] = s
        self.cmd_x[index] = cmd
        self.cmd_target[index] = cmd
        self.cmd_v[index] = 0.0

    def perturb(
        self,
        index,
        fuselage,
        *,
        mass_factor: float = 1.0,
        inertia_factor: float = 1.0,
        load_gains=None,
    ) -> None:
        """Vehicles ``index``: the fuselage's mass and inertia (``fuselage``, the vehicle
        config's) scaled by the factors, the wings' kept; ``load_gains`` (6) on the fitted
        loads (Fx .. Mz), the fit's own error as randomisation."""
        m = self.model
        ixx, iyy, izz, ixy, ixz, iyz = fuselage.inertia_kgm2
        inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        self.masses[index] = m.mass_kg + (mass_factor - 1.0) * fuselage.mass_kg
        self.inertias[index] = m.inertia_kg_m2 + (inertia_factor - 1.0) * inertia
        if load_gains is not None:
            self.gains[index] = load_gains

    def set_command(self, commands) -> None:
        """Every vehicle's command target, (n, 8) or (8,) for all (``CMD_*`` order)."""
        self.cmd_target[:] = commands

    def _inverse_inertias(self) -> np.ndarray:
        """The inverses of ``inertias``, computed again only when they changed."""
        if self._inv_of is None or not np.array_equal(self._inv_of, self.inertias):
            self._inv_of = self.inertias.copy()
            self._inv = np.linalg.inv(self.inertias)
        return self._inv

    def run(
        self,
        steps: int,
        wind=None,
        fractal: FractalNoiseWind | None = None,
        *,
        record_every: int = 0,
        record: np.ndarray | None = None,
        max_speed_m_s: float = math.inf,
    ) -> int:
        """``steps`` steps of ``dt_s`` in one compiled call. The wind: without ``fractal``,
        ``wind`` held (None: still air, or (n, 3) / (3,) [m/s]); with it, the fractal field
        sampled at every CoM before each step (in the compiled loop, as the full model's
        kernel samples it) plus ``wind`` (steps, 3) [m/s], a spatially uniform part at each
        step's start (None: none). With ``record_every`` > 0, the fuselage states (13
        columns: position, wxyz quaternion, origin velocity, body rates) before every
        ``record_every``-th step go into ``record`` (at least ceil(steps / record_every),
        n, 13). Stops after a step that leaves a state non-finite or faster than
        ``max_speed_m_s``; returns the steps run."""
        if fractal is None:
            held = np.zeros((self.n, 3))
            if wind is not None:
                held[:] = wind  # a writable copy: the kernel fills it when sampling
            series, arrays = np.zeros((0, 3)), None
        else:
            held = np.zeros((self.n, 3))
            series = np.zeros((steps, 3)) if wind is None else np.asarray(wind, float)
            if series.shape != (steps, 3):
                raise ValueError(f"the uniform wind must be ({steps}, 3), not {series.shape}")
            arrays = fractal.kernel_arrays()
        frac, frac_params = (_NO_FRACTAL, np.zeros(5)) if arrays is None else (
            arrays[:6], arrays[6]
        )  # fmt: skip
        rec = np.empty((1, self.n, 13)) if record is None else record
        done = _fleet_run(
            self.states, self.cmd_x, self.cmd_v, self.cmd_target, held,
            np.ascontiguousarray(series), float(self.time_s), frac, frac_params, self.masses,
            self.inertias, self._inverse_inertias(), self.gains, self._kernel_model,
            float(self.dt_s), int(steps), int(record_every) if record is not None else 0, rec,
            float(max_speed_m_s),
        )  # fmt: skip
        self.time_s += done * self.dt_s
        return int(done)

    def run_each(
        self,
        steps: int,
        times_s: np.ndarray,
        winds: np.ndarray,
        field: FractalNoiseWind,
        *,
        onset_s: float,
        gust_s: float,
        record: np.ndarray,
        pool=None,
    ) -> None:
        """``steps`` steps of ``dt_s`` for vehicles each at its own time ``times_s`` (n,)
        [s] (advanced in place) and in its own wind: ``winds`` (n, 11), per vehicle the
        mean (3) [m/s], the turbulence std [m/s], its offset in ``field`` (3) [m], the
        gust's start [s] and peak (3) [m/s] (``_batch_run`` has the model). ``field``
        (drift zero) gives the turbulence's structure and ``record`` (steps, n, 13) the
        fuselage states after each step. ``pool`` (a ``concurrent.futures`` executor with
        ``_max_workers`` threads) splits the vehicles into that many slices that run at
        once: the kernel holds no GIL, and each vehicle's arithmetic is the same in any
        slice, so the results do not depend on the split."""
        arrays = field.kernel_arrays()
        frac, gain, curl = arrays[:6], float(arrays[6][0]), bool(arrays[6][4] > 0.5)
        inv = self._inverse_inertias()

        def run(lo: int, hi: int) -> None:
            _batch_run(
                self.states[lo:hi], self.cmd_x[lo:hi], self.cmd_v[lo:hi],
                self.cmd_target[lo:hi], self.masses[lo:hi], self.inertias[lo:hi], inv[lo:hi],
                self.gains[lo:hi], self._kernel_model, float(self.dt_s), int(steps),
                times_s[lo:hi], winds[lo:hi], frac, gain, curl, float(onset_s), float(gust_s),
                record[:, lo:hi],
            )  # fmt: skip

        parts = 1 if pool is None else min(pool._max_workers, self.n)
        edges = np.linspace(0, self.n, parts + 1).astype(int)
        if parts == 1:
            run(0, self.n)
        else:
            for f in [pool.submit(run, a, b) for a, b in itertools.pairwise(edges)]:
                f.result()

    def advance(self, steps: int, wind=None) -> None:
        """``steps`` steps of ``dt_s``; ``wind``: None (still air), an (n, 3) array [m/s]
        held, or a callable ``wind(points (n, 3) [m], t [s]) -> (n, 3)`` sampled at the CoMs
        at the start of every step (a :class:`~fwavsim.wind.base.WindField`'s ``sample``)."""
        if not callable(wind):
            self.run(steps, wind)
            return
        for _ in range(steps):
            self.run(1, wind(self.states[:, 0:3], self.time_s))

    def fuselage(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Fuselage positions [m], wxyz quaternions, origin velocities [m/s] (world) and
        body rates [rad/s], each (n, .)."""
        out = np.empty((self.n, 13))
        m = self._kernel_model
        _fuselage_rows(self.states, m[7], m[5], self.cmd_x, self.cmd_v, m[4], out)
        return out[:, 0:3], out[:, 3:7], out[:, 7:10], out[:, 10:13]


def rotations(q: np.ndarray) -> np.ndarray:
    """Body-to-world rotation matrices (n, 3, 3) of wxyz quaternions (n, 4)."""
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


# Columns of the per-vehicle wind table of :func:`batch_run` (BatchWind).
_W_MEAN, _W_SIGMA, _W_OFFSET, _W_GUST_START, _W_GUST_AMP = 0, 3, 4, 7, 8
_W_COLUMNS = 11


@njit(cache=True, nogil=True)
def _batch_run(
    states,
    cmd_x,
    cmd_v,
    cmd_target,
    masses,
    inertias,
    inv_inertias,
    gains,
    model,
    h,
    steps,
    times,
    winds,
    fractal,
    fractal_gain,
    curl,
    onset_s,
    gust_s,
    rec,
):
    """``steps`` RK4 steps of ``h`` [s] for vehicles each at its own time ``times`` [s]
    (advanced in place), each in its own wind (``winds`` rows, :data:`_W_COLUMNS`): a
    mean rising over ``onset_s`` [s] as ``(1 - cos)/2``, turbulence of std ``sigma`` from
    one shared fractal field (``fractal``: its kernel arrays without drift, unit std at
    ``fractal_gain``, its curl form with ``curl``) sampled at the CoM plus the vehicle's
    field ``offset`` [m] and carried with the mean (frozen turbulence), and a 1-cos gust
    of ``gust_s`` [s] from ``gust start`` of peak ``gust amp`` (3, world). After step k
    the fuselage states go into ``rec[k]``."""
    trim, coupling, com = model[4], model[5], model[7]
    perm, grad, inv_scales, amplitudes, drift, offsets = fractal
    n = states.shape[0]
    wind = np.zeros((n, 3))
    turb = np.empty((1, 3))
    point = np.empty((1, 3))
    for k in range(steps):
        for i in range(n):
            t = times[i] + k * h
            w = winds[i]
            ramp = 1.0
            if onset_s > 0.0 and t < onset_s:
                ramp = 0.5 * (1.0 - math.cos(math.pi * t / onset_s))
            x = (t - w[_W_GUST_START]) / gust_s
            gust = 0.5 * (1.0 - math.cos(2.0 * math.pi * x)) if 0.0 <= x <= 1.0 else 0.0
            if w[_W_SIGMA] > 0.0:
                for a in range(3):
                    point[0, a] = states[i, a] + w[_W_OFFSET + a] - w[_W_MEAN + a] * t
                fractal_noise(
                    point, t, perm, grad, inv_scales, amplitudes, drift, offsets, curl, turb
                )
                sigma = w[_W_SIGMA] * fractal_gain
            else:
                turb[0, :] = 0.0
                sigma = 0.0
            for a in range(3):
                wind[i, a] = ramp * w[_W_MEAN + a] + sigma * turb[0, a] + gust * w[_W_GUST_AMP + a]
        _fleet_step(
            states, cmd_x, cmd_v, cmd_target, wind, masses, inertias, inv_inertias, gains,
            model, h,
        )  # fmt: skip
        _fuselage_rows(states, com, coupling, cmd_x, cmd_v, trim, rec[k])
    for i in range(n):
        times[i] += steps * h
