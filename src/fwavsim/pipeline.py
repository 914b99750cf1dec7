"""Wiring: from an :class:`~fwavsim.config.EpisodeConfig` to built components, episodes run
and written. This module imports every layer (like the CLI); the layers below it do not
import each other upward."""

from __future__ import annotations

import copy
import json
import math
import platform
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import mujoco
import numba
import numpy as np

import fwavsim
from fwavsim._json import dumps as strict_json
from fwavsim._json import finite_or_null
from fwavsim.config.schema import (
    CAMERA_PRESETS,
    CustomControllerConfig,
    EpisodeConfig,
    HoverControllerConfig,
    L1ControllerConfig,
    NmpcControllerConfig,
    OpenLoopControllerConfig,
    PidGsControllerConfig,
    PpoControllerConfig,
)
from fwavsim.control.custom import ControllerContext, custom_controller
from fwavsim.control.estimator import ImuPropagator, MocapEkf
from fwavsim.control.hover import HoverPID, OpenLoop
from fwavsim.control.l1 import L1Augmented
from fwavsim.control.pid_gs import build_pid_gs
from fwavsim.control.ppo import PolicyInterface, PpoController, load_policy
from fwavsim.control.reference import FigureEightReference, HoverReference, WaypointReference
from fwavsim.io.outlock import locked_output
from fwavsim.io.sinks import EpisodeDirectorySink
from fwavsim.sensors.base import SensorClock
from fwavsim.sensors.camera import CameraModel, CameraSensor
from fwavsim.sensors.imu import ImuSensor, imu_noise, imu_noise_summary
from fwavsim.sensors.lidar import (
    LIDAR_PRESETS,
    LidarPattern,
    LidarSensor,
    ReturnModel,
    rosette_pattern,
    spinning_pattern,
    unit_vectors,
)
from fwavsim.sensors.mocap import MocapSensor
from fwavsim.sim.episode import EpisodeSummary, run_episode
from fwavsim.sim.seeding import component_rng, episode_seed_sequence
from fwavsim.sim.simulator import Simulator
from fwavsim.sim.trim import TrimResult, trim
from fwavsim.vehicle.builder import build_vehicle
from fwavsim.wind.base import ConstantWind, mean_wind
from fwavsim.wind.dryden import DrydenWind, TurbulenceScales, low_altitude_scales
from fwavsim.wind.fractal import FractalNoiseWind
from fwavsim.wind.gust import Gust, GustWind, MeanOnset, SumWind
from fwavsim.world.scene import Scene, generate_scene

# The appearance seed of scenes whose appearance config gives none.
APPEARANCE_STREAM = 0x61707065  # "appe"


@dataclass
class EpisodeSetup:
    sim: Simulator
    controller: object
    reference: object
    trim: TrimResult | None
    sensors: list = field(default_factory=list)
    parameters: dict = field(default_factory=dict)  # what this episode drew
    estimator: ImuPropagator | None = None  # the controller's state (None: the truth)


def randomized(cfg: EpisodeConfig, root) -> tuple[EpisodeConfig, dict]:
    """``cfg`` with this episode's draws of ``cfg.randomize`` applied (its own stream
    ``randomize`` of the episode seed), and the draws."""
    r = cfg.randomize
    drawn: dict = {}
    if r.wingbeat_frequency_hz is not None:
        rng = component_rng(root, "randomize")
        f = float(rng.uniform(*r.wingbeat_frequency_hz))
        wingbeat = cfg.vehicle.wingbeat.model_copy(update={"frequency_hz": f})
        vehicle = cfg.vehicle.model_copy(update={"wingbeat": wingbeat})
        cfg = cfg.model_copy(update={"vehicle": vehicle})
        drawn["wingbeat_frequency_hz"] = f
    return cfg, drawn


def make_reference(cfg: EpisodeConfig):
    """The reference trajectory of ``cfg.reference``."""
    ref = cfg.reference
    if ref.type == "waypoints":
        return WaypointReference(
            [(w.t_s, np.asarray(w.position_m), math.radians(w.yaw_deg)) for w in ref.waypoints]
        )
    if ref.type == "figure-eight":
        f = ref.figure_eight
        return FigureEightReference(
            ref.position_m,
            f.half_extents_m,
            f.period_s,
            axis_yaw_rad=math.radians(f.axis_yaw_deg),
            tilt_rad=math.radians(f.tilt_deg),
            heading=f.heading,
            yaw_rad=math.radians(ref.yaw_deg),
            ramp_s=f.ramp_s,
            laps=f.laps,
        )
    return HoverReference(ref.position_m, math.radians(ref.yaw_deg))


