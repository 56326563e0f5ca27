"""SPEC 5's output-folder rules (issue 25): one run per folder, its manifest, inputs outside, a lock, no trace
of a failed run; and the property over every command: after any run (completed, failed, killed at a random
moment, or started while another holds the folder) the folder holds the earlier complete set or the new one,
and the user's files are untouched."""
from __future__ import annotations

import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from amfst_cv.cli import main
from amfst_cv.errors import InputError
from amfst_cv.io import run_folder
from amfst_cv.io.run_folder import JOURNAL_NAME, LOCK_NAME, RunFolder, read_outputs, recover

from run_folders import earlier_run, visible
from test_cli_track import _frames, _write_video
from test_tapvid_input import _pickle

DEAD_PID = 2 ** 22 + 12345  # above the default pid_max: no such process


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("rf_inputs")
    points = np.random.default_rng(1).uniform(0.2, 0.8, (3, 6, 2)).astype(np.float32)
    return {"clip": _write_video(d / "clip.mp4", _frames()),
            "wide": _write_video(d / "wide.mp4", _frames(h=120, w=224)),
            "pkl": str(_pickle(d / "clip.pkl", points)), "dir": d}


def _commands(inputs) -> dict[str, list[str]]:
    """Every command that writes a folder, on small inputs; ``OUT`` stands for the output folder."""
    stereo = ["--right", inputs["wide"], "--focal-px", "100", "--baseline-mm", "5"]
    return {
        "track": ["track", inputs["clip"], "--grid", "16", "--out", "OUT"],
        "roundtrip": ["roundtrip", inputs["clip"], "--grid", "24", "--max-frames", "4", "--out", "OUT"],
        "segment": ["segment", inputs["clip"], "--segmenter", "classical", "--out", "OUT"],
        "synth": ["synth", "OUT", "--preset", "small", "--frames", "4", "--points", "8"],
        "depth": ["depth", inputs["wide"], *stereo, "--out", "OUT"],
        "prompts": ["prompts", inputs["wide"], *stereo, "--out", "OUT"],
        "eval": ["eval", inputs["pkl"], "--trackers", "chain", "--query-mode", "first", "--out", "OUT"],
    }


def _argv(template, out) -> list[str]:
    return ["-q", *(str(out) if a == "OUT" else a for a in template)]


# ---------------------------------------------------------------------------------------------------------
# the rules, one by one
# ---------------------------------------------------------------------------------------------------------

def test_a_new_run_removes_only_what_the_earlier_run_wrote(inputs, tmp_path):
    out = tmp_path / "out"
    assert main(["-q", "track", inputs["clip"], "--grid", "16", "--out", str(out)]) == 0
    first = set(read_outputs(out))
    assert {"report.html", "run.json"} <= first and any(n.startswith("decision_") for n in first)
    assert json.loads((out / "run.json").read_text())["outputs"] == sorted(first)  # run.json lists them
    (out / "notes.txt").write_text("mine")
    (out / "results").mkdir()
    (out / "results" / "a.csv").write_text("mine too")
    # issue 25, item 4: --no-report after a report run leaves no report.html or PNG of the earlier run
    assert main(["-q", "track", inputs["clip"], "--grid", "16", "--no-report", "--out", str(out)]) == 0
    assert visible(out) == {"annotated.mp4", "run.json", "tracks.csv", "tracks.npz", "notes.txt", "results"}
    assert (out / "notes.txt").read_text() == "mine" and (out / "results" / "a.csv").read_text() == "mine too"
    # issue 25, item 3: another command's run into the folder replaces this one whole
    assert main(["-q", "roundtrip", inputs["clip"], "--grid", "24", "--max-frames", "4", "--no-report",
                 "--out", str(out)]) == 0
    assert visible(out) == {"roundtrip.json", "roundtrip.png", "notes.txt", "results"}


