"""A serial cable for the tests: two pseudo-terminals joined like a null modem.

Run as a script, it opens two pseudo-terminal pairs, sets both terminal ends raw, prints their
paths on one line and then copies every byte written to one terminal to the other, both ways
(as ``socat pty,raw,echo=0 pty,raw,echo=0`` does), until it is stopped. Each side of a test
opens its terminal as a real serial port (pymavlink's ``mavserial`` through pyserial,
ArduPilot's ``uart:`` driver). :func:`null_modem` runs it as its own process.
"""

from __future__ import annotations

import contextlib
import os
import select
import subprocess
import sys
import tty
from collections.abc import Iterator


def _relay() -> None:
    """Open the two terminals, print their paths, copy bytes between them forever."""
    masters, names = [], []
    for _ in range(2):
        master, slave = os.openpty()
        tty.setraw(slave)  # (kept open: the master never reads EIO when a side closes)
        masters.append(master)
        names.append(os.ttyname(slave))
    print(" ".join(names), flush=True)
    other = {masters[0]: masters[1], masters[1]: masters[0]}
    while True:
        readable, _, _ = select.select(masters, [], [])
        for fd in readable:
            data = os.read(fd, 65536)
            view = memoryview(data)
            while view:
                view = view[os.write(other[fd], view):]


@contextlib.contextmanager
def null_modem() -> Iterator[tuple[str, str]]:
    """The paths of two joined terminals (module docstring); the relay stops at exit."""
    proc = subprocess.Popen([sys.executable, __file__], stdout=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, text=True)
    try:
        a, b = proc.stdout.readline().split()
        yield a, b
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()


if __name__ == "__main__":
    _relay()
