"""Calibration loading (OpenCV YAML, STIR calib.json) and rectification of the SurgT sample."""
from __future__ import annotations

import json

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.errors import InputError
from amfst_cv.stereo import StereoCalibration, StereoRectifier, load_calibration

from conftest import SAMPLES

SURGT_CALIB = SAMPLES / "surgt" / "calibration.yaml"
SURGT_VIDEO = SAMPLES / "surgt" / "video.mp4"
# from samples/surgt/rectify.yaml (cv2.stereoRectify output shipped with the SurgT labelling tool)
SURGT_RECTIFIED_F_PX = 1120.2260379091413
SURGT_BASELINE_MM = 4.143459084768686


def _surgt_frame0():
    cap = cv.VideoCapture(str(SURGT_VIDEO))
    ok, frame = cap.read()
    cap.release()
    assert ok, "cannot read the SurgT sample video"
    half = frame.shape[1] // 2
    return frame[:, :half], frame[:, half:]


def _row_offsets_px(left, right):
    """|dy| of ORB cross-checked matches, refined to sub-pixel with LK (left -> right)."""
    gl = cv.cvtColor(left, cv.COLOR_BGR2GRAY)
    gr = cv.cvtColor(right, cv.COLOR_BGR2GRAY)
    orb = cv.ORB_create(3000)
    k1, d1 = orb.detectAndCompute(gl, None)
    k2, d2 = orb.detectAndCompute(gr, None)
    matches = cv.BFMatcher(cv.NORM_HAMMING, crossCheck=True).match(d1, d2)
    p1 = np.array([k1[m.queryIdx].pt for m in matches], np.float32)
    p2 = np.array([k2[m.trainIdx].pt for m in matches], np.float32)
    q, status, _ = cv.calcOpticalFlowPyrLK(gl, gr, p1, p2.copy(), winSize=(21, 21), maxLevel=1,
                                           flags=cv.OPTFLOW_USE_INITIAL_FLOW)
    # keep matches that LK confirms within 2 px of ORB's (drops wrong matches)
    good = (status.ravel() == 1) & (np.linalg.norm(q - p2, axis=1) < 2.0)
    assert good.sum() > 300, f"too few confirmed matches: {good.sum()}"
    return np.abs(q[good, 1] - p1[good, 1]), q[good, 0], p1[good, 0]


def test_opencv_yaml_loads_surgt_calibration():
    calib = load_calibration(SURGT_CALIB)
    assert calib.camera_matrix_left.shape == (3, 3)
    assert calib.camera_matrix_left[0, 0] == pytest.approx(1035.308, abs=1e-2)
    assert calib.dist_left.shape == (5,)
    assert calib.translation_mm[0] == pytest.approx(-4.14339, abs=1e-4)
    assert calib.baseline_mm == pytest.approx(SURGT_BASELINE_MM, abs=1e-4)


def test_rectification_aligns_rows_and_reproduces_rectify_yaml():
    calib = load_calibration(SURGT_CALIB)
    rect = StereoRectifier(calib, (1280, 1024), alpha=0)
    assert rect.focal_px == pytest.approx(SURGT_RECTIFIED_F_PX, abs=1.0)
    assert rect.baseline_mm == pytest.approx(SURGT_BASELINE_MM, abs=1e-3)
    assert rect.doffs_px == pytest.approx(0.0, abs=1e-9)  # CALIB_ZERO_DISPARITY
    left, right = _surgt_frame0()
    left_r, right_r = rect.rectify(left, right)
    assert left_r.shape == left.shape and left_r.dtype == np.uint8
    dy, xr, xl = _row_offsets_px(left_r, right_r)
    # measured: median |dy| 0.34 px over ~1300 matches
    assert np.median(dy) < 1.0
    disparity = xl - xr
    # SOURCE.md: disparities 30-82 px (5th-95th percentile) => positive, left view really is the left half
    assert 20.0 < np.median(disparity) < 90.0


def test_wrong_calibration_misaligns_rows():
    """Control: a 0.01 rad error about the x axis moves the rows by ~11 px, so the row test can fail."""
    calib = load_calibration(SURGT_CALIB)
    tilt, _ = cv.Rodrigues(np.array([0.01, 0.0, 0.0]))
    wrong = StereoCalibration(calib.camera_matrix_left, calib.dist_left, calib.camera_matrix_right,
                              calib.dist_right, tilt @ calib.rotation, calib.translation_mm)
    rect = StereoRectifier(wrong, (1280, 1024))
    dy, _, _ = _row_offsets_px(*rect.rectify(*_surgt_frame0()))
    assert np.median(dy) > 5.0


