"""TAP-Vid input through ``amfst eval``: border points are valid, bad files give one-line exit-2 messages."""
from __future__ import annotations

import json
import pickle

import numpy as np

from amfst_cv.cli import main
from amfst_cv.evaluation.tapvid import tapvid_to_tracks

H = W = 48


def _pickle(path, points, n_frames=6, seed=0):
    rng = np.random.default_rng(seed)
    video = rng.integers(0, 255, (n_frames, H, W, 3), dtype=np.uint8)
    occluded = np.zeros(points.shape[:2], bool)
    path.write_bytes(pickle.dumps({"clip": {"video": video, "points": points, "occluded": occluded}}))
    return path


def _border_points(n_frames=6):
    """Three points on the border (u = 0, v = 1, the corner (1, 0)) and one inside, all visible."""
    pts = np.full((4, n_frames, 2), 0.5, np.float32)
    pts[0, :, 0] = 0.0
    pts[1, :, 1] = 1.0
    pts[2] = [1.0, 0.0]
    return pts


def test_points_on_the_image_border_are_valid_queries(tmp_path, capsys):
    pkl = _pickle(tmp_path / "border.pkl", _border_points())
    out = tmp_path / "out"
    assert main(["eval", str(pkl), "--trackers", "chain", "--query-mode", "first", "--out", str(out)]) == 0
    capsys.readouterr()
    res = json.loads((out / "results.json").read_text())["tapvid"]["first"]["chain"]
    assert 0.0 <= res["average_jaccard"] <= 1.0


def test_the_converter_puts_border_points_on_the_border_pixel_centres():
    pos, _ = tapvid_to_tracks(_border_points(2), np.zeros((4, 2), bool), (H, W))
    np.testing.assert_allclose(pos[0], [[0, 23.5], [23.5, H - 1], [W - 1, 0], [23.5, 23.5]], atol=1e-5)
    # out-of-frame points (TAP-Vid marks them occluded) are not moved
    far, _ = tapvid_to_tracks(np.array([[[1.5, -0.25]]], np.float32), np.ones((1, 1), bool), (H, W))
    np.testing.assert_allclose(far[0, 0], [1.5 * W - 0.5, -0.25 * H - 0.5], atol=1e-5)


def test_an_empty_pickle_is_a_one_line_input_error(tmp_path, capsys):
    pkl = tmp_path / "empty.pkl"
    pkl.write_bytes(pickle.dumps({}))
    assert main(["eval", str(pkl), "--trackers", "chain", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "empty.pkl: the TAP-Vid pickle holds no video (an empty dict)" in err and len(err.splitlines()) == 1


def test_pixel_coordinates_are_named_as_such(tmp_path, capsys):
    pts = _border_points() * np.float32(200)  # pixels where normalised coordinates belong
    pkl = _pickle(tmp_path / "pixels.pkl", pts)
    assert main(["eval", str(pkl), "--trackers", "chain", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "TAP-Vid points are normalised to [0, 1]" in err and "values up to 200 look like pixels" in err


def test_a_metric_no_query_could_score_prints_n_a_and_is_null_in_results_json(tmp_path, capsys):
    pts = np.full((2, 6, 2), 0.5, np.float32)
    pkl = tmp_path / "hidden.pkl"
    rng = np.random.default_rng(0)
    pkl.write_bytes(pickle.dumps({"clip": {"video": rng.integers(0, 255, (6, H, W, 3), dtype=np.uint8),
                                           "points": pts, "occluded": np.ones((2, 6), bool)}}))  # never visible
    out = tmp_path / "out"
    assert main(["eval", str(pkl), "--trackers", "chain", "--query-mode", "first", "--out", str(out)]) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("first "))
    assert line.split()[2:] == ["n/a"] * 3 and "nan" not in line
    text = (out / "results.json").read_text()
    assert "NaN" not in text and json.loads(text)["tapvid"]["first"]["chain"]["average_jaccard"] is None
