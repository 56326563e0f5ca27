"""``report.html`` of ``amfst track``, ``roundtrip`` and ``eval``: written by default, skipped with ``--no-report``,
self-contained (every file it references exists beside it), never partial, and checked in a real browser.

The browser check runs headless Chromium on a copy of each page with a small script injected at the top of
``<head>`` (``window`` error capture, ``console.error`` capture; after ``load`` and the video's ``loadeddata``
it writes every image's ``naturalWidth``, the video's ``readyState`` and ``duration`` and the captured errors
into the DOM, read back with ``--dump-dom``). It is skipped, with the reason, when no Chromium binary is found
(``apt-get install -y chromium``, or point ``AMFST_CHROMIUM`` at a binary).
"""
from __future__ import annotations

import html
import json
import re
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest

from amfst_cv.cli import main

from browser import chromium, needs_chromium
from run_folders import visible
from test_cli_track import _frames, _write_video

N_FRAMES, FPS = 12, 10.0
GRID_PX = 16




class _Refs(HTMLParser):
    """Every ``src`` and ``href`` of a page, and the tags seen."""

    def __init__(self) -> None:
        super().__init__()
        self.refs: list[tuple[str, str]] = []
        self.tags: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        for key, value in attrs:
            if key in ("src", "href") and value is not None:
                self.refs.append((tag, value))


def _refs(page: Path) -> _Refs:
    parser = _Refs()
    parser.feed(page.read_text(encoding="utf-8"))
    return parser


def _assert_self_contained(page: Path) -> list[str]:
    """Every reference is relative and names an existing file beside the page; returns the file references."""
    files = []
    for tag, ref in _refs(page).refs:
        if ref.startswith("#"):
            continue
        assert not re.match(r"^[a-z]+:", ref) and not ref.startswith("//"), f"{tag} refers outside the folder: {ref}"
        assert (page.parent / ref).is_file(), f"{page.name} refers to {ref}, which does not exist"
        files.append(ref)
    return files


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    clip = _write_video(root / "clip.mp4", _frames(n=N_FRAMES), fps=FPS)
    track = root / "track"
    assert main(["track", clip, "--grid", str(GRID_PX), "--tracker", "amfst", "--frames", "3", "--out", str(track),
                 "-q"]) == 0
    roundtrip = root / "roundtrip"
    assert main(["roundtrip", clip, "--grid", str(GRID_PX), "--max-frames", "8", "--out", str(roundtrip), "-q"]) == 0
    return {"clip": clip, "track": track, "roundtrip": roundtrip, "root": root}


def test_track_page_is_written_and_refers_only_to_files_beside_it(runs):
    page = runs["track"] / "report.html"
    files = _assert_self_contained(page)
    refs = _refs(page)
    assert "video" in refs.tags and ("video", "annotated.mp4") in refs.refs
    pngs = [f for f in files if f.endswith(".png")]
    assert {"track_counts.png", "track_latency.png", "track_reliable.png"} <= set(pngs)
    assert any(f.startswith("decision_") and f.endswith("_epe.png") for f in pngs)
    assert any(f.endswith("_sources.png") for f in pngs)
    text = page.read_text(encoding="utf-8")
    assert "How to read this page" in text and "<style>" in text
    run = json.loads((runs["track"] / "run.json").read_text())
    assert "report.html" in run["outputs"]
    assert html.escape(run["command"][0]) in text and "tau_px" in text       # command and parameters
    assert not [p.name for p in runs["track"].iterdir() if ".staged-" in p.name]


def test_no_report_writes_no_page(runs, tmp_path):
    out = tmp_path / "plain"
    assert main(["track", runs["clip"], "--grid", str(GRID_PX), "--out", str(out), "--no-report", "-q"]) == 0
    assert visible(out) == {"annotated.mp4", "run.json", "tracks.csv", "tracks.npz"}
    rt = tmp_path / "rt"
    assert main(["roundtrip", runs["clip"], "--grid", "24", "--max-frames", "4", "--out", str(rt), "--no-report",
                 "-q"]) == 0
    assert visible(rt) == {"roundtrip.json", "roundtrip.png"}


def test_a_failing_page_leaves_no_partial_output(runs, tmp_path, monkeypatch):
    from amfst_cv.cli import track_cmd

    def broken(*args, **kwargs):
        raise RuntimeError("plot failed")

    monkeypatch.setattr(track_cmd, "build_track_report", broken)
    out = tmp_path / "failed"
    assert main(["track", runs["clip"], "--grid", str(GRID_PX), "--out", str(out), "-q"]) == 1
    assert not out.exists() or list(out.iterdir()) == []


def test_roundtrip_page_has_the_map_and_the_reference_table(runs):
    page = runs["roundtrip"] / "report.html"
    assert _assert_self_contained(page) == ["roundtrip.png"]
    text = page.read_text(encoding="utf-8")
    doc = json.loads((runs["roundtrip"] / "roundtrip.json").read_text())
    assert "reference (OpenCV lk_track recipe)" in text and "amfst4" in text
    assert f"{doc['reference']['far_visible_pct']:.1f}" in text


