import filecmp
import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from fwavsim.config import load_episode
from fwavsim.config.schema import ConstantWindConfig
from fwavsim.io.sinks import MemorySink
from fwavsim.pipeline import build_episode, run_config
from fwavsim.sim.episode import TERMINATION_REASONS, run_episode
from fwavsim.sim.records import CONTROL_COLUMNS, CYCLE_COLUMNS, STATE_COLUMNS

from .conftest import short_episode

FILES = [
    "state.csv",
    "state.parquet",
    "cycles.csv",
    "cycles.parquet",
    "control.csv",
    "control.parquet",
    "meta.json",
]


@pytest.mark.parametrize(("still_air", "max_error_m"), [(False, 0.2), (True, 0.08)])
def test_default_episode_flies_its_duration(still_air, max_error_m):
    """The default waypoint flight, in its turbulent breeze and in still air."""
    cfg = load_episode()
    if still_air:
        cfg = cfg.model_copy(update={"wind": ConstantWindConfig()})
    setup = build_episode(cfg)
    sink = MemorySink()
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink])
    assert summary.termination_reason == "duration", summary.termination_message
    z = sink.column("state", "pz")
    assert z.min() > 0.5  # never near the ground
    assert summary.stats["position_error_max_m"] < max_error_m
    wind_x = sink.column("state", "wind_body_x")
    assert (np.ptp(wind_x) > 0.5) != still_air


def test_files_columns_and_meta(tmp_path):
    cfg = short_episode(duration_s=0.3)
    (summary,) = run_config(cfg, tmp_path)
    ep = tmp_path / "episode_0000"
    assert sorted(p.name for p in ep.iterdir()) == sorted(FILES)
    assert not list(tmp_path.glob(".*partial"))
    header = (ep / "state.csv").read_text().splitlines()[0].split(",")
    assert header == ["t_us", *STATE_COLUMNS]
    table = pq.read_table(ep / "state.parquet")
    assert table.column_names == ["t_us", *STATE_COLUMNS]
    t_us = table.column("t_us").to_numpy()
    assert t_us.dtype == np.int64 and np.all(np.diff(t_us) == 500)  # 2 kHz
    assert pq.read_table(ep / "cycles.parquet").column_names == ["t_us", *CYCLE_COLUMNS]
    meta = json.loads((ep / "meta.json").read_text())
    assert meta["termination"]["reason"] == "duration"
    assert meta["versions"]["mujoco"].startswith("4.")
    assert meta["config"]["vehicle"]["name"] == "fwavsim-default"
    assert meta["rows"]["state"] == table.num_rows == summary.state_rows
    # Joint angles logged wrapped to [-pi, pi].
    for col in ("phi_l", "psi_r"):
        assert np.all(np.abs(table.column(col).to_numpy()) <= np.pi)
    # Their rates are the joints' velocities: the angles' derivative (central differences
    # at 2 kHz, 80 samples per wingbeat, agree to 3 % of the peak stroke rate here),
    # after the first 10 ms of servo start-up.
    peak = np.abs(table.column("phi_dot_l").to_numpy()).max()
    assert peak > 50.0  # about 2 pi f A
    for angle in ("phi", "theta", "psi"):
        for w in "lr":
            a, rate = (table.column(c).to_numpy() for c in (f"{angle}_{w}", f"{angle}_dot_{w}"))
            slope = np.gradient(a, 5e-4)[20:-1]
            assert np.abs(slope - rate[20:-1]).max() <= 0.05 * peak, (angle, w)
    # The control stream: one row per controller update (500 Hz), its reference and command.
    control = pq.read_table(ep / "control.parquet")
    assert control.column_names == ["t_us", *CONTROL_COLUMNS]
    assert meta["rows"]["control"] == control.num_rows == summary.control_rows == 150
    assert np.all(np.diff(control.column("t_us").to_numpy()) == 2000)
    assert np.allclose(control.column("ref_pz").to_numpy(), 1.0)
    amplitude = control.column("cmd_amplitude").to_numpy()
    assert np.all((amplitude > 0.5) & (amplitude < 1.5)) and np.ptp(amplitude) > 0  # feedback


