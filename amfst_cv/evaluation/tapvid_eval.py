"""TAP-Vid evaluation of the trackers, query modes ``first`` and ``strided`` (SPEC 7.5).

TAP-Vid gives each video's ground-truth tracks; the queries are sampled from them as tapnet samples
them:

``first``
    each track's query is its first visible frame; frames after it are evaluated.
``strided``
    every ``query_stride``-th frame (0, 5, 10, ...) turns each track visible there into a query;
    every frame but the query frame is evaluated, so frames *before* the query count too.

The trackers only run forward, so a query at frame ``q`` is tracked twice: forward over frames
``q, q+1, ..., T-1`` and backward over ``q, q-1, ..., 0`` (the reversed clip, the query frame first),
and the two halves are stitched at ``q``. Queries that share a query frame share the runs. Points are
scored by :func:`~amfst_cv.evaluation.track_metrics.tapvid_metrics` (coordinates scaled to
256 x 256, thresholds 1-16 px, strict ``<``), and the benchmark value of a metric is the mean over
videos, as tapnet reports it.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .tapvid import TapVidClip, tracks_to_tapvid
from .track_metrics import tapvid_metrics

__all__ = ["QUERY_MODES", "sample_queries", "track_queries", "evaluate_tapvid_clip", "evaluate_tapvid",
           "tracker_tracks_fn"]

QUERY_MODES = ("first", "strided")
#: tapnet's stride of ``strided`` queries, frames.
DEFAULT_QUERY_STRIDE = 5


def sample_queries(visible: np.ndarray, mode: str, *, query_stride: int = DEFAULT_QUERY_STRIDE
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Queries as tapnet samples them from ground-truth visibility.

    Parameters
    ----------
    visible : numpy.ndarray, shape (T, N), bool
    mode : {"first", "strided"}
    query_stride : int, keyword-only

    Returns
    -------
    track_index : numpy.ndarray, shape (Q,), int64
        The ground-truth track each query follows.
    query_frame : numpy.ndarray, shape (Q,), int64
    """
    vis = np.asarray(visible, bool)
    if mode == "first":
        seen = vis.any(axis=0)
        tracks = np.flatnonzero(seen)
        return tracks.astype(np.int64), np.argmax(vis[:, tracks], axis=0).astype(np.int64)
    if mode != "strided":
        raise ValueError(f"mode must be one of {', '.join(QUERY_MODES)}, got {mode!r}")
    idx, frames = [], []
    for q in range(0, vis.shape[0], query_stride):
        t = np.flatnonzero(vis[q])
        idx.append(t)
        frames.append(np.full(t.size, q))
    return np.concatenate(idx).astype(np.int64), np.concatenate(frames).astype(np.int64)


def track_queries(video_bgr: np.ndarray, query_xy: np.ndarray, query_frame: np.ndarray,
                  run: Callable[[Sequence[np.ndarray], np.ndarray], tuple[np.ndarray, np.ndarray]],
                  *, backward: bool) -> tuple[np.ndarray, np.ndarray]:
    """Track queries that start at different frames; positions and visibility at every frame.

    Parameters
    ----------
    video_bgr : numpy.ndarray, shape (T, H, W, 3), uint8
    query_xy : numpy.ndarray, shape (Q, 2), float32, pixels
    query_frame : numpy.ndarray, shape (Q,), int
    run : callable
        ``(frames, query_xy) -> (positions (T', Q', 2), visible (T', Q'))`` over the given frames,
        query frame first.
    backward : bool, keyword-only
        Also track each query back to frame 0 through the reversed clip (``strided``); without it,
        frames before the query are "not visible" at the query position.

    Returns
    -------
    positions_xy : numpy.ndarray, shape (T, Q, 2), float32
    visible : numpy.ndarray, shape (T, Q), bool
    """
    t_len = video_bgr.shape[0]
    q_n = query_xy.shape[0]
    pos = np.repeat(np.asarray(query_xy, np.float32)[None], t_len, axis=0)
    vis = np.zeros((t_len, q_n), bool)
    frames = list(video_bgr)
    for q in np.unique(query_frame):
        cols = np.flatnonzero(query_frame == q)
        p, v = run(frames[q:], query_xy[cols])
        pos[q:, cols], vis[q:, cols] = p, v
        if backward and q > 0:
            p, v = run(frames[q::-1], query_xy[cols])
            pos[:q + 1, cols] = p[::-1]
            vis[:q + 1, cols] = v[::-1]
            vis[q, cols] = True  # the query frame itself: the query
            pos[q, cols] = query_xy[cols]
    return pos, vis


