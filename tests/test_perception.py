"""The perception studies (docs/perception.md): the split dataset, then the tiny CI
versions of the segmentation and detection studies through the CLI."""

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fwavsim.studies.perception.data import SCENE_SEEDS, plan, read_splits
from fwavsim.studies.perception.seg_eval import SegScores

from .conftest import cli_in_process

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


def cli(*args: str) -> subprocess.CompletedProcess:
    # In this process: a new interpreter per study would import torch and the rest again.
    return cli_in_process(*args)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A tiny perception dataset: 2 training rooms, 1 each for val, test and test_shift."""
    root = tmp_path_factory.mktemp("perception")
    (root / "tiny.toml").write_text(TINY)
    done = cli(
        "dataset",
        "perception",
        str(root / "tiny.toml"),
        "--out",
        str(root / "data"),
        "--train",
        "2",
        "--val",
        "1",
        "--test",
        "1",
        "--test-shift",
        "1",
        "--workers",
        "0",
    )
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
    families = {
        name: {
            t["family"]
            for s in _scenes(data / name)
            for t in [*s["appearance"]["textures"].values(), s["appearance"]["ground"]]
        }
        for name in record["splits"]
    }
    assert families["test_shift"] == {"wood"}
    assert families["train"] and "wood" not in families["train"] | families["test"]
    # test_shift is test in other patterns: the same objects, distractors included, the
    # same colours, lights and exposure, the same flight.
    test, shift = _scenes(data / "test")[0], _scenes(data / "test_shift")[0]
    assert test["objects"] == shift["objects"]
    look, shifted = test["appearance"], shift["appearance"]
    for key in ("lights", "ambient", "exposure_ev"):
        assert look[key] == shifted[key], key
    assert look["textures"].keys() == shifted["textures"].keys()
    for k, t in look["textures"].items():
        assert (t["rgb1"], t["rgb2"]) == (
            shifted["textures"][k]["rgb1"],
            shifted["textures"][k]["rgb2"],
        )
    state = [
        (data / name / "episode_0000" / "state.csv").read_bytes() for name in ("test", "test_shift")
    ]
    assert state[0] == state[1]


def test_split_plans_are_checked():
    assert [s.scene_seed for s in plan({"train": 3, "test": 2})] == [
        SCENE_SEEDS["train"],
        SCENE_SEEDS["test"],
    ]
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


def test_segmentation_classes_weights_and_constant_baseline():
    """The head has the classes with training pixels; the loss weights follow their
    definitions; the scores map back to class ids, so a class seen only in a test set
    counts with IoU 0; the constant baseline scores what it must."""
    from fwavsim.studies.perception.segmentation import (
        IGNORE_TARGET,
        class_facts,
        class_weights,
        constant_probabilities,
        evaluate,
    )

    # Three 2 x 4 training images: structure (1) 14 pixels, furniture (2) 6, obstacle (3)
    # 2 (in image 2 only), class 0 twice; no dynamic, vegetation or other.
    labels = np.array(
        [
            [[1, 1, 1, 1], [1, 2, 2, 0]],
            [[1, 1, 1, 1], [1, 2, 2, 2]],
            [[1, 1, 1, 1], [2, 3, 3, 0]],
        ],
        np.uint8,
    )
    head, facts = class_facts(labels, "inverse-sqrt")
    assert head.ids == (1, 2, 3)
    assert facts["head"] == ["structure", "furniture", "obstacle"]
    assert facts["left_out"] == ["dynamic", "vegetation", "other"]
    assert facts["most_frequent"] == "structure"
    assert facts["train_pixels"]["structure"] == 14 and facts["train_pixels"]["vegetation"] == 0
    f = np.array([14, 6, 2]) / 22  # of the labelled pixels
    np.testing.assert_allclose(head.weights, 1 / np.sqrt(f))
    assert list(facts["weights"]) == facts["head"]
    # Median frequency: each class over the labelled pixels of the images holding it.
    g = np.array([14 / 22, 6 / 22, 2 / 7])  # the median: obstacle's
    np.testing.assert_allclose(class_weights(labels, (1, 2, 3), "median-frequency"), g[2] / g)
    np.testing.assert_allclose(class_weights(labels, (1, 2, 3), "none"), 1.0)
    with pytest.raises(ValueError, match="class_weights 'sqrt'"):
        class_weights(labels, (1, 2, 3), "sqrt")
    # Targets: channels, class 0 and classes not in the head ignored.
    np.testing.assert_array_equal(
        head.targets(np.array([0, 1, 2, 3, 4, 6])), [IGNORE_TARGET, 0, 1, 2, IGNORE_TARGET, -100]
    )
    np.testing.assert_array_equal(head.class_ids(np.array([0, 1, 2])), [1, 2, 3])
    # A test image with dynamic (4), a class train never had: perfect on the others.
    truth = np.array([[[1, 1, 2, 3], [4, 4, 1, 0]]], np.uint8)
    channels = head.targets(np.where(truth == 4, 1, truth))  # dynamic predicted as structure
    channels[channels == IGNORE_TARGET] = 0
    probs = np.eye(3)[channels].transpose(0, 3, 1, 2)  # the head's (1, 3, 2, 4)
    scores = head.class_scores(probs)
    assert scores.shape == (1, 7, 2, 4) and not scores[:, [0, 4, 5, 6]].any()
    r = evaluate(lambda images: scores, np.zeros((1, 2, 4, 3), np.uint8), truth, 1)
    assert r["iou"]["dynamic"] == 0.0 and r["iou"]["vegetation"] is None
    assert r["iou"]["structure"] == pytest.approx(3 / 5)  # 3 right, 2 dynamic taken for it
    assert r["miou"] == pytest.approx((3 / 5 + 1 + 1 + 0) / 4)  # dynamic in the mean
    assert r["ap"]["dynamic"] == pytest.approx(2 / 7)  # a constant score: its pixel share
    # The constant baseline through the same evaluator: IoU n_s / n of structure, 0 else.
    r = evaluate(constant_probabilities(1), np.zeros((1, 2, 4, 3), np.uint8), truth, 1)
    assert r["iou"] == {
        "structure": 3 / 7,
        "furniture": 0.0,
        "obstacle": 0.0,
        "dynamic": 0.0,
        "vegetation": None,
        "other": None,
    }
    assert r["miou"] == pytest.approx(3 / 7 / 4) and r["pixel_accuracy"] == 3 / 7


@pytest.mark.parametrize("study, model", [("segmentation", "pspnet"), ("detection", "centerpoint")])
def test_a_study_resumes_a_model_cut_off_mid_training(study, model, data, tmp_path, monkeypatch):
    """A model cut off while writing its second epoch's checkpoint: the first epoch's
    checkpoint is intact (atomic writes), and --resume continues from it to the scores,
    curve and kept epoch of an uninterrupted run (detection: with copy-paste drawn from
    the restored random state)."""
    import importlib

    import torch

    from fwavsim.studies.perception import training

    mod = importlib.import_module(f"fwavsim.studies.perception.{study}")
    if study == "segmentation":
        s = mod.SegSettings(epochs=3, batch_size=2, timing_runs=1, threads=1)
        run = mod.run_segmentation
    else:
        s = mod.DetSettings(epochs=3, batch_size=2, timing_runs=1, threads=1, gt_paste=2)
        run = mod.run_detection
    whole = run(data, tmp_path / "whole", [model], s)

    class CutOffError(Exception):
        pass

    save = torch.save

    def cut_in_epoch_2(state, path):
        if state["epoch"] == 2:
            Path(path).write_bytes(b"half a checkpoint")
            raise CutOffError
        save(state, path)

    out = tmp_path / "cut"
    ckpt = training.checkpoint_path(out, model)
    monkeypatch.setattr(torch, "save", cut_in_epoch_2)
    with pytest.raises(CutOffError):
        run(data, out, [model], s)
    monkeypatch.undo()
    assert torch.load(ckpt, weights_only=True)["epoch"] == 1
    assert json.loads((out / "results.json").read_text())["models"] == {}
    lines = []
    again = run(data, out, [model], s, lines.append, resume=True)
    assert f"{model}: resumed after epoch 1/3" in lines
    a, b = again["models"][model], whole["models"][model]
    for key in ("test", "test_shift", "best_epoch"):
        assert a[key] == b[key], key
    drop_wall = [{k: v for k, v in row.items() if k != "wall_s"} for row in a["curve"]]
    assert drop_wall == [{k: v for k, v in row.items() if k != "wall_s"} for row in b["curve"]]
    assert again["complete"] and not ckpt.exists()  # done with once results.json has it
    assert not list(out.glob("checkpoints/.*"))  # no partial file left
    # A checkpoint is continued only by the run that wrote it.
    torch.save(
        {"format": training.CHECKPOINT_FORMAT, "name": "unet", "samples": 4, "settings": {}}, ckpt
    )
    with pytest.raises(ValueError, match="checkpoint of another run"):
        training.train_epochs(
            "pspnet",
            torch.nn.Linear(1, 1),
            s,
            4,
            lambda rng: iter(()),
            weight_decay=0.0,
            checkpoint=ckpt,
        )


# The parameter counts of the architectures (M) with a 7-class head: U-Net and DeepLabV3+
# on ResNet-34 as segmentation-models-pytorch counts them, PSPNet's in use (its first three
# stages; smp counts about 21.4 M, the unused stages included), SegFormer-B2; and the
# parameters per head class (the last convolution's weights and bias).
PARAMS_M = {"unet": 24.44, "deeplabv3plus": 22.44, "pspnet": 1.53, "segformer-b2": 27.35}
HEAD_PARAMS = {
    "unet": 16 * 9 + 1,
    "deeplabv3plus": 256 + 1,
    "pspnet": 512 * 9 + 1,
    "segformer-b2": 768 + 1,
}


def test_tiny_segmentation_study_through_the_cli(data, tmp_path):
    """The CI version: one epoch on the tiny dataset, every model, through the CLI; the
    metrics are read back. It checks the pipeline, not the models (docs/perception.md
    has the full study)."""
    out = tmp_path / "seg"
    done = cli(
        "study",
        "segmentation",
        "--data",
        str(data),
        "--out",
        str(out),
        "--epochs",
        "1",
        "--batch-size",
        "2",
        "--timing-runs",
        "2",
        "--threads",
        "1",
    )
    assert done.returncode == 0, done.stderr + done.stdout
    results = json.loads((out / "results.json").read_text())
    assert set(results["models"]) == set(PARAMS_M)
    assert results["images"]["train"] >= 2 and results["image_size"] == [64, 48]
    classes = results["classes"]
    assert classes["head"] == [n for n, k in classes["train_pixels"].items() if k > 0]
    assert "vegetation" in classes["left_out"]  # no plant indoors
    assert list(classes["weights"]) == classes["head"] and classes["weighting"] == "inverse-sqrt"
    missing = 7 - len(classes["head"])  # channels fewer than a 7-class head
    for name, r in results["models"].items():
        params = PARAMS_M[name] - missing * HEAD_PARAMS[name] / 1e6
        assert r["params_m"] == pytest.approx(params, abs=0.005), name
        assert r["gflops"] > 0 and r["infer_ms"] > 0 and len(r["curve"]) == 1
        for test in ("test", "test_shift"):
            m = r[test]
            assert 0 <= m["miou"] <= 1 and 0 <= m["pixel_accuracy"] <= 1 and 0 <= m["map"] <= 1
            assert sum(m["pixels"].values()) > 0
            # Per class: an IoU wherever the class is in the truth; mIoU the mean of those
            # given (a class predicted but absent scores 0).
            iou = m["iou"]
            assert all(iou[c] is not None for c, n in m["pixels"].items() if n > 0)
            given = [v for v in iou.values() if v is not None]
            assert all(0 <= v <= 1 for v in given) and m["miou"] == pytest.approx(np.mean(given))
            unseen = [c for c, n in m["pixels"].items() if n > 0 and c not in classes["head"]]
            assert classes["test_only"][test] == unseen  # counted, with IoU 0
        assert (out / f"panel_{name}.png").stat().st_size > 0
    # The baseline: the most frequent training class everywhere, by the same evaluator.
    base = results["baseline"]
    assert base["class"] == classes["most_frequent"] == "structure"
    for test in ("test", "test_shift"):
        px = base[test]["pixels"]
        share = px["structure"] / sum(px.values())
        assert base[test]["pixel_accuracy"] == pytest.approx(share)
        present = sum(n > 0 for n in px.values())
        assert base[test]["miou"] == pytest.approx(share / present)
        assert base[test]["map"] == pytest.approx(1 / present)  # each AP its class's share
    table = (out / "table.md").read_text()
    labels = ("U-Net", "DeepLabV3+", "PSPNet", "SegFormer-B2", "constant (structure)")
    assert all(f"| {label} |" in table for label in labels)
    assert "left out (no training pixel): " in table and "Loss weights (inverse-sqrt)" in table
    assert (out / "learning_curves.png").is_file()
    bad = cli(
        "study",
        "segmentation",
        "--data",
        str(data),
        "--models",
        "fcn",
        "--out",
        str(tmp_path / "bad"),
    )
    assert bad.returncode == 2 and "unknown model(s) ['fcn']" in bad.stderr
    bad = cli("study", "segmentation", "--data", str(data), "--class-weights", "sqrt")
    assert bad.returncode == 2 and "--class-weights 'sqrt': choose from inverse-sqrt" in bad.stderr
    # --resume after an interruption that lost the last model (results.json is written
    # after every model): the three finished ones are kept, the last is trained again from
    # its own seed, and gives what the uninterrupted run gave.
    args = [
        "study",
        "segmentation",
        "--data",
        str(data),
        "--out",
        str(out),
        "--epochs",
        "1",
        "--batch-size",
        "2",
        "--timing-runs",
        "2",
        "--threads",
        "1",
        "--resume",
    ]
    cut = {
        **results,
        "complete": False,
        "models": {k: v for k, v in results["models"].items() if k != "pspnet"},
    }
    (out / "results.json").write_text(json.dumps(cut))
    (out / "panel_pspnet.png").unlink()
    done = cli(*args)
    assert done.returncode == 0, done.stderr + done.stdout
    again = json.loads((out / "results.json").read_text())
    assert again["complete"] and again["resumed"] == ["unet", "deeplabv3plus", "segformer-b2"]
    assert list(again["models"]) == list(results["models"])  # the order asked for
    for name in again["resumed"]:
        assert again["models"][name] == results["models"][name], name
    fresh, first = again["models"]["pspnet"], results["models"]["pspnet"]
    for key in ("test", "test_shift", "best_epoch", "params_m", "gflops"):
        assert fresh[key] == first[key], key
    assert [r["train_loss"] for r in fresh["curve"]] == [r["train_loss"] for r in first["curve"]]
    assert (out / "panel_pspnet.png").stat().st_size > 0


def _dense_weight(conv):
    """A sparse convolution's weight as conv3d's (cout, cin, k, k, k)."""
    k = conv.kernel
    return conv.weight.reshape(k, k, k, *conv.weight.shape[1:]).permute(4, 3, 0, 1, 2)


def test_sparse_convolution_is_conv3d_at_the_active_sites():
    """Our sparse convolutions (SECOND's encoder) against torch's dense conv3d: the same
    values at the output's active sites, and the same gradients (spconv's CPU backward
    gets these wrong: docs/perception.md)."""
    import torch
    import torch.nn.functional as F

    from fwavsim.studies.perception.sparse_conv import SparseConv3d, SparseTensor, SubMConv3d

    torch.manual_seed(0)
    shape = (9, 10, 11)
    coords = torch.unique(
        torch.stack(
            [
                torch.randint(0, 2, (300,)),
                torch.randint(0, 9, (300,)),
                torch.randint(0, 10, (300,)),
                torch.randint(0, 11, (300,)),
            ],
            1,
        ),
        dim=0,
    )
    feats = torch.randn(len(coords), 3, dtype=torch.float64, requires_grad=True)
    x = SparseTensor(feats, coords, shape, 2)
    for conv, stride, pad in (
        (SubMConv3d(3, 4), 1, 1),
        (SparseConv3d(3, 4, 3, 2, 1), 2, 1),
        (SparseConv3d(3, 4, 3, (2, 1, 1), (1, 0, 1)), (2, 1, 1), (1, 0, 1)),
    ):
        conv = conv.double()
        y = conv(x)
        ref = F.conv3d(x.dense(), _dense_weight(conv), stride=stride, padding=pad)
        b, z, yy, xx = y.coords.unbind(1)
        np.testing.assert_allclose(y.features.detach(), ref[b, :, z, yy, xx].detach(), atol=1e-12)
        if stride == 1:
            assert torch.equal(y.coords, coords)  # submanifold: the input's sites
        else:  # every site the dense output is nonzero at is active in ours
            assert y.shape == tuple(ref.shape[2:])
            nonzero = ref.abs().sum(1) > 0
            active = torch.zeros_like(nonzero)
            active[b, z, yy, xx] = True
            assert not (nonzero & ~active).any()
        g = torch.randn_like(y.features)
        ours = torch.autograd.grad((y.features * g).sum(), [conv.weight, feats])
        dense_out = torch.zeros_like(ref)
        dense_out[b, :, z, yy, xx] = g
        w = _dense_weight(conv)
        theirs = torch.autograd.grad(
            (F.conv3d(x.dense(), w, stride=stride, padding=pad) * dense_out).sum(),
            [conv.weight, feats],
        )
        for a, c in zip(ours, theirs, strict=True):
            np.testing.assert_allclose(a, c, atol=1e-10)


def test_kitti_labels_read_back_as_the_scans_boxes(data, tmp_path):
    """The detection study reads our KITTI export: its boxes, converted back from the
    camera frame, are the scan's ground-truth boxes in the levelled LiDAR frame, and each
    point's class group is its class in the episode's scan."""
    from scipy.spatial.transform import Rotation

    from fwavsim.io.reader import open_dataset
    from fwavsim.studies.perception.detection import GROUPS, export_split, read_kitti
    from fwavsim.world.semantics import CLASS_BY_NAME

    (training,) = export_split(data / "test", tmp_path / "kitti")[:1]
    frames = read_kitti(training)
    assert [f["frame"] for f in read_kitti(training, per_room=1)] == [frames[0]["frame"]]
    episode = open_dataset(data / "test").episode(0)
    checked = 0
    for i, frame in enumerate(frames):
        calib = dict(
            line.split(":", 1)
            for line in (training / "calib" / f"{i:06d}.txt").read_text().splitlines()
        )
        rot_ls = np.array(calib["Tr_sensor_to_velo"].split(), float).reshape(3, 4)[:, :3]
        scan = episode.scan(i)
        for name, c in GROUPS.items():
            want = scan["class_id"] == CLASS_BY_NAME[name.lower()].id
            np.testing.assert_array_equal(frame["point_group"] == c, want)
        for b in scan["boxes"]:
            if b["class"].capitalize() not in GROUPS or int(b["points"]) == 0:
                continue
            v = {
                k: float(b[k]) for k in ("qw", "qx", "qy", "qz", "cx", "cy", "cz", "sx", "sy", "sz")
            }
            rot = rot_ls @ Rotation.from_quat([v["qx"], v["qy"], v["qz"], v["qw"]]).as_matrix()
            if abs(rot[2, 2]) < 0.9999:  # tilted (a swinging weight): labelled upright
                continue
            centre = rot_ls @ np.array([v["cx"], v["cy"], v["cz"]])
            k = int(np.argmin(np.linalg.norm(frame["boxes"][:, :3] - centre, axis=1)))
            got = frame["boxes"][k]
            np.testing.assert_allclose(got[:3], centre, atol=1e-5)
            np.testing.assert_allclose(got[3:6], [v["sx"], v["sy"], v["sz"]], atol=1e-5)
            yaw = np.arctan2(rot[1, 0], rot[0, 0])
            assert abs(np.sin(got[6] - yaw)) < 1e-5  # the same box (heading modulo pi)
            assert frame["labels"][k] == GROUPS[b["class"].capitalize()]
            checked += 1
    assert checked >= 3


def test_an_export_of_another_format_is_written_again(data, tmp_path):
    """The study keeps an export only of the same episode and export format: one written
    before the points were de-skewed (format 1) is replaced, the current one kept."""
    from fwavsim.io.kitti_object import FORMAT_VERSION
    from fwavsim.studies.perception.detection import export_split

    (training,) = export_split(data / "test", tmp_path / "kitti")[:1]
    stamp = training.parent / "source.json"
    marker = training / "kept"
    marker.touch()
    export_split(data / "test", tmp_path / "kitti")
    assert marker.exists()  # same format: kept
    source = json.loads(stamp.read_text())
    assert source["format_version"] == FORMAT_VERSION == 2
    stamp.write_text(json.dumps({**source, "format_version": 1}))
    export_split(data / "test", tmp_path / "kitti")
    assert not marker.exists()
    assert json.loads(stamp.read_text()) == source


def test_detection_takes_scans_evenly_spaced():
    """--scans-per-room and --max-scans take scans evenly spaced, first and last
    included, and all of them where there are no more than asked."""
    from fwavsim.studies.perception.detection import evenly_spaced

    assert evenly_spaced(14, 5).tolist() == [0, 3, 6, 10, 13]
    assert evenly_spaced(14, 1).tolist() == [0]
    assert evenly_spaced(14, 2).tolist() == [0, 13]
    assert evenly_spaced(3, 5).tolist() == [0, 1, 2]
    assert len(evenly_spaced(1000, 999)) == 999


def test_tiny_detection_study_through_the_cli(data, tmp_path):
    """The CI version: one epoch on the tiny dataset, every detector and the no-learning
    baseline, through the CLI; the metrics are read back. It checks the pipeline, not the
    models."""
    from fwavsim.studies.perception.detection import GROUP_NAMES

    out = tmp_path / "det"
    study = ("study", "detection", "--data", str(data), "--out", str(out), "--epochs", "1")
    study += ("--timing-runs", "1", "--threads", "1", "--scans-per-room", "2")
    done = cli(*study)
    assert done.returncode == 0, done.stderr + done.stdout
    results = json.loads((out / "results.json").read_text())
    assert list(results["models"]) == ["cluster-fit", "pointpillars", "second", "centerpoint"]
    assert results["scans"]["train"] >= 2 and sum(results["objects"]["test"].values()) > 0
    assert results["settings"]["gt_paste"] == 10 and results["settings"]["scans_per_room"] == 2
    for name, r in results["models"].items():
        assert r["infer_ms"] > 0
        if name == "cluster-fit":
            assert r["params_m"] == 0 and r["curve"] == []
        else:
            assert r["params_m"] > 0 and len(r["curve"]) == 1
            assert np.isfinite(r["curve"][0]["train_loss"])
        for test in ("test", "test_shift"):
            m = r[test]
            for key in ("ap3d", "ap_bev", "ap_bev25", "ap_centre"):
                assert set(m[key]) == set(GROUP_NAMES), key
                for group, ap in m[key].items():  # a score wherever there are objects
                    assert (ap is None) == (m["objects"][group] == 0), (test, key, group)
                    assert ap is None or 0.0 <= ap <= 1.0
                assert 0.0 <= m[f"mean_{key}"] <= 1.0
        assert (out / f"bev_{name}.png").stat().st_size > 0
    assert (out / "kitti" / "train" / "episode_0000" / "training" / "label_2").is_dir()
    table = (out / "table.md").read_text()
    assert "PointPillars" in table and "Cluster-and-fit (no learning)" in table
    bad = cli(
        "study",
        "detection",
        "--data",
        str(data),
        "--models",
        "pv-rcnn",
        "--out",
        str(tmp_path / "bad"),
    )
    assert bad.returncode == 2 and "PV-RCNN is not implemented" in bad.stderr
    # --resume of the finished study keeps every model (nothing is trained again).
    done = cli(*study, "--resume")
    assert done.returncode == 0, done.stderr + done.stdout
    again = json.loads((out / "results.json").read_text())
    assert again["resumed"] == list(results["models"]) and again["complete"]
    assert again["models"] == results["models"]


def test_a_detector_learns_its_training_scans():
    """CenterPoint fits two synthetic scans (boxes of points, one per class, on a small
    grid) until it finds their objects: targets, losses and decoding agree with the
    evaluator."""
    import torch

    from fwavsim.studies.perception.det_models import Grid, build
    from fwavsim.studies.perception.detection import DetSettings, score

    rng = np.random.default_rng(0)
    frames = []
    for _ in range(2):
        boxes = np.array(
            [
                [
                    rng.uniform(-1.6, 1.6),
                    rng.uniform(-1.6, 1.6),
                    -0.6,
                    0.8,
                    0.5,
                    0.8,
                    rng.uniform(-np.pi, np.pi),
                ]
                for _ in range(3)
            ]
        )
        pts = []
        for b in boxes:  # points on each box's surface, in the box's frame then turned
            local = rng.uniform(-0.5, 0.5, (300, 3)) * b[3:6]
            c, s = np.cos(b[6]), np.sin(b[6])
            xy = local[:, :2] @ np.array([[c, s], [-s, c]])
            pts.append(np.column_stack([xy + b[:2], local[:, 2] + b[2], np.full(300, 0.5)]))
        frames.append(
            {
                "points": np.vstack(pts).astype(np.float32),
                "boxes": boxes,
                "labels": np.array([0, 1, 2]),
            }
        )
    torch.manual_seed(0)
    grid = Grid(lo=(-2.4, -2.4, -1.6), hi=(2.4, 2.4, 2.4))
    model = build("centerpoint", grid, np.tile([0.8, 0.5, 0.8], (3, 1)), np.full(3, -0.6))
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    pts = [torch.from_numpy(f["points"]) for f in frames]
    targets = [
        (torch.from_numpy(f["boxes"]).float(), torch.from_numpy(f["labels"])) for f in frames
    ]
    for _ in range(150):
        model.train()
        loss = model.loss(model(pts), targets)
        opt.zero_grad()
        loss.backward()
        opt.step()
    result = score(model, frames, DetSettings(batch_size=2))
    assert result["mean_ap_bev"] > 0.8 and result["mean_ap3d"] > 0.6, result


def _bev_corners(boxes):
    """The bird's-eye corners (n, 4, 2) of boxes (n, 7)."""
    boxes = np.asarray(boxes, float)
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    sx, sy = np.array([1, -1, -1, 1]), np.array([1, 1, -1, -1])
    lx, ly = sx * boxes[:, 3:4] / 2, sy * boxes[:, 4:5] / 2
    return np.stack(
        [
            boxes[:, :1] + lx * c[:, None] - ly * s[:, None],
            boxes[:, 1:2] + lx * s[:, None] + ly * c[:, None],
        ],
        -1,
    )


