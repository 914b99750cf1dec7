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
cosine schedule; augmentation drawn from the seed: ground-truth copy-paste
(:func:`paste_objects`), then random flips about x and turns of up to 45 deg about z),
the checkpoint of best validation mean AP kept, and scored on ``test`` and
``test_shift`` (:func:`score`, :mod:`fwavsim.studies.perception.det_eval`), after per-class
non-maximum suppression at BEV IoU 0.2. The no-learning baseline :data:`BASELINE`
(:class:`ClusterFit`) is scored the same way. ``OUT`` receives ``results.json``
(rewritten after each model, ``complete`` true after the last), a detector's per-epoch
checkpoint while it trains (``checkpoints/``, :mod:`~fwavsim.studies.perception.training`),
``table.md``, ``learning_curves.png`` and ``bev_<model>.png`` (a test scan from above:
points, truth, detections), each written atomically.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fwavsim.io.export import write_atomically
from fwavsim.io.kitti_object import FORMAT_VERSION, VELO_TO_CAM, export_kitti_object
from fwavsim.io.reader import Episode, open_dataset
from fwavsim.studies.perception.det_eval import Frame, average_precision, iou_matrix
from fwavsim.studies.perception.training import (
    TrainSettings,
    checkpoint_path,
    inference_ms,
    run_trained,
    study_splits,
    train_epochs,
)
from fwavsim.studies.runner import markdown_rows, median_ms, percent
from fwavsim.world.semantics import CLASS_BY_NAME

GROUPS = {"Furniture": 0, "Dynamic": 1, "Obstacle": 2}  # KITTI label type -> class index
GROUP_NAMES = ("furniture", "dynamic", "obstacles")
TEST_SETS = ("test", "test_shift")
NMS_IOU = 0.2
MAX_DETECTIONS = 50
PRE_NMS = 1000  # candidates per class and scan, best first, that NMS considers
CENTRE_M = 0.25  # the centre-distance AP's match distance [m]
# The scores (results key, det_eval kind, threshold): AP|R40 at 3-D and BEV IoU 0.5, at
# BEV IoU 0.25, and by BEV centre distance (at most CENTRE_M).
METRICS = (
    ("ap3d", "3d", 0.5),
    ("ap_bev", "bev", 0.5),
    ("ap_bev25", "bev", 0.25),
    ("ap_centre", "centre", CENTRE_M),
)
BASELINE = "cluster-fit"  # the no-learning baseline's model name
BASELINE_LABEL = "Cluster-and-fit (no learning)"


