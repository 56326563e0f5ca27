"""Pyramidal Lucas-Kanade flow (``lk``), the CPU workhorse.

For each point, LK finds the displacement ``d`` that minimises the sum of
squared differences between a window around ``x`` in the source image and a
window around ``x + d`` in the destination, by Gauss-Newton iterations on an
image pyramid, coarse to fine (Bouguet 2000; ``cv.calcOpticalFlowPyrLK``).

OpenCV's Python binding cannot take a pyramid built beforehand, so the cached
per-frame feature is the preprocessed grey frame; the pyramid is rebuilt
inside each call.

Preprocessing
-------------
``grey``
    BGR to grey.
``normalized``
    Grey with its local mean removed and its local contrast equalised,
    ``g' = 128 + gain * (g - G_s * g) / sqrt(G_s * (g - G_s * g)^2 + eps)``,
    with ``G_s`` a Gaussian of ``norm_sigma_px``. This removes slow
    multiplicative lighting changes (vignetting, a moving light) that plain
    SSD matching mistakes for motion.
"""
from __future__ import annotations

import dataclasses

import cv2 as cv
import numpy as np

from .._validate import points_inside
from ..config import Config, check_choice, check_int_range, check_positive
from .base import FLOW_BACKENDS

__all__ = ["LKConfig", "PyrLKFlow", "to_grey"]

_PREPROCESS = ("grey", "normalized")


@dataclasses.dataclass(frozen=True, kw_only=True)
class LKConfig(Config):
    """Parameters of :class:`PyrLKFlow`.

    Attributes
    ----------
    window_px : int
        Side of the square matching window at each pyramid level, pixels (odd).
    levels : int
        Pyramid levels above the base (0 = single level). Motion up to about
        ``window_px / 2 * 2**levels`` pixels can be recovered without a guess.
    guess_levels : int or None
        Pyramid levels of a call that is given an initial guess (``init_xy``);
        None = ``levels``. A guess near the answer (the trackers always give
        one) needs no coarse levels; on the tuning seeds they made long
        back-checks less accurate as well as slower.
    max_iterations : int
        Gauss-Newton iterations per level.
    fine_levels : int
        Pyramid levels of a guided call made with ``fine=True`` (the trackers'
        first search under ``TrackerConfig.fine_passes``); at most
        ``guess_levels``. A point whose guess lies within about half a window
        of its match needs no coarser level, so most pass at full resolution.
    guess_max_iterations : int or None
        Iterations per level of a call given an initial guess; None =
        ``max_iterations``. Started near the answer, a few iterations refine
        it; many let the window slide onto a passing instrument or a similar
        texture.
    epsilon_px : float
        Stop iterating when the update is smaller than this, pixels.
    min_eig_threshold : float
        Points whose window's normalised minimum eigenvalue of the structure
        tensor is below this are reported invalid (textureless).
    max_residual : float or None
        A track whose final photometric residual (OpenCV's ``err``: mean
        absolute difference per window pixel between the source and
        destination windows, grey levels of the preprocessed image) exceeds
        this is reported invalid; None = no check. It catches tracks that
        stopped on an instrument near the initial guess, whose backward track
        then starts at the answer and passes the forward-backward test.
        Default 24 grey levels of the ``normalized`` image, about 0.6 local
        standard deviations per pixel: tighter thresholds also reject good
        tracks on real frames.
    preprocess : {"grey", "normalized"}
        Feature image, see the module docstring. ``normalized`` is the
        default: it keeps lighting changes (a moving light, a tint) from
        being read as motion.
    norm_sigma_px : float
        Gaussian scale of the local normalisation, pixels.
    norm_gain : float
        Grey levels per local standard deviation in the normalised image.
    norm_downsample : int
        Compute the local mean and variance (``G_s * .``) at ``1 / norm_downsample``
        resolution (area-averaged, blurred with ``norm_sigma_px / norm_downsample``,
        bilinearly enlarged). 1 = exact. Both fields are smooth on the scale of
        ``norm_sigma_px``, so 2 changes the normalised image little, at a
        quarter of the cost of 1.

    The measurements behind these defaults are in ``docs/performance.md``, "LKConfig".
    """

    # Defaults tuned on the synthetic tuning seeds (tools/tune_tracker.py): started at a guess, few
    # levels and iterations are both more accurate and cheaper. 8 iterations rather than fewer keep the
    # chain baseline sliding with a passing occluder as tests/test_trackers.py expects of it.
    window_px: int = 15
    levels: int = 3
    guess_levels: int | None = 1
    fine_levels: int = 0
    max_iterations: int = 30
    guess_max_iterations: int | None = 8
    epsilon_px: float = 0.03
    min_eig_threshold: float = 1e-4
    max_residual: float | None = 24.0
    preprocess: str = "normalized"
    norm_sigma_px: float = 8.0
    norm_gain: float = 40.0
    norm_downsample: int = 2

    def __post_init__(self) -> None:
        owner = type(self).__name__
        if not isinstance(self.window_px, int) or self.window_px < 3 or self.window_px % 2 == 0:
            raise ValueError(f"{owner}.window_px must be an odd int >= 3, got {self.window_px!r}")
        if not isinstance(self.levels, int) or not 0 <= self.levels <= 8:
            raise ValueError(f"{owner}.levels must be an int in [0, 8], got {self.levels!r}")
        if self.guess_levels is not None and (isinstance(self.guess_levels, bool) or not isinstance(
                self.guess_levels, int) or not 0 <= self.guess_levels <= 8):
            raise ValueError(f"{owner}.guess_levels must be None or an int in [0, 8], got {self.guess_levels!r}")
        narrow = self.levels if self.guess_levels is None else self.guess_levels
        check_int_range(owner, "fine_levels", self.fine_levels, 0, narrow)
        if not isinstance(self.max_iterations, int) or self.max_iterations < 1:
            raise ValueError(f"{owner}.max_iterations must be an int >= 1, got {self.max_iterations!r}")
        if self.guess_max_iterations is not None and (isinstance(self.guess_max_iterations, bool) or not isinstance(
                self.guess_max_iterations, int) or self.guess_max_iterations < 1):
            raise ValueError(f"{owner}.guess_max_iterations must be None or an int >= 1, "
                             f"got {self.guess_max_iterations!r}")
        check_positive(owner, "epsilon_px", self.epsilon_px)
        check_positive(owner, "min_eig_threshold", self.min_eig_threshold, allow_zero=True)
        if self.max_residual is not None:
            check_positive(owner, "max_residual", self.max_residual)
        check_choice(owner, "preprocess", self.preprocess, _PREPROCESS)
        check_positive(owner, "norm_sigma_px", self.norm_sigma_px)
        check_positive(owner, "norm_gain", self.norm_gain)
        check_int_range(owner, "norm_downsample", self.norm_downsample, 1, 8)