def _same_boxes(a, b, atol):
    """Whether boxes a and b (n, 7) are the same boxes: the same corners (in any order,
    so a heading and its reverse agree) and the same vertical extent."""
    ca, cb = _bev_corners(a), _bev_corners(b)
    gap = np.linalg.norm(ca[:, :, None] - cb[:, None, :], axis=-1).min(2).max(1)
    return (gap < atol) & np.all(np.abs(a[:, [2, 5]] - b[:, [2, 5]]) < atol, axis=1)


def test_anchor_yaw_round_trip_is_exact_for_every_yaw():
    """The anchor head's residuals decoded give back the boxes encoded, for every yaw
    (a 0.1 deg grid over a full turn) on every anchor heading and class: directly, and
    through the head's target assignment and decoding. (The sine of an unwrapped yaw
    difference gave wrong boxes for about half the yaws.)"""
    import shapely
    import torch

    from fwavsim.studies.perception.det_eval import bev_polygons
    from fwavsim.studies.perception.det_models import AnchorHead, decode_boxes, encode_boxes

    sizes = np.array([[0.8, 0.5, 0.8], [0.4, 0.4, 1.7], [0.3, 0.3, 1.0]])
    head = AnchorHead(8, (2, 3), 0.5, (-0.75, -0.5, -1.6), sizes, np.array([-0.6, -0.1, -0.5]))
    anchors = head.anchors.double()  # every anchor: 3 classes x 2 headings x 6 cells
    yaws = torch.arange(-1800, 1800, dtype=torch.float64) * math.pi / 1800
    a = anchors.repeat(len(yaws), 1)
    rng = np.random.default_rng(0)
    g = a + torch.from_numpy(rng.uniform(-0.2, 0.2, a.shape))  # near each anchor
    g[:, 3:6] = a[:, 3:6] * torch.from_numpy(rng.uniform(0.5, 1.5, (len(a), 3)))
    g[:, 6] = yaws.repeat_interleave(len(anchors))
    back = decode_boxes(encode_boxes(g, a), a).numpy()
    assert _same_boxes(back, g.numpy(), 1e-9).all()
    # Through the head: boxes of every yaw at the cells, their positive anchors' targets
    # as the network's output, decoded best-first.
    pairs = []
    for chunk in torch.split(torch.arange(0, 3600, 7, dtype=torch.float64) * math.pi / 1800, 6):
        boxes = head.anchors.view(6, 6, 7)[: len(chunk), 0].clone()
        boxes[:, 6] = chunk.float()
        labels = torch.arange(len(chunk)) % 3
        boxes[:, 3:6] = torch.from_numpy(sizes[labels.numpy()]).float()
        _, _, reg_t, pos, arg = head.targets(boxes, labels)
        assert pos.any()
        logits = torch.full((len(pos),), -30.0)
        logits[pos] = torch.linspace(3.0, -3.0, int(pos.sum()))
        ((got, _, cls),) = head.decode((logits[None], reg_t[None]), top=int(pos.sum()))
        want = boxes[arg[pos]].double().numpy()
        assert _same_boxes(got.double().numpy(), want, 1e-4).all()
        assert torch.equal(cls, labels[arg[pos]])
        pairs.append((got.double().numpy(), want))
    got, want = (np.vstack(x) for x in zip(*pairs, strict=True))
    inter = shapely.area(shapely.intersection(bev_polygons(got), bev_polygons(want)))
    assert (inter / (want[:, 3] * want[:, 4])).min() > 0.9999  # BEV IoU 1: the same boxes


