"""The Rerun recording of an episode, read back from the .rrd file: entities, counts,
values against the episode tables, the wing poses against MuJoCo's kinematics, the
motion-compensated LiDAR points against the ground-truth boxes, determinism."""

import json
from collections import defaultdict

import mujoco
import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from fwavsim.io import open_episode
from fwavsim.pipeline import episode_dir, run_episode_to
from fwavsim.vehicle.builder import build_vehicle

from .conftest import episode_with

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from fwavsim.viz import rerun_view  # noqa: E402

TIMELINE = rerun_view.TIMELINE
# A room, every sensor; sweep-mode LiDAR without range noise, so motion-compensated points
# must lie on their objects exactly. 0.25 s: two scans and two frames at 10 Hz.
SMALL = {
    "name": "view",
    "seed": 3,
    "duration_s": 0.25,
    "initial": {"position_m": [0.0, 0.0, 1.0]},
    "wind": {"type": "fractal", "speed_m_s": 1.0, "sigma_m_s": 0.2},
    "scene": {"type": "room"},
    "sensors": {
        "imu": {"rate_hz": 1000.0},
        "lidar": {"columns": 180, "mode": "sweep", "range_noise_m": 0.0},
        "camera": {"preset": "ov7251", "rate_hz": 10.0, "width": 80, "height": 60},
    },
}


def _cfg(**changes):
    return episode_with(SMALL, changes)


def _decode(path) -> dict[tuple[str, str], list]:
    """Every logged value of the recording: (entity path, component) -> [(sim_time [ns]
    or None when static, value)], sorted by time (static first). Rerun's row and chunk ids
    are left out: they are time-based, so they differ between runs."""
    data = defaultdict(list)
    for chunk in RrdReader(path).store().stream():
        batch = chunk.to_record_batch()
        times = (
            [None] * batch.num_rows
            if chunk.is_static
            else batch.column(TIMELINE).cast("int64").to_pylist()
        )
        for name in batch.schema.names:
            if name in ("rerun.controls.RowId", TIMELINE):
                continue
            data[(chunk.entity_path, name)] += zip(times, batch.column(name).to_pylist())
    return {k: sorted(v, key=lambda r: (r[0] is not None, r[0] or 0)) for k, v in data.items()}


