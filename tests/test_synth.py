"""Tests of the synthetic clip generator (amfst_cv.synth): truth, rendering, instrument, stereo."""
from __future__ import annotations

import numpy as np
import pytest

from amfst_cv.errors import InputError
from amfst_cv.flow import sample_bilinear
from amfst_cv.synth import SynthConfig, SyntheticClip
from amfst_cv.synth import model


@pytest.fixture(scope="module")
def small_clip() -> SyntheticClip:
    return SyntheticClip(SynthConfig.small(seed=3))


def test_config_validation_and_presets():
    cfg = SynthConfig.small()
    assert (cfg.width_px, cfg.height_px, cfg.n_frames, cfg.n_points) == (160, 128, 40, 64)
    assert SynthConfig.default().width_px == 640
    with pytest.raises(ValueError, match="n_frames"):
        SynthConfig(n_frames=1)
    with pytest.raises(ValueError, match="render_grid_px"):
        SynthConfig(render_grid_px=3)
    with pytest.raises(ValueError, match="unknown key"):
        SynthConfig.from_dict({"n_framez": 3})
    with pytest.raises(ValueError, match="passes"):
        SynthConfig(n_passes=8, pass_gap_frac=0.2)


def test_shapes_and_dtypes(small_clip):
    c = small_clip
    t_len, n = 40, 64
    assert c.query_xy.shape == (n, 2) and c.query_xy.dtype == np.float32
    assert c.tracks_xy.shape == (t_len, n, 2) and c.tracks_xy.dtype == np.float32
    assert c.occluded.shape == (t_len, n) and c.occluded.dtype == bool
    f = c.frame(7)
    assert f.shape == (128, 160, 3) and f.dtype == np.uint8
    m = c.mask(7)
    assert m.shape == (128, 160) and m.dtype == bool
    np.testing.assert_array_equal(c.query_xy, c.tracks_xy[0])
    frames = list(c.frames())
    assert len(frames) == t_len
    np.testing.assert_array_equal(frames[7], f)
    rights = c.right_frames()
    np.testing.assert_array_equal(next(rights), c.right_frame(0))


def test_query_points_inside_margin_and_textured(small_clip):
    c, cfg = small_clip, small_clip.config
    margin = cfg.margin_frac * min(cfg.width_px, cfg.height_px)
    q = c.query_xy
    assert q[:, 0].min() >= margin - 1e-3 and q[:, 0].max() <= cfg.width_px - 1 - margin + 1e-3
    assert q[:, 1].min() >= margin - 1e-3 and q[:, 1].max() <= cfg.height_px - 1 - margin + 1e-3
    # distinct points, at least two pixels apart
    d = np.linalg.norm(q[:, None] - q[None], axis=-1) + np.eye(len(q)) * 1e9
    assert d.min() >= 2.0


def test_deterministic_same_config_same_arrays():
    a = SyntheticClip(SynthConfig.small(seed=5))
    b = SyntheticClip(SynthConfig.small(seed=5))
    np.testing.assert_array_equal(a.tracks_xy, b.tracks_xy)
    np.testing.assert_array_equal(a.occluded, b.occluded)
    for t in (0, 13, 39):
        np.testing.assert_array_equal(a.frame(t), b.frame(t))
        np.testing.assert_array_equal(a.mask(t), b.mask(t))
    # frame(t) does not depend on what was rendered before
    np.testing.assert_array_equal(a.frame(13), b.frame(13))
    c = SyntheticClip(SynthConfig.small(seed=6))
    assert np.abs(c.tracks_xy - a.tracks_xy).max() > 1.0
    # picklable (process pools), same frames after the round trip
    import pickle
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(a)).frame(21), b.frame(21))


def test_inverse_render_map_round_trip_below_005_px(small_clip):
    """Every rendered pixel samples the texture point whose forward image is that pixel."""
    c = small_clip
    h, w = c.shape_hw
    ys, xs = np.mgrid[0:h, 0:w]
    pix = np.stack([xs, ys], -1).reshape(-1, 2).astype(np.float64)
    worst = 0.0
    for t in (0, 11, 20, 33, 39):
        u = c.texture_map(t).reshape(-1, 2).astype(np.float64)
        back = model.forward_map(u, t, c.config, c.scene)
        worst = max(worst, float(np.abs(back - pix).max()))
    assert worst < 0.05, worst


def test_deformation_is_a_contraction_and_inverse_exact(small_clip):
    c = small_clip
    rng = np.random.default_rng(0)
    x = rng.uniform([0, 0], [159, 127], (500, 2))
    for t in range(0, 40, 3):
        u = model.inverse_map(x, t, c.config, c.scene)
        np.testing.assert_allclose(model.forward_map(u, t, c.config, c.scene), x, atol=1e-3)