def _surface_scan(rng, boxes, labels, floor_z, per_box=400):
    """A synthetic scan: points on the sides and tops of ``boxes`` (n, 7), each with its
    box's class in ``point_group``, and a floor of points at ``floor_z`` [m] (group -1)."""
    pts, group = [], []
    for b, c in zip(boxes, labels, strict=True):
        face = rng.integers(0, 5, per_box)  # +x, -x, +y, -y, top
        u = rng.uniform(-0.5, 0.5, (per_box, 3))
        u[face == 0, 0], u[face == 1, 0] = 0.5, -0.5
        u[face == 2, 1], u[face == 3, 1] = 0.5, -0.5
        u[face == 4, 2] = 0.5
        local = u * b[3:6]
        c_, s_ = np.cos(b[6]), np.sin(b[6])
        x = b[0] + local[:, 0] * c_ - local[:, 1] * s_
        y = b[1] + local[:, 0] * s_ + local[:, 1] * c_
        pts.append(np.column_stack([x, y, b[2] + local[:, 2]]))
        group.append(np.full(per_box, c))
    gx, gy = np.meshgrid(np.linspace(-3.5, 3.5, 60), np.linspace(-3.5, 3.5, 60))
    pts.append(np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, floor_z)]))
    group.append(np.full(gx.size, -1))
    xyz = np.vstack(pts)
    return {
        "points": np.column_stack([xyz, np.full(len(xyz), 0.5)]).astype(np.float32),
        "point_group": np.concatenate(group).astype(np.int8),
        "boxes": np.asarray(boxes, float),
        "labels": np.asarray(labels, np.int64),
    }


