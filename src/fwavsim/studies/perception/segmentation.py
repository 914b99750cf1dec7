"""The segmentation study (the seed paper's Table I): ``fwavsim study segmentation``.

Each model of :data:`fwavsim.studies.perception.seg_models.MODELS` is trained from scratch
on the camera frames of a perception dataset's ``train`` split (``fwavsim dataset
perception``), the checkpoint of best validation mIoU kept, and scored on ``test`` (unseen
rooms) and ``test_shift`` (the same rooms in a held-out texture family): per-class IoU,
mIoU, pixel accuracy and mAP (:mod:`fwavsim.studies.perception.seg_eval`), parameters,
GFLOPs at the data's image size (``torch.utils.flop_counter``: one multiply-add counts 2)
and CPU inference time per image (batch 1, the median of timed runs after warm-up).

Training: AdamW (lr, weight decay 1e-4) with a cosine schedule, cross-entropy ignoring
class 0, random horizontal flips; the order of images and flips comes from the seed, and
so do the initial weights. ``OUT`` receives ``results.json`` (data, settings, machine, and
per model its metrics, learning curve and wall times; rewritten after each model, with
``complete`` true after the last), ``table.md``,
``learning_curves.png`` and ``panel_<model>.png`` (test images: image, truth,
prediction), each written atomically.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fwavsim.io.reader import open_dataset
from fwavsim.studies.perception.seg_eval import SegScores
from fwavsim.studies.perception.training import (
    TrainSettings,
    inference_ms,
    run_trained,
    study_splits,
    train_epochs,
)
from fwavsim.studies.runner import markdown_rows, percent
from fwavsim.world.semantics import CLASSES

MEAN = np.array([0.485, 0.456, 0.406], np.float32)  # ImageNet statistics, the usual input
STD = np.array([0.229, 0.224, 0.225], np.float32)  # normalisation of these architectures
TEST_SETS = ("test", "test_shift")
PANEL_IMAGES = 4


@dataclass(frozen=True)
class SegSettings(TrainSettings):
    """The segmentation study's settings: :class:`TrainSettings`, the images per split at
    most (None: all), and the inference timing runs."""

    max_images: int | None = None
    timing_runs: int = 20


def load_split(split_dir: Path, limit: int | None = None) -> tuple[np.ndarray, np.ndarray, list]:
    """A split's camera frames: RGB (n, h, w, 3) uint8, class ids (n, h, w) uint8 and
    (episode, frame) of each, in episode and frame order; at most ``limit``, taken evenly
    over the split. ValueError naming the split if it has no labelled frame."""
    images, labels, refs = [], [], []
    dataset = open_dataset(split_dir)
    for k in range(len(dataset)):
        episode = dataset.episode(k)
        if "camera" not in episode.streams:
            continue
        for i in range(len(episode.table("camera")["frame"])):
            frame = episode.frame(i)
            if "class_id" in frame:
                images.append(frame["rgb"][..., :3])
                labels.append(frame["class_id"])
                refs.append((episode.path.name, i))
    if not images:
        raise ValueError(f"{split_dir}: no camera frames with class images")
    if limit is not None and len(images) > limit:
        keep = np.linspace(0, len(images) - 1, limit).round().astype(int)
        images, labels, refs = ([x[i] for i in keep] for x in (images, labels, refs))
    return np.stack(images), np.stack(labels).astype(np.uint8), refs


def _tensor(images: np.ndarray):
    import torch

    x = (images.astype(np.float32) / 255.0 - MEAN) / STD
    return torch.from_numpy(np.ascontiguousarray(x.transpose(0, 3, 1, 2)))


def _scores(model, images: np.ndarray, truth: np.ndarray, batch: int, device) -> dict:
    import torch

    scores = SegScores(len(CLASSES), [c.name for c in CLASSES])
    model.eval()
    with torch.inference_mode():
        for a in range(0, len(images), batch):
            logits = model(_tensor(images[a : a + batch]).to(device))
            scores.add(torch.softmax(logits, 1).cpu().numpy(), truth[a : a + batch])
    return scores.result()


def _predict(model, images: np.ndarray, device) -> np.ndarray:
    import torch

    model.eval()
    with torch.inference_mode():
        return model(_tensor(images).to(device)).argmax(1).cpu().numpy().astype(np.uint8)


def model_cost(model, shape: tuple[int, int], runs: int, device) -> dict:
    """Parameters [M], GFLOPs of one (h, w) = ``shape`` image, and CPU inference time per
    image [ms] (batch 1: the median of ``runs`` after two warm-up runs), on the CPU
    whatever ``device`` trained the model; on another device its time is ``device_ms``."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    model.eval()
    cost = {"params_m": sum(p.numel() for p in model.parameters()) / 1e6}
    x = torch.zeros(1, 3, *shape, device=device)
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model(x)
    cost["gflops"] = counter.get_total_flops() / 1e9

    def image(m, on: str) -> Callable[[], object]:
        x = torch.zeros(1, 3, *shape, device=on)
        return lambda: m(x)

    return {**cost, **inference_ms(model, image, runs, device)}


