"""Output folders that hold one run (SPEC 5): staging, a manifest of the run's files, a lock.

Every ``amfst`` command that writes a folder goes through one :class:`RunFolder`:

- **Validation first.** The folder must be creatable and writable, and no input may lie inside it
  (a run would overwrite its own input, or mix it with its outputs): both are
  :class:`~amfst_cv.errors.InputError` before anything is created.
- **Lock.** ``.amfst-run.lock`` holds the running process's id. The lock is an ``flock`` on that
  file, which the kernel releases when the process dies however it dies, so a killed run's lock
  is taken over by the next run without any guessing from pids; a live holder makes the second
  run an ``InputError`` that names its pid. (Without ``fcntl`` the pid in the file decides.)
- **Staging.** The run writes everything into a hidden staging folder inside the output folder
  (``.run.staged-<pid>-<random>/``, same file system), under the final names; files and
  folders alike.
- **Commit.** The top-level entries of the staging folder are the run's outputs. An output
  whose name is taken by a file no amfst run recorded (a user's file) stops the commit before
  anything moves. Otherwise a journal (``.amfst-run.commit``) is written, the earlier run's
  outputs that this run does not write again are moved out, every new output is renamed onto its
  name, and ``.amfst-run.json`` records the new list (``outputs``; the command's own JSON
  manifest, e.g. ``run.json``, gets the same list). Under final names the folder changes only by
  renames; a run killed during the commit is finished (rolled forward from the journal) by the
  next run that opens the folder, or by :func:`recover`.
- **Failure.** Without a commit (an exception, a signal) the staging folder is removed, and a
  folder the run created is removed again when it is empty: a failed run leaves the folder as it
  was, and no new folder.

Files the user put in the folder are never moved, replaced or removed: only names listed in the
earlier manifest are.
"""
from __future__ import annotations

import contextlib
import datetime
import errno
import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Iterable

from ..errors import InputError

try:  # POSIX; elsewhere the lock falls back to the pid in the file
    import fcntl
except ImportError:  # pragma: no cover - not on Linux
    fcntl = None

__all__ = ["RunFolder", "recover", "MANIFEST_NAME", "LOCK_NAME", "JOURNAL_NAME", "staged_prefix",
           "remove_stale_staging", "process_alive", "read_outputs", "check_folder", "check_file_outside_runs",
           "folder_holder"]

#: The machine-readable record of the folder's run: ``{"command", "outputs", "amfst_cv", "finished_utc"}``.
MANIFEST_NAME = ".amfst-run.json"
#: The lock file (holds the running process's id).
LOCK_NAME = ".amfst-run.lock"
#: Written just before the commit's renames; its presence means "a commit was interrupted".
JOURNAL_NAME = ".amfst-run.commit"
_OWN_NAMES = (MANIFEST_NAME, LOCK_NAME, JOURNAL_NAME)

#: Staged names carry the writing process's id: ``.<name>.staged-<pid>-<random>``.
_STAGED_RE = re.compile(r"\.staged-(\d+)-")
#: Inside a staging folder, what the commit moved out of the way (removed with the staging folder).
_TRASH_PREFIX = ".replaced-"


def staged_prefix(name: str) -> str:
    """Prefix of a staged temporary for ``name`` in this process (see :func:`remove_stale_staging`)."""
    return f".{name}.staged-{os.getpid()}-"


