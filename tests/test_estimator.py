"""The strapdown IMU propagator (fwavsim.control.estimator) and controller_input: the
propagated state against the truth, its drift with noise, an episode flown on it, the
load-time refusal, meta.json's record and the untouched default path."""

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import fwavsim.control.estimator as estimator_module
from fwavsim.config import ConfigError
from fwavsim.control.estimator import ImuPropagator, quat_exp
from fwavsim.pipeline import build_episode, run_config
from fwavsim.sim.episode import _estimate_error, run_episode
from fwavsim.sim.simulator import VehicleState

from .conftest import short_episode

G = np.array([0.0, 0.0, -9.81])


def _propagate(duration_s: float, **imu) -> np.ndarray:
    """Hover-pid on the true state for ``duration_s`` [s] with the propagator running
    beside it; (position [m], velocity [m/s], attitude [rad]) error at every IMU tick."""
    cfg = short_episode(duration_s=duration_s, sensors={"imu": imu})
    setup = build_episode(cfg)
    sim, controller, reference = setup.sim, setup.controller, setup.reference
    (sensor,) = setup.sensors
    sensor.reset()
    propagator = ImuPropagator.for_simulator(sim, sensor)
    propagator.reset(sim.base_state(), 0)
    period = sensor.clock.period_ticks
    control_every = round(1.0 / (controller.rate_hz * sim.dt))
    assert control_every % period == 0
    errors = []
    for tick in range(0, round(duration_s / sim.dt), period):
        if sensor.clock.due(tick):  # sensors before the controller, as in run_episode
            propagator.update(tick, sensor.sample(sim))
        if tick % control_every == 0:
            t = sim.time_s
            sim.set_command(controller.update(t, sim.base_state(), reference.sample(t)))
        errors.append(_estimate_error(propagator.state(tick), sim.base_state()))
        sim.run(period)
    return np.array(errors)


def test_quaternion_exponential_is_exact():
    rotvec = np.array([0.3, -1.2, 2.0])
    expected = Rotation.from_rotvec(rotvec).as_quat(scalar_first=True)
    np.testing.assert_allclose(quat_exp(rotvec), expected, atol=1e-15)
    np.testing.assert_allclose(quat_exp(np.zeros(3)), [1, 0, 0, 0])


@pytest.mark.parametrize("mount_rpy_deg", [(0.0, 0.0, 0.0), (10.0, -20.0, 90.0)])
def test_spinning_vehicle_with_offset_imu_stays_put(mount_rpy_deg):
    """Level, spinning at 3 rad/s about its own z through the origin, an IMU 0.1 m out on
    x: the centripetal force it reads belongs to the lever arm, so the fuselage estimate
    stays at rest (synthetic rows, 1 kHz for 2 s)."""
    w, r = 3.0, np.array([0.1, 0.0, 0.0])
    mount = Rotation.from_euler("XYZ", mount_rpy_deg, degrees=True).as_matrix()
    rest = VehicleState(np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), np.array([0, 0, w]))
    propagator = ImuPropagator(None, r, mount, G, dt_s=1e-4)
    propagator.reset(rest, 0)
    force = np.array([-(w**2) * r[0], 0.0, 9.81])  # body frame: centripetal minus gravity
    row = np.concatenate([mount.T @ force, mount.T @ rest.angular_velocity_rad_s])
    for k in range(1, 2001):
        propagator.update(10 * k, row)
    state = propagator.state(20000)
    np.testing.assert_allclose(state.position_m, 0.0, atol=1e-6)
    np.testing.assert_allclose(state.velocity_m_s, 0.0, atol=1e-6)
    np.testing.assert_allclose(state.angular_velocity_rad_s, [0, 0, w], atol=1e-12)
    yaw = Rotation.from_quat(state.quaternion_wxyz, scalar_first=True).as_euler("XYZ")[2]
    assert yaw == pytest.approx(math.remainder(2.0 * w, 2 * math.pi), abs=1e-9)


