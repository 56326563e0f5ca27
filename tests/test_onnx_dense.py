"""onnx-dense: RAFT-style flow graphs with known flow, padding, fixed-size rescaling, wrong signatures."""
from __future__ import annotations

import cv2 as cv
import numpy as np
import pytest
from onnx_graphs import dense_flow_model, save, signature_model

from amfst_cv.errors import InputError
from amfst_cv.flow import OnnxDenseConfig, OnnxDenseFlow, make_flow
from amfst_cv.tracking import make_tracker

TOL_PX = 1e-3  # float32 arithmetic; sampling a constant field is exact
# sample_bilinear uses cv.remap, whose bilinear weights are quantised to 1/32 pixel (INTER_BITS = 5):
# sampling c0 + gx x + gy y is exact up to (|gx| + |gy|) / 32 pixels.
REMAP_STEP_PX = 1.0 / 32.0


def _affine_tol(*slopes: float) -> float:
    return TOL_PX + REMAP_STEP_PX * sum(abs(g) for g in slopes)


def _frame(h, w, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def _points(h, w, n=20, seed=1, margin=2.0):
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(margin, w - 1 - margin, n), rng.uniform(margin, h - 1 - margin, n)],
                    axis=1).astype(np.float32)


def _backend(tmp_path, model, **config):
    path = save(model, tmp_path / "flow.onnx")
    return OnnxDenseFlow(path, config=OnnxDenseConfig(**config))


def test_constant_flow_on_a_frame_that_needs_padding(tmp_path):
    # the graph fails unless H and W are multiples of 8: 50x70 must be padded to 56x72
    flow = _backend(tmp_path, dense_flow_model(u=(2.5, 0, 0), v=(-1.25, 0, 0), multiple=8))
    a, b = flow.prepare(_frame(50, 70)), flow.prepare(_frame(50, 70, 1))
    assert a.tensor.shape == (1, 3, 56, 72) and a.shape_hw == (50, 70)
    pts = _points(50, 70, margin=3.0)
    out, valid = flow.track(a, b, pts)
    assert out.dtype == np.float32 and out.shape == pts.shape
    np.testing.assert_allclose(out, pts + np.float32([2.5, -1.25]), atol=TOL_PX)
    assert valid.all()
    assert flow.model_runs == 1


def test_affine_flow_keeps_frame_coordinates(tmp_path):
    u, v = (1.0, 0.02, -0.01), (-0.5, 0.005, 0.03)
    flow = _backend(tmp_path, dense_flow_model(u=u, v=v))
    a, b = flow.prepare(_frame(60, 90)), flow.prepare(_frame(60, 90))
    pts = _points(60, 90, margin=4.0)
    out, valid = flow.track(a, b, pts)
    x, y = pts[:, 0], pts[:, 1]
    want = np.stack([x + u[0] + u[1] * x + u[2] * y, y + v[0] + v[1] * x + v[2] * y], axis=1)
    np.testing.assert_allclose(out[:, 0], want[:, 0], atol=_affine_tol(u[1], u[2]))
    np.testing.assert_allclose(out[:, 1], want[:, 1], atol=_affine_tol(v[1], v[2]))
    assert valid.all()


def test_flow_list_output_uses_the_last_element(tmp_path):
    # earlier outputs are half the final flow: using them would move points by 1.5, not 3
    flow = _backend(tmp_path, dense_flow_model(u=(3.0, 0, 0), extra_outputs=3, output_name="flow_up"))
    f = flow.prepare(_frame(32, 40))
    out, _ = flow.track(f, f, np.float32([[10, 10]]))
    np.testing.assert_allclose(out, [[13.0, 10.0]], atol=TOL_PX)


def test_rgb_order_and_0_255_range(tmp_path):
    # u += 3 * mean(R) / 255: 3 px for a pure-red BGR frame, 0 for a pure-blue one
    flow = _backend(tmp_path, dense_flow_model(u_per_red=3.0))
    red = np.zeros((16, 24, 3), np.uint8)
    red[..., 2] = 255
    blue = np.zeros((16, 24, 3), np.uint8)
    blue[..., 0] = 255
    pts = np.float32([[5, 5]])
    out_red, _ = flow.track(flow.prepare(red), flow.prepare(red), pts)
    out_blue, _ = flow.track(flow.prepare(blue), flow.prepare(blue), pts)
    np.testing.assert_allclose(out_red, [[8.0, 5.0]], atol=TOL_PX)
    np.testing.assert_allclose(out_blue, [[5.0, 5.0]], atol=TOL_PX)


def test_fixed_model_size_rescales_u_and_v(tmp_path):
    # model runs at 32x48 (HxW); frames are 64x72: u scales by 72/48 = 1.5, v by 64/32 = 2
    flow = _backend(tmp_path, dense_flow_model(u=(2.0, 0, 0), v=(-1.0, 0, 0), fixed_hw=(32, 48)))
    assert flow.input_size_hw == (32, 48)
    a, b = flow.prepare(_frame(64, 72)), flow.prepare(_frame(64, 72, 2))
    assert a.tensor.shape == (1, 3, 32, 48)
    pts = _points(64, 72, margin=6.0)
    out, valid = flow.track(a, b, pts)
    np.testing.assert_allclose(out, pts + np.float32([3.0, -2.0]), atol=TOL_PX)
    assert valid.all()


