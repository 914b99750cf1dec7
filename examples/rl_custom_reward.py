"""Train PPO on fwavsim/Hover-v0 with a reward of your own (docs/rl.md).

A gymnasium wrapper replaces the reward; the threaded vector env steps the vehicles and
stable-baselines3 trains. Here: hold the hover point, and keep the wings' stroke bias
small (a pilot's "trim" preference). Run: ``python examples/rl_custom_reward.py``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO

import fwavsim.envs  # noqa: F401  (registers the ids)
from fwavsim.envs.vector import ThreadVectorEnv, sb3_vec_env


class MyReward(gym.Wrapper):
    """1 per second aloft, minus the tracking error [m] and the bias action squared."""

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        dt = 1.0 / self.env.unwrapped.config.control_rate_hz
        reward = dt * (1.0 - info["position_error_m"] - 0.5 * float(action[2]) ** 2)
        return obs, reward - 10.0 * terminated, terminated, truncated, info


def main(timesteps: int = 20_000, seed: int = 0) -> PPO:
    make = lambda: MyReward(gym.make("fwavsim/Hover-v0", baseline="pid-gs", duration_s=5.0))  # noqa: E731
    venv = ThreadVectorEnv([make] * 2, autoreset_mode="SameStep")
    model = PPO(
        "MlpPolicy",
        sb3_vec_env(venv),
        n_steps=256,
        batch_size=128,
        seed=seed,
        policy_kwargs={"log_std_init": -1.0},
        device="cpu",
    )
    model.learn(total_timesteps=timesteps)
    return model


if __name__ == "__main__":
    model = main()
    env = MyReward(gym.make("fwavsim/Hover-v0", baseline="pid-gs", duration_s=5.0))
    obs, _ = env.reset(seed=1)
    errors = []
    for _ in range(250):
        obs, _, terminated, truncated, info = env.step(model.predict(obs, deterministic=True)[0])
        errors.append(info["position_error_m"])
        if terminated or truncated:
            break
    print(f"RMS hover error with the trained residual: {np.sqrt(np.mean(np.square(errors))):.4f} m")
