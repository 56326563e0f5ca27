"""``report.html``: a self-contained page per ``track``, ``roundtrip`` and ``eval`` run (SPEC 5).

The page needs no network: the CSS is inline, the plots are PNG files written
beside it and referenced by relative name, and the track page plays the
annotated H.264 video (``annotated.mp4``) from the same folder. Pages are
built with the standard library (:class:`string.Template`, :func:`html.escape`);
plots with matplotlib's Agg canvas (no display, no pyplot state).

Nothing here writes a file: each ``build_*_report`` function returns a
:class:`ReportFiles`, an ordered mapping of file name to bytes with the page
last, and the caller writes them (through its staging or atomically; writing
in order puts every image in place before the page that shows it).

Track pages need per-step data that ``run.json`` does not hold (the reliable
set of every frame, the EPE matrices of a few frames); a
:class:`DecisionRecorder` fed each :class:`~amfst_cv.tracking.trackers.Step`
collects it during the run, holding only a tuple per frame and at most three
steps' matrices.
"""
from __future__ import annotations

import dataclasses
import html
import io
import json
import shlex
from string import Template
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ["ReportFiles", "DecisionRecorder", "FrameDecision", "build_track_report", "build_roundtrip_report",
           "build_eval_report", "REPORT_NAME"]

#: File name of the page.
REPORT_NAME = "report.html"

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0 auto; max-width: 1100px;
       padding: 1em 1.5em 3em; color: #1d232a; background: #fff; line-height: 1.45; }
