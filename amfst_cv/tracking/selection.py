"""The pure maths of multi-flow tracking: forward-backward error, MFST candidates,
A-MFST frame-set choice and per-point assignment.

Nothing here holds state or calls a flow backend; every function takes arrays
and returns arrays, so each rule can be tested alone and shown in a lesson.

Forward-backward endpoint error (SPEC 4.2)
------------------------------------------
For a candidate frame ``f`` with stored positions ``x_f(p)``, track forward
``y = flow(f -> t)(x_f)`` and back ``z = flow(t -> f)(y)``; then

.. math:: E[f, p] = \\lVert z(p) - x_f(p) \\rVert_2 .

A correct track returns to where it started; a track that jumped onto an
instrument (or lost its texture) does not come back. ``E = +inf`` marks an
invalid track (backend failure, ``y`` outside the image) or a point that was
not visible in ``f`` (its stored position there is a guess).

MFST-k (SPEC 4.4)
-----------------
Candidates are the first ``k`` distinct existing frames of
``[0, t-1, t-2, t-4, t-8, t-16, t-32, ...]``. A candidate is *excluded* for
point ``p`` when ``E[f, p] = inf`` or its prediction ``y_f(p)`` lies inside the
instrument mask of frame ``t``. The point is occluded when no candidate is
left or ``min_f E[f, p] > tau``; otherwise it takes ``y_{f*}(p)`` with
``f* = argmin_f E[f, p]``.

A-MFST-k (SPEC 4.5; Chen et al.)
--------------------------------
A set ``R`` of at most ``n_f = k - 1`` reliable past frames is kept;
candidates are ``F = R + [t-1]``. With ``E'`` equal to ``E`` except that the
columns of occluded points are zero (they do not vote) and excluded entries
of visible points are a large finite penalty, the next reliable set is

.. math:: C^* = \\arg\\min_{C \\subseteq F,\\ |C| = n_f} \\sum_p \\min_{f \\in C} E'[f, p],

and each visible point takes ``f*(p) = argmin_{f in C*} E[f, p]``.
The search is exact: all ``binom(|F|, n_f)`` subsets are scored (``|F|`` of
them in the usual case ``|F| = n_f + 1``).

Deterministic ties
------------------
* Per point, among equal scores the candidate listed first wins (``numpy.argmin``
  returns the first minimum). Trackers list candidates oldest first, so ties
  favour the query frame: the longest, least drifting path.
* Among frame sets of equal total, the set whose sorted candidate rows are
  lexicographically smallest wins (again, older frames).
"""
from __future__ import annotations

import itertools
from typing import Sequence

import numpy as np

__all__ = [
    "cover_pins",
    "endpoint_error",
    "chained_score",
    "mfst_candidate_frames",
    "mfst_reach_frames",
    "excluded_candidates",
    "occlusion_rule",
    "implausible_restores",
    "agreeing_candidates",
    "best_candidate",
    "amfst_objective_matrix",
    "amfst_choose_frames",
]


