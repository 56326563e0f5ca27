#!/usr/bin/env python3
"""The equal-k tables of issue 24 from ``tools/eval_hard_v1.py --json`` files: per tracker, A-MFST-k against MFST-k.

Several files are one run split over processes (the same settings, different clips); their rows are pooled.
Printed, as markdown:

1. per tracker over the clips: mean end δ_avg, the lowest clip, end false-hidden %, visible but more than
   ``WRONG_PX`` off %, more than ``WRONG_PX`` off whatever the flag % (the two wrong groups summed:
   false-hidden points outside ``WRONG_PX`` plus wrong visible ones, both in % of the points the truth
   shows at the last frame), and the once-occluded end MEE;
2. per k with both trackers: on how many clips A-MFST-k >= MFST-k, and the per-clip difference A - M
   (mean, sample standard deviation, lowest);
3. with ``--baseline``: each tracker's paired change from the baseline files' run on the same clips (means
   before and after, clips up, down and equal).

With ``--ensemble`` the files may be several runs of the same clips, told apart by their settings (for
example ``--set guess_sigma_px=40.01``, a change far below what any score can see). Each clip's scores are
averaged over the runs before the tables above, and a last table says how far single runs are from each
other: per tracker the mean of each run and the standard deviation of a clip's δ_avg between runs (median
over the clips); per k, A >= M in each run and the correlation of the per-clip A - M between runs (mean
over the pairs of runs). A correlation near 0 says a single run's per-clip A - M is noise, not a property
of the clip. ``--baseline`` files are then averaged the same way (one run of them is taken as it is).

Usage::

    python tools/eval_hard_v1.py /tmp/hv1/seed{157..161} --json a.json   # and the other seeds into b.json
    python tools/equal_k.py a.json b.json [--baseline base_a.json base_b.json]
    python tools/equal_k.py a.json b.json a_4001.json b_4001.json a_3999.json b_3999.json --ensemble \
        [--trackers mfst4 amfst4 mfst7 amfst7]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_hard_v1 import TRACKERS, WRONG_PX  # noqa: E402

#: The adaptive tracker and its fixed counterpart at each k, as ``eval_hard_v1`` names them.
PAIRS = ((4, "amfst4", "mfst4"), (7, "amfst7", "mfst7"))


def read_run_file(path: Path) -> tuple[dict, list[dict]]:
    """The settings (``config`` and ``flow_config``) and the rows of one ``eval_hard_v1 --json`` file.

    Raises
    ------
    SystemExit
        The file is missing, not JSON, or has no ``rows`` list.
    """
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise SystemExit(f"{path}: no such file") from None
    except json.JSONDecodeError as err:
        raise SystemExit(f"{path}: not JSON ({err.msg}, line {err.lineno})") from None
    if not isinstance(data, dict) or not isinstance(data.get("rows"), list):
        raise SystemExit(f"{path}: no 'rows' list (not written by tools/eval_hard_v1.py --json)")
    return {"config": data.get("config"), "flow_config": data.get("flow_config")}, data["rows"]


def _pool(files: list[tuple[Path, dict, list[dict]]], trackers: list[str] | None) -> dict[tuple[str, str], dict]:
    """The rows of ``(path, settings, rows)`` files of one run, keyed ``(clip, tracker)`` (see :func:`load_rows`)."""
    rows: dict[tuple[str, str], dict] = {}
    for path, these, file_rows in files:
        if these != files[0][1]:
            raise SystemExit(f"{path}: settings {these} differ from the first file's {files[0][1]}: "
                             "not one run")
        for row in file_rows:
            if trackers is not None and row["tracker"] not in trackers:
                continue
            key = (row["clip"], row["tracker"])
            if key in rows:
                raise SystemExit(f"{path}: clip {key[0]} of {key[1]} is in two files")
            rows[key] = row
    return rows


def load_rows(paths: list[Path], trackers: list[str] | None = None) -> dict[tuple[str, str], dict]:
    """The rows of several ``eval_hard_v1 --json`` files of one run, keyed ``(clip, tracker)``; with
    ``trackers``, only theirs.

    Raises
    ------
    SystemExit
        A file that is missing or not such a file, files whose settings differ, or a
        clip scored by one tracker in two files.
    """
    return _pool([(path, *read_run_file(path)) for path in paths], trackers)


#: The per-clip scores an ensemble averages over its runs (where every run's row has them).
AVERAGED = ("d_avg", "occ_mee_px", "end_false_hidden_pct", "end_hidden_right_pct", "end_wrong_visible_pct")


def load_runs(paths: list[Path], trackers: list[str] | None = None, *,
              at_least: int = 2) -> list[dict[tuple[str, str], dict]]:
    """The files grouped by their settings into runs (in the order each settings first appears), each run's
    rows as :func:`load_rows` gives them (``trackers``: only theirs).

    Raises
    ------
    SystemExit
        As :func:`load_rows`; or fewer than ``at_least`` runs; or runs that did not score the same
        clips with the same trackers.
    """
    groups: dict[str, list[tuple[Path, dict, list[dict]]]] = {}
    for path in paths:
        settings, rows = read_run_file(path)
        groups.setdefault(json.dumps(settings, sort_keys=True), []).append((path, settings, rows))
    runs = [_pool(group, trackers) for group in groups.values()]
    if len(runs) < at_least:
        raise SystemExit(f"--ensemble needs at least {at_least} runs: files whose settings differ "
                         f"(all {len(paths)} files have the same settings)")
    for group, run in zip(list(groups.values())[1:], runs[1:]):
        if set(run) != set(runs[0]):
            missing = sorted(set(runs[0]) ^ set(run))[0]
            raise SystemExit(f"{group[0][0]}: its run and the first one did not score the same clips "
                             f"(clip {missing[0]} of {missing[1]} is in one only)")
    return runs


def ensemble_rows(runs: list[dict[tuple[str, str], dict]]) -> dict[tuple[str, str], dict]:
    """Per ``(clip, tracker)``, the ``AVERAGED`` scores averaged over the runs (a score some run's row lacks
    is left out)."""
    rows = {}
    for key in runs[0]:
        found = [run[key] for run in runs]
        rows[key] = {"clip": key[0], "tracker": key[1],
                     **{f: float(np.mean([r[f] for r in found])) for f in AVERAGED if all(f in r for r in found)}}
    return rows


def run_spread(runs: list[dict[tuple[str, str], dict]], tracker: str) -> dict:
    """How far single runs are apart for ``tracker``: each run's mean end δ_avg, and the median over the clips
    of the sample standard deviation of a clip's δ_avg between the runs."""
    clips = sorted(c for (c, t) in runs[0] if t == tracker)
    scores = np.array([[run[(c, tracker)]["d_avg"] for c in clips] for run in runs])  # (runs, clips)
    return {"means": [float(m) for m in scores.mean(axis=1)],
            "clip_sd": float(np.median(scores.std(axis=0, ddof=1)))}


