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
from fwavsim.aero.coefficients import COEFFICIENT_MODELS, force_coefficients
from fwavsim.aero.planform import Planform
from fwavsim.config.loader import load_vehicle
from fwavsim.config.schema import VehicleConfig
from fwavsim.sim.simulator import Simulator
from fwavsim.sim.trim import TetheredRig, trim
from fwavsim.vehicle.builder import build_vehicle

RHO = 1.225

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


def strip_forces(
    planform: Planform,
    n: int,
    rot: np.ndarray,
    ang_vel,
    lin_vel,
    wind,
    model: str = "fwavsim",
    *,
    rotational: bool = False,
    added_mass: bool = False,
    prev_vn: np.ndarray | None = None,
    dt: float = 1e-4,
    pitch_axis: float = 0.25,
    cp_fraction: float = 0.25,
) -> tuple[np.ndarray, np.ndarray]:
    """Blade-element output of a left-type wing (span +y, chord -z in its frame) with its
    base at the origin, for unit tests and validation. Returns (out vector, prev_vn)."""
    strips = planform.strips(n) if n > 0 else planform.single_element()
    span, chord_dir = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0])
    r = np.append(strips.r, strips.r[-1])
    c = np.append(strips.chord, strips.chord[-1])
    cp = r[:, None] * span + ((cp_fraction - pitch_axis) * c)[:, None] * chord_dir
    mid = r[:, None] * span + ((0.5 - pitch_axis) * c)[:, None] * chord_dir
    axes = np.array([span, chord_dir, np.cross(span, chord_dir)])
    params = np.array(
        [RHO, COEFFICIENT_MODELS[model].model_id, 1.8, 0.4, 3.4, float(rotational), -1.0,
         pitch_axis, float(added_mass)]
    )  # fmt: skip
    out = np.zeros(B.WING_OUT_SIZE)
    has_prev = prev_vn is not None
    prev = np.zeros(strips.n) if prev_vn is None else prev_vn.copy()
    B.wing_forces(
        np.zeros(3), np.ascontiguousarray(rot, dtype=float).reshape(9),
        np.asarray(lin_vel, float), np.asarray(ang_vel, float), np.zeros(3), axes, cp, mid,
        strips.chord.copy(), strips.area.copy(), np.tile(np.asarray(wind, float), (strips.n + 1, 1)),
        params, prev, has_prev, dt, np.zeros(3), out,
    )  # fmt: skip
    return out, prev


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
        checks.append(Check(f"{model} C_L, C_D at 0-90 deg (max |error|)", float(err), 0.0,
                            1e-3, "abs", "reference sheet table (3 decimals)"))  # fmt: skip
    # The other two against their closed forms (independent evaluation here).
    a = np.radians(np.linspace(0, 90, 19))
    for model, (fl, fd) in {
        "wang2004": (lambda x: 1.2 * np.sin(2 * x), lambda x: 1.4 - np.cos(2 * x)),
        "fwavsim": (lambda x: 1.8 * np.sin(2 * x), lambda x: 0.4 + 3.0 * (1 - np.cos(2 * x)) / 2),
    }.items():
        cl, cd = force_coefficients(model, a)
        err = max(np.max(np.abs(cl - fl(a))), np.max(np.abs(cd - fd(a))))
        checks.append(Check(f"{model} C_L, C_D closed form (max |error|)", float(err), 0.0,
                            1e-12, "abs", "Wang et al. 2004 / seed eq. (4) corrected"))  # fmt: skip
    _, cd90 = force_coefficients("fwavsim", math.pi / 2, cd_min=0.4, cd_max=3.4)
    checks.append(Check("fwavsim C_D(90 deg) = C_Dmax", float(cd90[0]), 3.4, 1e-12, "abs",
                        "seed eq. (4) corrected"))  # fmt: skip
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
        Check(f"translating wing lift at {alpha_deg:g} deg [N]",
              float(np.linalg.norm(out[B.OUT_LIFT:B.OUT_LIFT + 3])), q * cl[0], 0.01, "rel", src),
        Check(f"translating wing drag at {alpha_deg:g} deg [N]",
              float(np.linalg.norm(out[B.OUT_DRAG:B.OUT_DRAG + 3])), q * cd[0], 0.01, "rel", src),
    ]  # fmt: skip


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
        checks.append(Check(f"revolving rectangular wing lift, N={n} [N]", sim, ref, 0.01,
                            "rel", "0.5 rho C phi_dot^2 S R^2 r2_hat^2 (Ellington)"))  # fmt: skip
    beta = Planform(0.07, 0.0212, "beta", 0.451, 0.5331)
    sim, ref = revolving_wing_lift(40, planform=beta)
    checks.append(Check("revolving beta wing lift, N=40 [N]", sim, ref, 0.01, "rel",
                        "Ellington 1984 beta planform"))  # fmt: skip
    sim, ref = revolving_wing_lift(0)
    checks.append(Check("single-element revolving lift [N]", sim, ref, 1e-9, "rel",
                        "eq. (1) at R r2_hat is exact for revolution"))  # fmt: skip
    return checks


