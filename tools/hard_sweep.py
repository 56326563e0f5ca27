#!/usr/bin/env python3
"""Robustness sweeps on hard_v1-style clips: one condition at a time from none to extreme, instruments always present.

The clips are drawn like ``../shared/bench/hard_v1/make_hard.py`` (its building
blocks imported from ``../shared``, never copied): this render loop draws its
parameter dict from the seed, call for call, and lets a condition override one
entry. The base clip is the three instrument passes with make_hard's mild
breathing, drift, pan, pushes and vignette (zoom 1, roll 0, no smoke, jolt,
spots or exposure jump; the drawn dwell); no override gives make_hard's clip.
Each clip is rendered once, tracked by every tracker and scored by hard_v1's
``score.py`` at the last frame: δ_avg, once-occluded MEE, false-hidden %.

Units: the parameters and overrides are at make_hard's scale (px of its 512-px
frame, frames of its 300). A clip is rendered at ``size_px`` over
``n_frames * (1 + drop)`` frames, the schedule (passes, dwell, smoke, jolt,
exposure jump) scaled to that length. As in make_hard, camera, drift, light and
speculars span the clip while breathing, pushes, flicker and haze keep their
periods in frames, so dropped frames speed those up per tracked frame (as
tools/sweep.py's ``drop``). make_hard's functions read its globals ``T`` and
``SIZE``: :func:`render_clip` sets them for the clip, then restores them (not
thread-safe). Writes ``hard_sweep.json`` (after each clip) and
``hard_sweep.png``; ``--noise-seeds N`` renders one clip with N sensor noises
instead and prints each tracker's δ_avg per noise and its spread.

Usage::

    python tools/hard_sweep.py --out /tmp/hs [--conditions zoom roll ...] [--seeds 3] [--seed0 500]
        [--trackers chain mfst4 mfst7 amfst4 amfst7] [--set KEY=VALUE ...] [--override KNOB=VALUE ...]
        [--frames 150] [--size 384]
    python tools/hard_sweep.py --out /tmp/hs --noise-seeds 5 [--seed0 500]   # stability of the full hard clip
    python tools/hard_sweep.py --out /tmp/hs --replot /tmp/hs_a/hard_sweep.json /tmp/hs_b/hard_sweep.json
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import functools
import importlib.util
import json
import math
import sys
import time
import warnings
from pathlib import Path

import cv2 as cv
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_core import parse_settings  # noqa: E402
from eval_hard_v1 import HARD_V1, end_scores, load_scorer, track_frames  # noqa: E402
from sweep import _plot, print_table  # noqa: E402

MAKE_HARD = HARD_V1 / "make_hard.py"  # REPO.parent / "shared" / "bench" / "hard_v1" / "make_hard.py"
REF_SIZE_PX, REF_FRAMES = 512, 300  # make_hard's SIZE and T: the scale of the parameter dict
MIN_EVENT_FRAMES = 3  # an event lasts at least this many rendered frames, so a short clip still shows it
# make_hard's render-loop constants, named here (its values, at its scale)
SMOKE_FRAMES, JOLT_FRAMES = 30, 12  # durations
QUERY_STEP_PX, CORNER_BLOCK, CORNER_PERCENTILE = 24, 7, 30  # query grid: step, min-eigenvalue filter
INVERSE_ITERATIONS = 6  # fixed-point steps inverting the displacement
FLICKER, FLICKER_PERIOD = 0.05, 37.0  # global brightness ripple, relative and frames
HAZE_LEVEL, HAZE_X_PX, HAZE_T_FRAMES = 200.0, 60.0, 5.0  # smoke colour, its ripple in x (px) and time (frames)
NOISE_SIGMA = 2.5  # sensor noise, grey levels
OCCLUDING_ALPHA = 0.5  # a point is hidden under an instrument alpha above this
PASS_MARGIN_PX = 10  # an instrument pass starts and ends this far outside the frame
# this tool's own additions
EXPOSURE_T0, EXPOSURE_FRAMES = 125, 20  # the exposure jump: start and length, frames of 300
SPOT_RANGES = ((80, 430), (80, 430), (6, 14), (0, 6.28))  # make_hard's spot draw: x, y, radius px, phase
NOISE_STREAM, SPOT_STREAM = 1, 2  # seed streams of the default sensor noise and of spots beyond make_hard's five

#: condition -> (override key, severities from none to extreme, unit); the lists hold the limits the targets
#: name (zoom 1.6, roll 25 deg, smoke 0.6, jolt 25 px)
CONDITIONS: dict[str, tuple[str, tuple, str]] = {
    "zoom": ("zoom", (1.0, 1.2, 1.4, 1.6, 1.7), "final zoom x"),
    "roll": ("roll_deg", (0.0, 8.0, 16.0, 25.0, 30.0), "deg (the drawn sign)"),
    "dwell": ("dwell_frames", (0, 20, 45, 65, 90), "frames of 300 the first pass rests"),
    "smoke": ("smoke", (0.0, 0.2, 0.4, 0.6, 0.7), "peak alpha"),
    "jolt": ("jolt_px", (0.0, 8.0, 16.0, 25.0, 30.0), "px of 512, with its motion blur"),
    "specular": ("spots", (0, 2, 5, 8, 10), "spots"),
    "exposure": ("exposure_jump", (0.0, 0.1, 0.2, 0.35, 0.5), "relative gain step"),
    "drop": ("drop", (0, 1, 2, 3), "frames dropped between tracked frames"),
}
KNOBS = tuple(v[0] for v in CONDITIONS.values())
#: the sweep's base clip: instruments and make_hard's mild motion and light, no hard condition
BASE = {"zoom": 1.0, "roll_deg": 0.0, "smoke": 0.0, "jolt_px": 0.0, "spots": 0, "exposure_jump": 0.0, "drop": 0}


@functools.lru_cache(maxsize=1)
def load_make_hard():
    """make_hard.py as a module, imported from ``../shared`` (FileNotFoundError when absent)."""
    if not MAKE_HARD.exists():
        raise FileNotFoundError(f"hard_v1 generator not found at {MAKE_HARD}")
    spec = importlib.util.spec_from_file_location("hard_v1_make_hard", MAKE_HARD)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if (module.SIZE, module.T) != (REF_SIZE_PX, REF_FRAMES):
        raise RuntimeError(f"make_hard has SIZE {module.SIZE}, T {module.T}; this tool expects its scale "
                           f"{REF_SIZE_PX}, {REF_FRAMES}")
    return module


@contextlib.contextmanager
def _module_globals(mh, n_frames: int, size_px: int):
    """Set make_hard's globals ``T`` and ``SIZE`` for one clip, restore them after."""
    saved = mh.T, mh.SIZE
    mh.T, mh.SIZE = n_frames, size_px
    try:
        yield
    finally:
        mh.T, mh.SIZE = saved


