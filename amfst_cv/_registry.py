"""A small by-name registry of backend classes (after imageio's plug-in registry).

Each stage (flow, stereo, segmentation) owns one :class:`Registry`. Backends
register their class under a short name; users pick them by that name with
keyword parameters. An optional backend whose dependency or model file is
missing raises an error that says how to get it; it is never silently replaced.
"""
from __future__ import annotations

from typing import Any, Callable, Generic, TypeVar

__all__ = ["Registry"]

T = TypeVar("T")


class Registry(Generic[T]):
    """Map of backend names to classes.

    Parameters
    ----------
    kind : str
        What the registry holds, used in error messages (``"flow backend"``).
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._classes: dict[str, type[T]] = {}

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
        """Registered names, sorted."""
        return tuple(sorted(self._classes))

    def get(self, name: str) -> type[T]:
        """The class registered under ``name``.

        Raises
        ------
        ValueError
            If no backend has that name (the message lists the known names).
        """
        if not isinstance(name, str):
            raise TypeError(f"{self.kind} name must be a str, got {type(name).__name__}")
        try:
            return self._classes[name]
        except KeyError:
            raise ValueError(
                f"unknown {self.kind} {name!r}; choose one of {', '.join(self.names())}"
            ) from None

    def create(self, name: str, /, **params: Any) -> T:
        """Instantiate the backend ``name`` with keyword parameters."""
        return self.get(name)(**params)

    def __contains__(self, name: object) -> bool:
        return name in self._classes
