"""Control: the reference the vehicle flies (``reference``: hover, waypoints, a
figure-eight) and the controllers (``controller``: a tagged union on ``type``)."""

from __future__ import annotations

import itertools
import math
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from fwavsim.config.schema.base import (
    MAX_TIME_S,
    MIN_RATE_HZ,
    Angle,
    Gain,
    Gains3,
    Position3,
    Strict,
    Yaw,
)


class Waypoint(Strict):
    """A reference waypoint: the position [m] and yaw [deg] to pass at ``t_s`` [s]."""

    t_s: float = Field(ge=0.0, le=MAX_TIME_S)
    position_m: Position3
    yaw_deg: Yaw = 0.0


# A figure-eight's half-extent [m]: from 1 cm (below it, position noise and the vehicle's
# own size) to 500 m (it fits the largest 1 km outdoor area).
FigureHalfExtent = Annotated[float, Field(ge=0.01, le=500.0, allow_inf_nan=False)]
# Peaks a figure-eight may ask for (ramps included): 10 m/s (a small flapping-wing vehicle
# flies below it), 20 m/s^2 (about 2 g; the hover-pid tilt limit of 35 deg gives 0.7 g
# horizontally) and, with heading "path", 2 pi rad/s of yaw (one turn a second; yaw, by
# split-cycle, is a flapping-wing vehicle's weakest axis).
MAX_FIGURE_SPEED_M_S = 10.0
MAX_FIGURE_ACCELERATION_M_S2 = 20.0
MAX_FIGURE_YAW_RATE_RAD_S = 2.0 * math.pi


class FigureEightConfig(Strict):
    """A Gerono lemniscate ``(a sin p, b sin 2p)`` centred at ``reference.position_m``,
    which is also its start (the crossing point); see docs/control.md."""

    half_extents_m: tuple[FigureHalfExtent, FigureHalfExtent] = Field(
        (1.0, 0.5), description="a along the long axis (two lobes), b across it [m]"
    )
    period_s: float = Field(8.0, ge=1.0, le=MAX_TIME_S, description="one lap [s]")
    axis_yaw_deg: Angle = Field(0.0, description="the long axis's heading from world x")
    tilt_deg: float = Field(
        0.0, ge=-90.0, le=90.0, description="plane tilt about the long axis, +y side up"
    )
    heading: Literal["fixed", "path"] = Field(
        "fixed", description="fixed: reference.yaw_deg; path: tangent + reference.yaw_deg"
    )
    ramp_s: float = Field(
        4.0, ge=0.0, le=MAX_TIME_S, description="smooth start from rest (0: at full speed)"
    )
    laps: int | None = Field(
        None, ge=1, le=100_000, description="then a ramp down to rest at the start; None: no end"
    )

    @model_validator(mode="after")
    def _ramps_apart(self) -> FigureEightConfig:
        if self.laps is not None and self.laps * self.period_s < self.ramp_s:
            raise ValueError(
                f"laps x period_s = {self.laps} x {self.period_s} s is shorter than "
                f"ramp_s={self.ramp_s} s: the ramps up and down would overlap"
            )
        return self

    def peaks(self) -> tuple[float, float, float]:
        """Peak speed [m/s], acceleration [m/s^2] and heading-"path" yaw rate [rad/s] over
        the whole figure, ramps included (the ramp down mirrors the ramp up).

        Sampled from the closed form (``fwavsim.control.reference``; a test keeps them
        equal): tilt and axis yaw rotate the figure, so only ``a``, ``b``, ``period_s``,
        ``ramp_s`` and, for the yaw rate, ``tilt_deg`` matter.
        """
        a, b = self.half_extents_m
        w = 2.0 * math.pi / self.period_s
        # One lap at full rate: phase, its rate and acceleration; then the ramp's.
        p, dp, ddp = [np.linspace(0.0, 2.0 * math.pi, 4001)], [np.full(4001, w)], [np.zeros(4001)]
        if self.ramp_s > 0.0:
            u = np.linspace(0.0, 1.0, 2001)
            p.append(w * self.ramp_s * u**4 * (2.5 - 3 * u + u**2))
            dp.append(w * u**3 * (10 - 15 * u + 6 * u**2))
            with np.errstate(over="ignore"):  # inf for a ramp_s of ~1e-300 s; 0 at the ends
                ddp.append(w * 30 * u**2 * (1 - u) ** 2 / self.ramp_s)
        p, dp, ddp = (np.concatenate(x) for x in (p, dp, ddp))
        t1 = np.array([a * np.cos(p), 2 * b * np.cos(2 * p)])
        t2 = np.array([-a * np.sin(p), -4 * b * np.sin(2 * p)])
        acceleration = np.hypot(*(t2 * dp**2 + t1 * ddp))
        c = math.cos(math.radians(self.tilt_deg))
        tx, ty, dtx, dty = t1[0], c * t1[1], t2[0], c * t2[1]
        yaw_rate = np.abs(dp * (tx * dty - ty * dtx) / (tx**2 + ty**2))
        # The speed peaks at the crossing, where |d position / d phase| does.
        return w * math.hypot(a, 2 * b), float(acceleration.max()), float(yaw_rate.max())

    def depth_m(self) -> float:
        """How far the figure reaches below its centre [m]: ``b |sin tilt|``."""
        return self.half_extents_m[1] * abs(math.sin(math.radians(self.tilt_deg)))


