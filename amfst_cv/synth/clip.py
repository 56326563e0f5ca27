""":class:`SyntheticClip`: renders frames, masks, disparity and ground truth of one synthetic clip."""
from __future__ import annotations

import functools
import logging
import math
import statistics
import threading
from pathlib import Path
from typing import Iterator, NamedTuple

import cv2 as cv
import numpy as np

from .._validate import points_inside
from ..errors import InputError
from . import model
from .config import SynthConfig
from .instrument import InstrumentSprite, PassPlan, build_sprite, insertion, pass_tau, plan_passes, pose_matrix, tip_pose

__all__ = ["SyntheticClip", "default_texture_path"]

log = logging.getLogger(__name__)

# independent random streams (seeded as [seed, stream, ...]) so that adding a
# draw to one part never changes the others
_STREAM_SCENE, _STREAM_PASSES, _STREAM_SPRITE, _STREAM_NOISE = 1, 2, 3, 4
_MARGIN_FRAME_STEP = 5  # frames between checks of the view's texture margin
_BLUR_PROBES = 5        # probe points per image axis for the motion-blur sample count


def default_texture_path() -> Path:
    """The bundled SurgT frame ``samples/surgt/texture_left0.jpg`` (1280x1024, Apache-2.0)."""
    return Path(__file__).resolve().parents[2] / "samples" / "surgt" / "texture_left0.jpg"


def _noise_lut(sigma: float) -> np.ndarray:
    """(1, 256) float32 table turning uniform bytes into Gaussian quantiles (fast seeded noise).

    Entry ``k`` is ``sigma * Phi^-1((k + 0.5) / 256)``, so a uniform random byte
    maps to a 256-level quantised normal variate; ``cv.LUT`` applies it about
    ten times faster than ``Generator.standard_normal`` draws the noise.
    """
    normal = statistics.NormalDist()
    z = [normal.inv_cdf((k + 0.5) / 256.0) for k in range(256)]
    return (sigma * np.array(z)).astype(np.float32).reshape(1, 256)


class ToolPose(NamedTuple):
    """One instrument in view at one instant: its pass, tip and (shake-rotated) axis and normal, image pixels."""

    plan: PassPlan
    tip_xy: np.ndarray
    axis_xy: np.ndarray
    normal_xy: np.ndarray


