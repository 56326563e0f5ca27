"""``run.json``: what a tracking run did, with which parameters and software, and how fast.

Contents (all JSON; NaN and infinities are written as ``null``):

``command``, ``started_utc``, ``wall_seconds``
    The command line, when it started, how long it took end to end.
``parameters``
    Every resolved setting (command line over config file over defaults) and
    the tracker's, flow backend's and annotation configurations.
``input``
    The frame source (:meth:`amfst_cv.io.video.FrameSource.describe`), the
    calibration and rectification when used, the number and origin of points.
``versions``
    Python, amfst_cv, numpy, OpenCV, onnxruntime, tqdm, the platform.
``latency``
    Per-frame wall time statistics in milliseconds (median, mean, P95, P99,
    STIR's ``(P99 + P95 + mean) / 3``) of

    - ``tracker_ms``: the tracker's ``track`` call on one frame (flow
      features, back-checks, selection), the method's latency as STIR counts it;
    - ``flow_ms``: the part of it spent inside the flow backend;
    - ``frame_ms``: everything the command does per frame (decode, rectify,
      segment, track, annotate, encode).

    STIR skips the first 15 frames of a clip (warm-up, memory still filling).
    We do the same when at least :data:`MIN_FRAMES_AFTER_SKIP` (10) tracked
    frames remain after skipping, i.e. on clips of 26 frames or more; on shorter
    clips (the 10-frame SurgT sample) percentiles of a handful of frames would
    mean little, so every ``track`` call is counted, ``skipped_frames`` says 0,
    and the figures then include the warm-up of the first frames (the frame
    memory fills during the first ``k`` frames, so they are cheaper, not dearer). The ``init`` call on the query frame is never in the
    statistics; its time is ``init_ms``.
``per_frame``
    ``frame_indices``, ``visible`` and ``occluded`` point counts, and the three
    per-frame times in ms (``tracker_ms[0]`` is the ``init`` call).
``outputs``
    File names written in the output folder.
"""
from __future__ import annotations

import json
import math
import platform
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..io.atomic import atomic_write_text
from .latency import LatencyConfig, latency_stats

__all__ = ["software_versions", "latency_summary", "build_run_report", "write_run_report",
           "STIR_SKIP_FRAMES", "MIN_FRAMES_AFTER_SKIP"]

#: Leading tracked frames left out of latency statistics (STIR's protocol).
STIR_SKIP_FRAMES = 15
#: Skip only when at least this many tracked frames remain (else count them all).
MIN_FRAMES_AFTER_SKIP = 10

_MS_PER_S = 1000.0


def software_versions() -> dict[str, str]:
    """Versions of Python, amfst_cv and its main dependencies (those importable)."""
    import cv2
    import numpy

    from .. import __version__

    versions = {"python": sys.version.split()[0], "platform": platform.platform(), "amfst_cv": __version__,
                "numpy": numpy.__version__, "opencv": cv2.__version__}
    for name in ("onnxruntime", "tqdm", "kmedoids", "filterpy"):
        if name in sys.modules:
            versions[name] = str(getattr(sys.modules[name], "__version__", "unknown"))
    return versions


def latency_summary(seconds: Sequence[float], *, skip_frames: int | None = None) -> dict[str, Any]:
    """Latency statistics in ms of per-frame times, after STIR's warm-up skip (module docstring).

    Parameters
    ----------
    seconds : sequence of float, shape (T,), seconds
        Time of each tracked frame (the ``init`` call excluded), frame order.
    skip_frames : int, optional
        Leading frames to leave out; default :data:`STIR_SKIP_FRAMES` when at least
        :data:`MIN_FRAMES_AFTER_SKIP` frames remain, else 0.

    Returns
    -------
    dict
        ``skipped_frames``, ``n_frames`` and the statistics of
        :class:`amfst_cv.evaluation.latency.LatencyStats` (``None`` when no frame is left).
    """
    arr = np.asarray(seconds, np.float64)
    if skip_frames is None:
        skip_frames = STIR_SKIP_FRAMES if arr.size >= STIR_SKIP_FRAMES + MIN_FRAMES_AFTER_SKIP else 0
    stats = latency_stats(arr, config=LatencyConfig(skip_frames=int(skip_frames)))
    out = {"skipped_frames": int(min(skip_frames, arr.size))}
    out.update(stats.to_dict())
    return out