@dataclass(frozen=True)
class DetSettings(TrainSettings):
    """The detection study's settings: :class:`TrainSettings` (with its own batch size
    and learning rate), the scans per split and per room at most (None: all), the score
    below which detections are dropped, the inference timing runs, and the ground-truth
    copy-paste augmentation's objects per class and training scan (:func:`paste_objects`;
    0: off)."""

    batch_size: int = 4
    lr: float = 2e-3
    max_scans: int | None = None
    scans_per_room: int | None = None
    score_threshold: float = 0.05
    timing_runs: int = 10
    gt_paste: int = 10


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
    ``source.json`` names the same episode (path and the SHA-256 of its meta.json) and the
    same export format (:data:`fwavsim.io.kitti_object.FORMAT_VERSION`), else replaced. Their
    ``training`` directories."""
    out = []
    dataset = open_dataset(split_dir)
    kitti_dir.mkdir(parents=True, exist_ok=True)
    for k in range(len(dataset)):
        episode = dataset.episode(k)
        target = kitti_dir / episode.path.name
        source = {
            "episode": str(episode.path.resolve()),
            "meta_sha256": hashlib.sha256((episode.path / "meta.json").read_bytes()).hexdigest(),
            "format_version": FORMAT_VERSION,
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


def evenly_spaced(n: int, k: int) -> np.ndarray:
    """Indices of ``k`` of ``n`` items, evenly spaced, the first and the last included
    (all ``n`` where ``k >= n``)."""
    if k >= n:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, k).round().astype(int))


def read_kitti(training: Path, per_room: int | None = None) -> list[dict]:
    """The frames of one KITTI object dataset that :func:`export_split` wrote (one room;
    at most ``per_room`` of them, evenly spaced, first and last included): points
    (n, 4) float32, boxes (m, 7) and class indices (m,) of the detection classes, and
    ``point_group`` (n,) int8, each point's class index (-1: not a detection class). KITTI
    has no per-point labels: those come from the ``class_id`` of the source episode's
    scan (``source.json``), whose points the export keeps in order (ValueError if the
    counts differ)."""
    ids = (training.parent / "ImageSets" / "train.txt").read_text().split()
    if per_room is not None:
        ids = [ids[i] for i in evenly_spaced(len(ids), per_room)]
    episode = Episode(json.loads((training.parent / "source.json").read_text())["episode"])
    frames = []
    for i in ids:
        points = np.fromfile(training / "velodyne" / f"{i}.bin", np.float32).reshape(-1, 4)
        class_id = episode.scan(int(i))["class_id"]
        if len(class_id) != len(points):
            raise ValueError(
                f"{training}/velodyne/{i}.bin: {len(points)} points, but scan {int(i)} of "
                f"{episode.path} has {len(class_id)}"
            )
        group = np.full(len(points), -1, np.int8)
        for name, c in GROUPS.items():
            group[class_id == CLASS_BY_NAME[name.lower()].id] = c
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
                "point_group": group,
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


def load_split(
    split_dir: Path, kitti_dir: Path, grid, limit: int | None, per_room: int | None = None
) -> list[dict]:
    """A split's scans through the KITTI export, boxes outside ``grid`` dropped; at most
    ``per_room`` scans of each room (episode), then at most ``limit`` in all, each taken
    evenly."""
    frames = [f for t in export_split(split_dir, kitti_dir) for f in read_kitti(t, per_room)]
    if not frames:
        raise ValueError(f"{split_dir}: no LiDAR scans")
    if limit is not None:
        frames = [frames[i] for i in evenly_spaced(len(frames), limit)]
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


def points_in_boxes(xyz: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Whether each point of ``xyz`` (n, 3) [m] lies in each of ``boxes`` (m, 7), faces
    included: (n, m) bool."""
    xyz, boxes = np.asarray(xyz, float).reshape(-1, 3), np.asarray(boxes, float).reshape(-1, 7)
    d = xyz[:, None, :] - boxes[None, :, :3]
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    along, across = d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c
    half = boxes[:, 3:6] / 2
    return (
        (np.abs(along) <= half[:, 0])
        & (np.abs(across) <= half[:, 1])
        & (np.abs(d[..., 2]) <= half[:, 2])
    )


FLOOR_FRACTION = 0.02  # the floor height: the median of this lowest fraction of a scan's z


def floor_height(points: np.ndarray) -> float:
    """The floor's height [m] under a scan (levelled frame): the median z of its lowest
    :data:`FLOOR_FRACTION` of points (floor and wall feet in a room; robust to noise)."""
    z = np.sort(np.asarray(points)[:, 2])
    return float(np.median(z[: max(1, round(FLOOR_FRACTION * len(z)))]))


def min_area_rectangle(xy: np.ndarray, min_edge: float) -> tuple[float, float, float, float, float]:
    """The smallest-area rectangle holding the points ``xy`` (n, 2) [m] (an edge on their
    convex hull's, the rotating-calipers result), each edge at least ``min_edge``: centre
    x, y, edge lengths along and across the heading [m], heading [rad]."""
    from scipy.spatial import ConvexHull, QhullError

    xy = np.asarray(xy, float)
    hull = xy
    if len(np.unique(xy, axis=0)) >= 3:
        with contextlib.suppress(QhullError):  # collinear: the points themselves
            hull = xy[ConvexHull(xy).vertices]
    edges = np.diff(np.vstack([hull, hull[:1]]), axis=0)
    angles = np.unique(np.mod(np.arctan2(edges[:, 1], edges[:, 0]), math.pi / 2))
    if not len(angles):
        angles = np.zeros(1)
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    u, v = hull[:, 0] * c + hull[:, 1] * s, -hull[:, 0] * s + hull[:, 1] * c  # (k, n)
    area = np.ptp(u, axis=1) * np.ptp(v, axis=1)
    k = int(np.argmin(area))
    mu, mv = (u[k].max() + u[k].min()) / 2, (v[k].max() + v[k].min()) / 2
    a = float(angles[k])
    return (
        float(mu * math.cos(a) - mv * math.sin(a)),
        float(mu * math.sin(a) + mv * math.cos(a)),
        max(float(np.ptp(u[k])), min_edge),
        max(float(np.ptp(v[k])), min_edge),
        a,
    )


