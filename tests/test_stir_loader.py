"""STIR-layout loader on generated trees with known tattoo centres.

:func:`write_tiny_stir_clip` (also used by the evaluation tests) writes a tiny
clip in the STIR layout: a blurred-noise texture translating by a known
sub-pixel velocity, 5x5 tattoo squares in the start/end segmentations at
known integer centres, a valid ``calib.json`` and optionally ``gt.npz``.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.errors import InputError
from amfst_cv.evaluation.stir import (discover_stir_clips, load_stir_clip, parse_clip_times_ms,
                                      scale_points_xy, segmentation_centres_xy)

BLOB_HALF_PX = 2  # tattoo squares are 5x5: boundingRect centre = x + 5 // 2 = the square's centre
CALIB = {
    "leftcameramat": [[100.0, 0, 64.0], [0, 100.0, 48.0], [0, 0, 1]],
    "rightcameramat": [[100.0, 0, 64.0], [0, 100.0, 48.0], [0, 0, 1]],
    "leftdistortioncoeffs": [0, 0, 0, 0, 0],
    "rightdistortioncoeffs": [0, 0, 0, 0, 0],
    "translation": [-0.0041, 0, 0],
    "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
}


def _texture(size_wh, seed):
    rng = np.random.default_rng(seed)
    w, h = size_wh
    noise = rng.uniform(0, 255, (h + 40, w + 40, 3)).astype(np.float32)
    tex = cv.GaussianBlur(noise, (0, 0), 2.0)
    tex = cv.normalize(tex, None, 0, 255, cv.NORM_MINMAX)
    return tex.astype(np.uint8)


def _segmentation(size_wh, centres_xy):
    w, h = size_wh
    seg = np.zeros((h, w), np.uint8)
    for x, y in np.asarray(centres_xy, int):
        seg[y - BLOB_HALF_PX:y + BLOB_HALF_PX + 1, x - BLOB_HALF_PX:x + BLOB_HALF_PX + 1] = 255
    return seg


def write_tiny_stir_clip(root: Path, dir_name: str = "01", seq: str = "seq00", *, n_frames: int = 21,
                         size_wh=(128, 96), velocity_xy=(0.5, 0.25), start_ms: int = 1000, seed: int = 0,
                         start_xy=((30, 30), (60, 40), (90, 60), (40, 70)), dense: bool = True,
                         occluder: bool = True) -> dict:
    """Write one STIR-layout clip; returns the truth (start/end centres, tracks)."""
    w, h = size_wh
    start = np.asarray(start_xy, np.float32)
    v = np.asarray(velocity_xy, np.float32)
    total = v * (n_frames - 1)
    assert np.allclose(total, np.round(total)), "choose a velocity whose total displacement is integer"
    end = start + total
    tex = _texture(size_wh, seed)
    end_ms = start_ms + int(round(1000 * n_frames / 25.0))
    name = f"{start_ms}ms-{end_ms}ms-clip.mp4"  # the form STIRLoader parses
    left_dir = root / dir_name / "left" / seq
    right_dir = root / dir_name / "right" / seq
    for d in (left_dir / "frames", right_dir / "frames", left_dir / "segmentation"):
        d.mkdir(parents=True, exist_ok=True)
    writers = [cv.VideoWriter(str(d / "frames" / name), cv.VideoWriter_fourcc(*"mp4v"), 25.0, (w, h))
               for d in (left_dir, right_dir)]
    tracks = start[None] + v[None, None] * np.arange(n_frames, dtype=np.float32)[:, None, None]
    occluded = np.zeros(tracks.shape[:2], bool)
    for t in range(n_frames):
        # content moves by +v t: frame(x) = texture(x + 20 - v t) (20 px texture border)
        m = np.float64([[1, 0, 20 - v[0] * t], [0, 1, 20 - v[1] * t]])
        frame = cv.warpAffine(tex, m, (w, h), flags=cv.INTER_LINEAR | cv.WARP_INVERSE_MAP,
                              borderMode=cv.BORDER_REFLECT)
        if occluder and n_frames // 3 <= t < n_frames // 3 + 4:
            x0, y0 = (tracks[t, 0] - 8).astype(int)
            frame[max(0, y0):y0 + 16, max(0, x0):x0 + 16] = 20  # dark instrument over point 0
            occluded[t, 0] = True
        for writer in writers:
            writer.write(frame)
    for writer in writers:
        writer.release()
    cv.imwrite(str(left_dir / "segmentation" / "icgstartseg.png"), _segmentation(size_wh, start))
    cv.imwrite(str(left_dir / "segmentation" / "icgendseg.png"), _segmentation(size_wh, end))
    (root / dir_name / "calib.json").write_text(json.dumps(CALIB))
    if dense:
        np.savez(left_dir / "gt.npz", tracks_xy=tracks.astype(np.float32), occluded=occluded)
    return {"start_xy": start, "end_xy": end, "tracks_xy": tracks, "occluded": occluded,
            "start_ms": start_ms, "end_ms": end_ms, "seq_dir": left_dir, "video_name": name}


def _sorted(points):
    p = np.asarray(points)
    return p[np.lexsort((p[:, 1], p[:, 0]))]


def test_loader_recovers_centres_times_and_truth(tmp_path):
    truth = write_tiny_stir_clip(tmp_path, "01", "seq00", start_ms=2000)
    write_tiny_stir_clip(tmp_path, "02", "seq03", start_ms=500, dense=False, seed=1)
    clips = discover_stir_clips(tmp_path)
    assert [c.name for c in clips] == ["01/left/seq00", "02/left/seq03"]
    assert clips[0].key == "01-left-seq00"
    loaded = load_stir_clip(clips[0])
    np.testing.assert_array_equal(_sorted(loaded.start_xy), _sorted(truth["start_xy"]))
    np.testing.assert_array_equal(_sorted(loaded.end_xy), _sorted(truth["end_xy"]))
    assert loaded.start_xy.dtype == np.float32
    assert (loaded.start_ms, loaded.end_ms) == (2000, truth["end_ms"])
    assert loaded.duration_s == pytest.approx((truth["end_ms"] - 2000) / 1000)
    assert loaded.right_video == tmp_path / "01" / "right" / "seq00" / "frames" / truth["video_name"]
    assert loaded.n_frames == 21 and loaded.size_wh == (128, 96)
    assert loaded.calibration.baseline_mm == pytest.approx(4.1)
    np.testing.assert_allclose(loaded.dense_truth.tracks_xy, truth["tracks_xy"])
    np.testing.assert_array_equal(loaded.dense_truth.occluded, truth["occluded"])
    assert load_stir_clip(clips[1]).dense_truth is None


def test_half_resolution_frames_and_point_mapping(tmp_path):
    write_tiny_stir_clip(tmp_path, n_frames=5, velocity_xy=(0.25, 0.0), dense=False)
    clip = load_stir_clip(discover_stir_clips(tmp_path)[0])
    scale = 0.5
    frames = list(clip.frames(scale=scale))
    assert len(frames) == 5 and frames[0].shape == (48, 64, 3)
    # pixel-centre-aligned mapping: full-res pixel centres 0 and 1 average into half-res pixel 0
    np.testing.assert_allclose(clip.to_work_xy(np.array([[0.5, 0.5], [127.5, 95.5]]), scale, rule="centre"),
                               [[0.0, 0.0], [63.5, 47.5]])
    # STIR's rule (the default): a plain ratio, x 1/2 down and x 2 back
    np.testing.assert_allclose(clip.to_work_xy(np.array([[0.5, 0.5], [127.5, 95.5]]), scale),
                               [[0.25, 0.25], [63.75, 47.75]])
    pts = np.array([[30.0, 30.0], [101.25, 7.5]], np.float32)
    np.testing.assert_allclose(clip.from_work_xy(clip.to_work_xy(pts, scale), scale), pts, atol=1e-5)
    np.testing.assert_allclose(scale_points_xy([[1.0, 3.0]], (640, 512), (1280, 1024)), [[2.5, 6.5]])


def test_segmentation_centres_follow_stir_rule():
    seg = np.zeros((40, 60), np.uint8)
    seg[5:9, 10:16] = 255          # x 10..15 (w 6), y 5..8 (h 4): centre (10 + 3, 5 + 2)
    seg[20:35, 30:45] = 255         # a ring: outer 30..44 x 20..34, hole 35..39 x 25..29
    seg[25:30, 35:40] = 0
    centres = sorted(tuple(map(int, c)) for c in segmentation_centres_xy(seg))
    # RETR_TREE also returns the hole's contour (its boundary is the ring's inner pixels 34..40 x 24..30),
    # whose box centre (34 + 7 // 2, 24 + 7 // 2) equals the outer one's (30 + 15 // 2, 20 + 15 // 2)
    assert centres == [(13, 7), (37, 27), (37, 27)]
    assert segmentation_centres_xy(np.zeros((8, 8), np.uint8)).shape == (0, 2)
    colour = np.dstack([seg, seg, seg])
    assert len(segmentation_centres_xy(colour)) == 3


def test_parse_times_as_stirloader_does():
    """STIRLoader: ``name.split("ms-")``, ints of the first two pieces; the start opens the name."""
    assert parse_clip_times_ms("10006ms-15006ms-left.mp4") == (10006, 15006)
    assert parse_clip_times_ms("000000ms-001600ms-synth.mp4") == (0, 1600)
    assert parse_clip_times_ms("000000ms-001600ms.mp4") is None      # STIRLoader: int('001600ms.mp4') fails
    assert parse_clip_times_ms("left_10006ms-15006ms-a.mp4") is None  # the start is not at the beginning
    assert parse_clip_times_ms("video.mp4") is None


def test_right_clip_found_as_stirloader_finds_it(tmp_path):
    """Only the first ``left`` of the video folder's own name is replaced; a root named ``cleft`` stays."""
    from amfst_cv.evaluation.stir import right_seq_dir

    assert right_seq_dir(tmp_path / "cleft" / "d" / "left" / "seq00") == tmp_path / "cleft" / "d" / "right" / "seq00"
    assert right_seq_dir(Path("/r/d/left_leftcam/seq01")) == Path("/r/d/right_leftcam/seq01")
    root = tmp_path / "cleft"
    write_tiny_stir_clip(root, n_frames=5, dense=False, occluder=False)
    clip = discover_stir_clips(root)[0]
    loaded = load_stir_clip(clip)
    assert "cleft" in str(loaded.right_video) and "/right/seq00/" in loaded.right_video.as_posix()


