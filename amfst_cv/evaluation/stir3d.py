"""STIR's 3D protocol on stereo clips with depth truth: tracked end points in mm against the truth.

STIRMetrics' ``calculate_error_from_json3d.py`` scores 3D like 2D: for every predicted end point
the distance to the nearest ground-truth end point, here in millimetres in the rectified left
camera frame, and the share within 2, 4, 8, 16 and 32 mm (inclusive). The predictions are the
2D tracks' end positions lifted to 3D by sparse stereo matching on the last rectified pair
(:mod:`amfst_cv.stereo.sparse_depth`). The truth needs depth: the synthetic clips' ``gt.npz``
holds the tissue disparity, so the end (and start) tattoo centres are lifted with the exact
disparity there. Real STIR's own 3D truth comes from stereo-matched IR segmentations
(``write3dgtjson.py``) and is not rebuilt here.

Every prediction is lifted (finite files)
-----------------------------------------
The official scorer needs a finite 3D point for every start point: one NaN stops it
(``ValueError: 'x' must be finite``) and loses the whole submission. So every predicted end point
gets a disparity, by the first of these that gives one with a finite depth (``d + doffs > 0``);
the record counts the points lifted each way (``lifted_by``) and names each point's way
(``lift_method``):

==============  ================================================================================
``matched``     its own sparse stereo match on the last rectified pair
``clip_median`` the median disparity of the clip's matched points at the last frame (the point
                itself found no match)
``dense``       no point of the clip matched at the last frame: the configured dense disparity
                backend (``EvalConfig.disparity``, SGBM by default) on the last pair, the median
                of its valid disparities within ``DENSE_WINDOW_PX`` of the point
``last_known``  none of the above: the disparity the first two rules gave the point at the latest
                earlier frame where the clip had a stereo match (a second pass over the clip,
                only when needed)
``far_limit``   no disparity was ever measured in the clip (e.g. a black right view): the point
                is placed on its viewing ray at the far end of what stereo resolves, one pixel of
                disparity (``Z = f B / 1 px``); far beyond every threshold for endoscopic depths,
                so it scores as a miss in both scorers
==============  ================================================================================

The package scores the lifted points exactly as written to ``positions3d_<tracker>.json``, so its
figures and the official scorer's agree on every clip, this one included.
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from ..errors import InputError
from ..stereo.calibration import StereoRectifier
from ..flow.sampling import sample_bilinear
from ..stereo.sparse_depth import sparse_disparity

__all__ = ["STIR3D_THRESHOLDS_MM", "LIFT_METHODS", "DENSE_WINDOW_PX", "FAR_LIMIT_DISPARITY_PX", "depth_truth",
           "lift_disparity", "last_known_disparity", "score_stir3d", "stir3d_table", "format_stir3d_table"]

#: STIRMetrics' 3D thresholds, mm.
STIR3D_THRESHOLDS_MM = (2, 4, 8, 16, 32)
#: The ways a predicted end point gets its disparity, in the order tried (module docstring).
LIFT_METHODS = ("matched", "clip_median", "dense", "last_known", "far_limit")
#: Half side of the window around a point whose valid dense disparities are pooled (median), pixels:
#: one SGBM pixel can be a speckle, a window's median is not.
DENSE_WINDOW_PX = 5
#: ``d + doffs`` of a point with no disparity at all, pixels: the far end of what stereo resolves.
FAR_LIMIT_DISPARITY_PX = 1.0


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


def _dense_at(dense_px: np.ndarray, pts_xy: np.ndarray, half_px: int) -> np.ndarray:
    """Median of the finite values of a dense map in a (2 half + 1)^2 window around each point (NaN: none)."""
    h, w = dense_px.shape
    out = np.full(pts_xy.shape[0], np.nan, np.float32)
    for i, (x, y) in enumerate(np.rint(pts_xy).astype(np.int64)):
        x0, x1 = max(0, x - half_px), min(w, x + half_px + 1)
        y0, y1 = max(0, y - half_px), min(h, y + half_px + 1)
        if x0 >= x1 or y0 >= y1:
            continue  # the point lies beyond the image
        patch = dense_px[y0:y1, x0:x1]
        patch = patch[np.isfinite(patch)]
        if patch.size:
            out[i] = np.median(patch)
    return out


def lift_disparity(left_r: np.ndarray, right_r: np.ndarray, pts_r: np.ndarray, *, doffs_px: float,
                   dense=None, last_known: Callable[[], np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, str | None]:
    """A finite-depth disparity for every point of the last rectified pair (the module docstring's rules).

    Parameters
    ----------
    left_r, right_r : numpy.ndarray, shape (H, W, 3), uint8
        The last rectified pair.
    pts_r : numpy.ndarray, shape (N, 2), float32, pixels of the rectified left view
    doffs_px : float, keyword-only
        ``cx2 - cx1`` of the rectified cameras, pixels (a disparity is usable when ``d + doffs > 0``).
    dense : DisparityBackend or None, keyword-only
        Dense backend for a frame with no sparse match at all (None: that rule is skipped).
    last_known : callable or None, keyword-only
        ``last_known() -> (N,) float32`` disparities of the earlier frames (NaN unknown), called only
        when a point is still without a disparity (see :func:`last_known_disparity`).

    Returns
    -------
    disparity_px : numpy.ndarray, shape (N,), float32, pixels, finite with ``d + doffs > 0``
    method : numpy.ndarray, shape (N,), int8
        Index into :data:`LIFT_METHODS` per point.
    dense_error : str or None
        Why the dense backend could not run on this pair (it is then skipped), else None.
    """
    n = pts_r.shape[0]
    d = np.full(n, np.nan, np.float32)
    method = np.full(n, LIFT_METHODS.index("far_limit"), np.int8)

    def take(values: np.ndarray, name: str) -> None:
        usable = np.isnan(d) & np.isfinite(values) & (values + doffs_px > 0)
        d[usable] = values[usable]
        method[usable] = LIFT_METHODS.index(name)

    own, _ = sparse_disparity(left_r, right_r, pts_r)  # from zero disparity: the pyramid reaches it
    take(own, "matched")
    dense_error = None
    if np.isfinite(d).any():
        take(np.full(n, np.median(d[np.isfinite(d)]), np.float32), "clip_median")
    elif dense is not None and n:
        try:
            take(_dense_at(np.asarray(dense.compute(left_r, right_r), np.float32), pts_r, DENSE_WINDOW_PX), "dense")
        except InputError as exc:  # e.g. an SGBM search range wider than a small image: recorded, not hidden
            dense_error = " ".join(str(exc).split())
    if np.isnan(d).any() and last_known is not None:
        take(np.asarray(last_known(), np.float32).reshape(n), "last_known")
    d[np.isnan(d)] = np.float32(FAR_LIMIT_DISPARITY_PX - doffs_px)
    return d, method, dense_error


def last_known_disparity(pairs, rectifier, positions_xy: np.ndarray) -> np.ndarray:
    """Each point's disparity at the latest frame of ``pairs`` where the clip had a stereo match.

    At each frame the points are matched as on the last one (:func:`sparse_disparity` from the
    previous frame's disparities); a point that found no match there gets that frame's median
    matched disparity; frames without any match change nothing.

    Parameters
    ----------
    pairs : iterable of (left, right)
        The clip's unrectified frame pairs, in order (the ones before the last).
    rectifier : StereoRectifier
    positions_xy : numpy.ndarray, shape (T', N, 2), float32, pixels (unrectified left)
        Tracked positions at those frames (extra frames on either side are ignored).

    Returns
    -------
    numpy.ndarray, shape (N,), float32, pixels (NaN: never known)
    """
    n = positions_xy.shape[1]
    known = np.full(n, np.nan, np.float32)
    previous = None
    for t, (left, right) in enumerate(pairs):
        if t >= positions_xy.shape[0]:
            break
        left_r, right_r = rectifier.rectify(left, right)
        pts_r = rectifier.rectify_points_left(positions_xy[t])
        own, matched = sparse_disparity(left_r, right_r, pts_r, init_disparity_px=previous)
        ok = matched & (own + rectifier.doffs_px > 0)
        if ok.any():
            known = np.where(ok, own, np.median(own[ok])).astype(np.float32)
            previous = known
    return known


def _nearest_mm(pred_xyz: np.ndarray, gt_xyz: np.ndarray) -> np.ndarray:
    """Distance of each prediction to its nearest truth point, mm (what the official scorer's KD-tree gives)."""
    diff = pred_xyz[:, None, :].astype(np.float64) - gt_xyz[None, :, :].astype(np.float64)
    return np.sqrt((diff ** 2).sum(axis=2)).min(axis=1)


def _scores(dist: np.ndarray) -> dict:
    acc = {f"{t:g}": float(np.mean(dist <= t)) if dist.size else 0.0 for t in STIR3D_THRESHOLDS_MM}
    return {"mee_mm": float(np.mean(dist)) if dist.size else None, "accuracy_mm": acc,
            "delta_avg": 100.0 * float(np.mean(list(acc.values()))), "n_points": int(dist.size)}


def score_stir3d(calibration, size_wh, last_left, last_right, end_pred_xy, start_xy, end_gt_xy, truth: dict,
                 n_frames: int, *, dense=None, last_known: Callable[[StereoRectifier], np.ndarray] | None = None
                 ) -> dict:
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
    dense : DisparityBackend or None, keyword-only
        The ``dense`` rule's backend (None skips it).
    last_known : callable or None, keyword-only
        ``last_known(rectifier) -> (N,)`` disparities of the earlier frames
        (:func:`last_known_disparity`), called only when needed; None skips that rule.

    Returns
    -------
    dict
        ``mee_mm``, ``accuracy_mm`` (``{"2": share, ...}``), ``delta_avg`` (mean of the shares, %),
        ``n_points``, ``n_lifted`` (predictions with their own stereo match), ``lifted_by``
        (``{method: count}`` over :data:`LIFT_METHODS`), ``lift_method`` (per point), ``dense_error``
        (why the dense rule could not run, or None), ``depth_error_mm`` (|Z_pred - Z_true| of the matched
        points at their predicted positions: median and P90), ``zero_motion`` (the same scores with the
        start truth as the prediction: the control), and the 3D point lists ``end_xyz_mm`` (all finite),
        ``start_gt_xyz_mm``, ``end_gt_xyz_mm``.
    """
    rect = StereoRectifier(calibration, size_wh)
    left_r, right_r = rect.rectify(last_left, last_right)
    pred_r = rect.rectify_points_left(end_pred_xy)
    d_true_pred = _sample_disparity(truth["grid"][n_frames - 1], truth["grid_px"], pred_r)
    d_pred, method, dense_error = lift_disparity(
        left_r, right_r, pred_r, doffs_px=rect.doffs_px, dense=dense,
        last_known=None if last_known is None else (lambda: last_known(rect)))
    matched = method == LIFT_METHODS.index("matched")
    end_xyz = rect.points_xyz_mm(pred_r, d_pred)
    if not np.isfinite(end_xyz).all():  # lift_disparity gives d + doffs > 0 everywhere: a bug if this fires
        raise RuntimeError("a lifted 3D prediction is not finite")
    gt_end_r = rect.rectify_points_left(end_gt_xy)
    gt_start_r = rect.rectify_points_left(start_xy)
    gt_end_xyz = rect.points_xyz_mm(gt_end_r, _sample_disparity(truth["grid"][n_frames - 1], truth["grid_px"], gt_end_r))
    gt_start_xyz = rect.points_xyz_mm(gt_start_r, _sample_disparity(truth["grid"][0], truth["grid_px"], gt_start_r))
    scores = _scores(_nearest_mm(end_xyz, gt_end_xyz))
    zero = _scores(_nearest_mm(gt_start_xyz, gt_end_xyz))  # STIRMetrics' control: the start points as prediction
    z_true = rect.points_xyz_mm(pred_r, d_true_pred)[:, 2]
    dz = np.abs(end_xyz[:, 2] - z_true)[matched]  # the stereo method's own error: matched points only
    return {**scores, "n_lifted": int(matched.sum()),
            "lifted_by": {name: int((method == i).sum()) for i, name in enumerate(LIFT_METHODS)},
            "lift_method": [LIFT_METHODS[i] for i in method], "dense_error": dense_error,
            "depth_error_mm": {"median": float(np.median(dz)) if dz.size else None,
                               "p90": float(np.percentile(dz, 90)) if dz.size else None},
            "zero_motion": zero,
            "end_xyz_mm": end_xyz.tolist(), "start_gt_xyz_mm": gt_start_xyz.tolist(),
            "end_gt_xyz_mm": gt_end_xyz.tolist()}


# ----------------------------------------------------------------------------------------------------------
# the pooled table (results.json and the console print the same dict)
# ----------------------------------------------------------------------------------------------------------

def _pooled_row(clip_scores: Sequence[dict]) -> dict:
    """Accuracies pooled over the clips' points, MEE averaged over clips (as the 2D table)."""
    n = sum(s["n_points"] for s in clip_scores)
    keys = [f"{t:g}" for t in STIR3D_THRESHOLDS_MM]
    acc = {k: (sum(s["accuracy_mm"][k] * s["n_points"] for s in clip_scores) / n if n else None) for k in keys}
    mee = [s["mee_mm"] for s in clip_scores if s.get("mee_mm") is not None]
    return {"n_clips": len(clip_scores), "n_points": n, "accuracy_mm": acc,
            "delta_avg": 100.0 * sum(acc.values()) / len(acc) if n else None,
            "mee_mm": sum(mee) / len(mee) if mee else None}


def stir3d_table(records: Sequence[dict], trackers: Sequence[str]) -> dict | None:
    """STIR's 3D table pooled over the clips with depth truth, with the zero-motion control row.

    Parameters
    ----------
    records : sequence of dict
        Evaluation records (:func:`~amfst_cv.evaluation.runner.run_job`); ``ok`` ones with ``stir3d`` count.
    trackers : sequence of str
        Row order.

    Returns
    -------
    dict or None
        None when no record has 3D scores; else ``thresholds_mm``, ``rows`` (per tracker: ``tracker``,
        ``n_clips``, ``n_points``, ``accuracy_mm`` (``{"2": share, ...}`` pooled over points),
        ``delta_avg`` (mean of the shares, %), ``mee_mm`` (mean over clips), ``depth_error_median_mm``
        (mean over clips of the matched points' median |dZ|), ``lifted_by`` (summed counts)) and
        ``zero_motion`` (the same scores with the start truth as the prediction, one entry per clip;
        None for records written before it existed). None stands for "not available", never 0.
    """
    with3d = [r for r in records if r.get("status") == "ok" and r.get("stir3d")]
    if not with3d:
        return None
    rows = []
    for spec in trackers:
        mine = [r["stir3d"] for r in with3d if r["tracker"] == spec]
        if not mine:
            continue
        dz = [s["depth_error_mm"]["median"] for s in mine if s["depth_error_mm"]["median"] is not None]
        lifted: dict[str, int] = {}
        for s in mine:
            for name, count in s.get("lifted_by", {}).items():
                lifted[name] = lifted.get(name, 0) + count
        rows.append({"tracker": spec, **_pooled_row(mine),
                     "depth_error_median_mm": sum(dz) / len(dz) if dz else None, "lifted_by": lifted})
    per_clip: dict[str, dict] = {}
    for r in with3d:
        if r["stir3d"].get("zero_motion") is not None:
            per_clip.setdefault(r["clip"], r["stir3d"]["zero_motion"])
    return {"thresholds_mm": list(STIR3D_THRESHOLDS_MM), "rows": rows,
            "zero_motion": _pooled_row(list(per_clip.values())) if per_clip else None}


def _cell(value, spec: str, scale: float = 1.0) -> str:
    return "n/a" if value is None else format(scale * value, spec)


def format_stir3d_table(table: dict, *, labels: Callable[[str], str] = str) -> str:
    """The fixed-width console form of :func:`stir3d_table` (``n/a`` where a value is missing).

    Parameters
    ----------
    table : dict
        From :func:`stir3d_table`.
    labels : callable, keyword-only
        Tracker spec -> row name (e.g. :func:`amfst_cv.evaluation.report.tracker_label`).
    """
    keys = [f"{t:g}" for t in table["thresholds_mm"]]
    lines = ["3D (stereo clips with depth truth; mm, rectified left camera):",
             f"{'method':<12} {'clips':>5} {'MEE mm':>8} " + " ".join(f"{'<=' + k:>6}" for k in keys)
             + f" {'d_avg':>7} {'|dZ| med':>8}"]
    entries = [(labels(row["tracker"]), row) for row in table["rows"]]
    if table.get("zero_motion") is not None:
        entries.append(("zero motion", {**table["zero_motion"], "depth_error_median_mm": None}))
    for name, row in entries:
        lines.append(f"{name:<12} {row['n_clips']:>5} {_cell(row['mee_mm'], '.2f'):>8} "
                     + " ".join(f"{_cell(row['accuracy_mm'][k], '.1f', 100.0):>6}" for k in keys)
                     + f" {_cell(row['delta_avg'], '.1f'):>7} {_cell(row['depth_error_median_mm'], '.3f'):>8}")
    return "\n".join(lines)
