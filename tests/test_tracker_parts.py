"""The tracker's injected parts (amfst_cv.tracking.parts): each alone, and swapped into a tracker."""
from __future__ import annotations

import numpy as np
import pytest

from amfst_cv.flow import PyrLKFlow
from amfst_cv.tracking import AMFSTTracker, ChainTracker, FrameMemory, FrameRecord, TrackerConfig, make_tracker
from amfst_cv.tracking.parts import (AffineCoherence, ChainedScore, EndpointScore, LatestGuess, LocalCoherence,
                                     NeighbourGuess, NoCoherence, parts_from_config)
from amfst_cv.tracking.trackers import SequenceState
from scenes import occluder_clip, textured_points

TRACK_TOL_PX = 0.5   # LK on the translating SurgT texture: median error at the last frame


def _state(prev_xy, visible=None, shape_hw=(200, 200)):
    n = len(prev_xy)
    prev_xy = np.asarray(prev_xy, np.float32)
    return SequenceState(like=((shape_hw[0], shape_hw[1], 3), np.uint8), shape_hw=shape_hw, query=prev_xy.copy(),
                         positions=prev_xy.copy(), visible=np.ones(n, bool) if visible is None else visible,
                         guess=prev_xy.copy(), last_visible_frame=np.zeros(n, np.int64),
                         restored_frame=np.full(n, -1, np.int64), from_query={},
                         motion_image=None, prior=None)


def _grid(n_side=6, step=25.0):
    g = np.stack(np.meshgrid(np.arange(n_side) * step + 20, np.arange(n_side) * step + 20), -1)
    return g.reshape(-1, 2).astype(np.float32)


def test_scores_endpoint_and_chained():
    memory = FrameMemory()
    memory.add(FrameRecord(0, None, np.zeros((2, 2), np.float32), np.ones(2, bool), np.array([0.0, 3.0], np.float32)))
    epe = np.array([[4.0, 4.0]], np.float32)
    assert np.array_equal(EndpointScore().score(memory, [0], epe), epe)
    assert np.allclose(ChainedScore().score(memory, [0], epe), [[4.0, 5.0]])   # sqrt(3^2 + 4^2)


@pytest.mark.parametrize("make", [lambda: AffineCoherence(coherence_px=2.0, ransac_px=1.0),
                                  lambda: LocalCoherence(coherence_px=2.0, ransac_px=1.0, sigma_px=40.0,
                                                         relative=0.0)])
def test_coherence_hides_the_point_dragged_against_the_scene(make):
    prev = _grid()
    curr = prev + np.float32([3.0, -1.0])          # the scene translates
    curr[7] += np.float32([12.0, 9.0])             # one point is dragged by an instrument
    state = _state(prev)
    visible = np.ones(len(prev), bool)
    make().apply(state, visible, curr)
    assert np.flatnonzero(~visible).tolist() == [7]
    assert state.step_affine is not None and np.allclose(state.step_affine[:, 2], [3.0, -1.0], atol=0.1)
    visible = np.ones(len(prev), bool)
    NoCoherence().apply(_state(prev), visible, curr)
    assert visible.all()


def test_neighbour_guess_carries_hidden_points_with_the_scene():
    prev = _grid()
    curr = prev + np.float32([5.0, 2.0])
    visible = np.ones(len(prev), bool)
    visible[[3, 20]] = False
    state = _state(prev)
    policy = NeighbourGuess(anchored=False, sigma_px=40.0, ransac_px=1.0, min_support=1.0)
    guess = policy.next_guess(state, np.where(visible[:, None], curr, prev), visible, None)
    assert np.abs(guess - curr).max() < 0.05                       # hidden ones moved with their neighbours
    assert np.array_equal(LatestGuess().next_guess(state, prev, visible, None), prev)


def test_parts_from_config_and_the_chain_baseline():
    parts = parts_from_config(TrackerConfig())
    assert isinstance(parts["coherence"], LocalCoherence) and isinstance(parts["guess"], NeighbourGuess)
    parts = parts_from_config(TrackerConfig(score="chained", coherence_px=0.0, initial_guess="latest"))
    assert isinstance(parts["scorer"], ChainedScore) and isinstance(parts["coherence"], NoCoherence)
    assert isinstance(parts["guess"], LatestGuess)
    chain = ChainTracker(PyrLKFlow(), k=1, config=TrackerConfig(score="chained"))
    assert isinstance(chain.scorer, EndpointScore) and isinstance(chain.coherence, NoCoherence)
    assert isinstance(chain.guess_policy, LatestGuess)


class _HideRightHalf:
    """A coherence filter from outside the package: hides every point right of x = 160."""

    def __init__(self):
        self.calls = 0

    def apply(self, state, visible, chosen_xy):
        self.calls += 1
        visible[chosen_xy[:, 0] > 160] = False


class _RecordingScore(EndpointScore):
    def __init__(self):
        self.candidates = []

    def score(self, memory, candidates, epe_px):
        self.candidates.append(list(candidates))
        return super().score(memory, candidates, epe_px)


def test_injected_parts_run_inside_the_tracker():
    frames, _, shift = occluder_clip(n_frames=6)
    query = textured_points(frames[0][..., 1], 60)
    coherence, scorer = _HideRightHalf(), _RecordingScore()
    tracker = AMFSTTracker(PyrLKFlow(), k=3, config=TrackerConfig(), scorer=scorer, coherence=coherence)
    tracker.init(frames[0], query)
    for frame in frames[1:]:
        step = tracker.track(frame)
    assert coherence.calls == len(frames) - 1 and len(scorer.candidates) == len(frames) - 1
    assert scorer.candidates[-1][-1] == len(frames) - 2             # t-1 is always a candidate
    right = step.positions_xy[:, 0] > 160
    assert right.sum() > 5 and not step.visible[right].any()
    left = step.visible & ~right
    err = np.linalg.norm(step.positions_xy[left] - (query[left] + shift[-1]), axis=1)
    assert left.sum() > 10 and np.median(err) < TRACK_TOL_PX


@pytest.mark.parametrize("arg,match", [("scorer", "scorer must implement score"),
                                       ("coherence", "coherence must implement apply"),
                                       ("guess_policy", "guess_policy must implement next_guess")])
def test_a_part_without_its_method_is_refused(arg, match):
    with pytest.raises(TypeError, match=match):
        AMFSTTracker(PyrLKFlow(), k=3, config=TrackerConfig(), **{arg: object()})
    with pytest.raises(TypeError, match=match):
        make_tracker("mfst", **{arg: object()})


def test_a_kalman_guess_without_the_prior_is_refused():
    from amfst_cv.tracking.parts import KalmanGuess

    with pytest.raises(ValueError, match="needs the motion prior"):
        make_tracker("amfst", guess_policy=KalmanGuess())
    assert isinstance(make_tracker("amfst", config={"prior": "kalman"}).guess_policy, KalmanGuess)


def test_make_tracker_passes_the_parts_on():
    policy = LatestGuess()
    assert make_tracker("amfst", guess_policy=policy).guess_policy is policy
