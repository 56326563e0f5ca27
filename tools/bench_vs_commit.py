#!/usr/bin/env python3
"""A tracker's median time a frame, this checkout against another commit's code, in alternating runs.

The frames are rendered once by this checkout's synth and saved; each run is a fresh
subprocess that imports ``amfst_cv`` from one code folder (``PYTHONPATH``), builds
``make_tracker(KIND, k=K)`` with that code's defaults, and times every
``track(frame)`` call, the frame's preparation included (median of the frames after
the first 15, STIR's convention). Runs alternate between the two codes, so a load
that comes and goes hits both. Make the other commit's folder with
``git worktree add /tmp/base COMMIT``.

Usage::

    python tools/bench_vs_commit.py --baseline /tmp/base [--repeats 3] [--tracker amfst --k 4]
        [--frames 90] [--seed 100]    # 640x512, 1024 points (SynthConfig defaults)
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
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
tracker = make_tracker(sys.argv[3], k=int(sys.argv[4]))
tracker.init(np.array(frames[0]), query)
ms = []
for i in range(1, len(frames)):
    frame = np.array(frames[i])
    t0 = time.perf_counter()
    tracker.track(frame)
    ms.append((time.perf_counter() - t0) * 1e3)
print(json.dumps({"ms": ms[15:] or ms, "code": amfst_cv.__file__}))
"""


def _time(code: Path, frames: Path, query: Path, kind: str, k: int) -> np.ndarray:
    """Milliseconds of every timed frame (after the first 15) of one run of ``code``."""
    env = dict(os.environ, PYTHONPATH=str(code))
    # run from the frames' folder: ``python -c`` puts its working folder first on sys.path
    out = subprocess.run([sys.executable, "-c", _CHILD, str(frames), str(query), kind, str(k)], env=env,
                         cwd=frames.parent, check=True, capture_output=True, text=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if Path(result["code"]).resolve().parents[1] != code.resolve():
        raise SystemExit(f"the run meant for {code} imported {result['code']}")
    return np.asarray(result["ms"], np.float64)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", type=Path, required=True, help="folder holding the other commit's amfst_cv/")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--tracker", default="amfst")
    p.add_argument("--k", type=int, default=4)
    p.add_argument("--frames", type=int, default=90)
    p.add_argument("--seed", type=int, default=100)
    args = p.parse_args(argv)
    if not (args.baseline / "amfst_cv" / "__init__.py").exists():
        raise SystemExit(f"--baseline {args.baseline}: no amfst_cv package there")
    sys.path.insert(0, str(REPO))
    from amfst_cv.synth import SynthConfig, SyntheticClip

    clip = SyntheticClip(SynthConfig(seed=args.seed, n_frames=args.frames))
    with tempfile.TemporaryDirectory(prefix="amfst-vs-") as tmp:
        frames, query = Path(tmp) / "frames.npy", Path(tmp) / "query.npy"
        np.save(frames, np.stack(list(clip.frames())))
        np.save(query, clip.query_xy.astype(np.float32))
        base_runs, this_runs = [], []
        for r in range(args.repeats):
            base_runs.append(_time(args.baseline.resolve(), frames, query, args.tracker, args.k))
            this_runs.append(_time(REPO, frames, query, args.tracker, args.k))
            base, this = np.median(base_runs[-1]), np.median(this_runs[-1])
            print(f"run {r + 1}: baseline {base:.1f} ms, this {this:.1f} ms, ratio {this / base:.2f}", flush=True)
    base_med, this_med = (float(np.median([np.median(run) for run in runs])) for runs in (base_runs, this_runs))
    base_min, this_min = (float(np.median(np.min(np.stack(runs), axis=0))) for runs in (base_runs, this_runs))
    h, w = clip.shape_hw
    print(f"\n{args.tracker}{args.k}, {w}x{h}, {len(clip.query_xy)} points, {args.repeats} runs each\n\n"
          f"| code | median of the run medians, ms | median of each frame's fastest run, ms |\n|---|---|---|\n"
          f"| baseline {args.baseline} | {base_med:.1f} | {base_min:.1f} |\n"
          f"| this checkout | {this_med:.1f} | {this_min:.1f} |\n"
          f"| ratio | {this_med / base_med:.2f} | {this_min / base_min:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
