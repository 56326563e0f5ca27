#!/usr/bin/env python3
"""Track tissue points on a stereo endoscopic clip with the library, step by step (what ``amfst track`` does).

    frames (side-by-side video) -> split into left/right -> rectify with the calibration
    -> grid of query points inside the field of view -> A-MFST-k tracker, one frame at a time
    -> annotated frames (red points, blue trails with black tails) -> mp4

Each stage is one call, so you can swap any of them (another flow backend, your own points, a mask
per frame for ``tracker.track(frame, mask=...)``). Run from the repository root::

    python samples/demo_track_stereo.py                          # the bundled SurgT sample
    python samples/demo_track_stereo.py --k 7 --grid 48 --out /tmp/tracked.mp4
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout without installing

from amfst_cv import pipeline  # noqa: E402
from amfst_cv.io.annotate import TrackAnnotator  # noqa: E402
from amfst_cv.io.points import grid_points  # noqa: E402
from amfst_cv.io.video import AtomicVideoWriter, open_frames  # noqa: E402
from amfst_cv.stereo.calibration import StereoRectifier, load_calibration  # noqa: E402
from amfst_cv.tracking import make_tracker  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--video", default=str(ROOT / "samples/surgt/video.mp4"), help="side-by-side stereo video")
    p.add_argument("--calib", default=str(ROOT / "samples/surgt/calibration.yaml"), help="OpenCV stereo YAML")
    p.add_argument("--grid", type=int, default=64, help="grid spacing, pixels (default 64)")
    p.add_argument("--k", type=int, default=4, help="A-MFST k (default 4)")
    p.add_argument("--out", default="demo_track_stereo.mp4", help="annotated video (default demo_track_stereo.mp4)")
    args = p.parse_args(argv)

    source = open_frames(args.video, sbs=True)                      # streams (left, right) pairs
    rectifier = StereoRectifier(load_calibration(args.calib), source.size_wh)
    left0, _ = rectifier.rectify(*source.first())
    query_xy = grid_points(left0, args.grid)                        # (N, 2) float32, skips a dark border
    tracker = make_tracker("amfst", k=args.k, flow="lk")
    annotator = TrackAnnotator()
    print(f"{source}: tracking {len(query_xy)} points with A-MFST{args.k}")

    seconds = []
    with AtomicVideoWriter(args.out, fps=source.fps, size_wh=source.size_wh) as video:
        # the package's one per-frame loop; the tracker sees the rectified left view
        for r in pipeline.run(source, query_xy, tracker, rectify=rectifier.rectify):
            step = r.step
            seconds.append(r.tracker_s)
            video.write(annotator.draw(r.frame, step.positions_xy, step.visible, frame_index=r.index))
            print(f"frame {r.index}: {int(step.visible.sum())}/{len(query_xy)} visible, "
                  f"reliable frames {step.reliable_frames}, {step.flow_calls} flow calls, "
                  f"{1000 * seconds[-1]:.0f} ms")
    moved = np.linalg.norm(step.positions_xy - query_xy, axis=1)
    print(f"median displacement over the clip {np.median(moved):.1f} px; "
          f"median tracker time {1000 * np.median(seconds[1:]):.0f} ms/frame; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
