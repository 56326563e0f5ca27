"""Writing synthetic clips to disk: a plain mono/stereo clip, or a STIR-layout tree (SPEC 7.1, 7.3).

Plain clip (:func:`write_clip`)::

    OUT/video.mp4        left view (lossy mp4, 'mp4v')
    OUT/right.mp4        right view (stereo only)
    OUT/gt.npz           dense truth (below)

STIR layout (:func:`write_stir_layout`), readable by
:func:`amfst_cv.evaluation.stir.load_stir_clip`::

    ROOT/<dir>/calib.json                                  f, baseline of the synthetic rig
    ROOT/<dir>/left/seq<i>/frames/<start>ms-<end>ms-synth.mp4    e.g. 000000ms-006000ms-synth.mp4 (150 frames, 25 fps)
    ROOT/<dir>/right/seq<i>/frames/<start>ms-<end>ms-synth.mp4
    ROOT/<dir>/left/seq<i>/segmentation/icgstartseg.png    one blob per visible truth point, frame 0
    ROOT/<dir>/left/seq<i>/segmentation/icgendseg.png      the same points visible at the last frame
    ROOT/<dir>/left/seq<i>/gt.npz

The videos are **lossy** (OpenCV's ``mp4v`` codec): trackers see compression
artefacts on top of the rendered noise, as on real data; the truth is exact.

Segmentation blobs: each point ``p`` of the blob set is a filled square of
side ``2 r + 1`` centred on its rounded truth ``X = round(x)``, so
``cv.boundingRect`` of its contour gives ``(X - r, w = 2 r + 1)`` and STIR's
centre rule ``x + w // 2`` recovers ``X`` exactly. The blob set is chosen
greedily in point order so that the rounded centres of any two blobs are more
than ``2 r + 1 + blob_gap_px`` apart (Chebyshev) at both the first and the last
frame (so no two blobs ever touch), and each blob fits inside the image; the
end image holds the blob-set points that are visible at the last frame.

``gt.npz`` (``numpy.savez_compressed``; all at full resolution):

=========================  ==================  ===============================================
key                        shape, dtype        meaning
=========================  ==================  ===============================================
``tracks_xy``              (T, N, 2) float32   true positions, pixels
``occluded``               (T, N) bool         under the instrument or out of view
``query_xy``               (N, 2) float32      ``tracks_xy[0]``
``masks_packed``           (T, H, ceil(W/8))   instrument masks, ``np.packbits(mask, axis=-1)``
                           uint8               (unpack with ``np.unpackbits(..., axis=-1, count=W)``)
``tissue_disparity_grid``  (T, gh, gw) float32 tissue disparity on nodes ``(j g, i g)``, ``g =``
                                               ``disparity_grid_px``; dense = bilinear upsampling
``disparity_grid_px``      () int              ``g`` (a power of two)
``instrument_plane``       (T, 3) float32      instrument disparity ``c0 + c1 x + c2 y`` on mask
                                               pixels (NaN rows: no instrument); with several
                                               instruments in view, the first one's
``instrument_planes``      (T, K, 3) float32   only when up to ``K >= 2`` instruments are in view
                                               at once: each one's plane, in drawing order (NaN:
                                               fewer in view)
``instrument_layers_packed`` (T, K, H,         only then too: the pixels where instrument ``k`` is
                           ceil(W/8)) uint8    the visible one (packed like ``masks_packed``;
                                               disjoint, their union is the mask)
``point_disparity``        (T, N) float32      tissue disparity at each point
``zoom``                   (T,) float32        camera zoom ``s_t``
``blob_ids``               (B,) int64          points drawn as blobs (STIR layout; else empty)
``fps``                    () float            frame rate
``image_size_wh``          (2,) int            ``(W, H)``
``focal_px``, ``baseline_mm``  () float        rig: depth ``Z = f B / d``
``config``                 () str              the :class:`SynthConfig` as JSON
``format``                 () str              ``"amfst_cv.synth/1"``
=========================  ==================  ===============================================

:func:`load_truth` reads it back (:class:`SynthTruth` rebuilds masks and the
dense disparity of any frame).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Callable, Iterable, Sequence

import cv2 as cv
import numpy as np

from ..config import Config, check_choice
from ..errors import InputError
from ..io.atomic import atomic_write_path, atomic_write_text
from ..io.video import AtomicVideoWriter
from .clip import SyntheticClip
from .config import SynthConfig

__all__ = ["SynthWriteConfig", "SynthTruth", "truth_arrays", "save_truth", "load_truth", "write_clip",
           "write_stir_layout", "blob_segmentation", "select_separated", "stir_calibration",
           "stir_video_name", "TRUTH_FORMAT"]

TRUTH_FORMAT = "amfst_cv.synth/1"

FrameCallback = Callable[[], None]


@dataclasses.dataclass(frozen=True, kw_only=True)
class SynthWriteConfig(Config):
    """How clips are written.

    Attributes
    ----------
    fourcc : str
        Video codec (four characters); ``mp4v`` is available in every OpenCV build.
    blob_radius_px : int
        Segmentation blobs are squares of side ``2 r + 1``, pixels.
    blob_gap_px : int
        Least number of empty pixels between two blobs, pixels.
    disparity_grid_px : int
        Node spacing of the stored tissue disparity (power of two), pixels; 0 =
        automatic, the largest power of two <= ``W / disparity_nodes_across``.
    disparity_nodes_across : int
        Grid nodes across the image width for the automatic spacing (40 keeps the
        bilinear error below about 0.1 px: the relief and the pushes scale with ``W``).
    dir_name : str
        The ``<dir>`` of the STIR layout.
    stereo : bool
        Also render and write the right view (the STIR layout always does).
    """

    fourcc: str = "mp4v"
    blob_radius_px: int = 2
    blob_gap_px: int = 2
    disparity_grid_px: int = 0
    disparity_nodes_across: int = 40
    dir_name: str = "synth"
    stereo: bool = False

    def __post_init__(self) -> None:
        o = type(self).__name__
        if not isinstance(self.fourcc, str) or len(self.fourcc) != 4:
            raise ValueError(f"{o}.fourcc must be a 4-character str, got {self.fourcc!r}")
        for name in ("blob_radius_px", "blob_gap_px"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (1 if name == "blob_gap_px" else 0):
                raise ValueError(f"{o}.{name} must be an int >= {1 if name == 'blob_gap_px' else 0}, got {v!r}")
        check_choice(o, "disparity_grid_px", self.disparity_grid_px, (0, 1, 2, 4, 8, 16, 32))
        if isinstance(self.disparity_nodes_across, bool) or not isinstance(self.disparity_nodes_across, int) \
                or self.disparity_nodes_across < 2:
            raise ValueError(f"{o}.disparity_nodes_across must be an int >= 2, got {self.disparity_nodes_across!r}")
        if not isinstance(self.dir_name, str) or not self.dir_name or os.sep in self.dir_name \
                or self.dir_name in (".", ".."):
            raise ValueError(f"{o}.dir_name must be a plain folder name, got {self.dir_name!r}")
        if not isinstance(self.stereo, bool):
            raise TypeError(f"{o}.stereo must be a bool, got {type(self.stereo).__name__}")

    def grid_px_for(self, width_px: int) -> int:
        """Disparity node spacing for an image ``width_px`` wide, pixels."""
        if self.disparity_grid_px:
            return self.disparity_grid_px
        g = 1
        while g * 2 <= width_px / self.disparity_nodes_across and g < 32:
            g *= 2
        return g


# ---------------------------------------------------------------------------------------------------- truth
def truth_arrays(clip: SyntheticClip, *, disparity_grid_px: int | None = None,
                 blob_ids: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The ``gt.npz`` content of a clip (see the module docstring); renders masks, not frames.

    ``disparity_grid_px`` defaults to :meth:`SynthWriteConfig.grid_px_for` of the clip's width.
    """
    cfg = clip.config
    if disparity_grid_px is None:
        disparity_grid_px = SynthWriteConfig().grid_px_for(cfg.width_px)
    t_len = cfg.n_frames
    masks = np.stack([np.packbits(clip.mask(t), axis=-1) for t in range(t_len)])
    planes = np.full((t_len, 3), np.nan, np.float32)
    all_planes = [clip.instrument_disparity_planes(t) for t in range(t_len)]
    for t in range(t_len):
        if all_planes[t]:
            planes[t] = all_planes[t][0]
    grid = np.stack([clip.tissue_disparity_grid(t, disparity_grid_px) for t in range(t_len)])
    extra: dict[str, np.ndarray] = {}
    k_max = max(len(p) for p in all_planes)
    if k_max >= 2:  # two instruments at once: each one's plane and visible pixels
        h, w = clip.shape_hw
        multi = np.full((t_len, k_max, 3), np.nan, np.float32)
        layers = np.zeros((t_len, k_max, h, (w + 7) // 8), np.uint8)
        for t in range(t_len):
            if not all_planes[t]:
                continue
            multi[t, :len(all_planes[t])] = all_planes[t]
            for k, layer in enumerate(clip.instrument_layers(t)):
                layers[t, k] = np.packbits(layer, axis=-1)
        extra = {"instrument_planes": multi, "instrument_layers_packed": layers}
    return {
        "tracks_xy": np.asarray(clip.tracks_xy, np.float32),
        "occluded": np.asarray(clip.occluded, bool),
        "query_xy": np.asarray(clip.query_xy, np.float32),
        "masks_packed": masks,
        "tissue_disparity_grid": grid.astype(np.float32),
        "disparity_grid_px": np.int64(disparity_grid_px),
        "instrument_plane": planes,
        "point_disparity": clip.tissue_disparity_at_points().astype(np.float32),
        "zoom": np.array([clip.zoom(t) for t in range(t_len)], np.float32),
        "blob_ids": np.asarray(blob_ids if blob_ids is not None else np.zeros(0), np.int64),
        "fps": np.float64(cfg.fps),
        "image_size_wh": np.array([cfg.width_px, cfg.height_px], np.int64),
        "focal_px": np.float64(cfg.focal_px),
        "baseline_mm": np.float64(cfg.baseline_mm),
        "config": np.array(json.dumps(cfg.to_dict(), sort_keys=True)),
        "format": np.array(TRUTH_FORMAT),
        **extra,
    }


def save_truth(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> None:
    """Write ``gt.npz`` atomically (compressed)."""
    with atomic_write_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays)


@dataclasses.dataclass(frozen=True)
class SynthTruth:
    """Dense truth read from a ``gt.npz``.

    Attributes
    ----------
    tracks_xy : numpy.ndarray, shape (T, N, 2), float32, pixels
    occluded : numpy.ndarray, shape (T, N), bool
    masks_packed : numpy.ndarray, shape (T, H, ceil(W/8)), uint8
    tissue_disparity_grid : numpy.ndarray, shape (T, gh, gw), float32, pixels
    disparity_grid_px : int
    instrument_plane : numpy.ndarray, shape (T, 3), float32
    size_wh : (int, int)
    arrays : dict
        Every array of the file (``instrument_planes`` and ``instrument_layers_packed``
        too when two instruments are in view at once).
    """

    tracks_xy: np.ndarray
    occluded: np.ndarray
    masks_packed: np.ndarray
    tissue_disparity_grid: np.ndarray
    disparity_grid_px: int
    instrument_plane: np.ndarray
    size_wh: tuple[int, int]
    arrays: dict

    def mask(self, t: int) -> np.ndarray:
        """Instrument mask of frame ``t``, (H, W) bool."""
        return np.unpackbits(self.masks_packed[t], axis=-1, count=self.size_wh[0]).astype(bool)

    def disparity(self, t: int) -> np.ndarray:
        """Dense left-view disparity of frame ``t``, (H, W) float32 pixels (tissue upsampled, instrument plane)."""
        w, h = self.size_wh
        g = float(self.disparity_grid_px)
        xs, ys = np.meshgrid(np.arange(w, dtype=np.float32) / g, np.arange(h, dtype=np.float32) / g)
        disp = cv.remap(self.tissue_disparity_grid[t], xs, ys, cv.INTER_LINEAR, borderMode=cv.BORDER_REPLICATE)
        if "instrument_layers_packed" in self.arrays:
            for plane, packed in zip(self.arrays["instrument_planes"][t], self.arrays["instrument_layers_packed"][t]):
                if np.all(np.isfinite(plane)):
                    yy, xx = np.nonzero(np.unpackbits(packed, axis=-1, count=w))
                    disp[yy, xx] = plane[0] + plane[1] * xx + plane[2] * yy
            return disp
        plane = self.instrument_plane[t]
        if np.all(np.isfinite(plane)):
            yy, xx = np.nonzero(self.mask(t))
            disp[yy, xx] = plane[0] + plane[1] * xx + plane[2] * yy
        return disp


def load_truth(path: str | os.PathLike) -> SynthTruth:
    """Read a ``gt.npz`` written by :func:`save_truth`.

    Raises
    ------
    InputError
        Missing file, another format, or missing keys.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no synthetic truth file {p}")
    with np.load(p, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    if str(arrays.get("format", "")) != TRUTH_FORMAT:
        raise InputError(f"{p} is not an {TRUTH_FORMAT} truth file")
    w, h = (int(v) for v in arrays["image_size_wh"])
    return SynthTruth(tracks_xy=arrays["tracks_xy"], occluded=arrays["occluded"],
                      masks_packed=arrays["masks_packed"], tissue_disparity_grid=arrays["tissue_disparity_grid"],
                      disparity_grid_px=int(arrays["disparity_grid_px"]), instrument_plane=arrays["instrument_plane"],
                      size_wh=(w, h), arrays=arrays)


# ---------------------------------------------------------------------------------------------------- videos
def _write_videos(clip: SyntheticClip, left_path: Path, right_path: Path | None, fourcc: str,
                  on_frame: FrameCallback | None) -> None:
    cfg = clip.config
    size = (cfg.width_px, cfg.height_px)
    left = AtomicVideoWriter(left_path, fps=cfg.fps, size_wh=size, fourcc=fourcc)
    right = AtomicVideoWriter(right_path, fps=cfg.fps, size_wh=size, fourcc=fourcc) if right_path else None
    with left:
        if right is None:
            for t in range(cfg.n_frames):
                left.write(clip.frame(t))
                if on_frame is not None:
                    on_frame()
        else:
            with right:
                for t in range(cfg.n_frames):
                    left.write(clip.frame(t))
                    right.write(clip.right_frame(t))
                    if on_frame is not None:
                        on_frame()


def _prepare_dir(path: Path, name: str) -> None:
    if path.exists() and not path.is_dir():
        raise InputError(f"{name} {path} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as exc:
        raise InputError(f"cannot create {name} {path}: a parent is a file") from exc


def write_clip(out_dir: str | os.PathLike, config: SynthConfig, *, write_config: SynthWriteConfig | None = None,
               on_frame: FrameCallback | None = None) -> Path:
    """Render one clip to ``OUT/video.mp4`` (+ ``OUT/right.mp4`` when stereo) and ``OUT/gt.npz``.

    Parameters
    ----------
    out_dir : path-like
        Output folder (created; must not be a file).
    config : SynthConfig
    write_config : SynthWriteConfig, optional
    on_frame : callable, optional
        Called after each written frame (progress bars).

    Returns
    -------
    pathlib.Path
        The output folder.
    """
    wc = write_config or SynthWriteConfig()
    out = Path(out_dir)
    _prepare_dir(out, "output folder")
    clip = SyntheticClip(config)
    arrays = truth_arrays(clip, disparity_grid_px=wc.grid_px_for(config.width_px))
    _write_videos(clip, out / "video.mp4", out / "right.mp4" if wc.stereo else None, wc.fourcc, on_frame)
    save_truth(out / "gt.npz", arrays)
    return out


# ---------------------------------------------------------------------------------------------------- STIR
def stir_video_name(n_frames: int, fps: float, start_ms: int = 0, *, suffix: str = "synth") -> str:
    """``<start>ms-<end>ms-<suffix>.mp4`` with six-digit times, ``end = start + round(1000 T / fps)``.

    The form STIRLoader parses: it splits the name on ``"ms-"`` and reads the
    first two pieces as integers, so the end time must be followed by ``ms-``.
    """
    end_ms = start_ms + int(round(1000.0 * n_frames / fps))
    return f"{start_ms:06d}ms-{end_ms:06d}ms-{suffix}.mp4"


def stir_calibration(config: SynthConfig) -> dict:
    """STIR ``calib.json`` content of the synthetic rectified rig.

    Both cameras ``K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]`` with ``f = focal_frac W``
    and the principal point at the image centre, zero distortion, identity
    rotation, translation ``(-B, 0, 0)`` in **metres** (STIR's unit; the right
    camera sits ``B`` to the right, so ``x_r = x_l - f B / Z``).
    """
    f = config.focal_px
    k = [[f, 0.0, (config.width_px - 1) / 2.0], [0.0, f, (config.height_px - 1) / 2.0], [0.0, 0.0, 1.0]]
    return {"leftcameramat": k, "rightcameramat": k, "leftdistortioncoeffs": [0.0] * 5,
            "rightdistortioncoeffs": [0.0] * 5, "translation": [-config.baseline_mm / 1000.0, 0.0, 0.0],
            "rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}


def select_separated(positions_xy: Sequence[np.ndarray], *, min_separation_px: int, shape_hw: tuple[int, int],
                     radius_px: int) -> np.ndarray:
    """Greedy subset of points whose rounded positions are far apart in every given frame.

    Parameters
    ----------
    positions_xy : sequence of numpy.ndarray, each shape (N, 2), float32, pixels
        The points' positions in the frames that must be separated (e.g. first and last).
    min_separation_px : int
        Least Chebyshev distance between the rounded positions of two kept points.
    shape_hw : (int, int)
        Image size; a kept point's square of radius ``radius_px`` must fit in every frame.
    radius_px : int

    Returns
    -------
    numpy.ndarray, shape (B,), int64
        Kept point indices, increasing.
    """
    h, w = shape_hw
    rounded = [np.round(p).astype(np.int64) for p in positions_xy]
    n = rounded[0].shape[0]
    fits = np.ones(n, bool)
    for r in rounded:
        fits &= (r[:, 0] >= radius_px) & (r[:, 0] <= w - 1 - radius_px) & \
                (r[:, 1] >= radius_px) & (r[:, 1] <= h - 1 - radius_px)
    # occupancy grids (one per frame): a cell of side min_separation_px holds at most one point,
    # so checking the 5x5 neighbouring cells finds every conflict
    cell = max(1, min_separation_px)
    occupied = [dict() for _ in rounded]
    kept = []
    for i in np.flatnonzero(fits):
        ok = True
        for r, occ in zip(rounded, occupied):
            cx, cy = int(r[i, 0]) // cell, int(r[i, 1]) // cell
            for dy in (-2, -1, 0, 1, 2):
                for dx in (-2, -1, 0, 1, 2):
                    j = occ.get((cx + dx, cy + dy))
                    if j is not None and np.abs(r[j] - r[i]).max() < min_separation_px:
                        ok = False
                        break
                if not ok:
                    break
            if not ok:
                break
        if ok:
            kept.append(int(i))
            for r, occ in zip(rounded, occupied):
                occ.setdefault((int(r[i, 0]) // cell, int(r[i, 1]) // cell), int(i))
    return np.array(kept, np.int64)


def blob_segmentation(points_xy: np.ndarray, shape_hw: tuple[int, int], *, radius_px: int) -> np.ndarray:
    """A tattoo-style segmentation image: one filled square of side ``2 r + 1`` per point.

    Parameters
    ----------
    points_xy : numpy.ndarray, shape (B, 2), float32, pixels
        Blob centres (rounded to the nearest pixel).
    shape_hw : (int, int)
    radius_px : int

    Returns
    -------
    numpy.ndarray, shape (H, W), uint8, 255 = blob
    """
    img = np.zeros(shape_hw, np.uint8)
    for x, y in np.round(points_xy).astype(np.int64):
        img[max(y - radius_px, 0):y + radius_px + 1, max(x - radius_px, 0):x + radius_px + 1] = 255
    return img


def _as_configs(configs_or_seeds: Iterable, base: SynthConfig | None) -> list[SynthConfig]:
    out = []
    for item in configs_or_seeds:
        if isinstance(item, SynthConfig):
            out.append(item)
        elif isinstance(item, (int, np.integer)) and not isinstance(item, bool):
            out.append((base or SynthConfig.default()).replace(seed=int(item)))
        else:
            raise TypeError(f"configs_or_seeds items must be SynthConfig or int seeds, got {type(item).__name__}")
    if not out:
        raise InputError("write_stir_layout needs at least one clip (configs_or_seeds is empty)")
    rig = {(c.width_px, c.height_px, c.focal_px, c.baseline_mm) for c in out}
    if len(rig) > 1:
        raise ValueError("all clips of one STIR <dir> share calib.json: give them the same width_px, height_px, "
                         "focal_frac and baseline_mm")
    return out


def write_stir_layout(root: str | os.PathLike, configs_or_seeds: Iterable, *,
                      base_config: SynthConfig | None = None, write_config: SynthWriteConfig | None = None,
                      on_frame: FrameCallback | None = None) -> list[Path]:
    """Render clips into a STIR-layout tree with dense truth (see the module docstring).

    Parameters
    ----------
    root : path-like
        Dataset root (created; must not be a file).
    configs_or_seeds : iterable of SynthConfig or int
        One entry per clip ``seq<i>`` (ints are seeds applied to ``base_config``).
    base_config : SynthConfig, optional
        Configuration for integer seeds (default :meth:`SynthConfig.default`).
    write_config : SynthWriteConfig, optional
        Blob size, codec, ``<dir>`` name (the right view is always written).
    on_frame : callable, optional
        Called after each written stereo frame.

    Returns
    -------
    list of pathlib.Path
        The ``ROOT/<dir>/left/seq<i>`` folders.
    """
    wc = write_config or SynthWriteConfig()
    configs = _as_configs(configs_or_seeds, base_config)
    root_path = Path(root)
    _prepare_dir(root_path, "STIR root")
    top = root_path / wc.dir_name
    _prepare_dir(top, "STIR <dir>")
    atomic_write_text(top / "calib.json", json.dumps(stir_calibration(configs[0]), indent=2) + "\n")
    width = max(2, int(math.ceil(math.log10(len(configs) + 1))))
    seq_dirs = []
    for i, cfg in enumerate(configs):
        clip = SyntheticClip(cfg)
        seq = f"seq{i:0{width}d}"
        left_dir = top / "left" / seq
        right_dir = top / "right" / seq
        for d in (left_dir / "frames", left_dir / "segmentation", right_dir / "frames"):
            _prepare_dir(d, "clip folder")
        tr, occ = clip.tracks_xy, clip.occluded
        last = cfg.n_frames - 1
        r = wc.blob_radius_px
        ids = select_separated([tr[0], tr[last]], min_separation_px=2 * r + 1 + wc.blob_gap_px,
                               shape_hw=clip.shape_hw, radius_px=r)
        if ids.size == 0:
            raise InputError(f"clip {seq}: no truth point can be drawn as a separate blob")
        end_ids = ids[~occ[last, ids]]
        name = stir_video_name(cfg.n_frames, cfg.fps)
        for which, sel, t in (("icgstartseg.png", ids, 0), ("icgendseg.png", end_ids, last)):
            with atomic_write_path(left_dir / "segmentation" / which) as tmp:
                if not cv.imwrite(str(tmp), blob_segmentation(tr[t, sel], clip.shape_hw, radius_px=r)):
                    raise RuntimeError(f"OpenCV could not write {tmp}")
        arrays = truth_arrays(clip, disparity_grid_px=wc.grid_px_for(cfg.width_px), blob_ids=ids)
        _write_videos(clip, left_dir / "frames" / name, right_dir / "frames" / name, wc.fourcc, on_frame)
        save_truth(left_dir / "gt.npz", arrays)
        seq_dirs.append(left_dir)
    return seq_dirs
