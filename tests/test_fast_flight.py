"""Flight in 5 m/s winds (docs/control.md, "A preset for 5 m/s"): the forward-flight trim
holds its tilt with the wing-pitch bias, the mean wind of a field can rise from zero, the
attitude loop slows down with a slower wingbeat, and pid-gs holds station on the
``delfly-nimble-class`` preset in a 5 m/s wind from ahead, the side and behind.
Measured values are in the docstrings."""

import math

import numpy as np
import pytest

from fwavsim.config.loader import load_vehicle
from fwavsim.config.schema import ConstantWindConfig
from fwavsim.io.sinks import MemorySink
from fwavsim.pipeline import build_episode
from fwavsim.sim.episode import run_episode
from fwavsim.sim.trim import max_pitch_bias_rad, trim_forward
from fwavsim.wind.gust import MeanOnset

from .conftest import short_episode

VEHICLE = "delfly-nimble-class"
SPEEDS = [0.0, 2.0, 4.0, 6.0]  # coarse, for speed


@pytest.fixture(scope="module")
def delfly():
    return load_vehicle(VEHICLE)


def test_pitch_bias_holds_the_trim_tilt(delfly):
    """5 m/s: the tilt alone trims at 51 deg; with a 40 deg trim tilt the wing-pitch bias
    (10.2 deg) makes up the rest, and the vertical and forward balance still hold."""
    free = trim_forward(delfly, 5.0, derivatives=False)
    held = trim_forward(delfly, 5.0, derivatives=False, tilt_target_deg=40.0)
    assert free.trimmed and held.trimmed, (free.message, held.message)
    assert free.command.pitch_bias_rad == 0.0 and math.degrees(free.tilt_rad) > 45.0
    assert held.tilt_rad == pytest.approx(math.radians(40.0), abs=1e-12)
    assert 0.0 < held.command.pitch_bias_rad < max_pitch_bias_rad(delfly)
    assert abs(held.residuals["forward_force_rel"]) < 2e-3
    assert "pitch bias" in held.message
    # Below the trim tilt nothing changes: 2 m/s trims at 25 deg with no pitch bias.
    slow = trim_forward(delfly, 2.0, derivatives=False, tilt_target_deg=40.0)
    assert slow.command.pitch_bias_rad == 0.0 and slow.tilt_rad < math.radians(30.0)


def test_sideways_trim_rolls_into_the_flight(delfly):
    """3 m/s along body +y: rolled 18.8 deg left side down, the differential amplitude
    (-1.4 deg) balancing the roll moment, the stroke bias untouched; the force in the
    body frame has the tilt's share along -y."""
    r = trim_forward(delfly, 3.0, derivatives=False, sideways=True)
    assert r.trimmed and r.sideways and "sideways" in r.message, r.message
    assert 15.0 < math.degrees(r.tilt_rad) < 23.0
    assert r.command.bias_rad == 0.0 and r.command.differential_amplitude_rad < 0.0
    fx, fy, fz = r.mean_force_body_n
    assert abs(fx) < 1e-3 * r.weight_n
    assert fy == pytest.approx(-r.weight_n * math.sin(r.tilt_rad), rel=5e-3)
    assert fz == pytest.approx(r.weight_n * math.cos(r.tilt_rad), rel=5e-3)


