"""The issue-10 refactor (one pipeline, SequenceState, hooks instead of kind branches) changed no track.

The digests were recorded with the code before the refactor (commit 3b60333) and matched after it,
bit for bit, and after the issue-23 split of the tracking package. The recovery defaults of issue 24
(``hidden_follows_guess``, ``wide_recovery``, ``second_guess_px``, ``assign_from="all"``) change MFST's and
A-MFST's tracks on purpose; their digests were recorded again then (chain's did not change). The options of
2026-12-22 (``motion.hidden_corner_px``, ``measured_map``, ``pin_spacing="log"``) change the tracks again,
the chain's too (its global fit leaves out the corners next to hidden points); with the three turned off
the tracks are bit for bit those of the day before (``BEFORE_2026_12_22``). ``collapse_share`` (round 3c)
does not trigger on this clip: the digests stayed. ``restore_gate_px`` (round 3e, on by default) changes
MFST's and A-MFST's tracks again (not the chain's, which restores nothing); it is off in
``BEFORE_2026_12_22``. ``drift_gate_px`` (round 3f, on by default) does not trigger on this clip (no point
departs 25 px from its neighbourhood in 30 frames): the digests stayed; it is off in ``BEFORE_2026_12_22``.
``motion.max_bend_fraction`` (round 3g, on by default) changes all three (frames of this clip whose homography
bends more than 2 % of the half-diagonal get the affine fit): the digests were recorded again with it; it is
off in ``BEFORE_2026_12_22``. Floating-point results depend
on the OpenCV and numpy builds, so the test runs only with the versions the digests were recorded with and
says so otherwise.
"""
from __future__ import annotations

import hashlib

import cv2 as cv
import numpy as np
import pytest

from amfst_cv import pipeline
from amfst_cv.synth import SynthConfig, SyntheticClip
from amfst_cv.tracking import make_tracker

RECORDED_WITH = ("5.1.0", "2.4.6")  # cv2.__version__, numpy.__version__
DIGESTS = {
    ("chain", None): "f013b82f40487e0b62e26ce70f01468fd3c639a4abebad0bcded5f0a28e71d80",
    ("mfst", 4): "3bb1243ea8d28d7e19d34bef99b5fdb288e3df51192c99ab9ff757771557690f",
    ("amfst", 4): "b1a4ff980e4338db932791966fdc76137900a2a7e68de8ee776c02f174001ca6",
}
#: the defaults of 2026-12-21, and their digests
BEFORE_2026_12_22 = {"motion": {"hidden_corner_px": 0.0, "max_bend_fraction": 0.0}, "measured_map": False,
                     "pin_spacing": "newest", "restore_gate_px": 0.0, "drift_gate_px": 0.0}
DIGESTS_BEFORE = {
    ("chain", None): "5a4f2f954f7bf452427875ec242a9d341197e4721686f29ad3381ef327725610",
    ("mfst", 4): "c187c080890422cd9586cc32dfa29e1d2a8393c3ae028d3a1685ca2977de7b03",
    ("amfst", 4): "8ac896f361a067cb684990a67a534ced43cb56accb53347f2931ebd8bebca430",
}


@pytest.mark.skipif((cv.__version__, np.__version__) != RECORDED_WITH,
                    reason=f"digests recorded with OpenCV {RECORDED_WITH[0]} and numpy {RECORDED_WITH[1]}; "
                           f"this is OpenCV {cv.__version__}, numpy {np.__version__}")
@pytest.mark.parametrize("name,k,config", [(n, k, None) for n, k in DIGESTS]
                         + [(n, k, BEFORE_2026_12_22) for n, k in DIGESTS_BEFORE])
def test_tracks_bit_identical_to_before_the_refactor(name, k, config):
    clip = SyntheticClip(SynthConfig.hard(seed=3, n_frames=30, width_px=320, height_px=256, n_points=120))
    frames = list(clip.frames())
    masks = [clip.mask(t) if t % 2 else None for t in range(len(frames))]
    digest = hashlib.sha256()
    for r in pipeline.run(frames, clip.query_xy, make_tracker(name, k=k, config=config), masks=masks):
        for a in (r.step.positions_xy, r.step.visible, r.step.epe_px, r.step.source_frame):
            digest.update(np.ascontiguousarray(a).tobytes())
    assert digest.hexdigest() == (DIGESTS if config is None else DIGESTS_BEFORE)[(name, k)]
