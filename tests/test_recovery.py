"""Recovery of hidden points (SPEC 4.5a): held positions follow the neighbourhood; a wide search looks for them again."""
from __future__ import annotations

import dataclasses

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
    # hidden_corner_px = 0: the corners left out of the global fit depend on where the hidden points are
    same = {"motion": {"hidden_corner_px": 0.0}}
    held_xy, held_vis = _run(bar_scene, {"hidden_follows_guess": False, **same})
    follow_xy, follow_vis = _run(bar_scene, {"hidden_follows_guess": True, **same})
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


class _StickyFlow:
    """Fake backend of a translating scene whose search sticks to a guess more than 4 px off (no texture there).

    The frame index is in pixel (0, 0); the scene moves ``VELOCITY_XY`` px a frame. A search that starts
    within 4 px of the true destination finds it; one that starts further stays at its start, 0.5 px
    off: a near miss the forward-backward test accepts, as LK stuck on a false minimum both ways.
    """

    VELOCITY_XY = np.array([1.0, 0.5], np.float32)
    name = "sticky"

    def prepare(self, frame):
        return int(frame[0, 0, 0])

    def track(self, src, dst, pts_xy, init_xy=None):
        truth = pts_xy + self.VELOCITY_XY * (dst - src)
        out = truth.copy()
        if init_xy is not None:
            stuck = np.linalg.norm(init_xy - truth, axis=1) > 4.0
            out[stuck] = init_xy[stuck] + np.float32(0.5)
        return out.astype(np.float32), np.ones(len(pts_xy), bool)


def _corrupted_run(config, wrong_px=15.0, at=5, n_frames=20):
    """Track 60 points, moving six visible ones ``wrong_px`` off at frame ``at`` (a wrong match)."""
    g = np.arange(20, 180, 20, dtype=np.float32)
    query = np.stack(np.meshgrid(g, np.arange(20, 100, 20, dtype=np.float32)), -1).reshape(-1, 2)
    frames = []
    for t in range(n_frames):
        f = np.zeros((120, 240, 3), np.uint8)
        f[0, 0, 0] = t
        frames.append(f)
    tracker = make_tracker("amfst", k=4, flow=_StickyFlow(),
                           config={"motion": {"model": "none"}, "coherence_px": 0.0, **config})
    tracker.init(frames[0], query)
    moved = np.arange(0, 30, 5)
    for t in range(1, n_frames):
        step = tracker.track(frames[t])
        if t == at:
            arrays = {id(a): a for a in (tracker.state.positions, tracker.memory[t].positions_xy, tracker.state.guess)}
            for arr in arrays.values():  # the state and the frame record may share one array
                arr[moved] += np.float32(wrong_px)
    truth = query + _StickyFlow.VELOCITY_XY * (n_frames - 1)
    return np.linalg.norm(step.positions_xy[moved] - truth[moved], axis=1), step.visible[moved]


def test_second_guess_finds_points_tracked_consistently_wrong():
    # without the neighbourhood's hypothesis the wrong position guides every later search, frame 0's too
    stuck, stuck_visible = _corrupted_run({"second_guess_px": 0.0})
    found, found_visible = _corrupted_run({"second_guess_px": 3.0})
    assert np.all(stuck > 10.0) and stuck_visible.all()  # wrong, and passing the forward-backward test
    assert np.all(found < 0.1) and found_visible.all()


class _LookAlikeFlow:
    """Fake backend of a translating scene with a look-alike ``OFFSET_XY`` beside a patch of it.

    The frame index is in pixel (0, 0); the scene moves ``VELOCITY_XY`` px a frame. Points of the
    patch (scene ``x < 50``) fail every track into frames 5-10 (an instrument); tracked from a frame
    before that into one after, they land on the look-alike, and the look-alike tracks back to them
    exactly: a wrong match the forward-backward test accepts.
    """

    VELOCITY_XY = np.array([1.0, 0.5], np.float32)
    OFFSET_XY = np.array([20.0, 10.0], np.float32)
    name = "look-alike"

    def __init__(self, patch_xy):
        self.patch_xy = patch_xy  # scene coordinates of the patch's points

    def prepare(self, frame):
        return int(frame[0, 0, 0])

    def _in_patch(self, scene_xy):
        d = np.linalg.norm(scene_xy[:, None] - self.patch_xy[None], axis=2)
        return d.min(axis=1) < 0.5

    def track(self, src, dst, pts_xy, init_xy=None):
        scene = pts_xy - self.VELOCITY_XY * src
        valid = np.ones(len(pts_xy), bool)
        if 5 <= dst <= 10:
            valid &= ~self._in_patch(scene)
        elif src < 5 and dst > 10:
            scene = np.where(self._in_patch(scene)[:, None], scene + self.OFFSET_XY, scene)
        elif src > 10 and dst < 5:
            scene = np.where(self._in_patch(scene - self.OFFSET_XY)[:, None], scene - self.OFFSET_XY, scene)
        return (scene + self.VELOCITY_XY * dst).astype(np.float32), valid


