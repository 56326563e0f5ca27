"""Classical segmenter: CholecSeg8k instrument IoU, a synthetic shaft, propagation, validation."""
from __future__ import annotations

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.segmentation import (ClassicalConfig, ClassicalSegmenter, NoSegmenter, available_segmenters,
                                   make_segmenter, merge_collinear_segments, segment_frames, shaft_hypotheses)
from amfst_cv.segmentation.classical import refine_by_colour

from conftest import SHARED_DATA

CHOLEC_FRAMES = range(561, 597)
TUNING_FRAMES = range(561, 573)  # the defaults were chosen on these 12 frames (and synthetic clips); the rest are held out


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def _cholec_ious(folder, config: ClassicalConfig | None = None) -> np.ndarray:
    """Per-frame IoU of one run of the segmenter over the 36 frames (classes 31 + 32, the instruments)."""
    seg = ClassicalSegmenter(config)
    ious = []
    for i, n in enumerate(CHOLEC_FRAMES):
        frame = cv.imread(str(folder / f"frame_{n}_endo.png"))
        labels = cv.imread(str(folder / f"frame_{n}_endo_watershed_mask.png"))[..., 0]
        truth = (labels == 31) | (labels == 32)  # grasper, L-hook
        mask = seg.init(frame) if i == 0 else seg.segment(frame)
        assert mask.shape == truth.shape and mask.dtype == bool
        ious.append(_iou(mask, truth))
    return np.array(ious)


@pytest.fixture(scope="module")
def cholec_folder():
    folder = SHARED_DATA / "cholecseg8k_clip" / "frames"
    if not folder.is_dir():
        pytest.skip(f"needs the third-party data folder {folder} (present in CI, absent in a fresh clone)")
    return folder


@pytest.fixture(scope="module")
def cholec_ious(cholec_folder):
    return _cholec_ious(cholec_folder)


def test_cholecseg8k_instrument_iou(cholec_ious):
    # measured at the defaults: mean 0.719 on all 36 frames, 0.742 on the tuning frames, 0.707 held out; min 0.48
    assert cholec_ious.mean() >= 0.65
    assert cholec_ious[:len(TUNING_FRAMES)].mean() >= 0.65
    assert cholec_ious.min() >= 0.3


def test_cholecseg8k_held_out_iou_meets_the_target(cholec_ious):
    """SPEC 9: IoU >= 0.65 on the CholecSeg8k frames not used for tuning (573-596)."""
    held_out = cholec_ious[len(TUNING_FRAMES):]
    assert len(held_out) == 24
    assert held_out.mean() >= 0.65


def test_held_out_target_needs_the_colour_refinement(cholec_folder):
    # the same run without the refinement (and with it, no dilation: the old default was 2 px) misses the target
    ious = _cholec_ious(cholec_folder, ClassicalConfig(refine_iterations=0))
    assert ious[len(TUNING_FRAMES):].mean() < 0.65


def _synthetic_scene(seed: int, shaft_xy=((60, 200), (260, 60)), width_px=14):
    """Red-yellow tissue texture with a grey metal shaft drawn on it."""
    rng = np.random.default_rng(seed)
    h, w = 240, 320
    noise = cv.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 6)
    noise = (noise - noise.min()) / (noise.max() - noise.min())
    frame = np.empty((h, w, 3), np.uint8)
    frame[..., 0] = 40 + 30 * noise        # B
    frame[..., 1] = 50 + 90 * noise        # G
    frame[..., 2] = 150 + 90 * noise       # R: reddish to yellow tissue
    truth = np.zeros((h, w), np.uint8)
    cv.line(truth, shaft_xy[0], shaft_xy[1], 1, width_px)
    shade = (110 + 60 * noise).astype(np.uint8)
    for c in range(3):
        frame[..., c] = np.where(truth > 0, shade, frame[..., c])
    return frame, truth.astype(bool)


def test_synthetic_shaft_is_found():
    frame, truth = _synthetic_scene(1)
    mask = ClassicalSegmenter(ClassicalConfig(work_width_px=320)).init(frame)
    assert _iou(mask, truth) > 0.7


def test_tissue_only_gives_empty_mask():
    frame, _ = _synthetic_scene(2, shaft_xy=((0, 0), (0, 0)), width_px=1)
    frame[0:3, 0:3] = frame[5, 5]  # remove the 1-pixel dot
    mask = ClassicalSegmenter(ClassicalConfig(work_width_px=320)).init(frame)
    assert mask.sum() == 0