def test_eval_page_has_the_tables_plot_and_record_links(tmp_path):
    from test_stir_loader import write_tiny_stir_clip

    data = tmp_path / "data"
    write_tiny_stir_clip(data, "01", "seq00", n_frames=13, velocity_xy=(0.5, 0.25), start_ms=0)
    out = tmp_path / "eval"
    assert main(["eval", str(data), "--trackers", "chain", "--no-dense-truth", "--out", str(out), "-q"]) == 0
    page = out / "report.html"
    files = _assert_self_contained(page)
    assert "mee_over_duration.png" in files and any(f.startswith("clips/") and f.endswith(".json") for f in files)
    text = page.read_text(encoding="utf-8")
    assert "Ablation table" in text and "zero motion" in text and "Failures" in text
    assert "<table>" in text and "| method" not in text                      # an HTML table, not Markdown
    assert main(["eval", str(data), "--trackers", "chain", "--no-dense-truth", "--out", str(tmp_path / "e2"),
                 "--no-report", "-q"]) == 0
    assert not (tmp_path / "e2" / "report.html").exists()


# ----------------------------------------------------------------------------------------------------------
# a real browser
# ----------------------------------------------------------------------------------------------------------

_PROBE = """<script>
window.__amfstErrors = [];
window.addEventListener("error", (e) => {
  const t = e.target;
  if (t && t !== window && (t.src || t.currentSrc)) {
    window.__amfstErrors.push("failed to load " + (t.getAttribute("src") || t.currentSrc));
  } else {
    window.__amfstErrors.push("error: " + e.message);
  }
}, true);
window.onerror = (message) => { window.__amfstErrors.push("onerror: " + message); };
const __amfstConsoleError = console.error;
console.error = (...args) => { window.__amfstErrors.push("console.error: " + args.join(" ")); __amfstConsoleError(...args); };
window.addEventListener("load", () => {
  const v = document.querySelector("video");
  let done = false;
  const finish = () => {
    if (done) { return; }
    done = true;
    const out = document.createElement("pre");
    out.id = "amfst-check";
    out.textContent = JSON.stringify({
      images: Array.from(document.images).map((i) => [i.getAttribute("src"), i.naturalWidth]),
      video: v ? {readyState: v.readyState, duration: v.duration, error: v.error ? v.error.code : null} : null,
      errors: window.__amfstErrors});
    document.body.appendChild(out);
  };
  if (!v || v.readyState >= 2 || v.error || v.networkState === 3) { finish(); } else {
    v.addEventListener("loadeddata", finish, {once: true});
    v.addEventListener("error", finish, {once: true});
    setTimeout(finish, 4000);  // virtual time: report what loaded rather than hang
  }
});
</script>"""


def _chromium_cmd(tmp_path: Path, *extra: str) -> list[str]:
    return [chromium(), "--headless=new", "--no-sandbox", "--disable-gpu", "--autoplay-policy=no-user-gesture-required",
            f"--user-data-dir={tmp_path / 'profile'}", *extra]


def _browser_check(page: Path, tmp_path: Path) -> dict:
    """Load a probed copy of ``page`` (same folder, so relative references resolve); the probe's result."""
    probed = page.with_name(".probe-" + page.name)
    probed.write_text(page.read_text(encoding="utf-8").replace("<head>", "<head>\n" + _PROBE, 1), encoding="utf-8")
    try:
        run = subprocess.run(_chromium_cmd(tmp_path, "--virtual-time-budget=5000", "--dump-dom", probed.as_uri()),
                             capture_output=True, text=True, timeout=120)
    finally:
        probed.unlink()
    match = re.search(r'<pre id="amfst-check">([^<]*)</pre>', run.stdout)
    assert match, f"no probe result in the dumped DOM (rc {run.returncode}): {run.stdout[-400:]!r} {run.stderr[-400:]!r}"
    result = json.loads(html.unescape(match.group(1)))
    print(f"browser check {page.parent.name}/{page.name}: {json.dumps(result)}")
    return result


@needs_chromium
def test_track_page_loads_in_headless_chromium(runs, tmp_path):
    page = runs["track"] / "report.html"
    result = _browser_check(page, tmp_path)
    assert result["errors"] == []
    assert len(result["images"]) >= 5 and all(width > 0 for _, width in result["images"]), result["images"]
    video = result["video"]
    assert video is not None and video["error"] is None and video["readyState"] >= 2, video
    assert video["duration"] == pytest.approx(N_FRAMES / FPS, abs=0.1), video
    shot = tmp_path / "track.png"
    subprocess.run(_chromium_cmd(tmp_path, f"--screenshot={shot}", "--window-size=1280,2400", page.as_uri()),
                   capture_output=True, timeout=120)
    assert shot.is_file() and shot.stat().st_size > 10_000


@needs_chromium
def test_roundtrip_page_loads_in_headless_chromium(runs, tmp_path):
    result = _browser_check(runs["roundtrip"] / "report.html", tmp_path)
    assert result["errors"] == [] and result["video"] is None
    assert [src for src, _ in result["images"]] == ["roundtrip.png"] and result["images"][0][1] > 0
