"""The round trip (SPEC 7.4): pure scores, the OpenCV lk_track recipe, and ``amfst roundtrip``."""
import json

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.cli import main
from amfst_cv.evaluation.roundtrip import (REFERENCE_NAME, lk_recipe_track, round_trip_scores, run_round_trip,
                                           tracker_end_fn)
from amfst_cv.io.video import AtomicVideoWriter, list_image_files

from scenes import texture, textured_points, warp_affine

SIZE_WH = (320, 256)


def _pan_clip(n_frames=8, step_px=3.0):
    img = texture(0.5)
    return [warp_affine(img, np.array([[1.0, 0, -150 + step_px * t], [0, 1.0, -100.0]]), SIZE_WH)
            for t in range(n_frames)]


def test_scores_count_every_grid_point_and_hidden_ones_as_not_returned():
    q = np.zeros((4, 2), np.float32)
    returned = np.float32([[1.0, 0.0], [3.0, 0.0], [0.0, 0.0], [7.0, 0.0]])
    far = np.array([True, True, False, True])
    back = np.array([True, True, True, False])
    r = round_trip_scores(q, far, returned, back)
    assert r["points"] == 4 and r["far_visible_pct"] == 75.0
    assert r["returned_pct"] == {"2": 25.0, "4": 50.0, "8": 50.0}
    assert r["median_return_px"] == pytest.approx(2.0)
    assert np.isnan(r["return_error_px"][2]) and np.isnan(r["return_error_px"][3])


def test_lk_recipe_follows_a_pan_and_a_lost_point_stays_lost():
    frames = _pan_clip(6, 4.0)
    grey = cv.cvtColor(frames[0], cv.COLOR_BGR2GRAY)
    q = textured_points(grey, 30, margin_px=40)
    q = np.vstack([q, [[2.0, 2.0]]]).astype(np.float32)  # a corner point that leaves the view
    end, alive = lk_recipe_track(frames, q)
    truth = q + np.float32([4.0 * 5, 0.0])
    assert alive[:-1].mean() > 0.9
    assert np.abs(end[:-1][alive[:-1]] - truth[:-1][alive[:-1]]).max() < 0.5
    # the last point left the image on the way: lost, and held at its last good position
    frames_back = _pan_clip(6, -4.0)
    _, alive_back = lk_recipe_track(frames_back, q[-1:])
    assert not alive_back[0]


def test_run_round_trip_with_a_fake_runner_and_the_reference():
    frames = _pan_clip(5, 2.0)
    grey = cv.cvtColor(frames[0], cv.COLOR_BGR2GRAY)
    q = textured_points(grey, 20, margin_px=40)

    def liar(fr, pts):  # claims every point stays put and visible
        return pts.copy(), np.ones(len(pts), bool)

    res = run_round_trip(frames, q, {"liar": liar, "amfst4": tracker_end_fn("amfst4")})
    assert set(res) == {"liar", "amfst4", REFERENCE_NAME}
    # the liar "returns" perfectly: a round trip cannot see drift that cancels both ways ...
    assert res["liar"]["returned_pct"]["2"] == 100.0
    # ... and real trackers return the grid on a plain pan
    assert res["amfst4"]["returned_pct"]["2"] > 90.0 and res[REFERENCE_NAME]["returned_pct"]["2"] > 90.0
    with pytest.raises(ValueError, match="reference"):
        run_round_trip(frames, q, {REFERENCE_NAME: liar})
    with pytest.raises(ValueError, match="at least 2 frames"):
        run_round_trip(frames[:1], q, {"liar": liar})


def _write_video(path, frames):
    with AtomicVideoWriter(path, fps=10.0, size_wh=SIZE_WH) as vw:
        for f in frames:
            vw.write(f)


def test_cli_roundtrip_writes_json_and_png(tmp_path, capsys):
    video = tmp_path / "pan.mp4"
    _write_video(video, _pan_clip(8, 3.0))
    out = tmp_path / "rt"
    rc = main(["roundtrip", str(video), "--out", str(out), "--tracker", "amfst4", "--tracker", "chain",
               "--grid", "40", "--max-frames", "6"])
    assert rc == 0
    doc = json.loads((out / "roundtrip.json").read_text())
    assert doc["frames"] == 6
    assert set(doc["trackers"]) == {"amfst4", "chain"}
    for entry in list(doc["trackers"].values()) + [doc[REFERENCE_NAME]]:
        assert set(entry["returned_pct"]) == {"2", "4", "8"}
        assert {"points", "far_visible_pct", "median_return_px"} <= set(entry)
    assert doc["trackers"]["amfst4"]["returned_pct"]["4"] > 80.0
    png = cv.imread(str(out / "roundtrip.png"))
    assert png is not None and png.shape[0] > 100
    assert "reference" in capsys.readouterr().out


def test_cli_roundtrip_bad_input_exits_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "rt"
    assert main(["roundtrip", str(tmp_path / "missing.mp4"), "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not out.exists()
    video = tmp_path / "pan.mp4"
    _write_video(video, _pan_clip(3))
    assert main(["roundtrip", str(video), "--out", str(out), "--tracker", "amfst9"]) == 2
    assert "--tracker amfst9" in capsys.readouterr().err
    assert main(["roundtrip", "", "--out", str(out)]) == 2
    assert not out.exists()


def test_image_folder_takes_the_dominant_name_pattern(tmp_path, caplog):
    img = np.zeros((8, 8, 3), np.uint8)
    for i in range(3):
        cv.imwrite(str(tmp_path / f"frame_{i}_endo.png"), img)
        cv.imwrite(str(tmp_path / f"frame_{i}_endo_mask.png"), img)
        cv.imwrite(str(tmp_path / f"frame_{i}_endo_color_mask.png"), img)
    cv.imwrite(str(tmp_path / "frame_9_endo.png"), img)
    files = list_image_files(tmp_path)
    assert [p.name for p in files] == ["frame_0_endo.png", "frame_1_endo.png", "frame_2_endo.png", "frame_9_endo.png"]
    assert "skipped 6" in caplog.text
    assert len(list_image_files(tmp_path, "*_mask.png")) == 6
    with pytest.raises(ValueError, match="no image file matches"):
        list_image_files(tmp_path, "*.jpg")
