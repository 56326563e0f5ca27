"""Sampling dense fields at sparse points."""
from __future__ import annotations

import cv2 as cv
import numpy as np

__all__ = ["sample_bilinear"]


def sample_bilinear(field: np.ndarray, points_xy: np.ndarray) -> np.ndarray:
    """Bilinearly interpolate a dense field at sub-pixel points.

    Uses ``cv.remap`` with an ``(N, 1)`` map, so the cost is O(N), not O(H W).
    Points outside the field are clamped to the border (callers test validity).

    Parameters
    ----------
    field : numpy.ndarray, shape (H, W) or (H, W, C), float32
        The dense field, e.g. a flow ``(H, W, 2)`` in pixels.
    points_xy : numpy.ndarray, shape (N, 2), float32, pixels

    Returns
    -------
    numpy.ndarray, shape (N,) or (N, C), float32
    """
    pts = np.ascontiguousarray(points_xy, dtype=np.float32)
    map_x = np.ascontiguousarray(pts[:, 0:1])
    map_y = np.ascontiguousarray(pts[:, 1:2])
    out = cv.remap(field.astype(np.float32, copy=False), map_x, map_y, cv.INTER_LINEAR,
                   borderMode=cv.BORDER_REPLICATE)
    if field.ndim == 2:
        return out.reshape(-1)
    return out.reshape(pts.shape[0], field.shape[2])
