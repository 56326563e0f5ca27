"""Global motion before the guided calls, candidate warping, and the linear-cost local motion field."""
from pathlib import Path

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.flow.lk import PyrLKFlow
from amfst_cv.tracking import tracker_from_spec
from amfst_cv.tracking.motion import (CornerTracks, GlobalMotionConfig, apply_motion, estimate_global_motion,
                                      fit_global_motion, fit_query_map, motion_image, perspective_bend_px,
                                      predict_points, tissue_corners, track_corners, warp_distortion)
from amfst_cv.tracking.propagation import departs_from_affine, departs_from_local_motion, residual_field

from scenes import texture, textured_points, warp_affine

SIZE_WH = (320, 256)


def _base():
    return texture(0.5)


def _shifted_clip(step_xy, n_frames):
    """Frames of the texture under a translation growing by ``step_xy`` per frame; (frames, matrices)."""
    img = _base()
    frames, mats = [], []
    for t in range(n_frames):
        m = np.array([[1.0, 0.0, -200 + step_xy[0] * t], [0.0, 1.0, -120 + step_xy[1] * t]])
        frames.append(warp_affine(img, m, SIZE_WH))
        mats.append(m)
    return frames, mats


def test_global_motion_recovers_a_large_translation_within_0_3_px():
    frames, mats = _shifted_clip((27.0, -11.0), 2)
    cfg = GlobalMotionConfig()
    est = estimate_global_motion(motion_image(frames[0], cfg), motion_image(frames[1], cfg), cfg)
    assert est.reliable and est.inliers >= cfg.min_inliers
    pts = np.array([[50.0, 60.0], [160.0, 128.0], [280.0, 200.0]], np.float32)
    err = np.linalg.norm(apply_motion(est.matrix, pts) - (pts + np.float32([27.0, -11.0])), axis=1)
    assert err.max() < 0.3


def test_global_motion_on_a_flat_frame_is_unreliable_identity():
    flat = np.full((256, 320, 3), 120, np.uint8)
    cfg = GlobalMotionConfig()
    est = estimate_global_motion(motion_image(flat, cfg), motion_image(flat, cfg), cfg)
    assert not est.reliable
    np.testing.assert_array_equal(est.matrix, np.eye(3))


def _run(frames, query, config=None):
    tracker = tracker_from_spec("amfst4", config=config)
    tracker.init(frames[0], query)
    for frame in frames[1:]:
        step = tracker.track(frame)
    return step


def test_tracker_follows_25_px_per_frame_only_with_global_motion():
    """A 1-level guided search cannot reach 25 px; the global estimate moves the guess there (mean EPE < 0.5 px)."""
    frames, mats = _shifted_clip((25.0, 9.0), 6)
    grey0 = cv.cvtColor(frames[0], cv.COLOR_BGR2GRAY)
    query = textured_points(grey0, 60, margin_px=100)
    truth = query + np.float32([25.0 * 5, 9.0 * 5])
    inside = (truth[:, 0] < SIZE_WH[0] - 10) & (truth[:, 1] < SIZE_WH[1] - 10)
    on = _run(frames, query)
    off = _run(frames, query, {"motion": {"model": "none"}})
    err_on = np.linalg.norm(on.positions_xy - truth, axis=1)[inside & on.visible]
    assert on.visible[inside].mean() > 0.9 and err_on.mean() < 0.5
    err_off = np.linalg.norm(off.positions_xy - truth, axis=1)
    assert (off.visible & (err_off < 1.0))[inside].mean() < 0.5


def test_wide_search_reaches_what_the_narrow_guided_search_cannot():
    frames, _ = _shifted_clip((30.0, 0.0), 2)
    flow = PyrLKFlow()
    a, b = flow.prepare(frames[0]), flow.prepare(frames[1])
    grey0 = cv.cvtColor(frames[0], cv.COLOR_BGR2GRAY)
    pts = textured_points(grey0, 40, margin_px=60)
    pts = pts[pts[:, 0] < SIZE_WH[0] - 50]
    truth = pts + np.float32([30.0, 0.0])
    narrow, _ = flow.track(a, b, pts, init_xy=pts)
    wide, valid = flow.track(a, b, pts, init_xy=pts, wide=True)
    assert np.median(np.linalg.norm(wide - truth, axis=1)[valid]) < 0.3
    assert np.median(np.linalg.norm(narrow - truth, axis=1)) > 5.0


