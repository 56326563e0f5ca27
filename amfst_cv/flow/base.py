"""The flow backend contract (SPEC 4.1) and the backend registry.

A flow backend turns each frame into *features* once, then tracks points
between two prepared frames::

    feats_a = backend.prepare(frame_a)          # once per frame
    feats_b = backend.prepare(frame_b)
    pts_b_xy, valid = backend.track(feats_a, feats_b, pts_a_xy, init_xy=None)

The tracker's frame memory keeps the features, not the images, of the frames
it may still back-check, which is the paper's "stores the multi-scale global
features computed from each frame": a back-check from frame ``f`` to ``t``
never recomputes the features of either frame.

Backends are registered by name in :data:`FLOW_BACKENDS` and built with
:func:`make_flow`.

Optional attributes a backend may offer (the tracker reads them with a default):
``supports_wide_search`` (``track(..., wide=True)``), ``supports_fine_search``
(``track(..., fine=True)``: a guided search at the finest levels only), ``supports_warp``
(``warp_features``) and ``preferred_workers``, the number of candidate frames
whose calls the tracker should run at once when ``TrackerConfig.workers`` is
None (:func:`preferred_workers`).
"""
from __future__ import annotations

import os
from typing import Any, Mapping, Protocol, runtime_checkable

import numpy as np

from .._registry import Registry

__all__ = ["FlowBackend", "FLOW_BACKENDS", "make_flow", "build_flow", "available_flows", "preferred_workers",
           "usable_cpus"]


@runtime_checkable
class FlowBackend(Protocol):
    """Protocol every flow backend implements.

    Attributes
    ----------
    name : str
        Registry name (set by the registry).
    """

    name: str

    def prepare(self, frame: np.ndarray) -> Any:
        """Compute the per-frame features of ``frame``.

        It may run in another thread than :meth:`track`, while ``track`` runs
        on earlier frames (the pipeline prepares frames ahead in its prefetch
        thread, :func:`amfst_cv.pipeline.run`): it must not change state that
        ``track`` reads, and must not depend on the order of calls.

        Parameters
        ----------
        frame : numpy.ndarray, shape (H, W, 3) uint8 BGR, or (H, W) uint8 grey

        Returns
        -------
        object
            Backend-specific features; opaque to the tracker, which only stores
            and hands them back.
        """
        ...

    def track(
        self, src: Any, dst: Any, pts_xy: np.ndarray, init_xy: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Track points from the frame of ``src`` to the frame of ``dst``.

        Parameters
        ----------
        src, dst : object
            Features returned by :meth:`prepare`.
        pts_xy : numpy.ndarray, shape (N, 2), float32, pixels
            Points in the source frame.
        init_xy : numpy.ndarray, shape (N, 2), float32, pixels, optional
            Initial guess of the positions in the destination frame (backends
            that cannot use a guess ignore it, and say so in their docs).

        Returns
        -------
        pts_xy : numpy.ndarray, shape (N, 2), float32, pixels
            Positions in the destination frame.
        valid : numpy.ndarray, shape (N,), bool
            False where the backend reports failure or the result left the image.
        """
        ...


FLOW_BACKENDS: Registry[FlowBackend] = Registry("flow backend", entry_point_group="amfst_cv.flow")


def make_flow(name: str, /, **params: Any) -> FlowBackend:
    """Create the flow backend registered as ``name`` (``"lk"``, ``"dis"``, ...).

    Parameters
    ----------
    name : str
        Registry name.
    **params
        Keyword parameters of the backend class (usually ``config=``).
    """
    return FLOW_BACKENDS.create(name, **params)


def build_flow(name: str, mapping: Mapping[str, Any] | None = None, *, flag: str | None = "--flow") -> FlowBackend:
    """The flow backend ``name`` (``lk``, ``dis``, ``onnx-dense``, ``onnx-sparse``, ...) from a mapping: see :meth:`Registry.build`."""
    return FLOW_BACKENDS.build(name, mapping, flag=flag)


def available_flows() -> tuple[str, ...]:
    """Names of the registered flow backends."""
    return FLOW_BACKENDS.names()


def preferred_workers(flow: Any) -> int:
    """Threads the tracker gives ``flow``'s candidate calls when ``TrackerConfig.workers`` is None.

    The backend's ``preferred_workers`` attribute (1 when it has none), at most the
    CPUs this process may run on: a second thread only helps where a core would
    otherwise wait.

    Parameters
    ----------
    flow : FlowBackend

    Returns
    -------
    int, >= 1
    """
    wanted = getattr(flow, "preferred_workers", 1)
    if isinstance(wanted, bool) or not isinstance(wanted, int) or wanted < 1:
        raise ValueError(f"{type(flow).__name__}.preferred_workers must be an int >= 1, got {wanted!r}")
    return max(1, min(wanted, usable_cpus()))


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity where the OS has one), at least 1."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1
