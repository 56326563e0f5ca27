"""Evaluation: metrics against ground truth, the STIR protocol, runs over many clips."""
from .track_metrics import (STIR_THRESHOLDS_PX, TAPVID_THRESHOLDS_PX, TrackMetrics, accuracy_at, average_jaccard,
                            delta_avg, endpoint_errors, occlusion_accuracy, once_occluded, track_metrics)

__all__ = ["STIR_THRESHOLDS_PX", "TAPVID_THRESHOLDS_PX", "TrackMetrics", "accuracy_at", "average_jaccard",
           "delta_avg", "endpoint_errors", "occlusion_accuracy", "once_occluded", "track_metrics"]
from .latency import LatencyConfig, LatencyStats, latency_stats, pooled_latency_stats
from .report import (EvalReport, ReportConfig, build_report, format_markdown, format_table, plot_mee_over_duration,
                     write_results_json)
from .runner import EvalConfig, EvalJob, load_records, run_evaluation, run_job
from .stir import (DenseTruth, LoadedSTIRClip, STIRClip, discover_stir_clips, load_stir_clip,
                   segmentation_centres_xy)
from .stir_metrics import (STIRClipScore, STIRMetricsConfig, STIRSummary, chamfer_distance_px,
                           nearest_neighbour_distances_px, score_stir_clip, summarise_stir, zero_motion_control)
from .tapvid import (TapVidClip, load_tapvid_pickle, save_tapvid_pickle, tapvid_clip_from_stir,
                     tapvid_normalised_to_xy, tapvid_to_tracks, tracks_to_tapvid, xy_to_tapvid_normalised,
                     xy_to_tapvid_query_tyx)

__all__ += ["LatencyConfig", "LatencyStats", "latency_stats", "pooled_latency_stats",
            "EvalReport", "ReportConfig", "build_report", "format_markdown", "format_table", "plot_mee_over_duration",
            "write_results_json", "EvalConfig", "EvalJob", "load_records", "run_evaluation", "run_job",
            "DenseTruth", "LoadedSTIRClip", "STIRClip", "discover_stir_clips", "load_stir_clip",
            "segmentation_centres_xy", "STIRClipScore", "STIRMetricsConfig", "STIRSummary", "chamfer_distance_px",
            "nearest_neighbour_distances_px", "score_stir_clip", "summarise_stir", "zero_motion_control",
            "TapVidClip", "load_tapvid_pickle", "save_tapvid_pickle", "tapvid_clip_from_stir",
            "tapvid_normalised_to_xy", "tapvid_to_tracks", "tracks_to_tapvid", "xy_to_tapvid_normalised",
            "xy_to_tapvid_query_tyx"]
