"""The pure selection maths: FB error, MFST candidates, A-MFST exact frame-set choice."""
import itertools

import cv2 as cv
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from amfst_cv.tracking.selection import (agreeing_candidates, amfst_choose_frames, amfst_objective_matrix,
                                         best_candidate, chained_score, cover_pins, endpoint_error,
                                         excluded_candidates, implausible_restores, log_spaced_pins,
                                         mfst_candidate_frames, mfst_reach_frames, occlusion_rule)


def test_endpoint_error_values_and_invalid():
    x = np.array([[0, 0], [10, 10], [5, 5]], np.float32)
    z = np.array([[3, 4], [10, 10], [0, 0]], np.float32)
    e = endpoint_error(x, z, np.array([True, True, False]))
    np.testing.assert_allclose(e[:2], [5.0, 0.0])
    assert np.isinf(e[2]) and e.dtype == np.float32


def test_endpoint_error_nan_is_inf():
    e = endpoint_error(np.zeros((1, 2), np.float32), np.full((1, 2), np.nan, np.float32), np.array([True]))
    assert np.isinf(e[0])


@pytest.mark.parametrize("t,k,expected", [
    (1, 4, [0]), (2, 4, [0, 1]), (3, 4, [0, 2, 1]), (5, 4, [0, 4, 3, 1]), (10, 4, [0, 9, 8, 6]),
    (10, 7, [0, 9, 8, 6, 2]), (40, 7, [0, 39, 38, 36, 32, 24, 8]), (33, 7, [0, 32, 31, 29, 25, 17, 1]),
    (4, 2, [0, 3]), (8, 3, [0, 7, 6]),
])
def test_mfst_candidates_small_t(t, k, expected):
    assert mfst_candidate_frames(t, k) == expected


def test_mfst_candidates_distinct_and_reach():
    for t in range(1, 70):
        for k in range(2, 8):
            c = mfst_candidate_frames(t, k)
            assert len(c) == len(set(c)) and c[0] == 0 and all(0 <= f < t for f in c)
            assert all(f == 0 or f >= t - mfst_reach_frames(k) for f in c)
    assert mfst_reach_frames(7) == 32 and mfst_reach_frames(4) == 4 and mfst_reach_frames(2) == 1


def test_occlusion_rule_mask_and_tau():
    e = np.array([[0.5, 3.0, np.inf, 0.2], [np.inf, 2.5, np.inf, 0.1]], np.float32)
    mask = np.array([[False, False, False, True], [False, False, False, True]])
    excl = excluded_candidates(e, mask)
    occ = occlusion_rule(e, excl, tau_px=2.0)
    # p0 ok; p1 best 2.5 > tau; p2 all inf; p3 every prediction in the mask
    np.testing.assert_array_equal(occ, [False, True, True, True])


def test_best_candidate_ties_first_row():
    score = np.array([[1.0, 2.0], [1.0, 1.0]], np.float32)
    rows, best = best_candidate(score, np.zeros_like(score, bool))
    np.testing.assert_array_equal(rows, [0, 1])
    rows, best = best_candidate(score, np.array([[True, False], [False, False]]), rows=[0])
    assert rows[1] == 0 and np.isinf(best[0]) and best[1] == 2.0


def test_objective_zeroes_occluded_and_caps():
    score = np.array([[1.0, np.inf, 7.0], [np.inf, np.inf, 9.0]], np.float32)
    excl = ~np.isfinite(score)
    obj = amfst_objective_matrix(score, excl, np.array([False, False, True]), penalty_px=100.0)
    np.testing.assert_array_equal(obj, [[1.0, 100.0, 0.0], [100.0, 100.0, 0.0]])


def brute_force(obj, n, required=()):
    best, best_rows = None, None
    for rows in itertools.combinations(range(obj.shape[0]), min(n, obj.shape[0])):
        if not set(required) <= set(rows):
            continue
        total = obj[list(rows)].min(axis=0).sum()
        if best is None or total < best:
            best, best_rows = total, rows
    return best, best_rows


@settings(max_examples=200, deadline=None)
@given(st.integers(2, 8).flatmap(lambda f: st.tuples(
    arrays(np.float64, (f, 12), elements=st.floats(0, 50, allow_nan=False)),
    st.integers(1, f - 1),
    st.lists(st.integers(0, f - 1), max_size=2, unique=True))))
