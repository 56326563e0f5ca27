"""Input and output: tracks files, videos, annotation, atomic writes."""
from .atomic import atomic_write_bytes, atomic_write_path, atomic_write_text
from .video import AtomicVideoWriter, FrameSource, open_frames

__all__ = ["atomic_write_bytes", "atomic_write_path", "atomic_write_text", "AtomicVideoWriter", "FrameSource",
           "open_frames"]