class SyntheticClip:
    """A seeded synthetic endoscopic clip with exact ground truth (see :mod:`amfst_cv.synth`).

    Construction is cheap: it loads and resizes the texture and draws the
    scene parameters; frames are rendered on demand, and the per-clip truth
    (``query_xy``, ``tracks_xy``, ``occluded``) is computed on first access.

    Parameters
    ----------
    config : SynthConfig, optional
        Scene parameters (default :meth:`SynthConfig.default`).

    Raises
    ------
    InputError
        The texture cannot be read, or it has too few textured places for ``n_points``
        (raised when ``query_xy`` is first computed).
    """

    def __init__(self, config: SynthConfig | None = None) -> None:
        cfg = SynthConfig.default() if config is None else config
        if not isinstance(cfg, SynthConfig):
            raise TypeError(f"config must be a SynthConfig, got {type(cfg).__name__}")
        self.config = cfg
        path = Path(cfg.texture_path) if cfg.texture_path else default_texture_path()
        texture = cv.imread(str(path), cv.IMREAD_COLOR)
        if texture is None:
            raise InputError(f"cannot read the synthetic texture image {path}")
        # resize so that one texture pixel is one image pixel at zoom 1 and the view
        # covers view_fraction of the texture width (and the same share of its height
        # when the aspect ratios match)
        scale = cfg.width_px / (cfg.view_fraction * texture.shape[1])
        tw = max(cfg.width_px + 2, int(round(texture.shape[1] * scale)))
        th = max(cfg.height_px + 2, int(round(texture.shape[0] * scale)))
        interp = cv.INTER_AREA if scale < 1 else cv.INTER_CUBIC
        # float32 so that the per-frame remap needs no conversion (and keeps sub-grey-level precision)
        self._texture = cv.resize(texture, (tw, th), interpolation=interp).astype(np.float32)
        self.scene = model.draw_scene(cfg, (tw, th), np.random.default_rng([cfg.seed, _STREAM_SCENE]))
        rng_sprite = np.random.default_rng([cfg.seed, _STREAM_SPRITE])
        styles = ("metal", "black") if cfg.instrument_style == "alternate" else (cfg.instrument_style,)
        self._sprites: dict[str, InstrumentSprite] = {s: build_sprite(cfg, s, rng_sprite) for s in styles}
        any_sprite = next(iter(self._sprites.values()))
        self.passes: list[PassPlan] = plan_passes(
            cfg, any_sprite.half_width_px, any_sprite.jaw_len_px, np.random.default_rng([cfg.seed, _STREAM_PASSES]),
            rest_rng=np.random.default_rng([cfg.seed, model.STREAM_REST]),
            concurrent_rng=np.random.default_rng([cfg.seed, model.STREAM_CONCURRENT]))
        # a resting pass's tip stays on the tissue point under it at the start of the rest
        # (seen without the shakes, which move the whole view, tool included)
        self._rest_u: dict[int, np.ndarray] = {}
        for i, plan in enumerate(self.passes):
            if plan.hold_frames > 0:
                tip = tip_pose(plan, plan.hold_start)
                self._rest_u[i] = model.inverse_map(tip[None].astype(np.float64), plan.hold_start, cfg, self.scene,
                                                    shake=False)
        step = cfg.grid_px
        gw = int(math.ceil((cfg.width_px - 1) / step)) + 1
        gh = int(math.ceil((cfg.height_px - 1) / step)) + 1
        gx, gy = np.meshgrid(np.arange(gw) * float(step), np.arange(gh) * float(step))
        self._grid_xy = np.stack([gx, gy], -1).astype(np.float32)  # (gh, gw, 2) image pixels
        # pixel x samples grid coordinate x / step (inverse-map form of cv.warpAffine)
        self._up_matrix = np.array([[1.0 / step, 0.0, 0.0], [0.0, 1.0 / step, 0.0]])
        self._noise_lut = _noise_lut(cfg.noise_sigma)
        self._local = threading.local()  # per-thread render buffers (see _buffers)
        if self.texture_margin_px < 0:
            log.warning("the view leaves the texture by up to %.0f px in some frames (rendered with "
                        "BORDER_REFLECT); lower pan_frac/roll_max_deg or view_fraction, or move the texture "
                        "centre", -self.texture_margin_px)

    @functools.cached_property
    def texture_margin_px(self) -> float:
        """Least distance between the view's footprint and the texture border over the clip, texture pixels.

        Negative when some frame sees beyond the texture (those pixels are reflected);
        checked on the image border every few frames.
        """
        h, w = self.shape_hw
        border = np.concatenate([np.stack([np.linspace(0, w - 1, 33), np.full(33, y)], -1) for y in (0, h - 1)]
                                + [np.stack([np.full(33, x), np.linspace(0, h - 1, 33)], -1) for x in (0, w - 1)])
        tw, th = self.scene.texture_wh
        worst = math.inf
        last = self.config.n_frames - 1
        times = set(range(0, last, _MARGIN_FRAME_STEP)) | {last}  # the camera moves smoothly...
        for t0 in self.scene.shake_t0:  # ...but for its shakes
            times |= {t for t in range(int(t0), int(math.ceil(t0 + self.config.shake_duration_frames)) + 1)
                      if 0 <= t <= last}
        for t in sorted(times):
            u = model.inverse_map(border, t, self.config, self.scene)
            worst = min(worst, float(u[:, 0].min()), float(u[:, 1].min()),
                        float(tw - 1 - u[:, 0].max()), float(th - 1 - u[:, 1].max()))
        return worst

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state.pop("_local", None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._local = threading.local()

    def _buffers(self) -> dict[str, np.ndarray]:
        """Float32 work images reused from frame to frame (one set per thread).

        Allocating and releasing four 4 MB images per frame costs about a quarter
        of the render time in page faults; the returned frame is always new.
        """
        bufs = getattr(self._local, "bufs", None)
        if bufs is None:
            h, w = self.shape_hw
            bufs = {"map_x": np.empty((h, w), np.float32), "map_y": np.empty((h, w), np.float32),
                    "img": np.empty((h, w, 3), np.float32), "light": np.empty((h, w, 3), np.float32),
                    "noise": np.empty((h, w, 3), np.float32), "acc": np.empty((h, w, 3), np.float32)}
            self._local.bufs = bufs
        return bufs

    # ------------------------------------------------------------------ shape
    @property
    def shape_hw(self) -> tuple[int, int]:
        """Image ``(H, W)``."""
        return self.config.height_px, self.config.width_px

    @property
    def n_frames(self) -> int:
        """Clip length ``T``."""
        return self.config.n_frames

    def __len__(self) -> int:
        return self.config.n_frames

    def _check_t(self, t: int) -> int:
        if isinstance(t, bool) or not isinstance(t, (int, np.integer)):
            raise TypeError(f"t must be an int frame index, got {type(t).__name__}")
        if not 0 <= t < self.config.n_frames:
            raise ValueError(f"t must be in [0, {self.config.n_frames - 1}], got {t}")
        return int(t)

    # ------------------------------------------------------------------ maps
    def _upsample(self, coarse: np.ndarray, dst: np.ndarray | None = None) -> np.ndarray:
        """Bilinear upsampling of a (gh, gw) or (gh, gw, 1|3|4) float32 grid field to (H, W[, C]).

        ``cv.warpAffine`` with the scale ``1 / step`` (its 1/32-pixel fixed-point
        weights are exact for a power-of-two step); it is several times faster
        than ``cv.remap`` with precomputed maps.
        """
        h, w = self.shape_hw
        return cv.warpAffine(np.ascontiguousarray(coarse, np.float32), self._up_matrix, (w, h), dst=dst,
                             flags=cv.INTER_LINEAR | cv.WARP_INVERSE_MAP, borderMode=cv.BORDER_REPLICATE)

    def _upsample_map(self, coarse_u: np.ndarray, bufs: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Dense ``(map_x, map_y)`` (H, W) float32 from a (gh, gw, 2) grid (two one-channel warps: fast path)."""
        return (self._upsample(coarse_u[..., 0], None if bufs is None else bufs["map_x"]),
                self._upsample(coarse_u[..., 1], None if bufs is None else bufs["map_y"]))

    def texture_map(self, t: int) -> np.ndarray:
        """Texture coordinates ``u`` seen at every pixel of the left view at frame ``t``.

        Solved exactly (fixed point) on a grid of :attr:`SynthConfig.grid_px` spacing and
        bilinearly upsampled (the spacing is a power of two, so the sub-cell
        offsets are exact in ``cv.remap``'s 1/32-pixel fixed-point weights); the camera part is affine and so exact, the
        deformation is smooth (error well below 0.05 px, tested).

        Returns
        -------
        numpy.ndarray, shape (H, W, 2), float32, texture pixels
        """
        t = self._check_t(t)
        u = model.inverse_map(self._grid_xy, t, self.config, self.scene)
        return np.stack(self._upsample_map(u), -1)

    def _rest_offset(self, index: int, plan: PassPlan, t: float) -> np.ndarray | None:
        """Image motion (no shakes) of the tissue point a resting tip rests on, since the rest began.

        Constant after the rest and fading with the withdrawal, so the tool
        still leaves the image at the end of its pass.
        """
        u = self._rest_u.get(index)
        if u is None or t <= plan.hold_start:
            return None
        cfg, sp = self.config, self.scene
        t_stop = min(t, plan.hold_start + plan.hold_frames)
        offset = (model.forward_map(u, t_stop, cfg, sp, shake=False)
                  - model.forward_map(u, plan.hold_start, cfg, sp, shake=False))[0]
        if t > plan.hold_start + plan.hold_frames:
            offset = offset * insertion(pass_tau(plan, t))
        return offset

    def tool_poses(self, t: float) -> list[ToolPose]:
        """Instruments in view at (possibly fractional) time ``t``, in drawing order (the last on top)."""
        out = []
        shake = model.shake_matrix(t, self.config, self.scene)
        for i, plan in enumerate(self.passes):
            tip = tip_pose(plan, t)
            if tip is None:
                continue
            axis, normal = plan.axis_xy, plan.normal_xy
            off = self._rest_offset(i, plan, t)
            if off is not None:
                tip = tip + off
            if shake is not None:  # the shake moves the whole view, the tools too
                tip = shake[:, :2] @ tip + shake[:, 2]
                axis, normal = shake[:, :2] @ axis, shake[:, :2] @ normal
            out.append(ToolPose(plan, tip, axis, normal))
        return out

    def _tool_disparity_tip(self, t: int) -> float:
        s = model.zoom_profile(t / (self.config.n_frames - 1), self.config)
        return s * self.config.disparity_mean_px + self.config.instrument_disparity_offset_px

    def _tool_masks(self, t: int, *, right: bool) -> list[np.ndarray]:
        """Binary (H, W) shape of each instrument in view, in drawing order."""
        h, w = self.shape_hw
        out = []
        for pose in self.tool_poses(t):
            sprite = self._sprites[pose.plan.style]
            mat = self._tool_matrix(pose, sprite, t, right=right)
            out.append(cv.warpAffine(sprite.solid, mat, (w, h), flags=cv.INTER_NEAREST,
                                     borderMode=cv.BORDER_CONSTANT, borderValue=0).astype(bool))
        return out

    def _warp_mask(self, t: int, *, right: bool) -> np.ndarray:
        masks = self._tool_masks(t, right=right)
        if not masks:
            return np.zeros(self.shape_hw, bool)
        out = masks[0]
        for m in masks[1:]:
            out |= m
        return out

    def _tool_matrix(self, pose: ToolPose, sprite: InstrumentSprite, t: float, *, right: bool) -> np.ndarray:
        if not right:
            return pose_matrix(pose.plan, pose.tip_xy, sprite, axis_xy=pose.axis_xy, normal_xy=pose.normal_xy)
        return pose_matrix(pose.plan, pose.tip_xy, sprite, shift_x_px=self._tool_disparity_tip(t),
                           shear_per_s=self.config.instrument_disparity_slope, axis_xy=pose.axis_xy,
                           normal_xy=pose.normal_xy)

    def mask(self, t: int) -> np.ndarray:
        """Instrument mask of the left view at frame ``t``: (H, W) bool, True = instrument pixel.

        Exactly the instruments' binary shapes, all of them (the rendered image is
        anti-aliased along the same outlines); at the frame's central time
        under motion blur.
        """
        return self._warp_mask(self._check_t(t), right=False)

    def instrument_layers(self, t: int) -> list[np.ndarray]:
        """Visible pixels of each instrument at frame ``t`` (drawing order; a later one hides earlier ones).

        Returns
        -------
        list of numpy.ndarray, each shape (H, W), bool; disjoint, their union is :meth:`mask`
        """
        masks = self._tool_masks(self._check_t(t), right=False)
        for k in range(len(masks) - 1):
            for above in masks[k + 1:]:
                masks[k] &= ~above
        return masks

    def right_mask(self, t: int) -> np.ndarray:
        """Instrument mask of the right view at frame ``t``: (H, W) bool."""
        return self._warp_mask(self._check_t(t), right=True)

    # ------------------------------------------------------------------ rendering
    def _tool_roi(self, mat: np.ndarray, sprite: InstrumentSprite) -> tuple[int, int, int, int] | None:
        """Image box ``(x0, y0, x1, y1)`` (exclusive end) holding the warped sprite, or None when off-image."""
        hs, ws = sprite.solid.shape
        corners = np.array([[-1, -1], [ws, -1], [ws, hs], [-1, hs]], np.float64)
        xy = corners @ mat[:, :2].T + mat[:, 2]
        h, w = self.shape_hw
        x0, y0 = np.floor(xy.min(0)).astype(int) - 1
        x1, y1 = np.ceil(xy.max(0)).astype(int) + 2
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1 <= x0 or y1 <= y0:
            return None
        return int(x0), int(y0), int(x1), int(y1)

    def _coarse_u(self, t: float, *, right: bool) -> tuple[np.ndarray, np.ndarray]:
        """Texture coordinates at the grid nodes of a view, and the left-view positions they are seen at."""
        x_l = self._right_left_xy(t) if right else self._grid_xy
        return model.inverse_map(x_l, t, self.config, self.scene), x_l

    def _stereo_shift_px(self, t: float) -> float:
        """Mean tissue disparity ``s_t d_0``: how far right-view highlights and smoke sit left of the left view's."""
        return model.zoom_profile(t / (self.config.n_frames - 1), self.config) * self.config.disparity_mean_px

    def _specular_patches(self, t: float, *, right: bool) -> list[tuple[slice, slice, np.ndarray]]:
        """The light's highlights at ``t``: (rows, cols, (h, w, 1) float32 brightness) patches, white, before the light."""
        cfg = self.config
        h, w = self.shape_hw
        centres, sigmas, angles = model.specular_blobs(t, cfg, self.scene)
        if right:
            centres = centres - np.array([self._stereo_shift_px(t), 0.0])
        peak = np.float32(cfg.light_specular_gain * 255.0)
        out = []
        for (cx, cy), (sa, sb), ang in zip(centres, sigmas, angles):
            reach = 3.5 * max(sa, sb)
            x0, x1 = max(int(math.floor(cx - reach)), 0), min(int(math.ceil(cx + reach)) + 1, w)
            y0, y1 = max(int(math.floor(cy - reach)), 0), min(int(math.ceil(cy + reach)) + 1, h)
            if x1 <= x0 or y1 <= y0:
                continue
            dx = np.arange(x0, x1, dtype=np.float32)[None, :] - np.float32(cx)
            dy = np.arange(y0, y1, dtype=np.float32)[:, None] - np.float32(cy)
            c, s = np.float32(math.cos(ang)), np.float32(math.sin(ang))
            qa = (c * dx + s * dy) / np.float32(sa)
            qb = (c * dy - s * dx) / np.float32(sb)
            blob = peak * np.exp(np.float32(-0.5) * (qa * qa + qb * qb))
            out.append((slice(y0, y1), slice(x0, x1), blob[..., None]))
        return out

    def _render_scene(self, t: float, coarse_u: np.ndarray, *, right: bool,
                      speculars: list[tuple[slice, slice, np.ndarray]], dst: np.ndarray) -> np.ndarray:
        """Tissue, highlights and instruments at time ``t``, before the light, into ``dst``."""
        bufs = self._buffers()
        map_x, map_y = self._upsample_map(coarse_u, bufs)
        img = cv.remap(self._texture, map_x, map_y, cv.INTER_LINEAR, dst=dst, borderMode=cv.BORDER_REFLECT)
        for rows, cols, blob in speculars:
            img[rows, cols] += blob
        for pose in self.tool_poses(t):
            sprite = self._sprites[pose.plan.style]
            mat = self._tool_matrix(pose, sprite, t, right=right)
            roi = self._tool_roi(mat, sprite)
            if roi is not None:
                x0, y0, x1, y1 = roi
                local = mat.copy()
                local[:, 2] -= (x0, y0)
                size = (x1 - x0, y1 - y0)
                tool = cv.warpAffine(sprite.bgr, local, size, flags=cv.INTER_LINEAR, borderMode=cv.BORDER_CONSTANT)
                alpha = cv.warpAffine(sprite.alpha, local, size, flags=cv.INTER_LINEAR,
                                      borderMode=cv.BORDER_CONSTANT)
                patch = img[y0:y1, x0:x1]
                patch += alpha[..., None] * (tool - patch)  # in place: img = a tool + (1 - a) img
        return img

    def blur_samples(self, t: float) -> int:
        """Sub-frame renders averaged for frame ``t`` (1 = sharp).

        ``1 + ceil(m / motion_blur_step_px)`` (at most ``motion_blur_max_samples``)
        with ``m`` the largest image motion over the exposure of probe points on
        the tissue (camera, shakes, deformation) and of the instruments' tips
        and of their shafts half an image diagonal from the tip; 1 when ``m`` is
        below one step (a blur that short is left out).
        """
        cfg, sp = self.config, self.scene
        e = cfg.motion_blur_exposure_frames
        if e <= 0:
            return 1
        h, w = self.shape_hw
        gx, gy = np.meshgrid(np.linspace(0, w - 1, _BLUR_PROBES), np.linspace(0, h - 1, _BLUR_PROBES))
        u = model.inverse_map(np.stack([gx.ravel(), gy.ravel()], -1), t, cfg, sp)
        a, b = t - e / 2, t + e / 2
        motion = float(np.linalg.norm(model.forward_map(u, b, cfg, sp) - model.forward_map(u, a, cfg, sp), axis=-1).max())
        reach = 0.5 * math.hypot(w, h)
        poses_a = {id(p.plan): p for p in self.tool_poses(a)}
        for pb in self.tool_poses(b):
            pa = poses_a.get(id(pb.plan))
            if pa is not None:
                motion = max(motion, float(np.linalg.norm(pb.tip_xy - pa.tip_xy)),
                             float(np.linalg.norm(pb.tip_xy + reach * pb.axis_xy - pa.tip_xy - reach * pa.axis_xy)))
        if motion < cfg.motion_blur_step_px:
            return 1
        return min(1 + int(math.ceil(motion / cfg.motion_blur_step_px)), cfg.motion_blur_max_samples)

    def _render(self, t: int, *, right: bool, clean: bool = False) -> np.ndarray:
        """One view at frame ``t``; ``clean`` = sharp, without highlights and smoke (query point selection)."""
        cfg = self.config
        h, w = self.shape_hw
        bufs = self._buffers()
        coarse_u, x_l = self._coarse_u(t, right=right)
        coarse_gain = model.light_gain(x_l, t, cfg, self.scene)
        speculars = [] if clean or cfg.n_light_speculars == 0 else self._specular_patches(t, right=right)
        n = 1 if clean else self.blur_samples(t)
        if n == 1:
            img = self._render_scene(t, coarse_u, right=right, speculars=speculars, dst=bufs["img"])
        else:  # motion blur: the mean of n renders evenly spread over the exposure
            e = cfg.motion_blur_exposure_frames
            acc = bufs["acc"]
            acc.fill(0.0)
            for k in range(n):
                tk = t + e * (k / (n - 1) - 0.5)
                # the right view keeps the central time's stereo correspondence x_l (the
                # disparity hardly changes within one exposure)
                u_k = model.inverse_map(x_l, tk, cfg, self.scene)
                acc += self._render_scene(tk, u_k, right=right, speculars=speculars, dst=bufs["img"])
            img = cv.multiply(acc, 1.0 / n, dst=bufs["img"])
        light = self._upsample(coarse_gain[..., None] * model.tint(t, cfg, self.scene), bufs["light"])
        lit = cv.multiply(img, light, dst=img)
        if not clean:
            self._apply_smoke(lit, t, right=right)
        if cfg.noise_sigma > 0:
            noise_seed = cfg.seed if cfg.noise_seed is None else cfg.noise_seed  # the same scene, other noise
            rng = np.random.default_rng([noise_seed, _STREAM_NOISE, t, int(right)])
            noise_bytes = np.frombuffer(rng.bytes(h * w * 3), np.uint8).reshape(h, w, 3)
            return cv.add(lit, cv.LUT(noise_bytes, self._noise_lut, dst=bufs["noise"]), dtype=cv.CV_8U)  # saturates
        return cv.convertScaleAbs(lit)  # lit >= 0: rounds and saturates to uint8

    def _apply_smoke(self, img: np.ndarray, t: int, *, right: bool) -> None:
        """Blend the lit image towards the smoke grey by the smoke's alpha at ``t`` (in place; no-op outside it)."""
        cfg = self.config
        nodes = self._grid_xy
        if right:
            nodes = nodes + np.array([self._stereo_shift_px(t), 0.0], np.float32)
        alpha = model.smoke_alpha(nodes, t, cfg, self.scene)
        if alpha is None:
            return
        a = self._upsample(alpha)[..., None]
        img += a * (np.float32(cfg.smoke_grey_level) - img)

    def smoke_alpha(self, t: int) -> np.ndarray:
        """Smoke blend weight of the left view at frame ``t`` (zeros outside the smoke interval).

        Returns
        -------
        numpy.ndarray, shape (H, W), float32
        """
        t = self._check_t(t)
        alpha = model.smoke_alpha(self._grid_xy, t, self.config, self.scene)
        return np.zeros(self.shape_hw, np.float32) if alpha is None else self._upsample(alpha)

    def light_centre(self, t: int) -> np.ndarray:
        """Image position of the light's centre at frame ``t``, shape (2,), float64."""
        return model.light_centre(self._check_t(t), self.config, self.scene)

    def specular_centres(self, t: int) -> np.ndarray:
        """Left-view centres of the light's highlights at frame ``t``, shape (J, 2), float64 (J may be 0)."""
        return model.specular_blobs(self._check_t(t), self.config, self.scene)[0]

    def frame(self, t: int) -> np.ndarray:
        """Left view at frame ``t`` (deterministic).

        Returns
        -------
        numpy.ndarray, shape (H, W, 3), uint8, BGR
        """
        return self._render(self._check_t(t), right=False)

    def frames(self) -> Iterator[np.ndarray]:
        """Yield the left views of all frames in order, one at a time (the video is never held)."""
        for t in range(self.config.n_frames):
            yield self.frame(t)

    def _right_left_xy(self, t: int) -> np.ndarray:
        """Left-view position ``x_l`` of the tissue seen at each grid node of the right view.

        Solves ``x_l = x_r + (d(x_l), 0)`` by fixed-point iteration, with the
        left-view tissue disparity ``d`` solved exactly on the grid and
        interpolated bilinearly in between (it varies slowly, so the iteration
        contracts fast: its x-gradient is about 0.1).

        Returns
        -------
        numpy.ndarray, shape (gh, gw, 2), float32, left-view pixels
        """
        cfg, sp = self.config, self.scene
        d_grid = model.tissue_disparity(model.inverse_map(self._grid_xy, t, cfg, sp), t, cfg, sp)
        step = np.float32(cfg.grid_px)
        x_r = self._grid_xy
        gy = np.ascontiguousarray(x_r[..., 1] / step)  # rectified: rows do not change
        x_l = x_r.copy()
        for _ in range(cfg.inverse_iterations):
            d = cv.remap(d_grid, np.ascontiguousarray(x_l[..., 0] / step), gy, cv.INTER_LINEAR,
                         borderMode=cv.BORDER_REPLICATE)
            x_l[..., 0] = x_r[..., 0] + d
        return x_l

    def right_frames(self) -> Iterator[np.ndarray]:
        """Yield the right views of all frames in order, one at a time."""
        for t in range(self.config.n_frames):
            yield self.right_frame(t)

    def instrument_frames(self) -> np.ndarray:
        """Which frames show an instrument (the mask is not empty).

        Returns
        -------
        numpy.ndarray, shape (T,), bool
        """
        return np.array([bool(self.tool_poses(t)) and bool(self._warp_mask(t, right=False).any())
                         for t in range(self.config.n_frames)])

    def right_frame(self, t: int) -> np.ndarray:
        """Right view at frame ``t``, consistent with :meth:`disparity`: ``x_r = x_l - d(x_l)``.

        The light is attached to the scene points (a point has the same
        brightness in both views); the sensor noise is independent.

        Returns
        -------
        numpy.ndarray, shape (H, W, 3), uint8, BGR
        """
        return self._render(self._check_t(t), right=True)

    def disparity(self, t: int) -> np.ndarray:
        """Left-view disparity at frame ``t``: tissue field, and the nearer instrument on its pixels.

        Instrument disparity ``d_tip + slope * s`` with ``d_tip = s_t d_0 + offset``
        and ``s`` the distance along the shaft from the tip.

        Returns
        -------
        numpy.ndarray, shape (H, W), float32, pixels (right x = left x - d)
        """
        t = self._check_t(t)
        cfg, sp = self.config, self.scene
        u = model.inverse_map(self._grid_xy, t, cfg, sp)
        disp = self._upsample(model.tissue_disparity(u, t, cfg, sp))
        disp = np.ascontiguousarray(disp.reshape(self.shape_hw))
        for plane, m in zip(self.instrument_disparity_planes(t), self._tool_masks(t, right=False)):
            ys, xs = np.nonzero(m)  # in drawing order: the one on top wins
            disp[ys, xs] = (plane[0] + plane[1] * xs + plane[2] * ys).astype(np.float32)
        return disp

    def tissue_disparity_grid(self, t: int, grid_px: int) -> np.ndarray:
        """Tissue disparity solved exactly on the nodes ``(j * grid_px, i * grid_px)`` of the left view.

        Nodes run to the first multiple of ``grid_px`` at or beyond ``W - 1`` (``H - 1``);
        bilinear interpolation (``cv.remap`` at ``x / grid_px``, exact for a power of
        two) gives the dense field.

        Returns
        -------
        numpy.ndarray, shape (ceil((H-1)/g) + 1, ceil((W-1)/g) + 1), float32, pixels
        """
        t = self._check_t(t)
        h, w = self.shape_hw
        gx, gy = np.meshgrid(np.arange(int(math.ceil((w - 1) / grid_px)) + 1) * float(grid_px),
                             np.arange(int(math.ceil((h - 1) / grid_px)) + 1) * float(grid_px))
        nodes = np.stack([gx, gy], -1)
        return model.tissue_disparity(model.inverse_map(nodes, t, self.config, self.scene), t, self.config,
                                      self.scene)

    def instrument_disparity_plane(self, t: int) -> np.ndarray | None:
        """Disparity plane ``d = c0 + c1 x + c2 y`` of the first instrument in view, or None without a tool.

        From ``d = d_tip + slope * a . (x - p)`` with the shaft axis ``a`` and tip ``p``
        (:meth:`instrument_disparity_planes` gives every instrument's).

        Returns
        -------
        numpy.ndarray, shape (3,), float64, or None
        """
        planes = self.instrument_disparity_planes(t)
        return planes[0] if planes else None

    def instrument_disparity_planes(self, t: int) -> list[np.ndarray]:
        """Disparity plane of each instrument in view at frame ``t``, in drawing order (list of (3,) float64)."""
        t = self._check_t(t)
        k = self.config.instrument_disparity_slope
        out = []
        for pose in self.tool_poses(t):
            a = pose.axis_xy
            out.append(np.array([self._tool_disparity_tip(t) - k * float(a @ pose.tip_xy), k * a[0], k * a[1]]))
        return out

    # ------------------------------------------------------------------ truth
    @functools.cached_property
    def _query_u(self) -> np.ndarray:
        """(N, 2) float64 texture coordinates of the query points."""
        cfg = self.config
        grey = cv.cvtColor(self._render(0, right=False, clean=True), cv.COLOR_BGR2GRAY)  # no highlight/smoke/blur
        eig = cv.cornerMinEigenVal(grey, cfg.eig_block_px)
        h, w = self.shape_hw
        m = int(math.ceil(cfg.margin_frac * min(w, h)))
        area = (w - 2 * m) * (h - 2 * m)
        cell = max(3, int(math.floor(math.sqrt(area / (cfg.cells_per_point * cfg.n_points)))))
        nx, ny = (w - 2 * m) // cell, (h - 2 * m) // cell
        if nx * ny < cfg.n_points:
            raise InputError(f"n_points={cfg.n_points} is too many for a {w}x{h} image (at most {nx * ny})")
        x0 = m + ((w - 2 * m) - nx * cell) // 2
        y0 = m + ((h - 2 * m) - ny * cell) // 2
        block = eig[y0:y0 + ny * cell, x0:x0 + nx * cell].reshape(ny, cell, nx, cell)
        # the best pixel of each cell's inner part, so neighbouring points keep >= 2 inset apart
        inset = cell // 5
        inner = block[:, inset:cell - inset, :, inset:cell - inset]
        ci = cell - 2 * inset
        flat = inner.transpose(0, 2, 1, 3).reshape(ny, nx, ci * ci)
        arg = flat.argmax(-1)
        score = np.take_along_axis(flat, arg[..., None], -1)[..., 0]
        iy, ix = np.divmod(arg, ci)
        px = x0 + np.arange(nx)[None, :] * cell + inset + ix
        py = y0 + np.arange(ny)[:, None] * cell + inset + iy
        threshold = cfg.texture_quality * float(eig.max())
        order = np.argsort(-score.ravel(), kind="stable")
        good = order[score.ravel()[order] >= threshold]
        pts = np.stack([px.ravel()[good], py.ravel()[good]], -1).astype(np.float64)
        u = model.inverse_map(pts, 0, cfg, self.scene)
        if cfg.keep_in_view:
            lo = cfg.in_view_margin_px
            keep = np.ones(len(u), bool)
            for t in range(cfg.n_frames):
                x = model.forward_map(u, t, cfg, self.scene)
                keep &= (x[:, 0] >= lo) & (x[:, 0] <= w - 1 - lo) & (x[:, 1] >= lo) & (x[:, 1] <= h - 1 - lo)
            good, u = good[keep], u[keep]
        if good.size < cfg.n_points:
            raise InputError(f"n_points={cfg.n_points}: only {good.size} textured query cells"
                             f"{' that stay in view' if cfg.keep_in_view else ''} in the {w}x{h} view "
                             f"(lower n_points or texture_quality, or raise cells_per_point)")
        chosen = np.argsort(good[:cfg.n_points], kind="stable")  # the best N, in row-major cell order
        return u[:cfg.n_points][chosen]

    @functools.cached_property
    def tracks_xy(self) -> np.ndarray:
        """Ground-truth image positions of every point in every frame (exact forward model).

        Returns
        -------
        numpy.ndarray, shape (T, N, 2), float32, pixels
        """
        u = self._query_u
        out = np.empty((self.config.n_frames, u.shape[0], 2), np.float32)
        for t in range(self.config.n_frames):
            out[t] = model.forward_map(u, t, self.config, self.scene)
        out.setflags(write=False)
        return out

    @property
    def query_xy(self) -> np.ndarray:
        """Frame-0 positions of the tracked tissue points (on textured tissue, inside the margin).

        Returns
        -------
        numpy.ndarray, shape (N, 2), float32, pixels (a read-only view of ``tracks_xy[0]``)
        """
        return self.tracks_xy[0]

    @functools.cached_property
    def occluded(self) -> np.ndarray:
        """True where a point is under the instrument (mask at its rounded position) or out of view.

        Returns
        -------
        numpy.ndarray, shape (T, N), bool
        """
        h, w = self.shape_hw
        tr = self.tracks_xy
        out = np.empty(tr.shape[:2], bool)
        for t in range(self.config.n_frames):
            inside = points_inside(tr[t], (h, w))
            xi = np.round(tr[t, :, 0]).astype(np.int64)
            yi = np.round(tr[t, :, 1]).astype(np.int64)
            under = np.zeros_like(inside)
            if self.tool_poses(t):
                m = self.mask(t)
                under[inside] = m[yi[inside], xi[inside]]
            out[t] = ~inside | under
        out.setflags(write=False)
        return out

    def tissue_disparity_at_points(self) -> np.ndarray:
        """Tissue disparity of every point in every frame (whether occluded or not).

        Returns
        -------
        numpy.ndarray, shape (T, N), float32, pixels
        """
        u = self._query_u
        return np.stack([model.tissue_disparity(u, t, self.config, self.scene)
                         for t in range(self.config.n_frames)])

    def zoom(self, t: int) -> float:
        """Camera zoom ``s_t`` at frame ``t`` (1 at frame 0)."""
        return model.camera(self._check_t(t), self.config, self.scene)[0]
