"""Configuration of the synthetic clip generator (:class:`SynthConfig`)."""
from __future__ import annotations

import dataclasses
from typing import Any

from ..config import Config, check_choice, check_positive, check_range

__all__ = ["SynthConfig", "INSTRUMENT_STYLES"]

#: Instrument looks: ``metal`` (bright grey steel), ``black`` (dark coated shaft),
#: ``alternate`` (metal, black, metal, ... one per pass).
INSTRUMENT_STYLES = ("metal", "black", "alternate")


def _check_int(owner: str, name: str, value: Any, low: int, high: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low or (high is not None and value > high):
        bound = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"{owner}.{name} must be an int {bound}, got {value!r}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class SynthConfig(Config):
    """Parameters of a :class:`~amfst_cv.synth.SyntheticClip` (see the package docstring for the model).

    Lengths ending ``_frac`` are fractions of the image width (``W``) unless
    stated otherwise; texture lengths are in *texture pixels*, which equal
    image pixels at zoom 1 (the texture is resized once so that this holds).

    Attributes
    ----------
    seed : int
        Seed of every random choice (deformation, camera, light, instrument, noise).
    n_frames : int
        Clip length ``T`` (>= 2).
    width_px, height_px : int
        Image size ``W x H``, pixels (multiples of ``render_grid_px`` are not required).
    n_points : int
        Number ``N`` of ground-truth tissue points.
    fps : float
        Frame rate used for the written videos and the STIR file names, frames/s.
    texture_path : str
        Texture image; empty = the bundled SurgT frame ``samples/surgt/texture_left0.jpg``.
    view_fraction : float
        Share of the texture width seen at zoom 1 (the rest is room for pan and roll).
    texture_centre_x_frac, texture_centre_y_frac : float
        Texture point (as a share of the texture's width / height) at the image
        centre at zoom 1; the default looks below the bundled frame's own dark
        instrument at its top edge.
    zoom_max : float
        Peak zoom ``s_max`` (1.3 = the scope approaches by 30 %).
    zoom_peak_frac : float
        Clip fraction ``tau_p`` at which the zoom peaks.
    zoom_end : float
        Zoom at the last frame (the scope withdraws a little).
    roll_max_deg : float
        Roll amplitude, degrees.
    pan_frac : float
        Pan amplitude (fraction of ``W``) in texture pixels.
    breath_amp : float
        Breathing strain amplitude ``b`` (0.03 = 3 % radial expansion at the centre).
    breath_period_frames : float
        Breathing period ``P``, frames.
    breath_sigma_frac : float
        Width ``sigma_b`` of the breathing envelope (fraction of ``W``).
    n_pushes_min, n_pushes_max : int
        Range of the number ``K`` of local pushes (drawn per clip).
    push_sigma_frac_min, push_sigma_frac_max : float
        Range of a push's Gaussian width ``sigma_k`` (fraction of ``W``).
    push_amp_over_sigma : float
        Push amplitude ``|v_k| / sigma_k``; the largest deformation gradient is
        about ``0.61 * push_amp_over_sigma`` (must stay < 1 for the inverse).
    push_duration_frac_min, push_duration_frac_max : float
        Range of a push's duration (fraction of the clip).
    inverse_iterations : int
        Fixed-point iterations of the inverse deformation ``u = u' - D(u, t)``.
    render_grid_px : int
        Spacing of the grid on which the inverse map is solved exactly before
        bilinear upsampling to every pixel, pixels; a power of two (1, 2, 4, 8 or 16)
        so that ``cv.remap``'s fixed-point weights upsample it exactly, or 0 =
        automatic (:attr:`grid_px`).
    render_map_tol_px : float
        Bound on the upsampling error the automatic grid spacing aims at, pixels.
    light_sigma_frac : float
        Width of the moving light's vignette (fraction of the image diagonal).
    light_floor : float
        Relative brightness far from the light centre (1 = no vignette).
    light_path_frac : float
        Amplitude of the light centre's motion (fraction of the image size).
    gain_change : float
        Global gain falls linearly from 1 to ``1 - gain_change`` over the clip.
    tint_change : float
        Largest per-channel colour gain change at the end of the clip.
    noise_sigma : float
        Sensor noise standard deviation, grey levels (0 = off).
    noise_seed : int or None
        Seed of the sensor noise alone (None: ``seed``): the same scene and motion with
        other noise, for the stability check (SPEC 9: five noise seeds of one clip). The
        query points are picked on the noisy first frame, so some may differ.
    n_passes : int
        Instrument passes per clip (0 = no instrument).
    pass_start_frac, pass_end_frac : float
        The passes happen in this clip interval; the instrument is absent at frame 0
        and at the last frame.
    pass_gap_frac : float
        Pause between passes (fraction of the clip).
    shaft_width_frac : float
        Shaft diameter in pixels as a fraction of ``min(W, H)``.
    insertion_frac : float
        Where the tip's path centre lies along the entry axis: 0 = at the entry
        border, 0.5 = at the image centre, 1 = at the opposite border.
    sweep_frac : float
        Lateral sweep amplitude of a pass (fraction of ``min(W, H)``).
    instrument_style : {"metal", "black", "alternate"}
        Instrument look.
    specular_gain : float
        Peak of the specular stripe, grey levels / 255.
    grain_amp : float
        Amplitude of the instrument's surface grain, grey levels.
    margin_frac : float
        Query points keep this margin from the border (fraction of ``min(W, H)``).
    texture_quality : float
        A query cell is textured when its best minimum eigenvalue is at least this
        share of the image's largest (the ``qualityLevel`` of ``cv.goodFeaturesToTrack``).
    eig_block_px : int
        Neighbourhood of ``cv.cornerMinEigenVal`` for the texture score, pixels.
    cells_per_point : float
        The query grid has about ``cells_per_point * N`` cells; the ``N`` most
        textured cells give the points.
    keep_in_view : bool
        Keep only query candidates whose true position stays inside the image
        (by ``in_view_margin_px``) in every frame, so that occlusion comes from
        the instrument, not from the zoom pushing points out of view.
    in_view_margin_px : float
        Margin of ``keep_in_view``, pixels.
    disparity_mean_px : float
        Tissue disparity at zoom 1 at the texture centre, pixels.
    disparity_tilt_px : float
        Disparity change across the view from the tissue plane's tilt, pixels.
    disparity_bump_px : float
        Amplitude of the smooth tissue relief in disparity, pixels.
    push_disparity_px : float
        Disparity a push adds at its centre at its peak (tissue lifted towards the camera), pixels.
    instrument_disparity_offset_px : float
        Instrument tip disparity above the mean tissue disparity of the frame, pixels.
    instrument_disparity_slope : float
        Disparity increase along the shaft per pixel away from the tip (the shaft
        comes from nearer the camera), pixels/pixel.
    focal_frac : float
        Focal length as a fraction of ``W`` (the SurgT camera: 0.81).
    baseline_mm : float
        Stereo baseline, mm (the SurgT camera: 4.14).
    pan_period_frames : float
        Mean pan period, frames (each axis scaled by its drawn frequency, so
        the two axes differ); 0 = the pan frequencies are drawn in cycles per
        clip (0.4 to 0.9), a slow drift whatever the clip length. A short
        period with a large ``pan_frac`` gives the hand-held camera's large
        inter-frame motion.
    n_shakes : int
        Quick camera shakes per clip (0 = none): bursts of extra image
        translation and rotation jitter at seeded times, spread over the clip.
        They are part of the camera, so the truth and ``keep_in_view`` include them.
    shake_duration_frames : float
        Length of one shake, frames (a ``sin^2`` envelope).
    shake_amp_frac : float
        Peak extra translation of a shake per axis (fraction of ``W``, in image
        pixels; the inter-frame motion is about ``2 pi f`` times this, ``f`` 0.15
        to 0.3 cycles per frame: 0.03 gives 20 to 40 px per frame at 640 px).
    shake_rot_deg : float
        Peak extra rotation of a shake about the image centre, degrees.
    motion_blur_exposure_frames : float
        Shutter time, frames (0 = sharp frames): a frame averages sub-frame
        renders of the scene and the instruments over ``t +- exposure / 2``, as
        many as the fastest image motion needs (``motion_blur_step_px`` apart;
        a frame moving less than one step is left sharp), so blur follows the
        true motion (shakes, fast pans, instruments). The
        light, its highlights and the smoke are applied once at ``t``; the
        truth and masks are those of the frame's central time ``t``.
    motion_blur_step_px : float
        Largest image motion between two sub-frame renders, pixels.
    motion_blur_max_samples : int
        Cap on the sub-frame renders of one frame.
    smoke_alpha_max : float
        Peak blend weight of the smoke haze towards ``smoke_grey_level`` (0 = no
        smoke). Smoke is a smooth, slowly drifting low-frequency field of
        patches during one seeded interval; it does not occlude (the truth and
        ``occluded`` are unchanged under it).
    smoke_duration_frac : float
        Length of the smoke interval (fraction of the clip; it fades in and out
        over a quarter of it at each end).
    smoke_grey_level : float
        Grey level of the haze, 0..255.
    smoke_scale_frac : float
        Typical wavelength of the haze field (fraction of ``W``).
    smoke_drift_px_per_frame : float
        Drift speed of the haze field, pixels/frame.
    n_light_speculars : int
        Specular highlights tied to the light (0 = none): small saturated blobs
        at fixed seeded offsets from the light centre, so they slide over the
        tissue as the light moves; drawn over the tissue, under the
        instruments. They do not occlude (the truth is unchanged).
    light_specular_radius_frac : float
        Blob radius (Gaussian sigma) as a fraction of ``min(W, H)``.
    light_specular_spread_frac : float
        Largest offset of a blob from the light centre (fraction of ``W``).
    light_specular_gain : float
        Peak of a blob, in units of 255 grey levels before the light (> 1 saturates its core).
    n_concurrent_passes : int
        Extra instrument passes, each overlapping in time a different regular
        pass (seeded choice) and entering from another border, so two
        instruments are in view at once; drawn on top of the pass they overlap.
        ``occluded`` and the masks include every instrument.
    rest_duration_frac : float
        One seeded regular pass stops at full insertion and rests on the tissue
        for this share of the clip (0 = no resting pass): its tip stays on the
        tissue point under it (following the tissue's image motion, camera
        included), then it leaves. The time comes out of the other passes'.
    """

    seed: int = 0
    n_frames: int = 150
    width_px: int = 640
    height_px: int = 512
    n_points: int = 1024
    fps: float = 25.0
    texture_path: str = ""
    view_fraction: float = 0.55
    texture_centre_x_frac: float = 0.5
    texture_centre_y_frac: float = 0.62
    zoom_max: float = 1.3
    zoom_peak_frac: float = 0.55
    zoom_end: float = 1.08
    roll_max_deg: float = 4.0
    pan_frac: float = 0.06
    breath_amp: float = 0.03
    breath_period_frames: float = 75.0
    breath_sigma_frac: float = 0.6
    n_pushes_min: int = 1
    n_pushes_max: int = 3
    push_sigma_frac_min: float = 0.06
    push_sigma_frac_max: float = 0.12
    push_amp_over_sigma: float = 0.3
    push_duration_frac_min: float = 0.25
    push_duration_frac_max: float = 0.5
    inverse_iterations: int = 6
    render_grid_px: int = 0
    render_map_tol_px: float = 0.025
    light_sigma_frac: float = 0.5
    light_floor: float = 0.45
    light_path_frac: float = 0.2
    gain_change: float = 0.25
    tint_change: float = 0.15
    noise_sigma: float = 2.5
    noise_seed: int | None = None
    n_passes: int = 2
    pass_start_frac: float = 0.08
    pass_end_frac: float = 0.9
    pass_gap_frac: float = 0.08
    shaft_width_frac: float = 0.1
    insertion_frac: float = 0.47
    sweep_frac: float = 0.2
    instrument_style: str = "alternate"
    specular_gain: float = 0.8
    grain_amp: float = 22.0
    margin_frac: float = 0.06
    texture_quality: float = 0.01
    eig_block_px: int = 7
    cells_per_point: float = 3.0
    keep_in_view: bool = True
    in_view_margin_px: float = 2.0
    disparity_mean_px: float = 35.0
    disparity_tilt_px: float = 10.0
    disparity_bump_px: float = 4.0
    push_disparity_px: float = 4.0
    instrument_disparity_offset_px: float = 35.0
    instrument_disparity_slope: float = 0.03
    focal_frac: float = 0.81
    baseline_mm: float = 4.14
    # harder conditions (SPEC 7.3): every default is a no-op
    pan_period_frames: float = 0.0
    n_shakes: int = 0
    shake_duration_frames: float = 10.0
    shake_amp_frac: float = 0.03
    shake_rot_deg: float = 1.5
    motion_blur_exposure_frames: float = 0.0
    motion_blur_step_px: float = 2.0
    motion_blur_max_samples: int = 12
    smoke_alpha_max: float = 0.0
    smoke_duration_frac: float = 0.3
    smoke_grey_level: float = 215.0
    smoke_scale_frac: float = 0.6
    smoke_drift_px_per_frame: float = 1.5
    n_light_speculars: int = 0
    light_specular_radius_frac: float = 0.01
    light_specular_spread_frac: float = 0.12
    light_specular_gain: float = 1.6
    n_concurrent_passes: int = 0
    rest_duration_frac: float = 0.0

    def __post_init__(self) -> None:
        o = type(self).__name__
        _check_int(o, "seed", self.seed, 0)
        _check_int(o, "n_frames", self.n_frames, 2)
        _check_int(o, "width_px", self.width_px, 32)
        _check_int(o, "height_px", self.height_px, 32)
        _check_int(o, "n_points", self.n_points, 1)
        check_positive(o, "fps", self.fps)
        if not isinstance(self.texture_path, str):
            raise TypeError(f"{o}.texture_path must be a str, got {type(self.texture_path).__name__}")
        check_range(o, "view_fraction", self.view_fraction, 0.1, 0.9)
        check_range(o, "texture_centre_x_frac", self.texture_centre_x_frac, 0.0, 1.0)
        check_range(o, "texture_centre_y_frac", self.texture_centre_y_frac, 0.0, 1.0)
        check_range(o, "zoom_max", self.zoom_max, 1.0, 2.0)
        check_range(o, "zoom_peak_frac", self.zoom_peak_frac, 0.05, 1.0)
        check_range(o, "zoom_end", self.zoom_end, 1.0, self.zoom_max)
        check_range(o, "roll_max_deg", self.roll_max_deg, 0.0, 30.0)
        check_range(o, "pan_frac", self.pan_frac, 0.0, 0.5)
        check_range(o, "breath_amp", self.breath_amp, 0.0, 0.2)
        check_positive(o, "breath_period_frames", self.breath_period_frames)
        check_positive(o, "breath_sigma_frac", self.breath_sigma_frac)
        _check_int(o, "n_pushes_min", self.n_pushes_min, 0)
        _check_int(o, "n_pushes_max", self.n_pushes_max, self.n_pushes_min)
        check_positive(o, "push_sigma_frac_min", self.push_sigma_frac_min)
        check_range(o, "push_sigma_frac_max", self.push_sigma_frac_max, self.push_sigma_frac_min, 1.0)
        check_range(o, "push_amp_over_sigma", self.push_amp_over_sigma, 0.0, 1.0)
        check_range(o, "push_duration_frac_min", self.push_duration_frac_min, 0.01, 1.0)
        check_range(o, "push_duration_frac_max", self.push_duration_frac_max, self.push_duration_frac_min, 1.0)
        _check_int(o, "inverse_iterations", self.inverse_iterations, 1, 100)
        check_choice(o, "render_grid_px", self.render_grid_px, (0, 1, 2, 4, 8, 16))
        check_positive(o, "render_map_tol_px", self.render_map_tol_px)
        check_positive(o, "light_sigma_frac", self.light_sigma_frac)
        check_range(o, "light_floor", self.light_floor, 0.0, 1.0)
        check_range(o, "light_path_frac", self.light_path_frac, 0.0, 1.0)
        check_range(o, "gain_change", self.gain_change, 0.0, 0.9)
        check_range(o, "tint_change", self.tint_change, 0.0, 0.9)
        check_range(o, "noise_sigma", self.noise_sigma, 0.0, 50.0)
        if self.noise_seed is not None and (isinstance(self.noise_seed, bool) or not isinstance(self.noise_seed, int)
                                            or self.noise_seed < 0):
            raise ValueError(f"{o}.noise_seed must be None or an int >= 0, got {self.noise_seed!r}")
        _check_int(o, "n_passes", self.n_passes, 0, 20)
        check_range(o, "pass_start_frac", self.pass_start_frac, 0.0, 1.0)
        check_range(o, "pass_end_frac", self.pass_end_frac, self.pass_start_frac, 1.0)
        check_range(o, "pass_gap_frac", self.pass_gap_frac, 0.0, 1.0)
        if self.n_passes and (self.pass_end_frac - self.pass_start_frac
                              - (self.n_passes - 1) * self.pass_gap_frac) <= 0:
            raise ValueError(f"{o}: {self.n_passes} passes with gaps of {self.pass_gap_frac} do not fit in "
                             f"[{self.pass_start_frac}, {self.pass_end_frac}]")
        check_range(o, "shaft_width_frac", self.shaft_width_frac, 0.01, 0.5)
        check_range(o, "insertion_frac", self.insertion_frac, 0.0, 1.0)
        check_range(o, "sweep_frac", self.sweep_frac, 0.0, 1.0)
        check_choice(o, "instrument_style", self.instrument_style, INSTRUMENT_STYLES)
        check_range(o, "specular_gain", self.specular_gain, 0.0, 1.0)
        check_range(o, "grain_amp", self.grain_amp, 0.0, 100.0)
        check_range(o, "margin_frac", self.margin_frac, 0.0, 0.4)
        check_range(o, "texture_quality", self.texture_quality, 0.0, 1.0)
        _check_int(o, "eig_block_px", self.eig_block_px, 2, 31)
        check_range(o, "cells_per_point", self.cells_per_point, 1.0, 10.0)
        if not isinstance(self.keep_in_view, bool):
            raise TypeError(f"{o}.keep_in_view must be a bool, got {type(self.keep_in_view).__name__}")
        check_positive(o, "in_view_margin_px", self.in_view_margin_px, allow_zero=True)
        check_positive(o, "disparity_mean_px", self.disparity_mean_px)
        check_positive(o, "disparity_tilt_px", self.disparity_tilt_px, allow_zero=True)
        check_positive(o, "disparity_bump_px", self.disparity_bump_px, allow_zero=True)
        check_positive(o, "push_disparity_px", self.push_disparity_px, allow_zero=True)
        check_positive(o, "instrument_disparity_offset_px", self.instrument_disparity_offset_px)
        check_positive(o, "instrument_disparity_slope", self.instrument_disparity_slope, allow_zero=True)
        check_positive(o, "focal_frac", self.focal_frac)
        check_positive(o, "baseline_mm", self.baseline_mm)
        check_positive(o, "pan_period_frames", self.pan_period_frames, allow_zero=True)
        _check_int(o, "n_shakes", self.n_shakes, 0, 50)
        check_positive(o, "shake_duration_frames", self.shake_duration_frames)
        check_range(o, "shake_amp_frac", self.shake_amp_frac, 0.0, 0.3)
        check_range(o, "shake_rot_deg", self.shake_rot_deg, 0.0, 20.0)
        check_range(o, "motion_blur_exposure_frames", self.motion_blur_exposure_frames, 0.0, 2.0)
        check_positive(o, "motion_blur_step_px", self.motion_blur_step_px)
        _check_int(o, "motion_blur_max_samples", self.motion_blur_max_samples, 2, 256)
        check_range(o, "smoke_alpha_max", self.smoke_alpha_max, 0.0, 1.0)
        check_range(o, "smoke_duration_frac", self.smoke_duration_frac, 0.01, 1.0)
        check_range(o, "smoke_grey_level", self.smoke_grey_level, 0.0, 255.0)
        check_positive(o, "smoke_scale_frac", self.smoke_scale_frac)
        check_positive(o, "smoke_drift_px_per_frame", self.smoke_drift_px_per_frame, allow_zero=True)
        _check_int(o, "n_light_speculars", self.n_light_speculars, 0, 50)
        check_range(o, "light_specular_radius_frac", self.light_specular_radius_frac, 0.001, 0.2)
        check_range(o, "light_specular_spread_frac", self.light_specular_spread_frac, 0.0, 1.0)
        check_range(o, "light_specular_gain", self.light_specular_gain, 0.0, 10.0)
        _check_int(o, "n_concurrent_passes", self.n_concurrent_passes, 0, self.n_passes)
        check_range(o, "rest_duration_frac", self.rest_duration_frac, 0.0, 1.0)
        if self.rest_duration_frac > 0:
            if self.n_passes == 0:
                raise ValueError(f"{o}.rest_duration_frac needs n_passes >= 1")
            if (self.pass_end_frac - self.pass_start_frac - (self.n_passes - 1) * self.pass_gap_frac
                    - self.rest_duration_frac) <= 0:
                raise ValueError(f"{o}: {self.n_passes} passes with gaps of {self.pass_gap_frac} and a rest of "
                                 f"{self.rest_duration_frac} do not fit in [{self.pass_start_frac}, "
                                 f"{self.pass_end_frac}]")
        if self.disparity_mean_px <= self.disparity_tilt_px / 2 + self.disparity_bump_px:
            raise ValueError(f"{o}.disparity_mean_px must exceed disparity_tilt_px / 2 + disparity_bump_px "
                             f"(disparity must stay positive), got {self.disparity_mean_px!r}")

    @classmethod
    def default(cls, **overrides: Any) -> "SynthConfig":
        """The benchmark preset: 640x512, 150 frames (6 s at 25 fps), 1024 points, two passes."""
        return cls.from_dict(overrides)

    @classmethod
    def small(cls, **overrides: Any) -> "SynthConfig":
        """A fast test preset: 160x128, 40 frames, 64 points, two passes."""
        values: dict[str, Any] = {"n_frames": 40, "width_px": 160, "height_px": 128, "n_points": 64}
        values.update(overrides)
        return cls.from_dict(values)

    @classmethod
    def hard(cls, **overrides: Any) -> "SynthConfig":
        """The hard preset (SPEC 7.3): what real footage has and the easy clips lack.

        640x512, 1024 points, a long clip (300 frames) at a hand-held 10 frames/s:
        a fast sway of the camera (``pan_frac`` 0.06 with ``pan_period_frames`` 30:
        up to 10-15 px between frames, about 10 px in the median), zoom up to 1.5x
        and roll up to 18 degrees, two quick shakes (10 frames each, 20 to 40 px
        between frames) and motion blur over a half-frame exposure, a smoke haze
        (alpha up to 0.5 in patches over 30 % of the clip), four specular
        highlights tied to the light, three passes plus one overlapping pass
        (two instruments at once), and one pass resting on the tissue for 15 %
        of the clip (45 frames).

        The pan amplitude is kept at 0.06 (a larger sway, e.g. 0.15, leaves only
        about a tenth of the frame-0 view in view all clip long with this zoom and
        roll, too few places for 1024 points with ``keep_in_view``); the short
        period makes the inter-frame motion large instead. The query grid is
        finer (``cells_per_point`` 5) for the same reason, the view narrower
        (``view_fraction`` 0.45) and a little higher on the texture so that pan,
        roll and shakes stay inside it.
        """
        values: dict[str, Any] = {
            "n_frames": 300, "width_px": 640, "height_px": 512, "n_points": 1024, "fps": 10.0,
            "view_fraction": 0.45, "texture_centre_y_frac": 0.58,
            "zoom_max": 1.5, "roll_max_deg": 18.0, "pan_frac": 0.06, "pan_period_frames": 30.0,
            "cells_per_point": 5.0,
            "n_shakes": 2, "shake_duration_frames": 10.0, "shake_amp_frac": 0.03, "shake_rot_deg": 1.5,
            "motion_blur_exposure_frames": 0.5,
            "smoke_alpha_max": 0.5, "smoke_duration_frac": 0.3,
            "n_light_speculars": 4,
            "n_passes": 3, "n_concurrent_passes": 1, "rest_duration_frac": 0.15,
        }
        values.update(overrides)
        return cls.from_dict(values)

    #: The preset constructors by name (``amfst synth --preset``, the benchmark tools' ``--preset``).
    PRESETS = ("default", "small", "hard")

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "SynthConfig":
        """The preset called ``name`` (one of :attr:`PRESETS`), with ``overrides``.

        Raises
        ------
        ValueError
            ``name`` is not a preset.
        """
        if name not in cls.PRESETS:
            raise ValueError(f"unknown synthetic preset {name!r}; known presets are {', '.join(cls.PRESETS)}")
        return getattr(cls, name)(**overrides)

    @property
    def grid_px(self) -> int:
        """Grid spacing ``h`` of the inverse map, pixels.

        Bilinear interpolation of a smooth map errs by about ``h^2 / 8 * |D''|``;
        the sharpest push has ``|D''| ~ push_amp_over_sigma / sigma_min`` (times the
        zoom in image pixels), so the automatic choice is the largest power of two
        with ``h^2 / 8 * push_amp_over_sigma * zoom_max / sigma_min <= render_map_tol_px``.
        """
        if self.render_grid_px:
            return self.render_grid_px
        curvature = self.push_amp_over_sigma * self.zoom_max / (self.push_sigma_frac_min * self.width_px)
        h = 16
        while h > 1 and h * h / 8.0 * curvature > self.render_map_tol_px:
            h //= 2
        return h

    @property
    def focal_px(self) -> float:
        """Focal length ``f = focal_frac * W``, pixels."""
        return self.focal_frac * self.width_px
