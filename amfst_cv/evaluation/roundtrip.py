r"""The round trip: a ground-truth-free accuracy check for a user's own footage (SPEC 7.4).

Real clips rarely come with point tracks, but every clip can be played
backwards. Track a grid of query points ``q_p`` forward from the first frame
to the last, ``x_{T-1}(p)``; then start a *second, independent* run at the
last frame with the points still visible there and track them through the
reversed clip back to frame 0, ``r(p)``. The second run's query frame is the
clip's last frame, so no frame-0 anchor can hand it the answer. The return
error of a grid point is

.. math::  e(p) = \lVert r(p) - q_p \rVert_2,

defined when the point is visible at the end of both runs. A grid point is
*returned within* :math:`\tau` when ``e(p) <= tau``. The shares reported are
of **all** grid points (a point a tracker hides at either end counts as not
returned), so a tracker cannot score by hiding what it is unsure of, and one
that keeps wrong points "visible" pays in the return error. The far-visible
share (visible at the last frame of the forward run) shows the other side:
how much of the grid a tracker claims to follow.

The reference, computed in the same run on the same frames, is OpenCV's own
``samples/python/lk_track.py`` recipe written straight on ``cv2``: grey
frames, ``cv.calcOpticalFlowPyrLK`` frame to frame with a 21 px window, 3
pyramid levels, 30 iterations, a forward-backward check ``< 1 px``; a point
that fails once stays lost (:func:`lk_recipe_track`).

Errors compound over both directions, so the round trip is a pessimistic
bound of one-way accuracy; it ranks trackers well because drift in one
direction is not undone by the other (a tracker that locks onto an
instrument or a look-alike texture does not come back).
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import cv2 as cv
import numpy as np

from .._validate import as_points_xy
from ..config import Config, check_int_range, check_positive

__all__ = ["LKRecipeConfig", "RoundTripConfig", "lk_recipe_track", "round_trip_scores", "run_round_trip", "plot_round_trip",
           "left_frames",
           "tracker_end_fn", "REFERENCE_NAME"]

#: Name of the OpenCV recipe's entry in round-trip results.
REFERENCE_NAME = "reference"


@dataclasses.dataclass(frozen=True, kw_only=True)
class LKRecipeConfig(Config):
    """The OpenCV ``lk_track.py`` recipe (SPEC 7.4).

    Attributes
    ----------
    window_px : int
        LK window side, pixels.
    levels : int
        Pyramid levels above the base.
    max_iterations : int
        Iterations per level.
    epsilon_px : float
        Iteration stop, pixels.
    fb_px : float
        A point whose forward-backward error is not below this is lost for good, pixels.
    """

    window_px: int = 21
    levels: int = 3
    max_iterations: int = 30
    epsilon_px: float = 0.01
    fb_px: float = 1.0

    def __post_init__(self) -> None:
        owner = type(self).__name__
        if isinstance(self.window_px, bool) or not isinstance(self.window_px, int) or self.window_px < 3:
            raise ValueError(f"{owner}.window_px must be an int >= 3, got {self.window_px!r}")
        check_int_range(owner, "levels", self.levels, 0, 8)
        if isinstance(self.max_iterations, bool) or not isinstance(self.max_iterations, int) or self.max_iterations < 1:
            raise ValueError(f"{owner}.max_iterations must be an int >= 1, got {self.max_iterations!r}")
        check_positive(owner, "epsilon_px", self.epsilon_px)
        check_positive(owner, "fb_px", self.fb_px)


@dataclasses.dataclass(frozen=True, kw_only=True)
class RoundTripConfig(Config):
    """What the round trip reports.

    Attributes
    ----------
    thresholds_px : tuple of float
        Return-error thresholds of the ``returned_pct`` shares, pixels.
    """

    thresholds_px: tuple = (2.0, 4.0, 8.0)

    def __post_init__(self) -> None:
        owner = type(self).__name__
        if not isinstance(self.thresholds_px, (tuple, list)) or not self.thresholds_px:
            raise ValueError(f"{owner}.thresholds_px must be a non-empty tuple of positive numbers")
        for value in self.thresholds_px:
            check_positive(owner, "thresholds_px", value)


def left_frames(source, *, max_frames: int | None = None) -> list[np.ndarray]:
    """The frames of a :class:`~amfst_cv.io.video.FrameSource` in memory (the left view of stereo input).

    The round trip plays a clip twice, once reversed, so it holds the clip; ``max_frames`` caps it.

    Returns
    -------
    list of numpy.ndarray, each (H, W, 3) uint8 BGR
    """
    frames = []
    for item in source:
        frames.append(item[0] if source.is_stereo else item)
        if max_frames is not None and len(frames) >= max_frames:
            break
    return frames


def _grey(frame: np.ndarray) -> np.ndarray:
    return frame if frame.ndim == 2 else cv.cvtColor(frame, cv.COLOR_BGR2GRAY)


def lk_recipe_track(frames: Sequence[np.ndarray], query_xy, *, config: LKRecipeConfig | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Track points with OpenCV's ``lk_track.py`` recipe; positions and visibility at the last frame.

    Parameters
    ----------
    frames : sequence of numpy.ndarray, each (H, W, 3) uint8 BGR or (H, W) grey
        The clip, query frame first.
    query_xy : array_like, shape (N, 2), pixels
    config : LKRecipeConfig, optional, keyword-only

    Returns
    -------
    end_xy : numpy.ndarray, shape (N, 2), float32, pixels
        Positions at the last frame (the last good position for lost points).
    end_visible : numpy.ndarray, shape (N,), bool
        Never lost on the way.
    """
    cfg = config or LKRecipeConfig()
    if len(frames) == 0:
        raise ValueError("frames is empty")
    prev = _grey(frames[0])
    pts = as_points_xy(query_xy, "query_xy", shape_hw=prev.shape[:2]).copy()
    alive = np.ones(pts.shape[0], bool)
    params = dict(winSize=(cfg.window_px, cfg.window_px), maxLevel=cfg.levels,
                  criteria=(cv.TERM_CRITERIA_COUNT | cv.TERM_CRITERIA_EPS, cfg.max_iterations, cfg.epsilon_px))
    h, w = prev.shape[:2]
    for frame in frames[1:]:
        grey = _grey(frame)
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        p0 = pts[idx].reshape(-1, 1, 2)
        p1, st1, _ = cv.calcOpticalFlowPyrLK(prev, grey, p0, None, **params)
        p0r, st0, _ = cv.calcOpticalFlowPyrLK(grey, prev, p1, None, **params)
        fb = np.abs(p0 - p0r).reshape(-1, 2).max(axis=1)  # lk_track.py's check: max(|dx|, |dy|) < 1
        p1 = p1.reshape(-1, 2)
        ok = (fb < cfg.fb_px) & st1.reshape(-1).astype(bool) & st0.reshape(-1).astype(bool)
        ok &= (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
        pts[idx[ok]] = p1[ok]
        alive[idx[~ok]] = False
        prev = grey
    return pts, alive


def tracker_end_fn(spec: str, **tracker_kwargs) -> Callable[[Sequence[np.ndarray], np.ndarray],
                                                             tuple[np.ndarray, np.ndarray]]:
    """A ``(frames, query_xy) -> (end_xy, end_visible)`` function running an ``amfst_cv`` tracker.

    Parameters
    ----------
    spec : str
        Short tracker name (``"amfst4"``, ``"chain+fb"``, ...; see
        :func:`~amfst_cv.tracking.parse_tracker_spec`).
    **tracker_kwargs
        Passed to :func:`~amfst_cv.tracking.tracker_from_spec` (``flow``,
        ``flow_config``, ``config``); a fresh tracker is built per call.
    """
    from ..tracking import tracker_from_spec
    from ..pipeline import iter_steps

    tracker_from_spec(spec, **tracker_kwargs).close()  # validate the spec now, not mid-run

    def run(frames: Sequence[np.ndarray], query_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with tracker_from_spec(spec, **tracker_kwargs) as tracker:
            step = None
            for step in iter_steps(frames, query_xy, tracker):
                pass
        assert step is not None
        return step.positions_xy, step.visible

    return run


def round_trip_scores(query_xy: np.ndarray, far_visible: np.ndarray, returned_xy: np.ndarray,
                      back_visible: np.ndarray, *, config: RoundTripConfig | None = None) -> dict:
    """Round-trip numbers of one tracker from its two runs (pure).

    Parameters
    ----------
    query_xy : numpy.ndarray, shape (N, 2), float32, pixels
        The grid at the first frame.
    far_visible : numpy.ndarray, shape (N,), bool
        Visible at the last frame of the forward run.
    returned_xy : numpy.ndarray, shape (N, 2), float32, pixels
        Positions at frame 0 at the end of the backward run (any value where
        not ``far_visible``).
    back_visible : numpy.ndarray, shape (N,), bool
        Visible at the end of the backward run (False where not ``far_visible``).
    config : RoundTripConfig, optional, keyword-only

    Returns
    -------
    dict
        ``points`` (N), ``far_visible_pct``, ``returned_pct`` (``{"2": %, "4": %, "8": %}``,
        shares of all N), ``median_return_px`` (over points visible at both ends;
        None when there are none) and ``return_error_px`` (N floats, NaN where not returned).
    """
    cfg = config or RoundTripConfig()
    query_xy = np.asarray(query_xy, np.float64)
    n = query_xy.shape[0]
    both = np.asarray(far_visible, bool) & np.asarray(back_visible, bool)
    err = np.full(n, np.nan)
    err[both] = np.linalg.norm(np.asarray(returned_xy, np.float64)[both] - query_xy[both], axis=1)
    returned = {f"{t:g}": 100.0 * float(np.sum(err <= t)) / max(n, 1) for t in cfg.thresholds_px}
    return {"points": int(n), "far_visible_pct": 100.0 * float(np.mean(far_visible)) if n else 0.0,
            "both_visible_pct": 100.0 * float(np.mean(both)) if n else 0.0,
            "returned_pct": returned,
            "median_return_px": float(np.median(err[both])) if both.any() else None,
            "return_error_px": err}


def run_round_trip(frames: Sequence[np.ndarray], query_xy, runners: dict[str, Callable], *,
                   config: RoundTripConfig | None = None, reference: bool = True,
                   recipe_config: LKRecipeConfig | None = None) -> dict[str, dict]:
    """The round trip of several trackers on one clip (SPEC 7.4).

    Parameters
    ----------
    frames : sequence of numpy.ndarray, each (H, W, 3) uint8 BGR
        The clip (held in memory: it is played twice, once reversed).
    query_xy : array_like, shape (N, 2), pixels
        Grid at the first frame.
    runners : dict of str to callable
        Name -> ``(frames, query_xy) -> (end_xy, end_visible)`` (for example
        :func:`tracker_end_fn`).
    config : RoundTripConfig, optional, keyword-only
    reference : bool, keyword-only
        Add the OpenCV ``lk_track.py`` recipe as :data:`REFERENCE_NAME`.
    recipe_config : LKRecipeConfig, optional, keyword-only

    Returns
    -------
    dict of str to dict
        Per name, :func:`round_trip_scores`'s dict.
    """
    if len(frames) < 2:
        raise ValueError(f"the round trip needs at least 2 frames, got {len(frames)}")
    query = as_points_xy(query_xy, "query_xy", shape_hw=frames[0].shape[:2])
    all_runners = dict(runners)
    if reference:
        if REFERENCE_NAME in all_runners:
            raise ValueError(f"{REFERENCE_NAME!r} is the OpenCV recipe's name; give the runner another one")
        all_runners[REFERENCE_NAME] = lambda fr, q: lk_recipe_track(fr, q, config=recipe_config)
    reverse = list(frames[::-1])
    out: dict[str, dict] = {}
    for name, run in all_runners.items():
        end_xy, far_visible = run(frames, query)
        far_visible = np.asarray(far_visible, bool)
        returned = np.full_like(query, np.nan)
        back_visible = np.zeros(query.shape[0], bool)
        idx = np.flatnonzero(far_visible)
        if idx.size:
            back_xy, back_vis = run(reverse, np.asarray(end_xy, np.float32)[idx])
            returned[idx] = back_xy
            back_visible[idx] = back_vis
        out[name] = round_trip_scores(query, far_visible, returned, back_visible, config=config)
    return out


def plot_round_trip(frame: np.ndarray, query_xy: np.ndarray, return_error_px: np.ndarray, path, *,
                    title: str = "", max_error_px: float = 8.0) -> None:
    """Draw the first frame with each grid point coloured by its return error (PNG).

    Parameters
    ----------
    frame : numpy.ndarray, shape (H, W, 3) uint8 BGR
        The clip's first frame.
    query_xy : numpy.ndarray, shape (N, 2), pixels
    return_error_px : numpy.ndarray, shape (N,), pixels
        NaN where the point did not return (hidden at either end): drawn as a black x.
    path : path-like
        Output PNG.
    title : str, keyword-only
    max_error_px : float, keyword-only
        Top of the colour scale; larger errors get its colour.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h, w = frame.shape[:2]
    fig, ax = plt.subplots(figsize=(min(12.0, 2.0 + 8.0 * w / max(h, 1)), 8.0), dpi=100)
    ax.imshow(frame[..., ::-1])
    err = np.asarray(return_error_px, np.float64)
    ok = np.isfinite(err)
    sc = ax.scatter(query_xy[ok, 0], query_xy[ok, 1], c=np.minimum(err[ok], max_error_px), cmap="viridis_r",
                    vmin=0.0, vmax=max_error_px, s=18, edgecolors="white", linewidths=0.3)
    ax.scatter(query_xy[~ok, 0], query_xy[~ok, 1], marker="x", c="black", s=14, linewidths=0.8,
               label=f"did not return ({int((~ok).sum())})")
    cbar = fig.colorbar(sc, ax=ax, fraction=0.03, pad=0.01)
    cbar.set_label(f"return error, px (≥ {max_error_px:g} clipped)")
    ax.set_axis_off()
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=8, framealpha=0.8)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)
