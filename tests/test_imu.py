"""The IMU: truth at the site from the simulated body, the noise model, Allan fits, the
sensor clock and its place in episodes."""

import math

import allantools
import mujoco
import numpy as np
import pytest

from fwavsim.config import ConfigError, load_vehicle
from fwavsim.control.hover import OpenLoop
from fwavsim.io.sinks import MemorySink
from fwavsim.pipeline import build_episode
from fwavsim.sensors import IMU_PRESETS, ImuNoiseModel, SensorClock
from fwavsim.sensors.allan import fit_allan
from fwavsim.sim.episode import run_episode
from fwavsim.sim.simulator import Simulator
from fwavsim.vehicle.builder import build_vehicle
from fwavsim.vehicle.kinematics import WingbeatCommand

from .conftest import short_episode

G = 9.81
STILL = WingbeatCommand(frequency_hz=0.01, amplitude_rad=0.0)  # wings held still


def _no_aero(vehicle):
    aero = vehicle.aero.model_copy(update={"enabled": False, "body_drag": False})
    return vehicle.model_copy(update={"aero": aero})


def test_tethered_imu_reads_plus_g_and_no_rate():
    """Welded to the world, level: specific force (0, 0, +g) exactly, zero rate."""
    sim = Simulator(
        build_vehicle(load_vehicle("fwavsim-default"), fixed_base=True, ground=False), imu=True
    )
    sim.run(100)
    np.testing.assert_allclose(sim.read_imu(), [0, 0, G, 0, 0, 0], atol=1e-12)


def test_free_fall_reads_zero():
    """A falling vehicle with wings held still and no aerodynamics: zero specific force."""
    vehicle = _no_aero(load_vehicle("fwavsim-default"))
    sim = Simulator(build_vehicle(vehicle, ground=False), command=STILL, imu=True)
    sim.run(2000)
    out = sim.read_imu()
    assert np.abs(out[:3]).max() < 1e-3 * G
    assert sim.base_state().velocity_m_s[2] < -1.9  # it did fall (0.2 s)


