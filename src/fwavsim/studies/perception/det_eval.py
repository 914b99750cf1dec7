"""3-D detection scoring, KITTI-style: IoU of boxes rotated about the vertical (3-D and
bird's-eye view) and average precision over 40 recall points (AP|R40); also AP with a
match by bird's-eye centre distance (nuScenes' criterion), which does not punish a thin
object's small footprint.

Boxes are rows ``x, y, z, dx, dy, dz, yaw``: the centre [m], the full edge lengths [m]
along the box's own x (its heading), y and z, and the heading about the vertical [rad],
in a z-up frame (the KITTI export's "velo" frame, docs/datasets.md).

AP (Simonelli et al. 2019, the KITTI benchmark's metric since 2019): the predictions of a
class over all frames, by descending score, each matched to the unmatched ground-truth
box of its frame with which it has the largest IoU, if that is at least the threshold (a
true positive), else a false positive, so a second detection of a matched object is a
false positive (by centre distance: the unmatched box whose centre is nearest in the
bird's-eye view, if at most the threshold [m] away); AP is the mean over recall levels
1/40, 2/40, ..., 1 of the largest precision at a recall at least that level (0 where the
curve never gets there). An IoU equal to the threshold matches. (The KITTI devkit
assigns detections per ground-truth box and needs an overlap above the threshold, and
samples the curve at score thresholds: its AP on the same detections can differ
slightly.) KITTI's difficulty levels (by 2-D box height, occlusion, truncation) do not apply to a LiDAR-only
study of our rooms: every labelled object counts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

RECALL_POINTS = np.arange(1, 41) / 40.0


def bev_polygons(boxes: np.ndarray) -> np.ndarray:
    """The bird's-eye footprints of ``boxes`` (n, 7) as shapely polygons (n,)."""
    boxes = np.asarray(boxes, float).reshape(-1, 7)
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    hx, hy = boxes[:, 3] / 2, boxes[:, 4] / 2
    corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], float)
    lx, ly = corners[None, :, 0] * hx[:, None], corners[None, :, 1] * hy[:, None]
    x = boxes[:, :1] + lx * c[:, None] - ly * s[:, None]
    y = boxes[:, 1:2] + lx * s[:, None] + ly * c[:, None]
    return shapely.polygons(np.stack([x, y], axis=-1))


def iou_matrix(a: np.ndarray, b: np.ndarray, kind: str = "3d") -> np.ndarray:
    """IoU (len(a), len(b)) of every pair of boxes: ``3d`` (volume) or ``bev`` (footprint
    area). Exact for boxes rotated about the vertical (polygon intersection)."""
    a, b = np.asarray(a, float).reshape(-1, 7), np.asarray(b, float).reshape(-1, 7)
    if not len(a) or not len(b):
        return np.zeros((len(a), len(b)))
    pa, pb = bev_polygons(a), bev_polygons(b)
    inter = shapely.area(shapely.intersection(pa[:, None], pb[None, :]))
    area_a, area_b = a[:, 3] * a[:, 4], b[:, 3] * b[:, 4]
    if kind == "bev":
        union = area_a[:, None] + area_b[None, :] - inter
        return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)
    if kind != "3d":
        raise ValueError(f"kind {kind!r}: 3d or bev")
    lo = np.maximum((a[:, 2] - a[:, 5] / 2)[:, None], (b[:, 2] - b[:, 5] / 2)[None, :])
    hi = np.minimum((a[:, 2] + a[:, 5] / 2)[:, None], (b[:, 2] + b[:, 5] / 2)[None, :])
    inter = inter * np.maximum(hi - lo, 0.0)
    vol_a, vol_b = area_a * a[:, 5], area_b * b[:, 5]
    union = vol_a[:, None] + vol_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


KINDS = ("3d", "bev", "centre")


def affinity(predicted: np.ndarray, truth: np.ndarray, kind: str) -> np.ndarray:
    """How well each prediction fits each truth box (len(predicted), len(truth)), larger
    better: IoU (``3d``, ``bev``) or minus the bird's-eye centre distance [m] (``centre``)."""
    if kind == "centre":
        p, t = np.asarray(predicted, float).reshape(-1, 7), np.asarray(truth, float).reshape(-1, 7)
        return -np.hypot(*(p[:, None, :2] - t[None, :, :2]).transpose(2, 0, 1))
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r}: one of {', '.join(KINDS)}")
    return iou_matrix(predicted, truth, kind)


@dataclass
class Frame:
    """One frame's ground truth and predictions of one class: boxes (n, 7), and the
    predictions' scores (m,)."""

    truth: np.ndarray
    predicted: np.ndarray
    scores: np.ndarray


def match(frames: list[Frame], threshold: float = 0.5, kind: str = "3d"):
    """Greedy matching over all frames by descending score: (scores, is-true-positive)
    of every prediction in that order, and the number of ground-truth boxes. A match
    needs an IoU of at least ``threshold`` (``3d``, ``bev``) or a centre distance of at
    most ``threshold`` [m] (``centre``)."""
    records = []
    for k, f in enumerate(frames):
        for j, s in enumerate(np.asarray(f.scores, float)):
            records.append((-s, k, j))
    records.sort()
    taken = [np.zeros(len(f.truth), bool) for f in frames]
    fit = [affinity(f.predicted, f.truth, kind) for f in frames]
    least = -threshold if kind == "centre" else threshold
    tp = np.zeros(len(records), bool)
    for i, (_, k, j) in enumerate(records):
        row = np.where(taken[k], -np.inf, fit[k][j]) if len(frames[k].truth) else np.array([])
        if row.size and row.max() >= least:
            taken[k][int(row.argmax())] = True
            tp[i] = True
    scores = np.array([-r[0] for r in records])
    return scores, tp, sum(len(f.truth) for f in frames)


def average_precision(frames: list[Frame], threshold: float = 0.5, kind: str = "3d") -> float:
    """AP|R40 of one class over ``frames`` at IoU ``threshold`` (``3d`` or ``bev``) or
    centre distance ``threshold`` [m] (``centre``); NaN with no ground-truth box at all
    (the class is absent: not a score of 0)."""
    _, tp, n_truth = match(frames, threshold, kind)
    if n_truth == 0:
        return float("nan")
    if not len(tp):
        return 0.0
    hits = np.cumsum(tp)
    recall = hits / n_truth
    precision = hits / np.arange(1, len(tp) + 1)
    # The largest precision at any recall >= r (the interpolated curve), at each r.
    best = np.maximum.accumulate(precision[::-1])[::-1]
    idx = np.searchsorted(recall, RECALL_POINTS - 1e-12, side="left")
    return float(np.mean([best[i] if i < len(best) else 0.0 for i in idx]))
