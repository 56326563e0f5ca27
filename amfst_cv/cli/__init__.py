"""The ``amfst`` command line: a thin layer over the library.

Each sub-command lives in its own module ``amfst_cv/cli/<name>_cmd.py`` that
defines ``add_parser(subparsers)`` (registering its arguments and setting
``run`` as the handler) and ``run(args) -> int``. They are listed in
:data:`COMMAND_MODULES`.

Exit codes: 0 ok, 1 runtime error, 2 bad usage or bad input, including an
optional piece that is not installed (one-line message on stderr; the
traceback only with ``-v``).
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import signal
import sys
from typing import Sequence

from .. import __version__
from ..errors import InputError, MissingDependencyError

__all__ = ["main", "build_parser", "COMMAND_MODULES", "BAD_INPUT_ERRORS", "error_line"]

#: Sub-command modules, in the order ``amfst --help`` lists them.
COMMAND_MODULES: tuple[str, ...] = ("track", "roundtrip", "model", "eval", "synth", "bench", "segment", "depth",
                                     "prompts", "app")

#: Exceptions the command line reports as bad input (exit code 2, one line).
BAD_INPUT_ERRORS = (InputError, MissingDependencyError, FileNotFoundError, NotADirectoryError, IsADirectoryError)

log = logging.getLogger("amfst_cv.cli")


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every sub-command registered."""
    parser = argparse.ArgumentParser(prog="amfst", description="A-MFST tissue point tracking (CPU-first).")
    parser.add_argument("--version", action="version", version=f"amfst_cv {__version__}")
    # -q / -v work before the sub-command (amfst -q track ...) and after it; they are merged in main()
    parser.add_argument("-q", "--quiet", dest="quiet_top", action="store_true", help="no progress bars")
    parser.add_argument("-v", "--verbose", dest="verbose_top", action="store_true",
                        help="debug logging and tracebacks")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true",
                        help="no progress bars (results and summaries are still printed)")
    common.add_argument("-v", "--verbose", action="store_true", help="debug logging and tracebacks")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        module = importlib.import_module(f"{__name__}.{name}_cmd")
        module.add_parser(sub, common)
    return parser






def _quiet_native_logs() -> None:
    """Silence OpenCV's and libav's own stderr lines (``moov atom not found``, libpng warnings).

    The command's one-line message says what is wrong with an input; the native lines before it
    only confuse. ``-v`` keeps them. The command line owns the process, so it may set this
    process-wide state; the library never does.
    """
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET, read when the FFmpeg backend starts
    import cv2 as cv

    cv.utils.logging.setLogLevel(cv.utils.logging.LOG_LEVEL_SILENT)


class Terminated(BaseException):
    """Raised in the main thread when the process gets SIGTERM or SIGHUP.

    A ``BaseException`` (like ``KeyboardInterrupt``) so that no ``except Exception`` swallows it:
    the stack unwinds through every ``with`` block, which removes staged and temporary files, and
    :func:`main` returns ``128 + signum``.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_terminated(signum, frame) -> None:
    raise Terminated(signum)


@contextlib.contextmanager
def _terminate_on_signals():
    """SIGTERM and SIGHUP raise :class:`Terminated` while the command runs (main thread only).

    Yields a function that starts raising: until it is called (while the parser imports the
    commands, and with them numpy and OpenCV, whose initialisation must not be interrupted) a
    signal is only recorded, and raised as soon as raising starts. A signal that the parent process
    set to be ignored stays ignored: ``nohup`` ignores SIGHUP, and a shell script's background job
    SIGINT.
    """
    def handled(name: str) -> list[int]:
        sig = getattr(signal, name, None)
        return [] if sig is None or signal.getsignal(sig) is signal.SIG_IGN else [sig]

    wanted = handled("SIGTERM") + handled("SIGHUP")
    interrupt = handled("SIGINT")
    pending: list[int] = []

    def defer(signum, frame) -> None:
        pending.append(signum)

    try:  # SIGINT is deferred too, then gets its usual handler (KeyboardInterrupt) back
        previous = {sig: signal.signal(sig, defer) for sig in wanted + interrupt}
    except ValueError:  # not the main thread (main() called from a worker): leave signals alone
        previous = {}

    def start_raising() -> None:
        if previous:
            for sig in wanted:
                signal.signal(sig, _raise_terminated)
            for sig in interrupt:
                signal.signal(sig, previous[sig])
        if pending and pending[0] == signal.SIGINT:
            raise KeyboardInterrupt
        if pending:
            raise Terminated(pending[0])

    try:
        yield start_raising
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (also used by ``console_scripts``).

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default: ``sys.argv[1:]``).
    """
    # signals are handled from the very start: building the parser imports every command
    with _terminate_on_signals() as start_raising:
        return _main(argv, start_raising)


def _main(argv: Sequence[str] | None, start_raising) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed its usage message
        return int(exc.code or 0)
    args.quiet = bool(getattr(args, "quiet", False) or args.quiet_top)
    args.verbose = bool(getattr(args, "verbose", False) or args.verbose_top)
    if not args.verbose:
        _quiet_native_logs()
    level = logging.DEBUG if getattr(args, "verbose", False) else logging.WARNING
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        start_raising()  # a signal received while parsing is raised here
        try:
            return int(args.run(args))
        except Exception as exc:
            signal_exc = _signal_behind(exc)
            if signal_exc is None:
                raise
            # Python wraps what a class body's __set_name__ raises in a RuntimeError: a signal that
            # lands while a module (matplotlib, say) is being imported still ends the run as a signal
            raise signal_exc from exc
    except Terminated as exc:
        print(f"amfst {args.command}: terminated by {exc} (outputs not written; earlier results untouched)",
              file=sys.stderr)
        return 128 + exc.signum
    except BAD_INPUT_ERRORS as exc:
        if args.verbose:
            log.exception("bad input")
        print(error_line(args.command, exc)[0], file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"amfst {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # the CLI's last resort: report, never hide
        if args.verbose:
            log.exception("runtime error")
        print(error_line(args.command, exc)[0], file=sys.stderr)
        return 1


def _signal_behind(exc: BaseException) -> BaseException | None:
    """The :class:`Terminated` or ``KeyboardInterrupt`` that caused ``exc`` (its cause chain), if any."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, (Terminated, KeyboardInterrupt)):
            return exc
        exc = exc.__cause__ or exc.__context__
    return None


def error_line(command: str, exc: Exception) -> tuple[str, int]:
    """The one line and exit code the command line gives for ``exc`` raised by ``amfst COMMAND``.

    Bad input (:data:`BAD_INPUT_ERRORS`): ``amfst COMMAND: error: ...``, 2; anything else:
    ``amfst COMMAND: runtime error: Type: ... (run with -v for the traceback)``, 1. ``amfst app``
    shows the same line on its page.
    """
    if isinstance(exc, BAD_INPUT_ERRORS):
        return f"amfst {command}: error: {_one_line(exc)}", 2
    return (f"amfst {command}: runtime error: {type(exc).__name__}: {_one_line(exc)} "
            f"(run with -v for the traceback)", 1)


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return " ".join(text.split())
