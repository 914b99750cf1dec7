"""Appearance randomisation: deterministic per seed, recorded, changing the pixels and not
the labels' geometry; distractors placed as the scene's objects are."""

import json
import math

import mujoco
import numpy as np
import pytest

from fwavsim.config import ConfigError
from fwavsim.config.schema import SceneConfig
from fwavsim.diagnostics.scene_preview import export_scene
from fwavsim.io.reader import open_episode
from fwavsim.pipeline import build_episode, run_episode_to
from fwavsim.world import FreeSpace, generate_scene
from fwavsim.world.appearance import FAMILIES, Texture, texture_image
from fwavsim.world.scene import Scene

from .conftest import episode_with
from .test_scene import _footprint_distance

STILL = {"exposure_ev": [0.0, 0.0], "distractors": [0, 0], "posters": [0, 0]}


def _scene(seed: int, look: dict | None, app_seed: int = 0) -> Scene:
    cfg = SceneConfig(type="room", appearance=look)
    return generate_scene(
        cfg,
        (0.0, 0.0, 1.0),
        np.random.default_rng(seed),
        appearance_rng=np.random.default_rng(app_seed),
    )


def _geometry(scene: Scene, classes=None) -> list:
    return [
        (
            o.instance_id,
            o.name,
            o.class_name,
            o.position,
            o.yaw,
            [(p.kind, p.size, p.pos, p.euler) for p in o.parts],
            o.path and o.path.record(),
        )
        for o in scene.objects
        if classes is None or o.class_name in classes
    ]


@pytest.mark.parametrize("family", FAMILIES)
def test_textures_are_pure_tileable_and_in_their_colours(family):
    t = Texture(family, (0.8, 0.2, 0.1), (0.1, 0.3, 0.9), scale=4, angle_deg=45, seed=3, tile_m=0.5)
    a, b = texture_image(t, 64), texture_image(t, 64)
    assert a.shape == (64, 64, 3) and a.dtype == np.uint8 and np.array_equal(a, b)
    # Every pixel mixes the two colours: on the segment between them.
    lo, hi = np.minimum(t.rgb1, t.rgb2) * 255 - 1, np.maximum(t.rgb1, t.rgb2) * 255 + 1
    assert np.all((a >= lo) & (a <= hi))
    assert a.std() > 10  # a pattern, not a flat colour
    # Tileable: across the seam the image changes no more than across the sharpest line
    # inside (a checker's cell edge, a stripe's flank; smooth noise has no sharp one).
    x = a.astype(float)
    for axis in (0, 1):
        inside = np.abs(np.diff(x, axis=axis)).mean(axis=(1 - axis, 2)).max()
        seam = np.abs(np.take(x, 0, axis) - np.take(x, -1, axis)).mean()
        assert seam <= inside + 1, (axis, seam, inside)
    other = texture_image(Texture(family, t.rgb1, t.rgb2, 4, 45, 4, 0.5), 64)
    assert family in ("stripes", "checker") or not np.array_equal(a, other)


def test_appearance_is_deterministic_recorded_and_leaves_the_geometry():
    look = {"distractors": [3, 6], "posters": [2, 4]}
    a, b = _scene(4, look, 1), _scene(4, look, 1)
    assert json.dumps(a.record()) == json.dumps(b.record())
    c = _scene(4, look, 2)
    assert c.appearance.record() != a.appearance.record()
    plain = _scene(4, None)
    labelled = {"structure", "furniture", "obstacle", "dynamic", "vegetation"}
    # The labelled objects are those of the plain scene, in place and numbered alike; the
    # distractors come after them.
    assert _geometry(a, labelled) == _geometry(c, labelled) == _geometry(plain)
    assert [o.class_name for o in a.objects[len(plain.objects) :]] == ["other"] * (
        len(a.objects) - len(plain.objects)
    )
    assert any(o.name.startswith("poster") for o in a.objects)
    assert any(o.name.startswith("clutter") for o in a.objects)
    # Recorded: the scene back from scene.json is the same scene.
    again = Scene.from_record(json.loads(json.dumps(a.record())))
    assert json.dumps(again.record()) == json.dumps(a.record())


