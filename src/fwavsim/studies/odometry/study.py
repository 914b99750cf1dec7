"""The odometry study (the seed paper's section IV-D, Tables IV and V, Fig. 9):
``fwavsim study odometry``.

Flights (:data:`MOTIONS`, on the ``odometry`` preset): the default vehicle under pid-gs
flies a figure-eight 1 m up, in a textured room and outdoors, at two motion levels. Each
cell flies ``seeds`` episodes. Every flight also records what its motion was
(:func:`motion_stats`: speeds, body rates, the turbulence), so the levels are numbers.

Pipelines on every flight, each in a process of its own (:mod:`.lidar`):

* LiDAR: ``kiss-icp``, ``genz-icp`` and ``rko-lio`` (LiDAR-inertial), on the episode's
  scans with each point's time;
* visual-inertial: ``vio`` (:mod:`.vio`, GTSAM), on the episode's EuRoC export.

Scored by :mod:`.eval` (ATE after SE(3) alignment, drift per second of flight,
ms per scan or frame, failures counted).

Ablations, on the high-motion cells (what only a simulator can show, on the same flight:
the seed gives the same trajectory whatever the sensors record):

* ``lidar-instant``: the LiDAR pipelines on instantaneous scans (no motion distortion)
  instead of sweeps;
* ``camera-global``: the VIO on a global-shutter camera without motion blur instead of
  the rolling shutter with blur;
* ``+smooth-imu``: RKO-LIO and the VIO on the same flight's IMU with the wingbeat
  vibration taken out (:func:`smooth_imu`), beside the IMU as recorded.

Outputs under ``DIR``: the runner's ``results.csv`` / ``table.json`` (one row per flight,
``<run>_<metric>`` columns), ``estimates/<cell>/<episode>/<run>.tum`` (every estimate,
in the TUM format ``evo`` reads), ``results.json`` (rows, summary, motion levels, the
paper's numbers, machine, wall times), ``table.md`` (Tables IV and V beside the paper's,
the ablations and the motion levels) and ``figures/`` (Fig. 9).
"""

from __future__ import annotations

import copy
import json
import multiprocessing
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from fwavsim import _json
from fwavsim.io.export import sensor_mounts
from fwavsim.io.reader import Episode
from fwavsim.studies.odometry.eval import score, sensor_poses
from fwavsim.studies.odometry.lidar import LIDAR_PIPELINES, SCENE_SETTINGS
from fwavsim.studies.runner import Cell, machine_info, run_study, write_file, write_text

SCENES = ("room", "outdoor")
PIPELINES = (*LIDAR_PIPELINES, "vio")
VARIANTS = ("nominal", "lidar-instant", "camera-global")
SMOOTH = "+smooth-imu"  # the suffix of a run on the IMU without the wingbeat vibration
SMOOTH_PIPELINES = ("rko-lio", "vio")

