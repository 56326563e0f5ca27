"""What a tracker hands out and keeps: :class:`Step`, :class:`SequenceState`, :class:`PreparedFrame`.

A :class:`Step` is everything decided at one frame (for tracks, plots and
lessons); the :class:`SequenceState` is what the tracker knows about the
sequence between frames (with the frame memory, the only sequence state); a
:class:`PreparedFrame` is a frame's state-free work, made ahead in the
pipeline's prefetch thread.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from .motion import GlobalMotion
from .prior import ConstantVelocityKalman

__all__ = ["Step", "SequenceState", "PreparedFrame"]


@dataclasses.dataclass(frozen=True, kw_only=True)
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
        (``tracker.prepare_frame``; 1 by design: features are computed once per
        frame and reused by every back-check).
    flow_seconds : float
        Wall time during which a backend ``prepare`` or ``track`` call was
        running (with concurrent calls, the union of their intervals; so
        ``seconds - flow_seconds`` is the manager's own time).
    seconds : float
        Wall time of the whole step.
    rematched : bool
        The frame was matched a second time, its global motion treated as
        unreliable (``TrackerConfig.collapse_share``), whichever pass was kept.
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
    rematched: bool = False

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
    restored_frame : numpy.ndarray, shape (N,), int64
        Last frame each point was restored in (hidden before it, visible in it);
        -1 for a point never restored.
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
    restored_frame: np.ndarray
    from_query: dict
    motion_image: np.ndarray | None
    prior: ConstantVelocityKalman | None
    step_affine: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class PreparedFrame:
    """A frame's work that needs no sequence state, done ahead by ``tracker.prepare_frame``.

    The flow backend's features and the global-motion image depend on the
    frame alone, and the global motion on two consecutive frames alone, so the
    pipeline computes them in its prefetch thread while the tracker is still on
    the previous frame (:func:`amfst_cv.pipeline.run`). The results are the
    same bits as when ``tracker.track`` computes them itself.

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
