"""Concurrent candidate flow calls (``workers > 1``) give the same steps as the sequential path, bit for bit."""
import os
import threading
import time

import numpy as np
import pytest

from amfst_cv.flow.base import usable_cpus
from amfst_cv.flow.lk import PyrLKFlow
from amfst_cv import pipeline
from amfst_cv.tracking import TrackerConfig, tracker_from_spec
from amfst_cv.tracking.timed_flow import TimedFlow
from amfst_cv.pipeline import iter_steps
from scenes import occluder_clip, textured_points

ARRAY_FIELDS = ("positions_xy", "visible", "epe_px", "source_frame", "candidate_frames", "epe_matrix",
                "score_matrix", "predictions_xy")
OTHER_FIELDS = ("reliable_frames", "memory_frames", "flow_calls", "prepare_calls")


@pytest.fixture(scope="module")
def clip():
    frames, masks, _shift = occluder_clip(n_frames=24)
    query = textured_points(frames[0][..., 1], 80)
    return frames, masks, query


def run(spec, clip, config, with_masks=False):
    frames, masks, query = clip
    tracker = tracker_from_spec(spec, config=config)
    try:
        return list(iter_steps(frames, query, tracker, masks if with_masks else None))
    finally:
        tracker.close()


def assert_same_steps(a, b):
    assert len(a) == len(b)
    for sa, sb in zip(a, b):
        for name in ARRAY_FIELDS:
            np.testing.assert_array_equal(getattr(sa, name), getattr(sb, name), err_msg=f"{name} @ {sa.frame_index}")
        for name in OTHER_FIELDS:
            assert getattr(sa, name) == getattr(sb, name), (name, sa.frame_index)
        if sa.mask_matrix is None:
            assert sb.mask_matrix is None
        else:
            np.testing.assert_array_equal(sa.mask_matrix, sb.mask_matrix)


@pytest.mark.parametrize("spec, options, with_masks", [
    ("amfst4", {}, False),
    ("mfst4", {"score": "epe", "pins": False, "initial_guess": "latest", "coherence_px": 0.0}, True),
    ("amfst5", {"prior": "kalman"}, True),
])
def test_lk_concurrent_equals_sequential(clip, spec, options, with_masks):
    sequential = run(spec, clip, TrackerConfig(**options), with_masks)
    concurrent = run(spec, clip, TrackerConfig(workers=3, **options), with_masks)
    assert_same_steps(sequential, concurrent)
    # the run is not trivial: the bar hides points and they come back
    hidden = np.array([(~s.visible).sum() for s in sequential])
    assert hidden.max() > 10 and (~sequential[-1].visible).sum() < hidden.max()
    # forward and backward per candidate, at most one wide retry pair for the t-1 candidate, and per older
    # candidate at most one wide recovery pair and one second-guess pair
    n_candidates = len(sequential[-1].candidate_frames)
    assert 2 * n_candidates <= sequential[-1].flow_calls <= 2 * n_candidates + 2 + 4 * (n_candidates - 1)


def test_concurrent_flow_seconds_is_wall_time_within_the_step(clip):
    """With workers > 1 the flow time is a wall time inside the step, so overhead = seconds - flow >= 0."""
    steps = run("amfst4", clip, TrackerConfig(workers=2))
    for s in steps[1:]:
        assert 0.0 < s.flow_seconds <= s.seconds


def test_workers_default_is_the_backends_preference():
    """``workers=None`` resolves to the backend's ``preferred_workers`` (LK: none, so 1), capped by the CPUs."""
    from amfst_cv.flow.base import preferred_workers

    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    lk = tracker_from_spec("amfst4", config=TrackerConfig())
    sparse = tracker_from_spec("amfst4", config=TrackerConfig(), flow="onnx-sparse")
    pinned = tracker_from_spec("amfst4", config=TrackerConfig(workers=1), flow="onnx-sparse")
    try:
        assert lk.config.workers == 1
        assert sparse.config.workers == min(2, cpus)  # the tracker's config holds what it runs with
        assert pinned.config.workers == 1  # a number given is kept
    finally:
        for tracker in (lk, sparse, pinned):
            tracker.close()

    class Greedy:
        preferred_workers = 10_000

    class Broken:
        preferred_workers = 0

    assert preferred_workers(Greedy()) == cpus
    with pytest.raises(ValueError, match="Broken.preferred_workers must be an int >= 1"):
        preferred_workers(Broken())
    with pytest.raises(ValueError, match="workers must be None or an int >= 1"):
        TrackerConfig(workers=0)


