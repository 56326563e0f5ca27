"""``amfst track``: track points through a mono or stereo video; write tracks, an annotated video and a report.

::

    amfst track INPUT [INPUT ...] [--right VIDEO | --sbs] [--calib FILE] [--start-frame S] [--end-frame E]
                [--points FILE | --grid PX | --features N] [--tracker {chain,mfst,amfst}] [--frames K]
                [--tau-px T] [--flow NAME] [--segmenter NAME] [--disparity NAME] [--depth-max-mm Z]
                [--config FILE] [--export cvat] --out DIR
                [--flow-model FILE] [--encoder-model FILE] [--points-model FILE]
                [--sam2-encoder FILE] [--sam2-decoder FILE] [--providers P] [--threads N]
                [--workers N | --dask ADDRESS]

The per-frame loop is :func:`amfst_cv.pipeline.run`: decode
(:func:`amfst_cv.io.video.open_frames`, streaming) and rectify the stereo pair
when ``--calib`` is given (``StereoRectifier``; the tracker sees the rectified
left view) in a prefetch thread -> instrument mask (``--segmenter``) ->
``tracker.init`` on the first frame, ``tracker.track`` on the others -> sinks:
the annotated H.264 video and the tracks files, each streamed from its own
thread (:mod:`amfst_cv.pipeline.sinks`), and the report's decision recorder.
Memory stays flat in the video's length: only per-frame counts and latencies
are kept.

Outputs in ``DIR``: ``tracks.npz``, ``tracks.csv`` (:class:`amfst_cv.io.tracks.Tracks`),
``annotated.mp4``, ``run.json`` (:mod:`amfst_cv.evaluation.run_report`), and unless ``--no-report``
``report.html`` with its PNG plots (:mod:`amfst_cv.evaluation.report_html`; the reliable sets and a few
frames' EPE matrices are collected during the loop by a ``DecisionRecorder``), and with ``--export cvat``
``annotations.xml`` (CVAT for video 1.1, :mod:`amfst_cv.io.cvat`, streamed by a sink like the others).

Several inputs (``amfst track A.mp4 B.mp4 --out DIR``): each is tracked by this same code into
``DIR/<stem>/`` (a run folder of its own), over local processes (``--workers``) or a Dask cluster
(``--dask``), and ``DIR`` gets ``summary.json`` and ``summary.md``: :mod:`amfst_cv.cli.batch`.

Decisions
---------
- Coordinates: tracks are in the frames the tracker sees: the rectified left
  view with ``--calib``, else the input's (left) view. A ``--points`` file is
  given in the *input's* left view (what a user sees in the video) and mapped
  into the rectified view (``StereoRectifier.rectify_points_left``).
  ``source_frame`` holds original video frame indices (``-1`` = held).
- ``--frames K`` is the tracker's ``k`` (chain: 1, MFST: 2..7, A-MFST: 2..8;
  default 1 for chain, 4 otherwise). ``--tracker`` also takes the short names
  of the evaluation tables (``amfst4``, ``mfst7``, ``chain+fb``, ``amfst4:paper``).
- Without ``--points``/``--grid``/``--features`` a ``--grid`` of
  :data:`DEFAULT_GRID_PX` pixels is used. With a segmenter, grid and corner
  points inside the first frame's instrument mask are dropped (they are not
  tissue; ``run.json`` counts them); points from a file are kept.
- ``--calib`` needs stereo input (it rectifies a pair); stereo input without
  ``--calib`` is tracked on the unrectified left view.
- Everything is validated (input, calibration, points, names, ``k``, output
  folder, config file) before the output folder is touched; outputs are written
  under temporary names and renamed together at the end
  (:class:`amfst_cv.io.run_folder.RunFolder`), so a failed run leaves no output
  under a final name and earlier outputs in ``DIR`` survive it; a run replaces
  the earlier run's files (``run.json`` lists them), never the user's.

Config file (``--config``, TOML or JSON): the options above by their long
name with underscores (``tau_px = 3.0``, ``tracker = "amfst"``, ``grid = 48``,
...), plus tables passed to the configuration classes: ``[tracker_config]``
(:class:`~amfst_cv.tracking.TrackerConfig`), ``[flow_config]`` (the flow
backend's config class, e.g. :class:`~amfst_cv.flow.LKConfig`),
``[annotation]`` (:class:`~amfst_cv.io.annotate.AnnotationStyle`),
``[field_of_view]`` (:class:`~amfst_cv.io.points.FieldOfViewConfig`),
``[feature_config]`` (:class:`~amfst_cv.io.points.FeaturesConfig`),
``[segmenter_config]`` (the segmenter's config), and with calibrated stereo
``[disparity_config]`` (e.g. :class:`~amfst_cv.stereo.disparity.SGBMConfig`) and
``[prompt_config]`` (:class:`~amfst_cv.segmentation.prompts.PromptConfig`).
Command-line flags win. Paths in the file (``points``, ``calib``, ``out``, ...)
are relative to the current folder, like paths on the command line.

Segmentation: with ``--segmenter NAME`` each tracked frame gets an instrument
mask (the tracker excludes predictions inside it, SPEC 4.6; the annotated video
shows it). On calibrated stereo input the segmenter also gets each frame's
depth (``--disparity``, SGBM by default, on the rectified pair) and, on the
first frame, the depth prompts (near pixels -> K-medoids centres,
``--depth-max-mm`` or automatic).
"""
from __future__ import annotations

