"""Procedural scenes: reproducible, the spawn kept free, every geom labelled, moving
objects moving, collisions named, free-space queries, preview and export."""

import math

import mujoco
import numpy as np
import pytest

from fwavsim.config import ConfigError, load_vehicle
from fwavsim.config.schema import SceneConfig
from fwavsim.pipeline import build_episode, make_scene
from fwavsim.sim.seeding import episode_seed_sequence
from fwavsim.sim.simulator import Simulator
from fwavsim.vehicle.builder import build_vehicle
from fwavsim.world import CLASSES, FreeSpace, generate_scene

from .conftest import short_episode

ROOM = {"type": "room"}


def _scene(seed, **kw):
    return generate_scene(
        SceneConfig(**{**ROOM, **kw}), (0.0, 0.0, 1.0), np.random.default_rng(seed)
    )


def _signature(scene):
    return [
        (
            o.name,
            o.class_name,
            np.round(o.position, 12).tolist(),
            round(o.yaw, 12),
            [(p.kind, p.size, p.pos) for p in o.parts],
        )
        for o in scene.objects
    ]


def _footprint_distance(obj, part, point) -> float:
    """Exact horizontal distance from ``point`` to an upright part's footprint: a yawed
    rectangle for a box, a disc for a cylinder, capsule or sphere (the generator tilts no
    part)."""
    assert part.euler[0] == part.euler[1] == 0.0
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    centre = np.asarray(obj.position[:2]) + np.array([[c, -s], [s, c]]) @ np.asarray(part.pos[:2])
    rel = np.asarray(point) - centre
    if part.kind != "box":
        return max(float(np.linalg.norm(rel)) - part.size[0], 0.0)
    yaw = obj.yaw + part.euler[2]
    local = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]]) @ rel
    return float(np.linalg.norm(np.maximum(np.abs(local) - np.asarray(part.size[:2]), 0.0)))


def test_same_seed_same_scene_and_model():
    a, b, c = _scene(5), _scene(5), _scene(6)
    assert _signature(a) == _signature(b) != _signature(c)
    cfg = short_episode(scene=ROOM)
    setups = [build_episode(cfg) for _ in range(2)]
    xml = [setup.sim.vehicle.spec.to_xml() for setup in setups]
    assert xml[0] == xml[1]
    # The episode flies in make_scene's room, drawn from the episode's seed stream.
    scene = make_scene(cfg, episode_seed_sequence(cfg.seed, 0))
    assert scene.objects and _signature(scene) == _signature(setups[0].sim.vehicle.scene.scene)


@pytest.mark.parametrize("kind", ["room", "outdoor"])
def test_no_object_near_the_spawn_or_waypoints(kind):
    keep = [(1.0, 0.5, 1.2)]
    for seed in range(10):
        cfg = SceneConfig(type=kind, keep_out_m=0.6)
        scene = generate_scene(cfg, (0.0, 0.0, 1.0), np.random.default_rng(seed), keep_points=keep)
        assert len([o for o in scene.objects if o.class_name != "structure"]) >= 8
        for obj in scene.objects:
            if obj.class_name == "structure" and obj.name.startswith(("wall", "ceiling")):
                continue
            if obj.path is None:
                for part in obj.parts:
                    for p in ((0.0, 0.0), keep[0][:2]):
                        assert _footprint_distance(obj, part, p) > 0.6, (seed, obj.name)
            else:
                for t in np.linspace(0.0, 20.0, 201):
                    pos, _, _ = obj.path.pose(t)
                    assert math.dist(pos[:2], (0.0, 0.0)) > 0.6, (seed, obj.name)
        free = FreeSpace(scene)
        assert free.is_free((0.0, 0.0, 1.0), clearance_m=0.5)


def test_every_scene_geom_is_labelled():
    model = build_vehicle(load_vehicle("fwavsim-default"), scene=_scene(1))
    reg = model.scene
    names = [
        mujoco.mj_id2name(model.model, mujoco.mjtObj.mjOBJ_GEOM, g)
        for g in range(model.model.ngeom)
    ]
    for g, name in enumerate(names):
        if name and name.startswith("obj/"):
            obj = reg.scene.objects[reg.geom_instance[g] - 1]
            assert name.split("/")[1] == obj.name and reg.geom_class[g] == obj.class_id > 0
        elif name != "ground":
            assert reg.geom_instance[g] == 0 and reg.geom_class[g] == 0  # the vehicle
    present = {CLASSES[c].name for c in np.unique(reg.geom_class)}
    assert {"structure", "furniture", "obstacle", "dynamic"} <= present


