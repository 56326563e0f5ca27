"""SENDD-like learned sparse tracking from two ONNX models (``onnx-sparse``): the bundled pair or a user's.

SENDD (Schmidt, Mohareri, DiMaio, Salcudean, 2023) computes multi-scale
features of each frame once with a CNN encoder, then estimates the motion of
sparse query points from the features of two frames with a graph network.
The paper's A-MFST tracker runs on it and "stores the multi-scale global
features computed from each frame", so a back-check from a stored frame
``f`` to the current frame ``t`` only re-runs the cheap point stage. This
backend is that split as two ONNX graphs.

The contract
------------
*Encoder* (kind ``sparse-encoder``), run once per frame in :meth:`prepare`:

- input ``image`` (aliases ``input``, ``img``): float32 ``[1, 3, H, W]``, RGB,
  values 0-255, H and W padded (bottom/right, edge replication) to multiples
  of ``pad_multiple_px``, or resized to the model's fixed size;
- outputs: one or more feature maps, any names ``f1, f2, ...`` and shapes.

*Point graph* (kind ``sparse-points``), run in :meth:`track`:

- inputs ``src_<f>`` and ``dst_<f>`` for every encoder output ``f`` (the
  source and destination frames' features, exactly as the encoder returned
  them), ``src_points`` float32 ``[N, 2]``, ``(x, y)`` in model-input
  pixels (pixel centres at integers), and optionally ``init_points``
  float32 ``[N, 2]``, the initial guesses in the destination frame (the
  tracker's ``init_xy``; the source points when it gives none);
- outputs ``dst_points`` float32 ``[N, 2]`` (same units) and, optionally,
  ``confidence`` float32 ``[N]`` in ``[0, 1]``.

A point is valid when its result is finite, inside the destination frame,
and (if the model gives one) ``confidence >= min_confidence``. When the
encoder has a fixed input size ``(H_in, W_in)`` the points are mapped to it
and back with ``x_in = (x + 0.5) W_in / W0 - 0.5``.

The features are the encoder outputs (:class:`SparseFeatures`); the tracker's
frame memory holds them for its reliable frames, so every back-check reuses
them. :attr:`OnnxSparseFlow.encoder_runs` counts encoder inferences: after a
video of ``T`` frames it is ``T`` plus one per warped candidate (the
tracker's anchor warp, ``OnnxSparseConfig.warp = "encode"``; ``T`` with
``"points"``) whatever the number of unwarped candidates.
A point graph without ``init_points`` ignores ``init_xy``.

With the bundled pair's ``refine = "lk+guess"`` a call is two hypotheses per
point, LK's own answer from the tracker's guess and the network's answer
polished by LK, and the one with the lower photometric residual wins.
``gate_residual`` asks the network only where LK's answer failed or fits
badly, so most points cost one LK call, as with ``--flow lk``.

Without model files the backend runs the package's own trained pair,
``amfst_cv/models/tiny_sparse_encoder.onnx`` and ``tiny_sparse_points.onnx``
(model card ``amfst_cv/models/tiny_sparse.md``): zero-padded, channels-last
feature maps at strides 2, 4 and 8 (4.5 MB a frame at 640x512), and a
coarse-to-fine correlation head that starts at the initial guess.

References
----------
Schmidt, Mohareri, DiMaio, Salcudean, "SENDD: Sparse Efficient Neural Depth
and Deformation for Tissue Tracking", MICCAI 2023.
"""
from __future__ import annotations

import dataclasses
import threading
from pathlib import Path

import cv2 as cv
import numpy as np

from .. import onnx as _onnx
from .._validate import check_frame, points_inside
from ..config import Config, check_choice, check_int_range, check_positive, check_range
from ..errors import InputError
from ..models import bundled_model
from .base import FLOW_BACKENDS
from .lk import LKConfig, PyrLKFlow
from .onnx_dense import _points

__all__ = ["OnnxSparseConfig", "OnnxSparseFlow", "SparseFeatures", "REFINE_CHOICES", "BUNDLED_DEFAULTS",
           "USER_DEFAULTS"]

