"""``qswarm router``: a Zenoh router as a Python session in router mode.

No ``zenohd`` binary is installable here; a session opened with ``mode: "router"`` relays
pub/sub, queries and liveliness between clients and peers the same way (for deployments
the ``eclipse/zenoh`` image is the reference router). It prints its endpoints (as resolved
by Zenoh, so a port 0 shows the port chosen) and a ``ready`` line, then runs until SIGINT
or SIGTERM and closes its session. ``--stations FILE`` adds the station layout's access
control (:func:`gcs.bus.stations.access_control`) to its configuration.
"""

from __future__ import annotations

import argparse
import json
import signal
import threading

import zenoh

from common.errors import ConfigError
from gcs.bus.config import open_session, zenoh_config, zenoh_message

#: Zenoh's conventional router endpoint (every interface, port 7447).
ROUTER_LISTEN = "tcp/0.0.0.0:7447"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--listen``, ``--connect`` and ``--config``."""
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to listen on, repeatable (default {ROUTER_LISTEN})",
    )
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="another router to connect to, repeatable",
    )
    parser.add_argument(
        "--config", metavar="FILE", help="json5 Zenoh configuration (flags override it)"
    )
    parser.add_argument(
        "--stations", metavar="FILE",
        help="station layout (qswarm stations): each station's certificate may claim and "
        "serve only its own vehicles (replaces the configuration's access_control)")
    parser.add_argument(
        "--swarm", default="qswarm", help="swarm id the --stations rules cover (default qswarm)")


def run(args: argparse.Namespace) -> int:
    """Run the router until SIGINT or SIGTERM; 0 on a clean stop."""
    listen = args.listen or (None if args.config else [ROUTER_LISTEN])
    config = zenoh_config(mode="router", listen=listen, connect=args.connect, file=args.config)
    settings = {"adminspace/enabled": "true"}  # to report the resolved endpoints
    if args.stations is not None:
        from gcs.bus.stations import access_control, load_layout

        stations = load_layout(args.stations)
        try:
            rules = access_control(stations, args.swarm)
        except ValueError as exc:
            raise ConfigError("--swarm", args.swarm, str(exc)) from None
        settings["access_control"] = json.dumps(rules)
    for key, value in settings.items():
        try:
            config.insert_json5(key, value)
        except zenoh.ZError as exc:
            raise ConfigError(args.config or "zenoh config", key, zenoh_message(exc)) from None
    stop = threading.Event()
    handlers = {
        sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        with open_session(config) as session:
            zid = str(session.zid())
            print(f"qswarm router: zid {zid}", flush=True)
            for endpoint in _locators(session, zid):
                print(f"qswarm router: listening on {endpoint}", flush=True)
            for endpoint in args.connect or []:
                print(f"qswarm router: connecting to {endpoint}", flush=True)
            print("qswarm router: ready (Ctrl-C to stop)", flush=True)
            stop.wait()
        print("qswarm router: stopped", flush=True)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    return 0


def _locators(session: zenoh.Session, zid: str) -> list[str]:
    """The endpoints the router listens on, from its own admin space."""
    for reply in session.get(f"@/{zid}/router", timeout=2.0):
        if reply.ok is not None:
            return list(json.loads(reply.ok.payload.to_string()).get("locators", []))
    return []
