"""Annotated frames: red points (hollow when occluded), blue trails with black tails, mask overlay."""
from __future__ import annotations

import numpy as np
import pytest

from amfst_cv.io.annotate import AnnotationStyle, TrackAnnotator, draw_tracks

GREY = 128
STYLE = AnnotationStyle(point_radius_px=4, line_thickness_px=1, trail_frames=10, show_text=False)


def _grey(h=60, w=100):
    return np.full((h, w, 3), GREY, np.uint8)


def test_filled_and_hollow_points():
    trail = np.array([[[20.0, 30.0], [70.0, 30.0]]])
    out = draw_tracks(_grey(), trail, np.array([[True, False]]), style=STYLE)
    assert tuple(out[30, 20]) == (0, 0, 255)              # visible: filled red at its centre
    assert tuple(out[30, 70]) == (GREY, GREY, GREY)       # occluded: hollow, centre untouched
    ring = out[30, 74]                                    # on the outline, radius 4 px to the right
    assert ring[2] > 200 and ring[0] < 80


def test_trail_goes_from_black_tail_to_blue_head():
    # one point moving right 8 px per frame along y = 30, 10 frames
    xs = 10.0 + 8.0 * np.arange(10)
    trail = np.stack([xs, np.full(10, 30.0)], axis=1)[:, None, :]
    out = draw_tracks(_grey(), trail, np.ones((10, 1), bool), style=STYLE)
    head = out[30, int(xs[-2]) + 2]   # newest segment, away from the point's circle
    tail = out[30, int(xs[0]) + 4]    # oldest segment
    assert head[0] > 180 and head[2] < 80                 # blue
    assert tail.max() < 70                                # nearly black


def test_no_segment_across_an_occlusion():
    trail = np.array([[[10.0, 30.0]], [[50.0, 30.0]], [[90.0, 30.0]]])
    vis = np.array([[True], [False], [True]])
    out = draw_tracks(_grey(), trail, vis, style=STYLE)
    assert tuple(out[30, 30]) == (GREY, GREY, GREY) and tuple(out[30, 70]) == (GREY, GREY, GREY)


def test_mask_overlay_tints_only_the_mask():
    mask = np.zeros((60, 100), bool)
    mask[:, :50] = True
    out = draw_tracks(_grey(), np.full((1, 1, 2), np.nan), np.zeros((1, 1), bool), mask=mask, style=STYLE)
    a = STYLE.mask_alpha
    np.testing.assert_allclose(out[10, 10], [(1 - a) * GREY, (1 - a) * GREY + a * 255, (1 - a) * GREY], atol=1)
    assert tuple(out[10, 80]) == (GREY, GREY, GREY)


def test_annotator_keeps_a_bounded_trail_and_checks_shapes():
    ann = TrackAnnotator(style=STYLE)
    frame = _grey()
    for t in range(25):
        out = ann.draw(frame, np.array([[5.0 + 3 * t, 20.0]]), np.array([True]), frame_index=t)
    assert len(ann._xy) == STYLE.trail_frames
    # x of the trail's tail: 5 + 3 * 15 = 50; nothing drawn left of it
    assert (out[20, :47] == GREY).all() and out[20, 52].max() < 100
    assert (frame == GREY).all()                           # input untouched
    with pytest.raises(ValueError, match="earlier frames had 1"):
        ann.draw(frame, np.zeros((2, 2)), np.ones(2, bool))


def test_style_validation():
    with pytest.raises(ValueError, match="mask_alpha"):
        AnnotationStyle(mask_alpha=1.5)
    with pytest.raises(ValueError, match="point_bgr"):
        AnnotationStyle(point_bgr=(0, 0, 300))
    assert AnnotationStyle.from_dict({"point_bgr": [1, 2, 3]}).point_bgr == (1, 2, 3)


def test_sizes_scale_with_wide_frames():
    style = AnnotationStyle(point_radius_px=4, hollow_thickness_px=1, line_thickness_px=2, text_scale=0.8)
    assert style.sizes_for(320) == (4, 1, 2, 0.8)               # never smaller than given
    assert style.sizes_for(1280) == (8, 2, 4, 1.6)              # 1280 / 640 = 2
    assert AnnotationStyle(reference_width_px=None).sizes_for(1280)[0] == 4
    out = draw_tracks(np.full((40, 1280, 3), GREY, np.uint8), np.array([[[100.0, 20.0]]]), np.ones((1, 1), bool),
                      style=AnnotationStyle(show_text=False))
    assert tuple(out[20, 107]) == (0, 0, 255) and tuple(out[20, 110]) == (GREY, GREY, GREY)   # radius 8


@pytest.mark.parametrize("centre_xy", [(-3.0, 20.0), (61.0, 20.0), (30.0, -4.0), (30.0, 43.0), (-4.0, -4.0),
                                       (-9.0, 20.0), (80.0, 80.0)])
def test_points_at_and_beyond_the_border_draw_only_their_pixels_inside(centre_xy):
    # a disc of radius 4 centred on or outside the frame's edge: exactly its pixels inside the frame,
    # no wrap-around to the opposite edge or the next row, no error for centres far outside
    h, w = 40, 58
    style = AnnotationStyle(reference_width_px=None, show_text=False)
    out = draw_tracks(np.zeros((h, w, 3), np.uint8), np.array([[centre_xy]]), np.array([[True]]), style=style)
    yy, xx = np.mgrid[0:h, 0:w]
    r = style.point_radius_px
    expected = (xx - centre_xy[0]) ** 2 + (yy - centre_xy[1]) ** 2 <= r * r + r
    assert np.array_equal(np.all(out == style.point_bgr, axis=2), expected)
    assert np.count_nonzero(out.any(axis=2)) == expected.sum()


def test_later_marks_win_where_they_overlap():
    # a newer segment is drawn over an older one, and points over every segment
    style = AnnotationStyle(reference_width_px=None, show_text=False, trail_frames=3)
    trail = np.array([[[10.0, 10.0]], [[30.0, 10.0]], [[10.0, 10.0]]])  # out and back along the same line
    out = draw_tracks(np.zeros((20, 40, 3), np.uint8), trail, np.ones((3, 1), bool), style=style)
    assert tuple(out[10, 20]) == style.trail_head_bgr  # the newest segment covers the older one
    assert tuple(out[10, 10]) == style.point_bgr