def test_same_config_and_seed_give_identical_files(tmp_path):
    cfg = short_episode(
        duration_s=0.3, initial={"position_m": [0, 0, 1], "attitude_noise_deg": 2.0}
    )
    run_config(cfg, tmp_path / "a")
    run_config(cfg, tmp_path / "b")
    for name in FILES:
        assert filecmp.cmp(
            tmp_path / "a/episode_0000" / name, tmp_path / "b/episode_0000" / name, shallow=False
        ), name
    other = short_episode(
        duration_s=0.3, seed=1, initial={"position_m": [0, 0, 1], "attitude_noise_deg": 2.0}
    )
    run_config(other, tmp_path / "c")
    assert not filecmp.cmp(
        tmp_path / "a/episode_0000/state.csv", tmp_path / "c/episode_0000/state.csv", shallow=False
    )


def test_cycle_stream_averages_whole_wingbeats():
    """Each cycle row equals the time average of the per-step loads over that wingbeat
    (each step's loads act over [t, t + dt]; boundary steps count by their overlap)."""
    cfg = short_episode(
        duration_s=0.3, controller={"type": "open-loop"}, logging={"state_rate_hz": None}
    )
    setup = build_episode(cfg)
    sink = MemorySink()
    run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink])
    t = sink.column("state", "t_us").astype(float)
    start, end = sink.column("cycles", "t_us"), sink.column("cycles", "t_end_us")
    assert len(start) >= 6
    assert np.allclose(end - start, 1e6 / setup.trim.command.frequency_hz, atol=1.0)
    for name in ("aero_force_z", "aero_torque_y", "signed_lift_l"):
        per_step = sink.column("state", name)
        means = sink.column("cycles", name)
        scale = np.abs(per_step).max()
        for s0, s1, mean in zip(start, end, means):
            overlap = np.clip(np.minimum(t + 100.0, s1) - np.maximum(t, s0), 0.0, None)
            expected = (overlap * per_step).sum() / (s1 - s0)
            assert mean == pytest.approx(expected, abs=2e-4 * scale)


class _ExplodingWind:
    """Still air, then 3 km/s from ``t_blow`` on: drives the state to divergence."""

    uniform = True

    def __init__(self, t_blow: float):
        self.t_blow = t_blow

    def sample(self, points, t):
        return np.tile([3000.0 if t >= self.t_blow else 0.0, 0.0, 0.0], (len(points), 1))


NO_LIMITS = {
    "max_tilt_deg": 180.0,
    "max_speed_m_s": 1e9,
    "max_angular_rate_rad_s": 1e9,
    "min_altitude_m": -1e9,
    "max_altitude_m": 1e9,
    "on_ground_contact": False,
}


def test_divergence_stops_with_a_reason_and_no_bad_rows(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to MUJOCO_LOG.TXT here
    t_blow = 0.2
    cfg = short_episode(duration_s=1.0, controller={"type": "open-loop"}, termination=NO_LIMITS)
    setup = build_episode(cfg, wind=_ExplodingWind(t_blow))
    sink = MemorySink()
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink])
    assert summary.termination_reason == "diverged", summary.termination_message
    assert summary.duration_s < 0.5
    t_us, rows = sink.table("state")
    assert len(t_us) > 300  # the sound part up to the blow-up is kept
    assert np.all(np.isfinite(rows))
    assert t_us[-1] <= (t_blow + 0.002) * 1e6  # nothing after the last sound check
    speed = np.linalg.norm(rows[:, 7:10], axis=1)
    assert speed.max() < 50.0
    c_t, c_rows = sink.table("cycles")
    assert len(c_t) >= 3 and np.all(np.isfinite(c_rows))
    fz = sink.column("cycles", "aero_force_z")
    assert np.all(np.abs(fz) < 10 * cfg.vehicle.total_mass_kg * 9.81)
    assert c_rows[-1, 0] <= (t_blow + 0.002) * 1e6  # last kept wingbeat ended before


