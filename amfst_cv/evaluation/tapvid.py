"""TAP-Vid pickle import and export (Doersch et al. 2022), for interchange with other trackers' tooling.

TAP-Vid's evaluation pickles hold, per video,

- ``video``: ``(T, H, W, 3)`` uint8 **RGB** frames (TAP-Vid-Kinetics stores a
  list of JPEG-encoded frames instead; both are read),
- ``points``: ``(N, T, 2)`` float32, **normalised** ``(x, y)`` in ``[0, 1]``,
  point-major (the first axis is the point, the second the frame),
- ``occluded``: ``(N, T)`` bool, True = occluded.

TAP-Vid-DAVIS is a ``dict`` from video name to that record; RGB-Stacking and
Kinetics are a ``list`` of records. amfst_cv's own convention is the opposite
on every axis: ``(x, y)`` pixels with pixel **centres at integers**, frame-major
``(T, N, 2)`` arrays, ``visible`` = not occluded, BGR frames. The
conversions live only in the named converters below.

Normalised coordinates
----------------------
TAP-Vid maps normalised to raster coordinates by a plain scale
(``x_raster = u * W``, as tapnet's ``convert_grid_coordinates`` does), so
``u = 0`` is the left edge of the first pixel and ``u = 1`` the right edge of
the last one: pixel ``k`` covers ``[k, k+1)`` and its centre is ``k + 0.5``.
With our centres at integers,

.. math:: u = \\frac{x + 0.5}{W}, \\qquad v = \\frac{y + 0.5}{H},
          \\qquad x = u W - 0.5, \\qquad y = v H - 0.5 .

Normalised coordinates cover ``[0, 1]`` inclusive (SPEC 7.5): ``u = 0`` and ``u = 1`` lie on the
image border, half a pixel outside the outermost pixel centres (``x = -0.5`` and ``x = W - 0.5``).
:func:`tapvid_to_tracks`, the converter the reader uses, moves such a point onto the nearest pixel
centre: a coordinate whose ``u`` is in ``[0, 1]`` is clipped to ``[0, W - 1]`` (``v``: ``[0, H - 1]``),
at most half a pixel, so every point on the image is a valid query. Coordinates outside ``[0, 1]``
(TAP-Vid's out-of-frame points, which it marks occluded) are left where they are. The reader refuses
a *visible* point outside ``[0, 1]``: such files hold pixels where normalised coordinates belong.

Query points for TAP-Vid tooling are ``[t, y, x]`` rows in raster
coordinates (:func:`xy_to_tapvid_query_tyx`).

Pickles are read as data only (:mod:`amfst_cv.io.safe_pickle`): a pickle that names anything but
numpy arrays and plain containers is refused before any of it runs.
"""
from __future__ import annotations

import dataclasses
import os
import pickle
from pathlib import Path
from typing import Iterable, Sequence

import cv2 as cv
import numpy as np

from ..errors import InputError
from ..io.atomic import atomic_write_path
from ..io.safe_pickle import load_data_pickle

__all__ = [
    "TapVidClip",
    "xy_to_tapvid_normalised",
    "tapvid_normalised_to_xy",
    "tracks_to_tapvid",
    "tapvid_to_tracks",
    "xy_to_tapvid_query_tyx",
    "load_tapvid_pickle",
    "save_tapvid_pickle",
    "tapvid_clip_from_stir",
]

_PIXEL_CENTRE_OFFSET = 0.5  # raster (corner-origin) minus our (centre-origin) coordinates
#: Slack on [0, 1] for float rounding of normalised coordinates (float32 has about 7 digits).
_NORMALISED_SLACK = 1e-6


def _shape_hw(shape_hw) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in shape_hw)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"shape_hw must be (height, width), got {shape_hw!r}") from exc
    if h < 1 or w < 1:
        raise ValueError(f"shape_hw must be positive, got {shape_hw!r}")
    return h, w


def xy_to_tapvid_normalised(points_xy, shape_hw) -> np.ndarray:
    """Our pixel ``(x, y)`` (centres at integers) to TAP-Vid normalised ``(u, v)``.

    Parameters
    ----------
    points_xy : array_like, shape (..., 2), pixels
    shape_hw : (int, int)
        Image height and width in pixels.

    Returns
    -------
    numpy.ndarray, shape (..., 2), float32, in [0, 1] for points inside the image
    """
    h, w = _shape_hw(shape_hw)
    pts = np.asarray(points_xy, dtype=np.float64)
    if pts.shape[-1:] != (2,):
        raise ValueError(f"points_xy must have a last axis of 2 (x, y), got shape {pts.shape}")
    return ((pts + _PIXEL_CENTRE_OFFSET) / np.array([w, h], dtype=np.float64)).astype(np.float32)


