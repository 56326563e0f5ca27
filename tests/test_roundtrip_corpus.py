"""tools/roundtrip_corpus.py: the points returned, pooled over clips of different sizes."""
from __future__ import annotations

from tool_modules import load_tool


def test_pooled_returns_weigh_every_point_alike():
    tool = load_tool("roundtrip_corpus")
    results = {  # returned_pct are shares of all the clip's points, as round_trip_scores gives them
        "small": {"amfst4": {"points": 7, "returned_pct": {"4": 100.0 * 3 / 7}},
                  "reference": {"points": 7, "returned_pct": {"4": 0.0}}},
        "large": {"amfst4": {"points": 200, "returned_pct": {"4": 50.0}},
                  "reference": {"points": 200, "returned_pct": {"4": 40.0}}},
        "other": {"reference": {"points": 10, "returned_pct": {"4": 100.0}}},  # amfst4 did not run here
    }
    assert tool.pooled_returned(results, "amfst4") == (103, 207)  # the mean of the shares would be 46.4 %
    assert tool.pooled_returned(results, "reference") == (90, 217)
    assert tool.pooled_returned(results, "mfst4") == (0, 0)
