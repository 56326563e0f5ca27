"""Evaluation runs: every tracker on every clip, in parallel, resumable.

One **job** is one (clip, tracker) pair. :func:`run_job` is a pure function
of its :class:`EvalJob` (paths, a tracker name and a frozen
:class:`EvalConfig`): it loads and checks the clip, streams its left frames
(resized by ``config.scale``), optionally segments the instrument, tracks the
clip's query points from the first to the last frame, and scores the result.
It returns a plain, JSON-serialisable **record**.

Protocol per clip (SPEC 7.1, 7.2)
---------------------------------
- Queries: the start segmentation's centres (STIR). The prediction is their
  tracked position at the last frame, mapped back to full resolution; the
  STIR metrics (nearest-neighbour errors, MEE, MCD) compare it with the end
  segmentation's centres; the zero-motion control uses the start centres as
  the prediction.
- Clips with dense truth (``gt.npz``, synthetic): the same run also tracks
  the truth's points (queries ``tracks_xy[0]``) and scores whole tracks with
  :func:`amfst_cv.evaluation.track_metrics.track_metrics`, which gives the
  occluded-point columns. The dense points and the STIR points are tracked
  as **two separate tracker runs** over the same frames, so neither point set
  changes the other's result (A-MFST's frame-set choice sums over all
  points).
- Latency: the wall time of every frame (segmentation + tracking; frame 0 is
  the tracker's ``init``), summarised by :mod:`amfst_cv.evaluation.latency`
  (first 15 frames skipped). Only the STIR-point run is timed into the table.

Failures
--------
A clip that cannot be read (:class:`~amfst_cv.errors.InputError`, e.g. a
missing right video, segmentation or a bad ``calib.json``) gives a record with
``status = "failed"`` and the one-line reason; the other clips carry on and
the report lists the failed ones. Any other exception is a bug and stops the
run (records already finished are on disk).

Results on disk, resume
-----------------------
Each record (strict JSON: non-finite numbers are written as null) is written atomically to ``OUT/clips/<clip key>__<tracker>.json``
as soon as its job finishes (by the driving process, so workers need no
shared output folder). On a new run with the same ``OUT``, finished ``ok``
records are loaded instead of recomputed; failed ones are tried again. A record
made with different settings (its ``fingerprint``: the tracker name and
every :class:`EvalConfig` field but ``opencv_threads``) is an
:class:`~amfst_cv.errors.InputError`: use another ``--out``. The fingerprint
covers settings, not the code: after changing a tracker's code, start a new
output folder.

Parallelism
-----------
Jobs are independent, so they are mapped over a pool; no scheduler of our own:

- ``workers == 1``: in the calling process, one after the other;
- ``workers > 1``: :class:`concurrent.futures.ProcessPoolExecutor` (``spawn``
  start method, so no OpenCV thread pool is inherited across ``fork``);
- ``dask_address``/``client``: Dask distributed (``client.submit`` +
  ``distributed.as_completed``), for a cluster or a ``LocalCluster``.

:func:`map_jobs` is that choice for any picklable job function; ``amfst track A B C`` maps its
inputs through it too (:mod:`amfst_cv.cli.batch`).

Every job sets ``cv.setNumThreads(config.opencv_threads)`` (default 1) first:
parallelism comes from running clips side by side, and OpenCV's own thread
pool in every worker would oversubscribe the cores. The numbers do not depend
on the path taken (only the timings do).
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import json
import logging
import multiprocessing
import os
import re
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import cv2 as cv
import numpy as np

from .._validate import points_inside
from ..config import Config, check_choice, check_positive
from ..errors import InputError, MissingDependencyError
from ..io.atomic import atomic_write_text
from .latency import LatencyConfig, latency_stats
from .stir import SCALE_RULES, STIRClip, discover_stir_clips, load_stir_clip
from .stir_metrics import score_stir_clip, zero_motion_control
from .track_metrics import endpoint_errors, once_occluded, track_metrics

__all__ = ["EvalConfig", "EvalJob", "run_job", "run_evaluation", "map_jobs", "result_path", "load_records", "json_safe",
           "RECORD_VERSION", "CLIPS_DIR"]

log = logging.getLogger(__name__)

#: Version of the record layout (bumped when fields change meaning).
RECORD_VERSION = 4  # 2: start_xy, end_gt_xy, end_xy (for --stir-json); 3: stir3d; 4: stir3d lifts every point
CLIPS_DIR = "clips"
_KEY_SEPARATOR = "__"
_FILE_UNSAFE = re.compile(r"[^A-Za-z0-9+._-]")


@dataclasses.dataclass(frozen=True, kw_only=True)
class EvalConfig(Config):
    """Settings shared by every job of an evaluation.

    Attributes
    ----------
    scale : float
        Resolution factor of the tracked frames, in (0, 1] (0.5 = STIR's half resolution).
    flow : str
        Flow backend name (``lk``, ``dis``, ...).
    segmenter : str
        Instrument segmenter name, ``"none"`` for none. It runs on the left view
        only (no depth, no prompts), ``init`` on frame 0 and ``segment`` after.
    tau_px : float or None
        Forward-backward threshold override for the trackers (None = tracker default).
    dense_truth : bool
        Also track and score the dense truth of clips that have ``gt.npz``.
    opencv_threads : int
        ``cv.setNumThreads`` in every job (1: parallelism is over clips).
    latency : LatencyConfig
    scale_rule : {"stir", "centre"}
        How points move between the full and the tracked resolution
        (:data:`~amfst_cv.evaluation.stir.SCALE_RULES`); ``stir`` (STIR's plain
        ratio) so that numbers compare with published ones.
    disparity : str
        Dense disparity backend (:data:`~amfst_cv.stereo.disparity.DISPARITY_BACKENDS` name, default
        configuration) that lifts the 3D predictions of a clip whose last frame has no sparse stereo
        match at all (:mod:`amfst_cv.evaluation.stir3d`); ``"none"`` skips that rule.
    """

    scale: float = 1.0
    flow: str = "lk"
    segmenter: str = "none"
    tau_px: float | None = None
    dense_truth: bool = True
    opencv_threads: int = 1
    latency: LatencyConfig = dataclasses.field(default_factory=LatencyConfig)
    scale_rule: str = "stir"
    disparity: str = "sgbm"

    def __post_init__(self) -> None:
        owner = type(self).__name__
        check_positive(owner, "scale", self.scale)
        if self.scale > 1.0:
            raise ValueError(f"{owner}.scale must be <= 1 (downscaling only), got {self.scale!r}")
        for name in ("flow", "segmenter", "disparity"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ValueError(f"{owner}.{name} must be a non-empty str, got {getattr(self, name)!r}")
        if self.tau_px is not None:
            check_positive(owner, "tau_px", self.tau_px)
        if not isinstance(self.dense_truth, bool):
            raise ValueError(f"{owner}.dense_truth must be a bool, got {self.dense_truth!r}")
        if isinstance(self.opencv_threads, bool) or not isinstance(self.opencv_threads, int) \
                or self.opencv_threads < 0:
            raise ValueError(f"{owner}.opencv_threads must be an int >= 0, got {self.opencv_threads!r}")
        check_choice(owner, "scale_rule", self.scale_rule, SCALE_RULES)
        if isinstance(self.latency, Mapping):
            object.__setattr__(self, "latency", LatencyConfig.from_dict(self.latency))
        if not isinstance(self.latency, LatencyConfig):
            raise TypeError(f"{owner}.latency must be a LatencyConfig, got {type(self.latency).__name__}")

    def fingerprint(self, tracker: str) -> str:
        """Short hash of everything that changes a record's numbers (not the parallel path)."""
        values = self.to_dict()
        values.pop("opencv_threads")
        text = json.dumps({"tracker": tracker, "config": values, "record_version": RECORD_VERSION}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class EvalJob:
    """One (clip, tracker) pair; picklable, so it can travel to a worker."""

    clip: STIRClip
    tracker: str
    config: EvalConfig

    @property
    def key(self) -> str:
        """``<clip key>__<tracker>``, with characters other than letters, digits and ``+-._`` as ``_``."""
        return _FILE_UNSAFE.sub("_", f"{self.clip.key}{_KEY_SEPARATOR}{self.tracker}")


def result_path(out_dir: str | os.PathLike, job: EvalJob) -> Path:
    """Where the record of ``job`` is written: ``OUT/clips/<clip key>__<tracker>.json``."""
    return Path(out_dir) / CLIPS_DIR / f"{job.key}.json"


# ----------------------------------------------------------------------------------------------------------
# one job
# ----------------------------------------------------------------------------------------------------------

def _make_tracker(job: EvalJob):
    from ..tracking import tracker_from_spec  # imported here: workers pay for it only when they track

    config = {} if job.config.tau_px is None else {"tau_px": job.config.tau_px}
    return tracker_from_spec(job.tracker, flow=job.config.flow, config=config)


def _make_segmenter(name: str):
    """The segmenter by the library's one segmenter factory, or None for ``none``."""
    if name == "none":
        return None
    from ..segmentation import build_segmenter

    return build_segmenter(name, flag="--segmenter")


def _track_points(clip, job: EvalJob, query_full_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run one tracker over the clip from ``query_full_xy``.

    Returns
    -------
    positions_xy : (T, N, 2) float32, full-resolution pixels
    visible : (T, N) bool
    frame_seconds : (T,) float64, seconds (segmentation + tracking per frame)
    """
    scale = job.config.scale
    inside = points_inside(np.asarray(query_full_xy, np.float32), (clip.size_wh[1], clip.size_wh[0]))
    if not inside.all():
        raise InputError(f"clip {clip.name}: {int((~inside).sum())} query point(s) lie outside the "
                         f"{clip.size_wh[0]}x{clip.size_wh[1]} image, first at row {int(np.flatnonzero(~inside)[0])}")
    tracker = _make_tracker(job)
    segmenter = _make_segmenter(job.config.segmenter)
    # at a reduced scale a point on the outermost pixel centre maps up to half a work pixel outside
    # ((0 + 0.5) s - 0.5 < 0): clamp it onto the border pixel centre
    work_w, work_h = clip.work_size_wh(scale)
    rule = job.config.scale_rule
    query_xy = np.clip(clip.to_work_xy(query_full_xy, scale, rule=rule), 0.0,
                       [work_w - 1, work_h - 1]).astype(np.float32)
    from ..pipeline import run

    from ..segmentation.stage import SegmentationStage

    positions, visible, seconds = [], [], []
    # the left view alone: no depth, no prompts (EvalConfig.segmenter)
    segment = None if segmenter is None else SegmentationStage(segmenter, depth=None)
    try:
        for result in run(clip.frames(scale=scale), query_xy, tracker, segment=segment):
            seconds.append(result.segment_s + result.tracker_s)
            positions.append(result.step.positions_xy)
            visible.append(result.step.visible)
    finally:
        tracker.close()
    if len(positions) != clip.n_frames:
        raise InputError(f"clip {clip.name}: decoded {len(positions)} frames, the container says {clip.n_frames}")
    pos = clip.from_work_xy(np.stack(positions), scale, rule=rule)
    return pos, np.stack(visible), np.asarray(seconds, np.float64)


def run_job(job: EvalJob) -> dict[str, Any]:
    """Run one tracker on one clip and score it; returns the JSON-serialisable record.

    Parameters
    ----------
    job : EvalJob

    Returns
    -------
    dict
        ``status`` ("ok" or "failed"), ``error``, clip facts, ``stir`` and
        ``zero_motion`` (:class:`~amfst_cv.evaluation.stir_metrics.STIRClipScore` dicts),
        ``latency`` and ``frame_seconds``, ``dense`` (track metrics and the raw
        end errors of once-occluded points, or None).
    """
    if not isinstance(job, EvalJob):
        raise TypeError(f"job must be an EvalJob, got {type(job).__name__}")
    if job.config.opencv_threads:
        cv.setNumThreads(job.config.opencv_threads)
    record: dict[str, Any] = {"record_version": RECORD_VERSION, "clip": job.clip.name, "clip_key": job.clip.key,
                              "tracker": job.tracker, "fingerprint": job.config.fingerprint(job.tracker),
                              "config": job.config.to_dict()}
    started = time.perf_counter()
    try:
        clip = load_stir_clip(job.clip)
        positions, visible, frame_seconds = _track_points(clip, job, clip.start_xy)
        stir = score_stir_clip(positions[-1], clip.end_xy)
        zero = zero_motion_control(clip.start_xy, clip.end_xy)
        dense = None
        if job.config.dense_truth and clip.dense_truth is not None:
            dense = _score_dense(clip, job)
        stir3d = (_score_3d(clip, positions, job.config.disparity) if job.config.dense_truth
                  and clip.dense_truth is not None else None)
    except InputError as exc:
        record.update(status="failed", error=" ".join(str(exc).split()),
                      wall_seconds=time.perf_counter() - started)
        log.warning("clip %s, tracker %s failed: %s", job.clip.name, job.tracker, record["error"])
        return record
    stats = latency_stats(frame_seconds, config=job.config.latency)
    record.update(
        status="ok", error=None,
        n_frames=clip.n_frames, fps=clip.fps, size_wh=list(clip.size_wh), start_ms=clip.start_ms,
        end_ms=clip.end_ms, duration_s=clip.duration_s, n_start_points=int(clip.start_xy.shape[0]),
        n_end_points=int(clip.end_xy.shape[0]),
        end_visible_share=float(visible[-1].mean()),
        stir=stir.to_dict(), zero_motion=zero.to_dict(),
        # for STIR's official scorer (--stir-json): predictions in start-centre order and the truth, full resolution
        start_xy=clip.start_xy.tolist(), end_gt_xy=clip.end_xy.tolist(), end_xy=positions[-1].tolist(),
        latency=stats.to_dict(), frame_seconds=[float(s) for s in frame_seconds],
        dense=dense, stir3d=stir3d, wall_seconds=time.perf_counter() - started,
    )
    return record


def _score_3d(clip, positions_xy: np.ndarray, disparity: str) -> dict[str, Any] | None:
    """STIR's 3D protocol where the clip has depth truth (synthetic stereo clips), else None.

    ``positions_xy`` (T, N, 2) are the full-resolution tracks: their last frame is the prediction,
    the earlier ones feed the ``last_known`` lifting rule (:mod:`amfst_cv.evaluation.stir3d`).
    """
    from .stir3d import depth_truth, last_known_disparity, score_stir3d

    truth = depth_truth(clip.clip.dense_truth_path)
    if truth is None:
        return None
    last_left = last_right = None
    for last_left in clip.frames():
        pass
    for last_right in clip.frames(right=True):
        pass
    dense = None
    if disparity != "none":
        from ..stereo.disparity import build_disparity

        dense = build_disparity(disparity, None, flag=None)

    def last_known(rectifier) -> np.ndarray:  # a second pass over the clip, only when a point needs it
        return last_known_disparity(zip(clip.frames(), clip.frames(right=True)), rectifier, positions_xy[:-1])

    return score_stir3d(clip.calibration, clip.size_wh, last_left, last_right, positions_xy[-1], clip.start_xy,
                        clip.end_xy, truth, clip.n_frames, dense=dense, last_known=last_known)


def _score_dense(clip, job: EvalJob) -> dict[str, Any]:
    """Track the dense truth's points and score the tracks (synthetic clips)."""
    truth = clip.dense_truth
    positions, visible, _ = _track_points(clip, job, truth.tracks_xy[0])
    h_w = (clip.size_wh[1], clip.size_wh[0])
    metrics = track_metrics(positions, visible, truth.tracks_xy, truth.occluded, h_w)
    end_err = endpoint_errors(positions[-1], truth.tracks_xy[-1])
    end_vis = ~truth.occluded[-1]
    occ_once = once_occluded(truth.occluded[1:]) & end_vis
    return {"metrics": metrics.to_dict(),
            "end_errors_px": [float(v) for v in end_err[end_vis]],
            "occluded_end_errors_px": [float(v) for v in end_err[occ_once]]}


# ----------------------------------------------------------------------------------------------------------
# many jobs
# ----------------------------------------------------------------------------------------------------------

def _init_worker(opencv_threads: int) -> None:
    if opencv_threads:
        cv.setNumThreads(opencv_threads)


def _read_record(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read result {path}: {exc}") from exc


def load_records(out_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """All records under ``OUT/clips/``, sorted by file name."""
    folder = Path(out_dir) / CLIPS_DIR
    return [_read_record(p) for p in sorted(folder.glob("*.json"))]


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (strict JSON has no NaN/inf)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def _write_record(out_dir: Path, job: EvalJob, record: dict[str, Any]) -> None:
    atomic_write_text(result_path(out_dir, job), json.dumps(json_safe(record), indent=1, allow_nan=False) + "\n")


def _finished(out_dir: Path, job: EvalJob, *, other_settings_ok: bool = False) -> dict[str, Any] | None:
    """The stored record of ``job`` if it finished ``ok`` with the same settings, else None.

    A record made with other settings is an error unless ``other_settings_ok`` (then it is not reused).
    """
    path = result_path(out_dir, job)
    if not path.is_file():
        return None
    record = _read_record(path)
    if other_settings_ok and record.get("fingerprint") != job.config.fingerprint(job.tracker):
        return None
    if record.get("fingerprint") != job.config.fingerprint(job.tracker):
        raise InputError(f"{path} was made with other settings than this run (tracker {job.tracker}); "
                         f"use another --out folder or delete it")
    return record if record.get("status") == "ok" else None


def run_evaluation(
    data: str | os.PathLike | Sequence[STIRClip],
    trackers: Sequence[str],
    out_dir: str | os.PathLike,
    *,
    config: EvalConfig | None = None,
    workers: int = 1,
    dask_address: str | None = None,
    client: Any = None,
    on_record: Callable[[dict[str, Any], bool], None] | None = None,
    resume_from: Sequence[str | os.PathLike] = (),
) -> list[dict[str, Any]]:
    """Run every tracker on every clip, resuming finished jobs, and return all records.

    Parameters
    ----------
    data : path-like or sequence of STIRClip
        A STIR-layout root, or clips already discovered.
    trackers : sequence of str
        Tracker names (``chain``, ``mfst4``, ``amfst4``, ...), checked before any work.
    out_dir : path-like
        Output folder (records go to ``OUT/clips/``); created if needed.
    config : EvalConfig, optional
    workers : int
        Processes of the local pool (1 = in this process).
    dask_address : str, optional
        Address of a Dask scheduler (``tcp://host:8786``); overrides ``workers``.
    client : distributed.Client, optional
        An existing Dask client (e.g. on a ``LocalCluster``); overrides ``dask_address``.
    on_record : callable, optional
        ``on_record(record, reused)`` after each job (progress bars; ``reused``
        is True for a record loaded from a previous run).
    resume_from : sequence of path-like
        Earlier runs' folders (holding ``clips/``) whose ``ok`` records made with the same settings
        are reused and copied into ``OUT/clips/``; records made with other settings there are not
        reused (the command line stages a run in a new folder and resumes from the one it replaces).

    Returns
    -------
    list of dict
        Records in (clip, tracker) order.
    """
    from ..tracking import parse_tracker_spec

    config = config or EvalConfig()
    trackers = list(trackers)
    if not trackers:
        raise InputError("no tracker given")
    if len(set(trackers)) != len(trackers):
        raise InputError(f"trackers are listed twice: {', '.join(trackers)}")
    for spec in trackers:
        try:
            parse_tracker_spec(spec)
        except ValueError as exc:
            raise InputError(str(exc)) from exc
    if config.segmenter != "none":
        _make_segmenter(config.segmenter)  # fail now, not in every job
    if config.disparity != "none":
        from ..stereo.disparity import build_disparity

        build_disparity(config.disparity, None, flag=None)  # fail now, not in every 3D job
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    clips = discover_stir_clips(data) if isinstance(data, (str, os.PathLike)) else list(data)
    out = Path(out_dir)
    (out / CLIPS_DIR).mkdir(parents=True, exist_ok=True)

    jobs = [EvalJob(clip, spec, config) for clip in clips for spec in trackers]
    records: dict[str, dict[str, Any]] = {}
    todo = []
    for job in jobs:
        done = _finished(out, job)
        for earlier in resume_from:
            if done is not None:
                break
            done = _finished(Path(earlier), job, other_settings_ok=True)
            if done is not None:
                _write_record(out, job, done)
        if done is not None:
            records[job.key] = done
            if on_record:
                on_record(done, True)
        else:
            todo.append(job)
    log.info("%d jobs, %d already done, %d to run", len(jobs), len(jobs) - len(todo), len(todo))

    def finish(job: EvalJob, record: dict[str, Any]) -> None:
        record = json_safe(record)
        _write_record(out, job, record)
        records[job.key] = record
        if on_record:
            on_record(record, False)

    if todo:
        map_jobs(run_job, todo, finish, workers=workers, dask_address=dask_address, client=client,
                 opencv_threads=config.opencv_threads,
                 key=lambda job: f"amfst-eval-{job.key}-{job.config.fingerprint(job.tracker)}")
    return [records[job.key] for job in jobs]


def map_jobs(fn: Callable[[Any], Any], jobs: Sequence[Any], finish: Callable[[Any, Any], None], *, workers: int = 1,
             dask_address: str | None = None, client: Any = None, opencv_threads: int = 1,
             key: Callable[[Any], str] | None = None) -> None:
    """Call ``finish(job, fn(job))`` for every job, in the order jobs finish (the one pool of ``amfst``).

    ``fn`` (a module-level function) and the jobs must pickle. ``client``/``dask_address``: on Dask
    (``key(job)`` names a task; pure=False); else ``workers == 1`` runs in this process, one job after
    the other, and ``workers > 1`` in a ``spawn`` process pool whose workers call
    ``cv.setNumThreads(opencv_threads)`` first. An exception ``fn`` raises stops the run (pending jobs
    are cancelled): a job that may fail returns its failure instead.
    """
    jobs = list(jobs)
    if client is not None or dask_address is not None:
        _run_dask(jobs, finish, client=client, address=dask_address, fn=fn, key=key)
    elif workers == 1:
        for job in jobs:
            finish(job, fn(job))
    else:
        _run_pool(jobs, finish, workers=workers, opencv_threads=opencv_threads, fn=fn)


def _run_pool(jobs: list, finish, *, workers: int, opencv_threads: int, fn=run_job) -> None:
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                                initializer=_init_worker, initargs=(opencv_threads,)) as pool:
        futures = {pool.submit(fn, job): job for job in jobs}
        try:
            for future in concurrent.futures.as_completed(futures):
                finish(futures[future], future.result())
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def _run_dask(jobs: list, finish, *, client=None, address: str | None = None, fn=run_job, key=None) -> None:
    try:
        import distributed
    except ImportError as exc:
        raise MissingDependencyError("--dask needs Dask distributed: pip install 'amfst_cv[dask]' "
                                     "(dask[distributed])") from exc
    own = client is None
    if own:
        try:
            client = distributed.Client(address)
        except OSError as exc:
            raise InputError(f"cannot connect to the Dask scheduler at {address}: {exc}") from exc
    try:
        futures = {client.submit(fn, job, key=None if key is None else key(job), pure=False): job for job in jobs}
        try:
            for future in distributed.as_completed(list(futures)):
                finish(futures[future], future.result())
        except BaseException:
            client.cancel(list(futures))
            raise
    finally:
        if own:
            client.close()