@dataclass(frozen=True)
class ClusterFit:
    """The no-learning baseline of Table II. It is given each point's semantic class
    (``point_group``, an oracle for semantic segmentation) but not its instance: per
    class, the points are grouped by connectivity in the bird's-eye view (two points
    within ``link_m`` are linked), and each group's box is the minimum-area rectangle
    of its points (edges at least ``min_edge_m``), from the top point down to the floor
    (:func:`floor_height`) where the group's lowest point is within ``floor_reach_m`` of
    it, else down to its lowest point (the hanging lamps and swinging weights). A box's
    score is n / (n + 10) for its n points: larger groups rank first."""

    link_m: float = 0.2
    min_edge_m: float = 0.05
    floor_reach_m: float = 1.2

    def detect(self, frame: dict) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per class: boxes (k, 7) and scores (k,) of one frame (``points``, ``point_group``)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components
        from scipy.spatial import cKDTree

        pts = frame["points"].astype(float)
        floor = floor_height(pts)
        out = []
        for c in range(len(GROUPS)):
            p = pts[frame["point_group"] == c]
            boxes, scores = [], []
            if len(p):
                pairs = cKDTree(p[:, :2]).query_pairs(self.link_m, output_type="ndarray")
                graph = coo_matrix((np.ones(len(pairs)), pairs.T), shape=(len(p), len(p)))
                n, member = connected_components(graph, directed=False)
                for k in range(n):
                    q = p[member == k]
                    x, y, length, width, yaw = min_area_rectangle(q[:, :2], self.min_edge_m)
                    low, top = q[:, 2].min(), q[:, 2].max()
                    if low - floor <= self.floor_reach_m:
                        low = floor
                    dz = max(top - low, self.min_edge_m)
                    boxes.append([x, y, (top + low) / 2, length, width, dz, yaw])
                    scores.append(len(q) / (len(q) + 10.0))
            order = np.argsort(-np.asarray(scores), kind="stable")
            out.append((np.array(boxes).reshape(-1, 7)[order], np.array(scores)[order]))
        return out


PASTE_MIN_POINTS = 5  # a training box enters the copy-paste database with this many points


def gt_database(frames: list[dict]) -> list[list[dict]]:
    """The copy-paste database of training ``frames``: per class, each box with at least
    :data:`PASTE_MIN_POINTS` points inside it, as {``box`` (7,), ``points`` (k, 4) those
    points, ``floor`` its scan's :func:`floor_height` [m]}."""
    database: list[list[dict]] = [[] for _ in GROUPS]
    for f in frames:
        inside = points_in_boxes(f["points"][:, :3], f["boxes"])
        floor = floor_height(f["points"])
        for j, (box, c) in enumerate(zip(f["boxes"], f["labels"], strict=True)):
            if inside[:, j].sum() >= PASTE_MIN_POINTS:
                database[int(c)].append(
                    {"box": box.copy(), "points": f["points"][inside[:, j]].copy(), "floor": floor}
                )
    return database


