"""Prompt points for the instrument from stereo depth (SPEC 4.6, the paper's figure 2).

Instruments are nearer to the endoscope than the tissue they pass over. On
frame 0 the pixels nearer than a depth threshold ``Z_max`` form the
instrument candidate ``N = {p : Z(p) < Z_max}`` (after a morphological
closing that fills invalid-depth holes, an opening against speckle, and
removal of components smaller than ``min_component_px``).

Threshold
---------
* explicit: ``PromptConfig.depth_max_mm`` (``amfst prompts --depth-max-mm``);
* automatic (``depth_max_mm=None``): Otsu's threshold (Otsu 1979) of the
  histogram of the valid depths (clipped to their ``clip_percentile`` range),
  i.e. the ``Z_max`` that maximises the between-class variance
  ``w_near w_far (mu_near - mu_far)^2`` (the middle of the maximising range
  when empty bins between the classes make it a plateau). Otsu always splits, even when the
  view holds no instrument (a slanted tissue surface has a broad, single-mode
  histogram), so the split is accepted only if the classes are apart,
  ``mu_near <= (1 - min_depth_gap_ratio) * mu_far``, the near class is the
  minority (at most ``max_near_fraction`` of the valid pixels), *and* the threshold sits
  in a valley: the histogram there (smoothed over ``valley_smooth_bins``) is
  at most ``max_valley_ratio`` times the lower of the two classes' peaks.
  Otherwise there is no near object and no positive prompt (measured: the
  SurgT sample's frame 0, tissue from 40 to 155 mm with no instrument, has no
  valley and gives no prompts).

Prompt points
-------------
The positive prompts are the ``n_positive`` K-medoids centres of the near
pixels, computed with FasterPAM (Schubert & Rousseeuw, Information Systems
2021; package ``kmedoids``) on Euclidean pixel distances. A medoid is an
actual near pixel (unlike a k-means centroid, which can fall between two
shafts, off the instrument). At most ``max_kmedoids_points`` pixels, drawn
with a seeded generator, enter the O(n^2) dissimilarity matrix. Optional
negative prompts are medoids of the far pixels (deeper than
``Z_max * (1 + negative_margin_ratio)`` and at least
``negative_min_distance_px`` from the near mask).
"""
from __future__ import annotations

import dataclasses
import logging

import cv2 as cv
import numpy as np

from ..config import Config, check_positive, check_range

