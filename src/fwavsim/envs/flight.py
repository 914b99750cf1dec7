"""The flight environments: one vehicle, a reference to track, a wind drawn per reset
(docs/rl.md has every observation element, the action, the reward and the randomisation).

An episode is built by the same wiring as ``fwavsim run`` (:func:`fwavsim.pipeline.
build_episode`) from the env config's episode (vehicle, reference, start, limits), so a
config means the same in both. Per reset, from the reset's seed: the mean wind speed
(uniform in ``wind_speed_m_s``), its direction, the turbulence and a crosswind gust's time
and side; the physical randomisation (fuselage mass and inertia, the wings' frequency
against the command, servo bandwidth); the initial-state noise of the episode config.

The policy acts every ``1 / control_rate_hz`` s; between its actions the inner loop
(:class:`fwavsim.control.ppo.PolicyInterface`) runs at ``inner_rate_hz``, exactly as the
``ppo`` controller runs it in an episode.

``fidelity = "averaged"`` flies the episode on the vehicle's wingbeat-averaged model
(:mod:`fwavsim.sim.averaged_sim`, docs/averaged.md) instead of the blade-element step: the
same spaces, rewards, terminations and randomisation, built from the same episode (its
start state and wind); the model's fit error can be randomised as well
(``randomize.load_fraction``, the gains in the reset's info).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from fwavsim.config.loader import ConfigError, episode_from_dict, load_env_config, load_episode
from fwavsim.config.schema import FlightEnvConfig
from fwavsim.control.ppo import PolicyInterface
from fwavsim.pipeline import build_episode
from fwavsim.sim.averaged import FitSettings
from fwavsim.sim.averaged_sim import AveragedSimulator, averaged_model
from fwavsim.sim.episode import check_termination
from fwavsim.sim.records import STATE_COLUMNS
from fwavsim.vehicle.kinematics import CMD_FREQUENCY, WingbeatCommand

GUST_DURATION_S = 1.0
# reset(options=...): the keys, and each one's length and allowed range.
RESET_OPTIONS = {
    "wind_speed_m_s": (1, 0.0, 10.0),
    "position_m": (3, -1e4, 1e4),
    "velocity_m_s": (3, -20.0, 20.0),
    "rpy_deg": (3, -180.0, 180.0),
    "angular_velocity_rad_s": (3, -50.0, 50.0),
}


def wind_table(
    speed_m_s: float, config: FlightEnvConfig, rng: np.random.Generator, duration_s: float
) -> dict:
    """The wind of one reset (TOML-shaped): a fractal field of mean ``speed_m_s`` from a
    direction the episode's wind stream draws, sigma ``turbulence_intensity`` x speed,
    rising over ``wind_onset_s``; and a 1 s 1-cos gust of ``gust_fraction`` x speed
    across the world y axis (either side) starting at a time drawn from ``rng``; still air
    for a zero speed."""
    turbulent = {
        "type": "fractal",
        "speed_m_s": speed_m_s,
        "direction_range_deg": [0.0, 360.0],
        "sigma_m_s": config.turbulence_intensity * speed_m_s,
        "onset_s": config.wind_onset_s,
    }
    amplitude = config.gust_fraction * speed_m_s
    start = float(rng.uniform(0.0, max(duration_s - GUST_DURATION_S, 0.0)))
    side = float(rng.choice([-1.0, 1.0]))
    if speed_m_s == 0.0:
        return {"type": "constant"}  # still air: no field to sample every step
    if amplitude <= 0.0:
        return turbulent
    gust = {
        "start_s": start,
        "duration_s": GUST_DURATION_S,
        "amplitude_m_s": amplitude,
        "direction": [0.0, side, 0.0],
    }
    return {"type": "sum", "fields": [turbulent, {"type": "gusts", "gusts": [gust]}]}


def distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise |a - b| of (n, 3) arrays, in one arithmetic for one row or many (the
    single and the batched env give the same rewards)."""
    d = a - b
    return np.sqrt(np.sum(d * d, axis=1))


