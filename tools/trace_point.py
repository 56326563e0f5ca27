#!/usr/bin/env python3
"""Follow one point through a tracker, frame by frame: every candidate's answer, its errors, and the decision.

How the lost points of rounds 3c-3h were found: a point that ends far from the truth
is followed back to the frame where it went wrong. Reads a clip folder in hard_v1's
layout (``frames/``, ``query.csv`` and, if present, ``gt.npz`` with the truth) and
prints, for each frame in the range, each candidate frame's prediction, its
forward-backward error ``E`` and selection score, its distance to the truth, then
what the tracker did:

* ``visible from f``: the point answers from candidate ``f``;
* ``occluded``: no candidate left with ``E <= tau_px`` (SPEC 4.4);
* ``hidden, a candidate passed``: some candidate passed, yet the point is hidden
  (the coherence filter, the drift gate, or the chosen candidate itself failed);
  the restore gate's exclusions show as candidates with a finite ``E`` that were
  not taken for a hidden point.

Only the tracker's public :class:`~amfst_cv.tracking.state.Step` is read, so any
tracker spec works (``amfst4``, ``mfst7``, ``amfst4:paper``, ...).

Usage::

    python tools/trace_point.py /tmp/hv1/seed123 --tracker amfst4 --point 160 --frames 290 296
        [--set KEY=VALUE ...]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from amfst_cv import pipeline  # noqa: E402
from amfst_cv.io.points import load_points  # noqa: E402
from amfst_cv.io.video import open_frames  # noqa: E402
from amfst_cv.tracking import tracker_from_spec  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_core import parse_settings  # noqa: E402


def decision(step, point: int, tau_px: float) -> str:
    """What the tracker did with ``point`` at this step, in words (see the module docstring)."""
    if step.visible[point]:
        return f"visible from {int(step.source_frame[point])}"
    epe = step.epe_matrix[:, point]
    if step.mask_matrix is not None:
        epe = np.where(step.mask_matrix[:, point], np.inf, epe)
    return "hidden, a candidate passed" if np.any(epe <= tau_px) else "occluded"


def trace(clip: Path, spec: str, point: int, first: int, last: int, config: dict, out=None) -> int:
    """Print the trace of ``point`` over frames ``first..last`` of ``clip`` (to ``out``, default stdout);
    returns the number of frames printed."""
    out = sys.stdout if out is None else out
    query = load_points(clip / "query.csv")
    if not 0 <= point < len(query):
        raise SystemExit(f"--point {point}: the clip has points 0..{len(query) - 1}")
    truth = None
    if (clip / "gt.npz").exists():
        gt = np.load(clip / "gt.npz")
        truth, occluded = gt["tracks_xy"], gt["occluded"]
    tracker = tracker_from_spec(spec, config=config or None)
    tau_px = tracker.config.tau_px
    printed = 0
    steps = pipeline.run(open_frames(clip / "frames"), query, tracker)
    try:
        for r in steps:
            step = r.step
            t = step.frame_index
            if t > last:
                break
            if t < first:
                continue
            x, y = step.positions_xy[point]
            head = f"t={t:4d}  reported ({x:7.1f}, {y:7.1f})"
            if truth is not None:
                err = float(np.linalg.norm(step.positions_xy[point] - truth[t, point]))
                head += (f"  truth ({truth[t, point, 0]:7.1f}, {truth[t, point, 1]:7.1f})"
                         f"{' occluded' if occluded[t, point] else ''}  error {err:5.1f} px")
            print(f"{head}  {decision(step, point, tau_px)}", file=out)
            for row, f in enumerate(step.candidate_frames):
                px, py = step.predictions_xy[row, point]
                line = (f"    from {int(f):4d}: ({px:7.1f}, {py:7.1f})  E {step.epe_matrix[row, point]:7.2f}"
                        f"  score {step.score_matrix[row, point]:7.2f}")
                if truth is not None and np.isfinite(px):
                    line += f"  to truth {np.linalg.norm(step.predictions_xy[row, point] - truth[t, point]):5.1f}"
                if step.mask_matrix is not None and step.mask_matrix[row, point]:
                    line += "  in the mask"
                print(line, file=out)
            printed += 1
    finally:
        steps.close()  # stops the pipeline's prefetch thread when the range ends before the clip
        tracker.close()
    return printed


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("clip", type=Path, help="folder with frames/, query.csv and optionally gt.npz")
    p.add_argument("--tracker", default="amfst4")
    p.add_argument("--point", type=int, required=True, help="index into query.csv")
    p.add_argument("--frames", type=int, nargs=2, metavar=("FIRST", "LAST"), required=True)
    p.add_argument("--set", dest="config", action="append", default=[], metavar="KEY=VALUE",
                   help="tracker settings")
    args = p.parse_args(argv)
    for name in ("frames", "query.csv"):
        if not (args.clip / name).exists():
            raise SystemExit(f"{args.clip}: no {name} (a clip folder in hard_v1's layout)")
    first, last = args.frames
    if not 1 <= first <= last:
        raise SystemExit(f"--frames {first} {last}: need 1 <= FIRST <= LAST")
    if trace(args.clip, args.tracker, args.point, first, last, parse_settings(args.config)) == 0:
        raise SystemExit(f"--frames {first} {last}: the clip ends before frame {first}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