class ReferenceConfig(Strict):
    """Hover at ``position_m``, fly through timed waypoints (minimum-jerk segments), or
    fly a figure-eight centred at ``position_m`` (``figure_eight``)."""

    type: Literal["hover", "waypoints", "figure-eight"] = "hover"
    position_m: Position3 = Field((0.0, 0.0, 1.0), description="hover point, figure centre")
    yaw_deg: Yaw = 0.0
    waypoints: list[Waypoint] = Field(default_factory=list, max_length=10_000)
    figure_eight: FigureEightConfig = FigureEightConfig()

    @model_validator(mode="after")
    def _waypoints_ordered(self) -> ReferenceConfig:
        if self.type == "waypoints":
            if len(self.waypoints) < 1:
                raise ValueError("reference type 'waypoints' needs at least one waypoint")
            times = [w.t_s for w in self.waypoints]
            if any(b <= a for a, b in itertools.pairwise(times)):
                raise ValueError("waypoint t_s must be strictly increasing")
        return self

    @model_validator(mode="after")
    def _figure_flyable(self) -> ReferenceConfig:
        if self.type != "figure-eight":
            return self
        f = self.figure_eight
        speed, acceleration, yaw_rate = f.peaks()
        # "not <=": the inf that a ramp_s of ~1e-300 s gives is refused, as a NaN would be.
        shape = (
            f"figure_eight.half_extents_m={f.half_extents_m}, period_s={f.period_s}, "
            f"ramp_s={f.ramp_s}"
        )
        if not speed <= MAX_FIGURE_SPEED_M_S:
            raise ValueError(
                f"{shape} give a peak speed of {speed:.3g} m/s; at most "
                f"{MAX_FIGURE_SPEED_M_S:g} m/s (a longer period_s or a smaller figure)"
            )
        if not acceleration <= MAX_FIGURE_ACCELERATION_M_S2:
            raise ValueError(
                f"{shape} give a peak acceleration of {acceleration:.3g} m/s^2; at most "
                f"{MAX_FIGURE_ACCELERATION_M_S2:g} m/s^2 (about 2 g; a longer period_s or "
                "ramp_s, or a smaller figure)"
            )
        if f.heading == "path" and not yaw_rate <= MAX_FIGURE_YAW_RATE_RAD_S:
            raise ValueError(
                f"{shape}, tilt_deg={f.tilt_deg} with heading 'path' give a peak yaw rate of "
                f"{yaw_rate:.3g} rad/s; at most {MAX_FIGURE_YAW_RATE_RAD_S:.3g} rad/s (one "
                "turn a second; a longer period_s, a rounder figure or heading 'fixed')"
            )
        return self


class HoverControllerConfig(Strict):
    """Cascaded PID: position -> attitude and thrust -> wingbeat command (see control)."""

    type: Literal["hover-pid"] = "hover-pid"
    rate_hz: float = Field(500.0, ge=MIN_RATE_HZ, le=100000.0)
    position_kp: Gains3 = Field((16.0, 16.0, 25.0), description="world x, y, z [1/s^2]")
    position_kd: Gains3 = Field((7.0, 7.0, 10.0), description="[1/s]")
    position_ki: Gains3 = Field((10.0, 10.0, 10.0), description="[1/s^3]")
    attitude_kp: Gains3 = Field(
        (1000.0, 1000.0, 900.0), description="body roll, pitch, yaw [1/s^2]"
    )
    attitude_kd: Gains3 = Field((50.0, 50.0, 10.0), description="[1/s]")
    attitude_ki: Gains3 = Field((5000.0, 5000.0, 500.0), description="[1/s^3]")
    attitude_reference_hz: float | None = Field(
        25.0,
        gt=0.0,
        le=500.0,
        description="wingbeat frequency the attitude gains are for [Hz]: a slower-flapping "
        "vehicle's attitude bandwidth is scaled down with its frequency (None: as given)",
    )
    max_tilt_deg: float = Field(35.0, gt=0.0, le=80.0)


