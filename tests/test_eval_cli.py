"""``amfst eval`` end to end: process pool and Dask give identical numbers, resume, malformed clips."""
from __future__ import annotations

import json

import numpy as np
import pytest

from amfst_cv.cli import main
from amfst_cv.errors import InputError
from amfst_cv.evaluation import runner
from amfst_cv.evaluation.runner import EvalConfig, load_records, run_evaluation

from test_stir_loader import write_tiny_stir_clip

TRACKERS = "chain,amfst4"
#: Record fields that hold numbers (timings excluded: they differ between runs).
NUMBER_FIELDS = ("stir", "zero_motion", "dense", "end_visible_share", "n_frames", "duration_s", "status")


@pytest.fixture
def two_clips(tmp_path):
    data = tmp_path / "data"
    write_tiny_stir_clip(data, "01", "seq00", n_frames=21, velocity_xy=(0.5, 0.25), start_ms=0)
    write_tiny_stir_clip(data, "02", "seq01", n_frames=41, velocity_xy=(0.25, 0.5), start_ms=4000, seed=3)
    return data


@pytest.fixture
def synth_clips(tmp_path):
    """Two small clips from the synthetic generator (instrument passes, zoom, light change), STIR layout."""
    from amfst_cv.synth import SynthConfig
    from amfst_cv.synth.writer import write_stir_layout

    cfg = SynthConfig.small(n_frames=30)
    write_stir_layout(tmp_path / "synth_data", [cfg, cfg.replace(seed=1, n_frames=40)])
    return tmp_path / "synth_data"


def _numbers(out_dir):
    return {(r["clip"], r["tracker"]): {k: r[k] for k in NUMBER_FIELDS} for r in load_records(out_dir)}


