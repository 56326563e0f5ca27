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
:class:`AtomicVideoWriter` writes an mp4 to a temporary name beside the final
one and renames it on a clean close
(:func:`amfst_cv.io.atomic.atomic_write_path`); on an exception the temporary
file is removed and an existing file under the final name is left untouched::

    with AtomicVideoWriter("out/annotated.mp4", fps=25.0, size_wh=(640, 512)) as vw:
        for frame in frames:
            vw.write(frame)           # BGR uint8 (512, 640, 3)

The default is H.264 through PyAV (``libx264``, ``yuv420p``,
``movflags=+faststart``), which browsers and slide tools play; an odd width or
height is padded by one replicated column/row (``yuv420p`` needs even sizes).
OpenCV's MPEG-4 Part 2 writer is there on request only (``codec="mp4v"``, or
``fourcc=`` for any other OpenCV FourCC): without PyAV, H.264 raises
:class:`~amfst_cv.errors.MissingDependencyError` rather than silently writing
another codec.
"""
from __future__ import annotations

import contextlib
import fnmatch
import logging
import math
import os
import re
from fractions import Fraction
from pathlib import Path
from typing import Iterator, Sequence

import cv2 as cv
import numpy as np

from ..errors import InputError, MissingDependencyError
from .atomic import atomic_write_path

__all__ = ["FrameSource", "open_frames", "AtomicVideoWriter", "IMAGE_SUFFIXES", "DEFAULT_FALLBACK_FPS",
           "list_image_files", "name_pattern", "h264_encoder_name", "DEFAULT_VIDEO_CODEC", "VIDEO_CODECS"]

log = logging.getLogger(__name__)

#: File suffixes (lower case) read as images when INPUT is a folder.
IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm",
                                   ".pnm")

#: Frame rate, frames/s, given to image folders and to videos whose container has none.
DEFAULT_FALLBACK_FPS: float = 25.0

#: FourCC of OpenCV's mp4 writer, ``AtomicVideoWriter(codec="mp4v")`` (MPEG-4 Part 2; browsers do not play it).
MP4_FOURCC: str = "mp4v"

#: Codec of :class:`AtomicVideoWriter` by default: H.264 through PyAV (browsers play it).
DEFAULT_VIDEO_CODEC: str = "h264"

#: ``codec`` values of :class:`AtomicVideoWriter`: H.264 (PyAV) or MPEG-4 Part 2 (OpenCV).
VIDEO_CODECS: tuple[str, ...] = ("h264", MP4_FOURCC)

#: PyAV encoders tried for H.264, in order (``h264`` is FFmpeg's default H.264 encoder of the build).
H264_ENCODERS: tuple[str, ...] = ("libx264", "h264")

#: libx264 constant rate factor (18 ~ visually lossless, 23 = x264's default) and speed preset.
H264_CRF: int = 20
H264_PRESET: str = "veryfast"

#: libx264 settings of the annotated review videos (``pipeline.VideoSink``: ``amfst track``'s
#: ``annotated.mp4``, ``amfst segment``'s overlay). Marks drawn on a frame compress poorly: on the
#: apple clip (1296x720, 3397 trails) ``veryfast`` at crf 20 took 57 CPU ms a frame, more than the
#: tracker. ``ultrafast`` at crf 23 took 12 ms with the same PSNR (29.1 against 28.9 dB) and 1.4x
#: the bytes; on a 640x512 synthetic clip with 1140 trails 5.8 against 18.3 ms, 28.6 against 29.4 dB,
#: 1.5x the bytes. Clips written as data (``amfst synth``) keep :data:`H264_CRF` / :data:`H264_PRESET`.
REVIEW_H264_CRF: int = 23
REVIEW_H264_PRESET: str = "ultrafast"

# FFmpeg's AVColorSpace / AVColorRange values written into the H.264 stream (what OpenCV's I420 conversion does)
_AVCOL_SPC_SMPTE170M = 6   # BT.601 matrix
_AVCOL_RANGE_MPEG = 1      # limited ("tv") range, Y 16..235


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
    if not str(path).strip():
        raise InputError(f"the {role} path is empty (''): give a video file or an image folder")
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

def _import_av():
    """PyAV, or :class:`MissingDependencyError` saying how to install it."""
    try:
        import av
    except ImportError as exc:
        raise MissingDependencyError(
            "writing H.264 video needs PyAV: pip install 'av>=12' (a dependency of amfst_cv; its wheels bundle "
            "FFmpeg with libx264), or choose OpenCV's MPEG-4 Part 2 writer with codec='mp4v'") from exc
    return av


def h264_encoder_name() -> str:
    """Name of the H.264 encoder PyAV will use: ``libx264`` if its FFmpeg has it, else FFmpeg's ``h264`` default.

    Raises
    ------
    MissingDependencyError
        PyAV is not installed, or its FFmpeg has no H.264 encoder.
    """
    av = _import_av()
    for name in H264_ENCODERS:
        try:
            return av.codec.Codec(name, "w").name
        except Exception:  # noqa: BLE001 - PyAV raises UnknownCodecError (or ValueError in older versions)
            continue
    raise MissingDependencyError(
        f"PyAV {av.__version__} has no H.264 encoder (tried {', '.join(H264_ENCODERS)}); install a PyAV wheel "
        f"from PyPI (pip install --force-reinstall 'av>=12'), whose FFmpeg includes libx264, or choose "
        f"codec='mp4v'")


class AtomicVideoWriter:
    """Write an mp4 video atomically: temporary name while writing, renamed on a clean close.

    Parameters
    ----------
    path : path-like
        Final file name (``.mp4``); its folder must exist.
    fps : float
        Frames per second, > 0.
    size_wh : (int, int)
        Frame width and height, pixels, >= 2; every written frame must be BGR uint8 ``(H, W, 3)``.
    codec : {"h264", "mp4v"}, optional
        ``"h264"`` (default): H.264 through PyAV (:func:`h264_encoder_name`: ``libx264``), pixel format
        ``yuv420p``, ``movflags=+faststart`` (the index, ``moov``, before the data, ``mdat``), so that
        browsers and slide tools play the file and can start before it is fully loaded.
        ``"mp4v"``: OpenCV's ``cv.VideoWriter`` with FourCC ``mp4v`` (MPEG-4 Part 2; browsers do not play it).
    fourcc : str, optional
        OpenCV's writer with this four-character code (``"mp4v"``, ``"MJPG"``, ...); give either ``codec`` or
        ``fourcc``, not both.
    crf, preset : int, str
        libx264 quality (constant rate factor, 0 = lossless .. 51; default :data:`H264_CRF`) and speed preset
        (default :data:`H264_PRESET`). Ignored by the OpenCV writer.

    Raises
    ------
    MissingDependencyError
        ``codec="h264"`` and PyAV is not installed (or has no H.264 encoder). There is no fallback to another
        codec: ask for ``codec="mp4v"`` explicitly.

    Notes
    -----
    - Odd sizes (H.264, ``yuv420p``): chroma is stored at half resolution, so the encoded width and height
      must be even. An odd ``size_wh`` is accepted; each frame is padded by one pixel on the right and/or at
      the bottom, replicating its last column/row, and the file is ``encoded_size_wh`` (``size_wh`` rounded
      up to even). Pixel coordinates are unchanged (the padding is after the last column/row); a reader sees
      the extra column/row.
    - Colour: BGR -> YUV 4:2:0 with OpenCV's BT.601 limited-range conversion (``cv.COLOR_BGR2YUV_I420``;
      FFmpeg's default swscale path rounds grey levels down by up to 3), tagged in the stream as BT.601
      (``smpte170m``) matrix, limited (``tv``) range.
    - Use it as a context manager: a clean exit calls :meth:`close` (flush + rename), an exception calls
      :meth:`abort` (close + delete the temporary file). Outside a ``with`` block, call :meth:`open` first
      and exactly one of :meth:`close` / :meth:`abort`.

    Attributes
    ----------
    codec : str
        ``"h264"``, or the FourCC of the OpenCV writer.
    backend : {"pyav", "opencv"}
    encoder : str or None
        FFmpeg encoder name (``"libx264"``) for H.264; None for the OpenCV writer.
    encoded_size_wh : (int, int)
        Size of the frames in the file (``size_wh``, rounded up to even for H.264).
    n_written : int
        Frames written so far.
    """

    def __init__(self, path: str | os.PathLike, *, fps: float, size_wh: Sequence[int], codec: str | None = None,
                 fourcc: str | None = None, crf: int | None = None, preset: str | None = None):
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        if len(size_wh) != 2 or any(int(v) != v or v < 2 for v in size_wh):
            raise ValueError(f"size_wh must be two ints >= 2 (width, height), got {tuple(size_wh)!r}")
        if codec is not None and fourcc is not None:
            raise ValueError(f"give codec ({codec!r}) or fourcc ({fourcc!r}), not both")
        if fourcc is not None and (not isinstance(fourcc, str) or len(fourcc) != 4):
            raise ValueError(f"fourcc must be a 4-character str, got {fourcc!r}")
        if codec is None:
            codec = DEFAULT_VIDEO_CODEC if fourcc is None else fourcc
        elif codec not in VIDEO_CODECS:
            raise ValueError(f"codec must be one of {', '.join(map(repr, VIDEO_CODECS))}, got {codec!r} "
                             f"(fourcc= selects any other OpenCV FourCC)")
        crf = H264_CRF if crf is None else crf
        preset = H264_PRESET if preset is None else preset
        if isinstance(crf, bool) or not isinstance(crf, (int, np.integer)) or not 0 <= crf <= 51:
            raise ValueError(f"crf must be an int in 0..51, got {crf!r}")
        if not isinstance(preset, str) or not preset:
            raise ValueError(f"preset must be a libx264 preset name (e.g. 'veryfast'), got {preset!r}")
        self.path = Path(path)
        self.fps = float(fps)
        self.size_wh = (int(size_wh[0]), int(size_wh[1]))
        self.codec = codec
        self.backend = "pyav" if codec == "h264" and fourcc is None else "opencv"
        self.fourcc = None if self.backend == "pyav" else codec
        self.crf, self.preset = int(crf), preset
        if self.backend == "pyav":
            self.encoder = h264_encoder_name()  # MissingDependencyError now, before any work
            self.encoded_size_wh = (self.size_wh[0] + self.size_wh[0] % 2, self.size_wh[1] + self.size_wh[1] % 2)
        else:
            self.encoder = None
            self.encoded_size_wh = self.size_wh
        self.n_written = 0
        self._stack: contextlib.ExitStack | None = None
        self._writer = None       # cv.VideoWriter (opencv)
        self._container = None    # av OutputContainer (pyav)
        self._stream = None       # its video stream
        self._tmp: Path | None = None

    @property
    def is_open(self) -> bool:
        return self._stack is not None

    def open(self) -> "AtomicVideoWriter":
        """Open the temporary file for writing."""
        if self._stack is not None:
            raise RuntimeError(f"video writer for {self.path} is already open")
        stack = contextlib.ExitStack()
        tmp = stack.enter_context(atomic_write_path(self.path, suffix=".mp4"))
        try:
            if self.backend == "pyav":
                self._open_pyav(tmp)
            else:
                self._open_opencv(tmp)
        except BaseException as exc:
            self._release(quiet=True)
            stack.__exit__(type(exc), exc, exc.__traceback__)  # removes the temporary file
            raise
        self._stack, self._tmp = stack, tmp
        return self

    def _open_opencv(self, tmp: Path) -> None:
        writer = cv.VideoWriter(str(tmp), cv.VideoWriter_fourcc(*self.codec), self.fps, self.size_wh)
        if not writer.isOpened():
            raise RuntimeError(f"OpenCV cannot open a {self.codec!r} video writer for {self.path}")
        self._writer = writer

    def _open_pyav(self, tmp: Path) -> None:
        av = _import_av()
        container = av.open(str(tmp), mode="w", format="mp4", container_options={"movflags": "+faststart"})
        self._container = container
        x264 = self.encoder == "libx264"
        stream = container.add_stream(self.encoder, rate=Fraction(self.fps).limit_denominator(1_000_000),
                                      options={"crf": str(self.crf), "preset": self.preset} if x264 else {})
        stream.width, stream.height = self.encoded_size_wh
        stream.pix_fmt = "yuv420p"
        cc = stream.codec_context
        cc.colorspace, cc.color_range = _AVCOL_SPC_SMPTE170M, _AVCOL_RANGE_MPEG
        if not x264:
            # another H.264 encoder (FFmpeg's default for "h264" in this build): no crf; about 0.15 bit/pixel
            w, h = self.encoded_size_wh
            cc.bit_rate = max(500_000, int(0.15 * w * h * self.fps))
            log.warning("video %s: PyAV has no libx264; H.264 encoder %s at %d bit/s", self.path, self.encoder,
                        cc.bit_rate)
        cc.open()  # bad settings fail here, not at the first frame
        self._stream = stream

    def write(self, frame: np.ndarray) -> None:
        """Append one frame, BGR uint8 ``(H, W, 3)`` with ``(W, H) == size_wh``."""
        if self._stack is None:
            raise RuntimeError(f"video writer for {self.path} is not open")
        w, h = self.size_wh
        if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.shape != (h, w, 3):
            got = (frame.shape, frame.dtype) if isinstance(frame, np.ndarray) else type(frame).__name__
            raise ValueError(f"frame must be uint8 of shape {(h, w, 3)}, got {got}")
        if self._writer is not None:
            self._writer.write(frame)
        else:
            self._encode(frame)
        self.n_written += 1

    def _encode(self, frame: np.ndarray) -> None:
        av = _import_av()
        (w, h), (we, he) = self.size_wh, self.encoded_size_wh
        if (we, he) != (w, h):
            frame = cv.copyMakeBorder(frame, 0, he - h, 0, we - w, cv.BORDER_REPLICATE)
        yuv = cv.cvtColor(frame, cv.COLOR_BGR2YUV_I420)  # (3H/2, W): Y, then U and V planes at half size
        picture = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
        picture.pts = self.n_written
        for packet in self._stream.encode(picture):
            self._container.mux(packet)

    def close(self) -> None:
        """Finish the file and move it onto the final name."""
        if self._stack is None:
            raise RuntimeError(f"video writer for {self.path} is not open")
        stack, tmp = self._stack, self._tmp
        self._stack = self._tmp = None
        try:
            if self.n_written == 0:
                raise RuntimeError(f"video {self.path}: no frames were written")
            if self._stream is not None:
                for packet in self._stream.encode(None):  # flush the encoder's delayed frames
                    self._container.mux(packet)
            self._release(quiet=False)  # the mp4 trailer (moved to the front: faststart)
            if tmp.stat().st_size == 0:
                raise RuntimeError(f"video {self.path}: no frames were written")
        except BaseException as exc:
            self._release(quiet=True)
            stack.__exit__(type(exc), exc, exc.__traceback__)
            raise
        stack.close()  # renames the temporary file onto the final name

    def abort(self) -> None:
        """Discard the temporary file; the final name is left as it was."""
        if self._stack is None:
            return
        stack = self._stack
        self._stack = self._tmp = None
        self._release(quiet=True)
        err = RuntimeError("aborted")
        stack.__exit__(type(err), err, None)

    def _release(self, *, quiet: bool) -> None:
        writer, container = self._writer, self._container
        self._writer = self._container = self._stream = None
        if writer is not None:
            writer.release()
        if container is not None:
            if quiet:
                with contextlib.suppress(Exception):
                    container.close()
            else:
                container.close()

    def __enter__(self) -> "AtomicVideoWriter":
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def __repr__(self) -> str:
        what = f"{self.encoder} {self.encoded_size_wh[0]}x{self.encoded_size_wh[1]} yuv420p crf {self.crf}" \
            if self.backend == "pyav" else f"OpenCV {self.codec!r}"
        return f"AtomicVideoWriter({self.path}, {what}, fps={self.fps:g})"