def test_rectify_points_and_unrectify_are_consistent():
    rect = StereoRectifier(load_calibration(SURGT_CALIB), (1280, 1024))
    pts_xy = np.array([[100.0, 200.0], [640.0, 512.0], [1100.0, 900.0]], np.float32)
    rect_xy = rect.rectify_points_left(pts_xy)
    # a rectified image that holds its own x coordinate, mapped back, gives each point's rectified x
    xs = np.tile(np.arange(1280, dtype=np.float32), (1024, 1))
    back = rect.unrectify_left(xs, interpolation=cv.INTER_LINEAR)
    sampled = back[pts_xy[:, 1].astype(int), pts_xy[:, 0].astype(int)]
    np.testing.assert_allclose(sampled, rect_xy[:, 0], atol=0.05)


def _stir_dict():
    calib = load_calibration(SURGT_CALIB)
    return {
        "leftcameramat": calib.camera_matrix_left.tolist(),
        "rightcameramat": calib.camera_matrix_right.tolist(),
        "leftdistortioncoeffs": [calib.dist_left.tolist()],  # nested 1x5, as numpy .tolist() of a (1,5) writes
        "rightdistortioncoeffs": calib.dist_right.tolist(),
        "rotation": calib.rotation.tolist(),
        "translation": (calib.translation_mm / 1000.0).tolist(),  # STIR stores metres
    }


def test_stir_json_loads_in_metres(tmp_path):
    path = tmp_path / "calib.json"
    path.write_text(json.dumps(_stir_dict()))
    calib = load_calibration(path)
    assert calib.baseline_mm == pytest.approx(SURGT_BASELINE_MM, abs=1e-4)
    assert calib.dist_left.shape == (5,)
    np.testing.assert_allclose(calib.rotation, load_calibration(SURGT_CALIB).rotation)


def test_stir_json_missing_keys_are_named(tmp_path):
    data = _stir_dict()
    del data["rotation"], data["rightcameramat"]
    path = tmp_path / "calib.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"missing key\(s\) rightcameramat, rotation"):
        load_calibration(path)


def test_stir_json_wrong_shape_is_named(tmp_path):
    data = _stir_dict()
    data["leftcameramat"] = [[1.0, 0.0], [0.0, 1.0]]
    path = tmp_path / "calib.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"leftcameramat must be a 3x3 matrix, got shape \(2, 2\)"):
        load_calibration(path)


def test_wrong_translation_unit_is_caught(tmp_path):
    path = tmp_path / "calib.json"
    path.write_text(json.dumps(_stir_dict()))
    with pytest.raises(InputError, match="translation T in the file.s unit"):
        load_calibration(path, translation_unit="mm")  # 0.004 mm baseline


def test_opencv_yaml_missing_key_is_named(tmp_path):
    text = SURGT_CALIB.read_text()
    start = text.index("T: !!opencv-matrix")
    end = text.index("M1: !!opencv-matrix")
    path = tmp_path / "calib.yaml"
    path.write_text(text[:start] + text[end:])
    with pytest.raises(InputError, match=r"missing key\(s\) T"):
        load_calibration(path)


def test_unknown_extension_and_missing_file(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text("x")
    with pytest.raises(InputError, match="unknown extension"):
        load_calibration(path)
    with pytest.raises(FileNotFoundError):
        load_calibration(tmp_path / "nope.yaml")


def test_rectify_rejects_wrong_size():
    rect = StereoRectifier(load_calibration(SURGT_CALIB), (1280, 1024))
    small = np.zeros((100, 100, 3), np.uint8)
    with pytest.raises(InputError, match="built for 1280x1024"):
        rect.rectify(small, small)


def test_plain_yaml_is_a_clear_input_error():
    """A plain-YAML file (SurgT's rectify.yaml: P1 P2 Q) is not an OpenCV FileStorage calibration."""
    with pytest.raises(InputError, match=r"not an OpenCV FileStorage file \(no '%YAML' header\)"):
        load_calibration(SAMPLES / "surgt" / "rectify.yaml")
