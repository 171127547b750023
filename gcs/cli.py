"""The ``qswarm`` command line: one subcommand per module, loaded on demand.

Each entry of :data:`SUBCOMMANDS` names a module that defines ``add_arguments(parser)`` and
``run(args) -> int``. Importing lazily keeps ``qswarm --help`` fast and lets ``qswarm sitl``
start without loading the ground station.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from sitl.errors import ConfigError

#: subcommand -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "bench": ("gcs.bench", "print performance benchmarks (model, engine, sitl, swarm)"),
    "router": ("gcs.router", "run a Zenoh router (Python session in router mode)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="qswarm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        module = importlib.import_module(module_name)
        module.add_arguments(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # Load only the chosen subcommand's module when one is named (fast start for `sitl`).
    if argv and argv[0] in SUBCOMMANDS:
        module_name, help_text = SUBCOMMANDS[argv[0]]
        module = importlib.import_module(module_name)
        parser = argparse.ArgumentParser(prog=f"qswarm {argv[0]}", description=help_text)
        module.add_arguments(parser)
        args = parser.parse_args(argv[1:])
        runner = module.run
    else:
        args = build_parser().parse_args(argv)
        runner = importlib.import_module(SUBCOMMANDS[args.command][0]).run
    try:
        return int(runner(args) or 0)
    except ConfigError as exc:
        print(f"qswarm: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
