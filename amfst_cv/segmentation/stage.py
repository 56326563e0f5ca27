"""The segmentation stage: one instrument mask per frame of a sequence, for every command.

``amfst track``, ``amfst eval`` and ``amfst segment`` all segment through
:class:`SegmentationStage`, handed to :func:`amfst_cv.pipeline.run` as its
``segment`` callback::

    stage = SegmentationStage(segmenter, depth=depth, prompt_config=PromptConfig())
    for result in pipeline.run(frames, query_xy, tracker, segment=stage):
        ...                                   # result.mask is stage(left, right, i)

Per frame ``i`` of the sequence (in the view the tracker sees, the rectified
left view of calibrated stereo):

1. with ``depth`` and a right view, the pair's depth (``depth.compute(left,
   right, to_input_view=False).depth_mm``, float32 mm in the left view);
2. on frame 0: ``segmenter.reset()``, then the frame-0 prompts (the
   ``prompt_points`` given, else the depth prompts
   :func:`~amfst_cv.segmentation.prompts.depth_prompts` when there is depth,
   else none) and ``segmenter.init(left, prompts=..., depth_mm=...)``;
   on the others ``segmenter.segment(left, depth_mm=...)``;
3. the mask as ``(H, W)`` bool (nonzero = instrument).

What differs between the commands is a construction parameter, not another
code path: ``amfst eval`` builds the stage without ``depth`` (its clips are
tracked on the left view alone, so the segmenter gets neither depth nor
prompts); ``amfst track`` and ``amfst segment`` give it a
:class:`~amfst_cv.stereo.depth.StereoDepth` on calibrated stereo input, and
``amfst segment`` may give ``prompt_points``.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from .._validate import as_points_xy
from .prompts import PromptConfig, depth_prompts

__all__ = ["SegmentationStage"]


class SegmentationStage:
    """Instrument mask per frame, with optional stereo depth and frame-0 prompts (see the module docstring).

    Parameters
    ----------
    segmenter : Segmenter
        Any object of the :class:`~amfst_cv.segmentation.base.Segmenter` protocol
        (``reset``, ``init``, ``segment``).
    depth : StereoDepth, keyword-only, optional
        Depth of each frame from its (already rectified) pair, in the left view: an object with
        ``compute(left, right, *, to_input_view) -> DepthResult`` built without a rectifier
        (the frames it gets are the rectified ones). None (``amfst eval``, mono input, stereo
        without geometry): the segmenter sees the left view alone, without depth or depth prompts.
    prompt_config : PromptConfig, keyword-only, optional
        Settings of the frame-0 depth prompts (used with ``depth``; None: the defaults).
    prompt_points : array_like, shape (P, 2), float, pixels, keyword-only, optional
        Frame-0 positive prompts ``(x, y)`` in the segmented view, given by the user; they
        replace the depth prompts.

    Attributes
    ----------
    prompts : Prompts or numpy.ndarray or None
        The frame-0 prompts of the current sequence (None before frame 0 or without any).
    depth_prompted : bool
        True when :attr:`prompts` were computed from frame 0's depth in the current sequence.

    Raises
    ------
    TypeError
        ``segmenter`` lacks the protocol's methods, ``depth`` has no ``compute``, or
        ``prompt_config`` is not a PromptConfig.
    ValueError
        ``prompt_points`` is not a finite ``(P, 2)`` array.
    """

    def __init__(self, segmenter: Any, *, depth: Any = None, prompt_config: PromptConfig | None = None,
                 prompt_points: Any = None) -> None:
        for method in ("reset", "init", "segment"):
            if not callable(getattr(segmenter, method, None)):
                raise TypeError(f"segmenter must have a {method}() method (the Segmenter protocol), "
                                f"got {type(segmenter).__name__}")
        if depth is not None and not callable(getattr(depth, "compute", None)):
            raise TypeError(f"depth must be a StereoDepth (with compute()), got {type(depth).__name__}")
        if prompt_config is not None and not isinstance(prompt_config, PromptConfig):
            raise TypeError(f"prompt_config must be a PromptConfig, got {type(prompt_config).__name__}")
        self.segmenter = segmenter
        self.depth = depth
        self.prompt_config = prompt_config
        self.prompt_points = None if prompt_points is None else as_points_xy(prompt_points, "prompt_points")
        self.prompts: Any = None
        self.depth_prompted = False

    def __call__(self, left: np.ndarray, right: np.ndarray | None, index: int) -> np.ndarray:
        """The instrument mask of frame ``index`` of the sequence (the ``segment`` callback of the pipeline).

        Parameters
        ----------
        left : numpy.ndarray, shape (H, W, 3), uint8 BGR
            The segmented (tracked) view.
        right : numpy.ndarray or None, shape (H, W, 3), uint8 BGR
            The other view of a rectified pair; used for depth only.
        index : int
            Position in the sequence; 0 starts a new one (reset, prompts, ``init``).

        Returns
        -------
        numpy.ndarray, shape (H, W), bool
            True = instrument.

        Raises
        ------
        TypeError
            The segmenter returned no mask.
        """
        depth_mm = None
        if self.depth is not None and right is not None:
            depth_mm = self.depth.compute(left, right, to_input_view=False).depth_mm
        if index == 0:
            self.segmenter.reset()
            self.prompts, self.depth_prompted = self.prompt_points, False
            if self.prompts is None and depth_mm is not None:
                self.prompts = depth_prompts(depth_mm, config=self.prompt_config)
                self.depth_prompted = True
            mask = self.segmenter.init(left, prompts=self.prompts, depth_mm=depth_mm)
        else:
            mask = self.segmenter.segment(left, depth_mm=depth_mm)
        if mask is None:
            raise TypeError(f"segmenter {getattr(self.segmenter, 'name', type(self.segmenter).__name__)!r} "
                            f"returned no mask for frame {index}")
        return np.asarray(mask) != 0
