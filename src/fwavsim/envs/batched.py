"""Many vehicles on the wingbeat-averaged model in one call: a gymnasium vector env whose
step advances all N vehicles in one compiled loop (``AveragedFleet.run_each``), with
observations, rewards, terminations and resets computed as arrays; and its adapter to
stable-baselines3's ``VecEnv``.

It flies what :class:`~fwavsim.envs.flight.FlightEnv` flies with ``fidelity =
"averaged"``, alone or on pid-gs (docs/rl.md): the same spaces, observation groups,
reward, terminations and randomisation (mass, inertia, wingbeat frequency, the fit's
load gains, the start), built from the same env config. What differs, and why:

- the RK4 step is ``step_s`` (default 10 ms, which a policy acting alone allows: its
  command is constant over a policy step; docs/averaged.md measures the step's error)
  instead of 2 ms, and the policy's one-wingbeat means are taken over the states at the
  steps' ends in the last wingbeat. At ``step_s = 1 / inner_rate_hz`` a vehicle flies
  as the single env does: exactly alone, to rounding on pid-gs, which runs for all
  vehicles at once (:class:`~fwavsim.control.pid_gs_batch.BatchPidGs`; tested);
- the turbulence: one fractal field (the env config's fractal settings, drawn from the
  seed) that each vehicle samples at its own random offset and carries with its own mean
  wind (Taylor's frozen turbulence), instead of one field per episode. The mean wind's
  onset and the 1-cos gust are the single env's;
- the draws: each vehicle has its own generator (``seed + i``), which draws its episodes
  in its own order, so a vehicle's episode is not the single env's episode of that seed;
- the servo bandwidth is not in the averaged model (as in the single env on it).

Resets are SAME_STEP (gymnasium's ``AutoresetMode.SAME_STEP``): a vehicle whose episode
ends is reset inside the step; its last observation and info are in ``infos["final_obs"]``
and ``infos["final_info"]``.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from fwavsim.config.loader import ConfigError, episode_from_dict
from fwavsim.control.pid_gs_batch import BatchPidGs
from fwavsim.control.ppo import (
    HISTORY_COLUMNS,
    PolicyInterface,
    history_rows,
    observation,
)
from fwavsim.envs.flight import (
    GUST_DURATION_S,
    FlightEnv,
    distance,
    draw_factors,
    quat_mul,
    quat_rpy,
    reset_options,
    start_state,
    step_reward,
)
from fwavsim.envs.vector import sb3_base
from fwavsim.pipeline import make_wind
from fwavsim.sim.averaged import AveragedFleet, rotations
from fwavsim.sim.averaged_sim import MAX_SPEED_M_S
from fwavsim.vehicle.kinematics import CMD_FREQUENCY, clip_command

DEFAULT_STEP_S = 0.01  # the RK4 step of a policy alone [s]
FIELD_OFFSET_M = 1024.0  # each vehicle's offset in the shared turbulence, uniform in [0, this)
TERMINATIONS = (
    "diverged",
    "ground_contact",
    "tilt_limit",
    "altitude_limit",
    "speed_limit",
    "angular_rate_limit",
    "position_error",
)


class AveragedVectorEnv(VectorEnv):
    """``num_envs`` vehicles of ``env_id``'s task on the averaged model (module docstring).

    ``config`` and keyword overrides as :class:`~fwavsim.envs.flight.FlightEnv`'s
    (``fidelity`` is "averaged" here); ``step_s`` the RK4 step [s], a whole number of
    inner ticks dividing the policy period (default 10 ms alone; with ``baseline =
    "pid-gs"`` it must be the inner period); ``threads`` the threads the vehicles are
    split over (default: the CPU count).
    """

    metadata: ClassVar[dict] = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        env_id: str = "fwavsim/FigureEight-v0",
        num_envs: int = 256,
        config: Any = None,
        *,
        step_s: float | None = None,
        threads: int | None = None,
        **overrides,
    ):
        import fwavsim.envs  # noqa: F401  (registers the ids)

        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, not {num_envs}")
        overrides["fidelity"] = "averaged"
        template: FlightEnv = gym.make(env_id, config=config, **overrides).unwrapped
        cfg = template.config
        inner_s = 1.0 / cfg.inner_rate_hz
        if step_s is None:
            step_s = DEFAULT_STEP_S if cfg.baseline == "none" else inner_s
        if cfg.baseline != "none" and abs(step_s - inner_s) > 1e-12:
            raise ConfigError(
                f"step_s: with a baseline the RK4 step is the inner period ({inner_s:g} s): "
                "the baseline's command changes at every inner tick"
            )
        self.env_id, self.config, self.template = env_id, cfg, template
        self.num_envs = num_envs
        self.single_observation_space = template.observation_space
        self.single_action_space = template.action_space
        self.observation_space = gym.vector.utils.batch_space(template.observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(template.action_space, num_envs)
        self.render_mode = None
        self.dt = template.dt
        ep = template.episode_config
        self._episode_config = ep
        ticks = round(step_s / inner_s)
        per_action = round(cfg.inner_rate_hz / cfg.control_rate_hz)
        if ticks < 1 or abs(ticks * inner_s - step_s) > 1e-9 or per_action % ticks:
            raise ValueError(
                f"step_s {step_s} must be a whole number of inner ticks ({inner_s:g} s) "
                f"dividing the policy period ({self.dt:g} s)"
            )
        self.step_s = step_s
        self.steps_per_action = per_action // ticks
        model = template.averaged_model
        self.fleet = AveragedFleet(model, num_envs, dt_s=step_s)
        vehicle = ep.vehicle
        self._vehicle = vehicle
        nominal = template._build(0, {"type": "constant"})[1]
        baseline = nominal.controller if cfg.baseline != "none" else None
        iface = PolicyInterface(cfg, template.trim_command, vehicle, baseline)
        self.baseline = None if baseline is None else BatchPidGs(baseline, num_envs)
        self._ticks_per_action = per_action
        self._channels, self._gain = iface.channels, iface.action_gain
        self._trim = template.trim_command.as_array()
        # The one-wingbeat window of the policy's mean motion, in RK4 steps.
        self._window = max(1, round(len(iface._history) / ticks))
        self._history = np.zeros((num_envs, self._window, HISTORY_COLUMNS))
        self._filled = np.zeros(num_envs, dtype=np.int64)
        # The reference at every policy tick (and for a baseline every inner tick) of an
        # episode: all episodes share it.
        tick_s = nominal.sim.dt  # the times as the single env's simulator counts them
        inner_ticks = template.inner_steps
        self._ref = _reference_table(
            nominal.reference, tick_s, inner_ticks * per_action, template.max_steps
        )
        if self.baseline is not None:
            self._ref_inner = _reference_table(
                nominal.reference, tick_s, inner_ticks, template.max_steps * per_action
            )
        self.max_steps = template.max_steps
        # The start as the episode builds it (position, attitude, velocity, rates).
        s = nominal.sim.base_state()
        self._nominal_start = (
            s.position_m,
            s.quaternion_wxyz,
            s.velocity_m_s,
            s.angular_velocity_rad_s,
        )
        self._start_noise = (ep.initial.position_noise_m, ep.initial.attitude_noise_deg)
        self._clearance_m = max(vehicle.fuselage.size_m)  # as AveragedSimulator's
        self._ground = ep.scene.ground_height_m if ep.scene.ground else None
        self._field = None
        self._times = np.zeros(num_envs)
        self._winds = np.zeros((num_envs, 11))
        self._freq = np.ones(num_envs)
        self._steps = np.zeros(num_envs, dtype=np.int64)
        self._action = np.zeros((num_envs, len(self._channels)))
        self._previous = np.zeros_like(self._action)
        self._record = np.empty((self.steps_per_action, num_envs, 13))
        self._rngs = [np.random.default_rng(i) for i in range(num_envs)]
        self._seeded = False
        self.threads = threads or os.cpu_count() or 1
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None

    # ------------------------------------------------------------------ resets
    def _turbulence(self, seed: int | None) -> None:
        """The shared fractal field: the env's fractal settings at unit std, no drift."""
        table = {
            "type": "fractal",
            "velocity_m_s": [0.0, 0.0, 0.0],
            "sigma_m_s": 1.0,
            "drift_m_s": [0.0, 0.0, 0.0],
        }
        ep = episode_from_dict({**self._episode_config.model_dump(mode="json"), "wind": table})
        self._field = make_wind(ep, np.random.default_rng([0 if seed is None else seed, 7]))

    def _reset_many(self, idx, options: dict) -> dict:
        """Vehicles ``idx``' new episodes; their reset infos as arrays."""
        drawn = [self._reset_one(int(i), options) for i in idx]
        start = [np.array(x) for x in zip(*(s for _, s in drawn), strict=True)]
        self.fleet.set_state(np.asarray(idx), *start, command=self._trim)
        if self.baseline is not None:
            self.baseline.reset(np.asarray(idx))
        return _stack([info for info, _ in drawn])

    def _reset_one(self, i: int, options: dict) -> tuple[dict, tuple]:
        """Vehicle ``i``'s new episode, drawn from its generator, but its state, which
        :meth:`_reset_many` sets for all at once: its reset info and start state."""
        cfg, rng = self.config, self._rngs[i]
        speed = float(rng.uniform(*cfg.wind_speed_m_s))
        speed = options.get("wind_speed_m_s", speed)
        heading = rng.uniform(0.0, 2.0 * math.pi)
        gust_start = float(rng.uniform(0.0, max(self.max_steps * self.dt - GUST_DURATION_S, 0.0)))
        side = float(rng.choice([-1.0, 1.0]))
        r = cfg.randomize
        factors = draw_factors(r, rng)
        gains = rng.uniform(1.0 - r.load_fraction, 1.0 + r.load_fraction, 6)
        p, q, v, w = (np.array(x, float) for x in self._nominal_start)
        pos_noise, att_noise = self._start_noise
        if pos_noise > 0.0:
            p = p + rng.normal(0.0, pos_noise, 3)
        if att_noise > 0.0:
            q = quat_mul(q, quat_rpy(np.radians(rng.normal(0.0, att_noise, 3))))
        start = start_state(cfg, (p, q, v, w), rng, options) or (p, q, v, w)
        wind = self._winds[i]
        wind[:] = 0.0
        if speed > 0.0:
            wind[0:3] = speed * math.cos(heading), speed * math.sin(heading), 0.0
            wind[3] = cfg.turbulence_intensity * speed
            wind[4:7] = rng.uniform(0.0, FIELD_OFFSET_M, 3)
            wind[7] = gust_start
            wind[8:11] = 0.0, side * cfg.gust_fraction * speed, 0.0
        self.fleet.perturb(
            i,
            self._vehicle.fuselage,
            mass_factor=factors["mass"],
            inertia_factor=factors["inertia"],
            load_gains=gains,
        )
        self._freq[i] = factors["frequency"]
        self._times[i] = 0.0
        self._steps[i] = 0
        self._action[i] = self._previous[i] = 0.0
        self._history[i] = 0.0
        self._history[i, 0] = history_rows(np.concatenate(start)[None])[0]
        self._filled[i] = 1
        info = {
            "wind_speed_m_s": speed,
            **{f"{k}_factor": v for k, v in factors.items()},
            "load_gains": gains,
        }
        return info, start

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """Every vehicle's new episode; ``seed`` seeds vehicle i's generator with ``seed +
        i`` (or the list's i-th seed) and the shared turbulence; ``options`` as the
        single env's (:func:`~fwavsim.envs.flight.reset_options`), for all vehicles."""
        opts = reset_options(options)
        if seed is not None or not self._seeded:
            seeds = (
                list(seed)
                if isinstance(seed, list | tuple)
                else [(0 if seed is None else seed) + i for i in range(self.num_envs)]
            )
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset: {len(seeds)} seeds for {self.num_envs} envs")
            self._rngs = [np.random.default_rng(s) for s in seeds]
            self._turbulence(seeds[0])
            self._seeded = True
        infos = self._reset_many(range(self.num_envs), opts)
        return self._observe(np.arange(self.num_envs)), infos

    # ------------------------------------------------------------------ steps
    def _mean_motion(self, idx: np.ndarray) -> np.ndarray:
        """The means over each vehicle's last wingbeat of its history rows (n,
        :data:`~fwavsim.control.ppo.HISTORY_COLUMNS`)."""
        n = np.minimum(self._filled[idx], self._window)
        total = self._history[idx].sum(axis=1)  # unfilled slots are zero
        return total / n[:, None]

    def _observe(self, idx: np.ndarray) -> np.ndarray:
        p, q, _, _ = self.fleet.fuselage()
        k = np.minimum(self._steps[idx], self.max_steps)
        return observation(
            self.config,
            _rotations(q[idx]),
            p[idx],
            self._mean_motion(idx),
            tuple(r[k] for r in self._ref),
            self._action[idx],
        )

    def step(self, actions):
        """Every vehicle one policy period (1 / control_rate_hz [s]) under ``actions``
        (n, a), each channel in [-1, 1]; ended episodes reset in the same step."""
        cfg = self.config
        a = np.clip(np.asarray(actions, dtype=float).reshape(self.num_envs, -1), -1.0, 1.0)
        self._previous, self._action = self._action, a
        fleet, rec = self.fleet, self._record
        run = {
            "onset_s": cfg.wind_onset_s,
            "gust_s": GUST_DURATION_S,
            "pool": self._pool,
        }
        if self.baseline is None:
            fleet.set_command(self._command(np.tile(self._trim, (self.num_envs, 1)), a))
            fleet.run_each(
                self.steps_per_action, self._times, self._winds, self._field, record=rec, **run
            )
        else:
            # pid-gs at every inner tick on the state at its start (as the single env).
            p, q, v, w = fleet.fuselage()
            state = np.column_stack([p, q, v, w])
            for j in range(self._ticks_per_action):
                tick = np.minimum(
                    self._steps * self._ticks_per_action + j, len(self._ref_inner[0]) - 1
                )
                base = self.baseline.update(
                    _rotations(state[:, 3:7]), state[:, 0:3], state[:, 7:10], state[:, 10:13],
                    tuple(r[tick] for r in self._ref_inner),
                )  # fmt: skip
                fleet.set_command(self._command(base, a))
                fleet.run_each(
                    1, self._times, self._winds, self._field, record=rec[j : j + 1], **run
                )
                state = rec[j]
        for k in range(self.steps_per_action):
            slot = self._filled % self._window
            self._history[np.arange(self.num_envs), slot] = history_rows(rec[k])
            self._filled += 1
        self._steps += 1
        state = rec[-1]
        k = np.minimum(self._steps, self.max_steps)
        ref_p, ref_v = self._ref[0][k], self._ref[1][k]
        error = distance(ref_p, state[:, 0:3])
        error = np.where(np.isfinite(error), error, np.inf)
        reason = self._terminations(state, error)
        terminated = reason >= 0
        truncated = ~terminated & (self._steps >= self.max_steps)
        idx = np.arange(self.num_envs)
        obs = np.nan_to_num(self._observe(idx), nan=0.0, posinf=0.0, neginf=0.0)
        mean = self._mean_motion(idx)
        reward, terms = step_reward(
            cfg, error, distance(ref_v, mean[:, :3]), a, self._previous, terminated
        )
        infos: dict = {
            "position_error_m": error,
            "t_s": self._steps * self.dt,
            "reward_terms": terms,
        }
        ended = np.flatnonzero(terminated | truncated)
        if ended.size:
            final = {
                "position_error_m": error[ended],
                "is_success": truncated[ended],
                "termination": np.array(
                    [TERMINATIONS[r] if r >= 0 else "" for r in reason[ended]], dtype=object
                ),
            }
            infos["final_obs"] = obs.copy()  # the ended rows count (_final_obs)
            infos["final_info"] = {k: _masked(v, ended, self.num_envs) for k, v in final.items()}
            infos["_final_obs"] = infos["_final_info"] = np.isin(idx, ended)
            resets = self._reset_many(ended, {})
            obs[ended] = np.nan_to_num(self._observe(ended))
            for key, values in resets.items():
                infos[key] = _masked(values, ended, self.num_envs)
                infos[f"_{key}"] = np.isin(idx, ended)
        return obs, reward.astype(np.float64), terminated, truncated, infos

    def _command(self, base: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The wingbeat commands (n, 8): ``base`` plus the scaled actions, within the
        vehicle's limits, the wings' frequency randomised."""
        command = base.copy()
        command[:, self._channels] += self._gain * action
        command = clip_command(command, self._vehicle)
        command[:, CMD_FREQUENCY] *= self._freq
        return command

    def _terminations(self, state: np.ndarray, error: np.ndarray) -> np.ndarray:
        """Each vehicle's termination (an index into :data:`TERMINATIONS`, -1 none), in
        the order and by the rules of :func:`fwavsim.sim.episode.check_termination`,
        then the tracking error's bound."""
        term = self._episode_config.termination
        p, v, w = state[:, 0:3], state[:, 7:10], state[:, 10:13]
        rot = _rotations(state[:, 3:7])
        speed = np.linalg.norm(v, axis=1)
        with np.errstate(invalid="ignore"):
            checks = [
                ~np.all(np.isfinite(state), axis=1) | (speed > MAX_SPEED_M_S),
                np.zeros(len(state), bool)
                if self._ground is None or not term.on_ground_contact
                else p[:, 2] - self._clearance_m <= self._ground,
                rot[:, 2, 2] < math.cos(math.radians(term.max_tilt_deg)),
                ~((term.min_altitude_m <= p[:, 2]) & (p[:, 2] <= term.max_altitude_m)),
                speed > term.max_speed_m_s,
                np.linalg.norm(w, axis=1) > term.max_angular_rate_rad_s,
                ~(error <= self.config.max_position_error_m),
            ]
        reason = np.full(len(state), -1)
        for r in range(len(checks) - 1, -1, -1):  # the first rule that holds wins
            reason[checks[r]] = r
        return reason

    def close_extras(self, **kwargs) -> None:
        """Shut the thread pool down."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)


def _reference_table(reference, tick_s: float, ticks: int, steps: int) -> tuple[np.ndarray, ...]:
    """``reference`` at t = (k ticks) tick_s [s], k = 0 .. steps: positions, velocities,
    accelerations (steps + 1, 3) and yaws (steps + 1,)."""
    samples = [reference.sample(k * ticks * tick_s) for k in range(steps + 1)]
    return (
        np.array([s.position for s in samples]),
        np.array([s.velocity for s in samples]),
        np.array([s.acceleration for s in samples]),
        np.array([s.yaw_rad for s in samples]),
    )


def _rotations(q: np.ndarray) -> np.ndarray:
    return rotations(q / np.linalg.norm(q, axis=1, keepdims=True))


def _stack(infos: list[dict]) -> dict:
    """A list of per-vehicle info dicts as one dict of arrays."""
    return {k: np.array([d[k] for d in infos]) for k in infos[0]} if infos else {}


def _masked(values: np.ndarray, idx: np.ndarray, n: int) -> np.ndarray:
    """``values`` of the vehicles ``idx`` in an array over all ``n`` (zeros elsewhere)."""
    values = np.asarray(values)
    out = np.zeros((n, *values.shape[1:]), dtype=values.dtype)
    out[idx] = values
    return out


def sb3_batched(env: AveragedVectorEnv):
    """``env`` as a stable-baselines3 ``VecEnv``: done = terminated or truncated, the
    last observation as ``terminal_observation``, ``TimeLimit.truncated`` and
    ``is_success`` in the infos of the vehicles whose episode ended."""

    class FwavsimBatchedVecEnv(sb3_base()):
        def reset(self):
            seeds = None if all(s is None for s in self._seeds) else self._seeds[0]
            obs, _ = self.venv.reset(seed=seeds)
            self._reset_seeds()
            self._reset_options()
            return obs

        def step_wait(self):
            obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
            dones = terminated | truncated
            out = [{} for _ in range(self.num_envs)]
            if "final_obs" in infos:
                final = infos["final_info"]
                for i in np.flatnonzero(dones):
                    out[i] = {
                        "terminal_observation": infos["final_obs"][i],
                        "TimeLimit.truncated": bool(truncated[i]),
                        "is_success": bool(final["is_success"][i]),
                        "termination": final["termination"][i],
                    }
            return obs, rewards.astype(np.float32), dones, out

        def get_attr(self, attr_name, indices=None):
            return [getattr(self.venv, attr_name)] * len(self._idx(indices))

        def set_attr(self, attr_name, value, indices=None):
            setattr(self.venv, attr_name, value)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            raise NotImplementedError("the batched env has no sub-environments to call")

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(self._idx(indices))

    return FwavsimBatchedVecEnv(env)
