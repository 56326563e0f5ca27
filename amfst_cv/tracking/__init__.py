"""Trackers (chain, MFST-k, A-MFST-k), their frame memory and the pure selection maths.

Layout: ``config`` (TrackerConfig, kinds, k ranges), ``state`` (Step,
SequenceState, PreparedFrame), ``trackers`` (the method), ``back_check`` (one
candidate's forward-backward check and its searches), ``factory``
(make_tracker and the short-name parser), ``selection`` (pure maths),
``parts`` (scorer, coherence filter, guess policy), ``motion``,
``propagation``, ``prior``, ``memory``, ``timed_flow`` (the flow calls and their clock).
"""
from .config import DEFAULT_K, K_RANGES, PAPER_VARIANT, TRACKER_KINDS, TrackerConfig, check_k
from .factory import make_tracker, parse_tracker_spec, tracker_from_spec
from .memory import FrameMemory, FrameRecord
from .parts import CoherenceFilter, GuessPolicy, Scorer, parts_from_config
from .selection import (amfst_choose_frames, amfst_objective_matrix, best_candidate, chained_score, endpoint_error,
                        excluded_candidates, mfst_candidate_frames, mfst_reach_frames, occlusion_rule)
from .state import PreparedFrame, SequenceState, Step
from .trackers import AMFSTTracker, ChainTracker, MFSTTracker, Tracker

__all__ = ["FrameMemory", "FrameRecord", "amfst_choose_frames", "amfst_objective_matrix", "best_candidate",
           "chained_score", "endpoint_error", "excluded_candidates", "mfst_candidate_frames", "mfst_reach_frames",
           "occlusion_rule", "DEFAULT_K", "K_RANGES", "PAPER_VARIANT", "TRACKER_KINDS", "AMFSTTracker", "ChainTracker",
           "MFSTTracker", "Tracker", "PreparedFrame", "SequenceState", "Step", "TrackerConfig", "check_k",
           "make_tracker", "parse_tracker_spec", "tracker_from_spec", "Scorer", "CoherenceFilter", "GuessPolicy",
           "parts_from_config"]
