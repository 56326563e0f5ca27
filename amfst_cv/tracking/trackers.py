"""Chain, MFST-k and A-MFST-k sparse point trackers behind one interface.

Every tracker follows ``N`` query points through a video, one frame at a time::

    tracker = make_tracker("amfst", k=4)           # parameters at construction
    step = tracker.init(frame0, query_xy)          # data at the call
    for frame, mask in stream:
        step = tracker.track(frame, mask=mask)     # a Step per frame

What a frame needs that depends on no tracking state (the flow features, the
global motion from the previous frame) can be made ahead, in another thread:
``prepared = tracker.prepare_frame(frame, previous_prepared)``, then
``tracker.track(frame, mask=mask, prepared=prepared)`` (the pipeline's
prefetch thread does this; the tracks are the same bits).

Per frame ``t`` each tracker

1. prepares the frame's flow features once (kept in the frame memory);
2. for each candidate frame ``f`` tracks the stored positions ``x_f`` forward
   to ``t`` (``y_f``) and back (``z_f``), giving ``E[f, p] = ||z_f - x_f||``
   (:func:`~amfst_cv.tracking.selection.endpoint_error`);
3. excludes candidates with ``E = inf`` or whose prediction lies in the
   instrument mask, and declares a point occluded when no candidate is left
   or the best ``E`` exceeds ``tau_px``;
4. picks one candidate per visible point and moves it there; occluded points
   hold their last visible position and are marked not visible.

They differ in the candidates (step 2) and the choice (step 4):

``chain``
    ``F = {t-1}``: frame-to-frame tracking, the stand-in for SENDD in the
    paper's tables. Without the forward-backward check (``fb_check=False``)
    only backend failures and the mask mark occlusion; ``chain+fb`` applies
    the ``tau_px`` rule. It tracks every point from its latest (possibly held)
    position, as a frame-to-frame tracker has nothing else to go on. It is
    the paper's baseline, so neither the motion-coherence check nor the
    ``neighbours`` guess is applied to it (``neighbours`` acts as ``latest``).
``mfst`` (Multi-Flow Sparse Tracker)
    ``F`` = the first ``k`` of ``[0, t-1, t-2, t-4, ...]``; each point takes
    its lowest-score candidate.
``amfst`` (Adaptive MFST)
    ``F = R + [t-1]`` with ``R`` the reliable set of ``n_f = k - 1`` past
    frames, updated each frame by the exact subset search of
    :func:`~amfst_cv.tracking.selection.amfst_choose_frames`.

Options that the paper leaves open (SPEC 4.5) are fields of
:class:`TrackerConfig`: ``anchor`` (frame 0 is never dropped from ``R``),
``score`` (``epe`` or MFT-style ``chained`` uncertainty
``sqrt(sigma_f^2 + E^2)``), ``pins`` (the frame holding an occluded point's
last visible position stays in ``R``). ``variant="paper"`` gives the literal
rule (no anchor, ``epe``, no pins).

A visible point is one whose best non-excluded candidate *in the chosen set*
passes ``tau_px``; an A-MFST point whose only passing candidate was dropped
from ``C*`` is therefore occluded at ``t`` (it had no vote in a set the
other points preferred). This is rare and keeps positions tied to ``R``.

References
----------
Chen, Wu, Schmidt, Salcudean, "A-MFST: Adaptive Multi-Flow Sparse Tracker for
Real-Time Tissue Tracking Under Occlusion". Neoral, Šerých, Matas, "MFT:
Long-Term Tracking of Every Pixel", WACV 2024.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import re
import time
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .._validate import as_points_xy, check_frame, check_mask, points_inside
from ..config import Config, check_choice, check_positive
from ..flow.base import FlowBackend, build_flow, make_flow, preferred_workers
from .memory import FrameMemory, FrameRecord
from .motion import IDENTITY, GlobalMotion, GlobalMotionConfig, apply_motion, estimate_global_motion, motion_image, \
    predict_points, warp_distortion
from .parts import CoherenceFilter, GuessPolicy, Scorer, check_part, parts_from_config
from .prior import ConstantVelocityKalman, KalmanPriorConfig
from .selection import (amfst_choose_frames, amfst_objective_matrix, best_candidate, endpoint_error,
                        excluded_candidates, mfst_candidate_frames, mfst_reach_px, occlusion_rule)

__all__ = ["TrackerConfig", "Step", "PreparedFrame", "ChainTracker", "MFSTTracker", "AMFSTTracker", "make_tracker",
           "parse_tracker_spec", "tracker_from_spec", "TRACKER_KINDS", "K_RANGES", "DEFAULT_K", "PAPER_VARIANT"]

#: Allowed ``k`` per tracker kind (SPEC: MFST 2..7, A-MFST 2..8).
K_RANGES: dict[str, tuple[int, int]] = {"chain": (1, 1), "mfst": (2, 7), "amfst": (2, 8)}
#: k when none is given (the paper's A-MFST4 / MFST4; chain checks one frame).
DEFAULT_K: dict[str, int] = {"chain": 1, "mfst": 4, "amfst": 4}
TRACKER_KINDS = tuple(K_RANGES)
#: Field values of the literal paper rule (SPEC 4.5).
PAPER_VARIANT: dict[str, Any] = {"anchor": False, "score": "epe", "pins": False}


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrackerConfig(Config):
    """Parameters shared by the trackers.

    The defaults were chosen on the union of the real clips (scored by the
    round trip) and the easy and hard synthetic tuning seeds (``docs/method.md``,
    "Real footage"): ``tau_px=1``, ``chained`` score, anchor and pins on, the
    ``anchored`` initial guess, global motion, candidate warping, the wide
    retry, and the ``local`` coherence check at ``coherence_px=3``.

    Attributes
    ----------
    tau_px : float
        Forward-backward endpoint-error threshold, pixels: a point whose best
        candidate has ``E > tau_px`` is occluded.
    score : {"epe", "chained"}
        What MFST/A-MFST compare to choose a candidate and the frame set:
        the instantaneous ``E``, or MFT's chained ``sqrt(sigma_f^2 + E^2)``.
    anchor : bool
        A-MFST: frame 0 (the query frame) never leaves the reliable set.
    pins : bool
        A-MFST: the frame holding an occluded point's last visible position
        stays in the reliable set (the oldest pin is released when they do
        not fit).
    fb_check : bool
        Chain only: apply the forward-backward ``tau_px`` rule (``chain+fb``).
    initial_guess : {"anchored", "neighbours", "latest", "none"}
        Where each forward track starts: ``latest``, the point's latest
        position (held while occluded); ``neighbours``, the same for visible
        points while hidden points are carried along with the visible
        tissue frame by frame (:mod:`amfst_cv.tracking.propagation`);
        ``anchored``, hidden points are placed afresh each frame from their
        query position: the estimated query-to-``t`` map ``C_t q_p`` plus the
        Gaussian-weighted mean of the visible points' departures from that
        map around ``q_p`` (no drift accumulates while a point is hidden;
        where no visible point is near, the ``neighbours`` guess is kept);
        ``none``, zero motion.
        A guess near the answer lets long back-checks (frame 0 to t) converge.
    guess_sigma_px : float
        ``neighbours`` guess: Gaussian scale of the neighbour weights, pixels.
    guess_ransac_px : float
        ``neighbours`` guess: RANSAC threshold of the global affine fit, pixels.
    guess_min_support : float
        ``anchored`` guess: a hidden point needs about this many visible
        points within ``guess_sigma_px`` of its query position (the blurred
        density of :func:`~amfst_cv.tracking.propagation.residual_field`);
        below it the ``neighbours`` guess is used.
    coherence_px : float
        MFST/A-MFST motion-coherence check (beyond the paper; 0 = off; the
        chain baseline never applies it): a point visible at
        ``t-1`` and ``t`` whose motion departs from the scene's affine motion
        by more than this is marked occluded and held
        (:func:`~amfst_cv.tracking.propagation.departs_from_local_motion`); catches
        points dragged by an instrument that the forward-backward test passes.
    coherence_model : {"local", "affine"}
        What a point's motion is compared with: ``affine``, the scene's
        affine motion; ``local``, that plus the local mean residual motion of
        the points around it (:func:`~amfst_cv.tracking.propagation.departs_from_local_motion`),
        which accepts parallax and non-rigid scenes.
    coherence_sigma_px : float
        ``local`` coherence: Gaussian scale of the neighbourhood, pixels.
    coherence_relative : float
        ``local`` coherence: the tolerance grows by this share of the
        neighbourhood's own motion against the scene.
    prior : {"none", "kalman"}
        Motion prior of hidden points (SPEC 4.7): ``kalman`` runs a
        constant-velocity Kalman filter per point (vectorised,
        :mod:`amfst_cv.tracking.prior`), updated with every visible position;
        while a point is occluded its guess for the next frame is the
        filter's one-frame-ahead prediction (it replaces the ``latest`` /
        ``neighbours`` guess of hidden points; visible points keep theirs).
    prior_process_var_px2 : float
        ``kalman`` prior: white acceleration variance, (px/frame^2)^2.
    prior_measurement_var_px2 : float
        ``kalman`` prior: variance of a tracked position, px^2.
    prior_velocity_decay : float
        ``kalman`` prior: per-frame velocity factor in (0, 1] (1 = constant velocity).
    penalty_px : float
        Finite stand-in for an excluded entry in the A-MFST objective.
    workers : int or None
        Threads running the candidates' flow calls concurrently (1 = sequential).
        Results are identical; OpenCV and onnxruntime release the GIL inside their calls.
        None (the default): the flow backend's ``preferred_workers`` (1 when it has
        none), at most the CPUs this process may use (:func:`preferred_workers`); the
        tracker's ``config`` holds the number it resolved to. ``lk`` runs one (OpenCV
        already spreads each LK call over the cores); ``onnx-sparse`` two, because
        its point graph runs several times a frame on a few hundred points, where
        onnxruntime's node dispatch, one thread, sets the time.
    motion : GlobalMotionConfig
        Global frame-to-frame motion estimated before the per-point calls
        (:mod:`amfst_cv.tracking.motion`): every initial guess is moved by it,
        so the narrow guided search solves only a residual; a frame without a
        reliable estimate gets a wide search from backends that offer one.
        ``motion.model = "none"`` turns it off.
    wide_retry : bool
        Points whose ``t-1`` candidate fails the narrow search (``E > tau_px``
        or invalid) are tracked again from ``t-1`` with a wide search (the
        backend's full pyramid), and the retry is kept where its ``E`` is
        lower: motion that the global estimate does not predict (an object
        moving on its own) is found by the short back-check, at the cost of
        the failing points only. MFST/A-MFST, backends with ``supports_wide_search``.
    anchor_warp : bool
        MFST/A-MFST: warp a candidate frame's features by the estimated
        ``f -> t`` map before matching when that map zooms, rolls or shears by
        more than ``warp_min_distortion`` (backends with ``supports_warp``).
    warp_min_distortion : float
        ``||J - I||_2`` of the ``f -> t`` map (about the zoom change, or the
        roll in radians) from which a candidate is warped.
    """

    tau_px: float = 1.0
    score: str = "chained"
    anchor: bool = True
    pins: bool = True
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
    motion: GlobalMotionConfig = dataclasses.field(default_factory=GlobalMotionConfig)
    wide_retry: bool = True
    anchor_warp: bool = True
    warp_min_distortion: float = 0.05

    def __post_init__(self) -> None:
        owner = type(self).__name__
        check_positive(owner, "tau_px", self.tau_px)
        check_choice(owner, "score", self.score, ("epe", "chained"))
        for name in ("anchor", "pins", "fb_check", "anchor_warp", "wide_retry"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{owner}.{name} must be a bool, got {getattr(self, name)!r}")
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
        if self.workers is not None and (not isinstance(self.workers, int) or isinstance(self.workers, bool)
                                         or self.workers < 1):
            raise ValueError(f"{owner}.workers must be None or an int >= 1, got {self.workers!r}")
        if not isinstance(self.motion, GlobalMotionConfig):
            raise TypeError(f"{owner}.motion must be a GlobalMotionConfig (or a mapping of its fields)")
        check_positive(owner, "warp_min_distortion", self.warp_min_distortion)

    def kalman_config(self) -> KalmanPriorConfig:
        """The :class:`~amfst_cv.tracking.prior.KalmanPriorConfig` of the ``prior_*`` fields."""
        try:
            return KalmanPriorConfig(process_var_px2=self.prior_process_var_px2,
                                     measurement_var_px2=self.prior_measurement_var_px2,
                                     velocity_decay=self.prior_velocity_decay)
        except ValueError as exc:
            raise ValueError(f"{type(self).__name__}: {exc}") from None


@dataclasses.dataclass(frozen=True)
class Step:
    """Everything a tracker decided at one frame (for tracks, plots and lessons).

    Attributes
    ----------
    frame_index : int
    positions_xy : numpy.ndarray, shape (N, 2), float32, pixels
        Point positions at this frame (held positions for occluded points).
    visible : numpy.ndarray, shape (N,), bool
    epe_px : numpy.ndarray, shape (N,), float32, pixels
        ``E`` of the chosen candidate (visible points), else the best ``E``
        over the candidates (``inf`` when none was valid).
    source_frame : numpy.ndarray, shape (N,), int32
        Frame each position came from; ``-1`` where the position was held.
    candidate_frames : numpy.ndarray, shape (F,), int64
        The back-checked frames, in row order of the matrices.
    epe_matrix : numpy.ndarray, shape (F, N), float32, pixels
        Forward-backward errors ``E[f, p]``.
    score_matrix : numpy.ndarray, shape (F, N), float32, pixels
        What was compared (``E`` or the chained score).
    mask_matrix : numpy.ndarray, shape (F, N), bool, or None
        ``O_mask[f, p]``: the prediction from ``f`` fell in the instrument mask.
    predictions_xy : numpy.ndarray, shape (F, N, 2), float32, pixels
        Forward predictions ``y_f(p)`` (NaN where not computed).
    reliable_frames : tuple of int
        A-MFST: the reliable set ``R`` after this frame; MFST: the candidates;
        chain: the previous frame.
    memory_frames : tuple of int
        Frames whose features are held after this step.
    flow_calls : int
        Backend ``track`` calls made at this frame.
    prepare_calls : int
        Backend ``prepare`` calls made for this frame, at the step or ahead
        (:meth:`prepare_frame`; 1 by design: features are computed once per
        frame and reused by every back-check).
    flow_seconds : float
        Wall time during which a backend ``prepare`` or ``track`` call was
        running (with concurrent calls, the union of their intervals; so
        ``seconds - flow_seconds`` is the manager's own time).
    seconds : float
        Wall time of the whole step.
    """

    frame_index: int
    positions_xy: np.ndarray
    visible: np.ndarray
    epe_px: np.ndarray
    source_frame: np.ndarray
    candidate_frames: np.ndarray
    epe_matrix: np.ndarray
    score_matrix: np.ndarray
    mask_matrix: np.ndarray | None
    predictions_xy: np.ndarray
    reliable_frames: tuple[int, ...]
    memory_frames: tuple[int, ...]
    flow_calls: int
    prepare_calls: int
    flow_seconds: float
    seconds: float

    @property
    def occluded(self) -> np.ndarray:
        """``~visible``, shape (N,), bool."""
        return ~self.visible



@dataclasses.dataclass
class SequenceState:
    """What a tracker knows about the sequence it is tracking: made by ``init``, updated by ``track``.

    Attributes
    ----------
    like : (tuple, numpy.dtype)
        Shape and dtype of the first frame (every frame must match).
    shape_hw : (int, int)
        Frame size, pixels.
    query : numpy.ndarray, shape (N, 2), float32, pixels
        The query points (frame 0).
    positions : numpy.ndarray, shape (N, 2), float32, pixels
        Latest positions (held where hidden).
    visible : numpy.ndarray, shape (N,), bool
        Latest visibility.
    guess : numpy.ndarray, shape (N, 2), float32, pixels
        Initial guesses for the next frame (before its global motion).
    last_visible_frame : numpy.ndarray, shape (N,), int64
        Last frame each point was visible in (the pins of A-MFST).
    from_query : dict int -> numpy.ndarray (3, 3)
        ``C_f``, the global map from the query frame to each remembered frame.
    motion_image : numpy.ndarray or None
        The last frame's image for the global-motion estimate (None: motion off).
    prior : ConstantVelocityKalman or None
        The motion prior (``prior = "kalman"``).
    step_affine : numpy.ndarray or None, shape (2, 3)
        The scene affine of the last step (shared by the coherence filter and the guess).
    """

    like: tuple
    shape_hw: tuple[int, int]
    query: np.ndarray
    positions: np.ndarray
    visible: np.ndarray
    guess: np.ndarray
    last_visible_frame: np.ndarray
    from_query: dict
    motion_image: np.ndarray | None
    prior: ConstantVelocityKalman | None
    step_affine: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class PreparedFrame:
    """A frame's work that needs no sequence state, done ahead by :meth:`_Tracker.prepare_frame`.

    The flow backend's features and the global-motion image depend on the
    frame alone, and the global motion on two consecutive frames alone, so the
    pipeline computes them in its prefetch thread while the tracker is still on
    the previous frame (:func:`amfst_cv.pipeline.run`). The results are the
    same bits as when :meth:`~_Tracker.track` computes them itself.

    Attributes
    ----------
    frame : numpy.ndarray, shape (H, W, 3) uint8 BGR (or (H, W) grey)
        The frame it was made from (``track`` checks that it is given that frame).
    features : object
        ``flow.prepare(frame)``.
    motion_image : numpy.ndarray, shape (H', W'), uint8, or None
        :func:`~amfst_cv.tracking.motion.motion_image` of the frame (None: motion off).
    motion : GlobalMotion or None
        The global motion from ``previous_image`` to ``motion_image`` (None:
        not estimated ahead; ``track`` then estimates it).
    previous_image : numpy.ndarray or None
        The motion image ``motion`` was measured from; ``track`` uses
        ``motion`` only if that is the image of the frame it tracked last.
    seconds : float
        Wall seconds of the flow's ``prepare`` and of the motion estimate.
    """

    frame: np.ndarray
    features: Any
    motion_image: np.ndarray | None
    motion: GlobalMotion | None
    previous_image: np.ndarray | None
    seconds: float


class _Tracker:
    """Shared machinery; subclasses define candidates, choice and what memory keeps.

    The per-sequence state is one :class:`SequenceState` (``self.state``); the
    frame memory holds the per-frame records. Scoring, the coherence filter and
    the guess policy are injected parts (:mod:`~amfst_cv.tracking.parts`), by
    default the ones the configuration describes (:meth:`default_parts`).
    :class:`ChainTracker` takes the baseline's parts and overrides two hooks
    (no warped candidates, no wide retries): :meth:`_candidate_warp`,
    :meth:`_wide_retry`.

    Parameters
    ----------
    flow : FlowBackend
    k : int, keyword-only
    config : TrackerConfig, keyword-only
    scorer : Scorer, keyword-only, optional
        ``score(memory, candidates, epe_px) -> (F, N)``.
    coherence : CoherenceFilter, keyword-only, optional
        ``apply(state, visible, chosen_xy)``, hides in place.
    guess_policy : GuessPolicy, keyword-only, optional
        ``next_guess(state, positions, visible, from_query_t) -> (N, 2)``.
    memory : FrameMemory, keyword-only, optional
        Where the per-frame records live (a fresh one by default).
    """

    kind = ""
    #: Whether candidates need the point to have been visible in frame f (SPEC 4.2).
    require_visible = True

    def __init__(self, flow: FlowBackend, *, k: int, config: TrackerConfig, scorer: Scorer | None = None,
                 coherence: CoherenceFilter | None = None, guess_policy: GuessPolicy | None = None,
                 memory: FrameMemory | None = None) -> None:
        self.flow = flow
        self.k = k
        if config.workers is None:
            config = config.replace(workers=preferred_workers(flow))
        self.config = config
        defaults = self.default_parts(config)
        self.scorer = check_part(defaults["scorer"] if scorer is None else scorer, Scorer, "scorer")
        self.coherence = check_part(defaults["coherence"] if coherence is None else coherence, CoherenceFilter,
                                    "coherence")
        self.guess_policy = check_part(defaults["guess"] if guess_policy is None else guess_policy, GuessPolicy,
                                       "guess_policy")
        if getattr(self.guess_policy, "needs_prior", False) and config.prior != "kalman":
            raise ValueError(f"guess_policy {type(self.guess_policy).__name__} needs the motion prior: "
                             f"set TrackerConfig.prior = 'kalman'")
        if memory is not None and not isinstance(memory, FrameMemory):
            raise TypeError(f"memory must be a FrameMemory, got {type(memory).__name__}")
        self.memory = FrameMemory() if memory is None else memory
        self._t = -1
        self._executor: concurrent.futures.ThreadPoolExecutor | None = None
        self._flow_seconds = 0.0
        self._prepare_count = 0
        # (start, end) of each backend track call of the current step; list.append is
        # atomic under the GIL, so worker threads can record without a lock.
        self._track_intervals: list[tuple[float, float]] = []
        self._warp_intervals: list[tuple[float, float]] = []  # candidate warps (not track calls)
        self.state: SequenceState | None = None

    # -- public interface -------------------------------------------------
    @property
    def frame_index(self) -> int:
        """Index of the last processed frame (-1 before :meth:`init`)."""
        return self._t

    def prepare_frame(self, frame: np.ndarray, previous: PreparedFrame | None = None) -> PreparedFrame:
        """The per-frame work of ``frame`` that needs no sequence state (see :class:`PreparedFrame`).

        Safe to call from another thread while the tracker tracks: it reads only
        the flow backend and the configuration.

        Parameters
        ----------
        frame : numpy.ndarray, shape (H, W, 3) uint8 BGR (or (H, W) grey)
        previous : PreparedFrame, optional
            The preceding frame's; given, the global motion from it to ``frame``
            is estimated too.

        Returns
        -------
        PreparedFrame
        """
        frame = check_frame(frame, "frame")
        if previous is not None and not isinstance(previous, PreparedFrame):
            raise TypeError(f"previous must be a PreparedFrame, got {type(previous).__name__}")
        t0 = time.perf_counter()
        features = self.flow.prepare(frame)
        image = motion = None
        if self.config.motion.model != "none":
            image = motion_image(frame, self.config.motion)
            if previous is not None and previous.motion_image is not None:
                motion = estimate_global_motion(previous.motion_image, image, self.config.motion)
        return PreparedFrame(frame, features, image, motion, None if motion is None else previous.motion_image,
                             time.perf_counter() - t0)

    def _take_prepared(self, frame: np.ndarray, prepared: PreparedFrame | None) -> PreparedFrame:
        """``prepared`` checked against ``frame``, or the frame prepared now; counted in the step either way."""
        if prepared is None:
            prepared = self.prepare_frame(frame)  # no previous: the step estimates the global motion itself
        elif not isinstance(prepared, PreparedFrame):
            raise TypeError(f"prepared must be a PreparedFrame, got {type(prepared).__name__}")
        elif prepared.frame is not frame:
            raise ValueError("prepared was made from another frame than the one given: "
                             "pass the frame given to prepare_frame")
        self._flow_seconds += prepared.seconds
        self._prepare_count += 1  # one backend prepare per frame, now or ahead
        return prepared

    def init(self, frame: np.ndarray, query_xy, *, prepared: PreparedFrame | None = None) -> Step:
        """Start a sequence at ``frame`` (index 0) with the query points.

        Parameters
        ----------
        frame : numpy.ndarray, shape (H, W, 3) uint8 BGR (or (H, W) grey)
        query_xy : array_like, shape (N, 2), pixels
            Points to track, inside the image.
        prepared : PreparedFrame, keyword-only, optional
            :meth:`prepare_frame` of ``frame``, made ahead (else made now).

        Returns
        -------
        Step
            The trivial step of frame 0 (every point visible at its query).
        """
        frame = check_frame(frame, "frame")
        query = as_points_xy(query_xy, "query_xy", shape_hw=frame.shape[:2])
        n = query.shape[0]
        self.memory.clear()
        self._flow_seconds = 0.0
        self._track_intervals = []
        self._warp_intervals = []
        prepared = self._take_prepared(frame, prepared)
        prior = None
        if self.config.prior == "kalman":
            prior = ConstantVelocityKalman(self.config.kalman_config())
            prior.start(query)
        self.state = SequenceState(
            like=(frame.shape, frame.dtype), shape_hw=frame.shape[:2], query=query.copy(), positions=query.copy(),
            visible=np.ones(n, bool), guess=query.copy(), last_visible_frame=np.zeros(n, np.int64),
            from_query={0: IDENTITY.copy()},  # frame f -> C_f, the map from the query frame to f
            motion_image=prepared.motion_image, prior=prior)
        self.last_motion: GlobalMotion | None = None
        self.memory.add(FrameRecord(0, prepared.features, query.copy(), np.ones(n, bool), np.zeros(n, np.float32)))
        self._t = 0
        self._start()
        empty = np.zeros((0, n), np.float32)
        return Step(0, query.copy(), np.ones(n, bool), np.zeros(n, np.float32), np.zeros(n, np.int32),
                    np.zeros(0, np.int64), empty, empty, None, np.zeros((0, n, 2), np.float32), (0,),
                    self.memory.frames, 0, self._take_prepare_calls(), self._take_flow_seconds(), 0.0)

    def track(self, frame: np.ndarray, mask: np.ndarray | None = None, *,
              prepared: PreparedFrame | None = None) -> Step:
        """Track the points into the next frame.

        Parameters
        ----------
        frame : numpy.ndarray, shape (H, W, 3) uint8
            Same shape and dtype as the first frame.
        mask : numpy.ndarray, shape (H, W), bool or uint8, optional
            Instrument mask of this frame (nonzero = instrument).
        prepared : PreparedFrame, keyword-only, optional
            :meth:`prepare_frame` of ``frame`` (with the previous frame's as
            ``previous``), made ahead; else the work is done now.

        Returns
        -------
        Step
        """
        if self._t < 0:
            raise RuntimeError("call init(frame, query_xy) before track()")
        start = time.perf_counter()
        frame = check_frame(frame, "frame", like=self.state.like)
        mask_b = None if mask is None else check_mask(mask, self.state.shape_hw)
        t = self._t + 1
        self._track_intervals = []
        self._warp_intervals = []
        prepared = self._take_prepared(frame, prepared)
        features = prepared.features
        motion = self._estimate_motion(prepared)
        wide = motion is not None and not motion.reliable and getattr(self.flow, "supports_wide_search", False)
        g_t = IDENTITY if motion is None else motion.matrix
        from_query_t = g_t @ self.state.from_query[t - 1]
        candidates = self._candidate_frames(t)
        if self.config.initial_guess == "none":
            guess = None
        else:
            guess = self.state.guess if motion is None or not motion.reliable else predict_points(
                motion, self.state.guess, shape_hw=self.state.shape_hw, local_sigma_px=self.config.motion.local_sigma_px)
        warps = {f: self._candidate_warp(f, from_query_t) for f in candidates}
        retry = self._wide_retry(wide)
        results = self._map(lambda f: self._forward_backward(f, features, guess, warps[f], wide,
                                                             retry=retry and f == t - 1), candidates)
        preds = np.stack([r[0] for r in results])  # (F, N, 2)
        epe = np.stack([r[1] for r in results])  # (F, N)
        mask_matrix = None if mask_b is None else _sample_mask(mask_b, preds)
        excluded = excluded_candidates(epe, mask_matrix)
        score = self.scorer.score(self.memory, candidates, epe)
        occluded = occlusion_rule(epe, excluded, self.config.tau_px)
        rows, reliable = self._choose(t, candidates, score, excluded, occluded)
        cols = np.arange(epe.shape[1])
        chosen_epe = epe[rows, cols]
        visible = ~occluded & ~excluded[rows, cols] & (chosen_epe <= self.config.tau_px)
        self.state.step_affine = None  # the frame's scene motion, fitted once and shared with the guess
        self.coherence.apply(self.state, visible, preds[rows, cols])
        positions = np.where(visible[:, None], preds[rows, cols], self.state.positions).astype(np.float32)
        cand = np.asarray(candidates, np.int64)
        source = np.where(visible, cand[rows], -1).astype(np.int32)
        best_any = np.where(excluded, np.inf, epe).min(axis=0)
        epe_out = np.where(visible, chosen_epe, best_any).astype(np.float32)
        sigma = np.where(visible, score[rows, cols], np.inf).astype(np.float32)

        self._update_guess(positions, visible, from_query_t)
        self.state.positions = positions
        self.state.visible = visible
        self.state.last_visible_frame[visible] = t
        self.memory.add(FrameRecord(t, features, positions, visible, sigma))
        self.memory.keep(self._keep_frames(t, reliable))
        self.state.from_query[t] = from_query_t
        self.state.from_query = {f: self.state.from_query[f] for f in self.memory.frames}
        self._t = t
        return Step(t, positions.copy(), visible.copy(), epe_out, source, cand, epe, score, mask_matrix, preds,
                    tuple(int(f) for f in reliable), self.memory.frames, len(self._track_intervals),
                    self._take_prepare_calls(), self._take_flow_seconds(), time.perf_counter() - start)


    # -- hooks (ChainTracker overrides them) --------------------------------
    def _wide_retry(self, wide: bool) -> bool:
        """Whether points failing the narrow ``t-1`` search get one wide retry this frame."""
        return self.config.wide_retry and not wide and getattr(self.flow, "supports_wide_search", False)

    def frames_held_bound(self) -> int:
        """Frames of features the memory holds at most during a step (A-MFST-k: ``R``, ``t-1``, ``t``).

        An estimate for A-MFST with pins: a pinned frame stays while its point is hidden.
        """
        return self.k + 1

    @classmethod
    def default_parts(cls, config: TrackerConfig) -> dict[str, object]:
        """The parts ``config`` describes (``{"scorer", "coherence", "guess"}``); the chain takes the baseline's."""
        return parts_from_config(config)

    def _update_guess(self, positions: np.ndarray, visible: np.ndarray, from_query_t: np.ndarray | None = None) -> None:
        """Initial guesses for the next frame, from the guess policy."""
        self.state.guess = self.guess_policy.next_guess(self.state, positions, visible, from_query_t)

    def close(self) -> None:
        """Release the worker threads (if ``workers > 1``)."""
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- shared machinery -------------------------------------------------
    def _take_prepare_calls(self) -> int:
        """Backend ``prepare`` calls since the last step (reset)."""
        count, self._prepare_count = self._prepare_count, 0
        return count

    def _take_flow_seconds(self) -> float:
        """Prepare time plus the wall time covered by the step's track calls (their union)."""
        value = self._flow_seconds + _union_seconds(self._track_intervals + self._warp_intervals)
        self._flow_seconds = 0.0
        return value

    def _map(self, fn: Callable, items: Sequence[int]) -> list:
        if self.config.workers > 1 and len(items) > 1:
            if self._executor is None:
                self._executor = concurrent.futures.ThreadPoolExecutor(self.config.workers,
                                                                       thread_name_prefix="amfst-flow")
            return list(self._executor.map(fn, items))
        return [fn(f) for f in items]

    def _timed_track(self, src, dst, pts_xy, init_xy, **extra):
        t0 = time.perf_counter()
        out = self.flow.track(src, dst, pts_xy, init_xy=init_xy, **extra)
        self._track_intervals.append((t0, time.perf_counter()))
        return out

    def _uses_fb(self) -> bool:
        return True

    def _estimate_motion(self, prepared: PreparedFrame) -> GlobalMotion | None:
        """The global motion ``t-1 -> t`` (None when ``motion.model`` is ``none``); keeps frame t's image.

        The estimate made ahead is used when it was measured from the image of
        frame ``t-1`` as this tracker saw it (the same object), else it is made now.
        """
        if self.state.motion_image is None:
            return None
        motion = prepared.motion
        if motion is None or prepared.previous_image is not self.state.motion_image:
            t0 = time.perf_counter()
            motion = estimate_global_motion(self.state.motion_image, prepared.motion_image, self.config.motion)
            self._flow_seconds += time.perf_counter() - t0
        self.state.motion_image = prepared.motion_image
        self.last_motion = motion
        return motion

    def _candidate_warp(self, f: int, from_query_t: np.ndarray) -> np.ndarray | None:
        """The ``f -> t`` homography when candidate ``f`` is to be warped before matching, else None."""
        if not self.config.anchor_warp or not getattr(self.flow, "supports_warp", False):
            return None
        f_to_t = from_query_t @ np.linalg.inv(self.state.from_query[f])
        if warp_distortion(f_to_t, self.state.shape_hw) < self.config.warp_min_distortion:
            return None
        return f_to_t

    def _track_call(self, src, dst, pts_xy, init_xy, wide: bool):
        if wide:
            return self._timed_track(src, dst, pts_xy, init_xy, wide=True)
        return self._timed_track(src, dst, pts_xy, init_xy)

    def _forward_backward(self, f: int, features_t: Any, guess: np.ndarray | None, warp: np.ndarray | None = None,
                          wide: bool = False, *, retry: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Predictions ``y_f`` (N, 2) and errors ``E[f]`` (N,) for candidate frame ``f``.

        With ``warp`` (the ``f -> t`` homography) the candidate's features are
        warped by it first and the points start at ``warp(x_f)``; the backward
        result is mapped back through ``warp^-1``, so ``E`` is measured in
        frame ``f`` as without warping.
        """
        record = self.memory[f]
        n = record.positions_xy.shape[0]
        preds = np.full((n, 2), np.nan, np.float32)
        epe = np.full(n, np.inf, np.float32)
        idx = np.flatnonzero(record.visible) if self.require_visible else np.arange(n)
        if idx.size == 0:
            return preds, epe
        x = record.positions_xy[idx]
        g = None if guess is None else guess[idx]
        src_features, x_src, src_ok = record.features, x, None
        if warp is not None:
            t0 = time.perf_counter()
            src_features = self.flow.warp_features(record.features, warp)
            self._warp_intervals.append((t0, time.perf_counter()))  # may run in a worker thread
            x_src = apply_motion(warp, x)
            src_ok = points_inside(x_src, self.state.shape_hw)
            x_src = np.where(src_ok[:, None], x_src, x).astype(np.float32)
        inverse = None if warp is None else np.linalg.inv(warp)
        y, err = self._fb_pass(src_features, features_t, x_src, g, wide, x_ref=x, inverse=inverse, src_ok=src_ok)
        if retry:
            again = np.flatnonzero(~(err <= self.config.tau_px))
            if again.size:
                # the t-1 candidate once more with a wide search, unwarped; kept where its E is lower
                y2, e2 = self._fb_pass(record.features, features_t, x[again], None if g is None else g[again], True,
                                       x_ref=x[again])
                better = e2 < err[again]
                y[again[better]] = y2[better]
                err[again[better]] = e2[better]
        preds[idx] = y
        epe[idx] = err
        return preds, epe

    def _fb_pass(self, src_features, features_t, x_src: np.ndarray, g: np.ndarray | None, wide: bool, *,
                 x_ref: np.ndarray, inverse: np.ndarray | None = None, src_ok: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """One forward (``src -> t``) and backward pass; ``(y, E)`` with ``E = ||inverse(z) - x_ref||``.

        ``x_src`` are the points in the source features (``x_ref`` mapped by the
        warp, if any); ``src_ok`` marks those that landed inside the warped image.
        """
        y, valid_fwd = self._track_call(src_features, features_t, x_src, g, wide)
        if src_ok is not None:
            valid_fwd = valid_fwd & src_ok
        if not self._uses_fb():
            return y, np.where(valid_fwd, 0.0, np.inf).astype(np.float32)
        # Only points whose forward track is valid go back: the others have
        # E = inf whatever the backward track says, and LK tracks each point
        # independently, so the result is the same as tracking all of them.
        ok = np.flatnonzero(valid_fwd)
        err = np.full(x_src.shape[0], np.inf, np.float32)
        if ok.size:
            x_ok, y_ok = x_src[ok], y[ok]
            # The backward track starts where the forward one would land if the
            # guess had been exact, shifted by the forward's departure from the
            # guess: neither direction is handed the answer.
            back_init = None if g is None else (x_ok + (y_ok - g[ok])).astype(np.float32)
            z, valid_bwd = self._track_call(features_t, src_features, y_ok, back_init, wide)
            if inverse is not None:
                z = apply_motion(inverse, z)
            err[ok] = endpoint_error(x_ref[ok], z, valid_bwd)
        return y, err

    # -- per-kind hooks ---------------------------------------------------
    def _start(self) -> None:
        pass

    def _candidate_frames(self, t: int) -> list[int]:
        raise NotImplementedError

    def _choose(self, t, candidates, score, excluded, occluded) -> tuple[np.ndarray, Sequence[int]]:
        raise NotImplementedError

    def _keep_frames(self, t: int, reliable: Sequence[int]) -> set[int]:
        raise NotImplementedError


def _union_seconds(intervals: Sequence[tuple[float, float]]) -> float:
    """Total length of the union of ``(start, end)`` time intervals, seconds."""
    total, reach = 0.0, -np.inf
    for start, end in sorted(intervals):
        if end > reach:
            total += end - max(start, reach)
            reach = end
    return total


def _sample_mask(mask: np.ndarray, preds_xy: np.ndarray) -> np.ndarray:
    """``O_mask[f, p]``: is the prediction's nearest pixel in the mask (False where NaN or outside)."""
    h, w = mask.shape
    flat = preds_xy.reshape(-1, 2)
    inside = points_inside(flat, (h, w))
    out = np.zeros(flat.shape[0], bool)
    xi = np.rint(flat[inside, 0]).astype(np.intp)
    yi = np.rint(flat[inside, 1]).astype(np.intp)
    out[inside] = mask[yi, xi]
    return out.reshape(preds_xy.shape[:2])


class ChainTracker(_Tracker):
    """Frame-to-frame tracking ``t-1 -> t`` (``chain``; ``chain+fb`` with ``fb_check=True``)."""

    kind = "chain"
    require_visible = False

    def _uses_fb(self) -> bool:
        return self.config.fb_check

    # the baseline: plain EPE, no coherence filter, guesses at the latest (held) positions, no warps or retries
    @classmethod
    def default_parts(cls, config: TrackerConfig) -> dict[str, object]:
        return parts_from_config(config, baseline=True)

    def frames_held_bound(self) -> int:
        return 2  # t-1 and t

    def _wide_retry(self, wide: bool) -> bool:
        return False

    def _candidate_warp(self, f, from_query_t):
        return None

    def _candidate_frames(self, t: int) -> list[int]:
        return [t - 1]

    def _choose(self, t, candidates, score, excluded, occluded):
        return np.zeros(score.shape[1], np.int64), (t - 1,)

    def _keep_frames(self, t, reliable):
        return {t}


class MFSTTracker(_Tracker):
    """Multi-Flow Sparse Tracker with fixed log-spaced candidates (``mfst``, k = 2..7)."""

    kind = "mfst"

    def _candidate_frames(self, t: int) -> list[int]:
        # Oldest first, so that per-point ties favour the query frame.
        return sorted(mfst_candidate_frames(t, self.k))

    def _choose(self, t, candidates, score, excluded, occluded):
        rows, _ = best_candidate(score, excluded)
        return rows, tuple(candidates)

    def _keep_frames(self, t, reliable):
        reach = mfst_reach_px(self.k)
        return {0} | set(range(max(1, t - reach + 1), t + 1))

    def frames_held_bound(self) -> int:
        return 2 + mfst_reach_px(self.k)  # frame 0, the reach back from t-1, and t while it is added


class AMFSTTracker(_Tracker):
    """Adaptive Multi-Flow Sparse Tracker (``amfst``, k = 2..8): ``n_f = k-1`` reliable frames + ``t-1``."""

    kind = "amfst"

    def _start(self) -> None:
        self._reliable: list[int] = [0]

    @property
    def reliable_frames(self) -> tuple[int, ...]:
        """The current reliable set ``R``."""
        return tuple(self._reliable)

    def _candidate_frames(self, t: int) -> list[int]:
        frames = sorted(set(self._reliable))
        if t - 1 not in frames:
            frames.append(t - 1)
        return frames

    def _required_rows(self, candidates: list[int], occluded: np.ndarray, n_frames: int) -> list[int]:
        required: list[int] = []
        if self.config.anchor and 0 in candidates:
            required.append(candidates.index(0))
        if self.config.pins and occluded.any():
            pinned = np.unique(self.state.last_visible_frame[occluded])
            rows = [candidates.index(int(f)) for f in pinned[::-1] if int(f) in candidates]  # newest first
            for row in rows:
                if len(required) >= n_frames:
                    break  # the oldest pins are released
                if row not in required:
                    required.append(row)
        return required

    def _choose(self, t, candidates, score, excluded, occluded):
        n_frames = self.k - 1
        objective = amfst_objective_matrix(score, excluded, occluded, self.config.penalty_px)
        required = self._required_rows(candidates, occluded, n_frames)
        chosen_rows = amfst_choose_frames(objective, n_frames, required_rows=required)
        rows, _ = best_candidate(score, excluded, chosen_rows)
        self._reliable = [candidates[r] for r in chosen_rows]
        return rows, tuple(self._reliable)

    def _keep_frames(self, t, reliable):
        return set(reliable) | {t}


_CLASSES = {"chain": ChainTracker, "mfst": MFSTTracker, "amfst": AMFSTTracker}


def make_tracker(name: str, *, k: int | None = None, flow: str | FlowBackend = "lk",
                 flow_config: Config | Mapping[str, Any] | None = None,
                 config: TrackerConfig | Mapping[str, Any] | None = None,
                 variant: str | None = None, scorer: Scorer | None = None, coherence: CoherenceFilter | None = None,
                 guess_policy: GuessPolicy | None = None) -> _Tracker:
    """Build a tracker by name.

    Parameters
    ----------
    name : {"chain", "mfst", "amfst"}
    k : int, optional
        Number of back-checked frames: MFST 2..7 (default 4), A-MFST 2..8
        (default 4); chain takes only 1.
    flow : str or FlowBackend
        Flow backend name (``"lk"``, ``"dis"``, ...) or a backend instance.
    flow_config : Config or mapping, optional
        The backend's configuration (with a name); a mapping is converted
        with the backend's config class when it has one.
    config : TrackerConfig or mapping, optional
    variant : {"paper"}, optional
        ``"paper"``: the literal A-MFST rule (no anchor, ``epe``, no pins),
        applied over ``config``.
    scorer, coherence, guess_policy : optional
        Parts replacing the ones ``config`` describes (:mod:`~amfst_cv.tracking.parts`).

    Returns
    -------
    ChainTracker or MFSTTracker or AMFSTTracker

    Raises
    ------
    ValueError
        Unknown name, ``k`` out of range, unknown variant or config key.
    """
    if name not in _CLASSES:
        raise ValueError(f"unknown tracker {name!r}; choose one of {', '.join(TRACKER_KINDS)}")
    low, high = K_RANGES[name]
    if k is None:
        k = DEFAULT_K[name]
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not low <= k <= high:
        raise ValueError(f"k for {name} must be an int in [{low}, {high}], got {k!r}")
    if config is None:
        config = TrackerConfig()
    elif isinstance(config, Mapping):
        config = TrackerConfig.from_dict(config)
    elif not isinstance(config, TrackerConfig):
        raise TypeError(f"config must be a TrackerConfig or a mapping, got {type(config).__name__}")
    if variant is not None:
        if variant != "paper":
            raise ValueError(f"unknown variant {variant!r}; the only named variant is 'paper'")
        config = config.replace(**PAPER_VARIANT)
    if isinstance(flow, str):
        backend = _make_flow_backend(flow, flow_config)
    else:
        if flow_config is not None:
            raise ValueError("flow_config is only used with a flow backend name, not with an instance")
        if not isinstance(flow, FlowBackend):
            raise TypeError(f"flow must be a backend name or a FlowBackend, got {type(flow).__name__}")
        backend = flow
    return _CLASSES[name](backend, k=int(k), config=config, scorer=scorer, coherence=coherence,
                          guess_policy=guess_policy)


def _make_flow_backend(name: str, flow_config) -> FlowBackend:
    """Backend ``name`` from a config instance, or from a mapping through the one flow factory."""
    if isinstance(flow_config, Config):
        return make_flow(name, config=flow_config)
    return build_flow(name, flow_config, flag=None)


_SPEC_RE = re.compile(r"^(chain|mfst|amfst)(\d*)((?:\+[a-z]+)*)(?::([a-z]+))?$")


def parse_tracker_spec(spec: str) -> tuple[str, int, dict[str, Any]]:
    """Parse a short tracker name as used in tables: ``chain``, ``chain+fb``, ``mfst4``, ``amfst7``, ``amfst4:paper``.

    Returns
    -------
    name : str
        Tracker kind.
    k : int
    options : dict
        Extra keyword arguments: ``{"config": {"fb_check": True}}`` for
        ``+fb``, ``{"variant": "paper"}`` for ``:paper``.

    Examples
    --------
    >>> parse_tracker_spec("amfst4")
    ('amfst', 4, {})
    >>> parse_tracker_spec("chain+fb")
    ('chain', 1, {'config': {'fb_check': True}})
    """
    if not isinstance(spec, str):
        raise TypeError(f"tracker spec must be a str, got {type(spec).__name__}")
    match = _SPEC_RE.match(spec.strip().lower())
    if not match:
        raise ValueError(f"unknown tracker {spec!r}; use chain, chain+fb, mfst2..mfst7, amfst2..amfst8 "
                         "(optionally ':paper' for the literal A-MFST rule)")
    name, digits, plus, variant = match.groups()
    if name == "chain":
        if digits:
            raise ValueError(f"unknown tracker {spec!r}: chain takes no frame count")
        k = 1
    else:
        if not digits:
            raise ValueError(f"unknown tracker {spec!r}: give the frame count, e.g. {name}4")
        k = int(digits)
        low, high = K_RANGES[name]
        if not low <= k <= high:
            raise ValueError(f"tracker {spec!r}: k for {name} must be in [{low}, {high}]")
    options: dict[str, Any] = {}
    for flag in filter(None, plus.split("+")):
        if flag == "fb" and name == "chain":
            options.setdefault("config", {})["fb_check"] = True
        else:
            raise ValueError(f"unknown tracker option '+{flag}' in {spec!r}")
    if variant is not None:
        if variant != "paper" or name != "amfst":
            raise ValueError(f"unknown variant ':{variant}' in {spec!r}; only amfstK:paper exists")
        options["variant"] = "paper"
    return name, k, options


def tracker_from_spec(spec: str, *, flow: str | FlowBackend = "lk", flow_config=None,
                      config: TrackerConfig | Mapping[str, Any] | None = None) -> _Tracker:
    """:func:`make_tracker` from a short name (``"amfst4"``); ``+fb`` is applied over ``config``."""
    name, k, options = parse_tracker_spec(spec)
    base = config if isinstance(config, TrackerConfig) else TrackerConfig.from_dict(config or {})
    if "config" in options:
        base = base.replace(**options["config"])
    return make_tracker(name, k=k, flow=flow, flow_config=flow_config, config=base, variant=options.get("variant"))