def test_truth_follows_the_rendered_texture():
    """Frame-t colour sampled at the true positions matches frame 0 at the queries; 2 px off does not."""
    cfg = SynthConfig.small(seed=1, n_passes=0, noise_sigma=0.0, gain_change=0.0, tint_change=0.0,
                            light_floor=1.0, n_points=48)
    c = SyntheticClip(cfg)
    f0 = c.frame(0).astype(np.float32)
    ref = sample_bilinear(f0, c.query_xy)
    errs_true, errs_off = [], []
    for t in (10, 25, 39):
        ft = c.frame(t).astype(np.float32)
        errs_true.append(np.abs(sample_bilinear(ft, c.tracks_xy[t]) - ref).mean())
        errs_off.append(np.abs(sample_bilinear(ft, c.tracks_xy[t] + np.float32([2.0, 0.0])) - ref).mean())
    assert max(errs_true) < 6.0, errs_true
    assert min(errs_off) > 2.0 * max(errs_true), (errs_true, errs_off)
    # the scene really moves: the points travel several pixels
    assert np.linalg.norm(c.tracks_xy[-1] - c.tracks_xy[0], axis=1).mean() > 3.0


def test_view_stays_inside_the_texture(caplog):
    assert SyntheticClip(SynthConfig.small(seed=3)).texture_margin_px > 0
    assert "leaves the texture" not in caplog.text
    assert SyntheticClip(SynthConfig.small(seed=3, pan_frac=0.5, view_fraction=0.9)).texture_margin_px < 0
    assert "leaves the texture" in caplog.text


def test_zoom_range(small_clip):
    z = np.array([small_clip.zoom(t) for t in range(40)])
    assert z[0] == pytest.approx(1.0)
    assert 1.25 <= z.max() <= 1.3 + 1e-9
    # image distances between points grow with the zoom
    tr = small_clip.tracks_xy
    spread = [np.linalg.norm(tr[t] - tr[t].mean(0), axis=1).mean() for t in range(40)]
    t_peak = int(np.argmax(z))
    assert spread[t_peak] / spread[0] > 1.15


def test_instrument_passes_enter_and_leave():
    c = SyntheticClip(SynthConfig.small(seed=2, n_passes=3, pass_gap_frac=0.05))
    present = np.array([c.mask(t).any() for t in range(c.n_frames)])
    np.testing.assert_array_equal(c.instrument_frames(), present)
    assert not present[0] and not present[-1]
    rising = np.flatnonzero(present[1:] & ~present[:-1])
    assert len(rising) == 3
    # the mask is the binary shape: a sizeable blob while inserted
    assert max(c.mask(t).mean() for t in range(c.n_frames)) > 0.02


def test_occluded_flags_match_mask_at_truth(small_clip):
    c = small_clip
    h, w = c.shape_hw
    for t in range(c.n_frames):
        m = c.mask(t)
        x = np.round(c.tracks_xy[t]).astype(int)
        inside = (c.tracks_xy[t, :, 0] >= 0) & (c.tracks_xy[t, :, 0] <= w - 1) & \
                 (c.tracks_xy[t, :, 1] >= 0) & (c.tracks_xy[t, :, 1] <= h - 1)
        expect = ~inside
        expect[inside] |= m[x[inside, 1], x[inside, 0]]
        np.testing.assert_array_equal(c.occluded[t], expect)
    assert not c.occluded[0].any()


def test_share_of_once_occluded_points():
    shares = [SyntheticClip(SynthConfig.small(seed=s)).occluded.any(0).mean() for s in range(3)]
    assert 0.15 <= np.mean(shares) <= 0.5, shares
    assert all(s > 0.05 for s in shares)


def test_instrument_pixels_differ_from_tissue():
    """The tool is drawn where the mask says (its pixels change versus the same frame without it)."""
    cfg = SynthConfig.small(seed=4)
    with_tool = SyntheticClip(cfg)
    without = SyntheticClip(cfg.replace(n_passes=0))
    t = next(t for t in range(cfg.n_frames) if with_tool.mask(t).mean() > 0.03)
    m = with_tool.mask(t)
    diff = np.abs(with_tool.frame(t).astype(int) - without.frame(t).astype(int)).mean(-1)
    assert diff[m].mean() > 25.0
    import cv2 as cv
    far = cv.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8)) == 0
    assert diff[far].max() == 0  # same seed, same noise: identical away from the tool


def test_too_many_points_is_input_error():
    c = SyntheticClip(SynthConfig.small(n_points=5000))
    with pytest.raises(InputError, match="n_points"):
        _ = c.tracks_xy


