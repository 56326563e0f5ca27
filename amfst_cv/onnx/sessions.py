"""onnxruntime sessions: providers, threads, graph optimisation, one-line load errors, timed runs."""
from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path
from typing import Mapping

import numpy as np
import onnxruntime as ort
from onnxruntime.capi import onnxruntime_pybind11_state as _ort_state

from ..config import Config, check_choice
from ..errors import InputError, MissingDependencyError

__all__ = ["SessionConfig", "make_session", "provider_name", "run_timed", "RUN_ERRORS", "GRAPH_OPTIMIZATION_LEVELS"]

log = logging.getLogger(__name__)


#: Graph optimisation levels by name (onnxruntime's ``GraphOptimizationLevel``).
GRAPH_OPTIMIZATION_LEVELS = {
    "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
    "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
    "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
    "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
}

#: How to get an onnxruntime build with a given provider (shown when it is absent).
_PROVIDER_HINTS = {
    "CUDAExecutionProvider": "pip install onnxruntime-gpu (in place of onnxruntime; needs CUDA and cuDNN)",
    "TensorrtExecutionProvider": "pip install onnxruntime-gpu (in place of onnxruntime) and install TensorRT",
    "OpenVINOExecutionProvider": "pip install onnxruntime-openvino (in place of onnxruntime)",
    "DmlExecutionProvider": "pip install onnxruntime-directml (Windows, in place of onnxruntime)",
    "QNNExecutionProvider": "pip install onnxruntime-qnn (in place of onnxruntime)",
    "CoreMLExecutionProvider": "use the macOS onnxruntime wheel",
}

#: onnxruntime type strings to numpy dtype names.
_ORT_DTYPES = {
    "tensor(float)": "float32", "tensor(double)": "float64", "tensor(float16)": "float16",
    "tensor(int64)": "int64", "tensor(int32)": "int32", "tensor(int16)": "int16", "tensor(int8)": "int8",
    "tensor(uint8)": "uint8", "tensor(bool)": "bool",
}

#: onnxruntime load failures that mean "this file is not a usable model".
_LOAD_ERRORS = (_ort_state.InvalidProtobuf, _ort_state.InvalidGraph, _ort_state.Fail,
                _ort_state.InvalidArgument, _ort_state.NoSuchFile, _ort_state.NotImplemented)
#: onnxruntime failures of ``session.run`` on a feed the session accepted by signature
#: (a node that cannot handle the sizes, e.g. a Reshape that needs multiples of 8).
RUN_ERRORS = (_ort_state.Fail, _ort_state.InvalidArgument, _ort_state.RuntimeException)


