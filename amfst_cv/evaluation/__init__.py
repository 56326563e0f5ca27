"""Evaluation: metrics against ground truth, the STIR protocol, runs over many clips."""
from .track_metrics import (STIR_THRESHOLDS_PX, TAPVID_THRESHOLDS_PX, TrackMetrics, accuracy_at, average_jaccard,
                            delta_avg, endpoint_errors, occlusion_accuracy, once_occluded, track_metrics)

__all__ = ["STIR_THRESHOLDS_PX", "TAPVID_THRESHOLDS_PX", "TrackMetrics", "accuracy_at", "average_jaccard",
           "delta_avg", "endpoint_errors", "occlusion_accuracy", "once_occluded", "track_metrics"]
