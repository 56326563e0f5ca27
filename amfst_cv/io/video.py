"""Frame sources (video files, image folders, stereo pairs) and an atomic mp4 writer.

Reading
-------
:func:`open_frames` validates an input and returns a :class:`FrameSource`, a
re-iterable stream of frames that never holds the whole video in memory::

    src = open_frames("clip.mp4")                          # mono video file
    src = open_frames("frames/")                           # folder of images, sorted by name
    src = open_frames("left.mp4", right="right.mp4")       # stereo, two files
    src = open_frames("sbs.mp4", sbs=True)                 # stereo, one side-by-side file
    src = open_frames("clip.mp4", start_frame=10, end_frame=50)

    src.fps, src.size_wh, src.n_frames, src.is_stereo, src.frame_indices
    for frame in src: ...                  # mono: BGR uint8 (H, W, 3)
    for left, right in src: ...            # stereo: two BGR uint8 (H, W, 3)
    first = src.first()                    # the first selected frame (or pair)

Every ``for`` loop over the source re-opens the input and streams from
``start_frame``; iterating twice costs two decodes, never memory.

Conventions and decisions
-------------------------
- Frames are BGR uint8 ``(H, W, 3)``, as OpenCV reads them (grey images in a
  folder are converted to BGR). ``size_wh`` is ``(W, H)`` of *one view*: for a
  side-by-side video that is half the file's width.
- Frame selection follows Python slices: ``start_frame`` is the first frame
  read, ``end_frame`` is *exclusive* (``None`` = to the end), so
  ``n_frames = end_frame - start_frame`` and ``frame_indices`` are the
  original indices ``start_frame, ..., end_frame - 1``. A selection outside the
  input, or an empty one, is an :class:`~amfst_cv.errors.InputError`.
- Frames before ``start_frame`` are skipped with ``grab()`` (decode without
  conversion), not with ``CAP_PROP_POS_FRAMES``, whose seek is inexact for
  inter-frame codecs such as H.264.
- Side-by-side: the left view is the left half (SurgT layout). An odd width is
  an :class:`InputError` (the halves would differ by one column).
- Two-file stereo: the views must have the same size and the same frame count
  (container metadata) or it is an :class:`InputError`; if one stream ends
  before the other while reading, that is an :class:`InputError` too.
- Image folders: files with a known image suffix (``IMAGE_SUFFIXES``), sorted
  by name; the first and the last image are decoded at open time (size check),
  and every frame is checked against the first while streaming, so mixed sizes
  raise :class:`InputError` naming the offending file (OpenCV cannot read an
  image's size without decoding it, and decoding a whole folder twice would
  double the cost of a run). A folder has no frame rate; ``fps`` is
  ``fallback_fps``. A video whose container reports no frame rate gets
  ``fallback_fps`` as well.
- The frame count of a video file comes from its container
  (``CAP_PROP_FRAME_COUNT``), which for some containers is an estimate
  (duration x frame rate). When reading *to the end* (``end_frame=None``), a
  stream that decodes fewer frames simply ends there, with a logged warning
  (``n_frames`` was then an over-estimate); with an explicit ``end_frame`` the
  user asked for frames that do not decode, and that is an
  :class:`InputError` (a truncated or corrupt file). Two-file stereo views that
  end at different frames are an :class:`InputError` in both cases.

Writing
-------
:class:`AtomicVideoWriter` writes an mp4 (``cv.VideoWriter``, FourCC
``mp4v``, MPEG-4 Part 2, which OpenCV's bundled FFmpeg encodes without extra
codecs) to a temporary name beside the final one and renames it on a clean
close (:func:`amfst_cv.io.atomic.atomic_write_path`); on an exception the
temporary file is removed and an existing file under the final name is left
untouched::

    with AtomicVideoWriter("out/annotated.mp4", fps=25.0, size_wh=(640, 512)) as vw:
        for frame in frames:
            vw.write(frame)           # BGR uint8 (512, 640, 3)
"""
from __future__ import annotations

import contextlib
import fnmatch
import logging
import math
import os
import re
from pathlib import Path
from typing import Iterator, Sequence

import cv2 as cv
import numpy as np

from ..errors import InputError
from .atomic import atomic_write_path

__all__ = ["FrameSource", "open_frames", "AtomicVideoWriter", "IMAGE_SUFFIXES", "DEFAULT_FALLBACK_FPS",
           "list_image_files", "name_pattern"]

log = logging.getLogger(__name__)

