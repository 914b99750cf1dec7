"""Forward-flight trim (fwavsim.sim.trim.trim_forward / trim_sweep) and `fwavsim trim --speed
/ --sweep`. Tolerances in each check; measured values in docs/vehicles.md."""

import json
import math

import numpy as np
import pytest

from fwavsim.config import load_vehicle
from fwavsim.sim.simulator import Simulator
from fwavsim.sim.trim import TetheredRig, trim, trim_forward, trim_sweep
from fwavsim.vehicle.builder import build_vehicle

from .conftest import cli_in_process

TOLERANCE = 2e-3  # the trims' default: on |Fx|/W, |Fz/W - 1|, |My|/(W R)
SPEEDS = (0.0, 1.0, 2.0, 3.0)


@pytest.fixture(scope="module")
def sweep(purdue):
    return trim_sweep(purdue, SPEEDS)


def _at(sweep, speed):
    return sweep[SPEEDS.index(speed)]


def _pitched(tilt_rad):
    return (math.cos(0.5 * tilt_rad), 0.0, math.sin(0.5 * tilt_rad), 0.0)


def test_zero_speed_is_the_hover_trim(purdue, sweep):
    """V = 0 solves the hover equations with the tilt free: the same wingbeat within what
    the residual tolerance allows (2e-3 W over dFz/dA ~ 0.22 N/rad is 0.06 deg)."""
    hover = trim(purdue, derivatives=False)
    still = _at(sweep, 0.0)
    assert still.trimmed and hover.hover_possible
    assert still.command.frequency_hz == hover.command.frequency_hz
    assert abs(math.degrees(still.command.amplitude_rad - hover.command.amplitude_rad)) < 0.1
    assert abs(math.degrees(still.command.bias_rad - hover.command.bias_rad)) < 0.1
    assert abs(math.degrees(still.tilt_rad)) < 0.1
    assert still.power.parasite_w == 0.0
    assert still.power.servo_w == pytest.approx(hover.power.servo_w, rel=0.01)


def test_moderate_speed_trims_nose_down(purdue, sweep):
    """At 2 m/s: residuals within tolerance; the tilt is nose-down, and tan(tilt) is the
    zero-tilt drag over the weight to first order (measured ratio 1.08: the tilted stroke
    plane and the new wingbeat change the drag a little)."""
    r = _at(sweep, 2.0)
    assert r.trimmed, r.message
    res = r.residuals
    for key in ("forward_force_rel", "vertical_force_rel", "pitch_moment_rel"):
        assert abs(res[key]) < TOLERANCE, (key, res)
    assert abs(res["side_force_n"]) < 1e-6 * r.weight_n  # symmetric wingbeat
    assert r.tilt_rad > 0.0

    rig = TetheredRig(purdue)
    rig.set_flight(2.0, r.tilt_rad)
    rig.sim.reset(command=r.command)
    body_x = rig.sim.data.xmat[rig.vehicle.body_fuselage].reshape(3, 3)[:, 0]
    assert body_x[0] > 0.0 and body_x[2] < 0.0  # the nose points forward and down

    rig.set_flight(2.0, 0.0)
    level = rig.cycle_mean(_at(sweep, 0.0).command)  # the hover wingbeat, level, at 2 m/s
    drag_to_weight = -level.force_n[0] / r.weight_n
    assert drag_to_weight > 0.1  # a real drag, not noise
    assert 0.95 < math.tan(r.tilt_rad) / drag_to_weight < 1.2

    d = r.derivatives
    assert d["dFx_dairspeed"] < 0.0 and d["dFx_dtilt"] > 0.0  # drag grows; tilt thrusts
    # The drag slope sets the tilt: integrated from 0 it is near the drag measured above.
    assert 0.8 < -d["dFx_dairspeed"] * 2.0 / (drag_to_weight * r.weight_n) < 1.25


