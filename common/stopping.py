"""SIGINT and SIGTERM for a command that must leave its record behind.

The first signal ends the command: KeyboardInterrupt for SIGINT, SystemExit(143) for
SIGTERM, raised where the process happens to be, so its clean-up runs (vehicles stopped, the
partial run folder written). Every later one is held until the process exits: a second Ctrl-C
cannot cut the flight record short (SIGKILL still can).

Where the first signal's exception lands inside a compiled call, CPython may report it as
another exception (a SystemError "returned a result with an exception set"); :func:`received`
says which signal came, so the flight ends as that signal whatever the exception looks like.
"""

from __future__ import annotations

import signal

from common.terminal import say

_first: list[int] = []  # the first signal this process received (at most one entry)
_told: list[bool] = []  # a later one was told that it is held (at most one entry)


def received() -> int | None:
    """The first SIGINT or SIGTERM the process received since :func:`install`, or None."""
    return _first[0] if _first else None


def install() -> None:
    """Handle SIGINT and SIGTERM as this module says."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _handle)


def hold() -> None:
    """Once stopping, SIGINT and SIGTERM ignored until the process has exited: the
    interpreter's shutdown puts their default action back, which would end the process by
    the signal (its exit code lost) if one came then."""
    if _first:
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, signal.SIG_IGN)


def _handle(signum: int, _frame: object) -> None:
    if _first:
        if not _told:
            say("stopping: the run folder is being written, the signal is held until it is")
            _told.append(True)
        return
    _first.append(signum)
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise SystemExit(128 + signum)