# The motion levels: the figure-eight (half-extents [m], lap [s]) and the wind of each
# scene (mean [m/s], turbulence sigma per component [m/s]). Peak speed and acceleration of
# the figures: low 0.74 m/s, 0.58 m/s^2; high 2.2 m/s, 3.5 m/s^2.
MOTIONS: dict[str, dict] = {
    "low": {
        "half_extents_m": [1.0, 0.5],
        "period_s": 12.0,
        "wind": {"room": (0.0, 0.05), "outdoor": (1.0, 0.15)},
    },
    "high": {
        "half_extents_m": [1.5, 0.75],
        "period_s": 6.0,
        "wind": {"room": (0.5, 0.3), "outdoor": (3.0, 0.45)},
    },
}
# The outdoor area: trees, buildings and posts within a 40 m x 40 m square.
OUTDOOR_SCENE = {
    "type": "outdoor",
    "room_size_m": [40.0, 40.0, 12.0],
    "trees": 30,
    "buildings": 4,
    "posts": 12,
}
# The paper's Tables IV (VINS-Fusion) and V (FAST-LIO2): mean and std over its runs,
# scene not stated.
PAPER = {
    "vio": {
        "label": "VINS-Fusion (paper, Table IV)",
        "low": {"ate_m": (0.28, 0.05), "drift_m_s": (0.04, 0.01), "ms": (22.1, 1.8)},
        "high": {"ate_m": (0.52, 0.12), "drift_m_s": (0.09, 0.03), "ms": (24.3, 2.1)},
    },
    "lio": {
        "label": "FAST-LIO2 (paper, Table V)",
        "low": {"ate_m": (0.15, 0.03), "drift_m_s": (0.02, 0.01), "ms": (35.2, 2.8)},
        "high": {"ate_m": (0.28, 0.07), "drift_m_s": (0.05, 0.02), "ms": (38.1, 3.2)},
    },
}
LABELS = {
    "kiss-icp": "KISS-ICP 1.3.0 (LiDAR)",
    "genz-icp": "GenZ-ICP 0.3.2 (LiDAR)",
    "rko-lio": "RKO-LIO 0.4.0 (LiDAR-inertial)",
    "vio": "GTSAM VIO (ours, mono)",
}
METRICS = ("ate_m", "drift_m_s", "rot_drift_deg_s", "ms", "failed")
# The first wingbeats after the start settle the vehicle (body rates of 300 deg/s below
# the wingbeat band for ~0.3 s): left out of the motion statistics.
MOTION_SKIP_S = 0.5
# The VIO starts from the true pose and velocity at its first frame: a flapping vehicle is
# never at rest, so the static start (gravity from the mean accelerometer over 0.3 s) is
# off by the wingbeat's rectified vibration (11.5 deg on a room flight's first 0.3 s;
# 1.8 deg over 0.6 s), which no later frame corrects.
VIO_PARAMS_INIT = "groundtruth"
# The VIO's settings beyond its defaults, tuned on a flight outside the study (seed 99,
# room, low motion, 10 s; ATE after each step): the rolling shutter compensated with the
# camera's readout (camera_info.json) and the gyro (3.6 -> 1.8 m), 10x the datasheet IMU
# noise (13.4 -> 3.6 m: the wingbeat's +-60 m/s^2 vibration leaves preintegration errors far
# above the sensor's own noise), 2 px feature noise and a 10 px outlier threshold (1.8 ->
# 0.26 m: rolling-shutter bands and blur the compensation leaves).
VIO_TUNED = {"imu_noise_scale": 10.0, "pixel_sigma": 2.0, "outlier_px": 10.0}
# The wingbeat band taken out of the IMU in the smooth-IMU ablation: above this fraction of
# the trim's wingbeat frequency.
SMOOTH_CUTOFF_FRACTION = 0.4


@dataclass(frozen=True)
class OdometrySettings:
    """What the study flies and runs: scenes, motion levels, seeds, flight duration [s],
    whether the ablations run, the pipelines, and the processes running them."""

    scenes: tuple[str, ...] = SCENES
    motions: tuple[str, ...] = ("low", "high")
    seeds: int = 3
    duration_s: float = 20.0
    ablations: bool = True
    pipelines: tuple[str, ...] = PIPELINES
    workers: int = 1


def variant_sensors(sensors: dict, variant: str) -> dict:
    """The sensor tables (TOML-shaped) of ablation ``variant`` of ``sensors``: only the
    sensors it changes, with the IMU."""
    s = copy.deepcopy(sensors)
    if variant == "lidar-instant":
        s["lidar"]["mode"], s["camera"] = "instantaneous", None
    elif variant == "camera-global":
        s["camera"].update(readout_s=0.0, bands=1, blur="off")
        s["lidar"] = None
    elif variant != "nominal":
        raise ValueError(f"unknown variant {variant!r}: choose from {VARIANTS}")
    return s


