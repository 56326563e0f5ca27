"""``amfst app``: a local page to click query points on frame 0, track them, and see and download the result.

::

    amfst app [VIDEO] [--port P] [--host 127.0.0.1]

Needs the optional extra ``app`` (Gradio): ``pip install "amfst_cv[app]"``; without it the command
stops with exit code 2 and that line.

The page
--------
1. Open a video (the ``VIDEO`` argument, or upload one): its frame 0 is shown as an image.
2. Each click on the image adds a query point, drawn where it was clicked (numbered in order);
   "Undo" and "Clear" take points back. A grid spacing above 0 adds the points of
   ``amfst track --grid`` (:func:`~amfst_cv.io.points.grid_points`, inside the field of view), drawn
   smaller.
3. Choose the tracker (chain, MFST-k, A-MFST-k) and ``k``, then press "Track". A progress bar
   counts the frames.
4. The page shows the annotated H.264 video, the visible-count and reliable-set plots of the run's
   report, and offers ``tracks.csv``, ``tracks.npz`` and ``annotations.xml`` (CVAT for video 1.1)
   for download.

Decisions
---------
- "Track" runs ``amfst track`` itself, in this process: the page's choices become that command's
  arguments (``VIDEO --points points.csv --tracker T --frames K --export cvat --out DIR``, parsed by
  the same parser), and :func:`amfst_cv.cli.track_cmd.run` does the rest, so the page and the
  command line share one path (validation, :func:`amfst_cv.pipeline.run`, the streaming sinks, the
  staged output folder, ``run.json`` and the report). Its only addition is the per-frame
  ``on_frame`` callback that moves the progress bar. ``run.json`` of each run holds the equivalent
  command line.
- Clicked points are in the input video's pixels (what the image shows; integer pixel centres, as
  Gradio reports the clicked pixel). The page tracks mono video; stereo and calibration stay with
  the command line.
- A bad input (an unreadable video, no points, a wrong ``k``) shows the command line's one-line
  message on the page (``amfst track: error: ...``), never a traceback; an unexpected failure
  shows the ``runtime error`` line the command line would print.
- Each run writes into its own folder under one temporary folder that lives as long as the
  server; the files offered for download are Gradio's copies of them.
- The server listens on ``127.0.0.1`` unless ``--host`` says otherwise (``0.0.0.0`` exposes it to
  the network; the page has no authentication). Gradio's analytics and share links are off, and the
  page's fonts are the system's (nothing is fetched from the Internet).
"""
from __future__ import annotations

import argparse
import contextlib
import logging
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, MissingDependencyError

__all__ = ["add_parser", "run", "build_app", "APP_TRACKERS", "DEFAULT_PORT"]

log = logging.getLogger(__name__)

#: Gradio's usual port.
DEFAULT_PORT = 7860
#: Tracker kinds offered on the page (``amfst track --tracker``).
APP_TRACKERS = ("amfst", "mfst", "chain")
#: Files offered for download after a run.
DOWNLOADS = ("tracks.csv", "tracks.npz", "annotations.xml")
#: Colours (BGR) and radii of the drawn query points, pixels.
_CLICK_BGR, _GRID_BGR = (0, 0, 255), (0, 215, 255)
_CLICK_RADIUS_PX, _GRID_RADIUS_PX = 4, 2


