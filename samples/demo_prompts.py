#!/usr/bin/env python3
"""Depth-based instrument prompts as a picture (the paper's figure 2): frame, depth, near mask, prompts.

Two rows:

1. the bundled SurgT stereo sample (``samples/surgt``: side-by-side video + OpenCV calibration),
   rectified, SGBM depth. This close-up has no instrument in front of the tissue (the automatic
   threshold correctly finds no near object), so the row uses an explicit threshold
   (``--surgt-depth-max-mm``, default 60 mm) and shows the nearest tissue bulge instead;
2. a synthetic stereo frame from :mod:`amfst_cv.synth` with a rendered instrument, where the
   automatic threshold (Otsu on the depth histogram, valley test) finds it.

Usage::

    python samples/demo_prompts.py [--out out/prompts_demo.png] [--surgt-depth-max-mm 60]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2 as cv
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from amfst_cv.segmentation import PromptConfig, depth_prompts, draw_prompts  # noqa: E402
from amfst_cv.stereo import (SGBMConfig, SGBMDisparity, StereoDepth, StereoRectifier, colorize_depth,  # noqa: E402
                             load_calibration)
from amfst_cv.synth import SynthConfig, SyntheticClip  # noqa: E402

TILE_WH = (400, 320)


def _label(image: np.ndarray, text: str) -> np.ndarray:
    out = cv.resize(image, TILE_WH, interpolation=cv.INTER_AREA)
    cv.rectangle(out, (0, 0), (TILE_WH[0], 24), (0, 0, 0), -1)
    cv.putText(out, text, (6, 17), cv.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv.LINE_AA)
    return out


def _row(left: np.ndarray, depth_mm: np.ndarray, prompts, name: str) -> np.ndarray:
    depth_img, (lo, hi) = colorize_depth(depth_mm)
    near = cv.cvtColor(prompts.near_mask.astype(np.uint8) * 255, cv.COLOR_GRAY2BGR)
    how = "auto" if prompts.automatic else "given"
    thr = "none found" if prompts.empty and prompts.automatic else f"{prompts.threshold_mm:.1f} mm ({how})"
    tiles = [_label(left, f"{name}: left view"),
             _label(depth_img, f"depth {lo:.0f}-{hi:.0f} mm (near = red)"),
             _label(near, f"near mask, threshold {thr}"),
             _label(draw_prompts(left, prompts, radius_px=max(4, left.shape[1] // 120)),
                    f"{len(prompts.positive_xy)} K-medoids prompts (+{len(prompts.negative_xy)} negative)")]
    return np.hstack(tiles)


def surgt_row(depth_max_mm: float) -> np.ndarray:
    folder = HERE / "surgt"
    cap = cv.VideoCapture(str(folder / "video.mp4"))
    ok, frame = cap.read()
    cap.release()
    if not ok:
        raise SystemExit(f"cannot read {folder / 'video.mp4'}")
    half = frame.shape[1] // 2
    rect = StereoRectifier(load_calibration(folder / "calibration.yaml"), (half, frame.shape[0]))
    result = StereoDepth(SGBMDisparity(), rect).compute(frame[:, :half], frame[:, half:], to_input_view=False)
    auto = depth_prompts(result.depth_mm)
    print(f"SurgT frame 0: automatic threshold {'finds no near object' if auto.empty else auto.threshold_mm}; "
          f"using {depth_max_mm} mm")
    prompts = depth_prompts(result.depth_mm, config=PromptConfig(depth_max_mm=depth_max_mm))
    return _row(result.left_r, result.depth_mm, prompts, "SurgT")


def synthetic_row() -> np.ndarray:
    cfg = SynthConfig.small(seed=0, width_px=320, height_px=256, n_frames=60)
    clip = SyntheticClip(cfg)
    t = int(np.argmax([clip.mask(k).sum() for k in range(0, cfg.n_frames, 2)])) * 2
    stereo = StereoDepth(SGBMDisparity(SGBMConfig(num_disparities_px=112)), focal_px=cfg.focal_frac * cfg.width_px,
                         baseline_mm=cfg.baseline_mm)
    result = stereo.compute(clip.frame(t), clip.right_frame(t))
    prompts = depth_prompts(result.depth_mm)
    truth = clip.mask(t)
    overlap = np.logical_and(prompts.near_mask, truth).sum() / max(1, np.logical_or(prompts.near_mask, truth).sum())
    print(f"synthetic frame {t}: threshold {prompts.threshold_mm:.1f} mm, near-mask IoU with the true "
          f"instrument mask {overlap:.2f}")
    return _row(result.left_r, result.depth_mm, prompts, f"synthetic t={t}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/prompts_demo.png", help="output PNG (default out/prompts_demo.png)")
    p.add_argument("--surgt-depth-max-mm", type=float, default=60.0, help="explicit threshold for the SurgT row")
    args = p.parse_args(argv)
    picture = np.vstack([surgt_row(args.surgt_depth_max_mm), synthetic_row()])
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    if not cv.imwrite(args.out, picture):
        raise SystemExit(f"cannot write {args.out}")
    print(f"wrote {args.out} ({picture.shape[1]}x{picture.shape[0]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
