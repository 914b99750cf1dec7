"""The KITTI odometry export in KITTI's meaning (``calib.txt`` P0..P3 and ``Tr``, camera-0
poses), read by KISS-ICP's own KITTI loader, and the one meaning of a LiDAR scan's
``t_us`` in both modes, checked against the state stream; the KITTI object export's
de-skewed points against its boxes under wingbeat rocking, and the scans' cast poses."""

import json
import tomllib
from importlib import resources

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fwavsim.config import episode_from_dict
from fwavsim.io import open_episode
from fwavsim.io.deskew import quaternion_matrices
from fwavsim.io.export import _CV_IN_BODY, export_kitti, sensor_mounts
from fwavsim.io.kitti_object import export_kitti_object
from fwavsim.io.reader import Episode
from fwavsim.pipeline import run_config

from .conftest import short_episode

# Moving and turning (so that a wrong frame convention shows), sensors mounted askew.
MOTION = {"velocity_m_s": [0.4, 0.2, 0.1], "angular_velocity_rad_s": [0.3, -0.2, 0.4]}
LIDAR = {
    "preset": "vlp-16",
    "columns": 90,
    "rate_hz": 10.0,
    "position_m": [0.01, -0.02, 0.03],
    "rpy_deg": [5.0, -10.0, 30.0],
}
CAMERA = {
    "preset": "ov7251",
    "rate_hz": 10.0,
    "width": 32,
    "height": 24,
    "position_m": [0.03, 0.01, -0.005],
    "rpy_deg": [3.0, 15.0, -20.0],
    "depth": False,
    "segmentation": False,
}
KITTI_CORRECTION_RAD = np.radians(0.205)  # KISS-ICP's KITTI loader raises every point by it


@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> dict[str, Episode]:
    """Two 0.35 s episodes in a room: ``camera`` (an instantaneous LiDAR and a camera) and
    ``sweep`` (a sweep LiDAR, no camera); three scans each."""
    out = tmp_path_factory.mktemp("kitti_episodes")
    runs = {
        "camera": {"lidar": LIDAR, "camera": CAMERA},
        "sweep": {"lidar": {**LIDAR, "mode": "sweep"}},
    }
    eps = {}
    for name, sensors in runs.items():
        cfg = short_episode(
            duration_s=0.35,
            scene={"type": "room"},
            sensors=sensors,
            initial={"position_m": [0.0, 0.0, 1.0], **MOTION},
        )
        run_config(cfg, out / name)
        eps[name] = open_episode(out / name / "episode_0000")
        assert len(eps[name].table("lidar")["t_us"]) == 3
    return eps


@pytest.fixture(scope="module")
def exports(episodes, tmp_path_factory) -> dict[str, object]:
    """Each episode exported as KITTI sequence 00: the output directory."""
    out = tmp_path_factory.mktemp("kitti_exports")
    for name, ep in episodes.items():
        export_kitti(ep, out / name)
    return {name: out / name for name in episodes}


def _calib(path) -> dict[str, np.ndarray]:
    """``KEY: v1 v2 ...`` lines (KITTI's calib.txt), as the devkit and pykitti read them."""
    out = {}
    for line in path.read_text().splitlines():
        key, values = line.split(":", 1)
        out[key] = np.array([float(v) for v in values.split()])
    return out


def _h(m: np.ndarray) -> np.ndarray:
    """A 3 x 4 (or 12 numbers) as a 4 x 4 homogeneous transform."""
    t = np.eye(4)
    t[:3] = np.reshape(m, (3, 4))
    return t


def _pose(t: dict, i: int) -> np.ndarray:
    """Row ``i`` of a table with px..pz, qw..qz as a 4 x 4 pose (world)."""
    out = np.eye(4)
    out[:3, :3] = Rotation.from_quat([t["qx"][i], t["qy"][i], t["qz"][i], t["qw"][i]]).as_matrix()
    out[:3, 3] = [t["px"][i], t["py"][i], t["pz"][i]]
    return out


def _lidar_relative(ep: Episode) -> np.ndarray:
    """The LiDAR's poses of lidar.csv in its first scan's frame, T_0^-1 T_i, (n, 4, 4)."""
    idx = ep.table("lidar")
    poses = [_pose(idx, i) for i in range(len(idx["t_us"]))]
    return np.array([np.linalg.inv(poses[0]) @ p for p in poses])


