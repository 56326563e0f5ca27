"""Loader for clips in the STIR layout (SPEC 7.1; Schmidt et al. 2023, STIRLoader).

Layout
------
::

    ROOT/<dir>/calib.json
    ROOT/<dir>/left*/seq*/frames/<name with <start>ms-<end>ms>.mp4      left video (one file)
    ROOT/<dir>/right*/seq*/frames/<same name>.mp4                       right video
    ROOT/<dir>/left*/seq*/segmentation/icgstartseg.png                  tattoo segmentation, first frame
    ROOT/<dir>/left*/seq*/segmentation/icgendseg.png                    tattoo segmentation, last frame
    ROOT/<dir>/left*/seq*/gt.npz                                        dense truth (synthetic clips only)

The right video is found by replacing ``left`` with ``right`` in the left
video's path relative to ``ROOT`` (as STIRLoader does). The clip's start and
end times (ms) are parsed from the video's file name (``...<start>ms-<end>ms...``).

Ground-truth points
-------------------
STIR's points are infrared tattoo blobs. For a segmentation image ``S``
(nonzero = tattoo), the points are the centres of the bounding boxes of the
contours of ``S`` (``cv.findContours`` with ``RETR_TREE``, so an inner hole
contour counts as well, exactly as STIRLoader does)::

    x, y, w, h = cv.boundingRect(contour)
    centre = (x + w // 2, y + h // 2)

at the video's full resolution. The start set (first frame) and the end set
(last frame) have **no correspondence**: blobs can leave the view, merge or
split. Integer centres sit on pixel centres in our convention (SPEC 2).

Resolution
----------
STIR's baselines run at half resolution (640x512 for 1280x1024 clips) and scale
points back. ``LoadedSTIRClip.frames(scale=0.5)`` does that: frames are resized
with ``cv.INTER_AREA`` and points are mapped with the pixel-centre-aligned
rule :func:`scale_points_xy` (``x' = (x + 0.5) s_x - 0.5``), which is what
``cv.resize`` does to pixel centres; predictions are mapped back with the
inverse before scoring, so every metric is in full-resolution pixels.

Dense truth (synthetic clips)
-----------------------------
``amfst synth --stir-layout`` also writes ``seq*/gt.npz`` with at least
``tracks_xy (T, N, 2) float32`` pixels and ``occluded (T, N) bool`` at full
resolution (:class:`DenseTruth`). The loader reads it when present.

Errors
------
Discovery (:func:`discover_stir_clips`) only lists ``seq*`` folders.
:func:`load_stir_clip` checks one clip and raises
:class:`~amfst_cv.errors.InputError` naming the clip for anything missing or
malformed (no or several left videos, no right video, missing or empty
segmentation, unreadable ``calib.json``, bad ``gt.npz``), so that an evaluation
records that clip as failed and carries on with the others.
"""
from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path
from typing import Iterator

import cv2 as cv
import numpy as np

from ..errors import InputError
from ..io.video import open_frames
from ..stereo.calibration import StereoCalibration, load_calibration

__all__ = [
    "STIRClip",
    "DenseTruth",
    "LoadedSTIRClip",
    "discover_stir_clips",
    "load_stir_clip",
    "segmentation_centres_xy",
    "parse_clip_times_ms",
    "right_seq_dir",
    "read_segmentation_as_stir",
    "scale_points_xy",
    "START_SEGMENTATION",
    "END_SEGMENTATION",
    "DENSE_TRUTH_FILE",
]

START_SEGMENTATION = "icgstartseg.png"
END_SEGMENTATION = "icgendseg.png"
CALIBRATION_FILE = "calib.json"
DENSE_TRUTH_FILE = "gt.npz"
_TIMES_RE = re.compile(r"(\d+)ms-(\d+)ms")
_CLIP_KEY_SEPARATOR = "-"


