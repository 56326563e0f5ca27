#!/usr/bin/env python3
"""Core tracker benchmark on synthetic clips with dense ground truth.

Renders ``--clips`` synthetic clips (``amfst_cv.synth``: zoom, roll, pan,
breathing, pushes, moving light, two instrument passes, noise) and runs each
tracker on each, printing one row per tracker:

* accuracy at the last frame: MEE (px), delta_avg (%), and for points occluded
  at least once: MEE, delta_avg and <delta^64 (%); TAP-Vid AJ (%);
* latency per frame (median and P95 in ms, first 15 frames skipped), its
  ratio to the first tracker's median, and the share spent inside the flow
  backend; frames of features held at the end.

Frames of a clip are rendered once and reused by every tracker (so the render
time is not in the latency). Metrics are pooled over clips by averaging the
per-clip values; latency percentiles are over all frames of all clips.

Examples
--------
    python tools/bench_core.py                      # 3 clips, 150 frames, 1024 points, 640x512
    python tools/bench_core.py --clips 1 --frames 60 --trackers chain,amfst4
    python tools/bench_core.py --set tau_px=3 --trackers amfst4 --json out.json
    python tools/bench_core.py --preset hard --clips 1 --trackers amfst4,amfst4@onnx-sparse --repeats 3
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from amfst_cv.config import parse_key_values  # noqa: E402
from amfst_cv.errors import InputError  # noqa: E402
from amfst_cv.evaluation.track_metrics import track_metrics  # noqa: E402
from amfst_cv.pipeline import run as run_pipeline  # noqa: E402
from amfst_cv.synth import SynthConfig, SyntheticClip  # noqa: E402
from amfst_cv.tracking import TrackerConfig, tracker_from_spec  # noqa: E402

DEFAULT_TRACKERS = "chain,chain+fb,mfst4,mfst7,amfst3,amfst4,amfst5,amfst6,amfst7"
SKIP_FRAMES = 15  # STIR's latency convention


def parse_settings(items: list[str], what: str = "--set") -> dict:
    """KEY=VALUE settings by the package's one parser; a malformed one ends the tool with its message."""
    try:
        return parse_key_values(items, what=what)
    except InputError as exc:
        raise SystemExit(str(exc)) from None


def render_clip(seed: int, *, frames: int, points: int, width: int, height: int, masks: bool = False,
                preset: str = "default") -> dict:
    """Render one benchmark clip (frames held in memory so every tracker sees the same pixels)."""
    cfg = SynthConfig.preset(preset, seed=seed, n_frames=frames, width_px=width, height_px=height,
                             n_points=points)
    clip = SyntheticClip(cfg)
    return {"frames": list(clip.frames()), "masks": [clip.mask(t) for t in range(cfg.n_frames)] if masks else None,
            "query_xy": clip.query_xy, "tracks_xy": clip.tracks_xy, "occluded": clip.occluded,
            "size_hw": (cfg.height_px, cfg.width_px)}


