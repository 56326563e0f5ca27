"""``amfst app``: the page in headless Chromium (Playwright with the system browser), and its plain parts.

The browser test starts ``python -m amfst_cv app CLIP --port P`` on a 16-frame synthetic clip, clicks
three points on frame 0, presses "Track", checks that the annotated video plays and that the
downloaded ``tracks.csv`` holds the three clicked points; an uploaded file that is no video shows the
command line's one-line message on the page. It skips with a reason without Gradio, Playwright's
Python package or a Chromium binary (never ``playwright install``: the system browser is used).
Screenshots before and after "Track" are saved in the test's folder.
"""
from __future__ import annotations

import csv
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.cli import main
from amfst_cv.synth import SynthConfig, SyntheticClip
from browser import chromium, needs_chromium

REPO = Path(__file__).resolve().parents[1]
N_FRAMES = 16
#: Where the three clicks land, as fractions of the displayed image's width and height.
CLICKS_FRAC = ((0.25, 0.3), (0.5, 0.5), (0.75, 0.7))
#: Gradio reports the clicked pixel of the picture (integers; the picture is shown scaled): within 2 px.
CLICK_TOL_PX = 2.0
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def clip_path(tmp_path_factory) -> Path:
    clip = SyntheticClip(SynthConfig.small(seed=3, n_frames=N_FRAMES, n_points=8, n_passes=1))
    path = tmp_path_factory.mktemp("app") / "clip.mp4"
    h, w = clip.shape_hw
    vw = cv.VideoWriter(str(path), cv.VideoWriter_fourcc(*"mp4v"), 10.0, (w, h))
    assert vw.isOpened()
    for t in range(clip.n_frames):
        vw.write(clip.frame(t))
    vw.release()
    return path


