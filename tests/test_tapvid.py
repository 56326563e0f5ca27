"""TAP-Vid pickle import/export and the coordinate converters."""
from __future__ import annotations

import pickle

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.errors import InputError
from amfst_cv.evaluation.tapvid import (TapVidClip, load_tapvid_pickle, save_tapvid_pickle, tapvid_normalised_to_xy,
                                        tapvid_to_tracks, tracks_to_tapvid, xy_to_tapvid_normalised,
                                        xy_to_tapvid_query_tyx)


def test_normalised_coordinates_use_pixel_corners():
    shape_hw = (4, 8)  # H = 4, W = 8
    # the first pixel centre (0, 0) is at raster (0.5, 0.5); the last (7, 3) at (7.5, 3.5)
    uv = xy_to_tapvid_normalised([[0, 0], [7, 3], [-0.5, -0.5]], shape_hw)
    np.testing.assert_allclose(uv, [[0.5 / 8, 0.5 / 4], [7.5 / 8, 3.5 / 4], [0.0, 0.0]], atol=1e-7)
    back = tapvid_normalised_to_xy(uv, shape_hw)
    np.testing.assert_allclose(back, [[0, 0], [7, 3], [-0.5, -0.5]], atol=1e-6)
    np.testing.assert_allclose(xy_to_tapvid_query_tyx([[2, 1]], 5), [[5, 1.5, 2.5]])
    with pytest.raises(ValueError, match="shape_hw"):
        xy_to_tapvid_normalised([[0, 0]], (0, 8))


def test_tracks_axes_and_visibility():
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 60, (5, 3, 2)).astype(np.float32)  # T = 5, N = 3
    vis = rng.random((5, 3)) > 0.3
    points, occluded = tracks_to_tapvid(pos, vis, (48, 64))
    assert points.shape == (3, 5, 2) and occluded.shape == (3, 5)
    np.testing.assert_allclose(points[1, 4], [(pos[4, 1, 0] + 0.5) / 64, (pos[4, 1, 1] + 0.5) / 48], rtol=1e-6)
    assert occluded[2, 3] == (not vis[3, 2])
    pos2, vis2 = tapvid_to_tracks(points, occluded, (48, 64))
    np.testing.assert_allclose(pos2, pos, atol=1e-4)
    np.testing.assert_array_equal(vis2, vis)
    with pytest.raises(TypeError, match="visible must be bool"):
        tracks_to_tapvid(pos, vis.astype(np.uint8), (48, 64))


def test_pickle_round_trip_dict_and_list(tmp_path):
    rng = np.random.default_rng(1)
    video = rng.integers(0, 255, (4, 16, 24, 3), dtype=np.uint8)
    pos = rng.uniform(0, 15, (4, 2, 2)).astype(np.float32)
    vis = np.array([[True, True], [True, False], [False, True], [True, True]])
    clip = TapVidClip("cow", video, pos, vis)
    for layout in ("dict", "list"):
        path = tmp_path / f"{layout}.pkl"
        save_tapvid_pickle(path, [clip], layout=layout)
        with path.open("rb") as fh:
            raw = pickle.load(fh)
        rec = raw["cow"] if layout == "dict" else raw[0]
        assert rec["points"].shape == (2, 4, 2) and rec["occluded"].shape == (2, 4)
        assert rec["points"].min() >= 0 and rec["points"].max() <= 1
        np.testing.assert_array_equal(rec["video"][..., 0], video[..., 2])  # stored as RGB
        (back,) = load_tapvid_pickle(path)
        assert back.name == ("cow" if layout == "dict" else "000")
        np.testing.assert_array_equal(back.video_bgr, video)
        np.testing.assert_allclose(back.positions_xy, pos, atol=1e-4)
        np.testing.assert_array_equal(back.visible, vis)


