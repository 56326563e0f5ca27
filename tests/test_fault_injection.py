"""Fault injection on ``amfst track`` in subprocesses: signals at random moments, a full disk, an output folder
that disappears mid-run. In every case: exit code != 0, one line on stderr, no partial file under a final name,
no staged leftovers, earlier results intact."""
from __future__ import annotations

import errno
import random
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from run_folders import earlier_run, visible
from test_cli_track import _frames, _write_video

EARLIER = "earlier result\n"
FINAL_NAMES = {"annotated.mp4", "tracks.npz", "tracks.csv", "run.json"}


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    return _write_video(tmp_path_factory.mktemp("fi") / "clip.mp4", _frames(n=60, h=192, w=256))


def _command(clip, out):
    return [sys.executable, "-m", "amfst_cv", "track", clip, "--tracker", "mfst", "--frames", "7", "--grid", "8",
            "--out", str(out)]


def _prepare(out: Path) -> None:
    earlier_run(out, {"tracks.csv": EARLIER})


def _check_outcome(out: Path, rc: int, err: str) -> None:
    names = visible(out)
    assert not any(".staged-" in n for n in names), names
    if rc == 0:  # finished before the fault: a complete new result
        assert FINAL_NAMES <= names and (out / "tracks.csv").read_text() != EARLIER
        return
    assert len(err.strip().splitlines()) == 1, err
    if out.exists():
        assert names == {"tracks.csv"} and (out / "tracks.csv").read_text() == EARLIER, names


def test_signals_at_random_moments(clip, tmp_path):
    rng = random.Random(11)
    codes = {"SIGTERM": 128 + signal.SIGTERM, "SIGHUP": 128 + signal.SIGHUP, "SIGINT": 130}
    outcomes = []
    for run in range(9):
        name = ("SIGTERM", "SIGINT", "SIGHUP")[run % 3]
        out = tmp_path / f"out{run}"
        _prepare(out)
        proc = subprocess.Popen(_command(clip, out), stderr=subprocess.PIPE, text=True)
        time.sleep(rng.uniform(0.2, 2.5))  # before, during or after the tracking loop
        proc.send_signal(getattr(signal, name))
        _, err = proc.communicate(timeout=120)
        assert proc.returncode in (0, codes[name]), (name, proc.returncode, err)
        _check_outcome(out, proc.returncode, err)
        outcomes.append(proc.returncode)
    assert any(rc != 0 for rc in outcomes)  # the faults did hit running commands


def test_full_disk(clip, tmp_path):
    out = tmp_path / "out"
    _prepare(out)

    def small_files():  # files beyond 64 KiB cannot be written: the disk is "full"
        resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, 64 * 1024))

    proc = subprocess.run(_command(clip, out), stderr=subprocess.PIPE, text=True, preexec_fn=small_files,
                          timeout=120)
    assert proc.returncode != 0
    assert "File too large" in proc.stderr
    _check_outcome(out, proc.returncode, proc.stderr)


def _remove_under_a_writer(folder: Path) -> None:
    """Remove ``folder`` while the run may still be creating files in it: ``rmtree`` lists the folder, deletes
    what it listed and then fails with ENOTEMPTY if the run staged a new file meanwhile; so it is repeated until
    the folder is gone (a race the cleanup job would also meet)."""
    for _ in range(100):
        try:
            shutil.rmtree(folder)
        except FileNotFoundError:  # the run's own cleanup removed the last entry first
            pass
        except OSError as error:
            if error.errno != errno.ENOTEMPTY:
                raise
        if not folder.exists():
            return
    raise AssertionError(f"{folder} could not be removed under the running command")


def test_output_folder_removed_mid_run(clip, tmp_path):
    out = tmp_path / "out"
    _prepare(out)
    proc = subprocess.Popen(_command(clip, out), stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not any(".staged-" in p.name for p in out.iterdir()):
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    _remove_under_a_writer(out)  # the folder goes away under the run (an unmounted share, a cleanup job)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode != 0
    assert len(err.strip().splitlines()) == 1, err
    assert not out.exists() or not (FINAL_NAMES & {p.name for p in out.iterdir()})
