"""The rendered surgical instrument: a textured sprite moved by a rigid pose per frame.

The sprite lives in tool coordinates ``(s, r)``: ``s`` along the axis from the
tip (``s = 0``) towards the handle, ``r`` across it. A pass is a path of the
tip ``p(tau) = q + a rho(tau) + n lambda(tau)`` for the pass phase ``tau in [0, 1]``,
with ``a`` the axis direction (pointing out of the image, towards the
handle), ``n`` its normal, ``rho(tau) = rho_out (1 - e(tau))`` the withdrawal
(``e(tau) = 1 - (1 - sin(pi tau))^2`` is the insertion, 0 at both ends) and
``lambda(tau) = -A cos(pi tau)`` the lateral sweep. ``rho_out`` puts the tip
(and so the whole tool) outside the image at ``tau = 0`` and ``tau = 1``.
A sprite pixel ``(s, r)`` lands at ``x = p + s a + r n``.

A resting pass (``hold_frames > 0``) stops at ``tau = 1/2`` (full insertion,
no sweep) for ``hold_frames`` and then goes on: its phase is
``tau = (t - t0) / M`` up to ``M / 2``, then 1/2 during the hold, then
``(t - t0 - hold) / M`` (``M`` the motion time); the clip moves its tip with
the tissue under it during the hold. Concurrent passes overlap a regular one
in time (two instruments in view at once).
"""
from __future__ import annotations

import dataclasses
import math

import cv2 as cv
import numpy as np

from .config import SynthConfig

__all__ = ["InstrumentSprite", "PassPlan", "build_sprite", "plan_passes", "pose_matrix", "tip_pose", "pass_tau",
           "insertion", "STYLE_BGR"]

#: Base colours (BGR, 0..255) of the styles.
STYLE_BGR = {"metal": (168.0, 166.0, 160.0), "black": (42.0, 40.0, 40.0)}

_SUPERSAMPLE = 4  # anti-aliasing of the sprite outline

# Sprite geometry and look, in units of the shaft radius R (design constants of the tool model).
JAW_LEN_R = 2.2            # jaw length
WRIST_LEN_R = 1.2          # wrist (clevis) length
SHAFT_EXTRA_R = 4.0        # shaft length beyond the image diagonal
DIFFUSE_FLOOR = 0.3        # cylinder shading: brightness at the silhouette
SPECULAR_OFFSET = 0.35     # specular stripe position across the shaft (r / R)
SPECULAR_WIDTH = 0.12      # its width (r / R)
BAND_PERIOD_R = 3.2        # dark marking bands along the shaft: period
BAND_WIDTH_R = 0.45        # and width
BAND_GAIN = 0.35           # brightness factor inside a band
BAND_OFFSET = 10.0         # and its floor, grey levels
WRIST_GAIN = 0.6           # the wrist is darker
SERRATION_PERIOD_R = 0.35  # jaw serrations (at least 3 px)
GRAIN_SIGMA_PX = 1.2       # blur of the surface grain
SCRATCH_SIGMA_PX = (8.0, 0.7)  # scratches: long along the shaft, thin across
SCRATCH_SHARE = 0.6        # scratch amplitude relative to grain_amp
ENTRY_JITTER_DEG = 25.0    # entry direction jitter around the border normal
TARGET_JITTER = 0.1        # lateral jitter of a pass's path centre (share of min(W, H))
CONCURRENT_START_RANGE = (0.2, 0.45)  # a concurrent pass starts this far into the pass it overlaps


@dataclasses.dataclass(frozen=True)
class InstrumentSprite:
    """Instrument appearance in tool coordinates.

    Attributes
    ----------
    bgr : numpy.ndarray, shape (Hs, Ws, 3), float32
        Colour, grey levels 0..255 (before the scene light).
    alpha : numpy.ndarray, shape (Hs, Ws), float32
        Anti-aliased coverage in [0, 1].
    solid : numpy.ndarray, shape (Hs, Ws), uint8
        Binary shape (1 = instrument) that defines the ground-truth mask.
    origin_sr : (float, float)
        Sprite pixel ``(col, row)`` of the tool point ``s = 0, r = 0`` (the tip on the axis).
    half_width_px : float
        Shaft radius, pixels.
    jaw_len_px : float
    """

    bgr: np.ndarray
    alpha: np.ndarray
    solid: np.ndarray
    origin_sr: tuple[float, float]
    half_width_px: float
    jaw_len_px: float


