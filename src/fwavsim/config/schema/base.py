"""The shared pieces of the configuration schemas: the physical bounds on what a user
sets, the ranged float types built from them (SI units, angles in degrees), the
:class:`Strict` base model of every section and the helpers their validators share."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

# Physical bounds on the magnitudes a user sets (a start at 1e300 m or a 1e6 m/s gust makes
# the integrator diverge instead of failing at load time).
# Positions in the world: 100 km is far beyond any scene (the largest outdoor area is
# 1 km), and float64 keeps 1e-11 m resolution there.
MAX_POSITION_M = 1e5
# Offsets in the vehicle (mounts, centres of mass, hinges): the largest wing is 2 m long.
MAX_BODY_OFFSET_M = 10.0
# Velocities (initial, wind, gusts, drift) per component: a small flapping-wing vehicle
# flies below 10 m/s and the wind models are specified below 50 m/s; 100 m/s is a
# hurricane's gusts.
MAX_SPEED_M_S = 100.0
# Angular velocity per component: wingbeat-averaged body rates stay below ~50 rad/s;
# 1000 rad/s is twice the default termination rate.
MAX_RATE_RAD_S = 1000.0
# Angles [deg]: one turn either way; yaw references up to ten turns (unwrapped spins).
MAX_ANGLE_DEG = 360.0
MAX_YAW_DEG = 3600.0
# Controller gains: 200x the largest default (attitude_ki = 5000).
MAX_GAIN = 1e6
# Times inside an episode [s] (the longest episode is 3600 s).
MAX_TIME_S = 3600.0
# Termination thresholds: finite, but large enough to mean "off".
MAX_THRESHOLD = 1e12
# Sample rates (controller, logging, sensors) [Hz]: one sample in 1000 s, below which the
# physics steps per sample (up to 1e9 at dt = 1 us) stop being exact in float64 checks.
MIN_RATE_HZ = 1e-3

Position = Annotated[float, Field(ge=-MAX_POSITION_M, le=MAX_POSITION_M, allow_inf_nan=False)]
BodyOffset = Annotated[
    float, Field(ge=-MAX_BODY_OFFSET_M, le=MAX_BODY_OFFSET_M, allow_inf_nan=False)
]
Speed = Annotated[float, Field(ge=-MAX_SPEED_M_S, le=MAX_SPEED_M_S, allow_inf_nan=False)]
Rate = Annotated[float, Field(ge=-MAX_RATE_RAD_S, le=MAX_RATE_RAD_S, allow_inf_nan=False)]
Angle = Annotated[float, Field(ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG, allow_inf_nan=False)]
Yaw = Annotated[float, Field(ge=-MAX_YAW_DEG, le=MAX_YAW_DEG, allow_inf_nan=False)]
Position3 = tuple[Position, Position, Position]
Offset3 = tuple[BodyOffset, BodyOffset, BodyOffset]
Velocity3 = tuple[Speed, Speed, Speed]
Rate3 = tuple[Rate, Rate, Rate]
Angles3 = tuple[Angle, Angle, Angle]
Gain = Annotated[float, Field(ge=0.0, le=MAX_GAIN, allow_inf_nan=False)]
Gains3 = tuple[Gain, Gain, Gain]


class Strict(BaseModel):
    """Base: unknown keys are errors, NaN and infinity are refused in every float field,
    values are immutable after validation."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def divides(base_hz: float, rate_hz: float) -> bool:
    """Whether ``rate_hz`` divides ``base_hz`` into a whole number (>= 1) of ticks; no rate
    is rounded."""
    ratio = base_hz / rate_hz
    return ratio >= 1.0 - 1e-9 and abs(ratio - round(ratio)) <= 1e-6 * ratio


def _mib(n_bytes: float) -> str:
    return f"{n_bytes / 2**20:,.0f} MiB" if n_bytes < 2**30 else f"{n_bytes / 2**30:,.1f} GiB"
