"""Image and point tensors in the layouts the contracts use (RGB 0-255 ``[1, 3, H, W]``, model-input pixels)."""
from __future__ import annotations

import cv2 as cv
import numpy as np

__all__ = ["rgb_tensor", "pad_amount", "to_model_xy", "from_model_xy"]

# --------------------------------------------------------------------------- image tensors

def pad_amount(size: int, multiple: int) -> int:
    """Pixels to add to ``size`` to reach the next multiple of ``multiple`` (0 if it is one)."""
    return (-size) % multiple


def rgb_tensor(frame: np.ndarray, *, size_hw: tuple[int, int] | None = None, pad_multiple: int = 1) -> np.ndarray:
    """A BGR (or grey) uint8 frame as the ``[1,3,H,W]`` float32 RGB 0-255 tensor of RAFT-style models.

    Either resized to ``size_hw`` (``cv.resize``, bilinear; area averaging when
    shrinking) or padded at the bottom and right, by edge replication, to
    multiples of ``pad_multiple``. Padding at the bottom/right keeps pixel
    coordinates unchanged, so a flow computed on the padded pair is cropped
    back with ``[:H, :W]``.

    Parameters
    ----------
    frame : numpy.ndarray, shape (H, W, 3) BGR or (H, W), uint8
    size_hw : (int, int), optional
        Model input size ``(H_in, W_in)``.
    pad_multiple : int
        Used when ``size_hw`` is None.

    Returns
    -------
    numpy.ndarray, shape (1, 3, H', W'), float32, values 0-255
    """
    rgb = cv.cvtColor(frame, cv.COLOR_GRAY2RGB if frame.ndim == 2 else cv.COLOR_BGR2RGB)
    h, w = rgb.shape[:2]
    if size_hw is not None:
        h_in, w_in = size_hw
        if (h_in, w_in) != (h, w):
            shrink = h_in < h or w_in < w
            rgb = cv.resize(rgb, (w_in, h_in), interpolation=cv.INTER_AREA if shrink else cv.INTER_LINEAR)
    elif pad_multiple > 1:
        rgb = cv.copyMakeBorder(rgb, 0, pad_amount(h, pad_multiple), 0, pad_amount(w, pad_multiple),
                                cv.BORDER_REPLICATE)
    # one plane at a time: a strided transpose-and-convert of the whole frame is about three times
    # slower (docs/performance.md); the values are the same
    out = np.empty((1, 3) + rgb.shape[:2], np.float32)
    for c, plane in enumerate(cv.split(rgb)):
        out[0, c] = plane
    return out


def to_model_xy(points_xy: np.ndarray, shape_hw: tuple[int, int], size_hw: tuple[int, int]) -> np.ndarray:
    """Frame pixels to the pixels of the frame resized to ``size_hw`` (cv.resize's pixel-centre mapping).

    ``x_in = (x + 0.5) W_in / W - 0.5`` and likewise for ``y``.

    Parameters
    ----------
    points_xy : numpy.ndarray, shape (N, 2), float32, frame pixels
    shape_hw, size_hw : (int, int)
        Frame size and model input size.

    Returns
    -------
    numpy.ndarray, shape (N, 2), float32, model-input pixels
    """
    scale = np.array([size_hw[1] / shape_hw[1], size_hw[0] / shape_hw[0]], np.float32)
    return ((points_xy + 0.5) * scale - 0.5).astype(np.float32)


def from_model_xy(points_xy: np.ndarray, shape_hw: tuple[int, int], size_hw: tuple[int, int]) -> np.ndarray:
    """Inverse of :func:`to_model_xy`: model-input pixels ``(N, 2)`` to frame pixels ``(N, 2)``, float32."""
    return to_model_xy(points_xy, size_hw, shape_hw)