def _counter_scene(n_frames, height, width, xs, ys):
    """Query points on the grid ``xs`` x ``ys`` (float32 px) and frames carrying their index in pixel (0, 0),
    which the fake backends read as their features."""
    query = np.stack(np.meshgrid(np.asarray(xs, np.float32), np.asarray(ys, np.float32)), -1).reshape(-1, 2)
    frames = []
    for t in range(n_frames):
        f = np.zeros((height, width, 3), np.uint8)
        f[0, 0, 0] = t
        frames.append(f)
    return query, frames


@pytest.mark.parametrize("kind", ["mfst", "amfst"])
def test_restore_gate_keeps_a_hidden_point_off_a_look_alike(kind):
    """After the occlusion every stored frame of the patch matches the look-alike 22 px away: without the gate
    the points come back there, wrong; with it they stay hidden and report their guess, within 1 px."""
    query, frames = _counter_scene(16, 120, 240, np.arange(20, 180, 20), np.arange(20, 100, 20))
    patch = query[:, 0] < 50
    truth = query + _LookAlikeFlow.VELOCITY_XY * (len(frames) - 1)
    ends = {}
    for gate in (0.0, 15.0):
        tracker = make_tracker(kind, k=4, flow=_LookAlikeFlow(query[patch]),
                               config={"motion": {"model": "none"}, "restore_gate_px": gate})
        steps = [r.step for r in pipeline.run(frames, query, tracker)]
        assert not steps[8].visible[patch].any() and steps[8].visible[~patch].all()
        ends[gate] = steps[-1]
    err = {gate: np.linalg.norm(s.positions_xy - truth, axis=1) for gate, s in ends.items()}
    assert ends[0.0].visible[patch].all() and np.all(err[0.0][patch] > 20)  # restored onto the look-alike
    assert not ends[15.0].visible[patch].any() and np.all(err[15.0][patch] < 1.0)
    assert ends[15.0].visible[~patch].all() and np.all(err[15.0][~patch] < 1e-3)


def test_assign_from_all_lets_a_point_answer_from_the_frame_left_out_of_the_chosen_set(bar_scene):
    frames, masks, query, _ = bar_scene
    outside = {}
    for rule in ("chosen", "all"):
        tracker = make_tracker("amfst", k=3, config={"assign_from": rule})
        steps = [r.step for r in pipeline.run(frames, query, tracker, masks=masks)]
        outside[rule] = sum(int(np.sum(s.visible & ~np.isin(s.source_frame, s.reliable_frames))) for s in steps[1:])
    assert outside["chosen"] == 0  # the paper: every visible point answers from C*
    assert outside["all"] > 0


