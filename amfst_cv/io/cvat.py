"""CVAT for video 1.1 XML: tracks out (``annotations.xml``, SPEC 5) and query points back in.

Writing
    One ``<track label="tissue">`` per query point, holding one ``<points>`` shape
    per tracked frame (every shape a keyframe, so no annotation tool interpolates
    between them), with

    ``points="x,y"``
        The position of ``tracks.npz`` (the tracked view: the rectified left view
        with a calibration), written with the fewest digits that read back to the
        same float32.
    ``occluded``
        ``1`` where the point is not visible.
    ``outside``
        ``1`` where the position lies outside the image ``[0, W-1] x [0, H-1]``
        (the point has left the view; its position is still written).

    Frame numbers are those of the CVAT task: ``0`` at the query frame, one per
    tracked frame; ``<meta><task><start_frame>`` holds the query frame's video
    index. :class:`CvatStreamWriter` takes the tracks frame by frame and spools
    them to disk (memory stays flat in the video's length), then writes the file
    track by track, atomically (:func:`~amfst_cv.io.atomic.atomic_write_path`).
    :class:`CvatSink` is the same writer as a sink of the per-frame loop
    (:mod:`amfst_cv.pipeline.sinks`).

Reading
    :func:`read_cvat_points` returns the ``points`` shapes of the task's frame 0
    (tracks and, for CVAT for images files, ``<image id="0">``), skipping shapes
    marked ``outside``, in document order: what ``amfst track --points
    annotations.xml`` takes as query points. :func:`read_cvat_tracks` reads a
    whole file written here back into arrays (for checks without an annotation
    tool).

The XML is parsed with :mod:`xml.etree.ElementTree` after a check that the file
declares no DTD or entity (the constructs behind entity-expansion attacks): a
points file is input from anyone.
"""
from __future__ import annotations

import contextlib
import datetime
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np

from .._validate import as_points_xy, points_inside
from ..errors import InputError
from .atomic import atomic_write_path

__all__ = ["CVAT_LABEL", "CVAT_NAME", "CvatStreamWriter", "CvatSink", "write_cvat_xml", "read_cvat_points",
           "read_cvat_tracks", "is_cvat_xml"]

#: The label of every exported track.
CVAT_LABEL = "tissue"
#: File name of the export in an output folder.
CVAT_NAME = "annotations.xml"
#: Points per block when the spool is turned into tracks (bounds the memory of the transposition).
_POINT_BLOCK = 256


def _num(value: np.float32) -> str:
    """Shortest decimal text that reads back to the same float32."""
    return np.format_float_positional(np.float32(value), unique=True, trim="-")


