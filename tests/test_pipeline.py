"""The one per-frame loop (amfst_cv.pipeline): same tracks as a plain loop, streaming sinks, threads."""
from __future__ import annotations

import threading

import cv2 as cv
import numpy as np
import pytest

from amfst_cv import pipeline
from amfst_cv.cli import main
from amfst_cv.errors import InputError
from amfst_cv.io.tracks import Tracks
from amfst_cv.pipeline import Prefetch
from amfst_cv.pipeline.sinks import CallbackSink, ThreadedSink, TracksSink, VideoSink
from amfst_cv.tracking import make_tracker
from amfst_cv.tracking import trackers as trackers_module
from scenes import occluder_clip, textured_points


def _reference(frames, query_xy, tracker, masks=None):
    """The plain loop every command used to write for itself (the behaviour the pipeline must keep)."""
    out = []
    for t, frame in enumerate(frames):
        step = tracker.init(frame, query_xy) if t == 0 else tracker.track(frame, mask=None if masks is None
                                                                           else masks[t])
        out.append((step.positions_xy.copy(), step.visible.copy(), step.epe_px.copy(), step.source_frame.copy()))
    return out


@pytest.fixture(scope="module")
def clip():
    frames, masks, _ = occluder_clip(n_frames=24)
    query = textured_points(cv.cvtColor(frames[0], cv.COLOR_BGR2GRAY), 150)
    return frames, masks, query


@pytest.mark.parametrize("prefetch", [0, 3])
def test_pipeline_gives_bit_identical_tracks_to_the_plain_loop(clip, prefetch):
    frames, masks, query = clip
    ref = _reference(frames, query, make_tracker("amfst", k=4), masks)
    got = list(pipeline.run(iter(frames), query, make_tracker("amfst", k=4), masks=masks, prefetch=prefetch))
    assert [r.index for r in got] == list(range(len(frames)))
    for (pos, vis, epe, src), r in zip(ref, got):
        np.testing.assert_array_equal(r.step.positions_xy, pos)
        np.testing.assert_array_equal(r.step.visible, vis)
        np.testing.assert_array_equal(r.step.epe_px, epe)
        np.testing.assert_array_equal(r.step.source_frame, src)
    assert all(r.tracker_s > 0 and r.frame_s >= r.tracker_s for r in got)
    assert got[1].mask is masks[1]


def test_segment_callable_and_rectify_pairs(clip):
    frames, masks, query = clip
    seen = []

    def segment(left, right, i):
        seen.append((i, right is not None))
        return masks[i]

    def rectify(left, right):
        return left[::-1].copy(), right[::-1].copy()  # a "rectification" the tracker must see

    pairs = [(f, f) for f in frames[:6]]
    out = list(pipeline.run(pairs, query, make_tracker("chain"), segment=segment, rectify=rectify, start_frame=10))
    assert seen == [(i, True) for i in range(6)]
    np.testing.assert_array_equal(out[0].frame, frames[0][::-1])
    assert out[0].index == 10 and out[-1].index == 15
    np.testing.assert_array_equal(out[-1].source_frame_video, np.where(out[-1].step.source_frame >= 0,
                                                                       out[-1].step.source_frame + 10, -1))
    # prefetched, the frames are prepared after rectification: the same tracks
    ahead = list(pipeline.run(pairs, query, make_tracker("chain"), segment=segment, rectify=rectify, start_frame=10,
                              prefetch=2))
    for a, b in zip(ahead, out):
        np.testing.assert_array_equal(a.step.positions_xy, b.step.positions_xy)
        np.testing.assert_array_equal(a.step.visible, b.step.visible)
    with pytest.raises(ValueError, match="masks or segment, not both"):
        next(pipeline.run(pairs, query, make_tracker("chain"), masks=masks, segment=segment))
    with pytest.raises(ValueError, match="frames is empty"):
        list(pipeline.run([], query, make_tracker("chain")))


