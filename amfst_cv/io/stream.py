"""Incremental tracks writer for long runs: output memory stays flat, files appear atomically.

:func:`amfst_cv.tracking.track_video` keeps every frame's positions in memory
(``O(T N)``: 17 bytes per point per frame, 17 kB per frame at 1024 points, 174 MB for 10 000 frames).
:class:`TracksStreamWriter` instead appends each frame's rows to spool files in
the destination folder as they come:

* one raw binary spool per array (``positions_xy`` float32 ``(N, 2)``,
  ``visible`` bool ``(N,)``, ``epe_px`` float32, ``source_frame`` int32, the
  frame index int64), written with ``ndarray.tofile`` and never read back
  while tracking;
* the CSV text (``frame,point_id,x,y,visible,epe_px,source_frame``, the same
  text as :meth:`~amfst_cv.io.tracks.Tracks.to_csv_text`), appended frame by
  frame.

:meth:`TracksStreamWriter.finalize` then writes ``tracks.npz`` from
memory-mapped spools (``numpy.savez_compressed`` copies them into the archive
in bounded chunks) and moves the CSV onto its name, both through
:func:`~amfst_cv.io.atomic.atomic_write_path`: a crash before or during
finalisation never leaves a partial ``tracks.npz``/``tracks.csv`` under the
final names, and :meth:`TracksStreamWriter.abort` (or leaving the ``with``
block by an exception) removes the spools.

The files read back with :meth:`Tracks.load_npz` / :meth:`Tracks.load_csv`
exactly as if the whole :class:`~amfst_cv.io.tracks.Tracks` had been saved at
once.
"""
from __future__ import annotations

import contextlib
import itertools
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import atomic_write_path
from .tracks import _CSV_HEADER, _json_default

__all__ = ["TracksStreamWriter"]

#: (name, dtype, per-frame trailing shape given N) of each spooled array.
_FIELDS = (("positions_xy", np.float32, lambda n: (n, 2)), ("visible", np.bool_, lambda n: (n,)),
           ("epe_px", np.float32, lambda n: (n,)), ("source_frame", np.int32, lambda n: (n,)),
           ("frame_indices", np.int64, lambda n: ()))
_CSV_ROW = "{},{},{:.4f},{:.4f},{},{:.4f},{}\n"
_CSV_ROW_3D = "{},{},{:.4f},{:.4f},{},{:.4f},{},{:.3f},{:.3f},{:.3f}\n"


