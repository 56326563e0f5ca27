#!/usr/bin/env python3
"""A tracker's median time a frame, this checkout against another commit's code, in alternating runs.

The frames are rendered once by this checkout's synth and saved; each run is a fresh
subprocess that imports ``amfst_cv`` from one code folder (``PYTHONPATH``), builds
``make_tracker(KIND, k=K)`` with that code's defaults, and times every
``track(frame)`` call, the frame's preparation included (median of the frames after
the first 15, STIR's convention). Runs alternate between the two codes, so a load
that comes and goes hits both. Make the other commit's folder with
``git worktree add /tmp/base COMMIT``. ``--set KEY=VALUE`` (``TrackerConfig`` fields)
changes this checkout's tracker only: the other commit may not know the key.

Usage::

    python tools/bench_vs_commit.py --baseline /tmp/base [--repeats 3] [--tracker amfst --k 4]
        [--frames 90] [--seed 100] [--paired] [--set KEY=VALUE ...]   # 640x512, 1024 points
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

#: What each timing subprocess runs (it imports whichever amfst_cv PYTHONPATH gives).
_CHILD = """
import json, sys, time
import numpy as np
import amfst_cv
from amfst_cv.tracking import make_tracker
frames = np.load(sys.argv[1], mmap_mode="r")
query = np.load(sys.argv[2])
tracker = make_tracker(sys.argv[3], k=int(sys.argv[4]), config=json.loads(sys.argv[5]) or None)
tracker.init(np.array(frames[0]), query)
ms = []
for i in range(1, len(frames)):
    frame = np.array(frames[i])
    t0 = time.perf_counter()
    tracker.track(frame)
    ms.append((time.perf_counter() - t0) * 1e3)
