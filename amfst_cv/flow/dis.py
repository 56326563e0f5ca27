"""Dense inverse search flow (``dis``) sampled at the points.

DIS (Kroeger et al., ECCV 2016; ``cv.DISOpticalFlow``) computes a dense flow
field ``w(x)`` from patch matches found by inverse-compositional search and
densified by variational refinement. The sparse track is
``y = x + w(x)``, with ``w`` interpolated bilinearly at the sub-pixel ``x``.

Each ``track`` call computes one dense field for the pair; the cost does not
depend on the number of points. ``init_xy`` is not used (DIS has no per-point
initial guess).
"""
from __future__ import annotations

import dataclasses

import cv2 as cv
import numpy as np

from .._validate import points_inside
from ..config import Config, check_choice
from .base import FLOW_BACKENDS
from .lk import to_grey
from .sampling import sample_bilinear

__all__ = ["DISConfig", "DISFlow"]

_PRESETS = {"ultrafast": cv.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "fast": cv.DISOPTICAL_FLOW_PRESET_FAST,
            "medium": cv.DISOPTICAL_FLOW_PRESET_MEDIUM}


@dataclasses.dataclass(frozen=True, kw_only=True)
class DISConfig(Config):
    """Parameters of :class:`DISFlow`.

    Attributes
    ----------
    preset : {"ultrafast", "fast", "medium"}
        OpenCV's DIS preset.
    patch_size_px : int or None
        Patch side, pixels (None keeps the preset's).
    patch_stride_px : int or None
        Stride between patches, pixels (None keeps the preset's).
    use_spatial_propagation : bool
        Propagate good patch matches to their neighbours.
    """

    preset: str = "medium"
    patch_size_px: int | None = None
    patch_stride_px: int | None = None
    use_spatial_propagation: bool = True

    def __post_init__(self) -> None:
        owner = type(self).__name__
        check_choice(owner, "preset", self.preset, tuple(_PRESETS))
        for name in ("patch_size_px", "patch_stride_px"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < 1):
                raise ValueError(f"{owner}.{name} must be None or an int >= 1, got {value!r}")


@FLOW_BACKENDS.register("dis")
class DISFlow:
    """Dense DIS optical flow sampled bilinearly at the points.

    Parameters
    ----------
    config : DISConfig, optional
    """

    name = "dis"
    config_class = DISConfig

    def __init__(self, config: DISConfig | None = None) -> None:
        if config is None:
            config = DISConfig()
        if not isinstance(config, DISConfig):
            raise TypeError(f"config must be a DISConfig, got {type(config).__name__}")
        self.config = config

    def _make(self) -> cv.DISOpticalFlow:
        # One object per call: DISOpticalFlow keeps internal buffers, and a
        # fresh instance makes concurrent calls from several threads safe.
        dis = cv.DISOpticalFlow.create(_PRESETS[self.config.preset])
        if self.config.patch_size_px is not None:
            dis.setPatchSize(self.config.patch_size_px)
        if self.config.patch_stride_px is not None:
            dis.setPatchStride(self.config.patch_stride_px)
        dis.setUseSpatialPropagation(self.config.use_spatial_propagation)
        return dis

    def prepare(self, frame: np.ndarray) -> np.ndarray:
        """Grey frame, ``(H, W)`` uint8."""
        return np.ascontiguousarray(to_grey(frame))

    def dense(self, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
        """Dense flow ``src -> dst``, ``(H, W, 2)`` float32, pixels ``(u, v)``."""
        return self._make().calc(src, dst, None)

    def track(self, src: np.ndarray, dst: np.ndarray, pts_xy: np.ndarray,
              init_xy: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Track ``pts_xy`` from ``src`` to ``dst``; ``init_xy`` is ignored."""
        pts = np.ascontiguousarray(pts_xy, dtype=np.float32)
        if pts.shape[0] == 0:
            return np.zeros((0, 2), np.float32), np.zeros(0, bool)
        flow = self.dense(src, dst)
        out = pts + sample_bilinear(flow, pts)
        valid = np.isfinite(out).all(axis=1) & points_inside(out, dst.shape[:2]) & points_inside(pts, src.shape[:2])
        return out.astype(np.float32), valid