def _zoom_clip(n_frames, zoom_end):
    img = _base()
    c_img = np.array([SIZE_WH[0] / 2, SIZE_WH[1] / 2])
    c_tex = np.array([330.0, 260.0])
    frames, mats = [], []
    for t in range(n_frames):
        s = 1.0 + (zoom_end - 1.0) * t / (n_frames - 1)
        m = np.hstack([s * np.eye(2), (c_img - s * c_tex)[:, None]])
        frames.append(warp_affine(img, m, SIZE_WH))
        mats.append(m)
    return frames, mats


def test_anchor_warp_keeps_frame_0_usable_under_a_45_percent_zoom():
    """Without warping, square windows of frame 0 and of a 1.45x zoomed frame hold different tissue."""
    frames, mats = _zoom_clip(12, 1.45)
    grey0 = cv.cvtColor(frames[0], cv.COLOR_BGR2GRAY)
    query = textured_points(grey0, 80, margin_px=90)
    rows = {}
    for warp in (True, False):
        tracker = tracker_from_spec("amfst4", config={"anchor_warp": warp})
        tracker.init(frames[0], query)
        for frame in frames[1:]:
            step = tracker.track(frame)
        row0 = list(step.candidate_frames).index(0)
        rows[warp] = step.epe_matrix[row0]
    assert warp_distortion(np.vstack([mats[-1], [0, 0, 1]]) @ np.linalg.inv(np.vstack([mats[0], [0, 0, 1]])),
                           (256, 320)) > 0.4
    assert np.mean(rows[True] <= 1.0) > 0.8
    assert np.mean(rows[True] <= 1.0) > np.mean(rows[False] <= 1.0) + 0.3


def test_residual_field_reproduces_a_constant_field_and_fades_far_away():
    rng = np.random.default_rng(0)
    src = rng.uniform(0, 200, (500, 2)).astype(np.float32)
    res = np.tile(np.float32([[1.5, -2.0]]), (500, 1))
    q = np.float32([[100, 100], [50, 150], [900, 900]])
    field, density = residual_field(src, res, q, shape_hw=(1000, 1000), sigma_px=20.0)
    np.testing.assert_allclose(field[:2], [[1.5, -2.0], [1.5, -2.0]], atol=1e-3)
    assert density[0] > 5 and density[2] < 1e-3
    np.testing.assert_allclose(field[2], [0.0, 0.0], atol=1e-6)


def test_local_coherence_accepts_parallax_but_flags_a_drag():
    """Motion that varies smoothly across the view (parallax) is not a drag; a cluster moving alone is."""
    rng = np.random.default_rng(1)
    prev = rng.uniform(20, 620, (800, 2)).astype(np.float32)
    curr = prev + np.float32([4.0, 1.0])
    curr[:, 0] += 6.0 * np.sin(2 * np.pi * prev[:, 1] / 512.0)  # depth-dependent (non-affine) parallax, +-6 px
    dragged = np.linalg.norm(prev - np.float32([300, 250]), axis=1) < 30
    curr[dragged] += np.float32([6.0, 0.0])
    affine = cv.estimateAffine2D(prev, curr, method=cv.RANSAC, ransacReprojThreshold=3.0)[0]
    local = departs_from_local_motion(prev, curr, affine, shape_hw=(512, 640), coherence_px=3.0, sigma_px=40.0,
                                      relative=0.5)
    assert local[dragged].mean() > 0.8
    assert local[~dragged].mean() < 0.02
    flat = departs_from_affine(prev, curr, affine, coherence_px=2.0)
    assert flat[~dragged].mean() > 0.1  # the global test alone takes parallax for drags


def test_predict_points_adds_the_corners_local_motion():
    frames, _ = _shifted_clip((10.0, 0.0), 2)
    cfg = GlobalMotionConfig()
    est = estimate_global_motion(motion_image(frames[0], cfg), motion_image(frames[1], cfg), cfg)
    fake = est.__class__(est.matrix, True, est.inliers, est.tracked, est.corners_xy,
                         np.where(est.corners_xy[:, :1] < 160, np.float32([[3.0, 0.0]]), np.float32([[0.0, 0.0]])))
    p = np.float32([[40.0, 128.0], [300.0, 128.0]])
    moved = predict_points(fake, p, shape_hw=(256, 320), local_sigma_px=20.0)
    base = apply_motion(est.matrix, p)
    assert moved[0, 0] - base[0, 0] == pytest.approx(3.0, abs=0.3)
    assert abs(moved[1, 0] - base[1, 0]) < 0.3
    np.testing.assert_allclose(predict_points(fake, p, shape_hw=(256, 320), local_sigma_px=0.0), base)