class PidGsControllerConfig(HoverControllerConfig):
    """The cascaded PID (its gains as ``hover-pid``'s) with trim, allocation and drag
    feed-forward scheduled on the estimated airspeed (``fwavsim.control.pid_gs``): a
    forward-flight trim sweep over ``schedule_speeds_m_s`` and a wind observer."""

    type: Literal["pid-gs"] = "pid-gs"
    schedule_speeds_m_s: list[Annotated[float, Field(ge=0.0, le=20.0)]] = Field(
        default_factory=lambda: [float(i) for i in range(9)],
        min_length=2,
        max_length=41,
        description="trim sweep airspeeds [m/s]: from 0, strictly increasing; trimmed "
        "forwards and backwards",
    )
    trim_tilt_deg: float | None = Field(
        40.0,
        gt=0.0,
        le=85.0,
        description="trim tilt held beyond this [deg], the wing-pitch bias taking the rest "
        "(None: the tilt alone)",
    )
    observer_cutoff_hz: float = Field(
        0.5, gt=0.0, le=10.0, description="wind observer bandwidth [Hz]"
    )
    max_wind_m_s: float = Field(10.0, gt=0.0, le=50.0, description="wind estimate bound [m/s]")
    tilt_margin_deg: float = Field(
        15.0, ge=0.0, le=45.0, description="tilt limit above the scheduled trim tilt [deg]"
    )

    @model_validator(mode="after")
    def _speeds_from_zero_increasing(self) -> PidGsControllerConfig:
        s = self.schedule_speeds_m_s
        if s[0] != 0.0 or any(s[i + 1] <= s[i] for i in range(len(s) - 1)):
            raise ValueError(f"schedule_speeds_m_s must start at 0 and increase strictly: {s}")
        return self


class L1ControllerConfig(PidGsControllerConfig):
    """L1 adaptive augmentation (``fwavsim.control.l1``) of a cascaded PID ``baseline``:
    ``hover-pid`` (its gains as ``hover-pid``'s) or ``pid-gs`` (also its schedule and
    observer fields, which ``hover-pid`` ignores); a predictor on velocity and body rate
    with the baseline's modelled forces, piecewise-constant adaptation at the control
    period, low-passed force and moment compensation."""

    type: Literal["l1"] = "l1"
    baseline: Literal["hover-pid", "pid-gs"] = Field(
        "hover-pid", description="the augmented controller"
    )
    predictor_rate_1_s: float = Field(
        10.0, gt=0.0, le=1000.0, description="a in the predictor's A = -a I [1/s]"
    )
    force_cutoff_hz: float = Field(2.0, gt=0.0, le=100.0, description="force low-pass [Hz]")
    moment_cutoff_hz: float = Field(2.0, gt=0.0, le=100.0, description="moment low-pass [Hz]")
    max_force_fraction: float = Field(
        0.5, gt=0.0, le=2.0, description="compensating force bound, fraction of the weight"
    )
    fade_start_m_s: float = Field(
        1.0,
        ge=0.0,
        le=50.0,
        description="with baseline pid-gs: full compensation below this airspeed [m/s]",
    )
    fade_end_m_s: float = Field(
        2.0,
        gt=0.0,
        le=50.0,
        description="with baseline pid-gs: none above this airspeed [m/s] (linear between)",
    )

    @model_validator(mode="after")
    def _fade_ordered(self) -> L1ControllerConfig:
        if self.fade_end_m_s <= self.fade_start_m_s:
            raise ValueError(
                f"fade_end_m_s={self.fade_end_m_s} must exceed "
                f"fade_start_m_s={self.fade_start_m_s} [m/s]"
            )
        return self


class OpenLoopControllerConfig(Strict):
    """No feedback: the trimmed (or nominal) wingbeat throughout."""

    type: Literal["open-loop"] = "open-loop"
    rate_hz: float = Field(100.0, ge=MIN_RATE_HZ, le=100000.0)
    trim: bool = True


