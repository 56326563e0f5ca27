"""``amfst synth OUT``: synthetic clips with dense ground truth (SPEC 7.3).

Without ``--stir-layout``: one clip, ``OUT/video.mp4`` + ``OUT/gt.npz``
(+ ``OUT/right.mp4`` with ``--stereo``). With ``--stir-layout``: ``--clips N``
stereo clips (seeds ``S, S+1, ...``) as a STIR tree under ``OUT/<dir>/`` that
``amfst eval OUT`` reads. Videos are lossy mp4 (``mp4v``); the truth is exact.
``--preset hard`` is :meth:`~amfst_cv.synth.SynthConfig.hard` (long hand-held
clip, large zoom and roll, shakes with motion blur, smoke, highlights tied to
the light, two instruments at once, one resting on the tissue); the explicit
flags override a preset's values. Any :class:`~amfst_cv.synth.SynthConfig`
field can be set with ``--set KEY=VALUE`` (VALUE parsed as JSON, else taken as
a string).
"""
from __future__ import annotations

import argparse
import json
import sys

from ..config import parse_key_values
from ..errors import InputError
from .common import RunFolder, check_out_dir, progress

#: ``SynthConfig.PRESETS``, spelt out so that building the parser does not import amfst_cv.synth (about 0.2 s)
_PRESETS = ("default", "small", "hard")


def add_parser(subparsers, common) -> None:
    p = subparsers.add_parser(
        "synth", parents=[common], help="render synthetic clips with dense ground truth",
        description="Render synthetic endoscopic clips (real texture, deformation, camera zoom/pan/roll, moving "
                    "light, instrument passes, noise) with exact truth: a single clip (video.mp4, gt.npz, "
                    "right.mp4 with --stereo) or a STIR-layout tree (--stir-layout).")
    p.add_argument("out", help="output folder")
    p.add_argument("--stir-layout", action="store_true", help="write a STIR-layout tree of --clips stereo clips")
    p.add_argument("--clips", type=int, default=1, help="number of clips with --stir-layout (default: 1)")
    p.add_argument("--stereo", action="store_true", help="also write right.mp4 (single-clip mode)")
    p.add_argument("--preset", choices=_PRESETS, default="default",
                   help="default: 640x512, 150 frames, 1024 points; small: 160x128, 40 frames, 64 points; "
                        "hard: 640x512, 300 frames at 10 fps, 1024 points, hand-held camera with shakes and motion "
                        "blur, zoom 1.5x, roll 18 deg, smoke, highlights, two instruments at once, one resting")
    p.add_argument("--frames", type=int, default=None, help="frames per clip")
    p.add_argument("--seed", type=int, default=None, help="seed (clip i of a STIR tree uses seed + i)")
    p.add_argument("--width", type=int, default=None, help="image width, pixels")
    p.add_argument("--height", type=int, default=None, help="image height, pixels")
    p.add_argument("--points", type=int, default=None, help="ground-truth points per clip")
    p.add_argument("--passes", type=int, default=None, help="instrument passes per clip")
    p.add_argument("--fps", type=float, default=None, help="frame rate of the videos")
    p.add_argument("--dir-name", default="synth", help="the <dir> of the STIR layout (default: synth)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="any SynthConfig field, e.g. --set zoom_max=1.2 (repeatable)")
    p.set_defaults(run=run)


def _build_config(args: argparse.Namespace):
    from ..synth import SynthConfig

    for flag, value, low in (("--clips", args.clips, 1), ("--frames", args.frames, 2), ("--width", args.width, 32),
                             ("--height", args.height, 32), ("--points", args.points, 1),
                             ("--passes", args.passes, 0), ("--seed", args.seed, 0)):
        if value is not None and value < low:
            raise InputError(f"{flag} must be >= {low}, got {value}")
    if args.fps is not None and not args.fps > 0:
        raise InputError(f"--fps must be > 0, got {args.fps}")
    values = parse_key_values(args.overrides)
    for key, value in (("n_frames", args.frames), ("seed", args.seed), ("width_px", args.width),
                       ("height_px", args.height), ("n_points", args.points), ("n_passes", args.passes),
                       ("fps", args.fps)):
        if value is not None:
            values[key] = value
    try:
        return SynthConfig.preset(args.preset, **values)
    except (TypeError, ValueError) as exc:
        raise InputError(str(exc)) from exc


#: The synth run's own manifest (config, layout; ``outputs`` is added at commit).
SYNTH_MARKER = ".amfst-synth.json"


def run(args: argparse.Namespace) -> int:
    from ..synth import SynthWriteConfig, load_truth, write_clip, write_stir_layout

    cfg = _build_config(args)
    out = check_out_dir(args.out)
    try:
        wc = SynthWriteConfig(dir_name=args.dir_name, stereo=bool(args.stereo or args.stir_layout))
    except (TypeError, ValueError) as exc:
        raise InputError(str(exc)) from exc
    n_clips = args.clips if args.stir_layout else 1
    if not args.stir_layout and args.clips != 1:
        raise InputError("--clips needs --stir-layout (a single clip is written without it)")
    # written into the run folder's staging and committed as one set: an earlier synth's files never
    # mix with this one's, a failed run leaves the old one intact, and the user's own files stay
    bar = progress(None, total=n_clips * cfg.n_frames, desc="synth", quiet=args.quiet)
    try:
        expected = [SYNTH_MARKER] + ([wc.dir_name] if args.stir_layout else
                                     ["video.mp4", "gt.npz"] + (["right.mp4"] if wc.stereo else []))
        with RunFolder(out, command="synth", manifest=SYNTH_MARKER, expected=expected) as staged:
            stage = staged.root
            if args.stir_layout:
                seqs = write_stir_layout(stage, [cfg.seed + i for i in range(n_clips)], base_config=cfg,
                                         write_config=wc, on_frame=bar.update)
                where = f"{len(seqs)} clip(s) under {out / wc.dir_name}"
            else:
                write_clip(stage, cfg, write_config=wc, on_frame=bar.update)
                truth = load_truth(stage / "gt.npz")
                where = (f"{out / 'video.mp4'}{' + right.mp4' if wc.stereo else ''} and {out / 'gt.npz'}; "
                         f"{100 * truth.occluded.any(0).mean():.1f} % of the points are occluded at least once")
            staged.path(SYNTH_MARKER).write_text(json.dumps({"config": cfg.to_dict(),
                                                             "stir_layout": bool(args.stir_layout),
                                                             "clips": n_clips}, indent=1) + "\n")
            staged.commit()
    finally:
        bar.close()
    print(f"amfst synth: wrote {where} ({cfg.n_frames} frames of {cfg.width_px}x{cfg.height_px}, "
          f"{cfg.n_points} points, seed {cfg.seed})", file=sys.stdout)
    return 0
