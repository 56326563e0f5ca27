"""Memory bounds: frames of features held (k for A-MFST-k, 33 for MFST7, 1 for chain) and a 10 000-frame stream
whose traced memory stays flat when the tracks are written incrementally to disk."""
import tracemalloc

import numpy as np
import pytest

from amfst_cv import pipeline
from amfst_cv.io.tracks import Tracks
from amfst_cv.pipeline.sinks import TracksSink, aborting
from amfst_cv.tracking import make_tracker, tracker_from_spec
from amfst_cv.pipeline import iter_steps

H = W = 16
N_POINTS = 6
#: Tolerance on traced-memory growth between an early and the last frame of the long stream, bytes.
#: The features held are fixed (4 frames of 64 int64); only allocator noise may differ.
FLAT_TOLERANCE_BYTES = 16 * 1024
#: Frame where tracing starts. tracemalloc slows every allocation about fourfold, so the first frames run
#: untraced: a block allocated then and kept is not counted, but a leak goes on allocating, and every
#: frame from here on is traced. Starting late also passes over CPython's free lists filling: it keeps up
#: to 2000 freed tuples per size, which tracemalloc counts as allocated, so a stream traced from its
#: first frame rises by about 64 B per frame over its first ~2000 frames, then stays flat.
TRACE_FROM_FRAME = 5_000
#: Frame of the early sample, a few frames after tracing starts (the first traced steps fill the lists of
#: the current frame memory).
EARLY_FRAME = 5_100


class PeriodicFlow:
    """Fake backend: features are a small array holding the frame number; points do not move, except
    that every 50 frames a forward track into frames 20..29 of the period is pushed 5 px (an occluder),
    so occlusion, pins and re-detection run all along the stream."""

    name = "periodic"

    def prepare(self, frame):
        feats = np.zeros(64, np.int64)
        feats[0] = int(frame[0, 0, 0]) + 256 * int(frame[0, 1, 0])
        return feats

    def track(self, src, dst, pts_xy, init_xy=None):
        out = pts_xy.astype(np.float32).copy()
        if dst[0] > src[0] and 20 <= dst[0] % 50 < 30:
            out[::2, 0] += 5.0
        return out, np.ones(len(out), bool)


def stream_frames(n):
    frame = np.zeros((H, W, 3), np.uint8)
    for t in range(n):
        frame = frame.copy()
        frame[0, 0, 0], frame[0, 1, 0] = t % 256, t // 256
        yield frame


QUERY = np.array([[3, 3], [5, 9], [8, 4], [10, 12], [12, 7], [6, 6]], np.float32)


@pytest.mark.parametrize("spec, held", [("chain", 1), ("amfst3", 3), ("amfst4", 4), ("amfst7", 7), ("mfst4", 5),
                                        ("mfst7", 33)])
def test_frames_held_match_design(spec, held):
    tracker = tracker_from_spec(spec, flow=PeriodicFlow())
    counts = [len(step.memory_frames) for step in iter_steps(stream_frames(120), QUERY, tracker)]
    assert counts[-1] == held
    assert max(counts[1:]) <= held + 1  # during a step the new frame is added before the oldest is dropped
    assert tracker.memory.peak_frames <= held + 1


def test_ten_thousand_frames_memory_flat_with_incremental_writer(tmp_path):
    n_frames = 10_000
    # the plain A-MFST-4 rule (no scene-motion guess or coherence fit) keeps the 10 000 steps fast;
    # what memory holds does not depend on those options
    tracker = make_tracker("amfst", k=4, flow=PeriodicFlow(),
                           config={"initial_guess": "latest", "coherence_px": 0.0, "score": "epe"})
    samples = {}
    try:
        with aborting(TracksSink(tmp_path, QUERY, csv_name=None)) as sink:
            for result in pipeline.run(stream_frames(n_frames), QUERY, tracker, sinks=[sink]):
                step = result.step
                if step.frame_index == TRACE_FROM_FRAME:
                    tracemalloc.start()
                if step.frame_index in (EARLY_FRAME, n_frames - 1):
                    samples[step.frame_index] = tracemalloc.get_traced_memory()[0]
                if step.frame_index == EARLY_FRAME:
                    tracemalloc.reset_peak()
            late_peak = tracemalloc.get_traced_memory()[1]
            sink.close()
    finally:
        tracemalloc.stop()
    growth = samples[n_frames - 1] - samples[EARLY_FRAME]
    assert abs(growth) < FLAT_TOLERANCE_BYTES, growth
    # the peak over the last 4 900 frames is the early level plus at most a step's transient arrays
    assert late_peak - samples[EARLY_FRAME] < 4 * FLAT_TOLERANCE_BYTES
    assert len(step.memory_frames) == 4
    tracks = Tracks.load_npz(tmp_path / "tracks.npz")
    assert tracks.positions_xy.shape == (n_frames, N_POINTS, 2)
    # the periodic occluder is flagged and the points come back every period
    assert (~tracks.visible[20:30:, ::2]).all() and tracks.visible[40:50].all()
    assert tracks.visible[9_940:9_950].all() and (~tracks.visible[9_920:9_930, ::2]).all()
