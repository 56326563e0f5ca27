"""Tracker logic driven by a fake flow backend with scripted motion and occluder, then by LK on a real texture."""
import cv2 as cv
import numpy as np
import pytest

from amfst_cv.pipeline import track_video
from amfst_cv.tracking import make_tracker, parse_tracker_spec, tracker_from_spec
from scenes import occluder_clip, textured_points

H, W = 120, 200
VELOCITY = np.array([1.0, 0.5], np.float32)


class ScriptedFlow:
    """Fake backend: the frame index is written in pixel (0, 0); motion is ``VELOCITY`` px/frame.

    A forward track whose true destination lies in the occluder band ``x in [x0(t), x0(t)+30)``
    is dragged 25 px to the right (as LK latching onto an instrument), so its backward
    track misses the start by 25 px.
    """

    name = "scripted"

    def __init__(self, band_frames=range(10, 20), drag_px=25.0):
        self.band_frames = set(band_frames)
        self.drag_px = drag_px
        self.calls = 0

    @staticmethod
    def band_x0(t):
        return 40 + 6 * (t - 10)

    def prepare(self, frame):
        return int(frame[0, 0, 0])

    def track(self, src, dst, pts_xy, init_xy=None):
        self.calls += 1
        out = pts_xy + VELOCITY * (dst - src)
        if dst in self.band_frames and dst > src:
            x0 = self.band_x0(dst)
            hit = (out[:, 0] >= x0) & (out[:, 0] < x0 + 30)
            out = out.copy()
            out[hit, 0] += self.drag_px
        valid = (out[:, 0] >= 0) & (out[:, 0] <= W - 1) & (out[:, 1] >= 0) & (out[:, 1] <= H - 1)
        return out.astype(np.float32), valid


def frame(t):
    f = np.zeros((H, W, 3), np.uint8)
    f[0, 0, 0] = t
    return f


def band_mask(t):
    m = np.zeros((H, W), bool)
    if t in range(10, 20):
        x0 = ScriptedFlow.band_x0(t)
        m[:, max(0, x0):x0 + 30] = True
    return m


QUERY = np.array([[20, 30], [45, 40], [60, 60], [80, 50], [100, 70], [30, 90]], np.float32)


def truth(t):
    return QUERY + VELOCITY * t


def run(tracker, n=40, masks=False):
    steps = [tracker.init(frame(0), QUERY)]
    for t in range(1, n):
        steps.append(tracker.track(frame(t), mask=band_mask(t) if masks else None))
    return steps


@pytest.mark.parametrize("spec", ["chain", "chain+fb", "mfst4", "mfst7", "amfst2", "amfst4", "amfst8"])
def test_exact_motion_without_occluder(spec):
    tracker = tracker_from_spec(spec, flow=ScriptedFlow(band_frames=()))
    steps = run(tracker, 30)
    for t, step in enumerate(steps):
        np.testing.assert_allclose(step.positions_xy, truth(t), atol=1e-4)
        assert step.visible.all()
    if spec.startswith(("mfst", "amfst")):
        assert (steps[-1].source_frame == 0).all()  # ties favour the query frame


def test_chain_is_dragged_but_amfst_recovers():
    chain = run(make_tracker("chain", flow=ScriptedFlow()))
    amfst = run(make_tracker("amfst", k=4, flow=ScriptedFlow()))
    end_chain = np.linalg.norm(chain[-1].positions_xy - truth(39), axis=1)
    end_amfst = np.linalg.norm(amfst[-1].positions_xy - truth(39), axis=1)
    assert end_chain.max() >= 24.0  # dragged points never come back
    assert end_amfst.max() < 1e-3
    assert amfst[-1].visible.all()
    # while covered, A-MFST flags the points occluded and holds them
    covered = [s for s in amfst[10:20] if (~s.visible).any()]
    assert len(covered) >= 5
    for s in covered:
        occ = ~s.visible
        assert (s.source_frame[occ] == -1).all()
        assert np.isinf(s.epe_px[occ]).all() or (s.epe_px[occ] > 2.0).all()


