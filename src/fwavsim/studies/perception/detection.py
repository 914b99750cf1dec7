"""The LiDAR detection study (the seed paper's Table II): ``fwavsim study detection``.

The scans of a perception dataset (``fwavsim dataset perception``) are exported to KITTI's
3-D object layout (:func:`fwavsim.io.kitti_object.export_kitti_object`, one directory per
episode under ``OUT/kitti/<split>/``) and read back from it, so the study trains on the
export as a user's KITTI tooling would: velodyne points in the levelled LiDAR frame, and
label boxes converted from the rectified camera frame (bottom centre, ``rotation_y``) to
``x y z dx dy dz yaw`` there.

Classes: the label types ``Furniture``, ``Dynamic`` and ``Obstacle`` (our semantic
classes of those names) are the groups furniture, dynamic objects and obstacles; walls,
ceilings, floors, vegetation and distractors are not detection targets. Every object with
LiDAR points in a scan is labelled, and boxes whose centre lies outside the detection
range (:class:`~fwavsim.studies.perception.det_models.Grid`) are left out of training and scoring.

Each model of :data:`~fwavsim.studies.perception.det_models.MODELS` is trained from scratch (AdamW,
cosine schedule, random flips about x and turns of up to 45 deg about z from the seed),
the checkpoint of best validation mean AP kept, and scored on ``test`` and
``test_shift``: AP|R40 at 3-D IoU 0.5 per class and their mean, and BEV AP at 0.5
(:mod:`fwavsim.studies.perception.det_eval`), after per-class non-maximum suppression at BEV IoU
0.2. ``OUT`` receives ``results.json`` (rewritten after each model, ``complete`` true
after the last), ``table.md``, ``learning_curves.png`` and
``bev_<model>.png`` (a test scan from above: points, truth, detections), each written
atomically.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fwavsim.io.export import write_atomically
from fwavsim.io.kitti_object import VELO_TO_CAM, export_kitti_object
from fwavsim.io.reader import open_dataset
from fwavsim.studies.perception.det_eval import Frame, average_precision, iou_matrix
from fwavsim.studies.perception.training import (
    TrainSettings,
    inference_ms,
    run_trained,
    study_splits,
    train_epochs,
)
from fwavsim.studies.runner import markdown_rows, percent

GROUPS = {"Furniture": 0, "Dynamic": 1, "Obstacle": 2}  # KITTI label type -> class index
GROUP_NAMES = ("furniture", "dynamic", "obstacles")
TEST_SETS = ("test", "test_shift")
NMS_IOU = 0.2
MAX_DETECTIONS = 50
PRE_NMS = 1000  # candidates per class and scan, best first, that NMS considers


@dataclass(frozen=True)
class DetSettings(TrainSettings):
    """The detection study's settings: :class:`TrainSettings` (with its own batch size
    and learning rate), the scans per split at most (None: all), the score below which
    detections are dropped, and the inference timing runs."""

    batch_size: int = 4
    lr: float = 2e-3
    max_scans: int | None = None
    score_threshold: float = 0.05
    timing_runs: int = 10


def label_box(fields: list[str]) -> np.ndarray:
    """A KITTI label line's fields (type first) as ``x y z dx dy dz yaw`` in the
    levelled LiDAR ("velo") frame: the export's camera frame is the velo frame in camera
    axes (``Tr_velo_to_cam`` an axis change, ``R0_rect`` the identity)."""
    h, w, length, x, y, z, ry = (float(v) for v in fields[8:15])
    centre = VELO_TO_CAM.T @ np.array([x, y - h / 2, z])  # bottom centre -> centre
    yaw = -ry - math.pi / 2
    return np.array([*centre, length, w, h, math.atan2(math.sin(yaw), math.cos(yaw))])


def export_split(split_dir: Path, kitti_dir: Path) -> list[Path]:
    """Every episode of the dataset ``split_dir`` as a KITTI object dataset under
    ``kitti_dir/<episode>/``, written atomically; an export already there is kept if its
    ``source.json`` names the same episode (path and the SHA-256 of its meta.json), else
    replaced. Their ``training`` directories."""
    out = []
    dataset = open_dataset(split_dir)
    kitti_dir.mkdir(parents=True, exist_ok=True)
    for k in range(len(dataset)):
        episode = dataset.episode(k)
        target = kitti_dir / episode.path.name
        source = {
            "episode": str(episode.path.resolve()),
            "meta_sha256": hashlib.sha256((episode.path / "meta.json").read_bytes()).hexdigest(),
        }
        stamp = target / "source.json"
        if not (stamp.is_file() and json.loads(stamp.read_text()) == source):

            def write(p, e=episode, src=source):
                training = export_kitti_object(e, p)
                (p / "source.json").write_text(json.dumps(src))
                return training

            write_atomically(target, write, replaces=lambda p: (p / "source.json").is_file())
        out.append(target / "training")
    return out


def read_kitti(training: Path) -> list[dict]:
    """The frames of one KITTI object dataset: points (n, 4) float32, boxes (m, 7) and
    class indices (m,) of the detection classes."""
    ids = (training.parent / "ImageSets" / "train.txt").read_text().split()
    frames = []
    for i in ids:
        points = np.fromfile(training / "velodyne" / f"{i}.bin", np.float32).reshape(-1, 4)
        boxes, labels = [], []
        for line in (training / "label_2" / f"{i}.txt").read_text().splitlines():
            fields = line.split()
            if fields and fields[0] in GROUPS:
                boxes.append(label_box(fields))
                labels.append(GROUPS[fields[0]])
        frames.append(
            {
                "points": points,
                "boxes": np.array(boxes).reshape(-1, 7),
                "labels": np.array(labels, np.int64),
                "frame": f"{training.parent.name}/{i}",
            }
        )
    return frames


def _in_range(frames: list[dict], grid) -> list[dict]:
    out = []
    for f in frames:
        keep = grid.inside(f["boxes"][:, :3])
        out.append({**f, "boxes": f["boxes"][keep], "labels": f["labels"][keep]})
    return out


def load_split(split_dir: Path, kitti_dir: Path, grid, limit: int | None) -> list[dict]:
    """A split's scans through the KITTI export, boxes outside ``grid`` dropped; at most
    ``limit`` scans, taken evenly."""
    frames = [f for t in export_split(split_dir, kitti_dir) for f in read_kitti(t)]
    if not frames:
        raise ValueError(f"{split_dir}: no LiDAR scans")
    if limit is not None and len(frames) > limit:
        frames = [frames[i] for i in np.linspace(0, len(frames) - 1, limit).round().astype(int)]
    return _in_range(frames, grid)


def class_priors(frames: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Mean size (3,) and centre height of each class's training boxes (the anchors); a
    class without one gets 0.5 m and 0 m."""
    sizes, zs = np.full((len(GROUPS), 3), 0.5), np.zeros(len(GROUPS))
    boxes = np.vstack([f["boxes"] for f in frames])
    labels = np.concatenate([f["labels"] for f in frames])
    for c in range(len(GROUPS)):
        if (labels == c).any():
            sizes[c] = boxes[labels == c, 3:6].mean(0)
            zs[c] = boxes[labels == c, 2].mean()
    return sizes, zs