class TracksStreamWriter:
    """Append tracks frame by frame to spool files; finalise into ``tracks.npz`` / ``tracks.csv``.

    Parameters
    ----------
    folder : path-like
        Existing output folder (spools and final files live there, so the
        final renames stay on one file system).
    query_xy : array_like, shape (N, 2), pixels
        The query points (fixes ``N``).
    query_frame : int, keyword-only
        Video index of the query frame.
    meta : dict, keyword-only
        JSON-serialisable run description stored in the NPZ.
    npz_name : str or None, keyword-only
        File name of the NPZ (``None``: no NPZ).
    csv_name : str or None, keyword-only
        File name of the CSV (``None``: no CSV).
    with_xyz : bool, keyword-only
        Every frame also brings ``positions_xyz_mm`` ``(N, 3)`` float32 mm
        (calibrated stereo): spooled, stored in the NPZ, and written as the
        CSV's ``X_mm,Y_mm,Z_mm`` columns, as :class:`Tracks` writes them.

    Examples
    --------
    >>> with TracksStreamWriter(out_dir, query_xy) as writer:   # doctest: +SKIP
    ...     for step in steps:
    ...         writer.append_step(step)
    """

    def __init__(self, folder: str | os.PathLike, query_xy, *, query_frame: int = 0,
                 meta: dict[str, Any] | None = None, npz_name: str | None = "tracks.npz",
                 csv_name: str | None = "tracks.csv", with_xyz: bool = False) -> None:
        self.folder = Path(folder)
        self.with_xyz = bool(with_xyz)
        if not self.folder.is_dir():
            raise NotADirectoryError(f"output folder {self.folder} does not exist")
        query = np.asarray(query_xy, np.float32)
        if query.ndim != 2 or query.shape[1] != 2:
            raise ValueError(f"query_xy must have shape (N, 2), got {query.shape}")
        if npz_name is None and csv_name is None:
            raise ValueError("npz_name and csv_name are both None: nothing would be written")
        self.query_xy = query.copy()
        self.query_frame = int(query_frame)
        self.meta = dict(meta or {})
        json.dumps(self.meta, default=_json_default)  # fail now, not after a long run
        self.npz_name, self.csv_name = npz_name, csv_name
        self.n_frames = 0
        self._query_xy_input: np.ndarray | None = None
        self._spools: dict[str, tuple[Path, Any]] = {}
        self._csv: tuple[Path, Any] | None = None
        self._closed = False
        try:
            if npz_name is not None:
                for name, _dtype, _shape in self._fields:
                    self._spools[name] = self._open_spool(f".{name}.part", "wb")
            if csv_name is not None:
                self._csv = self._open_spool(".csv.part", "w")
                header = _CSV_HEADER + (("X_mm", "Y_mm", "Z_mm") if self.with_xyz else ())
                self._csv[1].write(",".join(header) + "\n")
        except BaseException:
            self.abort()
            raise

    @property
    def n_points(self) -> int:
        return self.query_xy.shape[0]

    @property
    def _fields(self):
        if not self.with_xyz:
            return _FIELDS
        return _FIELDS + (("positions_xyz_mm", np.float32, lambda n: (n, 3)),)

    def _open_spool(self, suffix: str, mode: str) -> tuple[Path, Any]:
        # ".staged-<pid>-" marks the spool as this process's: the CLI's remove_stale_staging
        # clears spools of killed runs the next time the folder is used
        fd, name = tempfile.mkstemp(prefix=f".tracks-stream.staged-{os.getpid()}-", suffix=suffix, dir=self.folder)
        return Path(name), os.fdopen(fd, mode, newline="" if "b" not in mode else None)

    def append(self, frame_index: int, positions_xy: np.ndarray, visible: np.ndarray, epe_px: np.ndarray,
               source_frame: np.ndarray, positions_xyz_mm: np.ndarray | None = None) -> None:
        """Append one frame.

        Parameters
        ----------
        frame_index : int
            Video frame index of the row.
        positions_xy : numpy.ndarray, shape (N, 2), float32, pixels
        visible : numpy.ndarray, shape (N,), bool
        epe_px : numpy.ndarray, shape (N,), float32, pixels
        source_frame : numpy.ndarray, shape (N,), int32
        positions_xyz_mm : numpy.ndarray, shape (N, 3), float32, mm
            Required with ``with_xyz``, refused without.
        """
        if self._closed:
            raise RuntimeError("the writer is finalised or aborted; no more frames can be appended")
        n = self.n_points
        rows = {"positions_xy": np.ascontiguousarray(positions_xy, np.float32),
                "visible": np.ascontiguousarray(visible, np.bool_),
                "epe_px": np.ascontiguousarray(epe_px, np.float32),
                "source_frame": np.ascontiguousarray(source_frame, np.int32),
                "frame_indices": np.asarray(int(frame_index), np.int64)}
        if (positions_xyz_mm is not None) != self.with_xyz:
            raise ValueError("positions_xyz_mm must be given exactly when the writer was made with_xyz=True")
        if self.with_xyz:
            rows["positions_xyz_mm"] = np.ascontiguousarray(positions_xyz_mm, np.float32)
        for name, _dtype, shape in self._fields:
            if rows[name].shape != shape(n):
                raise ValueError(f"{name} must have shape {shape(n)}, got {rows[name].shape}")
        for name, (_path, fh) in self._spools.items():
            rows[name].tofile(fh)
        if self._csv is not None:
            # columns as Python lists: formatting Python floats is several times faster than numpy
            # scalars, and gives the same text (a float32 widens exactly to a float)
            xy = rows["positions_xy"]
            columns = [itertools.repeat(int(frame_index), n), range(n), xy[:, 0].tolist(), xy[:, 1].tolist(),
                       rows["visible"].astype(np.int8).tolist(), rows["epe_px"].tolist(),
                       rows["source_frame"].tolist()]
            if self.with_xyz:
                xyz = rows["positions_xyz_mm"]
                columns += [xyz[:, 0].tolist(), xyz[:, 1].tolist(), xyz[:, 2].tolist()]
            self._csv[1].write("".join(map((_CSV_ROW_3D if self.with_xyz else _CSV_ROW).format, *columns)))
        self.n_frames += 1

    def finalize(self, *, meta: dict[str, Any] | None = None, query_xy_input: np.ndarray | None = None
                 ) -> dict[str, Path]:
        """Write the final files atomically and remove the spools.

        Parameters
        ----------
        meta : dict, keyword-only
            Replaces the run description given at construction (what is only
            known at the end: versions, the frame count).
        query_xy_input : numpy.ndarray, shape (N, 2), float32, keyword-only
            The query points in the input view (rectified runs), stored in the NPZ.

        Returns
        -------
        dict
            ``{"npz": path, "csv": path}`` for the files written.

        Raises
        ------
        ValueError
            No frame was appended.
        """
        if self._closed:
            raise RuntimeError("the writer is already finalised or aborted")
        if self.n_frames == 0:
            self.abort()
            raise ValueError("no frame was appended: there are no tracks to write")
        if meta is not None:
            json.dumps(meta, default=_json_default)
            self.meta = dict(meta)
        self._query_xy_input = None if query_xy_input is None else np.asarray(query_xy_input, np.float32)
        out: dict[str, Path] = {}
        try:
            for _path, fh in self._spools.values():
                fh.close()
            if self._csv is not None:
                self._csv[1].close()
            if self._spools:
                out["npz"] = self._write_npz(self.folder / self.npz_name)
            if self._csv is not None:
                final = self.folder / self.csv_name
                with atomic_write_path(final) as tmp:
                    os.replace(self._csv[0], tmp)
                out["csv"] = final
        finally:
            self.abort()
        return out

    def _write_npz(self, final: Path) -> Path:
        t, n = self.n_frames, self.n_points
        arrays = {}
        for name, dtype, shape in self._fields:
            path = self._spools[name][0]
            # memory maps: savez copies them into the archive in bounded chunks
            full = (t,) + shape(n)
            # np.memmap cannot map an empty file (N = 0 points)
            arrays[name] = np.memmap(path, dtype=dtype, mode="r", shape=full) if np.prod(full) else np.zeros(full, dtype)
        with atomic_write_path(final) as tmp:
            with open(tmp, "wb") as fh:
                extra = {} if self._query_xy_input is None else {"query_xy_input": self._query_xy_input}
                np.savez_compressed(fh, **arrays, query_xy=self.query_xy, query_frame=np.int64(self.query_frame),
                                    meta=np.array(json.dumps(self.meta, default=_json_default)), **extra)
        del arrays
        return final

    def abort(self) -> None:
        """Close and remove the spools (final files already written are kept)."""
        self._closed = True
        handles = list(self._spools.values()) + ([self._csv] if self._csv is not None else [])
        for path, fh in handles:
            fh.close()
            with contextlib.suppress(FileNotFoundError):  # already moved onto the final CSV name
                path.unlink()
        self._spools.clear()
        self._csv = None

    def __enter__(self) -> "TracksStreamWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
        elif not self._closed:
            self.finalize()