#: ``OnnxSparseConfig.refine``: the model's answers as they are, polished by a guided LK call, or
#: polished and weighed against LK's own answer (``auto``: ``lk+guess`` for the bundled pair only).
REFINE_CHOICES = ("auto", "none", "lk", "lk+guess")
#: ``OnnxSparseConfig.warp``: how :meth:`OnnxSparseFlow.warp_features` makes a warped anchor's features.
WARP_CHOICES = ("encode", "points")
#: What ``refine = "auto"`` and ``min_confidence = None`` become for the bundled pair and for a user's models.
BUNDLED_DEFAULTS = {"refine": "lk+guess", "min_confidence": 0.0}
USER_DEFAULTS = {"refine": "none", "min_confidence": 0.5}


@dataclasses.dataclass(frozen=True, kw_only=True)
class OnnxSparseConfig(Config):
    """Parameters of :class:`OnnxSparseFlow`.

    The bundled pair is a coarse matcher: its network finds a match from far away, which LK
    cannot, while LK gives the sub-pixel precision that the tracker's forward-backward threshold
    needs. So by default (``refine = "auto"``) the bundled pair's answers are polished by LK and
    weighed against LK's own answer, and the network is asked only where LK fits badly; a user's
    models are used as they are. The measurements behind each default: ``docs/performance.md``,
    "OnnxSparseConfig", and the model card ``amfst_cv/models/tiny_sparse.md``.

    Attributes
    ----------
    encoder_path, points_path : str or None
        The two ``.onnx`` files (may instead be given to the constructor);
        both None: the bundled pair (:mod:`amfst_cv.models`).
    session : SessionConfig
        Execution providers, threads, graph optimisation (both models).
    pad_multiple_px : int
        Dynamic encoders: pad H and W to multiples of this, pixels (1 = no padding).
    min_confidence : float or None
        Points whose model confidence (in ``[0, 1]``) is below this are invalid
        (ignored when the point graph has no ``confidence`` output). None: 0.5
        for a user's model (a probability's majority), 0 for the bundled pair,
        whose confidence is trained against "within 1 px", so that any
        threshold hides points the LK polish and the forward-backward check keep.
    refine : {"auto", "none", "lk", "lk+guess"}
        ``auto``: ``lk+guess`` for the bundled pair, ``none`` for a user's models.
        ``none``: the model's answers as they are.
        ``lk``: polish each valid answer with the ``lk`` backend's guided call
        (:class:`~amfst_cv.flow.PyrLKFlow`, default :class:`~amfst_cv.flow.LKConfig`:
        ``refine_levels`` pyramid levels, 8 iterations from the model's answer).
        Costs LK's ``prepare`` per frame and one guided LK call per track.
        ``lk+guess``: ``lk``, and also the ``lk`` backend's own answer to the
        same call (guided from the tracker's ``init_xy``); per point, of the
        valid answers the one with the lower photometric residual ``r``
        (OpenCV's ``err``) wins. A polish that slides off the match then no
        longer loses a point that LK from the guess tracks. One more guided LK
        call per track.
    refine_max_px : float
        A polished point further than this from the model's answer (pixels) keeps
        the model's answer: LK slid off the match.
    refine_levels : int
        Pyramid levels above the base of the polishing LK call (its
        ``LKConfig.guess_levels``; LK's own guided calls use 1). The polish
        starts at the model's answer and is kept only within
        ``refine_max_px`` of it, a distance the base level reaches.
    gate_residual : float or None
        ``refine = "lk+guess"`` only: LK's own answer comes first, and the
        network and its polish are asked only for the points where that
        answer failed or ``r > gate_residual``, in grey levels of LK's
        normalised image (LK itself rejects ``r > LKConfig.max_residual``, 24).
        None: every point gets both hypotheses. Where LK fits that well, the
        polish of the network's answer lands on the same match, so the gate
        costs little accuracy and saves most of the point graph's and the
        polish's time. With ``lk+guess`` the backend also offers the tracker's
        wide search (``supports_wide_search``: LK's own answer then searches
        with its full pyramid, as ``--flow lk`` does).
    warp : {"encode", "points"}
        How a warped anchor's features are made (:meth:`OnnxSparseFlow.warp_features`).
        ``encode``: the kept frame is warped and encoded again (one encoder
        run per warped candidate, the cost that dominates the backend's time).
        ``points``: no encoder run; the anchor's own maps are kept and the
        points are mapped into them through the inverse warp, so the network
        compares unwarped appearance (only LK's image is warped). Faster, and
        less accurate under zoom and roll, because the features are not
        invariant to them.
    """

    encoder_path: str | None = None
    points_path: str | None = None
    session: _onnx.SessionConfig = dataclasses.field(default_factory=_onnx.SessionConfig)
    pad_multiple_px: int = 8
    min_confidence: float | None = None
    refine: str = "auto"
    refine_max_px: float = 2.0
    refine_levels: int = 0
    gate_residual: float | None = 20.0
    warp: str = "encode"

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("encoder_path", "points_path"):
            value = _onnx.check_model_path(owner, name, getattr(self, name))
            object.__setattr__(self, name, value)
        if isinstance(self.session, dict):
            object.__setattr__(self, "session", _onnx.SessionConfig.from_dict(self.session))
        if not isinstance(self.session, _onnx.SessionConfig):
            raise ValueError(f"{owner}.session must be a SessionConfig, got {type(self.session).__name__}")
        if isinstance(self.pad_multiple_px, bool) or not isinstance(self.pad_multiple_px, int) \
                or self.pad_multiple_px < 1:
            raise ValueError(f"{owner}.pad_multiple_px must be an int >= 1, got {self.pad_multiple_px!r}")
        if self.min_confidence is not None:
            check_range(owner, "min_confidence", self.min_confidence, 0.0, 1.0)
        check_choice(owner, "refine", self.refine, REFINE_CHOICES)
        check_positive(owner, "refine_max_px", self.refine_max_px)
        check_int_range(owner, "refine_levels", self.refine_levels, 0, 8)
        if self.gate_residual is not None:
            check_range(owner, "gate_residual", self.gate_residual, 0.0, 255.0)
        check_choice(owner, "warp", self.warp, WARP_CHOICES)