#: File suffixes (lower case) read as images when INPUT is a folder.
IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm",
                                   ".pnm")

#: Frame rate, frames/s, given to image folders and to videos whose container has none.
DEFAULT_FALLBACK_FPS: float = 25.0

#: FourCC of the mp4 writer (MPEG-4 Part 2; encodable by OpenCV's bundled FFmpeg).
MP4_FOURCC: str = "mp4v"


def name_pattern(name: str) -> str:
    """A file name with every run of digits replaced by ``*`` (``frame_561_endo.png`` -> ``frame_*_endo.png``)."""
    return re.sub(r"[0-9]+", "*", name)


def list_image_files(folder: str | os.PathLike, glob: str | None = None) -> list[Path]:
    """Image files of ``folder`` (suffix in :data:`IMAGE_SUFFIXES`), sorted by name.

    Parameters
    ----------
    folder : path-like
    glob : str, optional
        Shell pattern the file names must match (``"*_endo.png"``). Without it
        the folder's *dominant* name pattern is taken: names are grouped by
        :func:`name_pattern` and the largest group wins (ties: the shortest
        pattern, then the first in order), so a folder holding frames beside
        their masks (``frame_1_endo.png``, ``frame_1_endo_mask.png``, ...)
        yields the frames only. Skipped files are logged.

    Raises
    ------
    InputError
        No image file is left.
    """
    folder = Path(folder)
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise InputError(f"image folder {folder} holds no image files ({', '.join(IMAGE_SUFFIXES)})")
    if glob is not None:
        chosen = [p for p in files if fnmatch.fnmatchcase(p.name, glob)]
        if not chosen:
            raise InputError(f"image folder {folder}: no image file matches --glob {glob!r}")
        what = f"--glob {glob!r}"
    else:
        groups: dict[str, list[Path]] = {}
        for p in files:
            groups.setdefault(name_pattern(p.name), []).append(p)
        what, chosen = min(groups.items(), key=lambda kv: (-len(kv[1]), len(kv[0]), kv[0]))
        what = f"the dominant name pattern {what!r}"
    if len(chosen) < len(files):
        log.warning("image folder %s: took %d images matching %s, skipped %d other image(s) (choose with --glob)",
                    folder, len(chosen), what, len(files) - len(chosen))
    return chosen


# ----------------------------------------------------------------------------------------------------------
# single-stream readers (internal): a video file or an image folder, full frames, no selection
# ----------------------------------------------------------------------------------------------------------

class _VideoFileStream:
    """One video file opened with cv.VideoCapture; metadata read and frame 0 decoded at construction."""

    def __init__(self, path: Path, *, fallback_fps: float) -> None:
        self.path = path
        cap = cv.VideoCapture(str(path))
        try:
            if not cap.isOpened():
                raise InputError(f"cannot read video {path}: OpenCV could not open it")
            ok, frame = cap.read()
            if not ok or frame is None:
                raise InputError(f"cannot read video {path}: no frame could be decoded")
            count = int(round(cap.get(cv.CAP_PROP_FRAME_COUNT)))
            fps = float(cap.get(cv.CAP_PROP_FPS))
        finally:
            cap.release()
        if count <= 0:
            raise InputError(f"cannot read video {path}: the container reports no frame count")
        self.n_total = count
        self.fps = fps if math.isfinite(fps) and fps > 0 else fallback_fps
        self.shape = frame.shape
        self.size_wh = (int(frame.shape[1]), int(frame.shape[0]))

    def frames(self, start: int, stop: int, *, allow_short: bool = False) -> Iterator[np.ndarray]:
        cap = cv.VideoCapture(str(self.path))
        try:
            if not cap.isOpened():
                raise InputError(f"cannot read video {self.path}: OpenCV could not open it")
            for index in range(start):
                if not cap.grab():
                    raise InputError(f"video {self.path} ended at frame {index}, before start frame {start}")
            for index in range(start, stop):
                ok, frame = cap.read()
                if not ok or frame is None:
                    if allow_short:
                        log.warning("video %s ended at frame %d; its container reported %d frames",
                                    self.path, index, self.n_total)
                        return
                    raise InputError(f"video {self.path} ended at frame {index}, but its container reports "
                                     f"{self.n_total} frames (truncated or corrupt file?)")
                yield frame
        finally:
            cap.release()


