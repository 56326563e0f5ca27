"""tools/hard_sweep.py: the hard_v1-style clips' severity knobs do what they claim (tiny clips, a few seconds)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from tool_modules import load_tool

REPO_ROOT = Path(__file__).resolve().parents[1]
MAKE_HARD = REPO_ROOT.parent / "shared" / "bench" / "hard_v1" / "make_hard.py"
CHOLEC_FRAMES = Path(os.environ.get("CHOLEC_FRAMES", REPO_ROOT.parent / "shared" / "data" / "cholecseg8k_clip" / "frames"))
TINY = {"n_frames": 12, "size_px": 128}
SEED = 500


@pytest.fixture(scope="module")
def hs():
    """The tool as a module, or skip without the third-party generator or its frames."""
    if not MAKE_HARD.exists():
        pytest.skip(f"needs the third-party hard_v1 generator {MAKE_HARD} (absent in a fresh clone)")
    if not CHOLEC_FRAMES.is_dir():
        pytest.skip(f"needs the third-party CholecSeg8k frames {CHOLEC_FRAMES} (absent in a fresh clone)")
    return load_tool("hard_sweep")


@pytest.fixture(scope="module")
def off(hs):
    """Overrides with every condition switched off (the first pass does not rest either)."""
    return {**hs.BASE, "dwell_frames": 0}


@pytest.fixture(scope="module")
def base_clip(hs, off):
    """The tiny clip with every condition off and the default (seed-derived) noise."""
    return hs.render_clip(SEED, overrides=off, **TINY)


def _mad(a: list, b: list) -> np.ndarray:
    """Mean absolute difference per frame, (T,) grey levels."""
    return np.array([np.abs(x.astype(np.float64) - y).mean() for x, y in zip(a, b)])


def _same_truth(c1, c2) -> None:
    for x, y in zip(c1[1:], c2[1:]):
        np.testing.assert_array_equal(x, y)


def test_shapes_and_truth_layout(base_clip):
    frames, tracks_xy, occluded, query_xy = base_clip
    assert len(frames) == TINY["n_frames"] and frames[0].shape == (128, 128, 3) and frames[0].dtype == np.uint8
    n = query_xy.shape[0]
    assert n > 100 and tracks_xy.shape == (TINY["n_frames"], n, 2) and tracks_xy.dtype == np.float32
    assert occluded.shape == (TINY["n_frames"], n) and occluded.dtype == bool
    np.testing.assert_array_equal(query_xy, tracks_xy[0])
    assert occluded.any()  # the instruments are always there


def test_another_noise_seed_changes_only_the_noise(hs, off):
    c1 = hs.render_clip(SEED, overrides=off, noise_seed=1, **TINY)
    c2 = hs.render_clip(SEED, overrides=off, noise_seed=2, **TINY)
    _same_truth(c1, c2)
    mad = _mad(c1[0], c2[0])  # two independent N(0, 2.5) noises: about 2.8 grey levels apart, less where clipped
    assert (mad > 1.0).all() and (mad < 4.0).all(), mad


def test_jolt_moves_the_truth_in_the_jolt_frames_only(hs, off, base_clip):
    jolt = hs.render_clip(SEED, overrides={**off, "jolt_px": 20}, **TINY)
    d = np.abs(jolt[1] - base_clip[1])  # (T, N, 2)
    moved = d[..., 0].max(1) > 1.0
    assert moved.any() and not moved.all(), d[..., 0].max(1)  # a few frames near the end (frames 200-252 of 300)
    assert d[..., 1].max() == 0  # the jolt is horizontal
    assert (_mad(jolt[0], base_clip[0])[moved] > 1.0).all()


def test_zoom_spreads_the_final_truth(hs, off, base_clip):
    zoom = hs.render_clip(SEED, overrides={**off, "zoom": 1.5}, **TINY)
    spread, spread0 = (np.linalg.norm(c[1][-1] - c[1][-1].mean(0), axis=1).mean() for c in (zoom, base_clip))
    assert spread > 1.4 * spread0, (spread, spread0)


def test_spots_change_the_frames_not_the_truth(hs, off, base_clip):
    spots = hs.render_clip(SEED, overrides={**off, "spots": 8}, **TINY)
    _same_truth(spots, base_clip)
    assert (_mad(spots[0], base_clip[0]) > 0.5).all()  # the same noise: only the spots differ
    saturated, saturated0 = (np.mean([(f.min(2) > 240).mean() for f in c[0]]) for c in (spots, base_clip))
    assert saturated > 5 * saturated0 + 1e-4, (saturated, saturated0)  # small white blobs at 128 px


def test_drop_keeps_every_second_rendered_frame(hs, off):
    dropped = hs.render_clip(SEED, overrides={**off, "drop": 1}, **TINY)
    full = hs.render_clip(SEED, overrides=off, n_frames=2 * TINY["n_frames"], size_px=TINY["size_px"])
    assert len(dropped[0]) == TINY["n_frames"]
    np.testing.assert_array_equal(dropped[1], full[1][::2])
    np.testing.assert_array_equal(dropped[2], full[2][::2])


def test_unknown_or_negative_knob_is_refused(hs):
    params = hs.draw_params(SEED)
    with pytest.raises(ValueError, match="unknown override"):
        hs.apply_overrides(params, {"zooom": 1.2})
    with pytest.raises(ValueError, match=">= 0"):
        hs.apply_overrides(params, {"smoke": -0.1})


def _finished_sweep(path, conditions, *, complete=True, size=384):
    """A hard_sweep.json as a finished run writes it, with one seed and one tracker."""
    import json
    runs = [{"condition": c, "severity": s, "seed": SEED, "tracker": "amfst4", "d_avg": 100.0 - 5 * i,
             "occ_mee_px": 1.0, "false_hidden_pct": float(i), "track_s": 1.0}
            for c, (_, severities, _) in conditions.items() for i, s in enumerate(severities)]
    doc = {"config": {}, "frames": 150, "size": size, "trackers": ["amfst4"], "seed0": SEED, "metrics": "m",
           "seeds": 1, "base": {}, "conditions": conditions, "clips": [], "runs": runs, "complete": complete}
    path.write_text(json.dumps(doc))
    return path


def test_replot_merges_two_halves_and_refuses_mismatched_ones(hs, tmp_path, capsys):
    import json
    names = list(hs.CONDITIONS)
    a = _finished_sweep(tmp_path / "a.json", {c: hs.CONDITIONS[c] for c in names[:2]})
    b = _finished_sweep(tmp_path / "b.json", {c: hs.CONDITIONS[c] for c in names[2:4]})
    assert hs.main(["--out", str(tmp_path / "out"), "--replot", str(a), str(b)]) == 0
    merged = json.loads((tmp_path / "out" / "hard_sweep.json").read_text())
    assert list(merged["conditions"]) == names[:4] and merged["complete"]
    assert len(merged["runs"]) == sum(len(hs.CONDITIONS[c][1]) for c in names[:4])
    assert (tmp_path / "out" / "hard_sweep.png").stat().st_size > 10_000
    assert f"| {names[3]} | amfst4 |" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="more than one file"):
        hs.main(["--out", str(tmp_path / "out"), "--replot", str(a), str(a)])
    c = _finished_sweep(tmp_path / "c.json", {names[4]: hs.CONDITIONS[names[4]]}, size=256)
    with pytest.raises(SystemExit, match="size differ"):
        hs.main(["--out", str(tmp_path / "out"), "--replot", str(a), str(c)])
    d = _finished_sweep(tmp_path / "d.json", {names[4]: hs.CONDITIONS[names[4]]}, complete=False)
    with pytest.raises(SystemExit, match="did not finish"):
        hs.main(["--out", str(tmp_path / "out"), "--replot", str(a), str(d)])
