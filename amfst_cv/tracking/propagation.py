"""Carrying hidden points along with the visible tissue (the ``neighbours`` initial guess).

A point under an instrument keeps its last visible position in the output
(SPEC 4.4), but the *initial guess* handed to the flow backend when it is
re-found does not have to be that stale position: the tissue around it kept
moving (zoom, breathing, pushes), and a guess far from the answer makes a
long back-check from frame 0 fail even when the point is in plain view again.

The guess ``g_t(p)`` of a hidden point is moved each frame by the motion of
the visible points, in two parts:

1. a global affine motion ``A_t`` fitted to the points visible at ``t-1`` and
   ``t`` (``cv.estimateAffine2D`` with RANSAC: camera pan, roll and zoom);
2. a local correction, the Gaussian-weighted mean of the affine residuals
   ``r_j = x_t(j) - A_t x_{t-1}(j)`` of the visible points around it
   (breathing and local pushes), with weights ``exp(-d^2 / 2 s^2)``, computed
   by normalised convolution on a coarse grid (:func:`residual_field`): cost
   linear in the number of points.

``g_t(p) = A_t g_{t-1}(p) + sum_j w_j r_j / sum_j w_j``. Visible points use
their tracked position. This is a scene-level motion prior; it changes only
where the flow starts looking, never what the forward-backward check accepts.
"""
from __future__ import annotations

import cv2 as cv
import numpy as np

__all__ = ["fit_scene_affine", "propagate_hidden", "departs_from_affine", "residual_field",
           "departs_from_local_motion"]

#: Fewer visible movers than this and the affine fit is not trusted (the guess is held).
MIN_MOVERS = 6


def fit_scene_affine(prev_xy: np.ndarray, curr_xy: np.ndarray, *, ransac_px: float):
    """Global affine frame-to-frame motion of the visible points (RANSAC).

    Parameters
    ----------
    prev_xy, curr_xy : numpy.ndarray, shape (M, 2), float32, pixels
        Positions at ``t-1`` and ``t`` of points visible at both.
    ransac_px : float, keyword-only
        RANSAC reprojection threshold, pixels.

    Returns
    -------
    affine : numpy.ndarray, shape (2, 3), float64, or None
        ``x_t = A[:, :2] x_{t-1} + A[:, 2]``; None when fewer than
        ``MIN_MOVERS`` points are given or the fit fails.
    inliers : numpy.ndarray, shape (M,), bool, or None
    """
    if prev_xy.shape[0] < MIN_MOVERS:
        return None, None
    affine, inliers = cv.estimateAffine2D(np.ascontiguousarray(prev_xy, np.float32),
                                          np.ascontiguousarray(curr_xy, np.float32),
                                          method=cv.RANSAC, ransacReprojThreshold=ransac_px)
    if affine is None:
        return None, None
    return affine, inliers.reshape(-1).astype(bool)


def departs_from_affine(prev_xy: np.ndarray, curr_xy: np.ndarray, affine: np.ndarray | None, *,
                        coherence_px: float) -> np.ndarray:
    """``||x_t - A x_{t-1}|| > coherence_px`` for a given affine (all False when ``affine`` is None).

    Parameters
    ----------
    prev_xy, curr_xy : numpy.ndarray, shape (M, 2), float32, pixels
    affine : numpy.ndarray, shape (2, 3), or None
        From :func:`fit_scene_affine`.
    coherence_px : float, keyword-only

    Returns
    -------
    numpy.ndarray, shape (M,), bool
    """
    if affine is None:
        return np.zeros(prev_xy.shape[0], bool)
    pred = prev_xy @ affine[:, :2].T + affine[:, 2]
    return np.linalg.norm(curr_xy - pred, axis=1) > coherence_px


