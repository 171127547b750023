"""Polling with a deadline, the tests' one way to wait for something to happen."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_for(predicate: Callable[[], object], timeout: float, step: float = 0.05) -> bool:
    """Poll ``predicate`` every ``step`` s until it is true or ``timeout`` s passed; whether
    it became true."""
    end = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= end:
            return False
        time.sleep(step)


def wait_until(predicate: Callable[[], object], timeout: float, what: str,
               step: float = 0.05) -> float:
    """:func:`wait_for`, failing the test with ``what`` if ``predicate`` is not true within
    ``timeout`` s; the seconds it took."""
    start = time.monotonic()
    if not wait_for(predicate, timeout, step):
        raise AssertionError(f"{what}: not within {timeout:g} s")
    return time.monotonic() - start