def test_fixed_model_size_affine_flow_maps_pixel_centres(tmp_path):
    # u_in = 0.1 x_in on the 32x48 grid; frame x maps to x_in = (x + 0.5) * 48/72 - 0.5
    flow = _backend(tmp_path, dense_flow_model(u=(0.0, 0.1, 0.0), fixed_hw=(32, 48)))
    a = flow.prepare(_frame(64, 72))
    pts = _points(64, 72, margin=3.0)
    out, _ = flow.track(a, a, pts)
    x_in = (pts[:, 0] + 0.5) * 48 / 72 - 0.5
    # slope in frame pixels: 0.1 (model) * 48/72 (x_in per x) * 72/48 (u rescale) = 0.1 per sampled model pixel
    np.testing.assert_allclose(out[:, 0], pts[:, 0] + 0.1 * x_in * 72 / 48, atol=_affine_tol(0.1 * 72 / 48))
    np.testing.assert_allclose(out[:, 1], pts[:, 1], atol=TOL_PX)


def test_input_size_option_resizes_for_a_dynamic_model(tmp_path):
    flow = _backend(tmp_path, dense_flow_model(u=(1.0, 0, 0), v=(1.0, 0, 0)), input_size_hw=(32, 40))
    a = flow.prepare(_frame(64, 80))
    assert a.tensor.shape == (1, 3, 32, 40)
    out, _ = flow.track(a, a, np.float32([[20, 30]]))
    np.testing.assert_allclose(out, [[22.0, 32.0]], atol=TOL_PX)


def test_fixed_size_conflicting_with_input_size_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match=r"fixed input size 32x48 \(HxW\), but input_size_hw is \(40, 48\)"):
        _backend(tmp_path, dense_flow_model(fixed_hw=(32, 48)), input_size_hw=(40, 48))


def test_points_leaving_the_frame_are_invalid(tmp_path):
    flow = _backend(tmp_path, dense_flow_model(u=(5.0, 0, 0)))
    f = flow.prepare(_frame(16, 24))
    out, valid = flow.track(f, f, np.float32([[3, 3], [20, 3]]))
    assert valid.tolist() == [True, False]
    np.testing.assert_allclose(out[1], [25.0, 3.0], atol=TOL_PX)


@pytest.mark.parametrize("model, match", [
    (dense_flow_model(input_names=("left", "right")), r"no input named image1"),
    (dense_flow_model(input_dtype="uint8"), "input image1 has dtype uint8, expected float32"),
    (signature_model([("image1", "float32", [1, 3, "H", "W"]), ("image2", "float32", [1, 3, "H", "W"])],
                     [("flow", "float32", [2, "H", "W"])]), "output flow has rank 3, expected 4"),
])
def test_wrong_signatures_are_clear_input_errors(tmp_path, model, match):
    with pytest.raises(InputError, match=r"flow\.onnx does not fit the dense-flow contract: .*" + match):
        _backend(tmp_path, model)


def test_missing_model_file_and_missing_path(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        OnnxDenseFlow(tmp_path / "raft.onnx")
    with pytest.raises(ValueError, match="no model file; give model_path"):
        OnnxDenseFlow()


def test_made_by_name_and_through_the_tracker_factory(tmp_path):
    path = save(dense_flow_model(u=(1.0, 0, 0)), tmp_path / "flow.onnx")
    flow = make_flow("onnx-dense", config=OnnxDenseConfig(model_path=str(path)))
    assert isinstance(flow, OnnxDenseFlow) and flow.name == "onnx-dense"
    tracker = make_tracker("chain", flow="onnx-dense",
                           flow_config={"model_path": str(path), "session": {"intra_op_threads": 1}})
    assert isinstance(tracker.flow, OnnxDenseFlow)
    assert tracker.flow.config.session.intra_op_threads == 1
    frames = [_frame(32, 40, s) for s in range(3)]
    step = tracker.init(frames[0], np.float32([[5, 5], [10, 20]]))
    for frame in frames[1:]:
        step = tracker.track(frame)
    # chain without fb: each frame adds the constant 1 px of u
    np.testing.assert_allclose(step.positions_xy, [[7, 5], [12, 20]], atol=TOL_PX)


@pytest.mark.parametrize("spec", ["amfst", "mfst"])
def test_tracker_on_an_image_dependent_flow_graph(tmp_path, spec):
    # the flow is the images' centroid motion: a pattern on black moving by `shift` per frame
    shift = np.float32([-0.75, 1.0])
    base = np.zeros((60, 84, 3), np.uint8)
    base[20:36, 30:50] = np.random.default_rng(5).integers(60, 256, (16, 20, 3), dtype=np.uint8)
    frames = [cv.warpAffine(base, np.float32([[1, 0, shift[0] * t], [0, 1, shift[1] * t]]), (84, 60),
                            flags=cv.INTER_LINEAR, borderValue=0) for t in range(6)]
    flow = _backend(tmp_path, dense_flow_model(centroid_shift=True))
    tracker = make_tracker(spec, k=4, flow=flow)
    q = np.float32([[32, 22], [40, 30], [47, 33]])
    step = tracker.init(frames[0], q)
    calls = 0
    for t, frame in enumerate(frames[1:], start=1):
        step = tracker.track(frame)
        calls += step.flow_calls
        assert step.visible.all()
        # uint8 rounding of the warped frames moves the centroid a little (measured 0.0011 px at most)
        np.testing.assert_allclose(step.positions_xy, q + t * shift, atol=0.01)
    assert flow.model_runs == calls > 2 * (len(frames) - 1)


def test_pinto_raft_input_names_0_and_1(tmp_path):
    """PINTO's RAFT exports, as OpenCV Zoo's raft.py feeds them, name the two images 0 and 1."""
    flow = _backend(tmp_path, dense_flow_model(u=(1.5, 0, 0), v=(0.5, 0, 0), input_names=("0", "1")))
    a, b = flow.prepare(_frame(48, 64)), flow.prepare(_frame(48, 64, 1))
    pts = _points(48, 64, margin=3.0)
    out, valid = flow.track(a, b, pts)
    np.testing.assert_allclose(out, pts + np.float32([1.5, 0.5]), atol=TOL_PX)
