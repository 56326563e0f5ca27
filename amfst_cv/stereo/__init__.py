"""Stereo: calibration files, rectification, disparity backends and depth (SPEC 4.6)."""
from .calibration import StereoCalibration, StereoRectifier, load_calibration

__all__ = ["StereoCalibration", "StereoRectifier", "load_calibration"]
