"""tools/eval_hard_v1.py: the end-of-clip shares beside hard_v1's own scores (a fake scorer stands in)."""
from __future__ import annotations

import numpy as np
import pytest

from tool_modules import load_tool


@pytest.fixture(scope="module")
def tool():
    return load_tool("eval_hard_v1")


def _fake_score(pred_xy, pred_vis, gt_xy, gt_occ):
    """hard_v1's scorer's keys, with values that this test does not read."""
    block = {"d_avg": 0.0, "mee": 0.0}
    return {"end_all": block, "end_once_occluded": block, "occluded_flagged_pct": 0.0}


def test_false_hidden_splits_by_place_and_wrong_visible_points_are_counted(tool):
    # 5 points visible in the truth at the last frame (the sixth is occluded there), 2 frames
    gt_xy = np.zeros((2, 6, 2))
    gt_occ = np.zeros((2, 6), bool)
    gt_occ[-1, 5] = True
    off_px = np.array([0.5, 20.0, 1.0, 30.0, 3.0, 50.0])  # reported position's distance from the truth
    pos_xy = gt_xy.copy()
    pos_xy[-1, :, 0] = off_px
    visible = np.ones((2, 6), bool)
    visible[-1] = [True, True, False, False, True, False]
    out = tool.end_scores(_fake_score, pos_xy.astype(np.float32), visible, gt_xy, gt_occ)
    assert tool.WRONG_PX == 8.0
    assert out["end_false_hidden_pct"] == pytest.approx(40.0)  # points 2 and 3 of 5
    assert out["end_hidden_right_pct"] == pytest.approx(20.0)  # point 2: hidden 1 px from the truth
    assert out["end_wrong_visible_pct"] == pytest.approx(20.0)  # point 1: visible 20 px off
