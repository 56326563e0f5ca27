"""Tiny ONNX graphs with the real plug-in signatures (SPEC 4.8), built with ``onnx.helper``.

No weights can be downloaded, so every ONNX test runs these graphs for real
through onnxruntime. Each builder returns an ``onnx.ModelProto`` whose inputs
and outputs have the names, ranks, dtypes and dynamic dims of the public
models, and whose numbers are known in closed form:

- :func:`dense_flow_model`: RAFT-style, ``image1, image2 [1,3,H,W]`` ->
  flow ``[1,2,H,W]``, an affine field of the model-input pixel grid
  ``u = a0 + ax x + ay y``, ``v = b0 + bx x + by y`` (plus optional terms
  that prove RGB order and the 0-255 range, or add the images' centroid
  motion so that trackers can run on it); optionally fails unless H and W
  are multiples of 8, optionally has a fixed input size, optionally returns
  a list of outputs ending with the flow.
- :func:`sparse_encoder_model` / :func:`sparse_points_model`: SENDD-like;
  the encoder average-pools the image at strides 2 and 4 (``feat_s2``,
  ``feat_s4``); the point graph shifts every point by the motion of the
  intensity centroid between the two frames' feature maps,
  ``d = mean_s s (c_dst,s - c_src,s)``, exact for a translated pattern on a
  black background.
- :func:`stereo_flow_model`: a flow graph with ``u = -disparity`` (or an
  explicit disparity output).
- :func:`sam2_encoder_model` / :func:`sam2_decoder_model`: samexporter
  layout; the decoder's mask logits are ``radius^2 - d^2`` (1024-space pixels,
  on the 256x256 low-res grid whose cell j is centred at ``4 j + 1.5``)
  around the first point of each label set, plus ``has_mask_input *
  mask_input``; ``iou_predictions`` are fixed, decreasing per mask.
- :func:`signature_model`: any signature, outputs filled with zeros; for
  wrong-signature tests.

Use :func:`save` to write a model (it runs ``onnx.checker`` first).
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

__all__ = ["OPSET", "save", "dense_flow_model", "sparse_encoder_model", "sparse_points_model",
           "stereo_flow_model", "sam2_encoder_model", "sam2_decoder_model", "signature_model"]

OPSET = 17
IR_VERSION = 8

_DTYPES = {"float32": TensorProto.FLOAT, "float64": TensorProto.DOUBLE, "int64": TensorProto.INT64,
           "int32": TensorProto.INT32, "uint8": TensorProto.UINT8, "bool": TensorProto.BOOL,
           "float16": TensorProto.FLOAT16}


def save(model: onnx.ModelProto, path: str | Path) -> Path:
    """Check ``model`` with ``onnx.checker`` and write it to ``path``; returns the path."""
    onnx.checker.check_model(model)
    path = Path(path)
    onnx.save(model, str(path))
    return path


class _Graph:
    """Accumulates nodes and initializers with generated names."""

    def __init__(self) -> None:
        self.nodes: list[onnx.NodeProto] = []
        self.inits: list[onnx.TensorProto] = []
        self._n = 0

    def _name(self, stem: str) -> str:
        self._n += 1
        return f"{stem}_{self._n}"

    def const(self, value, dtype=np.float32) -> str:
        name = self._name("c")
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    def op(self, op_type: str, *inputs: str, out: str | None = None, **attrs) -> str:
        name = out or self._name(op_type.lower())
        self.nodes.append(helper.make_node(op_type, list(inputs), [name], **attrs))
        return name

    def model(self, inputs: Sequence[onnx.ValueInfoProto], outputs: Sequence[onnx.ValueInfoProto],
              name: str) -> onnx.ModelProto:
        graph = helper.make_graph(self.nodes, name, list(inputs), list(outputs), initializer=self.inits)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                                  producer_name="amfst_cv tests")
        model.ir_version = IR_VERSION
        return model

    # -- helpers -------------------------------------------------------------------------
    def dim(self, tensor: str, axis: int) -> str:
        """Size of ``tensor`` on ``axis`` as an int64 ``[1]`` tensor."""
        return self.op("Gather", self.op("Shape", tensor), self.const([axis], np.int64), axis=0)

    def grid(self, tensor: str, h_axis: int, w_axis: int) -> tuple[str, str]:
        """Pixel coordinates of ``tensor``'s (h, w) axes: xs ``[W]`` and ys ``[H, 1]`` float32."""
        one = self.const(1, np.int64)
        zero = self.const(0, np.int64)
        h = self.op("Squeeze", self.dim(tensor, h_axis), self.const([0], np.int64))
        w = self.op("Squeeze", self.dim(tensor, w_axis), self.const([0], np.int64))
        xs = self.op("Cast", self.op("Range", zero, w, one), to=TensorProto.FLOAT)
        ys = self.op("Cast", self.op("Range", zero, h, one), to=TensorProto.FLOAT)
        ys = self.op("Unsqueeze", ys, self.const([1], np.int64))
        return xs, ys

    def centroid(self, image: str) -> str:
        """Intensity centroid ``(cx, cy)`` ``[2]`` of a ``[1,C,H,W]`` tensor, pixels."""
        m = self.op("ReduceSum", image, self.const([0, 1], np.int64), keepdims=0)  # [H, W]
        xs, ys = self.grid(m, 0, 1)
        total = self.op("ReduceSum", m, keepdims=0)
        cx = self.op("Div", self.op("ReduceSum", self.op("Mul", m, xs), keepdims=0), total)
        cy = self.op("Div", self.op("ReduceSum", self.op("Mul", m, ys), keepdims=0), total)
        unsq = self.const([0], np.int64)
        return self.op("Concat", self.op("Unsqueeze", cx, unsq), self.op("Unsqueeze", cy, unsq), axis=0)

    def affine(self, xs: str, ys: str, coeffs: Sequence[float]) -> str:
        """``c0 + cx * xs + cy * ys`` as ``[H, W]``."""
        c0, cx, cy = (float(c) for c in coeffs)
        term = self.op("Add", self.op("Mul", xs, self.const(cx)), self.op("Mul", ys, self.const(cy)))
        return self.op("Add", term, self.const(c0))

    def as_float(self, tensor: str, dtype: str) -> str:
        return tensor if dtype == "float32" else self.op("Cast", tensor, to=TensorProto.FLOAT)

    def zero_of(self, tensor: str) -> str:
        """A float32 scalar 0 that depends on ``tensor`` (so the input is really consumed)."""
        s = self.op("ReduceSum", self.as_float(tensor, "other"), keepdims=0)
        return self.op("Mul", s, self.const(0.0))


