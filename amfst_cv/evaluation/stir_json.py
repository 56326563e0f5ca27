"""Files STIR's official scorer reads (STIRMetrics): predictions, the start/end truth and latencies.

STIRMetrics scores 2D tracking with::

    python calculate_error_from_json2d.py --startgt gt_positions_start.json \\
        --endgt gt_positions_end.json --model_predictions positions_amfst4.json

Every file maps a clip key to a value. The key is ``str(<datadir>/<dir>/left*/seqNN)``, the path of
the clip's ``seq`` folder as STIRLoader builds it from its ``datadir`` (so write the files with the
same DATA path the scorer's ``config.json`` names). The scorer asserts that every prediction key is
in both truth files.

* ``positions_<tracker>.json``: ``{key: [[x, y], ...]}``, the predicted end positions of the start
  points, in start-centre order, full-resolution pixels (STIR's own trackers' output).
* ``gt_positions_start.json`` / ``gt_positions_end.json``: ``{key: [[x, y], ...]}``, the tattoo
  centres of the start and end segmentations, as ``write2dgtjson.py`` writes them (integers; start and
  end sets have no correspondence).
* ``latency_<tracker>.json``: ``{key: [ms, ...]}``, one latency per frame, as STIRMetrics'
  ``LatencyLogger.export_latencies_to_json`` writes them.
* With depth truth (stereo synthetic clips, :mod:`amfst_cv.evaluation.stir3d`):
  ``positions3d_<tracker>.json``, ``gt_3d_positions_start.json`` and ``gt_3d_positions_end.json``
  (``{key: [[X, Y, Z], ...]}``, mm, rectified left camera) for ``calculate_error_from_json3d.py``.
  Every 3D prediction is finite (the scorer stops on one NaN): points without a stereo match of
  their own are lifted by the fallbacks of :mod:`amfst_cv.evaluation.stir3d`, counted in each
  record's ``stir3d.lifted_by``.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Callable, Iterable, Mapping

from ..errors import InputError
from ..io.atomic import atomic_write_text

__all__ = ["stir_clip_key", "write_stir_json", "stir_json_names"]

#: The 2D truth files (always written).
TRUTH_NAMES = ("gt_positions_start.json", "gt_positions_end.json")


def stir_json_names(trackers: Iterable[str]) -> list[str]:
    """The files :func:`write_stir_json` always writes for ``trackers`` (the 3D ones only come with depth truth)."""
    return [*TRUTH_NAMES, *(f"{prefix}_{t}.json" for t in trackers for prefix in ("positions", "latency"))]


def stir_clip_key(data_root: str | os.PathLike, clip_name: str) -> str:
    """``str(Path(data_root) / clip_name)``: the key STIRLoader gives a clip (``clip_name`` = ``<dir>/left/seqNN``)."""
    return str(Path(data_root) / clip_name)


def write_stir_json(out_dir: str | os.PathLike, data_root: str | os.PathLike, records: Iterable[Mapping], *,
                    path_for: Callable[[str], Path] | None = None) -> list[Path]:
    """Write the scorer's files from evaluation records (:func:`~amfst_cv.evaluation.run_job`).

    Parameters
    ----------
    out_dir : path-like
        Folder to write into (must exist); each file is written atomically.
    path_for : callable, optional
        Where to write the file of a name instead of ``out_dir / name``: ``amfst eval`` passes the
        staging of its ``--stir-json`` run folder (:meth:`amfst_cv.io.run_folder.RunFolder.path`), so
        that the files replace an earlier run's as one set, and nothing changes when the run fails.
    data_root : path-like
        The STIR root as the scorer's ``config.json`` ``datadir`` names it.
    records : iterable of mapping
        ``status == "ok"`` records with ``clip``, ``tracker``, ``start_xy``, ``end_gt_xy``,
        ``end_xy`` and ``frame_seconds``; failed records are left out.

    Returns
    -------
    list of pathlib.Path
        The files written (truth files, then one positions and one latency file per tracker).

    Raises
    ------
    InputError
        A record from an earlier version lacks the predictions (re-run without resuming).
    """
    out = Path(out_dir)
    where = path_for if path_for is not None else (lambda name: out / name)
    start, end = {}, {}
    positions: dict[str, dict[str, list]] = {}
    latency: dict[str, dict[str, list]] = {}
    records_ok = [rec for rec in records if rec.get("status") == "ok"]
    for rec in records_ok:
        missing = [k for k in ("start_xy", "end_gt_xy", "end_xy", "frame_seconds") if k not in rec]
        if missing:
            raise InputError(f"evaluation record {rec.get('clip')} ({rec.get('tracker')}) lacks "
                             f"{', '.join(missing)}: it was written by an earlier version; run again with a new --out")
        key = stir_clip_key(data_root, rec["clip"])
        start[key] = [[int(round(x)), int(round(y))] for x, y in rec["start_xy"]]
        end[key] = [[int(round(x)), int(round(y))] for x, y in rec["end_gt_xy"]]
        positions.setdefault(rec["tracker"], {})[key] = [[float(x), float(y)] for x, y in rec["end_xy"]]
        latency.setdefault(rec["tracker"], {})[key] = [1000.0 * float(s) for s in rec["frame_seconds"]]
    start3d, end3d, positions3d = {}, {}, {}
    for rec in records_ok:
        if rec.get("stir3d"):
            finite = all(v is not None and math.isfinite(v) for xyz in rec["stir3d"]["end_xyz_mm"] for v in xyz)
            if not finite:  # records of version 3 left unmatched clips NaN (null), which stops the scorer
                raise InputError(f"evaluation record {rec.get('clip')} ({rec.get('tracker')}) holds non-finite 3D "
                                 f"predictions: it was written by an earlier version; run again with a new --out")
            key = stir_clip_key(data_root, rec["clip"])
            start3d[key] = rec["stir3d"]["start_gt_xyz_mm"]
            end3d[key] = rec["stir3d"]["end_gt_xyz_mm"]
            positions3d.setdefault(rec["tracker"], {})[key] = rec["stir3d"]["end_xyz_mm"]
    written = []

    def write(name: str, text: str) -> None:
        path = where(name)
        atomic_write_text(path, text)
        written.append(path)

    if start3d:
        for name, doc in (("gt_3d_positions_start.json", start3d), ("gt_3d_positions_end.json", end3d)):
            write(name, json.dumps(doc))
        for tracker in sorted(positions3d):
            write(f"positions3d_{tracker}.json", json.dumps(positions3d[tracker]))
    for name, doc in zip(TRUTH_NAMES, (start, end)):
        write(name, json.dumps(doc))
    for tracker in sorted(positions):
        for prefix, doc in (("positions", positions[tracker]), ("latency", latency[tracker])):
            write(f"{prefix}_{tracker}.json", json.dumps(doc, indent=1 if prefix == "latency" else None))
    return written
