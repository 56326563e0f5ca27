"""``amfst segment``: one instrument mask per frame, plus an overlay video.

::

    amfst segment INPUT [--right VIDEO | --sbs] [--calib FILE | --focal-px F --baseline-mm B]
                  [--segmenter NAME] [--set KEY=VALUE ...] [--sam2-encoder FILE --sam2-decoder FILE]
                  [--prompt-points FILE] [--depth-max-mm Z] [--disparity NAME] [--disparity-model FILE]
                  [--start-frame S] [--end-frame E] --out DIR

Outputs in ``DIR``: ``masks/000000.png``, ``000001.png``, ... (uint8, 255 =
instrument; the number is the original frame index), ``overlay.mp4`` (the
frames with the mask tinted) and ``segment.json`` (parameters, per-frame
latency, mask coverage).

Decisions
---------
- Views: mono input is segmented as is. Stereo input with ``--calib`` is
  rectified and segmented in the rectified left view (the view ``amfst track``
  tracks in), with each frame's depth (``--disparity``) and the frame-0 depth
  prompts (``--depth-max-mm`` or automatic); with ``--focal-px``/``--baseline-mm``
  the views are taken as rectified. Stereo input without geometry is
  segmented on its left view without depth.
- ``--prompt-points FILE`` (CSV ``x,y`` or ``.npy (N, 2)``, in the segmented
  view) gives frame-0 positive prompts, e.g. for ``sam2-onnx`` on mono video;
  it replaces the depth prompts.
- ``--set KEY=VALUE`` sets a field of the segmenter's configuration
  (:class:`~amfst_cv.segmentation.ClassicalConfig`,
  :class:`~amfst_cv.segmentation.sam2_onnx.SAM2Config`); VALUE is parsed as
  JSON, else taken as a string. ``--sam2-encoder``/``--sam2-decoder`` fill
  the SAM2 model paths.
- Writes follow the output-folder rules (:class:`amfst_cv.io.run_folder.RunFolder`):
  ``masks/``, the video and the report are staged and replace the earlier run's
  outputs together, only when every frame succeeded.
"""
from __future__ import annotations

import argparse
import contextlib
import json

import numpy as np

from ..errors import InputError
from .common import SAM2_MODEL_FIELDS, RunFolder, build_from_flags, check_out_dir, names_help, progress
from .depth_cmd import add_stereo_arguments, open_stereo_depth, stereo_inputs, write_png

__all__ = ["add_parser", "run", "overlay_mask"]


