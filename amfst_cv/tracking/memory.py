"""Frame memory: the per-frame features and point states a tracker may still back-check.

MFST and A-MFST back-check the current frame against stored past frames. What
is stored for a frame ``f`` is its flow features (computed once, by the
backend's ``prepare``) and, per point, the position ``x_f``, the visibility
and the accumulated uncertainty ``sigma_f``. Frames that no future candidate
can reach are dropped at once, so memory is bounded by the tracker's design:
chain 1 frame, MFST-k ``1 + 2**(k-2)`` frames (MFST7: 33), A-MFST-k ``k``
frames, whatever the video length.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Iterable

import numpy as np

__all__ = ["FrameRecord", "FrameMemory", "estimate_run_bytes", "BYTES_PER_POINT_FRAME", "BYTES_PER_POINT_CANDIDATE"]

#: Bytes a run keeps per point and frame of output (positions 8, visibility 1, error 4, source 4).
BYTES_PER_POINT_FRAME = 17
#: Working bytes per point and candidate frame in one step: the F x N (x 2) matrices of errors,
#: scores, predictions, masks and their temporaries (measured about 150 B; doubled for headroom).
BYTES_PER_POINT_CANDIDATE = 300


def estimate_run_bytes(n_points: int, n_frames: int, n_candidates: int, *, frame_bytes: int = 0,
                       frames_held: int = 0) -> int:
    """Memory a tracking run needs, bytes: outputs kept for every frame plus one step's working set.

    Parameters
    ----------
    n_points : int
    n_frames : int
        Frames whose outputs are held in memory.
    n_candidates : int
        Candidate frames back-checked per step (A-MFST-k: k; MFST7: 7).
    frame_bytes : int, keyword-only
        Size of one frame's features, bytes.
    frames_held : int, keyword-only
        Frames of features the tracker's memory holds.

    Returns
    -------
    int
    """
    return int(n_points * (BYTES_PER_POINT_FRAME * n_frames + BYTES_PER_POINT_CANDIDATE * n_candidates)
               + frame_bytes * frames_held)


@dataclasses.dataclass(frozen=True)
class FrameRecord:
    """What is kept of one frame.

    Attributes
    ----------
    index : int
        Frame index.
    features : object
        The flow backend's features of the frame (opaque).
    positions_xy : numpy.ndarray, shape (N, 2), float32, pixels
        Tracked (or held) positions of the points in this frame.
    visible : numpy.ndarray, shape (N,), bool
        Whether each point was visible in this frame.
    sigma_px : numpy.ndarray, shape (N,), float32, pixels
        Accumulated uncertainty of the positions (0 for the query frame,
        ``inf`` where not visible).
    """

    index: int
    features: Any
    positions_xy: np.ndarray
    visible: np.ndarray
    sigma_px: np.ndarray


class FrameMemory:
    """Records of the frames a tracker can still back-check, by frame index."""

    def __init__(self) -> None:
        self._records: dict[int, FrameRecord] = {}
        self.peak_frames = 0

    def add(self, record: FrameRecord) -> None:
        """Store ``record`` (replacing a record of the same index)."""
        self._records[record.index] = record
        self.peak_frames = max(self.peak_frames, len(self._records))

    def __getitem__(self, index: int) -> FrameRecord:
        try:
            return self._records[index]
        except KeyError:
            raise KeyError(f"frame {index} is not in memory (held: {self.frames})") from None

    def __contains__(self, index: object) -> bool:
        return index in self._records

    def __len__(self) -> int:
        return len(self._records)

    @property
    def frames(self) -> tuple[int, ...]:
        """Indices of the frames held, ascending."""
        return tuple(sorted(self._records))

    def keep(self, indices: Iterable[int]) -> None:
        """Drop every record whose index is not in ``indices``."""
        wanted = set(indices)
        for index in list(self._records):
            if index not in wanted:
                del self._records[index]

    def clear(self) -> None:
        """Drop everything (a new sequence starts)."""
        self._records.clear()
        self.peak_frames = 0

    def stack(self, indices: Iterable[int], field: str) -> np.ndarray:
        """Stack a per-point field of several frames, shape ``(F, N, ...)``."""
        return np.stack([getattr(self._records[i], field) for i in indices])
