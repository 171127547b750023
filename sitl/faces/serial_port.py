"""A face's serial port: ``DEVICE[,BAUD]`` opened raw at that baud rate (stdlib ``termios``).

The form is the station's serial connection string (pymavlink's: ``/dev/ttyACM0,921600``);
pymavlink splits it inline where it opens the port and needs pyserial to open it, so the
faces keep this small parser and open the port themselves. Without a baud rate a port runs
at :data:`DEFAULT_BAUD`, the rate of PX4's HITL link over USB.
"""

from __future__ import annotations

import os
import termios
import tty

from common.errors import ConfigError

DEFAULT_BAUD = 921600


def parse(text: str, key: str = "--serial") -> tuple[str, int]:
    """``(device, baud)`` of ``DEVICE[,BAUD]``; :class:`ConfigError` naming ``key`` if the baud
    rate is not a number the terminal driver knows (``termios.B<rate>``)."""
    device, comma, baud_text = text.rpartition(",")
    if not comma or os.path.exists(text):
        return text, DEFAULT_BAUD
    if not (baud_text.isdigit() and hasattr(termios, f"B{int(baud_text)}")):
        raise ConfigError(key, text, "expected DEVICE[,BAUD] with a standard baud rate")
    return device, int(baud_text)


def open_port(device: str, baud: int, key: str = "--serial") -> int:
    """The file descriptor of ``device`` opened for reading and writing, raw (no echo, no line
    editing, 8 bits), ``baud`` both ways, modem lines ignored; :class:`ConfigError` naming
    ``key`` if it cannot be opened or is not a terminal."""
    try:
        fd = os.open(device, os.O_RDWR | os.O_NOCTTY)
    except OSError as exc:
        raise ConfigError(key, device, f"cannot open it: {exc.strerror}") from None
    try:
        tty.setraw(fd)
        attrs = termios.tcgetattr(fd)
        attrs[2] |= termios.CLOCAL | termios.CREAD
        attrs[4] = attrs[5] = getattr(termios, f"B{baud}")
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except (OSError, termios.error) as exc:
        os.close(fd)
        raise ConfigError(key, device, f"not a serial port: {exc}") from None
    return fd