def propagate_hidden(prev_xy: np.ndarray, curr_xy: np.ndarray, movers: np.ndarray, hidden_xy: np.ndarray, *,
                     sigma_px: float, ransac_px: float, affine: np.ndarray | None = None,
                     shape_hw: tuple[int, int] | None = None) -> np.ndarray:
    """Move hidden points' guesses with the motion of the visible points.

    The local correction is the Gaussian-weighted mean of the movers' affine
    residuals around each hidden guess, computed by :func:`residual_field`
    (normalised convolution on a coarse grid), so the cost is linear in the
    number of points: no hidden-by-visible distance matrix is formed.

    Parameters
    ----------
    prev_xy, curr_xy : numpy.ndarray, shape (M, 2), float32, pixels
        Positions at ``t-1`` and ``t`` of the points visible at both.
    movers : numpy.ndarray, shape (M,), bool
        Which of those rows to use (e.g. all True).
    hidden_xy : numpy.ndarray, shape (K, 2), float32, pixels
        Guesses at ``t-1`` of the hidden points.
    sigma_px : float, keyword-only
        Gaussian scale ``s`` of the neighbour weights, pixels.
    ransac_px : float, keyword-only
        RANSAC reprojection threshold of the affine fit, pixels.
    affine : numpy.ndarray, shape (2, 3), optional, keyword-only
        The frame's affine motion if already fitted (the tracker's coherence
        check fits it on the same points); fitted here when None.
    shape_hw : (int, int), optional, keyword-only
        Image size, pixels (default: the extent of the points).

    Returns
    -------
    numpy.ndarray, shape (K, 2), float32, pixels
        Guesses at ``t``; unchanged when fewer than ``MIN_MOVERS`` points moved.
    """
    if hidden_xy.shape[0] == 0:
        return hidden_xy.astype(np.float32)
    src = np.ascontiguousarray(prev_xy[movers], np.float32)
    dst = np.ascontiguousarray(curr_xy[movers], np.float32)
    if src.shape[0] < MIN_MOVERS:
        return hidden_xy.astype(np.float32)
    if affine is None:
        affine, _ = fit_scene_affine(src, dst, ransac_px=ransac_px)
    if affine is None:
        return hidden_xy.astype(np.float32)
    moved = hidden_xy @ affine[:, :2].T + affine[:, 2]
    residual = dst - (src @ affine[:, :2].T + affine[:, 2])
    if shape_hw is None:
        extent = np.maximum(src.max(axis=0), np.asarray(hidden_xy, np.float32).max(axis=0))
        shape_hw = (int(np.ceil(max(extent[1], 0.0))) + 1, int(np.ceil(max(extent[0], 0.0))) + 1)
    # far from every visible point the local term fades to zero (residual_field returns 0 there)
    local, _ = residual_field(src, residual.astype(np.float32), np.asarray(hidden_xy, np.float32),
                              shape_hw=shape_hw, sigma_px=sigma_px)
    return (moved + local).astype(np.float32)