def test_occluded_flags_match_band():
    steps = run(make_tracker("mfst", k=4, flow=ScriptedFlow()))
    for t in range(10, 20):
        dest = truth(t)
        x0 = ScriptedFlow.band_x0(t)
        in_band = (dest[:, 0] >= x0) & (dest[:, 0] < x0 + 30)
        # a point in the band is occluded; one outside is visible unless it is still held
        assert (~steps[t].visible[in_band]).all()


def test_mask_excludes_candidates():
    """With masks, points are occluded by the mask even when the flow is not dragged."""
    flow = ScriptedFlow(drag_px=0.0)
    no_mask = run(make_tracker("amfst", k=4, flow=flow))
    with_mask = run(make_tracker("amfst", k=4, flow=ScriptedFlow(drag_px=0.0)), masks=True)
    assert all(s.visible.all() for s in no_mask)
    t = 12
    dest = truth(t)
    in_mask = band_mask(t)[np.rint(dest[:, 1]).astype(int), np.rint(dest[:, 0]).astype(int)]
    assert in_mask.any()
    np.testing.assert_array_equal(~with_mask[t].visible, in_mask)
    assert with_mask[t].mask_matrix is not None and with_mask[t].mask_matrix.shape == (len(with_mask[t].candidate_frames), len(QUERY))
    np.testing.assert_allclose(with_mask[-1].positions_xy, truth(39), atol=1e-4)


def test_memory_holds_k_frames_and_33_for_mfst7():
    for k in (3, 4, 7):
        steps = run(make_tracker("amfst", k=k, flow=ScriptedFlow(band_frames=())), 45)
        assert len(steps[-1].memory_frames) == k
        assert len(steps[-1].reliable_frames) == k - 1
    steps = run(make_tracker("mfst", k=7, flow=ScriptedFlow(band_frames=())), 45)
    assert len(steps[-1].memory_frames) == 33 and 0 in steps[-1].memory_frames
    steps = run(make_tracker("chain", flow=ScriptedFlow(band_frames=())), 10)
    assert steps[-1].memory_frames == (9,)


def test_features_prepared_once_per_frame():
    flow = ScriptedFlow(band_frames=())
    prepared = []
    original = flow.prepare
    flow.prepare = lambda f: prepared.append(1) or original(f)
    steps = run(make_tracker("amfst", k=4, flow=flow), 20)
    assert len(prepared) == 20
    assert all(s.prepare_calls == 1 for s in steps)  # counted by the tracker as prepare runs
    assert steps[-1].flow_calls == 2 * len(steps[-1].candidate_frames)


class AgingFlow(ScriptedFlow):
    """ScriptedFlow whose forward-backward error grows with the frame gap, plus per-pair noise.

    Each direction adds ``0.02 px`` per frame of gap and up to ``0.15 px`` of noise drawn per
    (frame pair, point): every back-check still passes ``tau_px = 1`` for gaps below 15 frames, a
    recent frame usually scores better than an old one (as appearance change makes it on real
    clips), and which recent frame is best differs between points.
    """

    def track(self, src, dst, pts_xy, init_xy=None):
        out, valid = super().track(src, dst, pts_xy, init_xy)
        noise = np.random.default_rng(1000 * int(src) + int(dst)).uniform(0.0, 0.15, len(out))
        out = out.copy()
        out[:, 1] += 0.02 * abs(dst - src) + noise
        return out, valid


def test_anchor_keeps_frame_zero_paper_may_drop_it():
    anchored = run(make_tracker("amfst", k=3, flow=AgingFlow(band_frames=())), 15)
    assert all(0 in s.reliable_frames for s in anchored)
    paper = run(make_tracker("amfst", k=3, flow=AgingFlow(band_frames=()), variant="paper"), 15)
    # the literal rule follows the objective: frame 0, the worst candidate, leaves R
    assert any(0 not in s.reliable_frames for s in paper[3:])
    assert all(0 not in s.reliable_frames for s in paper[-5:])