@dataclasses.dataclass(frozen=True)
class PassPlan:
    """One instrument pass.

    Attributes
    ----------
    t_start, t_end : float
        First and last frame of the pass (the tool is outside the image at both).
    target_xy : numpy.ndarray, shape (2,), float64
        Path centre ``q``, pixels.
    axis_xy, normal_xy : numpy.ndarray, shape (2,), float64
        Unit vectors ``a`` (tip -> handle) and ``n``.
    rho_out_px : float
        Withdrawal distance that puts the tool outside the image.
    sweep_px : float
        Lateral sweep amplitude ``A``.
    style : str
        ``metal`` or ``black``.
    hold_frames : float
        Frames the tip rests at full insertion (0 = a plain pass).
    """

    t_start: float
    t_end: float
    target_xy: np.ndarray
    axis_xy: np.ndarray
    normal_xy: np.ndarray
    rho_out_px: float
    sweep_px: float
    style: str
    hold_frames: float = 0.0

    @property
    def hold_start(self) -> float:
        """First frame of the rest (the middle of the motion), frames."""
        return self.t_start + 0.5 * (self.t_end - self.t_start - self.hold_frames)


def build_sprite(cfg: SynthConfig, style: str, rng: np.random.Generator) -> InstrumentSprite:
    """Draw the instrument sprite: jaws, wrist and shaft with shading, specular stripe, grain and markings.

    Shading across the shaft models a metal cylinder lit from the camera: with
    ``rn = r / R``, brightness ``f + (1 - f) sqrt(1 - rn^2)`` (``f = DIFFUSE_FLOOR``)
    plus a specular stripe ``specular_gain * 255 * exp(-((rn - SPECULAR_OFFSET) / SPECULAR_WIDTH)^2)``. Grain (blurred
    noise), dark marking bands across the shaft and jaw serrations give the
    tool texture that a local tracker locks onto.
    """
    w, h = cfg.width_px, cfg.height_px
    half_w = max(2.0, cfg.shaft_width_frac * min(w, h) / 2)
    jaw_len = JAW_LEN_R * half_w
    wrist_len = WRIST_LEN_R * half_w
    length = math.hypot(w, h) + jaw_len + SHAFT_EXTRA_R * half_w
    pad = 3
    ws = int(math.ceil(length)) + 2 * pad
    hs = int(math.ceil(2 * half_w)) + 2 * pad
    origin = (float(pad), (hs - 1) / 2.0)

    # outline, supersampled then area-averaged (anti-aliasing); polygons in (s, r)
    hw = half_w
    jaw_top = [(jaw_len, -0.92 * hw), (jaw_len, -0.06 * hw), (0.0, -0.16 * hw), (0.25 * jaw_len, -0.62 * hw)]
    jaw_bot = [(s, -r) for s, r in jaw_top]
    wrist = [(jaw_len - 0.5, -0.95 * hw), (jaw_len + wrist_len, -0.95 * hw),
             (jaw_len + wrist_len, 0.95 * hw), (jaw_len - 0.5, 0.95 * hw)]
    shaft = [(jaw_len + wrist_len - 0.5, -hw), (length, -hw), (length, hw), (jaw_len + wrist_len - 0.5, hw)]
    big = np.zeros((hs * _SUPERSAMPLE, ws * _SUPERSAMPLE), np.uint8)
    ss = _SUPERSAMPLE
    for poly in (jaw_top, jaw_bot, wrist, shaft):
        pts = np.array([[(origin[0] + s) * ss + (ss - 1) / 2, (origin[1] + r) * ss + (ss - 1) / 2]
                        for s, r in poly])
        cv.fillPoly(big, [np.round(pts * 16).astype(np.int32)], 255, lineType=cv.LINE_8, shift=4)
    alpha = cv.resize(big.astype(np.float32) / 255.0, (ws, hs), interpolation=cv.INTER_AREA)
    solid = (alpha >= 0.5).astype(np.uint8)

    s_coord = np.arange(ws, dtype=np.float32) - origin[0]
    r_coord = np.arange(hs, dtype=np.float32) - origin[1]
    rn = np.clip(r_coord / hw, -1, 1)[:, None] * np.ones((1, ws), np.float32)
    ss_grid = np.ones((hs, 1), np.float32) * s_coord[None, :]
    diffuse = DIFFUSE_FLOOR + (1 - DIFFUSE_FLOOR) * np.sqrt(np.clip(1 - rn ** 2, 0, 1))
    spec = cfg.specular_gain * 255.0 * np.exp(-((rn - SPECULAR_OFFSET) / SPECULAR_WIDTH) ** 2)
    base = np.array(STYLE_BGR[style], np.float32)
    bgr = diffuse[..., None] * base + spec[..., None]
    # marking bands across the shaft (dark rings) and longitudinal scratches
    period = BAND_PERIOD_R * hw
    band = (np.mod(ss_grid - jaw_len - wrist_len, period) < BAND_WIDTH_R * hw) & (ss_grid > jaw_len + wrist_len)
    bgr = np.where(band[..., None], bgr * BAND_GAIN + BAND_OFFSET, bgr)
    # wrist darker, jaws with serrations
    wrist_zone = (ss_grid >= jaw_len) & (ss_grid < jaw_len + wrist_len)
    bgr = np.where(wrist_zone[..., None], bgr * WRIST_GAIN, bgr)
    jaw_zone = ss_grid < jaw_len
    serr = 0.75 + 0.25 * np.sign(np.sin(2 * math.pi * ss_grid / max(3.0, SERRATION_PERIOD_R * hw)))
    bgr = np.where(jaw_zone[..., None], bgr * serr[..., None], bgr)
    grain = rng.standard_normal((hs, ws)).astype(np.float32)
    grain = cv.GaussianBlur(grain, (0, 0), GRAIN_SIGMA_PX)
    grain *= cfg.grain_amp / max(float(grain.std()), 1e-6)
    scratches = cv.GaussianBlur(rng.standard_normal((hs, ws)).astype(np.float32), (0, 0),
                                sigmaX=SCRATCH_SIGMA_PX[0], sigmaY=SCRATCH_SIGMA_PX[1])
    scratches *= SCRATCH_SHARE * cfg.grain_amp / max(float(scratches.std()), 1e-6)
    bgr = np.clip(bgr + (grain + scratches)[..., None], 0, 255).astype(np.float32)
    return InstrumentSprite(bgr=bgr, alpha=alpha.astype(np.float32), solid=solid, origin_sr=origin,
                            half_width_px=half_w, jaw_len_px=jaw_len)


