"""Instrument segmentation (SPEC 4.6): depth-based prompt points and segmenters by name.

* :mod:`~amfst_cv.segmentation.prompts`: frame-0 depth threshold and
  K-medoids prompt points (:func:`depth_prompts`).
* Segmenters (:func:`build_segmenter` from a configuration mapping, :func:`make_segmenter`): ``none`` (:class:`NoSegmenter`),
  ``classical`` (:class:`ClassicalSegmenter`, weight-free), ``sam2-onnx``
  (:class:`amfst_cv.segmentation.sam2_onnx.SAM2ONNXSegmenter`, user-supplied
  SAM2 encoder/decoder files; imported by :func:`make_segmenter`).
* :class:`SegmentationStage` (:mod:`~amfst_cv.segmentation.stage`): the per-frame
  segmentation step of every command (depth and frame-0 prompts as construction parameters).
"""
from .base import (SEGMENTERS, NoSegmenter, Segmenter, available_segmenters, build_segmenter, make_segmenter,
                   segment_frames)
from .classical import ClassicalConfig, ClassicalSegmenter, merge_collinear_segments, shaft_hypotheses
from .prompts import (PromptConfig, Prompts, depth_prompts, draw_prompts, kmedoids_centres, mask_prompts,
                      otsu_depth_threshold)
from .stage import SegmentationStage

__all__ = ["SEGMENTERS", "NoSegmenter", "Segmenter", "available_segmenters", "build_segmenter", "make_segmenter",
           "segment_frames",
           "ClassicalConfig", "ClassicalSegmenter", "merge_collinear_segments", "shaft_hypotheses",
           "PromptConfig", "Prompts", "depth_prompts", "draw_prompts", "kmedoids_centres", "mask_prompts",
           "otsu_depth_threshold", "SegmentationStage"]
