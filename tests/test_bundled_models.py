"""The package's own trained models (amfst_cv/models): real onnxruntime inference on the shipped files.

Tolerances are the model cards' measured numbers with a margin; each test fails if the plug-in stops
using the bundled file, feeds it wrongly (colour order, padding, the guess) or the file changes.
"""
from __future__ import annotations

import dataclasses
import json

import cv2 as cv
import numpy as np
import pytest

from amfst_cv import pipeline
from amfst_cv.cli import main
from amfst_cv.evaluation.track_metrics import track_metrics
from amfst_cv.flow import make_flow
from amfst_cv.flow.base import preferred_workers
from amfst_cv.flow.lk import LKConfig, PyrLKFlow
from amfst_cv.flow.onnx_sparse import OnnxSparseConfig, OnnxSparseFlow
from amfst_cv.models import BUNDLED, MODELS_DIR, bundled_model
from amfst_cv.stereo.onnx_disparity import ONNXDisparity
from amfst_cv.synth import SynthConfig, SyntheticClip
from amfst_cv.tracking import make_tracker
from scenes import flyingchairs_case, texture, textured_points

KINDS = {"tiny-stereo": "stereo", "tiny-sparse-encoder": "sparse-encoder", "tiny-sparse-points": "sparse-points"}


@pytest.mark.parametrize("name", list(BUNDLED))
def test_bundled_files_pass_model_check(name, capsys):
    path = bundled_model(name)
    assert path.parent == MODELS_DIR and path.stat().st_size < 5 * 2**20  # "a few MB" at most
    assert (MODELS_DIR / ("tiny_stereo.md" if "stereo" in name else "tiny_sparse.md")).is_file()  # model card
    assert main(["model", "check", str(path), "--kind", KINDS[name]]) == 0, capsys.readouterr().err


def _shifted_pair(shift_px: int):
    tex = texture(0.5)[:256, :400]
    left = np.ascontiguousarray(tex[:, 64:-shift_px] if shift_px else tex[:, 64:])
    right = np.ascontiguousarray(tex[:, 64 + shift_px:])  # right(x - d) = left(x)
    return left, right


def test_tiny_stereo_is_the_default_and_recovers_a_known_shift():
    backend = ONNXDisparity()
    assert backend.config.model_path == str(bundled_model("tiny-stereo"))
    left, right = _shifted_pair(17)
    disp = backend.compute(left, right)
    inner = disp[16:-16, 48:-16]
    assert np.isfinite(inner).mean() > 0.95
    assert np.median(np.abs(inner - 17)) < 0.5
    flipped = backend.compute(left[:, :, ::-1].copy(), right[:, :, ::-1].copy())  # BGR vs RGB: same geometry
    assert np.median(np.abs(flipped[16:-16, 48:-16] - 17)) < 0.5


def test_tiny_stereo_on_middlebury(shared_data):
    folder = shared_data("middlebury2014_motorcycle_quarter")
    left = cv.imread(str(folder / "motorcycle_left.png"))
    right = cv.imread(str(folder / "motorcycle_right.png"))
    gt = np.load(folder / "motorcycle_disp.npz")["arr_0"]
    disp = ONNXDisparity().compute(left, right)
    ok = np.isfinite(gt) & np.isfinite(disp)
    err = np.abs(disp[ok] - gt[ok])
    coverage = ok.sum() / np.isfinite(gt).sum()
    # measured 92.6 %: the unclear matches and those the right view contradicts are NaN
    assert 0.90 < coverage < 0.95
    assert err.mean() <= 2.0  # measured 1.77 px over the pixels it returns (SGBM: 1.44 px over its 80 %)


def test_tiny_stereo_left_right_check_invalidates_pixels_with_no_match():
    # the left view's first 17 columns show what the right view never saw: the right view's winner
    # there points elsewhere (or the match falls off the image), so the left-right check makes them NaN;
    # without the check (the file before it) 1 % of them were
    left, right = _shifted_pair(17)
    disp = ONNXDisparity().compute(left, right)
    assert np.isnan(disp[:, :12]).mean() > 0.9
    assert np.isfinite(disp[16:-16, 48:-16]).mean() > 0.95


