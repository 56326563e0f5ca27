"""A weight-free instrument segmenter for mono (and stereo) endoscopic video: ``classical``.

Laparoscopic instruments are long, straight, rigid shafts of grey metal or
black plastic; tissue is red, yellow or pink, curved and soft. Colour alone
is a weak cue (a plain low-saturation threshold scores IoU about 0.07-0.10 on
CholecSeg8k, 0.096 at its best threshold: white fat, the whitish gallbladder, dark liver and specular
highlights are all low in saturation), but *straight parallel edges with grey
in between* are rare on tissue. The segmenter therefore combines:

1. **Field of view.** Endoscopic frames have a black border outside a
   circular (or rectangular) field of view, whose edge is a strong curve that
   line detectors split into straight pieces. The FOV is the largest
   component brighter than ``fov_min_value`` on the first frame (cached for
   the sequence) and is eroded by ``fov_margin_px``; edges outside it are ignored.
2. **Straight edges.** Line segments of the grey frame from the Fast Line
   Detector (Lee et al., "Outdoor place recognition in urban environments
   using straight lines", ICRA 2014; ``cv.ximgproc.createFastLineDetector``).
   A segment is kept when one of its sides is grey (samples at
   ``edge_grey_offset_px``; an instrument edge has the instrument on one
   side), collinear pieces of an edge broken by blur or highlights are merged
   (:func:`merge_collinear_segments`), and merged segments shorter than
   ``line_min_length_px`` are dropped.
3. **Shaft hypotheses.** Two segments ``i, j`` that are parallel within
   ``parallel_tol_deg`` and whose perpendicular distance lies in
   ``[shaft_min_width_px, shaft_max_width_px]`` and that lie side by side
   (their projections on the axis overlap, ``shaft_min_overlap_ratio``)
   bound a shaft; the hypothesis region is the convex hull of their four
   end points.
4. **Colour check.** A hypothesis is kept when at least
   ``grey_min_fraction`` of its pixels are grey: CIE Lab chroma
   ``|a - 128| + |b - 128| < grey_chroma_max`` (metal reflects the light's
   colour; black plastic has no chroma). Optionally (``extend_max_steps > 0``,
   off by default) each kept shaft grows along its axis while the strip
   ahead stays grey (:func:`extend_shaft`).
5. **Colour refinement** (``refine_iterations`` passes, :func:`refine_by_colour`).
   The shaft hulls are coarse: they include the slot of a grasper's jaw and
   miss the second jaw and the ends the edges do not reach. Each pass learns
   two colour histograms in CIE Lab, the instrument's from the current mask
   and the tissue's from a ring just outside it, and keeps the pixels within
   ``refine_grow_px`` of the mask whose smoothed instrument probability
   exceeds ``refine_min_probability`` (components touching the mask only).
   The models are per frame and local, so the reddish tint that the tissue
   light gives the metal does not matter; the previous frame's models are
   blended in (``refine_memory_weight``), so that a frame with poor hulls
   borrows them. Unlike grabCut below it has no graph cut and no global colour
   model and runs in the mask's bounding box; with the final dilation
   dropped (below) it raised the CholecSeg8k tuning-frame IoU from 0.64 to 0.74.
6. **Depth** (stereo only). Pixels nearer than the depth threshold are
   added: an instrument floats in front of the tissue. The threshold is
   ``depth_max_mm``, else the frame-0 prompts' threshold, else (the tool is
   often absent on frame 0) with ``depth_auto_threshold`` the automatic rule
   of :func:`~amfst_cv.segmentation.prompts.otsu_depth_threshold` on each
   frame (Otsu split accepted only for a well separated near class in a
   histogram valley, so tissue alone adds nothing). The near mask is dilated
   by ``depth_dilate_px``: the stereo matcher's boundary is uncertain and the
   occlusion rim beside the tool has no disparity.
7. **Refinement** (optional, ``grabcut_iterations > 0``): ``cv.grabCut``
   (Rother et al., SIGGRAPH 2004) in the bounding box of the mask, with the
   mask as probable foreground and its ``grabcut_band_px`` surrounding band as
   probable background. Off by default: on CholecSeg8k it lowered the mean
   IoU from 0.60 to 0.44 (the colour models of thin, reflective metal and of
   the whitish gallbladder behind it overlap) and tripled the time.
8. **Temporal propagation.** When no shaft is found in a frame (motion blur
   breaks its edges), the previous mask is warped by the dense flow from the
   previous frame (``prev_flow``, or DIS flow computed on the working
   resolution) and kept for up to ``keep_previous_frames`` frames.

The mask may finally be dilated by ``dilate_px`` (0 by default: the refined
mask follows the instrument's outline; a wider margin for the trackers is a
config value). All pixel parameters apply at the working width
``work_width_px`` (frames are resized to it), so they do not depend on the
input resolution.

Measured on the CholecSeg8k clip (36 frames, 854x480, classes 31+32; tuned on
frames 561-572, ``tools/bench_segmentation.py``): see the README section
"Instrument masks and depth".
"""
from __future__ import annotations

import dataclasses
import logging
import math

import cv2 as cv
import numpy as np

from .._validate import check_frame
from ..config import Config, check_positive, check_range
from ..errors import MissingDependencyError
from .base import SEGMENTERS, check_depth, check_flow
from .prompts import otsu_depth_threshold

