"""The gymnasium environments, the threaded vector env, PPO training and the ppo
controller (docs/rl.md)."""

import itertools
import json
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import fwavsim.envs  # registers the ids
from fwavsim.config.loader import ConfigError, episode_from_dict, load_episode
from fwavsim.envs.vector import make_vector, sb3_vec_env
from fwavsim.pipeline import build_episode
from fwavsim.sim.episode import run_episode

from .conftest import seeded_rollout

SHORT = {"duration_s": 1.0, "wind_speed_m_s": (1.0, 3.0)}
RANDOMIZED = {
    "mass_fraction": 0.1,
    "inertia_fraction": 0.2,
    "wingbeat_frequency_fraction": 0.05,
    "servo_bandwidth_fraction": 0.2,
}


def _quiet():
    warnings.filterwarnings("ignore", message="pid-gs: schedule stops")


@pytest.mark.parametrize("env_id", ["fwavsim/Hover-v0", "fwavsim/FigureEight-v0"])
def test_check_env_passes(env_id):
    env = gym.make(env_id, **SHORT)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space.shape == (27,) and env.action_space.shape == (4,)


def test_registered_ids_resolve_by_module():
    """``gymnasium.make("fwavsim.envs:<id>")`` imports the package that registers the ids
    (gymnasium 1.x has no plugin entry points)."""
    env = gym.make("fwavsim.envs:fwavsim/Hover-v0", duration_s=1.0)
    assert env.spec.id == "fwavsim/Hover-v0" and env.unwrapped.config.task == "hover"
    assert set(fwavsim.envs.ENV_IDS) <= set(gym.registry)


def test_the_same_seed_gives_identical_observations():
    """Wind, turbulence, gust and the physical randomisation all come from the reset's
    seed: the same seed repeats the episode bit for bit, another changes it."""
    kwargs = {**SHORT, "randomize": RANDOMIZED, "duration_s": 2.0}

    def run(seed):
        return seeded_rollout(seed, 40, **kwargs)

    a, info_a = run(11)
    b, info_b = run(11)
    c, info_c = run(12)
    assert np.array_equal(a, b) and info_a == info_b
    assert info_c["wind_speed_m_s"] != info_a["wind_speed_m_s"]
    assert info_a["mass_factor"] != 1.0 and info_a["servo_bandwidth_factor"] != 1.0
    n = min(len(a), len(c))
    assert not np.array_equal(a[:n], c[:n])


@pytest.mark.parametrize("baseline", ["none", "pid-gs"])
def test_vector_env_equals_single_envs_bit_for_bit(baseline):
    """N vehicles stepped on threads, autoresets included (the policy alone falls within
    1 s), equal N single envs seeded seed + i."""
    _quiet()
    kwargs = {**SHORT, "baseline": baseline, "randomize": RANDOMIZED}
    n = 3
    venv = make_vector("fwavsim/FigureEight-v0", n, threads=2, **kwargs)
    singles = [gym.make("fwavsim/FigureEight-v0", **kwargs) for _ in range(n)]
    obs, _ = venv.reset(seed=5)
    assert np.array_equal(obs, np.stack([e.reset(seed=5 + i)[0] for i, e in enumerate(singles)]))
    rng = np.random.default_rng(1)
    restart = [False] * n
    ends = 0
    for _ in range(70):
        actions = rng.uniform(-1.0, 1.0, (n, 4)).astype(np.float32)
        obs, rewards, terminated, truncated, _ = venv.step(actions)
        for i, env in enumerate(singles):
            if restart[i]:
                o, r, te, tr = (*env.reset()[:1], 0.0, False, False)
            else:
                o, r, te, tr, _ = env.step(actions[i])
            restart[i] = te or tr
            ends += restart[i]
            assert np.array_equal(obs[i], o) and rewards[i] == r
            assert (terminated[i], truncated[i]) == (te, tr)
    venv.close()
    assert ends >= n  # every vehicle went through a reset


def test_sb3_adapter_resets_in_the_same_step():
    venv = make_vector("fwavsim/Hover-v0", 2, autoreset_mode="SameStep", **SHORT)
    vec = sb3_vec_env(venv)
    vec.seed(3)
    obs = vec.reset()
    assert obs.shape == (2, 27)
    for _ in range(60):
        vec.step_async(np.zeros((2, 4), np.float32))
        obs, _, dones, infos = vec.step_wait()
        if dones.any():
            i = int(np.flatnonzero(dones)[0])
            assert infos[i]["terminal_observation"].shape == (27,)
            assert "TimeLimit.truncated" in infos[i]
            break
    else:
        pytest.fail("no episode ended")
    vec.close()
    with pytest.raises(ValueError, match="SameStep"):
        sb3_vec_env(make_vector("fwavsim/Hover-v0", 1, **SHORT))