def test_kinetics_style_jpeg_frames_and_bad_files(tmp_path):
    frame = np.zeros((8, 8, 3), np.uint8)
    frame[..., 2] = 200  # red in BGR
    ok, jpg = cv.imencode(".png", frame)
    rec = {"video": [jpg.tobytes()] * 3, "points": np.full((1, 3, 2), 0.5, np.float32),
           "occluded": np.zeros((1, 3), bool)}
    path = tmp_path / "k.pkl"
    path.write_bytes(pickle.dumps([rec]))
    (clip,) = load_tapvid_pickle(path)
    assert clip.video_bgr.shape == (3, 8, 8, 3) and clip.video_bgr[0, 0, 0, 2] == 200
    np.testing.assert_allclose(clip.positions_xy[0, 0], [3.5, 3.5])
    bad = tmp_path / "bad.pkl"
    bad.write_bytes(pickle.dumps({"v": {"video": np.zeros((2, 4, 4, 3), np.uint8)}}))
    with pytest.raises(InputError, match=r"missing key\(s\) points, occluded"):
        load_tapvid_pickle(bad)
    bad.write_bytes(pickle.dumps({"v": {"video": np.zeros((2, 4, 4, 3), np.uint8),
                                        "points": np.zeros((1, 3, 2)), "occluded": np.zeros((1, 3), bool)}}))
    with pytest.raises(InputError, match=r"'points' must be \(N, 2, 2\)"):
        load_tapvid_pickle(bad)


def test_export_a_synthetic_stir_clip(tmp_path):
    from amfst_cv.evaluation.stir import discover_stir_clips, load_stir_clip
    from amfst_cv.evaluation.tapvid import tapvid_clip_from_stir
    from amfst_cv.synth import SynthConfig
    from amfst_cv.synth.writer import write_stir_layout

    write_stir_layout(tmp_path / "data", [SynthConfig.small(n_frames=6, n_points=16)])
    loaded = load_stir_clip(discover_stir_clips(tmp_path / "data")[0])
    clip = tapvid_clip_from_stir(loaded)
    save_tapvid_pickle(tmp_path / "synth.pkl", [clip])
    (back,) = load_tapvid_pickle(tmp_path / "synth.pkl")
    assert back.name == loaded.clip.key == "synth-left-seq00"
    assert back.video_bgr.shape == (6, 128, 160, 3)
    np.testing.assert_allclose(back.positions_xy, loaded.dense_truth.tracks_xy, atol=1e-4)
    np.testing.assert_array_equal(back.visible, ~loaded.dense_truth.occluded)


def test_tapvid_metrics_by_hand_both_modes():
    """Two points, four frames, 256 x 256 (no scaling): every count done by hand."""
    from amfst_cv.evaluation.track_metrics import tapvid_metrics

    gt = np.zeros((4, 2, 2))
    pred = gt.copy()
    pred[:, 0, 0] = [0.0, 0.5, 3.0, 20.0]      # point 0: errors 0, 0.5, 3, 20 px
    pred[:, 1, 0] = [9.0, 0.0, 0.0, 0.0]       # point 1: its query frame (t = 0) is off by 9 px
    gt_occ = np.zeros((4, 2), bool)
    gt_occ[3, 1] = True                         # point 1 hidden at t = 3
    pv = np.ones((4, 2), bool)
    pv[3, 1] = False                            # ... and predicted hidden there
    pv[2, 0] = False                            # point 0 wrongly predicted hidden at t = 2
    first = tapvid_metrics(pred, pv, gt, gt_occ, (256, 256), query_frames=0, query_mode="first")
    # evaluated: t = 1..3 for both points (6 pairs); visible in truth: 5 of them
    assert first["occlusion_accuracy"] == pytest.approx(5 / 6)
    # within x (x = 1, 2, 4, 8, 16) among the 5 visible pairs: point 0 errors 0.5, 3, 20; point 1: 0, 0
    within = [3 / 5, 3 / 5, 4 / 5, 4 / 5, 4 / 5]
    assert first["average_pts_within_thresh"] == pytest.approx(np.mean(within))
    # jaccard: TP excludes t = 2 of point 0 (predicted hidden); FP: point 0 at t = 3 when 20 px >= x
    tp = [3, 3, 3, 3, 3]
    fp = [1, 1, 1, 1, 1]
    assert first["average_jaccard"] == pytest.approx(np.mean([t / (5 + f) for t, f in zip(tp, fp)]))
    strided = tapvid_metrics(pred, pv, gt, gt_occ, (256, 256), query_frames=[1, 1], query_mode="strided")
    # evaluated: t = 0, 2, 3; point 1's 9 px error at t = 0 now counts
    assert strided["average_pts_within_thresh"] == pytest.approx(np.mean([2 / 5, 2 / 5, 3 / 5, 3 / 5, 4 / 5]))
    with pytest.raises(ValueError, match="query_mode"):
        tapvid_metrics(pred, pv, gt, gt_occ, (256, 256), query_frames=0, query_mode="last")


