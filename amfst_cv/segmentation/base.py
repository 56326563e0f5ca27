"""The segmenter protocol, the registry, and the ``none`` segmenter.

A segmenter turns each frame into an instrument mask, ``(H, W)`` bool with
True = instrument. It may keep sequence state (the previous mask, cached
field of view, a model's prompts), so the protocol is::

    seg = make_segmenter("classical")
    mask0 = seg.init(frame0, prompts=prompts, depth_mm=depth0)   # starts a sequence
    mask1 = seg.segment(frame1, depth_mm=depth1, prev_flow=None)  # the following frames
    seg.reset()                                                  # forget the sequence

``segment`` on a fresh (or reset) segmenter behaves like ``init`` without
prompts. ``prompts`` are :class:`~amfst_cv.segmentation.prompts.Prompts`
(depth-based K-medoids points on frame 0); ``depth_mm`` is the frame's depth
in the same view (float32 mm, NaN invalid) when stereo is available;
``prev_flow`` is an optional dense flow ``(H, W, 2)`` float32 (u, v) pixels
from the previous frame to this one, used to propagate the previous mask
(segmenters that need it and do not get it compute their own).
"""
from __future__ import annotations

from typing import Any, Iterable, Iterator, Mapping, Protocol, runtime_checkable

import numpy as np

from .._registry import Registry
from .._validate import check_frame

__all__ = ["Segmenter", "SEGMENTERS", "make_segmenter", "build_segmenter", "available_segmenters", "NoSegmenter",
           "segment_frames", "check_depth", "check_flow"]


@runtime_checkable
class Segmenter(Protocol):
    """Protocol of an instrument segmenter (see the module docstring)."""

    name: str

    def reset(self) -> None:
        ...

    def init(self, frame_bgr: np.ndarray, *, prompts: Any = None, depth_mm: np.ndarray | None = None) -> np.ndarray:
        ...

    def segment(self, frame_bgr: np.ndarray, *, depth_mm: np.ndarray | None = None,
                prev_flow: np.ndarray | None = None) -> np.ndarray:
        ...


SEGMENTERS: Registry[Segmenter] = Registry("segmenter", entry_point_group="amfst_cv.segmenters")
# the package's own segmenters, listed without importing them (sam2-onnx loads onnxruntime)
SEGMENTERS.add_lazy("classical", "amfst_cv.segmentation.classical:ClassicalSegmenter")
SEGMENTERS.add_lazy("sam2-onnx", "amfst_cv.segmentation.sam2_onnx:SAM2ONNXSegmenter")


def make_segmenter(name: str, /, **params: Any) -> Segmenter:
    """Create the segmenter registered as ``name`` (``none``, ``classical``, ``sam2-onnx``)."""
    return SEGMENTERS.create(name, **params)


def build_segmenter(name: str, mapping: Mapping[str, Any] | None = None, *,
                    flag: str | None = "--segmenter") -> Segmenter:
    """The segmenter ``name`` (``classical``, ``sam2-onnx``, ...) from a mapping: see :meth:`Registry.build`."""
    return SEGMENTERS.build(name, mapping, flag=flag)


def available_segmenters() -> tuple[str, ...]:
    """Names of the segmenters (the lazy entries are listed without importing them)."""
    return SEGMENTERS.names()


def check_depth(depth_mm, shape_hw: tuple[int, int], name: str = "depth_mm") -> np.ndarray | None:
    """Validate an optional depth map: float ``(H, W)`` millimetres (NaN invalid)."""
    if depth_mm is None:
        return None
    if not isinstance(depth_mm, np.ndarray) or depth_mm.dtype.kind != "f":
        raise TypeError(f"{name} must be a float numpy array, got {type(depth_mm).__name__}")
    if depth_mm.shape != tuple(shape_hw):
        raise ValueError(f"{name} must have shape {tuple(shape_hw)}, got {depth_mm.shape}")
    return depth_mm


def check_flow(flow, shape_hw: tuple[int, int], name: str = "prev_flow") -> np.ndarray | None:
    """Validate an optional dense flow: float ``(H, W, 2)`` pixels."""
    if flow is None:
        return None
    if not isinstance(flow, np.ndarray) or flow.dtype.kind != "f":
        raise TypeError(f"{name} must be a float numpy array, got {type(flow).__name__}")
    if flow.shape != (*shape_hw, 2):
        raise ValueError(f"{name} must have shape {(*shape_hw, 2)}, got {flow.shape}")
    return flow


@SEGMENTERS.register("none")
class NoSegmenter:
    """No instrument mask: every pixel is tissue (forward-backward checks alone detect occlusion)."""

    name = "none"

    def __init__(self, config: Any = None) -> None:
        if config is not None:
            raise ValueError("the 'none' segmenter takes no configuration")

    def reset(self) -> None:
        """Nothing to forget."""

    def init(self, frame_bgr: np.ndarray, *, prompts: Any = None, depth_mm: np.ndarray | None = None) -> np.ndarray:
        """All-False mask, shape (H, W) bool."""
        return self.segment(frame_bgr)

    def segment(self, frame_bgr: np.ndarray, *, depth_mm: np.ndarray | None = None,
                prev_flow: np.ndarray | None = None) -> np.ndarray:
        """All-False mask, shape (H, W) bool."""
        check_frame(frame_bgr, "frame_bgr")
        return np.zeros(frame_bgr.shape[:2], bool)


def segment_frames(frames: Iterable[np.ndarray], segmenter: Segmenter, *, prompts: Any = None,
                   depths_mm: Iterable[np.ndarray | None] | None = None) -> Iterator[np.ndarray]:
    """Segment a sequence: ``init`` on the first frame, ``segment`` on the rest.

    Parameters
    ----------
    frames : iterable of numpy.ndarray, each (H, W, 3) uint8 BGR
    segmenter : Segmenter
    prompts : Prompts, optional
        Frame-0 prompts.
    depths_mm : iterable of (H, W) float32 mm or None, optional
        Per-frame depth, aligned with ``frames``.

    Yields
    ------
    numpy.ndarray, shape (H, W), bool
    """
    depth_iter = iter(depths_mm) if depths_mm is not None else None
    segmenter.reset()
    for i, frame in enumerate(frames):
        depth = next(depth_iter) if depth_iter is not None else None
        if i == 0:
            yield segmenter.init(frame, prompts=prompts, depth_mm=depth)
        else:
            yield segmenter.segment(frame, depth_mm=depth)