__all__ = ["PromptConfig", "Prompts", "depth_prompts", "otsu_depth_threshold", "kmedoids_centres", "draw_prompts",
           "mask_prompts"]

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, kw_only=True)
class PromptConfig(Config):
    """Parameters of :func:`depth_prompts`.

    Attributes
    ----------
    depth_max_mm : float or None
        Explicit near threshold, millimetres; None = automatic (Otsu).
    n_positive : int
        Positive prompt points (K-medoids centres of the near pixels).
    n_negative : int
        Negative prompt points on far tissue (0 = none).
    min_depth_gap_ratio : float
        Automatic threshold only: accept the Otsu split when the near class
        mean is at least this fraction nearer than the far class mean.
    max_near_fraction : float
        Automatic threshold only: ... and when the near class holds at most
        this share of the valid pixels (an instrument is the minority; a split
        of the tissue surface is not).
    clip_percentile : float
        Automatic threshold only: histogram range is the
        ``[p, 100 - p]`` percentiles of the valid depths (outliers out).
    histogram_bins : int
        Automatic threshold only: bins of the depth histogram.
    max_valley_ratio : float
        Automatic threshold only: the smoothed histogram at the threshold may
        be at most this share of the lower class peak (1 = no valley needed).
    valley_smooth_bins : int
        Automatic threshold only: width of the box filter for the valley test, bins.
    close_radius_px : int
        Radius of the closing that fills small invalid-depth holes in the near mask, pixels.
    open_radius_px : int
        Radius of the opening (after the closing) that removes speckles from the near mask, pixels.
    min_component_px : int
        Near components smaller than this are dropped, pixels.
    negative_margin_ratio : float
        Far pixels for negative prompts lie beyond ``Z_max * (1 + ratio)``.
    negative_min_distance_px : int
        ... and at least this far from the near mask, pixels (stereo matching
        blurs depth edges, so far-looking pixels hug the instrument).
    max_kmedoids_points : int
        Pixels subsampled for K-medoids (the dissimilarity matrix is n x n).
    seed : int
        Seed of the subsampling and of FasterPAM.
    """

    depth_max_mm: float | None = None
    n_positive: int = 3
    n_negative: int = 2
    min_depth_gap_ratio: float = 0.25
    max_near_fraction: float = 0.3
    clip_percentile: float = 1.0
    histogram_bins: int = 256
    max_valley_ratio: float = 0.5
    valley_smooth_bins: int = 9
    close_radius_px: int = 2
    open_radius_px: int = 2
    min_component_px: int = 100
    negative_margin_ratio: float = 0.1
    negative_min_distance_px: int = 20
    max_kmedoids_points: int = 800
    seed: int = 0

    def __post_init__(self) -> None:
        owner = type(self).__name__
        if self.depth_max_mm is not None:
            check_positive(owner, "depth_max_mm", self.depth_max_mm)
        for name, low in (("n_positive", 1), ("n_negative", 0), ("histogram_bins", 8), ("close_radius_px", 0), ("open_radius_px", 0),
                          ("min_component_px", 0), ("max_kmedoids_points", 10), ("seed", 0),
                          ("negative_min_distance_px", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{owner}.{name} must be an int >= {low}, got {value!r}")
        check_range(owner, "min_depth_gap_ratio", self.min_depth_gap_ratio, 0.0, 0.99)
        check_range(owner, "max_near_fraction", self.max_near_fraction, 0.0, 1.0)
        check_range(owner, "max_valley_ratio", self.max_valley_ratio, 0.0, 1.0)
        if isinstance(self.valley_smooth_bins, bool) or not isinstance(self.valley_smooth_bins, int) \
                or self.valley_smooth_bins < 1:
            raise ValueError(f"{owner}.valley_smooth_bins must be an int >= 1, got {self.valley_smooth_bins!r}")
        check_range(owner, "clip_percentile", self.clip_percentile, 0.0, 25.0)
        check_positive(owner, "negative_margin_ratio", self.negative_margin_ratio, allow_zero=True)


@dataclasses.dataclass(frozen=True)
class Prompts:
    """Prompt points and the images they came from.

    Attributes
    ----------
    positive_xy : numpy.ndarray, shape (P, 2), float32, pixels
        Instrument prompt points (P = 0 when nothing is near).
    negative_xy : numpy.ndarray, shape (Q, 2), float32, pixels
        Background (far tissue) prompt points.
    threshold_mm : float
        Near threshold used, millimetres (NaN when none could be found).
    near_mask : numpy.ndarray, shape (H, W), bool
        Pixels nearer than the threshold after cleanup.
    depth_mm : numpy.ndarray, shape (H, W), float32, millimetres, or None
        Depth map the prompts came from (NaN invalid).
    automatic : bool
        Whether the threshold came from the histogram.
    """

    positive_xy: np.ndarray
    negative_xy: np.ndarray
    threshold_mm: float
    near_mask: np.ndarray
    depth_mm: np.ndarray | None = None
    automatic: bool = False

    @property
    def empty(self) -> bool:
        """True when there is no positive prompt."""
        return self.positive_xy.shape[0] == 0

    def points_and_labels(self) -> tuple[np.ndarray, np.ndarray]:
        """All prompts with SAM-style labels.

        Returns
        -------
        points_xy : numpy.ndarray, shape (P + Q, 2), float32, pixels
        labels : numpy.ndarray, shape (P + Q,), int64 (1 = instrument, 0 = background)
        """
        pts = np.concatenate([self.positive_xy, self.negative_xy]).astype(np.float32).reshape(-1, 2)
        labels = np.concatenate([np.ones(len(self.positive_xy), np.int64), np.zeros(len(self.negative_xy), np.int64)])
        return pts, labels


def otsu_depth_threshold(depth_mm: np.ndarray, *, bins: int = 256, clip_percentile: float = 1.0,
                         min_depth_gap_ratio: float = 0.25, max_valley_ratio: float = 0.5,
                         valley_smooth_bins: int = 9, max_near_fraction: float = 0.3) -> float:
    """Otsu's threshold of the valid depths, or NaN when the classes are not apart.

    Parameters
    ----------
    depth_mm : numpy.ndarray, shape (H, W), float, millimetres (NaN invalid)
    bins, clip_percentile, min_depth_gap_ratio, max_valley_ratio, valley_smooth_bins, max_near_fraction
        See :class:`PromptConfig`.

    Returns
    -------
    float
        Threshold in millimetres; NaN if fewer than two valid depths, the
        near class mean is not ``min_depth_gap_ratio`` nearer than the far one,
        the near class holds more than ``max_near_fraction`` of the valid
        depths, or the threshold is not in a histogram valley.
    """
    valid = depth_mm[np.isfinite(depth_mm)].astype(np.float64)
    if valid.size < 2:
        return float("nan")
    lo, hi = np.percentile(valid, [clip_percentile, 100.0 - clip_percentile])
    if not hi > lo:
        return float("nan")
    hist, edges = np.histogram(np.clip(valid, lo, hi), bins=bins, range=(lo, hi))
    centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist).astype(np.float64)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * centres)
    mu0 = np.divide(m0, w0, out=np.zeros_like(m0), where=w0 > 0)
    mu1 = np.divide(m0[-1] - m0, w1, out=np.zeros_like(m0), where=w1 > 0)
    between = w0 * w1 * (mu0 - mu1) ** 2
    between = between[:-1]  # the split after the last bin is empty
    k = int(np.argmax(between))  # split after bin k
    # empty bins between well separated classes give a plateau of equal variance; take its middle, not its
    # first bin (which would sit on the near class's tail)
    plateau = between >= between[k] * (1.0 - 1e-9)
    lo = k
    while lo > 0 and plateau[lo - 1]:
        lo -= 1
    hi = k
    while hi + 1 < plateau.size and plateau[hi + 1]:
        hi += 1
    k = (lo + hi) // 2
    if mu0[k] > (1.0 - min_depth_gap_ratio) * mu1[k]:
        return float("nan")
    if w0[k] > max_near_fraction * w0[-1]:
        return float("nan")
    smooth = np.convolve(hist.astype(np.float64), np.ones(valley_smooth_bins) / valley_smooth_bins, mode="same")
    # the split lies between bins k and k + 1
    at_split = 0.5 * (smooth[k] + smooth[k + 1])
    lower_peak = min(smooth[:k + 1].max(), smooth[k + 1:].max())
    if at_split > max_valley_ratio * lower_peak:
        return float("nan")
    return float(edges[k + 1])