def residual_field(src_xy: np.ndarray, residual_xy: np.ndarray, query_xy: np.ndarray, *, shape_hw: tuple[int, int],
                   sigma_px: float, cell_px: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian-weighted local mean of residual vectors, sampled at query points, in time linear in points.

    Normalised convolution on a coarse grid: the residuals ``r_j`` at ``s_j``
    and unit weights are summed into cells of ``cell_px`` (default
    ``sigma_px / 2``), both sums are blurred with a Gaussian of ``sigma_px``,
    and their ratio is sampled bilinearly at each query point::

        field(q) ~ sum_j exp(-|q - s_j|^2 / 2 sigma^2) r_j / sum_j exp(-|q - s_j|^2 / 2 sigma^2)

    No point-to-point distance is formed, so the cost is ``O(M + K + cells)``
    for ``M`` sources and ``K`` queries (100 000 points cost what 1000 do per point).

    Parameters
    ----------
    src_xy : numpy.ndarray, shape (M, 2), float32, pixels
        Where the residuals were measured.
    residual_xy : numpy.ndarray, shape (M, 2), pixels
    query_xy : numpy.ndarray, shape (K, 2), pixels
    shape_hw : (int, int), keyword-only
        Image size the points live in, pixels.
    sigma_px : float, keyword-only
        Gaussian scale, pixels.
    cell_px : float, optional, keyword-only
        Grid cell side, pixels.

    Returns
    -------
    field : numpy.ndarray, shape (K, 2), float32, pixels
        Local mean residual (0 where no source is near).
    weight : numpy.ndarray, shape (K,), float32
        Blurred source density at each query (about the number of sources
        within one ``sigma_px``); small means the field is a guess.
    """
    k = query_xy.shape[0]
    if k == 0 or src_xy.shape[0] == 0:
        return np.zeros((k, 2), np.float32), np.zeros(k, np.float32)
    cell = float(cell_px) if cell_px else max(1.0, sigma_px / 2.0)
    h, w = shape_hw
    gh, gw = int(np.ceil(h / cell)) + 1, int(np.ceil(w / cell)) + 1
    cx = np.clip(np.rint(src_xy[:, 0] / cell), 0, gw - 1).astype(np.intp)
    cy = np.clip(np.rint(src_xy[:, 1] / cell), 0, gh - 1).astype(np.intp)
    flat = cy * gw + cx
    sums = np.stack([np.bincount(flat, weights=residual_xy[:, 0], minlength=gh * gw),
                     np.bincount(flat, weights=residual_xy[:, 1], minlength=gh * gw),
                     np.bincount(flat, minlength=gh * gw).astype(np.float64)], axis=1)
    grid = sums.reshape(gh, gw, 3).astype(np.float32)
    grid = cv.GaussianBlur(grid, (0, 0), sigma_px / cell, borderType=cv.BORDER_CONSTANT)
    # bilinear sample of the three channels at the queries (grid coordinates, clamped at the border);
    # numpy gathers rather than cv.remap, whose maps are limited to 32767 columns
    gx = np.clip(np.asarray(query_xy[:, 0], np.float64) / cell, 0.0, gw - 1.0)
    gy = np.clip(np.asarray(query_xy[:, 1], np.float64) / cell, 0.0, gh - 1.0)
    x0 = np.minimum(gx.astype(np.intp), gw - 2) if gw > 1 else np.zeros(k, np.intp)
    y0 = np.minimum(gy.astype(np.intp), gh - 2) if gh > 1 else np.zeros(k, np.intp)
    fx = (gx - x0)[:, None]
    fy = (gy - y0)[:, None]
    x1 = np.minimum(x0 + 1, gw - 1)
    y1 = np.minimum(y0 + 1, gh - 1)
    sampled = ((grid[y0, x0] * (1 - fx) + grid[y0, x1] * fx) * (1 - fy)
               + (grid[y1, x0] * (1 - fx) + grid[y1, x1] * fx) * fy).astype(np.float32)
    weight = sampled[:, 2]
    # the blurred weight of a single isolated source is 1 / (2 pi (sigma/cell)^2) per cell at its centre
    floor = 1e-3 / (2.0 * np.pi * (sigma_px / cell) ** 2)
    field = np.where(weight[:, None] > floor, sampled[:, :2] / np.maximum(weight, floor)[:, None], 0.0)
    density = weight * (2.0 * np.pi * (sigma_px / cell) ** 2)
    return field.astype(np.float32), density.astype(np.float32)


def departs_from_local_motion(prev_xy: np.ndarray, curr_xy: np.ndarray, affine: np.ndarray | None, *,
                              shape_hw: tuple[int, int], coherence_px: float, sigma_px: float,
                              relative: float = 0.0) -> np.ndarray:
    """Points whose motion departs from their neighbourhood's by more than ``coherence_px``.

    The expected motion of a point is the scene's affine motion plus the
    local mean affine residual of the *other* movers around it
    (:func:`residual_field`, a Gaussian of ``sigma_px``), so parallax, a
    non-rigid scene or breathing is expected motion, while a point dragged by
    an instrument across still tissue is not. Robust in two passes: the field
    is computed again without the points the first pass flagged.

    Parameters
    ----------
    prev_xy, curr_xy : numpy.ndarray, shape (M, 2), float32, pixels
        Positions at ``t-1`` and ``t`` of points visible at both.
    affine : numpy.ndarray, shape (2, 3), or None
        From :func:`fit_scene_affine` (None: no test, all False).
    shape_hw : (int, int), keyword-only
    coherence_px, sigma_px : float, keyword-only
        Tolerated departure and neighbourhood scale, pixels.
    relative : float, keyword-only
        The tolerance grows by this share of the local residual motion
        ``||field(p)||``: where the neighbourhood itself moves fast against
        the scene (a character in a film, a pushed organ), a departure of a
        few pixels is motion blur and parallax, not a drag over still tissue.

    Returns
    -------
    numpy.ndarray, shape (M,), bool
        True = incoherent.
    """
    m = prev_xy.shape[0]
    if affine is None or m < MIN_MOVERS:
        return np.zeros(m, bool)
    residual = (curr_xy - (prev_xy @ affine[:, :2].T + affine[:, 2])).astype(np.float32)
    keep = np.ones(m, bool)
    bad = np.zeros(m, bool)
    for _ in range(2):
        field, _ = residual_field(prev_xy[keep], residual[keep], prev_xy, shape_hw=shape_hw, sigma_px=sigma_px)
        tolerance = coherence_px + relative * np.linalg.norm(field, axis=1)
        bad = np.linalg.norm(residual - field, axis=1) > tolerance
        if bad.all():
            break
        keep = ~bad
    return bad