def test_imu_truth_matches_mujoco_site_kinematics():
    """Tumbling in zero gravity with an offset, rotated mount: the per-step specific force
    and rate equal MuJoCo's own site velocity (mj_objectVelocity) differenced over the
    step, rotated into the site frame at the step start."""
    vehicle = _no_aero(load_vehicle("fwavsim-default"))
    model = build_vehicle(
        vehicle,
        ground=False,
        gravity_m_s2=0.0,
        imu_mount=((0.01, -0.005, 0.008), (10.0, -20.0, 35.0)),
    )
    sim = Simulator(model, command=STILL, imu=True)
    sim.reset(command=STILL, velocity_m_s=(0.3, 0.0, 0.1), angular_velocity_rad_s=(4.0, -3.0, 6.0))
    site = sim.model.site("imu").id

    def site_velocity():
        mujoco.mj_kinematics(sim.model, sim.data)
        mujoco.mj_comPos(sim.model, sim.data)
        mujoco.mj_comVel(sim.model, sim.data)
        v = np.zeros(6)
        mujoco.mj_objectVelocity(sim.model, sim.data, mujoco.mjtObj.mjOBJ_SITE, site, v, 0)
        return v[3:], v[:3], sim.data.site_xmat[site].reshape(3, 3).copy()

    for _ in range(5):
        v0, w0, r0 = site_velocity()
        sim.step()
        v1, _, _ = site_velocity()
        expected_f = r0.T @ ((v1 - v0) / sim.dt)
        out = sim.read_imu(average=False)
        np.testing.assert_allclose(out[:3], expected_f, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(out[3:], r0.T @ w0, rtol=1e-9, atol=1e-12)
    assert np.linalg.norm(expected_f) > 0.05  # the offset mount sees centripetal force


def _rest_on_ground(imu: dict, duration_s: float = 1.5):
    """The default vehicle with a box fuselage (it stands on its base) resting on the
    ground, wings still, IMU as configured."""
    cfg = short_episode(
        duration_s=duration_s,
        vehicle={"preset": "fwavsim-default", "fuselage": {"shape": "box"}},
        initial={"position_m": [0.0, 0.0, 0.0301]},
        controller={"type": "open-loop", "trim": False},
        termination={"on_ground_contact": False, "min_altitude_m": -1.0},
        sensors={"imu": imu},
    )
    setup = build_episode(cfg)
    setup.sim.reset(command=STILL, position_m=(0.0, 0.0, 0.0301))
    sink = MemorySink()
    run_episode(
        cfg,
        setup.sim,
        OpenLoop(STILL, rate_hz=100.0),
        setup.reference,
        [sink],
        sensors=setup.sensors,
    )
    return sink


def test_at_rest_on_the_ground_mean_is_g_and_noise_is_as_configured():
    sink = _rest_on_ground({"rate_hz": 500.0, "preset": "adis16448"})
    t = sink.column("imu", "t_us")
    assert t[0] == 2000 and np.all(np.diff(t) == 2000)  # 500 Hz on physics ticks
    late = t > 500_000  # settled on its contacts
    col = lambda n: sink.column("imu", n)[late]  # noqa: E731
    true = np.stack([col(f"true_{q}{a}") for q in "ag" for a in "xyz"], axis=1)
    # MuJoCo's soft contact lets the box creep (tilt ~3e-5 rad, 7e-5 rad/s): far below the
    # noise (0.045 m/s^2, 3.8e-3 rad/s per sample at 500 Hz).
    np.testing.assert_allclose(true[:, :3], np.tile([0, 0, G], (len(true), 1)), atol=2e-3)
    assert np.abs(true[:, 3:]).max() < 2e-4
    meas = np.stack([col(f"{q}{a}") for q in "ag" for a in "xyz"], axis=1)
    bias = np.stack([col(f"bias_{q}{a}") for q in "ag" for a in "xyz"], axis=1)
    noise = IMU_PRESETS["adis16448"]
    period = 1.0 / 500.0
    expected = [noise.accel_noise_density / np.sqrt(period)] * 3 + [
        noise.gyro_noise_density / np.sqrt(period)
    ] * 3
    std = (meas - true - bias).std(axis=0)
    # 500 samples: the sample std is within ~3 % (1 sigma); tolerance 10 %.
    np.testing.assert_allclose(std, expected, rtol=0.10)
    mean = (meas - true).mean(axis=0)
    assert np.all(np.abs(mean - bias.mean(axis=0)) < 4 * np.array(expected) / np.sqrt(late.sum()))


@pytest.mark.parametrize("preset", ["adis16448", "bmi088"])
def test_allan_fit_recovers_noise_density_and_random_walk(preset):
    """A static IMU (truth zero) over 24 h at 20 Hz: the overlapping Allan deviation's fit
    recovers the configured white-noise density and bias random walk within 10 % (over 48
    fits of 8 seeds: density within 0.2 %, random walk within 3 %; a 2 h record gives a
    random-walk scatter of about 5 %, worst 20 %)."""
    noise = IMU_PRESETS[preset]
    rate, record_s = 20.0, 24 * 3600.0
    model = ImuNoiseModel(noise, 1.0 / rate, np.random.default_rng(7))
    meas, _ = model.apply(np.zeros((int(record_s * rate), 6)))
    for axis, (nd, rw) in (
        (0, (noise.accel_noise_density, noise.accel_random_walk)),
        (3, (noise.gyro_noise_density, noise.gyro_random_walk)),
    ):
        taus, adev, _, _ = allantools.oadev(
            meas[:, axis], rate=rate, data_type="freq", taus="octave"
        )
        fit = fit_allan(taus, adev, record_s)
        assert fit.noise_density == pytest.approx(nd, rel=0.10)
        assert fit.random_walk == pytest.approx(rw, rel=0.10)


def test_batching_does_not_change_the_noise():
    noise = IMU_PRESETS["bmi088"]
    truth = np.random.default_rng(0).normal(size=(50, 6))
    whole, _ = ImuNoiseModel(noise, 1e-3, np.random.default_rng(3)).apply(truth)
    model = ImuNoiseModel(noise, 1e-3, np.random.default_rng(3))
    parts = np.vstack([model.apply(truth[i : i + 1])[0] for i in range(50)])
    np.testing.assert_allclose(parts, whole, rtol=0, atol=1e-15)


def test_flight_imu_shows_the_wingbeat():
    """Hovering, ideal IMU at 2 kHz: the specific-force spectrum peaks at harmonics of the
    wingbeat frequency; the vibration comes from the simulated body, not from a sine."""
    cfg = short_episode(duration_s=1.5, sensors={"imu": {"rate_hz": 2000.0, "preset": "ideal"}})
    setup = build_episode(cfg)
    sink = MemorySink()
    run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink], sensors=setup.sensors)
    t = sink.column("imu", "t_us")
    f_wb = setup.trim.command.frequency_hz
    keep = t > 300_000
    for name in ("true_ax", "true_az", "true_gy"):
        x = sink.column("imu", name)[keep]
        n = len(x) - len(x) % int(2000 / f_wb)  # whole wingbeats
        x = x[:n] - x[:n].mean()
        freq = np.fft.rfftfreq(n, 1 / 2000.0)
        power = np.abs(np.fft.rfft(x)) ** 2
        harmonics = np.isclose(freq / f_wb, np.round(freq / f_wb), atol=0.02) & (freq > 0)
        assert power[harmonics].sum() > 0.9 * power.sum(), name
        assert np.std(x) > 1.0 if name != "true_gy" else np.std(x) > 0.5


