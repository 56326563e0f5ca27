"""Training data for the package's two small networks: layered scenes with exact truth.

Both networks learn from images whose truth is known by construction.

*Layered scenes.* A scene is a background plane and ``K`` foreground layers
(ellipses and polygons cut from other textures), each with its own motion.
For stereo each layer ``l`` has a disparity plane ``d_l(x, y) = a + b x + c y``
in the left view; the right view samples the layer's texture at

    x_l = (x_r + a + c y) / (1 - b),

the exact inverse of ``x_r = x_l - d_l(x_l, y)``, so occlusions and slants are
rendered, not approximated. Layers are composited back to front (larger
disparity is nearer). The left disparity truth is the front layer's plane.
For flow each layer has an affine motion ``p' = A_l p + t_l`` between the two
frames; the second frame samples each layer at ``A_l^{-1}(p' - t_l)``; a point
is occluded in the second frame when another layer covers its destination.

*Synthetic clips* (``amfst_cv.synth``): the easy and hard presets give
stereo pairs with dense disparity (instrument planes included) and tracks of
many tissue points with occlusion flags, i.e. sparse flow truth between any
two frames.

Textures are crops of real images: the bundled SurgT frame, CholecSeg8k,
Sintel and the CoTracker apple video from ``../shared/data``. The two
evaluation images (Middlebury Motorcycle, FlyingChairs) are never used.

Photometric augmentation (gain, bias, gamma, colour, blur, noise, per view)
and random crops make the nets robust to exposure differences between
views and frames. Everything draws from one ``numpy.random.Generator``, so a
seed fixes the data.
"""
from __future__ import annotations

from pathlib import Path

import cv2 as cv
import numpy as np

REPO = Path(__file__).resolve().parents[2]

#: Images never used for training: they are the evaluation pairs.
HELD_OUT = ("middlebury2014_motorcycle_quarter", "flyingchairs_flow_samples")


def load_textures(data_dir: Path | None, *, max_side_px: int = 720) -> list[np.ndarray]:
    """Real images to cut textures from, float32 BGR 0-255, longest side at most ``max_side_px``."""
    paths: list[Path] = [REPO / "samples" / "surgt" / "texture_left0.jpg"]
    images: list[np.ndarray] = []
    videos: list[Path] = [REPO / "samples" / "surgt" / "video.mp4"]
    if data_dir is not None:
        data_dir = Path(data_dir)
        paths += sorted((data_dir / "cholecseg8k_clip" / "frames").glob("*_endo.png"))[::6]
        paths += sorted((data_dir / "sintel_raft_demo_frames").glob("*.png"))
        videos.append(data_dir / "cotracker_apple_demo" / "apple.mp4")
    for p in paths:
        img = cv.imread(str(p), cv.IMREAD_COLOR)
        if img is None:
            raise FileNotFoundError(f"cannot read texture {p}")
        images.append(img)
    for v in videos:
        cap = cv.VideoCapture(str(v))
        n = int(cap.get(cv.CAP_PROP_FRAME_COUNT))
        for idx in np.linspace(0, max(n - 1, 0), 6).astype(int):
            cap.set(cv.CAP_PROP_POS_FRAMES, int(idx))
            ok, img = cap.read()
            if ok:
                images.append(img)
        cap.release()
    out = []
    for img in images:
        s = max_side_px / max(img.shape[:2])
        if s < 1:
            img = cv.resize(img, None, fx=s, fy=s, interpolation=cv.INTER_AREA)
        out.append(img.astype(np.float32))
    return out


def noise_texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Multi-scale coloured noise, float32 BGR 0-255 ``(h, w, 3)``."""
    acc = np.zeros((h, w, 3), np.float32)
    for octave in range(4):
        s = 2 ** (octave + rng.integers(0, 3))
        small = rng.random((max(2, h // s), max(2, w // s), 3), dtype=np.float32)
        acc += cv.resize(small, (w, h), interpolation=cv.INTER_CUBIC) * rng.uniform(0.3, 1.0)
    acc -= acc.min()
    acc *= 255.0 / max(float(acc.max()), 1e-3)
    return acc


def texture_crop(rng: np.random.Generator, textures: list[np.ndarray], h: int, w: int) -> np.ndarray:
    """A random ``(h, w, 3)`` float32 crop of a random texture, rescaled, flipped or noise."""
    if rng.random() < 0.15:
        return noise_texture(rng, h, w)
    tex = textures[int(rng.integers(len(textures)))]
    scale = rng.uniform(0.5, 1.6)
    th, tw = tex.shape[:2]
    need = max(h / th, w / tw) * 1.02
    scale = max(scale, need)
    img = cv.resize(tex, None, fx=scale, fy=scale, interpolation=cv.INTER_LINEAR)
    y0 = int(rng.integers(0, img.shape[0] - h + 1))
    x0 = int(rng.integers(0, img.shape[1] - w + 1))
    crop = img[y0:y0 + h, x0:x0 + w]
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    if rng.random() < 0.3:
        crop = crop[::-1]
    return np.ascontiguousarray(crop)


def random_shape_mask(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A filled ellipse or polygon, uint8 ``(h, w)`` 0/1."""
    m = np.zeros((h, w), np.uint8)
    cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    r = rng.uniform(0.08, 0.35) * min(h, w)
    if rng.random() < 0.5:
        cv.ellipse(m, (int(cx), int(cy)), (int(r), int(r * rng.uniform(0.3, 1.0))), float(rng.uniform(0, 180)),
                   0, 360, 1, -1)
    else:
        n = int(rng.integers(3, 8))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = r * rng.uniform(0.4, 1.0, n)
        pts = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], 1).astype(np.int32)
        cv.fillPoly(m, [pts], 1)
    return m