def _on_floor(x, y, dx, dy, dz, yaw, floor_z):
    return [x, y, floor_z + dz / 2, dx, dy, dz, yaw]


def test_cluster_fit_baseline_scores_high_on_scans_of_known_boxes():
    """The no-learning baseline on synthetic scans (points on the objects' sides and tops,
    a floor): its boxes are the objects', standing ones down to the floor, a hanging one
    not, a thin pole and two neighbours kept apart, so it scores AP 1 in every metric."""
    from fwavsim.studies.perception.detection import ClusterFit, DetSettings, score

    rng = np.random.default_rng(1)
    frames = []
    for floor in (-1.0, -1.3):
        boxes = [
            _on_floor(1.0, 0.5, 0.9, 0.5, 0.8, 0.4, floor),  # a table
            _on_floor(1.0, -0.5, 0.5, 0.5, 0.9, -1.2, floor),  # a chair 0.27 m beside it
            _on_floor(-1.5, 1.0, 0.35, 0.35, 1.7, 0.0, floor),  # a person
            _on_floor(-1.0, -2.0, 0.05, 0.05, 2.0, 0.0, floor),  # a pole
            [2.0, 2.0, floor + 2.1, 0.3, 0.3, 0.5, 0.7],  # a lamp hanging at 1.85-2.35 m
        ]
        frames.append(_surface_scan(rng, boxes, [0, 0, 1, 2, 2], floor))
    dets = ClusterFit().detect(frames[0])
    assert [len(d[0]) for d in dets] == [2, 1, 2]
    lamp = dets[2][0][np.argmax(dets[2][0][:, 2])]
    np.testing.assert_allclose(lamp[2] - lamp[5] / 2, -1.0 + 1.85, atol=0.02)  # not extended
    result = score(ClusterFit(), frames, DetSettings())
    for key in ("ap3d", "ap_bev", "ap_bev25", "ap_centre"):
        assert result[f"mean_{key}"] == 1.0, (key, result)


