"""``qswarm vehicles SCENARIO``: a scenario's vehicles as ``qswarm sitl`` processes, until
Ctrl-C (or SIGTERM) or until one of them exits; their ground stations run elsewhere
(``qswarm gcs``)."""

from __future__ import annotations

import argparse
import socket
import sys
import time
from contextlib import ExitStack
from pathlib import Path

from common.errors import ConfigError
from common.flags import add_allow_commands_arguments, add_clock_arguments, add_signing_arguments
from common.launch import API_BASE_PORT, GCS_PORT
from gcs.cli.args import (
    add_scenario_overrides,
    add_scheduling_arguments,
    parse_sysid_urls,
    resolve,
    sysid_list,
)
from gcs.sim.scenario import check_mavlink_fleet
from gcs.station.options import Options


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_overrides(parser)
    parser.add_argument(
        "--vehicles",
        type=sysid_list,
        default=None,
        metavar="1,2,3",
        help="system ids to start (default: all of the scenario)",
    )
    add_clock_arguments(parser)
    parser.add_argument(
        "--api-host",
        default="127.0.0.1",
        help="where the ground station runs: vehicle I sends its API link to "
        "udpout:HOST:14540+I (default 127.0.0.1)",
    )
    parser.add_argument(
        "--api-url",
        action="append",
        default=[],
        metavar="SYSID=URL",
        help="one vehicle's API link instead, repeatable",
    )
    parser.add_argument(
        "--gcs-url",
        default=f"udpout:127.0.0.1:{GCS_PORT}",
        help=f"every vehicle's ground-control link (default udpout:127.0.0.1:{GCS_PORT})",
    )
    parser.add_argument("--log-dir", type=Path, default=None, help="tlogs and stats here")
    add_scheduling_arguments(parser)
    add_allow_commands_arguments(parser)
    add_signing_arguments(parser)


def resolve_host(host: str, flag: str) -> str:
    """A host name as an IP address, looked up once (a UDP send to a name would look it up on
    every datagram); ConfigError if it does not resolve."""
    try:
        return socket.gethostbyname(host)
    except OSError as exc:
        raise ConfigError(flag, host, f"does not resolve ({exc})") from None


def resolve_url_host(url: str, flag: str) -> str:
    """``udpout:HOST:PORT`` / ``udpin:`` / ``tcp:`` with HOST resolved (:func:`resolve_host`);
    other connection strings unchanged."""
    kind, sep, rest = url.partition(":")
    host, sep2, port = rest.rpartition(":")
    if kind in ("udpout", "udpin", "udp", "tcp") and sep and sep2 and host:
        return f"{kind}:{resolve_host(host, flag)}:{port}"
    return url


def run(args: argparse.Namespace) -> int:
    from common.mavlink.signing import read_key_file, unsigned_line
    from gcs.station.launcher import start_vehicles

    res = resolve(args)
    check_mavlink_fleet(res)
    options = Options.from_args(args)
    sysids = args.vehicles or list(range(1, res.n_vehicles + 1))
    host = resolve_host(args.api_host, "--api-host")
    urls = {s: f"udpout:{host}:{API_BASE_PORT + s - 1}" for s in sysids}
    urls |= parse_sysid_urls(args.api_url, "--api-url", sysids)
    urls = {s: resolve_url_host(url, "--api-url") for s, url in urls.items()}
    args.gcs_url = resolve_url_host(args.gcs_url, "--gcs-url")
    if args.signing_key is not None:
        read_key_file(args.signing_key)  # (a bad file: one line, before anything starts)
    else:
        print(unsigned_line("qswarm vehicles"), file=sys.stderr, flush=True)
    with ExitStack() as stack:
        procs = start_vehicles(stack, res, [urls[s] for s in sysids], args.gcs_url, options,
                               sysids)
        for sysid in sysids:
            print(f"vehicle {sysid}: API link {urls[sysid]}, ground control {args.gcs_url}")
        sys.stdout.flush()
        while all(p.poll() is None for p in procs):
            time.sleep(0.2)
        gone = [s for s, p in zip(sysids, procs, strict=True) if p.poll() is not None]
        print(f"vehicles {gone} exited; stopping the others", file=sys.stderr)
    return 1
