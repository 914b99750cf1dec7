"""The segmentation study (the seed paper's Table I): ``fwavsim study segmentation``.

Each model of :data:`fwavsim.studies.perception.seg_models.MODELS` is trained from scratch
on the camera frames of a perception dataset's ``train`` split (``fwavsim dataset
perception``), the checkpoint of best validation mIoU kept, and scored on ``test`` (unseen
rooms) and ``test_shift`` (the same rooms in a held-out texture family): per-class IoU,
mIoU, pixel accuracy and mAP (:mod:`fwavsim.studies.perception.seg_eval`), parameters,
GFLOPs at the data's image size (``torch.utils.flop_counter``: one multiply-add counts 2)
and CPU inference time per image (batch 1, the median of timed runs after warm-up).

Classes (:func:`class_facts`, from the training split's pixel counts, computed once):
the head has a channel per class with a training pixel (class 0, ``unlabelled``, never
has one); a class without is left out of the head, so never predicted. The loss is
cross-entropy over the head's classes, ignoring class 0, weighted per class
(:data:`WEIGHTINGS`: inverse square root of the class's pixel frequency by default,
median-frequency balancing, or none); with torch's mean reduction it is the weighted
mean over pixels, so the weights' scale does not matter. For scoring, the head's
probabilities are placed at their class ids and the evaluator sees every class: a class
in a test set but not in train counts in that set's mIoU with IoU 0 (and in its mAP
with the AP of a constant score, its pixel fraction), and is listed in results.json.

The no-learning baseline of Table I: the training split's most frequent class predicted
everywhere (probability 1), scored by the same evaluator.

Training: AdamW (lr, weight decay 1e-4) with a cosine schedule, random horizontal flips;
the order of images and flips comes from the seed, and so do the initial weights; a
checkpoint after every epoch, which ``--resume`` continues
(:mod:`fwavsim.studies.perception.training`). ``OUT`` receives ``results.json`` (data,
classes and weights, the baseline, settings, machine, and per model its metrics,
learning curve and wall times; rewritten after each model, with ``complete`` true after
the last), ``table.md``, ``learning_curves.png`` and ``panel_<model>.png`` (test images:
image, truth, prediction), each written atomically.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fwavsim.io.reader import open_dataset
from fwavsim.studies.perception.seg_eval import SegScores
from fwavsim.studies.perception.training import (
    TrainSettings,
    checkpoint_path,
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


WEIGHTINGS = ("inverse-sqrt", "median-frequency", "none")  # the loss's class weights
IGNORE_TARGET = -100  # the loss's target for a pixel of class 0 (torch's ignore_index)


@dataclass(frozen=True)
class SegSettings(TrainSettings):
    """The segmentation study's settings: :class:`TrainSettings`, the images per split at
    most (None: all), the inference timing runs and the loss's class weighting (one of
    :data:`WEIGHTINGS`)."""

    max_images: int | None = None
    timing_runs: int = 20
    class_weights: str = "inverse-sqrt"

    def __post_init__(self):
        if self.class_weights not in WEIGHTINGS:
            raise ValueError(
                f"class_weights {self.class_weights!r}: one of {', '.join(WEIGHTINGS)}"
            )


@dataclass(frozen=True)
class Head:
    """The network head's classes: ``ids`` (the class id of each output channel, in
    order) and each one's loss weight."""

    ids: tuple[int, ...]
    weights: tuple[float, ...]

    def targets(self, labels: np.ndarray) -> np.ndarray:
        """Class ids (any shape) as channel indices (int64), :data:`IGNORE_TARGET` for
        class 0 and any class not in the head."""
        lut = np.full(len(CLASSES), IGNORE_TARGET, np.int64)
        lut[list(self.ids)] = np.arange(len(self.ids))
        return lut[labels]

    def class_scores(self, probs: np.ndarray) -> np.ndarray:
        """The head's probabilities (b, channels, h, w) as every class's (b, classes, h,
        w): each channel at its class id, 0 for the classes the head has not."""
        out = np.zeros((probs.shape[0], len(CLASSES), *probs.shape[2:]), probs.dtype)
        out[:, list(self.ids)] = probs
        return out

    def class_ids(self, channels: np.ndarray) -> np.ndarray:
        """Channel indices (argmax of the logits) as class ids (uint8)."""
        return np.asarray(self.ids, np.uint8)[channels]


def pixel_counts(labels: np.ndarray) -> np.ndarray:
    """Pixels of each class (int64, per class id) in ``labels`` (class ids, any shape);
    ValueError for an id beyond the classes."""
    if labels.size and int(labels.max()) >= len(CLASSES):
        raise ValueError(f"class id {int(labels.max())} in the labels: ids 0-{len(CLASSES) - 1}")
    return np.bincount(labels.ravel(), minlength=len(CLASSES))


