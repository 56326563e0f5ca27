"""``amfst track A B C --out DIR``: many inputs, each tracked into ``DIR/<stem>/``, and a summary table.

Each input is one **job** (:class:`TrackJob`): :func:`track_job` calls the command's own
:func:`amfst_cv.cli.track_cmd.run` with that one input and ``--out DIR/<stem>``, so a job is
exactly the one-input run (the same per-frame loop, :func:`amfst_cv.pipeline.run`, the same
files) and every option applies to every input. The jobs go through the evaluation's pool
(:func:`amfst_cv.evaluation.runner.map_jobs`): in this process one after the other (default),
``--workers N`` in up to N local ``spawn`` processes (OpenCV on one thread each), ``--dask
ADDRESS`` on a Dask distributed cluster. The tracks do not depend on the path taken.

Outputs
-------
- ``DIR/<stem>/`` per input that ran: a run folder of its own (``tracks.npz``, ``tracks.csv``,
  ``annotated.mp4``, ``run.json``, ``report.html``, ...), committed as soon as its job finishes, so a
  batch that is stopped keeps the inputs it finished. ``<stem>`` is the file name without its
  suffix, or the folder's name for a folder of images.
- ``DIR/summary.json`` and ``DIR/summary.md``: one row per input, in the order given (stem, input,
  status ``ok``/``failed`` with the one-line message, frames, points, points visible at the end,
  the tracker's median latency, the job's wall time). They are ``DIR``'s own run (staged and
  committed together, listed in ``DIR/.amfst-run.json`` and in ``summary.json``'s ``outputs``).

Decisions
---------
- One input keeps the one-run layout (``DIR`` holds the run, no summary); ``--workers`` is an upper
  bound (one input: no pool), ``--dask`` with one input is refused.
- Two inputs with the same stem are refused before anything runs (exit 2, naming them): the user
  renames or links, no folder name is made up. So is a stem equal to a summary file's name, and
  ``--right`` (one right view cannot pair with several left ones; ``--sbs`` can).
- Everything that does not depend on the input (config file, tracker, flow backend, segmenter,
  ``--export``, the output folder, inputs inside it) is checked once, before any job; what depends
  on the input (unreadable video, points outside it, ...) fails that input's job only: a failed
  row, the other inputs go on, and the exit code is 2 when any input failed (0 otherwise). A
  job's exception of any kind becomes its row (``runtime error: ...`` for non-input errors).
- Jobs get absolute paths (inputs, ``DIR``, the path options), so that Dask workers with another
  current folder find them; the workers must see the same file system. Relative paths *inside* a
  ``--config`` file are read in the worker's current folder.
"""
from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import datetime
import io
import json
import logging
import os
import sys
import time
import uuid
from pathlib import Path
from typing import Any, Sequence

from ..errors import InputError

__all__ = ["TrackJob", "track_job", "run_batch", "stem_of", "SUMMARY_NAMES", "format_summary"]

log = logging.getLogger(__name__)

#: The batch's own files in ``DIR`` (``summary.json`` is its manifest).
SUMMARY_NAMES = ("summary.json", "summary.md")
#: Command-line options that name files; a job gets them as absolute paths.
_PATH_OPTIONS = ("config", "calib", "points", "flow_model", "encoder_model", "points_model", "disparity_model",
                 "sam2_encoder", "sam2_decoder")
#: Namespace entries a job does not take over (the handler, the batch's own flags).
_NOT_PASSED = ("run", "workers", "dask")


@dataclasses.dataclass(frozen=True)
class TrackJob:
    """One input of a batch; picklable, so it can travel to a worker.

    Attributes
    ----------
    stem : str
        The input's folder name under ``DIR``.
    input : str
        The input (absolute path).
    out : str
        ``DIR/<stem>`` (absolute path).
    args : dict
        The command line's options (argparse destinations), the same for every input.
    opencv_threads : int or None
        ``cv.setNumThreads`` in a worker process first; None leaves OpenCV alone (this process).
    """

    stem: str
    input: str
    out: str
    args: dict
    opencv_threads: int | None = None


def stem_of(path: str | os.PathLike) -> str:
    """The output folder name of an input: the file's name without suffix, or the image folder's name."""
    p = Path(path)
    return p.resolve().name if p.is_dir() else p.stem


def track_job(job: TrackJob) -> dict[str, Any]:
    """Track one input of a batch into ``job.out``; returns its summary row (never raises an ``Exception``)."""
    from . import _quiet_native_logs, error_line
    from .track_cmd import run as track_run

    started = time.perf_counter()
    row: dict[str, Any] = {"stem": job.stem, "input": job.input, "folder": job.stem, "status": "failed",
                           "error": None, "frames": None, "points": None, "visible_end": None,
                           "tracker_median_ms": None, "wall_s": None}
    args = argparse.Namespace(**job.args)
    args.input, args.out, args.quiet, args.dask = job.input, job.out, True, None
    if job.opencv_threads:
        import cv2 as cv

        cv.setNumThreads(job.opencv_threads)
    if not getattr(args, "verbose", False):
        _quiet_native_logs()
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # the batch prints its own table
            track_run(args)
        report = json.loads((Path(job.out) / "run.json").read_text(encoding="utf-8"))
    except Exception as exc:  # any failure is this input's row; the other inputs go on
        if getattr(args, "verbose", False):
            log.exception("input %s failed", job.input)
        line, _code = error_line("track", exc)
        row.update(error=line.removeprefix("amfst track: "), wall_s=time.perf_counter() - started)
        return row
    visible = report["per_frame"]["visible"]
    row.update(status="ok", frames=int(report["n_frames"]), points=int(report["n_points"]),
               visible_end=int(visible[-1]) if visible else None,
               tracker_median_ms=report["latency"]["tracker_ms"]["median_ms"],
               wall_s=time.perf_counter() - started)
    return row


