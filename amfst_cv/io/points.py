"""Query points: from a file, on a regular grid inside the endoscope's field of view, or at corners.

Three ways to choose the points to track on the first frame:

:func:`load_points`
    A CSV file whose header is exactly ``x,y`` (one point per row, pixels, pixel
    centres at integers), a ``.npy`` array of shape ``(N, 2)``, or a CVAT XML file
    (``.xml``; the ``points`` shapes of frame 0, :func:`~amfst_cv.io.cvat.read_cvat_points`). No rows, bad
    columns, non-numbers or points outside the frame are an
    :class:`~amfst_cv.errors.InputError` naming the file and the row.

:func:`grid_points`
    A regular grid with spacing ``s`` pixels, centred in the frame, keeping only
    the nodes that lie at least ``margin_px`` inside the *field of view*.

:func:`feature_points`
    The ``N`` strongest Shi-Tomasi corners (``cv.goodFeaturesToTrack``: points
    where the smaller eigenvalue ``min(l1, l2)`` of the structure tensor
    ``M = sum_w [[Ix^2, IxIy], [IxIy, Iy^2]]`` is largest, at least
    ``min_distance_px`` apart), inside the same field of view. Corners are where
    Lucas-Kanade is well conditioned (Shi & Tomasi, "Good features to track", CVPR 1994).

Field of view
-------------
Endoscopes image a disc (or a rounded rectangle) surrounded by an almost black
border, and points there cannot be tracked: the border is static, textureless and
would report perfect forward-backward agreement while the tissue moves.
:func:`field_of_view_mask` finds it on frame 0:

1. ``v = median_k(max(B, G, R))`` (the HSV value channel, median-filtered over
   ``median_size_px`` so specks of noise do not count; a median, not a Gaussian,
   because it does not move the border's edge outward). The value channel, not grey,
   because dark red tissue (liver in shadow: grey 5-14, but red 18-35 in the
   CholecSeg8k frames) must stay apart from the border (0-4 in every channel);
2. ``dark = v < dark_threshold_value``;
3. the *border* is the union of the dark connected components (8-connectivity) that
   touch the image edge: the vignette always does, while dark tissue, blood or a
   shaft inside the view usually does not (a dark instrument that enters from the
   image edge is excluded too, which is right for tissue tracking);
4. the field of view is the rest, shrunk by ``margin_px`` with a Euclidean distance
   transform (``cv.distanceTransform``) in which the outside of the image also counts
   as border, so the margin also applies along the image edge (where LK's window and
   pyramid run off the image).

A frame without a border yields the whole frame minus the margin. A frame whose
field of view is smaller than ``min_fov_fraction`` of the image (a black or nearly
black first frame) is an :class:`InputError`.
"""
from __future__ import annotations

import csv
import dataclasses
import logging
import os
import re
from pathlib import Path

import cv2 as cv
import numpy as np

from .._validate import as_points_xy, check_frame
from ..config import Config, check_positive, check_range
from ..errors import InputError

__all__ = ["point_location", "FieldOfViewConfig", "FeaturesConfig", "field_of_view_mask", "grid_points", "feature_points",
           "load_points"]

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, kw_only=True)
class FieldOfViewConfig(Config):
    """Parameters of :func:`field_of_view_mask` (see the module docstring).

    Attributes
    ----------
    median_size_px : int
        Side of the median filter before thresholding, pixels (odd; 1 = none).
    dark_threshold_value : float
        HSV value level (max of B, G, R; 0-255) below which a blurred pixel counts as dark.
    margin_px : float
        Minimum distance of a kept point from the border and from the image edge, pixels.
    min_fov_fraction : float
        Smallest accepted field of view, as a fraction of the image area.
    """

    median_size_px: int = 5
    dark_threshold_value: float = 12.0
    margin_px: float = 16.0
    min_fov_fraction: float = 0.05

    def __post_init__(self) -> None:
        owner = type(self).__name__
        if not isinstance(self.median_size_px, int) or self.median_size_px < 1 or self.median_size_px % 2 == 0:
            raise ValueError(f"{owner}.median_size_px must be an odd int >= 1, got {self.median_size_px!r}")
        check_range(owner, "dark_threshold_value", self.dark_threshold_value, 0.0, 255.0)
        check_positive(owner, "margin_px", self.margin_px, allow_zero=True)
        check_range(owner, "min_fov_fraction", self.min_fov_fraction, 0.0, 1.0)


@dataclasses.dataclass(frozen=True, kw_only=True)
class FeaturesConfig(Config):
    """Parameters of :func:`feature_points` (``cv.goodFeaturesToTrack``).

    Attributes
    ----------
    quality_level : float
        Corners weaker than this fraction of the strongest one are dropped.
    min_distance_px : float
        Minimum distance between returned corners, pixels.
    block_size_px : int
        Side of the window summing the structure tensor, pixels.
    field_of_view : FieldOfViewConfig
        Where corners may lie.
    """

    quality_level: float = 0.01
    min_distance_px: float = 10.0
    block_size_px: int = 7
    field_of_view: FieldOfViewConfig = dataclasses.field(default_factory=FieldOfViewConfig)

    def __post_init__(self) -> None:
        owner = type(self).__name__
        check_range(owner, "quality_level", self.quality_level, 1e-6, 1.0)
        check_positive(owner, "min_distance_px", self.min_distance_px, allow_zero=True)
        if not isinstance(self.block_size_px, int) or self.block_size_px < 3:
            raise ValueError(f"{owner}.block_size_px must be an int >= 3, got {self.block_size_px!r}")
        if not isinstance(self.field_of_view, FieldOfViewConfig):
            raise TypeError(f"{owner}.field_of_view must be a FieldOfViewConfig")