def _truth(ep: Episode, t_us: float, mount: np.ndarray) -> np.ndarray:
    """The pose (world) of the frame ``mount`` (in the fuselage) at ``t_us``, from the state
    stream's fuselage pose at exactly that time."""
    state = ep.table("state")
    (row,) = np.nonzero(state["t_us"] == t_us)[0]
    return _pose(state, int(row)) @ mount


def _kitti_poses(out) -> np.ndarray:
    return np.array([_h(v) for v in np.loadtxt(out / "poses" / "00.txt", ndmin=2)])


def test_calib_holds_the_cameras_projections_and_the_lidar_to_camera_transform(episodes, exports):
    calib = _calib(exports["camera"] / "sequences" / "00" / "calib.txt")
    assert sorted(calib) == ["P0", "P1", "P2", "P3", "Tr"]
    assert all(v.shape == (12,) for v in calib.values())
    p0 = calib["P0"].reshape(3, 4)
    info = (episodes["camera"].path / "camera" / "camera_info.json").read_text()
    k = np.array(json.loads(info)["K"])
    np.testing.assert_allclose(p0[:, :3], k, rtol=1e-12)  # pykitti's K_cam0
    np.testing.assert_array_equal(p0[:, 3], 0.0)
    for c in ("P1", "P2", "P3"):  # one camera: no stereo baseline
        np.testing.assert_array_equal(calib[c], calib["P0"])
    mounts = sensor_mounts(episodes["camera"].meta)
    tr = _h(calib["Tr"])
    np.testing.assert_allclose(
        tr, np.linalg.inv(mounts["camera_optical"]) @ mounts["lidar"], atol=1e-12
    )
    # Axes: both look forward (50 deg apart in yaw), so the LiDAR's x is near the camera's z.
    assert (tr[:3, :3] @ [1.0, 0.0, 0.0])[2] > 0.5
    # A LiDAR point seen by the camera: Tr composes the mounts (fuselage -> each frame).
    p_lidar = np.array([2.0, 0.3, -0.1, 1.0])
    p_fus = mounts["lidar"] @ p_lidar
    np.testing.assert_allclose(
        tr @ p_lidar, np.linalg.inv(mounts["camera_optical"]) @ p_fus, atol=1e-12
    )


def test_poses_are_camera_0_and_tr_turns_them_into_the_lidar_poses(episodes, exports):
    ep, out = episodes["camera"], exports["camera"]
    poses = _kitti_poses(out)
    tr = _h(_calib(out / "sequences" / "00" / "calib.txt")["Tr"])
    lidar = _lidar_relative(ep)
    assert len(poses) == len(lidar) == 3
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
    # The vehicle moved and turned enough for a wrong convention to show.
    assert np.linalg.norm(lidar[-1][:3, 3]) > 0.005
    assert Rotation.from_matrix(lidar[-1][:3, :3]).magnitude() > 0.01
    for p, lid in zip(poses, lidar):
        np.testing.assert_allclose(np.linalg.inv(tr) @ p @ tr, lid, atol=1e-6)
    # Independently: camera 0's pose (fuselage pose of the state stream x camera mount) at
    # each scan's t_us, in its pose at the first scan.
    t_us = ep.table("lidar")["t_us"]
    cam = sensor_mounts(ep.meta)["camera_optical"]
    c0 = np.linalg.inv(_truth(ep, t_us[0], cam))
    for p, t in zip(poses, t_us):
        np.testing.assert_allclose(p, c0 @ _truth(ep, t, cam), atol=1e-6)


@pytest.mark.parametrize("name", ["camera", "sweep"])
def test_kiss_icps_kitti_loader_reads_the_export(episodes, exports, name):
    """KISS-ICP's KITTI dataloader: its ground truth (``Tr^-1 P_i Tr``, Tr read as float32)
    is our LiDAR's poses; its scans are ours with KITTI's 0.205 deg vertical correction
    (for the HDL-64), which it applies to any data: points keep their range and rise by
    exactly that angle. Its generic dataloader on the velodyne directory gives ours as
    they are."""
    kitti = pytest.importorskip("kiss_icp.datasets.kitti")
    from kiss_icp.datasets.generic import GenericDataset

    ep = episodes[name]
    data = kitti.KITTIOdometryDataset(exports[name], "00")
    generic = GenericDataset(exports[name] / "sequences" / "00" / "velodyne")
    idx = ep.table("lidar")
    assert len(data) == len(idx["t_us"])
    np.testing.assert_allclose(data.gt_poses, _lidar_relative(ep), atol=1e-6)
    np.testing.assert_allclose(data.get_frames_timestamps()[:, 0], idx["t_us"] / 1e6, atol=1e-9)
    for i in range(len(data)):
        ours = ep.scan(i)["points"].astype(np.float64)[:, :3]
        raw = data.scan_files[i]
        np.testing.assert_array_equal(np.fromfile(raw, np.float32).reshape(-1, 4)[:, :3], ours)
        np.testing.assert_array_equal(generic[i][0], ours)
        theirs, _ = data[i]
        assert theirs.shape == ours.shape
        np.testing.assert_allclose(
            np.linalg.norm(theirs, axis=1), np.linalg.norm(ours, axis=1), rtol=1e-9
        )

        def elevation(p):
            return np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))

        np.testing.assert_allclose(
            elevation(theirs) - elevation(ours), KITTI_CORRECTION_RAD, atol=1e-9
        )


