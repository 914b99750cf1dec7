"""The component templates (one per kind, beside each protocol) work as written: each
satisfies its protocol and flies in one short episode together."""

import numpy as np
import pytest

from fwavsim.control.controller_template import PositionPD
from fwavsim.control.reference_template import CircleReference
from fwavsim.io.sink_template import NpzSink
from fwavsim.io.sinks import MemorySink
from fwavsim.pipeline import build_episode
from fwavsim.sensors.base import Sensor
from fwavsim.sensors.sensor_template import Barometer
from fwavsim.sim.episode import run_episode
from fwavsim.wind.base import WindField
from fwavsim.wind.wind_template import SineGust

from .conftest import short_episode


def test_the_circle_reference_has_exact_derivatives():
    ref = CircleReference(centre_m=(1.0, -1.0, 1.5), radius_m=0.4, speed_m_s=0.5)
    t, h = 0.7, 1e-5
    a, mid, b = ref.sample(t - h), ref.sample(t), ref.sample(t + h)
    np.testing.assert_allclose((b.position - a.position) / (2 * h), mid.velocity, atol=1e-8)
    np.testing.assert_allclose((b.velocity - a.velocity) / (2 * h), mid.acceleration, atol=1e-8)
    np.testing.assert_allclose((b.acceleration - a.acceleration) / (2 * h), mid.jerk, atol=1e-7)
    assert np.linalg.norm(mid.position - ref.centre) == pytest.approx(0.4)
    assert np.linalg.norm(mid.velocity) == pytest.approx(0.5)
    heading = np.array([np.cos(mid.yaw_rad), np.sin(mid.yaw_rad), 0.0])
    np.testing.assert_allclose(heading, mid.velocity / 0.5, atol=1e-12)  # nose along the path


def test_the_gust_is_uniform_and_samples_many_times_alike():
    gust = SineGust(mean_m_s=1.0, amplitude_m_s=0.5, frequency_hz=2.0, direction=(0, 3, 4))
    assert isinstance(gust, WindField) and gust.uniform
    at = gust.sample(np.zeros((4, 3)), 0.125)  # a quarter period: the peak
    np.testing.assert_allclose(at, np.tile([0.0, 0.9, 1.2], (4, 1)), atol=1e-12)
    times = np.linspace(0.0, 1.0, 7)
    many = gust.sample_times(times)
    for k, t in enumerate(times):
        np.testing.assert_array_equal(many[k], gust.sample(np.zeros((1, 3)), t)[0])


def test_every_template_flies_in_one_episode(tmp_path):
    cfg = short_episode(
        duration_s=0.4,
        controller={"type": "custom", "factory": "fwavsim.control.controller_template:make"},
    )
    setup = build_episode(cfg, wind=SineGust(mean_m_s=0.3, amplitude_m_s=0.2, frequency_hz=1.0))
    assert isinstance(setup.controller, PositionPD)
    baro = Barometer(cfg.sim.dt_s, np.random.default_rng(7))
    assert isinstance(baro, Sensor)
    reference = CircleReference(centre_m=(0.0, 0.0, 1.0), radius_m=0.05, speed_m_s=0.05)
    sink, npz = MemorySink(), NpzSink(tmp_path / "episode.npz")
    summary = run_episode(cfg, setup.sim, setup.controller, reference, [sink, npz], sensors=[baro])
    assert summary.termination_reason == "duration"
    npz.close({"termination": summary.termination_reason})
    saved = np.load(tmp_path / "episode.npz")
    for stream in ("baro", "state", "control"):
        t_us, rows = sink.table(stream)
        np.testing.assert_array_equal(saved[f"{stream}/t_us"], t_us)
        for j, column in enumerate(sink.columns[stream][1:]):
            np.testing.assert_array_equal(saved[f"{stream}/{column}"], rows[:, j])
    assert '"termination": "duration"' in str(saved["meta"])
    t_us, rows = sink.table("baro")
    assert len(t_us) == pytest.approx(0.4 * 50, abs=1) and np.all(np.diff(t_us) == 20_000)
    error = rows[:, 0] - rows[:, 1]
    assert 0.01 < np.std(error) < 0.2  # the configured 0.05 m of noise shows
    # The controller follows the circle: it leaves the start and stays near the path.
    position = np.column_stack([sink.column("state", f"p{a}") for a in "xyz"])
    radial = np.hypot(position[:, 0], position[:, 1])
    assert radial.max() > 0.01 and np.abs(position[:, 2] - 1.0).max() < 0.1
    # The wind at the body is the gust's at the last step (within one step's change).
    gust = 0.3 + 0.2 * np.sin(2 * np.pi * setup.sim.time_s)
    wind = setup.sim.loads().wind_body_m_s
    np.testing.assert_allclose(wind, [gust, 0.0, 0.0], atol=1e-3)


def test_the_barometer_repeats_after_reset():
    cfg = short_episode()
    setup = build_episode(cfg)
    baro = Barometer(cfg.sim.dt_s, np.random.default_rng(3))
    first = [baro.sample(setup.sim) for _ in range(5)]
    baro.reset()
    np.testing.assert_array_equal([baro.sample(setup.sim) for _ in range(5)], first)