def test_previous_mask_is_propagated_with_flow_when_detection_fails():
    frame, truth = _synthetic_scene(3)
    seg = ClassicalSegmenter(ClassicalConfig(work_width_px=320, keep_previous_frames=2))
    first = seg.init(frame)
    blank, _ = _synthetic_scene(3, shaft_xy=((0, 0), (0, 0)), width_px=1)
    # a frame where the shaft edges are gone (heavy blur stand-in): the previous mask is carried over
    second = seg.segment(blank, prev_flow=np.zeros((*frame.shape[:2], 2), np.float32))
    assert _iou(second, first) > 0.95
    seg.segment(blank)
    assert seg.segment(blank).sum() == 0  # kept for at most keep_previous_frames frames


def test_depth_cue_adds_near_pixels():
    frame, _ = _synthetic_scene(4, shaft_xy=((0, 0), (0, 0)), width_px=1)
    depth = np.full(frame.shape[:2], 100.0, np.float32)
    depth[100:140, 150:220] = 40.0
    seg = ClassicalSegmenter(ClassicalConfig(work_width_px=320, depth_max_mm=60.0, fov_margin_px=0))
    mask = seg.init(frame, depth_mm=depth)
    assert _iou(mask, depth < 60.0) > 0.8


def test_merge_and_pairs_pure_functions():
    pieces = np.array([[0, 0, 40, 0], [45, 0.5, 90, 1.0], [0, 30, 90, 30]], np.float32)
    merged = merge_collinear_segments(pieces, angle_tol_deg=3.0, offset_px=2.0, gap_px=10.0)
    lengths = np.sort(np.hypot(merged[:, 2] - merged[:, 0], merged[:, 3] - merged[:, 1]))
    assert merged.shape == (2, 4)
    assert lengths[0] == pytest.approx(90.0, abs=0.1) and lengths[1] == pytest.approx(90.0, abs=0.1)
    pair = np.array([[0, 0, 100, 0], [0, 12, 100, 12]], np.float32)
    assert len(shaft_hypotheses(pair, parallel_tol_deg=5, min_width_px=2, max_width_px=20)) == 1
    assert len(shaft_hypotheses(pair, parallel_tol_deg=5, min_width_px=2, max_width_px=10)) == 0
    in_a_row = np.array([[0, 0, 40, 0], [60, 5, 100, 5]], np.float32)
    assert len(shaft_hypotheses(in_a_row, parallel_tol_deg=5, min_width_px=2, max_width_px=20)) == 0


def test_registry_and_validation():
    assert {"none", "classical"} <= set(available_segmenters())
    assert isinstance(make_segmenter("classical"), ClassicalSegmenter)
    frame, _ = _synthetic_scene(5)
    assert not make_segmenter("none").init(frame).any()
    masks = list(segment_frames([frame, frame], NoSegmenter()))
    assert len(masks) == 2 and masks[0].shape == frame.shape[:2]
    with pytest.raises(ValueError, match="unknown segmenter 'nope'"):
        make_segmenter("nope")
    with pytest.raises(ValueError, match="unknown key"):
        ClassicalConfig.from_dict({"grey_chroma": 3})
    seg = ClassicalSegmenter()
    seg.init(frame)
    with pytest.raises(ValueError, match="sequence started at 320x240"):
        seg.segment(frame[:100])
    with pytest.raises(ValueError, match="depth_mm must have shape"):
        seg.segment(frame, depth_mm=np.zeros((5, 5), np.float32))


def test_extend_shaft_follows_the_grey_bar_and_stops():
    from amfst_cv.segmentation.classical import extend_shaft

    grey = np.zeros((100, 200), bool)
    grey[40:60, 20:180] = True  # a grey bar from x = 20 to 179
    hull = np.array([[[80, 42]], [[120, 42]], [[120, 57]], [[80, 57]]], np.int32)  # edges found on 40 px only
    rect = extend_shaft(hull, grey, np.ones_like(grey), step_px=8.0, min_fraction=0.6, max_steps=50)
    xs = rect.reshape(-1, 2)[:, 0]
    assert 12 <= xs.min() <= 28 and 172 <= xs.max() <= 188  # within one step of the bar's ends
    rect = extend_shaft(hull, grey, np.ones_like(grey), step_px=8.0, min_fraction=0.6, max_steps=2)
    assert rect.reshape(-1, 2)[:, 0].max() <= 120 + 2 * 8 + 1


def _refine_kwargs(config: ClassicalConfig) -> dict:
    names = ("iterations", "grow_px", "ring_inner_px", "ring_outer_px", "lightness_bin_lab", "ab_bin_lab",
             "blur_sigma_px", "min_probability", "close_px")
    return {name: getattr(config, f"refine_{name}") for name in names}


