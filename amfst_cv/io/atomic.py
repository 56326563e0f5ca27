"""Atomic file writes: a crash never leaves a half-written file under the final name.

The data is written to a temporary file in the destination's folder (same
file system), flushed, then moved over the final name with ``os.replace``,
which is atomic on POSIX and Windows.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_write_path", "atomic_write_text", "atomic_write_bytes"]

# mkstemp creates files readable by their owner only; the final file gets the
# permissions an ordinary open() would give it. The umask is read once, at
# import (reading it means setting it, which is not thread-safe later).
_UMASK = os.umask(0)
os.umask(_UMASK)
_FILE_MODE = 0o666 & ~_UMASK


@contextlib.contextmanager
def atomic_write_path(path: str | os.PathLike, *, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` on success.

    The temporary name keeps the final suffix (or ``suffix``) so that writers
    choosing a format by extension (``np.savez``, ``cv.VideoWriter``,
    ``matplotlib``) behave as for the final name. On an exception the
    temporary file is removed and the final file, if any, is untouched.

    Parameters
    ----------
    path : path-like
        Final file name.
    suffix : str, optional
        Suffix of the temporary file (default: that of ``path``).
    """
    final = Path(path)
    if final.is_dir():
        raise IsADirectoryError(f"cannot write {final}: it is a folder")
    if not final.parent.is_dir():
        raise NotADirectoryError(f"cannot write {final}: folder {final.parent} does not exist")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=suffix if suffix is not None else final.suffix,
                                    dir=final.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write_text(path: str | os.PathLike, text: str, *, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_write_path(path) as tmp:
        tmp.write_text(text, encoding=encoding)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write_path(path) as tmp:
        tmp.write_bytes(data)
