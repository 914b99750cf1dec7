"""Vector-env benchmark (``fwavsim bench --vector``): env-steps/s and physics steps/s of N
vehicles on the threaded vector env (``fwavsim.envs.vector``) for several N, against N =
1, against ``mujoco.rollout`` of the bare vehicle model (no aerodynamics, no Python) on
the same threads, and against gymnasium's process-based ``AsyncVectorEnv`` of the same
env, all measured in one run (the ratios, not the absolute figures, survive a noisy
machine)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from fwavsim.diagnostics.bench import call_rate

ASYNC_MAX_ENVS = 8  # one process per env: 64 processes do not fit in 2 cores' time or memory


@dataclass
class VectorRow:
    mode: str
    n_envs: int
    env_steps_per_s: float
    physics_steps_per_s: float
    bare_steps_per_s: float  # mujoco.rollout of the bare model, same threads, same batch
    async_env_steps_per_s: float | None  # AsyncVectorEnv (None: not run)


@dataclass
class VectorBench:
    threads: int
    physics_steps_per_env_step: int
    rows: list[VectorRow] = field(default_factory=list)

    def speedup(self, row: VectorRow) -> float:
        """``row``'s env-steps/s over the same mode's N = 1."""
        one = next(r for r in self.rows if r.mode == row.mode and r.n_envs == 1)
        return row.env_steps_per_s / one.env_steps_per_s


MODES = {
    # The policy alone, zero action: the vehicle falls within about 0.7 s, so resets are
    # part of the figure (as early in training).
    "alone": {"baseline": "none"},
    # A residual on pid-gs, zero action: flies the whole episode; pid-gs runs in Python
    # at 500 Hz between the policy's actions.
    "residual": {"baseline": "pid-gs"},
}


def _rate(step, n_envs: int, seconds: float) -> float:
    """Calls per second of ``step`` times ``n_envs``, after a warm-up call; one call at a
    time (a call here lasts milliseconds to a second)."""
    step()
    return call_rate(step, n_envs, seconds, batch=1)


def _bare_rate(model, n_envs: int, threads: int, seconds: float) -> float:
    """Physics steps/s of ``mujoco.rollout`` of ``model`` (the vehicle, no aerodynamics):
    ``n_envs`` rollouts on ``threads`` MjData, zero controls."""
    import mujoco
    from mujoco import rollout

    datas = [mujoco.MjData(model) for _ in range(threads)]
    state = np.zeros(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(model, datas[0], state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    nstep = 2000
    initial = np.tile(state, (n_envs, 1))
    control = np.zeros((n_envs, nstep, model.nu))
    with rollout.Rollout(nthread=threads) as r:

        def call():
            r.rollout([model] * n_envs, datas, initial, control, nstep=nstep)

        return _rate(call, n_envs * nstep, seconds)


def bench_vector(
    env_id: str = "fwavsim/FigureEight-v0",
    ns=(1, 2, 8, 64),
    seconds: float = 3.0,
    threads: int | None = None,
    modes=("alone", "residual"),
    asynchronous: bool = True,
    progress=None,
) -> VectorBench:
    """The table of the module docstring, in still air (``wind_speed_m_s = (0, 0)``)."""
    import gymnasium as gym

    from fwavsim.envs.vector import make_vector

    threads = threads or os.cpu_count() or 1
    result = None
    for mode in modes:
        kwargs = {**MODES[mode], "wind_speed_m_s": (0.0, 0.0)}
        for n in ns:
            if progress is not None:
                progress(f"{mode}, N = {n}")
            env = make_vector(env_id, n, threads=threads, **kwargs)
            env.reset(seed=0)
            one = env.envs[0].unwrapped
            per_step = one.inner_steps * one.interface.ticks_per_action
            if result is None:
                result = VectorBench(threads, per_step)
            action = np.zeros(env.action_space.shape, np.float32)
            rate = _rate(lambda env=env, action=action: env.step(action), n, seconds)
            model = one._setup.sim.model
            env.close()
            bare = _bare_rate(model, n, threads, seconds)
            async_rate = None
            if asynchronous and n <= ASYNC_MAX_ENVS:
                import fwavsim.envs  # noqa: F401

                a = gym.vector.AsyncVectorEnv([lambda kw=kwargs: gym.make(env_id, **kw)] * n)
                a.reset(seed=0)
                async_rate = _rate(lambda a=a, action=action: a.step(action), n, seconds)
                a.close()
            result.rows.append(VectorRow(mode, n, rate, rate * per_step, bare, async_rate))
    return result


@dataclass
class BatchedRow:
    n_envs: int
    env_steps_per_s: float
    resets_per_step: float  # episodes ended (and reset) per call, over all N


def bench_batched(
    env_id: str = "fwavsim/FigureEight-v0",
    ns=(64, 256, 1024),
    seconds: float = 3.0,
    threads: int | None = None,
    averaged_samples: int | None = None,
    progress=None,
) -> list[BatchedRow]:
    """The batched averaged env (:class:`fwavsim.envs.batched.AveragedVectorEnv`, the
    policy alone, zero action, still air, the default fit and 10 ms step): env-steps/s
    for each N, one call stepping all N; resets (the vehicles fall within about a
    second, as early in training) included; ``averaged_samples`` another fit's size."""
    from fwavsim.envs.batched import AveragedVectorEnv

    fit = {} if averaged_samples is None else {"averaged_samples": averaged_samples}
    rows = []
    for n in ns:
        if progress is not None:
            progress(f"batched averaged, N = {n}")
        env = AveragedVectorEnv(env_id, n, threads=threads, wind_speed_m_s=(0.0, 0.0), **fit)
        env.reset(seed=0)
        action = np.zeros(env.action_space.shape, np.float32)
        ends = [0, 0]

        def step(env=env, action=action, ends=ends):
            _, _, terminated, truncated, _ = env.step(action)
            ends[0] += int(np.sum(terminated | truncated))
            ends[1] += 1

        rate = _rate(step, n, seconds)
        env.close()
        rows.append(BatchedRow(n, rate, ends[0] / max(ends[1], 1)))
    return rows