@dataclasses.dataclass(frozen=True)
class STIRClip:
    """A ``seq*`` folder found under a STIR root (not yet checked).

    Attributes
    ----------
    root : pathlib.Path
        Dataset root.
    seq_dir : pathlib.Path
        ``ROOT/<dir>/left*/seq*``.
    """

    root: Path
    seq_dir: Path

    @property
    def name(self) -> str:
        """Path of the clip relative to the root, e.g. ``"01/left/seq00"``."""
        return self.seq_dir.relative_to(self.root).as_posix()

    @property
    def key(self) -> str:
        """File-name-safe identifier (``"01-left-seq00"``)."""
        return _CLIP_KEY_SEPARATOR.join(self.seq_dir.relative_to(self.root).parts)

    @property
    def calib_path(self) -> Path:
        return self.seq_dir.parent.parent / CALIBRATION_FILE

    @property
    def dense_truth_path(self) -> Path:
        return self.seq_dir / DENSE_TRUTH_FILE

    def segmentation_path(self, which: str) -> Path:
        """``which`` = ``"start"`` or ``"end"``."""
        names = {"start": START_SEGMENTATION, "end": END_SEGMENTATION}
        if which not in names:
            raise ValueError(f"which must be 'start' or 'end', got {which!r}")
        return self.seq_dir / "segmentation" / names[which]


@dataclasses.dataclass(frozen=True)
class DenseTruth:
    """Dense ground truth of a synthetic clip (full resolution).

    Attributes
    ----------
    tracks_xy : numpy.ndarray, shape (T, N, 2), float32, pixels
    occluded : numpy.ndarray, shape (T, N), bool
        True where the point is hidden (by the instrument) or out of view.
    """

    tracks_xy: np.ndarray
    occluded: np.ndarray

    @property
    def visible(self) -> np.ndarray:
        """``(T, N)`` bool, ``~occluded``."""
        return ~self.occluded


@dataclasses.dataclass(frozen=True)
class LoadedSTIRClip:
    """A checked clip: paths, times, ground-truth points, calibration, optional dense truth.

    Attributes
    ----------
    clip : STIRClip
    left_video, right_video : pathlib.Path
    start_ms, end_ms : int or None
        From the file name (None when the name holds no ``<start>ms-<end>ms``).
    n_frames : int
    fps : float
    size_wh : (int, int)
        Full-resolution frame size.
    start_xy : numpy.ndarray, shape (N, 2), float32, pixels (full resolution)
        Centres of the start segmentation's blobs (the queries).
    end_xy : numpy.ndarray, shape (M, 2), float32, pixels (full resolution)
        Centres of the end segmentation's blobs (the truth).
    calibration : StereoCalibration
    dense_truth : DenseTruth or None
    """

    clip: STIRClip
    left_video: Path
    right_video: Path
    start_ms: int | None
    end_ms: int | None
    n_frames: int
    fps: float
    size_wh: tuple[int, int]
    start_xy: np.ndarray
    end_xy: np.ndarray
    calibration: StereoCalibration
    dense_truth: DenseTruth | None

    @property
    def name(self) -> str:
        return self.clip.name

    @property
    def duration_s(self) -> float:
        """Clip duration in seconds: from the file name's times, else ``n_frames / fps``."""
        if self.start_ms is not None and self.end_ms is not None:
            return (self.end_ms - self.start_ms) / 1000.0
        return self.n_frames / self.fps

    def work_size_wh(self, scale: float) -> tuple[int, int]:
        """Frame size after scaling by ``scale`` (rounded to whole pixels)."""
        w, h = self.size_wh
        return max(2, int(round(w * scale))), max(2, int(round(h * scale)))

    def frames(self, *, scale: float = 1.0, right: bool = False) -> Iterator[np.ndarray]:
        """Stream the left (or right) frames, BGR uint8, resized by ``scale``.

        Parameters
        ----------
        scale : float
            Resolution factor in (0, 1].
        right : bool
            Stream the right video instead of the left.

        Yields
        ------
        numpy.ndarray, shape (H', W', 3), uint8 BGR
        """
        source = open_frames(self.right_video if right else self.left_video)
        size = self.work_size_wh(scale)
        for frame in source:
            if scale == 1.0:
                yield frame
            else:
                yield cv.resize(frame, size, interpolation=cv.INTER_AREA)

    def to_work_xy(self, points_xy: np.ndarray, scale: float, *, rule: str = "stir") -> np.ndarray:
        """Full-resolution points to the scaled frames' pixels, ``(N, 2)`` float32 (``rule``: see :data:`SCALE_RULES`)."""
        return scale_points_xy(points_xy, self.size_wh, self.work_size_wh(scale), rule=rule)

    def from_work_xy(self, points_xy: np.ndarray, scale: float, *, rule: str = "stir") -> np.ndarray:
        """Scaled frames' pixels back to full resolution, ``(N, 2)`` float32."""
        return scale_points_xy(points_xy, self.work_size_wh(scale), self.size_wh, rule=rule)


