"""``amfst bench``: latency and memory table of the trackers on synthetic clips (SPEC 9).

Prints a Markdown table (one row per image size, point count and tracker) and
writes the rows, the settings and the machine description as JSON (``--json FILE``, one file written
atomically; bench reads no input files. FILE is refused, exit 2, when it lies in a folder a running
amfst holds or is an output an amfst run recorded in a folder above it, which a later run there
would remove: :func:`amfst_cv.io.run_folder.check_file_outside_runs`). What each
column measures is in :mod:`amfst_cv.bench`. Timings depend on the machine and
its load (the JSON records the load average before and after each clip's
passes); compare rows from one run, where the trackers are interleaved.

Examples
--------
    amfst bench --points 1024 --sizes 640x512 --trackers chain,amfst4 --frames 60
    amfst bench --set workers=2 --lk window_px=15 --json bench.json   # JSON only when asked
"""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from ..config import parse_key_values
from ..errors import InputError

DEFAULT_TRACKERS = "chain,chain+fb,mfst4,mfst7,amfst3,amfst4,amfst5,amfst6,amfst7"
DEFAULT_POINTS = "256,1024,4096"
DEFAULT_SIZES = "640x512,1280x1024"


def add_parser(subparsers, common) -> None:
    p = subparsers.add_parser(
        "bench", parents=[common], help="latency and memory table of the trackers on synthetic clips",
        description="Time the trackers (per-frame median/P95/P99, flow-call time, manager overhead, frames of "
                    "features held) and trace their peak memory on synthetic clips; print a table, write JSON.")
    p.add_argument("--trackers", default=DEFAULT_TRACKERS, help=f"comma-separated (default: {DEFAULT_TRACKERS})")
    p.add_argument("--points", default=DEFAULT_POINTS, help=f"comma-separated point counts (default: {DEFAULT_POINTS})")
    p.add_argument("--sizes", default=DEFAULT_SIZES, help=f"comma-separated WxH (default: {DEFAULT_SIZES})")
    p.add_argument("--frames", type=int, default=60, help="frames per clip (default: %(default)s)")
    p.add_argument("--skip", type=int, default=15, help="leading frames not timed (default: %(default)s, STIR)")
    p.add_argument("--repeats", type=int, default=1, help="interleaved timed passes per tracker (default: %(default)s)")
    p.add_argument("--interleave", choices=("pass", "frame"), default="pass",
                   help="'pass': each tracker's whole pass in turn; 'frame': all step through the clip together, "
                        "a frame each in turn, so a passing load hits all alike (default: %(default)s)")
    p.add_argument("--seed", type=int, default=100, help="synthetic clip seed (default: %(default)s)")
    p.add_argument("--no-memory", action="store_true", help="skip the tracemalloc pass")
    p.add_argument("--cv-threads", type=int, default=None, help="cv.setNumThreads before running (default: OpenCV's)")
    p.add_argument("--set", dest="tracker_set", action="append", default=[], metavar="KEY=VALUE",
                   help="TrackerConfig field (JSON value), e.g. --set workers=2 (repeatable)")
    p.add_argument("--lk", dest="lk_set", action="append", default=[], metavar="KEY=VALUE",
                   help="LKConfig field (JSON value), e.g. --lk window_px=15 (repeatable)")
    p.add_argument("--variant", dest="variants", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                   help="a named setting compared in the same run, interleaved with the others (repeatable); keys: "
                        "TrackerConfig fields, lk.FIELD, cv_threads; e.g. --variant seq:workers=1 "
                        "--variant par:workers=2,cv_threads=1")
    p.add_argument("--json", type=Path, default=None,
                   help="also write the table as JSON to this file (default: none; nothing lands in the "
                        "current folder unasked)")
    p.set_defaults(run=run)


def _parse_points(text: str) -> list[int]:
    out = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        if not item.isdigit() or int(item) < 1:
            raise InputError(f"--points: {item!r} is not a positive integer")
        out.append(int(item))
    if not out:
        raise InputError("--points: no point count given")
    return out


def run(args: argparse.Namespace) -> int:
    import cv2 as cv

    from ..bench import BenchConfig, environment, format_table, parse_sizes, parse_variant, run_bench
    from ..io.atomic import atomic_write_text
    from ..io.run_folder import check_file_outside_runs
    from .common import check_output_file, progress

    trackers = [s.strip() for s in args.trackers.split(",") if s.strip()]
    if not trackers:
        raise InputError("--trackers: no tracker given")
    points = _parse_points(args.points)
    sizes = parse_sizes(args.sizes)
    try:
        config = BenchConfig(n_frames=args.frames, seed=args.seed, skip_frames=args.skip, repeats=args.repeats,
                             memory_pass=not args.no_memory, interleave=args.interleave)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    if args.json is not None:
        check_output_file(args.json, "--json")
        check_file_outside_runs(args.json, "--json")  # not in a folder a running amfst holds, nor a run's output
    if args.cv_threads is not None:
        if args.cv_threads < 0:
            raise InputError(f"--cv-threads must be >= 0, got {args.cv_threads}")
        cv.setNumThreads(args.cv_threads)
    variants = [parse_variant(v) for v in args.variants]
    tracker_set = parse_key_values(args.tracker_set, what="--set")
    lk_set = parse_key_values(args.lk_set, what="--lk")
    passes = config.repeats + (1 if config.memory_pass else 0)
    total = len(sizes) * len(points) * len(trackers) * max(1, len(variants)) * passes * (config.n_frames - 1)
    bar = progress(None, total=total, desc="bench", quiet=args.quiet)
    try:
        rows = run_bench(trackers, points, sizes, config=config, tracker_config=tracker_set, flow_config=lk_set,
                         variants=variants, on_frames=bar.update)
    finally:
        bar.close()
    env = environment()
    record = {"settings": {"trackers": trackers, "points": points, "sizes": [f"{w}x{h}" for w, h in sizes],
                           "bench": config.to_dict(), "tracker_config": tracker_set, "lk_config": lk_set,
                           "variants": [dataclasses.asdict(v) for v in variants]},
              "environment": env, "rows": rows}
    if args.json is not None:
        check_file_outside_runs(args.json, "--json")  # again: a run may have taken the folder during the bench
        atomic_write_text(args.json, json.dumps(record, indent=2, allow_nan=False) + "\n")
    print(f"# amfst bench: {config.n_frames} frames per clip (first {config.skip_frames} tracked frames not "
          f"timed), {config.repeats} timed pass(es), seed {config.seed}; {env['cpu_count']} CPUs, OpenCV "
          f"threads {env['opencv_threads']}, load {env['loadavg']}")
    print(format_table(rows))
    if args.json is not None:
        print(f"# wrote {args.json}")
    return 0
