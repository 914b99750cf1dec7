"""The wingbeat-averaged model (fwavsim.sim.averaged): the compiled fleet integrates the
model's own equations, the fit keeps the mirror symmetry exactly and recovers what it is
given, and the free rig measures loads that do not depend on its tether. The accuracy
against the full model is measured in docs/averaged.md."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fwavsim.config import load_vehicle
from fwavsim.sim.averaged import (
    MIRROR_ODD,
    AveragedFleet,
    AveragedModel,
    FitSettings,
    FreeRig,
    _least_squares,
    command_scales,
    feature_exponents,
    mass_properties,
    rotations,
)
from fwavsim.sim.trim import TetheredRig, trim


def _model(seed: int = 0, scale: float = 0.05, bound: float = np.inf) -> AveragedModel:
    """A model of fwavsim-default's size with random (small) load coefficients: hover
    lift from the constant term, everything else random; scaled inputs held within
    +-``bound``."""
    rng = np.random.default_rng(seed)
    exponents = feature_exponents()
    coefficients = rng.normal(0.0, scale, (len(exponents), 6))
    coefficients[0] = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    mass, weight = 0.01, 0.01 * 9.81
    inertia = np.array([[4.1e-6, 0.0, 1e-7], [0.0, 3.5e-6, 0.0], [1e-7, 0.0, 2.6e-6]])
    vehicle = load_vehicle("fwavsim-default")
    return AveragedModel(
        vehicle="fwavsim-default",
        mass_kg=mass,
        inertia_kg_m2=inertia,
        com_offset_m=np.array([0.001, 0.0, 0.0005]),
        drag_offset_m=np.array([-0.001, 0.0, -0.002]),
        gravity_m_s2=9.81,
        air_density_kg_m3=1.225,
        frontal_area_m2=4e-4,
        body_drag_coefficient=1.0,
        body_drag_on=True,
        command_time_constant_s=0.02,
        trim_command=np.array([25.0, 0.9, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0]),
        input_scales=np.concatenate([[5.0] * 3, [10.0] * 3, command_scales(vehicle)]),
        input_bounds=np.array([[-bound] * 6, [bound] * 6]),
        exponents=exponents,
        coefficients=coefficients,
        load_scales=np.array([weight] * 3 + [weight * 0.05] * 3),
        coupling=np.vstack([rng.normal(0.0, 2e-3, (3, 8)), rng.normal(0.0, 1e-6, (3, 8))]),
        rate_loads=rng.normal(0.0, 1e-3, (6, 8)),
    )


def _reference_derivative(
    model: AveragedModel, s: np.ndarray, command: np.ndarray, command_vel=None, command_acc=None
) -> np.ndarray:
    """The averaged model's equations in NumPy, from its documented loads: CoM state
    (position, wxyz quaternion, velocity, body rates) in still air, the command's first
    and second derivatives ``command_vel``, ``command_acc`` (None: held)."""
    rot = rotations(s[None, 3:7] / np.linalg.norm(s[3:7]))[0]
    w = s[10:13]
    r = rot.T @ s[7:10]
    force, moment = model.loads(r, w, command)
    if command_vel is not None:
        force = force + model.rate_loads[0:3] @ command_vel
        moment = moment + model.rate_loads[3:6] @ command_vel
    drag, drag_moment = model.body_drag(r, w)
    force, moment = force + drag, moment + drag_moment
    if command_acc is not None:  # the reaction to the wings' mean motion
        moment = moment - model.coupling[3:6] @ command_acc
    ds = np.empty(13)
    ds[0:3] = s[7:10]
    ds[7:10] = rot @ force / model.mass_kg - [0.0, 0.0, model.gravity_m_s2]
    inertia = model.inertia_kg_m2
    ds[10:13] = np.linalg.solve(inertia, moment - np.cross(w, inertia @ w))
    q = s[3:7]
    ds[3] = -0.5 * (q[1:] @ w)
    ds[4:7] = 0.5 * (q[0] * w + np.cross(q[1:], w))
    return ds


@pytest.mark.parametrize("bound", [np.inf, 0.05])
def test_fleet_integrates_the_models_equations(bound):
    """Each vehicle of a fleet (its own command, held: the filter settled) against a
    tight-tolerance integration of the NumPy equations over 0.2 s: position within 1e-6 m,
    attitude within 1e-5 rad. Different vehicles get different commands and start states,
    so a mixed-up index would show. With ``bound`` 0.05 the inputs leave the envelope and
    both hold them at its edge."""
    model = _model(bound=bound)
    rng = np.random.default_rng(1)
    n = 3
    fleet = AveragedFleet(model, n, dt_s=0.002)
    starts, commands = [], []
    for i in range(n):
        q = rng.normal(0.0, 1.0, 4) * [0.1, 1, 1, 1] + [1, 0, 0, 0]
        q /= np.linalg.norm(q)
        v, w = rng.normal(0.0, 1.0, 3), rng.normal(0.0, 1.0, 3)
        c = model.trim_command + rng.uniform(-0.05, 0.05, 8) * model.input_scales[6:]
        fleet.set_state(i, [0.0, 0.0, 1.0], q, v, w, command=c)
        starts.append(fleet.states[i].copy())
        commands.append(c)
    fleet.advance(100)
    for i in range(n):
        ref = solve_ivp(
            lambda _t, s, c=commands[i]: _reference_derivative(model, s, c),
            (0.0, 0.2),
            starts[i],
            rtol=1e-11,
            atol=1e-12,
        ).y[:, -1]
        got = fleet.states[i]
        assert np.linalg.norm(got[0:3] - ref[0:3]) < 1e-6
        qr = ref[3:7] / np.linalg.norm(ref[3:7])
        assert 2.0 * math.acos(min(1.0, abs(float(got[3:7] @ qr)))) < 1e-5


def test_a_command_change_moves_the_wings_mass():
    """A command step through the filter: the fleet against the NumPy equations with the
    filter's exact trajectory, the wings' reaction and the loads' rate terms included;
    without the reaction term the attitude would differ by far more than
    the tolerance."""
    model = _model(seed=2)
    tau = model.command_time_constant_s
    start = model.trim_command.copy()
    target = start + np.array([0.0, 0.05, 0.02, 0.06, 0.03, 0.01, 0.04, 0.02])
    e0 = start - target

    def command(t):
        return target + e0 * (1.0 + t / tau) * math.exp(-t / tau)

    def command_vel(t):
        return -e0 * t / tau**2 * math.exp(-t / tau)

    def command_acc(t):
        return e0 * (t / tau - 1.0) / tau**2 * math.exp(-t / tau)

    def reference(m):
        fleet = AveragedFleet(m, 1, dt_s=0.001)
        fleet.set_state(0, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0], [0.0] * 3, [0.0] * 3, start)
        s0 = fleet.states[0].copy()
        fleet.set_command(target)
        fleet.advance(100)
        ref = solve_ivp(
            lambda t, s: _reference_derivative(m, s, command(t), command_vel(t), command_acc(t)),
            (0.0, 0.1),
            s0,
            rtol=1e-11,
            atol=1e-12,
        ).y[:, -1]
        return fleet.states[0], ref

    def angle(a, b):
        return 2.0 * math.acos(min(1.0, abs(float(a[3:7] @ b[3:7]) / np.linalg.norm(b[3:7]))))

    got, ref = reference(model)
    assert np.linalg.norm(got[0:3] - ref[0:3]) < 1e-6 and angle(got, ref) < 1e-5
    without = _model(seed=2)
    without.coupling[3:6] = 0.0
    other, _ = reference(without)
    assert angle(other, ref) > 1e-3


def test_inputs_beyond_the_fit_are_held_at_its_edge():
    """A polynomial grows without bound outside its data: the loads at 50 m/s and 40
    rad/s are those at the envelope's edge."""
    model = _model(bound=1.0)
    c = model.trim_command
    far = model.loads([50.0, 0.0, 0.0], [0.0, 40.0, 0.0], c)
    edge = model.loads([5.0, 0.0, 0.0], [0.0, 10.0, 0.0], c)
    inside = model.loads([4.0, 0.0, 0.0], [0.0, 8.0, 0.0], c)
    assert np.array_equal(far[0], edge[0]) and np.array_equal(far[1], edge[1])
    assert not np.allclose(inside[0], edge[0])