# Points along a figure-eight kept free of scene objects: 64 per lap, 0.1 m apart on a
# 2 m x 1 m figure (each keeps keep_out_m around it).
FIGURE_KEEP_POINTS = 64


def make_scene(cfg: EpisodeConfig, root, index: int = 0) -> Scene:
    """The episode's generated scene (no objects for ``empty``): from ``scene.seed`` if
    given (``seed + index`` with ``seed_per_episode``), else the episode's scene stream;
    the initial position, every reference waypoint and a figure-eight's path are kept
    free. Its appearance
    (``scene.appearance``) comes from a stream of its own: seeded by (appearance seed,
    scene seed) where the scene seed is given (the appearance seed defaults to
    :data:`APPEARANCE_STREAM`), else by the appearance seed and the episode index, else
    the episode's appearance stream."""
    s = cfg.scene
    seed = None if s.seed is None else s.seed + index * s.seed_per_episode
    rng = component_rng(root, "scene") if seed is None else np.random.default_rng(seed)
    look, app_rng = s.appearance, None
    if look is not None:
        if seed is not None:
            app_seed = APPEARANCE_STREAM if look.seed is None else look.seed
            app_rng = np.random.default_rng([app_seed, seed])
        elif look.seed is not None:
            app_rng = np.random.default_rng(
                np.random.SeedSequence(look.seed, spawn_key=root.spawn_key)
            )
        else:
            app_rng = component_rng(root, "appearance")
    ref = cfg.reference
    keep = [w.position_m for w in ref.waypoints] if ref.type == "waypoints" else [ref.position_m]
    if ref.type == "figure-eight":
        keep += [tuple(p) for p in make_reference(cfg).path_points(FIGURE_KEEP_POINTS)]
    return generate_scene(
        s, cfg.initial.position_m, rng, keep_points=keep, appearance_rng=app_rng, seed=seed
    )


def camera_model(cfg: EpisodeConfig, exposure_ev: float = 0.0) -> CameraModel:
    """The camera of ``cfg.sensors.camera``: its preset with the given overrides, and its
    auto-exposure target (or its fixed exposure) times ``2**exposure_ev``."""
    c = cfg.sensors.camera
    preset = CAMERA_PRESETS.get(c.preset, {})
    defaults = {"readout_s": 0.0, "bands": 1, **preset}  # custom: a global shutter
    pick = {
        k: getattr(c, k) if getattr(c, k) is not None else defaults[k]
        for k in ("width", "height", "hfov_deg", "readout_s", "bands")
    }
    same = (
        "rate_hz",
        "offset_s",
        "exposure_s",
        "gain",
        "auto_exposure",
        "ae_target",
        "ae_rate",
        "min_exposure_s",
        "max_exposure_s",
        "max_gain",
        "noise",
        "full_well_e",
        "read_noise_e",
        "bits",
        "blur",
        "max_subframes",
        "vibration_std_m",
        "depth",
        "segmentation",
        "labels",
        "optical_flow",
        "backend",
        "msaa_samples",
        "shadows",
    )
    model = CameraModel(
        **pick,
        **{k: getattr(c, k) for k in same},
        mount_position_m=c.position_m,
        mount_rpy_deg=c.rpy_deg,
    )
    if exposure_ev == 0.0:
        return model
    k = 2.0**exposure_ev
    if model.auto_exposure:
        return replace(model, ae_target=min(model.ae_target * k, 0.95))
    # A fixed exposure stays within the frame (as the schema checks the configured one);
    # what it cannot take goes to the gain.
    exposure = min(model.exposure_s * k, 1.0 / model.rate_hz - model.readout_s)
    gain = min(model.gain * model.exposure_s * k / exposure, model.max_gain)
    return replace(model, exposure_s=exposure, gain=gain)


