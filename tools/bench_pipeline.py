"""End-to-end ``amfst track`` on generated clips: frames per second, peak memory, and cost per point.

Each row runs ``amfst track`` in a fresh subprocess (``python -m amfst_cv track CLIP --grid G ...``)
on a clip rendered once by ``amfst_cv.synth`` and written as H.264, and reads:

- ``fps``: frames tracked / wall seconds of the whole command (decode, track, annotated H.264,
  tracks files, run.json, report.html);
- ``frame ms``: the median ``frame_ms`` of ``run.json`` (the pipeline's whole-frame time);
- ``tracker ms``: the median tracker latency of ``run.json``;
- ``CPU s``: the child's user + system CPU seconds, all threads (``getrusage(RUSAGE_SELF)``): on
  two cores the wall time cannot fall below half of it;
- ``peak RSS``: the child's maximum resident set (``getrusage(RUSAGE_SELF).ru_maxrss``);
- ``us/pt/frame``: tracker milliseconds per frame / points, in microseconds.

Tables of the closing note (run on a quiet machine)::

    python tools/bench_pipeline.py speed      # 640x512, 1024 points, 300 frames: chain and A-MFST4
    python tools/bench_pipeline.py speed --no-report   # the same without report.html (SPEC 9's outputs:
                                                       # decode, track, annotated H.264, tracks files)
    python tools/bench_pipeline.py speed --no-report --flow lk --flow onnx-sparse   # A-MFST4 on both backends
    python tools/bench_pipeline.py memory     # 320x256, 512 points: 300 vs 3000 frames
    python tools/bench_pipeline.py scale      # 640x512, A-MFST4: 1024 vs 100 000 random points, 40 frames
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from amfst_cv.io.video import AtomicVideoWriter  # noqa: E402
from amfst_cv.synth import SynthConfig, SyntheticClip  # noqa: E402


def render(path: Path, *, frames: int, width: int, height: int, seed: int = 0, preset: str = "default") -> Path:
    """Write a synthetic clip (``preset``, looped back and forth past its length) as H.264."""
    base = min(frames, 150)
    clip = SyntheticClip(SynthConfig.preset(preset, seed=seed, n_frames=base, width_px=width, height_px=height,
                                            n_points=64))
    images = list(clip.frames())
    order = [t % (2 * base - 2) for t in range(frames)]
    order = [t if t < base else 2 * base - 2 - t for t in order]  # ping-pong: long clips stay continuous
    with AtomicVideoWriter(path, fps=25.0, size_wh=(width, height)) as video:
        for t in order:
            video.write(images[t])
    return path


CHILD = ("import resource, sys\n"
         "from amfst_cv.cli import main\n"
         "rc = main(sys.argv[1:])\n"
         "use = resource.getrusage(resource.RUSAGE_SELF)\n"
         "sys.stderr.write(f'cpu_s {use.ru_utime + use.ru_stime}\\n')\n"
         "sys.stderr.write(f'peak_rss_kib {use.ru_maxrss}\\n')\n"
         "sys.exit(rc)\n")


def run_track(clip: Path, out: Path, *, tracker: str, frames: int | None, grid: int | None = None,
              points: Path | None = None, report: bool = True, flow: str = "lk") -> dict:
    # the child reports its own peak RSS (ru_maxrss of RUSAGE_CHILDREN would be the max over all runs)
    cmd = [sys.executable, "-c", CHILD, "track", str(clip), "--tracker", tracker, "--out", str(out), "-q"]
    cmd += [] if report else ["--no-report"]
    cmd += [] if flow == "lk" else ["--flow", flow]
    cmd += ["--grid", str(grid)] if points is None else ["--points", str(points)]
    if frames is not None:
        cmd += ["--frames", str(frames)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {proc.stderr.strip()}")
    lines = proc.stderr.strip().splitlines()
    peak_kib = int(lines[-1].split()[-1])
    cpu_s = float(lines[-2].split()[-1])
    report = json.loads((out / "run.json").read_text())
    n_frames = report["input"]["frames"]["n_frames"]
    n_points = report["input"]["points"]["n"]
    tracker_ms = report["latency"]["tracker_ms"]["median_ms"]
    name = tracker if frames is None else f"{tracker}{frames}"
    return {"tracker": name if flow == "lk" else f"{name}@{flow}", "frames": n_frames, "points": n_points,
            "wall_s": wall, "fps": n_frames / wall, "frame_ms": report["latency"]["frame_ms"]["median_ms"],
            "tracker_ms": tracker_ms, "cpu_s": cpu_s, "peak_rss_mib": peak_kib / 1024.0,
            "us_per_point": 1e3 * tracker_ms / n_points}


def table(rows: list[dict]) -> str:
    head = "| tracker | frames | points | wall s | CPU s | fps | frame ms | tracker ms | peak RSS MiB | us/pt/frame |"
    lines = [head, "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['tracker']} | {r['frames']} | {r['points']} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | "
                     f"{r['fps']:.1f} | "
                     f"{r['frame_ms']:.1f} | {r['tracker_ms']:.1f} | {r['peak_rss_mib']:.0f} | "
                     f"{r['us_per_point']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("speed", "memory", "scale"))
    p.add_argument("--work", type=Path, default=None, help="folder for clips and outputs (default: a temporary one)")
    p.add_argument("--no-report", action="store_true", help="run amfst track with --no-report")
    p.add_argument("--preset", choices=("default", "hard"), default="default",
                   help="speed: the synthetic preset of the clip (default: the easy family)")
    p.add_argument("--seed", type=int, default=0, help="speed: the clip's seed")
    p.add_argument("--flow", action="append", default=None,
                   help="speed: flow backend(s) of the A-MFST4 rows, repeatable (default: lk; chain always runs lk)")
    args = p.parse_args(argv)
    work = Path(args.work or tempfile.mkdtemp(prefix="amfst-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    report = not args.no_report
    if args.what == "speed":
        clip = render(work / f"speed-{args.preset}{args.seed}.mp4", frames=300, width=640, height=512,
                      seed=args.seed, preset=args.preset)
        runs = [("chain", None, "lk")] + [("amfst", 4, flow) for flow in (args.flow or ["lk"])]
        for tracker, k, flow in runs:
            # grid 16 px on 640x512 with the default field of view: about 1024 points
            rows.append(run_track(clip, work / f"out-{tracker}-{flow}", tracker=tracker, frames=k, grid=16,
                                  report=report, flow=flow))
    elif args.what == "memory":
        for frames in (300, 3000):
            clip = render(work / f"mem{frames}.mp4", frames=frames, width=320, height=256)
            rows.append(run_track(clip, work / f"out-mem{frames}", tracker="amfst", frames=4, grid=10,
                                  report=report))
    else:
        clip = render(work / "scale.mp4", frames=40, width=640, height=512)
        rng = np.random.default_rng(0)
        for n in (1024, 100_000):
            pts = np.stack([rng.uniform(16, 623, n), rng.uniform(16, 495, n)], 1)
            path = work / f"points{n}.csv"
            np.savetxt(path, pts, delimiter=",", header="x,y", comments="", fmt="%.2f")
            rows.append(run_track(clip, work / f"out-{n}", tracker="amfst", frames=4, points=path,
                                  report=report))
    preset = f" --preset {args.preset} --seed {args.seed}" if args.what == "speed" else ""
    print(f"# {args.what}{preset}{' --no-report' if args.no_report else ''}; {os.cpu_count()} cores; "
          f"clips and outputs in {work}")
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