def test_streamed_tracks_equal_tracks_saved_at_once(clip, tmp_path):
    frames, masks, query = clip
    results = list(pipeline.run(frames[:8], query, make_tracker("mfst", k=3)))
    rng = np.random.default_rng(0)
    xyz = [rng.normal(size=(len(query), 3)).astype(np.float32) for _ in results]
    whole = Tracks(np.stack([r.step.positions_xy for r in results]), np.stack([r.step.visible for r in results]),
                   np.stack([r.step.epe_px for r in results]), np.stack([r.source_frame_video for r in results]),
                   np.arange(len(results)), query, 0, {"a": 1}, positions_xyz_mm=np.stack(xyz))
    whole.save_csv(tmp_path / "whole.csv")
    sink = TracksSink(tmp_path, query, xyz=lambda r: xyz[r.index], npz_name="s.npz", csv_name="s.csv")
    for r in results:
        sink.write(r)
    sink.close(meta={"a": 1})
    assert (tmp_path / "s.csv").read_text() == (tmp_path / "whole.csv").read_text()
    back = Tracks.load_npz(tmp_path / "s.npz")
    for name in ("positions_xy", "visible", "epe_px", "source_frame", "frame_indices", "positions_xyz_mm"):
        np.testing.assert_array_equal(getattr(back, name), getattr(whole, name))
    assert back.meta == {"a": 1}
    assert not list(tmp_path.glob(".tracks-stream*"))  # spools removed


def test_threaded_sink_keeps_order_raises_errors_and_aborts(tmp_path, clip):
    frames, _, query = clip
    order = []
    threads = set()

    def record(r):
        threads.add(threading.current_thread().name)
        order.append(r.index)

    sink = ThreadedSink(CallbackSink(record), depth=2)
    for r in pipeline.run(frames[:10], query, make_tracker("chain"), sinks=[sink]):
        pass
    sink.close()
    assert order == list(range(10))
    assert threads == {"amfst-CallbackSink"}  # not the loop's thread

    def boom(r):
        if r.index == 2:
            raise RuntimeError("disk full")

    bad = ThreadedSink(CallbackSink(boom), depth=1)
    with pytest.raises(RuntimeError, match="disk full"):
        for r in pipeline.run(frames[:12], query, make_tracker("chain"), sinks=[bad]):
            pass
        bad.close()
    video = ThreadedSink(VideoSink(tmp_path / "v.mp4", 10.0))
    for r in pipeline.run(frames[:3], query, make_tracker("chain"), sinks=[video]):
        pass
    video.abort()
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_prefetch_preserves_order_and_forwards_errors():
    assert list(Prefetch(iter(range(50)), depth=3)) == list(range(50))

    def broken():
        yield 1
        raise OSError("decoder died")

    it = Prefetch(broken(), depth=2)
    assert next(it) == 1
    with pytest.raises(OSError, match="decoder died"):
        next(it)
    with pytest.raises(ValueError, match="depth"):
        Prefetch([], depth=0)


def _write_video(path, frames):
    from amfst_cv.io.video import AtomicVideoWriter

    h, w = frames[0].shape[:2]
    with AtomicVideoWriter(path, fps=10.0, size_wh=(w, h)) as video:
        for f in frames:
            video.write(f)
    return path


def test_track_command_writes_what_the_plain_loop_computes(clip, tmp_path, capsys):
    """``amfst track`` (prefetch thread, threaded sinks, streamed tracks) changes no track."""
    from amfst_cv.io.video import open_frames

    frames, _, query = clip
    video = _write_video(tmp_path / "in.mp4", frames[:16])
    np.savetxt(tmp_path / "pts.csv", query, delimiter=",", header="x,y", comments="", fmt="%.3f")
    rc = main(["track", str(video), "--points", str(tmp_path / "pts.csv"), "--tracker", "amfst", "--frames", "4",
               "--out", str(tmp_path / "out"), "-q"])
    assert rc == 0, capsys.readouterr().err
    decoded = list(open_frames(str(video)))
    ref = _reference(decoded, Tracks.load_npz(tmp_path / "out" / "tracks.npz").query_xy,
                     make_tracker("amfst", k=4))
    got = Tracks.load_npz(tmp_path / "out" / "tracks.npz")
    np.testing.assert_array_equal(got.positions_xy, np.stack([p for p, *_ in ref]))
    np.testing.assert_array_equal(got.visible, np.stack([v for _, v, *_ in ref]))
    np.testing.assert_array_equal(got.epe_px, np.stack([e for *_, e, _ in ref]))
    assert Tracks.load_csv(tmp_path / "out" / "tracks.csv").n_frames == 16


