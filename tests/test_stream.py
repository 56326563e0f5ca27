"""Incremental tracks writer: the streamed files equal Tracks.save_npz / to_csv_text output, atomically."""
import numpy as np
import pytest

from amfst_cv import pipeline
from amfst_cv.io.stream import TracksStreamWriter
from amfst_cv.io.tracks import Tracks
from amfst_cv.pipeline import track_video
from amfst_cv.pipeline.sinks import TracksSink, aborting
from amfst_cv.tracking import make_tracker


def random_tracks(t=12, n=9, seed=0, query_frame=5):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 300, (t, n, 2)).astype(np.float32)
    vis = rng.random((t, n)) > 0.3
    epe = rng.uniform(0, 3, (t, n)).astype(np.float32)
    epe[~vis & (rng.random((t, n)) > 0.5)] = np.inf
    src = np.where(vis, rng.integers(0, t, (t, n)), -1).astype(np.int32)
    meta = {"tracker": "amfst", "k": 4, "config": {"tau_px": 2.0}}
    return Tracks(pos, vis, epe, src, np.arange(query_frame, query_frame + t), pos[0], query_frame, meta)


def stream_out(tracks, folder, **kw):
    with TracksStreamWriter(folder, tracks.query_xy, query_frame=tracks.query_frame, meta=tracks.meta, **kw) as w:
        for i in range(tracks.n_frames):
            w.append(int(tracks.frame_indices[i]), tracks.positions_xy[i], tracks.visible[i], tracks.epe_px[i],
                     tracks.source_frame[i])
    return w


def assert_same_tracks(a, b):
    for name in ("positions_xy", "visible", "epe_px", "source_frame", "frame_indices", "query_xy"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert getattr(a, name).dtype == getattr(b, name).dtype, name
    assert a.query_frame == b.query_frame
    assert a.meta == b.meta


def test_round_trip_equals_save_npz_and_csv(tmp_path):
    tracks = random_tracks()
    (tmp_path / "whole").mkdir()
    (tmp_path / "stream").mkdir()
    tracks.save_npz(tmp_path / "whole" / "tracks.npz")
    tracks.save_csv(tmp_path / "whole" / "tracks.csv")
    writer = stream_out(tracks, tmp_path / "stream")
    assert writer.n_frames == tracks.n_frames
    whole = Tracks.load_npz(tmp_path / "whole" / "tracks.npz")
    streamed = Tracks.load_npz(tmp_path / "stream" / "tracks.npz")
    assert_same_tracks(streamed, whole)
    # the CSV text is byte-identical to Tracks.save_csv's
    assert (tmp_path / "stream" / "tracks.csv").read_bytes() == (tmp_path / "whole" / "tracks.csv").read_bytes()
    # no spool files are left behind
    assert sorted(p.name for p in (tmp_path / "stream").iterdir()) == ["tracks.csv", "tracks.npz"]


def test_pipeline_with_tracks_sink_equals_track_video(tmp_path):
    """The real path (amfst track's): pipeline.run streaming into a TracksSink."""
    from test_trackers import ScriptedFlow, frame  # scripted backend with an occluder drag

    query = np.array([[30.0, 40.0], [60.0, 50.0], [100.0, 70.0]], np.float32)
    frames = [frame(t) for t in range(30)]
    expected = track_video(frames, query, make_tracker("amfst", k=4, flow=ScriptedFlow()))
    with aborting(TracksSink(tmp_path, query)) as sink:
        n = sum(1 for _ in pipeline.run(frames, query, make_tracker("amfst", k=4, flow=ScriptedFlow()), sinks=[sink]))
        sink.close(meta=expected.meta)
    assert n == sink.n_frames == 30
    assert_same_tracks(Tracks.load_npz(tmp_path / "tracks.npz"), expected)
    assert (~expected.visible).any()  # the scripted occluder hid some points: the held rows are streamed too


def test_error_inside_block_leaves_no_files(tmp_path):
    tracks = random_tracks()
    (tmp_path / "tracks.npz").write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"):
        with TracksStreamWriter(tmp_path, tracks.query_xy) as writer:
            writer.append(0, tracks.positions_xy[0], tracks.visible[0], tracks.epe_px[0], tracks.source_frame[0])
            raise RuntimeError("boom")
    # the previous final file is untouched and the spools are gone
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tracks.npz"]
    assert (tmp_path / "tracks.npz").read_bytes() == b"old"


def test_only_csv_or_only_npz(tmp_path):
    tracks = random_tracks(t=3, n=4)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    stream_out(tracks, tmp_path / "a", npz_name=None)
    stream_out(tracks, tmp_path / "b", csv_name=None, npz_name="x.npz")
    assert [p.name for p in (tmp_path / "a").iterdir()] == ["tracks.csv"]
    assert [p.name for p in (tmp_path / "b").iterdir()] == ["x.npz"]
    loaded = Tracks.load_csv(tmp_path / "a" / "tracks.csv")
    np.testing.assert_allclose(loaded.positions_xy, tracks.positions_xy, atol=1e-4)


def test_bad_use(tmp_path):
    q = np.zeros((3, 2), np.float32)
    with pytest.raises(NotADirectoryError, match="does not exist"):
        TracksStreamWriter(tmp_path / "missing", q)
    with pytest.raises(ValueError, match="query_xy"):
        TracksStreamWriter(tmp_path, np.zeros(3))
    with pytest.raises(ValueError, match="nothing would be written"):
        TracksStreamWriter(tmp_path, q, npz_name=None, csv_name=None)
    writer = TracksStreamWriter(tmp_path, q)
    with pytest.raises(ValueError, match="positions_xy must have shape"):
        writer.append(0, np.zeros((4, 2)), np.ones(3, bool), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="no frame was appended"):
        writer.finalize()
    with pytest.raises(RuntimeError, match="finalised or aborted"):
        writer.append(0, q, np.ones(3, bool), np.zeros(3), np.zeros(3))
    assert list(tmp_path.iterdir()) == []


def test_streamed_csv_with_xyz_is_byte_identical_to_save_csv(tmp_path):
    base = random_tracks(seed=3)
    rng = np.random.default_rng(4)
    xyz = rng.uniform(-50, 120, (base.n_frames, base.n_points, 3)).astype(np.float32)
    xyz[~base.visible] = np.nan
    tracks = Tracks(base.positions_xy, base.visible, base.epe_px, base.source_frame, base.frame_indices,
                    base.query_xy, base.query_frame, base.meta, positions_xyz_mm=xyz)
    (tmp_path / "whole").mkdir()
    (tmp_path / "stream").mkdir()
    tracks.save_csv(tmp_path / "whole" / "tracks.csv")
    with TracksStreamWriter(tmp_path / "stream", tracks.query_xy, query_frame=tracks.query_frame, meta=tracks.meta,
                            with_xyz=True, npz_name=None) as w:
        for i in range(tracks.n_frames):
            w.append(int(tracks.frame_indices[i]), tracks.positions_xy[i], tracks.visible[i], tracks.epe_px[i],
                     tracks.source_frame[i], xyz[i])
    assert (tmp_path / "stream" / "tracks.csv").read_bytes() == (tmp_path / "whole" / "tracks.csv").read_bytes()
