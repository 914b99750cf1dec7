"""Gain-scheduled cascaded PID (fwavsim.control.pid_gs): the schedule interpolates the trim
sweep, the wind observer converges without the true wind, and the controller flies the
figure-eight and holds station in a head wind better than hover-pid. Measured values in
docs/control.md ("pid-gs")."""

import math
import warnings

import numpy as np
import pytest
from pydantic import ValidationError

from fwavsim.config.schema import PidGsControllerConfig, SimConfig
from fwavsim.control.l1 import L1Augmented
from fwavsim.control.pid_gs import COLUMNS, PidGs, TrimSchedule, build_pid_gs, cached_sweep
from fwavsim.io.sinks import MemorySink
from fwavsim.pipeline import build_episode, vehicle_inertia
from fwavsim.sim.episode import run_episode

from .conftest import short_episode
from .test_l1 import StepWind

SPEEDS = [0.0, 2.0, 4.0]  # coarse, for speed: fwavsim-default trims to 4 m/s with pitch bias
FIGURE = {
    "type": "figure-eight",
    "position_m": [0.0, 0.0, 1.0],
    "figure_eight": {
        "half_extents_m": [1.0, 0.5],
        "period_s": 8.0,
        "ramp_s": 2.0,
        "heading": "fixed",
    },
}


def _col(name: str) -> int:
    return COLUMNS.index(name)


@pytest.fixture(scope="module")
def sweeps(default_vehicle):
    """The forward and backward sweeps of pid-gs's default trim tilt (40 deg)."""
    return (
        cached_sweep(default_vehicle, SimConfig(), SPEEDS, 40.0),
        cached_sweep(default_vehicle, SimConfig(), [-v for v in SPEEDS], 40.0),
    )


def _fly(cfg, gs: bool, wind=None, tap=None):
    """Run ``cfg`` with hover-pid (``gs`` false) or pid-gs on ``SPEEDS``; ``tap(controller)``
    after every update. The position error [m] at the controller's updates, their times
    [s], the summary, the controller and the sink."""
    setup = build_episode(cfg, 0, wind=wind)
    controller = setup.controller
    if gs:
        gains = PidGsControllerConfig(schedule_speeds_m_s=SPEEDS)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the schedule stops at 2 m/s (tested below)
            controller = build_pid_gs(
                gains, cfg.vehicle, cfg.sim, setup.trim, vehicle_inertia(setup.sim)
            )
    if tap is not None:
        update = controller.update

        def tapped(t_s, state, reference):
            command = update(t_s, state, reference)
            tap(controller)
            return command

        controller.update = tapped
    sink = MemorySink()
    summary = run_episode(cfg, setup.sim, controller, setup.reference, [sink])
    t_state, state = sink.table("state")
    t_ctrl, control = sink.table("control")
    at = np.clip(np.searchsorted(t_state, t_ctrl), 0, len(t_state) - 1)
    return state[at, 0:3] - control[:, 0:3], t_ctrl / 1e6, summary, controller, sink


def test_schedule_interpolates_the_sweep(sweeps, default_vehicle):
    """Exact at the nodes, linear between them, tilt monotone through 0 (backwards
    nose-up), clamped beyond the ends; 4 m/s trims only with the wing-pitch bias (at its
    14 deg bound, the tilt 42.6 deg), and the trim is fore-aft mirrored."""
    forward, backward = sweeps
    assert cached_sweep(default_vehicle, SimConfig(), SPEEDS, 40.0) is forward  # once a process
    schedule = TrimSchedule.from_sweep(forward, backward)
    assert schedule.speeds_m_s.tolist() == [-4.0, -2.0, 0.0, 2.0, 4.0]
    assert schedule.limit_message is None
    assert forward[1].command.pitch_bias_rad == 0.0  # 34.5 deg: below the trim tilt
    assert forward[2].command.pitch_bias_rad == pytest.approx(math.radians(14.0))
    for r in forward + backward:
        row = schedule.at(r.airspeed_m_s)
        c, s = math.cos(r.tilt_rad), math.sin(r.tilt_rad)
        d = r.derivatives
        expected = {
            "tilt_rad": r.tilt_rad,
            "amplitude_rad": r.command.amplitude_rad,
            "bias_rad": r.command.bias_rad,
            "frequency_hz": r.command.frequency_hz,
            "collective_n": r.weight_n / c,
            "drag_n": r.weight_n * s / c,
            "dT_damplitude": s * d["dFx_damplitude"] + c * d["dFz_damplitude"],
            "dMx_ddiff_amplitude": d["dMx_ddiff_amplitude"] / c,
            "dMy_dbias": d["dMy_dbias"],
            "dMz_ddiff_split_cycle": d["dMz_ddiff_split_cycle"] / c,
            "pitch_bias_rad": r.command.pitch_bias_rad,
            "drag_slope_n_s_m": -d["dFx_dairspeed"],
        }
        for name, value in expected.items():
            assert row[_col(name)] == pytest.approx(value, rel=1e-12, abs=1e-15), name
    for odd in ("tilt_rad", "bias_rad", "drag_n", "pitch_bias_rad"):
        assert schedule.at(-4.0)[_col(odd)] == pytest.approx(
            -schedule.at(4.0)[_col(odd)], rel=0.02, abs=1e-3
        ), odd
    np.testing.assert_allclose(schedule.at(0.5), 0.75 * schedule.at(0.0) + 0.25 * schedule.at(2.0))
    tilts = [schedule.at(v)[_col("tilt_rad")] for v in np.linspace(-5.0, 5.0, 101)]
    assert np.all(np.diff(tilts) >= 0.0) and tilts[-1] > math.radians(40.0)
    np.testing.assert_array_equal(schedule.at(5.5), schedule.at(4.0))
    np.testing.assert_array_equal(schedule.at(-5.5), schedule.at(-4.0))
    # The observer's drag model goes on beyond the ends with the end node's force slope.
    for end in (4.0, -4.0):
        drag, slope = schedule.drag_model(end + math.copysign(1.0, end))
        row = schedule.at(end)
        assert slope == row[_col("drag_slope_n_s_m")] > 0.0
        assert drag == pytest.approx(row[_col("drag_n")] + math.copysign(slope, end))

    cfg = short_episode()
    setup = build_episode(cfg)
    with pytest.warns(UserWarning, match="schedule stops at 2 m/s.*; schedule stops at -2 m/s"):
        build_pid_gs(
            PidGsControllerConfig(schedule_speeds_m_s=SPEEDS, trim_tilt_deg=None),
            cfg.vehicle,
            cfg.sim,
            setup.trim,
            vehicle_inertia(setup.sim),
        )


