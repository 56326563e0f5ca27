"""The base class of the ONNX plug-ins: model paths, sessions bound to contracts, fixed input sizes.

Every plug-in (``onnx-dense``, ``onnx-sparse``, ``onnx`` disparity, ``sam2-onnx``)
takes its model file(s) either as constructor arguments or in its config,
opens each as an onnxruntime session with the config's :class:`SessionConfig`
and binds it to its contract (:func:`bind_model`); models with a fixed input
size must fix both H and W. :class:`OnnxPlugin` does these steps once.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import InputError
from .contracts import ModelBinding, ModelContract, bind_model
from .sessions import make_session

__all__ = ["OnnxPlugin", "check_model_path"]


def check_model_path(owner: str, field: str, value) -> str | None:
    """``value`` as a str path (None stays None); ``ValueError`` naming ``owner.field`` otherwise."""
    if value is None:
        return None
    if not isinstance(value, (str, Path)) or not str(value):
        raise ValueError(f"{owner}.{field} must be a path, got {value!r}")
    return str(value)


class OnnxPlugin:
    """Shared set-up of the ONNX plug-ins (subclasses set ``config_class``).

    Subclasses call :meth:`_config_of` first, then :meth:`_model_path` for
    each model file and :meth:`_open` for each session.
    """

    config_class: type = type(None)

    def _config_of(self, config) -> Any:
        """``config``, or the default ``config_class()``; ``TypeError`` for anything else."""
        if config is None:
            return self.config_class()
        if not isinstance(config, self.config_class):
            raise TypeError(f"config must be an {self.config_class.__name__}, got {type(config).__name__}")
        return config

    def _model_path(self, given, config, field: str) -> str | None:
        """The model file from the argument or ``config.<field>``; the two must agree when both are given."""
        owner = type(self).__name__
        given = check_model_path(owner, field, given)
        stored = getattr(config, field)
        if given is not None and stored is not None and Path(given) != Path(stored):
            raise ValueError(f"{owner}: {field} {given!r} differs from config.{field} {stored!r}")
        return given or stored

    @staticmethod
    def _open(path: str, session_config, contract: ModelContract) -> tuple[Any, ModelBinding]:
        """Open ``path`` as a session and bind it to ``contract`` (one-line ``InputError`` when it does not fit)."""
        session = make_session(path, session_config)
        return session, bind_model(session, contract, model_name=Path(path).name)

    def _fixed_size_hw(self, binding: ModelBinding, model_name: str) -> tuple[int, int] | None:
        """The model's fixed ``(H, W)``, or None when both are dynamic; fixing only one is refused."""
        fixed = (binding.dims.get("H"), binding.dims.get("W"))
        if (fixed[0] is None) != (fixed[1] is None):
            raise InputError(f"{model_name}: the model fixes only one of H and W ({fixed}); "
                             f"{getattr(self, 'name', type(self).__name__)} supports fully dynamic or fully "
                             "fixed input sizes")
        return None if fixed[0] is None else (int(fixed[0]), int(fixed[1]))