def test_without_a_camera_camera_0_is_virtual_at_the_lidar(episodes, exports):
    """No camera: P0..P3 = [I | 0] (normalised coordinates: a loader's K is invertible and
    its baselines P1[0, 3] / P1[0, 0] are 0), Tr the LiDAR -> OpenCV axis change only."""
    out = exports["sweep"]
    calib = _calib(out / "sequences" / "00" / "calib.txt")
    assert sorted(calib) == ["P0", "P1", "P2", "P3", "Tr"]
    for c in ("P0", "P1", "P2", "P3"):
        np.testing.assert_array_equal(calib[c].reshape(3, 4), np.eye(4)[:3])
    tr = _h(calib["Tr"])
    np.testing.assert_allclose(tr[:3, :3], _CV_IN_BODY.T, atol=1e-12)
    np.testing.assert_array_equal(tr[:3, 3], 0.0)
    # LiDAR forward / left / up are camera z / -x / -y.
    np.testing.assert_allclose(tr[:3, :3] @ np.eye(3), [[0, -1, 0], [0, 0, -1], [1, 0, 0]])
    poses, lidar = _kitti_poses(out), _lidar_relative(episodes["sweep"])
    for p, lid in zip(poses, lidar):
        np.testing.assert_allclose(np.linalg.inv(tr) @ p @ tr, lid, atol=1e-6)


def _offsets(ep: Episode, i: int) -> np.ndarray:
    return ep.scan(i)["time_offset_s"].astype(np.float64)


@pytest.mark.parametrize("name", ["camera", "sweep"])
def test_scan_t_us_is_the_time_of_its_first_rays_and_its_pose(episodes, exports, name):
    """``t_us`` is the time of a scan's first rays and of its index pose, a point's time
    ``t_us + time_offset_s`` (each point in the sensor frame then), ``times.txt`` t_us in
    seconds. Instantaneous: the scan tick (the first one period in), offsets 0. Sweep:
    the first slice's end (the first scan at one slice), points at their slice's end
    (offsets whole slices in [0, period - slice])."""
    ep = episodes[name]
    idx = ep.table("lidar")
    cfg = ep.meta["config"]["sensors"]["lidar"]
    period_us, slice_us = 1e6 / cfg["rate_hz"], 1e6 * cfg["sweep_slice_s"]
    sweep = cfg["mode"] == "sweep"
    assert sweep == (name == "sweep")
    first = slice_us if sweep else period_us
    np.testing.assert_array_equal(idx["t_us"], first + np.arange(3) * period_us)
    times = np.loadtxt(exports[name] / "sequences" / "00" / "times.txt")
    np.testing.assert_allclose(times, idx["t_us"] / 1e6, rtol=0, atol=1e-9)
    mount = sensor_mounts(ep.meta)["lidar"]
    for i, t in enumerate(idx["t_us"]):
        np.testing.assert_allclose(_pose(idx, i), _truth(ep, t, mount), atol=1e-9)
        off = _offsets(ep, i)
        if sweep:
            slices = off * 1e6 / slice_us  # each point at the end of its slice
            np.testing.assert_allclose(slices, np.round(slices), atol=1e-4)
            assert np.round(slices).min() == 0
            assert np.round(slices).max() <= period_us / slice_us - 1
        else:
            np.testing.assert_array_equal(off, 0.0)


# ---------------------------------------------------------------- KITTI 3-D objects
PERCEPTION = tomllib.loads(
    (resources.files("fwavsim.config") / "presets" / "episodes" / "perception.toml").read_text()
)
MARGIN_M = 0.05


