"""The flight environments (``fwavsim.envs``, docs/rl.md): the gymnasium
environments' configuration, a TOML file of its own (not a section of an episode)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from fwavsim.config.schema.base import MAX_TIME_S, Strict

COMMAND_CHANNELS = (
    "frequency",
    "amplitude",
    "differential_amplitude",
    "bias",
    "split_cycle",
    "differential_split_cycle",
    "pitch_bias",
    "differential_pitch_bias",
)
OBSERVATION_GROUPS = (
    "position_error",
    "velocity_error",
    "velocity",
    "attitude",
    "angular_rate",
    "reference",
    "last_action",
    "imu",
)


class EnvRewardConfig(Strict):
    """The per-step reward of the flight environments (``fwavsim.envs``, docs/rl.md):
    ``dt (alive - position |e_p| - velocity |e_v| - action |a|^2 - action_rate |a - a'|^2)``
    over the step's length ``dt`` [s], minus ``crash`` once on a termination."""

    alive: float = Field(1.0, ge=0.0, le=1e3, description="per second of flight [1/s]")
    position: float = Field(2.0, ge=0.0, le=1e3, description="on |position error| [1/(m s)]")
    velocity: float = Field(0.2, ge=0.0, le=1e3, description="on |velocity error| [1/m]")
    action: float = Field(0.1, ge=0.0, le=1e3, description="on |a|^2 [1/s]")
    action_rate: float = Field(0.1, ge=0.0, le=1e3, description="on |a - a_prev|^2 [1/s]")
    crash: float = Field(10.0, ge=0.0, le=1e4, description="once, on a termination [-]")


class EnvRandomizeConfig(Strict):
    """Per-reset domain randomisation (each a relative half-range ``f``: a factor drawn
    uniformly from ``[1 - f, 1 + f]``; 0 is off). The controller side (trim, baseline,
    action scaling) stays nominal: it is the model error the policy must tolerate. The
    ``start_*`` fields are half-ranges of uniform offsets from the episode's start state
    (each component on its own; 0 is off)."""

    mass_fraction: float = Field(0.0, ge=0.0, le=0.3, description="fuselage mass")
    inertia_fraction: float = Field(0.0, ge=0.0, le=0.5, description="fuselage inertia")
    wingbeat_frequency_fraction: float = Field(
        0.0, ge=0.0, le=0.2, description="the wings' frequency over the commanded one"
    )
    servo_bandwidth_fraction: float = Field(
        0.0, ge=0.0, le=0.5, description="the wing servos' bandwidth"
    )
    load_fraction: float = Field(
        0.0,
        ge=0.0,
        le=0.3,
        description="each averaged-model load (Fx .. Mz) scaled alone: its fit error "
        "(fidelity 'averaged' only)",
    )
    start_position_m: float = Field(0.0, ge=0.0, le=1.0, description="x, y, z offsets [m]")
    start_velocity_m_s: float = Field(0.0, ge=0.0, le=3.0, description="world velocity [m/s]")
    start_attitude_deg: float = Field(0.0, ge=0.0, le=30.0, description="roll, pitch, yaw [deg]")
    start_rate_rad_s: float = Field(0.0, ge=0.0, le=5.0, description="body rates [rad/s]")


class FlightEnvConfig(Strict):
    """A flight environment (``fwavsim/Hover-v0``, ``fwavsim/FigureEight-v0``;
    ``fwavsim.envs``, docs/rl.md): an episode config for the vehicle, reference, start and
    limits, the wind drawn per reset, the policy's rate, observation, action and reward."""

    task: Literal["hover", "figure-eight"] = "figure-eight"
    episode: str = Field(
        "control-figure-eight",
        min_length=1,
        max_length=1000,
        description="episode preset or TOML path: vehicle, reference, start, limits",
    )
    vehicle: str | None = Field(None, min_length=1, max_length=1000, description="override")
    duration_s: float | None = Field(
        None, gt=0.0, le=MAX_TIME_S, description="episode length [s] (None: the episode's)"
    )
    control_rate_hz: float = Field(50.0, ge=1.0, le=1000.0, description="policy rate [Hz]")
    inner_rate_hz: float = Field(
        500.0,
        ge=10.0,
        le=10000.0,
        description="baseline and observation-filter rate [Hz], a multiple of control_rate_hz",
    )
    wind_speed_m_s: tuple[float, float] = Field(
        (0.0, 3.0), description="mean wind speed range [m/s], drawn uniformly per reset, 0-10"
    )
    turbulence_intensity: float = Field(
        0.15, ge=0.0, le=0.5, description="fractal turbulence sigma / mean speed [-]"
    )
    gust_fraction: float = Field(
        0.3, ge=0.0, le=1.0, description="a 1 s 1-cos gust of this fraction of the mean [-]"
    )
    wind_onset_s: float = Field(2.0, ge=0.0, le=60.0, description="mean wind rise time [s]")
    wind_sampling: Literal["auto", "strips", "centre_of_pressure", "span_quadratic"] = "auto"
    observation: list[Literal[OBSERVATION_GROUPS]] = Field(  # type: ignore[valid-type]
        default_factory=lambda: list(OBSERVATION_GROUPS[:-1]),
        min_length=1,
        max_length=8,
        description="observation groups, in this order",
    )
    imu_samples: int = Field(
        0, ge=0, le=100, description="IMU samples per observation (the imu group; 0: none)"
    )
    action_channels: list[Literal[COMMAND_CHANNELS]] = Field(  # type: ignore[valid-type]
        default_factory=lambda: [
            "amplitude",
            "differential_amplitude",
            "bias",
            "differential_split_cycle",
        ],
        min_length=1,
        max_length=8,
        description="wingbeat-command channels the policy sets",
    )
    action_scale: float | None = Field(
        None,
        gt=0.0,
        le=1.0,
        description="action 1 as a fraction of the channel's range (None: 0.25 alone, "
        "0.05 as a residual)",
    )
    baseline: Literal["none", "pid-gs"] = Field(
        "none", description="'pid-gs': the action is a residual on pid-gs's command"
    )
    max_position_error_m: float = Field(
        1.0, gt=0.0, le=100.0, description="terminates beyond this tracking error [m]"
    )
    mean_pose: bool = Field(
        False,
        description="observe position and attitude as one-wingbeat means, as velocity and "
        "rate are (the body's rocking at the wingbeat filtered out)",
    )
    fidelity: Literal["blade-element", "averaged"] = Field(
        "blade-element",
        description="the flight model: the full blade-element step, or the wingbeat-averaged "
        "model fitted from it (fwavsim.sim.averaged, docs/averaged.md)",
    )
    averaged_samples: int = Field(
        1600,
        ge=30,
        le=100_000,
        description="free-rig samples of the averaged model's fit (fidelity 'averaged')",
    )
    reward: EnvRewardConfig = EnvRewardConfig()
    randomize: EnvRandomizeConfig = EnvRandomizeConfig()

    @model_validator(mode="after")
    def _consistent(self) -> FlightEnvConfig:
        lo, hi = self.wind_speed_m_s
        if not 0.0 <= lo <= hi <= 10.0:
            raise ValueError(f"wind_speed_m_s must satisfy 0 <= low <= high <= 10: {[lo, hi]}")
        ratio = self.inner_rate_hz / self.control_rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"inner_rate_hz ({self.inner_rate_hz}) must be a whole multiple of "
                f"control_rate_hz ({self.control_rate_hz})"
            )
        if len(set(self.observation)) != len(self.observation):
            raise ValueError(f"observation lists a group twice: {self.observation}")
        if len(set(self.action_channels)) != len(self.action_channels):
            raise ValueError(f"action_channels lists a channel twice: {self.action_channels}")
        if ("imu" in self.observation) != (self.imu_samples > 0):
            raise ValueError("the imu observation group and imu_samples > 0 go together")
        if self.fidelity == "averaged" and self.imu_samples > 0:
            raise ValueError(
                "imu_samples: the averaged model has no IMU (its body does not vibrate); "
                "use 0 with fidelity 'averaged'"
            )
        if self.fidelity != "averaged" and self.randomize.load_fraction > 0.0:
            raise ValueError("randomize.load_fraction applies to fidelity 'averaged' only")
        return self
