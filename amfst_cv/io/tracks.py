"""``Tracks``: the result of tracking a video, with its NPZ and CSV formats (SPEC 5).

``tracks.npz``
    ``positions_xy (T, N, 2) float32``, ``visible (T, N) bool``,
    ``epe_px (T, N) float32``, ``source_frame (T, N) int32`` (frame each
    position came from, -1 = held while occluded), ``frame_indices (T,)``,
    ``query_xy (N, 2)``, ``query_frame`` and ``meta`` (a JSON string: tracker,
    parameters, versions).
``tracks.csv``
    ``frame,point_id,x,y,visible,epe_px,source_frame``, one row per point per
    frame, frame-major.

Both writers are atomic (temporary file, then rename).
"""
from __future__ import annotations

import csv
import dataclasses
import io
import json
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from ..errors import InputError
from .atomic import atomic_write_path, atomic_write_text

__all__ = ["Tracks"]

_CSV_HEADER = ("frame", "point_id", "x", "y", "visible", "epe_px", "source_frame")
_NPZ_KEYS = ("positions_xy", "visible", "epe_px", "source_frame", "frame_indices", "query_xy", "query_frame", "meta")


@dataclasses.dataclass
class Tracks:
    """Point tracks over ``T`` frames.

    Attributes
    ----------
    positions_xy : numpy.ndarray, shape (T, N, 2), float32, pixels
    visible : numpy.ndarray, shape (T, N), bool
    epe_px : numpy.ndarray, shape (T, N), float32, pixels
        Forward-backward error of each position (``inf`` where none was valid).
    source_frame : numpy.ndarray, shape (T, N), int32
        Frame index each position came from; -1 where it was held.
    frame_indices : numpy.ndarray, shape (T,), int64
        Video frame index of each row (``query_frame + t`` for a clip).
    query_xy : numpy.ndarray, shape (N, 2), float32, pixels
        Query points in the tracked view (the rectified left view with a calibration).
    query_frame : int
    meta : dict
        JSON-serialisable description of the run.
    query_xy_input : numpy.ndarray, shape (N, 2), float32, pixels, or None
        With a calibration: the same query points in the input's (unrectified) left view.
    positions_xyz_mm : numpy.ndarray, shape (T, N, 3), float32, mm, or None
        Stereo with a calibration: each position in the rectified left camera frame
        (NaN where unknown: hidden, or no stereo match).
    """

    positions_xy: np.ndarray
    visible: np.ndarray
    epe_px: np.ndarray
    source_frame: np.ndarray
    frame_indices: np.ndarray
    query_xy: np.ndarray
    query_frame: int = 0
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)
    query_xy_input: np.ndarray | None = None
    positions_xyz_mm: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.positions_xy = np.asarray(self.positions_xy, np.float32)
        self.visible = np.asarray(self.visible, bool)
        self.epe_px = np.asarray(self.epe_px, np.float32)
        self.source_frame = np.asarray(self.source_frame, np.int32)
        self.frame_indices = np.asarray(self.frame_indices, np.int64)
        self.query_xy = np.asarray(self.query_xy, np.float32)
        self.query_frame = int(self.query_frame)
        if self.positions_xy.ndim != 3 or self.positions_xy.shape[2] != 2:
            raise ValueError(f"positions_xy must have shape (T, N, 2), got {self.positions_xy.shape}")
        t, n = self.positions_xy.shape[:2]
        for name in ("visible", "epe_px", "source_frame"):
            if getattr(self, name).shape != (t, n):
                raise ValueError(f"{name} must have shape {(t, n)}, got {getattr(self, name).shape}")
        if self.frame_indices.shape != (t,):
            raise ValueError(f"frame_indices must have shape {(t,)}, got {self.frame_indices.shape}")
        if self.query_xy.shape != (n, 2):
            raise ValueError(f"query_xy must have shape {(n, 2)}, got {self.query_xy.shape}")
        if self.query_xy_input is not None:
            self.query_xy_input = np.asarray(self.query_xy_input, np.float32)
            if self.query_xy_input.shape != (n, 2):
                raise ValueError(f"query_xy_input must have shape {(n, 2)}, got {self.query_xy_input.shape}")
        if self.positions_xyz_mm is not None:
            self.positions_xyz_mm = np.asarray(self.positions_xyz_mm, np.float32)
            if self.positions_xyz_mm.shape != (t, n, 3):
                raise ValueError(f"positions_xyz_mm must have shape {(t, n, 3)}, got {self.positions_xyz_mm.shape}")

    @property
    def n_frames(self) -> int:
        return self.positions_xy.shape[0]

    @property
    def n_points(self) -> int:
        return self.positions_xy.shape[1]

    @classmethod
    def from_steps(cls, steps: Iterable, query_xy: np.ndarray, *, query_frame: int = 0,
                   meta: dict[str, Any] | None = None) -> "Tracks":
        """Assemble tracks from a tracker's :class:`~amfst_cv.tracking.Step` objects (frame order)."""
        steps = list(steps)
        if not steps:
            raise ValueError("steps is empty")
        return cls(
            positions_xy=np.stack([s.positions_xy for s in steps]),
            visible=np.stack([s.visible for s in steps]),
            epe_px=np.stack([s.epe_px for s in steps]),
            source_frame=np.stack([s.source_frame for s in steps]),
            frame_indices=np.array([query_frame + s.frame_index for s in steps], np.int64),
            query_xy=query_xy, query_frame=query_frame, meta=dict(meta or {}),
        )

    # -- NPZ ----------------------------------------------------------------
    def save_npz(self, path: str | Path) -> None:
        """Write ``tracks.npz`` atomically."""
        with atomic_write_path(path) as tmp:
            with open(tmp, "wb") as fh:
                extra = {} if self.query_xy_input is None else {"query_xy_input": self.query_xy_input}
                if self.positions_xyz_mm is not None:
                    extra["positions_xyz_mm"] = self.positions_xyz_mm
                np.savez_compressed(fh, positions_xy=self.positions_xy, visible=self.visible, epe_px=self.epe_px,
                                    source_frame=self.source_frame, frame_indices=self.frame_indices,
                                    query_xy=self.query_xy, query_frame=np.int64(self.query_frame),
                                    meta=np.array(json.dumps(self.meta, default=_json_default)), **extra)

    @classmethod
    def load_npz(cls, path: str | Path) -> "Tracks":
        """Read a ``tracks.npz`` written by :meth:`save_npz`.

        Raises
        ------
        InputError
            Missing file or keys.
        """
        path = Path(path)
        if not path.is_file():
            raise InputError(f"tracks file not found: {path}")
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in _NPZ_KEYS if k not in data.files]
            if missing:
                raise InputError(f"{path} is not a tracks file: missing key(s) {', '.join(missing)}")
            return cls(positions_xy=data["positions_xy"], visible=data["visible"], epe_px=data["epe_px"],
                       source_frame=data["source_frame"], frame_indices=data["frame_indices"],
                       query_xy=data["query_xy"], query_frame=int(data["query_frame"]),
                       meta=json.loads(str(data["meta"])),
                       query_xy_input=data["query_xy_input"] if "query_xy_input" in data.files else None,
                       positions_xyz_mm=data["positions_xyz_mm"] if "positions_xyz_mm" in data.files else None)

    # -- CSV ----------------------------------------------------------------
    def to_csv_text(self) -> str:
        """The CSV text (``frame,point_id,x,y,visible,epe_px,source_frame``, then ``X_mm,Y_mm,Z_mm`` with 3D)."""
        t, n = self.visible.shape
        buf = io.StringIO()
        if self.positions_xyz_mm is not None:
            return self._csv_text_3d(buf)
        buf.write(",".join(_CSV_HEADER) + "\n")
        frames = np.repeat(self.frame_indices, n)
        ids = np.tile(np.arange(n), t)
        xy = self.positions_xy.reshape(-1, 2)
        vis = self.visible.reshape(-1).astype(np.int8)
        epe = self.epe_px.reshape(-1)
        src = self.source_frame.reshape(-1)
        for row in zip(frames, ids, xy[:, 0], xy[:, 1], vis, epe, src):
            buf.write(f"{row[0]},{row[1]},{row[2]:.4f},{row[3]:.4f},{row[4]},{row[5]:.4f},{row[6]}\n")
        return buf.getvalue()

    def _csv_text_3d(self, buf) -> str:
        t, n = self.visible.shape
        buf.write(",".join(_CSV_HEADER + ("X_mm", "Y_mm", "Z_mm")) + "\n")
        frames = np.repeat(self.frame_indices, n)
        ids = np.tile(np.arange(n), t)
        xy = self.positions_xy.reshape(-1, 2)
        xyz = self.positions_xyz_mm.reshape(-1, 3)
        vis = self.visible.reshape(-1).astype(np.int8)
        epe = self.epe_px.reshape(-1)
        src = self.source_frame.reshape(-1)
        for row in zip(frames, ids, xy[:, 0], xy[:, 1], vis, epe, src, xyz[:, 0], xyz[:, 1], xyz[:, 2]):
            buf.write(f"{row[0]},{row[1]},{row[2]:.4f},{row[3]:.4f},{row[4]},{row[5]:.4f},{row[6]},"
                      f"{row[7]:.3f},{row[8]:.3f},{row[9]:.3f}\n")
        return buf.getvalue()

    def save_csv(self, path: str | Path) -> None:
        """Write ``tracks.csv`` atomically (positions to 1e-4 px)."""
        atomic_write_text(path, self.to_csv_text())

    @classmethod
    def load_csv(cls, path: str | Path, *, query_frame: int | None = None) -> "Tracks":
        """Read a ``tracks.csv``; ``query_xy`` is the first frame's positions.

        Raises
        ------
        InputError
            Missing file, wrong header, or rows that do not form a full T x N grid.
        """
        path = Path(path)
        if not path.is_file():
            raise InputError(f"tracks file not found: {path}")
        with open(path, newline="") as fh:
            reader = csv.reader(fh)
            header = tuple(next(reader, ()))
            with_3d = header == _CSV_HEADER + ("X_mm", "Y_mm", "Z_mm")
            if header != _CSV_HEADER and not with_3d:
                raise InputError(f"{path}: header must be {','.join(_CSV_HEADER)} (optionally followed by "
                                 f"X_mm,Y_mm,Z_mm), got {','.join(header)}")
            rows = [r for r in reader if r]
        if not rows:
            raise InputError(f"{path}: no rows")
        arr = np.array(rows, dtype=object)
        frames = arr[:, 0].astype(np.int64)
        ids = arr[:, 1].astype(np.int64)
        frame_values = np.unique(frames)
        n = int(ids.max()) + 1
        t = frame_values.size
        if len(rows) != t * n:
            raise InputError(f"{path}: {len(rows)} rows do not form {t} frames x {n} points")
        ti = np.searchsorted(frame_values, frames)
        pos = np.zeros((t, n, 2), np.float32)
        vis = np.zeros((t, n), bool)
        epe = np.zeros((t, n), np.float32)
        src = np.zeros((t, n), np.int32)
        pos[ti, ids, 0] = arr[:, 2].astype(np.float32)
        pos[ti, ids, 1] = arr[:, 3].astype(np.float32)
        vis[ti, ids] = arr[:, 4].astype(np.int64) != 0
        epe[ti, ids] = arr[:, 5].astype(np.float32)
        src[ti, ids] = arr[:, 6].astype(np.int32)
        xyz = None
        if with_3d:
            xyz = np.zeros((t, n, 3), np.float32)
            for k in range(3):
                xyz[ti, ids, k] = arr[:, 7 + k].astype(np.float32)
        q = int(frame_values[0]) if query_frame is None else query_frame
        return cls(pos, vis, epe, src, frame_values, pos[0].copy(), q, {}, positions_xyz_mm=xyz)


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")