def to_grey(frame: np.ndarray) -> np.ndarray:
    """BGR uint8 ``(H, W, 3)`` (or grey ``(H, W)``) to grey uint8 ``(H, W)``."""
    if frame.ndim == 2:
        return frame
    return cv.cvtColor(frame, cv.COLOR_BGR2GRAY)


def _local_mean(image: np.ndarray, sigma_px: float, downsample: int) -> np.ndarray:
    """``G_s * image`` (float32), exactly (``downsample == 1``) or at ``1 / downsample`` resolution."""
    if downsample == 1:
        return cv.GaussianBlur(image, (0, 0), sigma_px)
    h, w = image.shape
    small = cv.resize(image, (max(1, w // downsample), max(1, h // downsample)), interpolation=cv.INTER_AREA)
    small = cv.GaussianBlur(small, (0, 0), sigma_px / downsample)
    return cv.resize(small, (w, h), interpolation=cv.INTER_LINEAR)


def _normalize_local(grey: np.ndarray, sigma_px: float, gain: float, downsample: int = 1) -> np.ndarray:
    # 128 + gain * hp / sqrt(var + 25), evaluated in that order in float32 but in place:
    # the frame-sized temporaries cost more than the arithmetic (same bits as the plain expression).
    g = grey.astype(np.float32)
    mean = _local_mean(g, sigma_px, downsample)
    hp = np.subtract(g, mean, out=g)
    var = _local_mean(cv.multiply(hp, hp), sigma_px, downsample)
    # eps keeps flat regions flat instead of amplifying sensor noise in them
    np.add(var, 25.0, out=var)
    np.sqrt(var, out=var)
    out = np.multiply(hp, np.float32(gain), out=mean)
    np.divide(out, var, out=out)
    np.add(out, 128.0, out=out)
    np.clip(out, 0, 255, out=out)
    return out.astype(np.uint8)


@FLOW_BACKENDS.register("lk")
class PyrLKFlow:
    """Sparse pyramidal Lucas-Kanade flow backend (``cv.calcOpticalFlowPyrLK``).

    Parameters
    ----------
    config : LKConfig, optional
        Window, pyramid and stopping criteria.

    Notes
    -----
    ``track`` uses ``init_xy`` as the initial estimate
    (``cv.OPTFLOW_USE_INITIAL_FLOW``), which lets long-range back-checks (frame
    0 to frame t) start from the tracker's latest estimate instead of zero
    motion.
    """

    name = "lk"
    config_class = LKConfig

    def __init__(self, config: LKConfig | None = None) -> None:
        if config is None:
            config = LKConfig()
        if not isinstance(config, LKConfig):
            raise TypeError(f"config must be an LKConfig, got {type(config).__name__}")
        self.config = config
        self._win = (config.window_px, config.window_px)
        self._criteria = (cv.TERM_CRITERIA_COUNT | cv.TERM_CRITERIA_EPS, config.max_iterations, config.epsilon_px)
        guess_iterations = config.max_iterations if config.guess_max_iterations is None else config.guess_max_iterations
        self._guess_criteria = (cv.TERM_CRITERIA_COUNT | cv.TERM_CRITERIA_EPS, guess_iterations, config.epsilon_px)
        self._guess_levels = config.levels if config.guess_levels is None else config.guess_levels

    def prepare(self, frame: np.ndarray) -> np.ndarray:
        """Preprocessed grey frame, ``(H, W)`` uint8 (see the module docstring)."""
        grey = to_grey(frame)
        if self.config.preprocess == "normalized":
            return _normalize_local(grey, self.config.norm_sigma_px, self.config.norm_gain, self.config.norm_downsample)
        return np.ascontiguousarray(grey)

    #: Optional extension of the flow contract: ``track(..., wide=True)`` asks for a wide search.
    supports_wide_search = True
    #: Optional extension of the flow contract: ``track(..., fine=True)`` asks for a search at the finest levels.
    supports_fine_search = True
    #: Optional extension of the flow contract: features can be warped (:meth:`warp_features`).
    supports_warp = True

    def warp_features(self, features: np.ndarray, matrix: np.ndarray) -> np.ndarray:
        """The features warped by a homography: ``out(M x) = features(x)``.

        Parameters
        ----------
        features : numpy.ndarray, shape (H, W), uint8
            From :meth:`prepare`.
        matrix : numpy.ndarray, shape (3, 3)
            Homography in pixels (source frame to destination frame).

        Returns
        -------
        numpy.ndarray, shape (H, W), uint8
            Pixels with no source are mid-grey (128, the normalised image's
            mean), so that no artificial edge is made there.
        """
        h, w = features.shape[:2]
        return cv.warpPerspective(features, np.asarray(matrix, np.float64), (w, h), flags=cv.INTER_LINEAR,
                                  borderMode=cv.BORDER_CONSTANT, borderValue=128)

    def track(self, src: np.ndarray, dst: np.ndarray, pts_xy: np.ndarray,
              init_xy: np.ndarray | None = None, *, wide: bool = False,
              fine: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Track ``pts_xy`` from ``src`` to ``dst``; see :class:`FlowBackend`.

        ``wide=True`` runs a guided call (``init_xy`` given) with the full
        ``levels`` and ``max_iterations`` instead of ``guess_levels`` and
        ``guess_max_iterations``: the tracker asks for it when it has no
        reliable estimate of the frame's motion. ``fine=True`` runs a guided
        call with ``fine_levels`` instead of ``guess_levels`` (not with ``wide``).
        """
        out, valid, _ = self.track_with_residual(src, dst, pts_xy, init_xy, wide=wide, fine=fine)
        return out, valid

    def track_with_residual(self, src: np.ndarray, dst: np.ndarray, pts_xy: np.ndarray,
                            init_xy: np.ndarray | None = None, *, wide: bool = False,
                            fine: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`track`, and each point's photometric residual.

        Returns
        -------
        positions_xy : numpy.ndarray, shape (N, 2), float32, pixels
        valid : numpy.ndarray, shape (N,), bool
        residual : numpy.ndarray, shape (N,), float32, grey levels
            OpenCV's ``err``: the mean absolute difference per window pixel between
            the source window and the destination window where the track ended
            (the quantity ``max_residual`` bounds).
        """
        if wide and fine:
            raise ValueError("track: wide and fine are two kinds of search, not both")
        n = pts_xy.shape[0]
        if n == 0:
            return np.zeros((0, 2), np.float32), np.zeros(0, bool), np.zeros(0, np.float32)
        p0 = np.ascontiguousarray(pts_xy, dtype=np.float32).reshape(-1, 1, 2)
        flags = 0
        p1 = None
        levels, criteria = self.config.levels, self._criteria
        if init_xy is not None:
            p1 = np.ascontiguousarray(init_xy, dtype=np.float32).reshape(-1, 1, 2).copy()
            flags = cv.OPTFLOW_USE_INITIAL_FLOW
            if not wide:
                levels, criteria = self.config.fine_levels if fine else self._guess_levels, self._guess_criteria
        p1, status, err = cv.calcOpticalFlowPyrLK(
            src, dst, p0, p1, winSize=self._win, maxLevel=levels,
            criteria=criteria, flags=flags, minEigThreshold=self.config.min_eig_threshold,
        )
        out = p1.reshape(n, 2)
        residual = err.reshape(n).astype(np.float32)
        valid = status.reshape(n).astype(bool) & np.isfinite(out).all(axis=1) & points_inside(out, dst.shape[:2])
        if self.config.max_residual is not None:
            valid &= residual <= self.config.max_residual
        return out, valid, residual