def _last_visible_frames(steps, t):
    """Frame of each point's last visible position before t (-1 when never visible)."""
    last = np.full(len(QUERY), -1)
    for s in steps[:t]:
        last[s.visible] = s.frame_index
    return last


def test_pins_keep_last_visible_frame():
    """While a point is hidden, the frame of its last visible position stays in R (pins on, not off)."""
    def pinned_everywhere(pins):
        flow = AgingFlow(band_frames=range(10, 20))
        steps = run(make_tracker("amfst", k=4, flow=flow, config={"pins": pins, "anchor": False,
                                                                  "pin_spacing": "log"}), 25)
        held = []
        for t in range(11, 20):
            s = steps[t]
            hidden = np.flatnonzero(~s.visible)
            if hidden.size:
                last = _last_visible_frames(steps, t)[hidden]
                held.append(set(int(f) for f in last) <= set(s.reliable_frames))
        return held

    with_pins, without = pinned_everywhere(True), pinned_everywhere(False)
    assert with_pins and all(with_pins)
    assert not all(without)  # the recent frames crowd it out


def test_max_pins_caps_the_slots_pins_hold():
    """``max_pins = 0`` frees every slot for the objective (the frame sets of ``pins`` off); 1 keeps one pin."""
    def reliable_sets(**config):
        flow = AgingFlow(band_frames=range(10, 20))
        steps = run(make_tracker("amfst", k=4, flow=flow, config={"anchor": False, **config}), 25)
        return [s.reliable_frames for s in steps[1:]]

    unpinned, capped = reliable_sets(pins=False), reliable_sets(max_pins=0)
    assert capped == unpinned
    assert reliable_sets() != unpinned  # the cap, not the scene, makes them equal

    def held(max_pins):
        """Per frame with hidden points: how many of their last visible frames R holds, and how many there are."""
        flow = AgingFlow(band_frames=range(10, 20))
        steps = run(make_tracker("amfst", k=4, flow=flow, config={"anchor": False, "max_pins": max_pins}), 25)
        counts = []
        for t in range(11, 20):
            hidden = np.flatnonzero(~steps[t].visible)
            if hidden.size:
                last = set(int(f) for f in _last_visible_frames(steps, t)[hidden])
                counts.append((len(last & set(steps[t].reliable_frames)), len(last)))
        return counts

    every, one = held(None), held(1)
    assert every and all(n == total for n, total in every)
    assert one and all(n >= 1 for n, _ in one) and any(n < total for n, total in one)


@pytest.mark.parametrize("bad", [-1, 1.5, True, "2"])
def test_max_pins_must_be_a_count(bad):
    with pytest.raises(ValueError, match="TrackerConfig.max_pins must be None or an int >= 0"):
        make_tracker("amfst", k=4, config={"max_pins": bad})


def test_concurrent_equals_sequential():
    a = run(make_tracker("amfst", k=5, flow=ScriptedFlow()))
    b = run(make_tracker("amfst", k=5, flow=ScriptedFlow(), config={"workers": 2}))
    for sa, sb in zip(a, b):
        np.testing.assert_array_equal(sa.positions_xy, sb.positions_xy)
        np.testing.assert_array_equal(sa.visible, sb.visible)
        np.testing.assert_array_equal(sa.epe_matrix, sb.epe_matrix)


def test_chained_score_is_mft_uncertainty_chaining():
    """score = sqrt(sigma_f^2 + E^2) with sigma_f the score each point chose at frame f (0 at the query)."""
    steps = run(make_tracker("amfst", k=4, flow=AgingFlow(), config={"score": "chained"}), 25)
    sigma = {0: np.zeros(len(QUERY))}
    checked = 0
    for s in steps[1:]:
        rows = [sigma[int(f)] for f in s.candidate_frames]
        expected = np.sqrt(np.square(np.stack(rows)) + np.square(s.epe_matrix.astype(np.float64)))
        finite = np.isfinite(expected)
        np.testing.assert_allclose(s.score_matrix[finite], expected[finite], rtol=1e-5)
        checked += int((np.stack(rows)[finite] > 0).sum())
        chosen = np.array([list(s.candidate_frames).index(f) if f >= 0 else 0 for f in s.source_frame])
        sigma[s.frame_index] = np.where(s.visible, s.score_matrix[chosen, np.arange(len(QUERY))], np.inf)
    assert checked > 0  # the chained part was exercised (sigma_f > 0)
    epe = run(make_tracker("amfst", k=4, flow=AgingFlow(), config={"score": "epe"}), 10)
    np.testing.assert_array_equal(epe[-1].score_matrix, epe[-1].epe_matrix)


