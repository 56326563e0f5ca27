"""Helpers for tests of SPEC 5's output-folder rules (:mod:`amfst_cv.io.run_folder`)."""
from __future__ import annotations

import json
from pathlib import Path

from amfst_cv.io.run_folder import LOCK_NAME, MANIFEST_NAME


def earlier_run(out: Path, files: dict[str, str]) -> None:
    """Make ``out`` hold a complete earlier amfst run of ``files`` (name -> text), with its manifest."""
    out.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (out / name).write_text(text)
    (out / MANIFEST_NAME).write_text(json.dumps({"command": "track", "outputs": sorted(files)}))


def visible(out: Path) -> set[str]:
    """The folder's entries without amfst's own bookkeeping (the manifest; a killed run's lock and staging)."""
    return ({p.name for p in out.iterdir() if p.name not in (MANIFEST_NAME, LOCK_NAME) and ".staged-" not in p.name}
            if out.exists() else set())