def process_alive(pid: int) -> bool:
    """Whether a process with id ``pid`` exists (owned by anyone)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, owned by someone else
        return True
    except OverflowError:
        return False
    return True


def _staged_pid(entry: Path) -> int | None:
    match = _STAGED_RE.search(entry.name)
    return int(match.group(1)) if entry.name.startswith(".") and match is not None else None


def _remove_entry(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def remove_stale_staging(out_dir: str | os.PathLike) -> list[Path]:
    """Remove staged leftovers of killed runs (SIGKILL, power loss) from ``out_dir``.

    A staged file or folder names the process that wrote it; those whose process no longer
    exists are removed. Staging of live processes is left alone.

    Returns
    -------
    list of pathlib.Path
        What was removed.
    """
    removed = []
    folder = Path(out_dir)
    if not folder.is_dir():
        return removed
    for entry in folder.iterdir():
        pid = _staged_pid(entry)
        if pid is None or process_alive(pid):
            continue
        _remove_entry(entry)
        removed.append(entry)
    return removed


def _plain_names(values, where: Path) -> list[str]:
    """The entries of a manifest's ``outputs`` that are plain names in the folder (never a path out of it)."""
    if not isinstance(values, list):
        return []
    names = []
    for name in values:
        if (isinstance(name, str) and name and name not in (".", "..") and Path(name).name == name
                and "/" not in name and "\\" not in name and name not in _OWN_NAMES):
            names.append(name)
    return names


def read_outputs(out_dir: str | os.PathLike) -> list[str]:
    """The outputs the folder's last complete amfst run recorded (``[]`` without a readable manifest)."""
    path = Path(out_dir) / MANIFEST_NAME
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return []
    return _plain_names(doc.get("outputs") if isinstance(doc, dict) else None, path)


def _inside(child: Path, parent: Path) -> bool:
    return child == parent or parent in child.parents


def _utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def check_folder(path: str | os.PathLike, flag: str = "--out") -> Path:
    """Validate an output folder without creating anything.

    The folder may exist (it must be a writable folder) or not (its nearest existing ancestor must
    be a writable folder).

    Raises
    ------
    InputError
        An empty path, the path or an ancestor is a file, or the folder cannot be written
        (``flag`` names the option that gave the folder).
    """
    if not str(path).strip():
        raise InputError(f"the output folder is empty (''): give a folder with {flag} DIR")
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError(f"output folder {out} is a file")
    probe = out
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if not probe.is_dir():
        raise InputError(f"cannot create output folder {out}: {probe} is a file")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(f"output folder {probe} is not writable")
    return out


def folder_holder(folder: str | os.PathLike) -> int | None:
    """The pid of the live amfst run that holds ``folder`` (its lock), or None; creates nothing.

    0 when the lock is held but names no pid (it is being written).
    """
    path = Path(folder) / LOCK_NAME
    if fcntl is None:  # pragma: no cover - not on Linux
        pid = _Lock(Path(folder))._holder()
        return pid if pid is not None and process_alive(pid) else None
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # no lock file (or not a folder): nobody holds it
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise
            pid = _Lock(Path(folder))._holder()
            return pid if pid is not None else 0
        return None  # a dead run's lock: free (the next run takes it over)
    finally:
        os.close(fd)  # closing drops the shared lock we took


def check_file_outside_runs(path: str | os.PathLike, flag: str) -> Path:
    """Refuse a single output file (``amfst bench --json FILE``) that an amfst run folder owns.

    The file, or the folder it lies in, must not be an output an amfst run recorded in a folder
    above it (a later run there removes its outputs), nor amfst's bookkeeping or staging, and no
    folder above it may be held by a running amfst (that run's commit may replace what holds it).
    Only reads: nothing is created.

    Raises
    ------
    InputError
        Naming ``flag`` and the run folder.
    """
    p = Path(path)
    target = p.parent.resolve() / p.name
    for folder in target.parents:
        name = target.relative_to(folder).parts[0]
        holder = folder_holder(folder)
        if holder is not None:
            who = f"another amfst run (pid {holder})" if holder else "another amfst run"
            raise InputError(f"{flag} {p}: folder {folder} is in use by {who}; wait for it to finish or choose "
                             f"another file")
        if name in _OWN_NAMES or _staged_pid(folder / name) is not None:
            raise InputError(f"{flag} {p}: {folder / name} is amfst's own bookkeeping; choose another file")
        if name in read_outputs(folder):
            raise InputError(f"{flag} {p}: {folder / name} is an output of the amfst run in {folder} (a later run "
                             f"there replaces it); choose another file")
    return p