def _augment(f: dict, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    pts, boxes = f["points"].copy(), f["boxes"].copy()
    if rng.random() < 0.5:  # mirror about the x axis
        pts[:, 1] *= -1
        boxes[:, 1] *= -1
        boxes[:, 6] *= -1
    a = rng.uniform(-math.pi / 4, math.pi / 4)
    c, s = math.cos(a), math.sin(a)
    rot = np.array([[c, -s], [s, c]], np.float32)
    pts[:, :2] = pts[:, :2] @ rot.T
    boxes[:, :2] = boxes[:, :2] @ rot.T.astype(float)
    boxes[:, 6] += a
    return pts, boxes


def nms(
    boxes: np.ndarray,
    scores: np.ndarray,
    iou: float = NMS_IOU,
    keep: int = MAX_DETECTIONS,
    pre: int = PRE_NMS,
) -> np.ndarray:
    """Indices kept by greedy non-maximum suppression at BEV IoU ``iou``, best first: at
    most ``keep`` of the ``pre`` best-scored. Each kept box's IoU is computed only with the
    boxes left whose footprints' circumcircles meet its own (an untrained detector emits
    thousands of candidates, and the full matrix of polygon IoUs took most of a study)."""
    order = np.argsort(-scores, kind="stable")[:pre]
    b = boxes[order]
    centre, radius = b[:, :2], np.hypot(b[:, 3], b[:, 4]) / 2
    kept, alive = [], np.ones(len(order), bool)
    for i in range(len(order)):
        if not alive[i]:
            continue
        kept.append(order[i])
        if len(kept) == keep:
            break
        alive[i] = False
        near = np.flatnonzero(alive & (np.hypot(*(centre - centre[i]).T) < radius + radius[i]))
        if len(near):
            alive[near[iou_matrix(b[i : i + 1], b[near], "bev")[0] > iou]] = False
    return np.array(kept, int)


def detect(model, frames: list[dict], s: DetSettings) -> list[list[tuple]]:
    """Per frame and class: (boxes, scores) after the score threshold and NMS."""
    import torch

    model.eval()
    out = []
    with torch.inference_mode():
        for a in range(0, len(frames), s.batch_size):
            chunk = frames[a : a + s.batch_size]
            pts = [torch.from_numpy(f["points"]).to(s.device) for f in chunk]
            for boxes, scores, cls in model.decode(model(pts)):
                boxes, scores, cls = (x.cpu().numpy() for x in (boxes, scores, cls))
                per_class = []
                for c in range(len(GROUPS)):
                    keep = (cls == c) & (scores >= s.score_threshold)
                    b, sc = boxes[keep].astype(float), scores[keep].astype(float)
                    idx = nms(b, sc) if len(b) else np.zeros(0, int)
                    per_class.append((b[idx], sc[idx]))
                out.append(per_class)
    return out


def score(model, frames: list[dict], s: DetSettings) -> dict:
    """AP|R40 at IoU 0.5, 3-D and BEV, per class and the mean over classes present."""
    dets = detect(model, frames, s)
    result: dict = {"ap3d": {}, "ap_bev": {}, "objects": {}}
    for c, name in enumerate(GROUP_NAMES):
        per = [
            Frame(f["boxes"][f["labels"] == c], d[c][0], d[c][1])
            for f, d in zip(frames, dets, strict=True)
        ]
        result["objects"][name] = int(sum(len(p.truth) for p in per))
        for key, kind in (("ap3d", "3d"), ("ap_bev", "bev")):
            ap = average_precision(per, 0.5, kind)
            result[key][name] = None if math.isnan(ap) else ap
    for key in ("ap3d", "ap_bev"):
        vals = [v for v in result[key].values() if v is not None]
        result[f"mean_{key}"] = float(np.mean(vals)) if vals else None
    return result


def train_model(
    name: str, data: dict, grid, s: DetSettings, progress: Callable[[str], None] | None = None
):
    """Train detector ``name`` on ``data["train"]`` (random flips and turns, gradient
    norm clipped to 10); keep the checkpoint of best validation mean 3-D AP (the last
    without a val split); score the test sets. Returns its record and the model."""
    import torch

    from fwavsim.studies.perception.det_models import LABELS, build

    torch.manual_seed(s.seed)
    sizes, zs = class_priors(data["train"])
    model = build(name, grid, sizes, zs).to(s.device)
    train = data["train"]

    def batch_losses(rng: np.random.Generator):
        order = rng.permutation(len(train))
        for a in range(0, len(order), s.batch_size):
            pts, targets = [], []
            for i in order[a : a + s.batch_size]:
                p, b = _augment(train[i], rng)
                keep = grid.inside(b[:, :3])  # turned off the grid: not a target
                pts.append(torch.from_numpy(p).to(s.device))
                targets.append(
                    (
                        torch.from_numpy(b[keep]).float().to(s.device),
                        torch.from_numpy(train[i]["labels"][keep]).to(s.device),
                    )
                )
            yield model.loss(model(pts), targets)

    def val_mean_ap3d() -> float | None:
        return score(model, data["val"], s)["mean_ap3d"]

    record = train_epochs(
        name,
        model,
        s,
        len(train),
        batch_losses,
        weight_decay=1e-2,
        clip_norm=10.0,
        validate=val_mean_ap3d if "val" in data else None,
        val_key="val_mean_ap3d",
        val_note=lambda row: f" val AP {row['val_mean_ap3d'] or 0.0:.3f}",
        progress=progress,
    )
    record.update(anchor_sizes_m=sizes.tolist(), anchor_z_m=zs.tolist())
    for test in TEST_SETS:
        if test in data:
            record[test] = score(model, data[test], s)
    record["params_m"] = sum(p.numel() for p in model.parameters()) / 1e6
    frame = data["test" if "test" in data else "train"][0]
    record.update(
        inference_ms(model, lambda m, on: _scan_call(m, frame, on), s.timing_runs, s.device)
    )
    record["label"] = LABELS[name]
    return record, model


def _scan_call(model, frame: dict, device: str) -> Callable[[], object]:
    """One scan through the network and its decoding on ``device`` (batch 1), to time."""
    import torch

    model.eval()
    pts = [torch.from_numpy(frame["points"]).to(device)]
    return lambda: model.decode(model(pts))


def run_detection(
    data_dir: str | Path,
    out_dir: str | Path,
    models: list[str],
    s: DetSettings,
    progress: Callable[[str], None] | None = None,
    *,
    resume: bool = False,
) -> dict:
    """The study on the perception dataset ``data_dir``; writes OUT's files and returns
    ``results.json``'s content. ``resume``: keep the models an interrupted run of the same
    study finished (:func:`~fwavsim.studies.runner.train_models`)."""
    from fwavsim.studies.perception.det_models import MODELS, Grid

    data_dir, out_dir = Path(data_dir), Path(out_dir)
    note = " (PV-RCNN is not implemented: docs/perception.md)"
    splits = study_splits(data_dir, models, MODELS, s, note)
    grid = Grid()
    data = {}
    for name in ("train", "val", *TEST_SETS):
        if name in splits:
            if progress is not None:
                progress(f"detection: exporting and reading {name}")
            data[name] = load_split(
                data_dir / splits[name]["directory"], out_dir / "kitti" / name, grid, s.max_scans
            )
    facts = {
        "scans": {k: len(v) for k, v in data.items()},
        "objects": {
            k: {n: int(sum((f["labels"] == c).sum() for f in v)) for c, n in enumerate(GROUP_NAMES)}
            for k, v in data.items()
        },
        "grid": asdict(grid),
    }
    bev = (
        ("bev_{}.png", lambda p, m, n: _bev(p, m, data["test"], s, grid, n))
        if "test" in data
        else None
    )
    return run_trained(
        "detection",
        data_dir,
        out_dir,
        facts,
        s,
        models,
        lambda name: train_model(name, data, grid, s, progress),
        table_markdown,
        ("val_mean_ap3d", "validation mean AP|R40 (3-D IoU 0.5) [%]", "training loss"),
        bev,
        resume=resume,
        progress=progress,
    )


def table_markdown(results: dict) -> str:
    """Our Table II: per model AP|R40 [%] at 3-D IoU 0.5 per class and the mean, BEV mean
    AP, on each test set; parameters and CPU ms per scan."""
    tests = [t for t in TEST_SETS if t in results["scans"]]
    head = ["model", "params (M)", "CPU ms/scan"]
    for t in tests:
        head += [f"{t} {n}" for n in GROUP_NAMES] + [f"{t} mean", f"{t} BEV mean"]
    rows = []
    for r in results["models"].values():
        cells = [r["label"], f"{r['params_m']:.2f}", f"{r['infer_ms']:.0f}"]
        for t in tests:
            m = r[t]
            cells += [percent(m["ap3d"][n]) for n in GROUP_NAMES]
            cells += [percent(m["mean_ap3d"]), percent(m["mean_ap_bev"])]
        rows.append(cells)
    lines = markdown_rows(head, rows)
    lines.append("")
    lines.append(
        "AP|R40 at IoU 0.5 [%]; scans: "
        + ", ".join(f"{k} {v}" for k, v in results["scans"].items())
        + f"; {results['settings']['epochs']} epochs."
    )
    return "\n".join(lines) + "\n"


def _bev(path: Path, model, frames: list[dict], s: DetSettings, grid, name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fwavsim.io.png import PNG_METADATA
    from fwavsim.studies.perception.det_eval import bev_polygons

    frame = max(frames, key=lambda f: len(f["boxes"]))  # the busiest test scan
    dets = detect(model, [frame], s)[0]
    fig, ax = plt.subplots(figsize=(6, 6))
    p = frame["points"]
    inside = grid.inside(p[:, :3])
    ax.scatter(p[inside, 0], p[inside, 1], s=0.3, c=p[inside, 2], cmap="viridis")
    colours = ("tab:brown", "tab:blue", "tab:orange")
    for c in range(len(GROUPS)):
        for poly in bev_polygons(frame["boxes"][frame["labels"] == c]):
            ax.plot(*poly.exterior.xy, color=colours[c], lw=2)
        for poly in bev_polygons(dets[c][0]):
            ax.plot(*poly.exterior.xy, color=colours[c], lw=1, ls="--")
    ax.set(
        xlim=(grid.lo[0], grid.hi[0]),
        ylim=(grid.lo[1], grid.hi[1]),
        aspect="equal",
        xlabel="x [m]",
        ylabel="y [m]",
        title=f"{name}, {frame['frame']}: truth (solid), detections (dashed)\n"
        + ", ".join(f"{n}: {col[4:]}" for n, col in zip(GROUP_NAMES, colours, strict=True)),
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata=PNG_METADATA)
    plt.close(fig)
