"""Recovery of hidden points (SPEC 4.5a): held positions follow the neighbourhood; a wide search looks for them again."""
from __future__ import annotations

import numpy as np
import pytest

from amfst_cv import pipeline
from amfst_cv.flow import make_flow
from amfst_cv.tracking import make_tracker
from scenes import occluder_clip, textured_points


@pytest.fixture(scope="module")
def bar_scene():
    frames, masks, shifts = occluder_clip(n_frames=36)
    query = textured_points(frames[0][:, :, 1], 80, seed=3)
    truth = query[None] + shifts[:, None, :]  # (T, N, 2): the scene translates rigidly
    return frames, masks, query, truth


def _run(scene, config, flow="lk"):
    frames, masks, query, _ = scene
    tracker = make_tracker("amfst", k=4, flow=flow, config=config)
    steps = [r.step for r in pipeline.run(frames, query, tracker, masks=masks)]
    return np.stack([s.positions_xy for s in steps]), np.stack([s.visible for s in steps])


def test_hidden_points_follow_their_neighbourhood_instead_of_staying_where_they_were_lost(bar_scene):
    *_, truth = bar_scene
    held_xy, held_vis = _run(bar_scene, {"hidden_follows_guess": False})
    follow_xy, follow_vis = _run(bar_scene, {"hidden_follows_guess": True})
    np.testing.assert_array_equal(held_vis, follow_vis)  # only what a hidden point reports changes
    np.testing.assert_array_equal(held_xy[follow_vis], follow_xy[follow_vis])
    hidden = ~follow_vis
    assert hidden.sum() > 50  # the bar hides points for several frames
    err_held = np.linalg.norm(held_xy - truth, axis=-1)[hidden].mean()
    err_follow = np.linalg.norm(follow_xy - truth, axis=-1)[hidden].mean()
    # the scene moves 0.67 px a frame: a held point falls behind, a carried one keeps up
    assert err_follow < 1.0 and err_follow < 0.5 * err_held


class _WideCountingFlow:
    """LK that counts the points of each wide search (the tracker asks for it with ``wide=True``)."""

    def __init__(self):
        self.inner = make_flow("lk")
        self.wide_points = 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def prepare(self, frame):
        return self.inner.prepare(frame)

    def track(self, src, dst, pts_xy, init_xy=None, **kw):
        if kw.get("wide"):
            self.wide_points += len(pts_xy)
        return self.inner.track(src, dst, pts_xy, init_xy, **kw)


def test_wide_recovery_searches_again_for_hidden_points_only(bar_scene):
    frames, masks, query, _ = bar_scene
    counts, hidden_before = {}, 0
    for on in (False, True):
        flow = _WideCountingFlow()
        tracker = make_tracker("amfst", k=4, flow=flow, config={"wide_recovery": on})
        visible = [r.step.visible for r in pipeline.run(frames, query, tracker, masks=masks)]
        counts[on] = flow.wide_points
        if on:
            # each frame: forward and back from each of at most k - 1 older candidates, hidden points only
            hidden_before = sum(int((~v).sum()) for v in visible[:-1])
    extra = counts[True] - counts[False]
    assert extra > 0
    assert extra <= 2 * 3 * hidden_before
