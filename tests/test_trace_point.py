"""tools/trace_point.py: one point followed through a tracker on a small synthetic clip in hard_v1's layout."""
from __future__ import annotations

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.synth import SynthConfig, SyntheticClip
from tool_modules import load_tool


@pytest.fixture(scope="module")
def tool():
    return load_tool("trace_point")


@pytest.fixture(scope="module")
def clip_dir(tmp_path_factory):
    """Twelve frames of the project's synth (an instrument pass) as frames/, query.csv and gt.npz."""
    clip = SyntheticClip(SynthConfig(seed=3, n_frames=12, width_px=192, height_px=160, n_points=30))
    folder = tmp_path_factory.mktemp("clip")
    (folder / "frames").mkdir()
    for t, frame in enumerate(clip.frames()):
        cv.imwrite(str(folder / "frames" / f"{t:05d}.png"), frame)
    (folder / "query.csv").write_text("x,y\n" + "".join(f"{x:.4f},{y:.4f}\n" for x, y in clip.query_xy))
    np.savez(folder / "gt.npz", tracks_xy=clip.tracks_xy, occluded=clip.occluded, query_xy=clip.query_xy)
    return folder, clip


def test_trace_prints_every_candidate_and_the_decision(tool, clip_dir, capsys):
    folder, clip = clip_dir
    assert tool.main([str(folder), "--tracker", "mfst4", "--point", "5", "--frames", "3", "6"]) == 0
    lines = capsys.readouterr().out.splitlines()
    heads = [line for line in lines if line.startswith("t=")]
    assert [int(h[2:].split()[0]) for h in heads] == [3, 4, 5, 6]
    assert all("truth" in h and "error" in h for h in heads)
    assert all(h.rstrip().endswith(("visible from 0", "visible from 1", "visible from 2", "visible from 3",
                                    "visible from 4", "visible from 5", "occluded", "hidden, a candidate passed"))
               for h in heads)
    # MFST4 at frame 6 checks {0, 2, 4, 5}: one line per candidate under the frame's head
    at6 = lines[lines.index(heads[-1]) + 1:]
    assert [int(line.split()[1].rstrip(":")) for line in at6] == [0, 2, 4, 5]
    assert all(" E " in line and "score" in line and "to truth" in line for line in at6)


def test_decision_names_what_the_tracker_did(tool):
    class Step:
        visible = np.array([True, False, False])
        source_frame = np.array([7, -1, -1])
        epe_matrix = np.array([[0.2, 0.5, 3.0], [0.1, np.inf, 2.0]], np.float32)
        mask_matrix = None

    assert tool.decision(Step, 0, 1.0) == "visible from 7"
    assert tool.decision(Step, 1, 1.0) == "hidden, a candidate passed"
    assert tool.decision(Step, 2, 1.0) == "occluded"
    Step.mask_matrix = np.array([[False, True, False], [False, False, False]])
    assert tool.decision(Step, 1, 1.0) == "occluded"       # the only passing candidate is in the mask


def test_bad_arguments_end_with_a_message(tool, clip_dir, tmp_path):
    folder, _ = clip_dir
    with pytest.raises(SystemExit, match="no frames"):
        tool.main([str(tmp_path), "--point", "0", "--frames", "1", "2"])
    with pytest.raises(SystemExit, match="the clip has points 0..29"):
        tool.main([str(folder), "--point", "30", "--frames", "1", "2"])
    with pytest.raises(SystemExit, match="need 1 <= FIRST <= LAST"):
        tool.main([str(folder), "--point", "0", "--frames", "5", "2"])
    with pytest.raises(SystemExit, match="ends before frame 40"):
        tool.main([str(folder), "--point", "0", "--frames", "40", "41"])
