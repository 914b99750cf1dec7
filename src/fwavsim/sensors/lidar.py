"""A LiDAR from MuJoCo ray casting (``mj_multiRay``), auto-labelled from the scene.

Patterns (directions in the sensor frame: x forward, y left, z up; FLU like the body):

* spinning multi-channel (``vlp-16``, ``os1-64``, ``os-128`` or given channels, vertical
  FOV, columns per revolution): a column of ``channels`` rays every ``1 / (columns
  rate)`` s, azimuth sweeping once per scan;
* ``livox-avia``: a non-repetitive rosette, the sum of two counter-rotating circles of
  radii ``A1`` and ``A2`` at incommensurate rates (Risley prisms), forward-looking, the
  pattern continuing from scan to scan so coverage grows with integration time;
* ``user``: given azimuth/elevation lists (and optional time offsets).

Modes: ``instantaneous`` (the seed paper: every ray of a scan from the pose at the scan
tick) or ``sweep`` (each ray at its own time, in slices of ``sweep_slice_s`` on physics
ticks, from the sensor pose then: motion distortion, and per-point time offsets).

Times. A scan's ``t_us`` (its index row) is the time of its first rays and of its index
pose, and a point's time is ``t_us + time_offset_s`` (the point in the sensor frame at
that time). Instantaneous: every ray at the scan tick ``offset_s + j / rate_hz``, ``j >=
1`` (the first one period in), every offset 0. Sweep: the rays whose pattern times fall in
slice ``k`` of scan ``j >= 0`` (``[offset_s + j / rate_hz + k sweep_slice_s``, one slice
on)) are cast at the slice's end, so ``t_us`` is the first slice's end, ``offset_s + j /
rate_hz + sweep_slice_s`` (the first scan at one slice), and the offsets run over ``[0,
period - sweep_slice_s]``. Each scan records the sensor pose of every cast, the pose its
rays left from (``LidarScan.poses``), so :func:`fwavsim.io.deskew.deskew` moves its
points to the sensor frame at ``t_us`` exactly; its boxes are in that frame, a moving
object's at the cast nearest the mean time of its points.

Per return: range ``d + N(0, sigma^2)`` within [min, max] range; intensity
``reflectivity x |cos(incidence)|`` (diffuse: the object's reflectivity, the angle
between the ray and the surface normal); instance and class of the geom hit. Return
model (seed paper III-D: fewer returns in turbulence and at high angle of attack), each
ray kept with probability
``p = p0 exp(-k_turb sigma_turb) exp(-k_rate |omega|) exp(-k_aoa max(0, |alpha| - alpha0))``,
``sigma_turb`` the local turbulence intensity [m/s], ``omega`` the body rate [rad/s],
``alpha`` the angle between the body x axis and the air-relative velocity (0 below 0.5 m/s
airspeed); off by default (p = 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from numba import njit

from fwavsim.sensors.base import SensorClock
from fwavsim.sensors.samples import LidarScan
from fwavsim.sensors.streams import LOW16, counter_bits, frame_seed, normal_table
from fwavsim.sim.seeding import substream_key
from fwavsim.world.build import SCENE_GROUP


@dataclass(frozen=True)
class LidarPattern:
    """Ray directions (n, 3) in the sensor frame (unit), their time offsets (n,) [s] in
    the scan and ring / channel numbers (n,); ``period_s`` the scan period."""

    directions: np.ndarray
    time_offset_s: np.ndarray
    ring: np.ndarray
    period_s: float


def unit_vectors(azimuth: np.ndarray, elevation: np.ndarray) -> np.ndarray:
    """Unit vectors (n, 3) at ``azimuth`` (from +x towards +y) and ``elevation`` [rad]."""
    ce = np.cos(elevation)
    return np.stack([ce * np.cos(azimuth), ce * np.sin(azimuth), np.sin(elevation)], axis=1)


def spinning_pattern(
    channels: int, fov_deg: tuple[float, float], columns: int, rate_hz: float
) -> LidarPattern:
    """A spinning multi-channel pattern: ``columns`` azimuths per scan (starting forward,
    counter-clockwise seen from above), ``channels`` elevations over ``fov_deg``."""
    period = 1.0 / rate_hz
    col = np.repeat(np.arange(columns), channels)
    ring = np.tile(np.arange(channels), columns)
    elevation = np.radians(np.linspace(fov_deg[0], fov_deg[1], channels))[ring]
    azimuth = 2 * math.pi * col / columns
    return LidarPattern(unit_vectors(azimuth, elevation), col * period / columns, ring, period)


def rosette_pattern(
    points: int, rate_hz: float, fov_deg: float = 70.0, f1_hz: float = 113.1, f2_hz: float = -71.3
) -> LidarPattern:
    """A non-repetitive rosette of ``points`` rays per scan within a cone of full angle
    ``fov_deg``: deflection = A (e^{i 2 pi f1 t} + e^{i 2 pi f2 t}) / 2 [rad], looking
    along +x. The time argument is absolute, so successive scans differ (see
    :meth:`LidarSensor._scan_rays`)."""
    period = 1.0 / rate_hz
    t = np.arange(points) * period / points
    return LidarPattern(np.zeros((points, 3)), t, np.zeros(points, dtype=int), period)


def _rosette_directions(t: np.ndarray, fov_deg: float, f1: float, f2: float) -> np.ndarray:
    a = math.radians(fov_deg) / 4.0  # two circles of radius A/2 each reach A/2 + A/2
    dy = a * (np.cos(2 * math.pi * f1 * t) + np.cos(2 * math.pi * f2 * t))
    dz = a * (np.sin(2 * math.pi * f1 * t) + np.sin(2 * math.pi * f2 * t))
    v = np.stack([np.ones_like(t), np.tan(dy), np.tan(dz)], axis=1)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


LIDAR_PRESETS = {
    # Velodyne VLP-16: 16 channels over -15..+15 deg, 0.2 deg at 10 Hz, 100 m, +-3 cm.
    "vlp-16": {
        "channels": 16,
        "vertical_fov_deg": (-15.0, 15.0),
        "columns": 1800,
        "max_range_m": 100.0,
        "range_noise_m": 0.015,
    },
    # Ouster OS1-64: 64 channels over -22.5..+22.5 deg, 1024 columns, 120 m.
    "os1-64": {
        "channels": 64,
        "vertical_fov_deg": (-22.5, 22.5),
        "columns": 1024,
        "max_range_m": 120.0,
        "range_noise_m": 0.015,
    },
    # Ouster OS-128 class: 128 channels, 2048 columns.
    "os-128": {
        "channels": 128,
        "vertical_fov_deg": (-22.5, 22.5),
        "columns": 2048,
        "max_range_m": 120.0,
        "range_noise_m": 0.015,
    },
    # Livox Avia-like rosette: 70 deg circular FOV, 240 000 points/s.
    "livox-avia": {
        "rosette_fov_deg": 70.0,
        "points_per_s": 240_000,
        "max_range_m": 190.0,
        "range_noise_m": 0.02,
    },
}

SCAN_COLUMNS = ["scan", "points", "boxes", "px", "py", "pz", "qw", "qx", "qy", "qz"]


@dataclass(frozen=True)
class ReturnModel:
    """The return probability of the module docstring (all gains >= 0)."""

    p0: float = 1.0
    k_turbulence: float = 0.0  # 1/(m/s)
    k_rate: float = 0.0  # 1/(rad/s)
    k_aoa: float = 0.0  # 1/rad
    aoa_threshold_rad: float = math.radians(20.0)

    @property
    def active(self) -> bool:
        """Whether any ray can be dropped."""
        return self.p0 < 1.0 or self.k_turbulence > 0 or self.k_rate > 0 or self.k_aoa > 0

    def probability(self, sigma_turb: float, rate: float, aoa: float) -> float:
        """Return probability at turbulence ``sigma_turb`` [m/s], body rate [rad/s], AoA [rad]."""
        return self.p0 * math.exp(
            -self.k_turbulence * sigma_turb
            - self.k_rate * rate
            - self.k_aoa * max(0.0, abs(aoa) - self.aoa_threshold_rad)
        )


class LidarSensor:
    """The LiDAR as a :class:`~fwavsim.sensors.base.Sensor` of stream ``lidar`` (the scan
    index: one row per scan, stamped ``t_us`` = the time of its first rays (module
    docstring, Times), with its number, point and box counts and the sensor pose in the
    world at ``t_us``), handing out each scan with its row as a
    :class:`~fwavsim.sensors.samples.LidarScan` (:meth:`pop_samples`): its returns, the
    sensor pose of each cast and the oriented box of every object hit, from the scene's
    ground truth (a static object's pose, a moving object's at the cast nearest the mean
    time of its points), in the sensor frame at ``t_us``.
    """

    name = "lidar"
    columns = SCAN_COLUMNS

    def __init__(
        self,
        pattern: LidarPattern,
        *,
        dt_s: float,
        offset_s: float = 0.0,
        mount=((0.0, 0.0, 0.02), (0.0, 0.0, 0.0)),
        sweep: bool = False,
        sweep_slice_s: float = 1e-3,
        min_range_m: float = 0.1,
        max_range_m: float = 100.0,
        range_noise_m: float = 0.0,
        returns: ReturnModel | None = None,
        rng: np.random.Generator,
        rosette: tuple[float, float, float] | None = None,
    ):
        self.pattern, self.dt, self.sweep = pattern, dt_s, sweep
        scan = SensorClock.from_rate(1.0 / pattern.period_s, offset_s, dt_s)
        self.scan_ticks = scan.period_ticks
        if sweep:
            slice_clock = SensorClock.from_rate(1.0 / sweep_slice_s, 0.0, dt_s)
            if scan.period_ticks % slice_clock.period_ticks:
                raise ValueError("sweep_slice_s must divide the scan period")
            self.slice_ticks = slice_clock.period_ticks
            # A slice sample at tick k casts the rays of [k - slice, k) of its scan.
            self.clock = SensorClock(self.slice_ticks, scan.offset_ticks)
        else:
            self.slice_ticks = self.scan_ticks
            self.clock = scan
        self.mount_pos = np.asarray(mount[0], float)
        q = np.zeros(4)
        mujoco.mju_euler2Quat(q, np.radians(np.asarray(mount[1], float)), "XYZ")
        self.mount_rot = np.zeros(9)
        mujoco.mju_quat2Mat(self.mount_rot, q)
        self.mount_rot = self.mount_rot.reshape(3, 3)
        self.min_range, self.max_range, self.noise = min_range_m, max_range_m, range_noise_m
        self.returns = returns or ReturnModel()
        self.rosette = rosette  # (fov_deg, f1, f2) for the rosette pattern
        # Range noise and dropped returns are drawn in the returns pass (sensors.streams),
        # a stream per cast, keyed by ``rng``'s seed (nothing is drawn from ``rng`` itself).
        self._key = np.uint64(substream_key(rng, "returns"))
        self._groups = np.zeros(6, dtype=np.uint8)
        self._groups[SCENE_GROUP] = 1  # the scene and the ground; never the vehicle
        # Ray-cast buffers, reused by every cast (a sweep slice uses their first rows).
        n = len(pattern.time_offset_s)
        self._world, self._dist = np.zeros((n, 3)), np.zeros(n)
        self._geom, self._normal = np.zeros(n, dtype=np.int32), np.zeros(3 * n)

    def reset(self) -> None:
        """Back to the episode's start: scan 0, no casts."""
        self._scan = 0
        self._parts: list[dict] = []
        self._samples: list[LidarScan] = []
        self._casts = 0
        self._scan_start: int | None = None  # sweep: the first tick of the scan being cast
        self._poses: list[tuple[float, ...]] = []  # per cast of the scan: LidarScan.poses
        # (position, rotation) of the scan's first cast: its index pose, its boxes' frame
        self._start_pose: tuple[np.ndarray, np.ndarray] | None = None
        self._moving_boxes: list[np.ndarray] = []  # sweep, per cast: moving objects' boxes
        self._moving = np.zeros(0, dtype=np.int64)  # rows of the moving objects' boxes
        self._counts = np.zeros(0, dtype=np.int64)  # points per instance in this scan

    # ------------------------------------------------------------------ geometry
    def sensor_pose(self, sim) -> tuple[np.ndarray, np.ndarray]:
        """(position [m], rotation sensor-to-world) now."""
        d, fus = sim.data, sim.vehicle.body_fuselage
        rot = d.xmat[fus].reshape(3, 3)
        if not sim.vehicle.fixed_base:  # qpos is current after mj_step2; xpos lags a step
            q = sim.data.qpos[3:7]
            m = np.zeros(9)
            mujoco.mju_quat2Mat(m, q / np.linalg.norm(q))
            rot = m.reshape(3, 3)
            origin = sim.data.qpos[0:3]
        else:
            origin = d.xpos[fus]
        return origin + rot @ self.mount_pos, rot @ self.mount_rot

    def _rays(self, lo_tick: int, hi_tick: int) -> np.ndarray:
        """Indices of the pattern's rays with time offsets in [lo, hi) ticks of the scan."""
        off = self.pattern.time_offset_s / self.dt
        return np.nonzero((off >= lo_tick - 1e-9) & (off < hi_tick - 1e-9))[0]

    def _directions(self, idx: np.ndarray | None, scan_start_s: float) -> np.ndarray:
        """Sensor-frame directions of rays ``idx`` (None: all)."""
        if self.rosette is None:
            return self.pattern.directions if idx is None else self.pattern.directions[idx]
        if idx is None:
            idx = np.arange(len(self.pattern.time_offset_s))
        fov, f1, f2 = self.rosette
        return _rosette_directions(scan_start_s + self.pattern.time_offset_s[idx], fov, f1, f2)

    def _cast(self, sim, idx: np.ndarray, t_offset: float, scan_start_s: float) -> dict:
        """Cast rays ``idx`` (None: all) from the sensor pose now, ``t_offset`` [s] after
        the scan's first cast, recording the pose (and, in a sweep, the moving objects'
        boxes); the returns."""
        pos, rot = self.sensor_pose(sim)
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, rot.reshape(-1))
        if not self._poses:
            self._start_pose = (pos, rot)
        self._poses.append((t_offset, *pos, *q))
        local = self._directions(idx, scan_start_s)
        n = len(local)
        world, dist, geom = self._world[:n], self._dist[:n], self._geom[:n]
        normal = self._normal[: 3 * n]
        _rotate(local, rot, world)
        mujoco.mj_multiRay(
            sim.model,
            sim.data,
            pos,
            world.reshape(-1),
            self._groups,
            1,
            -1,
            geom,
            dist,
            normal,
            n,
            self.max_range,
        )
        scene = sim.vehicle.scene
        if self.sweep and self._moving.size:  # the geometry these rays hit
            self._moving_boxes.append(scene.boxes(sim.data, self._moving))
        p = 1.0
        if self.returns.active:
            state = sim.base_state()
            p = self.returns.probability(
                sim.turbulence_intensity_m_s,
                float(np.linalg.norm(state.angular_velocity_rad_s)),
                _angle_of_attack(sim, state),
            )
        seed = np.uint64(frame_seed(self._key, self._casts))
        self._casts += 1
        ring = self.pattern.ring if idx is None else self.pattern.ring[idx]
        points = np.empty((n, 4), np.float32)
        extra = np.empty((n, 4), np.float32)
        label = np.empty(n, np.uint32)
        if self._counts.size != len(scene.body) + 1:  # instance ids run 1..objects
            self._counts = np.zeros(len(scene.body) + 1, dtype=np.int64)
        k = _returns(
            local,
            world,
            geom,
            dist,
            normal,
            seed,
            self.noise,
            p,
            normal_table(),
            self.min_range,
            self.max_range,
            scene.geom_reflectivity,
            scene.geom_instance,
            scene.geom_class,
            ring,
            t_offset,
            points,
            extra,
            label,
            self._counts,
        )
        return {"points": points[:k], "extra": extra[:k], "label": label[:k]}

    # ------------------------------------------------------------------ sampling
    def sample(self, sim):
        """Cast this tick's rays; at the end of a scan, queue its sample and return its
        index row (None in between, in sweep mode), stamped (``row_tick``) at its first
        rays' tick: instantaneous, this tick; sweep, the first slice's end."""
        tick = sim.tick
        if not self.sweep:
            self._poses = []
            self._parts = [self._cast(sim, None, 0.0, tick * self.dt)]
            return self._finish(sim, tick, sim.vehicle.scene.boxes(sim.data))
        # Sweep: this sample (at tick) is the slice [tick - slice, tick) of its scan; the
        # rays are cast from the pose at the slice's end tick.
        start_tick = tick - self.slice_ticks
        k = (start_tick - self.clock.offset_ticks) % self.scan_ticks
        if k == 0:
            self._parts, self._poses, self._moving_boxes = [], [], []
            self._scan_start = start_tick
            scene = sim.vehicle.scene
            self._start_boxes = scene.boxes(sim.data)
            self._moving = np.array([o.instance_id - 1 for o in scene.scene.dynamic], np.int64)
        if self._scan_start is None:
            return None
        idx = self._rays(k, k + self.slice_ticks)
        t_off = (tick - self._scan_start - self.slice_ticks) * self.dt  # from the first cast
        self._parts.append(self._cast(sim, idx, t_off, self._scan_start * self.dt))
        if k + self.slice_ticks < self.scan_ticks:
            return None
        return self._finish(sim, self._scan_start + self.slice_ticks, self._start_boxes)

    def _finish(self, sim, start_tick: int, boxes_world: np.ndarray) -> np.ndarray:
        """Queue the scan's sample and return its index row, to be stamped ``start_tick``
        (its first rays' tick, where ``_start_pose`` and ``boxes_world`` were taken)."""
        parts, self._parts = self._parts, []
        poses = np.array(self._poses, dtype=float)
        pos, rot = self._start_pose
        q = poses[0, 4:8]
        cat = (
            parts[0]
            if len(parts) == 1
            else {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
        )
        if self._moving_boxes:
            boxes_world = self._moving_at_their_points(boxes_world, cat["extra"], poses[:, 0])
        boxes = np.empty((np.count_nonzero(self._counts[1:]), 13))
        _boxes_in_sensor(boxes_world, self._counts, pos, rot, q, boxes)
        self._counts[:] = 0
        n_points = len(cat["label"])
        self._samples.append(
            LidarScan(
                self._scan,
                start_tick * sim.dt_us,
                cat["points"],
                cat["extra"],
                cat["label"],
                boxes,
                poses,
            )
        )
        row = np.array([self._scan, n_points, len(boxes), *pos, *q], dtype=float)
        self.row_tick = start_tick  # the index row is stamped with its first rays' tick
        self._scan += 1
        return row

    def _moving_at_their_points(
        self, boxes_world: np.ndarray, extra: np.ndarray, cast_t: np.ndarray
    ) -> np.ndarray:
        """``boxes_world`` with each moving object hit in this sweep posed as at the cast
        nearest the mean time offset of its points (``extra``; casts at ``cast_t`` [s])."""
        out = boxes_world.copy()
        n = len(self._counts)
        t_sum = np.bincount(extra[:, 2].astype(np.int64), extra[:, 0].astype(float), n)
        at_cast = np.stack(self._moving_boxes)  # (casts, moving, 13)
        for j, row in enumerate(self._moving):
            hits = self._counts[row + 1]
            if hits:
                k = int(np.argmin(np.abs(cast_t - t_sum[row + 1] / hits)))
                out[row] = at_cast[k, j]
        return out

    def pop_samples(self) -> list[LidarScan]:
        """The scans finished since the last call, in scan order."""
        out, self._samples = self._samples, []
        return out


@njit(cache=True)
def _rotate(local, rot, world):
    """``world = local @ rot.T`` for (n, 3) directions (numpy's matmul with its copy of the
    transposed rotation took 0.2 ms a 16k-ray scan)."""
    for i in range(local.shape[0]):
        x, y, z = local[i, 0], local[i, 1], local[i, 2]
        for j in range(3):
            world[i, j] = rot[j, 0] * x + rot[j, 1] * y + rot[j, 2] * z


@njit(cache=True)
def _returns(
    local,
    world,
    geom,
    dist,
    normal,
    seed,
    sigma,
    p_keep,
    table,
    min_range,
    max_range,
    refl,
    instance,
    klass,
    ring,
    t_offset,
    points,
    extra,
    label,
    counts,
):
    """The returns of one cast, in one pass (numpy masking took 1.3 ms per 16k rays):
    rows of ``points`` (x, y, z sensor frame [m], intensity), ``extra`` (time offset [s],
    ring, instance, class) and ``label`` (class | instance << 16); each return of an
    instance is counted in ``counts`` (by instance id). Ray ``i`` of stream ``seed``
    (:mod:`fwavsim.sensors.streams`) is kept with probability ``p_keep`` (bits 16-63 as
    a uniform) and its range gets ``sigma`` [m] times a standard normal (bits 0-15).
    Returns the count of returns."""
    k = 0
    for i in range(dist.size):
        g = geom[i]
        d = dist[i]
        if g < 0 or d < min_range or d > max_range:
            continue
        bits = counter_bits(seed, np.uint64(i))
        if p_keep < 1.0 and (bits >> np.uint64(16)) * 2.0**-48 >= p_keep:
            continue
        r = d + sigma * table[bits & LOW16] if sigma > 0.0 else d
        cos_inc = abs(
            world[i, 0] * normal[3 * i]
            + world[i, 1] * normal[3 * i + 1]
            + world[i, 2] * normal[3 * i + 2]
        )
        for j in range(3):
            points[k, j] = local[i, j] * r
        points[k, 3] = refl[g] * cos_inc
        extra[k, 0] = t_offset
        extra[k, 1] = ring[i]
        extra[k, 2] = instance[g]
        extra[k, 3] = klass[g]
        label[k] = np.uint32(klass[g]) | (np.uint32(instance[g]) << np.uint32(16))
        if instance[g] > 0:
            counts[instance[g]] += 1
        k += 1
    return k


@njit(cache=True)
def _boxes_in_sensor(boxes_world, counts, pos, rot, q_sensor, out):
    """The boxes of the instances hit (``counts[id] > 0``, by ascending id, with their
    point counts) into ``out`` rows (the layout of :class:`~fwavsim.sensors.samples.
    LidarScan`), in the sensor frame at ``pos`` [m], ``rot`` (sensor-to-world;
    ``q_sensor`` its quaternion w, x, y, z); box quaternions with w >= 0."""
    aw, ax, ay, az = q_sensor[0], -q_sensor[1], -q_sensor[2], -q_sensor[3]  # its inverse
    k = 0
    for i in range(1, counts.size):
        if counts[i] == 0:
            continue
        b = boxes_world[i - 1]
        out[k, 0], out[k, 1] = i, b[1]
        dx, dy, dz = b[2] - pos[0], b[3] - pos[1], b[4] - pos[2]
        for j in range(3):  # R^T (c - p)
            out[k, 2 + j] = dx * rot[0, j] + dy * rot[1, j] + dz * rot[2, j]
        out[k, 5], out[k, 6], out[k, 7] = b[5], b[6], b[7]
        bw, bx, by, bz = b[8], b[9], b[10], b[11]
        qw = aw * bw - ax * bx - ay * by - az * bz
        qx = aw * bx + ax * bw + ay * bz - az * by
        qy = aw * by - ax * bz + ay * bw + az * bx
        qz = aw * bz + ax * by - ay * bx + az * bw
        sign = -1.0 if qw < 0.0 else 1.0
        out[k, 8], out[k, 9], out[k, 10], out[k, 11] = sign * qw, sign * qx, sign * qy, sign * qz
        out[k, 12] = counts[i]
        k += 1


def _angle_of_attack(sim, state) -> float:
    """Angle [rad] between the body x axis and the air-relative velocity (0 below
    0.5 m/s airspeed)."""
    air = state.velocity_m_s - sim.loads().wind_body_m_s
    speed = float(np.linalg.norm(air))
    if speed < 0.5:
        return 0.0
    body_x = state.rotation[:, 0]
    return math.acos(float(np.clip(np.dot(body_x, air) / speed, -1.0, 1.0)))