def test_moving_objects_move_and_boxes_follow():
    cfg = short_episode(scene=ROOM, duration_s=1.0)
    sim = build_episode(cfg).sim
    reg = sim.vehicle.scene
    movers = [i for i, o in enumerate(reg.scene.objects) if o.path is not None]
    assert len(movers) == 3
    sim.run(1)
    before = reg.boxes(sim.data)[movers, 2:5].copy()
    sim.run(5000)  # 0.5 s
    after = reg.boxes(sim.data)[movers, 2:5]
    assert np.all(np.linalg.norm(after - before, axis=1) > 0.05)


def test_scene_record_round_trips_and_poses_objects_as_the_simulator(tmp_path):
    """scene.json's record rebuilds the scene (paths included), and ``pose_at`` puts every
    object, moving or not, where the simulator has its body."""
    from fwavsim.world import Scene

    cfg = short_episode(scene={"type": "room", "dynamic_objects": 6}, duration_s=1.0)
    sim = build_episode(cfg).sim
    reg = sim.vehicle.scene
    record = reg.scene.record()
    again = Scene.from_record(record)
    assert again.record() == record
    assert sum(o.path is not None for o in again.objects) == 6
    t = 0.37
    reg.move(sim.data, t)
    mujoco.mj_kinematics(sim.model, sim.data)
    for i, obj in enumerate(again.objects):
        pos, rot = obj.pose_at(t)
        np.testing.assert_allclose(pos, sim.data.xpos[reg.body[i]], atol=1e-12)
        np.testing.assert_allclose(rot, sim.data.xmat[reg.body[i]].reshape(3, 3), atol=1e-9)
    swinging = [o for o in again.objects if o.path is not None and o.path.swing is not None]
    assert swinging and abs(swinging[0].pose_at(t)[1][2, 1]) > 1e-3  # tilted about x


def test_collision_names_the_object():
    scene = _scene(2)
    target = next(o for o in scene.objects if o.name.startswith("table"))
    _, half = target.local_box()
    model = build_vehicle(
        load_vehicle("fwavsim-default"),
        scene=scene,
        base_position_m=(target.position[0], target.position[1], target.position[2] + 2 * half[2]),
    )
    sim = Simulator(model)
    sim.reset(position_m=(target.position[0], target.position[1], target.position[2] + 2 * half[2]))
    assert sim.in_ground_contact() and sim.contact_object() == target.name


def test_free_space_queries():
    scene = _scene(3)
    free = FreeSpace(scene)
    pillar = next(o for o in scene.objects if o.name.startswith("pillar"))
    assert not free.is_free((pillar.position[0], pillar.position[1], 1.0), clearance_m=0.05)
    assert not free.is_free((100.0, 0.0, 1.0))  # outside the scene
    lo = scene.bounds[0]
    corner = (lo[0] + 0.3, lo[1] + 0.3, 2.7)  # under the ceiling, above the furniture
    assert free.reachable((0.0, 0.0, 1.0), corner, clearance_m=0.1)


@pytest.mark.parametrize(
    ("scene", "match"),
    [
        ({"type": "room", "room_size_m": [1.0, 6.0, 3.0]}, "room_size_m"),
        ({"type": "room", "furniture": {"piano": 1}}, "scene.furniture"),
        ({"type": "room", "obstacles": {"box": -1}}, "scene.obstacles"),
        ({"type": "cave"}, "scene.type"),
        ({"type": "room", "doorways": 5}, "scene.doorways"),
    ],
)
def test_bad_scene_config_refused(scene, match):
    with pytest.raises(ConfigError, match=match):
        short_episode(scene=scene)


def test_room_sensors_preset_builds():
    from fwavsim.config import load_episode

    setup = build_episode(load_episode("room-sensors"))
    assert [s.name for s in setup.sensors] == ["imu", "lidar", "camera"]
    assert len(setup.sim.vehicle.scene.scene.objects) > 15
