"""TrackerConfig.fine_first: guided narrow searches at the finest levels first, the narrow search only for the
points that fail them (tracking/back_check.py), with a fake backend that logs its calls and with real LK."""
from __future__ import annotations

import cv2 as cv
import numpy as np
import pytest

from amfst_cv import pipeline
from amfst_cv.flow.lk import LKConfig, PyrLKFlow
from amfst_cv.synth import SynthConfig, SyntheticClip
from amfst_cv.tracking import make_tracker

from test_recovery import _counter_scene


class _CoarseNeededFlow:
    """A translating scene whose fine search finds only the points left of ``COARSE_X``; to the right of it the
    fine search stops 6 px short (forward-backward inconsistent) and the narrow one finds them. Every call is
    logged as ``(kind, points)``."""

    VELOCITY_XY = np.array([1.0, 0.5], np.float32)
    COARSE_X = 100.0
    supports_fine_search = True
    name = "coarse-needed"

    def __init__(self):
        self.calls: list[tuple[str, int]] = []

    def prepare(self, frame):
        return int(frame[0, 0, 0])

    def track(self, src, dst, pts_xy, init_xy=None, *, wide=False, fine=False):
        self.calls.append(("wide" if wide else "fine" if fine else "narrow", len(pts_xy)))
        out = (pts_xy + self.VELOCITY_XY * (dst - src)).astype(np.float32)
        if fine:
            frame_xy = pts_xy if dst > src else out  # the point where it is in the later frame
            out[frame_xy[:, 0] - self.VELOCITY_XY[0] * max(src, dst) > self.COARSE_X] += np.float32(6.0)
        return out, np.ones(len(pts_xy), bool)


@pytest.mark.parametrize("kind", ["mfst", "amfst"])
def test_points_failing_the_fine_search_get_the_narrow_one_and_only_they(kind):
    query, frames = _counter_scene(10, 160, 300, np.arange(20, 200, 20), np.arange(20, 140, 20))
    truth = query + _CoarseNeededFlow.VELOCITY_XY * (len(frames) - 1)
    coarse = query[:, 0] > _CoarseNeededFlow.COARSE_X
    assert 0 < coarse.sum() < len(query)
    ends, logs = {}, {}
    for fine_first in (False, True):
        flow = _CoarseNeededFlow()
        tracker = make_tracker(kind, k=4, flow=flow, config={"motion": {"model": "none"}, "fine_first": fine_first})
        ends[fine_first] = [r.step for r in pipeline.run(frames, query, tracker)][-1]
        logs[fine_first] = flow.calls
    for fine_first, step in ends.items():
        assert step.visible.all() and np.abs(step.positions_xy - truth).max() < 1e-3
    assert {kind for kind, _ in logs[False]} == {"narrow"}
    fine = [n for kind, n in logs[True] if kind == "fine"]
    narrow = [n for kind, n in logs[True] if kind == "narrow"]
    # one fine forward and backward per candidate frame, with every point; the narrow ones with the failing ones
    assert fine and max(fine) == len(query)
    assert narrow and max(narrow) == coarse.sum()
    assert sum(narrow) < sum(n for _, n in logs[False])


def test_the_chain_and_backends_without_the_extension_search_as_before():
    query, frames = _counter_scene(6, 160, 300, np.arange(20, 200, 20), np.arange(20, 140, 20))
    flow = _CoarseNeededFlow()
    list(pipeline.run(frames, query, make_tracker("chain", flow=flow, config={"motion": {"model": "none"}})))
    assert {kind for kind, _ in flow.calls} == {"narrow"}  # no backward check to find the points that need more

    class _Plain(_CoarseNeededFlow):
        supports_fine_search = False

    plain = _Plain()
    list(pipeline.run(frames, query, make_tracker("amfst", k=4, flow=plain, config={"motion": {"model": "none"}})))
    assert {kind for kind, _ in plain.calls} == {"narrow"}


class _LevelLog:
    """Counts the points ``cv.calcOpticalFlowPyrLK`` is given per ``maxLevel`` while in a ``with`` block."""

    def __init__(self):
        self.points: dict[int, int] = {}

    def __enter__(self):
        self._real = cv.calcOpticalFlowPyrLK

        def logged(prev, nxt, p0, p1, **kw):
            self.points[kw["maxLevel"]] = self.points.get(kw["maxLevel"], 0) + len(p0)
            return self._real(prev, nxt, p0, p1, **kw)

        cv.calcOpticalFlowPyrLK = logged
        return self

    def __exit__(self, *exc):
        cv.calcOpticalFlowPyrLK = self._real


def test_real_lk_tracks_most_points_at_full_resolution_alone_and_as_accurately():
    clip = SyntheticClip(SynthConfig(seed=4, n_frames=12, width_px=320, height_px=256, n_points=150))
    frames = list(clip.frames())
    truth = clip.tracks_xy[-1]
    err, logs = {}, {}
    for fine_first in (False, True):
        with _LevelLog() as log:
            tracker = make_tracker("amfst", k=4, flow=PyrLKFlow(LKConfig()), config={"fine_first": fine_first})
            step = [r.step for r in pipeline.run(frames, clip.query_xy, tracker)][-1]
        err[fine_first] = np.linalg.norm(step.positions_xy - truth, axis=1)[step.visible].mean()
        logs[fine_first] = log.points
    narrow = LKConfig().guess_levels
    assert LKConfig().fine_levels == 0 and narrow == 1
    assert 0 not in logs[False]
    # the motion's corners (3 levels) aside, the fine pass carries the searches and few points need level 1
    assert logs[True][narrow] < 0.2 * logs[False][narrow]
    assert err[False] < 0.5 and err[True] < 0.5


def test_fine_levels_are_checked():
    with pytest.raises(ValueError, match=r"LKConfig.fine_levels must be an int in \[0, 1\]"):
        LKConfig(fine_levels=2)
    with pytest.raises(ValueError, match=r"LKConfig.fine_levels must be an int in \[0, 3\]"):
        LKConfig(guess_levels=None, fine_levels=True)
    with pytest.raises(ValueError, match="wide and fine"):
        PyrLKFlow().track(np.zeros((8, 8), np.uint8), np.zeros((8, 8), np.uint8), np.zeros((1, 2), np.float32),
                          np.zeros((1, 2), np.float32), wide=True, fine=True)
