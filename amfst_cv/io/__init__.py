"""Input and output: tracks files, videos, annotation, atomic writes."""
from .atomic import atomic_write_bytes, atomic_write_path, atomic_write_text

__all__ = ["atomic_write_bytes", "atomic_write_path", "atomic_write_text"]
