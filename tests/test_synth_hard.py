"""The hard synthetic preset (SPEC 7.3): each condition does what it claims, the easy presets are unchanged."""
from __future__ import annotations

import hashlib
import json
import math

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.synth import SynthConfig, SyntheticClip, load_truth, model, save_truth, truth_arrays

TINY = {"width_px": 160, "height_px": 128}

# Every harder-condition field and its no-op default.
NO_OP_DEFAULTS = {"pan_period_frames": 0.0, "n_shakes": 0, "motion_blur_exposure_frames": 0.0, "smoke_alpha_max": 0.0,
                  "n_light_speculars": 0, "n_concurrent_passes": 0, "rest_duration_frac": 0.0}


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _blocks(frame: np.ndarray, b: int) -> np.ndarray:
    g = cv.cvtColor(frame, cv.COLOR_BGR2GRAY).astype(np.float64)
    h, w = g.shape
    return g[: h // b * b, : w // b * b].reshape(h // b, b, w // b, b).mean((1, 3))


def _motion(tracks: np.ndarray) -> np.ndarray:
    """Mean true inter-frame motion of the points, (T - 1,) pixels."""
    return np.linalg.norm(np.diff(tracks.astype(np.float64), axis=0), axis=-1).mean(1)


def _quiet(**kw) -> SynthConfig:
    """A tiny clip without instruments or noise: only the condition under test changes the frames."""
    values = {"seed": 1, "n_frames": 40, "n_passes": 0, "noise_sigma": 0.0}
    values.update(kw)
    return SynthConfig.small(**values)


# ------------------------------------------------------------------------------------------- presets
def test_hard_preset_values_and_no_op_defaults():
    cfg = SynthConfig.hard()
    assert (cfg.n_frames, cfg.width_px, cfg.height_px, cfg.n_points, cfg.fps) == (300, 640, 512, 1024, 10.0)
    assert cfg.zoom_max > 1.4 and cfg.roll_max_deg > 15.0
    assert cfg.pan_period_frames > 0 and cfg.n_shakes >= 1 and cfg.motion_blur_exposure_frames > 0
    assert cfg.smoke_alpha_max >= 0.4 and cfg.n_light_speculars >= 1 and cfg.n_concurrent_passes >= 1
    assert cfg.rest_duration_frac * (cfg.n_frames - 1) == pytest.approx(45, abs=1)
    assert SynthConfig.hard(n_frames=12, seed=3).n_frames == 12
    for preset in (SynthConfig(), SynthConfig.default(), SynthConfig.small()):
        assert {k: getattr(preset, k) for k in NO_OP_DEFAULTS} == NO_OP_DEFAULTS
    with pytest.raises(ValueError, match="n_concurrent_passes"):
        SynthConfig(n_passes=1, n_concurrent_passes=2)
    with pytest.raises(ValueError, match="rest_duration_frac needs"):
        SynthConfig(n_passes=0, rest_duration_frac=0.1)
    with pytest.raises(ValueError, match="rest of"):
        SynthConfig(n_passes=2, rest_duration_frac=0.8)
    with pytest.raises(ValueError, match="shake_amp_frac"):
        SynthConfig(shake_amp_frac=-0.1)


# Recorded from the generator BEFORE the hard conditions were added (same code path for these presets).
_SMALL0 = {
    "frame5": "f124d6e564665f4ced18395d2a42e26577d61cdae5b1c2e2c344bcc6fbdc2b79",
    "right5": "703d509c6b71b5232f118ba80901f0535674680606e0c0261550124fc524384b",
    "tracks": "fc63958149f7b1add912f867555e94f9edc30afe82c60a72b4553f4fd1ddecdb",
    "occluded": "282fc06654336b34cd92685a4b2e6655ce505f4e9912e7bfc178dc16fe965f6c",
    "blocks5": [[164.7, 153.2, 152.0, 100.2, 63.1, 52.0, 53.6, 51.1, 43.1, 38.1],
                [183.0, 209.6, 202.2, 165.2, 150.8, 70.4, 75.2, 70.7, 77.0, 76.2],
                [142.0, 172.6, 174.2, 175.6, 144.3, 90.1, 106.8, 103.8, 92.7, 91.4],
                [87.6, 103.4, 112.3, 143.6, 134.7, 96.3, 92.4, 125.2, 129.3, 141.8],
                [82.4, 74.7, 81.9, 137.0, 116.0, 102.0, 134.1, 133.7, 166.9, 180.6],
                [69.2, 76.7, 78.0, 97.6, 93.1, 126.5, 152.9, 128.1, 138.4, 154.2],
                [60.3, 61.9, 83.5, 66.3, 87.2, 107.0, 114.5, 87.4, 77.7, 80.1],
                [71.2, 66.7, 59.2, 75.9, 77.7, 88.6, 101.3, 65.5, 60.4, 60.1]],
    "tracks_sample": [[[24.0, 13.0], [28.0, 17.0], [60.0, 12.0]],
                      [[24.15, 13.537], [28.39, 17.615], [61.631, 11.689]],
                      [[16.129, 25.9], [21.833, 30.61], [62.635, 19.058]],
                      [[21.216, 21.373], [26.034, 25.248], [60.816, 15.262]]],
    "occluded_per_frame": [0, 0, 0, 0, 0, 0, 1, 5, 6, 4, 5, 3, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 0,
                           1, 1, 3, 4, 1, 0, 0, 0, 0, 0, 0, 0],
    "mask_sum": [0, 7, 705, 695, 156, 0, 898, 989, 698, 0],
}
_DEFAULT100 = {
    "frame6": "e403792ce4b409da26a40fcfa9ef55297a3ffd01282b47d7560d622684f5e221",
    "tracks": "36e5662cb3798dc160b1ea450465be2354a7e5d04f07e3ad8e80a5eaa96bfbbf",
    "blocks6": [[63.8, 70.8, 67.1, 51.3, 23.1, 43.3, 34.8, 36.2, 33.5, 30.8],
                [121.8, 113.3, 123.5, 125.0, 103.7, 45.2, 50.5, 51.2, 52.7, 50.6],
                [51.1, 87.0, 123.6, 131.9, 137.2, 92.3, 57.0, 68.8, 60.4, 72.0],
                [114.7, 105.3, 74.0, 55.9, 110.8, 108.3, 62.1, 91.4, 93.0, 87.2],
                [73.6, 87.2, 96.5, 111.3, 101.8, 116.6, 64.9, 90.2, 106.8, 113.7],
                [58.8, 59.0, 71.5, 116.9, 109.8, 106.6, 55.7, 85.9, 103.1, 129.0],
                [50.7, 53.2, 58.4, 98.7, 97.2, 84.8, 114.7, 146.4, 121.5, 136.7],
                [48.0, 60.1, 59.6, 64.8, 77.5, 83.9, 118.0, 127.5, 121.8, 98.2]],
    "tracks_sample": [[[111.0, 32.0], [114.0, 32.0], [123.0, 37.0]],
                      [[185.775, 40.469], [189.032, 40.774], [198.288, 47.098]]],
    "mask_sum": [0, 2843, 14413, 13705, 0, 129, 15019, 16420, 0, 0],
}
# The checksums are exact only with the libraries they were recorded with (remap and exp may round
# differently elsewhere); the block means, sample tracks and mask areas are checked everywhere.
_RECORDED_WITH = ("5.1.0", "2.4.6")


def test_default_and_small_presets_unchanged():
    exact = (cv.__version__, np.__version__) == _RECORDED_WITH
    c = SyntheticClip(SynthConfig.small(seed=0))
    f5 = c.frame(5)
    np.testing.assert_allclose(_blocks(f5, 16), _SMALL0["blocks5"], atol=0.3)
    np.testing.assert_allclose(c.tracks_xy[[0, 5, 20, 39]][:, :3], _SMALL0["tracks_sample"], atol=2e-3)
    assert c.occluded.sum(1).tolist() == _SMALL0["occluded_per_frame"]
    assert [int(c.mask(t).sum()) for t in range(0, 40, 4)] == _SMALL0["mask_sum"]
    d = SyntheticClip(SynthConfig.default(seed=100, n_frames=10))
    f6 = d.frame(6)
    np.testing.assert_allclose(_blocks(f6, 64), _DEFAULT100["blocks6"], atol=0.3)
    np.testing.assert_allclose(d.tracks_xy[[0, 9]][:, :3], _DEFAULT100["tracks_sample"], atol=2e-3)
    assert [int(d.mask(t).sum()) for t in range(10)] == _DEFAULT100["mask_sum"]
    if exact:
        assert _sha(f5) == _SMALL0["frame5"] and _sha(c.right_frame(5)) == _SMALL0["right5"]
        assert _sha(c.tracks_xy) == _SMALL0["tracks"] and _sha(c.occluded) == _SMALL0["occluded"]
        assert _sha(f6) == _DEFAULT100["frame6"] and _sha(d.tracks_xy) == _DEFAULT100["tracks"]


def test_presets_by_name_are_the_preset_constructors():
    """``SynthConfig.preset(name)`` (the benchmark tools, ``amfst synth --preset``) is the named constructor."""
    from amfst_cv.cli.synth_cmd import _PRESETS

    assert _PRESETS == SynthConfig.PRESETS  # the CLI spells them out to keep its start-up light
    for name in SynthConfig.PRESETS:
        assert SynthConfig.preset(name, seed=7, n_points=16) == getattr(SynthConfig, name)(seed=7, n_points=16)
    with pytest.raises(ValueError, match="unknown synthetic preset 'easy'; known presets are default, small, hard"):
        SynthConfig.preset("easy")


# ------------------------------------------------------------------------------------------- hard clips
@pytest.fixture(scope="module")
def tiny_hard() -> SyntheticClip:
    return SyntheticClip(SynthConfig.hard(seed=3, n_frames=40, n_points=32, **TINY))


def test_hard_preset_is_deterministic(tiny_hard):
    a = tiny_hard
    b = SyntheticClip(SynthConfig.hard(seed=3, n_frames=40, n_points=32, **TINY))
    np.testing.assert_array_equal(a.tracks_xy, b.tracks_xy)
    np.testing.assert_array_equal(a.occluded, b.occluded)
    shake_t = int(a.scene.shake_t0[0] + a.config.shake_duration_frames / 2)
    smoke_t = int(a.scene.smoke_t0 + 0.5 * a.config.smoke_duration_frac * 39)
    for t in (shake_t, smoke_t, 39, 0):  # out of order: frame(t) needs no earlier frame
        np.testing.assert_array_equal(a.frame(t), b.frame(t))
        np.testing.assert_array_equal(a.right_frame(t), b.right_frame(t))
        np.testing.assert_array_equal(a.mask(t), b.mask(t))
    assert a.blur_samples(shake_t) > 1
    other = SyntheticClip(SynthConfig.hard(seed=4, n_frames=40, n_points=32, **TINY))
    assert not np.array_equal(other.frame(shake_t), a.frame(shake_t))


def test_hard_clip_truth_is_exact_and_consistent(tiny_hard):
    c = tiny_hard
    h, w = c.shape_hw
    for t in range(c.n_frames):
        layers = c.instrument_layers(t)
        m = c.mask(t)
        union = np.zeros_like(m)
        for layer in layers:
            assert not (union & layer).any()  # disjoint
            union |= layer
        np.testing.assert_array_equal(union, m)
        x = c.tracks_xy[t]
        inside = (x[:, 0] >= 0) & (x[:, 0] <= w - 1) & (x[:, 1] >= 0) & (x[:, 1] <= h - 1)
        assert inside.all()  # keep_in_view holds through shakes, zoom and roll
        xi = np.round(x).astype(int)
        np.testing.assert_array_equal(c.occluded[t], m[xi[:, 1], xi[:, 0]])
    # the inverse render map stays exact under a shake
    t = int(c.scene.shake_t0[0] + c.config.shake_duration_frames / 2)
    assert model.shake_matrix(t, c.config, c.scene) is not None
    ys, xs = np.mgrid[0:h, 0:w]
    pix = np.stack([xs, ys], -1).reshape(-1, 2).astype(np.float64)
    back = model.forward_map(c.texture_map(t).reshape(-1, 2).astype(np.float64), t, c.config, c.scene)
    assert np.abs(back - pix).max() < 0.05


def test_hard_preset_at_full_size_has_every_condition():
    """The real preset (truth only, no frame rendered): large motion, zoom, roll, two tools, a 45-frame rest."""
    c = SyntheticClip(SynthConfig.hard(seed=0))
    cfg = c.config
    assert c.tracks_xy.shape == (300, 1024, 2)
    assert c.texture_margin_px > 0
    motion = _motion(c.tracks_xy)
    assert np.median(motion) > 5.0  # hand-held at 10 frames/s
    assert motion.max() > 20.0      # tens of pixels between frames at the shakes
    zoom = np.array([c.zoom(t) for t in range(300)])
    roll = np.array([abs(math.degrees(model.camera(t, cfg, c.scene)[1])) for t in range(300)])
    assert zoom.max() > 1.4 and roll.max() > 15.0
    n_tools = np.array([len(c.tool_poses(t)) for t in range(300)])
    assert (n_tools == 2).sum() > 10
    rest = [p for p in c.passes if p.hold_frames > 0]
    assert len(rest) == 1 and rest[0].hold_frames == pytest.approx(45, abs=1)
    assert 0.1 < c.occluded.any(0).mean() < 0.95


# ------------------------------------------------------------------------------------------- conditions
def test_pan_period_gives_hand_held_inter_frame_motion():
    slow = SyntheticClip(_quiet(pan_frac=0.06))
    fast = SyntheticClip(_quiet(pan_frac=0.06, pan_period_frames=10.0))
    m_slow, m_fast = np.median(_motion(slow.tracks_xy)), np.median(_motion(fast.tracks_xy))
    assert m_fast > 2.0 and m_fast > 4 * m_slow, (m_slow, m_fast)


def test_shake_frames_move_more_than_neighbours():
    base = _quiet(keep_in_view=False)
    shaky_cfg = base.replace(n_shakes=1, shake_duration_frames=8.0)
    c0, c = SyntheticClip(base), SyntheticClip(shaky_cfg)
    t0 = c.scene.shake_t0[0]
    in_shake = np.array([t0 < t < t0 + 8 for t in range(40)])
    np.testing.assert_array_equal(c.query_xy, c0.query_xy)  # no shake at frame 0: same points
    np.testing.assert_array_equal(c.tracks_xy[~in_shake], c0.tracks_xy[~in_shake])  # the truth moves only there
    motion = _motion(c.tracks_xy)
    steps_in = in_shake[1:] | in_shake[:-1]
    assert motion[steps_in].max() > 4.0  # 0.03 W = 4.8 px jitter on a 160 px image
    assert motion[steps_in].max() > 5 * np.median(motion[~steps_in])
    # keep_in_view includes the shake: every kept point stays in view through it
    kept = SyntheticClip(shaky_cfg.replace(keep_in_view=True)).tracks_xy
    assert kept[..., 0].min() >= 0 and kept[..., 0].max() <= 159 and kept[..., 1].min() >= 0 and kept[..., 1].max() <= 127


def test_motion_blur_smears_along_the_shake():
    cfg = _quiet(n_shakes=1, shake_duration_frames=8.0, shake_rot_deg=0.0)
    sharp, blurred = SyntheticClip(cfg), SyntheticClip(cfg.replace(motion_blur_exposure_frames=0.6))
    np.testing.assert_array_equal(blurred.tracks_xy, sharp.tracks_xy)  # truth at the frame's central time
    motion = _motion(sharp.tracks_xy)
    t = int(np.argmax(motion)) + 1
    assert blurred.blur_samples(t) >= 3
    # direction of the true motion during the exposure
    u = model.inverse_map(np.array([[80.0, 64.0]]), t, cfg, sharp.scene)  # the image centre
    d = (model.forward_map(u, t + 0.3, cfg, sharp.scene) - model.forward_map(u, t - 0.3, cfg, sharp.scene))[0]
    d /= np.linalg.norm(d)

    def directional(img):
        g = cv.cvtColor(img, cv.COLOR_BGR2GRAY).astype(np.float32)
        gx, gy = cv.Sobel(g, cv.CV_32F, 1, 0), cv.Sobel(g, cv.CV_32F, 0, 1)
        inner = (slice(8, -8), slice(8, -8))
        return np.abs(gx * d[0] + gy * d[1])[inner].mean(), np.abs(-gx * d[1] + gy * d[0])[inner].mean()

    along_s, across_s = directional(sharp.frame(t))
    along_b, across_b = directional(blurred.frame(t))
    assert along_b / along_s < 0.75, (along_b / along_s, across_b / across_s)
    assert along_b / along_s < across_b / across_s - 0.1  # smeared along the motion, much less across it
    # a frame far from the shake barely moves: rendered sharp, identical
    still = int(np.argmin(motion[:int(blurred.scene.shake_t0[0]) - 1]))
    assert blurred.blur_samples(still) == 1
    np.testing.assert_array_equal(blurred.frame(still), sharp.frame(still))


def test_smoke_lowers_local_contrast_in_its_interval():
    base = _quiet(seed=2)
    c0, c = SyntheticClip(base), SyntheticClip(base.replace(smoke_alpha_max=0.5, smoke_duration_frac=0.4))
    np.testing.assert_array_equal(c.tracks_xy, c0.tracks_xy)  # smoke does not occlude, nor move the points
    np.testing.assert_array_equal(c.occluded, c0.occluded)
    t0, dur = c.scene.smoke_t0, 0.4 * 39
    mid = int(round(t0 + dur / 2))
    alpha = c.smoke_alpha(mid)
    assert 0.3 < alpha.max() <= 0.5 and alpha.min() < alpha.max() - 0.1  # patches, up to alpha_max

    def local_contrast(img):
        g = cv.cvtColor(img, cv.COLOR_BGR2GRAY).astype(np.float32)
        return g.reshape(16, 8, 20, 8).std(axis=(1, 3))  # 8x8-pixel blocks

    with_smoke, without = local_contrast(c.frame(mid)), local_contrast(c0.frame(mid))
    dense = alpha.reshape(16, 8, 20, 8).mean(axis=(1, 3)) > 0.3
    assert dense.any()
    assert np.median(with_smoke[dense] / np.maximum(without[dense], 1e-3)) < 0.75
    # brighter towards the grey, nothing outside the interval
    assert c.frame(mid).mean() > c0.frame(mid).mean() + 5
    outside = [t for t in range(40) if not t0 < t < t0 + dur]
    assert outside
    for t in outside[:: max(1, len(outside) // 4)]:
        np.testing.assert_array_equal(c.frame(t), c0.frame(t))
        assert not c.smoke_alpha(t).any()


def test_specular_highlights_follow_the_light_not_the_tissue():
    still = _quiet(seed=0, pan_frac=0.0, roll_max_deg=0.0, zoom_max=1.0, zoom_end=1.0, breath_amp=0.0,
                   n_pushes_min=0, n_pushes_max=0, light_path_frac=0.25)
    c0 = SyntheticClip(still)
    c = SyntheticClip(still.replace(n_light_speculars=3, light_specular_radius_frac=0.02))
    np.testing.assert_array_equal(c.tracks_xy, c0.tracks_xy)  # highlights do not occlude
    np.testing.assert_array_equal(c.occluded, c0.occluded)
    assert np.abs(c.tracks_xy[-1] - c.tracks_xy[0]).max() < 1e-3  # the tissue does not move at all

    def fits(t):
        p = c.specular_centres(t)
        return (p[:, 0] > 15).all() and (p[:, 0] < 144).all() and (p[:, 1] > 15).all() and (p[:, 1] < 112).all()

    times = [t for t in range(40) if fits(t)]
    t1 = times[0]
    t2 = max(times, key=lambda t: np.linalg.norm(c.light_centre(t) - c.light_centre(t1)))
    light_move = c.light_centre(t2) - c.light_centre(t1)
    assert np.linalg.norm(light_move) > 8.0
    centroids = []
    for t in (t1, t2):
        f = c.frame(t)
        diff = np.clip(f.astype(np.float64) - c0.frame(t).astype(np.float64), 0, None).mean(-1)
        assert diff.max() > 60 and (f[diff > 30] == 255).any()  # bright, saturated blobs
        ys, xs = np.mgrid[0:128, 0:160]
        centroid = np.array([(diff * xs).sum(), (diff * ys).sum()]) / diff.sum()
        np.testing.assert_allclose(centroid, c.specular_centres(t).mean(0), atol=1.5)
        centroids.append(centroid)
    np.testing.assert_allclose(centroids[1] - centroids[0], light_move, atol=2.0)  # they slide with the light


def _two_tool_frames(c: SyntheticClip) -> list[int]:
    return [t for t in range(c.n_frames) if len(c.tool_poses(t)) == 2
            and all(layer.sum() > 30 for layer in c.instrument_layers(t))]


def test_two_instruments_at_once(tmp_path):
    cfg = SynthConfig.small(seed=5, n_passes=2, n_concurrent_passes=1)
    c = SyntheticClip(cfg)
    assert not _two_tool_frames(SyntheticClip(cfg.replace(n_concurrent_passes=0)))
    both = _two_tool_frames(c)
    assert len(both) >= 4
    components = [cv.connectedComponents(c.mask(t).astype(np.uint8))[0] - 1 for t in both]
    assert max(components) >= 2
    # occlusion includes the second instrument: points under it are occluded
    under_second = 0
    for t in both:
        second = c.instrument_layers(t)[1]
        xi = np.round(c.tracks_xy[t]).astype(int)
        hit = second[xi[:, 1], xi[:, 0]]
        assert c.occluded[t, hit].all()
        under_second += int(hit.sum())
    assert under_second > 0
    # the truth file keeps each instrument's disparity plane and pixels
    save_truth(tmp_path / "gt.npz", truth_arrays(c))
    truth = load_truth(tmp_path / "gt.npz")
    assert truth.arrays["instrument_layers_packed"].shape == (40, 2, 128, 20)
    t = both[len(both) // 2]
    planes = c.instrument_disparity_planes(t)
    assert len(planes) == 2 and np.abs(planes[0] - planes[1]).max() > 1e-3
    np.testing.assert_array_equal(truth.mask(t), c.mask(t))
    np.testing.assert_allclose(truth.disparity(t), c.disparity(t), atol=0.15)


def test_resting_instrument_stays_on_the_tissue():
    # still camera and tissue: the resting tool's mask stays put for about 45 frames, then it leaves
    still = SynthConfig.small(seed=0, n_frames=100, n_passes=2, rest_duration_frac=0.45, pan_frac=0.0,
                              roll_max_deg=0.0, zoom_max=1.0, zoom_end=1.0, breath_amp=0.0, n_pushes_min=0,
                              n_pushes_max=0)
    c = SyntheticClip(still)
    rest = [p for p in c.passes if p.hold_frames > 0]
    assert len(rest) == 1
    p = rest[0]
    hold = list(range(int(math.ceil(p.hold_start)), int(p.hold_start + p.hold_frames) + 1))
    assert len(hold) >= 44
    ref = c.mask(hold[0])
    assert ref.sum() > 200
    for t in hold:
        m = c.mask(t)
        assert (m & ref).sum() / (m | ref).sum() > 0.95, t
    after = c.mask(min(int(p.t_end) - 2, 99))
    assert (after & ref).sum() / max((after | ref).sum(), 1) < 0.6  # it does leave
    under = c.occluded[hold[0]]
    assert under.any() and c.occluded[hold].all(0)[under].mean() > 0.9  # the same points stay under it
    # moving camera: the tip rests on the tissue point under it (it follows the tissue's image motion)
    moving = SyntheticClip(SynthConfig.small(seed=0, n_frames=100, n_passes=2, rest_duration_frac=0.45,
                                             pan_period_frames=40.0))
    p = next(q for q in moving.passes if q.hold_frames > 0)
    t_a = int(math.ceil(p.hold_start))
    t_b = int(p.hold_start + p.hold_frames)

    def tip(t):
        return next(pose.tip_xy for pose in moving.tool_poses(t) if pose.plan is p)

    u = model.inverse_map(tip(t_a)[None], t_a, moving.config, moving.scene)
    assert np.linalg.norm(tip(t_b) - tip(t_a)) > 3.0  # the tissue under it moved
    for t in range(t_a, t_b + 1, 5):
        np.testing.assert_allclose(tip(t), model.forward_map(u, t, moving.config, moving.scene)[0], atol=0.05)


# ------------------------------------------------------------------------------------------- CLI
def test_cli_hard_preset_writes_truth(tmp_path, capsys):
    from amfst_cv.cli import main

    small = ["--frames", "12", "--width", "160", "--height", "128", "--points", "32", "-q"]
    out = tmp_path / "hard"
    assert main(["synth", str(out), "--preset", "hard", *small]) == 0
    with np.load(out / "gt.npz") as gt:
        assert gt["tracks_xy"].shape == (12, 32, 2)
        cfg = json.loads(str(gt["config"]))
    assert cfg["n_shakes"] == 2 and cfg["fps"] == 10.0 and cfg["n_concurrent_passes"] == 1 and cfg["zoom_max"] == 1.5
    assert (out / "video.mp4").stat().st_size > 0
    assert main(["synth", str(tmp_path / "stir"), "--preset", "hard", "--stir-layout", *small]) == 0
    seq = tmp_path / "stir" / "synth" / "left" / "seq00"
    assert (seq / "gt.npz").is_file() and (seq / "frames" / "000000ms-001200ms-synth.mp4").is_file()  # 12 frames, 10 fps
    assert "amfst synth: wrote" in capsys.readouterr().out  # -q silences progress bars only