def test_segmentation_read_as_stirloader_reads_it(tmp_path):
    """A blob of only blue = 2 and a 16-bit blob of 200 truncate to grey 0: no point, as in STIRLoader."""
    from amfst_cv.evaluation.stir import read_segmentation_as_stir

    img = np.zeros((40, 40, 3), np.uint8)
    img[5:10, 5:10, 0] = 2        # blue only, 2: grey 0.299 * 2 / 255 * 255 -> 0.6 -> 0
    img[20:25, 20:25] = 255       # a real blob
    img[30:35, 5:10, 2] = 10      # red only, 10: weighted 0.114 (STIRLoader's BGR2GRAY on RGB) -> 1.14 -> 1
    cv.imwrite(str(tmp_path / "seg.png"), img)
    grey = read_segmentation_as_stir(tmp_path / "seg.png")
    assert grey[7, 7] == 0 and grey[22, 22] == 255 and grey[32, 7] == 1
    assert len(segmentation_centres_xy(grey)) == 2
    deep = np.zeros((40, 40), np.uint16)
    deep[5:10, 5:10] = 200        # 16 bit: imread scales to 8 bit, 200 / 256 -> 0
    deep[20:25, 20:25] = 60000
    cv.imwrite(str(tmp_path / "seg16.png"), deep)
    grey16 = read_segmentation_as_stir(tmp_path / "seg16.png")
    assert grey16[7, 7] == 0 and grey16[22, 22] > 0
    assert len(segmentation_centres_xy(grey16)) == 1


