"""Learned policies as controllers, and the observation and action interface that the
flight environments (``fwavsim.envs``) and the ``ppo`` controller share, so that a policy
sees the same numbers in training and in an episode (docs/rl.md).

:class:`PolicyInterface` runs at the inner rate (``FlightEnvConfig.inner_rate_hz``,
500 Hz by default): each inner tick it takes the true state into a one-wingbeat moving
average (the body rocks at the wingbeat frequency; the policy sees the mean, as the PID
controllers do) and gives the wingbeat command, the trim plus the scaled action, or with
``baseline = "pid-gs"`` pid-gs's command plus the scaled action (a residual). The policy
acts every ``inner_rate_hz / control_rate_hz`` ticks.

:class:`MlpPolicy` evaluates the trained network with numpy (a small MLP: torch is not
needed to fly it). :class:`PpoController` is the ``ppo`` controller of an episode.
"""

from __future__ import annotations

import json
import math
import zipfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from fwavsim.config.schema import COMMAND_CHANNELS, FlightEnvConfig, VehicleConfig
from fwavsim.control.base import ReferenceSample
from fwavsim.vehicle.kinematics import WingbeatCommand, clip_command

# Observation scales: each group is divided by its scale, so that ordinary flight gives
# values of order one (docs/rl.md lists them with their units).
POSITION_SCALE_M = 1.0
VELOCITY_SCALE_M_S = 2.0
RATE_SCALE_RAD_S = 10.0
ACCELERATION_SCALE_M_S2 = 5.0
GRAVITY_M_S2 = 9.81
IMU_SCALE = np.array([GRAVITY_M_S2] * 3 + [RATE_SCALE_RAD_S] * 3)
ACTION_SCALE_ALONE = 0.25  # default action 1, fraction of a channel's range
ACTION_SCALE_RESIDUAL = 0.05
SHIPPED_POLICY = "figure-eight-pid-gs-residual.npz"


def command_ranges(vehicle: VehicleConfig) -> np.ndarray:
    """The range of each wingbeat-command channel (``CMD_*`` order) of ``vehicle``: the
    frequency band [Hz]; the stroke limit for amplitude, differential amplitude and bias
    [rad]; 0.4 (0.3-0.7) for both split-cycle channels; the pitch limit for both pitch
    biases [rad]."""
    wb, joints = vehicle.wingbeat, vehicle.joints
    stroke = math.radians(joints.stroke_limit_deg)
    pitch = math.radians(joints.pitch_limit_deg)
    band = max(wb.max_frequency_hz - wb.min_frequency_hz, 1e-9)
    return np.array([band, stroke, stroke, stroke, 0.4, 0.4, pitch, pitch])


def group_sizes(config: FlightEnvConfig) -> dict[str, int]:
    """Length of each observation group of ``config``, in its order."""
    sizes = {
        "position_error": 3,
        "velocity_error": 3,
        "velocity": 3,
        "attitude": 5,
        "angular_rate": 3,
        "reference": 6,
        "last_action": len(config.action_channels),
        "imu": 6 * config.imu_samples,
    }
    return {g: sizes[g] for g in config.observation}


HISTORY_COLUMNS = 18  # velocity (3), rate (3), position (3), rotation (9)


def history_rows(rows: np.ndarray) -> np.ndarray:
    """Fuselage rows (n, 13: position, wxyz quaternion, velocity, rate) as the policy
    filter's history rows (n, :data:`HISTORY_COLUMNS`)."""
    w, x, y, z = rows[:, 3:7].T
    rot = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=1,
    )  # fmt: skip
    return np.column_stack([rows[:, 7:10], rows[:, 10:13], rows[:, 0:3], rot])