def tapvid_normalised_to_xy(points_uv, shape_hw) -> np.ndarray:
    """TAP-Vid normalised ``(u, v)`` to our pixel ``(x, y)`` (centres at integers).

    Parameters
    ----------
    points_uv : array_like, shape (..., 2)
    shape_hw : (int, int)

    Returns
    -------
    numpy.ndarray, shape (..., 2), float32, pixels
    """
    h, w = _shape_hw(shape_hw)
    uv = np.asarray(points_uv, dtype=np.float64)
    if uv.shape[-1:] != (2,):
        raise ValueError(f"points_uv must have a last axis of 2 (u, v), got shape {uv.shape}")
    return (uv * np.array([w, h], dtype=np.float64) - _PIXEL_CENTRE_OFFSET).astype(np.float32)


def tracks_to_tapvid(positions_xy, visible, shape_hw) -> tuple[np.ndarray, np.ndarray]:
    """Frame-major pixel tracks to TAP-Vid ``points`` and ``occluded``.

    Parameters
    ----------
    positions_xy : array_like, shape (T, N, 2), pixels
    visible : array_like, shape (T, N), bool
    shape_hw : (int, int)

    Returns
    -------
    points : numpy.ndarray, shape (N, T, 2), float32, normalised
    occluded : numpy.ndarray, shape (N, T), bool
    """
    pos = np.asarray(positions_xy)
    vis = np.asarray(visible)
    if pos.ndim != 3 or pos.shape[2] != 2:
        raise ValueError(f"positions_xy must have shape (T, N, 2), got {pos.shape}")
    if vis.shape != pos.shape[:2]:
        raise ValueError(f"visible must have shape {pos.shape[:2]}, got {vis.shape}")
    if vis.dtype != bool:
        raise TypeError(f"visible must be bool, got {vis.dtype}")
    points = xy_to_tapvid_normalised(pos, shape_hw).transpose(1, 0, 2)
    return np.ascontiguousarray(points), np.ascontiguousarray(~vis.T)


def tapvid_to_tracks(points, occluded, shape_hw) -> tuple[np.ndarray, np.ndarray]:
    """TAP-Vid ``points`` and ``occluded`` to frame-major pixel tracks.

    Parameters
    ----------
    points : array_like, shape (N, T, 2), normalised
    occluded : array_like, shape (N, T), bool (or 0/1)
    shape_hw : (int, int)

    Returns
    -------
    positions_xy : numpy.ndarray, shape (T, N, 2), float32, pixels
        Coordinates normalised in ``[0, 1]`` land in the pixel-centre range ``[0, W - 1] x [0, H - 1]``
        (the border half pixel is clipped onto the border centre, see the module docstring).
    visible : numpy.ndarray, shape (T, N), bool
    """
    pts = np.asarray(points)
    occ = np.asarray(occluded)
    if pts.ndim != 3 or pts.shape[2] != 2:
        raise ValueError(f"points must have shape (N, T, 2), got {pts.shape}")
    if occ.shape != pts.shape[:2]:
        raise ValueError(f"occluded must have shape {pts.shape[:2]}, got {occ.shape}")
    h, w = _shape_hw(shape_hw)
    xy = tapvid_normalised_to_xy(pts, (h, w))
    # u in [0, 1] is on the image; its outer half pixel maps onto the border pixel centre (module docstring)
    on_image = (pts >= -_NORMALISED_SLACK) & (pts <= 1.0 + _NORMALISED_SLACK)
    xy = np.where(on_image, np.clip(xy, 0.0, np.array([w - 1, h - 1], np.float32)), xy).astype(np.float32)
    positions = xy.transpose(1, 0, 2)
    return np.ascontiguousarray(positions), np.ascontiguousarray(~occ.astype(bool).T)