def test_an_input_inside_the_output_folder_is_refused(inputs, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["-q", "track", inputs["clip"], "--grid", "16", "--out", str(out)]) == 0
    before = _snapshot(out)
    # issue 25, item 1: the earlier annotated video as the new input, the same folder as --out
    assert main(["-q", "track", str(out / "annotated.mp4"), "--out", str(out)]) == 2
    assert "lies inside the output folder" in capsys.readouterr().err
    assert main(["-q", "segment", str(out / "annotated.mp4"), "--segmenter", "classical", "--out", str(out)]) == 2
    assert "lies inside the output folder" in capsys.readouterr().err
    assert _snapshot(out) == before
    # issue 25, item 12: an image folder as its own --out
    frames = tmp_path / "frames"
    frames.mkdir()
    import cv2 as cv

    for i, frame in enumerate(_frames()):
        cv.imwrite(str(frames / f"{i:04d}.png"), frame)
    assert main(["-q", "track", str(frames), "--grid", "16", "--out", str(frames)]) == 2
    assert "is the output folder" in capsys.readouterr().err
    assert sorted(os.listdir(frames)) == [f"{i:04d}.png" for i in range(len(_frames()))]


def test_a_folder_held_by_a_live_run_is_refused_and_a_dead_runs_lock_is_taken_over(inputs, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    argv = ["-q", "track", inputs["clip"], "--grid", "16", "--out", str(out)]
    with RunFolder(out, command="track"):
        assert (out / LOCK_NAME).read_text().strip() == str(os.getpid())
        assert main(argv) == 2
        assert f"in use by another amfst run (pid {os.getpid()})" in capsys.readouterr().err
        assert not any(n.endswith(".npz") for n in os.listdir(out))
    # a lock file left by a killed run (its pid gone, no process holding it) is no obstacle
    (out / LOCK_NAME).write_text(f"{DEAD_PID}\n")
    (out / f".run.staged-{DEAD_PID}-abc").mkdir()
    assert main(argv) == 0
    assert not (out / LOCK_NAME).exists() and not any(".staged-" in n for n in os.listdir(out))


def test_a_failed_run_leaves_no_new_folder(inputs, tmp_path, monkeypatch, capsys):
    new = tmp_path / "a" / "b"
    with pytest.raises(KeyError):
        with RunFolder(new, command="x") as run:
            run.path("f.txt").write_text("half")
            raise KeyError("crash before commit")
    assert not (tmp_path / "a").exists()
    # issue 25, item 9: bad --trackers are refused before any folder is made
    for trackers in ("chain,bogus", "", "chain,chain"):
        assert main(["-q", "eval", inputs["pkl"], "--trackers", trackers, "--out", str(new)]) == 2
        assert not (tmp_path / "a").exists(), trackers
    # a run that fails after its folder was made (an unreachable scheduler, say) removes it again
    monkeypatch.setattr("amfst_cv.evaluation.tapvid_eval.evaluate_tapvid",
                        lambda *a, **k: (_ for _ in ()).throw(InputError("cannot connect")))
    assert main(["-q", "eval", inputs["pkl"], "--trackers", "chain", "--out", str(new)]) == 2
    assert not (tmp_path / "a").exists()


def test_an_evaluation_where_every_clip_failed_writes_nothing(tmp_path, capsys):
    from test_stir_loader import write_tiny_stir_clip

    data = tmp_path / "data"
    write_tiny_stir_clip(data, "01", "seq00", n_frames=17, velocity_xy=(0.25, 0.0), dense=False, occluder=False)
    out = tmp_path / "out"
    argv = ["-q", "eval", str(data), "--trackers", "chain", "--out", str(out)]
    assert main(argv) == 0
    before = _snapshot(out)
    assert {"results.json", "table.md", "report.html", "clips"} <= set(read_outputs(out))
    # issue 25, item 10: now every clip fails
    (data / "01" / "left" / "seq00" / "segmentation" / "icgstartseg.png").unlink()
    capsys.readouterr()
    assert main(argv + ["--tau-px", "2.5"]) == 2  # other settings: the earlier record is not reused
    err = capsys.readouterr().err
    assert "every one of the 1 job(s) failed" in err
    assert err.count("icgstartseg") == 1, err               # the failure is said once
    assert _snapshot(out) == before                        # the earlier complete set, untouched


def test_a_commit_killed_midway_is_finished_by_the_next_opener(tmp_path, monkeypatch):
    out = tmp_path / "out"
    earlier_run(out, {"old.txt": "old", "both.txt": "old both"})
    (out / "notes.txt").write_text("mine")
    real_replace = os.replace
    calls = []

    def dies_after_two(src, dst):
        calls.append(dst)
        if len(calls) == 3:  # after the journal and one rename: as a SIGKILL would stop it
            raise SystemExit("killed")
        real_replace(src, dst)

    monkeypatch.setattr(run_folder.os, "replace", dies_after_two)
    with pytest.raises(SystemExit):
        run = RunFolder(out, command="t")
        run.__enter__()
        run.path("both.txt").write_text("new both")
        run.path("new.txt").write_text("new")
        run.commit()
    monkeypatch.setattr(run_folder.os, "replace", real_replace)
    run._lock.release()  # the process is gone: so is its flock
    assert (out / JOURNAL_NAME).exists()
    assert recover(out) is True
    assert visible(out) == {"both.txt", "new.txt", "notes.txt"}
    assert (out / "both.txt").read_text() == "new both" and read_outputs(out) == ["both.txt", "new.txt"]
    assert not any(".staged-" in n for n in os.listdir(out)) and not (out / JOURNAL_NAME).exists()


def test_a_user_file_under_an_output_name_is_never_replaced(inputs, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "tracks.csv").write_text("my own tracks")
    assert main(["-q", "track", inputs["clip"], "--grid", "16", "--out", str(out)]) == 2
    assert "holds tracks.csv, which no amfst run recorded writing there" in capsys.readouterr().err
    assert sorted(os.listdir(out)) == ["tracks.csv"] and (out / "tracks.csv").read_text() == "my own tracks"


# ---------------------------------------------------------------------------------------------------------
# the property, over every command
# ---------------------------------------------------------------------------------------------------------

def _snapshot(out: Path) -> dict[str, str]:
    """Every file under the folder's visible entries, by relative path, with a digest of its bytes."""
    files = {}
    for name in visible(out):
        top = out / name
        for path in [top] if top.is_file() else sorted(p for p in top.rglob("*") if p.is_file()):
            files[str(path.relative_to(out))] = hashlib.sha1(path.read_bytes()).hexdigest()
    return files


def _user_part(snap: dict[str, str]) -> dict[str, str]:
    return {k: v for k, v in snap.items() if k == "notes.txt" or k.startswith("mine")}


def _check(out: Path, earlier: dict[str, str], complete_names: set[str], what: str, *, clean: bool = True) -> str:
    """The folder holds the earlier complete set or a new complete one, the user's files as they were.

    A commit a kill interrupted is first finished, as the next run (or :func:`recover`) does; a killed run's
    hidden staging and lock file may stay until the next run (``clean=False``), nothing else.
    """
    if (out / JOURNAL_NAME).exists():
        assert recover(out) is True
    names = os.listdir(out)
    if clean:
        assert not any(".staged-" in n for n in names) and LOCK_NAME not in names, (what, names)
    assert JOURNAL_NAME not in names, (what, names)
    snap = _snapshot(out)
    assert _user_part(snap) == _user_part(earlier), what
    if snap == earlier:
        return "earlier"
    outputs = set(read_outputs(out))
    assert outputs == complete_names and visible(out) == outputs | {"notes.txt", "mine"}, (what, sorted(names))
    return "new"


def _holder(out: Path) -> int | None:
    try:
        text = (out / LOCK_NAME).read_text().strip()
    except FileNotFoundError:
        return None
    return int(text) if text.isdigit() else None


def _spawn(argv) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(Path(__file__).parents[1]),
                                                                      os.environ.get("PYTHONPATH")])))
    return subprocess.Popen([sys.executable, "-m", "amfst_cv", *argv], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, env=env)


