"""``amfst track`` end to end on small generated clips, through ``main([...])`` in ``tmp_path``.

The clips are a smooth random texture translating by a known ``SHIFT_XY`` pixels per frame,
so the tracks can be checked against the true motion, not only for existing.
"""
from __future__ import annotations

import dataclasses
import json
import os

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.cli import main
from amfst_cv.config import Config
from amfst_cv.flow import FLOW_BACKENDS, PyrLKFlow
from amfst_cv.io.run_folder import MANIFEST_NAME
from amfst_cv.io.tracks import Tracks

from run_folders import earlier_run, visible

W, H, N_FRAMES = 96, 80, 6
SHIFT_XY = (1.0, 0.5)       # true motion, pixels per frame
MOTION_TOL_PX = 0.5         # LK on an mp4v-compressed smooth texture: within half a pixel at the last frame
GRID_PX = 16
OUTPUTS = ("annotated.mp4", "run.json", "tracks.csv", "tracks.npz")


def _texture(seed: int, h: int, w: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tex = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
    return cv.GaussianBlur(tex, (0, 0), 2.0)


def _frames(n=N_FRAMES, h=H, w=W, seed=0):
    """Frames of a texture translated by ``t * SHIFT_XY`` (the texture is larger, so no border enters)."""
    big = _texture(seed, h + 40, w + 40)
    out = []
    for t in range(n):
        m = np.float32([[1, 0, t * SHIFT_XY[0] - 20], [0, 1, t * SHIFT_XY[1] - 20]])
        out.append(cv.warpAffine(big, m, (w, h), flags=cv.INTER_LINEAR))
    return out


def _write_video(path, frames, fps=10.0):
    h, w = frames[0].shape[:2]
    vw = cv.VideoWriter(str(path), cv.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    assert vw.isOpened()
    for f in frames:
        vw.write(f)
    vw.release()
    return str(path)


def _write_calib(path, *, drop=None, bad_shape=None):
    fs = cv.FileStorage(str(path), cv.FILE_STORAGE_WRITE)
    k = np.array([[100.0, 0, W / 2], [0, 100.0, H / 2], [0, 0, 1]])
    values = {"M1": k, "D1": np.zeros((1, 5)), "M2": k, "D2": np.zeros((1, 5)), "R": np.eye(3),
              "T": np.array([[-5.0, 0.0, 0.0]])}
    if bad_shape:
        values[bad_shape] = np.zeros((2, 2))
    for key, value in values.items():
        if key != drop:
            fs.write(key, value)
    fs.release()
    return str(path)


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    root = tmp_path_factory.mktemp("clips")
    frames = _frames()
    sbs = [np.concatenate([f, f], axis=1) for f in frames]
    paths = {"mono": _write_video(root / "mono.mp4", frames), "sbs": _write_video(root / "sbs.mp4", sbs),
             "right": _write_video(root / "right.mp4", frames),
             "short": _write_video(root / "short.mp4", frames[:4]),
             "small": _write_video(root / "small.mp4", [f[:, :64] for f in frames]),
             "calib": _write_calib(root / "calib.yaml"),
             "calib_missing": _write_calib(root / "calib_missing.yaml", drop="T"),
             "calib_shape": _write_calib(root / "calib_shape.yaml", bad_shape="M1")}
    folder = root / "imgs"
    folder.mkdir()
    for i, f in enumerate(frames):
        cv.imwrite(str(folder / f"{i:04d}.png"), f)
    paths["folder"] = str(folder)
    odd = root / "odd"              # mp4 encoders round widths to even numbers: odd widths need images
    odd.mkdir()
    for i, f in enumerate(frames):
        cv.imwrite(str(odd / f"{i:04d}.png"), f[:, :95])
    paths["odd"] = str(odd)
    mixed = root / "mixed"
    mixed.mkdir()
    for i, f in enumerate(frames):
        cv.imwrite(str(mixed / f"{i:04d}.png"), f[:, :90] if i == 3 else f)
    paths["mixed"] = str(mixed)
    junk = root / "junk.mp4"
    junk.write_bytes(b"definitely not a video")
    paths["junk"] = str(junk)
    return paths


def _run(args, capsys):
    rc = main(["track", *map(str, args)])
    return rc, capsys.readouterr()


def _read_video(path):
    cap = cv.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    return frames


def test_mono_outputs_exist_agree_and_follow_the_motion(clips, tmp_path, capsys):
    out = tmp_path / "out"
    rc, cap = _run([clips["mono"], "--grid", GRID_PX, "--tracker", "amfst", "--frames", 3, "--tau-px", 1.5,
                    "--out", out], capsys)
    assert rc == 0, cap.err
    # no temporaries left; report.html and its PNGs (tests/test_report_html.py) beside the outputs
    assert sorted(n for n in os.listdir(out) if n not in ("report.html", MANIFEST_NAME) and not n.endswith(".png")
                  ) == sorted(OUTPUTS)
    npz = Tracks.load_npz(out / "tracks.npz")
    csv_ = Tracks.load_csv(out / "tracks.csv")
    assert npz.positions_xy.shape == (N_FRAMES, npz.n_points, 2) and npz.n_points > 4
    np.testing.assert_allclose(csv_.positions_xy, npz.positions_xy, atol=1e-4)
    np.testing.assert_array_equal(csv_.visible, npz.visible)
    np.testing.assert_array_equal(csv_.source_frame, npz.source_frame)
    np.testing.assert_allclose(csv_.epe_px, npz.epe_px, atol=1e-4)        # inf (no valid candidate) matches inf
    np.testing.assert_array_equal(csv_.frame_indices, npz.frame_indices)
    np.testing.assert_array_equal(npz.frame_indices, np.arange(N_FRAMES))
    # the tracks follow the true translation
    expected = npz.query_xy + (N_FRAMES - 1) * np.float32(SHIFT_XY)
    vis = npz.visible[-1]
    assert vis.mean() > 0.8
    err = np.linalg.norm(npz.positions_xy[-1, vis] - expected[vis], axis=1)
    assert np.median(err) < MOTION_TOL_PX
    assert npz.meta["tracker"] == "amfst" and npz.meta["k"] == 3
    # annotated video: one frame per tracked frame, at the tracked size
    video = _read_video(out / "annotated.mp4")
    assert len(video) == N_FRAMES and video[0].shape == (H, W, 3)
    # run.json holds the parameters, latency and counts
    report = json.loads((out / "run.json").read_text())
    params = report["parameters"]
    assert (params["tracker_kind"], params["k"], params["grid"], params["flow"]) == ("amfst", 3, GRID_PX, "lk")
    assert params["tracker_config"]["tau_px"] == 1.5
    assert report["n_points"] == npz.n_points and report["n_frames"] == N_FRAMES
    assert report["per_frame"]["visible"] == npz.visible.sum(axis=1).tolist()
    assert report["per_frame"]["occluded"] == (~npz.visible).sum(axis=1).tolist()
    lat = report["latency"]["tracker_ms"]
    assert lat["n_frames"] == N_FRAMES - 1 and lat["skipped_frames"] == 0   # short clip: nothing skipped
    assert lat["median_ms"] > 0 and lat["p99_ms"] >= lat["p95_ms"] >= 0
    assert report["versions"]["opencv"] == cv.__version__
    assert "tracked" in cap.out


def test_sbs_with_calibration_rectifies(clips, tmp_path, capsys):
    out = tmp_path / "out"
    rc, cap = _run([clips["sbs"], "--sbs", "--calib", clips["calib"], "--grid", GRID_PX, "--frames", 2,
                    "--out", out, "-q"], capsys)
    assert rc == 0, cap.err
    assert cap.err == ""                                         # -q: no progress bar
    report = json.loads((out / "run.json").read_text())
    assert report["input"]["coordinates"] == "rectified left view"
    assert report["input"]["rectification"]["baseline_mm"] == pytest.approx(5.0, rel=1e-6)
    assert report["input"]["frames"]["size_wh"] == [W, H]
    assert len(_read_video(out / "annotated.mp4")) == N_FRAMES


def test_two_files_folder_and_frame_selection(clips, tmp_path, capsys):
    rc, cap = _run([clips["mono"], "--right", clips["right"], "--grid", GRID_PX, "--out", tmp_path / "a"], capsys)
    assert rc == 0, cap.err
    params = json.loads((tmp_path / "a" / "run.json").read_text())["parameters"]
    assert (params["tracker_kind"], params["k"]) == ("amfst", 4)                  # the defaults
    rc, cap = _run([clips["folder"], "--start-frame", 2, "--end-frame", 5, "--tracker", "mfst", "--frames", 2,
                    "--grid", GRID_PX, "--out", tmp_path / "b"], capsys)
    assert rc == 0, cap.err
    tracks = Tracks.load_npz(tmp_path / "b" / "tracks.npz")
    np.testing.assert_array_equal(tracks.frame_indices, [2, 3, 4])
    assert tracks.query_frame == 2
    src = tracks.source_frame[tracks.visible]
    assert src.min() >= 2 and src.max() <= 4                    # video indices, not tracker indices
    assert len(_read_video(tmp_path / "b" / "annotated.mp4")) == 3


def test_points_file_and_features(clips, tmp_path, capsys):
    pts = tmp_path / "p.csv"
    pts.write_text("x,y\n30,30\n50.5,40\n")
    rc, cap = _run([clips["mono"], "--points", pts, "--tracker", "chain", "--out", tmp_path / "a"], capsys)
    assert rc == 0, cap.err
    tracks = Tracks.load_npz(tmp_path / "a" / "tracks.npz")
    np.testing.assert_array_equal(tracks.query_xy, [[30, 30], [50.5, 40]])
    assert json.loads((tmp_path / "a" / "run.json").read_text())["parameters"]["k"] == 1   # chain's default
    rc, cap = _run([clips["mono"], "--features", 7, "--out", tmp_path / "b"], capsys)
    assert rc == 0, cap.err
    assert Tracks.load_npz(tmp_path / "b" / "tracks.npz").n_points == 7


def test_config_file_with_flags_over_it(clips, tmp_path, capsys):
    cfg = tmp_path / "run.toml"
    cfg.write_text('tracker = "mfst"\nframes = 2\ntau_px = 3.0\ngrid = 24\n'
                   '[flow_config]\nwindow_px = 15\n[annotation]\npoint_radius_px = 2\n')
    rc, cap = _run([clips["mono"], "--config", cfg, "--tau-px", 1.0, "--out", tmp_path / "a"], capsys)
    assert rc == 0, cap.err
    params = json.loads((tmp_path / "a" / "run.json").read_text())["parameters"]
    assert (params["tracker_kind"], params["k"], params["grid"]) == ("mfst", 2, 24)
    assert params["tracker_config"]["tau_px"] == 1.0                      # the flag wins
    assert params["flow_config"]["window_px"] == 15 and params["annotation"]["point_radius_px"] == 2
    rc, cap = _run([clips["mono"], "--tracker", "amfst3:paper", "--grid", GRID_PX, "--out", tmp_path / "p"], capsys)
    assert rc == 0, cap.err
    params = json.loads((tmp_path / "p" / "run.json").read_text())["parameters"]
    assert (params["tracker_kind"], params["k"], params["variant"]) == ("amfst", 3, "paper")
    assert params["tracker_config"]["anchor"] is False                    # the paper's literal rule
    rc, cap = _run([clips["mono"], "--tracker", "amfst3", "--frames", 4, "--out", tmp_path / "q"], capsys)
    assert rc == 2 and "--tracker amfst3 fixes k = 3, but --frames is 4" in cap.err
    jcfg = tmp_path / "run.json"
    jcfg.write_text(json.dumps({"tracker": "amfst", "tau_pix": 2}))
    rc, cap = _run([clips["mono"], "--config", jcfg, "--out", tmp_path / "b"], capsys)
    assert rc == 2 and "unknown key(s) 'tau_pix'" in cap.err
    assert not (tmp_path / "b").exists()


@pytest.mark.parametrize("case,match", [
    ("missing", "does not exist"),
    ("junk", "cannot read video"),
    ("odd", "odd width"),
    ("lr_size", "differ in size"),
    ("lr_length", "differ in length"),
    ("calib_missing", "missing key(s) T"),
    ("calib_shape", "M1 must be a 3x3 matrix"),
    ("points_empty", "no rows below its header"),
    ("points_columns", "must have the header 'x,y'"),
    ("points_outside", "outside the 96x80 image"),
    ("out_file", "is a file"),
    ("tracker", "unknown tracker 'kalman'"),
    ("flow", "unknown flow backend 'nope'"),
    ("segmenter", "unknown segmenter 'nope'"),
    ("frames_amfst", "--frames 9: k for amfst must be an int in [2, 8], got 9"),
    ("frames_chain", "--frames 2: k for chain must be an int in [1, 1], got 2"),
    ("calib_mono", "--calib rectifies a stereo pair"),
    ("end_frame", "end frame 99 is beyond"),
])
def test_bad_input_exit_2_and_nothing_written(clips, tmp_path, capsys, case, match):
    out = tmp_path / "out"
    out.mkdir()
    (out / "tracks.csv").write_text("earlier run")               # must survive a failed run
    pts = tmp_path / "p.csv"
    args = [clips["mono"], "--grid", GRID_PX]
    if case == "missing":
        args[0] = tmp_path / "nope.mp4"
    elif case in ("junk", "odd"):
        args = [clips[case], "--sbs"] if case == "odd" else [clips[case]]
    elif case == "lr_size":
        args += ["--right", clips["small"]]
    elif case == "lr_length":
        args += ["--right", clips["short"]]
    elif case.startswith("calib_") and case != "calib_mono":
        args = [clips["sbs"], "--sbs", "--calib", clips[case]]
    elif case == "calib_mono":
        args += ["--calib", clips["calib"]]
    elif case.startswith("points_"):
        pts.write_text({"points_empty": "x,y\n", "points_columns": "x,y,z\n1,2,3\n",
                        "points_outside": "x,y\n10,10\n96,10\n"}[case])
        args = [clips["mono"], "--points", pts]
    elif case == "out_file":
        out = tmp_path / "afile"
        out.write_text("I am a file")
    elif case == "tracker":
        args += ["--tracker", "kalman"]
    elif case == "flow":
        args += ["--flow", "nope"]
    elif case == "segmenter":
        args += ["--segmenter", "nope"]
    elif case == "frames_amfst":
        args += ["--tracker", "amfst", "--frames", 9]
    elif case == "frames_chain":
        args += ["--tracker", "chain", "--frames", 2]
    elif case == "end_frame":
        args += ["--end-frame", 99]
    rc, cap = _run([*args, "--out", out], capsys)
    assert rc == 2, cap.err
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("amfst track: error: ") and match in lines[0], cap.err
    if case == "out_file":
        assert out.read_text() == "I am a file"
    else:
        assert sorted(os.listdir(out)) == ["tracks.csv"] and (out / "tracks.csv").read_text() == "earlier run"


def test_failure_midway_leaves_no_partial_outputs(clips, tmp_path, capsys):
    """A folder whose 4th image has another size fails while tracking: exit 2, no outputs, old files kept."""
    out = tmp_path / "out"
    earlier_run(out, {"run.json": "{}"})
    rc, cap = _run([clips["mixed"], "--grid", GRID_PX, "--out", out], capsys)
    assert rc == 2 and "mixed sizes: 0003.png is 90x80" in cap.err
    assert visible(out) == {"run.json"} and (out / "run.json").read_text() == "{}"
    # a new output folder that stays empty is removed again
    rc, cap = _run([clips["mixed"], "--grid", GRID_PX, "--out", tmp_path / "new"], capsys)
    assert rc == 2 and not (tmp_path / "new").exists()


class _FailingFlow(PyrLKFlow):
    """LK that breaks on its 4th prepared frame (a runtime error, not bad input)."""

    def __init__(self, config=None):
        super().__init__(config)
        self.prepared = 0

    def prepare(self, frame):
        self.prepared += 1
        if self.prepared == 4:
            raise RuntimeError("simulated backend crash")
        return super().prepare(frame)


def test_runtime_error_midway_exit_1_and_nothing_written(clips, tmp_path, capsys):
    FLOW_BACKENDS.register("test-failing-lk")(_FailingFlow)
    try:
        out = tmp_path / "out"
        rc, cap = _run([clips["mono"], "--grid", GRID_PX, "--flow", "test-failing-lk", "--out", out], capsys)
        assert rc == 1 and "simulated backend crash" in cap.err
        assert not out.exists()
    finally:
        FLOW_BACKENDS.unregister("test-failing-lk")  # the global registry is left as found
    assert "test-failing-lk" not in FLOW_BACKENDS


def test_onnx_dense_flow_flags(clips, tmp_path, capsys):
    """--flow onnx-dense with a tiny graph of constant flow SHIFT_XY: chain tracks move by exactly that per frame."""
    pytest.importorskip("onnx")
    from onnx_graphs import dense_flow_model, save

    model = save(dense_flow_model(u=(SHIFT_XY[0], 0.0, 0.0), v=(SHIFT_XY[1], 0.0, 0.0)), tmp_path / "flow.onnx")
    out = tmp_path / "out"
    rc, cap = _run([clips["mono"], "--grid", GRID_PX, "--tracker", "chain", "--flow", "onnx-dense",
                    "--flow-model", model, "--providers", "cpu", "--threads", 1, "--out", out], capsys)
    assert rc == 0, cap.err
    tracks = Tracks.load_npz(out / "tracks.npz")
    inside = tracks.visible[-1]
    assert inside.sum() > 4
    np.testing.assert_allclose(tracks.positions_xy[-1, inside],
                               tracks.query_xy[inside] + (N_FRAMES - 1) * np.float32(SHIFT_XY), atol=1e-3)
    params = json.loads((out / "run.json").read_text())["parameters"]
    assert params["flow_config"]["model_path"] == str(model)
    assert params["flow_config"]["session"]["intra_op_threads"] == 1
    # model flags with a backend that takes no model, and a missing model file: exit 2
    rc, cap = _run([clips["mono"], "--flow-model", model, "--out", tmp_path / "b"], capsys)
    assert rc == 2 and "--flow-model only applies to the ONNX flow backends, not to --flow lk" in cap.err
    rc, cap = _run([clips["mono"], "--flow", "onnx-dense", "--flow-model", tmp_path / "none.onnx",
                    "--out", tmp_path / "b"], capsys)
    assert rc == 2 and "does not exist" in cap.err
    assert not (tmp_path / "b").exists()


def test_latency_summary_skips_stir_warmup_only_on_long_clips():
    from amfst_cv.evaluation.run_report import latency_summary

    slow_then_fast = np.r_[np.full(15, 1.0), np.full(12, 0.010)]       # seconds per tracked frame
    long = latency_summary(slow_then_fast)
    assert (long["skipped_frames"], long["n_frames"]) == (15, 12)
    assert long["median_ms"] == pytest.approx(10.0) and long["p99_ms"] == pytest.approx(10.0)
    short = latency_summary(slow_then_fast[:20])                       # 5 would remain: count all 20
    assert (short["skipped_frames"], short["n_frames"]) == (0, 20)
    assert short["median_ms"] == pytest.approx(1000.0)
    assert latency_summary([])["median_ms"] is None


class _BoxSegmenter:
    """Test segmenter: a fixed box is the instrument; records what it was given."""

    calls: list = []

    def __init__(self, config=None):
        assert config is None

    def reset(self):
        _BoxSegmenter.calls.clear()

    def _box(self, frame):
        mask = np.zeros(frame.shape[:2], bool)
        mask[20:50, 30:70] = True
        return mask

    def init(self, frame_bgr, *, prompts=None, depth_mm=None):
        _BoxSegmenter.calls.append(("init", prompts is not None, depth_mm is not None))
        return self._box(frame_bgr)

    def segment(self, frame_bgr, *, depth_mm=None, prev_flow=None):
        _BoxSegmenter.calls.append(("segment", False, depth_mm is not None))
        return self._box(frame_bgr)


@pytest.fixture
def box_segmenter():
    """``test-box`` in the global segmenter registry for one test, removed afterwards."""
    from amfst_cv.segmentation.base import SEGMENTERS

    SEGMENTERS.register("test-box")(_BoxSegmenter)
    yield "test-box"
    SEGMENTERS.unregister("test-box")


def _in_box(q):
    return (q[:, 0] >= 30) & (q[:, 0] < 70) & (q[:, 1] >= 20) & (q[:, 1] < 50)


def test_segmenter_masks_exclude_points_and_tint_the_video(clips, tmp_path, capsys, box_segmenter):
    # a points file is kept as given, also on the instrument: those points are excluded while in the mask
    pts = tmp_path / "grid.npy"
    q = np.stack(np.meshgrid(np.arange(8.0, W - 8, GRID_PX), np.arange(8.0, H - 8, GRID_PX)), -1).reshape(-1, 2)
    np.save(pts, q)
    out = tmp_path / "f"
    rc, cap = _run([clips["mono"], "--points", pts, "--segmenter", "test-box", "--out", out], capsys)
    assert rc == 0, cap.err
    tracks = Tracks.load_npz(out / "tracks.npz")
    in_box = _in_box(q)
    assert in_box.sum() >= 2 and (~in_box).sum() >= 2
    assert not tracks.visible[1:, in_box].any()            # predictions inside the mask are excluded
    assert tracks.visible[1:, ~in_box].mean() > 0.8
    assert [c[0] for c in _BoxSegmenter.calls] == ["init"] + ["segment"] * (N_FRAMES - 1)
    assert not any(c[2] for c in _BoxSegmenter.calls)      # mono: no depth
    assert json.loads((out / "run.json").read_text())["parameters"]["segmenter"] == "test-box"
    # the mask is a translucent overlay in the annotated video
    video = _read_video(out / "annotated.mp4")
    frame = _frames()[2]
    box, rest = (slice(22, 48), slice(32, 68)), (slice(55, 80), slice(0, 96))
    # per-pixel green gain; medians, so the red point markers drawn on top do not count
    gain_box = np.median(video[2][box][..., 1].astype(float) - frame[box][..., 1])
    gain_rest = abs(np.median(video[2][rest][..., 1].astype(float) - frame[rest][..., 1]))
    expected = 0.35 * (255 - np.median(frame[box][..., 1]))   # AnnotationStyle.mask_alpha towards G = 255
    assert gain_box == pytest.approx(expected, abs=12) and gain_rest < 5
    # grid points on the frame-0 instrument are dropped, and counted in run.json
    rc, cap = _run([clips["mono"], "--grid", 8, "--segmenter", "test-box", "--out", tmp_path / "g"], capsys)
    assert rc == 0, cap.err
    kept = Tracks.load_npz(tmp_path / "g" / "tracks.npz").query_xy
    rc, cap = _run([clips["mono"], "--grid", 8, "--out", tmp_path / "h"], capsys)
    every = Tracks.load_npz(tmp_path / "h" / "tracks.npz").query_xy
    report = json.loads((tmp_path / "g" / "run.json").read_text())
    assert not _in_box(kept).any() and _in_box(every).sum() > 5
    assert report["input"]["points"]["dropped_on_instrument"] == _in_box(every).sum() == len(every) - len(kept)


def test_segmenter_on_calibrated_stereo_gets_depth_and_prompts(clips, tmp_path, capsys, box_segmenter):
    cfg = tmp_path / "sgbm.toml"
    cfg.write_text("[disparity_config]\nnum_disparities_px = 16\n")   # the 96 px wide views need few disparities
    rc, cap = _run([clips["sbs"], "--sbs", "--calib", clips["calib"], "--grid", GRID_PX, "--segmenter", "test-box",
                    "--depth-max-mm", 50, "--config", cfg, "--out", tmp_path / "out"], capsys)
    assert rc == 0, cap.err
    assert _BoxSegmenter.calls[0] == ("init", True, True)
    assert all(c[2] for c in _BoxSegmenter.calls)
    rc, cap = _run([clips["mono"], "--depth-max-mm", 50, "--out", tmp_path / "b"], capsys)
    assert rc == 2 and "--depth-max-mm only applies with a --segmenter" in cap.err


def test_staged_outputs_and_out_dir_checks(tmp_path):
    from amfst_cv.cli.common import RunFolder, check_out_dir
    from amfst_cv.errors import InputError

    out = tmp_path / "a" / "b"
    with RunFolder(check_out_dir(out)) as staged:
        staged.path("x.txt").write_text("new x")
        staged.path("y.txt").write_text("new y")
        assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == []   # nothing final yet
        staged.commit()
    assert (out / "x.txt").read_text() == "new x" and visible(out) == {"x.txt", "y.txt"}
    with pytest.raises(KeyError):
        with RunFolder(out) as staged:
            staged.path("x.txt").write_text("half")
            raise KeyError("crash before commit")
    assert (out / "x.txt").read_text() == "new x" and visible(out) == {"x.txt", "y.txt"}
    with pytest.raises(RuntimeError, match="were not written"):
        with RunFolder(out) as staged:
            staged.path("z.txt")            # staged but never written
            staged.commit()
    assert visible(out) == {"x.txt", "y.txt"}
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match="is a file"):
        check_out_dir(tmp_path / "file")
    with pytest.raises(InputError, match="cannot create output folder .* is a file"):
        check_out_dir(tmp_path / "file" / "sub")


def test_demo_epe_matrix_writes_its_picture(tmp_path):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "samples" / "demo_epe_matrix.py"
    spec = importlib.util.spec_from_file_location("demo_epe_matrix", path)
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    out = tmp_path / "epe.png"
    assert demo.main(["--frames", "12", "--points", "16", "--out", str(out)]) == 0
    img = cv.imread(str(out))
    assert img is not None and img.shape[0] > 500 and img.shape[1] > 1000


def test_sam2_segmenter_flags_and_session_flags(clips, tmp_path, capsys):
    """--sam2-encoder/--sam2-decoder reach the sam2-onnx segmenter, --threads its sessions (tiny graphs)."""
    pytest.importorskip("onnx")
    from onnx_graphs import sam2_decoder_model, sam2_encoder_model, save

    enc = save(sam2_encoder_model(), tmp_path / "enc.onnx")
    dec = save(sam2_decoder_model(), tmp_path / "dec.onnx")
    out = tmp_path / "out"
    cfg = tmp_path / "run.toml"
    cfg.write_text("[disparity_config]\nnum_disparities_px = 16\n")   # the 96 px wide views need few disparities
    rc, cap = _run([clips["sbs"], "--sbs", "--calib", clips["calib"], "--grid", GRID_PX, "--segmenter", "sam2-onnx",
                    "--sam2-encoder", enc, "--sam2-decoder", dec, "--threads", 1, "--config", cfg, "--out", out],
                   capsys)
    assert rc == 0, cap.err
    seg = json.loads((out / "run.json").read_text())["parameters"]["segmenter_config"]
    assert (seg["encoder_path"], seg["decoder_path"]) == (str(enc), str(dec))
    assert seg["session"]["intra_op_threads"] == 1
    # mono: nothing would prompt SAM2 (an empty mask on every frame), so the run is refused
    rc, cap = _run([clips["mono"], "--grid", GRID_PX, "--segmenter", "sam2-onnx", "--sam2-encoder", enc,
                    "--sam2-decoder", dec, "--out", tmp_path / "mono"], capsys)
    assert rc == 2 and "needs stereo input with --calib" in cap.err
    assert not (tmp_path / "mono").exists()
    rc, cap = _run([clips["mono"], "--threads", 2, "--out", tmp_path / "b"], capsys)
    assert rc == 2 and "--threads only applies to ONNX plug-ins" in cap.err
    rc, cap = _run([clips["mono"], "--sam2-encoder", enc, "--out", tmp_path / "b"], capsys)
    assert rc == 2 and "--sam2-encoder only applies with a --segmenter" in cap.err
    assert not (tmp_path / "b").exists()


@dataclasses.dataclass(frozen=True)
class _ConstConfig(Config):
    """Configuration of the ``test-const`` disparity backend."""

    value_px: float = 4.0


class _ConstDisparity:
    """A disparity backend from outside the package: ``value_px`` everywhere."""

    config_class = _ConstConfig
    seen: list = []

    def __init__(self, config: _ConstConfig | None = None) -> None:
        self.config = config or _ConstConfig()

    def compute(self, left_r, right_r):
        _ConstDisparity.seen.append(self.config.value_px)
        return np.full(left_r.shape[:2], self.config.value_px, np.float32)


@pytest.fixture
def const_disparity():
    from amfst_cv.stereo.disparity import DISPARITY_BACKENDS

    _ConstDisparity.seen = []
    DISPARITY_BACKENDS.register("test-const")(_ConstDisparity)
    yield "test-const"
    DISPARITY_BACKENDS.unregister("test-const")


def test_track_builds_the_disparity_through_the_library_factory(clips, tmp_path, capsys, box_segmenter,
                                                                const_disparity):
    """A registered backend, its [disparity_config] table, and the bundled ONNX model with --disparity-model."""
    cfg = tmp_path / "const.toml"
    cfg.write_text("[disparity_config]\nvalue_px = 7.5\n")
    rc, cap = _run([clips["sbs"], "--sbs", "--calib", clips["calib"], "--grid", GRID_PX, "--segmenter", "test-box",
                    "--disparity", "test-const", "--config", cfg, "--out", tmp_path / "c"], capsys)
    assert rc == 0, cap.err
    assert _ConstDisparity.seen == [7.5] * N_FRAMES       # built from the table, one depth map per frame
    cfg.write_text("[disparity_config]\nvalue = 7.5\n")
    rc, cap = _run([clips["sbs"], "--sbs", "--calib", clips["calib"], "--grid", GRID_PX, "--segmenter", "test-box",
                    "--disparity", "test-const", "--config", cfg, "--out", tmp_path / "d"], capsys)
    assert rc == 2 and "--disparity test-const: _ConstConfig: unknown key(s) 'value'" in cap.err
    # --disparity onnx: the bundled model without a file, any stereo model file with --disparity-model
    from amfst_cv.models import bundled_model

    for extra in ([], ["--disparity-model", str(bundled_model("tiny-stereo")), "--threads", 1]):
        _BoxSegmenter.calls.clear()
        out = tmp_path / f"onnx{len(extra)}"
        rc, cap = _run([clips["sbs"], "--sbs", "--calib", clips["calib"], "--grid", GRID_PX, "--segmenter",
                        "test-box", "--disparity", "onnx", *extra, "--out", out], capsys)
        assert rc == 0, cap.err
        assert all(c[2] for c in _BoxSegmenter.calls)         # every frame got depth from the model
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"not a model")
    rc, cap = _run([clips["sbs"], "--sbs", "--calib", clips["calib"], "--segmenter", "test-box", "--disparity", "onnx",
                    "--disparity-model", garbage, "--out", tmp_path / "g"], capsys)
    assert rc == 2 and "garbage.onnx" in cap.err and not (tmp_path / "g").exists()   # the file reached the backend
    rc, cap = _run([clips["mono"], "--disparity-model", str(bundled_model("tiny-stereo")), "--out",
                    tmp_path / "m"], capsys)
    assert rc == 2 and "--disparity-model computes depth for the instrument mask; it needs a --segmenter" in cap.err
    rc, cap = _run([clips["sbs"], "--sbs", "--calib", clips["calib"], "--segmenter", "test-box", "--disparity-model",
                    str(bundled_model("tiny-stereo")), "--out", tmp_path / "s"], capsys)
    assert rc == 2 and "--disparity-model does not apply to --disparity sgbm" in cap.err


def test_glob_picks_the_frames_of_a_mixed_image_folder(tmp_path, capsys):
    # the hint the image reader gives (choose with --glob) must name a flag track has
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, frame in enumerate(_frames()):
        cv.imwrite(str(folder / f"f{i:03d}_endo.png"), frame)
        cv.imwrite(str(folder / f"f{i:03d}_mask.png"), np.zeros(frame.shape[:2], np.uint8))
    out = tmp_path / "out"
    assert main(["-q", "track", str(folder), "--glob", "*_endo.png", "--grid", "16", "--no-report",
                 "--out", str(out)]) == 0
    tracks = np.load(out / "tracks.npz")
    assert tracks["positions_xy"].shape[0] == len(_frames())
    assert main(["-q", "track", str(folder), "--glob", "*_none.png", "--out", str(tmp_path / "o2")]) == 2
    assert "no image file matches --glob '*_none.png'" in capsys.readouterr().err
