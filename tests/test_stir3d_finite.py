"""STIR 3D files the official scorer can always read: every prediction finite, the way it was lifted counted.

The official scorer (STIRMetrics' ``calculate_error_from_json3d.py``) stops on a single non-finite
prediction. A clip whose right view is black has no stereo match at all; its points must still be
written as finite 3D points, lifted by the documented fallbacks of :mod:`amfst_cv.evaluation.stir3d`.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from amfst_cv.cli import main
from amfst_cv.evaluation.report import tracker_label
from amfst_cv.evaluation.runner import EvalConfig, load_records, run_evaluation
from amfst_cv.evaluation.stir3d import FAR_LIMIT_DISPARITY_PX, LIFT_METHODS, format_stir3d_table, lift_disparity
from amfst_cv.io.video import AtomicVideoWriter, open_frames

N_FRAMES = 16


def _rewrite_right(data, seq: str, blacken) -> None:
    """Replace the right video of clip ``seq`` with its frames passed through ``blacken(index, frame)``."""
    (path,) = sorted(data.glob(f"*/right/{seq}/frames/*.mp4"))
    frames = list(open_frames(path))
    h, w = frames[0].shape[:2]
    with AtomicVideoWriter(path, fps=25.0, size_wh=(w, h), fourcc="mp4v") as writer:
        for i, frame in enumerate(frames):
            writer.write(blacken(i, frame))


@pytest.fixture(scope="module")
def stereo_tree(tmp_path_factory):
    """Two small synthetic stereo clips; seq01's right view is black in every frame."""
    from amfst_cv.synth import SynthConfig
    from amfst_cv.synth.writer import write_stir_layout

    data = tmp_path_factory.mktemp("stir3d") / "data"
    write_stir_layout(data, [SynthConfig.small(n_frames=N_FRAMES, seed=0), SynthConfig.small(n_frames=N_FRAMES, seed=1)])
    _rewrite_right(data, "seq01", lambda i, f: np.zeros_like(f))
    return data


@pytest.fixture(scope="module")
def evaluated(stereo_tree, tmp_path_factory):
    """``amfst eval --stir-json`` on the tree: (records by clip, scorer files, results.json, console)."""
    base = tmp_path_factory.mktemp("stir3d_out")
    import contextlib
    import io

    buf = io.StringIO()  # capsys is function-scoped: a module fixture captures by redirecting
    with contextlib.redirect_stdout(buf):
        code = main(["eval", str(stereo_tree), "--trackers", "chain,amfst4", "--no-report", "-q",
                     "--stir-json", str(base / "sj"), "--out", str(base / "out")])
    assert code == 0
    records = {(r["clip"].split("/")[-1], r["tracker"]): r for r in load_records(base / "out")}
    files = {p.name: json.loads(p.read_text()) for p in (base / "sj").glob("*3d*.json")}
    results = json.loads((base / "out" / "results.json").read_text())
    return records, files, results, buf.getvalue()


def test_a_black_right_view_gives_finite_files_and_says_how_points_were_lifted(evaluated):
    records, files, _, _ = evaluated
    for tracker in ("chain", "amfst4"):
        doc = files[f"positions3d_{tracker}.json"]
        assert len(doc) == 2
        for key, points in doc.items():
            arr = np.array(points, dtype=float)  # a null would make this fail or give NaN
            assert arr.ndim == 2 and arr.shape[1] == 3 and np.isfinite(arr).all(), key
        black = records[("seq01", tracker)]["stir3d"]
        assert black["n_lifted"] == 0 and black["lifted_by"]["matched"] == 0 == black["lifted_by"]["clip_median"]
        assert sum(black["lifted_by"].values()) == black["n_points"] == len(black["lift_method"])
        # no frame ever matched: only the dense backend (spurious matches on black) or the far limit remain
        assert black["lifted_by"]["last_known"] == 0
        assert black["lifted_by"]["far_limit"] >= 0.5 * black["n_points"]
        assert set(black["lift_method"]) <= {"dense", "far_limit"}
        good = records[("seq00", tracker)]["stir3d"]
        assert good["lifted_by"]["matched"] > 0.5 * good["n_points"]
        assert good["lifted_by"]["matched"] + good["lifted_by"]["clip_median"] == good["n_points"]