def test_a_frame_lost_to_a_wrong_reliable_global_motion_is_matched_again_without_it(bar_scene):
    """A "reliable" global motion 80 px off at frame 12 (a jolt's blur leaves the corners on an instrument):
    every guess and warp goes with it and the pass loses nearly every point; ``collapse_share`` matches the
    frame again with unmoved guesses and a wide search, and the points stay within 1 px of the truth."""
    frames, masks, query, truth = bar_scene
    wrong_at = 12

    def run(share):
        tracker = make_tracker("mfst", k=4, config={"collapse_share": share})
        estimate = tracker._estimate_motion

        def jolted(prepared, **options):
            motion = estimate(prepared, **options)
            if tracker.frame_index + 1 == wrong_at:
                assert motion.reliable
                shifted = np.array([[1.0, 0.0, 80.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ motion.matrix
                motion = dataclasses.replace(motion, matrix=shifted)
            return motion

        tracker._estimate_motion = jolted
        steps = [r.step for r in pipeline.run(frames, query, tracker, masks=masks)]
        assert [s.frame_index for s in steps if s.rematched] == ([wrong_at] if share else [])
        return np.stack([s.positions_xy for s in steps]), np.stack([s.visible for s in steps])

    lost_xy, lost_vis = run(0.0)
    kept_xy, kept_vis = run(0.25)
    mask = masks[wrong_at]
    x, y = np.rint(truth[wrong_at]).astype(int).T
    unmasked = ~mask[y.clip(0, mask.shape[0] - 1), x.clip(0, mask.shape[1] - 1)].astype(bool)
    assert lost_vis[wrong_at][unmasked].mean() < 0.5  # the wrong motion loses the frame
    assert kept_vis[wrong_at][unmasked].mean() > 0.9
    err = np.linalg.norm(kept_xy[wrong_at] - truth[wrong_at], axis=1)[kept_vis[wrong_at]]
    assert np.median(err) < 1.0


@pytest.mark.parametrize("bad", [-0.1, 1.5, True])
def test_collapse_share_is_a_share(bad):
    from amfst_cv.tracking.config import TrackerConfig

    with pytest.raises(ValueError, match=r"TrackerConfig.collapse_share must be in \[0.0, 1.0\]"):
        TrackerConfig(collapse_share=bad)


def test_restore_gate_px_is_a_distance():
    from amfst_cv.tracking.config import TrackerConfig

    with pytest.raises(ValueError, match="TrackerConfig.restore_gate_px"):
        TrackerConfig(restore_gate_px=-1.0)


def _pushed_patch_run(kind, config):
    """The answers of :class:`_LookAlikeFlow`, read as a scene whose patch was pushed ``OFFSET_XY`` while it
    was hidden (an instrument pressing on the tissue): then they are right, 22 px from where the patch's
    neighbourhood carries its guess. The forward-backward check cannot tell the two scenes apart."""
    query, frames = _counter_scene(16, 120, 240, np.arange(20, 180, 20), np.arange(20, 100, 20))
    patch = query[:, 0] < 50
    truth = query + _LookAlikeFlow.VELOCITY_XY * (len(frames) - 1)
    truth[patch] += _LookAlikeFlow.OFFSET_XY
    tracker = make_tracker(kind, k=4, flow=_LookAlikeFlow(query[patch]),
                           config={"motion": {"model": "none"}, "restore_gate_px": 15.0, **config})
    end = [r.step for r in pipeline.run(frames, query, tracker)][-1]
    return end, np.linalg.norm(end.positions_xy - truth, axis=1), patch


def test_restore_agreement_lets_a_pushed_patch_back_where_two_stored_frames_find_it():
    """A-MFST4 keeps frames in which the patch was visible (pins); both find it 22 px from its guess. The gate
    alone keeps it hidden; with agreement it is restored where it is."""
    gated, gated_err, patch = _pushed_patch_run("amfst", {"restore_agree_px": 0.0})
    agreed, agreed_err, _ = _pushed_patch_run("amfst", {"restore_agree_px": 2.0})
    assert not gated.visible[patch].any() and np.all(gated_err[patch] > 20)
    assert agreed.visible[patch].all() and np.all(agreed_err[patch] < 1e-3)
    assert agreed.visible[~patch].all() and np.all(agreed_err[~patch] < 1e-3)


def test_restore_agreement_needs_a_second_frame_that_saw_the_point():
    """MFST4's candidates at t = 15 are 0, 14, 13 and 11: frame 0 alone saw the patch, so nothing agrees."""
    end, err, patch = _pushed_patch_run("mfst", {"restore_agree_px": 2.0})
    assert not end.visible[patch].any() and np.all(err[patch] > 20)


class _StuckPointFlow:
    """Fake backend of a translating scene where whatever is tracked from ``STUCK_XY`` stays there (a weakly
    textured point locked onto shading that does not move with the tissue): forward-backward consistent,
    1.1 px a frame off the tissue's motion, under the coherence check's 3 px."""

    VELOCITY_XY = np.array([1.0, 0.5], np.float32)
    STUCK_XY = np.array([100.0, 60.0], np.float32)
    name = "stuck-point"

    def prepare(self, frame):
        return int(frame[0, 0, 0])

    def track(self, src, dst, pts_xy, init_xy=None):
        moved = pts_xy + self.VELOCITY_XY * (dst - src)
        stuck = np.linalg.norm(pts_xy - self.STUCK_XY, axis=1) < 0.5
        return np.where(stuck[:, None], pts_xy, moved).astype(np.float32), np.ones(len(pts_xy), bool)


@pytest.mark.parametrize("kind", ["mfst", "amfst"])
def test_drift_gate_hides_a_point_that_drifts_off_its_neighbourhood(kind):
    """The stuck point drifts 1.1 px a frame from the tissue around it; after 23 frames it is 26 px off and
    still visible without the gate; with it (15 px) it is hidden and reports the guess its neighbours carry."""
    query, frames = _counter_scene(24, 160, 280, np.arange(20, 200, 20), np.arange(20, 120, 20))
    stuck = np.linalg.norm(query - _StuckPointFlow.STUCK_XY, axis=1) < 0.5
    assert stuck.sum() == 1
    truth = query + _StuckPointFlow.VELOCITY_XY * (len(frames) - 1)
    ends = {}
    for gate in (0.0, 15.0):
        tracker = make_tracker(kind, k=4, flow=_StuckPointFlow(),
                               config={"motion": {"model": "none"}, "drift_gate_px": gate})
        ends[gate] = [r.step for r in pipeline.run(frames, query, tracker)][-1]
    err = {gate: np.linalg.norm(s.positions_xy - truth, axis=1) for gate, s in ends.items()}
    assert ends[0.0].visible[stuck].all() and err[0.0][stuck][0] > 25
    assert not ends[15.0].visible[stuck].any() and err[15.0][stuck][0] < 1.0
    assert ends[15.0].visible[~stuck].all() and np.all(err[15.0][~stuck] < 1e-3)


class _DraggedAfterRestoreFlow:
    """Fake backend of a translating scene with two points on an instrument's edge. From frame ``RESTORE`` on,
    whatever is tracked from where the edge holds them follows the edge, 1.5 px a frame against the tissue and
    forward-backward consistent. ``FRESH_XY`` is hidden before that (its tracks into or out of ``HIDDEN`` fail),
    restored at ``RESTORE`` from the older frames, which no longer match it after (tracks across ``RESTORE``
    fail); ``OLD_XY`` is never hidden."""

    VELOCITY_XY = np.array([1.0, 0.5], np.float32)
    DRAG_XY = np.array([-1.5, 0.0], np.float32)
    FRESH_XY = np.array([60.0, 60.0], np.float32)
    OLD_XY = np.array([220.0, 60.0], np.float32)
    HIDDEN, RESTORE = range(4, 8), 8
    name = "dragged-after-restore"

    @classmethod
    def tracked_xy(cls, query_xy, t):
        """Where the edge holds a point of query ``query_xy`` at frame ``t``."""
        return query_xy + cls.VELOCITY_XY * t + cls.DRAG_XY * max(0, t - cls.RESTORE)

    def prepare(self, frame):
        return int(frame[0, 0, 0])

    def track(self, src, dst, pts_xy, init_xy=None):
        out = (pts_xy + self.VELOCITY_XY * (dst - src)).astype(np.float32)
        valid = np.ones(len(pts_xy), bool)
        for query_xy in (self.FRESH_XY, self.OLD_XY):
            on = np.linalg.norm(pts_xy - self.tracked_xy(query_xy, src), axis=1) < 0.5
            out[on] = self.tracked_xy(query_xy, dst)
            if query_xy is self.FRESH_XY:
                across = min(src, dst) < self.RESTORE < max(src, dst)
                if src in self.HIDDEN or dst in self.HIDDEN or across:
                    valid[on] = False
        return out, valid


@pytest.mark.parametrize("kind", ["mfst", "amfst"])
def test_fresh_drift_gate_hides_a_restored_point_an_instrument_drags_off(kind):
    """Restored at frame 8, the fresh point is dragged 1.5 px a frame: 22.5 px off at the end, under the drift
    gate's 25 px, so visible without the fresh gate; with it (8 px) it is hidden and reports the guess its
    neighbours carry. The point dragged the same way that was never hidden stays visible either way."""
    flow = _DraggedAfterRestoreFlow
    query, frames = _counter_scene(24, 160, 300, np.arange(20, 280, 20), np.arange(20, 140, 20))
    fresh = np.linalg.norm(query - flow.FRESH_XY, axis=1) < 0.5
    old = np.linalg.norm(query - flow.OLD_XY, axis=1) < 0.5
    assert fresh.sum() == 1 and old.sum() == 1
    truth = query + flow.VELOCITY_XY * (len(frames) - 1)
    ends = {}
    for gate in (0.0, 8.0):
        tracker = make_tracker(kind, k=4, flow=flow(), config={"motion": {"model": "none"}, "fresh_drift_gate_px": gate})
        steps = [r.step for r in pipeline.run(frames, query, tracker)]
        assert not steps[6].visible[fresh].any() and steps[flow.RESTORE].visible[fresh].all()
        ends[gate] = steps[-1]
    err = {gate: np.linalg.norm(s.positions_xy - truth, axis=1) for gate, s in ends.items()}
    assert ends[0.0].visible[fresh].all() and err[0.0][fresh][0] > 20
    assert not ends[8.0].visible[fresh].any() and err[8.0][fresh][0] < 1.0
    for gate in (0.0, 8.0):
        assert ends[gate].visible[old].all() and err[gate][old][0] > 20
        others = ~fresh & ~old
        assert ends[gate].visible[others].all() and np.all(err[gate][others] < 1e-3)


def test_fresh_drift_gate_settings_are_checked():
    from amfst_cv.tracking.config import TrackerConfig

    with pytest.raises(ValueError, match="TrackerConfig.fresh_drift_gate_px"):
        TrackerConfig(fresh_drift_gate_px=-1.0)
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="TrackerConfig.fresh_frames must be an int >= 1"):
            TrackerConfig(fresh_frames=bad)


def test_drift_gate_px_is_a_distance():
    from amfst_cv.tracking.config import TrackerConfig

    with pytest.raises(ValueError, match="TrackerConfig.drift_gate_px"):
        TrackerConfig(drift_gate_px=-1.0)