class CvatStreamWriter:
    """Append tracks frame by frame; :meth:`finalize` writes the CVAT for video 1.1 file atomically.

    Parameters
    ----------
    path : path-like
        Final file (its folder must exist; the spool lives there).
    n_points : int
        Number of tracked points ``N`` (>= 1).
    size_wh : (int, int)
        Width and height of the tracked view, pixels.
    start_frame : int, keyword-only
        Video index of the query frame (CVAT frame 0).
    task_name : str, keyword-only
        ``<meta><task><name>``.
    """

    def __init__(self, path: str | os.PathLike, n_points: int, size_wh: tuple[int, int], *, start_frame: int = 0,
                 task_name: str = "amfst") -> None:
        if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) or n_points < 1:
            raise ValueError(f"n_points must be an int >= 1, got {n_points!r}")
        w, h = (int(v) for v in size_wh)
        if w < 1 or h < 1:
            raise ValueError(f"size_wh must be positive, got {size_wh!r}")
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise NotADirectoryError(f"cannot write {self.path}: folder {self.path.parent} does not exist")
        self.n_points = int(n_points)
        self.size_wh = (w, h)
        self.start_frame = int(start_frame)
        self.task_name = str(task_name)
        self.n_frames = 0
        # one record per frame: N float32 pairs, then N visibility bytes
        fd, name = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent)
        self._spool_path = Path(name)
        self._spool = os.fdopen(fd, "wb")

    def append(self, positions_xy: np.ndarray, visible: np.ndarray) -> None:
        """Add the next frame.

        Parameters
        ----------
        positions_xy : numpy.ndarray, shape (N, 2), float32, pixels
            Finite positions (held positions for occluded points).
        visible : numpy.ndarray, shape (N,), bool
        """
        if self._spool is None:
            raise RuntimeError("the writer is closed")
        pos = np.ascontiguousarray(positions_xy, np.float32)
        vis = np.ascontiguousarray(visible, np.bool_)
        if pos.shape != (self.n_points, 2) or vis.shape != (self.n_points,):
            raise ValueError(f"expected positions_xy {(self.n_points, 2)} and visible {(self.n_points,)}, got "
                             f"{pos.shape} and {vis.shape}")
        if not np.isfinite(pos).all():
            bad = int(np.flatnonzero(~np.isfinite(pos).all(axis=1))[0])
            raise ValueError(f"frame {self.n_frames}: point {bad} has no finite position; CVAT cannot hold it")
        pos.tofile(self._spool)
        vis.tofile(self._spool)
        self.n_frames += 1

    def finalize(self) -> Path:
        """Write the XML (track by track from the spool) onto :attr:`path`; remove the spool."""
        if self._spool is None:
            raise RuntimeError("the writer is closed")
        if self.n_frames == 0:
            self.abort()
            raise ValueError("no frame was appended: there is no track to write")
        self._spool.close()
        self._spool = None
        n, t = self.n_points, self.n_frames
        record = np.dtype([("xy", np.float32, (n, 2)), ("vis", np.bool_, (n,))])
        try:
            frames = np.memmap(self._spool_path, dtype=record, mode="r", shape=(t,))
            with atomic_write_path(self.path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
                fh.write(self._header())
                for p0 in range(0, n, _POINT_BLOCK):
                    p1 = min(n, p0 + _POINT_BLOCK)
                    xy = np.array(frames["xy"][:, p0:p1])     # (T, B, 2): one block of points, all frames
                    vis = np.array(frames["vis"][:, p0:p1])
                    out = ~points_inside(xy.reshape(-1, 2), (self.size_wh[1], self.size_wh[0])).reshape(vis.shape)
                    for j in range(p1 - p0):
                        fh.write(f'  <track id="{p0 + j}" label="{CVAT_LABEL}" source="auto">\n')
                        for f in range(t):
                            fh.write(f'    <points frame="{f}" keyframe="1" outside="{int(out[f, j])}" '
                                     f'occluded="{int(not vis[f, j])}" points="{_num(xy[f, j, 0])},'
                                     f'{_num(xy[f, j, 1])}" z_order="0">\n    </points>\n')
                        fh.write("  </track>\n")
                fh.write("</annotations>\n")
            del frames
        finally:
            with contextlib.suppress(FileNotFoundError):
                self._spool_path.unlink()
        return self.path

    def _header(self) -> str:
        w, h = self.size_wh
        stop = self.start_frame + self.n_frames - 1
        now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        return ('<?xml version="1.0" encoding="utf-8"?>\n<annotations>\n  <version>1.1</version>\n  <meta>\n'
                f'    <task>\n      <id>0</id>\n      <name>{_text(self.task_name)}</name>\n'
                f'      <size>{self.n_frames}</size>\n      <mode>interpolation</mode>\n      <overlap>0</overlap>\n'
                f'      <start_frame>{self.start_frame}</start_frame>\n      <stop_frame>{stop}</stop_frame>\n'
                '      <frame_filter></frame_filter>\n'
                f'      <labels>\n        <label>\n          <name>{CVAT_LABEL}</name>\n          <type>points</type>\n'
                '          <attributes>\n          </attributes>\n        </label>\n      </labels>\n'
                f'      <original_size>\n        <width>{w}</width>\n        <height>{h}</height>\n'
                '      </original_size>\n    </task>\n'
                f'    <dumped>{now}</dumped>\n  </meta>\n')

    def abort(self) -> None:
        """Close and remove the spool (a final file already written is kept)."""
        if self._spool is not None:
            self._spool.close()
            self._spool = None
        with contextlib.suppress(FileNotFoundError):
            self._spool_path.unlink()


def _text(value: str) -> str:
    return quoteattr(value)[1:-1]


class CvatSink:
    """:class:`CvatStreamWriter` as a sink of :func:`amfst_cv.pipeline.run` (``write``/``close``/``abort``).

    Parameters
    ----------
    path : path-like
    n_points : int
    size_wh : (int, int)
    start_frame : int, keyword-only
    task_name : str, keyword-only
    """

    def __init__(self, path, n_points: int, size_wh: tuple[int, int], *, start_frame: int = 0,
                 task_name: str = "amfst") -> None:
        self.writer = CvatStreamWriter(path, n_points, size_wh, start_frame=start_frame, task_name=task_name)
        self._closed = False

    def write(self, result) -> None:
        self.writer.append(result.step.positions_xy, result.step.visible)

    def close(self) -> Path:
        self._closed = True
        return self.writer.finalize()

    def abort(self) -> None:
        if not self._closed:  # after a successful close there is nothing to undo (sinks' protocol)
            self.writer.abort()


def write_cvat_xml(path: str | os.PathLike, positions_xy: np.ndarray, visible: np.ndarray,
                   size_wh: tuple[int, int], *, start_frame: int = 0, task_name: str = "amfst") -> Path:
    """Write whole tracks as CVAT for video 1.1, atomically.

    Parameters
    ----------
    path : path-like
    positions_xy : numpy.ndarray, shape (T, N, 2), float32, pixels
    visible : numpy.ndarray, shape (T, N), bool
    size_wh : (int, int)
        Width and height of the view the positions are in, pixels.
    start_frame : int, keyword-only
        Video index of frame 0.
    task_name : str, keyword-only

    Returns
    -------
    pathlib.Path
    """
    pos = np.asarray(positions_xy, np.float32)
    vis = np.asarray(visible, bool)
    if pos.ndim != 3 or pos.shape[2] != 2 or vis.shape != pos.shape[:2]:
        raise ValueError(f"expected positions_xy (T, N, 2) and visible (T, N), got {pos.shape} and {vis.shape}")
    writer = CvatStreamWriter(path, pos.shape[1], size_wh, start_frame=start_frame, task_name=task_name)
    try:
        for t in range(pos.shape[0]):
            writer.append(pos[t], vis[t])
    except BaseException:
        writer.abort()
        raise
    return writer.finalize()


def is_cvat_xml(path: str | os.PathLike) -> bool:
    """Does ``path`` name an XML file (by its suffix ``.xml``)? (What :func:`load_points` dispatches on.)"""
    return Path(path).suffix.lower() == ".xml"


def _parse(path: Path) -> ET.Element:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read CVAT file {path}: {exc}") from None
    if b"<!DOCTYPE" in data or b"<!ENTITY" in data:
        raise InputError(f"CVAT file {path} declares a DTD or entities; CVAT files have none (refused)")
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise InputError(f"CVAT file {path} is not valid XML: {exc}") from None
    if root.tag != "annotations":
        raise InputError(f"CVAT file {path}: the root element is <{root.tag}>, expected <annotations>")
    return root


def _xy_pairs(path: Path, shape: ET.Element) -> list[tuple[float, float]]:
    text = shape.get("points")
    if text is None:
        raise InputError(f"CVAT file {path}: a <points> shape has no points attribute")
    pairs = []
    for pair in text.split(";"):
        cells = pair.split(",")
        try:
            if len(cells) != 2:
                raise ValueError
            pairs.append((float(cells[0]), float(cells[1])))
        except ValueError:
            raise InputError(f"CVAT file {path}: bad points {text!r} (expected 'x,y;x,y;...')") from None
    return pairs


def read_cvat_points(path: str | os.PathLike, *, shape_hw: tuple[int, int] | None = None) -> np.ndarray:
    """Query points from a CVAT XML file: the ``points`` shapes of frame 0 that are not ``outside``.

    Parameters
    ----------
    path : path-like
        CVAT for video 1.1 (``<track>``) or CVAT for images 1.1 (``<image id="0">``).
    shape_hw : (int, int), optional
        Frame height and width; every point must lie inside ``[0, W-1] x [0, H-1]``.

    Returns
    -------
    numpy.ndarray, shape (N, 2), float32, pixels
        Tracks in document order, each shape's points in their order.

    Raises
    ------
    InputError
        Missing or malformed file, no ``points`` shape at frame 0, points outside the frame.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"points file {path} does not exist")
    root = _parse(path)
    pts: list[tuple[float, float]] = []
    for track in root.iter("track"):
        for shape in track.findall("points"):
            if shape.get("frame") == "0" and shape.get("outside", "0") != "1":
                pts.extend(_xy_pairs(path, shape))
    for image in root.iter("image"):
        if image.get("id") == "0":
            for shape in image.findall("points"):
                pts.extend(_xy_pairs(path, shape))
    if not pts:
        raise InputError(f"CVAT file {path} has no points shape on frame 0 (a <track> with <points frame=\"0\">, "
                         f"not outside)")
    try:
        return as_points_xy(np.array(pts, np.float64), name=f"points file {path}", shape_hw=shape_hw)
    except (ValueError, TypeError) as exc:
        raise InputError(str(exc)) from None


def read_cvat_tracks(path: str | os.PathLike) -> dict[str, Any]:
    """Read a CVAT for video file of one-point ``points`` tracks (as written here) into arrays.

    Returns
    -------
    dict
        ``positions_xy (T, N, 2) float32``, ``occluded (T, N) bool``, ``outside (T, N) bool``,
        ``labels`` (N,) of str, ``size_wh`` (int, int), ``start_frame`` int.

    Raises
    ------
    InputError
        Malformed file, or tracks that do not cover the same frames 0..T-1 with one point each.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"CVAT file {path} does not exist")
    root = _parse(path)
    tracks = root.findall("track")
    if not tracks:
        raise InputError(f"CVAT file {path} has no <track>")
    size = int(root.findtext("meta/task/size") or 0)
    out: dict[str, Any] = {"positions_xy": np.zeros((size, len(tracks), 2), np.float32),
                           "occluded": np.zeros((size, len(tracks)), bool),
                           "outside": np.zeros((size, len(tracks)), bool),
                           "labels": [t.get("label") for t in tracks],
                           "size_wh": (int(root.findtext("meta/task/original_size/width") or 0),
                                       int(root.findtext("meta/task/original_size/height") or 0)),
                           "start_frame": int(root.findtext("meta/task/start_frame") or 0)}
    for j, track in enumerate(tracks):
        shapes = track.findall("points")
        frames = sorted(int(s.get("frame")) for s in shapes)
        if frames != list(range(size)):
            raise InputError(f"CVAT file {path}: track {track.get('id')} does not cover frames 0..{size - 1}")
        for s in shapes:
            f = int(s.get("frame"))
            pairs = _xy_pairs(path, s)
            if len(pairs) != 1:
                raise InputError(f"CVAT file {path}: track {track.get('id')} frame {f} holds {len(pairs)} points, "
                                 f"expected one")
            xy = pairs[0]
            out["positions_xy"][f, j] = xy
            out["occluded"][f, j] = s.get("occluded") == "1"
            out["outside"][f, j] = s.get("outside") == "1"
    return out
