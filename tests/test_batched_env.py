"""The batched env on the averaged model (``fwavsim.envs.batched``): a vehicle flies as the
single env on that model, seeds and thread counts give identical episodes, ended
episodes reset in the same step, and stable-baselines3 trains on it. The model is fitted
from a small sample (``SAMPLES``, as tests/test_averaged_env.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import fwavsim.envs  # noqa: F401  (registers the ids)
from fwavsim.config.loader import ConfigError
from fwavsim.envs.batched import AveragedVectorEnv, sb3_batched

SAMPLES = 400
ENV = "fwavsim/FigureEight-v0"
STILL = {"duration_s": 2.0, "wind_speed_m_s": (0.0, 0.0), "averaged_samples": SAMPLES}


def _actions(n: int, steps: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.3, 0.3, (steps, n, 4)).astype(np.float32)


def _rollout(env, actions):
    rows = []
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a)
        rows.append((obs.copy(), np.atleast_1d(reward), np.atleast_1d(terminated)))
        if np.any(terminated) or np.any(truncated):
            break
    return rows


@pytest.mark.parametrize("baseline", ["none", "pid-gs"])
def test_a_vehicle_flies_as_the_single_env_at_the_inner_step(baseline):
    """At ``step_s`` = the inner period, vehicle 0 of a batch gives the single averaged
    env's observations and rewards (still air, no randomisation): exactly alone, and as
    a residual on pid-gs to rounding (the batched pid-gs's array arithmetic against the
    scalar one's, 1e-15 a command); the other vehicles fly their own actions beside it."""
    kw = {**STILL, "baseline": baseline}
    single = gym.make(ENV, fidelity="averaged", **kw).unwrapped
    batch = AveragedVectorEnv(ENV, 3, step_s=0.002, threads=2, **kw)
    obs_s, _ = single.reset(seed=0)
    obs_b, info = batch.reset(seed=0)
    assert np.array_equal(obs_b[0], obs_s) and info["wind_speed_m_s"].shape == (3,)
    actions = _actions(3, 25) * (3.0 if baseline == "pid-gs" else 1.0)
    got = _rollout(batch, actions)
    want = _rollout(single, actions[:, 0])
    assert len(got) >= 20
    for (ob, rb, _), (os_, rs, _) in zip(got, want, strict=False):
        if baseline == "none":
            assert np.array_equal(ob[0], os_) and rb[0] == rs[0]
        else:
            assert np.allclose(ob[0], os_, rtol=0.0, atol=1e-6) and abs(rb[0] - rs[0]) < 1e-12


def test_the_ten_millisecond_step_stays_close():
    """The default 10 ms RK4 step against the 2 ms one over 20 policy steps (0.4 s) from
    the same start: observations (each of order one) within 0.02."""
    fine = AveragedVectorEnv(ENV, 2, step_s=0.002, threads=1, **STILL)
    coarse = AveragedVectorEnv(ENV, 2, threads=1, **STILL)
    fine.reset(seed=1)
    coarse.reset(seed=1)
    actions = _actions(2, 20, seed=1) * 0.3
    a, b = _rollout(fine, actions), _rollout(coarse, actions)
    assert len(a) == len(b) == 20
    gap = max(float(np.abs(x[0] - y[0]).max()) for x, y in zip(a, b, strict=True))
    assert gap < 0.02, gap


def test_seeds_and_threads():
    """The same seed gives the same episodes on one thread or two (wind, turbulence,
    randomisation, resets); another seed others."""
    kw = {
        "duration_s": 1.0,
        "wind_speed_m_s": (1.0, 6.0),
        "averaged_samples": SAMPLES,
        "randomize": {"mass_fraction": 0.1, "load_fraction": 0.1, "start_position_m": 0.1},
    }

    def run(seed, threads):
        env = AveragedVectorEnv(ENV, 8, threads=threads, **kw)
        obs, info = env.reset(seed=seed)
        out = [obs, info["load_gains"]]
        for a in _actions(8, 60):
            obs, reward, *_ = env.step(a)
            out += [obs, reward]
        env.close()
        return out

    a, b, c = run(3, 1), run(3, 2), run(4, 2)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])


