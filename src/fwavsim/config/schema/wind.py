"""The wind fields (``wind``): a tagged union on ``type`` of the constant mean wind,
fractal, Dryden and von Karman turbulence, gusts and sums of fields."""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from fwavsim.config.schema.base import (
    MAX_POSITION_M,
    MAX_SPEED_M_S,
    MAX_TIME_S,
    Angle,
    Strict,
    Velocity3,
)

WindSpeed = Annotated[float, Field(ge=0.0, le=50.0, allow_inf_nan=False)]


class MeanWindFields(Strict):
    """The mean wind: ``velocity_m_s``, or a horizontal ``speed_m_s`` blowing towards
    ``direction_deg`` (from +x, counter-clockwise), or a speed drawn per episode from
    ``speed_range_m_s`` (the seed paper uses 0-5 m/s) with a direction drawn from
    ``direction_range_deg``. Random draws come from the episode's wind stream. With
    ``onset_s`` the mean rises from zero (the turbulence is there from the start)."""

    velocity_m_s: Velocity3 | None = None
    speed_m_s: float | None = Field(None, ge=0.0, le=50.0)
    direction_deg: Angle = 0.0
    speed_range_m_s: tuple[WindSpeed, WindSpeed] | None = None
    direction_range_deg: tuple[Angle, Angle] | None = None
    onset_s: float = Field(
        0.0,
        ge=0.0,
        le=MAX_TIME_S,
        description="the mean wind rises from zero over this time [s] (half-cosine); 0: on "
        "from the start",
    )

    @model_validator(mode="after")
    def _one_mean(self) -> MeanWindFields:
        given = [
            self.velocity_m_s is not None,
            self.speed_m_s is not None,
            self.speed_range_m_s is not None,
        ]
        if sum(given) > 1:
            raise ValueError("give one of velocity_m_s, speed_m_s, speed_range_m_s")
        if self.speed_range_m_s is not None and not (
            self.speed_range_m_s[0] <= self.speed_range_m_s[1] <= 50.0
        ):
            raise ValueError("speed_range_m_s must be (low, high) with low <= high <= 50")
        if self.direction_range_deg is not None and not (
            self.direction_range_deg[0] <= self.direction_range_deg[1]
        ):
            raise ValueError("direction_range_deg must be (low, high) with low <= high")
        return self

    def mean_velocity(self, rng: np.random.Generator) -> np.ndarray:
        """The mean wind [m/s] of an episode (``rng`` is used only for the ranges)."""
        if self.velocity_m_s is not None:
            return np.asarray(self.velocity_m_s, dtype=float)
        speed = self.speed_m_s if self.speed_m_s is not None else 0.0
        if self.speed_range_m_s is not None:
            speed = float(rng.uniform(*self.speed_range_m_s))
        direction = self.direction_deg
        if self.direction_range_deg is not None:
            direction = float(rng.uniform(*self.direction_range_deg))
        a = math.radians(direction)
        return np.array([speed * math.cos(a), speed * math.sin(a), 0.0])


class ConstantWindConfig(MeanWindFields):
    """The mean wind alone, the same everywhere and always."""

    type: Literal["constant"] = "constant"


class FractalWindConfig(MeanWindFields):
    """Mean wind plus fractal gradient-noise turbulence (``fwavsim.wind.noise``)."""

    type: Literal["fractal"] = "fractal"
    sigma_m_s: float | None = Field(None, ge=0.0, le=20.0, description="per component")
    intensity: float | None = Field(None, ge=0.0, le=2.0, description="sigma / mean speed")
    largest_scale_m: float = Field(4.0, gt=0.0, le=1e4)
    octaves: int = Field(6, ge=1, le=16)
    lacunarity: float = Field(2.0, gt=1.0, le=8.0)
    hurst: float = Field(1.0 / 3.0, gt=0.0, le=2.0, description="gain = lacunarity^-H")
    drift_m_s: Velocity3 | None = Field(None, description="pattern velocity; None = mean wind")
    divergence_free: bool = False

    @model_validator(mode="after")
    def _one_intensity(self) -> FractalWindConfig:
        if (self.sigma_m_s is None) == (self.intensity is None):
            raise ValueError("give exactly one of sigma_m_s and intensity")
        return self