@functools.lru_cache(maxsize=8)
def _texture(tex_n: int, size_px: int) -> np.ndarray:
    """make_hard's inpainted tissue, (size_px, size_px, 3) float32 BGR; call inside :func:`_module_globals`."""
    mh = load_make_hard()
    assert mh.SIZE == size_px, "the texture follows make_hard.SIZE"
    tex = mh.tissue_texture(tex_n).astype(np.float32)
    tex.flags.writeable = False  # cached: shared by every clip of this texture
    return tex


def draw_params(seed: int) -> dict:
    """make_hard's parameters for ``seed``: its generator calls in its order, its units (px of 512, frames of 300).

    The texture and instrument frames are chosen as make_hard's ``--seed`` does. The
    result is JSON-able; ``"passes"`` holds the three instrument passes, ``"exposure_jump"``
    (this tool's, 0 as in make_hard) the gain step.
    """
    pick = np.random.default_rng(seed)
    tex_n = int(pick.integers(561, 597))  # the CholecSeg8k frames with a grasper mask
    inst_ns = [int(n) for n in pick.choice([n for n in range(561, 597) if n != tex_n], 2, replace=False)]
    rng = np.random.default_rng(seed)

    def u(lo, hi):
        return float(rng.uniform(lo, hi))

    def sign():
        return float(rng.choice([-1, 1]))

    def ri(lo, hi):
        return int(rng.integers(lo, hi))

    p = {"seed": seed, "tex_n": tex_n, "inst_ns": inst_ns,  # make_hard's draw, call for call, from here on
         "breath_amp": u(0.025, 0.04), "breath_period": u(35, 55), "drift": [sign() * u(35, 55), u(-35, 35)],
         "zoom": u(1.3, 1.45), "roll_deg": sign() * u(10, 16), "pan": [sign() * u(30, 50), u(-30, 30)],
         "light_dx": u(80, 160), "light_dy": u(60, 140), "vignette": u(0.45, 0.65), "tint": u(0.1, 0.18),
         "pushes": [[u(100, 412), u(100, 412), u(-18, 18), u(-18, 18), u(40, 90), u(25, 60), u(0, 6.28)]
                    for _ in range(4)],
         "spots": [[u(*r) for r in SPOT_RANGES] for _ in range(5)],
         "smoke": [ri(150, 190), u(0.35, 0.55)], "shake": [ri(200, 240), u(10, 16)]}
    p["cut_scales"] = [u(1.5, 2.0) for _ in inst_ns]
    plan = [(ri(10, 20), ri(70, 90), ri(35, 55), 0), (ri(40, 60), ri(100, 120), 0, 1),
            (ri(190, 205), ri(250, 270), ri(15, 30), 1)]
    p["passes"] = [{"t_in": t_in, "t_out": t_out, "dwell": dwell, "cut": k, "ltr": bool(rng.integers(0, 2)),
                    "y": u(140, 380)} for t_in, t_out, dwell, k in plan]
    p["exposure_jump"] = 0.0
    return p


