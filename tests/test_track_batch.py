"""``amfst track A B C --out DIR``: one folder per input, a summary, local processes and Dask give the same tracks.

Small generated clips (10 frames, 96x80; ``tests/test_cli_track.py``'s helpers); the references are
one-by-one runs of the same command.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from amfst_cv.cli import main
from amfst_cv.io.run_folder import MANIFEST_NAME

from test_cli_track import _frames, _write_video

FLAGS = ["--grid", "16", "--no-report", "-q"]
ARRAYS = ("positions_xy", "visible", "epe_px", "source_frame", "frame_indices", "query_xy", "query_frame")


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    """Two readable clips and one that is not, and the readable ones tracked one by one."""
    root = tmp_path_factory.mktemp("batch_clips")
    paths = {"a": _write_video(root / "a.mp4", _frames(10)), "b": _write_video(root / "b.mp4", _frames(10, seed=1))}
    (root / "bad.mp4").write_bytes(b"\x00" * 3000)
    paths["bad"] = str(root / "bad.mp4")
    single = {}
    for stem in ("a", "b"):
        out = root / f"single_{stem}"
        assert main(["track", paths[stem], "--out", str(out), *FLAGS]) == 0
        single[stem] = _arrays(out)
    paths["single"] = single
    return paths


def _arrays(folder):
    with np.load(folder / "tracks.npz") as z:
        return {k: z[k] for k in ARRAYS}


def _same_as_single(out, clips):
    for stem in ("a", "b"):
        got = _arrays(out / stem)
        for name in ARRAYS:
            np.testing.assert_array_equal(got[name], clips["single"][stem][name], err_msg=f"{stem}: {name}")


def _batch(clips, out, *extra):
    return main(["track", clips["a"], clips["bad"], clips["b"], "--out", str(out), *FLAGS, *extra])


def test_a_failed_input_is_a_row_the_others_go_on_exit_2(clips, tmp_path, capsys):
    out = tmp_path / "out"
    assert _batch(clips, out) == 2
    captured = capsys.readouterr()
    assert "input bad failed" in captured.err and "1 of 3 input(s) failed: bad" in captured.err
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["a", "b"]
    summary = json.loads((out / "summary.json").read_text())
    rows = {r["stem"]: r for r in summary["rows"]}
    assert [r["stem"] for r in summary["rows"]] == ["a", "bad", "b"]          # the order given
    assert rows["bad"]["status"] == "failed" and "cannot read video" in rows["bad"]["error"]
    for stem in ("a", "b"):
        assert rows[stem]["status"] == "ok" and rows[stem]["error"] is None
        assert rows[stem]["frames"] == 10 and rows[stem]["points"] > 0 and rows[stem]["wall_s"] > 0
        assert 0 < rows[stem]["visible_end"] <= rows[stem]["points"]
    assert summary["n_failed"] == 1 and summary["outputs"] == ["summary.json", "summary.md"]
    assert json.loads((out / MANIFEST_NAME).read_text())["outputs"] == ["summary.json", "summary.md"]
    md = (out / "summary.md").read_text()
    assert "| bad | failed |" in md and "| a | ok | 10 |" in md
    assert "| bad | failed |" in captured.out
    # each folder is a run of its own, reproducible one by one
    run_a = json.loads((out / "a" / "run.json").read_text())
    assert run_a["command"][:3] == ["amfst", "track", clips["a"]] and str(out / "a") in run_a["command"]
    _same_as_single(out, clips)


def test_workers_2_gives_the_tracks_of_one_by_one_runs(clips, tmp_path, capsys):
    out = tmp_path / "out"
    assert _batch(clips, out, "--workers", "2") == 2
    assert "2 process(es)" in capsys.readouterr().out
    _same_as_single(out, clips)


def test_dask_local_cluster_gives_the_tracks_of_one_by_one_runs(clips, tmp_path, capsys):
    distributed = pytest.importorskip("distributed", reason="--dask needs dask[distributed] (the dask extra)")
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        code = _batch(clips, out, "--dask", cluster.scheduler_address)
    assert code == 2
    assert f"dask {cluster.scheduler_address}" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert [r["status"] for r in summary["rows"]] == ["ok", "failed", "ok"]
    _same_as_single(out, clips)


def test_all_inputs_ok_exit_0(clips, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["track", clips["a"], clips["b"], "--out", str(out), *FLAGS]) == 0
    assert json.loads((out / "summary.json").read_text())["n_failed"] == 0


@pytest.mark.parametrize("case, match", [
    ("same_stem", "the same name without suffix"),
    ("right", "--right VIDEO is the right view of one INPUT"),
    ("workers_and_dask", "not both"),
    ("one_input_dask", "--dask spreads several inputs"),
    ("bad_tracker", "--tracker"),
])
def test_bad_usage_is_refused_before_anything_runs(clips, tmp_path, capsys, case, match):
    other = tmp_path / "elsewhere"
    other.mkdir()
    twin = _write_video(other / "a.mp4", _frames(3))
    out = tmp_path / "out"
    argv = {"same_stem": [clips["a"], twin],
            "right": [clips["a"], clips["b"], "--right", clips["b"]],
            "workers_and_dask": [clips["a"], clips["b"], "--workers", "2", "--dask", "tcp://127.0.0.1:1"],
            "one_input_dask": [clips["a"], "--dask", "tcp://127.0.0.1:1"],
            "bad_tracker": [clips["a"], clips["b"], "--tracker", "nosuch"]}[case]
    assert main(["track", *argv, "--out", str(out), *FLAGS]) == 2
    err = capsys.readouterr().err
    assert match in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