def _exit_distance(p: np.ndarray, a: np.ndarray, w: int, h: int) -> float:
    """Distance along ``a`` from ``p`` to the image border (``p`` may be anywhere)."""
    ts = []
    for i, size in enumerate((w - 1, h - 1)):
        if a[i] > 1e-9:
            ts.append((size - p[i]) / a[i])
        elif a[i] < -1e-9:
            ts.append(-p[i] / a[i])
    return max(0.0, min(ts))


_SIDES = (0.0, math.pi, -math.pi / 2)  # axis pointing to the right, left, top border


def _pass_geometry(cfg: SynthConfig, side: int, half_width_px: float, jaw_len_px: float,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """Entry axis, normal, path centre, withdrawal and sweep of a pass from border ``side`` (jittered)."""
    w, h = cfg.width_px, cfg.height_px
    img_c = np.array([(w - 1) / 2, (h - 1) / 2])
    phi = _SIDES[side] + math.radians(rng.uniform(-ENTRY_JITTER_DEG, ENTRY_JITTER_DEG))
    axis = np.array([math.cos(phi), math.sin(phi)])
    normal = np.array([-axis[1], axis[0]])
    # path centre on the entry axis through the image centre: insertion 0 = entry border,
    # 0.5 = centre, 1 = opposite border
    reach_in = _exit_distance(img_c, axis, w, h)
    reach_out = _exit_distance(img_c, -axis, w, h)
    f = cfg.insertion_frac
    along = (1 - 2 * f) * reach_in if f <= 0.5 else -(2 * f - 1) * reach_out
    target = img_c + axis * along + normal * rng.uniform(-TARGET_JITTER, TARGET_JITTER) * min(w, h)
    sweep = cfg.sweep_frac * min(w, h)
    margin = jaw_len_px + 2 * half_width_px + 2
    rho_out = max(_exit_distance(target + normal * sweep, axis, w, h),
                  _exit_distance(target - normal * sweep, axis, w, h)) + margin
    return axis, normal, target, float(rho_out), float(sweep)


def _style(cfg: SynthConfig, k: int) -> str:
    return cfg.instrument_style if cfg.instrument_style != "alternate" else ("metal", "black")[k % 2]


def plan_passes(cfg: SynthConfig, half_width_px: float, jaw_len_px: float, rng: np.random.Generator,
                rest_rng: np.random.Generator | None = None,
                concurrent_rng: np.random.Generator | None = None) -> list[PassPlan]:
    """Timing and geometry of every pass (entries from the left, right and top borders in turn, jittered).

    The ``n_passes`` regular passes come first, in time order; with
    ``rest_duration_frac`` one of them (drawn from ``rest_rng``) rests and the
    others are shorter by its rest; the ``n_concurrent_passes`` overlapping
    passes (drawn from ``concurrent_rng``) follow in the list, so they are drawn
    on top.
    """
    t_last = cfg.n_frames - 1
    n = cfg.n_passes
    if n == 0:
        return []
    span = cfg.pass_end_frac - cfg.pass_start_frac
    rest = float(cfg.rest_duration_frac)
    dur = (span - (n - 1) * cfg.pass_gap_frac - rest) / n
    resting = -1
    if rest > 0:
        resting = int((rest_rng if rest_rng is not None else np.random.default_rng(0)).integers(0, n))
    first_side = int(rng.integers(0, 3))
    plans = []
    sides = []
    for k in range(n):
        start = (cfg.pass_start_frac + k * (dur + cfg.pass_gap_frac) + (rest if 0 <= resting < k else 0.0)) * t_last
        hold = rest * t_last if k == resting else 0.0
        end = start + dur * t_last + hold
        side = (first_side + k) % 3
        axis, normal, target, rho_out, sweep = _pass_geometry(cfg, side, half_width_px, jaw_len_px, rng)
        plans.append(PassPlan(t_start=start, t_end=end, target_xy=target, axis_xy=axis, normal_xy=normal,
                              rho_out_px=rho_out, sweep_px=sweep, style=_style(cfg, k), hold_frames=hold))
        sides.append(side)
    if cfg.n_concurrent_passes:
        crng = concurrent_rng if concurrent_rng is not None else np.random.default_rng(0)
        overlapped = crng.choice(n, size=cfg.n_concurrent_passes, replace=False)
        latest_end = cfg.pass_end_frac * t_last
        for j, k in enumerate(sorted(int(v) for v in overlapped)):
            base = plans[k]
            length = dur * t_last
            start = base.t_start + crng.uniform(*CONCURRENT_START_RANGE) * (base.t_end - base.t_start)
            start = max(min(start, latest_end - length), 0.0)
            side = (sides[k] + 1 + int(crng.integers(0, 2))) % 3  # another border than the pass it overlaps
            axis, normal, target, rho_out, sweep = _pass_geometry(cfg, side, half_width_px, jaw_len_px, crng)
            plans.append(PassPlan(t_start=start, t_end=start + length, target_xy=target, axis_xy=axis,
                                  normal_xy=normal, rho_out_px=rho_out, sweep_px=sweep, style=_style(cfg, n + j)))
    return plans


def pass_tau(plan: PassPlan, t: float) -> float | None:
    """Pass phase ``tau`` in (0, 1) at frame ``t`` (held at 1/2 during a rest), or None outside the pass."""
    if not plan.t_start < t < plan.t_end:
        return None
    if plan.hold_frames == 0:
        return (t - plan.t_start) / (plan.t_end - plan.t_start)
    motion = plan.t_end - plan.t_start - plan.hold_frames
    dt = t - plan.t_start
    if dt <= 0.5 * motion:
        return dt / motion
    if dt <= 0.5 * motion + plan.hold_frames:
        return 0.5
    return (dt - plan.hold_frames) / motion


def insertion(tau: float) -> float:
    """Insertion ``e(tau) = 1 - (1 - sin(pi tau))^2`` (0 at both ends of a pass, 1 at its middle)."""
    return 1.0 - (1.0 - math.sin(math.pi * tau)) ** 2


def tip_pose(plan: PassPlan, t: float) -> np.ndarray | None:
    """Tip position ``p(tau)``, shape (2,), float64, or None when the pass is not active at ``t``."""
    tau = pass_tau(plan, t)
    if tau is None:
        return None
    rho = plan.rho_out_px * (1.0 - insertion(tau))
    lam = -plan.sweep_px * math.cos(math.pi * tau)
    return plan.target_xy + plan.axis_xy * rho + plan.normal_xy * lam


def pose_matrix(plan: PassPlan, tip_xy: np.ndarray, sprite: InstrumentSprite,
                shift_x_px: float = 0.0, shear_per_s: float = 0.0, *, axis_xy: np.ndarray | None = None,
                normal_xy: np.ndarray | None = None) -> np.ndarray:
    """2x3 float64 sprite-pixel -> image-pixel matrix for a tip position.

    ``x = p + s a + r n`` with ``s = col - origin_col``, ``r = row - origin_row``;
    ``shift_x_px`` and ``shear_per_s`` move each sprite pixel by
    ``-(shift_x_px + shear_per_s * s)`` along image x (the right stereo view).
    ``axis_xy`` / ``normal_xy`` replace the plan's (a camera shake rotates them).
    """
    a = plan.axis_xy if axis_xy is None else axis_xy
    n = plan.normal_xy if normal_xy is None else normal_xy
    lin = np.array([[a[0] - shear_per_s, n[0]], [a[1], n[1]]])
    oc, orow = sprite.origin_sr
    off = tip_xy - np.array([shift_x_px, 0.0]) - lin @ np.array([oc, orow])
    return np.hstack([lin, off[:, None]])