def _translated_texture(shift_xy, n_points: int):
    """A 320x256 texture crop, the same crop translated by ``shift_xy`` (bilinear, reflected border), textured points.

    Returns ``img0, img1, pts, shift`` (``pts`` (N, 2) float32 in ``img0``; ``shift`` float32 (2,)).
    """
    img0 = np.ascontiguousarray(texture(0.5)[40:296, 40:360])
    shift = np.float32(shift_xy)
    img1 = cv.warpAffine(img0, np.float32([[1, 0, shift[0]], [0, 1, shift[1]]]), (320, 256),
                         flags=cv.INTER_LINEAR, borderMode=cv.BORDER_REFLECT)
    pts = textured_points(cv.cvtColor(img0, cv.COLOR_BGR2GRAY), n_points, margin_px=32)
    return img0, img1, pts, shift


def _zoomed_rolled_texture(roll_deg: float, zoom: float):
    """A 320x256 texture crop, the crop rolled and zoomed about its centre by ``M``, textured points.

    Returns ``img0, img1, matrix, pts, target`` (``matrix`` (3, 3) float64 ``M``; ``pts`` (N, 2)
    float32 in ``img0``; ``target`` their images ``M pts`` in ``img1``).
    """
    img0 = np.ascontiguousarray(texture(0.5)[40:296, 40:360])
    matrix = np.vstack([cv.getRotationMatrix2D((160, 128), roll_deg, zoom), [0, 0, 1]])
    img1 = cv.warpPerspective(img0, matrix, (320, 256), flags=cv.INTER_LINEAR, borderMode=cv.BORDER_REFLECT)
    pts = textured_points(cv.cvtColor(img0, cv.COLOR_BGR2GRAY), 60, margin_px=80)
    target = cv.perspectiveTransform(pts.reshape(-1, 1, 2).astype(np.float64), matrix).reshape(-1, 2).astype(np.float32)
    return img0, img1, matrix, pts, target


def test_bundled_point_graph_is_the_lean_export():
    """The point graph runs several times a frame on a few hundred points, where its node count sets its time.

    The lean export (``tools/train/nets.py``, model card) has no batch axis, so each of the head's 12
    ``Linear`` layers is one ``Gemm``; the first export of the same weights had 3-D ``MatMul`` layers and
    1258 nodes.
    """
    import onnx

    graph = onnx.load(str(bundled_model("tiny-sparse-points"))).graph
    ops = [node.op_type for node in graph.node]
    assert ops.count("Gemm") == 12
    assert len(ops) < 1000, len(ops)


def test_onnx_sparse_defaults_to_the_bundled_pair_and_uses_the_guess():
    bundled = OnnxSparseFlow().config
    assert bundled.encoder_path == str(bundled_model("tiny-sparse-encoder"))
    assert (bundled.refine, bundled.min_confidence) == ("lk+guess", 0.0)   # "auto" and None, for the bundled pair
    flow = OnnxSparseFlow(config=OnnxSparseConfig(refine="none"))   # the network alone
    assert flow._init_input == "init_points"
    img0, img1, pts, shift = _translated_texture([4.3, -2.6], 200)
    f0, f1 = flow.prepare(img0), flow.prepare(img1)
    out, valid = flow.track(f0, f1, pts)
    err = np.linalg.norm(out - (pts + shift), axis=1)
    assert valid.mean() > 0.8 and np.median(err) < 0.6  # measured median 0.37 px (LK: 0.05)
    # a 40 px jump is beyond the coarse window from the source position, but not from a good guess
    far = np.float32([[1, 0, 40.0], [0, 1, 0]])
    img2 = cv.warpAffine(img0, far, (320, 256), flags=cv.INTER_LINEAR, borderMode=cv.BORDER_REFLECT)
    f2 = flow.prepare(img2)
    inner = pts[(pts[:, 0] < 260)]
    guessed, _ = flow.track(f0, f2, inner, inner + np.float32([39.0, 1.0]))
    blind, _ = flow.track(f0, f2, inner)
    truth = inner + np.float32([40.0, 0.0])
    assert np.median(np.linalg.norm(guessed - truth, axis=1)) < 0.5
    assert np.median(np.linalg.norm(blind - truth, axis=1)) > np.median(np.linalg.norm(guessed - truth, axis=1))
    assert flow.encoder_runs == 3


