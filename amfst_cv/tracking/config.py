"""The trackers' configuration: :class:`TrackerConfig`, the tracker kinds and their ``k`` ranges.

Every threshold of the method is a named, unit-suffixed field of one frozen,
validated dataclass that rejects unknown keys (:class:`amfst_cv.config.Config`);
``check_k`` is the one ``k``-range check that the factory, the tracker-spec
parser and the command line share.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..config import Config, check_choice, check_int_at_least, check_positive, check_range
from .back_check import FINE_PASSES
from .motion import GlobalMotionConfig
from .prior import KalmanPriorConfig

__all__ = ["TrackerConfig", "K_RANGES", "DEFAULT_K", "TRACKER_KINDS", "PAPER_VARIANT", "check_k"]

#: Allowed ``k`` per tracker kind (SPEC: MFST 2..7, A-MFST 2..8).
K_RANGES: dict[str, tuple[int, int]] = {"chain": (1, 1), "mfst": (2, 7), "amfst": (2, 8)}
#: k when none is given (the paper's A-MFST4 / MFST4; chain checks one frame).
DEFAULT_K: dict[str, int] = {"chain": 1, "mfst": 4, "amfst": 4}
TRACKER_KINDS = tuple(K_RANGES)
#: Field values of the literal paper rule (SPEC 4.5).
PAPER_VARIANT: dict[str, Any] = {"anchor": False, "score": "epe", "pins": False, "assign_from": "chosen"}


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrackerConfig(Config):
    """Parameters shared by the trackers (defaults chosen in ``docs/method.md``, "Real footage").

    Attributes
    ----------
    tau_px : float
        Forward-backward threshold, pixels: a point whose best candidate has
        ``E > tau_px`` is occluded (SPEC 4.4).
    score : {"epe", "chained"}
        What MFST/A-MFST compare: the instantaneous ``E``, or MFT's chained
        uncertainty ``sqrt(sigma_f^2 + E^2)`` (SPEC 4.5).
    anchor : bool
        A-MFST: frame 0 never leaves the reliable set.
    pins : bool
        A-MFST: the frame holding a hidden point's last visible position stays
        in the reliable set (when they do not all fit, ``pin_spacing`` says which stay).
    pin_spacing : {"log", "newest", "cover", "cover+log"}
        A-MFST: which pins stay when they do not all fit: those nearest to
        ``t-1, t-2, t-4, ...`` first (``log``,
        :func:`~amfst_cv.tracking.selection.log_spaced_pins`), the newest,
        (``cover``) any candidate frame, those in which most hidden points are
        visible first (:func:`~amfst_cv.tracking.selection.cover_pins`), or
        (``cover+log``) the first of ``cover``, then those of ``log``.
    max_pins : int or None
        A-MFST: at most this many slots of the reliable set hold pins, the
        anchor's aside (None: every slot may); the frame-set objective fills
        the others. ``cover+log`` with 1 at k = 4 keeps the frame that shows
        most hidden points and one the objective picks (docs/method.md).
    fb_check : bool
        Chain only: apply the ``tau_px`` rule (``chain+fb``).
    initial_guess : {"anchored", "neighbours", "latest", "none"}
        Where each forward track starts (:mod:`~amfst_cv.tracking.parts`):
        the latest (held) position; hidden points carried with their visible
        neighbours; ``anchored``, hidden points placed afresh each frame at
        ``C_t q_p`` plus their neighbours' departure from that map; or zero motion.
    guess_sigma_px, guess_ransac_px : float
        Neighbourhood Gaussian scale and RANSAC threshold of the guesses, pixels.
    guess_min_support : float
        Gaussian weight of visible neighbours an ``anchored`` guess needs.
    coherence_px : float
        MFST/A-MFST (0 = off): a visible point whose step departs from the
        scene's motion by more than this is hidden, catching points dragged by
        an instrument that pass the forward-backward test.
    coherence_model : {"local", "affine"}
        Compared with the scene affine, or (``local``) that plus the
        neighbours' mean residual motion (parallax, non-rigid tissue).
    coherence_sigma_px : float
        ``local`` coherence: Gaussian scale of the neighbourhood, pixels.
    coherence_relative : float
        ``local`` coherence: extra tolerance as a share of the local motion.
    prior : {"none", "kalman"}
        Motion prior of hidden points (SPEC 4.7, :mod:`~amfst_cv.tracking.prior`).
    prior_process_var_px2, prior_measurement_var_px2 : float
        ``kalman``: white-acceleration variance (px/frame^2)^2, position variance px^2.
    prior_velocity_decay : float
        ``kalman``: per-frame velocity factor in (0, 1].
    penalty_px : float
        Finite stand-in for an excluded entry in the A-MFST objective.
    workers : int or None
        Threads for the candidates' flow calls (same results); None takes the
        backend's ``preferred_workers``, at most the usable CPUs.
    overlap_prepare : bool
        When ``track`` prepares the frame itself (no ``prepared`` given), the
        flow's ``prepare`` runs on a second thread while the global motion is
        estimated, if this process may use more than one CPU (same results;
        the pipeline prepares frames ahead in its own thread anyway).
    motion : GlobalMotionConfig
        Frame-to-frame global motion that moves every guess first
        (:mod:`~amfst_cv.tracking.motion`); ``model = "none"`` turns it off.
    fine_passes : {"none", "backward", "both", "lost"}
        MFST/A-MFST (and the chain with ``fb_check``): where a guided narrow
        pass also searches at the backend's finest levels
        (``supports_fine_search``; LK: ``LKConfig.fine_levels``, full
        resolution alone; :mod:`~amfst_cv.tracking.back_check`).
        ``"backward"`` and ``"both"`` search fine first, narrowly only for the
        points whose forward-backward error then exceeds ``tau_px``:
        ``"backward"`` the check alone (each candidate's answer stays the
        narrow one, a passing ``E`` is the fine check's); ``"both"`` the
        forward track too, faster still, with answers of its own. ``"lost"``
        searches as ``"none"``, then tracks the points that no candidate
        passes from every candidate once more at the finest levels, kept where
        ``E`` is lower: fewer points hidden, no other answer changed, a little
        slower. Backends without the extension search as with ``"none"``.
    wide_retry : bool
        Points whose ``t-1`` candidate fails the narrow search are tracked
        again with the backend's wide search, kept where ``E`` is lower.
    anchor_warp : bool
        Warp a candidate's features by the ``f -> t`` map when it zooms, rolls
        or shears by more than ``warp_min_distortion`` (backends with ``supports_warp``).
    warp_min_distortion : float
        ``||J - I||_2`` of the ``f -> t`` map from which a candidate is warped.
    hidden_follows_guess : bool
        A hidden point's reported position is its guess (carried by its visible
        neighbourhood, SPEC 4.5a) instead of its last visible position.
    wide_recovery : bool
        MFST/A-MFST: points hidden at ``t-1`` that fail the narrow search from an
        older candidate are searched for again with the backend's wide search
        (warped like the narrow one), kept where ``E`` is lower (SPEC 4.5a).
    second_guess_px : float
        MFST/A-MFST (0 = off): where the visible neighbourhood's estimate
        ``C_t q_p + field(q_p)`` and a point's own guess differ by more than
        this, the older candidates also track from the neighbourhood's, kept
        where ``E`` is lower: a point tracked consistently wrong is found again.
    assign_from : {"chosen", "all"}
        A-MFST: a visible point takes its best candidate among the chosen set
        ``C*`` (the paper) or among all of ``F = R + [t-1]``, whose flow was
        computed anyway; ``C*`` still decides which frames stay in ``R``.
    measured_map : bool
        MFST/A-MFST: after each frame the map ``C_t`` from the query frame is
        fitted to the visible points (:func:`~amfst_cv.tracking.motion.fit_query_map`)
        where that fit is reliable, instead of the chained ``G_t C_{t-1}``, whose
        errors add up; warps, guesses and recovery all start from it.
    collapse_share : float
        MFST/A-MFST (0 = off): when more than this share of the points visible
        at ``t-1`` has no candidate that passes ``tau_px`` (and none predicted
        inside the instrument mask, when one is given) although the global
        motion was reliable, the frame is matched once more as if it were not
        (guesses unmoved, the backend's wide search), and the pass that leaves
        fewer points without a passing candidate is kept. A wrong "reliable"
        global motion (a jolt that blurs the tissue, its corners on an
        instrument) otherwise sends every guess and warp off together.
    restore_gate_px : float
        MFST/A-MFST (0 = off): for a point hidden at ``t-1``, candidates whose
        prediction lies farther than this from its guess (where its visible
        neighbourhood puts it) are excluded, like those in the instrument mask
        (:func:`~amfst_cv.tracking.selection.implausible_restores`). A
        look-alike patch passes the forward-backward check as well as the
        point itself, so the check alone cannot tell a right restore from a
        wrong one; the distance from the guess can. Off where the guess does
        not move with the scene (``initial_guess = "latest"`` without the
        prior) and in frames with fewer than ``MIN_MOVERS`` (6) visible points.
    restore_agree_px : float
        With the gate on (0 = off): a gated candidate is kept after all when
        another candidate of the same point, itself passing (``E <= tau_px``,
        not excluded), lands within this distance of it
        (:func:`~amfst_cv.tracking.selection.agreeing_candidates`): two frames
        rarely agree on a look-alike, so agreement marks a restore the guess
        had drifted away from.
    drift_gate_px : float
        MFST/A-MFST (25 px; 0 = off): a point visible at ``t`` whose chosen position
        lies farther than this from where its visible neighbourhood puts it
        (:func:`~amfst_cv.tracking.motion.anchored_estimate`, the estimate a
        hidden point's guess is rebuilt from) is flagged hidden. A weakly
        textured point can lock onto shading that does not move with the
        tissue and stay forward-backward consistent while it drifts a pixel
        or two a frame, too little for the frame-to-frame coherence check.
        Same conditions as the restore gate.
    fresh_drift_gate_px : float
        MFST/A-MFST (0 = off): the drift gate's distance for points restored in
        the last ``fresh_frames`` frames (or now). A point that comes out from
        under an instrument can be dragged off by the instrument's edge at a
        pixel or two a frame while it stays forward-backward consistent.
    fresh_frames : int
        How many frames after its restore a point counts as fresh.
    """

    tau_px: float = 1.0
    score: str = "chained"
    anchor: bool = True
    pins: bool = True
    pin_spacing: str = "log"
    max_pins: int | None = None
    fb_check: bool = False
    initial_guess: str = "anchored"
    guess_sigma_px: float = 40.0
    guess_ransac_px: float = 3.0
    guess_min_support: float = 1.0
    coherence_px: float = 3.0
    coherence_model: str = "local"
    coherence_sigma_px: float = 40.0
    coherence_relative: float = 0.5
    prior: str = "none"
    prior_process_var_px2: float = 0.05
    prior_measurement_var_px2: float = 0.25
    prior_velocity_decay: float = 1.0
    penalty_px: float = 1.0e4
    workers: int | None = None
    overlap_prepare: bool = True
    motion: GlobalMotionConfig = dataclasses.field(default_factory=GlobalMotionConfig)
    fine_passes: str = "none"
    wide_retry: bool = True
    anchor_warp: bool = True
    warp_min_distortion: float = 0.05
    hidden_follows_guess: bool = True
    wide_recovery: bool = True
    second_guess_px: float = 3.0
    assign_from: str = "all"
    measured_map: bool = True
    collapse_share: float = 0.25
    restore_gate_px: float = 15.0
    restore_agree_px: float = 0.0
    drift_gate_px: float = 25.0
    fresh_drift_gate_px: float = 0.0
    fresh_frames: int = 15

    def __post_init__(self) -> None:
        owner = type(self).__name__
        check_positive(owner, "tau_px", self.tau_px)
        check_choice(owner, "score", self.score, ("epe", "chained"))
        for name in ("anchor", "pins", "fb_check", "anchor_warp", "wide_retry",
                     "hidden_follows_guess", "wide_recovery", "measured_map", "overlap_prepare"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{owner}.{name} must be a bool, got {getattr(self, name)!r}")
        check_choice(owner, "fine_passes", self.fine_passes, FINE_PASSES)
        check_choice(owner, "initial_guess", self.initial_guess, ("anchored", "neighbours", "latest", "none"))
        check_positive(owner, "guess_sigma_px", self.guess_sigma_px)
        check_positive(owner, "guess_ransac_px", self.guess_ransac_px)
        check_positive(owner, "guess_min_support", self.guess_min_support)
        check_positive(owner, "coherence_px", self.coherence_px, allow_zero=True)
        check_choice(owner, "coherence_model", self.coherence_model, ("local", "affine"))
        check_positive(owner, "coherence_sigma_px", self.coherence_sigma_px)
        check_positive(owner, "coherence_relative", self.coherence_relative, allow_zero=True)
        check_choice(owner, "prior", self.prior, ("none", "kalman"))
        if self.prior == "kalman" and self.initial_guess == "none":
            raise ValueError(f"{owner}.prior='kalman' seeds the initial guess; it needs initial_guess "
                             f"'latest' or 'neighbours', not 'none'")
        self.kalman_config()  # validates the prior's noise parameters
        check_positive(owner, "penalty_px", self.penalty_px)
        check_int_at_least(owner, "workers", self.workers, 1, allow_none=True)
        if not isinstance(self.motion, GlobalMotionConfig):
            raise TypeError(f"{owner}.motion must be a GlobalMotionConfig (or a mapping of its fields)")
        check_positive(owner, "warp_min_distortion", self.warp_min_distortion)
        check_positive(owner, "second_guess_px", self.second_guess_px, allow_zero=True)
        check_choice(owner, "assign_from", self.assign_from, ("chosen", "all"))
        check_choice(owner, "pin_spacing", self.pin_spacing, ("log", "newest", "cover", "cover+log"))
        check_int_at_least(owner, "max_pins", self.max_pins, 0, allow_none=True)
        check_range(owner, "collapse_share", self.collapse_share, 0.0, 1.0)
        check_positive(owner, "restore_gate_px", self.restore_gate_px, allow_zero=True)
        check_positive(owner, "restore_agree_px", self.restore_agree_px, allow_zero=True)
        check_positive(owner, "drift_gate_px", self.drift_gate_px, allow_zero=True)
        check_positive(owner, "fresh_drift_gate_px", self.fresh_drift_gate_px, allow_zero=True)
        check_int_at_least(owner, "fresh_frames", self.fresh_frames, 1)

    def kalman_config(self) -> KalmanPriorConfig:
        """The :class:`~amfst_cv.tracking.prior.KalmanPriorConfig` of the ``prior_*`` fields."""
        try:
            return KalmanPriorConfig(process_var_px2=self.prior_process_var_px2,
                                     measurement_var_px2=self.prior_measurement_var_px2,
                                     velocity_decay=self.prior_velocity_decay)
        except ValueError as exc:
            raise ValueError(f"{type(self).__name__}: {exc}") from None


def check_k(name: str, k: Any) -> int:
    """``k`` of tracker kind ``name`` as an int, or ``DEFAULT_K[name]`` when ``k`` is None.

    Raises
    ------
    ValueError
        Unknown kind, or ``k`` not an int in ``K_RANGES[name]``.
    """
    if name not in K_RANGES:
        raise ValueError(f"unknown tracker {name!r}; choose one of {', '.join(TRACKER_KINDS)}")
    if k is None:
        return DEFAULT_K[name]
    low, high = K_RANGES[name]
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not low <= k <= high:
        raise ValueError(f"k for {name} must be an int in [{low}, {high}], got {k!r}")
    return int(k)