def test_long_control_period_keeps_every_row():
    cfg = short_episode(
        duration_s=1.2,
        controller={"type": "open-loop", "rate_hz": 1.0},
        logging={"state_rate_hz": None},
        termination=NO_LIMITS,
    )
    setup = build_episode(cfg)
    sink = MemorySink()
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink])
    t_us = sink.column("state", "t_us")
    assert summary.ticks == 12000 and len(t_us) == 12000
    assert np.all(np.diff(t_us) == 100)


def test_ground_contact_found_between_slow_control_ticks():
    cfg = short_episode(
        duration_s=1.5,
        initial={"position_m": [0, 0, 0.1]},
        controller={"type": "open-loop", "trim": False, "rate_hz": 1.0},
        vehicle={"preset": "fwavsim-default", "wingbeat": {"stroke_amplitude_deg": 20.0}},
    )
    setup = build_episode(cfg)
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [])
    assert summary.termination_reason == "ground_contact"
    assert summary.termination_reason in TERMINATION_REASONS
    # Falling 0.1 m minus the fuselage half-height takes ~0.1 s; checks run at >= 500 Hz.
    assert summary.duration_s < 0.2


def test_crash_on_ground_contact():
    cfg = short_episode(
        duration_s=1.5,
        initial={"position_m": [0, 0, 0.1]},
        controller={"type": "open-loop", "trim": False},
        vehicle={"preset": "fwavsim-default", "wingbeat": {"stroke_amplitude_deg": 20.0}},
    )
    setup = build_episode(cfg)
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [])
    assert summary.termination_reason == "ground_contact"


@pytest.mark.parametrize("vehicle", ["purdue-hummingbird", "colibri"])
def test_presets_hover(vehicle):
    cfg = short_episode(duration_s=1.5, vehicle=vehicle)
    setup = build_episode(cfg)
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [])
    assert summary.termination_reason == "duration", summary.termination_message
    assert summary.stats["position_error_max_m"] < 0.2


def test_csv_and_parquet_hold_the_same_values(tmp_path):
    cfg = short_episode(duration_s=0.1)
    run_config(cfg, tmp_path)
    ep = tmp_path / "episode_0000"
    table = pq.read_table(ep / "state.parquet")
    csv = np.loadtxt(ep / "state.csv", delimiter=",", skiprows=1)
    parquet = np.column_stack([table.column(c).to_numpy() for c in table.column_names])
    assert np.array_equal(csv, parquet)


def test_an_episode_without_cycle_averages_reads_back(tmp_path):
    """logging.cycle_averages = false: no cycles stream, and meta.json does not list one."""
    from fwavsim.io import open_episode

    cfg = short_episode(duration_s=0.1, logging={"cycle_averages": False, "control": False})
    run_config(cfg, tmp_path)
    ep = open_episode(tmp_path / "episode_0000")
    ep.check()
    assert "cycles" not in ep.meta["rows"] and not (ep.path / "cycles.csv").exists()
    assert ep.streams == ["state"]


def test_output_directory_of_another_run_is_refused(tmp_path):
    run_config(short_episode(duration_s=0.05, episodes=2), tmp_path)
    with pytest.raises(ValueError, match="of another run"):
        run_config(short_episode(duration_s=0.05, episodes=1), tmp_path)
    # The same run again replaces its episodes in place.
    run_config(short_episode(duration_s=0.05, episodes=2), tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode_0000", "episode_0001"]


def test_hover_holds_station_in_steady_wind():
    """1.5 m/s of wind: the flapping counter-force needs ~23 deg of tilt and a steady
    nose-up moment; the integrators must carry both and bring the vehicle back."""
    cfg = short_episode(duration_s=6.0, wind={"type": "constant", "velocity_m_s": [1.5, 0.5, 0.0]})
    setup = build_episode(cfg)
    sink = MemorySink()
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink])
    assert summary.termination_reason == "duration", summary.termination_message
    late = sink.column("state", "t_us") > 4.5e6
    offset = np.hypot(sink.column("state", "px")[late], sink.column("state", "py")[late])
    assert offset.max() < 0.05


