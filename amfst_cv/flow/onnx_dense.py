"""RAFT-style dense flow from a user-supplied ONNX model (``onnx-dense``).

The model contract (``dense-flow``, SPEC 4.8; princeton-vl RAFT and the
PINTO model-zoo exports follow it):

- inputs ``image1``, ``image2``: float32 ``[1, 3, H, W]``, RGB, values 0-255
  (aliases ``img1``/``img2``, ``image_1``/``image_2``, ``input1``/``input2``, and ``0``/``1`` as
  PINTO's RAFT exports, used by OpenCV Zoo's ``raft.py``, name them);
- output: the flow ``[1, 2, H, W]`` (``u``, ``v`` in model-input pixels), or a
  list of outputs (RAFT's per-iteration refinements) whose *last* element is it.

Preprocessing (the per-frame features, computed once by :meth:`prepare` and
kept by the tracker's frame memory) is the model input tensor of the frame:

*dynamic model* (H, W free)
    the frame padded at the bottom and right by edge replication to
    multiples of ``pad_multiple_px`` (RAFT's correlation pyramid needs
    multiples of 8); the flow is cropped back with ``[:H0, :W0]``, and pixel
    coordinates are unchanged;
*fixed model input size* ``(H_in, W_in)`` (read from the model, or forced by
    ``input_size_hw``)
    the frame resized to it. A frame point ``x`` maps to
    ``x_in = (x + 0.5) W_in / W0 - 0.5`` (cv.resize's pixel-centre
    convention), the flow is sampled there, and rescaled to frame pixels,
    ``u0 = u_in W0 / W_in``, ``v0 = v_in H0 / H_in``.

Tracking ``pts_xy`` from ``src`` to ``dst`` runs the model once on the pair
and samples the dense flow bilinearly at the points
(:func:`~amfst_cv.flow.sample_bilinear`): ``y = x + w(x)``. The cost does not
depend on the number of points; ``init_xy`` is ignored (RAFT takes no
per-point guess).

References
----------
Teed, Deng, "RAFT: Recurrent All-Pairs Field Transforms for Optical Flow",
ECCV 2020.
"""
from __future__ import annotations

import dataclasses
import threading
from pathlib import Path

import numpy as np

from .. import onnx as _onnx
from .._validate import check_frame, points_inside
from ..config import Config
from ..errors import InputError
from .base import FLOW_BACKENDS
from .sampling import sample_bilinear

__all__ = ["OnnxDenseConfig", "OnnxDenseFlow", "DenseFlowFeatures"]


def _check_size_hw(owner: str, name: str, value) -> tuple[int, int] | None:
    if value is None:
        return None
    if not isinstance(value, (tuple, list)) or len(value) != 2 or not all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 8 for v in value):
        raise ValueError(f"{owner}.{name} must be None or (height, width) ints >= 8, got {value!r}")
    return (int(value[0]), int(value[1]))


@dataclasses.dataclass(frozen=True, kw_only=True)
class OnnxDenseConfig(Config):
    """Parameters of :class:`OnnxDenseFlow`.

    Attributes
    ----------
    model_path : str or None
        The ``.onnx`` file (may instead be given to the constructor).
    session : SessionConfig
        Execution providers, threads, graph optimisation.
    pad_multiple_px : int
        Dynamic models: pad H and W to multiples of this, pixels (1 = no padding).
    input_size_hw : (int, int) or None
        Run the model at this ``(height, width)``, pixels, resizing the frames
        (e.g. to run a dynamic RAFT at a lower resolution). None: the model's
        own fixed size if it has one, else the padded frame size.
    """

    model_path: str | None = None
    session: _onnx.SessionConfig = dataclasses.field(default_factory=_onnx.SessionConfig)
    pad_multiple_px: int = 8
    input_size_hw: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        owner = type(self).__name__
        object.__setattr__(self, "model_path", _onnx.check_model_path(owner, "model_path", self.model_path))
        if isinstance(self.session, dict):
            object.__setattr__(self, "session", _onnx.SessionConfig.from_dict(self.session))
        if not isinstance(self.session, _onnx.SessionConfig):
            raise ValueError(f"{owner}.session must be a SessionConfig, got {type(self.session).__name__}")
        if isinstance(self.pad_multiple_px, bool) or not isinstance(self.pad_multiple_px, int) \
                or self.pad_multiple_px < 1:
            raise ValueError(f"{owner}.pad_multiple_px must be an int >= 1, got {self.pad_multiple_px!r}")
        object.__setattr__(self, "input_size_hw", _check_size_hw(owner, "input_size_hw", self.input_size_hw))


@dataclasses.dataclass(frozen=True)
class DenseFlowFeatures:
    """Per-frame features of :class:`OnnxDenseFlow`.

    Attributes
    ----------
    tensor : numpy.ndarray, shape (1, 3, H_in, W_in), float32, RGB 0-255
        The model input (padded or resized frame).
    shape_hw : (int, int)
        Size of the original frame ``(H0, W0)``.
    """

    tensor: np.ndarray
    shape_hw: tuple[int, int]