def mean_pose(mean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The one-wingbeat mean pose of mean history rows (n, :data:`HISTORY_COLUMNS`): the
    rotations (n, 3, 3), the mean rotation matrix's nearest rotation (U V^T of its
    SVD), and the positions [m] (n, 3)."""
    u, _, vt = np.linalg.svd(mean[:, 9:18].reshape(-1, 3, 3))
    return u @ vt, mean[:, 6:9]


def observation(
    config: FlightEnvConfig,
    rot: np.ndarray,
    position_m: np.ndarray,
    mean: np.ndarray,
    reference: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    action: np.ndarray,
    imu: np.ndarray | None = None,
) -> np.ndarray:
    """The observations (n, size) float32 of n vehicles (docs/rl.md has the groups): body
    rotations ``rot`` (n, 3, 3) and positions [m] (n, 3) now, the means of the policy
    filter's history rows over the last wingbeat (n, :data:`HISTORY_COLUMNS`: velocity,
    rate and, with ``config.mean_pose``, the pose observed instead of ``rot`` and
    ``position_m``), the reference's position [m], velocity [m/s], acceleration [m/s^2]
    (n, 3) and yaw [rad] (n,), the last actions (n, a) and the scaled IMU rows (n, 6 k)
    where the config observes them."""
    if config.mean_pose:
        rot, position_m = mean_pose(mean)
    velocity_m_s, rate_rad_s = mean[:, 0:3], mean[:, 3:6]
    body = np.swapaxes(rot, 1, 2)  # world -> body

    def to_body(v: np.ndarray) -> np.ndarray:
        return np.einsum("nij,nj->ni", body, v)

    ref_p, ref_v, ref_a, ref_yaw = reference
    parts = []
    for group in config.observation:
        if group == "position_error":
            parts.append(to_body(ref_p - position_m) / POSITION_SCALE_M)
        elif group == "velocity_error":
            parts.append(to_body(ref_v - velocity_m_s) / VELOCITY_SCALE_M_S)
        elif group == "velocity":
            parts.append(to_body(velocity_m_s) / VELOCITY_SCALE_M_S)
        elif group == "attitude":
            e = ref_yaw - np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
            parts.append(np.column_stack([rot[:, 2], np.sin(e), np.cos(e)]))
        elif group == "angular_rate":
            parts.append(rate_rad_s / RATE_SCALE_RAD_S)
        elif group == "reference":
            parts.append(to_body(ref_v) / VELOCITY_SCALE_M_S)
            parts.append(to_body(ref_a) / ACCELERATION_SCALE_M_S2)
        elif group == "last_action":
            parts.append(action)
        else:  # imu
            parts.append(imu)
    return np.concatenate(parts, axis=1).astype(np.float32)


class PolicyInterface:
    """Observation, action and inner loop of a policy on one vehicle (module docstring).

    ``trim`` is the nominal hover trim command; ``vehicle`` the nominal vehicle config
    (limits and channel ranges); ``baseline`` a fresh pid-gs controller (its rate the
    inner rate) where ``config.baseline`` is ``"pid-gs"``, else None.
    """

    def __init__(
        self, config: FlightEnvConfig, trim: WingbeatCommand, vehicle: VehicleConfig, baseline=None
    ):
        if (baseline is None) != (config.baseline == "none"):
            raise ValueError(f"baseline {config.baseline!r} needs its controller, and only it")
        if baseline is not None and abs(baseline.rate_hz - config.inner_rate_hz) > 1e-9:
            raise ValueError(
                f"the baseline runs at {baseline.rate_hz} Hz, the inner rate is "
                f"{config.inner_rate_hz} Hz: they must be equal"
            )
        self.config = config
        self.vehicle = vehicle
        self.baseline = baseline
        self.trim = trim.as_array()
        self.channels = np.array([COMMAND_CHANNELS.index(c) for c in config.action_channels])
        scale = config.action_scale
        if scale is None:
            scale = ACTION_SCALE_ALONE if baseline is None else ACTION_SCALE_RESIDUAL
        self.action_gain = scale * command_ranges(vehicle)[self.channels]
        self.ticks_per_action = round(config.inner_rate_hz / config.control_rate_hz)
        self.sizes = group_sizes(config)
        self.size = sum(self.sizes.values())
        window = max(1, round(config.inner_rate_hz / trim.frequency_hz))
        # One row per inner tick: velocity, rate, position, rotation (row-major).
        self._history = np.zeros((window, HISTORY_COLUMNS))
        self._filled = 0
        self.action = np.zeros(len(self.channels))
        self.previous_action = np.zeros(len(self.channels))
        self.imu = np.zeros((config.imu_samples, 6))

    def push(self, state) -> None:
        """Take the state of this inner tick into the one-wingbeat mean."""
        row = self._history[self._filled % len(self._history)]
        row[0:3], row[3:6] = state.velocity_m_s, state.angular_velocity_rad_s
        row[6:9], row[9:18] = state.position_m, state.rotation.ravel()
        self._filled += 1

    def push_rows(self, rows: np.ndarray) -> None:
        """Take inner ticks' fuselage rows (k, 13: position [m], wxyz quaternion, world
        velocity [m/s], body rate [rad/s]; a simulator's state rows) in turn."""
        for row in history_rows(rows):
            self._history[self._filled % len(self._history)] = row
            self._filled += 1

    def _mean(self) -> np.ndarray:
        # A sum over the whole window (the unfilled rows are zero) over the rows filled:
        # the batched env's arithmetic, so that both give the same numbers.
        return self._history.sum(axis=0) / min(self._filled, len(self._history))

    def mean_motion(self) -> tuple[np.ndarray, np.ndarray]:
        """Velocity [m/s] (world) and body rate [rad/s], means over the last wingbeat."""
        mean = self._mean()
        return mean[:3], mean[3:6]

    def push_imu(self, row: np.ndarray) -> None:
        """Take an IMU row (specific force [m/s^2], then rate [rad/s]) as the newest."""
        self.imu = np.roll(self.imu, -1, axis=0)
        self.imu[-1] = row[:6]

    def set_action(self, action: np.ndarray) -> None:
        self.previous_action = self.action
        self.action = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)

    def observe(self, state, reference: ReferenceSample) -> np.ndarray:
        """The observation at a policy tick (pushes this tick's state), float32."""
        self.push(state)
        return observation(
            self.config,
            state.rotation[None],
            state.position_m[None],
            self._mean()[None],
            (
                reference.position[None],
                reference.velocity[None],
                reference.acceleration[None],
                np.array([reference.yaw_rad]),
            ),
            self.action[None],
            (self.imu / IMU_SCALE).reshape(1, -1),
        )[0]

    def command(
        self, t_s: float, state, reference: ReferenceSample, pushed: bool = False
    ) -> WingbeatCommand:
        """The wingbeat command of an inner tick (``pushed``: ``observe`` took the state
        already)."""
        if not pushed:
            self.push(state)
        if self.baseline is not None:
            base = self.baseline.update(t_s, state, reference).as_array()
        else:
            base = self.trim
        c = base.copy()
        c[self.channels] += self.action_gain * self.action
        return WingbeatCommand.from_array(clip_command(c, self.vehicle))