def _paste_frames(rng):
    a = _surface_scan(
        rng,
        [
            _on_floor(1.0, 1.0, 0.9, 0.5, 0.8, 0.3, -1.0),
            _on_floor(-2.0, 0.0, 0.4, 0.4, 1.7, 0, -1.0),
        ],
        [0, 1],
        -1.0,
    )
    b = _surface_scan(
        rng,
        [
            _on_floor(1.1, 1.2, 0.6, 0.6, 0.9, 0.0, -1.4),  # meets a's table: never pasted
            _on_floor(-1.0, -2.0, 0.05, 0.05, 2.0, 0.0, -1.4),
            _on_floor(2.0, -1.5, 0.4, 0.4, 0.4, 0.5, -1.4),
            _on_floor(0.0, 2.5, 0.4, 0.4, 1.6, 0.0, -1.4),
            _on_floor(-1.0, 2.0, 0.5, 0.5, 0.9, 1.0, -1.4),
        ],
        [0, 2, 2, 1, 0],
        -1.4,
    )
    return a, b


def test_gt_paste_adds_objects_with_their_points_and_no_overlap():
    """Ground-truth copy-paste: the pasted boxes hold the pasted points and nothing of the
    scan's own, meet no box of the scan nor each other, stand on the scan's floor, fill
    each class up to the count asked; the same seed pastes the same."""
    from fwavsim.studies.perception.det_eval import iou_matrix
    from fwavsim.studies.perception.detection import gt_database, paste_objects, points_in_boxes

    rng = np.random.default_rng(2)
    a, b = _paste_frames(rng)
    database = gt_database([a, b])
    assert [len(d) for d in database] == [3, 2, 2]  # every box, each with its points
    pts, boxes, labels = paste_objects(a, database, 3, np.random.default_rng(7))
    n0 = len(a["boxes"])
    np.testing.assert_array_equal(boxes[:n0], a["boxes"])
    pasted = boxes[n0:]
    assert len(pasted) >= 3
    assert np.bincount(labels, minlength=3).max() <= 3
    overlap = iou_matrix(boxes, boxes, "bev")
    np.fill_diagonal(overlap, 0.0)
    assert not overlap.any()
    np.testing.assert_allclose(pasted[:, 2] - pasted[:, 5] / 2, -1.0, atol=1e-9)  # a's floor
    own = ~points_in_boxes(a["points"][:, :3], pasted).any(1)
    kept = int(own.sum())
    np.testing.assert_array_equal(pts[:kept], a["points"][own])
    grown = np.add(pasted, [0, 0, 0, 1e-4, 1e-4, 1e-4, 0])  # float32 points on the faces
    inside = points_in_boxes(pts[kept:, :3], grown)
    assert inside.any(1).all()  # every pasted point in a pasted box
    assert (inside.sum(0) >= 5).all()
    assert not points_in_boxes(pts[:kept, :3], pasted).any()
    again = paste_objects(a, database, 3, np.random.default_rng(7))
    for x, y in zip(again, (pts, boxes, labels), strict=True):
        np.testing.assert_array_equal(x, y)
    assert paste_objects(a, database, 0, np.random.default_rng(7))[1] is a["boxes"]