@pytest.mark.parametrize("bad,match", [
    (np.zeros((0, 2)), "empty"),
    (np.array([[np.nan, 3.0]]), "non-finite"),
    (np.array([[10.0, 500.0]]), "outside"),
    (np.zeros((3, 3)), r"shape \(N, 2\)"),
])
def test_bad_query_points(bad, match):
    with pytest.raises(ValueError, match=match):
        make_tracker("amfst", k=4, flow=ScriptedFlow()).init(frame(0), bad)


def test_bad_frames_and_k():
    tr = make_tracker("mfst", k=4, flow=ScriptedFlow())
    with pytest.raises(RuntimeError, match="init"):
        tr.track(frame(1))
    tr.init(frame(0), QUERY)
    with pytest.raises(ValueError, match="shape"):
        tr.track(np.zeros((H + 2, W, 3), np.uint8))
    with pytest.raises(ValueError, match="dtype"):
        tr.track(np.zeros((H, W, 3), np.float32))
    with pytest.raises(ValueError, match="mask must have shape"):
        tr.track(frame(1), mask=np.zeros((5, 5), bool))
    for name, k in (("mfst", 8), ("amfst", 1), ("amfst", 9), ("chain", 2)):
        with pytest.raises(ValueError, match="k for"):
            make_tracker(name, k=k)
    with pytest.raises(ValueError, match="unknown tracker"):
        make_tracker("kalman")
    with pytest.raises(ValueError, match="unknown key"):
        make_tracker("amfst", config={"tau": 3})
    with pytest.raises(ValueError, match="unknown variant"):
        make_tracker("amfst", variant="fancy")


def test_parse_tracker_spec():
    assert parse_tracker_spec("mfst7") == ("mfst", 7, {})
    assert parse_tracker_spec("amfst4:paper") == ("amfst", 4, {"variant": "paper"})
    for bad in ("mfst9", "amfst", "chain3", "foo", "mfst4+fb"):
        with pytest.raises(ValueError):
            parse_tracker_spec(bad)


def test_lk_occluder_chain_loses_amfst_recovers():
    """LK on the real texture with a textured bar sweeping over: the bar drags chain points;
    A-MFST4 flags them while covered and recovers them after (end error < 1 px)."""
    frames, masks, shift = occluder_clip()
    grey = frames[0][..., 1]
    query = textured_points(grey, 150)
    true_end = query + shift[-1]
    covered = np.zeros(len(query), bool)
    for t, m in enumerate(masks):
        p = np.rint(query + shift[t]).astype(int)
        covered |= m[p[:, 1], p[:, 0]]
    assert covered.mean() > 0.3
    results = {}
    for spec, flow_config in (("chain", None), ("chain-plain", {"max_residual": None}), ("amfst4", None)):
        tracks = track_video(frames, query, tracker_from_spec(spec.split("-")[0], flow_config=flow_config))
        results[spec] = (tracks, np.linalg.norm(tracks.positions_xy[-1] - true_end, axis=1))
    chain_err = results["chain"][1]
    amfst_tracks, amfst_err = results["amfst4"]
    # plain frame-to-frame LK is dragged by the bar; with LK's residual check it holds points
    # when the bar arrives and resumes from a stale position (measured medians 32.8 and 2.8 px)
    assert np.median(results["chain-plain"][1][covered]) > 10.0
    assert np.median(chain_err[covered]) > 1.0
    assert np.median(chain_err[covered]) > 20 * np.median(amfst_err[covered])
    assert np.median(amfst_err[covered]) < 1.0
    assert np.mean(amfst_err[covered] < 2.0) > 0.85
    assert amfst_tracks.visible[-1][covered].mean() > 0.85
    # while the bar fully covers a point's matching window (>= 12 px inside the bar), A-MFST
    # marks it occluded; chain keeps most such points "visible" (on the bar)
    deep_amfst, deep_chain = [], []
    chain_tracks = results["chain-plain"][0]
    for t in range(10, 30):
        p = np.rint(query + shift[t]).astype(int)
        inside = cv.distanceTransform(masks[t].astype(np.uint8), cv.DIST_L2, 5)[p[:, 1], p[:, 0]] >= 12
        deep_amfst.extend(~amfst_tracks.visible[t][inside])
        deep_chain.extend(~chain_tracks.visible[t][inside])
    assert len(deep_amfst) > 100
    assert np.mean(deep_amfst) > 0.8  # measured 0.88
    assert np.mean(deep_chain) < 0.6  # measured 0.48


