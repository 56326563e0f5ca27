#!/usr/bin/env python3
"""Time the two graphs of ``onnx-sparse`` pairs alone: the encoder on one frame, the point graph at N points.

Each pair is opened as the plug-in opens it (:func:`amfst_cv.onnx.make_session`, the default
:class:`~amfst_cv.onnx.SessionConfig`); the pairs run alternately on the same two 640x512 frames of a
generated clip and the same random points and guesses, so that the machine's drift touches every pair
alike. The table gives medians in milliseconds and, for every pair after the first, the largest
difference of its answers from the first pair's (pixels), so a faster export of the same weights
shows that it answers the same.

Examples
--------
    python tools/bench_sparse_graphs.py                                   # the bundled pair
    git show HEAD~1:amfst_cv/models/tiny_sparse_encoder.onnx > /tmp/e.onnx
    git show HEAD~1:amfst_cv/models/tiny_sparse_points.onnx > /tmp/p.onnx
    python tools/bench_sparse_graphs.py --pair /tmp/e.onnx /tmp/p.onnx    # the earlier files, then the bundled
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from amfst_cv import onnx as amfst_onnx  # noqa: E402
from amfst_cv.models import bundled_model  # noqa: E402
from amfst_cv.synth import SynthConfig, SyntheticClip  # noqa: E402

POINT_COUNTS = (1, 30, 100, 300, 1000)
#: Padding of the encoder input, as the plug-in's ``pad_multiple_px`` default.
PAD_MULTIPLE_PX = 8
#: Spread of the guesses around the points, pixels (the tracker's guesses are a few pixels off).
GUESS_SIGMA_PX = 3.0


def open_pair(encoder: Path, points: Path):
    return amfst_onnx.make_session(encoder), amfst_onnx.make_session(points)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pair", nargs=2, action="append", default=[], metavar=("ENCODER", "POINTS"),
                   help="an encoder and point graph to time (repeatable); the bundled pair is always timed last")
    p.add_argument("--repeats", type=int, default=6, help="alternating rounds (each times every call 15 times)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    pairs = [(Path(e), Path(q)) for e, q in args.pair]
    pairs.append((bundled_model("tiny-sparse-encoder"), bundled_model("tiny-sparse-points")))
    sessions = [open_pair(e, q) for e, q in pairs]
    clip = SyntheticClip(SynthConfig.hard(seed=args.seed, n_frames=3, width_px=640, height_px=512, n_points=16))
    frames = list(clip.frames())[1:3]
    tensors = [amfst_onnx.rgb_tensor(f, pad_multiple=PAD_MULTIPLE_PX) for f in frames]
    rng = np.random.default_rng(args.seed)
    enc_ms = [[] for _ in pairs]
    pts_ms = [{n: [] for n in POINT_COUNTS} for _ in pairs]
    answers = [None] * len(pairs)  # each pair's dst_points at the current N
    diffs = [0.0] * len(pairs)  # largest difference from the first pair's answers, pixels
    for _ in range(args.repeats):
        for n in POINT_COUNTS:
            src = rng.uniform([0, 0], [639, 511], (n, 2)).astype(np.float32)
            guess = (src + rng.normal(0.0, GUESS_SIGMA_PX, src.shape)).astype(np.float32)
            for k, (enc, head) in enumerate(sessions):
                names = [o.name for o in enc.get_outputs()]
                t0 = time.perf_counter()
                maps = [enc.run(names, {"image": t}) for t in tensors]
                enc_ms[k].append((time.perf_counter() - t0) * 500.0)  # two frames: ms per frame
                feed = {**{f"src_{m}": a for m, a in zip(names, maps[0])},
                        **{f"dst_{m}": a for m, a in zip(names, maps[1])}, "src_points": src, "init_points": guess}
                answers[k] = head.run(["dst_points"], feed)[0]
                for _ in range(15):
                    t0 = time.perf_counter()
                    head.run(None, feed)
                    pts_ms[k][n].append((time.perf_counter() - t0) * 1e3)
            for k in range(1, len(pairs)):
                diffs[k] = max(diffs[k], float(np.abs(answers[k] - answers[0]).max()))
    print("| pair | encoder ms | " + " | ".join(f"points ms, N={n}" for n in POINT_COUNTS) + " | max answer diff px |")
    print("|---" * (len(POINT_COUNTS) + 3) + "|")
    for k, (e, q) in enumerate(pairs):
        diff = "(reference)" if k == 0 else f"{diffs[k]:.2e}"
        cells = " | ".join(f"{np.median(pts_ms[k][n]):.2f}" for n in POINT_COUNTS)
        print(f"| {e.name} + {q.name} | {np.median(enc_ms[k]):.2f} | {cells} | {diff} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
