r"""Global frame-to-frame motion, estimated coarse to fine before the per-point flow calls.

Why
---
The trackers hand every flow call an initial guess and search only a small
residual around it (one pyramid level, a few iterations): a wide search lets
LK windows slide onto instruments and look-alike texture. That is right when
the guess is good, and wrong when the camera moves tens of pixels between
frames (hand-held footage, a 10 frames/s stream, a quick shake), where the
previous position is no guess at all. So each frame's *global* motion is
estimated first, and the per-point calls start from it and solve only what
the global motion does not explain (parallax, deformation).

How (:func:`estimate_global_motion`)
------------------------------------
1. Both frames are reduced to grey at ``1 / downsample`` resolution (cheap,
   and a coarse image reaches far: LK with ``levels`` pyramid levels and a
   ``w`` px window recovers about ``w / 2 * 2**levels * downsample`` pixels).
2. Up to ``max_corners`` strong corners of the previous frame
   (``cv.goodFeaturesToTrack``) are tracked forward and back with pyramidal
   LK; those whose forward-backward error is at most ``fb_px`` are kept.
3. A homography (or an affine map) is fitted to them robustly
   (``cv.findHomography`` / ``cv.estimateAffine2D`` with RANSAC,
   ``ransac_px`` at full resolution): ``x_t ~ G_t x_{t-1}``.
   Corners whose nearest tracked point at ``t-1`` is hidden and within
   ``hidden_corner_px`` are left out of the fit first (the tracker passes
   its points, :func:`tissue_corners`): when the tissue is blurred or hazy
   an instrument's sharp edges give most of the corners, and a consensus on
   them is the instrument's motion, not the scene's.
   A homography that bends away from its affine part over the image
   (:func:`perspective_bend_px`) by more than ``max_bend_fraction`` of the
   image's half-diagonal is replaced by the affine fit to the same corners.
   Between two frames a camera's motion has little projective part; when
   the corners are split between tissue and a moving instrument, or smeared
   by a jolt, RANSAC can return a homography that bends to hold part of
   each motion within ``ransac_px`` and is tens of pixels wrong where there
   are no corners. An affine map cannot bend.
4. The estimate is *reliable* when at least ``min_inliers`` corners and a
   share ``min_inlier_fraction`` of the tracked ones agree with it and its
   scale stays within ``max_scale_change``. An unreliable frame (blur, a
   cut, an instrument filling the view) falls back to the identity and asks
   the flow backend for a wide search (more pyramid levels) instead.

Anchor warping (:func:`warp_distortion`)
----------------------------------------
Chaining ``C_t = G_t C_{t-1}`` gives the map from the query frame to frame
``t`` (the trackers then measure it again, :func:`fit_query_map`: a product
of a few hundred estimates drifts by tens of pixels); ``A_{f \to t} = C_t C_f^{-1}`` maps any stored frame to the current
one. When its linear part departs from a pure translation (a 40 % zoom, a
20 degree roll), square LK windows in ``f`` and ``t`` no longer hold the same
tissue, so the tracker warps the candidate frame's features by ``A_{f\to t}``
before matching and maps the backward result back through ``A^{-1}``; the
forward-backward error is still measured in frame ``f`` (SPEC 4.2).
``warp_distortion`` is the size of that linear departure,
``|| J_A(c) - I ||_2`` at the image centre ``c``.

References
----------
Bouguet, "Pyramidal implementation of the Lucas Kanade feature tracker", 2000.
Shi, Tomasi, "Good features to track", CVPR 1994.
"""
from __future__ import annotations

import dataclasses

import cv2 as cv
import numpy as np
from scipy.spatial import cKDTree

from ..config import Config, check_choice, check_int_range, check_positive, check_range
from .propagation import residual_field

__all__ = ["GlobalMotionConfig", "GlobalMotion", "CornerTracks", "estimate_global_motion", "track_corners",
           "fit_global_motion", "tissue_corners", "fit_query_map", "motion_image", "apply_motion",
           "predict_points", "perspective_bend_px",
           "warp_distortion", "IDENTITY"]

#: The 3x3 identity (no motion).
IDENTITY = np.eye(3)