@pytest.fixture(scope="module")
def rocking(tmp_path_factory) -> tuple[Episode, object]:
    """The perception preset cut to 0.65 s (three 5 Hz sweeps of the VLP-16 class LiDAR,
    hovering under the wingbeat's rocking, in a furnished room with moving objects), no
    camera; and its KITTI object export."""
    out = tmp_path_factory.mktemp("kitti_object")
    data = {**PERCEPTION, "duration_s": 0.65}
    data["sensors"] = {"lidar": PERCEPTION["sensors"]["lidar"]}
    data["scene"] = {**PERCEPTION["scene"], "dynamic_objects": 4}
    run_config(episode_from_dict(data), out / "run")
    ep = open_episode(out / "run" / "episode_0000")
    return ep, export_kitti_object(ep, out / "ko")


def _inside_fractions(ep: Episode, training, velodyne=None) -> dict[str, list[tuple]]:
    """Per label line, read as the devkit reads it (the 3-D box in the rectified camera
    frame, the points taken there through Tr_velo_to_cam and R0_rect, their instances
    from the episode's .label files): (scan, instance,
    points, fraction of its object's labelled points inside the box with a 5 cm margin),
    grouped as ``static`` / ``moving`` (scene.json). ``velodyne(i)`` gives the points
    (default: the export's)."""
    moving = {o["instance"]: o["moving"] for o in ep.scene()["objects"]}
    out: dict[str, list[tuple]] = {"static": [], "moving": []}
    for i in range(len(ep.table("lidar")["t_us"])):
        name = f"{i:06d}"
        calib = {}
        for line in (training / "calib" / f"{name}.txt").read_text().splitlines():
            key, values = line.split(":", 1)
            calib[key] = np.array([float(v) for v in values.split()])
        if velodyne is None:
            velo = np.fromfile(training / "velodyne" / f"{name}.bin", np.float32).reshape(-1, 4)
        else:
            velo = velodyne(i)
        tr = calib["Tr_velo_to_cam"].reshape(3, 4)
        rect = (calib["R0_rect"].reshape(3, 3) @ (velo[:, :3] @ tr[:, :3].T + tr[:, 3]).T).T
        scan = ep.scan(i)
        labelled = [b for b in scan["boxes"] if int(b["points"]) > 0]
        lines = (training / "label_2" / f"{name}.txt").read_text().splitlines()
        assert len(lines) == len(labelled)
        for box, line in zip(labelled, lines):
            h, w, l, x, y, z, ry = map(float, line.split()[8:15])  # noqa: E741
            c, s = np.cos(ry), np.sin(ry)
            rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
            inst = int(box["instance"])
            local = (rect[scan["label"] >> 16 == inst] - [x, y, z]) @ rot
            inside = (
                (np.abs(local[:, 0]) <= l / 2 + MARGIN_M)
                & (local[:, 1] <= MARGIN_M)
                & (local[:, 1] >= -h - MARGIN_M)
                & (np.abs(local[:, 2]) <= w / 2 + MARGIN_M)
            )
            assert len(local) == int(box["points"])
            group = "moving" if moving[inst] else "static"
            out[group].append((i, inst, len(local), float(inside.mean())))
    return out


def test_kitti_object_boxes_agree_with_the_points_of_a_rocking_sweep(rocking):
    """The export's velodyne points are de-skewed with the recorded poses: at least 0.97
    of every static object's labelled points lie inside its exported box (5 cm margin),
    read back through calib and label_2 as the devkit reads them, on every box of three
    sweeps in which the LiDAR turns by 3 to over 15 deg (wingbeat rocking); a point's
    object is read from the episode's SemanticKITTI .label, in the velodyne file's order.
    The raw sweep levelled with the pose at t_us (the export before de-skewing) fails
    this: some static boxes keep under half their points. The export says which points it
    holds (meta.json)."""
    ep, training = rocking
    index = ep.table("lidar")
    assert len(index["t_us"]) == 3
    turned = []
    for i in range(3):
        q = ep.scan(i)["poses"][:, 4:8]
        turned.append(np.degrees(2 * np.arccos(np.clip(np.abs(q @ q[0]), 0, 1))).max())
    assert min(turned) > 3.0 and max(turned) > 15.0, turned
    fractions = _inside_fractions(ep, training)
    static = fractions["static"]
    assert len(static) > 40 and len(fractions["moving"]) > 0
    worst = min(static, key=lambda r: r[3])
    assert worst[3] >= 0.97, worst
    # Moving objects: their box at the cast nearest the mean time of their points.
    moving_pts = sum(n * f for _, _, n, f in fractions["moving"])
    assert moving_pts / sum(n for _, _, n, _ in fractions["moving"]) >= 0.9

    def raw_levelled(i):
        """Scan ``i``'s raw points in the export's velo frame (Tr_sensor_to_velo)."""
        calib = (training / "calib" / f"{i:06d}.txt").read_text().splitlines()
        level = np.array(calib[-1].split(":")[1].split(), float).reshape(3, 4)[:, :3]
        pts = ep.scan(i)["points"].copy()
        pts[:, :3] = pts[:, :3] @ level.T
        return pts

    raw = _inside_fractions(ep, training, raw_levelled)["static"]
    raw_pts = sum(n * f for _, _, n, f in raw) / sum(n for _, _, n, _ in raw)
    assert raw_pts < 0.8 and min(f for *_, f in raw) < 0.5, raw_pts
    notes = json.loads((training.parent / "meta.json").read_text())
    assert notes["lidar_mode"] == "sweep" and "de-skewed" in notes["points"]
    assert "t_us" in (training / "times.txt").read_text().splitlines()[0]


