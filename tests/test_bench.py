"""``amfst bench`` on a tiny synthetic clip: the table and JSON rows are complete and consistent (no timing asserts)."""
import json

import pytest

from amfst_cv.bench import BenchConfig, format_table, parse_sizes, run_bench
from amfst_cv.cli import main
from amfst_cv.errors import InputError


def test_cli_writes_rows(tmp_path, capsys):
    out = tmp_path / "bench.json"
    code = main(["bench", "--sizes", "160x128", "--points", "16,24", "--frames", "40", "--skip", "5",
                 "--trackers", "chain,mfst7,amfst3", "--json", str(out)])
    assert code == 0
    record = json.loads(out.read_text())
    rows = record["rows"]
    assert [(r["tracker"], r["points"]) for r in rows] == [
        ("chain", 16), ("mfst7", 16), ("amfst3", 16), ("chain", 24), ("mfst7", 24), ("amfst3", 24)]
    held = {r["tracker"]: r["frames_held"] for r in rows}
    # memory bounds: chain 1 frame, A-MFST-k k frames, MFST7 frame 0 + the last 32 (39 frames tracked)
    assert held == {"chain": 1, "mfst7": 33, "amfst3": 3}
    calls = {r["tracker"]: r["flow_calls"] for r in rows}
    assert calls == {"chain": 1, "mfst7": 14, "amfst3": 6}
    for r in rows:
        assert r["timed_frames"] == 39 - 5
        assert r["median_ms"] <= r["p95_ms"] <= r["p99_ms"]
        assert 0.0 <= r["overhead_share"] <= 1.0  # flow time is measured inside the frame time
        assert r["traced_peak_mib"] > r["features_mib"] > 0.0  # the held features are numpy arrays, traced
        assert r["maxrss_mib"] > 0.0
    # features: one grey uint8 frame per frame held
    r = rows[1]
    assert r["features_mib"] * 1024 * 1024 == pytest.approx(33 * 160 * 128)
    assert record["environment"]["cpu_count"] >= 1
    text = capsys.readouterr().out
    assert "| mfst7 | base | 24 | 160x128 |" in text and str(out) in text


def test_library_interleaved_repeats_without_memory_pass():
    rows = run_bench(["chain+fb"], [8], [(96, 64)], config=BenchConfig(n_frames=12, skip_frames=2, repeats=2,
                                                                        memory_pass=False),
                     tracker_config={"tau_px": 3.0}, flow_config={"window_px": 11})
    assert len(rows) == 1
    assert rows[0]["timed_frames"] == 2 * (11 - 2)
    assert rows[0]["traced_peak_mib"] is None and rows[0]["flow_calls"] == 2
    assert "| chain+fb | base | 8 | 96x64 |" in format_table(rows)


def test_variants_interleaved_in_one_run(tmp_path):
    out = tmp_path / "v.json"
    code = main(["bench", "--sizes", "96x64", "--points", "8", "--frames", "12", "--skip", "2", "--no-memory",
                 "--trackers", "amfst3", "--variant", "seq:workers=1", "--variant", "par:workers=2,cv_threads=1",
                 "--variant", "small:lk.window_px=9", "--json", str(out), "-q"])
    assert code == 0
    record = json.loads(out.read_text())
    assert [r["variant"] for r in record["rows"]] == ["seq", "par", "small"]
    assert record["settings"]["variants"][1] == {"name": "par", "tracker_config": {"workers": 2},
                                                 "flow_config": {}, "cv_threads": 1}
    assert all(r["flow_calls"] == 6 and r["frames_held"] == 3 for r in record["rows"])


@pytest.mark.parametrize("interleave", ["pass", "frame"])
def test_interleave_frame_steps_every_tracker_through_each_frame_together(tmp_path, monkeypatch, interleave):
    from amfst_cv.tracking.trackers import Tracker

    order = []
    track = Tracker.track

    def logged(self, frame, *args, **kwargs):
        step = track(self, frame, *args, **kwargs)
        order.append((id(self), step.frame_index))
        return step

    monkeypatch.setattr(Tracker, "track", logged)
    out = tmp_path / "v.json"
    code = main(["bench", "--sizes", "96x64", "--points", "8", "--frames", "12", "--skip", "2", "--no-memory",
                 "--trackers", "amfst3", "--variant", "a:", "--variant", "b:lk.window_px=9", "--interleave",
                 interleave, "--json", str(out), "-q"])
    assert code == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(r["variant"], r["timed_frames"]) for r in rows] == [("a", 11 - 2), ("b", 11 - 2)]
    frames = [t for _, t in order]
    if interleave == "frame":
        assert frames == [t for t in range(1, 12) for _ in range(2)]  # both trackers at t before either at t+1
        assert order[0][0] != order[2][0]  # and the order rotates: the other tracker goes first at frame 2
    else:
        assert frames == list(range(1, 12)) * 2  # one whole pass, then the other


@pytest.mark.parametrize("argv, match", [
    (["--sizes", "10x10"], "WIDTHxHEIGHT"),
    (["--sizes", "640"], "WIDTHxHEIGHT"),
    (["--points", "0"], "positive integer"),
    (["--trackers", "amfst9"], "amfst"),
    (["--set", "bogus=1"], "bogus"),
    (["--lk", "window_px=4"], "window_px"),
    (["--frames", "10", "--skip", "9"], "skip_frames"),
    (["--variant", "a:workers=0"], "workers"),
    (["--variant", "a:workers"], "KEY=VALUE"),
    (["--variant", "a:cv_threads=-1"], "cv_threads"),
])
def test_bad_options_exit_2(tmp_path, capsys, argv, match):
    code = main(["bench", "--json", str(tmp_path / "b.json"), "-q", *argv])
    assert code == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "b.json").exists()


def test_parse_sizes():
    assert parse_sizes("640x512, 1280X1024") == [(640, 512), (1280, 1024)]
    with pytest.raises(InputError, match="no image size"):
        parse_sizes(" , ")
