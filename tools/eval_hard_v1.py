#!/usr/bin/env python3
"""Score trackers on clips rendered by ``../shared/bench/hard_v1/make_hard.py``, with its own scorer.

Each clip folder holds ``frames/``, ``query.csv`` and ``gt.npz``; the tracks are
scored by ``score.py`` beside the generator (independent of the project's metric
code), imported from ``../shared``, never copied. One row per clip and tracker,
then the mean per tracker, and the share of clips on which each adaptive
tracker is at least its fixed counterpart at the same k.

Usage::

    python tools/eval_hard_v1.py /tmp/hv1/seed7 /tmp/hv1/seed8 [--trackers chain mfst4 amfst4]
        [--set KEY=VALUE ...] [--lk KEY=VALUE ...] [--max-frames N] [--json out.json]
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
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

HARD_V1 = REPO.parent / "shared" / "bench" / "hard_v1"
#: A point counts as settled at the end when the truth has shown it for at least this many last frames: a
#: point an instrument uncovered just before the end is still under the edge of the LK window.
SETTLED_FRAMES = 10
#: A reported position farther than this from the truth is wrong, whatever its flag: a point 8 px off has
#: left its 15 px LK window (hard_v1's δ thresholds are 4, 8, 16, 32 and 64 px).
WRONG_PX = 8.0
#: The trackers scored when ``--trackers`` is not given, in the order of the tables.
TRACKERS = ("chain", "mfst4", "amfst4", "mfst7", "amfst7")


def load_scorer():
    """``score(pred_xy, pred_vis, gt_xy, gt_occ)`` of hard_v1's ``score.py``."""
    spec = importlib.util.spec_from_file_location("hard_v1_score", HARD_V1 / "score.py")
    if spec is None or not (HARD_V1 / "score.py").exists():
        raise SystemExit(f"hard_v1 scorer not found at {HARD_V1 / 'score.py'}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.score


def track_frames(frames, query_xy: np.ndarray, spec: str, config: dict, flow_config: dict | None = None):
    """Positions (T, N, 2) float32 px, visibility (T, N) bool, each frame's tracker ms and the number of
    frames matched twice (``TrackerConfig.collapse_share``) of one tracker."""
    tracker = tracker_from_spec(spec, config=config, flow_config=flow_config or None)
    positions, visible, ms = [], [], []
    rematched = 0
    try:
        for r in pipeline.run(frames, query_xy, tracker):
            positions.append(r.step.positions_xy)
            visible.append(r.step.visible)
            ms.append(r.tracker_s * 1e3)
            rematched += r.step.rematched
    finally:
        tracker.close()
    return np.stack(positions), np.stack(visible), ms, rematched


def track_clip(clip: Path, spec: str, config: dict, max_frames: int | None, flow_config: dict | None = None):
    """Positions (T, N, 2), visibility (T, N), the tracker's median ms per frame and the frames matched twice."""
    pos, vis, ms, rematched = track_frames(open_frames(clip / "frames", end_frame=max_frames),
                                           load_points(clip / "query.csv"), spec, config, flow_config)
    return pos, vis, float(np.median(ms[15:] or ms)), rematched


def end_scores(score, pos_xy: np.ndarray, visible: np.ndarray, gt_xy: np.ndarray, gt_occ: np.ndarray) -> dict:
    """hard_v1's scores at the last frame, and the end false-hidden share.

    ``d_avg``, ``mee_px``, ``occ_mee_px``, ``occ_d_avg`` (all points visible in the
    truth at the last frame, and those of them occluded once), ``end_false_hidden_pct``:
    points visible in the truth at the last frame that the tracker flags hidden there
    (track_metrics' false_hidden_pct pools every frame instead), and
    ``settled_false_hidden_pct``: the same among the points the truth has shown for
    the last ``SETTLED_FRAMES`` frames (not those an instrument uncovered at the end);
    ``occluded_flagged_pct``: the share of the truth's occluded point-frames the tracker
    flags hidden (hard_v1's scorer; what a restore rule that is too willing loses).
    The false-hidden points split by where they are reported, and the visible ones
    that are wrong: ``end_hidden_right_pct``, flagged hidden within ``WRONG_PX`` of the
    truth (only the flag is wrong), and ``end_wrong_visible_pct``, flagged visible
    but farther than ``WRONG_PX`` (a restore onto a look-alike, or drift); both in
    % of the points visible in the truth at the last frame.
    """
    s = score(pos_xy.astype(np.float64), visible, gt_xy, gt_occ)
    truth_vis = ~gt_occ[-1]
    settled = ~gt_occ[-SETTLED_FRAMES:].any(axis=0)
    n_vis = max(1, truth_vis.sum())
    right = np.linalg.norm(pos_xy[-1].astype(np.float64) - gt_xy[-1], axis=1) <= WRONG_PX
    return {"d_avg": s["end_all"]["d_avg"], "mee_px": s["end_all"]["mee"], "occ_mee_px": s["end_once_occluded"]["mee"],
            "occ_d_avg": s["end_once_occluded"]["d_avg"],
            "end_false_hidden_pct": float((~visible[-1] & truth_vis).sum() / n_vis * 100),
            "settled_false_hidden_pct": float((~visible[-1] & settled).sum() / max(1, settled.sum()) * 100),
            "end_hidden_right_pct": float((~visible[-1] & truth_vis & right).sum() / n_vis * 100),
            "end_wrong_visible_pct": float((visible[-1] & truth_vis & ~right).sum() / n_vis * 100),
            "occluded_flagged_pct": s["occluded_flagged_pct"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("clips", nargs="+", type=Path)
    p.add_argument("--trackers", nargs="+", default=list(TRACKERS))
    p.add_argument("--set", dest="config", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--lk", dest="flow_config", action="append", default=[], metavar="KEY=VALUE",
                   help="a field of the LK backend's LKConfig")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    score = load_scorer()
    config = parse_settings(args.config)
    flow_config = parse_settings(args.flow_config, "--lk")
    rows = []
    for clip in args.clips:
        gt = np.load(clip / "gt.npz")
        for spec in args.trackers:
            t0 = time.perf_counter()
            pos, vis, ms, rematched = track_clip(clip, spec, config, args.max_frames, flow_config)
            t = pos.shape[0]
            row = {"clip": clip.name, "tracker": spec,
                   **end_scores(score, pos, vis, gt["tracks_xy"][:t], gt["occluded"][:t]),
                   "tracker_ms": ms, "wall_s": time.perf_counter() - t0, "rematched_frames": rematched}
            false_hidden = row["end_false_hidden_pct"]
            rows.append(row)
            print(f"{row['clip']:>10} {spec:>14}  d_avg {row['d_avg']:6.1f}  MEE {row['mee_px']:7.2f}  "
                  f"occ MEE {row['occ_mee_px']:7.2f}  end false-hidden {false_hidden:5.1f} % "
                  f"(settled {row['settled_false_hidden_pct']:5.1f} %, right place {row['end_hidden_right_pct']:5.1f} %)  "
                  f"wrong visible {row['end_wrong_visible_pct']:5.1f} %  occluded flagged "
                  f"{row['occluded_flagged_pct'] or 0.0:5.1f} %  {ms:6.1f} ms  "
                  f"rematched {row['rematched_frames']}",
                  flush=True)
    print("\n| tracker | mean d_avg | mean end MEE px | mean once-occ MEE px | mean end false-hidden % "
          "| settled false-hidden % | false-hidden in the right place % | wrong visible % | occluded flagged % |")
    print("|---|---|---|---|---|---|---|---|---|")
    for spec in args.trackers:
        mine = [r for r in rows if r["tracker"] == spec]
        print(f"| {spec} | {np.mean([r['d_avg'] for r in mine]):.1f} | {np.mean([r['mee_px'] for r in mine]):.2f} | "
              f"{np.mean([r['occ_mee_px'] for r in mine]):.2f} | {np.mean([r['end_false_hidden_pct'] for r in mine]):.1f} | "
              f"{np.mean([r['settled_false_hidden_pct'] for r in mine]):.1f} | "
              f"{np.mean([r['end_hidden_right_pct'] for r in mine]):.1f} | "
              f"{np.mean([r['end_wrong_visible_pct'] for r in mine]):.1f} | "
              f"{np.mean([r['occluded_flagged_pct'] or 0.0 for r in mine]):.1f} |")
    for k in (4, 7):
        a, m = f"amfst{k}", f"mfst{k}"
        if a in args.trackers and m in args.trackers:
            wins = [next(r for r in rows if r["clip"] == c.name and r["tracker"] == a)["d_avg"]
                    >= next(r for r in rows if r["clip"] == c.name and r["tracker"] == m)["d_avg"] for c in args.clips]
            print(f"{a} >= {m} on {sum(wins)}/{len(wins)} clips")
    if args.json:
        args.json.write_text(json.dumps({"config": config, "flow_config": flow_config, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