@pytest.mark.parametrize(
    "command, runner, want",
    [
        (
            "segmentation",
            "run_segmentation",
            {
                "epochs": 3,
                "batch_size": 4,
                "lr": 0.01,
                "seed": 7,
                "threads": 1,
                "max_images": 5,
                "timing_runs": 2,
                "class_weights": "none",
            },
        ),
        (
            "detection",
            "run_detection",
            {
                "epochs": 3,
                "batch_size": 2,
                "lr": 0.01,
                "seed": 7,
                "threads": 1,
                "max_scans": 5,
                "scans_per_room": 2,
                "timing_runs": 2,
                "gt_paste": 0,
            },
        ),
    ],
)
def test_study_options_reach_the_settings(command, runner, want, tmp_path, monkeypatch):
    """Each option of a trained study sets the settings field of its name (the command
    forwards them by name): every field an option names gets the value given."""
    import dataclasses
    import importlib

    got = {}

    def capture(data, out, names, settings, progress, resume):
        got.update(dataclasses.asdict(settings))
        raise SystemExit(0)

    mod = importlib.import_module(f"fwavsim.studies.perception.{command}")
    monkeypatch.setattr(mod, runner, capture)
    data = tmp_path / "data"
    data.mkdir()
    options = [a for k, v in want.items() for a in (f"--{k.replace('_', '-')}", str(v))]
    result = cli_in_process(
        "study", command, "--data", str(data), "--out", str(tmp_path / "o"), *options
    )
    assert result.returncode == 0, result.stderr
    assert {k: got[k] for k in want} == want
    assert got["device"] == "cpu"
