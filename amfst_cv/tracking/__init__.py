"""Trackers (chain, MFST-k, A-MFST-k), their frame memory and the pure selection maths."""
from .memory import FrameMemory, FrameRecord
from .selection import (amfst_choose_frames, amfst_objective_matrix, best_candidate, chained_score, endpoint_error,
                        excluded_candidates, mfst_candidate_frames, mfst_reach_px, occlusion_rule)
from .parts import CoherenceFilter, GuessPolicy, Scorer, parts_from_config
from .trackers import (DEFAULT_K, K_RANGES, PAPER_VARIANT, TRACKER_KINDS, AMFSTTracker, ChainTracker, MFSTTracker,
                       PreparedFrame, Step,
                       TrackerConfig, make_tracker, parse_tracker_spec, tracker_from_spec)
from .video import iter_steps, track_video

__all__ = ["FrameMemory", "FrameRecord", "amfst_choose_frames", "amfst_objective_matrix", "best_candidate",
           "chained_score", "endpoint_error", "excluded_candidates", "mfst_candidate_frames", "mfst_reach_px",
           "occlusion_rule", "DEFAULT_K", "K_RANGES", "PAPER_VARIANT", "TRACKER_KINDS", "AMFSTTracker", "ChainTracker",
           "MFSTTracker", "PreparedFrame", "Step", "TrackerConfig", "make_tracker", "parse_tracker_spec",
           "tracker_from_spec",
           "iter_steps", "track_video", "Scorer", "CoherenceFilter", "GuessPolicy", "parts_from_config"]
