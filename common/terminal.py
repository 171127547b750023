"""Operator lines on stderr, each on a line of its own."""

from __future__ import annotations

import sys


def say(text: str) -> None:
    """``qswarm: text`` on stderr, one line of its own (on a terminal it first clears the
    refreshing progress line, which the next refresh draws again below it)."""
    clear = "\r\033[K" if sys.stderr.isatty() else ""
    print(f"{clear}qswarm: {text}", file=sys.stderr, flush=True)
