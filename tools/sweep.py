#!/usr/bin/env python3
"""Robustness sweeps (SPEC 7.3): one condition at a time from none to extreme, instruments always present.

Each condition is one ``SynthConfig`` field (or the frames dropped between
tracked frames) stepped over a severity range on top of a base clip that has
two instrument passes; every severity is rendered with several seeds and
tracked by every tracker on the same frames and masks-free (forward-backward
alone detects occlusion, as on footage without a segmenter). Per point the end
δ_avg and the false-hidden share (truth visible, tracker says hidden, all
frames after the query) come from :mod:`amfst_cv.evaluation.track_metrics`.

Writes ``sweep.json`` (every run) and ``sweep.png`` (δ_avg and false-hidden
against severity, one column per condition, the mean over seeds) to ``--out``,
and prints a table of the mean δ_avg and where each tracker's largest drop
between consecutive severities is.

Usage::

    python tools/sweep.py --out /tmp/sweep [--conditions zoom roll ...] [--seeds 3]
        [--trackers chain mfst4 mfst7 amfst4 amfst7] [--set KEY=VALUE ...] [--frames 80]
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

from amfst_cv import pipeline  # noqa: E402
from amfst_cv.evaluation.track_metrics import track_metrics  # noqa: E402
from amfst_cv.synth import SynthConfig, SyntheticClip  # noqa: E402
from amfst_cv.tracking import tracker_from_spec  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_core import parse_settings  # noqa: E402

#: condition -> (SynthConfig field or "drop", severities from none to extreme, unit)
CONDITIONS: dict[str, tuple[str, tuple, str]] = {
    "zoom": ("zoom_max", (1.0, 1.15, 1.3, 1.45, 1.6, 1.7), "x"),
    "roll": ("roll_max_deg", (0.0, 6.0, 12.0, 18.0, 25.0, 30.0), "deg"),
    "dwell": ("rest_duration_frac", (0.0, 0.1, 0.2, 0.3, 0.4, 0.5), "clip share (0.5 of 80 = 40 frames)"),
    "smoke": ("smoke_alpha_max", (0.0, 0.15, 0.3, 0.45, 0.6, 0.7), "alpha"),
    "jolt": ("shake_amp_frac", (0.0, 0.01, 0.02, 0.03, 0.04, 0.047), "image share (0.047 of 640 = 30 px)"),
    "specular": ("n_light_speculars", (0, 2, 4, 6, 8, 10), "spots"),
    "exposure": ("gain_change", (0.0, 0.2, 0.4, 0.6, 0.8, 0.9), "gain change (smooth, not a jump)"),
    "push": ("push_amp_over_sigma", (0.0, 0.2, 0.4, 0.6, 0.8, 1.0), "push amplitude / its radius"),
    "drop": ("drop", (0, 1, 2, 3), "frames dropped between tracked frames"),
}

#: fields the jolt needs to exist at all (one shake; its size is the severity)
JOLT_BASE = {"n_shakes": 1, "shake_duration_frames": 8.0, "motion_blur_exposure_frames": 0.5}


def base_config(seed: int, n_frames: int) -> dict:
    """The base clip: 320x256, two instrument passes, mild camera motion, no other hard condition."""
    return {"seed": seed, "n_frames": n_frames, "width_px": 320, "height_px": 256, "n_points": 256,
            "zoom_max": 1.1, "roll_max_deg": 3.0, "n_passes": 2}


def _clip_config(condition: str, severity, seed: int, n_frames: int) -> SynthConfig:
    """The validated clip configuration of one sweep point."""
    field = CONDITIONS[condition][0]
    values = base_config(seed, n_frames * (1 + (severity if field == "drop" else 0)))
    if field == "shake_amp_frac" and severity > 0:
        values.update(JOLT_BASE)
    if field != "drop":
        values[field] = severity
    values["zoom_end"] = min(1.08, values["zoom_max"])  # the zoom's end value may not pass its peak
    return SynthConfig.from_dict(values)


def make_clip(condition: str, severity, seed: int, n_frames: int):
    """Frames, truth tracks (T, N, 2), truth occlusion (T, N) and the query (N, 2) of one sweep point."""
    field = CONDITIONS[condition][0]
    clip = SyntheticClip(_clip_config(condition, severity, seed, n_frames))
    step = 1 + (severity if field == "drop" else 0)
    keep = np.arange(0, clip.n_frames, step)
    frames = [clip.frame(int(t)) for t in keep]
    return frames, clip.tracks_xy[keep], clip.occluded[keep], clip.query_xy


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=list(CONDITIONS))
    p.add_argument("--seeds", type=int, default=3, help="seeds 1000, 1001, ... (never the tuning seeds 0..99)")
    p.add_argument("--trackers", nargs="+", default=["chain", "mfst4", "mfst7", "amfst4", "amfst7"])
    p.add_argument("--set", dest="config", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--frames", type=int, default=80, help="tracked frames per clip")
    p.add_argument("--include", nargs="*", type=Path, default=[],
                   help="earlier sweep.json files whose runs join the table and the plot")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    config = parse_settings(args.config)
    for condition in args.conditions:  # every severity must make a valid clip before hours are spent
        for severity in CONDITIONS[condition][1]:
            _clip_config(condition, severity, 0, args.frames)
    runs = []
    t0 = time.perf_counter()
    for condition in args.conditions:
        for severity in CONDITIONS[condition][1]:
            for s in range(args.seeds):
                frames, gt_xy, gt_occ, query = make_clip(condition, severity, 1000 + s, args.frames)
                for spec in args.trackers:
                    tracker = tracker_from_spec(spec, config=config)
                    steps = [r.step for r in pipeline.run(frames, query, tracker)]
                    tracker.close()
                    pos = np.stack([st.positions_xy for st in steps])
                    vis = np.stack([st.visible for st in steps])
                    m = track_metrics(pos, vis, gt_xy, gt_occ, frames[0].shape[:2])
                    runs.append({"condition": condition, "severity": severity, "seed": 1000 + s, "tracker": spec,
                                 "d_avg": m.end_delta_avg, "false_hidden_pct": m.false_hidden_pct,
                                 "occ_mee_px": m.occluded_end_mee_px})
            _save(args.out / "sweep.partial.json", config, args, runs)  # a stopped sweep keeps what it measured
            print(f"{condition} {severity}: " + "  ".join(
                f"{spec} {np.mean([r['d_avg'] for r in runs if r['condition'] == condition and r['severity'] == severity and r['tracker'] == spec]):5.1f}"
                for spec in args.trackers) + f"   ({time.perf_counter() - t0:.0f} s)", flush=True)
    conditions = list(args.conditions)
    for earlier in args.include:
        doc = json.loads(earlier.read_text())
        kept = [c for c in doc["conditions"] if c not in conditions]
        runs += [r for r in doc["runs"] if r["condition"] in kept]
        conditions = kept + conditions
    args.conditions = [c for c in CONDITIONS if c in conditions]
    _save(args.out / "sweep.json", config, args, runs)
    (args.out / "sweep.partial.json").unlink(missing_ok=True)  # complete: the partial copy is the same runs
    _plot(runs, args.conditions, args.trackers, args.out / "sweep.png")
    print_table(runs, args.conditions, args.trackers)
    return 0


def print_table(runs: list, conditions, trackers, table: dict = CONDITIONS) -> None:
    """Print the markdown table: per condition and tracker the mean δ_avg per severity and the worst step.

    ``table`` maps a condition to ``(field, severities, unit)`` (this tool's
    :data:`CONDITIONS` unless another sweep passes its own).
    """
    print("\n| condition | tracker | mean d_avg per severity | worst step |")
    print("|---|---|---|---|")
    for condition in conditions:
        sev = table[condition][1]
        for spec in trackers:
            means = [np.mean([r["d_avg"] for r in runs if r["condition"] == condition and r["severity"] == v
                              and r["tracker"] == spec]) for v in sev]
            drops = np.diff(means)
            worst = int(np.argmin(drops)) if len(drops) else 0
            print(f"| {condition} | {spec} | {' / '.join(f'{m:.1f}' for m in means)} | "
                  f"{drops[worst]:+.1f} at {sev[worst]} -> {sev[worst + 1]} |")


def _save(path: Path, config: dict, args, runs: list) -> None:
    path.write_text(json.dumps({"config": config, "frames": args.frames, "seeds": args.seeds,
                                "conditions": {c: CONDITIONS[c] for c in args.conditions}, "runs": runs}, indent=1))


def _plot(runs, conditions, trackers, path: Path, table: dict = CONDITIONS) -> None:
    """δ_avg (top) and false-hidden % (bottom) against severity, one column per condition, mean over seeds.

    ``table`` maps a condition to ``(field, severities, unit)``; the field labels the x axis.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(conditions), figsize=(3.0 * len(conditions), 5.2), squeeze=False)
    for j, condition in enumerate(conditions):
        sev = table[condition][1]
        for spec in trackers:
            for i, key in enumerate(("d_avg", "false_hidden_pct")):
                y = [np.mean([r[key] for r in runs if r["condition"] == condition and r["severity"] == v
                              and r["tracker"] == spec]) for v in sev]
                axes[i, j].plot(sev, y, marker="o", ms=3, label=spec)
        axes[0, j].set_title(condition)
        axes[1, j].set_xlabel(table[condition][0])
        axes[0, j].set_ylim(0, 100)
        axes[0, j].grid(alpha=0.3)
        axes[1, j].grid(alpha=0.3)
    axes[0, 0].set_ylabel("end δ_avg")
    axes[1, 0].set_ylabel("false-hidden %")
    axes[0, -1].legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
