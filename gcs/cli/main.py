"""The ``qswarm`` command line: one subcommand per module, loaded on demand.

Each entry of :data:`SUBCOMMANDS` names a module that defines ``add_arguments(parser)`` and
``run(args) -> int``. Importing lazily keeps ``qswarm --help`` fast and lets ``qswarm sitl``
start without loading the ground station.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from common import stopping
from common.errors import ConfigError

#: subcommand -> (module, one-line help); the module's ``add_arguments`` and ``run`` are used,
#: or ``add_<name>_arguments`` and ``run_<name>`` where one module serves several subcommands.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "bench": ("gcs.cli.bench",
              "print performance benchmarks (model, engine, sitl, swarm, multihost)"),
    "sitl": ("sitl.app", "run one simulated Qdrone as a MAVLink 2 SITL vehicle"),
    "run": ("gcs.cli.run", "fly a scenario (default: the paper's case I) and write a run folder"),
    "gcs": ("gcs.cli.run", "run the ground-station agents of some vehicles (others elsewhere)"),
    "vehicles": ("gcs.cli.vehicles",
                 "start a scenario's vehicles as SITL processes, until Ctrl-C"),
    "compare": ("gcs.cli.studies", "fly every strategy on a scenario: the paper's Table XI"),
    "sweep": ("gcs.cli.studies", "fly a grid of scenario values in parallel: the paper's Table X"),
    "study": ("gcs.cli.studies",
              "Monte-Carlo study: random obstacles and starts, every point on Dask"),
    "departures": ("gcs.cli.studies",
                   "each designer's choice switched to the paper's alone, on the paper's runs"),
    "router": ("gcs.bus.router", "run a Zenoh router (Python session in router mode)"),
    "warm": ("gcs.cli.warm", "compile the numba kernels of every role (an install, an image)"),
    "docs": ("gcs.cli.docs",
             "regenerate the tables of README.md and docs/ from their runs (--check: compare)"),
    "keygen": ("gcs.cli.keygen", "write a new MAVLink signing key file (--signing-key FILE)"),
    "stations": ("gcs.bus.stations",
                 "print a station layout: each station's vehicles and bus key (docs/safety.md)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="qswarm", description="SITL MAVLink bridge for Qdrone swarms (Sahal et al.)"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (_, help_text) in SUBCOMMANDS.items():
        _entry_points(name)[0](sub.add_parser(name, help=help_text, description=help_text))
    return parser


def _entry_points(name: str):
    """``(add_arguments, run)`` of a subcommand."""
    module = importlib.import_module(SUBCOMMANDS[name][0])
    if hasattr(module, f"run_{name}"):
        return getattr(module, f"add_{name}_arguments"), getattr(module, f"run_{name}")
    return module.add_arguments, module.run


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # Load only the chosen subcommand's module when one is named (fast start for `sitl`).
    if argv and argv[0] in SUBCOMMANDS:
        parser = argparse.ArgumentParser(
            prog=f"qswarm {argv[0]}", description=SUBCOMMANDS[argv[0]][1]
        )
        add, runner = _entry_points(argv[0])
        add(parser)
        args = parser.parse_args(argv[1:])
        args.command = argv[0]
    else:
        args = build_parser().parse_args(argv)
        runner = _entry_points(args.command)[1]
    stopping.install()
    try:
        _compile_first(args)
        return int(runner(args) or 0)
    except ConfigError as exc:
        print(f"qswarm: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        from gcs.mavlink.errors import (  # (imported only here: a quick first line)
            LinkError,
            VehicleHeldError,
        )
        from gcs.sim.run_folder import RunFolderError

        if not isinstance(exc, LinkError | RunFolderError):
            raise
        print(f"qswarm: {exc}", file=sys.stderr)  # one line: a vehicle held by another
        if isinstance(exc, VehicleHeldError):  # station (2, as a port held by one), one that
            return 2  # cannot be flown (3), a run folder not written (4)
        return 3 if isinstance(exc, LinkError) else 4
    except KeyboardInterrupt:
        return 130
    finally:
        stopping.hold()


def _compile_first(args: argparse.Namespace) -> None:
    """The kernels of subcommands whose own modules do not compile them up front (``run``,
    ``gcs``, ``vehicles``, ``sitl`` and ``warm`` do), with the first-run progress line:
    ``compare``, ``sweep``, ``study`` and ``departures`` (the in-process engine's, once here
    rather than in every worker process: the workers load them from the cache)."""
    if args.command in ("compare", "sweep", "study", "departures"):
        from gcs.sim.scenario import load_scenario
        from sitl.warming import compile_kernels
        from sitl.warmups import ENGINE, METRICS

        res = load_scenario(getattr(args, "scenario", "case1_big_obstacle"), args.overrides)
        compile_kernels((ENGINE,), (METRICS,), res)


if __name__ == "__main__":
    sys.exit(main())
