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
    b, vb = track(LKConfig(levels=3, max_iterations=30), pair, guess=False)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(va, vb)
    # with a guess: exactly a single-level, 4-iteration LK
    c, vc = track(guided, pair, guess=True)
    d, vd = track(LKConfig(levels=0, max_iterations=4), pair, guess=True)
    np.testing.assert_array_equal(c, d)
    np.testing.assert_array_equal(vc, vd)
    # ... which differs from the unguided settings given the same guess (the option does something)
    e, _ = track(LKConfig(levels=3, max_iterations=30), pair, guess=True)
    assert not np.array_equal(c, e)
    # and it still converges from a guess 1.8 px off
    truth = pair[3]
    assert np.median(np.linalg.norm(c - truth, axis=1)[vc]) < 0.1


@pytest.mark.parametrize("field, value", [("guess_levels", -1), ("guess_levels", 9), ("guess_levels", True),
                                          ("guess_max_iterations", 0), ("guess_max_iterations", 2.5)])
def test_bad_guided_settings(field, value):
    with pytest.raises(ValueError, match=field):
        LKConfig(**{field: value})
