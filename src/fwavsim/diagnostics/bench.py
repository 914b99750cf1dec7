"""Step-rate benchmark: bare ``mj_step`` of the compiled vehicle model against the full
fwavsim step (blade-element aerodynamics, body drag, wind sampling, servo references),
measured in the same process, interleaved, so that the ratio survives a noisy machine.

The full step is measured as episodes run it: ``Simulator.advance`` over one control
period (20 steps) with a state row every 5 steps. The benchmark models have no ground
plane: uncontrolled vehicles tumble, and contacts would make ``mj_step`` cost depend on
where each variant happens to fall."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from fwavsim.config.loader import load_vehicle
from fwavsim.sim.records import STATE_COLUMNS
from fwavsim.sim.simulator import Simulator
from fwavsim.vehicle.builder import build_vehicle
from fwavsim.wind.base import ConstantWind
from fwavsim.wind.fractal import FractalNoiseWind


class _SampledConstantWind(ConstantWind):
    """A constant field that the simulator must sample at every point each step (as a
    spatially varying field would be), to include the wind-sampling cost."""

    uniform = False
    constant = False


@dataclass
class BenchResult:
    vehicle: str
    dt_s: float
    n_strips: int
    bare_steps_per_s: float
    full_steps_per_s: float
    full_sampled_wind_steps_per_s: float
    fractal_strips_steps_per_s: float
    fractal_quadratic_steps_per_s: float
    fractal_cp_steps_per_s: float
    fractal_points_per_s: float
    # Relative spread (max - min) / max of each variant's rate over the rounds (NaN with
    # one round): "bare", "full", "sampled", "strips", "quadratic", "cp".
    spread: dict[str, float] = field(default_factory=dict)

    @property
    def ratio(self) -> float:
        return self.full_steps_per_s / self.bare_steps_per_s

    @property
    def ratio_sampled_wind(self) -> float:
        return self.full_sampled_wind_steps_per_s / self.bare_steps_per_s

    def wind_share(self, steps_per_s: float) -> float:
        """Share of a full step spent on wind, against the constant-wind step (negative
        when noise made the wind variant measure faster)."""
        return 1.0 - steps_per_s / self.full_steps_per_s

    def wind_share_text(self, variant: str) -> str:
        """The wind share of ``variant`` ("strips", "quadratic", "cp") as printed: a
        percentage, or "< noise" where the measurement cannot tell it from zero."""
        rate = {
            "strips": self.fractal_strips_steps_per_s,
            "quadratic": self.fractal_quadratic_steps_per_s,
            "cp": self.fractal_cp_steps_per_s,
        }[variant]
        noise = self.spread.get("full", math.nan) + self.spread.get(variant, math.nan)
        return format_share(self.wind_share(rate), noise)

    @property
    def real_time_factor(self) -> float:
        return self.full_steps_per_s * self.dt_s


def format_share(share: float, noise: float) -> str:
    """``share`` as a percentage, unless it is within ``noise`` (both fractions) of zero or
    below: then "< noise (±x %)", never a negative share; ``noise`` NaN (one round, no
    spread to measure it by) prints a share at or below zero as "~0 (noise unknown)"."""
    if math.isnan(noise):
        return f"{share:.0%}" if share > 0.0 else "~0 (noise unknown: one round)"
    if share <= noise:
        return f"< noise (±{noise * 100:.1f} %)"
    return f"{share:.0%}"


CHUNK = 20  # steps per call, one control period at 500 Hz and dt = 1e-4 s, as in episodes
RECORD_EVERY = 5  # a state row every 5 steps (2 kHz), as in the default episode


def call_rate(fn, steps_per_call: int, seconds: float, batch: int = 25, finish=None) -> float:
    """Steps per second of ``fn`` (``steps_per_call`` each), called in batches of
    ``batch`` until ``seconds`` have passed (a batch keeps the clock out of cheap calls);
    ``finish()``, if given, runs inside the time at the end (work ``fn`` left to a
    worker thread, so that a backlog does not flatter the rate)."""
    n, start = 0, time.perf_counter()
    while True:
        for _ in range(batch):
            fn()
        n += batch * steps_per_call
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            if finish is not None:
                finish()
                elapsed = time.perf_counter() - start
            return n / elapsed


def _episode_like(sim: Simulator):
    """A call that advances one control period with state recording, like the runner."""
    rec_t = np.zeros(CHUNK // RECORD_EVERY + 1, dtype=np.int64)
    rec_rows = np.zeros((rec_t.size, len(STATE_COLUMNS)))

    def call():
        sim.advance(CHUNK, record_every=RECORD_EVERY, rec_t=rec_t, rec_rows=rec_rows)

    return call


def bench_step(
    vehicle: str = "fwavsim-default", seconds: float = 1.0, rounds: int = 3
) -> BenchResult:
    """Best of ``rounds`` interleaved measurements of ``seconds`` each, per variant."""
    cfg = load_vehicle(vehicle)
    sim = Simulator(build_vehicle(cfg, ground=False))
    sampled = Simulator(build_vehicle(cfg, ground=False), _SampledConstantWind((1.0, 0.0, 0.0)))

    def fractal(sampling: str) -> Simulator:
        field = FractalNoiseWind(np.random.default_rng(0), mean_m_s=(1.0, 0.0, 0.0), sigma_m_s=0.5)
        return Simulator(build_vehicle(cfg, ground=False), field, wind_sampling=sampling)

    turbulent = fractal("strips")
    turbulent_q = fractal("span_quadratic")
    turbulent_cp = fractal("centre_of_pressure")
    bare_model, bare_data = sim.model, mujoco.MjData(sim.model)
    bare_data.qpos[:] = sim.data.qpos
    bare_data.ctrl[:] = sim.data.ctrl
    sims = (sim, sampled, turbulent, turbulent_q, turbulent_cp)
    for s_ in sims:
        s_.run(100)
    rates: list[list[float]] = [[] for _ in range(6)]
    variants = (
        (lambda: mujoco.mj_step(bare_model, bare_data), 1),
        (_episode_like(sim), CHUNK),
        (_episode_like(sampled), CHUNK),
        (_episode_like(turbulent), CHUNK),
        (_episode_like(turbulent_q), CHUNK),
        (_episode_like(turbulent_cp), CHUNK),
    )
    for _ in range(rounds):
        for i, (fn, steps) in enumerate(variants):
            rates[i].append(call_rate(fn, steps, seconds))
        # Keep the free bodies from falling far: reset between rounds.
        for s_ in sims:
            s_.reset()
        mujoco.mj_resetData(bare_model, bare_data)
        bare_data.qpos[:] = sim.data.qpos
    # Raw sampling rate of the default fractal field, in batches of 10,000 points.
    field = FractalNoiseWind(np.random.default_rng(0), mean_m_s=(1.0, 0.0, 0.0), sigma_m_s=0.5)
    points = np.random.default_rng(1).uniform(0.0, 50.0, (10_000, 3))
    field.sample(points, 0.0)
    points_rate = 0.0
    for _ in range(rounds):
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            field.sample(points, 0.37)
            n += len(points)
        points_rate = max(points_rate, n / (time.perf_counter() - start))
    best = [max(r) for r in rates]
    names = ("bare", "full", "sampled", "strips", "quadratic", "cp")
    spread = {
        name: (max(r) - min(r)) / max(r) if len(r) > 1 else math.nan
        for name, r in zip(names, rates)
    }
    return BenchResult(vehicle, sim.dt, cfg.aero.n_strips, *best, points_rate, spread)


@dataclass
class StepProfile:
    """Where a full step's time goes (constant wind, as (b)): microseconds per step per part
    (``fwavsim.sim.kernels.PROFILE_PARTS``, from the CPU's cycle counter), the Python of
    each ``advance`` call spread over its steps, the unprofiled full step and bare
    ``mj_step`` (from Python, one call a step, and in one call of 100 steps)."""

    parts_us: dict[str, float]
    python_us: float
    full_us: float
    profiled_us: float
    bare_us: float
    bare_batched_us: float
    cycles_per_us: float

    @property
    def overhead_us(self) -> float:
        """The step's own work beyond MuJoCo's ``mj_step1`` + ``mj_step2`` [us]: its other
        parts and the Python of each call, from the same profiled run."""
        ours = sum(v for k, v in self.parts_us.items() if k not in ("mj_step1", "mj_step2"))
        return ours + self.python_us


def _cycles_per_us(seconds: float = 0.2) -> float:
    """The cycle counter's rate against ``time.perf_counter`` [cycles/us]."""
    from numba import njit

    from fwavsim.sim.mjcall import read_cycles

    cycles = njit(lambda: read_cycles())
    cycles()
    t0, c0 = time.perf_counter(), cycles()
    while time.perf_counter() - t0 < seconds:
        pass
    return (cycles() - c0) / ((time.perf_counter() - t0) * 1e6)


def bench_profile(vehicle: str = "fwavsim-default", seconds: float = 1.0, rounds: int = 3):
    """Profile the full step of :func:`bench_step`'s (b): each part's cycles over ``seconds``
    of episode-like calls (best round of ``rounds``, by total time), against the same calls
    unprofiled and bare ``mj_step``, interleaved."""
    from fwavsim.sim import kernels as K

    cfg = load_vehicle(vehicle)
    sim = Simulator(build_vehicle(cfg, ground=False))
    sim.run(100)
    bare_model, bare_data = sim.model, mujoco.MjData(sim.model)
    bare_data.qpos[:] = sim.data.qpos
    bare_data.ctrl[:] = sim.data.ctrl
    call = _episode_like(sim)
    rec_t = np.zeros(1, dtype=np.int64)
    rec_rows = np.zeros((1, len(STATE_COLUMNS)))

    def empty():  # an advance call of no steps: its Python and dispatch alone
        sim.advance(0, record_every=RECORD_EVERY, rec_t=rec_t, rec_rows=rec_rows)

    rate = _cycles_per_us()
    best = None
    full = bare = bare_batched = calls_per_s = 0.0
    for _ in range(rounds):
        full = max(full, call_rate(call, CHUNK, seconds))
        bare = max(bare, call_rate(lambda: mujoco.mj_step(bare_model, bare_data), 1, seconds))
        bare_batched = max(
            bare_batched,
            call_rate(lambda: mujoco.mj_step(bare_model, bare_data, 100), 100, seconds),
        )
        calls_per_s = max(calls_per_s, call_rate(empty, 1, seconds))
        sim.profile(True)
        profiled = call_rate(call, CHUNK, seconds)
        parts, steps = sim.profile_cycles()
        sim.profile(False)
        if best is None or profiled > best[0]:
            best = (profiled, parts, steps)
        sim.reset()
        mujoco.mj_resetData(bare_model, bare_data)
        bare_data.qpos[:] = sim.data.qpos
    profiled, parts, steps = best
    parts_us = {name: parts[name] / rate / steps for name in K.PROFILE_PARTS}
    return StepProfile(
        parts_us,
        1e6 / calls_per_s / CHUNK,
        1e6 / full,
        1e6 / profiled,
        1e6 / bare,
        1e6 / bare_batched,
        rate,
    )


@dataclass
class SensorBenchResult:
    rays: int
    bare_rays_per_s: float
    lidar_rays_per_s: float
    episode_s: float
    sensors_rtf: float
    plain_rtf: float

    @property
    def ray_ratio(self) -> float:
        return self.lidar_rays_per_s / self.bare_rays_per_s


def room_hover(**updates) -> dict:
    """The embedded episode as a dict, hovering at 1 m in the furnished room, with
    ``updates`` (the sensor benchmarks' setting)."""
    from fwavsim.config import load_episode

    base = load_episode().model_dump()
    base.update(
        scene={"type": "room"},
        reference={"type": "hover", "position_m": [0.0, 0.0, 1.0]},
        **updates,
    )
    return base


def lidar_calls(sim, lidar):
    """(ours, bare, finish, rays): a whole scan of ``lidar`` from the vehicle's present
    pose (its files left to an episode sink's encoder), bare ``mj_multiRay`` of the same
    rays, the call that finishes the files still being made (for :func:`call_rate`), rays
    per scan."""
    from fwavsim.io.encode import SampleEncoder

    encoder = SampleEncoder()
    lidar.reset()
    n = len(lidar.pattern.time_offset_s)
    pos, rot = lidar.sensor_pose(sim)
    vec = np.ascontiguousarray(lidar.pattern.directions @ rot.T).reshape(-1)
    geom, dist, normal = np.zeros(n, np.int32), np.zeros(n), np.zeros(3 * n)

    def bare():
        mujoco.mj_multiRay(
            sim.model,
            sim.data,
            pos,
            vec,
            lidar._groups,
            1,
            -1,
            geom,
            dist,
            normal,
            n,
            lidar.max_range,
        )

    def ours():
        lidar.sample(sim)
        for scan in lidar.pop_samples():
            encoder.submit(scan)
        encoder.ready()

    def files():  # the scans' files still being made on the worker threads
        encoder.ready(final=True)

    return ours, bare, files, n


def bench_sensors(seconds: float = 1.0, rounds: int = 3, episode_s: float = 1.0):
    """(1) Rays per second of a whole 16 x 1024 LiDAR scan (cast, noise, intensity, labels,
    boxes, files) against bare ``mj_multiRay`` of the same rays from the same point in the
    same furnished room, interleaved; (2) real-time factor of ``episode_s`` of hover in that
    room with an IMU at 1 kHz and the LiDAR at 10 Hz, against the same episode without
    sensors (trim excluded, the better of two runs each)."""
    from fwavsim.config.schema import EpisodeConfig, LidarConfig
    from fwavsim.io.sinks import MemorySink
    from fwavsim.pipeline import build_episode, make_lidar
    from fwavsim.sim.episode import run_episode

    base = room_hover(duration_s=episode_s)
    plain_cfg = EpisodeConfig.model_validate(base)
    sensed = dict(
        base, sensors={"imu": {"rate_hz": 1000.0}, "lidar": {"preset": "vlp-16", "columns": 1024}}
    )
    sensed_cfg = EpisodeConfig.model_validate(sensed)

    setup = build_episode(plain_cfg)
    sim = setup.sim
    sim.run(10)
    lidar = make_lidar(LidarConfig(preset="vlp-16", columns=1024), sim.dt, np.random.default_rng(0))
    ours, bare, files, n = lidar_calls(sim, lidar)
    best = [0.0, 0.0]
    for _ in range(rounds):
        best[0] = max(best[0], call_rate(bare, n, seconds))
        best[1] = max(best[1], call_rate(ours, n, seconds, finish=files))
    rtf = []
    for cfg in (sensed_cfg, plain_cfg):
        times = []
        for _ in range(2):
            setup = build_episode(cfg)
            start = time.perf_counter()
            run_episode(
                cfg,
                setup.sim,
                setup.controller,
                setup.reference,
                [MemorySink()],
                sensors=setup.sensors,
            )
            times.append(time.perf_counter() - start)
        rtf.append(episode_s / min(times))
    return SensorBenchResult(n, best[0], best[1], episode_s, rtf[0], rtf[1])


@dataclass
class CameraBenchResult:
    width: int
    height: int
    bare_fps: float
    variants: dict[str, float]  # name -> frames per second

    def ratio(self, name: str) -> float:
        return self.variants[name] / self.bare_fps


def bench_camera(
    seconds: float = 2.0,
    rounds: int = 2,
    width: int = 640,
    height: int = 480,
    only: tuple[str, ...] | None = None,
):
    """Frames per second of the camera sensor at ``width`` x ``height`` in the furnished
    room, per variant (``only``: these variants), against a bare ``mujoco.Renderer`` RGB
    render of the same camera (shadows, reflections and MSAA off in both), interleaved,
    with the same physics steps between frames (a 25 Hz frame period) in every variant.
    A variant's time runs until its last PNG is encoded (an episode sink's encoder makes
    them on worker threads, and a backlog left at the end would flatter the rate)."""
    from fwavsim.config.schema import EpisodeConfig
    from fwavsim.io.encode import SampleEncoder
    from fwavsim.pipeline import build_episode
    from fwavsim.sensors.camera import CameraSensor

    cfg = EpisodeConfig.model_validate(
        room_hover(
            sensors={
                "camera": {
                    "preset": "custom",
                    "width": width,
                    "height": height,
                    "hfov_deg": 80.0,
                    "rate_hz": 25.0,
                }
            }
        )
    )
    setup = build_episode(cfg)
    sim = setup.sim
    sim.run(10)
    template = setup.sensors[0].m
    off = dict(
        blur="off",
        readout_s=0.0,
        bands=1,
        noise=False,
        auto_exposure=False,
        depth=False,
        segmentation=False,
    )
    variants = {
        "RGB": dict(off),
        "RGB + noise + auto-exposure": dict(off, noise=True, auto_exposure=True),
        "RGB + depth + segmentation": dict(off, depth=True, segmentation=True),
        "all + blur (sub-frames) + rolling shutter (10 ms, 16 bands)": dict(
            blur="subframes",
            max_subframes=4,
            readout_s=0.01,
            bands=16,
            noise=True,
            auto_exposure=True,
            depth=True,
            segmentation=True,
        ),
    }
    if only is not None:
        variants = {name: variants[name] for name in only}
    sensors, encoders = {}, {}
    for name, change in variants.items():
        sensors[name] = CameraSensor(replace(template, **change), sim, np.random.default_rng(0))
        sensors[name].reset()
        encoders[name] = SampleEncoder()
    steps = next(iter(sensors.values())).period_ticks
    bare = mujoco.Renderer(sim.model, height, width)
    bare.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    bare.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False

    def bare_frame():
        sim.run(steps)
        bare.update_scene(sim.data, camera="camera")
        bare.render()

    def frame_of(camera, encoder):
        def run():
            end = camera.clock.next_after(sim.tick) + steps  # a frame takes under a period
            while sim.tick < end:
                sim.run(camera.clock.next_after(sim.tick) - sim.tick)
                if camera.clock.due(sim.tick) and camera.sample(sim) is not None:
                    for sample in camera.pop_samples():
                        encoder.submit(sample)
                    encoder.ready()
                    return

        return run

    calls = {"bare": bare_frame, **{n: frame_of(c, encoders[n]) for n, c in sensors.items()}}
    best = dict.fromkeys(calls, 0.0)
    for _ in range(rounds):
        for name, fn in calls.items():
            fn()  # warm
            if name in sensors:
                encoders[name].ready(final=True)
            n, start = 0, time.perf_counter()
            while time.perf_counter() - start < seconds:
                fn()
                n += 1
            if name in sensors:  # the PNGs still being encoded are part of the frames
                encoders[name].ready(final=True)
            best[name] = max(best[name], n / (time.perf_counter() - start))
    bare.close()
    for encoder in encoders.values():
        encoder.close()
    return CameraBenchResult(width, height, best.pop("bare"), best)


def bench_dataset(episodes: int = 8, duration_s: float = 2.0) -> dict:
    """Dataset generation with every sensor in the furnished room (IMU 1 kHz, VLP-16 at
    10 Hz with 1024 columns, a 320 x 240 camera at 10 Hz): simulated seconds per wall
    second with 1 and 2 workers (each worker's start-up included: spawn, imports, loading
    the compiled kernels; with 4 episodes per worker it weighs about 5 %), the scaling
    efficiency, and bytes per simulated second per stream."""
    import tempfile
    from pathlib import Path

    from fwavsim.config import load_episode
    from fwavsim.config.schema import EpisodeConfig
    from fwavsim.dataset import generate

    base = load_episode().model_dump()
    base.update(
        duration_s=duration_s,
        scene={"type": "room"},
        reference={"type": "hover", "position_m": [0.0, 0.0, 1.0]},
        randomize={"wingbeat_frequency_hz": [22.0, 28.0]},
        sensors={
            "imu": {"rate_hz": 1000.0},
            "lidar": {"preset": "vlp-16", "columns": 1024},
            "camera": {"preset": "ov7251", "rate_hz": 10.0, "width": 320, "height": 240},
        },
    )
    cfg = EpisodeConfig.model_validate(base)
    rates, manifest = {}, None
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            manifest = generate(cfg, Path(tmp), episodes=episodes, workers=workers)
            rates[workers] = episodes * duration_s / (time.perf_counter() - start)
    streams: dict[str, int] = {}
    for e in manifest["episodes"]:
        for name, info in e["files"].items():
            key = name.split("/")[0].split(".")[0]
            streams[key] = streams.get(key, 0) + info["bytes"]
    total_s = episodes * duration_s
    return {
        "sim_s_per_wall_s": rates,
        "efficiency": rates[2] / (2 * rates[1]),
        "bytes_per_sim_s": {k: v / total_s for k, v in sorted(streams.items())},
    }


@dataclass
class ControllerBenchResult:
    """Per controller: mean wall time of an ``update`` call [s], and the simulated seconds
    per wall second of the control benchmark's episode (trim excluded) with it; the bare
    ``mj_step`` time [s] of the same vehicle measured in the same run, as the baseline."""

    update_s: dict[str, float]
    sim_s_per_wall_s: dict[str, float]
    bare_step_s: float


def bench_controllers(
    controllers=("hover-pid", "pid-gs", "l1", "l1-pid-gs", "nmpc", "ppo"),
    duration_s: float = 4.0,
    seconds: float = 0.5,
) -> ControllerBenchResult:
    """Fly ``duration_s`` of the ``control-figure-eight`` episode (still air) with each
    controller (a study name, ``studies.control.controller_table``; those whose extras are
    missing are left out), timing its updates."""
    import importlib.util
    import warnings

    from fwavsim.config.loader import episode_from_dict, load_episode
    from fwavsim.pipeline import build_episode
    from fwavsim.sim.episode import run_episode
    from fwavsim.studies.control.study import controller_table

    episode = load_episode("control-figure-eight")
    base = episode.model_dump(mode="json")
    update_s, rates = {}, {}
    for name in controllers:
        if name == "nmpc" and importlib.util.find_spec("casadi") is None:
            continue
        cfg = episode_from_dict(
            {**base, "duration_s": duration_s, "controller": controller_table(name)}
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pid-gs: its schedule stops short of 8 m/s
            setup = build_episode(cfg, 0)
        calls = [0, 0.0]
        inner = setup.controller.update

        def timed(t, state, ref, inner=inner, calls=calls):
            start = time.perf_counter()
            command = inner(t, state, ref)
            calls[0] += 1
            calls[1] += time.perf_counter() - start
            return command

        setup.controller.update = timed
        start = time.perf_counter()
        run_episode(cfg, setup.sim, setup.controller, setup.reference, [])
        rates[name] = duration_s / (time.perf_counter() - start)
        update_s[name] = calls[1] / max(calls[0], 1)
    vehicle = build_vehicle(episode.vehicle, ground=False)
    model, data = vehicle.model, mujoco.MjData(vehicle.model)
    bare = call_rate(lambda: mujoco.mj_step(model, data, 100), 100, seconds)
    return ControllerBenchResult(update_s, rates, 1.0 / bare)