def odometry_cells(base: dict, settings: OdometrySettings) -> list[Cell]:
    """The study's cells on the episode table ``base`` (TOML-shaped): every scene and
    motion level, flown as recorded (``nominal``) and, with ablations, at high motion
    with the ``lidar-instant`` and ``camera-global`` sensors."""
    from fwavsim.config.loader import episode_from_dict

    cells = []
    for scene in settings.scenes:
        for motion in settings.motions:
            m = MOTIONS[motion]
            mean, sigma = m["wind"][scene]
            table = copy.deepcopy(base)
            table["duration_s"] = settings.duration_s
            table["reference"]["figure_eight"].update(
                half_extents_m=m["half_extents_m"], period_s=m["period_s"]
            )
            table["wind"] = {
                "type": "fractal",
                "speed_m_s": mean,
                "sigma_m_s": sigma,
                "direction_range_deg": [0.0, 360.0],
            }
            if scene == "outdoor":
                keep = {
                    k: base["scene"][k] for k in ("dynamic_objects", "keep_out_m", "appearance")
                }
                table["scene"] = {**OUTDOOR_SCENE, **keep}
            variants = ["nominal"]
            if settings.ablations and motion == "high":
                variants += ["lidar-instant", "camera-global"]
            for variant in variants:
                t = {**table, "sensors": variant_sensors(table["sensors"], variant)}
                cells.append(
                    Cell(
                        {"scene": scene, "motion": motion, "variant": variant}, episode_from_dict(t)
                    )
                )
    return cells


def smooth_imu(ep: Episode, cutoff_hz: float | None = None) -> dict[str, np.ndarray]:
    """The episode's IMU table with the wingbeat vibration taken out of ``ax..gz``: the
    recorded signal minus the part of the noise-free signal (``true_*``) above
    ``cutoff_hz`` (default SMOOTH_CUTOFF_FRACTION of the trim's wingbeat frequency; a
    zero-phase 4th-order Butterworth), so the sensor's noise, bias and the flight's own
    motion stay as recorded."""
    from scipy.signal import butter, sosfiltfilt

    imu = dict(ep.table("imu"))
    if cutoff_hz is None:
        cutoff_hz = SMOOTH_CUTOFF_FRACTION * ep.meta["trim"]["command"]["frequency_hz"]
    rate = 1e6 / float(np.median(np.diff(imu["t_us"])))
    sos = butter(4, cutoff_hz, fs=rate, output="sos")
    for c in ("ax", "ay", "az", "gx", "gy", "gz"):
        true = imu[f"true_{c}"]
        imu[c] = imu[c] - (true - sosfiltfilt(sos, true))
    return imu


def motion_stats(ep: Episode) -> dict:
    """How the flight moved: mean and peak speed [m/s]; the body rate [deg/s] split at
    SMOOTH_CUTOFF_FRACTION of the wingbeat frequency into the flight's own rotation
    (RMS and peak below it) and the wingbeat rocking (RMS above it); the turbulence
    intensity the episode met [m/s]; all after the start's transient (MOTION_SKIP_S)."""
    from scipy.signal import butter, sosfiltfilt

    s = ep.table("state")
    speed = np.linalg.norm(np.column_stack([s["vx"], s["vy"], s["vz"]]), axis=1)
    w = np.degrees(np.column_stack([s["wx"], s["wy"], s["wz"]]))
    keep = s["t_us"] >= 1e6 * MOTION_SKIP_S
    speed, w = speed[keep], w[keep]
    rate_hz = 1e6 / float(np.median(np.diff(s["t_us"])))
    cutoff = SMOOTH_CUTOFF_FRACTION * ep.meta["trim"]["command"]["frequency_hz"]
    slow = sosfiltfilt(butter(4, cutoff, fs=rate_hz, output="sos"), w, axis=0)
    own, rocking = np.linalg.norm(slow, axis=1), np.linalg.norm(w - slow, axis=1)
    return {
        "speed_mean_m_s": float(speed.mean()),
        "speed_max_m_s": float(speed.max()),
        "rate_rms_deg_s": float(np.sqrt(np.mean(own**2))),
        "rate_max_deg_s": float(own.max()),
        "rocking_rms_deg_s": float(np.sqrt(np.mean(rocking**2))),
        "turbulence_m_s": float(ep.meta["stats"].get("turbulence_sigma_m_s") or 0.0),
    }