def _footprint(obj):
    """An object's bird's-eye footprint, its box turned by its yaw (a shapely polygon)."""
    shapely = pytest.importorskip("shapely")
    centre, half = obj.local_box()
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    rot = np.array([[c, -s], [s, c]])
    corners = [centre[:2] + half[:2] * np.array(k) for k in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    return shapely.Polygon([np.asarray(obj.position[:2]) + rot @ k for k in corners])


def test_distractors_keep_clear_of_the_spawn_and_the_furniture():
    for seed in range(6):
        scene = _scene(seed, {"distractors": [6, 6], "posters": [4, 4]}, seed)
        clutter = [o for o in scene.objects if o.name.startswith("clutter")]
        assert clutter, seed
        for obj in clutter:
            assert _footprint_distance(obj, obj.parts[0], (0.0, 0.0)) > 0.6
        standing = [
            o
            for o in scene.objects
            if o.path is None and not o.name.startswith(("wall_", "ceiling", "clutter", "poster"))
        ]
        assert standing, seed
        for obj in clutter:  # footprints apart from each piece of furniture and each other
            others = standing + [o for o in clutter if o is not obj]
            mine = _footprint(obj)
            assert all(mine.intersection(_footprint(o)).area < 1e-12 for o in others), seed
        assert FreeSpace(scene).is_free((0.0, 0.0, 1.0), clearance_m=0.5)
        lo, hi = scene.bounds
        for obj in scene.objects:
            if obj.name.startswith("poster"):
                (part,) = obj.parts
                assert part.size[1] * 2 < 0.01  # flat, on the wall's inner face
                c, h = obj.local_box()
                assert lo[2] + 0.5 < obj.position[2] + c[2] - h[2]
                assert obj.position[2] + c[2] + h[2] < hi[2]


def _render(tmp_path, name: str, look: dict | None):
    scene = {"type": "room", "seed": 11, "room_size_m": [6.0, 5.0, 3.0]}
    if look is not None:
        scene["appearance"] = look
    cfg = episode_with(
        {
            "duration_s": 0.25,
            "scene": scene,
            "sensors": {
                "camera": {
                    "preset": "custom",
                    "rate_hz": 10.0,
                    "width": 96,
                    "height": 72,
                    "hfov_deg": 90.0,
                    "blur": "off",
                    "noise": False,
                    "auto_exposure": False,
                    "exposure_s": 0.02,
                }
            },
        }
    )
    run_episode_to(cfg, tmp_path / name, 0)
    ep = open_episode(tmp_path / name / "episode_0000")
    frames = [ep.frame(i) for i in range(2)]
    return ep, {kind: [f[kind] for f in frames] for kind in ("rgb", "class_id", "instance")}


def test_appearance_changes_the_pixels_and_not_the_labels(tmp_path):
    """Rendered: the same seeds give the same image bytes; another appearance seed (or
    none) changes the colour image and leaves the class and instance images as they were.
    Without distractors and at a fixed exposure: auto-exposure would adapt to the new
    brightness, and a frame's labels are rendered at its mid-exposure time."""
    ep1, one = _render(tmp_path, "one", {**STILL, "seed": 1})
    _, again = _render(tmp_path, "again", {**STILL, "seed": 1})
    _, two = _render(tmp_path, "two", {**STILL, "seed": 2})
    _, plain = _render(tmp_path, "plain", None)
    for i in range(2):
        assert np.array_equal(one["rgb"][i], again["rgb"][i])
        for kind in ("class_id", "instance"):
            assert np.array_equal(one[kind][i], two[kind][i])
            assert np.array_equal(one[kind][i], plain[kind][i])
        for other in (two, plain):
            diff = np.abs(one["rgb"][i].astype(float) - other["rgb"][i].astype(float))
            assert diff.mean() > 5.0, diff.mean()
    record = json.loads((ep1.path / "scene.json").read_text())
    assert record["appearance"]["seed"] == 1 and record["seed"] == 11


def test_bad_appearance_is_refused_naming_the_field():
    with pytest.raises(ConfigError, match=r"scene.appearance.*lights"):
        episode_with({"scene": {"type": "room", "appearance": {"lights": [3, 1]}}})
    with pytest.raises(ConfigError, match=r"scene.appearance.families"):
        episode_with({"scene": {"type": "room", "appearance": {"families": ["marble"]}}})
    with pytest.raises(ConfigError, match=r"seed_per_episode needs seed"):
        episode_with({"scene": {"type": "room", "seed_per_episode": True}})


def test_exported_mjcf_carries_the_textures(tmp_path):
    """MJCF cannot hold image buffers: the export writes them as PNG files beside it, and
    the model loads from the file with the same texture images."""
    cfg = episode_with({"scene": {"type": "room", "seed": 2, "appearance": {"seed": 5}}})
    out = export_scene(cfg, tmp_path / "room.xml")
    built = build_episode(cfg, 0).sim.model
    loaded = mujoco.MjModel.from_xml_path(str(out))
    assert loaded.ntex == built.ntex > 0 and loaded.nlight == built.nlight
    assert np.array_equal(loaded.tex_data, built.tex_data)


def test_textures_vary_across_vertical_faces():
    """A checker on a box's side face varies along both image axes: objects wear cube
    maps (a 2-D texture on a box is projected along its z axis and streaks its sides)."""
    from fwavsim.sensors.render import OffscreenRenderer
    from fwavsim.world.appearance import Appearance
    from fwavsim.world.build import add_scene
    from fwavsim.world.scene import BOX, Part, SceneObject

    scene = Scene(kind="room")
    scene.add(SceneObject("slab", "structure", [Part(BOX, (1.0, 0.05, 1.0), (0, 0, 1.0))]))
    checker = Texture("checker", (0.9, 0.9, 0.9), (0.1, 0.1, 0.1), 4, 0, 0, 1.0)
    scene.appearance = Appearance(
        families=("checker",), textures={1: checker}, lights=[], ambient=0.9
    )
    spec = mujoco.MjSpec()
    add_scene(spec, scene)
    spec.worldbody.add_camera(name="c", pos=[0.0, -2.5, 1.0], xyaxes=[1, 0, 0, 0, 0, 1])
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    r = OffscreenRenderer(model, 120, 120)
    rgb, _ = r.render(data, 0)
    r.close()
    face = rgb[40:80, 40:80].mean(axis=2)  # inside the slab's face
    along_x, along_z = face.std(axis=1).mean(), face.std(axis=0).mean()
    assert along_x > 40 and along_z > 40, (along_x, along_z)
