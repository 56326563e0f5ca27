"""Disparity backends (registry) and depth from disparity.

On a rectified pair a scene point appears on the same row in both views, at
``x_l`` in the left and ``x_r = x_l - d`` in the right image; ``d`` is the
(left-view) disparity in pixels. Depth follows from the rectified focal length
``f`` (pixels), the baseline ``B`` (mm) and the principal-point offset
``doffs = cx_right - cx_left`` (pixels):

    Z = f B / (d + doffs)                                           (mm)

Every backend returns the left-view disparity as float32 pixels with invalid
pixels (no match, occluded in the right view, rejected by a consistency
check) as NaN; :func:`depth_from_disparity` keeps NaN and also marks
``d + doffs <= 0`` (a point at or beyond infinity) invalid.

Backends
--------
``sgbm`` (:class:`SGBMDisparity`)
    Semi-global block matching (Hirschmüller, "Stereo processing by
    semiglobal matching and mutual information", TPAMI 2008; ``cv.StereoSGBM``):
    a block-matching data cost aggregated along 5 or 8 image directions with
    the smoothness penalties ``P1`` (disparity change of 1) and ``P2`` (larger
    jumps). OpenCV returns fixed-point disparities ``16 d`` as int16; the
    division by 16 and the invalid code (``(min_disparity - 1) * 16``) are
    handled inside. Optionally the disparity is smoothed by the weighted
    least squares filter of ``cv.ximgproc`` (Min et al., "Fast global image
    smoothing based on weighted least squares", TIP 2014) guided by the left
    image, with a right-view matcher for the left-right consistency check;
    pixels whose WLS confidence is low stay NaN.
``onnx`` (:class:`ONNXDisparity`, in :mod:`amfst_cv.stereo.onnx_disparity`)
    A user-supplied RAFT-style optical-flow graph run left -> right
    (``d = -u``), or a stereo graph that outputs disparity (SPEC 4.8).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Protocol, runtime_checkable

import cv2 as cv
import numpy as np

from .._registry import Registry
from .._validate import check_frame
from ..config import Config, check_choice, check_positive, check_range
from ..errors import InputError, MissingDependencyError

__all__ = ["DisparityBackend", "DISPARITY_BACKENDS", "make_disparity", "build_disparity",
           "SGBMConfig", "SGBMDisparity", "depth_from_disparity", "check_stereo_pair", "filter_speckles"]


@runtime_checkable
class DisparityBackend(Protocol):
    """Protocol of a disparity backend.

    ``compute(left_r, right_r) -> disparity_px``: rectified BGR uint8
    ``(H, W, 3)`` views in, left-view disparity ``(H, W)`` float32 pixels out,
    NaN where invalid.
    """

    name: str

    def compute(self, left_r: np.ndarray, right_r: np.ndarray) -> np.ndarray:
        ...


DISPARITY_BACKENDS: Registry[DisparityBackend] = Registry("disparity backend", entry_point_group="amfst_cv.disparity")
# listed without importing it (it loads onnxruntime; it imports this module, which must not import it back)
DISPARITY_BACKENDS.add_lazy("onnx", "amfst_cv.stereo.onnx_disparity:ONNXDisparity")


def make_disparity(name: str, /, **params: Any) -> DisparityBackend:
    """Create the disparity backend registered as ``name`` (``"sgbm"``, ``"onnx"``)."""
    return DISPARITY_BACKENDS.create(name, **params)


def build_disparity(name: str, mapping: Mapping[str, Any] | None = None, *,
                    flag: str | None = "--disparity") -> DisparityBackend:
    """The disparity backend ``name`` (``sgbm``, ``onnx``, ...) from a mapping: see :meth:`Registry.build`."""
    return DISPARITY_BACKENDS.build(name, mapping, flag=flag)


#: Fixed-point scale of cv.filterSpeckles' int16 disparities (OpenCV's DISP_SCALE for StereoSGBM).
SPECKLE_FIXED_POINT = 16


def filter_speckles(disparity_px: np.ndarray, *, window_px: int, range_px: float) -> np.ndarray:
    """Invalidate small blobs of disparity that differ from their surroundings (``cv.filterSpeckles``).

    A blob is a connected region whose neighbouring disparities differ by at most ``range_px``; a
    blob of at most ``window_px`` pixels is set to NaN. This is SGBM's own speckle filter, applied to
    a float map (NaN invalid), e.g. the output of a learned model.

    Parameters
    ----------
    disparity_px : numpy.ndarray, shape (H, W), float32, pixels (NaN invalid)
    window_px : int, keyword-only
        Largest blob area treated as a speckle, pixels; 0 returns a copy.
    range_px : float, keyword-only
        Largest disparity step inside a blob, pixels.

    Returns
    -------
    numpy.ndarray, shape (H, W), float32, pixels (NaN invalid)
    """
    disparity_px = np.asarray(disparity_px, np.float32)
    if window_px == 0:
        return disparity_px.copy()
    finite = np.isfinite(disparity_px)
    invalid = np.int16(-SPECKLE_FIXED_POINT)  # below every valid value (disparities are >= 0 here)
    fixed = np.where(finite, np.clip(disparity_px * SPECKLE_FIXED_POINT, 0, np.iinfo(np.int16).max),
                     invalid).astype(np.int16)
    cv.filterSpeckles(fixed, int(invalid), int(window_px), int(round(range_px * SPECKLE_FIXED_POINT)))
    out = disparity_px.copy()
    out[fixed == invalid] = np.nan
    return out


def check_stereo_pair(left_r: np.ndarray, right_r: np.ndarray) -> None:
    """Raise unless both views are uint8 frames of the same shape."""
    check_frame(left_r, "left_r")
    check_frame(right_r, "right_r")
    if left_r.shape != right_r.shape:
        raise InputError(f"left and right views differ in shape: {left_r.shape} vs {right_r.shape}")


_SGBM_MODES = {"sgbm": cv.STEREO_SGBM_MODE_SGBM, "hh": cv.STEREO_SGBM_MODE_HH,
               "3way": cv.STEREO_SGBM_MODE_SGBM_3WAY, "hh4": cv.STEREO_SGBM_MODE_HH4}


@dataclasses.dataclass(frozen=True, kw_only=True)
class SGBMConfig(Config):
    """Parameters of :class:`SGBMDisparity` (defaults: the Middlebury reference run in SOURCE.md).

    Attributes
    ----------
    min_disparity_px : int
        Smallest disparity searched, pixels.
    num_disparities_px : int
        Width of the disparity search range, pixels (multiple of 16), at the
        matching resolution (after ``downscale``).
    block_size_px : int
        Side of the matching block, pixels (odd, 1..11 recommended).
    p1_penalty, p2_penalty : float
        SGM smoothness penalties for a disparity change of 1 and of more than
        1 between neighbours (cost units: grey levels summed over the block;
        OpenCV suggests ``8 * channels * block**2`` and ``32 * channels * block**2``).
        ``p2_penalty`` must exceed ``p1_penalty``.
    uniqueness_ratio_pct : int
        The best cost must beat the second best by this margin, percent.
    disp12_max_diff_px : int
        Maximum left-right disparity difference; -1 disables the check.
    speckle_window_px : int
        Largest area (pixels) of a disparity blob treated as a speckle and
        invalidated; 0 disables speckle filtering.
    speckle_range_px : int
        Disparity variation within a connected blob, pixels (used with
        ``speckle_window_px``).
    pre_filter_cap : int
        Clip of the x-derivative pre-filter.
    mode : {"sgbm", "hh", "3way", "hh4"}
        ``cv.StereoSGBM`` mode: 5 directions, 8 directions (full),
        3-way parallel (fast), 4 directions.
    grey : bool
        Match grey images (True) or BGR (False).
    downscale : int
        Match at ``1/downscale`` of the resolution and scale the disparity
        back (speed; 1 = full resolution).
    pad_left : bool
        Pad both views on the left by ``min_disparity_px + num_disparities_px``
        replicated columns before matching. Without it SGBM leaves that many
        left columns invalid; with it only pixels whose match really leaves
        the right view (``x < d``) lack support. Off by default: measured on
        Middlebury it raises the valid share from 80 % to 95 % (mean error
        1.44 -> 1.40 px), but on the synthetic clips the replicated band gives
        false near matches that the depth cue turns into false masks (pipeline
        mask IoU 0.51 -> 0.41).
    wls : bool
        Apply the ``cv.ximgproc`` WLS filter with a right matcher.
    wls_lambda : float
        WLS smoothness weight.
    wls_sigma_color : float
        WLS edge sensitivity to the guide image.
    wls_min_confidence : float
        WLS confidence (0..255) below which a pixel stays invalid.
    """

    min_disparity_px: int = 0
    num_disparities_px: int = 128
    block_size_px: int = 5
    p1_penalty: float = 600.0
    p2_penalty: float = 2400.0
    uniqueness_ratio_pct: int = 10
    disp12_max_diff_px: int = -1
    speckle_window_px: int = 0
    speckle_range_px: int = 0
    pre_filter_cap: int = 63
    mode: str = "3way"
    grey: bool = True
    downscale: int = 1
    pad_left: bool = False
    wls: bool = False
    wls_lambda: float = 8000.0
    wls_sigma_color: float = 1.5
    wls_min_confidence: float = 128.0

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("min_disparity_px", "num_disparities_px", "block_size_px", "uniqueness_ratio_pct",
                     "disp12_max_diff_px", "speckle_window_px", "speckle_range_px", "pre_filter_cap", "downscale"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{owner}.{name} must be an int, got {value!r}")
        if self.num_disparities_px < 16 or self.num_disparities_px % 16:
            raise ValueError(f"{owner}.num_disparities_px must be a positive multiple of 16, "
                             f"got {self.num_disparities_px}")
        if self.block_size_px < 1 or self.block_size_px % 2 == 0:
            raise ValueError(f"{owner}.block_size_px must be an odd int >= 1, got {self.block_size_px}")
        check_positive(owner, "p1_penalty", self.p1_penalty)
        check_positive(owner, "p2_penalty", self.p2_penalty)
        if self.p2_penalty <= self.p1_penalty:
            raise ValueError(f"{owner}.p2_penalty must exceed p1_penalty, got {self.p2_penalty} <= {self.p1_penalty}")
        check_range(owner, "uniqueness_ratio_pct", self.uniqueness_ratio_pct, 0, 100)
        if self.disp12_max_diff_px < -1:
            raise ValueError(f"{owner}.disp12_max_diff_px must be >= -1, got {self.disp12_max_diff_px}")
        check_positive(owner, "speckle_window_px", self.speckle_window_px, allow_zero=True)
        check_positive(owner, "speckle_range_px", self.speckle_range_px, allow_zero=True)
        check_range(owner, "pre_filter_cap", self.pre_filter_cap, 1, 63)
        check_choice(owner, "mode", self.mode, tuple(_SGBM_MODES))
        check_range(owner, "downscale", self.downscale, 1, 8)
        check_positive(owner, "wls_lambda", self.wls_lambda)
        check_positive(owner, "wls_sigma_color", self.wls_sigma_color)
        check_range(owner, "wls_min_confidence", self.wls_min_confidence, 0.0, 255.0)


@DISPARITY_BACKENDS.register("sgbm")
class SGBMDisparity:
    """Semi-global block matching disparity (``cv.StereoSGBM``), optional WLS filter.

    Parameters
    ----------
    config : SGBMConfig, optional

    Raises
    ------
    MissingDependencyError
        ``config.wls`` without ``cv.ximgproc`` (install opencv-contrib-python).
    """

    name = "sgbm"
    config_class = SGBMConfig

    def __init__(self, config: SGBMConfig | None = None) -> None:
        if config is None:
            config = SGBMConfig()
        if not isinstance(config, SGBMConfig):
            raise TypeError(f"config must be an SGBMConfig, got {type(config).__name__}")
        self.config = config
        c = config
        self._left = cv.StereoSGBM_create(
            minDisparity=c.min_disparity_px, numDisparities=c.num_disparities_px, blockSize=c.block_size_px,
            P1=int(round(c.p1_penalty)), P2=int(round(c.p2_penalty)), disp12MaxDiff=c.disp12_max_diff_px,
            preFilterCap=c.pre_filter_cap, uniquenessRatio=c.uniqueness_ratio_pct,
            speckleWindowSize=c.speckle_window_px, speckleRange=c.speckle_range_px, mode=_SGBM_MODES[c.mode])
        self._right = None
        self._wls = None
        if c.wls:
            if not hasattr(cv, "ximgproc"):
                raise MissingDependencyError("SGBMConfig.wls needs cv.ximgproc: pip install opencv-contrib-python-headless")
            self._right = cv.ximgproc.createRightMatcher(self._left)
            self._wls = cv.ximgproc.createDisparityWLSFilter(self._left)
            self._wls.setLambda(c.wls_lambda)
            self._wls.setSigmaColor(c.wls_sigma_color)

    def compute(self, left_r: np.ndarray, right_r: np.ndarray) -> np.ndarray:
        """Left-view disparity of a rectified pair.

        Parameters
        ----------
        left_r, right_r : numpy.ndarray, shape (H, W, 3) or (H, W), uint8
            Rectified views.

        Returns
        -------
        numpy.ndarray, shape (H, W), float32, pixels
            Disparity ``d`` (left pixel ``(x, y)`` matches right ``(x - d, y)``), NaN where invalid.
        """
        check_stereo_pair(left_r, right_r)
        c = self.config
        h, w = left_r.shape[:2]
        left, right = left_r, right_r
        if c.grey and left.ndim == 3:
            left = cv.cvtColor(left, cv.COLOR_BGR2GRAY)
            right = cv.cvtColor(right, cv.COLOR_BGR2GRAY)
        if c.downscale > 1:
            size = (max(2, w // c.downscale), max(2, h // c.downscale))
            left = cv.resize(left, size, interpolation=cv.INTER_AREA)
            right = cv.resize(right, size, interpolation=cv.INTER_AREA)
        search_px = c.min_disparity_px + c.num_disparities_px
        if not c.pad_left and search_px >= left.shape[1]:
            # OpenCV fails with an out-of-memory error instead of saying this
            raise InputError(f"SGBM disparity range min_disparity_px + num_disparities_px = {search_px} px "
                             f"does not fit images {left.shape[1]} px wide (after downscale {c.downscale}); "
                             f"lower num_disparities_px or set pad_left")
        pad = search_px if c.pad_left else 0
        if pad > 0:
            left = cv.copyMakeBorder(left, 0, 0, pad, 0, cv.BORDER_REPLICATE)
            right = cv.copyMakeBorder(right, 0, 0, pad, 0, cv.BORDER_REPLICATE)
        raw = self._left.compute(left, right)  # int16, 16 * d; invalid = (min_disparity - 1) * 16
        invalid = raw < c.min_disparity_px * 16
        if self._wls is not None:
            raw_right = self._right.compute(right, left)
            raw = self._wls.filter(raw, left, disparity_map_right=raw_right)
            confidence = self._wls.getConfidenceMap()
            invalid = confidence < c.wls_min_confidence
        if pad > 0:
            raw, invalid = raw[:, pad:], invalid[:, pad:]
            left = left[:, pad:]
        disp = raw.astype(np.float32) * np.float32(1.0 / 16.0)
        disp[invalid] = np.nan
        if c.downscale > 1:
            # nearest keeps NaN holes from bleeding into valid pixels; disparities scale with width
            disp = cv.resize(disp, (w, h), interpolation=cv.INTER_NEAREST) * np.float32(w / left.shape[1])
        return disp


def depth_from_disparity(disparity_px: np.ndarray, *, focal_px: float, baseline_mm: float,
                         doffs_px: float = 0.0) -> np.ndarray:
    """Depth ``Z = f B / (d + doffs)`` in millimetres.

    Parameters
    ----------
    disparity_px : numpy.ndarray, shape (H, W), float, pixels
        Left-view disparity, NaN where invalid.
    focal_px : float
        Rectified focal length, pixels.
    baseline_mm : float
        Baseline, millimetres.
    doffs_px : float
        ``cx_right - cx_left`` of the rectified cameras, pixels.

    Returns
    -------
    numpy.ndarray, shape (H, W), float32, millimetres
        NaN where the disparity is NaN or ``d + doffs <= 0``.
    """
    if not isinstance(disparity_px, np.ndarray) or disparity_px.dtype.kind != "f":
        raise TypeError("disparity_px must be a float numpy array")
    check_positive("depth_from_disparity", "focal_px", focal_px)
    check_positive("depth_from_disparity", "baseline_mm", baseline_mm)
    if not np.isfinite(doffs_px):
        raise ValueError(f"doffs_px must be finite, got {doffs_px!r}")
    shifted = disparity_px.astype(np.float32) + np.float32(doffs_px)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.float32(focal_px * baseline_mm) / shifted
    depth[~(shifted > 0)] = np.nan  # also catches NaN
    return depth

