"""Stereo depth pipeline: rectify -> disparity -> depth in millimetres.

:class:`StereoDepth` chains a :class:`~amfst_cv.stereo.calibration.StereoRectifier`
(or, for views that are already rectified, the rectified focal length,
baseline and ``doffs`` given directly) with a disparity backend and
``Z = f B / (d + doffs)`` (:func:`~amfst_cv.stereo.disparity.depth_from_disparity`).
The results are returned in the rectified left view, and optionally also
resampled into the original left view (what the tracker sees).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..config import check_positive
from .calibration import StereoRectifier
from .disparity import DisparityBackend, check_stereo_pair, depth_from_disparity

__all__ = ["StereoDepth", "DepthResult", "colorize_depth", "with_depth_colour_bar", "COLOUR_BAR_WIDTH_PX"]


@dataclasses.dataclass(frozen=True)
class DepthResult:
    """Output of :meth:`StereoDepth.compute`.

    Attributes
    ----------
    left_r, right_r : numpy.ndarray, shape (H, W, 3), uint8
        Rectified views (the inputs when no rectifier is used).
    disparity_px : numpy.ndarray, shape (H, W), float32, pixels
        Rectified-left disparity, NaN invalid.
    depth_mm : numpy.ndarray, shape (H, W), float32, millimetres
        Rectified-left depth, NaN invalid.
    depth_left_mm : numpy.ndarray, shape (H, W), float32, millimetres, or None
        Depth resampled into the original (unrectified) left view; None when
        no rectifier is used (then the views already are the original ones).
    """

    left_r: np.ndarray
    right_r: np.ndarray
    disparity_px: np.ndarray
    depth_mm: np.ndarray
    depth_left_mm: np.ndarray | None = None

    @property
    def depth_in_input_view_mm(self) -> np.ndarray:
        """Depth in the view the caller passed in (original left), float32 mm."""
        return self.depth_mm if self.depth_left_mm is None else self.depth_left_mm


class StereoDepth:
    """Rectify, match and convert to depth.

    Parameters
    ----------
    disparity : DisparityBackend
        E.g. ``make_disparity("sgbm")``.
    rectifier : StereoRectifier, optional
        When given, frames are rectified first and its ``focal_px``,
        ``baseline_mm``, ``doffs_px`` are used.
    focal_px, baseline_mm, doffs_px : float, keyword-only
        For already-rectified views (no rectifier): rectified focal length
        (pixels), baseline (mm) and principal-point offset ``cx_r - cx_l`` (pixels).
    """

    def __init__(self, disparity: DisparityBackend, rectifier: StereoRectifier | None = None, *,
                 focal_px: float | None = None, baseline_mm: float | None = None, doffs_px: float = 0.0) -> None:
        if not hasattr(disparity, "compute"):
            raise TypeError(f"disparity must be a disparity backend, got {type(disparity).__name__}")
        self.disparity = disparity
        self.rectifier = rectifier
        if rectifier is not None:
            if focal_px is not None or baseline_mm is not None:
                raise ValueError("give either a rectifier or focal_px/baseline_mm, not both")
            self.focal_px = rectifier.focal_px
            self.baseline_mm = rectifier.baseline_mm
            self.doffs_px = rectifier.doffs_px
        else:
            if focal_px is None or baseline_mm is None:
                raise ValueError("without a rectifier, focal_px and baseline_mm are required")
            check_positive("StereoDepth", "focal_px", focal_px)
            check_positive("StereoDepth", "baseline_mm", baseline_mm)
            self.focal_px, self.baseline_mm, self.doffs_px = float(focal_px), float(baseline_mm), float(doffs_px)

    def compute(self, left_bgr: np.ndarray, right_bgr: np.ndarray, *, to_input_view: bool = True) -> DepthResult:
        """Depth of one stereo pair.

        Parameters
        ----------
        left_bgr, right_bgr : numpy.ndarray, shape (H, W, 3), uint8
            Original (unrectified) views, or rectified ones without a rectifier.
        to_input_view : bool, keyword-only
            Also resample the depth into the original left view (with a rectifier).

        Returns
        -------
        DepthResult
        """
        check_stereo_pair(left_bgr, right_bgr)
        if self.rectifier is not None:
            left_r, right_r = self.rectifier.rectify(left_bgr, right_bgr)
        else:
            left_r, right_r = left_bgr, right_bgr
        disp = self.disparity.compute(left_r, right_r)
        depth = depth_from_disparity(disp, focal_px=self.focal_px, baseline_mm=self.baseline_mm,
                                     doffs_px=self.doffs_px)
        depth_left = None
        if self.rectifier is not None and to_input_view:
            depth_left = self.rectifier.unrectify_left(depth)
        return DepthResult(left_r, right_r, disp, depth, depth_left)


def colorize_depth(depth_mm: np.ndarray, *, range_mm: tuple[float, float] | None = None
                   ) -> tuple[np.ndarray, tuple[float, float]]:
    """A depth map as a colour picture (near = warm, far = cold, invalid = black).

    Parameters
    ----------
    depth_mm : numpy.ndarray, shape (H, W), float, millimetres (NaN invalid)
    range_mm : (float, float), keyword-only, optional
        Depths mapped to the ends of the colour map; default the 2nd and 98th
        percentiles of the valid depths.

    Returns
    -------
    image : numpy.ndarray, shape (H, W, 3), uint8 BGR
        ``cv.COLORMAP_TURBO`` of ``(far - Z) / (far - near)``.
    range_mm : (float, float)
        The range used, millimetres.
    """
    if not isinstance(depth_mm, np.ndarray) or depth_mm.ndim != 2 or depth_mm.dtype.kind != "f":
        raise ValueError("depth_mm must be a float (H, W) array")
    valid = np.isfinite(depth_mm)
    if range_mm is None:
        if valid.any():
            lo, hi = (float(v) for v in np.percentile(depth_mm[valid], [2.0, 98.0]))
        else:
            lo, hi = 0.0, 1.0
    else:
        lo, hi = float(range_mm[0]), float(range_mm[1])
    if not hi > lo:
        hi = lo + 1.0
    import cv2 as cv

    scaled = np.clip((hi - np.where(valid, depth_mm, hi)) / (hi - lo), 0.0, 1.0)
    image = cv.applyColorMap((scaled * 255.0 + 0.5).astype(np.uint8), cv.COLORMAP_TURBO)
    image[~valid] = 0
    return image, (lo, hi)


#: Width of the colour bar :func:`with_depth_colour_bar` adds, pixels (strip and labels).
COLOUR_BAR_WIDTH_PX = 90


def with_depth_colour_bar(image: np.ndarray, range_mm: tuple[float, float], *, ticks: int = 5) -> np.ndarray:
    """The colourised depth with a labelled colour bar on its right (the scale a reader needs).

    Parameters
    ----------
    image : numpy.ndarray, shape (H, W, 3), uint8 BGR
        From :func:`colorize_depth`.
    range_mm : (float, float)
        ``(near, far)`` it returned, millimetres.
    ticks : int, keyword-only
        Labelled depths, from near (top) to far (bottom).

    Returns
    -------
    numpy.ndarray, shape (H, W + COLOUR_BAR_WIDTH_PX, 3), uint8 BGR
    """
    import cv2 as cv

    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError("image must be a uint8 (H, W, 3) BGR image")
    if ticks < 2:
        raise ValueError(f"ticks must be >= 2, got {ticks}")
    h = image.shape[0]
    lo, hi = float(range_mm[0]), float(range_mm[1])
    bar = np.full((h, COLOUR_BAR_WIDTH_PX, 3), 255, np.uint8)
    margin = max(6, h // 40)
    top, bottom = margin, h - margin
    strip = 18
    # near (lo) at the top: colorize_depth maps (far - Z) / (far - near), so 1 = near = the map's top colour
    values = np.linspace(255, 0, max(bottom - top, 2)).astype(np.uint8).reshape(-1, 1)
    colours = cv.applyColorMap(values, cv.COLORMAP_TURBO)
    bar[top:top + colours.shape[0], 6:6 + strip] = colours
    scale = max(0.3, min(0.45, h / 900.0))
    for i in range(ticks):
        frac = i / (ticks - 1)
        y = int(round(top + frac * (colours.shape[0] - 1)))
        depth = lo + frac * (hi - lo)
        cv.line(bar, (6 + strip, y), (10 + strip, y), (0, 0, 0), 1)
        cv.putText(bar, f"{depth:.0f}", (13 + strip, y + 4), cv.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv.LINE_AA)
    cv.putText(bar, "mm", (13 + strip, min(h - 2, bottom + margin - 1)), cv.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0),
               1, cv.LINE_AA)
    return np.hstack([image, bar])