def test_motion_config_rejects_bad_values():
    with pytest.raises(ValueError, match="model"):
        GlobalMotionConfig(model="similarity")
    with pytest.raises(ValueError, match="unknown key"):
        GlobalMotionConfig.from_dict({"levls": 3})
    with pytest.raises(ValueError, match="max_scale_change"):
        GlobalMotionConfig(max_scale_change=0.9)
    with pytest.raises(ValueError, match="max_bend_fraction"):
        GlobalMotionConfig(max_bend_fraction=-0.1)


def _projective(g):
    """``x -> x / (1 + g x + (2/3) g y)``: a homography with only a projective part."""
    return np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-g, -g * 2 / 3, 1.0]])


def test_perspective_bend_is_zero_for_an_affine_map_and_grows_with_the_projective_part():
    centre = np.array([192.0, 192.0])
    zoom_roll = cv.getRotationMatrix2D((192.0, 192.0), 20.0, 1.4)
    affine = np.vstack([zoom_roll + np.float64([[0, 0, 30], [0, 0, -12]]), [0, 0, 1]])
    assert perspective_bend_px(affine, centre) < 1e-3
    small, large = perspective_bend_px(_projective(1e-4), centre), perspective_bend_px(_projective(3e-4), centre)
    assert 1.0 < small < large


def test_a_homography_that_bends_is_replaced_by_the_affine_fit_of_the_same_corners():
    """45 corners on a bent homography (39 px at the image corners) outvote 35 on a translation: the
    homography fit takes them and passes every other test; the bend rule hands the frame to the affine
    fit, the translation within 0.5 px."""
    rng = np.random.default_rng(5)
    centre = np.array([192.0, 192.0])
    bent = rng.uniform([0, 100], [384, 384], (45, 2)).astype(np.float32)
    tissue = rng.uniform([0, 100], [384, 384], (35, 2)).astype(np.float32)
    shift = np.float32([-0.5, 0.6])
    dst = np.vstack([apply_motion(_projective(3e-4), bent), tissue + shift])
    dst += rng.normal(0, 0.2, dst.shape).astype(np.float32)
    tracks = CornerTracks(np.vstack([bent, tissue]), dst, centre)
    probe = np.float32([[0, 0], [384, 0], [192, 192], [0, 384]])
    unguarded = fit_global_motion(tracks, GlobalMotionConfig(max_bend_fraction=0.0))
    assert unguarded.reliable and perspective_bend_px(unguarded.matrix, centre) > 30.0
    fit = fit_global_motion(tracks, GlobalMotionConfig())
    assert fit.reliable and fit.inliers == 35
    np.testing.assert_array_equal(fit.matrix[2], [0.0, 0.0, 1.0])
    assert np.linalg.norm(apply_motion(fit.matrix, probe) - (probe + shift), axis=1).max() < 0.5