def test_eval_pool_and_dask_give_identical_numbers(synth_clips, tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    out_pool = tmp_path / "pool"
    assert main(["eval", str(synth_clips), "--trackers", TRACKERS, "--workers", "2", "--out", str(out_pool)]) == 0
    printed = capsys.readouterr().out
    assert "A-MFST4" in printed and "zero motion" in printed and "Dense ground truth" in printed

    out_dask = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        code = main(["eval", str(synth_clips), "--trackers", TRACKERS, "--dask", cluster.scheduler_address,
                     "--out", str(out_dask), "-q"])
    assert code == 0
    pool, dask = _numbers(out_pool), _numbers(out_dask)
    assert len(pool) == 4 and pool == dask
    results = json.loads((out_pool / "results.json").read_text())
    assert results["table"]["has_dense_truth"] is True
    for row in results["table"]["rows"]:
        assert row["n_clips"] == 2 and row["mee_px"] >= 0 and 0 <= row["delta_avg"] <= 100
        assert row["extra"]["dense"]["n_once_occluded"] > 0      # the instrument passes over points
        assert row["occluded_mee_px"] is not None and row["il_ms"] > 0


def test_eval_table_and_plot_on_known_motion(two_clips, tmp_path):
    out_pool = tmp_path / "pool"
    assert main(["eval", str(two_clips), "--trackers", TRACKERS, "--out", str(out_pool), "-q"]) == 0

    # the table: paper's column order, A-MFST4 recovers the occluded point the chain loses
    results = json.loads((out_pool / "results.json").read_text())
    rows = {r["tracker"]: r for r in results["table"]["rows"]}
    assert results["table"]["has_dense_truth"] is True
    assert rows["amfst4"]["mee_px"] < 1.0 and rows["amfst4"]["delta_avg"] == pytest.approx(100.0)
    assert rows["amfst4"]["occluded_mee_px"] < 1.0
    # the occluded columns pool exactly the occluder's point 0 of each clip (occluded mid-clip, visible at the end)
    for row in rows.values():
        assert row["extra"]["dense"]["n_once_occluded"] == 2
        assert row["occluded_mee_px"] is not None and row["occluded_within_64"] in (0.0, 50.0, 100.0)
    assert rows["chain"]["il_ms"] > 0
    assert results["table"]["zero_motion"]["mee_px"] > 5.0
    assert len(results["clips"]) == 4
    table = (out_pool / "table.md").read_text()
    assert table.splitlines()[0] == ("| method | MCD px | MEE px | δ_avg | IL ms | occ. δ_avg | occ. <δ64 | "
                                     "occ. MEE px |")
    png = (out_pool / "mee_over_duration.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_resume_after_interruption(two_clips, tmp_path, monkeypatch):
    out = tmp_path / "out"
    real_run_job = runner.run_job
    calls = []

    def interrupted(job):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(job.key)
        return real_run_job(job)

    monkeypatch.setattr(runner, "run_job", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_evaluation(two_clips, ["chain", "amfst4"], out)
    assert sorted(p.stem for p in (out / "clips").glob("*.json")) == sorted(calls)
    assert not list((out / "clips").glob(".*"))  # no half-written temporary file left

    monkeypatch.setattr(runner, "run_job", real_run_job)
    seen = []
    records = run_evaluation(two_clips, ["chain", "amfst4"], out, on_record=lambda r, reused: seen.append(reused))
    assert sorted(seen) == [False, False, True, True]
    assert [r["status"] for r in records] == ["ok"] * 4
    # a third run recomputes nothing, and the reused numbers are the stored ones
    seen.clear()
    again = run_evaluation(two_clips, ["chain", "amfst4"], out, on_record=lambda r, reused: seen.append(reused))
    assert seen == [True] * 4 and again == records
    # other settings in the same folder are refused
    with pytest.raises(InputError, match="other settings"):
        run_evaluation(two_clips, ["chain"], out, config=EvalConfig(tau_px=5.0))


def test_malformed_clips_are_recorded_and_do_not_stop_the_others(tmp_path, capsys):
    data = tmp_path / "data"
    write_tiny_stir_clip(data, "01", "seq00", n_frames=17, velocity_xy=(0.25, 0.0), dense=False, occluder=False)
    bad_right = write_tiny_stir_clip(data, "02", "seq00", n_frames=17, velocity_xy=(0.25, 0.0), dense=False, occluder=False)
    write_tiny_stir_clip(data, "03", "seq00", n_frames=17, velocity_xy=(0.25, 0.0), dense=False, occluder=False)
    write_tiny_stir_clip(data, "04", "seq00", n_frames=17, velocity_xy=(0.25, 0.0), dense=False, occluder=False)
    (data / "02" / "right" / "seq00" / "frames" / bad_right["video_name"]).unlink()
    (data / "03" / "left" / "seq00" / "segmentation" / "icgstartseg.png").unlink()
    (data / "04" / "calib.json").write_text("{not json")
    out = tmp_path / "out"
    assert main(["eval", str(data), "--trackers", "chain", "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert "failed clip 02/left/seq00 (chain): clip 02/left/seq00: missing right video" in err
    assert "clip 03/left/seq00: missing start segmentation" in err
    assert "clip 04/left/seq00: bad calibration" in err
    results = json.loads((out / "results.json").read_text())
    assert {f["clip"] for f in results["table"]["failed"]} == {"02/left/seq00", "03/left/seq00", "04/left/seq00"}
    row = results["table"]["rows"][0]
    assert row["n_clips"] == 1 and row["n_failed"] == 3 and row["mee_px"] < 2.0
    # real-STIR-like data (no gt.npz): the occluded columns are blank, and the notes say why
    assert row["occluded_mee_px"] is None and results["table"]["has_dense_truth"] is False
    assert "no dense ground truth" in (out / "table.md").read_text()


def test_bad_usage_is_exit_2(two_clips, tmp_path, capsys):
    assert main(["eval", str(two_clips), "--trackers", "chain,mfst9", "--out", str(tmp_path / "o")]) == 2
    assert "mfst9" in capsys.readouterr().err
    assert main(["eval", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]) == 2
    assert "is not a folder" in capsys.readouterr().err


def test_half_resolution_scores_at_full_resolution(two_clips, tmp_path):
    full = run_evaluation(two_clips, ["amfst4"], tmp_path / "full", config=EvalConfig(dense_truth=False))
    half = run_evaluation(two_clips, ["amfst4"], tmp_path / "half", config=EvalConfig(scale=0.5, dense_truth=False))
    for f, h in zip(full, half):
        assert f["size_wh"] == h["size_wh"] == [128, 96]
        # same clips, errors still small in full-resolution pixels (tracking a 64x48 image costs accuracy)
        assert h["stir"]["mee_px"] < 2.0 and f["stir"]["mee_px"] < 1.0
        np.testing.assert_allclose(f["zero_motion"]["distances_px"], h["zero_motion"]["distances_px"])


def test_scale_rules_differ_by_half_a_pixel_at_half_resolution():
    from amfst_cv.evaluation.stir import scale_points_xy

    p = np.array([[10.0, 20.0]], np.float32)
    np.testing.assert_allclose(scale_points_xy(p, (64, 48), (128, 96), rule="stir"), [[20.0, 40.0]])  # STIR: x2
    np.testing.assert_allclose(scale_points_xy(p, (64, 48), (128, 96), rule="centre"), [[20.5, 40.5]])
    with pytest.raises(ValueError, match="rule"):
        scale_points_xy(p, (64, 48), (128, 96), rule="nearest")


def test_stir_json_for_the_official_scorer(two_clips, tmp_path, capsys):
    """Keys str(DATA/<dir>/left/seqNN), shared by the predictions and both truth files; the scorer's own check."""
    out, sj = tmp_path / "out", tmp_path / "stirjson"
    assert main(["eval", str(two_clips), "--trackers", "chain,amfst4", "--no-dense-truth", "--no-report",
                 "--stir-json", str(sj), "--out", str(out)]) == 0
    from amfst_cv.io.run_folder import MANIFEST_NAME, read_outputs

    names = sorted(p.name for p in sj.iterdir() if p.name != MANIFEST_NAME)  # a run folder: its manifest lists them
    assert sorted(read_outputs(sj)) == names == ["gt_positions_end.json", "gt_positions_start.json",
                                                 "latency_amfst4.json", "latency_chain.json",
                                                 "positions_amfst4.json", "positions_chain.json"]
    start = json.loads((sj / "gt_positions_start.json").read_text())
    end = json.loads((sj / "gt_positions_end.json").read_text())
    pred = json.loads((sj / "positions_amfst4.json").read_text())
    lat = json.loads((sj / "latency_amfst4.json").read_text())
    keys = {str(two_clips / "01" / "left" / "seq00"), str(two_clips / "02" / "left" / "seq01")}
    assert set(pred) == set(start) == set(end) == set(lat) == keys
    records = {r["clip"]: r for r in load_records(out) if r["tracker"] == "amfst4"}
    for key in keys:
        clip = key[len(str(two_clips)) + 1:]
        assert len(pred[key]) == len(start[key])  # start-centre order, one prediction per start point
        assert all(isinstance(v, int) for xy in start[key] for v in xy)
        # what calculate_error_from_json2d computes (nearest end centre per prediction) is the clip's MEE
        p, e = np.array(pred[key]), np.array(end[key])
        d = np.sqrt(((p[:, None] - e[None]) ** 2).sum(-1)).min(axis=1)
        assert d.mean() == pytest.approx(records[clip]["stir"]["mee_px"], abs=1e-4)
        assert len(lat[key]) == records[clip]["n_frames"]


def test_3d_accuracies_and_stir_json_on_stereo_synthetic_clips(tmp_path, capsys):
    from amfst_cv.synth import SynthConfig
    from amfst_cv.synth.writer import write_stir_layout

    data = tmp_path / "data"
    write_stir_layout(data, [SynthConfig.small(n_frames=16, seed=0)])
    sj = tmp_path / "sj"
    assert main(["eval", str(data), "--trackers", "amfst4", "--no-report", "--stir-json", str(sj),
                 "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "3D (stereo clips with depth truth" in out
    rec = [r for r in load_records(tmp_path / "out")][0]
    s3 = rec["stir3d"]
    assert s3["n_lifted"] > 0.5 * s3["n_points"] and s3["depth_error_mm"]["median"] < 0.5
    assert set(s3["accuracy_mm"]) == {"2", "4", "8", "16", "32"}
    pos3 = json.loads((sj / "positions3d_amfst4.json").read_text())
    end3 = json.loads((sj / "gt_3d_positions_end.json").read_text())
    assert set(pos3) == set(end3) and len(next(iter(pos3.values()))[0]) == 3
