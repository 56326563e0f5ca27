"""The LK settings of guided calls (``guess_levels``, ``guess_max_iterations``) that the benchmark targets rest on:
they apply exactly to calls given an initial guess, and only to those."""
import numpy as np
import pytest

from amfst_cv.flow import LKConfig, PyrLKFlow
from scenes import textured_points, texture, warp_affine

SIZE = (320, 256)


@pytest.fixture(scope="module")
def pair():
    tex = texture(0.5)
    base = np.float32([[1, 0, -100], [0, 1, -100]])
    moved = base.copy()
    moved[:, 2] += (6.0, -4.0)
    img0, img1 = warp_affine(tex, base, SIZE), warp_affine(tex, moved, SIZE)
    pts = textured_points(img0[..., 1], 120)
    return img0, img1, pts, pts + np.float32([6.0, -4.0])


def track(config, pair, guess):
    img0, img1, pts, truth = pair
    flow = PyrLKFlow(config)
    init = truth + np.float32([1.5, -1.0]) if guess else None
    return flow.track(flow.prepare(img0), flow.prepare(img1), pts, init_xy=init)


def test_guided_settings_apply_to_guided_calls_only(pair):
    guided = LKConfig(levels=3, max_iterations=30, guess_levels=0, guess_max_iterations=4)
    # without a guess: exactly the unguided settings
    a, va = track(guided, pair, guess=False)
    b, vb = track(LKConfig(levels=3, max_iterations=30, guess_levels=None, guess_max_iterations=None), pair,
                  guess=False)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(va, vb)
    # with a guess: exactly a single-level, 4-iteration LK
    c, vc = track(guided, pair, guess=True)
    d, vd = track(LKConfig(levels=0, max_iterations=4, guess_levels=None, guess_max_iterations=None), pair,
                  guess=True)
    np.testing.assert_array_equal(c, d)
    np.testing.assert_array_equal(vc, vd)
    # ... which differs from the unguided settings given the same guess (the option does something)
    e, _ = track(LKConfig(levels=3, max_iterations=30, guess_levels=None, guess_max_iterations=None), pair,
                 guess=True)
    assert not np.array_equal(c, e)
    # and it still converges from a guess 1.8 px off
    truth = pair[3]
    assert np.median(np.linalg.norm(c - truth, axis=1)[vc]) < 0.1


@pytest.mark.parametrize("field, value", [("guess_levels", -1), ("guess_levels", 9), ("guess_levels", True),
                                          ("guess_max_iterations", 0), ("guess_max_iterations", 2.5)])
def test_bad_guided_settings(field, value):
    with pytest.raises(ValueError, match=field):
        LKConfig(**{field: value})


def test_normalized_preprocessing_exact_and_downsampled(pair):
    import cv2 as cv

    img0 = pair[0]
    grey = cv.cvtColor(img0, cv.COLOR_BGR2GRAY)
    # the module's formula written plainly: 128 + gain * hp / sqrt(G * hp^2 + 25), hp = g - G * g
    g = grey.astype(np.float32)
    hp = g - cv.GaussianBlur(g, (0, 0), 8.0)
    plain = np.clip(128.0 + 40.0 * hp / np.sqrt(cv.GaussianBlur(hp * hp, (0, 0), 8.0) + 25.0), 0, 255).astype(np.uint8)
    exact = PyrLKFlow(LKConfig(preprocess="normalized", norm_downsample=1)).prepare(img0)
    np.testing.assert_array_equal(exact, plain)  # the in-place evaluation keeps every bit
    fast = PyrLKFlow(LKConfig(preprocess="normalized", norm_downsample=2)).prepare(img0)
    diff = np.abs(fast.astype(int) - plain.astype(int))
    assert 0 < diff.mean() < 0.5 and np.percentile(diff, 99) <= 4


def test_bad_norm_downsample():
    with pytest.raises(ValueError, match="norm_downsample"):
        LKConfig(norm_downsample=0)
