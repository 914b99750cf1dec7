"""The episode (the top-level config of a TOML file) and the sections only it holds:
physics, initial state, logging, termination, randomisation and the ROS 2 bridge; with the
checks that span sections (rates against the physics step, the start against the ground,
the dataset manifest's size)."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, model_validator

from fwavsim.config.schema.base import (
    MAX_THRESHOLD,
    MIN_RATE_HZ,
    Angles3,
    Position3,
    Rate3,
    Strict,
    Velocity3,
    _mib,
    divides,
)
from fwavsim.config.schema.control import (
    ControllerConfig,
    HoverControllerConfig,
    ReferenceConfig,
)
from fwavsim.config.schema.sensors import SensorsConfig
from fwavsim.config.schema.vehicle import VehicleConfig, fuselage_lowest_extent_m
from fwavsim.config.schema.wind import ConstantWindConfig, WindConfig
from fwavsim.config.schema.world import SceneConfig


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


class InitialStateConfig(Strict):
    """Initial state of the fuselage; the wings start on their reference kinematics."""

    position_m: Position3 = (0.0, 0.0, 1.0)
    rpy_deg: Angles3 = Field((0.0, 0.0, 0.0), description="roll, pitch, yaw (extrinsic x-y-z)")
    velocity_m_s: Velocity3 = (0.0, 0.0, 0.0)
    angular_velocity_rad_s: Rate3 = Field((0.0, 0.0, 0.0), description="body frame")
    position_noise_m: float = Field(0.0, ge=0.0, le=10.0, description="std, from the seed")
    attitude_noise_deg: float = Field(0.0, ge=0.0, le=45.0, description="std, from the seed")


class LoggingConfig(Strict):
    """What is written. ``state_rate_hz`` None logs every physics step."""

    state_rate_hz: float | None = Field(2000.0, ge=MIN_RATE_HZ, le=1e6, description="<= physics")
    min_samples_per_wingbeat: int = Field(20, ge=20, le=100000)
    parquet: bool = True
    cycle_averages: bool = True
    control: bool = Field(
        True, description="the control stream: each controller update's reference and command"
    )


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
# file for each stream (state, cycles, control, imu, lidar, camera, mocap) and meta.json,
# scene.json, camera/camera_info.json (17); rounded up.
EPISODE_STREAM_FILES = 18
# Memory per file entry of the dataset manifest (fwavsim.dataset keeps a size and SHA-256
# for every file of every episode in memory and rewrites manifest.json after each episode):
# measured ~440 B as Python dicts and ~140 B of JSON text, rounded up.
MANIFEST_BYTES_PER_ENTRY = 600
# 4 million files (~2.2 GiB of manifest memory): 7000 episodes of the room-sensors preset
# (~565 files each), 400 000 of the default (16).
MAX_MANIFEST_ENTRIES = 4_000_000


def episode_file_count(cfg: EpisodeConfig) -> int:
    """Files an episode writes at most: 5 per LiDAR scan (.bin, .extra.bin, .label,
    .boxes.csv, .poses.bin), per camera frame its rgb, depth, class and instance images and flow (as
    switched on), and the stream files and metadata."""
    files = EPISODE_STREAM_FILES
    lidar, camera = cfg.sensors.lidar, cfg.sensors.camera
    if lidar is not None:
        files += 5 * (math.floor(cfg.duration_s * lidar.rate_hz) + 1)
    if camera is not None:
        per_frame = 1 + camera.depth + 2 * camera.segmentation + camera.optical_flow
        files += per_frame * (math.floor(cfg.duration_s * camera.rate_hz) + 1)
    return files


def manifest_bytes(entries: int) -> int:
    """Estimated memory [bytes] of a dataset manifest of ``entries`` files."""
    return entries * MANIFEST_BYTES_PER_ENTRY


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
    silence_ticks: int = Field(
        10,
        ge=1,
        le=1_000_000,
        description="lockstep: input ticks in a row without a command (each a timeout) "
        "before the bridge says so and applies on_silence; a command node that leaves DDS "
        "counts at once",
    )
    on_silence: Literal["failsafe", "wait", "stop"] = Field(
        "failsafe",
        description="lockstep, once commands stop: failsafe: go on at full speed, the "
        "onboard controller flying (the reference before any command, else the failsafe "
        "hover), until commands come again; wait: keep waiting timeout_s at every tick; "
        "stop: end the episode (termination no_command)",
    )
    wall_limit_s: float | None = Field(
        None,
        gt=0.0,
        le=1e6,
        description="end an episode after this much wall time from its first update "
        "(termination wall_limit) [s]; None: no limit",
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
    controller_input: Literal["true-state", "imu-propagated", "mocap-ekf"] = Field(
        "true-state",
        description="the controller's state: the truth, the IMU-propagated estimate (needs "
        "sensors.imu) or motion capture fused with the IMU in an EKF (needs sensors.imu "
        "and sensors.mocap); fwavsim.control.estimator",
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
        if self.controller_input == "mocap-ekf" and (
            self.sensors.imu is None or self.sensors.mocap is None
        ):
            raise ValueError(
                'controller_input = "mocap-ekf" needs sensors.imu and sensors.mocap '
                "(an IMU and a motion-capture system)"
            )
        if self.sensors.mocap is not None:
            m = self.sensors.mocap
            period = 1.0 / (m.rate_hz * self.sim.dt_s)
            if abs(period - round(period)) > 1e-6 * period:
                raise ValueError(
                    f"sensors.mocap.rate_hz={m.rate_hz} must divide the physics rate "
                    f"1 / sim.dt_s = {1.0 / self.sim.dt_s:g} Hz into whole steps"
                )
            for name, value in (("latency_s", m.latency_s), ("offset_s", m.offset_s)):
                steps = value / self.sim.dt_s
                if abs(steps - round(steps)) > 1e-6:
                    raise ValueError(
                        f"sensors.mocap.{name}={value} must be a whole number of physics "
                        f"steps of sim.dt_s={self.sim.dt_s} s"
                    )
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