def test_tapvid_metrics_agree_with_the_first_mode_jaccard():
    from amfst_cv.evaluation.track_metrics import average_jaccard, tapvid_metrics

    rng = np.random.default_rng(0)
    gt = rng.uniform(0, 100, (10, 30, 2))
    pred = gt + rng.normal(0, 3, gt.shape)
    occ = rng.random((10, 30)) < 0.2
    pv = rng.random((10, 30)) < 0.8
    m = tapvid_metrics(pred, pv, gt, occ, (120, 160), query_frames=0)
    assert m["average_jaccard"] * 100 == pytest.approx(average_jaccard(pred, pv, gt, occ, (120, 160)))


def test_kinetics_pickle_with_a_bytes_dtype_video(tmp_path):
    """tapnet's Kinetics generator writes 'video' as an array of encoded JPEGs (dtype S)."""
    import pickle

    import cv2 as cv

    frames = [np.full((32, 48, 3), 40 * i, np.uint8) for i in range(3)]
    encoded = np.array([cv.imencode(".jpg", f)[1].tobytes() for f in frames])
    assert encoded.dtype.kind == "S"
    rec = {"video": encoded, "points": np.full((2, 3, 2), 0.5, np.float32), "occluded": np.zeros((2, 3), bool)}
    path = tmp_path / "kinetics.pkl"
    path.write_bytes(pickle.dumps([rec]))
    clips = load_tapvid_pickle(path)
    assert clips[0].video_bgr.shape == (3, 32, 48, 3)


def test_eval_on_a_tapvid_pickle_both_modes(tmp_path, capsys):
    """A synthetic clip exported as a TAP-Vid pickle: strided queries are tracked backward too."""
    import json

    from amfst_cv.cli import main
    from amfst_cv.synth import SynthConfig, SyntheticClip

    synth = SyntheticClip(SynthConfig.small(n_frames=16, n_points=24, seed=2))
    frames = np.stack(list(synth.frames()))
    visible = ~synth.occluded
    clip = TapVidClip("synth", frames, synth.tracks_xy.astype(np.float32), visible)
    pkl = tmp_path / "synth.pkl"
    save_tapvid_pickle(pkl, [clip])
    out = tmp_path / "out"
    assert main(["eval", str(pkl), "--trackers", "amfst4,chain", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())["tapvid"]
    for mode in ("first", "strided"):
        for tracker in ("amfst4", "chain"):
            m = res[mode][tracker]
            assert set(m) == {"average_jaccard", "occlusion_accuracy", "average_pts_within_thresh"}
            assert 0.0 <= m["average_jaccard"] <= 1.0
        assert res[mode]["amfst4"]["average_pts_within_thresh"] > 0.8
        pred = np.load(out / "predictions" / mode / "amfst4" / "synth.npz")
        assert pred["pred_tracks"].shape[1:] == (16, 2) and pred["pred_occluded"].shape[1] == 16
    strided = np.load(out / "predictions" / "strided" / "amfst4" / "synth.npz")
    q = strided["query_frame"]
    assert (q > 0).any()
    # a query at frame q > 0 was tracked backward: its prediction before q is not the query position
    late = np.flatnonzero(q == q.max())
    assert np.abs(strided["pred_tracks"][late, 0] - strided["pred_tracks"][late, q.max()]).max() > 1e-3
    assert "strided" in capsys.readouterr().out