def _scorer(pred, gt_end):
    """What calculate_error_from_json3d computes for one clip: nearest end point per prediction, mm."""
    p, e = np.asarray(pred, float), np.asarray(gt_end, float)
    return np.sqrt(((p[:, None] - e[None]) ** 2).sum(-1)).min(axis=1)


def test_the_package_scores_exactly_what_the_files_hold(evaluated):
    records, files, _, _ = evaluated
    end = files["gt_3d_positions_end.json"]
    for tracker in ("chain", "amfst4"):
        for key, pred in files[f"positions3d_{tracker}.json"].items():
            rec = records[(key.split("/")[-1], tracker)]["stir3d"]
            d = _scorer(pred, end[key])
            assert d.mean() == pytest.approx(rec["mee_mm"], rel=1e-5)
            for t, share in rec["accuracy_mm"].items():
                assert np.mean(d <= float(t)) == pytest.approx(share, abs=1e-9)


def test_results_json_holds_the_console_3d_table_and_its_zero_motion_row(evaluated):
    records, files, results, console = evaluated
    table = results["stir3d"]
    assert [row["tracker"] for row in table["rows"]] == ["chain", "amfst4"]
    assert format_stir3d_table(table, labels=tracker_label) in console  # the console prints this very dict
    # the pooled numbers, recomputed from the records: accuracy pooled over points, MEE averaged over clips
    for row in table["rows"]:
        mine = [r["stir3d"] for (_, t), r in records.items() if t == row["tracker"]]
        n = sum(s["n_points"] for s in mine)
        for t in ("2", "4", "8", "16", "32"):
            assert row["accuracy_mm"][t] == pytest.approx(sum(s["accuracy_mm"][t] * s["n_points"] for s in mine) / n)
        assert row["mee_mm"] == pytest.approx(np.mean([s["mee_mm"] for s in mine]))
        assert row["delta_avg"] == pytest.approx(100 * np.mean(list(row["accuracy_mm"].values())))
    # the control: the start truth as the prediction, scored like the official scorer's zero-motion row
    zero = table["zero_motion"]
    start, end = files["gt_3d_positions_start.json"], files["gt_3d_positions_end.json"]
    d = np.concatenate([_scorer(start[k], end[k]) for k in start])
    assert zero["n_clips"] == 2 and zero["n_points"] == d.size
    for t in ("2", "4", "8", "16", "32"):
        assert zero["accuracy_mm"][t] == pytest.approx(np.mean(d <= float(t)))
    assert "zero motion" in console.split("3D (stereo clips")[1]


