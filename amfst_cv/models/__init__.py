"""The package's own small trained models, shipped as ONNX files beside this module.

=========================== ================================ =========================================
file                        contract (SPEC 4.8)              used by default by
=========================== ================================ =========================================
``tiny_stereo.onnx``        ``stereo``                       ``--disparity onnx`` (:class:`ONNXDisparity`)
``tiny_sparse_encoder.onnx`` ``sparse-encoder``              ``--flow onnx-sparse`` (:class:`OnnxSparseFlow`)
``tiny_sparse_points.onnx``  ``sparse-points``               ``--flow onnx-sparse``
=========================== ================================ =========================================

Each has a model card (``tiny_stereo.md``, ``tiny_sparse.md``): architecture,
training data and command, seed, size, measured accuracy and speed. They were
trained on this project's machines by ``tools/train/`` (torch is only needed
there, through the ``train`` extra); the package runs them with onnxruntime.
A model file given by the user always wins over these.
"""
from __future__ import annotations

from pathlib import Path

from ..errors import InputError

__all__ = ["MODELS_DIR", "BUNDLED", "bundled_model"]

MODELS_DIR = Path(__file__).resolve().parent

#: Shipped model name -> file name.
BUNDLED = {
    "tiny-stereo": "tiny_stereo.onnx",
    "tiny-sparse-encoder": "tiny_sparse_encoder.onnx",
    "tiny-sparse-points": "tiny_sparse_points.onnx",
}


def bundled_model(name: str) -> Path:
    """Path of a shipped model (``"tiny-stereo"``, ``"tiny-sparse-encoder"``, ``"tiny-sparse-points"``).

    Raises
    ------
    ValueError
        Unknown name.
    InputError
        The file is missing (an install without the package data): says how to get it.
    """
    if name not in BUNDLED:
        raise ValueError(f"unknown bundled model {name!r}; choose one of {', '.join(BUNDLED)}")
    path = MODELS_DIR / BUNDLED[name]
    if not path.is_file():
        raise InputError(f"the bundled model {BUNDLED[name]} is missing from {MODELS_DIR}; reinstall amfst_cv "
                         "with its package data (pip install -e .), or give a model file")
    return path
