"""STIR's 2D end-point metrics (SPEC 7.2; Schmidt et al. 2023, STIRMetrics).

STIR annotates a clip with infrared tattoo segmentations at its first and its
last frame only. The start points ``a_j`` (centres of the start segmentation's
blobs) are the queries; a tracker predicts end points ``p_i``; the truth is the
set of end centres ``b_j``. The two sets have **no correspondence** (blobs can
merge, split or leave the view), so every metric is a nearest-neighbour one.

Nearest-neighbour end-point error
---------------------------------
For each predicted end point,

.. math:: d_i = \\min_j \\lVert p_i - b_j \\rVert_2 ,

the clip's mean end-point error is :math:`\\mathrm{MEE} = \\frac1N \\sum_i d_i`,
and the dataset MEE is the mean of the clip MEEs (each clip weighs the same).

Accuracy at thresholds
----------------------
:math:`\\mathrm{acc}_\\tau = \\#\\{i : d_i \\le \\tau\\} / N` with an
**inclusive** ``<=`` (STIR's convention; TAP-Vid's own metric uses ``<``), for
:math:`\\tau \\in \\{4, 8, 16, 32, 64\\}` px. Over a dataset the counts are
*pooled*: all clips' ``d_i`` are put together before counting, so a clip with
more points weighs more. :math:`\\delta_{avg}` is the mean of the five
accuracies.

Mean chamfer distance
---------------------
The symmetric, directional-sum chamfer distance between predicted and true
end sets,

.. math:: \\mathrm{MCD} = \\frac1{|B|} \\sum_{b} \\min_{a} \\lVert a - b \\rVert
                 + \\frac1{|A|} \\sum_{a} \\min_{b} \\lVert a - b \\rVert ,

penalises both predictions far from any truth and truths far from any
prediction (a tracker that collapses all points onto one blob has a small MEE
but a large MCD). The dataset MCD is the mean over clips.

Zero-motion control
-------------------
Using the start points themselves as the prediction measures how much the
tissue moved; a tracker must beat it to be useful (STIR reports 102.3 px
nearest-neighbour EPE for zero motion over 487 clips).

All functions are pure: arrays in, numbers out. Accuracies are in percent,
as in the paper's tables; the thresholded counting itself is
:func:`amfst_cv.evaluation.track_metrics.accuracy_at` (shared with the
ground-truth-track metrics, so both use the same inclusive rule).
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from .._validate import as_points_xy
from ..config import Config, check_positive
from .track_metrics import STIR_THRESHOLDS_PX, accuracy_at, delta_avg

__all__ = [
    "STIRMetricsConfig",
    "STIRClipScore",
    "STIRSummary",
    "pairwise_distances_px",
    "nearest_neighbour_distances_px",
    "chamfer_distance_px",
    "score_stir_clip",
    "zero_motion_control",
    "summarise_stir",
]


@dataclasses.dataclass(frozen=True, kw_only=True)
class STIRMetricsConfig(Config):
    """Thresholds of STIR's accuracy metric.

    Attributes
    ----------
    thresholds_px : tuple of float
        Accuracy thresholds in pixels, increasing; ``d <= tau`` counts as correct.
    """

    thresholds_px: tuple[float, ...] = tuple(float(v) for v in STIR_THRESHOLDS_PX)

    def __post_init__(self) -> None:
        owner = type(self).__name__
        values = tuple(self.thresholds_px)
        if not values:
            raise ValueError(f"{owner}.thresholds_px must not be empty")
        for value in values:
            check_positive(owner, "thresholds_px", value)
        if any(b <= a for a, b in zip(values, values[1:])):
            raise ValueError(f"{owner}.thresholds_px must be strictly increasing, got {values!r}")
        object.__setattr__(self, "thresholds_px", tuple(float(v) for v in values))


def _as_set_xy(points_xy, name: str) -> np.ndarray:
    """Validate a point set with :func:`amfst_cv._validate.as_points_xy`; returns float64 ``(N, 2)``.

    The validated float32 copy is not used: distances are computed from the caller's values in float64.
    """
    as_points_xy(points_xy, name)  # raises on a bad shape, an empty set or non-finite values
    return np.asarray(points_xy, np.float64)



def pairwise_distances_px(a_xy, b_xy) -> np.ndarray:
    """Euclidean distances between every point of two sets.

    Parameters
    ----------
    a_xy : array_like, shape (N, 2), pixels
    b_xy : array_like, shape (M, 2), pixels

    Returns
    -------
    numpy.ndarray, shape (N, M), float64, pixels
    """
    a = _as_set_xy(a_xy, "a_xy")
    b = _as_set_xy(b_xy, "b_xy")
    diff = a[:, None, :] - b[None, :, :]
    return np.sqrt(np.einsum("nmk,nmk->nm", diff, diff))


def nearest_neighbour_distances_px(pred_xy, gt_xy) -> np.ndarray:
    """``d_i = min_j ||pred_i - gt_j||``: distance of each prediction to the nearest truth.

    Parameters
    ----------
    pred_xy : array_like, shape (N, 2), pixels
        Predicted end points.
    gt_xy : array_like, shape (M, 2), pixels
        True end points (any count M >= 1; no correspondence with ``pred_xy``).

    Returns
    -------
    numpy.ndarray, shape (N,), float64, pixels
    """
    pred = _as_set_xy(pred_xy, "pred_xy")
    gt = _as_set_xy(gt_xy, "gt_xy")
    return pairwise_distances_px(pred, gt).min(axis=1)


def chamfer_distance_px(a_xy, b_xy) -> float:
    """Symmetric chamfer distance ``mean_b min_a ||a-b|| + mean_a min_b ||a-b||``.

    Parameters
    ----------
    a_xy : array_like, shape (N, 2), pixels
    b_xy : array_like, shape (M, 2), pixels

    Returns
    -------
    float, pixels
    """
    d = pairwise_distances_px(a_xy, b_xy)
    return float(d.min(axis=0).mean() + d.min(axis=1).mean())


@dataclasses.dataclass(frozen=True)
class STIRClipScore:
    """STIR metrics of one clip.

    Attributes
    ----------
    distances_px : numpy.ndarray, shape (N,), float64, pixels
        Nearest-neighbour error of each predicted end point.
    mee_px : float
        Mean of ``distances_px``.
    mcd_px : float
        Chamfer distance between predicted and true end sets.
    n_pred, n_gt : int
        Sizes of the two sets.
    """

    distances_px: np.ndarray
    mee_px: float
    mcd_px: float
    n_pred: int
    n_gt: int

    def to_dict(self) -> dict:
        """JSON-serialisable form (distances as a list)."""
        return {"mee_px": self.mee_px, "mcd_px": self.mcd_px, "n_pred": self.n_pred, "n_gt": self.n_gt,
                "distances_px": [float(v) for v in self.distances_px]}

    @classmethod
    def from_dict(cls, values: dict) -> "STIRClipScore":
        """Inverse of :meth:`to_dict`."""
        return cls(distances_px=np.asarray(values["distances_px"], dtype=np.float64),
                   mee_px=float(values["mee_px"]), mcd_px=float(values["mcd_px"]),
                   n_pred=int(values["n_pred"]), n_gt=int(values["n_gt"]))


def score_stir_clip(pred_end_xy, gt_end_xy) -> STIRClipScore:
    """STIR metrics of one clip: nearest-neighbour errors, MEE and MCD.

    Parameters
    ----------
    pred_end_xy : array_like, shape (N, 2), pixels
        Tracked positions of the start points at the clip's last frame.
    gt_end_xy : array_like, shape (M, 2), pixels
        Centres of the end segmentation's blobs.

    Returns
    -------
    STIRClipScore
    """
    pred = _as_set_xy(pred_end_xy, "pred_end_xy")
    gt = _as_set_xy(gt_end_xy, "gt_end_xy")
    d = pairwise_distances_px(pred, gt)
    nn = d.min(axis=1)
    mcd = float(d.min(axis=0).mean() + nn.mean())
    return STIRClipScore(distances_px=nn, mee_px=float(nn.mean()), mcd_px=mcd,
                         n_pred=int(pred.shape[0]), n_gt=int(gt.shape[0]))


def zero_motion_control(gt_start_xy, gt_end_xy) -> STIRClipScore:
    """The zero-motion control: the start points taken as the predicted end points.

    Parameters
    ----------
    gt_start_xy : array_like, shape (N, 2), pixels
    gt_end_xy : array_like, shape (M, 2), pixels

    Returns
    -------
    STIRClipScore
    """
    return score_stir_clip(gt_start_xy, gt_end_xy)


@dataclasses.dataclass(frozen=True)
class STIRSummary:
    """STIR metrics over a set of clips.

    Attributes
    ----------
    n_clips : int
    n_points : int
        Predicted points over all clips (the pooled accuracy's denominator).
    mee_px : float
        Mean over clips of the clip MEE.
    mcd_px : float
        Mean over clips of the clip MCD.
    thresholds_px : tuple of float
    accuracy : tuple of float
        Pooled ``acc_tau`` per threshold, percent.
    delta_avg : float
        Mean of ``accuracy``, percent.
    """

    n_clips: int
    n_points: int
    mee_px: float
    mcd_px: float
    thresholds_px: tuple[float, ...]
    accuracy: tuple[float, ...]
    delta_avg: float

    def to_dict(self) -> dict:
        """JSON-serialisable form."""
        return dataclasses.asdict(self)


def summarise_stir(scores: Sequence[STIRClipScore], *, config: STIRMetricsConfig | None = None) -> STIRSummary:
    """Dataset figures: MEE and MCD averaged over clips, accuracy pooled over points.

    Parameters
    ----------
    scores : sequence of STIRClipScore
        One per clip (at least one).
    config : STIRMetricsConfig, optional
        The thresholds (default: 4, 8, 16, 32, 64 px).

    Returns
    -------
    STIRSummary
    """
    config = config or STIRMetricsConfig()
    scores = list(scores)
    if not scores:
        raise ValueError("scores is empty: summarise at least one clip")
    for i, score in enumerate(scores):
        if not isinstance(score, STIRClipScore):
            raise TypeError(f"scores[{i}] must be a STIRClipScore, got {type(score).__name__}")
    pooled = np.concatenate([s.distances_px for s in scores])
    acc = np.array(list(accuracy_at(pooled, config.thresholds_px).values()))
    return STIRSummary(
        n_clips=len(scores),
        n_points=int(pooled.size),
        mee_px=float(np.mean([s.mee_px for s in scores])),
        mcd_px=float(np.mean([s.mcd_px for s in scores])),
        thresholds_px=config.thresholds_px,
        accuracy=tuple(float(v) for v in acc),
        delta_avg=delta_avg(pooled, config.thresholds_px),
    )