@pytest.mark.parametrize(
    "mount", [{}, {"position_m": [0.01, 0.005, 0.01], "rpy_deg": [10.0, -20.0, 90.0]}]
)
def test_ideal_imu_tracks_the_truth_in_hover(mount):
    """No noise, 1 kHz, averaging filter, 1 s of hover: measured 0.78 mm (at the CoM) and
    0.59 mm (offset, rotated mount) position error at 1 s, attitude within 0.05 deg (a
    bounded offset: the gyro reports each step's start rate, the body turns at its end
    rate). The error is not zero: the 1 ms windows average a ~25 Hz wingbeat."""
    e = _propagate(1.0, preset="ideal", **mount)
    assert e[:, 0].max() < 2e-3
    assert np.degrees(e[:, 2].max()) < 0.1
    # With a lever arm the fuselage velocity carries the gyro window's lag times r
    # (measured <= 0.04 m/s at the wingbeat frequency); at the CoM 1.5 mm/s at 1 s.
    assert e[:, 1].max() < (0.06 if mount else 5e-3)


def test_noisy_imu_drifts():
    """The seed paper's IMU (0.1 m/s^2, 0.05 rad/s per sample at 1 kHz): measured 2.2 mm
    at 0.5 s and 40 mm at 2 s (seed 0), growing; the ideal IMU stays within 3.2 mm."""
    e = _propagate(2.0, preset="paper")[:, 0]
    at_half, at_end = e[len(e) // 4 - 1], e[-1]
    assert at_end > 4.0 * at_half
    assert 0.01 < at_end < 0.2


def test_episode_flies_on_the_estimate_and_meta_records_it(tmp_path):
    """hover-pid on the ideal IMU's estimate for 1 s stays airborne (measured: tracking
    RMS 21 mm, estimate error RMS 0.3 mm); the same episode on the true state flies
    differently; meta.json says which the controller saw."""
    runs = {}
    for choice in ("imu-propagated", "true-state"):
        cfg = short_episode(
            duration_s=1.0, controller_input=choice, sensors={"imu": {"preset": "ideal"}}
        )
        (summary,) = run_config(cfg, tmp_path / choice)
        assert summary.termination_reason == "duration", summary.termination_message
        ep = tmp_path / choice / "episode_0000"
        meta = json.loads((ep / "meta.json").read_text())
        assert meta["controller_input"] == meta["config"]["controller_input"] == choice
        runs[choice] = (meta["stats"], (ep / "state.csv").read_bytes())
    stats, state = runs["imu-propagated"]
    assert stats["position_error_max_m"] < 0.05
    assert stats["estimate_position_error_rms_m"] < 2e-3
    assert stats["estimate_attitude_error_rms_deg"] < 0.1
    true_stats, true_state = runs["true-state"]
    assert not any(k.startswith("estimate_") for k in true_stats)
    assert state != true_state


def test_imu_propagated_needs_an_imu():
    with pytest.raises(ConfigError, match=r"controller_input.*needs sensors\.imu"):
        short_episode(controller_input="imu-propagated")
    with pytest.raises(ConfigError, match="controller_input"):
        short_episode(controller_input="estimate", sensors={"imu": {}})


def test_default_path_builds_no_propagator(tmp_path, monkeypatch):
    """The default (true state, with an IMU logged) never constructs the propagator, so its
    files are those of before; run_episode refuses a mismatched estimator."""

    def refuse(*args, **kwargs):
        raise AssertionError("ImuPropagator constructed on the true-state path")

    monkeypatch.setattr(estimator_module.ImuPropagator, "__init__", refuse)
    cfg = short_episode(duration_s=0.1, sensors={"imu": {}})
    assert cfg.controller_input == "true-state"
    (summary,) = run_config(cfg, tmp_path)
    assert summary.completed
    setup = build_episode(cfg)
    assert setup.estimator is None
    with pytest.raises(ValueError, match="takes no estimator"):
        run_episode(cfg, setup.sim, setup.controller, setup.reference, estimator=object())
    cfg = cfg.model_copy(update={"controller_input": "imu-propagated"})
    with pytest.raises(ValueError, match="needs an estimator"):
        run_episode(cfg, setup.sim, setup.controller, setup.reference)