def class_weights(labels: np.ndarray, ids: Sequence[int], weighting: str) -> np.ndarray:
    """The loss weight of each class of ``ids`` from the training ``labels`` (n, h, w):
    with f_c the pixels of class c over the labelled pixels (class 0 left out),
    ``inverse-sqrt`` 1 / sqrt(f_c); ``median-frequency`` (Eigen and Fergus 2015)
    median(g) / g_c, with g_c the pixels of c over the labelled pixels of the images that
    hold c and the median over ``ids``; ``none`` 1."""
    if weighting not in WEIGHTINGS:
        raise ValueError(f"class_weights {weighting!r}: one of {', '.join(WEIGHTINGS)}")
    ids = list(ids)
    if weighting == "none":
        return np.ones(len(ids))
    if weighting == "inverse-sqrt":
        counts = pixel_counts(labels)[ids].astype(float)
        return 1.0 / np.sqrt(counts / counts.sum())
    per_image = np.stack([pixel_counts(y) for y in labels])  # (n, classes)
    labelled = per_image[:, 1:].sum(1)
    g = np.array([per_image[:, c].sum() / labelled[per_image[:, c] > 0].sum() for c in ids])
    return np.median(g) / g


def class_facts(labels: np.ndarray, weighting: str) -> tuple[Head, dict]:
    """The head of the training ``labels`` (n, h, w) (a channel per class with a pixel
    there, class 0 aside) with its loss weights (``weighting``), and the facts
    results.json records: the head's classes, those left out, the training pixels per
    class, the weighting and the weights, and the most frequent class. ValueError if no
    pixel is labelled."""
    counts = pixel_counts(labels)
    ids = tuple(c for c in range(1, len(CLASSES)) if counts[c] > 0)
    if not ids:
        raise ValueError("the train split has no labelled pixel (every one is class 0)")
    weights = class_weights(labels, ids, weighting)
    head = Head(ids, tuple(float(w) for w in weights))
    facts = {
        "head": [CLASSES[c].name for c in ids],
        "left_out": [c.name for c in CLASSES[1:] if c.id not in ids],
        "train_pixels": {c.name: int(counts[c.id]) for c in CLASSES[1:]},
        "weighting": weighting,
        "weights": {CLASSES[c].name: w for c, w in zip(ids, head.weights, strict=True)},
        "most_frequent": CLASSES[max(ids, key=lambda c: counts[c])].name,
    }
    return head, facts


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


def evaluate(
    probabilities: Callable[[np.ndarray], np.ndarray],
    images: np.ndarray,
    truth: np.ndarray,
    batch: int,
) -> dict:
    """:class:`~fwavsim.studies.perception.seg_eval.SegScores` of ``images`` (n, h, w, 3)
    against ``truth`` (n, h, w), in batches of ``batch``: ``probabilities(images)`` gives
    every class's scores (b, classes, h, w)."""
    scores = SegScores(len(CLASSES), [c.name for c in CLASSES])
    for a in range(0, len(images), batch):
        scores.add(probabilities(images[a : a + batch]), truth[a : a + batch])
    return scores.result()


def model_probabilities(model, head: Head, device) -> Callable[[np.ndarray], np.ndarray]:
    """``model``'s softmax scores of an image batch (b, h, w, 3), per class (:class:`Head`)."""
    import torch

    def probabilities(images: np.ndarray) -> np.ndarray:
        model.eval()
        with torch.inference_mode():
            logits = model(_tensor(images).to(device))
            return head.class_scores(torch.softmax(logits, 1).cpu().numpy())

    return probabilities


def constant_probabilities(class_id: int) -> Callable[[np.ndarray], np.ndarray]:
    """The no-learning baseline: probability 1 for ``class_id`` at every pixel."""

    def probabilities(images: np.ndarray) -> np.ndarray:
        out = np.zeros((len(images), len(CLASSES), *images.shape[1:3]), np.float32)
        out[:, class_id] = 1.0
        return out

    return probabilities


def constant_baseline(data: dict, classes: dict, batch: int) -> dict:
    """Table I's no-learning row: the most frequent training class (``classes``, from
    :func:`class_facts`) everywhere, scored on val and the test sets of ``data``."""
    name = classes["most_frequent"]
    probabilities = constant_probabilities(next(c.id for c in CLASSES if c.name == name))
    record = {"label": f"constant ({name})", "class": name, "params_m": 0.0, "gflops": 0.0}
    for split in ("val", *TEST_SETS):
        if split in data:
            record[split] = evaluate(probabilities, *data[split], batch)
    return record