def camera_mount(m: CameraModel) -> tuple:
    """The builder's ``camera_mount`` for camera ``m``."""
    return (m.mount_position_m, m.mount_rpy_deg, m.fovy_deg, (m.width, m.height))


def make_sensors(cfg: EpisodeConfig, root, sim: Simulator) -> list:
    """The episode's sensors, each with its own random stream from the episode seed."""
    sensors = []
    imu = cfg.sensors.imu
    if imu is not None:
        noise = imu_noise(imu)
        clock = SensorClock.from_rate(imu.rate_hz, imu.offset_s, cfg.sim.dt_s)
        sensors.append(
            ImuSensor(
                noise,
                clock,
                cfg.sim.dt_s,
                component_rng(root, "imu"),
                average=imu.filter == "average",
            )
        )
    if cfg.sensors.lidar is not None:
        sensors.append(make_lidar(cfg.sensors.lidar, cfg.sim.dt_s, component_rng(root, "lidar")))
    if cfg.sensors.mocap is not None:
        m = cfg.sensors.mocap
        sensors.append(
            MocapSensor(
                cfg.sim.dt_s,
                component_rng(root, "mocap"),
                rate_hz=m.rate_hz,
                offset_s=m.offset_s,
                latency_s=m.latency_s,
                position_sigma_m=m.position_sigma_m,
                attitude_sigma_rad=math.radians(m.attitude_sigma_deg),
                dropout_probability=m.dropout_probability,
                dropout_mean_frames=m.dropout_mean_frames,
            )
        )
    if cfg.sensors.camera is not None:
        scene = sim.vehicle.scene
        look = None if scene is None else scene.scene.appearance
        model = camera_model(cfg, 0.0 if look is None else look.exposure_ev)
        sensors.append(CameraSensor(model, sim, component_rng(root, "camera")))
    return sensors


def make_lidar(c, dt_s: float, rng: np.random.Generator) -> LidarSensor:
    """The LiDAR of config ``c`` (:class:`~fwavsim.config.schema.LidarConfig`)."""
    preset = LIDAR_PRESETS.get(c.preset, {})

    def pick(name, default=None):
        value = getattr(c, name)
        return value if value is not None else preset.get(name, default)

    rosette = None
    if c.preset == "user":
        n = len(c.azimuth_deg)
        times = np.asarray(c.time_offset_s if c.time_offset_s is not None else np.zeros(n))
        pattern = LidarPattern(
            unit_vectors(np.radians(c.azimuth_deg), np.radians(c.elevation_deg)),
            times,
            np.zeros(n, dtype=int),
            1.0 / c.rate_hz,
        )
    elif c.preset == "livox-avia":
        fov = pick("rosette_fov_deg")
        pattern = rosette_pattern(int(pick("points_per_s") / c.rate_hz), c.rate_hz, fov)
        rosette = (fov, 113.1, -71.3)
    else:
        pattern = spinning_pattern(
            pick("channels"), tuple(pick("vertical_fov_deg")), pick("columns"), c.rate_hz
        )
    r = c.returns
    returns = (
        ReturnModel(r.p0, r.k_turbulence, r.k_rate, r.k_aoa, math.radians(r.aoa_threshold_deg))
        if r.enabled
        else None
    )
    return LidarSensor(
        pattern,
        dt_s=dt_s,
        offset_s=c.offset_s,
        mount=(c.position_m, c.rpy_deg),
        sweep=c.mode == "sweep",
        sweep_slice_s=c.sweep_slice_s,
        min_range_m=c.min_range_m,
        max_range_m=pick("max_range_m", 100.0),
        range_noise_m=pick("range_noise_m", 0.0),
        returns=returns,
        rng=rng,
        rosette=rosette,
    )


