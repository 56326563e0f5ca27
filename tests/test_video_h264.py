"""AtomicVideoWriter writes H.264 (yuv420p, fast start) that PyAV, OpenCV and a real browser read back.

Tiny clips (64x48, 10 frames; the browser clip 2 s at 25 frames/s). The browser test runs headless
Chromium and is skipped, with the reason, when no Chromium binary is found
(``apt-get install -y chromium`` on Debian; or point ``AMFST_CHROMIUM`` at a binary).
"""
from __future__ import annotations

import os
import re
import struct
import subprocess
import sys

import numpy as np
import pytest

from amfst_cv.errors import MissingDependencyError
from amfst_cv.io.video import AtomicVideoWriter, open_frames

from browser import chromium, needs_chromium

av = pytest.importorskip("av", reason="PyAV (pip install 'av>=12') is a dependency of amfst_cv")

W, H, N, FPS = 64, 48, 10, 10.0
MEAN_ABS_TOL = 8.0  # grey levels, smooth image through yuv420p + crf 20


def _smooth_frames(n=N, size_wh=(W, H)):
    """Smooth colour gradients drifting by 2 px a frame (BGR uint8)."""
    w, h = size_wh
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    frames = []
    for i in range(n):
        b = 128 + 100 * np.sin((x + 2 * i) / 11.0)
        g = 128 + 100 * np.cos((y + i) / 9.0)
        r = 40 + 170 * (x + y) / (w + h)
        frames.append(np.clip(np.dstack([b, g, r]), 0, 255).round().astype(np.uint8))
    return frames


def _write(path, frames, **kw):
    h, w = frames[0].shape[:2]
    with AtomicVideoWriter(path, fps=kw.pop("fps", FPS), size_wh=(w, h), **kw) as vw:
        for f in frames:
            vw.write(f)
    return vw


def _read_pyav(path):
    """(codec name, pix_fmt, container frame count, (w, h), decoded BGR frames)."""
    with av.open(str(path)) as c:
        st = c.streams.video[0]
        cc = st.codec_context
        frames = [f.to_ndarray(format="bgr24") for f in c.decode(st)]
        return cc.name, cc.pix_fmt, st.frames, (cc.width, cc.height), frames


def _top_level_boxes(path):
    """[(type, offset)] of the mp4 file's top-level boxes (ISO BMFF: 32-bit size, 4-char type)."""
    data = path.read_bytes()
    boxes, pos = [], 0
    while pos + 8 <= len(data):
        size, kind = struct.unpack(">I4s", data[pos:pos + 8])
        if size == 1:
            size = struct.unpack(">Q", data[pos + 8:pos + 16])[0]
        elif size == 0:
            size = len(data) - pos
        assert size >= 8, f"bad box at {pos}"
        boxes.append((kind.decode("latin-1"), pos))
        pos += size
    assert pos == len(data), "boxes do not tile the file"
    return boxes


def test_h264_readback_codec_pixfmt_frames_and_values(tmp_path):
    path = tmp_path / "clip.mp4"
    frames = _smooth_frames()
    vw = _write(path, frames)
    codec, pix_fmt, n_container, size, decoded = _read_pyav(path)
    assert (codec, pix_fmt) == ("h264", "yuv420p")
    assert (vw.backend, vw.encoder, vw.n_written) == ("pyav", "libx264", N)
    assert (n_container, len(decoded), size) == (N, N, (W, H))
    diffs = [np.abs(d.astype(np.int16) - f.astype(np.int16)).mean() for d, f in zip(decoded, frames)]
    assert max(diffs) < MEAN_ABS_TOL, diffs
    # the project's own reader (OpenCV) agrees on count, size and frame rate
    src = open_frames(path)
    assert (src.n_frames, src.size_wh) == (N, (W, H))
    assert src.fps == pytest.approx(FPS)
    assert sorted(os.listdir(tmp_path)) == ["clip.mp4"]


def _x264_options(path) -> dict[str, str]:
    """The encoder settings libx264 writes into the stream (its SEI text), as ``{name: value}``."""
    found = re.search(rb"x264 - core .*? options: ([ -~]*)", path.read_bytes())
    if found is None:
        pytest.skip("this PyAV build encodes H.264 without libx264 (no crf or preset to check)")
    return dict(item.split("=", 1) for item in found.group(1).decode().split() if "=" in item)


