r"""Synthetic endoscopic clips with exact dense ground truth (SPEC 7.3).

A clip is rendered from a real endoscopic image (the bundled SurgT frame
``samples/surgt/texture_left0.jpg``, 1280x1024, Apache-2.0) by a forward model
whose every part is known, so each tissue point's true position, its
occlusion by the instrument and its disparity are exact in every frame.

>>> from amfst_cv.synth import SynthConfig, SyntheticClip
>>> clip = SyntheticClip(SynthConfig.small(seed=0))
>>> clip.tracks_xy.shape, clip.frame(5).shape
((40, 64, 2), (128, 160, 3))

Scene model
-----------
Texture coordinates ``u`` (pixels of the texture, resized once so that one
texture pixel is one image pixel at zoom 1 and the view covers
``view_fraction`` of it, centred at ``c_tex`` below the frame's own dark
instrument) move under

* **tissue deformation** ``u' = u + D(u, t)``,

  .. math::

     D(u, t) = \beta(t)\, a_b \odot (u - c_b)\, e^{-|u - c_b|^2 / 2\sigma_b^2}
             + \sum_{k=1}^{K} \gamma_k(t)\, v_k\, e^{-|u - p_k|^2 / 2\sigma_k^2},

  breathing ``beta(t) = b sin(2 pi t / P + phi)`` (a periodic, slightly
  anisotropic radial expansion of a few percent, ``a_b`` the per-axis weights)
  plus ``K`` in 1..3 local pushes of width ``sigma_k`` and peak displacement
  ``v_k`` that come and go, ``gamma_k(t) = sin^2(pi (t - t0_k) / T_k)`` on their
  window. ``|grad D|`` stays near 0.2, so ``u -> u + D`` is invertible;
* **camera** ``x = A_t(u') = c_img + s_t R(theta_t) (u' - c_t)``: zoom ``s_t``
  rising from 1 to ``zoom_max`` (1.3) as the scope approaches and settling at
  ``zoom_end``, roll ``theta_t`` of a few degrees, pan ``c_t = c_tex + pan(t)``,
  all smooth sinusoids/raised cosines of the clip phase ``tau = t / (T - 1)``.

Ground truth is the forward model applied to the query points' texture
coordinates: ``tracks_xy[t, p] = A_t(u_p + D(u_p, t))`` (float64, exact).

Rendering uses the **inverse** map per pixel ``x``: ``u' = A_t^{-1} x``, then the
fixed-point iteration ``u <- u' - D(u, t)`` (a contraction; error x0.2 per
iteration), solved on a grid of ``SynthConfig.grid_px`` spacing (a power of
two chosen from the sharpest push) and bilinearly upsampled (exact for the
affine part, about 0.02 px for the smooth deformation; tested < 0.05 px),
then ``cv.remap`` of the texture (``BORDER_REFLECT`` as a safety net; the
pan and roll stay inside the texture by construction).

**Appearance change** (without it matching straight to frame 0 would be
trivial): a moving light ``g(t) (f + (1 - f) exp(-|x - l_t|^2 / 2 sigma_l^2))``
whose centre ``l_t`` travels on a Lissajous path, a global gain falling by
``gain_change`` over the clip, a per-channel tint drift
``1 + tint_change * tau * dir``, and seeded sensor noise (``noise_sigma``
grey levels; a uniform random byte per sample mapped to a normal quantile).

**Instrument** (:mod:`amfst_cv.synth.instrument`): a sprite with a jawed tip,
a wrist and a long shaft, metal grey or black, shaded as a lit cylinder with a
specular stripe, dark marking bands, grain and scratches, so that a
frame-to-frame tracker locks onto it and is dragged along when it passes over
tissue points. Each of ``n_passes`` passes enters from a border (right, left,
top in turn, jittered), reaches past the image centre while sweeping sideways,
and leaves; the tool is absent at frame 0 and at the last frame. ``mask(t)``
is the binary sprite shape warped with nearest-neighbour sampling (the image
uses the same shape anti-aliased), and
``occluded[t, p] = mask_t(round(tracks_xy[t, p]))`` or the point is outside
``[0, W-1] x [0, H-1]``.

**Query points**: the image (minus ``margin_frac``) is cut into about
``cells_per_point * N`` square cells; in each cell the pixel with the largest
minimum eigenvalue of the structure tensor (``cv.cornerMinEigenVal`` on frame 0,
the ``goodFeaturesToTrack`` score) in the cell's inner part is a candidate;
candidates below ``texture_quality * max`` are dropped, and with
``keep_in_view`` so are those whose truth leaves the image during the clip;
the ``N`` best remain (spread over the view, on textured tissue, at least two
cell insets apart). With the default preset about a third of them are
occluded by the instrument at least once.

**Stereo**: the tissue's left-view disparity is a property of the material
point, ``d(u, t) = s_t (d_0 + tilt . (u - c_tex) / W + relief(u)) + lift_k(t)``
(zoom ``s_t`` shrinks depth by the same factor, pushes lift the tissue), the
instrument is nearer: ``d = s_t d_0 + offset + slope * s`` along its shaft.
The right view shows the tissue point seen in the left view at ``x_l`` at
``x_r = x_l - d`` (rectified stereo): each right pixel solves
``x_l = x_r + d(u(x_l))`` by fixed-point iteration; the instrument sprite is
shifted and sheared by its own disparity. Depth ``Z = f B / d`` with
``f = focal_frac * W`` and ``B = baseline_mm``.

Hard preset
-----------
:meth:`SynthConfig.hard` (``amfst synth OUT --preset hard``) adds what real
footage has and the easy clips lack. Each condition is its own field of
:class:`SynthConfig`, with its own random stream, and its default is a no-op
(the ``default`` and ``small`` presets render bit-identical frames and truth):

* **long hand-held clip**: 300 frames at 10 frames/s; ``pan_period_frames``
  (30) gives the pan a period in frames instead of cycles per clip, so the view
  sways by about 10 px between frames (``pan_frac`` 0.06);
* **zoom and roll**: ``zoom_max`` 1.5, ``roll_max_deg`` 18;
* **camera shakes** (``n_shakes`` 2, ``shake_duration_frames`` 10,
  ``shake_amp_frac`` 0.03, ``shake_rot_deg`` 1.5): bursts of image-space
  translation and rotation jitter ``S_t`` composed onto the camera,
  ``x = S_t A_t(u')``, 20 to 40 px between frames at 640 px; they move the
  instruments too, and the truth and ``keep_in_view`` include them;
* **motion blur** (``motion_blur_exposure_frames`` 0.5): a frame is the mean of
  sub-frame renders of the tissue and instruments over ``t +- exposure / 2``,
  as many as the fastest true image motion needs (``motion_blur_step_px``
  apart, capped by ``motion_blur_max_samples``), so blur follows the shakes,
  the sway and the tools; truth and masks are those of the central time;
* **smoke** (``smoke_alpha_max`` 0.5 over ``smoke_duration_frac`` 0.3 of the
  clip): a blend towards ``smoke_grey_level`` by a smooth drifting field of
  sinusoids of about ``smoke_scale_frac * W`` wavelength, fading in and out;
* **specular highlights tied to the light** (``n_light_speculars`` 4): white
  saturating blobs at fixed offsets from the light centre ``l_t``, added to the
  tissue before the instruments and the light, so they slide over the tissue;
* **two instruments at once** (``n_concurrent_passes`` 1): an extra pass that
  overlaps a regular one in time, from another border, drawn on top;
* **a resting instrument** (``rest_duration_frac`` 0.15: 45 frames): one pass
  stops at full insertion and its tip stays on the tissue point under it
  (following that point's image motion), then leaves.

Smoke and highlights do not occlude: ``tracks_xy`` and ``occluded`` are those
of the same clip without them (the query points are picked on a clean, sharp
frame 0). ``mask`` and ``occluded`` include every instrument;
:meth:`SyntheticClip.instrument_layers` and ``gt.npz``'s
``instrument_planes`` / ``instrument_layers_packed`` keep each one's pixels and
disparity. A 300-frame 640x512 stereo hard clip renders and writes in about
25 s on a 2-core machine.

Files: :mod:`amfst_cv.synth.writer` writes a plain clip (``video.mp4``,
``right.mp4``, ``gt.npz``) or a STIR-layout tree that
:mod:`amfst_cv.evaluation.stir` reads (``amfst synth OUT [--stir-layout]``).

Determinism: every random choice comes from ``numpy.random.default_rng([seed,
stream, ...])`` with a fixed stream per part (scene, passes, sprite, noise per
frame and view), so the same configuration gives identical arrays and
``frame(t)`` needs no earlier frame.
"""
from .clip import SyntheticClip, default_texture_path
from .config import INSTRUMENT_STYLES, SynthConfig
from .writer import (SynthTruth, SynthWriteConfig, blob_segmentation, load_truth, save_truth, stir_calibration,
                     truth_arrays, write_clip, write_stir_layout)

__all__ = ["SynthConfig", "SyntheticClip", "default_texture_path", "INSTRUMENT_STYLES", "SynthWriteConfig",
           "SynthTruth", "truth_arrays", "save_truth", "load_truth", "write_clip", "write_stir_layout",
           "blob_segmentation", "stir_calibration"]