class _Lock:
    """An exclusive lock on ``folder/LOCK_NAME`` holding this process's id."""

    def __init__(self, folder: Path, flag: str = "--out") -> None:
        self.path = folder / LOCK_NAME
        self.flag = flag
        self._fd: int | None = None

    def acquire(self) -> None:
        if fcntl is None:  # pragma: no cover - not on Linux
            self._acquire_by_pid()
            return
        for _ in range(10):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    raise
                raise InputError(self._busy_message()) from None
            # the holder before us may have removed the file between our open and our lock: then we
            # hold a lock on a file nobody else sees, and try again on the file that is there now
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode("ascii"))
                self._fd = fd
                return
            os.close(fd)
        raise InputError(self._busy_message())

    def _acquire_by_pid(self) -> None:  # pragma: no cover - not on Linux
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                pid = self._holder()
                if pid is not None and process_alive(pid):
                    raise InputError(self._busy_message()) from None
                with contextlib.suppress(FileNotFoundError):
                    self.path.unlink()  # a dead runner's lock: taken over
                continue
            os.write(fd, f"{os.getpid()}\n".encode("ascii"))
            self._fd = fd
            return
        raise InputError(self._busy_message())

    def _holder(self) -> int | None:
        try:
            text = self.path.read_text(encoding="ascii").strip()
        except (OSError, UnicodeDecodeError):
            return None
        return int(text) if text.isdigit() else None

    def _busy_message(self) -> str:
        pid = self._holder()
        who = f"another amfst run (pid {pid})" if pid is not None else "another amfst run"
        return (f"output folder {self.path.parent} is in use by {who}; wait for it to finish or choose "
                f"another {self.flag}")

    def release(self) -> None:
        if self._fd is None:
            return
        # removed while still locked: a run waiting on this file sees it gone and retries on a new one
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        os.close(self._fd)
        self._fd = None