def test_bad_env_input_names_the_field():
    with pytest.raises(ConfigError, match="control_rate_hz"):
        gym.make("fwavsim/Hover-v0", control_rate_hz=0.0)
    with pytest.raises(ConfigError, match="wind_speed_m_s"):
        gym.make("fwavsim/Hover-v0", wind_speed_m_s=(4.0, 2.0))
    with pytest.raises(ConfigError, match="inner_rate_hz"):
        gym.make("fwavsim/Hover-v0", control_rate_hz=30.0)
    with pytest.raises(ConfigError, match="task"):
        gym.make("fwavsim/Hover-v0", task="figure-eight")


def test_reward_and_termination_semantics():
    """The policy alone with zero action leaves the trim open-loop: the vehicle falls and
    the episode terminates (with the crash penalty); a residual on pid-gs flies to the
    time limit and is truncated."""
    _quiet()
    env = gym.make("fwavsim/Hover-v0", duration_s=2.0, wind_speed_m_s=(0.0, 0.0))
    env.reset(seed=0)
    for _ in range(100):
        _, reward, terminated, truncated, info = env.step(np.zeros(4, np.float32))
        if terminated or truncated:
            break
    assert terminated and not truncated and reward < -5.0 and "termination" in info
    env = gym.make("fwavsim/Hover-v0", duration_s=2.0, wind_speed_m_s=(0.0, 0.0), baseline="pid-gs")
    env.reset(seed=0)
    total, steps = 0.0, 0
    for _ in range(100):
        _, reward, terminated, truncated, info = env.step(np.zeros(4, np.float32))
        total += reward
        steps += 1
        if terminated or truncated:
            break
    assert truncated and not terminated and steps == 100
    assert 1.8 < total < 2.0  # alive 1/s for 2 s, less a small tracking penalty
    assert info["position_error_m"] < 0.05


def test_dt_reward_terms_and_success():
    """``env.dt`` is the policy period; ``info["reward_terms"]`` sums to the reward (the
    crash included); ``info["is_success"]`` comes at the episode's end: False for a fall,
    True at the time limit."""
    _quiet()
    env = gym.make("fwavsim/Hover-v0", duration_s=1.0, wind_speed_m_s=(0.0, 0.0))
    assert env.unwrapped.dt == pytest.approx(0.02)
    for baseline, success in (("none", False), ("pid-gs", True)):
        env = gym.make(
            "fwavsim/Hover-v0", duration_s=1.0, wind_speed_m_s=(0.0, 0.0), baseline=baseline
        )
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        for _ in range(100):
            _, reward, terminated, truncated, info = env.step(
                rng.uniform(-0.3, 0.3, 4).astype(np.float32)
            )
            terms = info["reward_terms"]
            assert sum(terms.values()) == pytest.approx(reward, abs=1e-12)
            assert terms["action"] < 0.0 and terms["alive"] > 0.0
            if terminated or truncated:
                break
            assert "is_success" not in info
        assert info["is_success"] is success and (terms["crash"] < 0.0) is not success


def test_the_learning_curve_has_return_and_length_panels(tmp_path):
    """curve.png: the return and the episode length against env-steps, titled with the
    env id."""
    import matplotlib.image

    from fwavsim.studies.control.rl import CURVE_COLUMNS, draw_curve

    curve = tmp_path / "curve.csv"
    rows = [",".join(CURVE_COLUMNS), "1024,1.0,10,-9.5,30.0", "2048,2.0,20,-8.0,60.0"]
    curve.write_text("\n".join(rows) + "\n")
    draw_curve(curve, tmp_path / "curve.png", "fwavsim/Hover-v0")
    image = matplotlib.image.imread(tmp_path / "curve.png")
    assert image.shape[:2] == (500, 600)  # 6 x 5 in at 100 dpi
    # Each half holds a curve in matplotlib's first colour (31, 119, 180).
    blue = np.all(np.abs(image[..., :3] - np.array([31, 119, 180]) / 255) < 0.05, axis=-1)
    assert blue[:250].sum() > 50 and blue[250:].sum() > 50