def test_amfst_choice_equals_brute_force(case):
    obj, n, required = case
    required = required[:n]
    rows = amfst_choose_frames(obj, n, required_rows=required)
    best, brute_rows = brute_force(obj, n, required)
    assert len(rows) == n and set(required) <= set(rows)
    assert obj[list(rows)].min(axis=0).sum() == pytest.approx(best)
    assert rows == brute_rows  # both keep the lexicographically first optimum


@settings(max_examples=100, deadline=None)
@given(arrays(np.float32, (5, 20), elements=st.floats(0, 10, width=32)),
       arrays(bool, (20,)), arrays(bool, (5, 20)))
def test_occluded_points_do_not_vote(score, occluded, excluded):
    """Changing the scores of occluded points never changes C*."""
    obj = amfst_objective_matrix(score, excluded, occluded, penalty_px=1e4)
    other = score.copy()
    other[:, occluded] = np.float32(99.0)
    obj2 = amfst_objective_matrix(other, excluded, occluded, penalty_px=1e4)
    assert amfst_choose_frames(obj, 3) == amfst_choose_frames(obj2, 3)


def test_choice_ties_deterministic():
    obj = np.zeros((4, 3))
    assert amfst_choose_frames(obj, 3) == (0, 1, 2)
    assert amfst_choose_frames(obj, 3, required_rows=[3]) == (0, 1, 3)


def test_choice_keeps_all_when_few_and_errors():
    obj = np.ones((2, 5))
    assert amfst_choose_frames(obj, 3) == (0, 1)
    with pytest.raises(ValueError, match="do not fit"):
        amfst_choose_frames(np.ones((5, 2)), 2, required_rows=[0, 1, 2])
    with pytest.raises(ValueError, match="out of range"):
        amfst_choose_frames(np.ones((3, 2)), 2, required_rows=[7])


def test_chained_score():
    s = chained_score(np.array([[0.0], [3.0]], np.float32), np.array([[2.0], [4.0]], np.float32))
    np.testing.assert_allclose(s[:, 0], [2.0, 5.0])
    assert np.isinf(chained_score(np.array([[np.inf]], np.float32), np.array([[1.0]], np.float32))[0, 0])


def test_log_spaced_pins_keep_old_pins_before_neighbours_of_new_ones():
    """Ages 1, 2, 4, 8, 16, 32, 64 first (nearest pinned frame to each), the rest newest first."""
    order = log_spaced_pins([99, 98, 97, 96, 95, 94, 80, 60, 30], 100)
    assert order == [99, 98, 96, 94, 80, 60, 30, 97, 95]
    # five slots: newest-first would keep 99..95 and drop the points hidden since frame 80 or earlier
    assert set(order[:5]) == {99, 98, 96, 94, 80}
    assert log_spaced_pins([], 10) == []
    assert log_spaced_pins([3], 4) == [3]


def test_cover_pins_take_the_frame_holding_most_hidden_points_first():
    """An instrument sweeping right hides one point a frame: the frame before the sweep holds them all."""
    hidden = np.array([True, True, True, True, False])
    visible_in = np.array([[1, 1, 1, 1, 1],    # frame 10: before the sweep
                           [0, 0, 1, 1, 1],    # frame 12
                           [0, 0, 0, 1, 1],    # frame 13
                           [0, 0, 0, 0, 1]],   # frame 14: holds no hidden point
                          bool)
    assert cover_pins([10, 12, 13, 14], visible_in, hidden) == [10]
    # the greedy second pick is the frame adding most of the rest; ties go to the newer frame
    visible_in = np.array([[1, 1, 0, 0, 1], [0, 0, 1, 0, 1], [0, 0, 0, 1, 1]], bool)
    assert cover_pins([10, 12, 13], visible_in, hidden) == [10, 13, 12]
    assert cover_pins([10, 12, 13], visible_in, np.zeros(5, bool)) == []
    with pytest.raises(ValueError, match="visible_in must have shape"):
        cover_pins([10, 12], visible_in, hidden)


def test_implausible_restores_gate_only_hidden_points_far_from_their_guess():
    guess = np.array([[10, 10], [50, 50], [90, 90]], np.float32)
    preds = np.array([[[10, 30], [50, 51], [90, 130]],           # 20 px, 1 px, 40 px off the guess
                      [[10, 12], [np.nan, np.nan], [90, 90]]],   # 2 px, failed, on the guess
                     np.float32)
    hidden = np.array([True, True, False])  # the third point was visible at t-1: never gated
    gated = implausible_restores(preds, guess, hidden, gate_px=15.0)
    np.testing.assert_array_equal(gated, [[True, False, False], [False, False, False]])
    assert not implausible_restores(preds, guess, hidden, gate_px=25.0).any()


