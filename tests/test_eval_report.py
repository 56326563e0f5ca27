"""Aggregation of job records into the ablation table (hand-made records, hand-computed rows)."""
from __future__ import annotations

import json

import pytest

from amfst_cv.evaluation.latency import LatencyConfig
from amfst_cv.evaluation.report import (build_report, format_markdown, format_table, plot_mee_over_duration,
                                        tracker_label, write_results_json)
from amfst_cv.evaluation.stir_metrics import score_stir_clip


def _record(clip, tracker, pred, gt, *, duration_s, frame_ms, dense=None, status="ok"):
    if status != "ok":
        return {"clip": clip, "tracker": tracker, "status": "failed", "error": f"clip {clip}: broken"}
    return {"clip": clip, "tracker": tracker, "status": "ok", "error": None, "duration_s": duration_s,
            "stir": score_stir_clip(pred, gt).to_dict(), "zero_motion": score_stir_clip(gt, gt).to_dict(),
            "frame_seconds": [v / 1000.0 for v in frame_ms], "dense": dense}


def _dense(occ_errors, end_errors):
    nan_metrics = {"mean_epe_px": None, "occlusion_accuracy": 90.0, "average_jaccard": None}
    return {"metrics": nan_metrics, "occluded_end_errors_px": occ_errors, "end_errors_px": end_errors}


def test_rows_pool_occluded_errors_and_keep_paper_column_order(tmp_path):
    records = [
        _record("a", "amfst4", [[0, 0], [10, 0]], [[0, 3], [10, 4]], duration_s=2.0, frame_ms=[50, 1, 3],
                dense=_dense([4.0, 70.0], [1.0, 4.0, 70.0])),
        _record("b", "amfst4", [[0, 0]], [[0, 8]], duration_s=4.0, frame_ms=[50, 5],
                dense=_dense([], [2.0])),            # a clip without once-occluded points adds nothing
        _record("a", "chain", [[0, 0], [10, 0]], [[0, 30], [10, 40]], duration_s=2.0, frame_ms=[50, 2, 2]),
        _record("b", "chain", None, None, duration_s=4.0, frame_ms=[], status="failed"),
    ]
    report = build_report(records, ["chain", "amfst4"], latency=LatencyConfig(skip_frames=1))
    chain, amfst = report.rows
    assert (chain.method, amfst.method) == ("chain", "A-MFST4")
    # A-MFST4: clip MEEs 3.5 and 8 -> 5.75; clip MCDs 7 and 16 -> 11.5
    assert amfst.mee_px == pytest.approx(5.75) and amfst.mcd_px == pytest.approx(11.5)
    # pooled errors 3, 4, 8: <=4 2/3, <=8 3/3, ... -> (66.67 + 100 * 4) / 5
    assert amfst.delta_avg == pytest.approx((200 / 3 + 400) / 5)
    assert amfst.il_ms == pytest.approx(3.0)           # frames after the first: 1, 3, 5 ms
    # occluded: pooled 4 and 70 -> MEE 37, <d64 50 %, delta_avg (50 + 50 + 50 + 50 + 50) / 5
    assert amfst.occluded_mee_px == pytest.approx(37.0)
    assert amfst.occluded_within_64 == pytest.approx(50.0)
    assert amfst.occluded_delta_avg == pytest.approx(50.0)
    assert amfst.extra["dense"]["occlusion_accuracy"] == pytest.approx(90.0)
    assert amfst.extra["dense"]["average_jaccard"] is None
    assert chain.n_clips == 1 and chain.n_failed == 1 and chain.occluded_mee_px is None
    assert report.failed == ({"clip": "b", "tracker": "chain", "error": "clip b: broken"},)
    assert report.zero_motion.mee_px == pytest.approx(0.0)

    text = format_table(report)
    assert text.splitlines()[0].split() == ["method", "MCD", "px", "MEE", "px", "δ_avg", "IL", "ms", "occ.",
                                            "δ_avg", "occ.", "<δ64", "occ.", "MEE", "px"]
    md = format_markdown(report)
    assert "| A-MFST4 | 11.50 | 5.75 | 93.3 | 3.0 | 50.0 | 50.0 | 37.00 |" in md
    # chain: NN errors 30 and sqrt(10^2 + 30^2) = 31.62 (both predictions nearest to (0, 30)) -> MEE 30.81;
    # MCD adds mean_b min_a = (30 + 40) / 2; both errors are within 32 and 64 px -> delta_avg 40
    assert "| chain | 65.81 | 30.81 | 40.0 | 2.0 |  |  |  |" in md
    assert "b (chain): clip b: broken" in md
    # dense table: end errors 1, 4, 70, 2 pooled -> MEE 19.25, 3 of 4 within every threshold <= 64 -> 75 %;
    # mean EPE and AJ were not finite in any clip -> blank; OA is the clip mean; 2 once-occluded points
    assert "| A-MFST4 | 19.25 | 75.0 |  | 90.0 |  | 2 |" in md
    assert "Dense ground truth" in format_table(report)

    write_results_json(tmp_path / "results.json", report, records)
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["table"]["rows"][1]["occluded_mee_px"] == pytest.approx(37.0)
    plot_mee_over_duration(tmp_path / "plot.png", records, ["chain", "amfst4"])
    assert (tmp_path / "plot.png").read_bytes()[:4] == b"\x89PNG"


def test_tracker_labels():
    assert [tracker_label(t) for t in ("chain", "chain+fb", "mfst7", "amfst3", "amfst4:paper")] == \
        ["chain", "chain+fb", "MFST7", "A-MFST3", "A-MFST4:paper"]
