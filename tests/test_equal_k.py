"""tools/equal_k.py: issue 24's equal-k tables pooled from eval_hard_v1 --json files of one run."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tool_modules import load_tool


@pytest.fixture(scope="module")
def tool():
    return load_tool("equal_k")


def _row(clip, tracker, d_avg, *, false_hidden=4.0, hidden_right=3.0, wrong_visible=1.0, occ_mee=1.0):
    return {"clip": clip, "tracker": tracker, "d_avg": d_avg, "occ_mee_px": occ_mee,
            "end_false_hidden_pct": false_hidden, "end_hidden_right_pct": hidden_right,
            "end_wrong_visible_pct": wrong_visible}


def _write(path, rows, config=None):
    path.write_text(json.dumps({"config": config or {}, "flow_config": {}, "rows": rows}))
    return path


def test_two_halves_of_a_run_are_pooled_and_a_tie_counts_as_not_losing(tool, tmp_path, capsys):
    a = _write(tmp_path / "a.json", [_row("s1", "mfst4", 98.0), _row("s1", "amfst4", 98.5, wrong_visible=2.0),
                                     _row("s2", "mfst4", 97.0), _row("s2", "amfst4", 97.0)])
    b = _write(tmp_path / "b.json", [_row("s3", "mfst4", 99.0), _row("s3", "amfst4", 98.0, false_hidden=6.0)])
    rows = tool.load_rows([a, b])
    assert len(rows) == 6
    e = tool.equal_k(rows, "amfst4", "mfst4")
    assert e["clips"] == 3 and e["wins"] == 2  # s1 ahead, s2 level, s3 behind
    assert e["mean"] == pytest.approx((0.5 + 0.0 - 1.0) / 3) and e["lowest"] == pytest.approx(-1.0)
    s = tool.tracker_summary(rows, "amfst4")
    assert s["lowest_clip"] == "s2" and s["false_hidden_pct"] == pytest.approx(14.0 / 3)
    # more than 8 px off whatever the flag: the false-hidden ones outside 8 px plus the wrong visible ones
    assert s["wrong_either_pct"] == pytest.approx(((4 - 3 + 2) + (4 - 3 + 1) + (6 - 3 + 1)) / 3)
    assert tool.main([str(a), str(b)]) == 0
    out = capsys.readouterr().out
    assert "| 4 | 2 of 3 | -0.17 (0.76) | -1.00 |" in out
    assert "| amfst4 | 3 | 97.83 | 97.00 (s2) | 4.67 | 1.33 | 3.00 | 1.00 |" in out


def test_the_baseline_is_compared_clip_by_clip(tool, tmp_path, capsys):
    base = _write(tmp_path / "base.json", [_row("s1", "amfst4", 98.0), _row("s2", "amfst4", 97.0),
                                           _row("s9", "amfst4", 10.0)])
    new = _write(tmp_path / "new.json", [_row("s1", "amfst4", 98.5), _row("s2", "amfst4", 97.0)])
    c = tool.paired_change(tool.load_rows([base]), tool.load_rows([new]), "amfst4")
    assert (c["clips"], c["up"], c["down"], c["equal"]) == (2, 1, 0, 1)  # s9 is not in the run
    assert c["before"] == pytest.approx(97.5) and c["after"] == pytest.approx(97.75)
    assert tool.main([str(new), "--baseline", str(base)]) == 0
    assert "| amfst4 | 2 | 97.50 -> 97.75 | 4.00 -> 4.00 | 1 / 0 / 1 |" in capsys.readouterr().out


def test_rows_from_before_the_wrong_place_columns_print_as_missing(tool, tmp_path, capsys):
    old = {"clip": "s1", "tracker": "mfst4", "d_avg": 98.0, "occ_mee_px": 1.0, "end_false_hidden_pct": 5.0}
    path = _write(tmp_path / "old.json", [old])
    assert tool.main([str(path)]) == 0
    assert "| mfst4 | 1 | 98.00 | 98.00 (s1) | 5.00 | n/a | n/a | 1.00 |" in capsys.readouterr().out


def test_files_that_are_not_one_run_are_refused(tool, tmp_path):
    a = _write(tmp_path / "a.json", [_row("s1", "mfst4", 98.0)])
    with pytest.raises(SystemExit, match="clip s1 of mfst4 is in two files"):
        tool.load_rows([a, _write(tmp_path / "again.json", [_row("s1", "mfst4", 97.0)])])
    with pytest.raises(SystemExit, match="differ from the first file's"):
        tool.load_rows([a, _write(tmp_path / "other.json", [_row("s2", "mfst4", 97.0)], {"max_pins": 1})])
    with pytest.raises(SystemExit, match="missing.json: no such file"):
        tool.load_rows([tmp_path / "missing.json"])
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(SystemExit, match="no 'rows' list"):
        tool.load_rows([tmp_path / "list.json"])
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(SystemExit, match="bad.json: not JSON"):
        tool.load_rows([tmp_path / "bad.json"])


def test_an_ensemble_averages_each_clip_over_runs_told_apart_by_their_settings(tool, tmp_path, capsys):
    # run 1 (two halves) and run 2 of the same three clips; A - M per clip: run 1 +1, -1, +0.5; run 2 -1, -1, +0.5
    run1 = [_write(tmp_path / "a1.json", [_row("s1", "mfst4", 98.0), _row("s1", "amfst4", 99.0),
                                          _row("s2", "mfst4", 98.0), _row("s2", "amfst4", 97.0)]),
            _write(tmp_path / "b1.json", [_row("s3", "mfst4", 97.0), _row("s3", "amfst4", 97.5)])]
    second = {"guess_sigma_px": 40.01}
    run2 = [_write(tmp_path / "a2.json", [_row("s1", "mfst4", 99.0), _row("s1", "amfst4", 98.0, false_hidden=6.0),
                                          _row("s2", "mfst4", 98.0), _row("s2", "amfst4", 97.0)], second),
            _write(tmp_path / "b2.json", [_row("s3", "mfst4", 97.0), _row("s3", "amfst4", 97.5)], second)]
    runs = tool.load_runs([run1[0], run2[0], run1[1], run2[1]])  # grouped by settings, whatever the order
    assert [len(r) for r in runs] == [6, 6]
    rows = tool.ensemble_rows(runs)
    assert rows[("s1", "amfst4")]["d_avg"] == pytest.approx(98.5)
    assert rows[("s1", "mfst4")]["d_avg"] == pytest.approx(98.5)
    assert rows[("s1", "amfst4")]["end_false_hidden_pct"] == pytest.approx(5.0)
    e = tool.equal_k(rows, "amfst4", "mfst4")
    assert e["wins"] == 2 and e["mean"] == pytest.approx((0.0 - 1.0 + 0.5) / 3)  # s1 level on the average
    spread = tool.run_spread(runs, "amfst4")
    assert spread["means"] == pytest.approx([(99.0 + 97.0 + 97.5) / 3, (98.0 + 97.0 + 97.5) / 3])
    assert spread["clip_sd"] == pytest.approx(0.0)  # s1 moves by 1, s2 and s3 not: the median clip is still
    g = tool.run_agreement(runs, "amfst4", "mfst4")
    assert g["wins"] == [2, 1] and g["correlation"] == pytest.approx(
        float(np.corrcoef([1.0, -1.0, 0.5], [-1.0, -1.0, 0.5])[0, 1]))
    assert tool.main([*map(str, run1 + run2), "--ensemble"]) == 0
    out = capsys.readouterr().out
    assert "| 4 | 2 of 3 | -0.17 (0.76) | -1.00 |" in out  # the equal-k table of the averaged clips
    assert "2 runs, each clip's scores averaged over them" in out
    assert "| amfst4 | 97.83 / 97.50 | 0.00 |" in out
    assert f"| 4 | 2 / 1 of 3 | {g['correlation']:.2f} |" in out


def test_an_ensemble_needs_two_runs_of_the_same_clips(tool, tmp_path):
    a = _write(tmp_path / "a.json", [_row("s1", "mfst4", 98.0)])
    b = _write(tmp_path / "b.json", [_row("s2", "mfst4", 98.0)])
    with pytest.raises(SystemExit, match="needs at least 2 runs: files whose settings differ"):
        tool.load_runs([a, b])
    other = _write(tmp_path / "other.json", [_row("s1", "mfst4", 98.0), _row("s9", "mfst4", 90.0)],
                   {"guess_sigma_px": 40.01})
    with pytest.raises(SystemExit, match="did not score the same clips .clip s9 of mfst4 is in one only"):
        tool.load_runs([a, other])


def test_trackers_picks_the_rows_of_the_trackers_every_run_scored(tool, tmp_path):
    a = _write(tmp_path / "a.json", [_row("s1", "chain", 20.0), _row("s1", "mfst4", 98.0)])
    b = _write(tmp_path / "b.json", [_row("s1", "mfst4", 97.0)], {"guess_sigma_px": 40.01})
    with pytest.raises(SystemExit, match="clip s1 of chain is in one only"):
        tool.load_runs([a, b])
    runs = tool.load_runs([a, b], ["mfst4"])
    assert tool.ensemble_rows(runs) == {("s1", "mfst4"): pytest.approx(
        {"clip": "s1", "tracker": "mfst4", **{f: v for f, v in _row("s1", "mfst4", 97.5).items()
                                              if f not in ("clip", "tracker")}})}
    assert set(tool.load_rows([a], ["chain"])) == {("s1", "chain")}