def test_without_gradio_exits_2_saying_how_to_install(monkeypatch, capsys, clip_path):
    monkeypatch.setitem(sys.modules, "gradio", None)   # makes `import gradio` raise ImportError
    rc = main(["app", str(clip_path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1
    assert err.startswith("amfst app: error: ") and 'pip install "amfst_cv[app]"' in err


def test_bad_video_is_refused_before_serving(capsys, tmp_path):
    pytest.importorskip("gradio", reason="Gradio is not installed (pip install \"amfst_cv[app]\")")
    rc = main(["app", str(tmp_path / "missing.mp4")])
    assert rc == 2
    assert capsys.readouterr().err.strip() == f"amfst app: error: video {tmp_path / 'missing.mp4'} does not exist"


def test_run_track_is_amfst_track(clip_path, tmp_path):
    """The page's run is the command's: its outputs, its equivalent command line, its one-line errors."""
    import json

    from amfst_cv.cli.app_cmd import run_track

    seen = []
    out, line = run_track(str(clip_path), np.float32([[40, 40], [80, 60]]), "mfst", 3, str(tmp_path),
                          on_frame=lambda r, n: seen.append((r.index, n)))
    assert out is not None, line
    assert line.startswith("tracked 2 points through 16 frames with mfst3")
    assert seen == [(i, N_FRAMES) for i in range(N_FRAMES)]
    run = json.loads((out / "run.json").read_text())
    assert run["command"][:2] == ["amfst", "track"] and "--export" in run["command"]
    for name in ("annotated.mp4", "tracks.csv", "tracks.npz", "annotations.xml", "track_counts.png",
                 "track_reliable.png"):
        assert (out / name).is_file(), name
    out, line = run_track(str(clip_path), np.float32([[400, 40]]), "amfst", 4, str(tmp_path))
    assert out is None
    assert line.startswith("amfst track: error: points file ") and "outside the 160x128 image" in line


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url: str, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"amfst app exited with {proc.returncode}: {proc.stderr.read()}")
        try:
            with urllib.request.urlopen(url, timeout=2) as resp:
                if resp.status == 200:
                    return
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            time.sleep(0.3)
    raise AssertionError(f"amfst app did not answer on {url} within {timeout_s:.0f} s")


@pytest.fixture
def server(clip_path):
    pytest.importorskip("gradio", reason="Gradio is not installed (pip install \"amfst_cv[app]\")")
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "amfst_cv", "app", str(clip_path), "--port", str(port), "-q"],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        url = f"http://127.0.0.1:{port}/"
        _wait_http(url, proc)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@needs_chromium
@pytest.mark.slow
def test_click_three_points_track_play_download(server, tmp_path):
    sync = pytest.importorskip("playwright.sync_api", reason="Playwright's Python package is not installed "
                                                             "(pip install playwright; the system Chromium is used)")
    with sync.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium(), args=CHROMIUM_ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 1100}, accept_downloads=True)
            page.goto(server)
            img = page.locator("#frame0 img")
            img.wait_for(timeout=30_000)
            page.wait_for_function("() => document.querySelector('#frame0 img').naturalWidth > 0")
            box = img.bounding_box()
            natural_w, natural_h = page.evaluate(
                "() => { const i = document.querySelector('#frame0 img'); return [i.naturalWidth, i.naturalHeight]; }")
            assert (natural_w, natural_h) == (160, 128)
            # the picture is centred in the element, shrunk to fit but never enlarged (object-fit: scale-down)
            assert page.evaluate("() => getComputedStyle(document.querySelector('#frame0 img')).objectFit") \
                == "scale-down"
            scale = min(1.0, box["width"] / natural_w, box["height"] / natural_h)
            left = (box["width"] - natural_w * scale) / 2
            top = (box["height"] - natural_h * scale) / 2
            expected = []
            for n, (fx, fy) in enumerate(CLICKS_FRAC, start=1):
                img.click(position={"x": left + natural_w * scale * fx, "y": top + natural_h * scale * fy})
                sync.expect(page.locator("#points-count")).to_contain_text(f"{n} points", timeout=15_000)
                expected.append((fx * natural_w, fy * natural_h))
            page.screenshot(path=str(tmp_path / "app_before_track.png"), full_page=True)

            page.locator("#track").click()
            download_csv = page.locator("#download-tracks-csv")
            download_csv.wait_for(state="visible", timeout=120_000)
            sync.expect(page.locator("#message")).to_contain_text("tracked 3 points through 16 frames")
            page.wait_for_selector("#result-video video", timeout=30_000)
            played = page.evaluate("""async () => {
                const v = document.querySelector('#result-video video');
                v.muted = true;
                await v.play();
                await new Promise(r => setTimeout(r, 700));
                return {time: v.currentTime, width: v.videoWidth, error: v.error ? v.error.code : null}; }""")
            assert played["error"] is None and played["width"] == 160 and played["time"] > 0, played
            page.screenshot(path=str(tmp_path / "app_after_track.png"), full_page=True)

            with page.expect_download() as info:
                download_csv.click()
            assert info.value.suggested_filename == "tracks.csv"
            with open(info.value.path(), newline="") as fh:
                rows = list(csv.DictReader(fh))

            # a bad input: the command line's one-line message on the page, no traceback
            junk = tmp_path / "junk.mp4"
            junk.write_bytes(b"definitely not a video")
            page.locator("#upload input[type=file]").set_input_files(str(junk))
            sync.expect(page.locator("#message")).to_contain_text("amfst track: error: cannot read video ",
                                                                  timeout=30_000)
            sync.expect(page.locator("#message")).to_contain_text("OpenCV could not open it")
            assert "Traceback" not in page.content()
        finally:
            browser.close()
    assert {int(r["point_id"]) for r in rows} == {0, 1, 2}
    assert len(rows) == 3 * N_FRAMES
    first = sorted((int(r["point_id"]), float(r["x"]), float(r["y"])) for r in rows if r["frame"] == "0")
    for (_, x, y), (ex, ey) in zip(first, expected):
        assert abs(x - ex) <= CLICK_TOL_PX and abs(y - ey) <= CLICK_TOL_PX, (first, expected)
