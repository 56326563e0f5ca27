r"""3D positions of tracked points by sparse stereo matching along the rectified epipolar line.

In a rectified pair a left pixel ``(x, y)`` sees the same tissue as the right pixel ``(x - d, y)``
on the same row, ``d`` the disparity. For each tracked point, pyramidal LK finds that match
(``cv.calcOpticalFlowPyrLK`` left -> right, started at ``x - d_prev``, the point's disparity in
the previous frame when known), and the match is kept when

* it stays on the row: ``|y_r - y| <= max_row_px``;
* the backward match (right -> left) returns within ``fb_px`` (the same forward-backward rule as
  the tracker's);
* the disparity is at least ``min_disparity_px``.

This costs one LK call per frame for the tracked points, against a dense map for the whole
frame (SGBM), and gives sub-pixel disparities. Depth and position follow from the rectified
pinhole model, in the rectified left camera's frame (mm):

.. math::

   Z = \frac{f B}{d + d_{offs}}, \qquad X = \frac{(x - c_x) Z}{f}, \qquad Y = \frac{(y - c_y) Z}{f}.

References
----------
Bouguet, "Pyramidal implementation of the Lucas Kanade feature tracker", 2000.
"""
from __future__ import annotations

import dataclasses

import cv2 as cv
import numpy as np

from ..config import Config, check_int_range, check_positive