def _check_stems(inputs: Sequence[str], stems: Sequence[str], out: Path) -> None:
    by_stem = collections.defaultdict(list)
    for inp, stem in zip(inputs, stems):
        by_stem[stem].append(inp)
    same = {stem: paths for stem, paths in by_stem.items() if len(paths) > 1}
    if same:
        stem, paths = next(iter(same.items()))
        raise InputError(f"inputs {', '.join(paths)} have the same name without suffix and would be tracked into "
                         f"the same folder {out / stem}; rename or link one of them")
    for inp, stem in zip(inputs, stems):
        if not stem or stem in (".", "..") or stem in SUMMARY_NAMES or stem.startswith("."):
            raise InputError(f"input {inp}: its name {stem!r} cannot be an output folder beside the summary; "
                             f"rename or link it")


def _fmt(value, spec: str = "") -> str:
    return "n/a" if value is None else format(value, spec)


def format_summary(rows: Sequence[dict[str, Any]]) -> str:
    """The summary table in Markdown (also what the console shows)."""
    lines = ["| input | status | frames | points | visible at end | tracker median ms | wall s | message |",
             "|---|---|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        message = (r["error"] or "").replace("|", "\\|")
        lines.append(f"| {r['stem']} | {r['status']} | {_fmt(r['frames'])} | {_fmt(r['points'])} | "
                     f"{_fmt(r['visible_end'])} | {_fmt(r['tracker_median_ms'], '.1f')} | {_fmt(r['wall_s'], '.1f')} | "
                     f"{message} |")
    return "\n".join(lines) + "\n"


def run_batch(args: argparse.Namespace, inputs: Sequence[str]) -> int:
    """``amfst track A B C --out DIR`` (module docstring); returns the exit code (2 when an input failed)."""
    from .. import __version__
    from ..evaluation.runner import json_safe, map_jobs
    from .common import RunFolder, check_out_dir, progress
    from .track_cmd import _input_paths, check_shared_options

    workers = getattr(args, "workers", 1)
    dask = getattr(args, "dask", None)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if dask is not None and workers != 1:
        raise InputError("give --workers N (local processes) or --dask ADDRESS (a cluster), not both")
    opts = check_shared_options(args)
    if opts["right"] is not None:
        raise InputError("--right VIDEO is the right view of one INPUT; with several inputs give side-by-side "
                         "videos (--sbs) or run them one by one")
    out = check_out_dir(opts["out"])
    inputs = [str(p) for p in inputs]
    stems = [stem_of(p) for p in inputs]
    _check_stems(inputs, stems, out)

    shared = {k: v for k, v in vars(args).items() if k not in _NOT_PASSED}
    for name in _PATH_OPTIONS:
        if shared.get(name) is not None:
            shared[name] = os.path.abspath(shared[name])
    shared["out"] = None  # each job's own folder
    threads = None if dask is None and workers == 1 else 1
    out_abs = out.absolute()
    jobs = [TrackJob(stem, os.path.abspath(inp), str(out_abs / stem), shared, threads)
            for inp, stem in zip(inputs, stems)]
    rows: dict[str, dict[str, Any]] = {}
    bar = progress(None, total=len(jobs), desc="amfst track", quiet=bool(args.quiet), unit="input")

    def finish(job: TrackJob, row: dict[str, Any]) -> None:
        rows[job.stem] = json_safe(row)
        bar.update(1)
        if row["status"] != "ok":  # said as it happens; the table repeats it
            bar.write(f"amfst track: input {job.stem} failed: {row['error']}", file=sys.stderr)

    started = time.perf_counter()
    started_utc = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    batch_inputs = [*inputs, *_input_paths(argparse.Namespace(input=None, config=args.config), opts)]
    with RunFolder(out, command="track", inputs=batch_inputs, manifest=SUMMARY_NAMES[0],
                       expected=SUMMARY_NAMES) as staged:
        try:
            map_jobs(track_job, jobs, finish, workers=min(workers, len(jobs)), dask_address=dask,
                     opencv_threads=1, key=lambda job: f"amfst-track-{job.stem}-{uuid.uuid4().hex[:8]}")
        finally:
            bar.close()
        ordered = [rows[job.stem] for job in jobs]
        failed = [r for r in ordered if r["status"] != "ok"]
        wall_s = time.perf_counter() - started
        doc = {"command": "track", "amfst_cv": __version__, "started_utc": started_utc, "wall_seconds": wall_s,
               "workers": workers, "dask": dask, "n_inputs": len(ordered), "n_failed": len(failed),
               "rows": ordered, "outputs": list(SUMMARY_NAMES)}
        table = format_summary(ordered)
        staged.path("summary.json").write_text(json.dumps(json_safe(doc), indent=1, allow_nan=False) + "\n",
                                               encoding="utf-8")
        staged.path("summary.md").write_text(f"# amfst track: {len(ordered)} inputs\n\n{table}", encoding="utf-8")
        staged.commit()
    where = f"dask {dask}" if dask is not None else f"{min(workers, len(jobs))} process(es)"
    print(table, end="")
    print(f"{len(ordered) - len(failed)} of {len(ordered)} inputs tracked in {wall_s:.1f} s ({where}); "
          f"a folder per input in {out}, summary in {out / SUMMARY_NAMES[1]}")
    if failed:
        print(f"amfst track: {len(failed)} of {len(ordered)} input(s) failed: {', '.join(r['stem'] for r in failed)}",
              file=sys.stderr)
    return 2 if failed else 0