def test_ppo_cli_writes_model_curve_and_resumes(tmp_path, monkeypatch):
    """A short seeded run through the CLI: the checkpoint, the numpy policy (equal to
    the torch policy's deterministic action), the curve and train.json; --resume goes on
    to the larger budget. SB3's default logger, which makes an empty folder in the temporary
    directory per run, is not used."""
    import tempfile

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize
    from typer.testing import CliRunner

    from fwavsim.cli import app
    from fwavsim.control.ppo import load_policy
    from fwavsim.studies.control.rl import HYPERPARAMETERS

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    config = tmp_path / "env.toml"
    config.write_text("duration_s = 1.0\nwind_speed_m_s = [0.0, 1.0]\n")
    # Rollouts of 2 x 128 env-steps, not 2 x 512: the run's files, checkpoints and resume
    # are checked, not what it learns.
    monkeypatch.setitem(HYPERPARAMETERS, "n_steps", 128)
    monkeypatch.setitem(HYPERPARAMETERS, "batch_size", 128)
    out = tmp_path / "ppo"
    args = [
        "train",
        "ppo",
        "--env",
        "fwavsim/Hover-v0",
        "--config",
        str(config),
        "--envs",
        "2",
        "--seed",
        "3",
        "--out",
        str(out),
        "--checkpoint-every",
        str(2 * HYPERPARAMETERS["n_steps"]),
    ]
    rollout = 2 * HYPERPARAMETERS["n_steps"]  # env-steps per rollout on 2 envs
    result = CliRunner().invoke(app, [*args, "--timesteps", str(2 * rollout)])
    assert result.exit_code == 0, result.output
    for name in (
        "model.zip",
        "vecnormalize.pkl",
        "policy.npz",
        "curve.csv",
        "curve.png",
        "train.json",
    ):
        assert (out / name).is_file(), name
    info = json.loads((out / "train.json").read_text())
    assert info["seed"] == 3 and info["timesteps"] == info["env_steps"] == 2 * rollout
    assert info["command"].startswith("fwavsim train ppo") and info["revision"]
    assert info["wall_s"] > 0 and info["env_config"]["duration_s"] == 1.0
    rows = (out / "curve.csv").read_text().splitlines()
    assert rows[0].startswith("env_steps,") and len(rows) == 1 + 2
    model = PPO.load(str(out / "model.zip"), device="cpu")
    norm = VecNormalize.load(
        str(out / "vecnormalize.pkl"),
        sb3_vec_env(
            make_vector(
                "fwavsim/Hover-v0", 1, autoreset_mode="SameStep", config={"duration_s": 1.0}
            )
        ),
    )
    policy = load_policy(out / "policy.npz")
    obs = np.random.default_rng(0).normal(size=(5, 27)).astype(np.float32)
    with torch.no_grad():
        expected = model.predict(norm.normalize_obs(obs), deterministic=True)[0]
    assert np.allclose([policy(o) for o in obs], np.clip(expected, -1, 1), atol=1e-5)
    resume = [a for a in args if a not in ("--config", str(config))]
    again = CliRunner().invoke(app, [*resume, "--timesteps", str(3 * rollout), "--resume"])
    assert again.exit_code == 0, again.output
    resumed = json.loads((out / "train.json").read_text())
    assert resumed["env_steps"] == 3 * rollout
    assert len((out / "curve.csv").read_text().splitlines()) == 1 + 3
    # The command that made the run stays, the resume is added, the episode count goes on.
    assert resumed["command"] == info["command"] and len(resumed["resumed"]) == 1
    assert resumed["episodes"] > info["episodes"] > 0
    # Resuming a finished run, without --env, --seed or --envs (the run's own), keeps it.
    bare = ["train", "ppo", "--out", str(out), "--resume", "--timesteps", str(3 * rollout)]
    done = CliRunner().invoke(app, bare)
    assert done.exit_code == 0, done.output
    finished = json.loads((out / "train.json").read_text())
    assert finished["episodes"] == resumed["episodes"] and finished["seed"] == 3
    for option, value in (("--seed", "4"), ("--envs", "3"), ("--env", "fwavsim/FigureEight-v0")):
        other = CliRunner().invoke(app, [*bare, option, value])
        assert other.exit_code == 2 and f"drop {option}" in other.output, other.output
    refused = CliRunner().invoke(app, [*args, "--timesteps", "1024"])
    assert refused.exit_code == 2 and "--resume" in refused.output
    refused = CliRunner().invoke(app, [*args, "--timesteps", "1024", "--resume"])
    assert refused.exit_code == 2 and "drop --config" in refused.output
    assert not list(scratch.glob("SB3-*"))  # (torch keeps its inductor cache there)


def _ppo_episode(duration_s, policy=None):
    base = load_episode("control-figure-eight").model_dump(mode="json")
    controller = {"type": "ppo"} if policy is None else {"type": "ppo", "policy": str(policy)}
    return episode_from_dict({**base, "duration_s": duration_s, "controller": controller})


