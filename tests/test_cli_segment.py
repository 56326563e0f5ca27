"""``amfst segment``, ``amfst depth``, ``amfst prompts`` through ``amfst_cv.cli.main``."""
from __future__ import annotations

import json

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.cli import main
from amfst_cv.synth import SynthConfig, SyntheticClip

from conftest import SAMPLES

SURGT = SAMPLES / "surgt"
W, H = 256, 192


@pytest.fixture(scope="module")
def stereo_folders(tmp_path_factory):
    """A synthetic stereo clip as two lossless image folders, with its truth masks and geometry."""
    root = tmp_path_factory.mktemp("stereo")
    cfg = SynthConfig.small(seed=0, width_px=W, height_px=H, n_frames=40)
    clip = SyntheticClip(cfg)
    t0 = int(np.argmax([clip.mask(t).sum() for t in range(cfg.n_frames)]))
    frames = range(t0, t0 + 4)
    for side, render in (("left", clip.frame), ("right", clip.right_frame)):
        (root / side).mkdir()
        for i, t in enumerate(frames):
            cv.imwrite(str(root / side / f"{i:03d}.png"), render(t))
    truth = [clip.mask(t) for t in frames]
    return root, truth, cfg.focal_frac * W, cfg.baseline_mm


def _iou(a, b):
    return np.logical_and(a, b).sum() / np.logical_or(a, b).sum()


def test_segment_stereo_writes_masks_and_overlay(stereo_folders, tmp_path):
    root, truth, f, b = stereo_folders
    out = tmp_path / "seg"
    code = main(["segment", str(root / "left"), "--right", str(root / "right"), "--focal-px", str(f),
                 "--baseline-mm", str(b), "--set", "work_width_px=256", "--set", 'sgbm_unused="x"', "--out", str(out),
                 "-q"])
    assert code == 2  # unknown config key
    assert not (out / "masks").exists()
    code = main(["segment", str(root / "left"), "--right", str(root / "right"), "--focal-px", str(f),
                 "--baseline-mm", str(b), "--set", "work_width_px=256", "--out", str(out), "-q"])
    assert code == 0
    names = sorted(p.name for p in (out / "masks").iterdir())
    assert names == ["000000.png", "000001.png", "000002.png", "000003.png"]
    masks = [cv.imread(str(out / "masks" / n), cv.IMREAD_UNCHANGED) for n in names]
    assert masks[0].dtype == np.uint8 and set(np.unique(masks[0])) <= {0, 255}
    # SGBM default searches 128 px: enough for this clip (largest disparity 84 px)
    assert np.mean([_iou(m > 0, t) for m, t in zip(masks, truth)]) > 0.5
    assert (out / "overlay.mp4").stat().st_size > 0
    report = json.loads((out / "segment.json").read_text())
    assert report["n_frames"] == 4 and report["depth"] is True
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == [".amfst-run.json"]  # no staging left


def test_segment_mono_and_rerun_replaces_masks(stereo_folders, tmp_path):
    root, _, _, _ = stereo_folders
    out = tmp_path / "mono"
    assert main(["segment", str(root / "left"), "--end-frame", "2", "--out", str(out), "-q"]) == 0
    assert len(list((out / "masks").iterdir())) == 2
    assert main(["segment", str(root / "left"), "--start-frame", "1", "--out", str(out), "-q"]) == 0
    assert sorted(p.name for p in (out / "masks").iterdir()) == ["000001.png", "000002.png", "000003.png"]


def test_depth_and_prompts_on_the_surgt_sample(tmp_path):
    args = [str(SURGT / "video.mp4"), "--sbs", "--calib", str(SURGT / "calibration.yaml")]
    assert main(["depth", *args, "--out", str(tmp_path / "d"), "-q"]) == 0
    depth = np.load(tmp_path / "d" / "depth_mm.npy")
    assert depth.shape == (1024, 1280) and depth.dtype == np.float32
    # SOURCE.md: valid on 84 % of the pixels, median about 76 mm
    assert np.isfinite(depth).mean() > 0.8 and 60 < np.nanmedian(depth) < 90
    assert main(["prompts", *args, "--depth-max-mm", "60", "--out", str(tmp_path / "p"), "-q"]) == 0
    report = json.loads((tmp_path / "p" / "prompts.json").read_text())
    assert report["threshold_mm"] == 60.0 and len(report["positive_xy"]) == 3
    near = cv.imread(str(tmp_path / "p" / "near_mask.png"), cv.IMREAD_UNCHANGED)
    assert near.shape == (1024, 1280) and 0.01 < (near > 0).mean() < 0.5
    lines = (tmp_path / "p" / "prompts.csv").read_text().splitlines()
    assert lines[0] == "x,y,label" and len(lines) == 1 + 3 + 2
    for name in ("depth.png", "prompts.png"):
        assert (tmp_path / "p" / name).stat().st_size > 0


