#!/usr/bin/env python3
"""Tune the tracker's ``tau_px``, LK window/levels/stopping criteria and motion prior on *tuning* seeds.

The synthetic benchmark (``tools/bench_core.py``) evaluates on seeds 100, 101, ...;
tuning uses seeds 0..9 only (``--seed0 0``), so the reported evaluation numbers
are not fitted to the clips they are measured on.

Each candidate setting runs the chosen tracker (default A-MFST4) on the same
rendered clips; per candidate the script prints the end-of-clip accuracy (MEE,
delta_avg; once-occluded MEE, delta_avg and <delta^64; occlusion accuracy) and
the cost: median wall ms and median *process CPU* ms per frame (first 15 frames
skipped). CPU time is the figure to compare on a shared machine: it counts the
work done, not the wait for a core.

Stages (``--stage``)
    ``lk``      a designed set of LK settings (window, pyramid levels, iterations,
                epsilon) around the default, from the default down to cheap ones;
    ``tau``     ``tau_px`` in 1, 1.5, 2, 3, 4 (with the ``--lk`` base);
    ``guess``   initial guesses / motion prior: ``none``, ``latest``,
                ``neighbours``, Kalman prior (several noise settings);
    ``grid``    a one-dimensional sweep given by ``--grid KEY=V1,V2,...``
                (a TrackerConfig field, or ``lk.FIELD`` for LKConfig);
    ``file``    candidates from ``--candidates FILE.json``: a list of
                ``[name, {TrackerConfig fields}, {LKConfig fields}]``.

Choice rule (printed): among candidates whose tuning-seed end delta_avg is
within ``--tol-delta`` points of the best and once-occluded MEE within
``--tol-mee`` px of the best, the one with the lowest CPU ms per frame (for the
``lk`` stage); for the other stages the best accuracy (highest delta_avg, then
lowest once-occluded MEE).

Examples
--------
    python tools/tune_tracker.py --stage lk --clips 2 --points 512
    python tools/tune_tracker.py --stage tau --lk window_px=15 --lk max_iterations=10
    python tools/tune_tracker.py --stage guess --json tune_guess.json
    python tools/tune_tracker.py --stage grid --grid lk.levels=1,2,3
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from amfst_cv.flow.lk import LKConfig  # noqa: E402
from amfst_cv.tracking import TrackerConfig  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_core import parse_settings, render_clip, run_tracker  # noqa: E402  (shared with the core benchmark)


#: (name, LKConfig overrides): the default, fewer iterations, smaller windows, fewer levels.
LK_CANDIDATES = [
    ("w21 L3 it30 e.01", {}),
    ("w21 L3 it15 e.03", {"max_iterations": 15, "epsilon_px": 0.03}),
    ("w21 L3 it10 e.03", {"max_iterations": 10, "epsilon_px": 0.03}),
    ("w15 L3 it30 e.01", {"window_px": 15}),
    ("w15 L3 it10 e.03", {"window_px": 15, "max_iterations": 10, "epsilon_px": 0.03}),
    ("w15 L2 it10 e.03", {"window_px": 15, "levels": 2, "max_iterations": 10, "epsilon_px": 0.03}),
    ("w11 L3 it10 e.03", {"window_px": 11, "max_iterations": 10, "epsilon_px": 0.03}),
    ("w21 L2 it10 e.03", {"window_px": 21, "levels": 2, "max_iterations": 10, "epsilon_px": 0.03}),
    ("w15 L1 it10 e.03", {"window_px": 15, "levels": 1, "max_iterations": 10, "epsilon_px": 0.03}),
]
TAU_VALUES = (1.0, 1.5, 2.0, 3.0, 4.0)


def guess_candidates() -> list[tuple[str, dict]]:
    out = [("none", {"initial_guess": "none"}), ("latest", {"initial_guess": "latest"}),
           ("neighbours", {"initial_guess": "neighbours"})]
    if "prior" in TrackerConfig.field_names():
        for q, decay in ((0.01, 1.0), (0.05, 1.0), (0.25, 1.0), (0.05, 0.9)):
            out.append((f"kalman q={q} d={decay}", {"initial_guess": "latest", "prior": "kalman",
                                                    "prior_process_var_px2": q, "prior_velocity_decay": decay}))
    return out


def candidates_for(args) -> list[tuple[str, dict, dict]]:
    """(name, TrackerConfig overrides, LKConfig overrides) per candidate."""
    if args.stage == "lk":
        return [(name, {}, lk) for name, lk in LK_CANDIDATES]
    if args.stage == "tau":
        return [(f"tau_px={tau}", {"tau_px": tau}, {}) for tau in TAU_VALUES]
    if args.stage == "guess":
        return [(name, cfg, {}) for name, cfg in guess_candidates()]
    if args.stage == "file":
        if not args.candidates:
            raise SystemExit("--stage file needs --candidates FILE.json")
        return [(str(name), dict(cfg), dict(lk)) for name, cfg, lk in json.loads(args.candidates.read_text())]
    if not args.grid:
        raise SystemExit("--stage grid needs --grid KEY=V1,V2,...")
    key, _, values = args.grid.partition("=")
    out = []
    for raw in values.split(","):
        value = parse_settings([f"{key}={raw}"])[key]  # JSON or a bare word, as for --set
        if key.startswith("lk."):
            out.append((f"{key}={raw}", {}, {key[3:]: value}))
        else:
            out.append((f"{key}={raw}", {key: value}, {}))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--stage", choices=("lk", "tau", "guess", "grid", "file"), default="lk")
    parser.add_argument("--grid", help="KEY=V1,V2,... for --stage grid (lk.FIELD for LKConfig fields)")
    parser.add_argument("--candidates", type=Path, help="--stage file: JSON list of [name, config, lk]")
    parser.add_argument("--tracker", default="amfst4")
    parser.add_argument("--clips", type=int, default=2, help="number of tuning clips (seeds seed0..)")
    parser.add_argument("--seed0", type=int, default=0, help="first tuning seed (keep within 0..9)")
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--points", type=int, default=512)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=512)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="TrackerConfig base override")
    parser.add_argument("--lk", action="append", default=[], metavar="KEY=VALUE", help="LKConfig base override")
    parser.add_argument("--tol-delta", type=float, default=0.5, help="lk stage: delta_avg tolerance, points")
    parser.add_argument("--tol-mee", type=float, default=0.5, help="lk stage: once-occluded MEE tolerance, px")
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = parser.parse_args(argv)
    if args.seed0 + args.clips - 1 >= 100:
        raise SystemExit("tuning seeds must stay below the evaluation seeds (100..)")

    base_cfg = parse_settings(args.set)
    base_lk = parse_settings(args.lk)
    cands = candidates_for(args)
    clips = [render_clip(args.seed0 + c, frames=args.frames, points=args.points, width=args.width, height=args.height)
             for c in range(args.clips)]
    rows = []
    for name, cfg_over, lk_over in cands:
        config = TrackerConfig.from_dict({**base_cfg, **cfg_over})
        lk = LKConfig.from_dict({**base_lk, **lk_over})
        ms, wall, cpu = [], [], []
        for clip in clips:
            m, w, c, _flow, _held = run_tracker(args.tracker, clip, config, lk)
            ms.append(m)
            wall.extend(w)
            cpu.extend(c)
        row = {"candidate": name, "tracker_config": cfg_over, "lk_config": lk_over,
               "mee_px": float(np.mean([m.end_mee_px for m in ms])),
               "delta_avg": float(np.mean([m.end_delta_avg for m in ms])),
               "occ_mee_px": float(np.nanmean([m.occluded_end_mee_px for m in ms])),
               "occ_delta_avg": float(np.nanmean([m.occluded_end_delta_avg for m in ms])),
               "occ_within_64": float(np.nanmean([m.occluded_within_64 for m in ms])),
               "occ_acc": float(np.mean([m.occlusion_accuracy for m in ms])),
               "median_ms": float(np.median(wall) * 1e3), "cpu_ms": float(np.median(cpu) * 1e3)}
        rows.append(row)
        print(f"done {name}: d_avg {row['delta_avg']:.1f} occ MEE {row['occ_mee_px']:.2f} cpu {row['cpu_ms']:.1f} ms",
              file=sys.stderr, flush=True)

    print(f"# {args.tracker}, stage {args.stage}, tuning seeds {args.seed0}..{args.seed0 + args.clips - 1}, "
          f"{args.frames} frames, {args.points} points, {args.width}x{args.height}; base --set {base_cfg} --lk {base_lk}")
    header = ("candidate", "MEE px", "d_avg", "occ MEE", "occ d_avg", "occ <d64", "occ acc", "med ms", "cpu ms")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for r in rows:
        print(f"| {r['candidate']} | {r['mee_px']:.2f} | {r['delta_avg']:.1f} | {r['occ_mee_px']:.2f} | "
              f"{r['occ_delta_avg']:.1f} | {r['occ_within_64']:.1f} | {r['occ_acc']:.1f} | {r['median_ms']:.1f} | "
              f"{r['cpu_ms']:.1f} |")
    best_delta = max(r["delta_avg"] for r in rows)
    best_mee = min(r["occ_mee_px"] for r in rows)
    if args.stage in ("lk", "file"):
        ok = [r for r in rows if r["delta_avg"] >= best_delta - args.tol_delta
              and r["occ_mee_px"] <= best_mee + args.tol_mee]
        chosen = min(ok, key=lambda r: r["cpu_ms"]) if ok else max(rows, key=lambda r: r["delta_avg"])
        rule = f"cheapest within {args.tol_delta} d_avg / {args.tol_mee} px occ MEE of the best"
    else:
        chosen = max(rows, key=lambda r: (round(r["delta_avg"], 1), -r["occ_mee_px"]))
        rule = "highest d_avg, then lowest occ MEE"
    print(f"# chosen ({rule}): {chosen['candidate']}  TrackerConfig {chosen['tracker_config']}  "
          f"LKConfig {chosen['lk_config']}")
    if args.json:
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows,
                                         "chosen": chosen["candidate"]}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