def test_the_shipped_policy_says_what_produced_it():
    """The shipped policy's own record (its still-air flight is tested with the other
    controllers' in tests/test_control_figure_eight.py)."""
    from fwavsim.control.ppo import load_policy

    meta = load_policy().meta
    assert meta["env_id"] == "fwavsim/FigureEight-v0" and meta["env_steps"] >= 100_000
    assert meta["env_config"]["baseline"] == "pid-gs" and meta["wall_s"] > 0
    assert meta["command"].startswith("fwavsim train ppo") and meta["revision"]


def test_ppo_controller_flies_as_the_env():
    """The ppo controller in an episode and the policy acting in FigureEight-v0 (still
    air, no randomisation) give the same flight: the same interface, the same numbers."""
    _quiet()
    cfg = _ppo_episode(2.0)
    setup = build_episode(cfg)
    run_episode(cfg, setup.sim, setup.controller, setup.reference)
    policy = setup.controller.policy
    env_cfg = policy.config.model_dump(mode="json")
    env_cfg.update(duration_s=2.0, wind_speed_m_s=(0.0, 0.0), randomize={})
    env = gym.make("fwavsim/FigureEight-v0", config=env_cfg)
    obs, _ = env.reset(seed=0)
    truncated = False
    while not truncated:
        obs, _, terminated, truncated, _ = env.step(policy(obs).astype(np.float32))
        assert not terminated
    sim = env.unwrapped._setup.sim
    assert sim.tick == setup.sim.tick
    assert np.array_equal(sim.base_state().position_m, setup.sim.base_state().position_m)


def test_bad_policy_file_is_one_clear_error(tmp_path):
    cfg = _ppo_episode(1.0, tmp_path / "missing.npz")
    with pytest.raises(ValueError, match=r"controller\.policy"):
        build_episode(cfg)
    cfg = episode_from_dict(
        {**cfg.model_dump(mode="json"), "controller": {"type": "ppo", "rate_hz": 250.0}}
    )
    with pytest.raises(ValueError, match="inner rate"):
        build_episode(cfg)


def test_perturb_scales_mass_inertia_and_servos():
    cfg = load_episode("control-figure-eight")
    sim = build_episode(cfg).sim
    fus = sim.vehicle.body_fuselage
    mass, inertia = sim.model.body_mass[fus], sim.model.body_inertia[fus].copy()
    subtree = sim.model.body_subtreemass[fus]
    sim.perturb(mass_factor=1.1, inertia_factor=0.8, servo_bandwidth_factor=1.2)
    assert sim.model.body_mass[fus] == pytest.approx(1.1 * mass)
    assert np.allclose(sim.model.body_inertia[fus], 0.8 * inertia)
    a = sim.vehicle.joint_actuator[0]
    assert sim.model.actuator_biasprm[a, 1] == pytest.approx(-sim.vehicle.kp[0] * 1.44)
    assert math.isclose(sim.model.body_subtreemass[fus], subtree + 0.1 * mass)  # mj_setConst


def test_a_policy_alone_flies_as_in_the_env(tmp_path):
    """A policy without a baseline (random weights here) takes the env's one-call fast
    path; the ppo controller, ticking at 500 Hz, gives the same flight."""
    from fwavsim.config.schema import FlightEnvConfig
    from fwavsim.control.ppo import MlpPolicy

    rng = np.random.default_rng(2)
    sizes = [27, 16, 4]
    weights = [
        (rng.normal(0.0, 0.05, (o, i)), rng.normal(0.0, 0.05, o))
        for i, o in itertools.pairwise(sizes)
    ]
    env_cfg = FlightEnvConfig(duration_s=1.0, wind_speed_m_s=(0.0, 0.0))
    meta = {"env_config": env_cfg.model_dump(mode="json"), "epsilon": 1e-8}
    MlpPolicy(weights, np.zeros(27), np.ones(27), 10.0, 1e-8, meta).save(tmp_path / "p.npz")
    cfg = _ppo_episode(0.3, tmp_path / "p.npz")
    setup = build_episode(cfg)
    run_episode(cfg, setup.sim, setup.controller, setup.reference)
    policy = setup.controller.policy
    env = gym.make("fwavsim/FigureEight-v0", config=env_cfg.model_dump(mode="json"))
    obs, _ = env.reset(seed=0)
    for _ in range(15):
        obs, *_ = env.step(policy(obs).astype(np.float32))
    sim = env.unwrapped._setup.sim
    assert sim.tick == setup.sim.tick == 3000
    assert np.ptp(setup.controller.interface.action) > 0.0  # it acted
    assert np.array_equal(sim.base_state().position_m, setup.sim.base_state().position_m)
    assert np.array_equal(sim.base_state().velocity_m_s, setup.sim.base_state().velocity_m_s)


