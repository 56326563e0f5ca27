"""Disparity from an ONNX model (``onnx``): the bundled tiny stereo net, or a RAFT-style flow graph or stereo graph.

Contract (``stereo``, SPEC 4.8; checked by ``amfst model check FILE --kind stereo``):

- inputs: the rectified left and right views, float32 ``[1, 3, H, W]``, RGB
  0-255 (names ``left``/``right``, or the flow names ``image1``/``image2``
  and their aliases);
- output (the *last* one, so RAFT's list of refinements works):
  ``[1, 2, H, W]``, a flow left -> right whose ``u`` gives ``d = -u``
  (a left pixel ``x`` matches right pixel ``x + u = x - d``), or
  ``[1, 1, H, W]``, a disparity map: CREStereo exports give ``+d``,
  RAFT-Stereo's give ``-d`` (its ``demo.py`` plots ``-flow_up``), so set
  ``sign = "negate"`` for them.

Dynamic models get the pair padded at the bottom and right by edge
replication to multiples of ``pad_multiple_px`` (cropped back after the
run, pixel coordinates unchanged). A model with a fixed input size, or
``input_size_hw``, gets the views resized to ``(H_in, W_in)``; the disparity
is resized back and rescaled by ``W0 / W_in`` (disparity is a horizontal
length). Disparities below ``min_disparity_px`` or non-finite are NaN.

References
----------
Teed, Deng, "RAFT: Recurrent All-Pairs Field Transforms for Optical Flow", ECCV 2020.
Lipson, Teed, Deng, "RAFT-Stereo: Multilevel Recurrent Field Transforms for Stereo Matching", 3DV 2021.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2 as cv
import numpy as np

from .. import onnx as _onnx
from ..config import Config, check_choice, check_positive
from ..errors import InputError
from ..models import bundled_model
from .disparity import DISPARITY_BACKENDS, check_stereo_pair, filter_speckles

__all__ = ["OnnxDisparityConfig", "ONNXDisparity", "STEREO"]

_OUTPUT_KINDS = ("auto", "flow", "disparity")


def _check_stereo_output(inputs, outputs) -> list[str]:
    last = outputs[-1]
    channels = last.shape[1] if len(last.shape) == 4 else None
    if isinstance(channels, int) and channels not in (1, 2):
        return [f"output {last.name} has {channels} channels; expected 2 (flow u, v) or 1 (disparity)"]
    return []


STEREO = _onnx.register_contract(_onnx.ModelContract(
    kind="stereo",
    inputs=(
        _onnx.TensorSpec("left", (1, 3, "H", "W"), "float32",
                         aliases=("image1", "left_image", "img1", "image_1", "input1", "frame1", "left_img", "0"),
                         fill=(0.0, 255.0), doc="rectified left view, RGB 0-255"),
        _onnx.TensorSpec("right", (1, 3, "H", "W"), "float32",
                         aliases=("image2", "right_image", "img2", "image_2", "input2", "frame2", "right_img", "1"),
                         fill=(0.0, 255.0), doc="rectified right view, RGB 0-255"),
    ),
    outputs=(_onnx.TensorSpec("disparity", (1, "C", "H", "W"), "float32",
                              doc="C=2: flow left->right (d = -u); C=1: disparity"),),
    output_last=True,
    description="stereo: rectified left and right RGB 0-255 [1,3,H,W] -> last output [1,2,H,W] flow "
                "(disparity = -u) or [1,1,H,W] disparity",
    dry_dims={"H": 64, "W": 96},
    check=_check_stereo_output,
))


@dataclasses.dataclass(frozen=True, kw_only=True)
class OnnxDisparityConfig(Config):
    """Parameters of :class:`ONNXDisparity`.

    Attributes
    ----------
    model_path : str or None
        The ``.onnx`` file (or give it to the constructor); None: the bundled
        ``tiny_stereo.onnx`` (:mod:`amfst_cv.models`).
    session : SessionConfig
        Execution providers, threads, graph optimisation.
    output_kind : {"auto", "flow", "disparity"}
        How to read the last output; ``auto`` decides by its channel count (2: flow, 1: disparity).
    pad_multiple_px : int
        Dynamic models: pad H and W to multiples of this, pixels.
    input_size_hw : (int, int) or None
        Run the model at this ``(height, width)``, resizing the views; None:
        the model's fixed size if any, else the padded size.
    min_disparity_px : float
        Disparities below this are invalid (NaN), pixels.
    sign : {"as-is", "negate"}
        One-channel outputs: ``as-is`` reads the map as ``+d`` (CREStereo),
        ``negate`` as ``-d`` (RAFT-Stereo). Two-channel (flow) outputs always give
        ``d = -u``. A map whose valid values are mostly negative after this
        (the wrong sign: every disparity would be NaN) raises an InputError that
        names the option.
    speckle_window_px : int
        Invalidate disparity blobs of at most this many pixels that differ from
        their surroundings (:func:`~amfst_cv.stereo.disparity.filter_speckles`,
        SGBM's filter); 0 (default) keeps the model's map as it is.
    speckle_range_px : float
        Largest disparity step inside one blob, pixels.
    """

    model_path: str | None = None
    session: _onnx.SessionConfig = dataclasses.field(default_factory=_onnx.SessionConfig)
    output_kind: str = "auto"
    pad_multiple_px: int = 8
    input_size_hw: tuple[int, int] | None = None
    min_disparity_px: float = 0.0
    sign: str = "as-is"
    speckle_window_px: int = 0
    speckle_range_px: float = 2.0

    def __post_init__(self) -> None:
        owner = type(self).__name__
        if self.model_path is not None:
            if not isinstance(self.model_path, (str, Path)) or not str(self.model_path):
                raise ValueError(f"{owner}.model_path must be a path, got {self.model_path!r}")
            object.__setattr__(self, "model_path", str(self.model_path))
        if isinstance(self.session, dict):
            object.__setattr__(self, "session", _onnx.SessionConfig.from_dict(self.session))
        if not isinstance(self.session, _onnx.SessionConfig):
            raise ValueError(f"{owner}.session must be a SessionConfig, got {type(self.session).__name__}")
        check_choice(owner, "output_kind", self.output_kind, _OUTPUT_KINDS)
        if isinstance(self.pad_multiple_px, bool) or not isinstance(self.pad_multiple_px, int) \
                or self.pad_multiple_px < 1:
            raise ValueError(f"{owner}.pad_multiple_px must be an int >= 1, got {self.pad_multiple_px!r}")
        if self.input_size_hw is not None:
            v = self.input_size_hw
            if not isinstance(v, (tuple, list)) or len(v) != 2 or not all(
                    isinstance(x, int) and not isinstance(x, bool) and x >= 8 for x in v):
                raise ValueError(f"{owner}.input_size_hw must be None or (height, width) ints >= 8, got {v!r}")
            object.__setattr__(self, "input_size_hw", (int(v[0]), int(v[1])))
        check_choice(owner, "sign", self.sign, ("as-is", "negate"))
        if not np.isfinite(self.min_disparity_px):
            raise ValueError(f"{owner}.min_disparity_px must be finite, got {self.min_disparity_px!r}")
        if isinstance(self.speckle_window_px, bool) or not isinstance(self.speckle_window_px, int) \
                or self.speckle_window_px < 0:
            raise ValueError(f"{owner}.speckle_window_px must be an int >= 0, got {self.speckle_window_px!r}")
        check_positive(owner, "speckle_range_px", self.speckle_range_px)


#: A map is taken to have the wrong sign when more than this share of its finite values is negative ...
WRONG_SIGN_SHARE = 0.9
#: ... and its median is below minus this, pixels.
WRONG_SIGN_MEDIAN_PX = 0.5


@DISPARITY_BACKENDS.register("onnx")
class ONNXDisparity(_onnx.OnnxPlugin):
    """Disparity from an ONNX flow or stereo model (see the module docstring).

    Parameters
    ----------
    model_path : str or pathlib.Path, optional
        The model file (or ``config.model_path``); neither: the package's own
        ``tiny_stereo.onnx`` (model card ``amfst_cv/models/tiny_stereo.md``).
    config : OnnxDisparityConfig, optional

    Raises
    ------
    InputError
        Missing or unloadable file, or a model that does not fit the ``stereo`` contract.
    MissingDependencyError
        A requested execution provider is absent.
    """

    name = "onnx"
    config_class = OnnxDisparityConfig

    def __init__(self, model_path: str | Path | None = None, *, config: OnnxDisparityConfig | None = None) -> None:
        config = self._config_of(config)
        path = self._model_path(model_path, config, "model_path") or str(bundled_model("tiny-stereo"))
        self.config = config.replace(model_path=str(path))
        self._model_name = Path(path).name
        self.session, self.binding = self._open(path, config.session, STEREO)
        model_hw = self._fixed_size_hw(self.binding, self._model_name)
        if model_hw is not None and config.input_size_hw is not None and model_hw != config.input_size_hw:
            raise InputError(f"{self._model_name} has a fixed input size {model_hw} (HxW), "
                             f"but input_size_hw is {config.input_size_hw}")
        self.input_size_hw = model_hw or config.input_size_hw
        self._left = self.binding.inputs["left"]
        self._right = self.binding.inputs["right"]
        self._output = self.binding.outputs["disparity"]

    def compute(self, left_r: np.ndarray, right_r: np.ndarray) -> np.ndarray:
        """Left-view disparity of a rectified pair.

        Parameters
        ----------
        left_r, right_r : numpy.ndarray, shape (H, W, 3), uint8 BGR

        Returns
        -------
        numpy.ndarray, shape (H, W), float32, pixels (NaN invalid)
        """
        check_stereo_pair(left_r, right_r)
        h, w = left_r.shape[:2]
        pad = self.config.pad_multiple_px
        a = _onnx.rgb_tensor(left_r, size_hw=self.input_size_hw, pad_multiple=pad)
        b = _onnx.rgb_tensor(right_r, size_hw=self.input_size_hw, pad_multiple=pad)
        out = self.session.run([self._output], {self._left: a, self._right: b})[0]
        h_in, w_in = a.shape[2:]
        if out.ndim != 4 or out.shape[0] != 1 or out.shape[2:] != (h_in, w_in) or out.shape[1] not in (1, 2):
            raise InputError(f"{self._model_name} returned {list(out.shape)} for input {list(a.shape)}; the stereo "
                             f"contract needs [1,2,{h_in},{w_in}] (flow) or [1,1,{h_in},{w_in}] (disparity)")
        kind = self.config.output_kind
        if kind == "auto":
            kind = "flow" if out.shape[1] == 2 else "disparity"
        elif kind == "flow" and out.shape[1] != 2:
            raise InputError(f"{self._model_name}: output_kind='flow' needs a 2-channel output, got {out.shape[1]}")
        negate = kind == "flow" or self.config.sign == "negate"
        disp = (-out[0, 0] if negate else out[0, 0]).astype(np.float32)
        finite = disp[np.isfinite(disp)]
        if finite.size and np.mean(finite < 0) > WRONG_SIGN_SHARE and np.median(finite) < -WRONG_SIGN_MEDIAN_PX:
            other = "as-is" if self.config.sign == "negate" else "negate"
            raise InputError(f"{self._model_name}: {100 * np.mean(finite < 0):.0f} % of the disparities are negative "
                             f"(median {np.median(finite):.1f} px), so every one would be invalid; this export "
                             f"gives the other sign: set sign = \"{other}\" in [disparity_config]"
                             + (" (RAFT-Stereo exports need negate)" if other == "negate" else ""))
        if self.input_size_hw is None:
            disp = np.ascontiguousarray(disp[:h, :w])
        else:
            disp = cv.resize(disp, (w, h), interpolation=cv.INTER_LINEAR) * np.float32(w / w_in)
        disp[~(np.isfinite(disp) & (disp >= self.config.min_disparity_px))] = np.nan
        if self.config.speckle_window_px:
            disp = filter_speckles(disp, window_px=self.config.speckle_window_px,
                                   range_px=self.config.speckle_range_px)
        return disp
