#!/usr/bin/env python3
"""Round trip (SPEC 7.4) of several trackers on the real clips in ``../shared/data``: one Markdown table.

Clips: the hand-held apple video, the CholecSeg8k laparoscopic frames (the
``*_endo.png`` frames only), the Sintel frames and the SurgT stereo sample's
left view; with ``--extra`` also any video or image folder given; with
``--corpus DIR`` also the real public clips that ``tools/corpus/fetch_corpus.py DIR``
wrote (read from ``DIR/corpus.json``; each row names the clip's split, ``tune`` or
``report``, and the mean ratios are given per split too). Each clip is
scored as ``amfst roundtrip`` scores it: a grid (``--grid`` px, the field of
view of frame 0), forward through the clip, back through the reversed clip,
the share of all grid points returned within 2/4/8 px, next to OpenCV's
lk_track recipe computed in the same run. Under the table: the mean ratio to the
recipe, and the points returned within 4 px pooled over all clips (steadier than the
mean of the clips' shares, which a single point of a small clip moves).

Usage::

    python tools/roundtrip_corpus.py [--trackers chain mfst4 mfst7 amfst4 amfst7] [--grid 32] [--max-frames 60]
        [--corpus /tmp/amfst_corpus] [--corpus-split tune|report|all]
        [--set KEY=VALUE ...] [--lk KEY=VALUE ...] [--sparse KEY=VALUE ...] [--json out.json] [--clips apple cholec]

``--set`` sets a ``TrackerConfig`` field, ``--lk`` an ``LKConfig`` field, ``--sparse`` an ``OnnxSparseConfig``
field of the ``@onnx-sparse`` specs (values JSON or a bare word).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from amfst_cv.evaluation.roundtrip import REFERENCE_NAME, left_frames, run_round_trip, tracker_end_fn  # noqa: E402
from amfst_cv.io.points import grid_points  # noqa: E402
from amfst_cv.io.video import open_frames  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_core import parse_settings  # noqa: E402  (the KEY=VALUE parser shared by the tools)

DATA = REPO.parent / "shared" / "data"

#: name -> (path, open_frames keyword arguments)
REAL_CLIPS = {
    "apple": (DATA / "cotracker_apple_demo" / "apple.mp4", {}),
    "cholec": (DATA / "cholecseg8k_clip" / "frames", {"glob": "*_endo.png"}),
    "sintel": (DATA / "sintel_raft_demo_frames", {}),
    "surgt": (DATA / "surgt_stereo_sample" / "video.mp4", {"sbs": True}),
}


def pooled_returned(results: dict, tracker: str, threshold: str = "4") -> tuple[int, int]:
    """Points ``tracker`` returned within ``threshold`` px over all clips of ``results``, and all their points.

    ``results[clip][tracker]`` holds ``round_trip_scores``' ``points`` and ``returned_pct`` (shares of all
    points). Pooled counts weigh every point alike, where the mean of the clips' shares lets a clip of 7
    points move by 14 % with one point.
    """
    returned = points = 0
    for clip in results.values():
        if tracker in clip:
            n = clip[tracker]["points"]
            returned += int(round(clip[tracker]["returned_pct"][threshold] * n / 100.0))
            points += n
    return returned, points


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trackers", nargs="+", default=["chain", "mfst4", "mfst7", "amfst4", "amfst7"],
                   help="tracker specs; NAME@FLOW picks the flow backend (amfst4@onnx-sparse)")
    p.add_argument("--clips", nargs="+", default=list(REAL_CLIPS))
    p.add_argument("--extra", nargs="*", default=[], help="more videos / image folders (name=path)")
    p.add_argument("--corpus", default=None, help="folder written by tools/corpus/fetch_corpus.py (its corpus.json)")
    p.add_argument("--corpus-split", choices=["tune", "report", "all"], default="all",
                   help="which of the corpus clips to run")
    p.add_argument("--grid", type=int, default=32)
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--set", dest="config", action="append", default=[])
    p.add_argument("--lk", action="append", default=[])
    p.add_argument("--sparse", action="append", default=[], help="OnnxSparseConfig field for @onnx-sparse specs")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    clips = {name: REAL_CLIPS[name] for name in args.clips}
    for item in args.extra:
        name, _, path = item.partition("=")
        clips[name] = (Path(path), {})
    split_of = {}
    if args.corpus:
        corpus = Path(args.corpus)
        manifest = json.loads((corpus / "corpus.json").read_text())
        for clip in manifest["clips"]:
            if args.corpus_split != "all" and clip["split"] != args.corpus_split:
                continue
            clips[clip["name"]] = (corpus / clip.get("path", f"{clip['name']}/frames"), {})
            split_of[clip["name"]] = clip["split"]
    config, lk, sparse = parse_settings(args.config), parse_settings(args.lk), parse_settings(args.sparse)
    runners = {}
    for spec in args.trackers:  # "amfst4@onnx-sparse": the flow backend after the tracker
        name, _, flow = spec.partition("@")
        flow = flow or "lk"
        runners[spec] = tracker_end_fn(name, config=config or None, flow=flow,
                                       flow_config=(lk or None) if flow == "lk" else
                                       ((sparse or None) if flow == "onnx-sparse" else None))
    rows, results = [], {}
    for name, (path, kwargs) in clips.items():
        if not path.exists():
            print(f"skipping {name}: {path} not found", file=sys.stderr)
            continue
        frames = left_frames(open_frames(path, **kwargs), max_frames=args.max_frames)
        query = grid_points(frames[0], args.grid)
        t0 = time.perf_counter()
        res = run_round_trip(frames, query, runners)
        seconds = time.perf_counter() - t0
        results[name] = {k: {kk: vv for kk, vv in v.items() if kk != "return_error_px"} for k, v in res.items()}
        ref4 = res[REFERENCE_NAME]["returned_pct"]["4"]
        for tracker, r in res.items():
            ratio = r["returned_pct"]["4"] / ref4 if ref4 > 0 else float("nan")
            med = "-" if r["median_return_px"] is None else f"{r['median_return_px']:.2f}"
            label = f"{name} [{split_of[name]}]" if name in split_of else name
            rows.append(f"| {label} ({len(frames)} fr, {r['points']} pts) | {tracker} | {r['far_visible_pct']:.1f} | "
                        f"{r['returned_pct']['2']:.1f} | {r['returned_pct']['4']:.1f} | {r['returned_pct']['8']:.1f} | "
                        f"{med} | {ratio:.2f} |")
        print(f"{name}: {seconds:.1f} s", file=sys.stderr)
    print("| clip | tracker | far visible % | ret ≤2 % | ret ≤4 % | ret ≤8 % | median px | ≤4 / ref |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    means = {}
    for tracker in list(runners) + [REFERENCE_NAME]:
        ratios = [results[c][tracker]["returned_pct"]["4"] / results[c][REFERENCE_NAME]["returned_pct"]["4"]
                  for c in results if results[c][REFERENCE_NAME]["returned_pct"]["4"] > 0]
        means[tracker] = float(np.mean(ratios)) if ratios else float("nan")
    print("\nmean ratio (≤4 px returned / reference): " + ", ".join(f"{k} {v:.2f}" for k, v in means.items()))
    pooled = {t: pooled_returned(results, t) for t in list(runners) + [REFERENCE_NAME]}
    print("returned ≤4 px, pooled over the points of all clips: "
          + ", ".join(f"{k} {100.0 * r / max(n, 1):.2f} % ({r} of {n})" for k, (r, n) in pooled.items()))
    split_means = {}
    for split in ("tune", "report"):
        names = [c for c in results if split_of.get(c) == split and results[c][REFERENCE_NAME]["returned_pct"]["4"] > 0]
        if not names:
            continue
        split_means[split] = {t: float(np.mean([results[c][t]["returned_pct"]["4"] / results[c][REFERENCE_NAME]
                                                ["returned_pct"]["4"] for c in names]))
                              for t in list(runners) + [REFERENCE_NAME]}
        print(f"mean ratio, corpus {split} clips ({len(names)}): "
              + ", ".join(f"{k} {v:.2f}" for k, v in split_means[split].items()))
    if args.json:
        Path(args.json).write_text(json.dumps({"clips": results, "mean_ratio": means, "split": split_of,
                                                "mean_ratio_by_split": split_means,
                                                "pooled_returned_4": {t: {"returned": r, "points": n}
                                                                      for t, (r, n) in pooled.items()}}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
