"""SGBM disparity (Middlebury pair, synthetic shift) and depth from disparity."""
from __future__ import annotations

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.errors import InputError
from amfst_cv.stereo.disparity import (DISPARITY_BACKENDS, SGBMConfig, SGBMDisparity, depth_from_disparity,
                                       make_disparity)

# Middlebury 2014 Motorcycle, quarter resolution (SOURCE.md)
MB_F_PX = 994.978
MB_B_MM = 193.001
MB_DOFFS_PX = 31.086


def _middlebury(shared_data):
    folder = shared_data("middlebury2014_motorcycle_quarter")
    left = cv.imread(str(folder / "motorcycle_left.png"))
    right = cv.imread(str(folder / "motorcycle_right.png"))
    gt = np.load(folder / "motorcycle_disp.npz")["arr_0"]
    return left, right, gt


def test_sgbm_middlebury_error(shared_data):
    left, right, gt = _middlebury(shared_data)
    disp = SGBMDisparity().compute(left, right)
    assert disp.shape == gt.shape and disp.dtype == np.float32
    finite = np.isfinite(gt)  # invalid GT is +inf
    valid = finite & np.isfinite(disp)
    err = np.abs(disp[valid] - gt[valid])
    coverage = valid.sum() / finite.sum()
    # measured (OpenCV 5.1): coverage 0.80, mean |err| 1.44 px, bad-2px 7.7 % (SOURCE.md: 1.46 px, 7.8 %)
    assert err.mean() <= 2.0  # SPEC 9 target
    assert (err > 2.0).mean() <= 0.10
    assert coverage >= 0.70


def test_sgbm_wls_middlebury(shared_data):
    left, right, gt = _middlebury(shared_data)
    disp = SGBMDisparity(SGBMConfig(wls=True)).compute(left, right)
    valid = np.isfinite(gt) & np.isfinite(disp)
    err = np.abs(disp[valid] - gt[valid])
    # measured: coverage 0.72, mean |err| 1.27 px, bad-2px 14 % (smoother, fewer outliers, softer edges)
    assert err.mean() <= 2.0
    assert valid.sum() / np.isfinite(gt).sum() >= 0.6


def test_sgbm_recovers_a_known_shift():
    rng = np.random.default_rng(3)
    tex = cv.GaussianBlur(rng.integers(0, 256, (240, 400), dtype=np.uint8), (0, 0), 1.5)
    tex = cv.normalize(tex, None, 0, 255, cv.NORM_MINMAX)
    shift_px = 17
    left = tex[:, 64:-shift_px]
    right = tex[:, 64 + shift_px:]  # right(x - d) = tex(x + 64) = left(x)
    disp = SGBMDisparity(SGBMConfig(num_disparities_px=32)).compute(left, right)
    inner = disp[10:-10, 40:-10]
    ok = np.isfinite(inner)
    assert ok.mean() > 0.9
    assert np.median(np.abs(inner[ok] - shift_px)) < 0.25


def test_sgbm_downscale_scales_disparity_back():
    rng = np.random.default_rng(4)
    tex = cv.GaussianBlur(rng.integers(0, 256, (240, 480), dtype=np.uint8), (0, 0), 2.0)
    tex = cv.normalize(tex, None, 0, 255, cv.NORM_MINMAX)
    left, right = tex[:, 80:-24], tex[:, 80 + 24:]
    disp = SGBMDisparity(SGBMConfig(num_disparities_px=32, downscale=2)).compute(left, right)
    inner = disp[10:-10, 40:-10]
    assert np.nanmedian(inner) == pytest.approx(24.0, abs=0.5)