def test_tilt_grows_with_speed(sweep):
    assert all(r.trimmed for r in sweep), [r.message for r in sweep]
    tilts = [r.tilt_rad for r in sweep]
    assert np.all(np.diff(tilts) > math.radians(5.0)), np.degrees(tilts)
    assert [r.airspeed_m_s for r in sweep] == list(SPEEDS)


def test_released_trim_keeps_speed_and_altitude(purdue, sweep):
    """Released free from the 2 m/s trim (open loop; unstable, so 3 wingbeats), the vehicle
    keeps its speed and height (measured: -0.03 m/s, vz -0.008 m/s, +4 mm). Released level
    with the hover wingbeat it loses 0.5 m/s; at the tilt with the hover wingbeat it climbs
    at 0.08 m/s: the bounds tell them apart."""
    r = _at(sweep, 2.0)
    sim = Simulator(build_vehicle(purdue, ground=False))
    steps = 3 * round(1.0 / (r.command.frequency_hz * sim.dt))

    def release(command, tilt_rad):
        sim.reset(command=command, quaternion_wxyz=_pitched(tilt_rad), velocity_m_s=(2.0, 0, 0))
        start = sim.base_state().position_m[2]
        sim.run(steps)
        state = sim.base_state()
        return state.velocity_m_s, state.position_m[2] - start

    def holds(velocity, climb):
        return abs(velocity[0] - 2.0) < 0.1 and abs(velocity[2]) < 0.05 and abs(climb) < 0.02

    assert holds(*release(r.command, r.tilt_rad))
    hover = _at(sweep, 0.0).command
    assert not holds(*release(hover, 0.0))
    assert not holds(*release(hover, r.tilt_rad))


def test_a_failed_trim_is_reported_with_its_numbers(default_vehicle):
    """fwavsim-default needs more than 60 deg of tilt at 5 m/s (69 deg measured)."""
    r = trim_forward(default_vehicle, 5.0, derivatives=False)
    assert not r.trimmed and r.status == "tilt-limited"
    assert math.degrees(r.tilt_rad) == pytest.approx(60.0)
    assert r.residuals["forward_force_rel"] < -TOLERANCE  # still short of thrust there
    assert "60 deg" in r.message and r.derivatives == {}
    heavy = trim_forward(load_vehicle("tests/data/heavy.toml"), 1.0, derivatives=False)
    assert heavy.status == "lift-limited" and "of the weight" in heavy.message
    assert heavy.command.frequency_hz == pytest.approx(30.0)  # its max_frequency_hz


def fwavsim(*args):
    return cli_in_process(*args)  # a new interpreter per call would add its imports


def test_cli_speed_and_sweep():
    proc = fwavsim("trim", "purdue-hummingbird", "--speed", "1")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["trimmed"] and out["airspeed_m_s"] == 1.0 and out["tilt_deg"] > 5.0
    assert "dFx_dairspeed" in out["derivatives"] and "nose-down" in proc.stderr

    proc = fwavsim("trim", "purdue-hummingbird", "--sweep", "0:1:0.5")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert [r["airspeed_m_s"] for r in out] == [0.0, 0.5, 1.0]
    assert all(r["status"] == "trimmed" for r in out) and "tilt" in proc.stderr


@pytest.mark.parametrize(
    ("args", "text"),
    [
        (["--speed", "-1"], "--speed -1"),
        (["--speed", "31"], "--speed 31"),
        (["--sweep", "5:0:1"], "--sweep '5:0:1'"),
        (["--sweep", "0:5"], "start:stop:step"),
        (["--sweep", "0:5:0"], "step > 0"),
        (["--speed", "1", "--sweep", "0:1:1"], "not both"),
        (["--speed", "1", "--max-tilt", "90"], "--max-tilt 90"),
        (["--speed", "1", "--tilt-target", "70"], "--tilt-target 70"),
    ],
)
def test_cli_bad_forward_options(args, text):
    proc = fwavsim("trim", "fwavsim-default", *args)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and text in proc.stderr, proc.stderr
    assert proc.stdout == ""
