"""``amfst eval DATA --trackers ... --out DIR``: the paper's ablation table on STIR-layout clips.

Writes ``DIR/clips/<clip>__<tracker>.json`` (one record per job; a rerun with the same
``--out`` reuses the earlier run's records, and a killed run's, made with the same settings), ``DIR/results.json``,
``DIR/table.md``, ``DIR/mee_over_duration.png`` and ``DIR/report.html`` (the tables, the plot, the
clips linking their records, the failures; ``--no-report`` skips it), and prints the table.
Exit code 2 (bad input) when any clip failed; the table of the other clips is still written, and
nothing when every clip failed. The run is staged and committed as one set (:class:`amfst_cv.io.run_folder.RunFolder`).

``--stir-json DIR`` (the files STIR's official scorer reads) is a second run folder with the same
rules: its own manifest (``DIR/.amfst-run.json``) and lock, an earlier run's scorer files replaced
and no more (a tracker dropped from ``--trackers`` leaves no ``positions_<old>.json``), the user's
files untouched, DATA inside it refused. ``DIR`` must be apart from ``--out`` (the same folder, or
one inside the other, is exit 2). Both folders are staged during the run; when everything is
written, both are checked (no user's file in the way), ``OUT`` is committed and ``DIR`` right
after. A failure before the commits (a bad input, every clip failed, a user's file in ``DIR``)
leaves both folders as they were. Only a kill (or an I/O error) between the two commits leaves
``OUT`` new and ``DIR`` the earlier run's complete set (a kill during ``DIR``'s own commit is
finished by the next run there, as in any run folder); running the same command again reuses
``OUT``'s records and brings ``DIR`` up to date.
"""
from __future__ import annotations

import argparse
import contextlib
import datetime
import sys
import time
from pathlib import Path

from .. import __version__
from ..errors import InputError
from .common import RunFolder, check_out_dir, names_help, progress

DEFAULT_TRACKERS = "chain,mfst4,mfst7,amfst3,amfst4,amfst5,amfst6,amfst7"
HALF_RESOLUTION_SCALE = 0.5


def add_parser(subparsers, common) -> None:
    p = subparsers.add_parser(
        "eval", parents=[common], help="evaluate trackers on STIR-layout clips (ablation table, plot)",
        description="Run each tracker on each clip of a STIR-layout folder and write the paper's ablation table "
                    "(console, Markdown, JSON) and the MEE-over-clip-duration plot. Parallel over clips.")
    p.add_argument("data", type=Path, help="STIR-layout root (DATA/<dir>/left*/seq*/frames/<clip>.mp4) or a TAP-Vid "
                                           "pickle (.pkl: DAVIS dict, RGB-Stacking list, Kinetics)")
    p.add_argument("--query-mode", choices=("first", "strided", "both"), default="both",
                   help="TAP-Vid pickles: query mode(s) (default: both)")
    p.add_argument("--trackers", default=DEFAULT_TRACKERS,
                   help=f"comma-separated tracker names (default: {DEFAULT_TRACKERS})")
    from ..flow import FLOW_BACKENDS
    from ..segmentation.base import SEGMENTERS

    p.add_argument("--segmenter", default="none", help=f"instrument segmenter: {names_help(SEGMENTERS, 'none')}")
    p.add_argument("--flow", default="lk", help=f"flow backend: {names_help(FLOW_BACKENDS, 'lk')}")
    p.add_argument("--tau-px", type=float, default=None, help="forward-backward threshold override, pixels")
    p.add_argument("--half-resolution", action="store_true",
                   help="track at half resolution (STIR baselines: 640x512) and score at full resolution")
    p.add_argument("--scale-rule", choices=("stir", "centre"), default="stir",
                   help="with --half-resolution: map points by STIR's plain x2 (stir, default: numbers compare with "
                        "published ones) or by the pixel-centre rule (centre)")
    p.add_argument("--stir-json", type=Path, default=None, metavar="DIR",
                   help="also write what STIR's official scorer reads into DIR: positions_<tracker>.json, "
                        "gt_positions_start.json, gt_positions_end.json, latency_<tracker>.json (keys "
                        "str(DATA/<dir>/left/seqNN)); a run folder of its own, apart from --out: a new run replaces "
                        "the earlier run's scorer files there and leaves other files alone")
    p.add_argument("--no-dense-truth", action="store_true",
                   help="ignore gt.npz dense truth (skips the occluded-point columns and their second run)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes over clips (default: %(default)s)")
    p.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="run on a Dask distributed scheduler, e.g. tcp://host:8786 (overrides --workers)")
    p.add_argument("--no-report", action="store_true", help="do not write report.html into --out")
    p.add_argument("--out", type=Path, required=True, help="output folder (resumes when it holds results)")
    p.set_defaults(run=run)