__all__ = ["ClassicalConfig", "ClassicalSegmenter", "field_of_view_mask", "shaft_hypotheses", "grey_mask",
           "merge_collinear_segments", "grey_sided_segments", "extend_shaft", "refine_by_colour"]

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, kw_only=True)
class ClassicalConfig(Config):
    """Parameters of :class:`ClassicalSegmenter` (pixel values at the working width).

    Attributes
    ----------
    work_width_px : int
        Frames are resized to this width before processing.
    fov_min_value : int
        Grey level (max over B, G, R) above which a pixel is inside the field of view.
    fov_margin_px : int
        Erosion of the field of view; edges within it are the FOV border, not instruments.
    line_min_segment_px : int
        Shortest segment the line detector reports.
    line_min_length_px : float
        Shortest segment used for shaft hypotheses.
    edge_grey_offset_px : float
        Distance from a segment at which its two sides are sampled for grey, pixels.
    edge_grey_min_fraction : float
        A segment is kept when at least this share of the samples on one of
        its sides is grey (an instrument edge has the instrument on one side).
    merge_angle_tol_deg, merge_offset_px, merge_gap_px : float
        Collinear pieces (angle within the tolerance, end points within the
        offset of the other's line, gap along it at most ``merge_gap_px``) are
        merged into one segment (motion blur and highlights break edges).
    canny_low, canny_high : int
        Canny thresholds of the line detector (grey levels).
    parallel_tol_deg : float
        Largest angle between the two edges of a shaft, degrees.
    shaft_min_width_px, shaft_max_width_px : float
        Range of the perpendicular distance between the two edges of a shaft.
    shaft_min_overlap_ratio : float
        The two edges of a shaft must overlap along its axis by this share of the shorter edge.
    grey_chroma_max : int
        Lab chroma ``|a - 128| + |b - 128|`` below which a pixel is grey (8-bit Lab units).
    grey_min_fraction : float
        Smallest share of grey pixels in a shaft hypothesis.
    extend_step_px, extend_min_grey_fraction, extend_max_steps
        Axis extension of each kept shaft (:func:`extend_shaft`): step length,
        grey share the next strip needs, most steps per end (0 = off).
    depth_max_mm : float or None
        Near threshold for the depth cue; None = take it from the frame-0
        prompts (no depth cue without either).
    depth_open_px : int
        Radius of the opening that cleans the near mask.
    depth_dilate_px : int
        Dilation radius of the near mask (its boundary is the stereo matcher's, uncertain by
        about half its block; the occlusion rim next to the instrument has no disparity).
    depth_auto_threshold : bool
        Without a fixed or frame-0 threshold, find one on each frame's depth (see step 5).
    refine_iterations : int
        Passes of the local colour refinement (:func:`refine_by_colour`; 0 = off).
    refine_grow_px : int
        How far a pass may grow the mask beyond the previous one, pixels.
    refine_ring_inner_px, refine_ring_outer_px : int
        The tissue colour sample is the ring between these two distances from the mask, pixels.
    refine_lightness_bin_lab, refine_ab_bin_lab : int
        Bin widths of the colour histograms for Lab L and for a, b (8-bit Lab units; powers of two).
    refine_blur_sigma_px : float
        Gaussian smoothing of the instrument-probability map before thresholding, pixels (0 = none).
    refine_min_probability : float
        A pixel is instrument when its smoothed probability exceeds this.
    refine_close_px : int
        Radius of the closing of each pass's mask (0 = none).
    refine_memory_weight : float
        Weight of the previous frame's colour histograms in this frame's (0 = each frame on its own):
        a frame whose shaft hulls are poor borrows the colour models of the last good one.
    grabcut_iterations : int
        ``cv.grabCut`` iterations (0 = no refinement).
    grabcut_band_px : int
        Width of the probable-background band around the mask for grabCut.
    dilate_px : int
        Final dilation radius of the mask (0 = none: the refined mask follows the instrument's outline).
    keep_previous_frames : int
        How many consecutive frames without a detection reuse the propagated previous mask.
    propagate_with_flow : bool
        Warp the previous mask with dense flow (``prev_flow`` or DIS) instead of copying it.
    """

    work_width_px: int = 640
    fov_min_value: int = 20
    fov_margin_px: int = 9
    line_min_segment_px: int = 15
    edge_grey_offset_px: float = 3.0
    edge_grey_min_fraction: float = 0.4
    merge_angle_tol_deg: float = 3.0
    merge_offset_px: float = 3.0
    merge_gap_px: float = 10.0
    line_min_length_px: float = 40.0
    canny_low: int = 50
    canny_high: int = 50
    parallel_tol_deg: float = 6.0
    shaft_min_width_px: float = 2.0
    shaft_max_width_px: float = 24.0
    shaft_min_overlap_ratio: float = 0.0
    grey_chroma_max: int = 30
    grey_min_fraction: float = 0.3
    extend_step_px: float = 8.0
    extend_min_grey_fraction: float = 0.6
    extend_max_steps: int = 0
    depth_max_mm: float | None = None
    depth_open_px: int = 2
    depth_dilate_px: int = 3
    depth_auto_threshold: bool = True
    refine_iterations: int = 2
    refine_grow_px: int = 8
    refine_ring_inner_px: int = 4
    refine_ring_outer_px: int = 16
    refine_lightness_bin_lab: int = 32
    refine_ab_bin_lab: int = 8
    refine_blur_sigma_px: float = 1.5
    refine_min_probability: float = 0.6
    refine_close_px: int = 1
    refine_memory_weight: float = 0.5
    grabcut_iterations: int = 0
    grabcut_band_px: int = 8
    dilate_px: int = 0
    keep_previous_frames: int = 3
    propagate_with_flow: bool = True

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name, low in (("work_width_px", 64), ("fov_min_value", 0), ("fov_margin_px", 0),
                          ("line_min_segment_px", 2), ("canny_low", 0), ("canny_high", 0), ("grey_chroma_max", 1),
                          ("depth_open_px", 0), ("depth_dilate_px", 0), ("refine_iterations", 0), ("refine_grow_px", 0),
                          ("refine_ring_inner_px", 0), ("refine_ring_outer_px", 1), ("refine_close_px", 0),
                          ("grabcut_iterations", 0), ("grabcut_band_px", 1), ("dilate_px", 0),
                          ("keep_previous_frames", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{owner}.{name} must be an int >= {low}, got {value!r}")
        check_positive(owner, "line_min_length_px", self.line_min_length_px)
        check_positive(owner, "edge_grey_offset_px", self.edge_grey_offset_px)
        check_range(owner, "edge_grey_min_fraction", self.edge_grey_min_fraction, 0.0, 1.0)
        check_range(owner, "merge_angle_tol_deg", self.merge_angle_tol_deg, 0.0, 45.0)
        check_positive(owner, "merge_offset_px", self.merge_offset_px, allow_zero=True)
        check_positive(owner, "merge_gap_px", self.merge_gap_px, allow_zero=True)
        check_range(owner, "parallel_tol_deg", self.parallel_tol_deg, 0.0, 45.0)
        check_positive(owner, "shaft_min_width_px", self.shaft_min_width_px, allow_zero=True)
        check_positive(owner, "shaft_max_width_px", self.shaft_max_width_px)
        if self.shaft_max_width_px <= self.shaft_min_width_px:
            raise ValueError(f"{owner}.shaft_max_width_px must exceed shaft_min_width_px")
        check_range(owner, "shaft_min_overlap_ratio", self.shaft_min_overlap_ratio, 0.0, 1.0)
        check_range(owner, "grey_min_fraction", self.grey_min_fraction, 0.0, 1.0)
        check_positive(owner, "extend_step_px", self.extend_step_px)
        check_range(owner, "extend_min_grey_fraction", self.extend_min_grey_fraction, 0.0, 1.0)
        if isinstance(self.extend_max_steps, bool) or not isinstance(self.extend_max_steps, int) \
                or self.extend_max_steps < 0:
            raise ValueError(f"{owner}.extend_max_steps must be an int >= 0, got {self.extend_max_steps!r}")
        if self.depth_max_mm is not None:
            check_positive(owner, "depth_max_mm", self.depth_max_mm)
        if self.refine_ring_outer_px <= self.refine_ring_inner_px:
            raise ValueError(f"{owner}.refine_ring_outer_px must exceed refine_ring_inner_px")
        for name in ("refine_lightness_bin_lab", "refine_ab_bin_lab"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value not in (1, 2, 4, 8, 16, 32, 64, 128):
                raise ValueError(f"{owner}.{name} must be a power of two in [1, 128], got {value!r}")
        check_positive(owner, "refine_blur_sigma_px", self.refine_blur_sigma_px, allow_zero=True)
        check_range(owner, "refine_min_probability", self.refine_min_probability, 0.0, 1.0)
        check_range(owner, "refine_memory_weight", self.refine_memory_weight, 0.0, 1.0)


def field_of_view_mask(frame_bgr: np.ndarray, *, min_value: int) -> np.ndarray:
    """Largest connected region brighter than ``min_value`` (the endoscope's field of view).

    Parameters
    ----------
    frame_bgr : numpy.ndarray, shape (H, W, 3), uint8
    min_value : int
        Grey level threshold on ``max(B, G, R)``.

    Returns
    -------
    numpy.ndarray, shape (H, W), uint8 (1 inside, 0 outside)
    """
    bright = (frame_bgr.max(axis=2) > min_value).astype(np.uint8)
    n, labels, stats, _ = cv.connectedComponentsWithStats(bright, connectivity=8)
    if n <= 1:
        return np.ones(frame_bgr.shape[:2], np.uint8)  # an all-dark frame: no border to exclude
    largest = 1 + int(np.argmax(stats[1:, cv.CC_STAT_AREA]))
    fov = (labels == largest).astype(np.uint8)
    # holes inside the field of view (dark shafts, shadows) belong to it
    contours, _ = cv.findContours(fov, cv.RETR_EXTERNAL, cv.CHAIN_APPROX_SIMPLE)
    cv.drawContours(fov, contours, -1, 1, thickness=cv.FILLED)
    return fov


def grey_mask(frame_bgr: np.ndarray, *, chroma_max: int, lab: np.ndarray | None = None) -> np.ndarray:
    """Pixels of low Lab chroma ``|a - 128| + |b - 128| < chroma_max``, shape (H, W) bool.

    ``lab`` (the frame in 8-bit CIE Lab, ``cv.COLOR_BGR2LAB``) saves the conversion when the caller has it.
    """
    if lab is None:
        lab = cv.cvtColor(frame_bgr, cv.COLOR_BGR2LAB)
    _, a, b = cv.split(lab)
    # uint8 OpenCV arithmetic (saturating; |a-128| + |b-128| <= 254 fits) is several times faster than int16 numpy
    chroma = cv.add(cv.absdiff(a, 128), cv.absdiff(b, 128))
    return chroma < chroma_max


def grey_sided_segments(segs_xyxy: np.ndarray, grey: np.ndarray, *, offset_px: float, min_fraction: float,
                        samples: int = 5) -> np.ndarray:
    """Which segments have grey pixels on at least one side.

    Parameters
    ----------
    segs_xyxy : numpy.ndarray, shape (L, 4), float32, pixels
    grey : numpy.ndarray, shape (H, W), bool
        Grey-pixel mask (:func:`grey_mask`).
    offset_px : float
        Sampling distance from the segment, pixels.
    min_fraction : float
        Share of grey samples required on one side.
    samples : int
        Samples per side, spread over 10 %-90 % of the segment.

    Returns
    -------
    numpy.ndarray, shape (L,), bool
    """
    segs = np.asarray(segs_xyxy, np.float32).reshape(-1, 4)
    h, w = grey.shape
    t = np.linspace(0.1, 0.9, samples, dtype=np.float32)
    along = segs[:, None, :2] + (segs[:, None, 2:] - segs[:, None, :2]) * t[None, :, None]  # (L, S, 2)
    d = segs[:, 2:] - segs[:, :2]
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-6)[:, None]
    best = np.zeros(segs.shape[0], np.float32)
    for sign in (1.0, -1.0):
        q = along + sign * offset_px * normal[:, None, :]
        x = np.clip(np.rint(q[..., 0]).astype(np.intp), 0, w - 1)
        y = np.clip(np.rint(q[..., 1]).astype(np.intp), 0, h - 1)
        best = np.maximum(best, grey[y, x].mean(axis=1))
    return best >= min_fraction


def merge_collinear_segments(segs_xyxy: np.ndarray, *, angle_tol_deg: float, offset_px: float,
                             gap_px: float) -> np.ndarray:
    """Merge collinear pieces of a broken edge into single segments.

    Two segments are linked when their angle differs by at most
    ``angle_tol_deg``, both end points of one lie within ``offset_px`` of the
    other's line, and the gap between them along that line is at most
    ``gap_px``; linked groups (connected components of the link graph) are
    replaced by the extent of their end points projected on the longest
    member's line. Vectorised over all pairs (``L x L`` arrays).

    Parameters
    ----------
    segs_xyxy : numpy.ndarray, shape (L, 4), float32, pixels

    Returns
    -------
    numpy.ndarray, shape (M, 4), float32, pixels, M <= L
    """
    segs = np.asarray(segs_xyxy, np.float32).reshape(-1, 4)
    n = segs.shape[0]
    if n < 2:
        return segs
    p, q = segs[:, :2], segs[:, 2:]
    d = q - p
    length = np.hypot(d[:, 0], d[:, 1])
    axis = d / np.maximum(length, 1e-6)[:, None]
    normal = np.stack([-axis[:, 1], axis[:, 0]], axis=1)
    theta = np.arctan2(d[:, 1], d[:, 0])
    dtheta = np.abs((theta[:, None] - theta[None, :] + np.pi / 2) % np.pi - np.pi / 2)
    rp = p[None, :, :] - p[:, None, :]  # [i, j]: j's start relative to i's start
    rq = q[None, :, :] - p[:, None, :]
    off_p = np.abs((rp * normal[:, None, :]).sum(-1))
    off_q = np.abs((rq * normal[:, None, :]).sum(-1))
    tp = (rp * axis[:, None, :]).sum(-1)
    tq = (rq * axis[:, None, :]).sum(-1)
    gap = np.maximum(np.minimum(tp, tq) - length[:, None], -np.maximum(tp, tq))
    link = (dtheta <= math.radians(angle_tol_deg)) & (off_p <= offset_px) & (off_q <= offset_px) & (gap <= gap_px)
    link |= link.T
    labels = np.arange(n)
    for _ in range(n):  # label propagation to the smallest index in each component
        new = np.minimum(np.where(link, labels[None, :], n).min(axis=1), labels)
        if np.array_equal(new, labels):
            break
        labels = new
    out = []
    for c in np.unique(labels):
        members = np.flatnonzero(labels == c)
        if members.size == 1:
            out.append(segs[members[0]])
            continue
        i = members[np.argmax(length[members])]
        t = np.concatenate([(p[members] - p[i]) @ axis[i], (q[members] - p[i]) @ axis[i]])
        a, b = p[i] + t.min() * axis[i], p[i] + t.max() * axis[i]
        out.append(np.array([a[0], a[1], b[0], b[1]], np.float32))
    return np.array(out, np.float32).reshape(-1, 4)


def extend_shaft(hull: np.ndarray, grey: np.ndarray, valid: np.ndarray, *, step_px: float,
                 min_fraction: float, max_steps: int) -> np.ndarray:
    """Extend a shaft hypothesis along its axis while the strip ahead stays grey.

    The hull's minimum-area rectangle gives the axis ``u`` and the width; the
    rectangle grows by ``step_px`` at each end for as long as the next strip
    (full width, ``step_px`` long) is at least ``min_fraction`` grey pixels and
    inside ``valid`` (the field of view) — so a shaft whose edges are found on
    only part of its length (dark marking bands, blur) is completed up to the
    point where it leaves the grey (tissue, or the image border).

    Parameters
    ----------
    hull : numpy.ndarray, shape (K, 1, 2), int32, pixels
    grey, valid : numpy.ndarray, shape (H, W), bool
    step_px, min_fraction : float
    max_steps : int
        Largest number of steps per end.

    Returns
    -------
    numpy.ndarray, shape (4, 1, 2), int32
        Corners of the extended rectangle.
    """
    (cx, cy), (rw, rh), angle = cv.minAreaRect(hull.reshape(-1, 2).astype(np.float32))
    a = math.radians(angle)
    u = np.array([math.cos(a), math.sin(a)], np.float32)
    length, width = rw, rh
    if rh > rw:
        u = np.array([-u[1], u[0]], np.float32)
        length, width = rh, rw
    n = np.array([-u[1], u[0]], np.float32)
    c = np.array([cx, cy], np.float32)
    h, w = grey.shape
    across = np.linspace(-width / 2, width / 2, 5, dtype=np.float32)
    along = np.linspace(0.0, step_px, 4, dtype=np.float32)
    ends = [length / 2, length / 2]
    for e, sign in enumerate((1.0, -1.0)):
        for _ in range(max_steps):
            t = ends[e] + along
            pts = c + sign * t[:, None, None] * u + across[None, :, None] * n  # (4, 5, 2)
            x = np.rint(pts[..., 0]).astype(np.intp)
            y = np.rint(pts[..., 1]).astype(np.intp)
            inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
            if not inside.all():
                break
            if not valid[y, x].all() or grey[y, x].mean() < min_fraction:
                break
            ends[e] += step_px
    corners = np.array([c + ends[0] * u + width / 2 * n, c + ends[0] * u - width / 2 * n,
                        c - ends[1] * u - width / 2 * n, c - ends[1] * u + width / 2 * n], np.float32)
    return np.rint(corners).astype(np.int32).reshape(4, 1, 2)


def _disk(radius_px: int) -> np.ndarray:
    return cv.getStructuringElement(cv.MORPH_ELLIPSE, (2 * radius_px + 1,) * 2)


def refine_by_colour(lab: np.ndarray, mask: np.ndarray, valid: np.ndarray, *, iterations: int, grow_px: int,
                     ring_inner_px: int, ring_outer_px: int, lightness_bin_lab: int, ab_bin_lab: int,
                     blur_sigma_px: float, min_probability: float, close_px: int, memory: dict | None = None,
                     memory_weight: float = 0.0) -> np.ndarray:
    """Local colour refinement of a coarse instrument mask (a cheap, graph-free stand-in for grabCut).

    Each pass builds two colour histograms in CIE Lab: the instrument's from
    the current mask and the tissue's from the ring between ``ring_inner_px``
    and ``ring_outer_px`` around it (inside ``valid``). The instrument
    probability ``h_inst / (h_inst + h_tissue)`` of every pixel's bin is
    smoothed (Gaussian, ``blur_sigma_px``) and thresholded at
    ``min_probability`` within ``grow_px`` of the current mask; the result
    is closed (``close_px``) and only its components that overlap the current
    mask are kept. The tissue model is local (the colours right next to this
    instrument), so it separates the instrument from its own surroundings even
    where a global grey/colour rule fails: metal tinted by the red light of
    the tissue, the slot of a grasper's jaw showing the tissue behind, the
    shadowed rim of the shaft. Everything runs in the bounding box of the
    mask plus the reach of the passes.

    Parameters
    ----------
    lab : numpy.ndarray, shape (H, W, 3), uint8
        The frame in 8-bit Lab (``cv.COLOR_BGR2LAB``).
    mask : numpy.ndarray, shape (H, W), uint8
        Coarse mask (0/1).
    valid : numpy.ndarray, shape (H, W), uint8 or bool
        Where the result may lie and the tissue sample is taken (the field of view).
    iterations, grow_px, ring_inner_px, ring_outer_px, lightness_bin_lab, ab_bin_lab : int
        See the ``refine_*`` fields of :class:`ClassicalConfig`.
    blur_sigma_px, min_probability : float
        See the ``refine_*`` fields of :class:`ClassicalConfig`.
    close_px : int
        See ``refine_close_px``.
    memory : dict, optional
        Sequence state: ``memory["model"]`` holds the last pass's normalised
        ``(h_inst, h_tissue)`` histograms, read at the start (when
        ``memory_weight > 0``) and written at the end.
    memory_weight : float
        Weight of ``memory["model"]`` in every pass's histograms (``refine_memory_weight``).

    Returns
    -------
    numpy.ndarray, shape (H, W), uint8 (0/1)
        The refined mask; ``mask`` itself when it is empty, and the last
        non-empty pass's result when a pass would remove everything.
    """
    if iterations <= 0 or not mask.any():
        return mask
    h, w = mask.shape
    reach = iterations * grow_px + ring_outer_px + int(math.ceil(3 * blur_sigma_px)) + 1
    x, y, bw, bh = cv.boundingRect(mask)
    x0, y0 = max(0, x - reach), max(0, y - reach)
    x1, y1 = min(w, x + bw + reach), min(h, y + bh + reach)
    box = np.ascontiguousarray(lab[y0:y1, x0:x1])
    inside = valid[y0:y1, x0:x1] > 0
    current = np.ascontiguousarray(mask[y0:y1, x0:x1], dtype=np.uint8)
    n_ab = 256 // ab_bin_lab
    idx = ((box[..., 0] // lightness_bin_lab).astype(np.int32) * (n_ab * n_ab)
           + (box[..., 1] // ab_bin_lab).astype(np.int32) * n_ab + (box[..., 2] // ab_bin_lab).astype(np.int32))
    n_bins = (256 // lightness_bin_lab) * n_ab * n_ab
    eps = 1e-4  # unseen colours get probability 1/2
    previous = None
    if memory is not None and memory_weight > 0 and memory.get("model") is not None \
            and memory["model"][0].shape == (n_bins,):
        previous = memory["model"]
    model = None
    for _ in range(iterations):
        seed = current > 0
        # distance to the mask (0 on it): one transform instead of three large dilations
        dist = cv.distanceTransform((~seed).astype(np.uint8), cv.DIST_L2, 5)
        ring = (dist > max(ring_inner_px, 0.5)) & (dist <= ring_outer_px) & inside
        h_inst = np.bincount(idx[seed], minlength=n_bins).astype(np.float32)
        h_tissue = np.bincount(idx[ring], minlength=n_bins).astype(np.float32)
        h_inst /= max(float(h_inst.sum()), 1.0)
        h_tissue /= max(float(h_tissue.sum()), 1.0)
        if previous is not None:
            h_inst = (1 - memory_weight) * h_inst + memory_weight * previous[0]
            h_tissue = (1 - memory_weight) * h_tissue + memory_weight * previous[1]
        model = (h_inst, h_tissue)
        prob = ((h_inst + eps) / (h_inst + h_tissue + 2 * eps))[idx]
        if blur_sigma_px > 0:
            prob = cv.GaussianBlur(prob, (0, 0), blur_sigma_px)
        reach_mask = dist <= grow_px
        new = (reach_mask & inside & (prob > min_probability)).astype(np.uint8)
        if close_px > 0:
            new = cv.morphologyEx(new, cv.MORPH_CLOSE, _disk(close_px))
        n, labels = cv.connectedComponents(new, connectivity=8)
        keep = np.zeros(n, bool)
        keep[np.unique(labels[seed])] = True
        keep[0] = False
        new = keep[labels].astype(np.uint8)
        if not new.any():
            break
        current = new
    if memory is not None and model is not None:
        memory["model"] = model
    out = np.zeros_like(mask, dtype=np.uint8)
    out[y0:y1, x0:x1] = current
    return out


def shaft_hypotheses(lines_xyxy: np.ndarray, *, parallel_tol_deg: float, min_width_px: float,
                     max_width_px: float, min_overlap_ratio: float = 0.0) -> list[np.ndarray]:
    """Convex hulls of pairs of parallel, side-by-side segments at a shaft-like distance.

    Parameters
    ----------
    lines_xyxy : numpy.ndarray, shape (L, 4), float32, pixels
        Segments ``(x1, y1, x2, y2)``.
    parallel_tol_deg, min_width_px, max_width_px : float
        See :class:`ClassicalConfig`.
    min_overlap_ratio : float
        The projections of the two segments on the first one's axis must
        overlap by at least this share of the shorter one (0: they must touch
        or overlap; segments one after the other along a line are no shaft).

    Returns
    -------
    list of numpy.ndarray, each (K, 1, 2) int32
        Hull polygons (``cv.fillConvexPoly`` input), one per pair.
    """
    segs = np.asarray(lines_xyxy, np.float32).reshape(-1, 4)
    if segs.shape[0] < 2:
        return []
    theta = np.arctan2(segs[:, 3] - segs[:, 1], segs[:, 2] - segs[:, 0])
    mid = np.stack([(segs[:, 0] + segs[:, 2]) / 2, (segs[:, 1] + segs[:, 3]) / 2], axis=1)
    length = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    tol = math.radians(parallel_tol_deg)
    hulls = []
    for i in range(segs.shape[0] - 1):
        j = np.arange(i + 1, segs.shape[0])
        # angle between undirected lines, in [0, pi/2]
        dtheta = np.abs((theta[j] - theta[i] + np.pi / 2) % np.pi - np.pi / 2)
        axis = np.array([math.cos(theta[i]), math.sin(theta[i])], np.float32)
        normal = np.array([-axis[1], axis[0]], np.float32)
        dist = np.abs((mid[j] - segs[i, :2]) @ normal)
        # overlap of the projections on segment i's axis
        half_i = length[i] / 2
        a = (segs[j, :2] - mid[i]) @ axis
        b = (segs[j, 2:] - mid[i]) @ axis
        overlap = np.minimum(half_i, np.maximum(a, b)) - np.maximum(-half_i, np.minimum(a, b))
        side_by_side = overlap >= min_overlap_ratio * np.minimum(length[i], length[j])
        for k in j[(dtheta <= tol) & (dist >= min_width_px) & (dist <= max_width_px) & side_by_side]:
            pts = np.array([segs[i, :2], segs[i, 2:], segs[k, :2], segs[k, 2:]], np.float32)
            hulls.append(cv.convexHull(pts).astype(np.int32))
    return hulls


@SEGMENTERS.register("classical")
class ClassicalSegmenter:
    """Weight-free instrument segmenter: straight grey shafts, colour refinement, depth, temporal propagation.

    Parameters
    ----------
    config : ClassicalConfig, optional

    Notes
    -----
    Sequence state: the field of view (first frame), the previous mask and
    grey frame (propagation), the last colour models (refinement), the frame-0 depth threshold. ``reset`` clears it.
    """

    name = "classical"
    config_class = ClassicalConfig

    def __init__(self, config: ClassicalConfig | None = None) -> None:
        if config is None:
            config = ClassicalConfig()
        if not isinstance(config, ClassicalConfig):
            raise TypeError(f"config must be a ClassicalConfig, got {type(config).__name__}")
        if not hasattr(cv, "ximgproc"):
            raise MissingDependencyError("the classical segmenter needs cv.ximgproc: "
                                         "pip install opencv-contrib-python-headless")
        self.config = config
        self._lines = cv.ximgproc.createFastLineDetector(
            length_threshold=config.line_min_segment_px, distance_threshold=1.41421356,
            canny_th1=float(config.canny_low), canny_th2=float(config.canny_high), canny_aperture_size=3,
            do_merge=False)  # FLD's own merge is quadratic in Python-visible time; ours is vectorised
        self._dis = None
        self.reset()

    def reset(self) -> None:
        """Forget the sequence (field of view, previous mask, depth threshold)."""
        self._shape_hw: tuple[int, int] | None = None
        self._inner_fov: np.ndarray | None = None
        self._colour_memory: dict = {}
        self._prev_mask: np.ndarray | None = None
        self._prev_grey: np.ndarray | None = None
        self._age = 0
        self._depth_max_mm = self.config.depth_max_mm

    def init(self, frame_bgr: np.ndarray, *, prompts=None, depth_mm: np.ndarray | None = None) -> np.ndarray:
        """Start a sequence on ``frame_bgr``; returns its mask, shape (H, W) bool.

        The prompts' depth threshold (``prompts.threshold_mm``) becomes the
        depth cue's threshold unless the configuration fixes one.
        """
        self.reset()
        if prompts is not None and self.config.depth_max_mm is None:
            threshold = float(getattr(prompts, "threshold_mm", float("nan")))
            if math.isfinite(threshold):
                self._depth_max_mm = threshold
        return self.segment(frame_bgr, depth_mm=depth_mm)

    def segment(self, frame_bgr: np.ndarray, *, depth_mm: np.ndarray | None = None,
                prev_flow: np.ndarray | None = None) -> np.ndarray:
        """Instrument mask of the next frame.

        Parameters
        ----------
        frame_bgr : numpy.ndarray, shape (H, W, 3), uint8
        depth_mm : numpy.ndarray, shape (H, W), float32, millimetres, optional
        prev_flow : numpy.ndarray, shape (H, W, 2), float32, pixels, optional
            Flow from the previous frame to this one.

        Returns
        -------
        numpy.ndarray, shape (H, W), bool
        """
        cfg = self.config
        check_frame(frame_bgr, "frame_bgr")
        if frame_bgr.ndim != 3:
            raise ValueError(f"frame_bgr must be a BGR (H, W, 3) frame, got shape {frame_bgr.shape}")
        h, w = frame_bgr.shape[:2]
        if self._shape_hw is not None and self._shape_hw != (h, w):
            raise ValueError(f"frame_bgr is {w}x{h}, but the sequence started at {self._shape_hw[1]}x{self._shape_hw[0]}")
        depth_mm = check_depth(depth_mm, (h, w))
        prev_flow = check_flow(prev_flow, (h, w))
        scale = cfg.work_width_px / w
        size = (cfg.work_width_px, max(2, int(round(h * scale))))
        small = cv.resize(frame_bgr, size, interpolation=cv.INTER_AREA) if size != (w, h) else frame_bgr
        grey = cv.cvtColor(small, cv.COLOR_BGR2GRAY)
        lab = cv.cvtColor(small, cv.COLOR_BGR2LAB)
        if self._inner_fov is None:
            self._shape_hw = (h, w)
            fov = field_of_view_mask(small, min_value=cfg.fov_min_value)
            r = cfg.fov_margin_px
            self._inner_fov = cv.erode(fov, cv.getStructuringElement(cv.MORPH_ELLIPSE, (2 * r + 1,) * 2)) if r else fov

        mask = self._shafts(small, grey, lab)
        if mask.any() and cfg.refine_iterations > 0:
            mask = self._refine(lab, mask)
        if depth_mm is not None:
            threshold = self._depth_max_mm
            if threshold is None and cfg.depth_auto_threshold:
                found = otsu_depth_threshold(depth_mm)
                threshold = found if math.isfinite(found) else None
            if threshold is not None:
                near = self._near(depth_mm, size, threshold)
                if cfg.depth_dilate_px > 0 and near.any():
                    near = cv.dilate(near, _disk(cfg.depth_dilate_px))
                mask |= near
        if mask.any() and cfg.grabcut_iterations > 0:
            mask = self._grabcut(small, mask)

        if mask.any():
            self._age = 0
        elif self._prev_mask is not None and self._age < cfg.keep_previous_frames:
            mask = self._propagate(grey, prev_flow, scale)
            self._age += 1
        # the undilated mask is propagated, so that repeated propagation does not grow it
        self._prev_mask = mask
        self._prev_grey = grey
        if mask.any() and cfg.dilate_px > 0:
            r = cfg.dilate_px
            mask = cv.dilate(mask, cv.getStructuringElement(cv.MORPH_ELLIPSE, (2 * r + 1,) * 2))
        if size != (w, h):
            mask = cv.resize(mask, (w, h), interpolation=cv.INTER_NEAREST)
        return mask.astype(bool)

    # -- cues ---------------------------------------------------------------------------------------------------
    def _shafts(self, small: np.ndarray, grey: np.ndarray, lab: np.ndarray) -> np.ndarray:
        cfg = self.config
        hs, ws = grey.shape
        out = np.zeros((hs, ws), np.uint8)
        lines = self._lines.detect(grey)
        if lines is None:
            return out
        grey_px = grey_mask(small, chroma_max=cfg.grey_chroma_max, lab=lab)
        segs = lines.reshape(-1, 4)
        segs = segs[grey_sided_segments(segs, grey_px, offset_px=cfg.edge_grey_offset_px,
                                        min_fraction=cfg.edge_grey_min_fraction)]
        segs = merge_collinear_segments(segs, angle_tol_deg=cfg.merge_angle_tol_deg, offset_px=cfg.merge_offset_px,
                                        gap_px=cfg.merge_gap_px)
        length = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
        x1 = np.clip(segs[:, 0].astype(int), 0, ws - 1)
        y1 = np.clip(segs[:, 1].astype(int), 0, hs - 1)
        x2 = np.clip(segs[:, 2].astype(int), 0, ws - 1)
        y2 = np.clip(segs[:, 3].astype(int), 0, hs - 1)
        keep = (length >= cfg.line_min_length_px) & (self._inner_fov[y1, x1] > 0) & (self._inner_fov[y2, x2] > 0)
        hulls = shaft_hypotheses(segs[keep], parallel_tol_deg=cfg.parallel_tol_deg,
                                 min_width_px=cfg.shaft_min_width_px, max_width_px=cfg.shaft_max_width_px,
                                 min_overlap_ratio=cfg.shaft_min_overlap_ratio)
        if not hulls:
            return out
        tmp = np.zeros_like(out)
        for hull in hulls:
            x, y, bw, bh = cv.boundingRect(hull)
            tmp[y:y + bh, x:x + bw] = 0
            cv.fillConvexPoly(tmp, hull, 1)
            inside = tmp[y:y + bh, x:x + bw] > 0
            if inside.any() and grey_px[y:y + bh, x:x + bw][inside].mean() >= cfg.grey_min_fraction:
                out[y:y + bh, x:x + bw] |= inside.astype(np.uint8)
                if cfg.extend_max_steps > 0:
                    rect = extend_shaft(hull, grey_px, self._inner_fov > 0, step_px=cfg.extend_step_px,
                                        min_fraction=cfg.extend_min_grey_fraction, max_steps=cfg.extend_max_steps)
                    cv.fillConvexPoly(out, rect, 1)
        return out

    def _refine(self, lab: np.ndarray, mask: np.ndarray) -> np.ndarray:
        cfg = self.config
        return refine_by_colour(lab, mask, self._inner_fov, iterations=cfg.refine_iterations,
                                grow_px=cfg.refine_grow_px, ring_inner_px=cfg.refine_ring_inner_px,
                                ring_outer_px=cfg.refine_ring_outer_px, lightness_bin_lab=cfg.refine_lightness_bin_lab,
                                ab_bin_lab=cfg.refine_ab_bin_lab, blur_sigma_px=cfg.refine_blur_sigma_px,
                                min_probability=cfg.refine_min_probability, close_px=cfg.refine_close_px,
                                memory=self._colour_memory, memory_weight=cfg.refine_memory_weight)

    def _near(self, depth_mm: np.ndarray, size_wh: tuple[int, int], threshold_mm: float) -> np.ndarray:
        depth = cv.resize(depth_mm.astype(np.float32), size_wh, interpolation=cv.INTER_NEAREST)
        with np.errstate(invalid="ignore"):
            near = ((depth < threshold_mm) & (self._inner_fov > 0)).astype(np.uint8)
        r = self.config.depth_open_px
        if r:
            near = cv.morphologyEx(near, cv.MORPH_OPEN, cv.getStructuringElement(cv.MORPH_ELLIPSE, (2 * r + 1,) * 2))
        return near

    def _grabcut(self, small: np.ndarray, mask: np.ndarray) -> np.ndarray:
        cfg = self.config
        band = cfg.grabcut_band_px
        x, y, bw, bh = cv.boundingRect(mask)
        x0, y0 = max(0, x - 2 * band), max(0, y - 2 * band)
        x1, y1 = min(small.shape[1], x + bw + 2 * band), min(small.shape[0], y + bh + 2 * band)
        roi = np.ascontiguousarray(small[y0:y1, x0:x1])
        m = mask[y0:y1, x0:x1]
        ring = cv.dilate(m, cv.getStructuringElement(cv.MORPH_ELLIPSE, (2 * band + 1,) * 2))
        gc = np.full(m.shape, cv.GC_BGD, np.uint8)
        gc[ring > 0] = cv.GC_PR_BGD
        gc[m > 0] = cv.GC_PR_FGD
        bgd = np.zeros((1, 65), np.float64)
        fgd = np.zeros((1, 65), np.float64)
        cv.grabCut(roi, gc, None, bgd, fgd, cfg.grabcut_iterations, cv.GC_INIT_WITH_MASK)
        out = np.zeros_like(mask)
        out[y0:y1, x0:x1] = ((gc == cv.GC_FGD) | (gc == cv.GC_PR_FGD)).astype(np.uint8)
        return out

    def _propagate(self, grey: np.ndarray, prev_flow: np.ndarray | None, scale: float) -> np.ndarray:
        prev = self._prev_mask
        if not self.config.propagate_with_flow:
            return prev.copy()
        hs, ws = grey.shape
        if prev_flow is not None:
            flow = cv.resize(prev_flow.astype(np.float32), (ws, hs), interpolation=cv.INTER_LINEAR) * np.float32(scale)
            # backward warp needs the flow current -> previous; the forward flow at the target is a first-order stand-in
            back = -flow
        else:
            if self._dis is None:
                self._dis = cv.DISOpticalFlow_create(cv.DISOPTICAL_FLOW_PRESET_ULTRAFAST)
            back = self._dis.calc(grey, self._prev_grey, None)  # current -> previous, for backward warping
        xs, ys = np.meshgrid(np.arange(ws, dtype=np.float32), np.arange(hs, dtype=np.float32))
        return cv.remap(prev, xs + back[..., 0], ys + back[..., 1], cv.INTER_NEAREST,
                        borderMode=cv.BORDER_CONSTANT, borderValue=0)