# MIL-F-8785C scale lengths reach 533 m (1750 ft); intensities as the fractal field's.
ScaleLength = Annotated[float, Field(gt=0.0, le=1e4, allow_inf_nan=False)]
Sigma = Annotated[float, Field(ge=0.0, le=20.0, allow_inf_nan=False)]


class DrydenWindConfig(MeanWindFields):
    """Mean wind plus Dryden or von Karman turbulence, MIL-F-8785C low-altitude rules
    (``fwavsim.wind.dryden``): scales from ``altitude_m`` (None: the initial altitude)
    and ``wind20_m_s`` (None: the mean speed), or given directly."""

    type: Literal["dryden", "von_karman"] = "dryden"
    altitude_m: float | None = Field(None, ge=0.0, le=304.8, description="<= 1000 ft")
    wind20_m_s: float | None = Field(None, ge=0.0, le=50.0)
    length_m: tuple[ScaleLength, ScaleLength, ScaleLength] | None = Field(
        None, description="turbulence scale lengths u, v, w [m]"
    )
    sigma_m_s: tuple[Sigma, Sigma, Sigma] | None = Field(
        None, description="turbulence intensities u, v, w [m/s]"
    )
    airspeed_m_s: float | None = Field(
        None,
        ge=0.0,
        le=100.0,
        description="airspeed for Taylor's hypothesis; None: the mean wind speed (hovering)",
    )
    v_floor_m_s: float = Field(1.0, gt=0.0, le=50.0, description="airspeed floor (hover)")

    @model_validator(mode="after")
    def _both_or_neither(self) -> DrydenWindConfig:
        if (self.length_m is None) != (self.sigma_m_s is None):
            raise ValueError("give both length_m and sigma_m_s, or neither (MIL-F-8785C rules)")
        return self


Direction = Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]


class GustConfig(Strict):
    """A 1-cos gust: duration, or length swept at ``sweep_speed_m_s``."""

    start_s: float = Field(ge=0.0, le=MAX_TIME_S)
    amplitude_m_s: float = Field(ge=-MAX_SPEED_M_S, le=MAX_SPEED_M_S)
    # At least a physics step (1 us) long: shorter, its phase t / duration overflows.
    duration_s: float | None = Field(None, ge=1e-6, le=MAX_TIME_S)
    length_m: float | None = Field(None, ge=1e-6, le=MAX_POSITION_M)
    sweep_speed_m_s: float | None = Field(None, ge=1e-3, le=MAX_SPEED_M_S)
    direction: tuple[Direction, Direction, Direction] = (1.0, 0.0, 0.0)

    @model_validator(mode="after")
    def _duration_or_length(self) -> GustConfig:
        by_length = self.length_m is not None and self.sweep_speed_m_s is not None
        if (self.duration_s is not None) == by_length:
            raise ValueError("give duration_s, or length_m with sweep_speed_m_s")
        if math.hypot(*self.direction) < 1e-3:
            raise ValueError(
                f"direction={self.direction}: a vector (components in [-1, 1]) of length "
                ">= 1e-3 (it is normalised)"
            )
        return self


class GustWindConfig(Strict):
    """A sequence of 1-cos gusts and no mean wind; gusts that overlap add."""

    type: Literal["gusts"] = "gusts"
    gusts: list[GustConfig] = Field(min_length=1, max_length=1000)


class SumWindConfig(Strict):
    """The sum of several fields (each with its own random stream)."""

    type: Literal["sum"] = "sum"
    fields: list[WindConfig] = Field(min_length=1, max_length=16)


WindConfig = Annotated[
    ConstantWindConfig | FractalWindConfig | DrydenWindConfig | GustWindConfig | SumWindConfig,
    Field(discriminator="type"),
]
SumWindConfig.model_rebuild()