def apply_overrides(params: dict, overrides: dict) -> dict:
    """A copy of ``params`` with the severity knobs of ``overrides`` (keys of :data:`KNOBS` except ``drop``).

    ``zoom`` final zoom; ``roll_deg`` roll amplitude (the drawn sign kept);
    ``dwell_frames`` rest of the first pass (frames of 300); ``smoke`` peak alpha;
    ``jolt_px`` shake amplitude (px of 512, 0: no jolt nor blur); ``spots`` number
    of specular spots (make_hard's five first, more drawn alike from their own
    stream); ``exposure_jump`` relative gain step. 0 switches a condition off.
    """
    unknown = set(overrides) - set(KNOBS) - {"drop"}
    if unknown:
        raise ValueError(f"unknown override(s) {sorted(unknown)}; known: {', '.join(KNOBS)}")
    if any(not isinstance(v, (int, float)) or isinstance(v, bool) or v < 0 for v in overrides.values()):
        raise ValueError(f"overrides must be numbers >= 0, got {overrides}")
    if any(not isinstance(overrides.get(k, 0), int) for k in ("spots", "drop")):
        raise ValueError(f"spots and drop must be ints, got {overrides}")
    p = copy.deepcopy(params)
    o = overrides
    p["zoom"] = float(o.get("zoom", p["zoom"]))
    p["roll_deg"] = math.copysign(float(o.get("roll_deg", abs(p["roll_deg"]))), p["roll_deg"])
    p["passes"][0]["dwell"] = o.get("dwell_frames", p["passes"][0]["dwell"])
    p["smoke"][1] = float(o.get("smoke", p["smoke"][1]))
    p["shake"][1] = float(o.get("jolt_px", p["shake"][1]))
    p["exposure_jump"] = float(o.get("exposure_jump", p["exposure_jump"]))
    if "spots" in o:
        n = int(o["spots"])
        more = np.random.default_rng([p["seed"], SPOT_STREAM])
        extra = [[float(more.uniform(*r)) for r in SPOT_RANGES] for _ in range(max(0, n - len(p["spots"])))]
        p["spots"] = (p["spots"] + extra)[:n]
    return p


def _window(t0_ref: float, frames_ref: float, scale: float) -> tuple[float, float]:
    """Start and length (rendered frames) of an event given in frames of 300."""
    return t0_ref * scale, max(float(MIN_EVENT_FRAMES), frames_ref * scale)


