"""Typed configuration schemas (pydantic). SI units; angles in degrees where the field
name says ``_deg``. Every field has a range; bad values are refused at load time with the
field's path and the allowed range (see :mod:`fwavsim.config.loader`)."""

from __future__ import annotations

import itertools
import math
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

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
COEFFICIENT_MODEL_NAMES = Literal[
    "fwavsim", "fwavsim-printed", "dickinson1999", "whitney2010", "wang2004"
]


# Inertia components [kg m^2]: 10 kg (the mass bound) at 3 m is 90 kg m^2.
Inertia = Annotated[float, Field(ge=-100.0, le=100.0, allow_inf_nan=False)]
# Collision half-sizes [m] of a fuselage: a 10 kg vehicle is not 10 m long.
HalfSize = Annotated[float, Field(gt=0.0, le=MAX_BODY_OFFSET_M, allow_inf_nan=False)]


class Strict(BaseModel):
    """Base: unknown keys are errors, NaN and infinity are refused in every float field,
    values are immutable after validation."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class FuselageConfig(Strict):
    """The fuselage: a rigid body carrying everything but the wings."""

    mass_kg: float = Field(gt=0.0, le=10.0, description="mass without the wings [kg]")
    inertia_kgm2: tuple[Inertia, Inertia, Inertia, Inertia, Inertia, Inertia] = Field(
        description="inertia about the centre of mass, body axes: Ixx, Iyy, Izz, Ixy, Ixz, Iyz"
    )
    com_m: Offset3 = Field((0.0, 0.0, 0.0), description="centre of mass in the body frame [m]")
    shape: Literal["ellipsoid", "box", "capsule"] = "ellipsoid"
    size_m: tuple[HalfSize, HalfSize, HalfSize] = Field(
        description="collision shape half-sizes along body x, y, z [m] (capsule: radius, "
        "half-length, unused)"
    )
    frontal_area_m2: float = Field(gt=0.0, le=1.0, description="effective frontal area [m^2]")
    drag_coefficient: float = Field(ge=0.0, le=5.0, description="bluff-body drag coefficient")

    @model_validator(mode="after")
    def _inertia_positive_definite(self) -> FuselageConfig:
        ixx, iyy, izz, ixy, ixz, iyz = self.inertia_kgm2
        tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        eig = np.linalg.eigvalsh(tensor)
        if eig.min() <= 0.0 or not np.all(np.isfinite(eig)):
            raise ValueError(f"inertia_kgm2 must be positive definite, eigenvalues {eig}")
        if max(eig) > (sum(eig) - max(eig)) * (1.0 + 1e-9):
            raise ValueError("inertia_kgm2 violates the triangle inequality of principal moments")
        return self


class WingConfig(Strict):
    """One wing (the left; the right is its mirror image in the body x-z plane)."""

    length_m: float = Field(gt=0.0, le=2.0, description="wing length R from the base [m]")
    mean_chord_m: float = Field(gt=0.0, le=1.0, description="mean chord S/R [m]")
    planform: Literal["rectangular", "elliptic", "beta"] = "rectangular"
    r1_hat: float | None = Field(None, gt=0.0, lt=1.0, description="Ellington r1_hat (beta)")
    r2_hat: float | None = Field(None, gt=0.0, lt=1.0, description="Ellington r2_hat (beta)")
    mass_kg: float = Field(gt=0.0, le=1.0, description="wing mass [kg]")
    root_position_m: Offset3 = Field(
        description="left wing base (hinge point) in the body frame [m]"
    )
    pitch_axis_chord_fraction: float = Field(
        0.25, ge=0.0, le=1.0, description="pitch axis from the leading edge, fraction of chord"
    )
    cp_chord_fraction: float | None = Field(
        None,
        ge=0.0,
        le=1.0,
        description="where the circulatory (translational and rotational) forces act, from "
        "the leading edge, fraction of chord; None: mid-chord with the impulse added mass "
        "(whose Munk couple moves the resultant forward, docs/aerodynamics.md), else 0.25",
    )
    thickness_m: float = Field(0.0005, gt=0.0, le=0.05, description="visual thickness [m]")
    root_link_mass_kg: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="mass [kg] of the wing's root link (e.g. a leading-edge spar and its "
        "mount), a body that moves with stroke and elevation but not with pitch; 0: none",
    )
    root_link_com_m: Offset3 = Field(
        (0.0, 0.0, 0.0), description="its centre of mass from the hinge, body axes [m] (left)"
    )
    root_link_inertia_kgm2: tuple[Inertia, Inertia, Inertia, Inertia, Inertia, Inertia] = Field(
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        description="its inertia about its centre of mass, body axes (left wing): Ixx, Iyy, "
        "Izz, Ixy, Ixz, Iyz [kg m^2]",
    )

    @model_validator(mode="after")
    def _planform_parameters(self) -> WingConfig:
        if self.planform == "beta":
            if self.r1_hat is None or self.r2_hat is None:
                raise ValueError("planform 'beta' needs r1_hat and r2_hat")
            if not self.r1_hat < self.r2_hat < math.sqrt(self.r1_hat):
                raise ValueError(
                    "beta planform needs r1_hat < r2_hat < sqrt(r1_hat), got "
                    f"r1_hat={self.r1_hat}, r2_hat={self.r2_hat}"
                )
        if self.root_position_m[1] < 0.0:
            raise ValueError("root_position_m is the left wing's: its y must be >= 0")
        if self.root_link_mass_kg > 0.0:
            ixx, iyy, izz, ixy, ixz, iyz = self.root_link_inertia_kgm2
            tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
            eig = np.linalg.eigvalsh(tensor)
            if eig.min() <= 0.0 or max(eig) > (sum(eig) - max(eig)) * (1.0 + 1e-9):
                raise ValueError(
                    f"root_link_mass_kg={self.root_link_mass_kg} > 0 needs a "
                    "root_link_inertia_kgm2 that is positive definite and satisfies the "
                    f"triangle inequality (principal moments {eig})"
                )
        return self


class JointsConfig(Strict):
    """Joint limits of the stroke, elevation and pitch hinges [deg], and how the pitch
    hinge moves.

    ``pitch = "driven"``: a servo drives it along the wingbeat's pitch waveform.
    ``pitch = "passive"``: no servo; a torsional spring (``pitch_stiffness_nm_per_rad``
    about ``pitch_rest_deg``) and a damper, the wing pitching under its aerodynamic,
    added-mass and inertial loads, against stops at ``pitch_stops_deg`` (lower, upper;
    default +-``pitch_limit_deg``; asymmetric stops allowed) whose contact relaxes with
    ``pitch_stop_time_constant_s`` (MuJoCo's limit ``solref``). Stroke and elevation stay
    driven.
    """

    stroke_limit_deg: float = Field(gt=0.0, le=180.0)
    elevation_limit_deg: float = Field(gt=0.0, le=90.0)
    pitch_limit_deg: float = Field(gt=0.0, le=180.0)
    pitch: Literal["driven", "passive"] = "driven"
    pitch_stiffness_nm_per_rad: float = Field(
        0.0, ge=0.0, le=10.0, description="passive: torsional spring [N m/rad] (0: free hinge)"
    )
    pitch_damping_nms_per_rad: float = Field(
        0.0, ge=0.0, le=1.0, description="passive: torsional damper [N m s/rad]"
    )
    pitch_rest_deg: float = Field(0.0, ge=-90.0, le=90.0, description="passive: spring rest")
    pitch_stops_deg: tuple[Angle, Angle] | None = Field(
        None, description="passive: (lower, upper) stop angles [deg]; None: +-pitch_limit_deg"
    )
    pitch_stop_time_constant_s: float = Field(
        5e-4, gt=0.0, le=0.1, description="passive: stop contact time constant [s], >= 2 dt"
    )

    @model_validator(mode="after")
    def _passive_pitch(self) -> JointsConfig:
        passive_only = {
            "pitch_stiffness_nm_per_rad": 0.0,
            "pitch_damping_nms_per_rad": 0.0,
            "pitch_rest_deg": 0.0,
            "pitch_stops_deg": None,
        }
        if self.pitch == "driven":
            given = [k for k, v in passive_only.items() if getattr(self, k) != v]
            if given:
                raise ValueError(f"{', '.join(given)}: only for pitch = 'passive'")
            return self
        lo, hi = self.pitch_stops
        if not -self.pitch_limit_deg <= lo < hi <= self.pitch_limit_deg:
            raise ValueError(
                f"pitch_stops_deg=({lo}, {hi}): need -pitch_limit_deg <= lower < upper <= "
                f"pitch_limit_deg ({self.pitch_limit_deg})"
            )
        if not lo <= self.pitch_rest_deg <= hi:
            raise ValueError(f"pitch_rest_deg={self.pitch_rest_deg} must lie within the stops")
        return self

    def check_stop_time_constant(self, dt_s: float, dt_name: str) -> None:
        """ValueError if a passive joint's stops relax faster than MuJoCo allows at the
        physics step ``dt_s`` [s] (called ``dt_name`` in the message): 2 steps."""
        tc = self.pitch_stop_time_constant_s
        if self.pitch == "passive" and tc < 2.0 * dt_s:
            raise ValueError(
                f"vehicle.joints.pitch_stop_time_constant_s={tc} must be >= 2 {dt_name} "
                f"({2.0 * dt_s:g} s): MuJoCo would raise it to that"
            )

    @property
    def pitch_stops(self) -> tuple[float, float]:
        """(lower, upper) pitch range [deg]: the stops, or +-pitch_limit_deg."""
        if self.pitch_stops_deg is not None:
            return self.pitch_stops_deg
        return (-self.pitch_limit_deg, self.pitch_limit_deg)


class ServoConfig(Strict):
    """Joint servos (PD with rate feed-forward) that drive the wings to the reference.

    Gains follow from the natural frequency and damping ratio with each joint's own
    inertia: ``kp = I w^2``, ``kd = 2 zeta I w``.
    """

    natural_frequency_hz: float = Field(300.0, gt=0.0, le=5000.0)
    damping_ratio: float = Field(1.0, gt=0.0, le=10.0)
    max_torque_nm: float | None = Field(
        None, gt=0.0, le=100.0, allow_inf_nan=False, description="torque limit, None = none"
    )


class WingbeatConfig(Strict):
    """The nominal wingbeat and its limits (see :mod:`fwavsim.vehicle.kinematics`)."""

    frequency_hz: float = Field(gt=0.0, le=500.0)
    min_frequency_hz: float = Field(gt=0.0, le=500.0)
    max_frequency_hz: float = Field(gt=0.0, le=500.0)
    stroke_amplitude_deg: float = Field(gt=0.0, le=180.0)
    stroke_bias_deg: float = Field(0.0, ge=-180.0, le=180.0)
    split_cycle: float = Field(
        0.5, ge=0.3, le=0.7, description="downstroke fraction of the period (smooth warp)"
    )
    stroke_waveform: Literal["sinusoid", "triangle"] = "sinusoid"
    stroke_shape: float = Field(0.0, ge=0.0, le=0.99, description="triangle K (0 = sinusoid)")
    pitch_amplitude_deg: float = Field(ge=0.0, le=90.0)
    pitch_shape: float = Field(1.0, ge=0.0, le=20.0, description="tanh shape C (0 = sinusoid)")
    rotation_phase_deg: float = Field(0.0, ge=-90.0, le=90.0, description=">0: advanced")
    elevation_amplitude_deg: float = Field(0.0, ge=0.0, le=45.0)
    elevation_phase_deg: Angle = 0.0
    elevation_harmonic: int = Field(2, ge=1, le=2, description="1 or 2 per wingbeat")
    command_time_constant_s: float = Field(0.005, gt=0.0, le=1.0)

    @model_validator(mode="after")
    def _frequency_band(self) -> WingbeatConfig:
        if not self.min_frequency_hz <= self.frequency_hz <= self.max_frequency_hz:
            raise ValueError(
                "need min_frequency_hz <= frequency_hz <= max_frequency_hz, got "
                f"{self.min_frequency_hz} <= {self.frequency_hz} <= {self.max_frequency_hz}"
            )
        return self


class AeroConfig(Strict):
    """Aerodynamic model of the wings (see :mod:`fwavsim.aero.blade_element`)."""

    enabled: bool = Field(True, description="wing aerodynamics on (body drag: body_drag)")
    model: COEFFICIENT_MODEL_NAMES = "fwavsim"
    cl_max: float = Field(1.8, ge=0.0, le=5.0, description="fwavsim models only")
    cd_min: float = Field(0.4, ge=0.0, le=5.0, description="fwavsim models only")
    cd_max: float = Field(3.4, ge=0.0, le=10.0, description="fwavsim models only")
    mode: Literal["blade-element", "single-element"] = "blade-element"
    n_strips: int = Field(12, ge=1, le=500, description="see docs/aerodynamics.md")
    rotational: bool = True
    rotational_coefficient: float | None = Field(
        None, ge=0.0, le=10.0, description="None = thin-airfoil pi (0.75 - x0)"
    )
    added_mass: bool = True
    added_mass_model: Literal["impulse", "normal-only"] = Field(
        "impulse",
        description="impulse: minus the rate of change of the fluid impulse (zero cycle "
        "mean); normal-only: the earlier normal-acceleration form (docs/aerodynamics.md)",
    )
    body_drag: bool = True

    @model_validator(mode="after")
    def _drag_order(self) -> AeroConfig:
        if self.cd_max < self.cd_min:
            raise ValueError(f"need cd_min <= cd_max, got {self.cd_min} > {self.cd_max}")
        return self


class VehicleConfig(Strict):
    """A flapping-wing vehicle: fuselage, two mirror-image wings, joints, servos, wingbeat."""

    name: str = Field(min_length=1, max_length=100)
    description: str = Field("", max_length=10_000)
    fuselage: FuselageConfig
    wing: WingConfig
    joints: JointsConfig
    servo: ServoConfig = ServoConfig()
    wingbeat: WingbeatConfig
    aero: AeroConfig = AeroConfig()
    sources: dict[str, str] = Field(
        default_factory=dict, description="parameter -> where its value comes from"
    )

    @property
    def cp_chord_fraction(self) -> float:
        """Where the circulatory forces act (``wing.cp_chord_fraction``, resolved): an
        empirical centre of pressure (0.25) already holds the steady Munk couple, which the
        impulse added mass adds itself, so with it they act at mid-chord."""
        if self.wing.cp_chord_fraction is not None:
            return self.wing.cp_chord_fraction
        impulse = self.aero.added_mass and self.aero.added_mass_model == "impulse"
        return 0.5 if impulse else 0.25

    @property
    def total_mass_kg(self) -> float:
        return self.fuselage.mass_kg + 2.0 * (self.wing.mass_kg + self.wing.root_link_mass_kg)

    @model_validator(mode="after")
    def _wingbeat_in_limits(self) -> VehicleConfig:
        wb, j = self.wingbeat, self.joints
        if wb.stroke_amplitude_deg + abs(wb.stroke_bias_deg) > j.stroke_limit_deg:
            raise ValueError(
                "wingbeat.stroke_amplitude_deg + |stroke_bias_deg| must be <= "
                f"joints.stroke_limit_deg ({j.stroke_limit_deg})"
            )
        if j.pitch == "driven" and wb.pitch_amplitude_deg > j.pitch_limit_deg:
            raise ValueError(
                f"wingbeat.pitch_amplitude_deg must be <= joints.pitch_limit_deg "
                f"({j.pitch_limit_deg})"
            )
        if wb.elevation_amplitude_deg > j.elevation_limit_deg:
            raise ValueError(
                "wingbeat.elevation_amplitude_deg must be <= joints.elevation_limit_deg "
                f"({j.elevation_limit_deg})"
            )
        return self


class SimConfig(Strict):
    """Physics settings. ``dt_s`` must resolve the wingbeat (checked against the vehicle)."""

    dt_s: float = Field(1e-4, gt=0.0, le=0.01, description="physics step [s], whole microseconds")
    air_density_kg_m3: float = Field(1.225, gt=0.0, le=10.0)
    gravity_m_s2: float = Field(9.81, ge=0.0, le=100.0)
    min_steps_per_wingbeat: int = Field(100, ge=20, le=100000)
    wind_sampling: Literal["auto", "strips", "centre_of_pressure", "span_quadratic"] = Field(
        "auto",
        description="wind at every blade element, once per wing (its CP), or at each wing's "
        "first strip, CP and last strip, quadratic in between; auto: span_quadratic for a "
        "fractal field whose smallest scale is >= 1.5 wing lengths, else strips (docs/wind.md)",
    )

    @model_validator(mode="after")
    def _whole_microseconds(self) -> SimConfig:
        us = self.dt_s * 1e6
        if us < 1.0 - 1e-9 or abs(us - round(us)) > 1e-6:
            raise ValueError(
                f"sim.dt_s={self.dt_s} must be a whole number of microseconds (>= 1e-6 s), "
                "so that t_us timestamps are exact"
            )
        return self


# A room or outdoor area [m]: its objects (at most 200 of a kind) are placed in it.
RoomSize = Annotated[float, Field(gt=0.0, le=1000.0, allow_inf_nan=False)]
FurnitureKind = Literal["table", "chair", "shelf", "sofa", "cabinet"]
ObstacleKind = Literal["pillar", "box", "pole", "lamp"]


TextureFamily = Literal["noise", "stripes", "checker", "wood"]
TileSize = Annotated[float, Field(ge=0.01, le=100.0)]
Fraction = Annotated[float, Field(ge=0.0, le=1.0)]


def _ordered(name: str, pair) -> None:
    if pair[0] > pair[1]:
        raise ValueError(f"{name}={list(pair)}: must be (low, high) with low <= high")


class AppearanceConfig(Strict):
    """Appearance randomisation of the scene (``fwavsim.world.appearance``): procedural
    textures of ``families`` in colours within each class's range (``flat_fraction`` of
    the objects keep a flat colour, drawn in their class's range), lights, the camera's
    exposure and distractor objects of class ``other``; each range is (low, high), drawn
    per scene from the appearance stream (``seed``; None: the scene's own). Recorded in
    ``scene.json``."""

    families: tuple[TextureFamily, ...] = Field(
        ("noise", "stripes", "checker", "wood"),
        min_length=1,
        description="texture families drawn from",
    )
    flat_fraction: float = Field(0.2, ge=0.0, le=1.0, description="objects without texture")
    texture_px: int = Field(128, ge=8, le=1024, description="texture tile edge [px]")
    tile_m: tuple[TileSize, TileSize] = Field(
        (0.2, 1.5),
        description="edge of one texture tile on the ground [m] (objects: one tile per face)",
    )
    lights: tuple[Annotated[int, Field(ge=1, le=8)], Annotated[int, Field(ge=1, le=8)]] = Field(
        (2, 5), description="number of lights"
    )
    light_intensity: tuple[Fraction, Fraction] = Field((0.5, 1.0), description="diffuse, 0-1")
    light_temperature_k: tuple[
        Annotated[float, Field(ge=1500.0, le=15000.0)],
        Annotated[float, Field(ge=1500.0, le=15000.0)],
    ] = Field((2700.0, 6500.0), description="colour temperature [K]")
    ambient: tuple[Fraction, Fraction] = Field((0.1, 0.35), description="ambient light, 0-1")
    exposure_ev: tuple[
        Annotated[float, Field(ge=-4.0, le=4.0)], Annotated[float, Field(ge=-4.0, le=4.0)]
    ] = Field(
        (-1.0, 1.0),
        description="camera exposure offset [EV]: the auto-exposure "
        "target (or the fixed exposure) times 2**ev",
    )
    distractors: tuple[Annotated[int, Field(ge=0, le=100)], Annotated[int, Field(ge=0, le=100)]] = (
        Field((0, 6), description="clutter objects on the floor")
    )
    posters: tuple[Annotated[int, Field(ge=0, le=50)], Annotated[int, Field(ge=0, le=50)]] = Field(
        (0, 4), description="posters on the walls (rooms)"
    )
    seed: int | None = Field(None, ge=0, lt=2**63, description="None: from the scene's seed")

    @model_validator(mode="after")
    def _ranges(self) -> AppearanceConfig:
        for name in (
            "tile_m",
            "lights",
            "light_intensity",
            "light_temperature_k",
            "ambient",
            "exposure_ev",
            "distractors",
            "posters",
        ):
            _ordered(name, getattr(self, name))
        if len(set(self.families)) != len(self.families):
            raise ValueError(f"families={list(self.families)}: each at most once")
        return self


class SceneConfig(Strict):
    """The world around the vehicle (``fwavsim.world``): the ground alone (``empty``), a
    furnished ``room`` or an ``outdoor`` area, generated from ``seed`` (None: the
    episode's scene stream) around the initial position; no object comes within
    ``keep_out_m`` (horizontally) of it or of any reference waypoint."""

    type: Literal["empty", "room", "outdoor"] = "empty"
    ground: bool = True
    ground_height_m: float = Field(0.0, ge=-1e4, le=1e4, description="|z| <= 10 km")
    seed: int | None = Field(None, ge=0, lt=2**63, description="None: from the episode seed")
    seed_per_episode: bool = Field(
        False, description="episode i of a run takes scene seed ``seed + i`` (needs seed)"
    )
    room_size_m: tuple[RoomSize, RoomSize, RoomSize] = Field(
        (8.0, 6.0, 3.0), description="room (or outdoor area) x, y, height [m]"
    )
    wall_thickness_m: float = Field(0.15, gt=0.0, le=1.0)
    doorways: int = Field(2, ge=0, le=4)
    furniture: dict[FurnitureKind, Annotated[int, Field(ge=0, le=50)]] = Field(
        default_factory=lambda: {"table": 2, "chair": 4, "shelf": 2, "sofa": 1, "cabinet": 1}
    )
    obstacles: dict[ObstacleKind, Annotated[int, Field(ge=0, le=50)]] = Field(
        default_factory=lambda: {"pillar": 1, "box": 3, "pole": 1, "lamp": 2}
    )
    dynamic_objects: int = Field(3, ge=0, le=20, description="walking people, carts, swings")
    trees: int = Field(12, ge=0, le=200, description="outdoor")
    buildings: int = Field(3, ge=0, le=50, description="outdoor")
    posts: int = Field(6, ge=0, le=200, description="outdoor")
    keep_out_m: float = Field(0.6, ge=0.1, le=10.0, description="free radius around spawn")
    appearance: AppearanceConfig | None = Field(
        None, description="appearance randomisation; None: flat class colours, one light"
    )

    @model_validator(mode="after")
    def _room_fits(self) -> SceneConfig:
        if self.seed_per_episode and self.seed is None:
            raise ValueError("seed_per_episode needs seed")
        if self.appearance is not None and self.type == "empty":
            raise ValueError("appearance needs a room or an outdoor scene (type)")
        if self.type == "room" and min(self.room_size_m[:2]) < 2 * self.keep_out_m + 0.5:
            raise ValueError(
                f"room_size_m={self.room_size_m}: x and y must be >= 2 keep_out_m + 0.5 m"
            )
        return self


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


class InitialStateConfig(Strict):
    """Initial state of the fuselage; the wings start on their reference kinematics."""

    position_m: Position3 = (0.0, 0.0, 1.0)
    rpy_deg: Angles3 = Field((0.0, 0.0, 0.0), description="roll, pitch, yaw (extrinsic x-y-z)")
    velocity_m_s: Velocity3 = (0.0, 0.0, 0.0)
    angular_velocity_rad_s: Rate3 = Field((0.0, 0.0, 0.0), description="body frame")
    position_noise_m: float = Field(0.0, ge=0.0, le=10.0, description="std, from the seed")
    attitude_noise_deg: float = Field(0.0, ge=0.0, le=45.0, description="std, from the seed")


class Waypoint(Strict):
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
    attitude_weight: Gains3 = Field((2.0, 2.0, 20.0), description="roll, pitch, yaw [1/rad^2]")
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


class LoggingConfig(Strict):
    """What is written. ``state_rate_hz`` None logs every physics step."""

    state_rate_hz: float | None = Field(2000.0, ge=MIN_RATE_HZ, le=1e6, description="<= physics")
    min_samples_per_wingbeat: int = Field(20, ge=20, le=100000)
    parquet: bool = True
    cycle_averages: bool = True
    control: bool = Field(
        True, description="the control stream: each controller update's reference and command"
    )


IMU_PRESET_NAMES = Literal["ideal", "paper", "adis16448", "bmi088", "icm-42688-p"]


class ImuConfig(Strict):
    """A MEMS IMU on the fuselage (``fwavsim.sensors.imu``): a noise ``preset`` and
    optional overrides of its parameters (None: the preset's value)."""

    rate_hz: float = Field(
        1000.0, ge=MIN_RATE_HZ, le=1e5, description="output rate, divides physics"
    )
    offset_s: float = Field(0.0, ge=0.0, le=10.0, description="first sample after it, whole steps")
    filter: Literal["average", "none"] = Field(
        "average", description="mean over the output period (anti-alias) or point sampling"
    )
    position_m: Offset3 | None = Field(None, description="in the fuselage frame; None: its CoM")
    rpy_deg: Angles3 = Field((0.0, 0.0, 0.0), description="mount orientation in the fuselage frame")
    preset: IMU_PRESET_NAMES = "adis16448"
    gyro_noise_density: float | None = Field(None, ge=0.0, le=1.0, description="rad/s/sqrt(Hz)")
    gyro_random_walk: float | None = Field(None, ge=0.0, le=1.0, description="rad/s^2/sqrt(Hz)")
    accel_noise_density: float | None = Field(None, ge=0.0, le=10.0, description="m/s^2/sqrt(Hz)")
    accel_random_walk: float | None = Field(None, ge=0.0, le=10.0, description="m/s^3/sqrt(Hz)")
    gyro_sigma: float | None = Field(None, ge=0.0, le=10.0, description="rad/s per sample")
    accel_sigma: float | None = Field(None, ge=0.0, le=100.0, description="m/s^2 per sample")
    gyro_turn_on_bias: float | None = Field(None, ge=0.0, le=1.0, description="std, rad/s")
    accel_turn_on_bias: float | None = Field(None, ge=0.0, le=10.0, description="std, m/s^2")
    scale_factor_std: float | None = Field(None, ge=0.0, le=0.1, description="fraction")
    misalignment_std_deg: float | None = Field(None, ge=0.0, le=10.0)
    vibration_gain: float | None = Field(
        None,
        ge=0.0,
        le=100.0,
        description="extra accel noise per sample [m/s^2] per m/s of turbulence sigma",
    )


LIDAR_PRESET_NAMES = Literal["vlp-16", "os1-64", "os-128", "livox-avia", "user"]
# The pattern sizes of fwavsim.sensors.lidar.LIDAR_PRESETS (which imports MuJoCo; a test
# keeps the two equal), for the load-time size check.
LIDAR_PRESET_SIZES: dict[str, dict[str, int]] = {
    "vlp-16": {"channels": 16, "columns": 1800},
    "os1-64": {"channels": 64, "columns": 1024},
    "os-128": {"channels": 128, "columns": 2048},
    "livox-avia": {"points_per_s": 240_000},
}
# Working memory per ray of a scan (fwavsim.sensors.lidar): the pattern (direction 24 B,
# time offset 8, ring 8), the cast (world direction 24, range 8, geom id 4, normal 24,
# noise 8, keep 1, points 16, extra 16, label 4), the scan's concatenation and its file
# bytes (2 x 36) and the box lookup (8): ~225 B, rounded up for temporaries.
LIDAR_BYTES_PER_RAY = 256
# 2^22 rays per scan (~1 GiB of working memory): 16x an OS-128 at 2048 columns (262 144),
# 17x a Livox Avia integrated for a whole second (240 000 points at 1 Hz).
MAX_LIDAR_RAYS = 2**22
Elevation = Annotated[float, Field(ge=-90.0, le=90.0, allow_inf_nan=False)]


def lidar_rays_per_scan(lidar: LidarConfig) -> int:
    """Rays cast per scan: channels x columns (spinning), points_per_s / rate_hz (rosette,
    as ``fwavsim.pipeline.make_lidar`` rounds it), or the user pattern's length."""
    preset = LIDAR_PRESET_SIZES.get(lidar.preset, {})

    def pick(name: str) -> int:
        value = getattr(lidar, name)
        return value if value is not None else preset[name]

    if lidar.preset == "user":
        return len(lidar.azimuth_deg or ())
    if lidar.preset == "livox-avia":
        return int(pick("points_per_s") / lidar.rate_hz)
    return pick("channels") * pick("columns")


def lidar_scan_bytes(rays: int) -> int:
    """Estimated working memory [bytes] of a scan of ``rays`` rays."""
    return rays * LIDAR_BYTES_PER_RAY


def _mib(n_bytes: float) -> str:
    return f"{n_bytes / 2**20:,.0f} MiB" if n_bytes < 2**30 else f"{n_bytes / 2**30:,.1f} GiB"


class LidarReturnConfig(Strict):
    """Return-rate model (``fwavsim.sensors.lidar``): each ray is kept with probability
    ``p0 exp(-k_turbulence sigma_turb - k_rate |omega| - k_aoa max(0, |alpha| - alpha0))``."""

    enabled: bool = False
    p0: float = Field(1.0, gt=0.0, le=1.0)
    k_turbulence: float = Field(0.0, ge=0.0, le=100.0, description="1/(m/s)")
    k_rate: float = Field(0.0, ge=0.0, le=100.0, description="1/(rad/s)")
    k_aoa: float = Field(0.0, ge=0.0, le=100.0, description="1/rad")
    aoa_threshold_deg: float = Field(20.0, ge=0.0, le=180.0)


class LidarConfig(Strict):
    """A LiDAR on the fuselage (``fwavsim.sensors.lidar``): a ``preset`` pattern and range
    model, each value overridable (None: the preset's)."""

    preset: LIDAR_PRESET_NAMES = "vlp-16"
    rate_hz: float = Field(10.0, ge=MIN_RATE_HZ, le=1000.0, description="scans per second")
    offset_s: float = Field(0.0, ge=0.0, le=10.0)
    mode: Literal["instantaneous", "sweep"] = "instantaneous"
    sweep_slice_s: float = Field(1e-3, gt=0.0, le=1.0, description="sweep time resolution")
    channels: int | None = Field(None, ge=1, le=512)
    vertical_fov_deg: tuple[Elevation, Elevation] | None = None
    columns: int | None = Field(None, ge=1, le=100000, description="azimuths per scan")
    rosette_fov_deg: float | None = Field(None, gt=0.0, le=180.0)
    points_per_s: int | None = Field(None, ge=1, le=10_000_000)
    azimuth_deg: list[Angle] | None = Field(
        None, max_length=MAX_LIDAR_RAYS, description="user pattern"
    )
    elevation_deg: list[Elevation] | None = Field(
        None, max_length=MAX_LIDAR_RAYS, description="user pattern"
    )
    time_offset_s: list[Annotated[float, Field(ge=0.0, le=1.0)]] | None = Field(
        None, max_length=MAX_LIDAR_RAYS, description="user pattern, each < 1 / rate_hz"
    )
    min_range_m: float = Field(0.1, ge=0.0, le=100.0)
    max_range_m: float | None = Field(None, gt=0.0, le=1000.0)
    range_noise_m: float | None = Field(None, ge=0.0, le=1.0, description="std")
    position_m: Offset3 = Field((0.0, 0.0, 0.02), description="mount in the fuselage frame")
    rpy_deg: Angles3 = (0.0, 0.0, 0.0)
    returns: LidarReturnConfig = LidarReturnConfig()

    @model_validator(mode="after")
    def _pattern(self) -> LidarConfig:
        fov = self.vertical_fov_deg
        if fov is not None and not (-90.0 <= fov[0] <= fov[1] <= 90.0):
            raise ValueError(f"vertical_fov_deg={fov}: need -90 <= low <= high <= 90")
        if self.preset == "user":
            az, el = self.azimuth_deg, self.elevation_deg
            if not az or el is None or len(az) != len(el):
                raise ValueError(
                    "preset 'user' needs azimuth_deg and elevation_deg of equal length"
                )
            if any(not -90.0 <= e <= 90.0 for e in el):
                raise ValueError("elevation_deg values must be in [-90, 90]")
            if self.time_offset_s is not None and len(self.time_offset_s) != len(az):
                raise ValueError("time_offset_s must have one value per ray")
        if self.time_offset_s is not None and any(
            not 0.0 <= t < 1.0 / self.rate_hz for t in self.time_offset_s
        ):
            raise ValueError("time_offset_s values must lie in [0, 1 / rate_hz)")
        if self.max_range_m is not None and self.max_range_m <= self.min_range_m:
            raise ValueError("max_range_m must exceed min_range_m")
        rays = lidar_rays_per_scan(self)
        if rays < 1:
            raise ValueError(
                f"points_per_s / rate_hz = {rays} rays per scan: need at least one "
                f"(points_per_s >= rate_hz = {self.rate_hz})"
            )
        if rays > MAX_LIDAR_RAYS:
            raise ValueError(
                f"{rays:,} rays per scan (channels x columns, points_per_s / rate_hz or the "
                f"user pattern's length) would need ~{_mib(lidar_scan_bytes(rays))} of memory "
                f"per scan ({LIDAR_BYTES_PER_RAY} B per ray); at most {MAX_LIDAR_RAYS:,} rays "
                f"(~{_mib(lidar_scan_bytes(MAX_LIDAR_RAYS))})"
            )
        return self


CAMERA_PRESET_NAMES = Literal["ov7251", "ov5647", "imx219", "custom"]
# Working memory per pixel of a frame (fwavsim.sensors.camera and .render): the float32
# radiance sums (12 B) and their mean (12), the shot and read noise (24), the rendered
# band and its flipped copy (6), the 8-bit output (3), depth (float32 4, float64
# conversion 8, copies 8, millimetres 8 + 2), segmentation (int64 colour 24, ids 8 + 4,
# instance and class 16 + 3), optical flow (float64 2 x 8 + grids 48): ~210 B, rounded
# up. Memory does not grow with the sub-frames (they accumulate into the sums); the
# rendering work does: every sub-frame renders the whole image once.
CAMERA_BYTES_PER_PIXEL = 256
# Pixels rendered per frame (width x height x max_subframes): 32 sub-frames of the largest
# image (1280 x 720), 7x the IMX219 preset at 8 sub-frames (820 x 616 x 8 = 4.0 M); a
# software renderer (llvmpipe) takes tens of ms per megapixel.
MAX_CAMERA_SUBFRAME_PIXELS = 1280 * 720 * 32


def camera_frame_bytes(width: int, height: int) -> int:
    """Estimated working memory [bytes] of one ``width`` x ``height`` frame."""
    return width * height * CAMERA_BYTES_PER_PIXEL


def camera_subframe_pixels(width: int, height: int, max_subframes: int) -> int:
    """Pixels rendered for one frame at most: the image once per sub-frame."""
    return width * height * max_subframes


CAMERA_PRESETS: dict[str, dict] = {
    # Small-FWAV cameras; readout times marked "estimated" come from the frame rate limit.
    "ov7251": {
        "width": 640,
        "height": 480,
        "hfov_deg": 86.0,
        "max_rate_hz": 120.0,
        "readout_s": 0.0,
        "bands": 1,
        "source": "OmniVision OV7251 global-shutter VGA, 120 fps (datasheet); FOV of a "
        "typical M12 lens",
    },
    "ov5647": {
        "width": 640,
        "height": 480,
        "hfov_deg": 62.0,
        "max_rate_hz": 90.0,
        "readout_s": 0.010,
        "bands": 24,
        "source": "OmniVision OV5647 rolling shutter, VGA 90 fps, 53.5 x 41.4 deg "
        "... 62 deg module lens; readout estimated from 90 fps",
    },
    "imx219": {
        "width": 820,
        "height": 616,
        "hfov_deg": 77.0,
        "max_rate_hz": 60.0,
        "readout_s": 0.016,
        "bands": 32,
        "source": "Sony IMX219 binned 2x2, rolling shutter, 60 fps (RPi v2 "
        "module: 62.2 deg; 77 deg lens variant); readout estimated from 60 fps",
    },
}


class CameraConfig(Strict):
    """A camera on the fuselage (``fwavsim.sensors.camera``): a ``preset`` (resolution,
    FOV, rate limit, readout) with overrides (None: the preset's)."""

    preset: CAMERA_PRESET_NAMES = "ov7251"
    rate_hz: float = Field(30.0, ge=MIN_RATE_HZ, le=1000.0, description="frames per second")
    offset_s: float = Field(0.0, ge=0.0, le=10.0)
    width: int | None = Field(None, ge=1, le=1280)
    height: int | None = Field(None, ge=1, le=720)
    hfov_deg: float | None = Field(None, gt=0.0, lt=180.0, description="horizontal FOV")
    readout_s: float | None = Field(None, ge=0.0, le=1.0, description="0: global shutter")
    bands: int | None = Field(None, ge=1, le=720, description="rolling-shutter bands")
    exposure_s: float = Field(0.005, gt=0.0, le=1.0, description="initial / fixed")
    gain: float = Field(1.0, ge=1.0, le=64.0)
    auto_exposure: bool = True
    ae_target: float = Field(0.18, gt=0.0, lt=1.0, description="mean linear brightness")
    ae_rate: float = Field(0.5, gt=0.0, le=1.0, description="log-error fraction per frame")
    min_exposure_s: float = Field(1e-5, gt=0.0, le=1.0)
    max_exposure_s: float = Field(0.02, gt=0.0, le=1.0)
    max_gain: float = Field(16.0, ge=1.0, le=64.0)
    noise: bool = True
    full_well_e: float = Field(10000.0, gt=0.0, le=1e6)
    read_noise_e: float = Field(5.0, ge=0.0, le=1000.0)
    bits: int = Field(10, ge=8, le=16)
    blur: Literal["subframes", "kernel", "off"] = "subframes"
    max_subframes: int = Field(8, ge=1, le=256)
    vibration_std_m: float = Field(1e-4, ge=0.0, le=0.01, description="per frame, per axis")
    depth: bool = True
    segmentation: bool = True
    depth_format: Literal["png16", "float32"] = "png16"
    optical_flow: bool = Field(False, description="ground-truth flow, static scene [px/s]")
    position_m: Offset3 = Field((0.03, 0.0, 0.0), description="mount in the fuselage frame")
    rpy_deg: Angles3 = Field((0.0, 0.0, 0.0), description="0: looking along body +x")
    backend: Literal["auto", "egl", "osmesa"] = "auto"
    msaa_samples: int = Field(0, ge=0, le=16, description="costly on llvmpipe")
    shadows: bool = Field(False, description="costly on llvmpipe")


class SensorsConfig(Strict):
    """The sensors of an episode, each on its own clock (rate and offset)."""

    imu: ImuConfig | None = None
    lidar: LidarConfig | None = None
    camera: CameraConfig | None = None

    @model_validator(mode="after")
    def _camera_timing(self) -> SensorsConfig:
        c = self.camera
        if c is None:
            return self
        preset = CAMERA_PRESETS.get(c.preset, {})
        period = 1.0 / c.rate_hz
        max_rate = preset.get("max_rate_hz")
        if max_rate is not None and c.rate_hz > max_rate:
            raise ValueError(f"camera.rate_hz={c.rate_hz} above the {c.preset}'s {max_rate} Hz")
        readout = c.readout_s if c.readout_s is not None else preset.get("readout_s", 0.0)
        if readout >= period:
            raise ValueError(
                f"camera.readout_s={readout} must be shorter than the frame "
                f"period 1 / camera.rate_hz = {period:g} s"
            )
        if c.exposure_s + readout >= period:
            raise ValueError(
                f"camera.exposure_s={c.exposure_s} plus readout {readout} s must "
                f"be shorter than the frame period 1 / camera.rate_hz = "
                f"{period:g} s"
            )
        if c.min_exposure_s > c.max_exposure_s:
            raise ValueError("camera.min_exposure_s must not exceed max_exposure_s")
        if c.preset == "custom" and (c.width is None or c.height is None or c.hfov_deg is None):
            raise ValueError("camera preset 'custom' needs width, height and hfov_deg")
        bands = c.bands if c.bands is not None else preset.get("bands", 1)
        height = c.height if c.height is not None else preset.get("height")
        if height is not None and bands > height:
            raise ValueError(
                f"camera.bands={bands} must not exceed the image height {height} "
                "(a band is at least one row)"
            )
        width = c.width if c.width is not None else preset.get("width")
        if width is not None and height is not None:
            pixels = camera_subframe_pixels(width, height, c.max_subframes)
            if c.blur == "subframes" and pixels > MAX_CAMERA_SUBFRAME_PIXELS:
                raise ValueError(
                    f"camera.width x height x max_subframes = {width} x {height} x "
                    f"{c.max_subframes} = {pixels:,} pixels rendered per frame; at most "
                    f"{MAX_CAMERA_SUBFRAME_PIXELS:,} (the frame itself needs "
                    f"~{_mib(camera_frame_bytes(width, height))} of memory, "
                    f"{CAMERA_BYTES_PER_PIXEL} B per pixel; each sub-frame renders it again)"
                )
        return self


class TerminationConfig(Strict):
    """When an episode ends early (besides its duration)."""

    on_ground_contact: bool = True
    max_tilt_deg: float = Field(90.0, gt=0.0, le=180.0)
    # Thresholds, not states: a huge one switches its check off (finite, |.| <= 1e12).
    min_altitude_m: float = Field(-1.0, ge=-MAX_THRESHOLD, le=MAX_THRESHOLD)
    max_altitude_m: float = Field(100.0, ge=-MAX_THRESHOLD, le=MAX_THRESHOLD)
    max_speed_m_s: float = Field(50.0, gt=0.0, le=MAX_THRESHOLD)
    max_angular_rate_rad_s: float = Field(500.0, gt=0.0, le=MAX_THRESHOLD)

    @model_validator(mode="after")
    def _altitude_window(self) -> TerminationConfig:
        if not self.min_altitude_m < self.max_altitude_m:
            raise ValueError(
                f"need min_altitude_m < max_altitude_m, got {self.min_altitude_m} >= "
                f"{self.max_altitude_m}"
            )
        return self


Frequency = Annotated[float, Field(gt=0.0, le=500.0, allow_inf_nan=False)]


class RandomizeConfig(Strict):
    """Per-episode domain randomisation beyond the wind's ``speed_range_m_s`` /
    ``direction_range_deg`` and the initial-state noise: each episode draws from its own
    stream of the episode seed, and records what it drew (``meta.json`` parameters)."""

    wingbeat_frequency_hz: tuple[Frequency, Frequency] | None = Field(
        None, description="nominal wingbeat frequency range (the seed paper: 10-30 Hz)"
    )

    @model_validator(mode="after")
    def _ordered(self) -> RandomizeConfig:
        f = self.wingbeat_frequency_hz
        if f is not None and f[0] > f[1]:
            raise ValueError(f"wingbeat_frequency_hz={f}: need low <= high")
        return self


# Files of an episode besides its sensors' per-scan / per-frame files: a CSV and a Parquet
# file for each stream (state, cycles, control, imu, lidar, camera) and meta.json,
# scene.json, camera/camera_info.json (15); rounded up.
EPISODE_STREAM_FILES = 16
# Memory per file entry of the dataset manifest (fwavsim.dataset keeps a size and SHA-256
# for every file of every episode in memory and rewrites manifest.json after each episode):
# measured ~440 B as Python dicts and ~140 B of JSON text, rounded up.
MANIFEST_BYTES_PER_ENTRY = 600
# 4 million files (~2.2 GiB of manifest memory): 8000 episodes of the room-sensors preset
# (~500 files each), 400 000 of the default (16).
MAX_MANIFEST_ENTRIES = 4_000_000


def episode_file_count(cfg: EpisodeConfig) -> int:
    """Files an episode writes at most: 4 per LiDAR scan (.bin, .extra.bin, .label,
    .boxes.csv), per camera frame its rgb, depth, class and instance images and flow (as
    switched on), and the stream files and metadata."""
    files = EPISODE_STREAM_FILES
    lidar, camera = cfg.sensors.lidar, cfg.sensors.camera
    if lidar is not None:
        files += 4 * (math.floor(cfg.duration_s * lidar.rate_hz) + 1)
    if camera is not None:
        per_frame = 1 + camera.depth + 2 * camera.segmentation + camera.optical_flow
        files += per_frame * (math.floor(cfg.duration_s * camera.rate_hz) + 1)
    return files


def manifest_bytes(entries: int) -> int:
    """Estimated memory [bytes] of a dataset manifest of ``entries`` files."""
    return entries * MANIFEST_BYTES_PER_ENTRY


def divides(base_hz: float, rate_hz: float) -> bool:
    """Whether ``rate_hz`` divides ``base_hz`` into a whole number (>= 1) of ticks; no rate
    is rounded."""
    ratio = base_hz / rate_hz
    return ratio >= 1.0 - 1e-9 and abs(ratio - round(ratio)) <= 1e-6 * ratio


def fuselage_lowest_extent_m(fuselage: FuselageConfig) -> float:
    """How far the fuselage reaches below its origin, level: the z half-size (ellipsoid,
    box) or radius + half-length (capsule, along body z)."""
    if fuselage.shape == "capsule":
        return fuselage.size_m[0] + fuselage.size_m[1]
    return fuselage.size_m[2]


class BridgeConfig(Strict):
    """The live ROS 2 bridge (``fwavsim bridge``; docs/ros2.md): how simulated time runs,
    which commands come in, and the lockstep failsafe. ``fwavsim run`` ignores it; the bag
    export takes ``start_epoch_s`` and ``ground_truth_rate_hz`` from it."""

    mode: Literal["paced", "fast", "lockstep"] = Field(
        "paced",
        description="paced: sim time follows the wall clock (x real_time_factor); fast: as "
        "fast as it runs; lockstep: each input tick waits for the external command",
    )
    real_time_factor: float = Field(1.0, gt=0.0, le=100.0, description="paced: sim s per wall s")
    domain_id: int = Field(0, ge=0, le=232, description="DDS domain (ROS_DOMAIN_ID)")
    loopback: bool = Field(
        False, description="DDS on 127.0.0.1 only, no multicast (tests; one machine)"
    )
    start_epoch_s: float = Field(
        1_767_225_600.0,
        ge=0.0,
        le=2.1e9,
        description="message stamp of sim time 0 [s since 1970]; default 2026-01-01 "
        "(a ROS stamp's seconds are int32: at most 2.1e9, 2036)",
    )
    input: Literal["none", "wingbeat", "setpoint"] = Field(
        "none",
        description="what an external node commands: nothing (the onboard controller flies "
        "the reference), the wingbeat, or the onboard controller's setpoint",
    )
    input_rate_hz: float | None = Field(
        None,
        ge=1.0,
        le=1000.0,
        description="input ticks (lockstep waits at each) [Hz]; None: the controller's rate; "
        "divides it",
    )
    timeout_s: float = Field(
        0.5, gt=0.0, le=60.0, description="lockstep: wall time to wait for a tick's command"
    )
    hold_s: float = Field(
        0.05,
        ge=0.0,
        le=10.0,
        description="sim time the last command is held without a new one, then the onboard "
        "hover controller takes over where the vehicle is",
    )
    latency_s: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="injected command latency [s of sim time]: a command applies this long "
        "after its stamp",
    )
    ground_truth_rate_hz: float | None = Field(
        None,
        ge=1.0,
        le=1e6,
        description="rate of /tf, odometry, wind and wrenches [Hz]; None: every state row; "
        "divides logging.state_rate_hz",
    )
    discovery_s: float = Field(
        1.0,
        ge=0.0,
        le=60.0,
        description="wall time to wait after creating the topics, for DDS discovery",
    )
    foxglove_port: int | None = Field(
        None,
        ge=0,
        le=65535,
        description="also serve the topics to Foxglove on ws://localhost:PORT (0: any free "
        "port); None: off",
    )


class EpisodeConfig(Strict):
    """One episode: a vehicle in a scene, with wind, a controller and a reference."""

    # A single safe path component (runs/<name>): no slash, no leading dot ("." and ".."
    # included), at most 100 characters.
    name: str = Field(
        "episode",
        min_length=1,
        max_length=100,
        pattern=r"^[A-Za-z0-9_-][A-Za-z0-9_.-]*$",
        description="run directory name: letters, digits, _ . -, not starting with a dot",
    )
    seed: int = Field(0, ge=0, lt=2**63)
    episodes: int = Field(1, ge=1, le=100000, description="episodes to run, seeds derived")
    duration_s: float = Field(gt=0.0, le=3600.0)
    vehicle: VehicleConfig
    sim: SimConfig = SimConfig()
    scene: SceneConfig = SceneConfig()
    wind: WindConfig = ConstantWindConfig()
    initial: InitialStateConfig = InitialStateConfig()
    reference: ReferenceConfig = ReferenceConfig()
    controller: ControllerConfig = HoverControllerConfig()
    controller_input: Literal["true-state", "imu-propagated"] = Field(
        "true-state",
        description="the controller's state: the truth or the IMU-propagated estimate "
        "(fwavsim.control.estimator; needs sensors.imu)",
    )
    logging: LoggingConfig = LoggingConfig()
    sensors: SensorsConfig = SensorsConfig()
    randomize: RandomizeConfig = RandomizeConfig()
    termination: TerminationConfig = TerminationConfig()
    bridge: BridgeConfig = BridgeConfig()

    @model_validator(mode="after")
    def _bridge_rates(self) -> EpisodeConfig:
        b = self.bridge
        for field, rate, of, base in (
            (
                "bridge.input_rate_hz",
                b.input_rate_hz,
                "controller.rate_hz",
                self.controller.rate_hz,
            ),
            (
                "bridge.ground_truth_rate_hz",
                b.ground_truth_rate_hz,
                "logging.state_rate_hz",
                self.logging.state_rate_hz or 1.0 / self.sim.dt_s,
            ),
        ):
            if rate is not None and not divides(base, rate):
                raise ValueError(
                    f"{field}={rate} must divide {of} ({base:g} Hz) into a whole number of ticks"
                )
        return self

    @model_validator(mode="after")
    def _start_and_sizes(self) -> EpisodeConfig:
        z = self.initial.position_m[2]
        term = self.termination
        if not term.min_altitude_m <= z <= term.max_altitude_m:
            raise ValueError(
                f"initial.position_m z={z} lies outside the termination altitude window "
                f"[termination.min_altitude_m, termination.max_altitude_m] = "
                f"[{term.min_altitude_m}, {term.max_altitude_m}]: the episode would end at t=0"
            )
        if self.scene.ground:
            floor = self.scene.ground_height_m + fuselage_lowest_extent_m(self.vehicle.fuselage)
            where = (
                f"the ground (scene.ground_height_m={self.scene.ground_height_m} + the "
                f"fuselage's lowest extent, vehicle.fuselage.size_m: {floor:g} m)"
            )
            if z < floor:
                raise ValueError(f"initial.position_m z={z} is below {where}")
            ref = self.reference
            targets = (
                [("reference.position_m", ref.position_m)]
                if ref.type != "waypoints"
                else [
                    (f"reference.waypoints.{i}.position_m", w.position_m)
                    for i, w in enumerate(ref.waypoints)
                ]
            )
            for field, position in targets:
                if position[2] < floor:
                    raise ValueError(f"{field} z={position[2]} is below {where}")
            f = ref.figure_eight
            lowest = ref.position_m[2] - f.depth_m()
            if ref.type == "figure-eight" and lowest < floor:
                raise ValueError(
                    f"the figure-eight's lowest point z={lowest:g} (reference.position_m "
                    f"z={ref.position_m[2]} - reference.figure_eight.half_extents_m b="
                    f"{f.half_extents_m[1]} x |sin tilt_deg={f.tilt_deg}|) is below {where}"
                )
        files = episode_file_count(self)
        entries = self.episodes * files
        if entries > MAX_MANIFEST_ENTRIES:
            raise ValueError(
                f"episodes x files per episode = {self.episodes} x {files:,} = {entries:,} "
                f"dataset manifest entries (files from duration_s, sensors.lidar.rate_hz, "
                f"sensors.camera.rate_hz and its images) would need "
                f"~{_mib(manifest_bytes(entries))} of memory ({MANIFEST_BYTES_PER_ENTRY} B "
                f"each); at most {MAX_MANIFEST_ENTRIES:,} (fewer episodes or a shorter "
                "duration_s)"
            )
        return self

    @model_validator(mode="after")
    def _estimate_needs_imu(self) -> EpisodeConfig:
        if self.controller_input == "imu-propagated" and self.sensors.imu is None:
            raise ValueError('controller_input = "imu-propagated" needs sensors.imu (an IMU)')
        return self

    @model_validator(mode="after")
    def _rates_resolve_wingbeat(self) -> EpisodeConfig:
        wb = self.vehicle.wingbeat
        f_range = self.randomize.wingbeat_frequency_hz
        if f_range is not None and not (
            wb.min_frequency_hz <= f_range[0] and f_range[1] <= wb.max_frequency_hz
        ):
            raise ValueError(
                f"randomize.wingbeat_frequency_hz={f_range} must lie within the vehicle's "
                f"[{wb.min_frequency_hz}, {wb.max_frequency_hz}] Hz"
            )
        f_max = self.vehicle.wingbeat.max_frequency_hz
        dt = self.sim.dt_s
        steps = 1.0 / (f_max * dt)
        if steps < self.sim.min_steps_per_wingbeat:
            raise ValueError(
                f"sim.dt_s={dt} gives {steps:.1f} steps per wingbeat at "
                f"vehicle.wingbeat.max_frequency_hz={f_max}; need >= "
                f"{self.sim.min_steps_per_wingbeat} (sim.min_steps_per_wingbeat) "
                f"(dt_s <= {1.0 / (f_max * self.sim.min_steps_per_wingbeat):.3g})"
            )
        self.vehicle.joints.check_stop_time_constant(dt, "sim.dt_s")
        imu = self.sensors.imu
        for field, rate in (
            ("logging.state_rate_hz", self.logging.state_rate_hz),
            ("controller.rate_hz", self.controller.rate_hz),
            ("sensors.imu.rate_hz", imu.rate_hz if imu is not None else None),
            ("sensors.lidar.rate_hz", self.sensors.lidar.rate_hz if self.sensors.lidar else None),
            (
                "sensors.camera.rate_hz",
                self.sensors.camera.rate_hz if self.sensors.camera else None,
            ),
        ):
            if rate is not None and not divides(1.0 / dt, rate):
                raise ValueError(
                    f"{field}={rate} must divide the physics rate {1.0 / dt:g} Hz into a whole "
                    f"number of steps (at most {1.0 / dt:g} Hz; e.g. {0.1 / dt:g}, "
                    f"{0.01 / dt:g} Hz); no rate is rounded"
                )
        lidar = self.sensors.lidar
        if lidar is not None:
            slice_steps = lidar.sweep_slice_s / dt
            if lidar.mode == "sweep" and (
                slice_steps < 1.0 - 1e-9 or abs(slice_steps - round(slice_steps)) > 1e-6
            ):
                raise ValueError(
                    f"sensors.lidar.sweep_slice_s={lidar.sweep_slice_s} must be a whole number "
                    f"(>= 1) of physics steps of {dt} s"
                )
            if lidar.mode == "sweep" and round(1.0 / (lidar.rate_hz * dt)) % round(slice_steps):
                raise ValueError(
                    f"sensors.lidar.sweep_slice_s={lidar.sweep_slice_s} must divide the scan "
                    f"period 1 / rate_hz = {1.0 / lidar.rate_hz} s"
                )
            steps = lidar.offset_s / dt
            if abs(steps - round(steps)) > 1e-6:
                raise ValueError(
                    f"sensors.lidar.offset_s={lidar.offset_s} must be a whole number of "
                    f"physics steps of {dt} s"
                )
        if imu is not None:
            steps = imu.offset_s / dt
            if abs(steps - round(steps)) > 1e-6:
                raise ValueError(
                    f"sensors.imu.offset_s={imu.offset_s} must be a whole number of physics "
                    f"steps of {dt} s"
                )
        rate = self.logging.state_rate_hz
        if rate is not None and rate < self.logging.min_samples_per_wingbeat * f_max:
            raise ValueError(
                f"logging.state_rate_hz={rate} gives fewer than "
                f"logging.min_samples_per_wingbeat={self.logging.min_samples_per_wingbeat} "
                f"samples per wingbeat at vehicle.wingbeat.max_frequency_hz={f_max} Hz "
                "(would alias the wingbeat); need >= "
                f"{self.logging.min_samples_per_wingbeat * f_max:g} Hz or None (physics rate)"
            )
        return self


# ------------------------------------------------------------------ RL environments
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
    action scaling) stays nominal: it is the model error the policy must tolerate."""

    mass_fraction: float = Field(0.0, ge=0.0, le=0.3, description="fuselage mass")
    inertia_fraction: float = Field(0.0, ge=0.0, le=0.5, description="fuselage inertia")
    wingbeat_frequency_fraction: float = Field(
        0.0, ge=0.0, le=0.2, description="the wings' frequency over the commanded one"
    )
    servo_bandwidth_fraction: float = Field(
        0.0, ge=0.0, le=0.5, description="the wing servos' bandwidth"
    )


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
        return self