def test_lk_occluder_with_mask_flags_every_covered_point():
    frames, masks, shift = occluder_clip()
    query = textured_points(frames[0][..., 1], 150)
    tracks = track_video(frames, query, tracker_from_spec("amfst4"), masks=masks)
    for t in range(1, len(frames)):
        p = np.rint(query + shift[t]).astype(int)
        # a point whose true position is under the mask (by more than a pixel: at the edge a correct
        # prediction rounds either way) is occluded, its predictions land in the mask
        inner = cv.erode(masks[t].astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        under = inner[p[:, 1], p[:, 0]]
        if under.any():
            assert (~tracks.visible[t][under]).mean() > 0.95
        # and no visible point is placed in the mask
        at = np.rint(tracks.positions_xy[t]).astype(int)
        assert not masks[t][at[:, 1], at[:, 0]][tracks.visible[t]].any()
    end_err = np.linalg.norm(tracks.positions_xy[-1] - (query + shift[-1]), axis=1)
    assert np.mean(end_err < 2.0) > 0.95


class ConsistentDragFlow(ScriptedFlow):
    """An instrument that drags points *consistently*: the backward track undoes the drag, so E = 0."""

    def track(self, src, dst, pts_xy, init_xy=None):
        if dst < src and src in self.band_frames:
            out = pts_xy + VELOCITY * (dst - src)
            x0 = self.band_x0(src)
            undragged = pts_xy[:, 0] - self.drag_px
            hit = (undragged >= x0) & (undragged < x0 + 30)
            out = out.copy()
            out[hit, 0] -= self.drag_px
            self.calls += 1
            return out.astype(np.float32), np.ones(len(out), bool)
        return super().track(src, dst, pts_xy, init_xy)


def test_coherence_check_flags_consistently_dragged_points():
    """Forward-backward passes a drag the backward track undoes; the motion-coherence check catches it."""
    gx, gy = np.meshgrid(np.arange(10, 150, 14.0), np.arange(10, 100, 15.0))
    query = np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float32)

    def steps(config):
        tracker = make_tracker("amfst", k=4, flow=ConsistentDragFlow(), config=config)
        out = [tracker.init(frame(0), query)]
        out += [tracker.track(frame(t)) for t in range(1, 20)]
        return out

    default, off = steps(None), steps({"coherence_px": 0.0})
    flagged = 0
    for t in range(10, 20):
        def in_band(frame_index):
            x = query[:, 0] + VELOCITY[0] * frame_index
            x0 = ScriptedFlow.band_x0(frame_index)
            return (frame_index in range(10, 20)) & (x >= x0) & (x < x0 + 30)

        dest = query + VELOCITY * t
        # points the band reaches at t (the check compares motion between t-1 and t)
        entering = in_band(t) & ~in_band(t - 1) & default[t - 1].visible & off[t - 1].visible
        if not entering.any():
            continue
        flagged += int(entering.sum())
        assert (~default[t].visible[entering]).all()
        assert off[t].visible[entering].all()
        np.testing.assert_allclose(np.linalg.norm(off[t].positions_xy[entering] - dest[entering], axis=1), 25.0,
                                   atol=1e-3)
    assert flagged >= 10
