"""The one segmentation stage: what each command's construction gives the segmenter."""
import numpy as np
import pytest

from amfst_cv.segmentation import PromptConfig, SegmentationStage


class Recorder:
    """Segmenter that records its calls and returns a fixed box."""

    name = "recorder"

    def __init__(self):
        self.calls = []

    def reset(self):
        self.calls.append(("reset",))

    def init(self, frame, *, prompts=None, depth_mm=None):
        self.calls.append(("init", prompts, depth_mm))
        return self._box(frame)

    def segment(self, frame, *, depth_mm=None, prev_flow=None):
        self.calls.append(("segment", depth_mm))
        return self._box(frame)

    @staticmethod
    def _box(frame):
        mask = np.zeros(frame.shape[:2], np.uint8)
        mask[2:5, 3:7] = 7
        return mask


class FlatDepth:
    """StereoDepth stand-in: every pixel at 50 mm but a near patch at 20 mm."""

    def compute(self, left, right, *, to_input_view):
        assert to_input_view is False
        depth = np.full(left.shape[:2], 50.0, np.float32)
        depth[4:10, 4:10] = 20.0

        class Result:
            depth_mm = depth

        return Result()


FRAME = np.zeros((24, 32, 3), np.uint8)


def test_without_depth_the_segmenter_sees_the_left_view_alone():
    seg = Recorder()
    stage = SegmentationStage(seg)
    mask = stage(FRAME, FRAME, 0)
    assert mask.dtype == bool and mask.sum() == 12
    stage(FRAME, None, 1)
    assert seg.calls == [("reset",), ("init", None, None), ("segment", None)]
    assert stage.prompts is None and not stage.depth_prompted


def test_depth_and_depth_prompts_on_a_pair():
    seg = Recorder()
    stage = SegmentationStage(seg, depth=FlatDepth(), prompt_config=PromptConfig())
    stage(FRAME, FRAME, 0)
    _, prompts, depth0 = seg.calls[1]
    assert stage.depth_prompted and prompts is stage.prompts and depth0.shape == FRAME.shape[:2]
    stage(FRAME, FRAME, 1)
    assert seg.calls[2][0] == "segment" and seg.calls[2][1] is not None
    stage(FRAME, None, 2)  # no right view: no depth
    assert seg.calls[3] == ("segment", None)


def test_given_prompt_points_replace_the_depth_prompts_and_index_0_restarts():
    seg = Recorder()
    points = [[3.0, 4.0]]
    stage = SegmentationStage(seg, depth=FlatDepth(), prompt_points=points)
    stage(FRAME, FRAME, 0)
    stage(FRAME, FRAME, 0)
    assert [c[0] for c in seg.calls] == ["reset", "init", "reset", "init"]
    np.testing.assert_array_equal(seg.calls[1][1], np.float32(points))
    assert not stage.depth_prompted


def test_bad_construction_and_a_missing_mask():
    with pytest.raises(TypeError, match="segmenter must have a reset"):
        SegmentationStage(object())
    with pytest.raises(TypeError, match="depth must be a StereoDepth"):
        SegmentationStage(Recorder(), depth=object())
    with pytest.raises(TypeError, match="prompt_config must be a PromptConfig"):
        SegmentationStage(Recorder(), prompt_config={})
    with pytest.raises(ValueError, match="prompt_points"):
        SegmentationStage(Recorder(), prompt_points=np.zeros(3))
    seg = Recorder()
    seg.init = lambda frame, **kw: None
    with pytest.raises(TypeError, match="returned no mask for frame 0"):
        SegmentationStage(seg)(FRAME, None, 0)
