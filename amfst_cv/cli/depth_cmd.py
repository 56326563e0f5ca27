"""``amfst depth``: depth map of a stereo clip's first (selected) frame.

::

    amfst depth INPUT (--right VIDEO | --sbs) (--calib FILE | --focal-px F --baseline-mm B [--doffs-px D])
                [--disparity sgbm|onnx] [--disparity-model FILE] [--frame N] --out DIR

With ``--calib`` the pair is rectified first (:class:`~amfst_cv.stereo.StereoRectifier`)
and the outputs are in the rectified left view (the view ``amfst track`` tracks
in); with ``--focal-px``/``--baseline-mm`` the views are taken as already
rectified. Outputs in ``DIR``: ``depth_mm.npy`` (float32 ``(H, W)`` mm, NaN
invalid), ``disparity_px.npy`` (float32 pixels, NaN invalid), ``depth.png``
(colour map, near = warm), ``left.png`` (the left view the maps belong to),
``depth.json`` (parameters, colour-map range, valid share, percentiles).
Files are written under temporary names and renamed together at the end.

The stereo-input flags and helpers here are shared with ``amfst prompts`` and
``amfst segment``.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2 as cv
import numpy as np

from ..errors import InputError
from .common import DISPARITY_MODEL_FIELDS, RunFolder, build_from_flags, check_out_dir, names_help

__all__ = ["add_parser", "run", "add_stereo_arguments", "open_stereo_depth", "first_pair", "write_png",
           "stereo_inputs"]


def add_stereo_arguments(p: argparse.ArgumentParser, *, required: bool) -> None:
    """Stereo input, calibration and disparity flags (``amfst depth``, ``prompts``, ``segment``)."""
    views = p.add_mutually_exclusive_group(required=required)
    views.add_argument("--right", metavar="VIDEO", default=None, help="right view (video file or image folder)")
    views.add_argument("--sbs", action="store_true", help="INPUT holds both views side by side (left half = left)")
    p.add_argument("--calib", metavar="FILE", default=None,
                   help="stereo calibration (OpenCV YAML with M1 D1 M2 D2 R T, or STIR calib.json); rectify first")
    p.add_argument("--focal-px", type=float, default=None,
                   help="already-rectified views: focal length, pixels (instead of --calib)")
    p.add_argument("--baseline-mm", type=float, default=None,
                   help="already-rectified views: baseline, millimetres (instead of --calib)")
    p.add_argument("--doffs-px", type=float, default=0.0,
                   help="already-rectified views: principal-point offset cx_right - cx_left, pixels (default %(default)s)")
    from ..stereo.disparity import DISPARITY_BACKENDS

    p.add_argument("--disparity", default="sgbm", metavar="NAME",
                   help=f"disparity backend: {names_help(DISPARITY_BACKENDS, 'sgbm')}")
    p.add_argument("--disparity-model", metavar="FILE", default=None,
                   help="ONNX stereo/flow model for --disparity onnx (default: the bundled tiny_stereo.onnx)")


def stereo_inputs(args) -> list:
    """The files and folders a stereo command reads (none may lie inside ``--out``)."""
    return [getattr(args, name, None) for name in ("input", "right", "calib", "disparity_model", "prompt_points",
                                                   "sam2_encoder", "sam2_decoder")]


def _stereo_geometry_given(args) -> bool:
    return args.calib is not None or args.focal_px is not None or args.baseline_mm is not None


def open_stereo_depth(args, size_wh: tuple[int, int]):
    """Build the rectifier (or None) and the :class:`~amfst_cv.stereo.StereoDepth` from the flags.

    Raises
    ------
    InputError
        Missing or contradictory geometry, unknown disparity backend, a model flag without ``onnx``.
    """
    from ..stereo import StereoDepth, StereoRectifier, load_calibration
    from ..stereo.disparity import DISPARITY_BACKENDS, build_disparity

    if args.calib is not None and (args.focal_px is not None or args.baseline_mm is not None):
        raise InputError("give either --calib or --focal-px/--baseline-mm (already rectified views), not both")
    if args.calib is None and (args.focal_px is None or args.baseline_mm is None):
        raise InputError("depth in millimetres needs --calib FILE, or --focal-px and --baseline-mm for "
                         "already-rectified views")
    # --disparity onnx without a file: the bundled tiny stereo net (amfst_cv/models/tiny_stereo.onnx)
    backend = build_from_flags(build_disparity, DISPARITY_BACKENDS, args.disparity, None, vars(args),
                               DISPARITY_MODEL_FIELDS, flag="--disparity")
    if args.calib is not None:
        rectifier = StereoRectifier(load_calibration(args.calib), size_wh)
        return rectifier, StereoDepth(backend, rectifier)
    try:
        return None, StereoDepth(backend, focal_px=args.focal_px, baseline_mm=args.baseline_mm,
                                 doffs_px=args.doffs_px)
    except ValueError as exc:
        raise InputError(str(exc)) from exc


def first_pair(args):
    """The stereo frame pair at ``--frame`` and its source."""
    from ..io.video import open_frames

    if args.frame < 0:
        raise InputError(f"--frame must be >= 0, got {args.frame}")
    source = open_frames(args.input, right=args.right, sbs=bool(args.sbs), start_frame=args.frame,
                         end_frame=args.frame + 1)
    if not source.is_stereo:
        raise InputError("this command needs stereo input: give --right VIDEO or --sbs")
    left, right = source.first()
    return source, left, right


def write_png(path: Path, image: np.ndarray) -> None:
    """``cv.imwrite`` that raises when OpenCV cannot write the file."""
    if not cv.imwrite(str(path), image):
        raise RuntimeError(f"OpenCV could not write {path}")


def depth_summary(depth_mm: np.ndarray) -> dict:
    """Valid share and percentiles of a depth map (JSON-serialisable)."""
    valid = np.isfinite(depth_mm)
    out = {"valid_fraction": float(valid.mean())}
    if valid.any():
        p = np.percentile(depth_mm[valid], [5, 50, 95])
        out.update({"p5_mm": float(p[0]), "median_mm": float(p[1]), "p95_mm": float(p[2])})
    return out


def add_parser(subparsers, common: argparse.ArgumentParser) -> None:
    p = subparsers.add_parser("depth", parents=[common], help="depth map of a stereo clip's first frame",
                              description="Depth map (mm) of a stereo clip's first selected frame: rectify, "
                                          "disparity (SGBM or an ONNX model), Z = f B / (d + doffs).")
    p.add_argument("input", metavar="INPUT", help="video file or image folder (left view, or side by side)")
    add_stereo_arguments(p, required=True)
    p.add_argument("--frame", type=int, default=0, help="frame index to use (default %(default)s)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run ``amfst depth``; returns the exit code."""
    from ..stereo import colorize_depth, with_depth_colour_bar

    out = check_out_dir(args.out)
    source, left, right = first_pair(args)
    rectifier, depth = open_stereo_depth(args, source.size_wh)
    result = depth.compute(left, right, to_input_view=False)
    image, (lo, hi) = colorize_depth(result.depth_mm)
    report = {"input": source.describe(), "frame": args.frame, "rectified": rectifier is not None,
              "disparity": args.disparity, "focal_px": depth.focal_px, "baseline_mm": depth.baseline_mm,
              "doffs_px": depth.doffs_px, "colour_range_mm": [lo, hi], **depth_summary(result.depth_mm)}
    with RunFolder(out, command="depth", inputs=stereo_inputs(args), manifest="depth.json") as staged:
        np.save(staged.path("depth_mm.npy"), result.depth_mm)
        np.save(staged.path("disparity_px.npy"), result.disparity_px)
        write_png(staged.path("depth.png"), with_depth_colour_bar(image, (lo, hi)))
        write_png(staged.path("left.png"), result.left_r)
        staged.path("depth.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
        staged.commit()
    print(f"depth of frame {args.frame}: valid {report['valid_fraction']:.1%}, median "
          f"{report.get('median_mm', float('nan')):.1f} mm -> {out}")
    return 0
