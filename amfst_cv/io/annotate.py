"""Annotated video frames in the style of the A-MFST paper's occlusion figure (SPEC 5).

The paper shows "red circles [...] the tracking points on tissue. Blue lines
with black tails show the tracking trajectories." We draw, on a copy of each
frame:

- the **instrument mask** (when a segmenter runs) as a translucent overlay,
  ``out = (1 - a) * frame + a * colour`` on mask pixels, ``a = mask_alpha``;
- each point's **trajectory** over the last ``trail_frames`` frames as a
  polyline whose colour goes linearly from black (oldest segment, the "tail") to
  blue (newest segment, next to the point). A segment is drawn only when the
  point was visible at both of its ends, so a point that is re-found after an
  occlusion does not get a line across the instrument;
- each point as a **red circle**: filled when visible, hollow (an outline) when
  occluded, at its held position.

:func:`draw_tracks` is the pure drawing function (all history passed in);
:class:`TrackAnnotator` keeps the short trail history of a streaming run and
calls it once per frame, so memory stays ``O(trail_frames * N)``.
"""
from __future__ import annotations

import collections
import dataclasses

import cv2 as cv
import numpy as np

from .._validate import check_frame, check_mask
from ..config import Config, check_positive, check_range

__all__ = ["AnnotationStyle", "draw_tracks", "TrackAnnotator"]

# label layout: margin from the top-left corner and line height at text_scale 1, pixels
_TEXT_MARGIN_PX = 10
_TEXT_LINE_PX = 25
_TEXT_OUTLINE_PX = 4