def episode_runs(ep: Episode, pipelines) -> list[str]:
    """The runs an episode gets: the LiDAR pipelines where it has scans, the VIO where it
    has a camera, and the smooth-IMU runs on a nominal flight (both sensors)."""
    rows = ep.meta.get("rows", {})
    runs = [p for p in pipelines if p in LIDAR_PIPELINES and "lidar" in rows]
    if "vio" in pipelines and "camera" in rows:
        runs.append("vio")
    if "lidar" in rows and "camera" in rows:
        runs += [p + SMOOTH for p in SMOOTH_PIPELINES if p in pipelines]
    return runs


def _vio_params(readout_s: float = 0.0):
    from fwavsim.studies.odometry.vio import VioParams

    return VioParams(init=VIO_PARAMS_INIT, readout_s=readout_s, **VIO_TUNED)


def _vio_estimate(ep: Episode, imu: dict | None, workdir: Path) -> dict:
    """The VIO on the episode's EuRoC export (written under ``workdir``), on ``imu``
    instead of the recorded IMU where given."""
    import shutil

    from fwavsim.io.euroc import export_euroc, load_euroc
    from fwavsim.studies.odometry import vio

    mav0 = export_euroc(ep, workdir / "euroc")
    try:
        seq = load_euroc(mav0)
        if imu is not None:
            seq = replace(
                seq,
                imu_t_ns=imu["t_us"].astype(np.int64) * 1000,
                gyro_radps=np.column_stack([imu[c] for c in ("gx", "gy", "gz")]),
                accel_mps2=np.column_stack([imu[c] for c in ("ax", "ay", "az")]),
            )
        info = json.loads((ep.path / "camera" / "camera_info.json").read_text())
        r = vio.run_vio(seq, _vio_params(info["readout_s"]))
    finally:
        shutil.rmtree(workdir / "euroc", ignore_errors=True)
    poses = np.tile(np.eye(4), (len(r.t_ns), 1, 1))
    if len(r.t_ns):
        from scipy.spatial.transform import Rotation

        poses[:, :3, :3] = Rotation.from_quat(r.quat_xyzw).as_matrix()
        poses[:, :3, 3] = r.positions_m
    return {
        "t_us": np.asarray(r.t_ns) // 1000,
        "poses": poses,
        "ms": r.ms_per_frame,
        "error": "lost" if r.lost else "",
        "frames": r.frames,
        "lost": r.lost,
    }