import argparse
import contextlib
import datetime
import itertools
import logging
import time
from typing import Any

import numpy as np

from ..config import Config
from ..errors import InputError
from ..io.annotate import AnnotationStyle
from ..io.points import FeaturesConfig, FieldOfViewConfig, feature_points, grid_points, load_points, point_location
from ..evaluation.report_html import REPORT_NAME, DecisionRecorder, build_track_report
from ..evaluation.run_report import build_run_report, software_versions, write_run_report
from ..io.video import open_frames
from ..flow import FLOW_BACKENDS
from ..onnx import SessionConfig
from ..segmentation.base import SEGMENTERS
from ..stereo.disparity import DISPARITY_BACKENDS
from ..tracking import DEFAULT_K, K_RANGES, TRACKER_KINDS, TrackerConfig, check_k
from .common import (DISPARITY_MODEL_FIELDS, SAM2_MODEL_FIELDS, Option, RunFolder, backend_fields, build_from_flags,
                     check_out_dir, flags_for_fields, load_config_file, names_help, progress, resolve_options)

__all__ = ["add_parser", "run", "TRACK_OPTIONS", "DEFAULT_GRID_PX", "OUTPUT_NAMES"]

log = logging.getLogger(__name__)

#: Grid spacing, pixels, when no point source is given.
DEFAULT_GRID_PX = 32
#: Files written in the output folder.
OUTPUT_NAMES = ("tracks.npz", "tracks.csv", "annotated.mp4", "run.json")
#: ``--export`` formats and the file each adds to the output folder.
EXPORTS = {"cvat": "annotations.xml"}
#: Model-file flags and the ONNX flow backend config fields they fill
#: (:class:`~amfst_cv.flow.OnnxDenseConfig`, :class:`~amfst_cv.flow.OnnxSparseConfig`).
_ONNX_MODEL_FIELDS = {"flow_model": "model_path", "encoder_model": "encoder_path", "points_model": "points_path"}
_TABLES = ("tracker_config", "flow_config", "annotation", "field_of_view", "feature_config", "segmenter_config",
           "disparity_config", "prompt_config")


def _as_int(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"expected an integer, got {value!r}")
    return value


def _as_float(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"expected a number, got {value!r}")
    return float(value)


def _as_str(value: Any) -> str:
    if not isinstance(value, str):
        raise TypeError(f"expected a string, got {value!r}")
    return value


def _as_bool(value: Any) -> bool:
    if not isinstance(value, bool):
        raise TypeError(f"expected true or false, got {value!r}")
    return value


#: Settings that may come from ``--config`` (defaults here; the parser's defaults are None).
TRACK_OPTIONS: dict[str, Option] = {
    "right": Option(None, _as_str),
    "sbs": Option(False, _as_bool),
    "calib": Option(None, _as_str),
    "start_frame": Option(0, _as_int),
    "end_frame": Option(None, _as_int),
    "glob": Option(None, _as_str),
    "points": Option(None, _as_str),
    "points_view": Option("input", _as_str),
    "grid": Option(None, _as_int),
    "features": Option(None, _as_int),
    "tracker": Option("amfst", _as_str),
    "frames": Option(None, _as_int),
    "tau_px": Option(None, _as_float),
    "flow": Option("lk", _as_str),
    "segmenter": Option("none", _as_str),
    "disparity": Option("sgbm", _as_str),
    "depth_max_mm": Option(None, _as_float),
    "out": Option(None, _as_str),
    "export": Option(None, _as_str),
    "flow_model": Option(None, _as_str),
    "encoder_model": Option(None, _as_str),
    "points_model": Option(None, _as_str),
    "disparity_model": Option(None, _as_str),
    "sam2_encoder": Option(None, _as_str),
    "sam2_decoder": Option(None, _as_str),
    "providers": Option(None, _as_str),
    "threads": Option(None, _as_int),
}


#: Help strings read the defaults from the configuration, so they cannot drift from it.
_TRACKER_DEFAULTS = TrackerConfig()