def _vi(name: str, dtype: str, shape: Sequence) -> onnx.ValueInfoProto:
    return helper.make_tensor_value_info(name, _DTYPES[dtype], list(shape))


def dense_flow_model(*, u: Sequence[float] = (0.0, 0.0, 0.0), v: Sequence[float] = (0.0, 0.0, 0.0),
                     u_per_red: float = 0.0, fixed_hw: tuple[int, int] | None = None, multiple: int | None = 8,
                     input_names: tuple[str, str] = ("image1", "image2"), input_dtype: str = "float32",
                     output_name: str = "flow", extra_outputs: int = 0,
                     centroid_shift: bool = False) -> onnx.ModelProto:
    """RAFT-style dense flow graph with a known affine flow.

    Parameters
    ----------
    u, v : (c0, cx, cy)
        Flow components in model-input pixels, ``u(x, y) = c0 + cx x + cy y``
        on the model's input grid (pixel centres at integers).
    u_per_red : float
        Adds ``u_per_red * mean(image1[:, 0]) / 255`` to ``u``: with a frame
        whose red channel is 255 everywhere the term is exactly ``u_per_red``;
        it is 0 if the plug-in feeds BGR or a 0-1 range.
    fixed_hw : (int, int), optional
        Fixed model input size ``(H_in, W_in)``; default dynamic ``H``, ``W``.
    multiple : int or None
        The graph fails (Reshape) unless H and W are multiples of this, like RAFT.
    input_names, input_dtype
        Signature knobs for wrong-signature variants.
    output_name : str
        Name of the flow output (the last output).
    extra_outputs : int
        Number of earlier outputs (``flow_iter0`` ...; half the flow) before the final flow.
    centroid_shift : bool
        Adds, everywhere, the motion of the intensity centroid from ``image1`` to
        ``image2``: a real image-dependent flow, exact for a pattern translated on
        black, that passes forward-backward checks (used to run the trackers).
    """
    g = _Graph()
    h, w = fixed_hw if fixed_hw is not None else ("H", "W")
    im1, im2 = input_names
    a = g.as_float(im1, input_dtype)
    b = g.as_float(im2, input_dtype)
    xs, ys = g.grid(a, 2, 3)
    unsq = g.const([0, 1], np.int64)
    fu = g.op("Unsqueeze", g.affine(xs, ys, u), unsq)
    fv = g.op("Unsqueeze", g.affine(xs, ys, v), unsq)
    if u_per_red:
        red = g.op("Slice", a, g.const([0], np.int64), g.const([1], np.int64), g.const([1], np.int64))
        mean_red = g.op("ReduceMean", red, axes=[1, 2, 3], keepdims=1)  # [1,1,1,1]
        fu = g.op("Add", fu, g.op("Mul", mean_red, g.const(u_per_red / 255.0)))
    flow = g.op("Concat", fu, fv, axis=1)
    if centroid_shift:
        c1, c2 = g.centroid(a), g.centroid(b)
        shift = g.op("Reshape", g.op("Sub", c2, c1), g.const([1, 2, 1, 1], np.int64))
        flow = g.op("Add", flow, shift)
    # Both images must be consumed; with ``multiple`` they are reshaped into 8x8 blocks,
    # which fails at run time unless H and W are multiples of 8 (as RAFT's correlation pyramid does).
    for img in (a, b):
        if multiple:
            m = g.const([multiple], np.int64)
            hb = g.op("Div", g.dim(img, 2), m)
            wb = g.op("Div", g.dim(img, 3), m)
            shape = g.op("Concat", g.const([1, 3], np.int64), hb, m, wb, m, axis=0)
            img = g.op("Reshape", img, shape)
        flow = g.op("Add", flow, g.zero_of(img))
    outputs = []
    for k in range(extra_outputs):
        name = f"flow_iter{k}"
        g.op("Mul", flow, g.const(0.5), out=name)
        outputs.append(_vi(name, "float32", [1, 2, h, w]))
    g.op("Identity", flow, out=output_name)
    outputs.append(_vi(output_name, "float32", [1, 2, h, w]))
    inputs = [_vi(im1, input_dtype, [1, 3, h, w]), _vi(im2, input_dtype, [1, 3, h, w])]
    return g.model(inputs, outputs, "tiny_dense_flow")


