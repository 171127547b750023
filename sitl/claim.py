"""One vehicle per link address on a host: a claim that two ``qswarm sitl`` cannot share.

Two vehicles started with the same API link (``--instance 0`` twice, say) would both send to
and listen on the same ports with the same system id, and the station would fly a mix of
them. :func:`claim_link` takes a Linux abstract-namespace Unix socket named after the API
link's address; the kernel gives each name to one socket only, and frees it when the process
ends however it ends (``kill -9`` included), so no stale lock file can remain. The namespace
is per network namespace, like the ports it stands for. Elsewhere (no abstract namespace) it
does nothing.
"""

from __future__ import annotations

import contextlib
import socket
import sys

from common.errors import ConfigError


def claim_link(url: str, flag: str = "--api-url") -> socket.socket | None:
    """Claim the link ``url`` for this process (keep the returned socket open while it runs);
    :class:`ConfigError` naming ``flag`` if another process on this host holds it."""
    if not sys.platform.startswith("linux"):
        return None
    name = "\0qswarm-sitl-link:" + _address(url)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        sock.bind(name.encode()[:107])
    except OSError:
        sock.close()
        raise ConfigError(flag, url, "another qswarm sitl on this host already uses this link "
                          "(give each vehicle its own --instance or --api-url)") from None
    return sock


def _address(url: str) -> str:
    """The address part of a pymavlink connection string (``udpout:127.0.0.1:14540`` ->
    ``udp:127.0.0.1:14540``), names resolved so that ``localhost`` and ``127.0.0.1`` agree."""
    kind, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if kind in ("udpout", "udpin", "udp", "tcp", "tcpin") and host:
        with contextlib.suppress(OSError):
            host = socket.gethostbyname(host)
        return f"{'tcp' if kind.startswith('tcp') else 'udp'}:{host}:{port}"
    return url