@dataclasses.dataclass(frozen=True, kw_only=True)
class GlobalMotionConfig(Config):
    """Parameters of :func:`estimate_global_motion`.

    Attributes
    ----------
    model : {"homography", "affine", "none"}
        Motion model of the robust fit; ``none`` turns the estimate off (the
        guess is the previous position, as before).
    downsample : int
        The estimate runs at ``1 / downsample`` resolution.
    max_corners : int
        Corners tracked per frame.
    corner_quality : float
        ``qualityLevel`` of ``cv.goodFeaturesToTrack``.
    corner_distance_px : float
        Minimum distance between corners, pixels of the reduced image.
    window_px : int
        LK window side, pixels of the reduced image.
    levels : int
        LK pyramid levels above the reduced image.
    max_iterations : int
        LK iterations per level.
    fb_px : float
        Corners whose forward-backward error exceeds this are dropped, pixels
        of the reduced image.
    ransac_px : float
        RANSAC reprojection threshold, full-resolution pixels.
    max_bend_fraction : float
        A homography fit that bends farther than this share of the image's
        half-diagonal from its own affine part at the image corners
        (:func:`perspective_bend_px`) is replaced by the affine fit to the same
        corners; 0 = never. A camera turning by ``theta`` radians between two
        frames bends the image by about ``theta`` times the half-diagonal
        (focal length about the half-diagonal), so 0.02 is about 1.1 degrees a
        frame; 8.2 px at 640x512.
    min_inliers : int
        Fewer inliers and the estimate is unreliable.
    min_inlier_fraction : float
        A smaller share of inliers among the tracked corners and the estimate is unreliable.
    max_scale_change : float
        An estimate whose area scale ``|det J|^(1/2)`` departs from 1 by more
        than this factor per frame is unreliable.
    local_sigma_px : float
        Beyond the global map: the tracked corners' residual motion
        ``x_t - G x_{t-1}`` is spread to every point by a Gaussian-weighted
        local mean of this scale (:func:`~amfst_cv.tracking.propagation.residual_field`),
        so that parallax and objects moving on their own are predicted too;
        0 = global map only, pixels.
    hidden_corner_px : float
        A corner whose nearest tracked point at ``t-1`` lies within this
        distance and is hidden is left out of the tracker's fit (it is likely
        on the instrument that hides the point, :func:`tissue_corners`);
        0 = every corner, full-resolution pixels.
    """

    model: str = "homography"
    downsample: int = 2
    max_corners: int = 300
    corner_quality: float = 0.01
    corner_distance_px: float = 6.0
    window_px: int = 15
    levels: int = 3
    max_iterations: int = 20
    fb_px: float = 1.0
    ransac_px: float = 3.0
    max_bend_fraction: float = 0.02
    min_inliers: int = 20
    min_inlier_fraction: float = 0.3
    max_scale_change: float = 1.25
    local_sigma_px: float = 0.0
    hidden_corner_px: float = 30.0

    def __post_init__(self) -> None:
        owner = type(self).__name__
        check_choice(owner, "model", self.model, ("homography", "affine", "none"))
        for name, low in (("downsample", 1), ("max_corners", 8), ("window_px", 3), ("max_iterations", 1),
                          ("min_inliers", 4)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{owner}.{name} must be an int >= {low}, got {value!r}")
        check_int_range(owner, "levels", self.levels, 0, 8)
        check_range(owner, "corner_quality", self.corner_quality, 1e-6, 1.0)
        check_positive(owner, "corner_distance_px", self.corner_distance_px, allow_zero=True)
        check_positive(owner, "fb_px", self.fb_px)
        check_positive(owner, "ransac_px", self.ransac_px)
        check_range(owner, "max_bend_fraction", self.max_bend_fraction, 0.0, 1.0)
        check_range(owner, "min_inlier_fraction", self.min_inlier_fraction, 0.0, 1.0)
        if not (isinstance(self.max_scale_change, (int, float)) and self.max_scale_change > 1.0):
            raise ValueError(f"{owner}.max_scale_change must be a number > 1, got {self.max_scale_change!r}")
        check_positive(owner, "local_sigma_px", self.local_sigma_px, allow_zero=True)
        check_positive(owner, "hidden_corner_px", self.hidden_corner_px, allow_zero=True)


@dataclasses.dataclass(frozen=True)
class GlobalMotion:
    """One frame's global motion estimate.

    Attributes
    ----------
    matrix : numpy.ndarray, shape (3, 3), float64
        ``x_t ~ G x_{t-1}`` in full-resolution pixels (homogeneous); the
        identity when not reliable.
    reliable : bool
    inliers : int
        Corners that agree with the fit.
    tracked : int
        Corners that passed the forward-backward check.
    corners_xy : numpy.ndarray, shape (M, 2), float32, pixels, or None
        Those corners at ``t-1`` (full resolution), when reliable.
    residual_xy : numpy.ndarray, shape (M, 2), float32, pixels, or None
        Their motion not explained by ``matrix``: ``x_t - G x_{t-1}``.
    tracks : CornerTracks or None
        Every corner that passed the forward-backward check, whatever the fit
        kept (the tracker fits again on a subset, :func:`fit_global_motion`).
    """

    matrix: np.ndarray
    reliable: bool
    inliers: int
    tracked: int
    corners_xy: np.ndarray | None = None
    residual_xy: np.ndarray | None = None
    tracks: "CornerTracks | None" = None


@dataclasses.dataclass(frozen=True)
class CornerTracks:
    """Corners of frame ``t-1`` tracked to ``t`` that passed the forward-backward check.

    Attributes
    ----------
    src_xy : numpy.ndarray, shape (M, 2), float32
        At ``t-1``, full-resolution pixels.
    dst_xy : numpy.ndarray, shape (M, 2), float32
        At ``t``, full-resolution pixels.
    centre_xy : numpy.ndarray, shape (2,), float64
        The image centre, full-resolution pixels (where the fit's scale is tested).
    """

    src_xy: np.ndarray
    dst_xy: np.ndarray
    centre_xy: np.ndarray


def motion_image(frame: np.ndarray, config: GlobalMotionConfig) -> np.ndarray:
    """Grey image at ``1 / config.downsample`` resolution, uint8 ``(H', W')``.

    Parameters
    ----------
    frame : numpy.ndarray, shape (H, W, 3) uint8 BGR or (H, W) uint8 grey
    config : GlobalMotionConfig
    """
    grey = frame if frame.ndim == 2 else cv.cvtColor(frame, cv.COLOR_BGR2GRAY)
    if config.downsample == 1:
        return np.ascontiguousarray(grey)
    h, w = grey.shape
    return cv.resize(grey, (max(1, w // config.downsample), max(1, h // config.downsample)),
                     interpolation=cv.INTER_AREA)


def _unreliable(inliers: int = 0, tracked: int = 0) -> GlobalMotion:
    return GlobalMotion(IDENTITY.copy(), False, int(inliers), int(tracked))


def estimate_global_motion(prev: np.ndarray, curr: np.ndarray, config: GlobalMotionConfig) -> GlobalMotion:
    """The global motion from ``prev`` to ``curr`` (see the module docstring), from every corner.

    Parameters
    ----------
    prev, curr : numpy.ndarray, shape (H', W'), uint8
        :func:`motion_image` of the two frames.
    config : GlobalMotionConfig

    Returns
    -------
    GlobalMotion
    """
    if config.model == "none":
        return _unreliable()
    return fit_global_motion(track_corners(prev, curr, config), config)


def track_corners(prev: np.ndarray, curr: np.ndarray, config: GlobalMotionConfig) -> CornerTracks | None:
    """Steps 1 and 2 of the module docstring: strong corners of ``prev`` tracked to ``curr``.

    Parameters
    ----------
    prev, curr : numpy.ndarray, shape (H', W'), uint8
        :func:`motion_image` of the two frames.
    config : GlobalMotionConfig

    Returns
    -------
    CornerTracks or None
        None when ``prev`` has fewer than ``min_inliers`` corners.
    """
    corners = cv.goodFeaturesToTrack(prev, config.max_corners, config.corner_quality, config.corner_distance_px)
    if corners is None or len(corners) < config.min_inliers:
        return None
    corners = corners.astype(np.float32)
    params = dict(winSize=(config.window_px, config.window_px), maxLevel=config.levels,
                  criteria=(cv.TERM_CRITERIA_COUNT | cv.TERM_CRITERIA_EPS, config.max_iterations, 0.03))
    fwd, st1, _ = cv.calcOpticalFlowPyrLK(prev, curr, corners, None, **params)
    back, st0, _ = cv.calcOpticalFlowPyrLK(curr, prev, fwd, None, **params)
    fb = np.linalg.norm((back - corners).reshape(-1, 2), axis=1)
    ok = st1.reshape(-1).astype(bool) & st0.reshape(-1).astype(bool) & (fb <= config.fb_px)
    # to full-resolution pixel centres: x_full = s * x_small + (s - 1) / 2 (area-averaged reduction)
    s = float(config.downsample)
    src = corners.reshape(-1, 2)[ok] * s + (s - 1.0) / 2.0
    dst = fwd.reshape(-1, 2)[ok] * s + (s - 1.0) / 2.0
    centre = np.array([prev.shape[1], prev.shape[0]], np.float64) * s / 2.0
    return CornerTracks(src.astype(np.float32), dst.astype(np.float32), centre)


def fit_global_motion(tracks: CornerTracks | None, config: GlobalMotionConfig, *,
                      keep: np.ndarray | None = None) -> GlobalMotion:
    """Steps 3 and 4 of the module docstring: the robust fit to the tracked corners and its reliability.

    Parameters
    ----------
    tracks : CornerTracks or None
        :func:`track_corners`; None gives an unreliable identity.
    config : GlobalMotionConfig
    keep : numpy.ndarray, shape (M,), bool, keyword-only, optional
        The corners the fit may use (default all).

    Returns
    -------
    GlobalMotion
    """
    if config.model == "none" or tracks is None:
        return _unreliable()
    src, dst = tracks.src_xy, tracks.dst_xy
    if keep is not None:
        src, dst = src[keep], dst[keep]
    tracked = len(src)
    if tracked < config.min_inliers:
        return GlobalMotion(IDENTITY.copy(), False, 0, tracked, tracks=tracks)
    matrix, inliers = _robust_fit(src, dst, config.model, config.ransac_px)
    bend_limit_px = config.max_bend_fraction * float(np.hypot(*tracks.centre_xy))
    if matrix is not None and bend_limit_px > 0 and perspective_bend_px(matrix, tracks.centre_xy) > bend_limit_px:
        matrix, inliers = _robust_fit(src, dst, "affine", config.ransac_px)
    if matrix is None:
        return GlobalMotion(IDENTITY.copy(), False, 0, tracked, tracks=tracks)
    scale = float(np.sqrt(abs(np.linalg.det(_jacobian(matrix, tracks.centre_xy)))))
    reliable = (inliers >= config.min_inliers and inliers >= config.min_inlier_fraction * tracked
                and 1.0 / config.max_scale_change <= scale <= config.max_scale_change)
    if not reliable:
        return GlobalMotion(IDENTITY.copy(), False, inliers, tracked, tracks=tracks)
    residual = dst - apply_motion(matrix, src)
    return GlobalMotion(matrix, True, inliers, tracked, src.astype(np.float32), residual.astype(np.float32),
                        tracks=tracks)


def _robust_fit(src: np.ndarray, dst: np.ndarray, model: str, ransac_px: float) -> tuple[np.ndarray | None, int]:
    """RANSAC fit ``dst ~ M src`` of ``model`` (3x3 float64, or None) and its inlier count."""
    if model == "homography":
        matrix, mask = cv.findHomography(src, dst, cv.RANSAC, ransac_px)
    else:
        affine, mask = cv.estimateAffine2D(src, dst, method=cv.RANSAC, ransacReprojThreshold=ransac_px)
        matrix = None if affine is None else np.vstack([affine, [0.0, 0.0, 1.0]])
    if matrix is None or mask is None or not np.all(np.isfinite(matrix)):
        return None, 0
    return np.asarray(matrix, np.float64), int(mask.sum())


def tissue_corners(corners_xy: np.ndarray, points_xy: np.ndarray, visible: np.ndarray, *,
                   radius_px: float) -> np.ndarray:
    """Which corners are on tissue: those whose nearest tracked point is visible or farther than ``radius_px``.

    A tracked point is hidden where an instrument covers it (or it left the
    view), so a corner next to a hidden point is likely on the instrument.

    Parameters
    ----------
    corners_xy : numpy.ndarray, shape (M, 2), pixels
        Corners at ``t-1``.
    points_xy : numpy.ndarray, shape (N, 2), pixels
        The tracked points at ``t-1``.
    visible : numpy.ndarray, shape (N,), bool
        Their visibility at ``t-1``.
    radius_px : float, keyword-only
        0 or no points keeps every corner.

    Returns
    -------
    numpy.ndarray, shape (M,), bool
    """
    corners_xy = np.asarray(corners_xy, np.float32).reshape(-1, 2)
    points_xy = np.asarray(points_xy, np.float32).reshape(-1, 2)
    known = np.isfinite(points_xy).all(axis=1)  # a point with no position yet is nowhere
    points_xy, hidden = points_xy[known], ~np.asarray(visible, bool)[known]
    if radius_px <= 0 or len(points_xy) == 0 or len(corners_xy) == 0:
        return np.ones(len(corners_xy), bool)
    distance, nearest = cKDTree(points_xy).query(corners_xy, distance_upper_bound=radius_px)
    near = np.isfinite(distance)  # no point within the radius: index N, distance inf
    return ~(near & np.append(hidden, False)[nearest])


def predict_points(motion: GlobalMotion, pts_xy: np.ndarray, *, shape_hw: tuple[int, int],
                   local_sigma_px: float) -> np.ndarray:
    """Where ``pts_xy`` at ``t-1`` are expected at ``t``: ``G x`` plus the corners' local residual.

    Parameters
    ----------
    motion : GlobalMotion
    pts_xy : numpy.ndarray, shape (N, 2), pixels
    shape_hw : (int, int), keyword-only
    local_sigma_px : float, keyword-only
        0 = the global map alone.

    Returns
    -------
    numpy.ndarray, shape (N, 2), float32, pixels
    """
    moved = apply_motion(motion.matrix, pts_xy)
    if local_sigma_px <= 0 or not motion.reliable or motion.corners_xy is None:
        return moved
    field, _ = residual_field(motion.corners_xy, motion.residual_xy, np.asarray(pts_xy, np.float32),
                              shape_hw=shape_hw, sigma_px=local_sigma_px)
    return (moved + field).astype(np.float32)


def fit_query_map(query_xy: np.ndarray, positions_xy: np.ndarray, visible: np.ndarray,
                  config: GlobalMotionConfig, *, chained: np.ndarray | None = None,
                  shape_hw: tuple[int, int] | None = None) -> np.ndarray | None:
    """``C_t`` measured: the map from the query frame to frame ``t`` fitted to the visible points.

    ``x_p ~ C q_p`` over the visible points ``p`` (RANSAC, ``config.model``,
    ``config.ransac_px``); None where fewer than ``min_inliers`` points, or a
    share below ``min_inlier_fraction`` of the visible ones, agree, and where
    the fit departs from ``chained`` (``G_t C_{t-1}``) by more than one frame's
    allowed change (``warp_distortion(C chained^-1) > max_scale_change - 1``:
    points nearly on a line give a degenerate homography).

    Parameters
    ----------
    query_xy : numpy.ndarray, shape (N, 2), float32, pixels
        Query positions (frame 0).
    positions_xy : numpy.ndarray, shape (N, 2), float32, pixels
        Positions at ``t``.
    visible : numpy.ndarray, shape (N,), bool
    config : GlobalMotionConfig
    chained : numpy.ndarray, shape (3, 3), keyword-only, optional
        The chained estimate to compare with (with ``shape_hw``).
    shape_hw : (int, int), keyword-only, optional
        Frame size, pixels (where the comparison is made: the image centre).

    Returns
    -------
    numpy.ndarray, shape (3, 3), float64, or None
    """
    visible = np.asarray(visible, bool)
    n = int(visible.sum())
    if config.model == "none" or n < config.min_inliers:
        return None
    src = np.asarray(query_xy, np.float32)[visible]
    dst = np.asarray(positions_xy, np.float32)[visible]
    matrix, inliers = _robust_fit(src, dst, config.model, config.ransac_px)
    if matrix is None or inliers < config.min_inliers or inliers < config.min_inlier_fraction * n:
        return None
    if chained is not None and shape_hw is not None and (
            warp_distortion(matrix @ np.linalg.inv(chained), shape_hw) > config.max_scale_change - 1.0):
        return None
    return matrix


def apply_motion(matrix: np.ndarray, pts_xy: np.ndarray) -> np.ndarray:
    """``x' ~ M x`` for points, float32 ``(N, 2)`` pixels.

    Parameters
    ----------
    matrix : numpy.ndarray, shape (3, 3)
    pts_xy : numpy.ndarray, shape (N, 2), pixels
    """
    pts = np.asarray(pts_xy, np.float64).reshape(-1, 2)
    h = pts @ matrix[:2, :2].T + matrix[:2, 2]
    w = pts @ matrix[2, :2] + matrix[2, 2]
    return (h / w[:, None]).astype(np.float32)


def anchored_estimate(query_xy: np.ndarray, positions_xy: np.ndarray, visible: np.ndarray, at: np.ndarray, *,
                      measured_map: np.ndarray, target_map: np.ndarray | None = None, shape_hw: tuple[int, int],
                      sigma_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Where the visible neighbourhood puts the points ``at``: ``C' q_p + field(q_p)``.

    ``field`` is the Gaussian-weighted mean, around ``q_p`` in the query frame, of the
    visible points' departures ``x_j - C q_j`` from the global map ``C`` of the frame
    they were measured in (:func:`~amfst_cv.tracking.propagation.residual_field`);
    ``C'`` is the map of the frame estimated (``C`` itself by default). Nothing of the
    point's own past enters, so the estimate does not drift while the point is hidden.

    Parameters
    ----------
    query_xy : numpy.ndarray, shape (N, 2), float32, pixels
        Query positions (frame 0).
    positions_xy : numpy.ndarray, shape (N, 2), float32, pixels
        Positions in the measured frame.
    visible : numpy.ndarray, shape (N,), bool
        Which positions are measurements.
    at : numpy.ndarray, shape (K,), int
        The points to estimate.
    measured_map, target_map : numpy.ndarray, shape (3, 3)
        ``C`` and ``C'``, query frame to the measured and the estimated frame.
    shape_hw : (int, int), keyword-only
    sigma_px : float, keyword-only
        Gaussian scale of the neighbourhood, pixels.

    Returns
    -------
    estimate_xy : numpy.ndarray, shape (K, 2), float32, pixels
    support : numpy.ndarray, shape (K,), float32
        Gaussian weight of the visible points near each (about how many lie within ``sigma_px``).
    """
    base = apply_motion(measured_map, query_xy)
    field, support = residual_field(query_xy[visible], positions_xy[visible] - base[visible], query_xy[at],
                                    shape_hw=shape_hw, sigma_px=sigma_px)
    target = base if target_map is None else apply_motion(target_map, query_xy)
    return target[at] + field, support


def _jacobian(matrix: np.ndarray, at_xy: np.ndarray) -> np.ndarray:
    """2x2 Jacobian of the homography ``matrix`` at the point ``at_xy``."""
    x = np.append(np.asarray(at_xy, np.float64), 1.0)
    num = matrix[:2] @ x
    den = matrix[2] @ x
    return (matrix[:2, :2] * den - np.outer(num, matrix[2, :2])) / den ** 2


def perspective_bend_px(matrix: np.ndarray, centre_xy: np.ndarray) -> float:
    """How far a homography bends away from its affine part over the image, pixels.

    ``max_c || H(c) - (H(o) + J_H(o) (c - o)) ||`` over the four image corners
    ``c``, with ``o`` the image centre and ``J_H`` the Jacobian: ``H`` against
    its first-order (affine) expansion at the centre; 0 for an affine map.
    Between two frames of a moving camera the projective part is small; a
    fit that bends by tens of pixels has joined two motions.

    Parameters
    ----------
    matrix : numpy.ndarray, shape (3, 3)
    centre_xy : numpy.ndarray, shape (2,), pixels
        The image centre; the image spans ``[0, 2 centre]``.

    Returns
    -------
    float
    """
    centre = np.asarray(centre_xy, np.float64).reshape(2)
    corners = np.array([[0.0, 0.0], [2 * centre[0], 0.0], [0.0, 2 * centre[1]], 2 * centre])
    exact = apply_motion(matrix, corners).astype(np.float64)
    linear = apply_motion(matrix, centre[None]).astype(np.float64) + (corners - centre) @ _jacobian(matrix, centre).T
    return float(np.linalg.norm(exact - linear, axis=1).max())


def warp_distortion(matrix: np.ndarray, shape_hw: tuple[int, int]) -> float:
    """``|| J(c) - I ||_2``: how far ``matrix`` is from a translation at the image centre ``c``.

    Parameters
    ----------
    matrix : numpy.ndarray, shape (3, 3)
    shape_hw : (int, int)

    Returns
    -------
    float
        0 for a pure translation; about ``|s - 1|`` for a zoom by ``s`` and
        ``|theta|`` (radians) for a small roll.
    """
    centre = np.array([shape_hw[1] / 2.0, shape_hw[0] / 2.0])
    return float(np.linalg.norm(_jacobian(matrix, centre) - np.eye(2), 2))
