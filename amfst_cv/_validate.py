"""Validation helpers for the public boundaries (points, frames, masks)."""
from __future__ import annotations

import numpy as np

__all__ = ["as_points_xy", "check_frame", "check_mask", "points_inside"]


def as_points_xy(points_xy, name: str = "query_xy", *, shape_hw: tuple[int, int] | None = None) -> np.ndarray:
    """Validate and convert points to a contiguous ``(N, 2)`` float32 array.

    Parameters
    ----------
    points_xy : array_like, shape (N, 2)
        Pixel coordinates ``(x, y)``, pixel centres at integers.
    name : str
        Argument name used in error messages.
    shape_hw : (int, int), optional
        Image height and width; when given, every point must lie inside
        ``[0, W-1] x [0, H-1]``.

    Returns
    -------
    numpy.ndarray, shape (N, 2), float32

    Raises
    ------
    ValueError
        Empty array, wrong shape, non-finite values, or points outside the image.
    """
    arr = np.asarray(points_xy)
    if arr.dtype.kind not in "fiu":
        raise TypeError(f"{name} must be numeric, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} is empty: give at least one point")
    arr = np.ascontiguousarray(arr, dtype=np.float32)
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise ValueError(f"{name} has a non-finite point at row {bad}: {arr[bad].tolist()}")
    if shape_hw is not None:
        inside = points_inside(arr, shape_hw)
        if not inside.all():
            bad = int(np.flatnonzero(~inside)[0])
            h, w = shape_hw
            raise ValueError(
                f"{name} has {int((~inside).sum())} point(s) outside the {w}x{h} image, "
                f"first at row {bad}: ({arr[bad, 0]:.1f}, {arr[bad, 1]:.1f})"
            )
    return arr


def points_inside(points_xy: np.ndarray, shape_hw: tuple[int, int]) -> np.ndarray:
    """Boolean ``(N,)``: which points lie inside ``[0, W-1] x [0, H-1]`` (NaN -> False)."""
    h, w = shape_hw
    x = points_xy[:, 0]
    y = points_xy[:, 1]
    with np.errstate(invalid="ignore"):
        return (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)


def check_frame(frame, name: str = "frame", *, like: tuple[tuple[int, ...], np.dtype] | None = None) -> np.ndarray:
    """Validate a video frame: a uint8 ``(H, W, 3)`` BGR or ``(H, W)`` grey array.

    Parameters
    ----------
    frame : numpy.ndarray
    name : str
        Argument name used in error messages.
    like : (shape, dtype), optional
        Shape and dtype of the sequence's first frame; a frame that differs
        is rejected (frames of a sequence may not change size or dtype).
    """
    if not isinstance(frame, np.ndarray):
        raise TypeError(f"{name} must be a numpy array, got {type(frame).__name__}")
    if frame.ndim not in (2, 3) or (frame.ndim == 3 and frame.shape[2] != 3):
        raise ValueError(f"{name} must have shape (H, W, 3) or (H, W), got {frame.shape}")
    if frame.shape[0] < 2 or frame.shape[1] < 2:
        raise ValueError(f"{name} is too small: {frame.shape}")
    if like is not None:
        shape, dtype = like
        if frame.shape != shape:
            raise ValueError(f"{name} has shape {frame.shape}, but the sequence started with {shape}")
        if frame.dtype != dtype:
            raise ValueError(f"{name} has dtype {frame.dtype}, but the sequence started with {dtype}")
    elif frame.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8, got {frame.dtype}")
    return frame


def check_mask(mask, shape_hw: tuple[int, int], name: str = "mask") -> np.ndarray:
    """Validate an instrument mask: ``(H, W)`` bool, or uint8 with nonzero = instrument.

    Returns
    -------
    numpy.ndarray, shape (H, W), bool
    """
    if not isinstance(mask, np.ndarray):
        raise TypeError(f"{name} must be a numpy array, got {type(mask).__name__}")
    if mask.shape != tuple(shape_hw):
        raise ValueError(f"{name} must have shape {tuple(shape_hw)}, got {mask.shape}")
    if mask.dtype == bool:
        return mask
    if mask.dtype != np.uint8:
        raise ValueError(f"{name} must be bool or uint8, got {mask.dtype}")
    return mask != 0