def test_ended_episodes_reset_in_the_same_step():
    """A vehicle whose episode ends (zero action: it falls) reports its last observation
    and info and starts a new episode at once; the others go on."""
    env = AveragedVectorEnv(ENV, 4, threads=1, **{**STILL, "duration_s": 1.0})
    env.reset(seed=0)
    zero = np.zeros((4, 4), np.float32)
    for _ in range(60):
        obs, reward, terminated, truncated, info = env.step(zero)
        if np.any(terminated | truncated):
            break
    ended = terminated | truncated
    assert ended.any() and np.array_equal(info["_final_obs"], ended)
    assert not np.array_equal(info["final_obs"][ended], obs[ended])  # the new episodes'
    final = info["final_info"]
    for i in np.flatnonzero(ended):
        assert final["is_success"][i] == truncated[i]
        assert final["termination"][i] == ("" if truncated[i] else final["termination"][i])
        assert terminated[i] == (final["termination"][i] != "")
    assert np.all(env._steps[ended] == 0) and np.all(env._steps[~ended] > 0)
    assert np.allclose(sum(info["reward_terms"].values()), reward)


def test_reset_options_and_bad_input():
    """``reset(options=...)`` sets the wind speed and the start for every vehicle; an
    unknown key or a value out of range is one ValueError naming it; a step that does not
    fit the inner ticks, or a long step under a baseline, is refused naming ``step_s``."""
    env = AveragedVectorEnv(ENV, 2, threads=1, averaged_samples=SAMPLES)
    _, info = env.reset(seed=0, options={"wind_speed_m_s": 4.0, "position_m": [0.2, 0, 1.2]})
    assert np.all(info["wind_speed_m_s"] == 4.0)
    p, *_ = env.fleet.fuselage()
    assert np.allclose(p, [0.2, 0.0, 1.2])
    with pytest.raises(ValueError, match="unknown key 'wind'"):
        env.reset(options={"wind": 3.0})
    with pytest.raises(ValueError, match=r"wind_speed_m_s must be 1 number\(s\) in \[0, 10\]"):
        env.reset(options={"wind_speed_m_s": 30.0})
    with pytest.raises(ConfigError, match="step_s: with a baseline"):
        AveragedVectorEnv(ENV, 2, baseline="pid-gs", step_s=0.01, averaged_samples=SAMPLES)
    with pytest.raises(ValueError, match="step_s"):
        AveragedVectorEnv(ENV, 2, step_s=0.003, averaged_samples=SAMPLES)


def test_randomised_starts_in_the_single_env():
    """``randomize.start_*`` moves the start within its half-ranges, from the seed; the
    options override it."""
    env = gym.make(
        ENV, duration_s=1.0, randomize={"start_position_m": 0.2, "start_velocity_m_s": 0.5}
    ).unwrapped
    starts = []
    for seed in range(4):
        env.reset(seed=seed)
        s = env._setup.sim.base_state()
        starts.append(np.concatenate([s.position_m, s.velocity_m_s]))
    starts = np.array(starts)
    assert np.all(np.abs(starts[:, :3] - [0.0, 0.0, 1.0]) <= 0.2 + 1e-9)
    assert np.all(np.abs(starts[:, 3:]) <= 0.5 + 1e-9) and len(np.unique(starts[:, 0])) == 4
    env.reset(seed=0)
    again = env._setup.sim.base_state().position_m
    assert np.array_equal(again, starts[0, :3])
    env.reset(seed=0, options={"position_m": [0.1, 0.1, 1.1], "rpy_deg": [0, 0, 90]})
    s = env._setup.sim.base_state()
    assert np.allclose(s.position_m, [0.1, 0.1, 1.1]) and abs(s.rotation[1, 0] - 1.0) < 1e-9


