"""The command-line flags that both a vehicle (``qswarm sitl``) and the station's subcommands
(``qswarm run``, ``gcs``, ``vehicles``) take, each defined here once.

Only :mod:`argparse` is imported: a vehicle's start stays as quick as it was.
"""

from __future__ import annotations

import argparse
import math

from common.errors import ConfigError

CLOCKS = ("lockstep", "realtime")


def add_clock_arguments(parser: argparse.ArgumentParser, default: str = "lockstep") -> None:
    """``--clock`` and ``--speed``. ``default``: lockstep for a swarm's subcommands;
    ``qswarm sitl`` alone runs realtime (one vehicle to watch live) unless told otherwise."""
    parser.add_argument(
        "--clock", choices=CLOCKS, default=default,
        help=f"lockstep: deterministic, ticked by the station's grants, as fast as the machine "
        f"allows; realtime: for watching live in QGroundControl (default {default})")
    parser.add_argument(
        "--speed", type=float, default=1.0, help="realtime speed factor (default 1)")


def add_signing_arguments(parser: argparse.ArgumentParser) -> None:
    """``--signing-key FILE``."""
    parser.add_argument(
        "--signing-key", metavar="FILE", default=None,
        help="MAVLink 2 signing on every link (and signed bus states), with the swarm's key "
        "(a file of 32 bytes, or 64 hex digits; qswarm keygen FILE makes one; docs/safety.md); "
        "default: qswarm run signs with a key made for the run, the others run unsigned and "
        "say so")


def add_allow_commands_arguments(parser: argparse.ArgumentParser) -> None:
    """``--allow-commands-from SENDER`` (repeatable)."""
    parser.add_argument(
        "--allow-commands-from", action="append", default=[], metavar="SYSID[:COMPID]|any",
        help="the vehicles also take commands from this sender (e.g. 255 for QGroundControl), "
        "besides their ground station (qswarm sitl: --station; default: the station's only)")


def check_positive(flag: str, value: float) -> None:
    """ConfigError unless ``value`` is finite and > 0."""
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(flag, str(value), "must be > 0")