class _ThreadRecordingFlow:
    """The lk backend, recording the thread each ``prepare`` runs in."""

    def __init__(self):
        from amfst_cv.flow import build_flow
        self.inner = build_flow("lk")
        self.threads = []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def prepare(self, frame):
        self.threads.append(threading.current_thread().name)
        return self.inner.prepare(frame)

    def track(self, *args, **kwargs):
        return self.inner.track(*args, **kwargs)


def test_prefetch_prepares_each_frame_ahead_in_its_thread_once(clip, monkeypatch):
    # the flow features and the global motion need no tracking state: with prefetch they are made
    # in the prefetch thread, once per frame, and the tracker's own thread only tracks
    frames, masks, query = clip
    flow = _ThreadRecordingFlow()
    tracker = make_tracker("amfst", k=4, flow=flow)
    motions = []
    estimate = trackers_module.estimate_global_motion

    def recording_estimate(*args, **kwargs):
        motions.append((threading.current_thread().name, estimate(*args, **kwargs)))
        return motions[-1][1]

    monkeypatch.setattr(trackers_module, "estimate_global_motion", recording_estimate)
    got = list(pipeline.run(iter(frames), query, tracker, masks=masks, prefetch=2))
    assert len(flow.threads) == len(frames)
    assert set(flow.threads) == {"amfst-prefetch"}
    assert all(r.step.prepare_calls == 1 for r in got)
    assert len(motions) == len(frames) - 1 and {name for name, _ in motions} == {"amfst-prefetch"}
    assert all(m.reliable for _, m in motions)


def test_prepared_frame_must_belong_to_the_frame_and_motion_ahead_needs_the_previous_image(clip, monkeypatch):
    frames, _, query = clip
    tracker = make_tracker("amfst", k=4)
    p0 = tracker.prepare_frame(frames[0])
    with pytest.raises(ValueError, match="prepared was made from another frame"):
        tracker.init(frames[1], query, prepared=p0)
    with pytest.raises(TypeError, match="prepared must be a PreparedFrame"):
        tracker.init(frames[0], query, prepared=object())
    tracker.init(frames[0], query, prepared=p0)
    # frame 2 prepared against frame 1 (not the frame the tracker saw last): its motion is not used
    stale = tracker.prepare_frame(frames[2], tracker.prepare_frame(frames[1]))
    reference = make_tracker("amfst", k=4)
    reference.init(frames[0], query)
    made_now = []
    estimate = trackers_module.estimate_global_motion
    monkeypatch.setattr(trackers_module, "estimate_global_motion",
                        lambda *a, **kw: made_now.append(1) or estimate(*a, **kw))
    positions = tracker.track(frames[2], prepared=stale).positions_xy
    assert len(made_now) == 1  # the stale estimate was made again by the tracker
    np.testing.assert_array_equal(positions, reference.track(frames[2]).positions_xy)


def test_segment_only_run_without_a_tracker():
    """tracker=None (amfst segment): frames are segmented, nothing is tracked."""
    frames = [np.full((16, 24, 3), t, np.uint8) for t in range(3)]
    calls = []

    def segment(left, right, i):
        calls.append((i, right is None))
        return np.zeros(left.shape[:2], bool)

    results = list(pipeline.run(frames, None, None, start_frame=7, segment=segment))
    assert [r.index for r in results] == [7, 8, 9] and calls == [(0, True), (1, True), (2, True)]
    assert all(r.step is None and r.tracker_s == 0.0 and r.flow_s == 0.0 for r in results)
    with pytest.raises(ValueError, match="query_xy needs a tracker"):
        list(pipeline.run(frames, np.zeros((1, 2), np.float32), None))
    with pytest.raises(InputError, match="no frame to segment"):
        list(pipeline.run([], None, None))