def kmedoids_centres(points_xy: np.ndarray, k: int, *, max_points: int = 800, seed: int = 0) -> np.ndarray:
    """K-medoids (FasterPAM) centres of a point set.

    Parameters
    ----------
    points_xy : numpy.ndarray, shape (M, 2), float, pixels
    k : int
        Number of centres (fewer if there are fewer distinct points).
    max_points : int, keyword-only
        Random subsample size (seeded) for the O(M^2) dissimilarity matrix.
    seed : int, keyword-only

    Returns
    -------
    numpy.ndarray, shape (min(k, M), 2), float32, pixels
        Medoids, sorted by y then x (a deterministic order).
    """
    import kmedoids  # a hard dependency (setup.cfg); imported here to keep import time low

    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] == 0 or k <= 0:
        return np.zeros((0, 2), np.float32)
    rng = np.random.default_rng(seed)
    if pts.shape[0] > max_points:
        pts = pts[rng.choice(pts.shape[0], max_points, replace=False)]
    pts = np.unique(pts, axis=0)
    k = min(k, pts.shape[0])
    if k == pts.shape[0]:
        centres = pts
    else:
        sq = (pts * pts).sum(1)
        # |a - b|^2 = |a|^2 + |b|^2 - 2 a.b, clipped at 0 against rounding; float32 halves the memory traffic
        diss = np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2.0 * (pts @ pts.T), 0.0)).astype(np.float32)
        result = kmedoids.fasterpam(diss, k, init="build", random_state=seed, n_cpu=1)
        centres = pts[np.asarray(result.medoids)]
    order = np.lexsort((centres[:, 0], centres[:, 1]))
    return centres[order].astype(np.float32)


