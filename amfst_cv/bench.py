"""Latency and memory benchmark of the trackers on synthetic clips (``amfst bench``).

For every image size and point count a synthetic clip
(:class:`~amfst_cv.synth.SyntheticClip`, the benchmark preset with zoom,
lighting change and instrument passes) is rendered once and held in memory;
then every tracker runs over it, in turn, ``repeats`` times (interleaved, so a
change of machine load hits every tracker alike). Per row it reports:

latency (timed passes, no memory tracing)
    wall time of each ``tracker.track`` call; median, mean, P95 and P99 over
    the frames after the first ``skip_frames`` (STIR's convention,
    :mod:`amfst_cv.evaluation.latency`), pooled over the repeats; frames/s
    = 1000 / median. ``min_ms`` and ``p05_ms`` (JSON only) are the fastest
    frames: on a shared machine, the closest to the uncontended time. ``cpu_ms`` is the process CPU time per frame (median; all
    threads), which is much less sensitive than wall time to other programs
    sharing the machine.
flow time and overhead
    ``flow_ms``: median of :attr:`Step.flow_seconds` (wall time inside the
    backend's ``prepare`` and ``track``); ``overhead_share`` =
    ``1 - sum(flow) / sum(frame)``: the share of the frame time spent in
    everything else (the manager: candidate bookkeeping, EPE, masks, the
    frame-set search, guesses, validation).
frames of features held
    ``len(Step.memory_frames)`` at the last frame, the peak over the run, and
    the bytes of those features (``numpy`` ``nbytes``).
memory (a separate pass with :mod:`tracemalloc`)
    ``traced_peak_mib``: peak of the memory allocated through Python's
    allocators *during the tracker's run* (numpy arrays included: features,
    positions, matrices, steps; the clip's frames were allocated before and
    are not counted; OpenCV's internal buffers, e.g. the pyramids built inside
    ``calcOpticalFlowPyrLK``, are not traced). ``maxrss_mib``: the process's
    resident-set high-water mark after the row (``resource.getrusage``,
    ``ru_maxrss``): everything (interpreter, libraries, the rendered clips),
    monotone over the process, so it is an upper bound, not a per-row figure.

This is a tool: timings depend on the machine and on what else runs on it.
"""
from __future__ import annotations

import dataclasses
import gc
import logging
import os
import resource
import sys
import time
import tracemalloc
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from .config import Config, check_choice, parse_key_value
from .evaluation.latency import LatencyConfig, latency_stats
from .errors import InputError

__all__ = ["BenchConfig", "BenchVariant", "parse_variant", "BENCH_TRACKERS", "BENCH_POINTS", "BENCH_SIZES", "parse_sizes", "render_bench_clip",
           "run_bench", "format_table", "environment"]

log = logging.getLogger(__name__)

