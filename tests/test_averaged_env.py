"""The flight envs on the wingbeat-averaged model (``fidelity = "averaged"``): the same
interface as on the blade-element model, seeded determinism, and pid-gs flying both alike.
The model is fitted from a small free-rig sample here (``SAMPLES``); docs/averaged.md
measures the default fit."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import fwavsim.envs  # noqa: F401  (registers the ids)
from fwavsim.config.loader import ConfigError

from .conftest import seeded_rollout

SAMPLES = 400  # free-rig samples of the test fit (the default is 1600)
AVERAGED = {"fidelity": "averaged", "averaged_samples": SAMPLES}


def _quiet():
    warnings.filterwarnings("ignore", message="pid-gs: schedule stops")


@pytest.mark.parametrize("wind", [(0.0, 0.0), (1.0, 3.0)])
def test_the_interface_is_the_blade_element_envs(wind):
    """Spaces equal, the first observation of a seed equal (the same episode, start state
    and filters), and gymnasium's checker passes; in still air (a held wind) and in
    turbulence (sampled in the compiled loop)."""
    _quiet()
    kwargs = {"duration_s": 1.0, "wind_speed_m_s": wind, "baseline": "pid-gs"}
    full = gym.make("fwavsim/FigureEight-v0", **kwargs)
    avg = gym.make("fwavsim/FigureEight-v0", **kwargs, **AVERAGED)
    assert avg.observation_space == full.observation_space
    assert avg.action_space == full.action_space
    obs_f, info_f = full.reset(seed=4)
    obs_a, info_a = avg.reset(seed=4)
    assert np.array_equal(obs_f, obs_a)
    assert set(info_a) == set(info_f) | {"load_gains"}
    assert info_a["wind_speed_m_s"] == info_f["wind_speed_m_s"]
    check_env(avg.unwrapped, skip_render_check=True)


def test_the_same_seed_gives_the_same_episode():
    """Wind, start and every randomised factor (the fit's load gains included) come from
    the reset's seed."""
    randomize = {"mass_fraction": 0.1, "inertia_fraction": 0.2, "load_fraction": 0.1}
    kwargs = {"duration_s": 2.0, "wind_speed_m_s": (1.0, 3.0), "randomize": randomize}

    def run(seed):
        return seeded_rollout(seed, 30, **kwargs, **AVERAGED)

    a, info_a = run(3)
    b, info_b = run(3)
    c, info_c = run(8)
    assert np.array_equal(a, b) and info_a == info_b
    assert len(set(info_a["load_gains"])) == 6 and info_a["load_gains"] != info_c["load_gains"]
    n = min(len(a), len(c))
    assert not np.array_equal(a[:n], c[:n])


def test_pid_gs_flies_the_averaged_model_as_the_full_one():
    """pid-gs (zero residual) in a 2 m/s breeze with turbulence and a gust: on both
    models it holds the hover to the time limit, with tracking errors of the same size
    and trajectories a few centimetres apart."""
    _quiet()
    kwargs = {"duration_s": 3.0, "wind_speed_m_s": (2.0, 2.0), "baseline": "pid-gs"}
    paths, errors = {}, {}
    for name, extra in (("full", {}), ("averaged", AVERAGED)):
        env = gym.make("fwavsim/Hover-v0", **kwargs, **extra)
        env.reset(seed=1)
        path, err = [], []
        for _ in range(150):
            _, _, terminated, truncated, info = env.step(np.zeros(4, np.float32))
            path.append(env.unwrapped._setup.sim.base_state().position_m.copy())
            err.append(info["position_error_m"])
            if terminated or truncated:
                break
        assert truncated and not terminated, name
        paths[name], errors[name] = np.array(path), float(np.sqrt(np.mean(np.square(err))))
    gap = np.linalg.norm(paths["full"] - paths["averaged"], axis=1)
    assert errors["full"] < 0.06 and errors["averaged"] < 0.1
    assert np.median(gap) < 0.05 and gap.max() < 0.15


def test_bad_averaged_input_names_the_field():
    with pytest.raises(ConfigError, match="imu_samples"):
        gym.make(
            "fwavsim/Hover-v0",
            fidelity="averaged",
            imu_samples=4,
            observation=["position_error", "imu"],
        )
    with pytest.raises(ConfigError, match="load_fraction"):
        gym.make("fwavsim/Hover-v0", randomize={"load_fraction": 0.1})
    with pytest.raises(ConfigError, match="averaged_samples"):
        gym.make("fwavsim/Hover-v0", fidelity="averaged", averaged_samples=5)
    with pytest.raises(ConfigError, match="fidelity"):
        gym.make("fwavsim/Hover-v0", fidelity="quasi-steady")


def test_the_averaged_benchmark_runs():
    """``fwavsim bench --averaged``'s measurement, small (its figures are in
    docs/performance.md)."""
    from fwavsim.diagnostics.bench_averaged import bench_averaged

    b = bench_averaged(seconds=0.2, ns=(1, 4), modes=("alone, 3 m/s",), averaged_samples=SAMPLES)
    assert [r.n for r in b.fleet] == [1, 4] and b.fleet_step_s == pytest.approx(0.002)
    (row,) = b.envs
    assert row.blade_element > 0 and row.averaged_without_resets >= row.averaged > 0
    assert all(r.env_steps_per_s == pytest.approx(r.vehicle_steps_per_s / 10) for r in b.fleet)


def test_train_ppo_on_the_averaged_model(tmp_path, monkeypatch):
    """``fwavsim train ppo --fidelity averaged`` trains on the averaged model (the flag
    over the config's) and says so in train.json; --resume keeps the run's own model."""
    import json

    from typer.testing import CliRunner

    from fwavsim.cli import app
    from fwavsim.studies.control.rl import HYPERPARAMETERS

    monkeypatch.setitem(HYPERPARAMETERS, "n_steps", 64)
    monkeypatch.setitem(HYPERPARAMETERS, "batch_size", 64)
    config = tmp_path / "env.toml"
    config.write_text(
        f'duration_s = 1.0\nfidelity = "blade-element"\naveraged_samples = {SAMPLES}\n'
    )
    out = tmp_path / "ppo"
    args = ["train", "ppo", "--env", "fwavsim/Hover-v0", "--config", str(config)]
    args += ["--envs", "1", "--timesteps", "64", "--out", str(out), "--fidelity", "averaged"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    info = json.loads((out / "train.json").read_text())
    assert info["env_config"]["fidelity"] == "averaged" and info["env_steps"] >= 64
    assert "--fidelity averaged" in info["command"]
    again = CliRunner().invoke(app, [*args[:-2], "--resume", "--fidelity", "averaged"])
    assert again.exit_code == 2 and "drop --fidelity" in again.output