def run_agreement(runs: list[dict[tuple[str, str], dict]], adaptive: str, fixed: str) -> dict | None:
    """Per run A >= M (clips), and the Pearson correlation of the per-clip A - M between two runs, averaged over
    the pairs of runs; None if no clip has both trackers."""
    per_run = [equal_k(run, adaptive, fixed) for run in runs]
    if per_run[0] is None:
        return None
    clips = sorted(c for (c, t) in runs[0] if t == adaptive and (c, fixed) in runs[0])
    diffs = [np.array([run[(c, adaptive)]["d_avg"] - run[(c, fixed)]["d_avg"] for c in clips]) for run in runs]
    pairs = [(a, b) for i, a in enumerate(diffs) for b in diffs[i + 1:]]
    corr = [float(np.corrcoef(a, b)[0, 1]) for a, b in pairs if a.std() > 0 and b.std() > 0]
    return {"wins": [e["wins"] for e in per_run], "clips": len(clips),
            "correlation": float(np.mean(corr)) if corr else None}


def wrong_either_pct(row: dict) -> float | None:
    """Points more than ``WRONG_PX`` off at the last frame whatever their flag, % of the points the truth shows
    (None for a row written before ``eval_hard_v1`` had the two columns it needs)."""
    if "end_hidden_right_pct" not in row or "end_wrong_visible_pct" not in row:
        return None
    return row["end_false_hidden_pct"] - row["end_hidden_right_pct"] + row["end_wrong_visible_pct"]


def _mean(values: list) -> float | None:
    """The mean, or None where any value is missing."""
    return None if any(v is None for v in values) else float(np.mean(values))


def tracker_summary(rows: dict[tuple[str, str], dict], tracker: str) -> dict:
    """Means over the clips ``tracker`` was scored on, and its lowest clip."""
    mine = sorted((r for (_, t), r in rows.items() if t == tracker), key=lambda r: r["clip"])
    d_avg = np.array([r["d_avg"] for r in mine])
    low = int(np.argmin(d_avg))
    return {"clips": len(mine), "d_avg": float(d_avg.mean()), "lowest": float(d_avg[low]),
            "lowest_clip": mine[low]["clip"],
            "false_hidden_pct": float(np.mean([r["end_false_hidden_pct"] for r in mine])),
            "wrong_visible_pct": _mean([r.get("end_wrong_visible_pct") for r in mine]),
            "wrong_either_pct": _mean([wrong_either_pct(r) for r in mine]),
            "occ_mee_px": float(np.mean([r["occ_mee_px"] for r in mine]))}


def equal_k(rows: dict[tuple[str, str], dict], adaptive: str, fixed: str) -> dict | None:
    """A - M per clip scored by both: wins (A >= M), mean, sample standard deviation and lowest; None if none."""
    clips = sorted(c for (c, t) in rows if t == adaptive and (c, fixed) in rows)
    if not clips:
        return None
    diff = np.array([rows[(c, adaptive)]["d_avg"] - rows[(c, fixed)]["d_avg"] for c in clips])
    return {"clips": len(clips), "wins": int((diff >= 0).sum()), "mean": float(diff.mean()),
            "sd": float(diff.std(ddof=1)) if len(diff) > 1 else 0.0, "lowest": float(diff.min())}