def test_a_missing_mee_prints_n_a_not_zero(stereo_tree, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["eval", str(stereo_tree), "--trackers", "chain", "--no-report", "-q", "--out", str(out)]
    assert main(args) == 0
    capsys.readouterr()
    # a record whose tracker lifted no point (an older record, or a clip without points): mee_mm null
    for path in (out / "clips").glob("*.json"):
        rec = json.loads(path.read_text())
        rec["stir3d"]["mee_mm"] = None
        rec["stir3d"]["depth_error_mm"]["median"] = None
        path.write_text(json.dumps(rec))
    assert main(args) == 0  # resumes from the edited records
    table3d = capsys.readouterr().out.split("3D (stereo clips")[1]
    line = next(ln for ln in table3d.splitlines() if ln.startswith("chain "))
    cells = line.split()
    assert cells[2] == "n/a" and cells[-1] == "n/a" and "0.00" not in line
    assert json.loads((out / "results.json").read_text())["stir3d"]["rows"][0]["mee_mm"] is None


def test_a_right_view_black_only_at_the_end_uses_each_points_last_known_disparity(tmp_path):
    from amfst_cv.synth import SynthConfig
    from amfst_cv.synth.writer import write_stir_layout

    data = tmp_path / "data"
    write_stir_layout(data, [SynthConfig.small(n_frames=N_FRAMES, seed=0)])
    normal = run_evaluation(data, ["amfst4"], tmp_path / "normal", config=EvalConfig(disparity="none"))[0]["stir3d"]
    _rewrite_right(data, "seq00", lambda i, f: np.zeros_like(f) if i == N_FRAMES - 1 else f)
    rec = run_evaluation(data, ["amfst4"], tmp_path / "out", config=EvalConfig(disparity="none"))[0]["stir3d"]
    assert rec["lifted_by"]["last_known"] == rec["n_points"]  # no dense rule: every point from an earlier frame
    # the penultimate frame's disparity is close to the last one's: the 3D scores stay near the normal run's
    assert rec["accuracy_mm"]["4"] >= normal["accuracy_mm"]["4"] - 0.1
    assert rec["mee_mm"] < 2.0 * normal["mee_mm"] + 1.0


class _ConstantDense:
    name = "constant"

    def __init__(self, value):
        self.value = value

    def compute(self, left_r, right_r):
        return np.full(left_r.shape[:2], self.value, np.float32)


def test_lift_disparity_tries_each_rule_in_order():
    rng = np.random.default_rng(0)
    left = rng.integers(0, 255, (64, 96), dtype=np.uint8)
    left = np.repeat(left[:, :, None], 3, axis=2)
    import cv2 as cv

    left = cv.GaussianBlur(left, (5, 5), 1.5)
    right = np.roll(left, -6, axis=1)  # disparity 6 px everywhere
    pts = np.array([[40.0, 30.0], [50.0, 20.0], [30.0, 40.0]], np.float32)
    d, m, _ = lift_disparity(left, right, pts, doffs_px=0.0)
    assert [LIFT_METHODS[i] for i in m] == ["matched"] * 3
    np.testing.assert_allclose(d, 6.0, atol=0.1)
    black = np.zeros_like(right)
    d, m, _ = lift_disparity(left, black, pts, doffs_px=0.0, dense=_ConstantDense(5.0))
    assert [LIFT_METHODS[i] for i in m] == ["dense"] * 3 and np.allclose(d, 5.0)
    known = np.array([4.0, np.nan, 3.0], np.float32)
    d, m, _ = lift_disparity(left, black, pts, doffs_px=0.0, dense=_ConstantDense(np.nan), last_known=lambda: known)
    assert [LIFT_METHODS[i] for i in m] == ["last_known", "far_limit", "last_known"]
    np.testing.assert_allclose(d, [4.0, FAR_LIMIT_DISPARITY_PX, 3.0])
    # a disparity at or beyond infinity (d + doffs <= 0) is no disparity: the next rule decides
    d, m, _ = lift_disparity(left, black, pts, doffs_px=-2.0, dense=_ConstantDense(1.5))
    assert [LIFT_METHODS[i] for i in m] == ["far_limit"] * 3 and np.allclose(d + -2.0, FAR_LIMIT_DISPARITY_PX)
    assert all(math.isfinite(v) for v in d)


def test_format_stir3d_table_prints_n_a_for_every_missing_value():
    row = {"tracker": "amfst4", "n_clips": 1, "n_points": 0, "accuracy_mm": {k: None for k in ("2", "4", "8", "16", "32")},
           "delta_avg": None, "mee_mm": None, "depth_error_median_mm": None, "lifted_by": {}}
    text = format_stir3d_table({"thresholds_mm": [2, 4, 8, 16, 32], "rows": [row], "zero_motion": None})
    last = text.splitlines()[-1].split()
    assert last[0] == "amfst4" and last[2:] == ["n/a"] * 8


def test_write_stir_json_refuses_records_with_non_finite_3d_predictions(evaluated, tmp_path):
    from amfst_cv.errors import InputError
    from amfst_cv.evaluation.stir_json import write_stir_json

    records, _, _, _ = evaluated
    old = json.loads(json.dumps(records[("seq01", "amfst4")]))
    old["stir3d"]["end_xyz_mm"][0] = [None, None, None]  # what a record of version 3 held for such a clip
    with pytest.raises(InputError, match=r"seq01 \(amfst4\) holds non-finite 3D predictions"):
        write_stir_json(tmp_path, "data", [old])