def _check_bgr(owner: str, name: str, value) -> None:
    if (not isinstance(value, tuple) or len(value) != 3
            or any(isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 255 for v in value)):
        raise ValueError(f"{owner}.{name} must be a (B, G, R) tuple of ints in [0, 255], got {value!r}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class AnnotationStyle(Config):
    """How annotated frames look.

    Attributes
    ----------
    point_radius_px : int
        Circle radius, pixels.
    hollow_thickness_px : int
        Outline width of an occluded (hollow) point, pixels.
    line_thickness_px : int
        Trajectory width, pixels.
    trail_frames : int
        Frames of trajectory drawn behind each point (>= 2 to draw any line).
    point_bgr, trail_head_bgr, trail_tail_bgr, mask_bgr : (int, int, int)
        Colours (B, G, R): red points, blue trajectory heads, black tails, the mask tint.
    mask_alpha : float
        Opacity of the mask overlay in [0, 1].
    show_text : bool
        Write the frame index and the visible/occluded counts in the top-left corner.
    text_scale : float
        ``cv.putText`` font scale.
    reference_width_px : int or None
        The sizes above are for frames this wide; wider frames scale them by
        ``W / reference_width_px`` (rounded; never below the given sizes), so marks stay
        legible on 1280 px endoscope frames. None: sizes in pixels whatever the frame.
    """

    point_radius_px: int = 4
    hollow_thickness_px: int = 1
    line_thickness_px: int = 2
    trail_frames: int = 20
    point_bgr: tuple[int, int, int] = (0, 0, 255)
    trail_head_bgr: tuple[int, int, int] = (255, 0, 0)
    trail_tail_bgr: tuple[int, int, int] = (0, 0, 0)
    mask_bgr: tuple[int, int, int] = (0, 255, 0)
    mask_alpha: float = 0.35
    show_text: bool = True
    text_scale: float = 0.8
    reference_width_px: int | None = 640

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("point_radius_px", "hollow_thickness_px", "line_thickness_px", "trail_frames"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{owner}.{name} must be an int >= 1, got {value!r}")
        for name in ("point_bgr", "trail_head_bgr", "trail_tail_bgr", "mask_bgr"):
            # TOML/JSON give lists; store tuples so the config stays hashable and frozen
            value = getattr(self, name)
            if isinstance(value, list):
                value = tuple(value)
                object.__setattr__(self, name, value)
            _check_bgr(owner, name, value)
        check_range(owner, "mask_alpha", self.mask_alpha, 0.0, 1.0)
        if not isinstance(self.show_text, bool):
            raise ValueError(f"{owner}.show_text must be a bool, got {self.show_text!r}")
        check_positive(owner, "text_scale", self.text_scale)
        ref = self.reference_width_px
        if ref is not None and (isinstance(ref, bool) or not isinstance(ref, int) or ref < 1):
            raise ValueError(f"{owner}.reference_width_px must be an int >= 1 or None, got {ref!r}")

    def sizes_for(self, width_px: int) -> tuple[int, int, int, float]:
        """``(point_radius_px, hollow_thickness_px, line_thickness_px, text_scale)`` for a frame ``width_px`` wide."""
        factor = 1.0 if self.reference_width_px is None else max(1.0, width_px / self.reference_width_px)
        return (int(round(self.point_radius_px * factor)), int(round(self.hollow_thickness_px * factor)),
                int(round(self.line_thickness_px * factor)), self.text_scale * factor)


def draw_tracks(frame: np.ndarray, trail_xy: np.ndarray, trail_visible: np.ndarray, *,
                mask: np.ndarray | None = None, style: AnnotationStyle | None = None,
                label: str | None = None) -> np.ndarray:
    """Draw points, trajectories and the mask on a copy of ``frame``.

    Parameters
    ----------
    frame : numpy.ndarray, shape (H, W, 3), uint8, BGR
    trail_xy : numpy.ndarray, shape (L, N, 2), float, pixels
        Positions over the last ``L >= 1`` frames, oldest first; ``trail_xy[-1]`` is the current frame.
    trail_visible : numpy.ndarray, shape (L, N), bool
        Visibility at the same frames; ``trail_visible[-1]`` decides filled or hollow.
    mask : numpy.ndarray, shape (H, W), bool or uint8 (nonzero = instrument), optional
    style : AnnotationStyle, optional
    label : str, optional
        Text for the top-left corner (drawn when ``style.show_text``).

    Returns
    -------
    numpy.ndarray, shape (H, W, 3), uint8, BGR
        A new image; ``frame`` is not modified.
    """
    style = style or AnnotationStyle()
    frame = check_frame(frame)
    if frame.ndim != 3:
        raise ValueError(f"frame must be BGR (H, W, 3), got {frame.shape}")
    trail_xy = np.asarray(trail_xy, np.float64)
    trail_visible = np.asarray(trail_visible, bool)
    if trail_xy.ndim != 3 or trail_xy.shape[2] != 2 or trail_xy.shape[0] < 1:
        raise ValueError(f"trail_xy must have shape (L, N, 2) with L >= 1, got {trail_xy.shape}")
    if trail_visible.shape != trail_xy.shape[:2]:
        raise ValueError(f"trail_visible must have shape {trail_xy.shape[:2]}, got {trail_visible.shape}")
    h, w = frame.shape[:2]
    out = frame.copy()
    if mask is not None:
        m = check_mask(mask, (h, w))
        if m.any():
            tint = np.array(style.mask_bgr, np.float32)
            px = out[m].astype(np.float32)
            out[m] = np.clip((1.0 - style.mask_alpha) * px + style.mask_alpha * tint + 0.5, 0, 255).astype(np.uint8)

    radius_px, hollow_px, line_px, text_scale = style.sizes_for(w)
    n_steps = trail_xy.shape[0]
    finite = np.isfinite(trail_xy).all(axis=2)
    head = np.array(style.trail_head_bgr, np.float64)
    tail = np.array(style.trail_tail_bgr, np.float64)
    n_segments = n_steps - 1
    # palette: one colour per segment age (tail -> head), then the points' colour
    fracs = np.arange(1, n_segments + 1) / max(n_segments, 1)
    palette = np.vstack([np.rint(tail + fracs[:, None] * (head - tail)), np.array(style.point_bgr, np.float64)[None]])
    canvas = _LabelCanvas((h, w), max(radius_px, line_px))
    starts, ends, ages = [], [], []
    for s in range(n_segments):  # oldest first, so newer segments are drawn over older ones
        ok = trail_visible[s] & trail_visible[s + 1] & finite[s] & finite[s + 1]
        if not ok.any():
            continue
        starts.append(trail_xy[s, ok])
        ends.append(trail_xy[s + 1, ok])
        ages.append(np.full(int(ok.sum()), s, np.int16))  # newest segment: the head colour
    if starts:
        _stamp_segments(canvas, np.concatenate(starts), np.concatenate(ends), np.concatenate(ages), line_px)
    now = finite[-1]
    if now.any():
        _stamp_discs(canvas, trail_xy[-1, now], trail_visible[-1, now], radius_px, hollow_px, n_segments)
    canvas.paint(out, palette.astype(np.uint8))

    if style.show_text and label:
        factor = text_scale / style.text_scale
        origin = (int(_TEXT_MARGIN_PX * factor), int((_TEXT_MARGIN_PX + _TEXT_LINE_PX * style.text_scale) * factor))
        # dark outline under white text: readable on bright tissue and on the black border
        cv.putText(out, label, origin, cv.FONT_HERSHEY_SIMPLEX, text_scale, (0, 0, 0),
                   int(round(_TEXT_OUTLINE_PX * factor)), cv.LINE_AA)
        cv.putText(out, label, origin, cv.FONT_HERSHEY_SIMPLEX, text_scale, (255, 255, 255),
                   max(1, int(round(factor))), cv.LINE_AA)
    return out


def _square_offsets(size_px: int) -> np.ndarray:
    """``(size^2, 2)`` integer offsets of a ``size`` x ``size`` brush around a pixel."""
    lo = -(size_px // 2)
    d = np.arange(lo, lo + size_px)
    return np.stack(np.meshgrid(d, d), -1).reshape(-1, 2)


class _LabelCanvas:
    """Marks stamped as palette indices on a padded integer canvas, then painted in one gather.

    Stamping a brush of K offsets at M pixels is one scatter of ``K * M`` indices (offsets outer,
    pixels inner, later writes win), with no bounds test per offset: brushes reach at most
    ``reach_px`` from their centre, centres farther than that outside the frame are dropped first,
    and the canvas has a border of twice that, which catches the rest. Painting
    copies ``palette[label]`` to every marked frame pixel. Stamping labels rather than colours
    writes one int16 per pixel instead of three channel scatters: 1140 trails at 640x512 are drawn
    in about 10 ms instead of 18 ms, the same pixels (its end-to-end effect:
    ``tools/bench_pipeline.py speed``).
    """

    def __init__(self, shape_hw: tuple[int, int], reach_px: int) -> None:
        self.h, self.w = shape_hw
        self.reach = int(reach_px)
        self.pad = 2 * self.reach  # a brush centred up to `reach` outside the frame stays on the canvas
        self.stride = self.w + 2 * self.pad
        self.labels = np.full((self.h + 2 * self.pad) * self.stride, -1, np.int16)

    def stamp(self, base_xy: np.ndarray, offsets: np.ndarray, labels) -> None:
        """Write ``labels`` (one, or (M,)) at ``base_xy + offset`` for integer pixels (M, 2), offsets (K, 2)."""
        p, r = self.pad, self.reach
        assert np.abs(offsets).max(initial=0) <= r, "a brush wider than the canvas' reach"
        x, y = base_xy[:, 0], base_xy[:, 1]
        near = (x >= -r) & (x < self.w + r) & (y >= -r) & (y < self.h + r)  # farther out: no pixel in the frame
        if not near.all():
            base_xy = base_xy[near]
            labels = labels[near] if np.ndim(labels) else labels
        base = (base_xy[:, 1] + p) * self.stride + (base_xy[:, 0] + p)
        shift = offsets[:, 1] * self.stride + offsets[:, 0]
        index = shift[:, None] + base[None, :]
        self.labels[index.ravel()] = np.broadcast_to(labels, index.shape).ravel()

    def paint(self, out: np.ndarray, palette: np.ndarray) -> None:
        """``out[y, x] = palette[label]`` wherever a label was stamped inside the frame."""
        p = self.pad
        inside = self.labels.reshape(self.h + 2 * p, self.stride)[p:p + self.h, p:p + self.w]
        index = np.flatnonzero(inside >= 0)
        # whole 3-byte pixels as one void item each: one scatter instead of a boolean row assignment
        pixel = np.dtype((np.void, 3))
        assert out.flags.c_contiguous and out.dtype == np.uint8 and out.shape[2] == 3
        out.reshape(-1, 3).view(pixel).reshape(-1)[index] = (
            np.ascontiguousarray(palette, np.uint8).view(pixel).reshape(-1)[inside.ravel()[index]])


def _stamp_segments(canvas: _LabelCanvas, a_xy: np.ndarray, b_xy: np.ndarray, labels: np.ndarray,
                    thickness_px: int) -> None:
    """Draw line segments ``a -> b`` (M, 2) in one vectorised pass: samples every pixel along each
    segment and stamps a ``thickness`` brush there (no anti-aliasing: a thousand trails a frame cost
    a few numpy scatters instead of a thousand rasteriser calls)."""
    # x and y as separate 1-D arrays: gathers of scalars are several times cheaper than of (x, y) rows
    ax, ay = a_xy[:, 0], a_xy[:, 1]
    dx, dy = b_xy[:, 0] - ax, b_xy[:, 1] - ay
    n = np.ceil(np.sqrt(dx * dx + dy * dy)).astype(np.int64) + 1  # samples: every pixel along the segment
    seg = np.repeat(np.arange(len(n)), n)
    first = np.repeat(np.cumsum(n) - n, n)
    t = (np.arange(seg.size) - first) / np.maximum(n[seg] - 1, 1)
    pts = np.empty((seg.size, 2), np.float64)
    pts[:, 0] = ax[seg] + dx[seg] * t
    pts[:, 1] = ay[seg] + dy[seg] * t
    canvas.stamp(np.rint(pts).astype(np.int64), _square_offsets(max(1, int(thickness_px))), labels[seg])


def _disc_offsets(radius_px: int, hollow_px: int | None) -> np.ndarray:
    d = np.arange(-radius_px, radius_px + 1)
    xy = np.stack(np.meshgrid(d, d), -1).reshape(-1, 2)
    r2 = (xy ** 2).sum(1)
    keep = r2 <= radius_px ** 2 + radius_px  # the +r rounds the rim like cv.circle
    if hollow_px is not None:
        inner = max(radius_px - hollow_px, 0)
        keep &= r2 > inner ** 2 + inner
    return xy[keep]


def _stamp_discs(canvas: _LabelCanvas, centres_xy: np.ndarray, filled: np.ndarray, radius_px: int,
                 hollow_px: int, label: int) -> None:
    """Filled discs where ``filled``, rings of width ``hollow_px`` elsewhere, all with one ``label``."""
    base = np.rint(centres_xy).astype(np.int64)
    for mask, offsets in ((filled, _disc_offsets(radius_px, None)), (~filled, _disc_offsets(radius_px, hollow_px))):
        if mask.any():
            canvas.stamp(base[mask], offsets, label)


class TrackAnnotator:
    """Streaming annotator: remembers the last ``trail_frames`` positions and draws each frame.

    Parameters
    ----------
    style : AnnotationStyle, optional

    Examples
    --------
    >>> ann = TrackAnnotator()                                   # doctest: +SKIP
    >>> for frame, step, mask in zip(frames, steps, masks):      # doctest: +SKIP
    ...     writer.write(ann.draw(frame, step.positions_xy, step.visible, mask=mask))
    """

    def __init__(self, *, style: AnnotationStyle | None = None) -> None:
        if style is not None and not isinstance(style, AnnotationStyle):
            raise TypeError(f"style must be an AnnotationStyle, got {type(style).__name__}")
        self.style = style or AnnotationStyle()
        self._xy: collections.deque[np.ndarray] = collections.deque(maxlen=self.style.trail_frames)
        self._visible: collections.deque[np.ndarray] = collections.deque(maxlen=self.style.trail_frames)

    def reset(self) -> None:
        """Forget the trail history."""
        self._xy.clear()
        self._visible.clear()

    def draw(self, frame: np.ndarray, positions_xy: np.ndarray, visible: np.ndarray, *,
             mask: np.ndarray | None = None, frame_index: int | None = None) -> np.ndarray:
        """Annotate one frame and append its positions to the trail.

        Parameters
        ----------
        frame : numpy.ndarray, shape (H, W, 3), uint8, BGR
        positions_xy : numpy.ndarray, shape (N, 2), float32, pixels
        visible : numpy.ndarray, shape (N,), bool
        mask : numpy.ndarray, shape (H, W), bool or uint8, optional
        frame_index : int, optional
            Printed in the label with the visible/occluded counts.

        Returns
        -------
        numpy.ndarray, shape (H, W, 3), uint8, BGR
        """
        pts = np.asarray(positions_xy, np.float32)
        vis = np.asarray(visible, bool)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"positions_xy must have shape (N, 2), got {pts.shape}")
        if vis.shape != (pts.shape[0],):
            raise ValueError(f"visible must have shape ({pts.shape[0]},), got {vis.shape}")
        if self._xy and self._xy[-1].shape != pts.shape:
            raise ValueError(f"positions_xy has {pts.shape[0]} points, earlier frames had {self._xy[-1].shape[0]}")
        self._xy.append(pts.copy())
        self._visible.append(vis.copy())
        label = None
        if frame_index is not None:
            n_vis = int(vis.sum())
            label = f"frame {frame_index}  visible {n_vis}  occluded {vis.size - n_vis}"
        return draw_tracks(frame, np.stack(self._xy), np.stack(self._visible), mask=mask, style=self.style,
                           label=label)