def _predict(model, head: Head, images: np.ndarray, device) -> np.ndarray:
    import torch

    model.eval()
    with torch.inference_mode():
        return head.class_ids(model(_tensor(images).to(device)).argmax(1).cpu().numpy())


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
    name: str,
    data: dict,
    head: Head,
    s: SegSettings,
    progress: Callable[[str], None] | None = None,
    checkpoint: Path | None = None,
) -> tuple[dict, object]:
    """Train model ``name`` with ``head``'s classes on ``data["train"]`` (images, labels;
    cross-entropy weighted by ``head.weights``, random horizontal flips), keep the
    checkpoint of best ``data["val"]`` mIoU (the last one without a val split), score the
    test sets; returns its record and the trained model. ``checkpoint``: the per-epoch
    checkpoint file, continued from where it exists (:func:`train_epochs`)."""
    import torch

    from fwavsim.studies.perception.seg_models import LABELS, build

    torch.manual_seed(s.seed)
    device = torch.device(s.device)
    model = build(name, len(head.ids)).to(device)
    images, labels = data["train"]
    weight = torch.tensor(head.weights, dtype=torch.float32, device=device)
    loss_fn = torch.nn.CrossEntropyLoss(weight=weight, ignore_index=IGNORE_TARGET)
    if len(images) < 2:
        raise ValueError("the train split needs at least 2 images (batch norm)")

    def batch_losses(rng: np.random.Generator):
        for idx in batches(rng.permutation(len(images)), s.batch_size):
            x, y = images[idx], labels[idx]
            flip = rng.random(len(idx)) < 0.5
            x, y = x.copy(), y.copy()
            x[flip], y[flip] = x[flip, :, ::-1], y[flip, :, ::-1]
            logits = model(_tensor(x).to(device))
            yield loss_fn(logits, torch.from_numpy(head.targets(y)).to(device))

    probabilities = model_probabilities(model, head, device)

    def val_miou() -> float | None:
        return evaluate(probabilities, *data["val"], s.batch_size)["miou"]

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
        checkpoint=checkpoint,
    )
    for test in TEST_SETS:
        if test in data:
            record[test] = evaluate(probabilities, *data[test], s.batch_size)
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
    head, classes = class_facts(data["train"][1], s.class_weights)
    classes["test_only"] = {  # in a test set, not in train: counted with IoU 0
        k: [CLASSES[c].name for c in np.unique(data[k][1]) if c and c not in head.ids]
        for k in TEST_SETS
        if k in data
    }
    facts = {
        "images": {k: len(v[0]) for k, v in data.items()},
        "rooms": {k: splits[k]["complete"] for k in data},
        "image_size": [int(shape[1]), int(shape[0])],
        "classes": classes,
        "baseline": constant_baseline(data, classes, s.batch_size),
    }
    panel = (
        ("panel_{}.png", lambda p, m, n: _panel(p, m, head, data, s, n)) if "test" in data else None
    )
    loss = "cross-entropy" if s.class_weights == "none" else "weighted cross-entropy"
    return run_trained(
        "segmentation",
        data_dir,
        out_dir,
        facts,
        s,
        models,
        lambda name: train_model(name, data, head, s, progress, checkpoint_path(out_dir, name)),
        table_markdown,
        ("val_miou", "validation mIoU [%]", f"training loss ({loss})"),
        panel,
        resume=resume,
        progress=progress,
    )


def table_markdown(results: dict) -> str:
    """Our Table I: per model, and the constant baseline, its size and cost, and mIoU,
    pixel accuracy and mAP [%] on each test set; then the data, the head's classes, the
    loss weights and the epochs."""
    tests = [t for t in TEST_SETS if t in results["images"]]
    head = ["model", "params (M)", "GFLOPs", "CPU ms/image"]
    for t in tests:
        head += [f"{t} mIoU", f"{t} pixel acc.", f"{t} mAP"]
    rows = []
    for r in [*results["models"].values(), results["baseline"]]:
        ms = r.get("infer_ms")
        cells = [
            r["label"],
            f"{r['params_m']:.1f}",
            f"{r['gflops']:.1f}",
            "—" if ms is None else f"{ms:.0f}",
        ]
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
    c = results["classes"]
    weights = ", ".join(f"{k} {v:.2f}" for k, v in c["weights"].items())
    test_only = "; ".join(f"{k}: {', '.join(v)}" for k, v in c["test_only"].items() if v)
    lines += [
        "",
        f"Images {size}; train/val/test images: "
        + ", ".join(f"{k} {v}" for k, v in results["images"].items())
        + f"; {results['settings']['epochs']} epochs.",
        f"Head classes (those with training pixels): {', '.join(c['head'])}"
        + (f"; left out (no training pixel): {', '.join(c['left_out'])}" if c["left_out"] else "")
        + f". Loss weights ({c['weighting']}): {weights}.",
        "mIoU: the mean over the classes in the test truth or predictions; mAP: over those"
        " in the truth"
        + (
            f"; classes in a test set but not in train count with IoU 0 ({test_only})."
            if test_only
            else "; every test class is in train."
        ),
        f"{results['baseline']['label']}: the most frequent training class predicted everywhere.",
    ]
    return "\n".join(lines) + "\n"


def _panel(path: Path, model, head: Head, data: dict, s: SegSettings, name: str) -> None:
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
        pred = _predict(model, head, images[pick], s.device)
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
