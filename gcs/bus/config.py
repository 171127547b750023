"""Zenoh configuration for the bus: the embedded default (peer on loopback, no scouting),
endpoints, files, the ``--zenoh-*`` options, and opening a session with a one-line error.
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import zenoh

from common.errors import ConfigError

#: Link lease [ms]: a hung session (and its liveliness tokens) is dropped after about this.
LEASE_MS = 1000
#: Default listen endpoint: loopback, port chosen by the OS.
DEFAULT_LISTEN = "tcp/127.0.0.1:0"
_ENDPOINT_RE = re.compile(r"(?P<proto>[a-z][a-z0-9-]*)/(?P<addr>[^?#]+)(?P<rest>[?#].*)?")
_HOSTPORT_RE = re.compile(r"(?P<host>\[[0-9A-Fa-f:.]+\]|[^:\[\]]+):(?P<port>[0-9]{1,5})")
_HOSTPORT_PROTOS = frozenset({"tcp", "udp", "tls", "quic", "ws"})


def check_endpoint(endpoint: str) -> str:
    """Return ``endpoint`` if it reads ``<proto>/<host>:<port>``; raise ConfigError if not."""
    match = _ENDPOINT_RE.fullmatch(endpoint)
    if match is None:
        raise ConfigError(
            "zenoh endpoint", endpoint, "expected <protocol>/<address>, e.g. tcp/127.0.0.1:7447"
        )
    if match["proto"] in _HOSTPORT_PROTOS:
        hostport = _HOSTPORT_RE.fullmatch(match["addr"])
        if hostport is None or int(hostport["port"]) > 65535:
            raise ConfigError(
                "zenoh endpoint",
                endpoint,
                f"{match['proto']} needs <host>:<port> with port 0..65535",
            )
    return endpoint


def zenoh_config(
    *,
    mode: Literal["peer", "client", "router"] | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    file: str | None = None,
) -> zenoh.Config:
    """Build a Zenoh configuration.

    Without ``file``: the embedded default, ``mode`` (default peer), listen on ``listen``
    (default :data:`DEFAULT_LISTEN` for peers and routers, none for clients), connect to
    ``connect``, multicast scouting off, link lease :data:`LEASE_MS`. With ``file`` (json5):
    the file as written, with ``mode``, ``listen`` and ``connect`` replaced when given.
    A bad file or endpoint raises :class:`ConfigError`.
    """
    if file is not None:
        try:
            config = zenoh.Config.from_file(file)
        except zenoh.ZError as exc:
            raise ConfigError(file, "(file)", zenoh_message(exc)) from None
        _files_beside(config, Path(file))
    else:
        config = zenoh.Config()
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("transport/link/tx/lease", str(LEASE_MS))
        mode = mode or "peer"
        if listen is None and mode != "client":
            listen = [DEFAULT_LISTEN]
        connect = connect or []
    source = file or "zenoh config"
    for key, value in (
        ("mode", mode),
        ("listen/endpoints", listen),
        ("connect/endpoints", connect),
    ):
        if value is None:
            continue
        if key != "mode":
            value = [check_endpoint(e) for e in value]
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise ConfigError(source, key, zenoh_message(exc)) from None
    return config


#: the TLS settings that name files (``transport/link/tls/...``)
TLS_FILES = ("root_ca_certificate", "listen_private_key", "listen_certificate",
             "connect_private_key", "connect_certificate")


def _files_beside(config: zenoh.Config, file: Path) -> None:
    """A relative certificate or key path in a config file is taken from the file's own
    folder (so the file and its certificates work from any working directory)."""
    for name in TLS_FILES:
        key = f"transport/link/tls/{name}"
        value = json.loads(config.get_json(key))
        if isinstance(value, str) and value and not Path(value).is_absolute():
            config.insert_json5(key, json.dumps(str(file.resolve().parent / value)))


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``--zenoh-*`` options shared by every subcommand that opens a bus."""
    group = parser.add_argument_group("zenoh (default: peer on loopback, no scouting)")
    group.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="json5 Zenoh configuration file (flags below override it)",
    )
    group.add_argument(
        "--zenoh-mode",
        choices=("peer", "client"),
        help="session mode (default peer; client needs a router)",
    )
    group.add_argument(
        "--zenoh-listen",
        action="append",
        metavar="ENDPOINT",
        help=f"listen endpoint, repeatable (default {DEFAULT_LISTEN})",
    )
    group.add_argument(
        "--zenoh-connect",
        action="append",
        metavar="ENDPOINT",
        help="peer or router to connect to, repeatable, e.g. tcp/10.0.0.1:7447",
    )


def zenoh_config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The configuration chosen by :func:`add_zenoh_arguments`' options."""
    return zenoh_config(
        mode=args.zenoh_mode,
        listen=args.zenoh_listen,
        connect=args.zenoh_connect,
        file=args.zenoh_config,
    )


def zenoh_message(exc: Exception) -> str:
    """A Zenoh error as one line, without the Rust source location."""
    text = re.sub(r"\s+at /\S+\.rs:\d+\.?", "", str(exc))
    return " ".join(text.split())


def open_session(config: zenoh.Config) -> zenoh.Session:
    """Open a session; a failure (e.g. a client finds no router) raises ConfigError."""
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise ConfigError("zenoh", "(session)", zenoh_message(exc)) from None