class _ImageFolderStream:
    """A folder of images sorted by name; the first and the last decoded at construction (size check)."""

    def __init__(self, folder: Path, *, fallback_fps: float, glob: str | None = None) -> None:
        self.path = folder
        self.files = list_image_files(folder, glob)
        self.n_total = len(self.files)
        self.fps = fallback_fps
        first = self._read(0)
        self.shape = first.shape
        self.size_wh = (int(first.shape[1]), int(first.shape[0]))
        if self.n_total > 1:
            self._check(self._read(self.n_total - 1), self.n_total - 1)

    def _read(self, index: int) -> np.ndarray:
        path = self.files[index]
        frame = cv.imread(str(path), cv.IMREAD_COLOR)
        if frame is None:
            raise InputError(f"cannot read image {path}")
        return frame

    def _check(self, frame: np.ndarray, index: int) -> None:
        if frame.shape != self.shape:
            raise InputError(
                f"image folder {self.path} has mixed sizes: {self.files[index].name} is "
                f"{frame.shape[1]}x{frame.shape[0]}, {self.files[0].name} is {self.size_wh[0]}x{self.size_wh[1]}")

    def frames(self, start: int, stop: int, *, allow_short: bool = False) -> Iterator[np.ndarray]:
        # a folder's count is exact: allow_short changes nothing
        for index in range(start, stop):
            frame = self._read(index)
            self._check(frame, index)
            yield frame


def _open_stream(path: str | os.PathLike, role: str, *, fallback_fps: float, glob: str | None = None):
    p = Path(path)
    if not p.exists():
        raise InputError(f"{role} {p} does not exist")
    if p.is_dir():
        return _ImageFolderStream(p, fallback_fps=fallback_fps, glob=glob)
    if not os.access(p, os.R_OK):
        raise InputError(f"{role} {p} is not readable (permission denied)")
    return _VideoFileStream(p, fallback_fps=fallback_fps)


# ----------------------------------------------------------------------------------------------------------
# public frame source
# ----------------------------------------------------------------------------------------------------------

