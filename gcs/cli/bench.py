"""``qswarm bench SUITE``: measure one suite of :mod:`gcs.bench` ``--runs N`` times and show
the medians with their spread (:mod:`gcs.bench.report`): a table, one JSON object per line
with the machine it was measured on, or (``--markdown``) the suite's block of
docs/performance.md rewritten in place. ``--only`` measures some of the suite's row families
(:data:`gcs.bench.suites.FAMILIES`)."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shlex
import sys
import time
from pathlib import Path

from common.errors import ConfigError
from gcs.cli.docs import ROOT


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from gcs.bench.suites import FAMILIES, SUITES

    parser.add_argument("suite", choices=SUITES, help="what to measure")
    parser.add_argument(
        "--only", metavar="FAMILY[,FAMILY]", default=None,
        help="just these row families; "
        + "; ".join(f"{suite}: {', '.join(f)}" for suite, f in FAMILIES.items()))
    parser.add_argument("--runs", type=int, default=3,
                        help="measure the suite this many times, one after the other "
                        "(default 3); the figures are the medians")
    parser.add_argument("--json", action="store_true", help="one JSON object per line")
    parser.add_argument("--markdown", action="store_true",
                        help="rewrite the suite's block of docs/performance.md")
    parser.add_argument("--root", type=Path, default=ROOT,
                        help="--markdown: the repository whose docs/performance.md "
                        "(default: this one)")
    parser.add_argument("--vehicle", default="qdrone", help="vehicle config (name or path)")
    parser.add_argument(
        "--cases", default="1,5,100,1000", help="model: comma-separated vehicle counts"
    )
    parser.add_argument("--seconds", type=float, default=2.0, help="model: sim seconds per case")


def families(args: argparse.Namespace) -> tuple[str, ...]:
    """The row families ``--only`` names (default: all of the suite's); ConfigError naming
    the choices for one the suite does not have, and for ``--runs`` below 1."""
    from gcs.bench.suites import FAMILIES

    if args.runs < 1:
        raise ConfigError(f"bench {args.suite}", "--runs", f"{args.runs}: at least 1")
    choices = FAMILIES[args.suite]
    if args.only is None:
        return tuple(choices)
    named = tuple(f.strip() for f in args.only.split(","))
    for family in named:
        if family not in choices:
            raise ConfigError(f"bench {args.suite}", "--only", f"no row family {family!r} "
                              f"(choices: {', '.join(choices)})")
    return named


def parse_command(words: list[str]) -> argparse.Namespace:
    """The arguments of ``qswarm bench WORDS...`` as this parser reads them, the families
    checked; ConfigError with argparse's message for words it refuses."""
    parser = argparse.ArgumentParser(prog="qswarm bench")
    add_arguments(parser)
    error = io.StringIO()
    try:
        with contextlib.redirect_stderr(error):
            args = parser.parse_args(words)
    except SystemExit:
        message = error.getvalue().strip().splitlines()
        raise ConfigError("qswarm bench", shlex.join(words),
                          message[-1] if message else "not a command") from None
    families(args)
    return args


def command_line(args: argparse.Namespace) -> str:
    """The ``qswarm bench --markdown`` command that measures what ``args`` measure: the suite,
    ``--runs`` and every other option whose value is not its default (``--root`` left out:
    it says where the block is written, not what is measured)."""
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    words = ["qswarm", "bench", args.suite, "--markdown", "--runs", str(args.runs)]
    for option in ("only", "vehicle", "cases", "seconds"):
        value = getattr(args, option)
        if value != parser.get_default(option):
            words += [f"--{option}", str(value)]
    return shlex.join(words)


def run(args: argparse.Namespace) -> int:
    from gcs.bench.report import PERFORMANCE, markdown, measure, print_table, stamp, summarise
    from gcs.bench.suites import machine_info, run_suite
    from gcs.docs.blocks import BENCH, blocks_of, rewrite
    from sitl.model.params import load_vehicle

    only = families(args)
    page = args.root / PERFORMANCE
    if args.markdown and args.suite not in [b.name for b in blocks_of(page, BENCH)]:
        raise ConfigError(str(page), BENCH.begin(args.suite), "no such block to rewrite")
    cases = [int(n) for n in args.cases.split(",")]
    vehicle = load_vehicle(args.vehicle)
    load_before = os.getloadavg()
    measured = measure(
        lambda: run_suite(args.suite, vehicle, cases, args.seconds, only), args.runs,
        lambda i, s: print(f"qswarm bench {args.suite}: run {i}/{args.runs} took {s:.0f} s",
                           file=sys.stderr, flush=True))
    load_after = os.getloadavg()
    rows = summarise(measured)
    machine = machine_info()
    if args.json:
        for row in rows:
            print(json.dumps({**row, "machine": machine}))
    else:
        print_table(rows, machine)
    if args.markdown:
        text = markdown(rows, stamp(command_line(args), machine, load_before, load_after,
                                    args.runs, time.gmtime()))
        rewrite(page, lambda _name: text, [args.suite], BENCH)
        print(f"{page}: block {args.suite} rewritten", file=sys.stderr)
    return 0
