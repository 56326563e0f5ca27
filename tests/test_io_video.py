"""Frame sources and the atomic mp4 writer, on small generated clips."""
from __future__ import annotations

import os

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.errors import InputError
from amfst_cv.io.video import AtomicVideoWriter, open_frames

# mp4v is lossy: flat grey frames come back within a few grey levels
MP4_TOL_GREY = 6.0


def _write_video(path, n_frames, size_wh, *, value_of=lambda i: 20 * i + 10):
    w, h = size_wh
    vw = cv.VideoWriter(str(path), cv.VideoWriter_fourcc(*"mp4v"), 10.0, (w, h))
    assert vw.isOpened()
    for i in range(n_frames):
        vw.write(np.full((h, w, 3), value_of(i), np.uint8))
    vw.release()
    return path


def _write_sbs(path, n_frames, size_wh):
    """Left half grey 40+10i, right half grey 200-10i."""
    w, h = size_wh
    vw = cv.VideoWriter(str(path), cv.VideoWriter_fourcc(*"mp4v"), 10.0, (w, h))
    for i in range(n_frames):
        frame = np.empty((h, w, 3), np.uint8)
        frame[:, : w // 2] = 40 + 10 * i
        frame[:, w // 2:] = 200 - 10 * i
        vw.write(frame)
    vw.release()
    return path


def test_mono_video_metadata_and_values(tmp_path):
    path = _write_video(tmp_path / "a.mp4", 6, (64, 48))
    src = open_frames(path)
    assert (src.n_frames, src.n_total, src.size_wh, src.is_stereo) == (6, 6, (64, 48), False)
    assert src.fps == pytest.approx(10.0)
    means = [float(f.mean()) for f in src]
    np.testing.assert_allclose(means, [20 * i + 10 for i in range(6)], atol=MP4_TOL_GREY)
    # re-iterable: a second loop streams again from the start
    assert float(src.first().mean()) == pytest.approx(10, abs=MP4_TOL_GREY)
    assert sum(1 for _ in src) == 6


def test_start_end_selection(tmp_path):
    path = _write_video(tmp_path / "a.mp4", 8, (64, 48))
    src = open_frames(path, start_frame=2, end_frame=5)
    assert src.n_frames == 3
    np.testing.assert_array_equal(src.frame_indices, [2, 3, 4])
    means = [float(f.mean()) for f in src]
    np.testing.assert_allclose(means, [50, 70, 90], atol=MP4_TOL_GREY)


@pytest.mark.parametrize("start,end,match", [(8, None, "start frame 8 is outside"), (0, 9, "end frame 9 is beyond"),
                                             (3, 3, "must be greater than start")])
def test_bad_selection(tmp_path, start, end, match):
    path = _write_video(tmp_path / "a.mp4", 8, (64, 48))
    with pytest.raises(InputError, match=match):
        open_frames(path, start_frame=start, end_frame=end)


def test_side_by_side_split(tmp_path):
    path = _write_sbs(tmp_path / "sbs.mp4", 4, (128, 48))
    src = open_frames(path, sbs=True)
    assert src.is_stereo and src.size_wh == (64, 48) and src.layout == "side-by-side"
    pairs = list(src)
    assert len(pairs) == 4
    for i, (left, right) in enumerate(pairs):
        assert left.shape == right.shape == (48, 64, 3)
        # away from the seam, where the codec blurs the step edge
        assert float(left[:, :56].mean()) == pytest.approx(40 + 10 * i, abs=MP4_TOL_GREY)
        assert float(right[:, 8:].mean()) == pytest.approx(200 - 10 * i, abs=MP4_TOL_GREY)


def test_side_by_side_odd_width(tmp_path):
    folder = tmp_path / "odd"
    folder.mkdir()
    cv.imwrite(str(folder / "0.png"), np.zeros((20, 33, 3), np.uint8))
    with pytest.raises(InputError, match="odd width"):
        open_frames(folder, sbs=True)


def test_two_file_stereo(tmp_path):
    left = _write_video(tmp_path / "l.mp4", 5, (64, 48))
    right = _write_video(tmp_path / "r.mp4", 5, (64, 48), value_of=lambda i: 200 - 20 * i)
    src = open_frames(left, right=right, end_frame=3)
    assert src.is_stereo and src.layout == "two-files" and src.n_frames == 3
    pairs = list(src)
    np.testing.assert_allclose([p[1].mean() for p in pairs], [200, 180, 160], atol=MP4_TOL_GREY)


def test_two_file_stereo_mismatch(tmp_path):
    left = _write_video(tmp_path / "l.mp4", 5, (64, 48))
    with pytest.raises(InputError, match="differ in size"):
        open_frames(left, right=_write_video(tmp_path / "r1.mp4", 5, (64, 32)))
    with pytest.raises(InputError, match="differ in length"):
        open_frames(left, right=_write_video(tmp_path / "r2.mp4", 4, (64, 48)))


def test_image_folder_sorted(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in (2, 0, 1):
        cv.imwrite(str(folder / f"{i:03d}.png"), np.full((10, 12, 3), 10 * i, np.uint8))
    (folder / "notes.txt").write_text("not an image")
    src = open_frames(folder)
    assert src.n_frames == 3 and src.size_wh == (12, 10)
    assert [int(f[0, 0, 0]) for f in src] == [0, 10, 20]


def test_image_folder_mixed_sizes(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i, (h, w) in enumerate([(10, 12), (10, 14), (10, 12)]):
        cv.imwrite(str(folder / f"{i:03d}.png"), np.zeros((h, w, 3), np.uint8))
    src = open_frames(folder)  # first and last agree: the middle one is caught while reading
    with pytest.raises(InputError, match="mixed sizes: 001.png is 14x10"):
        list(src)
    cv.imwrite(str(folder / "003.png"), np.zeros((11, 12, 3), np.uint8))
    with pytest.raises(InputError, match="mixed sizes: 003.png is 12x11"):
        open_frames(folder)


def test_missing_and_unreadable(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        open_frames(tmp_path / "nope.mp4")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"this is not a video")
    with pytest.raises(InputError, match="cannot read video"):
        open_frames(junk)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="holds no image files"):
        open_frames(empty)


def test_atomic_writer_roundtrip(tmp_path):
    path = tmp_path / "out.mp4"
    rng = np.random.default_rng(0)
    frames = [np.full((48, 64, 3), v, np.uint8) for v in rng.integers(20, 230, size=7)]
    with AtomicVideoWriter(path, fps=12.0, size_wh=(64, 48)) as vw:
        for f in frames:
            vw.write(f)
    assert vw.n_written == 7
    assert sorted(os.listdir(tmp_path)) == ["out.mp4"]
    src = open_frames(path)
    assert (src.n_frames, src.size_wh) == (7, (64, 48))
    assert src.fps == pytest.approx(12.0)
    np.testing.assert_allclose([g.mean() for g in src], [f.mean() for f in frames], atol=MP4_TOL_GREY)


def test_atomic_writer_failure_keeps_old_file(tmp_path):
    path = tmp_path / "out.mp4"
    path.write_bytes(b"old")
    with pytest.raises(KeyError):
        with AtomicVideoWriter(path, fps=10.0, size_wh=(64, 48)) as vw:
            vw.write(np.zeros((48, 64, 3), np.uint8))
            raise KeyError("boom")
    assert sorted(os.listdir(tmp_path)) == ["out.mp4"]
    assert path.read_bytes() == b"old"
    with pytest.raises(ValueError, match=r"frame must be uint8 of shape \(48, 64, 3\)"):
        with AtomicVideoWriter(path, fps=10.0, size_wh=(64, 48)) as vw:
            vw.write(np.zeros((48, 60, 3), np.uint8))
    assert path.read_bytes() == b"old"


class _ShortStream:
    """A stream whose 'container' reports 5 frames but only 4 decode (an over-estimated count)."""

    def __init__(self, path, n_decodable=4, n_total=5):
        self.path, self.n_total, self.fps, self.size_wh = path, n_total, 10.0, (8, 6)
        self.n_decodable = n_decodable

    def frames(self, start, stop, *, allow_short=False):
        for i in range(start, stop):
            if i >= self.n_decodable:
                if allow_short:
                    return
                raise InputError(f"video {self.path} ended at frame {i}")
            yield np.full((6, 8, 3), i, np.uint8)


def test_reading_to_the_end_tolerates_an_overestimated_count():
    from amfst_cv.io.video import FrameSource

    to_end = FrameSource(_ShortStream("a"), None, sbs=False, start_frame=0, end_frame=5, to_end=True)
    assert [int(f[0, 0, 0]) for f in to_end] == [0, 1, 2, 3]
    explicit = FrameSource(_ShortStream("a"), None, sbs=False, start_frame=0, end_frame=5)
    with pytest.raises(InputError, match="ended at frame 4"):
        list(explicit)
    stereo = FrameSource(_ShortStream("l", 3), _ShortStream("r", 4), sbs=False, start_frame=0, end_frame=5,
                         to_end=True)
    with pytest.raises(InputError, match="left view l ended before right view r"):
        list(stereo)
