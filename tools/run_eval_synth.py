"""Render a synthetic STIR-layout set and run ``amfst eval`` on it with 1 and 2 workers.

Usage (from the repository root)::

    python tools/run_eval_synth.py --out /work/eval_run --clips 8 --min-frames 150 --frame-step 10 \
        --points 256 --workers 1,2

Writes ``OUT/data/`` (the STIR tree, rendered once and reused), ``OUT/eval_w<N>/`` (one ``amfst eval``
output folder per worker count: clips/, results.json, table.md, mee_over_duration.png) and
``OUT/timings.json`` (wall time per worker count). Clip ``i`` has seed ``i`` and
``min_frames + i * frame_step`` frames, so the MEE-over-duration plot has a duration axis.
Every run starts from an empty output folder, so the wall times are of full runs (no resume).
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from amfst_cv.cli import main  # noqa: E402
from amfst_cv.cli.eval_cmd import DEFAULT_TRACKERS  # noqa: E402


def render(data: Path, *, clips: int, min_frames: int, frame_step: int, points: int) -> None:
    from amfst_cv.synth import SynthConfig
    from amfst_cv.synth.writer import write_stir_layout

    configs = [SynthConfig.default(seed=i, n_frames=min_frames + i * frame_step, n_points=points)
               for i in range(clips)]
    started = time.perf_counter()
    write_stir_layout(data, configs)
    print(f"rendered {clips} clips ({min_frames}..{min_frames + (clips - 1) * frame_step} frames, {points} points) "
          f"in {time.perf_counter() - started:.0f} s", flush=True)


def main_cli(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--clips", type=int, default=8)
    p.add_argument("--min-frames", type=int, default=150)
    p.add_argument("--frame-step", type=int, default=10)
    p.add_argument("--points", type=int, default=256)
    p.add_argument("--trackers", default=DEFAULT_TRACKERS)
    p.add_argument("--workers", default="1,2", help="comma-separated worker counts, one full run each")
    p.add_argument("--segmenter", default="none")
    args = p.parse_args(argv)
    data = args.out / "data"
    if not (data / "synth").is_dir():
        render(data, clips=args.clips, min_frames=args.min_frames, frame_step=args.frame_step, points=args.points)
    timings = {}
    for workers in [int(w) for w in args.workers.split(",")]:
        out = args.out / f"eval_w{workers}"
        if out.exists():
            shutil.rmtree(out)
        started = time.perf_counter()
        code = main(["eval", str(data), "--trackers", args.trackers, "--workers", str(workers),
                     "--segmenter", args.segmenter, "--out", str(out), "-q"])
        wall = time.perf_counter() - started
        timings[str(workers)] = {"wall_seconds": wall, "exit_code": code}
        print(f"workers={workers}: exit {code}, {wall:.0f} s", flush=True)
        print((out / "table.md").read_text(), flush=True)
    (args.out / "timings.json").write_text(json.dumps(timings, indent=1) + "\n")
    return max(t["exit_code"] for t in timings.values())


if __name__ == "__main__":
    sys.exit(main_cli())
