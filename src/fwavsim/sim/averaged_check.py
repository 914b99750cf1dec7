"""The averaged model (:mod:`fwavsim.sim.averaged`) against the full blade-element model:
its trims against the full model's (on the welded rig, and on the free rig, where the body
rocks at the wingbeat as in flight), and open-loop flights from random states under random
command sequences (docs/averaged.md gives the figures and how they were made).

Open loop, the averaged model predicts the wingbeat-mean state. So the full model flies
from the random state, its mean over the first wingbeat (position, velocity as the
displacement over it, attitude, rates) starts the averaged model at that wingbeat's middle,
both fly the same commands, and after ``horizon_s`` the averaged state is compared with the
full model's mean over the wingbeat centred there.

``python -m fwavsim.sim.averaged_check VEHICLE [CASES]`` prints all three for a vehicle's
cached model (:func:`~fwavsim.sim.averaged_sim.averaged_model`, fitted first if needed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fwavsim.config.schema import VehicleConfig
from fwavsim.sim.averaged import (
    AveragedFleet,
    AveragedModel,
    FitSettings,
    FreeRig,
    _clip,
    _quat_mul,
    command_scales,
)
from fwavsim.sim.records import STATE_COLUMNS
from fwavsim.sim.simulator import Simulator
from fwavsim.sim.trim import ForwardTrimResult
from fwavsim.vehicle.builder import build_vehicle
from fwavsim.vehicle.kinematics import CMD_AMPLITUDE, CMD_BIAS, CMD_SIZE, WingbeatCommand


def _tilt_rotation(tilt: float) -> np.ndarray:
    c, s = math.cos(tilt), math.sin(tilt)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # about +y: nose down


def trim_residual(
    model: AveragedModel, speed: float, tilt: float, command: np.ndarray
) -> np.ndarray:
    """The averaged model's (Fx / W, Fz / W - 1, My / (W L)) in the world frame at forward
    flight ``speed`` [m/s] with nose-down ``tilt`` [rad] and ``command`` (``CMD_*``)."""
    rot = _tilt_rotation(tilt)
    r = rot.T @ np.array([speed, 0.0, 0.0])
    f, m = model.loads(r, np.zeros(3), command)
    fd, md = model.body_drag(r, np.zeros(3))
    return _world_residual(model, rot, f + fd, m + md)


def _world_residual(model: AveragedModel, rot: np.ndarray, force, moment) -> np.ndarray:
    """(Fx / W, Fz / W - 1, My / (W L)) of body-frame loads (wing and body drag) [N, N m]
    of a body at the body-to-world rotation ``rot``."""
    f, m = rot @ np.ravel(force), rot @ np.ravel(moment)
    w, wl = model.load_scales[0], model.load_scales[3]
    return np.array([f[0] / w, f[2] / w - 1.0, m[1] / wl])


@dataclass
class TrimComparison:
    """One forward-flight trim of both models: amplitude, bias, tilt [deg] of each (the
    full model's on the welded rig, None beyond the speeds it trims at)."""

    speed_m_s: float
    full: tuple[float, float, float] | None
    averaged: tuple[float, float, float]
    residual_at_full: list[float]  # the averaged model's trim residual at the full trim
    free: FreeTrim | None = None  # the full model's trim in free flight

    @property
    def amplitude_error(self) -> float:
        """|A_avg - A_free| / A_free against the full model's free-flight trim where there
        is one, else against its welded-rig trim."""
        ref = self.free.command_deg[0] if self.free is not None else self.full[0]  # type: ignore[index]
        return abs(self.averaged[0] - ref) / ref


def _averaged_trim(model: AveragedModel, speed: float, x: np.ndarray, c: np.ndarray):
    """The averaged model's trim (amplitude, bias, tilt) at ``speed`` by Newton's method
    from ``x``, the rest of the command as ``c``; and its Jacobian there."""

    def res(x):
        cc = c.copy()
        cc[CMD_AMPLITUDE], cc[CMD_BIAS] = x[0], x[1]
        return trim_residual(model, speed, x[2], cc)

    jac = np.eye(3)
    for _ in range(20):
        r = res(x)
        for j in range(3):
            dx = np.zeros(3)
            dx[j] = 1e-5
            jac[:, j] = (res(x + dx) - r) / 1e-5
        if np.all(np.abs(r) < 1e-7):
            break
        x = x - np.linalg.solve(jac, r)
    return x, jac


def compare_trims(
    model: AveragedModel,
    sweep: list[ForwardTrimResult],
    max_speed_m_s: float = 5.0,
    free_rig: FreeRig | None = None,
    step_m_s: float = 0.5,
) -> list[TrimComparison]:
    """The averaged model's forward trim (amplitude, bias, tilt by Newton's method, the rest
    of the command as the full trim's) at each trimmed speed of ``sweep`` up to
    ``max_speed_m_s``, and beyond the sweep's last trim in steps of ``step_m_s`` from the
    trim before (the welded rig's ``full`` is then None); with ``free_rig``, the full
    model's free-flight trim at each speed too (:func:`free_trim`)."""
    out = []
    trims = [t for t in sweep if t.trimmed and t.airspeed_m_s <= max_speed_m_s + 1e-9]
    cases: list[tuple[float, ForwardTrimResult | None]] = [(t.airspeed_m_s, t) for t in trims]
    if trims:
        speed = trims[-1].airspeed_m_s + step_m_s
        while speed <= max_speed_m_s + 1e-9:
            cases.append((speed, None))
            speed += step_m_s
    x = c = None
    deg = math.degrees
    for speed, t in cases:
        full = None
        if t is not None:
            c = t.command.as_array()
            x = np.array([c[CMD_AMPLITUDE], c[CMD_BIAS], t.tilt_rad])
            full = (deg(c[CMD_AMPLITUDE]), deg(c[CMD_BIAS]), deg(t.tilt_rad))
        at_full = [] if t is None else trim_residual(model, speed, t.tilt_rad, c).tolist()
        x, jac = _averaged_trim(model, speed, x, c)
        free = None
        if free_rig is not None:
            free = free_trim(free_rig, model, speed, x, jac, c)
        out.append(TrimComparison(speed, full, (deg(x[0]), deg(x[1]), deg(x[2])), at_full, free))
    return out


@dataclass
class FreeTrim:
    """The full model's trim in free flight: amplitude, bias, tilt [deg], and the free
    rig's residual there (Fx / W, Fz / W - 1, My / (W L))."""

    command_deg: tuple[float, float, float]
    residual: list[float]
    converged: bool


def free_rig_residual(
    rig: FreeRig, model: AveragedModel, speed: float, tilt: float, command: np.ndarray
) -> np.ndarray | None:
    """The full model's (Fx / W, Fz / W - 1, My / (W L)) in the world frame as
    :func:`trim_residual`, measured on the free rig (the body free to rock, held at the
    wingbeat-mean pose) and in the body's mean attitude there; None where the rig refused
    the sample. The body drag is the averaged model's, which is the full model's formula."""
    nose_down = _axis_quat((0.0, 1.0, 0.0), tilt)
    s = rig.measure(
        WingbeatCommand.from_array(command), nose_down, np.array([speed, 0.0, 0.0]), np.zeros(3)
    )
    if s is None:
        return None
    fd, md = model.body_drag(s.air_m_s, s.rates_rad_s)
    return _world_residual(model, s.rotation, s.force_n + np.ravel(fd), s.moment_nm + np.ravel(md))


def free_trim(
    rig: FreeRig,
    model: AveragedModel,
    speed: float,
    x: np.ndarray,
    jac: np.ndarray,
    command: np.ndarray,
    *,
    tol: float = 5e-4,
    iterations: int = 16,
) -> FreeTrim:
    """The full model's free-flight trim at ``speed`` [m/s]: the amplitude, bias and tilt
    (``x``, rad) where the free rig's mean loads balance gravity, the rest of the command
    as ``command``. Quasi-Newton from the averaged model's trim ``x`` with its Jacobian
    ``jac``: finite differences on the rig would need steps larger than its wingbeat-to-
    wingbeat scatter, and the model's Jacobian is the rig's to the fit's accuracy. It stops
    when each residual is below ``tol`` (of the weight, or of the weight x wing length)."""
    c = command.copy()
    r = None
    for _ in range(iterations):
        c[CMD_AMPLITUDE], c[CMD_BIAS] = x[0], x[1]
        r = free_rig_residual(rig, model, speed, x[2], c)
        if r is None or np.all(np.abs(r) < tol):
            break
        x = x - np.linalg.solve(jac, r)
    deg = math.degrees
    ok = r is not None and bool(np.all(np.abs(r) < tol))
    return FreeTrim((deg(x[0]), deg(x[1]), deg(x[2])), [] if r is None else r.tolist(), ok)


@dataclass
class OpenLoopCase:
    """One open-loop case: the errors after the horizon (position [m], attitude [deg])."""

    position_error_m: float
    attitude_error_deg: float
    speed_m_s: float
    diverged: bool = False


def _mean_state(
    rows: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean position, velocity (displacement / duration), attitude (sign-aligned
    quaternion mean) and body rates of state rows ``rows`` of one wingbeat."""
    q = rows[:, 3:7] * np.sign(rows[:, 3:7] @ rows[0, 3:7])[:, None]
    q = q.mean(axis=0)
    velocity = (rows[-1, 0:3] - rows[0, 0:3]) / (dt * (len(rows) - 1))
    return rows[:, 0:3].mean(axis=0), q / np.linalg.norm(q), velocity, rows[:, 10:13].mean(axis=0)


def _quat_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(2.0 * math.acos(min(1.0, abs(float(a @ b)))))


def compare_open_loop(
    model: AveragedModel,
    vehicle: VehicleConfig,
    sweep: list[ForwardTrimResult],
    *,
    cases: int = 100,
    horizon_s: float = 0.25,
    max_speed_m_s: float = 4.0,
    segment_s: float = 0.05,
    command_spread: float = 0.3,
    attitude_spread_deg: float = 10.0,
    rate_sigma_rad_s: float = 1.0,
    seed: int = 0,
    dt_s: float = 1e-4,
    averaged_dt_s: float = 0.005,
) -> list[OpenLoopCase]:
    """``cases`` open-loop flights of both models in still air (module docstring): a speed
    up to ``max_speed_m_s`` along a random heading at the tilt of ``sweep``'s trim there
    (pitch and roll within +-``attitude_spread_deg``, random yaw, +-0.3 m/s, rates normal
    ``rate_sigma_rad_s`` per axis); the trim command
    there plus, every ``segment_s`` after the first wingbeat, new deviations uniform
    within ``command_spread`` x the fit's command spread."""
    rng = np.random.default_rng(seed)
    built = build_vehicle(vehicle, dt_s=dt_s, ground=False, base_position_m=(0.0, 0.0, 10.0))
    sim = Simulator(built, air_density_kg_m3=model.air_density_kg_m3)
    fleet = AveragedFleet(model, 1, dt_s=averaged_dt_s)
    trims = [t for t in sweep if t.trimmed]
    speeds = np.array([t.airspeed_m_s for t in trims])
    base = np.array([t.command.as_array() for t in trims])
    tilts = np.array([t.tilt_rad for t in trims])
    spread = command_spread * np.asarray(FitSettings().command_spread) * command_scales(vehicle)
    spread[0] = 0.0  # the frequency stays: the windows below are wingbeats of it
    out = []
    for _ in range(cases):
        speed = rng.uniform(0.0, max_speed_m_s)
        heading = rng.uniform(0.0, 2.0 * math.pi)
        c0 = np.array([np.interp(speed, speeds, base[:, k]) for k in range(CMD_SIZE)])
        spread_rad = math.radians(attitude_spread_deg)
        tilt = float(np.interp(speed, speeds, tilts)) + rng.uniform(-spread_rad, spread_rad)
        roll = rng.uniform(-spread_rad, spread_rad)
        # Yaw to the heading, then the nose down by ``tilt`` and a roll.
        q = _quat_mul(
            _quat_mul(_axis_quat((0, 0, 1), heading), _axis_quat((0, 1, 0), tilt)),
            _axis_quat((1, 0, 0), roll),
        )
        velocity = speed * np.array([math.cos(heading), math.sin(heading), 0.0])
        velocity += rng.uniform(-0.3, 0.3, 3)
        rates = rng.normal(0.0, rate_sigma_rad_s, 3)
        period = 1.0 / c0[0]
        n_period = round(period / dt_s)
        n_total = round((horizon_s + period) / dt_s) + n_period
        commands = [c0]
        switch = list(range(n_period, n_total, round(segment_s / dt_s)))
        for _k in switch:
            commands.append(_clip(c0 + rng.uniform(-1.0, 1.0, CMD_SIZE) * spread, vehicle))
        sim.reset(
            command=WingbeatCommand.from_array(c0),
            position_m=(0.0, 0.0, 10.0),
            quaternion_wxyz=q,
            velocity_m_s=velocity,
            angular_velocity_rad_s=rates,
        )
        rec_t = np.zeros(n_total, dtype=np.int64)
        rows = np.zeros((n_total, len(STATE_COLUMNS)))
        edges = [0, *switch, n_total]
        done = 0
        for k in range(len(edges) - 1):
            sim.set_command(WingbeatCommand.from_array(commands[k]))
            _, done, _ = sim.advance(
                edges[k + 1] - edges[k], record_every=1, rec_t=rec_t, rec_rows=rows, rec_start=done
            )
            if sim.diverged:
                break
        if sim.diverged or done < n_total:
            out.append(OpenLoopCase(math.inf, math.inf, speed, diverged=True))
            continue
        p0, q0, v0, w0 = _mean_state(rows[:n_period], dt_s)
        fleet.set_state(0, p0, q0, v0, w0, command=c0)
        fleet.time_s = 0.5 * period
        # The averaged model from mid first wingbeat, commands switched at the same ticks.
        t_end = 0.5 * period + horizon_s
        for k in range(len(edges) - 1):
            fleet.set_command(commands[k])
            t_next = min(edges[k + 1] * dt_s, t_end)
            while fleet.time_s < t_next - 1e-12:
                h = min(averaged_dt_s, t_next - fleet.time_s)
                fleet.dt_s = h
                fleet.advance(1)
            if fleet.time_s >= t_end - 1e-12:
                break
        fleet.dt_s = averaged_dt_s
        start = round(horizon_s / dt_s)
        p1, q1, _, _ = _mean_state(rows[start : start + n_period], dt_s)
        pa, qa, _, _ = fleet.fuselage()
        out.append(
            OpenLoopCase(float(np.linalg.norm(pa[0] - p1)), _quat_angle_deg(qa[0], q1), speed)
        )
    return out


def _axis_quat(axis, angle: float) -> np.ndarray:
    a = np.asarray(axis, float)
    return np.concatenate([[math.cos(0.5 * angle)], math.sin(0.5 * angle) * a])


def report_markdown(vehicle: VehicleConfig, cases: int = 40) -> str:
    """The accuracy of ``vehicle``'s averaged model as Markdown: the fit's held-out error,
    the trims of both models and ``cases`` open-loop flights (module docstring)."""
    from fwavsim.sim.averaged import TetheredRig, mass_properties
    from fwavsim.sim.averaged_sim import SWEEP_SPEEDS_M_S, averaged_model
    from fwavsim.sim.trim import trim, trim_sweep

    model = averaged_model(vehicle)
    r = model.report
    lines = [
        f"## {vehicle.name}",
        "",
        f"Fit: {r['samples']} of {r['drawn']} free-rig samples accepted ({r['rotating']} "
        f"drawn rotating), {r['features']} monomials, {r['holdout']} held out; "
        f"{r['wall_s']:.0f} s.",
        "",
        "| load | held-out RMS | held-out max |",
        "|---|---|---|",
    ]
    for name in r["rms_rel"]:
        unit = "W" if name.startswith("F") else "W L"
        lines.append(
            f"| {name} | {100 * r['rms_rel'][name]:.2f} % {unit} "
            f"| {100 * r['max_rel'][name]:.2f} % {unit} |"
        )
    sweep = trim_sweep(vehicle, SWEEP_SPEEDS_M_S)
    hover = trim(vehicle, derivatives=False).command
    rig = FreeRig(vehicle, mass_properties(TetheredRig(vehicle), hover))
    lines += [
        "",
        "Forward trims: the full model welded / the full model free / the averaged model.",
        "",
        "| speed [m/s] | amplitude [deg] | bias [deg] | tilt [deg] | amplitude, averaged "
        "against free |",
        "|---|---|---|---|---|",
    ]
    for t in compare_trims(model, sweep, free_rig=rig):
        cols = []
        for k in range(3):
            welded = "-" if t.full is None else f"{t.full[k]:.1f}"
            free = "-" if not t.free.converged else f"{t.free.command_deg[k]:.2f}"
            cols.append(f"{welded} / {free} / {t.averaged[k]:.2f}")
        error = f"{100 * t.amplitude_error:.2f} %" if t.free.converged else "no free trim"
        lines.append(f"| {t.speed_m_s:g} | {' | '.join(cols)} | {error} |")
    flights = compare_open_loop(model, vehicle, sweep, cases=cases)
    ok = [c for c in flights if not c.diverged]
    pos = np.array([c.position_error_m for c in ok]) * 100.0
    att = np.array([c.attitude_error_deg for c in ok])
    lines += [
        "",
        f"Open loop, {len(flights)} flights of 0.25 s ({len(flights) - len(ok)} diverged "
        "on the full model): position error median "
        f"{np.median(pos):.2f} cm (90th percentile {np.percentile(pos, 90):.2f}), attitude "
        f"median {np.median(att):.1f} deg (90th percentile {np.percentile(att, 90):.1f}).",
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import sys

    from fwavsim.config import ConfigError, load_vehicle

    args = sys.argv[1:]
    if len(args) not in (1, 2) or (len(args) == 2 and not args[1].isdigit()):
        sys.exit("usage: python -m fwavsim.sim.averaged_check VEHICLE [CASES (a whole number)]")
    try:
        vehicle = load_vehicle(args[0])
    except ConfigError as exc:
        sys.exit(f"error: {exc}")
    print(report_markdown(vehicle, int(args[1]) if len(args) == 2 else 40))
