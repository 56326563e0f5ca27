"""SAM2 instrument segmentation from user-supplied ONNX files (``sam2-onnx``; samexporter layout).

SAM2 (Ravi et al., "SAM 2: Segment Anything in Images and Videos", 2024)
splits into an image encoder, run once per frame, and a light prompt decoder.
The samexporter export (github.com/vietanhdev/samexporter) gives two files;
nothing is downloaded here, the user supplies both. Contracts (SPEC 4.8;
``amfst model check FILE --kind sam2-encoder|sam2-decoder``):

encoder
    input ``image [1,3,1024,1024]`` float32: the frame as RGB / 255,
    normalised with the ImageNet mean (0.485, 0.456, 0.406) and std
    (0.229, 0.224, 0.225), resized to the square without keeping the aspect
    ratio; outputs ``high_res_feats_0 [1,32,256,256]``,
    ``high_res_feats_1 [1,64,128,128]``, ``image_embed [1,256,64,64]``.
decoder
    inputs ``image_embed``, ``high_res_feats_0``, ``high_res_feats_1`` (from
    the encoder), ``point_coords [L,N,2]`` (1024-space pixels),
    ``point_labels [L,N]`` (1 = instrument, 0 = background; float32, or
    int64/int32 in some exports), ``mask_input [L,1,256,256]`` (low-res mask
    logits of a previous prediction), ``has_mask_input [L]`` and, in some
    exports, ``orig_im_size [2]``; outputs ``masks [L,M,h,w]`` (logits,
    instrument where > 0; 256x256 or the original size) and
    ``iou_predictions [L,M]``. The mask with the highest predicted IoU is used.

Inputs and outputs are bound by name with aliases (``high_res_feat_0``,
``image_embeddings``, ...), and shapes and dtypes are read from the session;
a model that does not fit raises an error naming the expected tensors.

Prompting over a video (the paper's pipeline)
----------------------------------------------
Frame 0 is prompted with the K-medoids points of the near pixels
(:func:`~amfst_cv.segmentation.prompts.depth_prompts`; positive and optional
negative). Each following frame is re-prompted from the previous mask: the
``reprompt_points`` K-medoids centres of its pixels as positive points, and
its low-res logits as ``mask_input`` (``has_mask_input = 1``). Point
coordinates map to the 1024 square with cv.resize's pixel-centre convention,
``x' = (x + 0.5) 1024 / W - 0.5``. When the mask is lost (empty) and depth
is given, the segmenter re-acquires from the near pixels of that frame's
depth with the frame-0 threshold (``reacquire_from_depth``); otherwise the
mask stays empty until the next ``init``.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2 as cv
import numpy as np

from .. import onnx as _onnx
from .._validate import as_points_xy, check_frame
from ..config import Config
from ..errors import InputError
from .base import SEGMENTERS, check_depth, check_flow
from .prompts import PromptConfig, Prompts, depth_prompts, mask_prompts

__all__ = ["SAM2Config", "SAM2ONNXSegmenter", "SAM2_ENCODER", "SAM2_DECODER", "encoder_input"]

SAM2_SIZE = 1024
LOW_RES = 256
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)

_HR0 = ("high_res_feat_0", "high_res_feats0", "high_res_features_0")
_HR1 = ("high_res_feat_1", "high_res_feats1", "high_res_features_1")
_EMB = ("image_embeddings", "image_embedding", "image_embeds")

SAM2_ENCODER = _onnx.register_contract(_onnx.ModelContract(
    kind="sam2-encoder",
    inputs=(_onnx.TensorSpec("image", (1, 3, SAM2_SIZE, SAM2_SIZE), "float32", aliases=("input_image", "images"),
                             fill=(-2.0, 2.0), doc="RGB / 255, ImageNet-normalised, square-resized"),),
    outputs=(
        _onnx.TensorSpec("high_res_feats_0", (1, 32, 256, 256), "float32", aliases=_HR0),
        _onnx.TensorSpec("high_res_feats_1", (1, 64, 128, 128), "float32", aliases=_HR1),
        _onnx.TensorSpec("image_embed", (1, 256, 64, 64), "float32", aliases=_EMB),
    ),
    min_outputs=3,
    description="SAM2 image encoder (samexporter): image [1,3,1024,1024] -> high_res_feats_0 [1,32,256,256], "
                "high_res_feats_1 [1,64,128,128], image_embed [1,256,64,64]",
))

SAM2_DECODER = _onnx.register_contract(_onnx.ModelContract(
    kind="sam2-decoder",
    inputs=(
        _onnx.TensorSpec("image_embed", (1, 256, 64, 64), "float32", aliases=_EMB),
        _onnx.TensorSpec("high_res_feats_0", (1, 32, 256, 256), "float32", aliases=_HR0),
        _onnx.TensorSpec("high_res_feats_1", (1, 64, 128, 128), "float32", aliases=_HR1),
        _onnx.TensorSpec("point_coords", ("L", "N", 2), "float32", fill=(0.0, 1023.0),
                         doc="prompt points, 1024-space pixels"),
        _onnx.TensorSpec("point_labels", ("L", "N"), ("float32", "int64", "int32"), fill=(0.0, 1.0),
                         doc="1 = foreground, 0 = background"),
        _onnx.TensorSpec("mask_input", ("L", 1, LOW_RES, LOW_RES), "float32", fill=(-1.0, 1.0)),
        _onnx.TensorSpec("has_mask_input", ("L",), "float32", fill=(0.0, 1.0)),
        _onnx.TensorSpec("orig_im_size", (2,), ("float32", "int64", "int32"), optional=True, fill=(64.0, 64.0)),
    ),
    outputs=(
        _onnx.TensorSpec("masks", ("L", "M", "Hm", "Wm"), "float32", doc="mask logits"),
        _onnx.TensorSpec("iou_predictions", ("L", "M"), "float32", aliases=("iou_prediction", "scores")),
    ),
    min_outputs=2,
    description="SAM2 prompt decoder (samexporter): image_embed, high_res_feats_0/1, point_coords [L,N,2], "
                "point_labels [L,N], mask_input [L,1,256,256], has_mask_input [L] (, orig_im_size [2]) -> "
                "masks [L,M,h,w] logits, iou_predictions [L,M]",
    dry_dims={"L": 1, "N": 2},
))


def encoder_input(frame_bgr: np.ndarray) -> np.ndarray:
    """The SAM2 encoder input of a frame.

    Parameters
    ----------
    frame_bgr : numpy.ndarray, shape (H, W, 3), uint8

    Returns
    -------
    numpy.ndarray, shape (1, 3, 1024, 1024), float32
        RGB / 255, ``(v - mean) / std`` per channel (ImageNet), square-resized.
    """
    rgb = cv.cvtColor(frame_bgr, cv.COLOR_BGR2RGB)
    shrink = rgb.shape[0] > SAM2_SIZE or rgb.shape[1] > SAM2_SIZE
    rgb = cv.resize(rgb, (SAM2_SIZE, SAM2_SIZE), interpolation=cv.INTER_AREA if shrink else cv.INTER_LINEAR)
    x = (rgb.astype(np.float32) / np.float32(255.0) - IMAGENET_MEAN) / IMAGENET_STD
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None], dtype=np.float32)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SAM2Config(Config):
    """Parameters of :class:`SAM2ONNXSegmenter`.

    Attributes
    ----------
    encoder_path, decoder_path : str or None
        The two ``.onnx`` files (or give them to the constructor).
    session : SessionConfig
        Execution providers, threads, graph optimisation (both sessions).
    reprompt_points : int
        Positive points taken from the previous mask (K-medoids) on each frame after the first.
    use_mask_input : bool
        Feed the previous low-res logits as ``mask_input``.
    mask_threshold : float
        Logit above which a pixel is instrument.
    reacquire_from_depth : bool
        When the mask is lost and depth is given, prompt from the near pixels again.
    prompt : PromptConfig
        K-medoids settings (subsample size, seed) and, for re-acquisition, the depth rules.
    """

    encoder_path: str | None = None
    decoder_path: str | None = None
    session: _onnx.SessionConfig = dataclasses.field(default_factory=_onnx.SessionConfig)
    reprompt_points: int = 3
    use_mask_input: bool = True
    mask_threshold: float = 0.0
    reacquire_from_depth: bool = True
    prompt: PromptConfig = dataclasses.field(default_factory=PromptConfig)

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("encoder_path", "decoder_path"):
            value = getattr(self, name)
            if value is not None:
                if not isinstance(value, (str, Path)) or not str(value):
                    raise ValueError(f"{owner}.{name} must be a path, got {value!r}")
                object.__setattr__(self, name, str(value))
        if isinstance(self.session, dict):
            object.__setattr__(self, "session", _onnx.SessionConfig.from_dict(self.session))
        if not isinstance(self.session, _onnx.SessionConfig):
            raise ValueError(f"{owner}.session must be a SessionConfig, got {type(self.session).__name__}")
        if isinstance(self.prompt, dict):
            object.__setattr__(self, "prompt", PromptConfig.from_dict(self.prompt))
        if not isinstance(self.prompt, PromptConfig):
            raise ValueError(f"{owner}.prompt must be a PromptConfig, got {type(self.prompt).__name__}")
        if isinstance(self.reprompt_points, bool) or not isinstance(self.reprompt_points, int) \
                or self.reprompt_points < 1:
            raise ValueError(f"{owner}.reprompt_points must be an int >= 1, got {self.reprompt_points!r}")
        if not math.isfinite(self.mask_threshold):
            raise ValueError(f"{owner}.mask_threshold must be finite, got {self.mask_threshold!r}")


@SEGMENTERS.register("sam2-onnx")
class SAM2ONNXSegmenter(_onnx.OnnxPlugin):
    """SAM2 encoder + decoder ONNX files, prompted from depth on frame 0, then from the previous mask.

    Parameters
    ----------
    encoder_path, decoder_path : str or pathlib.Path, optional
        The model files (or ``config.encoder_path`` / ``config.decoder_path``).
    config : SAM2Config, optional

    Raises
    ------
    InputError
        Missing files, or a model that does not fit its contract (the message
        names the expected inputs and outputs).
    """

    name = "sam2-onnx"
    config_class = SAM2Config
    #: The first mask needs prompt points (from stereo depth): callers refuse mono input without them.
    needs_prompts = True

    def __init__(self, encoder_path: str | Path | None = None, decoder_path: str | Path | None = None, *,
                 config: SAM2Config | None = None) -> None:
        config = self._config_of(config)
        enc = self._model_path(encoder_path, config, "encoder_path")
        dec = self._model_path(decoder_path, config, "decoder_path")
        if enc is None or dec is None:
            raise InputError("the sam2-onnx segmenter needs the user's SAM2 encoder and decoder .onnx files "
                             "(samexporter layout): set encoder_path and decoder_path")
        self.config = config.replace(encoder_path=str(enc), decoder_path=str(dec))
        self.encoder, self.encoder_binding = self._open(str(enc), config.session, SAM2_ENCODER)
        self.decoder, self.decoder_binding = self._open(str(dec), config.session, SAM2_DECODER)
        types = {i.name: i.dtype for i in _onnx.describe_inputs(self.decoder)}
        self._label_dtype = np.dtype(types[self.decoder_binding.inputs["point_labels"]])
        size_name = self.decoder_binding.inputs.get("orig_im_size")
        self._size_dtype = np.dtype(types[size_name]) if size_name else None
        self._enc_out = [self.encoder_binding.outputs[k] for k in ("image_embed", "high_res_feats_0",
                                                                    "high_res_feats_1")]
        self.model_runs = 0
        self.reset()

    def reset(self) -> None:
        """Forget the sequence (previous mask and logits, frame-0 threshold)."""
        self._prev_mask: np.ndarray | None = None
        self._prev_logits: np.ndarray | None = None
        self._threshold_mm = float("nan")
        self._shape_hw: tuple[int, int] | None = None

    # -- public ---------------------------------------------------------------------------------------------------
    def init(self, frame_bgr: np.ndarray, *, prompts=None, depth_mm: np.ndarray | None = None) -> np.ndarray:
        """Start a sequence: segment frame 0 from its prompts.

        Parameters
        ----------
        frame_bgr : numpy.ndarray, shape (H, W, 3), uint8
        prompts : Prompts or array_like (P, 2), optional
            Frame-0 prompts; an array is taken as positive points ``(x, y)``.
            Without prompts but with ``depth_mm``, prompts come from
            :func:`depth_prompts`; without both, the mask is empty.
        depth_mm : numpy.ndarray, shape (H, W), float32 mm, optional

        Returns
        -------
        numpy.ndarray, shape (H, W), bool
        """
        self.reset()
        frame_bgr = self._check(frame_bgr)
        h, w = frame_bgr.shape[:2]
        depth_mm = check_depth(depth_mm, (h, w))
        if prompts is None and depth_mm is not None:
            prompts = depth_prompts(depth_mm, config=self.config.prompt)
        if prompts is None:
            pts, labels = np.zeros((0, 2), np.float32), np.zeros(0, np.int64)
        elif isinstance(prompts, Prompts):
            pts, labels = prompts.points_and_labels()
            self._threshold_mm = prompts.threshold_mm
        else:
            pts = as_points_xy(prompts, "prompts", shape_hw=(h, w))
            labels = np.ones(len(pts), np.int64)
        return self._predict(frame_bgr, pts, labels, None)

    def segment(self, frame_bgr: np.ndarray, *, depth_mm: np.ndarray | None = None,
                prev_flow: np.ndarray | None = None) -> np.ndarray:
        """Segment the next frame, re-prompted from the previous mask (``prev_flow`` is not used).

        Returns
        -------
        numpy.ndarray, shape (H, W), bool
        """
        if self._shape_hw is None:
            return self.init(frame_bgr, depth_mm=depth_mm)
        frame_bgr = self._check(frame_bgr)
        h, w = frame_bgr.shape[:2]
        depth_mm = check_depth(depth_mm, (h, w))
        check_flow(prev_flow, (h, w))
        cfg = self.config
        logits = self._prev_logits if cfg.use_mask_input else None
        pts = np.zeros((0, 2), np.float32)
        if self._prev_mask is not None and self._prev_mask.any():
            pts = mask_prompts(self._prev_mask, cfg.reprompt_points, max_points=cfg.prompt.max_kmedoids_points,
                               seed=cfg.prompt.seed)
        elif depth_mm is not None and cfg.reacquire_from_depth and math.isfinite(self._threshold_mm):
            again = depth_prompts(depth_mm, config=cfg.prompt.replace(depth_max_mm=self._threshold_mm))
            pts = again.positive_xy
            logits = None
        return self._predict(frame_bgr, pts, np.ones(len(pts), np.int64), logits)

    # -- internals ------------------------------------------------------------------------------------------------
    def _check(self, frame_bgr: np.ndarray) -> np.ndarray:
        check_frame(frame_bgr, "frame_bgr")
        if frame_bgr.ndim != 3:
            raise ValueError(f"frame_bgr must be a BGR (H, W, 3) frame, got shape {frame_bgr.shape}")
        shape = frame_bgr.shape[:2]
        if self._shape_hw is not None and shape != self._shape_hw:
            raise ValueError(f"frame_bgr is {shape[1]}x{shape[0]}, but the sequence started at "
                             f"{self._shape_hw[1]}x{self._shape_hw[0]}")
        self._shape_hw = shape
        return frame_bgr

    def _predict(self, frame_bgr: np.ndarray, pts_xy: np.ndarray, labels: np.ndarray,
                 mask_logits: np.ndarray | None) -> np.ndarray:
        h, w = frame_bgr.shape[:2]
        if pts_xy.shape[0] == 0:
            # nothing to prompt with: no instrument known (documented; SAM2 without prompts is undefined)
            self._prev_mask = np.zeros((h, w), bool)
            self._prev_logits = None
            return self._prev_mask.copy()
        feats = self.encoder.run(self._enc_out, {self.encoder_binding.inputs["image"]: encoder_input(frame_bgr)})
        coords = _onnx.to_model_xy(pts_xy.astype(np.float32), (h, w), (SAM2_SIZE, SAM2_SIZE))
        names = self.decoder_binding.inputs
        feed = {
            names["image_embed"]: feats[0],
            names["high_res_feats_0"]: feats[1],
            names["high_res_feats_1"]: feats[2],
            names["point_coords"]: coords[None].astype(np.float32),
            names["point_labels"]: labels[None].astype(self._label_dtype),
            names["mask_input"]: (np.zeros((1, 1, LOW_RES, LOW_RES), np.float32) if mask_logits is None
                                  else mask_logits[None, None].astype(np.float32)),
            names["has_mask_input"]: np.array([0.0 if mask_logits is None else 1.0], np.float32),
        }
        if "orig_im_size" in names:
            feed[names["orig_im_size"]] = np.array([h, w], self._size_dtype)
        masks, ious = self.decoder.run([self.decoder_binding.outputs["masks"],
                                        self.decoder_binding.outputs["iou_predictions"]], feed)
        self.model_runs += 1
        if masks.ndim != 4 or masks.shape[0] != 1 or ious.shape != masks.shape[:2]:
            raise InputError(f"{Path(self.config.decoder_path).name} returned masks {list(masks.shape)} and "
                             f"iou_predictions {list(ious.shape)}; expected [1,M,h,w] and [1,M]")
        best = masks[0, int(np.argmax(ious[0]))].astype(np.float32)
        # low-res logits for the next frame's mask_input (exports that return full size are resized down)
        self._prev_logits = best if best.shape == (LOW_RES, LOW_RES) else cv.resize(
            best, (LOW_RES, LOW_RES), interpolation=cv.INTER_AREA)
        full = best if best.shape == (h, w) else cv.resize(best, (w, h), interpolation=cv.INTER_LINEAR)
        mask = full > self.config.mask_threshold
        self._prev_mask = mask
        return mask.copy()
