"""Shared ONNX utilities: session options, provider errors, contract binding, tensors."""
from __future__ import annotations

import numpy as np
import onnxruntime as ort
import pytest
from onnx_graphs import dense_flow_model, save, signature_model

from amfst_cv import onnx as _onnx
from amfst_cv.errors import InputError, MissingDependencyError


@pytest.fixture
def dense_path(tmp_path):
    return save(dense_flow_model(u=(1.0, 0.0, 0.0)), tmp_path / "flow.onnx")


def _session(model, tmp_path, name="m.onnx"):
    return _onnx.make_session(save(model, tmp_path / name))


# ----------------------------------------------------------------------------- SessionConfig

def test_session_config_normalises_provider_names():
    cfg = _onnx.SessionConfig(providers=("cpu",))
    assert cfg.providers == ("CPUExecutionProvider",)
    assert _onnx.SessionConfig(providers="cuda,CPU").providers == ("CUDAExecutionProvider", "CPUExecutionProvider")
    assert _onnx.SessionConfig.from_dict({"providers": ["CPUExecutionProvider"]}).providers == ("CPUExecutionProvider",)


@pytest.mark.parametrize("values, match", [
    ({"providers": ("warp-drive",)}, "unknown execution provider 'warp-drive'"),
    ({"providers": ()}, "providers must be a non-empty"),
    ({"intra_op_threads": -1}, "intra_op_threads must be an int >= 0"),
    ({"graph_optimization": "max"}, "graph_optimization must be one of"),
    ({"allow_spinning": "yes"}, "allow_spinning must be a bool"),
    ({"threads": 2}, "unknown key"),
])
def test_session_config_rejects_bad_values(values, match):
    with pytest.raises(ValueError, match=match):
        _onnx.SessionConfig.from_dict(values)


def test_make_session_applies_threads_and_optimisation(dense_path):
    cfg = _onnx.SessionConfig(intra_op_threads=1, graph_optimization="basic")
    session = _onnx.make_session(dense_path, cfg)
    options = session.get_session_options()
    assert options.intra_op_num_threads == 1
    assert options.graph_optimization_level == ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
    assert session.get_providers() == ["CPUExecutionProvider"]
    # idle worker threads sleep by default instead of busy-waiting (they would take the cores from LK)
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    spinning = _onnx.make_session(dense_path, _onnx.SessionConfig(allow_spinning=True)).get_session_options()
    assert spinning.get_session_config_entry("session.intra_op.allow_spinning") == "1"


def test_make_session_missing_file(tmp_path):
    with pytest.raises(InputError, match=r"model file .*nope\.onnx does not exist"):
        _onnx.make_session(tmp_path / "nope.onnx")


def test_make_session_unreadable_model(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"this is not a protobuf at all \x00\x01\x02")
    with pytest.raises(InputError, match=r"cannot load ONNX model .*bad\.onnx"):
        _onnx.make_session(bad)


def test_make_session_absent_provider_says_how_to_get_it(dense_path):
    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("this onnxruntime build has CUDA; the absent-provider error cannot be provoked with it")
    with pytest.raises(MissingDependencyError, match=r"CUDAExecutionProvider not available .*available: .*"
                                                     r"CPUExecutionProvider.*onnxruntime-gpu"):
        _onnx.make_session(dense_path, _onnx.SessionConfig(providers=("cuda", "cpu")))


# ----------------------------------------------------------------------------- binding

def test_bind_dense_flow_by_alias(tmp_path):
    session = _session(dense_flow_model(input_names=("img1", "img2")), tmp_path)
    binding = _onnx.bind_model(session, _onnx.DENSE_FLOW)
    assert binding.inputs == {"image1": "img1", "image2": "img2"}
    assert binding.outputs == {"flow": "flow"}
    assert binding.dims == {}


def test_bind_reads_fixed_dims_and_last_output(tmp_path):
    session = _session(dense_flow_model(fixed_hw=(32, 48), extra_outputs=2, output_name="flow_up"), tmp_path)
    binding = _onnx.bind_model(session, _onnx.DENSE_FLOW)
    assert binding.outputs == {"flow": "flow_up"}
    assert binding.dims == {"H": 32, "W": 48}


