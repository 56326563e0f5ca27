#!/usr/bin/env python3
"""Where a tracker's frame time goes: its ``cv.calcOpticalFlowPyrLK`` calls by role, and the rest.

Renders the project's synthetic clip (640x512, 1024 points by default), or reads ``--video``
with a ``--grid`` of points in its first frame, steps
``make_tracker(KIND, k=K)`` through it the way ``amfst bench`` does (each
``track(frame)`` prepares its own frame), and records every pyramidal LK call
the step makes, on any thread: its role, its points and its wall time. The
roles are the global motion's corners (``motion.track_corners``, both
directions), the tracker's narrow searches (``LKConfig.guess_levels`` pyramid
levels), its fine ones (``LKConfig.fine_levels``, under ``TrackerConfig.fine_passes``)
and its wide ones (``LKConfig.levels``: the retry of ``t-1``, the
recovery of hidden points, frames without a reliable motion). ``--set KEY=VALUE``
sets a ``TrackerConfig`` field. Per role: calls
and milliseconds per frame (mean over the timed frames, the first
``--skip`` left out) and the median points per call; then the step's median
time and what is left outside LK (median over frames of the step's time minus
its LK calls' time), and the median number of points hidden after a step (hidden
points are what the wide searches and the neighbourhood guesses work for).

Usage::

    python tools/lk_calls.py [--tracker amfst --k 4] [--frames 90] [--seed 100] [--skip 15] [--set KEY=VALUE ...]
    python tools/lk_calls.py --video CLIP.mp4 --grid 16 [--frames 300]   # a video's first frames
"""
from __future__ import annotations

import argparse
import sys
import threading
import time
import traceback
from collections import defaultdict
from pathlib import Path

import cv2 as cv
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from amfst_cv.evaluation.roundtrip import left_frames  # noqa: E402
from amfst_cv.io.points import grid_points  # noqa: E402
from amfst_cv.io.video import open_frames  # noqa: E402
from amfst_cv.synth import SynthConfig, SyntheticClip  # noqa: E402
from amfst_cv.tracking import make_tracker  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_core import parse_settings  # noqa: E402

#: Row order of the table.
ROLES = ("global motion corners", "narrow search", "fine search", "wide search", "other")