def test_stable_baselines3_trains_on_it():
    """PPO runs two rollouts on the adapter; VecMonitor counts its episodes and the
    infos of ended episodes carry SB3's keys."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    env = AveragedVectorEnv(ENV, 8, threads=1, **{**STILL, "duration_s": 0.5})
    vec = VecMonitor(sb3_batched(env))
    vec.seed(0)
    obs = vec.reset()
    assert obs.shape == (8, env.single_observation_space.shape[0])
    for _ in range(40):
        obs, _, dones, infos = vec.step(np.zeros((8, 4), np.float32))
        if dones.any():
            break
    i = int(np.flatnonzero(dones)[0])
    assert {"terminal_observation", "TimeLimit.truncated", "is_success", "episode"} <= set(infos[i])
    model = PPO("MlpPolicy", vec, n_steps=16, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    assert model.num_timesteps >= 256


def test_the_batched_pid_gs_is_pid_gs():
    """:class:`BatchPidGs` gives each of three vehicles the command its own scalar pid-gs
    gives, over 200 updates of random states (its filters, integrals, wind observer and
    schedule included)."""
    import copy
    import warnings

    from fwavsim.config.loader import episode_from_dict, load_episode
    from fwavsim.control.pid_gs_batch import BatchPidGs
    from fwavsim.pipeline import build_episode
    from fwavsim.sim.averaged import rotations
    from fwavsim.sim.simulator import VehicleState

    warnings.filterwarnings("ignore", message="pid-gs: schedule stops")
    d = load_episode("control-figure-eight").model_dump(mode="json")
    d["controller"] = {"type": "pid-gs", "rate_hz": 500.0}
    setup = build_episode(episode_from_dict(d), 0, {})
    scalar = [copy.deepcopy(setup.controller) for _ in range(3)]
    batch = BatchPidGs(setup.controller, 3)
    rng = np.random.default_rng(0)
    for k in range(200):
        q = np.array([1.0, 0.0, 0.0, 0.0]) + rng.normal(0.0, 0.1, (3, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        p = np.array([0.0, 0.0, 1.0]) + rng.normal(0.0, 0.2, (3, 3))
        v, w = rng.normal(0.0, 1.0, (3, 3)), rng.normal(0.0, 2.0, (3, 3))
        r = setup.reference.sample(k / 500.0)
        want = [
            c.update(k / 500.0, VehicleState(p[i], q[i], v[i], w[i]), r).as_array()
            for i, c in enumerate(scalar)
        ]
        ref = (*(np.tile(x, (3, 1)) for x in (r.position, r.velocity, r.acceleration)),)
        got = batch.update(rotations(q), p, v, w, (*ref, np.full(3, r.yaw_rad)))
        assert np.allclose(got, want, rtol=0.0, atol=1e-12)
    assert np.allclose(batch.wind_m_s, [c.wind_m_s for c in scalar], atol=1e-12)


def test_the_batched_benchmark_runs():
    """``fwavsim bench --vector``'s batched rows, small (the figures are in
    docs/performance.md)."""
    from fwavsim.diagnostics.bench_vector import bench_batched

    rows = bench_batched(ns=(4, 8), seconds=0.2, threads=2, averaged_samples=SAMPLES)
    assert [r.n_envs for r in rows] == [4, 8]
    assert all(r.env_steps_per_s > 0 and r.resets_per_step >= 0 for r in rows)


def test_mean_pose_filters_the_wingbeat_rocking():
    """On the blade-element model the body rocks at the wingbeat (about +-4 deg in pitch
    on fwavsim-default); ``mean_pose`` observes the one-wingbeat mean pose instead, so
    the attitude observation stops swinging with it (hover on pid-gs, still air, after
    the start's transient: the policy's 50 Hz samples the 25 Hz rocking at alternate
    phases, so the raw observation flips by +-0.05 every step)."""

    def attitude_spread(mean_pose: bool) -> float:
        env = gym.make(
            "fwavsim/Hover-v0",
            duration_s=1.2,
            wind_speed_m_s=(0.0, 0.0),
            baseline="pid-gs",
            mean_pose=mean_pose,
        )
        env.reset(seed=0)
        rows = [env.step(np.zeros(4, np.float32))[0][9:12] for _ in range(60)]
        return float(np.std(rows[40:], axis=0).max())

    raw, mean = attitude_spread(False), attitude_spread(True)
    assert raw > 0.02 and mean < 0.2 * raw, (raw, mean)
