"""The LiDAR: ranges against analytic geometry, labels and boxes from the scene, the
return model, sweep distortion, determinism and bad input."""

import math

import mujoco
import numpy as np
import pytest

from fwavsim.config import ConfigError, load_vehicle
from fwavsim.config.schema import LidarConfig
from fwavsim.io.sinks import MemorySink
from fwavsim.pipeline import build_episode, make_lidar
from fwavsim.sensors.lidar import LidarPattern, LidarSensor, ReturnModel, unit_vectors
from fwavsim.sensors.samples import LidarScan
from fwavsim.sim.episode import run_episode
from fwavsim.sim.simulator import Simulator
from fwavsim.vehicle.builder import build_vehicle
from fwavsim.vehicle.kinematics import WingbeatCommand
from fwavsim.wind import FractalNoiseWind
from fwavsim.world.scene import BOX, SPHERE, Part, Scene, SceneObject

from .conftest import short_episode

STILL = WingbeatCommand(frequency_hz=0.01, amplitude_rad=0.0)
WALL_X, BALL = 3.0, ((0.0, 3.0, 1.02), 0.5)  # wall face at x = 3 m; sphere centre, radius
SENSOR = np.array([0.0, 0.0, 1.02])  # fuselage at (0, 0, 1), mount 2 cm up


def _test_scene() -> Scene:
    scene = Scene(spawn=(0.0, 0.0, 1.0))
    scene.add(
        SceneObject(
            "wall", "structure", [Part(BOX, (0.1, 4.0, 2.0), (0, 0, 2.0))], (WALL_X + 0.1, 0.0, 0.0)
        )
    )
    scene.add(SceneObject("ball", "obstacle", [Part(SPHERE, (BALL[1],), (0, 0, 0))], BALL[0]))
    return scene


def _tethered(wind=None):
    vehicle = load_vehicle("fwavsim-default")
    model = build_vehicle(vehicle, fixed_base=True, scene=_test_scene(), ground=True)
    sim = Simulator(model, wind, command=STILL)
    sim.run(1)
    return sim


def _scan(sim, sensor):
    """(index row, points, extra, label, boxes) of one instantaneous scan now."""
    sensor.reset()
    row = sensor.sample(sim)
    (scan,) = sensor.pop_samples()
    assert scan.index == 0 and scan.t_us == sim.tick * sim.dt_us
    return row, scan.points, scan.extra, scan.label, scan.boxes


def _user(az_deg, el_deg, rate=10.0, times=None):
    az, el = np.radians(az_deg), np.radians(el_deg)
    n = len(az)
    return LidarPattern(
        unit_vectors(az, el),
        np.zeros(n) if times is None else times,
        np.zeros(n, dtype=int),
        1.0 / rate,
    )


def test_ranges_match_a_plane_and_a_sphere():
    rng = np.random.default_rng(0)
    az = np.concatenate([rng.uniform(-30, 30, 300), rng.uniform(85, 95, 300)])
    el = np.concatenate([rng.uniform(-15, 15, 300), rng.uniform(-5, 5, 300)])
    sim = _tethered()
    sensor = LidarSensor(_user(az, el), dt_s=sim.dt, rng=np.random.default_rng(1), max_range_m=50.0)
    _, pts, extra, _, _ = _scan(sim, sensor)
    d = np.linalg.norm(pts[:, :3], axis=1)
    u = pts[:, :3] / d[:, None]
    wall, ball = extra[:, 2] == 1, extra[:, 2] == 2
    assert wall.sum() == 300 and ball.sum() > 200
    # Plane x = 3: d = (3 - x_s) / u_x. Sphere: nearest root of |s + d u - c| = r.
    np.testing.assert_allclose(d[wall], (WALL_X - SENSOR[0]) / u[wall, 0], rtol=2e-6)
    oc = SENSOR - np.asarray(BALL[0])
    b = u[ball] @ oc
    expected = -b - np.sqrt(b**2 - (oc @ oc - BALL[1] ** 2))
    np.testing.assert_allclose(d[ball], expected, rtol=2e-6)  # float32 files
    # With range noise: the residuals have the configured standard deviation.
    noisy = LidarSensor(
        _user(az, el),
        dt_s=sim.dt,
        rng=np.random.default_rng(2),
        max_range_m=50.0,
        range_noise_m=0.01,
    )
    _, pts_n, extra_n, _, _ = _scan(sim, noisy)
    wall_n = extra_n[:, 2] == 1
    u_n = pts_n[wall_n, :3] / np.linalg.norm(pts_n[wall_n, :3], axis=1)[:, None]
    resid = np.linalg.norm(pts_n[wall_n, :3], axis=1) - (WALL_X - SENSOR[0]) / u_n[:, 0]
    assert abs(resid.std() - 0.01) < 0.0015 and abs(resid.mean()) < 0.003  # 300 samples