def photometric(rng: np.random.Generator, img: np.ndarray, *, strength: float = 1.0) -> np.ndarray:
    """Gain, bias, gamma, colour cast, blur and noise; uint8 BGR out."""
    x = img.astype(np.float32) / 255.0
    gamma = np.exp(rng.normal(0, 0.15 * strength))
    x = np.clip(x, 0, 1) ** gamma
    x = x * rng.uniform(1 - 0.25 * strength, 1 + 0.25 * strength) \
        * rng.uniform(1 - 0.08 * strength, 1 + 0.08 * strength, 3).astype(np.float32)
    x = x + rng.uniform(-0.08, 0.08) * strength
    if rng.random() < 0.3 * strength:
        x = cv.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.2))
    x = x + rng.normal(0, rng.uniform(0, 0.02) * strength, x.shape).astype(np.float32)
    return np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- stereo


def layered_stereo(rng: np.random.Generator, textures: list[np.ndarray], h: int, w: int, *,
                   max_disp_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A layered stereo pair: ``left, right`` uint8 BGR ``(h, w, 3)`` and left disparity float32 ``(h, w)``."""
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    d_bg = rng.uniform(0, 0.6) * max_disp_px
    layers = [(texture_crop(rng, textures, h, w), np.ones((h, w), np.uint8),
               d_bg, rng.uniform(-0.15, 0.15) * max_disp_px / w, rng.uniform(-0.15, 0.15) * max_disp_px / h)]
    for _ in range(int(rng.integers(0, 7))):
        a = rng.uniform(0, 1.0) * max_disp_px
        layers.append((texture_crop(rng, textures, h, w), random_shape_mask(rng, h, w), a,
                       rng.uniform(-0.2, 0.2) * max_disp_px / w, rng.uniform(-0.2, 0.2) * max_disp_px / h))
    layers.sort(key=lambda L: L[2])
    left = np.zeros((h, w, 3), np.float32)
    right = np.zeros((h, w, 3), np.float32)
    disp = np.zeros((h, w), np.float32)
    for k, (tex, mask, a, b, c) in enumerate(layers):
        plane = (a + b * xs + c * ys).astype(np.float32)
        sel = mask.astype(bool)
        left[sel] = tex[sel]
        disp[sel] = plane[sel]
        map_x = ((xs + a + c * ys) / (1.0 - b)).astype(np.float32)
        tex_r = cv.remap(tex, map_x, ys, cv.INTER_LINEAR, borderMode=cv.BORDER_REFLECT)
        m_r = cv.remap(mask.astype(np.float32), map_x, ys, cv.INTER_LINEAR, borderMode=cv.BORDER_CONSTANT) > 0.5
        if k == 0:  # the background covers the whole right view
            m_r[:] = True
        right[m_r] = tex_r[m_r]
    return left, right, np.maximum(disp, 0.0)


class SynthStereoBank:
    """Stereo pairs from ``amfst_cv.synth`` clips (easy and hard presets), rendered once and cropped."""

    def __init__(self, rng: np.random.Generator, *, clips: int, frames_per_clip: int) -> None:
        from amfst_cv.synth import SynthConfig, SyntheticClip
        self.pairs = []
        for k in range(clips):
            seed = int(rng.integers(1000, 10_000))
            cfg = SynthConfig.hard(seed=seed) if k % 2 else SynthConfig.default(seed=seed)
            clip = SyntheticClip(cfg)
            for t in np.linspace(0, clip.n_frames - 1, frames_per_clip).astype(int):
                self.pairs.append((clip.frame(int(t)), clip.right_frame(int(t)), clip.disparity(int(t))))

    def sample(self, rng: np.random.Generator, h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        left, right, disp = self.pairs[int(rng.integers(len(self.pairs)))]
        y0 = int(rng.integers(0, left.shape[0] - h + 1))
        x0 = int(rng.integers(0, left.shape[1] - w + 1))
        sl = (slice(y0, y0 + h), slice(x0, x0 + w))
        return left[sl].astype(np.float32), right[sl].astype(np.float32), disp[sl].astype(np.float32)


# --------------------------------------------------------------------------- sparse flow


def layered_flow(rng: np.random.Generator, textures: list[np.ndarray], h: int, w: int, *,
                 max_motion_px: float, n_points: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two frames of a layered scene with sparse truth.

    Returns
    -------
    img0, img1 : float32 BGR ``(h, w, 3)``
    src_xy : float32 ``(n, 2)`` points in ``img0``
    dst_xy : float32 ``(n, 2)`` their positions in ``img1``
    visible : bool ``(n,)`` False where another layer covers the destination or it leaves the image
    """
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)

    def motion(scale_px: float) -> np.ndarray:
        ang = rng.normal(0, 0.06)
        s = np.exp(rng.normal(0, 0.05))
        sh = rng.normal(0, 0.03, 2)
        A = np.array([[s * np.cos(ang) + sh[0], -s * np.sin(ang)], [s * np.sin(ang), s * np.cos(ang) + sh[1]]])
        c = np.array([w / 2, h / 2]) + rng.normal(0, [w / 4, h / 4])
        t = rng.normal(0, scale_px, 2) + c - A @ c
        return np.hstack([A, t[:, None]]).astype(np.float64)

    bg_scale = max_motion_px * rng.uniform(0.05, 0.6)
    layers = [(texture_crop(rng, textures, h, w), np.ones((h, w), np.uint8), motion(bg_scale))]
    for _ in range(int(rng.integers(0, 6))):
        layers.append((texture_crop(rng, textures, h, w), random_shape_mask(rng, h, w),
                       motion(max_motion_px * rng.uniform(0.1, 1.0))))
    img0 = np.zeros((h, w, 3), np.float32)
    img1 = np.zeros((h, w, 3), np.float32)
    top0 = np.zeros((h, w), np.int32)
    top1 = np.full((h, w), -1, np.int32)
    for k, (tex, mask, M) in enumerate(layers):
        sel = mask.astype(bool)
        img0[sel] = tex[sel]
        top0[sel] = k
        tex1 = cv.warpAffine(tex, M, (w, h), flags=cv.INTER_LINEAR, borderMode=cv.BORDER_REFLECT)
        m1 = cv.warpAffine(mask.astype(np.float32), M, (w, h), flags=cv.INTER_LINEAR,
                           borderMode=cv.BORDER_CONSTANT) > 0.5
        if k == 0:
            m1[:] = True
        img1[m1] = tex1[m1]
        top1[m1] = k
    src = np.stack([rng.uniform(2, w - 3, n_points), rng.uniform(2, h - 3, n_points)], 1).astype(np.float32)
    xi, yi = np.rint(src[:, 0]).astype(int), np.rint(src[:, 1]).astype(int)
    lay = top0[yi, xi]
    dst = np.zeros_like(src)
    for k, (_, _, M) in enumerate(layers):
        s = lay == k
        dst[s] = src[s] @ M[:, :2].T.astype(np.float32) + M[:, 2].astype(np.float32)
    inside = (dst[:, 0] >= 0) & (dst[:, 0] <= w - 1) & (dst[:, 1] >= 0) & (dst[:, 1] <= h - 1)
    xd = np.clip(np.rint(dst[:, 0]).astype(int), 0, w - 1)
    yd = np.clip(np.rint(dst[:, 1]).astype(int), 0, h - 1)
    visible = inside & (top1[yd, xd] == lay)
    return img0, img1, src, dst, visible


