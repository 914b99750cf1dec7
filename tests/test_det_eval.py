"""The 3-D detection evaluator on constructed cases: perfect predictions give AP 1, boxes of
known overlap give the analytic IoU of rotated boxes, duplicates are false positives."""

import math

import numpy as np
import pytest

from fwavsim.studies.perception.det_eval import Frame, average_precision, iou_matrix, match


def _box(x=0.0, y=0.0, z=0.0, dx=1.0, dy=1.0, dz=1.0, yaw=0.0):
    return np.array([[x, y, z, dx, dy, dz, yaw]])


def test_perfect_predictions_give_ap_one():
    rng = np.random.default_rng(0)
    frames = []
    for _ in range(5):
        n = int(rng.integers(1, 6))
        truth = np.column_stack(
            [
                rng.uniform(-5, 5, (n, 3)),
                rng.uniform(0.2, 2, (n, 3)),
                rng.uniform(-math.pi, math.pi, n),
            ]
        )
        frames.append(Frame(truth, truth.copy(), rng.random(n)))
    for kind in ("3d", "bev"):
        assert average_precision(frames, 0.5, kind) == 1.0
        assert average_precision(frames, 0.99, kind) == 1.0


@pytest.mark.parametrize(
    ("a", "b", "bev", "iou3d"),
    [
        # Shifted 0.5 m along x and 0.25 m up: overlap 1.5 x 1 x 0.75 of two 2 x 1 x 1 boxes.
        (_box(dx=2.0), _box(x=0.5, z=0.25, dx=2.0), 1.5 / 2.5, 1.125 / 2.875),
        # A 2 x 1 box and the same turned 90 deg: a 1 x 1 overlap.
        (_box(dx=2.0), _box(dx=2.0, yaw=math.pi / 2), 1 / 3, 1 / 3),
        # A unit square and itself turned 45 deg: a regular octagon of area 2 (sqrt 2 - 1).
        (
            _box(),
            _box(yaw=math.pi / 4),
            2 * (math.sqrt(2) - 1) / (2 - 2 * (math.sqrt(2) - 1)),
            2 * (math.sqrt(2) - 1) / (2 - 2 * (math.sqrt(2) - 1)),
        ),
        # Turned by pi: the same box (heading does not change the volume).
        (_box(dx=3.0, yaw=0.3), _box(dx=3.0, yaw=0.3 + math.pi), 1.0, 1.0),
        # Off the origin and turned 45 deg, then moved 0.5 m along its heading, or 0.25 m
        # across it: 1.5 of 2.5 either way. A wrong sign of yaw turns either move into
        # the other, and the IoU into 1/3 or 1.75 / 2.25.
        (
            _box(3.0, 1.0, dx=2.0, yaw=math.pi / 4),
            _box(3.0 + 0.5 * math.sqrt(0.5), 1.0 + 0.5 * math.sqrt(0.5), dx=2.0, yaw=math.pi / 4),
            0.6,
            0.6,
        ),
        (
            _box(3.0, 1.0, dx=2.0, yaw=math.pi / 4),
            _box(3.0 - 0.25 * math.sqrt(0.5), 1.0 + 0.25 * math.sqrt(0.5), dx=2.0, yaw=math.pi / 4),
            0.6,
            0.6,
        ),
        # Turned 90 deg about its own centre, off the origin: a 1 x 1 overlap.
        (
            _box(3.0, 1.0, dx=2.0, yaw=0.3),
            _box(3.0, 1.0, dx=2.0, yaw=0.3 + math.pi / 2),
            1 / 3,
            1 / 3,
        ),
        # Apart: no overlap.
        (_box(), _box(x=1.01), 0.0, 0.0),
        # Stacked: the same footprint, no vertical overlap.
        (_box(), _box(z=1.0), 1.0, 0.0),
    ],
)
def test_iou_of_rotated_boxes_is_analytic(a, b, bev, iou3d):
    assert iou_matrix(a, b, "bev")[0, 0] == pytest.approx(bev, abs=1e-12)
    assert iou_matrix(a, b, "3d")[0, 0] == pytest.approx(iou3d, abs=1e-12)
    assert iou_matrix(b, a, "3d")[0, 0] == pytest.approx(iou3d, abs=1e-12)