def add_parser(subparsers, common: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Register ``amfst track``."""
    p = subparsers.add_parser(
        "track", parents=[common], help="track points through a video; write tracks, annotated video, report",
        description="Track tissue points through a mono or stereo video (A-MFST, MFST or chain) and write "
                    "tracks.npz, tracks.csv, annotated.mp4 and run.json into --out.")
    p.add_argument("input", metavar="INPUT", nargs="+",
                   help="video file or folder of images (left view for stereo); several: each is tracked into "
                        "DIR/<stem>/ with the same options, plus DIR/summary.json and DIR/summary.md")
    stereo = p.add_mutually_exclusive_group()
    stereo.add_argument("--right", metavar="VIDEO", default=None, help="right view (video file or image folder)")
    stereo.add_argument("--sbs", action="store_true", default=None,
                        help="INPUT holds the left and right views side by side")
    p.add_argument("--calib", metavar="FILE", default=None,
                   help="stereo calibration (OpenCV YAML with M1 D1 M2 D2 R T, or STIR calib.json); rectify first")
    p.add_argument("--start-frame", type=int, default=None, metavar="S",
                   help=f"first frame (default {TRACK_OPTIONS['start_frame'].default})")
    p.add_argument("--end-frame", type=int, default=None, metavar="E",
                   help="one past the last frame (exclusive; default: to the end)")
    p.add_argument("--glob", default=None, metavar="PATTERN",
                   help="image folders: file-name pattern of the frames (e.g. '*_endo.png')")
    pts = p.add_mutually_exclusive_group()
    pts.add_argument("--points", metavar="FILE", default=None,
                     help="query points: CSV with header x,y, .npy (N, 2), or CVAT XML (.xml: frame 0's points "
                          "shapes, e.g. an --export cvat file), in the view --points-view names")
    pts.add_argument("--grid", type=int, metavar="PX", default=None,
                     help=f"grid of points PX apart inside the field of view (default {DEFAULT_GRID_PX})")
    pts.add_argument("--features", type=int, metavar="N", default=None,
                     help="the N strongest corners (cv.goodFeaturesToTrack) inside the field of view")
    p.add_argument("--points-view", choices=("input", "rectified"), default=None,
                   help="with --calib: --points are given in the input's left view (default; they are mapped into "
                        "the rectified view that is tracked) or already in the rectified left view; tracks.npz "
                        "stores both (query_xy rectified, query_xy_input)")
    p.add_argument("--tracker", default=None, metavar="NAME",
                   help=f"{', '.join(TRACKER_KINDS)} (default {TRACK_OPTIONS['tracker'].default}); short names "
                        f"like amfst4, chain+fb also work")
    p.add_argument("--frames", type=int, default=None, metavar="K",
                   help="k, frames back-checked per frame (" + ", ".join(
                       f"{kind} {lo}" + (f"..{hi} (default {DEFAULT_K[kind]})" if hi > lo else "")
                       for kind, (lo, hi) in K_RANGES.items()) + ")")
    p.add_argument("--tau-px", type=float, default=None, metavar="T",
                   help=f"forward-backward error threshold, pixels (default {_TRACKER_DEFAULTS.tau_px:g})")
    p.add_argument("--flow", default=None, metavar="NAME",
                   help=f"flow backend: {names_help(FLOW_BACKENDS, TRACK_OPTIONS['flow'].default)}")
    p.add_argument("--segmenter", default=None, metavar="NAME",
                   help=f"instrument segmenter: {names_help(SEGMENTERS, TRACK_OPTIONS['segmenter'].default)}")
    p.add_argument("--disparity", default=None, metavar="NAME",
                   help="disparity backend for the segmenter's depth (stereo with --calib): "
                        f"{names_help(DISPARITY_BACKENDS, TRACK_OPTIONS['disparity'].default)}")
    p.add_argument("--depth-max-mm", type=float, default=None, metavar="Z",
                   help="near threshold of the depth prompts, mm (default: automatic from the depth histogram)")
    p.add_argument("--config", default=None, metavar="FILE", help="TOML or JSON settings; flags override them")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (required here or in --config)")
    p.add_argument("--export", default=None, metavar="FORMAT",
                   help=f"also write the tracks for an annotation tool: {', '.join(EXPORTS)} (CVAT for video 1.1, "
                        f"{EXPORTS['cvat']}: one points track per query point, label tissue)")
    p.add_argument("--no-report", action="store_true", default=False,
                   help="do not write report.html (and its PNG plots) into --out")
    onnx = p.add_argument_group("ONNX plug-ins (model files; the bundled models where the backend has one)")
    onnx.add_argument("--flow-model", default=None, metavar="FILE", help="dense flow model (--flow onnx-dense)")
    onnx.add_argument("--encoder-model", default=None, metavar="FILE", help="sparse flow encoder (--flow onnx-sparse)")
    onnx.add_argument("--points-model", default=None, metavar="FILE",
                      help="sparse flow point head (--flow onnx-sparse)")
    onnx.add_argument("--disparity-model", default=None, metavar="FILE",
                      help="stereo model (--disparity onnx; default: the bundled tiny_stereo.onnx)")
    onnx.add_argument("--sam2-encoder", default=None, metavar="FILE", help="SAM2 image encoder (--segmenter sam2-onnx)")
    onnx.add_argument("--sam2-decoder", default=None, metavar="FILE", help="SAM2 mask decoder (--segmenter sam2-onnx)")
    onnx.add_argument("--providers", default=None, metavar="LIST",
                      help="onnxruntime execution providers for every ONNX plug-in, comma-separated (default "
                           f"{','.join(SessionConfig().providers)})")
    onnx.add_argument("--threads", type=int, default=None, metavar="N",
                      help="onnxruntime intra-op threads of every ONNX plug-in (0 = all cores)")
    many = p.add_argument_group("many inputs (amfst track A B C --out DIR)")
    many.add_argument("--workers", type=int, default=1, metavar="N",
                      help="track up to N inputs side by side in local processes (default: %(default)s)")
    many.add_argument("--dask", metavar="ADDRESS", default=None,
                      help="track the inputs on a Dask distributed scheduler, e.g. tcp://host:8786 (the workers "
                           "must see the inputs and DIR at the same paths)")
    p.set_defaults(run=run)
    return p


# ----------------------------------------------------------------------------------------------------------
# validation and construction (nothing is written here)
# ----------------------------------------------------------------------------------------------------------

def _config_from(cls: type[Config], values: dict | None, what: str, **overrides) -> Config:
    try:
        return cls.from_dict(values or {}, **overrides)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: {' '.join(str(exc).split())}") from None


def _tracker_choice(opts: dict) -> tuple[str, int | None, dict]:
    """Tracker kind, k (None: the tracker's default) and extra options from --tracker / --frames, validated."""
    from ..tracking import parse_tracker_spec

    spec = opts["tracker"].strip().lower()
    frames = opts["frames"]
    if spec in TRACKER_KINDS:
        name, extra = spec, {}
        k = frames
    else:
        try:
            name, k_spec, extra = parse_tracker_spec(spec)
        except ValueError as exc:
            raise InputError(f"--tracker: {exc}; or give the kind ({', '.join(TRACKER_KINDS)}) with --frames K"
                             ) from None
        if frames is not None and frames != k_spec:
            raise InputError(f"--tracker {spec} fixes k = {k_spec}, but --frames is {frames}")
        k = k_spec
    if k is not None:
        try:
            k = check_k(name, k)
        except ValueError as exc:
            raise InputError(f"--frames {k}: {exc}") from None
    return name, k, extra


def _flag_list(dests) -> str:
    return ", ".join("--" + d.replace("_", "-") for d in dests)


def _flow_choice(opts: dict, tables: dict):
    """The flow backend, built by the library's one flow factory from ``[flow_config]`` and the model flags."""
    from ..flow import build_flow

    name = opts["flow"]
    model_given = [d for d in _ONNX_MODEL_FIELDS if opts[d] is not None]
    if model_given and name in FLOW_BACKENDS and "session" not in backend_fields(FLOW_BACKENDS.get(name)):
        verb = "applies" if len(model_given) == 1 else "apply"
        raise InputError(f"{_flag_list(model_given)} only {verb} to the ONNX flow backends, not to --flow {name}")
    return build_from_flags(build_flow, FLOW_BACKENDS, name, tables.get("flow_config"), opts, _ONNX_MODEL_FIELDS,
                            flag="--flow")


def _segmenter_choice(opts: dict, tables: dict):
    """The segmenter object, or None for ``none``."""
    name = opts["segmenter"]
    unused = [t for t in ("segmenter_config", "disparity_config", "prompt_config") if tables.get(t)]
    sam2_given = [d for d in SAM2_MODEL_FIELDS if opts[d] is not None]
    if name == "none":
        if unused or opts["depth_max_mm"] is not None or sam2_given:
            given = [f"[{t}]" for t in unused] + (["--depth-max-mm"] if opts["depth_max_mm"] is not None else [])
            given += ["--" + d.replace("_", "-") for d in sam2_given]
            verb = "applies" if len(given) == 1 else "apply"
            raise InputError(f"{', '.join(given)} only {verb} with a --segmenter")
        return None
    from ..segmentation.base import build_segmenter

    return build_from_flags(build_segmenter, SEGMENTERS, name, tables.get("segmenter_config"), opts,
                            SAM2_MODEL_FIELDS, flag="--segmenter")


def _check_session_flags(opts: dict, flow_config, segmenter) -> None:
    """--providers/--threads need at least one ONNX component (flow backend, segmenter or disparity)."""
    given = [d for d in ("providers", "threads") if opts[d] is not None]
    if not given:
        return
    components = [flow_config, getattr(segmenter, "config", None)]
    disparity_onnx = (segmenter is not None and opts["disparity"] in DISPARITY_BACKENDS
                      and "session" in backend_fields(DISPARITY_BACKENDS.get(opts["disparity"])))
    if not disparity_onnx and not any(c is not None and "session" in c.field_names()
                                      for c in components if isinstance(c, Config)):
        verb = "applies" if len(given) == 1 else "apply"
        raise InputError(f"{_flag_list(given)} only {verb} to ONNX plug-ins (--flow onnx-dense/onnx-sparse, "
                         f"--segmenter sam2-onnx, --disparity onnx), not to --flow {opts['flow']} with --segmenter "
                         f"{opts['segmenter']}")


def _check_used_options(opts: dict, segmenter, rectifier) -> None:
    """Refuse options that would be accepted and silently do nothing (issue: do the work or say no)."""
    disparity_default = TRACK_OPTIONS["disparity"].default
    given = (["--disparity " + opts["disparity"]] if opts["disparity"] != disparity_default else []) \
        + (["--disparity-model"] if opts["disparity_model"] is not None else [])
    if given and (segmenter is None or rectifier is None):
        why = "a --segmenter" if segmenter is None else "stereo input with --calib"
        raise InputError(f"{' and '.join(given)} computes depth for the instrument mask; it needs {why}")
    if segmenter is not None and rectifier is None and getattr(segmenter, "needs_prompts", False):
        raise InputError(f"--segmenter {opts['segmenter']} is prompted by the near (instrument) pixels of frame 0's "
                         f"depth, which needs stereo input with --calib; on mono video use --segmenter classical")


def _segmentation_stage(segmenter, opts: dict, tables: dict, rectifier):
    """The one :class:`~amfst_cv.segmentation.stage.SegmentationStage` (None without a segmenter).

    On calibrated stereo it gets each rectified pair's depth and the frame-0 depth prompts.
    """
    _check_used_options(opts, segmenter, rectifier)
    if segmenter is None:
        return None
    depth = None
    prompt_config = None
    if rectifier is not None:
        from ..segmentation.prompts import PromptConfig
        from ..stereo.depth import StereoDepth
        from ..stereo.disparity import build_disparity

        backend = build_from_flags(build_disparity, DISPARITY_BACKENDS, opts["disparity"],
                                   tables.get("disparity_config"), opts, DISPARITY_MODEL_FIELDS, flag="--disparity")
        depth = StereoDepth(backend, focal_px=rectifier.focal_px, baseline_mm=rectifier.baseline_mm,
                            doffs_px=rectifier.doffs_px)
        overrides = {} if opts["depth_max_mm"] is None else {"depth_max_mm": opts["depth_max_mm"]}
        prompt_config = _config_from(PromptConfig, tables.get("prompt_config"), "[prompt_config]", **overrides)
    elif tables.get("disparity_config") or tables.get("prompt_config") or opts["depth_max_mm"] is not None:
        raise InputError("depth settings (--depth-max-mm, [disparity_config], [prompt_config]) need stereo input "
                         "with --calib")
    from ..segmentation.stage import SegmentationStage

    return SegmentationStage(segmenter, depth=depth, prompt_config=prompt_config)


def _query_points(opts: dict, first_input_left: np.ndarray, first_tracked: np.ndarray, rectifier, tables: dict,
                  first_mask: np.ndarray | None) -> tuple[np.ndarray, dict]:
    """Query points in the tracked view, and a description for the report.

    Grid and corner points that fall in the first frame's instrument mask are dropped (they
    are not tissue); points from a file are kept as given.
    """
    pts, info = _candidate_points(opts, first_input_left, first_tracked, rectifier, tables)
    if first_mask is None or info["source"] == "file":
        return pts, info
    xi = np.clip(np.round(pts[:, 0]).astype(np.int64), 0, first_mask.shape[1] - 1)
    yi = np.clip(np.round(pts[:, 1]).astype(np.int64), 0, first_mask.shape[0] - 1)
    on_tool = first_mask[yi, xi]
    if on_tool.all():
        raise InputError(f"all {len(pts)} {info['source']} points lie in the first frame's instrument mask")
    info["dropped_on_instrument"] = int(on_tool.sum())
    return pts[~on_tool], info


def _candidate_points(opts: dict, first_input_left: np.ndarray, first_tracked: np.ndarray, rectifier, tables: dict
                      ) -> tuple[np.ndarray, dict]:
    from .._validate import points_inside

    h_in, w_in = first_input_left.shape[:2]
    if opts["points_view"] not in ("input", "rectified"):
        raise InputError(f"--points-view must be input or rectified, got {opts['points_view']!r}")
    if opts["points_view"] == "rectified" and (rectifier is None or opts["points"] is None):
        raise InputError("--points-view rectified needs --points and a stereo calibration (--calib)")
    if opts["points"] is not None and opts["points_view"] == "rectified":
        pts = load_points(opts["points"], shape_hw=first_tracked.shape[:2])
        return pts, {"source": "file", "file": str(opts["points"]), "view": "rectified"}
    if opts["points"] is not None:
        pts_in = load_points(opts["points"], shape_hw=(h_in, w_in))
        pts = pts_in if rectifier is None else rectifier.rectify_points_left(pts_in)
        inside = points_inside(pts, first_tracked.shape[:2])
        if not inside.all():
            bad = int(np.flatnonzero(~inside)[0])
            raise InputError(f"points file {opts['points']}: {int((~inside).sum())} point(s) fall outside the "
                             f"rectified left view, first at {point_location(opts['points'], bad)}: "
                             f"({pts_in[bad, 0]:.1f}, {pts_in[bad, 1]:.1f})")
        return pts, {"source": "file", "file": str(opts["points"]), "view": "input"}
    if opts["features"] is not None:
        if opts["features"] < 1:
            raise InputError(f"--features must be >= 1, got {opts['features']}")
        cfg = _config_from(FeaturesConfig, tables.get("feature_config"), "[feature_config]")
        pts = feature_points(first_tracked, opts["features"], config=cfg)
        return pts, {"source": "features", "requested": int(opts["features"]), "config": cfg.to_dict()}
    spacing = DEFAULT_GRID_PX if opts["grid"] is None else opts["grid"]
    if spacing < 1:
        raise InputError(f"--grid must be >= 1 pixel, got {spacing}")
    cfg = _config_from(FieldOfViewConfig, tables.get("field_of_view"), "[field_of_view]")
    pts = grid_points(first_tracked, spacing, config=cfg)
    return pts, {"source": "grid", "spacing_px": int(spacing), "field_of_view": cfg.to_dict()}


def _rectifier(opts: dict, source):
    if opts["calib"] is None:
        return None
    if not source.is_stereo:
        raise InputError("--calib rectifies a stereo pair: give --right VIDEO or --sbs as well")
    from ..stereo.calibration import StereoRectifier, load_calibration

    calib = load_calibration(opts["calib"])
    return StereoRectifier(calib, source.size_wh)


# ----------------------------------------------------------------------------------------------------------
# the command
# ----------------------------------------------------------------------------------------------------------

def run(args: argparse.Namespace, *, on_frame=None) -> int:
    """Run ``amfst track`` (see the module docstring); returns the exit code.

    ``on_frame(result, n_frames)``, when given, is called after every tracked frame with the
    :class:`~amfst_cv.pipeline.FrameResult` and the expected frame count (``amfst app``'s progress).
    Several inputs go to :func:`amfst_cv.cli.batch.run_batch` (``DIR/<stem>/`` each and a summary);
    one input is tracked here into ``DIR`` itself.
    """
    inputs = list(args.input) if isinstance(args.input, (list, tuple)) else [args.input]
    if len(inputs) > 1:
        from .batch import run_batch

        return run_batch(args, inputs)
    if getattr(args, "dask", None) is not None:
        raise InputError("--dask spreads several inputs over a cluster; with one INPUT the run is in this process "
                         "(drop --dask, or give more inputs)")
    one = argparse.Namespace(**vars(args))
    one.input = inputs[0]
    return _run_one(one, on_frame=on_frame)


def _settings(args: argparse.Namespace) -> tuple[dict, dict, list[str]]:
    """The options (command line over ``--config`` over defaults), the config tables and the export files.

    Raises :class:`InputError` on what can be told without any input: a missing ``--out``, options that
    exclude each other, an unknown export format.
    """
    file_values = load_config_file(args.config) if args.config else {}
    opts = resolve_options(args, TRACK_OPTIONS, file_values, tables=_TABLES,
                           source=f"config file {args.config}" if args.config else "config")
    tables = {name: opts.pop(name) for name in _TABLES if name in opts}
    if opts["out"] is None:
        raise InputError("give the output folder with --out DIR (or out = \"DIR\" in --config)")
    if opts["right"] is not None and opts["sbs"]:
        raise InputError("give either --right VIDEO or --sbs, not both")
    if sum(opts[k] is not None for k in ("points", "grid", "features")) > 1:
        raise InputError("give at most one of --points, --grid, --features")
    if opts["export"] is not None and opts["export"] not in EXPORTS:
        raise InputError(f"--export: unknown format {opts['export']!r}; use {', '.join(EXPORTS)}")
    exports = [EXPORTS[opts["export"]]] if opts["export"] is not None else []
    return opts, tables, exports


def _choices(opts: dict, tables: dict) -> dict[str, Any]:
    """Tracker, flow backend, configurations and segmenter from the options, validated (no input read)."""
    kind, k, tracker_extra = _tracker_choice(opts)
    flow = _flow_choice(opts, tables)
    tracker_values = dict(tables.get("tracker_config") or {})
    tracker_values.update(tracker_extra.get("config", {}))
    if opts["tau_px"] is not None:
        tracker_values["tau_px"] = opts["tau_px"]
    tracker_config = _config_from(TrackerConfig, tracker_values, "tracker configuration")
    style = _config_from(AnnotationStyle, tables.get("annotation"), "[annotation]")
    segmenter = _segmenter_choice(opts, tables)
    _check_session_flags(opts, getattr(flow, "config", None), segmenter)
    return {"kind": kind, "k": k, "tracker_extra": tracker_extra, "flow": flow, "tracker_config": tracker_config,
            "style": style, "segmenter": segmenter}


def check_shared_options(args: argparse.Namespace) -> dict:
    """Validate everything that does not depend on the input, as one run would (for many inputs).

    Returns the resolved options (``out`` included).
    """
    opts, tables, _exports = _settings(args)
    _choices(opts, tables)
    return opts


def _run_one(args: argparse.Namespace, *, on_frame=None) -> int:
    """Track the one input ``args.input`` into ``--out``."""
    wall_start = time.perf_counter()
    started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    opts, tables, exports = _settings(args)

    # --- validate everything before touching the output folder ---
    out_dir = check_out_dir(opts["out"])
    chosen = _choices(opts, tables)
    kind, k, tracker_extra, flow = chosen["kind"], chosen["k"], chosen["tracker_extra"], chosen["flow"]
    flow_name, flow_config = opts["flow"], getattr(flow, "config", None)
    tracker_config, style, segmenter = chosen["tracker_config"], chosen["style"], chosen["segmenter"]
    from ..tracking import make_tracker

    source = open_frames(args.input, right=opts["right"], sbs=bool(opts["sbs"]), start_frame=opts["start_frame"],
                         end_frame=opts["end_frame"], glob=opts["glob"])
    rectifier = _rectifier(opts, source)
    segmentation = _segmentation_stage(segmenter, opts, tables, rectifier)
    # frame 0 is decoded and rectified once, here (the query points and the first mask need it); the
    # loop goes on from the same decoder
    frames = iter(source)
    with contextlib.closing(frames):
        first_input = next(frames)
        first_view = first_input if rectifier is None else rectifier.rectify(*first_input)
        first_left = first_input[0] if source.is_stereo else first_input
        first_tracked, first_right = first_view if source.is_stereo else (first_view, None)
        # the first frame's mask starts the segmenter's sequence; it is reused for frame 0 in the loop
        first_mask = segmentation(first_tracked, first_right, 0) if segmentation is not None else None
        query_xy, points_info = _query_points(opts, first_left, first_tracked, rectifier, tables, first_mask)
        try:
            tracker = make_tracker(kind, k=k, flow=flow, config=tracker_config,
                                   variant=tracker_extra.get("variant"))
        except ValueError as exc:
            raise InputError(flags_for_fields(" ".join(str(exc).split()), _ONNX_MODEL_FIELDS)) from None
        k = tracker.k  # the tracker's default when --frames was not given
        _check_memory(len(query_xy), tracker, first_tracked)
        log.info("%r; %d points (%s); tracker %s k=%d, flow %s", source, len(query_xy), points_info["source"],
                 kind, k, flow_name)

        parameters = dict(opts)
        parameters.update(input=str(args.input), config=args.config, tracker_kind=kind, k=k,
                          variant=tracker_extra.get("variant"),
                          tracker_config=tracker.config.to_dict(),  # after the variant, as the tracker runs
                          flow_config=flow_config.to_dict() if flow_config is not None else None,
                          annotation=style.to_dict(), segmenter=opts["segmenter"],
                          segmenter_config=_config_dict(segmenter))
        input_info: dict[str, Any] = {"frames": source.describe(), "points": dict(points_info, n=int(len(query_xy))),
                                      "coordinates": "rectified left view" if rectifier is not None else
                                      ("left view" if source.is_stereo else "input view")}
        if rectifier is not None:
            input_info["rectification"] = {"calibration": str(opts["calib"]), "focal_px": rectifier.focal_px,
                                           "baseline_mm": rectifier.baseline_mm}
        # the frames the tracker sees, frame 0 first; the others are rectified in the prefetch thread
        rest = frames if rectifier is None else (rectifier.rectify(left, right) for left, right in frames)
        tracked_frames = itertools.chain([first_view], rest)

        with tracker, RunFolder(out_dir, command="track", inputs=_input_paths(args, opts), manifest="run.json",
                                    expected=OUTPUT_NAMES) as staged:
            want_report = not getattr(args, "no_report", False)
            recorder = DecisionRecorder(source.n_frames, start_frame=source.start_frame) if want_report else None
            meta = {"tracker": kind, "k": k, "flow": flow_name, "parameters": parameters,
                    "coordinates": input_info["coordinates"]}
            figures, versions = _track_and_write(
                tracked_frames, source, rectifier, segmentation, first_mask, tracker, query_xy, style, staged,
                meta=meta, size_wh=(first_tracked.shape[1], first_tracked.shape[0]), quiet=bool(args.quiet),
                recorder=recorder, cvat_name=EXPORTS["cvat"] if exports else None, on_frame=on_frame)
            n_tracked = len(figures["frame_indices"])
            if n_tracked != input_info["frames"]["n_frames"]:
                # the container's count was an over-estimate (a truncated file): report what was tracked
                input_info["frames"]["n_frames_container"] = input_info["frames"]["n_frames"]
                input_info["frames"]["n_frames"] = int(n_tracked)
                input_info["frames"]["end_frame"] = int(source.start_frame + n_tracked)
            command = _equivalent_command(args.input, dict(opts, frames=k, tau_px=tracker.config.tau_px), args.config)
            report = build_run_report(command=command, started_utc=started,
                                      wall_seconds=time.perf_counter() - wall_start, parameters=parameters,
                                      input_info=input_info, n_points=len(query_xy), versions=versions,
                                      outputs=list(OUTPUT_NAMES) + exports + ([REPORT_NAME] if want_report else []),
                                      **figures)
            report["wall_seconds"] = time.perf_counter() - wall_start
            written = write_run_report(staged.path("run.json"), report)
            if want_report:  # from the mapping run.json holds: the page shows what the file says
                for name, data in build_track_report(written, recorder, video_name="annotated.mp4").items():
                    staged.path(name).write_bytes(data)
            staged.commit()
    lat = report["latency"]["tracker_ms"]
    vis = np.asarray(report["per_frame"]["visible"])
    print(f"tracked {len(query_xy)} points through {n_tracked} frames with {kind}{k} ({flow_name}); "
          f"visible at the end: {int(vis[-1])}; tracker latency median {_fmt_ms(lat['median_ms'])}, "
          f"P95 {_fmt_ms(lat['p95_ms'])}; wrote {', '.join(report['outputs'])} to {out_dir}")
    return 0


def _input_paths(args, opts: dict) -> list:
    """Every file or folder the run reads (none may lie inside --out)."""
    return [args.input, args.config] + [opts[k] for k in ("right", "calib", "points", *_ONNX_MODEL_FIELDS,
                                                         "disparity_model", *SAM2_MODEL_FIELDS)]


def available_memory_bytes() -> int | None:
    """``MemAvailable`` of ``/proc/meminfo`` (Linux), bytes; None where the system does not say."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


#: A run may plan to use at most this share of the memory available when it starts.
MEMORY_SHARE = 0.8


def _check_memory(n_points: int, tracker, frame: np.ndarray) -> None:
    """Stop before the run starts when its estimated memory exceeds what the machine has free.

    The tracks are streamed to disk, so the video's length does not count: one step's working
    set over the tracker's candidates, the frames of features its memory holds, and those prepared
    ahead by the prefetch thread (its queue, the one being made and the previous one).
    """
    from ..tracking.memory import estimate_run_bytes

    need = estimate_run_bytes(n_points, 0, tracker.k, frame_bytes=frame.shape[0] * frame.shape[1],
                              frames_held=tracker.frames_held_bound() + PREFETCH_FRAMES + 2)
    have = available_memory_bytes()
    if have is not None and need > MEMORY_SHARE * have:
        raise InputError(f"{n_points} points need about {need / 2**30:.1f} GiB, more than "
                         f"{MEMORY_SHARE:.0%} of the {have / 2**30:.1f} GiB available; use fewer points "
                         f"(a larger --grid)")


def _equivalent_command(input_path, opts: dict, config_path) -> list[str]:
    """A command line that reproduces the run: every resolved option, defaults included.

    Options left unset (None, resolved by the library at run time, e.g. the tracker's default ``k``)
    and switches that are off are the only ones not written; both mean "the default" on any command
    line, so the command reproduces the run as long as the package version is the same.
    """
    cmd = ["amfst", "track", str(input_path)]
    for name, value in opts.items():
        if value is None or value is False:
            continue
        flag = "--" + name.replace("_", "-")
        cmd += [flag] if value is True else [flag, str(value)]
    if config_path:
        cmd += ["--config", str(config_path)]
    return cmd


def _fmt_ms(value) -> str:
    return "n/a" if value is None else f"{value:.1f} ms"


def _config_dict(obj) -> dict | None:
    cfg = getattr(obj, "config", None)
    return cfg.to_dict() if isinstance(cfg, Config) else None


#: Frames decoded (and rectified) ahead of the tracker, and annotated frames queued for the encoder.
PREFETCH_FRAMES = 3
SINK_QUEUE_FRAMES = 4


def _track_and_write(frames, source, rectifier, segmentation, first_mask, tracker, query_xy, style, staged, *,
                     meta: dict, size_wh: tuple[int, int], quiet: bool, recorder=None, cvat_name: str | None = None,
                     on_frame=None) -> tuple[dict, dict]:
    """Run the pipeline into the streaming sinks (video, tracks, report) and close them.

    Parameters
    ----------
    frames : iterable
        The tracked view's frames (rectified pairs with ``--calib``), frame 0 first.
    meta : dict
        The tracks files' description; the software versions are added here.
    cvat_name : str or None
        Also stream the tracks into this CVAT XML file (``--export cvat``).
    on_frame : callable or None
        ``on_frame(result, n_frames)`` after each frame.

    Returns
    -------
    figures : dict
        Per-frame scalars (the only per-frame data kept): ``frame_indices``, ``visible_counts``,
        ``tracker_seconds``, ``flow_seconds``, ``frame_seconds``.
    versions : dict
        :func:`software_versions` once the loop has run (every plug-in it used is imported),
        as written in the tracks files.
    """
    from ..pipeline import run as run_pipeline
    from ..io.cvat import CvatSink
    from ..pipeline.sinks import CallbackSink, ThreadedSink, TracksSink, VideoSink, aborting
    from ..stereo.sparse_depth import visible_points_xyz_mm

    start = source.start_frame
    state = {"disparity": None}  # sparse stereo matching of the tracked points, seeded by the last frame

    def points_xyz_mm(result):
        points, state["disparity"] = visible_points_xyz_mm(result.frame, result.right, result.step.positions_xy,
                                                           result.step.visible, rectifier,
                                                           previous_disparity_px=state["disparity"])
        return points

    def segment(left, right, i):
        return first_mask if i == 0 else segmentation(left, right, i)

    xyz = points_xyz_mm if rectifier is not None else None
    figures: dict[str, list] = {"frame_indices": [], "visible_counts": [], "tracker_seconds": [],
                                "flow_seconds": [], "frame_seconds": []}
    # every output file exists before the first frame (a folder removed mid-run loses them all); the
    # tracks writer finalises onto the staged names, which the staging commit renames; from the first
    # file on, any failure (a signal included) aborts the sinks, which removes what they wrote
    with aborting(ThreadedSink(TracksSink(staged.root, query_xy, query_frame=start, xyz=xyz,
                                          npz_name=staged.path("tracks.npz").name,
                                          csv_name=staged.path("tracks.csv").name),
                               depth=SINK_QUEUE_FRAMES)) as tracks, \
            aborting(ThreadedSink(VideoSink(staged.path("annotated.mp4"), source.fps, size_wh=size_wh, style=style),
                                  depth=SINK_QUEUE_FRAMES)) as video, \
            aborting(CvatSink(staged.path(cvat_name), len(query_xy), size_wh, start_frame=start)
                     if cvat_name else CallbackSink(lambda r: None)) as cvat, \
            progress(None, total=source.n_frames, desc="amfst track", quiet=quiet) as bar:
        sinks = [video, tracks, cvat] + ([CallbackSink(lambda r: recorder.add(r.step, r.frame))] if recorder else [])
        results = run_pipeline(frames, query_xy, tracker, start_frame=start,
                               segment=segment if segmentation is not None else None, sinks=sinks,
                               prefetch=PREFETCH_FRAMES)
        # closing() stops the prefetch thread here, whatever interrupts the loop (a signal in this
        # frame would otherwise leave the generator, and its decoding thread, to the garbage collector)
        with contextlib.closing(results):
            for r in results:
                figures["frame_indices"].append(r.index)
                figures["visible_counts"].append(int(r.step.visible.sum()))
                figures["tracker_seconds"].append(r.tracker_s)
                figures["flow_seconds"].append(r.flow_s)
                figures["frame_seconds"].append(r.frame_s)
                bar.update(1)
                if on_frame is not None:
                    on_frame(r, source.n_frames)
        video.close()
        cvat.close()
        versions = software_versions()
        tracks.close(meta=dict(meta, versions=versions),
                     query_xy_input=None if rectifier is None else rectifier.unrectify_points_left(query_xy))
    return figures, versions