def test_prompts_on_synthetic_stereo_find_the_instrument(stereo_folders, tmp_path):
    root, truth, f, b = stereo_folders
    assert main(["prompts", str(root / "left"), "--right", str(root / "right"), "--focal-px", str(f),
                 "--baseline-mm", str(b), "--out", str(tmp_path / "p"), "-q"]) == 0
    report = json.loads((tmp_path / "p" / "prompts.json").read_text())
    assert report["automatic"] and report["threshold_mm"] is not None
    xy = np.rint(np.array(report["positive_xy"])).astype(int)
    assert truth[0][xy[:, 1], xy[:, 0]].mean() >= 2 / 3


@pytest.mark.parametrize("argv,message", [
    (["segment", "LEFT", "--calib", str(SURGT / "calibration.yaml"), "--out", "OUT"], "need stereo input"),
    (["segment", "LEFT", "--segmenter", "nope", "--out", "OUT"], "unknown segmenter 'nope'"),
    (["segment", "LEFT", "--sam2-encoder", "e.onnx", "--out", "OUT"], "--sam2-encoder does not apply to --segmenter classical"),
    (["segment", "LEFT", "--segmenter", "sam2-onnx", "--out", "OUT"], "needs the user's SAM2 encoder"),
    (["depth", "LEFT", "--right", "RIGHT", "--out", "OUT"], "needs --calib FILE, or --focal-px"),
    (["depth", "LEFT", "--right", "RIGHT", "--focal-px", "100", "--baseline-mm", "4", "--disparity-model",
      "m.onnx", "--out", "OUT"], "--disparity-model does not apply to --disparity sgbm"),
    (["prompts", "LEFT", "--right", "RIGHT", "--focal-px", "100", "--baseline-mm", "4", "--positive", "0",
      "--out", "OUT"], "n_positive"),
])
def test_bad_input_exits_2(stereo_folders, tmp_path, capsys, argv, message):
    root, _, _, _ = stereo_folders
    subst = {"LEFT": str(root / "left"), "RIGHT": str(root / "right"), "OUT": str(tmp_path / "o")}
    assert main([subst.get(a, a) for a in argv]) == 2
    assert message in capsys.readouterr().err


def test_segment_with_sam2_onnx_and_prompt_points(stereo_folders, tmp_path):
    from onnx_graphs import sam2_decoder_model, sam2_encoder_model, save

    root, _, _, _ = stereo_folders
    enc = save(sam2_encoder_model(), tmp_path / "enc.onnx")
    dec = save(sam2_decoder_model(radius_px=100.0), tmp_path / "dec.onnx")
    points = tmp_path / "points.csv"
    points.write_text("x,y\n128,96\n")
    out = tmp_path / "sam2"
    assert main(["segment", str(root / "left"), "--end-frame", "2", "--segmenter", "sam2-onnx", "--sam2-encoder",
                 str(enc), "--sam2-decoder", str(dec), "--prompt-points", str(points), "--out", str(out), "-q"]) == 0
    mask0 = cv.imread(str(out / "masks" / "000000.png"), cv.IMREAD_UNCHANGED) > 0
    ys, xs = np.nonzero(mask0)
    # the tiny decoder's mask is an ellipse of radii 100 * 256/1024 = 25 px, 100 * 192/1024 = 18.75 px at the point
    assert abs(xs.mean() - 128) < 1.5 and abs(ys.mean() - 96) < 1.5
    assert mask0.sum() == pytest.approx(np.pi * 25 * 18.75, rel=0.08)