def test_imu_samples_in_the_observation():
    """The imu group: the last 40 IMU rows (1 kHz: one wingbeat) at each 50 Hz step, scaled
    by g and 10 rad/s. Hovering on pid-gs the specific force rocks by g's at the wingbeat
    frequency; its mean over the wingbeat is about 1 g up the body z axis."""
    _quiet()
    groups = [
        "position_error",
        "velocity_error",
        "velocity",
        "attitude",
        "angular_rate",
        "reference",
        "last_action",
        "imu",
    ]
    env = gym.make(
        "fwavsim/Hover-v0",
        baseline="pid-gs",
        duration_s=1.0,
        wind_speed_m_s=(0.0, 0.0),
        observation=groups,
        imu_samples=40,
    )
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (27 + 240,)
    for _ in range(20):
        obs, *_ = env.step(np.zeros(4, np.float32))
    imu = obs[27:].reshape(40, 6)
    assert abs(imu[:, 2].mean() - 1.0) < 0.2 and np.ptp(imu[:, 2]) > 1.0
    with pytest.raises(ConfigError, match="imu"):
        gym.make("fwavsim/Hover-v0", imu_samples=4)


def test_the_vector_benchmark_runs():
    """``fwavsim bench --vector``'s measurement, small (its figures are in
    docs/performance.md): N = 1 and 2, threads against N = 1, the bare rollout and the
    process-based vector env."""
    from fwavsim.diagnostics.bench_vector import bench_vector

    result = bench_vector(ns=(1, 2), seconds=0.2, modes=("alone",), threads=2)
    assert [r.n_envs for r in result.rows] == [1, 2]
    assert result.physics_steps_per_env_step == 200
    for row in result.rows:
        assert row.env_steps_per_s > 0 and row.bare_steps_per_s > row.physics_steps_per_s > 0
        assert row.async_env_steps_per_s > 0
    assert result.speedup(result.rows[0]) == 1.0


@pytest.mark.parametrize(
    "name", ["figure-eight-alone", "figure-eight-alone-delfly", "figure-eight-residual",
             "figure-eight-residual-delfly"],
)  # fmt: skip
def test_the_policies_trained_on_the_averaged_model_are_shipped(name):
    """Each policy of docs/control.md's PPO rows ships with its record: trained on the
    batched averaged env by its config's command (their flights on the full model are
    the control study's, docs/control.md)."""
    from importlib import resources

    from fwavsim.config.loader import load_env_config
    from fwavsim.control.ppo import load_policy

    folder = resources.files("fwavsim.control") / "policies"
    with resources.as_file(folder / f"{name}.npz") as path:
        meta = load_policy(path).meta
    config = load_env_config(str(folder / f"{name}.toml"))
    assert meta["env"] == "batched averaged" and meta["env_config"]["fidelity"] == "averaged"
    assert meta["env_config"] == config.model_dump(mode="json")
    assert f"--config src/fwavsim/control/policies/{name}.toml" in meta["command"]
    assert meta["env_steps"] >= 1_000_000 and 0 < meta["wall_s"] <= 3600
    assert (folder / f"{name}-curve.csv").is_file()


def test_sb3_entry_points_and_rgb_array_render(tmp_path):
    """SB3's own entry points take the env ids (they crashed: SB3 asks for
    render_mode="rgb_array" and retried without it only on TypeError), and render()
    gives frames of the vehicle that change as it flies, for both fidelities' pose."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    model = PPO("MlpPolicy", "fwavsim/Hover-v0", n_steps=8, batch_size=8, device="cpu")
    assert model.observation_space.shape == (27,)
    vec = make_vec_env("fwavsim/Hover-v0", n_envs=1)
    assert vec.reset().shape == (1, 27)
    vec.close()
    env = gym.make("fwavsim/Hover-v0", render_mode="rgb_array")
    assert env.metadata["render_fps"] == 50
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (240, 320, 3) and first.dtype == np.uint8 and first.std() > 5
    for _ in range(10):
        env.step(np.ones(env.action_space.shape, np.float32))
    assert np.abs(env.render().astype(int) - first).mean() > 0.05  # it moved
    env.close()
    assert gym.make("fwavsim/Hover-v0").unwrapped.render() is None
    from fwavsim.envs.flight import HoverEnv

    with pytest.raises(ValueError, match="render_mode 'depth_array'"):
        HoverEnv(render_mode="depth_array")