def make_wind(cfg: EpisodeConfig, rng: np.random.Generator, wind=None):
    """The episode's wind field from ``wind`` (default ``cfg.wind``); ``rng`` is the
    episode's wind stream (each field of a sum gets its own spawned stream)."""
    w = cfg.wind if wind is None else wind
    if w.type == "sum":
        return SumWind([make_wind(cfg, r, f) for f, r in zip(w.fields, rng.spawn(len(w.fields)))])
    if w.type == "gusts":
        return GustWind(
            [
                Gust(g.start_s, g.duration_s, g.amplitude_m_s, g.direction)
                if g.duration_s is not None
                else Gust.from_length(
                    g.start_s, g.length_m, g.sweep_speed_m_s, g.amplitude_m_s, g.direction
                )
                for g in w.gusts
            ]
        )
    mean = w.mean_velocity(rng)
    if w.onset_s > 0.0:
        field = make_wind(
            cfg,
            rng,
            w.model_copy(
                update={
                    "onset_s": 0.0,
                    "velocity_m_s": mean,
                    "speed_m_s": None,
                    "speed_range_m_s": None,
                }
            ),
        )
        return SumWind([field, MeanOnset(mean, w.onset_s)])
    if w.type == "constant":
        return ConstantWind(mean)
    if w.type == "fractal":
        sigma = (
            w.sigma_m_s if w.sigma_m_s is not None else w.intensity * float(np.linalg.norm(mean))
        )
        return FractalNoiseWind(
            rng,
            mean_m_s=mean,
            sigma_m_s=sigma,
            largest_scale_m=w.largest_scale_m,
            octaves=w.octaves,
            lacunarity=w.lacunarity,
            hurst=w.hurst,
            drift_m_s=w.drift_m_s,
            divergence_free=w.divergence_free,
        )
    if w.length_m is not None:
        scales = TurbulenceScales(tuple(w.length_m), tuple(w.sigma_m_s))
    else:
        altitude = w.altitude_m
        if altitude is None:
            altitude = max(cfg.initial.position_m[2] - cfg.scene.ground_height_m, 0.0)
        wind20 = w.wind20_m_s if w.wind20_m_s is not None else float(np.linalg.norm(mean))
        scales = low_altitude_scales(altitude, wind20)
    return DrydenWind(
        w.type,
        scales,
        rng,
        mean_m_s=mean,
        dt_s=cfg.sim.dt_s,
        v_floor_m_s=w.v_floor_m_s,
        airspeed_m_s=w.airspeed_m_s,
    )


def vehicle_inertia(sim: Simulator) -> np.ndarray:
    """Principal rotational inertia [kg m^2] of the whole vehicle about its free joint."""
    mass_matrix = np.zeros((sim.model.nv, sim.model.nv))
    mujoco.mj_fullM(sim.model, sim.data, mass_matrix)
    return np.diag(mass_matrix)[3:6].copy()


def build_ppo(
    c: PpoControllerConfig, cfg: EpisodeConfig, trim: TrimResult, inertia_kgm2: np.ndarray
) -> PpoController:
    """The ``ppo`` controller: the policy file's network and interface, on pid-gs (its
    defaults at the policy's inner rate, as in training) where it was trained as a
    residual; the vehicle is the episode's (the policy file names the one it learnt on)."""
    policy = load_policy(c.policy)
    pc = policy.config
    if abs(c.rate_hz - pc.inner_rate_hz) > 1e-9:
        raise ValueError(
            f"controller.rate_hz = {c.rate_hz}: this policy runs at its inner rate, "
            f"{pc.inner_rate_hz} Hz"
        )
    baseline = None
    if pc.baseline == "pid-gs":
        baseline = build_pid_gs(
            PidGsControllerConfig(rate_hz=pc.inner_rate_hz),
            cfg.vehicle,
            cfg.sim,
            trim,
            inertia_kgm2,
        )
    return PpoController(policy, PolicyInterface(pc, trim.command, cfg.vehicle, baseline))


