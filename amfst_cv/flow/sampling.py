"""Sampling dense fields at sparse points."""
from __future__ import annotations

import cv2 as cv
import numpy as np

__all__ = ["sample_bilinear"]

#: Points per ``cv.remap`` call (OpenCV asserts the map has fewer than ``SHRT_MAX`` = 32767 rows).
_REMAP_MAX_ROWS = 32000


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
    src = field.astype(np.float32, copy=False)
    # cv.remap's maps (and output) must stay below 32767 rows: long point lists go in chunks
    parts = []
    for start in range(0, max(pts.shape[0], 1), _REMAP_MAX_ROWS):
        chunk = pts[start:start + _REMAP_MAX_ROWS]
        parts.append(cv.remap(src, np.ascontiguousarray(chunk[:, 0:1]), np.ascontiguousarray(chunk[:, 1:2]),
                              cv.INTER_LINEAR, borderMode=cv.BORDER_REPLICATE))
    out = np.concatenate(parts, axis=0) if len(parts) > 1 else parts[0]
    if field.ndim == 2:
        return out.reshape(-1)
    return out.reshape(pts.shape[0], field.shape[2])
