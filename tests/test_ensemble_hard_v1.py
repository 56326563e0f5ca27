"""tools/ensemble_hard_v1.py: per-clip means over runs and the equal-k comparison on them."""
from __future__ import annotations

import json

import pytest

from tool_modules import load_tool


@pytest.fixture(scope="module")
def tool():
    return load_tool("ensemble_hard_v1")


def _run(path, scores):
    """An eval_hard_v1.py --json file with ``scores[clip][tracker]`` as d_avg."""
    rows = [{"clip": c, "tracker": t, "d_avg": v, "end_false_hidden_pct": 1.0}
            for c, per in scores.items() for t, v in per.items()]
    path.write_text(json.dumps({"config": {}, "flow_config": {}, "rows": rows}))
    return str(path)


def test_the_comparison_uses_the_mean_over_runs(tool, tmp_path, capsys):
    # seed1: A loses the first run by 0.2 and wins the others by 0.3: ahead on the mean
    a = _run(tmp_path / "a.json", {"seed1": {"mfst4": 98.2, "amfst4": 98.0}, "seed2": {"mfst4": 97.0, "amfst4": 97.5}})
    b = _run(tmp_path / "b.json", {"seed1": {"mfst4": 98.0, "amfst4": 98.3}, "seed2": {"mfst4": 97.4, "amfst4": 96.9}})
    c = _run(tmp_path / "c.json", {"seed1": {"mfst4": 98.0, "amfst4": 98.3}, "seed2": {"mfst4": 97.4, "amfst4": 96.9}})
    assert tool.main([a, b, c]) == 0
    out = capsys.readouterr().out
    assert "| seed1 | 98.07 | 98.20 |" in out and "| seed2 | 97.27 | 97.10 |" in out
    assert "amfst4 >= mfst4 on the ensemble means of 1/2 clips" in out
    assert tool.main([a]) == 0
    assert "amfst4 >= mfst4 on the ensemble means of 1/2 clips" in capsys.readouterr().out  # seed2 alone


def test_files_that_do_not_match_are_refused(tool, tmp_path):
    a = _run(tmp_path / "a.json", {"seed1": {"mfst4": 98.0, "amfst4": 98.0}})
    b = _run(tmp_path / "b.json", {"seed2": {"mfst4": 98.0, "amfst4": 98.0}})
    with pytest.raises(SystemExit, match="other clips or trackers"):
        tool.main([a, b])
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(SystemExit, match="not an eval_hard_v1.py --json file"):
        tool.main([str(tmp_path / "bad.json")])
    with pytest.raises(SystemExit, match="--metric occ_mee_px"):
        tool.main([a, "--metric", "occ_mee_px"])
    with_chain = _run(tmp_path / "chain.json", {"seed1": {"chain": 20.0, "mfst4": 98.0, "amfst4": 98.0}})
    with pytest.raises(SystemExit, match="other clips or trackers"):
        tool.main([a, with_chain])
    assert tool.main([a, with_chain, "--trackers", "mfst4", "amfst4"]) == 0
    with pytest.raises(SystemExit, match="none of the trackers mfst7"):
        tool.main([a, "--trackers", "mfst7"])