@pytest.mark.parametrize("inputs, match", [
    ([("a", "float32", [1, 3, "H", "W"]), ("b", "float32", [1, 3, "H", "W"])], r"no input named image1 \(or img1"),
    ([("image1", "float64", [1, 3, "H", "W"]), ("image2", "float32", [1, 3, "H", "W"])],
     "input image1 has dtype float64, expected float32"),
    ([("image1", "float32", [3, "H", "W"]), ("image2", "float32", [1, 3, "H", "W"])],
     r"input image1 has rank 3, expected 4 \[1,3,H,W\]"),
    ([("image1", "float32", [1, 1, "H", "W"]), ("image2", "float32", [1, 3, "H", "W"])],
     "input image1 has size 1 on axis 1, expected 3"),
    ([("image1", "float32", [1, 3, 32, 48]), ("image2", "float32", [1, 3, 40, 48])],
     "input image2 fixes H=40 but image1 fixes H=32"),
    ([("image1", "float32", [1, 3, "H", "W"]), ("image2", "float32", [1, 3, "H", "W"]),
      ("iters", "int64", [1])], r"unexpected input\(s\) iters"),
])
def test_bind_rejects_wrong_inputs_with_one_line_message(tmp_path, inputs, match):
    session = _session(signature_model(inputs, [("flow", "float32", [1, 2, "H", "W"])]), tmp_path)
    with pytest.raises(InputError, match=match) as info:
        _onnx.bind_model(session, _onnx.DENSE_FLOW, model_name="raft.onnx")
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("raft.onnx does not fit the dense-flow contract: expected inputs "
                              "image1 [1,3,H,W] float32, image2 [1,3,H,W] float32")
    assert "; got inputs " in message


def test_bind_rejects_wrong_flow_output(tmp_path):
    ins = [("image1", "float32", [1, 3, "H", "W"]), ("image2", "float32", [1, 3, "H", "W"])]
    session = _session(signature_model(ins, [("flow", "float32", [1, 3, "H", "W"])]), tmp_path)
    with pytest.raises(InputError, match="output flow has size 3 on axis 1, expected 2"):
        _onnx.bind_model(session, _onnx.DENSE_FLOW)


def test_sparse_points_contract_requires_feature_pairs(tmp_path):
    ins = [("src_f", "float32", [1, 4, "h", "w"]), ("dst_g", "float32", [1, 4, "h", "w"]),
           ("src_points", "float32", ["N", 2])]
    session = _session(signature_model(ins, [("dst_points", "float32", ["N", 2])]), tmp_path)
    with pytest.raises(InputError, match="feature f has a src_f input but no dst_f input"):
        _onnx.bind_model(session, _onnx.SPARSE_POINTS)


# ----------------------------------------------------------------------------- registry

def test_registry_has_flow_contracts_and_is_open():
    kinds = _onnx.contract_kinds()
    assert {"dense-flow", "sparse-encoder", "sparse-points"} <= set(kinds)
    assert _onnx.get_contract("dense-flow") is _onnx.DENSE_FLOW
    with pytest.raises(InputError, match="unknown model kind 'nope'; choose one of .*dense-flow"):
        _onnx.get_contract("nope")
    with pytest.raises(ValueError, match="'dense-flow' is already registered"):
        _onnx.register_contract(_onnx.ModelContract(kind="dense-flow", inputs=()))
    assert _onnx.register_contract(_onnx.DENSE_FLOW) is _onnx.DENSE_FLOW  # same object: no-op


# ----------------------------------------------------------------------------- dry runs

def test_dry_inputs_follow_contract_dims_and_dtypes(tmp_path):
    session = _session(dense_flow_model(), tmp_path)
    binding = _onnx.bind_model(session, _onnx.DENSE_FLOW)
    feed = _onnx.dry_inputs(session, _onnx.DENSE_FLOW, binding, seed=1)
    assert set(feed) == {"image1", "image2"}
    assert feed["image1"].shape == (1, 3, 64, 96) and feed["image1"].dtype == np.float32
    assert 0.0 <= feed["image1"].min() and feed["image1"].max() <= 255.0 and feed["image1"].max() > 200.0
    outs, latency_ms = _onnx.run_timed(session, feed)
    assert outs[-1].shape == (1, 2, 64, 96)
    assert latency_ms > 0.0
    _onnx.check_run_outputs(_onnx.DENSE_FLOW, binding, feed, {"flow": outs[-1]})
    with pytest.raises(InputError, match=r"at run time: output flow has shape \[1, 2, 8, 12\], expected \[1,2,64,96\]"):
        _onnx.check_run_outputs(_onnx.DENSE_FLOW, binding, feed, {"flow": outs[-1][:, :, ::8, ::8]})


