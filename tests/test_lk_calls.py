"""``tools/lk_calls.py``: every LK call of the step is counted under its role, and OpenCV is left as it was."""
import re

import cv2 as cv
import pytest

from tool_modules import load_tool


@pytest.fixture
def tool():
    return load_tool("lk_calls")


def _row(out: str, part: str) -> list[str]:
    line = next(line for line in out.splitlines() if line.startswith(f"| {part} |"))
    return [cell.strip() for cell in line.strip("|").split("|")]


def test_amfst4_makes_eight_narrow_calls_a_frame_and_two_for_the_corners(tool, capsys):
    original = cv.calcOpticalFlowPyrLK
    assert tool.main(["--frames", "19", "--skip", "15"]) == 0
    assert cv.calcOpticalFlowPyrLK is original
    out = capsys.readouterr().out
    # k = 4 candidates tracked forward and back; the global motion's corners forward and back
    assert float(_row(out, "LK: narrow search")[1]) == pytest.approx(8.0)
    assert float(_row(out, "LK: global motion corners")[1]) == pytest.approx(2.0)
    assert "LK: other" not in out
    step = float(_row(out, "the step (median)")[3])
    parts = [float(_row(out, part)[3]) for part in ("LK: narrow search", "LK: global motion corners")]
    assert 0 < sum(parts) < step


def test_the_chain_makes_one_narrow_call_a_frame(tool, capsys):
    assert tool.main(["--tracker", "chain", "--k", "1", "--frames", "19", "--skip", "15"]) == 0
    out = capsys.readouterr().out
    # one candidate, t-1, forward only (the plain chain has no backward track)
    assert float(_row(out, "LK: narrow search")[1]) == pytest.approx(1.0)
    assert re.search(r"frames 16-18", out)


def test_fine_passes_show_as_fine_searches(tool, capsys):
    assert tool.main(["--frames", "19", "--skip", "15", "--set", "fine_passes=both"]) == 0
    out = capsys.readouterr().out
    # each of the 4 candidates fine forward and back; the narrow searches only for the points that fail
    assert float(_row(out, "LK: fine search")[1]) == pytest.approx(8.0)
    assert float(_row(out, "LK: fine search")[2]) > float(_row(out, "LK: narrow search")[2])


def test_too_few_frames_are_refused(tool):
    with pytest.raises(SystemExit, match="need at least --skip"):
        tool.main(["--frames", "10"])


def test_a_video_folder_is_read_with_a_grid_of_points(tool, capsys, tmp_path):
    from amfst_cv.synth import SynthConfig, SyntheticClip

    for i, frame in enumerate(SyntheticClip(SynthConfig(seed=3, n_frames=19)).frames()):
        assert cv.imwrite(str(tmp_path / f"{i:03d}.png"), frame)
    assert tool.main(["--video", str(tmp_path), "--grid", "64", "--frames", "19", "--skip", "15"]) == 0
    out = capsys.readouterr().out
    # a 64 px grid over 640x512 (points from 32 px in, OpenCV's lk_track convention)
    assert re.search(r"grid 64 px, 640x512, 80 points \(\d+ hidden at the median\)", out)
    assert float(_row(out, "LK: narrow search")[1]) == pytest.approx(8.0)


def test_a_video_too_short_is_refused(tool, tmp_path):
    from amfst_cv.synth import SynthConfig, SyntheticClip

    for i, frame in enumerate(SyntheticClip(SynthConfig(seed=3, n_frames=5)).frames()):
        assert cv.imwrite(str(tmp_path / f"{i:03d}.png"), frame)
    with pytest.raises(SystemExit, match="5 frames, need at least"):
        tool.main(["--video", str(tmp_path)])