def _estimate_task(run: str, episode_dir: str, scene: str, out: str) -> str:
    """One run in a fresh process (the pool's task): its estimate into ``out`` (npz:
    t_us, poses, ms, error, frames, lost), what the pipeline prints into ``out``.log."""
    import os

    log = os.open(f"{out}.log", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    for fd in (1, 2):  # the C++ pipelines print to the process's own stdout
        os.dup2(log, fd)
    ep = Episode(episode_dir)
    name, smooth = run.removesuffix(SMOOTH), run.endswith(SMOOTH)
    imu = smooth_imu(ep) if smooth else None
    if name == "vio":
        result = _vio_estimate(ep, imu, Path(out).parent / f".{run}")
    else:
        from fwavsim.studies.odometry.lidar import run_lidar

        e = run_lidar(name, episode_dir, SCENE_SETTINGS[scene], imu=imu)
        result = {
            "t_us": e.t_us,
            "poses": e.poses,
            "ms": e.ms,
            "error": e.error or "",
            "frames": len(ep.table("lidar")["t_us"]),
            "lost": e.error is not None,
        }
    write_file(Path(out), lambda p: np.savez(p, **result))
    return out


def _write_tum(path: Path, t_us: np.ndarray, poses: np.ndarray) -> None:
    """An estimate's (N, 4, 4) poses at ``t_us`` [us] as a TUM file, atomically."""
    from scipy.spatial.transform import Rotation

    from fwavsim.io.export import write_tum

    q = Rotation.from_matrix(poses[:, :3, :3]).as_quat() if len(poses) else np.zeros((0, 4))
    t_ns = np.asarray(t_us, dtype=np.int64) * 1000
    write_file(path, lambda p: write_tum(p, t_ns, poses[:, :3, 3], q))


class OdometryMetrics:
    """The runner's ``metrics``: every run of an episode (:func:`episode_runs`), ``workers``
    at a time in processes of their own, each estimate kept under ``DIR/estimates`` (and
    reused on ``--resume``), then scored against the ground truth."""

    def __init__(
        self,
        out: Path,
        settings: OdometrySettings,
        scene_of: dict[str, str],
        progress: Callable[[str], None],
    ):
        self.out, self.settings, self.scene_of, self.say = out, settings, scene_of, progress

    def __call__(self, ep: Episode) -> dict:
        cell = ep.path.parent.name
        where = self.out / "estimates" / cell / ep.path.name
        where.mkdir(parents=True, exist_ok=True)
        runs = episode_runs(ep, self.settings.pipelines)
        todo = [r for r in runs if not (where / f"{r}.npz").is_file()]
        self.say(f"{cell}/{ep.path.name}: {', '.join(todo) or 'estimates reused'}")
        if todo:
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(
                max(1, self.settings.workers), mp_context=context, max_tasks_per_child=1
            ) as pool:
                for f in [
                    pool.submit(
                        _estimate_task,
                        r,
                        str(ep.path),
                        self.scene_of[cell],
                        str(where / f"{r}.npz"),
                    )
                    for r in todo
                ]:
                    f.result()
        row = motion_stats(ep)
        mounts = sensor_mounts(ep.meta)
        for run in runs:
            with np.load(where / f"{run}.npz") as z:
                e = {k: z[k] for k in z.files}
            vio_run = run.startswith("vio")
            frame = mounts["imu"] if vio_run else mounts["lidar"]
            truth = sensor_poses(ep, e["t_us"], frame)
            _write_tum(where / f"{run}.tum", e["t_us"], e["poses"])
            m = score(
                e["poses"],
                truth,
                e["t_us"],
                frames=int(e["frames"]),
                ms=e["ms"],
                lost=bool(e["lost"]),
                scale=vio_run,
            )
            row.update({f"{run}_{k}": v for k, v in m.items()})
        return row


def run_odometry(
    base: dict,
    out: str | Path,
    settings: OdometrySettings,
    *,
    resume: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """The whole study into ``out`` (module docstring); returns results.json's content."""
    from fwavsim.studies.odometry.report import figure9, odometry_table

    out = Path(out)
    say = progress or (lambda _: None)
    unknown = [p for p in settings.pipelines if p not in PIPELINES]
    if unknown:
        raise ValueError(f"unknown pipelines {unknown}: choose from {', '.join(PIPELINES)}")
    started = time.perf_counter()
    cells = odometry_cells(base, settings)
    metrics = OdometryMetrics(out, settings, {c.slug: c.labels["scene"] for c in cells}, say)
    result = run_study(
        cells,
        out,
        seeds=settings.seeds,
        metrics=metrics,
        workers=settings.workers,
        resume=resume,
        progress=lambda e: say(f"flight {e['index']} {e['status']}"),
    )
    results = {
        "settings": asdict(settings),
        "motions": MOTIONS,
        "paper": PAPER,
        "labels": LABELS,
        "lidar_settings": {k: asdict(v) for k, v in SCENE_SETTINGS.items()},
        "vio_params": {**asdict(_vio_params()), "readout_s": "the camera's"},
        "machine": machine_info(torch_used=False),
        "wall_s": time.perf_counter() - started,
        "rows": result.rows,
        "table": result.table,
    }
    write_text(out / "results.json", _json.dumps(results, indent=1))
    write_text(out / "table.md", odometry_table(results))
    figure9(out, results)
    return results