def stereo_flow_model(*, disparity: Sequence[float] = (4.0, 0.0, 0.0), output: str = "flow",
                      input_names: tuple[str, str] = ("image1", "image2"), fixed_hw: tuple[int, int] | None = None,
                      multiple: int | None = 8) -> onnx.ModelProto:
    """Stereo graph with known disparity ``d = d0 + dx x + dy y`` (left-image pixels).

    ``output="flow"``: a dense-flow graph (left -> right) with ``u = -d``, ``v = 0``, output ``flow [1,2,H,W]``.
    ``output="disparity"``: RAFT-Stereo/CREStereo style single output ``disparity [1,1,H,W]`` equal to ``d``.
    """
    if output == "flow":
        return dense_flow_model(u=tuple(-float(c) for c in disparity), v=(0.0, 0.0, 0.0), fixed_hw=fixed_hw,
                                multiple=multiple, input_names=input_names)
    if output != "disparity":
        raise ValueError(f"output must be 'flow' or 'disparity', got {output!r}")
    g = _Graph()
    h, w = fixed_hw if fixed_hw is not None else ("H", "W")
    left, right = input_names
    xs, ys = g.grid(left, 2, 3)
    d = g.op("Unsqueeze", g.affine(xs, ys, disparity), g.const([0, 1], np.int64))
    d = g.op("Add", d, g.zero_of(left))
    g.op("Add", d, g.zero_of(right), out="disparity")
    return g.model([_vi(left, "float32", [1, 3, h, w]), _vi(right, "float32", [1, 3, h, w])],
                   [_vi("disparity", "float32", [1, 1, h, w])], "tiny_stereo")