def _percent(share: float | None) -> str:
    """A share as a percentage with one decimal, ``n/a`` when missing (never 0)."""
    return "n/a" if share is None else f"{100 * share:.1f}"


def _run_tapvid(args: argparse.Namespace) -> int:
    """``amfst eval DATA.pkl``: TAP-Vid's average Jaccard, occlusion accuracy and <delta^x_avg>."""
    import json

    from ..evaluation.runner import json_safe
    from ..evaluation.tapvid import load_tapvid_pickle
    from ..evaluation.tapvid_eval import QUERY_MODES, evaluate_tapvid, tracker_tracks_fn

    trackers = _tracker_list(args.trackers)
    check_out_dir(args.out)
    for flag, given in (("--stir-json", args.stir_json is not None), ("--half-resolution", args.half_resolution),
                        ("--segmenter", args.segmenter != "none"), ("--dask", args.dask is not None)):
        if given:
            raise InputError(f"{flag} applies to STIR-layout folders, not to a TAP-Vid pickle")
    config = {} if args.tau_px is None else {"tau_px": args.tau_px}
    runners = {}
    for spec in trackers:
        try:
            runners[spec] = tracker_tracks_fn(spec, flow=args.flow, config=config or None)
        except ValueError as exc:
            raise InputError(f"--trackers {spec}: {exc}") from exc
    clips = load_tapvid_pickle(args.data)
    modes = QUERY_MODES if args.query_mode == "both" else (args.query_mode,)
    bar = progress(None, total=len(clips) * len(modes) * len(trackers), desc="eval", quiet=args.quiet, unit="job")
    started = time.perf_counter()
    with RunFolder(args.out, command="eval", inputs=[args.data], manifest="results.json",
                       expected=("results.json",)) as staged:
        try:
            summary = evaluate_tapvid(clips, runners, staged.root, modes=modes, on_video=lambda *a: bar.update(1))
        finally:
            bar.close()
        per_video = summary.pop("per_video")
        doc = {"tapvid": summary, "per_video": per_video,
               "meta": {"amfst_cv": __version__, "data": str(args.data), "trackers": trackers, "modes": list(modes),
                        "videos": len(clips), "resolution": "metrics at 256x256 (TAP-Vid)",
                        "wall_seconds": time.perf_counter() - started}}
        doc = json_safe(doc)  # a metric no query could score is NaN: null in strict JSON, n/a on the console
        staged.path("results.json").write_text(json.dumps(doc, indent=1, allow_nan=False), encoding="utf-8")
        staged.commit()
    print(f"{'mode':<8} {'tracker':<10} {'AJ':>6} {'OA':>6} {'<d_avg':>7}")
    for mode in modes:
        for name, m in doc["tapvid"][mode].items():
            print(f"{mode:<8} {name:<10} {_percent(m['average_jaccard']):>6} {_percent(m['occlusion_accuracy']):>6} "
                  f"{_percent(m['average_pts_within_thresh']):>7}")
    print(f"{len(clips)} videos x {len(trackers)} trackers x {len(modes)} modes; results in {args.out}")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.data.suffix.lower() in (".pkl", ".pickle"):
        return _run_tapvid(args)
    from ..evaluation.report import (build_report, format_markdown, format_table, plot_mee_over_duration,
                                     tracker_label, write_results_json)
    from ..evaluation.stir3d import format_stir3d_table, stir3d_table
    from ..evaluation.runner import EvalConfig, run_evaluation
    from ..evaluation.stir import discover_stir_clips

    trackers = _tracker_list(args.trackers)
    if args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    try:
        config = EvalConfig(scale=HALF_RESOLUTION_SCALE if args.half_resolution else 1.0, flow=args.flow,
                            segmenter=args.segmenter, tau_px=args.tau_px, dense_truth=not args.no_dense_truth,
                            scale_rule=args.scale_rule)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    check_out_dir(args.out)
    if args.stir_json is not None:
        _check_stir_json_dir(args.stir_json, args.out)
    clips = discover_stir_clips(args.data)
    bar = progress(None, total=len(clips) * len(trackers), desc="eval", quiet=args.quiet, unit="job")

    def on_record(record: dict, reused: bool) -> None:
        bar.update(1)
        if record["status"] != "ok":  # said once, as it happens (a long run shows it at once)
            bar.write(f"amfst eval: failed clip {record['clip']} ({record['tracker']}): {record['error']}",
                      file=sys.stderr)

    started = time.perf_counter()
    with contextlib.ExitStack() as folders:
        staged = folders.enter_context(RunFolder(args.out, command="eval", inputs=[args.data],
                                                     manifest="results.json", expected=("results.json", "table.md")))
        scorer = None
        if args.stir_json is not None:  # a run folder of its own (SPEC 5), staged beside OUT's run
            from ..evaluation.stir_json import stir_json_names

            scorer = folders.enter_context(RunFolder(args.stir_json, command="eval --stir-json",
                                                         inputs=[args.data], expected=stir_json_names(trackers),
                                                         flag="--stir-json"))
        out = staged.root
        try:
            # the run is staged in a new folder; finished jobs of the run it replaces (or of a killed one) are reused
            records = run_evaluation(clips, trackers, out, config=config, workers=args.workers,
                                     dask_address=args.dask, on_record=on_record,
                                     resume_from=[args.out, *staged.stale_roots])
        finally:
            bar.close()
        wall_s = time.perf_counter() - started
        report = build_report(records, trackers, latency=config.latency)
        if not any(r["status"] == "ok" for r in records):
            raise InputError(f"every one of the {len(records)} job(s) failed (listed above); no results written")
        table3d = stir3d_table(records, trackers)  # one dict for results.json and the console
        meta = {"amfst_cv": __version__, "data": str(args.data), "trackers": trackers, "config": config.to_dict(),
                "workers": args.workers, "dask": args.dask, "wall_seconds": wall_s,
                "finished_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
        write_results_json(staged.path("results.json"), report, records, meta=meta, stir3d=table3d)
        staged.path("table.md").write_text(format_markdown(report), encoding="utf-8")
        plot_mee_over_duration(staged.path("mee_over_duration.png"), records, trackers)
        if not getattr(args, "no_report", False):
            _write_report(out, report, records, meta, True)
        written = []
        if scorer is not None:
            from ..evaluation.stir_json import write_stir_json

            written = write_stir_json(scorer.root, args.data, records, path_for=scorer.path)
            scorer.check_commit()  # a user's file in the way refuses the run before OUT changes
        staged.commit()
        if scorer is not None:
            scorer.commit()
    if args.stir_json is not None:
        print(f"STIR scorer files in {args.stir_json}: {', '.join(p.name for p in written)}")
    print(format_table(report))
    for note in report.notes:
        print(f"note: {note}")
    print(f"{report.n_clips} clips x {len(trackers)} trackers in {wall_s:.1f} s; results in {args.out}")
    if table3d is not None:
        print(format_stir3d_table(table3d, labels=tracker_label))
    if report.failed:
        print(f"amfst eval: {len(report.failed)} of {len(records)} job(s) failed (listed above); the table holds "
              f"the others", file=sys.stderr)
    return 2 if report.failed else 0


def _check_stir_json_dir(stir_json: Path, out: Path) -> None:
    """``--stir-json DIR``: a writable folder apart from ``--out`` (neither the same nor one inside the other)."""
    from ..io.run_folder import check_folder

    check_folder(stir_json, "--stir-json")
    a, b = stir_json.resolve(), out.resolve()
    if a == b or a in b.parents or b in a.parents:
        how = "is" if a == b else ("holds" if a in b.parents else "lies inside")
        raise InputError(f"--stir-json {stir_json} {how} the --out folder {out}: each is a run folder of its own "
                         f"(SPEC 5); give two separate folders")


def _tracker_list(text: str) -> list[str]:
    """``--trackers`` as a list: at least one name, none twice, every name known (checked before any work)."""
    from ..tracking import parse_tracker_spec

    names = [t.strip() for t in text.split(",")]
    if not any(names):
        raise InputError("--trackers: no tracker given")
    if "" in names:
        raise InputError(f"--trackers {text!r}: an empty name (two commas in a row, or a comma at an end)")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InputError(f"--trackers names {', '.join(twice)} twice")
    for spec in names:
        try:
            parse_tracker_spec(spec)
        except ValueError as exc:
            raise InputError(f"--trackers {spec}: {' '.join(str(exc).split())}") from None
    return names


def _write_report(out: Path, report, records, meta: dict, plotted: bool) -> None:
    """``OUT/report.html``, atomically, linking each job's record file that exists."""
    from ..evaluation.runner import CLIPS_DIR, _FILE_UNSAFE, _KEY_SEPARATOR
    from ..io.atomic import atomic_write_bytes
    from ..evaluation.report_html import build_eval_report

    links = {}
    for r in records:
        key = _FILE_UNSAFE.sub("_", f"{r.get('clip_key', r['clip'])}{_KEY_SEPARATOR}{r['tracker']}")
        rel = f"{CLIPS_DIR}/{key}.json"
        if (out / rel).is_file():
            links[(r["clip"], r["tracker"])] = rel
    files = build_eval_report(report, records, meta=meta, plot_name="mee_over_duration.png" if plotted else None,
                              record_links=links)
    for name, data in files.items():
        atomic_write_bytes(out / name, data)
