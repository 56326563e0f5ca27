"""A small by-name registry of backend classes (after imageio's plug-in registry).

Each stage (flow, stereo, segmentation) owns one :class:`Registry`. Backends
register their class under a short name; users pick them by that name with
keyword parameters. An optional backend whose dependency or model file is
missing raises an error that says how to get it; it is never silently replaced.

Three ways in, so the contents never depend on what happened to be imported:

* a class decorated with :meth:`Registry.register` (the backend's own module);
* a lazy ``"module:Class"`` entry given to the registry (:meth:`Registry.add_lazy`),
  imported on first use, so that listing names loads no heavy dependency;
* an entry point of the registry's group (``amfst_cv.flow``, ``amfst_cv.segmenters``,
  ``amfst_cv.disparity``) in any installed distribution: another package's backend
  appears by name, e.g. in its ``setup.cfg``::

      [options.entry_points]
      amfst_cv.flow =
          myflow = mypackage.flow:MyFlow
"""
from __future__ import annotations

import importlib
import importlib.metadata
import typing
from typing import Any, Callable, Generic, Mapping, TypeVar

from .config import Config
from .errors import InputError

__all__ = ["Registry", "config_class_of"]

T = TypeVar("T")


def config_class_of(cls: type) -> type[Config] | None:
    """The :class:`~amfst_cv.config.Config` class a backend takes, or None.

    Its ``config_class`` attribute when it has one, else the type annotated on the
    ``config`` parameter of its ``__init__`` (``config: LKConfig | None = None``).
    """
    explicit = getattr(cls, "config_class", None)
    if explicit is not None:
        return explicit
    try:
        hint = typing.get_type_hints(cls.__init__).get("config")
    except (NameError, TypeError):  # unresolvable annotations: the backend documents no config class
        return None
    for candidate in (hint, *typing.get_args(hint)):
        if isinstance(candidate, type) and issubclass(candidate, Config):
            return candidate
    return None


class Registry(Generic[T]):
    """Map of backend names to classes.

    Parameters
    ----------
    kind : str
        What the registry holds, used in error messages (``"flow backend"``).
    entry_point_group : str, optional
        Entry-point group whose entries (``name = module:Class``) are added by name.
    """

    def __init__(self, kind: str, *, entry_point_group: str | None = None) -> None:
        self.kind = kind
        self.entry_point_group = entry_point_group
        self._classes: dict[str, type[T]] = {}
        self._lazy: dict[str, str] = {}

    def add_lazy(self, name: str, target: str) -> None:
        """Register ``"module:Class"`` under ``name``, imported when first used."""
        if ":" not in target:
            raise ValueError(f"lazy {self.kind} {name!r}: target must be 'module:Class', got {target!r}")
        if name in self._classes or self._lazy.get(name, target) != target:
            raise ValueError(f"{self.kind} {name!r} is already registered")
        self._lazy[name] = target

    def _entry_points(self) -> dict[str, str]:
        if self.entry_point_group is None:
            return {}
        return {ep.name: ep.value for ep in importlib.metadata.entry_points(group=self.entry_point_group)}

    def _resolve(self, name: str) -> type[T] | None:
        target = self._lazy.get(name) or self._entry_points().get(name)
        if target is None:
            return None
        module_name, _, attr = target.partition(":")
        module = importlib.import_module(module_name)  # a registering module fills _classes itself
        if name not in self._classes:
            cls = getattr(module, attr)
            self._classes[name] = cls
            cls.name = name  # type: ignore[attr-defined]
        return self._classes[name]

    def register(self, name: str) -> Callable[[type[T]], type[T]]:
        """Class decorator registering ``cls`` under ``name``."""

        def decorator(cls: type[T]) -> type[T]:
            if name in self._classes and self._classes[name] is not cls:
                raise ValueError(f"{self.kind} {name!r} is already registered")
            self._classes[name] = cls
            cls.name = name  # type: ignore[attr-defined]
            return cls

        return decorator

    def unregister(self, name: str) -> None:
        """Remove ``name`` (for plug-ins registered for a while, e.g. by tests).

        Raises
        ------
        KeyError
            ``name`` is not registered.
        """
        if name not in self._classes:
            raise KeyError(f"{self.kind} {name!r} is not registered")
        del self._classes[name]

    def names(self) -> tuple[str, ...]:
        """Registered names (decorated, lazy and entry points), sorted; nothing is imported."""
        return tuple(sorted(set(self._classes) | set(self._lazy) | set(self._entry_points())))

    def get(self, name: str) -> type[T]:
        """The class registered under ``name``.

        Raises
        ------
        ValueError
            If no backend has that name (the message lists the known names).
        """
        if not isinstance(name, str):
            raise TypeError(f"{self.kind} name must be a str, got {type(name).__name__}")
        if name in self._classes:
            return self._classes[name]
        cls = self._resolve(name)
        if cls is None:
            raise ValueError(f"unknown {self.kind} {name!r}; choose one of {', '.join(self.names())}")
        return cls

    def create(self, name: str, /, **params: Any) -> T:
        """Instantiate the backend ``name`` with keyword parameters."""
        return self.get(name)(**params)

    def build(self, name: str, mapping: Mapping[str, Any] | None = None, *, flag: str | None = None) -> T:
        """The backend ``name`` from a configuration mapping: the one factory every command uses.

        The mapping becomes the class's configuration (:func:`config_class_of`; ``from_dict``,
        unknown keys rejected). Every command builds its backends through this, by way of the
        stage factories (``build_flow``, ``build_disparity``, ``build_segmenter``), which only
        give their registry and default flag.

        Parameters
        ----------
        name : str
            Registry name (the package's backends, lazy entries, entry points).
        mapping : mapping, optional
            Its configuration as plain values (a TOML table, folded command-line flags);
            unknown keys are rejected.
        flag : str, keyword-only, optional
            The command-line flag that chose the backend (``"--flow"``), named in errors;
            None names the registry instead (library callers).

        Raises
        ------
        InputError
            Unknown name, a configuration it rejects, a model file it cannot use, or a
            backend that takes none while ``mapping`` is given.
        """
        where = f"{flag} {name}" if flag else f"{self.kind} {name!r}"
        try:
            cls = self.get(name)
        except ValueError as exc:
            raise InputError(f"{flag + ': ' if flag else ''}{exc}") from None
        config_cls = config_class_of(cls)
        try:
            if config_cls is None:
                if mapping:
                    raise ValueError(f"it takes no configuration, got {', '.join(sorted(mapping))}")
                return cls()
            return cls(config=config_cls.from_dict(dict(mapping or {})))
        except (TypeError, ValueError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(f"{where}: {' '.join(str(exc).split())}") from None

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and (name in self._classes or name in self._lazy
                                          or name in self._entry_points())