def step_reward(
    config: FlightEnvConfig,
    error_m: np.ndarray,
    speed_error_m_s: np.ndarray,
    action: np.ndarray,
    previous_action: np.ndarray,
    terminated: np.ndarray,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The rewards (n,) of n env steps (docs/rl.md) and their parts, which sum to them:
    tracking errors [m] (inf where the state diverged) and wingbeat-mean speed errors
    [m/s] (n,), the actions and the ones before (n, a), the termination flags."""
    w, dt = config.reward, 1.0 / config.control_rate_hz
    speed = np.where(np.isfinite(speed_error_m_s), np.minimum(speed_error_m_s, 10.0), 10.0)
    terms = {
        "alive": np.full(len(error_m), dt * w.alive),
        "position": -dt * w.position * np.minimum(error_m, config.max_position_error_m),
        "velocity": -dt * w.velocity * speed,
        "action": -dt * w.action * np.sum(action * action, axis=1),
        "action_rate": -dt * w.action_rate * np.sum((action - previous_action) ** 2, axis=1),
        "crash": np.where(terminated, -w.crash, 0.0),
    }
    return sum(terms.values()), terms


def draw_factors(randomize, rng: np.random.Generator) -> dict[str, float]:
    """A reset's physical factors (mass, inertia, frequency, servo bandwidth), each
    uniform in ``[1 - f, 1 + f]`` of its ``randomize`` half-range, drawn in that order."""
    r = randomize
    return {
        name: float(rng.uniform(1.0 - f, 1.0 + f))
        for name, f in (
            ("mass", r.mass_fraction),
            ("inertia", r.inertia_fraction),
            ("frequency", r.wingbeat_frequency_fraction),
            ("servo_bandwidth", r.servo_bandwidth_fraction),
        )
    }


def reset_options(options: dict | None) -> dict:
    """``reset(options=...)`` checked (:data:`RESET_OPTIONS`): the wind speed [m/s] and
    the start (position [m], world velocity [m/s], roll-pitch-yaw [deg], body rates
    [rad/s]) as floats / arrays; ValueError naming the key otherwise."""
    out: dict = {}
    for key, value in (options or {}).items():
        if key not in RESET_OPTIONS:
            raise ValueError(f"reset options: unknown key {key!r} (allowed: {list(RESET_OPTIONS)})")
        size, lo, hi = RESET_OPTIONS[key]
        v = np.asarray(value, dtype=float).reshape(-1)
        if v.size != size or not np.all((lo <= v) & (v <= hi)):
            raise ValueError(
                f"reset options: {key} must be {size} number(s) in [{lo:g}, {hi:g}], not {value!r}"
            )
        out[key] = float(v[0]) if size == 1 else v
    return out


def start_state(config: FlightEnvConfig, state, rng: np.random.Generator, options: dict):
    """The start (position [m], wxyz quaternion, world velocity [m/s], body rates [rad/s])
    of a reset: the episode's ``state`` plus the ``randomize.start_*`` offsets drawn from
    ``rng`` (only those that are on, so that other seeds' episodes stay as they were),
    then what ``options`` (:func:`reset_options`) sets; None where neither changes it."""
    r = config.randomize
    keys = ("start_position_m", "start_velocity_m_s", "start_attitude_deg", "start_rate_rad_s")
    if not any(getattr(r, k) > 0.0 for k in keys) and not set(options) - {"wind_speed_m_s"}:
        return None
    p, v, w = (np.array(x, dtype=float) for x in (state[0], state[2], state[3]))
    q = np.array(state[1], dtype=float)
    if r.start_position_m > 0.0:
        p += rng.uniform(-r.start_position_m, r.start_position_m, 3)
    if r.start_attitude_deg > 0.0:
        q = quat_mul(q, quat_rpy(np.radians(rng.uniform(-1.0, 1.0, 3) * r.start_attitude_deg)))
    if r.start_velocity_m_s > 0.0:
        v += rng.uniform(-r.start_velocity_m_s, r.start_velocity_m_s, 3)
    if r.start_rate_rad_s > 0.0:
        w += rng.uniform(-r.start_rate_rad_s, r.start_rate_rad_s, 3)
    p = options.get("position_m", p)
    q = quat_rpy(np.radians(options["rpy_deg"])) if "rpy_deg" in options else q
    v = options.get("velocity_m_s", v)
    w = options.get("angular_velocity_rad_s", w)
    return p, q, v, w


def quat_rpy(rpy_rad: np.ndarray) -> np.ndarray:
    """The wxyz quaternion of roll, pitch, yaw [rad] (extrinsic x-y-z, as the episode's
    ``initial.rpy_deg``)."""
    out = np.zeros(4)
    mujoco.mju_euler2Quat(out, np.asarray(rpy_rad, dtype=float), "XYZ")
    return out


def _state_tuple(s) -> tuple:
    return s.position_m, s.quaternion_wxyz, s.velocity_m_s, s.angular_velocity_rad_s


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The wxyz quaternion product a b (b's rotation first, then a's)."""
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


class FlightEnv(gym.Env):
    """A flapping-wing vehicle tracking a reference in wind (module docstring).

    ``config``: a :class:`~fwavsim.config.schema.FlightEnvConfig`, a dict or a TOML path
    (None: the defaults); keyword arguments override its fields (``gymnasium.make(id,
    wind_speed_m_s=(0, 5), baseline="pid-gs")``). Bad values raise ConfigError naming
    the field.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 50}
    task = "figure-eight"
    spec_id = "fwavsim/FigureEight-v0"

    def __init__(self, config: Any = None, render_mode: str | None = None, **overrides):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: None or 'rgb_array'")
        if overrides.get("task", self.task) != self.task:
            raise ConfigError(
                f"task: {self.spec_id} flies {self.task!r}, not {overrides['task']!r}"
            )
        overrides["task"] = self.task  # the env id sets the task, over a config file's
        self.config = cfg = load_env_config(config, overrides)
        episode = load_episode(cfg.episode).model_dump(mode="json")
        if cfg.vehicle is not None:
            episode["vehicle"] = cfg.vehicle
        if cfg.duration_s is not None:
            episode["duration_s"] = cfg.duration_s
        episode["reference"]["type"] = cfg.task
        episode["sim"]["wind_sampling"] = cfg.wind_sampling
        episode["controller"] = (
            {"type": "open-loop", "trim": True}
            if cfg.baseline == "none"
            else {"type": "pid-gs", "rate_hz": cfg.inner_rate_hz}
        )
        if cfg.imu_samples > 0 and episode["sensors"].get("imu") is None:
            episode["sensors"]["imu"] = {}
        episode["sensors"]["lidar"] = episode["sensors"]["camera"] = None
        self._episode = episode
        self._trim_cache: dict = {}
        nominal = self._build(0, {"type": "constant"})
        self.episode_config = nominal[0]
        trim = nominal[1].trim
        if trim is None or not trim.hover_possible:
            raise ValueError(f"env: the vehicle cannot hover: {trim.message if trim else ''}")
        self.trim_command: WingbeatCommand = trim.command
        self.dt_s = nominal[1].sim.dt
        self.inner_steps = round(1.0 / (cfg.inner_rate_hz * self.dt_s))
        if abs(self.inner_steps * cfg.inner_rate_hz * self.dt_s - 1.0) > 1e-9:
            raise ValueError(
                f"inner_rate_hz ({cfg.inner_rate_hz}) must divide the physics rate "
                f"({1.0 / self.dt_s:g} Hz)"
            )
        self.max_steps = round(self.episode_config.duration_s * cfg.control_rate_hz)
        self.averaged_model = None
        if cfg.fidelity == "averaged":
            sim_cfg = self.episode_config.sim
            samples = cfg.averaged_samples
            self.averaged_model = averaged_model(
                self.episode_config.vehicle,
                dt_s=sim_cfg.dt_s,
                air_density_kg_m3=sim_cfg.air_density_kg_m3,
                gravity_m_s2=sim_cfg.gravity_m_s2,
                settings=FitSettings(samples=samples, rotating=samples // 4),
            )
        iface = PolicyInterface(
            cfg,
            self.trim_command,
            self.episode_config.vehicle,
            nominal[1].controller if cfg.baseline != "none" else None,
        )
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (iface.size,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (len(cfg.action_channels),), np.float32)
        self.render_mode = render_mode
        # One frame a step: gymnasium's RecordVideo plays it at the control rate.
        self.metadata = {**self.metadata, "render_fps": cfg.control_rate_hz}
        self._renderer: mujoco.Renderer | None = None
        self._render_data: mujoco.MjData | None = None  # the averaged model's pose
        self._setup = None
        # State rows of one policy step's inner ticks (the fast path, _advance_alone).
        self._rec_t = np.zeros(iface.ticks_per_action, dtype=np.int64)
        self._rec_rows = np.zeros((iface.ticks_per_action, len(STATE_COLUMNS)))

    @property
    def dt(self) -> float:
        """The length of one env step, 1 / control_rate_hz [s]."""
        return 1.0 / self.config.control_rate_hz

    def _build(self, seed: int, wind: dict):
        cfg = episode_from_dict({**self._episode, "seed": seed, "wind": wind})
        return cfg, build_episode(cfg, 0, self._trim_cache)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A new episode (wind speed and direction, episode seed drawn from the env's
        generator): the first observation and its info dict."""
        super().reset(seed=seed)
        opts = reset_options(options)
        cfg, rng = self.config, self.np_random
        speed = float(rng.uniform(*cfg.wind_speed_m_s))
        speed = opts.get("wind_speed_m_s", speed)
        episode_seed = int(rng.integers(2**31))
        wind = wind_table(speed, cfg, rng, self.episode_config.duration_s)
        r = cfg.randomize
        factors = draw_factors(r, rng)
        ep_cfg, setup = self._build(episode_seed, wind)
        perturbation = {
            "mass_factor": factors["mass"],
            "inertia_factor": factors["inertia"],
            "servo_bandwidth_factor": factors["servo_bandwidth"],
        }
        extra = {}
        full = setup.sim
        start = start_state(cfg, _state_tuple(full.base_state()), rng, opts)
        if start is not None:
            full.reset(
                command=full.command,
                position_m=start[0],
                quaternion_wxyz=start[1],
                velocity_m_s=start[2],
                angular_velocity_rad_s=start[3],
            )
        if self.averaged_model is None:
            setup.sim.perturb(**perturbation)
        else:
            gains = rng.uniform(1.0 - r.load_fraction, 1.0 + r.load_fraction, 6)
            extra["load_gains"] = tuple(float(g) for g in gains)
            setup = dataclasses.replace(
                setup, sim=self._averaged_sim(setup.sim, ep_cfg, perturbation, gains)
            )
        self._frequency_factor = factors["frequency"]
        self._setup, self._cfg = setup, ep_cfg
        baseline = setup.controller if cfg.baseline != "none" else None
        self.interface = PolicyInterface(cfg, self.trim_command, ep_cfg.vehicle, baseline)
        self._imu = setup.sensors[0] if cfg.imu_samples > 0 else None
        self._steps = 0
        self._imu_tick = -1
        sim = setup.sim
        self._sample_imu()
        obs = self.interface.observe(sim.base_state(), setup.reference.sample(sim.time_s))
        info = {
            "wind_speed_m_s": speed,
            "episode_seed": episode_seed,
            **{f"{k}_factor": v for k, v in factors.items()},
            **extra,
        }
        return obs, info

    def _averaged_sim(self, full, ep_cfg, perturbation: dict, gains) -> AveragedSimulator:
        """The averaged model in the place of the episode's simulator ``full``: its wind,
        ground and start state (the episode config's initial state and noise, as drawn)."""
        scene = ep_cfg.scene
        sim = AveragedSimulator(
            self.averaged_model,
            full.vehicle,
            full.wind,
            ground_height_m=scene.ground_height_m if scene.ground else None,
        )
        s = full.base_state()
        sim.reset(
            command=full.command,
            position_m=s.position_m,
            quaternion_wxyz=s.quaternion_wxyz,
            velocity_m_s=s.velocity_m_s,
            angular_velocity_rad_s=s.angular_velocity_rad_s,
        )
        sim.perturb(**perturbation, load_gains=gains)
        return sim

    def _sample_imu(self) -> None:
        """The IMU's sample at this tick if one is due and not taken yet (as the episode
        runner samples sensors before the controller at a tick)."""
        sim, imu = self._setup.sim, self._imu
        if imu is not None and imu.clock.due(sim.tick) and self._imu_tick != sim.tick:
            self.interface.push_imu(imu.sample(sim))
            self._imu_tick = sim.tick

    def _advance(self, n: int) -> None:
        """``n`` physics steps, the IMU sampled at its clock's ticks on the way."""
        sim, imu = self._setup.sim, self._imu
        end = sim.tick + n
        while sim.tick < end and not sim.diverged:
            self._sample_imu()
            k = (
                end - sim.tick
                if imu is None
                else min(end, imu.clock.next_after(sim.tick)) - sim.tick
            )
            if sim.advance(k)[0] < k:
                break

    def _set_command(self, command: WingbeatCommand) -> None:
        c = command.as_array()
        c[CMD_FREQUENCY] *= self._frequency_factor
        self._setup.sim.set_command(WingbeatCommand.from_array(c))

    def _advance_alone(self) -> None:
        """A policy step without a baseline or IMU in one compiled call: the command (trim
        plus action) is the same at every inner tick, and the states of the inner ticks
        after the first are the recorded rows (what ``PolicyInterface.command`` would
        have taken in at each tick)."""
        sim, iface = self._setup.sim, self.interface
        n = iface.ticks_per_action * self.inner_steps
        self._set_command(iface.command(sim.time_s, None, None, pushed=True))
        start = sim.tick
        _, rows, _ = sim.advance(
            n, record_every=self.inner_steps, rec_t=self._rec_t, rec_rows=self._rec_rows
        )
        first = 1 if rows and self._rec_t[0] == start * sim.dt_us else 0  # pushed already
        iface.push_rows(self._rec_rows[first:rows, 0:13])

    def step(self, action):
        """Apply ``action`` (each channel in [-1, 1]) for one control period, 1 /
        control_rate_hz [s]: observation, reward, terminated, truncated, info."""
        if self._setup is None:
            raise RuntimeError("call reset() before step()")
        cfg, iface = self.config, self.interface
        sim, reference = self._setup.sim, self._setup.reference
        iface.set_action(action)
        if iface.baseline is None and self._imu is None:
            self._advance_alone()
        else:
            for j in range(iface.ticks_per_action):
                t = sim.time_s
                command = iface.command(t, sim.base_state(), reference.sample(t), pushed=j == 0)
                self._set_command(command)
                self._advance(self.inner_steps)
                if sim.diverged:
                    break
        self._steps += 1
        if not sim.diverged:
            self._sample_imu()
        state = sim.base_state()
        ref = reference.sample(sim.time_s)
        error = float(distance(ref.position[None], state.position_m[None])[0])
        if not math.isfinite(error):  # a diverged state: the reward takes the error's cap
            error = math.inf
        stop = check_termination(self._cfg, sim)
        if stop is None and not error <= cfg.max_position_error_m:
            stop = ("position_error", f"tracking error {error:.3f} m > {cfg.max_position_error_m}")
        terminated = stop is not None
        obs = iface.observe(state, ref)
        if terminated:
            obs = np.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)
        velocity, _ = iface.mean_motion()
        reward, terms = step_reward(
            cfg,
            np.array([error]),
            distance(ref.velocity[None], velocity[None]),
            iface.action[None],
            iface.previous_action[None],
            np.array([terminated]),
        )
        truncated = not terminated and self._steps >= self.max_steps
        info = {
            "position_error_m": error,
            "t_s": sim.time_s,
            # The reward's parts (they sum to it, to rounding), for logging and shaping.
            "reward_terms": {k: float(v[0]) for k, v in terms.items()},
        }
        if terminated or truncated:
            info["is_success"] = truncated  # flew to the time limit (SB3's success key)
        if terminated:
            info["termination"] = stop[0]
        return obs, float(reward[0]), terminated, truncated, info

    def render(self):
        """With ``render_mode="rgb_array"``: the vehicle now, (RENDER_HEIGHT, RENDER_WIDTH,
        3) uint8, from a camera 1 m behind and above it on a fixed bearing, looking at it
        (the averaged model drawn as its vehicle in the hover trim's wing pose, at its
        pose); else None. The GL context is made at the first call."""
        if self.render_mode != "rgb_array" or self._setup is None:
            return None
        sim = self._setup.sim
        model = sim.vehicle.model
        if isinstance(sim, AveragedSimulator):
            if self._render_data is None:
                self._render_data = mujoco.MjData(model)
            data = self._render_data
            state = sim.base_state()
            data.qpos[0:3], data.qpos[3:7] = state.position_m, state.quaternion_wxyz
            mujoco.mj_forward(model, data)
        else:
            data = sim.data
        if self._renderer is None or self._renderer.model is not model:
            self.close()
            vis = model.vis.global_
            vis.offwidth, vis.offheight = (
                max(vis.offwidth, RENDER_WIDTH),
                max(vis.offheight, RENDER_HEIGHT),
            )
            self._renderer = mujoco.Renderer(model, RENDER_HEIGHT, RENDER_WIDTH)
            # Shadows and reflections dominate software rendering's cost.
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.lookat[:] = sim.base_state().position_m
        camera.distance, camera.azimuth, camera.elevation = 1.0, 135.0, -20.0
        self._renderer.update_scene(data, camera=camera)
        return self._renderer.render().copy()

    def close(self) -> None:
        """Release the renderer's GL context (a later render makes a new one)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()


RENDER_WIDTH, RENDER_HEIGHT = 320, 240  # FlightEnv.render's frames [px]


class HoverEnv(FlightEnv):
    """``fwavsim/Hover-v0``: hold the episode's reference position in wind."""

    task = "hover"
    spec_id = "fwavsim/Hover-v0"


class FigureEightEnv(FlightEnv):
    """``fwavsim/FigureEight-v0``: fly the episode's figure-eight in wind."""

    task = "figure-eight"
    spec_id = "fwavsim/FigureEight-v0"
