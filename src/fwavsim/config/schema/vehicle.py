"""The vehicle: fuselage, wings, joints, servos, wingbeat and aerodynamic model
(``vehicle`` in an episode, and the vehicle presets)."""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from fwavsim.config.schema.base import MAX_BODY_OFFSET_M, Angle, Offset3, Strict

COEFFICIENT_MODEL_NAMES = Literal[
    "fwavsim", "fwavsim-printed", "dickinson1999", "whitney2010", "wang2004"
]


# Inertia components [kg m^2]: 10 kg (the mass bound) at 3 m is 90 kg m^2.
Inertia = Annotated[float, Field(ge=-100.0, le=100.0, allow_inf_nan=False)]
# Collision half-sizes [m] of a fuselage: a 10 kg vehicle is not 10 m long.
HalfSize = Annotated[float, Field(gt=0.0, le=MAX_BODY_OFFSET_M, allow_inf_nan=False)]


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
        """Mass of the whole vehicle [kg]: the fuselage, both wings and their root links."""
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


def fuselage_lowest_extent_m(fuselage: FuselageConfig) -> float:
    """How far the fuselage reaches below its origin, level: the z half-size (ellipsoid,
    box) or radius + half-length (capsule, along body z)."""
    if fuselage.shape == "capsule":
        return fuselage.size_m[0] + fuselage.size_m[1]
    return fuselage.size_m[2]