def mask_prompts(mask: np.ndarray, k: int, *, max_points: int = 800, seed: int = 0) -> np.ndarray:
    """K-medoids centres of the pixels of a mask (re-prompting from the previous mask).

    Parameters
    ----------
    mask : numpy.ndarray, shape (H, W), bool
    k : int

    Returns
    -------
    numpy.ndarray, shape (<= k, 2), float32, pixels
    """
    ys, xs = np.nonzero(mask)
    return kmedoids_centres(np.stack([xs, ys], axis=1), k, max_points=max_points, seed=seed)


def depth_prompts(depth_mm: np.ndarray, *, config: PromptConfig | None = None,
                  valid_mask: np.ndarray | None = None) -> Prompts:
    """Near-pixel mask and K-medoids prompt points of a depth map.

    Parameters
    ----------
    depth_mm : numpy.ndarray, shape (H, W), float, millimetres
        Depth of frame 0 (left view), NaN where invalid.
    config : PromptConfig, keyword-only, optional
    valid_mask : numpy.ndarray, shape (H, W), bool, keyword-only, optional
        Pixels that may hold prompts (e.g. the field of view); default all.

    Returns
    -------
    Prompts
    """
    cfg = config or PromptConfig()
    if not isinstance(cfg, PromptConfig):
        raise TypeError(f"config must be a PromptConfig, got {type(cfg).__name__}")
    if not isinstance(depth_mm, np.ndarray) or depth_mm.ndim != 2 or depth_mm.dtype.kind != "f":
        raise ValueError(f"depth_mm must be a float (H, W) array, got {getattr(depth_mm, 'shape', type(depth_mm))}")
    depth = depth_mm.astype(np.float32, copy=False)
    finite = np.isfinite(depth)
    if valid_mask is not None:
        if valid_mask.shape != depth.shape:
            raise ValueError(f"valid_mask must have shape {depth.shape}, got {valid_mask.shape}")
        finite &= valid_mask.astype(bool)
    automatic = cfg.depth_max_mm is None
    if automatic:
        masked = np.where(finite, depth, np.nan)
        threshold = otsu_depth_threshold(masked, bins=cfg.histogram_bins, clip_percentile=cfg.clip_percentile,
                                         min_depth_gap_ratio=cfg.min_depth_gap_ratio,
                                         max_valley_ratio=cfg.max_valley_ratio,
                                         valley_smooth_bins=cfg.valley_smooth_bins,
                                         max_near_fraction=cfg.max_near_fraction)
    else:
        threshold = float(cfg.depth_max_mm)
    empty = np.zeros((0, 2), np.float32)
    if not np.isfinite(threshold):
        log.info("no near object: the depth histogram has no well separated near class")
        return Prompts(empty, empty, float("nan"), np.zeros(depth.shape, bool), depth, automatic)
    with np.errstate(invalid="ignore"):
        near = finite & (depth < threshold)
    near_u8 = near.astype(np.uint8)
    if cfg.close_radius_px > 0:
        r = cfg.close_radius_px
        near_u8 = cv.morphologyEx(near_u8, cv.MORPH_CLOSE, cv.getStructuringElement(cv.MORPH_ELLIPSE, (2 * r + 1,) * 2))
    if cfg.open_radius_px > 0:
        r = cfg.open_radius_px
        near_u8 = cv.morphologyEx(near_u8, cv.MORPH_OPEN, cv.getStructuringElement(cv.MORPH_ELLIPSE, (2 * r + 1,) * 2))
    if cfg.min_component_px > 0:
        n, labels, stats, _ = cv.connectedComponentsWithStats(near_u8, connectivity=8)
        keep = np.zeros(n, bool)
        keep[1:] = stats[1:, cv.CC_STAT_AREA] >= cfg.min_component_px
        near_u8 = keep[labels].astype(np.uint8)
    near = near_u8.astype(bool)
    positive = mask_prompts(near, cfg.n_positive, max_points=cfg.max_kmedoids_points, seed=cfg.seed)
    negative = empty
    if cfg.n_negative > 0 and positive.shape[0] > 0:
        with np.errstate(invalid="ignore"):
            far = finite & (depth > threshold * (1.0 + cfg.negative_margin_ratio))
        r = cfg.negative_min_distance_px
        if r > 0:
            far &= cv.dilate(near_u8, cv.getStructuringElement(cv.MORPH_ELLIPSE, (2 * r + 1,) * 2)) == 0
        negative = mask_prompts(far, cfg.n_negative, max_points=cfg.max_kmedoids_points, seed=cfg.seed + 1)
    return Prompts(positive, negative, threshold, near, depth, automatic)


