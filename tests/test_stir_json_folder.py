"""``amfst eval --stir-json DIR`` and ``amfst bench --json FILE`` under SPEC 5's output-folder rules.

DIR (what STIR's official scorer reads) is a run folder of its own: its manifest lists the scorer
files, a new run replaces the earlier run's and no more, the user's files stay, DATA inside it and a
folder another run holds are refused, and a failed run leaves DIR (and OUT) as they were.
"""
from __future__ import annotations

import hashlib
import json
import os

import pytest

from amfst_cv.cli import main
from amfst_cv.io.run_folder import LOCK_NAME, MANIFEST_NAME, RunFolder, read_outputs

from run_folders import earlier_run
from test_stir_loader import write_tiny_stir_clip

SCORER_2D = ["gt_positions_end.json", "gt_positions_start.json"]


def _scorer_names(*trackers: str) -> list[str]:
    return sorted(SCORER_2D + [f"{p}_{t}.json" for t in trackers for p in ("positions", "latency")])


def _state(folder) -> dict[str, str] | None:
    """Every file in the folder (manifest included), by name, with a digest; None when there is no folder."""
    if not folder.exists():
        return None
    return {p.name: hashlib.sha1(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def data(tmp_path):
    root = tmp_path / "data"
    write_tiny_stir_clip(root, "01", "seq00", n_frames=17, velocity_xy=(0.25, 0.0), dense=False, occluder=False)
    write_tiny_stir_clip(root, "02", "seq00", n_frames=17, velocity_xy=(0.0, 0.25), dense=False, occluder=False,
                         seed=3)
    return root


def _eval(data, sj, out, trackers="chain,amfst4", *extra, dense=False):
    return main(["-q", "eval", str(data), "--trackers", trackers, "--no-report", *extra,
                 *([] if dense else ["--no-dense-truth"]), "--stir-json", str(sj), "--out", str(out)])


def test_a_second_run_with_fewer_trackers_leaves_its_own_scorer_files_and_the_users(data, tmp_path, capsys):
    sj, out = tmp_path / "sj", tmp_path / "out"
    assert _eval(data, sj, out) == 0
    assert sorted(read_outputs(sj)) == _scorer_names("amfst4", "chain")
    assert sorted(os.listdir(sj)) == sorted([MANIFEST_NAME, *_scorer_names("amfst4", "chain")])  # no lock, no staging
    (sj / "notes.txt").write_text("my notes on the scorer run\n")
    first_out = set(read_outputs(out))
    capsys.readouterr()
    assert _eval(data, sj, out, "chain") == 0
    printed = capsys.readouterr().out
    assert f"STIR scorer files in {sj}: " in printed
    assert sorted(os.listdir(sj)) == sorted([MANIFEST_NAME, "notes.txt", *_scorer_names("chain")])
    assert sorted(read_outputs(sj)) == _scorer_names("chain")
    assert (sj / "notes.txt").read_text() == "my notes on the scorer run\n"
    manifest = json.loads((sj / MANIFEST_NAME).read_text())
    assert manifest["command"] == "eval --stir-json"
    keys = {str(data / "01" / "left" / "seq00"), str(data / "02" / "left" / "seq00")}
    assert set(json.loads((sj / "positions_chain.json").read_text())) == keys
    assert set(read_outputs(out)) == first_out  # OUT is its own run folder, unaffected by DIR's
    assert not (out / "sj").exists() and not any(n.startswith("positions") for n in os.listdir(out))


def test_a_failed_evaluation_leaves_the_scorer_folder_as_it_was(data, tmp_path, capsys):
    sj, out = tmp_path / "sj", tmp_path / "out"
    assert _eval(data, sj, out) == 0
    (sj / "notes.txt").write_text("mine\n")
    before_sj, before_out = _state(sj), _state(out)
    # refused before any work
    assert _eval(data, sj, out, "chain,bogus") == 2
    assert _state(sj) == before_sj and _state(out) == before_out
    # every clip fails (other settings, so no earlier record is reused): nothing is committed anywhere
    for clip in ("01", "02"):
        (data / clip / "left" / "seq00" / "segmentation" / "icgstartseg.png").unlink()
    capsys.readouterr()
    assert _eval(data, sj, out, "chain", "--tau-px", "2.5") == 2
    assert "every one of the 2 job(s) failed" in capsys.readouterr().err
    assert _state(sj) == before_sj and _state(out) == before_out
    # a new scorer folder of a failed run is not left behind
    fresh = tmp_path / "new" / "sj"
    assert _eval(data, fresh, tmp_path / "out2", "chain", "--tau-px", "2.5") == 2
    assert not (tmp_path / "new").exists() and not (tmp_path / "out2").exists()


def test_a_users_file_in_the_scorer_folder_refuses_the_run_before_either_folder_changes(tmp_path, capsys):
    """A 3D file name is only known once the run found depth truth: the check before OUT's commit catches it."""
    from amfst_cv.synth import SynthConfig
    from amfst_cv.synth.writer import write_stir_layout

    data = tmp_path / "data"
    write_stir_layout(data, [SynthConfig.small(n_frames=12, seed=4)])
    sj, out = tmp_path / "sj", tmp_path / "out"
    sj.mkdir()
    (sj / "positions_amfst4.json").write_text("{}")  # known up front: refused before any work
    assert _eval(data, sj, out, "amfst4", dense=True) == 2
    err = capsys.readouterr().err
    assert "positions_amfst4.json, which no amfst run recorded" in err and "choose another --stir-json" in err
    assert not out.exists() and sorted(os.listdir(sj)) == ["positions_amfst4.json"]
    (sj / "positions_amfst4.json").unlink()
    (sj / "positions3d_amfst4.json").write_text("{}")  # known only after the work
    assert _eval(data, sj, out, "amfst4", dense=True) == 2
    assert "positions3d_amfst4.json, which no amfst run recorded" in capsys.readouterr().err
    assert not out.exists() and sorted(os.listdir(sj)) == ["positions3d_amfst4.json"]
    (sj / "positions3d_amfst4.json").unlink()
    assert _eval(data, sj, out, "amfst4", dense=True) == 0
    assert "positions3d_amfst4.json" in read_outputs(sj) and "gt_3d_positions_end.json" in read_outputs(sj)


@pytest.mark.parametrize("where", ["same", "inside_out", "holds_out"])
def test_the_scorer_folder_apart_from_out(data, tmp_path, capsys, where):
    out, sj = {"same": (tmp_path / "o", tmp_path / "o"), "inside_out": (tmp_path / "o", tmp_path / "o" / "sj"),
               "holds_out": (tmp_path / "o" / "out", tmp_path / "o")}[where]
    assert _eval(data, sj, out) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the --out folder" in err[0] and "give two separate folders" in err[0], err
    assert not (tmp_path / "o").exists()


def test_data_inside_the_scorer_folder_and_a_held_scorer_folder_are_refused(data, tmp_path, capsys):
    assert _eval(data, data.parent, tmp_path.parent / f"{tmp_path.name}_out") == 2  # DATA lies inside DIR
    assert "lies inside the output folder" in capsys.readouterr().err
    assert not (tmp_path.parent / f"{tmp_path.name}_out").exists()
    sj, out = tmp_path / "sj", tmp_path / "out"
    sj.mkdir()
    with RunFolder(sj, command="eval --stir-json"):
        assert _eval(data, sj, out) == 2
        err = capsys.readouterr().err
        assert f"in use by another amfst run (pid {os.getpid()})" in err and "another --stir-json" in err
    assert os.listdir(sj) == [] and not out.exists()


def test_bench_json_is_refused_in_a_held_folder_and_over_a_runs_output(tmp_path, capsys):
    argv = ["bench", "--sizes", "96x64", "--points", "8", "--frames", "12", "--skip", "2", "--no-memory",
            "--trackers", "chain"]
    held = tmp_path / "held"
    held.mkdir()
    with RunFolder(held, command="track"):
        assert main(argv + ["--json", str(held / "b.json")]) == 2
        assert f"in use by another amfst run (pid {os.getpid()})" in capsys.readouterr().err
    assert sorted(os.listdir(held)) == []
    earlier = tmp_path / "run"
    earlier_run(earlier, {"run.json": "{}"})
    (earlier / "clips").mkdir()
    (earlier / MANIFEST_NAME).write_text(json.dumps({"command": "eval", "outputs": ["run.json", "clips"]}))
    for target in (earlier / "run.json", earlier / "clips" / "b.json", earlier / LOCK_NAME):
        assert main(argv + ["--json", str(target)]) == 2, target
        assert "choose another file" in capsys.readouterr().err
    assert (earlier / "run.json").read_text() == "{}" and os.listdir(earlier / "clips") == []
    # a file of its own beside the run's outputs is fine (the run never touches it)
    assert main(argv + ["--json", str(earlier / "bench.json")]) == 0
    assert json.loads((earlier / "bench.json").read_text())["rows"]