def add_parser(subparsers, common: argparse.ArgumentParser) -> None:
    p = subparsers.add_parser("segment", parents=[common], help="instrument mask per frame (+ overlay video)",
                              description="Instrument masks for every frame of a mono or stereo clip: "
                                          "DIR/masks/000000.png ... (255 = instrument) and DIR/overlay.mp4.")
    p.add_argument("input", metavar="INPUT", help="video file or image folder (left view for stereo)")
    add_stereo_arguments(p, required=False)
    from ..segmentation.base import SEGMENTERS

    p.add_argument("--segmenter", default="classical", metavar="NAME",
                   help=names_help(SEGMENTERS, "classical", notes={"classical": "weight-free",
                                                                   "sam2-onnx": "needs --sam2-encoder/--sam2-decoder"}))
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="a field of the segmenter's configuration, e.g. --set dilate_px=3 (repeatable)")
    p.add_argument("--sam2-encoder", metavar="FILE", default=None, help="sam2-onnx: SAM2 image encoder .onnx")
    p.add_argument("--sam2-decoder", metavar="FILE", default=None, help="sam2-onnx: SAM2 prompt decoder .onnx")
    p.add_argument("--prompt-points", metavar="FILE", default=None,
                   help="frame-0 positive prompts (CSV x,y or .npy), in the segmented view")
    p.add_argument("--depth-max-mm", type=float, default=None,
                   help="near threshold for the depth prompts, mm (stereo with geometry; default automatic)")
    p.add_argument("--start-frame", type=int, default=0, help="first frame (default %(default)s)")
    p.add_argument("--end-frame", type=int, default=None, help="one past the last frame (default: to the end)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.set_defaults(run=run)


def overlay_mask(frame_bgr: np.ndarray, mask: np.ndarray, *, colour_bgr=(0, 255, 0), alpha: float = 0.35
                 ) -> np.ndarray:
    """``(1 - alpha) * frame + alpha * colour`` on mask pixels; (H, W, 3) uint8 copy."""
    out = frame_bgr.copy()
    if mask.any():
        tint = np.array(colour_bgr, np.float32)
        out[mask] = np.clip((1.0 - alpha) * out[mask] + alpha * tint + 0.5, 0, 255).astype(np.uint8)
    return out


def _make_segmenter(args):
    """The segmenter, built by the library's one segmenter factory from ``--set`` and the model flags."""
    from ..config import parse_key_values
    from ..segmentation.base import SEGMENTERS, build_segmenter

    return build_from_flags(build_segmenter, SEGMENTERS, args.segmenter, parse_key_values(args.overrides), vars(args),
                            SAM2_MODEL_FIELDS, flag="--segmenter")


def _segmentation_stage(args, source):
    """The rectifier (or None) and the one :class:`~amfst_cv.segmentation.stage.SegmentationStage`, from the flags."""
    from ..io.points import load_points
    from ..segmentation.prompts import PromptConfig
    from ..segmentation.stage import SegmentationStage
    from ..stereo import StereoDepth

    geometry = args.calib is not None or args.focal_px is not None or args.baseline_mm is not None
    if geometry and not source.is_stereo:
        raise InputError("--calib / --focal-px / --baseline-mm need stereo input: give --right VIDEO or --sbs")
    if args.depth_max_mm is not None and not geometry:
        raise InputError("--depth-max-mm needs stereo input with --calib (or --focal-px and --baseline-mm)")
    rectifier, depth = open_stereo_depth(args, source.size_wh) if geometry else (None, None)
    if depth is not None and rectifier is not None:
        # the pipeline rectifies (in its prefetch thread); the stage gets rectified pairs
        depth = StereoDepth(depth.disparity, focal_px=rectifier.focal_px, baseline_mm=rectifier.baseline_mm,
                            doffs_px=rectifier.doffs_px)
    segmenter = _make_segmenter(args)
    prompt_points = None
    if args.prompt_points is not None:
        prompt_points = load_points(args.prompt_points, shape_hw=source.shape_hw)
    try:
        prompt_config = PromptConfig(depth_max_mm=args.depth_max_mm)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    return rectifier, SegmentationStage(segmenter, depth=depth, prompt_config=prompt_config,
                                        prompt_points=prompt_points)


def run(args: argparse.Namespace) -> int:
    """Run ``amfst segment``; returns the exit code."""
    from ..io.video import REVIEW_H264_CRF, REVIEW_H264_PRESET, AtomicVideoWriter, open_frames
    from ..pipeline import run as run_pipeline

    out = check_out_dir(args.out)
    source = open_frames(args.input, right=args.right, sbs=bool(args.sbs), start_frame=args.start_frame,
                         end_frame=args.end_frame)
    rectifier, stage = _segmentation_stage(args, source)

    latencies_ms, coverage = [], []
    report = {"input": source.describe(), "segmenter": args.segmenter, "rectified": rectifier is not None,
              "depth": stage.depth is not None}
    with RunFolder(out, command="segment", inputs=stereo_inputs(args), manifest="segment.json",
                       expected=("masks", "overlay.mp4", "segment.json")) as staged:
        masks = staged.path("masks")
        masks.mkdir()
        with AtomicVideoWriter(staged.path("overlay.mp4"), fps=source.fps, size_wh=source.size_wh,
                               crf=REVIEW_H264_CRF, preset=REVIEW_H264_PRESET) as video:
            # the one per-frame loop, without a tracker: rectify -> segment
            results = run_pipeline(source, None, None, start_frame=source.start_frame, segment=stage,
                                   rectify=None if rectifier is None else rectifier.rectify)
            with contextlib.closing(results):
                for r in progress(results, total=source.n_frames, desc="segment", quiet=args.quiet):
                    if r.index == source.start_frame and stage.depth_prompted:
                        report["prompt_threshold_mm"] = None if stage.prompts.empty else stage.prompts.threshold_mm
                    latencies_ms.append(r.segment_s * 1000.0)
                    coverage.append(float(r.mask.mean()))
                    write_png(masks / f"{int(r.index):06d}.png", r.mask.astype(np.uint8) * 255)
                    video.write(overlay_mask(r.frame, r.mask))
        lat = np.asarray(latencies_ms)
        report.update({"n_frames": len(latencies_ms), "latency_ms": {
            "median": float(np.median(lat)), "mean": float(lat.mean()), "p95": float(np.percentile(lat, 95))},
            "mask_coverage_mean": float(np.mean(coverage)),
            "segmenter_config": getattr(getattr(stage.segmenter, "config", None), "to_dict", dict)()})
        staged.path("segment.json").write_text(json.dumps(report, indent=2, default=str) + "\n", encoding="utf-8")
        staged.commit()
    print(f"{len(latencies_ms)} masks ({args.segmenter}), median {np.median(latencies_ms):.1f} ms/frame, "
          f"mean coverage {np.mean(coverage):.2%} -> {out}")
    return 0