@dataclasses.dataclass(frozen=True)
class SparseFeatures:
    """Per-frame features of :class:`OnnxSparseFlow`: the encoder outputs.

    Attributes
    ----------
    maps : dict str -> numpy.ndarray
        Encoder output name -> feature map, as the encoder returned it.
    shape_hw : (int, int)
        Size of the original frame ``(H0, W0)``.
    frame : numpy.ndarray or None, shape (H0, W0, 3), uint8 BGR
        The frame itself, kept so that :meth:`OnnxSparseFlow.warp_features`
        can re-encode it warped (the tracker's anchor warp under zoom and roll).
    lk : numpy.ndarray or None, shape (H0, W0), uint8
        The ``lk`` backend's feature image of the frame (``refine = "lk"``), else None.
    to_maps : numpy.ndarray or None, shape (3, 3), float64
        Homography from these features' pixels to the pixels of the frame the maps were
        encoded from (``warp = "points"`` for a warped anchor); None: the same frame.
    """

    maps: dict[str, np.ndarray]
    shape_hw: tuple[int, int]
    frame: np.ndarray | None = None
    lk: np.ndarray | None = None
    to_maps: np.ndarray | None = None


@FLOW_BACKENDS.register("onnx-sparse")
class OnnxSparseFlow(_onnx.OnnxPlugin):
    """SENDD-like sparse tracking: cached encoder features + a point graph per pair.

    Parameters
    ----------
    encoder_path, points_path : str or pathlib.Path, optional
        The model files (or ``config.encoder_path`` / ``config.points_path``);
        neither given: the bundled ``tiny_sparse_*`` pair.
    config : OnnxSparseConfig, optional

    Attributes
    ----------
    encoder_runs : int
        Encoder inferences so far (one per :meth:`prepare`).
    points_runs : int
        Point-graph inferences so far (one per :meth:`track` with points).
    feature_names : tuple of str
        The encoder outputs, fed as ``src_<name>`` / ``dst_<name>``.

    Raises
    ------
    InputError
        Missing or unloadable files, or models that do not fit the contract or each other.
    """

    name = "onnx-sparse"
    config_class = OnnxSparseConfig

    def __init__(self, encoder_path: str | Path | None = None, points_path: str | Path | None = None, *,
                 config: OnnxSparseConfig | None = None) -> None:
        config = self._config_of(config)
        bundled = encoder_path is None and points_path is None and config.encoder_path is None \
            and config.points_path is None
        if bundled:
            encoder_path = bundled_model("tiny-sparse-encoder")
            points_path = bundled_model("tiny-sparse-points")
        defaults = BUNDLED_DEFAULTS if bundled else USER_DEFAULTS
        config = config.replace(
            refine=defaults["refine"] if config.refine == "auto" else config.refine,
            min_confidence=defaults["min_confidence"] if config.min_confidence is None else config.min_confidence)
        paths = {}
        for key, given in (("encoder_path", encoder_path), ("points_path", points_path)):
            paths[key] = self._model_path(given, config, key)
            if paths[key] is None:
                raise ValueError(f"{type(self).__name__}: no {key.split('_')[0]} model; give {key} "
                                 f"(or config.{key})")
        self.config = config.replace(**paths)
        enc_name = Path(paths["encoder_path"]).name
        pts_name = Path(paths["points_path"]).name
        self.encoder, enc = self._open(paths["encoder_path"], config.session, _onnx.SPARSE_ENCODER)
        self.points, pts = self._open(paths["points_path"], config.session, _onnx.SPARSE_POINTS)
        self._image_input = enc.inputs["image"]
        self.feature_names = tuple(o.name for o in self.encoder.get_outputs())
        point_inputs = {i.name for i in self.points.get_inputs()}
        wanted = {f"{side}_{f}" for f in self.feature_names for side in ("src", "dst")}
        named = {pts.inputs["src_points"], pts.inputs.get("init_points")}
        if wanted != point_inputs - named:
            missing = sorted(wanted - point_inputs)
            extra = sorted(point_inputs - wanted - named)
            raise InputError(
                f"{pts_name} does not fit encoder {enc_name}: the encoder outputs "
                f"{', '.join(self.feature_names)}, so the point graph needs inputs "
                f"{', '.join(sorted(wanted))} and src_points"
                + (f"; missing {', '.join(missing)}" if missing else "")
                + (f"; unexpected {', '.join(extra)}" if extra else "")
            )
        self._points_input = pts.inputs["src_points"]
        self._init_input = pts.inputs.get("init_points")
        self._dst_output = pts.outputs["dst_points"]
        self._conf_output = pts.outputs.get("confidence")
        self.input_size_hw = self._fixed_size_hw(enc, enc_name)
        self._lock = threading.Lock()
        self.encoder_runs = 0
        self.points_runs = 0
        polish = config.refine in ("lk", "lk+guess")
        self._lk = PyrLKFlow(LKConfig(guess_levels=config.refine_levels)) if polish else None
        # refine = "lk+guess": the lk backend with its defaults, as `--flow lk` would answer the same call
        self._lk_guess = PyrLKFlow() if config.refine == "lk+guess" else None

    def prepare(self, frame: np.ndarray) -> SparseFeatures:
        """Run the encoder once on ``frame`` (BGR uint8 ``(H, W, 3)`` or grey); returns its feature maps."""
        check_frame(frame)
        tensor = _onnx.rgb_tensor(frame, size_hw=self.input_size_hw, pad_multiple=self.config.pad_multiple_px)
        maps = self.encoder.run(list(self.feature_names), {self._image_input: tensor})
        with self._lock:
            self.encoder_runs += 1
        lk = None if self._lk is None else self._lk.prepare(frame)
        return SparseFeatures(dict(zip(self.feature_names, maps)), (int(frame.shape[0]), int(frame.shape[1])), frame,
                              lk)

    #: :meth:`warp_features` is available (the tracker warps anchors under zoom, roll and shear).
    supports_warp = True
    #: Candidate frames the tracker runs at once when ``TrackerConfig.workers`` is None
    #: (:func:`amfst_cv.flow.base.preferred_workers`). The point graph runs several times a frame on a
    #: few hundred points, where onnxruntime's dispatch of its nodes, one thread, sets the time, so a
    #: second candidate's calls fill the other core. The tracks are the same bits.
    preferred_workers = 2

    def warp_features(self, features: SparseFeatures, matrix: np.ndarray) -> SparseFeatures:
        """The features of the frame warped by a homography ``matrix`` (3, 3) (``out(M x) = frame(x)``).

        ``warp = "encode"``: the kept frame is warped (``cv.warpPerspective``, bilinear, edge
        replication where there is no source) and encoded again: one encoder run per warped candidate.
        ``warp = "points"``: only LK's image is warped; the maps stay the frame's own, and
        ``to_maps`` (the inverse warp) takes the points there in :meth:`track`.
        """
        if self.config.warp == "points":
            matrix = np.asarray(matrix, np.float64)
            back = np.linalg.inv(matrix) if features.to_maps is None else features.to_maps @ np.linalg.inv(matrix)
            lk = None if self._lk is None else self._lk.warp_features(features.lk, matrix)
            return dataclasses.replace(features, frame=None, lk=lk, to_maps=back)
        if features.frame is None:
            raise ValueError("these features were made without their frame; warp_features needs it")
        h, w = features.shape_hw
        warped = cv.warpPerspective(features.frame, np.asarray(matrix, np.float64), (w, h), flags=cv.INTER_LINEAR,
                                    borderMode=cv.BORDER_REPLICATE)
        return self.prepare(warped)

    @property
    def supports_wide_search(self) -> bool:
        """``track(..., wide=True)`` is offered with ``refine = "lk+guess"``: LK's own answer searches wide."""
        return self._lk_guess is not None

    def track(self, src: SparseFeatures, dst: SparseFeatures, pts_xy: np.ndarray,
              init_xy: np.ndarray | None = None, *, wide: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Track ``pts_xy`` ``(N, 2)`` float32 from ``src`` to ``dst`` with the point graph.

        ``init_xy`` ``(N, 2)`` float32 (frame pixels, default ``pts_xy``) is
        fed as ``init_points`` when the graph has that input, else ignored.
        ``wide=True`` (``refine = "lk+guess"`` only) makes LK's own answer a
        wide search, as the ``lk`` backend's. Returns positions ``(N, 2)``
        float32 frame pixels and validity ``(N,)`` bool.
        """
        if pts_xy.shape[0] == 0:
            return np.zeros((0, 2), np.float32), np.zeros(0, bool)
        pts = _points(pts_xy)
        if src.shape_hw != dst.shape_hw:
            raise ValueError(f"src and dst come from frames of different sizes: {src.shape_hw} vs {dst.shape_hw}")
        guess = None if init_xy is None else _points(init_xy)
        if guess is not None and guess.shape != pts.shape:
            raise ValueError(f"init_xy has shape {guess.shape}; pts_xy has {pts.shape}")
        if wide and not self.supports_wide_search:
            raise ValueError(f"wide=True needs refine='lk+guess' (this backend has refine={self.config.refine!r})")
        if self._lk is None:
            return self._network(src, dst, pts, guess)
        if src.lk is None or dst.lk is None:
            raise ValueError("these features were prepared without refine='lk'")
        out = np.full(pts.shape, np.nan, np.float32)
        valid = np.zeros(len(pts), bool)
        # residual of each point's kept answer; inf where there is none, so that any valid answer beats it
        residual = np.full(len(pts), np.inf, np.float32)
        ask = np.arange(len(pts))
        if self._lk_guess is not None:
            # the lk backend's own answer to this call (guided from the tracker's guess)
            out, valid, residual = self._lk_guess.track_with_residual(src.lk, dst.lk, pts, init_xy=guess, wide=wide)
            residual = np.where(valid, residual, np.inf).astype(np.float32)
            if self.config.gate_residual is not None:
                ask = np.flatnonzero(~(residual <= self.config.gate_residual))
        if ask.size == 0:
            return out, valid
        moved, ok = self._network(src, dst, pts[ask], None if guess is None else guess[ask])
        polished, kept, res = self._polish(src, dst, pts[ask], moved, ok)
        # the polished network answer where it has the lower residual; an unpolished valid one where LK has none
        better = kept & (res <= residual[ask])
        fallback = ok & ~kept & ~valid[ask]
        take = better | fallback
        # where neither answer is valid the network's stands (as before the gate; no valid point moves)
        use = take | ~valid[ask]
        out[ask[use]] = polished[use]
        valid[ask[take]] = True
        return out, valid

    def _network(self, src: SparseFeatures, dst: SparseFeatures, pts: np.ndarray,
                 guess: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The point graph's answers ``(N, 2)`` float32 frame pixels (N >= 1) and their validity ``(N,)`` bool."""
        # warp = "points": a warped anchor's maps are the unwarped frame's; its points go there and back
        src_pts = _transform(src.to_maps, pts)
        feed = {self._points_input: self._to_model(src_pts, src.shape_hw)}
        if self._init_input is not None:
            feed[self._init_input] = self._to_model(_transform(dst.to_maps, pts if guess is None else guess),
                                                    dst.shape_hw)
        for f in self.feature_names:
            feed[f"src_{f}"] = src.maps[f]
            feed[f"dst_{f}"] = dst.maps[f]
        names = [self._dst_output] + ([self._conf_output] if self._conf_output else [])
        outs = self.points.run(names, feed)
        with self._lock:
            self.points_runs += 1
        moved = np.asarray(outs[0], np.float32)
        if moved.shape != pts.shape:
            raise InputError(f"{Path(self.config.points_path).name} returned dst_points of shape {moved.shape} "
                             f"for {pts.shape[0]} points; the sparse-points contract needs {pts.shape}")
        if self.input_size_hw is not None:
            moved = _onnx.from_model_xy(moved, src.shape_hw, self.input_size_hw)
        if dst.to_maps is not None:
            moved = _transform(np.linalg.inv(dst.to_maps), moved)
        valid = np.isfinite(moved).all(axis=1) & points_inside(moved, dst.shape_hw)
        if self._conf_output:
            conf = np.asarray(outs[1], np.float32).reshape(-1)
            if conf.shape != (pts.shape[0],):
                raise InputError(f"{Path(self.config.points_path).name} returned confidence of shape "
                                 f"{conf.shape}; the sparse-points contract needs ({pts.shape[0]},)")
            valid &= conf >= self.config.min_confidence
        return moved, valid

    def _to_model(self, pts: np.ndarray, shape_hw: tuple[int, int]) -> np.ndarray:
        """Frame pixels -> the model's input pixels (a fixed-size encoder), else unchanged."""
        return pts if self.input_size_hw is None else _onnx.to_model_xy(pts, shape_hw, self.input_size_hw)

    def _polish(self, src: SparseFeatures, dst: SparseFeatures, pts: np.ndarray, moved: np.ndarray,
                valid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The guided LK polish of the valid answers ``moved`` (N, 2).

        Returns the answers with each kept polish in place ``(N, 2)`` float32, which polishes were kept
        ``(N,)`` bool (valid, and within ``refine_max_px`` of the network's answer), and their residuals
        ``(N,)`` float32 grey levels (inf where none was kept).
        """
        out = moved.copy()
        kept = np.zeros(len(pts), bool)
        residual = np.full(len(pts), np.inf, np.float32)
        idx = np.flatnonzero(valid)
        if idx.size:
            polished, ok, res = self._lk.track_with_residual(src.lk, dst.lk, pts[idx], init_xy=moved[idx])
            ok &= np.linalg.norm(polished - moved[idx], axis=1) <= self.config.refine_max_px
            out[idx[ok]] = polished[ok]
            kept[idx[ok]] = True
            residual[idx[ok]] = res[ok]
        return out, kept, residual


def _transform(matrix: np.ndarray | None, pts: np.ndarray) -> np.ndarray:
    """``x' ~ M x`` for points ``(N, 2)`` float32 (``M`` None: unchanged)."""
    if matrix is None:
        return pts
    return cv.perspectiveTransform(pts.reshape(-1, 1, 2).astype(np.float64), matrix).reshape(-1, 2).astype(np.float32)
