"""Physics validation: each check computes a simulated quantity and compares it with an
analytic value or a published reference, with a stated tolerance. ``fwavsim validate``
prints them as a table; the tests assert them. References: ``docs/validation.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from fwavsim.aero import blade_element as B
from fwavsim.aero.coefficients import force_coefficients
from fwavsim.aero.isolated_wing import RHO, strip_forces
from fwavsim.aero.planform import Planform
from fwavsim.config.loader import load_vehicle, vehicle_with
from fwavsim.config.schema import VehicleConfig
from fwavsim.sim.records import CYCLE_COLUMNS
from fwavsim.sim.simulator import Simulator
from fwavsim.sim.trim import TetheredRig, trim, wing_motion
from fwavsim.vehicle.builder import build_vehicle

# Reference table (docs/validation.md, from the cited papers' formulas at these angles).
COEFFICIENT_TABLE = {
    "angles_deg": [0, 20, 30, 45, 60, 90],
    "dickinson1999": {
        "cl": [0.027, 1.140, 1.546, 1.805, 1.585, 0.101],
        "cd": [0.393, 0.591, 0.953, 1.704, 2.515, 3.461],
    },
    "whitney2010": {
        "cl": [0.0, 1.157, 1.559, 1.800, 1.559, 0.0],
        "cd": [0.400, 0.751, 1.150, 1.900, 2.650, 3.400],
    },
}


@dataclass
class Check:
    """One validation result: ``measured`` vs ``reference`` within ``tolerance``."""

    name: str
    measured: float
    reference: float
    tolerance: float
    kind: str  # "rel", "abs"
    source: str

    @property
    def error(self) -> float:
        diff = abs(self.measured - self.reference)
        return diff / abs(self.reference) if self.kind == "rel" else diff

    @property
    def passed(self) -> bool:
        return bool(self.error <= self.tolerance)


def _rectangular_wing(length=0.08, chord=0.02) -> tuple[Planform, np.ndarray]:
    return Planform(length, chord, "rectangular"), np.array([0.0, 1.0, 0.0])


def rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def check_coefficients() -> list[Check]:
    checks = []
    angles = np.radians(COEFFICIENT_TABLE["angles_deg"])
    for model in ("dickinson1999", "whitney2010"):
        cl, cd = force_coefficients(model, angles)
        ref = COEFFICIENT_TABLE[model]
        err = max(np.max(np.abs(cl - ref["cl"])), np.max(np.abs(cd - ref["cd"])))
        checks.append(
            Check(
                f"{model} C_L, C_D at 0-90 deg (max |error|)",
                float(err),
                0.0,
                1e-3,
                "abs",
                "reference sheet table (3 decimals)",
            )
        )
    # The other two against their closed forms (independent evaluation here).
    a = np.radians(np.linspace(0, 90, 19))
    for model, (fl, fd) in {
        "wang2004": (lambda x: 1.2 * np.sin(2 * x), lambda x: 1.4 - np.cos(2 * x)),
        "fwavsim": (lambda x: 1.8 * np.sin(2 * x), lambda x: 0.4 + 3.0 * (1 - np.cos(2 * x)) / 2),
    }.items():
        cl, cd = force_coefficients(model, a)
        err = max(np.max(np.abs(cl - fl(a))), np.max(np.abs(cd - fd(a))))
        checks.append(
            Check(
                f"{model} C_L, C_D closed form (max |error|)",
                float(err),
                0.0,
                1e-12,
                "abs",
                "Wang et al. 2004 / seed eq. (4) corrected",
            )
        )
    _, cd90 = force_coefficients("fwavsim", math.pi / 2, cd_min=0.4, cd_max=3.4)
    checks.append(
        Check(
            "fwavsim C_D(90 deg) = C_Dmax",
            float(cd90[0]),
            3.4,
            1e-12,
            "abs",
            "seed eq. (4) corrected",
        )
    )
    return checks


def check_translating_wing(alpha_deg: float = 30.0, speed: float = 3.0) -> list[Check]:
    """Rectangular wing at rest in uniform wind at angle of attack alpha:
    lift and drag = 0.5 rho S U^2 C_L,D(alpha)."""
    planform, _ = _rectangular_wing()
    alpha = math.radians(alpha_deg)
    # Wind in the chord-normal plane at angle alpha to the chord (c = -z, n = -x).
    wind = speed * (
        math.cos(alpha) * np.array([0, 0, -1.0]) + math.sin(alpha) * np.array([-1.0, 0, 0])
    )
    out, _ = strip_forces(planform, 10, np.eye(3), np.zeros(3), np.zeros(3), wind)
    cl, cd = force_coefficients("fwavsim", alpha)
    q = 0.5 * RHO * planform.area_m2 * speed**2
    src = "0.5 rho S U^2 C(alpha)"
    return [
        Check(
            f"translating wing lift at {alpha_deg:g} deg [N]",
            float(np.linalg.norm(out[B.OUT_LIFT : B.OUT_LIFT + 3])),
            q * cl[0],
            0.01,
            "rel",
            src,
        ),
        Check(
            f"translating wing drag at {alpha_deg:g} deg [N]",
            float(np.linalg.norm(out[B.OUT_DRAG : B.OUT_DRAG + 3])),
            q * cd[0],
            0.01,
            "rel",
            src,
        ),
    ]


def revolving_wing_lift(
    n: int, alpha_deg: float = 45.0, rate: float = 100.0, planform: Planform | None = None
) -> tuple[float, float]:
    """(blade-element lift, analytic 0.5 rho C_L phi_dot^2 S R^2 r2^2) of a wing revolving
    about the z axis through its base at ``rate`` [rad/s] and fixed angle of attack."""
    planform = planform or _rectangular_wing()[0]
    rot = rot_y(math.radians(90.0 - alpha_deg))
    out, _ = strip_forces(planform, n, rot, np.array([0.0, 0.0, rate]), np.zeros(3), np.zeros(3))
    cl, _ = force_coefficients("fwavsim", math.radians(alpha_deg))
    analytic = 0.5 * RHO * cl[0] * rate**2 * planform.second_moment_m4()
    return float(np.linalg.norm(out[B.OUT_LIFT : B.OUT_LIFT + 3])), float(analytic)


def check_revolving_wing() -> list[Check]:
    checks = []
    for n in (10, 20):
        sim, ref = revolving_wing_lift(n)
        checks.append(
            Check(
                f"revolving rectangular wing lift, N={n} [N]",
                sim,
                ref,
                0.01,
                "rel",
                "0.5 rho C phi_dot^2 S R^2 r2_hat^2 (Ellington)",
            )
        )
    beta = Planform(0.07, 0.0212, "beta", 0.451, 0.5331)
    sim, ref = revolving_wing_lift(40, planform=beta)
    checks.append(
        Check(
            "revolving beta wing lift, N=40 [N]",
            sim,
            ref,
            0.01,
            "rel",
            "Ellington 1984 beta planform",
        )
    )
    sim, ref = revolving_wing_lift(0)
    checks.append(
        Check(
            "single-element revolving lift [N]",
            sim,
            ref,
            1e-9,
            "rel",
            "eq. (1) at R r2_hat is exact for revolution",
        )
    )
    return checks


def check_added_mass(accel: float = 5.0, dt: float = 1e-4) -> Check:
    """Pure plunge (the normal does not turn): a flat plate accelerating normal to itself
    at ``accel``, also sliding along its chord and span through a steady wind, feels
    ``F = -m_a a_n`` with ``m_a = rho pi/4 c^2 R``, exactly (the backward difference of a
    linear velocity is exact)."""
    planform, _ = _rectangular_wing()
    normal = np.array([-1.0, 0.0, 0.0])
    wind = np.array([0.4, -0.3, 0.7])
    v0 = 0.5 * normal + np.array([0.0, 0.8, -1.2])  # plus spanwise and chordwise motion
    _, prev = strip_forces(planform, 10, np.eye(3), np.zeros(3), v0, wind, added_mass="impulse")
    out, _ = strip_forces(
        planform,
        10,
        np.eye(3),
        np.zeros(3),
        v0 + accel * dt * normal,
        wind,
        added_mass="impulse",
        prev=prev,
        dt=dt,
    )
    analytic = RHO * math.pi / 4 * planform.mean_chord_m**2 * planform.length_m * accel
    force = out[B.OUT_ADDED_MASS : B.OUT_ADDED_MASS + 3]
    measured = float(-force @ normal)
    return Check(
        "pure plunge: added-mass force = m_a a_n [N]",
        measured,
        analytic,
        1e-9,
        "rel",
        "m_a = rho pi/4 c^2 R (flat plate, potential flow)",
    )


@dataclass(frozen=True)
class PlateMotion:
    """Prescribed 2-D motion of a rectangular plate: the pitch axis surges along world x
    (``U(t) = surge sin(w t + surge_phase)``) and plunges along world z
    (``h(t) = plunge sin(w t)``) while the plate pitches about it (the wing's span, world y)
    by ``theta(t) = pitch_mean + pitch sin(w t + pitch_phase)``; SI units, rad."""

    frequency_hz: float = 25.0
    plunge_m: float = 0.02
    surge_m_s: float = 1.5
    surge_phase: float = 0.4
    pitch_mean: float = 0.3
    pitch: float = 0.8
    pitch_phase: float = 1.1

    def at(self, t: float):
        """theta, theta_dot, theta_ddot, V (3), V_dot (3) of the pitch axis at ``t`` [s]."""
        w = 2 * math.pi * self.frequency_hz
        a = w * t + self.pitch_phase
        theta = self.pitch_mean + self.pitch * math.sin(a)
        theta_d = self.pitch * w * math.cos(a)
        theta_dd = -self.pitch * w * w * math.sin(a)
        b = w * t + self.surge_phase
        v = np.array([self.surge_m_s * math.sin(b), 0.0, self.plunge_m * w * math.cos(w * t)])
        v_d = np.array(
            [self.surge_m_s * w * math.cos(b), 0.0, -self.plunge_m * w * w * math.sin(w * t)]
        )
        return theta, theta_d, theta_dd, v, v_d


def kirchhoff_plate_loads(
    motion: PlateMotion, t: float, chord: float, span: float, pitch_axis: float
) -> tuple[np.ndarray, float]:
    """Potential-flow (Kirchhoff) force [N] (world) and moment about the pitch axis [N m]
    (about the span, world y) on a 2-D flat plate of ``chord`` in ``motion``, times
    ``span``: added masses ``pi rho b^2`` normal and ``pi rho b^4 / 8`` in rotation about
    mid-chord (b = chord/2), moved to the pitch axis by the parallel-axis shift; written
    here from the analytic derivatives of the motion, independently of the kernel.

    Plate axes (the wing's): chord c = R_y(theta)(0, 0, -1), normal n = R_y(theta)(-1, 0, 0),
    span s = y with ``c x n = s``; pitch axis at ``pitch_axis`` of the chord from the
    leading edge, ``e = (1/2 - x0) c`` ahead of mid-chord along c.
    """
    b = chord / 2
    m22 = math.pi * RHO * b * b * span
    m66 = math.pi * RHO * b**4 / 8 * span
    e = (0.5 - pitch_axis) * chord
    theta, td, tdd, v, vd = motion.at(t)
    c_hat = np.array([-math.sin(theta), 0.0, -math.cos(theta)])
    n_hat = np.array([-math.cos(theta), 0.0, math.sin(theta)])
    u_n, u_c = float(v @ n_hat), float(v @ c_hat)
    u_n_dot = float(vd @ n_hat) - td * u_c  # dn/dt = -theta_dot c
    w_n = u_n + e * td  # normal velocity of mid-chord
    w_n_dot = u_n_dot + e * tdd
    force = -m22 * (w_n_dot * n_hat - w_n * td * c_hat)
    # -d/dt(impulse moment about the axis) - (v_axis x P).s: m22 e u_n + (m22 e^2 + m66) td.
    moment = -(m22 * e * u_n_dot + (m22 * e * e + m66) * tdd) - m22 * u_c * w_n
    return force, moment


def plate_added_mass_error(
    motion: PlateMotion | None = None,
    pitch_axis: float = 0.1,
    dt: float = 1e-4,
    n_strips: int = 4,
    lag: float = 0.5,
) -> tuple[float, float]:
    """RMS error of the kernel's added-mass force and hinge moment (span component) over
    one cycle of ``motion``, relative to the RMS of :func:`kirchhoff_plate_loads`.

    The kernel differences the impulse of this step and the last, which is the derivative
    at ``lag = 0.5`` step before the step's start; ``lag = 0`` compares with the analytic
    value at the step start instead (error of order ``omega dt / 2``).
    """
    motion = motion or PlateMotion()
    planform, span_axis = _rectangular_wing()
    steps = int(round(1.0 / (motion.frequency_hz * dt)))
    prev = None
    err_f, ref_f, err_m, ref_m = [], [], [], []
    for k in range(steps + 1):
        t = k * dt
        theta, td, _, v, _ = motion.at(t)
        out, prev = strip_forces(
            planform,
            n_strips,
            rot_y(theta),
            td * span_axis,
            v,
            np.zeros(3),
            added_mass="impulse",
            prev=prev,
            dt=dt,
            pitch_axis=pitch_axis,
        )
        if k == 0:
            continue
        f, m = kirchhoff_plate_loads(
            motion, t - lag * dt, planform.mean_chord_m, planform.length_m, pitch_axis
        )
        err_f.append(out[B.OUT_ADDED_MASS : B.OUT_ADDED_MASS + 3] - f)
        ref_f.append(f)
        err_m.append(out[B.OUT_AM_TORQUE + 1] - m)
        ref_m.append(m)
    return _rms(err_f) / _rms(ref_f), _rms(err_m) / _rms(ref_m)


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def check_added_mass_plate() -> list[Check]:
    """A 2-D flat plate pitching, plunging and surging: the kernel's added-mass force and
    moment against Kirchhoff's equations for the plate's added-mass tensor."""
    checks = []
    src = "Kirchhoff; plate added masses pi rho b^2, pi rho b^4/8 (parallel-axis shift)"
    for x0 in (0.0, 0.1, 0.5):
        ef, em = plate_added_mass_error(pitch_axis=x0)
        checks.append(
            Check(
                f"2-D plate, pitch axis {x0:g} c: added-mass force, RMS error/RMS",
                ef,
                0.0,
                0.01,
                "abs",
                src,
            )
        )
        checks.append(
            Check(
                f"2-D plate, pitch axis {x0:g} c: added-mass moment, RMS error/RMS",
                em,
                0.0,
                0.01,
                "abs",
                src,
            )
        )
    return checks


def _kinematics_variants() -> dict[str, tuple[str, dict, dict]]:
    """Periodic wingbeats for the zero-mean check: name -> (vehicle preset, wingbeat
    shape fields, command fields). All but the first have periods that are not a whole
    number of 1e-4 s steps."""
    rad = math.radians
    return {
        "sinusoid, 25 Hz (400 steps)": ("fwavsim-default", {}, {}),
        "triangle K 0.9, square pitch, 23.7 Hz": (
            "fwavsim-default",
            {"stroke_waveform": "triangle", "stroke_shape": 0.9, "pitch_shape": 4.0},
            {"frequency_hz": 23.7},
        ),
        "split-cycle 0.62, 26.3 Hz": (
            "fwavsim-default",
            {},
            {"split_cycle": 0.62, "frequency_hz": 26.3},
        ),
        "stroke bias 12 deg, rotation advanced 15 deg, 23.7 Hz": (
            "fwavsim-default",
            {"rotation_phase_deg": 15.0},
            {"bias_rad": rad(12.0), "frequency_hz": 23.7},
        ),
        "elevation 15 deg figure-eight, 27.1 Hz": (
            "fwavsim-default",
            {"elevation_amplitude_deg": 15.0, "elevation_harmonic": 2, "elevation_phase_deg": 30.0},
            {"frequency_hz": 27.1},
        ),
        "elevation 10 deg oval, differential amplitude 6 deg, 24.4 Hz": (
            "fwavsim-default",
            {"elevation_amplitude_deg": 10.0, "elevation_harmonic": 1},
            {"differential_amplitude_rad": rad(6.0), "frequency_hz": 24.4},
        ),
        "passive pitch (purdue-hummingbird-passive), 31.3 Hz": (
            "purdue-hummingbird-passive",
            {},
            {"frequency_hz": 31.3},
        ),
    }


def added_mass_means(
    vehicle: VehicleConfig, command=None, *, settle_cycles: int = 4, average_cycles: int = 3
) -> tuple[float, float]:
    """Largest |cycle-mean added-mass force| / W and |hinge moment| / (W R) over both
    wings and all components, tethered at ``command`` (default: the nominal wingbeat)."""
    rig = TetheredRig(vehicle)
    cmd = command if command is not None else rig.sim.command
    row = rig.cycle_mean(cmd, settle_cycles=settle_cycles, average_cycles=average_cycles).row
    weight = vehicle.total_mass_kg * 9.81
    force = [row[CYCLE_COLUMNS.index(f"added_mass_{w}_{a}")] for w in "lr" for a in "xyz"]
    moment = [row[CYCLE_COLUMNS.index(f"added_mass_torque_{w}_{a}")] for w in "lr" for a in "xyz"]
    return (
        float(np.max(np.abs(force))) / weight,
        float(np.max(np.abs(moment))) / (weight * vehicle.wing.length_m),
    )


def check_added_mass_zero_mean() -> list[Check]:
    """Tethered, over periodic wingbeats: the fluid impulse is periodic, so the cycle-mean
    added-mass force and moment about the hinge vanish (within 1e-4 of W and W R)."""
    from fwavsim.sim.simulator import nominal_command

    checks = []
    src = "potential flow: periodic impulse, zero mean"
    for name, (preset, shape, command) in _kinematics_variants().items():
        vehicle = vehicle_with(load_vehicle(preset), {"wingbeat": shape})
        cmd = replace(nominal_command(build_vehicle(vehicle, fixed_base=True)), **command)
        force, moment = added_mass_means(vehicle, cmd)
        checks.append(Check(f"{name}: |mean added-mass force|/W", force, 0.0, 1e-4, "abs", src))
        checks.append(
            Check(f"{name}: |mean added-mass hinge moment|/(W R)", moment, 0.0, 1e-4, "abs", src)
        )
    return checks


def tethered_means(vehicle: VehicleConfig, command=None, dt_s: float = 1e-4):
    rig = TetheredRig(vehicle, dt_s=dt_s)
    cmd = command if command is not None else rig.sim.command
    return rig, rig.cycle_mean(cmd)


def check_symmetry(vehicle: VehicleConfig) -> list[Check]:
    """Symmetric flapping in still air: zero mean side/forward force, roll and yaw; the
    signs of the roll and pitch moments from differential amplitude and stroke bias."""
    rig, mean = tethered_means(vehicle)
    weight = vehicle.total_mass_kg * 9.81
    scale = weight * vehicle.wing.length_m
    cmd = rig.sim.command
    roll = rig.cycle_mean(replace(cmd, differential_amplitude_rad=math.radians(4))).torque_nm[0]
    pitch = rig.cycle_mean(replace(cmd, bias_rad=math.radians(4))).torque_nm[1]
    src = "mirror symmetry"
    return [
        Check("symmetric: |mean Fx|/W", abs(mean.force_n[0]) / weight, 0.0, 1e-3, "abs", src),
        Check("symmetric: |mean Fy|/W", abs(mean.force_n[1]) / weight, 0.0, 1e-9, "abs", src),
        Check(
            "symmetric: |mean roll|/(W R)", abs(mean.torque_nm[0]) / scale, 0.0, 1e-9, "abs", src
        ),
        Check("symmetric: |mean yaw|/(W R)", abs(mean.torque_nm[2]) / scale, 0.0, 1e-9, "abs", src),
        Check(
            "left amplitude > right: roll moment > 0 (sign)",
            float(np.sign(roll)),
            1.0,
            0.0,
            "abs",
            "more lift on the left (+y) wing rolls about +x",
        ),
        Check(
            "forward stroke bias: pitch moment < 0 (nose up, sign)",
            float(np.sign(pitch)),
            -1.0,
            0.0,
            "abs",
            "lift ahead of the CoM pitches the nose up",
        ),
    ]


def _com(sim: Simulator) -> np.ndarray:
    return sim.data.subtree_com[sim.vehicle.body_fuselage].copy()


def check_free_fall(vehicle: VehicleConfig, duration: float = 0.5) -> Check:
    """Aerodynamics off: the centre of mass accelerates at g. The CoM height is fitted
    with a quadratic (the flapping wings give the CoM an initial velocity)."""
    cfg = vehicle.model_copy(
        update={"aero": vehicle.aero.model_copy(update={"enabled": False, "body_drag": False})}
    )
    sim = Simulator(build_vehicle(cfg, ground=False, base_position_m=(0, 0, 10.0)))
    n = int(round(duration / sim.dt))
    t, z = np.zeros(n), np.zeros(n)
    for k in range(n):
        sim.step()  # mj_step1 inside: subtree_com is that of the step start
        t[k], z[k] = (sim.tick - 1) * sim.dt, _com(sim)[2]
    accel = 2.0 * np.polyfit(t, z, 2)[0]
    return Check(
        "free fall, aero off: CoM acceleration [m/s^2]",
        float(-accel),
        9.81,
        1e-3,
        "rel",
        "g (internal wing forces cannot move the CoM)",
    )


def check_terminal_velocity(vehicle: VehicleConfig, duration: float = 6.0) -> Check:
    """Body drag only: terminal speed sqrt(2 m g / (rho S C_D))."""
    cfg = vehicle.model_copy(
        update={"aero": vehicle.aero.model_copy(update={"enabled": False, "body_drag": True})}
    )
    sim = Simulator(build_vehicle(cfg, ground=False, base_position_m=(0, 0, 500.0)))
    sim.run(int(round(duration / sim.dt)))
    f = cfg.fuselage
    analytic = math.sqrt(
        2 * cfg.total_mass_kg * 9.81 / (RHO * f.frontal_area_m2 * f.drag_coefficient)
    )
    measured = float(-sim.data.qvel[2])
    return Check(
        "body-drag terminal velocity [m/s]",
        measured,
        analytic,
        0.01,
        "rel",
        "sqrt(2 m g / (rho S C_D)), seed eq. (3)",
    )


def timestep_lift(vehicle: VehicleConfig, dt_s: float, command=None) -> float:
    _, mean = tethered_means(vehicle, command, dt_s)
    return float(mean.force_n[2])


def check_timestep(vehicle: VehicleConfig, dt_s: float = 1e-4, command=None) -> Check:
    """Cycle-mean lift at the default dt within 1 % of the dt/4 result."""
    coarse = timestep_lift(vehicle, dt_s, command)
    fine = timestep_lift(vehicle, dt_s / 4, command)
    return Check(
        f"{vehicle.name}: cycle-mean lift at dt={dt_s:g} s vs dt/4 [N]",
        coarse,
        fine,
        0.01,
        "rel",
        "timestep convergence",
    )


def strip_lift(vehicle: VehicleConfig, n: int) -> float:
    cfg = vehicle.model_copy(update={"aero": vehicle.aero.model_copy(update={"n_strips": n})})
    return float(tethered_means(cfg)[1].force_n[2])


def check_strip_convergence(
    vehicle: VehicleConfig, n: int | None = None, n_ref: int = 160, tolerance: float = 0.003
) -> Check:
    """Cycle-mean lift with ``n`` strips (default: the vehicle's own) vs ``n_ref``; the
    default strip count is chosen so that this is within 0.3 % (docs/aerodynamics.md)."""
    n = vehicle.aero.n_strips if n is None else n
    return Check(
        f"cycle-mean lift, N={n} vs N={n_ref} strips [N]",
        strip_lift(vehicle, n),
        strip_lift(vehicle, n_ref),
        tolerance,
        "rel",
        "strip convergence",
    )


def check_trim(vehicle: VehicleConfig) -> Check:
    """Trimmed cycle-mean vertical force, re-measured in a fresh tethered rig, vs weight."""
    result = trim(vehicle, derivatives=False)
    _, mean = tethered_means(vehicle, result.command)
    weight = vehicle.total_mass_kg * 9.81
    return Check(
        f"trimmed {vehicle.name}: cycle-mean lift [N]",
        float(mean.force_n[2]),
        weight,
        0.02,
        "rel",
        "hover: mean vertical force = weight",
    )


def passive_energy_account(vehicle: VehicleConfig, command, cycles: int = 2) -> dict[str, float]:
    """Mean powers [W] over ``cycles`` wingbeats after the transients, tethered at
    ``command``: ``servo`` and ``aero`` (the recorded channels) and ``passive``, the power
    the passive joints' spring, damper and stops draw from the wings (their generalised
    forces, MuJoCo's ``qfrc_passive + qfrc_constraint``, times the mid-step joint rate),
    stepped here one step at a time."""
    sim = TetheredRig(vehicle).settled(command)
    vm = sim.vehicle
    dofs = vm.joint_dof[vm.joint_actuator < 0]
    n = int(round(cycles / (command.frequency_hz * sim.dt)))
    servo = aero = passive = 0.0
    for _ in range(n):
        before = sim.data.qvel[dofs].copy()
        sim.step()
        loads = sim.loads()
        servo += float(loads.joint_power_w.sum())
        aero += loads.left.power_w + loads.right.power_w
        force = sim.data.qfrc_passive[dofs] + sim.data.qfrc_constraint[dofs]
        passive -= float(force @ (0.5 * (before + sim.data.qvel[dofs])))
    return {"servo": servo / n, "aero": aero / n, "passive": passive / n}


def added_mass_work_share(vehicle: VehicleConfig, command=None, dt_s: float = 1e-4) -> float:
    """The added-mass loads' cycle-mean power over the wings' aerodynamic power, tethered at
    ``command`` (default: the nominal wingbeat), stepped here one step at a time with the
    kernel's mid-step velocities. Potential flow says 0 (the fluid's kinetic energy returns
    every wingbeat); the explicit, one-step-late loads do net work of first order in dt."""
    rig = TetheredRig(vehicle, dt_s=dt_s)
    cmd = command if command is not None else rig.sim.command
    sim = rig.settled(cmd)
    d, vm = sim.data, sim.vehicle
    root = sim.model.body_rootid[vm.body_fuselage]
    n = int(round(1.0 / (cmd.frequency_hz * sim.dt)))
    added = aero = 0.0
    prev = None
    for _ in range(n + 1):
        sim.step()  # the loads of the step just run, MuJoCo's kinematics of its start
        loads = sim.loads()
        vel = []
        for side in ("left", "right"):
            b = vm.body_wing[side]
            omega = d.cvel[b, 0:3].copy()
            vel.append((d.cvel[b, 3:6] + np.cross(omega, d.xpos[b] - d.subtree_com[root]), omega))
        if prev is not None:
            for wing, (v, w), (v0, w0) in zip((loads.left, loads.right), vel, prev):
                v_mid, w_mid = 1.5 * v - 0.5 * v0, 1.5 * w - 0.5 * w0
                added -= wing.added_mass_n @ v_mid + wing.added_mass_torque_nm @ w_mid
                aero += wing.power_w
        prev = vel
    return added / aero


def check_power_balance() -> list[Check]:
    """At hover the servos' cycle-mean power equals the wings' aerodynamic power (the
    wings' kinetic energy returns every wingbeat), plus, with a passive pitch joint, what
    its stops and damper dissipate."""
    checks = []
    src = "energy: servo = aero + d(KE)/dt, zero over a cycle"
    for name in ("fwavsim-default", "purdue-hummingbird"):
        result = trim(load_vehicle(name), derivatives=False)
        p = result.power
        checks.append(
            Check(
                f"trimmed {name}: cycle-mean servo power [W]", p.servo_w, p.aero_w, 0.01, "rel", src
            )
        )
    vehicle = load_vehicle("purdue-hummingbird-passive")
    result = trim(vehicle, derivatives=False)
    e = passive_energy_account(vehicle, result.command)
    checks.append(
        Check(
            f"trimmed {vehicle.name}: servo power [W] vs aero + passive joints",
            e["servo"],
            e["aero"] + e["passive"],
            0.01,
            "rel",
            src + " + stop and damper dissipation",
        )
    )
    return checks


def check_passive_pitch() -> list[Check]:
    """Passive pitch: a stiff spring keeps the wing near its rest angle; the published free
    hinge with +-45 deg stops pitches to the stops at mid-stroke; the cycle-mean lift
    converges in dt as the driven joints' does (1 % at dt vs dt/4)."""
    vehicle = load_vehicle("purdue-hummingbird-passive")
    result = trim(vehicle, derivatives=False)
    stiff = vehicle_with(vehicle, {"joints": {"pitch_stiffness_nm_per_rad": 0.2}})
    stiff_motion = wing_motion(TetheredRig(stiff).wingbeat_rows(result.command))
    lo, hi = vehicle.joints.pitch_stops
    return [
        Check(
            "passive pitch, stiff spring (0.2 N m/rad): peak |pitch| [deg]",
            stiff_motion.pitch_peak_deg,
            0.0,
            3.0,
            "abs",
            "a stiff spring holds the rest angle",
        ),
        Check(
            f"trimmed {vehicle.name}: mid-stroke pitch [deg]",
            result.wing.pitch_midstroke_deg,
            0.5 * (hi - lo),
            5.0,
            "abs",
            "Tu et al. 2019, flappy: passive pitch limited to +-45 deg (the stops)",
        ),
        check_timestep(vehicle, command=result.command),
    ]


def check_reproducible(duration_s: float = 0.3) -> Check:
    """The same config and seed, run twice, give byte-identical files."""
    import filecmp
    import tempfile
    from pathlib import Path

    from fwavsim.config.loader import load_episode
    from fwavsim.pipeline import run_config

    cfg = load_episode().model_copy(update={"duration_s": duration_s})
    with tempfile.TemporaryDirectory() as tmp:
        run_config(cfg, Path(tmp) / "a")
        run_config(cfg, Path(tmp) / "b")
        a, b = Path(tmp) / "a" / "episode_0000", Path(tmp) / "b" / "episode_0000"
        names = sorted(p.name for p in a.iterdir())
        differing = [n for n in names if not filecmp.cmp(a / n, b / n, shallow=False)]
    return Check(
        f"same config + seed: differing files of {len(names)}",
        float(len(differing)),
        0.0,
        0.0,
        "abs",
        "reproducibility",
    )


def check_default_episode() -> Check:
    """The embedded default episode flies its whole duration."""
    from fwavsim.config.loader import load_episode
    from fwavsim.pipeline import build_episode
    from fwavsim.sim.episode import run_episode

    cfg = load_episode()
    setup = build_episode(cfg)
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [])
    return Check(
        f"default episode flown [s] ({summary.termination_reason})",
        summary.duration_s,
        cfg.duration_s,
        0.0,
        "abs",
        "no crash, no limit reached",
    )


CHECKS: dict[str, Callable[[], list[Check]]] = {
    "coefficients": check_coefficients,
    "translating wing": lambda: check_translating_wing(30.0) + check_translating_wing(60.0),
    "revolving wing": check_revolving_wing,
    "added mass": lambda: [
        check_added_mass(),
        *check_added_mass_plate(),
        *check_added_mass_zero_mean(),
    ],
    "symmetry": lambda: check_symmetry(load_vehicle("fwavsim-default")),
    "free fall": lambda: [check_free_fall(load_vehicle("fwavsim-default"))],
    "terminal velocity": lambda: [check_terminal_velocity(load_vehicle("fwavsim-default"))],
    "timestep": lambda: [check_timestep(load_vehicle("purdue-hummingbird"))],
    "strips": lambda: [
        check_strip_convergence(load_vehicle(name))
        for name in ("purdue-hummingbird", "colibri", "fwavsim-default")
    ],
    "trim": lambda: [check_trim(load_vehicle("purdue-hummingbird"))],
    "passive pitch": check_passive_pitch,
    "power": check_power_balance,
    "reproducibility": lambda: [check_reproducible()],
    "default episode": lambda: [check_default_episode()],
}


def run_all(progress: Callable[[str], None] | None = None) -> list[Check]:
    results = []
    for name, fn in CHECKS.items():
        if progress is not None:
            progress(name)
        results.extend(fn())
    return results
