"""Fuzzing every reader a user feeds (hypothesis): any input loads or raises the package's InputError.

A reader that lets another exception through (``KeyError``, ``IndexError``, ``UnicodeDecodeError``,
``cv2.error``, ``struct.error``, a ``numpy`` error) would reach the command line as a runtime error
(exit 1) with a Python message instead of exit 2 naming the file. Each test mixes structured inputs
(near-valid files with one part broken) with raw bytes.
"""
from __future__ import annotations

import json
import pickle
import tempfile
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from amfst_cv.cli.common import load_config_file  # noqa: E402
from amfst_cv.errors import InputError  # noqa: E402
from amfst_cv.evaluation.stir import discover_stir_clips, load_stir_clip  # noqa: E402
from amfst_cv.evaluation.tapvid import load_tapvid_pickle  # noqa: E402
from amfst_cv.io.points import load_points  # noqa: E402
from amfst_cv.io.video import open_frames  # noqa: E402
from amfst_cv.stereo.calibration import load_calibration  # noqa: E402

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow],
                derandomize=True)


def _loads_or_input_error(fn, *args, **kwargs):
    try:
        fn(*args, **kwargs)
    except InputError:
        pass


_SCRATCH: list[Path] = []


@pytest.fixture(scope="module", autouse=True)
def _scratch_root():
    # hypothesis refuses function-scoped fixtures, so every example gets a folder inside one
    # module-wide temporary folder that is removed when the module ends
    with tempfile.TemporaryDirectory(prefix="amfst-fuzz-") as root:
        _SCRATCH.append(Path(root))
        yield
        _SCRATCH.pop()


def _folder(prefix: str) -> Path:
    return Path(tempfile.mkdtemp(prefix=prefix, dir=_SCRATCH[-1]))


def _tmp(name: str, data: bytes) -> Path:
    folder = _folder("file-")
    path = folder / name
    path.write_bytes(data)
    return path


numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**12, 10**12),
                    st.text(max_size=6))
csv_rows = st.lists(st.lists(numbers, min_size=0, max_size=4), max_size=8)


def _csv_bytes(header: str, rows) -> bytes:
    return (header + "\n" + "\n".join(",".join(str(v) for v in row) for row in rows)).encode("utf-8", "replace")


@FUZZ
@given(header=st.sampled_from(["x,y", "y,x", "x", "x,y,z", "", "X,Y", "\ufeffx,y"]), rows=csv_rows,
       raw=st.binary(max_size=200), use_raw=st.booleans())
def test_points_csv(header, rows, raw, use_raw):
    path = _tmp("p.csv", raw if use_raw else _csv_bytes(header, rows))
    _loads_or_input_error(load_points, path, shape_hw=(100, 120))


@FUZZ
@given(shape=st.lists(st.integers(0, 4), max_size=3), dtype=st.sampled_from(["f4", "f8", "i4", "u1", "c8", "O", "U3"]),
       raw=st.binary(max_size=200), use_raw=st.booleans())
def test_points_npy(shape, dtype, raw, use_raw):
    if use_raw:
        path = _tmp("p.npy", raw)
    else:
        path = _tmp("p.npy", b"")
        arr = np.zeros(shape, dtype=object if dtype == "O" else dtype)
        np.save(path, arr, allow_pickle=True)
    _loads_or_input_error(load_points, path, shape_hw=(100, 120))


toml_values = st.recursive(st.one_of(st.integers(-5, 5), st.floats(allow_nan=False, allow_infinity=False),
                                     st.booleans(), st.text(max_size=5)),
                           lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                   st.dictionaries(st.text(min_size=1, max_size=5), inner, max_size=3)),
                           max_leaves=6)


@FUZZ
@given(doc=st.dictionaries(st.sampled_from(["tracker", "grid", "out", "tracker_config", "flow_config", "bogus"]),
                           toml_values, max_size=4),
       raw=st.binary(max_size=120), use_raw=st.booleans(), suffix=st.sampled_from([".json", ".toml", ".yaml"]))
def test_config_files(doc, raw, use_raw, suffix):
    if use_raw:
        data = raw
    elif suffix == ".json":
        data = json.dumps(doc).encode()
    else:
        data = "\n".join(f"{k} = {json.dumps(v)}" for k, v in doc.items()).encode()
    _loads_or_input_error(load_config_file, _tmp("run" + suffix, data))


def _yaml_matrix(name, rows, cols, values):
    return (f"{name}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n"
            f"   data: [ {', '.join(str(v) for v in values)} ]\n")