def test_observer_estimates_a_constant_wind():
    """Hover in a 1.5 m/s head wind (along -x, on from the start): the estimate (which
    never sees the wind; VehicleState has none) is within 0.2 m/s from 1.5 s on and
    within 10 % at 4 s. Measured: 90 % reached at 0.97 s, -1.40 m/s at 4 s (the observer
    reads the difference between the rig's trim and free flight as wind)."""
    wind = -1.5
    estimates = []
    _, t, summary, controller, _ = _fly(
        short_episode(duration_s=4.0),
        True,
        StepWind(0.0, (wind, 0.0, 0.0)),
        lambda c: estimates.append(c.wind_m_s.copy()),
    )
    assert summary.termination_reason == "duration"
    estimates = np.array(estimates)
    assert np.all(np.abs(estimates[t >= 1.5, 0] - wind) < 0.2)
    assert abs(estimates[-1, 0] - wind) < 0.1 * abs(wind)
    assert np.all(np.abs(estimates[:, 2]) < 1e-12)  # horizontal only
    assert np.all(np.abs(estimates[t >= 1.5, 1]) < 0.1)  # nothing across the heading
    assert controller.airspeed_m_s == pytest.approx(-wind, abs=0.2)


def test_flies_the_figure_eight_better_than_hover_pid():
    """Still air, 1.0 x 0.5 m, 8 s laps, 2 s ramp, 6 s, fixed heading. Measured:
    pid-gs 0.028 m RMSE (max 0.040 m) against hover-pid's 0.078 m: the drag feed-forward
    removes the lag hover-pid's integral leaves."""
    cfg = short_episode(duration_s=6.0, reference=FIGURE)
    _, _, summary, controller, sink = _fly(cfg, True)
    assert isinstance(controller, PidGs) and summary.termination_reason == "duration"
    rmse = summary.stats["position_error_rms_m"]
    assert rmse < 0.05
    assert rmse < 0.078  # hover-pid's measured RMSE (tests/test_reference.py)
    assert np.ptp(sink.column("state", "px")) > 1.5  # it flew the figure


def test_holds_station_in_a_head_wind_that_blows_hover_pid_away():
    """Hover in a 3 m/s head wind from the start, 6 s: the trim needs 40 deg of tilt and 7
    deg of pitch bias (49.5 deg with the tilt alone), beyond hover-pid's 35 deg limit;
    pid-gs flies the schedule. Steady error, RMS over the last 2 s, measured: pid-gs
    0.014 m, hover-pid 4.0 m (blown downwind)."""
    cfg = short_episode(duration_s=6.0)
    wind = StepWind(0.0, (-3.0, 0.0, 0.0))
    steady = {}
    for gs in (False, True):
        error, t, summary, _, _ = _fly(cfg, gs, wind)
        assert summary.termination_reason == "duration"
        steady[gs] = float(np.sqrt(np.mean(np.sum(error[t >= 4.0] ** 2, axis=1))))
    assert steady[True] < 0.05, steady
    assert steady[True] <= steady[False], steady


def test_l1_wraps_pid_gs():
    """The L1 augmentation drives pid-gs through the same interface as hover-pid."""
    cfg = short_episode(duration_s=0.5)
    setup = build_episode(cfg)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        baseline = build_pid_gs(
            PidGsControllerConfig(schedule_speeds_m_s=SPEEDS),
            cfg.vehicle,
            cfg.sim,
            setup.trim,
            vehicle_inertia(setup.sim),
        )
    summary = run_episode(cfg, setup.sim, L1Augmented(baseline), setup.reference, [MemorySink()])
    assert summary.termination_reason == "duration"
    assert summary.stats["position_error_rms_m"] < 0.03  # measured 0.024 m; hover-pid 0.022 m


def test_config_is_bounded():
    with pytest.raises(ValidationError, match="schedule_speeds_m_s must start at 0"):
        PidGsControllerConfig(schedule_speeds_m_s=[0.0, 2.0, 1.0])
    with pytest.raises(ValidationError, match="observer_cutoff_hz"):
        PidGsControllerConfig(observer_cutoff_hz=0.0)
