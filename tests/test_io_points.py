"""Query points: files, grid inside the field of view, corner features."""
from __future__ import annotations

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.errors import InputError
from amfst_cv.io.points import (FeaturesConfig, FieldOfViewConfig, feature_points, field_of_view_mask, grid_points,
                                load_points)


def _endoscope_frame(h=240, w=320, radius=100, seed=0):
    """Textured disc of ``radius`` px centred in a black frame, plus a dark (but not black) blob inside."""
    rng = np.random.default_rng(seed)
    tex = cv.GaussianBlur(rng.integers(40, 220, (h, w, 3)).astype(np.uint8), (0, 0), 1.5)
    disc = np.zeros((h, w), np.uint8)
    cv.circle(disc, (w // 2, h // 2), radius, 255, -1)
    frame = np.where(disc[..., None] > 0, tex, 0).astype(np.uint8)
    frame[h // 2 - 10:h // 2 + 10, w // 2 - 10:w // 2 + 10] = (8, 8, 30)  # dark red tissue, V = 30
    return frame


def test_field_of_view_is_the_disc_minus_margin():
    frame = _endoscope_frame()
    margin = 12.0
    inside = field_of_view_mask(frame, config=FieldOfViewConfig(margin_px=margin))
    yy, xx = np.mgrid[:240, :320]
    r = np.hypot(xx - 160, yy - 120)
    assert inside[r < 100 - margin - 4].all()          # well inside: kept (4 px for the blur and disc raster)
    assert not inside[r > 100 - margin + 1].any()      # outside the shrunk disc: dropped
    assert inside[120, 160]                            # the dark red blob inside stays in the view


def test_field_of_view_without_border_keeps_margin_from_edges():
    frame = np.full((60, 80, 3), 120, np.uint8)
    inside = field_of_view_mask(frame, config=FieldOfViewConfig(margin_px=5.0))
    ys, xs = np.nonzero(inside)
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (5, 74, 5, 54)


def test_black_frame_is_rejected():
    with pytest.raises(InputError, match="almost entirely dark"):
        field_of_view_mask(np.zeros((50, 50, 3), np.uint8))


def test_grid_points_spacing_and_inside():
    frame = _endoscope_frame()
    pts = grid_points(frame, 16, config=FieldOfViewConfig(margin_px=8.0))
    r = np.hypot(pts[:, 0] - 160, pts[:, 1] - 120)
    assert pts.dtype == np.float32 and pts.shape[1] == 2
    assert r.max() <= 100 - 8.0 + 1
    # a full 16 px lattice: every coordinate is offset + 16 k
    assert np.all((pts[:, 0] - pts[:, 0].min()) % 16 == 0) and np.all((pts[:, 1] - pts[:, 1].min()) % 16 == 0)
    # about the area of the shrunk disc over the cell area
    expected = np.pi * (100 - 8.0) ** 2 / 16 ** 2
    assert abs(len(pts) - expected) < 0.1 * expected
    with pytest.raises(InputError, match="no node inside"):
        grid_points(np.full((60, 80, 3), 120, np.uint8), 8, config=FieldOfViewConfig(margin_px=31.0))


def test_grid_on_real_laparoscopic_frame(shared_data):
    frame = cv.imread(str(shared_data("cholecseg8k_clip") / "frames" / "frame_561_endo.png"))
    pts = grid_points(frame, 32)
    value = frame.max(axis=2)
    # no point on the black border (V <= 4 there), and dark-red tissue (V 18-35) is kept
    assert value[pts[:, 1].astype(int), pts[:, 0].astype(int)].min() > 10
    assert len(pts) > 180


def test_feature_points_inside_view():
    frame = _endoscope_frame()
    pts = feature_points(frame, 50, config=FeaturesConfig(min_distance_px=5.0))
    assert 1 <= len(pts) <= 50
    r = np.hypot(pts[:, 0] - 160, pts[:, 1] - 120)
    assert r.max() < 100 - FieldOfViewConfig().margin_px + 1
    with pytest.raises(InputError, match="no corner"):
        feature_points(np.full((60, 80, 3), 120, np.uint8), 10)


def test_load_points_csv_and_npy(tmp_path):
    csv_path = tmp_path / "p.csv"
    csv_path.write_text("x,y\n1.5,2\n\n10,20.25\n")
    np.testing.assert_array_equal(load_points(csv_path, shape_hw=(30, 30)), [[1.5, 2.0], [10.0, 20.25]])
    npy_path = tmp_path / "p.npy"
    np.save(npy_path, np.array([[3, 4], [5, 6]], np.int32))
    got = load_points(npy_path)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, [[3, 4], [5, 6]])


@pytest.mark.parametrize("text,match", [
    ("", "is empty"),
    ("x,y\n", "no rows below its header"),
    ("a,b\n1,2\n", "must have the header 'x,y'"),
    ("x,y,z\n1,2,3\n", "must have the header 'x,y'"),
    ("x,y\n1,2\n3\n", "line 3: expected 2 columns"),
    ("x,y\n1,two\n", "line 2: not a number"),
    ("x,y\n1,2\n50,3\n", "1 point\\(s\\) outside the 40x30 image, first at line 3"),
    ("x,y\nnan,2\n", "non-finite"),
])
def test_load_points_csv_errors(tmp_path, text, match):
    path = tmp_path / "p.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=match):
        load_points(path, shape_hw=(30, 40))


def test_load_points_npy_errors(tmp_path):
    path = tmp_path / "p.npy"
    np.save(path, np.zeros((0, 2)))
    with pytest.raises(InputError, match="no rows"):
        load_points(path)
    np.save(path, np.zeros((4, 3)))
    with pytest.raises(InputError, match=r"shape \(N, 2\).*got \(4, 3\)"):
        load_points(path)
    with pytest.raises(InputError, match="does not exist"):
        load_points(tmp_path / "missing.csv")
