"""``amfst model check`` on good and bad tiny model files, through ``amfst_cv.cli.main``."""
from __future__ import annotations

import re

import pytest
from onnx_graphs import (dense_flow_model, sam2_decoder_model, sam2_encoder_model, save, signature_model,
                         sparse_encoder_model, sparse_points_model, stereo_flow_model)

from amfst_cv import onnx as _onnx
from amfst_cv.cli import main

LATENCY = re.compile(r"dry run latency: \d+\.\d ms")


def _check(capsys, *argv):
    code = main(["model", "check", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def test_dense_flow_model_fits(tmp_path, capsys):
    path = save(dense_flow_model(u=(1.0, 0, 0), extra_outputs=2), tmp_path / "raft.onnx")
    code, out, err = _check(capsys, path, "--kind", "dense-flow", "--threads", "1")
    assert code == 0, err
    assert "image1  [1,3,H,W]  float32" in out
    assert "flow_iter0  [1,2,H,W]  float32" in out
    assert "<- flow (last output)" in out
    assert "fits the dense-flow contract" in out
    assert "dry run: got flow_iter0 [1,2,64,96] float32, flow_iter1 [1,2,64,96] float32, flow [1,2,64,96] float32" in out
    assert LATENCY.search(out)


def test_fixed_size_dense_model_reports_its_size(tmp_path, capsys):
    path = save(dense_flow_model(fixed_hw=(32, 48)), tmp_path / "raft_32x48.onnx")
    code, out, _ = _check(capsys, path, "--kind", "dense-flow")
    assert code == 0
    assert "fixed sizes: H=32, W=48" in out
    assert "dry run: fed image1 [1,3,32,48] float32" in out


def test_sparse_pair_fits_their_contracts(tmp_path, capsys):
    enc = save(sparse_encoder_model(), tmp_path / "encoder.onnx")
    pts = save(sparse_points_model(), tmp_path / "points.onnx")
    code, out, _ = _check(capsys, enc, "--kind", "sparse-encoder")
    assert code == 0 and "fits the sparse-encoder contract" in out
    assert "dry run: got feat_s2 [1,3,32,48] float32, feat_s4 [1,3,16,24] float32" in out
    code, out, _ = _check(capsys, pts, "--kind", "sparse-points")
    assert code == 0 and "fits the sparse-points contract" in out
    assert "src_feat_s2 [1,3,h2,w2] float32" in out and "(fed by the plug-in)" in out
    assert "dry run: got dst_points [16,2] float32, confidence [16] float32" in out


def test_without_kind_every_contract_is_tried(tmp_path, capsys):
    path = save(sparse_points_model(), tmp_path / "points.onnx")
    code, out, _ = _check(capsys, path)
    assert code == 0
    assert re.search(r"fits the contract\(s\) [a-z0-9, -]*sparse-points", out)


def test_model_that_does_not_fit_exits_2_with_the_expectation(tmp_path, capsys):
    path = save(sparse_encoder_model(), tmp_path / "encoder.onnx")
    code, out, err = _check(capsys, path, "--kind", "dense-flow")
    assert code == 2
    assert "image  [1,3,H,W]  float32" in out          # the inputs are printed before the verdict
    assert err.startswith("amfst model: error: encoder.onnx does not fit the dense-flow contract: "
                          "expected inputs image1 [1,3,H,W] float32, image2 [1,3,H,W] float32")
    assert "no input named image1" in err and len(err.strip().splitlines()) == 1


def test_model_that_fits_no_contract_exits_2(tmp_path, capsys):
    path = save(signature_model([("x", "float32", ["N"])], [("y", "float32", ["N"])]), tmp_path / "odd.onnx")
    code, _, err = _check(capsys, path)
    assert code == 2
    assert "odd.onnx fits none of the plug-in contracts (dense-flow: " in err


def test_output_wrong_at_run_time_exits_2(tmp_path, capsys):
    # declares [1,2,H,W] but returns [1,2,1,1]: only the dry run can tell
    ins = [("image1", "float32", [1, 3, "H", "W"]), ("image2", "float32", [1, 3, "H", "W"])]
    path = save(signature_model(ins, [("flow", "float32", [1, 2, "H", "W"])]), tmp_path / "lazy.onnx")
    code, _, err = _check(capsys, path, "--kind", "dense-flow")
    assert code == 2
    assert "lazy.onnx does not fit the dense-flow contract at run time: output flow has shape [1, 2, 1, 1], " \
           "expected [1,2,64,96]" in err


@pytest.mark.parametrize("argv, match", [
    (["--kind", "warp"], "unknown model kind 'warp'"),
    (["--providers", "warp-drive"], "unknown execution provider 'warp-drive'"),
])
def test_bad_options_exit_2(tmp_path, capsys, argv, match):
    path = save(dense_flow_model(), tmp_path / "raft.onnx")
    code, _, err = _check(capsys, path, *argv)
    assert code == 2 and match in err


def test_missing_and_garbage_files_exit_2(tmp_path, capsys):
    code, _, err = _check(capsys, tmp_path / "none.onnx", "--kind", "dense-flow")
    assert code == 2 and "does not exist" in err
    bad = tmp_path / "bad.onnx"
    bad.write_text("not a model")
    code, _, err = _check(capsys, bad, "--kind", "dense-flow")
    assert code == 2 and "cannot load ONNX model" in err


# The stereo and SAM2 contracts are registered by amfst_cv.stereo / amfst_cv.segmentation (issue 4).
_OTHER_KINDS = {
    "stereo": lambda: stereo_flow_model(disparity=(4.0, 0.0, 0.0)),
    "sam2-encoder": lambda: sam2_encoder_model(),
    "sam2-decoder": lambda: sam2_decoder_model(),
}


@pytest.mark.parametrize("kind", sorted(_OTHER_KINDS))
def test_stereo_and_sam2_kinds(tmp_path, capsys, kind):
    import importlib

    for module in _onnx.CONTRACT_MODULES:  # they register the stereo and SAM2 contracts on import
        importlib.import_module(module)
    # a broken registration must fail here, not show up as a skip
    assert kind in _onnx.contract_kinds(), f"the {kind} contract is not registered"
    path = save(_OTHER_KINDS[kind](), tmp_path / f"{kind}.onnx")
    code, out, err = _check(capsys, path, "--kind", kind)
    assert code == 0, err
    assert f"fits the {kind} contract" in out and LATENCY.search(out)
    wrong = save(sparse_points_model(), tmp_path / "wrong.onnx")
    code, _, err = _check(capsys, wrong, "--kind", kind)
    assert code == 2 and f"wrong.onnx does not fit the {kind} contract" in err


def test_sparse_points_dry_run_with_real_encoder_features(tmp_path, capsys):
    enc = save(sparse_encoder_model(), tmp_path / "encoder.onnx")
    pts = save(sparse_points_model(), tmp_path / "points.onnx")
    code, out, err = _check(capsys, pts, "--kind", "sparse-points", "--encoder-model", enc)
    assert code == 0, err
    # features come from the encoder on a 64x96 frame: strides 2 and 4
    assert "dry run: fed src_feat_s2 [1,3,32,48] float32, dst_feat_s2 [1,3,32,48] float32, " \
           "src_feat_s4 [1,3,16,24] float32" in out
    other = save(sparse_encoder_model(strides=(2,)), tmp_path / "encoder_s2.onnx")
    code, _, err = _check(capsys, pts, "--kind", "sparse-points", "--encoder-model", other)
    assert code == 2 and "encoder encoder_s2.onnx outputs feat_s2, so the point graph needs inputs" in err
    code, _, err = _check(capsys, enc, "--kind", "sparse-encoder", "--encoder-model", enc)
    assert code == 2 and "--encoder-model only applies to the sparse-points kind" in err


def test_dry_run_failure_is_reported_as_a_misfit(tmp_path, capsys):
    # the graph needs H and W to be multiples of 128; the generated 64x96 input is not
    path = save(dense_flow_model(multiple=128), tmp_path / "picky.onnx")
    code, _, err = _check(capsys, path, "--kind", "dense-flow")
    assert code == 2
    assert "amfst model: error: picky.onnx: the dry run failed on the generated input (image1 [1,3,64,96] float32" in err