def test_anchored_guess_keeps_hidden_points_on_the_tissue():
    """A patch stays hidden while the camera moves and, for two frames (a blurred shake), almost every other
    point is lost too. Carried frame by frame, the patch's guesses miss the motion of the frames that had no
    movers; rebuilt from the query layout each frame, they do not."""
    from amfst_cv.tracking import make_tracker

    rng = np.random.default_rng(3)
    n = 400
    query = np.stack([rng.uniform(20, 300, n), rng.uniform(20, 236, n)], axis=1).astype(np.float32)
    patch = np.linalg.norm(query - np.float32([160, 128]), axis=1) < 35

    def truth(t):  # zoom about the centre and a pan of 3 px per frame
        s = 1.0 + 0.01 * t
        return np.stack([(query[:, 0] - 160) * s + 160 + 3.0 * t, (query[:, 1] - 128) * s + 128], axis=1
                        ).astype(np.float32)

    def c_map(t):  # the global map a motion estimate gives (it still works in the shake: corners, not points)
        s = 1.0 + 0.01 * t
        return np.array([[s, 0, 160 * (1 - s) + 3.0 * t], [0, s, 128 * (1 - s)], [0, 0, 1.0]])

    errors = {}
    for mode in ("anchored", "neighbours"):
        tracker = make_tracker("amfst", k=4, config={"initial_guess": mode, "motion": {"model": "none"}})
        tracker.init(np.full((256, 320, 3), 100, np.uint8), query)
        for t in range(1, 21):
            pos = truth(t)
            visible = ~patch
            if t in (8, 9):  # the shake: all but three points lost
                visible = np.zeros(n, bool)
                visible[np.flatnonzero(~patch)[:3]] = True
            held = np.where(visible[:, None], pos, tracker.state.positions).astype(np.float32)
            movers = visible & tracker.state.visible
            tracker.state.step_affine = (cv.estimateAffine2D(tracker.state.positions[movers], pos[movers])[0]
                                    if movers.sum() >= 6 else None)
            tracker.state.guess = tracker.guess_policy.next_guess(tracker.state, held, visible, c_map(t))
            tracker.state.positions, tracker.state.visible = held, visible
        errors[mode] = np.linalg.norm(tracker.state.guess[patch] - truth(20)[patch], axis=1).mean()
    assert errors["anchored"] < 0.5
    assert errors["neighbours"] > 3.0  # two frames of motion (2 x 3 px pan plus zoom) never caught up


def test_wide_retry_finds_an_object_moving_on_its_own():
    """A patch moving 22 px/frame over a still background: the global map says 'still', a narrow search from
    there cannot reach the patch, the wide retry of the t-1 back-check can."""
    img = _base()
    bg = img[:256, :320].copy()
    patch = img[300:380, 400:480].copy()
    frames, offsets = [], []
    for t in range(4):
        f = bg.copy()
        x0 = 60 + 22 * t
        f[90:170, x0:x0 + 80] = patch
        frames.append(f)
        offsets.append(x0)
    ys, xs = np.mgrid[105:156:10, 75:126:10]
    on_patch = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float32)
    ys, xs = np.mgrid[20:80:15, 20:300:20]
    background = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float32)
    query = np.vstack([on_patch, background])
    vis = {}
    for retry in (True, False):
        # collapse_share = 0: with the patch's 36 of 96 points lost, the second pass would search wide as well
        step = _run(frames, query, {"wide_retry": retry, "collapse_share": 0.0})
        truth = on_patch + np.float32([22.0 * 3, 0.0])
        ok = step.visible[:len(on_patch)] & (np.linalg.norm(step.positions_xy[:len(on_patch)] - truth, axis=1) < 1.0)
        vis[retry] = ok.mean()
    assert vis[True] > 0.6  # windows at the patch's edge straddle two motions and may fail
    assert vis[False] < 0.2


def test_tissue_corners_drops_corners_next_to_hidden_points_only():
    points = np.float32([[100, 100], [200, 100]])
    visible = np.array([True, False])
    corners = np.float32([[105, 100], [195, 100], [400, 400], [225, 100]])
    keep = tissue_corners(corners, points, visible, radius_px=30.0)
    # next to the visible point, next to the hidden one, far from both, 25 px from the hidden one
    assert keep.tolist() == [True, False, True, False]
    assert tissue_corners(corners, points, visible, radius_px=0.0).all()
    unknown = np.float32([[100, 100], [np.nan, np.nan]])  # a point with no position is no one's neighbour
    assert tissue_corners(corners, unknown, visible, radius_px=30.0).all()


def _two_motions(n_tissue, n_tool, seed=0):
    """Corner tracks: tissue shifted by (2, 0), a rigid tool by (-9, 4); returns (tracks, is_tool)."""
    rng = np.random.default_rng(seed)
    tissue = rng.uniform(0, 640, (n_tissue, 2)).astype(np.float32)
    tool = rng.uniform([300, 100], [500, 300], (n_tool, 2)).astype(np.float32)
    src = np.vstack([tissue, tool])
    dst = np.vstack([tissue + np.float32([2, 0]), tool + np.float32([-9, 4])])
    dst += rng.normal(0, 0.2, dst.shape).astype(np.float32)
    return CornerTracks(src, dst, np.array([320.0, 256.0])), np.r_[np.zeros(n_tissue, bool), np.ones(n_tool, bool)]