def test_bundled_sparse_flow_concurrent_equals_sequential():
    """The learned backend's default (two candidates at once) tracks the same bits as one at a time."""
    frames, masks, _shift = occluder_clip(n_frames=12)
    query = textured_points(frames[0][..., 1], 60)
    steps = {}
    for workers in (1, 2):
        tracker = tracker_from_spec("amfst4", config=TrackerConfig(workers=workers), flow="onnx-sparse")
        try:
            steps[workers] = list(iter_steps(frames, query, tracker, masks))
        finally:
            tracker.close()
    assert_same_steps(steps[1], steps[2])


def _direct_steps(spec, clip, config):
    """Steps of ``tracker.track(frame)`` called frame by frame (the frame prepared inside the step)."""
    frames, _masks, query = clip
    with tracker_from_spec(spec, config=config) as tracker:
        tracker.init(frames[0], query)
        return [tracker.track(frame) for frame in frames[1:]]


@pytest.mark.parametrize("spec", ["chain", "amfst4"])
@pytest.mark.parametrize("overlap", [True, False])
def test_track_prepares_the_frame_as_the_pipeline_does(clip, spec, overlap):
    """``track`` without ``prepared`` (features beside the motion estimate, or after it) gives the steps of
    the pipeline's prefetch, whose frames are prepared ahead with the previous frame by ``prepare_frame``."""
    frames, _masks, query = clip
    direct = _direct_steps(spec, clip, TrackerConfig(overlap_prepare=overlap))
    with tracker_from_spec(spec) as tracker:
        ahead = [r.step for r in pipeline.run(frames, query, tracker, prefetch=2)]
    assert_same_steps(ahead[1:], direct)


class _RecordingLK(PyrLKFlow):
    """LK that records the thread each ``prepare`` ran on."""

    def __init__(self):
        super().__init__()
        self.threads = []

    def prepare(self, frame):
        self.threads.append(threading.current_thread().name)
        return super().prepare(frame)


@pytest.mark.skipif(usable_cpus() < 2, reason="the overlap needs a second usable CPU")
@pytest.mark.parametrize("overlap", [True, False])
def test_track_prepares_beside_the_motion_estimate(clip, overlap):
    """With ``overlap_prepare`` (and two CPUs) the features of frames 1.. are made on the second thread."""
    frames, _masks, query = clip
    flow = _RecordingLK()
    with tracker_from_spec("amfst4", config=TrackerConfig(overlap_prepare=overlap), flow=flow) as tracker:
        tracker.init(frames[0], query)
        for frame in frames[1:4]:
            tracker.track(frame)
    main = threading.current_thread().name
    assert flow.threads[0] == main  # frame 0 has no motion to estimate beside it
    if overlap:
        assert all(name.startswith("amfst-prepare") for name in flow.threads[1:]), flow.threads
    else:
        assert flow.threads[1:] == [main] * 3


class _FailingFlow:
    name = "failing"

    def __init__(self):
        self.done = threading.Event()

    def prepare(self, frame):
        time.sleep(0.05)
        self.done.set()
        raise RuntimeError("prepare failed")


@pytest.mark.parametrize("overlap", [True, False])
def test_prepare_beside_raises_from_either_side_after_both_finished(overlap):
    flow = _FailingFlow()
    calls = TimedFlow(flow, workers=1, overlap_prepare=overlap)
    try:
        with pytest.raises(RuntimeError, match="prepare failed"):
            calls.prepare_beside(np.zeros((4, 4), np.uint8), lambda: 1)

        def work():
            raise ValueError("motion failed")

        flow.done.clear()
        # beside: the work's error (the prepare's follows it); in turn: the prepare's, which came first
        with pytest.raises(ValueError if overlap else RuntimeError, match="motion failed" if overlap else "prepare") \
                as caught:
            calls.prepare_beside(np.zeros((4, 4), np.uint8), work)
        assert flow.done.is_set()  # the prepare had finished when the error came out
        if overlap:  # the prepare's error is not lost
            assert any("prepare failed too" in note for note in caught.value.__notes__)
    finally:
        calls.close()