def add_parser(subparsers, common: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Register ``amfst app``."""
    p = subparsers.add_parser(
        "app", parents=[common], help="a local page: click points on frame 0, track them, download the tracks",
        description="Serve a local page (Gradio; pip install \"amfst_cv[app]\") where frame 0 of a video is an "
                    "image one clicks to add query points; \"Track\" runs amfst track on them and shows the "
                    "annotated video, the counts and reliable-set plots, and downloads of tracks.csv, tracks.npz "
                    "and annotations.xml.")
    p.add_argument("video", nargs="?", default=None, metavar="VIDEO",
                   help="video file or image folder to open (default: upload one on the page)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, metavar="P", help=f"port (default {DEFAULT_PORT})")
    p.add_argument("--host", default="127.0.0.1", metavar="HOST",
                   help="address to listen on (default 127.0.0.1: this machine only; 0.0.0.0 exposes the page, "
                        "which has no authentication, to the network)")
    p.set_defaults(run=run)
    return p


def _gradio():
    try:
        import gradio as gr
    except ImportError as exc:
        raise MissingDependencyError(f"amfst app needs Gradio, which is not installed ({exc.name or exc}): "
                                     f"pip install \"amfst_cv[app]\"") from None
    return gr


def run(args: argparse.Namespace) -> int:
    """Run ``amfst app`` (see the module docstring): serve until interrupted; returns the exit code."""
    if not 1 <= args.port <= 65535:
        raise InputError(f"--port must be 1..65535, got {args.port}")
    if not str(args.host).strip():
        raise InputError("--host is empty: give an address such as 127.0.0.1")
    gr = _gradio()
    first = read_first_frame(args.video) if args.video is not None else None  # a bad VIDEO stops here
    with tempfile.TemporaryDirectory(prefix="amfst-app-") as work:
        demo = build_app(args.video, first_frame=first, work_dir=work)
        demo.queue(default_concurrency_limit=1)
        theme = gr.themes.Default(font=["ui-sans-serif", "system-ui", "sans-serif"],
                                  font_mono=["ui-monospace", "monospace"])
        demo.launch(server_name=args.host, server_port=args.port, share=False, inbrowser=False,
                    quiet=bool(args.quiet), show_error=False, ssr_mode=False, allowed_paths=[work], theme=theme,
                    footer_links=[])
    return 0


# ----------------------------------------------------------------------------------------------------------
# what the page's events do (plain functions: testable without a browser)
# ----------------------------------------------------------------------------------------------------------

def read_first_frame(video: str) -> np.ndarray:
    """Frame 0 of ``video`` (file or image folder) as ``(H, W, 3)`` uint8 BGR.

    Raises
    ------
    InputError
        What ``amfst track`` says of the same input (missing, unreadable, empty).
    """
    from ..io.video import open_frames

    source = open_frames(video)
    frames = iter(source)
    with contextlib.closing(frames):
        first = next(frames, None)
    if first is None:
        raise InputError(f"video {video} has no frame")
    return first


def draw_points(frame_bgr: np.ndarray, clicks_xy, grid_xy=None) -> np.ndarray:
    """Frame 0 with the query points drawn, as RGB for the page.

    Parameters
    ----------
    frame_bgr : numpy.ndarray, shape (H, W, 3), uint8 BGR
    clicks_xy : array_like, shape (N, 2), pixels
        Clicked points: red discs with a white rim, numbered from 0 in click order.
    grid_xy : array_like, shape (M, 2), pixels, optional
        Grid points: small amber discs (numbered after the clicks in the points file).

    Returns
    -------
    numpy.ndarray, shape (H, W, 3), uint8 RGB
    """
    import cv2 as cv

    img = np.ascontiguousarray(frame_bgr).copy()
    for x, y in np.asarray(grid_xy if grid_xy is not None else np.zeros((0, 2)), np.float64).reshape(-1, 2):
        cv.circle(img, (int(round(x)), int(round(y))), _GRID_RADIUS_PX, _GRID_BGR, -1, cv.LINE_AA)
    for i, (x, y) in enumerate(np.asarray(clicks_xy, np.float64).reshape(-1, 2)):
        c = (int(round(x)), int(round(y)))
        cv.circle(img, c, _CLICK_RADIUS_PX + 1, (255, 255, 255), -1, cv.LINE_AA)
        cv.circle(img, c, _CLICK_RADIUS_PX, _CLICK_BGR, -1, cv.LINE_AA)
        cv.putText(img, str(i), (c[0] + 6, c[1] - 6), cv.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv.LINE_AA)
    return img[..., ::-1].copy()


def grid_for(frame_bgr: np.ndarray, spacing_px) -> np.ndarray:
    """The ``amfst track --grid`` points of frame 0 (none for a spacing of 0 or less)."""
    from ..io.points import grid_points

    spacing = int(spacing_px or 0)
    if spacing <= 0:
        return np.zeros((0, 2), np.float32)
    return grid_points(frame_bgr, spacing)


def track_command(video: str, points_csv: str, out_dir: str, tracker: str, k: int | None) -> list[str]:
    """The ``amfst track`` arguments a page run stands for (without the program name)."""
    argv = ["track", str(video), "--points", str(points_csv), "--tracker", tracker]
    if k is not None:
        argv += ["--frames", str(int(k))]
    return argv + ["--export", "cvat", "--out", str(out_dir)]


def run_track(video: str, query_xy: np.ndarray, tracker: str, k: int | None, work_dir: str, *,
              on_frame=None) -> tuple[Path | None, str]:
    """Run ``amfst track`` on the page's choices into a new folder under ``work_dir``.

    Parameters
    ----------
    video : str
    query_xy : numpy.ndarray, shape (N, 2), float32, pixels
        Points on frame 0 (may be empty: the command's message says so).
    tracker : str
        ``amfst``, ``mfst`` or ``chain``.
    k : int or None
        ``--frames`` (None: the tracker's default).
    work_dir : str
        Existing folder; the run gets ``work_dir/run-XXXX/`` with ``points.csv`` and ``out/``.
    on_frame : callable, optional
        ``on_frame(result, n_frames)`` per tracked frame.

    Returns
    -------
    out : pathlib.Path or None
        The output folder, None when the run failed.
    message : str
        The command's summary line, or its one-line error (``amfst track: error: ...``).
    """
    from . import build_parser, error_line
    from .track_cmd import run as track_run

    folder = Path(tempfile.mkdtemp(prefix="run-", dir=work_dir))
    points_csv = folder / "points.csv"
    out = folder / "out"
    pts = np.asarray(query_xy, np.float32).reshape(-1, 2)
    if len(pts) == 0:
        return None, "amfst track: error: no query points: click on frame 0 to add points, or set a grid spacing"
    # the points file is the command's input: written in full precision, outside the output folder
    points_csv.write_text("x,y\n" + "".join(f"{x!r},{y!r}\n" for x, y in pts.astype(float).tolist()))
    argv = track_command(video, str(points_csv), str(out), tracker, k)
    args = build_parser().parse_args(argv)
    args.quiet, args.verbose = True, False   # as main() merges them; no progress bar on the server's terminal
    try:
        with contextlib.redirect_stdout(_Lines()) as printed:
            track_run(args, on_frame=on_frame)
    except Exception as exc:  # the command line's own mapping: one line, never a traceback on the page
        line, _code = error_line("track", exc)
        log.info("amfst app: %s", line)
        return None, line
    return out, printed.last()


class _Lines:
    """A stdout stand-in that keeps the last line the command printed (its summary)."""

    def __init__(self) -> None:
        self._text: list[str] = []

    def write(self, text: str) -> int:
        self._text.append(text)
        return len(text)

    def flush(self) -> None:
        pass

    def last(self) -> str:
        lines = [line for line in "".join(self._text).splitlines() if line.strip()]
        return lines[-1] if lines else ""


# ----------------------------------------------------------------------------------------------------------
# the page
# ----------------------------------------------------------------------------------------------------------

def build_app(video: str | None = None, *, first_frame: np.ndarray | None = None, work_dir: str):
    """The Gradio page (``gradio.Blocks``); see the module docstring.

    Parameters
    ----------
    video : str, optional
        A video to open at start (its frame 0 is ``first_frame``, read when not given).
    first_frame : numpy.ndarray, shape (H, W, 3), uint8 BGR, optional
    work_dir : str
        Existing folder for the runs' outputs (kept as long as the page is served).

    Raises
    ------
    MissingDependencyError
        Gradio is not installed.
    """
    gr = _gradio()
    from ..tracking import DEFAULT_K, K_RANGES

    if video is not None and first_frame is None:
        first_frame = read_first_frame(video)

    def k_slider(kind: str, value=None) -> dict:
        lo, hi = K_RANGES[kind]
        return dict(minimum=lo, maximum=max(hi, lo + 1), value=DEFAULT_K.get(kind, lo) if value is None else value,
                    interactive=hi > lo, label=f"k (frames back-checked; {lo}..{hi})" if hi > lo else "k (chain: 1)")

    with gr.Blocks(title="amfst app", analytics_enabled=False) as demo:
        gr.Markdown("## amfst: click tissue points on frame 0, then Track")
        state = gr.State({"video": video, "frame": first_frame, "clicks": []})
        with gr.Row():
            with gr.Column(scale=3):
                image = gr.Image(value=None if first_frame is None else draw_points(first_frame, []),
                                 label="frame 0: click to add a query point", interactive=False, type="numpy",
                                 format="png", height=384, elem_id="frame0", buttons=[])
                points_md = gr.Markdown("0 points" if first_frame is not None else "open a video",
                                        elem_id="points-count")
            with gr.Column(scale=2):
                upload = gr.File(label="open a video", file_types=["video"], type="filepath",
                                 elem_id="upload")
                opened = gr.Markdown(f"video: `{video}`" if video else "", elem_id="opened")
                grid = gr.Number(label="grid spacing, px (0 = no grid)", value=0, precision=0, minimum=0,
                                 elem_id="grid")
                tracker = gr.Radio(list(APP_TRACKERS), value="amfst", label="tracker (A-MFST-k, MFST-k, chain)",
                                   elem_id="tracker")
                k = gr.Slider(step=1, elem_id="k", **k_slider("amfst"))
                with gr.Row():
                    undo = gr.Button("Undo")
                    clear = gr.Button("Clear")
                    track = gr.Button("Track", variant="primary", elem_id="track")
        message = gr.Markdown("", elem_id="message")
        with gr.Row():
            result_video = gr.Video(label="annotated video (H.264)", interactive=False, elem_id="result-video")
            with gr.Column():
                counts_png = gr.Image(label="visible points per frame", interactive=False, type="filepath",
                                      elem_id="counts-plot")
                reliable_png = gr.Image(label="reliable set over time", interactive=False, type="filepath",
                                        elem_id="reliable-plot")
        with gr.Row():
            downloads = [gr.DownloadButton(name, visible=False, elem_id="download-" + name.replace(".", "-"))
                         for name in DOWNLOADS]

        def redraw(st: dict, spacing) -> tuple[Any, str, str]:
            if st["frame"] is None:
                return None, "open a video", ""
            try:
                grid_xy = grid_for(st["frame"], spacing)
            except (InputError, ValueError) as exc:
                from . import error_line

                return draw_points(st["frame"], st["clicks"]), f"{len(st['clicks'])} points", \
                    error_line("track", exc)[0]
            n = len(st["clicks"]) + len(grid_xy)
            what = f"{len(st['clicks'])} clicked" + (f" + {len(grid_xy)} grid" if len(grid_xy) else "")
            return draw_points(st["frame"], st["clicks"], grid_xy), f"{n} points ({what})", ""

        def on_upload(path, st, spacing):
            if path is None:
                return st, *redraw(st, spacing)[:2], ""
            from . import error_line

            try:
                frame = read_first_frame(path)
            except Exception as exc:  # the command line's one-line message
                return st, None, "open a video", error_line("track", exc)[0]
            st = {"video": path, "frame": frame, "clicks": []}
            img, count, msg = redraw(st, spacing)
            return st, img, count, msg

        def on_click(st, spacing, evt: gr.SelectData):
            if st["frame"] is None:
                return st, None, "open a video", ""
            x, y = (float(v) for v in evt.index[:2])
            st = dict(st, clicks=st["clicks"] + [[x, y]])
            return (st, *redraw(st, spacing))

        # Gradio finds the event-data argument by its annotation; this module's annotations are strings
        # (``from __future__ import annotations``) that name a local, so the class is set here
        on_click.__annotations__["evt"] = gr.SelectData

        def on_undo(st, spacing):
            st = dict(st, clicks=st["clicks"][:-1])
            return (st, *redraw(st, spacing))

        def on_clear(st, spacing):
            st = dict(st, clicks=[])
            return (st, *redraw(st, spacing))

        def on_tracker(kind):
            return gr.update(**k_slider(kind))

        def on_track(st, spacing, kind, k_value, progress=gr.Progress()):
            hidden = [gr.update(visible=False, value=None) for _ in DOWNLOADS]
            if st["video"] is None or st["frame"] is None:
                return ("amfst track: error: open a video first", None, None, None, *hidden)
            try:
                grid_xy = grid_for(st["frame"], spacing)
            except (InputError, ValueError) as exc:
                from . import error_line

                return (error_line("track", exc)[0], None, None, None, *hidden)
            query_xy = np.concatenate([np.asarray(st["clicks"], np.float32).reshape(-1, 2), grid_xy])
            progress(0.0, desc="starting")

            def on_frame(result, n_frames):
                progress((result.index + 1, n_frames), desc="tracking", unit="frames")

            lo, hi = K_RANGES[kind]
            out, line = run_track(st["video"], query_xy, kind, int(k_value) if hi > lo else None, work_dir,
                                  on_frame=on_frame)
            if out is None:
                return (line, None, None, None, *hidden)
            files = [gr.update(value=str(out / name), visible=True) for name in DOWNLOADS]
            return (line, str(out / "annotated.mp4"), str(out / "track_counts.png"), str(out / "track_reliable.png"),
                    *files)

        redraw_outputs = [state, image, points_md, message]
        upload.change(on_upload, [upload, state, grid], redraw_outputs)
        image.select(on_click, [state, grid], redraw_outputs)
        undo.click(on_undo, [state, grid], redraw_outputs)
        clear.click(on_clear, [state, grid], redraw_outputs)
        grid.change(lambda st, spacing: redraw(st, spacing), [state, grid], [image, points_md, message])
        tracker.change(on_tracker, [tracker], [k])
        track.click(on_track, [state, grid, tracker, k],
                    [message, result_video, counts_png, reliable_png, *downloads])
    return demo
