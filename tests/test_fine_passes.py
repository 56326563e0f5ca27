"""TrackerConfig.fine_passes: a guided narrow pass's searches at the finest levels first, the narrow ones only for
the points that fail them, or ("lost") a fine look again at the points no candidate passes (tracking/back_check.py),
with fake backends that log their calls and with real LK."""
from __future__ import annotations

import numpy as np
import pytest

from amfst_cv import pipeline
from amfst_cv.flow.lk import LKConfig, PyrLKFlow
from amfst_cv.synth import SynthConfig, SyntheticClip
from amfst_cv.tracking import make_tracker

from test_recovery import _counter_scene
from tool_modules import load_tool


class _CoarseNeededFlow:
    """A translating scene whose fine search finds only the points left of ``COARSE_X`` in the query frame; to
    the right of it a fine search stops 6 px short in x, so the forward-backward error fails, and the narrow one
    finds them. Every call is logged as ``(kind, direction, points)``."""

    VELOCITY_XY = np.array([1.0, 0.5], np.float32)
    COARSE_X = 100.0
    #: The kind of search that stops short right of ``COARSE_X``.
    SHORT_KIND = "fine"
    supports_fine_search = True
    name = "coarse-needed"

    def __init__(self):
        self.calls: list[tuple[str, str, int]] = []

    def prepare(self, frame):
        return int(frame[0, 0, 0])

    def track(self, src, dst, pts_xy, init_xy=None, *, wide=False, fine=False):
        kind = "wide" if wide else "fine" if fine else "narrow"
        self.calls.append((kind, "forward" if dst > src else "backward", len(pts_xy)))
        out = (pts_xy + self.VELOCITY_XY * (dst - src)).astype(np.float32)
        if kind == self.SHORT_KIND:
            query_x = pts_xy[:, 0] - self.VELOCITY_XY[0] * src
            out[query_x > self.COARSE_X, 0] += np.float32(6.0)
        return out, np.ones(len(pts_xy), bool)


class _FineNeededFlow(_CoarseNeededFlow):
    """The other way round: the narrow search stops 6 px short in x right of ``COARSE_X`` (both directions, so
    the forward-backward error fails from every candidate), and the fine one finds every point."""

    SHORT_KIND = "narrow"


def _run(kind, fine_passes, n_frames=10, flow_type=_CoarseNeededFlow, **config):
    query, frames = _counter_scene(n_frames, 160, 300, np.arange(20, 200, 20), np.arange(20, 140, 20))
    flow = flow_type()
    tracker = make_tracker(kind, k=4, flow=flow,
                           config={"motion": {"model": "none"}, "fine_passes": fine_passes, **config})
    steps = [r.step for r in pipeline.run(frames, query, tracker)]
    truth = query + _CoarseNeededFlow.VELOCITY_XY * (n_frames - 1)
    return query, steps[-1], truth, flow.calls


def _points(calls, kind, direction):
    return [n for k, d, n in calls if k == kind and d == direction]


@pytest.mark.parametrize("kind", ["mfst", "amfst"])
def test_points_failing_the_fine_search_get_the_narrow_one_and_only_they(kind):
    ends, logs = {}, {}
    for mode in ("none", "backward", "both"):
        query, ends[mode], truth, logs[mode] = _run(kind, mode)
        assert ends[mode].visible.all() and np.abs(ends[mode].positions_xy - truth).max() < 1e-3, mode
    coarse = int((query[:, 0] > _CoarseNeededFlow.COARSE_X).sum())
    assert 0 < coarse < len(query)
    assert {k for k, _, _ in logs["none"]} == {"narrow"}
    # "both": every point fine both ways; the failing ones, and they alone, narrowly both ways
    assert max(_points(logs["both"], "fine", "forward")) == len(query)
    assert max(_points(logs["both"], "narrow", "forward")) == coarse
    assert max(_points(logs["both"], "narrow", "backward")) == coarse
    # "backward": every point's forward track narrow, its check fine; the failing ones checked again narrowly
    assert not _points(logs["backward"], "fine", "forward")
    assert max(_points(logs["backward"], "narrow", "forward")) == len(query)
    assert max(_points(logs["backward"], "fine", "backward")) == len(query)
    assert max(_points(logs["backward"], "narrow", "backward")) == coarse
    narrow_points = {mode: sum(n for k, _, n in calls if k == "narrow") for mode, calls in logs.items()}
    assert narrow_points["both"] < narrow_points["backward"] < narrow_points["none"]


