"""STIR's 3D protocol on stereo clips with depth truth: tracked end points in mm against the truth.

STIRMetrics' ``calculate_error_from_json3d.py`` scores 3D like 2D: for every predicted end point
the distance to the nearest ground-truth end point, here in millimetres in the rectified left
camera frame, and the share within 2, 4, 8, 16 and 32 mm (inclusive). The predictions are the
2D tracks' end positions lifted to 3D by sparse stereo matching on the last rectified pair
(:mod:`amfst_cv.stereo.sparse_depth`). The truth needs depth: the synthetic clips' ``gt.npz``
holds the tissue disparity, so the end (and start) tattoo centres are lifted with the exact
disparity there. Real STIR's own 3D truth comes from stereo-matched IR segmentations
(``write3dgtjson.py``) and is not rebuilt here.
"""
from __future__ import annotations

import numpy as np

from ..stereo.calibration import StereoRectifier
from ..flow.sampling import sample_bilinear
from ..stereo.sparse_depth import sparse_disparity

__all__ = ["STIR3D_THRESHOLDS_MM", "depth_truth", "score_stir3d"]

#: STIRMetrics' 3D thresholds, mm.
STIR3D_THRESHOLDS_MM = (2, 4, 8, 16, 32)


def depth_truth(dense_truth_path) -> dict | None:
    """The disparity truth of a synthetic clip's ``gt.npz`` (None when it has none).

    Returns
    -------
    dict or None
        ``grid`` (T, gh, gw) float32 px, ``grid_px``, ``focal_px``, ``baseline_mm``.
    """
    with np.load(dense_truth_path, allow_pickle=False) as data:
        if not {"tissue_disparity_grid", "disparity_grid_px", "focal_px", "baseline_mm"} <= set(data.files):
            return None
        return {"grid": np.asarray(data["tissue_disparity_grid"], np.float32),
                "grid_px": float(data["disparity_grid_px"]), "focal_px": float(data["focal_px"]),
                "baseline_mm": float(data["baseline_mm"])}


def _sample_disparity(grid: np.ndarray, grid_px: float, pts_xy: np.ndarray) -> np.ndarray:
    """A disparity grid (nodes every ``grid_px`` pixels) sampled bilinearly at pixel positions."""
    return sample_bilinear(grid, np.asarray(pts_xy, np.float32) / np.float32(grid_px))


def score_stir3d(calibration, size_wh, last_left, last_right, end_pred_xy, start_xy, end_gt_xy, truth: dict,
                 n_frames: int) -> dict:
    """3D end error of one clip (see the module docstring).

    Parameters
    ----------
    calibration : StereoCalibration
    size_wh : (int, int)
    last_left, last_right : numpy.ndarray, shape (H, W, 3) uint8
        The last frame pair (unrectified).
    end_pred_xy : numpy.ndarray, shape (N, 2), pixels (full resolution, unrectified)
    start_xy, end_gt_xy : numpy.ndarray, shape (N, 2) / (M, 2), pixels
    truth : dict
        From :func:`depth_truth`.
    n_frames : int

    Returns
    -------
    dict
        ``mee_mm``, ``accuracy_mm`` (``{"2": share, ...}``), ``delta_avg`` (mean of the shares, %),
        ``n_points``, ``n_lifted`` (predictions with their own stereo match; the others are lifted with
        the median matched disparity), ``depth_error_mm`` (|Z_pred - Z_true| of the matched points at
        their predicted positions: median and P90), and the 3D point lists ``end_xyz_mm``,
        ``start_gt_xyz_mm``, ``end_gt_xyz_mm``.
    """
    rect = StereoRectifier(calibration, size_wh)
    left_r, right_r = rect.rectify(last_left, last_right)
    pred_r = rect.rectify_points_left(end_pred_xy)
    d_true_pred = _sample_disparity(truth["grid"][n_frames - 1], truth["grid_px"], pred_r)
    d_pred, matched = sparse_disparity(left_r, right_r, pred_r)  # from zero disparity: the pyramid reaches it
    # a point without a stereo match gets the median disparity of the matched ones: a 3D prediction
    # is needed for every point (STIR's scorer takes one per start point; a NaN would break its KD-tree)
    if matched.any():
        d_pred = np.where(matched, d_pred, np.nanmedian(d_pred[matched])).astype(np.float32)
    end_xyz = rect.points_xyz_mm(pred_r, d_pred)
    gt_end_r = rect.rectify_points_left(end_gt_xy)
    gt_start_r = rect.rectify_points_left(start_xy)
    gt_end_xyz = rect.points_xyz_mm(gt_end_r, _sample_disparity(truth["grid"][n_frames - 1], truth["grid_px"], gt_end_r))
    gt_start_xyz = rect.points_xyz_mm(gt_start_r, _sample_disparity(truth["grid"][0], truth["grid_px"], gt_start_r))
    lifted = np.isfinite(end_xyz).all(axis=1)  # all points when any matched
    dist = np.full(end_xyz.shape[0], np.inf)  # no match at all in the clip: beyond every threshold
    if lifted.any():
        diff = end_xyz[lifted][:, None, :].astype(np.float64) - gt_end_xyz[None, :, :]
        dist[lifted] = np.sqrt((diff ** 2).sum(axis=2)).min(axis=1)
    acc = {f"{t:g}": float(np.mean(dist <= t)) for t in STIR3D_THRESHOLDS_MM}
    z_true = rect.points_xyz_mm(pred_r, d_true_pred)[:, 2]
    dz = np.abs(end_xyz[:, 2] - z_true)[matched]  # the stereo method's own error: matched points only
    return {"mee_mm": float(np.mean(dist[lifted])) if lifted.any() else None, "accuracy_mm": acc,
            "delta_avg": 100.0 * float(np.mean(list(acc.values()))), "n_points": int(end_xyz.shape[0]),
            "n_lifted": int(matched.sum()),
            "depth_error_mm": {"median": float(np.median(dz)) if dz.size else None,
                               "p90": float(np.percentile(dz, 90)) if dz.size else None},
            "end_xyz_mm": end_xyz.tolist(), "start_gt_xyz_mm": gt_start_xyz.tolist(),
            "end_gt_xyz_mm": gt_end_xyz.tolist()}