def xy_to_tapvid_query_tyx(query_xy, query_frame) -> np.ndarray:
    """Query points as TAP-Vid ``[t, y, x]`` rows in raster (corner-origin) pixel coordinates.

    Parameters
    ----------
    query_xy : array_like, shape (N, 2), pixels (centres at integers)
    query_frame : int or array_like of shape (N,)
        Frame index of each query.

    Returns
    -------
    numpy.ndarray, shape (N, 3), float32
    """
    q = np.asarray(query_xy, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 2:
        raise ValueError(f"query_xy must have shape (N, 2), got {q.shape}")
    t = np.broadcast_to(np.asarray(query_frame, dtype=np.float64), (q.shape[0],))
    return np.stack([t, q[:, 1] + _PIXEL_CENTRE_OFFSET, q[:, 0] + _PIXEL_CENTRE_OFFSET], axis=1).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class TapVidClip:
    """One TAP-Vid video in amfst_cv's conventions.

    Attributes
    ----------
    name : str
    video_bgr : numpy.ndarray, shape (T, H, W, 3), uint8 BGR
    positions_xy : numpy.ndarray, shape (T, N, 2), float32, pixels
    visible : numpy.ndarray, shape (T, N), bool
    """

    name: str
    video_bgr: np.ndarray
    positions_xy: np.ndarray
    visible: np.ndarray

    def __post_init__(self) -> None:
        v = self.video_bgr
        if not isinstance(v, np.ndarray) or v.ndim != 4 or v.shape[3] != 3 or v.dtype != np.uint8:
            raise ValueError(f"TapVidClip {self.name!r}: video_bgr must be (T, H, W, 3) uint8, got "
                             f"{getattr(v, 'shape', None)} {getattr(v, 'dtype', None)}")
        p = self.positions_xy
        if p.ndim != 3 or p.shape[2] != 2 or p.shape[0] != v.shape[0]:
            raise ValueError(f"TapVidClip {self.name!r}: positions_xy must be ({v.shape[0]}, N, 2), got {p.shape}")
        if self.visible.shape != p.shape[:2] or self.visible.dtype != bool:
            raise ValueError(f"TapVidClip {self.name!r}: visible must be bool {p.shape[:2]}, got "
                             f"{self.visible.shape} {self.visible.dtype}")

    @property
    def shape_hw(self) -> tuple[int, int]:
        return int(self.video_bgr.shape[1]), int(self.video_bgr.shape[2])


def _decode_video(video, where: str) -> np.ndarray:
    """RGB (T,H,W,3) array, or a list of JPEG/PNG bytes (TAP-Vid-Kinetics), to BGR uint8."""
    if isinstance(video, np.ndarray) and video.dtype.kind == "S":
        # tapnet's Kinetics generator stores the encoded JPEGs as a bytes-dtype array
        video = [bytes(item) for item in video]
    if isinstance(video, np.ndarray) and video.dtype != object:
        arr = video
        if arr.ndim != 4 or arr.shape[3] != 3 or arr.dtype != np.uint8:
            raise InputError(f"{where}: 'video' must be (T, H, W, 3) uint8, got {arr.shape} {arr.dtype}")
        return np.ascontiguousarray(arr[..., ::-1])
    frames = []
    for i, item in enumerate(video):
        if not isinstance(item, (bytes, bytearray, np.bytes_)):
            raise InputError(f"{where}: 'video' frame {i} is neither an image array nor encoded bytes")
        frame = cv.imdecode(np.frombuffer(bytes(item), np.uint8), cv.IMREAD_COLOR)
        if frame is None:
            raise InputError(f"{where}: 'video' frame {i} could not be decoded")
        frames.append(frame)  # imdecode already gives BGR
    if not frames:
        raise InputError(f"{where}: 'video' has no frames")
    return np.stack(frames)


def _check_normalised(points: np.ndarray, occluded: np.ndarray, where: str) -> None:
    """Refuse visible points outside [0, 1]: TAP-Vid coordinates are normalised, such values are pixels."""
    if occluded.shape != points.shape[:2] or points.dtype.kind not in "fiu":
        return  # tapvid_to_tracks names the shape; a non-numeric array fails there too
    coords = points[~occluded.astype(bool)]
    outside = (coords < -_NORMALISED_SLACK) | (coords > 1.0 + _NORMALISED_SLACK)
    if outside.any():
        n_bad = int(outside.any(axis=1).sum())
        high = float(coords.max())
        hint = (f"values up to {high:g} look like pixels" if high > 1.0 + _NORMALISED_SLACK
                else f"values down to {float(coords.min()):g}")
        raise InputError(f"{where}: {n_bad} visible position(s) lie outside [0, 1]: TAP-Vid points are normalised "
                         f"to [0, 1] (x / width, y / height); {hint}")


def load_tapvid_pickle(path: str | os.PathLike) -> list[TapVidClip]:
    """Read a TAP-Vid pickle (dict of named records, or list of records).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    list of TapVidClip
        In file order; list records are named ``"000"``, ``"001"``, ...

    Raises
    ------
    InputError
        The file is not a TAP-Vid pickle (missing keys, wrong shapes).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"TAP-Vid pickle {path} does not exist")
    data = load_data_pickle(path)
    if isinstance(data, dict):
        items: Iterable = data.items()
    elif isinstance(data, (list, tuple)):
        items = ((f"{i:03d}", rec) for i, rec in enumerate(data))
    else:
        raise InputError(f"{path}: a TAP-Vid pickle holds a dict or a list, got {type(data).__name__}")
    if not data:
        raise InputError(f"{path}: the TAP-Vid pickle holds no video (an empty {type(data).__name__})")
    clips = []
    for name, rec in items:
        where = f"{path} [{name}]"
        if not isinstance(rec, dict):
            raise InputError(f"{where}: record must be a dict, got {type(rec).__name__}")
        missing = [k for k in ("video", "points", "occluded") if k not in rec]
        if missing:
            raise InputError(f"{where}: missing key(s) {', '.join(missing)}")
        video_bgr = _decode_video(rec["video"], where)
        points = np.asarray(rec["points"])
        occluded = np.asarray(rec["occluded"])
        if points.ndim != 3 or points.shape[1] != video_bgr.shape[0]:
            raise InputError(f"{where}: 'points' must be (N, {video_bgr.shape[0]}, 2), got {points.shape}")
        _check_normalised(points, occluded, where)
        try:
            positions_xy, visible = tapvid_to_tracks(points, occluded, video_bgr.shape[1:3])
        except ValueError as exc:
            raise InputError(f"{where}: {exc}") from exc
        clips.append(TapVidClip(str(name), video_bgr, positions_xy, visible))
    return clips


def save_tapvid_pickle(path: str | os.PathLike, clips: Sequence[TapVidClip], *, layout: str = "dict") -> None:
    """Write clips as a TAP-Vid pickle (atomically).

    Parameters
    ----------
    path : path-like
    clips : sequence of TapVidClip
    layout : {"dict", "list"}
        ``"dict"`` (TAP-Vid-DAVIS: name -> record) or ``"list"`` (RGB-Stacking).
    """
    if layout not in ("dict", "list"):
        raise ValueError(f"layout must be 'dict' or 'list', got {layout!r}")
    records = []
    for clip in clips:
        if not isinstance(clip, TapVidClip):
            raise TypeError(f"clips must hold TapVidClip, got {type(clip).__name__}")
        points, occluded = tracks_to_tapvid(clip.positions_xy, clip.visible, clip.shape_hw)
        records.append((clip.name, {"video": np.ascontiguousarray(clip.video_bgr[..., ::-1]),
                                    "points": points, "occluded": occluded}))
    if layout == "dict":
        names = [n for n, _ in records]
        if len(set(names)) != len(names):
            raise ValueError("clip names must be unique for layout='dict'")
        data: object = dict(records)
    else:
        data = [rec for _, rec in records]
    with atomic_write_path(path) as tmp:
        with tmp.open("wb") as fh:
            pickle.dump(data, fh, protocol=pickle.HIGHEST_PROTOCOL)


def tapvid_clip_from_stir(clip) -> TapVidClip:
    """A synthetic STIR-layout clip with dense truth as a :class:`TapVidClip` (to export our benchmark).

    Parameters
    ----------
    clip : amfst_cv.evaluation.stir.LoadedSTIRClip
        A loaded clip whose ``dense_truth`` is present (``gt.npz``).

    Returns
    -------
    TapVidClip
        The left video (decoded into memory: ``T * H * W * 3`` bytes) and the truth's tracks.
    """
    truth = getattr(clip, "dense_truth", None)
    if truth is None:
        raise InputError(f"clip {getattr(clip, 'name', clip)}: no dense truth (gt.npz) to export as TAP-Vid")
    video = np.stack(list(clip.frames()))
    return TapVidClip(clip.clip.key, video, np.asarray(truth.tracks_xy, np.float32), ~np.asarray(truth.occluded))