#: Default rows (issue 7 / SPEC 9).
BENCH_TRACKERS = ("chain", "chain+fb", "mfst4", "mfst7", "amfst3", "amfst4", "amfst5", "amfst6", "amfst7")
BENCH_POINTS = (256, 1024, 4096)
BENCH_SIZES = ((640, 512), (1280, 1024))
_MIB = 1024.0 * 1024.0
#: ``ru_maxrss`` unit: kibibytes on Linux, bytes on macOS.
_MAXRSS_UNIT = 1.0 if sys.platform == "darwin" else 1024.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class BenchConfig(Config):
    """How the benchmark runs.

    Attributes
    ----------
    n_frames : int
        Frames per clip (the first is the query frame, not timed).
    seed : int
        Seed of the synthetic clips.
    skip_frames : int
        Leading tracked frames left out of the latency statistics.
    repeats : int
        Timed passes per tracker, interleaved over the trackers.
    memory_pass : bool
        Also run each tracker once under ``tracemalloc`` for its peak memory.
    interleave : {"pass", "frame"}
        ``pass``: each tracker runs its whole pass over the clip in turn.
        ``frame``: every tracker of a repeat steps through the clip together,
        one frame each in turn (the order rotating every frame), so a load
        that comes and goes for seconds hits all of them alike; the way to
        compare settings whose cost differs by a few per cent.
    """

    n_frames: int = 60
    seed: int = 100
    skip_frames: int = 15
    repeats: int = 1
    memory_pass: bool = True
    interleave: str = "pass"

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name, low in (("n_frames", 2), ("seed", 0), ("skip_frames", 0), ("repeats", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{owner}.{name} must be an int >= {low}, got {value!r}")
        if self.skip_frames >= self.n_frames - 1:
            raise ValueError(f"{owner}.skip_frames ({self.skip_frames}) must be < n_frames - 1 "
                             f"({self.n_frames - 1} tracked frames)")
        if not isinstance(self.memory_pass, bool):
            raise ValueError(f"{owner}.memory_pass must be a bool, got {self.memory_pass!r}")
        check_choice(owner, "interleave", self.interleave, ("pass", "frame"))


def parse_sizes(text: str) -> list[tuple[int, int]]:
    """``"640x512,1280x1024"`` -> ``[(640, 512), (1280, 1024)]`` (width x height, pixels).

    Raises
    ------
    InputError
        A size that is not ``WxH`` with integers >= 32.
    """
    sizes = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        w, sep, h = item.lower().partition("x")
        if not sep or not w.isdigit() or not h.isdigit() or int(w) < 32 or int(h) < 32:
            raise InputError(f"size {item!r} is not WIDTHxHEIGHT with both >= 32 pixels (e.g. 640x512)")
        sizes.append((int(w), int(h)))
    if not sizes:
        raise InputError("no image size given (e.g. --sizes 640x512)")
    return sizes


def render_bench_clip(size_wh: tuple[int, int], n_points: int, *, n_frames: int, seed: int) -> tuple[list, np.ndarray]:
    """Render a benchmark clip.

    Returns
    -------
    frames : list of numpy.ndarray, each (H, W, 3) uint8 BGR
    query_xy : numpy.ndarray, shape (N, 2), float32, pixels
    """
    from .synth import SynthConfig, SyntheticClip

    cfg = SynthConfig.default(seed=seed, n_frames=n_frames, width_px=size_wh[0], height_px=size_wh[1],
                              n_points=n_points)
    clip = SyntheticClip(cfg)
    return list(clip.frames()), clip.query_xy


def _features_nbytes(tracker) -> int:
    total = 0
    for f in tracker.memory.frames:
        features = tracker.memory[f].features
        arrays = features if isinstance(features, (tuple, list)) else [features]
        total += sum(int(getattr(a, "nbytes", 0)) for a in arrays)
    return total


def _timed_passes(makes: Sequence[Callable[[], Any]], frames: Sequence[np.ndarray], query_xy: np.ndarray,
                  befores: Sequence[Callable[[], None]]) -> list[dict]:
    """One timed pass of each tracker over ``frames``, stepped together: frame by frame, each tracker in turn
    (the order rotating every frame); ``befores[i]()`` runs before each of tracker ``i``'s steps."""
    from .pipeline import run

    trackers = [make() for make in makes]
    streams = [run(frames, query_xy, tracker) for tracker in trackers]
    out = [{"wall": [], "cpu": [], "flow": [], "step": None} for _ in trackers]
    try:
        for index in range(len(frames)):
            shift = index % len(trackers)
            for i in list(range(shift, len(trackers))) + list(range(shift)):
                befores[i]()
                result = next(streams[i])
                out[i]["step"] = result.step
                if result.index == 0:
                    continue  # the init frame has no tracking to time
                out[i]["wall"].append(result.tracker_s)
                out[i]["cpu"].append(result.tracker_cpu_s)
                out[i]["flow"].append(result.flow_s)
        return [{"wall": o["wall"], "cpu": o["cpu"], "flow": o["flow"], "held": len(o["step"].memory_frames),
                 "peak_held": tracker.memory.peak_frames, "features_bytes": _features_nbytes(tracker),
                 "flow_calls": o["step"].flow_calls} for o, tracker in zip(out, trackers)]
    finally:
        for stream in streams:
            stream.close()
        for tracker in trackers:
            tracker.close()


def _memory_pass(make: Callable[[], Any], frames: Sequence[np.ndarray], query_xy: np.ndarray) -> float:
    """Peak traced allocation (bytes) while the tracker runs over ``frames``."""
    gc.collect()
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        from .pipeline import run

        tracker = make()
        try:
            for _ in run(frames, query_xy, tracker):
                pass
        finally:
            tracker.close()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return float(peak - base)


@dataclasses.dataclass(frozen=True)
class BenchVariant:
    """A named setting compared against others in the same run (interleaved).

    Attributes
    ----------
    name : str
        Label of the rows.
    tracker_config : dict
        :class:`~amfst_cv.tracking.TrackerConfig` fields over the run's base.
    flow_config : dict
        :class:`~amfst_cv.flow.lk.LKConfig` fields over the run's base.
    cv_threads : int or None
        ``cv.setNumThreads`` during this variant's passes (None = leave as is).
    """

    name: str
    tracker_config: dict = dataclasses.field(default_factory=dict)
    flow_config: dict = dataclasses.field(default_factory=dict)
    cv_threads: int | None = None


def parse_variant(text: str) -> BenchVariant:
    """``"NAME:KEY=VALUE,KEY=VALUE"`` -> :class:`BenchVariant`.

    Keys are TrackerConfig fields, ``lk.FIELD`` for LKConfig fields, or
    ``cv_threads``; values are JSON (else strings). ``"base"`` (no colon) is the
    run's base setting.

    Raises
    ------
    InputError
        Malformed text.
    """
    name, sep, body = text.partition(":")
    name = name.strip()
    if not name:
        raise InputError(f"variant {text!r} has no name (NAME:KEY=VALUE,...)")
    tracker, flow, threads = {}, {}, None
    for item in filter(None, (i.strip() for i in body.split(","))) if sep else ():
        key, value = parse_key_value(item, what=f"variant {name!r}")
        if key == "cv_threads":
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise InputError(f"variant {name!r}: cv_threads must be an int >= 0, got {value!r}")
            threads = value
        elif key.startswith("lk."):
            flow[key[3:]] = value
        else:
            tracker[key] = value
    return BenchVariant(name, tracker, flow, threads)


def run_bench(trackers: Sequence[str] = BENCH_TRACKERS, points: Sequence[int] = BENCH_POINTS,
              sizes: Sequence[tuple[int, int]] = BENCH_SIZES, *, config: BenchConfig | None = None,
              tracker_config: Mapping[str, Any] | None = None, flow_config: Mapping[str, Any] | None = None,
              variants: Sequence[BenchVariant] | None = None,
              on_row: Callable[[dict], None] | None = None,
              on_frames: Callable[[int], None] | None = None) -> list[dict]:
    """Run the benchmark and return one row per (size, points, variant, tracker).

    Parameters
    ----------
    trackers : sequence of str
        Tracker names (``chain``, ``chain+fb``, ``mfst4``, ``amfst4``, ...).
    points : sequence of int
        Point counts.
    sizes : sequence of (int, int)
        Image sizes ``(width, height)``, pixels.
    config : BenchConfig, keyword-only
    tracker_config : mapping, keyword-only
        Base :class:`~amfst_cv.tracking.TrackerConfig` fields (e.g. ``{"workers": 2}``).
    flow_config : mapping, keyword-only
        Base :class:`~amfst_cv.flow.lk.LKConfig` fields.
    variants : sequence of BenchVariant, keyword-only
        Settings to compare over the base; their passes are interleaved with
        every tracker's (default: the base alone, named ``base``).
    on_row : callable, keyword-only
        Called with each finished row (progress reporting).
    on_frames : callable, keyword-only
        Called with the number of frames each pass has processed.

    Returns
    -------
    list of dict
        JSON-serialisable rows; see the module docstring for the fields.
    """
    import cv2 as cv

    from .flow.lk import LKConfig
    from .tracking import TrackerConfig, parse_tracker_spec, tracker_from_spec

    config = config or BenchConfig()
    variants = list(variants) if variants else [BenchVariant("base")]
    if len({v.name for v in variants}) != len(variants):
        raise InputError("variant names must be distinct")
    settings = {}
    try:
        for spec in trackers:
            parse_tracker_spec(spec)
        for v in variants:
            tcfg = TrackerConfig.from_dict({**dict(tracker_config or {}), **v.tracker_config})
            fcfg = {**dict(flow_config or {}), **v.flow_config}
            settings[v.name] = (tcfg, LKConfig.from_dict(fcfg) if fcfg else None, v.cv_threads)
    except (TypeError, ValueError) as exc:
        raise InputError(str(exc)) from exc
    for n in points:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise InputError(f"point count must be an int >= 1, got {n!r}")
    default_threads = cv.getNumThreads()
    jobs = [(v.name, spec) for v in variants for spec in trackers]
    # each job's OpenCV threads, set before each of its steps; "pass" runs one job at a time, "frame" all together
    set_threads = {job: (lambda threads=settings[job[0]][2]: cv.setNumThreads(
        default_threads if threads is None else threads)) for job in jobs}
    groups = [[job] for job in jobs] if config.interleave == "pass" else [jobs]
    rows = []
    for size in sizes:
        for n_points in points:
            t0 = time.perf_counter()
            frames, query = render_bench_clip(size, n_points, n_frames=config.n_frames, seed=config.seed)
            log.info("rendered %dx%d, %d points, %d frames in %.1f s", size[0], size[1], n_points, len(frames),
                     time.perf_counter() - t0)
            makers = {(name, spec): (lambda name=name, spec=spec: tracker_from_spec(
                spec, config=settings[name][0], flow_config=settings[name][1])) for name, spec in jobs}
            timed: dict[tuple[str, str], list[dict]] = {job: [] for job in jobs}
            load_before = os.getloadavg()
            for _ in range(config.repeats):
                for group in groups:
                    try:
                        passes = _timed_passes([makers[job] for job in group], frames, query,
                                               [set_threads[job] for job in group])
                    finally:
                        cv.setNumThreads(default_threads)
                    for job, one in zip(group, passes):
                        timed[job].append(one)
                        if on_frames is not None:
                            on_frames(len(frames) - 1)
            load_after = os.getloadavg()
            for job in jobs:
                passes = timed[job]
                keep = slice(config.skip_frames, None)
                wall = np.concatenate([np.asarray(p["wall"])[keep] for p in passes])
                cpu = np.concatenate([np.asarray(p["cpu"])[keep] for p in passes])
                flow = np.concatenate([np.asarray(p["flow"])[keep] for p in passes])
                stats = latency_stats(wall, config=LatencyConfig(skip_frames=0))  # already skipped per pass
                row = {
                    "tracker": job[1], "variant": job[0], "points": n_points, "size": f"{size[0]}x{size[1]}",
                    "frames": config.n_frames, "timed_frames": int(wall.size), "repeats": config.repeats,
                    "median_ms": stats.median_ms, "mean_ms": stats.mean_ms, "p95_ms": stats.p95_ms,
                    "p99_ms": stats.p99_ms, "fps": 1000.0 / stats.median_ms,
                    "min_ms": float(wall.min() * 1e3), "p05_ms": float(np.percentile(wall, 5) * 1e3),
                    "cpu_ms": float(np.median(cpu) * 1e3),
                    "flow_ms": float(np.median(flow) * 1e3),
                    "overhead_share": float(1.0 - flow.sum() / wall.sum()),
                    "flow_calls": passes[-1]["flow_calls"],
                    "frames_held": passes[-1]["held"], "peak_frames_held": passes[-1]["peak_held"],
                    "features_mib": passes[-1]["features_bytes"] / _MIB,
                    "traced_peak_mib": None, "maxrss_mib": None,
                    "loadavg_1min": [round(load_before[0], 2), round(load_after[0], 2)],
                }
                if config.memory_pass:
                    row["traced_peak_mib"] = _memory_pass(makers[job], frames, query) / _MIB
                    if on_frames is not None:
                        on_frames(len(frames) - 1)
                row["maxrss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * _MAXRSS_UNIT / _MIB
                rows.append(row)
                if on_row is not None:
                    on_row(row)
            del frames
    return rows


def environment() -> dict:
    """What the numbers depend on: CPUs, OpenCV's thread pool, load, versions."""
    import cv2 as cv

    from . import __version__

    return {"amfst_cv": __version__, "opencv": cv.__version__, "numpy": np.__version__,
            "cpu_count": os.cpu_count(), "opencv_threads": cv.getNumThreads(),
            "loadavg": [round(v, 2) for v in os.getloadavg()], "python": sys.version.split()[0]}


def format_table(rows: Iterable[dict]) -> str:
    """Markdown table of benchmark rows."""
    header = ("tracker", "variant", "points", "size", "med ms", "P95 ms", "P99 ms", "fps", "cpu ms", "flow ms", "overhead %",
              "calls", "held", "feat MiB", "traced MiB", "maxrss MiB")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]

    def mib(v):
        return "-" if v is None else f"{v:.1f}"

    for r in rows:
        lines.append(f"| {r['tracker']} | {r.get('variant', 'base')} | {r['points']} | {r['size']} | {r['median_ms']:.1f} | {r['p95_ms']:.1f} | "
                     f"{r['p99_ms']:.1f} | {r['fps']:.1f} | {r['cpu_ms']:.1f} | {r['flow_ms']:.1f} | "
                     f"{100 * r['overhead_share']:.1f} | {r['flow_calls']} | {r['frames_held']} | "
                     f"{r['features_mib']:.1f} | {mib(r['traced_peak_mib'])} | {mib(r['maxrss_mib'])} |")
    return "\n".join(lines)
