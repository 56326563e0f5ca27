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

__all__ = ["CandidatePlan", "ForwardBackward", "FINE_PASSES"]

#: Values of ``fine_passes`` (:class:`ForwardBackward`, ``TrackerConfig.fine_passes``).
FINE_PASSES = ("none", "backward", "both")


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
    fine_passes : {"none", "backward", "both"}, keyword-only
        Which searches of a guided narrow pass go fine first (the module
        docstring); the backend must have ``supports_fine_search``.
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

    def check(self, record: FrameRecord, features_t: Any, guess: np.ndarray | None, plan: CandidatePlan, *,
              hidden_before: np.ndarray, shape_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Predictions ``y_f`` (N, 2) float32 px (NaN where not tracked) and errors ``E[f]`` (N,) float32 px.

        Parameters
        ----------
        record : FrameRecord
            The candidate frame: its features, positions ``(N, 2)`` and visibility ``(N,)``.
        features_t : object
            The current frame's features.
        guess : numpy.ndarray, shape (N, 2), float32, pixels, or None
            Where each forward track starts (None: at the source position).
        plan : CandidatePlan
        hidden_before : numpy.ndarray, shape (N,), bool
            Points hidden at ``t-1`` (the ones a wide recovery looks for).
        shape_hw : (int, int)
            Frame size, pixels.
        """
        n = record.positions_xy.shape[0]
        preds = np.full((n, 2), np.nan, np.float32)
        epe = np.full(n, np.inf, np.float32)
        idx = np.flatnonzero(record.visible) if self.require_visible else np.arange(n)
        if idx.size == 0:
            return preds, epe
        x = record.positions_xy[idx]
        g = None if guess is None else guess[idx]
        src_features, x_src, src_ok = record.features, x, None
        if plan.warp is not None:
            src_features = self.calls.warp_features(record.features, plan.warp)  # may run in a worker thread
            x_src = apply_motion(plan.warp, x)
            src_ok = points_inside(x_src, shape_hw)
            x_src = np.where(src_ok[:, None], x_src, x).astype(np.float32)
        inverse = None if plan.warp is None else np.linalg.inv(plan.warp)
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

    def _pass(self, src_features, features_t, x_src: np.ndarray, g: np.ndarray | None, wide: bool, *,
              x_ref: np.ndarray, inverse: np.ndarray | None = None, src_ok: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """One forward (``src -> t``) and backward pass; ``(y, E)`` with ``E = ||inverse(z) - x_ref||``.

        ``x_src`` are the points in the source features (``x_ref`` mapped by the
        warp, if any); ``src_ok`` marks those that landed inside the warped image.
        A guided narrow pass goes fine first as ``fine_passes`` says (the module docstring).
        """
        mode = "none" if wide or g is None else self.fine_passes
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