def test_duplicates_are_false_positives():
    truth = np.vstack([_box(), _box(x=5.0)])
    # A, a duplicate of A, then B: true, false, true.
    frame = Frame(truth, np.vstack([_box(), _box(x=0.05), _box(x=5.0)]), np.array([0.9, 0.8, 0.7]))
    _, tp, n = match([frame])
    assert tp.tolist() == [True, False, True] and n == 2
    # Precision 1 up to recall 1/2, then 2/3 up to recall 1: 20 levels each.
    assert average_precision([frame]) == pytest.approx((20 * 1.0 + 20 * 2 / 3) / 40)
    # The duplicate scored last costs nothing: recall 1 is reached at precision 1.
    last = Frame(truth, frame.predicted, np.array([0.9, 0.1, 0.7]))
    assert average_precision([last]) == 1.0


def test_matching_is_across_frames_by_score_and_threshold():
    # Frame b's detection, scored highest, overlaps its object by 1/3 (below 0.5): a false
    # positive, and the object missed; frame a's is exact.
    a = Frame(_box(), _box(), np.array([0.5]))
    b = Frame(_box(dx=2.0), _box(x=1.0, dx=2.0), np.array([0.9]))  # IoU 1/3
    assert iou_matrix(b.predicted, b.truth)[0, 0] == pytest.approx(1 / 3)
    _, tp, n = match([a, b])
    assert tp.tolist() == [False, True] and n == 2  # ordered by score: b's first
    # Precision 1/2 at recall 1/2, and no more recall: 20 levels of 1/2, 20 of 0.
    assert average_precision([a, b]) == pytest.approx(0.25)
    assert average_precision([a, b], threshold=0.3) == 1.0


def test_no_truth_is_nan_and_no_prediction_is_zero():
    empty = np.zeros((0, 7))
    assert math.isnan(average_precision([Frame(empty, _box(), np.array([0.3]))]))
    assert average_precision([Frame(_box(), empty, np.zeros(0))]) == 0.0


def test_nms_is_greedy_suppression_over_the_full_iou_matrix():
    """The pruned NMS (IoU only where circumcircles meet, the best ``pre``, at most
    ``keep``) keeps what greedy suppression over every pair's IoU keeps."""
    from fwavsim.studies.perception.detection import nms

    rng = np.random.default_rng(0)
    for n in (1, 7, 300):
        boxes = np.column_stack(
            [
                rng.uniform(-3, 3, (n, 3)),
                rng.uniform(0.2, 1.5, (n, 3)),
                rng.uniform(-math.pi, math.pi, n),
            ]
        )
        scores = rng.random(n)
        order = np.argsort(-scores, kind="stable")
        overlap = iou_matrix(boxes[order], boxes[order], "bev")
        kept, dropped = [], np.zeros(n, bool)
        for i in range(n):
            if not dropped[i]:
                kept.append(order[i])
                dropped |= overlap[i] > 0.2
        assert nms(boxes, scores, 0.2, keep=n, pre=n).tolist() == kept
        assert nms(boxes, scores, 0.2, keep=3, pre=n).tolist() == kept[:3]
    top = nms(boxes, scores, 0.2, keep=n, pre=10)
    assert set(top) <= set(order[:10].tolist()) and top[0] == order[0]


def test_centre_distance_ap_matches_thin_objects_by_distance():
    """A 5 cm pole found 3 cm off: no 3-D or BEV overlap to speak of, but a match by
    centre distance (0.25 m); 0.3 m off it is not; each prediction takes the nearest
    unmatched truth, a duplicate is a false positive."""
    pole = _box(dx=0.05, dy=0.05, dz=2.0)
    near = _box(x=0.03, dx=0.05, dy=0.05, dz=2.0)
    assert iou_matrix(near, pole, "3d")[0, 0] < 0.3
    assert average_precision([Frame(pole, near, np.array([0.9]))], 0.5, "3d") == 0.0
    assert average_precision([Frame(pole, near, np.array([0.9]))], 0.25, "centre") == 1.0
    far = _box(x=0.3, dx=0.05, dy=0.05, dz=2.0)
    assert average_precision([Frame(pole, far, np.array([0.9]))], 0.25, "centre") == 0.0
    assert average_precision([Frame(pole, far, np.array([0.9]))], 0.5, "centre") == 1.0
    truth = np.vstack([pole, _box(x=0.4, dx=0.05, dy=0.05)])
    predicted = np.vstack([_box(x=0.35), _box(x=0.05), _box(x=0.06)])
    _, tp, n = match([Frame(truth, predicted, np.array([0.9, 0.8, 0.7]))], 0.25, "centre")
    assert tp.tolist() == [True, True, False] and n == 2
    with pytest.raises(ValueError, match="kind"):
        average_precision([Frame(pole, near, np.array([0.9]))], 0.5, "centroid")