class NmpcControllerConfig(Strict):
    """Nonlinear MPC by real-time iteration on the cycle-averaged model identified from the
    simulator (``fwavsim.control.nmpc``, docs/control.md). Weights act on squared errors in
    SI units (m, m/s, rad, rad/s); inputs are the deviations of amplitude, differential
    amplitude, bias [rad] and differential split-cycle [-] from the trim."""

    type: Literal["nmpc"] = "nmpc"
    rate_hz: float = Field(100.0, ge=100.0, le=1000.0, description="control rate [Hz]")
    horizon_s: float = Field(0.5, ge=0.5, le=5.0, description="prediction horizon [s]")
    steps: int = Field(25, ge=5, le=200, description="shooting intervals over the horizon")
    position_weight: Gains3 = Field((400.0, 400.0, 400.0), description="world x, y, z [1/m^2]")
    velocity_weight: Gains3 = Field((20.0, 20.0, 20.0), description="world [s^2/m^2]")
    attitude_weight: Gains3 = Field((10.0, 10.0, 20.0), description="roll, pitch, yaw [1/rad^2]")
    rate_weight: Gains3 = Field((0.05, 0.05, 0.05), description="body rates [s^2/rad^2]")
    input_weight: tuple[Gain, Gain, Gain, Gain] = Field(
        (1.0, 1.0, 1.0, 10.0), description="amplitude, diff. amplitude, bias, diff. split"
    )
    input_rate_weight: tuple[Gain, Gain, Gain, Gain] = Field(
        (20.0, 20.0, 20.0, 200.0), description="on the change between steps, same order"
    )
    terminal_factor: float = Field(
        10.0, ge=0.0, le=1e4, description="terminal state weight over the stage weight"
    )
    max_bias_fraction: float = Field(
        0.3, gt=0.0, le=0.5, description="|bias| limit over the stroke limit (as hover-pid)"
    )
    max_diff_fraction: float = Field(
        0.5, gt=0.0, le=1.0, description="|diff. amplitude| limit over the trim amplitude"
    )
    max_diff_split: float = Field(0.1, gt=0.0, le=0.3, description="|diff. split-cycle| limit")
    solver: Literal["hpipm", "fatrop", "qrqp"] = Field(
        "hpipm", description="QP solver of each iteration (casadi conic plugin)"
    )
    sqp_iterations: int = Field(
        1, ge=1, le=10, description="SQP iterations per update (1: real-time iteration)"
    )
    scheduled: bool = Field(
        True,
        description="model and trim scheduled on the airspeed of pid-gs's wind observer "
        "(its default schedule); false: the hover trim's",
    )
    disturbance_cutoff_hz: float = Field(
        1.0, ge=0.0, le=20.0, description="disturbance estimate's low-pass [Hz]; 0: none"
    )
    disturbance_moment: bool = Field(
        False, description="estimate a moment disturbance too (else the force alone)"
    )


class CustomControllerConfig(Strict):
    """A controller of your own (``fwavsim.control.custom``): ``factory`` names a function
    ``factory(context) -> Controller``, as ``package.module:function`` (importable in every
    worker) or ``path/to/file.py:function``; ``params`` are handed to it as they are."""

    type: Literal["custom"] = "custom"
    factory: str = Field(
        min_length=3,
        max_length=500,
        pattern=r"^[^:]+:[A-Za-z_][A-Za-z0-9_]*$",
        description="module:function or file.py:function",
    )
    rate_hz: float = Field(500.0, ge=MIN_RATE_HZ, le=100000.0)
    trim: bool = Field(True, description="solve the hover trim and hand it to the factory")
    params: dict[str, float | int | bool | str] = Field(
        default_factory=dict, max_length=100, description="passed to the factory"
    )


class PpoControllerConfig(Strict):
    """A policy trained by ``fwavsim train ppo`` (``fwavsim.control.ppo``): its file
    (``policy.npz`` in the training directory) or, with ``policy`` None, the one shipped
    in the package. It runs at the rate it was trained with (its inner rate, which
    ``rate_hz`` must equal), with the baseline it was trained on (``pid-gs`` or none)."""

    type: Literal["ppo"] = "ppo"
    policy: str | None = Field(
        None, min_length=1, max_length=1000, description="policy .npz (None: the shipped one)"
    )
    rate_hz: float = Field(
        500.0, ge=MIN_RATE_HZ, le=100000.0, description="inner rate [Hz]: the policy's own"
    )


ControllerConfig = Annotated[
    HoverControllerConfig
    | L1ControllerConfig
    | NmpcControllerConfig
    | OpenLoopControllerConfig
    | PidGsControllerConfig
    | PpoControllerConfig
    | CustomControllerConfig,
    Field(discriminator="type"),
]
