"""Metrics against ground-truth tracks (synthetic data; SPEC 7.2, second bullet).

With dense truth ``g_t(p)`` and predictions ``x_t(p)``, the endpoint error of
point ``p`` at frame ``t`` is ``e_t(p) = ||x_t(p) - g_t(p)||``. Reported:

* **MEE** at the end: mean of ``e_T(p)`` over points visible in the last frame
  (the STIR protocol scores end points only);
* **accuracy** ``acc_d = #(e <= d) / N`` for ``d`` in 4, 8, 16, 32, 64 px
  (inclusive, as STIR), and ``delta_avg`` = their mean, in percent;
* the same restricted to points **occluded at least once** in the truth, and
  their ``<delta^64`` (share within 64 px at the end): how many points came
  back instead of being lost;
* **mean EPE** over every frame where the truth is visible;
* **occlusion accuracy**: share of (frame, point) pairs after the query frame
  whose predicted visibility equals the truth;
* TAP-Vid **average Jaccard** (Doersch et al., NeurIPS 2022): coordinates
  scaled to 256 x 256; for ``d`` in 1, 2, 4, 8, 16 px (strict ``<``),
  ``TP`` = truth visible, predicted visible, within ``d``; ``FP`` = predicted
  visible and (truth occluded or not within ``d``); ``FN`` = truth visible and
  (predicted occluded or not within ``d``); ``J_d = TP / (TP + FP + FN)``;
  ``AJ`` = mean over ``d``; query mode ``first``: frames after the query frame.
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

__all__ = ["STIR_THRESHOLDS_PX", "TAPVID_THRESHOLDS_PX", "endpoint_errors", "accuracy_at", "delta_avg",
           "once_occluded", "occlusion_accuracy", "average_jaccard", "TrackMetrics", "track_metrics",
           "false_hidden_pct", "tapvid_metrics"]

STIR_THRESHOLDS_PX: tuple[int, ...] = (4, 8, 16, 32, 64)
TAPVID_THRESHOLDS_PX: tuple[int, ...] = (1, 2, 4, 8, 16)
TAPVID_SIZE_PX = 256


def endpoint_errors(pred_xy: np.ndarray, gt_xy: np.ndarray) -> np.ndarray:
    """Per-point endpoint errors ``||pred - gt||``.

    Parameters
    ----------
    pred_xy, gt_xy : numpy.ndarray, shape (..., 2), float, pixels

    Returns
    -------
    numpy.ndarray, shape (...), float64, pixels
    """
    pred = np.asarray(pred_xy, np.float64)
    gt = np.asarray(gt_xy, np.float64)
    if pred.shape != gt.shape or pred.shape[-1] != 2:
        raise ValueError(f"pred_xy {pred.shape} and gt_xy {gt.shape} must have the same shape (..., 2)")
    return np.linalg.norm(pred - gt, axis=-1)


def accuracy_at(errors_px: np.ndarray, thresholds_px: Sequence[float] = STIR_THRESHOLDS_PX) -> dict[float, float]:
    """Share of errors ``<= d`` (inclusive) for each threshold, in percent.

    Parameters
    ----------
    errors_px : numpy.ndarray, shape (M,), pixels
    thresholds_px : sequence of float

    Returns
    -------
    dict
        ``{d: percent}``; NaN for every ``d`` when ``errors_px`` is empty.
    """
    e = np.asarray(errors_px, np.float64).reshape(-1)
    if e.size == 0:
        return {d: float("nan") for d in thresholds_px}
    return {d: float(np.mean(e <= d) * 100.0) for d in thresholds_px}


def delta_avg(errors_px: np.ndarray, thresholds_px: Sequence[float] = STIR_THRESHOLDS_PX) -> float:
    """Mean of :func:`accuracy_at` over the thresholds (percent)."""
    acc = accuracy_at(errors_px, thresholds_px)
    return float(np.mean(list(acc.values())))


def once_occluded(gt_occluded: np.ndarray) -> np.ndarray:
    """Points occluded in at least one frame of the truth, shape (N,), bool."""
    return np.asarray(gt_occluded, bool).any(axis=0)


def occlusion_accuracy(pred_visible: np.ndarray, gt_occluded: np.ndarray, *, query_frame: int = 0) -> float:
    """Share of (frame, point) pairs after ``query_frame`` with predicted visibility == truth (percent)."""
    pv = np.asarray(pred_visible, bool)[query_frame + 1:]
    go = np.asarray(gt_occluded, bool)[query_frame + 1:]
    if pv.size == 0:
        return float("nan")
    return float(np.mean(pv == ~go) * 100.0)


def average_jaccard(pred_xy: np.ndarray, pred_visible: np.ndarray, gt_xy: np.ndarray, gt_occluded: np.ndarray,
                    image_size_hw: tuple[int, int], *, query_frame: int = 0,
                    thresholds_px: Sequence[float] = TAPVID_THRESHOLDS_PX) -> float:
    """TAP-Vid average Jaccard (percent), query mode ``first``.

    Parameters
    ----------
    pred_xy, gt_xy : numpy.ndarray, shape (T, N, 2), pixels of the image
    pred_visible : numpy.ndarray, shape (T, N), bool
    gt_occluded : numpy.ndarray, shape (T, N), bool
    image_size_hw : (int, int)
        Image height and width; coordinates are scaled to 256 x 256.
    query_frame : int, keyword-only
        Frames ``<= query_frame`` are not evaluated.
    """
    h, w = image_size_hw
    scale = np.array([TAPVID_SIZE_PX / w, TAPVID_SIZE_PX / h])
    sl = slice(query_frame + 1, None)
    err = np.linalg.norm((np.asarray(pred_xy, np.float64)[sl] - np.asarray(gt_xy, np.float64)[sl]) * scale, axis=-1)
    pv = np.asarray(pred_visible, bool)[sl]
    gv = ~np.asarray(gt_occluded, bool)[sl]
    if err.size == 0:
        return float("nan")
    jaccards = []
    for d in thresholds_px:
        within = err < d
        tp = np.sum(gv & pv & within)
        fp = np.sum(pv & ~(gv & within))
        fn = np.sum(gv & ~(pv & within))
        denom = tp + fp + fn
        jaccards.append(tp / denom if denom else np.nan)
    return float(np.nanmean(jaccards) * 100.0)


@dataclasses.dataclass(frozen=True)
class TrackMetrics:
    """Ground-truth-track metrics of one clip (see the module docstring).

    Attributes
    ----------
    end_mee_px, end_delta_avg : float
        End-frame MEE (pixels) and delta_avg (percent) over points visible at the end.
    end_accuracy : dict
        ``{d: percent}`` for d in 4..64 px.
    mean_epe_px : float
        Mean error over all frames where the truth is visible.
    occluded_end_mee_px, occluded_end_delta_avg, occluded_within_64 : float
        The same for points occluded at least once (NaN when there are none).
    occlusion_accuracy, average_jaccard : float
        Percent.
    false_hidden_pct : float
        Share of the (frame, point) pairs after the query frame whose truth is
        visible but which the tracker marks hidden, percent: over-flagging.
    n_points, n_end_visible, n_once_occluded : int
    """

    end_mee_px: float
    end_delta_avg: float
    end_accuracy: dict
    mean_epe_px: float
    occluded_end_mee_px: float
    occluded_end_delta_avg: float
    occluded_within_64: float
    occlusion_accuracy: float
    average_jaccard: float
    false_hidden_pct: float
    n_points: int
    n_end_visible: int
    n_once_occluded: int

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["end_accuracy"] = {str(k): v for k, v in self.end_accuracy.items()}
        return out


def tapvid_metrics(pred_xy: np.ndarray, pred_visible: np.ndarray, gt_xy: np.ndarray, gt_occluded: np.ndarray,
                   image_size_hw: tuple[int, int], *, query_frames, query_mode: str = "first",
                   thresholds_px: Sequence[float] = TAPVID_THRESHOLDS_PX) -> dict[str, float]:
    """TAP-Vid's three headline metrics of one video, as fractions (as tapnet reports them).

    Coordinates are scaled to 256 x 256. The evaluated (frame, point) pairs are
    the frames after each point's query frame (``first``) or every frame but it
    (``strided``). With ``d_t(p)`` the scaled distance and ``v`` the truth's
    visibility:

    * ``occlusion_accuracy``: share of evaluated pairs whose predicted
      visibility equals the truth's;
    * ``average_pts_within_thresh`` (``<delta^x_avg>``): for each threshold
      ``x`` in 1, 2, 4, 8, 16, the share of evaluated, truly visible pairs with
      ``d < x`` (predicted visibility ignored), averaged over the thresholds;
    * ``average_jaccard``: for each ``x``, ``TP / (TP + FP + FN)`` with TP =
      predicted visible, truly visible and ``d < x``, averaged.

    Parameters
    ----------
    pred_xy, gt_xy : numpy.ndarray, shape (T, N, 2), pixels of the image
    pred_visible : numpy.ndarray, shape (T, N), bool
    gt_occluded : numpy.ndarray, shape (T, N), bool
    image_size_hw : (int, int)
    query_frames : int or array_like, shape (N,), int, keyword-only
        Each point's query frame.
    query_mode : {"first", "strided"}, keyword-only
    thresholds_px : sequence of float, keyword-only
        At 256 x 256.

    Returns
    -------
    dict
        ``average_jaccard``, ``occlusion_accuracy``, ``average_pts_within_thresh`` (fractions in
        [0, 1]; NaN when nothing is evaluated).
    """
    if query_mode not in ("first", "strided"):
        raise ValueError(f"query_mode must be 'first' or 'strided', got {query_mode!r}")
    pred = np.asarray(pred_xy, np.float64)
    gt = np.asarray(gt_xy, np.float64)
    if pred.shape != gt.shape or pred.ndim != 3:
        raise ValueError(f"pred_xy {pred.shape} and gt_xy {gt.shape} must both be (T, N, 2)")
    t_len, n = gt.shape[:2]
    q = np.broadcast_to(np.asarray(query_frames, np.int64), (n,))
    frames = np.arange(t_len)[:, None]
    evaluated = frames > q[None, :] if query_mode == "first" else frames != q[None, :]
    h, w = image_size_hw
    scale = np.array([TAPVID_SIZE_PX / w, TAPVID_SIZE_PX / h])
    d2 = np.sum(np.square((pred - gt) * scale), axis=-1)
    pv = np.asarray(pred_visible, bool)
    gv = ~np.asarray(gt_occluded, bool)
    n_eval = evaluated.sum()
    occ_acc = float(np.sum((pv == gv) & evaluated) / n_eval) if n_eval else float("nan")
    within_all, jaccards = [], []
    n_gt = np.sum(gv & evaluated)
    for x in thresholds_px:
        within = d2 < x * x
        correct = within & gv & evaluated
        within_all.append(correct.sum() / n_gt if n_gt else np.nan)
        tp = np.sum(correct & pv)
        fp = np.sum(pv & (~gv | ~within) & evaluated)
        denom = n_gt + fp
        jaccards.append(tp / denom if denom else np.nan)
    return {"average_jaccard": float(np.mean(jaccards)), "occlusion_accuracy": occ_acc,
            "average_pts_within_thresh": float(np.mean(within_all))}


def false_hidden_pct(pred_visible: np.ndarray, gt_occluded: np.ndarray, *, query_frame: int = 0) -> float:
    """Percent of (frame, point) pairs after ``query_frame`` hidden by the tracker while the truth is visible.

    Parameters
    ----------
    pred_visible, gt_occluded : numpy.ndarray, shape (T, N), bool
    query_frame : int, keyword-only

    Returns
    -------
    float
        NaN when the truth is never visible after the query frame.
    """
    truth_visible = ~np.asarray(gt_occluded, bool)[query_frame + 1:]
    hidden = ~np.asarray(pred_visible, bool)[query_frame + 1:]
    if not truth_visible.any():
        return float("nan")
    return float(100.0 * hidden[truth_visible].mean())


def track_metrics(pred_xy: np.ndarray, pred_visible: np.ndarray, gt_xy: np.ndarray, gt_occluded: np.ndarray,
                  image_size_hw: tuple[int, int], *, query_frame: int = 0) -> TrackMetrics:
    """All ground-truth-track metrics of one clip.

    Parameters
    ----------
    pred_xy : numpy.ndarray, shape (T, N, 2), float32, pixels
    pred_visible : numpy.ndarray, shape (T, N), bool
    gt_xy : numpy.ndarray, shape (T, N, 2), float32, pixels
    gt_occluded : numpy.ndarray, shape (T, N), bool
    image_size_hw : (int, int)
    query_frame : int, keyword-only

    Returns
    -------
    TrackMetrics
    """
    pred_xy = np.asarray(pred_xy)
    gt_xy = np.asarray(gt_xy)
    if pred_xy.shape != gt_xy.shape:
        raise ValueError(f"pred_xy {pred_xy.shape} and gt_xy {gt_xy.shape} differ in shape")
    gt_occ = np.asarray(gt_occluded, bool)
    if gt_occ.shape != gt_xy.shape[:2] or np.shape(pred_visible) != gt_occ.shape:
        raise ValueError("pred_visible and gt_occluded must have shape (T, N)")
    err = endpoint_errors(pred_xy, gt_xy)
    end_vis = ~gt_occ[-1]
    end_err = err[-1][end_vis]
    occ_once = once_occluded(gt_occ[query_frame + 1:]) & end_vis
    occ_err = err[-1][occ_once]
    vis = ~gt_occ
    return TrackMetrics(
        end_mee_px=float(end_err.mean()) if end_err.size else float("nan"),
        end_delta_avg=delta_avg(end_err),
        end_accuracy=accuracy_at(end_err),
        mean_epe_px=float(err[vis].mean()) if vis.any() else float("nan"),
        occluded_end_mee_px=float(occ_err.mean()) if occ_err.size else float("nan"),
        occluded_end_delta_avg=delta_avg(occ_err),
        occluded_within_64=accuracy_at(occ_err, (64,))[64],
        occlusion_accuracy=occlusion_accuracy(pred_visible, gt_occ, query_frame=query_frame),
        average_jaccard=average_jaccard(pred_xy, pred_visible, gt_xy, gt_occ, image_size_hw, query_frame=query_frame),
        false_hidden_pct=false_hidden_pct(pred_visible, gt_occ, query_frame=query_frame),
        n_points=int(gt_xy.shape[1]), n_end_visible=int(end_vis.sum()), n_once_occluded=int(occ_once.sum()),
    )
