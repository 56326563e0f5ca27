"""``amfst prompts``: depth threshold and K-medoids prompt points of a stereo clip's first frame.

::

    amfst prompts INPUT (--right VIDEO | --sbs) (--calib FILE | --focal-px F --baseline-mm B)
                  [--depth-max-mm Z] [--positive N] [--negative N] [--seed S] [--disparity NAME]
                  [--disparity-model FILE] [--frame N] --out DIR

The paper's figure 2 as files, in the rectified left view (``--calib``) or the
given view: ``depth.png`` (colour map), ``near_mask.png`` (uint8, 255 = nearer
than the threshold), ``prompts.png`` (the frame with the near mask tinted,
positive prompts as green discs, negative ones as red crosses),
``prompts.csv`` (``x,y,label``; 1 = instrument, 0 = background) and
``prompts.json`` (threshold, whether it was automatic, the points, the
prompt configuration). Without ``--depth-max-mm`` the threshold is automatic
(Otsu on the depth histogram, accepted only for well separated classes; see
:mod:`amfst_cv.segmentation.prompts`); when no near object is found the
files are still written, with no points, and the command says so.
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from ..errors import InputError
from .common import RunFolder, check_out_dir
from .depth_cmd import add_stereo_arguments, first_pair, open_stereo_depth, stereo_inputs, write_png

__all__ = ["add_parser", "run"]


def add_parser(subparsers, common: argparse.ArgumentParser) -> None:
    p = subparsers.add_parser("prompts", parents=[common], help="depth-based instrument prompt points (frame 0)",
                              description="Near-pixel mask and K-medoids prompt points of a stereo clip's first "
                                          "selected frame (the instrument is nearer than the tissue).")
    p.add_argument("input", metavar="INPUT", help="video file or image folder (left view, or side by side)")
    add_stereo_arguments(p, required=True)
    p.add_argument("--depth-max-mm", type=float, default=None,
                   help="near threshold, mm (default: automatic from the depth histogram)")
    from ..segmentation.prompts import PromptConfig

    defaults = PromptConfig()   # the help reads the configuration's defaults: it cannot drift from them
    p.add_argument("--positive", type=int, default=None,
                   help=f"positive prompt points (default {defaults.n_positive})")
    p.add_argument("--negative", type=int, default=None,
                   help=f"negative prompt points on far tissue (default {defaults.n_negative})")
    p.add_argument("--seed", type=int, default=None, help=f"K-medoids seed (default {defaults.seed})")
    p.add_argument("--frame", type=int, default=0, help="frame index to use (default %(default)s)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.set_defaults(run=run)


def _prompt_config(args):
    from ..segmentation.prompts import PromptConfig

    values = {}
    for key, value in (("depth_max_mm", args.depth_max_mm), ("n_positive", args.positive),
                       ("n_negative", args.negative), ("seed", args.seed)):
        if value is not None:
            values[key] = value
    try:
        return PromptConfig(**values)
    except ValueError as exc:
        raise InputError(str(exc)) from exc


def run(args: argparse.Namespace) -> int:
    """Run ``amfst prompts``; returns the exit code."""
    from ..segmentation.prompts import depth_prompts, draw_prompts
    from ..stereo import colorize_depth

    out = check_out_dir(args.out)
    config = _prompt_config(args)
    source, left, right = first_pair(args)
    rectifier, depth = open_stereo_depth(args, source.size_wh)
    result = depth.compute(left, right, to_input_view=False)
    prompts = depth_prompts(result.depth_mm, config=config)
    depth_image, (lo, hi) = colorize_depth(result.depth_mm)
    points, labels = prompts.points_and_labels()
    report = {"input": source.describe(), "frame": args.frame, "rectified": rectifier is not None,
              "threshold_mm": None if prompts.empty else prompts.threshold_mm, "automatic": prompts.automatic,
              "near_fraction": float(prompts.near_mask.mean()),
              "positive_xy": prompts.positive_xy.tolist(), "negative_xy": prompts.negative_xy.tolist(),
              "colour_range_mm": [lo, hi], "prompt_config": config.to_dict()}
    csv_lines = ["x,y,label"] + [f"{x:.1f},{y:.1f},{int(lab)}" for (x, y), lab in zip(points, labels)]
    with RunFolder(out, command="prompts", inputs=stereo_inputs(args), manifest="prompts.json") as staged:
        write_png(staged.path("depth.png"), depth_image)
        write_png(staged.path("near_mask.png"), prompts.near_mask.astype(np.uint8) * 255)
        write_png(staged.path("prompts.png"), draw_prompts(result.left_r, prompts))
        staged.path("prompts.csv").write_text("\n".join(csv_lines) + "\n", encoding="utf-8")
        staged.path("prompts.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
        staged.commit()
    if prompts.empty:
        print(f"no near object found on frame {args.frame} (no prompt points) -> {out}")
    else:
        how = "automatic" if prompts.automatic else "given"
        print(f"threshold {prompts.threshold_mm:.1f} mm ({how}), near pixels {report['near_fraction']:.1%}, "
              f"{len(prompts.positive_xy)} positive / {len(prompts.negative_xy)} negative prompts -> {out}")
    return 0
