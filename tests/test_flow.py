"""LK and DIS flow backends against known motion and the FlyingChairs truth."""
import cv2 as cv
import numpy as np
import pytest

from amfst_cv.flow import DISConfig, DISFlow, LKConfig, PyrLKFlow, available_flows, make_flow
from scenes import apply_affine, flyingchairs_case, texture, textured_points, warp_affine

SIZE = (320, 256)


@pytest.fixture(scope="module")
def scene():
    tex = texture(0.5)
    base = np.float32([[1, 0, -100], [0, 1, -100]])
    img0 = warp_affine(tex, base, SIZE)
    pts = textured_points(img0[..., 1], 200)
    return tex, base, img0, pts


@pytest.mark.parametrize("name", ["lk", "dis"])
def test_recovers_translation(scene, name):
    tex, base, img0, pts = scene
    moved = base.copy()
    moved[:, 2] += (4.5, -3.25)
    img1 = warp_affine(tex, moved, SIZE)
    flow = make_flow(name)
    out, valid = flow.track(flow.prepare(img0), flow.prepare(img1), pts)
    err = np.linalg.norm(out - (pts + [4.5, -3.25]), axis=1)
    assert valid.mean() > 0.95
    assert np.median(err[valid]) < (0.1 if name == "lk" else 0.3)
    assert err[valid].mean() < (0.3 if name == "lk" else 0.6)


@pytest.mark.parametrize("name", ["lk", "dis"])
def test_recovers_smooth_warp(scene, name):
    """A rotation of 2 degrees with 3 % zoom about the image centre: mean EPE < 0.5 px."""
    tex, base, img0, pts = scene
    c = np.array(SIZE, np.float64) / 2
    a = np.deg2rad(2.0)
    r = 1.03 * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    warp = np.hstack([r, (c - r @ c)[:, None]])
    full = np.vstack([warp, [0, 0, 1]]) @ np.vstack([base, [0, 0, 1]])
    img1 = warp_affine(tex, full[:2], SIZE)
    flow = make_flow(name)
    out, valid = flow.track(flow.prepare(img0), flow.prepare(img1), pts)
    truth = apply_affine(warp, pts)
    inner = valid & (np.abs(truth - c).max(axis=1) < 110)
    assert inner.sum() > 100
    assert np.linalg.norm(out - truth, axis=1)[inner].mean() < 0.5


def test_lk_initial_guess_reaches_large_motion(scene):
    """40 px motion with a single-level LK fails without a guess and succeeds with it."""
    tex, base, img0, pts = scene
    moved = base.copy()
    moved[:, 2] += (40.0, 0.0)
    img1 = warp_affine(tex, moved, SIZE)
    flow = PyrLKFlow(LKConfig(levels=0, window_px=15))
    f0, f1 = flow.prepare(img0), flow.prepare(img1)
    truth = pts + [40.0, 0.0]
    keep = truth[:, 0] < SIZE[0] - 10
    no_guess, v0 = flow.track(f0, f1, pts[keep])
    guessed, v1 = flow.track(f0, f1, pts[keep], init_xy=truth[keep] + 1.5)
    assert np.median(np.linalg.norm(no_guess - truth[keep], axis=1)) > 10
    assert np.median(np.linalg.norm(guessed - truth[keep], axis=1)[v1]) < 0.1


def test_lk_invalid_outside_image():
    """LK may report success (status 1) for a window that slid past the border; the backend still says invalid."""
    from scenes import texture

    img0 = cv.resize(texture(0.5), (320, 256))
    h, w = img0.shape[:2]
    shifted = np.ascontiguousarray(np.roll(img0, 6, axis=1))  # content moves 6 px to the right
    flow = PyrLKFlow(LKConfig(max_residual=None))  # isolate the image-bounds rule from the residual check
    f0, f1 = flow.prepare(img0), flow.prepare(shifted)
    p = np.array([[w - 4.0, h / 2], [w / 2, h / 2]], np.float32)   # the first lands 2 px beyond the last column
    raw, status, _ = cv.calcOpticalFlowPyrLK(f0, f1, p.reshape(-1, 1, 2), None, winSize=(15, 15), maxLevel=3)
    assert status[0, 0] == 1 and raw[0, 0, 0] > w - 1  # OpenCV alone calls it a success
    out, valid = flow.track(f0, f1, p)
    assert out.shape == (2, 2) and valid.dtype == bool
    assert not valid[0]
    assert valid[1] and abs(out[1, 0] - (w / 2 + 6)) < 0.5