def sparse_encoder_model(*, strides: Sequence[int] = (2, 4), input_name: str = "image",
                         input_dtype: str = "float32", input_rank: int = 4,
                         fixed_hw: tuple[int, int] | None = None) -> onnx.ModelProto:
    """SENDD-like encoder: ``image [1,3,H,W]`` -> ``feat_s<s> [1,3,H/s,W/s]`` (average pools) per stride.

    ``fixed_hw`` fixes the input size; ``input_rank=3`` / ``input_dtype`` give wrong-signature variants.
    """
    g = _Graph()
    x = g.as_float(input_name, input_dtype)
    h, w = fixed_hw if fixed_hw is not None else ("H", "W")
    if input_rank == 3:
        x = g.op("Unsqueeze", x, g.const([0], np.int64))
        in_shape = [3, h, w]
    else:
        in_shape = [1, 3, h, w]
    outputs = []
    for s in strides:
        name = f"feat_s{s}"
        g.op("AveragePool", x, out=name, kernel_shape=[s, s], strides=[s, s])
        outputs.append(_vi(name, "float32", [1, 3, f"H{s}", f"W{s}"]))
    return g.model([_vi(input_name, input_dtype, in_shape)], outputs, "tiny_sparse_encoder")


def sparse_points_model(*, strides: Sequence[int] = (2, 4), confidence: bool = True,
                        bias_xy: Sequence[float] = (0.0, 0.0), points_name: str = "src_points",
                        points_dtype: str = "float32", output_name: str = "dst_points",
                        drop_dst: Sequence[int] = (), confidence_value: float = 1.0) -> onnx.ModelProto:
    """SENDD-like point graph for :func:`sparse_encoder_model`'s features.

    Inputs ``src_feat_s<s>``, ``dst_feat_s<s>`` ``[1,3,h,w]`` for each stride and
    ``src_points [N,2]``; outputs ``dst_points = src_points + d + bias_xy`` with
    ``d = mean_s s (c_dst,s - c_src,s)`` (``c`` the intensity centroid of a
    feature map, in feature-map pixels) and, if ``confidence``, ``confidence [N]`` = ``confidence_value``.
    ``drop_dst`` lists strides whose ``dst_`` input is left out (wrong-signature variant).
    """
    g = _Graph()
    inputs = []
    shifts = []
    for s in strides:
        feats = {}
        for side in ("src", "dst"):
            name = f"{side}_feat_s{s}"
            if side == "dst" and s in drop_dst:
                continue
            inputs.append(_vi(name, "float32", [1, 3, f"h{s}", f"w{s}"]))
            feats[side] = g.centroid(name)
        if "dst" in feats:
            shifts.append(g.op("Mul", g.op("Sub", feats["dst"], feats["src"]), g.const(float(s))))
    shift = shifts[0]
    for extra in shifts[1:]:
        shift = g.op("Add", shift, extra)
    shift = g.op("Div", shift, g.const(float(len(shifts))))
    shift = g.op("Add", shift, g.const(np.asarray(bias_xy, np.float32)))
    pts = g.as_float(points_name, points_dtype)
    g.op("Add", pts, g.op("Unsqueeze", shift, g.const([0], np.int64)), out=output_name)
    inputs.append(_vi(points_name, points_dtype, ["N", 2]))
    outputs = [_vi(output_name, "float32", ["N", 2])]
    if confidence:
        zeros = g.op("ReduceSum", g.op("Mul", pts, g.const(0.0)), g.const([1], np.int64), keepdims=0)
        g.op("Add", zeros, g.const(float(confidence_value)), out="confidence")
        outputs.append(_vi("confidence", "float32", ["N"]))
    return g.model(inputs, outputs, "tiny_sparse_points")