def test_onnx_sparse_lk_refine_adds_lk_precision_to_the_learned_match():
    """refine='lk': the network finds a 12 px match blind, LK's guided call polishes it to LK's precision."""
    img0, img1, pts, shift = _translated_texture([12.3, -5.6], 200)
    pts = pts[pts[:, 0] < 280]
    truth = pts + shift
    errors = {}
    for refine in ("none", "lk"):
        flow = make_flow("onnx-sparse", config=OnnxSparseConfig(refine=refine))
        out, valid = flow.track(flow.prepare(img0), flow.prepare(img1), pts)
        errors[refine] = float(np.median(np.linalg.norm(out[valid] - truth[valid], axis=1)))
        assert valid.mean() > 0.8
    lk = PyrLKFlow()
    guided, _ = lk.track(lk.prepare(img0), lk.prepare(img1), pts, init_xy=pts)  # the polish alone, from the source
    assert errors["none"] > 0.2 and errors["lk"] < 0.1, errors   # measured 0.37 px and 0.03 px
    assert np.median(np.linalg.norm(guided - truth, axis=1)) > 2.0


def test_onnx_sparse_polish_runs_on_the_pyramid_levels_it_is_given():
    """``refine_levels`` is the polishing call's pyramid (default 0): from 6 px off only a coarser level reaches."""
    img0, img1, pts, shift = _translated_texture([3.0, -1.0], 100)
    truth = pts + shift
    answers = truth + np.float32([6.0, 0.0])  # as if the model had answered 6 px off
    recovered = {}
    for levels in (0, 1):
        # refine_max_px 20: every polish is kept, so the test sees where LK itself ends
        flow = make_flow("onnx-sparse", config=OnnxSparseConfig(refine="lk", refine_levels=levels, refine_max_px=20.0))
        polished, _, _ = flow._polish(flow.prepare(img0), flow.prepare(img1), pts, answers, np.ones(len(pts), bool))
        recovered[levels] = float(np.mean(np.linalg.norm(polished - truth, axis=1) < 0.1))
    assert recovered[0] < 0.5 < 0.9 < recovered[1], recovered  # measured 0.06 and 0.99
    assert OnnxSparseConfig().refine_levels == 0
    with pytest.raises(ValueError, match="refine_levels"):
        OnnxSparseConfig(refine_levels=-1)


def test_onnx_sparse_lk_plus_guess_keeps_the_lower_residual_of_the_polish_and_lk_from_the_guess():
    """refine='lk+guess' (the bundled default): per point the polish or LK's own answer, whichever fits better."""
    img0, img1, pts, shift = _translated_texture([7.3, -3.6], 300)
    pts = pts[pts[:, 0] < 280]
    truth = pts + shift
    guess = (truth + np.random.default_rng(1).normal(0.0, 6.0, truth.shape)).astype(np.float32)
    answers = {}
    for refine in ("lk", "lk+guess"):
        # no gate: every point gets both hypotheses (the gate has its own test below)
        flow = make_flow("onnx-sparse", config=OnnxSparseConfig(refine=refine, gate_residual=None))
        answers[refine] = flow.track(flow.prepare(img0), flow.prepare(img1), pts, guess)
    assert OnnxSparseFlow().config.refine == "lk+guess"
    lk = PyrLKFlow()
    own, own_ok, _ = lk.track_with_residual(lk.prepare(img0), lk.prepare(img1), pts, guess)
    out, valid = answers["lk+guess"]
    from_guess = np.all(out == own, axis=1) & own_ok
    from_polish = np.all(out == answers["lk"][0], axis=1)
    assert valid.all() and (from_guess | from_polish).all()
    assert 0.2 < from_guess.mean() < 0.8, from_guess.mean()  # both hypotheses win somewhere (measured 0.45)

    def share_within(xy, ok):
        return float(np.mean(ok & (np.linalg.norm(xy - truth, axis=1) < 0.1)))

    scores = {"polish": share_within(*answers["lk"]), "guess": share_within(own, own_ok),
              "both": share_within(out, valid)}
    assert scores["both"] >= max(scores["polish"], scores["guess"]), scores  # measured 0.97, 0.83, 0.97


