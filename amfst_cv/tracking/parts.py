"""The parts a tracker is built from: scoring, the coherence filter and the guess policy.

A tracker (:mod:`~amfst_cv.tracking.trackers`) runs the same per-frame steps
for every variant; three of them are objects it is given at construction, so
that a user can swap one without subclassing (parameters at construction,
data at the call). Each part is a small class with one method; the defaults
come from :class:`~amfst_cv.tracking.TrackerConfig` (:func:`parts_from_config`),
and :class:`~amfst_cv.tracking.ChainTracker` picks the baseline's.

Scorer -- ``score(memory, candidates, epe_px) -> (F, N)``
    The selection score of each candidate ``f`` for each point: the plain
    forward-backward error ``E[f, p]`` (:class:`EndpointScore`, the paper's
    rule) or MFT's chained uncertainty ``sqrt(sigma_f^2 + E^2)`` with
    ``sigma_f`` the point's score when frame ``f`` was tracked
    (:class:`ChainedScore`; Neoral et al., WACV 2024).

Coherence filter -- ``apply(state, visible, chosen_xy) -> None``
    Hides, in place, visible points whose step ``x_{t-1} -> x_t`` departs from
    the scene's motion by more than ``coherence_px``: a point dragged by an
    instrument passes the forward-backward check (it is consistently wrong).
    The scene motion is a RANSAC affine ``A`` of the visible movers; the
    ``affine`` filter compares each step with ``A x``, the ``local`` one with
    ``A x`` plus the Gaussian-weighted residual of the neighbours
    (:mod:`~amfst_cv.tracking.propagation`). It stores ``A`` in
    ``state.step_affine``; the guess policy reuses it.

Guess policy -- ``next_guess(state, positions, visible, from_query_t) -> (N, 2)``
    Where next frame's forward tracks start. :class:`LatestGuess`: the latest
    (held) position. :class:`NeighbourGuess`: visible points at their position,
    hidden ones carried with their visible neighbours; ``anchored`` adds the
    fresh guess ``C_t q_p`` plus the visible points' local departure from the
    global map ``C_t`` (nothing accumulates while a point is hidden).
    :class:`KalmanGuess`: the constant-velocity prior's prediction for hidden
    points (SPEC 4.7).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, Sequence, runtime_checkable

import numpy as np

from .motion import IDENTITY, anchored_estimate
from .propagation import (MIN_MOVERS, departs_from_affine, departs_from_local_motion, fit_scene_affine,
                          propagate_hidden)
from .selection import chained_score

if TYPE_CHECKING:  # annotations only
    from .memory import FrameMemory
    from .config import TrackerConfig
    from .state import SequenceState

__all__ = ["Scorer", "EndpointScore", "ChainedScore", "CoherenceFilter", "NoCoherence", "AffineCoherence",
           "LocalCoherence", "GuessPolicy", "LatestGuess", "NeighbourGuess", "KalmanGuess", "parts_from_config",
           "check_part"]


# ------------------------------------------------------------------------------------------------ scoring

@runtime_checkable
class Scorer(Protocol):
    """Selection score of each candidate for each point."""

    def score(self, memory: FrameMemory, candidates: Sequence[int], epe_px: np.ndarray) -> np.ndarray:
        """``(F, N)`` float32 scores (lower is better) from ``epe_px`` ``(F, N)`` px of the ``candidates``."""
        ...


class EndpointScore:
    """The forward-backward error itself: ``s[f, p] = E[f, p]`` (the paper's rule)."""

    def score(self, memory, candidates, epe_px):
        return epe_px


class ChainedScore:
    """MFT's chained uncertainty ``s[f, p] = sqrt(sigma_f[p]^2 + E[f, p]^2)`` (sigma from the frame memory)."""

    def score(self, memory, candidates, epe_px):
        return chained_score(memory.stack(candidates, "sigma_px"), epe_px)


# ------------------------------------------------------------------------------------------------ coherence

@runtime_checkable
class CoherenceFilter(Protocol):
    """Hides visible points that move against the scene."""

    def apply(self, state: SequenceState, visible: np.ndarray, chosen_xy: np.ndarray) -> None:
        """Clear ``visible`` ``(N,)`` bool in place; ``chosen_xy`` ``(N, 2)`` float32 px are this frame's picks."""
        ...


class NoCoherence:
    """No filter (the chain baseline, or ``coherence_px = 0``)."""

    def apply(self, state, visible, chosen_xy) -> None:
        return None


class AffineCoherence:
    """Hide points whose step departs from the scene affine by more than ``coherence_px``.

    Parameters
    ----------
    coherence_px : float
        Largest allowed departure, pixels.
    ransac_px : float
        RANSAC inlier threshold of the affine fit, pixels.
    """

    def __init__(self, *, coherence_px: float, ransac_px: float) -> None:
        self.coherence_px = coherence_px
        self.ransac_px = ransac_px

    def _fit(self, state, visible, chosen_xy):
        movers = np.flatnonzero(visible & state.visible)
        prev_xy, curr_xy = state.positions[movers], chosen_xy[movers]
        state.step_affine, _ = fit_scene_affine(prev_xy, curr_xy, ransac_px=self.ransac_px)
        return movers, prev_xy, curr_xy

    def apply(self, state, visible, chosen_xy) -> None:
        movers, prev_xy, curr_xy = self._fit(state, visible, chosen_xy)
        visible[movers[departs_from_affine(prev_xy, curr_xy, state.step_affine,
                                           coherence_px=self.coherence_px)]] = False


class LocalCoherence(AffineCoherence):
    """Like :class:`AffineCoherence`, against the affine plus the neighbours' residual motion.

    Parameters
    ----------
    coherence_px, ransac_px : float
        As :class:`AffineCoherence`.
    sigma_px : float
        Gaussian radius of the neighbourhood, pixels.
    relative : float
        Departure allowed as a share of the local motion, on top of ``coherence_px``.
    """

    def __init__(self, *, coherence_px: float, ransac_px: float, sigma_px: float, relative: float) -> None:
        super().__init__(coherence_px=coherence_px, ransac_px=ransac_px)
        self.sigma_px = sigma_px
        self.relative = relative

    def apply(self, state, visible, chosen_xy) -> None:
        movers, prev_xy, curr_xy = self._fit(state, visible, chosen_xy)
        bad = departs_from_local_motion(prev_xy, curr_xy, state.step_affine, shape_hw=state.shape_hw,
                                        coherence_px=self.coherence_px, sigma_px=self.sigma_px,
                                        relative=self.relative)
        visible[movers[bad]] = False


# ------------------------------------------------------------------------------------------------ guesses

@runtime_checkable
class GuessPolicy(Protocol):
    """Initial guesses of the next frame's forward tracks.

    A policy may set the class attribute ``moves_hidden = True`` when its guess
    of a hidden point estimates where the point is now (carried by the tissue
    or a motion model), not where it was last seen; only then does the
    tracker's ``restore_gate_px`` measure a restore against it.
    """

    def next_guess(self, state: SequenceState, positions: np.ndarray, visible: np.ndarray,
                   from_query_t: np.ndarray | None) -> np.ndarray:
        """``(N, 2)`` float32 px from this frame's ``positions`` ``(N, 2)``, ``visible`` ``(N,)`` and ``C_t`` (3, 3)."""
        ...


class LatestGuess:
    """The latest (held while hidden) position of every point."""

    moves_hidden = False

    def next_guess(self, state, positions, visible, from_query_t):
        return positions


class NeighbourGuess:
    """Hidden points carried with their visible neighbours; ``anchored`` re-derives them from ``C_t q_p``.

    Parameters
    ----------
    anchored : bool
        Start from ``C_t q_p`` plus the visible points' local departure from ``C_t``
        (where at least ``min_support`` of Gaussian weight is near), else carry.
    sigma_px : float
        Gaussian radius of the neighbourhood, pixels.
    ransac_px : float
        RANSAC threshold of the scene affine when the coherence filter did not fit one, pixels.
    min_support : float
        Total Gaussian weight of visible neighbours an anchored guess needs.
    """

    moves_hidden = True

    def __init__(self, *, anchored: bool, sigma_px: float, ransac_px: float, min_support: float) -> None:
        self.anchored = anchored
        self.sigma_px = sigma_px
        self.ransac_px = ransac_px
        self.min_support = min_support

    def next_guess(self, state, positions, visible, from_query_t):
        guess = np.where(visible[:, None], positions, state.guess).astype(np.float32)
        hidden = ~visible
        if hidden.any() and self.anchored and visible.sum() >= MIN_MOVERS:
            # C_t q_p plus the local departure of the visible points from that map, around q_p in the
            # query frame: a fresh guess each frame, so nothing accumulates while the point is hidden
            hid = np.flatnonzero(hidden)
            estimate, support = anchored_estimate(
                state.query, positions, visible, hid, measured_map=IDENTITY if from_query_t is None else from_query_t,
                shape_hw=state.shape_hw, sigma_px=self.sigma_px)
            ok = support >= self.min_support
            guess[hid[ok]] = estimate[ok]
            hidden = hidden.copy()
            hidden[hid[ok]] = False  # the rest (no visible point near) are carried frame by frame
        if hidden.any():
            movers = state.visible & visible
            guess[hidden] = propagate_hidden(state.positions[movers], positions[movers],
                                             np.ones(int(movers.sum()), bool), state.guess[hidden],
                                             sigma_px=self.sigma_px, shape_hw=state.shape_hw,
                                             ransac_px=self.ransac_px, affine=state.step_affine)
        return guess


class KalmanGuess:
    """The constant-velocity prior (``state.prior``, SPEC 4.7): observed points where seen, predicted where hidden."""

    #: The tracker makes the sequence's prior only with ``TrackerConfig.prior = "kalman"``.
    needs_prior = True
    moves_hidden = True

    def next_guess(self, state, positions, visible, from_query_t):
        assert state.prior is not None, "the tracker checks needs_prior against TrackerConfig.prior"
        state.prior.predict()
        state.prior.update(positions, visible)
        guess = positions.copy()
        hidden = ~visible
        if hidden.any():
            guess[hidden] = state.prior.next_positions_xy()[hidden]
        return guess


# ------------------------------------------------------------------------------------------------ defaults

def parts_from_config(config: TrackerConfig, *, baseline: bool = False) -> dict[str, object]:
    """The parts ``TrackerConfig`` describes: ``{"scorer", "coherence", "guess"}``.

    Parameters
    ----------
    config : TrackerConfig
    baseline : bool, keyword-only
        The chain baseline's parts: plain EPE, no coherence filter, latest positions as
        guesses (the prior still applies when ``prior = "kalman"``).
    """
    if config.prior == "kalman":
        guess: object = KalmanGuess()
    elif baseline or config.initial_guess not in ("neighbours", "anchored"):
        guess = LatestGuess()
    else:
        guess = NeighbourGuess(anchored=config.initial_guess == "anchored", sigma_px=config.guess_sigma_px,
                               ransac_px=config.guess_ransac_px, min_support=config.guess_min_support)
    if baseline or config.coherence_px <= 0:
        coherence: object = NoCoherence()
    elif config.coherence_model == "local":
        coherence = LocalCoherence(coherence_px=config.coherence_px, ransac_px=config.guess_ransac_px,
                                   sigma_px=config.coherence_sigma_px, relative=config.coherence_relative)
    else:
        coherence = AffineCoherence(coherence_px=config.coherence_px, ransac_px=config.guess_ransac_px)
    scorer = ChainedScore() if config.score == "chained" and not baseline else EndpointScore()
    return {"scorer": scorer, "coherence": coherence, "guess": guess}


def check_part(part: object, protocol: type, name: str) -> object:
    """``part`` if it implements ``protocol``; TypeError naming the argument otherwise."""
    if not isinstance(part, protocol):
        method = next(m for m in ("score", "apply", "next_guess") if hasattr(protocol, m))
        raise TypeError(f"{name} must implement {method}() ({protocol.__name__}), got {type(part).__name__}")
    return part
