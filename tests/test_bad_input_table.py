"""The README's bad-input table (input -> message -> exit code) is generated here, so it cannot drift.

Each case runs through ``main([...])``; paths are shown relative to the case's folder. When the README
differs, the test fails with the table it expects; ``AMFST_UPDATE_README=1 python -m pytest
tests/test_bad_input_table.py`` rewrites the README section between the markers.
"""
from __future__ import annotations

import contextlib
import os
import pickle
import re
from pathlib import Path

import cv2 as cv
import numpy as np

from amfst_cv.cli import main

from test_cli_track import H, W, _frames, _write_calib, _write_video

README = Path(__file__).resolve().parents[1] / "README.md"
START, END = "<!-- bad-input-table:start -->", "<!-- bad-input-table:end -->"


class _SystemOnLoad:
    """Unpickles by calling ``os.system("true")``: what a hostile pickle does (refused before it runs)."""

    def __reduce__(self):
        return os.system, ("true",)


def _cases(d: Path):
    video = _write_video(d / "clip.mp4", _frames())
    (d / "garbage.mp4").write_bytes(b"\x00" * 3000)
    (d / "pts_out.csv").write_text("x,y\n5,5\n500,5\n")
    (d / "pts_header.csv").write_text("u,v\n5,5\n")
    (d / "cfg.toml").write_text("[tracker_config]\ntau_pxx = 2\n")
    calib_missing = _write_calib(d / "calib_missing.yaml", drop="T")
    big = d / "calib_big.yaml"
    fs = cv.FileStorage(str(big), cv.FILE_STORAGE_WRITE)
    k = np.array([[400.0, 0, 2 * W], [0, 400.0, 2 * H], [0, 0, 1]])
    for key, value in {"M1": k, "D1": np.zeros((1, 5)), "M2": k, "D2": np.zeros((1, 5)), "R": np.eye(3),
                       "T": np.array([[-5.0, 0.0, 0.0]])}.items():
        fs.write(key, value)
    fs.release()
    small = _write_video(d / "small.mp4", [f[:, :64] for f in _frames()])
    (d / "evil.pkl").write_bytes(pickle.dumps([_SystemOnLoad()]))
    (d / "empty.pkl").write_bytes(pickle.dumps({}))
    pixels = np.full((2, 4, 2), 200.0, np.float32)  # pixel coordinates where normalised ones belong
    (d / "pixels.pkl").write_bytes(pickle.dumps({"clip": {"video": np.zeros((4, 48, 48, 3), np.uint8),
                                                          "points": pixels, "occluded": np.zeros((2, 4), bool)}}))
    def calib_with(key, value, name):
        path = d / name
        fs = cv.FileStorage(str(path), cv.FILE_STORAGE_WRITE)
        kk = np.array([[100.0, 0, W / 2], [0, 100.0, H / 2], [0, 0, 1]])
        values = {"M1": kk, "D1": np.zeros((1, 5)), "M2": kk, "D2": np.zeros((1, 5)), "R": np.eye(3),
                  "T": np.array([[-5.0, 0.0, 0.0]])}
        values[key] = value
        for kname, kvalue in values.items():
            fs.write(kname, kvalue)
        fs.release()
        return str(path)

    nan_k = np.array([[100.0, 0, W / 2], [0, np.nan, H / 2], [0, 0, 1]])
    calib_nan = calib_with("M1", nan_k, "calib_nan.yaml")
    calib_zero = calib_with("T", np.zeros((1, 3)), "calib_zero_t.yaml")
    runs = d / "runs"  # earlier outputs a user points a new run at
    runs.mkdir()
    inside = _write_video(runs / "annotated.mp4", _frames())
    frames_dir = d / "frames"
    frames_dir.mkdir()
    for i, frame in enumerate(_frames()):
        cv.imwrite(str(frames_dir / f"{i:04d}.png"), frame)
    mine = d / "mine"
    mine.mkdir()
    (mine / "video.mp4").write_text("a video of mine")
    (d / "cfg_dir").mkdir()
    held = d / "held"
    (d / "more").mkdir()
    twin = _write_video(d / "more" / "clip.mp4", _frames())
    out = str(d / "out")
    return [
        ("missing video", ["track", "missing.mp4", "--out", out]),
        ("empty INPUT", ["track", "", "--out", out]),
        ("empty --out", ["track", video, "--out", ""]),
        ("unreadable video", ["track", str(d / "garbage.mp4"), "--out", out]),
        ("stereo views of different sizes", ["track", video, "--right", small, "--out", out]),
        ("calibration without T", ["track", video, "--right", video, "--calib", calib_missing, "--out", out]),
        ("calibration for another image size", ["track", video, "--right", video, "--calib", str(big),
                                                "--out", out]),
        ("points outside the image", ["track", video, "--points", str(d / "pts_out.csv"), "--out", out]),
        ("points file without an x,y header", ["track", video, "--points", str(d / "pts_header.csv"),
                                               "--out", out]),
        ("unknown tracker", ["track", video, "--tracker", "foo", "--out", out]),
        ("two inputs with the same name", ["track", video, twin, "--out", out]),
        ("unknown config key", ["track", video, "--config", str(d / "cfg.toml"), "--out", out]),
        ("ONNX sparse flow with one of its two models", ["track", video, "--flow", "onnx-sparse",
                                                          "--encoder-model", str(d / "cfg.toml"), "--out", out]),
        ("--disparity on mono input", ["track", video, "--disparity", "onnx", "--out", out]),
        ("--points-view rectified without --calib", ["track", video, "--points", str(d / "pts_out.csv"),
                                                     "--points-view", "rectified", "--out", out]),
        ("bench --json into a missing folder", ["bench", "--json", str(d / "nowhere" / "b.json")]),
        ("bench --json into a folder a running amfst holds", ["bench", "--json", str(held / "b.json")],
         lambda: _held(held)),
        ("synth over a file amfst did not write", ["synth", str(mine)]),
        ("input inside --out", ["track", inside, "--out", str(runs)]),
        ("--out is the input image folder", ["segment", str(frames_dir), "--segmenter", "classical", "--out",
                                             str(frames_dir)]),
        ("--out held by a running amfst", ["track", video, "--out", str(held)], lambda: _held(held)),
        ("--points names a folder", ["track", video, "--points", str(d / "cfg_dir"), "--out", out]),
        ("--config names a folder", ["track", video, "--config", str(d / "cfg_dir"), "--out", out]),
        ("calibration matrix with a NaN", ["track", video, "--right", video, "--calib", calib_nan, "--out", out]),
        ("calibration with a zero baseline", ["track", video, "--right", video, "--calib", calib_zero,
                                              "--out", out]),
        ("eval with a tracker named twice", ["eval", str(d / "empty.pkl"), "--trackers", "chain,chain",
                                             "--out", out]),
        ("eval with an empty --trackers", ["eval", str(d), "--trackers", "", "--out", out]),
        ("eval with an unknown tracker", ["eval", str(d), "--trackers", "chain,bogus", "--out", out]),
        ("eval --stir-json inside --out", ["eval", str(d), "--trackers", "chain", "--stir-json",
                                           str(d / "out" / "scorer"), "--out", out]),
        ("roundtrip with one frame", ["roundtrip", video, "--max-frames", "1", "--out", out]),
        ("TAP-Vid pickle that would run code", ["eval", str(d / "evil.pkl"), "--trackers", "chain", "--out", out]),
        ("empty TAP-Vid pickle", ["eval", str(d / "empty.pkl"), "--trackers", "chain", "--out", out]),
        ("TAP-Vid points in pixels", ["eval", str(d / "pixels.pkl"), "--trackers", "chain", "--out", out]),
    ]