def test_depth_from_disparity_middlebury_units():
    # Z = f B / (d + doffs): d = 30 px -> 994.978 * 193.001 / 61.086 = 3143.6 mm
    disp = np.array([[30.0, np.nan], [-40.0, 0.0]], np.float32)
    depth = depth_from_disparity(disp, focal_px=MB_F_PX, baseline_mm=MB_B_MM, doffs_px=MB_DOFFS_PX)
    assert depth[0, 0] == pytest.approx(MB_F_PX * MB_B_MM / (30.0 + MB_DOFFS_PX), rel=1e-5)
    assert np.isnan(depth[0, 1])  # invalid disparity
    assert np.isnan(depth[1, 0])  # d + doffs <= 0: beyond infinity
    assert depth[1, 1] == pytest.approx(MB_F_PX * MB_B_MM / MB_DOFFS_PX, rel=1e-5)


def test_registry_and_validation():
    assert "sgbm" in DISPARITY_BACKENDS
    assert isinstance(make_disparity("sgbm"), SGBMDisparity)
    with pytest.raises(ValueError, match="unknown disparity backend 'nope'"):
        make_disparity("nope")
    with pytest.raises(ValueError, match="multiple of 16"):
        SGBMConfig(num_disparities_px=100)
    with pytest.raises(ValueError, match="p2_penalty must exceed"):
        SGBMConfig(p1_penalty=100.0, p2_penalty=50.0)
    with pytest.raises(ValueError, match="unknown key"):
        SGBMConfig.from_dict({"blocksize": 5})
    a = np.zeros((50, 60, 3), np.uint8)
    with pytest.raises(InputError, match="differ in shape"):
        SGBMDisparity().compute(a, a[:, :50])
    with pytest.raises(TypeError, match="float"):
        depth_from_disparity(np.zeros((2, 2), np.int16), focal_px=1.0, baseline_mm=1.0)


def test_sgbm_pad_left_covers_the_left_band(shared_data):
    left, right, gt = _middlebury(shared_data)
    disp = SGBMDisparity(SGBMConfig(pad_left=True)).compute(left, right)
    assert disp.shape == gt.shape
    finite = np.isfinite(gt)
    valid = finite & np.isfinite(disp)
    err = np.abs(disp[valid] - gt[valid])
    # measured: coverage 0.95 (0.80 without padding: the left 128 columns), mean |err| 1.40 px
    assert valid.sum() / finite.sum() > 0.9
    assert err.mean() <= 2.0
    assert np.isfinite(disp[:, 60:128]).mean() > 0.5  # inside the band SGBM leaves empty without padding


def test_sgbm_range_wider_than_image_is_a_clear_error():
    from amfst_cv.errors import InputError
    from amfst_cv.stereo import SGBMDisparity

    img = np.zeros((40, 100, 3), np.uint8)
    with pytest.raises(InputError, match="does not fit images 100 px wide"):
        SGBMDisparity().compute(img, img)


def test_filter_speckles_removes_small_blobs_only():
    from amfst_cv.stereo.disparity import filter_speckles

    disp = np.full((60, 80), 10.0, np.float32)
    disp[5:8, 5:8] = 30.0            # a 9-pixel speckle
    disp[20:50, 20:60] = 25.0        # a 1200-pixel surface
    disp[0, 79] = np.nan
    out = filter_speckles(disp, window_px=50, range_px=2.0)
    assert np.isnan(out[5:8, 5:8]).all() and np.isnan(out[0, 79])
    assert np.isfinite(out[20:50, 20:60]).all() and (out[20:50, 20:60] == 25.0).all()
    assert np.isfinite(out).sum() == np.isfinite(disp).sum() - 9
    assert np.array_equal(filter_speckles(disp, window_px=0, range_px=2.0), disp, equal_nan=True)


def test_onnx_disparity_speckle_filter_is_off_by_default_and_validated():
    from amfst_cv.stereo.onnx_disparity import OnnxDisparityConfig

    assert OnnxDisparityConfig().speckle_window_px == 0
    with pytest.raises(ValueError, match="speckle_window_px must be an int >= 0"):
        OnnxDisparityConfig(speckle_window_px=-1)