h1 { font-size: 1.6em; margin-bottom: .2em; }
h2 { font-size: 1.25em; border-bottom: 1px solid #d5dae0; padding-bottom: .2em; margin-top: 1.8em; }
h3 { font-size: 1.05em; margin-bottom: .3em; }
.sub { color: #56606b; margin-top: 0; }
.howto { background: #f2f6fb; border-left: 4px solid #3b78c3; padding: .7em 1em; margin: 1em 0; }
.facts { display: flex; flex-wrap: wrap; gap: .6em; margin: 1em 0; }
.fact { background: #f5f6f7; border-radius: 6px; padding: .45em .8em; }
.fact b { display: block; font-size: 1.25em; }
figure { margin: 1em 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #d5dae0; }
video { width: min(100%, 800px); height: auto; background: #000; border: 1px solid #d5dae0; }
figcaption { color: #56606b; font-size: .92em; margin-top: .3em; }
.pair { display: flex; flex-wrap: wrap; gap: 1em; align-items: flex-start; }
.pair figure { flex: 1 1 420px; margin: .5em 0; }
table { border-collapse: collapse; margin: .6em 0; font-size: .92em; }
th, td { border: 1px solid #d5dae0; padding: .25em .6em; text-align: right; vertical-align: top; }
th { background: #f0f2f4; }
td:first-child, th:first-child { text-align: left; }
th.text { text-align: left; }
td.text { text-align: left; font-family: ui-monospace, monospace; font-size: .9em; word-break: break-all; }
pre { background: #f5f6f7; padding: .6em; overflow-x: auto; white-space: pre-wrap; word-break: break-all; }
.fail { color: #a61b1b; }
"""

_PAGE = Template("""<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>$title</title>
<style>$css</style>
</head>
<body>
<h1>$title</h1>
<p class="sub">$subtitle</p>
$body
</body>
</html>
""")


class ReportFiles(dict):
    """File name -> bytes of one report: the PNGs first, :data:`REPORT_NAME` last."""

    @property
    def names(self) -> list[str]:
        """The file names, in writing order."""
        return list(self)


# ----------------------------------------------------------------------------------------------------------
# recording a track run's decisions
# ----------------------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class FrameDecision:
    """What the tracker decided at one frame, kept for the page.

    Attributes
    ----------
    frame_index : int
        Tracker frame number (0 = query frame).
    video_index : int
        Frame index in the video.
    why : str
        Why this frame was chosen ("most hidden points", "middle", "last").
    candidate_frames : numpy.ndarray, shape (F,), int64
        Tracker frame numbers back-checked, row order of ``epe_matrix``.
    epe_matrix : numpy.ndarray, shape (F, N), float32, pixels
        Forward-backward errors, ``inf`` where invalid.
    source_frame : numpy.ndarray, shape (N,), int32
        Tracker frame each position came from, ``-1`` where held.
    positions_xy : numpy.ndarray, shape (N, 2), float32, pixels
    visible : numpy.ndarray, shape (N,), bool
    image : numpy.ndarray, shape (H, W, 3), uint8, BGR
        The frame as tracked.
    """

    frame_index: int
    video_index: int
    why: str
    candidate_frames: np.ndarray
    epe_matrix: np.ndarray
    source_frame: np.ndarray
    positions_xy: np.ndarray
    visible: np.ndarray
    image: np.ndarray


class DecisionRecorder:
    """Collect, step by step, what the track page shows of the tracker's decisions.

    Holds the reliable set of every frame (a tuple each) and the full step of at
    most three frames: the one with the most hidden points so far, the planned
    middle frame and the latest frame (chosen on the fly; nothing else is kept).

    Parameters
    ----------
    n_frames : int
        Planned number of tracked frames (the source's length); fixes the middle frame.
    start_frame : int
        Video index of tracker frame 0.
    """

    def __init__(self, n_frames: int, *, start_frame: int = 0) -> None:
        self.n_frames = int(n_frames)
        self.start_frame = int(start_frame)
        self.reliable_frames: list[tuple[int, ...]] = []
        self._most_hidden: FrameDecision | None = None
        self._middle: FrameDecision | None = None
        self._latest: tuple | None = None

    def add(self, step, image: np.ndarray) -> None:
        """Record one step.

        Parameters
        ----------
        step : amfst_cv.tracking.trackers.Step
        image : numpy.ndarray, shape (H, W, 3), uint8, BGR
            The frame the step tracked (not modified afterwards; not copied
            unless it is kept).
        """
        self.reliable_frames.append(tuple(int(f) for f in step.reliable_frames))
        t = int(step.frame_index)
        if t == 0:
            return
        self._latest = (step, image)
        hidden = int((~np.asarray(step.visible)).sum())
        if hidden > 0 and (self._most_hidden is None or hidden > int((~self._most_hidden.visible).sum())):
            self._most_hidden = self._decision(step, image, "most hidden points")
        if t == max(1, (self.n_frames - 1) // 2):
            self._middle = self._decision(step, image, "middle of the clip")

    def _decision(self, step, image, why: str) -> FrameDecision:
        return FrameDecision(int(step.frame_index), self.start_frame + int(step.frame_index), why,
                             np.array(step.candidate_frames, np.int64), np.array(step.epe_matrix, np.float32),
                             np.array(step.source_frame, np.int32), np.array(step.positions_xy, np.float32),
                             np.array(step.visible, bool), np.array(image, np.uint8))

    @property
    def decisions(self) -> list[FrameDecision]:
        """The kept frames, in frame order, one entry per frame."""
        kept = [d for d in (self._most_hidden, self._middle) if d is not None]
        if self._latest is not None:
            kept.append(self._decision(*self._latest, "last frame"))
        by_frame: dict[int, FrameDecision] = {}
        for d in kept:
            if d.frame_index in by_frame:
                d = dataclasses.replace(d, why=f"{by_frame[d.frame_index].why}; {d.why}")
            by_frame[d.frame_index] = d
        return [by_frame[t] for t in sorted(by_frame)]


# ----------------------------------------------------------------------------------------------------------
# small HTML helpers
# ----------------------------------------------------------------------------------------------------------

def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]], *, text_cols: Sequence[int] = ()) -> str:
    text_th = ' class="text"'
    head = "".join(f"<th{text_th if i in text_cols else ''}>{_e(h)}</th>" for i, h in enumerate(header))
    body = []
    for row in rows:
        cells = []
        for i, cell in enumerate(row):
            cls = ' class="text"' if i in text_cols else ""
            cells.append(f"<td{cls}>{cell if isinstance(cell, _Raw) else _e(cell)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


class _Raw(str):
    """Already-escaped HTML for a table cell."""


def _figure(name: str, alt: str, caption: str) -> str:
    return (f'<figure><img src="{_e(name)}" alt="{_e(alt)}" loading="eager">'
            f"<figcaption>{caption}</figcaption></figure>")


def _fmt(value: Any, decimals: int = 1) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{decimals}f}" if np.isfinite(value) else "–"
    return str(value)


def _page(title: str, subtitle: str, body: str) -> bytes:
    return _PAGE.substitute(title=_e(title), subtitle=subtitle, css=_CSS, body=body).encode("utf-8")


def _flatten(mapping: Mapping[str, Any], prefix: str = "") -> list[tuple[str, str]]:
    out: list[tuple[str, str]] = []
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out.extend(_flatten(value, name + "."))
        else:
            out.append((name, json.dumps(value) if not isinstance(value, str) else value))
    return out


# ----------------------------------------------------------------------------------------------------------
# plots (matplotlib Agg canvas, PNG bytes)
# ----------------------------------------------------------------------------------------------------------

#: Figure margins, inches (left, right, bottom, top): room for tick labels, axis labels and the title.
#: Fixed margins instead of matplotlib's constrained layout, which draws every figure again to measure
#: it: the 9 plots of a 100-frame amfst track run took 2.4 s with it and 1.3 s without.
_MARGINS_IN = (0.75, 0.2, 0.6, 0.4)


def _figure_canvas(width_in: float, height_in: float, ncols: int = 1, *,
                   margins_in: tuple[float, float, float, float] = _MARGINS_IN, wspace: float = 0.22):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in))
    FigureCanvasAgg(fig)
    left, right, bottom, top = margins_in
    fig.subplots_adjust(left=left / width_in, right=1.0 - right / width_in, bottom=bottom / height_in,
                        top=1.0 - top / height_in, wspace=wspace)
    axes = [fig.add_subplot(1, ncols, i + 1) for i in range(ncols)]
    return fig, axes


def _integer_ticks(*axes_) -> None:
    from matplotlib.ticker import MaxNLocator

    for ax in axes_:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def _png(fig, dpi: int = 100) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _plot_counts(frames: np.ndarray, visible: np.ndarray, occluded: np.ndarray) -> bytes:
    from matplotlib.ticker import MaxNLocator

    fig, (ax,) = _figure_canvas(9, 3)
    ax.plot(frames, visible, color="#2a7f3f", label="visible", drawstyle="steps-mid")
    ax.plot(frames, occluded, color="#b33a3a", label="occluded (held)", drawstyle="steps-mid")
    ax.set_xlabel("video frame")
    ax.set_ylabel("points")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title("Visible and occluded points per frame")
    _integer_ticks(ax)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    return _png(fig)


def _plot_latency(frames: np.ndarray, tracker_ms: np.ndarray, frame_ms: np.ndarray) -> bytes:
    fig, (ax, hx) = _figure_canvas(10, 3.2, ncols=2)
    ax.plot(frames, frame_ms, color="#8a8f96", label="whole frame (decode … encode)")
    ax.plot(frames, tracker_ms, color="#3b78c3", label="tracker (track call)")
    ax.set_xlabel("video frame")
    ax.set_ylabel("ms")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", loc="best")
    ax.set_title("Latency per frame")
    both = np.concatenate([tracker_ms, frame_ms])
    both = both[np.isfinite(both)]
    hi = float(both.max()) if both.size else 1.0
    bins = np.linspace(0.0, hi if hi > 0 else 1.0, 31)
    hx.hist(frame_ms, bins=bins, color="#8a8f96", alpha=0.7, label="whole frame")
    hx.hist(tracker_ms, bins=bins, color="#3b78c3", alpha=0.7, label="tracker")
    hx.set_xlabel("ms")
    hx.set_ylabel("frames")
    hx.legend(fontsize="small")
    hx.set_title("Latency histogram (query frame excluded)")
    _integer_ticks(ax)
    return _png(fig)


def _plot_reliable(reliable: Sequence[tuple[int, ...]], start: int, kind: str) -> bytes:
    from matplotlib.ticker import MaxNLocator

    fig, (ax,) = _figure_canvas(9, 3.6)
    xs, ys = [], []
    for t, frames in enumerate(reliable):
        for f in frames:
            xs.append(t + start)
            ys.append(f + start)
    xs_a, ys_a = np.asarray(xs, float), np.asarray(ys, float)
    anchor = ys_a == start
    n = len(reliable)
    size = max(2.0, min(40.0, 4000.0 / max(n, 1)))
    ax.plot([start, start + n - 1], [start - 1, start + n - 2], color="#cccccc", lw=1, zorder=1,
            label="previous frame t-1 (always checked)")
    ax.scatter(xs_a[~anchor], ys_a[~anchor], s=size, marker="s", color="#3b78c3", zorder=2,
               label="kept past frame" if kind == "amfst" else "checked frame")
    ax.scatter(xs_a[anchor], ys_a[anchor], s=size, marker="s", color="#d08a1f", zorder=3,
               label="frame-0 anchor (query frame)")
    ax.set_xlim(start - 0.5, start + n - 0.5)
    ax.set_ylim(start - 0.5, start + max(n - 1, 1) + 0.5)
    ax.set_xlabel("current video frame t")
    ax.set_ylabel("past frame kept")
    ax.grid(True, alpha=0.25)
    ax.legend(fontsize="small", loc="upper left")
    title = {"amfst": "A-MFST's reliable set after each frame", "mfst": "MFST's checked frames at each frame",
             "chain": "Chain: only the previous frame"}.get(kind, "Frames kept after each frame")
    ax.set_title(title)
    _integer_ticks(ax)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    return _png(fig)


def _plot_epe_matrix(d: FrameDecision, start: int, tau_px: float | None) -> bytes:
    from matplotlib import colormaps

    epe = d.epe_matrix
    f, n = epe.shape
    fig, (ax,) = _figure_canvas(9, max(1.8, 0.9 + 0.32 * f), margins_in=(0.95, 0.1, 0.5, 0.3))
    vmax = 4.0 * tau_px if tau_px else max(1.0, float(np.nanmax(np.where(np.isfinite(epe), epe, 0))))
    cmap = colormaps["viridis"].with_extremes(over="#f2c14e", bad="#7a7a7a")
    shown = np.where(np.isfinite(epe), epe, np.nan)
    im = ax.imshow(shown, aspect="auto", interpolation="nearest", cmap=cmap, vmin=0.0, vmax=vmax)
    cols = np.arange(n)
    row_of = {int(c): i for i, c in enumerate(d.candidate_frames)}
    chosen = np.array([row_of.get(int(s), -1) for s in d.source_frame])
    ok = chosen >= 0
    ax.scatter(cols[ok], chosen[ok], marker="o", s=max(3.0, min(30.0, 3000.0 / max(n, 1))), facecolors="none",
               edgecolors="red", linewidths=0.8, label="chosen source")
    ax.set_yticks(range(f), [f"frame {int(c) + start}" for c in d.candidate_frames])
    ax.set_xlabel("point")
    ax.set_title(f"Forward-backward error E[f, p] at frame {d.video_index} (red: chosen; grey: invalid; "
                 f"yellow: > {vmax:g} px)", fontsize="medium")
    fig.colorbar(im, ax=ax, label="E (px)", extend="max", pad=0.01)
    return _png(fig)


def _plot_sources(d: FrameDecision, start: int) -> bytes:
    img = d.image[..., ::-1]
    h, w = img.shape[:2]
    fig, (ax,) = _figure_canvas(max(4.0, 7.0 * w / max(w, h)) + 2.2, max(3.0, 7.0 * h / max(w, h)),
                                margins_in=(0.1, 2.2, 0.1, 0.35))  # the legend sits in the right margin
    ax.imshow(img)
    sources = sorted({int(s) for s in d.source_frame if s >= 0})
    colours = ["#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4", "#f032e6", "#bfef45", "#fabed4"]
    size = max(6.0, min(40.0, 8000.0 / max(len(d.source_frame), 1)))
    for i, s in enumerate(sources):
        sel = d.source_frame == s
        label = f"from frame {s + start}" + (" (anchor)" if s == 0 else "")
        ax.scatter(d.positions_xy[sel, 0], d.positions_xy[sel, 1], s=size, color=colours[i % len(colours)],
                   edgecolors="black", linewidths=0.4, label=label)
    held = d.source_frame < 0
    if held.any():
        ax.scatter(d.positions_xy[held, 0], d.positions_xy[held, 1], s=1.6 * size, marker="X", color="white",
                   edgecolors="black", linewidths=0.5, label=f"held ({int(held.sum())}, occluded)")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_axis_off()
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.set_title(f"Source frame per point at frame {d.video_index}", fontsize="medium")
    return _png(fig)


# ----------------------------------------------------------------------------------------------------------
# track
# ----------------------------------------------------------------------------------------------------------

_HOWTO = """<div class="howto"><b>How to read this page.</b> A-MFST follows each point by optical flow, but not
only from the previous frame. At every frame <i>t</i> it computes the flow into <i>t</i> from a few past
frames it trusts (the <i>reliable set</i>, which always holds the query frame 0 as an anchor, plus frame
<i>t</i>-1) and back again; a point's forward-backward error <i>E</i> says how far it lands from where it
started. For each point it takes the position from the past frame with the smallest error; when no past frame
gives an error below the threshold &tau; the point is marked occluded and held where it was last seen. Then
it keeps, as the reliable set for the next frame, the past frames that served the points best. Below: the
video first, then how many points were visible, how fast each frame was, which past frames were kept at each
frame (the timeline), and, for a few frames, the full error matrix and the frame each point was taken from.
</div>"""


def build_track_report(run: Mapping[str, Any], recorder: DecisionRecorder | None, *,
                       video_name: str = "annotated.mp4") -> ReportFiles:
    """The track page and its plots.

    Parameters
    ----------
    run : mapping
        The run report (``run.json`` content, :func:`amfst_cv.evaluation.run_report.build_run_report`):
        ``per_frame`` (``frame_indices``, ``visible``, ``occluded``, ``tracker_ms``, ``frame_ms``, each (T,)),
        ``parameters``, ``versions``, ``command``, ``latency``, ``n_points``, ``n_frames``.
    recorder : DecisionRecorder, optional
        The run's decisions (reliable sets, chosen frames); without it those sections are left out.
    video_name : str
        The annotated video's file name, relative to the page.

    Returns
    -------
    ReportFiles
        ``track_counts.png``, ``track_latency.png``, ``track_reliable.png``,
        ``decision_<frame>_epe.png`` and ``decision_<frame>_sources.png`` per chosen frame, ``report.html``.
    """
    files = ReportFiles()
    per = run["per_frame"]
    frames = np.asarray(per["frame_indices"], np.int64)
    vis = np.asarray(per["visible"], np.int64)
    occ = np.asarray(per["occluded"], np.int64)
    tracker_ms = np.asarray([np.nan if v is None else v for v in per["tracker_ms"]], np.float64)
    frame_ms = np.asarray([np.nan if v is None else v for v in per["frame_ms"]], np.float64)
    params = run.get("parameters", {})
    kind = str(params.get("tracker_kind", params.get("tracker", "")))
    k = params.get("k")
    tau = (params.get("tracker_config") or {}).get("tau_px")
    start = int(frames[0]) if frames.size else 0
    fps = (run.get("input", {}).get("frames") or {}).get("fps")

    parts = [_HOWTO, '<p class="nav">Jump to: <a href="#video">video</a> · <a href="#points">points over time</a> · '
             '<a href="#latency">latency</a> · <a href="#decisions">frame-by-frame decisions</a> · '
             '<a href="#parameters">parameters and command</a></p>']
    lat = run.get("latency", {})
    facts = [("points", run.get("n_points")), ("frames", run.get("n_frames")),
             ("visible at the end", int(vis[-1]) if vis.size else "–"),
             ("tracker median", f"{_fmt((lat.get('tracker_ms') or {}).get('median_ms'))} ms"),
             ("tracker P95", f"{_fmt((lat.get('tracker_ms') or {}).get('p95_ms'))} ms"),
             ("whole frame median", f"{_fmt((lat.get('frame_ms') or {}).get('median_ms'))} ms")]
    parts.append('<div class="facts">' + "".join(f'<div class="fact"><b>{_e(v)}</b>{_e(n)}</div>' for n, v in facts)
                 + "</div>")
    parts.append('<h2 id="video">Annotated video</h2>')
    parts.append(f'<video controls muted preload="auto" src="{_e(video_name)}"></video>'
                 "<p class='sub'>Red dots: tracked points; blue lines: trajectories with black tails; hollow "
                 "circles: occluded points (held at their last position).</p>")

    parts.append('<h2 id="points">Points over time</h2>')
    files["track_counts.png"] = _plot_counts(frames, vis, occ)
    parts.append(_figure("track_counts.png", "visible and occluded points per frame",
                         "A point is occluded (red) at a frame when no back-checked frame gives a forward-backward "
                         "error below &tau;; it comes back when one does."))

    parts.append('<h2 id="latency">Latency</h2>')
    files["track_latency.png"] = _plot_latency(frames[1:], tracker_ms[1:], frame_ms[1:])
    parts.append(_figure("track_latency.png", "latency per frame and its histogram",
                         "Tracker: the <code>track</code> call (flow, back-checks, selection). Whole frame: decode, "
                         "segmentation, tracking, drawing and encoding. The query frame's <code>init</code> is left "
                         f"out ({_fmt(lat.get('init_ms'))} ms)."))

    if recorder is not None and recorder.reliable_frames:
        parts.append('<h2 id="decisions">Frame-by-frame decisions</h2>')
        parts.append("<h3>Reliable-frame timeline</h3>")
        files["track_reliable.png"] = _plot_reliable(recorder.reliable_frames, start, kind)
        parts.append(_figure("track_reliable.png", "reliable-frame timeline",
                             "Each column is a frame <i>t</i>; its squares are the past frames kept after "
                             "<i>t</i> for the next frame's back-checks (orange: the query frame, the anchor). "
                             "A square that stays on one row for long is a frame that keeps serving the points, "
                             "e.g. the last frame before an occlusion."))
        for d in recorder.decisions:
            if d.epe_matrix.shape[0] == 0:
                continue
            epe_name = f"decision_{d.video_index:06d}_epe.png"
            src_name = f"decision_{d.video_index:06d}_sources.png"
            files[epe_name] = _plot_epe_matrix(d, start, tau)
            files[src_name] = _plot_sources(d, start)
            n_hidden = int((~d.visible).sum())
            cands = ", ".join(str(int(c) + start) for c in d.candidate_frames)
            parts.append(f"<h3>Frame {d.video_index} ({_e(d.why)}): {n_hidden} of {len(d.visible)} points "
                         f"hidden</h3>")
            parts.append(f"<p>Back-checked frames: {_e(cands)}. Each column of the matrix is a point, each row a "
                         f"past frame; the colour is the forward-backward error from that frame, the red circle the "
                         f"frame the point's position was taken from (none: every error above &tau; = "
                         f"{_e(_fmt(tau, 2))} px, the point is held).</p>")
            parts.append(_figure(epe_name, f"EPE matrix at frame {d.video_index}", "Candidates &times; points."))
            parts.append(_figure(src_name, f"source frame per point at frame {d.video_index}",
                                 "Each point coloured by the past frame its position came from; white crosses: "
                                 "held (occluded)."))

    parts.append('<h2 id="parameters">Parameters</h2>')
    parts.append(_table(["parameter", "value"], _flatten(params), text_cols=(1,)))
    parts.append("<h2>Software</h2>")
    parts.append(_table(["package", "version"], sorted((run.get("versions") or {}).items()), text_cols=(1,)))
    parts.append("<h2>Command</h2>")
    parts.append(f"<pre>{_e(shlex.join(str(c) for c in run.get('command', [])))}</pre>")
    if run.get("started_utc"):
        parts.append(f"<p class='sub'>Started {_e(run['started_utc'])}, "
                     f"{_e(_fmt(run.get('wall_seconds'), 1))} s end to end.</p>")
    name = f"{kind}{k}" if k is not None else kind
    sub = (f"{_e(name)} on {_e(params.get('input', ''))}: {_e(run.get('n_points'))} points, "
           f"{_e(run.get('n_frames'))} frames" + (f" at {_e(_fmt(float(fps), 2))} frames/s" if fps else ""))
    files[REPORT_NAME] = _page("amfst track report", sub, "\n".join(parts))
    return files


# ----------------------------------------------------------------------------------------------------------
# roundtrip
# ----------------------------------------------------------------------------------------------------------

def build_roundtrip_report(doc: Mapping[str, Any], results: Mapping[str, Mapping[str, Any]], *,
                           plot_name: str = "roundtrip.png", reference_name: str = "reference") -> ReportFiles:
    """The round-trip page: the return-error map and the table against the OpenCV reference.

    Parameters
    ----------
    doc : mapping
        ``roundtrip.json`` content (``input``, ``frames``, ``size_wh``, ``query``, ``version``).
    results : mapping of str to mapping
        Per tracker (the reference included), :func:`amfst_cv.evaluation.roundtrip.round_trip_scores`'s
        dict: ``points``, ``far_visible_pct``, ``returned_pct`` (keys ``"2"``, ``"4"``, ``"8"``, percent),
        ``median_return_px`` (pixels or None).
    plot_name : str
        The return-error map's file name, relative to the page.
    reference_name : str
        The reference's key in ``results``.

    Returns
    -------
    ReportFiles
        ``report.html`` only (the map is written by the command).
    """
    ref = results.get(reference_name)
    rows = []
    for name, r in results.items():
        ret = r["returned_pct"]
        cells = [name + (" (OpenCV lk_track recipe)" if name == reference_name else ""), r["points"],
                 _fmt(r["far_visible_pct"]), _fmt(ret["2"]), _fmt(ret["4"]), _fmt(ret["8"]),
                 _fmt(r["median_return_px"], 2)]
        if ref is not None and name != reference_name:
            cells.append(f"{ret['4'] - ref['returned_pct']['4']:+.1f}")
        else:
            cells.append("")
        rows.append(cells)
    parts = ['<div class="howto"><b>How to read this page.</b> Every grid point is tracked forward to the last '
             "frame and, in a second, independent run, back through the reversed clip. A point that comes back "
             "within a few pixels of where it started was most likely followed correctly. Percentages are of all "
             "grid points: a point hidden at either end counts as not returned. The reference is OpenCV's own "
             "<code>lk_track.py</code> recipe, run on the same frames.</div>",
             "<h2>Against the OpenCV reference</h2>",
             _table(["tracker", "points", "far visible %", "≤ 2 px %", "≤ 4 px %", "≤ 8 px %", "median return px",
                     "≤ 4 px minus reference (% points)"], rows),
             "<h2>Return-error map</h2>",
             _figure(plot_name, "return error per grid point",
                     "The first frame; each grid point coloured by the first tracker's return error."),
             "<h2>Run</h2>",
             _table(["field", "value"], _flatten({k: v for k, v in doc.items() if k not in ("trackers",
                                                                                              reference_name)}),
                    text_cols=(1,))]
    sub = f"{_e(doc.get('input', ''))}: {_e(doc.get('frames'))} frames"
    files = ReportFiles()
    files[REPORT_NAME] = _page("amfst roundtrip report", sub, "\n".join(parts))
    return files


# ----------------------------------------------------------------------------------------------------------
# eval
# ----------------------------------------------------------------------------------------------------------

def build_eval_report(report, records: Sequence[Mapping[str, Any]], *, meta: Mapping[str, Any] | None = None,
                      plot_name: str | None = "mee_over_duration.png",
                      record_links: Mapping[tuple[str, str], str] | None = None) -> ReportFiles:
    """The eval page: the ablation table, the MEE-over-duration plot, a per-clip table, the failures.

    Parameters
    ----------
    report : amfst_cv.evaluation.report.EvalReport
        From :func:`amfst_cv.evaluation.report.build_report` (rows, zero-motion row, notes, failures).
    records : sequence of mapping
        The job records (``clip``, ``tracker``, ``status``, ``stir`` with ``mee_px``/``mcd_px``, pixels,
        ``duration_s``, seconds, ``n_frames``, ``end_visible_share`` in [0, 1], ``error``).
    meta : mapping, optional
        Run facts shown at the end (versions, data, configuration).
    plot_name : str or None
        The plot's file name, relative to the page (None: no plot was written).
    record_links : mapping of (clip, tracker) to str, optional
        Relative link to each job's record file.

    Returns
    -------
    ReportFiles
        ``report.html`` only (the plot is written by the command).
    """
    from .report import TABLE_COLUMNS, _cells, _dense_lines

    links = record_links or {}
    table_rows = [_cells(r) for r in report.rows]
    if report.zero_motion is not None:
        table_rows.append(_cells(report.zero_motion))
    header = ["method"] + [title for _, title, _ in TABLE_COLUMNS]
    parts = ["<h2>Ablation table</h2>", _table(header, table_rows)]
    if report.has_dense_truth:
        dense = _dense_lines(report)
        parts += ["<h3>Dense ground truth (with correspondence)</h3>", _table(dense[0], dense[1:])]
    if report.notes:
        parts.append("<ul>" + "".join(f"<li>{_e(n)}</li>" for n in report.notes) + "</ul>")
    if plot_name:
        parts += ["<h2>MEE over clip duration</h2>",
                  _figure(plot_name, "MEE over clip duration", "One line per tracker (mean per duration bin), "
                          "dots: clips; crosses: the zero-motion control.")]
    parts.append("<h2>Per clip</h2>")
    clip_rows = []
    for r in sorted(records, key=lambda r: (str(r["clip"]), str(r["tracker"]))):
        link = links.get((r["clip"], r["tracker"]))
        name = _Raw(f'<a href="{_e(link)}">{_e(r["clip"])}</a>') if link else r["clip"]
        if r["status"] == "ok":
            stir = r.get("stir") or {}
            clip_rows.append([name, r["tracker"], "ok", _fmt(r.get("n_frames")), _fmt(r.get("duration_s"), 1),
                              _fmt(stir.get("mee_px"), 2), _fmt(stir.get("mcd_px"), 2),
                              _fmt(100.0 * r["end_visible_share"] if r.get("end_visible_share") is not None
                                   else None)])
        else:
            failed = _Raw('<span class="fail">failed</span>')
            clip_rows.append([name, r["tracker"], failed, "–", "–", "–", "–", "–"])
    parts.append(_table(["clip (record)", "tracker", "status", "frames", "duration s", "MEE px", "MCD px",
                         "visible at end %"], clip_rows))
    parts.append("<h2>Failures</h2>")
    if report.failed:
        parts.append("<ul>" + "".join(f"<li class='fail'>{_e(f['clip'])} ({_e(f['tracker'])}): {_e(f['error'])}"
                                      "</li>" for f in report.failed) + "</ul>")
    else:
        parts.append("<p>None: every clip ran with every tracker.</p>")
    if meta:
        parts += ["<h2>Run</h2>", _table(["field", "value"], _flatten(meta), text_cols=(1,))]
    sub = f"{_e(report.n_clips)} clips &times; {_e(len(report.rows))} trackers"
    files = ReportFiles()
    files[REPORT_NAME] = _page("amfst eval report", sub, "\n".join(parts))
    return files