def _room_scan(**kw):
    cfg = short_episode(scene={"type": "room"}, **kw)
    setup = build_episode(cfg)
    sim = setup.sim
    sim.run(200)
    lidar = make_lidar(
        LidarConfig(preset="os1-64", range_noise_m=0.0), sim.dt, np.random.default_rng(0)
    )
    return sim, _scan(sim, lidar), lidar


def _surface_distance(model, data, geom, p) -> float:
    """|signed distance| of world point ``p`` to primitive geom ``geom``."""
    local = data.geom_xmat[geom].reshape(3, 3).T @ (p - data.geom_xpos[geom])
    size, kind = model.geom_size[geom], model.geom_type[geom]
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        q = np.abs(local) - size
        return abs(np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0.0))
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return abs(np.linalg.norm(local) - size[0])
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        q = np.array([np.hypot(local[0], local[1]) - size[0], abs(local[2]) - size[1]])
        return abs(np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0.0))
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        z = np.clip(local[2], -size[1], size[1])
        return abs(np.linalg.norm(local - [0, 0, z]) - size[0])
    if kind == mujoco.mjtGeom.mjGEOM_PLANE:
        return abs(local[2])
    raise AssertionError(kind)


def test_labels_match_the_geom_hit_and_boxes_contain_their_points():
    sim, (row, pts, extra, label, boxes), lidar = _room_scan()
    reg = sim.vehicle.scene
    pos, rot = lidar.sensor_pose(sim)
    world = pts[:, :3].astype(float) @ rot.T + pos
    inst, klass = extra[:, 2].astype(int), extra[:, 3].astype(int)
    assert np.array_equal(label & 0xFFFF, klass) and np.array_equal(label >> 16, inst)
    assert len(np.unique(inst)) > 10
    for i in np.unique(inst):
        geoms = np.nonzero(reg.geom_instance == i)[0] if i > 0 else [sim.model.geom("ground").id]
        cls = reg.geom_class[geoms[0]]
        assert np.all(klass[inst == i] == cls)
        for p in world[inst == i][:200]:
            # float32 coordinates at a few metres: ~1e-6 m
            assert min(_surface_distance(sim.model, sim.data, g, p) for g in geoms) < 2e-5
    assert len(boxes) == int(row[2]) == len(np.unique(inst[inst > 0]))
    for b in boxes:
        i, centre, size, q = int(b[0]), b[2:5], b[5:8], b[8:12]
        assert b[1] == klass[inst == i][0]
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, q)
        local = (pts[inst == i, :3] - centre) @ m.reshape(3, 3)
        assert np.all(np.abs(local) <= size / 2 + 1e-4), i
        assert int(b[12]) == (inst == i).sum()