def field_of_view_mask(frame: np.ndarray, *, config: FieldOfViewConfig | None = None) -> np.ndarray:
    """Pixels at least ``margin_px`` inside the endoscope's field of view (module docstring).

    Parameters
    ----------
    frame : numpy.ndarray, shape (H, W, 3) BGR or (H, W) grey, uint8
        Usually frame 0.
    config : FieldOfViewConfig, optional

    Returns
    -------
    numpy.ndarray, shape (H, W), bool
        True inside the (shrunk) field of view.

    Raises
    ------
    InputError
        The field of view covers less than ``min_fov_fraction`` of the frame.
    """
    cfg = config or FieldOfViewConfig()
    frame = check_frame(frame)
    value = frame.max(axis=2) if frame.ndim == 3 else frame
    if cfg.median_size_px > 1:
        value = cv.medianBlur(np.ascontiguousarray(value), cfg.median_size_px)
    dark = (value < cfg.dark_threshold_value).astype(np.uint8)
    n_labels, labels = cv.connectedComponents(dark, connectivity=8)
    edge_labels = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    edge_labels = edge_labels[edge_labels != 0]  # label 0 = not dark
    border = np.isin(labels, edge_labels)
    fov = (~border).astype(np.uint8)
    h, w = fov.shape
    if fov.sum() < cfg.min_fov_fraction * h * w:
        raise InputError(f"the first frame is almost entirely dark: its field of view covers "
                         f"{100.0 * fov.sum() / (h * w):.1f} % of the image (< {100 * cfg.min_fov_fraction:g} %)")
    # pad with border so that the distance also counts from the image edge
    padded = cv.copyMakeBorder(fov, 1, 1, 1, 1, cv.BORDER_CONSTANT, value=0)
    dist = cv.distanceTransform(padded, cv.DIST_L2, cv.DIST_MASK_PRECISE)[1:-1, 1:-1]
    # distance to the nearest border pixel centre; a pixel next to the border has distance 1
    inside = dist > cfg.margin_px
    log.debug("field of view: %.1f %% of the frame, %.1f %% after a %g px margin", 100.0 * fov.mean(),
              100.0 * inside.mean(), cfg.margin_px)
    return inside


def grid_points(frame: np.ndarray, spacing_px: int, *, config: FieldOfViewConfig | None = None) -> np.ndarray:
    """Grid nodes ``spacing_px`` apart, centred in the frame, inside the field of view.

    Parameters
    ----------
    frame : numpy.ndarray, shape (H, W, 3) BGR or (H, W) grey, uint8
        Frame 0 (used for the field of view).
    spacing_px : int
        Grid spacing, pixels, >= 1.
    config : FieldOfViewConfig, optional

    Returns
    -------
    numpy.ndarray, shape (N, 2), float32, pixels
        Row-major order (y, then x).

    Raises
    ------
    InputError
        No grid node lies inside the field of view (spacing too large for the frame).
    """
    if isinstance(spacing_px, bool) or not isinstance(spacing_px, (int, np.integer)) or spacing_px < 1:
        raise ValueError(f"spacing_px must be an int >= 1, got {spacing_px!r}")
    inside = field_of_view_mask(frame, config=config)
    h, w = inside.shape
    xs = _centred_axis(w, int(spacing_px))
    ys = _centred_axis(h, int(spacing_px))
    gx, gy = np.meshgrid(xs, ys)
    keep = inside[gy, gx]
    pts_xy = np.stack([gx[keep], gy[keep]], axis=1).astype(np.float32)
    if len(pts_xy) == 0:
        raise InputError(f"a {spacing_px} px grid has no node inside the {w}x{h} frame's field of view; "
                         f"use a smaller spacing")
    return pts_xy


def _centred_axis(length: int, spacing: int) -> np.ndarray:
    """Integer node positions ``spacing`` apart, centred in ``[0, length - 1]``."""
    n = (length - 1) // spacing + 1
    offset = ((length - 1) - (n - 1) * spacing) // 2
    return offset + spacing * np.arange(n)