def test_onnx_sparse_gate_asks_the_network_only_where_lk_fits_badly():
    """``gate_residual``: LK's own answer stands where it fits; the point graph sees only the other points."""
    img0, img1, pts, shift = _translated_texture([7.3, -3.6], 300)
    guess = (pts + shift + np.random.default_rng(1).normal(0.0, 6.0, pts.shape)).astype(np.float32)
    flow = make_flow("onnx-sparse")
    gate = flow.config.gate_residual
    assert gate == 20.0 and flow.supports_wide_search
    seen = []
    run = flow.points.run
    flow.points.run = lambda names, feed: seen.append(len(feed[flow._points_input])) or run(names, feed)
    out, valid = flow.track(flow.prepare(img0), flow.prepare(img1), pts, guess)
    lk = PyrLKFlow()
    own, own_ok, own_res = lk.track_with_residual(lk.prepare(img0), lk.prepare(img1), pts, guess)
    fits = own_ok & (own_res <= gate)
    assert 0.2 < fits.mean() < 0.95, fits.mean()  # both kinds of point are in the scene (measured 0.86)
    assert seen == [int((~fits).sum())]
    assert np.array_equal(out[fits], own[fits]) and valid[fits].all()
    # the gated points are where the network's hypothesis pays: more of them end within 0.1 px than LK's alone
    truth = pts + shift
    near = np.linalg.norm(out - truth, axis=1) < 0.1
    near_lk = own_ok & (np.linalg.norm(own - truth, axis=1) < 0.1)
    assert near[~fits].mean() > near_lk[~fits].mean() + 0.2, (near[~fits].mean(), near_lk[~fits].mean())
    with pytest.raises(ValueError, match="gate_residual must be in"):
        OnnxSparseConfig(gate_residual=-1.0)


def test_onnx_sparse_wide_search_is_lk_s_wide_call():
    """With ``lk+guess`` the tracker's wide search reaches LK's answer; other refinements refuse it."""
    img0, img1, pts, shift = _translated_texture([7.3, -3.6], 100)
    flow = make_flow("onnx-sparse", config=OnnxSparseConfig(gate_residual=255.0))  # asked only where LK fails
    f0, f1 = flow.prepare(img0), flow.prepare(img1)
    out, valid = flow.track(f0, f1, pts, pts, wide=True)
    lk = PyrLKFlow()
    own, own_ok = lk.track(lk.prepare(img0), lk.prepare(img1), pts, pts, wide=True)
    narrow, _ = lk.track(lk.prepare(img0), lk.prepare(img1), pts, pts)
    fits = valid & own_ok
    assert fits.mean() > 0.5 and np.array_equal(out[fits], own[fits])
    assert not np.array_equal(own, narrow)  # the wide call is a different call
    polish_only = make_flow("onnx-sparse", config=OnnxSparseConfig(refine="lk"))
    assert not polish_only.supports_wide_search
    with pytest.raises(ValueError, match="wide=True needs refine='lk\\+guess'"):
        polish_only.track(polish_only.prepare(img0), polish_only.prepare(img1), pts, pts, wide=True)


def test_onnx_sparse_on_flyingchairs_at_most_lk(shared_data):
    img0, img1, pts, truth = flyingchairs_case(shared_data("flyingchairs_flow_samples"))
    medians = {}
    for name, flow in (("lk", PyrLKFlow(LKConfig(max_residual=None))), ("net", make_flow("onnx-sparse"))):
        out, _ = flow.track(flow.prepare(img0), flow.prepare(img1), pts)
        medians[name] = float(np.median(np.linalg.norm(out - truth, axis=1)))
    assert medians["net"] <= medians["lk"], medians