@pytest.mark.parametrize("kind", ["mfst", "amfst"])
def test_lost_points_get_a_fine_look_from_every_candidate_and_only_they(kind):
    no_wide = {"wide_retry": False, "wide_recovery": False}  # the wide searches would find the points too
    query, none, truth, calls_none = _run(kind, "none", flow_type=_FineNeededFlow, **no_wide)
    _, lost, _, calls = _run(kind, "lost", flow_type=_FineNeededFlow, **no_wide)
    failing = query[:, 0] > _FineNeededFlow.COARSE_X
    assert 0 < failing.sum() < len(query)
    assert not none.visible[failing].any() and none.visible[~failing].all()
    assert lost.visible.all() and np.abs(lost.positions_xy - truth).max() < 1e-3
    assert {k for k, _, _ in calls_none} == {"narrow"}
    # every narrow search as without the look again; the fine ones carry the lost points, from each candidate
    assert max(_points(calls, "narrow", "forward")) == len(query)
    fine_forward = _points(calls, "fine", "forward")
    assert set(fine_forward) == set(_points(calls, "fine", "backward")) == {failing.sum()}
    # from every candidate that saw them: frame 0 alone at frame 1, then more (9 tracked frames)
    assert len(fine_forward) > 9
    # where some candidate passes every point, nothing is looked at again and every answer stays
    _, plain, _, _ = _run(kind, "none")
    _, kept, _, coarse_calls = _run(kind, "lost")
    assert {k for k, _, _ in coarse_calls} == {"narrow"}
    np.testing.assert_array_equal(kept.positions_xy, plain.positions_xy)


def test_the_chain_and_backends_without_the_extension_search_as_before():
    query, frames = _counter_scene(6, 160, 300, np.arange(20, 200, 20), np.arange(20, 140, 20))
    flow = _CoarseNeededFlow()
    list(pipeline.run(frames, query, make_tracker("chain", flow=flow,
                                                  config={"motion": {"model": "none"}, "fine_passes": "both"})))
    assert {k for k, _, _ in flow.calls} == {"narrow"}  # no backward check to find the points that need more

    class _Plain(_CoarseNeededFlow):
        supports_fine_search = False

    plain = _Plain()
    list(pipeline.run(frames, query, make_tracker("amfst", k=4, flow=plain,
                                                  config={"motion": {"model": "none"}, "fine_passes": "both"})))
    assert {k for k, _, _ in plain.calls} == {"narrow"}


@pytest.mark.parametrize("mode", ["backward", "both", "lost"])
def test_real_lk_fine_searches_take_their_share_and_stay_accurate(mode):
    clip = SyntheticClip(SynthConfig(seed=4, n_frames=12, width_px=320, height_px=256, n_points=150))
    frames = list(clip.frames())
    truth = clip.tracks_xy[-1]
    assert LKConfig().fine_levels == 0 and LKConfig().guess_levels == 1
    err, points = {}, {}
    for fine_passes in ("none", mode):
        with load_tool("lk_calls").LKRecorder(1, fine_levels=0) as log:
            log.frame = 0  # count every call
            tracker = make_tracker("amfst", k=4, flow=PyrLKFlow(LKConfig()), config={"fine_passes": fine_passes})
            step = [r.step for r in pipeline.run(frames, clip.query_xy, tracker)][-1]
        err[fine_passes] = np.linalg.norm(step.positions_xy - truth, axis=1)[step.visible].mean()
        points[fine_passes] = {role: sum(n for _, r, n, _ in log.calls if r == role)
                               for role in ("narrow search", "fine search")}
    assert points["none"]["fine search"] == 0 and points[mode]["fine search"] > 0
    # the motion's corners aside: half the narrow searches ("backward") or nearly all ("both") go fine;
    # "lost" searches narrowly as before and fine only for the few points no candidate passes
    share = points[mode]["narrow search"] / points["none"]["narrow search"]
    if mode == "lost":
        assert 0.95 < share < 1.05 and points[mode]["fine search"] < 0.05 * points[mode]["narrow search"]
    else:
        assert (0.45 < share < 0.6) if mode == "backward" else share < 0.2
    assert err["none"] < 0.5 and err[mode] < 0.5


def test_fine_settings_are_checked():
    from amfst_cv.tracking.config import TrackerConfig

    with pytest.raises(ValueError, match="TrackerConfig.fine_passes must be one of"):
        TrackerConfig(fine_passes=True)
    with pytest.raises(ValueError, match=r"LKConfig.fine_levels must be an int in \[0, 1\]"):
        LKConfig(fine_levels=2)
    with pytest.raises(ValueError, match=r"LKConfig.fine_levels must be an int in \[0, 3\]"):
        LKConfig(guess_levels=None, fine_levels=True)
    with pytest.raises(ValueError, match="wide and fine"):
        PyrLKFlow().track(np.zeros((8, 8), np.uint8), np.zeros((8, 8), np.uint8), np.zeros((1, 2), np.float32),
                          np.zeros((1, 2), np.float32), wide=True, fine=True)
