"""STIR metrics and latency statistics against hand-computed cases."""
from __future__ import annotations

import math

import numpy as np
import pytest

from amfst_cv.evaluation.latency import LatencyConfig, latency_stats, pooled_latency_stats
from amfst_cv.evaluation.stir_metrics import (STIRMetricsConfig, chamfer_distance_px, nearest_neighbour_distances_px,
                                              score_stir_clip, summarise_stir, zero_motion_control)


def test_nearest_neighbour_with_unequal_counts():
    # 3 predictions, 2 truths: each prediction takes its nearest truth (two share one)
    pred = np.array([[0, 0], [10, 0], [0, 7]], np.float32)
    gt = np.array([[3, 4], [10, 1]], np.float32)
    d = nearest_neighbour_distances_px(pred, gt)
    # (0,0)->(3,4): 5 ; (10,0)->(10,1): 1 ; (0,7)->(3,4): sqrt(9+9)
    np.testing.assert_allclose(d, [5.0, 1.0, math.sqrt(18.0)], atol=1e-9)
    # 1 prediction, 3 truths
    d1 = nearest_neighbour_distances_px([[5, 5]], [[0, 0], [5, 8], [9, 5]])
    np.testing.assert_allclose(d1, [3.0])


def test_chamfer_is_the_sum_of_both_directional_means():
    a = np.array([[0, 0], [10, 0]], np.float64)
    b = np.array([[0, 1], [0, 3], [10, 4]], np.float64)
    # mean_b min_a: (1 + 3 + 4) / 3 ; mean_a min_b: (1 + 4) / 2
    expected = 8.0 / 3.0 + 2.5
    assert chamfer_distance_px(a, b) == pytest.approx(expected)
    assert chamfer_distance_px(b, a) == pytest.approx(expected)
    score = score_stir_clip(a, b)
    assert score.mcd_px == pytest.approx(expected)
    assert score.mee_px == pytest.approx(2.5)
    assert (score.n_pred, score.n_gt) == (2, 3)


def test_pooled_accuracy_thresholds_are_inclusive():
    # clip 1: errors exactly on the thresholds 4 and 64, and 64.5; clip 2: 0 and 8.0001
    s1 = score_stir_clip([[4, 0], [0, 64], [64.5, 0]], [[0, 0]])
    s2 = score_stir_clip([[0, 0], [8.0001, 0]], [[0, 0]])
    summary = summarise_stir([s1, s2])
    # pooled errors: 4, 64, 64.5, 0, 8.0001 (5 points)
    # <=4: {4, 0} = 2/5; <=8: 2/5; <=16: 3/5; <=32: 3/5; <=64: 4/5 (64 counts, 64.5 does not)
    np.testing.assert_allclose(summary.accuracy, [40.0, 40.0, 60.0, 60.0, 80.0])
    assert summary.delta_avg == pytest.approx(56.0)
    assert summary.n_points == 5 and summary.n_clips == 2
    # MEE is the mean of clip means, not the pooled mean
    assert summary.mee_px == pytest.approx(((4 + 64 + 64.5) / 3 + 8.0001 / 2) / 2)
    assert summary.thresholds_px == (4.0, 8.0, 16.0, 32.0, 64.0)


def test_zero_motion_control_uses_start_points():
    start = np.array([[0, 0], [20, 0]], np.float32)
    end = np.array([[0, 6], [20, 8]], np.float32)
    zero = zero_motion_control(start, end)
    assert zero.mee_px == pytest.approx(7.0)
    np.testing.assert_allclose(zero.distances_px, [6.0, 8.0])


def test_round_trip_and_errors():
    s = score_stir_clip([[1, 2], [3, 4]], [[1, 2]])
    assert type(s).from_dict(s.to_dict()).to_dict() == s.to_dict()
    with pytest.raises(ValueError, match="gt_end_xy is empty"):
        score_stir_clip([[1, 2]], np.zeros((0, 2)))
    with pytest.raises(ValueError, match=r"pred_end_xy must have shape \(N, 2\)"):
        score_stir_clip([1, 2], [[1, 2]])
    with pytest.raises(ValueError, match="non-finite"):
        score_stir_clip([[np.nan, 2]], [[1, 2]])
    with pytest.raises(ValueError, match="scores is empty"):
        summarise_stir([])
    with pytest.raises(ValueError, match="strictly increasing"):
        STIRMetricsConfig(thresholds_px=(8, 4))


def test_latency_skips_first_frames_and_applies_stir_rule():
    # 15 slow warm-up frames (1 s), then 100 frames of 1..100 ms
    seconds = np.concatenate([np.ones(15), np.arange(1, 101) / 1000.0])
    stats = latency_stats(seconds)
    assert stats.n_frames == 100
    assert stats.mean_ms == pytest.approx(50.5)
    assert stats.median_ms == pytest.approx(50.5)
    # numpy linear percentiles of 1..100: P95 = 95.05, P99 = 99.01
    assert stats.p95_ms == pytest.approx(95.05)
    assert stats.p99_ms == pytest.approx(99.01)
    assert stats.stir_efficiency_ms == pytest.approx((99.01 + 95.05 + 50.5) / 3)
    assert stats.meets_stir_efficiency is True
    slow = latency_stats(np.full(40, 0.3))
    assert slow.meets_stir_efficiency is False
    short = latency_stats(np.ones(10))
    assert short.n_frames == 0 and math.isnan(short.mean_ms) and short.meets_stir_efficiency is None
    assert short.to_dict()["mean_ms"] is None


def test_pooled_latency_skips_per_clip():
    a = np.concatenate([np.full(2, 9.0), [0.010, 0.020]])
    b = np.concatenate([np.full(2, 9.0), [0.030]])
    stats = pooled_latency_stats([a, b], config=LatencyConfig(skip_frames=2))
    assert stats.n_frames == 3
    assert stats.mean_ms == pytest.approx(20.0)
    with pytest.raises(ValueError, match="skip_frames"):
        LatencyConfig(skip_frames=-1)