class RunFolder:
    """One run's outputs in a folder: validate, lock, stage, then commit or leave no trace.

    Parameters
    ----------
    out_dir : path-like
        The output folder (created, with its parents, when the run starts; removed again if the
        run fails and leaves it empty).
    command : str, optional
        The command's name, recorded in the manifest (``track``, ``eval``, ...).
    inputs : iterable of path-like or None
        The run's input files and folders (None entries are skipped); one inside ``out_dir`` (or
        ``out_dir`` itself) is an :class:`~amfst_cv.errors.InputError`.
    manifest : str, optional
        The command's own JSON manifest among the outputs (``run.json``): its ``outputs`` key is set
        to the run's output list at commit.
    expected : iterable of str
        Output names known before the run (checked against the user's files when the run starts,
        so that a collision costs no work; the commit checks every name again).
    flag : str
        The option that named the folder, for messages ("choose another --out").

    Attributes
    ----------
    root : pathlib.Path
        The staging folder (after ``__enter__``); write outputs under ``root / name``.
    previous : list of str
        The earlier run's outputs (from its manifest).
    stale_roots : list of pathlib.Path
        Staging folders of killed runs, readable until this run ends (an evaluation resumes from them).

    Examples
    --------
    >>> with RunFolder("out", command="track", inputs=["clip.mp4"], manifest="run.json") as run:  # doctest: +SKIP
    ...     tracks.save_npz(run.path("tracks.npz"))
    ...     run.commit()      # without commit (or on an exception) nothing in "out" changes
    """

    def __init__(self, out_dir: str | os.PathLike, *, command: str | None = None, inputs: Iterable = (),
                 manifest: str | None = None, expected: Iterable[str] = (), flag: str = "--out") -> None:
        self.flag = flag
        self.out_dir = check_folder(out_dir, flag)
        self.command = command
        self.inputs = [Path(p) for p in inputs if p is not None and str(p).strip()]
        self.manifest = manifest
        self.expected = list(expected)
        self.previous: list[str] = []
        self.stale_roots: list[Path] = []
        self._requested: set[str] = set()
        self._lock: _Lock | None = None
        self._created: Path | None = None
        self._committed = False
        self.root: Path | None = None

    # -- start ---------------------------------------------------------------------------------------
    def check(self) -> None:
        """Validate the folder and the inputs without creating anything (``__enter__`` calls it)."""
        out = check_folder(self.out_dir, self.flag)
        out_r = out.resolve()
        for inp in self.inputs:
            inp_r = inp.resolve()
            if _inside(inp_r, out_r):
                what = "is the output folder" if inp_r == out_r else f"lies inside the output folder {out}"
                raise InputError(f"input {inp} {what}: the run would overwrite or mix with its own input; "
                                 f"choose another {self.flag}")

    def __enter__(self) -> "RunFolder":
        self.check()
        self._make_folder()
        try:
            self._lock = _Lock(self.out_dir, self.flag)
            self._lock.acquire()
            _roll_forward(self.out_dir)
            self.previous = read_outputs(self.out_dir)
            self._check_collisions(self.expected)
            for entry in self.out_dir.iterdir():
                pid = _staged_pid(entry)
                if pid is not None and not process_alive(pid):
                    self.stale_roots.append(entry)
            self.root = Path(tempfile.mkdtemp(prefix=staged_prefix("run"), dir=self.out_dir))
        except BaseException:
            self._finish()
            raise
        return self

    def _make_folder(self) -> None:
        missing = []
        probe = self.out_dir
        while not probe.exists() and probe.parent != probe:
            missing.append(probe)
            probe = probe.parent
        for folder in reversed(missing):
            try:
                folder.mkdir()
            except FileExistsError:  # a concurrent run made it: it is not ours to remove
                continue
            if self._created is None:
                self._created = folder

    def _check_collisions(self, names: Iterable[str]) -> None:
        taken = [n for n in names if os.path.lexists(self.out_dir / n) and n not in self.previous]
        if taken:
            raise InputError(f"output folder {self.out_dir} holds {', '.join(sorted(taken))}, which no amfst run "
                             f"recorded writing there (a file of yours?); move it or choose another {self.flag}")

    # -- writing -------------------------------------------------------------------------------------
    def path(self, name: str) -> Path:
        """Where to write the output ``name`` (a plain file or folder name) during the run."""
        if self.root is None:
            raise RuntimeError("the run folder is not open (use it as a context manager)")
        if self._committed:
            raise RuntimeError("outputs were already committed")
        if Path(name).name != name or name in (".", "..") or name in _OWN_NAMES or name.startswith(_TRASH_PREFIX):
            raise ValueError(f"output name must be a plain file name, got {name!r}")
        if name in self._requested:
            raise ValueError(f"output {name!r} is already staged")
        self._requested.add(name)
        return self.root / name

    def check_commit(self) -> list[str]:
        """What :meth:`commit` checks before it moves anything; returns the staged output names.

        A command with two output folders checks both before it commits the first, so that a
        refusal (a user's file in the way) leaves both as they were.

        Raises
        ------
        RuntimeError
            Nothing is staged, or an output asked for with :meth:`path` was not written (or is empty).
        InputError
            An output's name is taken by a file no amfst run recorded writing.
        """
        if self.root is None or self._committed:
            raise RuntimeError("nothing to commit")
        missing = sorted(n for n in self._requested if not self._written(self.root / n))
        if missing:
            raise RuntimeError(f"staged output(s) {', '.join(missing)} were not written")
        names = sorted(e.name for e in self.root.iterdir() if not e.name.startswith(_TRASH_PREFIX))
        self._check_collisions(names)
        return names

    def commit(self) -> list[Path]:
        """Make the staged outputs the folder's run; returns their final paths.

        Raises
        ------
        RuntimeError
            An output asked for with :meth:`path` was not written (or is empty).
        InputError
            An output's name is taken by a file no amfst run recorded writing (nothing was moved).
        """
        names = self.check_commit()
        if self.manifest is not None and self.manifest in names:
            self._record_outputs(self.root / self.manifest, names)
        # mkdtemp/mkstemp make owner-only entries; outputs get the usual umask-based modes
        umask = os.umask(0)
        os.umask(umask)
        for name in names:
            entry = self.root / name
            if not entry.is_symlink():
                os.chmod(entry, (0o777 if entry.is_dir() else 0o666) & ~umask)
        journal = {"command": self.command, "pid": os.getpid(), "root": self.root.name, "outputs": names,
                   "remove": [n for n in self.previous if n not in names]}
        _write_json(self.out_dir / JOURNAL_NAME, journal)
        self._committed = True
        _apply(self.out_dir, journal)
        return [self.out_dir / n for n in names]

    @staticmethod
    def _written(path: Path) -> bool:
        return path.is_dir() or (path.is_file() and path.stat().st_size > 0)

    @staticmethod
    def _record_outputs(path: Path, names: list[str]) -> None:
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise RuntimeError(f"the run's manifest {path.name} is not JSON: {exc}") from exc
        if isinstance(doc, dict):
            doc["outputs"] = names
            lines = path.read_text(encoding="utf-8").splitlines()
            indent = len(lines[1]) - len(lines[1].lstrip(" ")) if len(lines) > 1 else None  # keep the layout
            path.write_text(json.dumps(doc, indent=indent or None, allow_nan=False) + "\n", encoding="utf-8")

    # -- end -----------------------------------------------------------------------------------------
    def abort(self) -> None:
        """Drop what was staged; the folder's earlier contents are untouched."""
        self._finish()

    def _finish(self) -> None:
        if self.root is not None and not self._committed:
            shutil.rmtree(self.root, ignore_errors=True)
        for stale in self.stale_roots:
            _remove_entry(stale)
        remove_stale_staging(self.out_dir)
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        if self._created is not None and not self._committed:
            # the folders this run created go again when nothing is in them (a concurrent run's files stay)
            folder = self.out_dir
            while True:
                try:
                    folder.rmdir()
                except OSError:
                    break
                if folder == self._created:
                    break
                folder = folder.parent

    def __exit__(self, exc_type, exc, tb) -> None:
        self._finish()