@pytest.mark.parametrize("name", ["lk", "dis"])
def test_flyingchairs_against_truth(shared_data, name):
    """FlyingChairs pair (motion up to ~78 px, chairs over a photo) against its .flo truth.

    Corners on the chairs' edges straddle motion boundaries, so raw errors are
    large (median ~2.3 px). Forward-backward consistent points (FB < 1 px)
    must be accurate (median EPE < 1 px, measured 0.85 LK / 0.71 DIS) and far
    better than the inconsistent ones: the premise of MFST's selection rule.
    """
    img0, img1, pts, truth = flyingchairs_case(shared_data("flyingchairs_flow_samples"))
    flow = make_flow(name, config=LKConfig(max_residual=None)) if name == "lk" else make_flow(name)
    f0, f1 = flow.prepare(img0), flow.prepare(img1)
    out, valid = flow.track(f0, f1, pts)
    back, valid_back = flow.track(f1, f0, out)
    err = np.linalg.norm(out - truth, axis=1)
    fb = np.linalg.norm(back - pts, axis=1)
    consistent = valid & valid_back & (fb < 1.0)
    inconsistent = valid & valid_back & (fb > 3.0)
    assert valid.mean() > 0.9
    assert consistent.mean() > 0.3
    assert np.median(err[consistent]) < 1.0
    assert np.median(err[inconsistent]) > 3 * np.median(err[consistent])


def test_lk_residual_check_rejects_wrong_tracks(shared_data):
    """LK's photometric residual check (max_residual, default 24) on FlyingChairs: the tracks it
    rejects are the wrong ones (measured: 56 % kept, median EPE 0.90 px kept, 22.5 px rejected)."""
    img0, img1, pts, truth = flyingchairs_case(shared_data("flyingchairs_flow_samples"))
    plain, checked = PyrLKFlow(LKConfig(max_residual=None)), PyrLKFlow()
    assert checked.config.max_residual == 24.0
    f0, f1 = plain.prepare(img0), plain.prepare(img1)
    out, valid = plain.track(f0, f1, pts)
    out2, kept = checked.track(f0, f1, pts)
    np.testing.assert_array_equal(out, out2)
    err = np.linalg.norm(out - truth, axis=1)
    rejected = valid & ~kept
    assert kept.mean() > 0.3 and rejected.mean() > 0.3
    assert np.median(err[kept]) < 1.0
    assert np.median(err[rejected]) > 10.0


def test_registry_and_config_errors():
    assert {"lk", "dis"} <= set(available_flows())
    with pytest.raises(ValueError, match="unknown flow backend 'nope'"):
        make_flow("nope")
    with pytest.raises(ValueError, match="window_px must be an odd int"):
        LKConfig(window_px=20)
    with pytest.raises(ValueError, match="unknown key"):
        LKConfig.from_dict({"windw_px": 15})
    with pytest.raises(TypeError, match="config must be an LKConfig"):
        PyrLKFlow(config=DISConfig())
    with pytest.raises(ValueError, match="preset"):
        DISFlow(DISConfig(preset="slow"))


def test_sample_bilinear_takes_more_points_than_a_remap_map_holds():
    """More than 32767 points (OpenCV's map row limit) are sampled in chunks, with the same values."""
    from amfst_cv.flow.sampling import sample_bilinear

    rng = np.random.default_rng(0)
    field = rng.random((50, 60, 2)).astype(np.float32)
    pts = (rng.random((40_000, 2)) * [59, 49]).astype(np.float32)
    out = sample_bilinear(field, pts)
    assert out.shape == (40_000, 2)
    np.testing.assert_array_equal(out[:1000], sample_bilinear(field, pts[:1000]))
    np.testing.assert_array_equal(out[-1000:], sample_bilinear(field, pts[-1000:]))