def batches(order: np.ndarray, size: int) -> list[np.ndarray]:
    """``order`` in batches of ``size``, a last batch of one merged into the one before
    (batch norm needs two samples: DeepLabV3+'s image pooling, PSPNet's bins)."""
    chunks = [order[a : a + size] for a in range(0, len(order), size)]
    if len(chunks) > 1 and len(chunks[-1]) == 1:
        chunks[-2:] = [np.concatenate(chunks[-2:])]
    return chunks


def train_model(
    name: str, data: dict, s: SegSettings, progress: Callable[[str], None] | None = None
) -> dict:
    """Train model ``name`` on ``data["train"]`` (images, labels; cross-entropy, random
    horizontal flips), keep the checkpoint of best ``data["val"]`` mIoU (the last one
    without a val split), score the test sets; returns its record and the trained model."""
    import torch

    from fwavsim.studies.perception.seg_models import LABELS, build

    torch.manual_seed(s.seed)
    device = torch.device(s.device)
    model = build(name, len(CLASSES)).to(device)
    images, labels = data["train"]
    loss_fn = torch.nn.CrossEntropyLoss(ignore_index=0)
    if len(images) < 2:
        raise ValueError("the train split needs at least 2 images (batch norm)")

    def batch_losses(rng: np.random.Generator):
        for idx in batches(rng.permutation(len(images)), s.batch_size):
            x, y = images[idx], labels[idx]
            flip = rng.random(len(idx)) < 0.5
            x, y = x.copy(), y.copy()
            x[flip], y[flip] = x[flip, :, ::-1], y[flip, :, ::-1]
            logits = model(_tensor(x).to(device))
            yield loss_fn(logits, torch.from_numpy(y.astype(np.int64)).to(device))

    def val_miou() -> float | None:
        return _scores(model, *data["val"], s.batch_size, device)["miou"]

    record = train_epochs(
        name,
        model,
        s,
        len(images),
        batch_losses,
        weight_decay=1e-4,
        validate=val_miou if "val" in data else None,
        val_key="val_miou",
        val_note=lambda row: f" val mIoU {row['val_miou']:.3f}",
        progress=progress,
    )
    for test in TEST_SETS:
        if test in data:
            record[test] = _scores(model, *data[test], s.batch_size, device)
    record.update(model_cost(model, images.shape[1:3], s.timing_runs, device))
    record["label"] = LABELS[name]
    return record, model


