"""Sinks of the per-frame loop: where each :class:`~amfst_cv.pipeline.FrameResult` goes.

The protocol is three methods: ``write(result)`` per frame, ``close()`` once
at the end (files appear under their final names), ``abort()`` on failure
(nothing half-written is left). Every sink holds O(1) frames, so memory does
not grow with the video's length:

:class:`TracksSink`
    ``tracks.npz`` / ``tracks.csv`` through
    :class:`~amfst_cv.io.stream.TracksStreamWriter` (rows spooled to disk as
    they come).
:class:`VideoSink`
    The annotated H.264 video (:class:`~amfst_cv.io.annotate.TrackAnnotator`
    and :class:`~amfst_cv.io.video.AtomicVideoWriter`).
:class:`CallbackSink`
    Any per-frame callable (the report's decision recorder, a progress bar).
:class:`ThreadedSink`
    Runs another sink's ``write`` in its own thread behind a bounded queue,
    in order; an error there is raised in the loop at the next ``write`` or
    at ``close``.

:func:`aborting` scopes a sink to a ``with`` block: the block writes and closes
it, and the sink is aborted if the block raises.
"""
from __future__ import annotations

import contextlib
import queue
import threading
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

__all__ = ["TracksSink", "VideoSink", "CallbackSink", "ThreadedSink", "aborting"]


class TracksSink:
    """Stream tracks to ``tracks.npz`` / ``tracks.csv`` in ``folder``.

    Parameters
    ----------
    folder : path-like
        Existing output folder.
    query_xy : numpy.ndarray, shape (N, 2), float32, pixels
    query_frame : int, keyword-only
        Video index of the query frame.
    xyz : callable, keyword-only
        ``xyz(result) -> (N, 3) float32 mm`` per frame (calibrated stereo), or None.
    npz_name, csv_name : str or None, keyword-only
        File names (None: not written).
    """

    def __init__(self, folder, query_xy, *, query_frame: int = 0,
                 xyz: Callable[[Any], np.ndarray] | None = None,
                 npz_name: str | None = "tracks.npz", csv_name: str | None = "tracks.csv") -> None:
        from ..io.stream import TracksStreamWriter

        self._xyz = xyz
        self.writer = TracksStreamWriter(folder, query_xy, query_frame=query_frame, npz_name=npz_name,
                                         csv_name=csv_name, with_xyz=xyz is not None)

    @property
    def n_frames(self) -> int:
        return self.writer.n_frames

    def write(self, result) -> None:
        step = result.step
        xyz = None if self._xyz is None else self._xyz(result)
        self.writer.append(result.index, step.positions_xy, step.visible, step.epe_px, result.source_frame_video,
                           xyz)

    def close(self, *, meta: dict | None = None, query_xy_input: np.ndarray | None = None) -> dict[str, Path]:
        """Finalise: write the files atomically (``meta`` replaces the description given so far)."""
        return self.writer.finalize(meta=meta, query_xy_input=query_xy_input)

    def abort(self) -> None:
        self.writer.abort()


class VideoSink:
    """Draw each frame's tracks and append it to an H.264 video written atomically at ``path``.

    Parameters
    ----------
    path : path-like
    fps : float
    size_wh : (int, int), keyword-only
        Frame size; given, the file is opened now (every output exists before
        the loop starts), else at the first frame.
    style : AnnotationStyle, keyword-only
    crf, preset : int, str, keyword-only
        libx264 quality and speed (default :data:`~amfst_cv.io.video.REVIEW_H264_CRF` and
        :data:`~amfst_cv.io.video.REVIEW_H264_PRESET`: a review video, cheap to encode).
    """

    def __init__(self, path, fps: float, *, size_wh: tuple[int, int] | None = None, style=None,
                 crf: int | None = None, preset: str | None = None) -> None:
        from ..io.annotate import TrackAnnotator
        from ..io.video import REVIEW_H264_CRF, REVIEW_H264_PRESET

        self.path = Path(path)
        self.fps = float(fps)
        self.crf = REVIEW_H264_CRF if crf is None else crf
        self.preset = REVIEW_H264_PRESET if preset is None else preset
        self.annotator = TrackAnnotator(style=style)
        self._writer = None
        self.frames_written = 0
        if size_wh is not None:
            self._open(size_wh)

    def _open(self, size_wh: tuple[int, int]) -> None:
        from ..io.video import AtomicVideoWriter

        # open() removes its temporary file itself when it fails (a signal or a codec error)
        self._writer = AtomicVideoWriter(self.path, fps=self.fps, size_wh=size_wh, crf=self.crf,
                                         preset=self.preset).open()

    def write(self, result) -> None:
        if self._writer is None:
            h, w = result.frame.shape[:2]
            self._open((w, h))
        step = result.step
        self._writer.write(self.annotator.draw(result.frame, step.positions_xy, step.visible, mask=result.mask,
                                               frame_index=result.index))
        self.frames_written += 1

    def close(self) -> None:
        if self._writer is None:
            raise ValueError("no frame was written: there is no video to close")
        self._writer.close()
        self._writer = None

    def abort(self) -> None:
        if self._writer is not None:
            self._writer.abort()
            self._writer = None


class CallbackSink:
    """Call ``fn(result)`` for every frame (``close``/``abort`` do nothing)."""

    def __init__(self, fn: Callable[[Any], None]) -> None:
        self.fn = fn

    def write(self, result) -> None:
        self.fn(result)

    def close(self) -> None:
        pass

    def abort(self) -> None:
        pass


_STOP = object()


class _Aborted(Exception):
    """Marks a threaded sink whose queued frames are to be dropped."""


class ThreadedSink:
    """Run ``sink.write`` in a worker thread, in order, at most ``depth`` results behind the loop.

    Parameters
    ----------
    sink : object with ``write``, ``close``, ``abort``
    depth : int, keyword-only
        Queue size: the loop blocks when the worker is this far behind.
    """

    def __init__(self, sink, *, depth: int = 4) -> None:
        if isinstance(depth, bool) or not isinstance(depth, int) or depth < 1:
            raise ValueError(f"depth must be an int >= 1, got {depth!r}")
        self.sink = sink
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name=f"amfst-{type(sink).__name__}", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            if self._error is None:
                try:
                    self.sink.write(item)
                except BaseException as exc:  # re-raised in the loop's thread
                    self._error = exc

    def _raise(self) -> None:
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def write(self, result) -> None:
        self._raise()
        self._queue.put(result)

    def _join(self) -> None:
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join()

    def close(self, **kwargs):
        """Wait for the queued frames, then close the inner sink (its return value is returned)."""
        self._join()
        self._raise()
        return self.sink.close(**kwargs)

    def abort(self) -> None:
        """Drop the queued frames (the worker skips them) and abort the inner sink."""
        self._error = _Aborted()
        self._join()
        self._error = None
        self.sink.abort()


@contextlib.contextmanager
def aborting(sink) -> Iterator[Any]:
    """``with aborting(sink) as s:`` the block writes to and closes ``s``; ``s.abort()`` if it raises.

    Any exception (a signal's ``KeyboardInterrupt`` included) aborts the sink, so nothing
    half-written is left, and is raised again. ``abort`` after a successful ``close`` must do
    nothing (every sink here is so), since the block may fail after closing it.
    """
    try:
        yield sink
    except BaseException:
        sink.abort()
        raise
