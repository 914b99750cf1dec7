"""Semantic segmentation scoring, streamed over batches: a confusion matrix (per-class IoU,
mIoU, pixel accuracy) and per-class score histograms (mAP).

Pixels of class 0 (``unlabelled``: the vehicle itself, no scene geometry) are ignored.
A class absent from both the truth and the predictions of a test set has no IoU (None,
left out of the mean). "mAP" (docs/perception.md): the mean over classes of the average
precision of the per-pixel class scores (softmax probabilities), one class against the
rest, over every scored pixel: AP = sum over score thresholds, high to low, of the gain in
recall times the precision there. Scores are binned in :data:`BINS` equal bins of their
log-odds within +-:data:`LOGIT` (pixels within a bin share a threshold; log-odds keep
confident scores apart, where softmax crowds them near 1), so the sums need no sort of
every pixel; classes without a true pixel are left out of the mean.
"""

from __future__ import annotations

import numpy as np

IGNORE = 0
BINS = 1000
LOGIT = 12.0  # log-odds range of the bins: probabilities 6e-6 to 1 - 6e-6


class SegScores:
    """Accumulates one test set: ``add(scores, truth)`` per batch, then :meth:`result`."""

    def __init__(self, n_classes: int, class_names: list[str]):
        self.n, self.names = n_classes, class_names
        self.confusion = np.zeros((n_classes, n_classes), np.int64)  # [truth, predicted]
        self.pos = np.zeros((n_classes, BINS), np.int64)  # scores of true pixels per class
        self.neg = np.zeros((n_classes, BINS), np.int64)

    def add(self, scores: np.ndarray, truth: np.ndarray) -> None:
        """``scores`` (batch, classes, h, w) probabilities; ``truth`` (batch, h, w) ids."""
        keep = truth != IGNORE
        t = truth[keep].astype(np.int64)
        p = scores.argmax(axis=1)[keep].astype(np.int64)
        self.confusion += np.bincount(t * self.n + p, minlength=self.n**2).reshape(self.n, self.n)
        flat = np.moveaxis(scores, 1, -1)[keep]  # (pixels, classes)
        p_ = np.clip(flat.astype(np.float64), 1e-12, 1 - 1e-12)
        logit = np.clip(np.log(p_) - np.log1p(-p_), -LOGIT, LOGIT)
        bins = np.clip(((logit + LOGIT) / (2 * LOGIT) * BINS).astype(np.int64), 0, BINS - 1)
        for c in range(1, self.n):
            is_c = t == c
            self.pos[c] += np.bincount(bins[is_c, c], minlength=BINS)
            self.neg[c] += np.bincount(bins[~is_c, c], minlength=BINS)

    def average_precision(self, c: int) -> float:
        """AP of class ``c``'s scores (NaN without a true pixel)."""
        tp = np.cumsum(self.pos[c][::-1])  # thresholds from the top bin down
        fp = np.cumsum(self.neg[c][::-1])
        if tp[-1] == 0:
            return float("nan")
        recall = tp / tp[-1]
        precision = np.where(tp + fp > 0, tp / np.maximum(tp + fp, 1), 1.0)
        gain = np.diff(np.concatenate([[0.0], recall]))
        return float(np.sum(gain * precision))

    def result(self) -> dict:
        """Per-class IoU, mIoU, pixel accuracy and mAP (fractions 0-1), and pixel counts."""
        cm = self.confusion
        tp = np.diag(cm).astype(float)
        union = cm.sum(0) + cm.sum(1) - np.diag(cm)
        iou = {
            self.names[c]: (float(tp[c] / union[c]) if union[c] else None) for c in range(1, self.n)
        }
        ap = {self.names[c]: self.average_precision(c) for c in range(1, self.n)}
        valid_iou = [v for v in iou.values() if v is not None]
        valid_ap = [v for v in ap.values() if not np.isnan(v)]
        total = cm.sum()
        return {
            "miou": float(np.mean(valid_iou)) if valid_iou else None,
            "pixel_accuracy": float(tp.sum() / total) if total else None,
            "map": float(np.mean(valid_ap)) if valid_ap else None,
            "iou": iou,
            "ap": {k: (None if np.isnan(v) else v) for k, v in ap.items()},
            "pixels": {self.names[c]: int(cm[c].sum()) for c in range(1, self.n)},
        }