def endpoint_error(start_xy: np.ndarray, back_xy: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Forward-backward endpoint error ``E = ||z - x||`` (SPEC 4.2).

    Parameters
    ----------
    start_xy : numpy.ndarray, shape (N, 2), float32, pixels
        Positions ``x_f`` in the candidate frame.
    back_xy : numpy.ndarray, shape (N, 2), float32, pixels
        Positions ``z`` after tracking forward to frame ``t`` and back.
    valid : numpy.ndarray, shape (N,), bool
        False where either direction failed, the forward result left the
        image, or the point was not visible in the candidate frame.

    Returns
    -------
    numpy.ndarray, shape (N,), float32, pixels
        ``E``, ``+inf`` where not ``valid``.
    """
    diff = back_xy.astype(np.float32) - start_xy.astype(np.float32)
    err = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    err[~valid] = np.inf
    err[~np.isfinite(err)] = np.inf
    return err.astype(np.float32)


def chained_score(sigma_px: np.ndarray, epe_px: np.ndarray) -> np.ndarray:
    """MFT-style uncertainty chaining with the FB error as sigma: ``sqrt(sigma_f^2 + E^2)``.

    Parameters
    ----------
    sigma_px : numpy.ndarray, shape (F, N), float32, pixels
        Accumulated uncertainty of each candidate frame's stored positions
        (0 for the query frame).
    epe_px : numpy.ndarray, shape (F, N), float32, pixels
        Forward-backward errors ``E``.

    Returns
    -------
    numpy.ndarray, shape (F, N), float32, pixels
        ``inf`` wherever ``E`` or ``sigma`` is.
    """
    with np.errstate(invalid="ignore", over="ignore"):
        return np.sqrt(np.square(sigma_px, dtype=np.float32) + np.square(epe_px, dtype=np.float32)).astype(np.float32)


def mfst_candidate_frames(t: int, k: int) -> list[int]:
    """Candidate frames of MFST-k at frame ``t``: the first ``k`` distinct existing of ``[0, t-1, t-2, t-4, ...]``.

    Parameters
    ----------
    t : int
        Current frame index, ``t >= 1``.
    k : int
        Number of candidates, ``k >= 1``.

    Returns
    -------
    list of int
        Frame indices in the listed order (frame 0 first, then t-1, t-2, t-4, ...).

    Examples
    --------
    >>> mfst_candidate_frames(10, 4)
    [0, 9, 8, 6]
    >>> mfst_candidate_frames(2, 4)
    [0, 1]
    """
    if t < 1:
        raise ValueError(f"t must be >= 1, got {t}")
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    out = [0]
    offset = 1
    while len(out) < k and t - offset >= 0:
        frame = t - offset
        if frame not in out:
            out.append(frame)
        offset *= 2
    return out


def mfst_reach_frames(k: int) -> int:
    """Largest back-check offset of MFST-k, ``2**(k-2)`` frames (0 for k = 1).

    A stored frame ``s > 0`` can still be a candidate at some future ``t' > t``
    only if ``s > t - reach``; so MFST-k keeps frame 0 and the last ``reach``
    frames (MFST7: 1 + 32 = 33 frames of features).
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    return 0 if k == 1 else 2 ** (k - 2)


def excluded_candidates(epe_px: np.ndarray, mask_matrix: np.ndarray | None) -> np.ndarray:
    """Which (candidate, point) entries are excluded: ``E = inf`` or prediction inside the mask.

    Parameters
    ----------
    epe_px : numpy.ndarray, shape (F, N), float32
    mask_matrix : numpy.ndarray, shape (F, N), bool, or None
        ``O_mask[f, p]``: the prediction from ``f`` falls in the instrument mask.

    Returns
    -------
    numpy.ndarray, shape (F, N), bool
    """
    excluded = ~np.isfinite(epe_px)
    if mask_matrix is not None:
        excluded = excluded | mask_matrix
    return excluded


def occlusion_rule(epe_px: np.ndarray, excluded: np.ndarray, tau_px: float) -> np.ndarray:
    """Occlusion at frame t: every candidate excluded, or the best error above ``tau_px``.

    Parameters
    ----------
    epe_px : numpy.ndarray, shape (F, N), float32, pixels
        Instantaneous forward-backward errors (the rule always uses ``E``,
        never a chained score).
    excluded : numpy.ndarray, shape (F, N), bool
    tau_px : float
        Forward-backward threshold, pixels.

    Returns
    -------
    numpy.ndarray, shape (N,), bool
        True = occluded.
    """
    masked = np.where(excluded, np.inf, epe_px)
    best = masked.min(axis=0) if masked.shape[0] else np.full(masked.shape[1], np.inf, np.float32)
    return ~(best <= tau_px)


def implausible_restores(preds_xy: np.ndarray, guess_xy: np.ndarray, hidden: np.ndarray, *,
                         gate_px: float) -> np.ndarray:
    """Candidates of points hidden at ``t-1`` that land more than ``gate_px`` from the point's guess.

    A hidden point's guess is where its visible neighbourhood carries it, so it
    stays within a few pixels of the truth while the point is hidden; a match
    that passes the forward-backward check far from it has more often found a
    look-alike than the point (a wide search from an old frame can land on
    texture that matches both ways). Such candidates are excluded like those
    in the instrument mask (SPEC 4.3); the coherence filter does the same for
    points visible in both frames, against the local motion.

    Parameters
    ----------
    preds_xy : numpy.ndarray, shape (F, N, 2), float32, pixels
        Every candidate's prediction at ``t`` (NaN = failed).
    guess_xy : numpy.ndarray, shape (N, 2), float32, pixels
        Where this frame's forward tracks started.
    hidden : numpy.ndarray, shape (N,), bool
        Hidden at ``t-1``.
    gate_px : float, keyword-only
        Largest distance from the guess a restored point may land at, pixels.

    Returns
    -------
    numpy.ndarray, shape (F, N), bool
        True = to exclude.
    """
    distance = np.linalg.norm(preds_xy - guess_xy[None], axis=2)
    return hidden[None, :] & (distance > gate_px)  # NaN compares False: a failed candidate is excluded anyway


def agreeing_candidates(preds_xy: np.ndarray, passing: np.ndarray, *, agree_px: float) -> np.ndarray:
    """Candidates with another passing candidate of the same point within ``agree_px``.

    For candidate ``f`` of point ``p``: whether some ``g != f`` with
    ``passing[g, p]`` has ``||y_g(p) - y_f(p)|| <= agree_px``. A look-alike
    that passes the forward-backward check from one stored frame is seldom
    found at the same place from another, while the point itself is.

    Parameters
    ----------
    preds_xy : numpy.ndarray, shape (F, N, 2), float32, pixels
        Every candidate's prediction at ``t`` (NaN = failed).
    passing : numpy.ndarray, shape (F, N), bool
        Candidates that count as a second opinion (not excluded, ``E <= tau``).
    agree_px : float, keyword-only
        Largest distance between two agreeing predictions, pixels.

    Returns
    -------
    numpy.ndarray, shape (F, N), bool
    """
    gap = np.linalg.norm(preds_xy[:, None] - preds_xy[None, :], axis=3)  # (F, F, N); NaN compares False
    near = (gap <= agree_px) & passing[None, :, :]
    own = np.arange(preds_xy.shape[0])
    near[own, own] = False  # a candidate is no second opinion on itself
    return near.any(axis=1)


def best_candidate(score: np.ndarray, excluded: np.ndarray, rows: Sequence[int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per point, the lowest-score non-excluded candidate among ``rows``.

    Parameters
    ----------
    score : numpy.ndarray, shape (F, N), float32
        What is compared (``E`` or the chained score).
    excluded : numpy.ndarray, shape (F, N), bool
    rows : sequence of int, optional
        Candidate rows allowed (default all), e.g. the chosen set ``C*``.

    Returns
    -------
    row : numpy.ndarray, shape (N,), int64
        Index into the rows of ``score`` (ties: the first listed row).
    best : numpy.ndarray, shape (N,), float32
        The winning score, ``inf`` where every allowed candidate is excluded.
    """
    if rows is None:
        rows = range(score.shape[0])
    rows = np.asarray(list(rows), dtype=np.int64)
    masked = np.where(excluded[rows], np.inf, score[rows])
    pick = np.argmin(masked, axis=0)
    best = np.take_along_axis(masked, pick[None], axis=0)[0]
    return rows[pick], best.astype(np.float32)


def amfst_objective_matrix(score: np.ndarray, excluded: np.ndarray, occluded: np.ndarray,
                           penalty_px: float) -> np.ndarray:
    """``E'`` of SPEC 4.5: occluded columns zeroed, excluded entries of visible points capped.

    Parameters
    ----------
    score : numpy.ndarray, shape (F, N), float32
    excluded : numpy.ndarray, shape (F, N), bool
    occluded : numpy.ndarray, shape (N,), bool
    penalty_px : float
        Finite stand-in for an excluded entry, so that sums stay finite and a
        set that leaves a visible point without any candidate pays for it.

    Returns
    -------
    numpy.ndarray, shape (F, N), float64
        float64 so that sums over thousands of points are exact enough to
        compare subsets.
    """
    e = np.where(excluded | ~np.isfinite(score), penalty_px, score).astype(np.float64)
    e = np.minimum(e, penalty_px)
    e[:, occluded] = 0.0
    return e


def amfst_choose_frames(objective: np.ndarray, n_frames: int, *, required_rows: Sequence[int] = ()) -> tuple[int, ...]:
    """Exact frame-set choice ``C* = argmin_{|C| = n} sum_p min_{f in C} E'[f, p]``.

    Parameters
    ----------
    objective : numpy.ndarray, shape (F, N), float
        ``E'`` from :func:`amfst_objective_matrix` (finite).
    n_frames : int
        Size ``N`` of the set to keep (the paper's ``n_f``); when
        ``F <= n_frames`` every row is kept.
    required_rows : sequence of int, keyword-only
        Rows that must be in the set (the anchor frame, pinned frames);
        at most ``n_frames`` of them.

    Returns
    -------
    tuple of int
        Chosen rows, ascending. Ties: the lexicographically smallest row tuple.

    Raises
    ------
    ValueError
        If more rows are required than fit, or rows are out of range.
    """
    n_rows = objective.shape[0]
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    required = sorted(set(int(r) for r in required_rows))
    if any(r < 0 or r >= n_rows for r in required):
        raise ValueError(f"required_rows {required} out of range for {n_rows} candidate rows")
    if len(required) > n_frames:
        raise ValueError(f"{len(required)} required rows do not fit in a set of {n_frames}")
    if n_rows <= n_frames:
        return tuple(range(n_rows))
    free = [r for r in range(n_rows) if r not in required]
    best_rows: tuple[int, ...] | None = None
    best_total = np.inf
    for extra in itertools.combinations(free, n_frames - len(required)):
        rows = tuple(sorted(required + list(extra)))
        total = float(objective[list(rows)].min(axis=0).sum())
        # ties: the lexicographically smallest row tuple (deterministic)
        if best_rows is None or total < best_total or (total == best_total and rows < best_rows):
            best_rows, best_total = rows, total
    assert best_rows is not None
    return best_rows


def log_spaced_pins(pinned: Sequence[int], t: int) -> list[int]:
    """Pinned frames in order of preference: the nearest to ``t-1, t-2, t-4, t-8, ...`` first, then the newest.

    Newest first, the pins of points covered a frame apart fill every slot and
    a point hidden for longer loses its pin; spread like MFST's candidates,
    the pins keep its reach.

    Parameters
    ----------
    pinned : sequence of int
        Frames some hidden point was last visible in (each once).
    t : int
        The current frame.

    Returns
    -------
    list of int
        ``pinned`` reordered.
    """
    left = sorted(set(int(f) for f in pinned), reverse=True)
    order: list[int] = []
    age = 1
    while left and age <= max(1, t):
        best = min(left, key=lambda f: (abs((t - f) - age), -f))
        order.append(best)
        left.remove(best)
        age *= 2
    return order + left


def cover_pins(frames: Sequence[int], visible_in: np.ndarray, hidden: np.ndarray) -> list[int]:
    """Frames in order of preference as pins: greedy cover of the hidden points visible in them.

    The frame in which most hidden points are visible first, then the frame that
    adds most of the rest, and so on (ties: the newer frame); frames that add no
    hidden point are left out. A frame from before an instrument's pass holds
    every point the pass hides later, where the last-visible frames of those
    points are as many as the frames of the pass.

    Parameters
    ----------
    frames : sequence of int
        The frames that may be pinned (each once).
    visible_in : numpy.ndarray, shape (len(frames), N), bool
        Whether each point was visible in each frame.
    hidden : numpy.ndarray, shape (N,), bool
        The points hidden now.

    Returns
    -------
    list of int
        A subset of ``frames``.
    """
    frames = [int(f) for f in frames]
    visible_in = np.asarray(visible_in, bool)
    left = np.array(hidden, bool)  # a copy: the points not covered yet
    if visible_in.shape != (len(frames), left.shape[0]):
        raise ValueError(f"visible_in must have shape ({len(frames)}, {left.shape[0]}), got {visible_in.shape}")
    order: list[int] = []
    rows = list(range(len(frames)))
    while rows and left.any():
        gains = [int((visible_in[r] & left).sum()) for r in rows]
        best = max(range(len(rows)), key=lambda i: (gains[i], frames[rows[i]]))
        if gains[best] == 0:
            break
        row = rows.pop(best)
        order.append(frames[row])
        left &= ~visible_in[row]
    return order
