"""How cost grows with work (``fwavsim bench --scaling``), every curve measured in one run
against its bare baseline measured beside it:

- steps/s of the full step (:func:`fwavsim.diagnostics.bench.bench_step`'s (b)) against
  the strips per wing, with bare ``mj_step`` of each model;
- rays/s of a whole LiDAR scan (cast, noise, intensity, labels, boxes, files) against the
  rays per scan (VLP-16 channels, 256 to 4096 columns) in the furnished room, and against
  the scene's geom count (boxes scattered around the sensor), with bare ``mj_multiRay``
  of the same rays;
- frames/s of the camera (RGB, and RGB with noise and auto-exposure) against the
  resolution, with a bare ``mujoco.Renderer`` render of the same camera.

:func:`plot_scaling` draws the three as one PNG figure.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

STRIPS = (4, 8, 12, 16, 24, 32, 48)
COLUMNS = (256, 512, 1024, 2048, 4096)
BOXES = (0, 16, 64, 256, 1024)
RESOLUTIONS = ((160, 120), (320, 240), (640, 480), (1280, 720))


@dataclass
class ScalingResult:
    """Rows of (work, ours, bare) per curve: steps/s by strips per wing, rays/s by rays
    per scan and by geom count, frames/s by pixels (with the RGB + noise + auto-exposure
    rate as a fourth entry)."""

    strips: list[tuple[int, float, float]] = field(default_factory=list)
    rays: list[tuple[int, float, float]] = field(default_factory=list)
    geoms: list[tuple[int, float, float]] = field(default_factory=list)
    frames: list[tuple[str, float, float, float]] = field(default_factory=list)


@dataclass
class _Point:
    """One point of a curve: its work, the two calls and the units each call does."""

    work: int
    ours: object
    ours_units: int
    bare: object
    bare_units: int
    between: object = None  # run after each round (keep a falling vehicle near its start)
    finish: object = None  # run inside our call's time at its end (see call_rate)


def _interleaved(points: list[_Point], seconds: float, rounds: int, batch: int):
    """(work, ours, bare) rates of every point, best of ``rounds``, every point measured
    once a round (a slow spell of the machine costs each point one round, not a point all
    of its rounds)."""
    from fwavsim.diagnostics.bench import call_rate

    best = [[0.0, 0.0] for _ in points]
    for _ in range(rounds):
        for b, p in zip(best, points):
            b[0] = max(b[0], call_rate(p.ours, p.ours_units, seconds, batch, p.finish))
            b[1] = max(b[1], call_rate(p.bare, p.bare_units, seconds, batch))
            if p.between is not None:
                p.between()
    return [(p.work, *b) for p, b in zip(points, best)]


def scaling_strips(
    vehicle: str, seconds: float, rounds: int, strips=STRIPS
) -> list[tuple[int, float, float]]:
    """(strips per wing, full steps/s, bare mj_step steps/s) for each of ``strips``."""
    from fwavsim.config.loader import load_vehicle, vehicle_with
    from fwavsim.diagnostics.bench import CHUNK, _episode_like
    from fwavsim.sim.simulator import Simulator
    from fwavsim.vehicle.builder import build_vehicle

    base = load_vehicle(vehicle)
    points = []
    for n in strips:
        sim = Simulator(build_vehicle(vehicle_with(base, {"aero": {"n_strips": n}}), ground=False))
        sim.run(100)
        data = mujoco.MjData(sim.model)

        def restart(sim=sim, data=data):
            sim.reset()
            mujoco.mj_resetData(sim.model, data)
            data.qpos[:], data.ctrl[:] = sim.data.qpos, sim.data.ctrl

        def step(model=sim.model, data=data):
            mujoco.mj_step(model, data)

        restart()
        points.append(_Point(n, _episode_like(sim), CHUNK, step, 1, restart))
    return _interleaved(points, seconds, rounds, batch=25)


def _lidar_point(work: int, sim, lidar) -> _Point:
    """Whole scans of ``lidar`` and bare mj_multiRay of the same rays (bench.lidar_calls)."""
    from fwavsim.diagnostics.bench import lidar_calls

    ours, bare, files, n = lidar_calls(sim, lidar)
    return _Point(work, ours, n, bare, n, finish=files)


def _room_sim():
    from fwavsim.config.schema import EpisodeConfig
    from fwavsim.diagnostics.bench import room_hover
    from fwavsim.pipeline import build_episode

    setup = build_episode(EpisodeConfig.model_validate(room_hover(duration_s=1.0)))
    setup.sim.run(10)
    return setup.sim


def scaling_rays(seconds: float, rounds: int, columns=COLUMNS) -> list[tuple[int, float, float]]:
    """(rays per scan, ours, bare rays/s): a 16-channel scan of each of ``columns``
    columns in the furnished room."""
    from fwavsim.config.schema import LidarConfig
    from fwavsim.pipeline import make_lidar

    sim = _room_sim()
    points = [
        _lidar_point(
            16 * n,
            sim,
            make_lidar(LidarConfig(preset="vlp-16", columns=n), sim.dt, np.random.default_rng(0)),
        )
        for n in columns
    ]
    return _interleaved(points, seconds, rounds, batch=1)


def scattered_boxes(n: int, seed: int = 0):
    """A scene of ``n`` boxes (0.2-1 m) scattered 1.5-15 m around the origin."""
    from fwavsim.world.scene import BOX, Part, Scene, SceneObject

    rng = np.random.default_rng(seed)
    scene = Scene(spawn=(0.0, 0.0, 1.0))
    for i in range(n):
        r, a = rng.uniform(1.5, 15.0), rng.uniform(0.0, 2.0 * np.pi)
        half = tuple(rng.uniform(0.1, 0.5, 3))
        pos = (r * np.cos(a), r * np.sin(a), half[2] + rng.uniform(0.0, 2.0))
        scene.add(SceneObject(f"box{i}", "obstacle", [Part(BOX, half)], pos))
    return scene


def scaling_geoms(seconds: float, rounds: int, boxes=BOXES) -> list[tuple[int, float, float]]:
    """(geoms in the model, ours, bare rays/s): a 16 x 1024 scan among each of ``boxes``
    scattered boxes."""
    from fwavsim.config import load_episode
    from fwavsim.config.schema import LidarConfig
    from fwavsim.pipeline import make_lidar
    from fwavsim.sim.simulator import Simulator
    from fwavsim.vehicle.builder import build_vehicle

    vehicle = load_episode().vehicle
    points = []
    for n in boxes:
        sim = Simulator(build_vehicle(vehicle, scene=scattered_boxes(n)))
        sim.run(10)
        lidar = make_lidar(
            LidarConfig(preset="vlp-16", columns=1024), sim.dt, np.random.default_rng(0)
        )
        points.append(_lidar_point(sim.model.ngeom, sim, lidar))
    return _interleaved(points, seconds, rounds, batch=1)


def scaling_frames(
    seconds: float, rounds: int, resolutions=RESOLUTIONS
) -> list[tuple[str, float, float, float]]:
    """(``WxH``, RGB frames/s, bare frames/s, RGB + noise + auto-exposure frames/s) at
    each of ``resolutions`` in the furnished room."""
    from fwavsim.diagnostics.bench import bench_camera

    rows = []
    for w, h in resolutions:
        cam = bench_camera(seconds, rounds, w, h, only=("RGB", "RGB + noise + auto-exposure"))
        rows.append(
            (
                f"{w}x{h}",
                cam.variants["RGB"],
                cam.bare_fps,
                cam.variants["RGB + noise + auto-exposure"],
            )
        )
    return rows


def bench_scaling(
    vehicle: str = "fwavsim-default", seconds: float = 1.0, rounds: int = 3, progress=None
) -> ScalingResult:
    """All four curves (``progress(text)`` is told which one runs)."""
    say = progress or (lambda text: None)
    out = ScalingResult()
    say("steps/s against strips per wing")
    out.strips = scaling_strips(vehicle, seconds, rounds)
    say("rays/s against rays per scan")
    out.rays = scaling_rays(seconds, rounds)
    say("rays/s against the scene's geoms")
    out.geoms = scaling_geoms(seconds, rounds)
    say("frames/s against resolution")
    out.frames = scaling_frames(max(seconds, 1.0), max(1, rounds - 1))
    return out


def _pixels(resolution: str) -> int:
    w, h = resolution.split("x")
    return int(w) * int(h)


def plot_scaling(r: ScalingResult, path: str | Path, title: str = "") -> Path:
    """The four curves, ours and bare (dashed) with the ratio on a second axis, as PNG."""
    import matplotlib

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt
    from matplotlib import ticker

    fig, axes = plt.subplots(1, 4, figsize=(17, 4))
    panels = (
        (r.strips, "strips per wing", "steps/s", False),
        (r.rays, "rays per scan", "rays/s", True),
        (r.geoms, "geoms in the model", "rays/s", True),
        (
            [(_pixels(res), ours, bare) for res, ours, bare, _ in r.frames],
            "pixels per frame",
            "frames/s",
            True,
        ),
    )
    for ax, (rows, xlabel, ylabel, logx) in zip(axes, panels):
        x = np.array([row[0] for row in rows], float)
        ours, bare = np.array([row[1] for row in rows]), np.array([row[2] for row in rows])
        ax.plot(x, ours, "o-", label="fwavsim")
        ax.plot(x, bare, "s--", label="bare MuJoCo")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_yscale("log")
        if logx:
            ax.set_xscale("log")
            ax.xaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
            ax.xaxis.set_minor_formatter(ticker.NullFormatter())
        twin = ax.twinx()
        twin.plot(x, ours / bare, "k:", marker=".", label="ratio")
        twin.set_ylim(0.0, max(1.1, 1.05 * float(np.max(ours / bare))))
        twin.set_ylabel("ratio to bare (dotted)")
        ax.set_title(f"{ylabel} by {xlabel}")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="lower left")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
