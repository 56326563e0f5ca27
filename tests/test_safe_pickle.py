"""Pickles are read as data only (SPEC 5): a pickle that would run code is refused before it runs."""
from __future__ import annotations

import os
import pickle
import pickletools

import numpy as np
import pytest

from amfst_cv.cli import main
from amfst_cv.errors import InputError
from amfst_cv.evaluation.tapvid import load_tapvid_pickle
from amfst_cv.io.safe_pickle import load_data_pickle


class _TouchOnLoad:
    """Unpickles by calling ``os.system("touch MARKER")``: what a hostile pickle does."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return os.system, (f"touch '{self.marker}'",)


class _OpenOnLoad:
    """Unpickles by calling the builtin ``open(MARKER, "w")``: a builtin that is not data."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return open, (self.marker, "w")


def _record(n_frames=4, seed=0):
    rng = np.random.default_rng(seed)
    return {"video": rng.integers(0, 255, (n_frames, 16, 24, 3), dtype=np.uint8),
            "points": rng.uniform(0.1, 0.9, (3, n_frames, 2)).astype(np.float32),
            "occluded": rng.random((3, n_frames)) > 0.7}


@pytest.mark.parametrize("payload", [_TouchOnLoad, _OpenOnLoad])
def test_a_pickle_that_runs_code_is_refused_before_it_runs(tmp_path, payload):
    marker = tmp_path / "marker"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"clip": {**_record(), "video": payload(marker)}}))
    with pytest.raises(InputError, match=r"evil\.pkl: refused to unpickle the global (posix|nt|io|builtins)\."
                                         r"(system|open)"):
        load_tapvid_pickle(path)
    assert not marker.exists()


def test_the_cli_refuses_it_with_exit_2(tmp_path, capsys):
    marker = tmp_path / "marker"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps([_TouchOnLoad(marker)]))
    assert main(["eval", str(path), "--trackers", "chain", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "evil.pkl: refused to unpickle the global" in err and "system" in err and len(err.strip().splitlines()) == 1
    assert not marker.exists()


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_tapvid_shaped_pickles_still_load(tmp_path, protocol):
    davis = {"bear": _record(seed=1), "cows": _record(n_frames=3, seed=2)}
    stacking = [_record(seed=3)]
    kinetics = [{**_record(seed=4), "video": np.array([b"\x89PNG"] * 4, dtype=object)}]  # object array of bytes
    for layout, data in (("davis", davis), ("stacking", stacking)):
        path = tmp_path / f"{layout}.pkl"
        path.write_bytes(pickle.dumps(data, protocol=protocol))
        clips = load_tapvid_pickle(path)
        assert [c.name for c in clips] == (["bear", "cows"] if layout == "davis" else ["000"])
        np.testing.assert_array_equal(clips[0].video_bgr, (davis["bear"] if layout == "davis" else stacking[0])
                                      ["video"][..., ::-1])
    # plain data of every admitted kind comes back equal
    plain = {"s": {1, 2}, "f": frozenset({3}), "c": 1 + 2j, "b": b"\x00\xff", "n": None, "t": (True, 1.5, "x"),
             "scalar": np.float32(2.5), "i": np.int64(7), "obj": kinetics[0]["video"]}
    back = load_data_pickle(pickle.dumps(plain, protocol=protocol))
    assert {k: v for k, v in back.items() if k != "obj"} == {k: v for k, v in plain.items() if k != "obj"}
    assert type(back["scalar"]) is np.float32 and list(back["obj"]) == [b"\x89PNG"] * 4


def _globals_of(data: bytes) -> set[str]:
    """Module names a pickle imports from (GLOBAL and the strings before STACK_GLOBAL)."""
    names = set()
    for op, arg, _ in pickletools.genops(data):
        if op.name == "GLOBAL":
            names.add(arg.split(" ")[0])
        elif op.name in ("SHORT_BINUNICODE", "BINUNICODE", "UNICODE") and str(arg).startswith("numpy"):
            names.add(arg)
    return names


@pytest.mark.parametrize("core", ["numpy._core", "numpy.core"])
def test_numpy_2_and_numpy_1_spellings_load(core):
    arr = np.arange(12, dtype=np.float32).reshape(3, 4)
    data = pickle.dumps({"a": arr, "s": np.float64(0.25)}, protocol=2)  # GLOBAL opcodes hold the module as text
    here = next(n for n in _globals_of(data) if n.endswith(".multiarray"))
    data = data.replace(here.encode(), f"{core}.multiarray".encode())  # what the other numpy major writes
    assert f"{core}.multiarray" in _globals_of(data)
    back = load_data_pickle(data)
    np.testing.assert_array_equal(back["a"], arr)
    assert back["s"] == 0.25


def test_unreadable_and_missing_files_are_input_errors(tmp_path):
    bad = tmp_path / "bad.pkl"
    bad.write_bytes(b"not a pickle at all")
    with pytest.raises(InputError, match=r"bad\.pkl: not a readable pickle"):
        load_data_pickle(bad)
    with pytest.raises(InputError, match="cannot read pickle"):
        load_data_pickle(tmp_path / "absent.pkl")