def paired_change(base: dict[tuple[str, str], dict], new: dict[tuple[str, str], dict], tracker: str) -> dict | None:
    """``tracker``'s change from ``base`` to ``new`` on the clips both scored; None if none."""
    clips = sorted(c for (c, t) in new if t == tracker and (c, tracker) in base)
    if not clips:
        return None
    before = np.array([base[(c, tracker)]["d_avg"] for c in clips])
    after = np.array([new[(c, tracker)]["d_avg"] for c in clips])
    return {"clips": len(clips), "before": float(before.mean()), "after": float(after.mean()),
            "false_hidden_before": float(np.mean([base[(c, tracker)]["end_false_hidden_pct"] for c in clips])),
            "false_hidden_after": float(np.mean([new[(c, tracker)]["end_false_hidden_pct"] for c in clips])),
            "up": int((after > before).sum()), "down": int((after < before).sum()),
            "equal": int((after == before).sum())}


def _cell(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f}"


def _trackers(rows) -> list[str]:
    seen = {t for _, t in rows}
    return [t for t in TRACKERS if t in seen] + sorted(seen - set(TRACKERS))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path, help="eval_hard_v1 --json files of one run")
    p.add_argument("--baseline", nargs="+", type=Path, default=None,
                   help="eval_hard_v1 --json files of the run to compare with, on the same clips")
    p.add_argument("--trackers", nargs="+", default=None,
                   help="only these trackers' rows (default: every tracker in the files)")
    p.add_argument("--ensemble", action="store_true",
                   help="the files are several runs (told apart by their settings): average each clip over them")
    args = p.parse_args(argv)
    runs = load_runs(args.runs, args.trackers) if args.ensemble else None
    rows = ensemble_rows(runs) if runs else load_rows(args.runs, args.trackers)
    trackers = _trackers(rows)
    print(f"| tracker | clips | mean end δ_avg | lowest clip | end false-hidden % | visible, > {WRONG_PX:g} px off % "
          f"| > {WRONG_PX:g} px off, either flag % | once-occluded end MEE px |")
    print("|---|---|---|---|---|---|---|---|")
    for tracker in trackers:
        s = tracker_summary(rows, tracker)
        print(f"| {tracker} | {s['clips']} | {s['d_avg']:.2f} | {s['lowest']:.2f} ({s['lowest_clip']}) | "
              f"{s['false_hidden_pct']:.2f} | {_cell(s['wrong_visible_pct'])} | {_cell(s['wrong_either_pct'])} | "
              f"{s['occ_mee_px']:.2f} |")
    pairs = [(k, a, m, equal_k(rows, a, m)) for k, a, m in PAIRS]
    pairs = [x for x in pairs if x[3] is not None]
    if pairs:
        print("\n| k | A >= M (clips) | A - M per clip: mean (sd) | lowest A - M |")
        print("|---|---|---|---|")
        for k, a, m, e in pairs:
            print(f"| {k} | {e['wins']} of {e['clips']} | {e['mean']:+.2f} ({e['sd']:.2f}) | {e['lowest']:+.2f} |")
    if runs:
        print(f"\n{len(runs)} runs, each clip's scores averaged over them; single runs against each other:\n")
        print("| tracker | mean end δ_avg per run | a clip's δ_avg between runs: sd (median over clips) |")
        print("|---|---|---|")
        for tracker in trackers:
            spread = run_spread(runs, tracker)
            print(f"| {tracker} | {' / '.join(f'{m:.2f}' for m in spread['means'])} | {spread['clip_sd']:.2f} |")
        agreements = [(k, run_agreement(runs, a, m)) for k, a, m in PAIRS]
        agreements = [(k, g) for k, g in agreements if g is not None]
        if agreements:
            print("\n| k | A >= M per run (clips) | per-clip A - M, correlation between runs |")
            print("|---|---|---|")
            for k, g in agreements:
                print(f"| {k} | {' / '.join(str(w) for w in g['wins'])} of {g['clips']} | {_cell(g['correlation'])} |")
    if args.baseline:
        base = (ensemble_rows(load_runs(args.baseline, args.trackers, at_least=1)) if args.ensemble
                else load_rows(args.baseline, args.trackers))
        print("\n| tracker | clips | mean end δ_avg, baseline -> run | end false-hidden %, baseline -> run "
              "| clips up / down / equal |")
        print("|---|---|---|---|---|")
        for tracker in trackers:
            c = paired_change(base, rows, tracker)
            if c is not None:
                print(f"| {tracker} | {c['clips']} | {c['before']:.2f} -> {c['after']:.2f} | "
                      f"{c['false_hidden_before']:.2f} -> {c['false_hidden_after']:.2f} | "
                      f"{c['up']} / {c['down']} / {c['equal']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