def test_output_directory_with_another_configuration_is_refused(tmp_path):
    run_config(short_episode(duration_s=0.05, seed=7), tmp_path)
    with pytest.raises(ValueError, match="episode_0000 of another run"):
        run_config(short_episode(duration_s=0.05, seed=1), tmp_path)
    meta = json.loads((tmp_path / "episode_0000" / "meta.json").read_text())
    assert meta["seed"] == 7  # untouched


def test_interrupted_swap_restores_the_previous_episode(tmp_path):
    from fwavsim.io.sinks import EpisodeDirectorySink

    run_config(short_episode(duration_s=0.05), tmp_path)
    ep, old = tmp_path / "episode_0000", tmp_path / ".episode_0000.old"
    ep.rename(old)  # as if the process died between the two renames
    sink = EpisodeDirectorySink(ep)
    assert ep.is_dir() and not old.exists()
    sink.abort()
    assert (ep / "meta.json").is_file()


def test_advance_checks_its_buffers(default_vehicle):
    from fwavsim.sim.simulator import Simulator
    from fwavsim.vehicle.builder import build_vehicle

    sim = Simulator(build_vehicle(default_vehicle, ground=False))
    t = np.zeros(4, dtype=np.int64)
    with pytest.raises(ValueError, match="state buffer"):
        sim.advance(10, record_every=5, rec_t=t, rec_rows=np.zeros((4, 10)))
    with pytest.raises(ValueError, match="state buffer"):
        sim.advance(
            10, record_every=5, rec_t=t, rec_rows=np.zeros((4, len(STATE_COLUMNS))), rec_start=5
        )
    assert sim.advance(0) == (0, 0, 0)


def test_hover_turns_to_a_yaw_reference():
    """Yaw is heavily damped by the flapping counter-torque: the yaw loop must still turn
    the vehicle to a 20 deg heading within about a second, without large overshoot."""
    cfg = short_episode(
        duration_s=2.0, reference={"type": "hover", "position_m": [0, 0, 1], "yaw_deg": 20.0}
    )
    setup = build_episode(cfg)
    sink = MemorySink()
    run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink])
    c = sink.column
    yaw = np.degrees(
        np.arctan2(
            2 * (c("state", "qw") * c("state", "qz") + c("state", "qx") * c("state", "qy")),
            1 - 2 * (c("state", "qy") ** 2 + c("state", "qz") ** 2),
        )
    )
    t = c("state", "t_us") / 1e6
    assert abs(yaw[(t > 1.2) & (t < 1.3)].mean() - 20.0) < 3.0
    assert yaw.max() < 23.0


def test_no_stale_wingbeat_after_advancing_without_a_cycle_buffer(default_vehicle):
    """A wingbeat completed while no cycle buffer was given is not written later."""
    from fwavsim.sim.simulator import Simulator
    from fwavsim.vehicle.builder import build_vehicle

    sim = Simulator(build_vehicle(default_vehicle, ground=False))
    sim.advance(int(1.5 / 25.0 / sim.dt))  # 1.5 wingbeats, no buffer: one completes
    t = np.zeros(4, dtype=np.int64)
    rows = np.zeros((4, len(CYCLE_COLUMNS)))
    _, _, n = sim.advance(5, cyc_t=t, cyc_rows=rows)  # far from the next wrap
    assert n == 0
    _, _, n = sim.advance(int(1.0 / 25.0 / sim.dt), cyc_t=t, cyc_rows=rows)
    # The second wingbeat (40-80 ms); a stale first one would start at 0.
    assert n == 1 and t[0] == pytest.approx(1 / 25.0 * 1e6, abs=1.0)
    assert rows[0, 0] == pytest.approx(2 / 25.0 * 1e6, abs=1.0)
