"""The ``amfst synth`` sub-command, run through ``main([...])``."""
from __future__ import annotations

import numpy as np
import pytest

from amfst_cv.cli import main


def test_synth_single_clip_stereo(tmp_path, capsys):
    out = tmp_path / "clip"
    code = main(["synth", str(out), "--preset", "small", "--frames", "8", "--points", "16", "--seed", "4",
                 "--stereo", "-q"])
    assert code == 0
    assert "amfst synth: wrote" in capsys.readouterr().out  # -q silences progress bars, not the summary
    assert (out / "video.mp4").stat().st_size > 0 and (out / "right.mp4").stat().st_size > 0
    with np.load(out / "gt.npz") as gt:
        assert gt["tracks_xy"].shape == (8, 16, 2)
        assert gt["occluded"].shape == (8, 16)
        assert gt["masks_packed"].shape == (8, 128, 20)
    import json
    with np.load(out / "gt.npz") as gt:
        assert json.loads(str(gt["config"]))["seed"] == 4


def test_synth_mono_has_no_right_video(tmp_path, capsys):
    out = tmp_path / "mono"
    assert main(["synth", str(out), "--preset", "small", "--frames", "5", "--points", "8",
                 "--set", "noise_sigma=0"]) == 0
    assert (out / "video.mp4").is_file() and not (out / "right.mp4").exists()
    assert "occluded at least once" in capsys.readouterr().out
    with np.load(out / "gt.npz") as gt:
        import json
        assert json.loads(str(gt["config"]))["noise_sigma"] == 0


def test_synth_stir_layout(tmp_path, capsys):
    code = main(["synth", str(tmp_path / "stir"), "--stir-layout", "--clips", "2", "--preset", "small",
                 "--frames", "6", "--seed", "1"])
    assert code == 0
    assert "2 clip(s)" in capsys.readouterr().out
    root = tmp_path / "stir" / "synth"
    assert (root / "calib.json").is_file()
    for i in (0, 1):
        assert (root / "left" / f"seq{i:02d}" / "frames" / "000000ms-000240ms-synth.mp4").is_file()
        assert (root / "right" / f"seq{i:02d}" / "frames" / "000000ms-000240ms-synth.mp4").is_file()
        assert (root / "left" / f"seq{i:02d}" / "segmentation" / "icgstartseg.png").is_file()
        assert (root / "left" / f"seq{i:02d}" / "gt.npz").is_file()


@pytest.mark.parametrize("argv, message", [
    (["--frames", "-3"], "--frames must be >= 2"),
    (["--clips", "0", "--stir-layout"], "--clips must be >= 1"),
    (["--points", "-1"], "--points must be >= 1"),
    (["--set", "zoom_max=5"], "zoom_max"),
    (["--set", "nope=1"], "unknown key"),
    (["--clips", "3"], "--clips needs --stir-layout"),
])
def test_synth_bad_input_exit_2(tmp_path, capsys, argv, message):
    code = main(["synth", str(tmp_path / "o"), "--preset", "small", *argv])
    assert code == 2
    assert message in capsys.readouterr().err


def test_synth_out_is_a_file_exit_2(tmp_path, capsys):
    f = tmp_path / "file.txt"
    f.write_text("x")
    assert main(["synth", str(f), "--preset", "small", "--frames", "4"]) == 2
    assert "is a file" in capsys.readouterr().err
