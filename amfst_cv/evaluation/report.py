"""The paper's ablation table, ``results.json`` and the MEE-over-clip-duration plot.

Table (the column order of the paper's ablation table, SPEC 8)
--------------------------------------------------------------
=====================  ==============================================================
column                 meaning
=====================  ==============================================================
MCD px                 mean over clips of the clip chamfer distance (STIR)
MEE px                 mean over clips of the clip nearest-neighbour MEE (STIR)
δ_avg                  pooled accuracy at 4/8/16/32/64 px (inclusive), averaged, %
IL ms                  mean per-frame latency (segmentation + tracking), all clips'
                       frames pooled after skipping each clip's first 15
occluded δ_avg         δ_avg of the end errors of points occluded at least once
occluded <δ64          share of those points within 64 px at the end, %
occluded MEE px        mean end error of those points, px
=====================  ==============================================================

The first four columns use STIR's protocol (start/end segmentation centres,
no correspondence). The occluded columns need ground-truth tracks, which only
synthetic clips (``gt.npz``) have: there the errors of all clips' once-occluded
points are **pooled** (clips with few occluded points weigh little, clips
without any do not leave a NaN). On real STIR data they are left blank; the
paper's occluded columns come from SAM2 masks, which are not ground truth.
A ``zero motion`` row (start points as the prediction) is the control.

Plot
----
The MEE over clip duration (the paper's figure): for each tracker, the clip
MEE against the clip duration (seconds, from the STIR file name), clips
grouped into duration bins of equal width and the bin means joined by a line,
with each clip as a faint dot. matplotlib's ``Agg`` backend, no window.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Any, Sequence

import numpy as np

from ..config import Config
from ..io.atomic import atomic_write_path, atomic_write_text
from .latency import LatencyConfig, pooled_latency_stats
from .runner import json_safe
from .stir_metrics import STIRClipScore, STIRMetricsConfig, summarise_stir
from .track_metrics import accuracy_at, delta_avg

__all__ = ["ReportConfig", "TableRow", "EvalReport", "build_report", "format_table", "format_markdown",
           "write_results_json", "plot_mee_over_duration", "tracker_label", "TABLE_COLUMNS", "DENSE_COLUMNS",
           "ZERO_MOTION"]

ZERO_MOTION = "zero motion"

#: (key, console/Markdown header, decimals) in the paper's column order.
TABLE_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("mcd_px", "MCD px", 2),
    ("mee_px", "MEE px", 2),
    ("delta_avg", "δ_avg", 1),
    ("il_ms", "IL ms", 1),
    ("occluded_delta_avg", "occ. δ_avg", 1),
    ("occluded_within_64", "occ. <δ64", 1),
    ("occluded_mee_px", "occ. MEE px", 2),
)
#: Second table (dense truth only, with correspondence): (key in ``extra["dense"]``, header, decimals).
DENSE_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("end_mee_px", "end MEE px", 2),
    ("end_delta_avg", "end δ_avg", 1),
    ("mean_epe_px", "mean EPE px", 2),
    ("occlusion_accuracy", "OA", 1),
    ("average_jaccard", "AJ", 1),
    ("n_once_occluded", "n occ.", 0),
)
_OCCLUSION_THRESHOLD_PX = 64


@dataclasses.dataclass(frozen=True, kw_only=True)
class ReportConfig(Config):
    """Report settings.

    Attributes
    ----------
    duration_bins : int
        Most duration bins of the MEE-over-duration plot (fewer when there are fewer distinct durations).
    plot_width_in, plot_height_in : float
        Figure size, inches.
    plot_dpi : int
    """

    duration_bins: int = 6
    plot_width_in: float = 7.0
    plot_height_in: float = 4.5
    plot_dpi: int = 120

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("duration_bins", "plot_dpi"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{owner}.{name} must be an int >= 1, got {value!r}")
        for name in ("plot_width_in", "plot_height_in"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not value > 0:
                raise ValueError(f"{owner}.{name} must be > 0, got {value!r}")


def tracker_label(spec: str) -> str:
    """Table name of a tracker spec: ``mfst4`` -> ``MFST4``, ``amfst4`` -> ``A-MFST4``, ``chain`` -> ``chain``."""
    if spec.startswith("amfst"):
        return "A-MFST" + spec[len("amfst"):]
    if spec.startswith("mfst"):
        return "MFST" + spec[len("mfst"):]
    return spec


@dataclasses.dataclass(frozen=True)
class TableRow:
    """One row of the ablation table (None = not available)."""

    method: str
    tracker: str
    n_clips: int
    n_failed: int
    mcd_px: float | None
    mee_px: float | None
    delta_avg: float | None
    il_ms: float | None
    occluded_delta_avg: float | None
    occluded_within_64: float | None
    occluded_mee_px: float | None
    extra: dict

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class EvalReport:
    """Rows, the zero-motion control and failures of an evaluation."""

    rows: tuple[TableRow, ...]
    zero_motion: TableRow | None
    failed: tuple[dict, ...]
    has_dense_truth: bool
    n_clips: int
    notes: tuple[str, ...]

    def to_dict(self) -> dict:
        return {"rows": [r.to_dict() for r in self.rows],
                "zero_motion": None if self.zero_motion is None else self.zero_motion.to_dict(),
                "failed": list(self.failed), "has_dense_truth": self.has_dense_truth, "n_clips": self.n_clips,
                "notes": list(self.notes)}


def _nan(value: float | None) -> float:
    """None (a non-finite number in a stored record) back to NaN."""
    return float("nan") if value is None else float(value)


def _mean_of(values) -> float | None:
    """Mean of the finite values, None when there is none."""
    arr = np.array([_nan(v) for v in values], np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if arr.size else None


def _nan_to_none(value: float | None) -> float | None:
    if value is None:
        return None
    value = float(value)
    return None if math.isnan(value) else value


def _row(method: str, tracker: str, ok: list[dict], n_failed: int, *, latency: LatencyConfig | None,
         stir_key: str = "stir") -> TableRow:
    if not ok:
        return TableRow(method, tracker, 0, n_failed, None, None, None, None, None, None, None, {})
    summary = summarise_stir([STIRClipScore.from_dict(r[stir_key]) for r in ok], config=STIRMetricsConfig())
    extra: dict[str, Any] = {"accuracy": dict(zip([str(int(t)) for t in summary.thresholds_px], summary.accuracy)),
                             "n_points": summary.n_points}
    il_ms = None
    if latency is not None:
        stats = pooled_latency_stats([r["frame_seconds"] for r in ok], config=latency)
        il_ms = _nan_to_none(stats.mean_ms)
        extra["latency"] = stats.to_dict()
    occ_delta = occ_64 = occ_mee = None
    dense = [r["dense"] for r in ok if r.get("dense") is not None]
    if dense:
        occ = np.asarray([e for d in dense for e in d["occluded_end_errors_px"]], np.float64)
        end = np.asarray([e for d in dense for e in d["end_errors_px"]], np.float64)
        if occ.size:
            occ_delta = delta_avg(occ)
            occ_64 = accuracy_at(occ, (_OCCLUSION_THRESHOLD_PX,))[_OCCLUSION_THRESHOLD_PX]
            occ_mee = float(occ.mean())
        metrics = [d["metrics"] for d in dense]
        extra["dense"] = {
            "n_clips": len(dense),
            "n_once_occluded": int(occ.size),
            "end_mee_px": _nan_to_none(end.mean()) if end.size else None,
            "end_delta_avg": _nan_to_none(delta_avg(end)) if end.size else None,
            "mean_epe_px": _mean_of(m["mean_epe_px"] for m in metrics),
            "occlusion_accuracy": _mean_of(m["occlusion_accuracy"] for m in metrics),
            "average_jaccard": _mean_of(m["average_jaccard"] for m in metrics),
        }
    return TableRow(method, tracker, len(ok), n_failed, summary.mcd_px, summary.mee_px, summary.delta_avg, il_ms,
                    _nan_to_none(occ_delta), _nan_to_none(occ_64), _nan_to_none(occ_mee), extra)


def build_report(records: Sequence[dict], trackers: Sequence[str], *,
                 latency: LatencyConfig | None = None) -> EvalReport:
    """Aggregate job records into the table rows.

    Parameters
    ----------
    records : sequence of dict
        From :func:`amfst_cv.evaluation.runner.run_evaluation` or ``load_records``.
    trackers : sequence of str
        Row order.
    latency : LatencyConfig, optional
        How frame times are summarised (default: skip 15 frames).
    """
    latency = latency or LatencyConfig()
    rows = []
    failed = []
    for spec in trackers:
        mine = [r for r in records if r["tracker"] == spec]
        ok = [r for r in mine if r["status"] == "ok"]
        bad = [r for r in mine if r["status"] != "ok"]
        failed.extend({"clip": r["clip"], "tracker": spec, "error": r["error"]} for r in bad)
        rows.append(_row(tracker_label(spec), spec, ok, len(bad), latency=latency))
    # zero motion: one record per clip (any tracker's copy; they are identical)
    per_clip: dict[str, dict] = {}
    for r in records:
        if r["status"] == "ok":
            per_clip.setdefault(r["clip"], r)
    zero = None
    if per_clip:
        zero_records = [{"stir": r["zero_motion"], "dense": None} for r in per_clip.values()]
        zero = _row(ZERO_MOTION, "", zero_records, 0, latency=None)
    clips = {r["clip"] for r in records}
    has_dense = any(r.get("dense") is not None for r in records if r["status"] == "ok")
    notes = ["MCD, MEE, δ_avg: STIR protocol (nearest neighbour between tracked start centres and end centres); "
             "MEE and MCD averaged over clips, δ_avg pooled over points, in percent.",
             "IL: mean per-frame wall time (segmentation + tracking) over all clips' frames after the first 15, "
             "on this machine's CPU."]
    if has_dense:
        notes.append("Occluded columns: dense ground truth (gt.npz), points occluded at least once and visible at "
                     "the end, end errors pooled over clips.")
        notes.append("Dense table: tracks of the truth's points scored with correspondence: end MEE and end δ_avg "
                     "(points visible at the end, pooled), mean EPE over visible frames, occlusion accuracy OA and "
                     "TAP-Vid average Jaccard AJ (means over clips), number of once-occluded points.")
    else:
        notes.append("Occluded columns blank: these clips have no dense ground truth (real STIR annotates only "
                     "start and end segmentations).")
    return EvalReport(tuple(rows), zero, tuple(failed), has_dense, len(clips), tuple(notes))


def _cells(row: TableRow) -> list[str]:
    cells = [row.method]
    for key, _, decimals in TABLE_COLUMNS:
        value = getattr(row, key)
        cells.append("" if value is None else f"{value:.{decimals}f}")
    return cells


def _header() -> list[str]:
    return ["method"] + [title for _, title, _ in TABLE_COLUMNS]


def _dense_lines(report: EvalReport) -> list[list[str]]:
    lines = [["method"] + [title for _, title, _ in DENSE_COLUMNS]]
    for row in report.rows:
        dense = row.extra.get("dense", {})
        cells = [row.method]
        for key, _, decimals in DENSE_COLUMNS:
            value = dense.get(key)
            cells.append("" if value is None else f"{value:.{decimals}f}")
        lines.append(cells)
    return lines


def _fixed_width(lines: list[list[str]]) -> str:
    widths = [max(len(line[i]) for line in lines) for i in range(len(lines[0]))]
    out = []
    for n, line in enumerate(lines):
        out.append("  ".join(cell.ljust(w) if i == 0 else cell.rjust(w) for i, (cell, w) in
                             enumerate(zip(line, widths))).rstrip())
        if n == 0:
            out.append("  ".join("-" * w for w in widths))
    return "\n".join(out)


def format_table(report: EvalReport) -> str:
    """Fixed-width console table (rows, then the zero-motion control); with dense truth, a second table."""
    lines = [_header()] + [_cells(r) for r in report.rows]
    if report.zero_motion is not None:
        lines.append(_cells(report.zero_motion))
    text = _fixed_width(lines)
    if report.has_dense_truth:
        text += "\n\nDense ground truth (with correspondence):\n" + _fixed_width(_dense_lines(report))
    return text


def format_markdown(report: EvalReport) -> str:
    """Markdown table in the paper's column order, followed by the notes and failed clips."""
    header = _header()
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in report.rows + ((report.zero_motion,) if report.zero_motion is not None else ()):
        lines.append("| " + " | ".join(_cells(row)) + " |")
    lines.append("")
    if report.has_dense_truth:
        dense = _dense_lines(report)
        lines.append("Dense ground truth (with correspondence):")
        lines.append("")
        lines.append("| " + " | ".join(dense[0]) + " |")
        lines.append("|" + "---|" * len(dense[0]))
        lines.extend("| " + " | ".join(cells) + " |" for cells in dense[1:])
        lines.append("")
    lines.extend(f"- {note}" for note in report.notes)
    if report.failed:
        lines.append(f"- Failed clips ({len(report.failed)}):")
        lines.extend(f"  - {f['clip']} ({f['tracker']}): {f['error']}" for f in report.failed)
    return "\n".join(lines) + "\n"