def test_mean_wind_onset():
    """``onset_s``: the mean rises from zero with a half-cosine; the sum keeps the full
    mean as its mean wind, and the episode's draws are the same as without the onset."""
    onset = MeanOnset((3.0, -4.0, 0.0), 2.0)
    times = np.array([0.0, 0.5, 1.0, 2.0, 3.0])
    expected = -3.0 * np.array([1.0, 0.5 * (1.0 + math.cos(math.pi / 4.0)), 0.5, 0.0, 0.0])
    np.testing.assert_allclose(onset.sample_times(times)[:, 0], expected)
    with pytest.raises(ValueError, match="onset_s"):
        MeanOnset((1.0, 0.0, 0.0), 0.0)
    wind = {
        "type": "fractal",
        "speed_m_s": 4.0,
        "direction_range_deg": [0.0, 360.0],
        "sigma_m_s": 0.5,
    }
    fields = [
        build_episode(short_episode(wind={**wind, "onset_s": s}), 3).sim.wind for s in (0.0, 2.0)
    ]
    points = np.array([[0.0, 0.0, 1.0], [0.3, -0.2, 1.1]])
    for t in (0.0, 1.0, 2.0, 2.5):
        ramp = 1.0 - 0.5 * (1.0 + math.cos(math.pi * min(t / 2.0, 1.0)))
        mean = fields[0].mean
        expected = fields[0].sample(points, t) - (1.0 - ramp) * mean
        np.testing.assert_allclose(fields[1].sample(points, t), expected, atol=1e-12)
    assert ConstantWindConfig(onset_s=1.0).onset_s == 1.0


def _hover(controller: dict, direction_deg: float, speed: float, duration_s: float):
    """Hover at 1 m on VEHICLE in a constant wind rising over 2 s; the summary and the
    position error [m] at the controller's updates from 3 s on."""
    cfg = short_episode(
        vehicle=VEHICLE,
        duration_s=duration_s,
        controller=controller,
        wind={
            "type": "constant",
            "speed_m_s": speed,
            "direction_deg": direction_deg,
            "onset_s": 2.0,
        },
    )
    setup = build_episode(cfg)
    sink = MemorySink()
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink])
    t_state, state = sink.table("state")
    t_ctrl, control = sink.table("control")
    at = np.clip(np.searchsorted(t_state, t_ctrl), 0, len(t_state) - 1)
    error = np.linalg.norm(state[at, 0:3] - control[:, 0:3], axis=1)
    return summary, error[t_ctrl >= 3.0e6]


def test_attitude_gains_follow_the_wingbeat():
    """A 17 Hz vehicle in a 1 m/s side wind: with the attitude gains tuned for 25 Hz the
    roll and yaw loops saturate the wingbeat in a limit cycle (max error 0.30 m over
    3-4 s, the differential amplitude at its bound); scaled to 17 Hz they hold (2.7 cm)."""
    errors = {}
    for reference_hz in (None, 25.0):
        controller = {"type": "hover-pid", "attitude_reference_hz": reference_hz}
        summary, error = _hover(controller, 90.0, 1.0, 4.0)
        assert summary.termination_reason == "duration"
        errors[reference_hz] = float(error.max())
    assert errors[25.0] < 0.05 and errors[None] > 4.0 * errors[25.0], errors


@pytest.mark.parametrize("direction_deg", [0.0, 45.0, 90.0, 180.0])
def test_pid_gs_and_l1_on_it_hold_station_in_5_m_s(direction_deg):
    """pid-gs on VEHICLE, hover in 5 m/s (blowing along +x, +x+y, +y, -x: the vehicle
    flies backwards, obliquely, sideways, forwards through the air), the wind on over
    2 s: the full 4.5 s flown and within 10 cm from 3 s on (measured 4.1-6.3 cm). L1 on
    it is no worse (within 5 mm of pid-gs's maximum error): its compensation fades out
    above 1-2 m/s of airspeed. Before that schedule, L1 on pid-gs swung in pitch by tens
    of degrees here, wandered 15-35 cm and flipped in one of the four."""
    schedule = {"schedule_speeds_m_s": SPEEDS}
    errors = {}
    for controller in ({"type": "pid-gs"}, {"type": "l1", "baseline": "pid-gs"}):
        summary, error = _hover({**controller, **schedule}, direction_deg, 5.0, 4.5)
        assert summary.termination_reason == "duration", summary.termination_message
        errors[controller["type"]] = float(error.max())
    assert errors["pid-gs"] < 0.1, errors
    assert errors["l1"] < errors["pid-gs"] + 0.005, errors
