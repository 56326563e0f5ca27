"""Exception types shared across amfst_cv.

:class:`InputError` marks bad input from the user (missing or unreadable file,
wrong sizes, malformed calibration, points outside the image). It derives
from ``ValueError`` so library callers can catch either; the command line
maps it to exit code 2 with its one-line message.
"""

__all__ = ["InputError", "MissingDependencyError"]


class InputError(ValueError):
    """Bad input named in a one-line message (command line: exit code 2)."""


class MissingDependencyError(ImportError):
    """An optional piece (package, model file, execution provider) is absent; the message says how to get it."""