@pytest.mark.parametrize("sigma", [0.0, 0.4, 1.0])
def test_return_rate_follows_turbulence(sigma):
    """Tethered vehicle, the same rays: the kept fraction is exp(-k sigma_turb) (k = 1.2),
    within 4 binomial standard deviations."""
    wind = FractalNoiseWind(np.random.default_rng(0), sigma_m_s=sigma) if sigma else None
    sim = _tethered(wind)
    az, el = np.meshgrid(np.linspace(-30, 30, 80), np.linspace(-15, 15, 40))
    pattern = _user(az.ravel(), el.ravel())
    full = _scan(sim, LidarSensor(pattern, dt_s=sim.dt, rng=np.random.default_rng(1)))[1]
    model = ReturnModel(k_turbulence=1.2)
    kept = _scan(
        sim, LidarSensor(pattern, dt_s=sim.dt, rng=np.random.default_rng(1), returns=model)
    )[1]
    assert sim.turbulence_intensity_m_s == pytest.approx(sigma)
    p = math.exp(-1.2 * sigma)
    n = len(full)
    assert abs(len(kept) / n - p) <= 4 * math.sqrt(p * (1 - p) / n) + 1e-12


def test_sweep_shows_motion_distortion():
    """Moving at 2 m/s along x (zero gravity, no aerodynamics): sweep points, placed with
    the pose at their own time, lie on the wall; with the scan-start pose they are off by
    the distance flown, v x time offset. Instantaneous points lie on the wall exactly."""
    vehicle = load_vehicle("fwavsim-default")
    vehicle = vehicle.model_copy(
        update={"aero": vehicle.aero.model_copy(update={"enabled": False, "body_drag": False})}
    )
    model = build_vehicle(vehicle, gravity_m_s2=0.0, scene=_test_scene(), ground=False)
    v = np.array([2.0, 0.0, 0.0])
    results = {}
    for sweep in (False, True):
        sim = Simulator(model, command=STILL)
        sim.reset(command=STILL, position_m=(0.0, 0.0, 1.0), velocity_m_s=v)
        az, el = np.meshgrid(np.linspace(-40, 40, 200), np.linspace(-10, 10, 5))
        times = np.tile(np.linspace(0, 0.099, 200), 5)  # a spinning-like sweep over 0.1 s
        sensor = LidarSensor(
            _user(az.ravel(), el.ravel(), times=times),
            dt_s=sim.dt,
            sweep=sweep,
            rng=np.random.default_rng(0),
        )
        sensor.reset()
        start = None
        while True:
            sim.run(sensor.clock.next_after(sim.tick) - sim.tick)
            if start is None:
                start = sensor.sensor_pose(sim)
            row = sensor.sample(sim)
            if row is not None:
                break
        (scan,) = sensor.pop_samples()
        pts = scan.points[:, :3]
        results[sweep] = (pts.astype(float), scan.time_offset_s.astype(float), start)
    pts, tau, (pos0, rot0) = results[False]
    np.testing.assert_allclose((pts @ rot0.T + pos0)[:, 0], WALL_X, atol=2e-5)
    pts, tau, (pos0, rot0) = results[True]
    assert tau.max() > 0.09
    own = pts @ rot0.T + pos0 + np.outer(tau - tau.min(), v)  # pose at each ray's time
    np.testing.assert_allclose(own[:, 0], WALL_X, atol=2e-4)  # 0.1 ms pose lag at 2 m/s
    start = pts @ rot0.T + pos0
    np.testing.assert_allclose(WALL_X - start[:, 0], v[0] * (tau - tau.min()), atol=2e-4)