@pytest.mark.parametrize(
    ("imu", "match"),
    [
        ({"rate_hz": 3000.0}, "sensors.imu.rate_hz=3000.0 must divide the physics rate"),
        ({"rate_hz": 20000.0}, "sensors.imu.rate_hz=20000.0 must divide the physics rate"),
        ({"rate_hz": 0.0}, "sensors.imu.rate_hz"),
        ({"offset_s": 0.00015}, "sensors.imu.offset_s=0.00015 must be a whole number"),
        ({"preset": "mpu9250"}, "sensors.imu.preset"),
        ({"accel_noise_density": -1.0}, "sensors.imu.accel_noise_density"),
    ],
)
def test_bad_imu_config_refused(imu, match):
    with pytest.raises(ConfigError, match=match):
        short_episode(sensors={"imu": imu})


def test_sensor_clock():
    clock = SensorClock.from_rate(1000.0, 0.0005, 1e-4)
    assert (clock.period_ticks, clock.offset_ticks) == (10, 5)
    assert [k for k in range(40) if clock.due(k)] == [15, 25, 35]
    assert clock.next_after(0) == 15 and clock.next_after(15) == 25
    with pytest.raises(ValueError, match="whole number of steps"):
        SensorClock.from_rate(3000.0, 0.0, 1e-4)


def test_imu_same_seed_same_samples_and_wind_unchanged():
    """Same config and seed: identical IMU rows; adding the IMU leaves the state unchanged."""
    runs = []
    for imu in ({"preset": "bmi088"}, {"preset": "bmi088"}, None):
        cfg = short_episode(
            duration_s=0.2,
            wind={"type": "fractal", "sigma_m_s": 0.3},
            sensors={"imu": imu} if imu else {},
        )
        setup = build_episode(cfg)
        sink = MemorySink()
        run_episode(
            cfg, setup.sim, setup.controller, setup.reference, [sink], sensors=setup.sensors
        )
        runs.append(sink)
    assert np.array_equal(runs[0].table("imu")[1], runs[1].table("imu")[1])
    assert np.array_equal(runs[0].table("state")[1], runs[2].table("state")[1])