class SynthTrackBank:
    """Frame pairs of ``amfst_cv.synth`` clips with the tracks of their tissue points (sparse truth)."""

    def __init__(self, rng: np.random.Generator, *, clips: int, frames_per_clip: int, n_points: int) -> None:
        from amfst_cv.synth import SynthConfig, SyntheticClip
        self.clips = []
        for k in range(clips):
            seed = int(rng.integers(1000, 10_000))
            cfg = (SynthConfig.hard if k % 2 else SynthConfig.default)(seed=seed, n_points=n_points,
                                                                      n_frames=frames_per_clip)
            clip = SyntheticClip(cfg)
            frames = [clip.frame(t) for t in range(clip.n_frames)]
            self.clips.append((frames, clip.tracks_xy.astype(np.float32), ~clip.occluded))

    def sample(self, rng: np.random.Generator, h: int, w: int, *, max_gap: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        frames, tracks, vis = self.clips[int(rng.integers(len(self.clips)))]
        T = len(frames)
        a = int(rng.integers(0, T))
        b = int(np.clip(a + rng.choice([-1, 1]) * rng.integers(1, max_gap + 1), 0, T - 1))
        H, W = frames[a].shape[:2]
        y0 = int(rng.integers(0, H - h + 1))
        x0 = int(rng.integers(0, W - w + 1))
        off = np.array([x0, y0], np.float32)
        src, dst = tracks[a] - off, tracks[b] - off
        ok = vis[a] & (src[:, 0] >= 2) & (src[:, 0] <= w - 3) & (src[:, 1] >= 2) & (src[:, 1] <= h - 3)
        visible = vis[b] & (dst[:, 0] >= 0) & (dst[:, 0] <= w - 1) & (dst[:, 1] >= 0) & (dst[:, 1] <= h - 1)
        sl = (slice(y0, y0 + h), slice(x0, x0 + w))
        return (frames[a][sl].astype(np.float32), frames[b][sl].astype(np.float32),
                src[ok], dst[ok], visible[ok])