@FUZZ
@given(drop=st.sets(st.sampled_from(["M1", "D1", "M2", "D2", "R", "T"]), max_size=2),
       bad=st.sampled_from([None, "M1", "R", "T"]), bad_value=st.sampled_from(["nan", "1e309", "0", "abc"]),
       raw=st.binary(max_size=200), use_raw=st.booleans())
def test_opencv_yaml_calibration(drop, bad, bad_value, raw, use_raw):
    if use_raw:
        data = raw
    else:
        parts = {"M1": (3, 3, [500, 0, 320, 0, 500, 256, 0, 0, 1]), "D1": (1, 5, [0] * 5),
                 "M2": (3, 3, [500, 0, 320, 0, 500, 256, 0, 0, 1]), "D2": (1, 5, [0] * 5),
                 "R": (3, 3, [1, 0, 0, 0, 1, 0, 0, 0, 1]), "T": (1, 3, [-4.1, 0, 0])}
        text = "%YAML:1.0\n---\n"
        for key, (r, c, vals) in parts.items():
            if key in drop:
                continue
            if key == bad:
                vals = [bad_value] + vals[1:]
            text += _yaml_matrix(key, r, c, vals)
        data = text.encode()
    _loads_or_input_error(load_calibration, _tmp("calib.yaml", data))


@FUZZ
@given(doc=st.dictionaries(st.sampled_from(["leftcameramat", "rightcameramat", "leftdistortioncoeffs",
                                            "rightdistortioncoeffs", "translation", "rotation", "x"]),
                           st.one_of(st.lists(st.lists(st.floats(allow_nan=True), max_size=3), max_size=3),
                                     st.lists(st.floats(), max_size=5), st.text(max_size=4), st.none()),
                           max_size=7),
       raw=st.binary(max_size=120), use_raw=st.booleans())
def test_stir_json_calibration(doc, raw, use_raw):
    data = raw if use_raw else json.dumps(doc).encode()
    _loads_or_input_error(load_calibration, _tmp("calib.json", data))


@FUZZ
@given(kind=st.sampled_from(["dict", "list", "other"]), n=st.integers(0, 3), t=st.integers(0, 3),
       video_kind=st.sampled_from(["array", "bytes", "bad", "missing"]), raw=st.binary(max_size=100),
       use_raw=st.booleans())
def test_tapvid_pickles(kind, n, t, video_kind, raw, use_raw):
    if use_raw:
        data = raw
    else:
        entry = {"points": np.zeros((n, t, 2), np.float32), "occluded": np.zeros((n, t), bool)}
        if video_kind == "array":
            entry["video"] = np.zeros((t, 8, 8, 3), np.uint8)
        elif video_kind == "bytes":
            entry["video"] = np.array([b"\xff\xd8garbage"] * t, dtype=object)
        elif video_kind == "bad":
            entry["video"] = "not a video"
        obj = {"clip": entry} if kind == "dict" else ([entry] if kind == "list" else 42)
        data = pickle.dumps(obj)
    _loads_or_input_error(load_tapvid_pickle, _tmp("tapvid.pkl", data))


@FUZZ
@given(names=st.lists(st.sampled_from(["000000ms-001000ms-a.mp4", "x.mp4", "1000ms-2000ms.mp4", "ms-ms.mp4"]),
                      max_size=2),
       seg=st.sampled_from(["none", "garbage", "empty"]), calib=st.sampled_from(["none", "garbage", "{}"]),
       video=st.binary(max_size=64))
def test_stir_trees(names, seg, calib, video):
    root = _folder("stir-")
    seq = root / "d" / "left" / "seq00"
    (seq / "frames").mkdir(parents=True)
    for name in names:
        (seq / "frames" / name).write_bytes(video)
    if seg != "none":
        (seq / "segmentation").mkdir()
        for s in ("icgstartseg.png", "icgendseg.png"):
            (seq / "segmentation" / s).write_bytes(b"" if seg == "empty" else b"\x89PNG\r\n\x1a\nxx")
    if calib != "none":
        (root / "d" / "calib.json").write_text("garbage" if calib == "garbage" else calib)
    try:
        clips = discover_stir_clips(root)
    except InputError:
        return
    for clip in clips:
        _loads_or_input_error(load_stir_clip, clip)


@FUZZ
@given(files=st.lists(st.tuples(st.sampled_from(["a.png", "b.png", "c.jpg", "0001.png", "m_mask.png"]),
                                st.binary(max_size=64)), max_size=3, unique_by=lambda f: f[0]))
def test_image_folders(files):
    folder = _folder("imgs-")
    for name, data in files:
        (folder / name).write_bytes(data)

    def read_all():
        source = open_frames(folder)
        for _ in source:
            pass

    _loads_or_input_error(read_all)
