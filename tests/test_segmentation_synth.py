"""The whole stereo path on a synthetic clip with truth: depth -> prompts -> mask -> tracker."""
from __future__ import annotations

import numpy as np
import pytest

from amfst_cv.evaluation.track_metrics import track_metrics
from amfst_cv.segmentation import ClassicalConfig, ClassicalSegmenter, depth_prompts
from amfst_cv.stereo import SGBMConfig, SGBMDisparity, StereoDepth, depth_from_disparity
from amfst_cv.synth import SynthConfig, SyntheticClip
from amfst_cv.pipeline import track_video
from amfst_cv.tracking import make_tracker

W, H, N_FRAMES = 256, 192, 48
# the clip's largest disparity is 84 px (instrument at its nearest); SGBM must search beyond it
SGBM = SGBMConfig(num_disparities_px=96, p1_penalty=200.0, p2_penalty=800.0)


def _iou(a, b):
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


@pytest.fixture(scope="module")
def scene():
    cfg = SynthConfig.small(seed=0, width_px=W, height_px=H, n_frames=N_FRAMES)
    clip = SyntheticClip(cfg)
    focal_px = cfg.focal_frac * W
    stereo = StereoDepth(SGBMDisparity(SGBM), focal_px=focal_px, baseline_mm=cfg.baseline_mm)
    frames = [clip.frame(t) for t in range(N_FRAMES)]
    truth = [clip.mask(t) for t in range(N_FRAMES)]
    depths = [stereo.compute(frames[t], clip.right_frame(t)).depth_mm for t in range(N_FRAMES)]
    # the CLI path: prompts from frame 0 (no instrument there), then the segmenter with each frame's depth
    seg = ClassicalSegmenter(ClassicalConfig(work_width_px=W))
    masks = [seg.init(frames[0], prompts=depth_prompts(depths[0]), depth_mm=depths[0])]
    masks += [seg.segment(frames[t], depth_mm=depths[t]) for t in range(1, N_FRAMES)]
    tool_frames = [t for t in range(N_FRAMES) if truth[t].any()]
    return dict(clip=clip, cfg=cfg, focal_px=focal_px, frames=frames, truth=truth, depths=depths, masks=masks,
                tool_frames=tool_frames)


def test_true_depth_gives_instrument_prompts(scene):
    clip, t = scene["clip"], scene["tool_frames"][len(scene["tool_frames"]) // 3]
    depth = depth_from_disparity(clip.disparity(t), focal_px=scene["focal_px"], baseline_mm=scene["cfg"].baseline_mm)
    prompts = depth_prompts(depth)
    assert _iou(prompts.near_mask, scene["truth"][t]) > 0.9  # measured 0.97
    xy = prompts.positive_xy.astype(int)
    assert len(xy) == 3 and scene["truth"][t][xy[:, 1], xy[:, 0]].all()


def test_sgbm_depth_gives_instrument_prompts(scene):
    t = int(np.argmax([m.sum() for m in scene["truth"]]))  # the frame where the instrument is largest
    prompts = depth_prompts(scene["depths"][t])
    assert not prompts.empty
    # measured: IoU 0.71, two of the three medoids on the instrument (SGBM fattens its edges)
    assert _iou(prompts.near_mask, scene["truth"][t]) > 0.5
    xy = prompts.positive_xy.astype(int)
    assert scene["truth"][t][xy[:, 1], xy[:, 0]].mean() >= 2 / 3


def test_frame0_without_instrument_has_no_prompts(scene):
    assert not scene["truth"][0].any()
    assert depth_prompts(scene["depths"][0]).empty


def test_pipeline_masks_against_truth(scene):
    ious = [_iou(scene["masks"][t], scene["truth"][t]) for t in scene["tool_frames"]]
    empty = [t for t in range(N_FRAMES) if not scene["truth"][t].any()]
    false_px = np.mean([scene["masks"][t].mean() for t in empty])
    # measured: mean IoU 0.56 over the frames with the instrument (entering/leaving frames score low),
    # 0.34 % of the pixels marked on the instrument-free frames (masks propagated into them)
    assert np.mean(ious) > 0.45
    assert false_px < 0.01


def _occluded_mee(scene, name, k, config, masks, flow_config=None):
    clip = scene["clip"]
    tracker = make_tracker(name, k=k, config=config, flow_config=flow_config)
    tracks = track_video(scene["frames"], clip.query_xy, tracker, masks=masks)
    metrics = track_metrics(tracks.positions_xy, tracks.visible, clip.tracks_xy, clip.occluded, (H, W))
    assert metrics.n_once_occluded >= 10
    return metrics.occluded_end_mee_px


# The mask's effect where occlusion is otherwise detected by forward-backward consistency alone:
# the checks beyond the paper (LK's residual check, motion coherence, neighbours guess) off.
# measured once-occluded end MEE without -> with the pipeline's masks: chain 46.1 -> 13.7 px;
# A-MFST4, forward-backward only, 11.6 -> 2.7 px
@pytest.mark.parametrize("name,k,config,margin", [
    ("chain", 1, None, 0.7),
    ("amfst", 4, {"initial_guess": "latest", "coherence_px": 0.0, "wide_recovery": False, "second_guess_px": 0.0,
                  "hidden_follows_guess": False, "assign_from": "chosen"}, 0.5)])
def test_mask_lowers_once_occluded_error(scene, name, k, config, margin):
    fb_only = {"max_residual": None}
    without = _occluded_mee(scene, name, k, config, None, fb_only)
    with_mask = _occluded_mee(scene, name, k, config, scene["masks"], fb_only)
    assert with_mask < margin * without


def test_mask_does_not_hurt_the_default_amfst(scene):
    # the default A-MFST4 is already at 0.38 px on this clip without a mask (0.37 px with)
    without = _occluded_mee(scene, "amfst", 4, None, None)
    with_mask = _occluded_mee(scene, "amfst", 4, None, scene["masks"])
    assert with_mask <= without + 0.5