def feature_points(frame: np.ndarray, n_points: int, *, config: FeaturesConfig | None = None) -> np.ndarray:
    """The ``n_points`` strongest Shi-Tomasi corners inside the field of view.

    Parameters
    ----------
    frame : numpy.ndarray, shape (H, W, 3) BGR or (H, W) grey, uint8
    n_points : int
        Maximum number of corners, >= 1 (fewer are returned when the image has fewer).
    config : FeaturesConfig, optional

    Returns
    -------
    numpy.ndarray, shape (M, 2), float32, pixels, ``1 <= M <= n_points``
        Strongest first.

    Raises
    ------
    InputError
        No corner found.
    """
    if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) or n_points < 1:
        raise ValueError(f"n_points must be an int >= 1, got {n_points!r}")
    cfg = config or FeaturesConfig()
    frame = check_frame(frame)
    inside = field_of_view_mask(frame, config=cfg.field_of_view)
    grey = cv.cvtColor(frame, cv.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
    corners = cv.goodFeaturesToTrack(grey, int(n_points), cfg.quality_level, cfg.min_distance_px,
                                     mask=inside.astype(np.uint8), blockSize=cfg.block_size_px)
    if corners is None or len(corners) == 0:
        raise InputError("found no corner features inside the first frame's field of view")
    pts_xy = corners.reshape(-1, 2).astype(np.float32)
    if len(pts_xy) < n_points:
        log.info("asked for %d corner features, found %d", n_points, len(pts_xy))
    return pts_xy


def load_points(path: str | os.PathLike, *, shape_hw: tuple[int, int] | None = None) -> np.ndarray:
    """Read query points from a CSV (header ``x,y``), ``.npy`` ``(N, 2)`` or CVAT XML file.

    Parameters
    ----------
    path : path-like
        ``.csv`` (any suffix other than ``.npy`` and ``.xml`` is read as CSV), ``.npy``, or
        ``.xml``: CVAT for video 1.1 (or for images), whose frame-0 ``points`` shapes that are
        not ``outside`` are the points (an ``amfst track --export cvat`` file reads back as its
        query points).
    shape_hw : (int, int), optional
        Frame height and width; when given, every point must lie inside
        ``[0, W-1] x [0, H-1]``.

    Returns
    -------
    numpy.ndarray, shape (N, 2), float32, pixels

    Raises
    ------
    InputError
        Missing file, no rows, wrong header or columns, non-numbers, non-finite
        values, points outside the frame.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"points file {path} is a folder, not a file (CSV with header x,y, or .npy)")
    if not path.is_file():
        raise InputError(f"points file {path} does not exist")
    if path.suffix.lower() == ".xml":
        from .cvat import read_cvat_points

        return read_cvat_points(path, shape_hw=shape_hw)
    if path.suffix.lower() == ".npy":
        arr, lines = _read_npy(path), None
    else:
        arr, lines = _read_csv(path)
    try:
        return as_points_xy(arr, name=f"points file {path}", shape_hw=shape_hw)
    except (ValueError, TypeError) as exc:
        message = " ".join(str(exc).split())
        if lines is not None:  # a CSV's problems are counted in file lines (the header is line 1), like its others
            message = re.sub(r"at row (\d+)", lambda m: f"at line {lines[int(m.group(1))]}", message)
        raise InputError(message) from None


def point_location(path: str | os.PathLike, index: int) -> str:
    """Where point ``index`` (0-based) is in its points file: ``line L`` of a CSV (header = line 1), ``row i`` of a .npy.

    The words every message about a points file uses, so that a CSV's problems are counted one way.
    """
    path = Path(path)
    if path.suffix.lower() == ".npy":
        return f"row {index}"
    return f"line {_read_csv(path)[1][index]}"


def _read_npy(path: Path) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:  # EOFError: an empty or cut file
        raise InputError(f"cannot read points file {path} as .npy: {exc}") from None
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiu":
        raise InputError(f"points file {path} must hold a numeric (N, 2) array")
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InputError(f"points file {path} must hold an array of shape (N, 2) (columns x, y), got {arr.shape}")
    if arr.shape[0] == 0:
        raise InputError(f"points file {path} has no rows")
    return arr


def _read_csv(path: Path) -> tuple[np.ndarray, list[int]]:
    try:
        text = path.read_text(encoding="utf-8-sig")  # tolerate a spreadsheet's byte-order mark
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read points file {path}: {exc}") from None
    # (line number, cells), blank lines skipped but counted
    rows = [(n, row) for n, row in enumerate(csv.reader(text.splitlines()), start=1)
            if any(cell.strip() for cell in row)]
    if not rows:
        raise InputError(f"points file {path} is empty; expected a header 'x,y' and one row per point")
    header = [cell.strip().lower() for cell in rows[0][1]]
    if header != ["x", "y"]:
        raise InputError(f"points file {path} must have the header 'x,y', got {','.join(rows[0][1])!r}")
    if len(rows) == 1:
        raise InputError(f"points file {path} has no rows below its header")
    values = np.empty((len(rows) - 1, 2), np.float64)
    for i, (line, row) in enumerate(rows[1:]):
        if len(row) != 2:
            raise InputError(f"points file {path}, line {line}: expected 2 columns (x,y), got {len(row)}")
        try:
            values[i] = [float(cell) for cell in row]
        except ValueError:
            raise InputError(f"points file {path}, line {line}: not a number in {','.join(row)!r}") from None
    return values, [line for line, _ in rows[1:]]
