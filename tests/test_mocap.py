"""Motion capture (fwavsim.sensors.mocap) and the EKF that fuses it with the IMU
(fwavsim.control.estimator.MocapEkf, ``controller_input = "mocap-ekf"``)."""

import numpy as np
import pytest

from fwavsim.config.loader import ConfigError
from fwavsim.io.sinks import MemorySink
from fwavsim.pipeline import build_episode
from fwavsim.sensors.mocap import MocapSensor
from fwavsim.sim.episode import run_episode
from fwavsim.sim.records import STATE_COLUMNS

from .conftest import short_episode


def _run(duration_s: float, mocap: dict | None = None, imu: dict | None = None, **overrides):
    """pid-gs hovering on the mocap-ekf estimate; the summary, the sink and the setup."""
    cfg = short_episode(
        duration_s=duration_s,
        controller={"type": "pid-gs"},
        controller_input="mocap-ekf",
        sensors={"imu": imu or {}, "mocap": mocap or {}},
        **overrides,
    )
    setup = build_episode(cfg)
    sink = MemorySink()
    summary = run_episode(
        cfg,
        setup.sim,
        setup.controller,
        setup.reference,
        [sink],
        sensors=setup.sensors,
        estimator=setup.estimator,
    )
    return summary, sink, setup


def test_mocap_frames_are_noisy_poses_with_dropouts_in_bursts():
    """2 s at 100 Hz with 3 mm and 1 deg of noise, dropouts starting with probability
    0.05 and lasting 4 frames on average: the frames are the true poses plus noise of
    that size, about p L / (1 + p L) = 17 % of them dropped (NaN, valid 0), in bursts;
    a second run with the same seed gives the same frames."""
    mocap = {
        "position_sigma_m": 3e-3,
        "attitude_sigma_deg": 1.0,
        "dropout_probability": 0.05,
        "dropout_mean_frames": 4.0,
    }
    frames = []
    for _ in range(2):
        _, sink, _ = _run(2.0, mocap)
        frames.append(sink.table("mocap"))
    (t_us, rows), (t2, rows2) = frames
    np.testing.assert_array_equal(t_us, t2)
    np.testing.assert_array_equal(rows, rows2)
    assert len(t_us) == 199 and np.all(np.diff(t_us) == 10_000)  # 0.01 .. 1.99 s
    dropped = rows[:, 7] == 0.0
    assert np.all(np.isnan(rows[dropped, :7])) and not np.any(np.isnan(rows[~dropped]))
    assert not np.any(np.isnan(rows[:, 8:]))  # the truth, dropped or not
    assert 0.08 < dropped.mean() < 0.3, dropped.mean()
    starts = np.count_nonzero(np.diff(dropped.astype(int)) == 1)
    assert dropped.sum() / max(starts, 1) > 2.0  # bursts, not single frames
    t_state, state = sink.table("state")
    at = np.searchsorted(t_state, t_us)
    assert np.all(t_state[at] == t_us)  # stamped at the capture tick, whose truth it has
    p = STATE_COLUMNS.index("px")
    np.testing.assert_array_equal(rows[:, 8:15], state[at, p : p + 7])
    error = rows[~dropped, 0:3] - rows[~dropped, 8:11]
    assert 2e-3 < error.std() < 4e-3, error.std()
    q_true = rows[~dropped, 11:15]
    angle = 2.0 * np.arccos(np.clip(np.abs(np.sum(rows[~dropped, 3:7] * q_true, axis=1)), 0, 1))
    assert 1.0 < np.degrees(np.sqrt(np.mean(angle**2))) < 2.5  # sqrt(3) deg expected


def test_the_ekf_holds_the_estimate_within_millimetres():
    """pid-gs on the EKF's estimate for 3 s of hover with the default tracker (100 Hz,
    0.5 mm, 0.2 deg, 10 ms, 1 % dropouts) and IMU (ADIS16448): measured 0.3 mm position
    RMS, 5 mm/s velocity, 0.06 deg attitude, 297 frames applied; it holds hover within
    29 mm."""
    summary, _, setup = _run(3.0)
    assert summary.termination_reason == "duration"
    s = summary.stats
    assert s["estimate_position_error_rms_m"] < 1e-3, s
    assert s["estimate_velocity_error_rms_m_s"] < 0.01, s
    assert s["estimate_attitude_error_rms_deg"] < 0.2, s
    assert s["position_error_max_m"] < 0.05, s
    assert setup.estimator.applied > 250 and setup.estimator.rejected == 0


def test_the_ekf_rides_out_latency_dropouts_and_a_biased_imu():
    """A poor setup: 50 Hz, 30 ms of latency, dropouts of 10 frames (0.2 s) starting with
    probability 0.05 (49 % of the frames lost), and an accelerometer turn-on bias of
    0.3 m/s^2 std per axis: the estimate stays within 1 cm (measured 2.3 mm RMS, 12 mm
    at worst), the vehicle flies the 3 s, and the accelerometer bias is learnt (the IMU
    stream's bias columns give the truth; measured within 0.009 m/s^2 after 3 s)."""
    mocap = {
        "rate_hz": 50.0,
        "latency_s": 0.03,
        "dropout_probability": 0.05,
        "dropout_mean_frames": 10.0,
    }
    summary, sink, setup = _run(3.0, mocap, imu={"accel_turn_on_bias": 0.3})
    assert summary.termination_reason == "duration"
    assert summary.stats["estimate_position_error_rms_m"] < 0.01, summary.stats
    _, imu = sink.table("imu")
    ekf = setup.estimator
    true_bias = ekf.mount @ imu[-1, 12:15]
    assert np.linalg.norm(true_bias) > 0.2  # the draw is a real bias
    assert np.linalg.norm(ekf.bias_accel - true_bias) < 0.05, (ekf.bias_accel, true_bias)


def test_mocap_ekf_needs_an_imu_and_a_tracker():
    with pytest.raises(ConfigError, match=r"mocap-ekf.*needs sensors\.imu and sensors\.mocap"):
        short_episode(controller_input="mocap-ekf", sensors={"imu": {}})
    with pytest.raises(ConfigError, match=r"sensors\.mocap\.latency_s"):
        short_episode(sensors={"mocap": {"latency_s": 0.01234567}})
    with pytest.raises(ConfigError, match="dropout_probability"):
        short_episode(sensors={"mocap": {"dropout_probability": 0.9}})


def test_a_dropped_frame_draws_as_many_numbers():
    """The noise stream advances the same whether a frame drops or not, so the dropout
    setting changes no tracked frame's noise."""

    class Pose:
        def base_state(self):
            from fwavsim.sim.simulator import VehicleState

            return VehicleState(np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3))

    rows = []
    for p in (0.0, 0.3):
        sensor = MocapSensor(1e-4, np.random.default_rng(3), dropout_probability=p)
        sensor.reset()
        rows.append(np.array([sensor.sample(Pose()) for _ in range(50)]))
    tracked = rows[1][:, 7] == 1.0
    assert 0 < tracked.sum() < 50
    np.testing.assert_array_equal(rows[0][tracked], rows[1][tracked])