def test_review_videos_are_encoded_cheaply_and_data_clips_carefully(tmp_path):
    from types import SimpleNamespace

    from amfst_cv.io.video import H264_CRF, REVIEW_H264_CRF
    from amfst_cv.pipeline.sinks import VideoSink

    frames = _smooth_frames()
    _write(tmp_path / "data.mp4", frames)
    sink = VideoSink(tmp_path / "review.mp4", FPS, size_wh=(W, H))
    pts = np.float32([[10.0, 12.0], [30.0, 20.0]])
    for i, f in enumerate(frames):
        sink.write(SimpleNamespace(frame=f, step=SimpleNamespace(positions_xy=pts, visible=np.ones(2, bool)),
                                   mask=None, index=i))
    sink.close()
    data, review = _x264_options(tmp_path / "data.mp4"), _x264_options(tmp_path / "review.mp4")
    # veryfast (the data default) keeps CABAC and the deblocking filter; ultrafast drops both
    assert (data["cabac"], data["deblock"][0], float(data["crf"])) == ("1", "1", H264_CRF), data
    assert (review["cabac"], review["deblock"][0], float(review["crf"])) == ("0", "0", REVIEW_H264_CRF), review
    assert len(_read_pyav(tmp_path / "review.mp4")[4]) == N


def test_h264_is_fast_start_moov_before_mdat(tmp_path):
    path = tmp_path / "clip.mp4"
    _write(path, _smooth_frames())
    boxes = _top_level_boxes(path)
    offsets = {kind: pos for kind, pos in boxes}
    assert {"ftyp", "moov", "mdat"} <= set(offsets), boxes
    assert offsets["moov"] < offsets["mdat"], f"moov after mdat (no fast start): {boxes}"


def test_h264_colour_is_not_biased(tmp_path):
    """Flat greys come back within 1 level (OpenCV's I420 conversion; FFmpeg's default one is off by ~3)."""
    path = tmp_path / "grey.mp4"
    levels = [16, 60, 128, 200, 235]
    _write(path, [np.full((H, W, 3), v, np.uint8) for v in levels])
    _, _, _, _, decoded = _read_pyav(path)
    np.testing.assert_allclose([d.reshape(-1, 3).mean(0) for d in decoded], np.repeat(levels, 3).reshape(-1, 3),
                               atol=1.0)
    with av.open(str(path)) as c:
        cc = c.streams.video[0].codec_context
        assert (int(cc.colorspace), int(cc.color_range)) == (6, 1)  # smpte170m (BT.601), tv range


@pytest.mark.parametrize("size_wh", [(63, 48), (64, 47), (63, 47)])
def test_h264_odd_size_is_padded_by_replicating_the_last_column_and_row(tmp_path, size_wh):
    w, h = size_wh
    path = tmp_path / "odd.mp4"
    frames = _smooth_frames(4, size_wh)
    vw = _write(path, frames)
    assert vw.size_wh == size_wh and vw.encoded_size_wh == (64, 48)
    codec, pix_fmt, n_container, size, decoded = _read_pyav(path)
    assert (codec, pix_fmt, n_container, size) == ("h264", "yuv420p", 4, (64, 48))
    for d, f in zip(decoded, frames):
        d, f = d.astype(np.int16), f.astype(np.int16)
        assert np.abs(d[:h, :w] - f).mean() < MEAN_ABS_TOL
        if w < 64:  # the extra column repeats the last one
            assert np.abs(d[:h, w] - f[:, w - 1]).mean() < MEAN_ABS_TOL
        if h < 48:  # the extra row repeats the last one
            assert np.abs(d[h, :w] - f[h - 1, :]).mean() < MEAN_ABS_TOL


def test_h264_exception_removes_the_temporary_and_keeps_the_old_file(tmp_path):
    path = tmp_path / "out.mp4"
    path.write_bytes(b"old")
    frames = _smooth_frames()
    with pytest.raises(KeyError):
        with AtomicVideoWriter(path, fps=FPS, size_wh=(W, H)) as vw:
            for f in frames:
                vw.write(f)  # the encoder holds frames and the temporary file has data
            assert vw.n_written == N and any(p.name.startswith(".out.mp4.") for p in tmp_path.iterdir())
            raise KeyError("boom")
    assert sorted(os.listdir(tmp_path)) == ["out.mp4"] and path.read_bytes() == b"old"
    with pytest.raises(RuntimeError, match="no frames were written"):
        with AtomicVideoWriter(path, fps=FPS, size_wh=(W, H)):
            pass
    assert sorted(os.listdir(tmp_path)) == ["out.mp4"] and path.read_bytes() == b"old"
    # a clean close replaces it
    _write(path, frames)
    assert sorted(os.listdir(tmp_path)) == ["out.mp4"] and _read_pyav(path)[2] == N


