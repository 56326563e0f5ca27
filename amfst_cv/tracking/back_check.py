"""One candidate frame's forward-backward check (SPEC 4.2), with the searches that find points again.

For candidate ``f`` with stored positions ``x_f`` the points are tracked forward to
frame ``t`` and back::

    y = flow(f -> t)(x_f),   z = flow(t -> f)(y),   E[f, p] = ||z(p) - x_f(p)||

``E = inf`` where a track is invalid or the point was hidden in ``f``. Around that
plain pass, a :class:`CandidatePlan` may ask for

* a warp: the candidate's features are warped by the estimated ``f -> t`` map first
  (zoom, roll), and the backward result is mapped back, so ``E`` is measured in ``f``;
* a second hypothesis: where the visible neighbourhood puts a point elsewhere than its
  own guess, it is tracked from there too (in the same calls), kept where ``E`` is lower;
* a wide retry (``t-1``) or a wide recovery of hidden points (older candidates): the
  points that failed get one search over the backend's full pyramid, kept where ``E``
  is lower.

``fine_passes`` makes a guided pass cheaper by searching at the backend's finest levels
first (``supports_fine_search``; LK: ``LKConfig.fine_levels``, full resolution alone, about
half the narrow search's cost), the narrow levels only where that fails (``E > tau_px``):

* ``"backward"``: the forward track is the narrow one and its check goes fine first;
  the points whose check fails are checked again narrowly. Every answer is the
  narrow pass's, and so is every ``E`` above ``tau_px``; an ``E`` within it is the
  fine check's, which can change which candidate a point takes;
* ``"both"``: both tracks go fine first and the failing points get the whole narrow
  pass. Its answers differ: a fine search settles in the nearest minimum, which
  the coarse level's wider view can pass over.

``fine_passes = "lost"`` spends a fine search the other way round: every candidate's
narrow pass as usual, then the points that no candidate passes (about to be hidden) are
tracked from every candidate once more at the finest levels, kept where ``E`` is lower
(:meth:`ForwardBackward.look_again`). A point some candidate passes keeps its answers
in that frame, and only lost points pay.

The tracker builds the plans (:mod:`~amfst_cv.tracking.trackers`); this module only
runs them, through :class:`~amfst_cv.tracking.timed_flow.TimedFlow`.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from .._validate import points_inside
from .memory import FrameRecord
from .motion import apply_motion
from .selection import endpoint_error
from .timed_flow import TimedFlow

__all__ = ["CandidatePlan", "CandidateSource", "ForwardBackward", "FINE_PASSES"]

#: Values of ``fine_passes`` (:class:`ForwardBackward`, ``TrackerConfig.fine_passes``).
FINE_PASSES = ("none", "backward", "both", "lost")


@dataclasses.dataclass(frozen=True)
class CandidatePlan:
    """How one candidate frame is checked at this frame.

    Attributes
    ----------
    warp : numpy.ndarray, shape (3, 3), or None
        The ``f -> t`` homography to warp the candidate's features by.
    wide : bool
        The whole frame gets the wide search (no reliable global motion).
    retry : bool
        Points failing the narrow search get one wide, unwarped retry (the ``t-1`` candidate).
    recover : bool
        Points hidden at ``t-1`` that fail get one wide search, warped like the narrow one.
    second : numpy.ndarray, shape (N, 2), float32, pixels, or None
        The neighbourhood's hypothesis per point, NaN where it agrees with the point's own guess.
    """

    warp: np.ndarray | None = None
    wide: bool = False
    retry: bool = False
    recover: bool = False
    second: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class CandidateSource:
    """One candidate's points where its searches start (:meth:`ForwardBackward.source`).

    Attributes
    ----------
    record : FrameRecord
        The candidate frame.
    rows : numpy.ndarray, shape (M,), intp
        The points tracked from it (all, or those visible in it).
    x_xy : numpy.ndarray, shape (M, 2), float32, pixels
        Their positions in the candidate.
    guess_xy : numpy.ndarray, shape (M, 2), float32, pixels, or None
        Where their forward tracks start in the current frame.
    features : object
        The candidate's features, warped by ``plan.warp`` if any.
    src_xy : numpy.ndarray, shape (M, 2), float32, pixels
        ``x_xy`` in ``features`` (mapped by the warp).
    src_ok : numpy.ndarray, shape (M,), bool, or None
        Where the warped points landed inside the image (None: no warp).
    inverse : numpy.ndarray, shape (3, 3), or None
        The warp's inverse, mapping backward results into the candidate.
    """

    record: FrameRecord
    rows: np.ndarray
    x_xy: np.ndarray
    guess_xy: np.ndarray | None
    features: Any
    src_xy: np.ndarray
    src_ok: np.ndarray | None
    inverse: np.ndarray | None


class ForwardBackward:
    """Forward-backward checks of candidate frames against the current frame.

    Parameters
    ----------
    calls : TimedFlow
        The flow calls (timed, maybe on worker threads).
    tau_px : float, keyword-only
        A point "fails" a search when its ``E`` is not ``<= tau_px``.
    backward : bool, keyword-only
        Track back at all (False: ``E = 0`` for every valid forward track, the plain chain).
    require_visible : bool, keyword-only
        Only points visible in the candidate are tracked from it (SPEC 4.2).
    fine_passes : {"none", "backward", "both", "lost"}, keyword-only
        Which searches of a guided narrow pass go fine first, or ``"lost"``:
        the fine look again of :meth:`look_again` (the module docstring); the
        backend must have ``supports_fine_search``.
    """

    def __init__(self, calls: TimedFlow, *, tau_px: float, backward: bool, require_visible: bool,
                 fine_passes: str = "none") -> None:
        if fine_passes not in FINE_PASSES:
            raise ValueError(f"fine_passes must be one of {FINE_PASSES}, got {fine_passes!r}")
        self.calls = calls
        self.tau_px = tau_px
        self.backward = backward
        self.require_visible = require_visible
        self.fine_passes = fine_passes

    def source(self, record: FrameRecord, guess: np.ndarray | None, plan: CandidatePlan, *,
               shape_hw: tuple[int, int]) -> CandidateSource:
        """The points to track from candidate ``record``, warped as ``plan`` says (the warp may run in a worker
        thread).

        Parameters
        ----------
        record : FrameRecord
            The candidate frame: its features, positions ``(N, 2)`` and visibility ``(N,)``.
        guess : numpy.ndarray, shape (N, 2), float32, pixels, or None
            Where each forward track starts (None: at the source position).
        plan : CandidatePlan
        shape_hw : (int, int)
            Frame size, pixels.
        """
        n = record.positions_xy.shape[0]
        rows = np.flatnonzero(record.visible) if self.require_visible else np.arange(n)
        x = record.positions_xy[rows]
        g = None if guess is None else guess[rows]
        if plan.warp is None or rows.size == 0:
            return CandidateSource(record, rows, x, g, record.features, x, None, None)
        features = self.calls.warp_features(record.features, plan.warp)
        x_src = apply_motion(plan.warp, x)
        src_ok = points_inside(x_src, shape_hw)
        x_src = np.where(src_ok[:, None], x_src, x).astype(np.float32)
        return CandidateSource(record, rows, x, g, features, x_src, src_ok, np.linalg.inv(plan.warp))

    def check(self, source: CandidateSource, features_t: Any, plan: CandidatePlan, *,
              hidden_before: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predictions ``y_f`` (N, 2) float32 px (NaN where not tracked) and errors ``E[f]`` (N,) float32 px.

        Parameters
        ----------
        source : CandidateSource
            The candidate's points (:meth:`source`).
        features_t : object
            The current frame's features.
        plan : CandidatePlan
        hidden_before : numpy.ndarray, shape (N,), bool
            Points hidden at ``t-1`` (the ones a wide recovery looks for).
        """
        record = source.record
        n = record.positions_xy.shape[0]
        preds = np.full((n, 2), np.nan, np.float32)
        epe = np.full(n, np.inf, np.float32)
        idx = source.rows
        if idx.size == 0:
            return preds, epe
        x, g, src_features = source.x_xy, source.guess_xy, source.features
        x_src, src_ok, inverse = source.src_xy, source.src_ok, source.inverse
        # the neighbourhood's hypothesis, where it disagrees with the point's own, rides in the same calls
        # (LK tracks each point alone, so one call on both sets gives the answers of two)
        again = np.zeros(0, np.intp)
        if plan.second is not None and g is not None:
            s_idx = plan.second[idx]
            again = np.flatnonzero(np.isfinite(s_idx[:, 0]))
        if again.size:
            y_all, e_all = self._pass(
                src_features, features_t, np.concatenate([x_src, x_src[again]]),
                np.concatenate([g, s_idx[again]]), plan.wide, x_ref=np.concatenate([x, x[again]]), inverse=inverse,
                src_ok=None if src_ok is None else np.concatenate([src_ok, src_ok[again]]))
            y, err = y_all[:len(x)], e_all[:len(x)]
            _keep_lower(y, err, again, y_all[len(x):], e_all[len(x):])
        else:
            y, err = self._pass(src_features, features_t, x_src, g, plan.wide, x_ref=x, inverse=inverse, src_ok=src_ok)
        if plan.retry:
            again = np.flatnonzero(~(err <= self.tau_px))
            if again.size:
                # the t-1 candidate once more with a wide search, unwarped
                _keep_lower(y, err, again, *self._pass(record.features, features_t, x[again],
                                                       None if g is None else g[again], True, x_ref=x[again]))
        elif plan.recover:
            # hidden points looked for again from this older frame with a wide search (warped as the narrow
            # one was): their guess may have drifted while they were hidden; the cost follows the hidden count
            again = np.flatnonzero(~(err <= self.tau_px) & hidden_before[idx])
            if again.size:
                _keep_lower(y, err, again, *self._pass(src_features, features_t, x_src[again],
                                                       None if g is None else g[again], True, x_ref=x[again],
                                                       inverse=inverse,
                                                       src_ok=None if src_ok is None else src_ok[again]))
        preds[idx] = y
        epe[idx] = err
        return preds, epe

    def look_again(self, sources: list[CandidateSource], features_t: Any, preds: np.ndarray,
                   epe: np.ndarray) -> None:
        """``fine_passes = "lost"``: the points no candidate passes, tracked from every candidate once more at the
        finest levels (a guided pass); ``preds`` (F, N, 2) and ``epe`` (F, N) are updated in place where ``E``
        is lower.

        A narrow search can run off to a wrong minimum where a search at full
        resolution alone, started from the same guess, settles on the match;
        asked only before a point is hidden, it changes no answer in this frame
        of a point that some candidate passes.
        """
        if self.fine_passes != "lost" or any(s.guess_xy is None for s in sources):
            return
        lost = ~(epe <= self.tau_px).any(axis=0)
        if not lost.any():
            return

        def fine(i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            src = sources[i]
            rows = np.flatnonzero(lost[src.rows])
            if rows.size == 0:
                return rows, np.zeros((0, 2), np.float32), np.zeros(0, np.float32)
            y, valid = self._forward(src.features, features_t, src.src_xy[rows], src.guess_xy[rows], False,
                                     None if src.src_ok is None else src.src_ok[rows], fine=True)
            return rows, y, self._errors(src.features, features_t, src.src_xy[rows], src.guess_xy[rows], y, valid,
                                         False, x_ref=src.x_xy[rows], inverse=src.inverse, fine=True)

        for i, (rows, y, err) in enumerate(self.calls.map(fine, range(len(sources)))):
            _keep_lower(preds[i], epe[i], sources[i].rows[rows], y, err)  # (views: in place)

    def _pass(self, src_features, features_t, x_src: np.ndarray, g: np.ndarray | None, wide: bool, *,
              x_ref: np.ndarray, inverse: np.ndarray | None = None, src_ok: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """One forward (``src -> t``) and backward pass; ``(y, E)`` with ``E = ||inverse(z) - x_ref||``.

        ``x_src`` are the points in the source features (``x_ref`` mapped by the
        warp, if any); ``src_ok`` marks those that landed inside the warped image.
        A guided narrow pass goes fine first as ``fine_passes`` says (the module docstring).
        """
        mode = "none" if wide or g is None or self.fine_passes == "lost" else self.fine_passes
        y, valid = self._forward(src_features, features_t, x_src, g, wide, src_ok, fine=mode == "both")
        err = self._errors(src_features, features_t, x_src, g, y, valid, wide, x_ref=x_ref, inverse=inverse,
                           fine=mode != "none")
        if mode == "none":
            return y, err
        again = ~(err <= self.tau_px)
        if mode == "backward":
            again = np.flatnonzero(again & valid)  # (an invalid forward track has E = inf whatever the check)
            if again.size:
                err[again] = self._errors(src_features, features_t, x_src[again], g[again], y[again],
                                          valid[again], False, x_ref=x_ref[again], inverse=inverse, fine=False)
            return y, err
        again = np.flatnonzero(again)
        if again.size:
            ok = None if src_ok is None else src_ok[again]
            y2, valid2 = self._forward(src_features, features_t, x_src[again], g[again], False, ok, fine=False)
            y[again] = y2
            err[again] = self._errors(src_features, features_t, x_src[again], g[again], y2, valid2, False,
                                      x_ref=x_ref[again], inverse=inverse, fine=False)
        return y, err

    def _forward(self, src_features, features_t, x_src: np.ndarray, g: np.ndarray | None, wide: bool,
                 src_ok: np.ndarray | None, *, fine: bool) -> tuple[np.ndarray, np.ndarray]:
        """The forward track ``src -> t``: ``(y, valid)``, invalid where the warped source left the image."""
        y, valid = self.calls.track(src_features, features_t, x_src, g, wide, fine=fine)
        return y, valid if src_ok is None else valid & src_ok

    def _errors(self, src_features, features_t, x_src: np.ndarray, g: np.ndarray | None, y: np.ndarray,
                valid_fwd: np.ndarray, wide: bool, *, x_ref: np.ndarray, inverse: np.ndarray | None,
                fine: bool) -> np.ndarray:
        """``E`` (N,) float32 px of the forward tracks ``y`` by a backward track (``inf`` where either is invalid)."""
        if not self.backward:
            return np.where(valid_fwd, 0.0, np.inf).astype(np.float32)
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
            z, valid_bwd = self.calls.track(features_t, src_features, y_ok, back_init, wide,
                                            fine=fine and back_init is not None)
            if inverse is not None:
                z = apply_motion(inverse, z)
            err[ok] = endpoint_error(x_ref[ok], z, valid_bwd)
        return err


def _keep_lower(y: np.ndarray, err: np.ndarray, rows: np.ndarray, y2: np.ndarray, e2: np.ndarray) -> None:
    """Replace ``y[rows]``, ``err[rows]`` in place by the second search's answers where its ``E`` is lower."""
    better = e2 < err[rows]
    y[rows[better]] = y2[better]
    err[rows[better]] = e2[better]
