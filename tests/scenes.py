"""Small synthetic scenes with known motion, shared by the flow and tracker tests."""
from __future__ import annotations

from pathlib import Path

import cv2 as cv
import numpy as np

TEXTURE = Path(__file__).resolve().parents[1] / "samples" / "surgt" / "texture_left0.jpg"


def texture(scale: float = 0.5) -> np.ndarray:
    """The real SurgT tissue frame, BGR uint8, resized by ``scale``."""
    img = cv.imread(str(TEXTURE), cv.IMREAD_COLOR)
    assert img is not None, TEXTURE
    return cv.resize(img, None, fx=scale, fy=scale, interpolation=cv.INTER_AREA)


def warp_affine(img: np.ndarray, matrix: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """Render ``img`` under the forward affine map ``x' = A x + b`` (2x3)."""
    return cv.warpAffine(img, matrix.astype(np.float64), size_wh, flags=cv.INTER_LINEAR, borderMode=cv.BORDER_REFLECT)


def apply_affine(matrix: np.ndarray, pts_xy: np.ndarray) -> np.ndarray:
    return (pts_xy @ matrix[:, :2].T + matrix[:, 2]).astype(np.float32)


def textured_points(grey: np.ndarray, n: int, *, margin_px: int = 24, seed: int = 0) -> np.ndarray:
    """``n`` well-textured points (Shi-Tomasi corners) away from the border, (n, 2) float32."""
    mask = np.zeros_like(grey)
    mask[margin_px:-margin_px, margin_px:-margin_px] = 255
    pts = cv.goodFeaturesToTrack(grey, n, 0.01, 6, mask=mask)
    assert pts is not None and len(pts) >= n // 2
    return pts.reshape(-1, 2).astype(np.float32)[:n]


def occluder_clip(n_frames: int = 40, size_wh=(320, 256), seed: int = 0):
    """A textured scene translating slowly, with a textured bar that sweeps across it and leaves.

    Returns
    -------
    frames : list of (H, W, 3) uint8
    masks : list of (H, W) bool (True = bar)
    shift_xy : (T, 2) float32, translation of the scene at each frame
    """
    w, h = size_wh
    tex = texture(0.5)
    rng = np.random.default_rng(seed)
    bar_tex = rng.integers(0, 255, (h, 80, 3), dtype=np.uint8)
    bar_tex = cv.GaussianBlur(bar_tex, (0, 0), 1.5)
    frames, masks, shifts = [], [], []
    for t in range(n_frames):
        shift = np.array([0.6 * t, 0.3 * t], np.float32)
        m = np.float32([[1, 0, shift[0] - 100], [0, 1, shift[1] - 100]])
        frame = warp_affine(tex, m, size_wh)
        mask = np.zeros((h, w), bool)
        # the bar enters at t = 8 from the left, crosses and leaves by t = 30
        x0 = int(-80 + (t - 8) * 22) if 8 <= t <= 30 else -1000
        if -80 < x0 < w:
            lo, hi = max(0, x0), min(w, x0 + 60)
            frame[:, lo:hi] = bar_tex[:, lo - x0:hi - x0] // 2 + 60
            mask[:, lo:hi] = True
        frames.append(frame)
        masks.append(mask)
        shifts.append(shift)
    return frames, masks, np.stack(shifts)


def read_flo(path) -> np.ndarray:
    """A Middlebury ``.flo`` file as ``(H, W, 2)`` float32 flow (u, v), pixels."""
    with open(path, "rb") as fh:
        magic = np.fromfile(fh, np.float32, 1)[0]
        assert abs(magic - 202021.25) < 1e-3
        w, h = np.fromfile(fh, np.int32, 2)
        return np.fromfile(fh, np.float32, int(w) * int(h) * 2).reshape(h, w, 2)


def flyingchairs_case(folder: Path, n_points: int = 400):
    """The FlyingChairs pair in ``folder``: ``img0, img1`` BGR, ``n_points`` corners ``(N, 2)`` and their truth."""
    img0 = cv.imread(str(folder / "0000000-img0.ppm"))
    img1 = cv.imread(str(folder / "0000000-img1.ppm"))
    gt = read_flo(folder / "0000000-gt.flo")
    pts = textured_points(cv.cvtColor(img0, cv.COLOR_BGR2GRAY), n_points, margin_px=16)
    truth = pts + gt[np.rint(pts[:, 1]).astype(int), np.rint(pts[:, 0]).astype(int)]
    return img0, img1, pts, truth