#: How points move between resolutions: ``stir`` is the plain ratio STIR's baselines use (``x' = x W'/W``,
#: a plain x2 back from half resolution), ``centre`` the pixel-centre rule of ``cv.resize``
#: (``x' = (x + 0.5) W'/W - 0.5``). They differ by half a pixel at half resolution.
SCALE_RULES = ("stir", "centre")


def scale_points_xy(points_xy, from_size_wh, to_size_wh, *, rule: str = "centre") -> np.ndarray:
    """Map pixel coordinates between two resolutions of the same image.

    Pixel centres are at integers. ``rule="centre"`` is the mapping ``cv.resize``
    applies to pixel centres, ``x' = (x + 0.5) W'/W - 0.5`` (and likewise for
    y); ``rule="stir"`` is the plain ratio ``x' = x W'/W`` that STIR's baselines
    use, so numbers compare with published ones.

    Parameters
    ----------
    points_xy : array_like, shape (..., 2), pixels in the ``from`` image
    from_size_wh, to_size_wh : (int, int)

    Returns
    -------
    numpy.ndarray, shape (..., 2), float32
    """
    pts = np.asarray(points_xy, dtype=np.float64)
    if pts.shape[-1:] != (2,):
        raise ValueError(f"points_xy must have a last axis of 2, got shape {pts.shape}")
    if rule not in SCALE_RULES:
        raise ValueError(f"rule must be one of {', '.join(SCALE_RULES)}, got {rule!r}")
    s = np.asarray(to_size_wh, dtype=np.float64) / np.asarray(from_size_wh, dtype=np.float64)
    if rule == "stir":
        return (pts * s).astype(np.float32)
    return ((pts + 0.5) * s - 0.5).astype(np.float32)


def parse_clip_times_ms(filename: str) -> tuple[int, int] | None:
    """Start and end times (ms) of a STIR video name, read as STIRLoader reads them, or None.

    STIRLoader's ``filterlength`` splits the file name on ``"ms-"`` and takes
    ``int`` of the first two pieces, so the name must *begin* with the start
    time and carry a suffix after the end: ``<start>ms-<end>ms-<suffix>.mp4``.
    ``000000ms-001600ms.mp4`` (no suffix) makes STIRLoader crash (its second
    piece is ``001600ms.mp4``); here it gives None.
    """
    pieces = Path(filename).name.split("ms-")
    if len(pieces) < 3 or not pieces[0].isdigit() or not pieces[1].isdigit():
        return None
    return int(pieces[0]), int(pieces[1])


def right_seq_dir(left_seq_dir: str | os.PathLike) -> Path:
    """The right view's ``seq*`` folder of a left one, as STIRLoader finds it.

    The *first* ``left`` in the video folder's own name (the parent of ``seq*``)
    becomes ``right``; the rest of the path is kept as it is, so a root folder
    named ``cleft`` is not touched.
    """
    seq = Path(left_seq_dir)
    return seq.parent.parent / seq.parent.name.replace("left", "right", 1) / seq.name