def test_imu_allan_cli(tmp_path):
    """``fwavsim imu allan`` on a 6 h static record at 20 Hz in the episode file layout."""
    import json
    import subprocess
    import sys

    from fwavsim.sensors.imu import IMU_COLUMNS

    noise = IMU_PRESETS["adis16448"]
    n = int(6 * 3600 * 20)
    meas, _ = ImuNoiseModel(noise, 0.05, np.random.default_rng(1)).apply(np.zeros((n, 6)))
    rows = np.zeros((n, len(IMU_COLUMNS)))
    rows[:, :6] = meas
    t_us = (np.arange(n) + 1) * 50_000
    path = tmp_path / "imu.csv"
    np.savetxt(
        path,
        np.column_stack([t_us, rows]),
        delimiter=",",
        comments="",
        header=",".join(["t_us", *IMU_COLUMNS]),
        fmt="%.17g",
    )
    proc = subprocess.run(
        [sys.executable, "-m", "fwavsim.cli", "imu", "allan", str(path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "allan.json").read_text())
    assert (tmp_path / "allan.png").stat().st_size > 10_000
    assert report["rate_hz"] == 20.0
    fit = report["axes"]["ax"]
    assert fit["noise_density"] == pytest.approx(noise.accel_noise_density, rel=0.05)
    assert fit["random_walk"] == pytest.approx(noise.accel_random_walk, rel=0.25)  # 6 h


def test_imu_truth_is_off_unless_asked_for():
    sim = Simulator(build_vehicle(load_vehicle("fwavsim-default"), ground=False))
    sim.run(10)
    with pytest.raises(RuntimeError, match="imu=True"):
        sim.read_imu()


def test_vibration_term_grows_with_turbulence():
    """With vibration_gain k, the accelerometer noise per sample is
    sqrt(sigma_white^2 + (k sigma_turb)^2); off (k = 0) by default."""
    from fwavsim.sensors import ImuSensor
    from fwavsim.wind import FractalNoiseWind

    assert IMU_PRESETS["adis16448"].vibration_gain == 0.0
    wind = FractalNoiseWind(np.random.default_rng(0), sigma_m_s=0.8)
    sim = Simulator(
        build_vehicle(load_vehicle("fwavsim-default"), fixed_base=True, ground=False),
        wind,
        imu=True,
    )
    noise = IMU_PRESETS["paper"].__class__(accel_sigma=0.1, vibration_gain=0.5)
    sensor = ImuSensor(noise, SensorClock(10), sim.dt, np.random.default_rng(1))
    rows = []
    for _ in range(1500):
        sim.run(10)
        rows.append(sensor.sample(sim))
    rows = np.array(rows)
    resid = rows[:, 0:3] - rows[:, 6:9] - rows[:, 12:15]
    expected = math.hypot(0.1, 0.5 * 0.8)
    np.testing.assert_allclose(resid.std(axis=0), expected, rtol=0.06)  # 1500 samples


def test_the_noise_summary_gives_kalibr_densities_for_every_preset():
    """meta.json's ``imu_noise`` and EuRoC's sensor.yaml: the preset's values where the
    config leaves them None, overrides as given, and a per-sample sigma as the density
    it equals at the output rate (sigma / sqrt(rate))."""
    from fwavsim.config.schema import ImuConfig
    from fwavsim.sensors.imu import imu_noise_summary

    s = imu_noise_summary(ImuConfig(preset="bmi088", gyro_random_walk=3e-5))
    assert s["gyro_noise_density"] == 2.4e-4 and s["gyro_random_walk"] == 3e-5
    assert s["kalibr"] == {
        "gyroscope_noise_density": 2.4e-4,
        "gyroscope_random_walk": 3e-5,
        "accelerometer_noise_density": 1.7e-3,
        "accelerometer_random_walk": 2.0e-4,
    }
    paper = imu_noise_summary(ImuConfig(preset="paper", rate_hz=400.0))["kalibr"]
    assert paper["gyroscope_noise_density"] == pytest.approx(0.05 / 20.0)
    assert paper["accelerometer_noise_density"] == pytest.approx(0.1 / 20.0)
    assert paper["gyroscope_random_walk"] == 0.0
