"""``amfst_cv.onnx``: onnxruntime sessions, model contracts, input binding, and the plug-ins' base class.

Learned plug-ins (RAFT-style dense flow, the SENDD-like sparse model, stereo,
SAM2) are model files the user supplies; nothing is downloaded. This module
gives every plug-in the same three pieces:

1. :func:`make_session` opens a model file as an ``onnxruntime.InferenceSession``
   with the execution providers, thread count and graph optimisation level of
   a :class:`SessionConfig`, and turns every failure into a one-line
   :class:`~amfst_cv.errors.InputError` (missing or unreadable file) or
   :class:`~amfst_cv.errors.MissingDependencyError` (provider absent from the
   installed onnxruntime build).
2. A *contract* (:class:`ModelContract`, a tuple of :class:`TensorSpec`) says
   what a kind of model must look like: input and output names (with
   aliases, because exporters disagree on names), ranks, dtypes and dims.
   Dims are fixed integers or symbolic names (``"H"``, ``"N"``); a symbolic
   name must take the same value wherever a model fixes it, so a model with a
   fixed ``image1 [1,3,440,1024]`` also fixes ``H = 440`` for ``image2``.
3. :func:`bind_model` reads the names, shapes and dtypes from the session,
   matches them to the contract and returns the map canonical name -> actual
   name, or raises an ``InputError`` naming what was expected and what the
   model has, e.g.::

       raft.onnx does not fit the dense-flow contract: expected inputs
       image1 [1,3,H,W] float32, image2 [1,3,H,W] float32; got inputs
       img [1,3,?,?] float32; problems: no input named image1 ...

Contracts are registered by kind in an open registry
(:func:`register_contract`, :func:`get_contract`, :func:`contract_kinds`) so
that ``amfst model check FILE --kind K`` can find every one of them. The flow
contracts (``dense-flow``, ``sparse-encoder``, ``sparse-points``) are defined
here; the stereo and SAM2 contracts register themselves from the modules
listed in :data:`CONTRACT_MODULES` (``amfst_cv.stereo.onnx_disparity``,
``amfst_cv.segmentation.sam2_onnx``), which :func:`load_contracts` imports.

References
----------
onnxruntime Python API, https://onnxruntime.ai/docs/api/python/api_summary.html

Layout: :mod:`.sessions` (1), :mod:`.contracts` (2, 3 and the contract
registry), :mod:`.tensors` (image and point tensors), :mod:`.plugin`
(:class:`OnnxPlugin`, the base of the four plug-ins: model paths, sessions
bound to their contracts, fixed input sizes).
"""
from __future__ import annotations

from .contracts import (CONTRACT_MODULES, DENSE_FLOW, SPARSE_ENCODER, SPARSE_POINTS, ModelBinding, ModelContract,
                        TensorInfo, TensorSpec, bind_model, check_run_outputs, contract_kinds, describe_inputs,
                        describe_outputs, dry_inputs, format_tensors, get_contract, load_contracts, register_contract)
from .plugin import OnnxPlugin, check_model_path
from .sessions import GRAPH_OPTIMIZATION_LEVELS, RUN_ERRORS, SessionConfig, make_session, provider_name, run_timed
from .tensors import from_model_xy, pad_amount, rgb_tensor, to_model_xy

__all__ = [
    "SessionConfig", "make_session", "provider_name", "run_timed", "RUN_ERRORS", "GRAPH_OPTIMIZATION_LEVELS",
    "TensorSpec", "TensorInfo", "ModelContract", "ModelBinding", "describe_inputs", "describe_outputs",
    "format_tensors", "bind_model", "register_contract", "get_contract", "contract_kinds", "load_contracts",
    "CONTRACT_MODULES", "dry_inputs", "check_run_outputs", "DENSE_FLOW", "SPARSE_ENCODER", "SPARSE_POINTS",
    "rgb_tensor", "pad_amount", "to_model_xy", "from_model_xy", "OnnxPlugin", "check_model_path",
]