def build_episode(
    cfg: EpisodeConfig, index: int = 0, trim_cache: dict | None = None, *, wind=None
) -> EpisodeSetup:
    """Build the simulator, controller and reference of episode ``index`` of ``cfg``.

    ``trim_cache`` (a dict kept across calls) caches the hover trims and the vehicle
    models of scenes without objects.

    ``wind`` replaces the configured wind field with any :class:`~fwavsim.wind.WindField`.
    """
    root = episode_seed_sequence(cfg.seed, index)
    cfg, parameters = randomized(cfg, root)
    init = cfg.initial
    scene = make_scene(cfg, root, index)
    build = {
        "dt_s": cfg.sim.dt_s,
        "gravity_m_s2": cfg.sim.gravity_m_s2,
        "ground": cfg.scene.ground,
        "ground_height_m": cfg.scene.ground_height_m,
        "base_position_m": init.position_m,
        "imu_mount": None
        if cfg.sensors.imu is None
        else (cfg.sensors.imu.position_m, cfg.sensors.imu.rpy_deg),
        "camera_mount": None if cfg.sensors.camera is None else camera_mount(camera_model(cfg)),
    }
    # Without scene objects or randomised vehicle parameters the model depends on the
    # config alone: a cached build is reused with its own copy of the MjModel (an episode
    # may perturb its model).
    vehicle_json = cfg.vehicle.model_dump_json()  # the caches' keys
    key = None
    if trim_cache is not None and not scene.objects and not parameters:
        key = "vehicle:" + vehicle_json + repr(sorted(build.items()))
    if key is not None and key in trim_cache:
        cached = trim_cache[key]
        vehicle = replace(cached, model=copy.copy(cached.model))
    else:
        vehicle = build_vehicle(cfg.vehicle, scene=scene, **build)
        if key is not None:
            trim_cache[key] = replace(vehicle, model=copy.copy(vehicle.model))
    sim = Simulator(
        vehicle,
        wind if wind is not None else make_wind(cfg, component_rng(root, "wind")),
        air_density_kg_m3=cfg.sim.air_density_kg_m3,
        wind_sampling=cfg.sim.wind_sampling,
        imu=cfg.sensors.imu is not None,
    )
    trim_result = None
    needs_trim = (
        not isinstance(cfg.controller, OpenLoopControllerConfig | CustomControllerConfig)
        or cfg.controller.trim
    )
    if needs_trim:
        key = vehicle_json + cfg.sim.model_dump_json()
        if trim_cache is not None and key in trim_cache:
            trim_result = trim_cache[key]
        else:
            trim_result = trim(
                cfg.vehicle,
                dt_s=cfg.sim.dt_s,
                air_density_kg_m3=cfg.sim.air_density_kg_m3,
                gravity_m_s2=cfg.sim.gravity_m_s2,
            )
            if trim_cache is not None:
                trim_cache[key] = trim_result
    command = (
        trim_result.command if trim_result is not None and trim_result.hover_possible else None
    )

    rng = component_rng(root, "initial_state")
    position = np.asarray(init.position_m) + rng.normal(0.0, init.position_noise_m, 3)
    rpy = np.radians(np.asarray(init.rpy_deg) + rng.normal(0.0, init.attitude_noise_deg, 3))
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, rpy, "XYZ")
    parameters.update(
        initial_position_m=position.tolist(),
        initial_rpy_deg=np.degrees(rpy).tolist(),
        mean_wind_m_s=mean_wind(sim.wind).tolist(),
        turbulence_sigma_m_s=sim.turbulence_intensity_m_s,
        scene_objects=len(scene.objects),
        wingbeat_frequency_hz=parameters.get(
            "wingbeat_frequency_hz", cfg.vehicle.wingbeat.frequency_hz
        ),
    )
    sim.reset(
        command=command,
        position_m=position,
        quaternion_wxyz=quat,
        velocity_m_s=init.velocity_m_s,
        angular_velocity_rad_s=init.angular_velocity_rad_s,
    )

    c = cfg.controller
    if not isinstance(c, OpenLoopControllerConfig | CustomControllerConfig) and (
        trim_result is None or not trim_result.hover_possible
    ):
        msg = trim_result.message if trim_result is not None else "no trim"
        raise ValueError(f"controller {c.type} needs a hover trim: {msg}")
    if isinstance(c, CustomControllerConfig):
        controller = custom_controller(
            c,
            ControllerContext(
                trim=trim_result,
                vehicle=cfg.vehicle,
                sim=sim,
                mass_kg=cfg.vehicle.total_mass_kg,
                inertia_kgm2=vehicle_inertia(sim),
                gravity_m_s2=cfg.sim.gravity_m_s2,
                rate_hz=c.rate_hz,
                params=dict(c.params),
            ),
        )
    elif isinstance(c, NmpcControllerConfig):
        from fwavsim.control.nmpc import NmpcController  # casadi: the nmpc extra

        scheduler = None  # the pid-gs whose filter, wind observer and schedule nmpc uses
        if c.scheduled:
            scheduler = build_pid_gs(
                PidGsControllerConfig(rate_hz=c.rate_hz),
                cfg.vehicle,
                cfg.sim,
                trim_result,
                vehicle_inertia(sim),
            )
        controller = NmpcController.from_trim(
            trim_result,
            cfg.vehicle,
            dt_s=cfg.sim.dt_s,
            air_density_kg_m3=cfg.sim.air_density_kg_m3,
            gravity_m_s2=cfg.sim.gravity_m_s2,
            config=c,
            estimator=scheduler,
        )
    elif isinstance(c, L1ControllerConfig):  # before pid-gs and hover-pid: it subclasses both
        if c.baseline == "pid-gs":
            baseline = build_pid_gs(c, cfg.vehicle, cfg.sim, trim_result, vehicle_inertia(sim))
        else:
            baseline = HoverPID(
                trim_result,
                mass_kg=cfg.vehicle.total_mass_kg,
                inertia_kgm2=vehicle_inertia(sim),
                stroke_limit_rad=math.radians(cfg.vehicle.joints.stroke_limit_deg),
                gravity_m_s2=cfg.sim.gravity_m_s2,
                gains=c,
            )
        controller = L1Augmented(
            baseline,
            predictor_rate_1_s=c.predictor_rate_1_s,
            force_cutoff_hz=c.force_cutoff_hz,
            moment_cutoff_hz=c.moment_cutoff_hz,
            max_force_fraction=c.max_force_fraction,
            fade_speeds_m_s=(c.fade_start_m_s, c.fade_end_m_s),
        )
    elif isinstance(c, PpoControllerConfig):
        controller = build_ppo(c, cfg, trim_result, vehicle_inertia(sim))
    elif isinstance(c, PidGsControllerConfig):
        controller = build_pid_gs(c, cfg.vehicle, cfg.sim, trim_result, vehicle_inertia(sim))
    elif isinstance(c, HoverControllerConfig):
        controller = HoverPID(
            trim_result,
            mass_kg=cfg.vehicle.total_mass_kg,
            inertia_kgm2=vehicle_inertia(sim),
            stroke_limit_rad=math.radians(cfg.vehicle.joints.stroke_limit_deg),
            gravity_m_s2=cfg.sim.gravity_m_s2,
            gains=c,
        )
    else:
        controller = OpenLoop(command if command is not None else sim.command, rate_hz=c.rate_hz)

    reference = make_reference(cfg)
    sensors = make_sensors(cfg, root, sim)
    estimator = None
    if cfg.controller_input != "true-state":
        imu = next(s for s in sensors if isinstance(s, ImuSensor))
        if cfg.controller_input == "mocap-ekf":
            mocap = next(s for s in sensors if isinstance(s, MocapSensor))
            estimator = MocapEkf.for_sensors(sim, imu, mocap)
        else:
            estimator = ImuPropagator.for_simulator(sim, imu)
    return EpisodeSetup(sim, controller, reference, trim_result, sensors, parameters, estimator)