def check_added_mass(accel: float = 5.0, dt: float = 1e-4) -> Check:
    """Flat plate translating normal to itself with acceleration a: F = -rho pi/4 c^2 R a."""
    planform, _ = _rectangular_wing()
    normal = np.array([-1.0, 0.0, 0.0])
    v0 = 0.5 * normal
    _, prev = strip_forces(planform, 10, np.eye(3), np.zeros(3), v0, np.zeros(3), added_mass=True)
    out, _ = strip_forces(planform, 10, np.eye(3), np.zeros(3), v0 + accel * dt * normal,
                          np.zeros(3), added_mass=True, prev_vn=prev, dt=dt)  # fmt: skip
    analytic = RHO * math.pi / 4 * planform.mean_chord_m**2 * planform.length_m * accel
    measured = float(-out[B.OUT_ADDED_MASS : B.OUT_ADDED_MASS + 3] @ normal)
    return Check("flat-plate added-mass force [N]", measured, analytic, 1e-6, "rel",
                 "Sane & Dickinson 2001: m_a = rho pi/4 c^2 span")  # fmt: skip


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
        Check("symmetric: |mean roll|/(W R)", abs(mean.torque_nm[0]) / scale, 0.0, 1e-9, "abs", src),
        Check("symmetric: |mean yaw|/(W R)", abs(mean.torque_nm[2]) / scale, 0.0, 1e-9, "abs", src),
        Check("left amplitude > right: roll moment > 0 (sign)", float(np.sign(roll)), 1.0, 0.0,
              "abs", "more lift on the left (+y) wing rolls about +x"),
        Check("forward stroke bias: pitch moment < 0 (nose up, sign)", float(np.sign(pitch)),
              -1.0, 0.0, "abs", "lift ahead of the CoM pitches the nose up"),
    ]  # fmt: skip


def _com(sim: Simulator) -> np.ndarray:
    return sim.data.subtree_com[sim.vehicle.body_fuselage].copy()


def check_free_fall(vehicle: VehicleConfig, duration: float = 0.5) -> Check:
    """Aerodynamics off: the centre of mass accelerates at g. The CoM height is fitted
    with a quadratic (the flapping wings give the CoM an initial velocity)."""
    cfg = vehicle.model_copy(update={"aero": vehicle.aero.model_copy(
        update={"enabled": False, "body_drag": False})})  # fmt: skip
    sim = Simulator(build_vehicle(cfg, ground=False, base_position_m=(0, 0, 10.0)))
    n = int(round(duration / sim.dt))
    t, z = np.zeros(n), np.zeros(n)
    for k in range(n):
        sim.step()  # mj_step1 inside: subtree_com is that of the step start
        t[k], z[k] = (sim.tick - 1) * sim.dt, _com(sim)[2]
    accel = 2.0 * np.polyfit(t, z, 2)[0]
    return Check("free fall, aero off: CoM acceleration [m/s^2]", float(-accel), 9.81, 1e-3,
                 "rel", "g (internal wing forces cannot move the CoM)")  # fmt: skip


