import filecmp
import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from fwavsim.config import load_episode
from fwavsim.io.sinks import MemorySink
from fwavsim.pipeline import build_episode, run_config
from fwavsim.sim.episode import run_episode
from fwavsim.sim.records import CYCLE_COLUMNS, STATE_COLUMNS

from .conftest import short_episode

FILES = ["state.csv", "state.parquet", "cycles.csv", "cycles.parquet", "meta.json"]


def test_default_episode_flies_its_duration():
    cfg = load_episode()
    setup = build_episode(cfg)
    sink = MemorySink()
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink])
    assert summary.termination_reason == "duration", summary.termination_message
    z = sink.column("state", "pz")
    assert z.min() > 0.5  # never near the ground
    assert summary.stats["position_error_max_m"] < 0.3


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


def test_same_config_and_seed_give_identical_files(tmp_path):
    cfg = short_episode(
        duration_s=0.3, initial={"position_m": [0, 0, 1], "attitude_noise_deg": 2.0}
    )
    run_config(cfg, tmp_path / "a")
    run_config(cfg, tmp_path / "b")
    for name in FILES:
        assert filecmp.cmp(tmp_path / "a/episode_0000" / name, tmp_path / "b/episode_0000" / name,
                           shallow=False), name  # fmt: skip
    other = short_episode(
        duration_s=0.3, seed=1, initial={"position_m": [0, 0, 1], "attitude_noise_deg": 2.0}
    )
    run_config(other, tmp_path / "c")
    assert not filecmp.cmp(tmp_path / "a/episode_0000/state.csv",
                           tmp_path / "c/episode_0000/state.csv", shallow=False)  # fmt: skip


def test_cycle_stream_averages_whole_wingbeats():
    cfg = short_episode(duration_s=0.4, controller={"type": "open-loop"})
    setup = build_episode(cfg)
    sink = MemorySink()
    run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink])
    start = sink.column("cycles", "t_us")
    end = sink.column("cycles", "t_end_us")
    assert len(start) >= 8
    assert np.allclose(end - start, 1e6 / setup.trim.command.frequency_hz, atol=1.0)


def test_divergence_stops_with_a_reason():
    # An exploding state (body spin far beyond anything physical) with every other limit off.
    cfg = short_episode(initial={"position_m": [0, 0, 1], "angular_velocity_rad_s": [0, 0, 2e4]},
                        controller={"type": "open-loop", "trim": False},
                        termination={"max_tilt_deg": 180.0, "max_speed_m_s": 1e9,
                                     "max_angular_rate_rad_s": 1e9, "min_altitude_m": -1e9,
                                     "max_altitude_m": 1e9, "on_ground_contact": False})  # fmt: skip
    setup = build_episode(cfg)
    sink = MemorySink()
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink])
    assert summary.termination_reason == "diverged"
    _, rows = sink.table("state")
    assert np.all(np.isfinite(rows))


def test_crash_on_ground_contact():
    cfg = short_episode(duration_s=1.5, initial={"position_m": [0, 0, 0.1]},
                        controller={"type": "open-loop", "trim": False},
                        vehicle={"preset": "fwavsim-default",
                                 "wingbeat": {"stroke_amplitude_deg": 20.0}})  # fmt: skip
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