def evaluate_tapvid_clip(clip: TapVidClip, run, mode: str, *, query_stride: int = DEFAULT_QUERY_STRIDE) -> dict:
    """Metrics and predictions of one tracker on one TAP-Vid video.

    Returns
    -------
    dict
        ``metrics`` (:func:`tapvid_metrics`), ``pred_tracks`` (Q, T, 2) float32 in TAP-Vid's [0, 1]
        (x, y), ``pred_occluded`` (Q, T) bool, ``query_frame`` (Q,), ``track_index`` (Q,).
    """
    tracks, q_frames = sample_queries(clip.visible, mode, query_stride=query_stride)
    query_xy = clip.positions_xy[q_frames, tracks]
    pos, vis = track_queries(clip.video_bgr, query_xy, q_frames, run, backward=mode == "strided")
    gt_xy = clip.positions_xy[:, tracks]
    gt_occ = ~clip.visible[:, tracks]
    metrics = tapvid_metrics(pos, vis, gt_xy, gt_occ, clip.shape_hw, query_frames=q_frames, query_mode=mode)
    pred_tracks, pred_occluded = tracks_to_tapvid(pos, vis, clip.shape_hw)
    return {"metrics": metrics, "pred_tracks": pred_tracks, "pred_occluded": pred_occluded,
            "query_frame": q_frames, "track_index": tracks}


def tracker_tracks_fn(spec: str, **tracker_kwargs) -> Callable:
    """``(frames, query_xy) -> (positions (T, Q, 2), visible (T, Q))`` running an ``amfst_cv`` tracker."""
    from ..tracking import tracker_from_spec
    from ..pipeline import track_video

    tracker_from_spec(spec, **tracker_kwargs).close()  # validate now

    def run(frames, query_xy):
        with tracker_from_spec(spec, **tracker_kwargs) as tracker:
            tracks = track_video(frames, query_xy, tracker)
        return tracks.positions_xy, tracks.visible

    return run


def _finite_mean(values) -> float:
    """Mean over the videos that scored (NaN when none did: a video with no query has NaN metrics)."""
    arr = np.asarray(values, np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if arr.size else float("nan")


def evaluate_tapvid(clips: Sequence[TapVidClip], runners: dict[str, Callable], out_dir: str | os.PathLike, *,
                    modes: Sequence[str] = QUERY_MODES, query_stride: int = DEFAULT_QUERY_STRIDE,
                    on_video: Callable[[str, str, str], None] | None = None) -> dict:
    """Every tracker on every video in every mode; predictions saved, metrics averaged over videos.

    Writes ``OUT/predictions/<mode>/<tracker>/<video>.npz`` with ``pred_tracks (N, T, 2)`` (TAP-Vid's
    [0, 1] x, y), ``pred_occluded (N, T)``, ``query_frame (N,)`` and ``track_index (N,)`` (the
    ground-truth track each prediction follows).

    Returns
    -------
    dict
        ``{mode: {tracker: {average_jaccard, occlusion_accuracy, average_pts_within_thresh}}}``
        (fractions, means over videos) and, under ``"per_video"``, the same per video.
    """
    from ..io.atomic import atomic_write_path

    for mode in modes:
        if mode not in QUERY_MODES:
            raise ValueError(f"mode must be one of {', '.join(QUERY_MODES)}, got {mode!r}")
    root = Path(out_dir) / "predictions"
    summary: dict = {mode: {} for mode in modes}
    per_video: dict = {}
    for clip in clips:
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in clip.name)
        for mode in modes:
            for name, run in runners.items():
                res = evaluate_tapvid_clip(clip, run, mode, query_stride=query_stride)
                per_video.setdefault(clip.name, {}).setdefault(mode, {})[name] = res["metrics"]
                folder = root / mode / name
                folder.mkdir(parents=True, exist_ok=True)
                with atomic_write_path(folder / f"{safe}.npz") as tmp:
                    with open(tmp, "wb") as fh:
                        np.savez_compressed(fh, pred_tracks=res["pred_tracks"], pred_occluded=res["pred_occluded"],
                                            query_frame=res["query_frame"], track_index=res["track_index"])
                if on_video is not None:
                    on_video(clip.name, mode, name)
    for mode in modes:
        for name in runners:
            values = [per_video[c.name][mode][name] for c in clips]
            summary[mode][name] = {k: _finite_mean([v[k] for v in values]) for k in values[0]}
    summary["per_video"] = per_video
    return summary