def draw_prompts(frame_bgr: np.ndarray, prompts: Prompts, *, radius_px: int = 7,
                 mask_alpha: float = 0.35) -> np.ndarray:
    """The frame with the near-pixel mask tinted and the prompt points drawn (the paper's figure 2).

    Positive prompts are filled green discs with a white ring, negative prompts
    red crosses; the near mask is a translucent yellow overlay.

    Parameters
    ----------
    frame_bgr : numpy.ndarray, shape (H, W, 3), uint8
    prompts : Prompts
    radius_px : int, keyword-only
        Marker radius, pixels.
    mask_alpha : float, keyword-only
        Opacity of the near-mask tint.

    Returns
    -------
    numpy.ndarray, shape (H, W, 3), uint8 BGR (a copy)
    """
    if not isinstance(frame_bgr, np.ndarray) or frame_bgr.ndim != 3 or frame_bgr.dtype != np.uint8:
        raise ValueError("frame_bgr must be a uint8 (H, W, 3) array")
    if prompts.near_mask.shape != frame_bgr.shape[:2]:
        raise ValueError(f"prompts are for a {prompts.near_mask.shape} image, the frame is {frame_bgr.shape[:2]}")
    out = frame_bgr.copy()
    m = prompts.near_mask
    if m.any():
        tint = np.array((0, 230, 255), np.float32)
        out[m] = np.clip((1.0 - mask_alpha) * out[m] + mask_alpha * tint + 0.5, 0, 255).astype(np.uint8)
    for x, y in np.rint(prompts.positive_xy).astype(int):
        cv.circle(out, (int(x), int(y)), radius_px + 2, (255, 255, 255), -1, cv.LINE_AA)
        cv.circle(out, (int(x), int(y)), radius_px, (0, 200, 0), -1, cv.LINE_AA)
    for x, y in np.rint(prompts.negative_xy).astype(int):
        cv.drawMarker(out, (int(x), int(y)), (0, 0, 255), cv.MARKER_TILTED_CROSS, 2 * radius_px + 4, 3, cv.LINE_AA)
    return out