def test_deskew_with_the_recorded_poses_is_exact():
    """Tumbling (3-5 rad/s on every axis) and flying at 1.6 m/s (zero gravity, no
    aerodynamics) through a 0.1 s sweep: the scan records the pose of each 1 ms cast, the
    pose the test reads before each one; its points, de-skewed with those poses and
    placed with the first (the index row's), lie on the wall and on the sphere they hit
    to float32 precision, where the raw points are centimetres to decimetres off."""
    from fwavsim.io.deskew import cast_of, deskew

    vehicle = load_vehicle("fwavsim-default")
    vehicle = vehicle.model_copy(
        update={"aero": vehicle.aero.model_copy(update={"enabled": False, "body_drag": False})}
    )
    model = build_vehicle(vehicle, gravity_m_s2=0.0, scene=_test_scene(), ground=False)
    sim = Simulator(model, command=STILL)
    sim.reset(
        command=STILL,
        position_m=(0.0, 0.0, 1.0),
        velocity_m_s=(1.5, -0.5, 0.2),
        angular_velocity_rad_s=(3.0, -4.0, 5.0),
    )
    az, el = np.meshgrid(np.linspace(-45, 135, 360), np.linspace(-10, 10, 5))
    times = np.tile(np.linspace(0, 0.0995, 360), 5)
    sensor = LidarSensor(
        _user(az.ravel(), el.ravel(), times=times),
        dt_s=sim.dt,
        sweep=True,
        rng=np.random.default_rng(0),
        max_range_m=20.0,
    )
    sensor.reset()
    seen = []
    while True:
        sim.run(sensor.clock.next_after(sim.tick) - sim.tick)
        pos, rot = sensor.sensor_pose(sim)
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, rot.reshape(-1))
        seen.append(np.r_[pos, q])
        row = sensor.sample(sim)
        if row is not None:
            break
    (scan,) = sensor.pop_samples()
    poses = scan.poses
    assert poses.shape == (100, 8)  # a 0.1 s sweep in 1 ms slices, one pose each
    np.testing.assert_array_equal(poses[:, 0], np.arange(100) * 10 * sim.dt)  # 10-tick slices
    np.testing.assert_array_equal(poses[:, 1:], np.array(seen))
    np.testing.assert_array_equal(row[3:], poses[0, 1:])  # the index row's pose: cast 0
    k = cast_of(scan.time_offset_s, poses)
    assert len(np.unique(k)) > 50  # casts that hit something (it tumbles away from both)
    turned = np.degrees(np.arccos(min(1.0, abs(poses[0, 4:] @ poses[-1, 4:])))) * 2
    assert turned > 25.0
    world0 = quaternion(poses[0, 4:])
    raw = scan.points[:, :3].astype(float) @ world0.T + poses[0, 1:4]
    fixed = deskew(scan.points[:, :3], scan.time_offset_s, poses) @ world0.T + poses[0, 1:4]
    wall, ball = scan.instance == 1, scan.instance == 2
    assert wall.sum() > 300 and ball.sum() > 30
    # float32 coordinates a few metres out: ~1e-6 m
    np.testing.assert_allclose(fixed[wall, 0], WALL_X, atol=2e-5)
    np.testing.assert_allclose(np.linalg.norm(fixed[ball] - BALL[0], axis=1), BALL[1], atol=2e-5)
    assert np.abs(raw[wall, 0] - WALL_X).max() > 0.1
    first = k == 0  # the first cast's points are returned as they are
    np.testing.assert_array_equal(
        deskew(scan.points[:, :3], scan.time_offset_s, poses)[first],
        scan.points[first, :3].astype(float),
    )
    with pytest.raises(ValueError, match="no cast"):
        cast_of(scan.time_offset_s + np.float32(2e-4), poses)
    with pytest.raises(ValueError, match="start at 0"):
        cast_of(scan.time_offset_s, poses[1:])


def quaternion(q_wxyz) -> np.ndarray:
    """The rotation matrix of a unit quaternion w, x, y, z (MuJoCo's)."""
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q_wxyz, float))
    return m.reshape(3, 3)