def _metal_bar_lab():
    """A Lab image: reddish tissue, a 20 px dark metal bar with a bright highlight stripe along its axis."""
    rng = np.random.default_rng(0)
    lab = np.empty((120, 200, 3), np.uint8)
    lab[...] = (150, 170, 160)
    truth = np.zeros((120, 200), np.uint8)
    truth[50:70, 20:180] = 1
    lab[truth > 0] = (90, 132, 130)
    lab[57:63, 20:180] = (200, 128, 128)
    lab = np.clip(lab.astype(int) + rng.integers(-3, 4, lab.shape), 0, 255).astype(np.uint8)
    return lab, truth


def test_colour_refinement_trims_a_coarse_mask_and_fails_when_disabled():
    lab, truth = _metal_bar_lab()
    coarse = cv.dilate(truth, np.ones((9, 9), np.uint8))  # a hull that spills 4 px into the tissue
    valid = np.ones_like(truth)
    kwargs = _refine_kwargs(ClassicalConfig())
    assert _iou(coarse > 0, truth > 0) < 0.7
    refined = refine_by_colour(lab, coarse, valid, **kwargs)
    assert refined.dtype == np.uint8 and refined.shape == truth.shape
    assert _iou(refined > 0, truth > 0) > 0.95
    off = refine_by_colour(lab, coarse, valid, **{**kwargs, "iterations": 0})
    assert _iou(off > 0, truth > 0) < 0.7
    assert not refine_by_colour(lab, np.zeros_like(truth), valid, **kwargs).any()


def test_colour_memory_rescues_a_frame_with_poor_hulls():
    lab, truth = _metal_bar_lab()
    valid = np.ones_like(truth)
    poor = np.zeros_like(truth)
    poor[57:63, 20:180] = 1  # only the highlight stripe was found: its own model has no dark metal
    kwargs = _refine_kwargs(ClassicalConfig())
    weight = ClassicalConfig().refine_memory_weight
    assert weight > 0
    alone = refine_by_colour(lab, poor, valid, **kwargs)
    assert _iou(alone > 0, truth > 0) < 0.5
    for w, expect_good in ((weight, True), (0.0, False)):  # with the memory disabled the frame stays poor
        memory: dict = {}
        refine_by_colour(lab, truth, valid, memory=memory, memory_weight=w, **kwargs)  # a good previous frame
        assert memory["model"][0].shape == memory["model"][1].shape
        after = refine_by_colour(lab, poor, valid, memory=memory, memory_weight=w, **kwargs)
        assert (_iou(after > 0, truth > 0) > 0.9) == expect_good


def test_near_mask_is_dilated_by_depth_dilate_px():
    frame, _ = _synthetic_scene(4, shaft_xy=((0, 0), (0, 0)), width_px=1)
    depth = np.full(frame.shape[:2], 100.0, np.float32)
    depth[100:140, 150:220] = 40.0
    near = depth < 60.0
    for r in (0, 3):
        cfg = ClassicalConfig(work_width_px=320, depth_max_mm=60.0, fov_margin_px=0, depth_dilate_px=r)
        mask = ClassicalSegmenter(cfg).init(frame, depth_mm=depth)
        assert mask[cv.erode(near.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0].all()  # (the opening rounds corners)
        ring = cv.dilate(near.astype(np.uint8), cv.getStructuringElement(cv.MORPH_ELLIPSE, (7, 7))) > 0
        assert (mask[ring & ~near].mean() > 0.9) == (r == 3)
        assert not mask[~cv.dilate(ring.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)].any()


def test_refine_config_validation():
    with pytest.raises(ValueError, match="refine_ring_outer_px must exceed"):
        ClassicalConfig(refine_ring_inner_px=8, refine_ring_outer_px=8)
    with pytest.raises(ValueError, match="power of two"):
        ClassicalConfig(refine_ab_bin_lab=6)
    with pytest.raises(ValueError, match="refine_memory_weight"):
        ClassicalConfig(refine_memory_weight=1.5)
    with pytest.raises(ValueError, match="depth_dilate_px"):
        ClassicalConfig(depth_dilate_px=-1)


def test_propagation_moves_the_previous_mask_along_the_flow():
    """The carried-over mask follows prev_flow (frame t-1 -> t): +20 px in x moves it 20 px right, not left."""
    frame, _ = _synthetic_scene(3)
    seg = ClassicalSegmenter(ClassicalConfig(work_width_px=320, keep_previous_frames=2, propagate_with_flow=True))
    first = seg.init(frame)
    assert first.any()
    blank, _ = _synthetic_scene(3, shaft_xy=((0, 0), (0, 0)), width_px=1)
    flow = np.zeros((*frame.shape[:2], 2), np.float32)
    flow[..., 0] = 20.0
    second = seg.segment(blank, prev_flow=flow)
    moved = np.zeros_like(first)
    moved[:, 20:] = first[:, :-20]
    assert _iou(second, moved) > 0.9
    assert _iou(second, first) < _iou(second, moved) - 0.1
