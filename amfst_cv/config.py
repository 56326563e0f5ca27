"""Frozen, validated configuration dataclasses.

Every threshold and tuning knob of amfst_cv lives in a field of a frozen
dataclass derived from :class:`Config`. Field names carry their unit
(``tau_px``, ``depth_max_mm``, ``window_px``) and each class validates its own
values in ``__post_init__``. Configurations are built in code, or from plain
mappings (a TOML/JSON file, command-line overrides) with :meth:`Config.from_dict`,
which rejects unknown keys so that a typo never silently falls back to a default.

Examples
--------
>>> from amfst_cv.flow.lk import LKConfig
>>> LKConfig.from_dict({"window_px": 15}).window_px
15
>>> LKConfig.from_dict({"windw_px": 15})
Traceback (most recent call last):
...
ValueError: LKConfig: unknown key(s) 'windw_px'; known keys are ...
"""
from __future__ import annotations

import dataclasses
import json
import math
import typing
from typing import Any, Iterable, Mapping, TypeVar

from .errors import InputError

__all__ = ["Config", "check_positive", "check_range", "check_choice", "parse_key_value", "parse_key_values"]

C = TypeVar("C", bound="Config")


@dataclasses.dataclass(frozen=True)
class Config:
    """Base of all configuration dataclasses (frozen, keyword-only fields)."""

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls: type[C], values: Mapping[str, Any] | None = None, **overrides: Any) -> C:
        """Build a configuration from a mapping, rejecting unknown keys.

        Nested configurations (fields whose type is itself a :class:`Config`)
        accept a mapping, which is converted recursively.

        Parameters
        ----------
        values : mapping, optional
            Field values, e.g. a table read from a TOML file.
        **overrides
            Further field values that take precedence over ``values``.

        Raises
        ------
        ValueError
            If a key is not a field of the class, or a value is invalid.
        """
        merged = dict(values or {})
        merged.update(overrides)
        known = cls.field_names()
        unknown = sorted(set(merged) - set(known))
        if unknown:
            raise ValueError(
                f"{cls.__name__}: unknown key(s) {', '.join(repr(k) for k in unknown)}; "
                f"known keys are {', '.join(known)}"
            )
        hints = typing.get_type_hints(cls)
        kwargs = {}
        for name, value in merged.items():
            hint = hints.get(name)
            if isinstance(hint, type) and issubclass(hint, Config) and isinstance(value, Mapping):
                value = hint.from_dict(value)
            kwargs[name] = value
        return cls(**kwargs)

    def replace(self: C, **changes: Any) -> C:
        """Return a copy with some fields changed (validated again)."""
        unknown = sorted(set(changes) - set(self.field_names()))
        if unknown:
            raise ValueError(f"{type(self).__name__}: unknown key(s) {', '.join(map(repr, unknown))}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serialisable mapping of the fields (nested configs included)."""
        return dataclasses.asdict(self)


def check_positive(owner: str, name: str, value: float, *, allow_zero: bool = False) -> None:
    """Raise ``ValueError`` unless ``value`` is a finite positive number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{owner}.{name} must be a finite number, got {value!r}")
    if value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{owner}.{name} must be {bound}, got {value!r}")


def check_range(owner: str, name: str, value: float, low: float, high: float) -> None:
    """Raise ``ValueError`` unless ``low <= value <= high``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (low <= value <= high):
        raise ValueError(f"{owner}.{name} must be in [{low}, {high}], got {value!r}")


def check_int_range(owner: str, name: str, value: int, low: int, high: int) -> None:
    """Raise ``ValueError`` unless ``value`` is an int (not a bool) with ``low <= value <= high``."""
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(f"{owner}.{name} must be an int in [{low}, {high}], got {value!r}")


def check_int_at_least(owner: str, name: str, value: int | None, low: int, *, allow_none: bool = False) -> None:
    """Raise ``ValueError`` unless ``value`` is an int (not a bool) ``>= low``, or None where ``allow_none``."""
    if allow_none and value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{owner}.{name} must be {'None or ' if allow_none else ''}an int >= {low}, got {value!r}")


def check_choice(owner: str, name: str, value: Any, choices: tuple) -> None:
    """Raise ``ValueError`` unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{owner}.{name} must be one of {', '.join(map(repr, choices))}, got {value!r}")


def parse_key_value(item: str, *, what: str = "--set") -> tuple[str, Any]:
    """One ``KEY=VALUE`` setting (``--set``, ``--lk``, a bench variant's items) as ``(key, value)``.

    The one parser of these settings. VALUE is JSON (``3``, ``2.5``, ``true``, ``null``,
    ``[1, 2]``) or, when it does not parse as JSON, the bare word itself (``chained``,
    ``grey``); KEY is stripped of surrounding blanks.

    Parameters
    ----------
    item : str
        ``"KEY=VALUE"``.
    what : str, keyword-only
        What gave it (the flag), named in the error.

    Raises
    ------
    InputError
        No ``=`` or an empty KEY: ``"<what> expects KEY=VALUE, got '<item>'"``.
    """
    if not isinstance(item, str):
        raise TypeError(f"item must be a str, got {type(item).__name__}")
    key, sep, value = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise InputError(f"{what} expects KEY=VALUE, got {item!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def parse_key_values(items: Iterable[str], *, what: str = "--set") -> dict[str, Any]:
    """Repeated ``KEY=VALUE`` settings as a dict (later keys win); see :func:`parse_key_value`."""
    return dict(parse_key_value(item, what=what) for item in items)
