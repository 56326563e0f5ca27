"""Flow backends: per-frame features and point tracking between two frames.

Registered backends: ``lk`` (:class:`PyrLKFlow`), ``dis`` (:class:`DISFlow`);
learned ONNX plug-ins register themselves when their module is imported.
"""
from .base import FLOW_BACKENDS, FlowBackend, available_flows, build_flow, make_flow
from .dis import DISConfig, DISFlow
from .lk import LKConfig, PyrLKFlow
from .onnx_dense import OnnxDenseConfig, OnnxDenseFlow
from .onnx_sparse import OnnxSparseConfig, OnnxSparseFlow
from .sampling import sample_bilinear

__all__ = ["FLOW_BACKENDS", "FlowBackend", "available_flows", "build_flow", "make_flow", "LKConfig", "PyrLKFlow",
           "DISConfig", "DISFlow", "sample_bilinear", "OnnxDenseConfig", "OnnxDenseFlow", "OnnxSparseConfig",
           "OnnxSparseFlow"]