print(json.dumps({"ms": ms[15:] or ms, "code": amfst_cv.__file__}))
"""


def _time(code: Path, frames: Path, query: Path, kind: str, k: int, config: dict | None = None) -> np.ndarray:
    """Milliseconds of every timed frame (after the first 15) of one run of ``code`` (``config``: its
    tracker's settings)."""
    env = dict(os.environ, PYTHONPATH=str(code))
    # run from the frames' folder: ``python -c`` puts its working folder first on sys.path
    out = subprocess.run([sys.executable, "-c", _CHILD, str(frames), str(query), kind, str(k),
                          json.dumps(config or {})], env=env,
                         cwd=frames.parent, check=True, capture_output=True, text=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if Path(result["code"]).resolve().parents[1] != code.resolve():
        raise SystemExit(f"the run meant for {code} imported {result['code']}")
    return np.asarray(result["ms"], np.float64)


#: Name the other commit's package is imported under in ``--paired`` runs.
_BASE_PACKAGE = "amfst_cv_baseline"


def _paired(baseline: Path, frames: np.ndarray, query: np.ndarray, kind: str, k: int, repeats: int,
            tmp: Path, config: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame ms ``(repeats, T)`` of the baseline and of this code, the two trackers run in turn per frame."""
    shutil.copytree(baseline / "amfst_cv", tmp / _BASE_PACKAGE)
    sys.path.insert(0, str(tmp))
    base_tracking = importlib.import_module(f"{_BASE_PACKAGE}.tracking")
    from amfst_cv.tracking import make_tracker

    base_ms = np.zeros((repeats, len(frames) - 1))
    this_ms = np.zeros_like(base_ms)
    for r in range(repeats):
        pair = [base_tracking.make_tracker(kind, k=k), make_tracker(kind, k=k, config=config or None)]
        for tracker in pair:
            tracker.init(np.array(frames[0]), query)
        for i in range(1, len(frames)):
            frame = np.array(frames[i])
            for side in ((0, 1) if (i + r) % 2 else (1, 0)):
                t0 = time.perf_counter()
                pair[side].track(frame)
                (base_ms if side == 0 else this_ms)[r, i - 1] = (time.perf_counter() - t0) * 1e3
        for tracker in pair:
            getattr(tracker, "close", lambda: None)()
        ratio = np.median(this_ms[r, 15:] / base_ms[r, 15:])
        print(f"pass {r + 1}: baseline {np.median(base_ms[r, 15:]):.1f} ms, this {np.median(this_ms[r, 15:]):.1f} ms, "
              f"median per-frame ratio {ratio:.2f}", flush=True)
    return base_ms[:, 15:], this_ms[:, 15:]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", type=Path, required=True, help="folder holding the other commit's amfst_cv/")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--tracker", default="amfst")
    p.add_argument("--k", type=int, default=4)
    p.add_argument("--frames", type=int, default=90)
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--paired", action="store_true", help="both codes in one process, frame by frame in turn")
    p.add_argument("--set", dest="config", action="append", default=[], metavar="KEY=VALUE",
                   help="a TrackerConfig field of this checkout's tracker (repeatable)")
    args = p.parse_args(argv)
    if not (args.baseline / "amfst_cv" / "__init__.py").exists():
        raise SystemExit(f"--baseline {args.baseline}: no amfst_cv package there")
    sys.path.insert(0, str(REPO))
    sys.path.insert(0, str(REPO / "tools"))
    from amfst_cv.synth import SynthConfig, SyntheticClip
    from amfst_cv.tracking.config import TrackerConfig
    from bench_core import parse_settings

    config = parse_settings(args.config)
    try:
        TrackerConfig.from_dict(config)  # a bad key fails here, not in the timed runs
    except ValueError as err:
        raise SystemExit(f"--set: {err}") from None
    this = "this checkout" + (f" ({', '.join(args.config)})" if args.config else "")

    clip = SyntheticClip(SynthConfig(seed=args.seed, n_frames=args.frames))
    with tempfile.TemporaryDirectory(prefix="amfst-vs-") as tmp:
        frames, query = Path(tmp) / "frames.npy", Path(tmp) / "query.npy"
        np.save(frames, np.stack(list(clip.frames())))
        np.save(query, clip.query_xy.astype(np.float32))
        if args.paired:
            base_ms, this_ms = _paired(args.baseline.resolve(), np.load(frames, mmap_mode="r"), np.load(query),
                                       args.tracker, args.k, args.repeats, Path(tmp), config)
            h, w = clip.shape_hw
            ratios = (this_ms / base_ms).ravel()
            print(f"\n{args.tracker}{args.k}, {w}x{h}, {len(clip.query_xy)} points, {args.repeats} passes, "
                  f"the two codes in turn on every frame\n\n| code | median ms |\n|---|---|\n"
                  f"| baseline {args.baseline} | {np.median(base_ms):.1f} |\n| {this} | {np.median(this_ms):.1f} |\n"
                  f"| median per-frame ratio (quartiles) | {np.median(ratios):.2f} "
                  f"({np.quantile(ratios, 0.25):.2f}-{np.quantile(ratios, 0.75):.2f}) |")
            return 0
        base_runs, this_runs = [], []
        for r in range(args.repeats):
            base_runs.append(_time(args.baseline.resolve(), frames, query, args.tracker, args.k))
            this_runs.append(_time(REPO, frames, query, args.tracker, args.k, config))
            base, this = np.median(base_runs[-1]), np.median(this_runs[-1])
            print(f"run {r + 1}: baseline {base:.1f} ms, this {this:.1f} ms, ratio {this / base:.2f}", flush=True)
    base_med, this_med = (float(np.median([np.median(run) for run in runs])) for runs in (base_runs, this_runs))
    base_min, this_min = (float(np.median(np.min(np.stack(runs), axis=0))) for runs in (base_runs, this_runs))
    h, w = clip.shape_hw
    print(f"\n{args.tracker}{args.k}, {w}x{h}, {len(clip.query_xy)} points, {args.repeats} runs each\n\n"
          f"| code | median of the run medians, ms | median of each frame's fastest run, ms |\n|---|---|---|\n"
          f"| baseline {args.baseline} | {base_med:.1f} | {base_min:.1f} |\n"
          f"| {this} | {this_med:.1f} | {this_min:.1f} |\n"
          f"| ratio | {this_med / base_med:.2f} | {this_min / base_min:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