def test_fit_without_the_corners_next_to_hidden_points_is_the_tissue_motion_within_0_5_px():
    """Where the tool has most corners the consensus is the tool's; leaving out its corners gives the tissue's."""
    tracks, is_tool = _two_motions(60, 140)
    cfg = GlobalMotionConfig()
    probe = np.float32([[100, 400], [600, 50]])
    everything = fit_global_motion(tracks, cfg)
    assert np.linalg.norm(apply_motion(everything.matrix, probe) - (probe + np.float32([2, 0])), axis=1).min() > 5
    g = np.arange(300, 501, 20, dtype=np.float32)
    hidden_points = np.stack(np.meshgrid(g, g - 200), -1).reshape(-1, 2)  # tracked points under the tool, hidden
    keep = tissue_corners(tracks.src_xy, hidden_points, np.zeros(len(hidden_points), bool), radius_px=30.0)
    assert keep[~is_tool].mean() > 0.7 and not keep[is_tool].any()
    tissue = fit_global_motion(tracks, cfg, keep=keep)
    assert tissue.reliable
    assert np.linalg.norm(apply_motion(tissue.matrix, probe) - (probe + np.float32([2, 0])), axis=1).max() < 0.5


def test_estimate_is_the_fit_of_the_tracked_corners():
    frames, _ = _shifted_clip((6.0, -3.0), 2)
    cfg = GlobalMotionConfig()
    a, b = motion_image(frames[0], cfg), motion_image(frames[1], cfg)
    tracks = track_corners(a, b, cfg)
    np.testing.assert_array_equal(estimate_global_motion(a, b, cfg).matrix, fit_global_motion(tracks, cfg).matrix)
    assert fit_global_motion(tracks, cfg, keep=np.zeros(len(tracks.src_xy), bool)).reliable is False


def _blurred_scene_with_a_sharp_tool(n_frames):
    """Blurred tissue shifting (2, 0) px a frame under a sharp noise bar entering from the right at -14 px a
    frame; (frames, shift_x)."""
    tissue = cv.GaussianBlur(_base(), (0, 0), 6.0)
    bar = np.random.default_rng(3).integers(0, 255, (SIZE_WH[1], 110, 3), dtype=np.uint8)
    frames = []
    for t in range(n_frames):
        frame = warp_affine(tissue, np.float32([[1, 0, -150 + 2.0 * t], [0, 1, -100]]), SIZE_WH)
        x0 = 306 - 14 * t
        frame[:, x0:x0 + 110] = bar[:, :min(110, SIZE_WH[0] - x0)]
        frames.append(frame)
    return frames, 2.0 * np.arange(n_frames)


def test_hidden_points_follow_the_tissue_not_the_sharp_tool_that_covers_them():
    """Most corners are on the tool; the fit without those next to hidden points carries them with the tissue."""
    frames, shift_x = _blurred_scene_with_a_sharp_tool(10)
    query = np.stack(np.meshgrid(np.arange(20, 300, 14, dtype=np.float32),
                                 np.arange(30, 230, 14, dtype=np.float32)), -1).reshape(-1, 2)
    errors = {}
    for radius in (30.0, 0.0):
        # measured_map off: C_t measured on the visible points would carry the hidden ones as well
        motion = {"hidden_corner_px": radius, "max_bend_fraction": 0.0}  # the corners alone decide
        tracker = tracker_from_spec("amfst4", config={"motion": motion, "measured_map": False})
        tracker.init(frames[0], query)
        for frame in frames[1:]:
            step = tracker.track(frame)
        truth = query + np.float32([shift_x[-1], 0])
        hidden = ~step.visible
        assert hidden.sum() > 20
        errors[radius] = float(np.median(np.linalg.norm(step.positions_xy[hidden] - truth[hidden], axis=1)))
    assert errors[30.0] < 8.0 and errors[0.0] > 20.0  # the tool carries them about 30 px away