def _points(pts_xy: np.ndarray) -> np.ndarray:
    """``(N, 2)`` float32 copy of the points; non-finite rows are kept (they come back invalid)."""
    pts = np.ascontiguousarray(pts_xy, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"pts_xy must have shape (N, 2), got {pts.shape}")
    return pts


@FLOW_BACKENDS.register("onnx-dense")
class OnnxDenseFlow(_onnx.OnnxPlugin):
    """Dense flow from a RAFT-style ONNX model, sampled bilinearly at the points.

    Parameters
    ----------
    model_path : str or pathlib.Path, optional
        The model file (or ``config.model_path``).
    config : OnnxDenseConfig, optional

    Attributes
    ----------
    binding : amfst_cv.onnx.ModelBinding
        How the model's inputs and outputs were bound.
    input_size_hw : (int, int) or None
        The model input size used for every frame (None: padded frame size).
    model_runs : int
        Number of model inferences so far (one per ``track`` call with points).

    Raises
    ------
    InputError
        Missing or unloadable file, or a model that does not fit the
        ``dense-flow`` contract.
    MissingDependencyError
        A requested execution provider is absent.
    """

    name = "onnx-dense"
    config_class = OnnxDenseConfig

    def __init__(self, model_path: str | Path | None = None, *, config: OnnxDenseConfig | None = None) -> None:
        config = self._config_of(config)
        path = self._model_path(model_path, config, "model_path")
        if path is None:
            raise ValueError(f"{type(self).__name__}: no model file; give model_path (or config.model_path)")
        self.config = config.replace(model_path=path)
        self.session, self.binding = self._open(path, config.session, _onnx.DENSE_FLOW)
        model_hw = self._fixed_size_hw(self.binding, Path(path).name)
        if model_hw is not None and config.input_size_hw is not None and model_hw != config.input_size_hw:
            raise InputError(f"{Path(path).name} has a fixed input size {model_hw[0]}x{model_hw[1]} (HxW), "
                             f"but input_size_hw is {config.input_size_hw}")
        self.input_size_hw = model_hw or config.input_size_hw
        if self.input_size_hw is not None and (self.input_size_hw[0] % config.pad_multiple_px
                                               or self.input_size_hw[1] % config.pad_multiple_px):
            raise InputError(f"model input size {self.input_size_hw} is not a multiple of "
                             f"pad_multiple_px={config.pad_multiple_px}")
        self._inputs = (self.binding.inputs["image1"], self.binding.inputs["image2"])
        self._output = self.binding.outputs["flow"]
        self._lock = threading.Lock()
        self.model_runs = 0

    def prepare(self, frame: np.ndarray) -> DenseFlowFeatures:
        """The frame as the model's input tensor (see the module docstring)."""
        check_frame(frame)
        tensor = _onnx.rgb_tensor(frame, size_hw=self.input_size_hw, pad_multiple=self.config.pad_multiple_px)
        return DenseFlowFeatures(tensor, (int(frame.shape[0]), int(frame.shape[1])))

    def dense(self, src: DenseFlowFeatures, dst: DenseFlowFeatures) -> np.ndarray:
        """Raw model flow ``src -> dst``.

        Returns
        -------
        numpy.ndarray, shape (H_in, W_in, 2), float32
            ``(u, v)`` in model-input pixels on the model-input grid (padded or
            resized frame; see the module docstring for the mapping to frame pixels).
        """
        if src.tensor.shape != dst.tensor.shape:
            raise ValueError(f"src and dst come from frames of different sizes: {src.shape_hw} vs {dst.shape_hw}")
        out = self.session.run([self._output], {self._inputs[0]: src.tensor, self._inputs[1]: dst.tensor})[0]
        with self._lock:
            self.model_runs += 1
        want = (1, 2, *src.tensor.shape[2:])
        if out.shape != want:
            raise InputError(f"{Path(self.config.model_path).name} returned flow of shape {out.shape} for input "
                             f"{src.tensor.shape}; the dense-flow contract needs {want}")
        return np.ascontiguousarray(out[0].transpose(1, 2, 0), dtype=np.float32)

    def track(self, src: DenseFlowFeatures, dst: DenseFlowFeatures, pts_xy: np.ndarray,
              init_xy: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Track ``pts_xy`` ``(N, 2)`` float32 from ``src`` to ``dst``; ``init_xy`` is ignored.

        Returns positions ``(N, 2)`` float32 frame pixels and validity ``(N,)`` bool
        (finite, and inside both frames).
        """
        if pts_xy.shape[0] == 0:
            return np.zeros((0, 2), np.float32), np.zeros(0, bool)
        pts = _points(pts_xy)
        flow = self.dense(src, dst)
        if self.input_size_hw is None:
            moved = pts + sample_bilinear(flow, pts)
        else:
            size = self.input_size_hw
            scale = np.array([src.shape_hw[1] / size[1], src.shape_hw[0] / size[0]], np.float32)
            moved = pts + sample_bilinear(flow, _onnx.to_model_xy(pts, src.shape_hw, size)) * scale
        moved = moved.astype(np.float32)
        valid = np.isfinite(moved).all(axis=1) & points_inside(moved, dst.shape_hw) & points_inside(pts, src.shape_hw)
        return moved, valid