def write_results_json(path: str | os.PathLike, report: EvalReport, records: Sequence[dict], *,
                       meta: dict | None = None, stir3d: dict | None = None) -> None:
    """``results.json``: the table rows, notes, failures and every per-clip figure (atomic write).

    Per-frame times are left out of the per-clip entries (they are in ``clips/*.json``). ``stir3d``
    (:func:`~amfst_cv.evaluation.stir3d.stir3d_table`, the dict the console's 3D table prints) is
    stored under ``"stir3d"`` (null without depth truth).
    """
    per_clip = []
    for r in records:
        entry = {k: v for k, v in r.items() if k not in ("frame_seconds", "config")}
        if entry.get("stir"):
            entry["stir"] = {k: v for k, v in entry["stir"].items()}
        if entry.get("dense"):
            entry["dense"] = {"metrics": entry["dense"]["metrics"]}
        per_clip.append(entry)
    data = json_safe({"meta": meta or {}, "table": report.to_dict(), "stir3d": stir3d, "clips": per_clip})
    atomic_write_text(path, json.dumps(data, indent=1, allow_nan=False) + "\n")


def plot_mee_over_duration(path: str | os.PathLike, records: Sequence[dict], trackers: Sequence[str], *,
                           config: ReportConfig | None = None) -> None:
    """The MEE-over-clip-duration plot, one line per tracker (PNG, atomic write).

    Parameters
    ----------
    path : path-like
        ``.png`` file.
    records : sequence of dict
    trackers : sequence of str
        Line order.
    config : ReportConfig, optional
    """
    import matplotlib

    matplotlib.use("Agg")  # no display; set before pyplot is imported
    from matplotlib import pyplot as plt

    config = config or ReportConfig()
    ok = [r for r in records if r["status"] == "ok"]
    if not ok:
        raise ValueError("no finished clip to plot")
    durations = np.array(sorted({r["duration_s"] for r in ok}), np.float64)
    n_bins = max(1, min(config.duration_bins, durations.size))
    lo, hi = float(durations.min()), float(durations.max())
    edges = np.linspace(lo, hi if hi > lo else lo + 1.0, n_bins + 1)
    fig, ax = plt.subplots(figsize=(config.plot_width_in, config.plot_height_in))
    try:
        for spec in trackers:
            mine = [r for r in ok if r["tracker"] == spec]
            if not mine:
                continue
            d = np.array([r["duration_s"] for r in mine])
            mee = np.array([r["stir"]["mee_px"] for r in mine])
            which = np.clip(np.digitize(d, edges[1:-1]), 0, n_bins - 1)
            centres, means = [], []
            for b in range(n_bins):
                sel = which == b
                if sel.any():
                    centres.append(float(d[sel].mean()))
                    means.append(float(mee[sel].mean()))
            (line,) = ax.plot(centres, means, marker="o", label=tracker_label(spec))
            ax.scatter(d, mee, s=10, alpha=0.3, color=line.get_color())
        zero = {r["clip"]: r for r in ok}
        ax.scatter([r["duration_s"] for r in zero.values()], [r["zero_motion"]["mee_px"] for r in zero.values()],
                   s=14, marker="x", color="black", label=ZERO_MOTION)
        ax.set_xlabel("clip duration (s)")
        ax.set_ylabel("MEE (px)")
        ax.set_title("Mean endpoint error over clip duration")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))  # outside: no data hidden
        fig.tight_layout()
        with atomic_write_path(path) as tmp:
            fig.savefig(tmp, dpi=config.plot_dpi, format="png")
    finally:
        plt.close(fig)