def _write_json(path: Path, doc: dict) -> None:
    from .atomic import atomic_write_text

    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")


def _apply(out: Path, journal: dict) -> None:
    """Carry out a commit journal; idempotent, so a killed commit is finished by running it again."""
    root = out / str(journal.get("root", ""))
    outputs = _plain_names(journal.get("outputs"), out)
    in_root = root.is_dir() and _staged_pid(root) is not None
    for name in _plain_names(journal.get("remove"), out) + outputs:
        final = out / name
        staged = root / name
        if name in outputs and not (in_root and os.path.lexists(staged)):
            continue  # already renamed in
        if os.path.lexists(final):
            if in_root:  # out of the way by a rename (a kill mid-removal would leave half a folder)
                os.replace(final, root / (_TRASH_PREFIX + name))
            else:
                _remove_entry(final)
        if name in outputs:
            os.replace(staged, final)
    _write_json(out / MANIFEST_NAME, {"command": journal.get("command"), "outputs": outputs,
                                      "amfst_cv": _version(), "finished_utc": _utc_now()})
    with contextlib.suppress(FileNotFoundError):
        (out / JOURNAL_NAME).unlink()
    if in_root:
        shutil.rmtree(root, ignore_errors=True)


def _version() -> str:
    from .. import __version__

    return __version__


def _roll_forward(out: Path) -> bool:
    """Finish a commit a killed run left half done (the caller holds the lock); True when there was one."""
    path = out / JOURNAL_NAME
    try:
        journal = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return False
    except (OSError, ValueError, UnicodeDecodeError):
        path.unlink()  # torn before its atomic rename cannot happen; a foreign file of this name is no journal
        return False
    if not isinstance(journal, dict):
        path.unlink()
        return False
    _apply(out, journal)
    return True


def recover(out_dir: str | os.PathLike) -> bool:
    """Bring a folder a killed run left behind to a complete run: finish an interrupted commit and
    remove dead runs' staging. Returns whether a commit was finished.

    Raises
    ------
    InputError
        Another run holds the folder.
    """
    out = Path(out_dir)
    if not out.is_dir():
        return False
    lock = _Lock(out)
    lock.acquire()
    try:
        finished = _roll_forward(out)
        remove_stale_staging(out)
    finally:
        lock.release()
    return finished