SAM2_FEATURES = {"high_res_feats_0": (32, 4), "high_res_feats_1": (64, 8), "image_embed": (256, 16)}


def sam2_encoder_model(*, size: int = 1024, input_name: str = "image", singular_names: bool = False,
                       outputs: Sequence[str] = ("high_res_feats_0", "high_res_feats_1", "image_embed")
                       ) -> onnx.ModelProto:
    """samexporter SAM2 encoder: ``image [1,3,size,size]`` float32 ->
    ``high_res_feats_0 [1,32,size/4,size/4]``, ``high_res_feats_1 [1,64,size/8,size/8]``,
    ``image_embed [1,256,size/16,size/16]`` (channel means of average pools).

    ``singular_names`` renames ``high_res_feats_k`` to the alias ``high_res_feat_k``;
    ``outputs`` may drop some (wrong-signature variant); ``size`` other than 1024 is a wrong variant.
    """
    g = _Graph()
    outs = []
    for name in outputs:
        channels, stride = SAM2_FEATURES[name]
        pooled = g.op("AveragePool", input_name, kernel_shape=[stride, stride], strides=[stride, stride])
        weight = g.const(np.full((channels, 3, 1, 1), 1.0 / 3.0, np.float32))
        out = name.replace("feats", "feat") if singular_names else name
        g.op("Conv", pooled, weight, out=out)
        outs.append(_vi(out, "float32", [1, channels, size // stride, size // stride]))
    return g.model([_vi(input_name, "float32", [1, 3, size, size])], outs, "tiny_sam2_encoder")


def sam2_decoder_model(*, radius_px: float = 100.0, num_masks: int = 3, singular_names: bool = False,
                       labels_dtype: str = "float32", orig_im_size: bool = False,
                       coords_rank: int = 3, drop: Sequence[str] = ()) -> onnx.ModelProto:
    """samexporter SAM2 decoder with a known mask.

    Inputs: ``image_embed [1,256,64,64]``, ``high_res_feats_0 [1,32,256,256]``,
    ``high_res_feats_1 [1,64,128,128]``, ``point_coords [L,N,2]`` (1024-space),
    ``point_labels [L,N]``, ``mask_input [L,1,256,256]``, ``has_mask_input [L]``
    (and ``orig_im_size [2]`` float32 when asked).
    Outputs: ``masks [L,num_masks,256,256]`` logits ``radius_px^2 - d^2`` around
    each label set's first point, in 1024-space pixels, ``+ has_mask_input * mask_input``
    (with ``orig_im_size``: resized to ``[L,num_masks,H0,W0]``, SAM1-style);
    ``iou_predictions [L,num_masks]`` = 0.9, 0.8, ... (mask 0 is the best).

    Variants: ``singular_names`` (``high_res_feat_k``), ``labels_dtype="int64"``,
    ``coords_rank=2`` (wrong), ``drop`` input names left out (wrong).
    """
    g = _Graph()
    hr0 = "high_res_feat_0" if singular_names else "high_res_feats_0"
    hr1 = "high_res_feat_1" if singular_names else "high_res_feats_1"
    specs = [("image_embed", "float32", [1, 256, 64, 64]), (hr0, "float32", [1, 32, 256, 256]),
             (hr1, "float32", [1, 64, 128, 128]),
             ("point_coords", "float32", ["L", "N", 2] if coords_rank == 3 else ["N", 2]),
             ("point_labels", labels_dtype, ["L", "N"]), ("mask_input", "float32", ["L", 1, 256, 256]),
             ("has_mask_input", "float32", ["L"])]
    if orig_im_size:
        specs.append(("orig_im_size", "float32", [2]))
    specs = [s for s in specs if s[0] not in drop]
    names = {s[0] for s in specs}
    coords = "point_coords"
    if coords_rank == 2:
        coords = g.op("Unsqueeze", coords, g.const([0], np.int64))
    # first point of each label set: [L, 1, 2] -> px, py [L, 1, 1]
    first = g.op("Slice", coords, g.const([0], np.int64), g.const([1], np.int64), g.const([1], np.int64))
    px = g.op("Unsqueeze", g.op("Slice", first, g.const([0], np.int64), g.const([1], np.int64),
                                g.const([2], np.int64)), g.const([3], np.int64))  # [L,1,1,1]
    py = g.op("Unsqueeze", g.op("Slice", first, g.const([1], np.int64), g.const([2], np.int64),
                                g.const([2], np.int64)), g.const([3], np.int64))
    cells = g.const(np.arange(256, dtype=np.float32) * 4.0 + 1.5)  # low-res cell centres, 1024-space
    dx = g.op("Sub", g.op("Reshape", cells, g.const([1, 1, 1, 256], np.int64)), px)  # [L,1,1,256]
    dy = g.op("Sub", g.op("Reshape", cells, g.const([1, 1, 256, 1], np.int64)), py)  # [L,1,256,1]
    d2 = g.op("Add", g.op("Mul", dx, dx), g.op("Mul", dy, dy))  # [L,1,256,256]
    logits = g.op("Sub", g.const(float(radius_px) ** 2), d2)
    if "mask_input" in names and "has_mask_input" in names:
        has = g.op("Reshape", "has_mask_input", g.const([-1, 1, 1, 1], np.int64))
        logits = g.op("Add", logits, g.op("Mul", "mask_input", has))
    for other in ("image_embed", hr0, hr1, "point_labels"):
        if other in names:
            logits = g.op("Add", logits, g.zero_of(other))
    masks = g.op("Concat", *([logits] * num_masks), axis=1)  # [L, M, 256, 256]
    mask_shape: list = ["L", num_masks, 256, 256]
    if orig_im_size:
        size = g.op("Cast", "orig_im_size", to=TensorProto.INT64)
        lead = g.op("Slice", g.op("Shape", masks), g.const([0], np.int64), g.const([2], np.int64))
        sizes = g.op("Concat", lead, size, axis=0)
        masks = g.op("Resize", masks, "", "", sizes, mode="linear")
        mask_shape = ["L", num_masks, "H0", "W0"]
    g.op("Identity", masks, out="masks")
    # iou_predictions [L, M]: 0.9 - 0.1 m, broadcast over L via the first point's x * 0
    ious = g.const(np.asarray([0.9 - 0.1 * m for m in range(num_masks)], np.float32).reshape(1, num_masks))
    lzero = g.op("Mul", g.op("Reshape", px, g.const([-1, 1], np.int64)), g.const(0.0))
    g.op("Add", ious, lzero, out="iou_predictions")
    inputs = [_vi(n, dt, shape) for n, dt, shape in specs]
    outputs = [_vi("masks", "float32", mask_shape), _vi("iou_predictions", "float32", ["L", num_masks])]
    return g.model(inputs, outputs, "tiny_sam2_decoder")


def signature_model(inputs: Sequence[tuple[str, str, Sequence]], outputs: Sequence[tuple[str, str, Sequence]]
                    ) -> onnx.ModelProto:
    """A graph with an arbitrary signature: ``(name, dtype, shape)`` triples; outputs are zeros.

    Symbolic output dims (str) are 1 at run time. Every input is consumed.
    """
    g = _Graph()
    zero = g.const(0.0)
    for name, dtype, _ in inputs:
        zero = g.op("Add", zero, g.zero_of(name) if dtype != "bool" else g.const(0.0))
    outs = []
    for name, dtype, shape in outputs:
        dims = [d if isinstance(d, int) else 1 for d in shape]
        filled = g.op("Expand", zero, g.const(dims, np.int64))
        g.op("Cast", filled, out=name, to=_DTYPES[dtype])
        outs.append(_vi(name, dtype, shape))
    return g.model([_vi(n, dt, s) for n, dt, s in inputs], outs, "tiny_signature")