class MlpPolicy:
    """A deterministic MLP policy in numpy: observation normalisation
    ``clip((obs - mean) / sqrt(var + eps), -clip, clip)`` (stable-baselines3's
    VecNormalize), tanh hidden layers, a linear output clipped to [-1, 1]."""

    def __init__(
        self,
        weights: list[tuple[np.ndarray, np.ndarray]],
        obs_mean: np.ndarray,
        obs_var: np.ndarray,
        clip_obs: float,
        epsilon: float,
        meta: dict,
    ):
        self.weights = weights
        self.obs_mean, self.obs_var = obs_mean, obs_var
        self.obs_std = np.sqrt(obs_var + epsilon)
        self.clip_obs = clip_obs
        self.meta = meta
        self.config = FlightEnvConfig.model_validate(meta["env_config"])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.clip(
            (np.asarray(obs, dtype=float) - self.obs_mean) / self.obs_std,
            -self.clip_obs,
            self.clip_obs,
        )
        for i, (w, b) in enumerate(self.weights):
            x = w @ x + b
            if i < len(self.weights) - 1:
                x = np.tanh(x)
        return np.clip(x, -1.0, 1.0)

    def save(self, path: str | Path) -> None:
        """Write the policy as an .npz (atomically: a temporary name, then renamed)."""
        path = Path(path)
        arrays = {f"w{i}": w for i, (w, _) in enumerate(self.weights)}
        arrays.update({f"b{i}": b for i, (_, b) in enumerate(self.weights)})
        tmp = path.with_name(f".{path.name}.partial")
        with open(tmp, "wb") as f:
            np.savez(
                f,
                obs_mean=self.obs_mean,
                obs_var=self.obs_var,
                clip_obs=self.clip_obs,
                meta=json.dumps(self.meta, sort_keys=True),
                **arrays,
            )
        tmp.replace(path)


def load_policy(path: str | Path | None = None) -> MlpPolicy:
    """The policy of an .npz written by ``fwavsim train ppo`` (None: the shipped one)."""
    if path is None:
        source = resources.files("fwavsim.control") / "policies" / SHIPPED_POLICY
        with resources.as_file(source) as p:
            return load_policy(p)
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"controller.policy: no policy file {str(path)!r}")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            n = sum(1 for k in z.files if k.startswith("w"))
            weights = [(z[f"w{i}"], z[f"b{i}"]) for i in range(n)]
            return MlpPolicy(
                weights,
                z["obs_mean"],
                z["obs_var"],
                float(z["clip_obs"]),
                float(meta["epsilon"]),
                meta,
            )
    except (KeyError, ValueError, OSError, zipfile.BadZipFile) as exc:
        raise ValueError(f"controller.policy: {path} is not a policy file ({exc})") from exc


@dataclass
class PpoController:
    """The ``ppo`` controller: ``policy`` through ``interface`` (its inner rate)."""

    policy: MlpPolicy
    interface: PolicyInterface

    def __post_init__(self) -> None:
        if "imu" in self.interface.config.observation:
            raise ValueError(
                "controller ppo: this policy observes IMU samples, which a controller is "
                "not given (train it without the imu group)"
            )
        self.rate_hz = self.interface.config.inner_rate_hz
        self._tick = 0

    def update(self, t_s: float, state, reference: ReferenceSample) -> WingbeatCommand:
        iface = self.interface
        pushed = self._tick % iface.ticks_per_action == 0
        if pushed:
            # float32, as the env's action space hands it over in training
            iface.set_action(self.policy(iface.observe(state, reference)).astype(np.float32))
        self._tick += 1
        return iface.command(t_s, state, reference, pushed=pushed)
