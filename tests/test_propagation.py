"""Scene-motion propagation of hidden points and the motion-coherence check."""
import numpy as np

from amfst_cv.tracking.propagation import departs_from_affine, fit_scene_affine, propagate_hidden


def similarity(scale, angle_deg, shift_xy):
    a = np.deg2rad(angle_deg)
    r = scale * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return np.hstack([r, np.asarray(shift_xy, float)[:, None]])


def apply(m, p):
    return (p @ m[:, :2].T + m[:, 2]).astype(np.float32)


def test_hidden_points_follow_a_zoom_and_roll():
    rng = np.random.default_rng(1)
    prev = rng.uniform(0, 400, (200, 2)).astype(np.float32)
    m = similarity(1.02, 1.5, (3.0, -2.0))
    curr = apply(m, prev)
    hidden = rng.uniform(50, 350, (10, 2)).astype(np.float32)
    out = propagate_hidden(prev, curr, np.ones(200, bool), hidden, sigma_px=40.0, ransac_px=1.0)
    np.testing.assert_allclose(out, apply(m, hidden), atol=1e-3)


def test_local_push_is_followed_by_neighbours():
    """A local bump of +5 px in x around (200, 200), Gaussian of 40 px: hidden points inside it move with their neighbours."""
    rng = np.random.default_rng(2)
    prev = rng.uniform(0, 400, (2000, 2)).astype(np.float32)

    def push(p):
        d2 = np.square(p - 200).sum(axis=1)
        return p + np.stack([5.0 * np.exp(-d2 / (2 * 40.0 ** 2)), np.zeros(len(p))], axis=1)

    curr = push(prev).astype(np.float32)
    hidden = np.array([[200, 200], [205, 195], [390, 20]], np.float32)
    out = propagate_hidden(prev, curr, np.ones(2000, bool), hidden, sigma_px=10.0, ransac_px=1.0)
    truth = push(hidden)
    # plain affine would leave the centre ~5 px behind; the local term closes most of it
    assert np.abs(out - truth).max() < 1.0


def test_few_movers_hold_the_guess():
    hidden = np.array([[10, 10]], np.float32)
    out = propagate_hidden(np.zeros((3, 2), np.float32), np.ones((3, 2), np.float32), np.ones(3, bool), hidden,
                           sigma_px=40.0, ransac_px=1.0)
    np.testing.assert_array_equal(out, hidden)
    assert fit_scene_affine(np.zeros((2, 2), np.float32), np.zeros((2, 2), np.float32), ransac_px=1.0) == (None, None)


def test_dragged_points_are_incoherent():
    rng = np.random.default_rng(3)
    prev = rng.uniform(0, 400, (300, 2)).astype(np.float32)
    curr = apply(similarity(1.01, 0.5, (1.0, 1.0)), prev)
    dragged = np.arange(0, 300, 10)
    curr[dragged] += [6.0, 0.0]  # an instrument sliding over them
    affine, _ = fit_scene_affine(prev, curr, ransac_px=1.0)
    bad = departs_from_affine(prev, curr, affine, coherence_px=2.0)
    np.testing.assert_array_equal(np.flatnonzero(bad), dragged)


def test_residual_field_takes_more_queries_than_a_remap_map_row():
    """40 000 queries (more than OpenCV's 32767-column map limit), cost linear in points."""
    from amfst_cv.tracking.propagation import residual_field

    rng = np.random.default_rng(5)
    src = rng.uniform(0, 600, (50_000, 2)).astype(np.float32)
    res = np.tile(np.float32([[0.5, 0.25]]), (50_000, 1))
    q = rng.uniform(0, 600, (40_000, 2)).astype(np.float32)
    field, _ = residual_field(src, res, q, shape_hw=(600, 600), sigma_px=20.0)
    np.testing.assert_allclose(field, np.tile([[0.5, 0.25]], (40_000, 1)), atol=1e-3)
