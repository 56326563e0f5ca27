"""Ground-truth track metrics on hand-computed cases."""
import numpy as np
import pytest

from amfst_cv.evaluation.track_metrics import (accuracy_at, average_jaccard, delta_avg, occlusion_accuracy,
                                               track_metrics)


def test_accuracy_inclusive_thresholds():
    e = np.array([4.0, 8.0, 8.01, 64.0, 65.0])
    acc = accuracy_at(e)
    assert acc == {4: 20.0, 8: 40.0, 16: 60.0, 32: 60.0, 64: 80.0}
    assert delta_avg(e) == pytest.approx((20 + 40 + 60 + 60 + 80) / 5)


def test_average_jaccard_hand_case():
    # 2 frames, 2 points, image 256 x 256 (no scaling); frame 0 is the query, not evaluated
    gt = np.array([[[0, 0], [10, 10]], [[0, 0], [10, 10]]], np.float64)
    pred = gt.copy()
    pred[1, 0] += [3.0, 0]  # point 0 off by 3 px at frame 1
    occ = np.array([[False, False], [False, True]])  # point 1 occluded at frame 1
    vis = np.array([[True, True], [True, True]])  # predicted visible (a false positive for point 1)
    # d=1,2: TP=0, FP=2 (p0 too far, p1 occluded), FN=1 -> 0; d=4,8,16: TP=1, FP=1, FN=0 -> 1/2
    aj = average_jaccard(pred, vis, gt, occ, (256, 256))
    assert aj == pytest.approx(100 * (0 + 0 + 0.5 + 0.5 + 0.5) / 5)
    assert occlusion_accuracy(vis, occ) == 50.0


def test_track_metrics_subsets():
    t, n = 3, 4
    gt = np.zeros((t, n, 2))
    gt[:, :, 0] = np.arange(n) * 50
    occ = np.zeros((t, n), bool)
    occ[1, 2] = True  # point 2 occluded once
    occ[2, 3] = True  # point 3 occluded at the end: not in end metrics
    pred = gt.copy()
    pred[-1, 2, 1] += 10.0
    pred[-1, 1, 1] += 5.0
    m = track_metrics(pred, ~occ, gt, occ, (200, 300))
    assert m.n_end_visible == 3 and m.n_once_occluded == 1
    assert m.end_mee_px == pytest.approx(15.0 / 3)
    assert m.occluded_end_mee_px == pytest.approx(10.0)
    assert m.occluded_within_64 == 100.0
    assert m.occlusion_accuracy == 100.0