class FrameSource:
    """A validated, re-iterable stream of mono frames or stereo pairs. Build it with :func:`open_frames`.

    Attributes
    ----------
    fps : float
        Frames per second (container value, or the fallback).
    size_wh : (int, int)
        Width and height in pixels of one view (half the file's width for side-by-side input).
    n_frames : int
        Number of selected frames, ``end_frame - start_frame`` (from the container's count;
        see the module docstring for streams that end earlier).
    n_total : int
        Number of frames in the input before selection.
    start_frame, end_frame : int
        Selection, original frame indices, ``end_frame`` exclusive.
    is_stereo : bool
        True for two-file or side-by-side input; iteration then yields ``(left, right)`` pairs.
    layout : {"mono", "two-files", "side-by-side"}
    """

    def __init__(self, left, right, *, sbs: bool, start_frame: int, end_frame: int, to_end: bool = False) -> None:
        self._left = left
        self._right = right
        self._sbs = sbs
        self.n_total = int(left.n_total)
        self.start_frame = int(start_frame)
        self.end_frame = int(end_frame)
        self.n_frames = self.end_frame - self.start_frame
        self._to_end = bool(to_end)
        self.fps = float(left.fps)
        self.is_stereo = sbs or right is not None
        self.layout = "side-by-side" if sbs else ("two-files" if right is not None else "mono")
        w, h = left.size_wh
        self.size_wh = (w // 2, h) if sbs else (w, h)
        self.input_paths = tuple(str(s.path) for s in (left, right) if s is not None)

    @property
    def shape_hw(self) -> tuple[int, int]:
        """``(H, W)`` of one view, pixels."""
        return (self.size_wh[1], self.size_wh[0])

    @property
    def frame_indices(self) -> np.ndarray:
        """Original indices of the selected frames, int64 ``(n_frames,)``."""
        return np.arange(self.start_frame, self.end_frame, dtype=np.int64)

    def __len__(self) -> int:
        return self.n_frames

    def __iter__(self) -> Iterator:
        left_frames = self._left.frames(self.start_frame, self.end_frame, allow_short=self._to_end)
        if self._sbs:
            half = self.size_wh[0]
            for frame in left_frames:
                # copies: the halves are contiguous arrays that later stages may modify freely
                yield frame[:, :half].copy(), frame[:, half:].copy()
        elif self._right is not None:
            right_frames = self._right.frames(self.start_frame, self.end_frame, allow_short=self._to_end)
            yield from _zip_strict(left_frames, right_frames, self._left.path, self._right.path)
        else:
            yield from left_frames

    def first(self):
        """The first selected frame (mono) or ``(left, right)`` pair (stereo)."""
        iterator = iter(self)
        try:
            return next(iterator)
        finally:
            iterator.close()

    def describe(self) -> dict:
        """JSON-serialisable summary (for reports)."""
        return {"inputs": list(self.input_paths), "layout": self.layout, "fps": self.fps,
                "size_wh": list(self.size_wh), "n_total": self.n_total, "start_frame": self.start_frame,
                "end_frame": self.end_frame, "n_frames": self.n_frames}

    def __repr__(self) -> str:
        return (f"FrameSource({', '.join(self.input_paths)}, layout={self.layout}, size_wh={self.size_wh}, "
                f"frames={self.start_frame}:{self.end_frame}, fps={self.fps:g})")


def _zip_strict(left: Iterator, right: Iterator, left_path, right_path) -> Iterator[tuple]:
    try:
        for index, frame_l in enumerate(left):
            try:
                frame_r = next(right)
            except StopIteration:
                raise InputError(f"right view {right_path} ended before left view {left_path} "
                                 f"(after {index} selected frames)") from None
            if frame_r.shape != frame_l.shape:
                raise InputError(f"left and right views differ in size at selected frame {index}: "
                                 f"{frame_l.shape[1]}x{frame_l.shape[0]} vs {frame_r.shape[1]}x{frame_r.shape[0]}")
            yield frame_l, frame_r
        if next(right, None) is not None:
            raise InputError(f"left view {left_path} ended before right view {right_path}")
    finally:
        left.close()
        right.close()


def open_frames(
    input: str | os.PathLike,
    *,
    right: str | os.PathLike | None = None,
    sbs: bool = False,
    start_frame: int = 0,
    end_frame: int | None = None,
    fallback_fps: float = DEFAULT_FALLBACK_FPS,
    glob: str | None = None,
) -> FrameSource:
    """Open and validate a video file or image folder, mono or stereo.

    Parameters
    ----------
    input : path-like
        Video file or folder of images (sorted by name). For stereo, the left view.
    right : path-like, optional
        Right view (video file or image folder) for two-file stereo.
    sbs : bool
        ``input`` holds both views side by side (left half = left view).
    start_frame : int
        First frame to read (0-based, original index).
    end_frame : int, optional
        One past the last frame to read (exclusive); ``None`` = to the end.
    fallback_fps : float
        Frames/s for image folders and for videos without a frame rate.
    glob : str, optional
        Image folders: shell pattern of the frame file names (default: the
        folder's dominant name pattern, :func:`list_image_files`).

    Returns
    -------
    FrameSource

    Raises
    ------
    InputError
        Missing or unreadable input, empty folder, image folder with mixed sizes
        (first/last at open, the rest while reading), odd side-by-side width, left and
        right of different sizes or frame counts, frame selection outside the input.
    ValueError, TypeError
        Contradictory or mistyped arguments (``right`` with ``sbs``, non-int frame numbers).
    """
    if right is not None and sbs:
        raise ValueError("give either right= (two-file stereo) or sbs=True (side-by-side), not both")
    for name, value in (("start_frame", start_frame), ("end_frame", end_frame)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer))):
            raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if not (isinstance(fallback_fps, (int, float)) and math.isfinite(fallback_fps) and fallback_fps > 0):
        raise ValueError(f"fallback_fps must be a positive number, got {fallback_fps!r}")

    left = _open_stream(input, "video" if right is None and not sbs else "left video", fallback_fps=fallback_fps,
                        glob=glob)
    if sbs and left.size_wh[0] % 2 != 0:
        raise InputError(f"side-by-side video {left.path} has an odd width ({left.size_wh[0]} px); "
                         f"it cannot be split into two equal views")
    right_stream = None
    if right is not None:
        right_stream = _open_stream(right, "right video", fallback_fps=fallback_fps, glob=glob)
        if right_stream.size_wh != left.size_wh:
            raise InputError(
                f"left and right views differ in size: {left.path} is {left.size_wh[0]}x{left.size_wh[1]}, "
                f"{right_stream.path} is {right_stream.size_wh[0]}x{right_stream.size_wh[1]}")
        if right_stream.n_total != left.n_total:
            raise InputError(f"left and right views differ in length: {left.path} has {left.n_total} frames, "
                             f"{right_stream.path} has {right_stream.n_total}")

    n_total = left.n_total
    start = int(start_frame)
    stop = n_total if end_frame is None else int(end_frame)
    if not 0 <= start < n_total:
        raise InputError(f"start frame {start} is outside the input's {n_total} frames (0..{n_total - 1})")
    if stop > n_total:
        raise InputError(f"end frame {stop} is beyond the input's {n_total} frames (end is exclusive, at most "
                         f"{n_total})")
    if stop <= start:
        raise InputError(f"end frame {stop} must be greater than start frame {start} (end is exclusive)")
    source = FrameSource(left, right_stream, sbs=sbs, start_frame=start, end_frame=stop, to_end=end_frame is None)
    log.debug("opened %r", source)
    return source


