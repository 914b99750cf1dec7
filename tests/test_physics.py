"""Simulator-level physics checks against analytic values (tolerances in each check)."""

import math

import numpy as np
import pytest

from fwavsim.diagnostics import validation as V
from fwavsim.sim.simulator import Simulator
from fwavsim.vehicle.builder import build_vehicle
from fwavsim.vehicle.kinematics import WingbeatCommand


def test_symmetric_flapping_and_moment_signs(default_vehicle):
    for check in V.check_symmetry(default_vehicle):
        assert check.passed, check


def test_free_fall_matches_g(default_vehicle):
    check = V.check_free_fall(default_vehicle)
    assert check.passed, check


def test_body_drag_terminal_velocity(default_vehicle):
    check = V.check_terminal_velocity(default_vehicle)
    assert check.passed, check


def test_timestep_convergence(purdue):
    check = V.check_timestep(purdue)
    assert check.passed, check


@pytest.mark.parametrize("name", ["purdue-hummingbird", "colibri", "fwavsim-default"])
def test_default_strip_count_converged(name):
    from fwavsim.config import load_vehicle

    vehicle = load_vehicle(name)
    check = V.check_strip_convergence(vehicle)  # the preset's own N vs 160, 0.3 %
    assert vehicle.aero.n_strips == 12 and check.passed, check


def test_trimmed_purdue_holds_its_weight(purdue):
    check = V.check_trim(purdue)
    assert check.error < 0.02, check


def test_wing_joints_track_reference(default_vehicle):
    sim = Simulator(build_vehicle(default_vehicle, fixed_base=True))
    sim.run(2000)
    ref = sim.loads().reference_angles_rad  # at the last step start
    measured = sim.data.qpos[sim.vehicle.joint_qpos]
    amplitude = math.radians(default_vehicle.wingbeat.stroke_amplitude_deg)
    assert np.max(np.abs(measured - ref)) < 0.05 * amplitude


def test_command_change_is_continuous(default_vehicle):
    """A jump in the commanded wingbeat gives no jump in joint angle or rate."""
    sim = Simulator(build_vehicle(default_vehicle, fixed_base=True))
    sim.run(300)
    angles, rates = [], []
    for k in range(400):
        if k == 50:
            sim.set_command(
                WingbeatCommand(
                    frequency_hz=28.0,
                    amplitude_rad=1.2,
                    differential_amplitude_rad=0.2,
                    bias_rad=0.1,
                    split_cycle=0.6,
                )
            )
        sim.step()
        angles.append(sim.loads().reference_angles_rad)
        rates.append(sim.data.qvel[sim.vehicle.joint_dof].copy())
    d_angle = np.abs(np.diff(np.array(angles), axis=0))
    d_rate = np.abs(np.diff(np.array(rates), axis=0))
    # Around the switch, no step changes more than the new wingbeat itself does per step.
    assert d_angle[40:80].max() <= 1.05 * d_angle[150:].max()
    assert d_rate[40:80].max() <= 1.05 * d_rate[150:].max()


def test_split_cycle_timing(default_vehicle):
    """With split-cycle s, the forward stroke takes s of the period."""
    sim = Simulator(
        build_vehicle(default_vehicle, fixed_base=True),
        command=WingbeatCommand(25.0, 0.8, split_cycle=0.65),
    )
    phis = []
    for _ in range(int(2 / 25.0 / sim.dt)):
        sim.step()
        phis.append(sim.loads().reference_angles_rad[0])
    phis = np.array(phis)
    steps = int(round(1 / 25.0 / sim.dt))
    one = phis[:steps]
    t_max, t_min = int(np.argmax(one)), int(np.argmin(one))
    assert t_max / steps == pytest.approx(0.65, abs=0.01)
    assert t_min in (0, steps - 1) or t_min / steps < 0.01


def test_compiled_joint_limits_match_config(default_vehicle):
    """Joint ranges reach MuJoCo in radians (MjSpec defaults to degrees) and no limit
    constraint is active during normal flapping."""
    vm = build_vehicle(default_vehicle, ground=False)
    j = default_vehicle.joints
    expected = np.radians([j.stroke_limit_deg, j.elevation_limit_deg, j.pitch_limit_deg] * 2)
    for k, name in enumerate(
        f"{s}_{kind}" for s in ("left", "right") for kind in ("stroke", "elevation", "pitch")
    ):
        np.testing.assert_allclose(vm.model.joint(name).range, [-expected[k], expected[k]])
    sim = Simulator(vm)
    for _ in range(500):
        sim.step()
        assert sim.data.nefc == 0


