"""Building trackers by name: :func:`make_tracker`, and the short names of tables and the command line.

``make_tracker("amfst", k=4, flow="lk")`` builds from parts;
``tracker_from_spec("amfst4:paper")`` from the one short-name grammar
(:func:`parse_tracker_spec`: ``chain``, ``chain+fb``, ``mfstK``, ``amfstK``,
``amfstK:paper``) that ``amfst eval --trackers``, ``amfst track --tracker`` and
the tools share.
"""
from __future__ import annotations

import re
from typing import Any, Mapping

from ..config import Config
from ..flow.base import FlowBackend, build_flow, make_flow
from .config import PAPER_VARIANT, TrackerConfig, check_k
from .parts import CoherenceFilter, GuessPolicy, Scorer
from .trackers import TRACKER_CLASSES, Tracker

__all__ = ["make_tracker", "parse_tracker_spec", "tracker_from_spec"]


def make_tracker(name: str, *, k: int | None = None, flow: str | FlowBackend = "lk",
                 flow_config: Config | Mapping[str, Any] | None = None,
                 config: TrackerConfig | Mapping[str, Any] | None = None,
                 variant: str | None = None, scorer: Scorer | None = None, coherence: CoherenceFilter | None = None,
                 guess_policy: GuessPolicy | None = None) -> Tracker:
    """Build a tracker by name.

    Parameters
    ----------
    name : {"chain", "mfst", "amfst"}
    k : int, optional
        Number of back-checked frames: MFST 2..7 (default 4), A-MFST 2..8
        (default 4); chain takes only 1.
    flow : str or FlowBackend
        Flow backend name (``"lk"``, ``"dis"``, ...) or a backend instance.
    flow_config : Config or mapping, optional
        The backend's configuration (with a name); a mapping is converted
        with the backend's config class when it has one.
    config : TrackerConfig or mapping, optional
    variant : {"paper"}, optional
        ``"paper"``: the literal A-MFST rule (no anchor, ``epe``, no pins),
        applied over ``config``.
    scorer, coherence, guess_policy : optional
        Parts replacing the ones ``config`` describes (:mod:`~amfst_cv.tracking.parts`).

    Returns
    -------
    ChainTracker or MFSTTracker or AMFSTTracker

    Raises
    ------
    ValueError
        Unknown name, ``k`` out of range, unknown variant or config key.
    """
    k = check_k(name, k)
    if config is None:
        config = TrackerConfig()
    elif isinstance(config, Mapping):
        config = TrackerConfig.from_dict(config)
    elif not isinstance(config, TrackerConfig):
        raise TypeError(f"config must be a TrackerConfig or a mapping, got {type(config).__name__}")
    if variant is not None:
        if variant != "paper":
            raise ValueError(f"unknown variant {variant!r}; the only named variant is 'paper'")
        config = config.replace(**PAPER_VARIANT)
    if isinstance(flow, str):
        backend = _make_flow_backend(flow, flow_config)
    else:
        if flow_config is not None:
            raise ValueError("flow_config is only used with a flow backend name, not with an instance")
        if not isinstance(flow, FlowBackend):
            raise TypeError(f"flow must be a backend name or a FlowBackend, got {type(flow).__name__}")
        backend = flow
    return TRACKER_CLASSES[name](backend, k=k, config=config, scorer=scorer, coherence=coherence,
                          guess_policy=guess_policy)


def _make_flow_backend(name: str, flow_config) -> FlowBackend:
    """Backend ``name`` from a config instance, or from a mapping through the one flow factory."""
    if isinstance(flow_config, Config):
        return make_flow(name, config=flow_config)
    return build_flow(name, flow_config, flag=None)


_SPEC_RE = re.compile(r"^(chain|mfst|amfst)(\d*)((?:\+[a-z]+)*)(?::([a-z]+))?$")


def parse_tracker_spec(spec: str) -> tuple[str, int, dict[str, Any]]:
    """Parse a short tracker name as used in tables: ``chain``, ``chain+fb``, ``mfst4``, ``amfst7``, ``amfst4:paper``.

    Returns
    -------
    name : str
        Tracker kind.
    k : int
    options : dict
        Extra keyword arguments: ``{"config": {"fb_check": True}}`` for
        ``+fb``, ``{"variant": "paper"}`` for ``:paper``.

    Examples
    --------
    >>> parse_tracker_spec("amfst4")
    ('amfst', 4, {})
    >>> parse_tracker_spec("chain+fb")
    ('chain', 1, {'config': {'fb_check': True}})
    """
    if not isinstance(spec, str):
        raise TypeError(f"tracker spec must be a str, got {type(spec).__name__}")
    match = _SPEC_RE.match(spec.strip().lower())
    if not match:
        raise ValueError(f"unknown tracker {spec!r}; use chain, chain+fb, mfst2..mfst7, amfst2..amfst8 "
                         "(optionally ':paper' for the literal A-MFST rule)")
    name, digits, plus, variant = match.groups()
    if name == "chain":
        if digits:
            raise ValueError(f"unknown tracker {spec!r}: chain takes no frame count")
        k = 1
    else:
        if not digits:
            raise ValueError(f"unknown tracker {spec!r}: give the frame count, e.g. {name}4")
        try:
            k = check_k(name, int(digits))
        except ValueError as exc:
            raise ValueError(f"tracker {spec!r}: {exc}") from None
    options: dict[str, Any] = {}
    for flag in filter(None, plus.split("+")):
        if flag == "fb" and name == "chain":
            options.setdefault("config", {})["fb_check"] = True
        else:
            raise ValueError(f"unknown tracker option '+{flag}' in {spec!r}")
    if variant is not None:
        if variant != "paper" or name != "amfst":
            raise ValueError(f"unknown variant ':{variant}' in {spec!r}; only amfstK:paper exists")
        options["variant"] = "paper"
    return name, k, options


def tracker_from_spec(spec: str, *, flow: str | FlowBackend = "lk", flow_config=None,
                      config: TrackerConfig | Mapping[str, Any] | None = None) -> Tracker:
    """:func:`make_tracker` from a short name (``"amfst4"``); ``+fb`` is applied over ``config``."""
    name, k, options = parse_tracker_spec(spec)
    base = config if isinstance(config, TrackerConfig) else TrackerConfig.from_dict(config or {})
    if "config" in options:
        base = base.replace(**options["config"])
    return make_tracker(name, k=k, flow=flow, flow_config=flow_config, config=base, variant=options.get("variant"))
