"""Per-frame latency statistics (SPEC 7.2) and STIR's efficiency rule.

A tracker's latency on a clip is the wall time of each ``track`` call (one
frame). The first frames are slower for reasons that say nothing about the
method (allocation, caches, OpenCV's lazy initialisation, a memory that is
still filling), so STIR skips the first 15 frames of every clip. Over the
remaining frames we report the median, the mean and the 95th/99th percentiles
(numpy's default linear interpolation between order statistics).

STIR challenge efficiency rule
------------------------------
A method counts as efficient when

.. math:: \\frac{P_{99} + P_{95} + \\mathrm{mean}}{3} < 200\\ \\text{ms}.

Statistics can be computed per clip or pooled over clips
(:func:`pooled_latency_stats` concatenates the kept frames of every clip).
A clip not longer than the skipped prefix contributes no frame; its
statistics have ``n_frames = 0`` and NaN values (stated, never guessed).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from ..config import Config, check_positive

__all__ = ["LatencyConfig", "LatencyStats", "latency_stats", "pooled_latency_stats"]

_MS_PER_S = 1000.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class LatencyConfig(Config):
    """How latency is summarised.

    Attributes
    ----------
    skip_frames : int
        Leading frames of each clip left out (STIR: 15).
    efficiency_limit_ms : float
        STIR's bound on ``(P99 + P95 + mean) / 3``.
    """

    skip_frames: int = 15
    efficiency_limit_ms: float = 200.0

    def __post_init__(self) -> None:
        owner = type(self).__name__
        if isinstance(self.skip_frames, bool) or not isinstance(self.skip_frames, int) or self.skip_frames < 0:
            raise ValueError(f"{owner}.skip_frames must be an integer >= 0, got {self.skip_frames!r}")
        check_positive(owner, "efficiency_limit_ms", self.efficiency_limit_ms)


@dataclasses.dataclass(frozen=True)
class LatencyStats:
    """Latency summary in milliseconds per frame.

    Attributes
    ----------
    n_frames : int
        Frames counted (after skipping).
    median_ms, mean_ms, p95_ms, p99_ms : float
        NaN when ``n_frames == 0``.
    efficiency_limit_ms : float
    """

    n_frames: int
    median_ms: float
    mean_ms: float
    p95_ms: float
    p99_ms: float
    efficiency_limit_ms: float = 200.0

    @property
    def stir_efficiency_ms(self) -> float:
        """``(P99 + P95 + mean) / 3`` in ms (NaN without frames)."""
        return (self.p99_ms + self.p95_ms + self.mean_ms) / 3.0

    @property
    def meets_stir_efficiency(self) -> bool | None:
        """True when :attr:`stir_efficiency_ms` is below the limit; None without frames."""
        value = self.stir_efficiency_ms
        return None if math.isnan(value) else bool(value < self.efficiency_limit_ms)

    def to_dict(self) -> dict:
        """JSON-serialisable form, NaN written as None."""
        out = {}
        for key, value in dataclasses.asdict(self).items():
            out[key] = None if isinstance(value, float) and math.isnan(value) else value
        eff = self.stir_efficiency_ms
        out["stir_efficiency_ms"] = None if math.isnan(eff) else eff
        out["meets_stir_efficiency"] = self.meets_stir_efficiency
        return out


def _kept_seconds(frame_seconds, skip_frames: int, name: str) -> np.ndarray:
    arr = np.asarray(frame_seconds, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name} must have shape (T,), got {arr.shape}")
    if not np.isfinite(arr).all() or (arr < 0).any():
        raise ValueError(f"{name} must hold finite, non-negative seconds")
    return arr[skip_frames:]


def _stats(kept_s: np.ndarray, config: LatencyConfig) -> LatencyStats:
    if kept_s.size == 0:
        nan = float("nan")
        return LatencyStats(0, nan, nan, nan, nan, config.efficiency_limit_ms)
    ms = kept_s * _MS_PER_S
    p95, p99 = np.percentile(ms, [95.0, 99.0])
    return LatencyStats(int(ms.size), float(np.median(ms)), float(ms.mean()), float(p95), float(p99),
                        config.efficiency_limit_ms)


def latency_stats(frame_seconds, *, config: LatencyConfig | None = None) -> LatencyStats:
    """Latency statistics of one clip.

    Parameters
    ----------
    frame_seconds : array_like, shape (T,), float, seconds
        Wall time of each tracked frame, in frame order.
    config : LatencyConfig, optional

    Returns
    -------
    LatencyStats
    """
    config = config or LatencyConfig()
    return _stats(_kept_seconds(frame_seconds, config.skip_frames, "frame_seconds"), config)


def pooled_latency_stats(clips_frame_seconds: Sequence, *, config: LatencyConfig | None = None) -> LatencyStats:
    """Latency statistics over several clips: each clip's first frames skipped, the rest pooled.

    Parameters
    ----------
    clips_frame_seconds : sequence of array_like, each shape (T_c,), seconds
    config : LatencyConfig, optional

    Returns
    -------
    LatencyStats
    """
    config = config or LatencyConfig()
    kept = [_kept_seconds(s, config.skip_frames, f"clips_frame_seconds[{i}]")
            for i, s in enumerate(clips_frame_seconds)]
    pooled = np.concatenate(kept) if kept else np.zeros(0)
    return _stats(pooled, config)
