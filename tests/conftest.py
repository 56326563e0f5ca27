"""Shared test fixtures."""
from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"
SAMPLES = REPO_ROOT / "samples"


@pytest.fixture
def shared_data():
    """``shared_data(name)`` -> folder ``../shared/data/<name>``, or skip the test when it is absent."""

    def get(name: str) -> Path:
        folder = SHARED_DATA / name
        if not folder.is_dir():
            pytest.skip(f"needs the third-party data folder {folder} (present in CI, absent in a fresh clone)")
        return folder

    return get