def run_tracker(spec: str, clip: dict, config: TrackerConfig, flow_config, sparse_config=None):
    """Track one clip; returns (metrics, wall s, CPU s, flow s per frame after SKIP_FRAMES, frames held)."""
    name, _, flow = spec.partition("@")  # "amfst4@onnx-sparse": the flow backend after the tracker
    flow = flow or "lk"
    tracker = tracker_from_spec(name, config=config, flow=flow, flow_config=flow_config if flow == "lk" else
                                (sparse_config if flow == "onnx-sparse" else None))
    masks = clip["masks"]
    positions, visible, seconds, cpu_seconds, flow_seconds = [], [], [], [], []
    try:
        for result in run_pipeline(clip["frames"], clip["query_xy"], tracker, masks=masks):
            step = result.step
            positions.append(step.positions_xy)
            visible.append(step.visible)
            if result.index > 0:  # the init frame has no tracking to time
                seconds.append(result.tracker_s)
                cpu_seconds.append(result.tracker_cpu_s)
                flow_seconds.append(result.flow_s)
    finally:
        tracker.close()
    metrics = track_metrics(np.stack(positions), np.stack(visible), clip["tracks_xy"], clip["occluded"],
                            clip["size_hw"])
    return (metrics, np.array(seconds[SKIP_FRAMES:]), np.array(cpu_seconds[SKIP_FRAMES:]),
            np.array(flow_seconds[SKIP_FRAMES:]), len(step.memory_frames))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--clips", type=int, default=3, help="number of synthetic clips (seeds)")
    parser.add_argument("--seed0", type=int, default=100, help="first seed (tuning used seeds 0..9; keep them apart)")
    parser.add_argument("--frames", type=int, default=None, help="frames per clip (default: the preset's)")
    parser.add_argument("--preset", choices=("default", "hard"), default="default",
                        help="synthetic preset: default (the easy family) or hard (SynthConfig.hard)")
    parser.add_argument("--points", type=int, default=1024)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=512)
    parser.add_argument("--trackers", default=DEFAULT_TRACKERS,
                        help="comma-separated specs; NAME@FLOW picks the flow backend (amfst4@onnx-sparse)")
    parser.add_argument("--masks", action="store_true", help="give the trackers the true instrument masks")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="TrackerConfig field override (JSON value), e.g. tau_px=3 or anchor=false")
    parser.add_argument("--lk", action="append", default=[], metavar="KEY=VALUE", help="LKConfig override")
    parser.add_argument("--sparse", action="append", default=[], metavar="KEY=VALUE",
                        help="OnnxSparseConfig override for the @onnx-sparse specs, e.g. refine=lk")
    parser.add_argument("--repeats", type=int, default=1,
                        help="run every tracker this many times on each clip, alternating, and pool the latencies "
                             "(accuracy from the first run: the trackers are deterministic); on a machine whose "
                             "speed drifts, alternation keeps the time ratios fair")
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")

    if args.frames is None:
        args.frames = 300 if args.preset == "hard" else 150
    config = TrackerConfig.from_dict(parse_settings(args.set))
    flow_config = parse_settings(args.lk) or None
    specs = [s.strip() for s in args.trackers.split(",") if s.strip()]
    per_tracker = {s: {"metrics": [], "seconds": [], "flow": [], "held": 0} for s in specs}
    for c in range(args.clips):
        clip = render_clip(args.seed0 + c, frames=args.frames, points=args.points, width=args.width,
                           height=args.height, masks=args.masks, preset=args.preset)
        for repeat in range(args.repeats):
            for spec in specs:
                m, sec, _cpu, fl, held = run_tracker(spec, clip, config, flow_config,
                                                     parse_settings(args.sparse) or None)
                rec = per_tracker[spec]
                if repeat == 0:
                    rec["metrics"].append(m)
                rec["seconds"].append(sec)
                rec["flow"].append(fl)
                rec["held"] = held
        del clip

    rows = []
    for spec, rec in per_tracker.items():
        ms = rec["metrics"]
        sec = np.concatenate(rec["seconds"])
        fl = np.concatenate(rec["flow"])
        rows.append({
            "tracker": spec,
            "mee_px": float(np.mean([m.end_mee_px for m in ms])),
            "delta_avg": float(np.mean([m.end_delta_avg for m in ms])),
            "occ_mee_px": float(np.nanmean([m.occluded_end_mee_px for m in ms])),
            "occ_delta_avg": float(np.nanmean([m.occluded_end_delta_avg for m in ms])),
            "occ_within_64": float(np.nanmean([m.occluded_within_64 for m in ms])),
            "aj": float(np.mean([m.average_jaccard for m in ms])),
            "occ_acc": float(np.mean([m.occlusion_accuracy for m in ms])),
            "false_hidden_pct": float(np.mean([m.false_hidden_pct for m in ms])),
            "n_once_occluded": int(np.sum([m.n_once_occluded for m in ms])),
            "median_ms": float(np.median(sec) * 1e3),
            "p95_ms": float(np.percentile(sec, 95) * 1e3),
            "flow_share": float(np.sum(fl) / np.sum(sec)),
            "frames_held": rec["held"],
        })
    for r in rows:
        r["time_ratio"] = r["median_ms"] / rows[0]["median_ms"]

    print(f"# preset {args.preset}, {args.clips} clip(s) x {args.frames} frames x {args.repeats} run(s), {args.points} points, {args.width}x{args.height}, "
          f"seeds {args.seed0}..{args.seed0 + args.clips - 1}, masks={'truth' if args.masks else 'none'}, "
          f"config={config.to_dict()}")
    header = ("tracker", "MEE px", "d_avg", "occ MEE", "occ d_avg", "occ <d64", "AJ", "occ acc", "false hid %",
              "med ms",
              "P95 ms", f"x {specs[0]}", "flow %", "held")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for r in rows:
        print(f"| {r['tracker']} | {r['mee_px']:.2f} | {r['delta_avg']:.1f} | {r['occ_mee_px']:.2f} | "
              f"{r['occ_delta_avg']:.1f} | {r['occ_within_64']:.1f} | {r['aj']:.1f} | {r['occ_acc']:.1f} | "
              f"{r['false_hidden_pct']:.1f} | "
              f"{r['median_ms']:.1f} | {r['p95_ms']:.1f} | {r['time_ratio']:.2f} | {100 * r['flow_share']:.0f} | "
              f"{r['frames_held']} |")
    if args.json:
        args.json.write_text(json.dumps({"args": vars(args) | {"json": str(args.json)}, "rows": rows}, indent=2,
                                        default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