def _temporal(data, entity, component):
    """(times [us], values) of a temporal component."""
    rows = [r for r in data[(entity, component)] if r[0] is not None]
    return np.array([t // 1000 for t, _ in rows]), [v for _, v in rows]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The episode, its recording, the summary and the decoded data."""
    out = tmp_path_factory.mktemp("view")
    cfg = _cfg()
    run_episode_to(cfg, out, 0)
    ep = open_episode(episode_dir(out, 0))
    summary = rerun_view.write_recording(ep.path, out / "a.rrd")
    return cfg, ep, summary, out / "a.rrd", _decode(out / "a.rrd")


def test_entities_and_counts(recorded):
    _, ep, summary, path, data = recorded
    entities = {e for e, _ in data}
    for e in (
        "/world",
        "/world/vehicle",
        "/world/vehicle/wing_left/planform",
        "/world/vehicle/wing_right",
        "/world/trajectory",
        "/world/reference/waypoints",
        "/world/lidar",
        "/world/lidar/points",
        "/world/lidar/boxes",
        "/world/camera",
        "/world/camera/image",
        "/world/camera/image/rgb",
        "/world/camera/image/depth",
        "/world/camera/image/class",
        "/world/camera/image/instance",
        "/world/forces/wing_left",
        "/world/wind/body",
        "/plots/force/aero",
        "/plots/force/signed_lift",
        "/plots/joints/left",
        "/plots/wind/right",
    ):
        assert e in entities, e
    assert data[("/world", "ViewCoordinates:xyz")][0][1] == [[3, 5, 1]]  # right, forward, up
    scene = [e for e in entities if e.startswith("/world/scene/") and e.count("/") == 3]
    assert len(scene) == summary["scene_objects"] > 5
    assert "/world/scene/ceiling/box" in entities
    # Moving objects on their paths, at the logged state times.
    from fwavsim.world import Scene

    movers = [o for o in Scene.from_record(ep.scene()).objects if o.path is not None]
    assert len(movers) == summary["moving_objects"] == 3
    t, pos = _temporal(data, f"/world/scene/{movers[0].name}", "Transform3D:translation")
    assert len(t) == summary["state_rows"]
    np.testing.assert_allclose(np.array(pos)[5, 0], movers[0].pose_at(t[5] / 1e6)[0], atol=1e-6)
    assert np.linalg.norm(np.array(pos)[-1, 0] - np.array(pos)[0, 0]) > 1e-3  # it moves

    state, lidar = ep.table("state"), ep.table("lidar")
    stride = summary["state_stride"]
    assert stride == 10  # 2 kHz state rows -> 200 Hz
    times, _ = _temporal(data, "/world/vehicle", "Transform3D:translation")
    np.testing.assert_array_equal(times, state["t_us"][::stride])
    assert summary["state_rows"] == len(times) == 50
    for e, c in (
        ("/world/vehicle/wing_left", "Transform3D:quaternion"),
        ("/world/forces/wing_right", "Arrows3D:vectors"),
        ("/plots/joints/right", "Scalars:scalars"),
    ):
        np.testing.assert_array_equal(_temporal(data, e, c)[0], times)

    times, points = _temporal(data, "/world/lidar/points", "Points3D:positions")
    np.testing.assert_array_equal(times, lidar["t_us"])
    assert summary["lidar_scans"] == len(times) == ep.meta["rows"]["lidar"] == 2
    assert [len(p) for p in points] == list(lidar["points"])
    assert summary["lidar_points"] == lidar["points"].sum()
    _, boxes = _temporal(data, "/world/lidar/boxes", "Boxes3D:centers")
    assert [len(b) for b in boxes] == list(lidar["boxes"])
    _, classes = _temporal(data, "/world/lidar/points", "Points3D:class_ids")
    np.testing.assert_array_equal(classes[1], ep.scan(1)["class_id"])

    _, frames = _temporal(data, "/world/camera", "Transform3D:translation")
    assert summary["camera_frames"] == len(frames) == ep.meta["rows"]["camera"] == 2
    _, rgb = _temporal(data, "/world/camera/image/rgb", "EncodedImage:blob")
    assert bytes(rgb[0][0]) == (ep.path / "camera" / "rgb" / "000000.png").read_bytes()
    _, depth = _temporal(data, "/world/camera/image/depth", "DepthImage:buffer")
    mm = np.frombuffer(bytes(depth[1][0]), np.uint16).reshape(60, 80)
    with Image.open(ep.path / "camera" / "depth" / "000001.png") as png:
        np.testing.assert_array_equal(mm, np.array(png))  # the stored millimetres
    assert summary["bytes"] == path.stat().st_size


def test_values_match_the_tables(recorded):
    """Logged positions, quaternions, arrows and plots are the state rows' values (to
    float32 rounding where Rerun stores float32)."""
    _, ep, summary, _, data = recorded
    state = ep.table("state")
    rows = slice(None, None, summary["state_stride"])
    _, pos = _temporal(data, "/world/vehicle", "Transform3D:translation")
    expect = np.column_stack([state[k][rows] for k in ("px", "py", "pz")])
    np.testing.assert_array_equal(np.array(pos)[:, 0], expect.astype(np.float32))
    _, quat = _temporal(data, "/world/vehicle", "Transform3D:quaternion")
    expect = np.column_stack([state[k][rows] for k in ("qx", "qy", "qz", "qw")])
    np.testing.assert_allclose(np.array(quat)[:, 0], expect, atol=1e-7)
    _, force = _temporal(data, "/world/forces/wing_left", "Arrows3D:vectors")
    expect = np.column_stack([state[f"force_l_{a}"][rows] for a in "xyz"])
    np.testing.assert_allclose(
        np.array(force)[:, 0] / rerun_view.FORCE_SCALE_M_PER_N, expect, rtol=1e-6, atol=1e-9
    )
    _, lift = _temporal(data, "/plots/force/signed_lift", "Scalars:scalars")
    np.testing.assert_array_equal(np.array(lift)[:, 1], state["signed_lift_r"][rows])  # float64
    _, wind = _temporal(data, "/plots/wind/body", "Scalars:scalars")
    np.testing.assert_array_equal(np.array(wind)[:, 2], state["wind_body_z"][rows])


def test_wing_poses_match_mujoco(recorded):
    """Vehicle and wing transforms composed as the viewer does equal MuJoCo's wing body
    frames for the same joint angles."""
    cfg, ep, summary, _, data = recorded
    state = ep.table("state")
    vm = build_vehicle(cfg.vehicle, dt_s=cfg.sim.dt_s)
    d = mujoco.MjData(vm.model)
    _, pos = _temporal(data, "/world/vehicle", "Transform3D:translation")
    _, quat = _temporal(data, "/world/vehicle", "Transform3D:quaternion")
    wings = {
        side: (
            _temporal(data, f"/world/vehicle/wing_{side}", "Transform3D:translation")[1],
            _temporal(data, f"/world/vehicle/wing_{side}", "Transform3D:quaternion")[1],
        )
        for side in ("left", "right")
    }
    cols = [f"{a}_{s}" for s in "lr" for a in ("phi", "theta", "psi")]
    for k in (0, 7, 23, 49):
        row = k * summary["state_stride"]
        d.qpos[:7] = [state[c][row] for c in ("px", "py", "pz", "qw", "qx", "qy", "qz")]
        d.qpos[vm.joint_qpos] = [state[c][row] for c in cols]
        mujoco.mj_kinematics(vm.model, d)
        body = Rotation.from_quat(quat[k][0])
        for side, (w_pos, w_quat) in wings.items():
            b = vm.body_wing[side]
            world_pos = np.array(pos[k][0]) + body.apply(w_pos[k][0])
            world_rot = (body * Rotation.from_quat(w_quat[k][0])).as_matrix()
            np.testing.assert_allclose(world_pos, d.xpos[b], atol=1e-6)
            np.testing.assert_allclose(world_rot, d.xmat[b].reshape(3, 3), atol=2e-6)


def test_sweep_points_are_motion_compensated(recorded):
    """Sweep points in the scan-start sensor frame lie inside their static objects' boxes
    (the files' points, each in the frame of its own time, do not)."""
    _, ep, _, _, data = recorded
    moving = {
        o["instance"]
        for o in json.loads((ep.path / "scene.json").read_text())["objects"]
        if o["moving"]
    }
    _, logged = _temporal(data, "/world/lidar/points", "Points3D:positions")
    for i, points in enumerate(logged):
        scan = ep.scan(i)
        assert len(np.unique(scan["time_offset_s"])) > 50  # many slices, many poses
        worst = {"logged": 0.0, "file": 0.0}
        for name, xyz in (("logged", np.array(points)), ("file", scan["points"][:, :3])):
            for b in scan["boxes"]:
                if int(b["instance"]) in moving:
                    continue
                inside = scan["instance"] == int(b["instance"])
                centre = np.array([float(b[k]) for k in ("cx", "cy", "cz")])
                size = np.array([float(b[k]) for k in ("sx", "sy", "sz")])
                rot = Rotation.from_quat([float(b[k]) for k in ("qx", "qy", "qz", "qw")])
                local = rot.inv().apply(xyz[inside] - centre)
                worst[name] = max(worst[name], float(np.max(np.abs(local) - size / 2)))
        assert worst["logged"] < 1e-5
        assert worst["file"] > 0.05


def test_camera_at_mid_exposure(recorded):
    """The camera is logged at mid-exposure with the pose of the state row there (mount
    plus the frame's vibration offset) and OpenCV axes: z along body x, x along -body y."""
    cfg, ep, _, _, data = recorded
    state, camera = ep.table("state"), ep.table("camera")
    times, pos = _temporal(data, "/world/camera", "Transform3D:translation")
    _, quat = _temporal(data, "/world/camera", "Transform3D:quaternion")
    readout_s = json.loads((ep.path / "camera" / "camera_info.json").read_text())["readout_s"]
    ticks = np.round((readout_s / 2 + camera["exposure_s"] / 2) / cfg.sim.dt_s)
    mid = camera["t_us"] + np.rint(ticks * cfg.sim.dt_s * 1e6).astype(np.int64)
    np.testing.assert_array_equal(times, mid)
    checked = 0
    for i, t in enumerate(times):
        row = np.flatnonzero(state["t_us"] == t)
        if not row.size:
            continue
        row = row[0]
        body = Rotation.from_quat([state[k][row] for k in ("qx", "qy", "qz", "qw")])
        mount = np.asarray(cfg.sensors.camera.position_m)
        mount += [camera[f"vib_{a}"][i] for a in "xyz"]
        expect = np.array([state[k][row] for k in ("px", "py", "pz")]) + body.apply(mount)
        np.testing.assert_allclose(pos[i][0], expect, atol=1e-6)
        cam = Rotation.from_quat(quat[i][0]).as_matrix()
        np.testing.assert_allclose(cam[:, 2], body.as_matrix()[:, 0], atol=1e-6)
        np.testing.assert_allclose(cam[:, 0], -body.as_matrix()[:, 1], atol=1e-6)
        checked += 1
    assert checked >= 1


def test_same_episode_same_data_and_limits(recorded, tmp_path):
    """A second recording of the episode decodes to the same data (the .rrd bytes differ:
    Rerun's row and chunk ids are time-based and random); the limits cut what is logged."""
    _, ep, summary, _, data = recorded
    again = rerun_view.write_recording(ep.path, tmp_path / "b.rrd")
    assert {k: v for k, v in again.items() if k != "bytes"} == {
        k: v for k, v in summary.items() if k != "bytes"
    }
    assert _decode(tmp_path / "b.rrd") == data
    (store,) = RrdReader(tmp_path / "b.rrd").recordings()
    assert store.application_id == rerun_view.APPLICATION_ID
    assert store.recording_id == rerun_view.recording_id(ep.meta)
    assert "seed3-episode0000" in store.recording_id

    cut = rerun_view.write_recording(
        ep.path, tmp_path / "c.rrd", max_scans=1, max_frames=0, state_stride=25
    )
    assert (cut["lidar_scans"], cut["camera_frames"], cut["state_rows"]) == (1, 0, 20)
    cut_data = _decode(tmp_path / "c.rrd")
    assert len(_temporal(cut_data, "/world/lidar/points", "Points3D:positions")[1]) == 1
    assert not any(e.startswith("/world/camera") for e, _ in cut_data)
    with pytest.raises(ValueError, match="state_stride"):
        rerun_view.write_recording(ep.path, tmp_path / "d.rrd", state_stride=0)


def test_instantaneous_points_as_in_the_files(tmp_path):
    """Instantaneous scans are logged exactly as the files hold them (sensor frame)."""
    lidar = {"columns": 180}
    cfg = _cfg(duration_s=0.15, scene={"type": "room"}, sensors={"lidar": lidar})
    run_episode_to(cfg, tmp_path, 0)
    ep = open_episode(episode_dir(tmp_path, 0))
    summary = rerun_view.write_recording(ep.path, tmp_path / "i.rrd")
    assert (summary["lidar_scans"], summary["camera_frames"]) == (1, 0)
    _, points = _temporal(_decode(tmp_path / "i.rrd"), "/world/lidar/points", "Points3D:positions")
    np.testing.assert_array_equal(np.array(points[0]), ep.scan(0)["points"][:, :3])
