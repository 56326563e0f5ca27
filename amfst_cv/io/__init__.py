"""Input and output: tracks files, videos, query points, annotation, run reports, atomic writes."""
from .annotate import AnnotationStyle, TrackAnnotator, draw_tracks
from .atomic import atomic_write_bytes, atomic_write_path, atomic_write_text
from .points import FeaturesConfig, FieldOfViewConfig, feature_points, field_of_view_mask, grid_points, load_points
from .tracks import Tracks
from .video import AtomicVideoWriter, FrameSource, open_frames

__all__ = ["atomic_write_bytes", "atomic_write_path", "atomic_write_text", "AtomicVideoWriter", "FrameSource",
           "open_frames", "AnnotationStyle", "TrackAnnotator", "draw_tracks", "FeaturesConfig", "FieldOfViewConfig",
           "feature_points", "field_of_view_mask", "grid_points", "load_points", "Tracks"]