def render_clip(seed: int, *, overrides: dict, n_frames: int = 150, size_px: int = 384, noise_seed=None):
    """Render one hard_v1-style clip in memory with its exact ground truth.

    Parameters
    ----------
    seed : int
        Draws the scene as make_hard does (:func:`draw_params`).
    overrides : dict, keyword-only
        Severity knobs (:func:`apply_overrides`) and ``drop``: frames dropped
        between tracked frames (``n_frames * (1 + drop)`` are drawn, every
        ``(drop + 1)``-th frame and its truth kept). ``{}``: make_hard's clip.
    n_frames : int, keyword-only
        Frames returned.
    size_px : int, keyword-only
        Frame side, px (texture and query grid follow it).
    noise_seed : int or None, keyword-only
        Seed of the sensor noise's own generator (default: derived from ``seed``).

    Returns
    -------
    frames : list of (size_px, size_px, 3) uint8 BGR arrays, n_frames of them
    tracks_xy : (n_frames, N, 2) float32, px
    occluded : (n_frames, N) bool
        Under an instrument alpha > 0.5 or outside the view (make_hard's truth).
    query_xy : (N, 2) float32, px
        The points in frame 0 (``tracks_xy[0]``).
    """
    overrides = dict(overrides)
    drop = int(overrides.pop("drop", 0))
    p = apply_overrides(draw_params(seed), overrides)
    mh = load_make_hard()
    t_len = n_frames * (1 + drop)
    s, ts = size_px / REF_SIZE_PX, t_len / REF_FRAMES
    noise = np.random.default_rng(noise_seed if noise_seed is not None else [seed, NOISE_STREAM])
    motion = {**p, "drift": [d * s for d in p["drift"]], "pan": [d * s for d in p["pan"]],
              "light_dx": p["light_dx"] * s, "light_dy": p["light_dy"] * s,
              "pushes": [[cx * s, cy * s, ax * s, ay * s, sig * s, per, ph] for cx, cy, ax, ay, sig, per, ph in p["pushes"]]}
    frames, tracks, occ = [], [], []
    with _module_globals(mh, t_len, size_px):
        tex = _texture(p["tex_n"], size_px)
        cuts = [mh.instrument_cutout(n, scale=sc * s) for n, sc in zip(p["inst_ns"], p["cut_scales"])]
        passes = []
        for q in p["passes"]:
            rgb, a = cuts[q["cut"] % len(cuts)]
            ih, iw = a.shape
            xs, xe = -iw - PASS_MARGIN_PX * s, size_px + PASS_MARGIN_PX * s
            if not q["ltr"]:
                xs, xe, rgb, a = xe, xs, rgb[:, ::-1].copy(), a[:, ::-1].copy()
            passes.append({"t_in": q["t_in"] * ts, "t_out": q["t_out"] * ts, "dwell": q["dwell"] * ts, "xs": xs,
                           "xe": xe, "y": q["y"] * s - ih / 2, "rgb": rgb.astype(np.float32), "a": a})
        step = QUERY_STEP_PX * s
        g = np.arange(step, size_px - step + 1, step, dtype=np.float32)
        q_tex = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
        eig = cv.cornerMinEigenVal(cv.cvtColor(tex.astype(np.uint8), cv.COLOR_BGR2GRAY), CORNER_BLOCK)
        q_tex = q_tex[eig[q_tex[:, 1].astype(int), q_tex[:, 0].astype(int)] > np.percentile(eig, CORNER_PERCENTILE)]
        yy, xx = np.mgrid[0:size_px, 0:size_px].astype(np.float32)
        grid = np.stack([xx, yy], -1)
        grid_ref = grid / s  # make_hard's pixels, for specular() whose slide is in them
        (j0, jn), jolt_px = _window(p["shake"][0], JOLT_FRAMES, ts), p["shake"][1] * s
        (m0, mn), smoke = _window(p["smoke"][0], SMOKE_FRAMES, ts), p["smoke"][1]
        (e0, en) = _window(EXPOSURE_T0, EXPOSURE_FRAMES, ts)
        for t in range(0, t_len, drop + 1):
            jolting = jolt_px > 0 and j0 <= t < j0 + jn
            A = mh.camera(motion, t)
            if jolting:  # a fast horizontal jolt and back
                A[0, 2] += jolt_px * np.sin(np.pi * (t - j0) / jn)
            base = mh.apply(cv.invertAffineTransform(A), grid)
            src = base.copy()
            for _ in range(INVERSE_ITERATIONS):
                src = base - mh.displacement(motion, t, src)
            src = src.astype(np.float32)
            frame = cv.remap(tex, src[..., 0].copy(), src[..., 1].copy(), cv.INTER_LINEAR,
                             borderMode=cv.BORDER_REFLECT)
            frame *= mh.light(motion, t, grid) * (1.0 + FLICKER * np.sin(2 * np.pi * t / FLICKER_PERIOD + seed))
            spec = mh.specular(p, t, grid_ref)[..., None]
            frame = frame * (1 - spec) + 255.0 * spec
            if jolting:  # motion blur along the jolt, as long as its speed
                k = max(3, int(abs(jolt_px * np.pi / jn * np.cos(np.pi * (t - j0) / jn))) * 2 + 1)
                kern = np.zeros((k, k), np.float32)
                kern[k // 2, :] = 1.0 / k
                frame = cv.filter2D(frame, -1, kern)
            alpha = np.zeros((size_px, size_px), np.float32)
            for q in passes:
                pose = mh.instrument_pose(q, t)
                if pose is None:
                    continue
                x0, y0, ang = pose
                y0 = q["y"] + (y0 - q["y"]) * s  # make_hard's 30-px arc, to scale
                ih, iw = q["a"].shape
                M = cv.getRotationMatrix2D((iw / 2, ih / 2), ang, 1.0)
                M[:, 2] += (x0, y0)
                a = cv.warpAffine(q["a"], M, (size_px, size_px), flags=cv.INTER_LINEAR, borderValue=0)
                rgb = cv.warpAffine(q["rgb"], M, (size_px, size_px), flags=cv.INTER_LINEAR)
                alpha = np.maximum(alpha, a)
                frame = frame * (1 - a[..., None]) + rgb * a[..., None]
            if smoke > 0 and m0 <= t < m0 + mn:  # a drifting haze that lowers contrast
                w = smoke * np.sin(np.pi * (t - m0) / mn)
                haze_w = (w * (0.6 + 0.4 * np.sin(grid[..., 0] / (HAZE_X_PX * s) + t / HAZE_T_FRAMES)))[..., None]
                frame = frame * (1 - haze_w) + HAZE_LEVEL * haze_w
            if e0 <= t < e0 + en:  # the exposure jump: the gain steps up, holds, steps back
                frame = frame * (1.0 + p["exposure_jump"])
            frame = frame + noise.standard_normal(frame.shape, dtype=np.float32) * NOISE_SIGMA
            frames.append(np.clip(frame, 0, 255).astype(np.uint8))
            pt = mh.apply(A, q_tex + mh.displacement(motion, t, q_tex))
            xi = np.clip(np.round(pt[:, 0]).astype(int), 0, size_px - 1)
            yi = np.clip(np.round(pt[:, 1]).astype(int), 0, size_px - 1)
            inside = (pt[:, 0] >= 0) & (pt[:, 0] < size_px) & (pt[:, 1] >= 0) & (pt[:, 1] < size_px)
            tracks.append(pt.astype(np.float32))
            occ.append((alpha[yi, xi] > OCCLUDING_ALPHA) | ~inside)
    tracks_xy = np.stack(tracks)
    return frames, tracks_xy, np.stack(occ), tracks_xy[0].copy()


def track(frames, query_xy, spec: str, config: dict):
    """Positions (T, N, 2) float32 px, visibility (T, N) bool and wall seconds of one tracker on in-memory frames."""
    t0 = time.perf_counter()
    pos, vis, _, _ = track_frames(frames, query_xy, spec, config)
    return pos, vis, time.perf_counter() - t0


def score_run(score, pos_xy, visible, gt_xy, gt_occ) -> dict:
    """End δ_avg, once-occluded end MEE px (None without such a point) and end false-hidden % by hard_v1's score."""
    with warnings.catch_warnings():  # no once-occluded point visible at the end: its mean is NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        s = end_scores(score, pos_xy, visible, gt_xy, gt_occ)
    occ_mee = s["occ_mee_px"]
    return {"d_avg": s["d_avg"], "occ_mee_px": occ_mee if math.isfinite(occ_mee) else None,
            "false_hidden_pct": s["end_false_hidden_pct"]}


def _measure(score, clip, trackers, config) -> tuple[list, str]:
    """One row per tracker on a rendered clip, and a line of their seconds."""
    frames, gt_xy, gt_occ, query_xy = clip
    rows = []
    for spec in trackers:
        pos, vis, secs = track(frames, query_xy, spec, config)
        rows.append({"tracker": spec, **score_run(score, pos, vis, gt_xy, gt_occ), "track_s": round(secs, 2)})
    return rows, ", ".join(f"{r['tracker']} {r['track_s']:.1f} s" for r in rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=list(CONDITIONS))
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--seed0", type=int, default=500, help="first seed (the reporting clips are other seeds)")
    p.add_argument("--trackers", nargs="+", default=["chain", "mfst4", "mfst7", "amfst4", "amfst7"])
    p.add_argument("--set", dest="config", action="append", default=[], metavar="KEY=VALUE",
                   help="tracker settings")
    p.add_argument("--override", action="append", default=[], metavar="KNOB=VALUE",
                   help=f"clip knobs on top of the base ({', '.join(KNOBS)}); with --noise-seeds on make_hard's draw")
    p.add_argument("--frames", type=int, default=150, help="tracked frames per clip")
    p.add_argument("--size", type=int, default=384, help="frame side, px")
    p.add_argument("--noise-seeds", type=int, default=0, metavar="N",
                   help="stability check instead: seed0's clip with N sensor noises")
    p.add_argument("--replot", nargs="+", type=Path, default=[], metavar="JSON",
                   help="render nothing: merge finished hard_sweep.json files (e.g. two halves run side by side) "
                        "into --out's JSON, PNG and table")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.replot:
        return _replot(args.replot, args.out)
    config = parse_settings(args.config)
    knobs = parse_settings(args.override, what="--override")
    try:  # a wrong knob ends the tool before anything is rendered
        apply_overrides(draw_params(0), knobs)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    meta = {"config": config, "frames": args.frames, "size": args.size, "trackers": args.trackers,
            "seed0": args.seed0, "metrics": "d_avg, occ_mee_px, false_hidden_pct: at the last frame, hard_v1's score.py"}
    return (_noise_mode if args.noise_seeds else _sweep)(args, config, knobs, load_scorer(), meta)


def _sweep(args, config: dict, knobs: dict, score, meta: dict) -> int:
    """Every condition's severities on ``args.seeds`` seeds; hard_sweep.json (after each clip), .png and the table."""
    base = {**BASE, **knobs}
    runs, clips, measured = [], [], {}
    doc = {**meta, "seeds": args.seeds, "base": base, "conditions": {c: CONDITIONS[c] for c in args.conditions},
           "clips": clips, "runs": runs}
    t0 = time.perf_counter()
    for condition in args.conditions:
        key, severities, _ = CONDITIONS[condition]
        for severity in severities:
            for seed in range(args.seed0, args.seed0 + args.seeds):
                over = {**base, key: severity}
                ident = (seed, tuple(sorted(over.items())))
                if ident not in measured:  # the "none" levels are the same base clip: rendered and tracked once
                    r0 = time.perf_counter()
                    clip = render_clip(seed, overrides=over, n_frames=args.frames, size_px=args.size)
                    render_s = time.perf_counter() - r0
                    measured[ident], line = _measure(score, clip, args.trackers, config)
                    clips.append({"seed": seed, "overrides": over, "n_points": int(clip[1].shape[1]),
                                  "once_occluded": int(clip[2].any(0).sum()), "render_s": round(render_s, 2)})
                    print(f"  {condition} {severity} seed {seed}: render {render_s:.1f} s; {line}", flush=True)
                runs += [{"condition": condition, "severity": severity, "seed": seed, **r} for r in measured[ident]]
                _save(args.out / "hard_sweep.json", {**doc, "complete": False})
            mine = [r for r in runs if r["condition"] == condition and r["severity"] == severity]
            print(f"{condition} {severity}: " + "  ".join(
                f"{spec} {np.mean([r['d_avg'] for r in mine if r['tracker'] == spec]):5.1f}" for spec in args.trackers)
                + f"   ({time.perf_counter() - t0:.0f} s)", flush=True)
    _save(args.out / "hard_sweep.json", {**doc, "complete": True})
    _plot(runs, args.conditions, args.trackers, args.out / "hard_sweep.png", table=CONDITIONS)
    print_table(runs, args.conditions, args.trackers, table=CONDITIONS)
    return 0


def _noise_mode(args, config: dict, knobs: dict, score, meta: dict) -> int:
    """Track seed0's clip rendered with ``args.noise_seeds`` sensor noises; print δ_avg per noise and its spread."""
    rows = []
    for noise_seed in range(args.noise_seeds):
        r0 = time.perf_counter()
        clip = render_clip(args.seed0, overrides=knobs, n_frames=args.frames, size_px=args.size, noise_seed=noise_seed)
        render_s = time.perf_counter() - r0
        mine, line = _measure(score, clip, args.trackers, config)
        rows += [{"noise_seed": noise_seed, "render_s": round(render_s, 2), **r} for r in mine]
        print(f"  noise {noise_seed}: render {render_s:.1f} s; {line}", flush=True)
        _save(args.out / "hard_noise.json", {**meta, "seed": args.seed0, "overrides": knobs, "rows": rows})
    print(f"\nseed {args.seed0}, overrides {knobs or 'none (make_hard draw)'}: end δ_avg per noise seed\n")
    print("| tracker | " + " | ".join(f"noise {k}" for k in range(args.noise_seeds)) + " | spread (max-min) |")
    print("|---|" + "---|" * (args.noise_seeds + 1))
    for spec in args.trackers:
        d = [r["d_avg"] for r in rows if r["tracker"] == spec]
        print(f"| {spec} | " + " | ".join(f"{v:.1f}" for v in d) + f" | {max(d) - min(d):.1f} |")
    return 0


def _replot(paths: list, out: Path) -> int:
    """Merge complete sweeps run with the same settings into one hard_sweep.json, .png and table."""
    docs = []
    for path in paths:
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise SystemExit(f"--replot {path}: {exc}") from None
        if not doc.get("complete"):
            raise SystemExit(f"--replot {path}: the sweep did not finish (complete is not true)")
        docs.append(doc)
    same = ("config", "frames", "size", "trackers", "seed0", "seeds", "base")  # how a sweep was run
    for path, doc in zip(paths[1:], docs[1:]):
        differs = [k for k in same if doc.get(k) != docs[0].get(k)]
        if differs:
            raise SystemExit(f"--replot {path}: not run like {paths[0]} ({', '.join(differs)} differ)")
    conditions = [c for doc in docs for c in doc["conditions"]]
    if len(set(conditions)) != len(conditions):
        raise SystemExit("--replot: a condition is in more than one file")
    merged = {**{k: docs[0][k] for k in (*same, "metrics")},
              "conditions": {c: doc["conditions"][c] for doc in docs for c in doc["conditions"]},
              "clips": [c for doc in docs for c in doc["clips"]], "runs": [r for doc in docs for r in doc["runs"]],
              "complete": True, "merged_from": [str(p) for p in paths]}
    _save(out / "hard_sweep.json", merged)
    _plot(merged["runs"], conditions, merged["trackers"], out / "hard_sweep.png", table=CONDITIONS)
    print_table(merged["runs"], conditions, merged["trackers"], table=CONDITIONS)
    return 0


def _save(path: Path, doc: dict) -> None:
    path.write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    raise SystemExit(main())
