"""Many vehicles in one process: a gymnasium vector env that steps its sub-environments on
a thread pool, and an adapter to stable-baselines3's ``VecEnv``.

The physics of a step (``fwavsim.sim.kernels.advance``, MuJoCo through its C API) runs
with the GIL released, so N vehicles on T threads overlap their physics; the Python
around it (the inner loop, observations) takes turns. Semantics are gymnasium 1.x's
:class:`~gymnasium.vector.SyncVectorEnv` (which this subclasses): seeds ``seed + i``,
the three autoreset modes, ``reset_mask``; only the order in which sub-environments run
differs, and each touches its own state only, so the results are bit-identical to N
single environments (tested).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from copy import deepcopy

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import concatenate, iterate


class ThreadVectorEnv(SyncVectorEnv):
    """``SyncVectorEnv`` whose sub-environments step concurrently on ``threads`` threads
    (default: the CPU count)."""

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        *,
        threads: int | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
    ):
        super().__init__(env_fns, copy=True, autoreset_mode=autoreset_mode)
        self.threads = threads or os.cpu_count() or 1
        self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="fwavsim-env")

    def _step_one(self, i: int, action):
        """Sub-environment ``i``'s step, with ``SyncVectorEnv.step``'s autoreset logic:
        (obs, reward, terminated, truncated, info, final info or None)."""
        env, final = self.envs[i], None
        mode = self.autoreset_mode
        if mode == AutoresetMode.NEXT_STEP and self._autoreset_envs[i]:
            obs, info = env.reset()
            return obs, 0.0, False, False, info, None
        obs, reward, terminated, truncated, info = env.step(action)
        if mode == AutoresetMode.SAME_STEP and (terminated or truncated):
            final = {"final_obs": obs, "final_info": info}
            obs, info = env.reset()
        return obs, reward, terminated, truncated, info, final

    def step(self, actions):
        """Step every sub-environment one control period on the thread pool (the flight
        kernels run without the GIL): batched observations, rewards, flags and infos."""
        if self.autoreset_mode == AutoresetMode.DISABLED and self._autoreset_envs.any():
            ended = np.flatnonzero(self._autoreset_envs).tolist()
            raise RuntimeError(f"sub-environments {ended} ended: reset them (reset_mask) first")
        results = list(
            self._pool.map(
                self._step_one, range(self.num_envs), iterate(self.action_space, actions)
            )
        )
        infos: dict = {}
        for i, (obs, reward, terminated, truncated, info, final) in enumerate(results):
            self._env_obs[i] = obs
            self._rewards[i], self._terminations[i], self._truncations[i] = (
                reward,
                terminated,
                truncated,
            )
            if final is not None:
                infos = self._add_info(infos, final, i)
            infos = self._add_info(infos, info, i)
        self._observations = concatenate(
            self.single_observation_space, self._env_obs, self._observations
        )
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        return (
            deepcopy(self._observations),
            np.copy(self._rewards),
            np.copy(self._terminations),
            np.copy(self._truncations),
            infos,
        )

    def close_extras(self, **kwargs) -> None:
        """Shut the thread pool down, then close the sub-environments."""
        self._pool.shutdown(wait=True)
        super().close_extras(**kwargs)


def make_vector(
    env_id: str,
    num_envs: int,
    *,
    threads: int | None = None,
    autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
    **kwargs,
) -> ThreadVectorEnv:
    """``num_envs`` copies of ``gymnasium.make(env_id, **kwargs)`` on ``threads`` threads."""
    import fwavsim.envs  # noqa: F401  (registers the ids)

    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, not {num_envs}")
    return ThreadVectorEnv(
        [lambda: gym.make(env_id, **kwargs) for _ in range(num_envs)],
        threads=threads,
        autoreset_mode=autoreset_mode,
    )


@functools.cache
def sb3_base() -> type:
    """The plumbing both stable-baselines3 adapters share (this one and
    :func:`fwavsim.envs.batched.sb3_batched`): a ``VecEnv`` around a gymnasium vector env
    ``venv``, its actions held until ``step_wait``, and SB3's ``indices`` as a list. Made
    on first use: stable-baselines3 is the rl extra's."""
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    class FwavsimVecEnvBase(VecEnv):
        def __init__(self, venv):
            self.venv = venv  # before VecEnv.__init__, which asks for render_mode
            self._actions = None
            super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

        def step_async(self, actions):
            self._actions = actions

        def close(self):
            self.venv.close()

        def _idx(self, indices):
            if indices is None:
                return range(self.num_envs)
            return [indices] if isinstance(indices, int) else list(indices)

    return FwavsimVecEnvBase


def sb3_vec_env(env: ThreadVectorEnv):
    """``env`` as a stable-baselines3 ``VecEnv`` (its API: done = terminated or truncated,
    ``terminal_observation`` and ``TimeLimit.truncated`` in the infos, reset in the same
    step); ``env`` must use ``autoreset_mode="SameStep"``."""
    if env.autoreset_mode != AutoresetMode.SAME_STEP:
        raise ValueError("sb3_vec_env needs a vector env with autoreset_mode='SameStep'")

    class FwavsimVecEnv(sb3_base()):
        def reset(self):
            seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
            obs, infos = self.venv.reset(seed=seeds)
            self.reset_infos = [_info_at(infos, i) for i in range(self.num_envs)]
            self._reset_seeds()
            self._reset_options()
            return obs

        def step_wait(self):
            obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
            dones = terminated | truncated
            out = []
            for i in range(self.num_envs):
                info = _info_at(infos, i)
                if dones[i]:  # SB3: the last step's info; the new episode's in reset_infos
                    self.reset_infos[i] = {
                        k: v for k, v in info.items() if k not in ("final_obs", "final_info")
                    }
                    info = {**info["final_info"], "terminal_observation": info["final_obs"]}
                info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                out.append(info)
            return obs, rewards.astype(np.float32), dones, out

        def get_attr(self, attr_name, indices=None):
            return [getattr(self.venv.envs[i].unwrapped, attr_name) for i in self._idx(indices)]

        def set_attr(self, attr_name, value, indices=None):
            for i in self._idx(indices):
                setattr(self.venv.envs[i].unwrapped, attr_name, value)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            return [
                getattr(self.venv.envs[i].unwrapped, method_name)(*args, **kwargs)
                for i in self._idx(indices)
            ]

        def env_is_wrapped(self, wrapper_class, indices=None):
            from stable_baselines3.common.env_util import is_wrapped

            return [is_wrapped(self.venv.envs[i], wrapper_class) for i in self._idx(indices)]

    return FwavsimVecEnv(env)


def _info_at(infos: dict, i: int) -> dict:
    """Sub-environment ``i``'s entries of a vector env's info dict (its ``_key`` masks)."""
    out = {}
    for k, v in infos.items():
        if k.startswith("_") or not infos.get(f"_{k}", np.ones(i + 1, bool))[i]:
            continue
        out[k] = _info_at(v, i) if isinstance(v, dict) else v[i]
    return out
