"""ONNX disparity backend on tiny graphs with the real signatures (flow and disparity outputs)."""
from __future__ import annotations

import numpy as np
import pytest
from onnx_graphs import save, signature_model, stereo_flow_model

from amfst_cv import onnx as _onnx
from amfst_cv.errors import InputError
from amfst_cv.stereo import StereoDepth, make_disparity
from amfst_cv.stereo.onnx_disparity import ONNXDisparity, OnnxDisparityConfig

# cv.resize / float32 arithmetic: a constant disparity comes back exact to 1e-3 px
TOL_PX = 1e-3


def _pair(h=50, w=70, seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8), rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


def test_flow_graph_gives_minus_u_and_pads(tmp_path):
    # the graph fails unless H, W are multiples of 8: 50x70 is padded to 56x72 and cropped back
    path = save(stereo_flow_model(disparity=(6.5, 0.0, 0.0), output="flow"), tmp_path / "raft.onnx")
    backend = make_disparity("onnx", model_path=path)
    disp = backend.compute(*_pair())
    assert disp.shape == (50, 70) and disp.dtype == np.float32
    np.testing.assert_allclose(disp, 6.5, atol=TOL_PX)


def test_disparity_graph_with_left_right_names(tmp_path):
    model = stereo_flow_model(disparity=(3.0, 0.1, 0.0), output="disparity", input_names=("left", "right"))
    backend = ONNXDisparity(save(model, tmp_path / "stereo.onnx"))
    disp = backend.compute(*_pair(48, 64))
    xs = np.arange(64, dtype=np.float32)
    np.testing.assert_allclose(disp, np.broadcast_to(3.0 + 0.1 * xs, (48, 64)), atol=TOL_PX)


def test_fixed_size_model_rescales_disparity(tmp_path):
    # a 32x48 model on a 64x96 pair: disparity 5 model-px = 10 frame-px
    model = stereo_flow_model(disparity=(5.0, 0.0, 0.0), output="flow", fixed_hw=(32, 48))
    backend = ONNXDisparity(save(model, tmp_path / "fixed.onnx"))
    assert backend.input_size_hw == (32, 48)
    np.testing.assert_allclose(backend.compute(*_pair(64, 96)), 10.0, atol=TOL_PX)


def test_negative_disparity_is_invalid_and_depth_follows(tmp_path):
    model = stereo_flow_model(disparity=(-20.0, 1.0, 0.0), output="disparity")  # d < 0 for x < 20
    backend = ONNXDisparity(save(model, tmp_path / "s.onnx"))
    left, right = _pair(16, 40)
    disp = backend.compute(left, right)
    assert np.isnan(disp[:, :20]).all() and np.isfinite(disp[:, 20:]).all()
    depth = StereoDepth(backend, focal_px=100.0, baseline_mm=5.0).compute(left, right).depth_mm
    # x = 30: d = 10 px -> Z = 100 * 5 / 10 = 50 mm
    assert depth[3, 30] == pytest.approx(50.0, rel=1e-4)


def test_wrong_signature_names_the_expected_inputs(tmp_path):
    model = signature_model([("image", "float32", [1, 3, "H", "W"])], [("out", "float32", [1, 2, "H", "W"])])
    path = save(model, tmp_path / "mono.onnx")
    with pytest.raises(InputError, match=r"does not fit the stereo contract: expected inputs left \[1,3,H,W\]"):
        ONNXDisparity(path)
    model = signature_model([("left", "float32", [1, 3, "H", "W"]), ("right", "float32", [1, 3, "H", "W"])],
                            [("out", "float32", [1, 3, "H", "W"])])
    with pytest.raises(InputError, match="3 channels; expected 2"):
        ONNXDisparity(save(model, tmp_path / "c3.onnx"))


def test_contract_registered_and_config_checked(tmp_path):
    assert "stereo" in _onnx.contract_kinds()
    with pytest.raises(ValueError, match="differs from config.model_path"):
        ONNXDisparity(tmp_path / "a.onnx", config=OnnxDisparityConfig(model_path=str(tmp_path / "b.onnx")))
    with pytest.raises(ValueError, match="output_kind"):
        OnnxDisparityConfig(output_kind="depth")
    with pytest.raises(InputError, match="does not exist"):
        ONNXDisparity(tmp_path / "missing.onnx")


def test_raft_stereo_sign_option(tmp_path):
    """RAFT-Stereo's one-channel output is minus the disparity: read as is, every d < 0 would be NaN."""
    raft_stereo = stereo_flow_model(disparity=(-6.0, 0.0, 0.0), output="disparity", input_names=("left", "right"))
    path = save(raft_stereo, tmp_path / "raft_stereo.onnx")
    with pytest.raises(InputError, match=r'sign = "negate".*RAFT-Stereo'):
        ONNXDisparity(path).compute(*_pair(32, 48))
    disp = ONNXDisparity(path, config=OnnxDisparityConfig(sign="negate")).compute(*_pair(32, 48))
    np.testing.assert_allclose(disp, 6.0, atol=TOL_PX)
    with pytest.raises(ValueError, match="sign"):
        OnnxDisparityConfig(sign="minus")


def test_pinto_input_names_0_and_1(tmp_path):
    """PINTO's RAFT exports (OpenCV Zoo's raft.py) name their inputs 0 and 1."""
    model = stereo_flow_model(disparity=(4.0, 0.0, 0.0), output="flow", input_names=("0", "1"))
    disp = ONNXDisparity(save(model, tmp_path / "pinto.onnx")).compute(*_pair(32, 48))
    np.testing.assert_allclose(disp, 4.0, atol=TOL_PX)
