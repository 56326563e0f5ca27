"""Chain, MFST-k and A-MFST-k sparse point trackers behind one interface.

Every tracker follows ``N`` query points through a video, one frame at a time::

    tracker = make_tracker("amfst", k=4)           # parameters at construction
    step = tracker.init(frame0, query_xy)          # data at the call
    for frame, mask in stream:
        step = tracker.track(frame, mask=mask)     # a Step per frame

Per frame ``t`` each tracker

1. prepares the frame's flow features once (kept in the frame memory);
2. for each candidate frame ``f`` tracks the stored positions ``x_f`` forward
   to ``t`` (``y_f``) and back (``z_f``): ``E[f, p] = ||z_f - x_f||`` (SPEC 4.2);
3. excludes candidates with ``E = inf`` or whose prediction lies in the
   instrument mask; a point is occluded when none is left or the best ``E``
   exceeds ``tau_px`` (MFST/A-MFST: when that loses more than ``collapse_share``
   of the points visible at ``t-1`` under a reliable global motion, steps 2-3
   run once more without the motion, and the better pass is kept);
4. picks one candidate per visible point and moves it there; occluded points
   hold their last visible position and are marked not visible.

They differ in the candidates (step 2) and the choice (step 4):

``chain``
    ``F = {t-1}``: frame-to-frame tracking, the paper's stand-in for SENDD,
    from every point's latest (possibly held) position; ``chain+fb`` applies
    the ``tau_px`` rule. Being the baseline, it takes none of the extras
    (coherence check, neighbour guesses, warped candidates, wide retries).
``mfst``
    ``F`` = the first ``k`` of ``[0, t-1, t-2, t-4, ...]``; each point takes
    its lowest-score candidate (SPEC 4.4).
``amfst``
    ``F = R + [t-1]`` with ``R`` the reliable set of ``n_f = k - 1`` past
    frames, chosen each frame by the exact subset search of
    :func:`~amfst_cv.tracking.selection.amfst_choose_frames` (SPEC 4.5).

A point is visible when its best non-excluded candidate *in the chosen set*
passes ``tau_px``. The open choices of SPEC 4.5 (``anchor``, ``score``,
``pins``) are fields of :class:`~amfst_cv.tracking.config.TrackerConfig`;
``variant="paper"`` gives the literal rule. The maths are pure functions in
:mod:`~amfst_cv.tracking.selection`; one candidate's forward-backward check is
:class:`~amfst_cv.tracking.back_check.ForwardBackward`; the flow calls and their clock go
through :class:`~amfst_cv.tracking.timed_flow.TimedFlow`.

References
----------
Chen, Wu, Schmidt, Salcudean, "A-MFST: Adaptive Multi-Flow Sparse Tracker for
Real-Time Tissue Tracking Under Occlusion". Neoral, Šerých, Matas, "MFT:
Long-Term Tracking of Every Pixel", WACV 2024.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Any, Sequence

import numpy as np

from .._validate import as_points_xy, check_frame, check_mask, points_inside
from ..flow.base import FlowBackend, preferred_workers, usable_cpus
from .back_check import CandidatePlan, ForwardBackward
from .config import TrackerConfig
from .memory import FrameMemory, FrameRecord
from .motion import IDENTITY, CornerTracks, GlobalMotion, anchored_estimate, estimate_global_motion, \
    fit_global_motion, fit_query_map, motion_image, predict_points, tissue_corners, track_corners, warp_distortion
from .parts import CoherenceFilter, GuessPolicy, Scorer, check_part, parts_from_config
from .prior import ConstantVelocityKalman
from .propagation import MIN_MOVERS
from .selection import (agreeing_candidates, amfst_choose_frames, amfst_objective_matrix, best_candidate, cover_pins,
                        excluded_candidates, implausible_restores, log_spaced_pins, mfst_candidate_frames,
                        mfst_reach_frames, occlusion_rule)
from .state import PreparedFrame, SequenceState, Step
from .timed_flow import TimedFlow

__all__ = ["Tracker", "ChainTracker", "MFSTTracker", "AMFSTTracker", "TRACKER_CLASSES"]


class Tracker:
    """The per-frame method shared by the three kinds; subclasses give candidates, choice and what memory keeps.

    The sequence state is one :class:`~amfst_cv.tracking.state.SequenceState`
    (``self.state``) plus the frame memory. Scoring, the coherence filter and
    the guess policy are parts (:mod:`~amfst_cv.tracking.parts`), by default
    the ones the configuration describes (:meth:`default_parts`).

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
        self.calls = TimedFlow(flow, workers=config.workers,
                               overlap_prepare=config.overlap_prepare and usable_cpus() > 1)
        self.back_check = ForwardBackward(self.calls, tau_px=config.tau_px, backward=self._uses_fb(),
                                          require_visible=self.require_visible,
                                          fine_passes=self._fine_passes(config, flow))
        self._t = -1
        self.state: SequenceState | None = None

    @property
    def frame_index(self) -> int:
        """Index of the last processed frame (-1 before :meth:`init`)."""
        return self._t

    # -- the frame's own work (no sequence state) ----------------------------
    def prepare_frame(self, frame: np.ndarray, previous: PreparedFrame | None = None) -> PreparedFrame:
        """The per-frame work of ``frame`` that needs no sequence state (see :class:`PreparedFrame`).

        Safe to call from another thread while the tracker tracks: it reads only
        the flow backend and the configuration; the tracks are the same bits.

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
        return self._prepare(frame, None if previous is None else previous.motion_image, in_step=False)

    def _prepare(self, frame: np.ndarray, previous_image: np.ndarray | None, *, in_step: bool) -> PreparedFrame:
        """The :class:`PreparedFrame` of ``frame``, with the global motion from the motion image ``previous_image``
        when one is given.

        ``in_step`` (the step prepares its own frame, the sequence state at hand): the
        motion is fitted once without the corners next to hidden points, and the flow's
        ``prepare`` runs beside it (``TrackerConfig.overlap_prepare``). Else (ahead, maybe
        in another thread) the fit keeps every corner and the two run in turn.
        """
        t0 = time.perf_counter()
        if self.config.motion.model == "none":
            return PreparedFrame(frame, self.flow.prepare(frame), None, None, None, time.perf_counter() - t0)
        image = motion_image(frame, self.config.motion)
        if previous_image is None:
            return PreparedFrame(frame, self.flow.prepare(frame), image, None, None, time.perf_counter() - t0)

        if in_step:
            def estimate() -> GlobalMotion:
                tracks = track_corners(previous_image, image, self.config.motion)
                return fit_global_motion(tracks, self.config.motion, keep=self._tissue_keep(tracks))

            features, motion = self.calls.prepare_beside(frame, estimate)
        else:
            features = self.flow.prepare(frame)
            motion = estimate_global_motion(previous_image, image, self.config.motion)
        return PreparedFrame(frame, features, image, motion, previous_image, time.perf_counter() - t0)

    def _take_prepared(self, frame: np.ndarray, prepared: PreparedFrame | None, *,
                       previous_image: np.ndarray | None = None) -> PreparedFrame:
        """``prepared`` checked against ``frame``, or the frame prepared now; counted in the step either way.

        Prepared now, with the global motion from ``previous_image`` (the motion image of the frame
        tracked last) when one is given.
        """
        if prepared is None:
            prepared = self._prepare(frame, previous_image, in_step=True)
        elif not isinstance(prepared, PreparedFrame):
            raise TypeError(f"prepared must be a PreparedFrame, got {type(prepared).__name__}")
        elif prepared.frame is not frame:
            raise ValueError("prepared was made from another frame than the one given: "
                             "pass the frame given to prepare_frame")
        self.calls.add_seconds(prepared.seconds, prepare=True)  # one backend prepare per frame, now or ahead
        return prepared

    # -- start ---------------------------------------------------------------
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
        self.calls.reset()
        prepared = self._take_prepared(frame, prepared)
        prior = None
        if self.config.prior == "kalman":
            prior = ConstantVelocityKalman(self.config.kalman_config())
            prior.start(query)
        self.state = SequenceState(
            like=(frame.shape, frame.dtype), shape_hw=frame.shape[:2], query=query.copy(), positions=query.copy(),
            visible=np.ones(n, bool), guess=query.copy(), last_visible_frame=np.zeros(n, np.int64),
            restored_frame=np.full(n, -1, np.int64),
            from_query={0: IDENTITY.copy()},  # frame f -> C_f, the map from the query frame to f
            motion_image=prepared.motion_image, prior=prior)
        self.memory.add(FrameRecord(0, prepared.features, query.copy(), np.ones(n, bool), np.zeros(n, np.float32)))
        self._t = 0
        self._start()
        _, prepare_calls, flow_seconds = self.calls.end_step()
        empty = np.zeros((0, n), np.float32)
        return Step(frame_index=0, positions_xy=query.copy(), visible=np.ones(n, bool),
                    epe_px=np.zeros(n, np.float32), source_frame=np.zeros(n, np.int32),
                    candidate_frames=np.zeros(0, np.int64), epe_matrix=empty, score_matrix=empty, mask_matrix=None,
                    predictions_xy=np.zeros((0, n, 2), np.float32), reliable_frames=(0,),
                    memory_frames=self.memory.frames, flow_calls=0, prepare_calls=prepare_calls,
                    flow_seconds=flow_seconds, seconds=0.0)

    # -- one frame -------------------------------------------------------------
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
        self.calls.begin_step()
        made_here = prepared is None
        prepared = self._take_prepared(frame, prepared, previous_image=self.state.motion_image)

        # 1. the scene's global motion t-1 -> t
        motion = self._estimate_motion(prepared, fitted_here=made_here)

        # 2. forward-backward from every candidate frame: predictions y_f and errors E[f, p]; exclusion and
        #    occlusion. A pass that loses most points under a "reliable" motion is made again without it.
        candidates = self._candidate_frames(t)
        match = self._match(prepared.features, motion, candidates, mask_b, t)
        rematched = self._collapsed(match, motion)
        if rematched:
            again = self._match(prepared.features, _unreliable_like(motion), candidates, mask_b, t)
            # kept only where it undoes the collapse: a frame that loses its points either way is just hard,
            # and a wide search from unmoved guesses finds more look-alikes than the narrow one
            if again.occluded.sum() < match.occluded.sum() and not self._lost_too_many(again):
                match = again
        from_query_t, preds, epe, mask_matrix = match.from_query_t, match.preds, match.epe, match.mask_matrix
        excluded, score, occluded = match.excluded, match.score, match.occluded

        # 3. the choice of frames and of one candidate per point
        rows, reliable = self._choose(t, candidates, score, excluded, occluded)
        cols = np.arange(epe.shape[1])
        chosen_epe = epe[rows, cols]
        chosen_xy = preds[rows, cols]
        visible = ~occluded & ~excluded[rows, cols] & (chosen_epe <= self.config.tau_px)
        self.state.step_affine = None  # the frame's scene motion, fitted once and shared with the guess
        self.coherence.apply(self.state, visible, chosen_xy)
        visible &= ~self._drifting(visible, chosen_xy, from_query_t)

        # 4. move the visible points, hold the others, measure C_t, remember the frame
        positions = np.where(visible[:, None], chosen_xy, self.state.positions).astype(np.float32)
        from_query_t = self._measured_map(from_query_t, positions, visible)
        cand = np.asarray(candidates, np.int64)
        source = np.where(visible, cand[rows], -1).astype(np.int32)
        best_any = np.where(excluded, np.inf, epe).min(axis=0)
        epe_out = np.where(visible, chosen_epe, best_any).astype(np.float32)
        sigma = np.where(visible, score[rows, cols], np.inf).astype(np.float32)
        self._remember(t, prepared.features, positions, visible, sigma, reliable, from_query_t)

        flow_calls, prepare_calls, flow_seconds = self.calls.end_step()
        return Step(frame_index=t, positions_xy=positions.copy(), visible=visible.copy(), epe_px=epe_out,
                    source_frame=source, candidate_frames=cand, epe_matrix=epe, score_matrix=score,
                    mask_matrix=mask_matrix, predictions_xy=preds, reliable_frames=tuple(int(f) for f in reliable),
                    memory_frames=self.memory.frames, flow_calls=flow_calls, prepare_calls=prepare_calls,
                    flow_seconds=flow_seconds, seconds=time.perf_counter() - start, rematched=rematched)

    def _match(self, features_t: Any, motion: GlobalMotion | None, candidates: list[int],
               mask_b: np.ndarray | None, t: int) -> "_Match":
        """Steps 1-2 of :meth:`track` under one global motion: ``C_t`` chained, the checks, exclusion, occlusion."""
        wide = motion is not None and not motion.reliable and getattr(self.flow, "supports_wide_search", False)
        from_query_t = (IDENTITY if motion is None else motion.matrix) @ self.state.from_query[t - 1]
        guess = self._guess(motion)
        second = self._second_guess(guess, from_query_t, t)
        preds, epe = self._back_check(candidates, features_t, guess, from_query_t, wide, t, second)
        mask_matrix = None if mask_b is None else _sample_mask(mask_b, preds)
        excluded = excluded_candidates(epe, mask_matrix)
        gate_px = self._restore_gate_px()
        if gate_px > 0 and guess is not None:
            far = implausible_restores(preds, guess, ~self.state.visible, gate_px=gate_px)
            if self.config.restore_agree_px > 0:
                passing = ~excluded & (epe <= self.config.tau_px)
                far &= ~agreeing_candidates(preds, passing, agree_px=self.config.restore_agree_px)
            excluded |= far
        score = self.scorer.score(self.memory, candidates, epe)
        occluded = occlusion_rule(epe, excluded, self.config.tau_px)
        return _Match(from_query_t, preds, epe, mask_matrix, excluded, score, occluded)

    def _collapsed(self, match: "_Match", motion: GlobalMotion | None) -> bool:
        """Whether the pass lost too many points (:meth:`_lost_too_many`) under a reliable global motion
        (and the backend can search wide)."""
        if self.config.collapse_share <= 0 or motion is None or not motion.reliable or not getattr(
                self.flow, "supports_wide_search", False):
            return False
        return self._lost_too_many(match)

    def _lost_too_many(self, match: "_Match") -> bool:
        """More than ``collapse_share`` of the points visible at ``t-1`` lost every candidate in ``match``
        (a point the mask covers is not lost)."""
        before = self.state.visible
        lost = match.occluded & before
        if match.mask_matrix is not None:
            lost &= ~match.mask_matrix.any(axis=0)  # the instrument hides it: no sign of a wrong motion
        return bool(lost.sum() > self.config.collapse_share * before.sum())

    def _estimate_motion(self, prepared: PreparedFrame, *, fitted_here: bool = False) -> GlobalMotion | None:
        """The global motion ``t-1 -> t`` (None when ``motion.model`` is ``none``); keeps frame t's image.

        The estimate made ahead is used when it was measured from the image of
        frame ``t-1`` as this tracker saw it (the same object), else it is made now.
        Where points are hidden, the fit is made again without the corners next
        to them (:func:`~amfst_cv.tracking.motion.tissue_corners`), unless
        ``fitted_here``: the step prepared its frame and fitted it that way already (:meth:`_prepare`).
        """
        if self.state.motion_image is None:
            return None
        motion = prepared.motion
        if motion is None or prepared.previous_image is not self.state.motion_image:
            t0 = time.perf_counter()
            motion = estimate_global_motion(self.state.motion_image, prepared.motion_image, self.config.motion)
            self.calls.add_seconds(time.perf_counter() - t0)
            fitted_here = False
        self.state.motion_image = prepared.motion_image
        if not fitted_here:
            keep = self._tissue_keep(motion.tracks)
            if keep is not None:
                motion = fit_global_motion(motion.tracks, self.config.motion, keep=keep)
        return motion

    def _tissue_keep(self, tracks: CornerTracks | None) -> np.ndarray | None:
        """The corners (M,) bool the fit keeps when some next to hidden points are left out, else None."""
        radius = self.config.motion.hidden_corner_px
        if tracks is None or radius <= 0 or self.state.visible.all():
            return None
        keep = tissue_corners(tracks.src_xy, self.state.positions, self.state.visible, radius_px=radius)
        return None if keep.all() else keep

    def _guess(self, motion: GlobalMotion | None) -> np.ndarray | None:
        """Where this frame's forward tracks start: the guesses moved by a reliable global motion."""
        if self.config.initial_guess == "none":
            return None
        if motion is None or not motion.reliable:
            return self.state.guess
        return predict_points(motion, self.state.guess, shape_hw=self.state.shape_hw,
                              local_sigma_px=self.config.motion.local_sigma_px)

    def _second_guess(self, guess: np.ndarray | None, from_query_t: np.ndarray, t: int) -> np.ndarray | None:
        """Where the visible neighbourhood puts each point at ``t``, NaN where it agrees with ``guess``.

        ``C_t q_p`` plus the Gaussian-weighted departure of the visible points from
        ``C_{t-1}`` at ``t-1`` around ``q_p``: an estimate that does not come from the
        point's own past, so a point that was matched wrongly and tracked
        consistently wrong since can be found again from the older candidates.
        """
        if self.config.second_guess_px <= 0 or guess is None:
            return None
        state = self.state
        visible = state.visible
        if visible.sum() < MIN_MOVERS:
            return None
        second, support = anchored_estimate(state.query, state.positions, visible, np.arange(len(visible)),
                                            measured_map=state.from_query[t - 1], target_map=from_query_t,
                                            shape_hw=state.shape_hw, sigma_px=self.config.guess_sigma_px)
        differs = (support >= self.config.guess_min_support) & (
            np.linalg.norm(second - guess, axis=1) > self.config.second_guess_px)
        second[~differs] = np.nan
        return second

    def _measured_map(self, chained: np.ndarray, positions: np.ndarray, visible: np.ndarray) -> np.ndarray:
        """``C_t`` fitted to the visible points (``measured_map``), else the chained ``G_t C_{t-1}``."""
        if not self.config.measured_map:
            return chained
        measured = fit_query_map(self.state.query, positions, visible, self.config.motion, chained=chained,
                                 shape_hw=self.state.shape_hw)
        return chained if measured is None else measured

    def _remember(self, t: int, features: Any, positions: np.ndarray, visible: np.ndarray, sigma: np.ndarray,
                  reliable: Sequence[int], from_query_t: np.ndarray) -> None:
        """Commit frame ``t`` to the state and the memory; drop the frames no candidate can reach."""
        self.state.guess = self.guess_policy.next_guess(self.state, positions, visible, from_query_t)
        if self.config.hidden_follows_guess:
            # a hidden point's best estimate is where its visible neighbourhood carries it, not where it was lost
            hidden = ~visible
            positions[hidden] = self.state.guess[hidden]
        self.state.restored_frame[visible & ~self.state.visible] = t
        self.state.positions = positions
        self.state.visible = visible
        self.state.last_visible_frame[visible] = t
        self.memory.add(FrameRecord(t, features, positions, visible, sigma))
        self.memory.keep(self._keep_frames(t, reliable))
        self.state.from_query[t] = from_query_t
        self.state.from_query = {f: self.state.from_query[f] for f in self.memory.frames}
        self._t = t

    # -- forward-backward ------------------------------------------------------
    def _back_check(self, candidates: list[int], features_t: Any, guess: np.ndarray | None,
                    from_query_t: np.ndarray, wide: bool, t: int, second: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
        """``(y, E)`` of every candidate: predictions (F, N, 2) float32 px and errors (F, N) float32 px.

        Each candidate gets a :class:`~amfst_cv.tracking.back_check.CandidatePlan`: its warp, the
        wide retry (``t-1``) or the wide recovery of hidden points and the neighbourhood's second
        hypothesis (older frames); :class:`~amfst_cv.tracking.back_check.ForwardBackward` runs them, and
        looks at the points no candidate passes once more (``fine_passes = "lost"``).
        """
        retry = self._wide_retry(wide)
        recover = self._wide_recovery(wide)
        plans = {f: CandidatePlan(warp=self._candidate_warp(f, from_query_t), wide=wide, retry=retry and f == t - 1,
                                  recover=recover and f != t - 1, second=None if f == t - 1 else second)
                 for f in candidates}
        hidden_before = ~self.state.visible

        def check(f: int):
            source = self.back_check.source(self.memory[f], guess, plans[f], shape_hw=self.state.shape_hw)
            return (source, *self.back_check.check(source, features_t, plans[f], hidden_before=hidden_before))

        results = self.calls.map(check, candidates)
        preds, epe = np.stack([r[1] for r in results]), np.stack([r[2] for r in results])
        if not wide:
            self.back_check.look_again([r[0] for r in results], features_t, preds, epe)
        return preds, epe

    def _candidate_warp(self, f: int, from_query_t: np.ndarray) -> np.ndarray | None:
        """The ``f -> t`` homography when candidate ``f`` is to be warped before matching, else None."""
        if not self.config.anchor_warp or not getattr(self.flow, "supports_warp", False):
            return None
        f_to_t = from_query_t @ np.linalg.inv(self.state.from_query[f])
        if warp_distortion(f_to_t, self.state.shape_hw) < self.config.warp_min_distortion:
            return None
        return f_to_t

    def _wide_retry(self, wide: bool) -> bool:
        """Whether points failing the narrow ``t-1`` search get one wide retry this frame."""
        return self.config.wide_retry and not wide and getattr(self.flow, "supports_wide_search", False)

    def _wide_recovery(self, wide: bool) -> bool:
        """Whether hidden points failing the narrow search from an older candidate get one wide retry."""
        return self.config.wide_recovery and not wide and getattr(self.flow, "supports_wide_search", False)

    def _restore_gate_px(self) -> float:
        """How far from its guess a hidden point may be restored this frame (0 = anywhere).

        Only where the guess moves with the scene: a guess held at the last
        visible position (``LatestGuess``), or one that fewer than ``MIN_MOVERS``
        visible points could carry, says nothing about where the point is now.
        """
        return self.config.restore_gate_px if self._neighbourhood_carries(self.state.visible) else 0.0

    def _neighbourhood_carries(self, visible: np.ndarray) -> bool:
        """Whether the guess policy moves hidden points with the scene and ``visible`` (N,) has enough points
        (``MIN_MOVERS``) to carry them: the condition of both gates."""
        return bool(getattr(self.guess_policy, "moves_hidden", False) and visible.sum() >= MIN_MOVERS)

    def _drifting(self, visible: np.ndarray, chosen_xy: np.ndarray, from_query_t: np.ndarray) -> np.ndarray:
        """Visible points farther than ``drift_gate_px`` from where their visible neighbourhood puts them.

        ``|| x_p - (C_t q_p + field(q_p)) ||`` with the field of the points visible
        at ``t`` (:func:`~amfst_cv.tracking.motion.anchored_estimate`); the point's own
        departure is part of the field, with the weight of one neighbour, so an
        isolated point is never flagged. Points restored in the last ``fresh_frames``
        frames, or now, are held to ``fresh_drift_gate_px`` instead where it is
        tighter. Returns (N,) bool.
        """
        gate_px, fresh_px = self.config.drift_gate_px, self.config.fresh_drift_gate_px  # 0 = off
        flagged = np.zeros(len(visible), bool)
        if (gate_px <= 0 and fresh_px <= 0) or not self.require_visible or not self._neighbourhood_carries(visible):
            return flagged
        idx = np.flatnonzero(visible)
        estimate, support = anchored_estimate(self.state.query, chosen_xy, visible, idx, measured_map=from_query_t,
                                              shape_hw=self.state.shape_hw, sigma_px=self.config.guess_sigma_px)
        limit_px = np.full(len(idx), gate_px if gate_px > 0 else np.inf)
        if fresh_px > 0:
            restored = self.state.restored_frame[idx]
            fresh = ~self.state.visible[idx] | ((restored >= 0) & (self._t + 1 - restored <= self.config.fresh_frames))
            limit_px[fresh] = np.minimum(limit_px[fresh], fresh_px)
        far = np.linalg.norm(chosen_xy[idx] - estimate, axis=1) > limit_px
        flagged[idx[far & (support >= self.config.guess_min_support)]] = True
        return flagged

    # -- per-kind hooks ----------------------------------------------------------
    @classmethod
    def default_parts(cls, config: TrackerConfig) -> dict[str, object]:
        """The parts ``config`` describes (``{"scorer", "coherence", "guess"}``); the chain takes the baseline's."""
        return parts_from_config(config)

    def frames_held_bound(self) -> int:
        """Frames of features the memory holds at most during a step (A-MFST-k: ``R``, ``t-1``, ``t``).

        An estimate for A-MFST with pins: a pinned frame stays while its point is hidden.
        """
        return self.k + 1

    def _uses_fb(self) -> bool:
        return True

    def _fine_passes(self, config: TrackerConfig, flow: FlowBackend) -> str:
        """``config.fine_passes`` where a backward check finds the points that need another search (not the
        plain chain's) and the backend can search fine, else ``"none"``."""
        if not self._uses_fb() or not getattr(flow, "supports_fine_search", False):
            return "none"
        return config.fine_passes

    def _start(self) -> None:
        pass

    def _candidate_frames(self, t: int) -> list[int]:
        raise NotImplementedError

    def _choose(self, t, candidates, score, excluded, occluded) -> tuple[np.ndarray, Sequence[int]]:
        raise NotImplementedError

    def _keep_frames(self, t: int, reliable: Sequence[int]) -> set[int]:
        raise NotImplementedError

    # -- resources ---------------------------------------------------------------
    def close(self) -> None:
        """Release the worker threads (if ``workers > 1``)."""
        self.calls.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclasses.dataclass(frozen=True)
class _Match:
    """One matching pass of a frame (:meth:`Tracker._match`): ``C_t`` (3, 3), ``y`` (F, N, 2) px,
    ``E`` (F, N) px, the mask samples (F, N) or None, exclusion (F, N), scores (F, N), occlusion (N,)."""

    from_query_t: np.ndarray
    preds: np.ndarray
    epe: np.ndarray
    mask_matrix: np.ndarray | None
    excluded: np.ndarray
    score: np.ndarray
    occluded: np.ndarray


def _unreliable_like(motion: GlobalMotion) -> GlobalMotion:
    """``motion`` marked unreliable: the identity, so the pass searches wide from unmoved guesses."""
    return dataclasses.replace(motion, matrix=IDENTITY.copy(), reliable=False)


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


class ChainTracker(Tracker):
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

    def _wide_recovery(self, wide: bool) -> bool:
        return False

    def _restore_gate_px(self) -> float:
        return 0.0

    def _candidate_warp(self, f, from_query_t):
        return None

    def _measured_map(self, chained, positions, visible):
        return chained  # nothing of the chain starts from C_t

    def _collapsed(self, match, motion):
        return False

    def _candidate_frames(self, t: int) -> list[int]:
        return [t - 1]

    def _choose(self, t, candidates, score, excluded, occluded):
        return np.zeros(score.shape[1], np.int64), (t - 1,)

    def _keep_frames(self, t, reliable):
        return {t}


class MFSTTracker(Tracker):
    """Multi-Flow Sparse Tracker with fixed log-spaced candidates (``mfst``, k = 2..7)."""

    kind = "mfst"

    def _candidate_frames(self, t: int) -> list[int]:
        # Oldest first, so that per-point ties favour the query frame.
        return sorted(mfst_candidate_frames(t, self.k))

    def _choose(self, t, candidates, score, excluded, occluded):
        rows, _ = best_candidate(score, excluded)
        return rows, tuple(candidates)

    def _keep_frames(self, t, reliable):
        reach = mfst_reach_frames(self.k)
        return {0} | set(range(max(1, t - reach + 1), t + 1))

    def frames_held_bound(self) -> int:
        return 2 + mfst_reach_frames(self.k)  # frame 0, the reach back from t-1, and t while it is added


class AMFSTTracker(Tracker):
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
        """Rows the frame set must keep: frame 0 (``anchor``), then the pins (``pins``, ordered by ``pin_spacing``,
        at most ``max_pins`` of them)."""
        required: list[int] = []
        if self.config.anchor and 0 in candidates:
            required.append(candidates.index(0))
        if self.config.pins and occluded.any():
            spacing = self.config.pin_spacing
            covering: list[int] = []
            if spacing in ("cover", "cover+log"):
                others = [f for f in candidates if f != 0 or not self.config.anchor]
                covering = cover_pins(others, self.memory.stack(others, "visible"), occluded) if others else []
            if spacing == "cover":
                pinned = covering
            else:  # the frames of the hidden points' last visible positions, newest first
                pinned = [int(f) for f in np.unique(self.state.last_visible_frame[occluded])[::-1]
                          if int(f) in candidates]
                if spacing in ("log", "cover+log"):
                    pinned = log_spaced_pins(pinned, self._t + 1)
                if spacing == "cover+log":  # the best-covering frame first
                    best = covering[:1]
                    pinned = best + [f for f in pinned if f not in best]
            rows = [candidates.index(f) for f in pinned]  # in order of preference
            limit = n_frames if self.config.max_pins is None else min(n_frames, len(required) + self.config.max_pins)
            for row in rows:
                if len(required) >= limit:
                    break  # the least preferred pins are released
                if row not in required:
                    required.append(row)
        return required

    def _choose(self, t, candidates, score, excluded, occluded):
        n_frames = self.k - 1
        objective = amfst_objective_matrix(score, excluded, occluded, self.config.penalty_px)
        required = self._required_rows(candidates, occluded, n_frames)
        chosen_rows = amfst_choose_frames(objective, n_frames, required_rows=required)
        # "all": every computed candidate answers (C* only decides which frames stay); "chosen": the paper's rule
        rows, _ = best_candidate(score, excluded, None if self.config.assign_from == "all" else chosen_rows)
        self._reliable = [candidates[r] for r in chosen_rows]
        return rows, tuple(self._reliable)

    def _keep_frames(self, t, reliable):
        return set(reliable) | {t}


#: Tracker class per kind (:data:`~amfst_cv.tracking.config.TRACKER_KINDS`).
TRACKER_CLASSES: dict[str, type[Tracker]] = {"chain": ChainTracker, "mfst": MFSTTracker, "amfst": AMFSTTracker}
