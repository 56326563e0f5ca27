"""The one per-frame loop under every command: source -> rectify -> segment -> track -> sinks.

::

    frames ──(prefetch thread: decode, rectify, tracker.prepare_frame)──> left, right, prepared
        └─> segment(left, right, i)  ──> mask                 (optional)
        └─> tracker.init / tracker.track(left, mask, prepared=...) ──> Step
        └─> FrameResult ──> sink.write(result) for each sink  (each sink may run in its own thread)
        └─> yield FrameResult                                 (to the command: stats, report, scores)

:func:`run` is a generator: a command iterates it and does what it must with
each :class:`FrameResult` (``amfst track`` hands them to streaming sinks,
``amfst eval`` and the benchmarks keep positions or timings, the round trip
keeps visibility, ``amfst segment`` runs it without a tracker to write
the masks). Nothing else in the package steps a tracker through a
video; :func:`iter_steps` and :func:`track_video` (:mod:`~amfst_cv.pipeline.views`)
are thin views of this loop.

Latency is defined here, once:

``tracker_s``
    Wall seconds inside ``tracker.init`` / ``tracker.track`` (flow, checks,
    memory update). With ``prefetch > 0`` the frame's preparation (the flow
    features and the global motion, :meth:`prepare_frame`) ran ahead in the
    prefetch thread and is not in it.
``tracker_cpu_s``
    Process CPU seconds over the same call (all threads: above ``tracker_s``
    when the flow runs in parallel).
``flow_s``
    The tracker's own measure of its flow calls (``Step.flow_seconds``),
    the preparation included wherever it ran.
``segment_s``
    Wall seconds of the segmentation call (0 without one).
``frame_s``
    Wall seconds between this frame's result and the previous one's: the
    whole frame as the loop sees it (waiting for the decoder, segmentation,
    tracking, handing the result to the sinks, and whatever the caller did
    with the previous result). The first frame counts from the loop's start.

Overlap: with ``prefetch > 0`` a background thread decodes (and rectifies)
up to that many frames ahead, and does there what each frame needs that
depends on no tracking state: ``tracker.prepare_frame(frame, previous)``
(the flow backend's features, LK's normalised image, the global motion
between consecutive frames; trackers without that method skip it). With :class:`~amfst_cv.pipeline.sinks.ThreadedSink`
a sink draws and encodes in its own thread. OpenCV, onnxruntime and the H.264
encoder release the GIL, so on two cores decoding and encoding overlap the
tracker instead of adding to it.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from ..errors import InputError
from .prefetch import Prefetch

__all__ = ["FrameResult", "run", "Prefetch", "iter_steps", "track_video"]


@dataclasses.dataclass(frozen=True)
class FrameResult:
    """What the loop produced for one frame.

    Attributes
    ----------
    index : int
        Video frame index (``start_frame`` + position in the loop).
    frame : numpy.ndarray, shape (H, W, 3), uint8 BGR
        The tracked view (the rectified left view of calibrated stereo).
    right : numpy.ndarray or None, shape (H, W, 3), uint8 BGR
        The other view of a stereo pair (rectified with it), else None.
    mask : numpy.ndarray or None, shape (H, W), bool
        The instrument mask the tracker was given (None without one).
    step : Step or None
        The tracker's output (positions, visibility, EPE, source frames, decisions);
        None in a segment-only run (``tracker=None``).
    tracker_s, tracker_cpu_s, flow_s, segment_s, frame_s : float
        Seconds, as defined in the module docstring.
    """

    index: int
    frame: np.ndarray
    right: np.ndarray | None
    mask: np.ndarray | None
    step: Any
    tracker_s: float
    tracker_cpu_s: float
    flow_s: float
    segment_s: float
    frame_s: float

    @property
    def source_frame_video(self) -> np.ndarray:
        """``(N,)`` int32: the video index each position came from (-1: held), from the tracker's numbering."""
        start = self.index - self.step.frame_index
        src = self.step.source_frame
        return np.where(src >= 0, src + start, -1).astype(np.int32)


def _split(item, rectify: Callable | None) -> tuple[np.ndarray, np.ndarray | None]:
    if isinstance(item, tuple):
        left, right = item
        if rectify is not None:
            left, right = rectify(left, right)
        return left, right
    if rectify is not None:
        raise ValueError("rectify needs stereo frames: (left, right) pairs")
    return item, None