class LKRecorder:
    """Replaces ``cv.calcOpticalFlowPyrLK`` while in a ``with`` block and records each call.

    Parameters
    ----------
    narrow_levels : int
        ``maxLevel`` of the tracker's narrow (guided) searches.
    fine_levels : int or None, keyword-only
        ``maxLevel`` of its fine searches (``LKConfig.fine_levels``), where it differs
        from ``narrow_levels``; any other level of a tracker call counts as a wide search.
    """

    def __init__(self, narrow_levels: int, *, fine_levels: int | None = None) -> None:
        self.narrow_levels = narrow_levels
        self.fine_levels = fine_levels
        self.frame = -1  # the frame the calls are counted for; -1: not counted
        self.calls: list[tuple[int, str, int, float]] = []  # (frame, role, points, seconds)
        self._lock = threading.Lock()
        self._original = None

    def role(self, max_level: int) -> str:
        names = {frame.name for frame in traceback.extract_stack(limit=12)}
        if "track_corners" in names:
            return "global motion corners"
        if "track_with_residual" in names:
            if max_level == self.narrow_levels:
                return "narrow search"
            return "fine search" if max_level == self.fine_levels else "wide search"
        return "other"

    def __enter__(self) -> "LKRecorder":
        self._original = original = cv.calcOpticalFlowPyrLK

        def recorded(prev, nxt, pts, *args, **kwargs):
            frame, role = self.frame, self.role(int(kwargs.get("maxLevel", 3)))
            t0 = time.perf_counter()
            out = original(prev, nxt, pts, *args, **kwargs)
            seconds = time.perf_counter() - t0
            if frame >= 0:
                with self._lock:
                    self.calls.append((frame, role, int(np.asarray(pts).reshape(-1, 2).shape[0]), seconds))
            return out

        cv.calcOpticalFlowPyrLK = recorded
        return self

    def __exit__(self, *exc) -> None:
        cv.calcOpticalFlowPyrLK = self._original


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tracker", default="amfst")
    p.add_argument("--k", type=int, default=4)
    p.add_argument("--frames", type=int, default=90)
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--skip", type=int, default=15, help="untimed frames after the first (STIR's convention)")
    p.add_argument("--video", type=Path, default=None, help="a video or image folder instead of the synthetic clip")
    p.add_argument("--grid", type=int, default=16, help="with --video: grid spacing of the points, px")
    p.add_argument("--set", dest="config", action="append", default=[], metavar="KEY=VALUE",
                   help="a TrackerConfig field (repeatable)")
    args = p.parse_args(argv)
    config = parse_settings(args.config)
    if args.frames < args.skip + 3:
        raise SystemExit(f"--frames {args.frames}: need at least --skip + 3 = {args.skip + 3} frames")

    if args.video is None:
        clip = SyntheticClip(SynthConfig(seed=args.seed, n_frames=args.frames))
        frames, query, source = list(clip.frames()), clip.query_xy.astype(np.float32), f"synthetic seed {args.seed}"
    else:
        frames = left_frames(open_frames(args.video), max_frames=args.frames)
        if len(frames) < args.skip + 3:
            raise SystemExit(f"--video {args.video}: {len(frames)} frames, need at least --skip + 3 = {args.skip + 3}")
        query, source = grid_points(frames[0], args.grid), f"{args.video.name}, grid {args.grid} px"
    step_ms, hidden = {}, []
    with make_tracker(args.tracker, k=args.k, config=config or None) as tracker:
        lk = getattr(tracker.flow, "config", None)
        narrow = getattr(lk, "guess_levels", None)
        narrow = getattr(lk, "levels", -1) if narrow is None else narrow
        with LKRecorder(narrow, fine_levels=getattr(lk, "fine_levels", None)) as rec:
            tracker.init(frames[0], query)
            for i, frame in enumerate(frames[1:], start=1):
                rec.frame = i if i > args.skip else -1
                step = tracker.track(frame)
                if rec.frame >= 0:
                    step_ms[i] = step.seconds * 1e3  # the whole step, its frame's preparation included
                    hidden.append(int((~step.visible).sum()))

    timed = sorted(step_ms)
    n = len(timed)
    lk_ms = defaultdict(float)
    by_role: dict[str, list[tuple[int, float]]] = defaultdict(list)
    for frame, role, points, seconds in rec.calls:
        lk_ms[frame] += seconds * 1e3
        by_role[role].append((points, seconds * 1e3))
    h, w = frames[0].shape[:2]
    print(f"\n{args.tracker}{args.k}, {source}, {w}x{h}, {len(query)} points ({np.median(hidden):.0f} hidden at the "
          f"median), frames {timed[0]}-{timed[-1]}, OpenCV threads {cv.getNumThreads()}\n")
    print("| part of the step | calls a frame | points a call (median) | ms a frame | share of the step |")
    print("|---|---|---|---|---|")
    step_median = float(np.median([step_ms[f] for f in timed]))
    for role in ROLES:
        if role not in by_role:
            continue
        points, ms = (np.array(col, np.float64) for col in zip(*by_role[role]))
        per_frame = ms.sum() / n
        print(f"| LK: {role} | {len(ms) / n:.2f} | {np.median(points):.0f} | {per_frame:.2f} | "
              f"{per_frame / step_median:.0%} |")
    outside = float(np.median([step_ms[f] - lk_ms[f] for f in timed]))
    print(f"| outside LK (median over frames) | | | {outside:.2f} | {outside / step_median:.0%} |")
    print(f"| the step (median) | | | {step_median:.2f} | 100% |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