def read_segmentation_as_stir(path: str | os.PathLike) -> np.ndarray:
    """A STIR segmentation image as STIRLoader reads it: grey uint8, nonzero = tattoo.

    STIRLoader reads the PNG with ``cv.imread`` (8-bit BGR: a 16-bit file is
    scaled to 8 bits), converts it to RGB and to ``[0, 1]``, then applies
    ``COLOR_BGR2GRAY`` to that RGB image (so red gets blue's weight 0.114 and
    blue red's 0.299), multiplies by 255 and truncates to uint8. A blob whose
    grey value truncates to 0 (blue = 2 alone, a 16-bit 200) is no point.

    Returns
    -------
    numpy.ndarray, shape (H, W), uint8
        None when OpenCV cannot read the file.
    """
    image = cv.imread(str(path))
    if image is None:
        return None
    rgb = cv.cvtColor(image, cv.COLOR_BGR2RGB).astype(np.float32) / 255.0
    grey = cv.cvtColor(rgb, cv.COLOR_BGR2GRAY)  # sic: STIRLoader's conversion of the RGB image
    return (grey * 255.0).astype(np.uint8)


def segmentation_centres_xy(segmentation) -> np.ndarray:
    """STIR ground-truth points of a segmentation image.

    Parameters
    ----------
    segmentation : numpy.ndarray, shape (H, W) or (H, W, 3), uint8 or bool
        Nonzero (in any channel) = tattoo.

    Returns
    -------
    numpy.ndarray, shape (N, 2), float32, pixels
        ``(x + w // 2, y + h // 2)`` of ``cv.boundingRect`` of every contour
        (``RETR_TREE``), in OpenCV's contour order. N may be 0.
    """
    seg = np.asarray(segmentation)
    if seg.ndim == 3:
        seg = seg.any(axis=2)
    if seg.ndim != 2:
        raise ValueError(f"segmentation must have shape (H, W) or (H, W, 3), got {seg.shape}")
    binary = np.where(seg != 0, 255, 0).astype(np.uint8)
    contours, _ = cv.findContours(binary, cv.RETR_TREE, cv.CHAIN_APPROX_SIMPLE)
    centres = []
    for contour in contours:
        x, y, w, h = cv.boundingRect(contour)
        centres.append((x + w // 2, y + h // 2))
    return np.asarray(centres, dtype=np.float32).reshape(-1, 2)


def discover_stir_clips(root: str | os.PathLike) -> list[STIRClip]:
    """List the clips (``ROOT/<dir>/left*/seq*`` folders) under a STIR root, sorted by name.

    Parameters
    ----------
    root : path-like

    Returns
    -------
    list of STIRClip

    Raises
    ------
    InputError
        ``root`` is not a folder, or holds no clip.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"STIR root {root} is not a folder")
    seq_dirs = sorted(p for p in root.glob("*/left*/seq*") if p.is_dir())
    if not seq_dirs:
        raise InputError(f"no clips under {root}: expected folders ROOT/<dir>/left*/seq*/frames/<clip>.mp4")
    clips = [STIRClip(root=root, seq_dir=p) for p in seq_dirs]
    keys = [c.key for c in clips]
    if len(set(keys)) != len(keys):
        dup = sorted({k for k in keys if keys.count(k) > 1})
        raise InputError(f"clip names under {root} collide as file names: {', '.join(dup)}")
    return clips


def _read_segmentation(clip: STIRClip, which: str) -> np.ndarray:
    path = clip.segmentation_path(which)
    if not path.is_file():
        raise InputError(f"clip {clip.name}: missing {which} segmentation {path}")
    image = read_segmentation_as_stir(path)
    if image is None:
        raise InputError(f"clip {clip.name}: cannot read {which} segmentation {path}")
    centres = segmentation_centres_xy(image)
    if centres.shape[0] == 0:
        raise InputError(f"clip {clip.name}: {which} segmentation {path} holds no tattoo blob")
    return centres


def _read_dense_truth(clip: STIRClip, n_frames: int, size_wh: tuple[int, int]) -> DenseTruth | None:
    path = clip.dense_truth_path
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in ("tracks_xy", "occluded") if k not in data.files]
            if missing:
                raise InputError(f"clip {clip.name}: {path} lacks {', '.join(missing)}")
            tracks = np.asarray(data["tracks_xy"], dtype=np.float32)
            occluded = np.asarray(data["occluded"])
    except (OSError, ValueError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"clip {clip.name}: cannot read {path}: {exc}") from exc
    if tracks.ndim != 3 or tracks.shape[2] != 2:
        raise InputError(f"clip {clip.name}: {path} tracks_xy must be (T, N, 2), got {tracks.shape}")
    if occluded.shape != tracks.shape[:2] or occluded.dtype != bool:
        raise InputError(f"clip {clip.name}: {path} occluded must be bool {tracks.shape[:2]}, got "
                         f"{occluded.shape} {occluded.dtype}")
    if tracks.shape[0] != n_frames:
        raise InputError(f"clip {clip.name}: {path} has {tracks.shape[0]} frames, the video {n_frames}")
    return DenseTruth(tracks_xy=tracks, occluded=occluded)


def load_stir_clip(clip: STIRClip) -> LoadedSTIRClip:
    """Check a clip and read its metadata, ground-truth points, calibration and dense truth.

    Frames are not decoded here (stream them with :meth:`LoadedSTIRClip.frames`).

    Parameters
    ----------
    clip : STIRClip

    Returns
    -------
    LoadedSTIRClip

    Raises
    ------
    InputError
        Anything missing or malformed, with the clip's name in the message.
    """
    if not isinstance(clip, STIRClip):
        raise TypeError(f"clip must be a STIRClip, got {type(clip).__name__}")
    videos = sorted((clip.seq_dir / "frames").glob("*.mp4"))
    if not videos:
        raise InputError(f"clip {clip.name}: no left video {clip.seq_dir / 'frames'}/*.mp4")
    if len(videos) > 1:
        raise InputError(f"clip {clip.name}: {len(videos)} videos in {clip.seq_dir / 'frames'}, expected one")
    left = videos[0]
    right_frames = right_seq_dir(clip.seq_dir) / "frames"
    right_videos = sorted(right_frames.glob("*.mp4"))
    if len(right_videos) != 1:
        if not right_videos:
            raise InputError(f"clip {clip.name}: missing right video: no right video(s) in {right_frames}")
        raise InputError(f"clip {clip.name}: {len(right_videos)} right videos in {right_frames}, expected one")
    right = right_videos[0]
    times = parse_clip_times_ms(left.name)
    try:
        source = open_frames(left, right=right)
    except InputError as exc:
        raise InputError(f"clip {clip.name}: {exc}") from exc
    start_xy = _read_segmentation(clip, "start")
    end_xy = _read_segmentation(clip, "end")
    if not clip.calib_path.is_file():
        raise InputError(f"clip {clip.name}: missing calibration {clip.calib_path}")
    try:
        calibration = load_calibration(clip.calib_path)
    except InputError as exc:
        raise InputError(f"clip {clip.name}: bad calibration: {exc}") from exc
    dense = _read_dense_truth(clip, source.n_frames, source.size_wh)
    return LoadedSTIRClip(
        clip=clip, left_video=left, right_video=right,
        start_ms=None if times is None else times[0], end_ms=None if times is None else times[1],
        n_frames=int(source.n_frames), fps=float(source.fps), size_wh=tuple(int(v) for v in source.size_wh),
        start_xy=start_xy, end_xy=end_xy, calibration=calibration, dense_truth=dense,
    )