# ----------------------------------------------------------------------------- image tensors

def test_rgb_tensor_swaps_channels_and_pads_bottom_right():
    frame = np.zeros((10, 13, 3), np.uint8)
    frame[..., 0] = 10   # B
    frame[..., 2] = 200  # R
    frame[9, 12] = (1, 2, 3)
    t = _onnx.rgb_tensor(frame, pad_multiple=8)
    assert t.shape == (1, 3, 16, 16) and t.dtype == np.float32
    assert t[0, 0, 0, 0] == 200 and t[0, 2, 0, 0] == 10          # RGB order, 0-255
    assert tuple(t[0, :, 15, 15]) == (3, 2, 1)                   # replicated bottom-right corner
    assert tuple(t[0, :, 9, 12]) == (3, 2, 1)                    # original pixel unchanged
    assert _onnx.rgb_tensor(frame, size_hw=(20, 26)).shape == (1, 3, 20, 26)


def test_model_xy_mapping_is_cv_resize_convention_and_inverts():
    pts = np.array([[0.0, 0.0], [99.0, 49.0], [10.25, 7.5]], np.float32)
    m = _onnx.to_model_xy(pts, (50, 100), (25, 50))
    np.testing.assert_allclose(m[0], [-0.25, -0.25], atol=1e-6)       # (0 + 0.5) / 2 - 0.5
    np.testing.assert_allclose(m[1], [49.25, 24.25], atol=1e-6)
    np.testing.assert_allclose(_onnx.from_model_xy(m, (50, 100), (25, 50)), pts, atol=1e-5)


def test_registry_unregister_leaves_it_as_found():
    from amfst_cv._registry import Registry

    reg = Registry("widget")

    @reg.register("w")
    class Widget:
        pass

    assert "w" in reg
    reg.unregister("w")
    assert "w" not in reg and reg.names() == ()
    with pytest.raises(KeyError, match="widget 'w' is not registered"):
        reg.unregister("w")


def test_segmenter_names_do_not_depend_on_import_order():
    import subprocess
    import sys

    code = "from amfst_cv.segmentation.base import SEGMENTERS; print(','.join(SEGMENTERS.names()))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "classical,none,sam2-onnx"  # before anything imported the backends


def test_a_backend_from_another_distribution_appears_by_entry_point(tmp_path, monkeypatch):
    """A tiny distribution (dist-info metadata with an amfst_cv.flow entry point) on a temporary path."""
    import sys

    from amfst_cv.errors import InputError
    from amfst_cv.flow import FLOW_BACKENDS
    from amfst_cv.tracking import make_tracker

    pkg = tmp_path / "extflow"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        "import dataclasses\n"
        "from amfst_cv.config import Config\n"
        "from amfst_cv.flow.lk import PyrLKFlow\n"
        "@dataclasses.dataclass(frozen=True, kw_only=True)\n"
        "class ShiftConfig(Config):\n"
        "    shift_px: float = 0.0\n"
        "class ShiftFlow(PyrLKFlow):\n"
        "    config_class = ShiftConfig\n"
        "    def __init__(self, config=None):\n"
        "        super().__init__()\n"
        "        self.shift = (config or ShiftConfig()).shift_px\n")
    dist = tmp_path / "extflow-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: extflow\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[amfst_cv.flow]\nshift-lk = extflow:ShiftFlow\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "shift-lk" in FLOW_BACKENDS.names() and "shift-lk" in FLOW_BACKENDS
    try:
        backend = FLOW_BACKENDS.build("shift-lk", {"shift_px": 2.5}, flag="--flow")
        assert type(backend).__name__ == "ShiftFlow" and backend.shift == 2.5
        assert make_tracker("amfst", flow="shift-lk").flow.name == "shift-lk"
        with pytest.raises(InputError, match=r"--flow shift-lk: ShiftConfig: unknown key\(s\) 'shift'"):
            FLOW_BACKENDS.build("shift-lk", {"shift": 1}, flag="--flow")
        with pytest.raises(InputError, match=r"--flow: unknown flow backend 'nope'"):
            FLOW_BACKENDS.build("nope", flag="--flow")
    finally:
        if "shift-lk" in FLOW_BACKENDS._classes:  # resolved during the test: leave the registry as found
            FLOW_BACKENDS.unregister("shift-lk")
        sys.modules.pop("extflow", None)