def test_episode_lidar_files_are_reproducible_and_indexed(tmp_path):
    from fwavsim.pipeline import run_config

    cfg = short_episode(
        duration_s=0.25,
        scene={"type": "room"},
        sensors={"lidar": {"preset": "vlp-16", "columns": 360, "rate_hz": 10.0, "mode": "sweep"}},
    )
    run_config(cfg, tmp_path / "a")
    run_config(cfg, tmp_path / "b")
    a, b = tmp_path / "a" / "episode_0000", tmp_path / "b" / "episode_0000"
    names = sorted(p.name for p in (a / "lidar").iterdir())
    assert names == sorted(
        f"{i:06d}.{s}"
        for i in range(2)
        for s in ("bin", "extra.bin", "label", "boxes.csv", "poses.bin")
    )
    for n in names:
        assert (a / "lidar" / n).read_bytes() == (b / "lidar" / n).read_bytes()
    index = np.loadtxt(a / "lidar.csv", delimiter=",", skiprows=1)
    # Sweep scans are stamped at their first slice's cast (1 ms in, docs/sensors.md).
    assert index[:, 0].tolist() == [1000, 101000] and index[:, 1].tolist() == [0, 1]
    n_points = len((a / "lidar" / "000000.bin").read_bytes()) // 16
    assert index[0, 2] == n_points > 1000


def test_livox_rosette_is_non_repetitive():
    sim = _tethered()
    lidar = make_lidar(
        LidarConfig(preset="livox-avia", range_noise_m=0.0), sim.dt, np.random.default_rng(0)
    )
    lidar.reset()
    first = lidar._directions(np.arange(100), 0.0)
    second = lidar._directions(np.arange(100), 0.1)
    assert np.abs(first - second).max() > 1e-3
    cone = np.degrees(np.arccos(lidar._directions(np.arange(24000), 0.0)[:, 0]))
    assert cone.max() <= 35.0 + 1e-9 and cone.max() > 30.0


@pytest.mark.parametrize(
    ("lidar", "match"),
    [
        ({"channels": 0}, "sensors.lidar.channels"),
        ({"vertical_fov_deg": [-100.0, 10.0]}, "vertical_fov_deg"),
        ({"preset": "hdl-64"}, "sensors.lidar.preset"),
        ({"rate_hz": 300.0}, "sensors.lidar.rate_hz=300.0 must divide"),
        ({"mode": "sweep", "sweep_slice_s": 0.03}, "sweep_slice_s=0.03 must divide"),
        ({"preset": "user", "azimuth_deg": [0.0, 1.0], "elevation_deg": [0.0]}, "equal length"),
        ({"max_range_m": 0.05}, "max_range_m must exceed"),
    ],
)
def test_bad_lidar_config_refused(lidar, match):
    with pytest.raises(ConfigError, match=match):
        short_episode(sensors={"lidar": lidar})


def test_memory_sink_gets_scan_samples():
    """A memory sink keeps each scan's arrays, stamped and counted as its index row; the
    episode sink's files of a scan are those arrays' bytes and its boxes' CSV."""
    from fwavsim.io.encode import BOX_HEADER, scan_files

    cfg = short_episode(
        duration_s=0.25, scene={"type": "room"}, sensors={"lidar": {"columns": 180}}
    )
    setup = build_episode(cfg)
    sink = MemorySink()
    run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink], sensors=setup.sensors)
    scans = sink.samples_of(LidarScan)
    assert [s.index for s in scans] == sink.column("lidar", "scan").tolist() == [0, 1]
    assert [s.t_us for s in scans] == sink.column("lidar", "t_us").tolist()
    assert [len(s.label) for s in scans] == sink.column("lidar", "points").tolist()
    assert [len(s.boxes) for s in scans] == sink.column("lidar", "boxes").tolist()
    files = dict(scan_files(scans[1]))
    assert sorted(files) == [
        f"lidar/000001.{s}" for s in ("bin", "boxes.csv", "extra.bin", "label", "poses.bin")
    ]
    assert files["lidar/000001.bin"] == scans[1].points.astype("<f4").tobytes()
    assert files["lidar/000001.label"] == scans[1].label.astype("<u4").tobytes()
    assert files["lidar/000001.poses.bin"] == scans[1].poses.astype("<f8").tobytes()
    assert scans[1].poses.shape == (1, 8)  # instantaneous: one cast
    csv = files["lidar/000001.boxes.csv"].decode().splitlines()
    assert csv[0] == BOX_HEADER and len(csv) == 1 + len(scans[1].boxes)
