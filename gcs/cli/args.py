"""Arguments shared by the ``qswarm`` subcommands and the helpers that read them."""

from __future__ import annotations

import argparse
from datetime import datetime
from pathlib import Path

from common.errors import ConfigError
from gcs.sim.scenario import ResolvedScenario, load_scenario
from gcs.station.scheduling import IDLE_CPUS, VEHICLE_SCHEDULING


def add_scenario_overrides(parser: argparse.ArgumentParser) -> None:
    """The scenario name and its ``--set`` overrides."""
    parser.add_argument(
        "scenario",
        nargs="?",
        default="case1_big_obstacle",
        help="configs/scenarios/NAME.yaml, a path, or a run folder to repeat (default: case I)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a scenario value (repeatable)",
    )


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """The scenario flags shared by ``run``, ``gcs``, ``compare`` and ``sweep``."""
    add_scenario_overrides(parser)
    parser.add_argument("--out", type=Path, default=None, help="run folder (default runs/...)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def add_scheduling_arguments(parser: argparse.ArgumentParser) -> None:
    """``--vehicle-scheduling`` and ``--idle-cpus`` (``run`` and ``vehicles``;
    :mod:`gcs.station.scheduling`)."""
    parser.add_argument(
        "--vehicle-scheduling",
        dest="scheduling",
        choices=VEHICLE_SCHEDULING,
        default=None,
        help="Linux scheduling of the vehicle processes: normal (default) or batch "
        "(SCHED_BATCH: a vehicle woken by its grant does not preempt the station; "
        "docs/ground-station.md)",
    )
    parser.add_argument(
        "--idle-cpus",
        choices=IDLE_CPUS,
        default="halt",
        help="halt: leave idle CPUs to the OS (default); spin: an idle-priority spinner per "
        "CPU keeps them from halting between the processes' turns, which can speed up "
        "lockstep on a VM but shows every core 100%% busy (docs/ground-station.md)",
    )


def sysid_list(text: str) -> list[int]:
    """``--vehicles 1,2,3``: distinct MAVLink system ids."""
    try:
        ids = [int(x) for x in text.split(",")]
    except ValueError:
        ids = []
    if not ids or not all(1 <= i <= 255 for i in ids) or len(set(ids)) != len(ids):
        raise argparse.ArgumentTypeError("a comma-separated list of distinct system ids 1..255")
    return ids


def parse_sysid_urls(items: list[str], flag: str, sysids) -> dict[int, str]:
    """``SYSID=URL`` items of a repeatable flag; a bad one raises ConfigError."""
    urls = {}
    for item in items:
        sysid, _, url = item.partition("=")
        if not sysid.isdigit() or int(sysid) not in sysids or not url:
            raise ConfigError(flag, item, f"expected SYSID=URL with SYSID one of {list(sysids)}")
        urls[int(sysid)] = url
    return urls


def resolve(args: argparse.Namespace, strategy: str | None = None,
            extra: list[str] | None = None) -> ResolvedScenario:
    """The scenario of ``args`` with its overrides, ``strategy`` and ``extra`` overrides."""
    overrides = list(args.overrides)
    if strategy:
        overrides.append(f"apf.strategy={strategy}")
    return load_scenario(args.scenario, [*overrides, *(extra or [])])


def default_folder(res: ResolvedScenario, label: str | None = None) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{stamp}-{res.scenario.name}-{label or res.scenario.apf.strategy}"
