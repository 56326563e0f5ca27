"""Tracks NPZ/CSV round trips and atomic writes."""
import json

import numpy as np
import pytest

from amfst_cv.errors import InputError
from amfst_cv.io.tracks import Tracks


def make_tracks(t=4, n=3, seed=0):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 100, (t, n, 2)).astype(np.float32)
    vis = rng.random((t, n)) > 0.3
    epe = rng.uniform(0, 3, (t, n)).astype(np.float32)
    epe[~vis] = np.inf
    src = np.where(vis, 0, -1).astype(np.int32)
    return Tracks(pos, vis, epe, src, np.arange(5, 5 + t), pos[0].copy(), 5, {"tracker": "amfst", "k": 4})


def test_npz_round_trip(tmp_path):
    tr = make_tracks()
    tr.save_npz(tmp_path / "tracks.npz")
    back = Tracks.load_npz(tmp_path / "tracks.npz")
    for name in ("positions_xy", "visible", "epe_px", "source_frame", "frame_indices", "query_xy"):
        np.testing.assert_array_equal(getattr(back, name), getattr(tr, name))
    assert back.query_frame == 5 and back.meta == {"tracker": "amfst", "k": 4}
    with np.load(tmp_path / "tracks.npz") as data:
        assert data["positions_xy"].dtype == np.float32 and data["source_frame"].dtype == np.int32
        assert json.loads(str(data["meta"]))["k"] == 4


def test_csv_round_trip_agrees_with_npz(tmp_path):
    tr = make_tracks(t=6, n=5)
    tr.save_csv(tmp_path / "tracks.csv")
    lines = (tmp_path / "tracks.csv").read_text().splitlines()
    assert lines[0] == "frame,point_id,x,y,visible,epe_px,source_frame"
    assert len(lines) == 1 + 6 * 5
    back = Tracks.load_csv(tmp_path / "tracks.csv")
    np.testing.assert_allclose(back.positions_xy, tr.positions_xy, atol=1e-4)
    np.testing.assert_array_equal(back.visible, tr.visible)
    np.testing.assert_array_equal(back.source_frame, tr.source_frame)
    np.testing.assert_array_equal(back.frame_indices, tr.frame_indices)
    assert np.isinf(back.epe_px[~tr.visible]).all()


def test_atomic_write_keeps_old_file_on_failure(tmp_path, monkeypatch):
    path = tmp_path / "tracks.npz"
    make_tracks(seed=1).save_npz(path)
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(OSError, match="disk full"):
        make_tracks(seed=2).save_npz(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["tracks.npz"]  # no temporary left


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        Tracks.load_npz(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(InputError, match="missing key"):
        Tracks.load_npz(tmp_path / "other.npz")
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="header"):
        Tracks.load_csv(tmp_path / "bad.csv")
    with pytest.raises(ValueError, match="visible must have shape"):
        Tracks(np.zeros((2, 3, 2)), np.zeros((2, 4), bool), np.zeros((2, 3)), np.zeros((2, 3)), np.arange(2),
               np.zeros((3, 2)))


def test_atomic_write_gives_ordinary_permissions(tmp_path):
    import os

    from amfst_cv.io.atomic import atomic_write_text

    umask = os.umask(0)
    os.umask(umask)
    atomic_write_text(tmp_path / "a.txt", "x")
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o666 & ~umask
