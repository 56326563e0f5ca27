"""sam2-onnx segmenter on tiny samexporter-signature graphs (known circular masks)."""
from __future__ import annotations

import numpy as np
import pytest
from onnx_graphs import sam2_decoder_model, sam2_encoder_model, save

from amfst_cv import onnx as _onnx
from amfst_cv.errors import InputError
from amfst_cv.segmentation import PromptConfig, make_segmenter
from amfst_cv.segmentation.prompts import Prompts
from amfst_cv.segmentation.sam2_onnx import SAM2Config, SAM2ONNXSegmenter, encoder_input

H, W = 240, 320
RADIUS_1024 = 100.0  # the tiny decoder's mask: logits radius^2 - d^2 around the first point (1024-space)


def _models(tmp_path, **decoder):
    enc = save(sam2_encoder_model(singular_names=decoder.get("singular_names", False)), tmp_path / "enc.onnx")
    dec = save(sam2_decoder_model(radius_px=RADIUS_1024, **decoder), tmp_path / "dec.onnx")
    return enc, dec


def _ellipse(cx, cy):
    """The decoder's mask mapped back to the frame: an ellipse of radii 100 W/1024, 100 H/1024."""
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    rx, ry = RADIUS_1024 * W / 1024, RADIUS_1024 * H / 1024
    return ((xs - cx) / rx) ** 2 + ((ys - cy) / ry) ** 2 < 1.0


def _iou(a, b):
    return np.logical_and(a, b).sum() / np.logical_or(a, b).sum()


def _frame():
    return np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)


@pytest.mark.parametrize("variant", [{}, {"singular_names": True}, {"labels_dtype": "int64"},
                                     {"orig_im_size": True}])
def test_point_prompt_gives_the_known_mask(tmp_path, variant):
    seg = SAM2ONNXSegmenter(*_models(tmp_path, **variant))
    mask = seg.init(_frame(), prompts=[[200.0, 120.0]])
    assert mask.shape == (H, W) and mask.dtype == bool
    # 256x256 logits -> bilinear -> frame: the ellipse edge moves by < 1 low-res cell (1.25 px here)
    assert _iou(mask, _ellipse(200.0, 120.0)) > 0.93
    assert seg.model_runs == 1


def test_reprompt_from_previous_mask_uses_mask_input(tmp_path):
    enc, dec = _models(tmp_path)
    with_mask = SAM2ONNXSegmenter(enc, dec)
    without = SAM2ONNXSegmenter(enc, dec, config=SAM2Config(use_mask_input=False))
    frame = _frame()
    first = with_mask.init(frame, prompts=[[160.0, 120.0]])
    without.init(frame, prompts=[[160.0, 120.0]])
    # re-prompted with the previous mask's medoids; the previous logits (mask_input) keep it in place
    second_with, second_without = with_mask.segment(frame), without.segment(frame)
    # the tiny decoder centres its circle on the first (top-most) medoid: IoU 0.47 without mask_input
    # (measured); the previous logits pull it back to 0.68
    assert _iou(second_with, first) > _iou(second_without, first) + 0.15
    assert _iou(second_with, first) > 0.6


def test_depth_prompts_on_frame_0_and_empty_without_prompts(tmp_path):
    seg = SAM2ONNXSegmenter(*_models(tmp_path))
    depth = np.full((H, W), 100.0, np.float32)
    depth[100:140, 60:110] = 40.0
    mask = seg.init(_frame(), depth_mm=depth)  # prompts from the near block
    ys, xs = np.nonzero(mask)
    assert 60 <= xs.mean() <= 110 and 95 <= ys.mean() <= 145
    prompts = Prompts(np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32), float("nan"),
                      np.zeros((H, W), bool))
    assert not seg.init(_frame(), prompts=prompts).any()
    assert seg.model_runs == 1  # nothing to prompt with: the model is not run


def test_lost_mask_is_reacquired_from_depth(tmp_path):
    seg = SAM2ONNXSegmenter(*_models(tmp_path), config=SAM2Config(prompt=PromptConfig(n_negative=0)))
    far = np.full((H, W), 100.0, np.float32)
    near = far.copy()
    near[100:140, 200:260] = 40.0
    seg.init(_frame(), prompts=Prompts(np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32), 60.0,
                                       np.zeros((H, W), bool)))
    mask = seg.segment(_frame(), depth_mm=near)
    ys, xs = np.nonzero(mask)
    assert mask.any() and 190 <= xs.mean() <= 270


def test_wrong_signatures_name_the_expected_inputs(tmp_path):
    enc = save(sam2_encoder_model(), tmp_path / "enc.onnx")
    dec = save(sam2_decoder_model(drop=("mask_input",)), tmp_path / "dec.onnx")
    with pytest.raises(InputError, match=r"sam2-decoder contract: expected inputs image_embed \[1,256,64,64\].*"
                                         r"no input named mask_input"):
        SAM2ONNXSegmenter(enc, dec)
    bad_enc = save(sam2_encoder_model(size=512), tmp_path / "enc512.onnx")
    ok_dec = save(sam2_decoder_model(), tmp_path / "ok.onnx")
    with pytest.raises(InputError, match=r"sam2-encoder contract.*input image has size 512 on axis 2, expected 1024"):
        SAM2ONNXSegmenter(bad_enc, ok_dec)
    rank2 = save(sam2_decoder_model(coords_rank=2), tmp_path / "rank2.onnx")
    with pytest.raises(InputError, match="point_coords has rank 2, expected 3"):
        SAM2ONNXSegmenter(enc, rank2)
    with pytest.raises(InputError, match="needs the user's SAM2 encoder and decoder"):
        make_segmenter("sam2-onnx")


def test_encoder_input_normalisation_and_contracts():
    frame = np.zeros((10, 20, 3), np.uint8)
    frame[..., 2] = 255  # red in BGR
    x = encoder_input(frame)
    assert x.shape == (1, 3, 1024, 1024) and x.dtype == np.float32
    np.testing.assert_allclose(x[0, :, 500, 500], [(1 - 0.485) / 0.229, -0.456 / 0.224, -0.406 / 0.225], rtol=1e-5)
    assert {"sam2-encoder", "sam2-decoder"} <= set(_onnx.contract_kinds())
