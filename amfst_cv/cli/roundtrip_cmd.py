"""``amfst roundtrip INPUT --out DIR``: the ground-truth-free round-trip check (SPEC 7.4) on a user's footage.

Tracks a grid forward through the clip and, in a second run, the points still
visible at its last frame back through the reversed clip, for each tracker and
for OpenCV's lk_track recipe (the ``reference`` entry). Writes
``DIR/roundtrip.json`` (per tracker: ``points``, ``far_visible_pct``,
``returned_pct`` with keys ``"2"``, ``"4"``, ``"8"``, ``median_return_px``)
and ``DIR/roundtrip.png`` (the first frame, grid points coloured by the first
tracker's return error), ``DIR/report.html`` (the map and the table against the reference;
``--no-report`` skips it), and prints a table. The clip is held in memory
(it is played twice, once reversed): cap it with ``--max-frames``.
"""
from __future__ import annotations

import argparse
import json
import sys

from .. import __version__
from ..errors import InputError
from .common import RunFolder, check_out_dir

DEFAULT_TRACKERS = "amfst4"
DEFAULT_GRID_PX = 32


def add_parser(subparsers, common) -> None:
    p = subparsers.add_parser(
        "roundtrip", parents=[common], help="round-trip accuracy check without ground truth",
        description="Track a grid forward through INPUT and back through the reversed clip; report the share of "
                    "grid points that return within 2, 4 and 8 px, beside OpenCV's lk_track recipe.")
    p.add_argument("input", help="video file or image folder (mono; the left half with --sbs)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--tracker", dest="trackers", action="append", default=None, metavar="NAME",
                   help=f"tracker name, e.g. amfst4, mfst7, chain (repeatable; default: {DEFAULT_TRACKERS})")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--grid", type=int, default=None, help=f"grid spacing, pixels (default: {DEFAULT_GRID_PX})")
    group.add_argument("--points", default=None, help="query points file (CSV x,y or .npy (N,2)) instead of a grid")
    p.add_argument("--max-frames", type=int, default=None, help="use only the first N frames")
    p.add_argument("--sbs", action="store_true", help="INPUT is side-by-side stereo: use the left view")
    p.add_argument("--no-report", action="store_true", help="do not write report.html into --out")
    p.add_argument("--glob", default=None, help="image folders: file-name pattern of the frames (e.g. '*_endo.png')")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ..evaluation.roundtrip import REFERENCE_NAME, left_frames, plot_round_trip, run_round_trip, tracker_end_fn
    from ..io.points import grid_points, load_points
    from ..io.video import open_frames

    if not str(args.input).strip():
        raise InputError("INPUT is empty: give a video file or an image folder")
    if not str(args.out).strip():
        raise InputError("--out is empty: give an output folder")
    out = check_out_dir(args.out)
    if args.max_frames is not None and args.max_frames < 2:
        raise InputError(f"--max-frames must be >= 2, got {args.max_frames}")
    trackers = args.trackers or [DEFAULT_TRACKERS]
    runners = {}
    for spec in trackers:
        try:
            runners[spec] = tracker_end_fn(spec)
        except ValueError as exc:
            raise InputError(f"--tracker {spec}: {exc}") from exc
    frames = left_frames(open_frames(args.input, sbs=args.sbs, glob=args.glob), max_frames=args.max_frames)
    if len(frames) < 2:
        raise InputError(f"{args.input} has {len(frames)} frame(s); the round trip needs at least 2")
    if args.points is not None:
        query = load_points(args.points, shape_hw=frames[0].shape[:2])
        query_desc = {"source": "file", "file": str(args.points)}
    else:
        spacing = DEFAULT_GRID_PX if args.grid is None else args.grid
        if spacing < 1:
            raise InputError(f"--grid must be >= 1 pixel, got {spacing}")
        query = grid_points(frames[0], spacing)
        query_desc = {"source": "grid", "spacing_px": int(spacing)}
    results = run_round_trip(frames, query, runners)
    first = trackers[0]
    doc = {"input": str(args.input), "frames": len(frames), "size_wh": [frames[0].shape[1], frames[0].shape[0]],
           "query": query_desc, "version": __version__,
           "trackers": {name: {k: v for k, v in r.items() if k != "return_error_px"}
                        for name, r in results.items() if name != REFERENCE_NAME},
           REFERENCE_NAME: {k: v for k, v in results[REFERENCE_NAME].items() if k != "return_error_px"}}
    with RunFolder(out, command="roundtrip", inputs=[args.input, args.points], manifest="roundtrip.json",
                       expected=("roundtrip.json", "roundtrip.png")) as staged:
        staged.path("roundtrip.json").write_text(json.dumps(doc, indent=1))
        r = results[first]
        plot_round_trip(frames[0], query, r["return_error_px"], staged.path("roundtrip.png"),
                        title=f"{first}: {r['returned_pct']['4']:.1f} % of {r['points']} grid points return "
                              f"within 4 px ({REFERENCE_NAME}: {results[REFERENCE_NAME]['returned_pct']['4']:.1f} %)")
        if not getattr(args, "no_report", False):
            from ..evaluation.report_html import build_roundtrip_report

            for name, data in build_roundtrip_report(doc, results, plot_name="roundtrip.png",
                                                     reference_name=REFERENCE_NAME).items():
                staged.path(name).write_bytes(data)
        staged.commit()
    print(f"{'tracker':<12} {'far vis %':>9} {'≤2 px %':>8} {'≤4 px %':>8} {'≤8 px %':>8} {'median px':>10}")
    for name, r in results.items():
        med = "-" if r["median_return_px"] is None else f"{r['median_return_px']:.2f}"
        print(f"{name:<12} {r['far_visible_pct']:>9.1f} {r['returned_pct']['2']:>8.1f} {r['returned_pct']['4']:>8.1f} "
              f"{r['returned_pct']['8']:>8.1f} {med:>10}")
    report_note = "" if getattr(args, "no_report", False) else f" and {out / 'report.html'}"
    print(f"amfst roundtrip: wrote {out / 'roundtrip.json'}, {out / 'roundtrip.png'}{report_note} "
          f"({len(frames)} frames, {len(query)} points)", file=sys.stderr)
    return 0
