"""Pure maths of the synthetic scene: deformation, camera, light and their inverses.

Everything here is a function of the drawn :class:`SceneParams` and the frame
index; nothing holds sequence state. See :mod:`amfst_cv.synth` for the model.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .config import SynthConfig

# Ranges of the per-clip random draws (design constants of the scene model; lengths are
# shares of the image size in texture pixels, frequencies in cycles per clip).
BREATH_CENTRE_RANGE = 0.15            # breathing centre offset from the view centre
BREATH_ANISO_RANGE = (0.6, 1.0)       # y weight of the breathing strain (x weight 1)
PUSH_CENTRE_RANGE = 0.32              # push centres within +-this share of the view
PAN_FREQ_RANGE = (0.4, 0.9)
ROLL_FREQ_RANGE = (0.4, 0.8)
LIGHT_FREQ_RANGE = (0.5, 1.2)
N_RELIEF_WAVES = 3                    # sinusoids of the disparity relief
RELIEF_WAVELENGTH_RANGE = (0.5, 1.2)  # share of the image width
PAN_FREQ_MEAN = 0.5 * (PAN_FREQ_RANGE[0] + PAN_FREQ_RANGE[1])  # pan_period_frames scales by freq / mean
SHAKE_FREQ_RANGE = (0.15, 0.3)        # shake jitter, cycles per frame
SHAKE_START_RANGE = (0.05, 0.95)      # shakes are spread over this clip interval
N_SMOKE_WAVES = 5                     # sinusoids of the smoke field
SMOKE_WAVELENGTH_RANGE = (0.7, 1.4)   # times smoke_scale_frac * W
SMOKE_RAMP_SHARE = 0.25               # the smoke fades in / out over this share of its interval
SPECULAR_AXIS_RANGE = (0.6, 1.5)      # per-axis sigma of a highlight, times its radius
SPECULAR_OFFSET_MIN = 0.25            # least offset of a highlight from the light centre, times the spread

# Random streams of the harder conditions (seeded as [seed, stream]; 1-4 are used by
# amfst_cv.synth.clip), one per condition so that switching one never changes the others.
STREAM_SHAKE, STREAM_SMOKE, STREAM_SPECULAR, STREAM_REST, STREAM_CONCURRENT = 5, 6, 7, 8, 9

__all__ = ["SceneParams", "draw_scene", "deformation", "camera", "camera_matrix", "forward_map",
           "inverse_map", "light_gain", "light_centre", "tint", "tissue_disparity", "smooth_window",
           "zoom_profile", "shake_matrix", "smoke_alpha", "specular_blobs"]

_EMPTY = np.zeros(0)


@dataclasses.dataclass(frozen=True)
class SceneParams:
    """The random draws of one clip (all lengths in texture pixels).

    Attributes
    ----------
    texture_wh : (int, int)
        Size of the resized texture.
    tex_centre_xy : numpy.ndarray, shape (2,), float64
        Texture point at the image centre at zoom 1 without pan.
    img_centre_xy : numpy.ndarray, shape (2,), float64
        Image centre ``((W-1)/2, (H-1)/2)``, pixels.
    breath_centre_xy : numpy.ndarray, shape (2,), float64
    breath_phase : float
        Radians.
    breath_aniso : numpy.ndarray, shape (2,), float64
        Per-axis weight of the breathing strain.
    push_centre_xy : numpy.ndarray, shape (K, 2), float64
    push_sigma : numpy.ndarray, shape (K,), float64
    push_vec_xy : numpy.ndarray, shape (K, 2), float64
        Peak displacement of each push.
    push_t0, push_dur : numpy.ndarray, shape (K,), float64
        Start frame and duration (frames) of each push.
    pan_freq, pan_phase : numpy.ndarray, shape (2,), float64
        Cycles per clip and radians of the x / y pan.
    roll_freq, roll_phase : float
    light_freq, light_phase : numpy.ndarray, shape (2,), float64
    tint_dir : numpy.ndarray, shape (3,), float64
        Per-channel (BGR) direction of the colour drift, in [-1, 1].
    relief_k_xy : numpy.ndarray, shape (M, 2), float64
        Wave vectors of the disparity relief, radians per texture pixel.
    relief_phase : numpy.ndarray, shape (M,), float64
    tilt_dir : numpy.ndarray, shape (2,), float64
        Unit direction of the tissue plane's disparity gradient.
    shake_t0 : numpy.ndarray, shape (S,), float64
        Start frames of the shakes (empty without).
    shake_freq, shake_phase : numpy.ndarray, shape (S, 3), float64
        Cycles per frame and radians of each shake's x, y and rotation jitter.
    smoke_t0 : float
        First frame of the smoke interval (NaN without smoke).
    smoke_k_xy : numpy.ndarray, shape (M, 2), float64
        Wave vectors of the smoke field, radians per pixel.
    smoke_phase : numpy.ndarray, shape (M,), float64
    smoke_drift_xy : numpy.ndarray, shape (2,), float64
        Smoke drift, pixels per frame.
    specular_offset_xy : numpy.ndarray, shape (J, 2), float64
        Highlight offsets from the light centre, pixels.
    specular_sigma_xy : numpy.ndarray, shape (J, 2), float64
        Highlight Gaussian widths along their own axes, pixels.
    specular_angle : numpy.ndarray, shape (J,), float64
        Highlight orientations, radians.
    """

    texture_wh: tuple[int, int]
    tex_centre_xy: np.ndarray
    img_centre_xy: np.ndarray
    breath_centre_xy: np.ndarray
    breath_phase: float
    breath_aniso: np.ndarray
    push_centre_xy: np.ndarray
    push_sigma: np.ndarray
    push_vec_xy: np.ndarray
    push_t0: np.ndarray
    push_dur: np.ndarray
    pan_freq: np.ndarray
    pan_phase: np.ndarray
    roll_freq: float
    roll_phase: float
    light_freq: np.ndarray
    light_phase: np.ndarray
    tint_dir: np.ndarray
    relief_k_xy: np.ndarray
    relief_phase: np.ndarray
    tilt_dir: np.ndarray
    shake_t0: np.ndarray = dataclasses.field(default_factory=lambda: _EMPTY)
    shake_freq: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    shake_phase: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    smoke_t0: float = math.nan
    smoke_k_xy: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    smoke_phase: np.ndarray = dataclasses.field(default_factory=lambda: _EMPTY)
    smoke_drift_xy: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))
    specular_offset_xy: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    specular_sigma_xy: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    specular_angle: np.ndarray = dataclasses.field(default_factory=lambda: _EMPTY)


def _draw_hard(cfg: SynthConfig) -> dict:
    """Parameters of the harder conditions, each from its own stream (empty when a condition is off)."""
    out: dict = {}
    t_last = cfg.n_frames - 1
    if cfg.n_shakes:
        rng = np.random.default_rng([cfg.seed, STREAM_SHAKE])
        n = cfg.n_shakes
        lo, hi = SHAKE_START_RANGE[0] * t_last, SHAKE_START_RANGE[1] * t_last - cfg.shake_duration_frames
        seg = max(hi - lo, 0.0) / n
        out["shake_t0"] = lo + seg * (np.arange(n) + rng.uniform(0, 1, n))  # one per share of the clip
        out["shake_freq"] = rng.uniform(*SHAKE_FREQ_RANGE, (n, 3))
        out["shake_phase"] = rng.uniform(0, 2 * math.pi, (n, 3))
    if cfg.smoke_alpha_max > 0:
        rng = np.random.default_rng([cfg.seed, STREAM_SMOKE])
        out["smoke_t0"] = float(rng.uniform(0, 1) * (1 - cfg.smoke_duration_frac) * t_last)
        m = N_SMOKE_WAVES
        angle = rng.uniform(0, 2 * math.pi, m)
        wavelength = rng.uniform(*SMOKE_WAVELENGTH_RANGE, m) * cfg.smoke_scale_frac * cfg.width_px
        out["smoke_k_xy"] = (2 * math.pi / wavelength)[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)
        out["smoke_phase"] = rng.uniform(0, 2 * math.pi, m)
        drift = rng.uniform(0, 2 * math.pi)
        out["smoke_drift_xy"] = cfg.smoke_drift_px_per_frame * np.array([math.cos(drift), math.sin(drift)])
    if cfg.n_light_speculars:
        rng = np.random.default_rng([cfg.seed, STREAM_SPECULAR])
        j = cfg.n_light_speculars
        angle = rng.uniform(0, 2 * math.pi, j)
        radius = rng.uniform(SPECULAR_OFFSET_MIN, 1.0, j) * cfg.light_specular_spread_frac * cfg.width_px
        out["specular_offset_xy"] = radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)
        r = cfg.light_specular_radius_frac * min(cfg.width_px, cfg.height_px)
        out["specular_sigma_xy"] = r * rng.uniform(*SPECULAR_AXIS_RANGE, (j, 2))
        out["specular_angle"] = rng.uniform(0, math.pi, j)
    return out


def draw_scene(cfg: SynthConfig, texture_wh: tuple[int, int], rng: np.random.Generator) -> SceneParams:
    """Draw the clip's deformation, camera, light and relief parameters.

    Parameters
    ----------
    cfg : SynthConfig
    texture_wh : (int, int)
        Size of the resized texture, texture pixels.
    rng : numpy.random.Generator
        Consumed in a fixed order (determinism).
    """
    w, h = cfg.width_px, cfg.height_px
    tex_c = np.array([cfg.texture_centre_x_frac * (texture_wh[0] - 1), cfg.texture_centre_y_frac * (texture_wh[1] - 1)])
    img_c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    view = np.array([w, h], dtype=np.float64)
    breath_c = tex_c + rng.uniform(-BREATH_CENTRE_RANGE, BREATH_CENTRE_RANGE, 2) * view
    breath_phase = float(rng.uniform(0, 2 * math.pi))
    breath_aniso = np.array([1.0, rng.uniform(*BREATH_ANISO_RANGE)])
    k = int(rng.integers(cfg.n_pushes_min, cfg.n_pushes_max + 1))
    push_c = tex_c + rng.uniform(-PUSH_CENTRE_RANGE, PUSH_CENTRE_RANGE, (k, 2)) * view
    push_sigma = rng.uniform(cfg.push_sigma_frac_min, cfg.push_sigma_frac_max, k) * w
    angle = rng.uniform(0, 2 * math.pi, k)
    push_vec = (cfg.push_amp_over_sigma * push_sigma)[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)
    t_last = cfg.n_frames - 1
    push_dur = rng.uniform(cfg.push_duration_frac_min, cfg.push_duration_frac_max, k) * t_last
    push_t0 = rng.uniform(0, 1, k) * np.maximum(t_last - push_dur, 0)
    pan_freq = rng.uniform(*PAN_FREQ_RANGE, 2)
    pan_phase = rng.uniform(0, 2 * math.pi, 2)
    roll_freq = float(rng.uniform(*ROLL_FREQ_RANGE))
    roll_phase = float(rng.uniform(0, 2 * math.pi))
    light_freq = rng.uniform(*LIGHT_FREQ_RANGE, 2)
    light_phase = rng.uniform(0, 2 * math.pi, 2)
    tint_dir = rng.uniform(-1, 1, 3)
    tint_dir /= max(np.abs(tint_dir).max(), 1e-9)
    n_relief = N_RELIEF_WAVES
    relief_angle = rng.uniform(0, 2 * math.pi, n_relief)
    relief_wavelength = rng.uniform(*RELIEF_WAVELENGTH_RANGE, n_relief) * w
    relief_k = (2 * math.pi / relief_wavelength)[:, None] * np.stack([np.cos(relief_angle), np.sin(relief_angle)], 1)
    relief_phase = rng.uniform(0, 2 * math.pi, n_relief)
    tilt_angle = rng.uniform(0, 2 * math.pi)
    return SceneParams(
        texture_wh=texture_wh, tex_centre_xy=tex_c, img_centre_xy=img_c, breath_centre_xy=breath_c,
        breath_phase=breath_phase, breath_aniso=breath_aniso, push_centre_xy=push_c, push_sigma=push_sigma,
        push_vec_xy=push_vec, push_t0=push_t0, push_dur=push_dur, pan_freq=pan_freq, pan_phase=pan_phase,
        roll_freq=roll_freq, roll_phase=roll_phase, light_freq=light_freq, light_phase=light_phase,
        tint_dir=tint_dir, relief_k_xy=relief_k, relief_phase=relief_phase,
        tilt_dir=np.array([math.cos(tilt_angle), math.sin(tilt_angle)]), **_draw_hard(cfg),
    )


def smooth_window(t: float, t0: np.ndarray, dur: np.ndarray) -> np.ndarray:
    """``gamma(t) = sin^2(pi (t - t0) / dur)`` inside ``[t0, t0 + dur]``, else 0 (C1-smooth bump)."""
    s = (t - t0) / dur
    inside = (s > 0) & (s < 1)
    return np.where(inside, np.sin(np.pi * np.clip(s, 0, 1)) ** 2, 0.0)


def zoom_profile(tau: float, cfg: SynthConfig) -> float:
    """Zoom ``s(tau)``: raised cosine from 1 up to ``zoom_max`` at ``zoom_peak_frac``, then down to ``zoom_end``."""
    p = cfg.zoom_peak_frac
    if tau <= p:
        return 1.0 + (cfg.zoom_max - 1.0) * (0.5 - 0.5 * math.cos(math.pi * tau / p))
    q = (tau - p) / max(1.0 - p, 1e-9)
    return cfg.zoom_end + (cfg.zoom_max - cfg.zoom_end) * (0.5 + 0.5 * math.cos(math.pi * q))


def _tau(t: float, cfg: SynthConfig) -> float:
    return t / (cfg.n_frames - 1)


def _deform_parts(ux: np.ndarray, uy: np.ndarray, t: float, cfg: SynthConfig,
                  sp: SceneParams) -> tuple[np.ndarray, np.ndarray]:
    """``D(u, t)`` on separate x / y arrays (contiguous, in-place maths: this is the render's hot loop)."""
    dt = ux.dtype.type
    sig_b = cfg.breath_sigma_frac * cfg.width_px
    beta = cfg.breath_amp * math.sin(2 * math.pi * t / cfg.breath_period_frames + sp.breath_phase)
    rx = ux - dt(sp.breath_centre_xy[0])
    ry = uy - dt(sp.breath_centre_xy[1])
    env = rx * rx
    env += ry * ry
    env *= dt(-0.5 / sig_b ** 2)
    np.exp(env, out=env)
    env *= dt(beta)
    dx = rx * env
    dy = ry * env
    dx *= dt(sp.breath_aniso[0])
    dy *= dt(sp.breath_aniso[1])
    gammas = smooth_window(t, sp.push_t0, sp.push_dur)
    for k in np.flatnonzero(gammas > 0):
        np.subtract(ux, dt(sp.push_centre_xy[k, 0]), out=rx)
        np.subtract(uy, dt(sp.push_centre_xy[k, 1]), out=ry)
        rx *= rx
        ry *= ry
        rx += ry
        rx *= dt(-0.5 / sp.push_sigma[k] ** 2)
        np.exp(rx, out=rx)
        rx *= dt(gammas[k])
        dx += rx * dt(sp.push_vec_xy[k, 0])
        dy += rx * dt(sp.push_vec_xy[k, 1])
    return dx, dy


def deformation(u_xy: np.ndarray, t: float, cfg: SynthConfig, sp: SceneParams) -> np.ndarray:
    """Tissue displacement ``D(u, t)`` at texture points ``u``.

    ``D(u, t) = beta(t) (u - c_b) * a_b * exp(-|u - c_b|^2 / (2 sigma_b^2))``
    ``+ sum_k gamma_k(t) v_k exp(-|u - p_k|^2 / (2 sigma_k^2))``
    (breathing plus local pushes, see the package docstring).

    Parameters
    ----------
    u_xy : numpy.ndarray, shape (..., 2), float32 or float64, texture pixels
    t : float
        Frame index.

    Returns
    -------
    numpy.ndarray, shape (..., 2), same dtype as ``u_xy``, texture pixels
    """
    ux = np.ascontiguousarray(u_xy[..., 0])
    uy = np.ascontiguousarray(u_xy[..., 1])
    dx, dy = _deform_parts(ux, uy, t, cfg, sp)
    return np.stack([dx, dy], -1)


def camera(t: float, cfg: SynthConfig, sp: SceneParams) -> tuple[float, float, np.ndarray]:
    """Camera state at frame ``t``: zoom ``s_t``, roll ``theta_t`` (radians), texture point ``c_t`` at the centre."""
    tau = _tau(t, cfg)
    s = zoom_profile(tau, cfg)
    theta = math.radians(cfg.roll_max_deg) * math.sin(2 * math.pi * sp.roll_freq * tau + sp.roll_phase)
    if cfg.pan_period_frames > 0:  # hand-held: a period in frames, whatever the clip length
        phase = 2 * math.pi * (sp.pan_freq / PAN_FREQ_MEAN) * (t / cfg.pan_period_frames) + sp.pan_phase
        pan = cfg.pan_frac * cfg.width_px * np.sin(phase)
    else:
        pan = cfg.pan_frac * cfg.width_px * np.sin(2 * math.pi * sp.pan_freq * tau + sp.pan_phase)
    return s, theta, sp.tex_centre_xy + pan


def shake_matrix(t: float, cfg: SynthConfig, sp: SceneParams) -> np.ndarray | None:
    """2x3 float64 image-space motion ``S_t`` of the camera shakes at ``t``, or None outside every shake.

    ``S_t x = c_img + delta_t + R(psi_t) (x - c_img)``: each shake adds a
    translation ``delta`` of ``shake_amp_frac * W`` and a rotation ``psi`` of
    ``shake_rot_deg`` per component, sinusoids of 0.15 to 0.3 cycles per frame
    under a ``sin^2`` envelope of ``shake_duration_frames``.
    """
    if sp.shake_t0.size == 0:
        return None
    env = smooth_window(t, sp.shake_t0, np.full(sp.shake_t0.shape, cfg.shake_duration_frames))
    active = np.flatnonzero(env > 0)
    if active.size == 0:
        return None
    wave = np.sin(2 * math.pi * sp.shake_freq[active] * t + sp.shake_phase[active])  # (k, 3)
    jitter = (env[active, None] * wave).sum(0)
    delta = cfg.shake_amp_frac * cfg.width_px * jitter[:2]
    psi = math.radians(cfg.shake_rot_deg) * float(jitter[2])
    rot = np.array([[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]])
    return np.hstack([rot, (sp.img_centre_xy + delta - rot @ sp.img_centre_xy)[:, None]])


def camera_matrix(t: float, cfg: SynthConfig, sp: SceneParams, *, shake: bool = True) -> np.ndarray:
    """2x3 float64 matrix of ``A_t``: ``x = c_img + s_t R(theta_t) (u' - c_t)``, then the shake ``S_t``.

    ``shake=False`` gives the camera without its shakes.
    """
    s, theta, c = camera(t, cfg, sp)
    rot = s * np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    mat = np.hstack([rot, (sp.img_centre_xy - rot @ c)[:, None]])
    sm = shake_matrix(t, cfg, sp) if shake else None
    if sm is None:
        return mat
    return np.hstack([sm[:, :2] @ mat[:, :2], (sm[:, :2] @ mat[:, 2] + sm[:, 2])[:, None]])


def _apply(mat: np.ndarray, p: np.ndarray) -> np.ndarray:
    m = mat.astype(p.dtype)
    return p @ m[:, :2].T + m[:, 2]


def _invert_affine(mat: np.ndarray) -> np.ndarray:
    lin = np.linalg.inv(mat[:, :2])
    return np.hstack([lin, (-lin @ mat[:, 2])[:, None]])


def forward_map(u_xy: np.ndarray, t: float, cfg: SynthConfig, sp: SceneParams, *, shake: bool = True) -> np.ndarray:
    """Exact image position ``x = A_t(u + D(u, t))`` of texture points ``u``.

    Parameters
    ----------
    u_xy : numpy.ndarray, shape (..., 2), float64 recommended, texture pixels
    shake : bool
        Include the camera shakes (False: the camera without them).

    Returns
    -------
    numpy.ndarray, shape (..., 2), image pixels
    """
    return _apply(camera_matrix(t, cfg, sp, shake=shake), u_xy + deformation(u_xy, t, cfg, sp))


def inverse_map(x_xy: np.ndarray, t: float, cfg: SynthConfig, sp: SceneParams, *, shake: bool = True) -> np.ndarray:
    """Texture point ``u`` seen at image position ``x``: ``u' = A_t^-1 x``, then ``u <- u' - D(u, t)``.

    The fixed-point iteration converges because ``|grad D| < 1`` (a contraction);
    its error shrinks by about ``max |grad D|`` (about 0.2 here) per iteration.

    Parameters
    ----------
    x_xy : numpy.ndarray, shape (..., 2), image pixels

    Returns
    -------
    numpy.ndarray, shape (..., 2), same dtype, texture pixels
    """
    m = _invert_affine(camera_matrix(t, cfg, sp, shake=shake))
    dt = x_xy.dtype.type
    x = x_xy[..., 0]
    y = x_xy[..., 1]
    px = x * dt(m[0, 0]) + y * dt(m[0, 1]) + dt(m[0, 2])
    py = x * dt(m[1, 0]) + y * dt(m[1, 1]) + dt(m[1, 2])
    ux, uy = px, py
    for _ in range(cfg.inverse_iterations):
        dx, dy = _deform_parts(ux, uy, t, cfg, sp)
        ux = px - dx
        uy = py - dy
    return np.stack([ux, uy], -1)


def light_gain(x_xy: np.ndarray, t: float, cfg: SynthConfig, sp: SceneParams) -> np.ndarray:
    """Brightness factor ``g(t) (f + (1 - f) exp(-|x - l_t|^2 / (2 sigma_l^2)))`` at image points.

    ``l_t`` moves on a Lissajous path around the image centre, ``g(t)`` falls
    linearly by ``gain_change`` over the clip, ``f = light_floor``.

    Returns
    -------
    numpy.ndarray, shape (...,), float32
    """
    tau = _tau(t, cfg)
    centre = light_centre(t, cfg, sp)
    sigma = cfg.light_sigma_frac * math.hypot(cfg.width_px, cfg.height_px)
    q = x_xy.astype(np.float32) - centre.astype(np.float32)
    vignette = np.exp((q[..., 0] ** 2 + q[..., 1] ** 2) * np.float32(-0.5 / sigma ** 2))
    g = 1.0 - cfg.gain_change * tau
    return (np.float32(g) * (np.float32(cfg.light_floor) + np.float32(1 - cfg.light_floor) * vignette))


def light_centre(t: float, cfg: SynthConfig, sp: SceneParams) -> np.ndarray:
    """Image position ``l_t`` of the light's centre (a Lissajous path around the image centre), shape (2,)."""
    size = np.array([cfg.width_px, cfg.height_px], dtype=np.float64)
    return sp.img_centre_xy + cfg.light_path_frac * size * np.sin(2 * math.pi * sp.light_freq * _tau(t, cfg)
                                                                  + sp.light_phase)


def specular_blobs(t: float, cfg: SynthConfig, sp: SceneParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left-view highlights tied to the light at ``t``: centres ``l_t + offset_j`` (J, 2), sigmas (J, 2), angles (J,)."""
    return light_centre(t, cfg, sp) + sp.specular_offset_xy, sp.specular_sigma_xy, sp.specular_angle


def smoke_alpha(x_xy: np.ndarray, t: float, cfg: SynthConfig, sp: SceneParams) -> np.ndarray | None:
    """Blend weight of the smoke haze at image points ``x`` (None outside the smoke interval).

    ``alpha = alpha_max e(t) smoothstep(1/2 + f(x - v t) / 2)`` with ``f`` a sum of
    ``N_SMOKE_WAVES`` sinusoids of about ``smoke_scale_frac * W`` wavelength
    (scaled to unit variance), drifting at ``v``, and ``e(t)`` a smooth
    trapezoid over the interval (fade in and out over ``SMOKE_RAMP_SHARE`` of it).

    Returns
    -------
    numpy.ndarray, shape (...,), float32, in [0, smoke_alpha_max], or None
    """
    if not math.isfinite(sp.smoke_t0):
        return None
    dur = cfg.smoke_duration_frac * (cfg.n_frames - 1)
    s = (t - sp.smoke_t0) / max(dur, 1e-9)
    if not 0 < s < 1:
        return None
    ramp = min(s, 1 - s) / SMOKE_RAMP_SHARE
    env = 1.0 if ramp >= 1 else ramp * ramp * (3 - 2 * ramp)
    q = x_xy.astype(np.float64) - sp.smoke_drift_xy * t
    f = np.zeros(q.shape[:-1])
    for kv, ph in zip(sp.smoke_k_xy, sp.smoke_phase):
        f += np.sin(q @ kv + ph)
    v = np.clip(0.5 + 0.5 * f / math.sqrt(len(sp.smoke_phase) / 2.0), 0.0, 1.0)
    return (cfg.smoke_alpha_max * env * v * v * (3 - 2 * v)).astype(np.float32)


def tint(t: float, cfg: SynthConfig, sp: SceneParams) -> np.ndarray:
    """Per-channel (BGR) colour gain ``1 + tint_change * tau * dir``, shape (3,), float32."""
    return (1.0 + cfg.tint_change * _tau(t, cfg) * sp.tint_dir).astype(np.float32)


def tissue_disparity(u_xy: np.ndarray, t: float, cfg: SynthConfig, sp: SceneParams) -> np.ndarray:
    """Left-view disparity of the tissue material point ``u`` at frame ``t``, pixels.

    ``d(u, t) = s_t (d_0 + tilt . (u - c_tex) / W + relief(u)) + sum_k gamma_k(t) h exp(-|u - p_k|^2 / 2 sigma_k^2)``:
    a tilted plane with a smooth sinusoidal relief, carried by the tissue,
    scaled by the zoom (disparity ~ 1 / depth, and the scope approaching by a
    factor ``s_t`` shrinks the depth by the same factor), plus pushes lifting
    the tissue towards the camera.

    Returns
    -------
    numpy.ndarray, shape (...,), float32
    """
    s = zoom_profile(_tau(t, cfg), cfg)
    du = u_xy.astype(np.float64) - sp.tex_centre_xy
    base = cfg.disparity_mean_px + cfg.disparity_tilt_px * (du @ sp.tilt_dir) / cfg.width_px
    relief = np.zeros(du.shape[:-1])
    for kv, ph in zip(sp.relief_k_xy, sp.relief_phase):
        relief += np.sin(du @ kv + ph)
    d = s * (base + cfg.disparity_bump_px * relief / len(sp.relief_phase))
    gammas = smooth_window(t, sp.push_t0, sp.push_dur)
    for k in np.flatnonzero(gammas > 0):
        q = u_xy.astype(np.float64) - sp.push_centre_xy[k]
        d += gammas[k] * cfg.push_disparity_px * np.exp(-(q ** 2).sum(-1) / (2 * sp.push_sigma[k] ** 2))
    return d.astype(np.float32)