def test_the_simulator_samples_a_fractal_wind_in_part_steps_too():
    """AveragedSimulator in a fractal field: 40 ticks one at a time (part RK4 steps, the
    wind sampled at each) end where 40 ticks in one call (two whole RK4 steps) do, and
    far from still air."""
    from fwavsim.sim.averaged_sim import AveragedSimulator
    from fwavsim.vehicle.builder import build_vehicle
    from fwavsim.wind.fractal import FractalNoiseWind

    model = _model()
    built = build_vehicle(load_vehicle("fwavsim-default"), dt_s=1e-4)

    def final(wind, chunk):
        sim = AveragedSimulator(model, built, wind)
        sim.reset()
        for _ in range(40 // chunk):
            sim.advance(chunk)
        return sim.base_state().velocity_m_s

    def field():
        return FractalNoiseWind(np.random.default_rng(0), mean_m_s=(4.0, 0.0, 0.0), sigma_m_s=0.0)

    whole, parts, still = final(field(), 40), final(field(), 1), final(None, 40)
    assert np.linalg.norm(parts - whole) < 1e-3 * np.linalg.norm(whole - still)


def test_fleet_state_is_the_fuselage_state():
    """set_state takes the fuselage's state and fuselage() returns it: the CoM offset,
    where the command puts it, is handled both ways (a rotating body: the origin's
    velocity differs from the CoM's)."""
    model = _model()
    fleet = AveragedFleet(model, 2)
    q = np.array([math.cos(0.3), 0.0, math.sin(0.3), 0.0])
    command = model.trim_command + 0.05
    fleet.set_state(
        slice(None), [[1.0, 2.0, 3.0], [0.0, 0.0, 1.0]], q, [0.5, 0.0, 0.0], [1.0, 2.0, 3.0],
        command=command,
    )  # fmt: skip
    at_trim = AveragedFleet(model, 1)
    at_trim.set_state(0, [1.0, 2.0, 3.0], q, [0.5, 0.0, 0.0], [1.0, 2.0, 3.0])
    assert not np.allclose(at_trim.states[0, 0:3], fleet.states[0, 0:3])  # the CoM moved
    p, qq, v, _ = fleet.fuselage()
    np.testing.assert_allclose(p, [[1.0, 2.0, 3.0], [0.0, 0.0, 1.0]], atol=1e-15)
    np.testing.assert_allclose(v, [[0.5, 0.0, 0.0]] * 2, atol=1e-15)
    np.testing.assert_allclose(qq, [q, q], atol=1e-15)
    assert not np.allclose(fleet.states[:, 7:10], v)  # the CoM's velocity is not the origin's


def _mirror(z: np.ndarray) -> np.ndarray:
    out = z.copy()
    out[..., list(MIRROR_ODD)] *= -1.0
    return out


def test_fit_keeps_the_mirror_symmetry_exactly():
    """Fitted on data with no symmetry at all, the model still predicts mirrored loads for
    mirrored inputs: Fx, Fz, My the same, Fy, Mx, Mz negated (to rounding)."""
    rng = np.random.default_rng(2)
    exponents = feature_exponents()
    z = rng.uniform(-1.0, 1.0, (800, exponents.shape[1]))
    y = rng.normal(0.0, 1.0, (800, 6))
    coefficients, _ = _least_squares(z, y, exponents, FitSettings(), rng)
    model = _model()
    model.coefficients = coefficients
    a, b = model.predict(z[:50]), model.predict(_mirror(z[:50]))
    scale = np.abs(a).max()
    np.testing.assert_allclose(b[:, [0, 2, 4]], a[:, [0, 2, 4]], atol=1e-12 * scale)
    np.testing.assert_allclose(b[:, [1, 3, 5]], -a[:, [1, 3, 5]], atol=1e-12 * scale)


def test_fit_recovers_a_model_of_its_own_form():
    """Loads made by a symmetric model of the fit's own features are recovered: held-out
    error below 1e-6 of the load scale."""
    rng = np.random.default_rng(3)
    truth = _model(seed=4)
    z = rng.uniform(-1.0, 1.0, (1200, truth.exponents.shape[1]))
    y = 0.5 * (truth.predict(z) + truth.predict(_mirror(z)) * [1, -1, 1, -1, 1, -1])
    y /= truth.load_scales
    _, report = _least_squares(z, y, truth.exponents, FitSettings(ridge=1e-12), rng)
    assert max(report["rms_rel"].values()) < 1e-6


@pytest.fixture(scope="module")
def free_rig():
    vehicle = load_vehicle("fwavsim-default")
    hover = trim(vehicle, derivatives=False).command
    props = mass_properties(TetheredRig(vehicle), hover)
    return vehicle, hover, props


def test_free_rig_loads_do_not_depend_on_the_tether(free_rig):
    """The free rig's tether holds the wingbeat-mean pose only: at the hover trim, tethers
    at 3 and 4 Hz measure the same mean lift within 0.3 % of the weight and pitch moment
    within 0.1 % of W x wing length. And free flight is not the welded rig: the free body's
    rocking costs lift (measured 7.5 % of the weight on fwavsim-default; a welded rig's
    trim lifts exactly the weight)."""
    vehicle, hover, props = free_rig
    weight = props.mass_kg * 9.81
    level = np.array([1.0, 0.0, 0.0, 0.0])
    loads = []
    for hz in (3.0, 4.0):
        sample = FreeRig(vehicle, props, tether_hz=hz).measure(
            hover, level, np.zeros(3), np.zeros(3)
        )
        assert sample is not None
        loads.append(sample)
    (_, _, f3, m3, _), (r4, w4, f4, m4, _) = loads
    assert abs(f3[2] - f4[2]) < 3e-3 * weight
    assert abs(m3[1] - m4[1]) < 1e-3 * weight * vehicle.wing.length_m
    assert np.linalg.norm(r4) < 0.05 and np.linalg.norm(w4) < 0.1  # held where it was put
    assert 0.85 < f4[2] / weight < 0.97


def test_the_accuracy_report_refuses_a_bad_vehicle_in_one_line():
    """``python -m fwavsim.sim.averaged_check`` with an unknown vehicle or a bad count:
    one line, no traceback."""
    import subprocess
    import sys

    for args, expected in (
        (["nosuch"], "error: unknown vehicle preset 'nosuch'"),
        (["fwavsim-default", "abc"], "usage: python -m fwavsim.sim.averaged_check"),
    ):
        run = subprocess.run(
            [sys.executable, "-m", "fwavsim.sim.averaged_check", *args],
            capture_output=True,
            text=True,
        )
        assert run.returncode == 1 and run.stderr.startswith(expected)
        assert len(run.stderr.strip().splitlines()) == 1 and "Traceback" not in run.stderr


def test_the_averaged_trims_are_the_free_vehicles(free_rig):
    """The averaged model's forward trims against the full model's free-flight trims (the
    free rig trimmed by quasi-Newton) at 0-3 m/s, on the 400-sample test fit: each free
    trim balances the rig within 0.05 % of the weight, and the averaged amplitude is within
    1 % of it (docs/averaged.md: 0.6 % at 0-5 m/s with the default fit). The free vehicle
    needs more amplitude than the welded rig's trim, by at least 2 %: rocking costs lift."""
    from fwavsim.sim.averaged_check import compare_trims
    from fwavsim.sim.averaged_sim import SWEEP_SPEEDS_M_S, averaged_model
    from fwavsim.sim.trim import trim_sweep

    vehicle, _, props = free_rig
    model = averaged_model(vehicle, settings=FitSettings(samples=400, rotating=100))
    sweep = trim_sweep(vehicle, SWEEP_SPEEDS_M_S)
    rows = compare_trims(model, sweep, max_speed_m_s=3.0, free_rig=FreeRig(vehicle, props))
    assert [t.speed_m_s for t in rows] == [0.5 * k for k in range(7)]
    for t in rows:
        assert t.free is not None and t.free.converged, t
        assert max(abs(r) for r in t.free.residual) < 5e-4
        assert t.amplitude_error < 0.01, t
        assert t.free.command_deg[0] > 1.02 * t.full[0], t


def test_open_loop_the_averaged_model_follows_the_full_one(free_rig):
    """20 open-loop flights of 0.25 s from random states under random command sequences
    (docs/averaged.md), on the 400-sample test fit: the wingbeat-mean position within 1 cm
    of the full model's in at least 90 % of them (measured 0.86 cm at worst). The
    attitude's 2-deg target is not met by any fit tried (median 3.9 deg with the default
    fit, 6.4 with this one, docs/averaged.md); its median is held below 10 deg here so that
    a broken model (a sign, a frame) still fails."""
    from fwavsim.sim.averaged_check import compare_open_loop
    from fwavsim.sim.averaged_sim import SWEEP_SPEEDS_M_S, averaged_model
    from fwavsim.sim.trim import trim_sweep

    vehicle = free_rig[0]
    model = averaged_model(vehicle, settings=FitSettings(samples=400, rotating=100))
    flights = compare_open_loop(model, vehicle, trim_sweep(vehicle, SWEEP_SPEEDS_M_S), cases=20)
    assert not any(c.diverged for c in flights)
    position = np.array([c.position_error_m for c in flights])
    assert np.mean(position < 0.01) >= 0.9, np.round(position, 4)
    assert np.median([c.attitude_error_deg for c in flights]) < 10.0