def versions() -> dict[str, str]:
    return {
        "fwavsim": fwavsim.__version__,
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "numba": numba.__version__,
        "python": platform.python_version(),
    }


def episode_meta(cfg: EpisodeConfig, summary: EpisodeSummary, setup: EpisodeSetup) -> dict:
    """The ``meta.json`` content: everything needed to reproduce and interpret an episode
    (strict JSON data: a diverged episode's non-finite statistics are None)."""
    rows = {"state": summary.state_rows}
    if cfg.logging.cycle_averages:  # no cycles stream is written otherwise
        rows["cycles"] = summary.cycles
    if cfg.logging.control:
        rows["control"] = summary.control_rows
    rows.update(summary.sensor_rows)
    meta = {
        "config": cfg.model_dump(mode="json"),
        "episode_index": summary.index,
        "seed": cfg.seed,
        "seed_spawn_key": [summary.index],
        "versions": versions(),
        "termination": {
            "reason": summary.termination_reason,
            "message": summary.termination_message,
            "t_us": round(summary.duration_s * 1e6),
        },
        "ticks": summary.ticks,
        "dt_s": cfg.sim.dt_s,
        "wind_sampling": setup.sim.wind_sampling,
        "rows": rows,
        "stats": summary.stats,
        "trim": setup.trim.to_dict() if setup.trim is not None else None,
        "parameters": setup.parameters,
        "frames": "world z-up (ENU-like); body FLU; quaternion w,x,y,z; see docs/data.md",
        "controller_input": cfg.controller_input,
        "imu_noise": None if cfg.sensors.imu is None else imu_noise_summary(cfg.sensors.imu),
    }
    return finite_or_null(meta)