def run_segmentation(
    data_dir: str | Path,
    out_dir: str | Path,
    models: list[str],
    s: SegSettings,
    progress: Callable[[str], None] | None = None,
    *,
    resume: bool = False,
) -> dict:
    """The study: every model of ``models`` on the perception dataset ``data_dir``;
    writes OUT's files and returns ``results.json``'s content. ``resume``: keep the models
    an interrupted run of the same study finished
    (:func:`~fwavsim.studies.runner.train_models`)."""
    from fwavsim.studies.perception.seg_models import MODELS

    data_dir, out_dir = Path(data_dir), Path(out_dir)
    splits = study_splits(data_dir, models, MODELS, s)
    data, refs = {}, {}
    for name in ("train", "val", *TEST_SETS):
        if name in splits:
            images, labels, r = load_split(data_dir / splits[name]["directory"], s.max_images)
            data[name], refs[name] = (images, labels), r
    shape = data["train"][0].shape[1:3]
    if any(d[0].shape[1:3] != shape for d in data.values()):
        raise ValueError(f"{data_dir}: the splits' images differ in size")
    facts = {
        "images": {k: len(v[0]) for k, v in data.items()},
        "rooms": {k: splits[k]["complete"] for k in data},
        "image_size": [int(shape[1]), int(shape[0])],
    }
    panel = ("panel_{}.png", lambda p, m, n: _panel(p, m, data, s, n)) if "test" in data else None
    return run_trained(
        "segmentation",
        data_dir,
        out_dir,
        facts,
        s,
        models,
        lambda name: train_model(name, data, s, progress),
        table_markdown,
        ("val_miou", "validation mIoU [%]", "training loss (cross-entropy)"),
        panel,
        resume=resume,
        progress=progress,
    )


def table_markdown(results: dict) -> str:
    """Our Table I: per model its size and cost, and mIoU, pixel accuracy and mAP [%] on
    each test set."""
    tests = [t for t in TEST_SETS if t in results["images"]]
    head = ["model", "params (M)", "GFLOPs", "CPU ms/image"]
    for t in tests:
        head += [f"{t} mIoU", f"{t} pixel acc.", f"{t} mAP"]
    rows = []
    for r in results["models"].values():
        cells = [r["label"], f"{r['params_m']:.1f}", f"{r['gflops']:.1f}", f"{r['infer_ms']:.0f}"]
        for t in tests:
            m = r.get(t, {})
            cells += [
                percent(m.get("miou")),
                percent(m.get("pixel_accuracy")),
                percent(m.get("map")),
            ]
        rows.append(cells)
    lines = markdown_rows(head, rows)
    size = "x".join(map(str, results["image_size"]))
    lines.append("")
    lines.append(
        f"Images {size}; train/val/test images: "
        + ", ".join(f"{k} {v}" for k, v in results["images"].items())
        + f"; {results['settings']['epochs']} epochs."
    )
    return "\n".join(lines) + "\n"


def _panel(path: Path, model, data: dict, s: SegSettings, name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fwavsim.io.png import PNG_METADATA

    palette = (np.array([c.rgb for c in CLASSES]) * 255).astype(np.uint8)
    tests = [t for t in TEST_SETS if t in data]
    n = min(PANEL_IMAGES, *(len(data[t][0]) for t in tests))
    # A row per image; per test set three columns: the image, the truth, the prediction.
    fig, axes = plt.subplots(
        n, 3 * len(tests), squeeze=False, figsize=(2.0 * 3 * len(tests), 1.7 * n)
    )
    for c, test in enumerate(tests):
        images, truth = data[test]
        pick = np.linspace(0, len(images) - 1, n).round().astype(int)
        pred = _predict(model, images[pick], s.device)
        for j, i in enumerate(pick):
            for k, (img, title) in enumerate(
                (
                    (images[i], "image"),
                    (palette[truth[i]], "truth"),
                    (palette[pred[j]], "predicted"),
                )
            ):
                ax = axes[j, 3 * c + k]
                ax.imshow(img)
                ax.set_title(f"{test}: {title}", fontsize=7)
                ax.axis("off")
    fig.suptitle(name, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata=PNG_METADATA)
    plt.close(fig)