def test_agreeing_candidates_need_another_passing_candidate_nearby():
    preds = np.array([[[0, 0], [0, 0], [0, 0]],
                      [[1.5, 0], [30, 0], [1, 1]],
                      [[40, 0], [np.nan, np.nan], [0, 1]]], np.float32)
    passing = np.array([[True, True, True],
                        [True, True, False],   # point 2: candidate 1 lands near 0 but does not pass
                        [True, True, True]])
    agree = agreeing_candidates(preds, passing, agree_px=2.0)
    np.testing.assert_array_equal(agree, [[True, False, True],     # point 1: the others are 30 px off or failed
                                          [True, False, True],     # a candidate that fails may still be backed
                                          [False, False, True]])
    # a candidate alone never agrees with itself
    assert not agreeing_candidates(preds[:1], passing[:1], agree_px=2.0).any()


def test_amfst_pins_spread_over_time_keep_a_long_hidden_points_frame():
    """A bar covers points a few a frame: A-MFST5 has 3 slots besides frame 0, fewer than the pins; spread
    like MFST's candidates, an older pin stays where newest-first keeps only the latest three."""
    from amfst_cv.tracking import tracker_from_spec
    from scenes import occluder_clip, textured_points

    frames, _, _ = occluder_clip(n_frames=22)
    query = textured_points(frames[0][:, :, 1], 120, seed=3)
    oldest = {}
    for spacing in ("log", "newest"):
        tracker = tracker_from_spec("amfst5", config={"pin_spacing": spacing})
        tracker.init(frames[0], query)
        oldest[spacing] = []
        for t, frame in enumerate(frames[1:], 1):
            step = tracker.track(frame)
            oldest[spacing].append(min((f for f in step.reliable_frames if f > 0), default=t))
    older = [a < b for a, b in zip(oldest["log"], oldest["newest"])]
    assert sum(older) >= 3 and all(a <= b for a, b in zip(oldest["log"], oldest["newest"]))


def test_amfst_cover_pins_keep_a_frame_holding_every_hidden_point():
    """A slow wide bar hides a column of points a frame for 30 frames: A-MFST4 has two pin slots besides
    frame 0, far fewer than the hidden points' last visible frames. With ``cover`` a frame of R other than
    frame 0 holds every hidden point visible (the frame before the bar); the spread pins (``log``) do not;
    ``cover+log`` pins that frame first, and with ``max_pins = 1`` it is the one pin."""
    from amfst_cv.tracking import tracker_from_spec
    from scenes import texture, textured_points, warp_affine

    w, h = 320, 256
    scene = warp_affine(texture(0.5), np.float32([[1, 0, -100], [0, 1, -100]]), (w, h))
    bar = (np.random.default_rng(0).integers(0, 255, (h, w, 3)) // 2 + 60).astype(np.uint8)
    frames = []
    for t in range(36):
        frame = scene.copy()
        right = 0 if t < 4 else min(w - 40, 6 * (t - 3))  # a bar growing from the left edge, 6 px a frame
        frame[:, :right] = bar[:, :right]
        frames.append(frame)
    query = textured_points(cv.cvtColor(scene, cv.COLOR_BGR2GRAY), 150, seed=3)
    covered = {}
    for spacing in ("cover", "log", "cover+log"):
        tracker = tracker_from_spec("amfst4", config={"pin_spacing": spacing,
                                                      "max_pins": 1 if spacing == "cover+log" else None})
        steps = [tracker.init(frames[0], query)]
        covered[spacing] = []
        for frame in frames[1:]:
            step = tracker.track(frame)
            steps.append(step)
            seen = np.zeros(len(query), bool)
            for f in step.reliable_frames:
                if f > 0:
                    seen |= steps[f].visible
            hidden = ~step.visible
            if hidden.sum() >= 10:
                covered[spacing].append(bool(seen[hidden].all()))
    assert covered["cover"] and all(covered["cover"]), covered
    assert covered["cover+log"] and all(covered["cover+log"]), covered
    assert not all(covered["log"]), covered