def paste_objects(
    frame: dict, database: list[list[dict]], up_to: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground-truth copy-paste (SECOND's and OpenPCDet's ground-truth sampling) into one
    training ``frame``: each class filled up to ``up_to`` objects with boxes drawn from
    ``database`` (:func:`gt_database`) and their points, at their own place and height
    above the floor (moved by the difference of the two scans' floors), a candidate
    whose footprint meets any box already there (or pasted) left out; the scan's points
    inside a pasted box are removed. Returns the points (n, 4), boxes (m, 7) and class
    indices (m,), the frame's own first."""
    pts, boxes, labels = frame["points"], frame["boxes"], frame["labels"]
    floor = None
    new_boxes, new_points, new_labels = [], [], []
    for c, entries in enumerate(database):
        want = min(up_to - int((labels == c).sum()), len(entries))
        if want <= 0:
            continue
        if floor is None:
            floor = floor_height(pts)
        for k in rng.choice(len(entries), want, replace=False):
            e = entries[k]
            box = e["box"].copy()
            box[2] += floor - e["floor"]
            taken = np.vstack([boxes, *new_boxes]) if new_boxes else boxes
            if len(taken) and (iou_matrix(box, taken, "bev") > 0).any():
                continue
            q = e["points"].copy()
            q[:, 2] += np.float32(floor - e["floor"])
            new_boxes.append(box[None])
            new_points.append(q)
            new_labels.append(c)
    if not new_boxes:
        return pts, boxes, labels
    pasted = np.vstack(new_boxes)
    keep = ~points_in_boxes(pts[:, :3], pasted).any(1)
    return (
        np.vstack([pts[keep], *new_points]),
        np.vstack([boxes, pasted]),
        np.concatenate([labels, np.array(new_labels, labels.dtype)]),
    )


def _augment(
    pts: np.ndarray, boxes: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Copies of a scan's points and boxes mirrored about x (half the time) and turned by
    up to 45 deg about z."""
    pts, boxes = pts.copy(), boxes.copy()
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
    """Per frame and class: (boxes, scores) after the score threshold and NMS (a
    :class:`ClusterFit`: its boxes as they are)."""
    if isinstance(model, ClusterFit):
        return [model.detect(f) for f in frames]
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
    """AP|R40 per class and the mean over the classes present, for each of
    :data:`METRICS`: at 3-D IoU 0.5 (``ap3d``), BEV IoU 0.5 (``ap_bev``) and 0.25
    (``ap_bev25``), and by BEV centre distance at most :data:`CENTRE_M` (``ap_centre``)."""
    dets = detect(model, frames, s)
    result: dict = {key: {} for key, _, _ in METRICS}
    result["objects"] = {}
    for c, name in enumerate(GROUP_NAMES):
        per = [
            Frame(f["boxes"][f["labels"] == c], d[c][0], d[c][1])
            for f, d in zip(frames, dets, strict=True)
        ]
        result["objects"][name] = int(sum(len(p.truth) for p in per))
        for key, kind, threshold in METRICS:
            ap = average_precision(per, threshold, kind)
            result[key][name] = None if math.isnan(ap) else ap
    for key, _, _ in METRICS:
        vals = [v for v in result[key].values() if v is not None]
        result[f"mean_{key}"] = float(np.mean(vals)) if vals else None
    return result


def baseline_model(data: dict, s: DetSettings) -> tuple[dict, ClusterFit]:
    """The no-learning baseline :class:`ClusterFit` scored on the test sets: its record
    (as a trained model's, with no curve, no parameters and its CPU ms per scan) and the
    baseline itself."""
    model = ClusterFit()
    record: dict = {"curve": [], "train_s": 0.0, "best_epoch": 0, "baseline": asdict(model)}
    for test in TEST_SETS:
        if test in data:
            record[test] = score(model, data[test], s)
    record["params_m"] = 0.0
    frame = data["test" if "test" in data else "train"][0]
    record["infer_ms"] = median_ms(lambda: model.detect(frame), s.timing_runs, "cpu")
    record["label"] = BASELINE_LABEL
    return record, model


def train_model(
    name: str,
    data: dict,
    grid,
    s: DetSettings,
    progress: Callable[[str], None] | None = None,
    database: list[list[dict]] | None = None,
    checkpoint: Path | None = None,
):
    """Train detector ``name`` on ``data["train"]`` (ground-truth copy-paste up to
    ``s.gt_paste`` objects per class from ``database``, :func:`gt_database` of the
    training scans if None; random flips and turns; gradient norm clipped to 10); keep
    the checkpoint of best validation mean 3-D AP (the last without a val split); score
    the test sets. Returns its record and the model. ``name`` :data:`BASELINE`:
    :func:`baseline_model`, nothing trained. ``checkpoint``: the per-epoch checkpoint
    file, continued from where it exists (:func:`train_epochs`)."""
    if name == BASELINE:
        return baseline_model(data, s)
    import torch

    from fwavsim.studies.perception.det_models import LABELS, build

    torch.manual_seed(s.seed)
    sizes, zs = class_priors(data["train"])
    model = build(name, grid, sizes, zs).to(s.device)
    train = data["train"]
    if database is None and s.gt_paste:
        database = gt_database(train)

    def batch_losses(rng: np.random.Generator):
        order = rng.permutation(len(train))
        for a in range(0, len(order), s.batch_size):
            pts, targets = [], []
            for i in order[a : a + s.batch_size]:
                f = train[i]
                p, b, lab = (
                    paste_objects(f, database, s.gt_paste, rng)
                    if s.gt_paste
                    else (f["points"], f["boxes"], f["labels"])
                )
                p, b = _augment(p, b, rng)
                keep = grid.inside(b[:, :3])  # turned off the grid: not a target
                pts.append(torch.from_numpy(p).to(s.device))
                targets.append(
                    (
                        torch.from_numpy(b[keep]).float().to(s.device),
                        torch.from_numpy(lab[keep]).to(s.device),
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
        checkpoint=checkpoint,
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
    splits = study_splits(data_dir, models, (BASELINE, *MODELS), s, note)
    grid = Grid()
    data = {}
    for name in ("train", "val", *TEST_SETS):
        if name in splits:
            if progress is not None:
                progress(f"detection: exporting and reading {name}")
            data[name] = load_split(
                data_dir / splits[name]["directory"],
                out_dir / "kitti" / name,
                grid,
                s.max_scans,
                s.scans_per_room,
            )
    facts = {
        "scans": {k: len(v) for k, v in data.items()},
        "objects": {
            k: {n: int(sum((f["labels"] == c).sum() for f in v)) for c, n in enumerate(GROUP_NAMES)}
            for k, v in data.items()
        },
        "grid": asdict(grid),
    }
    built: list = []

    def database() -> list[list[dict]]:  # built once, for the first detector that needs it
        if not built:
            built.append(gt_database(data["train"]) if s.gt_paste else [])
        return built[0]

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
        lambda name: train_model(
            name,
            data,
            grid,
            s,
            progress,
            None if name == BASELINE else database(),
            checkpoint_path(out_dir, name),
        ),
        table_markdown,
        ("val_mean_ap3d", "validation mean AP|R40 (3-D IoU 0.5) [%]", "training loss"),
        bev,
        resume=resume,
        progress=progress,
    )


def table_markdown(results: dict) -> str:
    """Our Table II: per model (the no-learning baseline a row too) AP|R40 [%] at 3-D IoU
    0.5 per class and the mean, and the means at BEV IoU 0.5 and 0.25 and by centre
    distance, on each test set; parameters and CPU ms per scan."""
    tests = [t for t in TEST_SETS if t in results["scans"]]
    head = ["model", "params (M)", "CPU ms/scan"]
    for t in tests:
        head += [f"{t} {n}" for n in GROUP_NAMES] + [
            f"{t} mean",
            f"{t} BEV mean",
            f"{t} BEV@0.25 mean",
            f"{t} centre mean",
        ]
    rows = []
    for r in results["models"].values():
        params = f"{r['params_m']:.2f}" if r["params_m"] else "—"
        cells = [r["label"], params, f"{r['infer_ms']:.0f}"]
        for t in tests:
            m = r[t]
            cells += [percent(m["ap3d"][n]) for n in GROUP_NAMES]
            cells += [percent(m[f"mean_{key}"]) for key, _, _ in METRICS]
        rows.append(cells)
    lines = markdown_rows(head, rows)
    lines.append("")
    lines.append(
        "AP|R40 [%]: per class and mean at 3-D IoU 0.5; BEV at IoU 0.5 and 0.25; centre: "
        f"a match within {CENTRE_M} m in the bird's-eye view. Scans: "
        + ", ".join(f"{k} {v}" for k, v in results["scans"].items())
        + f"; {results['settings']['epochs']} epochs, copy-paste up to "
        + f"{results['settings']['gt_paste']} objects per class."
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