def test_every_command_leaves_the_earlier_or_the_new_complete_set(inputs, tmp_path, monkeypatch, capsys):
    rng = random.Random(25)
    counts = {"runs": 0, "completed": 0, "failed": 0, "kills": 0, "concurrent starts": 0, "refused as busy": 0,
              "kept earlier": 0, "new set": 0, "commits finished by the next opener": 0}

    for name, template in _commands(inputs).items():
        out = tmp_path / name
        out.mkdir()
        (out / "notes.txt").write_text(f"notes about {name}")
        (out / "mine").mkdir()
        (out / "mine" / "keep.csv").write_text("x,y\n1,2\n")
        # 1. a completed run over the user's files
        assert main(_argv(template, out)) == 0, capsys.readouterr().err
        counts["runs"] += 1
        counts["completed"] += 1
        complete = set(read_outputs(out))
        earlier = _snapshot(out)
        assert complete and visible(out) == complete | {"notes.txt", "mine"}
        # 2. a run that fails at its commit (a runtime error after all the work)
        with monkeypatch.context() as m:
            m.setattr(RunFolder, "commit", lambda self: (_ for _ in ()).throw(RuntimeError("injected")))
            assert main(_argv(template, out)) == 1
        capsys.readouterr()
        counts["runs"] += 1
        counts["failed"] += 1
        assert _check(out, earlier, complete, f"{name} failed") == "earlier"
        # 3. killed (SIGKILL) at a random moment: before, during or after its work
        proc = _spawn(_argv(template, out))
        time.sleep(rng.uniform(0.05, 1.5))
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=60)
        counts["runs"] += 1
        counts["kills"] += proc.returncode == -signal.SIGKILL
        counts["completed"] += proc.returncode == 0
        counts["commits finished by the next opener"] += (out / JOURNAL_NAME).exists()
        outcome = _check(out, earlier, complete, f"{name} killed", clean=False)
        counts["kept earlier" if outcome == "earlier" else "new set"] += 1
        earlier = _snapshot(out)
        # 4. a run started while another holds the folder: the holder is stopped (SIGSTOP) as soon as it has
        #    taken the lock, so the two overlap whatever the command's speed, then let go on
        first = _spawn(_argv(template, out))
        deadline = time.monotonic() + 30
        while _holder(out) != first.pid and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)  # (a killed run's lock file may still be there: wait for this run's pid in it)
        first.send_signal(signal.SIGSTOP)
        # (a fast command may have let go of the folder in the few ms before the stop: then the two do not overlap)
        overlapping = _holder(out) == first.pid
        second = _spawn(_argv(template, out))
        second_rc = second.wait(timeout=60)
        first.send_signal(signal.SIGCONT)
        results = [(first.wait(timeout=120), first.stderr.read()), (second_rc, second.stderr.read())]
        counts["runs"] += 2
        counts["concurrent starts"] += overlapping
        if overlapping:
            assert second_rc == 2, (name, results)
        for rc, err in results:
            assert rc == 0 or (rc == 2 and "in use by another amfst run" in err), (name, rc, err)
            counts["completed"] += rc == 0
            counts["refused as busy"] += rc == 2
        assert results[0][0] == 0, (name, results)
        # (a command whose output bytes do not change from run to run reads as "earlier" here)
        assert _check(out, earlier, complete, f"{name} concurrent") in ("earlier", "new")
    print("\nrun-folder property:", ", ".join(f"{k} {v}" for k, v in counts.items()))
    assert counts["kills"] >= 3  # the random moments did kill runs midway
    assert counts["concurrent starts"] >= 5  # most of the seven overlapped
    assert counts["refused as busy"] == counts["concurrent starts"]