def test_amfst_on_the_learned_flow_tracks_a_synthetic_clip():
    clip = SyntheticClip(SynthConfig.small(seed=5, n_frames=30, width_px=320, height_px=256, n_points=80))
    frames = list(clip.frames())
    scores = {}
    for flow in ("lk", "onnx-sparse"):
        pos, vis = [], []
        for r in pipeline.run(frames, clip.query_xy, make_tracker("amfst", k=4, flow=flow)):
            pos.append(r.step.positions_xy)
            vis.append(r.step.visible)
        scores[flow] = track_metrics(np.stack(pos), np.stack(vis), clip.tracks_xy, clip.occluded,
                                     (256, 320)).end_delta_avg
    assert scores["onnx-sparse"] >= scores["lk"] - 5.0, scores


def test_onnx_sparse_warps_anchors_by_the_homography():
    """The tracker's anchor warp: the kept frame re-encoded warped by M matches a view zoomed and rolled by M."""
    flow = OnnxSparseFlow()
    assert flow.supports_warp
    img0, img1, matrix, pts, target = _zoomed_rolled_texture(12.0, 1.35)
    f0, f1 = flow.prepare(img0), flow.prepare(img1)
    warped, _ = flow.track(flow.warp_features(f0, matrix), f1, target, target)
    plain, _ = flow.track(f0, f1, pts, target)  # the same guess, unwarped appearance
    err_warped = np.median(np.linalg.norm(warped - target, axis=1))
    err_plain = np.median(np.linalg.norm(plain - target, axis=1))
    assert err_warped < 0.6 and err_warped < err_plain, (err_warped, err_plain)


def test_onnx_sparse_warp_points_maps_the_points_instead_of_encoding():
    """``warp = "points"``: no encoder run; points go through the inverse warp into the anchor's own maps."""
    flow = OnnxSparseFlow(config=OnnxSparseConfig(warp="points", refine="none"))
    img0, img1, matrix, _, target = _zoomed_rolled_texture(6.0, 1.15)
    f0, f1 = flow.prepare(img0), flow.prepare(img1)
    runs = flow.encoder_runs
    warped = flow.warp_features(f0, matrix)
    assert flow.encoder_runs == runs and warped.to_maps is not None
    guess = target + np.float32([3.0, -2.0])
    unmapped = dataclasses.replace(warped, to_maps=None)  # the anchor's maps read as if they were warped
    for src, dst in ((warped, f1), (f1, warped)):  # the forward and the backward call of a warped candidate
        mapped, _ = flow.track(src, dst, target, guess)
        wrong, _ = flow.track(unmapped if src is warped else src, unmapped if dst is warped else dst, target, guess)
        err = np.median(np.linalg.norm(mapped - target, axis=1))
        assert err < 1.0 < 5.0 < np.median(np.linalg.norm(wrong - target, axis=1)), err  # measured 0.66-0.71, 8-10
    with pytest.raises(ValueError, match="warp must be one of"):
        OnnxSparseConfig(warp="features")


def test_cli_runs_the_learned_plugins_without_model_files(tmp_path, capsys):
    clip = SyntheticClip(SynthConfig.small(seed=1, n_frames=6, width_px=160, height_px=128, n_points=16))
    folder = tmp_path / "imgs"
    right = tmp_path / "right"
    folder.mkdir()
    right.mkdir()
    for t in range(clip.n_frames):
        cv.imwrite(str(folder / f"{t:03d}.png"), clip.frame(t))
        cv.imwrite(str(right / f"{t:03d}.png"), clip.right_frame(t))
    assert main(["track", str(folder), "--flow", "onnx-sparse", "--grid", "24", "--out", str(tmp_path / "t"),
                 "-q"]) == 0, capsys.readouterr().err
    assert (tmp_path / "t" / "tracks.npz").is_file()
    # run.json records the workers the tracker resolved for this backend (TrackerConfig.workers = None)
    ran = json.loads((tmp_path / "t" / "run.json").read_text())["parameters"]["tracker_config"]["workers"]
    assert ran == preferred_workers(OnnxSparseFlow)
    assert main(["depth", str(folder), "--right", str(right), "--focal-px", "200", "--baseline-mm", "4",
                 "--disparity", "onnx", "--out", str(tmp_path / "d"), "-q"]) == 0, capsys.readouterr().err