def test_scan_poses_are_the_casts_and_old_episodes_still_read(rocking, tmp_path):
    """Each scan's poses: one per 1 ms cast, the first the index row's pose and each
    point's time offset that of a cast; a moving object's box is its path's pose at the
    cast nearest the mean time of its points (within the simulator's re-posing lag of
    moving objects). An episode without .poses.bin (written before them) still reads
    (poses None); its sweep scans are refused by the object export, naming the file, and
    its instantaneous scans are exported as they are."""
    import shutil

    from fwavsim.io.deskew import cast_of
    from fwavsim.io.reader import EpisodeError
    from fwavsim.world.scene import Scene

    ep, _ = rocking
    index = ep.table("lidar")
    scene = Scene.from_record(ep.scene())
    checked = 0
    for i in range(len(index["t_us"])):
        scan = ep.scan(i)
        poses = scan["poses"]
        assert poses.shape == (200, 8)
        np.testing.assert_allclose(poses[:, 0], np.arange(200) * 1e-3, rtol=0, atol=1e-12)
        pose = [index[c][i] for c in ("px", "py", "pz", "qw", "qx", "qy", "qz")]
        np.testing.assert_allclose(poses[0, 1:], pose, rtol=0, atol=1e-8)  # lidar.csv: %.9g
        k = cast_of(scan["time_offset_s"], poses)
        for box in scan["boxes"]:
            obj = scene.objects[int(box["instance"]) - 1]
            if obj.path is None:
                continue
            mean_s = poses[k[scan["instance"] == obj.instance_id], 0].mean()
            cast = np.argmin(np.abs(poses[:, 0] - mean_s))
            origin, rot_wo = obj.pose_at(index["t_us"][i] / 1e6 + poses[cast, 0])
            centre_o, _ = obj.local_box()
            rot_ws = quaternion_matrices(poses[:1, 4:8])[0]
            expected = rot_ws.T @ (origin + rot_wo @ centre_o - poses[0, 1:4])
            got = np.array([float(box[c]) for c in ("cx", "cy", "cz")])
            assert np.linalg.norm(got - expected) < 0.005, (i, obj.name)
            checked += 1
    assert checked > 0
    old = tmp_path / "old"
    shutil.copytree(ep.path, old)
    for f in (old / "lidar").glob("*.poses.bin"):
        f.unlink()
    scan = open_episode(old).scan(1)
    assert scan["poses"] is None and len(scan["points"]) == int(index["points"][1])
    with pytest.raises(EpisodeError, match=r"000000\.poses\.bin: missing, and the scan"):
        export_kitti_object(open_episode(old), tmp_path / "ko")
    # An old instantaneous episode (every offset 0) exports its points as they are.
    for f in (old / "lidar").glob("*.extra.bin"):
        extra = np.fromfile(f, np.float32).reshape(-1, 4)
        extra[:, 0] = 0.0
        extra.tofile(f)
    training = export_kitti_object(open_episode(old), tmp_path / "ko_old")
    for i in range(len(index["t_us"])):
        velo = np.fromfile(training / "velodyne" / f"{i:06d}.bin", np.float32).reshape(-1, 4)
        calib = (training / "calib" / f"{i:06d}.txt").read_text().splitlines()
        level = np.array(calib[-1].split(":")[1].split(), float).reshape(3, 4)[:, :3]
        np.testing.assert_allclose(velo[:, :3] @ level, ep.scan(i)["points"][:, :3], atol=2e-5)
