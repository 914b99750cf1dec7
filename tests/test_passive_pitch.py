"""Passive pitch joints (joints.pitch = "passive"): model, configuration and dynamics."""

import math

import numpy as np
import pytest

from fwavsim.config import ConfigError, load_vehicle, vehicle_with
from fwavsim.diagnostics import validation as V
from fwavsim.sim.simulator import Simulator
from fwavsim.sim.trim import TetheredRig, trim, wing_motion
from fwavsim.vehicle.builder import build_vehicle

from .conftest import short_episode


@pytest.fixture(scope="module")
def passive():
    return load_vehicle("purdue-hummingbird-passive")


@pytest.fixture(scope="module")
def passive_trim(passive):
    return trim(passive, derivatives=False)


def test_passive_joint_is_a_spring_damper_with_stops_and_no_servo(passive):
    cfg = vehicle_with(
        passive,
        {
            "joints": {
                "pitch_stiffness_nm_per_rad": 2e-4,
                "pitch_damping_nms_per_rad": 3e-7,
                "pitch_rest_deg": 5.0,
                "pitch_stops_deg": [-40.0, 30.0],
            }
        },
    )
    vm = build_vehicle(cfg, fixed_base=True, dt_s=1e-4)
    m = vm.model
    assert m.nu == 4
    for side in ("left", "right"):
        j = m.joint(f"{side}_pitch")
        np.testing.assert_allclose(j.range, np.radians([-40.0, 30.0]))
        assert m.jnt_stiffness[j.id] == pytest.approx(2e-4)
        assert m.qpos_spring[j.qposadr[0]] == pytest.approx(math.radians(5.0))
        assert m.dof_damping[j.dofadr[0]] == pytest.approx(3e-7)
        assert m.jnt_solref[j.id][0] == pytest.approx(cfg.joints.pitch_stop_time_constant_s)
        assert all(m.actuator_trnid[a, 0] != j.id for a in range(m.nu))
    assert list(vm.joint_actuator) == [0, 1, -1, 2, 3, -1]
    sim = Simulator(vm)
    assert sim.wing_angles()[2] == pytest.approx(math.radians(5.0))  # starts at rest
    sim.run(500)
    loads = sim.loads()
    assert loads.joint_power_w[2] == 0.0 and loads.joint_power_w[5] == 0.0
    assert loads.reference_angles_rad[2] == pytest.approx(math.radians(5.0))
    assert abs(loads.joint_power_w[0]) > 0


@pytest.mark.parametrize(
    "joints,field",
    [
        ({"pitch": "driven", "pitch_stiffness_nm_per_rad": 1e-3}, "pitch_stiffness_nm_per_rad"),
        ({"pitch_stops_deg": [-50.0, 40.0]}, "pitch_stops_deg"),
        ({"pitch_stops_deg": [10.0, -10.0]}, "pitch_stops_deg"),
        ({"pitch_rest_deg": 44.0, "pitch_stops_deg": [-30.0, 30.0]}, "pitch_rest_deg"),
        ({"pitch_stiffness_nm_per_rad": -1.0}, "pitch_stiffness_nm_per_rad"),
        ({"pitch": "floppy"}, "joints.pitch"),
    ],
)
def test_bad_passive_pitch_settings_are_refused_at_load(passive, joints, field):
    with pytest.raises(ConfigError, match=field):
        vehicle_with(passive, {"joints": joints})


def test_a_stop_softer_than_the_integrator_allows_is_refused():
    with pytest.raises(ConfigError, match="pitch_stop_time_constant_s"):
        short_episode(
            vehicle={
                "preset": "purdue-hummingbird-passive",
                "joints": {"pitch_stop_time_constant_s": 1e-4},
            }
        )


def _one_wingbeat(cfg, command, record):
    sim = TetheredRig(cfg).settled(command)
    values = []
    for _ in range(int(round(1.0 / (command.frequency_hz * sim.dt)))):
        sim.step()
        values.append(record(sim))
    return np.array(values)


def test_stiff_spring_deflects_by_the_moment_a_servo_must_hold(passive):
    """A stiff spring (0.2 N m/rad: 700 Hz with the wing, 20 times the wingbeat) pitches the
    wing quasi-statically by M/k, M the aerodynamic, added-mass and inertial moment about
    the pitch axis. That moment is measured independently: the same wing with its pitch
    servo holding 0 deg, from MuJoCo's actuator force."""
    k = 0.2
    command = TetheredRig(passive).sim.command
    stiff = vehicle_with(passive, {"joints": {"pitch_stiffness_nm_per_rad": k}})
    held = vehicle_with(
        passive,
        {
            "joints": {
                "pitch": "driven",
                "pitch_damping_nms_per_rad": 0.0,
                "pitch_stops_deg": None,
            },
            "wingbeat": {"pitch_amplitude_deg": 0.0},
        },
    )
    psi = _one_wingbeat(stiff, command, lambda sim: sim.wing_angles()[2])
    act = build_vehicle(held, fixed_base=True).joint_actuator[2]
    expected = _one_wingbeat(held, command, lambda sim: -sim.data.actuator_force[act] / k)
    assert np.degrees(np.abs(psi).max()) < 1.5  # small: the stops are never reached
    rms = np.sqrt(np.mean((psi - expected) ** 2)) / np.sqrt(np.mean(expected**2))
    assert rms < 0.06 and np.corrcoef(psi, expected)[0, 1] > 0.998


def test_published_hinge_pitches_to_its_stops_at_mid_stroke(passive_trim):
    """flappy's free hinge with +-45 deg stops (Tu et al. 2019: passive pitch limited to
    +-45 deg): at hover the wing rides its stop at mid-stroke; the trim reports it."""
    assert passive_trim.hover_possible, passive_trim.message
    assert 40.0 <= passive_trim.wing.pitch_midstroke_deg <= 50.0
    assert passive_trim.to_dict()["wing"]["pitch_midstroke_deg"] == (
        passive_trim.wing.pitch_midstroke_deg
    )
    amplitude = math.degrees(passive_trim.command.amplitude_rad)
    assert amplitude < load_vehicle("purdue-hummingbird-passive").joints.stroke_limit_deg


def test_passive_pitch_converges_in_dt(passive, passive_trim):
    check = V.check_timestep(passive, command=passive_trim.command)
    assert check.passed, check
    coarse = TetheredRig(passive, dt_s=1e-4).wingbeat_rows(passive_trim.command)
    fine = TetheredRig(passive, dt_s=2.5e-5).wingbeat_rows(passive_trim.command)
    assert wing_motion(coarse).pitch_midstroke_deg == pytest.approx(
        wing_motion(fine).pitch_midstroke_deg, abs=0.5
    )


def test_passive_vehicle_hovers_free():
    from fwavsim.pipeline import build_episode
    from fwavsim.sim.episode import run_episode

    cfg = short_episode(duration_s=1.5, vehicle="purdue-hummingbird-passive")
    setup = build_episode(cfg)
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [])
    assert summary.termination_reason == "duration", summary.termination_message
    assert summary.stats["position_error_max_m"] < 0.2


def test_stops_softer_than_two_steps_are_refused_by_the_builder(passive):
    """The trim and the tethered rig build the model themselves: the builder refuses too."""
    with pytest.raises(ValueError, match="pitch_stop_time_constant_s"):
        build_vehicle(passive, dt_s=3e-4, fixed_base=True)