@contextlib.contextmanager
def _held(folder: Path):
    """``folder`` held as a running amfst run holds it (its lock taken)."""
    from amfst_cv.io.run_folder import RunFolder

    with RunFolder(folder, command="track"):
        yield


def _table(tmp_path, capsys) -> str:
    rows = ["| input | message | exit code |", "|---|---|---|"]
    for what, argv, *holder in _cases(tmp_path):
        with (holder[0]() if holder else contextlib.nullcontext()):
            code = main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        message = err[-1] if err else ""
        message = message.replace(str(tmp_path) + os.sep, "").replace(str(tmp_path), ".")
        message = re.sub(r"\(pid \d+\)", "(pid 4242)", message)  # the holder is this test's process
        message = re.sub(r"\s+", " ", message).replace("|", "\\|")
        rows.append(f"| {what} | `{message}` | {code} |")
        assert code == 2, (what, message)
        assert not (tmp_path / "out").exists(), what
    return "\n".join(rows)


def test_readme_bad_input_table_is_current(tmp_path, capsys):
    table = _table(tmp_path, capsys)
    text = README.read_text(encoding="utf-8")
    assert START in text and END in text, "README lacks the bad-input table markers"
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    new = f"{head}{START}\n{table}\n{END}{tail}"
    if os.environ.get("AMFST_UPDATE_README") == "1":
        README.write_text(new, encoding="utf-8")
    assert new == text, "the README's bad-input table is out of date:\n" + table