def test_malformed_clips_name_the_clip(tmp_path):
    good = write_tiny_stir_clip(tmp_path, "01", "seq00", n_frames=5, velocity_xy=(0.25, 0.0), dense=False)
    write_tiny_stir_clip(tmp_path, "02", "seq00", n_frames=5, velocity_xy=(0.25, 0.0), dense=False)
    write_tiny_stir_clip(tmp_path, "03", "seq00", n_frames=5, velocity_xy=(0.25, 0.0), dense=False)
    write_tiny_stir_clip(tmp_path, "04", "seq00", n_frames=5, velocity_xy=(0.25, 0.0), dense=False)
    (tmp_path / "02" / "right" / "seq00" / "frames" / good["video_name"]).unlink()
    (tmp_path / "03" / "left" / "seq00" / "segmentation" / "icgendseg.png").unlink()
    (tmp_path / "04" / "calib.json").write_text('{"leftcameramat": [[1, 0], [0, 1]]}')
    clips = {c.name.split("/")[0]: c for c in discover_stir_clips(tmp_path)}
    assert load_stir_clip(clips["01"]).n_frames == 5
    with pytest.raises(InputError, match=r"clip 02/left/seq00: missing right video"):
        load_stir_clip(clips["02"])
    with pytest.raises(InputError, match=r"clip 03/left/seq00: missing end segmentation"):
        load_stir_clip(clips["03"])
    with pytest.raises(InputError, match=r"clip 04/left/seq00: bad calibration: .*missing key"):
        load_stir_clip(clips["04"])
    with pytest.raises(InputError, match="no clips under"):
        discover_stir_clips(tmp_path / "02" / "right")


def test_loader_reads_the_synth_writer_tree(tmp_path):
    from amfst_cv.synth import SynthConfig
    from amfst_cv.synth.writer import write_stir_layout

    cfg = SynthConfig.small(n_frames=8, n_points=24)
    write_stir_layout(tmp_path, [cfg, cfg.replace(seed=1)])
    clips = discover_stir_clips(tmp_path)
    assert [c.name for c in clips] == ["synth/left/seq00", "synth/left/seq01"]
    for clip in clips:
        loaded = load_stir_clip(clip)
        with np.load(clip.dense_truth_path) as gt:
            ids = gt["blob_ids"]
            tracks, occluded = gt["tracks_xy"], gt["occluded"]
        # the writer draws one blob per chosen truth point at its rounded position: STIR's centre rule
        # must give exactly those, at the first frame and (for the points still visible) at the last
        np.testing.assert_array_equal(_sorted(loaded.start_xy), _sorted(np.round(tracks[0, ids])))
        end_ids = ids[~occluded[-1, ids]]
        np.testing.assert_array_equal(_sorted(loaded.end_xy), _sorted(np.round(tracks[-1, end_ids])))
        assert loaded.n_frames == 8 and loaded.size_wh == (160, 128)
        assert loaded.duration_s == pytest.approx(8 / 25.0)
        np.testing.assert_array_equal(loaded.dense_truth.occluded, occluded)
