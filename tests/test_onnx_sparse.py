"""onnx-sparse: SENDD-like encoder + point graph; a known shift recovered by the trackers, encoder caching."""
from __future__ import annotations

import cv2 as cv
import numpy as np
import pytest
from onnx_graphs import save, sparse_encoder_model, sparse_points_model

from amfst_cv.errors import InputError
from amfst_cv.flow import OnnxSparseConfig, OnnxSparseFlow
from amfst_cv.tracking import make_tracker

SHIFT_XY = np.float32([1.25, -0.5])  # pattern motion per frame, pixels
FRAMES = 8
# The tiny point graph moves points by the shift of the feature maps' intensity centroid; for a
# pattern translated on black by bilinear warping the centroid moves with it, up to the rounding
# of the warped frame to uint8 (measured 0.0144 px at most on this 12-frame clip).
TOL_PX = 0.02


def _clip(h=100, w=124, n=FRAMES, seed=0):
    """A 28x28 random texture on black, translated by SHIFT_XY per frame; returns frames and the patch box."""
    rng = np.random.default_rng(seed)
    base = np.zeros((h, w, 3), np.uint8)
    base[40:68, 30:58] = rng.integers(60, 256, (28, 28, 3), dtype=np.uint8)
    frames = []
    for t in range(n):
        m = np.float32([[1, 0, SHIFT_XY[0] * t], [0, 1, SHIFT_XY[1] * t]])
        frames.append(cv.warpAffine(base, m, (w, h), flags=cv.INTER_LINEAR, borderValue=0))
    return frames


def _query(n=12, seed=3):
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(32, 56, n), rng.uniform(42, 66, n)], axis=1).astype(np.float32)


@pytest.fixture
def model_paths(tmp_path):
    enc = save(sparse_encoder_model(strides=(2, 4)), tmp_path / "encoder.onnx")
    pts = save(sparse_points_model(strides=(2, 4)), tmp_path / "points.onnx")
    return enc, pts


def test_pair_recovers_the_shift_and_counts_runs(model_paths):
    assert (OnnxSparseFlow(*model_paths).config.refine, OnnxSparseFlow(*model_paths).config.min_confidence) \
        == ("none", 0.5)   # a user's models are used as they are
    flow = OnnxSparseFlow(*model_paths)
    assert flow.feature_names == ("feat_s2", "feat_s4")
    frames = _clip(n=4)
    a, c = flow.prepare(frames[0]), flow.prepare(frames[3])
    assert a.maps["feat_s2"].shape == (1, 3, 52, 64)  # 100x124 padded to 104x128, pooled by 2
    q = _query()
    out, valid = flow.track(a, c, q)
    np.testing.assert_allclose(out, q + 3 * SHIFT_XY, atol=TOL_PX)
    assert valid.all()
    back, _ = flow.track(c, a, out)
    np.testing.assert_allclose(back, q, atol=TOL_PX)
    assert (flow.encoder_runs, flow.points_runs) == (2, 2)


@pytest.mark.parametrize("spec, k", [("amfst", 4), ("mfst", 4)])
def test_tracker_recovers_shift_and_never_reruns_the_encoder(model_paths, spec, k):
    flow = OnnxSparseFlow(*model_paths)
    tracker = make_tracker(spec, k=k, flow=flow)
    frames = _clip()
    q = _query()
    step = tracker.init(frames[0], q)
    track_calls = 0
    for t, frame in enumerate(frames[1:], start=1):
        step = tracker.track(frame)
        track_calls += step.flow_calls
        assert step.prepare_calls == 1
        assert step.visible.all(), f"frame {t}: {np.flatnonzero(~step.visible)} lost"
        np.testing.assert_allclose(step.positions_xy, q + t * SHIFT_XY, atol=TOL_PX)
    assert flow.encoder_runs == FRAMES          # one encoder run per frame ...
    assert flow.points_runs == track_calls      # ... while every back-check ran the point graph
    assert track_calls > 2 * (FRAMES - 1)       # more than one forward-backward pair per frame
    assert len(step.candidate_frames) == k


