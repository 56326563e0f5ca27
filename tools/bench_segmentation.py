#!/usr/bin/env python3
"""Benchmark of the instrument-mask stage: SGBM and segmenter latency, IoU, and the mask's effect on tracking.

Prints four Markdown tables (medians unless said otherwise):

1. SGBM disparity on the Middlebury 2014 Motorcycle pair (quarter size, shared data): coverage, mean
   |error| and bad-2px rate against the ground truth; latency at 640x512 (the SurgT sample's frame 0,
   rectified, resized).
2. Classical segmenter IoU on the CholecSeg8k clip (shared data; classes 31 + 32), all 36 frames, the
   12 tuning frames (561-572) and the 24 held-out ones, at the defaults and at the previous defaults
   (``PREVIOUS_DEFAULTS``: no colour refinement, 2 px dilation), next to a plain low-saturation
   threshold (its best threshold, chosen on all frames: an optimistic baseline).
3. Segmenter latency per frame at 640x512 (CholecSeg8k frames resized), whole ``segment`` call.
4. Tracking on synthetic stereo clips (``amfst_cv.synth``): once-occluded end MEE, end MEE and
   end delta_avg for chain, A-MFST4 (defaults) and A-MFST4 with the paper's latest-position initial
   guess, each without a mask, with the pipeline's masks (SGBM depth -> classical segmenter, frame-0
   depth prompts) and with the true masks.

Usage::

    python tools/bench_segmentation.py [--repeats 20] [--seeds 0 1] [--synth-size 320 256] [--synth-frames 80]
                                       [--classical-set KEY=VALUE ...] [--previous-defaults]

``--classical-set`` overrides the classical segmenter's configuration in table 4 (e.g.
``--classical-set refine_iterations=0``); ``--previous-defaults`` runs table 4 with ``PREVIOUS_DEFAULTS``,
for the before/after comparison of the mask's effect on tracking.

Run from the repository root; the shared data are looked up in ``../shared/data`` (tables 1-3 are
skipped with a note when absent). Latencies depend on the machine and its load; the command prints
the CPU count.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2 as cv
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from amfst_cv.evaluation.track_metrics import track_metrics  # noqa: E402
from amfst_cv.segmentation import ClassicalConfig, ClassicalSegmenter, depth_prompts  # noqa: E402
from amfst_cv.stereo import (SGBMConfig, SGBMDisparity, StereoDepth, StereoRectifier,  # noqa: E402
                             load_calibration)
from amfst_cv.synth import SynthConfig, SyntheticClip  # noqa: E402
from amfst_cv.pipeline import track_video  # noqa: E402
from amfst_cv.tracking import make_tracker  # noqa: E402
from bench_core import parse_settings  # noqa: E402  (tools/ is on sys.path when run as a script)

DATA = REPO.parent / "shared" / "data"
BENCH_WH = (640, 512)
CHOLEC = range(561, 597)
TUNING = range(561, 573)
# the classical segmenter's defaults before the colour refinement (refine_by_colour, commit 6bd3072)
PREVIOUS_DEFAULTS = {"refine_iterations": 0, "depth_dilate_px": 0, "dilate_px": 2}


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def timed(fn, repeats: int) -> np.ndarray:
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        out.append((time.perf_counter() - start) * 1000.0)
    return np.asarray(out)


def sgbm_table(repeats: int) -> None:
    print("\n### SGBM disparity\n")
    folder = DATA / "middlebury2014_motorcycle_quarter"
    surgt = REPO / "samples" / "surgt"
    cap = cv.VideoCapture(str(surgt / "video.mp4"))
    ok, frame = cap.read()
    cap.release()
    rect = StereoRectifier(load_calibration(surgt / "calibration.yaml"), (1280, 1024))
    left_r, right_r = rect.rectify(frame[:, :1280], frame[:, 1280:])
    left_b, right_b = (cv.resize(v, BENCH_WH, interpolation=cv.INTER_AREA) for v in (left_r, right_r))
    print("| config | Middlebury coverage | mean abs err px | bad-2px | 640x512 ms (median / p95) |")
    print("|---|---|---|---|---|")
    have_mb = folder.is_dir()
    if have_mb:
        left = cv.imread(str(folder / "motorcycle_left.png"))
        right = cv.imread(str(folder / "motorcycle_right.png"))
        gt = np.load(folder / "motorcycle_disp.npz")["arr_0"]
    for label, cfg in (("default (3way, 128 disp, block 5, P1 600, P2 2400)", SGBMConfig()),
                       ("default + WLS", SGBMConfig(wls=True)),
                       ("64 disp (SurgT at 640x512 needs ~45)", SGBMConfig(num_disparities_px=64)),
                       ("downscale 2, 64 disp", SGBMConfig(downscale=2, num_disparities_px=64))):
        backend = SGBMDisparity(cfg)
        cells = ["n/a", "n/a", "n/a"]
        if have_mb:
            disp = backend.compute(left, right)
            finite = np.isfinite(gt)
            valid = finite & np.isfinite(disp)
            err = np.abs(disp[valid] - gt[valid])
            cells = [f"{valid.sum() / finite.sum():.1%}", f"{err.mean():.2f}", f"{(err > 2).mean():.1%}"]
        ms = timed(lambda: backend.compute(left_b, right_b), repeats)
        print(f"| {label} | {' | '.join(cells)} | {np.median(ms):.1f} / {np.percentile(ms, 95):.1f} |")
    if not have_mb:
        print(f"\n(no {folder}: Middlebury errors skipped)")


def cholec_frames():
    folder = DATA / "cholecseg8k_clip" / "frames"
    if not folder.is_dir():
        return None
    out = []
    for n in CHOLEC:
        frame = cv.imread(str(folder / f"frame_{n}_endo.png"))
        labels = cv.imread(str(folder / f"frame_{n}_endo_watershed_mask.png"))[..., 0]
        out.append((n, frame, (labels == 31) | (labels == 32), labels != 50))
    return out


def iou_table(frames) -> None:
    print("\n### Instrument IoU on CholecSeg8k (36 frames, 854x480, mono, no depth)\n")
    n_tune = len(TUNING)
    # the "plain low-saturation threshold" of SPEC 9, at its best threshold over the whole clip
    best = (0.0, None)
    for s_max in range(20, 121, 10):
        vals = []
        for _, f, t, fov in frames:
            sat = cv.cvtColor(f, cv.COLOR_BGR2HSV)[..., 1]
            vals.append(iou((sat < s_max) & fov, t))
        if np.mean(vals) > best[0]:
            best = (float(np.mean(vals)), s_max)
    print("| method | mean IoU all | tuning 561-572 | held-out 573-596 | median | min |")
    print("|---|---|---|---|---|---|")
    for label, cfg in (("classical (defaults)", ClassicalConfig()),
                       ("classical, previous defaults (no colour refinement, dilate 2 px)",
                        ClassicalConfig(**PREVIOUS_DEFAULTS))):
        seg = ClassicalSegmenter(cfg)
        ious = np.array([iou(seg.init(f) if i == 0 else seg.segment(f), t) for i, (_, f, t, _) in enumerate(frames)])
        print(f"| {label} | {ious.mean():.3f} | {ious[:n_tune].mean():.3f} | {ious[n_tune:].mean():.3f} "
              f"| {np.median(ious):.3f} | {ious.min():.3f} |")
    print(f"| HSV saturation < {best[1]} inside the FOV (best threshold) | {best[0]:.3f} | | | | |")


def latency_table(frames, repeats: int) -> None:
    print(f"\n### Segmenter latency at {BENCH_WH[0]}x{BENCH_WH[1]} (CholecSeg8k frames resized)\n")
    big = [cv.resize(f, BENCH_WH, interpolation=cv.INTER_AREA) for _, f, _, _ in frames]
    print("| segmenter | median ms | p95 ms | min ms |")
    print("|---|---|---|---|")
    for label, cfg in (("classical", ClassicalConfig()),
                       ("classical, previous defaults", ClassicalConfig(**PREVIOUS_DEFAULTS)),
                       ("classical + grabCut 1 it", ClassicalConfig(grabcut_iterations=1))):
        seg = ClassicalSegmenter(cfg)
        seg.init(big[0])
        ms = []
        for _ in range(max(1, repeats // 5)):
            for f in big:
                start = time.perf_counter()
                seg.segment(f)
                ms.append((time.perf_counter() - start) * 1000.0)
        ms = np.asarray(ms)
        print(f"| {label} | {np.median(ms):.1f} | {np.percentile(ms, 95):.1f} | {ms.min():.1f} |")


def tracking_table(seeds, size_wh, n_frames, *, extend_max_steps: int = 0, default_preset: bool = False,
                   classical: dict | None = None) -> None:
    if default_preset:  # the benchmark preset of amfst_cv.synth: 640x512, 150 frames, 1024 points
        probe = SynthConfig.default()
        size_wh, n_frames = (probe.width_px, probe.height_px), probe.n_frames
    w, h = size_wh
    classical = dict(classical or {})
    if extend_max_steps:
        classical["extend_max_steps"] = extend_max_steps
    settings = ", ".join(f"{k}={v}" for k, v in classical.items())
    print(f"\n### Masks in the trackers: synthetic stereo clips {w}x{h}, {n_frames} frames, seeds {list(seeds)}"
          f"{f', classical {settings}' if settings else ''}\n")
    rows: dict[str, list] = {}
    ious_all = []
    for seed in seeds:
        cfg = (SynthConfig.default(seed=seed) if default_preset
               else SynthConfig.small(seed=seed, width_px=w, height_px=h, n_frames=n_frames))
        clip = SyntheticClip(cfg)
        frames = [clip.frame(t) for t in range(n_frames)]
        truth = [clip.mask(t) for t in range(n_frames)]
        max_disp = max(float(np.nanmax(clip.disparity(t))) for t in range(0, n_frames, 4))
        sgbm = SGBMConfig(num_disparities_px=int(16 * np.ceil((max_disp + 8) / 16)), p1_penalty=200.0, p2_penalty=800.0)
        stereo = StereoDepth(SGBMDisparity(sgbm), focal_px=cfg.focal_frac * w, baseline_mm=cfg.baseline_mm)
        seg = ClassicalSegmenter(ClassicalConfig.from_dict({"work_width_px": w, **classical}))
        masks = []
        for t in range(n_frames):
            depth = stereo.compute(frames[t], clip.right_frame(t)).depth_mm
            masks.append(seg.init(frames[t], prompts=depth_prompts(depth), depth_mm=depth) if t == 0
                         else seg.segment(frames[t], depth_mm=depth))
        ious_all += [iou(m, tr) for m, tr in zip(masks, truth) if tr.any()]
        for name, kind, k, tcfg in (("chain", "chain", 1, None), ("A-MFST4", "amfst", 4, None),
                                    ("A-MFST4 (latest-position guess)", "amfst", 4, {"initial_guess": "latest"})):
            for label, ms in (("", None), ("+mask", masks), ("+true mask", truth)):
                tracker = make_tracker(kind, k=k, config=tcfg)
                tracks = track_video(frames, clip.query_xy, tracker, masks=ms)
                m = track_metrics(tracks.positions_xy, tracks.visible, clip.tracks_xy, clip.occluded, (h, w))
                rows.setdefault(name + label, []).append(m)
    print(f"pipeline mask IoU on frames with the instrument: mean {np.mean(ious_all):.3f}, "
          f"median {np.median(ious_all):.3f} ({len(ious_all)} frames)\n")
    print("| tracker | once-occluded end MEE px | end MEE px | end delta_avg | once-occluded points |")
    print("|---|---|---|---|---|")
    for label, ms in rows.items():
        occ = np.mean([m.occluded_end_mee_px for m in ms])
        print(f"| {label} | {occ:.2f} | {np.mean([m.end_mee_px for m in ms]):.2f} | "
              f"{np.mean([m.end_delta_avg for m in ms]):.1f} | {sum(m.n_once_occluded for m in ms)} |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=20, help="timing repetitions (default 20)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="synthetic clip seeds (default 0 1)")
    p.add_argument("--synth-size", type=int, nargs=2, default=[320, 256], metavar=("W", "H"))
    p.add_argument("--synth-frames", type=int, default=80)
    p.add_argument("--skip-tracking", action="store_true", help="only tables 1-3")
    p.add_argument("--default-preset", action="store_true",
                   help="table 4 on SynthConfig.default clips (640x512, 150 frames, 1024 points; slow)")
    p.add_argument("--extend-max-steps", type=int, default=0,
                   help="table 4: the classical segmenter's axis extension (ClassicalConfig.extend_max_steps; 0 = off)")
    p.add_argument("--classical-set", action="append", default=[], metavar="KEY=VALUE",
                   help="table 4: a ClassicalConfig field for the pipeline's segmenter (repeatable)")
    p.add_argument("--previous-defaults", action="store_true",
                   help="table 4 with the classical segmenter's previous defaults (PREVIOUS_DEFAULTS)")
    args = p.parse_args(argv)
    classical = {**(PREVIOUS_DEFAULTS if args.previous_defaults else {}), **parse_settings(args.classical_set)}
    ClassicalConfig.from_dict(classical)  # unknown keys and bad values fail here, before the slow tables
    print(f"# bench_segmentation (OpenCV {cv.__version__}, {os.cpu_count()} CPUs, cv threads {cv.getNumThreads()})")
    sgbm_table(args.repeats)
    frames = cholec_frames()
    if frames is None:
        print(f"\n(no {DATA / 'cholecseg8k_clip'}: IoU and segmenter latency skipped)")
    else:
        iou_table(frames)
        latency_table(frames, args.repeats)
    if not args.skip_tracking:
        tracking_table(args.seeds, tuple(args.synth_size), args.synth_frames, extend_max_steps=args.extend_max_steps,
                       default_preset=args.default_preset, classical=classical)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