__all__ = ["SparseStereoConfig", "sparse_disparity", "points_xyz_mm", "visible_points_xyz_mm"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class SparseStereoConfig(Config):
    """Parameters of :func:`sparse_disparity`.

    Attributes
    ----------
    window_px : int
        LK window side, pixels.
    levels : int
        Pyramid levels (a disparity of ``window_px / 2 * 2**levels`` px is reached from 0).
    max_iterations : int
        LK iterations per level.
    fb_px : float
        Largest forward-backward error of a kept match, pixels.
    max_row_px : float
        Largest vertical offset of a kept match (rectified rows), pixels.
    min_disparity_px : float
        Smallest kept disparity, pixels.
    """

    window_px: int = 21
    levels: int = 4
    max_iterations: int = 30
    fb_px: float = 1.0
    max_row_px: float = 1.0
    min_disparity_px: float = 0.0

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name, low in (("window_px", 3), ("max_iterations", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{owner}.{name} must be an int >= {low}, got {value!r}")
        check_int_range(owner, "levels", self.levels, 0, 8)
        check_positive(owner, "fb_px", self.fb_px)
        check_positive(owner, "max_row_px", self.max_row_px)
        check_positive(owner, "min_disparity_px", self.min_disparity_px, allow_zero=True)


def _grey(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else cv.cvtColor(image, cv.COLOR_BGR2GRAY)


def sparse_disparity(left: np.ndarray, right: np.ndarray, pts_xy: np.ndarray, *,
                     init_disparity_px: np.ndarray | None = None,
                     config: SparseStereoConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Disparity of each point of the rectified left view (see the module docstring).

    Parameters
    ----------
    left, right : numpy.ndarray, shape (H, W, 3) uint8 BGR or (H, W) grey
        The rectified pair.
    pts_xy : numpy.ndarray, shape (N, 2), float32, pixels of the left view
    init_disparity_px : numpy.ndarray, shape (N,), optional, keyword-only
        Starting disparity per point (NaN = none, 0 is used).
    config : SparseStereoConfig, optional, keyword-only

    Returns
    -------
    disparity_px : numpy.ndarray, shape (N,), float32, pixels (NaN where not kept)
    valid : numpy.ndarray, shape (N,), bool
    """
    cfg = config or SparseStereoConfig()
    pts = np.ascontiguousarray(pts_xy, np.float32).reshape(-1, 2)
    n = pts.shape[0]
    if n == 0:
        return np.zeros(0, np.float32), np.zeros(0, bool)
    gl, gr = _grey(left), _grey(right)
    d0 = np.zeros(n, np.float32) if init_disparity_px is None else np.nan_to_num(
        np.asarray(init_disparity_px, np.float32), nan=0.0)
    guess = pts.copy()
    guess[:, 0] -= d0
    params = dict(winSize=(cfg.window_px, cfg.window_px), maxLevel=cfg.levels,
                  criteria=(cv.TERM_CRITERIA_COUNT | cv.TERM_CRITERIA_EPS, cfg.max_iterations, 0.01))
    fwd, st1, _ = cv.calcOpticalFlowPyrLK(gl, gr, pts.reshape(-1, 1, 2), guess.reshape(-1, 1, 2).copy(),
                                          flags=cv.OPTFLOW_USE_INITIAL_FLOW, **params)
    back, st0, _ = cv.calcOpticalFlowPyrLK(gr, gl, fwd, pts.reshape(-1, 1, 2).copy(),
                                           flags=cv.OPTFLOW_USE_INITIAL_FLOW, **params)
    fwd, back = fwd.reshape(-1, 2), back.reshape(-1, 2)
    h, w = gl.shape[:2]
    disparity = pts[:, 0] - fwd[:, 0]
    valid = (st1.reshape(-1).astype(bool) & st0.reshape(-1).astype(bool)
             & (np.abs(fwd[:, 1] - pts[:, 1]) <= cfg.max_row_px)
             & (np.linalg.norm(back - pts, axis=1) <= cfg.fb_px)
             & (disparity >= cfg.min_disparity_px)
             & (fwd[:, 0] >= 0) & (fwd[:, 0] <= w - 1) & np.isfinite(disparity))
    return np.where(valid, disparity, np.nan).astype(np.float32), valid


def points_xyz_mm(pts_xy: np.ndarray, disparity_px: np.ndarray, *, focal_px: float, baseline_mm: float,
                  cx_px: float, cy_px: float, doffs_px: float = 0.0) -> np.ndarray:
    """3D positions in the rectified left camera frame, mm (NaN where the disparity is NaN or ``d + doffs <= 0``).

    Parameters
    ----------
    pts_xy : numpy.ndarray, shape (N, 2), pixels of the rectified left view
    disparity_px : numpy.ndarray, shape (N,), pixels
    focal_px, baseline_mm, cx_px, cy_px, doffs_px : float, keyword-only
        Rectified focal length and principal point (pixels), baseline (mm), ``cx2 - cx1`` (pixels).

    Returns
    -------
    numpy.ndarray, shape (N, 3), float32, mm
    """
    pts = np.asarray(pts_xy, np.float64).reshape(-1, 2)
    d = np.asarray(disparity_px, np.float64).reshape(-1) + doffs_px
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(d > 0, focal_px * baseline_mm / d, np.nan)
    x = (pts[:, 0] - cx_px) * z / focal_px
    y = (pts[:, 1] - cy_px) * z / focal_px
    return np.stack([x, y, z], axis=1).astype(np.float32)


def visible_points_xyz_mm(left: np.ndarray, right: np.ndarray, pts_xy: np.ndarray, visible: np.ndarray, rectifier, *,
                          previous_disparity_px: np.ndarray | None = None,
                          config: SparseStereoConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """3D of the visible points of one rectified frame pair, for a video (NaN for hidden or unmatched points).

    Parameters
    ----------
    left, right : numpy.ndarray, shape (H, W, 3), uint8
        The rectified pair.
    pts_xy : numpy.ndarray, shape (N, 2), pixels of the rectified left view
    visible : numpy.ndarray, shape (N,), bool
    rectifier : StereoRectifier
        Its rectified camera (:meth:`~amfst_cv.stereo.StereoRectifier.points_xyz_mm`).
    previous_disparity_px : numpy.ndarray, shape (N,), optional, keyword-only
        What this function returned for the previous frame: the matches start there.
    config : SparseStereoConfig, optional, keyword-only

    Returns
    -------
    xyz_mm : numpy.ndarray, shape (N, 3), float32, mm
    disparity_px : numpy.ndarray, shape (N,), float32
        Each point's latest matched disparity (kept through frames without a match), to pass back.
    """
    n = pts_xy.shape[0]
    vis = np.flatnonzero(visible)
    latest = np.full(n, np.nan, np.float32) if previous_disparity_px is None else previous_disparity_px.copy()
    current = np.full(n, np.nan, np.float32)
    if vis.size:
        init = None if previous_disparity_px is None else previous_disparity_px[vis]
        d, _ = sparse_disparity(left, right, pts_xy[vis], init_disparity_px=init, config=config)
        current[vis] = d
        latest[vis] = np.where(np.isfinite(d), d, latest[vis])
    return rectifier.points_xyz_mm(pts_xy, current), latest
