"""The tracker's door to its flow backend: the calls of a step, on worker threads when asked, and their clock.

A tracker makes several independent flow calls per frame (one forward and one
backward pass per candidate frame). :class:`TimedFlow` runs the candidates'
passes concurrently when ``workers > 1`` (OpenCV and onnxruntime release the
GIL inside their calls, so the results are the same bits), can make a frame's
features on a second thread while the caller estimates the global motion
(:meth:`TimedFlow.prepare_beside`), and records the wall
interval of every call, so that a :class:`~amfst_cv.tracking.state.Step` can
say how much of its time was the backend's: the union of the intervals, since
concurrent calls overlap. The method itself (:mod:`~amfst_cv.tracking.trackers`)
never reads a clock.
"""
from __future__ import annotations

import concurrent.futures
import time
from typing import Any, Callable, Sequence, TypeVar

import numpy as np

from ..flow.base import FlowBackend

__all__ = ["TimedFlow", "union_seconds"]

_T = TypeVar("_T")


class TimedFlow:
    """A flow backend whose ``track`` and ``warp_features`` calls are timed per step.

    Parameters
    ----------
    flow : FlowBackend
        The backend (SPEC 4.1) the calls go to.
    workers : int, keyword-only
        Threads for :meth:`map` (1 = in the caller's thread).
    overlap_prepare : bool, keyword-only
        :meth:`prepare_beside` runs ``prepare`` on a second thread (else in
        the caller's, after the other work).

    Notes
    -----
    A step is bracketed by :meth:`begin_step` and :meth:`end_step`; between
    them :meth:`add_seconds` adds backend work timed elsewhere (a frame's
    ``prepare``, made ahead in the pipeline's prefetch thread).
    """

    def __init__(self, flow: FlowBackend, *, workers: int, overlap_prepare: bool = False) -> None:
        self.flow = flow
        self.workers = workers
        self.overlap_prepare = overlap_prepare
        self._executor: concurrent.futures.ThreadPoolExecutor | None = None
        self._beside: concurrent.futures.ThreadPoolExecutor | None = None
        # (start, end) of each call of the current step; list.append is atomic under the GIL,
        # so worker threads record without a lock
        self._track_intervals: list[tuple[float, float]] = []
        self._warp_intervals: list[tuple[float, float]] = []
        self._seconds = 0.0
        self._prepares = 0

    # -- the calls ----------------------------------------------------------
    def track(self, src: Any, dst: Any, pts_xy: np.ndarray, init_xy: np.ndarray | None,
              wide: bool = False, *, fine: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``flow.track(src, dst, pts_xy, init_xy=init_xy)`` (``wide=True`` or ``fine=True`` passed on only when
        set), timed."""
        t0 = time.perf_counter()
        if wide:
            out = self.flow.track(src, dst, pts_xy, init_xy=init_xy, wide=True)
        elif fine:
            out = self.flow.track(src, dst, pts_xy, init_xy=init_xy, fine=True)
        else:
            out = self.flow.track(src, dst, pts_xy, init_xy=init_xy)
        self._track_intervals.append((t0, time.perf_counter()))
        return out

    def warp_features(self, features: Any, warp: np.ndarray) -> Any:
        """``flow.warp_features(features, warp)``, timed (it counts as backend time, not as a call)."""
        t0 = time.perf_counter()
        out = self.flow.warp_features(features, warp)
        self._warp_intervals.append((t0, time.perf_counter()))
        return out

    def map(self, fn: Callable[[int], Any], items: Sequence[int]) -> list:
        """``[fn(f) for f in items]``, on the worker threads when there are several of both."""
        if self.workers > 1 and len(items) > 1:
            if self._executor is None:
                self._executor = concurrent.futures.ThreadPoolExecutor(self.workers, thread_name_prefix="amfst-flow")
            return list(self._executor.map(fn, items))
        return [fn(f) for f in items]

    def prepare_beside(self, frame: np.ndarray, work: Callable[[], _T]) -> tuple[Any, _T]:
        """``(flow.prepare(frame), work())``, the ``prepare`` on a second thread while ``work`` runs here.

        Both must depend on their inputs alone (a frame's features, a global
        motion): then the results are the same bits in either order. An
        exception from either is raised here, after both have finished (the
        work's, noting the prepare's when both failed).
        """
        if not self.overlap_prepare:
            return self.flow.prepare(frame), work()
        if self._beside is None:
            self._beside = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="amfst-prepare")
        features = self._beside.submit(self.flow.prepare, frame)
        try:
            result = work()
        except BaseException as exc:
            concurrent.futures.wait([features])
            if features.exception() is not None:
                exc.add_note(f"the frame's prepare failed too: {features.exception()!r}")
            raise
        return features.result(), result

    # -- the clock ----------------------------------------------------------
    def begin_step(self) -> None:
        """Forget the previous step's call intervals."""
        self._track_intervals = []
        self._warp_intervals = []

    def add_seconds(self, seconds: float, *, prepare: bool = False) -> None:
        """Add backend time measured elsewhere; ``prepare=True`` also counts one ``prepare`` call."""
        self._seconds += seconds
        self._prepares += int(prepare)

    def end_step(self) -> tuple[int, int, float]:
        """``(track_calls, prepare_calls, flow_seconds)`` of the step, and reset the counters.

        ``flow_seconds`` is the added time plus the union of the call intervals.
        """
        seconds = self._seconds + union_seconds(self._track_intervals + self._warp_intervals)
        counts = (len(self._track_intervals), self._prepares, seconds)
        self._seconds = 0.0
        self._prepares = 0
        return counts

    def reset(self) -> None:
        """Start a new sequence: no time, no calls counted."""
        self.begin_step()
        self._seconds = 0.0

    def close(self) -> None:
        """Release the worker threads."""
        for pool in (self._executor, self._beside):
            if pool is not None:
                pool.shutdown(wait=True)
        self._executor = self._beside = None


def union_seconds(intervals: Sequence[tuple[float, float]]) -> float:
    """Total length of the union of ``(start, end)`` time intervals, seconds."""
    total, reach = 0.0, -np.inf
    for start, end in sorted(intervals):
        if end > reach:
            total += end - max(start, reach)
            reach = end
    return total
