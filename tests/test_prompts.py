"""Depth threshold and K-medoids prompt points."""
from __future__ import annotations

import numpy as np
import pytest

from amfst_cv.segmentation.prompts import (PromptConfig, depth_prompts, kmedoids_centres, mask_prompts,
                                           otsu_depth_threshold)


def _depth_scene(seed: int, *, with_tool: bool = True):
    """Tissue slanting 90 -> 110 mm with noise, a 50 mm instrument bar, 5 % invalid pixels."""
    rng = np.random.default_rng(seed)
    h, w = 120, 160
    depth = np.linspace(90.0, 110.0, w, dtype=np.float32)[None, :].repeat(h, 0)
    depth += rng.normal(0, 1.0, (h, w)).astype(np.float32)
    tool = np.zeros((h, w), bool)
    if with_tool:
        tool[40:60, 20:140] = True
        depth[tool] = 50.0 + rng.normal(0, 1.0, tool.sum())
    depth[rng.random((h, w)) < 0.05] = np.nan
    return depth, tool


def test_automatic_threshold_separates_the_instrument():
    depth, tool = _depth_scene(0)
    prompts = depth_prompts(depth, config=PromptConfig(n_positive=3, n_negative=2))
    assert prompts.automatic
    assert 55.0 < prompts.threshold_mm < 88.0  # between the classes (50 and 90-110 mm)
    inter = np.logical_and(prompts.near_mask, tool).sum()
    union = np.logical_or(prompts.near_mask, tool).sum()
    assert inter / union > 0.9  # NaN holes inside the bar are lost, the opening removes speckle
    assert prompts.positive_xy.shape == (3, 2) and prompts.positive_xy.dtype == np.float32
    xs, ys = prompts.positive_xy[:, 0].astype(int), prompts.positive_xy[:, 1].astype(int)
    assert tool[ys, xs].all()  # medoids are instrument pixels
    assert prompts.negative_xy.shape == (2, 2)
    assert not tool[prompts.negative_xy[:, 1].astype(int), prompts.negative_xy[:, 0].astype(int)].any()
    pts, labels = prompts.points_and_labels()
    assert pts.shape == (5, 2) and labels.tolist() == [1, 1, 1, 0, 0]


def test_medoids_spread_along_the_bar():
    depth, _ = _depth_scene(1)
    prompts = depth_prompts(depth, config=PromptConfig(n_positive=3, n_negative=0))
    xs = np.sort(prompts.positive_xy[:, 0])
    # three medoids of a 120 px bar sit near its sixths: 40, 80, 120 (+-10 px)
    np.testing.assert_allclose(xs, [40, 80, 120], atol=10)


def test_no_instrument_gives_no_prompts():
    depth, _ = _depth_scene(2, with_tool=False)
    prompts = depth_prompts(depth)
    assert prompts.empty and np.isnan(prompts.threshold_mm) and not prompts.near_mask.any()


def test_explicit_threshold():
    depth, tool = _depth_scene(3)
    prompts = depth_prompts(depth, config=PromptConfig(depth_max_mm=70.0, n_negative=0))
    assert not prompts.automatic and prompts.threshold_mm == 70.0
    assert prompts.near_mask[tool].mean() > 0.9
    assert not prompts.near_mask[~tool].any()


def test_otsu_and_kmedoids_pure():
    rng = np.random.default_rng(4)
    depth = np.concatenate([rng.normal(40, 2, 1000), rng.normal(100, 5, 3000)]).astype(np.float32)[None, :]
    t = otsu_depth_threshold(depth)
    assert 48.0 < t < 85.0
    assert np.isnan(otsu_depth_threshold(np.full((5, 5), np.nan, np.float32)))
    pts = np.array([[0, 0], [1, 0], [0, 1], [100, 100], [101, 100], [100, 101]], np.float32)
    centres = kmedoids_centres(pts, 2, seed=0)
    assert centres.tolist() in ([[0, 0], [100, 100]], [[0, 0], [101, 100]], [[1, 0], [100, 100]],
                                [[0, 1], [100, 100]], [[1, 0], [101, 100]], [[0, 1], [100, 101]],
                                [[0, 0], [100, 101]], [[1, 0], [100, 101]], [[0, 1], [101, 100]])
    np.testing.assert_array_equal(kmedoids_centres(pts, 2, seed=0), centres)  # seeded: deterministic
    mask = np.zeros((10, 10), bool)
    mask[2:4, 2:4] = True
    assert mask_prompts(mask, 1).shape == (1, 2)
    assert mask_prompts(np.zeros((4, 4), bool), 2).shape == (0, 2)


def test_validation():
    with pytest.raises(ValueError, match="n_positive"):
        PromptConfig(n_positive=0)
    with pytest.raises(ValueError, match="depth_mm must be a float"):
        depth_prompts(np.zeros((4, 4), np.uint8))


def test_slanted_tissue_without_a_valley_gives_no_prompts():
    """Tissue from 40 to 150 mm (one broad mode, like the SurgT sample): Otsu splits it, the checks reject it."""
    rng = np.random.default_rng(5)
    depth = np.linspace(40.0, 150.0, 200, dtype=np.float32)[None, :].repeat(100, 0)
    depth += rng.normal(0, 1.0, depth.shape).astype(np.float32)
    assert np.isnan(otsu_depth_threshold(depth))
    relaxed = dict(min_depth_gap_ratio=0.0, max_near_fraction=1.0)
    assert np.isnan(otsu_depth_threshold(depth, **relaxed))  # the valley test alone rejects it
    assert np.isfinite(otsu_depth_threshold(depth, max_valley_ratio=1.0, **relaxed))  # the split itself exists
    assert np.isnan(otsu_depth_threshold(depth, max_valley_ratio=1.0, min_depth_gap_ratio=0.0))  # near half: too big
    assert depth_prompts(depth).empty
