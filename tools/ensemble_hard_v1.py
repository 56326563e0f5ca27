#!/usr/bin/env python3
"""Per-clip means over several runs of ``tools/eval_hard_v1.py``, and the equal-k comparison on those means.

A clip's end δ_avg moves by 0.3-0.4 when its queries move by 6e-5 px (docs/performance.md,
round 3h): one run decides "A-MFST-k >= MFST-k on this seed" about as well as a coin. Runs
made with imperceptibly different settings (``--set guess_sigma_px=40``, ``40.01``,
``39.99``) are an ensemble of that noise; their mean per clip is the better estimate. Every
``--json`` file must hold the same clips and trackers.

Usage::

    python tools/ensemble_hard_v1.py run40.json run40.01.json run39.99.json [--metric d_avg]
        [--trackers mfst4 amfst4 mfst7 amfst7]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def load_runs(paths: list[Path], trackers: list[str] | None = None) -> list[list[dict]]:
    """The ``rows`` of each file (only ``trackers``' if given); SystemExit naming the file when it is
    unreadable or holds other clips or trackers."""
    runs, keys = [], None
    for path in paths:
        try:
            rows = json.loads(Path(path).read_text())["rows"]
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise SystemExit(f"{path}: not an eval_hard_v1.py --json file ({exc})") from None
        if trackers:
            rows = [r for r in rows if r["tracker"] in trackers]
            if not rows:
                raise SystemExit(f"{path}: none of the trackers {', '.join(trackers)}")
        mine = sorted((r["clip"], r["tracker"]) for r in rows)
        if keys is not None and mine != keys:
            raise SystemExit(f"{path}: other clips or trackers than {paths[0]}")
        keys = mine
        runs.append(rows)
    return runs


def ensemble_means(runs: list[list[dict]], metric: str) -> dict[tuple[str, str], float]:
    """``{(clip, tracker): mean of metric over the runs}``."""
    values: dict[tuple[str, str], list[float]] = {}
    for rows in runs:
        for r in rows:
            values.setdefault((r["clip"], r["tracker"]), []).append(float(r[metric]))
    return {key: float(np.mean(v)) for key, v in values.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path, help="eval_hard_v1.py --json files")
    p.add_argument("--metric", default="d_avg", help="a row field (d_avg, occ_mee_px, end_false_hidden_pct, ...)")
    p.add_argument("--trackers", nargs="+", default=None, help="only these (each file must have them all)")
    args = p.parse_args(argv)
    runs = load_runs(args.runs, args.trackers)
    if args.metric not in runs[0][0]:
        raise SystemExit(f"--metric {args.metric}: the rows have {', '.join(runs[0][0])}")
    means = ensemble_means(runs, args.metric)
    clips = list(dict.fromkeys(r["clip"] for r in runs[0]))
    trackers = list(dict.fromkeys(r["tracker"] for r in runs[0]))
    print(f"mean {args.metric} over {len(runs)} runs per clip\n")
    print("| clip | " + " | ".join(trackers) + " |")
    print("|---|" + "---|" * len(trackers))
    for clip in clips:
        print(f"| {clip} | " + " | ".join(f"{means[clip, t]:.2f}" for t in trackers) + " |")
    print("| mean | " + " | ".join(f"{np.mean([means[c, t] for c in clips]):.2f}" for t in trackers) + " |")
    for k in range(2, 9):
        a, m = f"amfst{k}", f"mfst{k}"
        if a in trackers and m in trackers:
            wins = sum(means[c, a] >= means[c, m] for c in clips)
            print(f"{a} >= {m} on the ensemble means of {wins}/{len(clips)} clips")
    return 0


if __name__ == "__main__":
    sys.exit(main())
