"""The perception studies (docs/perception.md): the split dataset, then the tiny CI
versions of the segmentation and detection studies through the CLI."""

import json
import subprocess
import sys

import pytest

from fwavsim.studies.perception_data import SCENE_SEEDS, plan, read_splits

# The perception preset cut down: 0.45 s per room, a 64 x 48 camera and a sparse LiDAR at
# 5 Hz (frames and scans at 0.2 and 0.4 s).
TINY = """name = "perception-tiny"
seed = 0
duration_s = 0.45
vehicle = "fwavsim-default"
[initial]
position_m = [0.0, 0.0, 1.0]
[reference]
type = "hover"
position_m = [0.0, 0.0, 1.0]
[logging]
state_rate_hz = 1000.0
[scene]
type = "room"
room_size_m = [6.0, 5.0, 3.0]
[scene.appearance]
[sensors.lidar]
preset = "vlp-16"
columns = 256
mode = "sweep"
rate_hz = 5.0
offset_s = 0.2
[sensors.camera]
preset = "ov5647"
rate_hz = 5.0
offset_s = 0.2
width = 64
height = 48
"""


def cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fwavsim.cli", *args], capture_output=True,
                          text=True, timeout=timeout)  # fmt: skip


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A tiny perception dataset: 2 training rooms, 1 each for val, test and test_shift."""
    root = tmp_path_factory.mktemp("perception")
    (root / "tiny.toml").write_text(TINY)
    done = cli("dataset", "perception", str(root / "tiny.toml"), "--out", str(root / "data"),
               "--train", "2", "--val", "1", "--test", "1", "--test-shift", "1",
               "--workers", "2")  # fmt: skip
    assert done.returncode == 0, done.stderr + done.stdout
    return root / "data"


def _scenes(split_dir):
    return [json.loads(p.read_text()) for p in sorted(split_dir.glob("episode_*/scene.json"))]


def test_splits_share_no_scene_seed_and_shift_the_textures(data):
    record = read_splits(data)
    seeds = {name: {s["seed"] for s in _scenes(data / name)} for name in record["splits"]}
    for name, split in record["splits"].items():
        assert sorted(seeds[name]) == split["scene_seeds"]  # as recorded, one room each
        assert len(seeds[name]) == split["episodes"] == split["complete"]
    assert not seeds["train"] & seeds["val"]
    assert not seeds["train"] & seeds["test"]
    assert not seeds["val"] & seeds["test"]
    assert seeds["test_shift"] == seeds["test"]  # the same rooms, in other textures
    families = {name: {t["family"] for s in _scenes(data / name)
                       for t in [*s["appearance"]["textures"].values(), s["appearance"]["ground"]]}
                for name in record["splits"]}  # fmt: skip
    assert families["test_shift"] == {"wood"}
    assert families["train"] and "wood" not in families["train"] | families["test"]
    test, shift = _scenes(data / "test")[0], _scenes(data / "test_shift")[0]
    geometry = [(o["instance"], o["class"], o["position_m"]) for o in test["objects"]
                if o["class"] != "other"]  # fmt: skip
    assert geometry == [(o["instance"], o["class"], o["position_m"]) for o in shift["objects"]
                        if o["class"] != "other"]  # fmt: skip


def test_split_plans_are_checked():
    assert [s.scene_seed for s in plan({"train": 3, "test": 2})] == [SCENE_SEEDS["train"],
                                                                     SCENE_SEEDS["test"]]  # fmt: skip
    with pytest.raises(ValueError, match="test_shift re-uses the rooms of test"):
        plan({"test": 1, "test_shift": 2})
    with pytest.raises(ValueError, match=r"unknown split\(s\) \['dev'\]"):
        plan({"dev": 1})
    done = cli("dataset", "perception", "default", "--train", "1", "--out", "/nonexistent/x")
    assert done.returncode == 2 and "need [scene.appearance]" in done.stderr, done.stderr
