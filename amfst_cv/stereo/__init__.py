"""Stereo: calibration files, rectification, disparity backends and depth (SPEC 4.6).

Pipeline: :func:`load_calibration` -> :class:`StereoRectifier` ->
disparity backend by name (:func:`make_disparity`: ``sgbm``, ``onnx``) ->
``Z = f B / (d + doffs)`` (:func:`depth_from_disparity`); :class:`StereoDepth`
chains them.
"""
from .calibration import StereoCalibration, StereoRectifier, load_calibration
from .depth import DepthResult, StereoDepth, colorize_depth, with_depth_colour_bar
from .disparity import (DISPARITY_BACKENDS, DisparityBackend, SGBMConfig, SGBMDisparity,
                        build_disparity, depth_from_disparity, make_disparity)

__all__ = ["StereoCalibration", "StereoRectifier", "load_calibration", "DepthResult", "StereoDepth", "colorize_depth", "with_depth_colour_bar",
           "DISPARITY_BACKENDS", "DisparityBackend", "SGBMConfig", "SGBMDisparity",
           "build_disparity", "depth_from_disparity", "make_disparity"]