def episode_dir(out_dir: Path, index: int) -> Path:
    return out_dir / f"episode_{index:04d}"


def _refuse_other_runs(cfg: EpisodeConfig, out_dir: Path) -> None:
    config = cfg.model_dump(mode="json")
    for path in sorted(out_dir.glob("episode_*")):
        if not path.is_dir():
            continue
        index = path.name[len("episode_") :]
        meta_path = path / "meta.json"
        other = json.loads(meta_path.read_text()).get("config") if meta_path.is_file() else None
        if not index.isdigit() or int(index) >= cfg.episodes or other != config:
            raise ValueError(
                f"{out_dir} holds {path.name} of another run (other configuration or more "
                "episodes); remove it or choose another --out"
            )


def run_episode_to(
    cfg: EpisodeConfig,
    out_dir: Path,
    index: int,
    trim_cache: dict | None = None,
    progress: Callable[[float], None] | None = None,
    *,
    live: Sequence = (),
    wrap: Callable[[EpisodeSetup], tuple] | None = None,
    extra_files: Callable[[EpisodeSummary], dict[str, bytes]] | None = None,
) -> tuple[EpisodeSummary, dict]:
    """Run episode ``index`` of ``cfg`` into ``out_dir/episode_NNNN`` (atomically: the
    directory appears only when complete, ``scene.json`` included when the scene has
    objects); returns its summary and drawn parameters.

    The ROS 2 bridge adds ``live`` sinks (:func:`fwavsim.sim.episode.run_episode`),
    ``wrap(setup) -> (reference, controller)`` in place of the setup's, and
    ``extra_files(summary) -> {path: bytes}`` written into the episode directory."""
    setup = build_episode(cfg, index, trim_cache)
    camera = cfg.sensors.camera
    sink = EpisodeDirectorySink(
        episode_dir(out_dir, index),
        parquet=cfg.logging.parquet,
        depth_format="png16" if camera is None else camera.depth_format,
    )
    try:
        reference, controller = (setup.reference, setup.controller) if wrap is None else wrap(setup)
        summary = run_episode(
            cfg,
            setup.sim,
            controller,
            reference,
            [sink],
            sensors=setup.sensors,
            index=index,
            seed=cfg.seed,
            progress=progress,
            estimator=setup.estimator,
            live=live,
        )
        scene = setup.sim.vehicle.scene
        if scene is not None and scene.scene.objects:
            sink.write_file("scene.json", strict_json(scene.scene.record(), indent=1).encode())
        for name, data in (extra_files(summary) if extra_files is not None else {}).items():
            sink.write_file(name, data)
    except BaseException:
        sink.abort()
        raise
    sink.close(episode_meta(cfg, summary, setup))
    return summary, setup.parameters


def run_config(
    cfg: EpisodeConfig,
    out_dir: str | Path,
    *,
    progress: Callable[[int, float], None] | None = None,
) -> list[EpisodeSummary]:
    """Run every episode of ``cfg`` and write each into ``out_dir/episode_NNNN``.

    An existing episode directory is replaced once the new one is complete, but only if it
    belongs to the same run (same resolved configuration, an index below
    ``cfg.episodes``): one output directory never mixes two runs, even after an
    interrupted one. ``out_dir`` is locked while it runs (:mod:`fwavsim.io.outlock`):
    a second writer raises :class:`~fwavsim.io.outlock.OutputLockedError`.
    """
    out_dir = Path(out_dir)
    summaries = []
    with locked_output(out_dir, "fwavsim run"):
        _refuse_other_runs(cfg, out_dir)
        trim_cache: dict = {}
        for index in range(cfg.episodes):
            on_progress = None if progress is None else (lambda f, i=index: progress(i, f))
            summary, _ = run_episode_to(cfg, out_dir, index, trim_cache, on_progress)
            summaries.append(summary)
    return summaries
