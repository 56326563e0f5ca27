"""Finding a headless Chromium for the browser checks (shared by the tests that load a page)."""
from __future__ import annotations

import os
import shutil

import pytest

__all__ = ["chromium", "needs_chromium"]


def chromium() -> str | None:
    """``AMFST_CHROMIUM``, else the first Chromium/Chrome binary on PATH, else None."""
    env = os.environ.get("AMFST_CHROMIUM")
    if env:
        return env
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


needs_chromium = pytest.mark.skipif(chromium() is None, reason="no Chromium binary found (apt-get install -y "
                                                               "chromium, or set AMFST_CHROMIUM to a binary)")