# ----------------------------------------------------------------------------------------------------------
# atomic mp4 writer
# ----------------------------------------------------------------------------------------------------------

class AtomicVideoWriter:
    """Write an mp4 video atomically: temporary name while writing, renamed on a clean close.

    Parameters
    ----------
    path : path-like
        Final file name (``.mp4``); its folder must exist.
    fps : float
        Frames per second, > 0.
    size_wh : (int, int)
        Frame width and height, pixels; every written frame must be BGR uint8 ``(H, W, 3)``.
    fourcc : str
        Four-character codec code (default :data:`MP4_FOURCC`).

    Notes
    -----
    Use it as a context manager: a clean exit calls :meth:`close` (release + rename), an
    exception calls :meth:`abort` (release + delete the temporary file). Outside a ``with``
    block, call :meth:`open` first and exactly one of :meth:`close` / :meth:`abort`.
    """

    def __init__(self, path: str | os.PathLike, *, fps: float, size_wh: Sequence[int], fourcc: str = MP4_FOURCC):
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        if len(size_wh) != 2 or any(int(v) != v or v < 2 for v in size_wh):
            raise ValueError(f"size_wh must be two ints >= 2 (width, height), got {tuple(size_wh)!r}")
        if not isinstance(fourcc, str) or len(fourcc) != 4:
            raise ValueError(f"fourcc must be a 4-character str, got {fourcc!r}")
        self.path = Path(path)
        self.fps = float(fps)
        self.size_wh = (int(size_wh[0]), int(size_wh[1]))
        self.fourcc = fourcc
        self.n_written = 0
        self._stack: contextlib.ExitStack | None = None
        self._writer: cv.VideoWriter | None = None
        self._tmp: Path | None = None

    def open(self) -> "AtomicVideoWriter":
        """Open the temporary file for writing."""
        if self._stack is not None:
            raise RuntimeError(f"video writer for {self.path} is already open")
        stack = contextlib.ExitStack()
        tmp = stack.enter_context(atomic_write_path(self.path, suffix=".mp4"))
        writer = cv.VideoWriter(str(tmp), cv.VideoWriter_fourcc(*self.fourcc), self.fps, self.size_wh)
        if not writer.isOpened():
            stack.__exit__(RuntimeError, RuntimeError("open failed"), None)
            raise RuntimeError(f"OpenCV cannot open a {self.fourcc!r} video writer for {self.path}")
        self._stack, self._writer, self._tmp = stack, writer, tmp
        return self

    def write(self, frame: np.ndarray) -> None:
        """Append one frame, BGR uint8 ``(H, W, 3)`` with ``(W, H) == size_wh``."""
        if self._writer is None:
            raise RuntimeError(f"video writer for {self.path} is not open")
        w, h = self.size_wh
        if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.shape != (h, w, 3):
            got = (frame.shape, frame.dtype) if isinstance(frame, np.ndarray) else type(frame).__name__
            raise ValueError(f"frame must be uint8 of shape {(h, w, 3)}, got {got}")
        self._writer.write(frame)
        self.n_written += 1

    def close(self) -> None:
        """Finish the file and move it onto the final name."""
        if self._stack is None:
            raise RuntimeError(f"video writer for {self.path} is not open")
        stack, writer, tmp = self._stack, self._writer, self._tmp
        self._stack = self._writer = self._tmp = None
        writer.release()
        if self.n_written == 0 or tmp.stat().st_size == 0:
            err = RuntimeError(f"video {self.path}: no frames were written")
            stack.__exit__(type(err), err, None)
            raise err
        stack.close()  # renames the temporary file onto the final name

    def abort(self) -> None:
        """Discard the temporary file; the final name is left as it was."""
        if self._stack is None:
            return
        stack, writer = self._stack, self._writer
        self._stack = self._writer = self._tmp = None
        writer.release()
        err = RuntimeError("aborted")
        stack.__exit__(type(err), err, None)

    def __enter__(self) -> "AtomicVideoWriter":
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
