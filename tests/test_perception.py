"""The perception studies (docs/perception.md): the split dataset, then the tiny CI
versions of the segmentation and detection studies through the CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest

from fwavsim.studies.perception_data import SCENE_SEEDS, plan, read_splits
from fwavsim.studies.seg_eval import SegScores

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


def test_segmentation_scores_on_constructed_cases():
    names = ["unlabelled", "a", "b", "c"]
    truth = np.array([[[0, 1, 1, 2], [2, 2, 3, 3]]])  # (1, 2, 4); pixel 0 is ignored
    perfect = np.eye(4)[truth].transpose(0, 3, 1, 2)  # one-hot scores (1, 4, 2, 4)
    s = SegScores(4, names)
    s.add(perfect, truth)
    r = s.result()
    assert r["miou"] == r["pixel_accuracy"] == r["map"] == 1.0
    assert r["pixels"] == {"a": 2, "b": 3, "c": 2}
    # Predict b for one of a's pixels and for one of c's; the ignored pixel says c.
    pred = truth.copy()
    pred[0, 0, 0], pred[0, 0, 1], pred[0, 1, 3] = 3, 2, 2
    s = SegScores(4, names)
    s.add(np.eye(4)[pred].transpose(0, 3, 1, 2), truth)
    r = s.result()
    assert r["iou"] == {"a": 1 / 2, "b": 3 / 5, "c": 1 / 2}  # TP / (TP + FP + FN)
    assert r["pixel_accuracy"] == 5 / 7 and r["miou"] == pytest.approx((1 / 2 + 3 / 5 + 1 / 2) / 3)
    # AP of graded scores: class a's two pixels score 0.9 and 0.6, a b pixel 0.7 for a.
    scores = np.full((1, 4, 2, 4), 0.1)
    scores[0, 1, 0, 1], scores[0, 1, 0, 2], scores[0, 1, 0, 3] = 0.9, 0.6, 0.7
    s = SegScores(4, names)
    s.add(scores, truth)
    # Ranked: a (0.9), b (0.7), a (0.6): recall 1/2 at precision 1, 1 at precision 2/3.
    assert s.average_precision(1) == pytest.approx(0.5 * 1 + 0.5 * 2 / 3)


# The parameter counts of the architectures as the literature gives them (M): U-Net and
# DeepLabV3+ on ResNet-34 as segmentation-models-pytorch builds them, PSPNet on its first
# three stages, SegFormer-B2 (27.4 M with a 7-class head).
PARAMS_M = {"unet": 24.44, "deeplabv3plus": 22.44, "pspnet": 1.53, "segformer-b2": 27.35}


def test_tiny_segmentation_study_through_the_cli(data, tmp_path):
    """The CI version: one epoch on the tiny dataset, every model, through the CLI; the
    metrics are read back. It checks the pipeline, not the models (docs/perception.md
    has the full study)."""
    out = tmp_path / "seg"
    done = cli("study", "segmentation", "--data", str(data), "--out", str(out), "--epochs", "1",
               "--batch-size", "2", "--timing-runs", "2", "--threads", "2")  # fmt: skip
    assert done.returncode == 0, done.stderr + done.stdout
    results = json.loads((out / "results.json").read_text())
    assert set(results["models"]) == set(PARAMS_M)
    assert results["images"]["train"] >= 2 and results["image_size"] == [64, 48]
    for name, r in results["models"].items():
        assert r["params_m"] == pytest.approx(PARAMS_M[name], abs=0.01), name
        assert r["gflops"] > 0 and r["infer_ms"] > 0 and len(r["curve"]) == 1
        for test in ("test", "test_shift"):
            m = r[test]
            assert 0 <= m["miou"] <= 1 and 0 <= m["pixel_accuracy"] <= 1 and 0 <= m["map"] <= 1
            assert sum(m["pixels"].values()) > 0
        assert (out / f"panel_{name}.png").stat().st_size > 0
    table = (out / "table.md").read_text()
    assert all(label in table for label in ("U-Net", "DeepLabV3+", "PSPNet", "SegFormer-B2"))
    assert (out / "learning_curves.png").is_file()
    bad = cli("study", "segmentation", "--data", str(data), "--models", "fcn", "--out",
              str(tmp_path / "bad"))  # fmt: skip
    assert bad.returncode == 2 and "unknown model(s) ['fcn']" in bad.stderr
