"""Reading pickles as data only: numpy arrays and plain containers, nothing that can run code.

A pickle is a small program: its ``GLOBAL`` / ``STACK_GLOBAL`` opcodes import any callable by
name and its ``REDUCE`` opcode calls it, so ``pickle.load`` on a file whose ``__reduce__``
names ``os.system`` runs that command before the caller sees a single value (SPEC 5: pickles are
data only). :class:`DataUnpickler` resolves only the names that numpy arrays and plain Python
containers need and refuses every other one, *before* anything is called:

==========================================  ==================================================
admitted global                              why a data pickle names it
==========================================  ==================================================
``numpy.ndarray``, ``numpy.dtype``           the array type and its element type
``numpy[._]core.multiarray._reconstruct``    an array, protocols 0-4
``numpy[._]core.multiarray.scalar``          a numpy scalar (``np.float32(1.5)``)
``numpy[._]core.numeric._frombuffer``        an array, protocol 5 (numpy >= 1.16)
``_codecs.encode``                           ``bytes`` under protocol 2 (``encode(str, "latin1")``)
``builtins``: ``dict, list, tuple, set,      plain containers and scalars (most have opcodes
frozenset, str, bytes, bytearray, int,       of their own; protocol 2 names ``set``, ``complex``
float, complex, bool, slice, range``         and friends)
==========================================  ==================================================

numpy 1 writes ``numpy.core.*`` and numpy 2 ``numpy._core.*``; both spellings are admitted and
resolved to the installed numpy's module (so a numpy 1 pickle loads under numpy 2 without its
deprecation shim, and the other way round).
"""
from __future__ import annotations

import importlib
import io
import os
import pickle
from pathlib import Path
from typing import Any

from ..errors import InputError

__all__ = ["DataUnpickler", "load_data_pickle", "ALLOWED_GLOBALS"]

_NUMPY_CORE_NAMES = {("multiarray", "_reconstruct"), ("multiarray", "scalar"), ("numeric", "_frombuffer")}
_BUILTIN_NAMES = frozenset({"dict", "list", "tuple", "set", "frozenset", "str", "bytes", "bytearray", "int", "float",
                            "complex", "bool", "slice", "range"})

#: Every ``(module, name)`` a data pickle may name.
ALLOWED_GLOBALS: frozenset[tuple[str, str]] = frozenset(
    {("numpy", "ndarray"), ("numpy", "dtype"), ("_codecs", "encode")}
    | {(f"numpy.{core}.{sub}", name) for core in ("core", "_core") for sub, name in _NUMPY_CORE_NAMES}
    | {("builtins", name) for name in _BUILTIN_NAMES}
    | {("__builtin__", name) for name in _BUILTIN_NAMES}  # Python 2 pickles
)


def _numpy_core(sub: str):
    """The installed numpy's ``_core.<sub>`` (numpy 2) or ``core.<sub>`` (numpy 1)."""
    try:
        return importlib.import_module(f"numpy._core.{sub}")
    except ImportError:
        return importlib.import_module(f"numpy.core.{sub}")


class DataUnpickler(pickle.Unpickler):
    """A :class:`pickle.Unpickler` that resolves only :data:`ALLOWED_GLOBALS`.

    Parameters
    ----------
    file : binary file object
    source : str
        What the file is (its path), named in the error.

    Raises
    ------
    InputError
        From :meth:`load`, when the pickle names any other global; nothing it names is called.
    """

    def __init__(self, file, *, source: str) -> None:
        super().__init__(file)
        self._source = source

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in ALLOWED_GLOBALS:
            raise InputError(f"{self._source}: refused to unpickle the global {module}.{name}: only numpy arrays "
                             f"and plain containers are read (a pickle naming anything else can run code)")
        if module.startswith(("numpy.core.", "numpy._core.")):
            return getattr(_numpy_core(module.rsplit(".", 1)[1]), name)
        if module == "__builtin__":
            module = "builtins"
        return super().find_class(module, name)


def load_data_pickle(source: str | os.PathLike | bytes) -> Any:
    """Unpickle a file (or bytes) with :class:`DataUnpickler`.

    Parameters
    ----------
    source : path-like or bytes
        The pickle file, or its bytes.

    Returns
    -------
    object
        The unpickled data (numpy arrays, dicts, lists, ...).

    Raises
    ------
    InputError
        The file does not exist, is not a readable pickle, or names a global outside
        :data:`ALLOWED_GLOBALS` (the message names the file and the global).
    """
    if isinstance(source, (bytes, bytearray)):
        where, fh = "pickle bytes", io.BytesIO(bytes(source))
    else:
        path = Path(source)
        where = str(path)
        try:
            fh = path.open("rb")
        except OSError as exc:
            raise InputError(f"cannot read pickle {path}: {exc.strerror or exc}") from None
    with fh:
        try:
            return DataUnpickler(fh, source=where).load()
        except InputError:
            raise
        except Exception as exc:  # unpickling arbitrary bytes can fail in any way; all of them mean "not a pickle"
            raise InputError(f"{where}: not a readable pickle ({type(exc).__name__}: {exc})") from None