def test_loads_add_up(default_vehicle):
    """The named per-step outputs are consistent: wing totals are the sum of their terms,
    the vehicle total is wings + body drag, and the wind comes from the field."""
    from fwavsim.wind import ConstantWind

    sim = Simulator(build_vehicle(default_vehicle, ground=False), ConstantWind((1.5, -0.5, 0.2)))
    sim.run(137)
    loads = sim.loads()
    for wing in (loads.left, loads.right):
        total = wing.lift_n + wing.drag_n + wing.rotational_n + wing.added_mass_n
        np.testing.assert_allclose(wing.force_n, total, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(wing.wind_m_s, [1.5, -0.5, 0.2])
        assert 0.0 <= wing.angle_of_attack_rad <= math.pi / 2 and wing.airspeed_m_s > 0
    np.testing.assert_allclose(
        loads.force_n, loads.left.force_n + loads.right.force_n + loads.body_drag_n, rtol=1e-12
    )
    np.testing.assert_allclose(loads.wind_body_m_s, [1.5, -0.5, 0.2])
    assert np.linalg.norm(loads.body_drag_n) > 0
    assert np.all(np.abs(sim.wing_angles()) <= math.pi) and 0.0 <= sim.phase_rad < 2 * math.pi
    # 137 steps of 1e-4 s at 25 Hz: the phase advanced by 2 pi f t (mod 2 pi).
    assert sim.phase_rad == pytest.approx(2 * math.pi * 25.0 * 137e-4 % (2 * math.pi), abs=1e-9)


def test_the_vehicle_holds_commands_to_its_limits():
    """A controller cannot drive the wings past the vehicle's limits: a command beyond the
    stroke joint's range, the split-cycle range or the frequency band is clipped by
    ``Simulator.set_command`` (each wing on its own) and counted, one within them is taken
    as it is, a non-finite one is refused; the wings then stay within the joint limit."""
    from fwavsim.config import load_vehicle
    from fwavsim.sim.averaged import FitSettings
    from fwavsim.sim.averaged_sim import AveragedSimulator, averaged_model
    from fwavsim.sim.records import STATE_COLUMNS

    cfg = load_vehicle("fwavsim-default")
    sim = Simulator(build_vehicle(cfg, ground=False))
    ok = WingbeatCommand(25.0, math.radians(60.0), 0.0, math.radians(-5.0), 0.5, 0.1)
    sim.set_command(ok)
    assert sim.commands_clipped == 0 and sim.command == ok
    stroke = math.radians(cfg.joints.stroke_limit_deg)
    wild = WingbeatCommand(80.0, 2.5, math.radians(40.0), math.radians(20.0), 0.95, 0.4, 1.0, 0.0)
    sim.set_command(wild)
    c = sim.command
    assert sim.commands_clipped == 1
    assert c.frequency_hz == cfg.wingbeat.max_frequency_hz
    for side in (0.5, -0.5):  # each wing: stroke reach and split within the limits
        amp = c.amplitude_rad + side * c.differential_amplitude_rad
        assert abs(c.bias_rad) + abs(amp) <= stroke + 1e-12
        assert 0.3 - 1e-12 <= c.split_cycle + side * c.differential_split_cycle <= 0.7 + 1e-12
        pitch = c.pitch_bias_rad + side * c.differential_pitch_bias_rad
        assert (
            abs(pitch)
            <= math.radians(cfg.joints.pitch_limit_deg - cfg.wingbeat.pitch_amplitude_deg) + 1e-12
        )
    rows = np.zeros((2001, len(STATE_COLUMNS)))
    sim.advance(2001, record_every=1, rec_t=np.zeros(2001, dtype=np.int64), rec_rows=rows)
    phi = rows[:, [STATE_COLUMNS.index("phi_l"), STATE_COLUMNS.index("phi_r")]]
    assert np.abs(phi).max() <= stroke + math.radians(0.5)
    with pytest.raises(ValueError, match="amplitude_rad is nan"):
        sim.set_command(WingbeatCommand(25.0, math.nan))
    sim.reset(command=wild)
    assert sim.commands_clipped == 1 and sim.command == c  # reset holds it too
    sim.reset()
    assert sim.commands_clipped == 0
    avg = AveragedSimulator(
        averaged_model(cfg, settings=FitSettings(samples=400, rotating=100)),
        build_vehicle(cfg, ground=False),
    )
    avg.set_command(wild)
    assert avg.commands_clipped == 1 and avg.command == c  # the same limits
