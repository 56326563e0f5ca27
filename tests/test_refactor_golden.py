"""The issue-10 refactor (one pipeline, SequenceState, hooks instead of kind branches) changed no track.

The digests were recorded with the code before the refactor (commit 3b60333) and match after it,
bit for bit. Floating-point results depend on the OpenCV and numpy builds, so the test runs only with
the versions the digests were recorded with and says so otherwise.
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
    ("chain", None): "5a4f2f954f7bf452427875ec242a9d341197e4721686f29ad3381ef327725610",
    ("mfst", 4): "cb344f50fd003f7f7cf3e5b75dfe3f2157cd134018c9d3a7657fe04f9e0aaed9",
    ("amfst", 4): "762b1e691346babb2f3c3c3f2a16d91de1fea64b19627b8fbe19d7af4801e031",
}


@pytest.mark.skipif((cv.__version__, np.__version__) != RECORDED_WITH,
                    reason=f"digests recorded with OpenCV {RECORDED_WITH[0]} and numpy {RECORDED_WITH[1]}; "
                           f"this is OpenCV {cv.__version__}, numpy {np.__version__}")
@pytest.mark.parametrize("name,k", list(DIGESTS))
def test_tracks_bit_identical_to_before_the_refactor(name, k):
    clip = SyntheticClip(SynthConfig.hard(seed=3, n_frames=30, width_px=320, height_px=256, n_points=120))
    frames = list(clip.frames())
    masks = [clip.mask(t) if t % 2 else None for t in range(len(frames))]
    digest = hashlib.sha256()
    for r in pipeline.run(frames, clip.query_xy, make_tracker(name, k=k), masks=masks):
        for a in (r.step.positions_xy, r.step.visible, r.step.epe_px, r.step.source_frame):
            digest.update(np.ascontiguousarray(a).tobytes())
    assert digest.hexdigest() == DIGESTS[(name, k)]