def _prepared(pairs: Iterable, prepare: Callable) -> Iterator:
    """``(left, right, prepare(left, previous))``: each frame prepared with the one before (in the prefetch thread)."""
    previous = None
    for left, right in pairs:
        previous = prepare(left, previous)
        yield left, right, previous


def run(frames: Iterable, query_xy, tracker, *, start_frame: int = 0,
        masks: Iterable[np.ndarray | None] | None = None,
        segment: Callable[[np.ndarray, np.ndarray | None, int], np.ndarray | None] | None = None,
        rectify: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
        sinks: Sequence[Any] = (), prefetch: int = 0) -> Iterator[FrameResult]:
    """Track ``query_xy`` through ``frames``, yielding a :class:`FrameResult` per frame.

    Parameters
    ----------
    frames : iterable
        Frames from the query frame on: ``(H, W, 3)`` uint8 BGR arrays, or
        ``(left, right)`` pairs for stereo.
    query_xy : array_like, shape (N, 2), float32, pixels, or None
        Points in the first frame (of the tracked view); None without a tracker.
    tracker : ChainTracker or MFSTTracker or AMFSTTracker or None
        None: a segment-only run (``amfst segment``): frames are rectified and
        segmented, nothing is tracked, ``FrameResult.step`` is None and the
        tracker's seconds are 0.
    start_frame : int, keyword-only
        Video index of the first frame.
    masks : iterable of (H, W) bool or None, keyword-only
        Instrument masks given in advance (ground truth, a mask folder); one per frame.
    segment : callable, keyword-only
        ``segment(left, right, i) -> mask`` computed in the loop (``i`` counts
        from 0); exclusive with ``masks``.
    rectify : callable, keyword-only
        ``rectify(left, right) -> (left_r, right_r)`` for stereo frames (runs
        in the prefetch thread when there is one).
    sinks : sequence, keyword-only
        Objects with ``write(result)``; the caller opens and closes them.
    prefetch : int, keyword-only
        Frames decoded (and prepared, see the module docstring) ahead in a
        background thread (0: none, everything in the caller's thread).

    Yields
    ------
    FrameResult

    Raises
    ------
    InputError
        ``frames`` is empty.
    ValueError
        Both ``masks`` and ``segment`` are given, or ``query_xy`` without a tracker.
    """
    if masks is not None and segment is not None:
        raise ValueError("give masks or segment, not both")
    if tracker is None and query_xy is not None:
        raise ValueError("query_xy needs a tracker: give tracker, or query_xy=None for a segment-only run")
    if isinstance(prefetch, bool) or not isinstance(prefetch, int) or prefetch < 0:
        raise ValueError(f"prefetch must be an int >= 0, got {prefetch!r}")
    pairs: Iterable = (_split(item, rectify) for item in frames)
    prepare = getattr(tracker, "prepare_frame", None) if prefetch and tracker is not None else None
    if prepare is not None:
        pairs = _prepared(pairs, prepare)
    else:
        pairs = ((left, right, None) for left, right in pairs)
    source = Prefetch(pairs, depth=prefetch) if prefetch else None
    mask_iter = iter(masks) if masks is not None else None
    tick = time.perf_counter()
    i = -1
    try:
        for i, (left, right, prepared) in enumerate(source if source is not None else pairs):
            s0 = time.perf_counter()
            if mask_iter is not None:
                mask = next(mask_iter, None)
            elif segment is not None:
                mask = segment(left, right, i)
            else:
                mask = None
            c0, t0 = time.process_time(), time.perf_counter()
            if tracker is None:
                step, t1, c1 = None, t0, c0
            else:
                ahead = {} if prepared is None else {"prepared": prepared}
                step = tracker.init(left, query_xy, **ahead) if i == 0 else tracker.track(left, mask=mask, **ahead)
                t1, c1 = time.perf_counter(), time.process_time()
            result = FrameResult(start_frame + i, left, right, mask, step, t1 - t0, c1 - c0,
                                 0.0 if step is None else float(step.flow_seconds), t0 - s0, 0.0)
            for sink in sinks:
                sink.write(result)
            now = time.perf_counter()
            result = dataclasses.replace(result, frame_s=now - tick)
            tick = now
            yield result
    finally:
        if source is not None:
            source.close()
    if i < 0:
        raise InputError("the input has no frame to " + ("segment" if tracker is None else "track")
                         + ": frames is empty")


from .views import iter_steps, track_video  # noqa: E402  (views of run, defined above)
