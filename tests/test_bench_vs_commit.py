"""``tools/bench_vs_commit.py``: both modes run the two codes and print their table (this checkout against itself)."""
import re
import sys
from pathlib import Path

import pytest

from tool_modules import load_tool

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def tool():
    return load_tool("bench_vs_commit")


def test_paired_mode_times_both_codes_in_one_process(tool, capsys):
    try:
        assert tool.main(["--baseline", str(REPO), "--frames", "18", "--repeats", "1", "--paired"]) == 0
    finally:
        # the baseline's copy was imported under its own name; leave no trace for other tests
        for name in [m for m in sys.modules if m.split(".")[0] == tool._BASE_PACKAGE]:
            del sys.modules[name]
    out = capsys.readouterr().out
    assert "pass 1: baseline" in out
    ratio = float(re.search(r"median per-frame ratio \(quartiles\) \| ([0-9.]+)", out).group(1))
    assert 0.3 < ratio < 3.0  # the same code on both sides: about 1, whatever the load


def test_subprocess_mode_prints_both_summaries(tool, capsys):
    assert tool.main(["--baseline", str(REPO), "--frames", "18", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert "median of the run medians, ms | median of each frame's fastest run, ms" in out
    assert re.search(r"\| ratio \| [0-9.]+ \| [0-9.]+ \|", out)


def test_baseline_without_a_package_is_refused(tool, tmp_path):
    with pytest.raises(SystemExit, match="no amfst_cv package there"):
        tool.main(["--baseline", str(tmp_path)])


def test_set_changes_this_checkouts_tracker_only(tool, capsys, monkeypatch):
    import amfst_cv.tracking as tracking

    seen = []
    real = tracking.make_tracker

    def recording(kind, **kwargs):
        seen.append(kwargs.get("config"))
        return real(kind, **kwargs)

    monkeypatch.setattr(tracking, "make_tracker", recording)
    try:
        assert tool.main(["--baseline", str(REPO), "--frames", "18", "--repeats", "1", "--paired",
                          "--set", "fine_passes=both"]) == 0
    finally:
        for name in [m for m in sys.modules if m.split(".")[0] == tool._BASE_PACKAGE]:
            del sys.modules[name]
    assert seen == [{"fine_passes": "both"}]  # the baseline's copy builds its own, with its defaults
    assert "| this checkout (fine_passes=both) |" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="--set: TrackerConfig: unknown key"):
        tool.main(["--baseline", str(REPO), "--set", "bogus=1"])