def test_bad_frame_index(small_clip):
    with pytest.raises(ValueError, match="t must be in"):
        small_clip.frame(40)
    with pytest.raises(TypeError, match="int frame index"):
        small_clip.frame(1.5)


# ---------------------------------------------------------------------------- stereo
@pytest.fixture(scope="module")
def stereo_clip() -> SyntheticClip:
    return SyntheticClip(SynthConfig.small(seed=7, width_px=256, height_px=192))


def _stereo_photometric_error(clip: SyntheticClip, t: int, shift_px: float) -> float:
    import cv2 as cv
    left, right, disp = clip.frame(t), clip.right_frame(t), clip.disparity(t)
    near_tool = cv.dilate((clip.mask(t) | clip.right_mask(t)).astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    eig = cv.cornerMinEigenVal(cv.cvtColor(left, cv.COLOR_BGR2GRAY), 5)
    h, w = clip.shape_hw
    ys, xs = np.mgrid[0:h, 0:w]
    x_r = xs - disp + shift_px
    sel = ~near_tool & (x_r > 1) & (eig > np.percentile(eig, 70))
    idx = np.flatnonzero(sel.ravel())[:20000]
    pts = np.stack([x_r.ravel()[idx], ys.ravel()[idx]], -1).astype(np.float32)
    right_vals = sample_bilinear(right.astype(np.float32), pts)
    return float(np.abs(left.reshape(-1, 3)[idx].astype(np.float32) - right_vals).mean())


def test_right_view_consistent_with_disparity(stereo_clip):
    """Left at x and right at x - d agree on textured tissue to about the noise level; 3 px off they do not."""
    for t in (0, 12, 27):
        err = _stereo_photometric_error(stereo_clip, t, 0.0)
        err_off = _stereo_photometric_error(stereo_clip, t, 3.0)
        assert err < 5.0, (t, err)
        assert err_off > 2.0 * err, (t, err, err_off)


def test_disparity_range_and_instrument_nearer(stereo_clip):
    c = stereo_clip
    t = max(range(c.n_frames), key=lambda k: c.mask(k).sum())
    disp, m = c.disparity(t), c.mask(t)
    assert disp.shape == c.shape_hw and disp.dtype == np.float32
    assert m.any()
    tissue = disp[~m]
    assert 20.0 <= tissue.min() and tissue.max() <= 70.0
    assert disp[m].min() >= tissue.max() + 15.0  # nearer (depth Z = f B / d smaller) everywhere
    assert np.median(disp[m]) - np.median(tissue) >= 30.0
    # the scope approaching raises the tissue disparity with the zoom
    z = [c.zoom(k) for k in range(c.n_frames)]
    t_peak = int(np.argmax(z))
    assert np.median(c.disparity(t_peak)[~c.mask(t_peak)]) > 1.15 * np.median(c.disparity(0))


def test_right_instrument_shifted_by_its_disparity(stereo_clip):
    c = stereo_clip
    t = max(range(c.n_frames), key=lambda k: c.mask(k).sum())
    m, mr, disp = c.mask(t), c.right_mask(t), c.disparity(t)
    ys, xs = np.nonzero(m)
    xr = np.round(xs - disp[ys, xs]).astype(int)
    inside = (xr >= 0) & (xr < c.shape_hw[1])
    hit = mr[ys[inside], xr[inside]].mean()
    assert hit > 0.95, hit
    assert (mr != m).any()


# ---------------------------------------------------------------------------- files
def test_stir_layout_blob_centres_round_trip(tmp_path):
    import cv2 as cv
    import json
    from amfst_cv.synth import load_truth, write_stir_layout

    cfg = SynthConfig.small(n_frames=12, pass_start_frac=0.1, pass_end_frac=0.9)
    seqs = write_stir_layout(tmp_path, [0, 1], base_config=cfg)
    assert [p.relative_to(tmp_path).as_posix() for p in seqs] == ["synth/left/seq00", "synth/left/seq01"]
    calib = json.loads((tmp_path / "synth" / "calib.json").read_text())
    assert set(calib) == {"leftcameramat", "rightcameramat", "leftdistortioncoeffs", "rightdistortioncoeffs",
                          "translation", "rotation"}
    assert calib["leftcameramat"][0][0] == pytest.approx(cfg.focal_px)
    assert calib["translation"][0] == pytest.approx(-cfg.baseline_mm / 1000)
    for seq in seqs:
        name = "000000ms-000480ms-synth.mp4"  # 12 frames at 25 fps
        assert (seq / "frames" / name).is_file()
        right = tmp_path / "synth" / "right" / seq.name / "frames" / name
        assert right.is_file()
        truth = load_truth(seq / "gt.npz")
        ids = truth.arrays["blob_ids"]
        assert ids.size >= 20
        for png, t in (("icgstartseg.png", 0), ("icgendseg.png", 11)):
            seg = cv.imread(str(seq / "segmentation" / png), cv.IMREAD_GRAYSCALE)
            contours, _ = cv.findContours(seg, cv.RETR_TREE, cv.CHAIN_APPROX_SIMPLE)
            centres = sorted((x + w // 2, y + h // 2) for x, y, w, h in map(cv.boundingRect, contours))
            visible = ids[~truth.occluded[t, ids]]
            expect = sorted(tuple(int(v) for v in p) for p in np.round(truth.tracks_xy[t, visible]).astype(int))
            assert centres == expect
        cap = cv.VideoCapture(str(seq / "frames" / name))
        n = 0
        while cap.read()[0]:
            n += 1
        cap.release()
        assert n == 12


def test_truth_file_round_trip_masks_and_disparity(tmp_path):
    from amfst_cv.synth import load_truth, save_truth, truth_arrays

    clip = SyntheticClip(SynthConfig.small(seed=2, n_frames=20))
    save_truth(tmp_path / "gt.npz", truth_arrays(clip))
    truth = load_truth(tmp_path / "gt.npz")
    np.testing.assert_array_equal(truth.tracks_xy, clip.tracks_xy)
    np.testing.assert_array_equal(truth.occluded, clip.occluded)
    with_tool = [t for t in range(20) if clip.mask(t).any()]
    assert with_tool
    for t in (0, with_tool[len(with_tool) // 2]):
        np.testing.assert_array_equal(truth.mask(t), clip.mask(t))
        np.testing.assert_allclose(truth.disparity(t), clip.disparity(t), atol=0.15)


def test_load_truth_rejects_other_files(tmp_path):
    from amfst_cv.synth import load_truth

    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(InputError, match="not an amfst_cv.synth"):
        load_truth(tmp_path / "x.npz")
    with pytest.raises(InputError, match="no synthetic truth"):
        load_truth(tmp_path / "missing.npz")


def test_stir_loader_reads_the_layout(tmp_path):
    stir = pytest.importorskip("amfst_cv.evaluation.stir")
    from amfst_cv.synth import write_stir_layout

    write_stir_layout(tmp_path, [3], base_config=SynthConfig.small(n_frames=10))
    clips = stir.discover_stir_clips(tmp_path)
    assert len(clips) == 1
    loaded = stir.load_stir_clip(clips[0])
    assert loaded.n_frames == 10 and tuple(loaded.size_wh) == (160, 128)
    assert loaded.calibration.baseline_mm == pytest.approx(4.14)
    assert loaded.dense_truth is not None and loaded.dense_truth.tracks_xy.shape == (10, 64, 2)


def test_default_two_passes_and_chain_lk_is_dragged_by_the_instrument():
    """Hard but fair: frame-to-frame LK follows visible tissue to < 1 px but loses once-occluded points."""
    from amfst_cv.flow import LKConfig, make_flow

    clip = SyntheticClip(SynthConfig.small(seed=0))
    present = np.array([clip.mask(t).any() for t in range(clip.n_frames)])
    assert np.count_nonzero(present[1:] & ~present[:-1]) == 2
    flow = make_flow("lk", config=LKConfig(preprocess="normalized"))
    prev = flow.prepare(clip.frame(0))
    pts = clip.query_xy.copy()
    for t in range(1, clip.n_frames):
        cur = flow.prepare(clip.frame(t))
        pts, _ = flow.track(prev, cur, pts)
        prev = cur
    err = np.linalg.norm(pts - clip.tracks_xy[-1], axis=1)
    once = clip.occluded.any(0)
    assert 5 <= once.sum() <= len(once) - 5
    assert np.median(err[~once]) < 1.0
    assert np.median(err[once]) > 5.0


def test_noise_seed_changes_the_noise_alone():
    base = SyntheticClip(SynthConfig.small(seed=4, n_frames=3))
    same = SyntheticClip(SynthConfig.small(seed=4, n_frames=3, noise_seed=4))
    other = SyntheticClip(SynthConfig.small(seed=4, n_frames=3, noise_seed=9))
    np.testing.assert_array_equal(base.frame(2), same.frame(2))  # None means the clip's seed
    np.testing.assert_array_equal(base.texture_map(2), other.texture_map(2))  # the same scene and motion
    diff = base.frame(2).astype(int) - other.frame(2).astype(int)
    assert 0.5 < np.abs(diff).mean() < 5.0  # only sensor noise (sigma 2.5) differs
    with pytest.raises(ValueError, match="noise_seed must be None or an int >= 0"):
        SynthConfig.small(noise_seed=-1)
