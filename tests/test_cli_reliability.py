"""Hostile-input cases of issue 11 through ``main([...])``: each fails (or passes wrongly) without its fix."""
from __future__ import annotations

import json
import os

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.cli import main

from run_folders import earlier_run, visible
from test_cli_track import H, W, _frames, _write_calib, _write_video


@pytest.fixture()
def video(tmp_path):
    return _write_video(tmp_path / "clip.mp4", _frames())


def test_empty_input_path_is_refused_not_the_current_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cv.imwrite(str(tmp_path / "a.png"), np.zeros((40, 40, 3), np.uint8))  # the folder '' would have tracked
    out = tmp_path / "out"
    assert main(["track", "", "--out", str(out)]) == 2
    assert "path is empty" in capsys.readouterr().err
    assert not out.exists()


def test_empty_out_is_refused(tmp_path, video, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    before = sorted(os.listdir(tmp_path))
    assert main(["track", video, "--out", ""]) == 2
    assert "output folder is empty" in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == before


def test_calibration_for_another_image_size_is_refused(tmp_path, capsys):
    calib = tmp_path / "big.yaml"
    fs = cv.FileStorage(str(calib), cv.FILE_STORAGE_WRITE)
    k = np.array([[400.0, 0, 2 * W], [0, 400.0, 2 * H], [0, 0, 1]])  # made for 4x larger images
    for key, value in {"M1": k, "D1": np.zeros((1, 5)), "M2": k, "D2": np.zeros((1, 5)), "R": np.eye(3),
                       "T": np.array([[-5.0, 0.0, 0.0]])}.items():
        fs.write(key, value)
    fs.release()
    left = _write_video(tmp_path / "l.mp4", _frames())
    right = _write_video(tmp_path / "r.mp4", _frames(seed=0))
    out = tmp_path / "out"
    assert main(["track", left, "--right", right, "--calib", str(calib), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"does not fit the {W}x{H} views" in err and "made for about" in err
    assert not out.exists()
    # a calibration of the right size still works
    good = tmp_path / "good.yaml"
    _write_calib(good)
    assert main(["track", left, "--right", right, "--calib", str(good), "--grid", "16", "--out", str(out)]) == 0


def test_quiet_before_the_subcommand_and_summary_kept(tmp_path, video, capsys):
    out = tmp_path / "out"
    assert main(["-q", "track", video, "--grid", "16", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "tracked" in captured.out and "visible at the end" in captured.out  # the summary stays
    assert "\r" not in captured.err


def test_no_progress_bar_when_stderr_is_not_a_terminal(tmp_path, video, capsys):
    assert main(["track", video, "--grid", "16", "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert "amfst track" not in err and "\r" not in err  # capsys is no terminal


def test_run_json_command_reproduces_the_run_with_defaults(tmp_path, video):
    out = tmp_path / "out"
    assert main(["track", video, "--grid", "16", "--out", str(out)]) == 0
    command = json.loads((out / "run.json").read_text())["command"]
    for flag, value in (("--tracker", "amfst"), ("--frames", "4"), ("--flow", "lk"), ("--tau-px", "1.0"),
                        ("--segmenter", "none"), ("--start-frame", "0")):
        assert command[command.index(flag) + 1] == value, flag
    again = tmp_path / "again"
    argv = command[1:]
    argv[argv.index("--out") + 1] = str(again)
    assert main(argv) == 0
    a = np.load(out / "tracks.npz")
    b = np.load(again / "tracks.npz")
    np.testing.assert_array_equal(a["positions_xy"], b["positions_xy"])


def test_bench_checks_its_json_output_before_any_work(tmp_path, capsys, monkeypatch):
    """The output is checked first: no benchmark runs when its JSON could not be written."""
    import amfst_cv.bench as bench

    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    # root may write anywhere, so the unwritable folder is simulated where the check asks
    monkeypatch.setattr(os, "access", lambda p, mode: False if str(p) == str(ro) else real_access(p, mode))
    ran = []
    monkeypatch.setattr(bench, "run_bench", lambda *a, **k: ran.append(1))
    argv = ["bench", "--trackers", "chain", "--points", "16", "--sizes", "64x48", "--frames", "20"]
    assert main(argv + ["--json", str(ro / "b.json")]) == 2
    assert "not writable" in capsys.readouterr().err
    assert main(argv + ["--json", str(tmp_path / "missing" / "b.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert ran == []


def test_bench_writes_no_json_into_the_current_folder_unasked(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "--trackers", "chain", "--points", "16", "--sizes", "64x48", "--frames", "20",
                 "--no-memory"]) == 0
    assert os.listdir(tmp_path) == []


def _long_clip(tmp_path):
    return _write_video(tmp_path / "long.mp4", _frames(n=400, h=192, w=256))


def _default_signals():
    """The child starts as from a terminal, whatever this process ignores (pytest in a background job
    inherits an ignored SIGINT, and the command line keeps a signal its parent ignores)."""
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)


def _run_until_staging(out, *command, preexec_fn=_default_signals):
    """``amfst <command>`` as a child process writing into ``out``, returned once it is writing (a staged
    file has appeared there). The child starts with default signal dispositions unless ``preexec_fn``
    says otherwise."""
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-m", "amfst_cv", *command, "--out", str(out)], stderr=subprocess.PIPE,
                            text=True, preexec_fn=preexec_fn)
    deadline = time.monotonic() + 60
    while not any(".staged-" in p.name for p in out.iterdir()):
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline
        time.sleep(0.05)
    return proc


#: ``amfst track`` as the signal tests run it (MFST-7, grid 8)
_TRACK = ("track", "--tracker", "mfst", "--frames", "7", "--grid", "8")


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGHUP", "SIGINT"])
def test_signal_mid_run_leaves_no_staged_or_partial_file(tmp_path, signame):
    import signal
    import time

    video = _long_clip(tmp_path)
    out = tmp_path / "out"
    earlier_run(out, {"tracks.csv": "earlier result\n"})
    proc = _run_until_staging(out, *_TRACK, video)
    time.sleep(0.3)
    proc.send_signal(getattr(signal, signame))
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == (130 if signame == "SIGINT" else 128 + getattr(signal, signame)), err
    assert len(err.strip().splitlines()) == 1, err
    assert visible(out) == {"tracks.csv"}
    assert (out / "tracks.csv").read_text() == "earlier result\n"


def test_leftovers_of_a_killed_run_are_removed_by_the_next(tmp_path, video):
    out = tmp_path / "out"
    out.mkdir()
    dead = 2 ** 22 + 12345  # above the default pid_max: no such process
    (out / f".annotated.mp4.staged-{dead}-abc.mp4").write_bytes(b"x" * 100)
    (out / f".masks.staged-{dead}-xyz").mkdir()
    assert main(["track", video, "--grid", "16", "--out", str(out)]) == 0
    assert not any(".staged-" in p.name for p in out.iterdir())


def test_synth_replaces_an_earlier_synth_and_keeps_the_users_files(tmp_path, capsys):
    out = tmp_path / "d"
    small = ["--preset", "small", "--frames", "4", "--points", "8", "-q"]
    assert main(["synth", str(out), "--stir-layout", "--clips", "3", *small]) == 0
    assert len(list((out / "synth" / "left").iterdir())) == 3
    (out / "notes.txt").write_text("mine")              # issue 25, item 2: what the user adds stays
    (out / "results").mkdir()
    (out / "results" / "tracks.csv").write_text("mine too")
    assert main(["synth", str(out), "--stereo", *small]) == 0
    assert visible(out) == {".amfst-synth.json", "gt.npz", "right.mp4", "video.mp4", "notes.txt", "results"}
    assert (out / "notes.txt").read_text() == "mine" and (out / "results" / "tracks.csv").read_text() == "mine too"
    assert main(["synth", str(out), *small]) == 0
    assert not (out / "right.mp4").exists()  # no stale right view of the stereo run
    assert not any(".staged-" in p.name for p in tmp_path.rglob("*"))
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "video.mp4").write_text("my own video")  # a name synth writes, not written by amfst
    assert main(["synth", str(foreign), *small]) == 2
    assert "holds video.mp4, which no amfst run recorded writing there" in capsys.readouterr().err
    assert sorted(p.name for p in foreign.iterdir()) == ["video.mp4"]
    assert (foreign / "video.mp4").read_text() == "my own video"


def test_disparity_option_without_depth_is_refused(tmp_path, video, capsys):
    out = tmp_path / "out"
    assert main(["track", video, "--disparity", "onnx", "--out", str(out)]) == 2
    assert "--disparity onnx computes depth" in capsys.readouterr().err
    assert main(["track", video, "--segmenter", "classical", "--disparity", "onnx", "--out", str(out)]) == 2
    assert "needs stereo input with --calib" in capsys.readouterr().err
    assert not out.exists()


def test_a_bad_value_in_the_config_file_is_refused_even_where_a_flag_overrides_it(tmp_path, video, capsys):
    """``[tracker]`` for ``[tracker_config]`` gives ``tracker`` a table: the --tracker flag must not hide it."""
    config = tmp_path / "run.toml"
    config.write_text("[tracker]\ndrift_gate_px = 0.0\n")
    out = tmp_path / "out"
    argv = ["track", video, "--config", str(config), "--tracker", "amfst", "--frames", "4", "--out", str(out)]
    assert main(argv) == 2
    assert "bad value for 'tracker': expected a string" in capsys.readouterr().err
    assert not out.exists()


def test_unreadable_media_gives_one_line_without_native_noise(tmp_path):
    """In a fresh process (libav reads its log level once, when the FFmpeg backend starts)."""
    import subprocess
    import sys

    bad = tmp_path / "garbage.mp4"
    bad.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "0000.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 200)
    for target, start in ((bad, "amfst track: error: cannot read video"),
                          (folder, "amfst track: error: cannot read image")):
        proc = subprocess.run([sys.executable, "-m", "amfst_cv", "track", str(target), "--out", str(tmp_path / "o")],
                              stderr=subprocess.PIPE, text=True, timeout=120)
        assert proc.returncode == 2
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(start), proc.stderr  # no "moov atom" / grfmt_png lines


def test_messages_name_flags_not_config_fields(tmp_path, video, capsys):
    out = tmp_path / "out"
    encoder = tmp_path / "encoder.onnx"
    encoder.write_bytes(b"not read: the missing partner is reported first")
    # one model of the pair given: the other must come too (the bundled pair is used only as a pair)
    assert main(["track", video, "--flow", "onnx-sparse", "--encoder-model", str(encoder), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--points-model" in err and "points_path" not in err
    assert main(["track", video, "--tracker", "foo", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("unknown tracker") == 1 and "--tracker" in err


def test_truncated_video_reports_the_frames_it_tracked(tmp_path):
    from amfst_cv.io.video import AtomicVideoWriter

    full = tmp_path / "full.mp4"
    with AtomicVideoWriter(full, fps=10.0, size_wh=(W, H)) as writer:  # H.264, fast start: header first
        for frame in _frames(n=40):
            writer.write(frame)
    data = full.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "out"
    assert main(["track", str(cut), "--grid", "16", "--out", str(out)]) == 0
    frames = json.loads((out / "run.json").read_text())["input"]["frames"]
    n = np.load(out / "tracks.npz")["positions_xy"].shape[0]
    assert n < 40
    assert frames["n_frames"] == n and frames["end_frame"] == n and frames["n_frames_container"] == 40


def test_a_run_that_cannot_fit_stops_before_it_starts(tmp_path, video, capsys, monkeypatch):
    import amfst_cv.cli.track_cmd as track_cmd

    monkeypatch.setattr(track_cmd, "available_memory_bytes", lambda: 64 * 2**10)  # a machine with 64 KiB free
    out = tmp_path / "out"
    assert main(["track", video, "--grid", "4", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "points need about" in err and "GiB available" in err
    assert not out.exists()
    monkeypatch.setattr(track_cmd, "available_memory_bytes", lambda: 2**34)
    assert main(["track", video, "--grid", "4", "--out", str(out)]) == 0


def test_memory_check_ignores_the_video_length_the_tracks_are_streamed(monkeypatch):
    """An hour at 25 fps of 100 000 points fits 4 GiB: amfst track holds no frame's tracks (issue 10)."""
    import amfst_cv.cli.track_cmd as track_cmd
    from amfst_cv.errors import InputError
    from amfst_cv.tracking import make_tracker
    from amfst_cv.tracking.memory import estimate_run_bytes

    a = estimate_run_bytes(1000, 100, 4)
    assert estimate_run_bytes(2000, 100, 4) == 2 * a                 # linear in points
    assert estimate_run_bytes(100_000, 90_000, 4) > 100 * 2**30      # what holding every frame would need
    monkeypatch.setattr(track_cmd, "available_memory_bytes", lambda: 4 * 2**30)
    frame = np.zeros((512, 640, 3), np.uint8)
    track_cmd._check_memory(100_000, make_tracker("amfst", k=4), frame)   # no error
    with pytest.raises(InputError, match="10000000 points need about"):
        track_cmd._check_memory(10_000_000, make_tracker("amfst", k=4), frame)
    assert make_tracker("chain").frames_held_bound() < make_tracker("amfst", k=4).frames_held_bound() \
        < make_tracker("mfst", k=7).frames_held_bound()


def test_points_view_input_or_rectified_and_both_stored(tmp_path, capsys):
    frames = _frames()
    sbs = _write_video(tmp_path / "sbs.mp4", [np.concatenate([f, f], axis=1) for f in frames])
    calib = tmp_path / "c.yaml"
    # a calibration with distortion and a small rotation, so that the two views differ
    fs = cv.FileStorage(str(calib), cv.FILE_STORAGE_WRITE)
    k = np.array([[100.0, 0, W / 2 + 2], [0, 100.0, H / 2 - 1], [0, 0, 1]])
    rot, _ = cv.Rodrigues(np.array([0.0, 0.02, 0.01]))
    for key, value in {"M1": k, "D1": np.array([[-0.05, 0.01, 0, 0, 0]]), "M2": k, "D2": np.zeros((1, 5)),
                       "R": rot, "T": np.array([[-5.0, 0.0, 0.0]])}.items():
        fs.write(key, value)
    fs.release()
    pts = tmp_path / "p.csv"
    given = np.array([[30.0, 30.0], [60.0, 40.0], [45.0, 55.0]], np.float32)
    pts.write_text("x,y\n" + "\n".join(f"{x},{y}" for x, y in given) + "\n")
    base = ["track", sbs, "--sbs", "--calib", str(calib), "--points", str(pts)]
    assert main(base + ["--out", str(tmp_path / "a")]) == 0
    a = np.load(tmp_path / "a" / "tracks.npz")
    np.testing.assert_allclose(a["query_xy_input"], given, atol=0.05)   # the input view, as given
    assert np.abs(a["query_xy"] - given).max() > 0.5                     # tracked in the rectified view
    assert main(base + ["--points-view", "rectified", "--out", str(tmp_path / "b")]) == 0
    b = np.load(tmp_path / "b" / "tracks.npz")
    np.testing.assert_allclose(b["query_xy"], given, atol=1e-5)
    assert np.abs(b["query_xy_input"] - given).max() > 0.5
    assert main(["track", sbs, "--sbs", "--points", str(pts), "--points-view", "rectified",
                 "--out", str(tmp_path / "c")]) == 2
    assert "--points-view rectified needs" in capsys.readouterr().err


def test_depth_png_has_a_colour_scale():
    from amfst_cv.stereo import colorize_depth, with_depth_colour_bar
    from amfst_cv.stereo.depth import COLOUR_BAR_WIDTH_PX

    depth = np.tile(np.linspace(40.0, 150.0, 120, dtype=np.float32)[:, None], (1, 160))
    image, (lo, hi) = colorize_depth(depth)
    out = with_depth_colour_bar(image, (lo, hi))
    assert out.shape == (120, 160 + COLOUR_BAR_WIDTH_PX, 3)
    bar = out[:, 160:]
    # the strip runs from the near colour at the top to the far colour at the bottom, as in the image
    np.testing.assert_allclose(bar[8, 12].astype(int), image[0, 0].astype(int), atol=40)
    np.testing.assert_allclose(bar[-9, 12].astype(int), image[-1, 0].astype(int), atol=40)
    assert (bar[:, 30:] < 128).any()  # labels are drawn


def test_segment_terminated_leaves_no_staged_masks(tmp_path):
    import signal
    import time

    video = _long_clip(tmp_path)
    out = tmp_path / "seg"
    out.mkdir()
    proc = _run_until_staging(out, "segment", video, "--segmenter", "classical")
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert list(out.iterdir()) == []


def test_stereo_tracks_carry_3d_positions(tmp_path):
    """tracks.npz positions_xyz_mm and tracks.csv X_mm,Y_mm,Z_mm from sparse stereo matching, against the truth."""
    from amfst_cv.io.tracks import Tracks
    from amfst_cv.synth import SynthConfig, SyntheticClip
    from amfst_cv.synth.writer import write_stir_layout

    cfg = SynthConfig.small(n_frames=12, n_points=32, n_passes=0, seed=3)
    write_stir_layout(tmp_path / "d", [cfg])
    seq = tmp_path / "d" / "synth" / "left" / "seq00"
    left = next((seq / "frames").glob("*.mp4"))
    right = next((tmp_path / "d" / "synth" / "right" / "seq00" / "frames").glob("*.mp4"))
    clip = SyntheticClip(cfg)
    pts = tmp_path / "q.csv"
    pts.write_text("x,y\n" + "\n".join(f"{x},{y}" for x, y in clip.query_xy) + "\n")
    out = tmp_path / "out"
    assert main(["track", str(left), "--right", str(right), "--calib", str(tmp_path / "d" / "synth" / "calib.json"),
                 "--points", str(pts), "--out", str(out)]) == 0
    tracks = Tracks.load_npz(out / "tracks.npz")
    xyz = tracks.positions_xyz_mm
    assert xyz.shape == (12, 32, 3)
    truth_z = cfg.focal_px * cfg.baseline_mm / clip.tissue_disparity_at_points()
    ok = np.isfinite(xyz[..., 2]) & tracks.visible
    assert ok.sum() > 0.75 * tracks.visible.sum()  # 160x128: points near the left edge have no match
    assert not np.isfinite(xyz[..., 2][~tracks.visible]).any()
    assert np.median(np.abs(xyz[..., 2][ok] - truth_z[ok])) < 1.0  # mm, at about 60 mm
    csv_tracks = Tracks.load_csv(out / "tracks.csv")
    np.testing.assert_allclose(csv_tracks.positions_xyz_mm[ok], xyz[ok], atol=2e-3)


@pytest.mark.parametrize("signame, code", [("SIGHUP", 129), ("SIGTERM", 143), ("SIGINT", 130)])
def test_signal_during_an_import_still_ends_as_that_signal(tmp_path, video, capsys, monkeypatch, signame, code):
    # Python 3.11 wraps what a __set_name__ raises in a RuntimeError ("Error calling __set_name__"): a signal
    # that lands while a class body runs (matplotlib's import, in CI) must still exit 128 + signum
    import signal

    import amfst_cv.cli.track_cmd as track_cmd
    from amfst_cv.cli import Terminated

    def raising_signal(*_args, **_kwargs):
        exc = KeyboardInterrupt() if signame == "SIGINT" else Terminated(getattr(signal, signame))

        class Descriptor:
            def __set_name__(self, owner, name):
                raise exc

        type("Formatter", (), {"locs": Descriptor()})  # what an import does when the signal arrives

    monkeypatch.setattr(track_cmd, "build_track_report", raising_signal)
    rc = main(["track", video, "--grid", "32", "--out", str(tmp_path / "out"), "-q"])
    err = capsys.readouterr().err
    assert rc == code, err
    assert len(err.strip().splitlines()) == 1 and "runtime error" not in err, err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_a_signal_the_parent_ignores_stays_ignored(tmp_path):
    """``nohup``: SIGHUP is ignored for the child, so closing the terminal does not end the run."""
    import signal

    video = _write_video(tmp_path / "clip.mp4", _frames(n=120, h=192, w=256))
    out = tmp_path / "out"
    out.mkdir()

    def ignore_hangup():
        _default_signals()
        signal.signal(signal.SIGHUP, signal.SIG_IGN)

    proc = _run_until_staging(out, *_TRACK, video, "--no-report", preexec_fn=ignore_hangup)
    proc.send_signal(signal.SIGHUP)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert {"tracks.csv", "tracks.npz", "annotated.mp4"} <= {p.name for p in out.iterdir()}