def test_mp4v_is_an_explicit_option_only(tmp_path):
    frames = _smooth_frames(3)
    for kw in ({"codec": "mp4v"}, {"fourcc": "mp4v"}):
        vw = _write(tmp_path / "v.mp4", frames, **kw)
        assert (vw.backend, vw.encoder, vw.codec) == ("opencv", None, "mp4v")
        assert _read_pyav(tmp_path / "v.mp4")[0] == "mpeg4"
    assert AtomicVideoWriter(tmp_path / "d.mp4", fps=FPS, size_wh=(W, H)).codec == "h264"
    with pytest.raises(ValueError, match="not both"):
        AtomicVideoWriter(tmp_path / "x.mp4", fps=FPS, size_wh=(W, H), codec="h264", fourcc="mp4v")
    with pytest.raises(ValueError, match="codec must be one of 'h264', 'mp4v'"):
        AtomicVideoWriter(tmp_path / "x.mp4", fps=FPS, size_wh=(W, H), codec="vp9")


def test_without_pyav_h264_raises_missing_dependency_and_mp4v_still_works(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "av", None)  # `import av` now raises ImportError
    with pytest.raises(MissingDependencyError, match=r"pip install 'av>=12'.*codec='mp4v'"):
        AtomicVideoWriter(tmp_path / "x.mp4", fps=FPS, size_wh=(W, H))
    assert os.listdir(tmp_path) == []
    vw = _write(tmp_path / "v.mp4", _smooth_frames(3), codec="mp4v")
    assert vw.n_written == 3 and (tmp_path / "v.mp4").stat().st_size > 0


def test_pyav_without_an_h264_encoder_raises_missing_dependency(tmp_path, monkeypatch):
    import amfst_cv.io.video as video

    monkeypatch.setattr(video, "H264_ENCODERS", ("no_such_h264_encoder",))
    with pytest.raises(MissingDependencyError, match="has no H.264 encoder"):
        AtomicVideoWriter(tmp_path / "x.mp4", fps=FPS, size_wh=(W, H))
    assert os.listdir(tmp_path) == []


# ----------------------------------------------------------------------------------------------------------
# a real browser plays it
# ----------------------------------------------------------------------------------------------------------

_PAGE = """<!doctype html>
<html><body>
<video id="v" src="clip.mp4" muted preload="auto"></video>
<pre id="result">pending</pre>
<script>
const v = document.getElementById("v"), out = document.getElementById("result");
v.addEventListener("loadeddata", () => {
  out.textContent = "readyState=" + v.readyState + " duration=" + v.duration;
});
v.addEventListener("error", () => {
  out.textContent = "error=" + (v.error ? v.error.code + " " + v.error.message : "unknown");
});
</script>
</body></html>
"""


@needs_chromium
@pytest.mark.parametrize("settings", ["data", "review"])
def test_headless_chromium_plays_the_video(tmp_path, settings):
    from amfst_cv.io.video import REVIEW_H264_CRF, REVIEW_H264_PRESET

    fps, n = 25.0, 50  # 2.0 s
    extra = {"crf": REVIEW_H264_CRF, "preset": REVIEW_H264_PRESET} if settings == "review" else {}
    _write(tmp_path / "clip.mp4", _smooth_frames(n), fps=fps, **extra)
    page = tmp_path / "page.html"
    page.write_text(_PAGE, encoding="utf-8")
    cmd = [chromium(), "--headless=new", "--no-sandbox", "--disable-gpu",
           "--autoplay-policy=no-user-gesture-required", "--virtual-time-budget=5000",
           f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom", page.as_uri()]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    match = re.search(r'<pre id="result">([^<]*)</pre>', run.stdout)
    assert match, f"no result in the dumped DOM (rc {run.returncode}): {run.stdout[-500:]!r} {run.stderr[-500:]!r}"
    result = match.group(1)
    found = re.fullmatch(r"readyState=(\d+) duration=([0-9.]+)", result)
    assert found, f"the browser did not load the video: {result}"
    ready, duration = int(found.group(1)), float(found.group(2))
    assert ready >= 2, result  # HAVE_CURRENT_DATA: a frame is decoded
    assert duration == pytest.approx(n / fps, abs=0.1), result