def test_low_confidence_marks_points_invalid(tmp_path):
    enc = save(sparse_encoder_model(), tmp_path / "e.onnx")
    pts = save(sparse_points_model(confidence_value=0.3), tmp_path / "p.onnx")
    frames = _clip(n=2)
    for threshold, expect in ((0.5, False), (0.25, True)):
        flow = OnnxSparseFlow(enc, pts, config=OnnxSparseConfig(min_confidence=threshold))
        _, valid = flow.track(flow.prepare(frames[0]), flow.prepare(frames[1]), _query())
        assert valid.all() == expect and valid.any() == expect


def test_point_graph_without_confidence(tmp_path):
    enc = save(sparse_encoder_model(), tmp_path / "e.onnx")
    pts = save(sparse_points_model(confidence=False, bias_xy=(0.5, 0.0)), tmp_path / "p.onnx")
    flow = OnnxSparseFlow(enc, pts)
    frames = _clip(n=2)
    out, valid = flow.track(flow.prepare(frames[0]), flow.prepare(frames[1]), _query())
    np.testing.assert_allclose(out, _query() + SHIFT_XY + np.float32([0.5, 0.0]), atol=TOL_PX)
    assert valid.all()


def test_fixed_size_encoder_maps_points_to_model_pixels(tmp_path):
    # encoder at 50x62 for 100x124 frames (scale 1/2): the point graph works in model pixels
    enc = save(sparse_encoder_model(strides=(2,), fixed_hw=(50, 62)), tmp_path / "e.onnx")
    pts = save(sparse_points_model(strides=(2,)), tmp_path / "p.onnx")
    flow = OnnxSparseFlow(enc, pts)
    assert flow.input_size_hw == (50, 62)
    frames = _clip(n=5)
    out, valid = flow.track(flow.prepare(frames[0]), flow.prepare(frames[4]), _query())
    # area resampling by 2 keeps the centroid up to the pattern's sub-pixel phase: 0.05 px
    np.testing.assert_allclose(out, _query() + 4 * SHIFT_XY, atol=0.05)
    assert valid.all()


@pytest.mark.parametrize("encoder, points, match", [
    (sparse_encoder_model(strides=(2,)), sparse_points_model(strides=(2, 4)),
     r"points\.onnx does not fit encoder encoder\.onnx: the encoder outputs feat_s2, .*unexpected dst_feat_s4"),
    (sparse_encoder_model(strides=(2, 4, 8)), sparse_points_model(strides=(2, 4)),
     r"missing dst_feat_s8, src_feat_s8"),
    (sparse_encoder_model(), sparse_points_model(drop_dst=(4,)),
     r"sparse-points contract: .*feature feat_s4 has a src_feat_s4 input but no dst_feat_s4 input"),
    (sparse_encoder_model(input_rank=3), sparse_points_model(),
     r"encoder\.onnx does not fit the sparse-encoder contract: .*input image has rank 3, expected 4"),
    (sparse_encoder_model(input_name="frame"), sparse_points_model(), r"no input named image \(or input, img\)"),
    (sparse_encoder_model(), sparse_points_model(points_dtype="float64"),
     "input src_points has dtype float64, expected float32"),
    (sparse_encoder_model(), sparse_points_model(output_name="points"), "no output named dst_points"),
])
def test_mismatched_models_are_clear_input_errors(tmp_path, encoder, points, match):
    enc = save(encoder, tmp_path / "encoder.onnx")
    pts = save(points, tmp_path / "points.onnx")
    with pytest.raises(InputError, match=match):
        OnnxSparseFlow(enc, pts)


def test_built_by_name_with_a_config_mapping(model_paths):
    enc, pts = model_paths
    tracker = make_tracker("amfst", k=3, flow="onnx-sparse",
                           flow_config={"encoder_path": str(enc), "points_path": str(pts), "pad_multiple_px": 16})
    assert isinstance(tracker.flow, OnnxSparseFlow)
    assert tracker.flow.config.pad_multiple_px == 16
    with pytest.raises(ValueError, match="no points model; give points_path"):
        OnnxSparseFlow(enc)