def check_terminal_velocity(vehicle: VehicleConfig, duration: float = 6.0) -> Check:
    """Body drag only: terminal speed sqrt(2 m g / (rho S C_D))."""
    cfg = vehicle.model_copy(update={"aero": vehicle.aero.model_copy(
        update={"enabled": False, "body_drag": True})})  # fmt: skip
    sim = Simulator(build_vehicle(cfg, ground=False, base_position_m=(0, 0, 500.0)))
    sim.run(int(round(duration / sim.dt)))
    f = cfg.fuselage
    analytic = math.sqrt(
        2 * cfg.total_mass_kg * 9.81 / (RHO * f.frontal_area_m2 * f.drag_coefficient)
    )
    measured = float(-sim.data.qvel[2])
    return Check("body-drag terminal velocity [m/s]", measured, analytic, 0.01, "rel",
                 "sqrt(2 m g / (rho S C_D)), seed eq. (3)")  # fmt: skip


def timestep_lift(vehicle: VehicleConfig, dt_s: float, command=None) -> float:
    _, mean = tethered_means(vehicle, command, dt_s)
    return float(mean.force_n[2])


def check_timestep(vehicle: VehicleConfig, dt_s: float = 1e-4) -> Check:
    """Cycle-mean lift at the default dt within 1 % of the dt/4 result."""
    coarse = timestep_lift(vehicle, dt_s)
    fine = timestep_lift(vehicle, dt_s / 4)
    return Check(f"cycle-mean lift at dt={dt_s:g} s vs dt/4 [N]", coarse, fine, 0.01, "rel",
                 "timestep convergence")  # fmt: skip


def strip_lift(vehicle: VehicleConfig, n: int) -> float:
    cfg = vehicle.model_copy(update={"aero": vehicle.aero.model_copy(update={"n_strips": n})})
    return float(tethered_means(cfg)[1].force_n[2])


def check_strip_convergence(
    vehicle: VehicleConfig, n: int | None = None, n_ref: int = 160, tolerance: float = 0.003
) -> Check:
    """Cycle-mean lift with ``n`` strips (default: the vehicle's own) vs ``n_ref``; the
    default strip count is chosen so that this is within 0.3 % (docs/aerodynamics.md)."""
    n = vehicle.aero.n_strips if n is None else n
    return Check(f"cycle-mean lift, N={n} vs N={n_ref} strips [N]", strip_lift(vehicle, n),
                 strip_lift(vehicle, n_ref), tolerance, "rel", "strip convergence")  # fmt: skip


def check_trim(vehicle: VehicleConfig) -> Check:
    """Trimmed cycle-mean vertical force, re-measured in a fresh tethered rig, vs weight."""
    result = trim(vehicle, derivatives=False)
    _, mean = tethered_means(vehicle, result.command)
    weight = vehicle.total_mass_kg * 9.81
    return Check(f"trimmed {vehicle.name}: cycle-mean lift [N]", float(mean.force_n[2]), weight,
                 0.02, "rel", "hover: mean vertical force = weight")  # fmt: skip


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
    return Check(f"same config + seed: differing files of {len(names)}", float(len(differing)),
                 0.0, 0.0, "abs", "reproducibility")  # fmt: skip


def check_default_episode() -> Check:
    """The embedded default episode flies its whole duration."""
    from fwavsim.config.loader import load_episode
    from fwavsim.pipeline import build_episode
    from fwavsim.sim.episode import run_episode

    cfg = load_episode()
    setup = build_episode(cfg)
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [])
    return Check(f"default episode flown [s] ({summary.termination_reason})", summary.duration_s,
                 cfg.duration_s, 0.0, "abs", "no crash, no limit reached")  # fmt: skip


CHECKS: dict[str, Callable[[], list[Check]]] = {
    "coefficients": check_coefficients,
    "translating wing": lambda: check_translating_wing(30.0) + check_translating_wing(60.0),
    "revolving wing": check_revolving_wing,
    "added mass": lambda: [check_added_mass()],
    "symmetry": lambda: check_symmetry(load_vehicle("fwavsim-default")),
    "free fall": lambda: [check_free_fall(load_vehicle("fwavsim-default"))],
    "terminal velocity": lambda: [check_terminal_velocity(load_vehicle("fwavsim-default"))],
    "timestep": lambda: [check_timestep(load_vehicle("purdue-hummingbird"))],
    "strips": lambda: [
        check_strip_convergence(load_vehicle(name))
        for name in ("purdue-hummingbird", "colibri", "fwavsim-default")
    ],
    "trim": lambda: [check_trim(load_vehicle("purdue-hummingbird"))],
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