def provider_name(name: str) -> str:
    """Full onnxruntime provider name from a full or short, case-insensitive name.

    ``"cpu"`` -> ``"CPUExecutionProvider"``, ``"cuda"`` -> ``"CUDAExecutionProvider"``;
    full names pass through.

    Raises
    ------
    ValueError
        If no onnxruntime provider has that name.
    """
    if not isinstance(name, str) or not name:
        raise TypeError(f"provider name must be a non-empty str, got {name!r}")
    known = ort.get_all_providers()
    for full in known:
        if name.lower() in (full.lower(), full.lower().removesuffix("executionprovider")):
            return full
    raise ValueError(f"unknown execution provider {name!r}; onnxruntime knows {', '.join(known)}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class SessionConfig(Config):
    """How to run an ONNX model.

    Attributes
    ----------
    providers : tuple of str
        Execution providers in order of preference, full (``"CUDAExecutionProvider"``)
        or short (``"cuda"``) names; normalised to full names. Every one must be
        available in the installed onnxruntime build.
    intra_op_threads : int
        Threads used inside one operator; 0 lets onnxruntime choose (all cores).
    graph_optimization : {"disable", "basic", "extended", "all"}
        onnxruntime graph optimisation level.
    allow_spinning : bool
        Let onnxruntime's intra-op worker threads busy-wait for the next
        operator (``session.intra_op.allow_spinning``). Off by default: a
        tracker makes many short runs (the sparse plug-in's point graph, several
        a frame) between which the spinning threads take the cores from OpenCV's
        LK, the decoder and the encoder; the tracks are the same either way
        (measurements: ``docs/performance.md``, "SessionConfig").
    """

    providers: tuple[str, ...] = ("CPUExecutionProvider",)
    intra_op_threads: int = 0
    graph_optimization: str = "all"
    allow_spinning: bool = False

    def __post_init__(self) -> None:
        owner = type(self).__name__
        providers = self.providers
        if isinstance(providers, str):
            providers = tuple(p.strip() for p in providers.split(",") if p.strip())
        if not isinstance(providers, (tuple, list)) or not providers:
            raise ValueError(f"{owner}.providers must be a non-empty tuple of provider names, got {self.providers!r}")
        try:
            full = tuple(provider_name(p) for p in providers)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{owner}.providers: {exc}") from None
        object.__setattr__(self, "providers", full)
        if isinstance(self.intra_op_threads, bool) or not isinstance(self.intra_op_threads, int) \
                or self.intra_op_threads < 0:
            raise ValueError(f"{owner}.intra_op_threads must be an int >= 0, got {self.intra_op_threads!r}")
        check_choice(owner, "graph_optimization", self.graph_optimization, tuple(GRAPH_OPTIMIZATION_LEVELS))
        if not isinstance(self.allow_spinning, bool):
            raise ValueError(f"{owner}.allow_spinning must be a bool, got {self.allow_spinning!r}")


def make_session(path: str | Path, config: SessionConfig | None = None) -> ort.InferenceSession:
    """Open an ONNX model file as an inference session.

    Parameters
    ----------
    path : str or pathlib.Path
        The ``.onnx`` file.
    config : SessionConfig, optional
        Providers, threads and optimisation level (default: CPU).

    Returns
    -------
    onnxruntime.InferenceSession

    Raises
    ------
    InputError
        The file does not exist or is not a model onnxruntime can load.
    MissingDependencyError
        A requested execution provider is not in this onnxruntime build.
    """
    if config is None:
        config = SessionConfig()
    if not isinstance(config, SessionConfig):
        raise TypeError(f"config must be a SessionConfig, got {type(config).__name__}")
    path = Path(path)
    if not path.is_file():
        raise InputError(f"model file {path} does not exist" if not path.exists() else f"model path {path} is not a file")
    available = ort.get_available_providers()
    missing = [p for p in config.providers if p not in available]
    if missing:
        hints = "; ".join(f"for {p}: {_PROVIDER_HINTS[p]}" for p in missing if p in _PROVIDER_HINTS)
        raise MissingDependencyError(
            f"execution provider(s) {', '.join(missing)} not available in onnxruntime {ort.__version__} "
            f"(available: {', '.join(available)})" + (f"; {hints}" if hints else "")
        )
    options = ort.SessionOptions()
    options.intra_op_num_threads = config.intra_op_threads
    options.graph_optimization_level = GRAPH_OPTIMIZATION_LEVELS[config.graph_optimization]
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if config.allow_spinning else "0")
    try:
        session = ort.InferenceSession(str(path), sess_options=options, providers=list(config.providers))
    except _LOAD_ERRORS as exc:
        raise InputError(f"cannot load ONNX model {path}: {_one_line(exc)}") from exc
    log.debug("opened %s with %s", path, session.get_providers())
    return session


def run_timed(session: ort.InferenceSession, feed: Mapping[str, np.ndarray]
              ) -> tuple[list[np.ndarray], float]:
    """Run once; returns the outputs and the wall-clock latency in milliseconds."""
    start = time.perf_counter()
    outputs = session.run(None, dict(feed))
    return outputs, (time.perf_counter() - start) * 1000.0


def _one_line(exc: BaseException) -> str:
    return " ".join((str(exc) or type(exc).__name__).split())