def build_run_report(*, command: Sequence[str], started_utc: str, wall_seconds: float,
                     parameters: Mapping[str, Any], input_info: Mapping[str, Any],
                     frame_indices: Sequence[int], visible_counts: Sequence[int], n_points: int,
                     tracker_seconds: Sequence[float], flow_seconds: Sequence[float],
                     frame_seconds: Sequence[float], outputs: Sequence[str],
                     versions: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Assemble the ``run.json`` mapping (module docstring).

    Parameters
    ----------
    frame_indices : sequence of int, shape (T,)
        Video index of each tracked frame.
    visible_counts : sequence of int, shape (T,)
        Visible points at each frame.
    n_points : int
        Points tracked.
    tracker_seconds, flow_seconds, frame_seconds : sequence of float, shape (T,), seconds
        Per-frame times; element 0 is the query frame (``init``), left out of the statistics.
    versions : mapping, optional
        :func:`software_versions` as taken elsewhere in the run (the tracks files' copy); default
        taken now.
    """
    t = len(frame_indices)
    for name, seq in (("visible_counts", visible_counts), ("tracker_seconds", tracker_seconds),
                      ("flow_seconds", flow_seconds), ("frame_seconds", frame_seconds)):
        if len(seq) != t:
            raise ValueError(f"{name} has {len(seq)} values, expected one per frame ({t})")
    vis = np.asarray(visible_counts, np.int64)
    tracker_s = np.asarray(tracker_seconds, np.float64)
    flow_s = np.asarray(flow_seconds, np.float64)
    frame_s = np.asarray(frame_seconds, np.float64)
    latency = {
        "tracker_ms": latency_summary(tracker_s[1:]),
        "flow_ms": latency_summary(flow_s[1:]),
        "frame_ms": latency_summary(frame_s[1:]),
        "init_ms": float(tracker_s[0] * _MS_PER_S) if t else None,
        "note": ("statistics over the tracker's track() calls (the query frame's init() excluded), "
                 f"skipping the first {STIR_SKIP_FRAMES} tracked frames as STIR does when at least "
                 f"{MIN_FRAMES_AFTER_SKIP} remain after them, otherwise over all of them"),
    }
    if t > 1 and tracker_s[1:].sum() > 0:
        latency["flow_share_of_tracker"] = float(flow_s[1:].sum() / tracker_s[1:].sum())
        latency["tracker_frames_per_second"] = float((t - 1) / tracker_s[1:].sum())
    if t > 1 and frame_s[1:].sum() > 0:
        latency["end_to_end_frames_per_second"] = float((t - 1) / frame_s[1:].sum())
    return {
        "command": list(command),
        "started_utc": started_utc,
        "wall_seconds": float(wall_seconds),
        "parameters": dict(parameters),
        "input": dict(input_info),
        "versions": dict(software_versions() if versions is None else versions),
        "n_frames": t,
        "n_points": int(n_points),
        "latency": latency,
        "per_frame": {
            "frame_indices": [int(i) for i in frame_indices],
            "visible": vis.tolist(),
            "occluded": (int(n_points) - vis).tolist(),
            "tracker_ms": np.round(tracker_s * _MS_PER_S, 3).tolist(),
            "flow_ms": np.round(flow_s * _MS_PER_S, 3).tolist(),
            "frame_ms": np.round(frame_s * _MS_PER_S, 3).tolist(),
        },
        "outputs": list(outputs),
    }


def _clean(value):
    """JSON-safe copy: NaN/inf -> None, numpy scalars and arrays -> Python, tuples -> lists, paths -> str."""
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    if isinstance(value, np.generic):
        return _clean(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, (bool, int, str)):
        return value
    raise TypeError(f"run report value of type {type(value).__name__} is not JSON-serialisable: {value!r}")


def write_run_report(path: str | Path, report: Mapping[str, Any]) -> dict[str, Any]:
    """Write ``report`` as indented JSON, atomically (NaN and inf become ``null``).

    Returns
    -------
    dict
        The JSON-safe mapping written (what reading the file back gives), for the HTML page.
    """
    clean = _clean(report)
    atomic_write_text(path, json.dumps(clean, indent=2, allow_nan=False) + "\n")
    return clean
