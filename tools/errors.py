"""The root of the tools' exceptions, and the two a command turns into an exit status.

Every exception a tool raises on purpose derives from ``ToolsError``, so a caller can catch the
whole layer in one clause (as python-can's ``CanError`` and our ``ProtocolError`` do). ``cli.main``
turns ``UserError`` into one line and exit 2 (argparse's convention) and ``JobError`` into one line
and exit 1; no traceback is shown for either.
"""

from __future__ import annotations


class ToolsError(Exception):
    """Root of every exception raised on purpose in tools/."""


class UserError(ToolsError):
    """A mistake the user can fix (bad file, bad value): one line, exit 2."""


class JobError(ToolsError):
    """The job failed (drive lost, rollback, ...): one line, exit 1."""
