"""Two views of the one loop, :func:`amfst_cv.pipeline.run`: every :class:`Step`, or the whole :class:`Tracks`."""
from __future__ import annotations

from typing import Any, Iterable, Iterator

import numpy as np

from ..io.tracks import Tracks
from . import run  # defined before the package imports this module

__all__ = ["track_video", "iter_steps"]


def iter_steps(frames: Iterable[np.ndarray], query_xy, tracker, masks: Iterable[np.ndarray | None] | None = None) -> Iterator:
    """Yield the tracker's :class:`Step` for every frame, streaming (frames are not held).

    Parameters
    ----------
    frames : iterable of numpy.ndarray, each (H, W, 3) uint8 BGR
        The video from the query frame on.
    query_xy : array_like, shape (N, 2), pixels
        Points to track, given in the first frame.
    tracker : ChainTracker or MFSTTracker or AMFSTTracker
    masks : iterable of (H, W) bool/uint8 or None, optional
        Instrument mask per frame (the first frame's mask is not used).
    """
    for result in run(frames, query_xy, tracker, masks=masks):
        yield result.step


def track_video(frames: Iterable[np.ndarray], query_xy, tracker, masks=None, *, query_frame: int = 0,
                meta: dict[str, Any] | None = None) -> Tracks:
    """Track ``query_xy`` through ``frames`` and return :class:`~amfst_cv.io.tracks.Tracks`.

    Only the per-frame outputs are kept (``O(T N)``); frames and their
    features are released as soon as the tracker's memory drops them.

    Parameters
    ----------
    frames, query_xy, tracker, masks
        As in :func:`iter_steps`.
    query_frame : int, keyword-only
        Video index of the first frame (recorded in the tracks).
    meta : dict, keyword-only
        Extra run description stored with the tracks.
    """
    positions, visible, epe, source = [], [], [], []
    query = None
    for step in iter_steps(frames, query_xy, tracker, masks):
        if query is None:
            query = step.positions_xy.copy()
        positions.append(step.positions_xy)
        visible.append(step.visible)
        epe.append(step.epe_px)
        source.append(step.source_frame)
    t = len(positions)
    info = {"tracker": tracker.kind, "k": tracker.k, "flow": getattr(tracker.flow, "name", type(tracker.flow).__name__),
            "config": tracker.config.to_dict()}
    info.update(meta or {})
    return Tracks(np.stack(positions), np.stack(visible), np.stack(epe), np.stack(source),
                  np.arange(query_frame, query_frame + t), query, query_frame, info)