def test_fit_query_map_recovers_a_homography_despite_a_third_of_outliers_within_0_05_px():
    rng = np.random.default_rng(2)
    query = rng.uniform(0, 640, (300, 2)).astype(np.float32)
    truth = np.array([[1.3, 0.2, 15.0], [-0.15, 1.25, -30.0], [1e-4, -5e-5, 1.0]])
    positions = apply_motion(truth, query)
    visible = np.ones(300, bool)
    positions[:100] += rng.uniform(-40, 40, (100, 2)).astype(np.float32)  # points dragged off by an instrument
    visible[250:] = False
    positions[250:] = 0.0  # hidden: held anywhere, never used
    measured = fit_query_map(query, positions, visible, GlobalMotionConfig())
    probe = np.float32([[0, 0], [640, 0], [320, 256], [0, 512], [640, 512]])
    assert np.abs(apply_motion(measured, probe) - apply_motion(truth, probe)).max() < 0.05
    few = np.zeros(300, bool)
    few[100:110] = True
    assert fit_query_map(query, positions, few, GlobalMotionConfig()) is None


def test_measured_map_stays_within_0_3_px_where_the_chained_map_drifts():
    """40 frames of a zoom to 1.5x: the product of 39 frame-to-frame estimates drifts by a pixel or two."""
    frames, mats = _zoom_clip(40, 1.5)
    query = textured_points(cv.cvtColor(frames[0], cv.COLOR_BGR2GRAY), 120, margin_px=60)
    truth = np.vstack([mats[-1], [0, 0, 1]]) @ np.linalg.inv(np.vstack([mats[0], [0, 0, 1]]))
    probe = np.float32([[40, 40], [280, 40], [160, 128], [40, 220], [280, 220]])
    err = {}
    for measured in (True, False):
        tracker = tracker_from_spec("amfst4", config={"measured_map": measured})
        tracker.init(frames[0], query)
        for frame in frames[1:]:
            tracker.track(frame)
        c_t = tracker.state.from_query[len(frames) - 1]
        err[measured] = np.linalg.norm(apply_motion(c_t, probe) - apply_motion(truth, probe), axis=1).max()
    assert err[True] < 0.3 and err[False] > 0.8


def test_fit_query_map_refuses_a_fit_far_from_the_chained_map():
    """One frame cannot roll the scene by 29 degrees: such a fit (points nearly on a line give ones like it) is
    refused and the chained map kept; a fit that agrees with the chained map is taken."""
    rng = np.random.default_rng(4)
    shift = np.array([[1.0, 0, 5.0], [0, 1.0, 2.0], [0, 0, 1.0]])
    spread = rng.uniform(0, 640, (80, 2)).astype(np.float32)
    cfg = GlobalMotionConfig()
    kept = fit_query_map(spread, apply_motion(shift, spread), np.ones(80, bool), cfg, chained=shift,
                         shape_hw=(512, 640))
    assert kept is not None and np.abs(kept - shift).max() < 1e-3
    rolled = np.array([[np.cos(0.5), -np.sin(0.5), 0.0], [np.sin(0.5), np.cos(0.5), 0.0], [0, 0, 1.0]])
    moved = apply_motion(rolled, spread)
    assert fit_query_map(spread, moved, np.ones(80, bool), cfg) is not None  # unguarded, it is a good fit
    assert fit_query_map(spread, moved, np.ones(80, bool), cfg, chained=shift, shape_hw=(512, 640)) is None


def _split_corners():
    """Frame 127 of the zoom-1.6 sweep clip (``tools/hard_sweep.py``, seed 501): 67 corners on tissue that
    barely moves and on an instrument moving about (-17, -3) px a frame; CornerTracks."""
    data = np.load(Path(__file__).parent / "data" / "split_corners.npz")
    return CornerTracks(data["src_xy"], data["dst_xy"], data["centre_xy"])


def test_corners_of_tissue_and_a_moving_tool_give_the_tissue_motion_within_5_px():
    """RANSAC's homography was 56 px off at the image corner with 47 inliers (the recorded failure): it
    bends 34 px, and the affine fit in its place holds the 58 tissue corners."""
    tracks = _split_corners()
    probe = np.float32([[0, 0], [384, 0], [0, 384], [384, 384], [192, 192]])
    unguarded = fit_global_motion(tracks, GlobalMotionConfig(max_bend_fraction=0.0))
    assert unguarded.reliable and np.abs(apply_motion(unguarded.matrix, probe) - probe).max() > 40.0
    fit = fit_global_motion(tracks, GlobalMotionConfig())
    assert fit.reliable and fit.inliers >= 58
    assert np.abs(apply_motion(fit.matrix, probe) - probe).max() < 5.0
